"""Known-answer tests of testbench/robust.py (robust-stability margin, worst case) and its loop helpers."""

import math

import control as ct
import numpy as np
import pytest
import scipy.optimize as so

from piezobench.models.modal import ModalPlant
from piezobench.testbench.loopanalysis import delay_margin_samples, sensitivity_peak_db
from piezobench.testbench.robust import UncertaintySet, analyse, robustness_section, summary_lines

FS_HZ = 20_000.0
T = 1.0 / FS_HZ
LOOP_GAIN = 2.0  # K = kc g: kc = 2 V/um on g = 1 um/V
F0_HZ, ZETA0 = 150.0, 0.03


def jury_margin(f_hz: float, zeta: float, K: float = LOOP_GAIN) -> float:
    """``a0 + K b0 - 1`` of the closed loop below: negative where the complex pair is inside the unit circle.

    A mode ``g w^2 / (s^2 + 2 zeta w s + w^2)`` sampled with a zero-order hold at period T is
    ``g (b1 z + b0) / (z^2 + a1 z + a0)`` with sigma = zeta w, w_d = w sqrt(1 - zeta^2),

        a1 = -2 e^{-sigma T} cos(w_d T),     a0 = e^{-2 sigma T},
        b1 = 1 - e^{-sigma T} (cos(w_d T) + (sigma / w_d) sin(w_d T)),
        b0 = e^{-2 sigma T} + e^{-sigma T} ((sigma / w_d) sin(w_d T) - cos(w_d T))

    (b1 + b0 = 1 + a1 + a0: unit DC gain). A static controller u = kc (r - y) closes the loop
    ``z^2 + (a1 + K b1) z + (a0 + K b0)``, K = kc g. By Jury's test a monic quadratic z^2 + p z + q is stable
    iff |q| < 1, 1 + p + q > 0 and 1 - p + q > 0. Here 1 + p + q = (1 + K)(1 + a1 + a0) > 0 for K > -1 and
    1 - p + q ~ 4 near the circle's far side, so the boundary is q = 1: ``a0 + K b0 = 1``, the complex pair on
    the unit circle. For small sigma T it reads ``zeta = K w T / 4`` (b0 ~ (w T)^2 / 2): raising the frequency
    or lowering the damping destabilises. The exact boundary is this function's root.
    """
    w = 2 * math.pi * f_hz
    sigma, wd = zeta * w, w * math.sqrt(1 - zeta ** 2)
    e = math.exp(-sigma * T)
    b0 = e * e + e * ((sigma / wd) * math.sin(wd * T) - math.cos(wd * T))
    return e * e + K * b0 - 1.0


def second_order_set(frequency_pct=(0.0, 0.0), damping=(ZETA0, ZETA0)) -> UncertaintySet:
    return UncertaintySet(ModalPlant([F0_HZ], [ZETA0], [1e-6]), (frequency_pct,), (damping,))


STATIC_GAIN = (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[LOOP_GAIN]]))


def test_second_order_frequency_boundary_is_the_analytic_one():
    f_boundary = so.brentq(lambda f: jury_margin(f, ZETA0), F0_HZ, 3 * F0_HZ, xtol=1e-10)
    result = analyse(second_order_set(frequency_pct=(-10.0, 10.0)), STATIC_GAIN, FS_HZ, performance=False)
    found_pct = 10.0 * result["k_upper"]
    # the search bisects to rtol 1e-6 on poles rounded to CANONICAL_BITS: 1e-4 % is far above both
    assert found_pct == pytest.approx(100.0 * (f_boundary / F0_HZ - 1.0), abs=1e-4)
    assert result["worst_plant"]["frequency_pct_1"] == pytest.approx(found_pct, rel=1e-9)
    assert result["most_influential"] == "frequency_pct_1"
    # the mu bound is certified on the continuous equivalent; it must not cross the exact boundary
    assert 0.0 < result["k_lower"] <= result["k_upper"]
    assert result["consistent"]


def test_second_order_damping_boundary_is_the_analytic_one():
    z_boundary = so.brentq(lambda z: jury_margin(F0_HZ, z), 1e-4, ZETA0, xtol=1e-12)
    assert 0.02 < z_boundary < ZETA0  # the small-sigma estimate K w T / 4 = 0.0236
    result = analyse(second_order_set(damping=(0.02, 0.04)), STATIC_GAIN, FS_HZ, performance=False)
    # k scales the distance below the nominal: zeta = 0.03 - k 0.01
    assert ZETA0 - 0.01 * result["k_upper"] == pytest.approx(z_boundary, abs=1e-8)
    assert result["k_lower"] <= result["k_upper"]


