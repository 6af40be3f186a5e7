"""Metrics of sampled signals with a known definition: settling, rise, overshoot, tracking errors, enclosed
loop areas and control effort (the pieces :mod:`piezobench.testbench.scoring` scores a run with).

Every function's docstring gives its exact definition and units; the stream accumulators (:class:`ErrorStats`,
:class:`EffortStats`) give the same numbers chunk by chunk as the functions on a whole signal. Signals are
assumed sampled at the (uniform) loop rate; the tracking error is ``e = r - y`` in um.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from piezobench import defaults as D

__all__ = [
    "SETTLING_VERIFY_S", "STEP_MAX_DURATION_S", "EffortStats", "ErrorStats", "Settling", "control_effort",
    "loop_area", "max_error_um", "mean_loop_area", "median_interval_s", "next_step_duration_s", "overshoot_pct",
    "peak_slew_V_per_s", "phase_lag_deg", "residual_hysteresis_pct", "rise_time_s",
    "rms_error_um", "sample_interval_s", "settling", "steady_state_error_um", "verify_window_s", "window_mask",
]

#: Shortest settling verification window, s: after its last exit from the band a step response must stay
#: in the band this long before the record ends for its settling time to count (:func:`settling`).
SETTLING_VERIFY_S = D.SETTLING_VERIFY_S

#: Longest record a self-extending step run grows to, s (:func:`next_step_duration_s`).
STEP_MAX_DURATION_S = D.STEP_MAX_DURATION_S


# --------------------------------------------------------------------------------------------------
# Step metrics
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Settling:
    """Settling of a step response (:func:`settling`).

    Attributes
    ----------
    time_s : float
        Settling time, s: from the step to the last exit from the band. NaN unless verified.
    verified : bool
        The response stayed in the band for the verification window after ``time_s``.
    exit_s : float
        Time of the last exit from the band (absolute, s; the step time if the response never left it);
        NaN if the response is outside the band at the end of the record.
    note : str
        Why the settling time is missing (``""`` when verified), for the report.
    """

    time_s: float
    verified: bool
    exit_s: float
    note: str = ""


def verify_window_s(poles=None, dt_s: float | None = None, min_s: float = SETTLING_VERIFY_S,
                    time_constants: float = 3.0) -> float:
    """Settling verification window: at least ``min_s``, and long enough to see the slowest mode decay.

    Parameters
    ----------
    poles : array_like of complex, optional
        Closed-loop poles that the step excites: continuous (rad/s) if ``dt_s`` is None, else discrete
        (``z``, converted by ``s = ln(z) / dt_s``). None: only ``min_s``.
    dt_s : float, optional
        Sample period of discrete ``poles``, s.
    min_s : float, optional
        Shortest window, s (default :data:`SETTLING_VERIFY_S`, 20 ms).
    time_constants : float, optional
        Time constants of the slowest mode the window spans (default 3: the mode decays to e^-3 = 5 % of
        its amplitude within the window, so a slow mode still heading out of the band is seen doing so).

    Returns
    -------
    float
        ``max(min_s, time_constants / min_i(-Re s_i))``, s; ``inf`` if a pole has ``Re s >= 0`` (a loop
        that is not asymptotically stable never settles).
    """
    if poles is None or len(poles) == 0:
        return float(min_s)
    p = np.asarray(poles, complex)
    if dt_s is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.log(p) / dt_s  # z = 0 maps to -inf: a dead-beat mode, decayed at once
    slowest = float(np.max(p.real))
    if not slowest < 0.0:
        return math.inf
    return max(float(min_s), time_constants / -slowest)


def settling(t_s: np.ndarray, y: np.ndarray, t_step_s: float, y_final: float, step_size: float,
             band_pct: float = D.SETTLING_BAND_PCT, verify_s: float = SETTLING_VERIFY_S) -> Settling:
    """Verified settling time of a step response.

    The band is ``|y - y_final| <= band_pct / 100 |step_size|``. The last exit from it is the crossing of
    its edge between the last sample outside (after ``t_step_s``) and the next one, linearly
    interpolated; the settling time ``exit - t_step_s`` counts only if the record's last sample lies at
    least ``verify_s`` after the exit (every sample in between is in the band by construction).

    Parameters
    ----------
    t_s : array_like
        Sample times, s.
    y : array_like
        Response, any unit (um for the tip).
    t_step_s : float
        Time of the step, s.
    y_final : float
        Final command (the value the response should settle to), unit of ``y``.
    step_size : float
        Step size, unit of ``y``.
    band_pct : float, optional
        Band half-width, percent of the step size (default 2).
    verify_s : float, optional
        Verification window, s (default :data:`SETTLING_VERIFY_S`; see :func:`verify_window_s`).

    Returns
    -------
    Settling
        ``time_s`` NaN and a ``note`` saying why when the response is outside the band at the end of the
        record or left it less than ``verify_s`` before the end.
    """
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    after = t >= t_step_s
    t, u = t[after], y[after] - y_final
    dev = np.abs(u)
    band = band_pct / 100.0 * abs(step_size)
    if t.size == 0:
        return Settling(math.nan, False, math.nan, "no sample after the step")
    outside = np.flatnonzero(dev > band)
    if outside.size and outside[-1] == t.size - 1:
        return Settling(math.nan, False, math.nan,
                        f"outside the {band_pct:g} % band at the end of the record "
                        f"(off by {100.0 * dev[-1] / abs(step_size):.3g} % of the step)")
    if outside.size == 0:
        exit_s = float(t_step_s)
    else:
        k = outside[-1]  # |u[k]| > band >= |u[k + 1]|: the edge crossed is on the side of u[k]
        edge = math.copysign(band, u[k])
        exit_s = float(t[k] + (u[k] - edge) / (u[k] - u[k + 1]) * (t[k + 1] - t[k]))
    left = float(t[-1]) - exit_s
    if left < verify_s:
        return Settling(math.nan, False, exit_s,
                        f"left the {band_pct:g} % band {1e3 * left:.3g} ms before the end of the record "
                        f"(at {1e3 * (exit_s - t_step_s):.4g} ms after the step); needs "
                        f"{1e3 * verify_s:.3g} ms in the band")
    return Settling(exit_s - float(t_step_s), True, exit_s)


def next_step_duration_s(result: Settling, duration_s: float, verify_s: float = SETTLING_VERIFY_S,
                         max_duration_s: float = STEP_MAX_DURATION_S) -> float | None:
    """Record length to continue a step's run to, or None when the step run need not be extended.

    Parameters
    ----------
    result : Settling
        :func:`settling` of the run of length ``duration_s``.
    duration_s : float
        Length of that run, s.
    verify_s : float, optional
        The verification window used, s.
    max_duration_s : float, optional
        Cap, s (default :data:`STEP_MAX_DURATION_S`).

    Returns
    -------
    float or None
        None if ``result`` is verified or ``duration_s >= max_duration_s``; else
        ``min(max_duration_s, max(2 duration_s, exit_s + verify_s + 1 ms))``: at least what the last exit
        needs, and doubling, so a response that keeps leaving the band reaches the cap in a few runs.
    """
    if result.verified or duration_s >= max_duration_s:
        return None
    needed = result.exit_s + verify_s + 1e-3 if math.isfinite(result.exit_s) else 0.0
    return min(float(max_duration_s), max(2.0 * duration_s, needed))


def _first_crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time ``y`` reaches ``level`` from below (linear interpolation), NaN if never."""
    above = np.flatnonzero(y >= level)
    if above.size == 0:
        return math.nan
    k = above[0]
    if k == 0:
        return float(t[0])
    return float(t[k - 1] + (level - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1]))


