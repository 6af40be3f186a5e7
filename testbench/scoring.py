"""Scores of one closed-loop run: step response, tracking, hysteresis loops and control effort.

Every metric is a function of sampled signals with its exact definition in its docstring; :func:`score_run`
applies them to a run's DataFrame (columns ``t_s, r_um, y_um, y_meas_um, V_cmd_V, V_V, V_eff_V``). The
tracking error is ``e = r - y`` in um, with ``y`` the true tip displacement ``y_um`` unless told otherwise.
Signals are assumed sampled at the (uniform) loop rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pandas as pd

from piezobench.testbench.scenario import PERIODIC_TYPES, Scenario

__all__ = [
    "SCORE_KEYS",
    "ScoreParams",
    "control_effort",
    "loop_area",
    "max_error_um",
    "overshoot_pct",
    "rise_time_s",
    "rms_error_um",
    "score_params",
    "score_run",
    "settling_time_s",
    "steady_state_error_um",
    "steady_window",
]

#: Keys of the dict returned by :func:`score_run`, in table order.
SCORE_KEYS = (
    "settling_time_s", "rise_time_s", "overshoot_pct", "steady_state_error_um",
    "rms_error_um", "rms_error_pct", "max_error_um", "max_error_pct",
    "loop_area_um2", "voltage_loop_area_V_um",
    "peak_voltage_V", "peak_command_voltage_V", "rms_voltage_V", "peak_slew_V_per_s",
    "saturation_time_s", "saturation_fraction",
)


# --------------------------------------------------------------------------------------------------
# Step metrics
# --------------------------------------------------------------------------------------------------


def settling_time_s(t_s: np.ndarray, y: np.ndarray, t_step_s: float, y_final: float, step_size: float,
                    band_pct: float = 2.0) -> float:
    """Settling time of a step response.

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
        Step size, unit of ``y``; the band is ``band_pct / 100 * |step_size|`` around ``y_final``.
    band_pct : float, optional
        Band half-width, percent of the step size (default 2).

    Returns
    -------
    float
        ``t_k - t_step_s`` for the last sample ``t_k >= t_step_s`` with ``|y_k - y_final| > band``, s;
        0 if no sample after the step is outside the band; NaN if the last sample is outside (the
        response never settles within the record).
    """
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    after = t >= t_step_s
    outside = np.abs(y[after] - y_final) > band_pct / 100.0 * abs(step_size)
    if not outside.any():
        return 0.0
    if outside[-1]:
        return math.nan
    return float(t[after][np.flatnonzero(outside)[-1]] - t_step_s)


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
    """10-90 % rise time of a step response.

    Parameters
    ----------
    t_s : array_like
        Sample times, s.
    y : array_like
        Response, unit of ``step_size``.
    t_step_s : float
        Time of the step, s.
    y_initial : float
        Command before the step, unit of ``y``.
    step_size : float
        Step size (negative for a step down), unit of ``y``.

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
    """Percent overshoot of a step response.

    Parameters
    ----------
    t_s : array_like
        Sample times, s.
    y : array_like
        Response, unit of ``step_size``.
    t_step_s : float
        Time of the step, s.
    y_final : float
        Final command, unit of ``y``.
    step_size : float
        Step size (negative for a step down), unit of ``y``.

    Returns
    -------
    float
        ``100 max(0, max_k sign(step_size) (y_k - y_final)) / |step_size|`` over samples ``t_k >= t_step_s``,
        percent (0 when the response never passes the final command).
    """
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    beyond = math.copysign(1.0, step_size) * (y[t >= t_step_s] - y_final)
    return 100.0 * max(0.0, float(beyond.max())) / abs(step_size)


def steady_state_error_um(t_s: np.ndarray, e_um: np.ndarray, fraction: float = 0.1) -> float:
    """Mean tracking error over the last part of a record.

    Parameters
    ----------
    t_s : array_like
        Sample times of the record, s.
    e_um : array_like
        Tracking error ``r - y``, um.
    fraction : float, optional
        Part of the record averaged, from its end (default 0.1 = the last 10 % of its duration).

    Returns
    -------
    float
        Mean of ``e`` over samples with ``t >= t_end - fraction (t_end - t_start)``, um (signed).
    """
    t, e = np.asarray(t_s, float), np.asarray(e_um, float)
    return float(e[t >= t[-1] - fraction * (t[-1] - t[0])].mean())


# --------------------------------------------------------------------------------------------------
# Tracking and loops
# --------------------------------------------------------------------------------------------------


def rms_error_um(e_um: np.ndarray) -> float:
    """Root-mean-square tracking error, ``sqrt(mean(e^2))``, um (``e`` sampled uniformly)."""
    return float(np.sqrt(np.mean(np.square(np.asarray(e_um, float)))))


def max_error_um(e_um: np.ndarray) -> float:
    """Largest absolute tracking error, ``max |e|``, um."""
    return float(np.max(np.abs(np.asarray(e_um, float))))


