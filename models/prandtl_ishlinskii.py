"""Prandtl-Ishlinskii hysteresis operators: the classical one with its analytic inverse, and the modified form
for asymmetric loops, identified from first-order-reversal data (Table 2) by non-negative least squares.

The play operator of threshold r >= 0 maps an input history v(t) to (Krasnosel'skii & Pokrovskii 1989)

    z(t) = max(v(t) - r, min(v(t) + r, z(t-)))

(r = 0: z = v). The classical Prandtl-Ishlinskii (PI) operator is a weighted superposition of plays with
thresholds ``0 = r_0 < r_1 < ... < r_n`` and weights ``w_0 > 0, w_i >= 0``:

    x(t) = sum_i w_i z_i(t).

Its inverse is again a PI operator (Kuhnen & Janocha 2001, after Krasnosel'skii & Pokrovskii), with

    r'_i = sum_{j <= i} w_j (r_i - r_j),   w'_0 = 1 / w_0,   w'_i = -w_i / (W_i W_{i-1}),   W_i = sum_{j <= i} w_j,

and the inverse's plays start from ``z'_i = W_i z_i + sum_{j > i} w_j z_j`` (the same formula gives the
inverse's state from the operator's state at any time: the canceller uses it, see
:func:`inverse_play_states`). A classical PI loop is point-symmetric about its centre; Table 2's loop is not
(its descending branches fall faster from the top than the ascending branch rises from the bottom). The
*modified* PI operator of Kuhnen (2003) follows the classical one with a superposition of one-sided
dead-zones, a memory-free, monotone, piecewise-linear output function

    y = S(x) = g_0 x + sum_{j >= 1} g_j max(x - d_j, 0),   0 < d_1 < ... < d_m,  g_0 > 0, g_j >= 0,

whose inverse is a dead-zone superposition of the same form (thresholds ``d'_j = S(d_j)``, weights as the
play weights' formula above): the modified operator's inverse is ``P^-1(S^-1(y))``, both analytic. (K. Kuhnen,
"Modeling, identification and compensation of complex hysteretic nonlinearities: a modified
Prandtl-Ishlinskii approach", European Journal of Control 9(4), 2003; K. Kuhnen & H. Janocha, "Inverse
feedforward controller for complex hysteretic nonlinearities in smart-material systems", Control and
Intelligent Systems 29(3), 2001.) This module is the project's own code.

Identification. Rising from the grid's lowest voltage ``v0`` (every play at rest, ``z_i = v0``) to alpha
and falling to beta, play i ends at ``z_i(alpha, beta)``, known in closed form; each FORC point (in volts of
effective voltage ``V_eff = f / g``, as :mod:`piezobench.models.identify` reads Table 2) is then linear in the
weights, fitted by non-negative least squares (``w_0 >= PI_MIN_LINEAR_WEIGHT`` keeps the inverse defined).
The modified form alternates: the dead-zone weights on the fitted x (linear), then the play weights on
``S^-1(y)`` (linear); the iterate with the smallest error in y is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from piezobench import defaults as D
from piezobench.models.identify import forc_response
from piezobench.models.preisach import EverettTable

__all__ = ["PrandtlIshlinskii", "PIFit", "dead_zone", "fit_forc", "fit_everett", "forc_play_states",
           "inverse_play_states", "inverse_superposition", "play"]


def play(v: np.ndarray, threshold: float, z0: float) -> np.ndarray:
    """One play operator on an input sequence.

    Parameters
    ----------
    v : array_like, shape (n,)
        Input samples, V.
    threshold : float
        Its threshold r >= 0, V.
    z0 : float
        Its state before the first sample, V.

    Returns
    -------
    numpy.ndarray, shape (n,)
        ``z_k = max(v_k - r, min(v_k + r, z_{k-1}))``, V.
    """
    z, out = float(z0), np.empty(len(v))
    for k, vk in enumerate(np.asarray(v, float)):
        z = max(vk - threshold, min(vk + threshold, z))
        out[k] = z
    return out


def inverse_superposition(thresholds: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds and weights of the inverse of a play (or dead-zone) superposition.

    Parameters
    ----------
    thresholds : array_like, shape (n,)
        ``0 = r_0 < r_1 < ...``, input units.
    weights : array_like, shape (n,)
        ``w_0 > 0`` and ``w_i`` with every partial sum ``W_i > 0``.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``r'_i = sum_{j <= i} w_j (r_i - r_j)`` (output units) and ``w'_0 = 1 / w_0``,
        ``w'_i = -w_i / (W_i W_{i-1})`` (module docstring).
    """
    r, w = np.asarray(thresholds, float), np.asarray(weights, float)
    W = np.cumsum(w)
    if not np.all(W > 0):
        raise ValueError("every partial sum of the weights must be > 0 for the superposition to be invertible")
    r_inv = np.array([np.sum(w[:i + 1] * (r[i] - r[:i + 1])) for i in range(r.size)])
    w_inv = np.r_[1.0 / w[0], -w[1:] / (W[1:] * W[:-1])]
    return r_inv, w_inv


