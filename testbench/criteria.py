"""Verdicts of a run: stable or not, and the pass criteria of scenario and sweep files (``[criteria]``).

One definition for both users: a scenario's ``[criteria]`` (:mod:`.scenario`, judged per run in the
summary: ``pass``, ``failed_criteria``) and a sweep file's (:mod:`.sweepfile`, judged per sample:
``passed``). A loop is stable when it stayed inside its bounds and every pole of the sampled loop on the
truth's linear part, with the computation delay, lies strictly inside the unit circle
(:func:`loop_stable`); for a feed-forward controller (open loop) those are the plant's own poles.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from piezobench.testbench.config import _f
from piezobench.testbench.scoring import SCORE_KEYS

__all__ = ["LOOP_CRITERIA", "SIGNED_SCORES", "Criteria", "failed_criteria", "loop_stable", "passed", "pole_text", "unstable_note"]

#: Range of a ``max_<score>`` bound: any finite number >= 0 (a score's unit is in its name).
_BOUND_RANGE = (0.0, 1e300)
#: Scores with a sign (the mean of r - y): their bound is on the magnitude, ``|score| <= max_<score>``.
SIGNED_SCORES = ("steady_state_error_um",)


def _criteria_fields() -> list:
    """``stable`` and one ``max_<score>`` upper bound per numeric score of summary.csv."""
    out = [("stable", bool, _f(True, "boolean", doc="the closed loop must be stable"))]
    for key in SCORE_KEYS:
        out.append((f"max_{key}", float | None, _f(None, "number", "", *_BOUND_RANGE,
                                                      doc=f"largest {'|' + key + '|' if key in SIGNED_SCORES else key}")))
    out.append(("max_sensitivity_peak_db", float | None,
                _f(None, "number", "dB", -1e300, 1e300, doc="largest sensitivity peak on the truth (sweep files)")))
    out.append(("min_delay_margin_samples", float | None,
                _f(None, "number", "samples", *_BOUND_RANGE, doc="smallest delay margin on the truth (sweep files)")))
    return out


#: Criteria on a sample's loop on the truth (the sweep's columns ``sensitivity_peak_db``, ``delay_margin_samples``,
#: :func:`piezobench.testbench.sweep.loop_robustness`), not on a run's scores: sweep files only.
LOOP_CRITERIA = ("max_sensitivity_peak_db", "min_delay_margin_samples")


#: Pass criteria of a run (``[criteria]``): ``stable`` and ``max_<score>`` for every score of summary.csv.
Criteria = dataclasses.make_dataclass("Criteria", _criteria_fields(), frozen=True)
Criteria.__module__ = __name__  # pickled by reference (workers unpickle it from this module)
Criteria.__doc__ = """Pass criteria of one run (``[criteria]``).

A run passes if it is stable (when ``stable``) and every given ``max_<score>`` holds: the score is a
number no larger than the bound (its magnitude for the :data:`SIGNED_SCORES`; a NaN score, e.g. a settling
time that was never verified, fails). Sweep files also take the :data:`LOOP_CRITERIA`
(``max_sensitivity_peak_db``, ``min_delay_margin_samples``), judged on each sample's loop on the truth.
"""


def loop_stable(max_pole_magnitude: float, unbounded_at_s: float | None) -> bool:
    """Whether a run's loop is stable: it stayed bounded and its largest pole magnitude is below 1.

    Parameters
    ----------
    max_pole_magnitude : float
        Largest |z| of the sampled loop on the truth's linear part, with the computation delay.
    unbounded_at_s : float or None
        When the response left the run's bounds, s (None: it stayed bounded).
    """
    return unbounded_at_s is None and max_pole_magnitude < 1.0


def pole_text(max_pole_magnitude: float) -> str:
    """A pole magnitude with the digits that tell it from 1 (``1.003``, ``0.9998``; 3 at least)."""
    for digits in range(3, 17):
        text = f"{max_pole_magnitude:.{digits}g}"
        if float(text) != 1.0 or max_pole_magnitude == 1.0:
            return text
    return repr(max_pole_magnitude)


def unstable_note(max_pole_magnitude: float, unbounded_at_s: float | None) -> str:
    """The note of an unstable run: why it is judged unstable, with the largest pole magnitude."""
    if unbounded_at_s is None or max_pole_magnitude >= 1.0:
        note = f"unstable loop (max |pole| = {pole_text(max_pole_magnitude)} on the truth)"
        return note if unbounded_at_s is None else f"{note}; it left its bounds at t = {unbounded_at_s:.4g} s"
    return (f"unstable loop: the response left its bounds at t = {unbounded_at_s:.4g} s (max |pole| = "
            f"{pole_text(max_pole_magnitude)} on the truth's linear part)")


def failed_criteria(row: Mapping, criteria) -> list[str]:
    """The criteria a run's summary row fails, each as short text (empty: it passes).

    Parameters
    ----------
    row : mapping
        With ``stable``, ``max_pole_magnitude``, the scores and, optionally, ``unbounded_at_s`` (when the
        response left the run's bounds, s; None or NaN: it did not).
    criteria : Criteria

    Returns
    -------
    list of str
        E.g. ``"stable: max |pole| = 1.03"``, ``"settling_time_s 0.126 > 0.05"``; a score without a value
        (NaN: a step that did not settle) fails its bound and says so.
    """
    failures = []
    if criteria.stable and not row["stable"]:
        unbounded = row.get("unbounded_at_s")  # the row's NaN (a summary read back): it stayed bounded
        bounded = unbounded is None or (isinstance(unbounded, float) and math.isnan(unbounded))
        failures.append(f"stable: max |pole| = {pole_text(row['max_pole_magnitude'])}" if bounded else
                        f"stable: left its bounds at t = {unbounded:.4g} s")
    for f in dataclasses.fields(criteria):
        bound = getattr(criteria, f.name)
        if f.name == "min_delay_margin_samples" and bound is not None:
            value = row["delay_margin_samples"]
            if not value >= bound:  # NaN (no loop) fails
                failures.append(f"delay_margin_samples {value:.3g} < {bound:g}")
        elif f.name.startswith("max_") and bound is not None:
            key = f.name[len("max_"):]
            value, name = row[key], key
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            if number and key in SIGNED_SCORES:
                value, name = abs(value), f"|{key}|"
            if not (number and value <= bound):
                failures.append(f"{name} {value:.3g} > {bound:g}" if number and math.isfinite(value) else
                                f"{key}: no value (not settled, or not defined for the command), expected <= {bound:g}")
    return failures


def passed(row: Mapping, criteria) -> bool:
    """Whether a run's row meets the criteria (a NaN score fails its bound)."""
    return not failed_criteria(row, criteria)
