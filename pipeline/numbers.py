"""Compare the ledger with the stages' numbers: build/numbers.json and a table.

    python -m pipeline.numbers           write build/numbers.json
    python -m pipeline.numbers --table   print the table (from build/numbers.json)
"""

from __future__ import annotations

import argparse
import collections
import json
import sys

import tmd

from . import claims
from .ledger import (ENGINEERING_FLOOR, STATUSES, STEP_CAP, TIERS, compare, counted,
                     load_ledger)
from .stage import BUILD, PARAMS_DIR, atomic_write

NUMBERS = BUILD / "numbers.json"


def _fmt(x) -> str:
    return "" if x is None else f"{x:.4g}"


def tier_counts(records: list[dict]) -> dict[str, collections.Counter]:
    """How many rows have each status, in each tier, a number booked twice counted once
    (:func:`pipeline.ledger.counted`)."""
    return {tier: collections.Counter(r[f"status_{tier}"] for r in counted(records))
            for tier in TIERS}


def counts_lines(records: list[dict]) -> list[str]:
    """One line per tier: the count of each status."""
    names = {"printed": "as printed (one unit of the last digit)",
             "engineering": "within engineering tolerance "
                            f"(max(rtol, {100 * ENGINEERING_FLOOR:g} %, one grid step up to "
                            f"{100 * STEP_CAP:g} %))"}
    return [f"{names[tier]}: " + ", ".join(f"{c.get(s, 0)} {s}" for s in STATUSES)
            + f" of {len(counted(records))} printed numbers"
            for tier, c in tier_counts(records).items()]


def table(records: list[dict], out=sys.stdout) -> None:
    width = max(len(r["id"]) for r in records)
    print(f"{'id':<{width}}  {'section':<7} {'published':>10} {'reproduced':>11} "
          f"{'rel.err':>8} {'null.err':>8} {'tol':>7} {'eng.tol':>7}  "
          f"status as printed / engineering", file=out)
    for r in records:
        flag = "" if r["expected"] in (None, r["status"]) else f"  (expected {r['expected']})"
        eng = "" if r["status_engineering"] == r["status_printed"] else \
            f" / {r['status_engineering']}"
        print(f"{r['id']:<{width}}  {r['section']:<7} {_fmt(r['published']):>10} "
              f"{_fmt(r['reproduced']):>11} {_fmt(r['rel_error']):>8} "
              f"{_fmt(r.get('null_rel_error')):>8} {_fmt(r['tolerance']):>7} "
              f"{_fmt(r['tolerance_engineering']):>7}  {r['status']}{eng}{flag}", file=out)
    for line in counts_lines(records):
        print(line, file=out)
    unexpected = [r["id"] for r in records if r["expected"] not in (None, r["status"])]
    if unexpected:
        print(f"UNEXPECTED: {', '.join(unexpected)}", file=out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", action="store_true", help="print the table of build/numbers.json")
    args = parser.parse_args(argv)
    if args.table:
        table(json.loads(NUMBERS.read_text())["entries"])
        return 0
    records = compare(load_ledger(), tmd.load_params(PARAMS_DIR))
    judged = claims.evaluate(claims.load_claims())
    atomic_write(NUMBERS, json.dumps({"entries": records, "claims": judged}, indent=1) + "\n")
    unexpected = [r["id"] for r in records if r["expected"] not in (None, r["status"])]
    verdicts = collections.Counter(c["verdict"] for c in judged)
    print(f"numbers: {len(records)} ledger entries, {len(unexpected)} unexpected; "
          f"{len(judged)} claims: " + ", ".join(f"{n} {v}" for v, n in verdicts.items())
          + f" -> {NUMBERS}")
    for line in counts_lines(records):
        print(f"numbers: {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
