"""Long runs are streamed: scored while they run, their time series written chunk by chunk (runner, output).

The runner streams runs longer than ``runner.STREAM_MIN_SAMPLES``; here the threshold is lowered to 0 and
the loop's chunk to a few samples, so that short runs take the streamed path and can be compared with
the same runs held whole. Scores: extremes and loop areas are the same numbers (the same functions on
the same samples); RMS values sum their squares per chunk, which changes only the rounding (1e-15
relative), hence rtol 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

import piezobench.testbench.cosim as cosim
import piezobench.testbench.runner as runner
from piezobench.testbench.runner import run
from piezobench.testbench.scoring import SCORE_KEYS

SINE = """
name = "{name}"
controllers = ["hinf_cancel", "open_loop"]
[command]
type = "sine"
amplitude_um = 60.0
offset_um = 20.0
frequency_hz = 50.0
"""

STAIRCASE = """
name = "stairs"
controllers = ["pi_double_lead"]
[command]
type = "staircase"
levels_um = [20.0, 60.0, 40.0]
dwell_s = 0.01
"""


def _scenario(tmp_path, text, output=""):
    path = tmp_path / "case.toml"
    path.write_text(text + output)
    return path


@pytest.fixture
def streamed(monkeypatch):
    """Every non-step run streamed, in chunks of 7 samples."""
    monkeypatch.setattr(runner, "STREAM_MIN_SAMPLES", 0)
    monkeypatch.setattr(cosim, "CHUNK_SAMPLES", 7)


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The sine scenario held whole (three 50 Hz periods: 1200 samples), with its result files."""
    tmp = tmp_path_factory.mktemp("whole")
    results = run(_scenario(tmp, SINE.format(name="sine")), out_dir=tmp / "out")
    return results, tmp / "out"


def test_a_streamed_periodic_run_scores_as_the_whole_run(whole, streamed, tmp_path):
    held, held_out = whole
    results = run(_scenario(tmp_path, SINE.format(name="sine")), out_dir=tmp_path / "out")
    assert all(r.streamed for r in results.runs) and not any(r.streamed for r in held.runs)
    for (_, now), (_, then) in zip(results.summary.iterrows(), held.summary.iterrows()):
        assert now["steps"] == then["steps"] == 1200
        for key in SCORE_KEYS:
            assert now[key] == pytest.approx(then[key], rel=1e-12, nan_ok=True), key
        assert np.isfinite(now["loop_area_um2"]) and now["peak_slew_V_per_s"] == then["peak_slew_V_per_s"]
    # the same CSV bytes, written chunk by chunk; the kept series is the steady-state window at full rate
    for name in ("sine__hinf_cancel.csv", "sine__open_loop.csv"):
        assert (tmp_path / "out" / "runs" / name).read_bytes() == (held_out / "runs" / name).read_bytes()
    assert not list((tmp_path / "out" / "runs").glob(".*.tmp"))
    steady = results.series("sine", "hinf_cancel")
    full = held.series("sine", "hinf_cancel")
    t0, t1 = 0.02, 0.06  # periods 2 and 3 of the 50 Hz sine
    pd.testing.assert_frame_equal(steady, full[(full.t_s > t0 - 2.5e-5) & (full.t_s < t1 - 2.5e-5)]
                                  .reset_index(drop=True))
    assert (tmp_path / "out" / "sine_tracking.png").is_file() and (tmp_path / "out" / "sine_loops.png").is_file()
    # a warm rerun leaves the streamed CSV untouched (its digest was computed while it was written)
    before = (tmp_path / "out" / "runs" / "sine__open_loop.csv").stat().st_mtime_ns
    run(_scenario(tmp_path, SINE.format(name="sine")), out_dir=tmp_path / "out")
    assert (tmp_path / "out" / "runs" / "sine__open_loop.csv").stat().st_mtime_ns == before
    assert not list((tmp_path / "out" / "runs").glob(".*.tmp"))


@pytest.mark.parametrize("stream", [False, True])
def test_decimate_writes_every_third_row(whole, monkeypatch, tmp_path, stream):
    if stream:
        monkeypatch.setattr(runner, "STREAM_MIN_SAMPLES", 0)
        monkeypatch.setattr(cosim, "CHUNK_SAMPLES", 7)
    held, held_out = whole
    results = run(_scenario(tmp_path, SINE.format(name="sine"), "[output]\ndecimate = 3\n"), out_dir=tmp_path / "out")
    written = pd.read_csv(tmp_path / "out" / "runs" / "sine__hinf_cancel.csv")
    full = pd.read_csv(held_out / "runs" / "sine__hinf_cancel.csv")
    assert len(written) == 400
    pd.testing.assert_frame_equal(written, full.iloc[::3].reset_index(drop=True))
    # scores use every sample
    pd.testing.assert_series_equal(results.summary["max_error_um"], held.summary["max_error_um"])


