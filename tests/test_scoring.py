"""Tests of testbench.scoring on synthetic signals with analytic answers.

Tolerances.
* Settling: the last exit is interpolated linearly between 20 kHz samples; for a smooth response the
  crossing time errs by at most dt^2 max|y''| / (8 |y'|) at the crossing (the interpolation error of y
  over one sample, divided by the slope), which the second-order test computes and doubles.
* Loop areas: exact for the polygon through the samples; a uniformly sampled ellipse is an affine image
  of a regular N-gon, whose area is exactly (N / 2) sin(2 pi / N) (times a b sin(phi)), so the ellipse is
  checked to 1e-12 relative. Against a smooth curve's area the polygon errs by O(h^2), h = 2 pi / N (the
  ellipse: h^2 / 6); the figure eight is allowed h^2.
* Window means of smooth signals: a sample mean over a window of length W differs from the integral
  mean by at most about (dt / W) max|e| (one sample's weight at either end).
"""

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
    settling,
    steady_state_error_um,
    steady_window,
    verify_window_s,
    next_step_duration_s,
    mean_loop_area,
    SCORE_TEXT_KEYS,
    SETTLING_VERIFY_S,
    Settling,
    StreamScore,
    sample_interval_s,
)

ROOT = Path(__file__).resolve().parents[1]
RATE = 20000.0
DT = 1.0 / RATE


def grid(duration_s: float) -> np.ndarray:
    return np.arange(round(duration_s * RATE) + 1) * DT


def run_frame(t, r, y, V=None, V_cmd=None, V_hat=None) -> pd.DataFrame:
    V = np.zeros_like(t) if V is None else V
    V_cmd = V if V_cmd is None else V_cmd
    V_hat = V_cmd if V_hat is None else V_hat
    return pd.DataFrame({"t_s": t, "r_um": r, "y_um": y, "y_meas_um": y, "V_hat_V": V_hat, "V_cmd_V": V_cmd,
                         "V_V": V, "V_eff_V": V})


def first_order(t, t0, tau, size):
    return np.where(t >= t0, size * (1.0 - np.exp(-(t - t0) / tau)), 0.0)


def second_order(t, t0, zeta, wn, size):
    tau = np.clip(t - t0, 0.0, None)
    wd, phi = wn * math.sqrt(1 - zeta**2), math.acos(zeta)
    return size * (1.0 - np.exp(-zeta * wn * tau) / math.sqrt(1 - zeta**2) * np.sin(wd * tau + phi))


# ------------------------------------------------------------------ step metrics


def test_first_order_settling_and_rise():
    # y = 100 (1 - exp(-t / tau)): |y - 100| = 2 at tau ln 50, 5 at tau ln 20
    t, tau = grid(0.3), 0.01
    y = first_order(t, 0.005, tau, 100.0)
    s2 = settling(t, y, 0.005, 100.0, 100.0)
    assert s2.verified and s2.note == ""
    # linear interpolation of a convex exponential over one sample: far below one sample
    assert s2.time_s == pytest.approx(tau * math.log(50), abs=0.01 * DT)
    assert settling(t, y, 0.005, 100.0, 100.0, band_pct=5).time_s == pytest.approx(tau * math.log(20), abs=0.01 * DT)
    assert rise_time_s(t, y, 0.005, 0.0, 100.0) == pytest.approx(tau * math.log(9), rel=1e-4)
    assert overshoot_pct(t, y, 0.005, 100.0, 100.0) == 0.0


