"""Tests of testbench.canonical: one rounded realisation per controller, whatever realisation came in."""

import numpy as np
import pytest

from piezobench.testbench.blocks import DiscreteStateSpace
from piezobench.testbench.canonical import canonical_ss
from piezobench.testbench.discretise import tustin_ss, tustin_zpk

FS = 20000.0


def response(A, B, C, D, f_hz):
    z = np.exp(2j * np.pi * np.asarray(f_hz) / FS)
    n = A.shape[0]
    return np.array([(C @ np.linalg.solve(zk * np.eye(n) - A, B))[0, 0] + D[0, 0] for zk in z])


@pytest.fixture
def controller():
    """A 5th-order discrete controller with a slow real pole, a resonant pair and a fast pair (Tustin)."""
    s = 2 * np.pi
    zeros = [-s * 30, -s * 200 + 1j * s * 900, -s * 200 - 1j * s * 900]
    poles = [-s * 0.05, -s * 15 + 1j * s * 150, -s * 15 - 1j * s * 150, -s * 3000 + 1j * s * 2000,
             -s * 3000 - 1j * s * 2000]
    K = tustin_zpk(zeros, poles, 4.0e5, 1 / FS)
    return tuple(np.asarray(m, dtype=float) for m in (K.A, K.B, K.C, K.D))


def test_same_transfer_function_to_the_rounding(controller):
    A, B, C, D = controller
    f = np.logspace(-2, np.log10(9000), 80)
    z = np.exp(2j * np.pi * f / FS)
    moved = np.abs(response(*canonical_ss(A, B, C, D), f) - response(A, B, C, D, f))
    # first-order bound of the rounding: each real and imaginary part of a pole and each b, c rounded by at
    # most 2^-29 relative, so |dp| <= 2^-28.5 |p| and |dr| <= 2^-28 |r| for K = D + sum r / (z - p)
    lam, V = np.linalg.eig(A)
    r = (C @ V).ravel() * (np.linalg.inv(V) @ B).ravel()
    terms = np.abs(r)[None, :] / np.abs(z[:, None] - lam[None, :])
    bound = 2.0**-28 * (terms * (1 + np.abs(lam)[None, :] / np.abs(z[:, None] - lam[None, :]))).sum(axis=1)
    bound += 2.0**-29 * abs(D[0, 0])
    assert np.all(moved <= 2 * bound)  # 2: slack for the second-order terms
    assert moved.max() > 0  # the rounding did something


def test_any_realisation_gives_the_same_bits(controller):
    A, B, C, D = controller
    rng = np.random.default_rng(7)
    reference = canonical_ss(A, B, C, D)
    for _ in range(5):
        T = np.eye(5) + 0.3 * rng.normal(size=(5, 5))  # well conditioned: round-off ~1e-15 of the entries
        Ti = np.linalg.inv(T)
        other = canonical_ss(Ti @ A @ T, Ti @ B, C @ T, D)
        for a, b in zip(reference, other):
            assert np.array_equal(a, b)


def test_form_is_block_diagonal_pairs_first(controller):
    A, B, C, D = canonical_ss(*controller)
    # two complex pairs (fast first), then the real pole
    assert A[0, 1] > 0 and A[0, 1] == -A[1, 0] and A[0, 0] == A[1, 1]
    assert A[2, 3] > 0 and A[2, 3] < A[0, 1]
    assert B[1, 0] == 0 and B[3, 0] == 0
    off = A.copy()
    for k, size in ((0, 2), (2, 2), (4, 1)):
        off[k:k + size, k:k + size] = 0
    assert not off.any()
    assert abs(B[4, 0]) == abs(C[0, 4])  # a real pole's residue split evenly


def test_block_runs_the_canonical_coefficients_as_they_are(controller, monkeypatch):
    A, B, C, D = canonical_ss(*controller)
    monkeypatch.setattr(np.linalg, "eig", lambda *a: pytest.fail("a canonical realisation is not transformed"))
    block = DiscreteStateSpace(A, B, C, D)
    assert repr(float(A[0, 1])) in block.step_source and repr(float(C[0, 4])) in block.step_source


def test_repeated_poles_keep_their_realisation_rounded():
    # a double lead: the eigenvectors are nearly parallel, the modal form would be ill conditioned
    w = 2 * np.pi * 500
    K = tustin_zpk([-w / 3, -w / 3], [-3 * w, -3 * w], 1.0, 1 / FS)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (K.A, K.B, K.C, K.D))
    Ac, Bc, Cc, Dc = canonical_ss(A, B, C, D)
    np.testing.assert_allclose(Ac, A, rtol=4e-9, atol=0)
    assert Ac[1, 0] != 0 or Ac[0, 1] != 0  # not diagonalised


def test_tustin_from_roots_equals_tustin_from_polynomials():
    s = 2 * np.pi
    zeros, poles = [-s * 40.0], [-s * 5.0, -s * 900.0]
    num, den = 7.0 * np.poly(zeros), np.poly(poles)
    a = tustin_zpk(zeros, poles, 7.0, 1 / FS, prewarp_hz=300.0)
    b = tustin_ss(num, den, 1 / FS, prewarp_hz=300.0)
    f = np.logspace(-1, 3.9, 30)
    ra = response(*(np.asarray(m, float) for m in (a.A, a.B, a.C, a.D)), f)
    rb = response(*(np.asarray(m, float) for m in (b.A, b.B, b.C, b.D)), f)
    np.testing.assert_allclose(ra, rb, rtol=1e-12)
