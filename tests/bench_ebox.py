"""Benchmark of the E/BOX loop (run by `make bench`; not a test).

The paced loop at 2048 Hz against the emulated E/BOX on this machine: period
percentiles, lateness against the schedule t0 + k/fs and the miss rate (cycles
more than half a period late, and bad frames). Reported, not asserted: a
non-real-time kernel on a shared machine shows what it shows. Writes "ebox" in
build/bench.json.
"""

from __future__ import annotations

import sys

import numpy as np
from _bench import write_section

import tmd
from tmd import ethercat
from tmd.ebox import EBox, pd_controller
from tmd.virtual import VirtualRig

SECONDS = 10.0


def main() -> int:
    params = tmd.load_params()
    master = ethercat.EmulatedMaster(VirtualRig(params, "tmd", seed=1), params)
    with ethercat.EtherCATBackend(master, params) as backend:
        box = EBox(backend, params)
        n = int(SECONDS * box.sample_rate)
        c = pd_controller(K1=params.payload.K1, D1=params.payload.D1)
        run = box.run(c, SECONDS, np.zeros((n, 2)), realtime=True, max_miss_rate=1.0)
    t = run.timing
    result = {k: t[k] for k in ("cycles", "period_p50", "period_p99", "period_p999", "period_max",
                                "jitter_rms", "lateness_p50", "lateness_p99", "lateness_max",
                                "compute_p50", "compute_max", "missed_deadlines", "miss_rate")}
    result["sample_rate_hz"] = box.sample_rate
    print(f"ebox: paced loop against the emulated E/BOX, {SECONDS:g} s at {box.sample_rate:g} Hz")
    print(f"  period p50 {t['period_p50'] * 1e6:.0f} us, p99 {t['period_p99'] * 1e6:.0f} us, "
          f"p99.9 {t['period_p999'] * 1e6:.0f} us, max {t['period_max'] * 1e6:.0f} us")
    print(f"  late against the schedule p50 {t['lateness_p50'] * 1e6:.0f} us, p99 "
          f"{t['lateness_p99'] * 1e6:.0f} us, max {t['lateness_max'] * 1e6:.0f} us")
    print(f"  missed deadlines {t['missed_deadlines']} of {t['cycles']} "
          f"(miss rate {t['miss_rate']:.2%}); compute p50 {t['compute_p50'] * 1e6:.0f} us")
    write_section("ebox", result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
