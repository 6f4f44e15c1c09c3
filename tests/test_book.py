"""The book builds offline, with its figures, and its math renders."""

import html as html_lib
import json
import re
import shutil
import subprocess
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from pipeline import book

FIGURES = ["fig-2-6", "fig-2-7", "fig-2-8", "fig-2-13", "fig-2-17", "fig-2-18", "fig-2-19"]


@pytest.fixture
def html(book_html):
    return book_html


def test_chapter2_has_figures_table_and_local_math(html):
    # chapter 2 is one page per thesis section: chapter-2.html, chapter-2-1.html, ...
    page = "".join(p.read_text().replace("<wbr>", "")  # the keys' break opportunities
                   for p in sorted(html.glob("chapter-2*.html")))
    for stem in FIGURES:
        assert re.search(rf'src="_images/{stem}\.png"', page), stem
        assert (html / "_images" / f"{stem}.png").is_file()
    assert "payload.phase_lead" in page  # the generated ledger table
    assert '_static/mathjax/tex-chtml.js' in page
    assert (html / "_static" / "mathjax" / "tex-chtml.js").is_file()
    # nothing is fetched from the network
    assert not re.search(r'<(script|link|img)[^>]+(src|href)="(https?:)?//', page)
    # the numbers in the prose come from the stages, not from the text
    assert "{{" not in page


def test_every_figure_is_in_the_book(html, pipeline_built):
    made = {p.stem for p in (pipeline_built / "figures").glob("fig-*.png")}
    shown = {p.stem for p in (html / "_images").glob("fig-*.png")}
    assert made and made <= shown, sorted(made - shown)
    for page in ("chapter-2.html", "chapter-3-3.html", "chapter-5.html"):
        text = (html / page).read_text()
        assert "{{" not in text and "_static/mathjax/tex-chtml.js" in text


@pytest.mark.long  # end to end: a browser, or the guide's commands
@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed")
def test_math_renders_in_a_headless_browser(html, tmp_path):
    cmd = ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path}", "--virtual-time-budget=10000",
           "--dump-dom", (html / "chapter-2-1.html").as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    # MathJax replaces each formula by an <mjx-container>; without it the TeX stays as text.
    assert dom.count("<mjx-container") > 20


# What the browser test reads from each page once it has loaded and MathJax has typeset
# it: its images, its links, its anchors, MathJax's output and errors, every resource
# the page fetched (the Resource Timing API), and three layout checks.
PAGE_CHECKS = """async () => {
  if (window.MathJax && MathJax.startup && MathJax.startup.promise) await MathJax.startup.promise;
  await Promise.all([...document.images].map(i => i.decode().catch(() => null)));
  const d = document;
  return {
    imgs: [...d.images].map(i => [i.getAttribute('src'), i.complete && i.naturalWidth > 0]),
    links: [...d.querySelectorAll('a[href]')].map(a => a.getAttribute('href')),
    anchors: [...d.querySelectorAll('[id]')].map(e => e.id),
    mjx: d.querySelectorAll('mjx-container').length,
    merror: d.querySelectorAll('mjx-merror').length,
    resources: performance.getEntriesByType('resource').map(e => e.name),
    // a table wider than its box would scroll: [its width, the box's]
    wide: [...d.querySelectorAll('.pst-scrollable-table-container')]
      .filter(c => c.scrollWidth > c.clientWidth + 1).map(c => [c.scrollWidth, c.clientWidth]),
    // a number cell whose text runs over more than one line
    broken: [...d.querySelectorAll('td.text-right')].filter(td => {
      const w = d.createTreeWalker(td, NodeFilter.SHOW_TEXT), lines = new Set();
      for (let n = w.nextNode(); n; n = w.nextNode()) {
        if (!n.textContent.trim()) continue;
        const r = d.createRange(); r.selectNodeContents(n);
        for (const x of r.getClientRects()) lines.add(Math.round(x.bottom));
      }
      return lines.size > 1;
    }).map(td => td.textContent.trim()),
    // a key set as code in a table broken inside a word: each run between the <wbr>s
    // the build puts after dots and underscores is one text node, kept on one line
    midword: [...d.querySelectorAll('table code')].filter(c => {
      const w = d.createTreeWalker(c, NodeFilter.SHOW_TEXT);
      for (let n = w.nextNode(); n; n = w.nextNode()) {
        if (/\\s/.test(n.textContent)) continue;
        const r = d.createRange(); r.selectNodeContents(n);
        if (new Set([...r.getClientRects()].map(x => Math.round(x.top))).size > 1) return true;
      }
      return false;
    }).map(c => c.textContent),
  };
}"""


