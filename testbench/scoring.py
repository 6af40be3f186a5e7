"""Scores of one closed-loop run: step response, tracking, hysteresis loops and control effort.

Every metric is a function of sampled signals with its exact definition in its docstring; :func:`score_run`
applies them to a run's DataFrame (columns ``t_s, r_um, y_um, y_meas_um, V_hat_V, V_cmd_V, V_V, V_eff_V``;
``V_hat_V`` optional). The tracking error is ``e = r - y`` in um, with ``y`` the true tip displacement ``y_um`` unless told otherwise.
Signals are assumed sampled at the (uniform) loop rate.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pandas as pd

from piezobench import defaults as D
from piezobench.testbench.config import PERIODIC_TYPES, Scenario

__all__ = [
    "SCORE_KEYS",
    "SCORE_TEXT_KEYS",
    "SETTLING_VERIFY_S",
    "STEP_MAX_DURATION_S",
    "EffortStats",
    "ErrorStats",
    "ScoreParams",
    "Settling",
    "StreamScore",
    "control_effort",
    "loop_area",
    "mean_loop_area",
    "next_step_duration_s",
    "max_error_um",
    "overshoot_pct",
    "rise_time_s",
    "rms_error_um",
    "sample_interval_s",
    "score_params",
    "score_run",
    "settling",
    "steady_state_error_um",
    "steady_window",
    "verify_window_s",
]

#: Keys of the dict returned by :func:`score_run`, in table order.
SCORE_KEYS = (
    "settling_time_s", "rise_time_s", "overshoot_pct", "steady_state_error_um",
    "rms_error_um", "rms_error_pct", "max_error_um", "max_error_pct",
    "loop_area_um2", "voltage_loop_area_V_um", "vhat_loop_area_V_um",
    "peak_voltage_V", "peak_command_voltage_V", "rms_voltage_V", "peak_slew_V_per_s",
    "saturation_time_s", "saturation_fraction",
)

#: Text keys of the dict returned by :func:`score_run` (after :data:`SCORE_KEYS`): why a step's settling
#: time is missing ("" when it is verified or the command is not a step).
SCORE_TEXT_KEYS = ("settling_note",)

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
             band_pct: float = 2.0, verify_s: float = SETTLING_VERIFY_S) -> Settling:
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
    """Record length to run a step again with, or None when the step run need not be extended.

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
        voltage-displacement loops ``V_V`` or ``V_hat_V`` vs ``y_um``); zero for a curve that retraces
        itself (perfect tracking: ``r = y``). Sampling a smooth loop with N points per period misses
        O((2 pi / N)^2) of its area (an ellipse sampled uniformly: exactly the factor
        ``sin(2 pi / N) / (2 pi / N)``).
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    if _reversals(y) < _reversals(x):  # slab along the smoother signal: fewer lines per slab, same area
        x, y = y, x
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    run = x1 - x
    slope_all = np.divide(y1 - y, run, out=np.zeros_like(run), where=run != 0.0)
    events = np.unique(x)
    # lines that swap by less than this (rounding, at a crossing already cut) do not cross: the area such
    # a swap could hold is below rounding of the result
    tol = 1e-12 * float(np.max(np.abs(y), initial=0.0))
    while True:
        if events.size < 2:
            return 0.0
        # every (edge, slab) pair: the edge's line across the slab, sorted by slab then height at the middle
        i0 = np.searchsorted(events, np.minimum(x, x1))
        span = np.searchsorted(events, np.maximum(x, x1)) - i0  # slabs each edge spans (0: vertical edge)
        edge = np.repeat(np.arange(x.size), span)
        slab = np.repeat(i0, span) + np.arange(edge.size) - np.repeat(np.cumsum(span) - span, span)
        slope = slope_all[edge]
        yl = y[edge] + slope * (events[slab] - x[edge])
        yr = y[edge] + slope * (events[slab + 1] - x[edge])
        order = np.lexsort((yl + yr, slab))
        slab, yl, yr, slope, edge = slab[order], yl[order], yr[order], slope[order], edge[order]
        same = slab[1:] == slab[:-1]  # consecutive lines of one slab
        crossed = same & ((yl[1:] < yl[:-1] - tol) | (yr[1:] < yr[:-1] - tol))
        if not crossed.any():
            break
        # cut the slabs where lines cross at every crossing of two of their lines (all pairs of lines of
        # those slabs), and slice again; a crossing that rounds onto a slab's edge is below rounding: stop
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
            cuts = xl + (yl[a] - yl[b]) / (slope[b] - slope[a])
        cuts = cuts[(cuts > xl) & (cuts < events[slab[a] + 1])]
        if np.isin(cuts, events).all():
            break
        events = np.unique(np.r_[events, cuts])
    # winding number above each line: the running sum of the x-directions of the lines below it in its slab
    direction = np.sign(run[edge])
    cum = np.cumsum(direction)
    first = np.flatnonzero(np.r_[True, ~same])
    winding = cum - np.repeat(cum[first] - direction[first], np.diff(np.r_[first, slab.size]))
    gap_mid = 0.5 * ((yl[1:] + yr[1:]) - (yl[:-1] + yr[:-1]))
    width = np.diff(events)[slab[:-1]]
    return float(np.sum((np.abs(winding[:-1]) * gap_mid * width)[same]))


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
        one = _window(t, t0_s + i * period_s, t0_s + (i + 1) * period_s, interval_s)
        areas.append(loop_area(x[one], y[one]))
    return float(np.mean(areas))


