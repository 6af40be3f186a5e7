"""Tests of testbench.loopanalysis and testbench.discretise, on loops with known answers.

Tolerances are reasoned, not snapshots:
* margins of simple loops against closed forms to 1e-6 (the crossings are root-refined with
  Brent's method at xtol 1e-12 relative, far finer than the grid);
* the pole-scan gain margin is bisected to 1e-9 relative on k (4e-8 dB), and the grid margin is
  root-refined: the two must agree to 1e-6 dB;
* Tustin: both sides are evaluated in double precision from the same polynomials; the
  state-space route is well conditioned (~1e-11 measured), so 1e-6 relative leaves five orders
  of margin while the polynomial route (2e-3 near 0.9 Hz) fails it.
"""
import math

import control as ct
import numpy as np
import pytest

from piezobench.errors import SynthesisError
from piezobench.testbench.discretise import tustin_ss
from piezobench.testbench.hinf import paper_controller
from piezobench.testbench.loopanalysis import (
    gain_margins_by_poles, is_stable, loop_margins, margins_dense, settling_time,
)

FS = 20000.0
T = 1.0 / FS


# --------------------------------------------------------------------------- margins_dense

@pytest.mark.parametrize("k", [1e-3, 0.5, 4.0, 50.0])
def test_margins_dense_continuous(k):
    s = ct.tf("s")
    m = margins_dense(k / (s * (s + 1)))
    wc = math.sqrt((-1 + math.sqrt(1 + 4 * k * k)) / 2)
    assert m.crossover_hz * 2 * math.pi == pytest.approx(wc, rel=1e-8)
    assert m.phase_margin_deg == pytest.approx(90 - math.degrees(math.atan(wc)), abs=1e-6)
    assert math.isinf(m.gain_margin_db)
    # third order: phase crossover at sqrt(2), |L| = k/6 there
    m3 = margins_dense(k / (s * (s + 1) * (s + 2)))
    assert m3.phase_crossover_hz * 2 * math.pi == pytest.approx(math.sqrt(2), rel=1e-8)
    assert m3.gain_margin_db == pytest.approx(20 * math.log10(6 / k), abs=1e-6)


@pytest.mark.parametrize("k", [1e-4, 0.1, 0.8, 1.5])
def test_margins_dense_discrete_integrator(k):
    fs = 1000.0
    L = ct.tf([k], [1, -1], 1 / fs)  # L(z) = k / (z - 1)
    m = margins_dense(L, fs=fs)
    # Nyquist: L(-1) = -k/2; crossover: 2 sin(theta/2) = k; arg L = -(pi/2 + theta/2)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(2 / k), abs=1e-6)
    assert m.phase_crossover_hz == pytest.approx(fs / 2)
    th = 2 * math.asin(k / 2)
    assert m.crossover_hz == pytest.approx(th * fs / (2 * math.pi), rel=1e-8)
    assert m.phase_margin_deg == pytest.approx(90 - math.degrees(th / 2), abs=1e-6)
    assert is_stable(ct.feedback(L, 1)) == (k < 2)


def test_settling_time_first_order():
    # T = 1/(tau s + 1): 2 % settling at tau ln 50
    tau = 0.01
    T = ct.tf([1], [tau, 1])
    assert settling_time(T, 0.02, t_end=0.2, n=200001) == pytest.approx(tau * math.log(50), rel=1e-3)


# --------------------------------------------------------------------------- gain margin from poles

@pytest.mark.parametrize("k", [1e-3, 0.1, 0.8, 1.5])
def test_gain_margin_by_poles_discrete_integrator(k):
    # L = k/(z - 1): closed-loop pole z = 1 - k reaches z = -1 at k = 2: GM = 20 log10(2/k)
    up, down = gain_margins_by_poles(ct.tf([k], [1, -1], 1e-3))
    assert up == pytest.approx(20 * math.log10(2 / k), abs=1e-6)
    assert down == -math.inf  # k -> 0 only moves the pole towards z = 1 from inside


def test_gain_margin_by_poles_of_an_unstable_loop_is_nan():
    up, down = gain_margins_by_poles(ct.tf([3.0], [1, -1], 1e-3))
    assert math.isnan(up) and math.isnan(down)


# --------------------------------------------------------------------------- loop_margins

