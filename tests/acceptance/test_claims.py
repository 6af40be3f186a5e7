"""Acceptance tests: the paper's claims (Chao et al. 2011, section 7), on two truths.

Each claim runs on the paper's suite (scenarios/paper/: the plant of the paper, Eqs 8-9 on Table 2, rate
independent) and on the realistic one (scenarios/realistic/: creep 1.5 %/decade, the smooth Preisach density,
one sample of computation delay, the paper's 0.1 um sensor), through the whole chain: plant FMU loaded with
fmpy, Python blocks at 20 kHz, scoring, result files. The controllers see only the design model (2 modes,
Everett table from the 20 V sub-grid of Table 2) on both. Where a claim does not hold the test says so (a
strict xfail) with the reason found; nothing is tuned to make a claim hold.
"""

import pytest

pytestmark = pytest.mark.slow

PREFIX = {"paper": "", "realistic": "realistic_"}


@pytest.fixture(params=["paper", "realistic"])
def truth(request):
    return request.param


def _xfail(reasons):
    """Parameters for the two truths, each a strict xfail with its reason where given."""
    return [pytest.param(t, marks=pytest.mark.xfail(strict=True, reason=reasons[t])) if t in reasons else t
            for t in ("paper", "realistic")]


@pytest.fixture
def score(request, paper_suite, realistic_suite):
    def value(truth, scenario, controller, key):
        summary = (paper_suite if truth == "paper" else realistic_suite)[0]
        return float(summary.loc[(PREFIX[truth] + scenario, controller), key])
    return value


SATURATES = ("after the first rise the loop asks for less effective voltage than the canceller's model can "
             "give once the beam has risen (its remanence), while the H-infinity controller's notches ring; the "
             "command dips below 0 V for a few samples and the 0-60 V amplifier clips it. The step still settles. "
             "A bipolar amplifier would not help: the Preisach model is identified on 0-60 V only.")
PI_KICK = ("the PI + double-lead that stays stable with one sample of computation delay on the truth needs its "
           "crossover at 1.1 f1 with 30 deg budgeted for the delay (at 1.2 f1 and above every tuning is unstable "
           "or keeps < 1.5 dB; docs/design_notes.md), and so tuned it kicks to about the final voltage (9.5-9.9 V, "
           "the same as H-infinity). The earlier 1.3 f1 tuning kicked to 19 V but went unstable with one sample "
           "of delay (max |z| 1.0087).")
OPEN_LOOP_IN_FIRST_CELL = (
    "The open loop divides the command by the secant gain (14.26 um/V) and so stays below 7.7 V, inside the "
    "first 10 V cell of Table 2's grid, where the Everett function is a plane (Eq 9) and the plant has no "
    "hysteresis: its loops are the beam's phase lag (and, in the first periods, mode 1 still ringing).")
FEEDBACK_PAST_THE_GRID_LINE = (
    "The feedback loops that track the full 100 um drive the beam up to 10.2-10.8 V and over larger voltage "
    "and displacement swings (on the paper plant past the 10 V grid line, where the interpolated Everett "
    "function has hysteresis); a loop that tracks less (PI + double-lead at 10 Hz, peak 7.7-8 V) has a small "
    "voltage loop.")
REALISTIC_OPEN_LOOP = ("On the realistic truth the open loop's loops do show hysteresis and creep lag (smooth "
                       "density): ")


def test_step_100um_settles_within_50ms_far_from_the_60V_limit(truth, score):
    # "positions within 0.05 s for a long range of 100 um" (Fig 14, conclusion 2); the drive peaks far below
    # the actuator's 60 V (the paper's M_u)
    assert score(truth, "step_100um", "hinf_cancel", "settling_time_s") < 0.05
    assert 0.0 < score(truth, "step_100um", "hinf_cancel", "peak_voltage_V") < 0.5 * 60.0


@pytest.mark.parametrize("truth", _xfail({"paper": "Does not hold in simulation: " + SATURATES,
                                          "realistic": "Does not hold, as on the paper plant: " + SATURATES}))
def test_step_100um_never_saturates(truth, score):
    assert score(truth, "step_100um", "hinf_cancel", "saturation_time_s") == 0.0


@pytest.mark.parametrize("truth", _xfail({"paper": "Does not hold with a delay-robust baseline: " + PI_KICK,
                                          "realistic": "Does not hold, as on the paper plant: " + PI_KICK}))
def test_pi_double_lead_needs_the_larger_impulsive_effort_on_the_step(truth, score):
    # Fig 15: similar accuracy, but "the large impulsive control effort required by PI-double-lead"
    assert score(truth, "step_100um", "pi_double_lead", "peak_voltage_V") > \
        1.5 * score(truth, "step_100um", "hinf_cancel", "peak_voltage_V")


