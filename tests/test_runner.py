"""Tests of testbench.runner: result files, determinism across --jobs, custom controllers, calibration."""

import json

import numpy as np
import pandas as pd
import pytest

import piezobench
from piezobench.testbench.truth import build_truth, truth_fmu
from piezobench.testbench.design import design_controllers
from piezobench.testbench.runner import run_suite
from piezobench.testbench.scenario import load_scenario

STEP = """
description = "short step"
controllers = ["hinf_cancel", "open_loop", "my_integrator"]
duration_s = 0.03
[command]
type = "step"
amplitude_um = 50.0
[[controller]]
name = "my_integrator"
kind = "tf"
num = [1.5]
den = [1.0, 0.0]
cancel = true
"""

SINE = """
controllers = ["pi_double_lead", "cancel_only"]
[command]
type = "sine"
amplitude_um = 60.0
offset_um = 20.0
frequency_hz = 50.0
"""


@pytest.fixture(scope="module")
def scenario_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenarios")
    (d / "a_step.toml").write_text(STEP)
    (d / "b_sine.toml").write_text(SINE)
    return d


@pytest.fixture(scope="module")
def serial(scenario_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return run_suite([scenario_dir], out_dir=out, jobs=1, progress=False), out


@pytest.mark.slow
def test_results_do_not_depend_on_jobs(serial, scenario_dir, tmp_path):
    summary, out = serial
    parallel = run_suite([scenario_dir], out_dir=tmp_path, jobs=2, progress=False)
    drop = ["wall_s"]
    pd.testing.assert_frame_equal(summary.drop(columns=drop), parallel.drop(columns=drop))
    for f in (out / "runs").glob("*.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(f), pd.read_csv(tmp_path / "runs" / f.name))


def test_summary_columns_and_rows(serial):
    summary, out = serial
    on_disk = pd.read_csv(out / "summary.csv")
    for col in ("scenario", "controller", "command", "frequency_hz", "settling_time_s", "overshoot_pct",
                "rms_error_um", "max_error_um", "loop_area_um2", "voltage_loop_area_V_um", "vhat_loop_area_V_um",
                "peak_voltage_V", "steps", "duration_s", "duration_extended", "settling_verify_s", "wall_s"):
        assert col in on_disk.columns
    assert "loop_area" not in on_disk.columns  # the duplicate of loop_area_um2 is gone
    assert list(on_disk["controller"]) == ["hinf_cancel", "open_loop", "my_integrator", "pi_double_lead",
                                           "cancel_only"]
    assert on_disk.loc[0, "steps"] == 600  # 0.03 s at 20 kHz
    assert np.isnan(on_disk.loc[0, "frequency_hz"]) and on_disk.loc[3, "frequency_hz"] == 50.0
    # every result says what mismatch its controllers saw
    assert on_disk["mismatch_preisach_data"].eq("holdout20").all()
    assert on_disk["mismatch_inverse_crime"].eq(False).all()


def test_every_run_has_its_verdict_on_the_truth(serial):
    # the loops of this suite are stable on the truth with the scenario's delay (the open loop: the plant's own
    # poles, damped modes inside the unit circle); no [criteria]: pass is neither True nor False
    summary, out = serial
    on_disk = pd.read_csv(out / "summary.csv")
    for table in (summary, on_disk):
        assert table["stable"].astype(bool).all()
        assert ((0.0 < table["max_pole_magnitude"]) & (table["max_pole_magnitude"] < 1.0)).all()
        assert table["pass"].isna().all()
        assert (table["failed_criteria"].isna() | table["failed_criteria"].eq("")).all()  # "" read back as NaN
    assert list(on_disk.columns[4:8]) == ["stable", "max_pole_magnitude", "pass", "failed_criteria"]


UNSTABLE_PI = """
controllers = ["my_pi"]
duration_s = 0.1
[command]
type = "step"
amplitude_um = 100.0
[[controller]]
name = "my_pi"
kind = "tf"
num = [0.05, 20.0]
den = [1.0, 0.0]
"""


def test_an_unstable_custom_controller_says_so_in_the_summary_and_the_report(tmp_path):
    # the PI scenarios/README.md used to document: at mode 1 (150 Hz, peak ~33 x the 14.3 um/V gain) its
    # |K| = 0.05 V/um makes |L| ~ 24 > 1 without a notch: a pole of the loop on the truth lies outside |z| = 1
    from piezobench.testbench.criteria import pole_text
    from piezobench.testbench.report import format_table
    (tmp_path / "pi.toml").write_text(UNSTABLE_PI)
    summary = run_suite([tmp_path / "pi.toml"], out_dir=tmp_path / "out", progress=False)
    row = summary.iloc[0]
    assert not row["stable"] and row["max_pole_magnitude"] > 1.0
    assert row["settling_note"] == f"unstable loop (max |pole| = {pole_text(row['max_pole_magnitude'])} on the truth)"
    assert pole_text(row["max_pole_magnitude"]) != "1"  # shown with the digits that tell it from 1
    assert "off by" not in row["settling_note"]
    step = format_table(summary).splitlines()[-1].split()
    assert step[2:4] == ["NO", "unstable"]
    report = (tmp_path / "out" / "report.md").read_text()
    assert "| pi | my_pi | step | NO |" in report and "- my_pi: unstable loop (max |pole| = " in report


def test_a_run_stopped_by_its_bounds_is_unstable_with_where_it_stopped(tmp_path):
    # the sweep's bounded-response check, through the runner's stages: the unstable PI leaves |y| < 200 um
    from piezobench.testbench import runner
    (tmp_path / "pi.toml").write_text(UNSTABLE_PI)
    runs = runner.plan(runner.load([tmp_path / "pi.toml"]))
    runner.design(runs), runner.build(runs)
    runs[0].bounds = (200.0, float("inf"))
    runner.execute(runs)
    row = runner.score(runs).iloc[0]
    assert runs[0].unbounded_at_s is not None and runs[0].unbounded_at_s < 0.1
    assert not row["stable"] and row["settling_note"].startswith("unstable loop (max |pole| = ")
    assert f"left its bounds at t = {runs[0].unbounded_at_s:.4g} s" in row["settling_note"]


def test_files_manifest_and_report(serial, scenario_dir):
    _, out = serial
    assert sorted(p.name for p in (out / "runs").glob("*.csv")) == sorted(
        ["a_step__hinf_cancel.csv", "a_step__open_loop.csv", "a_step__my_integrator.csv",
         "b_sine__pi_double_lead.csv", "b_sine__cancel_only.csv"])
    manifest = json.loads((out / "manifest.json").read_text())
    import control
    import fmpy
    # the run's packages as loaded, the design stack's as each design was made (and cached) with
    assert manifest["versions"]["fmpy"] == fmpy.__version__ and manifest["versions"]["pandas"] == pd.__version__
    assert manifest["versions"]["piezobench"] == piezobench.__version__
    assert {d["versions"]["control"] for d in manifest["designs"]} == {control.__version__}
    assert [s["name"] for s in manifest["scenarios"]] == ["a_step", "b_sine"]
    assert len(manifest["fmus"][0]["sha256"]) == 64
    assert manifest["scenarios"][0]["sha256"] == load_scenario(scenario_dir / "a_step.toml").scenario_hash
    report = (out / "report.md").read_text()
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.name in report
    assert not list(out.rglob("*.tmp*"))  # atomic writes leave no temporary files


def test_rerun_overwrites_cleanly(serial, scenario_dir):
    summary, out = serial
    again = run_suite([scenario_dir], out_dir=out, jobs=1, progress=False)
    pd.testing.assert_frame_equal(summary.drop(columns="wall_s"), again.drop(columns="wall_s"))


def test_calibrated_plant_matches_the_measured_beam(tmp_path):
    # [plant] calibration: FMU plant and design model both have the given frequencies and gain
    (tmp_path / "cal.toml").write_text(
        '[command]\ntype = "step"\namplitude_um = 10.0\n'
        "[plant]\nfrequencies_hz = [103.1, 647.3, 1812.0, 3551.0]\nstatic_gain_um_per_V = 15.0\n")
    sc = load_scenario(tmp_path / "cal.toml")
    design = design_controllers(sc.plant, sc.loop_rate_hz)
    truth = build_truth(sc.plant)
    np.testing.assert_allclose(truth.modal.frequencies_hz, [103.1, 647.3, 1812.0, 3551.0], rtol=1e-12)
    np.testing.assert_allclose(design.model.modal.frequencies_hz, [103.1, 647.3], rtol=1e-12)
    assert truth.static_gain_m_per_V == pytest.approx(15e-6, rel=1e-12)
    assert design.model.static_gain_m_per_V == pytest.approx(15e-6, rel=1e-12)
    from fmpy import read_model_description
    md = read_model_description(str(truth_fmu(sc.plant, build_truth(sc.plant))))
    assert md.guid  # built (cached by content hash) for this plant


def test_reach_follows_the_amplifier_range(tmp_path):
    from piezobench.testbench.scenario import ScenarioError, plant_limits
    f = tmp_path / "reach.toml"
    for max_V, reach in ((60.0, 855.76), (30.0, 356.57), (25.0, (229.44 + 356.57) / 2)):
        f.write_text(f'[command]\ntype = "step"\namplitude_um = 10.0\n[amplifier]\nmax_V = {max_V}\n')
        sc = load_scenario(f)
        assert plant_limits(sc.plant).reach_um(sc.amplifier.max_V) == pytest.approx(reach, rel=1e-12)
    # beyond the 0-60 V the hysteresis was identified on, the amplifier is refused
    f.write_text('[command]\ntype = "step"\namplitude_um = 10.0\n[amplifier]\nmax_V = 80.0\n')
    with pytest.raises(ScenarioError, match=r"amplifier\.max_V.*\[0, 60\] V"):
        load_scenario(f)
    f.write_text('[command]\ntype = "step"\namplitude_um = 500.0\n[amplifier]\nmax_V = 30.0\n')
    with pytest.raises(ScenarioError, match="amplitude_um.*356.57"):
        run_suite([f], out_dir=tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()  # refused before anything ran or was written


@pytest.mark.parametrize("damping, truth, model", [
    ("0.02", [0.02] * 4, [0.02] * 2),
    ("[0.02, 0.012, 0.01, 0.008]", [0.02, 0.012, 0.01, 0.008], [0.02, 0.012]),
])
def test_plant_damping_forms(tmp_path, damping, truth, model):
    f = tmp_path / "d.toml"
    f.write_text(f'[command]\ntype = "step"\namplitude_um = 10.0\n[plant]\ndamping = {damping}\n')
    cfg = load_scenario(f).plant
    from piezobench.models.plant import build_plant
    np.testing.assert_array_equal(build_plant(**cfg.modal_kwargs(cfg.modes)).modal.damping, truth)
    np.testing.assert_array_equal(build_plant(**cfg.modal_kwargs(cfg.design.modes)).modal.damping, model)


@pytest.mark.slow
def test_critically_damped_modes_run_with_the_kinds_that_can_be_designed(tmp_path):
    """damping = 1 (a double real pole per mode): H-infinity designs and settles, PI + double-lead (which places
    its crossover above a lightly damped first mode) cannot be designed; only a scenario listing it is refused."""
    from piezobench.errors import ScenarioError
    from piezobench.testbench import runner
    f = tmp_path / "critical.toml"
    body = '[command]\ntype = "step"\namplitude_um = 100.0\n[plant]\ndamping = 1.0\n'
    f.write_text('controllers = ["hinf_cancel", "open_loop"]\n' + body)
    summary = piezobench.run(str(f)).summary.set_index("controller")
    # an over-damped beam needs no notch: the loop settles well inside the paper's 50 ms (18.8 ms measured)
    assert summary.loc["hinf_cancel", "settling_time_s"] < 0.05
    # an exporter asked for the kind that cannot be designed refuses it (never the static inverse in its place)
    from piezobench.testbench.cli import main
    for argv in (["export-controller", "pi_double_lead", "--scenario", str(f), "-o", str(tmp_path / "k.fmu")],
                 ["export-ssp", str(f), "--controller", "pi_double_lead", "-o", str(tmp_path / "k.ssp")]):
        assert main(argv) == 2 and not list(tmp_path.glob("k.*"))
    f.write_text('controllers = ["pi_double_lead"]\n' + body)
    with pytest.raises(ScenarioError, match=r"critical.toml: plant.damping: found \(1.0,\), which the design "
                                            r"cannot honour.*lightly damped mode"):
        runner.design_of(load_scenario(f))


@pytest.mark.parametrize("table, key", [
    ("[plant]\nmodes = 40", "plant.modes"),
    ("[plant]\nmodes = 2\n[plant.design]\nmodes = 3", "plant.design.modes"),
    ("[plant.design]\neps_u = -0.05", "plant.design.eps_u"),
    ("[plant.design]\norder = 0", "plant.design.order"),
    ("[plant]\ndamping = -0.01", "plant.damping"),
])
def test_design_options_validated_before_running(tmp_path, table, key):
    from piezobench.testbench.scenario import ScenarioError
    f = tmp_path / "bad.toml"
    f.write_text(f'[command]\ntype = "step"\namplitude_um = 10.0\n{table}\n')
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        load_scenario(f)


@pytest.mark.parametrize("table, key", [
    ("", "controller_options.hinf_cancel.order"),
    ("[controller_options.hinf_cancel]\norder = 5\n", "controller_options.hinf_cancel.order"),
])
def test_a_design_the_synthesis_cannot_make_names_the_controller_option(tmp_path, monkeypatch, table, key):
    from piezobench.errors import ScenarioError, SynthesisError
    from piezobench.testbench import runner

    def refuse(*args, **kwargs):
        raise SynthesisError("no controller of this order", key="order")

    monkeypatch.setattr(runner, "compiled_design", refuse)
    f = tmp_path / "hard.toml"
    f.write_text(f'[command]\ntype = "step"\namplitude_um = 10.0\n{table}')
    with pytest.raises(ScenarioError, match=rf"hard.toml: {key.replace('.', '[.]')}: found (7|5), which the design "
                                            "cannot honour"):
        runner.design_of(load_scenario(f))


def test_rerun_of_a_subset_keeps_the_other_scenarios_results(scenario_dir, tmp_path):
    out = tmp_path / "out"
    first = run_suite([scenario_dir], out_dir=out, progress=False)
    (out / "notes.txt").write_text("the user's own file")
    run_suite([scenario_dir / "a_step.toml"], out_dir=out, progress=False)
    before = {p.name for p in (out / "runs").glob("*.csv")}
    assert before == {f"{s}__{c}.csv" for s, c in zip(first["scenario"], first["controller"])}
    assert list(out.glob("b_sine_*.png"))  # another scenario's results stay
    merged = pd.read_csv(out / "summary.csv")
    assert sorted(zip(merged["scenario"], merged["controller"])) == sorted(zip(first["scenario"], first["controller"]))
    assert (out / "notes.txt").read_text() == "the user's own file"
    assert set(json.loads((out / "manifest.json").read_text())["files"]) >= {"summary.csv", "report.md"}


def test_report_md_describes_the_whole_folder_in_one_order_whatever_the_run_order(scenario_dir, tmp_path):
    # scenario A then B into one folder, B then A into another: both report.md list both scenarios with their
    # figures, sorted by scenario name, and are the same text; so are the summaries (but the wall times)
    a, b = scenario_dir / "a_step.toml", scenario_dir / "b_sine.toml"
    for name, order in (("ab", (a, b)), ("ba", (b, a))):
        for path in order:
            run_suite([path], out_dir=tmp_path / name, progress=False)
    ab, ba = ((tmp_path / name / "report.md").read_text() for name in ("ab", "ba"))
    assert ab == ba
    for figure in ("a_step_step.png", "b_sine_tracking.png", "b_sine_loops.png"):
        assert f"]({figure})" in ab and (tmp_path / "ab" / figure).is_file()
    assert ab.index("### a_step") < ab.index("### b_sine") < ab.index("## Figures")
    assert ab.index("### a_step: step") < ab.index("### b_sine: tracking")
    first, second = (pd.read_csv(tmp_path / name / "summary.csv").drop(columns="wall_s") for name in ("ab", "ba"))
    pd.testing.assert_frame_equal(first, second)
    assert list(first["scenario"]) == ["a_step"] * 3 + ["b_sine"] * 2


@pytest.mark.slow
def test_a_rerun_keeps_the_designs_of_the_scenarios_it_did_not_rerun(scenario_dir, tmp_path):
    # two scenarios on two design models (b: other damping): after rerunning only a, report.md still tables
    # and shows both designs; after b is changed to a third design, its old robustness figure is gone
    b = tmp_path / "b_other.toml"
    b.write_text(SINE + "[plant]\ndamping = 0.02\n")
    out = tmp_path / "out"
    run_suite([scenario_dir / "a_step.toml", b], out_dir=out, progress=False)
    figures = sorted(p.name for p in out.glob("robustness_*.png"))
    assert len(figures) == 2
    run_suite([scenario_dir / "a_step.toml"], out_dir=out, progress=False)
    text = (out / "report.md").read_text()
    manifest = json.loads((out / "manifest.json").read_text())
    assert all(f"]({name})" in text for name in figures) and "robustness (design 2)" in text
    assert sorted(d["figure"] for d in manifest["designs"]) == figures
    assert {e["design"] for e in manifest["scenarios"]} == {d["key"] for d in manifest["designs"]}
    b.write_text(SINE + "[plant]\ndamping = 0.03\n")
    run_suite([b], out_dir=out, progress=False)
    now = sorted(p.name for p in out.glob("robustness_*.png"))
    assert len(now) == 2 and len(set(now) & set(figures)) == 1  # a's design kept, b's old one removed
    assert sorted(json.loads((out / "manifest.json").read_text())["files"]) == sorted(
        str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != "manifest.json")
    # a folder written before designs were recorded per scenario (figures numbered, no keys): a rerun keeps
    # the earlier designs' margins and removes the numbered figure no design of the folder names any more
    manifest = json.loads((out / "manifest.json").read_text())
    for entry in manifest["scenarios"]:
        del entry["design"]
    for i, d in enumerate(manifest["designs"], 1):
        (out / d.pop("figure")).rename(out / f"robustness_{i}.png")
    manifest["files"] = sorted({*manifest["files"], "robustness_1.png", "robustness_2.png"} - set(now))
    (out / "manifest.json").write_text(json.dumps(manifest))
    run_suite([b], out_dir=out, progress=False)
    assert not list(out.glob("robustness_[0-9].png"))
    assert "| 2 |" in (out / "report.md").read_text()  # the margins table still has the kept design


def _step_scenario(folder, plant_table: str):
    path = folder / "s.toml"
    path.write_text('[command]\ntype = "step"\namplitude_um = 10\n' + plant_table)
    return path


def test_a_design_model_the_users_data_cannot_make_exits_2_naming_the_scenario(tmp_path, capsys):
    # a uniform 6-line FORC table: its hold-out sub-grid (0, 20, 40, 50 V) is not uniform, and the smooth
    # density every plant carries cannot be fitted on it
    grid = [0, 10, 20, 30, 40, 50]
    rows = ["alpha_V," + ",".join(f"beta_V={b}" for b in grid)]
    rows += [f"{a}," + ",".join(f"{2 * b + 0.01 * (a - b) ** 2:g}" if b <= a else "" for b in grid) for a in grid]
    (tmp_path / "forc.csv").write_text("\n".join(rows) + "\n")
    scenario = _step_scenario(tmp_path, '[plant]\nforc_file = "forc.csv"\n')
    from piezobench.testbench.cli import main
    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"error: {scenario}: plant: found a FORC grid [0.0, 20.0, 40.0, 50.0] V")
    assert "uniform grid starting at 0 V" in err and not (tmp_path / "out").exists()


def test_a_weight_the_options_cannot_realise_exits_2_naming_the_key(tmp_path, capsys):
    scenario = _step_scenario(tmp_path, "[controller_options.hinf_cancel]\neps_u = 1e-300\n")  # in range (0, 1]
    from piezobench.testbench.cli import main
    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "W_u" in err
    assert f"{scenario}: controller_options.hinf_cancel.eps_u: found 1e-300" in err


def test_an_internal_error_of_the_design_code_is_a_bug_not_exit_2(tmp_path, monkeypatch):
    # only PiezobenchError subclasses are the user's; a ValueError from the design code shows its traceback
    import piezobench.testbench.hinf as hinf

    def broken(*args, **kwargs):
        raise ValueError("an internal error")

    monkeypatch.setenv("PIEZOBENCH_CACHE", str(tmp_path / "cache"))  # no cached design to load instead
    monkeypatch.setattr(hinf, "hinf_design", broken)
    scenario = _step_scenario(tmp_path, "[plant]\ndamping = 0.0137\n")  # a plant no other test designed
    from piezobench.testbench.cli import main
    with pytest.raises(ValueError, match="an internal error"):
        main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"])


_TWO_SAMPLES = '[loop]\ncomputation_delay_samples = 2\n'


@pytest.mark.slow
@pytest.mark.parametrize("extra, refused", [
    ("", True),                                                    # 1 sample budgeted, 2 in the loop
    ("[controller_options.pi_double_lead]\ndelay_samples = 2\n", False),  # the run's delay budgeted
    ("min_gain_margin_db = 0.0\nmin_phase_margin_deg = 0.0\n", False),     # any stable loop accepted
])
def test_a_design_that_keeps_less_than_the_minimum_margins_on_the_truth_is_refused(tmp_path, capsys, extra, refused):
    """PI + double-lead budgets one sample of delay; with two in the loop its mode-2 lobe keeps ~0.06 dB and
    ~0.2 deg on the truth (measured), far below the minimum 6 dB / 15 deg: the run is refused naming the
    margins, the option to change and the minimum's keys, and nothing is written. Budgeting the run's
    delay, or accepting any stable loop, runs it (and the loop is stable, as its margins say)."""
    text = 'controllers = ["pi_double_lead"]\n[command]\ntype = "step"\namplitude_um = 10\n' + _TWO_SAMPLES
    text += extra  # a [loop] key goes on below computation_delay_samples, a table after it
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    from piezobench.testbench.cli import main
    code = main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    if refused:
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
        assert f"{scenario}: controllers: found pi_double_lead, whose loop on the truth with 2 sample(s) of " \
               "computation delay keeps" in err
        assert "below 6 dB" in err and "below 15 deg" in err
        assert "controller_options.pi_double_lead.delay_samples = 2" in err and "loop.min_gain_margin_db" in err
        assert not (tmp_path / "out").exists()
    else:
        assert code == 0, err
        summary = pd.read_csv(tmp_path / "out" / "summary.csv")
        assert bool(summary["stable"].iloc[0])


def test_margin_shortfall_names_what_is_short():
    from piezobench.testbench.margincheck import margin_shortfall
    ok = {"closed_loop_stable": True, "gain_margin_db": 7.4, "phase_crossover_hz": 986.0,
          "phase_margin_deg": 17.5, "phase_margin_min_at_hz": 958.0, "max_pole_magnitude": 0.998}
    assert margin_shortfall(ok, 6.0, 15.0) is None
    assert margin_shortfall(ok, 8.0, 15.0) == "keeps 7.4 dB gain margin (at 986 Hz), below 8 dB"
    assert margin_shortfall({**ok, "closed_loop_stable": False, "max_pole_magnitude": 1.000148}, 6.0, 15.0) == \
        "is unstable (max |pole| = 1.0001)"
