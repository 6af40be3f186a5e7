"""The runner's write stage: an output folder that is checked, locked, written whole, and never damaged.

Folder ``DIR`` (``--out``) holds::

    summary.csv            one row per scenario x controller (rows of scenarios not rerun are kept), by
                           scenario name
    runs/<scenario>__<controller>.csv   time series at the loop rate (every ``[output] decimate``-th
                           sample; none with ``[output] time_series = "none"``)
    <scenario>_*.png, robustness_*.png  plots
    report.md              scores and figures of every scenario the folder holds (by name)
    manifest.json          written last, ``"complete": true``: versions (the run's packages; each design's
                           with it), the code's git commit (``source``), seeds, FMU and scenario hashes,
                           the files of each scenario, and every file's size, time and SHA-256 (``digests``)
    .piezobench.lock       while a run writes here (flocked; holds the process id)

Rules:

- before anything runs, ``DIR`` must be (or become) a writable folder whose ``runs/`` is a real folder
  (not a symbolic link), and it is locked with :func:`fcntl.flock` for the whole run: a second run into a
  folder in use stops with the lock's path and the process holding it; the lock of a killed run is
  released by the kernel, and temporary files a killed run left are removed;
- every file is written atomically (:mod:`piezobench.atomic`); a file whose content would not change
  (same data digest, same size and modification time as recorded) is not rewritten, which makes a
  warm rerun cheap;
- the time series of a long run is written while the loop runs, chunk by chunk, to a temporary file in
  ``runs/`` (:class:`CsvStream`, with its data digest computed on the way); the write stage renames it
  over ``runs/<label>.csv``, or removes it when the file already holds that content;
- only the files of the scenarios run now are replaced or removed: the results of other scenarios
  stay;
- a reader trusts only what a complete manifest lists with its SHA-256 (:func:`read_result_set`): a
  write stage stopped part-way leaves the previous manifest, which the files replaced by then no longer
  match; a rerun trusts the folder the same way (the earlier summary rows are kept only from the summary
  that manifest recorded);
- ``manifest.json`` is untrusted input: one that is not a complete manifest of ours is ignored (with a
  one-line warning), as are its entries of the wrong shape; a listed path is removed only if it is a
  regular file inside ``DIR`` reached without a symbolic link.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import platform
import secrets
import stat
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from piezobench import defaults as D
from piezobench.atomic import check_replaceable, write_csv_atomic, write_text_atomic
from piezobench.errors import PiezobenchError
from piezobench.files import long_name, read_json_object

__all__ = ["CsvStream", "OutputError", "OutputFolder", "frame_digest", "prepare", "read_result_set", "source_revision",
           "write"]

LOCK_NAME = ".piezobench.lock"
MANIFEST = "manifest.json"
SUMMARY = "summary.csv"


class OutputError(PiezobenchError):
    """An output folder that cannot be used (not a folder, not writable, in use by another run, full)."""


@dataclass
class OutputFolder:
    """A checked, locked output folder (a context manager that releases the lock).

    Attributes
    ----------
    path : pathlib.Path
        The folder.
    lock_fd : int or None
        The open lock file, on which this process holds an exclusive :func:`fcntl.flock` (the kernel drops it
        when the process ends, however it ends); None once released.
    """

    path: Path
    lock_fd: int | None = None

    @property
    def lock(self) -> Path:
        return self.path / LOCK_NAME

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, *exc) -> None:
        fd, self.lock_fd = self.lock_fd, None
        if fd is None:
            return
        try:  # remove the lock file only if it is still ours (the flock is held: nobody else can own it now)
            if _same_file(fd, self.lock):
                self.lock.unlink()
        finally:
            os.close(fd)


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` (not followed if a link) is the file open as ``fd``."""
    try:
        here, there = os.fstat(fd), os.lstat(path)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)


def _take_lock(lock: Path) -> int:
    """Hold an exclusive :func:`fcntl.flock` on ``lock`` (created if absent); returns its descriptor.

    The lock file holds the holder's process id, for the message of a run that is refused. Its existence
    means nothing: a file whose flock nobody holds (its run was killed) is simply locked again. A holder
    removes the file while it holds the flock, so a waiter that then locks the removed file sees that it
    is no longer the one at ``lock`` and tries again.
    """
    import fcntl
    for _ in range(100):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            text = os.pread(fd, 32, 0).decode("ascii", "replace").split()
            os.close(fd)
            holder = f"process {text[0]}" if text and text[0].isdigit() else "another process"
            raise OutputError(f"{lock.parent}: in use by {holder} (lock {lock}); wait for it, or choose another "
                              "--out") from None
        except BaseException:
            os.close(fd)
            raise
        if not _same_file(fd, lock):  # locked a lock file its holder has just removed
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd
    raise OutputError(f"{lock.parent}: could not take the lock {lock}")