def inverse_play_states(weights: np.ndarray, states: np.ndarray) -> np.ndarray:
    """The inverse operator's play states matching the operator's: ``z'_i = W_i z_i + sum_{j > i} w_j z_j``.

    Parameters
    ----------
    weights : array_like, shape (n,)
        The operator's play weights.
    states : array_like, shape (n,)
        Its play states, V.

    Returns
    -------
    numpy.ndarray, shape (n,)
        The inverse's play states, in the operator's output units.
    """
    w, z = np.asarray(weights, float), np.asarray(states, float)
    wz = w * z
    above = np.r_[np.cumsum(wz[::-1])[::-1][1:], 0.0]  # sum_{j > i} w_j z_j
    return np.cumsum(w) * z + above


def dead_zone(x: np.ndarray, thresholds: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``S(x) = g_0 x + sum_{j >= 1} g_j max(x - d_j, 0)`` (``thresholds[0]`` is 0 and unused), elementwise."""
    x = np.asarray(x, float)
    d, g = np.asarray(thresholds, float), np.asarray(weights, float)
    return g[0] * x + np.sum(g[1:] * np.maximum(x[..., None] - d[1:], 0.0), axis=-1)


@dataclass(frozen=True)
class PrandtlIshlinskii:
    """A (modified) Prandtl-Ishlinskii operator ``y = S(sum_i w_i z_i)`` from volts to volts of V_eff.

    Parameters
    ----------
    thresholds_V : array_like, shape (n,)
        Play thresholds ``0 = r_0 < r_1 < ...``, V of input.
    weights : array_like, shape (n,)
        Play weights (``w_0 > 0``; ``w_i >= 0`` for a forward operator, negative in an inverse), V/V.
    dead_zones : array_like, shape (m,), optional
        Output dead-zone thresholds ``0 = d_0 < d_1 < ...``, in units of the plays' sum (default ``(0,)``:
        the classical operator).
    dead_zone_weights : array_like, shape (m,), optional
        ``g_j`` (default ``(1,)``).
    input_min_V : float, optional
        The input every play rests at initially (the grid's lowest voltage), V.
    """

    thresholds_V: np.ndarray
    weights: np.ndarray
    dead_zones: np.ndarray = field(default_factory=lambda: np.zeros(1))
    dead_zone_weights: np.ndarray = field(default_factory=lambda: np.ones(1))
    input_min_V: float = 0.0

    def __post_init__(self):
        for name in ("thresholds_V", "weights", "dead_zones", "dead_zone_weights"):
            value = np.array(getattr(self, name), dtype=float).ravel()
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        r, d = self.thresholds_V, self.dead_zones
        if r.size != self.weights.size or r[0] != 0.0 or np.any(np.diff(r) <= 0):
            raise ValueError("thresholds_V must start at 0 and ascend strictly, one weight each")
        if d.size != self.dead_zone_weights.size or d[0] != 0.0 or np.any(np.diff(d) <= 0):
            raise ValueError("dead_zones must start at 0 and ascend strictly, one weight each")

    @property
    def classical(self) -> bool:
        """No output dead-zones: ``S(x) = x``."""
        return self.dead_zones.size == 1 and self.dead_zone_weights[0] == 1.0

    def initial_states(self) -> np.ndarray:
        """The plays' initial states, shape (n,): all at ``input_min_V``."""
        return np.full(self.thresholds_V.size, float(self.input_min_V))

    def play_states(self, v: np.ndarray, z0: np.ndarray | None = None) -> np.ndarray:
        """The plays' states along an input sequence ``v`` (V, shape (k,)), shape (k, n), from ``z0``
        (default :meth:`initial_states`)."""
        z0 = self.initial_states() if z0 is None else np.asarray(z0, float)
        return np.column_stack([play(v, r, z) for r, z in zip(self.thresholds_V, z0)])

    def output(self, states: np.ndarray) -> np.ndarray:
        """``S(sum_i w_i z_i)`` of play states (shape (..., n)), V."""
        return dead_zone(np.asarray(states, float) @ self.weights, self.dead_zones, self.dead_zone_weights)

    def __call__(self, v: np.ndarray, z0: np.ndarray | None = None) -> np.ndarray:
        """The output along an input sequence ``v`` (V, shape (k,)), V, from ``z0`` (default at rest)."""
        return self.output(self.play_states(v, z0))

    def inverse(self) -> PrandtlIshlinskii:
        """The classical operator's inverse, again a classical PI operator (module docstring); it starts from
        the state that matches this operator's initial state (``input_min_V``: the output there)."""
        if not self.classical:
            raise ValueError("inverse(): the classical operator only; a modified one inverts as "
                             "inverse_output() then the plays' inverse")
        r_inv, w_inv = inverse_superposition(self.thresholds_V, self.weights)
        return PrandtlIshlinskii(r_inv, w_inv, input_min_V=float(np.sum(self.weights) * self.input_min_V))

    def inverse_output(self, y: np.ndarray) -> np.ndarray:
        """``S^-1(y)``, elementwise (a dead-zone superposition of the same form)."""
        d_inv, g_inv = inverse_superposition(self.dead_zones, self.dead_zone_weights)
        return dead_zone(y, d_inv, g_inv)


@dataclass(frozen=True)
class PIFit:
    """Result of :func:`fit_forc`.

    Attributes
    ----------
    operator : PrandtlIshlinskii
        The fitted operator (V -> V of V_eff).
    errors_V : numpy.ndarray, shape (k,)
        Fitted minus measured V_eff at each FORC point, V.
    """

    operator: PrandtlIshlinskii
    errors_V: np.ndarray


def forc_play_states(alpha_V: np.ndarray, beta_V: np.ndarray, thresholds_V: np.ndarray, v0_V: float) -> np.ndarray:
    """Play states after rising from rest at ``v0_V`` to alpha and falling to beta, shape (k, n), V.

    Rising: ``z = max(alpha - r, v0)``; falling: ``min(beta + r, z)`` (``beta - r <= z`` always holds there).
    """
    a, b = np.asarray(alpha_V, float)[:, None], np.asarray(beta_V, float)[:, None]
    r = np.asarray(thresholds_V, float)[None, :]
    return np.minimum(b + r, np.maximum(a - r, v0_V))


def _nnls(A: np.ndarray, y: np.ndarray, min_first: float) -> np.ndarray:
    """``min |A w - y|`` with ``w >= 0`` and ``w_0 >= min_first``."""
    from scipy.optimize import lsq_linear  # only a fit needs scipy (a run behind the Preisach canceller never fits)
    low = np.zeros(A.shape[1])
    low[0] = min_first
    return lsq_linear(A, y, bounds=(low, np.inf), method="bvls").x


def fit_forc(alpha_V: np.ndarray, beta_V: np.ndarray, V_eff_V: np.ndarray, modified: bool = True,
             threshold_step_V: float | None = None, dead_zones: int = D.PI_DEAD_ZONES,
             iterations: int = D.PI_FIT_ITERATIONS) -> PIFit:
    """A PI operator fitted to FORC points by non-negative least squares (module docstring).

    Parameters
    ----------
    alpha_V, beta_V : array_like, shape (k,)
        Reversal and end voltages of each point (``beta <= alpha``), V; the lowest alpha is where the plays rest.
    V_eff_V : array_like, shape (k,)
        Effective voltage measured there, V.
    modified : bool, optional
        Fit the output dead-zones too (Kuhnen 2003); False: the classical operator.
    threshold_step_V : float, optional
        Spacing of the play thresholds, V (default: half the smallest grid spacing, so that every threshold
        is a half-difference of grid voltages, where the data see a play's corner); thresholds below half
        the grid's span (a wider play never moves on a FORC).
    dead_zones : int, optional
        Number of output dead-zones ``m`` (equally spaced over the classical fit's output range).
    iterations : int, optional
        Alternations of the modified fit.

    Returns
    -------
    PIFit
    """
    a, b, y = (np.asarray(x, float) for x in (alpha_V, beta_V, V_eff_V))
    grid = np.unique(np.r_[a, b])
    v0, span = float(grid[0]), float(grid[-1] - grid[0])
    step = 0.5 * float(np.min(np.diff(grid))) if threshold_step_V is None else float(threshold_step_V)
    r = np.arange(0.0, 0.5 * span - 1e-9 * span, step)
    A = forc_play_states(a, b, r, v0)
    min_w0 = D.PI_MIN_LINEAR_WEIGHT
    w = _nnls(A, y, min_w0)
    best = PrandtlIshlinskii(r, w, input_min_V=v0)
    if modified and dead_zones > 0:
        x = A @ w
        d = np.linspace(0.0, float(x.max()), dead_zones + 2)[:-1]  # 0 and m thresholds inside the range
        best_rms = np.sqrt(np.mean((best.output(A) - y) ** 2))
        for _ in range(iterations):
            g = _nnls(np.column_stack([x] + [np.maximum(x - dj, 0.0) for dj in d[1:]]), y, min_w0)
            w = _nnls(A, PrandtlIshlinskii(r, w, d, g).inverse_output(y), min_w0)
            x = A @ w
            candidate = PrandtlIshlinskii(r, w, d, g, input_min_V=v0)
            rms = np.sqrt(np.mean((candidate.output(A) - y) ** 2))
            if rms < best_rms:
                best, best_rms = candidate, rms
    return PIFit(best, best.output(A) - y)


def fit_everett(table: EverettTable, modified: bool = True) -> PIFit:
    """A PI operator fitted to the FORC points of a Preisach model on its own grid.

    The points are the table's FORC responses (:func:`piezobench.models.identify.forc_response`) at every
    pair ``beta <= alpha`` of its nodes inside ``[input_min_V, input_max_V]``: for a table identified from
    FORC data on that grid (Eqs 22-23) these are the data themselves (it reproduces every point), so the PI
    operator is identified from the same FORC data as the Preisach model it stands in for.
    """
    nodes = table.nodes_V[(table.nodes_V >= table.input_min_V) & (table.nodes_V <= table.input_max_V)]
    pairs = [(x, z) for i, x in enumerate(nodes) for z in nodes[:i + 1]]
    alpha, beta = np.array(pairs).T
    veff = np.array([forc_response(table, x, z) for x, z in pairs])
    return fit_forc(alpha, beta, veff, modified)
