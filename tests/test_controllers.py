"""The controller blocks (testbench/controllers.py) on the default design.

Tolerances.
* The canceller solves P_hat(V) = V_hat on a branch that is piecewise linear in V (bilinear
  Everett cells along a line alpha = V or beta = V are linear in V), by linear interpolation
  between two branch points: exact up to rounding of a few operations on outputs of ~60 V,
  i.e. ~1e-14 V. The required bound is 1e-9 V.
* FeedbackController and FeedforwardController compose blocks that are compared with the
  same blocks driven by hand: the same floating-point operations in the same order, so
  the comparison is exact (one ulp for r / g0 against r * (1 / g0)).
"""

from __future__ import annotations

import numpy as np
import pytest

from piezobench.testbench.truth import build_truth
from piezobench.models.preisach import PreisachOperator
from piezobench.testbench.blocks import DiscreteStateSpace
from piezobench.testbench import kinds
from piezobench.testbench.controllers import (FeedbackController, FeedforwardController,
                                   HysteresisCanceller)
from piezobench.testbench.design import _matrices


def _discrete_block(K):
    return DiscreteStateSpace(*_matrices(K))

TOL_V = 1e-9


def _targets(seed=3, n=3000):
    """Random V_hat sequences: jumps over (and beyond) the range, and a noisy slow sweep."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / n
    jumps = rng.uniform(-5.0, 65.0, n)                                         # includes unreachable targets
    sweep = 30 + 25 * np.sin(2 * np.pi * 3 * t) * np.exp(-t) + rng.normal(0.0, 0.5, n)  # many minor loops
    walk = np.cumsum(rng.normal(0.0, 0.3, n)) % 60.0
    return {"jumps": jumps, "sweep": sweep, "walk": walk}


@pytest.mark.parametrize("kind", ["jumps", "sweep", "walk"])
def test_canceller_inverse_is_exact_on_the_design_model(default_design, kind):
    model = default_design.model
    ev = model.everett
    v_hat = _targets()[kind]
    canceller = default_design.canceller()
    # a separate operator on the same table (and the same memory settings) as the "plant"
    op = PreisachOperator(ev, model.deadband_V, model.memory_capacity)
    lo, hi = ev.input_min_V, ev.input_max_V
    V = np.empty_like(v_hat)
    y = np.empty_like(v_hat)
    for k, target in enumerate(v_hat):
        V[k] = canceller.step(target)
        y[k] = op.step(min(max(V[k], lo), hi))  # what a 0-60 V amplifier applies
        # the canceller's own memory is the operator's memory after the same input
        assert canceller.model.memory == op.memory
    inside = (V > lo) & (V < hi)
    # a target is reachable exactly when the input found lies strictly inside the range;
    # then the design model's output is V_hat
    assert np.abs(y[inside] - v_hat[inside]).max() <= TOL_V
    # an unreachable target gives the end of the range plus the missing effective voltage:
    # a command beyond the amplifier's range, whose clipped value is the nearest reachable output
    below, above = V < lo, V > hi
    np.testing.assert_allclose(V[below], lo + (v_hat[below] - y[below]), atol=TOL_V)
    np.testing.assert_allclose(V[above], hi + (v_hat[above] - y[above]), atol=TOL_V)
    assert np.all(y[below] > v_hat[below]) and np.all(y[above] < v_hat[above])
    # the check is not vacuous: most targets are reachable, and for the uniform jumps over
    # [-5, 65] V the targets below the remanence and above 60 V are not
    assert inside.mean() > 0.7
    if kind == "jumps":
        assert below.any() and above.any()


def test_canceller_reset_replays(default_design):
    v_hat = _targets()["sweep"][:500]
    c = default_design.canceller()
    first = [c.step(v) for v in v_hat]
    c.reset()
    assert [c.step(v) for v in v_hat] == first
    # a fresh canceller from the Everett table alone does the same
    fresh = HysteresisCanceller(default_design.model.everett)
    assert [fresh.step(v) for v in v_hat] == first


def test_canceller_knows_only_the_design_model(default_design):
    # no inverse crime by default: the canceller's table is not the truth's
    c = default_design.canceller()
    assert c.model.everett is default_design.model.everett
    assert c.model.everett is not build_truth(default_design.plant).everett
    assert not default_design.mismatch["inverse_crime"]


def _errors(n=2000, seed=5):
    rng = np.random.default_rng(seed)
    r = np.where(np.arange(n) > 100, 100.0, 0.0) + rng.normal(0.0, 5.0, n)
    y = 0.9 * r + rng.normal(0.0, 1.0, n)
    return r, y


def test_feedback_controller_is_K_on_the_error(default_design):
    r, y = _errors()
    for Kd in (default_design.designs["pi_double_lead"].K_d, default_design.designs["hinf_cancel"].K_d):
        ctrl = FeedbackController(_discrete_block(Kd))
        ref = _discrete_block(Kd)
        got = [ctrl.step(a, b) for a, b in zip(r, y)]
        assert got == [ref.step(a - b) for a, b in zip(r, y)]
        # reset resets K
        ctrl.reset()
        assert [ctrl.step(a, b) for a, b in zip(r, y)] == got


def test_feedback_controller_behind_the_canceller(default_design):
    r, y = _errors()
    ctrl = default_design.controller("hinf_cancel")
    assert isinstance(ctrl, FeedbackController) and ctrl.canceller is not None
    K, canceller = _discrete_block(default_design.designs["hinf_cancel"].K_d), default_design.canceller()
    got = [ctrl.step(a, b) for a, b in zip(r, y)]
    assert got == [canceller.step(K.step(a - b)) for a, b in zip(r, y)]
    # reset resets K and the canceller's memory together
    ctrl.reset()
    assert [ctrl.step(a, b) for a, b in zip(r, y)] == got


def test_feedforward_open_loop_is_r_over_g0(default_design):
    g0 = default_design.g0_um_per_V
    ctrl = default_design.controller("open_loop")
    assert isinstance(ctrl, FeedforwardController) and ctrl.canceller is None
    r = np.linspace(0.0, 855.76, 101)
    got = np.array([ctrl.step(x, 1e3) for x in r])       # the measurement is ignored
    np.testing.assert_allclose(got, r / g0, rtol=1e-15, atol=0)
    assert got[-1] == pytest.approx(60.0, rel=1e-12)      # g0 is the measured 855.76 um / 60 V


def test_feedforward_cancel_only_goes_through_the_canceller(default_design):
    g0 = default_design.g0_um_per_V
    ctrl = default_design.controller("cancel_only")
    assert isinstance(ctrl, FeedforwardController) and ctrl.canceller is not None
    r = 300 + 250 * np.sin(np.linspace(0.0, 6 * np.pi, 600))
    c = default_design.canceller()
    got = [ctrl.step(x, -7.0) for x in r]
    assert got == [c.step(x * (1.0 / g0)) for x in r]
    ctrl.reset()
    assert [ctrl.step(x, 0.0) for x in r] == got


def test_feedforward_rejects_non_positive_gain():
    for g in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError):
            FeedforwardController(g)


def test_design_controller_ids(default_design):
    blocks = {name: type(default_design.controller(name)) for name in kinds.ids()}
    assert blocks == {"hinf_cancel": FeedbackController, "hinf_robust": FeedbackController,
                      "pi_double_lead": FeedbackController,
                      "open_loop": FeedforwardController, "cancel_only": FeedforwardController}
    # every call gives a fresh block (no state shared between runs)
    a, b = default_design.controller("hinf_cancel"), default_design.controller("hinf_cancel")
    assert a.K is not b.K and a.canceller is not b.canceller
    assert isinstance(a.K, DiscreteStateSpace)
    with pytest.raises(ValueError):
        default_design.controller("nope")


# ------------------------------------------------------------------ the canceller follows the amplifier


def test_canceller_memory_follows_what_the_amplifier_applies(default_design):
    # an amplifier that clips at 30 V and slews at most 20 000 V/s (1 V per 20 kHz sample): the
    # canceller's memory must be, at every step, that of an operator driven by the amplifier's output
    # (clamped to the identified range as the plant clamps it), and where the amplifier applied the
    # wanted voltage the design model's output is V_hat (exact to rounding: TOL_V)
    from piezobench.testbench.blocks import Amplifier
    model = default_design.model
    ev = model.everett
    amp = Amplifier(5e-5, 0.0, 30.0, 2e4)
    canceller = HysteresisCanceller(ev, model.deadband_V, model.memory_capacity, amplifier=amp)
    assert canceller.amplifier is not amp          # its own model of the amplifier
    loop_amp = Amplifier(5e-5, 0.0, 30.0, 2e4)      # the loop's amplifier, fed the commands
    op = PreisachOperator(ev, model.deadband_V, model.memory_capacity)
    limited = 0
    for target in _targets()["sweep"]:
        command = canceller.step(target)
        applied = loop_amp.step(command)
        y = op.step(min(max(applied, ev.input_min_V), ev.input_max_V))
        assert canceller.model.memory == op.memory
        assert canceller.model.input == op.input
        if ev.input_min_V < command < 30.0 and applied == command:
            assert abs(y - target) <= TOL_V
        else:
            limited += 1
    assert limited > 100  # the limits do act (the sweep asks for up to ~60 V and jumps by volts)


def test_an_amplifier_that_cannot_limit_is_the_ideal_one(default_design):
    from piezobench.testbench.blocks import Amplifier
    ev = default_design.model.everett
    wide = HysteresisCanceller(ev, amplifier=Amplifier(5e-5, -10.0, 70.0))
    assert wide.amplifier is None
    v_hat = _targets()["jumps"][:500]
    ideal = HysteresisCanceller(ev)
    assert [wide.step(v) for v in v_hat] == [ideal.step(v) for v in v_hat]
    assert HysteresisCanceller(ev, amplifier=Amplifier(5e-5, 0.0, 60.0, 1e5)).amplifier is not None


def test_slew_limited_step_ends_with_the_unlimited_cancellation_error(default_design):
    # hinf_cancel, 100 um step, on a plant whose Preisach is the design model's own (so that the
    # cancellation error V_eff - V_hat measures the canceller's memory alone, not the identification
    # error): unlimited, the canceller is exact (V_eff = V_hat); behind a 500 V/s amplifier (the ~9 V
    # step takes ~18 ms, while K's notches ring) it must end with the same error within 1 % of V_hat.
    # A canceller whose memory follows its own commands ends ~0.24 V (3.5 %) off: the check bites.
    from piezobench.models.reference import ReferencePlant
    from piezobench.testbench.blocks import Amplifier, Sensor
    from piezobench.testbench.cosim import run_loop
    dt, n = 5e-5, 4000
    t = np.arange(n) * dt
    r = np.where(t >= 0.005, 100.0, 0.0)
    model = default_design.model

    def final_error(slew, follow):
        amp = Amplifier(dt, 0.0, 60.0, slew)
        canceller = HysteresisCanceller(model.everett, model.deadband_V, model.memory_capacity,
                                        amplifier=amp if follow else None)
        ctrl = FeedbackController(_discrete_block(default_design.designs["hinf_cancel"].K_d), canceller)
        df = run_loop(ReferencePlant(model), ctrl, Sensor(dt, n), amp, r, dt)
        tail = t >= 0.15  # settled: the last 50 ms
        return float((df.V_eff_V - df.V_hat_V)[tail].mean()), float(df.V_hat_V[tail].mean())

    unlimited, v_hat = final_error(None, True)
    assert abs(unlimited) <= 1e-9
    limited, _ = final_error(500.0, True)
    assert abs(limited - unlimited) <= 0.01 * v_hat
    own_commands, _ = final_error(500.0, False)
    assert abs(own_commands - unlimited) > 0.02 * v_hat


def test_controllers_behind_the_canceller_expose_v_hat(default_design):
    r, y = _errors(300)
    ctrl = default_design.controller("hinf_cancel")
    K = _discrete_block(default_design.designs["hinf_cancel"].K_d)
    for a, b in zip(r, y):
        ctrl.step(a, b)
        assert ctrl.V_hat_V == K.step(a - b)
    ctrl.reset()
    assert ctrl.V_hat_V == 0.0
    ff = default_design.controller("cancel_only")
    ff.step(300.0, 0.0)
    assert ff.V_hat_V == 300.0 * (1.0 / default_design.g0_um_per_V)
    for name in ("pi_double_lead", "open_loop"):  # no canceller: V_hat is the command itself
        assert not hasattr(default_design.controller(name), "V_hat_V")


# ------------------------------------------------------------------ the Prandtl-Ishlinskii canceller


def test_the_prandtl_ishlinskii_canceller_cancels_its_own_operator(default_design):
    """Inside the range the command V solves P(V) = V_hat on the canceller's own memory: the operator stepped
    along the commands gives back the targets (analytic inverse: rounding, 1e-12 V on ~60 V)."""
    canceller = default_design.canceller(None, "prandtl_ishlinskii")
    P = canceller.operator
    # reachable: 10-52 V of V_eff, below P(60 V) and above the remanence at 0 V (a few V after 52 V)
    targets = 31.0 + 21.0 * np.sin(np.linspace(0.0, 9.0, 1500)) * np.exp(-np.linspace(0.0, 1.0, 1500))
    commands = np.array([canceller.step(v) for v in targets])
    assert np.all((commands >= 0.0) & (commands <= 60.0))
    np.testing.assert_allclose(P(commands), targets, rtol=0, atol=1e-12)


def test_the_prandtl_ishlinskii_canceller_shows_an_unreachable_target(default_design):
    """A target below the output at 0 V after the beam was driven (the remanence): the command is 0 V minus the
    missing effective voltage, below the amplifier's range (saturation shows), and the memory stays at 0 V."""
    canceller = default_design.canceller(None, "prandtl_ishlinskii")
    canceller.step(40.0)
    command = canceller.step(-1.0)
    remanent = float(canceller.output)  # the memory's output at 0 V
    assert command == pytest.approx(-1.0 - remanent, abs=1e-12) and remanent > 0
    assert canceller.step(remanent) == pytest.approx(0.0, abs=1e-12)


