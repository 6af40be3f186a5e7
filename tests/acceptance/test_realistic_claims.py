"""Acceptance tests: the paper's claims (Chao et al. 2011, section 7) on a realistic truth.

scenarios/realistic/ runs the paper's three experiments on a truth with creep (1.5 %/decade), the
smooth Preisach density (small-signal hysteresis), one sample of computation delay and the paper's
0.1 um sensor; the controllers are still designed on the paper's rate-independent model (2 modes,
Everett table from the 20 V sub-grid). The physics is not tuned to make a claim hold
(docs/physics_notes.md gives where its numbers come from).

The claims shared with the paper's plant are in test_claims.py; this file checks the suite's own
setting and the realistic truth's loop areas.
"""

from pathlib import Path

import pytest

from loop_theory import linear_ellipses_um2
from piezobench.testbench.scenario import load_scenario

pytestmark = pytest.mark.slow

REALISTIC = Path(__file__).resolve().parents[2] / "scenarios" / "realistic"


@pytest.fixture
def suite(realistic_suite):
    return realistic_suite


def score(suite, scenario, controller, key):
    return float(suite[0].loc[("realistic_" + scenario, controller), key])


def test_the_scenarios_carry_the_realistic_truth():
    for name in ("step_100um", "sine_1hz", "sine_10hz"):
        sc = load_scenario(REALISTIC / f"realistic_{name}.toml")
        assert (sc.plant.creep_pct_per_decade, sc.plant.preisach_density) == (1.5, "smooth")
        assert sc.loop.computation_delay_samples == 1 and sc.sensor.resolution_um == 0.1
        assert sc.plant.design.preisach_data == "holdout20"   # the design model stays the paper's


def test_loop_areas_are_explained_by_phase_lag_and_the_open_loop_shows_hysteresis(suite):
    # The closed loop's area is still its linear phase-lag ellipse pi a^2 |T| sin(phi) within 25 %
    # (as on the paper plant); the open loop's area is now well above the plant's own lag ellipse
    # (more than twice it): hysteresis and creep, which the paper plant did not have (there it was
    # within a factor 2 of the ellipse).
    sc = load_scenario(REALISTIC / "realistic_sine_10hz.toml")
    _, ellipse, plant_ellipse = linear_ellipses_um2(sc)
    assert score(suite, "sine_10hz", "hinf_cancel", "loop_area_um2") == pytest.approx(ellipse, rel=0.25)
    # the open loop's: the paper plant's 29 um^2 is its sampled lag ellipse (18 um^2) plus mode-1 ringing
    assert score(suite, "sine_10hz", "open_loop", "loop_area_um2") > 2 * plant_ellipse

