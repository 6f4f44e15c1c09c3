"""Pages a person reads: a word budget per page, figure text legible at page width, and
prose free of code vocabulary and of unrendered Markdown."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from bs4 import BeautifulSoup

from pipeline import book
from pipeline.stage import NUMBERS

#: The book's text column [CSS px] at a 1280 px window (measured in chromium with
#: pipeline/screens.py; sphinx-book-theme's article width).
COLUMN_PX = 752
#: The smallest legible text in a figure at page width [CSS px].
MIN_TEXT_PX = 8.0
STAGES = re.search(r"^STAGES := (.*?)(?<!\\)$", (book.ROOT / "pipeline" / "stages.mk").read_text()
                   .replace("\\\n", " "), re.M).group(1).split()


@pytest.fixture
def html(book_html):
    return book_html


def _pages(html: Path) -> dict[str, BeautifulSoup]:
    skip = {"search.html", "genindex.html", "index.html"}
    out = {}
    for p in sorted(html.glob("*.html")):
        if p.name not in skip:  # a key's break opportunities (<wbr>) would split its text
            soup = BeautifulSoup(p.read_text().replace("<wbr>", ""), "html.parser")
            out[p.stem] = soup.select_one("article.bd-article") or soup
    return out


def words_of(article) -> int:
    return len(re.findall(r"[A-Za-z0-9][\w.,'%-]*", article.get_text(" ")))


def test_every_page_is_within_the_word_budget(html):
    pages = _pages(html)
    counts = {name: words_of(a) for name, a in pages.items()}
    assert len(counts) >= 14
    over = {n: c for n, c in counts.items() if c > book.WORD_BUDGET}
    assert not over, over
    # chapter 3 is one page per thesis section, and its sections are in the sidebar
    assert {"chapter-3-1", "chapter-3-2", "chapter-3-3"} <= set(counts)


def test_the_word_count_sees_a_long_page():
    long = "<article class='bd-article'>" + "<p>word and number 1.5</p>" * 1100 + "</article>"
    assert words_of(BeautifulSoup(long, "html.parser")) == 4400 > book.WORD_BUDGET


def figure_text() -> dict[str, tuple[float, float]]:
    """Each figure's (width [pt], smallest text [pt]) as the stage drew it, from the
    stages' records (pipeline/stage.py notes them when it saves a figure)."""
    out = {}
    for path in sorted(NUMBERS.glob("*.json")):
        for stem, t in json.loads(path.read_text()).get("figure_text", {}).items():
            small = t["smallest_text_pt"]
            out[stem] = (t["width_pt"], float("inf") if small is None else small)
    return out


def text_px(width_pt: float, font_pt: float, shown_percent: float | None) -> float:
    """A figure's text height on the page [CSS px]: shown at `shown_percent` of the column,
    or at its own size (150 dpi) capped at the column."""
    natural = width_pt / 72 * 150
    shown = COLUMN_PX * shown_percent / 100 if shown_percent else min(natural, COLUMN_PX)
    return font_pt * shown / width_pt


def test_text_pt_at_page_width():
    # the FRF legends: 7 pt in a 7 in figure over the whole column stay 7 pt, too small
    assert 7 * page_width_pt(504, 100) / 504 == pytest.approx(7.0)
    assert 7 * page_width_pt(504, 100) / 504 < MIN_TEXT_PT
    # 9 pt in a 10 in figure at 85 %: 9 * 0.85 * 7/10 = 5.4 pt
    assert 9 * page_width_pt(720, 85) / 720 == pytest.approx(5.355)


def test_text_px_from_size_and_dpi():
    # 9 pt in a 7 in figure over the whole column: 9/504 * 752 = 13.4 px
    assert text_px(504, 9, 100) == pytest.approx(13.43, abs=0.01)
    # 7 pt in a 10 in figure shown at 100 %: 7.3 px, too small
    assert text_px(720, 7, 100) < MIN_TEXT_PX


def _small_text(html) -> tuple[dict, set]:
    shown = {}
    # the pages and the generated tables they include (the report's scenario figures)
    pages = {page: page.read_text() for page in book.ASSEMBLED.rglob("*.md")}
    for page, text in pages.items():
        for m in re.finditer(r"```\{figure\} figures/(\S+)\.png\n((?::\w+:.*\n)*)", text):
            width = re.search(r":width: (\d+)%", m.group(2))
            shown[m.group(1)] = float(width.group(1)) if width else None
    assert len(shown) >= 50
    small, measured = {}, set()
    drawn = figure_text()
    for stem, pct in shown.items():
        if stem not in drawn:
            continue
        measured.add(stem)
        w, font = drawn[stem]
        px = text_px(w, font, pct)
        pt = font * page_width_pt(w, pct) / w  # the text's size as printed at page width
        # every figure's text, the drawn diagrams' (dia-*) too, is also at least
        # MIN_TEXT_PT as printed (the diagrams were 6.2-7.5 pt at their shown widths)
        if px < MIN_TEXT_PX or pt < MIN_TEXT_PT:
            small[stem] = (f"{font:g} pt in {w / 72:.1f} in at {pct or 'natural'} %: "
                           f"{px:.1f} px, {pt:.1f} pt at page width")
    return small, measured


