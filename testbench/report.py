"""Report of a batch of runs: summary CSV, the paper's figures (Figs 12, 14-19) and a markdown report.

``runs`` arguments map a label (usually the controller id) to a run's DataFrame with columns
``t_s, r_um, y_um, y_meas_um, V_hat_V, V_cmd_V, V_V, V_eff_V``. The summary is a DataFrame with one row per
run (e.g. columns ``scenario``, ``controller`` and the keys of :func:`testbench.scoring.score_run`).
Every file is written atomically (:mod:`piezobench.atomic`).

The ``figure_*`` functions take ``runs`` (label -> run DataFrame), optionally a time ``window`` ``(t0, t1)``
in s (``t0 <= t < t1``, e.g. :func:`testbench.scoring.steady_window`; None = all) and a ``title``, and
return a :class:`matplotlib.figure.Figure`; each ``plot_*`` saves its ``figure_*`` as a PNG atomically and
returns the path. Figures are drawn with the Agg canvas, without pyplot: importing
this module does not choose or change the user's matplotlib backend, and no figure is registered with
pyplot. User text (titles, run labels) is drawn as plain text: no mathtext and no TeX, so ``$`` or a
backslash in a scenario's description is shown as written.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from piezobench import defaults as D
from piezobench.atomic import save_figure_atomic, write_csv_atomic, write_text_atomic
from piezobench.testbench import kinds
from piezobench.testbench.criteria import pole_text
from piezobench.testbench.robust import robustness_section
from piezobench.testbench.scoring import SETTLING_VERIFY_S

if TYPE_CHECKING:  # matplotlib is imported only when a figure is drawn (a warm rerun draws none)
    from piezobench.testbench.config import Command
    from matplotlib.figure import Figure
    from matplotlib.text import Text

__all__ = [
    "COMMAND_TABLES",
    "LOOP_MODELS",
    "TABLE_COLUMNS",
    "figure_loops",
    "figure_robustness",
    "figure_step",
    "figure_tracking",
    "format_table",
    "is_design_report",
    "linear_residual",
    "margins_table",
    "markdown_table",
    "overview_table",
    "plot_loops",
    "plot_robustness",
    "plot_step",
    "plot_tracking",
    "write_report_md",
    "write_summary",
]

#: Columns :func:`format_table` shows for a summary without a ``command`` column (those present).
TABLE_COLUMNS = ("scenario", "controller", "stable", "settling_time_s", "overshoot_pct", "steady_state_error_um",
                 "rms_error_um", "max_error_um", "loop_area_um2", "voltage_loop_area_V_um",
                 "vhat_loop_area_V_um", "peak_voltage_V", "peak_slew_V_per_s", "pass")
#: The tables :func:`format_table` prints, one per kind of command: (title, command types, columns). The
#: other scores are in summary.csv and report.md.
COMMAND_TABLES = (
    ("step", ("step",), ("scenario", "controller", "stable", "settling_time_s", "overshoot_pct",
                         "steady_state_error_um", "peak_voltage_V", "peak_slew_V_per_s", "pass")),
    ("sine, triangle", ("sine", "triangle"), ("scenario", "controller", "stable", "rms_error_um", "max_error_um",
                                             "residual_hysteresis_pct", "phase_lag_deg", "loop_area_um2",
                                             "voltage_loop_area_V_um", "peak_voltage_V", "pass")),
    ("staircase, csv", ("staircase", "csv"), ("scenario", "controller", "stable", "rms_error_um", "max_error_um",
                                             "peak_voltage_V", "peak_slew_V_per_s", "pass")),
)

Runs = Mapping[str, pd.DataFrame]
Window = tuple[float, float] | None


def write_summary(df: pd.DataFrame, out_dir: str | Path) -> Path:
    """Write the summary (one row per run) as ``out_dir/summary.csv`` (the folder is created); returns the file."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return write_csv_atomic(df, out / "summary.csv")


def _select(df: pd.DataFrame, window: Window) -> pd.DataFrame:
    if window is None:
        return df
    t = df["t_s"]
    return df[(t >= window[0]) & (t < window[1])]


