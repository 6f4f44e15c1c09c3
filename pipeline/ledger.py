"""The ledger of published numbers (data/published.toml) and its comparison
with what the stages reproduced."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import tmd

from . import scenarios
from .stage import NUMBERS, ROOT, stage_record

LEDGER = ROOT / "data" / "published.toml"
STATUSES = ("reproduced", "arithmetic", "round-trip", "deviates", "input", "open",
            "not-reproducible")
#: How an output entry's number is computed -> its status within tolerance.
BASES = {"simulation": "reproduced", "arithmetic": "arithmetic", "round-trip": "round-trip",
         "setting": "input"}
_REQUIRED = ("id", "section", "where", "quantity", "value", "unit")


class LedgerError(ValueError):
    """The ledger file breaks its schema."""


@dataclasses.dataclass(frozen=True)
class Entry:
    id: str
    section: str
    where: str
    quantity: str
    value: float
    unit: str
    output: str | None = None
    param: str | None = None
    rtol: float | None = None
    basis: str | None = None
    status: str | None = None
    expect: str = "reproduced"
    reason: str = ""
    note: str = ""

    @property
    def kind(self) -> str:
        return "output" if self.output else "param" if self.param else self.status


def load_ledger(path: Path = LEDGER) -> list[Entry]:
    """Read and validate the ledger; raises LedgerError naming the entry."""
    with open(path, "rb") as f:
        raw = tomllib.load(f)
    entries, seen = [], set()
    fields = {f.name for f in dataclasses.fields(Entry)}
    for i, item in enumerate(raw.get("entry", [])):
        where = f"{path}: entry {i} ({item.get('id', '?')})"
        missing = [k for k in _REQUIRED if k not in item]
        if missing:
            raise LedgerError(f"{where}: missing {missing}")
        unknown = set(item) - fields
        if unknown:
            raise LedgerError(f"{where}: unknown fields {sorted(unknown)}")
        e = Entry(**item)
        if e.id in seen:
            raise LedgerError(f"{where}: duplicate id")
        seen.add(e.id)
        if not isinstance(e.value, (int, float)) or not math.isfinite(e.value):
            raise LedgerError(f"{where}: value must be a finite number")
        if not e.unit or not e.section:
            raise LedgerError(f"{where}: empty unit or section")
        kinds = [k for k in (e.output, e.param, e.status) if k]
        if len(kinds) != 1:
            raise LedgerError(f"{where}: needs exactly one of output, param, status")
        if (e.output or e.param) and not (e.rtol and e.rtol > 0):
            raise LedgerError(f"{where}: output and param entries need a positive rtol")
        if e.output and e.basis not in BASES:
            raise LedgerError(f"{where}: an output entry needs a basis, one of "
                              f"{', '.join(BASES)} (got {e.basis!r})")
        if e.basis and not e.output:
            raise LedgerError(f"{where}: only output entries have a basis")
        if e.status and e.status not in ("open", "not-reproducible"):
            raise LedgerError(f"{where}: status must be open or not-reproducible")
        if e.status == "not-reproducible" and not e.reason:
            raise LedgerError(f"{where}: not-reproducible needs a reason")
        if e.expect != "reproduced" and not e.reason:
            raise LedgerError(f"{where}: an expected deviation needs a reason")
        entries.append(e)
    return entries


def stage_number(key: str, cache: dict):
    """The number ``<stage>.<name>`` a stage wrote (`cache` keeps the files read)."""
    stage, _, name = key.partition(".")
    if stage not in cache:
        try:
            cache[stage] = stage_record(stage)["numbers"]
        except FileNotFoundError:
            raise LedgerError(f"stage {stage} has not run: {NUMBERS / stage}.json is "
                              "missing") from None
    try:
        return cache[stage][name]
    except KeyError:
        raise LedgerError(f"stage {stage} wrote no number {name!r}") from None


def _scenarios(rec: dict, e: Entry, claims: dict, cache: dict) -> None:
    """Each scenario that claims the row: its value, error, and whether it explains it
    (within the row's tolerance, or 1 % where that is tighter than the scenario's
    grids); the best one that does."""
    found = []
    for name, ids in claims.items():
        if e.id in ids:
            value = stage_number(f"forensics.{name}.{e.id}", cache)
            rel = abs(value - e.value) / abs(e.value)
            found.append({"name": name, "value": value, "rel_error": rel,
                          "explains": rel <= max(e.rtol or 0.0, 0.01)})
    rec["scenarios"] = found
    good = [f for f in found if f["explains"]]
    rec["best_scenario"] = min(good, key=lambda f: f["rel_error"])["name"] if good else None
    rec["verdict"] = verdict(rec)


def verdict(rec: dict) -> str:
    """One line on a deviating row against the scenarios: which explains it, with its
    error, or that it contradicts every one tried, with each value and error."""
    if rec["status"] not in ("deviates", "not-reproducible") or not rec["scenarios"]:
        return ""

    def signed(sc):
        return f"{sc['value']:.4g}, {100 * (sc['value'] / rec['published'] - 1):+.2g} %"

    if rec["best_scenario"]:
        sc = next(f for f in rec["scenarios"] if f["name"] == rec["best_scenario"])
        return f"explained by scenario {sc['name']} ({signed(sc)})"
    tried = "; ".join(f"{sc['name']} {signed(sc)}" for sc in rec["scenarios"])
    return f"contradicts every scenario tried: {tried}"


def compare(entries: list[Entry], params: tmd.RigParams) -> list[dict]:
    """One record per entry: published, reproduced, rel_error, tolerance, status, and
    the scenarios that claim it (`scenarios`, `best_scenario`)."""
    cache: dict = {}
    claims = scenarios.claims()
    records = []
    for e in entries:
        rec = {"id": e.id, "section": e.section, "where": e.where, "quantity": e.quantity,
               "unit": e.unit, "published": e.value, "reproduced": None, "rel_error": None,
               "tolerance": e.rtol, "status": e.status, "expected": None,
               "source": e.output or e.param, "basis": e.basis, "note": e.reason or e.note}
        if e.output or e.param:
            if e.output:
                value = stage_number(e.output, cache)
            else:
                group, _, key = e.param.partition(".")
                value = getattr(params, group)[key].value
            rel = abs(value - e.value) / abs(e.value)
            ok = rel <= e.rtol
            rec.update(reproduced=value, rel_error=rel)
            if e.param:
                rec["status"] = "input" if ok else "deviates"
                rec["expected"] = "input"
            else:
                rec["status"] = BASES[e.basis] if ok else "deviates"
                rec["expected"] = BASES[e.basis] if e.expect == "reproduced" else e.expect
        _scenarios(rec, e, claims, cache)
        records.append(rec)
    return records
