"""Benchmark: peak memory and speed of a long run through the runner (not a test).

Runs a 10 Hz, 100 um sine of ``duration_s`` simulated seconds at 20 kHz (the paper's sine, longer) for
the given controllers through ``piezobench.testbench.runner.run`` into a temporary output folder, with
the result files written (``runs/<label>.csv`` at the loop rate unless ``--decimate`` or
``--time-series`` say otherwise), and prints

* the peak resident set size of this process (``resource.getrusage``: ``ru_maxrss``, KiB on Linux);
* the wall time per simulated second, per run and in all.

The runs go one after another in this process (``jobs = 1``), so the peak is that of the whole chain:
designs (cached), the FMU, the loop, scoring, CSV and plots.

    python3 bench/long_run.py [duration_s] [controller ...] [--decimate N] [--time-series csv|none]
                              [--engine python|native]

e.g. ``python3 bench/long_run.py 600 hinf_cancel`` (the issue's 10 minutes) or
``python3 bench/long_run.py 60 hinf_cancel pi_double_lead open_loop`` (the issue's 60 s case).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezobench.testbench.runner import run  # noqa: E402


def scenario_text(duration_s: float, controllers: list[str], decimate: int | None, time_series: str | None) -> str:
    """The scenario file: scenarios/paper/sine_10hz.toml run for ``duration_s``, with an [output] section if asked."""
    lines = [f'name = "long_sine_{duration_s:g}s"', f"controllers = {controllers!r}".replace("'", '"'),
             f"duration_s = {duration_s!r}", "", "[command]", 'type = "sine"', "amplitude_um = 100.0",
             "offset_um = 10.0", "frequency_hz = 10.0"]
    output = ([f"decimate = {decimate}"] if decimate is not None else []) + \
        ([f'time_series = "{time_series}"'] if time_series is not None else [])
    if output:
        lines += ["", "[output]", *output]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("duration_s", nargs="?", type=float, default=600.0)
    parser.add_argument("controllers", nargs="*", default=["hinf_cancel"])
    parser.add_argument("--decimate", type=int, default=None)
    parser.add_argument("--time-series", choices=("csv", "none"), default=None)
    parser.add_argument("--engine", choices=("python", "native"), default=None, help="loop engine (demanded)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long_sine.toml"
        path.write_text(scenario_text(args.duration_s, args.controllers, args.decimate, args.time_series))
        t0 = time.perf_counter()
        results = run(path, out_dir=Path(tmp) / "out", engine=args.engine)
        total_s = time.perf_counter() - t0
        csv_bytes = sum(f.stat().st_size for f in (Path(tmp) / "out" / "runs").glob("*.csv"))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    n_runs = len(results.summary)
    print(f"{args.duration_s:g} s simulated at 20 kHz, {n_runs} run(s): {', '.join(args.controllers)}, engine "
          f"{args.engine or 'python'}")
    for _, row in results.summary.iterrows():
        print(f"  {row['controller']:15s} loop {row['wall_s']:8.1f} s = {row['wall_s'] / args.duration_s:6.3f} s "
              f"per simulated s; rms_error_um {row['rms_error_um']:.6g}")
    print(f"all stages: {total_s:.1f} s = {total_s / (n_runs * args.duration_s):.3f} s per simulated s per run")
    print(f"runs/*.csv: {csv_bytes / 1e6:.1f} MB")
    print(f"peak RSS: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