@pytest.mark.long  # end to end: a browser, or the guide's commands
@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed")
def test_every_page_in_a_real_browser(html):
    """Every page of the built book, in headless Chromium at pipeline/screens.py's desktop
    window (1280 x 900): every image loaded, every internal link and anchor resolves, the
    math was typeset without a MathJax error, every table fits the column with no number
    broken over lines and no key broken inside a word, and nothing was requested from
    outside the book's folder. A screenshot of each page's first screen goes to
    build/book-screens/first-screen for a reviewer. One browser visits every page in turn."""
    from playwright.sync_api import sync_playwright

    from pipeline.screens import CHROMIUM_ARGS, VIEWPORT, chromium

    pages = sorted(p for p in [*html.glob("*.html"), *html.glob("api/*.html"),
                               *html.glob("notebooks/*.html")]
                   if p.name not in ("genindex.html", "search.html"))
    # a redirect (index.html to the root page) only names its target, itself a page here
    redirects = {p: re.search(r'http-equiv="Refresh" content="0; url=([^"]+)"', p.read_text())
                 for p in pages}
    for page, to in redirects.items():
        if to:
            assert (page.parent / to.group(1)).exists(), (page.name, to.group(1))
    pages = [p for p in pages if not redirects[p]]
    assert len(pages) >= 7
    root = html.resolve()

    def key(path: Path) -> str:  # a page by its place in the book (api/index, not index)
        return str(path.resolve().relative_to(root).with_suffix(""))

    shots = root.parent / "book-screens" / "first-screen"
    shots.mkdir(parents=True, exist_ok=True)
    results, requested = {}, {}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium(), args=CHROMIUM_ARGS)
        tab = browser.new_page(viewport=VIEWPORT)
        tab.on("request", lambda req: requested.setdefault(current, []).append(req.url))
        for page in pages:
            current = key(page)
            tab.goto(page.as_uri(), wait_until="load")
            results[page] = tab.evaluate(PAGE_CHECKS)
            tab.screenshot(path=shots / f"{key(page).replace('/', '-')}.png",
                           animations="disabled")
        browser.close()
    anchors = {key(page): set(r["anchors"]) for page, r in results.items()}
    for page, r in results.items():
        bad = [src for src, ok in r["imgs"] if not ok]
        assert not bad, (page.name, bad)
        for href in r["links"]:
            if re.match(r"^[a-z]+:", href) or href == "#":
                continue  # an external link is not fetched; requests are checked below
            target, _, frag = href.partition("#")
            to = page.parent / target if target else page
            if target:
                assert to.exists(), (page.name, href)
            if frag and to.suffix == ".html" and key(to) in anchors:
                assert frag in anchors[key(to)], (page.name, href)
        assert r["merror"] == 0, page.name
        assert not r["wide"], (page.name, "a table wider than the column", r["wide"])
        assert not r["broken"], (page.name, "numbers broken over lines", r["broken"][:5])
        assert not r["midword"], (page.name, "keys broken mid-word", r["midword"][:5])
        if "math notranslate" in page.read_text():
            assert r["mjx"] > 0, f"{page.name}: the math was not typeset"
        for res in [*r["resources"], *requested.get(key(page), [])]:
            if res.startswith("data:"):
                continue  # inline, fetched from nowhere
            where = Path(unquote(urlparse(res).path)).resolve()
            assert res.startswith("file://") and root in where.parents, (page.name, res)
        assert (shots / f"{key(page).replace('/', '-')}.png").stat().st_size > 10_000, \
            page.name


DIAGRAMS = ["dia-1-3", "dia-2-3", "dia-2-10", "dia-2-11", "dia-2-16", "dia-3-1", "dia-3-13",
            "dia-4-1", "dia-4-2", "dia-5-4", "dia-C-1"]


def test_the_drawn_diagrams_are_in_the_book(html):
    """The eleven diagrams of pipeline/diagrams.py are among the built book's images."""
    shown = {p.stem for p in (html / "_images").glob("dia-*.png")}
    assert set(DIAGRAMS) <= shown, sorted(set(DIAGRAMS) - shown)


THESIS_FIGURES = (["2-5", "2-6", "2-7", "2-8", "2-12", "2-13", "2-14", "2-17", "2-18", "2-19"]
                  + [f"3-{i}" for i in (2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 14, 15, 17, 19, 20, 21)]
                  + [f"4-{i}" for i in range(3, 9)] + ["5-2", "5-3", "5-5", "5-6", "5-7", "5-8"]
                  + ["A-1", "A-2", "B-1", "B-2"])


