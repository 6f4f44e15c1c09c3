"""The scenarios of data/scenarios/*.toml: named departures from the thesis as printed.

Each file names a hypothesis and its source in the thesis, the criterion and
protocol it computes with, parameter overrides, optionally a free parameter
to fit (``[fit]``, with the rows it is fitted to), and the ledger rows it is
tried on (``[claims]``: ledger id = the name of the value the forensics stage
computes for it). The forensics stage computes them; the ledger judges them.

A scenario is judged out of sample. Every choice made to match a published
number is a fit: the ``[fit]`` rows, and ``fitted_to``, the rows any other
choice (a grid, a hand-picked value) was made to match. Those rows, and every
row computed as the same value as one of them or measuring the same quantity
(``same_quantity``: the 70 Hz sweep's optimal damping is the 70 Hz grid's maximum), are
the scenario's training rows, ``fitted``; the rest are held out, ``predicted``. Only predictions can
explain a row, and a scenario with fewer than MIN_HELD_OUT rows held out is a
*description*, not an *explanation*.

A role is what the scenario's author knew when its values were set. Each file says so
in ``history``: when, and on what, each value was set (the commit order shows it). A
value chosen by hand after the rows were listed, or a fit whose hold-out split came
after the value, makes the scenario a *consistency check* (``consistency = true``): its
held-out rows were seen when it was made, so they predict nothing and explain nothing.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from .stage import ROOT

SCENARIOS = ROOT / "data" / "scenarios"
KEYS = ("name", "hypothesis", "source", "history", "criterion", "protocol", "claims")
#: The kinds of scenario: only an explanation's predictions explain a row.
KINDS = ("explanation", "description", "consistency")
MIN_HELD_OUT = 2
ROLES = ("fitted", "predicted")


class ScenarioError(ValueError):
    """A scenario file breaks its schema."""


def load_scenarios(folder: Path | None = None) -> list[dict]:
    """Every scenario, in file-name order, validated."""
    out, names = [], set()
    for path in sorted((folder or SCENARIOS).glob("*.toml")):
        with open(path, "rb") as f:
            try:
                s = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise ScenarioError(f"{path}: not valid TOML ({exc})") from None
        for key in KEYS:
            if key not in s:
                raise ScenarioError(f"{path}: a scenario needs {key!r}")
        if s["name"] in names:
            raise ScenarioError(f"{path}: a second scenario named {s['name']!r}")
        names.add(s["name"])
        fit = s.get("fit")
        if fit is not None:
            for key in ("param", "log10_range", "rows"):
                if key not in fit:
                    raise ScenarioError(f"{path}: [fit] needs {key!r}")
            if not set(fit["rows"]) <= set(s["claims"]):
                raise ScenarioError(f"{path}: [fit] rows must be rows the scenario claims")
            if not fit["rows"]:
                raise ScenarioError(f"{path}: [fit] needs at least one row to fit to")
        if not isinstance(s["history"], str) or not s["history"].strip():
            raise ScenarioError(f"{path}: history says when and on what its values were set")
        if not isinstance(s.get("consistency", False), bool):
            raise ScenarioError(f"{path}: consistency is true or false")
        same = s.get("same_quantity", {})
        if not (isinstance(same, dict) and set(same) | set(same.values()) <= set(s["claims"])):
            raise ScenarioError(f"{path}: same_quantity maps rows the scenario claims to rows "
                                f"it claims that measure the same quantity")
        fitted_to = s.get("fitted_to", [])
        if not (isinstance(fitted_to, list) and all(isinstance(r, str) for r in fitted_to)):
            raise ScenarioError(f"{path}: fitted_to must be a list of ledger ids")
        s["path"] = str(path)
        out.append(s)
    return out


def training_rows(s: dict) -> set[str]:
    """The rows scenario `s` was fitted to, by its [fit] or any other choice
    (``fitted_to``), and the rows it computes as the same value as one of them."""
    seen = set(s.get("fit", {}).get("rows", [])) | set(s.get("fitted_to", []))
    keys = {s["claims"][r] for r in seen if r in s["claims"]}
    train = {r for r, key in s["claims"].items() if r in seen or key in keys}
    return train | {r for r, twin in s.get("same_quantity", {}).items() if twin in train}


def roles(s: dict) -> dict[str, str]:
    """Each row scenario `s` is tried on -> "fitted" or "predicted"."""
    train = training_rows(s)
    return {r: "fitted" if r in train else "predicted" for r in s["claims"]}


def kind(s: dict) -> str:
    """"consistency" where its values were set after its rows were seen (``consistency``);
    else "explanation" if at least MIN_HELD_OUT of its rows are held out, else
    "description"."""
    if s.get("consistency"):
        return "consistency"
    held = sum(role == "predicted" for role in roles(s).values())
    return "explanation" if held >= MIN_HELD_OUT else "description"


def judged(folder: Path | None = None) -> dict[str, dict]:
    """Each scenario's name -> its rows (`claims`), their `roles` and its `kind`."""
    return {s["name"]: {"name": s["name"], "claims": dict(s["claims"]), "roles": roles(s),
                        "kind": kind(s), "history": s["history"]}
            for s in load_scenarios(folder)}


def claims() -> dict[str, list[str]]:
    """Each scenario's name -> the ledger ids it is tried on."""
    return {s["name"]: list(s["claims"]) for s in load_scenarios()}