@pytest.mark.parametrize("kT", [0.05, 0.3, 0.9])
def test_loop_margins_integrator_plant_with_delay(kT):
    # G = 1/s (um/V) sampled with ZOH is T/(z - 1); K_d = k static. Without delay the pole
    # z = 1 - kT reaches -1 at kT = 2; with one sample, z^2 - z + kT = 0 has its complex pair
    # on |z| = 1 when the product of the roots kT = 1. So GM = 20 log10(2/kT) and -20 log10(kT).
    k = kT / T
    G = ct.tf([1.0], [1.0, 0.0])
    Kd = ct.ss([], [], [], [[k]], T)
    m0 = loop_margins(G, Kd, FS)
    m1 = loop_margins(G, Kd, FS, delay_samples=1)
    assert m0["gain_margin_db"] == pytest.approx(20 * math.log10(2 / kT), abs=1e-6)
    assert m1["gain_margin_db"] == pytest.approx(-20 * math.log10(kT), abs=1e-6)
    for m in (m0, m1):
        assert m["closed_loop_stable"]
        assert m["gain_margin_db_poles"] == pytest.approx(m["gain_margin_db"], abs=1e-6)
    # one sample of delay at the crossover: |L| = kT / (2 sin(th/2)) = 1, arg L = -(pi/2 + th/2) - th
    th = 2 * math.asin(kT / 2)
    assert m0["phase_margin_deg"] == pytest.approx(90 - math.degrees(th / 2), abs=1e-6)
    assert m1["phase_margin_deg"] == pytest.approx(90 - math.degrees(th / 2) - math.degrees(th), abs=1e-6)
    assert m1["crossover_hz"] == pytest.approx(th * FS / (2 * math.pi), rel=1e-8)


def test_loop_margins_unstable_loop_has_no_margins():
    m = loop_margins(ct.tf([1.0], [1.0, 0.0]), ct.ss([], [], [], [[1.2 / T]], T), FS, delay_samples=1)
    assert not m["closed_loop_stable"] and m["max_pole_magnitude"] > 1
    assert math.isnan(m["phase_margin_deg"]) and math.isnan(m["gain_margin_db"])


def test_loop_margins_input_disturbance_peak_by_direct_evaluation():
    # G = lightly damped mode (g/(s^2 + 2 zeta w s + w^2), um/V) with a small static K: the
    # peak of |G/(1 + G K)| from the package vs a direct dense evaluation (1e-3: grid + refine)
    w0, z0 = 2 * math.pi * 150.0, 0.015
    G = ct.tf([w0 ** 2 * 14.0], [1.0, 2 * z0 * w0, w0 ** 2])
    Kd = ct.ss([], [], [], [[0.02]], T)
    m = loop_margins(G, Kd, FS)
    Gd = ct.sample_system(G, T, "zoh")
    w = 2 * math.pi * np.linspace(100, 200, 200001)
    g = np.squeeze(Gd(np.exp(1j * w * T)))
    assert m["input_disturbance_peak_um_per_V"] == pytest.approx(np.max(np.abs(g / (1 + 0.02 * g))), rel=1e-3)
    assert m["plant_peak_um_per_V"] == pytest.approx(14.0 / (2 * z0 * math.sqrt(1 - z0 ** 2)), rel=1e-3)


def test_loop_margins_rejects_bad_inputs():
    G = ct.tf([1.0], [1.0, 0.0])
    with pytest.raises(SynthesisError, match="delay_samples"):
        loop_margins(G, ct.ss([], [], [], [[1.0]], T), FS, delay_samples=-1)
    with pytest.raises(SynthesisError, match="dt"):
        loop_margins(G, ct.ss([], [], [], [[1.0]], 1e-3), FS)


# --------------------------------------------------------------------------- the design report

