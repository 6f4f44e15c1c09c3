"""Screenshots of the built book's pages in a real browser: ``python -m pipeline.screens``.

Debian's chromium, driven by Playwright's Python package (no browser download),
opens every page of build/book at a desktop width and saves a full-page PNG under
build/book-screens, one per page. It also measures what the figures need: the width
of the text column in CSS px (written to build/book-screens/layout.json).
"""

from __future__ import annotations

import io
import json
import shutil
import sys
from pathlib import Path

from .stage import BUILD, atomic_write

BOOK = BUILD / "book"
SCREENS = BUILD / "book-screens"
VIEWPORT = {"width": 1280, "height": 900}
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def chromium() -> str:
    """The system's chromium (Debian's package), or an OSError saying what to install."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise OSError("no chromium on PATH: apt-get install chromium")
    return exe


def pages(book: Path = BOOK) -> list[Path]:
    """The book's content pages (not Sphinx's search and index pages)."""
    skip = {"search.html", "genindex.html", "index.html"}  # index.html redirects to the root page
    return sorted(p for p in book.rglob("*.html")
                  if p.name not in skip and "_static" not in p.parts and "_sources" not in p.parts)


#: The height of one capture [CSS px]: headless chromium's full-page shot of a page
#: taller than about 7,600 px repeats the page's top below that (seen on chapter 5,
#: 10,215 px), so a tall page is shot in clips of this height and stitched.
SEGMENT_PX = 4000


def _full_page(page, height: int, target: Path) -> None:
    """A full-page PNG of `page` (`height` CSS px) at `target`, from clips of
    :data:`SEGMENT_PX`. animations="disabled" ends the theme's sidebar transition first
    (a shot during it cut the sidebar's left 80 px off)."""
    from PIL import Image

    shots = []
    for top in range(0, height, SEGMENT_PX):
        clip = {"x": 0, "y": top, "width": VIEWPORT["width"],
                "height": min(SEGMENT_PX, height - top)}
        shots.append(Image.open(io.BytesIO(page.screenshot(full_page=True, clip=clip,
                                                           animations="disabled"))))
    whole = Image.new("RGB", (shots[0].width, sum(s.height for s in shots)), "white")
    y = 0
    for shot in shots:
        whole.paste(shot, (0, y))
        y += shot.height
    buf = io.BytesIO()
    whole.save(buf, format="PNG")
    atomic_write(target, buf.getvalue())


def shoot(book: Path = BOOK, out: Path = SCREENS, only: set[str] | None = None) -> dict:
    """Screenshot every page (or the pages named in `only`, keeping the others' layout);
    return the layout measured (column width, page heights)."""
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    layout = {"viewport": VIEWPORT, "pages": {}}
    if only and (out / "layout.json").exists():
        layout["pages"] = json.loads((out / "layout.json").read_text())["pages"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium(), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        for html in pages(book):
            rel = html.relative_to(book).with_suffix("")
            if only and rel.as_posix() not in only:
                continue
            page.goto(html.as_uri())
            page.wait_for_load_state("load")
            info = page.evaluate("""() => {
                const main = document.querySelector('article.bd-article') || document.body;
                const imgs = [...document.querySelectorAll('figure img')].map(i => ({
                    src: i.getAttribute('src'), width: i.getBoundingClientRect().width}));
                return {column: main.getBoundingClientRect().width,
                        height: document.documentElement.scrollHeight, images: imgs};
            }""")
            layout["pages"][rel.as_posix()] = info
            target = out / f"{rel.as_posix().replace('/', '--')}.png"
            _full_page(page, info["height"], target)
        browser.close()
    atomic_write(out / "layout.json", json.dumps(layout, indent=1) + "\n")
    return layout


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m pipeline.screens", description=(
        "Full-page screenshots of the built book (build/book) in headless chromium, at a "
        f"{VIEWPORT['width']} px window, stitched from {SEGMENT_PX} px clips, under "
        "build/book-screens/<page>.png; the column width and each page's height and "
        "figures go to build/book-screens/layout.json."))
    parser.add_argument("pages", nargs="*", metavar="PAGE",
                        help="only these pages (e.g. chapter-4-6 report-8); default: all")
    args = parser.parse_args(argv)
    known = {p.relative_to(BOOK).with_suffix("").as_posix() for p in pages(BOOK)}
    unknown = sorted(set(args.pages) - known)
    if unknown:
        parser.exit(2, f"tmd: error: no such page in {BOOK}: {', '.join(unknown)}\n")
    layout = shoot(only=set(args.pages) or None)
    for name, info in layout["pages"].items():
        if args.pages and name not in args.pages:
            continue
        print(f"{name}: column {info['column']:.0f} px, height {info['height']} px, "
              f"{len(info['images'])} figures")
    print(f"screens: {SCREENS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
