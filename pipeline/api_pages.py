"""The book's API reference: one page per public module of ``tmd`` (``tmd.MODULES``),
written into the assembled book by :mod:`pipeline.book`.

Each page is the module's docstring (its index), a table of its ``__all__`` with each
name's first paragraph, and each name documented by autodoc from its numpydoc
docstring (napoleon). A constant's documentation is its ``#:`` comment where it is
defined (:func:`data_doc` follows a re-export to it): autodoc would give a dict the
docstring of ``dict``. The pages are generated, not written by hand, so that a name
added to an ``__all__`` is in the reference at the next ``make book``.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
from pathlib import Path

from sphinx.pycode import ModuleAnalyzer

import tmd

from .stage import atomic_write

#: The folder of the reference inside the book, and its front page (hand-written, book/).
FOLDER = "api"
INDEX = f"{FOLDER}/index"

#: The extensions and settings the reference needs (added to the book's Sphinx config).
EXTENSIONS = ["sphinx.ext.autodoc", "sphinx.ext.autosummary", "sphinx.ext.napoleon"]
SPHINX_CONFIG = {
    "autosummary_generate": False,  # the front page's table of entry points only; no stubs
    "autodoc_member_order": "bysource",
    "autodoc_default_options": {"no-value": True},  # a constant's value can be a long table
    "autodoc_typehints": "signature",
    "napoleon_google_docstring": False,
    "napoleon_numpy_docstring": True,
    "napoleon_use_rtype": False,
    "add_module_names": False,
    # a reference to numpy, python-control, a builtin or a type name of a signature has no
    # target in an offline book (no intersphinx): not a defect of the reference. One that
    # names a tmd object in full (tmd.x.y) must resolve: the build fails where it does not
    # (a module without a page of its own, tmd.ebox.stop, is named as text)
    "nitpick_ignore_regex": [[r"py:.*", r"(?!tmd\.).*"], [r"py:mod", r".*"]],
}


def data_doc(module: str, name: str) -> str:
    """The documentation of the constant `name` of ``tmd.<module>``: its ``#:`` comment
    (or the string after it) where it is defined, following ``from .x import name``
    re-exports; empty if it has none."""
    seen = set()

    def find(modname: str, attr: str) -> str:
        if modname in seen:
            return ""
        seen.add(modname)
        docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
        if ("", attr) in docs:
            return "\n".join(docs[("", attr)]).strip()
        mod = importlib.import_module(modname)
        for node in ast.parse(inspect.getsource(mod)).body:
            if isinstance(node, ast.ImportFrom):
                for alias in node.names:
                    if (alias.asname or alias.name) == attr:
                        package = mod.__name__ if hasattr(mod, "__path__") else mod.__package__
                        target = importlib.util.resolve_name(
                            "." * node.level + (node.module or ""), package)
                        return find(target, alias.name)
        return ""

    return find(f"tmd.{module}", name)


def _doc(module: str, name: str, obj) -> str:
    if inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismodule(obj):
        return inspect.getdoc(obj) or ""
    return data_doc(module, name)


def _summary(doc: str) -> str:
    """A docstring's first paragraph, on one line."""
    return " ".join(doc.strip().split("\n\n")[0].split())


def _directive(module: str, name: str, obj) -> str:
    target = f"tmd.{module}.{name}"
    if inspect.isclass(obj):
        return f".. autoclass:: {target}\n   :members:\n"
    if inspect.isfunction(obj):
        return f".. autofunction:: {target}\n"
    doc = data_doc(module, name)
    return f".. py:data:: {name}\n\n" + "".join(f"   {ln}\n" for ln in doc.splitlines())


def module_page(module: str) -> str:
    """The reference page of ``tmd.<module>`` (MyST with one reST block)."""
    mod = importlib.import_module(f"tmd.{module}")
    names = list(mod.__all__)
    table = ".. list-table::\n   :widths: 25 75\n   :class: api-names\n\n" + "".join(
        f"   * - :py:obj:`{n}`\n     - {_summary(_doc(module, n, getattr(mod, n)))}\n"
        for n in names)
    body = [f".. automodule:: tmd.{module}\n", f".. currentmodule:: tmd.{module}\n",
            ".. rubric:: Names\n", table]
    body += [_directive(module, n, getattr(mod, n)) for n in names]
    return f"# `tmd.{module}`\n\n```{{eval-rst}}\n" + "\n".join(body) + "```\n"


def entry_points() -> str:
    """The table of ``import tmd``'s entry points (:data:`tmd.ENTRY_POINTS`), each linked to
    its documentation on its module's page, for the reference's front page."""
    rows = []
    for name, module in tmd.ENTRY_POINTS.items():
        obj = getattr(tmd, name)
        rows.append(f"   * - :py:obj:`tmd.{name} <tmd.{module}.{name}>`\n"
                    f"     - {_summary(_doc(module, name, obj))}\n")
    return ("```{eval-rst}\n.. list-table::\n   :widths: 30 70\n   :class: api-names\n\n"
            + "".join(rows)
            + "```\n")


def write_pages(folder: Path) -> list[str]:
    """Write every module's page under `folder`/api, and the front page's table of entry
    points (api/entry-points.md, which api/index.md includes); returns the pages' toc
    entries."""
    atomic_write(folder / FOLDER / "entry-points.md", entry_points())
    entries = []
    for module in tmd.MODULES:
        atomic_write(folder / FOLDER / f"tmd.{module}.md", module_page(module))
        entries.append(f"{FOLDER}/tmd.{module}")
    return entries


def add_to_toc(toc: dict, entries: list[str]) -> dict:
    """The module pages as the sections of the reference's front page in `toc`."""
    for chapter in toc.get("chapters", []):
        if chapter.get("file") == INDEX:
            chapter["sections"] = [{"file": e} for e in entries]
            return toc
    raise ValueError(f"book/_toc.yml has no chapter {INDEX!r} for the API reference")