def test_report_truth_margins_with_and_without_delay(default_design):
    from piezobench.testbench.designcache import compile_design
    from piezobench.testbench.truth import design_report, truth_analysis
    compiled = compile_design(default_design)
    r = design_report(compiled, truth_analysis(default_design.plant, compiled, cache=False))
    assert r["truth_model"] == "truth" and r["mismatch"]["truth_modes"] == 4
    for key in ("hinf", "pi_double_lead"):
        for sub in ("design_model", "truth", "truth_delay_1"):
            m = r[key][sub]
            for field in ("crossover_hz", "phase_margin_deg", "gain_margin_db", "closed_loop_stable",
                          "max_pole_magnitude", "input_disturbance_peak_um_per_V"):
                assert field in m
            # every built-in design is stable with one sample of delay on the truth (issue 8)
            assert m["closed_loop_stable"] and m["max_pole_magnitude"] < 1
            assert m["gain_margin_db_poles"] == pytest.approx(m["gain_margin_db"], abs=1e-6)
        # design_model: the design tool's own numbers
        assert r[key]["design_model"]["phase_margin_deg"] == pytest.approx(r[key]["phase_margin_deg"], abs=1e-6)
        assert r[key]["design_model"]["gain_margin_db"] == pytest.approx(r[key]["gain_margin_db"], abs=1e-6)
    # PI + double-lead: the stated margin of its default (pidlead docstring): >= 6 dB and
    # >= 15 deg on the truth with one sample of delay (measured 7.4 dB and 17.5 deg; the slack
    # is what a 1 % change of the truth's mode-2 frequency costs)
    pi1 = r["pi_double_lead"]["truth_delay_1"]
    assert pi1["gain_margin_db"] >= 6.0 and pi1["phase_margin_deg"] >= 15.0
    # H-infinity: notches instead of leads, so the delay costs little (measured 87.6 deg, 20.3 dB)
    h1 = r["hinf"]["truth_delay_1"]
    assert h1["phase_margin_deg"] > 80 and h1["gain_margin_db"] > 15
    # its K puts zeros on the lightly damped poles: feedback adds no damping to an input
    # disturbance (the independent numbers: 443 um/V closed loop vs 427 open loop)
    h0 = r["hinf"]["truth"]
    assert h0["input_disturbance_peak_um_per_V"] == pytest.approx(443, rel=0.01)
    assert h0["plant_peak_um_per_V"] == pytest.approx(427, rel=0.01)


# --------------------------------------------------------------------------- Tustin

def _tustin_reference(num, den, f_hz, prewarp_hz=None):
    """K_c at the Tustin image of f: j c tan(w T/2), c = 2/T or w_p / tan(w_p T / 2)."""
    w = 2 * math.pi * np.asarray(f_hz)
    c = 2 / T if prewarp_hz is None else 2 * math.pi * prewarp_hz / math.tan(math.pi * prewarp_hz * T)
    s = 1j * c * np.tan(w * T / 2)
    return np.polyval(num, s) / np.polyval(den, s)


def _discrete_response(Kd, f_hz):
    return np.array([complex(np.squeeze(Kd(np.exp(2j * math.pi * f * T)))) for f in f_hz])


@pytest.mark.parametrize("prewarp_hz", [None, 38.0, 940.8])
def test_tustin_ss_is_the_exact_tustin_map_of_eq37(prewarp_hz):
    K = paper_controller()
    num, den = K.num[0][0], K.den[0][0]
    f = np.geomspace(0.1, 9000.0, 10)
    Kd = tustin_ss(num, den, T, prewarp_hz)
    assert Kd.isdtime(strict=True) and Kd.dt == T and Kd.nstates == 7
    np.testing.assert_allclose(_discrete_response(Kd, f), _tustin_reference(num, den, f, prewarp_hz), rtol=1e-6)
    assert is_stable(Kd)


@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")  # scipy says so itself
def test_polynomial_tustin_is_not_exact_for_eq37():
    # why tustin_ss exists: the transfer-function route returns polynomials in z, which cannot
    # hold Eq 37's ~0.95 Hz poles (z within 3e-4 of 1); measured 2.3e-3 near 0.93 Hz here
    K = paper_controller()
    f = np.geomspace(0.3, 3.0, 50)
    err = np.abs(_discrete_response(ct.sample_system(K, T, "tustin"), f)
                 / _tustin_reference(K.num[0][0], K.den[0][0], f) - 1)
    assert err.max() > 1e-4


def test_tustin_ss_with_an_integrator():
    # PI k (s + wi)/s: Tustin gives k (1 + wi T/2 (z + 1)/(z - 1)) exactly
    k, wi = 0.3, 2 * math.pi * 100.0
    Kd = tustin_ss([k, k * wi], [1.0, 0.0], T)
    f = np.geomspace(0.1, 9000.0, 10)
    zz = np.exp(2j * math.pi * f * T)
    np.testing.assert_allclose(_discrete_response(Kd, f), k * (1 + wi * T / 2 * (zz + 1) / (zz - 1)), rtol=1e-9)


def test_tustin_ss_rejects_improper_and_bad_periods():
    with pytest.raises(SynthesisError, match="improper"):
        tustin_ss([1.0, 0.0, 0.0], [1.0, 1.0], T)
    with pytest.raises(SynthesisError, match="dt_s"):
        tustin_ss([1.0], [1.0, 1.0], 0.0)
    with pytest.raises(SynthesisError, match="Nyquist"):
        tustin_ss([1.0], [1.0, 1.0], T, prewarp_hz=FS)
