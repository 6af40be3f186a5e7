"""Benchmark: the paper suite's latency, as a ratio measured in one run (not a test).

1. ``piezobench run --quiet --out <tmp>`` on the paper suite, in a subprocess as a user runs it: once to
   fill the caches (designs, FMU, result files, Python's bytecode), then :data:`REPEATS` times again: the
   *warm rerun*, imports and interpreter start included.
2. The same number of bare FMU steps as the suite's loops run (``FmuPlant.do_step`` on the suite's plant
   FMU, constant input), in this process, after each warm rerun.
3. Their ratio (the target of issue 13: a warm rerun within 4x the bare steps), and the stages of an
   in-process run (``runner.load``/``plan``/``design``/``build``/``execute``/``score``/``output.write``).

Each time is the best of its repeats, as ``timeit`` reports: a virtual machine's jitter only ever adds
(the spread is printed too). The repeats of the two alternate, so that both see the machine in the same
state.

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

#: Timed repeats of the warm rerun and of the bare steps.
REPEATS = 7


def _timed_subprocess(args: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def _bare_steps_s(fmu_path: Path, steps: int, dt_s: float) -> float:
    with FmuPlant(fmu_path) as plant:
        t = time.perf_counter()
        for _ in range(steps):
            plant.do_step(5.0, dt_s)
        return time.perf_counter() - t


def main() -> None:
    exe = [sys.executable, "-m", "piezobench.testbench.cli", "run", "--quiet"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}  # a user's rerun has bytecode
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "results"
        cold = _timed_subprocess(exe + ["--out", str(out)], env)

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
            output.write(folder, scenarios, runs, result, runner.design_reports(runs), 1)
        stages["write (unchanged files skipped)"] = time.perf_counter() - t

        steps = sum(run.n_samples for run in runs)  # the records as run (a step's extended to verify settling)
        warm, bare = [], []
        for _ in range(REPEATS):  # interleaved: both see the machine as it is at the time
            warm.append(_timed_subprocess(exe + ["--out", str(out)], env))
            bare.append(_bare_steps_s(runs[0].fmu_path, steps, scenarios[0].loop_period_s))

    print(f"paper suite: {len(runs)} runs, {steps:,} loop steps; best of {REPEATS} (slowest in brackets)")
    print(f"  first run (caches filled as needed)  {cold:6.2f} s")
    print(f"  warm rerun (subprocess, imports in)  {min(warm):6.2f} s  ({max(warm):.2f})")
    print(f"  {steps:,} bare FMU steps (do_step)  {min(bare):6.2f} s  ({max(bare):.2f})")
    print(f"  warm rerun / bare FMU steps          {min(warm) / min(bare):6.2f}x   (target: within 4x)")
    print("stages of an in-process warm run:")
    for name, sec in stages.items():
        print(f"  {name:36s} {sec:6.2f} s")
    print(f"  (execute / bare FMU steps: {stages['execute'] / min(bare):.2f}x)")


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    main()
