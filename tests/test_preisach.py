"""Tests of models.preisach: the Preisach properties, a brute-force relay grid, the inverse."""

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from piezobench.models.identify import everett_from_forc
from piezobench.models.preisach import EverettTable, InputClampWarning, PreisachOperator
from piezobench.models.tables import load_forc

GAIN = 14.2627e-6  # any positive gain: the Everett table is then in volts of V_eff


@pytest.fixture(scope="module")
def table():
    return everett_from_forc(load_forc(), GAIN)


def fresh(table, deadband_V=0.0, capacity=10_000):
    return PreisachOperator(table, deadband_V=deadband_V, memory_capacity=capacity)


voltages = st.floats(min_value=0.0, max_value=60.0, allow_nan=False)
sequences = st.lists(voltages, min_size=1, max_size=30)


def test_every_grid_point_is_reproduced_exactly(table):
    forc = load_forc()
    alpha, beta, y_um = forc.points()
    for a, b, y in zip(alpha, beta, y_um):
        op = fresh(table)
        op.step(a)
        # 1e-9 um: the only error is floating-point rounding of a few bilinear terms
        assert op.step(b) * GAIN * 1e6 == pytest.approx(y, abs=1e-9)


def test_initial_output_is_zero_at_zero_volts(table):
    assert fresh(table).output == 0.0


