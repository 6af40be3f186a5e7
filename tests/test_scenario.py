"""Tests of testbench.scenario: the paper scenarios, defaults, command shapes and validation messages."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from piezobench.testbench import kinds
from piezobench.testbench.scenario import (
    DEFAULT_REACH_UM,
    Command,
    ScenarioError,
    load_scenario,
    load_scenarios,
    scenario_from_mapping,
    validate,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper"
MINIMAL = '[command]\ntype = "sine"\namplitude_um = 100\nfrequency_hz = 1\n'


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(tmp_path: Path, text: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(tmp_path / "case.toml") + ": ")
    assert ": found " in message and ", expected " in message
    return info.value


# ------------------------------------------------------------------ the shipped scenarios


def test_paper_scenarios_load():
    scenarios = {s.name: s for s in load_scenarios(PAPER)}
    assert set(scenarios) == {"step_100um", "sine_1hz", "sine_10hz"}
    for s in scenarios.values():
        assert s.controllers == ("hinf_cancel", "pi_double_lead", "open_loop")
        assert s.command.range_um == pytest.approx(100.0)
        assert s.loop_rate_hz == 20000.0
        # the step starts from rest at 0 um; the sines run 100 um above the remanence floor
        low = 0.0 if s.command.type == "step" else 10.0
        assert s.command.min_um == low and s.command.max_um == pytest.approx(low + 100.0)
    assert scenarios["step_100um"].duration_s == pytest.approx(0.1)
    assert scenarios["sine_1hz"].duration_s == pytest.approx(3.0)
    assert scenarios["sine_10hz"].duration_s == pytest.approx(0.3)


def test_all_shipped_scenarios_load():
    # data/ folders hold the example actuators' beam files, sweeps/ the sweep files: not scenarios
    folders = sorted({p.parent for p in (ROOT / "scenarios").rglob("*.toml")
                      if "data" not in p.parent.parts and p.parent.name != "sweeps"})
    names = [s.name for s in load_scenarios(folders)]
    assert {"staircase", "triangle_5hz", "fe_gain", "custom_pi"} <= set(names)


def test_folder_expansion_is_sorted_and_stops_at_first_error(tmp_path):
    write(tmp_path, MINIMAL, "b.toml")
    write(tmp_path, MINIMAL, "a.toml")
    assert [s.name for s in load_scenarios(tmp_path)] == ["a", "b"]
    write(tmp_path, MINIMAL.replace("frequency_hz", "frequency"), "c.toml")
    with pytest.raises(ScenarioError, match="c.toml: command.frequency: .*'frequency_hz'"):
        load_scenarios([tmp_path])


# ------------------------------------------------------------------ defaults


def test_minimal_scenario_defaults(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL))
    assert s.name == "case"
    assert s.controllers == kinds.default_ids() == ("hinf_cancel", "pi_double_lead", "open_loop")
    assert s.loop_rate_hz == 20000.0
    assert s.duration_s == pytest.approx(3.0)  # start 0 + (1 settle + 2 steady) periods / 1 Hz
    assert (s.sensor.noise_rms_um, s.sensor.resolution_um, s.sensor.seed, s.sensor.bandwidth_hz) == (0.05, 0.1, 1, None)
    assert (s.amplifier.min_V, s.amplifier.max_V, s.amplifier.slew_V_per_s) == (0.0, 60.0, None)
    assert (s.plant.modes, s.plant.hysteresis, s.plant.gain_reading) == (4, True, "measured")
    assert (s.plant.design.modes, s.plant.design.preisach_data, s.plant.design.perturbation_um) == (2, "holdout20", 3.1)
    assert (s.scoring.settling_band_pct, s.scoring.steady_periods, s.scoring.settle_periods) == (2.0, 2, 1)
    assert (s.output.time_series, s.output.decimate) == ("csv", 1)
    assert s.flags == ()
    assert s.scenario_hash == hashlib.sha256((tmp_path / "case.toml").read_bytes()).hexdigest()


def test_step_defaults(tmp_path):
    s = load_scenario(write(tmp_path, '[command]\ntype = "step"\namplitude_um = 50\n'))
    assert s.command.start_s == 0.005
    assert s.duration_s == 0.1


def test_periodic_duration_follows_start_and_periods(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL.replace("frequency_hz = 1", "frequency_hz = 10\nstart_s = 0.05")
                            + "[scoring]\nsteady_periods = 3\nsettle_periods = 2\n"))
    assert s.duration_s == pytest.approx(0.05 + 5 / 10)


def test_custom_controllers_join_the_default_list(tmp_path):
    text = MINIMAL + '[[controller]]\nname = "mine"\nkind = "tf"\nnum = [1.0]\nden = [1.0, 1.0]\n'
    s = load_scenario(write(tmp_path, text))
    assert s.controllers == kinds.default_ids() + ("mine",)
    assert s.controller_spec("mine").den == (1.0, 1.0)
    assert s.controller_spec("open_loop") is None


def test_exact_preisach_is_flagged(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL + '[plant.design]\npreisach_data = "exact"\n'))
    assert any("inverse crime" in f for f in s.flags)


def test_to_dict_is_json_and_complete(tmp_path):
    s = load_scenario(ROOT / "scenarios" / "extra" / "custom_pi.toml")
    d = json.loads(json.dumps(s.to_dict()))
    assert d["command"]["frequency_hz"] == 1.0
    assert d["controllers"] == ["hinf_cancel", "my_integrator", "my_integrator_cancel"]
    assert d["custom_controllers"][1]["cancel"] is True
    assert d["scenario_hash"] == s.scenario_hash
    assert d["plant"]["design"]["preisach_data"] == "holdout20"
    assert d["controller_options"] == [
        ["hinf_cancel", {"order": 7, "eps_e": 1e-3, "eps_u": 0.05, "weights": "derived", "canceller": "preisach"}],
        ["hinf_robust", {"mode1_low_pct": 13.0, "effort_corner_ratio": 2.0}],
        ["pi_double_lead", {"crossover_per_first_mode": 1.1, "phase_margin_deg": 30.0, "pi_ratio": 1.5,
                            "delay_samples": 1}],
        ["cancel_only", {"canceller": "preisach"}]]


def test_scenario_from_mapping():
    s = scenario_from_mapping({"command": {"type": "step", "amplitude_um": 10.0}}, name="inline")
    assert s.name == "inline" and s.command.amplitude_um == 10.0


# ------------------------------------------------------------------ commands


def test_sine_starts_at_offset_with_zero_slope_and_peaks_at_half_period():
    c = Command(type="sine", amplitude_um=100.0, offset_um=5.0, frequency_hz=2.0)
    t = np.array([0.0, 1e-6, 0.25, 0.125, 0.5])
    r = c.reference(t)
    assert r[0] == 5.0
    assert (r[1] - r[0]) / 1e-6 == pytest.approx(0.0, abs=1e-2)
    assert r[2] == pytest.approx(105.0)
    assert r[3] == pytest.approx(55.0)
    assert r[4] == pytest.approx(5.0)
    assert c.range_um == 100.0


def test_triangle_shape():
    c = Command(type="triangle", amplitude_um=80.0, frequency_hz=1.0, start_s=0.1)
    r = c.reference(np.array([0.0, 0.1, 0.35, 0.6, 0.85, 1.1]))
    np.testing.assert_allclose(r, [0.0, 0.0, 40.0, 80.0, 40.0, 0.0], atol=1e-9)


def test_step_pulse_and_staircase():
    step = Command(type="step", amplitude_um=100.0, start_s=0.01, duration_s=0.02)
    np.testing.assert_allclose(step.reference(np.array([0.0, 0.01, 0.029, 0.03])), [0, 100, 100, 0])
    stairs = Command(type="staircase", levels_um=(10.0, 30.0, 20.0), dwell_s=0.1, offset_um=1.0)
    np.testing.assert_allclose(stairs.reference(np.array([0.0, 0.15, 0.25, 0.5])), [11, 31, 21, 21])
    assert stairs.range_um == 20.0  # starts at t = 0 on the first level: the offset is never reached


def test_csv_command(tmp_path):
    (tmp_path / "cmd.csv").write_text("time_s,position_um\n0,0\n0.1,50\n0.2,10\n")
    s = load_scenario(write(tmp_path, '[command]\ntype = "csv"\nfile = "cmd.csv"\n'))
    np.testing.assert_allclose(s.command.reference(np.array([0.05, 0.1, 0.15, 0.3])), [25, 50, 30, 10])
    assert s.duration_s == pytest.approx(0.2)
    assert s.command.range_um == 50.0
    assert s.command.file_sha256 == hashlib.sha256((tmp_path / "cmd.csv").read_bytes()).hexdigest()
    assert "samples_time_s" not in s.to_dict()["command"]


@settings(max_examples=50, deadline=None)
@given(kind=st.sampled_from(["sine", "triangle"]), amplitude=st.floats(1.0, 500.0), offset=st.floats(0.0, 300.0),
       f=st.floats(0.1, 200.0), t=st.lists(st.floats(0.0, 20.0), min_size=1, max_size=20))
def test_periodic_reference_stays_in_its_range(kind, amplitude, offset, f, t):
    c = Command(type=kind, amplitude_um=amplitude, offset_um=offset, frequency_hz=f)
    r = c.reference(np.array(t))
    assert np.all(r >= c.min_um - 1e-9) and np.all(r <= c.max_um + 1e-9)


# ------------------------------------------------------------------ validation messages


@pytest.mark.parametrize("text, key, fragment", [
    (MINIMAL.replace("amplitude_um", "amplitude"), "command.amplitude", "'amplitude_um' (the unit um"),
    (MINIMAL.replace("amplitude_um", "amplitude_mm"), "command.amplitude_mm", "unit 'mm', expected 'amplitude_um'"),
    (MINIMAL.replace("amplitude_um", "amplitud_um"), "command.amplitud_um", "'amplitude_um' (closest valid key)"),
    (MINIMAL + "[sensor]\nnoise_rms_um = 0.1\nresolutoin_um = 0.1\n", "sensor.resolutoin_um", "'resolution_um'"),
    ("loop_rate = 10000\n" + MINIMAL, "loop_rate", "'loop_rate_hz'"),
    ("contollers = ['open_loop']\n" + MINIMAL, "contollers", "'controllers' (closest"),
    (MINIMAL + "[plant.design]\npreisach = 'exact'\n", "plant.design.preisach", "'preisach_data'"),
    (MINIMAL + "[sensor]\nnoise = 0.1\n", "sensor.noise", "'noise_rms_um' (closest valid key)"),
    (MINIMAL.replace('"sine"', '"step"'), "command.frequency_hz", "a step command does not use"),
])
def test_unknown_keys_suggest_the_valid_key(tmp_path, text, key, fragment):
    error = error_of(tmp_path, text)
    assert error.key == key
    assert fragment in str(error)


@pytest.mark.parametrize("text, key, fragment", [
    (MINIMAL.replace("100", "true"), "command.amplitude_um", "found true (boolean), expected a number"),
    (MINIMAL.replace("100", '"100"'), "command.amplitude_um", "(string), expected a number"),
    (MINIMAL + "[plant]\nmodes = 2.0\n", "plant.modes", "found 2.0 (float), expected an integer"),
    (MINIMAL + "[plant]\nhysteresis = 1\n", "plant.hysteresis", "expected a boolean"),
    (MINIMAL + "[plant]\ngain_reading = 'FE'\n", "plant.gain_reading", "one of fe, measured"),
    ("controllers = 'open_loop'\n" + MINIMAL, "controllers", "array of controller ids"),
    ("sensor = 3\n" + MINIMAL, "sensor", "expected a table"),
    (MINIMAL.replace('"sine"', '"sinus"'), "command.type", "('sine'?)"),
    (MINIMAL + "[plant]\nfrequencies_hz = [100, 'x']\n", "plant.frequencies_hz[1]", "a finite number"),
])
def test_wrong_types(tmp_path, text, key, fragment):
    error = error_of(tmp_path, text)
    assert error.key == key
    assert fragment in str(error)


@pytest.mark.parametrize("text, key", [
    ("description = 'no command'\n", "command"),
    ('[command]\namplitude_um = 1\n', "command.type"),
    ('[command]\ntype = "sine"\namplitude_um = 100\n', "command.frequency_hz"),
    ('[command]\ntype = "staircase"\nlevels_um = [1.0]\n', "command.dwell_s"),
    (MINIMAL + '[[controller]]\nname = "x"\n', "controller[0].kind"),
    (MINIMAL + '[[controller]]\nname = "x"\nkind = "tf"\nnum = [1.0]\n', "controller[0].den"),
])
def test_missing_required_keys(tmp_path, text, key):
    error = error_of(tmp_path, text)
    assert error.key == key
    assert "missing required key" in str(error)


@pytest.mark.parametrize("text, key, fragment", [
    ("duration_s = 0\n" + MINIMAL, "duration_s", "a value in (0, 3600] s"),
    ("loop_rate_hz = -5\n" + MINIMAL, "loop_rate_hz", "a value in [1000, 1e+06] Hz"),
    (MINIMAL.replace("frequency_hz = 1", "frequency_hz = 0"), "command.frequency_hz", "a value in (0, 100000] Hz"),
    ("loop_rate_hz = 2000\n" + MINIMAL.replace("frequency_hz = 1", "frequency_hz = 1000"), "command.frequency_hz",
     "below half the loop rate (1000 Hz)"),
    (MINIMAL + "[sensor]\nbandwidth_hz = 10000\n", "sensor.bandwidth_hz", "below half the loop rate"),
    (MINIMAL.replace("100", "900"), "command.amplitude_um", f"at most {DEFAULT_REACH_UM:g} um"),
    (MINIMAL + "offset_um = -1\n", "command.offset_um", "a command down to -1 um"),
    ('[command]\ntype = "step"\namplitude_um = -10\n', "command.amplitude_um", "a command down to -10 um"),
    ('[command]\ntype = "staircase"\nlevels_um = [10, 1000]\ndwell_s = 0.1\n', "command.levels_um", "up to 1000 um"),
    ("duration_s = 1.5\n" + MINIMAL, "duration_s", "at least 3 s"),
    (MINIMAL + "[amplifier]\nmin_V = 10\nmax_V = 5\n", "amplifier.max_V", "more than amplifier.min_V"),
    ('duration_s = 60.01\n[command]\ntype = "step"\namplitude_um = 10\n', "duration_s",
     "at most 1200000 samples (60 s at this rate): a step's record is kept whole"),
    (MINIMAL + '[output]\ntime_series = "parquet"\n', "output.time_series", "one of csv, none"),
    (MINIMAL + "[output]\ndecimate = 0\n", "output.decimate", "a value in [1, 7.2e+07]"),
    (MINIMAL + "[output]\ndecimate = 2.0\n", "output.decimate", "an integer"),
    (MINIMAL + "[plant]\nmodes = 3\nfrequencies_hz = [100, 600]\n", "plant.frequencies_hz", "one per mode"),
    ("controllers = ['hinf_cancel', 'pi_dobule_lead']\n" + MINIMAL, "controllers[1]", "('pi_double_lead'?)"),
    ("controllers = ['open_loop', 'open_loop']\n" + MINIMAL, "controllers[1]", "each controller listed once"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "tf"\nnum = [1.0, 0.0, 0.0]\nden = [1.0, 1.0]\n',
     "controller[0].num", "improper transfer function (deg num 2 > deg den 1)"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "ss_discrete"\nA = [[1.0, 0.0]]\nB = [[1.0]]\n'
     'C = [[1.0]]\nD = [[0.0]]\n', "controller[0].A", "a square 1x1 matrix"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "ss_discrete"\nA = [[0.5]]\nB = [[1.0], [2.0]]\n'
     'C = [[1.0]]\nD = [[0.0]]\n', "controller[0].B", "1x1"),
    (MINIMAL + '[[controller]]\nname = "open_loop"\nkind = "tf"\nnum = [1.0]\nden = [1.0]\n',
     "controller[0].name", "not a built-in controller id"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "tf"\nnum = [1.0]\nden = [1.0, 0.0, 0.0]\n',
     "controller[0].den", "2 poles at s = 0, expected at most one integrator"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "tf"\nnum = [1.0]\nden = [1e-300, 1.0]\n',
     "controller[0].den", "a pole at |s| = 1e+300 (a negligible leading coefficient 1e-300)"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "tf"\nnum = [1.0]\nden = [1.0, -40000.0]\n',
     "controller[0].den", "a pole at s = 40000 (2 / loop period"),
    (MINIMAL + '[[controller]]\nname = "k"\nkind = "tf"\nnum = [1.0]\nden = [1.0' + ', 1.0' * 30 + ']\n',
     "controller[0].den", "a polynomial of degree 30, expected degree at most 20"),
    # the key the user wrote, not the key of a value derived from it
    (MINIMAL + "[plant]\nfrequencies_hz = [1e-300, 600, 1800, 3500]\n", "plant.frequencies_hz[0]",
     "found 1e-300 Hz, expected a value in [1, 1e+06] Hz"),
    ('[command]\ntype = "staircase"\nlevels_um = [10, 20]\ndwell_s = 1e-300\n', "command.dwell_s",
     "found 1e-300 s, expected at least one loop period (5e-05 s)"),
    ('[command]\ntype = "staircase"\nlevels_um = [10, 20]\ndwell_s = 1e-300\nstart_s = 0.005\n', "command.dwell_s",
     "at least one loop period"),
    ('duration_s = 0.05\n[command]\ntype = "step"\namplitude_um = 10\nstart_s = 0.05\n', "command.start_s",
     "a command that starts before the end of the run"),
    ('[command]\ntype = "staircase"\nlevels_um = [10, 20]\ndwell_s = 2000\n', "command.dwell_s",
     "a run of 4000 s, expected a run of at most 3600 s"),
    ('duration_s = 4000\n[command]\ntype = "staircase"\nlevels_um = [10, 20]\ndwell_s = 1\n', "duration_s",
     "a value in (0, 3600] s"),
])
def test_value_checks(tmp_path, text, key, fragment):
    error = error_of(tmp_path, text)
    assert error.key == key
    assert fragment in str(error)


def test_invalid_toml_and_missing_file(tmp_path):
    assert error_of(tmp_path, "[command\n").key == "(toml)"
    with pytest.raises(ScenarioError, match="cannot be read"):
        load_scenario(tmp_path / "nope.toml")


def test_a_csv_command_too_short_to_run_blames_its_file(tmp_path):
    """A csv command of 1e-9 s without duration_s: the run's length is the file's, so the file is named."""
    (tmp_path / "c.csv").write_text("time_s,position_um\n0,0\n1e-9,10\n")
    error = error_of(tmp_path, '[command]\ntype = "csv"\nfile = "c.csv"\n')
    assert error.key == "command.file" and "a run of 1e-09 s, expected at least two loop periods" in str(error)
    error = error_of(tmp_path, 'duration_s = 1e-9\n[command]\ntype = "csv"\nfile = "c.csv"\n')
    assert error.key == "duration_s"  # written: then it is the one too short


def test_missing_csv_file(tmp_path):
    error = error_of(tmp_path, '[command]\ntype = "csv"\nfile = "absent.csv"\n')
    assert error.key == "command.file"


def test_reach_can_be_given(tmp_path):
    path = write(tmp_path, MINIMAL)
    with pytest.raises(ScenarioError, match="at most 50 um"):
        load_scenario(path, reach_um=50.0)
    s = load_scenario(path)
    with pytest.raises(ScenarioError, match="at most 14.3 um"):
        validate(s, reach_um=14.3)
    assert validate(s, reach_um=143.0) is s
    assert math.isfinite(s.duration_s)


def test_empty_folder_is_an_error(tmp_path):
    with pytest.raises(ScenarioError, match=r"\(folder\): found no \*.toml files"):
        load_scenarios(tmp_path)


def test_design_weights_and_order_are_validated(tmp_path):
    f = tmp_path / "w.toml"
    f.write_text('[command]\ntype = "step"\namplitude_um = 10.0\n[controller_options.hinf_cancel]\nweights = "mine"\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    assert "w.toml" in str(info.value) and "controller_options.hinf_cancel.weights" in str(info.value)
    f.write_text('[command]\ntype = "step"\namplitude_um = 10.0\n[controller_options.hinf_cancel]\nweights = "paper"\n'
                 'order = 5\n')
    s = load_scenario(f)
    assert s.options("hinf_cancel").weights == "paper" and s.options("hinf_cancel").order == 5
    f.write_text('[command]\ntype = "step"\namplitude_um = 10.0\n[controller_options.open_loop]\ngain = 1.0\n')
    with pytest.raises(ScenarioError, match=r"controller_options\.open_loop: found unknown key 'open_loop'"):
        load_scenario(f)


def test_design_options_under_plant_design_still_work_with_one_deprecation_line(tmp_path, capsys):
    f = tmp_path / "old.toml"
    f.write_text('[command]\ntype = "step"\namplitude_um = 10.0\n[plant.design]\nmodes = 2\nweights = "paper"\n'
                 'order = 5\n')
    s = load_scenario(f)
    assert s.options("hinf_cancel").weights == "paper" and s.options("hinf_cancel").order == 5
    assert s.plant.design.modes == 2
    lines = capsys.readouterr().err.splitlines()
    assert f"{f}: plant.design.weights is deprecated: write it as controller_options.hinf_cancel.weights" in lines[1]
    assert len(lines) == 2 and "plant.design.order" in lines[0]
    with pytest.raises(ScenarioError, match=r"old2.toml: plant.design.order: found 0, expected a value in \[1, 64\]"):
        load_scenario(_write_named(tmp_path, "old2.toml", '[command]\ntype = "step"\namplitude_um = 10.0\n'
                                   '[plant.design]\norder = 0\n'))
    both = _write_named(tmp_path, "both.toml", '[command]\ntype = "step"\namplitude_um = 10.0\n[plant.design]\n'
                        'order = 5\n[controller_options.hinf_cancel]\norder = 6\n')
    with pytest.raises(ScenarioError, match=r"both.toml: controller_options.hinf_cancel.order: found key 'order' here "
                                            r"and in plant.design"):
        load_scenario(both)


def _write_named(folder, name: str, text: str):
    path = folder / name
    path.write_text(text)
    return path


def test_names_with_a_double_underscore_are_refused_so_run_files_cannot_collide(tmp_path):
    # scenario a__b with open_loop and scenario a with b__open_loop would both write runs/a__b__open_loop.csv
    custom = '[[controller]]\nname = "b__open_loop"\nkind = "tf"\nnum = [1.0]\nden = [1.0, 1.0]\n'
    for text, name, key in ((f'name = "a__b"\n{MINIMAL}', "case.toml", "name"),
                            (MINIMAL, "a__b.toml", "name"),
                            (f'name = "a"\n{MINIMAL}{custom}', "case.toml", "controller[0].name")):
        with pytest.raises(ScenarioError, match="without '..' or '__'") as info:
            load_scenario(write(tmp_path, text, name))
        assert info.value.key == key and info.value.file.endswith(name) and "\n" not in str(info.value)


def test_critically_and_over_damped_modes_run_exactly(tmp_path):
    """plant.damping >= 1 is physical and accepted: the scenario's plant FMU steps as models.reference."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from piezobench.fmus.export import export_fmu
    from piezobench.models.plant import build_plant
    from piezobench.models.reference import ReferencePlant
    path = tmp_path / "s.toml"
    path.write_text(MINIMAL + "[plant]\ndamping = [1.0, 5.0, 0.01, 0.01]\n")
    cfg = load_scenario(path).plant
    assert cfg.damping == (1.0, 5.0, 0.01, 0.01)
    spec = build_plant(**cfg.modal_kwargs(cfg.modes))
    fmu = export_fmu(spec, tmp_path / "P.fmu")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu), str(tmp_path / "x")),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    ref, h, t, got, want = ReferencePlant(spec), 5e-5, 0.0, [], []
    volts = 30 + 25 * np.sign(np.sin(2 * np.pi * 20 * np.arange(2000) * h))
    for v in volts:
        slave.setReal([vr["V"]], [float(v)])
        slave.doStep(t, h)
        t += h
        got.append(slave.getReal([vr["tip_displacement"]])[0])
        want.append(ref.do_step(v, h)[0])
    slave.terminate()
    slave.freeInstance()
    assert np.ptp(want) > 1e-5
    assert np.max(np.abs(np.subtract(got, want))) <= 1e-9 * np.ptp(want)
    assert error_of(tmp_path, MINIMAL + "[plant]\ndamping = 11.0\n").key == "plant.damping"


