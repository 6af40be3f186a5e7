"""Acceptance tests: the paper's claims (Chao et al. 2011, section 7) on a realistic truth.

scenarios/realistic/ runs the paper's three experiments on a truth with creep (1.5 %/decade), the
smooth Preisach density (small-signal hysteresis), one sample of computation delay and the paper's
0.1 um sensor; the controllers are still designed on the paper's rate-independent model (2 modes,
Everett table from the 20 V sub-grid). Mirrors tests/acceptance/test_paper_claims.py: each claim
holds or is a strict xfail with the reason found. The physics is not tuned to make a claim hold
(docs/physics_notes.md gives where its numbers come from).

Note: ``[loop] computation_delay_samples = 1`` is written in the scenarios, but on this branch the
runner does not apply the delay yet (another branch wires it into the loop); these numbers are
without it until then.
"""

import math
from pathlib import Path

import control as ct
import numpy as np
import pytest

from piezobench.testbench.design import design_controllers
from piezobench.testbench.runner import run_suite
from piezobench.testbench.scenario import load_scenario

pytestmark = pytest.mark.slow

REALISTIC = Path(__file__).resolve().parents[2] / "scenarios" / "realistic"


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("realistic_suite")
    summary = run_suite([REALISTIC], out_dir=out, jobs=1, progress=False)
    return summary.set_index(["scenario", "controller"]), out


def score(suite, scenario, controller, key):
    return float(suite[0].loc[("realistic_" + scenario, controller), key])


def test_the_scenarios_carry_the_realistic_truth():
    for name in ("step_100um", "sine_1hz", "sine_10hz"):
        sc = load_scenario(REALISTIC / f"realistic_{name}.toml")
        assert (sc.plant.creep_pct_per_decade, sc.plant.preisach_density) == (1.5, "smooth")
        assert sc.loop.computation_delay_samples == 1 and sc.sensor.resolution_um == 0.1
        assert sc.plant.design.preisach_data == "holdout20"   # the design model stays the paper's


def test_step_100um_settles_within_50ms_far_from_the_60V_limit(suite):
    assert score(suite, "step_100um", "hinf_cancel", "settling_time_s") < 0.05
    assert 0.0 < score(suite, "step_100um", "hinf_cancel", "peak_voltage_V") < 0.5 * 60.0


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold, as on the paper plant: after the first rise the loop asks for less effective "
    "voltage than the canceller's model can give (the remanence) while the H-infinity notches ring, "
    "and the 0-60 V amplifier clips the command at 0 V for a few samples (0.35 ms here)."))
def test_step_100um_never_saturates(suite):
    assert score(suite, "step_100um", "hinf_cancel", "saturation_time_s") == 0.0


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold, as on the paper plant: the PI + double-lead that stays stable with one sample of "
    "delay has its crossover at 1.1 f1 and kicks to about the final voltage (9.4 V against "
    "H-infinity's 10.0 V); the realistic truth does not change the designs."))
def test_pi_double_lead_needs_the_larger_impulsive_effort_on_the_step(suite):
    assert score(suite, "step_100um", "pi_double_lead", "peak_voltage_V") > \
        1.5 * score(suite, "step_100um", "hinf_cancel", "peak_voltage_V")


def test_1hz_hinf_cancel_error_clearly_smaller_than_pi_double_lead(suite):
    # "much smaller errors for 1 Hz sinusoidal command": at least a factor 2, as on the paper plant
    assert score(suite, "sine_1hz", "hinf_cancel", "rms_error_um") < \
        0.5 * score(suite, "sine_1hz", "pi_double_lead", "rms_error_um")
    assert score(suite, "sine_1hz", "hinf_cancel", "max_error_um") < \
        0.5 * score(suite, "sine_1hz", "pi_double_lead", "max_error_um")


def test_hinf_cancel_error_grows_with_frequency(suite):
    assert score(suite, "sine_10hz", "hinf_cancel", "rms_error_um") > \
        2 * score(suite, "sine_1hz", "hinf_cancel", "rms_error_um")


def test_10hz_loop_area_hinf_cancel_smaller_than_pi_double_lead(suite):
    assert score(suite, "sine_10hz", "hinf_cancel", "loop_area_um2") < \
        score(suite, "sine_10hz", "pi_double_lead", "loop_area_um2")


@pytest.mark.xfail(strict=True, reason=(
    "Does not hold on the realistic truth either. The open loop now has real hysteresis (smooth "
    "density) and creep lag: its 10 Hz loop grows from ~18 um^2 on the paper plant to ~90 um^2, "
    "but a feedback loop's phase-lag ellipse is ~2,500 um^2. With 1.5 %/decade creep and Table 2's "
    "density the open-loop loop of a 100 um command stays far below the paper's experimental one."))
def test_10hz_loop_area_pi_double_lead_smaller_than_open_loop(suite):
    assert score(suite, "sine_10hz", "pi_double_lead", "loop_area_um2") < \
        score(suite, "sine_10hz", "open_loop", "loop_area_um2")


def test_loop_areas_are_explained_by_phase_lag_and_the_open_loop_shows_hysteresis(suite):
    # The closed loop's area is still its linear phase-lag ellipse pi a^2 |T| sin(phi) within 25 %
    # (as on the paper plant); the open loop's area is now well above the plant's own lag ellipse
    # (more than twice it): hysteresis and creep, which the paper plant did not have (there it was
    # within a factor 2 of the ellipse).
    sc = load_scenario(REALISTIC / "realistic_sine_10hz.toml")
    design = design_controllers(sc.plant, sc.loop_rate_hz)
    fs, f, a = sc.loop_rate_hz, sc.command.frequency_hz, sc.command.amplitude_um / 2
    z = np.exp(2j * math.pi * f / fs)
    G = ct.sample_system(design.truth.modal.state_space(unit="um"), 1 / fs, "zoh")
    L = G(z) * ct.ss(design.hinf.K_d)(z)
    T = L / (1 + L)
    ellipse = math.pi * a * a * abs(T) * math.sin(-np.angle(T))
    assert score(suite, "sine_10hz", "hinf_cancel", "loop_area_um2") == pytest.approx(ellipse, rel=0.25)
    Gc = design.truth.modal.state_space(unit="um")(2j * math.pi * f) / design.truth.modal.static_gain_m_per_V / 1e6
    plant_ellipse = math.pi * a * a * abs(Gc) * math.sin(-np.angle(Gc))
    assert score(suite, "sine_10hz", "open_loop", "loop_area_um2") > 2 * plant_ellipse

