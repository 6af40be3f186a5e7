"""``--json`` on every command that writes something: run, sweep and the exporters (strict JSON on stdout)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from piezobench.testbench.cli import main

PAPER_STEP = Path(__file__).resolve().parent.parent / "scenarios" / "paper" / "step_100um.toml"


def _strict_json(text: str):
    """``text`` parsed as strict JSON: NaN, Infinity and -Infinity are refused."""
    def refuse(constant):
        raise AssertionError(f"not strict JSON: {constant}")
    return json.loads(text, parse_constant=refuse)


def test_run_json_gives_the_summary_rows_and_the_folder(capsys, tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text('[command]\ntype = "step"\namplitude_um = 10\n')
    out = tmp_path / "out"
    assert main(["run", str(scenario), "--quiet", "--json", "--out", str(out)]) == 0
    stdout = capsys.readouterr().out
    report = _strict_json(stdout)
    assert report["out"] == str(out)
    summary = pd.read_csv(out / "summary.csv")
    assert [(r["scenario"], r["controller"]) for r in report["summary"]] == \
        list(zip(summary["scenario"], summary["controller"]))
    for row, (_, written) in zip(report["summary"], summary.iterrows()):
        assert set(row) == set(summary.columns)
        assert row["loop_area_um2"] is None  # a step has no loop: NaN in the CSV, null in JSON
        settling = written["settling_time_s"]
        assert (row["settling_time_s"] is None) if math.isnan(settling) else row["settling_time_s"] == settling


def test_sweep_json_gives_the_yields(capsys, tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'scenario = "{PAPER_STEP}"\ncontrollers = ["hinf_cancel"]\nmethod = "grid"\n'
                     "[vary.computation_delay_samples]\nvalues = [0, 1]\n[criteria]\nmax_overshoot_pct = 10.0\n")
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out), "--workers", "1", "--quiet", "--json"]) == 0
    report = _strict_json(capsys.readouterr().out)
    (row,) = report["yields"]
    table = pd.read_parquet(out / "sweep.parquet")
    assert row["controller"] == "hinf_cancel" and row["runs"] == len(table) == 2
    assert row["passed"] == int(table["passed"].sum()) and row["yield"] == row["passed"] / 2
    assert row["ci_low"] <= row["yield"] <= row["ci_high"]


def test_exporters_json_give_the_path(capsys, tmp_path):
    for argv, name in ((["export-fmu", "--modes", "2"], "Plant.fmu"), (["export-controller", "hinf_cancel"], "K.fmu"),
                       (["export-ssp", str(PAPER_STEP)], "loop.ssp")):
        target = tmp_path / name
        assert main([*argv, "-o", str(target), "--json"]) == 0
        assert _strict_json(capsys.readouterr().out) == {"path": str(target)}
        assert target.is_file()
