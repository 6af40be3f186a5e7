"""Known-answer tests of the tracking metrics the field reports: residual hysteresis and phase lag
(:mod:`piezobench.testbench.metrics`), and their columns in :func:`~piezobench.testbench.scoring.score_run`."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from piezobench.testbench.metrics import phase_lag_deg, residual_hysteresis_pct
from piezobench.testbench.scoring import score_run

A_UM = 50.0  # amplitude of the test command, um: range 2 A = 100 um


def one_period(n: int = 2000, start: float = 0.0) -> np.ndarray:
    """Phases w t of one period, ``n`` samples, the first at ``start`` rad."""
    return start + 2 * np.pi * np.arange(n) / n


@pytest.mark.parametrize("phi_deg", [1.0, 10.0, 45.0, 90.0, -30.0])
@pytest.mark.parametrize("start", [0.0, 0.37])
def test_an_ellipse_opens_by_100_sin_phi_percent(phi_deg, start):
    """The ellipse y = A sin(wt - phi) against r = A sin(wt), range 2 A.

    Over a whole period <r y> = A^2 cos(phi) / 2 and <r^2> = A^2 / 2, <r> = <y> = 0, so the least-squares line
    is y = cos(phi) r and the residual d = y - cos(phi) r = -A sin(phi) cos(wt). At a given r = A sin(wt) the
    two branches have cos(wt) = +-sqrt(1 - (r / A)^2), so the vertical width is 2 A |sin phi| sqrt(1 - (r/A)^2),
    largest at r = 0: 2 A |sin phi|, i.e. 100 |sin phi| % of the range 2 A.
    """
    w_t = one_period(2000, start)
    phi = math.radians(phi_deg)
    width = residual_hysteresis_pct(A_UM * np.sin(w_t), A_UM * np.sin(w_t - phi), 2 * A_UM)
    # the width is read at the samples' r: near r = 0 it falls off as (r / A)^2 / 2 and the nearest sample is
    # within dr = A 2 pi / 2000 / 2 of 0, a relative error below (pi / 2000)^2 / 2 = 1.2e-6 (1e-5: margin)
    assert width == pytest.approx(100 * abs(math.sin(phi)), rel=1e-5)


def test_a_straight_line_has_no_residual_hysteresis():
    w_t = one_period()
    r = A_UM * np.sin(w_t)
    assert residual_hysteresis_pct(r, 3.0 + 0.8 * r, 2 * A_UM) == pytest.approx(0.0, abs=1e-12)  # rounding only


def test_a_figure_eight_opens_by_100_b_over_a_percent():
    """y = B sin(2 wt) against r = A sin(wt): <r y> = 0, so the line is y = 0 and d = y = 2 B (r / A) cos(wt).
    The width between the branches (cos(wt) = +-sqrt(1 - (r/A)^2)) is 4 B |r / A| sqrt(1 - (r/A)^2), largest at
    |r / A| = 1 / sqrt(2): 2 B, i.e. 100 B / A % of the range 2 A."""
    w_t = one_period(4000)
    b_um = 5.0
    width = residual_hysteresis_pct(A_UM * np.sin(w_t), b_um * np.sin(2 * w_t), 2 * A_UM)
    # the maximum is flat (quadratic) around r / A = 1/sqrt(2), where samples lie 1e-3 A apart: 1e-5 relative
    assert width == pytest.approx(100 * b_um / A_UM, rel=1e-5)


def test_a_missing_sample_gives_nan():
    w_t = one_period()
    y = A_UM * np.sin(w_t)
    y[7] = np.nan
    assert math.isnan(residual_hysteresis_pct(A_UM * np.sin(w_t), y, 2 * A_UM))


@pytest.mark.parametrize("delay_s", [0.0, 1e-3, 7.3e-3, 0.03])
def test_the_phase_lag_of_a_pure_delay(delay_s):
    f_hz, t = 10.0, np.arange(4000) / 20000.0  # two whole periods
    r = A_UM * np.sin(2 * np.pi * f_hz * t)
    y = A_UM * np.sin(2 * np.pi * f_hz * (t - delay_s))
    lag = 360.0 * f_hz * delay_s
    expected = (lag + 180.0) % 360.0 - 180.0  # wrapped into (-180, 180]
    # the DFT over whole periods of a sampled sinusoid is exact: rounding only
    assert phase_lag_deg(t, r, y, f_hz) == pytest.approx(expected, abs=1e-9)


def test_the_phase_lag_of_a_first_order_lag():
    """T dy/dt = r - y driven by a sine; after 20 T the start-up transient is e^-20 of it, and the steady state
    lags by atan(w T)."""
    f_hz, tau_s, fs = 10.0, 0.01, 200000.0
    t = np.arange(int(1.0 * fs)) / fs
    r = A_UM * np.sin(2 * np.pi * f_hz * t)
    _, y, _ = signal.lsim(([1.0], [tau_s, 1.0]), r, t)
    last = t >= 0.8  # two whole periods at the end, 80 T after the start
    # lsim interpolates r linearly between samples: a phase error of order (w dt)^2 = 1e-7 rad; 1e-4 deg margin
    assert phase_lag_deg(t[last], r[last], y[last], f_hz) == pytest.approx(
        math.degrees(math.atan(2 * np.pi * f_hz * tau_s)), abs=1e-4)


def test_score_run_reports_both_for_a_sine():
    """A sine delayed by 2.5 ms at 10 Hz (phi = 9 deg) scored over its last 2 periods: lag 9 deg, residual
    hysteresis 100 sin(9 deg) % (the ellipse above)."""
    t = np.arange(int(0.5 * 20000)) / 20000.0
    r = 50.0 + A_UM * np.sin(2 * np.pi * 10.0 * t)
    y = 50.0 + A_UM * np.sin(2 * np.pi * 10.0 * (t - 2.5e-3))
    zeros = np.zeros_like(t)
    df = pd.DataFrame({"t_s": t, "r_um": r, "y_um": y, "V_cmd_V": zeros, "V_V": zeros})
    scores = score_run(df, {"command_type": "sine", "start_s": 0.0, "range_um": 2 * A_UM, "offset_um": 50.0,
                            "amplitude_um": 2 * A_UM, "frequency_hz": 10.0, "steady_periods": 2})
    assert scores["phase_lag_deg"] == pytest.approx(9.0, abs=1e-9)  # exact DFT: rounding only
    assert scores["residual_hysteresis_pct"] == pytest.approx(100 * math.sin(math.radians(9.0)), rel=1e-5)