# ------------------------------------------------------------------ documented examples


def _toml_block_after(text: str, marker: str) -> str:
    """The first fenced ```toml block after ``marker`` in ``text`` (its lines, with their newline)."""
    start = text.index("```toml\n", text.index(marker)) + len("```toml\n")
    return text[start:text.index("```", start)]


def test_the_documented_custom_controller_is_the_shipped_file_and_stable_on_the_truth(tmp_path):
    # scenarios/README.md's [[controller]] example is extra/custom_tf_step.toml verbatim; run, its loop is
    # stable on the truth (every pole inside |z| = 1 with the delay) and its step settles without a large
    # overshoot (the 2 % band: a stable PI whose integral crossover is ~3.4 Hz overshoots by far less)
    from piezobench.testbench.runner import run_suite
    shipped = ROOT / "scenarios" / "extra" / "custom_tf_step.toml"
    readme = (ROOT / "scenarios" / "README.md").read_text()
    assert _toml_block_after(readme, "shipped as `extra/custom_tf_step.toml`") == shipped.read_text()
    sc = load_scenario(shipped)
    assert [c.name for c in sc.custom_controllers] == ["my_pi"] and sc.controllers == ("my_pi",)
    row = run_suite([shipped], out_dir=tmp_path, progress=False).iloc[0]
    assert row["stable"] and row["max_pole_magnitude"] < 1.0
    assert math.isfinite(row["settling_time_s"]) and row["overshoot_pct"] < 2.0
    assert 0.0 < row["peak_voltage_V"] < 60.0  # inside the amplifier's range


