"""Shipped scenarios and sweeps by name (testbench.catalog): the resolution rule, its one-line errors, the
listing (``piezobench scenarios``), and every command that takes a scenario or sweep argument."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest

from piezobench.errors import UsageError
from piezobench.testbench import runner
from piezobench.testbench.catalog import SWEEPS_FOLDER, Catalog, shipped
from piezobench.testbench.cli import main
from piezobench.testbench.sweepfile import load_sweep

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
#: the checkout's scenario files (a suite's top level; its data/ folders hold data files, not scenarios)
SHIPPED_FILES = sorted(p for p in SCENARIOS.glob("*/*.toml") if p.parent.name != SWEEPS_FOLDER)


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> str:
    """The CLI's error output, checked to be exactly one line."""
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: ")
    return err.strip()


# --- the catalogue ---------------------------------------------------------------------------------

def test_the_catalogue_is_the_package_data():
    assert shipped().root.resolve() == SCENARIOS.resolve()  # the editable install: the checkout's folder
    assert shipped().suites() == ("extra", "paper", "realistic")


def test_every_shipped_file_is_listed_once_with_a_description():
    listed = {e.path.resolve(): e for e in shipped().scenarios()}
    assert sorted(listed) == [p.resolve() for p in SHIPPED_FILES]
    sweeps = {e.path.resolve(): e for e in shipped().sweeps()}
    assert sorted(sweeps) == sorted(p.resolve() for p in (SCENARIOS / SWEEPS_FOLDER).glob("*.toml"))
    for path, entry in {**listed, **sweeps}.items():
        assert entry.name == path.stem and entry.suite == path.parent.name
        assert entry.description and "\n" not in entry.description, path


def test_bare_names_are_unambiguous():
    # a scenario's bare name must name one file: no two suites ship the same stem, no name is a suite's
    names = [e.name for e in shipped().scenarios()]
    assert len(names) == len(set(names))
    assert not set(names) & set(shipped().suites())


@pytest.mark.parametrize("text, expected", [
    ("paper", "paper"), ("realistic", "realistic"), ("extra", "extra"),
    ("step_100um", "paper/step_100um.toml"), ("step_100um.toml", "paper/step_100um.toml"),
    ("paper/step_100um", "paper/step_100um.toml"), ("paper/step_100um.toml", "paper/step_100um.toml"),
    ("realistic_sine_1hz", "realistic/realistic_sine_1hz.toml"), ("user_actuator_step", "extra/user_actuator_step.toml"),
])
def test_names_resolve_to_the_shipped_files(text, expected):
    assert shipped().scenario_target(text, "X") == shipped().root / expected


def test_a_suite_is_not_one_scenario():
    with pytest.raises(UsageError, match=r'^Y: found "paper", the shipped suite of 3 scenarios .*expected one '
                                         r"scenario \(e.g. paper/sine_10hz\)$"):
        shipped().scenario_file("paper", "Y")
    assert shipped().scenario_file("paper/sine_1hz", "Y") == shipped().root / "paper" / "sine_1hz.toml"


@pytest.mark.parametrize("text", ["robustness_step", "robustness_step.toml", "sweeps/robustness_step",
                                  "sweeps/robustness_step.toml"])
def test_sweeps_by_name(text):
    assert shipped().sweep_file(text, "Z") == shipped().root / SWEEPS_FOLDER / "robustness_step.toml"


def test_an_existing_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper").mkdir()
    (tmp_path / "step_100um").write_text("")
    (tmp_path / "robustness_step").write_text("")
    assert shipped().scenario_target("paper", "X") == Path("paper")
    assert shipped().scenario_file("step_100um", "X") == Path("step_100um")
    assert shipped().sweep_file("robustness_step", "X") == Path("robustness_step")
    # a link counts as there even if broken: the loader then says what is wrong with it
    (tmp_path / "realistic").symlink_to(tmp_path / "nowhere")
    assert shipped().scenario_target("realistic", "X") == Path("realistic")