def rise_time_s(t_s: np.ndarray, y: np.ndarray, t_step_s: float, y_initial: float, step_size: float) -> float:
    """10-90 % rise time of a step response (``t_s`` in s; ``y``, ``y_initial`` — the command before the
    step — and ``step_size``, negative for a step down, in one unit; ``t_step_s`` the step time, s).

    Returns
    -------
    float
        Time between the first crossings (after ``t_step_s``, linearly interpolated between samples) of
        ``y_initial + 0.1 step_size`` and ``y_initial + 0.9 step_size``, s; NaN if 90 % is never reached.
    """
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    after = t >= t_step_s
    sign = math.copysign(1.0, step_size)
    u = sign * (y[after] - y_initial)
    t10 = _first_crossing(t[after], u, 0.1 * abs(step_size))
    t90 = _first_crossing(t[after], u, 0.9 * abs(step_size))
    return t90 - t10


def overshoot_pct(t_s: np.ndarray, y: np.ndarray, t_step_s: float, y_final: float, step_size: float) -> float:
    """Percent overshoot of a step response (arguments as :func:`settling`: ``y_final`` the final command).

    Returns
    -------
    float
        ``100 max(0, max_k sign(step_size) (y_k - y_final)) / |step_size|`` over samples ``t_k >= t_step_s``,
        percent (0 when the response never passes the final command).
    """
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    beyond = math.copysign(1.0, step_size) * (y[t >= t_step_s] - y_final)
    return 100.0 * max(0.0, float(beyond.max())) / abs(step_size)