# --------------------------------------------------------------------------------------------------
# Control effort
# --------------------------------------------------------------------------------------------------


#: A command counts as saturated when it lies beyond the amplifier's range by more than this,
#: V: ten times the Preisach dead-band, so that sensor-noise dither of a loop resting at 0 V
#: (commands of -0.1 to -1 mV) is not counted as saturation.
SATURATION_TOL_V = 0.01


def control_effort(t_s: np.ndarray, V_V: np.ndarray, V_cmd_V: np.ndarray, min_V: float, max_V: float
                   ) -> dict[str, float]:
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
    return effort.result(_interval(t))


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
            self.peak_slew_V_per_s = float(np.maximum(self.peak_slew_V_per_s,
                                                      np.max(np.abs(np.diff(vv) / np.diff(tt)))))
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


def _interval(t: np.ndarray) -> float:
    """Sample interval of a run: the median of ``diff(t)`` (0 for fewer than two samples)."""
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0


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


# --------------------------------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScoreParams:
    """What :func:`score_run` needs to know about the command.

    Attributes
    ----------
    command_type : str
        ``step``, ``staircase``, ``sine``, ``triangle`` or ``csv``.
    start_s : float
        Start of the command (the step time), s.
    end_s : float
        End of the scored part: the earlier of the command's end and the run's end, s (``inf`` = run end).
    offset_um : float
        Command before the step / periodic offset, um.
    amplitude_um : float
        Step size (step) or peak-to-peak amplitude, um.
    range_um : float
        Range of the command, um (for the errors in percent).
    frequency_hz : float or None
        Frequency of a periodic command, Hz.
    settling_band_pct : float
        Settling band, percent of the step size.
    settling_verify_s : float
        Settling verification window, s (:func:`settling`, :func:`verify_window_s`).
    steady_periods : int
        Full periods scored at the end of a periodic command.
    min_V, max_V : float
        Amplifier range, V.
    """

    command_type: str
    start_s: float
    range_um: float
    end_s: float = math.inf
    offset_um: float = 0.0
    amplitude_um: float = math.nan
    frequency_hz: float | None = None
    settling_band_pct: float = 2.0
    settling_verify_s: float = SETTLING_VERIFY_S
    steady_periods: int = 2
    min_V: float = 0.0
    max_V: float = 60.0


def score_params(scenario: Scenario) -> ScoreParams:
    """The :class:`ScoreParams` of a scenario."""
    cmd = scenario.command
    return ScoreParams(
        command_type=cmd.type, start_s=cmd.start_s, end_s=min(cmd.end_s, scenario.duration_s),
        offset_um=cmd.offset_um, amplitude_um=cmd.amplitude_um if cmd.amplitude_um is not None else math.nan,
        range_um=cmd.range_um, frequency_hz=cmd.frequency_hz,
        settling_band_pct=scenario.scoring.settling_band_pct, steady_periods=scenario.scoring.steady_periods,
        min_V=scenario.amplifier.min_V, max_V=scenario.amplifier.max_V)


def steady_window(params: ScoreParams, t_end_s: float) -> tuple[float, float]:
    """Steady-state window of a periodic command: its last ``steady_periods`` full periods.

    Parameters
    ----------
    params : ScoreParams
        With ``frequency_hz`` set.
    t_end_s : float
        End of the run, s (the last sample's time plus one loop period).

    Returns
    -------
    (float, float)
        ``(t0, t1)``, s, with ``t1 = start_s + n / f`` for the largest whole ``n`` such that
        ``t1 <= min(end_s, t_end_s)`` and ``t0 = t1 - steady_periods / f``; scored samples satisfy
        ``t0 <= t < t1``. ``t0 < start_s`` means the run holds too few periods.
    """
    f = params.frequency_hz
    end = min(params.end_s, t_end_s)
    n = math.floor((end - params.start_s) * f + 1e-9)
    t1 = params.start_s + n / f
    return t1 - params.steady_periods / f, t1


