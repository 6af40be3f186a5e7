"""Tests of testbench.cli: the commands' JSON contracts and their one-line errors (exit 2)."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from piezobench.testbench.cli import main

PAPER_STEP = Path(__file__).resolve().parent.parent / "scenarios" / "paper" / "step_100um.toml"


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_plant_json(capsys):
    code, out, _ = run_cli(capsys, "plant", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["n_elements"] == 16 and d["ep_reading"] == "short_circuit"
    assert len(d["natural_frequencies_hz"]) >= 4
    # analytic Euler-Bernoulli f1 = 150.1 Hz and the moment-balance gain 3.69 um/V (docs/model_notes.md#fe-checks)
    assert d["natural_frequencies_hz"][0] == pytest.approx(150.1, rel=1e-3)
    assert d["static_gain_um_per_V"] == pytest.approx(3.69, rel=2e-3)


def test_identify_json(capsys):
    code, out, _ = run_cli(capsys, "identify", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["max_grid_error_um"] < 0.01
    assert 0.0 <= d["polarization_share_at_top"] <= 1.0
    assert len(d["negative_density_cells"]) == 3
    assert d["holdout_max_error_pct"] > d["holdout_rms_error_pct"] > 0


def test_design_json_contract(capsys):
    code, out, _ = run_cli(capsys, "design", "--json")
    assert code == 0
    d = json.loads(out)  # strict JSON: no Infinity / NaN tokens
    for key in ("gamma", "gamma_recomputed", "order_full", "order_reduced", "robust_stability_norm",
                "robust_performance_norm", "closed_loop_stable", "crossover_hz", "phase_margin_deg",
                "gain_margin_db"):
        assert key in d["hinf"]
    for key in ("crossover_hz", "phase_margin_deg", "gain_margin_db", "closed_loop_stable"):
        assert key in d["pi_double_lead"]
    assert d["hinf"]["order_reduced"] == 7
    assert d["hinf"]["closed_loop_stable"] and d["pi_double_lead"]["closed_loop_stable"]
    assert abs(d["hinf"]["gamma_recomputed"] / d["hinf"]["gamma"] - 1) < 0.01


@pytest.mark.parametrize("argv, words", [
    (["identify", "--gain-reading", "nominal"], "invalid choice"),
    (["plant", "--elements", "0"], "--elements"),
    (["plant", "--bimorph", "/no/such/file.toml"], "No such file"),
    (["design", "--eps-u", "0"], "--eps-u: found 0, expected a value in (0, 1]"),
    (["design", "--eps-e", "0"], "--eps-e: found 0, expected a value in (0, 0.5]"),
    (["design", "--order", "100"], "--order: found 100, expected a value in [1, 64]"),
    (["design", "--design-modes", "5"], "--design-modes: found 5, expected at most plant.modes = 4"),
    (["run", "--jobs", "0"], "--jobs"),
    (["run", "--jobs", "99999999999999999999"], "argument --jobs: found 99999999999999999999, expected a value in"),
    (["sweep", "x.toml", "--workers", "1025"], "argument --workers: found 1025, expected a value in [1, 1024]"),
    (["plant", "--modes", "0"], "argument --modes: found 0, expected a value in [1, 32]"),
    (["plant", "--modes", "50"], "argument --modes: found 50, expected a value in [1, 32]"),
    (["identify-fmu", "x.fmu", "--modes", "0"], "argument --modes: found 0, expected a value in [1, 32]"),
    (["plant", "--elements", "100000"], "argument --elements: found 100000, expected a value in [3, 128]"),
    (["plant", "--elements", "3", "--modes", "8"], "--modes: found 8, expected at most the 6 bending modes"),
    (["design", "--damping", "nan"], "argument --damping: found nan, expected a value in (0, 10]"),
    (["sweep", "x.toml", "--samples", "x"], "argument --samples: found 'x', expected an integer"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, words):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and words in err
    assert "Traceback" not in err


def test_every_numeric_option_has_a_bound():
    """Every option that takes a number, of every subcommand, refuses values outside a documented range."""
    from piezobench.testbench.cli import _parser
    from piezobench.testbench.tomlschema import Bounded
    subparsers = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    numeric = 0
    for name, sp in subparsers.choices.items():
        for action in sp._actions:
            assert action.type not in (int, float), f"{name} {action.option_strings}: unbounded number"
            if isinstance(action.type, Bounded):
                numeric += 1
                assert action.type.meta["low"] is not None and action.type.meta["high"] is not None
    assert numeric >= 15


def test_malformed_scenario_names_file_and_key(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[command]\ntype = "sine"\namplitude = 100.0\nfrequency_hz = 10.0\n')
    code, _, err = run_cli(capsys, "run", str(bad), "--out", str(tmp_path / "out"))
    assert code == 2
    assert "bad.toml" in err and "amplitude_um" in err
    assert not (tmp_path / "out" / "summary.csv").exists()  # nothing ran, nothing written


def test_bad_data_file_names_file_and_key(capsys, tmp_path):
    from piezobench.models.tables import BIMORPH_FILE
    text = BIMORPH_FILE.read_text().replace("thickness_m = 0.24e-3", "thickness_m = -0.24e-3")
    bad = tmp_path / "bimorph.toml"
    bad.write_text(text)
    code, _, err = run_cli(capsys, "plant", "--bimorph", str(bad))
    assert code == 2 and "bimorph.toml" in err and "thickness_m" in err


def test_export_fmu_writes_a_loadable_fmu(capsys, tmp_path):
    from fmpy import read_model_description
    path = tmp_path / "Plant.fmu"
    code, out, _ = run_cli(capsys, "export-fmu", "-o", str(path), "--modes", "2")
    assert code == 0 and path.is_file()
    md = read_model_description(str(path))
    assert md.coSimulation.modelIdentifier == "BimorphPlant"
    assert {v.name for v in md.modelVariables} >= {"V", "tip_displacement", "V_eff", "hysteresis"}


@pytest.mark.parametrize("argv", [["export-fmu"], ["export-controller", "hinf_cancel"],
                                  ["export-ssp", str(PAPER_STEP)]])
def test_exporters_refuse_a_missing_output_folder(capsys, tmp_path, argv):
    """Every exporter's -o in a missing folder exits 2 in one line (nothing created) unless --parents."""
    target = tmp_path / "no" / "such" / "x.fmu"
    code, _, err = run_cli(capsys, *argv, "-o", str(target))
    assert code == 2 and err.count("\n") == 1 and "-o:" in err and "--parents" in err
    assert not (tmp_path / "no").exists()
    code, _, err = run_cli(capsys, *argv, "-o", str(tmp_path / "missing") + "/")
    assert code == 2 and "does not exist" in err


