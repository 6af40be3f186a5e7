"""Tests of testbench.report and piezobench.atomic: files, PNGs, the markdown report, atomic writes."""

from __future__ import annotations

import math
import os
import stat

import numpy as np
import pandas as pd
import pytest

from piezobench.atomic import save_figure_atomic, write_bytes_atomic, write_csv_atomic, write_text_atomic
from piezobench.testbench.report import (
    format_table,
    markdown_table,
    plot_loops,
    plot_robustness,
    plot_step,
    plot_tracking,
    write_report_md,
    write_summary,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CONTROLLERS = ("hinf_cancel", "pi_double_lead", "open_loop")


def fake_run(lag: float) -> pd.DataFrame:
    t = np.arange(2001) / 20000.0
    r = 50.0 * (1 - np.cos(2 * np.pi * 10 * t))
    y = 50.0 * (1 - np.cos(2 * np.pi * 10 * t - lag))
    V = y / 14.3
    return pd.DataFrame({"t_s": t, "r_um": r, "y_um": y, "y_meas_um": y, "V_cmd_V": V, "V_V": V, "V_eff_V": V})


@pytest.fixture
def runs() -> dict[str, pd.DataFrame]:
    return {name: fake_run(lag) for name, lag in zip(CONTROLLERS, (0.01, 0.1, 0.3))}


@pytest.fixture
def summary() -> pd.DataFrame:
    return pd.DataFrame({
        "scenario": ["sine_10hz"] * 3,
        "controller": list(CONTROLLERS),
        "rms_error_um": [0.5, 3.25, 12.0],
        "settling_time_s": [math.nan] * 3,
        "loop_area_um2": [1.0, 20.0, 300.0],
    })


def is_png(path) -> bool:
    return path.read_bytes()[:8] == PNG_MAGIC


def test_plots_are_pngs(tmp_path, runs):
    freq = np.logspace(0, 4, 200)
    s = np.abs(1j * freq / (1j * freq + 100))
    paths = [
        plot_step(runs, tmp_path / "step.png"),
        plot_tracking(runs, tmp_path / "tracking.png", window=(0.0, 0.1)),
        plot_loops(runs, tmp_path / "loops.png", window=(0.0, 0.1)),
        plot_robustness(freq, {"|S|": s, "1/|We|": 2 * s, "|KS|": 0.5 * s, "1/|Wu|": np.ones_like(freq)},
                        tmp_path / "robust.png"),
    ]
    for path in paths:
        assert path.exists() and is_png(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loops.png", "robust.png", "step.png", "tracking.png"]


def test_summary_csv_round_trips(tmp_path, summary):
    path = write_summary(summary, tmp_path / "out")
    assert path == tmp_path / "out" / "summary.csv"
    back = pd.read_csv(path)
    assert list(back.columns) == list(summary.columns)
    np.testing.assert_allclose(back["rms_error_um"], summary["rms_error_um"])


def test_format_table_has_one_row_per_run(summary):
    # a name wider than its cells is split after an underscore over the two header lines
    lines = format_table(summary).splitlines()
    assert len(lines) == 3 + len(summary)
    assert lines[0].split() == ["settling_", "rms_", "loop_"]
    assert lines[1].split() == ["scenario", "controller", "time_s", "error_um", "area_um2"]
    assert set(lines[2]) <= {"-", " "}
    for line, name in zip(lines[3:], CONTROLLERS):
        assert name in line and line.split()[2] == "-"
    assert "3.25" in lines[4]
    assert format_table(summary, columns=["controller"]).splitlines()[2] == "hinf_cancel"


def verdict_summary() -> pd.DataFrame:
    """Runs of each kind of command, one unstable, the step's scenario with criteria (one run failing)."""
    nan = math.nan
    return pd.DataFrame({
        "scenario": ["a_step_scenario_name", "a_step_scenario_name", "sine", "stairs"],
        "controller": ["hinf_cancel", "my_custom_controller", "pi_double_lead", "open_loop"],
        "command": ["step", "step", "sine", "staircase"], "frequency_hz": [nan, nan, 10.0, nan],
        "stable": [True, False, True, True], "max_pole_magnitude": [0.99996, 1.0302, 0.9, 0.5],
        "pass": [True, False, None, None], "failed_criteria": ["", "stable: max |pole| = 1.03", "", ""],
        "settling_time_s": [0.02712345, nan, nan, nan], "overshoot_pct": [1.5, 1046.1, nan, nan],
        "steady_state_error_um": [0.01, nan, nan, nan], "rms_error_um": [nan, nan, 3.123456, 0.5],
        "max_error_um": [nan, nan, 9.87654, 1.5], "loop_area_um2": [nan, nan, 2185.35, nan],
        "voltage_loop_area_V_um": [nan, nan, 3.4025, nan], "vhat_loop_area_V_um": [nan, nan, 2.5888, nan],
        "peak_voltage_V": [10.2047, 37.78, 7.65777, 1.0], "peak_slew_V_per_s": [1369.666, 1.01e5, 675.5, 1.0],
        "settling_note": ["", "unstable loop (max |pole| = 1.03 on the truth)", "", ""],
    })


def test_format_table_prints_one_table_per_command_type_with_its_verdicts():
    text = format_table(verdict_summary())
    blocks = text.split("\n\n")
    assert [b.splitlines()[0] for b in blocks] == ["step:", "sine, triangle:", "staircase, csv:"]
    step, sine, stairs = (b.splitlines() for b in blocks)
    header = " ".join(step[1:3]).split()
    assert {"stable", "pass", "time_s", "pct", "error_um"} <= set(header)
    assert "stable" in " ".join(sine[1:3]).split() and "pass" not in " ".join(sine[1:3])  # no criteria there
    assert "yes" in step[4] and "pass" in step[4] and "0.02712" in step[4]
    assert "NO" in step[5] and "unstable" in step[5] and "FAIL" in step[5]  # the unstable run's settling says so
    assert "2185" in sine[4] and "3.402" in sine[4] and "settling" not in " ".join(sine)
    assert "0.5" in stairs[4] and "loop_" not in " ".join(stairs)
    # readable in a terminal: the longest line of these (long names included) stays within 120 characters
    assert max(len(line) for line in text.splitlines()) <= 120


def test_report_md_opens_with_one_table_of_every_run_and_lists_failures(tmp_path):
    summary = verdict_summary()
    text = write_report_md(summary, {}, tmp_path).read_text()
    overview = text[text.index("## Overview"):text.index("## Scores")]
    rows = [line for line in overview.splitlines() if line.startswith("| ")]
    assert rows[0] == ("| scenario | controller | command | stable | max_pole_magnitude | settling_time_s | "
                       "rms_error_um | pass | failed_criteria |")
    assert len(rows) == 2 + len(summary)
    # 0.99996 is shown with the digits that tell it from 1; the unstable run's settling time says why it is missing
    assert "| a_step_scenario_name | hinf_cancel | step | yes | 0.99996 | 0.02712 | - | pass | - |" in rows
    assert "| a_step_scenario_name | my_custom_controller | step | NO | 1.03 | unstable | - | FAIL | stable: max " \
           "\\|pole\\| = 1.03 |" in rows
    assert "| sine | pi_double_lead | sine | yes | 0.9 | - | 3.123 | - | - |" in rows
    assert "- my_custom_controller: unstable loop (max |pole| = 1.03 on the truth)" in text
    assert "- my_custom_controller: fails its criteria: stable: max |pole| = 1.03" in text
    assert "not settled: unstable" not in text


def test_report_md_embeds_every_plot_and_the_table(tmp_path, runs, summary):
    out, figs = tmp_path / "report", tmp_path / "figs"
    out.mkdir()
    figs.mkdir()
    plots = {"Step responses": plot_step(runs, out / "step.png"), "Loops": plot_loops(runs, figs / "loops.png")}
    path = write_report_md(summary, plots, out)
    text = path.read_text()
    assert path == out / "report.md"
    assert "![Step responses](step.png)" in text
    assert "![Loops](../figs/loops.png)" in text
    scores = text[text.index("## Scores"):]
    table = [line for line in scores.splitlines() if line.startswith("|")]
    assert len(table) == 2 + len(summary)  # one scenario: one table, header + alignment + a row per run
    assert "### sine_10hz" in text and table[0].startswith("| controller |")
    assert markdown_table(summary, ["controller", "rms_error_um", "settling_time_s", "loop_area_um2"]) in text
    assert "## Metrics" in text and "- `loop_area_um2`: " in text  # every metric defined


# ------------------------------------------------------------------ atomic writes


class FailingFigure:
    """Writes part of an image, then fails (a crash mid-write)."""

    def savefig(self, handle, **kwargs):
        handle.write(PNG_MAGIC + b"partial")
        raise RuntimeError("disk on fire")


class FailingFrame:
    def to_csv(self, handle, **kwargs):
        handle.write("a,b\n1,")
        raise OSError("no space left")


def test_failure_mid_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "fig.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_figure_atomic(FailingFigure(), target)
    assert target.read_bytes() == b"old"
    with pytest.raises(OSError, match="no space"):
        write_csv_atomic(FailingFrame(), target)
    assert target.read_bytes() == b"old"
    with pytest.raises(UnicodeEncodeError):
        write_text_atomic(target, "ok \udcff", encoding="ascii")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_atomic_writers_replace_the_file(tmp_path):
    target = tmp_path / "data.txt"
    write_text_atomic(target, "one\n")
    write_text_atomic(target, "two\n")
    assert target.read_text() == "two\n"
    write_bytes_atomic(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    write_csv_atomic(pd.DataFrame({"a": [1, 2]}), tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_text() == "a\n1\n2\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.txt", "t.csv"]


def test_atomic_files_get_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        path = write_bytes_atomic(tmp_path / "x.bin", b"x")
    finally:
        os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_unsettled_step_is_not_shown_as_not_applicable():
    import math
    from piezobench.testbench.report import NOT_SETTLED, format_table
    summary = pd.DataFrame({"scenario": ["s", "s", "p"], "controller": ["a", "b", "a"],
                            "command": ["step", "step", "sine"],
                            "settling_time_s": [0.02, math.nan, math.nan]})
    step, sine = (block.split("\n---")[1].splitlines()[1:] for block in format_table(summary).split("\n\n"))
    assert "0.02" in step[0] and NOT_SETTLED in step[1]
    assert len(sine) == 1 and NOT_SETTLED not in sine[0]  # a sine's table has no settling time


# ------------------------------------------------------------------ matplotlib hygiene and the loop panels


def test_import_keeps_the_users_backend_and_pyplot_unused(tmp_path):
    # a fresh interpreter whose user chose the SVG backend: importing the report and drawing must not
    # switch it, nor leave figures in pyplot's registry (python-control imports pyplot itself)
    import subprocess
    import sys
    code = ("import sys, matplotlib, numpy as np\n"
            "import piezobench.testbench.report as report\n"
            "assert matplotlib.get_backend().lower() == 'svg', matplotlib.get_backend()\n"
            f"report.plot_robustness(np.logspace(0, 3, 20), {{'|S|': np.ones(20)}}, {str(tmp_path / 'r.png')!r})\n"
            "assert matplotlib.get_backend().lower() == 'svg', matplotlib.get_backend()\n"
            "import matplotlib.pyplot as plt\n"
            "assert plt.get_fignums() == []\n")
    env = {**os.environ, "MPLBACKEND": "svg"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_user_text_is_plain_text(tmp_path, runs):
    # unbalanced mathtext would make matplotlib raise at draw time; it must be drawn as written
    bad = r"$\frac{1$ (50 %)"
    labelled = {bad: runs["hinf_cancel"], "a $b$": runs["open_loop"]}
    freq = np.logspace(0, 4, 50)
    for path in (plot_step(labelled, tmp_path / "s.png", title=bad),
                 plot_tracking(labelled, tmp_path / "t.png", title=bad),
                 plot_loops(labelled, tmp_path / "l.png", title=bad),
                 plot_robustness(freq, {bad: np.ones_like(freq)}, tmp_path / "r.png", title=bad)):
        assert is_png(path)


def test_linear_residual_leaves_the_hysteresis():
    # y = 1 + 14 V + 0.5 sin(theta) with V = 3 + 2 cos(theta) over whole periods: sin is orthogonal to 1
    # and cos on a uniform grid of whole periods, so the least-squares line is 1 + 14 V exactly and the
    # residual is the 0.5 sin(theta) loop (to rounding of values ~100)
    from piezobench.testbench.report import linear_residual
    theta = np.arange(2000) * 2 * np.pi / 1000
    V = 3 + 2 * np.cos(theta)
    y = 1 + 14 * V + 0.5 * np.sin(theta)
    np.testing.assert_allclose(linear_residual(V, y), 0.5 * np.sin(theta), rtol=0, atol=1e-12)


def test_report_lists_why_steps_did_not_settle(tmp_path):
    summary = pd.DataFrame({"scenario": ["s", "s"], "controller": ["a", "b"], "command": ["step", "step"],
                            "settling_time_s": [0.02, math.nan],
                            "settling_note": ["", "left the 2 % band 0.1 ms before the end of the record"]})
    text = write_report_md(summary, {}, tmp_path).read_text()
    assert "- b: not settled: left the 2 % band 0.1 ms before the end of the record" in text
    assert "- a: not settled" not in text
    header = next(line for line in text.splitlines() if line.startswith("| controller"))
    assert "settling_note" not in header


def test_report_tables_the_margins_on_the_truth(tmp_path):
    # every gain crossover is listed (a PI + double-lead loop crosses 0 dB below its first mode, at the design
    # crossover and on the mode-2 lobe), and a pole magnitude keeps the digits that tell it from 1
    loop = {"gain_crossovers_hz": [7.412, 165.1, 958.3], "phase_margin_deg": 88.0, "phase_margin_min_at_hz": 958.3,
            "gain_margin_db": 22.0, "phase_crossover_hz": 986.0, "closed_loop_stable": True,
            "max_pole_magnitude": 0.999, "input_disturbance_peak_um_per_V": 443.0}
    design = {"hinf": {"design_model": loop, "truth": {**loop, "gain_margin_db": 21.0},
                       "truth_delay_1": {**loop, "phase_margin_deg": 87.0, "closed_loop_stable": False,
                                         "max_pole_magnitude": 1.000148}}}
    summary = pd.DataFrame({"scenario": ["s"], "controller": ["hinf_cancel"], "command": ["step"],
                            "settling_time_s": [0.03]})
    text = write_report_md(summary, {}, tmp_path, designs=[design]).read_text()
    assert "## Designs" in text
    assert "| 1 | hinf | truth (all its modes) | 7.412, 165.1, 958.3 | 88 | 958.3 | 21 | 986 |" in text
    assert "| 1 | hinf | truth, 1 sample of delay | 7.412, 165.1, 958.3 | 87 | 958.3 | 22 | 986 |" in text
    assert "| 1.0001 |" in text


def test_readme_shows_the_printed_tables_of_the_committed_paper_summary():
    # README.md's score tables are what `piezobench run` prints for the paper suite: format_table of the
    # committed summary (tests/data/paper_summary.csv, which every paper run is compared with), all columns
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    printed = format_table(pd.read_csv(root / "tests" / "data" / "paper_summary.csv"))
    start = readme.index("```\nstep:\n") + len("```\n")
    assert readme[start:readme.index("```", start)] == printed + "\n"
    assert max(len(line) for line in printed.splitlines()) <= 120


def test_the_paper_claims_are_judged_on_the_shipped_scenario_files_only():
    # the committed paper-suite summary, run from the shipped files: its claims section is there; the same
    # rows from files of the same names but other contents (a user's own step_100um) get none
    import hashlib
    from pathlib import Path

    from piezobench.testbench.catalog import shipped
    from piezobench.testbench.claims import claims_section
    summary = pd.read_csv(Path(__file__).parent / "data" / "paper_summary.csv")
    files = {e.name: e.path for e in shipped().scenarios() if e.suite == "paper"}
    digests = {name: hashlib.sha256(path.read_bytes()).hexdigest() for name, path in files.items()}
    assert claims_section(summary, digests)[0] == "## The paper's claims"
    assert claims_section(summary, {**digests, "step_100um": "0" * 64}) == []
