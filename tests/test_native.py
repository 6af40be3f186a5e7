"""The native loop engine (testbench/native.py, fmus/src/native/loop.c) against the python engine.

Tolerance: none. The compiled loop does the Python blocks' floating-point operations in their order
(-std=c99: no fused multiply-adds), the plant is the FMU's own C sources compiled with the FMU's
flags, and the noise is drawn from the sensor's own generator: every column must be equal bit for
bit (``check_exact``), so any difference is a port that went out of step.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from piezobench.errors import ScenarioError
from piezobench.models.reference import ReferencePlant
from piezobench.testbench import native, runner
from piezobench.testbench.blocks import Amplifier, Sensor
from piezobench.testbench.cosim import LOOP_COLUMNS, FmuPlant, Loop, loop_frame
from piezobench.testbench.native import NativeLoop, NativeUnavailable, make_loop, why_not_native
from piezobench.testbench.truth import build_truth

DT = 5e-5  # 20 kHz


def _rich_reference(n):
    """A 100 um step at 5 ms, then a 20 Hz sine over 100-500 um from 50 ms: reversals and minor loops."""
    t = np.arange(n) * DT
    r = np.where(t >= 0.005, 100.0, 0.0)
    late = t >= 0.05
    r[late] = 300.0 + 200.0 * np.sin(2 * np.pi * 20.0 * (t[late] - 0.05))
    return r


@pytest.fixture
def fmu(plant_fmu_path, default_design):
    with FmuPlant(plant_fmu_path, hysteresis=default_design.plant.hysteresis) as plant:
        yield plant


def _both(fmu, design, name, r, delay=0, chunk=None, amplifier=None, sensor=None, bounds=(np.inf, np.inf),
          segments=None):
    """The same run on both engines: (python frame, native frame, python loop, native loop)."""
    frames, loops = [], []
    for cls in (Loop, NativeLoop):
        amp = Amplifier(DT, **(amplifier or {}))
        loop = cls(fmu, design.controller(name, amp), Sensor(DT, len(r), **(sensor or {})), amp, DT, delay,
                   max_abs_y_um=bounds[0], max_abs_V_eff_V=bounds[1])
        chunks, k = [], 0
        for n in segments or [len(r)]:
            loop.advance(r[k:k + n], n, chunks.append, chunk)
            k += n
        frames.append(loop_frame(chunks, loop))
        loops.append(loop)
    return (*frames, *loops)


@pytest.mark.parametrize("name", ["hinf_cancel", "pi_double_lead", "open_loop", "cancel_only"])
def test_native_equals_python_bit_for_bit(fmu, default_design, name):
    python, compiled, _, _ = _both(fmu, default_design, name, _rich_reference(3000))
    assert list(compiled.columns) == list(LOOP_COLUMNS)
    pd.testing.assert_frame_equal(compiled, python, check_exact=True)


@pytest.mark.parametrize("delay", [0, 2])
def test_slew_limited_canceller_delay_chunks_and_segments_bit_for_bit(fmu, default_design, delay):
    # a slew limit makes the canceller step its own amplifier model (memory restored and moved to the
    # applied voltage); a sensor with bandwidth, coarse resolution and strong noise; chunks of 7 and
    # segments of 333, 1, 866 samples: the states carry over exactly as in the python loop
    r = _rich_reference(1200)
    python, compiled, _, _ = _both(fmu, default_design, "hinf_cancel", r, delay, chunk=7,
                                   amplifier=dict(slew_V_per_s=2e4, max_V=55.0),
                                   sensor=dict(bandwidth_hz=3000.0, resolution_um=0.5, noise_rms_um=0.4, seed=7),
                                   segments=[333, 1, 866])
    assert (python.V_V.diff().abs() > 0.999).any()  # the slew limit (1 V per sample) is reached
    pd.testing.assert_frame_equal(compiled, python, check_exact=True)


def test_the_bound_check_stops_both_engines_in_the_same_block(fmu, default_design):
    # |y| <= 50 um is left during the 100 um step: both stop at the end of the same 256-sample block
    python, compiled, loop_py, loop_c = _both(fmu, default_design, "pi_double_lead", _rich_reference(3000),
                                              chunk=300, bounds=(50.0, np.inf))
    assert loop_py.unbounded_at_s is not None and loop_c.unbounded_at_s == loop_py.unbounded_at_s
    assert loop_c.samples == loop_py.samples < 3000
    pd.testing.assert_frame_equal(compiled, python, check_exact=True)


def test_a_used_up_noise_sequence_is_refused_before_running(fmu, default_design):
    loop = NativeLoop(fmu, default_design.controller("open_loop"), Sensor(DT, 10), Amplifier(DT), DT)
    with pytest.raises(ValueError, match="noise sequence has 10 samples"):
        loop.advance(np.zeros(11), 11, lambda chunk: None)


class _UserController:
    """A user's own Python block: only the python engine can step it."""

    def reset(self):
        pass

    def step(self, r_um, y_meas_um):
        return 0.0


