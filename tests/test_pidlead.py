"""Tests of testbench.pidlead (the paper's PI + double-lead baseline).

Tolerances: the design places |L(j wc)| = 1 and arg L(j wc) = PM - 180 in
closed form, so the continuous loop must match to ~1e-6; the discrete loop
(Tustin prewarped at wc, ZOH plant, half-sample delay budgeted) must be
within 1 deg (the ZOH is a pure half-sample delay only approximately).
The default budgets one sample of computation delay too: without that delay
the discrete loop has wc T x 360 deg (~3 deg at 165 Hz) more than PM.
"""
import math

import numpy as np
import control as ct
import pytest

from piezobench.errors import SynthesisError
from piezobench.testbench.loopanalysis import DesignResult, loop_margins, margins_dense
from piezobench.testbench.pidlead import (
    CROSSOVER_PER_FIRST_MODE, PHASE_MARGIN_DEG, first_mode_hz, pi_double_lead_design,
)

@pytest.fixture(scope="module")
def design(measured):
    return pi_double_lead_design(measured)


def test_first_mode(measured):
    assert first_mode_hz(measured) == pytest.approx(150.1, rel=1e-6)


def test_default_design_stable_with_documented_pm(design, measured):
    d = design
    assert d.closed_loop_stable and d.closed_loop_stable_continuous and d.closed_loop_stable_discrete
    assert isinstance(d, DesignResult)
    assert d.design_crossover_hz == pytest.approx(CROSSOVER_PER_FIRST_MODE * 150.1)
    assert d.design_phase_margin_deg == PHASE_MARGIN_DEG == 30.0
    # implemented (discrete) loop with the budgeted sample of delay: crossover and PM at it
    m1 = loop_margins(measured, d.K_d, 20000.0, delay_samples=1)
    assert d.crossover_hz == pytest.approx(d.design_crossover_hz, rel=0.002)
    pm1 = 180 - abs(math.degrees(np.angle(complex(np.squeeze(
        (ct.sample_system(measured, 1 / 20000, "zoh") * d.K_d * ct.tf([1], [1, 0], 1 / 20000))(
            np.exp(2j * math.pi * d.crossover_hz / 20000)))))))
    assert abs(pm1 - 30.0) < 1.0
    # without the delay: wc T x 360 deg more
    assert d.phase_margin_at_crossover_deg == pytest.approx(pm1 + 360 * d.crossover_hz / 20000, abs=0.1)
    assert m1["closed_loop_stable"]
    # independent closed-loop poles
    Ld = ct.sample_system(measured, 1 / 20000, "zoh") * ct.ss(d.K_d)
    assert np.all(np.abs(ct.feedback(Ld, 1).poles()) < 1)
    assert np.all(ct.feedback(measured * ct.ss(d.K), 1).poles().real < 0)
    # mode 2 is phase-stabilised: extra crossovers on its lobe (and the PI's low-frequency
    # crossover below mode 1's peak), a smaller PM there
    assert len(d.margins_discrete.gain_crossovers_hz) >= 3
    assert 10 < d.phase_margin_deg <= d.phase_margin_at_crossover_deg + 1e-9
    assert d.gain_margin_db > 6
    import json
    json.dumps(d.to_dict())


def test_continuous_design_exact(measured):
    d = pi_double_lead_design(measured, crossover_hz=350.0, phase_margin_deg=45.0,
                              include_hold_delay=False, delay_samples=0, pi_ratio=2.0)
    wc = 2 * math.pi * 350.0
    L = complex(np.squeeze((measured * ct.ss(d.K))(1j * wc)))
    assert abs(L) == pytest.approx(1.0, rel=1e-9)
    assert 180 - abs(math.degrees(np.angle(L))) == pytest.approx(45.0, abs=1e-6)
    m = margins_dense(measured * ct.ss(d.K))
    assert m.crossover_hz == pytest.approx(350.0, rel=1e-8)
    assert m.phase_margin_at_crossover_deg == pytest.approx(45.0, abs=1e-6)