#: The smallest text in a figure as printed at page width [pt] (the FRF legends were 7).
MIN_TEXT_PT = 8.0
#: The page's text column as printed [pt]: the 7 in the figures are drawn for.
PAGE_PT = 7.0 * 72


def page_width_pt(width_pt: float, shown_percent: float | None) -> float:
    """How wide a figure is printed [pt]: its share of the page's column, or its own
    size (150 dpi, in CSS px) capped at the column."""
    if shown_percent:
        return PAGE_PT * shown_percent / 100
    return PAGE_PT * min(width_pt / 72 * 150, COLUMN_PX) / COLUMN_PX


def test_figure_text_is_legible_at_page_width(html):
    small, measured = _small_text(html)
    assert not small, small
    # the tuning figures are measured too (they were 10-12 in wide at 7 pt: 6-7 px)
    assert {"fig-5-2", "fig-5-3", "fig-tuning-noise", "fig-4-8", "fig-tuning-esc"} <= measured
    # and so are the drawn diagrams and the report's scenario figures (in its tables)
    assert {"dia-2-11", "dia-3-13", "dia-4-2", "fig-forensics-loose-solver",
            "fig-forensics-fit-unnormalized-power"} <= measured


def _prose(article):
    """The article's text outside its source columns and source lines (where stage keys
    belong), code blocks and math. Inline code elsewhere counts: a ledger note that names
    a stage key, set as code, is code vocabulary in the prose."""
    for tag in article.select("pre, .math, mjx-container, script, .source"):
        tag.decompose()
    for table in article.select("table"):
        heads = [th.get_text(strip=True).lower() for th in table.select("thead th")]
        if "source" in heads:
            col = heads.index("source")
            for row in table.select("tbody tr"):
                cells = row.find_all("td", recursive=False)
                if len(cells) > col:
                    cells[col].decompose()
    return article.get_text(" ")


def stage_key_pattern(stages=STAGES) -> re.Pattern:
    """``<stage>.<key>``, not a stage's module (``forensics.py``)."""
    return re.compile(r"\b(?:%s)\.(?!py\b)[A-Za-z]\w*" % "|".join(map(re.escape, stages)))


#: A file of the project named in the prose: a path under one of its folders
#: (``data/params/rig.toml``, ``pipeline/``) or a file name by its suffix (``rig.toml``).
FILE_NAME = re.compile(r"(?<![\w/.-])(?:(?:tmd|pipeline|data|tests|book|build)/[\w./-]*"
                       r"|[\w-]+\.(?:py|toml|h5|rrd|json|md|yml|csv))(?![\w/])")
#: Pages whose subject is the commands and files an experimenter types: there a file
#: name set as code (a literal or a block) is the subject, one in plain prose is not.
COMMAND_PAGES = {"guide"}


def _running_prose(article, code: bool = True):
    """:func:`_prose` without the figures' provenance lines ("Made by pipeline/x.py from
    the run data/runs/y.h5", "Drawn by ..."), which are source lines; without its inline
    code too where `code` is false (a command page's literals are its subject)."""
    for p in article.select("figcaption p, figure .legend p"):
        if re.match(r"\s*(Made|Drawn) by\b", p.get_text()):
            p.decompose()
    if not code:
        for c in article.select("code"):
            c.decompose()
    return _prose(article)


def test_the_prose_names_no_files(html):
    """File names belong in source lines, source columns, provenance lines and code
    blocks, not in the sentences a supervisor reads (the bias section said `rig.toml`,
    `tmd/tuning_bias.py`)."""
    pages = _pages(html)
    assert COMMAND_PAGES <= set(pages)
    found = {}
    for name, article in pages.items():
        command = name.split("-")[0] in COMMAND_PAGES  # the guide, or a section of it
        hits = FILE_NAME.findall(_running_prose(article, code=not command))
        if hits:
            found[name] = hits[:5]
    assert not found, found


def test_the_file_check_sees_a_file_name():
    soup = BeautifulSoup("<article><p>the actuator zero of <code>rig.toml</code> and "
                         "<code>tmd/tuning_bias.py</code>, version 1.5, e.g. the run</p>"
                         "<figure><figcaption><p>A map.</p><div class='legend'><p>Made by "
                         "<code>pipeline/forensics.py</code>.</p></div></figcaption></figure>"
                         "<div class='source'><p>Source: <code>data/params/rig.toml</code>"
                         "</p></div></article>", "html.parser")
    assert FILE_NAME.findall(_running_prose(soup.article)) == ["rig.toml", "tmd/tuning_bias.py"]
    # on a command page (the guide) a file name set as code is its subject, one in plain
    # prose is not
    guide = BeautifulSoup("<article><p>Each run goes to <code>data/runs/</code>; edit "
                          "data/params/rig.toml for your rig.</p><pre>tmd frf --out a.h5</pre>"
                          "</article>", "html.parser")
    assert FILE_NAME.findall(_running_prose(guide.article, code=False)) == \
        ["data/params/rig.toml"]