def _real_folder(path: Path) -> None:
    """Create the folder ``path`` inside an output folder, or refuse what is there if it is not a real
    folder (a symbolic link would send the run's writes and clean-up outside ``--out``)."""
    try:
        with contextlib.suppress(FileExistsError):  # what is there is checked below
            path.mkdir()
        mode = os.lstat(path).st_mode
    except OSError as exc:
        raise OutputError(f"{path}: cannot create the folder ({exc.strerror})") from exc
    if not stat.S_ISDIR(mode):
        kind = "a symbolic link" if stat.S_ISLNK(mode) else "not a folder"
        raise OutputError(f"{path}: {kind}; the results are written only into real folders inside --out "
                          "(remove it)")


def prepare(out_dir: str | Path, subfolder: str = "runs") -> OutputFolder:
    """Check that ``out_dir`` is a writable folder (creating it and ``subfolder``), lock it and clear leftovers.

    Parameters
    ----------
    out_dir : str or pathlib.Path
        The output folder (``--out``).
    subfolder : str
        The folder inside it that the run writes into as it runs: ``runs`` (time series) or ``parts`` (a
        sweep's chunks). It must be a real folder, not a symbolic link.

    Raises
    ------
    OutputError
        For an empty path, a name longer than the file system allows, a path that is a file or device, a
        folder that cannot be created or written, a ``subfolder`` that is a symbolic link or a file, or a
        folder in use by another run.
    """
    if str(out_dir) == "":
        raise OutputError("--out: an empty path; give a folder for the results")
    problem = long_name(out_dir)
    if problem is not None:
        raise OutputError(f"--out: found {problem}")
    out = Path(out_dir)
    try:
        if out.exists() and not out.is_dir():
            raise OutputError(f"{out}: not a folder (--out names the folder the results go to)")
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create the output folder ({exc.strerror})") from exc
    inner = out / subfolder
    _real_folder(inner)
    if not os.access(out, os.W_OK | os.X_OK) or not os.access(inner, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: the output folder is not writable")
    try:
        folder = OutputFolder(out, _take_lock(out / LOCK_NAME))
    except OSError as exc:
        raise OutputError(f"{out}: cannot write in the output folder ({exc.strerror})") from exc
    try:
        _real_folder(inner)  # again, now that the folder is ours
        for where in (out, inner):  # temporary files of a run that was killed while writing
            for leftover in where.glob(".*.tmp"):
                if stat.S_ISREG(os.lstat(leftover).st_mode):
                    leftover.unlink(missing_ok=True)
    except BaseException:
        folder.__exit__()
        raise
    return folder


# --------------------------------------------------------------------------------------------------
# manifest and file bookkeeping
# --------------------------------------------------------------------------------------------------


def _warn(message: str) -> None:
    print(f"piezobench: warning: {message}", file=sys.stderr, flush=True)


def _is_files(value: object) -> bool:
    return isinstance(value, list) and all(isinstance(f, str) for f in value)


def _previous_manifest(out: Path) -> dict:
    """The earlier run's manifest, or an empty one.

    It is untrusted input: a manifest that is not a complete one of ours (not a JSON object, nested too
    deep, not marked ``"complete": true``) is ignored as a whole, and within one the scenario entries and
    digests of the wrong shape are dropped, each with a one-line warning. What is ignored is never kept
    nor reused: its files are written again.
    """
    path = out / MANIFEST
    found, problem = read_json_object(path, D.OUTPUT_MANIFEST_MAX_BYTES)
    if found is not None and found.get("complete") is not True:
        problem = "not marked complete"
    if problem is not None:
        _warn(f"{path}: {problem}; not a manifest of piezobench's, ignored (no earlier result is kept)")
        return {}
    if found is None:
        return {}
    scenarios = found.get("scenarios")
    good = [e for e in scenarios if isinstance(e, dict) and isinstance(e.get("name"), str)
            and _is_files(e.get("files")) and isinstance(e.get("design", ""), str)] \
        if isinstance(scenarios, list) else []
    if not isinstance(scenarios, list) or len(good) < len(scenarios):
        _warn(f"{path}: scenarios: entries without a name string, a list of files and a design key string; ignored")
    digests = found.get("digests")
    kept = {rel: v for rel, v in digests.items() if isinstance(v, dict)} if isinstance(digests, dict) else {}
    if not isinstance(digests, dict) or len(kept) < len(digests):
        _warn(f"{path}: digests: entries that are not objects; ignored")
    designs = found.get("designs", [])
    good_designs = [d for d in designs if isinstance(d, dict) and isinstance(d.get("key"), str)
                    and isinstance(d.get("figure", ""), str)] if isinstance(designs, list) else []
    if not isinstance(designs, list) or len(good_designs) < len(designs):
        _warn(f"{path}: designs: entries without a key string; ignored")
    return {**found, "scenarios": good, "digests": kept, "designs": good_designs}


def _safe_relative(name: object) -> str | None:
    """``name`` if it is a plain relative path (no ``..``, not absolute), else None."""
    if not isinstance(name, str) or not name or "\0" in name:
        return None
    path = Path(name)
    if path.is_absolute() or ".." in path.parts:
        return None
    return path.as_posix()


def _regular_inside(out: Path, rel: str) -> Path | None:
    """``out/rel`` if every component below ``out`` is a real folder and the last a regular file."""
    current, parts = out, Path(rel).parts
    for i, part in enumerate(parts):
        current = current / part
        try:
            mode = os.lstat(current).st_mode  # lstat: a symbolic link is neither a folder nor a regular file
        except OSError:
            return None
        if not (stat.S_ISREG if i == len(parts) - 1 else stat.S_ISDIR)(mode):
            return None
    return current


def _file_state(path: Path) -> dict:
    info = os.stat(path)
    return {"size": info.st_size, "mtime_ns": info.st_mtime_ns}


def _unchanged(out: Path, rel: str, digest: str, previous: dict) -> bool:
    """Whether ``out/rel`` already holds content of ``digest`` (as recorded, untouched since)."""
    entry = previous.get("digests", {}).get(rel)
    path = _regular_inside(out, rel)
    if not isinstance(entry, dict) or path is None or entry.get("data") != digest:
        return False
    state = _file_state(path)
    return entry.get("size") == state["size"] and entry.get("mtime_ns") == state["mtime_ns"]


def frame_digest(df: pd.DataFrame) -> str:
    """SHA-256 of a DataFrame's column names and values (what its CSV would hold)."""
    digest = _columns_digest(df.columns)
    digest.update(memoryview(np.ascontiguousarray(df.to_numpy(dtype=float))))  # the row-major bytes, not copied again
    return digest.hexdigest()


def _columns_digest(columns):
    """A SHA-256 object fed the column names: :func:`frame_digest` before the values."""
    return hashlib.sha256(json.dumps([str(c) for c in columns]).encode())


class CsvStream:
    """A run's time series written as CSV chunk by chunk, and its :func:`frame_digest` computed on the way.

    The rows go to a temporary file beside ``path`` (``.<name>.<random>.tmp``, which :func:`prepare`
    removes if a killed run left it), flushed and fsynced on leaving the ``with`` block (removed on an
    error); :meth:`commit` renames it over ``path``. The bytes are those :func:`write_csv_atomic` writes
    for the whole series (of every ``decimate``-th row).

    Parameters
    ----------
    path : pathlib.Path or None
        The CSV file; None: nothing is written, only the digest computed.
    columns : sequence of str
        Column names, in file order; each chunk is a mapping of them to arrays of one length.
    decimate : int, optional
        Write rows ``k = 0, N, 2N, ...`` of the whole series (counted across chunks). The digest is of
        every row.
    """

    def __init__(self, path: Path | None, columns, decimate: int = 1) -> None:
        self.columns, self.decimate = tuple(columns), int(decimate)
        self.path = None if path is None else check_replaceable(path)
        self.tmp: Path | None = None
        self._digest = _columns_digest(self.columns)
        self._rows = 0
        self._handle = None
        if self.path is not None:
            self.tmp = self.path.with_name(f".{self.path.name}.{secrets.token_hex(6)}.tmp")
            fd = os.open(self.tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            self._handle = open(fd, "w", encoding="utf-8", newline="")

    def add(self, chunk) -> None:
        """Append the next chunk of rows."""
        block = np.column_stack([np.asarray(chunk[c], dtype=float) for c in self.columns])
        self._digest.update(memoryview(block))
        if self._handle is not None:
            rows = block[(-self._rows) % self.decimate::self.decimate]
            if len(rows):
                try:
                    pd.DataFrame(rows, columns=list(self.columns)).to_csv(self._handle, header=self._rows == 0,
                                                                          index=False)
                except OSError as exc:
                    raise self._error(exc) from exc
        self._rows += len(block)

    def _error(self, exc: OSError) -> OutputError:
        """The one-line error of a failed write (the ``with`` block then removes the temporary file)."""
        code = errno.errorcode.get(exc.errno, "") if exc.errno else ""
        why = f"{exc.strerror}, {code}" if exc.strerror and code else (exc.strerror or str(exc))
        return OutputError(f"{self.path}: cannot write the time series ({why}); its temporary file is removed")

    @property
    def digest(self) -> str:
        """:func:`frame_digest` of every row added so far."""
        return self._digest.hexdigest()

    def __enter__(self) -> CsvStream:
        return self

    def __exit__(self, exc_type, *_) -> None:
        if self._handle is None:
            return
        handle, self._handle = self._handle, None
        try:
            if exc_type is None:
                handle.flush()
                os.fsync(handle.fileno())
            handle.close()
        except OSError as exc:  # a full disk shows here at the latest
            with contextlib.suppress(OSError):
                handle.close()
            self.tmp.unlink(missing_ok=True)
            if exc_type is None:
                raise self._error(exc) from exc
            return
        if exc_type is not None:
            self.tmp.unlink(missing_ok=True)

    @staticmethod
    def commit(tmp: Path, path: Path) -> None:
        """Rename a finished stream's temporary file ``tmp`` over ``path`` (only a regular file or a new path)."""
        check_replaceable(path)
        os.replace(tmp, path)


class _Writer:
    """Writes files under ``out`` unless unchanged; records what it wrote for the manifest."""

    def __init__(self, out: Path, previous: dict) -> None:
        self.out, self.previous, self.digests = out, previous, {}
        self._code = hashlib.sha256(Path(__file__).with_name("report.py").read_bytes()).hexdigest()

    def file(self, rel: str, digest: str, write) -> str:
        """Write ``out/rel`` with ``write(path)`` unless it already holds ``digest``; returns ``rel``."""
        digest = hashlib.sha256((digest + self._code).encode()).hexdigest()
        if _unchanged(self.out, rel, digest, self.previous):
            sha = self.previous["digests"][rel].get("sha256")
            self.digests[rel] = {"data": digest, **_file_state(self.out / rel),
                                 "sha256": sha if isinstance(sha, str) else _sha256(self.out / rel)}
        else:
            write(self.out / rel)
            self.record(rel, data=digest)
        return rel

    def record(self, rel: str, **entry) -> None:
        """Record the state and SHA-256 of the file ``out/rel`` just written."""
        self.digests[rel] = {**entry, **_file_state(self.out / rel), "sha256": _sha256(self.out / rel)}


def _versions(previous: dict) -> dict:
    """Python, the platform and the packages this run used, from the loaded modules (no package metadata to
    parse). ``matplotlib`` is the version that drew the figures: this run's if it drew one, else the one the
    previous manifest names (the figures on disk are unchanged). The design stack's versions (scipy, control,
    slycot) are each design's own, in its entry: the versions that made it, which its cache keeps."""
    u = platform.uname()
    libc = "".join(platform.libc_ver())
    out = {"python": platform.python_version(),
           "platform": f"{u.system}-{u.release}-{u.machine}" + (f"-with-{libc}" if libc else "")}
    for name in ("piezobench", "numpy", "fmpy", "pandas", "matplotlib"):
        out[name] = getattr(sys.modules.get(name), "__version__", None)
    before = previous.get("versions") if isinstance(previous.get("versions"), dict) else {}
    if out["matplotlib"] is None and isinstance(before.get("matplotlib"), str):
        out["matplotlib"] = before["matplotlib"]
    return out


def source_revision(where: Path | None = None) -> dict:
    """The git commit of the code that ran and whether its tree had changes, for the manifest.

    Parameters
    ----------
    where : pathlib.Path, optional
        A folder of the checkout (default: the one this module is in).

    Returns
    -------
    dict
        ``commit`` (40 hex digits) and ``dirty`` (bool), both None when they cannot be known; then ``note``
        says why (no git, not a git checkout, git took longer than
        :data:`~piezobench.defaults.GIT_TIMEOUT_S`). Never raises.
    """
    import subprocess
    where = Path(__file__).resolve().parent if where is None else where

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True, check=True,
                              timeout=D.GIT_TIMEOUT_S, stdin=subprocess.DEVNULL).stdout
    try:
        git("ls-files", "--error-unmatch", "--", ".")  # a folder git tracks, not one inside some other checkout
        commit = git("rev-parse", "--verify", "HEAD").strip()
        dirty = bool(git("status", "--porcelain", "--untracked-files=no").strip())
    except FileNotFoundError:
        return {"commit": None, "dirty": None, "note": "git not found"}
    except subprocess.TimeoutExpired:
        return {"commit": None, "dirty": None, "note": f"git took longer than {D.GIT_TIMEOUT_S:g} s"}
    except (subprocess.CalledProcessError, OSError):
        return {"commit": None, "dirty": None, "note": "not a git checkout"}
    return {"commit": commit, "dirty": dirty}


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _sha256(path: Path) -> str:
    with open(path, "rb") as handle:  # in chunks: a streamed run's CSV may be far larger than memory wants
        return hashlib.file_digest(handle, "sha256").hexdigest()


# --------------------------------------------------------------------------------------------------
# the write stage
# --------------------------------------------------------------------------------------------------


def _merged_summary(out: Path, summary: pd.DataFrame, previous: dict) -> pd.DataFrame:
    """This run's rows and the earlier rows of scenarios this run did not rerun (read from the summary the
    earlier manifest lists, only if it is the file that manifest recorded), sorted by scenario name (each
    scenario's controllers in their order): the same table whatever order the scenarios were run in."""
    return _merge(out, summary, previous).sort_values("scenario", kind="stable", ignore_index=True)


def _merge(out: Path, summary: pd.DataFrame, previous: dict) -> pd.DataFrame:
    names = set(summary["scenario"])
    kept = {s["name"] for s in previous.get("scenarios", [])} - names
    entry = previous.get("digests", {}).get(SUMMARY, {})
    path = _regular_inside(out, SUMMARY)
    if kept and (path is None or entry.get("sha256") != _sha256(path)):
        _warn(f"{out / SUMMARY}: not the file {out / MANIFEST} lists; the rows of {', '.join(sorted(kept))} "
              "are not kept")
        return summary
    try:
        earlier = pd.read_csv(path, dtype={"scenario": str, "controller": str}) if kept else None
    except (OSError, ValueError, pd.errors.ParserError):
        earlier = None
    if earlier is None or "scenario" not in earlier:
        return summary
    earlier = earlier[earlier["scenario"].isin(kept)].copy()
    for column in summary.columns:  # the file is untrusted: a column that is numeric now is read as a number
        if column in earlier and pd.api.types.is_numeric_dtype(summary[column]) \
                and not pd.api.types.is_bool_dtype(summary[column]):
            earlier[column] = pd.to_numeric(earlier[column], errors="coerce")
    return pd.concat([earlier, summary], ignore_index=True) if len(earlier) else summary


def write(folder: OutputFolder, scenarios, runs, summary: pd.DataFrame, designs: dict, jobs: int,
          progress=None) -> list[str]:
    """Write the results of ``runs`` into ``folder``; returns the files of this run (relative paths).

    ``progress`` (a callable, or None) gets one line per file group as it goes: ``time series n/N``,
    ``plots n/N``, then ``summary, report and manifest``.

    Raises
    ------
    OutputError
        When the disk is full or a file cannot be written (nothing half-written is left).
    """
    try:
        return _write(folder.path, scenarios, runs, summary, designs, jobs, progress or (lambda message: None))
    except OSError as exc:
        where = exc.filename or folder.path
        if exc.errno == errno.ENOSPC:
            raise OutputError(f"{where}: the disk is full (ENOSPC); no result file was left half-written") from exc
        raise OutputError(f"{where}: cannot write the results ({exc.strerror or exc})") from exc


def _write(out: Path, scenarios, runs, summary, designs, jobs, say) -> list[str]:
    from piezobench.testbench import report
    from piezobench.testbench.claims import claims_section
    from piezobench.testbench.scoring import score_params, steady_window

    previous = _previous_manifest(out)
    writer = _Writer(out, previous)
    files: dict[str, list[str]] = {sc.name: [] for sc in scenarios}
    digests, notes = {}, []
    for done, run in enumerate(runs, 1):
        say(f"time series {done}/{len(runs)}: runs/{run.label}.csv")
        # a streamed run's digest was computed while its CSV was written (its series holds only the
        # steady-state window, or nothing); without its temporary file (run without an output folder,
        # or written already) it has no CSV to write
        digests[run.label] = run.digest if run.streamed else frame_digest(run.series)
        every = run.scenario.output.decimate
        if run.scenario.output.time_series == "none" or (run.streamed and run.csv_tmp is None):
            continue
        key = digests[run.label] + (f"|every {every} samples" if every > 1 else "")
        if run.streamed:  # the temporary file is used up: renamed, or removed if the file holds its content
            rel = writer.file(f"runs/{run.label}.csv", key, lambda path, tmp=run.csv_tmp: CsvStream.commit(tmp, path))
            run.csv_tmp.unlink(missing_ok=True)
            run.csv_tmp = None
        else:
            rel = writer.file(f"runs/{run.label}.csv", key,
                              lambda path, df=run.series if every == 1 else run.series.iloc[::every]:
                              write_csv_atomic(df, path))
        files[run.scenario.name].append(rel)

    for done, sc in enumerate(scenarios, 1):
        say(f"plots {done}/{len(scenarios) + len(designs)}: {sc.name}")
        series = {run.controller: run.series for run in runs if run.scenario is sc}
        title = sc.description or sc.name
        key = "|".join(digests[f"{sc.name}__{name}"] for name in series) + title
        if any(df is None for df in series.values()):
            notes.append(f"{sc.name}: no time plot. Its runs were longer than the runner keeps in memory, so "
                         "they were scored while they ran and only the scores were kept; the time series are "
                         "in runs/ (unless [output] time_series = \"none\").")
            continue
        if sc.command.is_periodic:
            window = steady_window(score_params(sc), sc.duration_s)
            for kind, plot in (("tracking", report.plot_tracking), ("loops", report.plot_loops)):
                files[sc.name].append(writer.file(
                    f"{sc.name}_{kind}.png", f"{kind}|{key}|{window}",
                    lambda path, plot=plot: plot(series, path, window, title=title)))
        else:
            band_pct = sc.scoring.settling_band_pct
            settling_s = {run.controller: run.row["settling_time_s"] for run in runs if run.scenario is sc}
            files[sc.name].append(writer.file(
                f"{sc.name}_step.png", f"step|{key}|{band_pct!r}|{sorted(settling_s.items())}",
                lambda path: report.plot_step(series, path, title, sc.command, band_pct, settling_s)))
    figure_of_design = {}  # design key -> its robustness figure (named by the key: stable across reruns)
    for i, d in enumerate(designs.values(), 1):
        say(f"plots {len(scenarios) + i}/{len(scenarios) + len(designs)}: robustness of design {i}")
        f_hz, curves = d.robustness
        figure_of_design[d.key] = writer.file(
            f"robustness_{d.key}.png", f"robustness|{d.key}",
            lambda path, f_hz=f_hz, curves=curves: report.plot_robustness(f_hz, curves, path))

    say("summary, report and manifest")
    merged = _merged_summary(out, summary, previous)
    report.write_summary(merged, out)
    writer.record(SUMMARY)
    earlier = {s["name"]: s for s in previous.get("scenarios", [])}
    kept = set(merged["scenario"]) - set(files)  # scenarios of earlier runs whose rows were kept
    design_of = {run.scenario.name: f"{run.design.key}-{run.truth.key}" for run in runs}  # DesignReport.key
    entries = {name: earlier[name] for name in kept}
    entries.update({sc.name: {"name": sc.name, "file": str(sc.source), "sha256": sc.scenario_hash,
                              "sensor_seed": sc.sensor.seed, "design_seed": sc.plant.design.seed,
                              "flags": list(sc.flags), "files": files[sc.name], "design": design_of[sc.name]}
                    for sc in scenarios})
    entries = [entries[name] for name in dict.fromkeys(merged["scenario"])]  # in the summary's order (by name)
    # the folder's designs: this run's, and the kept scenarios' from the earlier manifest (with their figure)
    now = {d.key: {"key": d.key, "plant": asdict(d.plant), **d.report, "figure": figure_of_design[d.key]}
           for d in designs.values()}
    before = {d["key"]: d for d in previous.get("designs", []) if report.is_design_report(d)}
    folder_designs = {}
    for key in dict.fromkeys(e.get("design") for e in entries):
        if key in now or key in before:
            folder_designs[key] = now.get(key) or before[key]
    if any("design" not in e for e in entries):  # kept from a manifest before designs were recorded per scenario
        folder_designs.update({key: d for key, d in before.items() if key not in folder_designs})
    plots = {}  # every scenario's figures in the folder, then the designs' (in the summary's order)
    for e in entries:
        for rel in e["files"]:
            if rel.endswith(".png") and _safe_relative(rel) == rel and _regular_inside(out, rel) is not None:
                plots[f"{e['name']}: {Path(rel).stem.split('_')[-1]}"] = out / rel
    for i, d in enumerate(folder_designs.values(), 1):
        rel = _safe_relative(d.get("figure"))
        if rel and _regular_inside(out, rel) is not None:
            plots[f"robustness (design {i})"] = out / rel
    report.write_report_md(merged, plots, out, notes=notes, designs=list(folder_designs.values()),
                           claims=claims_section(merged, {e["name"]: e.get("sha256") for e in entries}))
    writer.record("report.md")

    kept_figures = {d["figure"] for key, d in folder_designs.items() if key not in now and "figure" in d}
    kept_digests = {rel: v for rel, v in previous.get("digests", {}).items()
                    if rel in kept_figures or any(rel in e["files"] for e in entries if e["name"] not in files)}
    manifest = {
        "complete": True,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": sys.argv,
        "versions": _versions(previous),
        "source": source_revision(),
        "jobs": jobs,
        "scenarios": entries,
        "fmus": [{"path": str(p), "sha256": _sha256(p)} for p in sorted({run.fmu_path for run in runs})],
        "designs": list(folder_designs.values()),
        "files": sorted({SUMMARY, "report.md", *(d["figure"] for d in folder_designs.values() if "figure" in d),
                         *(f for e in entries for f in e.get("files", []))}),
        "digests": {**kept_digests, **writer.digests},
    }
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=2, default=_json_default))

    for name in files:  # files an earlier run wrote for the scenarios rerun now, not written again
        remove_stale(out, earlier.get(name, {}).get("files", []), set(manifest["files"]))
    figures = [f for f in previous.get("files", []) if f.startswith("robustness_") and f.endswith(".png")] \
        if _is_files(previous.get("files")) else []
    remove_stale(out, figures, set(manifest["files"]))  # the figures of designs no scenario of the folder uses
    return manifest["files"]


def read_result_set(out_dir: str | Path) -> dict[str, Path]:
    """The result files of ``out_dir`` a reader can trust: those its complete manifest lists, each still
    the file recorded there (same SHA-256).

    The manifest is written last, marked ``"complete": true``: a write stage that stopped part-way left
    the previous manifest, and the files it had replaced by then no longer match it.

    Returns
    -------
    dict
        Relative path -> path, for every listed file that matches (``manifest.json`` itself included);
        empty when there is no complete manifest.
    """
    out = Path(out_dir)
    previous = _previous_manifest(out)
    if not previous:
        return {}
    found = {MANIFEST: out / MANIFEST}
    for rel, entry in previous["digests"].items():
        path = _regular_inside(out, rel) if _safe_relative(rel) == rel else None
        if path is not None and entry.get("sha256") == _sha256(path):
            found[rel] = path
    return found


def remove_stale(out: Path, listed: list, keep: set) -> None:
    """Remove the files an earlier manifest ``listed`` (untrusted) that are not in ``keep``: only plain
    relative paths to regular files inside ``out``, reached without a symbolic link."""
    for rel in listed:
        rel = _safe_relative(rel)
        path = _regular_inside(out, rel) if rel and rel not in keep else None
        if path is not None:
            path.unlink()
