"""What every pipeline stage shares: outputs, numbers and exact dependencies.

A stage is a module ``pipeline/<name>.py`` with a ``main(ctx)`` function and
the two lines::

    if __name__ == "__main__":
        run_stage("<name>", main)

``make`` runs it as ``python -m pipeline.<name>``. The stage writes figures with
:meth:`Context.savefig` and numbers with :meth:`Context.number`. When it
finishes, :func:`run_stage` writes

- ``build/numbers/<name>.json``: the numbers, written last (the stage's stamp), with
  each figure's recorded runs and its width and smallest text;
- ``build/deps/<name>.d``: a make rule listing the stage's outputs and every
  project module it imported and file it opened (seen through Python's audit
  hook), the way a C compiler's ``-MD`` does. The ``Makefile`` includes it.

Every file is written to a temporary name and renamed, so an interrupted stage
leaves no half-written output.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from tmd.files import atomic_write as _atomic_write  # noqa: F401 (public)

ROOT = Path(__file__).resolve().parent.parent
BUILD = ROOT / "build"
#: The rig's parameters the pipeline reads: this tree's data/params, named explicitly so that
#: a copy of the tree reads its own files, not those of the tree the package was installed from.
PARAMS_DIR = ROOT / "data" / "params"
FIGURES = BUILD / "figures"
NUMBERS = BUILD / "numbers"


def stage_record(stage: str) -> dict:
    """What `stage` wrote to build/numbers/<stage>.json: ``numbers`` and, where it made
    figures, ``figure_runs`` and ``figure_text``. FileNotFoundError if it has not run."""
    return json.loads((NUMBERS / f"{stage}.json").read_text())


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write `data` to `path` (creating its folder) through a temporary file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, data)


class Context:
    """Handed to a stage's ``main``: collects its outputs and numbers."""

    def __init__(self, name: str):
        self.name = name
        self.outputs: list[Path] = []
        self.inputs: list[Path] = []
        self.numbers: dict[str, float | list | dict] = {}
        self.figure_runs: dict[str, list[str]] = {}
        #: each figure's width and smallest text as drawn [pt], for the book's legibility test
        self.figure_text: dict[str, dict] = {}

    def add_output(self, path: Path) -> Path:
        """Declare a file the stage wrote (besides figures and numbers)."""
        self.outputs.append(Path(path))
        return Path(path)

    def add_input(self, path: Path) -> Path:
        """Declare a file the stage read that Python's audit hook cannot see (HDF5)."""
        self.inputs.append(Path(path))
        return Path(path)

    def number(self, key: str, value) -> None:
        """Record a reproduced number under ``<stage>.<key>``."""
        if key in self.numbers:
            raise ValueError(f"stage {self.name}: number {key!r} recorded twice")
        self.numbers[key] = value.item() if hasattr(value, "item") else value

    def savefig(self, fig, stem: str, runs=None) -> None:
        """Save `fig` as ``build/figures/<stem>.png`` (150 dpi), byte-reproducibly, and
        note its width and its smallest text as drawn (:attr:`figure_text`).

        `runs`: the recorded runs (paths or names) the figure shows, read or recorded by
        the stage; the book names them under the figure. An empty list says "none"."""
        import matplotlib.pyplot as plt

        if runs is not None:
            self.figure_runs[stem] = sorted(Path(r).with_suffix(".h5").name for r in runs)
        buf = io.BytesIO()
        with _text_sizes_drawn() as sizes:
            fig.savefig(buf, format="png", metadata={"Software": None}, dpi=150)
        self.figure_text[stem] = {"width_pt": round(fig.get_figwidth() * 72, 3),
                                  "smallest_text_pt": min(sizes) if sizes else None}
        path = FIGURES / f"{stem}.png"
        atomic_write(path, buf.getvalue())
        self.outputs.append(path)
        plt.close(fig)


@contextlib.contextmanager
def _text_sizes_drawn():
    """The font sizes [pt] of the texts matplotlib draws within the block (visible and
    not blank; tick labels outside the view and the texts of hidden axes are not drawn)."""
    from matplotlib.text import Text

    sizes: list[float] = []
    draw = Text.draw

    def noting(self, renderer):
        if self.get_visible() and self.get_text().strip():
            sizes.append(float(self.get_fontsize()))
        return draw(self, renderer)

    Text.draw = noting
    try:
        yield sizes
    finally:
        Text.draw = draw