@pytest.mark.parametrize("stream", [False, True])
def test_time_series_none_writes_no_csv_but_scores_and_plots(whole, monkeypatch, tmp_path, stream):
    if stream:
        monkeypatch.setattr(runner, "STREAM_MIN_SAMPLES", 0)
    held, _ = whole
    out = tmp_path / "out"
    results = run(_scenario(tmp_path, SINE.format(name="sine"), '[output]\ntime_series = "none"\n'), out_dir=out)
    assert not list((out / "runs").iterdir())
    assert (out / "sine_tracking.png").is_file() and (out / "sine_loops.png").is_file()
    assert all(not f.startswith("runs/") for f in results.write(tmp_path / "again"))
    for key in ("rms_error_um", "max_error_um", "loop_area_um2", "peak_voltage_V"):
        np.testing.assert_allclose(results.summary[key], held.summary[key], rtol=1e-12)


def test_a_streamed_staircase_is_scored_without_a_time_plot(monkeypatch, tmp_path):
    held = run(_scenario(tmp_path, STAIRCASE))
    monkeypatch.setattr(runner, "STREAM_MIN_SAMPLES", 0)
    monkeypatch.setattr(cosim, "CHUNK_SAMPLES", 5)
    out = tmp_path / "out"
    results = run(_scenario(tmp_path, STAIRCASE), out_dir=out)
    assert results.runs[0].series is None
    for key in SCORE_KEYS:
        now, then = results.summary.loc[0, key], held.summary.loc[0, key]
        assert now == pytest.approx(then, rel=1e-12) or (math.isnan(now) and math.isnan(then)), key
    assert (out / "runs" / "stairs__pi_double_lead.csv").read_bytes().count(b"\n") == 601
    assert not (out / "stairs_step.png").exists()
    assert "stairs: no time plot" in (out / "report.md").read_text()
    with pytest.raises(ValueError, match="streamed"):
        results.plot("stairs")


def test_streamed_runs_in_worker_processes_write_the_same_files(whole, streamed, tmp_path):
    # with jobs = 2 each worker streams its run's CSV into runs/ and returns the temporary file's path
    held, held_out = whole
    results = run(_scenario(tmp_path, SINE.format(name="sine")), out_dir=tmp_path / "out", jobs=2)
    assert all(r.streamed for r in results.runs)
    for name in ("sine__hinf_cancel.csv", "sine__open_loop.csv"):
        assert (tmp_path / "out" / "runs" / name).read_bytes() == (held_out / "runs" / name).read_bytes()
    assert not list((tmp_path / "out" / "runs").glob(".*.tmp"))
    np.testing.assert_allclose(results.summary["rms_error_um"], held.summary["rms_error_um"], rtol=1e-12)


def test_a_streamed_run_honours_the_fmu_parameters_and_the_bounds(monkeypatch):
    # a sweep sets FMU parameters and bounds on each run; a streamed run steps the same Loop as a held one
    monkeypatch.setattr(runner, "STREAM_MIN_SAMPLES", 1000)
    scenario = next(sc for sc in runner.load() if sc.name == "sine_10hz")  # 6,000 samples: streamed here

    def streamed(**fields):
        done, = runner.plan([scenario])[:1]
        for name, value in fields.items():
            setattr(done, name, value)
        runner.design([done])
        runner.build([done])
        runner.execute([done])
        assert done.streamed
        return done

    nominal = streamed(controller="open_loop")
    assert nominal.unbounded_at_s is None and nominal.n_samples == scenario.n_samples
    # twice the FMU's gain: twice the open loop's displacement, so its RMS error against the same command grows
    doubled = streamed(controller="open_loop", fmu_parameters={"gain_scale": 2.0})
    assert doubled.scores["rms_error_um"] > 2 * nominal.scores["rms_error_um"]
    # a 1 um bound: the loop stops within a check block of leaving it, and says when
    bounded = streamed(controller="open_loop", bounds=(1.0, math.inf))
    assert bounded.unbounded_at_s is not None and bounded.n_samples < scenario.n_samples
    assert bounded.unbounded_at_s == pytest.approx(bounded.n_samples * scenario.loop_period_s)
