"""Tests of testbench.hinf (Chao et al. 2011, section 6, Eqs 29-39).

Tolerances are reasoned, not snapshots:
* norms computed two ways (SLICOT ab13dd via linfnorm vs our own dense grid
  with a refined peak) must agree to 1 % (the grid is refined around its
  maximum, so the residual is far below that);
* the recomputed ||T_zw|| of the central controller at gamma must lie in
  [gamma_opt, gamma] (up to 1 %): it cannot beat the optimum and the central
  controller guarantees the level it was solved for;
* the weights and the loop-analysis helpers have their own test files
  (test_weights.py, test_loopanalysis.py).
"""
import math

import numpy as np
import control as ct
import pytest


from piezobench.errors import SynthesisError
from piezobench.testbench.hinf import (
    check_synthesis_conditions, generalized_plant, hinf_design, paper_controller,
)
from piezobench.testbench.loopanalysis import DesignResult, hinf_norm_grid
from piezobench.testbench.weights import weight_a_from_error, weight_e, weight_n, weight_u


@pytest.fixture(scope="module")
def fe(two_mode_beam):
    return two_mode_beam(3.69)   # analytic / FE static gain


@pytest.fixture(scope="module")
def design(measured):
    return hinf_design(measured)


@pytest.fixture(scope="module")
def design_fe(fe):
    return hinf_design(fe)


def fr(sys, w):
    """SISO complex response C (xI - A)^-1 B + D by batched direct solves.

    Independent of ``ct.frequency_response`` (SLICOT tb05ad) used inside
    the package.
    """
    sys = ct.ss(sys)
    A, B, C, D = sys.A, sys.B, sys.C, sys.D
    w = np.asarray(w, float)
    x = 1j * w if not sys.isdtime(strict=True) else np.exp(1j * w * sys.dt)
    n = A.shape[0]
    if n == 0:
        return np.full(w.shape, D[0, 0], complex)
    M = x[:, None, None] * np.eye(n)[None] - A[None]
    sol = np.linalg.solve(M, np.broadcast_to(B, (w.size, n, 1)))
    return (C[None] @ sol)[:, 0, 0] + D[0, 0]


# --------------------------------------------------------------------------- weights

# --------------------------------------------------------------------------- ill-posed problems

def test_hinf_design_rejects_eps_zero(measured):
    with pytest.raises(SynthesisError):
        hinf_design(measured, eps_u=0.0)
    with pytest.raises(SynthesisError):
        hinf_design(measured, eps_e=0.0)


def test_constant_noise_weight_rejected(measured):
    # W_e(0) W_n(0) = 1000 >= 1: the case where hinfsyn reported 0.05 for a true 98
    with pytest.raises(SynthesisError, match="W_e\\(0\\) W_n\\(0\\)"):
        hinf_design(measured, weights={"Wn": ct.tf([1.0], [1.0])})


def test_rank_conditions_named(measured):
    We, Wn, Wa = weight_e(1.2, 177.0), weight_n(), weight_a_from_error(measured, 0.1)
    Wu_sp = ct.tf([1.0], [1.0, 1000.0])  # strictly proper W_u -> D12 = 0
    with pytest.raises(SynthesisError, match="D12 is rank-deficient"):
        generalized_plant(measured, We, Wu_sp, Wn, Wa)
    P = generalized_plant(measured, We, Wu_sp, Wn, Wa, check=False)
    with pytest.raises(SynthesisError, match="D12 is rank-deficient"):
        check_synthesis_conditions(P)
    We_int = ct.tf([1 / 1.2, 177.0], [1.0, 0.0])  # eps_e = 0 smuggled in
    P = generalized_plant(measured, We_int, weight_u(), Wn, Wa, check=False)
    with pytest.raises(SynthesisError, match="detectable"):
        check_synthesis_conditions(P)


def test_generalized_plant_structure(measured):
    We, Wu, Wn = weight_e(1.2, 177.0), weight_u(), weight_n()
    Wa = weight_a_from_error(measured, 0.1)
    P = generalized_plant(measured, We, Wu, Wn, Wa)
    assert (P.ninputs, P.noutputs) == (3, 4)
    w = np.array([3.0, 300.0, 3000.0])
    H = ct.frequency_response(P, w).complex
    g, we, wu, wn, wa = (fr(x, w) for x in (measured, We, Wu, Wn, Wa))
    zero = np.zeros(3)
    expect = [[zero, zero, wa], [zero, zero, wu], [we, zero, we * g], [-np.ones(3), -wn, -g]]
    for i in range(4):
        for j in range(3):
            np.testing.assert_allclose(H[i, j], expect[i][j], rtol=1e-8, atol=1e-10)


# --------------------------------------------------------------------------- synthesis

@pytest.mark.parametrize("which", ["design", "design_fe"])
def test_gamma_consistent(which, request):
    d = request.getfixturevalue(which)
    assert abs(d.gamma_recomputed - d.gamma) <= 0.01 * d.gamma
    assert d.gamma_recomputed >= d.gamma_opt * 0.99
    assert d.gamma == pytest.approx(1.03 * d.gamma_opt)
    cl = d.P.lft(d.K_full)
    assert float(ct.linfnorm(cl)[0]) == pytest.approx(d.gamma_recomputed, rel=1e-6)
    assert hinf_norm_grid(cl)[0] == pytest.approx(d.gamma_recomputed, rel=0.01)


