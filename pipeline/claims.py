"""The thesis's conclusions (data/claims.toml) judged on the stages' numbers.

Each claim carries the thesis's own sentence (``quote``) beside our paraphrase
(``text``), and is decided by its checks, bounds on numbers or ratios of
numbers the stages wrote, chosen to test that sentence: it is *not reproduced*
if a check fails, *reproduced with a caveat* if all pass and a caveat's
condition holds, *reproduced* otherwise, and *not tested* where it needs what
this reproduction does not have (a real rig). Evidence that bears on the claim
but is not what the sentence says (the virtual rig for a claim about the rig, a
sound maximizer beside the law the thesis ran, the steady state beside the
fitted protocol) is a *line* of its own (``[[claim.lines]]``, each with a name,
checks and caveats), judged by the same rule and shown beside the verdict.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from .ledger import LedgerError, stage_number
from .stage import ROOT

CLAIMS = ROOT / "data" / "claims.toml"
VERDICTS = ("reproduced", "reproduced with a caveat", "not reproduced", "not tested")
_BOUNDS = ("min", "max", "equals")


class ClaimError(ValueError):
    """data/claims.toml breaks its schema, or names a number no stage wrote."""


def load_claims(path: Path = CLAIMS) -> list[dict]:
    with open(path, "rb") as f:
        claims = tomllib.load(f).get("claim", [])
    seen = set()
    for c in claims:
        where = f"{path}: claim {c.get('id', '?')}"
        for key in ("id", "section", "text", "quote"):
            if not c.get(key):
                raise ClaimError(f"{where}: needs {key!r}")
        if c["id"] in seen:
            raise ClaimError(f"{where}: duplicate id")
        seen.add(c["id"])
        if bool(c.get("checks")) == bool(c.get("untested")):
            raise ClaimError(f"{where}: needs checks, or untested with the reason")
        _check_group(where, c)
        for line in c.get("lines", []):
            if not line.get("name") or not line.get("checks"):
                raise ClaimError(f"{where}: a line needs a name and checks")
            _check_group(f"{where}, line {line['name']!r}", line)
    return claims


def _check_group(where: str, group: dict) -> None:
    for chk in group.get("checks", []) + group.get("caveats", []):
        if chk.get("always"):
            continue
        if ("number" in chk) == ("ratio" in chk) or not any(b in chk for b in _BOUNDS):
            raise ClaimError(f"{where}: a check needs one of number or ratio, and a bound "
                             f"(min, max or equals): {chk}")
    for cav in group.get("caveats", []):
        if not cav.get("text"):
            raise ClaimError(f"{where}: a caveat needs a text")


def _value(key: str, cache: dict):
    try:
        return stage_number(key, cache)
    except LedgerError as exc:
        raise ClaimError(str(exc)) from None


def _check(chk: dict, cache: dict) -> tuple[object, bool]:
    if chk.get("always"):
        return None, True
    if "ratio" in chk:
        a, b = (_value(k, cache) for k in chk["ratio"])
        value = a / b
    else:
        value = _value(chk["number"], cache)
    ok = True
    if "equals" in chk:
        ok = value == chk["equals"]
    if "min" in chk:
        ok = ok and value is not None and value >= chk["min"]
    if "max" in chk:
        ok = ok and value is not None and value <= chk["max"]
    return value, bool(ok)


def _bound(chk: dict) -> str:
    parts = []
    if "min" in chk:
        parts.append(f">= {chk['min']:g}")
    if "max" in chk:
        parts.append(f"<= {chk['max']:g}")
    if "equals" in chk:
        parts.append(f"= {chk['equals']}")
    return " and ".join(parts)


def _judge(group: dict, cache: dict) -> dict:
    """The checks of a claim or a line, with values, the caveats that hold, the verdict."""
    checks = []
    for chk in group.get("checks", []):
        value, ok = _check(chk, cache)
        checks.append({"what": chk.get("what", ""), "of": chk.get("number") or
                       " / ".join(chk["ratio"]), "value": value, "bound": _bound(chk),
                       "ok": ok})
    caveats = [cav["text"] for cav in group.get("caveats", []) if _check(cav, cache)[1]]
    if group.get("untested"):
        verdict = "not tested"
    elif not all(k["ok"] for k in checks):
        verdict = "not reproduced"
    else:
        verdict = "reproduced with a caveat" if caveats else "reproduced"
    return {"verdict": verdict, "checks": checks, "caveats": caveats,
            "untested": group.get("untested", "")}


def evaluate(claims: list[dict]) -> list[dict]:
    """One record per claim: the thesis's sentence, its checks with values, the caveats
    that hold, the verdict, and each line of further evidence with its own verdict."""
    cache: dict = {}
    out = []
    for c in claims:
        rec = {"id": c["id"], "section": c["section"], "text": c["text"], "quote": c["quote"],
               **_judge(c, cache)}
        rec["lines"] = [{"name": line["name"], **_judge(line, cache)}
                        for line in c.get("lines", [])]
        out.append(rec)
    return out
