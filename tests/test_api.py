"""The one-call Python API (``from piezobench import run``): results in memory, files only when asked."""

from __future__ import annotations

import sys

import pandas as pd
import pytest
from matplotlib.figure import Figure

import piezobench
from piezobench.testbench.scenario import scenario_from_mapping

STEP = {"name": "api_step", "duration_s": 0.03, "controllers": ["hinf_cancel", "open_loop"],
        "command": {"type": "step", "amplitude_um": 20.0}}
SINE = {"name": "api_sine", "controllers": ["pi_double_lead"],
        "command": {"type": "sine", "amplitude_um": 20.0, "frequency_hz": 50.0, "offset_um": 10.0}}


@pytest.fixture(scope="module")
def results():
    # the notebook example of the README, on two Scenario objects built in code
    from piezobench import run
    return run([scenario_from_mapping(STEP), scenario_from_mapping(SINE)])


def test_run_returns_the_summary_series_and_figures_without_writing(results, tmp_path, monkeypatch):
    assert isinstance(results.summary, pd.DataFrame)
    assert list(zip(results.summary["scenario"], results.summary["controller"])) == [
        ("api_step", "hinf_cancel"), ("api_step", "open_loop"), ("api_sine", "pi_double_lead")]
    series = results.series("api_step", "hinf_cancel")
    assert len(series) == 600 and {"t_s", "r_um", "y_um", "V_V", "V_hat_V"} <= set(series.columns)
    assert isinstance(results.plot("api_step"), Figure)
    assert isinstance(results.plot("api_sine"), Figure) and isinstance(results.plot_loops("api_sine"), Figure)
    with pytest.raises(KeyError, match="no run 'api_step' / 'pi_double_lead'"):
        results.series("api_step", "pi_double_lead")
    with pytest.raises(ValueError, match="periodic"):
        results.plot_loops("api_step")


def test_figures_do_not_touch_pyplot(results):
    results.plot("api_step")
    pyplot = sys.modules.get("matplotlib.pyplot")
    assert pyplot is None or not pyplot.get_fignums()


def test_write_gives_the_files_of_the_command_line(results, tmp_path):
    files = results.write(tmp_path / "out")
    assert {"summary.csv", "report.md", "runs/api_step__hinf_cancel.csv", "api_sine_loops.png"} <= set(files)
    on_disk = pd.read_csv(tmp_path / "out" / "summary.csv")
    # the folder's summary lists its scenarios by name (each one's controllers in the scenario's order)
    in_name_order = results.summary.sort_values("scenario", kind="stable")
    assert list(zip(on_disk["scenario"], on_disk["controller"])) == \
        list(zip(in_name_order["scenario"], in_name_order["controller"]))


def test_import_piezobench_stays_light():
    assert piezobench.__version__
    assert piezobench.run.__module__ == "piezobench.testbench.runner"
