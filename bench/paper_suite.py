"""Benchmark: the paper suite's latency, as a ratio measured in one run (not a test).

1. ``piezobench run --quiet --out <tmp>`` on the paper suite, in a subprocess as a user runs it: once to
   fill the caches (designs, FMU, result files), then again: the *warm rerun*, imports included.
2. The same number of bare FMU steps as the suite's loops run (``FmuPlant.do_step`` on the suite's plant
   FMU, constant input), in this process.
3. Their ratio (the target of issue 13: a warm rerun within 4x the bare steps), and the stages of an
   in-process run (``runner.load``/``plan``/``design``/``build``/``execute``/``score``/``output.write``).

    python3 bench/paper_suite.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from piezobench.testbench import output, runner
from piezobench.testbench.cosim import FmuPlant


def _timed_subprocess(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    exe = [sys.executable, "-m", "piezobench.testbench.cli", "run", "--quiet"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "results"
        cold = _timed_subprocess(exe + ["--out", str(out)])
        warm = _timed_subprocess(exe + ["--out", str(out)])

        stages = {}
        t = time.perf_counter()
        scenarios = runner.load()
        runs = runner.plan(scenarios)
        stages["load + plan"] = time.perf_counter() - t
        for name, stage in (("design (cache)", lambda: runner.design(runs)), ("build (cache)", lambda: runner.build(runs)),
                            ("execute", lambda: runner.execute(runs)), ("score", lambda: runner.score(runs))):
            t = time.perf_counter()
            result = stage()
            stages[name] = time.perf_counter() - t
        t = time.perf_counter()
        with output.prepare(out) as folder:
            output.write(folder, scenarios, runs, result, {r.design.key: r.design for r in runs}, 1)
        stages["write (unchanged files skipped)"] = time.perf_counter() - t

        steps = sum(run.n_samples for run in runs)  # the records as run (a step's extended to verify settling)
        dt = scenarios[0].loop_period_s
        with FmuPlant(runs[0].fmu_path) as plant:
            t = time.perf_counter()
            for _ in range(steps):
                plant.do_step(5.0, dt)
            bare = time.perf_counter() - t

    print(f"paper suite: {len(runs)} runs, {steps:,} loop steps")
    print(f"  first run (caches filled as needed)  {cold:6.2f} s")
    print(f"  warm rerun (subprocess, imports in)  {warm:6.2f} s")
    print(f"  {steps:,} bare FMU steps (do_step)  {bare:6.2f} s")
    print(f"  warm rerun / bare FMU steps          {warm / bare:6.2f}x   (target: within 4x)")
    print("stages of an in-process warm run:")
    for name, sec in stages.items():
        print(f"  {name:36s} {sec:6.2f} s")
    print(f"  (execute / bare FMU steps: {stages['execute'] / bare:.2f}x)")


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    main()
