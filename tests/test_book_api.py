"""The book's API reference and notebooks: every public module has its page with every
name of its ``__all__``, every notebook was executed with outputs on its page, and a
notebook whose cell raises fails the build."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import tmd
from pipeline import api_pages, book

NOTEBOOKS = sorted(p.stem for p in (book.SOURCE / "notebooks").glob("*.md") if p.stem != "index")


def test_every_public_module_has_its_page_with_every_name(book_html):
    for module in tmd.MODULES:
        page = (book_html / "api" / f"tmd.{module}.html").read_text()
        mod = __import__(f"tmd.{module}", fromlist=["__all__"])
        for name in mod.__all__:
            # autodoc gives each documented name an anchor with its full path
            assert f'id="tmd.{module}.{name}"' in page, (module, name)
    index = (book_html / "api" / "index.html").read_text()
    for name, module in tmd.ENTRY_POINTS.items():  # each linked to its module's page
        assert f'href="tmd.{module}.html#tmd.{module}.{name}"' in index, name


def test_the_reference_shows_the_numpydoc_sections(book_html):
    page = (book_html / "api" / "tmd.study.html").read_text()
    entry = page[page.index('id="tmd.study.passive_study"'):]
    entry = entry[:entry.index('<dl class="py')] if '<dl class="py' in entry else entry
    assert "Parameters" in entry and "Returns" in entry
    assert "[Hz]" in entry  # the units, as the docstrings write them


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_every_notebook_ran_and_shows_its_outputs(book_html, name):
    page = (book_html / "notebooks" / f"{name}.html").read_text()
    cells = page.count('class="cell docutils container"')
    outputs = page.count('class="cell_output docutils container"')
    source = (book.SOURCE / "notebooks" / f"{name}.md").read_text()
    assert cells == source.count("```{code-cell}") >= 3
    assert outputs >= cells - 1, (name, cells, outputs)  # at most one cell prints nothing
    # no traceback and nothing on stderr (a warning a reader would have to judge)
    assert "ipythontb" not in page and "output stderr" not in page, name


def test_a_notebook_that_raises_fails_the_build(tmp_path):
    """A book with the real configuration's execution settings and one notebook whose
    cell raises, built as make book builds: the build fails, naming the error."""
    src = tmp_path / "src"
    src.mkdir()
    config = yaml.safe_load((book.SOURCE / "_config.yml").read_text())
    config = {"title": "probe", "execute": {**config["execute"],
                                            "cache": str(tmp_path / "cache")},
              "sphinx": {"config": {k: v for k, v in config["sphinx"]["config"].items()
                                    if k.startswith("nb_")}}}
    (src / "_config.yml").write_text(yaml.safe_dump(config))
    (src / "_toc.yml").write_text("format: jb-book\nroot: probe\n")
    page = (book.SOURCE / "notebooks" / "modes.md").read_text().split("\n---\n", 1)[0]
    (src / "probe.md").write_text(page + "\n---\n\n# Probe\n\n```{code-cell} python\n"
                                  "raise RuntimeError('the probe raised')\n```\n")
    jb = str(Path(sys.executable).parent / "jupyter-book")
    out = subprocess.run([jb, "build", str(src), "--path-output", str(tmp_path / "out"),
                          *book.HTML_BUILD], capture_output=True, text=True)
    assert out.returncode != 0
    assert "the probe raised" in out.stdout + out.stderr


def test_the_notebook_cache_is_new_when_the_package_or_a_run_changes(tmp_path, monkeypatch):
    """jupyter-cache keys a notebook on its cells: a changed tmd module or run file must get
    a cache of its own (the old one removed), or the page would show the old outputs."""
    (tmp_path / "tmd").mkdir()
    module, run = tmp_path / "tmd" / "study.py", tmp_path / "frf.h5"
    module.write_text("x = 1\n")
    run.write_bytes(b"run")
    monkeypatch.setattr(book, "ROOT", tmp_path)
    monkeypatch.setattr(book, "NOTEBOOK_CACHES", tmp_path / "caches")
    monkeypatch.setattr(book, "NOTEBOOK_FILES", {"notebooks/frf.h5": run})
    first = book.notebook_cache()
    first.mkdir(parents=True)
    assert book.notebook_cache() == first  # nothing changed: the same cache, kept
    assert first.exists()
    module.write_text("x = 2\n")
    second = book.notebook_cache()
    assert second != first and not first.exists()
    second.mkdir()
    run.write_bytes(b"another run")
    assert book.notebook_cache() not in (first, second)


def test_the_api_pages_cover_the_modules_and_the_toc():
    toc = yaml.safe_load((book.SOURCE / "_toc.yml").read_text())
    entries = [f"{api_pages.FOLDER}/tmd.{m}" for m in tmd.MODULES]
    added = api_pages.add_to_toc(toc, entries)
    (chapter,) = [c for c in added["chapters"] if c["file"] == api_pages.INDEX]
    assert [s["file"] for s in chapter["sections"]] == entries
    with pytest.raises(ValueError, match="no chapter 'api/index'"):
        api_pages.add_to_toc({"chapters": [{"file": "intro"}]}, entries)
    text = api_pages.module_page("vocabulary")
    assert ".. py:data:: DEFAULT_PROTOCOL" in text and "from rest, a 5 s run" in text
