"""Identification of the polarization term from first-order-reversal data (paper Eqs 22-23).

Quasi-statically the FE model gives ``K Q = c_F (V + 0.5 h_p alphaP(V))`` (Eqs 22-23), so
the tip displacement is ``y = g V_eff`` with ``g`` the static tip gain per volt and
``V_eff = V + 0.5 h_p alphaP(V)`` the effective voltage. Each measured point of Table 2
therefore gives one value of ``V_eff = y / g``, and the Everett function of the operator
``V -> V_eff`` follows from the first-order-reversal curves f(alpha, beta) (Mayergoyz):

    F(alpha, beta) = (f(alpha, alpha) - f(alpha, beta)) / g        for 0 <= beta <= alpha.

The Everett table is in volts of effective voltage and includes the linear term V, so
the polarization term is ``V_eff - V``.

Remanence. f(alpha, 0) > 0 (62 um after 60 V), which relays confined to
0 <= beta <= alpha cannot produce from an "all off" start at 0 V. The table therefore gets
a virtual lower limit one grid step (the first one, for a non-uniform grid) below the
grid's lowest voltage v0: F(alpha, lower) = f(alpha, alpha) / g carries the first
ascending branch, and the initial memory is "came up from the lower limit to v0". The
input never goes below v0 (the amplifier's range), so only the line beta = lower of that
extra row is ever evaluated. With this, every grid point is reproduced exactly (the
paper's claim; a test), on any grid: uniform or not, unipolar (Table 2: 0-60 V) or
bipolar (e.g. -30..30 V, where f(v0, v0) < 0 is the starting output).

Quantisation. Measured tables are often printed on a quantised scale (Table 2: every
entry a multiple of 3.10058 um). :func:`detect_quantum_um` finds that step when there is
one (None otherwise); the report uses half of it as the threshold below which a negative
cell mass is read as rounding, not physics.

Negative density. Three 10 V cells next to the diagonal have a negative Preisach mass
(about -9.3 um each): measured data are not a perfect Preisach set. By default they are
kept ("keep"): exact reproduction of all 28 points is worth more than a positive density,
and the hysteresis canceller only needs monotone branches, which ``branches_monotone``
checks (they are). ``negative_density="clip"`` sets negative cell masses to zero and
rebuilds F, trading grid exactness for a positive density.

Gain reading. ``gain_reading="fe"`` uses the literal FE gain (3.69 um/V): then about 74 %
of the 60 V output is the "polarization" term, which is what the paper's method gives.
``gain_reading="measured"`` first calibrates the linear gain to the measured secant
f(60, 60) / 60 V (14.26 um/V; physically, an effective e31 scaled by g / g_FE) so that the
Preisach term holds only the loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from piezobench import defaults as D
from piezobench.models.preisach import EverettTable, PreisachOperator
from piezobench.models.tables import ForcData

__all__ = ["GAIN_READINGS", "Identification", "everett_from_forc", "forc_response", "identify",
           "linear_gain_m_per_V", "subgrid", "holdout_subgrid", "perturbed", "branches_monotone",
           "detect_quantum_um"]

GAIN_READINGS = ("fe", "measured")


def linear_gain_m_per_V(forc: ForcData, fe_gain_m_per_V: float, gain_reading: str) -> float:
    """The linear tip gain g (m per volt of V_eff) for a gain reading (see module docstring)."""
    if gain_reading == "fe":
        return float(fe_gain_m_per_V)
    if gain_reading == "measured":  # the secant of the first ascending branch over the grid
        rise_um = forc.displacement_um[-1, -1] - forc.displacement_um[0, 0]
        return float(rise_um * 1e-6 / (forc.alpha_V[-1] - forc.alpha_V[0]))
    raise ValueError(f"gain_reading must be one of {GAIN_READINGS}, got {gain_reading!r}")


def _everett_from_masses(mass: np.ndarray) -> np.ndarray:
    """Everett values on the nodes from cell masses: F(n_k, n_l) = mass of {n_l <= b <= a <= n_k}."""
    m = mass.shape[0] + 1
    values = np.zeros((m, m))
    for k in range(m):
        for ell in range(k):
            values[k, ell] = sum(mass[p, q] for p in range(ell, k) for q in range(ell, p + 1))
    return values


def everett_from_forc(forc: ForcData, gain_m_per_V: float, negative_density: str = D.NEGATIVE_DENSITY) -> EverettTable:
    """Everett table of the operator V -> V_eff (volts) from FORC data, Eqs 22-23.

    Any grid works: uniform or not, any range, unipolar or bipolar (the first ascending branch starts
    at the grid's lowest voltage, where the operator starts).

    Parameters
    ----------
    forc : ForcData
        Tip displacements f(alpha, beta) in um after rising from ``alpha_V[0]`` to alpha and descending
        to beta.
    gain_m_per_V : float
        Linear static tip gain g, m per volt of V_eff.
    negative_density : {"keep", "clip"}
        What to do with cells of negative Preisach mass (module docstring).
    """
    a = np.asarray(forc.alpha_V, dtype=float)
    if not np.array_equal(forc.beta_V, a):
        raise ValueError("FORC grid: alpha and beta grids must be equal")
    if a.size < 2 or np.any(np.diff(a) <= 0):
        raise ValueError("FORC grid must hold at least 2 strictly ascending voltages")
    n = a.size
    f_veff = forc.displacement_um * 1e-6 / gain_m_per_V        # V_eff at each point, volts
    nodes = np.concatenate(([a[0] - (a[1] - a[0])], a))        # virtual lower limit: one first step below
    values = np.zeros((n + 1, n + 1))
    for i in range(n):
        values[i + 1, 0] = f_veff[i, i]                         # first ascending branch
        for j in range(i + 1):
            values[i + 1, j + 1] = f_veff[i, i] - f_veff[i, j]
    table = EverettTable(nodes, values, float(a[0]), float(a[-1]))
    if negative_density == "keep":
        return table
    if negative_density == "clip":
        return replace(table, values_V=_everett_from_masses(np.clip(table.cell_masses(), 0.0, None)))
    raise ValueError(f"negative_density must be 'keep' or 'clip', got {negative_density!r}")


def forc_response(table: EverettTable, alpha_V: float, beta_V: float) -> float:
    """Quasi-static V_eff after rising from the initial state to alpha, then descending to beta."""
    op = PreisachOperator(table)
    op.step(alpha_V)
    return op.step(beta_V)


def branches_monotone(table: EverettTable) -> bool:
    """True when every ascending branch rises and every descending branch falls.

    F increasing in alpha and decreasing in beta on the nodes implies it everywhere, since
    the interpolation is linear along each grid line (Eqs 8-9). This is what makes the
    canceller's inverse unique.
    """
    v = table.values_V
    m = v.shape[0]
    rises = all(v[i + 1, j] >= v[i, j] for j in range(m) for i in range(j, m - 1))
    falls = all(v[i, j + 1] <= v[i, j] for i in range(m) for j in range(i))
    return rises and falls


def subgrid(forc: ForcData, step_V: float) -> ForcData:
    """The FORC points on a coarser grid (every ``step_V`` volts), e.g. for a hold-out test."""
    keep = np.isclose(np.mod(forc.alpha_V, step_V), 0.0) | np.isclose(np.mod(forc.alpha_V, step_V), step_V)
    idx = np.flatnonzero(keep)
    return replace(forc, alpha_V=forc.alpha_V[idx], beta_V=forc.beta_V[idx],
                   displacement_um=forc.displacement_um[np.ix_(idx, idx)])


def holdout_subgrid(forc: ForcData) -> ForcData:
    """Every other grid line of the FORC data, the first and the last kept (Table 2: the 20 V sub-grid).

    With an odd number of lines (Table 2: 7) this is the lines 0, 2, 4, ...; with an even number the
    last line is kept as well so that the identified range stays the whole grid.
    """
    n = forc.alpha_V.size
    idx = np.unique(np.concatenate((np.arange(0, n, 2), [n - 1])))
    return replace(forc, alpha_V=forc.alpha_V[idx], beta_V=forc.beta_V[idx],
                   displacement_um=forc.displacement_um[np.ix_(idx, idx)])


def detect_quantum_um(values_um, max_levels: int = 20000) -> float | None:
    """The quantisation step of measured data, if every value is an integer multiple of one.

    Candidates are the smallest positive difference between distinct values divided by 1..10; a
    candidate q is refined by least squares (q = sum(n v) / sum(n^2), n = round(v / q)) and accepted
    when every value lies within 1 % of q (plus 2e-5 relative: printed digits) of a multiple of it.
    A step finer than ``range / max_levels`` is not reported: any set of printed numbers is a
    multiple of its last digit.

    Parameters
    ----------
    values_um : array_like
        Measured values (um); NaN entries are ignored.
    max_levels : int
        Most quantisation levels across the range for a step to count as one.

    Returns
    -------
    float or None
        The step, um (Table 2: 3.10058), or None when the data are not quantised.
    """
    v = np.asarray(values_um, dtype=float)
    v = v[np.isfinite(v)]
    distinct = np.unique(np.abs(v))
    spread = float(np.ptp(v)) if v.size else 0.0
    if distinct.size < 3 or spread == 0.0:
        return None
    gaps = np.diff(np.unique(np.concatenate(([0.0], v))))
    smallest = float(np.min(gaps[gaps > 1e-9 * spread]))
    for k in range(1, 11):
        q = smallest / k
        if q < spread / max_levels:
            break
        for _ in range(2):
            n = np.round(v / q)
            if not np.any(n):
                break
            q = float(np.sum(n * v) / np.sum(n * n))
        tolerance_um = 0.01 * q + 2e-5 * np.abs(v)
        if np.all(np.abs(v - np.round(v / q) * q) <= tolerance_um):
            return q
    return None


def perturbed(forc: ForcData, sigma_um: float, seed: int) -> ForcData:
    """FORC data with seeded Gaussian measurement error (um) on every point except f(0, 0) = 0."""
    rng = np.random.default_rng(seed)
    d = forc.displacement_um.copy()
    noise = rng.normal(0.0, sigma_um, d.shape)
    noise[0, 0] = 0.0
    return replace(forc, displacement_um=d + np.where(np.isnan(d), 0.0, noise))


@dataclass(frozen=True)
class Identification:
    """Result of ``identify``: the Everett table and a report on how well it fits.

    Attributes
    ----------
    everett : EverettTable
        Operator V -> V_eff, volts.
    gain_m_per_V : float
        Linear static tip gain used (m/V).
    gain_reading : str
        "fe" or "measured".
    report : dict
        JSON-friendly numbers, see ``identify``.
    """

    everett: EverettTable
    gain_m_per_V: float
    gain_reading: str
    report: dict = field(default_factory=dict)


def _grid_errors_um(table: EverettTable, forc: ForcData, gain_m_per_V: float) -> np.ndarray:
    alpha, beta, y = forc.points()
    pred = np.array([forc_response(table, a, b) for a, b in zip(alpha, beta)]) * gain_m_per_V * 1e6
    return pred - y


def _table(forc: ForcData, g: float, negative_density: str, preisach_density: str) -> EverettTable:
    """The Everett table of a density: Eqs 8-9 on the data ("paper") or the smooth fit."""
    if preisach_density == "paper":
        return everett_from_forc(forc, g, negative_density)
    if preisach_density == "smooth":
        from piezobench.models.smooth_density import fit_smooth_density
        return fit_smooth_density(forc, g).everett
    raise ValueError(f"preisach_density must be 'paper' or 'smooth', got {preisach_density!r}")


def identify(forc: ForcData, fe_gain_m_per_V: float, gain_reading: str = "fe",
             negative_density: str = D.NEGATIVE_DENSITY, preisach_density: str = D.PREISACH_DENSITY) -> Identification:
    """Identify the polarization term from FORC data through the static FE gain (Eqs 22-23).

    Parameters
    ----------
    forc : ForcData
        First-order-reversal data (Table 2, or the user's table on any grid).
    fe_gain_m_per_V : float
        Static tip deflection per volt of the FE model (``BimorphFE.static_tip_per_volt``).
    gain_reading : {"fe", "measured"}
        Which linear gain carries V (module docstring).
    negative_density : {"keep", "clip"}
        Handling of negative Preisach mass.
    preisach_density : {"paper", "smooth"}
        Eqs 8-9 on the data (default) or the smooth non-negative density fitted to them
        (``models.smooth_density``; ``negative_density`` then does not apply).

    Returns
    -------
    Identification
        ``report`` holds: ``gain_reading``, ``linear_gain_um_per_V``, ``fe_gain_um_per_V``,
        ``preisach_density``, ``grid_V`` (the voltages), ``quantum_um`` (the data's quantisation step, detected by
        :func:`detect_quantum_um`; None when there is none), ``max_grid_error_um`` and ``rms_grid_error_um`` (all points),
        ``top_V`` (the grid's highest voltage), ``output_at_top_um``, ``linear_part_at_top_um``,
        ``polarization_part_at_top_um``, ``polarization_share_at_top`` (0..1; the rise from the grid's
        lowest voltage), ``negative_density_cells`` (cells with mass below minus half the quantum,
        or below -1e-9 of the range without quantisation), ``negative_mass_share``,
        ``branches_monotone``, ``holdout_grid_V`` (every other grid line, :func:`holdout_subgrid`),
        ``holdout_points``, ``holdout_max_error_pct``, ``holdout_rms_error_pct`` (identified on the
        hold-out sub-grid, predicting the other points, % of the range; NaN when the data hold no
        point off the sub-grid).
    """
    g = linear_gain_m_per_V(forc, fe_gain_m_per_V, gain_reading)
    table = _table(forc, g, negative_density, preisach_density)
    grid_err = _grid_errors_um(table, forc, g)
    bottom_V, top_V = float(forc.alpha_V[0]), float(forc.alpha_V[-1])
    y_bottom_um, y_top_um = float(forc.displacement_um[0, 0]), float(forc.displacement_um[-1, -1])
    range_um = y_top_um - y_bottom_um
    rise_um = range_um
    linear_um = g * (top_V - bottom_V) * 1e6

    mass_um = table.cell_masses() * g * 1e6
    mass_um[0, 0] = 0.0  # F(v0, lower) = f(v0, v0) / g is the starting output, not a density
    quantum_um = detect_quantum_um(forc.points()[2])
    threshold_um = 0.5 * quantum_um if quantum_um is not None else 1e-9 * abs(range_um)
    nodes = table.nodes_V
    negative = [{"alpha_V": [float(nodes[k]), float(nodes[k + 1])], "beta_V": [float(nodes[ell]), float(nodes[ell + 1])],
                 "mass_um": round(float(mass_um[k, ell]), 4)}
                for k in range(mass_um.shape[0]) for ell in range(k + 1) if mass_um[k, ell] < -threshold_um]
    total_abs = float(np.abs(np.tril(mass_um)).sum())

    coarse = holdout_subgrid(forc)
    coarse_table = _table(coarse, g, negative_density, preisach_density)
    alpha, beta, y = forc.points()
    held_out = ~(np.isin(alpha, coarse.alpha_V) & np.isin(beta, coarse.beta_V))
    pred = np.array([forc_response(coarse_table, a, b) for a, b in zip(alpha, beta)]) * g * 1e6
    holdout_err_pct = (pred - y)[held_out] / range_um * 100.0

    report = {
        "gain_reading": gain_reading,
        "negative_density": negative_density,
        "preisach_density": preisach_density,
        "linear_gain_um_per_V": g * 1e6,
        "fe_gain_um_per_V": fe_gain_m_per_V * 1e6,
        "grid_V": [float(v) for v in forc.alpha_V],
        "quantum_um": quantum_um,
        "n_points": int(y.size),
        "max_grid_error_um": float(np.max(np.abs(grid_err))),
        "rms_grid_error_um": float(np.sqrt(np.mean(grid_err ** 2))),
        "top_V": top_V,
        "output_at_top_um": y_top_um,
        "linear_part_at_top_um": linear_um,
        "polarization_part_at_top_um": rise_um - linear_um,
        "polarization_share_at_top": (rise_um - linear_um) / rise_um,
        "negative_density_cells": negative,
        "negative_mass_share": float(-mass_um[mass_um < 0].sum() / total_abs) if total_abs else 0.0,
        "branches_monotone": branches_monotone(table),
        "holdout_grid_V": [float(v) for v in coarse.alpha_V],
        "holdout_points": int(held_out.sum()),
        "holdout_max_error_pct": float(np.max(np.abs(holdout_err_pct))) if held_out.any() else float("nan"),
        "holdout_rms_error_pct": float(np.sqrt(np.mean(holdout_err_pct ** 2))) if held_out.any() else float("nan"),
    }
    return Identification(table, g, gain_reading, report)
