"""Slew: peak_slew_V_per_s over the whole run and steady_slew_V_per_s over a periodic command's scored periods."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from piezobench.testbench.metrics import peak_slew_V_per_s
from piezobench.testbench.scoring import ScoreParams, StreamScore, score_run

DT_S = 5e-5
F_HZ, AMPLITUDE_V, MEAN_V = 10.0, 3.5, 3.5  # the open loop's 10 Hz sine: 0-7 V
#: The sampled slope's largest value falls short of 2 pi f A by at most (pi f dt)^2 / 2 (half a sample off the
#: zero crossing, cosine) plus (pi f dt)^2 / 6 (the finite difference): 6.6e-6 relative at 10 Hz and 20 kHz.
SAMPLED_REL = 2 * (math.pi * F_HZ * DT_S) ** 2 / 3


def _run(n_samples: int, kick_V: float) -> pd.DataFrame:
    """A 10 Hz sine of the voltage from t = 0, whose first sample is a step of ``kick_V`` (a start-up kick)."""
    t = np.arange(n_samples) * DT_S
    v = MEAN_V + AMPLITUDE_V * np.sin(2 * np.pi * F_HZ * t)
    v[0] += kick_V
    r = 50.0 * (1 - np.cos(2 * np.pi * F_HZ * t))
    return pd.DataFrame({"t_s": t, "r_um": r, "y_um": r, "y_meas_um": r, "V_hat_V": v, "V_cmd_V": v, "V_V": v})


PARAMS = ScoreParams(command_type="sine", start_s=0.0, range_um=100.0, offset_um=0.0, amplitude_um=100.0,
                     frequency_hz=F_HZ)


def test_peak_slew_of_a_sine_is_2_pi_f_a():
    df = _run(4000, 0.0)
    expected = 2 * np.pi * F_HZ * AMPLITUDE_V  # 219.9 V/s
    assert peak_slew_V_per_s(df["t_s"], df["V_V"]) == pytest.approx(expected, rel=SAMPLED_REL)
    assert peak_slew_V_per_s(df["t_s"], df["V_V"]) <= expected
    assert math.isnan(peak_slew_V_per_s([0.0], [1.0]))


def test_a_start_up_kick_is_the_peak_slew_and_the_steady_slew_is_the_sine_s():
    kick_V = 0.7  # 0.7 V in one 50 us sample: 1.4e4 V/s, as the delayed loops' first sample
    scores = score_run(_run(6000, kick_V), PARAMS)  # 0.3 s: the scored window is the last 2 periods
    first_step = abs((MEAN_V + AMPLITUDE_V * math.sin(2 * math.pi * F_HZ * DT_S)) - (MEAN_V + kick_V)) / DT_S
    assert scores["peak_slew_V_per_s"] == pytest.approx(first_step, rel=1e-12)
    assert scores["peak_slew_V_per_s"] > 50 * scores["steady_slew_V_per_s"]
    assert scores["steady_slew_V_per_s"] == pytest.approx(2 * np.pi * F_HZ * AMPLITUDE_V, rel=SAMPLED_REL)


def test_streamed_scores_give_the_same_steady_slew():
    df = _run(6000, 0.7)
    stream = StreamScore(PARAMS, len(df), DT_S)
    for start in range(0, len(df), 1000):  # chunks a period apart: the window starts inside one
        stream.add({key: df[key].to_numpy()[start:start + 1000] for key in df.columns})
    assert stream.result()["steady_slew_V_per_s"] == score_run(df, PARAMS)["steady_slew_V_per_s"]


def test_a_step_has_no_steady_slew():
    t = np.arange(2000) * DT_S
    v = np.where(t >= 0.005, 7.0, 0.0)
    df = pd.DataFrame({"t_s": t, "r_um": 10 * v, "y_um": 10 * v, "V_cmd_V": v, "V_V": v})
    scores = score_run(df, ScoreParams(command_type="step", start_s=0.005, range_um=70.0, amplitude_um=70.0))
    assert scores["peak_slew_V_per_s"] == pytest.approx(7.0 / DT_S)
    assert math.isnan(scores["steady_slew_V_per_s"])