def steady_state_error_um(t_s: np.ndarray, e_um: np.ndarray, result: Settling, t_step_s: float,
                          window_s: float = SETTLING_VERIFY_S) -> float:
    """Mean tracking error over a fixed window after the verified settling.

    Parameters
    ----------
    t_s : array_like
        Sample times, s.
    e_um : array_like
        Tracking error ``r - y``, um.
    result : Settling
        :func:`settling` of the response.
    t_step_s : float
        Time of the step, s.
    window_s : float, optional
        Length of the window, s: the verification window used for ``result`` (default
        :data:`SETTLING_VERIFY_S`), which the record is known to hold.

    Returns
    -------
    float
        Mean of ``e`` over ``t_step_s + result.time_s <= t < t_step_s + result.time_s + window_s``, um
        (signed): it does not depend on the record's length. NaN if ``result`` is not verified.
    """
    if not result.verified:
        return math.nan
    t, e = np.asarray(t_s, float), np.asarray(e_um, float)
    t0 = t_step_s + result.time_s
    return float(e[(t >= t0) & (t < t0 + window_s)].mean())


# --------------------------------------------------------------------------------------------------
# Tracking and loops
# --------------------------------------------------------------------------------------------------


def rms_error_um(e_um: np.ndarray) -> float:
    """Root-mean-square tracking error, ``sqrt(mean(e^2))``, um (``e`` sampled uniformly; NaN if empty)."""
    errors = ErrorStats()
    errors.add(e_um)
    return errors.rms_um


def max_error_um(e_um: np.ndarray) -> float:
    """Largest absolute tracking error, ``max |e|``, um (NaN if empty)."""
    errors = ErrorStats()
    errors.add(e_um)
    return errors.max_um


class ErrorStats:
    """:func:`rms_error_um` and :func:`max_error_um` of a tracking error seen in consecutive chunks.

    The maximum is exact; the RMS equals that of the whole to rounding (the squares are summed per chunk).
    """

    def __init__(self) -> None:
        self.samples, self.sum_sq_um2, self._peak_um = 0, 0.0, -math.inf

    def add(self, e_um: np.ndarray) -> None:
        """Take the next chunk of the error, um."""
        e = np.asarray(e_um, float)
        if e.size:
            self.samples += e.size
            self.sum_sq_um2 += float(np.sum(np.square(e)))
            self._peak_um = float(np.maximum(self._peak_um, np.max(np.abs(e))))

    @property
    def rms_um(self) -> float:
        """``sqrt(mean(e^2))``, um (NaN before any sample)."""
        return math.sqrt(self.sum_sq_um2 / self.samples) if self.samples else math.nan

    @property
    def max_um(self) -> float:
        """``max |e|``, um (NaN before any sample)."""
        return self._peak_um if self.samples else math.nan


