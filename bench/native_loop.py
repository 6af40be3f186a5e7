"""Benchmark: the native loop engine against the python loop and bare fmpy stepping (not a test).

In one run, on the default plant FMU (``PlantConfig()``, built once and cached):

* steps/s of the whole closed loop on the paper's step (hinf_cancel behind the canceller, a 100 um step at
  5 ms, 0.05 um sensor noise, 0.1 um resolution), ``duration_s`` long: the python engine
  (``testbench.cosim.Loop``) and the native one (``testbench.native.NativeLoop``, noise draws included),
  best of ``repeats``, both checked equal bit for bit;
* steps/s of bare fmpy stepping of the plant FMU alone: the V of that run through ``FmuPlant.do_step``
  (fmi2SetReal, fmi2DoStep, fmi2GetReal on raw ctypes handles: the cheapest Python master);
* runs/s of the shipped sweep (``scenarios/sweeps/robustness_step.toml``, ``samples`` samples x 2
  controllers) on one LocalCluster worker with ``--engine python`` and ``--engine native`` (the execute
  stage, after the cluster is up), and the share of a run spent outside the loop; the tables are checked
  identical.

The ratios are the issue's targets: native >= 20x the python loop, >= 10x bare fmpy, sweep >= 5x.

    python3 bench/native_loop.py [duration_s] [repeats] [samples]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezobench.testbench.blocks import Amplifier, Sensor  # noqa: E402
from piezobench.testbench.config import PlantConfig  # noqa: E402
from piezobench.testbench.cosim import FmuPlant, Loop, loop_frame  # noqa: E402
from piezobench.testbench.design import design_controllers  # noqa: E402
from piezobench.testbench.native import NativeLoop  # noqa: E402
from piezobench.testbench.sweep import run_sweep  # noqa: E402
from piezobench.testbench.truth import build_truth, truth_fmu  # noqa: E402

DT_S = 5e-5
SWEEP = ROOT / "scenarios" / "sweeps" / "robustness_step.toml"


def step_reference(n: int) -> np.ndarray:
    """scenarios/paper/step_100um.toml: 0 um, then 100 um from 5 ms."""
    return np.where(np.arange(n) * DT_S >= 0.005 - DT_S / 2, 100.0, 0.0)


def time_engine(cls, plant, design, r: np.ndarray, repeats: int) -> tuple[float, pd.DataFrame]:
    """(best wall time of the loop alone, s; the last run's frame) of hinf_cancel on one engine."""
    walls = []
    for _ in range(repeats):
        amp = Amplifier(DT_S)
        loop = cls(plant, design.controller("hinf_cancel", amp), Sensor(DT_S, len(r)), amp, DT_S)
        chunks: list = []
        loop.advance(r, len(r), chunks.append)
        walls.append(loop.wall_s)
    return min(walls), loop_frame(chunks, loop)


def time_bare_fmu(plant: FmuPlant, volts: list, repeats: int) -> float:
    """Best wall time of len(volts) FmuPlant.do_step calls (bare fmpy stepping of the plant), s."""
    import time
    walls = []
    for _ in range(repeats):
        plant.reset()
        step = plant.do_step
        t0 = time.perf_counter()
        for v in volts:
            step(v, DT_S)
        walls.append(time.perf_counter() - t0)
    return min(walls)


def sweep_rates(samples: int) -> dict:
    """Runs/s and per-run overhead of the shipped sweep on one worker, per engine; tables checked identical."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for engine in ("python", "native"):
            table = run_sweep(SWEEP, out_dir=Path(tmp) / engine, samples=samples, workers=1, progress=False,
                              engine=engine)
            t = table.attrs["timing"]
            out[engine] = (t["runs"] / t["wall_s"], t, table)
    pd.testing.assert_frame_equal(out["native"][2], out["python"][2], check_exact=True)
    return out


def main(duration_s: float = 1.0, repeats: int = 5, samples: int = 40) -> None:
    design = design_controllers(PlantConfig())
    path = truth_fmu(design.plant, build_truth(design.plant))
    r = step_reference(int(round(duration_s / DT_S)))
    with FmuPlant(path, hysteresis=design.plant.hysteresis) as plant:
        python_s, python_df = time_engine(Loop, plant, design, r, repeats)
        native_s, native_df = time_engine(NativeLoop, plant, design, r, repeats)
        pd.testing.assert_frame_equal(native_df, python_df, check_exact=True)
        bare_s = time_bare_fmu(plant, python_df.V_V.tolist(), repeats)
    n = len(r)
    rate = {k: n / s for k, s in (("python", python_s), ("native", native_s), ("bare", bare_s))}
    print(f"paper step, hinf_cancel, {n} steps at 20 kHz, best of {repeats} (columns equal bit for bit):")
    print(f"  python loop      {rate['python'] / 1e3:9.0f} k steps/s  ({1e6 / rate['python']:.3f} us/step)")
    print(f"  bare fmpy FMU    {rate['bare'] / 1e3:9.0f} k steps/s  ({1e6 / rate['bare']:.3f} us/step)")
    print(f"  native loop      {rate['native'] / 1e3:9.0f} k steps/s  ({1e6 / rate['native']:.3f} us/step)")
    print(f"  native / python loop {rate['native'] / rate['python']:.1f}x (target >= 20x); "
          f"native / bare fmpy {rate['native'] / rate['bare']:.1f}x (target >= 10x)")
    sweeps = sweep_rates(samples)
    print(f"{SWEEP.name}: {samples} samples x 2 controllers on 1 worker (tables identical):")
    for engine in ("python", "native"):
        runs_s, t, _ = sweeps[engine]
        print(f"  {engine:6s}  {t['runs']} runs in {t['wall_s']:.2f} s = {runs_s:.2f} runs/s; loop "
              f"{t['loop_s'] / t['runs'] * 1e3:.2f} ms/run, rest of a run {(t['task_s'] - t['loop_s']) / t['runs'] * 1e3:.1f} ms")
    print(f"  sweep native / python {sweeps['native'][0] / sweeps['python'][0]:.2f}x (target >= 5x)")


if __name__ == "__main__":
    main(*(float(a) if i == 0 else int(a) for i, a in enumerate(sys.argv[1:4])))
