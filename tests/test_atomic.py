"""piezobench.atomic: complete files or none, usual permissions, and only regular files replaced."""

from __future__ import annotations

import errno
import os
import socket
import stat

import pytest

from piezobench.atomic import (NotRegularFileError, check_replaceable, write_bytes_atomic,
                               write_text_atomic)


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_new_and_replaced_files_get_the_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        new = write_text_atomic(tmp_path / "a.txt", "one\n")
        assert new.read_text() == "one\n" and _mode(new) == 0o644
        write_bytes_atomic(new, b"two")  # replacing a regular file
        assert new.read_bytes() == b"two" and _mode(new) == 0o644
        os.umask(0o077)
        assert _mode(write_bytes_atomic(tmp_path / "b", b"")) == 0o600
    finally:
        os.umask(old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b"]  # no temporary left


def test_a_directory_named_as_the_file_is_refused(tmp_path):
    target = tmp_path / "out.csv"
    target.mkdir()
    with pytest.raises(NotRegularFileError, match="directory") as e:
        write_text_atomic(target, "x")
    assert isinstance(e.value, OSError) and e.value.errno == errno.EISDIR
    assert target.is_dir() and list(tmp_path.iterdir()) == [target]


def test_a_fifo_a_socket_and_a_symlink_are_refused(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "elsewhere")
    sock_path = tmp_path / "sock"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(sock_path))
        for target, kind in ((fifo, "FIFO"), (link, "symbolic link"), (sock_path, "socket")):
            with pytest.raises(NotRegularFileError, match=kind) as e:
                write_bytes_atomic(target, b"x")
            assert e.value.errno == errno.EEXIST and e.value.filename == str(target)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and link.is_symlink()
    assert not (tmp_path / "elsewhere").exists()
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".tmp"]


def test_a_device_is_refused_before_anything_is_written():
    # as root the rename would have replaced /dev/null with a regular file
    with pytest.raises(NotRegularFileError, match="character device"):
        write_bytes_atomic("/dev/null", b"x")
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)
    assert not [n for n in os.listdir("/dev") if n.startswith(".null.")]


def test_check_replaceable_accepts_new_paths_and_regular_files(tmp_path):
    assert check_replaceable(tmp_path / "new") == tmp_path / "new"
    (tmp_path / "f").write_text("")
    assert check_replaceable(tmp_path / "f") == tmp_path / "f"