def loop_area(x: np.ndarray, y: np.ndarray) -> float:
    """Area enclosed by a closed curve, counted with the absolute winding number.

    ``A = integral |w(p)| dA`` over the plane, ``w(p)`` the winding number of the closed polygon through
    the points (the last joined to the first) around ``p``. For a simple loop this is its area whichever
    way it is traversed; for a figure eight it is the sum of the lobes' areas (a signed shoelace sum would
    subtract them); a region wound twice counts twice. It is exact for the polygon (to rounding): the
    plane is cut into slabs at the points' abscissae (or ordinates, whichever of x and y reverses direction
    less often, so that few edges span a slab: a dithering voltage against a smooth displacement is
    sliced along the displacement); inside a slab every edge that spans it is a straight line and the
    winding number between two consecutive lines is the running sum of the edges' directions across it, so where no two lines cross inside the slab the integrand ``sum |w| (gap in y)`` is
    linear in x and the midpoint rule is exact; slabs where lines cross (self-intersections) are cut at
    the crossings first. Jitter on a signal adds nothing where it does not make the curve cross itself
    (a zig-zag along a rising branch); the tiny loops it does make add their own (positive) areas.

    Parameters
    ----------
    x, y : array_like
        Points of the curve traversed once (the last point joins the first), units X and Y.

    Returns
    -------
    float
        Area in X*Y (um^2 for the command-displacement loop ``r_um`` vs ``y_um``, V*um for the
        voltage-displacement loops ``V_V`` or ``V_hat_V`` vs ``y_um``); NaN if a point is NaN (a plant that
        answered NaN); zero for a curve that retraces
        itself (perfect tracking: ``r = y``). Sampling a smooth loop with N points per period misses
        O((2 pi / N)^2) of its area (an ellipse sampled uniformly: exactly the factor
        ``sin(2 pi / N) / (2 pi / N)``).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if np.isnan(x).any() or np.isnan(y).any():  # a curve with a missing point has no area
        return math.nan
    if _reversals(y) < _reversals(x):  # slab along the smoother signal: fewer lines per slab, same area
        x, y = y, x
    run = np.roll(x, -1) - x
    slope = np.divide(np.roll(y, -1) - y, run, out=np.zeros_like(run), where=run != 0.0)
    events, rank = np.unique(x, return_inverse=True)  # rank: each point's slab edge (events[rank] == x)
    if events.size < 2:
        return 0.0
    # lines that swap by less than this (rounding, at a crossing already cut) do not cross: the area such
    # a swap could hold is below rounding of the result
    tol = 1e-12 * float(np.max(np.abs(y), initial=0.0))
    rank_next = np.roll(rank, -1)
    lines = _slab_lines(np.arange(x.size), np.minimum(rank, rank_next), np.maximum(rank, rank_next), events,
                        x, y, slope)
    fresh = lines
    while True:
        # the slabs where lines cross are cut at the crossings and sliced again, alone: the other slabs'
        # lines stay as they are (they had no crossing to cut); a crossing that rounds onto a slab's edge is
        # below rounding: stop
        cuts, cut_slabs = _crossing_cuts(fresh, events, tol)
        if cuts.size == 0:
            break
        finer = np.unique(np.r_[events, cuts])
        lines, fresh = _recut(lines, cut_slabs, events, finer, x, y, slope)
        events = finer
    slab, yl, yr, _, edge = lines
    same = slab[1:] == slab[:-1]  # consecutive lines of one slab
    # winding number above each line: the running sum of the x-directions of the lines below it in its slab
    direction = np.sign(run[edge])
    cum = np.cumsum(direction)
    first = np.flatnonzero(np.r_[True, ~same])
    winding = cum - np.repeat(cum[first] - direction[first], np.diff(np.r_[first, slab.size]))
    gap_mid = 0.5 * ((yl[1:] + yr[1:]) - (yl[:-1] + yr[:-1]))
    width = np.diff(events)[slab[:-1]]
    return float(np.sum((np.abs(winding[:-1]) * gap_mid * width)[same]))


def _slab_lines(edge: np.ndarray, lo: np.ndarray, hi: np.ndarray, events: np.ndarray, x: np.ndarray,
                y: np.ndarray, slope: np.ndarray) -> tuple:
    """Every (edge, slab) pair: the edge's line across the slab, for the edges ``edge`` (ascending) spanning
    the slabs ``lo <= slab < hi`` (0 slabs: a vertical edge); as ``(slab, y_left, y_right, slope, edge)``
    sorted by slab, then by height at the slab's middle (ties in edge order)."""
    span = hi - lo
    edge = np.repeat(edge, span)
    slab = np.repeat(lo, span) + np.arange(edge.size) - np.repeat(np.cumsum(span) - span, span)
    line_slope = slope[edge]
    yl = y[edge] + line_slope * (events[slab] - x[edge])
    yr = y[edge] + line_slope * (events[slab + 1] - x[edge])
    order = np.lexsort((yl + yr, slab))
    return slab[order], yl[order], yr[order], line_slope[order], edge[order]


