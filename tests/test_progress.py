"""Progress lines of a run: what the design and build stages say of the cache, and the write stage's files."""

from __future__ import annotations

import shutil

from piezobench import defaults as D
from piezobench.testbench import runner
from piezobench.testbench.cli import main

STEP = '[command]\ntype = "step"\namplitude_um = 10\n'


def _runs(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text(STEP)
    return runner.plan(runner.load([scenario]))


def test_design_and_build_say_designed_and_built_only_when_they_were(tmp_path, monkeypatch):
    """From an empty cache the design is made and the FMU compiled; the same stages again read both from it."""
    monkeypatch.setenv(D.CACHE_ENV, str(tmp_path / "cache"))
    runs = _runs(tmp_path)
    plant, rate = runs[0].scenario.plant, runs[0].scenario.loop_rate_hz
    what = f"plant {plant.key()} at {rate:g} Hz"
    cold = []
    runner.design(runs, cold.append)
    runner.build(runs, cold.append)
    assert cold[0] == f"designing the controllers for {what}"
    assert cold[1].startswith(f"built the plant FMU {plant.truth_key()} in ") and cold[1].endswith(" s")
    assert len(cold) == 2  # one design and one FMU for the scenario's three controllers

    warm = []
    runs = _runs(tmp_path)
    runner.design(runs, warm.append)
    runner.build(runs, warm.append)
    assert warm == [f"designs for {what} from the cache", f"plant FMU {plant.truth_key()} from the cache"]

    shutil.rmtree(tmp_path / "cache" / "designs")  # the FMU is still there: only the design is made again
    again = []
    runs = _runs(tmp_path)
    runner.design(runs, again.append)
    runner.build(runs, again.append)
    assert again == [f"designing the controllers for {what}", f"plant FMU {plant.truth_key()} from the cache"]


def test_the_write_stage_shows_its_progress_and_quiet_shows_nothing(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text(STEP)
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err.splitlines()
    written = err[err.index(f"writing results to {tmp_path / 'out'}") + 1:]
    labels = [f"s__{name}" for name in ("hinf_cancel", "pi_double_lead", "open_loop")]
    assert written == [*(f"time series {i}/3: runs/{label}.csv" for i, label in enumerate(labels, 1)),
                       "plots 1/2: s", "plots 2/2: robustness of design 1", "summary, report and manifest"]

    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
