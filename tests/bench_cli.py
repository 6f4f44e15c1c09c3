"""Benchmark of the command line's start-up (run by `make bench`; not a test).

Measures, side by side in one run, the wall time of a bare interpreter and of ``tmd
--help``, ``tmd CMD --help`` for every command and an argument error, each the median
of REPEAT runs, and the modules a ``--help`` imports that the CLI keeps out (numpy,
python-control, scipy.signal, numba, rerun). The goal: each at most 0.5 s on this
machine (the load is printed beside it), and none of those modules imported.

Beside them, the library's imports a script starts with (``import tmd``, ``import
tmd.study``, ``import tmd.tuning``), each the median of REPEAT runs less the bare
interpreter's: the goal, at most 0.5 s over it.

Writes the results under "cli" in build/bench.json; exits 1 if a goal is missed.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

from _bench import write_section

REPEAT = int(os.environ.get("BENCH_REPEAT", "7"))
GOAL_S = 0.5
HEAVY = ("numpy", "control", "scipy.signal", "numba", "rerun", "h5py")
CALLS = {
    "tmd --help": ["--help"],
    **{f"tmd {c} --help": [*c.split(), "--help"] for c in
       ("modes", "study", "tune", "identify", "identify frf", "ebox", "ebox check", "view")},
    "tmd tune (argument error)": ["tune", "--freq"],
}
#: The library's imports, timed over a bare interpreter.
IMPORTS = ("tmd", "tmd.study", "tmd.tuning", "tmd.identify")


def _wall(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t0


def _imported(args: list[str]) -> list[str]:
    code = ("import sys\nfrom tmd.cli import main\ntry:\n    main(%r)\nexcept SystemExit:\n"
            "    pass\nsys.stderr.write('MODULES ' + ' '.join(sorted(sys.modules)))" % (args,))
    err = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stderr
    mods = set(err.rpartition("MODULES ")[2].split())
    return [h for h in HEAVY if h in mods]


def main() -> int:
    load = os.getloadavg()[0]
    bare = statistics.median(_wall([sys.executable, "-c", "pass"]) for _ in range(REPEAT))
    result = {"load_1min": load, "python_bare_s": bare, "goal_s": GOAL_S, "calls": {}}
    missed = []
    print(f"tmd start-up, median of {REPEAT} (load {load:.2f}); a bare interpreter {bare:.3f} s")
    for name, args in CALLS.items():
        t = statistics.median(_wall([sys.executable, "-m", "tmd", *args]) for _ in range(REPEAT))
        heavy = _imported(args)
        result["calls"][name] = {"median_s": t, "heavy_imports": heavy}
        ok = t <= GOAL_S and not heavy
        missed += [] if ok else [name]
        print(f"  {name:32s} {t:6.3f} s  {t / bare:5.1f} x bare"
              f"{'  imports ' + ', '.join(heavy) if heavy else ''}{'' if ok else '  MISSED'}")
    result["imports"] = {}
    print("the library's imports, over the bare interpreter:")
    for module in IMPORTS:
        t = statistics.median(_wall([sys.executable, "-c", f"import {module}"])
                              for _ in range(REPEAT)) - bare
        result["imports"][module] = {"over_bare_s": t}
        ok = t <= GOAL_S
        missed += [] if ok else [f"import {module}"]
        print(f"  import {module:25s} {t:6.3f} s{'' if ok else '  MISSED'}")
    result["missed"] = missed
    write_section("cli", result)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