def loop_area(x: np.ndarray, y: np.ndarray) -> float:
    """Area enclosed by a closed curve (shoelace formula).

    Parameters
    ----------
    x, y : array_like
        Points of the curve traversed once (the last point joins the first), units X and Y.

    Returns
    -------
    float
        ``|sum_k (x_k y_{k+1} - x_{k+1} y_k)| / 2`` with indices modulo N, in X*Y (um^2 for the
        command-displacement loop ``r_um`` vs ``y_um``, V*um for the voltage-displacement loop ``V_V`` vs
        ``y_um``). Zero for a curve that retraces itself (perfect tracking: ``r = y``). Lobes traversed
        in opposite senses (a figure eight) subtract.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) / 2.0)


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
        ``[min_V - SATURATION_TOL_V, max_V + SATURATION_TOL_V]``) times the sample interval; ``saturation_fraction`` = that number over the
        number of samples.
    """
    t, v, v_cmd = (np.asarray(a, float) for a in (t_s, V_V, V_cmd_V))
    saturated = np.count_nonzero((v_cmd < min_V - SATURATION_TOL_V) | (v_cmd > max_V + SATURATION_TOL_V))
    return {
        "peak_voltage_V": float(np.max(np.abs(v))),
        "peak_command_voltage_V": float(np.max(np.abs(v_cmd))),
        "rms_voltage_V": float(np.sqrt(np.mean(v**2))),
        "peak_slew_V_per_s": float(np.max(np.abs(np.diff(v) / np.diff(t)))) if t.size > 1 else 0.0,
        "saturation_time_s": saturated * (float(np.median(np.diff(t))) if t.size > 1 else 0.0),
        "saturation_fraction": saturated / t.size,
    }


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


def _window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Samples with t0 <= t < t1, robust to rounding of the time grid."""
    half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return (t >= t0 - half) & (t < t1 - half)


def _as_params(spec: Scenario | ScoreParams | Mapping[str, Any]) -> ScoreParams:
    if isinstance(spec, ScoreParams):
        return spec
    if isinstance(spec, Scenario):
        return score_params(spec)
    names = {f.name for f in fields(ScoreParams)}
    return ScoreParams(**{k: v for k, v in spec.items() if k in names})


def score_run(df: pd.DataFrame, spec: Scenario | ScoreParams | Mapping[str, Any],
              position: str = "y_um") -> dict[str, float]:
    """Score one run.

    Parameters
    ----------
    df : pandas.DataFrame
        The run, sampled at the loop rate, with columns ``t_s, r_um, y_um, V_cmd_V, V_V`` (and
        ``y_meas_um`` when scoring the measurement).
    spec : Scenario, ScoreParams or mapping
        The scenario, or the :class:`ScoreParams` (a mapping is passed to ``ScoreParams(**mapping)``;
        unknown keys are ignored).
    position : str, optional
        Column scored as the tip displacement ``y`` (default the true tip ``y_um``; ``y_meas_um`` scores
        what the sensor saw).

    Returns
    -------
    dict
        Keys :data:`SCORE_KEYS`:

        - step commands: ``settling_time_s``, ``rise_time_s``, ``overshoot_pct`` (see their functions,
          with ``y_final = offset_um + amplitude_um``, step size ``amplitude_um``) and
          ``steady_state_error_um`` (mean ``e`` over the last 10 % of ``[start_s, end_s)``), computed on
          ``start_s <= t < end_s``; NaN for other commands.
        - sine/triangle: ``rms_error_um``, ``max_error_um`` over :func:`steady_window` and the same in
          percent of ``range_um``; ``loop_area_um2`` (``r_um`` vs ``y``) and ``voltage_loop_area_V_um``
          (``V_V`` vs ``y``), :func:`loop_area` over the last full period; all NaN if the run holds
          fewer than ``steady_periods`` periods.
        - staircase/csv: ``rms_error_*`` and ``max_error_*`` over ``start_s <= t < end_s``; loops NaN.
        - step: tracking errors and loop areas NaN.
        - all commands: :func:`control_effort` over the whole run.
    """
    p = _as_params(spec)
    t = df["t_s"].to_numpy(float)
    r, y = df["r_um"].to_numpy(float), df[position].to_numpy(float)
    scores = dict.fromkeys(SCORE_KEYS, math.nan)
    scores.update(control_effort(t, df["V_V"].to_numpy(float), df["V_cmd_V"].to_numpy(float), p.min_V, p.max_V))
    active = _window(t, p.start_s, p.end_s)

    if p.command_type == "step":
        ts, ys = t[active], y[active]
        final = p.offset_um + p.amplitude_um
        scores.update(
            settling_time_s=settling_time_s(ts, ys, p.start_s, final, p.amplitude_um, p.settling_band_pct),
            rise_time_s=rise_time_s(ts, ys, p.start_s, p.offset_um, p.amplitude_um),
            overshoot_pct=overshoot_pct(ts, ys, p.start_s, final, p.amplitude_um),
            steady_state_error_um=steady_state_error_um(ts, r[active] - ys))
        return scores

    if p.command_type in PERIODIC_TYPES:
        # the run covers [t[0], t[-1] + dt): its last sample holds until the run's end
        t_end = float(t[-1] + (t[1] - t[0])) if t.size > 1 else float(t[-1])
        t0, t1 = steady_window(p, t_end)
        if t0 < p.start_s - 1e-9:
            return scores
        window = _window(t, t0, t1)
        last = _window(t, t1 - 1.0 / p.frequency_hz, t1)
        scores.update(loop_area_um2=loop_area(r[last], y[last]),
                      voltage_loop_area_V_um=loop_area(df["V_V"].to_numpy(float)[last], y[last]))
    else:
        window = active
    e = r[window] - y[window]
    scores.update(rms_error_um=rms_error_um(e), max_error_um=max_error_um(e))
    scores.update(rms_error_pct=100.0 * scores["rms_error_um"] / p.range_um,
                  max_error_pct=100.0 * scores["max_error_um"] / p.range_um)
    return scores
