"""The controller FMU (fmus.controller_export): a plain fmpy master stepping it and the plant FMU
reproduces the testbench's Python co-simulation; misuse returns fmi2Error; valgrind clean.

The master is the testbench's order (testbench.cosim.run_loop): at sample k set the controller's
reference r_k and y_measured y_k, fmi2DoStep(t_k, T), read V_k, clip it to the amplifier range, set
it on the plant, fmi2DoStep(t_k, T), read y_{k+1}.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from piezobench.fmus.controller_export import CONTROLLER_VARIABLES, export_controller_fmu
from piezobench.testbench.interop import controller_plan
from piezobench.fmus.export import fmi2_headers_dir, vr_macro
from piezobench.testbench import runner
from piezobench.testbench.blocks import Amplifier, Sensor
from piezobench.testbench.cli import main
from piezobench.testbench.cosim import FmuPlant, run_loop

SRC = Path(__file__).resolve().parent.parent / "fmus" / "src"
VR = {v.name: v.vr for v in CONTROLLER_VARIABLES}
ERROR = 3
TOL_UM = 1e-6


def noise_free(sc, **loop):
    """``sc`` with an ideal sensor (no noise, no quantisation) and the given ``[loop]`` keys."""
    return dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor, noise_rms_um=0.0, resolution_um=0.0),
                               loop=dataclasses.replace(sc.loop, **loop))


@pytest.fixture(scope="module")
def step_run():
    """The paper's 100 um step, noise-free: its design and plant FMU through the runner's stages."""
    sc = noise_free(runner.load([runner.PAPER_SUITE / "step_100um.toml"])[0])
    runs = runner.plan([sc])
    runner.design(runs)
    runner.build(runs)
    return sc, runs[0].design, runs[0].fmu_path


class Slave:
    """An fmpy FMU2Slave of ``path``, initialised."""

    def __init__(self, path, name="K"):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.dir = extract(str(path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        initialise(self.fmu)

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def master(controller_fmu, plant_fmu, r_um, dt_s, amplifier) -> np.ndarray:
    """y_um of the plain two-FMU loop (the testbench's order and clip), one row per sample."""
    k, p = Slave(controller_fmu, "K"), Slave(plant_fmu, "P")
    try:
        kin, kout = [k.vr["reference"], k.vr["y_measured"]], [k.vr["V"]]
        pin, pout = [p.vr["V"]], [p.vr["tip_displacement"]]
        y_m, t, out = 0.0, 0.0, np.empty(len(r_um))
        for i, r in enumerate(r_um):
            out[i] = y_m * 1e6
            k.fmu.setReal(kin, [r * 1e-6, y_m])
            k.fmu.doStep(t, dt_s)
            V = min(max(k.fmu.getReal(kout)[0], amplifier.min_V), amplifier.max_V)
            p.fmu.setReal(pin, [V])
            p.fmu.doStep(t, dt_s)
            y_m = p.fmu.getReal(pout)[0]
            t += dt_s
        return out
    finally:
        k.close()
        p.close()


def python_loop(sc, controller, plant_fmu) -> np.ndarray:
    """y_um of the testbench's own loop (run_loop) with ``controller`` on the same plant FMU."""
    n, dt = sc.n_samples, sc.loop_period_s
    with FmuPlant(plant_fmu) as plant:
        series = run_loop(plant, controller, Sensor(dt, n, **dataclasses.asdict(sc.sensor)),
                          Amplifier(dt, **dataclasses.asdict(sc.amplifier)), sc.command.reference(np.arange(n) * dt), dt)
    return series["y_um"].to_numpy()


class Delayed:
    """A Python controller block whose command is applied ``d`` samples later (0 V before)."""

    def __init__(self, block, d):
        self.block, self.d = block, d

    def reset(self):
        self.block.reset()
        self.queue = [0.0] * self.d

    def step(self, r_um, y_meas_um):
        self.queue.append(self.block.step(r_um, y_meas_um))
        return self.queue.pop(0)


@pytest.mark.parametrize("name", ["hinf_cancel", "pi_double_lead", "open_loop", "cancel_only"])
def test_two_fmu_loop_reproduces_the_python_cosimulation(step_run, name, tmp_path):
    sc, design, plant = step_run
    fmu = export_controller_fmu(controller_plan(sc, name, design), tmp_path / "K.fmu")
    n, dt = sc.n_samples, sc.loop_period_s
    y_fmu = master(fmu, plant, sc.command.reference(np.arange(n) * dt), dt, sc.amplifier)
    y_py = python_loop(sc, runner.build_controller(sc, name, design), plant)
    assert np.max(np.abs(y_fmu - y_py)) <= TOL_UM
    assert y_py[-1] > 50.0  # the loop did move the beam


@pytest.mark.parametrize("d", [1, 3])
def test_computation_delay_is_inside_the_fmu(step_run, d, tmp_path):
    sc, design, plant = step_run
    sc = noise_free(sc, computation_delay_samples=d)
    fmu = export_controller_fmu(controller_plan(sc, "pi_double_lead", design), tmp_path / "K.fmu")
    k = Slave(fmu)
    try:
        assert k.fmu.getInteger([VR["computation_delay_samples"]]) == [d]
    finally:
        k.close()
    n, dt = sc.n_samples, sc.loop_period_s
    y_fmu = master(fmu, plant, sc.command.reference(np.arange(n) * dt), dt, sc.amplifier)
    y_py = python_loop(sc, Delayed(runner.build_controller(sc, "pi_double_lead", design), d), plant)
    assert np.max(np.abs(y_fmu - y_py)) <= TOL_UM


def test_custom_controllers_behind_the_canceller(step_run, tmp_path):
    """A [[controller]] tf (Tustin through a balanced realisation) with and without the canceller."""
    _, design, plant = step_run
    sc = runner.load([runner.PAPER_SUITE.parent / "extra" / "custom_pi.toml"])[0]
    sc = noise_free(dataclasses.replace(sc, duration_s=0.05))
    assert (sc.plant, sc.loop_rate_hz) == (design.plant, design.fs_hz)  # the same design serves
    n, dt = sc.n_samples, sc.loop_period_s
    for name in ("my_integrator", "my_integrator_cancel"):
        plan = controller_plan(sc, name, design)
        assert (plan.canceller is not None) == name.endswith("cancel")
        fmu = export_controller_fmu(plan, tmp_path / f"{name}.fmu")
        y_fmu = master(fmu, plant, sc.command.reference(np.arange(n) * dt), dt, sc.amplifier)
        y_py = python_loop(sc, runner.build_controller(sc, name, design), plant)
        assert np.max(np.abs(y_fmu - y_py)) <= TOL_UM


def test_custom_discrete_state_space(step_run, tmp_path):
    """A [[controller]] ss_discrete (forward-Euler PI, 2 states with a dense A) runs as given."""
    from piezobench.testbench.scenario import scenario_from_mapping
    _, design, plant = step_run
    sc = scenario_from_mapping({
        "controllers": ["my_ss"], "duration_s": 0.03,
        "command": {"type": "step", "amplitude_um": 50.0, "start_s": 0.002},
        "sensor": {"noise_rms_um": 0.0, "resolution_um": 0.0},
        "controller": [{"name": "my_ss", "kind": "ss_discrete", "A": [[1.0, 0.0], [5e-5, 0.99]],
                        "B": [[5e-5], [0.0]], "C": [[1.5, 0.2]], "D": [[0.001]], "cancel": True}]})
    n, dt = sc.n_samples, sc.loop_period_s
    fmu = export_controller_fmu(controller_plan(sc, "my_ss", design), tmp_path / "K.fmu")
    y_fmu = master(fmu, plant, sc.command.reference(np.arange(n) * dt), dt, sc.amplifier)
    y_py = python_loop(sc, runner.build_controller(sc, "my_ss", design), plant)
    assert np.max(np.abs(y_fmu - y_py)) <= TOL_UM and np.ptp(y_py) > 0.1


@pytest.fixture(scope="module")
def hinf_fmu(step_run, tmp_path_factory):
    sc, design, _ = step_run
    return export_controller_fmu(controller_plan(sc, "hinf_cancel", design), tmp_path_factory.mktemp("K"))


def test_model_description_and_fmpy_validate(hinf_fmu, step_run):
    sc = step_run[0]
    assert hinf_fmu.name == "BimorphController.fmu"
    assert validate_fmu(str(hinf_fmu)) == []
    md = read_model_description(str(hinf_fmu))
    assert md.coSimulation.canHandleVariableCommunicationStepSize is True  # its own clock: any step pattern
    assert float(md.defaultExperiment.stepSize) == sc.loop_period_s
    var = {v.name: v for v in md.modelVariables}
    assert (var["reference"].causality, var["reference"].unit) == ("input", "m")
    assert (var["y_measured"].causality, var["y_measured"].unit) == ("input", "m")
    assert (var["V"].causality, var["V"].unit) == ("output", "V")
    # no direct feedthrough: every output depends on nothing
    assert all(not u.dependencies for u in md.outputs)


def test_value_references_come_from_the_variable_list(hinf_fmu):
    """variables.h and modelDescription.xml from CONTROLLER_VARIABLES; none written by hand in the C."""
    import zipfile
    md = read_model_description(str(hinf_fmu))
    assert [(v.name, v.valueReference, v.type, v.causality, v.variability) for v in md.modelVariables] == \
        [(v.name, v.vr, v.type, v.causality, v.variability) for v in CONTROLLER_VARIABLES]
    with zipfile.ZipFile(hinf_fmu) as zf:
        header = zf.read("sources/variables.h").decode()
    assert dict(re.findall(r"#define (VR_\w+) (\d+)u", header)) == {vr_macro(v.name): str(v.vr) for v in CONTROLLER_VARIABLES}
    literal = re.compile(r"#define\s+VR_|case\s+\d+\s*:|\bvr\w*\s*[!=]=\s*\d")
    for name in ("controller/model.c", "controller/config.h", "preisach.h"):
        assert not literal.search((SRC / name).read_text()), name
    used = set(re.findall(r"\bVR_[A-Z0-9_]+\b", (SRC / "controller" / "model.c").read_text()))
    assert used == {vr_macro(v.name) for v in CONTROLLER_VARIABLES}
    # fmus/src/driver/controller_driver.c sets vrs 0 and 1 and reads vr 2
    assert [(v.name, v.vr) for v in CONTROLLER_VARIABLES[:3]] == [("reference", 0), ("y_measured", 1), ("V", 2)]


def test_no_direct_feedthrough_and_parameters(hinf_fmu, step_run):
    sc = step_run[0]
    k = Slave(hinf_fmu)
    try:
        assert k.fmu.getReal([VR["loop_period"]]) == [sc.loop_period_s]
        assert k.fmu.getBoolean([VR["canceller"], VR["feedback"]]) == [True, True]
        assert k.fmu.getInteger([VR["n_states"]]) == [7]
        k.fmu.setReal([VR["reference"], VR["y_measured"]], [1e-4, 0.0])
        assert k.fmu.getReal([VR["V"]]) == [0.0]  # setting inputs changes no output
        k.fmu.doStep(0.0, sc.loop_period_s)
        v1 = k.fmu.getReal([VR["V"]])[0]
        assert v1 > 0.0
        k.fmu.setReal([VR["reference"]], [0.0])
        assert k.fmu.getReal([VR["V"]]) == [v1]
    finally:
        k.close()


def test_fmu_state_round_trip(hinf_fmu, step_run):
    dt = step_run[0].loop_period_s
    k = Slave(hinf_fmu)
    try:
        def run(n, t0):
            out = []
            for i in range(n):
                k.fmu.setReal([VR["reference"], VR["y_measured"]], [1e-4, 1e-4 * (1 - 0.99 ** (i + 1))])
                k.fmu.doStep(t0 + i * dt, dt)
                out.append(k.fmu.getReal([VR["V"]])[0])
            return out
        run(50, 0.0)
        state = k.fmu.serializeFMUstate(k.fmu.getFMUstate())
        first = run(30, 50 * dt)
        k.fmu.setFMUstate(k.fmu.deSerializeFMUstate(state))
        assert run(30, 50 * dt) == first
    finally:
        k.close()


# ------------------------------------------------------------------------------------------
# misuse: fmi2Error and a logged reason, as the plant's
# ------------------------------------------------------------------------------------------

def logged_errors(path, calls):
    """Run ``calls(slave)`` on a fresh instance whose logger records; the fmi2Error messages logged."""
    return [m for s, m in logged_messages(path, calls) if s == ERROR]


def logged_messages(path, calls):
    """Run ``calls(slave)`` on a fresh instance whose logger records; every (status, message) logged."""
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)
    messages = []
    md = read_model_description(str(path))
    unzipped = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="misuse")
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: messages.append((status, msg.decode())))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu.instantiate(callbacks=cb)
    try:
        calls(fmu)
    finally:
        fmu.freeInstance()
        shutil.rmtree(unzipped, ignore_errors=True)
    return messages


