"""Known-answer tests of the Prandtl-Ishlinskii operators (:mod:`piezobench.models.prandtl_ishlinskii`): the
play operator's loop, rate independence, play superposition, the exact analytic inverse, and the fit."""

from __future__ import annotations

import numpy as np
import pytest

from piezobench.models.prandtl_ishlinskii import (PrandtlIshlinskii, dead_zone, fit_forc, forc_play_states,
                                                  inverse_play_states, inverse_superposition, play)
from piezobench.models.tables import load_forc

THRESHOLDS_V = np.array([0.0, 2.0, 5.0, 9.0, 14.0])
WEIGHTS = np.array([0.8, 0.3, 0.0, 0.5, 0.2])


def operator(**kw) -> PrandtlIshlinskii:
    return PrandtlIshlinskii(THRESHOLDS_V, WEIGHTS, **kw)


def wandering_input(n: int = 3000, seed: int = 3) -> np.ndarray:
    """A random walk in 0..60 V with many reversals of every size."""
    steps = np.random.default_rng(seed).normal(0.0, 1.5, n)
    return np.clip(30.0 + np.cumsum(steps), 0.0, 60.0)


def test_one_play_traces_a_parallelogram():
    """A play of threshold r from z = 0, driven 0 -> 20 -> -20 -> 20 V: it holds until v - r reaches z, then
    follows v - r up; after the reversal it holds 2 r (z = 20 - r until v + r = 20 - r), then follows v + r."""
    r = 3.0
    up = np.linspace(0.0, 20.0, 201)
    down = np.linspace(20.0, -20.0, 401)[1:]
    again = np.linspace(-20.0, 20.0, 401)[1:]
    z = play(np.r_[up, down, again], r, 0.0)
    z_up, z_down, z_again = z[:201], z[201:601], z[601:]
    np.testing.assert_array_equal(z_up, np.maximum(up - r, 0.0))  # max/min of exact values: exact
    np.testing.assert_array_equal(z_down, np.minimum(down + r, 20.0 - r))
    np.testing.assert_array_equal(z_again, np.maximum(again - r, -20.0 + r))
    # the loop's width along v is 2 r: at z = 0 the rising branch has v = r, the falling one v = -r
    assert np.interp(0.0, z_again, again) - np.interp(0.0, z_down[::-1], down[::-1]) == pytest.approx(2 * r)


def test_rate_independence():
    """The output depends on the input's values in order, not on their timing: holding each sample k times
    repeats each output k times, and inserting samples on the straight pieces between samples leaves the
    output at the original samples unchanged (a play's corners lie where v passes z +- r, which the output
    at a sample does not depend on)."""
    P = operator()
    v = wandering_input(500)
    y = P(v)
    np.testing.assert_array_equal(P(np.repeat(v, 4)), np.repeat(y, 4))
    fine = np.r_[np.ravel(v[:-1, None] + np.linspace(0.0, 1.0, 7, endpoint=False) * np.diff(v)[:, None]), v[-1]]
    np.testing.assert_allclose(P(fine)[::7], y, rtol=0, atol=1e-12)  # rounding of the inserted points only


def test_the_operator_is_the_weighted_sum_of_its_plays():
    P = operator(input_min_V=4.0)
    v = wandering_input(400)
    plays = sum(w * play(v, r, 4.0) for r, w in zip(THRESHOLDS_V, WEIGHTS))
    np.testing.assert_allclose(P(v), plays, rtol=1e-15, atol=1e-13)
    # superposition: the operator of summed weights is the sum of the operators
    other = np.array([0.1, 0.0, 0.7, 0.0, 0.4])
    summed = PrandtlIshlinskii(THRESHOLDS_V, WEIGHTS + other, input_min_V=4.0)(v)
    np.testing.assert_allclose(summed, P(v) + PrandtlIshlinskii(THRESHOLDS_V, other, input_min_V=4.0)(v),
                               rtol=0, atol=1e-12)  # sums of a few terms of tens of volts: rounding