@pytest.mark.parametrize("text", ["", " ", "\t"])
def test_an_empty_argument_is_refused(text, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the current folder, whatever it holds
    for resolve in (shipped().scenario_target, shipped().scenario_file, shipped().sweep_file):
        with pytest.raises(UsageError, match=r"^W: found an empty argument \(.*\), expected a .* or a shipped name "
                                             r"\(piezobench scenarios lists them\)$"):
            resolve(text, "W")


@pytest.mark.parametrize("text, closest", [
    ("step_100", "step_100um"), ("papr", "paper"), ("realistc", "realistic"),
    ("paper/step_10um", "paper/step_100um"), ("sine_10_hz.toml", "sine_10hz"),
])
def test_an_unknown_name_names_the_closest_shipped_ones(text, closest, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError) as info:
        shipped().scenario_target(text, "X")
    message = str(info.value)
    assert message.startswith(f"X: found {json.dumps(text)}, which is neither a file or folder nor a shipped "
                              "scenario name, expected a path or a shipped name (closest: ")
    assert closest in message.split("closest: ")[1].split(";")[0].split(", ")
    assert message.endswith("piezobench scenarios lists them)")


def test_a_name_of_the_other_kind_says_which_command_takes_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError, match=r'"robustness_step" is a shipped sweep, for piezobench sweep$'):
        shipped().scenario_target("robustness_step", "X")
    for text in ("step_100um", "paper"):
        with pytest.raises(UsageError, match=rf'"{text}" names shipped scenarios, for piezobench run$'):
            shipped().sweep_file(text, "X")


def test_a_name_in_two_suites_is_refused_with_both(tmp_path):
    for suite in ("one", "two"):
        (tmp_path / suite).mkdir()
        (tmp_path / suite / "same.toml").write_text('description = "x"\n')
    catalog = Catalog(tmp_path)
    assert catalog.scenario_target("one/same", "X") == tmp_path / "one" / "same.toml"
    with pytest.raises(UsageError, match=r'^X: found "same", the name of 2 shipped scenarios \(one/same, two/same\), '
                                         r"expected one of these$"):
        catalog.scenario_target("same", "X")


# --- the runner and the sweep: names as paths --------------------------------------------------------

def test_the_runner_loads_names_as_the_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    by_name = runner.load(["realistic", "paper/step_100um", "staircase"])
    by_path = runner.load([SCENARIOS / "realistic", SCENARIOS / "paper" / "step_100um.toml",
                           SCENARIOS / "extra" / "staircase.toml"])
    assert [s.name for s in by_name] == [s.name for s in by_path]
    assert [s.scenario_hash for s in by_name] == [s.scenario_hash for s in by_path]


def test_the_runner_refuses_an_empty_name_instead_of_the_current_folder(tmp_path, monkeypatch):
    # before: "" was the current folder, whose pyproject.toml was parsed as a scenario
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "x"\n')
    with pytest.raises(UsageError, match=r"^piezobench.run: scenarios: found an empty argument"):
        runner.load("")


def test_a_shipped_sweep_finds_its_scenario_inside_the_package():
    sweep = load_sweep(shipped().sweep_file("robustness_step", "X"))
    assert sweep.scenario.source.resolve() == (shipped().root / "paper" / "step_100um.toml").resolve()


# --- the command line ----------------------------------------------------------------------------------

def test_scenarios_lists_suite_name_and_description(capsys):
    code, out, err = run_cli(capsys, "scenarios")
    assert code == 0 and not err
    lines = out.splitlines()
    assert lines[0].split() == ["suite", "name", "description"]
    entries = shipped().scenarios() + shipped().sweeps()
    assert len(lines) == 1 + len(entries) + 1  # header, one line per file, how to use the names
    for line, entry in zip(lines[1:], entries):
        assert line.split(maxsplit=2) == [entry.suite, entry.name, entry.description]


def test_scenarios_json(capsys):
    code, out, _ = run_cli(capsys, "scenarios", "--json")
    assert code == 0
    listing = json.loads(out)
    assert listing["scenarios"] == [e.to_dict() for e in shipped().scenarios()]
    assert listing["sweeps"] == [e.to_dict() for e in shipped().sweeps()]
    assert all(Path(e["path"]).is_file() and e["description"] for e in listing["scenarios"] + listing["sweeps"])


