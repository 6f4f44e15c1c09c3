"""Benchmark of the self-tuning (run by `make bench`; not a test).

Per runner and update law: the experiments the tuner *used* in all, and the
experiments and rig-seconds it needed to first measure a J within 1 % of the
optimum (two different counts: a tuner goes on measuring after it got there, to
know it is there), the stop reason, and the wall time of the whole tuning here.

- the model (chapter 4: each experiment a run from rest of 5 s, d2 = 0, the
  parameter files trusted), against the best safe point of a 61 x 61 grid;
- the virtual rig (all non-idealities, the default safety box, settling from the
  sampled loop) at 30 and 33 Hz, the mean and the extracted criterion, from the
  default start and from a start at 4 times the tuned stiffness, each law (prior,
  Newton, the printed law) against the best J any tuner measured there; the prior
  never commands its start, so it runs from the 4x start where the safety refuses
  that start to the others;
- extremum seeking on the same rig: rig-seconds until its estimate stays within 1 %.

The goal of the tuner issue is within 1 % in at most 8 experiments and 30 rig-s on
the virtual rig; the table prints whether each rig row meets it.
Writes "tuning" in build/bench.json.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from _bench import write_section

import tmd
from tmd import study, tuning, tuning_rig
from tmd.simulate import Protocol
from tmd.virtual import Nonidealities, VirtualRig

V = 1.5
PROTOCOL = "rest-5s"
ESC_SECONDS = 300.0  # of extremum seeking on the virtual rig
RIG_CRITERIA = ("mean", "extracted")
CRITERION = "mean"
GOAL = (8, 30.0)  # experiments, rig-seconds to within 1 %


def _row(r, J_opt, wall, **extra):
    n, secs = r.to_within(J_opt)
    return {"experiments_used": len(r.experiments), "rig_seconds_used": r.rig_seconds,
            "experiments_to_1pct": n, "rig_seconds_to_1pct": secs,
            "iterations": len(r.iterations), "stop_reason": r.stop_reason, "J": r.J,
            "J_opt": J_opt, "wall_s": wall, **extra}


def model_rows(params):
    rows = {}
    for f in (5.0, 30.0, 70.0, 45.0):
        proto = Protocol.parse(PROTOCOL, amplitude=V * params.gain)
        ex = tuning.ModelExperiment(params, f, proto, CRITERION, d2=0.0)
        safety = tuning.Safety(params, f, V, d2=0.0, uncertainty=tuning.Uncertainty.none())
        kp, D = study.default_active_axes(params, f, 61)
        st = study.active_study(params, f, proto, kp, D, d2=0.0)
        KP, DD = np.meshgrid(kp, D, indexing="ij")
        J_opt = float(np.nanmax(np.where(safety.safe(KP, DD), st.maps["J_ctrl_mean"], np.nan)))
        for method in tuning.METHODS:
            t0 = time.perf_counter()
            r = tuning.tune(ex, safety, method=method, iterations=15, prior=ex)
            rows[f"model {f:g} Hz {method}"] = _row(r, J_opt, time.perf_counter() - t0)
    return rows


def _rig(params):
    return VirtualRig(params, "tmd", nonideal=Nonidealities(), seed=1)


def _settings(method):
    return (tuning.NewtonSettings.for_prior() if method == "prior"
            else tuning.NewtonSettings.for_rig())


def rig_rows(params):
    rows = {}
    for crit in RIG_CRITERIA:
        for f in (30.0, 33.0):
            rows.update(_rig_rows(params, f, crit))
    return rows


def _rig_rows(params, f, crit):
    rows = {}
    safety = tuning.Safety(params, f, V, delay=1)
    twin = tuning_rig.SampledModelExperiment(params, f, crit, disturbance_V=V)
    starts = {"default start": tuning.default_start(params, f, safety=safety),
              "4x stiffness": tuning.absorber_point(params, f, stiffness=4.0, zeta=0.1)}
    results = {}
    for sname, start in starts.items():
        for method in tuning.METHODS:
            if method == "thesis" and sname != "default start":
                continue
            if method != "prior" and safety.check(start):  # the prior never commands it
                rows[f"virtual {f:g} Hz {crit} {method}, {sname}"] = {
                    "refused": safety.check(start)}
                continue
            with tuning_rig.RigExperiment(params, _rig(params), f, crit,
                                          disturbance_V=V) as ex:
                t0 = time.perf_counter()
                r = tuning.tune(ex, safety, method=method, iterations=15, start=start,
                                newton=_settings(method), prior=twin)
                results[method, sname] = (r, time.perf_counter() - t0, ex.extensions)
    J_opt = max(m.J for r, _, _ in results.values() for m in r.experiments
                if np.isfinite(m.J))
    for (method, sname), (r, wall, ext) in results.items():
        rows[f"virtual {f:g} Hz {crit} {method}, {sname}"] = _row(
            r, J_opt, wall, J_start=r.experiments[0].J, windows_measured_again=ext)
    start = starts["default start"]
    t0 = time.perf_counter()
    esc = tuning_rig.esc_tune(params, _rig(params), f, crit, safety, disturbance_V=V,
                              start=start, settings=tuning_rig.ESCSettings(seconds=ESC_SECONDS))
    rows[f"virtual {f:g} Hz {crit} esc, default start"] = {
        "experiments_used": None, "rig_seconds_used": ESC_SECONDS,
        "experiments_to_1pct": None, "rig_seconds_to_1pct": esc.seconds_to_within(J_opt),
        "iterations": 0, "stop_reason": esc.stop_reason, "J": esc.J, "J_opt": J_opt,
        "wall_s": time.perf_counter() - t0, "J_start": esc.trajectory["J"][0]}
    return rows


def main() -> int:
    params = tmd.load_params()
    rows = {**model_rows(params), **rig_rows(params)}
    print("tuning: experiments used in all, and experiments / rig-seconds until a measured J "
          "was within 1 % of the optimum (goal on the virtual rig: <= 8 experiments, <= 30 rig-s)")
    for name, r in rows.items():
        if "refused" in r:
            print(f"  {name:44s} start refused: {r['refused'][:70]}")
            continue
        n, secs = r["experiments_to_1pct"], r["rig_seconds_to_1pct"]
        used = (f"used {r['experiments_used']:3d} exp {r['rig_seconds_used']:6.1f} rig-s"
                if r["experiments_used"] is not None else
                f"used continuous {r['rig_seconds_used']:6.1f} rig-s")
        reach = (f"1 % after {n:3d} exp {secs:6.1f} rig-s" if n else
                 f"1 % after continuous {secs:6.1f} rig-s" if secs else "never within 1 %")
        goal = ""
        if name.startswith("virtual"):
            ok = n is not None and n <= GOAL[0] and secs <= GOAL[1]
            goal = " goal met" if ok else " goal NOT met"
        print(f"  {name:44s} {used}; {reach}; stop {r['stop_reason']}, wall "
              f"{r['wall_s']:.2f} s{goal}")
    write_section("tuning", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