def test_export_fmu_parents_creates_the_folders(capsys, tmp_path):
    target = tmp_path / "a" / "b" / "Plant.fmu"
    code, _, _ = run_cli(capsys, "export-fmu", "--modes", "2", "--parents", "-o", str(target))
    assert code == 0 and target.is_file()


def test_console_script_entry_point():
    # the installed command and `python -m piezobench.testbench.cli` are the same program
    r = subprocess.run([sys.executable, "-m", "piezobench.testbench.cli", "identify", "--gain-reading", "x"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error:")


def test_design_is_served_from_the_design_cache(capsys, monkeypatch):
    """A second ``design`` call (and a run's designs) read the disk cache: nothing is designed again."""
    code, first, _ = run_cli(capsys, "design", "--json")
    assert code == 0

    def no_design(*args, **kwargs):
        raise AssertionError("designed again instead of reading the design cache")

    monkeypatch.setattr("piezobench.testbench.design.design_controllers", no_design)
    code, second, _ = run_cli(capsys, "design", "--json")
    assert code == 0 and json.loads(second) == json.loads(first)


def test_design_of_a_scenario_prints_that_scenarios_design(capsys):
    from pathlib import Path
    paper = Path(__file__).resolve().parent.parent / "scenarios" / "extra" / "paper_beam.toml"
    code, out, _ = run_cli(capsys, "design", "--scenario", str(paper), "--json")
    assert code == 0
    d = json.loads(out)
    assert d["mismatch"]["weights"] == "paper"  # the scenario's [controller_options.hinf_cancel]
    assert d["hinf"]["fs_hz"] == 20000.0 and "truth" in d["pi_double_lead"]
    code, _, err = run_cli(capsys, "design", "--scenario", str(paper), "--order", "5")
    assert code == 2 and "give --scenario or --order, not both" in err


@pytest.mark.parametrize("argv, words", [
    (["--rate-hz", "0"], "argument --rate-hz: found 0, expected a value in [1000, 1e+06] Hz"),
    (["--rate-hz", "-20000"], "argument --rate-hz: found -20000, expected a value in [1000, 1e+06] Hz"),
    (["--rate-hz", "nan"], "argument --rate-hz: found nan, expected a value in [1000, 1e+06] Hz"),
    (["--rate-hz", "1e12"], "argument --rate-hz: found 1e12, expected a value in [1000, 1e+06] Hz"),
    (["--modes", "-1"], "argument --modes: found -1, expected a value in [1, 32]"),
    (["--grid-V", "0:60:1e-9"], "--grid-V: found '0:60:1e-9' (6e+10 voltages), expected 2 to 61 voltages"),
    (["--grid-V", "0:60:1e-320"], "--grid-V: found '0:60:1e-320' (inf voltages), expected 2 to 61 voltages"),
    (["--grid-V", "0:1e308:1e-10"], "--grid-V: found '0:1e308:1e-10' (inf voltages), expected 2 to 61 voltages"),
    (["--grid-V", "nan,1"], "--grid-V: found 'nan,1', expected finite voltages"),
    (["--grid-V", "0:inf:1"], "--grid-V: found '0:inf:1', expected finite voltages"),
    (["--grid-V", "5,1"], "--grid-V: found '5,1', expected at least 2 strictly ascending voltages"),
    (["--grid-V", "0:1:2"], "--grid-V: found '0:1:2' (1 voltages), expected 2 to 61 voltages"),
    (["--grid-V", ",".join(str(v) for v in range(62))], "--grid-V: found 62 voltages, expected at most 61"),
    (["--grid-V", "0:60"], "--grid-V: found '0:60', expected START:STOP:STEP"),
])
def test_identify_fmu_options_are_refused_before_the_fmu_is_opened(capsys, tmp_path, argv, words):
    """Bad options exit 2 in one line naming the option; the FMU (here a missing file) is never reached."""
    code, _, err = run_cli(capsys, "identify-fmu", str(tmp_path / "missing.fmu"), *argv)
    assert code == 2 and err.count("\n") == 1 and words in err and "Traceback" not in err


def test_identify_fmu_grid_is_the_grid_given():
    from piezobench.testbench.cli import _grid
    assert _grid("0:60:10").tolist() == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    # 60 is more than half a step past stop: left out (as np.arange(start, stop + step / 2, step))
    assert _grid("0:54:10").tolist() == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
    assert _grid("0:60:1").size == 61  # the largest grid accepted (defaults.FORC_MAX_GRID_POINTS)
    assert _grid("-5,0,2.5").tolist() == [-5.0, 0.0, 2.5]


def test_identify_fmu_refuses_a_fifo_without_blocking(capsys, tmp_path):
    """A FIFO (or a folder) as the FMU is refused by the regular-file check: nothing opens it for reading."""
    import os
    fifo = tmp_path / "plant.fmu"
    os.mkfifo(fifo)
    code, _, err = run_cli(capsys, "identify-fmu", str(fifo))
    assert code == 2 and err.count("\n") == 1
    assert "FMU: found" in err and "plant.fmu" in err and "not a regular file" in err
    code, _, err = run_cli(capsys, "identify-fmu", str(tmp_path))
    assert code == 2 and "a folder" in err


LONG_NAME = "n" * 300  # beyond NAME_MAX (255 bytes): the system refuses it with ENAMETOOLONG


@pytest.mark.parametrize("argv", [["export-fmu", "--modes", "2"], ["export-controller", "hinf_cancel"],
                                  ["export-ssp", str(PAPER_STEP)]])
def test_exporters_refuse_an_empty_or_too_long_output(capsys, tmp_path, monkeypatch, argv):
    """``-o ''`` would write into the current folder and a name over 255 bytes is ENAMETOOLONG: both exit 2 in
    one line naming -o, before anything is built."""
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, *argv, "-o", "")
    assert code == 2 and err.count("\n") == 1 and "-o: found an empty path" in err
    for target in (LONG_NAME + ".fmu", LONG_NAME + "/", "a/" + LONG_NAME + "/x.fmu"):
        code, _, err = run_cli(capsys, *argv, "-o", str(tmp_path / target), "--parents")
        assert code == 2 and err.count("\n") == 1 and "-o: found a name of 30" in err and "Traceback" not in err
    # the file's name leaves room for the atomic writer's temporary name (.<name>.<12 hex>.tmp, 18 bytes more)
    code, _, err = run_cli(capsys, *argv, "-o", str(tmp_path / ("m" * 240)))
    assert code == 2 and "-o: found a name of 240 bytes" in err and "at most 237 bytes" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv", [["run", str(PAPER_STEP)],
                                  ["sweep", str(PAPER_STEP.parents[1] / "sweeps" / "robustness_step.toml"),
                                   "--samples", "1"]])
