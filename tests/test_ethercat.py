"""The E/BOX backend, from bytes to a recorded run, against the emulated E/BOX."""

import struct

import numpy as np
import pytest

import tmd
from tmd import ethercat as ec
from tmd.ebox import EBox, pd_controller, white_noise
from tmd.virtual import Nonidealities, VirtualRig

PARAMS = tmd.load_params()


def _backend(**faults):
    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    master = ec.EmulatedMaster(rig, PARAMS, **{k: v for k, v in faults.items() if k != "recover"})
    b = ec.EtherCATBackend(master, PARAMS, recover=faults.get("recover", False))
    b.connect()
    return b, master


def test_process_image_sizes_and_layout():
    assert struct.calcsize(ec.RX_FORMAT) == 10 and struct.calcsize(ec.TX_FORMAT) == 23
    out = ec.pack_outputs([10.0, -5.0])
    assert len(out) == 10 and struct.unpack("<hh", out[2:6]) == (32767, -16384)
    raw = ec.pack_inputs(ec.Inputs(1, 7, 0, (100000, -50000), 123, (2**31 - 1, -(2**31))))
    i = ec.unpack_inputs(raw)
    assert i.counter == 7 and i.ain == (100000, -50000) and i.enc == (2**31 - 1, -(2**31))
    with pytest.raises(ec.EtherCATError, match="23"):
        ec.unpack_inputs(raw[:20])


def test_dac_is_clipped_never_wrapped():
    assert ec.dac_counts([12.0, -30.0]) == (32767, -32767)
    assert ec.dac_counts([np.nan, 0.0]) == (0, 0)
    assert ec.dac_counts([10.0 * 32768 / 32767, 0.0]) == (32767, 0)


def test_adc_scaling():
    np.testing.assert_allclose(ec.adc_volts([100000, -25000]), [10.0, -2.5])


def test_encoder_unwrap_across_the_32_bit_wrap():
    u = ec.EncoderUnwrapper()
    seq = [2**31 - 3, 2**31 - 1, -(2**31) + 1, -(2**31) + 4, 2**31 - 2]
    out = [u(c) for c in seq]
    assert np.diff(out).tolist() == [2, 2, 3, -6]


def test_connects_and_reads_versions():
    b, m = _backend()
    info = b.connect()
    assert info[0]["name"] == "E/BOX" and info[0]["hardware"] == "1.0"
    assert m.read_state() == ec.OP


def test_emulated_run_matches_the_virtual_rig():
    """Through the bytes (and across the encoders' wrap) the run is the rig's own,
    up to the 16-bit DAC and the ADC's counts."""
    b, _ = _backend()
    exc = np.zeros((2048, 2))
    exc[:, 0] = white_noise(2048, 0.5, seed=2)
    c = pd_controller(K1=PARAMS.payload.K1, D1=PARAMS.payload.D1)
    r = EBox(b, PARAMS).run(c, 1.0, exc)
    assert not r.aborted, r.reason
    ref = EBox(VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1), PARAMS).run(c, 1.0, exc,
                                                                            per_sample=True)
    lsb = 2 * np.pi / PARAMS.rig.encoder_counts
    assert np.max(np.abs(r.y[:, 0] - ref.y[:, 0])) <= 2 * lsb
    assert np.max(np.abs(r.y[:, 2] - ref.y[:, 2])) < 1e-3
    assert b.stats["counter_gaps"] == 0 and b.stats["lost_frames"] == 0


def test_lost_frames_are_retried():
    b, _ = _backend(drop={50, 120, 121})
    r = EBox(b, PARAMS).run(pd_controller(), 0.25, np.zeros((512, 2)))
    assert not r.aborted and b.stats["lost_frames"] == 3 and b.stats["retries"] == 3


def test_working_counter_errors_are_retried():
    b, _ = _backend(bad_wkc={10, 11})
    r = EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)))
    assert not r.aborted and b.stats["wkc_errors"] == 2


def test_counter_gaps_are_counted():
    b, _ = _backend(counter_skip={30, 60})
    EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)))
    assert b.stats["counter_gaps"] == 2
    EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)))
    assert b.stats["counter_gaps"] == 0  # the statistics are per run


def test_watchdog_drop_to_safe_op_stops_the_run():
    # every frame lost from cycle 100 on: the slave's watchdog trips after 205 cycles
    b, m = _backend(drop=set(range(100, 10_000)), watchdog_cycles=20)
    b.max_consecutive_losses = 1000
    r = EBox(b, PARAMS).run(pd_controller(), 1.0, np.full((2048, 2), 0.5))
    assert r.aborted and "left OP" in r.reason and "SAFE-OP+ERROR" in r.reason
    assert r.dac[-1].tolist() == [0.0, 0.0]


def test_repeated_loss_stops_the_run():
    b, _ = _backend(drop=set(range(100, 10_000)), watchdog_cycles=10**9)
    r = EBox(b, PARAMS).run(pd_controller(), 1.0, np.zeros((2048, 2)))
    assert r.aborted and "in a row" in r.reason


def test_recovery_when_asked():
    b, m = _backend(drop=set(range(100, 130)), watchdog_cycles=10, recover=True)
    b.max_consecutive_losses = 1000
    r = EBox(b, PARAMS).run(pd_controller(), 0.5, np.zeros((1024, 2)))
    assert not r.aborted, r.reason
    assert b.stats["recoveries"] >= 1 and m.read_state() == ec.OP


