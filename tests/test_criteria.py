"""Tests of testbench.criteria: the stable verdict, pass criteria of scenario files ([criteria]) and
``piezobench run --check``."""

from __future__ import annotations

import math

import pytest

from piezobench.errors import ScenarioError
from piezobench.testbench import sweepfile
from piezobench.testbench.cli import main
from piezobench.testbench.criteria import Criteria, failed_criteria, loop_stable, passed, pole_text, unstable_note
from piezobench.testbench.scenario import load_scenario, scenario_from_mapping

STEP = {"command": {"type": "step", "amplitude_um": 50.0}}


def row(**scores):
    return {"stable": True, "max_pole_magnitude": 0.99, "settling_time_s": 0.02, "peak_voltage_V": 4.0, **scores}


def test_stable_means_bounded_and_every_pole_inside_the_unit_circle():
    assert loop_stable(0.999, None)
    assert not loop_stable(1.0, None)  # on the circle: not asymptotically stable
    assert not loop_stable(0.5, 0.02)  # left its bounds (the nonlinear loop diverged)
    assert unstable_note(1.0302, None) == "unstable loop (max |pole| = 1.03 on the truth)"
    assert unstable_note(0.98, 0.0123) == ("unstable loop: the response left its bounds at t = 0.0123 s "
                                           "(max |pole| = 0.98 on the truth's linear part)")
    # a magnitude is shown with the digits that tell it from 1
    assert [pole_text(m) for m in (1.0003, 0.99996, 0.5, 1.0)] == ["1.0003", "0.99996", "0.5", "1"]


def test_failed_criteria_name_the_score_its_value_and_its_bound():
    criteria = Criteria(max_settling_time_s=0.05, max_peak_voltage_V=30.0)
    assert failed_criteria(row(), criteria) == [] and passed(row(), criteria)
    assert failed_criteria(row(settling_time_s=0.126), criteria) == ["settling_time_s 0.126 > 0.05"]
    # a score that is not a number (a step that never settled) fails its bound
    assert failed_criteria(row(settling_time_s=math.nan), criteria) == [
        "settling_time_s: no value (not settled, or not defined for the command), expected <= 0.05"]
    unstable = row(stable=False, max_pole_magnitude=1.0302, peak_voltage_V=37.8)
    assert failed_criteria(unstable, criteria) == ["stable: max |pole| = 1.03", "peak_voltage_V 37.8 > 30"]
    assert passed(unstable, Criteria(stable=False))  # stable = false: instability alone does not fail
    # a run that left its bounds says so (its linear poles may all be inside the circle)
    diverged = row(stable=False, max_pole_magnitude=0.98, unbounded_at_s=0.0123)
    assert failed_criteria(diverged, Criteria()) == ["stable: left its bounds at t = 0.0123 s"]
    assert failed_criteria(row(stable=False, max_pole_magnitude=1.03, unbounded_at_s=math.nan), Criteria()) == [
        "stable: max |pole| = 1.03"]


def test_a_signed_score_is_bounded_in_magnitude_and_bounds_are_not_negative():
    # the steady-state error is the mean of r - y: 1.9 um above the target fails a 0.5 um bound as 1.9 below
    criteria = Criteria(max_steady_state_error_um=0.5)
    assert failed_criteria(row(steady_state_error_um=-1.9), criteria) == ["|steady_state_error_um| 1.9 > 0.5"]
    assert failed_criteria(row(steady_state_error_um=1.9), criteria) == ["|steady_state_error_um| 1.9 > 0.5"]
    assert passed(row(steady_state_error_um=-0.3), criteria)
    with pytest.raises(ScenarioError, match=r"criteria\.max_steady_state_error_um: found -0\.5"):
        scenario_from_mapping({**STEP, "criteria": {"max_steady_state_error_um": -0.5}})


def test_sweep_files_use_the_same_criteria():
    assert sweepfile.Criteria is Criteria
    from piezobench.testbench import sweep
    assert sweep.passed is passed


def test_scenario_criteria_apply_to_every_controller_and_are_overridden_per_controller():
    sc = scenario_from_mapping({**STEP, "criteria": {"max_overshoot_pct": 5.0, "open_loop": {
        "stable": False, "max_overshoot_pct": 50.0}}})
    assert sc.criteria_of("hinf_cancel") == Criteria(max_overshoot_pct=5.0)
    assert sc.criteria_of("pi_double_lead") == Criteria(max_overshoot_pct=5.0)
    assert sc.criteria_of("open_loop") == Criteria(stable=False, max_overshoot_pct=50.0)
    assert scenario_from_mapping(STEP).criteria_of("hinf_cancel") is None  # no [criteria]: nothing judged


