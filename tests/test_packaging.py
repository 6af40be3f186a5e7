"""Packaging: one ``piezobench`` namespace, the scenario suites and data shipped, a CLI that answers fast."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    """The modules a source file imports (absolute names, at any depth)."""
    import ast
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {node.module} | {f"{node.module}.{alias.name}" for alias in node.names}
    return names


def test_fmus_imports_nothing_of_the_testbench():
    for path in sorted((ROOT / "fmus").glob("*.py")):
        assert not [name for name in _imports(path) if name.startswith("piezobench.testbench")], path.name


def test_the_design_does_not_import_its_cache():
    # one way: the cache imports the design (when designing), the design never the cache
    design = _imports(ROOT / "testbench" / "design.py")
    assert not [n for n in design if n.startswith("piezobench.testbench.designcache")]
    assert not [n for n in _imports(ROOT / "testbench" / "truth.py") if n.startswith("piezobench.testbench.design.")
                or n == "piezobench.testbench.design"]


@pytest.mark.slow
def test_wheel_installs_one_namespace_with_its_data(tmp_path):
    # a real build (pip's isolated build environment), as `pip install .` makes it
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), str(ROOT)],
                   check=True, capture_output=True)
    wheel, = tmp_path.glob("piezobench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"piezobench", wheel.name.split("-py")[0] + ".dist-info"}
    for needed in ("piezobench/scenarios/paper/step_100um.toml", "piezobench/scenarios/paper/sine_1hz.toml",
                   "piezobench/models/data/forc_table2.csv", "piezobench/models/data/apc856_bimorph.toml",
                   "piezobench/fmus/src/fmi2_layer.c", "piezobench/fmus/src/model.c",
                   "piezobench/fmus/src/fmi3_layer.c", "piezobench/fmus/src/fmu_common.h",
                   "piezobench/fmus/src/native/loop.c",
                   "piezobench/testbench/cli.py", "piezobench/testbench/kinds/hinf_cancel.py"):
        assert needed in names
    assert not [n for n in names if "/build/" in n or n.endswith((".fmu", ".so", ".pkl"))]


@pytest.mark.slow
def test_an_installed_copy_runs_shipped_scenarios_by_name_from_any_folder(tmp_path):
    # a non-editable install (`pip install .`), imported instead of the checkout, used from an unrelated folder;
    # PIEZOBENCH_CACHE is inherited, so the designs and the FMU of the checkout's runs are reused
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "wheel"), str(ROOT)],
                   check=True, capture_output=True)
    wheel, = (tmp_path / "wheel").glob("piezobench-*.whl")
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}

    def installed(*argv):
        return subprocess.run([str(site / "bin" / "piezobench"), *argv], cwd=elsewhere, env=env, capture_output=True,
                              text=True)

    # the installed copy is the one imported, and every shipped scenario and sweep loads from it (data files too)
    code = ("import piezobench\nfrom piezobench.testbench import catalog, runner, sweepfile\n"
            "print(piezobench.__file__)\nprint(catalog.shipped().root)\n"
            "print(len(runner.load(list(catalog.shipped().suites()))))\n"
            "print(sweepfile.load_sweep(catalog.shipped().sweep_file('robustness_step', 'X')).scenario.source)")
    lines = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, env=env, check=True, capture_output=True,
                           text=True).stdout.splitlines()
    package = site / "piezobench"
    assert Path(lines[0]) == package / "__init__.py" and Path(lines[1]) == package / "scenarios"
    assert int(lines[2]) == len([p for p in (ROOT / "scenarios").glob("*/*.toml") if p.parent.name != "sweeps"])
    assert Path(lines[3]).resolve() == (package / "scenarios" / "paper" / "step_100um.toml").resolve()

    listing = installed("scenarios", "--json")
    assert listing.returncode == 0, listing.stderr
    assert {e["name"] for e in json.loads(listing.stdout)["sweeps"]} == {"robust_step", "robustness_step"}
    assert all(Path(e["path"]).is_relative_to(package) for e in json.loads(listing.stdout)["scenarios"])
    # a shipped suite by name: the paper's (three scenarios, three controllers each; ~15 s warm)
    done = installed("run", "paper", "--quiet", "--out", "out")
    assert done.returncode == 0 and not done.stderr, done.stderr
    out = elsewhere / "out"
    summary = pd.read_csv(out / "summary.csv")
    assert sorted(set(summary["scenario"])) == sorted(p.stem for p in (ROOT / "scenarios" / "paper").glob("*.toml"))
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        f"{s}__{c}.csv" for s, c in zip(summary["scenario"], summary["controller"]))
    assert (out / "report.md").is_file() and json.loads((out / "manifest.json").read_text())["complete"] is True
    assert sorted(os.listdir(elsewhere)) == ["out"]  # nothing written beside it


def test_version_answers_without_the_design_stack():
    code = ("import sys; from piezobench.testbench.cli import main\n"
            "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('control', 'slycot', 'matplotlib', 'scipy', 'pandas') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.splitlines()[0].startswith("piezobench ")
    assert out.splitlines()[-1] == "[]"


def test_scenario_parser_imports_no_design_code():
    code = ("import sys, piezobench.testbench.scenario\n"
            "print(sorted(m for m in ('control', 'slycot', 'matplotlib', 'piezobench.testbench.design', "
            "'piezobench.testbench.hinf') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == "[]"


@pytest.mark.slow
def test_a_warm_run_imports_no_design_stack(tmp_path):
    # designs are cached on disk as plain arrays: a second process loads them without python-control,
    # and without scipy (only the modal solve and the density fit need it)
    code = ("import sys\nfrom piezobench.testbench import runner\n"
            "runs = runner.plan(runner.load())\nrunner.design(runs)\nrunner.build(runs)\n"
            "print('control' in sys.modules, 'scipy' in sys.modules)")
    env = {**os.environ, "PIEZOBENCH_CACHE": str(tmp_path)}
    first = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    second = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    assert first.stdout.split() == ["True", "True"] and second.stdout.split() == ["False", "False"]