@settings(max_examples=200, deadline=None)
@given(sequences, st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_wiping_out(table, seq, frac_a, frac_b):
    # A maximum above every earlier input wipes the whole history out: after it, the
    # output is that of the first-order reversal curve from the initial state.
    a = max(seq) + frac_a * (60.0 - max(seq))
    b = frac_b * a
    op = fresh(table)
    op.apply(np.array(seq + [a, b]))
    ref = fresh(table)
    ref.apply(np.array([a, b]))
    assert op.output == pytest.approx(ref.output, abs=1e-12)
    assert op.memory == ref.memory


@settings(max_examples=200, deadline=None)
@given(sequences, st.floats(0.05, 1.0), st.lists(st.floats(0.0, 1.0), max_size=20))
def test_return_point_memory(table, history, depth, excursion):
    # After a reversal at M following a minimum m, any excursion inside [m, M] that comes
    # back to M returns the output to its value at M.
    op = fresh(table)
    op.apply(np.array(history))
    M = op.input
    m = M * (1 - depth)
    op.step(min(M + 1e-6, table.nodes_V[-1]))  # stay inside the range: no clamp warning
    M = op.input
    op.step(m)
    op.step(M)
    y_at_M = op.output
    op.apply(np.array([m + x * (M - m) for x in excursion] + [M]))
    assert op.output == pytest.approx(y_at_M, abs=1e-12)


@settings(max_examples=150, deadline=None)
@given(sequences, sequences, st.floats(0.0, 50.0), st.floats(1.0, 10.0))
def test_congruent_minor_loops(table, hist_a, hist_b, u1, width):
    # Two histories, each ending with a maximum above u2 and a descent to u1: the minor
    # loops u1 -> u2 -> u1 they then trace differ only by a constant vertical offset.
    u2 = u1 + width
    loop = np.concatenate((np.linspace(u1, u2, 21), np.linspace(u2, u1, 21)[1:]))
    curves = []
    for hist in (hist_a, hist_b):
        op = fresh(table)
        op.apply(np.array(hist + [60.0 if u2 > 55 else max(u2, 57.0), u1]))
        y0 = op.output
        curves.append(op.apply(loop) - y0)
    np.testing.assert_allclose(curves[0], curves[1], atol=1e-11)


def relay_grid_response(table, inputs, spacing_V):
    """Brute force: the Everett table's density placed on a grid of relays.

    Square cells have a bilinear F, so a uniform density (mass / area); diagonal triangles
    have the plane F = k (alpha - beta), i.e. no density inside and a line density k along
    the diagonal (relays with alpha = beta).
    """
    nodes = table.nodes_V
    mass = table.cell_masses()
    alphas, betas, weights = [], [], []
    for k in range(len(nodes) - 1):
        a0, a1 = nodes[k], nodes[k + 1]
        n = int(round((a1 - a0) / spacing_V))
        mids = a0 + (np.arange(n) + 0.5) * (a1 - a0) / n
        for ell in range(k):
            b0, b1 = nodes[ell], nodes[ell + 1]
            bm = b0 + (np.arange(n) + 0.5) * (b1 - b0) / n
            A, B = np.meshgrid(mids, bm, indexing="ij")
            alphas.append(A.ravel()), betas.append(B.ravel())
            weights.append(np.full(A.size, mass[k, ell] / A.size))
        alphas.append(mids), betas.append(mids)
        weights.append(np.full(n, mass[k, k] / n))
    a, b, w = (np.concatenate(x) for x in (alphas, betas, weights))
    on = a <= 0.0  # initial memory: came up from the lower limit to 0 V
    out = []
    for u in inputs:
        on = np.where(u >= a, True, np.where(u <= b, False, on))
        out.append(float(w[on].sum()))
    return np.array(out), float(np.abs(mass[np.tril_indices_from(mass, -1)]).max()), float(np.abs(np.diag(mass)).max())


def test_agrees_with_brute_force_relay_grid_on_its_grid(table):
    # Inputs on the relay squares' edges (multiples of the spacing): the staircase boundary
    # never cuts a relay's square, so the brute force counts exactly the same mass; only
    # floating-point summation of ~30,000 relays differs.
    rng = np.random.default_rng(7)
    spacing = 0.25
    inputs = np.concatenate((np.arange(0, 60.01, 1.0), np.arange(60, 4.9, -1.0), np.arange(5, 45.1, 0.5),
                             np.arange(45, 21.9, -0.25), spacing * rng.integers(0, 241, 100)))
    brute, _, _ = relay_grid_response(table, inputs, spacing)
    np.testing.assert_allclose(brute, fresh(table).apply(inputs), atol=1e-9)


def test_agrees_with_brute_force_relay_grid_off_grid(table):
    # Off the grid, each segment of the staircase boundary (one per extremum in memory,
    # plus the moving input) cuts one line of relay squares: at most (70 V / spacing) of
    # them, each misclassified at most wholly (square mass (spacing / 10 V)^2), plus one
    # diagonal piece (diagonal mass * spacing / 10 V).
    rng = np.random.default_rng(11)
    spacing = 0.25
    inputs = rng.uniform(0, 60, 200)
    brute, square_mass, diag_mass = relay_grid_response(table, inputs, spacing)
    op = fresh(table)
    for u, b in zip(inputs, brute):
        y = op.step(u)
        segments = len(op.memory)
        tol = segments * (70.0 / spacing) * square_mass * (spacing / 10.0) ** 2 + diag_mass * spacing / 10.0
        assert abs(b - y) <= tol


@settings(max_examples=300, deadline=None)
@given(sequences, voltages)
def test_inverse_of_forward_is_identity(table, history, v):
    op = PreisachOperator(table)  # default dead-band: the inverse accounts for it
    op.apply(np.array(history))
    state = op.get_state()
    y = op.step(v)
    op.set_state(state)
    assert op.inverse(y) == pytest.approx(v, abs=1e-9)
    assert op.get_state() == state  # inverse does not change the memory


@settings(max_examples=200, deadline=None)
@given(sequences, st.floats(-20.0, 300.0))
def test_forward_of_inverse_hits_reachable_targets(table, history, target):
    op = PreisachOperator(table)
    op.apply(np.array(history))
    v = op.inverse(target)
    assert 0.0 <= v <= 60.0
    y = op.step(v)
    reachable = 0.0 < v < 60.0
    if reachable:
        assert y == pytest.approx(target, abs=1e-9)


def test_state_copy_and_restore(table):
    op = fresh(table, deadband_V=1e-3, capacity=64)
    op.apply(np.array([30.0, 10.0, 25.0, 15.0]))
    s = op.get_state()
    after = op.apply(np.array([20.0, 40.0, 5.0]))
    op.set_state(s)
    np.testing.assert_array_equal(op.apply(np.array([20.0, 40.0, 5.0])), after)


def test_memory_stays_bounded_under_noise(table):
    rng = np.random.default_rng(3)
    op = PreisachOperator(table, deadband_V=1e-3, memory_capacity=64)
    op.step(30.0)
    # noise of 10x the dead-band around 30 V, then slowly shrinking oscillations: both
    # would grow an unbounded memory without the dead-band and the capacity
    depths = []
    for u in 30.0 + 0.01 * rng.standard_normal(20_000):
        op.step(u)
        depths.append(len(op.memory))
    for k in range(2000):
        op.step(30.0 + 5.0 * (-1) ** k * (1 - k / 2000))
        depths.append(len(op.memory))
    assert max(depths) <= 64


def test_deadband_applies_from_the_first_reversal_on(table):
    # a 1-ulp reversal right after the first rise is not remembered
    op = PreisachOperator(table, deadband_V=1e-3)
    entries = []
    for u in (30.0, 30.0, 29.999999999999996, 30.0):
        op.step(u)
        entries.append(len(op.memory))
    assert entries == [1, 1, 1, 1]
    # a reversal by the dead-band or more is
    op.step(30.0 - 1e-3)
    assert op.memory == (table.nodes_V[0], 30.0)


def test_deadband_forgets_only_tiny_loops(table):
    # a 0.5 mV wiggle is forgotten with a 1 mV dead-band; the output error is at most the
    # mass of a dead-band-sized loop, F over a 1 mV triangle (~1e-5 V here)
    op = PreisachOperator(table, deadband_V=1e-3)
    op.apply(np.array([40.0, 20.0]))
    depth = len(op.memory)
    op.apply(np.array([20.0005, 20.0]))
    assert len(op.memory) == depth
    exact = fresh(table)
    exact.apply(np.array([40.0, 20.0, 20.0005, 20.0]))
    assert abs(op.output - exact.output) < 1e-4


def test_clamps_out_of_range_input_with_one_warning(table):
    op = fresh(table)
    with pytest.warns(InputClampWarning):
        y_hi = op.step(75.0)
    assert op.input == 60.0
    assert y_hi == pytest.approx(855.76e-6 / GAIN, rel=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        op.step(-5.0)  # second excursion: no second warning
    assert op.input == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_input_raises(table, bad):
    op = fresh(table)
    with pytest.raises(ValueError, match="finite"):
        op.step(bad)
    with pytest.raises(ValueError, match="finite"):
        op.inverse(bad)


def test_everett_table_validation():
    nodes = np.array([0.0, 1.0, 2.0])
    good = np.array([[0, 0, 0], [1.0, 0, 0], [2.0, 1.0, 0]])
    EverettTable(nodes, good, 0.0, 2.0)
    with pytest.raises(ValueError, match="ascending"):
        EverettTable(nodes[::-1], good, 0.0, 2.0)
    with pytest.raises(ValueError, match="diagonal"):
        EverettTable(nodes, good + np.eye(3), 0.0, 2.0)
    with pytest.raises(ValueError, match="input range"):
        EverettTable(nodes, good, -1.0, 2.0)


def test_interpolation_matches_paper_forms(table):
    # Eq 8: bilinear on a square cell -> F(a, b) along a line of constant beta is linear in alpha
    a = np.linspace(30.0, 40.0, 11)
    f = np.array([table.F(x, 12.5) for x in a])
    np.testing.assert_allclose(np.diff(f, 2), 0.0, atol=1e-12)
    # Eq 9: plane on a diagonal triangle, zero on the diagonal
    assert table.F(33.0, 33.0) == 0.0
    pts = [(35.0, 31.0), (38.0, 32.0), (36.5, 34.0)]
    vals = [table.F(x, y) for x, y in pts]
    coef = np.linalg.solve(np.array([[1, x, y] for x, y in pts]), vals)
    assert table.F(37.0, 33.0) == pytest.approx(coef @ [1, 37.0, 33.0], abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(sequences, st.floats(-20.0, 300.0))
def test_track_equals_step_of_inverse(table, history, target):
    a = PreisachOperator(table)
    a.apply(np.array(history))
    b = PreisachOperator(table)
    b.set_state(a.get_state())
    u_a = a.track(target)
    u_b = b.step(b.inverse(target))
    assert u_a == pytest.approx(b.input, abs=1e-12)
    assert a.output == pytest.approx(u_b, abs=1e-9)
    assert a.memory == pytest.approx(b.memory, abs=1e-12)
    # and both continue identically
    np.testing.assert_allclose(a.apply(np.array([25.0, 12.0, 48.0])), b.apply(np.array([25.0, 12.0, 48.0])),
                               atol=1e-9)