def test_what_cannot_go_native_says_why(fmu, default_design):
    amp, sensor = Amplifier(DT), Sensor(DT, 100)
    assert why_not_native(fmu, default_design.controller("hinf_cancel", amp), sensor, amp) is None
    assert "controller is a _UserController" in why_not_native(fmu, _UserController(), sensor, amp)
    reference = ReferencePlant(build_truth(default_design.plant))
    assert "plant is a ReferencePlant" in why_not_native(reference, default_design.controller("open_loop"), sensor, amp)
    behind_pi = default_design.controller("hinf_cancel", amp, "prandtl_ishlinskii")
    assert why_not_native(fmu, behind_pi, sensor, amp) == ("the canceller is a PrandtlIshlinskiiCanceller: the native "
                                                           "engine ports only the Preisach canceller (HysteresisCanceller)")
    assert why_not_native(fmu, default_design.controller("hinf_cancel", amp, "none"), sensor, amp) is None


def test_a_foreign_fmu_runs_on_python_with_one_line(tmp_path, capsys, fmu, default_design, monkeypatch):
    # an FMU that is not piezobench's plant: a notice, then the python loop; demanded, an error (exit 2)
    from piezobench.fmus.export import export_passthrough_fmu
    passthrough = FmuPlant(export_passthrough_fmu(tmp_path / "p.fmu"), hysteresis=None, input_name="u",
                           output_name="y", require_effective_input=False)
    monkeypatch.setattr(native, "_NOTICED", set())
    args = (passthrough, default_design.controller("open_loop"), Sensor(DT, 10), Amplifier(DT), DT, 0)
    assert type(make_loop("native", *args)) is Loop
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["engine native: the plant FMU p.fmu is not piezobench's BimorphPlant; this run runs on python"]
    with pytest.raises(NativeUnavailable, match="^engine native: the plant FMU p.fmu"):
        make_loop("native", *args, demanded=True)
    assert type(make_loop("python", *args)) is Loop
    passthrough.close()


def test_the_engine_key_is_parsed_with_the_schema(tmp_path):
    from piezobench.testbench.scenario import load_scenarios
    base = 'name = "s"\ncontrollers = ["open_loop"]\n[command]\ntype = "step"\namplitude_um = 10.0\n'
    good = tmp_path / "good.toml"
    good.write_text(base + '[loop]\nengine = "native"\n')
    assert load_scenarios([good])[0].loop.engine == "native"
    bad = tmp_path / "bad.toml"
    bad.write_text(base + '[loop]\nengine = "fast"\n')
    with pytest.raises(ScenarioError, match=r"bad.toml.*loop\.engine"):
        load_scenarios([bad])


# ------------------------------------------------------------------------------------------
# the shipped suites on both engines
# ------------------------------------------------------------------------------------------

#: Longest record compared per run, s: the realistic and extra sines last 2-3 s; their first 0.6 s hold
#: the step, the first periods and reversals of every branch (the full runs are bench/native_loop.py's).
_COMPARED_S = 0.6


