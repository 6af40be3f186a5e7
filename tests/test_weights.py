"""Tests of testbench.weights (Chao et al. 2011, Eqs 32-35).

Closed forms: DC and high-frequency gains of the first-order weights are exact to 1e-5 (the
high-frequency value is read at 1e9-1e10 rad/s where the pole/zero corrections are < 1e-6);
the M_s rule is compared with a dense-grid peak of the second-order |S| (1e-6: the peak is flat,
so grid spacing costs ~(dw/w)^2).
"""
import math

import control as ct
import numpy as np
import pytest

from piezobench.errors import SynthesisError
from piezobench.models.modal import ModalPlant
from piezobench.testbench.loopanalysis import is_stable
from piezobench.testbench.weights import (
    check_weights, default_weights, performance_weight_params, weight_a_from_error, weight_a_paper,
    weight_e, weight_n, weight_u,
)


@pytest.fixture(scope="module")
def measured():
    """Two-mode beam, mode 2 carrying 3 % of the 14.26 um/V static gain."""
    return ModalPlant((150.1, 940.8), (0.015, 0.01), (0.97e-6 * 14.26, 0.03e-6 * 14.26)).state_space(unit="um")


def fr(sys, w):
    """SISO response by direct solves (independent of ct.frequency_response)."""
    sys = ct.ss(sys)
    x = 1j * np.asarray(w, float)
    n = sys.A.shape[0]
    if n == 0:
        return np.full(x.shape, sys.D[0, 0], complex)
    M = x[:, None, None] * np.eye(n)[None] - sys.A[None]
    sol = np.linalg.solve(M, np.broadcast_to(sys.B, (x.size, n, 1)))
    return (sys.C[None] @ sol)[:, 0, 0] + sys.D[0, 0]


def test_performance_weight_params_rule():
    prm = performance_weight_params(2 * math.pi * 40, 0.8)
    assert prm["wb"] == pytest.approx(2 * math.pi * 40 / math.sqrt(2))
    # M_s is the peak of |S| = |s (s + 2 zeta wn)| / |s^2 + 2 zeta wn s + wn^2|
    wn, z = 2 * math.pi * 40, 0.8
    w = np.geomspace(1, 1e5, 200001)
    s = 1j * w
    S = np.abs(s * (s + 2 * z * wn) / (s ** 2 + 2 * z * wn * s + wn ** 2))
    assert prm["ms"] == pytest.approx(S.max(), rel=1e-6)
    assert prm["w_max"] == pytest.approx(w[np.argmax(S)], rel=1e-3)


def test_weights_shapes():
    We = weight_e(1.2, 100.0, 1e-3)
    assert ct.dcgain(We) == pytest.approx(1e3)
    assert abs(fr(We, np.array([1e9]))[0]) == pytest.approx(1 / 1.2, rel=1e-5)
    Wu = weight_u()
    assert ct.dcgain(Wu) == pytest.approx(1 / 60)
    assert abs(fr(Wu, np.array([1e10]))[0]) == pytest.approx(20.0, rel=1e-5)
    Wn = weight_n()
    assert ct.dcgain(Wn) == 0
    assert abs(fr(Wn, np.array([2 * math.pi * 60]))[0]) == pytest.approx(1 / math.sqrt(2))
    Wa = weight_a_paper()
    assert ct.dcgain(Wa) == pytest.approx(3.0795 * 975.2 * 1.593e6 / (7117 * 4.164e5))
    p = Wa.poles()
    assert np.max(np.abs(p[np.abs(p.imag) > 0])) / (2 * math.pi) == pytest.approx(102.7, abs=0.1)


def _two_mode_beam(damping: tuple[float, float]):
    """The ``measured`` beam with other modal damping ratios (1: critically damped, a double real pole)."""
    return ModalPlant((150.1, 940.8), damping, (0.97e-6 * 14.26, 0.03e-6 * 14.26)).state_space(unit="um")


@pytest.mark.parametrize("damping", [None, (1.0, 1.0), (5.0, 5.0), (0.015, 2.0)],
                         ids=["light", "critical", "over-damped", "mixed"])
@pytest.mark.parametrize("bound", [0.1, 0.04])
def test_weight_a_from_error_is_the_envelope_times_the_margin(measured, bound, damping):
    # damping >= 1 gives real poles (the zeros between two modes stay a complex pair): the cascade pairs
    # them into quadratic sections so that every zero section has a pole section of its degree
    measured = measured if damping is None else _two_mode_beam(damping)
    Wa = weight_a_from_error(measured, bound)
    # independent, finer and shifted grid than the verification grid
    w = np.geomspace(0.37, 3.3e5, 30011)
    env = np.abs(fr(measured, w)) * bound
    mag = np.abs(fr(Wa, w))
    assert is_stable(Wa)
    z = ct.ss(Wa).zeros()
    assert np.all(z[np.isfinite(z)].real < 0)  # minimum phase
    # exact shape: |W_a| = 1.02 |G0| delta (the minimum-phase B has |B| = |G0| on jw); 1e-6 is
    # the conditioning of a modal frequency response, far above rounding, far below any use
    np.testing.assert_allclose(mag / env, 1.02, rtol=1e-6)


def test_weight_a_rejects_bad_bounds(measured):
    with pytest.raises(SynthesisError, match="delta_bound"):
        weight_a_from_error(measured, -0.1)
    with pytest.raises(SynthesisError, match="zero"):
        weight_a_from_error(measured, 0.0)
    with pytest.raises(SynthesisError, match="continuous"):
        weight_a_from_error(ct.sample_system(measured, 1e-4, "zoh"), 0.1)


def test_eps_zero_raise():
    with pytest.raises(SynthesisError, match="eps_u"):
        weight_u(eps_u=0.0)
    with pytest.raises(SynthesisError, match="eps_e"):
        weight_e(1.2, 100.0, eps_e=0.0)


def test_check_weights_rejects_a_constant_noise_weight():
    # W_e(0) W_n(0) = 1000 >= 1: S + T = 1 makes |W_e S| and |W_e T W_n| < 1 impossible at DC
    with pytest.raises(SynthesisError, match="high-pass"):
        check_weights(weight_e(1.2, 177.0), weight_u(), ct.tf([1.0], [1.0]), weight_a_paper())
    with pytest.raises(SynthesisError, match="strictly stable"):
        check_weights(weight_e(1.2, 177.0), weight_u(), weight_n(), ct.tf([1.0], [1.0, 0.0]))


def test_default_weights_read_the_defaults(measured):
    from piezobench import defaults
    W, prm = default_weights(measured)
    assert set(W) == {"We", "Wu", "Wn", "Wa"}
    assert prm["eps_e"] == defaults.EPS_E and prm["eps_u"] == defaults.EPS_U
    assert prm["mu_V"] == defaults.AMPLIFIER_MAX_V and prm["delta_bound"] == 0.1
