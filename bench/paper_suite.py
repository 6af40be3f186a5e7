"""Benchmark: wall time of the whole paper suite, ``piezobench run`` on scenarios/paper (not a test).

Runs ``testbench.runner.run_suite(None, out_dir=<tmp>, jobs=1, progress=False)`` in this
process and prints the total wall time, where it goes (controller design, FMU build, the
runs' loops, the rest: FMU loading, scoring, CSV, plots, report) and the simulated seconds
per wall second: the simulated time of all runs (steps x loop period) over the loops' wall
time alone and over the total wall time.

The FMU cache is a fresh temporary folder (``PIEZOBENCH_CACHE``), so the FMU build is in
the total; ``--cached`` uses the normal cache instead. The runner's design, FMU and loop
functions are wrapped here only to time them; what they compute is unchanged.

    python3 bench/paper_suite.py [--cached]
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import testbench.report as report  # noqa: E402
import testbench.runner as runner  # noqa: E402


def _timed(fn, log: list):
    """fn wrapped to append (seconds, result) of every call to log."""
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        log.append((time.perf_counter() - t0, out))
        return out
    return wrapper


def main(cached: bool = False) -> None:
    designs, fmus, loops = [], [], []
    loop_calls = []  # (n steps, dt) of every run_loop call
    run_loop = runner.run_loop

    def recording_run_loop(plant, controller, sensor, amplifier, reference_um, dt_s):
        loop_calls.append((len(reference_um), dt_s))
        return run_loop(plant, controller, sensor, amplifier, reference_um, dt_s)

    runner.design_controllers = _timed(runner.design_controllers, designs)
    runner.plant_fmu = _timed(runner.plant_fmu, fmus)
    runner.run_loop = _timed(recording_run_loop, loops)
    scoring, csvs, plots, robustness = [], [], [], []
    runner.score_run = _timed(runner.score_run, scoring)
    runner.write_csv_atomic = _timed(runner.write_csv_atomic, csvs)
    runner._robustness_curves = _timed(runner._robustness_curves, robustness)
    for name in ("plot_step", "plot_tracking", "plot_loops", "plot_robustness"):
        setattr(report, name, _timed(getattr(report, name), plots))
    with tempfile.TemporaryDirectory() as tmp:
        if not cached:
            os.environ["PIEZOBENCH_CACHE"] = str(Path(tmp) / "fmu_cache")
        t0 = time.perf_counter()
        summary = runner.run_suite(None, out_dir=Path(tmp) / "results", jobs=1, progress=False)
        total = time.perf_counter() - t0

    simulated = sum(n * dt for n, dt in loop_calls)
    steps = sum(n for n, _ in loop_calls)
    loop_wall = sum(df.attrs["wall_s"] for _, df in loops)
    design_s = sum(s for s, _ in designs)
    fmu_s = sum(s for s, _ in fmus)
    runs_s = float(summary["wall_s"].sum())
    print(f"paper suite ({runner.PAPER_SUITE}): {len(summary)} runs, {steps:,} steps, "
          f"{simulated:.3f} s simulated; jobs=1, FMU cache {'as usual' if cached else 'fresh (build included)'}\n")
    print(f"{'scenario':14s} {'controller':15s} {'steps':>7s} {'loop s':>8s} {'run s':>8s} {'steps/s':>10s}")
    for (_, df), (_, row) in zip(loops, summary.iterrows()):
        w = df.attrs["wall_s"]
        print(f"{row['scenario']:14s} {row['controller']:15s} {int(row['steps']):7d} {w:8.3f} "
              f"{row['wall_s']:8.3f} {row['steps'] / w:10,.0f}")
    lines = {"total wall time": total, f"  controller design ({len(designs)})": design_s,
             f"  FMU export ({len(fmus)})": fmu_s, "  the runs' loops (run_loop)": loop_wall,
             "  FMU loading, DataFrames": runs_s - loop_wall}
    parts = {f"  scoring ({len(scoring)} runs)": scoring, f"  time-series CSVs ({len(csvs)})": csvs,
             f"  plots ({len(plots)}, matplotlib)": plots, "  robustness curves": robustness}
    lines.update({label: sum(t for t, _ in log) for label, log in parts.items()})
    lines["  the rest (summary, report, manifest)"] = total - sum(v for k, v in lines.items() if k.startswith("  "))
    print()
    for label, sec in lines.items():
        extra = f"  ({steps / loop_wall:,.0f} steps/s)" if "run_loop" in label else ""
        print(f"{label:40s} {sec:7.2f} s{extra}")
    print(f"\nsimulated s per wall s: {simulated / loop_wall:6.2f} over the loops' wall time, "
          f"{simulated / total:6.3f} over the total wall time")


if __name__ == "__main__":
    main(cached="--cached" in sys.argv[1:])
