"""``tmd`` installs as a wheel and works outside the repository: the package, its
parameter files (``tmd.pato_params``) and the ``tmd`` command, in a fresh virtual
environment, running the energy-grid notebook's code from a folder of its own."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: What a wheel is built from: the package, its packaging and the parameter files.
SOURCES = ("tmd", "data/params", "setup.py", "pyproject.toml", "README.md")


def notebook_code(page: Path) -> str:
    """The code cells of a MyST notebook, in order, as one script."""
    return "\n".join(re.findall(r"```\{code-cell\}[^\n]*\n(.*?)```", page.read_text(), re.S))


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A fresh venv outside the checkout with the wheel built from a copy of the sources;
    its dependencies (numpy, scipy, ...) come from this environment's site-packages,
    added as a path (the editable install of tmd there is not: its .pth is not run)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
        else:
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    wheels = tmp / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--no-build-isolation", "-w", str(wheels), str(src)], check=True,
                   cwd=tmp)
    (wheel,) = wheels.glob("tmd-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                              "['purelib'])"], capture_output=True, text=True,
                             check=True).stdout.strip()
    Path(purelib, "deps-from-the-project-venv.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index",
                    str(wheel)], check=True)
    work = tmp / "elsewhere"
    work.mkdir()
    return py, work, wheel


def test_the_wheel_runs_the_energy_grid_notebook_outside_the_checkout(installed):
    py, work, _ = installed
    script = work / "energy_grid.py"
    script.write_text(notebook_code(ROOT / "book" / "notebooks" / "energy-grid.md"))
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": ""}
    where = subprocess.run([str(py), "-c", "import tmd, tmd.params; print(tmd.__file__); "
                            "print(tmd.params.DEFAULT_DIR); print(tmd.__version__)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True)
    module, params_dir, version = where.stdout.split()
    venv = py.parent.parent.resolve()
    assert venv in Path(module).resolve().parents, module
    assert venv in Path(params_dir).resolve().parents and Path(params_dir, "tmd.toml").exists()
    assert version == "0.1.0"
    out = subprocess.run([str(py), str(script)], cwd=work, env=env, capture_output=True,
                         text=True, check=True).stdout
    K = float(re.search(r"I2 omega\^2 = ([0-9.]+) N m/rad", out).group(1))
    # the steady state's optimum on I2 omega^2 (2.51e-6 kg m^2 at 40 Hz: 0.15855 N m/rad)
    assert K == pytest.approx(2.51e-6 * (2 * 3.141592653589793 * 40) ** 2, rel=1e-4)
    steady = float(re.search(r"steady: k_rod = ([0-9.]+)", out).group(1))
    assert steady == pytest.approx(K, rel=1e-3)


def test_the_installed_command_finds_its_parameters(installed):
    py, work, _ = installed
    out = subprocess.run([str(py.parent / "tmd"), "modes", "--setup", "tmd"], cwd=work,
                         capture_output=True, text=True, check=True).stdout
    assert re.search(r"51\.2\d", out), out  # the anti-resonance sqrt(k_rod / I2) / 2 pi


def test_the_wheel_declares_its_dependencies_and_extras(installed):
    """What pip installs with the wheel on a machine of its own: the libraries the package
    imports, and the optional ones as extras (the Rerun viewer, the real E/BOX's pysoem,
    the book's tools)."""
    import zipfile

    *_, wheel = installed
    with zipfile.ZipFile(wheel) as z:
        meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA")))
    lines = meta.decode().splitlines()
    requires = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("Requires-Dist:")]
    plain = {re.split(r"[<>=;\[ ]", r, maxsplit=1)[0] for r in requires if "extra ==" not in r}
    assert {"numpy", "scipy", "control", "matplotlib", "numba", "h5py"} <= plain
    assert "pysoem" not in plain  # only the real E/BOX needs it
    extras = {ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("Provides-Extra:")}
    assert {"rerun", "ebox", "book", "test"} <= extras
    assert any(r.startswith("pysoem") and 'extra == "ebox"' in r for r in requires)
