"""Run `make test` (or another target) several times in a row while CPU-bound jobs keep
every core busy, as on a user's laptop that is doing something else.

    .venv/bin/python tests/under_load.py            # make test, three times
    .venv/bin/python tests/under_load.py --runs 1 --target test-fast

It prints, for each run, its wall time, the load average at its end, its exit status
and pytest's summary line (each run's whole output goes to build/under-load-N.log), and exits non-zero if any run failed. The busy jobs are
plain loops in other processes, one per core, stopped at the end (also on Ctrl-C).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _spin() -> None:
    while True:
        pass


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="how many runs in a row (3)")
    ap.add_argument("--target", default="test", help="the make target (test)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="busy loops to start (one per core)")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.jobs < 0:
        ap.error("--runs must be at least 1 and --jobs not negative")
    loops = [mp.Process(target=_spin, daemon=True) for _ in range(args.jobs)]
    for p in loops:
        p.start()
    failed = 0
    try:
        print(f"{args.jobs} busy loops; make {args.target}, {args.runs} runs", flush=True)
        for i in range(1, args.runs + 1):
            t0 = time.monotonic()
            proc = subprocess.run(["make", args.target], cwd=ROOT, capture_output=True,
                                  text=True)
            wall = time.monotonic() - t0
            log = ROOT / "build" / f"under-load-{i}.log"  # the whole output, to read a failure
            log.parent.mkdir(exist_ok=True)
            log.write_text(proc.stdout + proc.stderr)
            summary = [ln for ln in proc.stdout.splitlines()
                       if re.search(r"\d+ (passed|failed)", ln)]
            print(f"run {i}: {wall / 60:.1f} min, exit {proc.returncode}, "
                  f"load {os.getloadavg()[0]:.1f}: {summary[-1] if summary else '(no summary)'}",
                  flush=True)
            if proc.returncode:
                failed += 1
                sys.stdout.write(proc.stdout[-3000:] + proc.stderr[-2000:])
                print(f"(the whole output: {log.relative_to(ROOT)})", flush=True)
    finally:
        for p in loops:
            p.terminate()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
