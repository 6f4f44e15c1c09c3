"""The ledger of published numbers (data/published.toml) and its comparison
with what the stages reproduced."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import tmd

from . import null_model, scenarios
from .stage import NUMBERS, ROOT, stage_record

LEDGER = ROOT / "data" / "published.toml"
STATUSES = ("reproduced", "forced", "fitted", "arithmetic", "round-trip", "deviates", "input",
            "open", "not-reproducible")
#: The two tiers every row is judged in. *As printed*: within the row's ``rtol``, one
#: unit in the last printed digit. *Within engineering tolerance*: within
#: max(rtol, ENGINEERING_FLOOR, min(step, STEP_CAP)), where ``step`` is one grid step
#: (relative) of the study that made the number, stated per row in the ledger where there
#: is one. A coarser grid is the reproduction's own resolution, not the thesis's: it never
#: widens the tolerance beyond STEP_CAP (a 40 % step once passed a row).
TIERS = ("printed", "engineering")
ENGINEERING_FLOOR = 0.01
STEP_CAP = 0.02
#: The chapters whose deviating rows get a verdict against the scenarios (the others
#: are the rig's and the models' arithmetic, which no scenario is about).
SCENARIO_CHAPTERS = ("3", "4", "5", "A", "B")
#: How an output entry's number is computed -> its status within tolerance.
BASES = {"simulation": "reproduced", "arithmetic": "arithmetic", "round-trip": "round-trip",
         "setting": "input"}
_REQUIRED = ("id", "section", "where", "quantity", "value", "unit")
#: The quantities a gain row sets (``sets``), judged beside the gain itself: a 1 % band on
#: a Kp2 near -K_rod/(ampl Ke) admits almost any effective stiffness.
SETS = ("k_eff",)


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
    step: float | None = None
    identity: str | None = None
    fitted: str | None = None
    null: str | None = None
    null_hz: float | None = None
    sets: str | None = None
    copies: str | None = None

    @property
    def kind(self) -> str:
        return "output" if self.output else "param" if self.param else self.status


#: The entries parsed from a ledger's text, by its path and text: a stage that looks
#: rows up many times (the forensics figures' labels) parses the file once.
_PARSED: dict = {}


def load_ledger(path: Path = LEDGER) -> list[Entry]:
    """Read and validate the ledger; raises LedgerError naming the entry."""
    with open(path, "rb") as f:
        text = f.read()
    key = (str(path), text)
    if key not in _PARSED:
        _PARSED[key] = tuple(_parse_ledger(path, tomllib.loads(text.decode())))
    return list(_PARSED[key])


def _parse_ledger(path: Path, raw: dict) -> list[Entry]:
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
        if e.step is not None and not (e.output and isinstance(e.step, (int, float))
                                       and e.step > 0):
            raise LedgerError(f"{where}: step, one grid step relative to the value, must be "
                              "a positive number on an output entry")
        if e.identity and e.basis != "round-trip":
            raise LedgerError(f"{where}: an identity (an input read back) is a round-trip")
        if e.fitted and e.basis != "simulation":
            raise LedgerError(f"{where}: only a simulation can be fitted to its row")
        if e.null and (e.basis != "simulation" or e.null not in null_model.FORMULAS
                       or not (isinstance(e.null_hz, (int, float)) and e.null_hz > 0)):
            raise LedgerError(f"{where}: a null model belongs to a simulated row and needs one "
                              f"of {', '.join(null_model.FORMULAS)} and its null_hz > 0")
        if e.null_hz is not None and not e.null:
            raise LedgerError(f"{where}: null_hz without a null model")
        if e.sets and (e.sets not in SETS or e.unit != "V/rad"):
            raise LedgerError(f"{where}: sets names what a gain [V/rad] sets, one of "
                              f"{', '.join(SETS)}")
        entries.append(e)
    by_id = {e.id: e for e in entries}
    for e in entries:
        if e.copies is None:
            continue
        src = by_id.get(e.copies)
        where = f"{path}: entry {e.id}"
        if src is None or src.copies or (src.value, src.unit) != (e.value, e.unit):
            raise LedgerError(f"{where}: copies names the row it books again, which must exist, "
                              f"copy none itself and have the same value and unit")
    return entries


def counted(records: list[dict]) -> list[dict]:
    """The rows that count: a row that books again a number the thesis prints once
    (``copies``, the same quantity computed by a second stage) counts once, as the row
    it copies. Every count of the ledger (make numbers, the book's tables) takes these."""
    return [r for r in records if not r.get("copies")]


def engineering_tolerance(rtol: float | None, step: float | None = None) -> float:
    """The engineering tier's tolerance: max(rtol, 1 %, one grid step up to 2 %)."""
    return max(rtol or 0.0, ENGINEERING_FLOOR, min(step or 0.0, STEP_CAP))


def stage_number(key: str, cache: dict, default=LedgerError):
    """The number ``<stage>.<name>`` a stage wrote (`cache` keeps the files read); where
    it wrote none, `default` if given, else LedgerError."""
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
        if default is not LedgerError:
            return default
        raise LedgerError(f"stage {stage} wrote no number {name!r}") from None


def _errors(e: Entry, value: float, params: tmd.RigParams) -> tuple[float, float | None]:
    """The relative error of `value` against the row, and for a gain row (``sets``) the
    relative error of the stiffness it sets (None otherwise); the larger judges the row."""
    rel = abs(value - e.value) / abs(e.value)
    if not e.sets:
        return rel, None
    pub = null_model.effective_stiffness(e.value, params)
    return rel, abs(null_model.effective_stiffness(value, params) - pub) / abs(pub)


def _scenarios(rec: dict, e: Entry, tried: dict, cache: dict, params: tmd.RigParams) -> None:
    """Each scenario tried on the row: its value, error and `role` (``fitted`` if the row,
    or the same computed value, was among what the scenario was fitted to, else
    ``predicted``), and whether it lies within each tier (the scenario's own grid step
    stands in for the row's). Only a prediction of a scenario that is an explanation
    (pipeline/scenarios.py: enough rows held out) explains a row; the best one that
    does, in the engineering tier. A gain is judged as the row is: on the stiffness it
    sets as well (``sets_rel_error``), the stricter deciding."""
    found = []
    for name, sc in tried.items():
        if e.id not in sc["claims"]:
            continue
        value = stage_number(f"forensics.{sc['name']}.{e.id}", cache)
        step = stage_number(f"forensics.{sc['name']}.step.{e.id}", cache, default=None)
        rel, sets_rel = _errors(e, value, params)
        judged = max(rel, sets_rel or 0.0)
        tol = engineering_tolerance(e.rtol, step)
        role = sc["roles"][e.id]
        counts = role == "predicted" and sc["kind"] == "explanation"
        found.append({"name": name, "value": value, "rel_error": rel, "sets_rel_error": sets_rel,
                      "role": role, "kind": sc["kind"], "step": step,
                      "tolerance_engineering": tol, "within_printed": judged <= (e.rtol or 0.0),
                      "within_engineering": judged <= tol,
                      "explains_printed": counts and judged <= (e.rtol or 0.0),
                      "explains": counts and judged <= tol})
    rec["scenarios"] = found
    good = [f for f in found if f["explains"]]
    rec["best_scenario"] = min(good, key=lambda f: f["rel_error"])["name"] if good else None
    rec["verdict"] = verdict(rec)


def verdict(rec: dict) -> str:
    """One line on a deviating row against the scenarios: which predicts it, with its
    error and tier; which were fitted to it (they describe it, they cannot explain it);
    or that it contradicts every scenario tried, with each value and error."""
    if rec["status"] not in ("deviates", "not-reproducible"):
        return ""
    if not rec["scenarios"]:
        simulated = rec["section"].split(".")[0] in SCENARIO_CHAPTERS
        return "tried under no scenario: none of them computes this quantity" if simulated \
            else ""

    def signed(sc):
        return f"{sc['value']:.4g}, {100 * (sc['value'] / rec['published'] - 1):+.2g} %"

    fitted = [sc for sc in rec["scenarios"] if sc["role"] == "fitted"]
    seen = ""
    if fitted:
        seen = "; fitted to it (no evidence): " + "; ".join(
            f"{sc['name']} {signed(sc)}" for sc in fitted)
    if rec["best_scenario"]:
        sc = next(f for f in rec["scenarios"] if f["name"] == rec["best_scenario"])
        tier = "as printed" if sc["explains_printed"] else "within engineering tolerance"
        return f"explained by scenario {sc['name']}, predicted {tier} ({signed(sc)})" + seen
    held = [sc for sc in rec["scenarios"] if sc["role"] == "predicted"]
    if not held:
        return "no scenario predicts it" + seen
    tried = "; ".join(f"{sc['name']} {signed(sc)}"
                      + ("" if sc["kind"] == "explanation" else " (a description)")
                      for sc in held)
    return f"contradicts every scenario tried: {tried}" + seen


def _status(e: Entry, ok: bool, null_ok: bool = False) -> str:
    """The row's status within a tolerance (`ok`): a simulation whose study was fitted to
    this very row (``fitted``, the choice that was) matches in sample: "fitted"; one that
    the row's null model matches within the same tolerance (`null_ok`) is "forced": the
    closed form gets it too, and the simulation adds nothing."""
    if e.param:
        return "input" if ok else "deviates"
    if not ok:
        return "deviates"
    if e.fitted:
        return "fitted"
    return "forced" if null_ok else BASES[e.basis]


def compare(entries: list[Entry], params: tmd.RigParams) -> list[dict]:
    """One record per entry: published, reproduced, rel_error, its status in each tier
    (``status_printed`` within ``tolerance``, ``status_engineering`` within
    ``tolerance_engineering``; ``status`` is the printed tier), and the scenarios tried
    on it (`scenarios`, `best_scenario`)."""
    cache: dict = {}
    tried = scenarios.judged()
    published = {e.id: e.value for e in entries}
    records = []
    for e in entries:
        rec = {"id": e.id, "section": e.section, "where": e.where, "quantity": e.quantity,
               "unit": e.unit, "published": e.value, "reproduced": None, "rel_error": None,
               "tolerance": e.rtol, "tolerance_engineering": None, "step": e.step,
               "status": e.status, "status_printed": e.status, "status_engineering": e.status,
               "expected": None, "source": e.output or e.param, "basis": e.basis,
               "identity": e.identity, "fitted": e.fitted, "note": e.reason or e.note,
               "null": None, "null_formula": e.null, "null_rel_error": None,
               "null_sets_rel_error": None, "sets": e.sets, "copies": e.copies,
               "sets_published": None, "sets_reproduced": None, "sets_rel_error": None}
        if e.output or e.param:
            if e.output:
                value = stage_number(e.output, cache)
            else:
                group, _, key = e.param.partition(".")
                value = getattr(params, group)[key].value
            tol = engineering_tolerance(e.rtol, e.step)
            rel, rec["sets_rel_error"] = _errors(e, value, params)
            judged = max(rel, rec["sets_rel_error"] or 0.0)  # the stricter of the two
            if e.sets:
                rec.update(sets_published=null_model.effective_stiffness(e.value, params),
                           sets_reproduced=null_model.effective_stiffness(value, params))
            null_rel = math.inf  # the null model's error, judged as the row's is
            if e.null:
                rec["null"] = null_model.value(e.null, e.null_hz, params, published)
                rec["null_rel_error"], rec["null_sets_rel_error"] = _errors(e, rec["null"],
                                                                           params)
                null_rel = max(rec["null_rel_error"], rec["null_sets_rel_error"] or 0.0)
            rec.update(reproduced=value, rel_error=rel, tolerance_engineering=tol,
                       status_printed=_status(e, judged <= e.rtol, null_rel <= e.rtol),
                       status_engineering=_status(e, judged <= tol, null_rel <= tol))
            rec["status"] = rec["status_printed"]
            if e.param:
                rec["expected"] = "input"
            else:
                rec["expected"] = (_status(e, True, null_rel <= e.rtol)
                                   if e.expect == "reproduced" else e.expect)
        _scenarios(rec, e, tried, cache, params)
        records.append(rec)
    return records
