"""The package finds its PATO parameters from any folder (importlib.resources), and
``--params DIR`` still overrides them."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from importlib.resources import files
from pathlib import Path

import tmd
from tmd.params import DEFAULT_DIR

ROOT = Path(__file__).resolve().parent.parent
TMD = [sys.executable, "-m", "tmd"]


def test_packaged_params_are_the_repository_files():
    packaged = {p.name: p.read_bytes() for p in files("tmd.pato_params").iterdir()
                if p.name.endswith(".toml")}
    repo = {p.name: p.read_bytes() for p in (ROOT / "data" / "params").glob("*.toml")}
    assert packaged == repo and len(repo) >= 5
    assert DEFAULT_DIR.samefile(ROOT / "data" / "params")


def test_tmd_runs_from_another_folder(tmp_path):
    out = subprocess.run(TMD + ["modes", "--setup", "pato", "--json"], cwd=tmp_path,
                         capture_output=True, text=True, check=True)
    ref = subprocess.run(TMD + ["modes", "--setup", "pato", "--json", "--params",
                                str(ROOT / "data" / "params")], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == json.loads(ref.stdout)


def test_params_option_overrides_the_packaged_files(tmp_path):
    folder = tmp_path / "rig"
    shutil.copytree(ROOT / "data" / "params", folder,
                    ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    text = (folder / "pato.toml").read_text()
    (folder / "pato.toml").write_text(text.replace("0.26", "0.52", 1))
    default = tmd.load_params()
    changed = tmd.load_params(folder)
    assert changed.directory == folder
    assert changed.pato.k_rod == 2 * default.pato.k_rod
    bad = subprocess.run(TMD + ["modes", "--setup", "pato", "--params", str(tmp_path / "no")],
                         cwd=tmp_path, capture_output=True, text=True)
    assert bad.returncode == 2 and "does not exist" in bad.stderr
