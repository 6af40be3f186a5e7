"""Acceptance tests: the paper's claims (Chao et al. 2011, section 7) in simulation.

Each test runs the real chain on the paper's scenario files: plant FMU loaded with fmpy,
Python blocks (sensor, controller, amplifier) at 20 kHz, scoring, result files. The
controllers see only the design model (2 modes, Everett table from the 20 V sub-grid of
Table 2); the FMU is the truth (4 modes, all 28 points).

Where a claim does not hold in simulation the test says so (strict xfail) with the reason
that was found; it is not tuned to pass.
"""

import math
from pathlib import Path

import control as ct
import numpy as np
import pandas as pd
import pytest

from piezobench.testbench.design import design_controllers
from piezobench.testbench.runner import PAPER_SUITE, run_suite
from piezobench.testbench.scenario import load_scenario

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_suite")
    summary = run_suite(None, out_dir=out, jobs=1, progress=False)
    return summary.set_index(["scenario", "controller"]), out


def score(suite, scenario, controller, key):
    return float(suite[0].loc[(scenario, controller), key])


REFERENCE_SUMMARY = Path(__file__).resolve().parents[1] / "data" / "paper_summary.csv"


def test_summary_matches_the_committed_reference(suite):
    # tests/data/paper_summary.csv is the paper suite's summary.csv (without wall_s), refreshed on purpose
    # only when an issue changes a metric. Text columns must be equal; numbers within 1e-9 relative: the
    # loop is deterministic, and 1e-9 is far above the round-off a different BLAS can add to the designs
    # (~1e-13 in the controller matrices) yet far below any change of behaviour.
    _, out = suite
    now = pd.read_csv(out / "summary.csv").drop(columns="wall_s")
    reference = pd.read_csv(REFERENCE_SUMMARY)
    assert list(now.columns) == list(reference.columns)
    pd.testing.assert_frame_equal(now, reference, check_exact=False, rtol=1e-9, atol=1e-12)


def test_suite_writes_every_result_file(suite):
    summary, out = suite
    assert len(summary) == 9  # 3 scenarios x 3 controllers
    assert (out / "summary.csv").is_file() and (out / "report.md").is_file() and (out / "manifest.json").is_file()
    assert len(list((out / "runs").glob("*.csv"))) == 9
    on_disk = pd.read_csv(out / "summary.csv")
    assert set(on_disk["controller"]) == {"hinf_cancel", "pi_double_lead", "open_loop"}


def test_step_100um_settles_within_50ms_far_from_the_60V_limit(suite):
    # "positions within 0.05 s for a long range of 100 um" (Fig 14, conclusion 2); the drive
    # peaks far below the actuator's 60 V (the paper's M_u)
    assert score(suite, "step_100um", "hinf_cancel", "settling_time_s") < 0.05
    assert 0.0 < score(suite, "step_100um", "hinf_cancel", "peak_voltage_V") < 0.5 * 60.0


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold in simulation: for 8 samples (0.4 ms, 1.40-1.75 ms after the step) the "
    "loop asks for less effective voltage than the canceller's model can give once the beam "
    "has risen (its remanence), while the H-infinity controller's notches ring after the first "
    "rise to ~4.4 V; the command dips to -0.42 V and the 0-60 V amplifier clips it at 0 V. The "
    "step still settles in 27 ms. A bipolar amplifier would not help: the Preisach model is "
    "identified on 0-60 V only."))
def test_step_100um_never_saturates(suite):
    assert score(suite, "step_100um", "hinf_cancel", "saturation_time_s") == 0.0


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold with a PI + double-lead that stays stable with one sample of computation delay on the "
    "truth plant: that needs its crossover at 1.1 f1 with 30 deg budgeted for the delay (at 1.2 f1 and above "
    "every tuning is unstable or keeps < 1.5 dB; docs/design_notes.md), and so tuned its kick is about half "
    "the final voltage: peak 9.0 V against H-infinity's 9.5 V. The earlier 1.3 f1 tuning kicked to 19 V but "
    "went unstable with one sample of delay (max |z| 1.0087)."))
def test_pi_double_lead_needs_the_larger_impulsive_effort_on_the_step(suite):
    # Fig 15: similar accuracy, but "the large impulsive control effort required by PI-double-lead"
    assert score(suite, "step_100um", "pi_double_lead", "peak_voltage_V") > \
        1.5 * score(suite, "step_100um", "hinf_cancel", "peak_voltage_V")


def test_1hz_hinf_cancel_error_clearly_smaller_than_pi_double_lead(suite):
    # "much smaller errors for 1 Hz sinusoidal command" (Figs 16-17): at least a factor 2
    assert score(suite, "sine_1hz", "hinf_cancel", "rms_error_um") < \
        0.5 * score(suite, "sine_1hz", "pi_double_lead", "rms_error_um")
    assert score(suite, "sine_1hz", "hinf_cancel", "max_error_um") < \
        0.5 * score(suite, "sine_1hz", "pi_double_lead", "max_error_um")


def test_hinf_cancel_error_grows_with_frequency(suite):
    # conclusion 3: "much smaller positioning errors for 1 Hz command than 10 Hz"
    assert score(suite, "sine_10hz", "hinf_cancel", "rms_error_um") > \
        2 * score(suite, "sine_1hz", "hinf_cancel", "rms_error_um")


def test_10hz_loop_area_hinf_cancel_smaller_than_pi_double_lead(suite):
    # Fig 19, first half of the claim
    assert score(suite, "sine_10hz", "hinf_cancel", "loop_area_um2") < \
        score(suite, "sine_10hz", "pi_double_lead", "loop_area_um2")


