"""The book builds offline, with its figures, and its math renders."""

import re
import shutil
import subprocess
import sys

import pytest

from pipeline import book

FIGURES = ["fig-2-6", "fig-2-7", "fig-2-8", "fig-2-13", "fig-2-17", "fig-2-18", "fig-2-19"]


@pytest.fixture(scope="module")
def html(pipeline_built):
    subprocess.run([sys.executable, "-m", "pipeline.book"], cwd=book.ROOT, check=True,
                   stdout=subprocess.DEVNULL)
    return book.OUTPUT


def test_chapter2_has_figures_table_and_local_math(html):
    page = (html / "chapter-2.html").read_text()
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
    for page in ("chapter-2.html", "chapter-3.html", "chapter-5.html"):
        text = (html / page).read_text()
        assert "{{" not in text and "_static/mathjax/tex-chtml.js" in text


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed")
def test_math_renders_in_a_headless_browser(html, tmp_path):
    cmd = ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path}", "--virtual-time-budget=10000",
           "--dump-dom", (html / "chapter-2.html").as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    # MathJax replaces each formula by an <mjx-container>; without it the TeX stays as text.
    assert dom.count("<mjx-container") > 20