def _last_exit_second_order(t0, zeta, wn, band):
    """Exact last exit of the normalised second-order step response from the band, by root finding."""
    from scipy.optimize import brentq
    wd = wn * math.sqrt(1 - zeta**2)
    dev = lambda tau: abs(second_order(np.array([t0 + tau]), t0, zeta, wn, 1.0)[0] - 1.0) - band  # noqa: E731
    # the envelope e^{-zeta wn tau} / sqrt(1 - zeta^2) reaches the band at tau_env; the last exit is the
    # last root of dev before it: scan backwards in steps of a tenth of a half period to bracket it
    tau_env = math.log(1.0 / (band * math.sqrt(1 - zeta**2))) / (zeta * wn)
    step = 0.1 * math.pi / wd
    hi = tau_env
    while dev(hi - step) <= 0:
        hi -= step
    return t0 + brentq(dev, hi - step, hi, xtol=1e-15)


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.6])
def test_second_order_settling_is_the_exact_last_exit(zeta):
    t0, wn = 0.005, 2 * math.pi * 50
    t = grid(0.5)
    y = second_order(t, t0, zeta, wn, 100.0)
    exact = _last_exit_second_order(t0, zeta, wn, 0.02) - t0
    s = settling(t, y, t0, 100.0, 100.0)
    assert s.verified
    # bound of the interpolation error at the crossing: |y''| <= 100 wn^2 e^{-zeta wn tau} / sqrt(1-z^2)
    # (both terms of the damped sine's second derivative are bounded by wn^2 times its envelope)
    k = round((t0 + exact) / DT)
    slope = abs(y[k + 1] - y[k - 1]) / (2 * DT)
    curvature = 100 * wn**2 * math.exp(-zeta * wn * exact) / math.sqrt(1 - zeta**2)
    assert s.time_s == pytest.approx(exact, abs=2 * DT**2 * curvature / (8 * slope))


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.6])
def test_second_order_overshoot(zeta):
    t = grid(0.5)
    y = second_order(t, 0.005, zeta, 2 * math.pi * 50, 100.0)
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert overshoot_pct(t, y, 0.005, 100.0, 100.0) == pytest.approx(expected, rel=1e-3)


def test_step_down_is_mirrored():
    t, tau = grid(0.3), 0.01
    y = 100.0 - first_order(t, 0.005, tau, 100.0)
    assert settling(t, y, 0.005, 0.0, -100.0).time_s == pytest.approx(tau * math.log(50), abs=0.01 * DT)
    assert rise_time_s(t, y, 0.005, 100.0, -100.0) == pytest.approx(tau * math.log(9), rel=1e-4)


def test_a_persisting_3_percent_oscillation_never_settles():
    # 3 % of the step around the final value, forever: it leaves the 2 % band every period (20 ms)
    t = grid(1.0)
    y = np.where(t >= 0.005, 100.0 + 3.0 * np.sin(2 * math.pi * 50 * t), 0.0)
    s = settling(t, y, 0.005, 100.0, 100.0)
    assert not s.verified and math.isnan(s.time_s)
    assert "2 % band" in s.note


def test_reentering_the_band_at_the_last_sample_is_not_settled():
    # settled early, but the second-to-last sample is 5 % off: it re-enters at the last sample
    t = grid(0.2)
    y = np.where(t >= 0.005, 100.0, 0.0)
    y[-2] = 105.0
    s = settling(t, y, 0.005, 100.0, 100.0)
    assert not s.verified and math.isnan(s.time_s)
    # the exit is interpolated between the last two samples: 105 -> 100 crosses 102 at 3/5 of dt
    assert s.exit_s == pytest.approx(t[-2] + 0.6 * DT, abs=1e-12)
    assert "ms before the end of the record" in s.note and "needs 20 ms" in s.note
    # the last sample itself outside: not settled either, and said so
    y[-1] = 105.0
    s = settling(t, y, 0.005, 100.0, 100.0)
    assert not s.verified and math.isnan(s.exit_s) and "at the end of the record" in s.note


def test_the_verification_window_decides():
    # first order, tau = 10 ms: last exit at tau ln 50 = 39.12 ms after the step
    tau, t0 = 0.01, 0.005
    exit_s = t0 + tau * math.log(50)
    for end, verified in ((exit_s + SETTLING_VERIFY_S + 2 * DT, True), (exit_s + SETTLING_VERIFY_S - 2 * DT, False)):
        t = grid(end)
        s = settling(t, first_order(t, t0, tau, 100.0), t0, 100.0, 100.0)
        assert s.verified is verified
    t = grid(0.3)
    y = first_order(t, t0, tau, 100.0)
    assert not settling(t, y, t0, 100.0, 100.0, verify_s=0.3).verified   # longer than the record holds
    ramp = 50.0 * t
    assert not settling(t, ramp, 0.0, 100.0, 100.0).verified
    assert math.isnan(rise_time_s(t, ramp, 0.0, 0.0, 100.0))
    flat = settling(t, np.full_like(t, 100.0), 0.0, 100.0, 100.0)
    assert flat.verified and flat.time_s == 0.0


