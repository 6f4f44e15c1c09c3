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
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from .stage import BUILD, FIGURES, ROOT, atomic_write, stage_record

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


def plain(text: str) -> str:
    """Ledger prose as Markdown text: its identifiers' underscores and stars stay literal."""
    return text.replace("\\", "\\\\").replace("_", "\\_").replace("*", "\\*")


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
            notes.append(plain(" ".join(filter(None, (r["note"], r.get("verdict") and
                                                      f"Against the scenarios: {r['verdict']}.")))))
            status += f" [^{label}-{len(notes)}]"
        quantity = plain(r["quantity"].replace("|", "/"))
        unit = "" if r["unit"] == "1" else f" {r['unit']}"
        scen = ""
        for sc in r.get("scenarios") or ():
            mark = ("fitted" if sc.get("role") == "fitted"
                    else "predicts" if sc["explains"] else "off")
            scen += f"{sc['name']}: {fmt(sc['value'])} ({100 * sc['rel_error']:.2g} %, {mark}) "
        lines.append(f"| `{r['id']}` | {quantity} ({r['section']}, {r['where']}) | "
                     f"{r['published']:.6g}{unit} | {fmt(r['reproduced'])} | {rel} | {status} | "
                     f"{scen.strip()} |")
    body = "\n".join(lines) + "\n"
    if notes:
        body += "\n" + "\n".join(f"[^{label}-{i}]: {n}" for i, n in enumerate(notes, 1)) + "\n"
    return body


def summary_table(records: list[dict]) -> str:
    """Counts of each status per chapter of the thesis, in both tiers: as printed / within
    engineering tolerance."""
    from .ledger import ENGINEERING_FLOOR, STATUSES

    chapters = sorted({r["section"].split(".")[0] for r in records},
                      key=lambda c: (not c.isdigit(), c.zfill(2)))
    lines = [f"Each cell: as printed (within one unit of the last printed digit) / within "
             f"engineering tolerance (max(that, {100 * ENGINEERING_FLOOR:g} %, one grid step "
             "of the study that made the number)).\n",
             "| chapter | " + " | ".join(STATUSES) + " | all |",
             "|---|" + "--:|" * (len(STATUSES) + 1)]
    for c in chapters + ["all"]:
        rows = [r for r in records if c == "all" or r["section"].split(".")[0] == c]
        counts = [f"{sum(r['status_printed'] == s for r in rows)} / "
                  f"{sum(r['status_engineering'] == s for r in rows)}" for s in STATUSES]
        name = "**all**" if c == "all" else c
        lines.append(f"| {name} | " + " | ".join(counts) + f" | {len(rows)} |")
    return "\n".join(lines) + "\n"


def _signed(r) -> str:
    if r["reproduced"] is None or isinstance(r["reproduced"], str):
        return "not computed"
    return f"{fmt(r['reproduced'])} ({100 * (r['reproduced'] / r['published'] - 1):+.2g} %)"


def deviations_list(records: list[dict]) -> str:
    """Every deviating and not-reproducible row with its reason and verdict, by chapter."""
    out = []
    for chapter in _chapters(records):
        rows = [r for r in records if _chapter(r) == chapter
                and r["status"] in ("deviates", "not-reproducible")]
        if not rows:
            continue
        out.append(f"### {'Chapter ' + chapter if chapter.isdigit() else 'Appendix ' + chapter}"
                   f" ({len(rows)})\n")
        for r in rows:
            unit = "" if r["unit"] == "1" else f" {r['unit']}"
            line = (f"- **`{r['id']}`** {plain(r['quantity'])} ({r['section']}, {r['where']}), "
                    f"*{r['status']}*: published {r['published']:.6g}{unit}, reproduced "
                    f"{_signed(r)}. {plain(r['note'])}")
            if r["status_engineering"] != r["status"]:
                line += (f" Within engineering tolerance ({100 * r['tolerance_engineering']:.2g} "
                         f"%): *{r['status_engineering']}*.")
            if r.get("verdict"):
                line += f" **Against the scenarios:** {plain(r['verdict'])}."
            out.append(line)
        out.append("")
    return "\n".join(out) + "\n"


def all_rows_table(records: list[dict]) -> str:
    """Every ledger row, one line each: where it is, its status in each tier and the
    scenario that predicts it, if one does."""
    lines = ["| id | where | as printed | within engineering tolerance | best scenario |",
             "|---|---|---|---|---|"]
    for r in records:
        lines.append(f"| `{r['id']}` | {r['section']}, {r['where']} | {r['status_printed']} | "
                     f"{r['status_engineering']} | {r.get('best_scenario') or ''} |")
    return "\n".join(lines) + "\n"


