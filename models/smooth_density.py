"""A smooth, non-negative Preisach density fitted to Table 2 (small-signal hysteresis).

Why. Eqs 8-9 interpolate the Everett function with a plane on each diagonal 10 V cell: zero
Preisach density next to the diagonal, hence no hysteresis at all for a motion inside one cell.
Ferroelectrics below their switching field follow the Rayleigh law instead (the irreversible
density at the diagonal is finite, so a minor loop of input amplitude a has area ~ a^3), and
three of Table 2's cells have a negative density of exactly -3 quanta (docs/physics_notes.md).
Here the density is built non-negative and smooth, and fitted to Table 2 by non-negative least
squares.

The model. The Preisach plane is the one of ``models.identify``: relays (a, b) with
-10 V <= b <= a <= 60 V, the virtual lower limit at -10 V carrying the remanence. Its mass,
in um of tip displacement (divided by the linear gain g to give volts of V_eff), is

* ``mu(a, b) >= 0`` on 0 <= b <= a <= 60 V, um/V^2: irreversible relays, a combination with
  non-negative coefficients of bilinear hat functions on a ``knot_step_V`` grid;
* ``r(a) >= 0`` on the diagonal, um/V: reversible relays (they make the linear part V);
* ``m(a) >= 0``, um/V: relays with b < 0 V (switched on at a, never switched off again since the
  input stays >= 0 V): the remanence of Table 2, f(alpha, 0) > 0.

r and m are 1-D hat combinations with non-negative coefficients. The FORC output after rising
to alpha and descending to beta is ``f = R(beta) + M(alpha) + mass of mu over
{0 <= b <= beta, b <= a <= alpha}`` (R, M the integrals of r, m).

Representation. The density is tabulated as an ``EverettTable`` on the nodes
``[-10, 0, d, 2 d, ..., 60]`` V (``d = step_V``): every cell mass is the (quadrature) integral
of the non-negative density over the cell, so every mass is >= 0 by construction, and the
existing operator, its exact inverse (the branches stay piecewise linear) and the C port use it
unchanged. The fit is made directly on these cell masses, so the table reproduces the fitted
values at Table 2's nodes exactly. Inside one diagonal d-triangle the tabulated density is a
line mass (reversible): minor loops narrower than ``d`` have no area; above ``d`` the loop area
follows the density's a^3 law to within O((d / a)^2).

Regularisation. 28 points cannot fix a few hundred coefficients: the least squares get
Tikhonov rows ``sqrt(lambda) D c`` (second differences of the coefficient fields, along a and
along b), and ``lambda`` is chosen by the discrepancy principle: the smoothest fit (largest
``lambda`` of a scan, 4 per decade) whose RMS residual is within half a quantum, q / 2 with
q = 3.10058 um, the largest error rounding to Table 2's quanta makes. (The RMS of a uniform
rounding error, q / sqrt(12) = 0.90 um, is out of reach: no non-negative density matches the three
cells of -3 quanta; the unregularised fit stops at 1.33 um.) If no ``lambda`` of the scan reaches
the target, the least-residual one is used and ``target_met`` is False.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from piezobench import defaults as D
from piezobench.errors import DesignError
from piezobench.models.exact import round_significant
from piezobench.models.preisach import EverettTable
from piezobench.models.tables import ForcData

__all__ = ["SmoothFit", "fit_smooth_density", "everett_from_masses"]

#: Table 2's quantisation step, um (every entry is an integer multiple of it).
QUANTUM_UM = 3.10058
#: Sub-samples per cell axis for the cell-mass quadrature (midpoint rule, positive weights).
_SUBSAMPLES = 4


def everett_from_masses(mass: np.ndarray) -> np.ndarray:
    """Everett values on the nodes from cell masses: ``F[k, l] = sum_{l <= q <= p < k} mass[p, q]``.

    Parameters
    ----------
    mass : ndarray, shape (m - 1, m - 1)
        Lower-triangular cell masses (the diagonal entries are the diagonal triangles).

    Returns
    -------
    ndarray, shape (m, m)
        Lower-triangular Everett values, zero on the diagonal.
    """
    low = np.tril(mass)
    row_tail = np.cumsum(low[:, ::-1], axis=1)[:, ::-1]      # row_tail[p, l] = sum_{q >= l} mass[p, q]
    row_tail = np.tril(row_tail)
    n = mass.shape[0]
    values = np.zeros((n + 1, n + 1))
    values[1:, :n] = np.cumsum(row_tail, axis=0)             # sum over p < k of row_tail[p, l], p >= l
    return np.tril(values, -1)


def _hat(x: np.ndarray, centre: float, width: float) -> np.ndarray:
    return np.clip(1.0 - np.abs(x - centre) / width, 0.0, None)


@dataclass(frozen=True)
class SmoothFit:
    """Result of :func:`fit_smooth_density`.

    Attributes
    ----------
    everett : EverettTable
        The operator V -> V_eff, volts (cell masses >= 0).
    mass_um : ndarray
        Cell masses in um of tip displacement, lower triangle (all >= 0).
    residual_um : ndarray, shape (n_points,)
        Fitted minus measured Table 2 values at its points, um (row by row, as ``ForcData.points``).
    regularisation : float
        The chosen ``lambda`` (um^2 per squared coefficient difference).
    target_rms_um : float
        The discrepancy target q / 2, um.
    target_met : bool
        Whether the RMS residual is within the target.
    """

    everett: EverettTable
    mass_um: np.ndarray
    residual_um: np.ndarray
    regularisation: float
    target_rms_um: float
    target_met: bool

    @property
    def rms_error_um(self) -> float:
        return float(np.sqrt(np.mean(self.residual_um ** 2)))

    @property
    def max_error_um(self) -> float:
        return float(np.max(np.abs(self.residual_um)))


def _second_differences(n: int) -> np.ndarray:
    """(n - 2, n) matrix of second differences."""
    Dm = np.zeros((max(n - 2, 0), n))
    for i in range(n - 2):
        Dm[i, i:i + 3] = (1.0, -2.0, 1.0)
    return Dm


def _basis(top_V: float, lower_V: float, step_V: float, knot_step_V: float):
    """Cell masses of every basis function on the table's cells, and the smoothing operator.

    Returns ``(B, Dreg, n, edges, (rows_p, rows_q))``: B (um per unit coefficient) has one column
    per coefficient and one row per lower-triangular cell ``(rows_p[i], rows_q[i])`` of the n x n
    cells; Dreg holds the second-difference rows of each coefficient field; ``edges`` are the
    n + 1 nodes, V.
    """
    n_in = int(round(top_V / step_V))
    n = n_in + 1                                     # cell 0 is [lower, 0]
    edges = np.concatenate(([lower_V], np.arange(n_in + 1) * step_V))
    knots = np.arange(int(round(top_V / knot_step_V)) + 1) * knot_step_V
    k = knots.size
    s = (np.arange(_SUBSAMPLES) + 0.5) / _SUBSAMPLES
    rows_p, rows_q = np.tril_indices(n)
    cell_index = {(p, q): i for i, (p, q) in enumerate(zip(rows_p, rows_q))}
    n_rows = rows_p.size

    columns = []
    # reversible line density r(a): mass of the diagonal triangle of interior cell p is int r over the cell
    for c in knots:
        col = np.zeros(n_rows)
        for p in range(1, n):
            a = edges[p] + s * step_V
            col[cell_index[(p, p)]] = _hat(a, c, knot_step_V).mean() * step_V
        columns.append(col)
    # remanence line density m(a): cells (p, 0), p >= 1
    for c in knots:
        col = np.zeros(n_rows)
        for p in range(1, n):
            a = edges[p] + s * step_V
            col[cell_index[(p, 0)]] = _hat(a, c, knot_step_V).mean() * step_V
        columns.append(col)
    # irreversible density mu(a, b): bilinear hats at knots (a_i, b_j), b_j <= a_i, on interior cells
    A, Bq = np.meshgrid(s, s, indexing="ij")
    in_triangle = Bq <= A                            # sub-samples of a diagonal cell below its diagonal
    pairs = [(i, j) for i in range(k) for j in range(i + 1)]
    for i, j in pairs:
        col = np.zeros(n_rows)
        ca, cb = knots[i], knots[j]
        p_lo = max(1, int(np.floor((ca - knot_step_V) / step_V)) + 1)
        p_hi = min(n - 1, int(np.ceil((ca + knot_step_V) / step_V)) + 1)
        q_lo = max(1, int(np.floor((cb - knot_step_V) / step_V)) + 1)
        q_hi = min(n - 1, int(np.ceil((cb + knot_step_V) / step_V)) + 1)
        for p in range(p_lo, p_hi + 1):
            a = edges[p] + A * step_V
            ha = _hat(a, ca, knot_step_V)
            for q in range(q_lo, min(p, q_hi) + 1):
                b = edges[q] + Bq * step_V
                w = ha * _hat(b, cb, knot_step_V)
                if p == q:
                    col[cell_index[(p, q)]] = w[in_triangle].sum() / A.size * step_V ** 2
                else:
                    col[cell_index[(p, q)]] = w.mean() * step_V ** 2
        columns.append(col)
    B = np.column_stack(columns)

    # smoothing: second differences of r, of m, and of mu along a (fixed b) and along b (fixed a)
    n_coef = B.shape[1]
    reg = []
    D1 = _second_differences(k)
    for offset in (0, k):
        block = np.zeros((D1.shape[0], n_coef))
        block[:, offset:offset + k] = D1
        reg.append(block)
    index = {pair: 2 * k + t for t, pair in enumerate(pairs)}
    for j in range(k):
        line = [index[(i, j)] for i in range(j, k)]
        for t in range(len(line) - 2):
            row = np.zeros(n_coef)
            row[line[t:t + 3]] = (1.0, -2.0, 1.0)
            reg.append(row[None, :])
    for i in range(k):
        line = [index[(i, j)] for j in range(i + 1)]
        for t in range(len(line) - 2):
            row = np.zeros(n_coef)
            row[line[t:t + 3]] = (1.0, -2.0, 1.0)
            reg.append(row[None, :])
    return B, np.vstack(reg), n, edges, (rows_p, rows_q)


def fit_smooth_density(forc: ForcData, gain_m_per_V: float, step_V: float = D.SMOOTH_STEP_V,
                       knot_step_V: float = D.SMOOTH_KNOT_STEP_V) -> SmoothFit:
    """Fit the smooth non-negative density to FORC data (module docstring).

    Parameters
    ----------
    forc : ForcData
        Tip displacements f(alpha, beta), um, on a uniform grid from 0 V whose step is a
        multiple of ``knot_step_V`` and of ``step_V``.
    gain_m_per_V : float
        Linear static tip gain g, m per volt of V_eff (turns um into volts of V_eff).
    step_V : float
        Node spacing of the tabulated Everett function, V.
    knot_step_V : float
        Knot spacing of the hat functions that carry the density, V.

    Returns
    -------
    SmoothFit
        Cached per process for equal data and settings (the fit takes a fraction of a second).
    """
    alpha, beta, y = forc.points()
    grid = np.diff(forc.alpha_V)
    if forc.alpha_V[0] != 0.0 or not np.allclose(grid, grid[0]):
        raise DesignError(f"a FORC grid {forc.alpha_V.tolist()} V",
                          "a uniform grid starting at 0 V (the smooth Preisach density is fitted on it)")
    return _fit(float(forc.alpha_V[-1]), float(grid[0]), tuple(alpha), tuple(beta), tuple(y),
                float(gain_m_per_V), float(step_V), float(knot_step_V))


@lru_cache(maxsize=8)
def _fit(top_V, grid_step_V, alpha, beta, y, gain, step_V, knot_step_V) -> SmoothFit:
    from scipy.optimize import nnls  # only a fit needs scipy: a run from cached designs never imports it
    y = np.array(y)
    B, Dreg, n, edges, (rows_p, rows_q) = _basis(top_V, -grid_step_V, step_V, knot_step_V)
    # f(alpha, beta) = g (F(alpha, lower) - F(alpha, beta)): the masses of the cells (p, q) with a
    # below alpha (p < node(alpha)) and b below beta (q < node(beta)): the remanence column q = 0 and
    # the diagonal triangles below beta (reversible and irreversible) included
    def node(v):
        return int(round(v / step_V)) + 1
    masks = [(rows_p < node(a)) & (rows_q < node(b)) for a, b in zip(alpha, beta)]
    X = np.array([B[mask].sum(axis=0) for mask in masks])
    target = QUANTUM_UM / 2.0
    best = None
    for lam in np.logspace(4, -4, 33):                # smoothest first: the first within target wins
        coef, _ = nnls(np.vstack([X, np.sqrt(lam) * Dreg]), np.concatenate([y, np.zeros(Dreg.shape[0])]),
                       maxiter=50 * X.shape[1])
        res = X @ coef - y
        rms = float(np.sqrt(np.mean(res ** 2)))
        if rms <= target or best is None or rms < best[0]:
            best = (rms, lam, coef)
        if rms <= target:
            break
    rms, lam, coef = best
    # the same bits on every BLAS kernel (models.exact): NNLS's round-off (~1e-13) below the rounding's
    # quantum, and a coefficient left at round-off level by its active set taken as zero
    coef = round_significant(np.where(coef > 1e-9 * coef.max(), coef, 0.0))
    cells_um = round_significant(B @ coef)
    res = np.array([cells_um[mask].sum() for mask in masks]) - y  # of the rounded density the table holds
    mass_um = np.zeros((n, n))
    mass_um[rows_p, rows_q] = cells_um
    values_V = everett_from_masses(mass_um) * 1e-6 / gain
    table = EverettTable(edges, values_V, 0.0, top_V)
    return SmoothFit(table, mass_um, res, float(lam), float(target), bool(rms <= target))