def _suite_both_ways(suite: str, max_s: float | None) -> None:
    scenarios = runner.load([suite])
    if max_s is not None:  # shortened: an explicit duration_s (a step then is not extended either)
        scenarios = [replace(sc, duration_s=min(sc.duration_s, max_s), duration_explicit=True)
                     if sc.duration_s > max_s else sc for sc in scenarios]
    runs = runner.plan(scenarios)
    runner.design(runs)
    runner.build(runs)
    for run in runs:
        series = []
        for engine in ("python", "native"):
            sc = replace(run.scenario, loop=replace(run.scenario.loop, engine=engine))
            one = runner.Run(sc, run.controller, run.design, run.fmu_path, run.truth, bounds=run.bounds,
                             fmu_parameters=run.fmu_parameters, engine_demanded=True)
            series.append(runner._loop(one)["series"])
        pd.testing.assert_frame_equal(series[1], series[0], check_exact=True, obj=run.label)


@pytest.mark.slow
def test_the_paper_suite_is_the_same_on_both_engines():
    _suite_both_ways("paper", None)  # full length


@pytest.mark.slow
@pytest.mark.parametrize("suite", ["realistic", "extra"])
def test_the_realistic_and_extra_suites_are_the_same_on_both_engines(suite):
    _suite_both_ways(suite, _COMPARED_S)


# ------------------------------------------------------------------------------------------
# the command line: the scenario key is a preference, --engine native a demand
# ------------------------------------------------------------------------------------------

_SCENARIO = ('name = "s"\ncontrollers = ["open_loop"]\nduration_s = 0.01\n[command]\ntype = "step"\n'
             'amplitude_um = 10.0\n[loop]\nengine = "native"\n[output]\ntime_series = "none"\n')


@pytest.mark.slow
def test_cli_engine_native_is_demanded_and_the_key_falls_back(tmp_path, capsys, monkeypatch, default_design):
    from piezobench.testbench.cli import main
    (tmp_path / "s.toml").write_text(_SCENARIO)
    assert main(["run", str(tmp_path / "s.toml"), "--engine", "native", "--out", str(tmp_path / "a"), "--quiet"]) == 0

    def unavailable(path):
        raise NativeUnavailable("the plant FMU x.fmu carries no C sources (['model.c'])")
    monkeypatch.setattr(native, "library", unavailable)
    monkeypatch.setattr(native, "_NOTICED", set())
    capsys.readouterr()
    assert main(["run", str(tmp_path / "s.toml"), "--engine", "native", "--out", str(tmp_path / "b"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--engine native: s__open_loop: the plant FMU x.fmu carries no C sources" in err[0]
    # the key alone: one line, and the run on python
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "c"), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["engine native: the plant FMU x.fmu carries no C sources (['model.c']); this run runs on python"]


def test_a_sweep_goes_native_when_every_controller_can(tmp_path, default_design, plant_fmu_path):
    from piezobench.errors import UsageError
    from piezobench.fmus.export import export_passthrough_fmu
    from piezobench.testbench.sweep import sweep_engine
    from piezobench.testbench.sweepfile import load_sweep
    from piezobench.testbench.catalog import shipped
    sweep = load_sweep(shipped().sweep_file("robustness_step", "test"), 2)
    design = runner.design_of(sweep.scenario)
    assert sweep_engine(sweep, design, plant_fmu_path) == "native"
    assert sweep_engine(sweep, design, plant_fmu_path, "python") == "python"
    foreign = export_passthrough_fmu(tmp_path / "p.fmu")
    said = []
    assert sweep_engine(sweep, design, foreign, None, said.append) == "python"
    assert said == ["engine python: hinf_cancel: the plant FMU p.fmu is not piezobench's BimorphPlant"]
    with pytest.raises(UsageError, match="--engine native: hinf_cancel: the plant FMU p.fmu"):
        sweep_engine(sweep, design, foreign, "native")
