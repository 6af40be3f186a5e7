"""Linear algebra whose result does not depend on the CPU, the BLAS kernel or the thread count.

The FE matrices of the beam are stiff: its highest axial mode lies near 650 kHz, its first bending
mode at 150 Hz, so ``lambda_max / lambda_1 ~ 2e7``. LAPACK's symmetric eigensolvers and solvers are
backward stable, which bounds their error by ``eps * lambda_max``: the first bending frequency and
the static gain come out with ~1e-10 relative round-off that differs between OpenBLAS kernels
(``OPENBLAS_CORETYPE``) and thread counts, and the sensor's 0.1 um quantisation turns that into
visible differences of a closed-loop run (docs/design_notes.md, "Same numbers on every machine").

Here the few quantities the plant is made of are computed in decimal floating point
(:mod:`decimal`, ``PRECISION_DIGITS`` significant digits, exactly specified arithmetic that every
machine performs alike) from the float64 matrices taken exactly:

* :func:`solve`: ``A x = b`` by Gaussian elimination with partial pivoting;
* :func:`refine_eigenpair`: an eigenpair of ``K phi = lambda M phi`` by inverse iteration with a
  fixed shift (LAPACK's eigenvalue: ~1e-10 relative, well inside the gap to the next mode), until it
  no longer moves at ``CONVERGED_DIGITS``, then mass-normalised.

The results are rounded once to float64 (correctly, by :class:`decimal.Decimal`): they are the
float64 values nearest to the exact eigenpairs and solutions of the matrices given, to ~1e-30
relative, so they are the same bits wherever they are computed. Cost: a few ms per mode for the
48-DOF beam of the paper (band matrices: the elimination runs in the band).

Where a result comes out of a least-squares fit or a design tool instead (the smooth Preisach density,
the controllers), :func:`round_significant` rounds it to ``piezobench.defaults.CANONICAL_BITS``
significant bits: round-off far below the quantum then gives the same bits.
"""

from __future__ import annotations

import decimal
from decimal import Decimal

import numpy as np

from piezobench import defaults as D
from piezobench.errors import PiezobenchError

__all__ = ["PRECISION_DIGITS", "CONVERGED_DIGITS", "ExactArithmeticError", "solve", "refine_eigenpair",
           "round_significant"]

#: Significant decimal digits of the arithmetic (float64 has ~16).
PRECISION_DIGITS = 50
#: Inverse iteration stops when the normalised vector changes by less than 10**-CONVERGED_DIGITS.
CONVERGED_DIGITS = 36
#: Most inverse iterations of one eigenpair (each gains ~log10(gap / shift error) ~ 9 digits here).
MAX_ITERATIONS = 40

_CONTEXT = decimal.Context(prec=PRECISION_DIGITS, rounding=decimal.ROUND_HALF_EVEN,
                           traps=[decimal.InvalidOperation, decimal.DivisionByZero, decimal.Overflow])


class ExactArithmeticError(PiezobenchError, ArithmeticError):
    """A singular system, or an eigenpair that did not converge (two modes at the same frequency)."""


def _matrix(A: np.ndarray) -> list[list[Decimal]]:
    return [[Decimal(float(v)) for v in row] for row in np.asarray(A, dtype=float)]


def _vector(v: np.ndarray) -> list[Decimal]:
    return [Decimal(float(x)) for x in np.asarray(v, dtype=float).ravel()]


def _bandwidth(*matrices: np.ndarray) -> int:
    rows, cols = np.nonzero(np.any([np.asarray(m) != 0 for m in matrices], axis=0))
    return int(np.max(np.abs(rows - cols))) if rows.size else 0


class _BandLU:
    """LU factors (partial pivoting) of a band matrix given as decimal rows, half-bandwidth ``bw``."""

    def __init__(self, A: list[list[Decimal]], bw: int):
        n = len(A)
        U = [row[:] for row in A]
        self.n, self.bw, self.U, self.steps = n, bw, U, []
        zero = Decimal(0)
        for k in range(n):
            last = min(n, k + bw + 1)
            p = max(range(k, last), key=lambda i: abs(U[i][k]))
            if U[p][k] == zero:
                raise ExactArithmeticError(f"singular matrix (no pivot in column {k})")
            if p != k:
                U[k], U[p] = U[p], U[k]
            pivot, row_k, right = U[k][k], U[k], min(n, k + 2 * bw + 1)
            factors = []
            for i in range(k + 1, last):
                if U[i][k] != zero:
                    f = U[i][k] / pivot
                    row_i = U[i]
                    for j in range(k, right):
                        if row_k[j] != zero:
                            row_i[j] -= f * row_k[j]
                    factors.append((i, f))
            self.steps.append((p, factors))

    def solve(self, b: list[Decimal]) -> list[Decimal]:
        x = b[:]
        for k, (p, factors) in enumerate(self.steps):
            if p != k:
                x[k], x[p] = x[p], x[k]
            for i, f in factors:
                x[i] -= f * x[k]
        U, n, width = self.U, self.n, 2 * self.bw + 1
        for k in range(n - 1, -1, -1):
            row = U[k]
            s = x[k]
            for j in range(k + 1, min(n, k + width)):
                s -= row[j] * x[j]
            x[k] = s / row[k]
        return x


