"""Creep (models.creep) in the reference plant: the log law, Table 2 at the documented dwell, exact
stepping, rate-dependent loops (the FMU's time series: tests/test_fmu_physics.py)."""

import numpy as np
import pytest

from piezobench.models.creep import TABLE2_DWELL_S, creep_spectrum, relax
from piezobench.models.plant import build_plant
from piezobench.models.reference import ReferencePlant
from piezobench.models.tables import load_forc


def test_spectrum_weights_follow_the_log_law():
    s = creep_spectrum(1.5)
    assert s.tau_s[0] == pytest.approx(1e-3) and s.tau_s[-1] == pytest.approx(100.0) and s.tau_s.size == 11
    assert np.all(s.weights >= 0) and s.instantaneous > 0
    # relaxed: the actuation equals the quasi-static value (weights sum to one with c0)
    assert s.instantaneous + s.weights.sum() == pytest.approx(1.0, abs=1e-15)
    r = s.step_response(np.array([0.1, 1.0, 10.0]))
    # slope per decade relative to a(t0), from 0.1 s to 1 s: the log law's 1.5 % to within 2 %
    # (the continuum weights are exact for tau_min << t << tau_max; 2 relaxations per decade ripple < 0.1 %)
    assert (r[1] / r[0] - 1) * 100 == pytest.approx(1.5, rel=0.02)
    assert creep_spectrum(0.0).weights.sum() == 0.0 and not creep_spectrum(0.0).active
    with pytest.raises(ValueError):
        creep_spectrum(-0.1)


def test_relax_is_the_exact_exponential_for_any_step():
    tau = creep_spectrum(1.5).tau_s
    z = np.linspace(-1.0, 2.0, tau.size)
    one = relax(z, 3.0, 0.7, tau)
    two = relax(relax(z, 3.0, 0.3, tau), 3.0, 0.4, tau)
    np.testing.assert_allclose(one, two, rtol=0, atol=1e-15)  # semigroup: exact, not an integrator


@pytest.fixture(scope="module")
def creeping():
    return build_plant(creep_pct_per_decade=1.5)


def test_forc_sweeps_with_the_documented_dwell_reproduce_table2(creeping):
    # Table 2 is the relaxed loop: rising to alpha, dwelling TABLE2_DWELL_S, descending to beta and
    # dwelling again must give the table within 0.1 um (the slowest relaxation, 100 s, has decayed
    # to e^-5 of its share, 0.7 % of the total, which leaves ~0.04 um at most). One exact step per dwell.
    forc = load_forc()
    for alpha, beta, y in zip(*forc.points()):
        plant = ReferencePlant(creeping)
        plant.do_step(alpha, TABLE2_DWELL_S)
        tip_m, _ = plant.do_step(beta, TABLE2_DWELL_S)
        assert tip_m * 1e6 == pytest.approx(y, abs=0.1), (alpha, beta)
    # and with a 1 s dwell the creep is visible: more than 1 um off somewhere
    worst = 0.0
    for alpha, beta, y in zip(*forc.points()):
        plant = ReferencePlant(creeping)
        plant.do_step(alpha, 1.0)
        worst = max(worst, abs(plant.do_step(beta, 1.0)[0] * 1e6 - y))
    assert worst > 1.0


def test_step_size_does_not_change_the_result(creeping):
    # exact stepping: 1 s with V held in one step or in 1000 steps gives the same state
    a, b = ReferencePlant(creeping), ReferencePlant(creeping)
    a.do_step(20.0, 1.0)
    for _ in range(1000):
        b.do_step(20.0, 1e-3)
    assert a.tip_m == pytest.approx(b.tip_m, rel=1e-9)
    assert a.V_eff == pytest.approx(b.V_eff, rel=1e-12)
