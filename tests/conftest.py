import contextlib
import fcntl
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / "data" / "params"


@pytest.fixture
def params_dir(tmp_path):
    """A writable copy of data/params."""
    dst = tmp_path / "params"
    shutil.copytree(PARAMS, dst)
    return dst


@contextlib.contextmanager
def exclusive(name):
    """Hold the lock file build/.NAME.lock: `make test` runs the suite in several
    processes (pytest-xdist), and a step that writes the tree's shared outputs must
    not run in two of them at once."""
    lock = ROOT / "build" / f".{name}.lock"
    lock.parent.mkdir(exist_ok=True)
    with open(lock, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def pipeline_built():
    """Bring the pipeline's outputs up to date (a no-op after `make`)."""
    venv = Path(sys.prefix)  # the virtual environment running the tests
    with exclusive("pipeline"):
        subprocess.run(["make", "-s", f"VENV={venv}", "all"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
    return ROOT / "build"


@pytest.fixture(scope="session")
def book_html(pipeline_built, request):
    """The book's HTML, built once per test run: under pytest-xdist the first process
    to need it builds it, and the others find the stamp of the same run."""
    from pipeline import book

    workerinput = getattr(request.config, "workerinput", None)
    run = workerinput["testrunuid"] if workerinput else f"pid-{os.getpid()}"
    stamp = ROOT / "build" / ".book-built-by"
    with exclusive("book"):
        if not (stamp.exists() and stamp.read_text() == run and book.OUTPUT.is_dir()):
            subprocess.run([sys.executable, "-m", "pipeline.book"], cwd=ROOT, check=True,
                           stdout=subprocess.DEVNULL)
            stamp.write_text(run)
    return book.OUTPUT


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder on a file system mounted read-only (a tmpfs this test mounts, as root):
    root writes through a folder's mode bits, not through a read-only mount."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs here: {made.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


@pytest.fixture
def small_disk(tmp_path):
    """A folder on a file system of 64 KiB (a tmpfs this test mounts, as root), to fill:
    what a full disk does to a command is tested on a real one."""
    folder = tmp_path / "small"
    folder.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {made.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


#: The emulated E/BOX's sync-manager watchdog in functional tests [s]. The real box's is
#: about 0.1 s of wall-clock time; on a shared 2-core machine at load 5 a test process
#: was stalled longer than that (a paced run lost the box at sample 40). Tests of what
#: a command does give the box this watchdog; the watchdog itself is tested with a
#: deliberate stall (test_ethercat.py), and timing is left to `make bench`.
SHARED_MACHINE_WATCHDOG = 2.0


@pytest.fixture
def slow_watchdog(monkeypatch):
    """Every emulated E/BOX made in this test (the CLI's too) has the watchdog
    :data:`SHARED_MACHINE_WATCHDOG`, unless a test gives it one."""
    from tmd import ethercat

    class SharedMachineMaster(ethercat.EmulatedMaster):
        def __init__(self, *args, watchdog=SHARED_MACHINE_WATCHDOG, **kwargs):
            super().__init__(*args, watchdog=watchdog, **kwargs)

    monkeypatch.setattr(ethercat, "EmulatedMaster", SharedMachineMaster)
    return SHARED_MACHINE_WATCHDOG


@pytest.fixture
def shared_machine(slow_watchdog, monkeypatch):
    """A functional test of a paced run on a shared machine: the emulated box's
    watchdog is :data:`SHARED_MACHINE_WATCHDOG`, and a run is valid whatever share of
    its cycles a busy scheduler made it miss (``EBox.run``'s `max_miss_rate` is 1
    unless the caller gives one). What the run does is tested; how punctual it was is
    `make bench`'s."""
    from tmd.ebox import loop

    paced = loop.EBox.run

    def run(self, *args, max_miss_rate=1.0, **kwargs):
        return paced(self, *args, max_miss_rate=max_miss_rate, **kwargs)

    monkeypatch.setattr(loop.EBox, "run", run)


def run_tmd(*args) -> subprocess.CompletedProcess:
    """`tmd args` in this process (``tmd.cli.main``), as a CompletedProcess with its exit
    status and output. An interpreter per call costs 2-10 s of imports on a busy
    machine; an exception propagates (a traceback fails the test)."""
    from tmd.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse: --help, usage errors
            code = exc.code
    return subprocess.CompletedProcess(["tmd", *args], code, out.getvalue(), err.getvalue())


def _signal_handlers() -> dict:
    """SIGINT's, SIGTERM's and SIGHUP's handlers, as Python sees them and as the kernel
    does (a native library can install its own with sigaction, which Python never sees)."""
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    state = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        old = ctypes.create_string_buffer(256)  # struct sigaction; its handler comes first
        libc.sigaction(int(sig), None, old)
        state[sig.name] = (signal.getsignal(sig), ctypes.c_void_p.from_buffer(old).value)
    return state


#: The handlers the test process started with (see _signals_put_back).
_SIGNALS_AT_START = _signal_handlers()


def _put_back(state: dict) -> None:
    import signal

    for name, (handler, _) in state.items():
        signal.signal(getattr(signal, name), handler)


@pytest.fixture(autouse=True)
def _signals_put_back(request):
    """A test that leaves a SIGINT or SIGTERM handler behind fails, and so does the
    first test to find one left by a fixture of a wider scope: the next test in the
    same process (one xdist worker runs many files) would lose its Ctrl-C. Both the
    handler Python knows and the one the kernel has are compared. So does a test that
    leaves the process's stop request (tmd.ebox.STOP) set."""
    found = _signal_handlers()
    if found != _SIGNALS_AT_START:
        _put_back(_SIGNALS_AT_START)
        pytest.fail(f"{request.node.nodeid} started with the signal handlers changed (by a "
                    f"fixture or an earlier file): {found} instead of {_SIGNALS_AT_START}")
    yield
    after = _signal_handlers()
    if after != found:
        _put_back(found)
        changed = {k: (found[k], after[k]) for k in found if found[k] != after[k]}
        pytest.fail(f"{request.node.nodeid} left signal handlers changed: {changed}")
    from tmd.ebox.stop import STOP

    if STOP.is_set():  # every later run in this process would abort at its first sample
        reason = STOP.reason
        STOP.clear()
        pytest.fail(f"{request.node.nodeid} left the process's stop request set ({reason})")