def initialise(fmu, start=0.0):
    fmu.setupExperiment(startTime=start)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("input_name", ["reference", "y_measured"])
def test_non_finite_input_is_rejected_and_not_stored(hinf_fmu, bad, input_name, step_run):
    dt = step_run[0].loop_period_s

    def calls(fmu):
        initialise(fmu)
        fmu.setReal([VR[input_name]], [2e-5])
        with pytest.raises(FMICallException) as e:
            fmu.setReal([VR[input_name]], [bad])
        assert e.value.status == ERROR
        assert fmu.getReal([VR[input_name]]) == [2e-5]
        fmu.doStep(0.0, dt)  # still usable

    errors = logged_errors(hinf_fmu, calls)
    assert len(errors) == 1 and f"{input_name} must be finite" in errors[0]


@pytest.mark.parametrize("h", [0.0, -5e-5, math.nan, math.inf])
def test_non_positive_or_non_finite_steps_fail(hinf_fmu, h, step_run):
    dt = step_run[0].loop_period_s

    def calls(fmu):
        initialise(fmu)
        fmu.setReal([VR["reference"]], [1e-4])
        fmu.doStep(0.0, dt)
        before = fmu.getReal([VR["V"], VR["V_hat"]])
        with pytest.raises(FMICallException) as e:
            fmu.doStep(dt, h)
        assert e.value.status == ERROR
        assert fmu.getReal([VR["V"], VR["V_hat"]]) == before  # the state was not changed
        fmu.reset()  # the documented way on: fmi2Reset, then as new
        initialise(fmu)
        fmu.doStep(0.0, dt)

    errors = logged_errors(hinf_fmu, calls)
    assert len(errors) == 1 and "communicationStepSize must be finite and > 0" in errors[0]


