"""The paper suite's committed summary, and how close a run's summary must come to it.

``tests/data/paper_summary.csv`` is the paper suite's ``summary.csv`` without ``wall_s``, refreshed on
purpose only when an issue changes a metric. Text columns (verdicts, notes, mismatch) must be equal.

Numbers. The designs are made the same bits on every machine (docs/design_notes.md, "Same numbers on
every machine"), and on the kernels CI compares the time series are the same bytes. One thing cannot
be excluded: a controller coefficient whose exact value lies within the ~2e-13 round-off of a BLAS
kernel from a rounding boundary of the canonical realisation rounds one quantum (2^-28) apart on a
kernel that lands on the other side (about one coefficient in 10^4). What one such quantum does to
the scores was measured by moving one random coefficient of the paper suite's designs by one quantum
(nine trials, docs/design_notes.md; ``measure_one_quantum.py`` beside this file repeats it): the largest
changes are :data:`ONE_QUANTUM`; the sensor's 0.1 um
quantisation turns a flipped reading into such steps. The tolerance is ten times that for the rows of
feedback controllers (the ones with rounded coefficients), and for every row a relative 1e-12 for the
sums whose order a CPU's SIMD width may change; a change of behaviour moves the scores by orders of
magnitude more.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

REFERENCE_SUMMARY = Path(__file__).resolve().parents[1] / "data" / "paper_summary.csv"

#: Largest absolute change of each score, over nine trials, when one controller coefficient of the paper
#: suite's designs is moved by one quantum of the canonical rounding (in the column's unit).
ONE_QUANTUM = {
    "settling_time_s": 1.7e-6, "rise_time_s": 1.9e-6, "overshoot_pct": 4.1e-4, "steady_state_error_um": 2.6e-4,
    "rms_error_um": 7.4e-5, "rms_error_pct": 7.4e-5, "max_error_um": 9.1e-4, "max_error_pct": 9.1e-4,
    "loop_area_um2": 1.8e-2, "voltage_loop_area_V_um": 1.4e-3, "vhat_loop_area_V_um": 1.1e-3,
    "peak_voltage_V": 3.3e-5, "peak_command_voltage_V": 3.3e-5, "rms_voltage_V": 8.4e-6,
    "peak_slew_V_per_s": 4.7e-4, "settling_verify_s": 6.6e-9,
    # periodic commands only: nine trials on paper/sine_10hz and paper/sine_1hz (measure_one_quantum.py, seed 7;
    # the same trials moved max_error by 9.1e-4, the larger of the two measurements above)
    "steady_slew_V_per_s": 8.6e-6, "residual_hysteresis_pct": 1.2e-3, "phase_lag_deg": 4.4e-5,
}
#: Controllers without rounded coefficients (feed-forward from the design model's gain): nothing of theirs
#: can round apart, their rows must match at RTOL.
FEEDFORWARD = {"open_loop", "cancel_only"}
SAFETY = 10.0
RTOL = 1e-12


def assert_matches_reference(summary: pd.DataFrame, label: str = "") -> None:
    """Assert a paper-suite summary (as read from its CSV) matches the committed one (module docstring)."""
    now = summary.drop(columns="wall_s", errors="ignore")
    reference = pd.read_csv(REFERENCE_SUMMARY)
    assert list(now.columns) == list(reference.columns), label
    assert len(now) == len(reference), label
    for column in reference.columns:
        a, b = now[column], reference[column]
        if pd.api.types.is_numeric_dtype(b) and not pd.api.types.is_bool_dtype(b):
            feedback = ~reference["controller"].isin(FEEDFORWARD).to_numpy()
            atol = np.where(feedback, SAFETY * ONE_QUANTUM.get(column, 0.0), 0.0)
            x, y = a.to_numpy(dtype=float), b.to_numpy(dtype=float)
            close = np.isclose(x, y, rtol=RTOL, atol=atol) | (np.isnan(x) & np.isnan(y))
            assert close.all(), (f"{label}: {column} differs from the committed summary: "
                                 f"{list(zip(x[~close], y[~close]))} (tolerance {atol[~close]} + {RTOL:g} relative)")
        else:
            assert a.astype(str).tolist() == b.astype(str).tolist(), f"{label}: {column} differs"
