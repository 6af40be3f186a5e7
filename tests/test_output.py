"""The write stage's folder rules: checked and locked before running, leftovers cleared, nothing outside touched."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from piezobench.errors import PiezobenchError
from piezobench.testbench import output

DEAD_PID = 4_194_305  # above Linux's largest pid_max (2^22): no process has it


def test_prepare_refuses_what_is_not_a_writable_folder(tmp_path):
    (tmp_path / "file").write_text("x")
    for bad, words in (("", "empty path"), (tmp_path / "file", "not a folder"), ("/dev/null", "not a folder")):
        with pytest.raises(output.OutputError, match=words):
            output.prepare(bad)
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.geteuid() != 0:  # root writes anywhere
            with pytest.raises(output.OutputError, match="not writable"):
                output.prepare(locked)
    finally:
        locked.chmod(0o700)
    assert issubclass(output.OutputError, PiezobenchError)


def test_a_folder_in_use_is_refused_naming_the_lock_and_the_process(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom piezobench.testbench import output\n"
                               f"folder = output.prepare({str(tmp_path)!r})\nprint('locked', flush=True)\n"
                               "time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(output.OutputError, match=rf"in use by process {holder.pid} \(lock .*{output.LOCK_NAME}\)"):
            output.prepare(tmp_path)
    finally:
        holder.kill()
        holder.wait()
    with output.prepare(tmp_path):  # the kernel released a killed holder's lock
        pass


def test_a_stale_lock_is_taken_over_and_leftovers_removed(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / output.LOCK_NAME).write_text(f"{DEAD_PID}\n")
    (tmp_path / "runs" / ".a__b.csv.0123456789ab.tmp").write_text("half a file")
    (tmp_path / "notes.tmp").write_text("the user's")  # not one of ours (no leading dot): kept
    with output.prepare(tmp_path) as folder:
        assert (folder.lock.read_text().split()[0]) == str(os.getpid())
        assert not list((tmp_path / "runs").glob(".*.tmp")) and (tmp_path / "notes.tmp").exists()
    assert not (tmp_path / output.LOCK_NAME).exists()  # released


def test_cleanup_never_follows_links_or_leaves_the_folder(tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    (outside / "precious.csv").write_text("keep me")
    (out / "link").symlink_to(outside)
    (out / "folder").mkdir()
    (out / "stale.csv").write_text("an earlier run's")
    listed = ["link/precious.csv", "../outside/precious.csv", str(outside / "precious.csv"), "folder", 7, None,
              "link", "stale.csv"]
    output.remove_stale(out, listed, keep=set())
    assert (outside / "precious.csv").read_text() == "keep me"
    assert (out / "link").is_symlink() and (out / "folder").is_dir()  # a link or folder named there: untouched
    assert not (out / "stale.csv").exists()  # what the rule allows is removed


def _children(pid: int) -> list[int]:
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as handle:
                    fields = handle.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:  # the field after the state is the parent's pid
                found.append(int(entry))
    return found


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG are Linux's")
def test_workers_end_when_the_parent_is_killed(tmp_path):
    # `piezobench run --jobs 2` killed with SIGKILL: its worker processes must not stay behind, blocked
    import signal
    import time
    scenario = tmp_path / "long.toml"
    scenario.write_text('name = "long"\nduration_s = 40\ncontrollers = ["pi_double_lead", "open_loop"]\n'
                        '[command]\ntype = "sine"\namplitude_um = 20\nfrequency_hz = 1\noffset_um = 10\n')
    parent = subprocess.Popen([sys.executable, "-m", "piezobench.testbench.cli", "run", str(scenario), "--jobs", "2",
                               "--quiet", "--out", str(tmp_path / "out")], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(_children(parent.pid)) < 2 and time.monotonic() < deadline and parent.poll() is None:
        time.sleep(0.2)
    workers = _children(parent.pid)
    assert len(workers) >= 2, "the run did not start its workers"
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 20
    while any(os.path.exists(f"/proc/{w}") and open(f"/proc/{w}/stat").read().split(")")[-1].split()[0] != "Z"
              for w in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = [w for w in workers if os.path.exists(f"/proc/{w}")
             and open(f"/proc/{w}/stat").read().split(")")[-1].split()[0] != "Z"]
    assert alive == []


def test_manifest_versions_come_from_the_loaded_modules(monkeypatch):
    import sys

    import fmpy
    import piezobench
    from piezobench.testbench.output import _versions
    versions = _versions({})
    assert versions["fmpy"] == fmpy.__version__ and versions["piezobench"] == piezobench.__version__
    assert versions["python"] and versions["platform"]
    # a run that drew no figure names the matplotlib of the run that drew those on disk
    monkeypatch.delitem(sys.modules, "matplotlib", raising=False)
    assert _versions({"versions": {"matplotlib": "3.0.0"}})["matplotlib"] == "3.0.0"
    assert _versions({"versions": {"matplotlib": ["not", "a", "version"]}})["matplotlib"] is None
    assert _versions({})["matplotlib"] is None


# --------------------------------------------------------------------------------------------------
# the folder under attack and under races
# --------------------------------------------------------------------------------------------------


def test_a_symlinked_runs_folder_is_refused_and_nothing_outside_is_touched(tmp_path):
    out, outside = tmp_path / "out", tmp_path / "outside"
    out.mkdir()
    outside.mkdir()
    (outside / ".x.tmp").write_text("decoy")  # what the clean-up of leftovers would have removed
    (out / "runs").symlink_to(outside)
    with pytest.raises(output.OutputError, match=rf"^{out / 'runs'}: a symbolic link; ") as info:
        output.prepare(out)
    assert "\n" not in str(info.value) and isinstance(info.value, PiezobenchError)
    assert (outside / ".x.tmp").read_text() == "decoy" and sorted(os.listdir(outside)) == [".x.tmp"]
    assert not (out / output.LOCK_NAME).exists()  # refused before locking; a file named runs: refused too
    (out / "runs").unlink()
    (out / "runs").write_text("")
    with pytest.raises(output.OutputError, match="runs: not a folder"):
        output.prepare(out)


def _hold(out, log: str, trials: int) -> None:
    """A forked racer: ``trials`` attempts at the lock; each success appends ``start end`` (ns) to ``log``."""
    import time
    fd = os.open(log, os.O_WRONLY | os.O_APPEND)
    for _ in range(trials):
        try:
            folder = output.prepare(out)
        except output.OutputError:
            continue
        with folder:
            start = time.monotonic_ns()
            time.sleep(0.0005)
            end = time.monotonic_ns()
        os.write(fd, f"{start} {end}\n".encode())  # one write of a short line: O_APPEND keeps lines whole
    os.close(fd)


def test_the_lock_has_one_holder_at_a_time_under_forked_racers(tmp_path):
    log = tmp_path / "holders.log"
    log.write_text("")
    children = []
    for _ in range(3):
        pid = os.fork()
        if pid == 0:  # the child: race, and leave without running pytest's exit handlers
            code = 1
            try:
                _hold(tmp_path / "out", str(log), 50)
                code = 0
            finally:
                os._exit(code)
        children.append(pid)
    assert all(os.waitpid(pid, 0)[1] == 0 for pid in children)
    intervals = sorted(tuple(map(int, line.split())) for line in log.read_text().splitlines())
    assert len(intervals) >= 3  # the lock was taken, often
    overlaps = [(a, b) for a, b in zip(intervals, intervals[1:]) if b[0] < a[1]]
    assert overlaps == []
    assert not (tmp_path / "out" / output.LOCK_NAME).exists()  # each holder removed its own lock


def test_release_removes_only_its_own_lock(tmp_path):
    folder = output.prepare(tmp_path)
    folder.lock.unlink()  # someone removed it, and another run took the folder
    other = output.prepare(tmp_path)
    folder.__exit__()
    assert other.lock.read_text().split()[0] == str(os.getpid())  # the other run's lock is still there
    other.__exit__()
    assert not other.lock.exists()


def test_a_full_disk_mid_stream_removes_the_temporary_and_names_the_file(tmp_path, monkeypatch):
    import errno

    import numpy as np
    import pandas as pd
    calls = []
    real = pd.DataFrame.to_csv

    def full_disk(self, *args, **kwargs):
        calls.append(1)
        if len(calls) > 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, *args, **kwargs)
    monkeypatch.setattr(pd.DataFrame, "to_csv", full_disk)
    path = tmp_path / "runs" / "long__open_loop.csv"
    path.parent.mkdir()
    with pytest.raises(output.OutputError) as info:
        with output.CsvStream(path, ("t_s", "y_um")) as stream:
            for k in range(5):
                stream.add({"t_s": np.arange(1000.0) + 1000 * k, "y_um": np.zeros(1000)})
    message = str(info.value)
    assert message.startswith(str(path)) and "ENOSPC" in message and "\n" not in message
    assert os.listdir(path.parent) == []  # no temporary file left, no half file


def test_a_full_disk_at_the_flush_removes_the_temporary(tmp_path, monkeypatch):
    import errno

    import numpy as np

    def full_disk(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    path = tmp_path / "a__b.csv"
    with pytest.raises(output.OutputError, match="ENOSPC"):
        with output.CsvStream(path, ("t_s",)) as stream:
            stream.add({"t_s": np.arange(10.0)})
            monkeypatch.setattr(os, "fsync", full_disk)
    assert os.listdir(tmp_path) == []


STEP = ('description = "short step"\ncontrollers = ["open_loop", "pi_double_lead"]\nduration_s = 0.02\n'
        '[command]\ntype = "step"\namplitude_um = 20.0\n')


@pytest.fixture(scope="module")
def step_results(tmp_path_factory):
    """A short step run (its Results; nothing written)."""
    from piezobench.testbench.runner import run
    path = tmp_path_factory.mktemp("scenario") / "step.toml"
    path.write_text(STEP)
    return run(path)


def test_an_interrupted_write_stage_leaves_the_previous_complete_set(step_results, tmp_path, monkeypatch):
    import json

    from piezobench.testbench import report
    out = tmp_path / "out"
    step_results.write(out)
    first = output.read_result_set(out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is True and set(first) == {*manifest["files"], "manifest.json"}
    assert {"commit", "dirty"} <= set(manifest["source"])
    before = {rel: p.read_bytes() for rel, p in first.items()}

    run = step_results.runs[0]
    run.series = run.series.assign(y_um=run.series["y_um"] + 1.0)  # new content: its CSV and plot change

    def killed(*args, **kwargs):
        raise KeyboardInterrupt  # the write stage stops after the time series and the plot
    monkeypatch.setattr(report, "write_summary", killed)
    with pytest.raises(KeyboardInterrupt):
        step_results.write(out)
    seen = output.read_result_set(out)
    changed = {"runs/step__open_loop.csv", "step_step.png"}
    assert set(first) - set(seen) == changed  # the replaced files are not the set's any more
    assert all(p.read_bytes() == before[rel] for rel, p in seen.items())  # what is trusted is the old set
    assert not (out / output.LOCK_NAME).exists()

    monkeypatch.undo()
    step_results.write(out)  # the rerun trusts only what matches: it writes the set again, complete
    again = output.read_result_set(out)
    assert set(again) == set(first) and again["runs/step__open_loop.csv"].read_bytes() != before[
        "runs/step__open_loop.csv"]


@pytest.mark.parametrize("text, words", [
    ("[" * 100_000 + "]" * 100_000, "nested too deep"),
    ("[1, 2]", "a JSON list, not an object"),
    ('{"complete": true, "digests": [1], "scenarios": []}', "digests: "),
    ('{"complete": true, "digests": {}, "scenarios": [{"name": ["a", "list"], "files": ["summary.csv"]}]}',
     "scenarios: "),
    ('{"scenarios": []}', "not marked complete"),
    ("\xff not text", "not JSON"),
])
def test_a_manifest_that_is_not_ours_is_ignored_with_one_warning_line(step_results, tmp_path, capsys, text,
                                                                      words):
    out = tmp_path / "out"
    out.mkdir()
    (out / "manifest.json").write_bytes(text.encode("utf-8", "surrogateescape") if "\xff" not in text
                                        else b"\xff not text")
    assert step_results.write(out)  # no traceback: the folder is not bricked
    warning = capsys.readouterr().err.strip().splitlines()
    assert len(warning) == 1 and words in warning[0] and str(out / "manifest.json") in warning[0]
    assert len(output.read_result_set(out)) == 1 + len(step_results.write(out))


def test_the_manifest_names_the_code_that_ran(tmp_path, monkeypatch):
    import re
    import shutil

    import piezobench
    here = output.source_revision()
    if here["commit"] is not None:  # run from a git checkout
        assert re.fullmatch("[0-9a-f]{40}", here["commit"]) and isinstance(here["dirty"], bool)
    assert output.source_revision(tmp_path) == {"commit": None, "dirty": None, "note": "not a git checkout"}
    sleep = shutil.which("sleep")
    monkeypatch.setenv("PATH", str(tmp_path))  # no git on the path
    assert output.source_revision() == {"commit": None, "dirty": None, "note": "git not found"}
    (tmp_path / "git").write_text(f"#!/bin/sh\nexec {sleep} 10\n")  # a git that hangs
    (tmp_path / "git").chmod(0o755)
    monkeypatch.setattr(output.D, "GIT_TIMEOUT_S", 0.2)
    assert output.source_revision() == {"commit": None, "dirty": None, "note": "git took longer than 0.2 s"}
    assert output._versions({})["piezobench"] == piezobench.__version__


def test_the_command_line_refuses_a_symlinked_runs_folder_in_one_line(tmp_path, capsys):
    from piezobench.testbench.cli import main
    scenario = tmp_path / "step.toml"
    scenario.write_text(STEP)
    (tmp_path / "outside").mkdir()
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "runs").symlink_to(tmp_path / "outside")
    assert main(["run", str(scenario), "--quiet", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / "out" / "runs") in err[0] and "symbolic link" in err[0]
    assert os.listdir(tmp_path / "outside") == []