def test_a_step_over_too_many_samples_fails(hinf_fmu, step_run):
    dt = step_run[0].loop_period_s

    def calls(fmu):
        initialise(fmu)
        with pytest.raises(FMICallException) as e:
            fmu.doStep(0.0, 1e6)  # 2e10 samples in one call
        assert e.value.status == ERROR
        fmu.reset()
        initialise(fmu)
        fmu.doStep(0.0, dt)

    errors = logged_errors(hinf_fmu, calls)
    assert len(errors) == 1 and "spans more than 1000000 samples" in errors[0]


def test_a_failing_sample_inside_a_long_step_leaves_the_state_unchanged(step_run, tmp_path):
    """x[k+1] = 2 x[k] + u overflows after some samples: a step over them fails at the first non-finite
    sample and undoes the samples before it, so the FMU state is as before the step."""
    from piezobench.testbench.scenario import scenario_from_mapping
    _, design, _ = step_run
    sc = scenario_from_mapping({
        "controllers": ["growing"], "duration_s": 0.01, "command": {"type": "step", "amplitude_um": 50.0},
        "controller": [{"name": "growing", "kind": "ss_discrete", "A": [[2.0]], "B": [[1.0]], "C": [[1.0]],
                        "D": [[0.0]]}]})
    fmu = export_controller_fmu(controller_plan(sc, "growing", design), tmp_path / "K.fmu")
    dt, huge = sc.loop_period_s, [1e290, 0.0]  # u = 1e296 um: 2^k u overflows within some tens of samples
    first_bad = []

    def regular(fmu):
        initialise(fmu)
        fmu.setReal([VR["reference"], VR["y_measured"]], huge)
        for k in range(100):
            try:
                fmu.doStep(k * dt, dt)
            except FMICallException:
                first_bad.append(k)
                return

    logged_errors(fmu, regular)
    j, = first_bad
    assert j >= 2  # samples 0 .. j-1 are finite: a step over j + 1 samples has some to undo

    def long_step(fmu):
        initialise(fmu)
        fmu.setReal([VR["reference"], VR["y_measured"]], huge)
        before = fmu.serializeFMUstate(fmu.getFMUstate())
        with pytest.raises(FMICallException) as e:
            fmu.doStep(0.0, (j + 1) * dt)
        assert e.value.status == ERROR
        after = fmu.serializeFMUstate(fmu.getFMUstate())
        # the payload after the 32-byte header: time, startTime, the state machine (now StepFailed), the data
        assert after[32:48] == before[32:48] and after[56:] == before[56:]

    errors = logged_errors(fmu, long_step)
    assert len(errors) == 1 and f"non-finite controller state or output at sample {j}" in errors[0]

    def shorter_step(fmu):  # the samples before the failing one, in one step
        initialise(fmu)
        fmu.setReal([VR["reference"], VR["y_measured"]], huge)
        fmu.doStep(0.0, j * dt)
        assert math.isfinite(fmu.getReal([VR["V"]])[0])

    assert logged_errors(fmu, shorter_step) == []


