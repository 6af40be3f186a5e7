"""Tests of models.exact: decimal linear algebra whose float64 results do not depend on the start or the BLAS."""

import math

import numpy as np
import pytest
import scipy.linalg

from piezobench.models import exact
from piezobench.models.bimorph import BimorphFE
from piezobench.models.tables import load_bimorph


def second_difference(n):
    """tridiag(-1, 2, -1): eigenvalues 2 - 2 cos(k pi / (n + 1)), eigenvectors sin(j k pi / (n + 1))."""
    return 2 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1)


def test_solve_is_exact_on_a_system_with_a_representable_solution():
    A = second_difference(9)
    x = np.arange(1.0, 10.0) / 8  # dyadic: A x is computed exactly in float64
    assert np.array_equal(exact.solve(A, A @ x), x)


def test_solve_agrees_with_lapack_on_a_well_conditioned_system():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(12, 12)) + 12 * np.eye(12)  # dense, cond ~ 2: LAPACK within a few ulps
    b = rng.normal(size=12)
    np.testing.assert_allclose(exact.solve(A, b), np.linalg.solve(A, b), rtol=1e-13)


def test_singular_matrix_is_a_clear_error():
    with pytest.raises(exact.ExactArithmeticError, match="singular"):
        exact.solve(np.zeros((3, 3)), np.ones(3))


def test_eigenpair_matches_the_closed_form():
    n = 10
    K, M = second_difference(n), np.eye(n)
    lam, phi = scipy.linalg.eigh(K, M)
    for k in (0, 4, 9):
        value, vector = exact.refine_eigenpair(K, M, lam[k], phi[:, k])
        # the closed form in float64 carries its own ~1 ulp (cos): 4 ulps of the value
        assert value == pytest.approx(2 - 2 * math.cos((k + 1) * math.pi / (n + 1)), rel=4 * 2.2e-16)
        shape = np.sin(np.arange(1, n + 1) * (k + 1) * math.pi / (n + 1))
        shape *= np.sign(shape[np.argmax(np.abs(phi[:, k]))] * phi[np.argmax(np.abs(phi[:, k])), k])
        np.testing.assert_allclose(vector, shape / np.linalg.norm(shape), atol=1e-15)


@pytest.fixture(scope="module")
def beam():
    return BimorphFE(load_bimorph())


def test_the_stiff_beam_modes_do_not_depend_on_the_start(beam):
    # LAPACK's first bending mode is ~1e-10 off (lambda_max / lambda_1 ~ 2e7); starts moved by far more
    # than any kernel's round-off (1e-7 of the vector, 1e-9 of the value) converge to the same bits
    lam, phi = scipy.linalg.eigh(beam.K, beam.M, subset_by_index=[0, 5])
    rng = np.random.default_rng(1)
    for k in range(3):
        first = exact.refine_eigenpair(beam.K, beam.M, lam[k], phi[:, k])
        start = phi[:, k] * (1 + 1e-7 * rng.normal(size=phi.shape[0]))
        again = exact.refine_eigenpair(beam.K, beam.M, lam[k] * (1 + 1e-9), start)
        assert first[0] == again[0] and np.array_equal(first[1], again[1])
        assert first[0] == pytest.approx(lam[k], rel=1e-8)  # LAPACK was right to its ~1e-10


def test_refined_modes_are_mass_normalised_and_solve_the_pencil(beam):
    omega, phi = beam.eigen(4)
    assert np.allclose(phi.T @ beam.M @ phi, np.eye(4), atol=1e-12)
    residual = beam.K @ phi - beam.M @ phi * omega**2
    # the residual of the float64-rounded pair is round-off of K phi (entries up to 1e9 N/m)
    assert np.abs(residual).max() < 1e-6 * np.abs(beam.K).max()


def test_static_gain_matches_lapack_to_its_round_off(beam):
    lapack = np.linalg.solve(beam.K, beam.load_per_volt)[beam.tip_dof]
    assert beam.static_tip_per_volt() == pytest.approx(lapack, rel=1e-9)


@pytest.mark.parametrize("value, bits, expected", [
    (1.0 + 2.0**-30, 28, 1.0),                   # below half a quantum: down
    (1.0 + 3 * 2.0**-29, 28, 1.0 + 2.0**-27),    # above: up
    (1.0 + 2.0**-29, 28, 1.0),                   # a tie: to the even mantissa
    (-3.0 * (1 + 2.0**-40), 28, -3.0),
    (0.0, 28, 0.0),
    (math.inf, 28, math.inf),
])
def test_round_significant(value, bits, expected):
    assert float(exact.round_significant(value, bits)) == expected