def test_verify_window_from_the_slowest_pole():
    assert verify_window_s() == SETTLING_VERIFY_S
    # slowest mode Re s = -10 1/s: three time constants, 0.3 s
    s = np.array([-2000.0, -10 + 300j, -10 - 300j, -500.0])
    assert verify_window_s(s) == pytest.approx(0.3, rel=1e-12)
    # the same poles as discrete poles of a 20 kHz loop: z = e^{s dt}
    assert verify_window_s(np.exp(s * DT), dt_s=DT) == pytest.approx(0.3, rel=1e-9)
    assert verify_window_s([-1e4, -5e3]) == SETTLING_VERIFY_S          # fast modes: the 20 ms floor
    assert verify_window_s([-10.0, 1e-3]) == math.inf                  # unstable: never verified
    # z = 0 (dead beat) decays at once; z = 0.5 has tau = dt / ln 2
    assert verify_window_s([0.0, 0.5], dt_s=DT, min_s=0.0) == pytest.approx(3 * DT / math.log(2), rel=1e-12)


def test_next_step_duration():
    verified = Settling(0.03, True, 0.035)
    assert next_step_duration_s(verified, 0.1) is None
    late = Settling(math.nan, False, 0.0948)          # left the band 5.2 ms before the end of 0.1 s
    assert next_step_duration_s(late, 0.1) == pytest.approx(0.2)   # doubling exceeds exit + 20 ms + 1 ms
    assert next_step_duration_s(late, 0.1, verify_s=0.3) == pytest.approx(0.0948 + 0.3 + 1e-3)
    outside = Settling(math.nan, False, math.nan)
    assert next_step_duration_s(outside, 0.6) == 1.0            # capped
    assert next_step_duration_s(outside, 1.0) is None           # at the cap: give up


def test_steady_state_error_is_on_the_window_after_settling():
    # y = 99 (1 - e^{-t/tau}), r = 100: e = 1 + 99 e^{-t/tau}; settled (2 %) at t_s = tau ln 99, where
    # 99 e^{-t_s/tau} = 1, so the mean of e over [t_s, t_s + W) is 1 + (tau / W)(1 - e^{-W/tau})
    tau, t0, W = 0.004, 0.005, SETTLING_VERIFY_S
    expected = 1.0 + tau / W * (1.0 - math.exp(-W / tau))
    for duration in (0.1, 0.5):  # the record's length does not matter
        t = grid(duration)
        y = first_order(t, t0, tau, 99.0)
        s = settling(t, y, t0, 100.0, 100.0)
        assert s.time_s == pytest.approx(tau * math.log(99), abs=0.01 * DT)
        sse = steady_state_error_um(t, np.where(t >= t0, 100.0, 0.0) - y, s, t0)
        assert sse == pytest.approx(expected, abs=DT / W * 2.0)
    assert math.isnan(steady_state_error_um(t, y, Settling(math.nan, False, math.nan), t0))


# ------------------------------------------------------------------ tracking and loops


