"""Benchmark of the virtual rig (run by `make bench`; not a test).

Throughput as a multiple of real time, every non-ideality on, one core: the
payload and TMD PD controllers in closed loop with white noise, through the
E-box interface -- the compiled loop of a linear controller, and the
per-sample loop that any Python controller runs in. Writes "rig" in
build/bench.json.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
from _bench import write_section

import tmd
from tmd.ebox import EBox, pd_controller, white_noise
from tmd.virtual import Nonidealities, VirtualRig



def throughput(box, controller, seconds, per_sample, repeats=3):
    n = int(seconds * box.sample_rate)
    exc = np.zeros((n, 2))
    exc[:, 0] = white_noise(n, 1.0, seed=1, clip=4.0)
    box.run(controller, min(seconds, 1.0), exc[: int(box.sample_rate)], per_sample=per_sample)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        box.run(controller, seconds, exc, per_sample=per_sample)
        best = min(best, time.perf_counter() - t0)
    return seconds / best


def main() -> int:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    params = tmd.load_params()
    box = EBox(VirtualRig(params, "tmd", Nonidealities(), seed=1), params)
    c = pd_controller(K1=params.payload.K1, D1=params.payload.D1, Kp2=-5.0, D2=1e-3)
    compiled = throughput(box, c, 60.0, per_sample=False)
    looped = throughput(box, c, 5.0, per_sample=True)
    result = {"compiled_x_realtime": compiled, "per_sample_x_realtime": looped, "goal_x": 100.0,
              "sample_rate_hz": box.sample_rate, "nonidealities": "all on"}
    print(f"rig: virtual rig, all non-idealities on, {box.sample_rate:g} Hz")
    print(f"  compiled loop (linear controller)  {compiled:8.0f} x real time (goal 100)")
    print(f"  per-sample loop (any controller)   {looped:8.1f} x real time")
    write_section("rig", result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
