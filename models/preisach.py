"""Classical Preisach operator on a tabulated Everett function (paper Eqs 5-9).

The operator maps an input voltage history to an output through the Everett function
F(alpha, beta): the Preisach mass of the triangle {beta <= b <= a <= alpha} of relays
(alpha switches up, beta switches down). With relays that take the values 0 and 1 and
a history starting at the lower limit ``nodes_V[0]`` the output is (Eqs 6-7)

    ascending  (last extremum a minimum m):  y = y(m) + F(u, m)
    descending (last extremum a maximum M):  y = y(M) - F(M, u)

where y(e) is the output at the moment the extremum e was reached. Keeping that value
on the memory stack beside each extremum makes one step O(1): only the top of the
stack is read, and the wiping-out property removes pairs of extrema as the input
passes them. Between grid nodes a branch is linear in the input (Eqs 8-9), so the
operator also keeps the linear piece of the branch the input is on: while the input
stays on it, ``step`` and ``track`` interpolate on it without evaluating F.

Everett interpolation, paper Eqs 8-9: on a square cell of the (alpha, beta) grid
F = c0 + c1 alpha + c2 beta + c3 alpha beta (bilinear through the four corners); on a
diagonal triangle F = c4 + c5 alpha + c6 beta (the plane through its three corners,
two of which lie on the diagonal, where F = 0).

Memory is bounded in two documented ways, both by forgetting the newest minor loop
(the innermost, hence smallest, of the nested loops on the stack):

* a reversal whose extremum differs from the previous extremum by less than
  ``deadband_V`` is forgotten together with that previous extremum (m and M, with
  |M - m| < deadband_V, below the extremum e before them). The relays with beta in
  [m, M) and alpha in (M, e] then count as switched up although the input went below
  their beta after passing their alpha, so the output jumps by the Preisach mass of that
  strip, F(e, m) - F(e, M) - F(M, m): about the Everett function's slope in beta times
  the dead-band. The error grows linearly with the dead-band (not quadratically: only
  the small triangle F(M, m) is O(deadband^2)) and lasts until the input wipes out e.
  A newest extremum is only remembered once the input has moved the dead-band away from
  it: until then (the first reversal included) ``memory`` leaves it out, while the output
  follows its branch exactly;
* the stack never holds more than ``memory_capacity`` extrema; a loop forgotten for
  this reason may be larger than the dead-band (64 nested reversals are needed first).

Input outside ``[input_min_V, input_max_V]`` is clamped, with one ``InputClampWarning``
per operator; NaN or infinite input raises ``ValueError``. The FMU (``fmus/src``)
implements the same algorithm in C; the two are compared step by step in the tests.
"""

from __future__ import annotations

import math
import warnings
from bisect import bisect_left, bisect_right
from dataclasses import dataclass

import numpy as np

from piezobench import defaults as D

__all__ = ["EverettTable", "PreisachOperator", "PreisachState", "InputClampWarning"]


class InputClampWarning(UserWarning):
    """The Preisach input left the identified range and was clamped."""