@settings(max_examples=30, deadline=None)
@given(a=st.floats(0.1, 100.0), b=st.floats(0.1, 100.0), phase=st.floats(0.0, math.pi))
def test_ellipse_area(a, b, phase):
    # (a sin t, b sin(t + phi)) sampled at N uniform t is an affine image (determinant a b sin phi) of
    # the regular N-gon inscribed in the unit circle, area (N / 2) sin(2 pi / N); the continuous ellipse
    # has pi a b sin(phi)
    n = 4000
    theta = np.arange(n) * 2 * math.pi / n
    x, y = a * np.sin(theta), b * np.sin(theta + phase)
    polygon = a * b * math.sin(phase) * 0.5 * n * math.sin(2 * math.pi / n)
    assert loop_area(x, y) == pytest.approx(polygon, rel=1e-12, abs=1e-12 * a * b)
    assert loop_area(x, y) == pytest.approx(math.pi * a * b * math.sin(phase), rel=(2 * math.pi / n) ** 2 / 6 * 1.01,
                                            abs=1e-12 * a * b)


def test_loop_traversed_either_way_and_from_any_start():
    theta = np.arange(1000) * 2 * math.pi / 1000
    x, y = 3.0 + 2.0 * np.cos(theta), -1.0 + 2.0 * np.sin(theta)
    polygon = 4.0 * 0.5 * 1000 * math.sin(2 * math.pi / 1000)   # regular 1000-gon of radius 2
    for xs, ys in ((x, y), (x[::-1], y[::-1]), (np.roll(x, 137), np.roll(y, 137))):
        assert loop_area(xs, ys) == pytest.approx(polygon, rel=1e-12)


@pytest.mark.parametrize("offset", [0.0, 0.5])
def test_figure_eight_counts_both_lobes(offset):
    # (sin t, sin 2t): two lobes of area 4/3 each, traversed in opposite senses (signed sum: 0).
    # offset 0: the crossing at the origin is a sample (t = 0 and pi); 0.5: it lies inside two edges
    n = 4000
    h = 2 * math.pi / n
    theta = (np.arange(n) + offset) * h
    x, y = np.sin(theta), np.sin(2 * theta)
    signed = 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
    assert abs(signed) < 1e-9                                        # what the shoelace sum gave
    assert loop_area(x, y) == pytest.approx(8.0 / 3.0, rel=h**2)
    assert loop_area(x[::-1], y[::-1]) == pytest.approx(loop_area(x, y), rel=1e-12)
    if offset == 0.0:
        # each lobe alone is a simple polygon closed at the origin: its shoelace area is exact for it
        half = n // 2
        lobes = [(x[:half + 1], y[:half + 1]), (np.r_[x[half:], 0.0], np.r_[y[half:], 0.0])]
        exact = sum(abs(0.5 * (np.dot(a, np.roll(b, -1)) - np.dot(np.roll(a, -1), b))) for a, b in lobes)
        assert loop_area(x, y) == pytest.approx(exact, rel=1e-12)


def test_bowtie_and_doubly_wound_loop():
    # the polygon (0,0) (1,0) (0,1) (1,1): two triangles of 1/4 meeting at (1/2, 1/2)
    assert loop_area([0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]) == pytest.approx(0.5, rel=1e-15)
    # a square traversed twice winds its inside twice
    assert loop_area([0.0, 1.0, 1.0, 0.0] * 2, [0.0, 0.0, 1.0, 1.0] * 2) == pytest.approx(2.0, rel=1e-15)


def _grid_winding_area(x, y, cells=600):
    """Integral of |winding number| over a cells x cells grid of cell centres (an independent estimate)."""
    lo_x, hi_x, lo_y, hi_y = x.min(), x.max(), y.min(), y.max()
    gx = lo_x + (np.arange(cells) + 0.5) * (hi_x - lo_x) / cells
    gy = lo_y + (np.arange(cells) + 0.5) * (hi_y - lo_y) / cells
    px, py = np.meshgrid(gx, gy)
    winding = np.zeros_like(px)
    for (ax, ay), (bx, by) in zip(zip(x, y), zip(np.roll(x, -1), np.roll(y, -1))):
        up, down = (ay <= py) & (by > py), (by <= py) & (ay > py)  # the edge crosses the point's row
        side = (bx - ax) * (py - ay) - (px - ax) * (by - ay)       # > 0: the point lies left of the edge
        winding += (up & (side > 0)).astype(float) - (down & (side < 0)).astype(float)
    return np.abs(winding).sum() * (hi_x - lo_x) * (hi_y - lo_y) / cells**2, (hi_x - lo_x) / cells, (hi_y - lo_y) / cells