def test_structure(design):
    K = design.K
    p = K.poles()
    z = K.zeros()
    assert np.sum(np.abs(p) < 1e-9) == 1          # one integrator (PI)
    wc = 2 * math.pi * design.design_crossover_hz
    a = design.lead_ratio
    np.testing.assert_allclose(np.sort(np.abs(p[np.abs(p) > 1e-9])), [wc * math.sqrt(a)] * 2, rtol=1e-6)
    np.testing.assert_allclose(np.sort(np.abs(z)),
                               np.sort([wc / 1.5] + [wc / math.sqrt(a)] * 2), rtol=1e-6)  # PI zero at wc / pi_ratio
    # lead phase per stage from a: sin(phi) = (a - 1)/(a + 1)
    assert math.degrees(math.asin((a - 1) / (a + 1))) == pytest.approx(design.lead_phase_deg)


def test_impulsive_effort(design, measured):
    # proper (not strictly proper) K: u(0+) = K(inf) * step; the two leads raise K(inf)
    # a^2 (~8.7 with the 30 deg default; ~19 with the former 50 deg one) times over the PI
    # gain: an immediate kick of about half the final voltage (the former default kicked at
    # ~2x; the re-tune for delay robustness buys margin with less lead, docs/design_notes.md)
    t = np.linspace(0, 0.1, 10001)
    U = ct.feedback(ct.ss(design.K), measured)
    u = np.squeeze(ct.step_response(100 * U, t).outputs)
    u_final = 100 / ct.dcgain(measured)
    assert u[0] == pytest.approx(100 * design.to_dict()["hf_gain_V_per_um"], rel=1e-6)
    assert 100 * design.to_dict()["hf_gain_V_per_um"] == pytest.approx(
        100 * design.gain_V_per_um * design.lead_ratio ** 2, rel=1e-6)
    assert abs(u[0]) > 0.4 * abs(u_final)
    assert design.lead_ratio ** 2 > 5


def test_gain_scaling_fe_vs_measured(design, two_mode_beam):
    d_fe = pi_double_lead_design(two_mode_beam(3.69))
    assert d_fe.gain_V_per_um == pytest.approx(design.gain_V_per_um * 14.26 / 3.69, rel=1e-9)
    assert d_fe.phase_margin_deg == pytest.approx(design.phase_margin_deg, abs=1e-6)


def test_bad_requests_raise(measured):
    with pytest.raises(SynthesisError, match="mass"):
        pi_double_lead_design(measured, crossover_hz=40.0)   # below mode 1: no lead needed
    with pytest.raises(SynthesisError, match="unstable"):
        pi_double_lead_design(measured, crossover_hz=600.0)  # too close to the anti-resonance
    with pytest.raises(SynthesisError, match="phase_margin_deg"):
        pi_double_lead_design(measured, phase_margin_deg=120.0)
    with pytest.raises(SynthesisError, match="delay_samples"):
        pi_double_lead_design(measured, delay_samples=-1)


def test_default_design_stable_on_the_unmodelled_modes_with_one_sample_of_delay():
    # Designed on the FE beam's 2-mode truncation, the default must also stabilise the 4-mode FE
    # plant (modes 3-4 at 2634 and 5162 Hz are not in the design model), with one sample of
    # computation delay, keeping the stated margin (module docstring): >= 6 dB, >= 15 deg.
    from piezobench.models.plant import build_plant
    G2 = build_plant(n_modes=2).modal.state_space(unit="um")
    G4 = build_plant(n_modes=4).modal.state_space(unit="um")
    d = pi_double_lead_design(G2)
    for delay in (0, 1):
        m = loop_margins(G4, d.K_d, 20000.0, delay_samples=delay)
        assert m["closed_loop_stable"]
        assert m["gain_margin_db"] >= 6.0 and m["phase_margin_deg"] >= 15.0
        # the pole scan finds the same gain margin (brentq on k to 1e-9: 1e-6 dB)
        assert m["gain_margin_db_poles"] == pytest.approx(m["gain_margin_db"], abs=1e-6)
    # the former default (1.3 f_1, PM 50 deg, zero at wc/2, no delay budget) is not robust to
    # one sample of delay on the same plant: the reason for the re-tune
    old = pi_double_lead_design(G2, crossover_hz=1.3 * first_mode_hz(G2), phase_margin_deg=50.0,
                                pi_ratio=2.0, delay_samples=0)
    assert not loop_margins(G4, old.K_d, 20000.0, delay_samples=1)["closed_loop_stable"]
    # and a 300 Hz crossover is not robust to modes 3-4 even without delay
    d300 = pi_double_lead_design(G2, crossover_hz=300.0, phase_margin_deg=50.0, delay_samples=0)
    assert not loop_margins(G4, d300.K_d, 20000.0)["closed_loop_stable"]


