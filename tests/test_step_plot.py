"""The step plot (report.figure_step): zoomed on the transient, the settling band, each settling time marked."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from piezobench import defaults as D
from piezobench.testbench.config import Command
from piezobench.testbench.metrics import settling
from piezobench.testbench.report import figure_step

FS_HZ = 20000.0
START_S, AMPLITUDE_UM, OFFSET_UM = 0.005, 100.0, 10.0
STEP = Command(type="step", amplitude_um=AMPLITUDE_UM, offset_um=OFFSET_UM, start_s=START_S)


def first_order(tau_s: float, duration_s: float = 1.0) -> pd.DataFrame:
    """A first-order step response from OFFSET_UM to OFFSET_UM + AMPLITUDE_UM at START_S: it settles into
    the 2 % band at tau ln 50 after the step."""
    t = np.arange(int(duration_s * FS_HZ)) / FS_HZ
    after = t >= START_S
    r = np.where(after, OFFSET_UM + AMPLITUDE_UM, OFFSET_UM)
    y = OFFSET_UM + np.where(after, AMPLITUDE_UM * (1.0 - np.exp(-(t - START_S) / tau_s)), 0.0)
    return pd.DataFrame({"t_s": t, "r_um": r, "y_um": y, "V_V": y / 14.26})


def settling_s(df: pd.DataFrame) -> float:
    """The run's settling time as the summary computes it."""
    return settling(df["t_s"], df["y_um"], START_S, OFFSET_UM + AMPLITUDE_UM, AMPLITUDE_UM).time_s


def artists(fig, gid_prefix: str, panel: int = 1) -> dict:
    """The artists of panel ``panel`` (0: the response, 1: near the target) whose gid starts with ``gid_prefix``."""
    ax = fig.axes[panel]
    return {a.get_gid(): a for a in (*ax.lines, *ax.patches) if (a.get_gid() or "").startswith(gid_prefix)}


def band_um(band) -> tuple[float, float]:
    """The band's lower and upper edge, um (a horizontal span: its y in data coordinates)."""
    return band.get_y(), band.get_y() + band.get_height()


def test_the_axis_is_zoomed_on_the_slowest_settling_and_each_settling_is_marked():
    runs = {"fast": first_order(0.005), "slow": first_order(0.02), "never": first_order(5.0)}
    times = {label: settling_s(df) for label, df in runs.items()}
    # tau ln 50 (the band is reached at 1 - e^(-t / tau) = 0.98), to the interpolation between samples
    assert times["fast"] == pytest.approx(0.005 * math.log(50), abs=1 / FS_HZ)
    assert times["slow"] == pytest.approx(0.02 * math.log(50), abs=1 / FS_HZ)
    assert math.isnan(times["never"])
    fig = figure_step(runs, "t", STEP, D.SETTLING_BAND_PCT, times)

    span_s = D.STEP_PLOT_SETTLING_TIMES * times["slow"]
    low_ms, high_ms = fig.axes[0].get_xlim()
    assert low_ms == pytest.approx(1e3 * max(0.0, START_S - D.STEP_PLOT_LEAD_FRACTION * span_s))
    assert high_ms == pytest.approx(1e3 * (START_S + span_s))
    assert all(ax.get_xlim() == (low_ms, high_ms) for ax in fig.axes)  # every panel shares the zoom
    assert high_ms < 0.2 * 1e3  # 2 x 78 ms of a 1 s record

    marks = artists(fig, "settling:")
    assert sorted(marks) == ["settling:fast", "settling:slow"]  # the run that never settled is not marked
    for label in ("fast", "slow"):
        (x_ms,), (y_um,) = marks[f"settling:{label}"].get_data()
        assert x_ms == pytest.approx(1e3 * (START_S + times[label]))
        # on the band's lower edge (the exit is interpolated between samples; the response is smooth there)
        assert y_um == pytest.approx(OFFSET_UM + 0.98 * AMPLITUDE_UM, abs=1e-3)
        assert marks[f"settling:{label}"].get_color() == next(
            line.get_color() for line in fig.axes[0].lines if line.get_label() == label)
    assert artists(fig, "settling:", panel=0) == {}  # marked where the band is wide enough to see them


def test_the_settling_band_is_drawn_around_the_target():
    fig = figure_step({"a": first_order(0.005)}, "t", STEP, 5.0, {"a": 0.01})
    target = OFFSET_UM + AMPLITUDE_UM
    for panel in (0, 1):
        (band,) = artists(fig, "settling_band", panel).values()
        assert band_um(band) == pytest.approx((target - 5.0, target + 5.0))  # 5 % of a 100 um step
    # the panel near the target is D.STEP_PLOT_NEAR_BANDS bands high on either side
    assert fig.axes[1].get_ylim() == pytest.approx((target - D.STEP_PLOT_NEAR_BANDS * 5.0,
                                                    target + D.STEP_PLOT_NEAR_BANDS * 5.0))


def test_without_a_settled_run_the_whole_record_is_shown_and_the_step_is_read_off_the_command():
    run = first_order(5.0, duration_s=0.2)
    fig = figure_step({"never": run})
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, 1e3 * run["t_s"].iloc[-1]))
    assert artists(fig, "settling:") == {}
    (band,) = artists(fig, "settling_band").values()
    # read off r_um: offset r_um[0] = 10 um, step 100 um, the default 2 % band around 110 um
    assert band_um(band) == pytest.approx((108.0, 112.0))