def test_the_inverse_composes_to_the_identity():
    """P^-1(P(v)) = v and P(P^-1(y)) = y along a history with reversals of every size, to rounding (1e-12 V on
    60 V: a few hundred ulps accumulated over sums of five terms)."""
    P = operator()
    v = wandering_input()
    inverse = P.inverse()
    np.testing.assert_allclose(inverse(P(v)), v, rtol=0, atol=1e-12)
    y = 0.5 + 40.0 * np.abs(np.sin(np.linspace(0.0, 17.0, 2000)))
    np.testing.assert_allclose(P(inverse(y)), y, rtol=0, atol=1e-12)
    # the inverse is again a PI operator: thresholds ascending from 0, first weight 1 / w_0
    assert inverse.thresholds_V[0] == 0.0 and np.all(np.diff(inverse.thresholds_V) > 0)
    assert inverse.weights[0] == pytest.approx(1.0 / WEIGHTS[0], rel=1e-15)


def test_the_inverse_can_start_from_any_state_of_the_operator():
    """After a history, the inverse started from inverse_play_states(w, z) (no history of its own) continues
    to invert the operator exactly."""
    P = operator()
    v = wandering_input(3000)
    z = P.play_states(v[:1700])[-1]
    r_inv, w_inv = inverse_superposition(THRESHOLDS_V, WEIGHTS)
    y_later = P.output(P.play_states(v[1700:], z))
    z_inv = inverse_play_states(WEIGHTS, z)
    back = PrandtlIshlinskii(r_inv, w_inv).play_states(y_later, z_inv) @ w_inv
    np.testing.assert_allclose(back, v[1700:], rtol=0, atol=1e-12)


def test_the_output_dead_zones_invert_exactly():
    d, g = np.array([0.0, 10.0, 25.0]), np.array([0.9, 0.2, 0.6])
    x = np.linspace(-10.0, 60.0, 701)
    d_inv, g_inv = inverse_superposition(d, g)
    np.testing.assert_allclose(dead_zone(dead_zone(x, d, g), d_inv, g_inv), x, rtol=0, atol=1e-12)
    # the inverse's thresholds are the images of the thresholds: S(10) = 9, S(25) = 22.5 + 3 = 25.5
    np.testing.assert_allclose(d_inv, [0.0, 9.0, 25.5], rtol=1e-15)
    modified = operator(dead_zones=d, dead_zone_weights=g)
    v = wandering_input(800)
    y = modified(v)
    np.testing.assert_allclose(operator().inverse()(modified.inverse_output(y)), v, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="classical"):
        modified.inverse()


def test_the_fit_recovers_an_operator_from_its_own_forc_points():
    """FORC points on a 10 V grid of an operator with thresholds on the fit's own (half the grid step) and
    non-negative weights: the fit is exact (a consistent linear system; lsq_linear to 1e-9)."""
    grid = np.arange(0.0, 61.0, 10.0)
    alpha, beta = np.array([(a, b) for a in grid for b in grid if b <= a]).T
    truth = PrandtlIshlinskii(np.arange(0.0, 30.0, 5.0), [0.7, 0.0, 0.2, 0.05, 0.0, 0.3])
    y = truth.output(forc_play_states(alpha, beta, truth.thresholds_V, 0.0))
    fit = fit_forc(alpha, beta, y, modified=False)
    np.testing.assert_allclose(fit.operator.thresholds_V, truth.thresholds_V)
    np.testing.assert_allclose(fit.operator.weights, truth.weights, atol=1e-9)
    assert np.max(np.abs(fit.errors_V)) < 1e-9
    # the closed-form FORC states are the plays' states stepped up to alpha and down to beta
    stepped = [truth.play_states(np.r_[np.linspace(0.0, a, 13), np.linspace(a, b, 13)])[-1] for a, b in zip(alpha, beta)]
    np.testing.assert_allclose(forc_play_states(alpha, beta, truth.thresholds_V, 0.0), stepped, atol=1e-12)


def test_the_modified_operator_fits_table2_better_than_the_classical():
    """A classical PI loop is point-symmetric; Table 2's is not (from 60 V the first 10 V down drop 170 um, the
    first 10 V up from 0 V rise 105 um), which the output dead-zones capture: the modified fit's largest
    error is below the classical's (both from the same points, the same plays)."""
    a, b, y_um = load_forc().points()
    v_eff = y_um / (855.76 / 60.0)  # V_eff through the secant gain, um/V ("measured" reading)
    classical, modified = fit_forc(a, b, v_eff, modified=False), fit_forc(a, b, v_eff, modified=True)
    assert np.max(np.abs(modified.errors_V)) < np.max(np.abs(classical.errors_V))
    assert np.all(modified.operator.weights >= 0) and modified.operator.weights[0] > 0  # invertible