@pytest.mark.parametrize("text, key, expected", [
    ("[uncertainty]\nfrequency_pct = [5.0, 10.0]", "uncertainty.frequency_pct", "a range holding 0"),
    ("[uncertainty]\ndamping = [0.03, 0.01]", "uncertainty.damping", "low <= high"),
    ("[uncertainty]\nstatic_gain_pct = [-10.0]", "uncertainty.static_gain_pct", "a range [low, high]"),
    ("[uncertainty]\nmin_delay_samples = 2\nmax_delay_samples = 1", "uncertainty.max_delay_samples",
     "at least min_delay_samples"),
    ('[uncertainty]\nmodes = "all"', "uncertainty.modes", "each"),
    ("[uncertainty]\nfrequncy_pct = [-1.0, 1.0]", "uncertainty.frequncy_pct", "'frequency_pct'"),
    ("[criteria]\nmax_sensitivity_peak_db = 6.0", "criteria.max_sensitivity_peak_db", ""),
    ("[criteria.hinf_cancel]\nmin_delay_margin_samples = 1.0", "criteria.hinf_cancel.min_delay_margin_samples",
     "one of a run's criteria"),
])
def test_bad_uncertainty_and_loop_criteria_name_file_and_key(tmp_path, text, key, expected):
    path = write(tmp_path, MINIMAL + "\n" + text + "\n", "u.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.key == key
    assert expected in info.value.expected
    assert str(info.value).startswith(f"{path}: {key}: found ")


def test_uncertainty_table_is_read():
    s = scenario_from_mapping({"command": {"type": "step", "amplitude_um": 10.0},
                               "uncertainty": {"frequency_pct": [-5.0, 2.0], "modes": "together"}}, name="u")
    assert s.uncertainty.frequency_pct == (-5.0, 2.0) and s.uncertainty.modes == "together"
    assert s.uncertainty.max_delay_samples == 1  # the default
    assert scenario_from_mapping({"command": {"type": "step", "amplitude_um": 10.0}}, name="u").uncertainty is None