def test_run_and_sweep_refuse_a_too_long_out_folder(capsys, tmp_path, argv):
    code, _, err = run_cli(capsys, *argv, "--quiet", "--out", str(tmp_path / LONG_NAME))
    assert code == 2 and err.count("\n") == 1 and "--out: found a name of 300 bytes" in err
    assert list(tmp_path.iterdir()) == []


def test_export_ssp_into_a_folder_with_a_slash(capsys, tmp_path):
    """``export-ssp -o dir/`` writes ``dir/<scenario name>.ssp``, as the FMU exporters write into ``dir/``."""
    import zipfile
    code, out, _ = run_cli(capsys, "export-ssp", str(PAPER_STEP), "-o", str(tmp_path / "loop") + "/", "--parents")
    assert code == 0 and out.strip() == str(tmp_path / "loop" / "step_100um.ssp")
    assert zipfile.is_zipfile(tmp_path / "loop" / "step_100um.ssp")
    code, out, _ = run_cli(capsys, "export-ssp", str(PAPER_STEP), "-o", str(tmp_path / "loop"))  # an existing folder
    assert code == 0 and out.strip() == str(tmp_path / "loop" / "step_100um.ssp")


def test_jobs_start_at_most_one_process_per_run(capsys, tmp_path, monkeypatch):
    """``--jobs 64`` for one run (one scenario, one controller) runs it in this process: no pool is made."""
    import concurrent.futures

    def no_pool(*args, **kwargs):
        raise AssertionError("a process pool for a single run")

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", no_pool)
    scenario = tmp_path / "one.toml"
    scenario.write_text('controllers = ["open_loop"]\n[command]\ntype = "step"\namplitude_um = 100.0\n')
    code, _, err = run_cli(capsys, "run", str(scenario), "--jobs", "64", "--quiet", "--out", str(tmp_path / "out"))
    assert code == 0, err
    code, _, err = run_cli(capsys, "run", str(scenario), "--jobs", "1025", "--quiet")
    assert code == 2 and "argument --jobs: found 1025, expected a value in [1, 1024]" in err


