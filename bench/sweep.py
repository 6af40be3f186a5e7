"""Benchmark: a robustness sweep's throughput with 1 and 2 workers, and its per-run overhead (not a test).

Runs ``scenarios/sweeps/robustness_step.toml`` (the 100 um step over the sampled plant, hinf_cancel and
pi_double_lead) for ``samples`` samples into fresh folders, once on a LocalCluster of 1 worker and once
of 2, and prints

* runs per second of the execute stage (after the cluster is up) and the speed-up of 2 workers over 1
  (target >= 1.7 on 2 cores);
* the per-run overhead against the bare loop: the time a worker spends on a run outside
  ``run_loop`` (sample set-up, controllers, FMU parameters, scoring, poles), over the time inside it
  (target < 10 %); and the end-to-end overhead of the execute stage (Dask scheduling, transfers, the
  committed chunks) as ``workers x wall / loop time - 1``.

Both sweeps give the same table (checked).

    python3 bench/sweep.py [samples]
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import pandas as pd

from piezobench.testbench.sweep import run_sweep

SWEEP = Path(__file__).resolve().parents[1] / "scenarios" / "sweeps" / "robustness_step.toml"


def main(samples: int = 24) -> None:
    print(f"{SWEEP.name}: {samples} samples x 2 controllers, {os.cpu_count()} cores")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            table = run_sweep(SWEEP, out_dir=Path(tmp) / f"w{workers}", samples=samples, workers=workers,
                              progress=False)
            results[workers] = table
            t = table.attrs["timing"]
            rate = t["runs"] / t["wall_s"]
            task_overhead = (t["task_s"] - t["loop_s"]) / t["loop_s"]
            end_to_end = workers * t["wall_s"] / t["loop_s"] - 1.0
            results[workers, "rate"] = rate
            print(f"  {workers} worker(s): {t['runs']} runs in {t['wall_s']:.2f} s = {rate:.2f} runs/s "
                  f"(cluster start {t['startup_s']:.1f} s); loop {t['loop_s'] / t['runs'] * 1e3:.1f} ms/run, "
                  f"per-run overhead {100 * task_overhead:.1f} %, end to end {100 * end_to_end:.1f} %")
    pd.testing.assert_frame_equal(results[1], results[2])
    print(f"  speed-up 2 vs 1 worker: {results[2, 'rate'] / results[1, 'rate']:.2f}x (tables identical)")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:2]))