@pytest.mark.parametrize("seed", range(6))
def test_self_crossing_polygons_match_a_grid_of_winding_numbers(seed):
    # random polygons of 6-16 vertices cross themselves many times: the slabs are cut at the crossings.
    # The grid estimate errs only in the ~perimeter / h cells an edge passes through (h the cell
    # diagonal), each by a part of its area hx hy that is uniform in sign and size: a random sum of
    # standard deviation sqrt(perimeter / h) hx hy / sqrt(12), here ~1e-4; the bound is 6 of them
    rng = np.random.default_rng(seed)
    n = 6 + 2 * seed
    x, y = rng.normal(size=n), rng.normal(size=n)
    grid, hx, hy = _grid_winding_area(x, y)
    perimeter = float(np.hypot(np.diff(np.r_[x, x[:1]]), np.diff(np.r_[y, y[:1]])).sum())
    sigma = math.sqrt(perimeter / math.hypot(hx, hy)) * hx * hy / math.sqrt(12)
    assert loop_area(x, y) == pytest.approx(grid, abs=6 * sigma)
    # any start, either sense, shifted and scaled: the same area, to rounding
    for xs, ys, scale in ((np.roll(x, 3), np.roll(y, 3), 1.0), (x[::-1], y[::-1], 1.0), (2 * x + 1, y - 3, 2.0)):
        assert loop_area(xs, ys) == pytest.approx(scale * loop_area(x, y), rel=1e-12)


def test_a_curve_with_a_missing_point_has_no_area():
    theta = np.arange(100) * 2 * math.pi / 100
    x, y = np.cos(theta), np.sin(theta)
    for bad in (x, y):
        bad = bad.copy()
        bad[37] = np.nan
        assert math.isnan(loop_area(bad, y)) and math.isnan(loop_area(x, bad))


def test_the_recut_lines_are_those_sliced_from_scratch():
    # loop_area slices again only the slabs cut at crossings: its final lines must be exactly those that
    # slicing every edge on the final slab edges gives (values, order and ties)
    from piezobench.testbench import metrics
    seen = {}
    recut = metrics._recut

    def spy(lines, cut_slabs, events, finer, x, y, slope):
        seen["out"] = recut(lines, cut_slabs, events, finer, x, y, slope)
        seen["args"] = (finer, x, y, slope)
        return seen["out"]

    rng = np.random.default_rng(11)
    for trial in range(20):
        n = rng.integers(8, 60)
        x, y = np.round(rng.normal(size=n), 2), rng.normal(size=n)  # rounding: shared abscissae, vertical edges
        if trial % 2:  # traversed twice: every line has a twin, ties in every slab
            x, y = np.r_[x, x], np.r_[y, y]
        seen.clear()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(metrics, "_recut", spy)
            loop_area(x, y)
        if not seen:
            continue
        finer, xs, ys, slope = seen["args"]
        lo = np.searchsorted(finer, np.minimum(xs, np.roll(xs, -1)))
        hi = np.searchsorted(finer, np.maximum(xs, np.roll(xs, -1)))
        scratch = metrics._slab_lines(np.arange(xs.size), lo, hi, finer, xs, ys, slope)
        for got, want in zip(seen["out"][0], scratch):
            np.testing.assert_array_equal(got, want)


def test_a_voltage_loop_that_repeats_a_signal_is_not_computed_again(monkeypatch):
    from piezobench.testbench import scoring
    calls = []
    real = scoring.mean_loop_area
    monkeypatch.setattr(scoring, "mean_loop_area", lambda t, x, *a: calls.append(x) or real(t, x, *a))
    t = np.arange(4000) * 1e-3
    r = 50.0 + 40.0 * np.sin(2 * np.pi * t)
    df = run_frame(t, r, 50.0 + 40.0 * np.sin(2 * np.pi * t - 0.2), V=r / 10.0)  # V_hat = V_cmd = V
    p = ScoreParams(command_type="sine", start_s=0.0, end_s=4.0, amplitude_um=40.0, offset_um=50.0,
                    frequency_hz=1.0, range_um=100.0)
    scores = scoring.score_run(df, p)
    assert len(calls) == 2  # r_um, then V_V; V_hat_V is V_V
    assert scores["vhat_loop_area_V_um"] == scores["voltage_loop_area_V_um"] > 0


