"""Tests of testbench.scoring on synthetic signals with analytic answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from piezobench.testbench.scenario import load_scenario
from piezobench.testbench.scoring import (
    SCORE_KEYS,
    ScoreParams,
    control_effort,
    loop_area,
    max_error_um,
    overshoot_pct,
    rise_time_s,
    rms_error_um,
    score_params,
    score_run,
    settling_time_s,
    steady_state_error_um,
    steady_window,
)

ROOT = Path(__file__).resolve().parents[1]
RATE = 20000.0
DT = 1.0 / RATE


def grid(duration_s: float) -> np.ndarray:
    return np.arange(round(duration_s * RATE) + 1) * DT


def run_frame(t, r, y, V=None, V_cmd=None) -> pd.DataFrame:
    V = np.zeros_like(t) if V is None else V
    V_cmd = V if V_cmd is None else V_cmd
    return pd.DataFrame({"t_s": t, "r_um": r, "y_um": y, "y_meas_um": y, "V_cmd_V": V_cmd, "V_V": V, "V_eff_V": V})


def first_order(t, t0, tau, size):
    return np.where(t >= t0, size * (1.0 - np.exp(-(t - t0) / tau)), 0.0)


def second_order(t, t0, zeta, wn, size):
    tau = np.clip(t - t0, 0.0, None)
    wd, phi = wn * math.sqrt(1 - zeta**2), math.acos(zeta)
    return size * (1.0 - np.exp(-zeta * wn * tau) / math.sqrt(1 - zeta**2) * np.sin(wd * tau + phi))


# ------------------------------------------------------------------ step metrics


def test_first_order_settling_and_rise():
    t, tau = grid(0.3), 0.01
    y = first_order(t, 0.005, tau, 100.0)
    assert settling_time_s(t, y, 0.005, 100.0, 100.0) == pytest.approx(tau * math.log(50), abs=DT)
    assert settling_time_s(t, y, 0.005, 100.0, 100.0, band_pct=5) == pytest.approx(tau * math.log(20), abs=DT)
    assert rise_time_s(t, y, 0.005, 0.0, 100.0) == pytest.approx(tau * math.log(9), rel=1e-4)
    assert overshoot_pct(t, y, 0.005, 100.0, 100.0) == 0.0


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.6])
def test_second_order_overshoot(zeta):
    t = grid(0.5)
    y = second_order(t, 0.005, zeta, 2 * math.pi * 50, 100.0)
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert overshoot_pct(t, y, 0.005, 100.0, 100.0) == pytest.approx(expected, rel=1e-3)


def test_step_down_is_mirrored():
    t, tau = grid(0.3), 0.01
    y = 100.0 - first_order(t, 0.005, tau, 100.0)
    assert settling_time_s(t, y, 0.005, 0.0, -100.0) == pytest.approx(tau * math.log(50), abs=DT)
    assert rise_time_s(t, y, 0.005, 100.0, -100.0) == pytest.approx(tau * math.log(9), rel=1e-4)


def test_never_settles_and_never_rises():
    t = grid(0.1)
    ramp = 50.0 * t
    assert math.isnan(settling_time_s(t, ramp, 0.0, 100.0, 100.0))
    assert math.isnan(rise_time_s(t, ramp, 0.0, 0.0, 100.0))
    assert settling_time_s(t, np.full_like(t, 100.0), 0.0, 100.0, 100.0) == 0.0


def test_steady_state_error_is_the_mean_over_the_last_tenth():
    t = grid(1.0)
    e = np.where(t >= 0.9, 2.0, 50.0)
    assert steady_state_error_um(t, e) == pytest.approx(2.0)


# ------------------------------------------------------------------ tracking and loops


@settings(max_examples=30, deadline=None)
@given(a=st.floats(0.1, 100.0), b=st.floats(0.1, 100.0), phase=st.floats(0.0, math.pi))
def test_ellipse_area(a, b, phase):
    theta = np.linspace(0.0, 2 * math.pi, 4000, endpoint=False)
    x, y = a * np.sin(theta), b * np.sin(theta + phase)
    assert loop_area(x, y) == pytest.approx(math.pi * a * b * math.sin(phase), rel=1e-5, abs=1e-9 * a * b)


def test_circle_traversed_once_in_either_sense():
    theta = np.linspace(0.0, 2 * math.pi, 1000, endpoint=False)
    x, y = 3.0 + 2.0 * np.cos(theta), -1.0 + 2.0 * np.sin(theta)
    assert loop_area(x, y) == pytest.approx(math.pi * 4.0, rel=1e-4)
    assert loop_area(x[::-1], y[::-1]) == pytest.approx(math.pi * 4.0, rel=1e-4)


def test_perfect_tracking_has_zero_loop_area():
    r = 50.0 * (1 - np.cos(np.linspace(0, 2 * math.pi, 500, endpoint=False)))
    assert loop_area(r, r) == pytest.approx(0.0, abs=1e-9)


def test_rms_and_max_of_a_sine_error():
    t = grid(1.0)[:-1]
    e = 3.0 * np.sin(2 * math.pi * 5 * t)
    assert rms_error_um(e) == pytest.approx(3.0 / math.sqrt(2), rel=1e-9)
    assert max_error_um(e) == pytest.approx(3.0, rel=1e-6)


def test_control_effort():
    t = grid(0.01)
    V = np.clip((t - 0.002) * 1e4, 0.0, 60.0)  # 10 000 V/s ramp to 60 V
    V_cmd = np.where(t >= 0.005, 80.0, V)
    effort = control_effort(t, V, V_cmd, 0.0, 60.0)
    assert effort["peak_voltage_V"] == 60.0
    assert effort["peak_command_voltage_V"] == 80.0
    assert effort["peak_slew_V_per_s"] == pytest.approx(1e4)
    assert effort["rms_voltage_V"] == pytest.approx(math.sqrt(np.mean(V**2)))
    n_sat = np.count_nonzero(t >= 0.005)
    assert effort["saturation_time_s"] == pytest.approx(n_sat * DT)
    assert effort["saturation_fraction"] == pytest.approx(n_sat / t.size)


# ------------------------------------------------------------------ runs


def test_score_step_run():
    t, tau = grid(0.1), 0.004
    y = first_order(t, 0.005, tau, 99.0)
    r = np.where(t >= 0.005, 100.0, 0.0)
    V = 7.0 * y / 100.0
    scores = score_run(run_frame(t, r, y, V), {"command_type": "step", "start_s": 0.005, "range_um": 100.0,
                                               "amplitude_um": 100.0, "ignored_key": 1})
    assert set(scores) == set(SCORE_KEYS)
    assert scores["settling_time_s"] == pytest.approx(tau * math.log(99.0 / 1.0), abs=DT)
    assert scores["rise_time_s"] == pytest.approx(tau * math.log((99 - 10) / (99 - 90)), rel=1e-3)
    assert scores["steady_state_error_um"] == pytest.approx(1.0, rel=1e-3)
    assert scores["peak_voltage_V"] == pytest.approx(7.0 * 0.99, rel=1e-3)
    for key in ("rms_error_um", "max_error_pct", "loop_area_um2", "voltage_loop_area_V_um"):
        assert math.isnan(scores[key])


def test_score_sine_run_against_the_analytic_answers():
    scenario = load_scenario(ROOT / "scenarios" / "paper" / "sine_10hz.toml")
    t, A, B, k = grid(scenario.duration_s), 2.0, 1.5, 0.07
    theta = 2 * math.pi * 10.0 * t
    r = scenario.command.reference(t)
    y = r - A * np.sin(theta)
    V = k * y + B * np.sin(theta)
    scores = score_run(run_frame(t, r, y, V), scenario)
    assert scores["rms_error_um"] == pytest.approx(A / math.sqrt(2), rel=1e-6)
    assert scores["max_error_um"] == pytest.approx(A, rel=1e-4)
    assert scores["rms_error_pct"] == pytest.approx(A / math.sqrt(2), rel=1e-6)  # range 100 um
    assert scores["loop_area_um2"] == pytest.approx(math.pi * 50.0 * A, rel=1e-4)
    assert scores["voltage_loop_area_V_um"] == pytest.approx(math.pi * 50.0 * B, rel=1e-4)
    for key in ("settling_time_s", "rise_time_s", "overshoot_pct", "steady_state_error_um"):
        assert math.isnan(scores[key])


def test_perfect_periodic_tracking_scores_zero():
    scenario = load_scenario(ROOT / "scenarios" / "paper" / "sine_1hz.toml")
    t = grid(scenario.duration_s)
    r = scenario.command.reference(t)
    scores = score_run(run_frame(t, r, r, r / 14.3), scenario)
    assert scores["rms_error_um"] == 0.0 and scores["max_error_um"] == 0.0
    assert scores["loop_area_um2"] == pytest.approx(0.0, abs=1e-6)
    assert scores["voltage_loop_area_V_um"] == pytest.approx(0.0, abs=1e-6)


def test_steady_window_is_the_last_full_periods():
    p = score_params(load_scenario(ROOT / "scenarios" / "paper" / "sine_10hz.toml"))
    assert steady_window(p, 0.3) == pytest.approx((0.1, 0.3))
    assert steady_window(p, 0.349) == pytest.approx((0.1, 0.3))
    short = ScoreParams(command_type="sine", start_s=0.0, range_um=100.0, amplitude_um=100.0, frequency_hz=10.0)
    t = grid(0.15)
    r = 50 * (1 - np.cos(2 * math.pi * 10 * t))
    assert math.isnan(score_run(run_frame(t, r, r), short)["rms_error_um"])


def test_staircase_scores_tracking_over_the_command():
    t = grid(0.2)
    r = np.where(t >= 0.1, 60.0, 30.0)
    y = r - 1.0
    p = ScoreParams(command_type="staircase", start_s=0.0, range_um=30.0)
    scores = score_run(run_frame(t, r, y), p)
    assert scores["rms_error_um"] == pytest.approx(1.0)
    assert scores["max_error_pct"] == pytest.approx(100.0 / 30.0)
    assert math.isnan(scores["loop_area_um2"]) and math.isnan(scores["settling_time_s"])


def test_steady_window_of_a_loop_run_excludes_the_settling_period():
    # The loop records n = duration * rate samples, t_k = k dt (the last at duration - dt);
    # the run still covers [0, duration), so the window is the last 2 of the 3 periods and
    # a transient confined to the first period must not be scored.
    scenario = load_scenario(ROOT / "scenarios" / "paper" / "sine_10hz.toml")
    t = np.arange(round(scenario.duration_s * RATE)) * DT
    r = scenario.command.reference(t)
    y = np.where(t < 0.1, r - 30.0, r - 1.0)
    scores = score_run(run_frame(t, r, y), scenario)
    assert scores["max_error_um"] == pytest.approx(1.0, abs=1e-12)


def test_saturation_ignores_dither_within_the_tolerance():
    from piezobench.testbench.scoring import SATURATION_TOL_V
    t = grid(0.01)
    V_cmd = np.where(t < 0.005, -0.5 * SATURATION_TOL_V, -2 * SATURATION_TOL_V)  # dither, then a real demand
    effort = control_effort(t, np.zeros_like(t), V_cmd, 0.0, 60.0)
    assert effort["saturation_time_s"] == pytest.approx(np.count_nonzero(t >= 0.005) * DT)