def test_generated_prose_has_no_stage_keys_or_unrendered_markup(html):
    key = stage_key_pattern()
    for name, article in _pages(html).items():
        for hidden in article.select(".caption-number"):  # display: none (tables.css)
            hidden.decompose()
        for p in article.select("p, li, td, figcaption"):
            text = p.get_text()
            assert not re.search(r"(^|\n)\s*: \S", text), (name, text[:120])  # a deflist
            assert "{{" not in text and "{ref}" not in text and "{doc}" not in text, (name, text[:120])
            # Sphinx's running figure number ("Fig. 69") contradicts the thesis's (Fig. 5.4)
            assert not re.search(r"\bFig\. \d+\b(?!\.\d)", text), (name, text[:120])
        prose = _prose(article)
        found = key.findall(prose)
        assert not found, (name, found[:5])


def test_the_checks_see_code_keys_and_a_deflist():
    soup = BeautifulSoup("<article><p>reproduced\n: a simulation</p>"
                         "<p>ch4_tuning.newton_J_30hz = 1</p>"
                         "<p>a note (<code>forensics.ode45_J_ratio_5hz</code>)</p>"
                         "<p>made by <code>pipeline/forensics.py</code></p>"
                         "<div class='source'><p>Source: <code>forensics.T_sign</code></p></div>"
                         "<table><thead><tr><th>quantity</th><th>source</th></tr></thead>"
                         "<tbody><tr><td>J</td><td><code>rig_tuning.sweep_kp_E_max</code></td>"
                         "</tr></tbody></table></article>", "html.parser")
    a = soup.article
    assert re.search(r"(^|\n)\s*: \S", a.p.get_text())
    assert stage_key_pattern().findall(_prose(a)) == ["ch4_tuning.newton_J_30hz",
                                                      "forensics.ode45_J_ratio_5hz"]


def test_ledger_sentences_write_their_numbers(html):
    """A reason's {<stage>.<key>} is the stage's number in the sentence, and the key is
    named only in its source line."""
    note = ("ends at {rig_torque.k_rod_fit_max_torque} N m and "
            "{rig_torque.k_rod_fit_max_angle} rad")
    numbers = book.stage_record("rig_torque")["numbers"]
    text = book.plain(note)
    assert text == (f"ends at {book.fmt(numbers['k_rod_fit_max_torque'])} N m and "
                    f"{book.fmt(numbers['k_rod_fit_max_angle'])} rad")
    assert book.sources(note) == ["rig_torque.k_rod_fit_max_torque",
                                  "rig_torque.k_rod_fit_max_angle"]
    with pytest.raises(KeyError, match="rig_torque.no_such"):
        book.plain("{rig_torque.no_such}")
    reasons = BeautifulSoup((html / "reasons.html").read_text(), "html.parser")
    assert reasons.select(".source code"), "the reasons page names its sources"


def test_numbers_keep_their_form():
    assert book.num(2048.0, book.sig_digits(2048.0)) == "2048"
    assert book.num(1000.0, 3) == "1000"
    assert book.num(1.62e-6, 3) == "1.62×10⁻⁶"
    assert book.num(-7.927, 4) == "−7.927"
    assert book.with_unit(0.0086, "%", 2) == "0.0086\u00a0%"
    assert book.fmt(2048.0) == "2048"


def test_a_check_reads_as_a_sentence():
    k = {"what": "tuned k_eff over the grid's optimum, 5 Hz", "value": 1.509, "ok": False}
    assert book.check_sentence({**k, "bound": ">= 0.99 and <= 1.01"}) == \
        "tuned k_eff over the grid's optimum, 5 Hz: 1.509, needs 0.99 to 1.01; fails"
    assert book.check_sentence({**k, "bound": "<= 1.05"}).endswith("needs at most 1.05; fails")


def test_the_ledgers_ascii_notation_reads_as_printed():
    assert book.readable("anti-resonance sqrt(K_rod/I2)/2pi") == "anti-resonance √(K_rod/I2)/2π"
    assert book.readable("inertia m r^2/2, I2 omega^2") == "inertia m r²/2, I2 ω²"
    assert book.readable("read off the measured theta1/U") == "read off the measured θ1/U"
    assert book.readable("at D2 = 1.048e-3 and 2e5, rest-7s") == "at D2 = 1.048×10⁻³ and 2×10⁵, rest-7s"
    # a stage key keeps its own spelling: plain() sets it as code, untouched
    assert "`forensics.theta1_rms`" in book.plain("see forensics.theta1_rms")


def test_keys_break_only_after_dots_and_underscores():
    code = '<code class="docutils literal notranslate"><span class="pre">%s</span></code>'
    html = f"<td>{code % 'ch3.torque_500hz'}</td><p>{code % 'make'} {code % 'a&amp;b'}</p>"
    assert book.key_breaks(html) == (f"<td>{code % 'ch3.<wbr>torque_<wbr>500hz'}</td>"
                                     f"<p>{code % 'make'} {code % 'a&amp;b'}</p>")
    # a code block's highlighted spans are left alone
    block = '<pre><span class="n">data</span><span class="o">.</span></pre>'
    assert book.key_breaks(block) == block