@pytest.mark.parametrize("argv, message", [
    (["run", ""], 'piezobench run: SCENARIO_OR_FOLDER: found an empty argument ("")'),
    (["run", "paper", "stepp_100um"], 'piezobench run: SCENARIO_OR_FOLDER: found "stepp_100um", which is neither'),
    (["run", "robustness_step"], '"robustness_step" is a shipped sweep, for piezobench sweep'),
    (["plant", "--scenario", ""], 'piezobench plant: --scenario: found an empty argument ("")'),
    (["identify", "--scenario", "paper"], 'piezobench identify: --scenario: found "paper", the shipped suite'),
    (["design", "--scenario", "step_10um"], "piezobench design: --scenario: found \"step_10um\", which is neither"),
    (["export-controller", "hinf_cancel", "--scenario", " ", "-o", "k.fmu"],
     'piezobench export-controller: --scenario: found an empty argument (" ")'),
    (["export-ssp", "realistic", "-o", "loop.ssp"], 'piezobench export-ssp: SCENARIO: found "realistic", the shipped'),
    (["sweep", ""], 'piezobench sweep: SWEEP: found an empty argument ("")'),
    (["sweep", "step_100um"], '"step_100um" names shipped scenarios, for piezobench run'),
])
def test_cli_refuses_empty_and_unknown_names_in_one_line(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "x"\n')  # what `run ''` once parsed
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and not out
    assert message in one_line_error(err)
    assert sorted(os.listdir(tmp_path)) == ["pyproject.toml"]  # nothing written


@pytest.mark.parametrize("command", ["plant", "identify"])
def test_scenario_option_by_name_reports_on_that_scenarios_plant(capsys, tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    code, by_name, _ = run_cli(capsys, command, "--scenario", "user_actuator_step", "--json")
    assert code == 0
    code, by_path, _ = run_cli(capsys, command, "--scenario", str(SCENARIOS / "extra" / "user_actuator_step.toml"),
                               "--json")
    assert code == 0 and json.loads(by_name) == json.loads(by_path)
    # and it is that scenario's beam, not the paper's (its first mode is 188 Hz, not 150 Hz)
    code, paper, _ = run_cli(capsys, command, "--json")
    assert code == 0 and json.loads(paper) != json.loads(by_name)


def test_design_and_export_ssp_by_name(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, by_name, _ = run_cli(capsys, "design", "--scenario", "step_100um", "--json")
    assert code == 0
    code, by_path, _ = run_cli(capsys, "design", "--scenario", str(SCENARIOS / "paper" / "step_100um.toml"), "--json")
    assert code == 0 and json.loads(by_name) == json.loads(by_path)
    code, out, _ = run_cli(capsys, "export-ssp", "paper/step_100um", "-o", "loop.ssp")
    assert code == 0 and Path(out.strip()).resolve() == (tmp_path / "loop.ssp").resolve()


@pytest.mark.slow
def test_sweep_by_name_from_another_folder(capsys, tmp_path, monkeypatch):
    # the shipped sweep's scenario = "../paper/step_100um.toml" is found beside the sweep file, not here
    monkeypatch.chdir(tmp_path)
    code, out, _ = run_cli(capsys, "sweep", "robustness_step.toml", "--samples", "1", "--workers", "1", "--quiet",
                           "--out", "sw")
    assert code == 0
    table = pd.read_csv(tmp_path / "sw" / "sweep.csv")
    assert sorted(table["controller"]) == ["hinf_cancel", "pi_double_lead"] and set(table["sample"]) == {0}
    assert len(out.splitlines()) == 2  # one yield line per controller


# --- the docs' examples ---------------------------------------------------------------------------------

def _doc_arguments() -> list[tuple[str, str]]:
    """Every (command, argument) of README.md and scenarios/README.md that names a scenario or a sweep:
    ``piezobench run A B``, ``sweep A``, ``export-ssp A``, ``--scenario A`` and ``run("A")`` (placeholders
    such as ``SCENARIO`` or ``FILE`` left out)."""
    import re
    found = []
    for doc in (SCENARIOS.parent / "README.md", SCENARIOS / "README.md"):
        text = doc.read_text(encoding="utf-8")
        for command, rest in re.findall(r"piezobench (run|sweep|export-ssp)((?: \w[\w./]*)*)", text):
            words = rest.split() if command == "run" else rest.split()[:1]
            found += [(command, w) for w in words]
        found += [("--scenario", w) for w in re.findall(r"--scenario (\w[\w./]*)", text)]
        found += [("run", w) for w in re.findall(r'\brun\("([^"]*)"\)', text)]
    return [(c, w) for c, w in found if not w.split(".")[0].isupper()]


def test_the_docs_examples_name_shipped_files_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the checkout: names, not paths into it
    arguments = _doc_arguments()
    assert {c for c, _ in arguments} == {"run", "sweep", "export-ssp", "--scenario"}
    own = [w for _, w in arguments if w == "my_scenario.toml"]
    assert own, "the README keeps one example of a user's own file"
    for command, word in arguments:
        if word in own:
            continue
        path = (shipped().sweep_file(word, command) if command == "sweep" else
                shipped().scenario_target(word, command) if command == "run" else shipped().scenario_file(word, command))
        assert path.is_relative_to(shipped().root), (command, word)