def _claim_checks(group: dict, indent: str = "  ") -> list[str]:
    out = []
    for k in group["checks"]:
        mark = "holds" if k["ok"] else "fails"
        value = f"{k['value']:.4g}" if isinstance(k["value"], float) else k["value"]
        out.append(f"{indent}- {k['what']}: `{k['of']}` = {value}, needs {k['bound']}: {mark}.")
    out += [f"{indent}- Caveat: {cav}." for cav in group["caveats"]]
    if group["untested"]:
        out.append(f"{indent}- Not tested: {group['untested']}.")
    return out


def claims_list(claims: list[dict]) -> str:
    """The thesis's conclusions: its sentence, our reading, the verdict and the evidence
    for it, and each further line of evidence with its own verdict."""
    out = []
    for c in claims:
        out.append(f"- **{c['section']} ({c['id']})**: *\u201c{c.get('quote', '')}\u201d* "
                   f"Tested as: {c['text']} **Verdict: {c['verdict']}.**")
        out += _claim_checks(c)
        for line in c.get("lines", []):
            out.append(f"  - *Beside it, {line['name']}*: **{line['verdict']}.**")
            out += _claim_checks(line, "    ")
    return "\n".join(out) + "\n"


def _signed_list(group) -> str:
    return ", ".join(f"`{r['id']}` ({100 * (sc['value'] / r['published'] - 1):+.2g} %)"
                     for r, sc in group)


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
        out += [f"### {s['name']}\n", f"*Hypothesis:* {s['hypothesis']}\n",
                f"*Source in the thesis:* {s['source']}\n"]
        if fitted:
            what = (f"`{s['fit']['param']}` fitted by least squares" if "fit" in s
                    else "choices made")
            out.append(f"*Fitted to* ({what}; these rows are no evidence): "
                       f"{_signed_list(fitted)}.\n")
        verdict = ("tested as an **explanation**" if kind == "explanation" else
                   f"a **description**, not an explanation: fewer than "
                   f"{scenario_files.MIN_HELD_OUT} rows are held out")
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
        out.append(f"```{{figure}} figures/fig-forensics-{s['name']}.png\n"
                   f":name: fig-forensics-{s['name']}\n:width: 85%\n\n"
                   f"The rows of scenario {s['name']}: each published number against the main "
                   "reproduction (the thesis as printed, under the fitted protocol) and against "
                   "the scenario: held-out rows green within their engineering tolerance, red "
                   "outside; fitted rows grey. Stage `pipeline/forensics.py`.\n```\n")
        if "fit" in s:
            out.append(f"```{{figure}} figures/fig-forensics-fit-{s['name']}.png\n"
                       f":name: fig-forensics-fit-{s['name']}\n:width: 75%\n\n"
                       f"The least-squares fit of `{s['fit']['param']}` over the rows "
                       f"{', '.join(f'`{r}`' for r in s['fit']['rows'])}: each row's "
                       "residual and their sum of squares against the parameter, the fit "
                       "and its one-sigma interval shaded (none with one row, solved "
                       "exactly). Stage `pipeline/forensics.py`.\n```\n")
    return "\n".join(out) + "\n"


def chapter_verdict(records: list[dict], chapters: tuple, name: str) -> str:
    """The rows of `chapters` off the thesis as printed: which a scenario predicts (held
    out), which only a fitted scenario describes, which contradict every scenario tried,
    which no scenario computes."""
    rows = [r for r in records if _chapter(r) in chapters
            and r["status"] in ("deviates", "not-reproducible")]
    explained = [r for r in rows if r.get("best_scenario")]
    rest = [r for r in rows if not r.get("best_scenario")]
    held = [r for r in rest if any(sc["role"] == "predicted" for sc in r.get("scenarios") or ())]
    fitted_only = [r for r in rest if r.get("scenarios") and r not in held]
    untried = [r for r in rest if not r.get("scenarios")]

    def ids(group):
        return ", ".join(f"`{r['id']}`" for r in group) or "none"

    by = {}
    for r in explained:
        by.setdefault(r["best_scenario"], []).append(r)
    out = [f"Of the {len(rows)} rows of {name} that the thesis as printed does not give, "
           f"{len(explained)} are predicted by a named scenario that did not see them "
           f"(within engineering tolerance), {len(fitted_only)} are only described by a "
           f"scenario fitted to them, {len(held)} contradict every scenario that predicts "
           f"them, and {len(untried)} no scenario computes (each has its own reason "
           "below).\n"]
    out += [f"- Predicted by *{n}*: {ids(group)}." for n, group in sorted(by.items())]
    out += [f"- Only described (fitted): {ids(fitted_only)}.",
            f"- Contradicting every scenario that predicts them: {ids(held)}.",
            f"- Computed by no scenario: {ids(untried)}."]
    return "\n".join(out) + "\n"