def _crossing_cuts(lines: tuple, events: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Where two lines of one slab cross inside it: ``(cuts, slabs)``, the crossings' abscissae strictly
    inside their slabs (none: nothing to cut) and the slabs they cut. Lines that swap by at most ``tol``
    do not cross."""
    slab, yl, yr, line_slope, _ = lines
    same = slab[1:] == slab[:-1]
    crossed = same & ((yl[1:] < yl[:-1] - tol) | (yr[1:] < yr[:-1] - tol))
    if not crossed.any():
        return np.zeros(0), np.zeros(0, dtype=slab.dtype)
    # every pair of lines of the slabs where two neighbours swap
    group = np.flatnonzero(np.r_[True, ~same])
    end = np.r_[group[1:], slab.size]
    bad = np.isin(slab[group], slab[:-1][crossed])
    first, count = group[bad], (end - group)[bad]
    i = np.repeat(first, count) + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    partners = np.repeat(first + count, count) - i - 1  # lines above line i in its slab
    a = np.repeat(i, partners)
    b = a + 1 + np.arange(partners.sum()) - np.repeat(np.cumsum(partners) - partners, partners)
    left, right = yl[a] - yl[b], yr[a] - yr[b]
    swap = ((left > tol) & (right < -tol)) | ((left < -tol) & (right > tol))
    a, b = a[swap], b[swap]
    xl = events[slab[a]]
    with np.errstate(divide="ignore", invalid="ignore"):
        cuts = xl + (yl[a] - yl[b]) / (line_slope[b] - line_slope[a])
    inside = (cuts > xl) & (cuts < events[slab[a] + 1])
    return cuts[inside], np.unique(slab[a][inside])


def _recut(lines: tuple, cut_slabs: np.ndarray, events: np.ndarray, finer: np.ndarray, x: np.ndarray,
           y: np.ndarray, slope: np.ndarray) -> tuple[tuple, tuple]:
    """The lines on the finer slab edges ``finer`` (``events`` and the cuts inside ``cut_slabs``):
    ``(all lines, the new ones)``. The lines of the other slabs are kept (their slab renumbered); those of the
    cut slabs are sliced again; the result is what :func:`_slab_lines` gives on ``finer`` for every edge."""
    slab = lines[0]
    cut = np.isin(slab, cut_slabs)
    by_edge = np.flatnonzero(cut)[np.argsort(lines[4][cut], kind="stable")]  # (edge, slab) order
    old = slab[by_edge]
    fresh = _slab_lines(lines[4][by_edge], np.searchsorted(finer, events[old]), np.searchsorted(finer, events[old + 1]),
                        finer, x, y, slope)
    kept = [column[~cut] for column in lines]
    kept[0] = np.searchsorted(finer, events)[kept[0]]  # each old slab edge's index among the finer ones
    at = np.searchsorted(kept[0], fresh[0])  # the kept and the new slabs are distinct: a merge
    return tuple(np.insert(k, at, f) for k, f in zip(kept, fresh)), fresh


def _reversals(x: np.ndarray) -> int:
    """Number of reversals of direction along the closed sequence x."""
    step = np.sign(np.diff(np.r_[x, x[:1]]))
    step = step[step != 0]
    return int(np.count_nonzero(step != np.roll(step, 1)))


def mean_loop_area(t_s: np.ndarray, x: np.ndarray, y: np.ndarray, t0_s: float, period_s: float,
                   periods: int, interval_s: float | None = None) -> float:
    """:func:`loop_area` per period, averaged over consecutive periods.

    Parameters
    ----------
    t_s : array_like
        Sample times, s (uniform).
    x, y : array_like
        The loop's two signals, units X and Y.
    t0_s : float
        Start of the first period, s.
    period_s : float
        Period, s.
    periods : int
        Number of periods averaged (>= 1).
    interval_s : float, optional
        Sample interval of the run the samples come from, s (default: the median of ``diff(t_s)``).

    Returns
    -------
    float
        Mean over ``i < periods`` of the loop area of the samples ``t0 + i T <= t < t0 + (i + 1) T``, each
        closed by the segment from its last sample back to its first, X*Y.
    """
    t, x, y = (np.asarray(a, float) for a in (t_s, x, y))
    areas = []
    for i in range(periods):
        one = window_mask(t, t0_s + i * period_s, t0_s + (i + 1) * period_s, interval_s)
        areas.append(loop_area(x[one], y[one]))
    return float(np.mean(areas))


def residual_hysteresis_pct(r: np.ndarray, y: np.ndarray, range_um: float) -> float:
    """Residual hysteresis of one period of a loop ``y`` vs ``r``: its widest vertical opening once the straight
    line is removed, percent of the range.

    ``d = y - (a + b r)`` with ``(a, b)`` the least-squares line through the samples; the period is cut at
    ``r``'s minimum and maximum into its rising and its falling branch (a command rises monotonically on one
    and falls on the other), each read as ``d`` piecewise linear in ``r``; the width is
    ``max |d_fall(r) - d_rise(r)|`` over every sample's ``r`` both branches cover (exact for the polygons).

    Parameters
    ----------
    r, y : array_like, shape (n,)
        One period of the command and the response, um (``r`` not constant).
    range_um : float
        The scanned range, um.

    Returns
    -------
    float
        ``100 width / range_um``; 0 for a straight line, ``100 |sin phi|`` for the ellipse
        ``y = A sin(wt - phi)`` against ``r = A sin(wt)`` (range 2A); NaN if a sample is NaN.
    """
    r, y = np.asarray(r, float), np.asarray(y, float)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(y))) or np.ptp(r) == 0:
        return math.nan
    b, a = np.polyfit(r, y, 1)
    d = y - (a + b * r)
    lo, hi = int(np.argmin(r)), int(np.argmax(r))
    rr, dd = np.roll(r, -lo), np.roll(d, -lo)  # the period from its minimum: rising to hi, then falling
    top = (hi - lo) % r.size
    rise_r, rise_d = rr[:top + 1], dd[:top + 1]
    fall_r, fall_d = np.r_[rr[top:], rr[:1]][::-1], np.r_[dd[top:], dd[:1]][::-1]
    rise_r, fall_r = np.maximum.accumulate(rise_r), np.maximum.accumulate(fall_r)  # np.interp needs them sorted
    levels = np.unique(np.r_[rise_r, fall_r])
    levels = levels[(levels >= max(rise_r[0], fall_r[0])) & (levels <= min(rise_r[-1], fall_r[-1]))]
    width = np.abs(np.interp(levels, fall_r, fall_d) - np.interp(levels, rise_r, rise_d))
    return 100.0 * float(width.max()) / range_um


def phase_lag_deg(t_s: np.ndarray, r: np.ndarray, y: np.ndarray, frequency_hz: float) -> float:
    """Phase lag of ``y`` behind ``r`` at the command frequency, deg: single-bin DFT over whole periods.

    ``R = sum r_k exp(-i w t_k)``, ``Y`` likewise (``w = 2 pi frequency_hz``; the samples span whole
    periods, uniformly sampled), and the lag is ``-arg(Y / R)`` in (-180, 180]: a pure delay tau gives
    ``360 f tau`` (wrapped), a first-order lag of time constant T ``atan(w T)``; NaN if a sample is NaN.
    """
    t, r, y = (np.asarray(a, float) for a in (t_s, r, y))
    phasor = np.exp(-2j * np.pi * frequency_hz * t)
    ratio = np.sum(y * phasor) / np.sum(r * phasor)
    return -math.degrees(math.atan2(ratio.imag, ratio.real)) if np.isfinite(ratio) else math.nan


# --------------------------------------------------------------------------------------------------
# Control effort
# --------------------------------------------------------------------------------------------------


#: A command counts as saturated when it lies beyond the amplifier's range by more than this,
#: V: ten times the Preisach dead-band, so that sensor-noise dither of a loop resting at 0 V
#: (commands of -0.1 to -1 mV) is not counted as saturation.
SATURATION_TOL_V = 0.01


def control_effort(t_s: np.ndarray, V_V: np.ndarray, V_cmd_V: np.ndarray, min_V: float, max_V: float,
                   interval_s: float | None = None) -> dict[str, float]:
    """Control effort of a run.

    Parameters
    ----------
    t_s : array_like
        Sample times, s (uniform).
    V_V : array_like
        Voltage applied to the plant (amplifier output), V.
    V_cmd_V : array_like
        Controller's voltage command before the amplifier, V.
    min_V, max_V : float
        Amplifier output range, V.
    interval_s : float, optional
        Sample interval, s (default: the median of ``diff(t_s)``).

    Returns
    -------
    dict
        ``peak_voltage_V`` = ``max |V_V|``; ``peak_command_voltage_V`` = ``max |V_cmd_V|`` (shows impulsive
        commands the amplifier clips); ``rms_voltage_V`` = ``sqrt(mean(V_V^2))``; ``peak_slew_V_per_s`` =
        ``max |diff(V_V) / diff(t)|``; ``saturation_time_s`` = (number of samples with ``V_cmd_V`` outside
        ``[min_V - SATURATION_TOL_V, max_V + SATURATION_TOL_V]``) times the sample interval (the median of
        ``diff(t)``); ``saturation_fraction`` = that number over the number of samples.
    """
    t = np.asarray(t_s, float)
    effort = EffortStats(min_V, max_V)
    effort.add(t, V_V, V_cmd_V)
    return effort.result(median_interval_s(t) if interval_s is None else interval_s)


class EffortStats:
    """The sums and extremes :func:`control_effort` is made of, over a run seen in consecutive chunks.

    Parameters
    ----------
    min_V, max_V : float
        Amplifier output range, V.

    Notes
    -----
    ``add`` the chunks in order (the slew across a chunk boundary is kept); ``result`` gives what
    :func:`control_effort` gives on the whole run: the extremes exactly, the RMS to rounding (the sum of
    squares is summed per chunk).
    """

    def __init__(self, min_V: float, max_V: float) -> None:
        self.min_V, self.max_V = min_V, max_V
        self.samples, self.saturated = 0, 0
        self.sum_sq_V2 = 0.0
        self.peak_V = self.peak_command_V = -np.inf
        self.peak_slew_V_per_s = 0.0
        self._last: tuple[float, float] | None = None  # (t, V) of the previous chunk's last sample

    def add(self, t_s: np.ndarray, V_V: np.ndarray, V_cmd_V: np.ndarray) -> None:
        """Take the next chunk (sample times in s, applied voltage and command in V)."""
        t, v, v_cmd = (np.asarray(a, float) for a in (t_s, V_V, V_cmd_V))
        if t.size == 0:
            return
        self.samples += t.size
        self.saturated += int(np.count_nonzero((v_cmd < self.min_V - SATURATION_TOL_V)
                                               | (v_cmd > self.max_V + SATURATION_TOL_V)))
        self.sum_sq_V2 += float(np.sum(v**2))
        self.peak_V = float(np.maximum(self.peak_V, np.max(np.abs(v))))
        self.peak_command_V = float(np.maximum(self.peak_command_V, np.max(np.abs(v_cmd))))
        tt, vv = (t, v) if self._last is None else (np.r_[self._last[0], t], np.r_[self._last[1], v])
        if tt.size > 1:
            self.peak_slew_V_per_s = float(np.maximum(self.peak_slew_V_per_s, peak_slew_V_per_s(tt, vv)))
        self._last = (float(t[-1]), float(v[-1]))

    def result(self, interval_s: float) -> dict[str, float]:
        """The keys of :func:`control_effort`; ``interval_s`` is the run's sample interval, s."""
        return {
            "peak_voltage_V": self.peak_V,
            "peak_command_voltage_V": self.peak_command_V,
            "rms_voltage_V": math.sqrt(self.sum_sq_V2 / self.samples),
            "peak_slew_V_per_s": self.peak_slew_V_per_s,
            "saturation_time_s": self.saturated * interval_s,
            "saturation_fraction": self.saturated / self.samples,
        }


