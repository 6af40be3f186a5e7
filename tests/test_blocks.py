"""The loop's discrete blocks (testbench/blocks.py): Sensor, Amplifier, DiscreteStateSpace.

Tolerances.
* Quantisation and saturation are exact operations up to one rounding of a product or a
  quotient: 1e-12 of the quantity compared.
* Noise statistics: n = 200 000 samples of N(0, s^2). The sample RMS has a relative standard
  deviation of 1/sqrt(2n) = 0.16 %; the mean has a standard deviation s/sqrt(n); the lag-1
  autocorrelation 1/sqrt(n). Bounds are 5 standard deviations (false alarm < 1e-6, fixed seed).
* DiscreteStateSpace against ``control.forced_response`` of the same discrete system: both
  evaluate the same recursion in double precision (one after a well-conditioned similarity
  transform), so they agree to ~cond(T) * n * eps ~ 1e-13 of the output's magnitude;
  1e-9 relative is the required bound.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest
import scipy.linalg

from piezobench.testbench.blocks import Amplifier, DiscreteStateSpace, Sensor

DT = 5e-5  # the loop period of the default 20 kHz loop


# ------------------------------------------------------------------------------------------
# Sensor
# ------------------------------------------------------------------------------------------

def test_sensor_quantises_to_the_resolution():
    q = 0.1
    sensor = Sensor(DT, 4001, noise_rms_um=0.0, resolution_um=q)
    y_um = np.linspace(-3.0, 857.0, 4001) + 0.0123  # true tip, um; not on the grid
    readings = np.array([sensor.step(y * 1e-6) for y in y_um])
    # every reading is an integer multiple of q (to rounding of the product round(x/q)*q) ...
    steps = readings / q
    assert np.all(np.abs(steps - np.round(steps)) < 1e-9)
    # ... and the nearest one: |reading - y| <= q/2 (+ rounding of y*1e6 and of the product)
    assert np.all(np.abs(readings - y_um) <= q / 2 + 1e-12 * np.maximum(1.0, np.abs(y_um)))
    # a value exactly on the grid is read unchanged
    sensor.reset()
    assert sensor.step(12.3e-6) == pytest.approx(12.3, abs=1e-12)


def test_sensor_without_resolution_or_noise_reads_the_tip_in_um():
    sensor = Sensor(DT, 3, noise_rms_um=0.0, resolution_um=0.0)
    for y_m in (1.234567e-6, -5e-7, 8.5576e-4):
        assert sensor.step(y_m) == pytest.approx(y_m * 1e6, rel=1e-15)


def test_sensor_noise_rms_and_whiteness():
    n, s = 200_000, 0.05
    sensor = Sensor(DT, n, noise_rms_um=s, resolution_um=0.0, seed=7)
    e = np.array([sensor.step(0.0) for _ in range(n)])
    # RMS within 5 sigma of its 1/sqrt(2n) relative spread (0.8 %), mean within 5 s/sqrt(n)
    assert abs(np.sqrt(np.mean(e ** 2)) / s - 1.0) < 5 / math.sqrt(2 * n)
    assert abs(e.mean()) < 5 * s / math.sqrt(n)
    # white: lag-1 autocorrelation within 5 / sqrt(n)
    rho1 = np.dot(e[1:], e[:-1]) / np.dot(e, e)
    assert abs(rho1) < 5 / math.sqrt(n)
    # the noise is additive: a constant tip adds its value
    sensor.reset()
    e2 = np.array([sensor.step(40e-6) for _ in range(1000)])
    np.testing.assert_allclose(e2 - 40.0, e[:1000], rtol=0, atol=1e-12)


def test_sensor_seed_reproducibility_and_reset():
    y = np.sin(np.arange(500) * 0.01) * 1e-4  # a tip trajectory, m

    def run(sensor):
        return [sensor.step(v) for v in y]

    a = Sensor(DT, 500, noise_rms_um=0.05, resolution_um=0.1, seed=11)
    b = Sensor(DT, 500, noise_rms_um=0.05, resolution_um=0.1, seed=11)
    c = Sensor(DT, 500, noise_rms_um=0.05, resolution_um=0.1, seed=12)
    ra = run(a)
    assert ra == run(b)          # same seed: bit-identical readings
    assert ra != run(c)          # another seed: another noise sequence
    a.reset()
    assert run(a) == ra          # reset replays the same noise from its start


def test_noise_drawn_in_blocks_is_the_one_draw_sequence(monkeypatch):
    # numpy's Generator.normal continues one sequence across calls: drawn in blocks of any sizes the
    # values are those of one draw, bit for bit; the sensor draws its noise in blocks of
    # NOISE_BLOCK_SAMPLES and so reads the same as with the whole sequence drawn up front
    import piezobench.testbench.blocks as blocks
    one = np.random.default_rng(3).normal(0.0, 0.05, 10_000)
    rng = np.random.default_rng(3)
    pieces = np.concatenate([rng.normal(0.0, 0.05, size) for size in (1, 2, 4093, 7, 5000, 897)])
    np.testing.assert_array_equal(pieces, one)
    monkeypatch.setattr(blocks, "NOISE_BLOCK_SAMPLES", 3)
    sensor = Sensor(DT, 10_000, noise_rms_um=0.05, resolution_um=0.0, seed=3)
    readings = [sensor.step(0.0) for _ in range(10_000)]
    np.testing.assert_array_equal(readings, 0.0 + one)
    with pytest.raises(IndexError, match="10000 samples"):
        sensor.step(0.0)
    sensor.reset()
    assert [sensor.step(0.0) for _ in range(5)] == readings[:5]


def test_sensor_rejects_negative_noise_or_resolution():
    with pytest.raises(ValueError):
        Sensor(DT, 10, noise_rms_um=-0.1)
    with pytest.raises(ValueError):
        Sensor(DT, 10, resolution_um=-0.1)


def test_sensor_bandwidth_step_response_is_exact_first_order():
    # time constant tau = 10 samples exactly: bandwidth 1 / (2 pi tau)
    n_tau = 10
    tau = n_tau * DT
    sensor = Sensor(DT, 200, noise_rms_um=0.0, resolution_um=0.0, bandwidth_hz=1.0 / (2 * math.pi * tau))
    readings = np.array([sensor.step(1e-6) for _ in range(200)])  # 1 um step held from the first sample
    # Each call advances the filter over one held sample and returns its state at the end of
    # that sample, so after n_tau calls (one time constant) the reading is 1 - e^-1 ...
    assert readings[n_tau - 1] == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)
    # ... and the whole sequence is the continuous step response sampled exactly:
    # reading[k] = 1 - exp(-(k + 1) dt / tau)
    k = np.arange(200)
    np.testing.assert_allclose(readings, 1.0 - np.exp(-(k + 1) * DT / tau), rtol=1e-12, atol=1e-14)
    # the same as control's ZOH discretisation of 1/(tau s + 1), read one sample later
    # (that form has output x[k] before the update; this sensor reads after it)
    zoh = ct.sample_system(ct.tf([1.0], [tau, 1.0]), DT, method="zoh")
    ref = ct.step_response(zoh, T=np.arange(201) * DT).outputs
    np.testing.assert_allclose(readings, np.squeeze(ref)[1:], rtol=1e-10, atol=1e-14)
    # unit DC gain
    assert readings[-1] == pytest.approx(1.0, abs=1e-8)


# ------------------------------------------------------------------------------------------
# Amplifier
# ------------------------------------------------------------------------------------------

def test_amplifier_saturates_to_its_range():
    amp = Amplifier(DT)  # 0-60 V, no slew limit
    for cmd, out in ((-5.0, 0.0), (0.0, 0.0), (12.5, 12.5), (60.0, 60.0), (1e6, 60.0), (-1e6, 0.0), (59.999, 59.999)):
        assert amp.step(cmd) == out
    amp = Amplifier(DT, min_V=-30.0, max_V=150.0)
    assert [amp.step(v) for v in (-100.0, -30.0, 75.0, 151.0)] == [-30.0, -30.0, 75.0, 150.0]


def test_amplifier_rejects_empty_range():
    for lo, hi in ((60.0, 0.0), (10.0, 10.0)):
        with pytest.raises(ValueError):
            Amplifier(DT, min_V=lo, max_V=hi)


def test_amplifier_slew_limit():
    slew = 1e4  # V/s: 0.5 V per 50 us sample
    dv = slew * DT
    amp = Amplifier(DT, slew_V_per_s=slew)
    up = np.array([amp.step(60.0) for _ in range(130)])
    # a ramp of exactly one slew increment per sample from the reset state (0 V) ...
    k = np.arange(1, 131)
    np.testing.assert_allclose(up, np.minimum(k * dv, 60.0), rtol=0, atol=1e-9)
    assert np.all(np.diff(up) <= dv * (1 + 1e-12))
    # ... that stops at the commanded value (reached after 60 / 0.5 = 120 samples)
    assert up[119] == pytest.approx(60.0, abs=1e-9) and up[-1] == 60.0
    # down again: the same limit, and a saturated command ramps to the lower end
    down = np.array([amp.step(-20.0) for _ in range(130)])
    np.testing.assert_allclose(down, np.maximum(60.0 - k * dv, 0.0), rtol=0, atol=1e-9)
    # a small change passes unaltered
    amp.step(10.0)
    v = amp.step(10.0)
    assert amp.step(v + 0.3 * dv) == pytest.approx(v + 0.3 * dv, abs=1e-12)
    # reset starts from 0 V again
    amp.reset()
    assert amp.step(60.0) == pytest.approx(dv, rel=1e-12)


def test_amplifier_reset_state_is_inside_the_range():
    # with 0 V outside the range the slew-limited output starts from the nearest end
    amp = Amplifier(DT, min_V=5.0, max_V=60.0, slew_V_per_s=1e4)
    assert amp.step(60.0) == pytest.approx(5.0 + 1e4 * DT, rel=1e-12)


# ------------------------------------------------------------------------------------------
# DiscreteStateSpace
# ------------------------------------------------------------------------------------------

def _compare_with_control(A, B, C, D, u, dt=DT):
    """Block output vs control.forced_response of the same discrete system, zero state."""
    sys = ct.ss(A, B, C, D, dt)
    block = DiscreteStateSpace(sys.A, sys.B, sys.C, sys.D)
    y = np.array([block.step(v) for v in u])
    ref = np.squeeze(ct.forced_response(sys, T=np.arange(len(u)) * dt, U=u).outputs)
    scale = np.abs(ref).max()
    assert scale > 0
    assert np.abs(y - ref).max() <= 1e-9 * scale
    # reset: the same input gives the same output again, bit for bit
    block.reset()
    assert np.array_equal(np.array([block.step(v) for v in u]), y)
    return block


def _test_input(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=n)
    u[n // 2:] += 1.0  # a step on top of white noise excites the DC gain too
    return u


def test_dss_modal_path_matches_control_on_a_mixed_spectrum():
    # eigenvalues: two complex pairs, three distinct reals; a random (well-conditioned) basis
    rng = np.random.default_rng(1)
    blocks = [np.array([[0.99, 0.05], [-0.05, 0.99]]), np.array([[0.7, 0.6], [-0.6, 0.7]]),
              np.array([[0.5]]), np.array([[-0.3]]), np.array([[0.95]])]
    Am = scipy.linalg.block_diag(*blocks)
    T = rng.normal(size=(7, 7)) + 3 * np.eye(7)
    A = T @ Am @ np.linalg.inv(T)
    B, C, D = rng.normal(size=(7, 1)), rng.normal(size=(1, 7)), np.array([[0.3]])
    block = _compare_with_control(A, B, C, D, _test_input())
    assert block._blocks is not None                                # the fast path was taken
    assert sorted(len(b) for b in block._blocks) == [3, 3, 3, 8, 8]  # 2 rotation blocks, 3 scalars


def test_dss_modal_path_matches_control_on_the_hinf_controller(default_design):
    K = ct.ss(default_design.designs["hinf_cancel"].K_d)
    assert K.dt == DT
    block = _compare_with_control(K.A, K.B, K.C, K.D, _test_input(seed=2))
    assert block._blocks is not None


@pytest.mark.parametrize("case", ["jordan3", "jordan2_plus_pair"])
def test_dss_dense_fallback_for_defective_A(case):
    if case == "jordan3":  # a triple pole with one eigenvector: V is singular
        A = np.array([[0.9, 1.0, 0.0], [0.0, 0.9, 1.0], [0.0, 0.0, 0.9]])
    else:                  # a defective double pole beside a well-separated complex pair
        A = scipy.linalg.block_diag(np.array([[0.95, 1.0], [0.0, 0.95]]), np.array([[0.6, 0.3], [-0.3, 0.6]]))
    n = A.shape[0]
    B = np.arange(1.0, n + 1).reshape(n, 1)
    C = np.linspace(1.0, -0.5, n).reshape(1, n)
    block = _compare_with_control(A, B, C, np.array([[0.1]]), _test_input(seed=3))
    assert block._blocks is None  # the ill-conditioned modal basis was refused


def test_dss_pi_double_lead_controller(default_design):
    # the double lead has a (near) double pole: eig's basis has cond ~1e9, so the dense path
    K = ct.ss(default_design.designs["pi_double_lead"].K_d)
    block = _compare_with_control(K.A, K.B, K.C, K.D, _test_input(seed=4))
    assert block._blocks is None


def test_dss_static_gain_and_first_order():
    block = DiscreteStateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[2.5]])
    assert block.n_states == 0
    assert [block.step(u) for u in (1.0, -2.0, 4.0)] == [2.5, -5.0, 10.0]
    # x+ = 0.5 x + u, y = x + 0.25 u: the first output is the feed-through alone
    block = DiscreteStateSpace([[0.5]], [[1.0]], [[1.0]], [[0.25]])
    assert [block.step(1.0) for _ in range(4)] == [0.25, 1.25, 1.75, 2.0]


@pytest.mark.parametrize("separation", [3e-8, 2.1e-8])
def test_dss_near_defective_A_within_1e9(separation):
    # two real poles 0.9 and 0.9 + d coupled like a Jordan block: cond(V) ~ 2 / d (6.7e7, 9.5e7).
    # The modal recursion would err by ~cond * 4e-17 (2e-9..4e-9, above the bound), which is why
    # DiscreteStateSpace only takes the modal path below cond = 1e6 and steps these densely.
    A = np.array([[0.9, 1.0], [0.0, 0.9 + separation]])
    rng = np.random.default_rng(0)
    _compare_with_control(A, rng.normal(size=(2, 1)), rng.normal(size=(1, 2)), np.array([[0.0]]), _test_input(seed=5))


def _recursion(A, B, C, D, u, blocks=None):
    """The recursion as Python 3.11 sums it: dense rows by ``sum`` (from 0, left to right; written out so
    that 3.12's compensated ``sum`` gives the same); in modal form (``blocks`` of DiscreteStateSpace) the
    2x2 blocks first, then the real poles, each term added in turn."""
    if blocks is None:
        A, B, C = (np.asarray(M, dtype=float).tolist() for M in (A, np.ravel(B), np.ravel(C)))
        x, out = [0.0] * len(A), []
        def total(coefficients):
            s = 0.0
            for a, xi in zip(coefficients, x):
                s += a * xi
            return s
        for v in u:
            out.append(D * v + total(C))
            x = [total(row) + b * v for row, b in zip(A, B)]
        return out
    ordered = [b for b in blocks if len(b) == 8] + [b for b in blocks if len(b) == 3]
    x, out = [0.0] * sum(2 if len(b) == 8 else 1 for b in ordered), []
    for v in u:
        y, i = D * v, 0
        for b in ordered:
            if len(b) == 8:
                a11, a12, a21, a22, b1, b2, c1, c2 = b
                y += c1 * x[i] + c2 * x[i + 1]
                x[i], x[i + 1] = a11 * x[i] + a12 * x[i + 1] + b1 * v, a21 * x[i] + a22 * x[i + 1] + b2 * v
                i += 2
            else:
                a, bu, c = b
                y += c * x[i]
                x[i] = a * x[i] + bu * v
                i += 1
        out.append(y)
    return out


@pytest.mark.parametrize("modal", [True, False])
def test_dss_compiled_step_is_the_recursion_to_the_bit(modal):
    # 20 states: the modal output sum is longer than one compiled statement and continues in the next;
    # the dense rows are sums of 20 products. Both are the interpreter's recursion, bit for bit
    rng = np.random.default_rng(6)
    n = 20
    if modal:
        A = np.diag(np.linspace(-0.9, 0.95, n))
        A[:2, :2] = [[0.9, 0.2], [-0.2, 0.9]]  # one complex pair
        T = rng.normal(size=(n, n)) + 4 * np.eye(n)
        A = T @ A @ np.linalg.inv(T)
    else:  # a Jordan chain of 0.9 (defective): the dense path
        A = 0.9 * np.eye(n) + np.diag(np.full(n - 1, 0.05), 1)
    B, C = rng.normal(size=(n, 1)), rng.normal(size=(1, n))
    block = _compare_with_control(A, B, C, np.array([[0.2]]), _test_input(seed=7))
    assert (block._blocks is not None) == modal
    u = _test_input(n=500, seed=8)
    block.reset()
    assert [block.step(v) for v in u] == _recursion(A, B, C, 0.2, u, block._blocks)
    assert ("y = y + " if modal else "n0 = n0 + ") in block.step_source  # a sum continued in a second statement


def test_dss_modal_order_is_pairs_first_whatever_the_blocks_order(monkeypatch):
    # two real poles left coupled by rounding can make a 2x2 block after a real pole (seen in random
    # 16-state systems); the step still sums the 2x2 blocks first, as the recursion does
    blocks = [(0.5, 1.0, 0.3), (0.9, 0.2, -0.2, 0.9, 0.5, -0.25, -1.1, 2.0)]
    monkeypatch.setattr(DiscreteStateSpace, "_modal_blocks", staticmethod(lambda A, B, C: blocks))
    block = DiscreteStateSpace(np.eye(3), np.ones((3, 1)), np.ones((1, 3)), [[0.1]])
    u = _test_input(n=300, seed=9)
    assert [block.step(v) for v in u] == _recursion(None, None, None, 0.1, u, blocks)
    assert block.step_source.index("-1.1 * x0") < block.step_source.index("0.3 * x2")


def test_dss_compiled_step_is_the_recursion_written_out():
    block = DiscreteStateSpace([[0.5, 0.25], [0.0, 0.5]], [[1.0], [2.0]], [[-1.0, -2.0]], [[-0.5]])
    assert block._blocks is None  # a Jordan block: dense
    assert "n0 = 0.0 + 0.5 * x0 + 0.25 * x1 + 1.0 * u" in block.step_source
    assert "cx = 0.0 + -1.0 * x0 + -2.0 * x1" in block.step_source and "y = -0.5 * u + cx" in block.step_source
    # sums start from 0.0, as the builtin sum does: at rest with u = 0 the output is 0.0, not -0.0
    assert math.copysign(1.0, block.step(0.0)) == 1.0


def test_dss_pickles_and_copies_with_its_state():
    import copy
    import pickle
    rng = np.random.default_rng(10)
    A = np.diag([0.9, 0.5, -0.2]) + 0.01 * rng.normal(size=(3, 3))
    block = DiscreteStateSpace(A, rng.normal(size=(3, 1)), rng.normal(size=(1, 3)), [[0.0]])
    for v in (1.0, -0.5, 0.25):
        block.step(v)
    for make in (lambda b: pickle.loads(pickle.dumps(b)), copy.deepcopy):
        twin = make(block)
        assert twin.step_source == block.step_source
        assert [twin.step(v) for v in (0.3, 0.1)] == [block.step(v) for v in (0.3, 0.1)]
        block.step(9.0)                    # the original moves on alone: the copy has its own state
        assert twin._x != block._x


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_dss_refuses_non_finite_matrices(bad):
    with pytest.raises(ValueError, match="finite"):
        DiscreteStateSpace([[0.5]], [[bad]], [[1.0]], [[0.0]])