def chapter3_verdict(records: list[dict]) -> str:
    return chapter_verdict(records, ("3", "A", "B"), "chapter 3 and appendices A and B")


def trajectory_table(numbers: dict) -> str:
    """The printed law's iterates against the thesis's tuned Kp2 and D2 (4.3), per start and
    frequency: the errors after 10 iterations and at the iteration closest in D2."""
    lines = ["| frequency | start | start (Kp2, D2) | stop | Kp2 after 10 | D2 after 10 | "
             "closest in D2: iteration, Kp2, D2 |", "|---|---|---|---|--:|--:|---|"]

    def pct(x):
        return "" if x is None else f"{100 * x:+.3g} %"

    for tag in ("5hz", "30hz", "70hz"):
        for start in ("printed-optimum", "main-optimum", "unnormalized-power",
                      "absorber-default"):
            key = f"trajectory.{start}.{tag}"
            if f"{key}.start" not in numbers:
                continue
            kp, d2 = numbers[f"{key}.start"]
            stop = plain(str(numbers[f"{key}.stop"]))
            if f"{key}.Kp2" not in numbers:
                lines.append(f"| {tag[:-2]} Hz | {start} | {kp:.5g}, {fmt(d2)} | {stop} | | | |")
                continue
            lines.append(f"| {tag[:-2]} Hz | {start} | {kp:.5g}, {fmt(d2)} | {stop} | "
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


def annotate_figures(text: str, records: list[dict], made_by: dict) -> str:
    """Each thesis figure's caption gains the stage and the runs it came from; its ledger
    rows follow it."""
    def add(m):
        stem, number = m.group(1), f"{m.group(2)}-{m.group(3)}"
        block = m.group(0)
        stage, runs = made_by.get(stem, (None, []))
        if stage:
            src = f"Made by `pipeline/{stage}.py`"
            src += (" from the recorded run" + ("s " if len(runs) > 1 else " ")
                    + ", ".join(f"`data/runs/{r}`" for r in runs) if runs
                    else " (no recorded run)")
            # a last paragraph inside the figure: its legend, under the caption
            block = (block[:-len("```\n")].rstrip("\n")
                     + f"\n\n*Thesis Fig. {number.replace('-', '.')}. {src}.*\n```\n")
        parts = [block]
        rows = [r for r in records if number in figure_numbers(r["where"])]
        if rows:
            parts.append("\n" + ledger_table(rows, f"rows-{number}"))
        return "".join(parts)

    return _FIGURE_BLOCK.sub(add, text)


def substitutions() -> dict:
    numbers = {}
    for path in sorted((BUILD / "numbers").glob("*.json")):
        record = json.loads(path.read_text())
        numbers[record["stage"]] = {k: fmt(v) for k, v in record["numbers"].items()}
    numbers["ledger"] = {"rows": len(json.loads((BUILD / "numbers.json").read_text())["entries"])}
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
    claims = json.loads((BUILD / "numbers.json").read_text()).get("claims", [])
    for name, body in (("report-claims", claims_list(claims)),
                       ("report-deviations", deviations_list(records)),
                       ("report-scenarios", scenarios_section(records)),
                       ("report-chapter3", chapter3_verdict(records)),
                       ("report-chapter45", chapter_verdict(records, ("4", "5"),
                                                            "chapters 4 and 5")),
                       ("report-trajectory", trajectory_table(
                           stage_record("forensics")["numbers"])),
                       ("report-all", all_rows_table(records))):
        atomic_write(ASSEMBLED / "tables" / f"{name}.md", body)
    made_by = provenance()
    for page in sorted(ASSEMBLED.glob("*.md")):
        text = page.read_text()
        new_text = annotate_figures(text, records, made_by)
        if new_text != text:
            page.write_text(new_text)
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
            "--no-install-recommends latexmk texlive-latex-extra texlive-fonts-recommended "
            "texlive-fonts-extra texlive-xetex fonts-freefont-otf")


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