def peak_slew_V_per_s(t_s: np.ndarray, V_V: np.ndarray) -> float:
    """Largest rate of change of a voltage between consecutive samples, V/s.

    Parameters
    ----------
    t_s : array_like
        Sample times, s (increasing).
    V_V : array_like
        Voltage, V.

    Returns
    -------
    float
        ``max |diff(V_V) / diff(t_s)|``; NaN for fewer than two samples. Over a periodic command's
        steady-state window it is the steady-state slew (``steady_slew_V_per_s``), which leaves out the
        start-up transient that ``peak_slew_V_per_s`` over the whole run may be; a sine of amplitude A and
        frequency f gives 2 pi f A (to the sampling: the factor ``sin(pi f dt) / (pi f dt)``).
    """
    t, v = np.asarray(t_s, float), np.asarray(V_V, float)
    return float(np.max(np.abs(np.diff(v) / np.diff(t)))) if t.size > 1 else math.nan


def median_interval_s(t: np.ndarray) -> float:
    """Sample interval of a run: the median of ``diff(t)`` (0 for fewer than two samples)."""
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0


def window_mask(t: np.ndarray, t0: float, t1: float, interval_s: float | None = None) -> np.ndarray:
    """Samples with t0 <= t < t1, robust to rounding of the time grid (of interval ``interval_s``, default
    the median of ``diff(t)``: a chunk of a run passes the whole run's)."""
    half = 0.5 * (median_interval_s(t) if interval_s is None else interval_s)
    return (t >= t0 - half) & (t < t1 - half)