def test_every_thesis_figure_has_its_label_provenance_and_ledger_rows(html):
    records = json.loads((book.BUILD / "numbers.json").read_text())["entries"]
    # the keys' break opportunities (<wbr>, pipeline/book.py key_breaks) left out
    pages = {p.name: p.read_text().replace("<wbr>", "") for p in html.glob("*.html")}
    for number in THESIS_FIGURES:
        label = f"fig-{number}".lower()  # Sphinx lower-cases the ids
        page = [t for t in pages.values() if f'id="{label}"' in t]
        assert len(page) == 1, label  # the label carries the thesis's number, once
        text = page[0]
        after = text[text.index(f'id="{label}"'):]
        after = after[:after.find("<figure", 10) if "<figure" in after[10:] else None]
        dotted = number.replace("-", ".")
        # one label, the thesis's number, and a short provenance line
        assert f"Fig. {dotted}.</strong>" in after, label
        assert after.count(f"Fig. {dotted}.") == 1 and "Made by" in after, label
        rows = [r["id"] for r in records if number in book.figure_numbers(r["where"])]
        for rid in rows:  # its ledger rows follow it, before the next figure
            assert f">{rid}<" in after, (label, rid)
    # a run-based figure names its runs, a model-based one says it has none
    ch2 = next(t for t in pages.values() if 'id="fig-2-6"' in t and 'id="fig-2-7"' in t)
    fig = ch2[ch2.index('id="fig-2-6"'):ch2.index('id="fig-2-7"')]
    assert "data/runs/frf-pato.h5" in fig and "frf-tmd.h5" not in fig  # its own run only
    assert "from the models (no recording)" in pages["chapter-3-2.html"]


def test_figure_numbers_reads_the_ledger_where():
    assert book.figure_numbers("Figs 2.6, 2.7") == {"2-6", "2-7"}
    assert book.figure_numbers("Fig. 3.14a") == {"3-14"}
    assert book.figure_numbers("Fig. B.1b") == {"B-1"}
    assert book.figure_numbers("eq. 2.15") == set()


def test_the_report_accounts_for_every_row_and_claim(html):
    data = json.loads((book.BUILD / "numbers.json").read_text())
    report = "".join(p.read_text() for p in sorted(html.glob("report*.html")))
    page = html_lib.unescape(re.sub(r"<[^>]+>", "", report))
    for r in data["entries"]:
        assert r["id"] in page, r["id"]
    deviations = (book.ASSEMBLED / "tables" / "report-deviations.md").read_text()
    for r in data["entries"]:
        listed = f"**`{r['id']}`**" in deviations
        assert listed == (r["status"] in ("deviates", "not-reproducible")), r["id"]
    all_rows = (book.ASSEMBLED / "tables" / "report-all.md").read_text()
    rows = [line for line in all_rows.splitlines()[2:] if line.startswith("| ")]
    assert len(rows) == len(data["entries"])
    assert [line.rsplit("| `", 1)[1][:-3] for line in rows] == [r["id"] for r in data["entries"]]
    assert len(data["claims"]) >= 8
    for c in data["claims"]:
        assert f"({c['id']})" in page and f"Verdict: {c['verdict']}." in page
    for name in ("inferred-I2", "payload-alone-d1", "unnormalized-power"):
        assert f"fig-forensics-{name}" in report
    assert "{{" not in page


def test_the_guides_commands_are_ones_the_cli_accepts():
    """Every `$ tmd ...` line of the experimenter's guide parses with the real CLI."""
    import shlex

    from tmd.cli import build_parser

    lines = [ln.split("$ ", 1)[1].split("  #")[0].strip()
             for ln in (book.SOURCE / "guide.md").read_text().splitlines()
             if ln.startswith("$ tmd ")]
    assert len(lines) >= 8
    for line in lines:
        argv = shlex.split(line)[1:]
        try:
            build_parser().parse_args(argv)
        except SystemExit as exc:  # argparse's way of saying no
            pytest.fail(f"the guide's command is refused: {line} ({exc})")


@pytest.mark.long  # end to end: a browser, or the guide's commands
def test_the_guides_virtual_rig_transcripts_are_what_the_commands_print(tmp_path,
                                                                         monkeypatch):
    """Each `$ tmd ...` of a transcript in the guide, run again on the virtual rig (its run
    files into a temporary folder), prints what the guide shows, paths aside."""
    from conftest import run_tmd

    monkeypatch.chdir(book.ROOT)  # where the guide's commands are typed
    import shlex

    text = (book.SOURCE / "guide.md").read_text()
    blocks = re.findall(r"```text\n(.*?)```", text, re.S)
    cases = []
    for block in blocks:
        for chunk in re.split(r"^(?=\$ tmd )", block, flags=re.M):
            if chunk.startswith("$ tmd "):
                cmd, *out = chunk.rstrip("\n").split("\n")
                cases.append((cmd[2:], out))
    assert len(cases) >= 3

    def unpath(lines):
        return [re.sub(r"(run |-> )\S+", r"\1PATH", ln).rstrip(";") for ln in lines]

    for cmd, expected in cases:
        argv = shlex.split(cmd)[1:]
        argv[argv.index("--json") + 1] = str(tmp_path / "out.json")
        proc = run_tmd(*argv, "--runs", tmp_path)
        assert proc.returncode == 0, (cmd, proc.stderr[-500:])
        printed = [ln for ln in proc.stdout.splitlines() if ln.strip()]
        assert unpath(printed) == unpath(expected), cmd
