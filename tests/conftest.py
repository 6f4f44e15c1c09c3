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
