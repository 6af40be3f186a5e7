"""Benchmark: the closed loop's step rate against the bare FMU's (not a test).

On one plant FMU (the default ``PlantConfig``, built once and cached by
``testbench.truth.truth_fmu``) and in one run, times

* the bare FMU: N x (fmi2SetReal, fmi2DoStep, fmi2GetReal) through raw ctypes calls
  with arrays made once, on prototype-less handles with arguments already of the C types
  (the cheapest Python calls, the way FmuPlant makes them) and, for comparison, on fmpy's
  prototyped functions; the input is the V of a recorded hinf_cancel run, so the plant's
  Preisach sees the same history as in the loop;
* each controller's whole loop through ``testbench.cosim.run_loop``: FMU + Sensor +
  controller + Amplifier, for hinf_cancel (H-infinity K_d + hysteresis canceller),
  pi_double_lead, open_loop and cancel_only;
* each block's ``step`` alone in a tight loop over the inputs it saw in the recorded run
  (a per-block cost breakdown; the loop's own overhead is the remainder).

The command is a 1 s, 10 Hz, 0-100 um sine (20,000 steps at 20 kHz) with 0.05 um sensor noise;
every figure is the best of ``repeats`` and all ratios are taken within this run.

    python3 bench/closed_loop.py [repeats]
"""

from __future__ import annotations

import ctypes
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from piezobench.testbench.blocks import Amplifier, Sensor  # noqa: E402
from piezobench.testbench import kinds  # noqa: E402
from piezobench.testbench.cosim import FmuPlant, run_loop  # noqa: E402
from piezobench.testbench.config import PlantConfig
from piezobench.testbench.design import design_controllers  # noqa: E402
from piezobench.testbench.truth import build_truth, truth_fmu  # noqa: E402

FS_HZ = 20_000.0
DT_S = 1.0 / FS_HZ
DURATION_S = 1.0
FREQ_HZ = 10.0
AMPLITUDE_UM = 100.0
NOISE_UM = 0.05


def reference_um(n: int) -> np.ndarray:
    """The paper's sine (scenarios/paper/sine_10hz.toml): r = 50 (1 - cos(2 pi f t)) um."""
    t = np.arange(n) * DT_S
    return 0.5 * AMPLITUDE_UM * (1.0 - np.cos(2 * np.pi * FREQ_HZ * t))