def _configure_matplotlib() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "figure.figsize": (6.4, 4.8),
            "axes.grid": True,
            "grid.alpha": 0.3,
            "font.size": 9,
            "legend.fontsize": 8,
        }
    )


def _rel(path: Path) -> str:
    return path.resolve().relative_to(ROOT).as_posix()


def _is_input(path: Path) -> bool:
    """A project file (not a venv, cache or build-temporary file)."""
    try:
        rel = path.resolve().relative_to(ROOT)
    except ValueError:
        return False
    parts = rel.parts
    if not parts or parts[0] in (".venv", ".git") or "__pycache__" in parts:
        return False
    return path.is_file() and not path.name.endswith(".tmp")


STAGES_MK = ROOT / "pipeline" / "stages.mk"


class StageOrderError(RuntimeError):
    """A stage read another stage's outputs without declaring it in pipeline/stages.mk."""


def declared_reads(name: str, path: Path = STAGES_MK) -> set[str]:
    """The stages whose outputs `name` may read (``<name>_READS := ...``)."""
    reads = set()
    for line in path.read_text().splitlines():
        key, sep, value = line.partition(":=")
        if sep and key.strip() == f"{name}_READS":
            reads |= set(value.split())
    return reads


def _producers() -> dict[str, str]:
    """Each output file of the stages that have run -> its stage (from build/deps)."""
    out = {}
    for d in (BUILD / "deps").glob("*.d"):
        for line in d.read_text().splitlines():
            if line.startswith("STAGE_OUTPUTS += "):
                for target in line.split()[2:]:
                    out[target] = d.stem
    return out


def check_reads(name: str, deps: list[str]) -> None:
    """Refuse a stage that read another stage's outputs it did not declare."""
    allowed = declared_reads(name) | {name}
    producers = _producers()
    undeclared = [(producers[d], d) for d in deps if producers.get(d, name) not in allowed]
    if undeclared:
        stage, path = undeclared[0]
        raise StageOrderError(
            f"stage {name} read {path}, an output of stage {stage}, but pipeline/stages.mk "
            f"does not say so: add `{name}_READS := {' '.join(sorted(allowed - {name} | {stage}))}` "
            f"there (without it `make -j` may run {name} first)")


def run_stage(name: str, main: Callable[[Context], None]) -> None:
    """Run a stage's `main`, then write its numbers and its dependency file."""
    opened: set[Path] = set()

    def audit(event: str, args: tuple) -> None:
        if event == "open" and isinstance(args[0], (str, os.PathLike)):
            mode = args[1] if len(args) > 1 and isinstance(args[1], str) else "r"
            if "r" in mode and not any(c in mode for c in "wax+"):
                opened.add(Path(args[0]))

    sys.addaudithook(audit)
    _configure_matplotlib()
    ctx = Context(name)
    t0 = time.perf_counter()
    main(ctx)

    numbers_path = NUMBERS / f"{name}.json"
    outputs = {p.resolve() for p in ctx.outputs} | {numbers_path.resolve()}
    inputs = {Path(m.__file__) for m in list(sys.modules.values())
              if getattr(m, "__file__", None)}
    inputs |= opened | set(ctx.inputs)
    deps = sorted({_rel(p) for p in inputs if _is_input(p) and p.resolve() not in outputs})
    check_reads(name, deps)

    targets = " ".join(sorted(_rel(p) for p in outputs))
    lines = [
        f"# Written by pipeline/stage.py when stage {name} ran; included by the Makefile.",
        f"{targets} &: {' '.join(deps)} | $(VENV_STAMP)",
        f"\t$(RUN_STAGE) {name}",
        f"STAGE_OUTPUTS += {targets}",
    ]
    lines += [f"{d}:" for d in deps]  # like gcc -MP: a removed file is no error
    atomic_write(BUILD / "deps" / f"{name}.d", "\n".join(lines) + "\n")
    record = {"stage": name, "numbers": ctx.numbers}
    if ctx.figure_runs:
        record["figure_runs"] = ctx.figure_runs
    if ctx.figure_text:
        record["figure_text"] = ctx.figure_text
    atomic_write(numbers_path, json.dumps(record, indent=2, sort_keys=True) + "\n")
    print(f"stage {name}: {len(ctx.outputs)} files, {len(ctx.numbers)} numbers "
          f"in {time.perf_counter() - t0:.1f} s")