_PIDL_DELAY_2 = "[controller_options.pi_double_lead]\ndelay_samples = 2\n"


@pytest.mark.parametrize("top, table, argv, key, option", [
    ("loop_rate_hz = 1000\n", _PIDL_DELAY_2, None, "loop_rate_hz: found 1000.0", None),
    ("", "[plant]\ndamping = 5.0\n", ["--damping", "5"], "plant.damping: found (5.0,)",
     "--damping: a design model with a lightly damped mode (damping < 0.5)"),
    ("loop_rate_hz = 2000\n", _PIDL_DELAY_2, None,
     "controller_options.pi_double_lead.crossover_per_first_mode: found 1.1", None),
])
def test_a_design_that_cannot_be_made_names_the_key_the_user_wrote(capsys, tmp_path, top, table, argv, key, option):
    """PI + double-lead at a 1 kHz loop rate with 2 samples of delay budgeted (the delays' phase eats the
    lead at every crossover the rule tries), on over-damped modes (no resonance to place the crossover
    above) and at 2 kHz with 2 samples budgeted (the leads suffice, but no crossover keeps the minimum
    margins: at best 5.3 dB): the message names
    loop_rate_hz / plant.damping / the rule's start (and --damping), not plant.design nor crossover_hz, which
    is no scenario key."""
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'{top}controllers = ["pi_double_lead"]\n[command]\ntype = "step"\namplitude_um = 100.0\n'
                        + table)
    code, _, err = run_cli(capsys, "run", str(scenario), "--quiet", "--out", str(tmp_path / "out"))
    assert code == 2 and err.count("\n") == 1 and f"s.toml: {key}, which the design cannot honour" in err, err
    assert "plant.design" not in err and "crossover_hz" not in err
    if argv is not None:
        code, _, err = run_cli(capsys, "design", *argv)
        assert code == 2 and err.count("\n") == 1 and f"piezobench design: {option}" in err
        assert "crossover_hz" not in err