# ------------------------------------------------------------------------------------------
# a master's step pattern: the controller computes on the hits of its own clock
# ------------------------------------------------------------------------------------------

STOP_S = 0.1  # the 0.1 s run of issue 22, where OMSimulator's last step is 2.9e-15 s


def sample_inputs(k):
    """reference and y_measured (m) of sample k: steps up and down (canceller reversals), a lagging y."""
    r = 1e-4 if (k // 500) % 2 else 2e-5
    return [r, r * (1.0 - 0.995 ** (k % 500 + 1))]


def run_pattern(path, steps, dt):
    """Step a fresh controller through ``steps`` (t, h) pairs, the inputs of the sample at t set before each
    step, as a master that holds its inputs; returns (t + h, V, status) per step and the messages logged."""
    rows = []

    def calls(fmu):
        initialise(fmu)
        for t, h in steps:
            fmu.setReal([VR["reference"], VR["y_measured"]], sample_inputs(round(t / dt)))
            status = fmu.dll.fmi2DoStep(fmu.component, t, h, 0)  # the raw status
            rows.append((t + h, fmu.getReal([VR["V"]])[0], status))

    messages = logged_messages(path, calls)
    return rows, messages


def omsimulator_steps(dt, stop):
    """OMSimulator's fixed-step master: t += h each step, the last step shortened to hit ``stop``."""
    steps, t = [], 0.0
    while t < stop:
        h = min(dt, stop - t)
        steps.append((t, h))
        t += h
    return steps


def test_omsimulator_and_jittered_step_patterns_equal_the_regular_run(hinf_fmu, step_run):
    dt = step_run[0].loop_period_s
    n = round(STOP_S / dt)
    regular, _ = run_pattern(hinf_fmu, [(k * dt, dt) for k in range(n)], dt)
    V_regular = [V for _, V, _ in regular]
    assert np.ptp(V_regular) > 1.0  # the command does move

    oms = omsimulator_steps(dt, STOP_S)
    assert len(oms) == n + 1 and 0.0 < oms[-1][1] < 1e-12  # the pattern of issue 22: 2.9e-15 s at the end
    rows, messages = run_pattern(hinf_fmu, oms, dt)
    assert messages == [] and all(status == 0 for *_, status in rows)  # fmi2OK everywhere, nothing logged
    assert [V for _, V, _ in rows[:n]] == V_regular  # bit for bit: the same samples on the same inputs
    assert rows[-1][1] == V_regular[-1]  # the shortened step computes no sample: V held
    assert rows[-1][0] == STOP_S

    # jitter: every communication point off k dt by up to 8 ulps either way (a master adding h, or
    # computing t from another time base); the steps are the differences
    rng = np.random.default_rng(22)
    points = [k * dt for k in range(n + 1)]
    points = [points[0]] + [float(t + rng.integers(-8, 9) * np.spacing(t)) for t in points[1:]]
    jittered = [(a, b - a) for a, b in zip(points, points[1:])]
    assert any(h != dt for _, h in jittered)
    rows, messages = run_pattern(hinf_fmu, jittered, dt)
    assert messages == [] and all(status == 0 for *_, status in rows)
    assert [V for _, V, _ in rows] == V_regular


def test_a_master_summing_its_time_drifts_and_still_gets_one_sample_a_step(hinf_fmu, step_run):
    """A master that sums t += T (ecos, OMSimulator) drifts off the controller's clock startTime + k T; the
    controller still computes one sample a step, the regular run's, bit for bit.

    From t = 0 the drift reaches the time-based rule's 1e-4 T after 2.27e7 steps at 20 kHz (t = 1136 s,
    where the old rule first computed two samples in one step): too long for fmpy. The drift is the
    rounding of each t + T, ulp(t) wide, so the run starts at startTime = 2^15 s, where ulp(t) = 7.3e-12 s:
    T = 5e-5 s rounds to 6871948 ulps there, 0.33 ulp = 2.37e-12 s too long, the same in every step while
    t stays in [2^15, 2^16). The summed time runs ahead of startTime + k T by k 2.37e-12 s and passes
    1e-4 T = 5e-9 s at step 2106; 4000 steps take it to 1.9e-4 T."""
    dt, start, n = step_run[0].loop_period_s, 2.0 ** 15, 4000
    assert (start + dt) - start - dt == pytest.approx(2.3748725628733834e-12, rel=1e-9)
    summed = [start]
    for _ in range(n):
        summed.append(summed[-1] + dt)
    drift = np.array(summed) - (start + np.arange(n + 1) * dt)
    assert drift[2105] < 1e-4 * dt < drift[2107] and drift[-1] > 1.8e-4 * dt

    def run(points):
        V = []

        def calls(fmu):
            initialise(fmu, start)
            for k in range(n):
                fmu.setReal([VR["reference"], VR["y_measured"]], sample_inputs(k))
                assert fmu.dll.fmi2DoStep(fmu.component, points[k], dt, 0) == 0
                V.append(fmu.getReal([VR["V"]])[0])

        assert logged_messages(hinf_fmu, calls) == []
        return V

    regular = run([start + k * dt for k in range(n)])
    assert np.ptp(regular) > 1.0
    assert run(summed) == regular  # every step, bit for bit


def test_a_communication_point_off_the_fmu_time_by_more_than_the_clock_allows_fails(hinf_fmu, step_run):
    """check_step's tolerance for the controller: an eighth of CTRL_SAMPLE_RTOL T (6.25e-10 s at 20 kHz), not
    the default 1e-9 (1 + |t|) s, which would let one call move the clock by 1e-3 T at t = 50 s."""
    dt = step_run[0].loop_period_s

    def calls(fmu):
        initialise(fmu, 50.0)
        fmu.doStep(50.0, dt)
        fmu.doStep(50.0 + dt + 5e-10, dt)  # within 1e-5 T
        with pytest.raises(FMICallException):
            fmu.doStep(50.0 + 2 * dt + 5e-10 + 1e-9, dt)  # accepted before (< 5.1e-8 s), 2e-5 T now

    errors = logged_errors(hinf_fmu, calls)
    assert len(errors) == 1 and "does not match the FMU time" in errors[0]


def test_sub_steps_compute_on_the_sample_hits_and_hold_between(hinf_fmu, step_run):
    """Four steps a sample (t = (4k + j) dt / 4): the sample is computed in the step that starts at it and V
    is held over the other three, so V at every sample point is the regular run's."""
    dt = step_run[0].loop_period_s
    n = 400
    regular, _ = run_pattern(hinf_fmu, [(k * dt, dt) for k in range(n)], dt)
    quarter = [(i * dt / 4, dt / 4) for i in range(4 * n)]
    rows, messages = run_pattern(hinf_fmu, quarter, dt)
    assert messages == [] and all(status == 0 for *_, status in rows)
    V = np.array([V for _, V, _ in rows]).reshape(n, 4)
    assert np.all(V == V[:, :1])  # held between the hits
    assert list(V[:, 0]) == [V for _, V, _ in regular]


def test_a_step_within_rounding_of_the_period_is_accepted(hinf_fmu, step_run):
    dt = step_run[0].loop_period_s

    def calls(fmu):
        initialise(fmu)
        t = 0.0
        for k in range(1, 1001):  # steps as differences of k / fs, as a master that counts samples
            h = k * dt - (k - 1) * dt
            fmu.doStep(t, h)
            t += h

    assert logged_errors(hinf_fmu, calls) == []


def test_wrong_state_and_wrong_variable(hinf_fmu, step_run):
    dt = step_run[0].loop_period_s

    def calls(fmu):
        for call, args in ((fmu.doStep, (0.0, dt)),):  # before initialisation
            with pytest.raises(FMICallException):
                call(*args)
        initialise(fmu)
        for call, args in ((fmu.setReal, ([VR["V"]], [1.0])),          # an output
                           (fmu.setReal, ([VR["loop_period"]], [1.0])),  # a calculated parameter
                           (fmu.setReal, ([99], [1.0])),                 # unknown value reference
                           (fmu.doStep, (1.0, dt)),                      # wrong communication point
                           (fmu.enterInitializationMode, ())):
            with pytest.raises(FMICallException) as e:
                call(*args)
            assert e.value.status == ERROR
        fmu.doStep(0.0, dt)
        fmu.terminate()
        with pytest.raises(FMICallException):
            fmu.doStep(dt, dt)

    errors = logged_errors(hinf_fmu, calls)
    assert len(errors) == 7
    assert "not allowed in state Instantiated" in errors[0]
    assert "cannot be set" in errors[1] and "unknown value reference 99" in errors[3]
    assert "currentCommunicationPoint" in errors[4] and "not allowed in state Terminated" in errors[6]


# ------------------------------------------------------------------------------------------
# the C side: valgrind, step cost
# ------------------------------------------------------------------------------------------

def _driver(tmp_path, fmu_path):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    driver = tmp_path / "controller_driver"
    subprocess.run([cc, "-std=c99", "-O2", "-g", "-Wall", "-Wextra", "-Werror", "-I", str(fmi2_headers_dir()),
                    str(SRC / "driver" / "controller_driver.c"), "-o", str(driver), "-ldl"], check=True)
    unzipped = extract(str(fmu_path), str(tmp_path / "unzipped"))
    md = read_model_description(str(fmu_path))
    return driver, str(Path(unzipped) / "binaries" / "linux64" / "BimorphController.so"), md.guid


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_valgrind_clean(hinf_fmu, step_run, tmp_path):
    driver, lib, guid = _driver(tmp_path, hinf_fmu)
    proc = subprocess.run(["valgrind", "--leak-check=full", "--errors-for-leak-kinds=definite", "--error-exitcode=99",
                           str(driver), lib, guid, repr(step_run[0].loop_period_s), "leak", "2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "ok rounds=2" in proc.stdout
    assert "ERROR SUMMARY: 0 errors" in proc.stderr
    assert "definitely lost" not in proc.stderr or re.search(r"definitely lost: 0 bytes", proc.stderr)


def test_c_step_cost(hinf_fmu, step_run, tmp_path):
    """fmi2SetReal (2 inputs) + fmi2DoStep + fmi2GetReal from C: far below the 50 us loop period."""
    driver, lib, guid = _driver(tmp_path, hinf_fmu)
    out = subprocess.run([str(driver), lib, guid, repr(step_run[0].loop_period_s), "bench", "200000"],
                         capture_output=True, text=True, check=True, timeout=120).stdout.split()
    assert int(out[0]) == 200000 and math.isfinite(float(out[2]))
    assert float(out[1]) / 200000 < 5e-6


def test_c_master_summing_its_time_over_23e6_steps(hinf_fmu, step_run, tmp_path):
    """The drift of the review, at full length from C: 2.3e7 steps of 50 us (1150 s) from t = 0, one
    instance at t = k h, one at t += h. The summed time passes 1e-4 T ahead at step 22,716,865, where the
    time-based rule alone first computed two samples in one step (V differed from there on); now V is
    the same, bit for bit, at every step."""
    driver, lib, guid = _driver(tmp_path, hinf_fmu)
    out = subprocess.run([str(driver), lib, guid, repr(step_run[0].loop_period_s), "drift", "23000000"],
                         capture_output=True, text=True, check=True, timeout=300).stdout.split()
    steps, first_differing, drift = int(out[0]), int(out[1]), float(out[2])
    assert (steps, first_differing) == (23000000, -1)
    assert drift > 1e-4  # in periods: past the time-based rule's tolerance


# ------------------------------------------------------------------------------------------
# the command line
# ------------------------------------------------------------------------------------------

def test_cli_export_controller(capsys, tmp_path):
    assert main(["export-controller", "pi_double_lead", "-o", str(tmp_path / "K.fmu")]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "K.fmu")
    assert validate_fmu(str(tmp_path / "K.fmu")) == []


@pytest.mark.parametrize("argv, words", [
    (["export-controller", "no_such", "-o", "K.fmu"], "unknown controller 'no_such'"),
    (["export-controller", "hinf_cancel", "--scenario", "/no/such.toml", "-o", "K.fmu"], "/no/such.toml"),
    (["export-controller", "hinf_cancel"], "-o/--output"),
])
def test_cli_export_controller_bad_input(capsys, argv, words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err


def test_the_canceller_exports_from_the_design_model_s_own_table(step_run, tmp_path):
    # an identified design model has one Everett table and no FE densities: the canceller needs only that
    # table, its dead-band and memory capacity, and gives the same FMU as with the densities present
    sc, design, _ = step_run
    identified = dataclasses.replace(design, model=dataclasses.replace(design.model, densities={}))
    guids = [read_model_description(str(export_controller_fmu(controller_plan(sc, "hinf_cancel", d),
                                                              tmp_path / f"{i}.fmu"))).guid
             for i, d in enumerate((design, identified))]
    assert guids[0] == guids[1]


def test_a_controller_behind_the_prandtl_ishlinskii_canceller_is_not_exported(step_run):
    """The controller FMU carries the Preisach canceller only: a plan behind another one is refused, naming the
    option; behind none it is the bare controller."""
    from piezobench.errors import FmuBuildError
    from piezobench.testbench.kinds.hinf_cancel import HinfOptions
    sc, design, _ = step_run
    behind_pi = dataclasses.replace(sc, controller_options=(("hinf_cancel", HinfOptions(canceller="prandtl_ishlinskii")),))
    with pytest.raises(FmuBuildError, match=r"controller_options\.hinf_cancel\.canceller"):
        controller_plan(behind_pi, "hinf_cancel", design)
    bare = dataclasses.replace(sc, controller_options=(("hinf_cancel", HinfOptions(canceller="none")),))
    assert controller_plan(bare, "hinf_cancel", design).canceller is None