@pytest.mark.parametrize("criteria, key, found", [
    ({"max_settling_time_s": "fast"}, "criteria.max_settling_time_s", 'found "fast" (string), expected a number'),
    ({"max_settling_s": 0.1}, "criteria.max_settling_s", "found unknown key 'max_settling_s'"),
    ({"hinf_cancel": {"stable": 1}}, "criteria.hinf_cancel.stable", "found 1 (integer), expected a boolean"),
    ({"my_pi": {"stable": True}}, "criteria.my_pi", "found unknown key 'my_pi'"),  # not a controller of it
    ([1], "criteria", "expected a table"),
])
def test_bad_criteria_are_one_line_errors_naming_the_file_and_key(tmp_path, capsys, criteria, key, found):
    path = tmp_path / "s.toml"
    command = '[command]\ntype = "step"\namplitude_um = 50.0\n'
    path.write_text(f"criteria = {criteria}\n" + command if isinstance(criteria, list) else command + _toml(criteria))
    with pytest.raises(ScenarioError):
        load_scenario(path)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert err.startswith(f"error: {path}: {key}: ") and found in err


def _toml(value: dict) -> str:
    """A ``[criteria]`` table of scalars and sub-tables as TOML."""
    lines = ["[criteria]"] + [f"{k} = {_value(v)}" for k, v in value.items() if not isinstance(v, dict)]
    for name, table in ((k, v) for k, v in value.items() if isinstance(v, dict)):
        lines += [f"[criteria.{name}]"] + [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _value(v) -> str:
    return "true" if v is True else "false" if v is False else f'"{v}"' if isinstance(v, str) else str(v)


CHECKED = """
controllers = ["hinf_cancel", "open_loop"]
duration_s = 0.03
[command]
type = "step"
amplitude_um = 50.0
[criteria]
max_peak_voltage_V = {shared}
[criteria.open_loop]
max_peak_voltage_V = 60.0
"""


def test_run_check_exits_1_with_a_line_per_failure_and_0_when_all_pass(tmp_path, capsys):
    # a 50 um step needs at least 50 / 14.3 = 3.5 V (the static gain); the amplifier applies at most 60 V:
    # a 1 V bound fails for the controller it applies to, a 60 V bound cannot fail
    path = tmp_path / "checked.toml"
    path.write_text(CHECKED.format(shared=1.0))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0  # without --check: the exit of today
    assert main(["run", str(path), "--out", str(out), "--quiet", "--check"]) == 1
    captured = capsys.readouterr()
    failures = [line for line in captured.err.splitlines() if line.startswith("failed: ")]
    assert len(failures) == 1 and failures[0].startswith("failed: checked / hinf_cancel: peak_voltage_V ")
    assert failures[0].endswith(" > 1")
    assert "FAIL" in captured.out and "pass" in captured.out  # the table shows the verdicts
    import pandas as pd
    summary = pd.read_csv(out / "summary.csv").set_index("controller")
    assert not summary.loc["hinf_cancel", "pass"] and summary.loc["open_loop", "pass"]
    assert summary.loc["hinf_cancel", "failed_criteria"].startswith("peak_voltage_V ")
    assert "- hinf_cancel: fails its criteria: peak_voltage_V " in (out / "report.md").read_text()
    path.write_text(CHECKED.format(shared=60.0))
    assert main(["run", str(path), "--out", str(out), "--quiet", "--check"]) == 0
    assert "failed:" not in capsys.readouterr().err


def test_run_json_check_prints_the_rows_and_exits_1_on_a_failure(tmp_path, capsys):
    # --json with --check: the summary rows as JSON on stdout (pass and failed_criteria among them), the
    # failures on stderr, exit 1 (the same 1 V bound on a 50 um step as above)
    import json
    path = tmp_path / "checked.toml"
    path.write_text(CHECKED.format(shared=1.0))
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet", "--json", "--check"]) == 1
    captured = capsys.readouterr()
    rows = {r["controller"]: r for r in json.loads(captured.out)["summary"]}
    assert rows["hinf_cancel"]["pass"] is False and rows["open_loop"]["pass"] is True
    assert rows["hinf_cancel"]["stable"] is True and 0.0 < rows["hinf_cancel"]["max_pole_magnitude"] < 1.0
    assert captured.err.startswith("failed: checked / hinf_cancel: peak_voltage_V ")
