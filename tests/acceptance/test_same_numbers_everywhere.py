"""The paper suite gives the same numbers under every OpenBLAS kernel and BLAS thread count (and the realistic
suite under a second kernel).

Each configuration runs ``piezobench run`` on scenarios/paper/ in its own process with its own, empty
cache folder, so that the truth plant, its FMU and the designs are made anew under that kernel. The
FE modes and static gain are computed in exact decimal arithmetic (``models.exact``) and every
controller is brought to its canonical rounded realisation (``testbench.canonical``): the time series
must be the same bytes in every configuration, and the summary the committed one
(docs/design_notes.md, "Same numbers on every machine").
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from reference_summary import assert_matches_reference

pytestmark = pytest.mark.slow

#: (OPENBLAS_CORETYPE, BLAS threads); None: as the machine has it.
CONFIGURATIONS = [(None, None), ("Prescott", None), ("Sandybridge", None), ("Haswell", None), (None, 1), (None, 2)]
#: The realistic suite, compared under Prescott with the session's run under the machine's kernel.
REALISTIC_SUITE = Path(__file__).resolve().parents[2] / "scenarios" / "realistic"
#: CPU flags each kernel needs (a kernel the CPU cannot run would stop on an illegal instruction).
KERNEL_FLAGS = {"Prescott": {"sse3"}, "Sandybridge": {"avx"}, "Haswell": {"avx2", "fma"}}


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return set(flags) | ({"sse3"} if "pni" in flags else set())


def _name(coretype, threads) -> str:
    return f"{coretype or 'default'}_threads{threads or 'default'}"


def _environment(tmp: Path, coretype, threads) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env["PIEZOBENCH_CACHE"] = str(tmp / f"cache_{_name(coretype, threads)}")
    if coretype is not None:
        env["OPENBLAS_CORETYPE"] = coretype
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = str(threads)
    return env


def _start(tmp: Path, name: str, coretype, threads, *folders: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "piezobench.testbench.cli", "run", "--quiet", "--out", str(tmp / name), *folders]
    return subprocess.Popen(cmd, env=_environment(tmp, coretype, threads), cwd=tmp, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _finish(name: str, process: subprocess.Popen) -> None:
    log, _ = process.communicate()
    assert process.returncode == 0, f"{name}: piezobench run exited {process.returncode}\n{log[-3000:]}"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{configuration name: output folder}, two processes at a time (the machine has two cores)."""
    tmp = tmp_path_factory.mktemp("blas_kernels")
    flags = _cpu_flags()
    # a kernel whose instructions this CPU lacks cannot be asked for (CI's x86-64 CPUs have them all)
    runnable = [c for c in CONFIGURATIONS if c[0] is None or not flags or KERNEL_FLAGS[c[0]] <= flags]
    assert ("Prescott", None) in runnable, "not an x86-64 CPU with SSE3: the OpenBLAS kernels named here do not apply"
    out = {}
    for start in range(0, len(runnable), 2):
        started = []
        for coretype, threads in runnable[start:start + 2]:
            name = _name(coretype, threads)
            out[name] = tmp / name
            started.append((name, _start(tmp, name, coretype, threads)))
        for name, process in started:
            _finish(name, process)
    return out


def _digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((folder / "runs").glob("*.csv"))}


def test_time_series_are_the_same_bytes_under_every_kernel_and_thread_count(runs):
    names = list(runs)
    first = _digests(runs[names[0]])
    assert len(first) == 9
    for name in names[1:]:
        assert _digests(runs[name]) == first, f"{name} differs from {names[0]}"


def test_summary_matches_the_committed_reference_under_every_kernel(runs):
    for name, folder in runs.items():
        assert_matches_reference(pd.read_csv(folder / "summary.csv"), name)


def test_realistic_suite_is_the_same_bytes_under_another_kernel(realistic_suite, tmp_path):
    # the realistic truth adds the smooth Preisach density (an NNLS fit) and creep: its time series under
    # Prescott, made from an empty cache, are those the session's realistic suite wrote
    _, session = realistic_suite
    _finish("realistic Prescott", _start(tmp_path, "realistic", "Prescott", None, str(REALISTIC_SUITE)))
    assert _digests(tmp_path / "realistic") == _digests(session)
