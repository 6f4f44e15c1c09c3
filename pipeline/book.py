"""Assemble and build the Jupyter Book: ``python -m pipeline.book``.

The prose in ``book/`` is copied to ``build/book-src`` (``build/book-src-pdf`` for
``--pdf``) together with the
figures and with tables of ledger rows made from ``build/numbers.json``. The
stages' numbers are offered to the prose as MyST substitutions:
``{{ n.<stage>.<key> }}`` renders the number formatted to three significant
digits. Jupyter Book 1 builds the HTML, which replaces ``build/book`` only once
the build has succeeded.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from . import api_pages
from .forensics import (TRAJECTORY_START_WORDS, param_words, row_labels,
                        scenario_figure_stems)
from .stage import BUILD, FIGURES, ROOT, atomic_write, stage_record

SOURCE = ROOT / "book"
ASSEMBLED = BUILD / "book-src"
#: The PDF's sources, apart from the HTML's: its layout differs (tables, LaTeX preamble),
#: and building one never rewrites what the other's build or a reader of it is using.
ASSEMBLED_PDF = BUILD / "book-src-pdf"
OUTPUT = BUILD / "book"
#: The notebooks' execution caches: outside the sources, which every build rewrites, so a
#: second ``make book`` with nothing changed runs no notebook (:func:`notebook_cache`).
NOTEBOOK_CACHES = BUILD / ".jupyter_cache"
#: Files a notebook opens, copied beside it (book/notebooks/): the run it reads.
NOTEBOOK_FILES = {"notebooks/frf-tmd.h5": ROOT / "data" / "runs" / "frf-tmd.h5"}


def notebook_cache() -> Path:
    """The cache of this build's notebooks: one per state of the package's sources and of
    the files the notebooks open. jupyter-cache keys a notebook on its cells alone, so a
    changed ``tmd`` (or run file) must not find the outputs of the old one: it gets a
    cache of its own, and the others are removed."""
    digest = hashlib.sha256()
    for path in [*sorted((ROOT / "tmd").rglob("*.py")), *NOTEBOOK_FILES.values()]:
        digest.update(str(path.relative_to(ROOT)).encode() + b"\0" + path.read_bytes())
    cache = NOTEBOOK_CACHES / digest.hexdigest()[:16]
    if NOTEBOOK_CACHES.exists():
        for old in NOTEBOOK_CACHES.iterdir():
            if old != cache:
                shutil.rmtree(old) if old.is_dir() else old.unlink()
    return cache

# Which ledger rows each generated table shows: name -> predicate on a record.
TABLES = {
    "ledger-2": lambda r: r["section"].startswith("2."),
    "ledger-conversions": lambda r: (r["source"] or "").startswith("conversions."),
    "ledger-3": lambda r: r["section"].split(".")[0] in ("3", "A", "B"),
    "ledger-4": lambda r: r["section"].startswith("4."),
    "ledger-5": lambda r: r["section"].startswith("5."),
}


def fmt(x) -> str:
    """A stage's number in the prose: three significant digits (a whole number below 1e5
    whole), by :func:`num`; a yes-or-no as "yes" or "no", not Python's True/False."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e5:
        return str(int(x))
    return num(x, 3, trim=True)


def _placeholder() -> re.Pattern:
    """``{<stage>.<key>}`` in ledger prose: the stage's number, written in the sentence."""
    return re.compile(r"\{((?:%s)\.[A-Za-z][\w.\-]*)\}" % "|".join(_stage_names()))


def sources(text: str) -> list[str]:
    """The stage keys whose numbers a ledger sentence writes (its ``{<stage>.<key>}``)."""
    return list(dict.fromkeys(_placeholder().findall(text)))


def _number_text(key: str) -> str:
    """A stage's number as a sentence writes it (:func:`fmt`; a list joined by "and")."""
    stage, name = key.split(".", 1)
    numbers = stage_record(stage)["numbers"]
    if name not in numbers:
        raise KeyError(f"a ledger sentence writes {{{key}}}, which stage {stage} did not record")
    value = numbers[name]
    if isinstance(value, list):
        return " and ".join(fmt(v) for v in value)
    return fmt(value)


def plain(text: str) -> str:
    """Ledger prose as Markdown text: its ``{<stage>.<key>}`` become the stage's numbers,
    its identifiers' underscores and stars stay literal, and its pointers to the book
    ("book, Findings: ...") become links."""
    text = _placeholder().sub(lambda m: _number_text(m.group(1)), text)
    keys = re.compile(r"\b(?:%s)\.[A-Za-z][\w.]*\w" % "|".join(_stage_names()))
    parts = keys.split(text)
    found = keys.findall(text)
    text = "".join(readable(p).replace("\\", "\\\\").replace("_", "\\_").replace("*", "\\*")
                   + (f"`{found[i]}`" if i < len(found) else "") for i, p in enumerate(parts))
    text = re.sub(r"\(book, Findings(?::[^()]*(?:\([^()]*\)[^()]*)*)?\)",
                  "(see {doc}`the Findings <findings>`)", text)
    text = re.sub(r"\(book, report(?::[^()]*)?\)", "(see {doc}`the report <report>`)", text)
    return text


#: ASCII notation in the ledger's text, as a reader expects it printed: (pattern, text).
_NOTATION = [
    (r"(?<![\w.])(\d+(?:\.\d+)?)e([-+]?)0*(\d+)\b",  # 1.048e-3 -> 1.048×10⁻³
     lambda m: f"{m.group(1)}×10" + (("-" if m.group(2) == "-" else "") + m.group(3))
     .translate(_SUPERSCRIPT_SIGNS)),
    (r"\btheta(?=\d|\b)", "θ"), (r"\bomega(?=\d|_|\b)", "ω"), (r"\bzeta\b", "ζ"),
    (r"\bsqrt\(", "√("), (r"\b2 ?pi\b", "2π"),
    (r"\^(-?\d+)\b", lambda m: m.group(1).translate(_SUPERSCRIPT_SIGNS)),  # r^2 -> r²
]
_SUPERSCRIPT_SIGNS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def readable(text: str) -> str:
    """The ledger's ASCII notation as printed: "sqrt(K_rod/I2)/2pi" -> "√(K_rod/I2)/2π",
    "m r^2/2" -> "m r²/2", "theta1/U" -> "θ1/U", "1.048e-3" -> "1.048×10⁻³"."""
    for pattern, repl in _NOTATION:
        text = re.sub(pattern, repl, text)
    return text


