"""The scenarios of data/scenarios/*.toml: named departures from the thesis as printed.

Each file names a hypothesis and its source in the thesis, the criterion and
protocol it computes with, parameter overrides, optionally a free parameter
to fit (``[fit]``), and the ledger rows it is tried on (``[claims]``: ledger id
= the name of the value the forensics stage computes for it). The forensics
stage computes them; the ledger judges them.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from .stage import ROOT

SCENARIOS = ROOT / "data" / "scenarios"
KEYS = ("name", "hypothesis", "source", "criterion", "protocol", "claims")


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
        s["path"] = str(path)
        out.append(s)
    return out


def claims() -> dict[str, list[str]]:
    """Each scenario's name -> the ledger ids it is tried on."""
    return {s["name"]: list(s["claims"]) for s in load_scenarios()}
