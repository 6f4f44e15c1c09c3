"""Writing outputs safely: whole files or nothing, and nothing but the file asked for.

An output (a JSON report, a viewing copy, a recorded run) is written to a temporary file
beside its target and renamed over it, so that a reader never sees half a file and an
interrupted write leaves the old file as it was. What the target is decides how:

- a regular file, or a name that does not exist yet: replaced by rename (an existing
  file keeps its permissions; a new one gets those ``open(path, "w")`` would give);
- a symbolic link: followed, and its target replaced; the link stays a link;
- ``/dev/stdout``, ``/dev/stderr``, ``/dev/fd/N`` or ``/proc/self/fd/N``: written to that
  file descriptor, as the user means them (``--json /dev/stdout > x`` appends to x);
- ``/dev/null`` or a terminal (a character device of those kinds), or a FIFO that a
  process reads: written through, never replaced;
- anything else that is not a regular file (another device, a socket, a folder, a FIFO
  that nobody reads): refused with :class:`OutputError`, naming the path.

As root, renaming over ``/dev/null`` would replace the machine's null device with a
regular file; this module never renames over anything but a regular file.

Functions
---------

- :func:`atomic_path` -- a temporary path to write, published over the target on success;
- :func:`atomic_write` -- write bytes or text to a target;
- :func:`write_json` -- write an object as strict JSON ('-': standard output);
- :func:`plain` -- numpy values as plain numbers and lists, non-finite values as None;
- :func:`check_output` -- refuse an output that cannot be written, before the work is done;
- :exc:`OutputError` -- an output path that cannot be written, named as the user gave it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import re
import stat
import sys
import tempfile
from pathlib import Path

from .errors import TmdError

__all__ = ["OutputError", "atomic_path", "atomic_write", "write_json", "plain", "check_output"]

#: The longest part of the target's name kept in a temporary file's name: with the dot,
#: mkstemp's 8 random characters and ".tmp" the name stays far below 255 bytes.
_TMP_STEM = 96
#: Character devices written through: /dev/null (1, 3) and terminals (tty 4, 5;
#: Unix98 pseudo-terminals 136-143). Other devices (a watchdog arms when it is opened,
#: a disk is overwritten) are refused.
_NULL = (1, 3)
_TTY_MAJORS = {4, 5, *range(136, 144)}
_FD_PATH = re.compile(r"/dev/(stdout|stderr)|/dev/fd/(\d+)|/proc/(self|thread-self|\d+)/fd/(\d+)")


class OutputError(TmdError, OSError):
    """An output path that cannot be written (a folder, a device, a socket, a missing
    folder); the message names the path as the user gave it (and is the whole text:
    no "[Errno n]" before it)."""

    def __str__(self) -> str:
        return self.strerror if self.strerror else super().__str__()


#: FIFOs whose reader :func:`check_output` found, kept open for the write: closing the
#: probe would hand the reader an end of file before the data.
_PROBED: dict[str, int] = {}


def _fd_of(path: Path) -> int | None:
    """The file descriptor `path` names (``/dev/stdout``, ``/dev/fd/3``...), following
    symbolic links to one, or None."""
    p = os.path.abspath(path)
    for _ in range(40):  # the kernel's own limit on a chain of links
        m = _FD_PATH.fullmatch(p)
        if m:
            if m.group(1):
                return 1 if m.group(1) == "stdout" else 2
            if m.group(2):
                return int(m.group(2))
            if m.group(3) in ("self", "thread-self") or int(m.group(3)) == os.getpid():
                return int(m.group(4))
            return None
        if not os.path.islink(p):
            return None
        p = os.path.normpath(os.path.join(os.path.dirname(p), os.readlink(p)))
    return None


def _kind(path: Path, real: Path) -> str:
    """How `real` (the target of the user's `path`) is written: "file" (by rename) or
    "through"; OutputError for what is neither."""
    try:
        st = os.stat(real)
    except FileNotFoundError:
        if not real.parent.is_dir():
            raise OutputError(errno.ENOENT, f"cannot write {path}: folder {real.parent} does "
                              f"not exist") from None
        return "file"
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot write {path}: {exc.strerror}") from None
    mode = st.st_mode
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISDIR(mode):
        raise OutputError(errno.EISDIR, f"cannot write {path}: is a folder; give the name of "
                          f"a file")
    if stat.S_ISFIFO(mode):
        return "through"
    if stat.S_ISCHR(mode):
        dev = (os.major(st.st_rdev), os.minor(st.st_rdev))
        if dev == _NULL or dev[0] in _TTY_MAJORS:
            return "through"
        raise OutputError(errno.EPERM, f"cannot write {path}: is a device ({dev[0]}, {dev[1]}), "
                          f"not a file; give the name of a file (or /dev/null)")
    what = "a socket" if stat.S_ISSOCK(mode) else "a block device" if stat.S_ISBLK(mode) \
        else "not a regular file"
    raise OutputError(errno.EPERM, f"cannot write {path}: is {what}; give the name of a file")


def _write_fd(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _write_through(path: Path, real: Path, data: bytes) -> None:
    """Write `data` into the FIFO or device `real` without replacing it; a FIFO that no
    process reads is refused (opening it would wait for a reader for ever)."""
    fd = _PROBED.pop(str(real), None)
    if fd is None:
        fd = _open_through(path, real)
    try:
        os.set_blocking(fd, True)
        _write_fd(fd, data)
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot write {path}: {exc.strerror}") from None
    finally:
        os.close(fd)


def _open_through(path: Path, real: Path) -> int:
    """A descriptor to write the FIFO or device `real`; a FIFO without a reader is refused
    (opening it to write would wait for one for ever)."""
    try:
        return os.open(real, os.O_WRONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ENXIO:
            raise OutputError(exc.errno, f"cannot write {path}: a FIFO that no process reads")\
                from None
        raise OutputError(exc.errno, f"cannot write {path}: {exc.strerror}") from None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _named(exc: OSError, path: Path, tmp: Path) -> OSError:
    """`exc` (from writing `tmp`) as an error that names the user's `path`."""
    if isinstance(exc, OutputError):
        return exc
    return OutputError(exc.errno, f"cannot write {path}: {exc.strerror or exc}")


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path to write; when the block ends without an error, what was
    written there becomes `path` (see the module's rules), else it is removed and
    `path` is untouched.

    Parameters
    ----------
    path : str or path
        The target.

    Yields
    ------
    Path
        The temporary file to write: beside the target for a regular file, in the
        temporary folder for what is written through.

    Raises
    ------
    OutputError
        If `path` cannot be written (see the module's rules); an OSError from writing
        the temporary file is raised as an OutputError naming `path`.
    """
    path = Path(path)
    fd = _fd_of(path)
    real = path if fd is not None else Path(os.path.realpath(path))
    kind = "fd" if fd is not None else _kind(path, real)
    folder = real.parent if kind == "file" else Path(tempfile.gettempdir())
    try:
        handle, name = tempfile.mkstemp(dir=folder, prefix=f".{real.name[:_TMP_STEM]}.",
                                        suffix=".tmp")
        os.close(handle)
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot write {path}: {exc.strerror}") from None
    tmp = Path(name)
    try:
        try:
            yield tmp
        except OSError as exc:  # writing the temporary file (a full disk: at its close,
            # with no file name), named by the user's path
            if exc.filename is None or Path(exc.filename) == tmp:
                raise _named(exc, path, tmp) from None
            raise
        try:
            if kind == "file":
                try:
                    mode = stat.S_IMODE(os.stat(real).st_mode)
                except FileNotFoundError:
                    mode = 0o666 & ~_umask()
                os.chmod(tmp, mode)
                os.replace(tmp, real)
            elif kind == "fd":
                for stream in (sys.stdout, sys.stderr):  # what was printed comes first
                    with contextlib.suppress(Exception):
                        stream.flush()
                try:
                    _write_fd(fd, tmp.read_bytes())
                except OSError as exc:
                    raise OutputError(exc.errno, f"cannot write {path}: {exc.strerror}") \
                        from None
            else:
                _write_through(path, real, tmp.read_bytes())
        except OSError as exc:
            raise _named(exc, path, tmp) from None
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path, data: bytes | str) -> None:
    """Write `data` (bytes, or text as UTF-8) to `path` whole or not at all (see
    :func:`atomic_path`).

    Parameters
    ----------
    path : str or path
        The target.
    data : bytes or str
        What to write; text is encoded as UTF-8.

    Raises
    ------
    OutputError
        If `path` cannot be written.
    """
    with atomic_path(path) as tmp:
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())


def check_output(path, option: str = "--json") -> None:
    """Refuse an output that cannot be written, before any work is done: a folder, a
    missing folder, a device or socket (see the module's rules). ``None`` and ``"-"``
    (standard output) pass.

    Parameters
    ----------
    path : str or path or None
        The output the command will write.
    option : str, optional
        The command-line option that gave `path`, for the message.

    Raises
    ------
    OutputError
        If `path` is an empty name or cannot be written; the message names `option`.
    """
    if path is None or str(path) == "-":
        return
    if str(path) == "":
        raise OutputError(errno.ENOENT, f"{option}: an empty name; give the name of a file")
    path = Path(path)
    if _fd_of(path) is not None:
        return
    real = Path(os.path.realpath(path))
    try:
        kind = _kind(path, real)
        if kind == "through" and stat.S_ISFIFO(os.stat(real).st_mode) and \
                str(real) not in _PROBED:  # its reader must be there now, not after the run
            _PROBED[str(real)] = _open_through(path, real)
    except OutputError as exc:
        raise OutputError(exc.errno, f"{option} {str(exc).removeprefix('cannot write ')}") \
            from None


def plain(obj):
    """`obj` with numpy arrays and scalars as plain lists and numbers, and every
    value that is not finite (NaN where a set is unstable, no response) as None,
    so that it is strict JSON.

    Parameters
    ----------
    obj : object
        Dicts, lists, tuples, numpy arrays and scalars, numbers and other values, nested.

    Returns
    -------
    object
        Dicts (with keys as strings) and lists of plain values; other values as they are.

    Examples
    --------
    >>> import numpy as np
    >>> plain({"J": np.array([0.5, np.nan]), 1: (np.float64(2.0),)})
    {'J': [0.5, None], '1': [2.0]}
    """
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path, obj) -> None:
    """Write `obj` as strict JSON to `path` ('-' for standard output), whole or not at
    all; values that are not finite are written as null.

    Parameters
    ----------
    path : str or path
        The target, or ``"-"`` for standard output.
    obj : object
        What to write, made plain by :func:`plain`.

    Raises
    ------
    OutputError
        If `path` cannot be written.
    """
    text = json.dumps(plain(obj), indent=1, allow_nan=False) + "\n"
    if str(path) == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    atomic_write(path, text)
