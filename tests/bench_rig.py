"""Benchmark of the virtual rig (run by `make bench`; not a test).

Throughput as a multiple of real time, every non-ideality on, one core: the
payload and TMD PD controllers in closed loop with white noise, through the
E-box interface -- the compiled loop of a linear controller, and the
per-sample loop that any Python controller runs in; and the storage of a
2-minute FRF run (its HDF5 record and .rrd viewing copy, in MB, and the time to
write both). Writes "rig" in build/bench.json.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _bench import write_section

import tmd
from tmd import identify, recording, runs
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


def storage(params) -> dict:
    """Sizes [MB] of a 2-minute FRF run, every non-ideality on, and the write time [s]."""
    run, exp, ctl = identify.frf_experiment(params, VirtualRig(params, "tmd", seed=1), seed=1)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        path = recording.save(Path(d) / "frf.h5", run, experiment=exp, controller=ctl,
                             backend="virtual:tmd", seed=1, params=params, rrd=True,
                             timestamp=False)
        seconds = time.perf_counter() - t0
        return {"frf_120s_h5_MB": path.stat().st_size / 1e6,
                "frf_120s_rrd_MB": path.with_suffix(".rrd").stat().st_size / 1e6,
                "frf_120s_write_s": seconds}


def main() -> int:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    params = tmd.load_params()
    box = EBox(VirtualRig(params, "tmd", Nonidealities(), seed=1), params)
    c = pd_controller(K1=params.payload.K1, D1=params.payload.D1, Kp2=-5.0, D2=1e-3)
    compiled = throughput(box, c, 60.0, per_sample=False)
    looped = throughput(box, c, 5.0, per_sample=True)
    sizes = storage(params)
    result = {"compiled_x_realtime": compiled, "per_sample_x_realtime": looped, "goal_x": 100.0,
              "sample_rate_hz": box.sample_rate, "nonidealities": "all on", **sizes}
    print(f"rig: virtual rig, all non-idealities on, {box.sample_rate:g} Hz")
    print(f"  compiled loop (linear controller)  {compiled:8.0f} x real time (goal 100)")
    print(f"  per-sample loop (any controller)   {looped:8.1f} x real time")
    print(f"  a 2-minute FRF run: {sizes['frf_120s_h5_MB']:.1f} MB HDF5, "
          f"{sizes['frf_120s_rrd_MB']:.1f} MB .rrd, written in {sizes['frf_120s_write_s']:.2f} s")
    write_section("rig", result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
