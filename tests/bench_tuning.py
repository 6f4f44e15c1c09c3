"""Benchmark of the self-tuning (run by `make bench`; not a test).

Per frequency and update law: the experiments and the rig-seconds the tuner
needs to come within 1 % of the optimal J, against the thesis's roughly 10
iterations of 3 experiments (30 experiments), and the wall time of a whole
tuning on the model. On the model the optimum is the best safe point of a
61 x 61 grid of the same criterion; on the virtual rig (30 Hz) it is the best J
the Newton tuner measured there. Writes "tuning" in build/bench.json.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _bench import write_section

import tmd
from tmd import study, tuning, tuning_rig
from tmd.simulate import Protocol
from tmd.virtual import VirtualRig

V = 1.5
PROTOCOL = "rest-5s"
ESC_SECONDS = 300.0  # of extremum seeking on the virtual rig
RIG_CRITERION = "total"  # 5.2: the controller and the rod together
CRITERION = "mean"


def model_rows(params):
    rows = {}
    for f in (5.0, 30.0, 70.0, 45.0):
        proto = Protocol.parse(PROTOCOL, amplitude=V * params.gain)
        ex = tuning.ModelExperiment(params, f, proto, CRITERION, d2=0.0)
        safety = tuning.Safety(params, f, V, d2=0.0)
        kp, D = study.default_active_axes(params, f, 61)
        st = study.active_study(params, f, proto, kp, D, d2=0.0)
        KP, DD = np.meshgrid(kp, D, indexing="ij")
        J_opt = float(np.nanmax(np.where(safety.safe(KP, DD), st.maps["J_ctrl_mean"], np.nan)))
        for method in tuning.METHODS:
            t0 = time.perf_counter()
            r = tuning.tune(ex, safety, method=method, iterations=15)
            wall = time.perf_counter() - t0
            n, secs = r.to_within(J_opt)
            rows[f"model {f:g} Hz {method}"] = {
                "experiments_to_1pct": n, "rig_seconds_to_1pct": secs,
                "iterations": len(r.iterations), "experiments": len(r.experiments),
                "stop_reason": r.stop_reason, "J": r.J, "J_opt": J_opt, "wall_s": wall}
    return rows


def rig_rows(params):
    rows = {}
    f = 30.0
    safety = tuning.Safety(params, f, V, delay=1)
    start = tuning.absorber_point(params, f, stiffness=0.6, zeta=0.1)  # far from the optimum
    results = {}
    for method in tuning.METHODS:
        rig = VirtualRig(params, "tmd", seed=1)
        with tuning_rig.RigExperiment(params, rig, f, RIG_CRITERION, disturbance_V=V) as ex:
            t0 = time.perf_counter()
            results[method] = (tuning.tune(ex, safety, method=method, iterations=15, start=start,
                                           newton=tuning.NewtonSettings.for_rig()),
                               time.perf_counter() - t0)
    J_opt = max(m.J for m in results["newton"][0].experiments if np.isfinite(m.J))
    t0 = time.perf_counter()
    esc = tuning_rig.esc_tune(params, VirtualRig(params, "tmd", seed=1), f, RIG_CRITERION,
                              safety, disturbance_V=V, start=start,
                              settings=tuning_rig.ESCSettings(seconds=ESC_SECONDS))
    reach = esc.seconds_to_within(J_opt)
    rows[f"virtual rig {f:g} Hz esc"] = {
        "experiments_to_1pct": None, "rig_seconds_to_1pct": reach, "iterations": 0,
        "experiments": 0, "stop_reason": esc.stop_reason, "J": esc.J, "J_opt": J_opt,
        "wall_s": time.perf_counter() - t0, "rig_seconds": ESC_SECONDS,
        "J_start": esc.trajectory["J"][0]}
    for method, (r, wall) in results.items():
        n, secs = r.to_within(J_opt)
        rows[f"virtual rig {f:g} Hz {method}"] = {
            "experiments_to_1pct": n, "rig_seconds_to_1pct": secs,
            "iterations": len(r.iterations), "experiments": len(r.experiments),
            "stop_reason": r.stop_reason, "J": r.J, "J_opt": J_opt, "wall_s": wall,
            "rig_seconds": r.rig_seconds, "J_start": r.experiments[0].J}
    return rows


def main() -> int:
    params = tmd.load_params()
    rows = {**model_rows(params), **rig_rows(params)}
    print("tuning: experiments and rig-seconds to within 1 % of the optimal J "
          "(the thesis: ~10 iterations x 3 experiments)")
    for name, r in rows.items():
        n, secs = r["experiments_to_1pct"], r["rig_seconds_to_1pct"]
        reach = (f"{n:3d} experiments, {secs:6.1f} rig-s" if n else
                 f"continuous,      {secs:6.1f} rig-s" if secs else "never within 1 %")
        start = f", J at the start {r['J_start'] / r['J_opt']:.3f} of the best" \
            if "J_start" in r else ""
        print(f"  {name:28s} {reach}; {r['iterations']:2d} iterations, stop "
              f"{r['stop_reason']}, wall {r['wall_s']:.2f} s{start}")
    write_section("tuning", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