@pytest.fixture(scope="module")
def stiffer_beam():
    """The Table 1 beam with every mode 1.25 x higher (f_1 188 Hz, f_2 1176 Hz, as the example user
    actuator's): its 2-mode design model and 4-mode truth, um/V."""
    from piezobench.models.plant import build_plant
    f = [1.25 * x for x in (150.1, 941.0, 2634.0, 5162.0)]
    return (build_plant(n_modes=2, frequencies_hz=f[:2]).modal.state_space(unit="um"),
            build_plant(n_modes=4, frequencies_hz=f).modal.state_space(unit="um"))


def test_rule_keeps_the_minimum_margins_on_a_stiffer_beam(stiffer_beam):
    # At the rule's start (1.1 f_1) the mode-2 lobe (~1.2 kHz) keeps < 6 dB / < 15 deg with one sample of
    # delay: the delays' phase there (1.5 samples x 1.2 kHz / 20 kHz x 360 = 32 deg, 26 deg at the Table 1
    # beam's 958 Hz) eats the lead phase that stabilises it. The rule lowers the crossover until the design
    # model keeps 6 dB and 15 deg; the truth's modes 3-4 sit far above crossover, so it keeps them too
    # (they move its margins by < 1 dB here: a slack of 0.5 dB / 1 deg below the minimum is allowed).
    from piezobench.testbench.pidlead import pi_double_lead_rule
    G2, G4 = stiffer_beam
    start = pi_double_lead_design(G2)
    m_start = loop_margins(G2, start.K_d, 20000.0, delay_samples=1)
    assert m_start["gain_margin_db"] < 6.0 or m_start["phase_margin_deg"] < 15.0
    d = pi_double_lead_rule(G2)
    assert d.design_crossover_hz < start.design_crossover_hz
    assert d.design_crossover_hz >= 1.01 * first_mode_hz(G2) * (1 - 1e-12)
    m = loop_margins(G2, d.K_d, 20000.0, delay_samples=1)
    assert m["gain_margin_db"] >= 6.0 and m["phase_margin_deg"] >= 15.0
    mt = loop_margins(G4, d.K_d, 20000.0, delay_samples=1)
    assert mt["closed_loop_stable"] and mt["gain_margin_db"] >= 5.5 and mt["phase_margin_deg"] >= 14.0
    # one step higher would not have kept them: the rule returns the fastest crossover that does
    higher = pi_double_lead_design(G2, crossover_hz=d.design_crossover_hz + 0.01 * first_mode_hz(G2))
    m_hi = loop_margins(G2, higher.K_d, 20000.0, delay_samples=1)
    assert m_hi["gain_margin_db"] < 6.0 or m_hi["phase_margin_deg"] < 15.0


def test_rule_keeps_the_table1_default(measured):
    # On the Table 1 beam the start keeps the margins: the rule is the former default, bit for bit
    from piezobench.testbench.pidlead import pi_double_lead_rule
    assert pi_double_lead_rule(measured).design_crossover_hz == pi_double_lead_design(measured).design_crossover_hz


def test_rule_says_when_no_crossover_keeps_the_margins(stiffer_beam):
    # 20 samples of delay budgeted: at 1.01 f_1 the loop keeps 30 deg but only ~5 dB (the delays' phase
    # at the mode-2 lobe, 20.5 samples x 1.2 kHz, is ~440 deg); no crossover of the range keeps 6 dB, and
    # the error names the rule's start, the key to change
    from piezobench.testbench.pidlead import pi_double_lead_rule
    with pytest.raises(SynthesisError, match="no PI \\+ double-lead crossover .* keeps 6 dB") as info:
        pi_double_lead_rule(stiffer_beam[0], delay_samples=20)
    assert info.value.key == "crossover_per_first_mode"
