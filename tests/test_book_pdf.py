"""The book as a PDF through LaTeX (`make pdf`).

A file of its own, so that pytest-xdist (`--dist loadfile`) can run this build of
a few minutes beside test_book.py's browser test instead of after it."""

import shutil
import subprocess
import sys

import pytest

from pipeline import book


@pytest.fixture
def html(book_html):
    return book_html


@pytest.mark.long  # a LaTeX run of the whole book: minutes on 2 cores
@pytest.mark.skipif(not (shutil.which("latexmk") and shutil.which("xelatex")),
                    reason="no TeX installation (make pdf says what to install)")
def test_make_pdf_builds_the_book_through_latex(html):
    # its sources are build/book-src-pdf, apart from the HTML's, so no other test waits
    subprocess.run([sys.executable, "-m", "pipeline.book", "--pdf"], cwd=book.ROOT,
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    head = book.PDF.read_bytes()[:8]
    assert head.startswith(b"%PDF-") and book.PDF.stat().st_size > 1_000_000
