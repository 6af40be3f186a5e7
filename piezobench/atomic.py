"""Atomic file writes: readers see the old file or the complete new one, never a partial file.

Each writer writes a temporary file in the target's folder (``.<name>.<random>.tmp``, created with
mode 0666 minus the umask, i.e. 0644 under the default umask, as :func:`open` would), flushes and
fsyncs it, then renames it over the target with :func:`os.replace`. On any error the temporary file
is removed and the old target is left untouched.

Only a regular file or a new path is ever replaced: a target that exists as anything else (a
directory, a symbolic link, a character or block device such as ``/dev/null``, a FIFO, a socket)
raises :class:`NotRegularFileError`, an :class:`OSError` (so one ``except OSError`` handles it
together with a full disk or a missing permission), before anything is written. The target is
checked when the temporary file is created and again just before the rename.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["NotRegularFileError", "check_replaceable", "save_figure_atomic", "write_bytes_atomic",
           "write_csv_atomic", "write_text_atomic"]

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISLNK, "a symbolic link"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"))


class NotRegularFileError(OSError):
    """The target of a write exists and is not a regular file (``errno`` EISDIR for a directory, else EEXIST)."""


def check_replaceable(path: str | Path) -> Path:
    """Refuse a target that exists and is not a regular file.

    Parameters
    ----------
    path : str or pathlib.Path
        The file about to be written (the last component is not followed if it is a link).

    Returns
    -------
    pathlib.Path
        ``path``, if it does not exist or is a regular file.

    Raises
    ------
    NotRegularFileError
        ``path`` is a directory, a symbolic link, a device, a FIFO or a socket.
    """
    target = Path(path)
    try:
        mode = os.lstat(target).st_mode
    except FileNotFoundError:
        return target
    if stat.S_ISREG(mode):
        return target
    kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
    code = errno.EISDIR if stat.S_ISDIR(mode) else errno.EEXIST
    raise NotRegularFileError(code, f"refusing to replace {kind}: only a regular file or a new path is written",
                              str(target))


@contextlib.contextmanager
def _atomic_open(path: str | Path, mode: str, **open_kwargs: Any) -> Iterator[IO]:
    """Open a temporary file next to ``path``; replace ``path`` with it on success, remove it on error."""
    target = check_replaceable(path)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with open(fd, mode, **open_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        check_replaceable(target)  # again: the target may have changed while the data was written
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` (whose folder must exist) atomically; returns the path."""
    with _atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically, newlines as ``\\n``, in ``encoding``; returns the path."""
    with _atomic_open(path, "w", encoding=encoding, newline="\n") as handle:
        handle.write(text)
    return Path(path)


def write_csv_atomic(df: Any, path: str | Path, **to_csv_kwargs: Any) -> Path:
    """Write the pandas DataFrame ``df`` as CSV atomically; ``to_csv_kwargs`` go to ``DataFrame.to_csv``
    (default ``index=False``). Returns the path."""
    to_csv_kwargs.setdefault("index", False)
    with _atomic_open(path, "w", encoding="utf-8", newline="") as handle:
        df.to_csv(handle, **to_csv_kwargs)
    return Path(path)


def save_figure_atomic(fig: Any, path: str | Path, **savefig_kwargs: Any) -> Path:
    """Save the matplotlib figure ``fig`` atomically, in the format of the suffix unless ``format`` is
    given; ``savefig_kwargs`` go to ``Figure.savefig``. Returns the path."""
    savefig_kwargs.setdefault("format", Path(path).suffix.lstrip(".") or "png")
    with _atomic_open(path, "wb") as handle:
        fig.savefig(handle, **savefig_kwargs)
    return Path(path)