def best(fn, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls of fn() (fn returns its own wall time)."""
    return min(fn() for _ in range(repeats))


def time_bare_fmu(plant: FmuPlant, volts: list, repeats: int, prototyped: bool) -> float:
    """Seconds for len(volts) raw (set, step, get) triples with arrays made once.

    prototyped: through fmpy's ctypes functions (``fmu.dll.fmi2SetReal``, argtypes set, so
    ctypes converts every argument on every call); otherwise through prototype-less
    handles on the same functions with arguments already of the C types: the cheapest
    calls a Python master can make (FmuPlant.do_step makes them the same way).
    """
    fmu = plant._fmu
    vr_in, vr_out, u, y = plant._vr_in, plant._vr_out, plant._u, plant._y

    def with_prototypes() -> float:
        plant.reset()
        set_real, do_step, get_real = fmu.dll.fmi2SetReal, fmu.dll.fmi2DoStep, fmu.dll.fmi2GetReal
        comp, t, status = fmu.component, 0.0, 0
        t0 = time.perf_counter()
        for v in volts:
            u[0] = v
            status |= set_real(comp, vr_in, 1, u)
            status |= do_step(comp, t, DT_S, 1)
            status |= get_real(comp, vr_out, 2, y)
            t += DT_S
        return check(time.perf_counter() - t0, status)

    def without_prototypes() -> float:
        plant.reset()
        status_function = ctypes.CFUNCTYPE(ctypes.c_int)
        set_real, do_step, get_real = (status_function((name, fmu.dll))
                                       for name in ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal"))
        comp, n_in, n_out = ctypes.c_void_p(fmu.component), ctypes.c_size_t(1), ctypes.c_size_t(2)
        t_arg, h_arg = ctypes.c_double(), ctypes.c_double(DT_S)
        t, status = 0.0, 0
        t0 = time.perf_counter()
        for v in volts:
            u[0] = v
            t_arg.value = t
            status |= set_real(comp, vr_in, n_in, u)
            status |= do_step(comp, t_arg, h_arg, 1)
            status |= get_real(comp, vr_out, n_out, y)
            t += DT_S
        return check(time.perf_counter() - t0, status)

    def check(wall: float, status: int) -> float:
        if status > 1:  # OR of the statuses: anything above Warning is a failure
            raise RuntimeError("an FMU call failed during the benchmark")
        return wall

    return best(with_prototypes if prototyped else without_prototypes, repeats)


def time_loop(plant, design, name: str, r: np.ndarray, repeats: int):
    """(best loop wall time, last run's DataFrame) of one controller through run_loop."""
    n = r.size
    walls, df = [], None
    for _ in range(repeats):
        controller = design.controller(name)
        sensor = Sensor(DT_S, n, noise_rms_um=NOISE_UM)
        df = run_loop(plant, controller, sensor, Amplifier(DT_S), r, DT_S)
        walls.append(df.attrs["wall_s"])
    return min(walls), df


def block_costs(design, df, repeats: int) -> dict[str, float]:
    """Seconds per step of each block of the hinf_cancel loop, stepped alone over its recorded inputs."""
    n = len(df)
    y_m = (df["y_um"].to_numpy() * 1e-6).tolist()
    r, y_meas = df["r_um"].tolist(), df["y_meas_um"].tolist()
    ctrl = design.controller("hinf_cancel")
    K, canceller = ctrl.K, ctrl.canceller
    e = [a - b for a, b in zip(r, y_meas)]
    K.reset()
    v_hat = [K.step(x) for x in e]
    sensor = Sensor(DT_S, n, noise_rms_um=NOISE_UM)
    amplifier = Amplifier(DT_S)
    v_cmd = df["V_cmd_V"].tolist()

    def cost(block, step, inputs, second=None) -> float:
        def once() -> float:
            block.reset()
            t0 = time.perf_counter()
            if second is None:
                for x in inputs:
                    step(x)
            else:
                for x, x2 in zip(inputs, second):
                    step(x, x2)
            return time.perf_counter() - t0
        return best(once, repeats) / n

    return {"Sensor.step": cost(sensor, sensor.step, y_m),
            "controller.step (FeedbackController)": cost(ctrl, ctrl.step, r, y_meas),
            "  of which K_d (DiscreteStateSpace)": cost(K, K.step, e),
            "  of which HysteresisCanceller": cost(canceller, canceller.step, v_hat),
            "Amplifier.step": cost(amplifier, amplifier.step, v_cmd)}


def main(repeats: int = 5) -> None:
    design = design_controllers(PlantConfig(), FS_HZ)
    fmu = truth_fmu(design.plant, build_truth(design.plant))
    n = int(round(DURATION_S * FS_HZ))
    r = reference_um(n)
    print(f"{fmu}\n{DURATION_S:g} s {FREQ_HZ:g} Hz sine, {n} steps at {FS_HZ / 1000:g} kHz, "
          f"{NOISE_UM} um sensor noise; best of {repeats}\n")
    with FmuPlant(fmu, hysteresis=design.plant.hysteresis, instance_name="bench") as plant:
        loops = {name: time_loop(plant, design, name, r, repeats) for name in kinds.ids()}
        hinf_wall, hinf_df = loops["hinf_cancel"]
        volts = hinf_df["V_V"].tolist()
        bare = time_bare_fmu(plant, volts, repeats, prototyped=False)
        bare_fmpy = time_bare_fmu(plant, volts, repeats, prototyped=True)
        fmu_alone = best(lambda: _time_plant_do_step(plant, volts), repeats)

    rate = lambda sec: f"{n / sec:10,.0f} steps/s  ({sec / n * 1e6:6.2f} us/step)"  # noqa: E731
    print(f"bare FMU, raw ctypes set/step/get:      {rate(bare)}")
    print(f"  (through fmpy's prototyped functions: {rate(bare_fmpy)})")
    print(f"hinf_cancel loop (run_loop):            {rate(hinf_wall)}")
    print(f"  ratio: the loop's step takes {hinf_wall / bare:.2f} x the bare FMU's step "
          f"({bare / hinf_wall:.0%} of the loop's time is the three FMI calls)\n")
    print("each controller's loop:")
    for name, (wall, _) in loops.items():
        print(f"  {name:15s} {n / wall:12,.0f} steps/s  ({wall / n * 1e6:6.2f} us/step)  "
              f"{DURATION_S / wall:6.1f} x real time at {FS_HZ / 1000:g} kHz")

    costs = {"FmuPlant.do_step": fmu_alone / n, **block_costs(design, hinf_df, repeats)}
    per_step = hinf_wall / n
    print("\nhinf_cancel per-block cost (each block's step alone in a tight loop over the inputs it saw):")
    for label, sec in costs.items():
        print(f"  {label:38s} {sec * 1e6:6.2f} us  ({sec / per_step:5.1%} of the loop's step)")
    rest = per_step - sum(sec for label, sec in costs.items() if not label.startswith(" "))
    print(f"  {'run_loop itself (the remainder)':38s} {rest * 1e6:6.2f} us  ({rest / per_step:5.1%})")


def _time_plant_do_step(plant: FmuPlant, volts: list) -> float:
    """Seconds for FmuPlant.do_step over volts (the loop's plant call with its status check)."""
    plant.reset()
    step = plant.do_step
    t0 = time.perf_counter()
    for v in volts:
        step(v, DT_S)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
