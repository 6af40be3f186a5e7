"""A sweep's report (:func:`piezobench.testbench.sweep.run_sweep` writes it): ``report.md`` with the yield
and its Wilson interval per controller, score percentiles, the influence of each varied parameter on the
primary score, the robustness analysis of the nominal design, and the ECDF and influence figures.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd

from piezobench.atomic import save_figure_atomic, write_text_atomic
from piezobench.testbench.designcache import CompiledDesign
from piezobench.testbench.scoring import SCORE_KEYS
from piezobench.testbench.sweepfile import SweepConfig

__all__ = ["influence", "wilson_interval", "write_report", "yields"]

def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default); ``(nan, nan)`` for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _primary_score(sweep: SweepConfig) -> str:
    """The score the influence analysis ranks: the first bounded one, else the command's main one."""
    for f in dataclasses.fields(sweep.criteria):
        if f.name.startswith("max_") and getattr(sweep.criteria, f.name) is not None:
            return f.name[4:]
    return "settling_time_s" if sweep.scenario.command.type == "step" else "rms_error_pct"


def influence(table: pd.DataFrame, sweep: SweepConfig, score: str) -> pd.DataFrame:
    """|Spearman rank correlation| of each varying parameter with ``score``, per controller.

    A NaN score (e.g. never settled) ranks as the worst (+inf). Constant parameters are left out.
    """
    varying = [c for c in sweep.columns if table[c].nunique() > 1]
    out = {}
    for name, df in table.groupby("controller", sort=False):
        s = df[score].astype(float).fillna(math.inf).rank()
        out[name] = {c: abs(df[c].astype(float).rank().corr(s)) if s.nunique() > 1 else math.nan for c in varying}
    return pd.DataFrame(out)


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _plot_ecdf(table: pd.DataFrame, sweep: SweepConfig, score: str, bound: float | None, path: Path) -> bool:
    """ECDF of a score per controller (NaN runs never reach it: the curve ends below 1); False if no data."""
    if not np.isfinite(table[score].astype(float)).any():
        return False
    fig = _figure((6.4, 4.0))
    ax = fig.add_subplot()
    for name in sweep.controllers:
        values = table.loc[table["controller"] == name, score].astype(float).to_numpy()
        finite = np.sort(values[np.isfinite(values)])
        if finite.size:
            ax.step(finite, np.arange(1, finite.size + 1) / values.size, where="post", label=name)
    if bound is not None:
        ax.axvline(bound, color="k", ls="--", lw=0.8, label=f"criterion {bound:g}")
    ax.set_xlabel(score)
    ax.set_ylabel("fraction of samples")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"{sweep.name}: ECDF of {score}", usetex=False)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    return True


def _plot_influence(table: pd.DataFrame, sweep: SweepConfig, score: str, infl: pd.DataFrame, path: Path) -> bool:
    """Score vs each controller's most influential parameter; non-finite scores drawn at the top."""
    if infl.empty or infl.isna().all().all():
        return False
    fig = _figure((4.2 * len(sweep.controllers), 3.8))
    for i, name in enumerate(sweep.controllers):
        ax = fig.add_subplot(1, len(sweep.controllers), i + 1)
        column = infl[name].idxmax() if infl[name].notna().any() else None
        df = table[table["controller"] == name]
        if column is None:
            ax.set_title(f"{name}: no influence", usetex=False)
            continue
        y = df[score].astype(float).to_numpy()
        finite = np.isfinite(y)
        top = np.nanmax(y[finite]) if finite.any() else 1.0
        ax.scatter(df[column][finite], y[finite], s=10, c=np.where(df["passed"][finite], "tab:green", "tab:red"))
        ax.scatter(df[column][~finite], np.full((~finite).sum(), top * 1.1), s=14, marker="^", c="tab:red")
        ax.set_xlabel(column)
        ax.set_ylabel(score)
        ax.grid(alpha=0.3)
        ax.set_title(f"{name}: |rho| = {infl.loc[column, name]:.2f}", usetex=False)
    fig.suptitle(f"{sweep.name}: {score} vs the most influential parameter (red: failed; triangles: no value)",
                 fontsize=9, usetex=False)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    return True


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def yields(table: pd.DataFrame, controllers) -> pd.DataFrame:
    """Per controller (in the order given): runs, passed, yield, its 95 % Wilson interval, unstable runs."""
    rows = []
    for name in controllers:
        df = table[table["controller"] == name]
        n, k = len(df), int(df["passed"].sum())
        low, high = wilson_interval(k, n)
        rows.append({"controller": name, "runs": n, "passed": k, "yield": k / n if n else math.nan,
                     "ci_low": low, "ci_high": high, "unstable": int((~df["stable"]).sum())})
    return pd.DataFrame(rows)