def _window(t: np.ndarray, t0: float, t1: float, interval_s: float | None = None) -> np.ndarray:
    """Samples with t0 <= t < t1, robust to rounding of the time grid (of interval ``interval_s``, default
    the median of ``diff(t)``: a chunk of a run passes the whole run's)."""
    half = 0.5 * (_interval(t) if interval_s is None else interval_s)
    return (t >= t0 - half) & (t < t1 - half)


def _as_params(spec: Scenario | ScoreParams | Mapping[str, Any]) -> ScoreParams:
    if isinstance(spec, ScoreParams):
        return spec
    if isinstance(spec, Scenario):
        return score_params(spec)
    names = {f.name for f in fields(ScoreParams)}
    return ScoreParams(**{k: v for k, v in spec.items() if k in names})


def score_run(df: pd.DataFrame, spec: Scenario | ScoreParams | Mapping[str, Any],
              position: str = "y_um") -> dict[str, float | str]:
    """Score one run.

    Parameters
    ----------
    df : pandas.DataFrame
        The run, sampled at the loop rate, with columns ``t_s, r_um, y_um, V_cmd_V, V_V`` (and
        ``y_meas_um`` when scoring the measurement, ``V_hat_V`` for the V_hat loop).
    spec : Scenario, ScoreParams or mapping
        The scenario, or the :class:`ScoreParams` (a mapping is passed to ``ScoreParams(**mapping)``;
        unknown keys are ignored).
    position : str, optional
        Column scored as the tip displacement ``y`` (default the true tip ``y_um``; ``y_meas_um`` scores
        what the sensor saw).

    Returns
    -------
    dict
        Keys :data:`SCORE_KEYS` (numbers) and :data:`SCORE_TEXT_KEYS` (text):

        - step commands, on ``start_s <= t < end_s``, with ``y_final = offset_um + amplitude_um`` and step
          size ``amplitude_um``: ``settling_time_s`` (:func:`settling` with ``settling_band_pct`` and
          ``settling_verify_s``; NaN unless verified, ``settling_note`` then says why), ``rise_time_s``,
          ``overshoot_pct`` and ``steady_state_error_um`` (:func:`steady_state_error_um`: mean ``e`` over
          the verification window after the settling time; NaN if not settled); NaN for other commands.
        - sine/triangle: ``rms_error_um``, ``max_error_um`` over :func:`steady_window` and the same in
          percent of ``range_um``; three loops by :func:`mean_loop_area`, per period averaged over the
          ``steady_periods`` periods of that window: ``loop_area_um2`` (``r_um`` vs ``y``),
          ``voltage_loop_area_V_um`` (applied voltage ``V_V`` vs ``y``) and ``vhat_loop_area_V_um``
          (``V_hat_V`` vs ``y``: the plant as the linear controller sees it; NaN without that column);
          all NaN if the run holds fewer than ``steady_periods`` periods.
        - staircase/csv: ``rms_error_*`` and ``max_error_*`` over ``start_s <= t < end_s``; loops NaN.
        - step: tracking errors and loop areas NaN.
        - all commands: :func:`control_effort` over the whole run.
    """
    p = _as_params(spec)
    t = df["t_s"].to_numpy(float)
    r, y = df["r_um"].to_numpy(float), df[position].to_numpy(float)
    interval = _interval(t)
    scores = _blank_scores()
    scores.update(control_effort(t, df["V_V"].to_numpy(float), df["V_cmd_V"].to_numpy(float), p.min_V, p.max_V))
    active = _window(t, p.start_s, p.end_s, interval)

    if p.command_type == "step":
        ts, ys = t[active], y[active]
        final = p.offset_um + p.amplitude_um
        settled = settling(ts, ys, p.start_s, final, p.amplitude_um, p.settling_band_pct, p.settling_verify_s)
        scores.update(
            settling_time_s=settled.time_s, settling_note=settled.note,
            rise_time_s=rise_time_s(ts, ys, p.start_s, p.offset_um, p.amplitude_um),
            overshoot_pct=overshoot_pct(ts, ys, p.start_s, final, p.amplitude_um),
            steady_state_error_um=steady_state_error_um(ts, r[active] - ys, settled, p.start_s,
                                                        p.settling_verify_s))
        return scores

    if p.command_type in PERIODIC_TYPES:
        # the run covers [t[0], t[-1] + dt): its last sample holds until the run's end
        t_end = float(t[-1] + (t[1] - t[0])) if t.size > 1 else float(t[-1])
        scores.update(_steady_scores(p, t_end, interval, df, position))
        return scores
    errors = ErrorStats()
    errors.add(r[active] - y[active])
    scores.update(_error_scores(p, errors))
    return scores


