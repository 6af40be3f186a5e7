"""Acceptance tests: the paper's claims (Chao et al. 2011, section 7) in simulation.

Each test runs the real chain on the paper's scenario files: plant FMU loaded with fmpy,
Python blocks (sensor, controller, amplifier) at 20 kHz, scoring, result files. The
controllers see only the design model (2 modes, Everett table from the 20 V sub-grid of
Table 2); the FMU is the truth (4 modes, all 28 points).

Where a claim does not hold in simulation the test says so (strict xfail) with the reason
that was found; it is not tuned to pass.
"""

import numpy as np
import pandas as pd
import pytest

from loop_theory import linear_ellipses_um2
from piezobench.testbench.truth import build_truth
from piezobench.testbench.runner import PAPER_SUITE, run_suite
from reference_summary import assert_matches_reference
from piezobench.testbench.scenario import load_scenario

pytestmark = pytest.mark.slow


@pytest.fixture
def suite(paper_suite):
    return paper_suite


def score(suite, scenario, controller, key):
    return float(suite[0].loc[(scenario, controller), key])


def test_summary_matches_the_committed_reference(suite):
    # tests/data/paper_summary.csv, at the tolerance reference_summary.py derives from measured sensitivity
    _, out = suite
    assert_matches_reference(pd.read_csv(out / "summary.csv"))


def test_a_rerun_gives_the_same_bytes(suite, tmp_path):
    # bit-determinism on one machine: the same suite again (designs and FMU from the cache) writes the
    # same summary (but wall_s) and the same time series, byte for byte
    _, out = suite
    run_suite([PAPER_SUITE], out_dir=tmp_path, jobs=1, progress=False)
    for name in sorted(p.name for p in (out / "runs").glob("*.csv")):
        assert (tmp_path / "runs" / name).read_bytes() == (out / "runs" / name).read_bytes(), name
    first, again = (pd.read_csv(folder / "summary.csv").drop(columns="wall_s") for folder in (out, tmp_path))
    assert first.to_csv(index=False) == again.to_csv(index=False)


def test_suite_writes_every_result_file(suite):
    summary, out = suite
    assert len(summary) == 9  # 3 scenarios x 3 controllers
    assert (out / "summary.csv").is_file() and (out / "report.md").is_file() and (out / "manifest.json").is_file()
    assert len(list((out / "runs").glob("*.csv"))) == 9
    on_disk = pd.read_csv(out / "summary.csv")
    assert set(on_disk["controller"]) == {"hinf_cancel", "pi_double_lead", "open_loop"}


def test_loop_areas_are_explained_by_phase_lag(suite):
    # Why the loop-area xfails of test_claims.py: a linear loop with |T| and phase lag phi at the command
    # frequency traces an ellipse of area pi a^2 |T| sin(phi) (a = 50 um, the sine's half range). The
    # closed loop of H-infinity + cancellation on the truth plant's linear model predicts the
    # simulated loop area within 25 % (the rest: cancellation error of the 20 V model,
    # sensor noise, the 10 V grid); the open loop's area is the plant's own phase lag at 10 Hz
    # plus the small loops of its ringing (below).
    sc = load_scenario(PAPER_SUITE / "sine_10hz.toml")
    design, ellipse, plant_ellipse = linear_ellipses_um2(sc)
    assert score(suite, "sine_10hz", "hinf_cancel", "loop_area_um2") == pytest.approx(ellipse, rel=0.25)
    open_area = score(suite, "sine_10hz", "open_loop", "loop_area_um2")
    # Inside the first 10 V cell the plant has no hysteresis (Eq 9's plane): its static map is affine in V,
    # with the slope of the plane (not the secant gain g0 the open loop divides by), so the open loop is
    # linear, r -> y = (slope / g0) G(jw)/G(0) r: its ellipse uses that slope, taken from the truth's static
    # Preisach map on the run's own voltage. On top of the ellipse the enclosed area counts the small loops
    # of mode 1 still ringing from the start (tau = 1 / (zeta w1) = 71 ms; the window starts at 0.1 s);
    # scored after ten periods instead (ringing down by e^-14) the area is the ellipse alone.
    from dataclasses import replace
    from piezobench.models.preisach import PreisachOperator
    from piezobench.testbench import runner
    run = pd.read_csv(suite[1] / "runs" / "sine_10hz__open_loop.csv")
    V = run["V_V"].to_numpy()[run["t_s"].to_numpy() >= 0.1]
    truth = build_truth(design.plant)
    op = PreisachOperator(truth.everett, truth.deadband_V, truth.memory_capacity)
    y_static = truth.static_gain_m_per_V * 1e6 * op.apply(run["V_V"].to_numpy())[-V.size:]
    slope, _ = np.polyfit(V, y_static, 1)
    assert np.ptp(y_static - slope * V) < 1e-6 * np.ptp(y_static)  # affine: no hysteresis in this cell
    open_ellipse = plant_ellipse * slope / design.g0_um_per_V
    assert open_area > open_ellipse
    late = replace(sc, scoring=replace(sc.scoring, settle_periods=10), duration_s=1.2, duration_explicit=True)
    runs = [runner.Run(late, "open_loop")]
    runner.design(runs), runner.build(runs), runner.execute(runs)
    late_area = float(runner.score(runs)["loop_area_um2"].iloc[0])
    # 2 %: what is left after ten periods is the ringing's e^-14 and the sampling of 2000 points a period
    assert late_area == pytest.approx(open_ellipse, rel=0.02)


def test_open_loop_stays_in_the_first_cell_and_feedback_leaves_it(suite):
    # the reason of the two xfails above, pinned: the open loop never reaches the 10 V grid line of Table 2,
    # the tracking feedback loops pass it
    for scenario in ("sine_1hz", "sine_10hz"):
        assert score(suite, scenario, "open_loop", "peak_voltage_V") < 10.0
        assert score(suite, scenario, "hinf_cancel", "peak_voltage_V") > 10.0
