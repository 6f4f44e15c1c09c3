"""The Makefile: exact dependencies, no-op rebuilds, deterministic figures."""

import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV = Path(sys.prefix)  # the virtual environment running the tests


# The stages these tests build: the chain that make -j once broke (energy_active reads
# energy_passive, both read conversions) and the model stages; the rig stages are left
# out to keep the suite short (their dependencies work the same way).
SUBSET = "STAGES=ch2_models conversions energy_passive energy_active"


def _make(cwd, *args):
    return subprocess.run(["make", f"VENV={VENV}", SUBSET, *args], cwd=cwd, capture_output=True,
                          text=True)


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A copy of the tracked sources, built once."""
    dst = tmp_path_factory.mktemp("tree")
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        if (ROOT / f).is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, dst / f)
    proc = _make(dst, "-j2", "stages")  # from clean, in parallel: the stage order is declared
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return dst


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def _touch(path):
    time.sleep(0.01)  # past the outputs' timestamps, never in the future
    os.utime(path)


def _would_run(tree, path):
    """What `make -n` (a dry run) would rebuild after `path` is touched; the file's
    time is put back after, so the tree stays up to date. A real rebuild of these
    stages takes a minute or two (the energy grids); the tests that rebuild for real
    touch the cheap ch2_models, and the fixture's build from clean runs them all."""
    before = path.stat()
    _touch(path)
    try:
        return _make(tree, "-n", "stages").stdout
    finally:
        os.utime(path, ns=(before.st_atime_ns, before.st_mtime_ns))


@pytest.mark.long  # make on a fresh copy of the tree
def test_second_make_does_nothing(tree):
    assert _make(tree, "-q", "stages").returncode == 0
    proc = _make(tree, "stages")
    assert "Nothing to be done" in proc.stdout


@pytest.mark.long  # make on a fresh copy of the tree
def test_touching_a_stage_rebuilds_only_its_outputs(tree):
    out = _would_run(tree, tree / "pipeline" / "conversions.py")
    assert "pipeline.run conversions" in out
    assert "pipeline.run ch2_models" not in out
    assert _make(tree, "-q", "stages").returncode == 0


@pytest.mark.long  # make on a fresh copy of the tree
def test_touching_a_parameter_file_rebuilds_its_readers(tree):
    out = _would_run(tree, tree / "data" / "params" / "pato.toml")
    assert "pipeline.run ch2_models" in out and "pipeline.run conversions" in out
    assert _make(tree, "-q", "stages").returncode == 0


@pytest.mark.long  # make on a fresh copy of the tree
def test_touching_a_library_module_rebuilds_its_importers(tree):
    _touch(tree / "tmd" / "modes.py")  # imported by ch2_models only
    out = _make(tree, "stages").stdout
    assert "pipeline.run ch2_models" in out
    assert "pipeline.run conversions" not in out


@pytest.mark.long  # make on a fresh copy of the tree
def test_a_deleted_figure_is_remade(tree):
    (tree / "build" / "figures" / "fig-2-13.png").unlink()
    assert _make(tree, "-q", "stages").returncode != 0
    assert _make(tree, "stages").returncode == 0
    assert (tree / "build" / "figures" / "fig-2-13.png").exists()


@pytest.mark.long  # make on a fresh copy of the tree
def test_figures_are_byte_identical_on_rerun(tree, pipeline_built):
    """The parallel build from clean (the fixture's) and the working tree's own serial
    build give the same bytes, figure by figure."""
    before = _digest(tree / "build" / "figures")
    assert len(before) >= 14
    main = _digest(pipeline_built / "figures")
    assert {k: main[k] for k in before} == before


def test_an_undeclared_read_of_another_stage_is_refused(tmp_path, pipeline_built):
    """A stage reading another stage's outputs must say so in pipeline/stages.mk."""
    from pipeline import stage

    mk = tmp_path / "stages.mk"
    mk.write_text("STAGES := a b\nb_READS := a\n")
    assert stage.declared_reads("b", mk) == {"a"} and stage.declared_reads("a", mk) == set()
    assert stage.declared_reads("energy_active") == {"conversions", "energy_passive"}
    deps = ["build/numbers/energy_passive.json", "pipeline/energy_active.py"]
    stage.check_reads("energy_active", deps)  # declared: fine
    with pytest.raises(stage.StageOrderError, match="energy_passive.*stages.mk"):
        stage.check_reads("rig_frf", deps)


def test_pdf_without_tex_says_what_to_install(tmp_path):
    """Without latexmk and a LaTeX engine, what `make pdf` runs stops with what to install."""
    import os

    bin_dir = tmp_path / "bin"  # a PATH with the tools make needs, and no TeX
    bin_dir.mkdir()
    for tool in ("make", "sh", "bash", "env"):
        src = shutil.which(tool)
        if src:
            (bin_dir / tool).symlink_to(src)
    proc = subprocess.run([sys.executable, "-m", "pipeline.book", "--pdf"], cwd=ROOT,
                          capture_output=True, text=True,
                          env={**os.environ, "PATH": str(bin_dir)})
    assert proc.returncode == 1
    assert "apt-get install" in proc.stderr and "nothing was built" in proc.stderr
    for package in ("latexmk", "texlive-xetex", "texlive-fonts-extra"):
        assert package in proc.stderr
    assert "Traceback" not in proc.stderr