def test_second_order_joint_boundary_is_inside_both():
    """Frequency and damping together: the worst corner (high frequency, low damping) destabilises first, at a
    scale where the analytic boundary function is zero."""
    result = analyse(second_order_set(frequency_pct=(-10.0, 10.0), damping=(0.02, 0.04)), STATIC_GAIN, FS_HZ,
                     performance=False)
    plant = result["worst_plant"]
    f_hz = F0_HZ * (1 + plant["frequency_pct_1"] / 100)
    # the worst corner: frequency up by 10 k %, damping down by 0.01 k
    assert plant["damping_1"] == pytest.approx(ZETA0 - 0.001 * plant["frequency_pct_1"], rel=1e-6)
    # on the boundary: the bisection's rtol 1e-6 on k ~ 0.5 moves q by |dq/dk| dk ~ 1.5e-3 x 5e-7 ~ 1e-9
    assert abs(jury_margin(f_hz, plant["damping_1"])) < 1e-8
    assert result["k_upper"] < min(result["parameter_margins"].values())
    assert result["k_lower"] <= result["k_upper"]


def test_robustly_stable_set_reports_margins_over_the_set():
    result = analyse(second_order_set(frequency_pct=(-5.0, 5.0)), STATIC_GAIN, FS_HZ)
    assert result["robustly_stable"] and result["k_lower"] > 1.0
    # worst delay margin is at the top frequency (+5 %): the loop's own number there
    plant = result["delay_margin_samples"]["plant"]
    assert plant["frequency_pct_1"] == pytest.approx(5.0)
    assert math.isfinite(result["sensitivity_peak_db"]["value"])
    assert any("robust-stability margin" in line for line in summary_lines("static", result))
    section = robustness_section([{"robustness": {"static": result}}, {"hinf": {}}])  # report.md's section
    assert section[0] == "## Robustness" and "Design 1:" in section and "Design 2:" not in section
    assert robustness_section([{"hinf": {}}]) == []


def test_delay_margin_of_a_sampled_integrator():
    """L(z) = a / (z - 1): |L| = 1 at theta_c = 2 asin(a/2), angle L = -(pi/2 + theta_c/2), so the margin is
    (pi/2 - theta_c/2) / theta_c samples; with z^-m the loop is stable exactly for m below it."""
    a = 0.3
    L = ct.tf([a], [1, -1], 1.0)
    theta = 2 * math.asin(a / 2)
    margin = (math.pi / 2 - theta / 2) / theta
    assert delay_margin_samples(L) == pytest.approx(margin, rel=1e-9)  # root-refined crossover
    for m in (int(math.floor(margin)), int(math.ceil(margin))):
        closed = ct.feedback(L * ct.tf([1], [1] + [0] * m, 1.0), 1)
        assert (np.max(np.abs(closed.poles())) < 1.0) == (m < margin)


def test_sensitivity_peak_of_a_sampled_integrator():
    """S = (z - 1) / (z - 1 + a) peaks at Nyquist (z = -1): 2 / (2 - a)."""
    a = 0.3
    assert sensitivity_peak_db(ct.tf([a], [1, -1], 1.0)) == pytest.approx(20 * math.log10(2 / (2 - a)), abs=1e-9)
    assert sensitivity_peak_db(ct.tf([2.5], [1, -1], 1.0)) == math.inf  # pole at 1 - a = -1.5


@pytest.mark.slow
@pytest.mark.parametrize("zeta, unstable_pct, stable_pct", [(0.005, -2.5, 0.0), (0.01, -5.0, -2.5),
                                                             (0.015, -7.5, -5.0)])
def test_paper_hinf_boundary(zeta, unstable_pct, stable_pct):
    """The paper's H-infinity loop puts its zeros on the nominal mode-1 poles: mode 1 shifted down destabilises
    it. Issue 19 found the first unstable shift on a 2.5 % grid at -2.5 % (zeta 0.5 %), -5 % (1 %) and -7.5 %
    (1.5 %), stable one grid step above. The search's boundary lies between those, and agrees with an independent
    bisection of python-control's closed-loop poles (loop_margins) to 0.01 % (both bisect to ~1e-6)."""
    from piezobench.testbench.loopanalysis import loop_margins
    from piezobench.testbench.runner import design_of, truth_of
    from piezobench.testbench.scenario import load_scenario
    sc = load_scenario("scenarios/paper/step_100um.toml")
    design = design_of(sc)
    modal = truth_of(sc, design).spec.modal
    nominal = modal.calibrated(damping=[zeta, *modal.damping[1:]])
    n = nominal.n_modes
    uset = UncertaintySet(nominal, ((-10.0, 10.0),) + ((0.0, 0.0),) * (n - 1),
                          tuple((float(z), float(z)) for z in nominal.damping))
    result = analyse(uset, design.feedback["hinf_cancel"], design.fs_hz, mu=False, performance=False)
    boundary_pct = -10.0 * result["k_upper"]
    assert unstable_pct < boundary_pct < stable_pct
    K_d = ct.ss(*design.feedback["hinf_cancel"], 1.0 / design.fs_hz)

    def stable(pct):
        f = nominal.frequencies_hz.copy()
        f[0] *= 1 + pct / 100
        G = nominal.calibrated(f, static_gain_m_per_V=nominal.static_gain_m_per_V).state_space(unit="um")
        return loop_margins(G, K_d, design.fs_hz, 0)["closed_loop_stable"]

    low, high = unstable_pct, stable_pct
    for _ in range(30):
        mid = 0.5 * (low + high)
        low, high = (low, mid) if stable(mid) else (mid, high)
    assert boundary_pct == pytest.approx(0.5 * (low + high), abs=1e-2)