@dataclass(frozen=True)
class EverettTable:
    """Tabulated Everett function on a grid shared by alpha and beta.

    Parameters
    ----------
    nodes_V : ndarray, shape (m,)
        Strictly ascending grid, volts. ``nodes_V[0]`` is the lower limit of the
        Preisach plane; it may lie below ``input_min_V`` (a virtual lower limit
        that carries the first ascending branch, see ``models.identify``).
    values_V : ndarray, shape (m, m)
        ``values_V[i, j] = F(nodes_V[i], nodes_V[j])`` for ``i >= j``, in output
        units (volts of effective voltage in this project). Diagonal zero; the
        upper triangle is ignored and stored as zero.
    input_min_V, input_max_V : float
        The input range the table was identified on; inputs are clamped to it.
    """

    nodes_V: np.ndarray
    values_V: np.ndarray
    input_min_V: float
    input_max_V: float

    def __post_init__(self):
        nodes = np.array(self.nodes_V, dtype=float)
        values = np.tril(np.array(self.values_V, dtype=float))
        m = nodes.size
        if nodes.ndim != 1 or m < 2 or not np.all(np.diff(nodes) > 0):
            raise ValueError("nodes_V must be a strictly ascending 1-D grid of at least 2 nodes")
        if values.shape != (m, m):
            raise ValueError(f"values_V must have shape ({m}, {m}), got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError("values_V must be finite on and below the diagonal")
        if np.any(np.diag(values) != 0.0):
            raise ValueError("the Everett function vanishes on the diagonal: values_V[i, i] must be 0")
        if not (nodes[0] <= self.input_min_V < self.input_max_V <= nodes[-1]):
            raise ValueError("input range must satisfy nodes_V[0] <= input_min_V < input_max_V <= nodes_V[-1]")
        nodes.setflags(write=False)
        values.setflags(write=False)
        object.__setattr__(self, "nodes_V", nodes)
        object.__setattr__(self, "values_V", values)
        object.__setattr__(self, "_nodes", tuple(nodes.tolist()))
        object.__setattr__(self, "_v", tuple(tuple(r) for r in values.tolist()))
        object.__setattr__(self, "_inv_width", tuple((1.0 / np.diff(nodes)).tolist()))
        object.__setattr__(self, "_last_cell", m - 2)

    def F(self, alpha: float, beta: float) -> float:
        """Everett function at one point (Eqs 8-9); ``beta > alpha`` is read as ``beta = alpha``."""
        if beta > alpha:
            beta = alpha
        n, v, inv_w, last = self._nodes, self._v, self._inv_width, self._last_cell
        i = bisect_right(n, alpha) - 1
        i = last if i > last else (0 if i < 0 else i)
        j = bisect_right(n, beta) - 1
        j = last if j > last else (0 if j < 0 else j)
        if i == j:  # diagonal triangle, Eq 9
            return v[i + 1][i] * (alpha - beta) * inv_w[i]
        s = (alpha - n[i]) * inv_w[i]
        t = (beta - n[j]) * inv_w[j]
        vi, vi1 = v[i], v[i + 1]
        return (1 - s) * ((1 - t) * vi[j] + t * vi[j + 1]) + s * ((1 - t) * vi1[j] + t * vi1[j + 1])  # Eq 8

    def cell_masses(self) -> np.ndarray:
        """Preisach mass of every grid cell, shape (m-1, m-1), lower triangle.

        ``mass[k, l]`` is the mass of the cell alpha in [n_k, n_k+1], beta in [n_l, n_l+1]
        (a triangle for k == l). A negative entry is a negative Preisach density.
        """
        v = self.values_V
        m = v.shape[0]
        mass = np.zeros((m - 1, m - 1))
        for k in range(m - 1):
            mass[k, k] = v[k + 1, k]
            for ell in range(k):
                mass[k, ell] = v[k + 1, ell] - v[k, ell] - v[k + 1, ell + 1] + v[k, ell + 1]
        return mass



@dataclass(frozen=True)
class PreisachState:
    """A snapshot of the operator's memory (immutable, cheap to keep)."""

    extrema: tuple[float, ...]
    outputs: tuple[float, ...]
    direction: int
    u: float
    y: float


class PreisachOperator:
    """Stateful Preisach operator stepping one input sample at a time.

    Parameters
    ----------
    everett : EverettTable
        The identified Everett function.
    deadband_V : float, optional
        Minor loops narrower than this (volts) are forgotten, which bounds the memory
        under a noisy input. Default :data:`piezobench.defaults.PREISACH_DEADBAND_V` (1e-3 V, 1.7e-5
        of a 60 V range).
    memory_capacity : int, optional
        Maximum number of extrema on the memory stack, the lower limit included.

    Examples
    --------
    >>> op = PreisachOperator(table)            # doctest: +SKIP
    >>> y = op.step(30.0); y_curve = op.apply(np.linspace(30, 0, 31))   # doctest: +SKIP
    """

    def __init__(self, everett: EverettTable, deadband_V: float = D.PREISACH_DEADBAND_V,
                 memory_capacity: int = D.PREISACH_MEMORY_CAPACITY):
        if not (deadband_V >= 0 and math.isfinite(deadband_V)):
            raise ValueError(f"deadband_V must be a finite number >= 0, got {deadband_V!r}")
        if int(memory_capacity) != memory_capacity or memory_capacity < 3:
            raise ValueError(f"memory_capacity must be an integer >= 3, got {memory_capacity!r}")
        self.everett = everett
        self.deadband_V = float(deadband_V)
        self.memory_capacity = int(memory_capacity)
        self._warned = False
        self.reset()

    # -- state ---------------------------------------------------------------------
    def reset(self) -> None:
        """Return to the initial state: history at the lower limit, input at ``input_min_V``."""
        ev = self.everett
        self._ext = [float(ev.nodes_V[0])]
        self._out = [0.0]
        self._dir = 1
        self._u = float(ev.input_min_V)
        self._y = ev.F(self._u, self._ext[0])
        self._seg = None

    @property
    def output(self) -> float:
        """Output at the current input."""
        return self._y

    @property
    def input(self) -> float:
        """Current (clamped) input, volts."""
        return self._u

    @property
    def memory(self) -> tuple[float, ...]:
        """The remembered extrema, oldest first (lower limit included): the memory stack without a
        newest extremum still within the dead-band of the input, which the next reversal forgets."""
        ext = self._ext
        if len(ext) >= 2 and abs(self._u - ext[-1]) < self.deadband_V:
            return tuple(ext[:-1])
        return tuple(ext)

    def get_state(self) -> PreisachState:
        return PreisachState(tuple(self._ext), tuple(self._out), self._dir, self._u, self._y)

    def set_state(self, state: PreisachState) -> None:
        self._ext, self._out = list(state.extrema), list(state.outputs)
        self._dir, self._u, self._y = state.direction, state.u, state.y
        self._seg = None

    # -- stepping ------------------------------------------------------------------
    def _clamp(self, u: float) -> float:
        if not math.isfinite(u):
            raise ValueError(f"Preisach input must be finite, got {u!r}")
        lo, hi = self.everett.input_min_V, self.everett.input_max_V
        if lo <= u <= hi:
            return u
        if not self._warned:
            warnings.warn(f"Preisach input {u:g} V outside the identified range [{lo:g}, {hi:g}] V: "
                          "clamped (warned once per operator)", InputClampWarning, stacklevel=3)
            self._warned = True
        return min(max(u, lo), hi)

    def _commit(self, ext: list, out: list, e: float, value: float) -> None:
        ext.append(e)
        out.append(value)
        if len(ext) >= 3 and (abs(ext[-1] - ext[-2]) < self.deadband_V or len(ext) > self.memory_capacity):
            del ext[-2:], out[-2:]

    def _evaluate(self, ext: list, out: list, direction: int, u: float) -> float:
        """Wipe out the extrema that ``u`` passes, then evaluate the branch (Eqs 6-7)."""
        while len(ext) >= 3 and (u >= ext[-2] if direction > 0 else u <= ext[-2]):
            del ext[-2:], out[-2:]
        if direction > 0:
            return out[-1] + self.everett.F(u, ext[-1])
        return out[-1] - self.everett.F(ext[-1], u)

    def _segment(self) -> tuple:
        """The linear piece of the current branch ahead of the input: (x0, y0, x1, y1, end).

        Along a branch the output is linear in the input between grid nodes (Eqs 8-9 are
        linear in alpha at constant beta and in beta at constant alpha), so it is fixed by
        its values at a point (x0, y0) at or behind the input and at the next node,
        extremum or range end x1 in the current direction; ``end`` says x1 is the end of
        the input range with no memory beyond it. ``step`` and ``track`` interpolate on
        this piece without evaluating F while the input stays on it. ``self._seg`` caches
        it (``_solve`` hands over the piece it ends on); None after any other change of
        memory or direction, and computed here, from the current input, when next needed.
        """
        x1, end = self._piece_end()
        top, y_top = self._ext[-1], self._out[-1]
        y1 = y_top + self.everett.F(x1, top) if self._dir > 0 else y_top - self.everett.F(top, x1)
        self._seg = (self._u, self._y, x1, y1, end)
        return self._seg

    def _piece_end(self) -> tuple:
        """(x1, end) of ``_segment``: the nearest of the next grid node, extremum or range end."""
        ev, ext, x0 = self.everett, self._ext, self._u
        nodes = ev._nodes
        end = len(ext) < 3
        if self._dir > 0:
            limit = ev.input_max_V if end else ext[-2]
            k = bisect_right(nodes, x0)
            if k < len(nodes) and nodes[k] < limit:
                return nodes[k], False
        else:
            limit = ev.input_min_V if end else ext[-2]
            k = bisect_left(nodes, x0) - 1
            if k >= 0 and nodes[k] > limit:
                return nodes[k], False
        return limit, end

    def step(self, u: float) -> float:
        """Advance by one input sample and return the output."""
        u = self._clamp(float(u))
        if u == self._u:
            return self._y
        d = self._dir
        if (u - self._u) * d > 0:
            seg = self._seg
            if seg is None and (self._piece_end()[0] - u) * d > 0:  # evaluate F only for a piece u is on
                seg = self._segment()
            if seg is not None and (seg[2] - u) * d > 0:  # short of the piece's end: no node, no extremum passed
                x0, y0, x1, y1, _ = seg
                self._y = y0 + (u - x0) / (x1 - x0) * (y1 - y0)
                self._u = u
                return self._y
        self._seg = None
        if (u - self._u) * d < 0:  # reversal: the previous input is an extremum
            self._commit(self._ext, self._out, self._u, self._y)
            self._dir = -d
        self._y = self._evaluate(self._ext, self._out, self._dir, u)
        self._u = u
        return self._y

    def apply(self, u: np.ndarray) -> np.ndarray:
        """Step through a whole input array; returns the outputs, same shape."""
        u = np.asarray(u, dtype=float)
        return np.array([self.step(x) for x in u.ravel()]).reshape(u.shape)

    # -- inverse -------------------------------------------------------------------
    def inverse(self, y_target: float) -> float:
        """The input that would bring the output to ``y_target`` from the current memory.

        The state is not changed: call ``step`` with the result to move there. Along
        the path from the current input the output is piecewise linear in the input
        (breakpoints at grid nodes and at the extrema the input wipes out), so the
        solution is exact to rounding. Targets beyond the reachable output are
        clamped to the input range. Used by the hysteresis canceller (Eq 28).

        Parameters
        ----------
        y_target : float
            Wanted output (volts of effective voltage).

        Returns
        -------
        float
            Input voltage in ``[input_min_V, input_max_V]``.
        """
        return self._solve(y_target)[0]

    def track(self, y_target: float) -> float:
        """Move to the input whose output is ``y_target`` and return that input.

        Equivalent to ``step(inverse(y_target))`` but in one pass over the memory: the
        hysteresis canceller calls this once per sample.
        """
        y, d = self._y, self._dir
        if (y_target - y) * d > 0 and math.isfinite(y_target):  # onward along the current branch
            x0, y0, x1, y1, end = self._seg or self._segment()
            if (y1 - y_target) * d >= 0:  # reached on this piece, as in _solve's first piece
                self._u = u = x0 + (y_target - y0) / (y1 - y0) * (x1 - x0)
                self._y = y_target
                return u
            if end and self._u == x1:  # at the end of the range already: beyond reach
                return x1
        u, y, ext, out, direction, piece = self._solve(y_target)
        if u != self._u:
            self._ext, self._out, self._dir, self._u, self._y, self._seg = ext, out, direction, u, y, piece
        return u

    def _solve(self, y_target: float):
        """Walk the branches from the current input to ``y_target``: (u, y, ext, out, dir, piece).

        ``piece`` is the linear piece of the branch that u lies on (see ``_segment``), or None
        when u is where a jump left by a forgotten minor loop stops the walk.
        """
        if not math.isfinite(y_target):
            raise ValueError(f"inverse target must be finite, got {y_target!r}")
        if y_target == self._y:
            return self._u, self._y, self._ext, self._out, self._dir, self._seg
        direction = 1 if y_target > self._y else -1
        ext, out = list(self._ext), list(self._out)
        if direction != self._dir:
            self._commit(ext, out, self._u, self._y)
        ev, nodes = self.everett, self.everett._nodes
        F = ev.F
        x0 = self._u
        while True:
            top, y_top = ext[-1], out[-1]
            y0 = y_top + F(x0, top) if direction > 0 else y_top - F(top, x0)
            if (y0 - y_target) * direction >= 0:  # inside the jump left by a forgotten minor loop
                return x0, y0, ext, out, direction, None
            if direction > 0:
                limit = ext[-2] if len(ext) >= 3 else ev.input_max_V
                k = bisect_right(nodes, x0)
                while k < len(nodes) and nodes[k] < limit:
                    x1 = nodes[k]
                    y1 = y_top + F(x1, top)
                    if y1 >= y_target:
                        piece = (x0, y0, x1, y1, False)
                        return x0 + (y_target - y0) / (y1 - y0) * (x1 - x0), y_target, ext, out, direction, piece
                    x0, y0, k = x1, y1, k + 1
                y1 = y_top + F(limit, top)
                if y1 >= y_target:
                    piece = (x0, y0, limit, y1, len(ext) < 3)
                    return x0 + (y_target - y0) / (y1 - y0) * (limit - x0), y_target, ext, out, direction, piece
            else:
                limit = ext[-2] if len(ext) >= 3 else ev.input_min_V
                k = bisect_left(nodes, x0) - 1
                while k >= 0 and nodes[k] > limit:
                    x1 = nodes[k]
                    y1 = y_top - F(top, x1)
                    if y1 <= y_target:
                        piece = (x0, y0, x1, y1, False)
                        return x0 + (y_target - y0) / (y1 - y0) * (x1 - x0), y_target, ext, out, direction, piece
                    x0, y0, k = x1, y1, k - 1
                y1 = y_top - F(top, limit)
                if y1 <= y_target:
                    piece = (x0, y0, limit, y1, len(ext) < 3)
                    return x0 + (y_target - y0) / (y1 - y0) * (limit - x0), y_target, ext, out, direction, piece
            if len(ext) < 3:  # beyond reach: the end of the input range
                return limit, y1, ext, out, direction, (x0, y0, limit, y1, True)
            x0 = limit
            del ext[-2:], out[-2:]
