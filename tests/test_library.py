"""``tmd`` as a library: its public names are documented, its entry points load lazily,
its lookups name what is valid, and the pipeline and the command line use public
names only.

Run as a script (``python tests/test_library.py``) it prints every public name whose
docstring lacks a section, as the test reports them.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import tmd
from pipeline import api_pages

ROOT = Path(__file__).resolve().parent.parent


def _public_names():
    """(module name, name, object) of every name in every public module's __all__."""
    for m in tmd.MODULES:
        mod = importlib.import_module(f"tmd.{m}")
        for name in mod.__all__:
            yield m, name, getattr(mod, name)


def _sections(doc: str) -> set[str]:
    """The numpydoc sections of a docstring: a title line underlined by dashes."""
    lines = doc.splitlines()
    return {lines[i].strip() for i in range(len(lines) - 1)
            if re.fullmatch(r"-{3,}", lines[i + 1].strip()) and lines[i].strip()}


def _documented_parameters(doc: str) -> set[str]:
    """The names the Parameters section lists (``a, b : type`` lists two)."""
    lines = doc.splitlines()
    out, inside = set(), False
    for i, line in enumerate(lines):
        if i + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[i + 1].strip()):
            inside = line.strip() in ("Parameters", "Other Parameters")
            continue
        if inside and line and not line.startswith((" ", "\t")) and not re.fullmatch(r"-+", line):
            head = line.split(" : ")[0]
            out |= {n.strip().lstrip("*") for n in head.split(",")}
    return out