def _matvec(A: list[list[Decimal]], x: list[Decimal], bw: int) -> list[Decimal]:
    n = len(x)
    return [sum((A[i][j] * x[j] for j in range(max(0, i - bw), min(n, i + bw + 1))), Decimal(0)) for i in range(n)]


def _dot(a: list[Decimal], b: list[Decimal]) -> Decimal:
    return sum((x * y for x, y in zip(a, b)), Decimal(0))


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A x = b`` in decimal arithmetic, rounded once to float64.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Non-singular (band structure used when present).
    b : ndarray, shape (n,)

    Returns
    -------
    ndarray, shape (n,)
        The float64 nearest to each entry of the exact solution (to ~1e-40 relative).
    """
    with decimal.localcontext(_CONTEXT):
        x = _BandLU(_matrix(A), _bandwidth(A)).solve(_vector(b))
        return np.array([float(v) for v in x])


def refine_eigenpair(K: np.ndarray, M: np.ndarray, lam: float, phi: np.ndarray) -> tuple[float, np.ndarray]:
    """One eigenpair of ``K phi = lambda M phi`` (symmetric, M positive definite) to float64 exactness.

    Parameters
    ----------
    K, M : ndarray, shape (n, n)
        Stiffness and mass matrices.
    lam : float
        Approximate eigenvalue (LAPACK's); it must be nearer to the wanted eigenvalue than to any other.
    phi : ndarray, shape (n,)
        Approximate eigenvector, the start of the iteration.

    Returns
    -------
    lam : float
        The eigenvalue, ``phi^T K phi`` of the converged mass-normalised vector, rounded to float64.
    phi : ndarray, shape (n,)
        The eigenvector, ``phi^T M phi = 1``, with the sign of the start vector's largest entry; entries
        below ``10**-CONVERGED_DIGITS`` of the largest are zero.

    Raises
    ------
    ExactArithmeticError
        If the iteration does not converge in ``MAX_ITERATIONS`` (two eigenvalues closer than the
        start's error) or the shifted matrix is exactly singular.
    """
    bw = _bandwidth(K, M)
    with decimal.localcontext(_CONTEXT):
        Kd, Md, sigma = _matrix(K), _matrix(M), Decimal(float(lam))
        shifted = [[k - sigma * m for k, m in zip(rk, rm)] for rk, rm in zip(Kd, Md)]
        lu = _BandLU(shifted, bw)
        x = _vector(phi)
        anchor = int(np.argmax(np.abs(phi)))
        tol = Decimal(10) ** -CONVERGED_DIGITS
        for _ in range(MAX_ITERATIONS):
            z = lu.solve(_matvec(Md, x, bw))
            norm = _dot(z, _matvec(Md, z, bw)).sqrt()
            if z[anchor] * x[anchor] < 0:  # keep the start's sign
                norm = -norm
            new = [v / norm for v in z]
            change = max(abs(a - b) for a, b in zip(new, x))
            x = new
            if change < tol:
                break
        else:
            raise ExactArithmeticError(f"the eigenpair near lambda = {lam!r} did not converge: "
                                       "another eigenvalue is as close to the shift")
        lam_exact = _dot(x, _matvec(Kd, x, bw))
        # entries below the convergence resolution are undetermined (they depend on the start): exact
        # zeros of the true vector, as the axial entries of a symmetric bimorph's bending modes are
        floor = tol * max(abs(v) for v in x)
        return float(lam_exact), np.array([float(v) if abs(v) > floor else 0.0 for v in x])


def round_significant(x, bits: int = D.CANONICAL_BITS) -> np.ndarray:
    """``x`` rounded to ``bits`` significant bits (round half to even); zeros and non-finite values kept.

    Parameters
    ----------
    x : array_like of float
    bits : int
        Significant bits kept, 1-53.

    Returns
    -------
    ndarray of float, the shape of ``x``
    """
    x = np.asarray(x, dtype=float)
    mantissa, exponent = np.frexp(x)
    scale = float(2 ** bits)
    return np.where(np.isfinite(x), np.ldexp(np.round(mantissa * scale) / scale, exponent), x)