def _stage_names() -> list[str]:
    """The pipeline's stage names (pipeline/stages.mk): a ``<stage>.<key>`` in ledger prose
    is a source key, set as code."""
    mk = (ROOT / "pipeline" / "stages.mk").read_text().replace("\\\n", " ")
    return re.search(r"^STAGES := (.*)$", mk, re.M).group(1).split()


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
NBSP = "\u00a0"


def sig_digits(x) -> int:
    """How many significant digits a printed number has (2048 -> 4, 1.62e-06 -> 3)."""
    if not isinstance(x, (int, float)) or isinstance(x, bool) or x == 0 or not math.isfinite(x):
        return 3
    mant = f"{abs(x):.12e}".split("e")[0].rstrip("0").rstrip(".").replace(".", "")
    return max(1, min(len(mant), 6))


def num(x, digits: int = 3, trim: bool = False) -> str:
    """A number for a reader: `digits` significant digits, plain decimals from 1e-3 to
    1e5 (2048, 0.0086), otherwise a power of ten (1.62×10⁻⁶); a minus sign, not a hyphen."""
    if x is None:
        return ""
    if isinstance(x, list):
        return ", ".join(num(v, digits, trim) for v in x)
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return str(x)
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    exp = math.floor(math.log10(abs(x)))
    if -3 <= exp < 5:
        decimals = max(0, digits - 1 - exp)
        out = f"{x:.{decimals}f}"
        if trim and "." in out:
            out = out.rstrip("0").rstrip(".")
    else:
        m = round(x / 10**exp, digits - 1)
        if abs(m) >= 10:
            m, exp = m / 10, exp + 1
        mant = f"{m:.{digits - 1}f}"
        if trim and "." in mant:
            mant = mant.rstrip("0").rstrip(".")
        out = f"{mant}×10{str(exp).translate(_SUPERSCRIPT)}"
    return out.replace("-", "−", 1) if out.startswith("-") else out


def unit_text(unit: str) -> str:
    """A unit as printed: "kg m^2" -> "kg m²"; dimensionless -> ""."""
    if unit in ("1", "", None):
        return ""
    return re.sub(r"\^(-?\d+)", lambda m: m.group(1).translate(_SUPERSCRIPT),
                  unit).replace(" ", NBSP)


def with_unit(x, unit: str, digits: int) -> str:
    u = unit_text(unit)
    text = num(x, digits)
    return f"{text}{NBSP}{u}" if u and text and not isinstance(x, str) else text


def percent(rel) -> str:
    """A relative error in %, two digits; below 1e-4 % (rounding) it is 0 %."""
    if rel is None:
        return ""
    if abs(100 * rel) < 1e-4:
        return f"0{NBSP}%"
    return f"{num(100 * rel, 2)}{NBSP}%"


class Reasons:
    """Each deviation reason once, numbered, with an anchor; rows link to it."""

    def __init__(self, records: list[dict]):
        self.index: dict[str, int] = {}
        self.rows: dict[int, list[dict]] = {}
        for r in records:
            if r["status"] in ("deviates", "not-reproducible") and r["note"]:
                n = self.index.setdefault(r["note"], len(self.index) + 1)
                self.rows.setdefault(n, []).append(r)

    def link(self, r, text=None) -> str:
        n = self.index.get(r["note"])
        if n is None:
            return ""
        return f"{{ref}}`{text or f'reason {n}'} <reason-{n}>`"

    def page(self) -> str:
        out = ["# Why rows deviate\n",
               "Every reason a ledger row gives for deviating from the thesis, or for not "
               "being reproducible here, said once. Each row of the chapters' tables links "
               "to its reason.\n"]
        for note, n in self.index.items():
            rows = self.rows[n]
            # a paragraph, not a heading: 38 headings filled the PDF's contents and the
            # page's sidebar with "Reason 1 ... Reason 38"
            out.append(f"(reason-{n})=\n**Reason {n}.** {plain(note)}\n")
            if sources(note):
                out.append(":::{container} source\nSource: "
                           + ", ".join(f"`{k}`" for k in sources(note)) + ".\n:::\n")
            out.append("It applies to: " + "; ".join(
                f"{plain(r['quantity'])} ({r['section']}, {r['where']})" for r in rows) + ".\n")
        return "\n".join(out)


def scenario_name(name: str) -> str:
    return name.replace("-", " ")


def scenario_sentence(r) -> str:
    """What the scenarios say about a row, as a short sentence."""
    scen = r.get("scenarios") or ()
    if not scen:
        return ""
    digits = sig_digits(r["published"])
    fitted = [sc for sc in scen if sc.get("role") == "fitted"]
    good = [sc for sc in scen if sc.get("role") != "fitted" and sc["explains"]]
    bad = [sc for sc in scen if sc.get("role") != "fitted" and not sc["explains"]]
    parts = []
    if good:
        best = min(good, key=lambda sc: abs(sc["rel_error"]))
        parts.append(f"Predicted by the {scenario_name(best['name'])} scenario: "
                     f"{num(best['value'], digits)} ({percent(best['rel_error'])} off).")
    if bad:
        names = ", ".join(scenario_name(sc["name"]) for sc in bad)
        parts.append(("Not by " if good else "No scenario predicts it: ") + names + ".")
    if fitted:
        names = ", ".join(scenario_name(sc["name"]) for sc in fitted)
        parts.append(f"Fitted to it (no evidence): {names}.")
    return " ".join(parts)


def status_cell(r, reasons: Reasons | None) -> str:
    """The row's status (linked to its reason); for a row with a null model, that model's
    value and error, the tier in which it makes the row forced, and for a gain the error
    of the stiffness it sets."""
    link = reasons.link(r, "why") if reasons else ""
    text = f"{r['status']}, {link}" if link else r["status"]
    if r.get("null") is not None:
        digits = max(sig_digits(r["published"]), 2)
        text += (f"; null model {with_unit(r['null'], r['unit'], digits)} "
                 f"({percent(r['null_rel_error'])})")
        if r.get("null_sets_rel_error") is not None:
            text += f", its {r['sets']} {percent(r['null_sets_rel_error'])}"
        if r["status_engineering"] == "forced":
            text += ", forced within engineering tolerance"
    if r.get("sets_rel_error") is not None:
        text += f"; the {r['sets']} it sets {percent(r['sets_rel_error'])}"
    return text