def test_mean_loop_area_averages_the_periods():
    # two 10 Hz periods of ellipses with semi-axes (1, 2) and then (1, 4): areas 2 pi and 4 pi (times
    # the regular 2000-gon's factor), mean 3 pi
    t = np.arange(4000) * DT
    theta = 2 * math.pi * 10 * t
    x = np.cos(theta)
    y = np.where(t < 0.1, 2.0, 4.0) * np.sin(theta)
    factor = 0.5 * 2000 * math.sin(2 * math.pi / 2000) / math.pi
    assert mean_loop_area(t, x, y, 0.0, 0.1, 2) == pytest.approx(3 * math.pi * factor, rel=1e-12)
    assert mean_loop_area(t, x, y, 0.1, 0.1, 1) == pytest.approx(4 * math.pi * factor, rel=1e-12)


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
    assert set(scores) == set(SCORE_KEYS) | set(SCORE_TEXT_KEYS)
    assert scores["settling_time_s"] == pytest.approx(tau * math.log(99.0 / 1.0), abs=0.01 * DT)
    assert scores["settling_note"] == ""
    assert scores["rise_time_s"] == pytest.approx(tau * math.log((99 - 10) / (99 - 90)), rel=1e-3)
    # mean of e = 1 + 99 e^{-t/tau} over the 20 ms after settling (see the steady-state test)
    W = SETTLING_VERIFY_S
    assert scores["steady_state_error_um"] == pytest.approx(1.0 + tau / W * (1 - math.exp(-W / tau)),
                                                            abs=2 * DT / W)
    assert scores["peak_voltage_V"] == pytest.approx(7.0 * 0.99, rel=1e-3)
    for key in ("rms_error_um", "max_error_pct", "loop_area_um2", "voltage_loop_area_V_um", "vhat_loop_area_V_um"):
        assert math.isnan(scores[key])
    # a record that ends before the verification window: not settled, and said why
    short = score_run(run_frame(t[:800], r[:800], y[:800], V[:800]),
                      {"command_type": "step", "start_s": 0.005, "range_um": 100.0, "amplitude_um": 100.0})
    assert math.isnan(short["settling_time_s"]) and math.isnan(short["steady_state_error_um"])
    assert "needs 20 ms in the band" in short["settling_note"]


def test_score_sine_run_against_the_analytic_answers():
    scenario = load_scenario(ROOT / "scenarios" / "paper" / "sine_10hz.toml")
    t, A, B, k = grid(scenario.duration_s), 2.0, 1.5, 0.07
    theta = 2 * math.pi * 10.0 * t
    r = scenario.command.reference(t)
    y = r - A * np.sin(theta)
    V = k * y + B * np.sin(theta)
    V_hat = k * y + 0.25 * np.sin(theta)
    scores = score_run(run_frame(t, r, y, V, V_hat=V_hat), scenario)
    assert scores["rms_error_um"] == pytest.approx(A / math.sqrt(2), rel=1e-6)
    assert scores["max_error_um"] == pytest.approx(A, rel=1e-4)
    assert scores["rms_error_pct"] == pytest.approx(A / math.sqrt(2), rel=1e-6)  # range 100 um
    # every loop is an ellipse (a shear of (B sin, -50 cos) and the like, which keeps areas) sampled
    # at 2000 points a period: the regular 2000-gon's factor times pi 50 B
    factor = 0.5 * 2000 * math.sin(2 * math.pi / 2000) / math.pi
    assert scores["loop_area_um2"] == pytest.approx(math.pi * 50.0 * A * factor, rel=1e-9)
    assert scores["voltage_loop_area_V_um"] == pytest.approx(math.pi * 50.0 * B * factor, rel=1e-9)
    assert scores["vhat_loop_area_V_um"] == pytest.approx(math.pi * 50.0 * 0.25 * factor, rel=1e-9)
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
    from piezobench.testbench.metrics import SATURATION_TOL_V
    t = grid(0.01)
    V_cmd = np.where(t < 0.005, -0.5 * SATURATION_TOL_V, -2 * SATURATION_TOL_V)  # dither, then a real demand
    effort = control_effort(t, np.zeros_like(t), V_cmd, 0.0, 60.0)
    assert effort["saturation_time_s"] == pytest.approx(np.count_nonzero(t >= 0.005) * DT)