def docstring_defects(module: str, name: str, obj) -> list[str]:
    """What a public name's documentation lacks: the docstring itself (a constant's
    ``#:`` comment where it is defined, as the book's reference reads it); for a
    function, a Parameters section naming every parameter and a Returns (or Yields)
    section unless it is annotated to return None."""
    if not (inspect.isfunction(obj) or inspect.isclass(obj)):
        return [] if api_pages.data_doc(module, name) else ["no #: comment where it is defined"]
    doc = inspect.getdoc(obj) or ""
    if not doc.strip():
        return ["no docstring"]
    if inspect.isclass(obj):
        return []  # a class's docstring says what it is; its methods are its own
    sig = inspect.signature(obj)
    params = [p.name for p in sig.parameters.values()
              if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    defects = []
    sections = _sections(doc)
    if params:
        listed = _documented_parameters(doc)
        lacking = [p for p in params if p not in listed]
        if lacking:
            defects.append("Parameters lacks " + ", ".join(lacking))
    returns_none = sig.return_annotation in (None, "None")
    if not returns_none and not sections & {"Returns", "Yields"}:
        defects.append("no Returns section (or '-> None')")
    return defects


def all_defects() -> dict[str, list[str]]:
    return {f"tmd.{m}.{n}": d for m, n, obj in _public_names()
            if (d := docstring_defects(m, n, obj))}


def test_every_public_name_is_documented():
    defects = all_defects()
    assert not defects, "\n".join(f"{k}: {'; '.join(v)}" for k, v in sorted(defects.items()))


def test_every_modules_docstring_is_its_index():
    """Each public module's docstring names every name of its __all__ (as a role or a
    literal: :func:`name`, ``NAME``), so that help(module) is its index."""
    missing = {}
    for m in tmd.MODULES:
        mod = importlib.import_module(f"tmd.{m}")
        doc = mod.__doc__ or ""
        lacking = [n for n in mod.__all__
                   if not re.search(r"[`~.]" + re.escape(n) + r"(`|\()", doc)]
        if lacking:
            missing[m] = lacking
    assert not missing


def test_the_entry_points_load_lazily_and_resolve():
    code = ("import sys, tmd; before = set(sys.modules); "
            "assert not {'numpy', 'scipy', 'control', 'numba'} & before, before; "
            "import tmd; print([n for n in tmd.__all__ if getattr(tmd, n) is None])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"
    for name in tmd.__all__:
        assert getattr(tmd, name) is not None
    assert tmd.study is importlib.import_module("tmd.study")
    with pytest.raises(AttributeError, match="no attribute 'stduy'"):
        tmd.stduy


def test_modelling_imports_leave_python_control_numba_and_scipy_signal_out():
    code = ("import sys, tmd.study, tmd.tuning, tmd.modes; "
            "print(sorted({'control', 'numba', 'scipy.signal', 'matplotlib'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def _is_module(name: str) -> bool:
    parent = importlib.import_module(name.rpartition(".")[0])
    return hasattr(parent, "__path__") and importlib.util.find_spec(name) is not None


def non_public_uses(path: Path) -> list[str]:
    """What a file takes from tmd that its module does not publish: a name imported from a
    tmd module (``from tmd.x import y``, ``from ..x import y`` in the CLI) or reached as an
    attribute of one (``x.y``) that is neither in the module's ``__all__`` nor a submodule.
    The CLI's own modules (tmd.cli) are its business."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    tree = ast.parse(path.read_text())
    found, modules = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = (importlib.util.resolve_name("." * node.level + (node.module or ""), package)
                    if node.level else node.module)
            if not (base or "").startswith("tmd") or base.startswith("tmd.cli"):
                continue
            exported = set(getattr(importlib.import_module(base), "__all__", ()))
            for alias in node.names:
                if _is_module(f"{base}.{alias.name}"):
                    modules[alias.asname or alias.name] = f"{base}.{alias.name}"
                elif alias.name not in exported:
                    found.append(f"{path.name}:{node.lineno} {base}.{alias.name}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if not alias.name.startswith("tmd"):
                    continue
                modules[alias.asname or alias.name] = alias.name
                if any(part.startswith("_") for part in alias.name.split(".")):
                    found.append(f"{path.name}:{node.lineno} {alias.name}")
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in modules and not node.attr.startswith("__")):
            module = modules[node.value.id]
            if not (_is_module(f"{module}.{node.attr}") or node.attr in getattr(
                    importlib.import_module(module), "__all__", ())):
                found.append(f"{path.name}:{node.lineno} {module}.{node.attr}")
    return found


def test_the_pipeline_and_the_command_line_use_only_public_names():
    files = sorted((ROOT / "pipeline").glob("*.py")) + sorted((ROOT / "tmd" / "cli").glob("*.py"))
    found = [f for p in files for f in non_public_uses(p)]
    assert found == []


def test_the_public_name_check_finds_what_is_not_published():
    bad = ROOT / "pipeline" / "_probe_public_names.py"
    bad.write_text("from tmd.tuning import _scales, tune\nimport tmd._jit\nimport tmd\n"
                   "from tmd import identify\nx = tmd._x\ny = identify._noise_plan\n"
                   "z = identify.frf_h1\n")
    try:
        found = non_public_uses(bad)
    finally:
        bad.unlink()
    assert [f.split(" ", 1)[1] for f in found] == [
        "tmd.tuning._scales", "tmd._jit", "tmd._x", "tmd.identify._noise_plan"], found


def test_lookups_name_what_is_valid():
    import numpy as np

    from tmd.ebox import Run
    from tmd.study import criterion_key

    run = Run(2048.0, np.zeros((4, 4)), np.ones((4, 2)), np.full((4, 2), 2.0),
              np.full((4, 2), 3.0))
    assert run.channel("exc1")[0] == 2.0 and run.channel("current2")[0] == 3.0
    with pytest.raises(KeyError, match="a run has theta1, theta2, .*current2"):
        run.channel("exc3")
    with pytest.raises(ValueError, match="'J_ctrl_mean' is the key of its map; the criterion "
                                         "is called 'mean'"):
        criterion_key("J_ctrl_mean")
    with pytest.raises(ValueError, match="unknown criterion 'J2'; choose from d2, mean"):
        criterion_key("J2")


def test_results_print_as_plain_numbers():
    from tmd.modes import modes, setup_system

    text = repr(modes(setup_system(tmd.load_params(), "tmd")))
    assert "np.float64" not in text and re.search(r"poles_hz=\[9\.0\d+, 55\.\d+\]", text)
    tuning = tmd.run_tuning(tmd.TuneRequest(freq=30.0), tmd.load_params())
    assert re.fullmatch(r"Tuning\(prior, mean-corrected at 30 Hz on the model: TuneResult\("
                        r"prior: converged after \d+ experiments.*\)\)", repr(tuning))
    assert "np.float64" not in repr(tuning.result.experiments)
    run = tmd.load_run(ROOT / "data" / "runs" / "frf-tmd.h5")
    assert repr(run) == ("RecordedRun(frf-tmd.h5: frf on virtual:tmd, seed 1, Run(245760 "
                         "samples at 2048 Hz, 120 s, valid))")


def test_a_study_samples_at_the_rigs_own_rate(tmp_path):
    """A protocol given by name is held at the rig's E-box rate, as tmd study --params makes
    it: a 4096 Hz rig is studied at 1500 Hz (beyond 2048 Hz's Nyquist frequency)."""
    import json
    import shutil

    folder = tmp_path / "rig"
    shutil.copytree(ROOT / "data" / "params", folder, ignore=shutil.ignore_patterns("*.py"))
    text = (folder / "ebox.toml").read_text()
    (folder / "ebox.toml").write_text(re.sub(r"value = 2048(\.0)?\b", "value = 4096.0", text,
                                             count=1))
    params = tmd.load_params(folder)
    assert params.ebox.sample_rate == 4096.0
    st = tmd.passive_study(params, 1500.0, "rest-1s", grid=3)
    assert st.protocol.sample_rate == 4096.0
    out = subprocess.run([sys.executable, "-m", "tmd", "study", "passive", "--freq", "40",
                          "--grid", "3", "--params", str(folder), "--json", "-"],
                         capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["protocol"] == tmd.passive_study(params, 40.0,
                                                                   grid=3).protocol.as_dict()


def test_the_readmes_python_runs(tmp_path):
    code = re.search(r"## From Python.*?```python\n(.*?)```", (ROOT / "README.md").read_text(),
                     re.S).group(1)
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, check=True).stdout
    assert re.search(r"'k_rod': 0\.15\d+", out)  # about I2 omega^2 at 40 Hz: 0.1586
    assert re.search(r"TuneResult\(prior: converged after \d+ experiments", out)


if __name__ == "__main__":
    for key, value in sorted(all_defects().items()):
        print(f"{key}: {'; '.join(value)}")
