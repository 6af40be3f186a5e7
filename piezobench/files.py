"""Files: reading those the user names (only regular files, of bounded size, never a device or a FIFO), checking
the names of paths to write (each name within the file system's limit), reading back a JSON object a run wrote
(untrusted: anything else is "not ours"), and telling whether the process that left a working folder behind still
runs."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

from piezobench import defaults as D

__all__ = ["MAX_INPUT_BYTES", "check_regular_file", "long_name", "process_alive", "read_json_object",
           "read_user_file"]

#: Largest scenario, data or command file read, bytes (a 20 kHz command of an hour as CSV is ~2 GB;
#: 64 MiB holds about 40 minutes of a 1 kHz CSV command, far more than any scenario needs).
MAX_INPUT_BYTES = 64 * 2**20


def _open_regular(path: str | Path, max_bytes: int) -> int:
    """A read-only descriptor of ``path`` if it is a regular file of at most ``max_bytes`` (else OSError)."""
    # O_NONBLOCK: opening a FIFO must not wait for a writer; the type check below then refuses it
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a folder" if stat.S_ISDIR(info.st_mode) else "not a regular file (a device, FIFO or socket)"
            raise OSError(0, kind, str(path))
        if info.st_size > max_bytes:
            raise OSError(0, f"a file of {info.st_size} bytes, larger than the {max_bytes}-byte limit", str(path))
    except BaseException:
        os.close(fd)
        raise
    return fd


def check_regular_file(path: str | Path, max_bytes: int = MAX_INPUT_BYTES) -> None:
    """Refuse anything but a readable regular file of at most ``max_bytes``, without reading it (for a file a
    library then opens itself, such as a user's FMU: a FIFO would block it forever).

    Raises
    ------
    OSError
        As :func:`read_user_file`.
    """
    os.close(_open_regular(path, max_bytes))


def read_user_file(path: str | Path, max_bytes: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of a regular file, refusing anything else before reading it.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    max_bytes : int
        Size limit, bytes.

    Returns
    -------
    bytes

    Raises
    ------
    OSError
        With a one-line ``strerror`` for a missing or unreadable file, a folder, a device or FIFO,
        or a file larger than ``max_bytes``. Callers turn it into their own error naming the key.
    """
    fd = _open_regular(path, max_bytes)
    try:
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise OSError(0, f"a file larger than the {max_bytes}-byte limit", str(path))
    return data


def long_name(path: str | Path, reserve_bytes: int = 0) -> str | None:
    """Why the path ``path`` cannot be created for its length, or None if it can.

    Parameters
    ----------
    path : str or pathlib.Path
        A path to write (a file or folder).
    reserve_bytes : int
        Bytes the last name must leave free (a temporary file named after it, ``.<name>.<random>.tmp``:
        :data:`~piezobench.defaults.TMP_NAME_EXTRA_BYTES`).

    Returns
    -------
    str or None
        e.g. ``"a name of 300 bytes (aaaa...), expected a name of at most 255 bytes"``: a name longer than
        :data:`~piezobench.defaults.MAX_NAME_BYTES`, or a path longer than
        :data:`~piezobench.defaults.MAX_PATH_BYTES`, which the system refuses (ENAMETOOLONG).
    """
    raw = os.fsencode(path)
    if len(raw) > D.MAX_PATH_BYTES:
        return f"a path of {len(raw)} bytes, expected at most {D.MAX_PATH_BYTES} bytes"
    names = [name for name in raw.split(b"/") if name]
    for i, name in enumerate(names):
        limit = D.MAX_NAME_BYTES - (reserve_bytes if i == len(names) - 1 else 0)
        if len(name) > limit:
            shown = os.fsdecode(name[:16])
            return f"a name of {len(name)} bytes ({shown}...), expected a name of at most {limit} bytes"
    return None


def read_json_object(path: str | Path, max_bytes: int) -> tuple[dict | None, str | None]:
    """A JSON object read back from a file a run wrote (a manifest), which is untrusted input.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    max_bytes : int
        Size limit, bytes.

    Returns
    -------
    (dict or None, str or None)
        The object and None; or None and why the file is not one (None, None: there is no such file). A
        file that is not a regular file, too large, not UTF-8, not JSON, nested too deep for the parser or
        not an object is never an exception.
    """
    try:
        data = read_user_file(path, max_bytes)
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, exc.strerror or str(exc)
    try:
        found = json.loads(data.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        return None, f"not JSON ({str(exc).splitlines()[0][:80]})"
    except RecursionError:
        return None, "JSON nested too deep"
    if not isinstance(found, dict):
        return None, f"a JSON {type(found).__name__}, not an object"
    return found, None


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (a lock or working folder of a process that does not is stale)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, as another user's
        return True
    return True