def test_pi_double_lead_reaches_similar_accuracy_on_the_step(truth, score):
    # Fig 15: "similar accuracy": it settles (verified) with a steady-state error within 1 % of the step
    assert score(truth, "step_100um", "pi_double_lead", "settling_time_s") < 0.5
    assert abs(score(truth, "step_100um", "pi_double_lead", "steady_state_error_um")) < 1.0


def test_1hz_hinf_cancel_error_clearly_smaller_than_pi_double_lead(truth, score):
    # "much smaller errors for 1 Hz sinusoidal command" (Figs 16-17): at least a factor 2
    for key in ("rms_error_um", "max_error_um"):
        assert score(truth, "sine_1hz", "hinf_cancel", key) < 0.5 * score(truth, "sine_1hz", "pi_double_lead", key)


def test_hinf_cancel_error_grows_with_frequency(truth, score):
    # conclusion 3: "much smaller positioning errors for 1 Hz command than 10 Hz"
    assert score(truth, "sine_10hz", "hinf_cancel", "rms_error_um") > \
        2 * score(truth, "sine_1hz", "hinf_cancel", "rms_error_um")


def test_10hz_loop_area_hinf_cancel_smaller_than_pi_double_lead(truth, score):
    # Fig 19, first half of the claim, on the command-displacement loop
    assert score(truth, "sine_10hz", "hinf_cancel", "loop_area_um2") < \
        score(truth, "sine_10hz", "pi_double_lead", "loop_area_um2")


@pytest.mark.parametrize("truth", _xfail({
    "paper": "Does not hold in simulation (command-displacement loop). " + OPEN_LOOP_IN_FIRST_CELL
             + " At 10 Hz that is 29 um^2, while a feedback loop adds its phase-lag ellipse pi a^2 |T| sin(phi) "
             "(2,000-3,000 um^2). The paper's open-loop loops are experiments on a real, rate-dependent beam. "
             "See test_paper_claims.py::test_loop_areas_are_explained_by_phase_lag.",
    "realistic": "Does not hold on the realistic truth either. " + REALISTIC_OPEN_LOOP + "its 10 Hz loop grows "
                 "from 29 um^2 on the paper plant to 105 um^2, but a feedback loop's phase-lag ellipse is "
                 "~2,500 um^2. With 1.5 %/decade creep and Table 2's density the open-loop loop of a 100 um "
                 "command stays far below the paper's experimental one."}))
def test_10hz_loop_area_pi_double_lead_smaller_than_open_loop(truth, score):
    # Fig 19, second half of the claim
    assert score(truth, "sine_10hz", "pi_double_lead", "loop_area_um2") < \
        score(truth, "sine_10hz", "open_loop", "loop_area_um2")


@pytest.mark.parametrize("truth", _xfail({
    "paper": "Does not hold in simulation (voltage-displacement loop, Fig 19): cancellation + H-infinity has the "
             "largest voltage loop at 10 Hz (3.4 V um against 1.2 for PI + double-lead and 2.1 for the open "
             "loop). " + OPEN_LOOP_IN_FIRST_CELL + " " + FEEDBACK_PAST_THE_GRID_LINE,
    "realistic": "Does not hold on the realistic truth (Fig 19): 18 V um for cancellation + H-infinity against "
                 "3.3 for PI + double-lead and 6.3 for the open loop. " + REALISTIC_OPEN_LOOP + "but t"
                 + FEEDBACK_PAST_THE_GRID_LINE[1:]}))
def test_10hz_voltage_loop_hinf_cancel_smallest(truth, score):
    hinf = score(truth, "sine_10hz", "hinf_cancel", "voltage_loop_area_V_um")
    assert hinf < score(truth, "sine_10hz", "pi_double_lead", "voltage_loop_area_V_um")
    assert hinf < score(truth, "sine_10hz", "open_loop", "voltage_loop_area_V_um")


@pytest.mark.parametrize("truth", _xfail({
    "paper": "Does not hold in simulation (voltage-displacement loop, Fig 18): at 1 Hz the feedback loops' "
             "voltage loops (2.0 and 1.6 V um) are 13-16 times the open loop's (0.13 V um). "
             + OPEN_LOOP_IN_FIRST_CELL + " " + FEEDBACK_PAST_THE_GRID_LINE,
    "realistic": "Does not hold on the realistic truth (Fig 18): 16.5 and 15.9 V um for the feedback loops "
                 "against 5.2 V um for the open loop. " + REALISTIC_OPEN_LOOP + "but t"
                 + FEEDBACK_PAST_THE_GRID_LINE[1:]}))
def test_1hz_voltage_loops_of_feedback_slightly_smaller_than_open_loop(truth, score):
    open_loop = score(truth, "sine_1hz", "open_loop", "voltage_loop_area_V_um")
    for controller in ("hinf_cancel", "pi_double_lead"):
        assert score(truth, "sine_1hz", controller, "voltage_loop_area_V_um") < open_loop