def write_report(table: pd.DataFrame, sweep: SweepConfig, design: CompiledDesign, out: Path,
                 robustness: dict | None = None) -> Path:
    """``out/report.md``: yield per controller (Wilson 95 % interval), score percentiles, influence, plots, and
    ``robustness`` (:func:`piezobench.testbench.robust.design_robustness` of the nominal designs), if given."""
    criteria = [f"{f.name[4:]} <= {getattr(sweep.criteria, f.name):g}" for f in dataclasses.fields(sweep.criteria)
                if f.name.startswith("max_") and getattr(sweep.criteria, f.name) is not None]
    if sweep.criteria.stable:
        criteria.insert(0, "stable")
    y = yields(table, sweep.controllers)
    lines = [f"# Sweep {sweep.name}", "", *([sweep.description, ""] if sweep.description else []),
             f"Base scenario `{sweep.scenario.name}`, {sweep.samples} samples ({sweep.method}, seed {sweep.seed}), "
             f"controllers designed {'per sample' if sweep.redesign else 'once on the nominal design model'} "
             f"(design {design.key}).", "", f"Pass criteria: {', '.join(criteria) or 'none'}.", "",
             "## Yield", ""]
    lines += _md_table(["controller", "runs", "passed", "yield", "95 % CI (Wilson)", "unstable"],
                       [[r.controller, str(r.runs), str(r.passed), f"{100 * r['yield']:.1f} %",
                         f"{100 * r.ci_low:.1f}-{100 * r.ci_high:.1f} %", str(r.unstable)] for _, r in y.iterrows()])
    lines += ["", "## Score percentiles", "", "5th / 50th / 95th percentile over the runs with a value "
              "(`n/a`: runs without one, e.g. a settling never verified).", ""]
    scores = [k for k in SCORE_KEYS if np.isfinite(table[k].astype(float)).any()]
    rows = []
    for k in scores:
        for name in sweep.controllers:
            v = table.loc[table["controller"] == name, k].astype(float)
            f = v[np.isfinite(v)]
            p = np.percentile(f, [5, 50, 95]) if len(f) else [math.nan] * 3
            rows.append([k, name, *(f"{x:.4g}" for x in p), str(int(len(v) - len(f)))])
    lines += _md_table(["score", "controller", "p5", "p50", "p95", "n/a"], rows)
    score = _primary_score(sweep)
    infl = influence(table, sweep, score)
    if not infl.empty:
        lines += ["", f"## Influence on {score}", "", "|Spearman rank correlation| of each varying parameter with "
                  f"{score} (no value ranks worst).", ""]
        lines += _md_table(["parameter", *infl.columns],
                           [[c, *(f"{v:.2f}" for v in infl.loc[c])] for c in infl.index])
    figures = []
    bounds = {f.name[4:]: getattr(sweep.criteria, f.name) for f in dataclasses.fields(sweep.criteria)
              if f.name.startswith("max_")}
    for key in ("settling_time_s", "loop_area_um2"):
        if _plot_ecdf(table, sweep, key, bounds.get(key), out / f"ecdf_{key}.png"):
            figures.append(f"![ECDF of {key}](ecdf_{key}.png)")
        else:
            figures.append(f"No {key} in this sweep (a {sweep.scenario.command.type} command).")
    if _plot_influence(table, sweep, score, infl, out / "influence.png"):
        figures.append("![score vs the most influential parameter](influence.png)")
    if robustness:
        from piezobench.testbench.robust import summary_lines
        lines += ["", "## Robustness of the nominal designs over the sweep's ranges", "",
                  "Robust-stability margin k (k = 1: the sweep's ranges; lower bound certified by a mu upper bound, "
                  "upper bound by the destabilising plant a worst-case search found), each parameter's own margin, "
                  "worst sensitivity peak and delay margin (docs/design_notes.md, \"Robustness analysis\").", ""]
        lines += [x for name, result in robustness.items() for x in summary_lines(name, result)]
    lines += ["", "## Figures", "", *[x for f in figures for x in (f, "")]]
    return write_text_atomic(out / "report.md", "\n".join(lines))