def test_the_loop_rate_pi_double_lead_suggests_is_where_its_leads_suffice(capsys, tmp_path):
    """The 1 kHz message with 2 samples budgeted asks for 1.97 kHz (the delays' phase scales as 1 / rate):
    a necessary rate, where the leads suffice; at 2 kHz the rule then needs margins the design model does
    not keep (the error names its start, test above), and at 3 kHz it designs."""
    scenario = tmp_path / "s.toml"
    scenario.write_text('loop_rate_hz = 1000\ncontrollers = ["pi_double_lead"]\n[command]\ntype = "step"\n'
                        'amplitude_um = 100.0\n' + _PIDL_DELAY_2)
    code, _, err = run_cli(capsys, "design", "--scenario", str(scenario))
    assert code == 2 and "a loop rate of at least 1.97e+03 Hz" in err
    scenario.write_text(scenario.read_text().replace("loop_rate_hz = 1000", "loop_rate_hz = 3000"))
    code, out, err = run_cli(capsys, "design", "--scenario", str(scenario), "--json")
    assert code == 0, err
    assert json.loads(out)["pi_double_lead"]["closed_loop_stable"]


def test_a_mode_frequency_below_the_physical_bound_is_refused(capsys):
    code, _, err = run_cli(capsys, "export-fmu", "--frequencies-hz", "1e-300", "600", "1800", "3500")
    assert code == 2 and err.count("\n") == 1
    assert "argument --frequencies-hz: found 1e-300, expected a value in [1, 1e+06] Hz" in err


def test_a_reader_that_goes_away_is_no_traceback():
    import os
    # `piezobench scenarios | head -1`: the pipe is closed before the listing is written
    import subprocess
    import sys
    read, write = os.pipe()
    os.close(read)
    done = subprocess.run([sys.executable, "-c", "import sys; from piezobench.testbench.cli import main; "
                           "sys.exit(main(['scenarios']))"], stdout=write, stderr=subprocess.PIPE, text=True)
    os.close(write)
    assert done.returncode == 1 and done.stderr == ""


@pytest.mark.slow
def test_design_robust_json_reports_both_bounds(capsys, tmp_path):
    """``design --robust --json``: every feedback design's robustness over the scenario's [uncertainty] (a small
    set, to keep the test short: damping raised only, +-2 % gain, no frequency shift, no delay; a damping range
    down to 0 would let the continuous mu model and the exact loop part at the very edge, zeta -> 0)."""
    path = tmp_path / "u.toml"
    path.write_text('[command]\ntype = "step"\namplitude_um = 100\n[uncertainty]\nfrequency_pct = [0.0, 0.0]\n'
                    'damping = [0.015, 0.02]\nstatic_gain_pct = [-2.0, 2.0]\nmax_delay_samples = 0\n')
    code, out, _ = run_cli(capsys, "design", "--scenario", str(path), "--robust", "--json")
    assert code == 0
    robustness = json.loads(out)["robustness"]
    assert set(robustness) == {"hinf", "pi_double_lead"}
    for result in robustness.values():
        names = {p["name"] for p in result["parameters"]}
        assert names == {"damping_1", "damping_2", "damping_3", "damping_4", "static_gain_pct"}
        assert result["delay_samples"] == [0, 0]
        assert result["consistent"] and result["k_lower"] is not None
        assert result["most_influential"] is None or result["most_influential"] in names