# --------------------------------------------------------------------------------------------------
# scoring from a stream of chunks
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n, chunk", [(2, 1), (6001, 7), (60_000, 65_536), (1_200_000, 65_536), (12_000_000, 1 << 20)])
def test_sample_interval_is_the_median_of_the_whole_grid(n, chunk):
    assert sample_interval_s(n, DT, chunk) == float(np.median(np.diff(np.arange(n) * DT)))


def _chunks(df: pd.DataFrame, size: int):
    for k0 in range(0, len(df), size):
        yield {c: df[c].to_numpy()[k0:k0 + size] for c in df.columns}


@pytest.mark.parametrize("command", ["sine", "staircase"])
@pytest.mark.parametrize("chunk", [1, 13, 4096])
def test_stream_scores_equal_the_whole_run_scores(command, chunk):
    # a run of a few periods with slew, saturation and a transient; fed in chunks (down to one sample)
    # the scores are score_run's: extremes and loop areas exactly, sums of squares to rounding
    n = round(0.35 * RATE)  # 3.5 periods of 10 Hz: the window is periods 2 and 3, not the last half
    t = np.arange(n) * DT
    rng = np.random.default_rng(5)
    r = 50.0 * (1.0 - np.cos(2 * math.pi * 10.0 * t)) if command == "sine" else np.where(t >= 0.1, 60.0, 30.0)
    y = r - 3.0 * np.sin(2 * math.pi * 10.0 * t + 0.3) - np.where(t < 0.1, 20.0, 0.0) + rng.normal(0, 0.1, n)
    V_cmd = y / 14.0 + rng.normal(0, 0.5, n)
    V = np.clip(V_cmd, 0.0, 60.0)
    df = run_frame(t, r, y, V, V_cmd, V_hat=V_cmd - 0.2)
    p = ScoreParams(command_type=command, start_s=0.0, range_um=100.0, amplitude_um=100.0,
                    frequency_hz=10.0 if command == "sine" else None, end_s=0.35)
    whole = score_run(df, p)
    stream = StreamScore(p, n, DT)
    for part in _chunks(df, chunk):
        stream.add(part)
    streamed = stream.result()
    assert streamed.keys() == whole.keys()
    assert whole["saturation_time_s"] > 0 and whole["rms_error_um"] > 1.0
    if command == "sine":
        assert np.isfinite(whole["loop_area_um2"])
        t0, t1 = steady_window(p, n * DT)
        pd.testing.assert_frame_equal(stream.steady, df[(t >= t0 - DT / 2) & (t < t1 - DT / 2)].reset_index(drop=True))
    for key in SCORE_KEYS:
        assert streamed[key] == pytest.approx(whole[key], rel=1e-12, nan_ok=True), key
    for key in ("peak_voltage_V", "peak_command_voltage_V", "peak_slew_V_per_s", "saturation_time_s",
                "saturation_fraction", "max_error_um", "loop_area_um2", "voltage_loop_area_V_um"):
        assert streamed[key] == whole[key] or (math.isnan(whole[key]) and math.isnan(streamed[key])), key


def test_a_step_is_not_scored_from_a_stream():
    with pytest.raises(ValueError, match="step"):
        StreamScore(ScoreParams(command_type="step", start_s=0.005, range_um=100.0, amplitude_um=100.0), 100, DT)
