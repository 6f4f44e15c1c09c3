"""Benchmark of the E/BOX loop (run by `make bench`; not a test).

The paced loop at 2048 Hz against the emulated E/BOX on this machine: period
percentiles, lateness against the schedule t0 + k/fs and the miss rate (cycles
more than half a period late, and bad frames). Then, as root, real SOEM (pysoem)
against the software E/BOX over a veth pair in a private network namespace, side
by side without and with --rt (SCHED_FIFO 40 for the master's thread): the round
trip of one frame (send_processdata + receive_processdata) p50/p99/max, the lost
frames (no frame back within the 293 us receive timeout, or a wrong working
counter), and the driver's overhead per exchange (EtherCATBackend.exchange less the
bare round trip, p50). Reported, not asserted: a non-real-time kernel on a shared
machine shows what it shows. Writes "ebox" and "ebox_soem" in build/bench.json.
"""

from __future__ import annotations

import os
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
    soem = soem_rows()
    if soem:
        write_section("ebox_soem", soem)
    return 0


def soem_rows(cycles: int = 4096) -> dict:
    """Real SOEM against the software box, without and with --rt."""
    import time

    from test_softbox import PARAMS as P
    from test_softbox import Link, _InNamespace, _why_not

    from tmd.ebox.loop import RealTime, apply_realtime, wait_until

    why = _why_not()
    if why:
        print(f"ebox over real SOEM: skipped ({why})")
        return {}
    out = {}
    with Link() as link:
        link.start_box()
        for label, rt in (("normal", None), ("rt", RealTime(40))):
            with _InNamespace(link.ns):
                master = ethercat.open_master(link.master_if)
            with ethercat.EtherCATBackend(master, P) as b:
                b.keepalive.pause()
                m, fs = b.master, P.ebox.sample_rate
                state = apply_realtime(rt) if rt else "SCHED_OTHER"
                rtt, bad = np.empty(cycles), 0
                t0 = time.perf_counter()
                for k in range(cycles):
                    wait_until(t0 + k / fs)
                    a = time.perf_counter()
                    m.send_processdata()
                    wkc = m.receive_processdata(b._rx_us)
                    rtt[k] = time.perf_counter() - a
                    bad += wkc != m.expected_wkc
                b.start(cycles)
                ex = np.empty(cycles)
                t0 = time.perf_counter()
                for k in range(cycles):
                    wait_until(t0 + k / fs)
                    a = time.perf_counter()
                    b.exchange(np.zeros(2))
                    ex[k] = time.perf_counter() - a
                b.safe_stop()
                if rt:
                    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            row = {"scheduler": state, "cycles": cycles,
                   "rtt_p50_us": float(np.percentile(rtt, 50) * 1e6),
                   "rtt_p99_us": float(np.percentile(rtt, 99) * 1e6),
                   "rtt_max_us": float(rtt.max() * 1e6), "lost_frames": int(bad),
                   "exchange_lost_frames": int(b.stats["lost_frames"] + b.stats["wkc_errors"]),
                   "driver_overhead_p50_us": float((np.percentile(ex, 50)
                                                    - np.percentile(rtt, 50)) * 1e6)}
            out[label] = row
            print(f"ebox over real SOEM and the software box, {label} ({state}): round trip "
                  f"p50 {row['rtt_p50_us']:.0f} us, p99 {row['rtt_p99_us']:.0f} us, max "
                  f"{row['rtt_max_us']:.0f} us; lost frames {bad} of {cycles}; driver overhead "
                  f"per exchange p50 {row['driver_overhead_p50_us']:.0f} us")
    return out


if __name__ == "__main__":
    sys.exit(main())
