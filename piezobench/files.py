"""Files: reading those the user names (only regular files, of bounded size, never a device or a FIFO), reading
back a JSON object a run wrote (untrusted: anything else is "not ours"), and telling whether the process that
left a working folder behind still runs."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

__all__ = ["MAX_INPUT_BYTES", "process_alive", "read_json_object", "read_user_file"]

#: Largest scenario, data or command file read, bytes (a 20 kHz command of an hour as CSV is ~2 GB;
#: 64 MiB holds about 40 minutes of a 1 kHz CSV command, far more than any scenario needs).
MAX_INPUT_BYTES = 64 * 2**20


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
    # O_NONBLOCK: opening a FIFO must not wait for a writer; the type check below then refuses it
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a folder" if stat.S_ISDIR(info.st_mode) else "not a regular file (a device, FIFO or socket)"
            raise OSError(0, kind, str(path))
        if info.st_size > max_bytes:
            raise OSError(0, f"a file of {info.st_size} bytes, larger than the {max_bytes}-byte limit", str(path))
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise OSError(0, f"a file larger than the {max_bytes}-byte limit", str(path))
    return data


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