def test_the_cancellers_by_name(default_design):
    from piezobench.testbench.controllers import PrandtlIshlinskiiCanceller
    assert type(default_design.controller("cancel_only").canceller) is HysteresisCanceller  # the default
    assert type(default_design.controller("cancel_only", None, "prandtl_ishlinskii").canceller) is \
        PrandtlIshlinskiiCanceller
    assert default_design.controller("hinf_cancel", None, "none").canceller is None
    assert default_design.controller("pi_double_lead", None, "prandtl_ishlinskii").canceller is None  # no canceller
    with pytest.raises(ValueError, match="canceller must be one of preisach, prandtl_ishlinskii, none"):
        default_design.canceller(None, "bouc_wen")


@pytest.mark.slow
def test_a_10hz_sine_with_each_canceller(tmp_path, capsys):
    """The paper's 10 Hz sine through cancel_only and hinf_cancel behind each canceller, asking for the native
    engine: the summary says which canceller ran, the Prandtl-Ishlinskii runs fall back to python with one line
    each, every loop tracks, and neither canceller opens the feed-forward loop by more than its model's error.

    Bounds. hinf_cancel's 10 Hz error is its closed loop's lag (the paper's 10.3 % of range), whichever
    canceller: below 15 %. The truth's loop over this scan (0.7-7.7 V) is nearly closed (one diagonal cell of
    Table 2, where Eq 9 is linear in alpha - beta), so cancel_only's residual hysteresis is what its canceller
    adds: at most its model's error against the truth, which on Table 2 stays below 3 % of range (the design
    model's hold-out error ~2.9 %, the PI fit's ~2 %)."""
    from dataclasses import replace
    from pathlib import Path
    from piezobench.testbench import native, runner
    from piezobench.testbench.scenario import load_scenario
    from piezobench.testbench.kinds.cancel_only import CancelOptions
    from piezobench.testbench.kinds.hinf_cancel import HinfOptions
    base = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper" / "sine_10hz.toml")
    scenarios = [replace(base, name=f"sine_{c}", controllers=("hinf_cancel", "cancel_only"),
                         loop=replace(base.loop, engine="native"),
                         controller_options=(("hinf_cancel", HinfOptions(canceller=c)),
                                             ("cancel_only", CancelOptions(canceller=c))))
                 for c in ("preisach", "prandtl_ishlinskii", "none")]
    native._NOTICED.clear()
    summary = runner.run(scenarios, out_dir=tmp_path).summary.set_index(["scenario", "controller"])
    notices = [line for line in capsys.readouterr().err.splitlines() if line.startswith("engine native:")]
    assert notices and all("PrandtlIshlinskiiCanceller" in line and line.endswith("this run runs on python")
                           for line in notices)
    for c in ("preisach", "prandtl_ishlinskii", "none"):
        assert set(summary.loc[f"sine_{c}", "mismatch_canceller"]) == {c}
        assert summary.loc[(f"sine_{c}", "hinf_cancel"), "rms_error_pct"] < 15
    residual = summary.xs("cancel_only", level="controller")["residual_hysteresis_pct"]
    assert (residual < 3).all()