def _figure(figsize: tuple[float, float]) -> Figure:
    """A figure on the Agg canvas, unknown to pyplot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _plain(text: Text) -> Text:
    """Draw ``text`` as written: no mathtext, no TeX (whatever the user's rcParams say)."""
    text.set_parse_math(False)
    text.set_usetex(False)
    return text


def _save(fig: Figure, path: str | Path) -> Path:
    return save_figure_atomic(fig, path, dpi=120)


def _finish(fig: Figure, axes, title: str) -> Figure:
    """Title, grids and legends (the title and the run labels as plain text)."""
    _plain(fig.suptitle(title))
    for ax in axes:
        ax.grid(True, alpha=0.3)
        for text in ax.legend(fontsize="small").get_texts():
            _plain(text)
    fig.tight_layout()
    return fig


def figure_step(runs: Runs, title: str = "Step response", step: Command | None = None,
                band_pct: float = D.SETTLING_BAND_PCT, settling_s: Mapping[str, float] | None = None) -> Figure:
    """Step responses (Figs 14-15): (a) tip displacement and command, (b) the same near the target, (c) applied
    voltage, vs time.

    The time axis is zoomed on the transient: from just before the step to
    :data:`~piezobench.defaults.STEP_PLOT_SETTLING_TIMES` times the slowest settling time after it
    (the whole record when no run settled). Panels (a) and (b) show the settling band around the target;
    (b), whose height is a few bands, marks each settled run's settling time on its response.

    Parameters
    ----------
    runs : mapping of str to DataFrame
        Label -> run (columns ``t_s``, ``r_um``, ``y_um``, ``V_V``).
    title : str
        Figure title (plain text).
    step : Command, optional
        The step command (``start_s``, ``offset_um``, ``amplitude_um``); None: read off the first run's
        ``r_um`` (offset ``r_um[0]``, the step at its first change).
    band_pct : float
        Settling band half-width, percent of the step size (the scenario's ``scoring.settling_band_pct``).
    settling_s : mapping of str to float, optional
        Label -> settling time after the step, s (the summary's ``settling_time_s``); a NaN or missing
        label (not settled) is not marked.
    """
    fig = _figure((7, 8.5))
    ax_y, ax_near, ax_v = fig.subplots(3, 1, sharex=True, height_ratios=(3, 2, 2))
    first = next(iter(runs.values()))
    start_s, offset_um, amplitude_um = _step_of(first, step)
    target_um, band_um = offset_um + amplitude_um, band_pct / 100.0 * abs(amplitude_um)
    ax_y.plot(1e3 * first["t_s"], first["r_um"], "k--", lw=1, label="command r")
    for ax in (ax_y, ax_near):
        band = ax.axhspan(target_um - band_um, target_um + band_um, color="0.5", alpha=0.25, lw=0,
                          label=f"+-{band_pct:g} % settling band")
        band.set_gid("settling_band")
    settled = {}
    for label, df in runs.items():
        (line,) = ax_y.plot(1e3 * df["t_s"], df["y_um"], label=label)
        ax_near.plot(1e3 * df["t_s"], df["y_um"], color=line.get_color(), label=f"_{label}")
        ax_v.plot(1e3 * df["t_s"], df["V_V"], label=label)
        time_s = (settling_s or {}).get(label, math.nan)
        if time_s is not None and math.isfinite(time_s):
            settled[label] = time_s
            at_s = start_s + time_s
            (mark,) = ax_near.plot([1e3 * at_s], [np.interp(at_s, df["t_s"], df["y_um"])], "o", mfc="none", ms=8,
                                   mew=1.5, color=line.get_color(),
                                   label=f"{label} settled {1e3 * time_s:.1f} ms after the step")
            mark.set_gid(f"settling:{label}")
    ax_y.set_xlim(*(1e3 * t for t in _step_window(first["t_s"], start_s, settled.values())))
    if band_um > 0.0:  # a step of zero size has no band to zoom on
        ax_near.set_ylim(target_um - D.STEP_PLOT_NEAR_BANDS * band_um, target_um + D.STEP_PLOT_NEAR_BANDS * band_um)
    ax_y.set(ylabel="tip displacement y (um)", title="(a) tip displacement")
    ax_near.set(ylabel="y (um)", title="(b) near the target: settling band and settling times")
    ax_v.set(xlabel="time t (ms)", ylabel="applied voltage V (V)", title="(c) control effort")
    return _finish(fig, (ax_y, ax_near, ax_v), title)


def _step_of(run: pd.DataFrame, step: Command | None) -> tuple[float, float, float]:
    """``(start_s, offset_um, amplitude_um)`` of the step: the command's, else read off ``run``'s ``r_um``."""
    if step is not None:
        return step.start_s, step.offset_um, step.amplitude_um
    t, r = np.asarray(run["t_s"], float), np.asarray(run["r_um"], float)
    changed = np.flatnonzero(r != r[0])
    return (t[changed[0]] if changed.size else t[0]), r[0], r[-1] - r[0]


def _step_window(t_s, start_s: float, settling_s) -> tuple[float, float]:
    """The step plot's time range, s: :data:`~piezobench.defaults.STEP_PLOT_SETTLING_TIMES` x the slowest
    settling time after the step, led by :data:`~piezobench.defaults.STEP_PLOT_LEAD_FRACTION` of that span
    (inside the record); the whole record when nothing settled."""
    t0, t1 = float(t_s.iloc[0]), float(t_s.iloc[-1])
    slowest = max(settling_s, default=math.nan)
    if not math.isfinite(slowest) or slowest <= 0.0:
        return t0, t1
    span = D.STEP_PLOT_SETTLING_TIMES * slowest
    return max(t0, start_s - D.STEP_PLOT_LEAD_FRACTION * span), min(t1, start_s + span)


def figure_tracking(runs: Runs, window: Window = None, title: str = "Tracking") -> Figure:
    """Periodic tracking (Figs 16-17): (a) command and tip displacement, (b) tracking error, vs time."""
    fig = _figure((7, 6))
    ax_y, ax_e = fig.subplots(2, 1, sharex=True)
    first = _select(next(iter(runs.values())), window)
    ax_y.plot(first["t_s"], first["r_um"], "k--", lw=1, label="command r")
    for label, df in runs.items():
        df = _select(df, window)
        ax_y.plot(df["t_s"], df["y_um"], label=label)
        ax_e.plot(df["t_s"], df["r_um"] - df["y_um"], label=label)
    ax_y.set(ylabel="tip displacement y (um)", title="(a) tip displacement")
    ax_e.set(xlabel="time t (s)", ylabel="tracking error r - y (um)", title="(b) tracking error")
    return _finish(fig, (ax_y, ax_e), title)


def linear_residual(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` minus its least-squares straight-line fit in ``x``: what of ``y`` is not proportional to ``x``.

    Parameters
    ----------
    x, y : array_like
        E.g. the applied voltage ``V_V`` (V) and the tip displacement ``y_um`` (um) over whole periods.

    Returns
    -------
    ndarray
        ``y - (a + b x)`` with ``(a, b)`` minimising the sum of squares, unit of ``y``: the hysteresis (and
        the dynamics) of a voltage-displacement loop, whose straight part (the static gain, ~14 um/V)
        would otherwise hide it. Subtracting a straight line keeps the loop's area.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    b, a = np.polyfit(x, y, 1)
    return y - (a + b * x)


def figure_loops(runs: Runs, window: Window = None, title: str = "Hysteresis loops") -> Figure:
    """Steady-state loops (Figs 18-19): displacement vs applied voltage (as is, and minus its linear fit)
    and vs command.

    Panels: (a) tip displacement ``y_um`` vs applied voltage ``V_V``; (b) the same with the best straight
    line in V subtracted (:func:`linear_residual`, per run), which shows the hysteresis that the
    ~14 um/V slope hides in (a); (c) ``y_um`` vs the command ``r_um``, with ``y = r``.

    """
    fig = _figure((15, 4.5))
    ax_v, ax_h, ax_r = fig.subplots(1, 3)
    for label, df in runs.items():
        df = _select(df, window)
        ax_v.plot(df["V_V"], df["y_um"], label=label)
        ax_h.plot(df["V_V"], linear_residual(df["V_V"], df["y_um"]), label=label)
        ax_r.plot(df["r_um"], df["y_um"], label=label)
    lo = min(float(_select(df, window)["r_um"].min()) for df in runs.values())
    hi = max(float(_select(df, window)["r_um"].max()) for df in runs.values())
    ax_r.plot([lo, hi], [lo, hi], "k--", lw=1, label="y = r")
    ax_v.set(xlabel="applied voltage V (V)", ylabel="tip displacement y (um)", title="(a) voltage-displacement")
    ax_h.set(xlabel="applied voltage V (V)", ylabel="y - (a + b V) (um)",
             title="(b) minus its linear fit in V: the hysteresis")
    ax_r.set(xlabel="command r (um)", ylabel="tip displacement y (um)", title="(c) command-displacement")
    return _finish(fig, (ax_v, ax_h, ax_r), title)


def figure_robustness(freq_hz: np.ndarray, curves: Mapping[str, np.ndarray],
                    title: str = "Robust performance and stability") -> Figure:
    """Frequency responses against weight bounds (Fig 12), log-log.

    Parameters
    ----------
    freq_hz : array_like
        Frequencies, Hz.
    curves : mapping of str to array_like
        Name -> magnitude (absolute, not dB) at ``freq_hz``, e.g. ``"|S|"``, ``"|KS|"``, ``"1/|We|"``,
        ``"1/|Wu|"``, ``"1/|Wa|"``. Names starting with ``1/`` (the bounds) are drawn dashed.
    title : str, optional
        Figure title.
    """
    fig = _figure((7, 4.5))
    ax = fig.subplots()
    for name, magnitude in curves.items():
        ax.loglog(freq_hz, np.abs(np.asarray(magnitude, float)), "--" if name.startswith("1/") else "-",
                  label=name)
    ax.set(xlabel="frequency (Hz)", ylabel="magnitude (abs; |KS| in V/um)")
    _plain(ax.set_title(title))
    ax.grid(True, which="both", alpha=0.3)
    for text in ax.legend(fontsize="small").get_texts():
        _plain(text)
    fig.tight_layout()
    return fig


def plot_step(runs: Runs, path: str | Path, title: str = "Step response", step: Command | None = None,
              band_pct: float = D.SETTLING_BAND_PCT, settling_s: Mapping[str, float] | None = None) -> Path:
    """:func:`figure_step` saved as a PNG at ``path`` (atomically); returns the path."""
    return _save(figure_step(runs, title, step, band_pct, settling_s), path)


def plot_tracking(runs: Runs, path: str | Path, window: Window = None, title: str = "Tracking") -> Path:
    """:func:`figure_tracking` saved as a PNG at ``path`` (atomically); returns the path."""
    return _save(figure_tracking(runs, window, title), path)


def plot_loops(runs: Runs, path: str | Path, window: Window = None, title: str = "Hysteresis loops") -> Path:
    """:func:`figure_loops` saved as a PNG at ``path`` (atomically); returns the path."""
    return _save(figure_loops(runs, window, title), path)


def plot_robustness(freq_hz: np.ndarray, curves: Mapping[str, np.ndarray], path: str | Path,
                    title: str = "Robust performance and stability") -> Path:
    """:func:`figure_robustness` saved as a PNG at ``path`` (atomically); returns the path."""
    return _save(figure_robustness(freq_hz, curves, title), path)


def _cell(value: object) -> str:
    if isinstance(value, (float, np.floating)):
        return "-" if math.isnan(value) else f"{value:.4g}"
    return "-" if value is None or value == "" else str(value)  # nothing: as a CSV reads it back, NaN


#: Shown for a step that never entered (or stayed in) its settling band during the run.
NOT_SETTLED = "not settled"
#: Shown for an unstable loop's settling time, and in the ``stable`` column.
UNSTABLE = "unstable"
#: How the ``stable`` and ``pass`` verdicts are shown (a run of a scenario without criteria: ``-``).
_VERDICTS = {"stable": {True: "yes", False: "NO"}, "pass": {True: "pass", False: "FAIL"}}


def _verdict(column: str, value: object) -> str:
    """A ``stable`` or ``pass`` cell: True, False (also as read back from a CSV), or nothing."""
    if isinstance(value, str) and value in ("True", "False"):
        value = value == "True"
    return _VERDICTS[column].get(value, "-") if isinstance(value, (bool, np.bool_)) else "-"


def _finite(value: object) -> bool:
    """A finite real number (a value read back from an earlier run's files may be anything)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
        and math.isfinite(value)


def _cells(summary: pd.DataFrame, columns: Sequence[str] | None) -> tuple[list[str], list[list[str]]]:
    if columns is None:
        columns = [c for c in TABLE_COLUMNS if c in summary.columns] or list(summary.columns)
    columns = list(columns)
    rows = [[_verdict(c, v) if c in _VERDICTS else pole_text(v) if c == "max_pole_magnitude" and _finite(v)
             else _cell(v) for c, v in zip(columns, row)]
            for row in summary[columns].itertuples(index=False)]
    if "settling_time_s" in columns and "command" in summary.columns:
        k = columns.index("settling_time_s")
        stable = summary["stable"] if "stable" in summary.columns else [True] * len(summary)
        for row, command, value, ok in zip(rows, summary["command"], summary["settling_time_s"], stable):
            if command == "step" and not _finite(value):
                row[k] = NOT_SETTLED if _verdict("stable", ok) != "NO" else UNSTABLE
    return columns, rows


def _header_lines(name: str, width: int) -> tuple[str, str]:
    """A column name on two lines, split after an underscore, when it is wider than its cells (``width``)
    and splitting narrows it; else ``("", name)``."""
    cuts = [i + 1 for i, c in enumerate(name) if c == "_"]
    if len(name) <= max(width, 8) or not cuts:
        return "", name
    cut = min(cuts, key=lambda i: max(i, len(name) - i))
    return name[:cut], name[cut:]


def _plain_table(summary: pd.DataFrame, columns: Sequence[str] | None) -> list[str]:
    """The lines of one plain-text table: a two-line header (long names split), a rule, a line per run."""
    names, rows = _cells(summary, columns)
    cells = [max((len(r[i]) for r in rows), default=0) for i in range(len(names))]
    header = [_header_lines(h, w) for h, w in zip(names, cells)]
    widths = [max(w, len(top), len(bottom)) for w, (top, bottom) in zip(cells, header)]
    numeric = [pd.api.types.is_numeric_dtype(summary[h]) and not pd.api.types.is_bool_dtype(summary[h])
               for h in names]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if n else c.ljust(w) for c, w, n in zip(cells, widths, numeric)).rstrip()

    tops = [top for top, _ in header]
    lines = [line(tops)] if any(tops) else []
    return lines + [line([bottom for _, bottom in header]), "  ".join("-" * w for w in widths)] + \
        [line(r) for r in rows]


def format_table(summary: pd.DataFrame, columns: Sequence[str] | None = None) -> str:
    """Plain-text tables for the terminal, one line per run, at most about 120 characters wide.

    Parameters
    ----------
    summary : pandas.DataFrame
        One row per run.
    columns : sequence of str, optional
        Columns shown, in one table. Default: with a ``command`` column, one table per kind of command
        present (:data:`COMMAND_TABLES`: step, sine and triangle, staircase and csv; each titled, with the
        columns that apply to it, ``pass`` only when a run of it has criteria); without one, the
        :data:`TABLE_COLUMNS` present (or all of them if none is).

    Returns
    -------
    str
        Per table: a header (a long column name split over two lines after an underscore), a rule, then
        one line per run; numbers with 4 significant digits, NaN as ``-`` (the metric does not apply to the
        command) except a step's settling time, shown as :data:`NOT_SETTLED` when the step never settled
        and :data:`UNSTABLE` when its loop is unstable; ``stable`` as ``yes``/``NO``, ``pass`` as
        ``pass``/``FAIL`` (``-``: no criteria); columns right-aligned except text columns.
    """
    if columns is not None or "command" not in summary.columns:
        return "\n".join(_plain_table(summary, columns))
    blocks = []
    for title, types, wanted in COMMAND_TABLES:
        rows = summary[summary["command"].isin(types)]
        if not len(rows):
            continue
        shown = [c for c in wanted if c in rows.columns and (c != "pass" or rows[c].notna().any())]
        blocks.append("\n".join([f"{title}:", *_plain_table(rows, shown)]))
    return "\n\n".join(blocks)


def markdown_table(summary: pd.DataFrame, columns: Sequence[str] | None = None) -> str:
    """:func:`format_table`'s cells as a GitHub-flavoured markdown table (``columns`` default: all)."""
    header, rows = _cells(summary, list(summary.columns) if columns is None else columns)
    align = ["---:" if pd.api.types.is_numeric_dtype(summary[h]) else ":---" for h in header]
    lines = [header, align] + rows
    return "\n".join("| " + " | ".join(cell.replace("|", "\\|") for cell in line) + " |" for line in lines)


#: What report.md defines, metric by metric (the unit is in the name).
METRICS = {
    "settling_time_s": "Step: time from the step to the last exit from the settling band (+-settling_band_pct of "
                       "the step); it counts only when the response then stays in the band for the verification "
                       "window (settling_verify_s: at least {verify_ms:g} ms, and 3 time constants of the loop's "
                       "slowest pole on the truth) before the record ends, else 'not settled' with the reason.",
    "rise_time_s": "Step: 10-90 % rise time.",
    "overshoot_pct": "Step: largest excursion beyond the final command, percent of the step.",
    "steady_state_error_um": "Step: mean error r - y over the verification window after the settling time.",
    "rms_error_um": "Periodic: RMS of r - y over the scored steady-state periods (staircase, csv: the active "
                    "window); rms_error_pct in percent of the command's range.",
    "max_error_um": "Largest |r - y| over the same window; max_error_pct in percent of the range.",
    "residual_hysteresis_pct": "Periodic: widest vertical opening of the r-y loop once its least-squares line is "
                               "removed (rising branch against falling branch at the same r), percent of the "
                               "command's range, per period, averaged over the scored periods: the hysteresis "
                               "left, apart from gain error and lag's tilt (a pure lag phi still opens the loop "
                               "by 100 |sin phi| %: read it beside phase_lag_deg).",
    "phase_lag_deg": "Periodic: phase of y behind r at the command frequency (single-bin DFT over the scored "
                     "periods), deg; positive = y lags: a delay tau gives 360 f tau.",
    "loop_area_um2": "Periodic: area enclosed by the command-displacement loop (r vs y), each lobe counted "
                     "positive, per period, averaged over the scored periods.",
    "voltage_loop_area_V_um": "Periodic: the same for the applied voltage V vs y: the paper's Figs 18-19.",
    "vhat_loop_area_V_um": "Periodic: the same for the linear compensator's command V_hat vs y: the plant as the "
                           "linear controller sees it (small when the cancellation works).",
    "peak_voltage_V": "Largest applied voltage; peak_command_voltage_V: largest command before the amplifier.",
    "rms_voltage_V": "RMS of the applied voltage.",
    "peak_slew_V_per_s": "Largest rate of change of the applied voltage over the whole run (a step's or a loop's "
                         "start-up transient included).",
    "steady_slew_V_per_s": "Periodic: largest rate of change of the applied voltage over the scored steady-state "
                           "periods (no start-up transient; a sine of amplitude A V at f Hz: 2 pi f A V/s).",
    "saturation_time_s": "Time the command spent outside the amplifier's range (clipped); saturation_fraction: "
                         "the same as a fraction of the run.",
    "duration_s": "Record length; duration_extended: the runner extended a step's record to verify settling.",
}

#: Columns shown per command type in report.md (those present).
_STEP_COLUMNS = ("controller", "stable", "max_pole_magnitude", "settling_time_s", "rise_time_s", "overshoot_pct", "steady_state_error_um",
                 "peak_voltage_V", "peak_slew_V_per_s", "saturation_time_s", "duration_s")
_PERIODIC_COLUMNS = ("controller", "stable", "max_pole_magnitude", "rms_error_um", "max_error_um",
                     "residual_hysteresis_pct", "phase_lag_deg", "loop_area_um2", "voltage_loop_area_V_um",
                     "vhat_loop_area_V_um", "peak_voltage_V", "peak_slew_V_per_s", "saturation_time_s")
_OTHER_COLUMNS = ("controller", "stable", "max_pole_magnitude", "rms_error_um", "max_error_um", "peak_voltage_V", "peak_slew_V_per_s",
                  "saturation_time_s")


def _scenario_section(rows: pd.DataFrame) -> list[str]:
    name = rows["scenario"].iloc[0]
    command = rows["command"].iloc[0] if "command" in rows else None
    columns = _STEP_COLUMNS if command == "step" else _PERIODIC_COLUMNS if command in ("sine", "triangle") \
        else _OTHER_COLUMNS if command is not None else [c for c in rows.columns if c not in ("scenario", "settling_note")]
    parts = [f"### {name}", "", markdown_table(rows, [c for c in columns if c in rows.columns]), ""]
    mismatch = [c for c in rows.columns if c.startswith("mismatch_")]
    if mismatch:
        first = rows.iloc[0]
        parts += ["Design-model mismatch: " + ", ".join(f"{c[len('mismatch_'):]} = {_cell(first[c])}"
                                                          for c in mismatch) + ".", ""]
    if "settling_note" in rows.columns:
        parts += [f"- {row['controller']}: " + ("" if _verdict("stable", row.get("stable")) == "NO" else "not settled: ")
                  + row["settling_note"] for _, row in rows.iterrows()
                  if isinstance(row["settling_note"], str) and row["settling_note"]]
        parts.append("")
    failed = [f"- {row['controller']}: fails its criteria: {row['failed_criteria']}" for _, row in rows.iterrows()
              if _verdict("pass", row.get("pass")) == "FAIL"]
    return parts + (failed + [""] if failed else [])


#: The key score of each command type in report.md's overview.
_KEY_SCORES = {"step": "settling_time_s", "sine": "rms_error_um", "triangle": "rms_error_um",
               "staircase": "rms_error_um", "csv": "rms_error_um"}


def overview_table(summary: pd.DataFrame) -> pd.DataFrame:
    """One row per run across scenarios and controllers: the verdicts and the key score of its command.

    Columns ``scenario``, ``controller``, ``command``, ``stable``, ``max_pole_magnitude``, the key score of each
    command type present (:data:`_KEY_SCORES`: ``settling_time_s`` for a step, ``rms_error_um`` otherwise; NaN
    in the rows of other commands), ``pass`` and ``failed_criteria`` (those present in ``summary``).
    """
    keys = list(dict.fromkeys(_KEY_SCORES[c] for c in summary.get("command", ()) if c in _KEY_SCORES))
    columns = ["scenario", "controller", "command", "stable", "max_pole_magnitude", *keys, "pass", "failed_criteria"]
    table = summary[[c for c in columns if c in summary.columns]].copy()
    for key in keys:  # a step's rms error is NaN anyway; a periodic run's settling time too
        table.loc[table["command"].map(_KEY_SCORES) != key, key] = math.nan
    return table


#: Where a design's loop is analysed (``DesignSet.report()``), and what report.md calls it.
LOOP_MODELS = {"design_model": "design model", "truth": "truth (all its modes)",
               "truth_delay_1": "truth, 1 sample of delay", "identified": "identified model (not the FMU)",
               "identified_delay_1": "identified model, 1 sample of delay"}
#: The label of a loop measured on a user FMU's own response (``measured_on``, testbench.measuredloop).
_MEASURED_LABELS = {"truth": "the FMU itself (its measured response)",
                    "truth_delay_1": "the FMU itself (its measured response), 1 sample of delay"}
_MARGIN_KEYS = ("gain_crossovers_hz", "phase_margin_deg", "phase_margin_min_at_hz", "gain_margin_db",
                "phase_crossover_hz", "closed_loop_stable", "max_pole_magnitude", "input_disturbance_peak_um_per_V")


def is_design_report(design: object) -> bool:
    """Whether ``design`` has the shape :func:`margins_table` reads (a design report read back from an earlier
    manifest is untrusted input): a dict whose kinds' entries are dicts of dicts per loop model."""
    names = [kind.report_name for kind in kinds.kinds() if kind.report_name is not None]
    return isinstance(design, dict) and all(
        isinstance(design[name], dict) and all(isinstance(design[name][m], dict) for m in LOOP_MODELS
                                               if m in design[name])
        for name in names if name in design)


def margins_table(designs: Sequence[Mapping]) -> pd.DataFrame:
    """One row per design x controller x loop model: the margins of ``DesignSet.report()`` dicts (the entries
    of the registered kinds, ``ControllerKind.report_name``)."""
    names = [kind.report_name for kind in kinds.kinds() if kind.report_name is not None]
    rows = [{"design": i, "controller": name,
             "loop on": _MEASURED_LABELS[model] if d[name][model].get("measured_on") else label,
             **{k: _margin_cell(k, d[name][model].get(k)) for k in _MARGIN_KEYS}}
            for i, d in enumerate(designs, 1) for name in names if name in d
            for model, label in LOOP_MODELS.items() if model in d[name]]
    return pd.DataFrame(rows)


def _margin_cell(key: str, value):
    """A margins-table cell: every gain crossover as one text (a loop may cross 0 dB several times: below
    the first mode, at the design crossover, on a resonance lobe), a pole magnitude with the digits that
    tell it from 1."""
    if key == "gain_crossovers_hz" and isinstance(value, (list, tuple)):
        return ", ".join(f"{f:.4g}" for f in value) if value else "none"
    if key == "max_pole_magnitude" and _finite(value):
        return pole_text(value)
    return value


def write_report_md(summary: pd.DataFrame, plots: Mapping[str, str | Path], out_dir: str | Path,
                    title: str = "piezobench report", notes: Sequence[str] = (),
                    designs: Sequence[Mapping] = (), claims: Sequence[str] = ()) -> Path:
    """Write ``out_dir/report.md``: an overview of every run, the claims, a score table per scenario, the
    metrics' definitions and the plots.

    Parameters
    ----------
    summary : pandas.DataFrame
        One row per run (columns ``scenario``, ``controller``, ``command`` and the scores).
    plots : mapping of str to path
        Caption -> image file; embedded with paths relative to ``out_dir``.
    out_dir : str or pathlib.Path
        Output folder (created if missing).
    title : str, optional
        Report title.
    notes : sequence of str, optional
        Remarks listed under "Notes" after the figures (e.g. plots that were not drawn, and why).
    designs : sequence of dict, optional
        The designs' reports (``DesignSet.report()``): their margins are tabled under "Designs", on the
        design model, on the truth and on the truth with one sample of computation delay.
    claims : sequence of str, optional
        Markdown lines placed after the overview (the paper's claims judged: :func:`~.claims.claims_section`).

    Returns
    -------
    pathlib.Path
        The markdown file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"# {title}", "", "## Overview", "",
             "Every run: `stable` is the loop's verdict on the truth plant (bounded, and every pole of the sampled "
             "loop with the scenario's computation delay inside the unit circle, `max_pole_magnitude` < 1; for "
             "the open loop the plant's own poles), the key score of its command, and `pass` against the "
             "scenario's `[criteria]` ('-': the scenario has none).", "",
             markdown_table(overview_table(summary)), ""]
    parts += list(claims)
    parts += ["## Scores", "",
              "One table per scenario; units are in the column names (`_um` micrometres, `_s` seconds, `_V` volts, "
              "`_pct` percent, `_V_um` volt-micrometres); '-' where a metric does not apply.", ""]
    for _, rows in summary.groupby("scenario", sort=False):
        parts += _scenario_section(rows)
    margins = margins_table(designs)
    if len(margins):
        parts += ["## Designs", "", "Margins of the built-in feedback designs, judged on the design model they were "
                  "designed on, on the truth plant's linear model (all its modes) and on the truth with one sample "
                  "of computation delay (dense frequency grid, cross-checked by scaling the gain until a closed-loop "
                  "pole reaches |z| = 1). Every gain crossover is listed; the phase margin is the least over them, "
                  "at phase_margin_min_at_hz. For a user FMU the truth's rows are measured on the FMU itself: its "
                  "frequency response (up to Nyquist, through the design's canceller for the cancelling kinds) "
                  "times the controller, over the measured band; stability is not judged from a response ('-'), "
                  "it is judged on the identified model, whose own rows say 'identified model'.", "",
                  markdown_table(margins), ""]
    parts += robustness_section(designs)
    parts += ["## Metrics", ""]
    parts += [f"- `{key}`: {text.format(verify_ms=1e3 * SETTLING_VERIFY_S)}" for key, text in METRICS.items()]
    parts.append("")
    if plots:
        parts += ["## Figures", ""]
    for caption, image in plots.items():
        rel = Path(os.path.relpath(Path(image).resolve(), out.resolve())).as_posix()
        parts += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    if notes:
        parts += ["## Notes", "", *(f"- {note}" for note in notes), ""]
    return write_text_atomic(out / "report.md", "\n".join(parts))
