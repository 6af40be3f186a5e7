"""The two suites the paper's claims are checked on, each run once per session through the whole chain."""

from pathlib import Path

import pytest

from piezobench.testbench.runner import PAPER_SUITE, run_suite

REALISTIC_SUITE = Path(__file__).resolve().parents[2] / "scenarios" / "realistic"


def _run(tmp_path_factory, folder, name):
    out = tmp_path_factory.mktemp(name)
    summary = run_suite([folder], out_dir=out, jobs=1, progress=False)
    return summary.set_index(["scenario", "controller"]), out


@pytest.fixture(scope="session")
def paper_suite(tmp_path_factory):
    """(summary indexed by scenario and controller, output folder) of scenarios/paper/."""
    return _run(tmp_path_factory, PAPER_SUITE, "paper_suite")


@pytest.fixture(scope="session")
def realistic_suite(tmp_path_factory):
    """The same for scenarios/realistic/ (creep, smooth density, one sample of delay, 0.1 um sensor)."""
    return _run(tmp_path_factory, REALISTIC_SUITE, "realistic_suite")