def source_cell(r) -> str:
    keys = [f"`{r['id']}`"] + ([f"`{r['source']}`"] if r.get("source") else [])
    return " ".join(keys)


def ledger_table(records: list[dict], label: str = "", reasons: Reasons | None = None,
                 pdf: bool | None = None) -> str:
    """The rows as a table a reader reads: the quantity, the thesis's number with its unit
    and precision, ours, the error, the status (linked to its reason), what the scenarios
    say where any was tried, and the keys in a small source column. For the PDF
    (:data:`PDF_LAYOUT`), five columns with widths that fit the page, the id under the
    quantity and the scenarios' sentence under the status."""
    if not records:
        return ""
    if PDF_LAYOUT if pdf is None else pdf:
        return _pdf_table(records, reasons)
    scen = any(r.get("scenarios") for r in records)
    head = "| quantity | thesis | here | error | status |" + (" scenarios |" if scen else "") \
        + " source |"
    lines = [head, "|---|--:|--:|--:|---|" + ("---|" if scen else "") + "---|"]
    for r in records:
        digits = sig_digits(r["published"])
        where = f"{r['section']}, {r['where']}"
        cells = [f"{plain(r['quantity'].replace('|', '/'))} ({where})",
                 with_unit(r["published"], r["unit"], digits),
                 with_unit(r["reproduced"], r["unit"], max(digits, 2))
                 if r["reproduced"] is not None else "not computed",
                 percent(r["rel_error"]), status_cell(r, reasons)]
        if scen:
            cells.append(plain(scenario_sentence(r)))
        cells.append(source_cell(r))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: Set by :func:`assemble` for the LaTeX build: tables get the PDF layout.
PDF_LAYOUT = False


def _pdf_table(records: list[dict], reasons: Reasons | None) -> str:
    # the numbers' columns hold "1.72×10⁻⁶ N m s/rad" and "13201 %" unbroken (at 19 % and
    # 9 % they ran 11 and 7 pt over)
    # a longtable, so that it breaks over pages (a short table is set unbreakable: the
    # chapter-3 rows ran 153 pt past the page's foot)
    lines = ["```{list-table}", ":header-rows: 1", ":class: longtable",
             ":widths: 27 22 22 11 18", "",
             "* - quantity (section, where)", "  - thesis", "  - here", "  - error",
             "  - status"]
    for r in records:
        digits = sig_digits(r["published"])
        here = (with_unit(r["reproduced"], r["unit"], max(digits, 2))
                if r["reproduced"] is not None else "not computed")
        lines += [f"* - {plain(r['quantity'].replace('|', '/'))} ({r['section']}, {r['where']})",
                  "", f"    `{r['id']}`",
                  f"  - {with_unit(r['published'], r['unit'], digits)}", f"  - {here}",
                  f"  - {percent(r['rel_error'])}", f"  - {status_cell(r, reasons)}"]
        sentence = scenario_sentence(r)
        if sentence:
            lines += ["", f"    {plain(sentence)}"]
    return "\n".join(lines) + "\n```\n"


def summary_table(records: list[dict]) -> str:
    """Counts of each status per chapter of the thesis, in both tiers: as printed / within
    engineering tolerance (statuses no row has in either tier are left out)."""
    from .ledger import ENGINEERING_FLOOR, STATUSES, STEP_CAP, counted

    copies = len(records) - len(counted(records))
    present = [s for s in STATUSES
               if any(s in (r["status_printed"], r["status_engineering"]) for r in records)]
    chapters = _chapters(records)
    lines = [f"Each cell: as printed (within one unit of the last printed digit) / within "
             f"engineering tolerance (max(that, {100 * ENGINEERING_FLOOR:g}{NBSP}%, one grid "
             f"step of the study that made the number up to {100 * STEP_CAP:g}{NBSP}%)). "
             f"A number the thesis prints once and the ledger books twice counts once "
             f"({copies} such rows are left out of the counts).\n",
             "| chapter | " + " | ".join(present) + " | all |",
             "|---|" + "--:|" * (len(present) + 1)]
    for c in chapters + ["all"]:
        rows = [r for r in counted(records) if c == "all" or _chapter(r) == c]
        counts = [f"{sum(r['status_printed'] == s for r in rows)} / "
                  f"{sum(r['status_engineering'] == s for r in rows)}" for s in present]
        name = "**all**" if c == "all" else c
        lines.append(f"| {name} | " + " | ".join(counts) + f" | {len(rows)} |")
    return "\n".join(lines) + "\n"


#: The simulated quantities by kind, for the first screen: unit -> (name, why the kind
#: fails, in one sentence). Thesis knowledge: what the ledger's reasons say of each kind.
KINDS = {
    "N m/rad": ("optimal stiffnesses", "they follow the tuned absorber's I2 omega^2, which "
                "the closed form gives as well (forced); at 70 Hz the printed 0.44 is 5 % below "
                "it, and the stiffness tuned at 5 Hz, a small difference of large terms, misses "
                "most"),
    "V/rad": ("tuned gains Kp2", "near -K_rod/(ampl Ke) any tuned absorber gives them; judged "
              "on the stiffness they set, most miss"),
    "N m s/rad": ("optimal dampings", "the steady state has no finite optimum, and no "
                  "simulation protocol tried here reproduces the printed ones"),
    "V s/rad": ("tuned gains D2", "they follow the dampings' fate"),
    "1": ("energy fractions J", "no protocol tried gives the printed values"),
    "%": ("disturbance reductions", "they depend on the unstated protocol; no one run length "
          "gives the printed 41-43 % at every frequency"),
    "rad": ("rms angles", "absolute angles depend on the disturbance's amplitude and the "
            "protocol; with the printed 1 N m they are far larger"),
}