OPEN_LOOP_IN_FIRST_CELL = (
    "The open loop divides the command by the secant gain (14.26 um/V) and so stays below 7.7 V, inside the "
    "first 10 V cell of Table 2's grid, where the Everett function is a plane (Eq 9) and the plant has no "
    "hysteresis: its loops are the beam's phase lag (and, in the first periods, mode 1 still ringing). ")


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold in simulation (command-displacement loop). " + OPEN_LOOP_IN_FIRST_CELL +
    "At 10 Hz that is 29 um^2, while a feedback loop adds its phase-lag ellipse pi a^2 |T| sin(phi) "
    "(2,000-3,000 um^2). The paper's open-loop loops are experiments on a real, rate-dependent beam. "
    "See test_loop_areas_are_explained_by_phase_lag."))
def test_10hz_loop_area_pi_double_lead_smaller_than_open_loop(suite):
    # Fig 19, second half of the claim
    assert score(suite, "sine_10hz", "pi_double_lead", "loop_area_um2") < \
        score(suite, "sine_10hz", "open_loop", "loop_area_um2")


def test_loop_areas_are_explained_by_phase_lag(suite):
    # Why the xfail above: a linear loop with |T| and phase lag phi at the command frequency
    # traces an ellipse of area pi a^2 |T| sin(phi) (a = 50 um, the sine's half range). The
    # closed loop of H-infinity + cancellation on the truth plant's linear model predicts the
    # simulated loop area within 25 % (the rest: cancellation error of the 20 V model,
    # sensor noise, the 10 V grid); the open loop's area is the plant's own phase lag at 10 Hz
    # plus its hysteresis lobe. The two lobes turn opposite ways; the enclosed area counts both.
    sc = load_scenario(PAPER_SUITE / "sine_10hz.toml")
    design = design_controllers(sc.plant, sc.loop_rate_hz)
    fs, f, a = sc.loop_rate_hz, sc.command.frequency_hz, sc.command.amplitude_um / 2
    z = np.exp(2j * math.pi * f / fs)
    G = ct.sample_system(design.truth.modal.state_space(unit="um"), 1 / fs, "zoh")
    L = G(z) * ct.ss(design.hinf.K_d)(z)
    T = L / (1 + L)
    ellipse = math.pi * a * a * abs(T) * math.sin(-np.angle(T))
    assert score(suite, "sine_10hz", "hinf_cancel", "loop_area_um2") == pytest.approx(ellipse, rel=0.25)
    # the sampled plant G(z) (ZOH), as the loop sees it: it carries the hold's half-sample lag (0.09 deg at
    # 10 Hz), as large as the beam's own phase lag there (0.1 deg)
    Gz = G(z) / (design.truth.modal.static_gain_m_per_V * 1e6)
    plant_ellipse = math.pi * a * a * abs(Gz) * math.sin(-np.angle(Gz))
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
    op = PreisachOperator(design.truth.everett, design.truth.deadband_V, design.truth.memory_capacity)
    y_static = design.truth.static_gain_m_per_V * 1e6 * op.apply(run["V_V"].to_numpy())[-V.size:]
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


# ---------------------------------------------------------------- Figs 18-19: voltage-displacement loops

FEEDBACK_PAST_THE_GRID_LINE = (
    "The feedback loops that track the full 100 um drive the beam up to 10.2-10.4 V, past the 10 V grid "
    "line, where the interpolated Everett function does have hysteresis, and their voltage and displacement "
    "swings are larger; the voltage loop of a loop that tracks less (PI + double-lead at 10 Hz, peak 7.7 V) "
    "stays small. ")


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold in simulation (voltage-displacement loop, Fig 19): cancellation + H-infinity has the "
    "largest voltage loop at 10 Hz (3.4 V um against 1.2 for PI + double-lead and 2.1 for the open loop). "
    + OPEN_LOOP_IN_FIRST_CELL + FEEDBACK_PAST_THE_GRID_LINE))
def test_10hz_voltage_loop_hinf_cancel_smallest(suite):
    hinf = score(suite, "sine_10hz", "hinf_cancel", "voltage_loop_area_V_um")
    assert hinf < score(suite, "sine_10hz", "pi_double_lead", "voltage_loop_area_V_um")
    assert hinf < score(suite, "sine_10hz", "open_loop", "voltage_loop_area_V_um")


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold in simulation (voltage-displacement loop, Fig 18): at 1 Hz the feedback loops' voltage "
    "loops (2.0 and 1.6 V um) are 13-16 times the open loop's (0.13 V um). "
    + OPEN_LOOP_IN_FIRST_CELL + FEEDBACK_PAST_THE_GRID_LINE))
def test_1hz_voltage_loops_of_feedback_slightly_smaller_than_open_loop(suite):
    open_loop = score(suite, "sine_1hz", "open_loop", "voltage_loop_area_V_um")
    for controller in ("hinf_cancel", "pi_double_lead"):
        assert score(suite, "sine_1hz", controller, "voltage_loop_area_V_um") < open_loop


def test_open_loop_stays_in_the_first_cell_and_feedback_leaves_it(suite):
    # the reason of the two xfails above, pinned: the open loop never reaches the 10 V grid line of Table 2,
    # the tracking feedback loops pass it
    for scenario in ("sine_1hz", "sine_10hz"):
        assert score(suite, scenario, "open_loop", "peak_voltage_V") < 10.0
        assert score(suite, scenario, "hinf_cancel", "peak_voltage_V") > 10.0