def _blank_scores() -> dict[str, float | str]:
    scores: dict[str, float | str] = dict.fromkeys(SCORE_KEYS, math.nan)
    scores.update(dict.fromkeys(SCORE_TEXT_KEYS, ""))
    return scores


def _error_scores(p: ScoreParams, errors: ErrorStats) -> dict[str, float]:
    """The tracking-error keys of :func:`score_run`, in um and in percent of the command's range."""
    return {"rms_error_um": errors.rms_um, "max_error_um": errors.max_um,
            "rms_error_pct": 100.0 * errors.rms_um / p.range_um, "max_error_pct": 100.0 * errors.max_um / p.range_um}


def _steady_scores(p: ScoreParams, t_end_s: float, interval_s: float, df: pd.DataFrame, position: str) -> dict:
    """The loop areas and errors of a periodic command over :func:`steady_window` (``{}`` if the run ends
    too early); ``df`` holds at least the window's samples of a run ending at ``t_end_s``."""
    t0, t1 = steady_window(p, t_end_s)
    if t0 < p.start_s - 1e-9:
        return {}
    t = df["t_s"].to_numpy(float)
    r, y = df["r_um"].to_numpy(float), df[position].to_numpy(float)
    window = _window(t, t0, t1, interval_s)
    loop = {"loop_area_um2": r, "voltage_loop_area_V_um": df["V_V"].to_numpy(float)}
    if "V_hat_V" in df.columns:
        loop["vhat_loop_area_V_um"] = df["V_hat_V"].to_numpy(float)
    scores = {key: mean_loop_area(t, x, y, t0, 1.0 / p.frequency_hz, p.steady_periods, interval_s)
              for key, x in loop.items()}
    errors = ErrorStats()
    errors.add(r[window] - y[window])
    return {**scores, **_error_scores(p, errors)}


class StreamScore:
    """:func:`score_run` of a long run of a periodic, staircase or csv command, fed chunk by chunk.

    What the scores need is kept, nothing else: the samples of a periodic command's
    :func:`steady_window` at the loop rate (all columns: the loops and the plots need them), and for
    every command the control effort's and (staircase, csv) the tracking error's sums and extremes
    (:class:`EffortStats`, :class:`ErrorStats`). The scores are those of :func:`score_run` on the whole
    run: the same functions on the same samples, the sums of squares added per chunk (RMS values equal
    to rounding, 1e-15 relative).

    Parameters
    ----------
    params : ScoreParams
        Of a command other than a step.
    n_samples : int
        Samples of the run, at ``t_k = k dt_s``.
    dt_s : float
        Loop period, s.
    position : str, optional
        Column scored as the tip displacement (as in :func:`score_run`).
    """

    def __init__(self, params: ScoreParams, n_samples: int, dt_s: float, position: str = "y_um") -> None:
        if params.command_type == "step":
            raise ValueError("a step run is scored whole (score_run): its settling needs the record")
        self.params, self.position = params, position
        self.interval_s = sample_interval_s(n_samples, dt_s)
        self.t_end_s = (n_samples - 1) * dt_s + dt_s  # as score_run: t[-1] + (t[1] - t[0])
        self.periodic = params.command_type in PERIODIC_TYPES
        self.window = steady_window(params, self.t_end_s) if self.periodic else (params.start_s, params.end_s)
        self.effort = EffortStats(params.min_V, params.max_V)
        self.errors = ErrorStats()
        self._kept: list[pd.DataFrame] = []

    def add(self, chunk: Mapping[str, np.ndarray]) -> None:
        """Take the next chunk: columns ``t_s, r_um, y_um, V_cmd_V, V_V`` (and the others) as arrays."""
        t = np.asarray(chunk["t_s"], float)
        self.effort.add(t, chunk["V_V"], chunk["V_cmd_V"])
        inside = _window(t, *self.window, self.interval_s)
        if not inside.any():
            return
        if self.periodic:
            self._kept.append(pd.DataFrame({key: np.asarray(v)[inside] for key, v in chunk.items()}))
        else:
            self.errors.add(np.asarray(chunk["r_um"], float)[inside] - np.asarray(chunk[self.position], float)[inside])

    @property
    def steady(self) -> pd.DataFrame | None:
        """The kept samples of a periodic command's steady-state window (None for other commands)."""
        if not self.periodic:
            return None
        return pd.concat(self._kept, ignore_index=True) if self._kept else pd.DataFrame()

    def result(self) -> dict[str, float | str]:
        """The dict :func:`score_run` returns for the whole run."""
        scores = _blank_scores()
        scores.update(self.effort.result(self.interval_s))
        if self.periodic:
            steady = self.steady
            if len(steady):
                scores.update(_steady_scores(self.params, self.t_end_s, self.interval_s, steady, self.position))
        else:
            scores.update(_error_scores(self.params, self.errors))
        return scores
