import contextlib
import io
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


@pytest.fixture(scope="session")
def pipeline_built():
    """Bring the pipeline's outputs up to date (a no-op after `make`)."""
    venv = Path(sys.prefix)  # the virtual environment running the tests
    subprocess.run(["make", "-s", f"VENV={venv}", "all"], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL)
    return ROOT / "build"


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
