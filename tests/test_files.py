"""Outputs are whole files or nothing, and nothing but the file asked for is touched.

Every node here is made by the test in its own temporary folder (mknod, mkfifo): as
root, a rename over the machine's own /dev/null would replace it with a regular file
and break every later process, so no test points at it.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import threading

import pytest

from tmd.files import OutputError, atomic_path, atomic_write, check_output, write_json

ROOT_ONLY = pytest.mark.skipif(os.geteuid() != 0, reason="mknod needs root")


def _node(tmp_path, name, major, minor):
    path = tmp_path / name
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(major, minor))
    return path


def _is_chr(path, major, minor):
    st = os.lstat(path)
    return stat.S_ISCHR(st.st_mode) and (os.major(st.st_rdev), os.minor(st.st_rdev)) == (major,
                                                                                        minor)


def test_a_new_file_and_a_replaced_file_are_whole(tmp_path):
    target = tmp_path / "out.json"
    atomic_write(target, "one")
    assert target.read_text() == "one"
    os.chmod(target, 0o600)
    atomic_write(target, b"two")
    assert target.read_text() == "two"
    assert stat.S_IMODE(os.stat(target).st_mode) == 0o600  # an existing file keeps its mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_an_error_inside_leaves_the_old_file_and_no_temporary_file(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("stopped")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


@ROOT_ONLY
def test_a_null_device_is_written_through_and_stays_a_device(tmp_path):
    null = _node(tmp_path, "null", 1, 3)
    atomic_write(null, "x" * 100_000)
    write_json(null, {"a": 1})
    assert _is_chr(null, 1, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["null"]


@ROOT_ONLY
@pytest.mark.parametrize("major,minor", [(1, 5), (1, 8), (10, 130)])  # zero, random, watchdog
def test_another_device_is_refused_in_one_line_and_not_opened(tmp_path, major, minor):
    dev = _node(tmp_path, "dev", major, minor)
    with pytest.raises(OutputError, match=r"dev: is a device .* not a file"):
        atomic_write(dev, "x")
    with pytest.raises(OutputError, match=r"--json .*dev: is a device"):
        check_output(dev)
    assert _is_chr(dev, major, minor)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dev"]


def test_a_fifo_with_a_reader_gets_the_bytes_and_stays_a_fifo(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got = {}

    def read():
        with open(fifo, "rb") as f:
            got["data"] = f.read()

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for _ in range(200):  # the reader's open() waits for a writer; give it the time
            try:
                atomic_write(fifo, b"hello")
                break
            except OutputError as exc:
                assert "no process reads" in str(exc)
                threading.Event().wait(0.01)
    finally:
        reader.join(10)
    assert got["data"] == b"hello"
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_a_fifo_nobody_reads_is_refused_at_once(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="a FIFO that no process reads"):
        atomic_write(fifo, "x")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_a_symlink_is_followed_and_stays_a_link(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    atomic_write(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new"
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "made.json")
    atomic_write(dangling, "made")
    assert dangling.is_symlink() and (tmp_path / "made.json").read_text() == "made"


def test_a_folder_a_socket_and_a_missing_folder_are_refused(tmp_path):
    import socket

    with pytest.raises(OutputError, match="is a folder"):
        atomic_write(tmp_path, "x")
    with pytest.raises(OutputError, match="does not exist"):
        atomic_write(tmp_path / "nope" / "x.json", "x")
    sock = tmp_path / "s"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(sock))
        with pytest.raises(OutputError, match="is a socket"):
            atomic_write(sock, "x")
    with pytest.raises(OutputError, match="an empty name"):
        check_output("")


def test_a_long_legal_name_fits_and_errors_name_the_users_path(tmp_path):
    name = "a" * 250 + ".json"  # 255 bytes: the longest name a folder takes
    atomic_write(tmp_path / name, "x")
    assert (tmp_path / name).read_text() == "x"
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        if os.geteuid() == 0:  # root writes anyway: a full or read-only file system is
            return              # the case, tested with the commands
        with pytest.raises(OutputError) as err:
            atomic_write(ro / "x.json", "x")
        assert str(ro / "x.json") in str(err.value) and ".tmp" not in str(err.value)
    finally:
        os.chmod(ro, 0o700)


def test_dev_stdout_is_the_process_standard_output(tmp_path):
    """`--json /dev/stdout > file`: the JSON follows what was printed, in the shell's file
    (a rename would have replaced the file the process's output goes to)."""
    out = tmp_path / "out.txt"
    code = ("import sys; from tmd.files import write_json; print('first'); "
            "write_json('/dev/stdout', {'a': 1}); print('last')")
    with open(out, "w") as f:
        subprocess.run([sys.executable, "-c", code], stdout=f, check=True)
    assert out.read_text().split() == ["first", "{", '"a":', "1", "}", "last"]