def test_ctrl_c_ramps_to_zero_and_keeps_the_run():
    b, m = _backend()
    calls = {"n": 0}

    def ctl(y, fs):
        calls["n"] += 1
        if calls["n"] == 300:
            raise KeyboardInterrupt
        return np.array([2.0, -1.0])

    r = EBox(b, PARAMS).run(ctl, 1.0, np.zeros((2048, 2)))
    assert r.aborted and "Ctrl-C" in r.reason and r.y.shape[0] == 300
    assert ec.unpack_outputs(m.slaves[0].output)[2] == (0, 0)


def test_output_limits_enforced_in_the_driver():
    b, m = _backend()
    written, _, _ = b.exchange(np.array([9.0, -9.0]))
    limit = PARAMS.rig.current_limit / PARAMS.actuators.ampl
    np.testing.assert_allclose(np.abs(written), limit, rtol=1e-4)


def test_without_pysoem_the_package_imports_and_says_how_to_install(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pysoem(name, *a, **k):
        if name == "pysoem":
            raise ImportError("no pysoem")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_pysoem)
    with pytest.raises(ec.EtherCATError, match=r"pip install '\.\[ebox\]'"):
        ec.open_master("eth0")


def test_paced_loop_measures_every_cycle_and_marks_invalid_runs():
    import time

    b, _ = _backend()
    box = EBox(b, PARAMS)
    calls = {"n": 0}

    def slow_now_and_then(y, fs):
        calls["n"] += 1
        if calls["n"] % 50 == 0:
            time.sleep(0.003)  # six periods
        return np.zeros(2)

    r = box.run(slow_now_and_then, 0.5, np.zeros((1024, 2)), realtime=True, max_miss_rate=1e-3)
    t = r.timing
    assert t["cycles"] == 1024 and t["period_p50"] == pytest.approx(1 / 2048, rel=0.2)
    assert t["missed_deadlines"] >= 15 and not r.valid and "invalid" in r.reason
    ok = box.run(pd_controller(), 0.25, np.zeros((512, 2)), realtime=True, max_miss_rate=1.0)
    assert ok.valid and ok.timing["cycles"] == 512


def test_invalid_flag_and_timing_are_recorded(tmp_path):
    from tmd import runs

    b, _ = _backend()
    r = EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)), realtime=True,
                            max_miss_rate=0.0)
    path = runs.save_run(tmp_path / "r.h5", r, experiment={}, controller={}, backend="ebox",
                         seed=None, params=PARAMS)
    back = runs.load_run(path)
    assert back.run.valid == r.valid and back.run.timing["cycles"] == 205
    assert back.seed is None


def test_ebox_check_and_identify_through_the_emulator(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "check.json"
    proc = subprocess.run([sys.executable, "-m", "tmd", "ebox", "check", "--emulate",
                           "--max-miss-rate", "1", "--json", str(out)], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    c = json.loads(out.read_text())
    assert c["slaves"][0]["name"] == "E/BOX" and c["timing"]["cycles"] == 2048 and c["valid"]
    proc = subprocess.run([sys.executable, "-m", "tmd", "ebox", "check"], capture_output=True,
                          text=True)
    assert proc.returncode == 2 and "--ifname" in proc.stderr
    frf = tmp_path / "frf.json"
    proc = subprocess.run([sys.executable, "-m", "tmd", "identify", "frf", "--rig", "ebox",
                           "--emulate", "--duration", "20", "--runs", str(tmp_path), "--no-rrd",
                           "--json", str(frf)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    from tmd import runs

    rec = runs.load_run(json.loads(frf.read_text())["run"])
    assert rec.backend == "ebox-emulated" and not rec.run.aborted


def test_pysoem_adapter_drives_a_pysoem_shaped_master(monkeypatch):
    """open_master wraps pysoem.Master; a stand-in with pysoem's call shapes (state
    attribute + write_state(), state_check) over the emulator runs a whole run."""
    import sys
    import types

    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    inner = ec.EmulatedMaster(rig, PARAMS)

    class Master:
        def __init__(self):
            self.state = 0
            self.calls = []

        def open(self, ifname):
            self.calls.append(("open", ifname))

        def config_init(self):
            return inner.config_init()

        @property
        def slaves(self):
            return inner.slaves

        def config_map(self):
            inner.config_map()

        def write_state(self):
            inner.write_state(self.state)

        def state_check(self, state, timeout):
            return inner.read_state()

        def read_state(self):
            return inner.read_state()

        def send_processdata(self):
            inner.send_processdata()

        def receive_processdata(self, timeout):
            return inner.receive_processdata(timeout)

        def close(self):
            pass

    fake = types.SimpleNamespace(Master=Master)
    monkeypatch.setitem(sys.modules, "pysoem", fake)
    master = ec.open_master("eth7")
    assert master._m.calls == [("open", "eth7")]
    b = ec.EtherCATBackend(master, PARAMS)
    assert b.needs_realtime  # a real bus always runs paced
    assert b.connect()[0]["name"] == "E/BOX"
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted and r.timing["cycles"] == 102


def test_a_lost_first_cycle_reports_unknown_inputs_not_a_crash():
    """All three attempts of the first cycle lost: the inputs are unknown (NaN), the
    PD controller turns them into NaN and the loop stops safely at 0 V."""
    b, m = _backend(drop={1, 2, 3})
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)))
    assert b.stats["lost_frames"] == 3 and np.all(np.isnan(r.y[0]))
    assert r.aborted and "nan" in r.reason.lower()
    assert ec.unpack_outputs(m.slaves[0].output)[2] == (0, 0)
