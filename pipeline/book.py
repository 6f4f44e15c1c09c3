"""Assemble and build the Jupyter Book: ``python -m pipeline.book``.

The prose in ``book/`` is copied to ``build/book-src`` together with the
figures and with tables of ledger rows made from ``build/numbers.json``. The
stages' numbers are offered to the prose as MyST substitutions:
``{{ n.<stage>.<key> }}`` renders the number formatted to three significant
digits. Jupyter Book 1 builds the HTML, which replaces ``build/book`` only once
the build has succeeded.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from .stage import BUILD, FIGURES, ROOT, atomic_write

SOURCE = ROOT / "book"
ASSEMBLED = BUILD / "book-src"
OUTPUT = BUILD / "book"

# Which ledger rows each generated table shows: name -> predicate on a record.
TABLES = {
    "ledger-2": lambda r: r["section"].startswith("2."),
    "ledger-conversions": lambda r: (r["source"] or "").startswith("conversions."),
    "ledger-3": lambda r: r["section"].split(".")[0] in ("3", "A", "B"),
    "ledger-4": lambda r: r["section"].startswith("4."),
    "ledger-5": lambda r: r["section"].startswith("5."),
}


def fmt(x) -> str:
    """Three significant digits; powers of ten outside [1e-3, 1e4)."""
    if x is None:
        return ""
    if isinstance(x, list):
        return ", ".join(fmt(v) for v in x)
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return str(x)
    if x == 0 or 1e-3 <= abs(x) < 1e4:
        return f"{x:.3g}"
    exp = math.floor(math.log10(abs(x)))
    return f"{x / 10**exp:.3g}e{exp}"


def ledger_table(records: list[dict], label: str) -> str:
    lines = [
        "| id | quantity (section, where) | published | reproduced | error | status | scenario |",
        "|---|---|--:|--:|--:|---|---|",
    ]
    notes = []
    for r in records:
        rel = "" if r["rel_error"] is None else f"{100 * r['rel_error']:.2g} %"
        status = r["status"]
        if r["status"] in ("deviates", "not-reproducible") and (r["note"] or r.get("verdict")):
            notes.append(" ".join(filter(None, (r["note"], r.get("verdict") and
                                                f"Against the scenarios: {r['verdict']}."))))
            status += f" [^{label}-{len(notes)}]"
        quantity = r["quantity"].replace("|", "/")
        unit = "" if r["unit"] == "1" else f" {r['unit']}"
        scen = ""
        for sc in r.get("scenarios") or ():
            mark = "explains" if sc["explains"] else "off"
            scen += f"{sc['name']}: {fmt(sc['value'])} ({100 * sc['rel_error']:.2g} %, {mark}) "
        lines.append(f"| `{r['id']}` | {quantity} ({r['section']}, {r['where']}) | "
                     f"{r['published']:.6g}{unit} | {fmt(r['reproduced'])} | {rel} | {status} | "
                     f"{scen.strip()} |")
    body = "\n".join(lines) + "\n"
    if notes:
        body += "\n" + "\n".join(f"[^{label}-{i}]: {n}" for i, n in enumerate(notes, 1)) + "\n"
    return body


def summary_table(records: list[dict]) -> str:
    """Counts of each status per chapter of the thesis."""
    from .ledger import STATUSES

    chapters = sorted({r["section"].split(".")[0] for r in records},
                      key=lambda c: (not c.isdigit(), c.zfill(2)))
    lines = ["| chapter | " + " | ".join(STATUSES) + " | all |",
             "|---|" + "--:|" * (len(STATUSES) + 1)]
    for c in chapters + ["all"]:
        rows = [r for r in records if c == "all" or r["section"].split(".")[0] == c]
        counts = [sum(r["status"] == s for r in rows) for s in STATUSES]
        name = "**all**" if c == "all" else c
        lines.append(f"| {name} | " + " | ".join(str(n) for n in counts) + f" | {len(rows)} |")
    return "\n".join(lines) + "\n"


def substitutions() -> dict:
    numbers = {}
    for path in sorted((BUILD / "numbers").glob("*.json")):
        record = json.loads(path.read_text())
        numbers[record["stage"]] = {k: fmt(v) for k, v in record["numbers"].items()}
    return {"n": numbers}


def assemble() -> None:
    if ASSEMBLED.exists():
        shutil.rmtree(ASSEMBLED)
    shutil.copytree(SOURCE, ASSEMBLED)
    shutil.copytree(FIGURES, ASSEMBLED / "figures")
    records = json.loads((BUILD / "numbers.json").read_text())["entries"]
    for name, keep in TABLES.items():
        atomic_write(ASSEMBLED / "tables" / f"{name}.md", ledger_table([r for r in records if keep(r)], name))
    atomic_write(ASSEMBLED / "tables" / "ledger-summary.md", summary_table(records))
    config_path = ASSEMBLED / "_config.yml"
    config = yaml.safe_load(config_path.read_text())
    parse = config.setdefault("parse", {})
    parse.setdefault("myst_enable_extensions", []).append("substitution")
    parse["myst_substitutions"] = substitutions()
    config_path.write_text(yaml.safe_dump(config, sort_keys=False))


def build() -> None:
    work = BUILD / ".book-build"
    if work.exists():
        shutil.rmtree(work)
    cmd = [str(Path(sys.executable).parent / "jupyter-book"), "build", str(ASSEMBLED),
           "--path-output", str(work), "--builder", "html", "-W", "-n", "--keep-going"]
    subprocess.run(cmd, check=True)
    html = work / "_build" / "html"
    if OUTPUT.exists():
        shutil.rmtree(OUTPUT)
    html.rename(OUTPUT)
    shutil.rmtree(work)
    print(f"book: {OUTPUT / 'index.html'}")


PDF = BUILD / "book.pdf"
TEX_HINT = ("a PDF needs a TeX installation with latexmk, for example on Debian: apt-get install "
            "latexmk texlive-latex-extra texlive-fonts-extra texlive-xetex fonts-freefont-otf")


def build_pdf() -> None:
    """The book as a PDF through LaTeX (Jupyter Book's pdflatex builder), to build/book.pdf."""
    work = BUILD / ".book-pdf"
    if work.exists():
        shutil.rmtree(work)
    cmd = [str(Path(sys.executable).parent / "jupyter-book"), "build", str(ASSEMBLED),
           "--path-output", str(work), "--builder", "pdflatex"]
    subprocess.run(cmd, check=True)
    pdfs = sorted((work / "_build" / "latex").glob("*.pdf"))
    if not pdfs:
        raise subprocess.CalledProcessError(1, cmd)
    shutil.copyfile(pdfs[0], PDF.with_suffix(".pdf.tmp"))
    PDF.with_suffix(".pdf.tmp").replace(PDF)
    shutil.rmtree(work)
    print(f"book: {PDF}")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    pdf = "--pdf" in argv
    if pdf and not (shutil.which("latexmk") and (shutil.which("xelatex")
                                                 or shutil.which("pdflatex"))):
        print(f"book: {TEX_HINT}; nothing was built", file=sys.stderr)
        return 1
    assemble()
    try:
        build_pdf() if pdf else build()
    except subprocess.CalledProcessError as exc:
        print(f"book: jupyter-book failed (exit {exc.returncode})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
