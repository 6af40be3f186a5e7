"""Scores of one closed-loop run: step response, tracking, hysteresis loops and control effort.

The metrics are functions of sampled signals (:mod:`piezobench.testbench.metrics`, each with its exact
definition); :func:`score_run` applies them to a run's DataFrame (columns ``t_s, r_um, y_um, y_meas_um, V_hat_V, V_cmd_V, V_V, V_eff_V``;
``V_hat_V`` optional). The tracking error is ``e = r - y`` in um, with ``y`` the true tip displacement ``y_um`` unless told otherwise.
Signals are assumed sampled at the (uniform) loop rate.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pandas as pd

from piezobench import defaults as D
from piezobench.testbench.config import PERIODIC_TYPES, Scenario
from piezobench.testbench.metrics import (  # the metrics, re-exported: a run's scores are made of them
    SETTLING_VERIFY_S, STEP_MAX_DURATION_S, EffortStats, ErrorStats, Settling, control_effort, loop_area,
    max_error_um, mean_loop_area, next_step_duration_s, overshoot_pct, peak_slew_V_per_s, phase_lag_deg,
    residual_hysteresis_pct, rise_time_s, rms_error_um,
    median_interval_s, sample_interval_s, settling, steady_state_error_um, verify_window_s, window_mask,
)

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
    "phase_lag_deg",
    "residual_hysteresis_pct",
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
    "rms_error_um", "rms_error_pct", "max_error_um", "max_error_pct", "residual_hysteresis_pct", "phase_lag_deg",
    "loop_area_um2", "voltage_loop_area_V_um", "vhat_loop_area_V_um",
    "peak_voltage_V", "peak_command_voltage_V", "rms_voltage_V", "peak_slew_V_per_s", "steady_slew_V_per_s",
    "saturation_time_s", "saturation_fraction",
)

#: Text keys of the dict returned by :func:`score_run` (after :data:`SCORE_KEYS`): why a step's settling
#: time is missing ("" when it is verified or the command is not a step).
SCORE_TEXT_KEYS = ("settling_note",)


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
    settling_band_pct: float = D.SETTLING_BAND_PCT
    settling_verify_s: float = SETTLING_VERIFY_S
    steady_periods: int = D.STEADY_PERIODS
    min_V: float = D.AMPLIFIER_MIN_V
    max_V: float = D.AMPLIFIER_MAX_V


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
          percent of ``range_um``; ``residual_hysteresis_pct`` (:func:`residual_hysteresis_pct` of ``r_um``
          vs ``y`` per period, in percent of ``range_um``, averaged over the ``steady_periods`` periods);
          ``phase_lag_deg`` (:func:`phase_lag_deg` of ``y`` behind ``r_um`` over the whole window); three
          loops by :func:`mean_loop_area`, per period averaged over the ``steady_periods`` periods of that window: ``loop_area_um2`` (``r_um`` vs ``y``),
          ``voltage_loop_area_V_um`` (applied voltage ``V_V`` vs ``y``) and ``vhat_loop_area_V_um``
          (``V_hat_V`` vs ``y``: the plant as the linear controller sees it; NaN without that column);
          ``steady_slew_V_per_s``: :func:`peak_slew_V_per_s` of ``V_V`` over the same window (the steady
          state's slew, without the start-up transient); all NaN if the run holds fewer than
          ``steady_periods`` periods.
        - staircase/csv: ``rms_error_*`` and ``max_error_*`` over ``start_s <= t < end_s``; loops and
          ``steady_slew_V_per_s`` NaN.
        - step: tracking errors, loop areas and ``steady_slew_V_per_s`` NaN (a step's slew is its transient).
        - all commands: :func:`control_effort` over the whole run (``peak_slew_V_per_s``: the whole run's,
          start-up transient included).
    """
    p = _as_params(spec)
    t = df["t_s"].to_numpy(float)
    r, y = df["r_um"].to_numpy(float), df[position].to_numpy(float)
    interval = median_interval_s(t)
    scores = _blank_scores()
    scores.update(control_effort(t, df["V_V"].to_numpy(float), df["V_cmd_V"].to_numpy(float), p.min_V, p.max_V,
                                 interval))
    active = window_mask(t, p.start_s, p.end_s, interval)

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
    window = window_mask(t, t0, t1, interval_s)
    loop = {"loop_area_um2": r, "voltage_loop_area_V_um": df["V_V"].to_numpy(float)}
    if "V_hat_V" in df.columns:
        loop["vhat_loop_area_V_um"] = df["V_hat_V"].to_numpy(float)
    scores: dict = {}
    for key, x in loop.items():
        # the voltage loops often repeat a signal (V_hat is the command without a canceller, V the command
        # when the amplifier never clips or slews): its area is taken, not computed again
        same = next((other for other, seen in loop.items() if other in scores and np.array_equal(seen, x)), None)
        scores[key] = scores[same] if same is not None else mean_loop_area(
            t, x, y, t0, 1.0 / p.frequency_hz, p.steady_periods, interval_s)
    errors = ErrorStats()
    errors.add(r[window] - y[window])
    slew = peak_slew_V_per_s(t[window], df["V_V"].to_numpy(float)[window])
    period_s = 1.0 / p.frequency_hz
    periods = [window_mask(t, t0 + i * period_s, t0 + (i + 1) * period_s, interval_s) for i in range(p.steady_periods)]
    residual = float(np.mean([residual_hysteresis_pct(r[one], y[one], p.range_um) for one in periods]))
    lag = phase_lag_deg(t[window], r[window], y[window], p.frequency_hz)
    return {**scores, **_error_scores(p, errors), "steady_slew_V_per_s": slew, "residual_hysteresis_pct": residual,
            "phase_lag_deg": lag}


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
        inside = window_mask(t, *self.window, self.interval_s)
        if not inside.any():
            return
        if self.periodic:
            self._kept.append(pd.DataFrame({key: np.asarray(v)[inside] for key, v in chunk.items()}))
        else:
            self.errors.add(np.asarray(chunk["r_um"], float)[inside] - np.asarray(chunk[self.position], float)[inside])

    @functools.cached_property
    def steady(self) -> pd.DataFrame | None:
        """The kept samples of a periodic command's steady-state window (None for other commands): joined once,
        when first read after the run (the chunks are then let go)."""
        if not self.periodic:
            return None
        kept, self._kept = self._kept, []
        return pd.concat(kept, ignore_index=True) if kept else pd.DataFrame()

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
