"""Benchmark of the tuner when the plant is not its twin (run by `make bench`; not a test).

The tuner's twin, its safety check and its start come from the parameter files; the
virtual rig runs a plant drawn about them (tmd.plant.draw_plant: each inertia, the rod,
the torque constant, the encoder resonance and the actuator's zero uniform within
+-S, d2 log-uniform over a decade). Each tuning is judged on the plant's own sampled
twin (tmd.tuning.judge): the share of the true optimum it reached, the experiments and
rig-seconds it took to first command a set within 1 % of it (the plant twin's value of
the set, not the noisy measurement), the experiments it used in all, the payload's rms
over the controller-off measurement, whether it said "converged" below 0.99 of the
optimum (a false converged), and how many commanded sets the plant's decay rule (no box)
refuses. Only "tune on the files' twin" is benchmarked here: `tmd identify fit`, the
workflow's first step, does not exist yet.

    python tests/bench_twin.py [--spreads S ...] [--plants N ...] [--freqs F ...]
                               [--criteria NAME ...] [--exact QUANTITY ...]

By default the Twin issue's set: 40 plants at +-10 % and 10 at +-20 %, at 30, 45 and
70 Hz, the default criterion (mean-corrected).

Writes "twin" in build/bench.json.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _bench import write_section

import tmd
from tmd import tuning
from tmd.plant import SPREAD_QUANTITIES, draw_plant
from tmd.tuning.judge import judge_on_plant, plant_twin
from tmd.virtual import VirtualRig


def one(params, plant, freq, criterion, seed):
    req = tuning.TuneRequest(freq=freq, rig="virtual", criterion=criterion)
    plan = tuning.plan_tuning(req, params)
    rig = VirtualRig(plant, "tmd", seed=seed)
    t0 = time.perf_counter()
    done = tuning.run_tuning(plan, backend=rig, reference=False)
    wall = time.perf_counter() - t0
    res = done.result
    points = [m.point for m in res.experiments]
    judged = judge_on_plant(plan, plant, res.point, points)
    opt = judged["optimum"]
    twin = plant_twin(plan, plant)
    within = None
    if opt is not None and points:
        values = twin.values(points) / opt[judged["key"]]
        hit = np.flatnonzero(values >= 0.99)
        if hit.size:
            k = int(hit[0])
            within = (k + 1, float(sum(m.seconds for m in res.experiments[:k + 1])))
    share = judged["share_of_optimum"]
    return {"freq": freq, "criterion": criterion, "stop": res.stop_reason,
            "experiments": len(res.experiments), "rig_seconds": res.rig_seconds,
            "within_1pct": within, "share": share,
            "rms_over_off": (res.rms_theta1 / done.summary["rms_theta1_controller_off"]
                             if res.experiments else None),
            "false_converged": bool(res.stop_reason == "converged"
                                    and (share is None or share < 0.99)),
            "unsafe": len(judged["unsafe_commanded"]), "wall_s": wall}


def _median(xs):
    return float(np.median(xs)) if xs else None


def _p90(xs):
    return float(np.percentile(xs, 90)) if xs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, nargs="+", default=[40, 10],
                    help="plants drawn at each spread (40 and 10)")
    ap.add_argument("--spreads", type=float, nargs="+", default=[0.1, 0.2])
    ap.add_argument("--freqs", type=float, nargs="+", default=[30.0, 45.0, 70.0])
    ap.add_argument("--criteria", nargs="+", default=["mean-corrected"])
    ap.add_argument("--exact", nargs="*", default=[], choices=list(SPREAD_QUANTITIES),
                    help="quantities the plant keeps at the files' values (to tell apart "
                    "what each costs)")
    a = ap.parse_args()
    params = tmd.load_params()
    rows = []
    for spread, plants in zip(a.spreads, a.plants):
        for freq in a.freqs:
            for criterion in a.criteria:
                for seed in range(plants):
                    plant, _ = draw_plant(params, spread, seed)
                    for name in a.exact:
                        for group, key in SPREAD_QUANTITIES[name]:
                            if key in getattr(plant, group):
                                plant = plant.replace(
                                    group, **{key: getattr(params, group)[key].value})
                    r = {"spread": spread, "plant_seed": seed,
                         **one(params, plant, freq, criterion, seed)}
                    rows.append(r)
                    share = "-" if r["share"] is None else f"{r['share']:.4f}"
                    print(f"+-{spread:g} {freq:4.0f} Hz {criterion} plant {seed:2d}: "
                          f"{r['stop']} {r['experiments']} exp {r['rig_seconds']:.1f} rig-s, "
                          f"share {share}, within 1 % at {r['within_1pct']}, "
                          f"unsafe {r['unsafe']}", flush=True)
    summary = {}
    for spread in a.spreads:
        for criterion in a.criteria:
            rs = [r for r in rows if r["criterion"] == criterion and r["spread"] == spread]
            hits = [r["within_1pct"] for r in rs if r["within_1pct"] is not None]
            shares = [r["share"] for r in rs if r["share"] is not None]
            name = f"{criterion} +-{spread:g}"
            summary[name] = {
                "tunings": len(rs),
                "experiments_used_median": _median([r["experiments"] for r in rs]),
                "experiments_used_p90": _p90([r["experiments"] for r in rs]),
                "rig_seconds_used_median": _median([r["rig_seconds"] for r in rs]),
                "reached_1pct": len(hits),
                "experiments_to_1pct_median": _median([h[0] for h in hits]),
                "rig_seconds_to_1pct_median": _median([h[1] for h in hits]),
                "share_min": min(shares) if shares else None,
                "share_median": _median(shares),
                "below_0.99": sum(x < 0.99 for x in shares),
                "rms_over_off_median": _median([r["rms_over_off"] for r in rs
                                                if r["rms_over_off"] is not None]),
                "false_converged": sum(r["false_converged"] for r in rs),
                "unsafe_commanded": sum(r["unsafe"] for r in rs),
                "stops": {s: sum(r["stop"] == s for r in rs)
                          for s in sorted({r["stop"] for r in rs})},
            }
            print(f"{name}: {summary[name]}")
    load = os.getloadavg()[0]
    print(f"load average {load:.2f}")
    write_section("twin", {"spreads": a.spreads, "plants": a.plants, "freqs": a.freqs,
                           "exact": a.exact,
                           "rows": rows, "summary": summary, "load": load})


if __name__ == "__main__":
    main()