def test_orders_and_dict(design):
    dd = design.to_dict()
    keys = ["gamma", "gamma_recomputed", "order_full", "order_reduced", "robust_stability_norm",
            "robust_performance_norm", "closed_loop_stable", "crossover_hz",
            "phase_margin_deg", "gain_margin_db"]
    assert all(k in dd for k in keys)
    import json
    json.dumps(dd)
    assert dd["order_full"] == design.K_full.nstates == 11  # 4 plant + 1+1+1+4 weights
    assert dd["order_reduced"] == design.K.nstates == 7


@pytest.mark.parametrize("which", ["design", "design_fe"])
def test_reduced_controller_stabilises(which, request):
    d = request.getfixturevalue(which)
    G = d.G0
    cl = ct.feedback(G * d.K, 1)
    assert np.all(cl.poles().real < 0)
    Gd = ct.sample_system(G, 1 / 20000, "zoh")
    cld = ct.feedback(Gd * d.K_d, 1)
    assert np.all(np.abs(cld.poles()) < 1)
    assert d.closed_loop_stable and d.closed_loop_stable_discrete
    # u = K e convention: unit tracking at DC (K has a near-integrator)
    assert ct.dcgain(cl) == pytest.approx(1.0, abs=2e-3)
    # the reduced K reproduces the full one in the loop band (1 Hz - 1 kHz)
    w = 2 * math.pi * np.geomspace(1, 1000, 400)
    kf, kr = fr(d.K_full, w), fr(d.K, w)
    assert np.max(np.abs(kr - kf) / np.abs(kf)) < 0.02


def test_eq38_eq39_two_ways(design):
    d = design
    w = np.geomspace(0.1, 2e5, 40001)
    g, k = fr(d.G0, w), fr(d.K, w)
    S = 1 / (1 + g * k)
    wa, we, wu = (fr(d.weights[n], w) for n in ("Wa", "We", "Wu"))
    rs = np.max(np.abs(wa * k * S))
    rp = np.max(np.sqrt(np.abs(we * S) ** 2 + np.abs(wu * k * S) ** 2))
    assert d.robust_stability_norm == pytest.approx(rs, rel=0.01)
    assert d.robust_performance_norm == pytest.approx(rp, rel=0.01)
    assert d.robust_stability_norm < 1 and d.robust_performance_norm < 1


def test_margins_and_settling(design):
    d = design
    assert d.phase_margin_deg > 45 and d.gain_margin_db > 6
    assert 10 < d.crossover_hz < 150
    # discrete loop margins within a few degrees of the continuous ones
    assert abs(d.phase_margin_deg - d.margins_continuous.phase_margin_deg) < 3
    assert d.settling_time_2pct_s < 0.05


def test_hinf_effort_not_impulsive(design):
    # u for a 100 um step: K strictly proper -> no impulse; peak near the final voltage
    t = np.linspace(0, 0.1, 10001)
    U = ct.feedback(design.K, design.G0)
    u = np.squeeze(ct.step_response(100 * U, t).outputs)
    assert abs(u[0]) < 1e-9
    assert np.max(np.abs(u)) < 1.2 * abs(100 / ct.dcgain(design.G0))


# --------------------------------------------------------------------------- paper controller

def test_paper_controller_facts():
    K = paper_controller()
    assert isinstance(K, ct.TransferFunction)
    assert ct.dcgain(K) == pytest.approx(25.5, abs=0.05)
    assert np.all(K.poles().real < 0)
    z = K.zeros()
    assert np.all(z.real < 0)
    cz = z[z.imag > 0]
    f = np.abs(cz) / (2 * math.pi)
    zeta = -cz.real / np.abs(cz)
    order = np.argsort(f)
    assert f[order[0]] == pytest.approx(103.1, abs=0.3)
    assert zeta[order[0]] == pytest.approx(0.045, abs=0.002)
    assert f[order[1]] == pytest.approx(647.3, abs=0.5)
    assert zeta[order[1]] == pytest.approx(0.025, abs=0.002)
    assert f[order[1]] / f[order[0]] == pytest.approx(6.28, abs=0.02)
    # the notches are local minima of |K(jw)| on a dense grid
    for fn in (103.1, 647.3):
        w = 2 * math.pi * np.linspace(0.7 * fn, 1.3 * fn, 6001)
        m = np.abs(fr(K, w))
        fmin = w[np.argmin(m)] / (2 * math.pi)
        assert fmin == pytest.approx(fn, rel=0.01)
        assert m.min() < 0.5 * min(m[0], m[-1])


def test_user_facing_failures_are_synthesis_errors(measured):
    # bad options are the user's to fix: one PiezobenchError subclass, not a bare ValueError
    with pytest.raises(SynthesisError, match="gamma_margin"):
        hinf_design(measured, gamma_margin=0.5)
    with pytest.raises(SynthesisError, match="unknown weight"):
        hinf_design(measured, weights={"Wx": weight_n()})
    with pytest.raises(SynthesisError, match="continuous"):
        hinf_design(ct.sample_system(measured, 1 / 20000, "zoh"))
    assert not issubclass(SynthesisError, ValueError)


def test_design_result_base(design):
    # the shared base: loop() and margins() agree with the stored discrete margins
    assert isinstance(design, DesignResult)
    m = design.margins()
    assert m["closed_loop_stable"]
    assert m["phase_margin_deg"] == pytest.approx(design.phase_margin_deg, abs=1e-6)
    assert m["gain_margin_db"] == pytest.approx(design.gain_margin_db, abs=1e-6)
    assert design.loop(discrete=True).dt == pytest.approx(1 / design.fs)
