"""Benchmark of the energy studies (run by `make bench`; not a test).

Prints, measured side by side in one run:

1. a 100 x 100 grid of 5 s runs at 2048 Hz from rest (the energy studies'
   workload): the batched window statistics of ``tmd.simulate`` -- the loop-free
   closed form the studies use, and the batched time-stepping fallback --
   against a per-point loop of python-control's ``forced_response`` computing
   the same statistics. The loop is timed on a random sample of grid points and
   scaled to the grid (it would take minutes); the results are compared on the
   sample.
2. a 200 x 200 steady-state grid (goal: under 1 s).

Writes the results under "energy" in build/bench.json.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import control as ct
import numpy as np
from _bench import write_section

import tmd
from tmd import simulate, study
from tmd.simulate import Protocol

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = int(os.environ.get("BENCH_SAMPLE", "100"))


def grid(n, f=5.0):
    p = tmd.load_params()
    k, d = study.default_passive_axes(p, f, n)
    K, D = np.meshgrid(k, d, indexing="ij")
    t = p.tmd
    return p, simulate.tmd_matrices(t.I1, t.I2, t.k1, t.d1, K, D)


def reference_loop(A, B, omega, proto, idx):
    """Per point: forced_response of the ZOH system, then the window mean of theta1^2."""
    fs = proto.sample_rate
    n = int(round(proto.duration * fs))
    t = np.arange(n) / fs
    u = proto.amplitude * np.sin(omega * (t + 0.5 / fs))
    out = []
    for i in idx:
        sysd = ct.c2d(ct.ss(A[i], B[i], np.eye(4), np.zeros((4, 1))), 1 / fs, method="zoh")
        x = ct.forced_response(sysd, T=t, U=u).outputs
        out.append(np.mean(x[0] ** 2))
    return np.array(out)


def main() -> int:
    results = {}
    proto = Protocol.parse("rest-5s")
    omega = 2 * np.pi * 5.0
    params, (A, B) = grid(100)
    Af, Bf = A.reshape(-1, 4, 4), B.reshape(-1, 4, 1)
    P = Af.shape[0]

    t0 = time.perf_counter()
    m = simulate.harmonic_moments(A, B, omega, proto)
    t_closed = time.perf_counter() - t0

    # the batched stepper, on the whole grid
    Ad, Bd = simulate.discretize(Af, Bf, 1 / proto.sample_rate)
    n = int(round(proto.duration * proto.sample_rate))
    u = np.sin(omega * (np.arange(n) + 0.5) / proto.sample_rate)
    t0 = time.perf_counter()
    S_step = simulate._moments_direct(Ad, Bd, u, 0, None, None)[0]
    t_step = time.perf_counter() - t0

    idx = np.random.default_rng(0).choice(P, size=min(SAMPLE, P), replace=False)
    t0 = time.perf_counter()
    ref = reference_loop(Af, Bf, omega, proto, idx)
    t_loop = (time.perf_counter() - t0) / idx.size * P

    sampled_closed = S_step[idx, 0, 0] / n  # stepper sums are sample sums
    agree = float(np.max(np.abs(sampled_closed - ref) / ref))
    exact_vs_sampled = float(np.max(np.abs(m.second.reshape(-1, 5, 5)[idx, 0, 0] - ref) / ref))

    results["grid_100x100_5s_2048Hz"] = {
        "points": P,
        "closed_form_s": t_closed,
        "batched_stepping_s": t_step,
        "forced_response_loop_s_scaled": t_loop,
        "forced_response_loop_sample_points": int(idx.size),
        "ratio_closed_form": t_loop / t_closed,
        "ratio_batched_stepping": t_loop / t_step,
        "max_rel_diff_stepping_vs_forced_response": agree,
        "max_rel_diff_exact_integral_vs_sampled_mean": exact_vs_sampled,
    }

    params, (A2, B2) = grid(200, f=30.0)
    t0 = time.perf_counter()
    simulate.harmonic_moments(A2, B2, 2 * np.pi * 30.0, Protocol.parse("steady"))
    t_ss = time.perf_counter() - t0
    t0 = time.perf_counter()
    k, d = study.default_passive_axes(params, 30.0, 200)
    study.passive_study(params, 30.0, Protocol.parse("steady"), k, d)
    t_study = time.perf_counter() - t0
    results["steady_state_200x200"] = {"moments_s": t_ss, "passive_study_s": t_study,
                                       "goal_s": 1.0}

    r = results["grid_100x100_5s_2048Hz"]
    print(f"energy: 100x100 grid of 5 s runs at 2048 Hz ({P} points)")
    print(f"  forced_response loop  {r['forced_response_loop_s_scaled']:8.1f} s "
          f"(timed on {idx.size} points, scaled)")
    print(f"  batched stepping      {t_step:8.2f} s   ratio {r['ratio_batched_stepping']:7.0f}x")
    print(f"  closed form           {t_closed:8.3f} s   ratio {r['ratio_closed_form']:7.0f}x")
    print(f"  stepping vs forced_response: max rel. diff {agree:.1e}")
    print(f"energy: 200x200 steady-state grid: moments {t_ss:.3f} s, whole study {t_study:.3f} s "
          f"(goal < 1 s)")

    write_section("energy", results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