def first_screen(records: list[dict]) -> str:
    """What the ledger says in numbers, for the first screen of the landing page and the
    report: how many printed numbers reproduce as printed, how many are forced, fitted,
    arithmetic, read back or inputs, how many deviate, and per kind of simulated quantity
    the median and worst error with one sentence on why."""
    from .ledger import counted
    from .numbers import tier_counts

    rows = counted(records)
    c = tier_counts(records)
    e = c["engineering"]
    out = [f"**{c['printed']['reproduced']} of the thesis's {len(rows)} printed numbers "
           f"reproduce as printed.** Within engineering tolerance {e['reproduced']} are "
           f"reproduced by a simulation, {e['forced']} forced (the closed form gets it "
           f"too) and {e['fitted']} fitted (the study was chosen to match it); "
           f"{e['arithmetic']} are the thesis's own arithmetic, {e['round-trip']} read "
           f"back, {e['input']} inputs; {e['deviates']} deviate and "
           f"{e['not-reproducible']} need the physical rig.\n",
           "| simulated | numbers | deviate as printed | median error | worst | why |",
           "|---|--:|--:|--:|--:|---|"]
    for unit, (name, why) in KINDS.items():
        sim = [r for r in rows if r["unit"] == unit and r["basis"] == "simulation"]
        dev = [r["rel_error"] for r in sim if r["status_printed"] == "deviates"
               and r["rel_error"] is not None]
        if not sim:
            continue
        median = percent(sorted(dev)[len(dev) // 2]) if dev else ""
        out.append(f"| {name} | {len(sim)} | {len(dev)} | {median} | "
                   f"{percent(max(dev)) if dev else ''} | {why} |")
    return "\n".join(out) + "\n"


def _signed(r) -> str:
    if r["reproduced"] is None or isinstance(r["reproduced"], str):
        return "not computed"
    digits = sig_digits(r["published"])
    return (f"{with_unit(r['reproduced'], r['unit'], digits)} "
            f"({num(100 * (r['reproduced'] / r['published'] - 1), 2)}{NBSP}%)")


def deviations_list(records: list[dict], reasons: Reasons | None = None) -> str:
    """Every deviating and not-reproducible row with a link to its reason and what the
    scenarios say, by chapter."""
    reasons = reasons or Reasons(records)
    out = []
    for chapter in _chapters(records):
        rows = [r for r in records if _chapter(r) == chapter
                and r["status"] in ("deviates", "not-reproducible")]
        if not rows:
            continue
        out.append(f"### {'Chapter ' + chapter if chapter.isdigit() else 'Appendix ' + chapter}"
                   f" ({len(rows)})\n")
        for r in rows:
            digits = sig_digits(r["published"])
            line = (f"- **`{r['id']}`** {plain(r['quantity'])} ({r['section']}, {r['where']}), "
                    f"*{r['status']}*: the thesis gives {with_unit(r['published'], r['unit'], digits)}, "
                    f"here {_signed(r)}; {reasons.link(r, 'the reason')}.")
            if r["status_engineering"] != r["status"]:
                line += (f" Within engineering tolerance ({num(100 * r['tolerance_engineering'], 2)}"
                         f"{NBSP}%): *{r['status_engineering']}*.")
            sentence = scenario_sentence(r)
            if sentence:
                line += f" {plain(sentence)}"
            out.append(line)
        out.append("")
    return "\n".join(out) + "\n"


def all_rows_table(records: list[dict]) -> str:
    """Every ledger row, one line each, with its numbers: the quantity and where it is, the
    thesis's value and ours, its status (one word where both tolerance tiers agree), the
    scenario that explains it, and its id in a small source column. Six columns, so that
    the table fits the page's column and no number breaks over lines."""
    if PDF_LAYOUT:
        return _pdf_all_rows(records)
    lines = ["| quantity (where) | thesis | here | status | best scenario | source |",
             "|---|--:|--:|---|---|---|"]
    for r in records:
        digits = sig_digits(r["published"])
        here = (with_unit(r["reproduced"], r["unit"], digits) if r["reproduced"] is not None
                else "")
        best = scenario_name(r["best_scenario"]) if r.get("best_scenario") else ""
        lines.append(f"| {plain(r['quantity'].replace('|', '/'))} ({r['section']}, {r['where']}) | "
                     f"{with_unit(r['published'], r['unit'], digits)} | {here} | "
                     f"{status_tiers(r)} | {best} | `{r['id']}` |")
    return "\n".join(lines) + "\n"


def status_tiers(r) -> str:
    """A row's status in both tolerance tiers: one word where they agree ("input"), else
    the printed tier's, then the engineering tier's ("deviates; reproduced within
    engineering tolerance")."""
    if r["status_printed"] == r["status_engineering"]:
        return r["status_printed"]
    return f"{r['status_printed']}; {r['status_engineering']} within engineering tolerance"


def _pdf_all_rows(records: list[dict]) -> str:
    """The every-row table for the PDF: five columns that fit the page, the id under the
    quantity."""
    lines = ["```{list-table}", ":header-rows: 1", ":class: longtable",
             ":widths: 30 22 22 14 12", "",
             "* - quantity (where)", "  - thesis", "  - here", "  - status", "  - scenario"]
    for r in records:
        digits = sig_digits(r["published"])
        here = (with_unit(r["reproduced"], r["unit"], digits) if r["reproduced"] is not None
                else "")
        lines += [f"* - {plain(r['quantity'].replace('|', '/'))} ({r['section']}, {r['where']})",
                  "", f"    `{r['id']}`", f"  - {with_unit(r['published'], r['unit'], digits)}",
                  f"  - {here}", f"  - {status_tiers(r)}",
                  f"  - {scenario_name(r['best_scenario']) if r.get('best_scenario') else ''}"]
    return "\n".join(lines) + "\n```\n"


_BOUND = {">=": "at least", "<=": "at most", ">": "above", "<": "below", "=": ""}


def check_sentence(k) -> str:
    value = num(k["value"], 4) if isinstance(k["value"], float) else str(k["value"])
    between = re.fullmatch(r">=? (\S+) and <=? (\S+)", str(k["bound"]))
    op, _, ref = str(k["bound"]).partition(" ")
    need = _BOUND.get(op)
    if between:  # ">= 0.99 and <= 1.01"
        needs = f"{between.group(1)} to {between.group(2)}"
    elif need is None:
        needs = str(k["bound"])
    else:
        needs = f"{need} {ref}".strip()
    verdict = "holds" if k["ok"] else "fails"
    if isinstance(k["value"], str):
        return f"{k['what']}: {value}, as needed; {verdict}" if k["ok"] else \
            f"{k['what']}: {value}, needs {needs}; {verdict}"
    return f"{k['what']}: {value}, needs {needs}; {verdict}"


def _claim_checks(group: dict, indent: str = "  ") -> list[str]:
    """A group's checks as sentences with their numbers (the source keys in a small
    column), then its caveats and what it leaves untested."""
    out = []
    if group["checks"]:
        out.append(f"{indent}| check | source |\n{indent}|---|---|")
        for k in group["checks"]:
            keys = " ".join(f"`{key.strip()}`" for key in re.split(r"\s*[/*+-]\s+|\s+[/*]\s*",
                                                                str(k["of"])) if key.strip())
            out.append(f"{indent}| {plain(check_sentence(k))}. | {keys} |")
        out.append("")
    for cav in group["caveats"]:
        out.append(f"{indent}- Caveat: {plain(cav)}.")
    if group["untested"]:
        out.append(f"{indent}- Not tested: {plain(group['untested'])}.")
    return out


def claims_list(claims: list[dict]) -> str:
    """The thesis's conclusions: its sentence, our reading, the verdict and the checks for
    it, each a sentence with its number; then each further line of evidence with its own
    verdict."""
    out = []
    for c in claims:
        out.append(f"- **{c['section']} ({c['id']})**: *\u201c{c.get('quote', '')}\u201d* "
                   f"Tested as: {c['text']} **Verdict: {c['verdict']}.**\n")
        out += _claim_checks(c)
        for line in c.get("lines", []):
            out.append(f"  - *Beside it, {line['name']}*: **{line['verdict']}.**\n")
            out += _claim_checks(line, "    ")
        out.append("")
    return "\n".join(out) + "\n"


def rows_in_words(ids: list[str]) -> list[str]:
    """Ledger rows in a reader's words (:func:`row_labels`), each on one line and set for
    Markdown (its underscores escaped), for a list in running prose."""
    return [label.replace("_", "\\_") for label in row_labels(ids, width=10**4)]


def _signed_list(group) -> str:
    """Rows in words with the scenario's error, signed: "Fig. 3.10: rms θ1 without TMD at
    5 Hz (−100 %); ..." (their ids are in the every-row table)."""
    def signed(r, sc):  # as percent(), with a plus sign above zero
        rel = sc["value"] / r["published"] - 1
        text = percent(rel)
        return "+" + text if rel > 0 and not text.startswith("0" + NBSP) else text

    labels = rows_in_words([r["id"] for r, _ in group])
    return "; ".join(f"{label} ({signed(r, sc)})" for label, (r, sc) in zip(labels, group))


def scenarios_section(records: list[dict]) -> str:
    """Per scenario: its hypothesis and source, what it was fitted to, whether it is an
    explanation or (too few rows held out) a description, the held-out rows it predicts in
    each tier and those it contradicts, and its figure (and its fit's)."""
    from . import scenarios as scenario_files
    from .forensics import load_scenarios

    out = []
    for s in load_scenarios():
        rows = [(r, sc) for r in records for sc in r.get("scenarios") or ()
                if sc["name"] == s["name"]]
        fitted = [(r, sc) for r, sc in rows if sc["role"] == "fitted"]
        held = [(r, sc) for r, sc in rows if sc["role"] == "predicted"]
        printed = [(r, sc) for r, sc in held if sc["within_printed"]]
        eng = [(r, sc) for r, sc in held if sc["within_engineering"] and not sc["within_printed"]]
        bad = [(r, sc) for r, sc in held if not sc["within_engineering"]]
        kind = scenario_files.kind(s)
        out += [f"### {s['name']}\n", f"*Hypothesis:* {readable(s['hypothesis'])}\n",
                f"*Source in the thesis:* {readable(s['source'])}\n"]
        if scenario_files.kind(s) == "consistency":  # the others' history is in their file
            out.append(f"*When its values were set:* {readable(s['history'])}\n")
        if fitted:
            what = (f"the {param_words(s['fit']['param'])} fitted by least squares"
                    if "fit" in s else "choices made")
            out.append(f"*Fitted to* ({what}; these rows are no evidence): "
                       f"{_signed_list(fitted)}.\n")
        verdict = {"explanation": "tested as an **explanation**",
                   "consistency": "a **consistency check**, not an explanation",
                   "description": f"a **description**, not an explanation: fewer than "
                                  f"{scenario_files.MIN_HELD_OUT} rows are held out"}[kind]
        def values(group):  # a value compared with several printed copies counts once
            return len({s["claims"][r["id"]] for r, _ in group})

        out.append(f"Of its {len(rows)} rows: {len(fitted)} fitted, {len(held)} held "
                   f"out ({values(held)} distinct values); so it is {verdict}. Held out, it "
                   f"predicts {len(printed)} as printed and {len(eng)} more within engineering "
                   f"tolerance ({values(printed + eng)} distinct values), and contradicts "
                   f"{len(bad)}.\n")
        for title, group in (("Predicted as printed", printed),
                             ("Predicted within engineering tolerance", eng),
                             ("Contradicted (held out)", bad)):
            if group:
                out.append(f"{title}: {_signed_list(group)}.\n")
        stems = scenario_figure_stems(s["name"], len(s["claims"]))
        out.append(f"```{{figure}} figures/{stems[0]}.png\n:name: {stems[0]}\n\n"
                   f"The rows of scenario {s['name']}: each published number against the main "
                   "reproduction (the thesis as printed, under the fitted protocol) and against "
                   "the scenario: held-out rows green within their engineering tolerance, red "
                   "outside; fitted rows grey"
                   + (f" (in {len(stems)} parts)" if len(stems) > 1 else "")
                   + ".\n\nMade by `pipeline/forensics.py`.\n```\n")
        for k, stem in enumerate(stems[1:], 2):  # a long scenario's further rows
            out.append(f"```{{figure}} figures/{stem}.png\n:name: {stem}\n\n"
                       f"The rows of scenario {s['name']}, part {k} of {len(stems)}.\n\n"
                       "Made by `pipeline/forensics.py`.\n```\n")
        if "fit" in s:
            fit_rows = "; ".join(rows_in_words(s["fit"]["rows"]))
            out.append(f"```{{figure}} figures/fig-forensics-fit-{s['name']}.png\n"
                       f":name: fig-forensics-fit-{s['name']}\n:width: 75%\n\n"
                       f"The least-squares fit of the {param_words(s['fit']['param'])} to "
                       f"{fit_rows}: each row's residual and their sum of squares against "
                       "the parameter, the fit and its one-sigma interval shaded (none with "
                       "one row, solved exactly).\n\nMade by `pipeline/forensics.py`.\n```\n")
    return "\n".join(out) + "\n"


def chapter_verdict(records: list[dict], chapters: tuple, name: str) -> str:
    """The rows of `chapters` off the thesis as printed: which a scenario predicts (held
    out), which only a fitted scenario describes, which contradict every scenario tried,
    which no scenario computes. A number booked twice counts once."""
    from .ledger import counted

    rows = [r for r in counted(records) if _chapter(r) in chapters
            and r["status"] in ("deviates", "not-reproducible")]
    explained = [r for r in rows if r.get("best_scenario")]
    rest = [r for r in rows if not r.get("best_scenario")]
    held = [r for r in rest if any(sc["role"] == "predicted" for sc in r.get("scenarios") or ())]
    fitted_only = [r for r in rest if r.get("scenarios") and r not in held]
    untried = [r for r in rest if not r.get("scenarios")]

    def ids(group):  # in words (their ids are in the every-row table)
        return "; ".join(rows_in_words([r["id"] for r in group])) or "none"

    by = {}
    for r in explained:
        by.setdefault(r["best_scenario"], []).append(r)
    out = [f"Of the {len(rows)} rows of {name} that the thesis as printed does not give, "
           f"{len(explained)} are predicted by a named scenario that did not see them "
           f"(within engineering tolerance), {len(fitted_only)} are only described by a "
           f"scenario fitted to them, {len(held)} contradict every scenario that predicts "
           f"them, and {len(untried)} no scenario computes (each has its own reason "
           "below).\n"]
    out += [f"- Predicted by the {scenario_name(n)} scenario: {ids(group)}."
            for n, group in sorted(by.items())]
    out += [f"- Only described (fitted): {ids(fitted_only)}.",
            f"- Contradicting every scenario that predicts them: {ids(held)}.",
            f"- Computed by no scenario: {ids(untried)}."]
    return "\n".join(out) + "\n"


def chapter3_verdict(records: list[dict]) -> str:
    return chapter_verdict(records, ("3", "A", "B"), "chapter 3 and appendices A and B")


def trajectory_table(numbers: dict) -> str:
    """The printed law's iterates against the thesis's tuned Kp2 and D2 (4.3), per start and
    frequency: the errors after 10 iterations and at the iteration closest in D2."""
    lines = ["| at | start | start (Kp2, D2) | stop | Kp2 after 10 | D2 after 10 | "
             "closest in D2: iteration, Kp2, D2 |", "|---|---|---|---|--:|--:|---|"]

    def pct(x):  # signed, 3 digits as printed: +67300 %, not +6.73e+04 %
        return "" if x is None else (("+" if x > 0 else "")
                                     + f"{num(float(f'{100 * x:.3g}'), 3)}{NBSP}%")

    for tag in ("5hz", "30hz", "70hz"):
        for start in TRAJECTORY_START_WORDS:
            key = f"trajectory.{start}.{tag}"
            if f"{key}.start" not in numbers:
                continue
            kp, d2 = numbers[f"{key}.start"]
            stop = plain(str(numbers[f"{key}.stop"]))
            words = TRAJECTORY_START_WORDS[start]
            head = f"| {tag[:-2]} Hz | {words} | {num(kp, 5, trim=True)}, {fmt(d2)} | {stop} |"
            if f"{key}.Kp2" not in numbers:
                lines.append(f"{head} | | |")
                continue
            lines.append(f"{head} "
                         f"{pct(numbers[f'{key}.kp_error_at_10'])} | "
                         f"{pct(numbers[f'{key}.d2_error_at_10'])} | "
                         f"{numbers[f'{key}.closest_iteration']}, "
                         f"{pct(numbers[f'{key}.closest_kp_error'])}, "
                         f"{pct(numbers[f'{key}.closest_d2_error'])} |")
    out = "\n".join(lines) + "\n\n"
    out += "\n".join(f"- {tag[:-2]} Hz: {numbers[f'trajectory.verdict_{tag}']}."
                      for tag in ("5hz", "30hz", "70hz")) + "\n"
    return out


def _chapter(r) -> str:
    return r["section"].split(".")[0]


def _chapters(records):
    return sorted({_chapter(r) for r in records}, key=lambda c: (not c.isdigit(), c.zfill(2)))


# ---- under each thesis figure: where it came from, and its ledger rows ------------------

_FIGURE_BLOCK = re.compile(r"^```\{figure\} figures/(fig-([0-9A-C]+)-(\d+))\.png\n.*?^```\n",
                           re.M | re.S)


def figure_numbers(where: str) -> set[str]:
    """The thesis figures a ledger row's `where` names: "Figs 2.6, 2.7" -> {"2-6", "2-7"}."""
    if not where.startswith("Fig"):
        return set()
    return {f"{a}-{b}" for a, b in re.findall(r"([0-9A-C]+)\.(\d+)[a-z]?", where)}


def provenance() -> dict[str, tuple[str, list[str]]]:
    """Figure stem -> (the stage that draws it, the recorded runs it shows): the runs the
    stage named for the figure, else every run the stage read or recorded (from the
    dependency files the stages write)."""
    out = {}
    for dep in sorted((BUILD / "deps").glob("*.d")):
        stage = dep.stem
        named = stage_record(stage).get("figure_runs", {})
        for line in dep.read_text().splitlines():
            if " &: " not in line:
                continue
            targets, _, rest = line.partition(" &: ")
            files = rest.split("|")[0].split() + targets.split()
            runs = sorted({Path(p).name for p in files
                           if p.startswith("data/runs/") and p.endswith(".h5")})
            for t in targets.split():
                if t.startswith("build/figures/") and t.endswith(".png"):
                    stem = Path(t).stem
                    out[stem] = (stage, named.get(stem, runs))
    return out


_THESIS_LABEL = re.compile(r"\s*\(?[Tt]hesis\s+Figs?\.?\s*[0-9A-C]+\.\d+[a-z]?\)?\.?")


def provenance_line(stage: str, runs: list[str]) -> str:
    """One short line under a figure: the stage that drew it and the recorded runs it shows."""
    if runs:
        return (f"Made by `pipeline/{stage}.py` from the run{'s' if len(runs) > 1 else ''} "
                + ", ".join(f"`data/runs/{r}`" for r in runs) + ".")
    return f"Made by `pipeline/{stage}.py` from the models (no recording)."


def annotate_figures(text: str, records: list[dict], made_by: dict,
                     reasons: Reasons | None = None, shown: set | None = None) -> str:
    """Each thesis figure's caption starts with the thesis's number, once ("Fig. 3.9."),
    and ends in a short provenance line; its ledger rows follow it (their ids are added to
    `shown`)."""
    def add(m):
        stem, number = m.group(1), f"{m.group(2)}-{m.group(3)}"
        block = m.group(0)
        head, _, body = block.partition("\n\n")
        caption = _THESIS_LABEL.sub("", body[:-len("```\n")].rstrip("\n"), count=1)
        caption = re.sub(r"\s+\.", ".", caption).strip()
        label = f"**Fig. {number.replace('-', '.')}.** "
        stage, runs = made_by.get(stem, (None, []))
        legend = f"\n\n{provenance_line(stage, runs)}" if stage else ""
        parts = [f"{head}\n\n{label}{caption}{legend}\n```\n"]
        rows = [r for r in records if number in figure_numbers(r["where"])]
        if rows:
            parts.append("\n" + ledger_table(rows, f"rows-{number}", reasons))
            if shown is not None:
                shown.update(r["id"] for r in rows)
        return "".join(parts)

    return _FIGURE_BLOCK.sub(add, text)


# ---- pages a person reads: one page per section, at most WORD_BUDGET words -------------

#: The most words a page of the book may have.
WORD_BUDGET = 4000
#: A page whose source has more words than this is split at its sections ("## ").
SPLIT_ABOVE = 2500
#: Pages that stay whole whatever their length.
NO_SPLIT = {"intro", "reasons"}


def words(markdown: str, folder: Path | None = None) -> int:
    """About how many words a reader sees in `markdown` (its {include}d tables counted,
    directives' options and labels not)."""
    def include(m):
        path = (folder / m.group(1)) if folder else None
        return path.read_text() if path and path.exists() else ""

    text = re.sub(r"```\{include\} (\S+)\n```", include, markdown)
    text = re.sub(r"^:\w+:.*$|^\(\S+\)=$|^```.*$", "", text, flags=re.M)
    return len(re.findall(r"[A-Za-z0-9][\w.,'%-]*", text))


def split_page(text: str) -> list[tuple[str, str]]:
    """A page cut at its "## " headings: [(slug, markdown)], the first part keeping the
    page's own title; each later part's heading becomes its page's title."""
    chunks, labels = [[]], []
    for line in text.splitlines(keepends=True):
        if re.fullmatch(r"\(\S+\)=\n?", line):
            labels.append(line)  # a label goes with what follows it
            continue
        if line.startswith("## "):
            chunks.append([])
        chunks[-1] += labels + [line]
        labels = []
    chunks[-1] += labels
    out = [("", "".join(chunks[0]))]
    for chunk in chunks[1:]:
        i = next(k for k, ln in enumerate(chunk) if ln.startswith("## "))
        title = chunk[i][3:].strip()
        out.append((title, "".join(chunk[:i]) + f"# {title}\n" + "".join(chunk[i + 1:])))
    return out


def split_pages(folder: Path, toc: dict) -> dict:
    """Split every long page of the toc into one page per section (``<page>-<n>.md``, its
    sections in the sidebar under the page); returns the new toc."""
    def walk(entries):
        out = []
        for e in entries:
            e = dict(e)
            name = e.get("file")
            path = folder / f"{name}.md" if name else None
            if path and path.exists() and name not in NO_SPLIT \
                    and words(path.read_text(), folder) > SPLIT_ABOVE:
                parts = split_page(path.read_text())
                if len(parts) > 1:
                    path.write_text(parts[0][1])
                    subs = []
                    for i, (_, body) in enumerate(parts[1:], 1):
                        (folder / f"{name}-{i}.md").write_text(body)
                        subs.append({"file": f"{name}-{i}"})
                    e["sections"] = subs + list(e.get("sections", []))
            out.append(e)
        return out

    toc = dict(toc)
    toc["chapters"] = walk(toc.get("chapters", []))
    return toc


def substitutions() -> dict:
    numbers = {}
    for path in sorted((BUILD / "numbers").glob("*.json")):
        record = json.loads(path.read_text())
        numbers[record["stage"]] = {k: fmt(v) for k, v in record["numbers"].items()}
    numbers["ledger"] = {"rows": len(json.loads((BUILD / "numbers.json").read_text())["entries"])}
    return {"n": numbers}


def assemble(pdf: bool = False) -> Path:
    """The book's sources with their numbers, tables and figures, in :data:`ASSEMBLED`
    (or :data:`ASSEMBLED_PDF` for the PDF's layout); returns that folder."""
    global PDF_LAYOUT
    PDF_LAYOUT = pdf
    folder = ASSEMBLED_PDF if pdf else ASSEMBLED
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(SOURCE, folder)
    shutil.copytree(FIGURES, folder / "figures")
    for name, source in NOTEBOOK_FILES.items():
        shutil.copyfile(source, folder / name)
    api_entries = api_pages.write_pages(folder)
    data = json.loads((BUILD / "numbers.json").read_text())
    records = data["entries"]
    reasons = Reasons(records)
    made_by = provenance()
    shown: dict[str, set] = {}
    for page in sorted(folder.glob("*.md")):
        text = page.read_text()
        shown[page.stem] = set()
        new_text = annotate_figures(text, records, made_by, reasons, shown[page.stem])
        if new_text != text:
            page.write_text(new_text)
    # a chapter's closing table: its rows not already shown under a figure of the book
    seen = set().union(*shown.values())
    for name, keep in TABLES.items():
        rows = [r for r in records if keep(r) and r["id"] not in seen]
        body = ledger_table(rows, name, reasons) or "Every row of it is shown under its figure above.\n"
        atomic_write(folder / "tables" / f"{name}.md", body)
    atomic_write(folder / "tables" / "ledger-summary.md", summary_table(records))
    atomic_write(folder / "tables" / "first-screen.md", first_screen(records))
    claims = data.get("claims", [])
    for name, body in (("report-claims", claims_list(claims)),
                       ("report-deviations", deviations_list(records, reasons)),
                       ("report-scenarios", scenarios_section(records)),
                       ("report-chapter3", chapter3_verdict(records)),
                       ("report-chapter45", chapter_verdict(records, ("4", "5"),
                                                            "chapters 4 and 5")),
                       ("report-trajectory", trajectory_table(
                           stage_record("forensics")["numbers"])),
                       ("report-all", all_rows_table(records))):
        atomic_write(folder / "tables" / f"{name}.md", body)
    atomic_write(folder / "reasons.md", reasons.page())
    toc_path = folder / "_toc.yml"
    toc = yaml.safe_load(toc_path.read_text())
    toc = split_pages(folder, api_pages.add_to_toc(toc, api_entries))
    toc_path.write_text(yaml.safe_dump(toc, sort_keys=False))
    config_path = folder / "_config.yml"
    config = yaml.safe_load(config_path.read_text())
    parse = config.setdefault("parse", {})
    parse.setdefault("myst_enable_extensions", []).append("substitution")
    parse["myst_substitutions"] = substitutions()
    config.setdefault("execute", {})["cache"] = str(notebook_cache())
    sphinx = config.setdefault("sphinx", {})
    sphinx["extra_extensions"] = [*sphinx.get("extra_extensions", []), *api_pages.EXTENSIONS]
    sphinx.setdefault("config", {}).update(api_pages.SPHINX_CONFIG)
    if pdf:
        # one chapter label, the thesis's: LaTeX numbers no chapter or section (it counted
        # the report and the reasons as chapters 1 and 2, so the thesis's chapter 3 was
        # "Chapter 5"); the titles carry the thesis's numbers ("Chapter 3: ...", "(3.2)")
        latex = config.setdefault("sphinx", {}).setdefault("config", {}).setdefault(
            "latex_elements", {})
        latex["preamble"] = latex.get("preamble", "") + "\\setcounter{secnumdepth}{-1}\n"
        # and no running figure number ("Fig. 49:"): the caption starts with the thesis's
        latex["preamble"] += "\\usepackage{caption}\\captionsetup[figure]{labelformat=empty}\n"
        # a line with a long key set as code stretches rather than runs into the margin;
        # a source line (its keys) is set ragged right (the reasons page's "Source: ...,
        # forensics.unnormalized_k_sweep_maxima_30hz." ran 26 pt into the margin)
        latex["preamble"] += ("\\setlength{\\emergencystretch}{3em}\n"
                              "\\newenvironment{sphinxclasssource}{\\raggedright}{\\par}\n")
        # and a key set as code may break after its underscores too, as in the HTML (Sphinx
        # breaks inline literals after . , ; ? ! / only: "f_antires_transmissibility" ran
        # 35 pt into the next column)
        latex["preamble"] += (
            "\\protected\\def\\sphinxbreakunderscore{\\discretionary{\\char`\\_}{}{\\char`\\_}}\n"
            "\\let\\sphinxupquoteplain\\sphinxupquote\n"
            "\\protected\\def\\sphinxupquote#1{\\sphinxupquoteplain"
            "{\\let\\_\\sphinxbreakunderscore#1}}\n")
        # a tall figure leaves room on its page for its caption and provenance line (at the
        # text height, fig-hypothesis-active's caption ran into the page's footer)
        latex["preamble"] += ("\\makeatletter\\AtBeginDocument{\\spx@image@maxheight="
                              "0.75\\textheight}\\makeatother\n")
        # the introduction (the root page, after the contents) is footed as itself, not
        # as "CONTENTS", the mark the table of contents leaves
        latex["tableofcontents"] = ("\\sphinxtableofcontents\n"
                                    "\\markboth{Introduction}{Introduction}\n")
        # a figure stays where the text shows it (as floats, chapter 5's drifted up to seven
        # pages past their section: Fig. 5.7's section on page 113, the figure on 120)
        latex["figure_align"] = "H"
        # a chapter starts on the next page, not the next odd one (no blank pages)
        latex["extraclassoptions"] = "openany,oneside"
    config_path.write_text(yaml.safe_dump(config, sort_keys=False))
    return folder


#: An inline code literal as Sphinx writes it: a key (``ch3.torque_500hz``) has one span.
_LITERAL_SPAN = re.compile(r'(<code class="docutils literal notranslate"><span class="pre">)'
                           r'([^<\s]+)(</span>)')


def key_breaks(html: str) -> str:
    """A key set as code may break over lines only after its dots and underscores: a
    ``<wbr>`` there (the stylesheet keeps it from breaking anywhere else), so that a
    narrow source column shows ``ch3.torque_`` / ``500hz``, never ``ch3.torq`` / ``ue``."""
    return _LITERAL_SPAN.sub(
        lambda m: m.group(1) + re.sub(r"([._/])(?=[^._/])", r"\1<wbr>", m.group(2)) + m.group(3),
        html)


#: How the HTML is built: every warning an error (a broken reference, a notebook whose
#: cell raised), all of them reported before it stops.
HTML_BUILD = ["--builder", "html", "-W", "-n", "--keep-going"]


def build(sources: Path = ASSEMBLED) -> None:
    work = BUILD / ".book-build"
    if work.exists():
        shutil.rmtree(work)
    cmd = [str(Path(sys.executable).parent / "jupyter-book"), "build", str(sources),
           "--path-output", str(work), *HTML_BUILD]
    subprocess.run(cmd, check=True)
    html = work / "_build" / "html"
    for page in html.glob("*.html"):
        page.write_text(key_breaks(page.read_text()))
    if OUTPUT.exists():
        shutil.rmtree(OUTPUT)
    html.rename(OUTPUT)
    shutil.rmtree(work)
    print(f"book: {OUTPUT / 'index.html'}")


PDF = BUILD / "book.pdf"
TEX_HINT = ("a PDF needs a TeX installation with latexmk, for example on Debian: apt-get install "
            "--no-install-recommends latexmk texlive-latex-extra texlive-fonts-recommended "
            "texlive-fonts-extra texlive-xetex fonts-freefont-otf")


def build_pdf(sources: Path = ASSEMBLED_PDF) -> None:
    """The book as a PDF through LaTeX (Jupyter Book's pdflatex builder), to build/book.pdf."""
    work = BUILD / ".book-pdf"
    if work.exists():
        shutil.rmtree(work)
    cmd = [str(Path(sys.executable).parent / "jupyter-book"), "build", str(sources),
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
    sources = assemble(pdf=pdf)
    try:
        build_pdf(sources) if pdf else build(sources)
    except subprocess.CalledProcessError as exc:
        print(f"book: jupyter-book failed (exit {exc.returncode})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