def sample_interval_s(n_samples: int, dt_s: float, chunk_samples: int = 1 << 16) -> float:
    """The sample interval :func:`control_effort` and the windows use on a run ``t_k = k dt_s``, ``k < n``.

    Parameters
    ----------
    n_samples : int
        Samples of the run.
    dt_s : float
        Loop period, s.
    chunk_samples : int, optional
        Samples looked at at a time.

    Returns
    -------
    float
        ``median(diff(arange(n_samples) * dt_s))``, s, exactly, without holding the whole time grid:
        the differences take a few distinct values (rounding of ``k dt_s``), counted chunk by chunk.
    """
    counts: collections.Counter = collections.Counter()
    for k0 in range(0, n_samples - 1, chunk_samples):
        values, found = np.unique(np.diff(np.arange(k0, min(n_samples, k0 + chunk_samples + 1)) * dt_s),
                                  return_counts=True)
        counts.update(dict(zip(values.tolist(), found.tolist())))
    if not counts:
        return 0.0
    values = sorted(counts)
    cumulative = np.cumsum([counts[v] for v in values])
    m = n_samples - 1  # differences; np.median: the middle one, or the mean of the two middle ones
    low, high = (values[int(np.searchsorted(cumulative, i, side="right"))] for i in ((m - 1) // 2, m // 2))
    return float(np.mean([low, high]))
