"""The E/BOX backend, from bytes to a recorded run, against the emulated E/BOX and a
stand-in for pysoem with pysoem's semantics."""

import struct
import sys
import threading
import time
import types

import numpy as np
import pytest

import tmd
from conftest import SHARED_MACHINE_WATCHDOG
from tmd import ethercat as ec
from tmd.ebox.driver import ENUMERATION_ATTEMPTS
from tmd.ebox import EBox, pd_controller, white_noise
from tmd.virtual import Nonidealities, VirtualRig

PARAMS = tmd.load_params()
T = 1.0 / PARAMS.ebox.sample_rate

_OPEN = []  # backends a test opened, closed after it (their keep-alive threads stop)


@pytest.fixture(autouse=True)
def _close_backends():
    yield
    while _OPEN:
        _OPEN.pop().close()


def _backend(recover=False, **faults):
    """A connected backend on the emulator; `faults` count frames from the next run's
    first frame (the keep-alive is held until that run starts)."""
    # the box's watchdog is 100 ms of wall-clock time; on a shared machine a test process
    # can stall that long, so tests that are not about the watchdog give it 2 s
    kw = {"watchdog": SHARED_MACHINE_WATCHDOG,
          **{k: faults.pop(k) for k in ("watchdog", "transition") if k in faults}}
    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    master = ec.EmulatedMaster(rig, PARAMS, **kw)
    b = ec.EtherCATBackend(master, PARAMS, recover=recover)
    _OPEN.append(b)
    b.connect()
    b.keepalive.pause()  # no idle frames between here and the run: the faults are on its frames
    master.arm(**faults)
    return b, master


# ------------------------------------------------------------- a pysoem stand-in
#
# pysoem.Master and its CdefSlave as the backend uses them, over one E/BOX made of
# bytes. Each detail follows pysoem (src/pysoem/pysoem.pyx) or the SOEM it wraps:
# - config_init() returns the number of slaves and leaves them requested to PRE-OP
#   (SOEM ecx_config_init);
# - expected_wkc is 2 * outputsWKC + inputsWKC of group 0, which config_map() fills
#   in: 0 before it (pysoem _get_expected_wkc);
# - config_map() returns the IO map size and writes SAFE-OP to every slave's AL
#   control (SOEM ecx_config_map_group without manual state change);
# - the PDO assignment 0x1C12/0x1C13 is written by SDO in PRE-OP only (SOEM ebox.c:
#   "this can only be done in pre-OP state"); sdo_write raises on an abort;
# - master.state + write_state() request a state for all slaves; state_check(state,
#   timeout) waits up to `timeout` microseconds and returns the state reached
#   without the error bit, which master.state keeps (SOEM ecx_statecheck on slave
#   0); read_state() returns the lowest state and refreshes each slave's state
#   (with the error bit) and al_status (SOEM ecx_readstate);
# - receive_processdata(timeout) waits up to `timeout` microseconds and returns the
#   working counter, EC_NOFRAME = -1 when no frame came back; a slave in SAFE-OP
#   only adds its inputs (1), in PRE-OP nothing (0);
# - slave.output = b copies len(b) bytes into the IO map, whatever the mapping
#   (pysoem _set_output is a memcpy), slave.input is Ibytes long;
# - the box's sync-manager watchdog drops it to SAFE-OP+ERROR (AL status 0x001B)
#   ~100 ms of wall-clock time after its last good exchange, and it refuses OP
#   unless process data reached it in SAFE-OP.

_PDO_BYTES = {0x1600: 10, 0x1601: 1, 0x1A00: 23, 0x1A01: 201}  # SOEM ebox.c structs


class SdoError(Exception):
    """pysoem's SdoError: its attributes, and no message of its own (pysoem does not
    pass its arguments to Exception)."""

    def __init__(self, slave_pos, index, subindex, abort_code, desc):
        self.slave_pos, self.index, self.subindex = slave_pos, index, subindex
        self.abort_code, self.desc = abort_code, desc


class ConfigMapError(Exception):
    """pysoem's ConfigMapError: SOEM's errors of ecx_config_map_group, in error_list."""

    def __init__(self, error_list):
        self.error_list = error_list


class FakeSlave:
    def __init__(self, master):
        self._m = master
        self.name = master.box["name"]
        self.state = 0
        self.al_status = 0

    def sdo_read(self, index, subindex, size=0, ca=False):
        m = self._m
        m.log.append(("sdo_read", index, subindex, m.al))
        if (index, subindex) in ((0x1009, 0), (0x100A, 0)):
            return b"1.0\x00" if index == 0x1009 else b"2.1\x00"
        if index == 0x8001 and subindex in (1, 2, 3) and m.box["settings"] is not None:
            return bytes([m.box["settings"][subindex - 1]])
        raise SdoError(1, index, subindex, 0x06020000,
                       "The object does not exist in the object directory")

    def sdo_write(self, index, subindex, data, ca=False):
        m = self._m
        m._poll()
        m.log.append(("sdo_write", index, subindex, bytes(data), m.al))
        if m.box["refuse_sdo"]:
            raise SdoError(1, index, subindex, 0x08000020,
                           "Data cannot be transferred or stored to the application")
        if m.al & 0x0F != ec.PREOP:
            raise SdoError(1, index, subindex, 0x08000022,
                           "Data cannot be transferred or stored to the application because of "
                           "the present device state")
        if index in (0x1C12, 0x1C13) and subindex == 0 and bytes(data) in (b"\x00", b"\x01"):
            m.count[index] = bytes(data)[0]  # CoE: the entries are written while this is 0
            return
        if index in (0x1C12, 0x1C13) and subindex == 1 and m.count[index]:
            raise SdoError(1, index, subindex, 0x06010003,
                           "Subindex can not be written, SI0 must be 0 for write access")
        value = struct.unpack("<H", data)[0] if len(data) == 2 else None
        if (index, subindex) not in ((0x1C12, 1), (0x1C13, 1)) or value not in _PDO_BYTES:
            raise SdoError(1, index, subindex, 0x06090030, "Value range of parameter exceeded")
        if not m.box["ignore_assign"]:
            m.assign[index] = value

    @property
    def output(self):
        return bytes(self._m.iomap[: self._m.obytes])

    @output.setter
    def output(self, value):
        m = self._m
        m.iomap[: len(value)] = value  # memcpy of len(value) bytes, like pysoem
        if len(value) > m.obytes:
            m.overrun = True

    @property
    def input(self):
        m = self._m
        return bytes(m.iomap[m.obytes: m.obytes + m.ibytes])

    def write_state(self):
        self._m._request(self.state)


class FakeMaster:
    def __init__(self, **box):
        self.box = dict(name="E/BOX", assign=(0x1600, 0x1A00), refuse_sdo=False,
                        ignore_assign=False, never_op=False, no_wkc=False, transition=0.01,
                        watchdog=0.1, op_needs_pd=True, settings=(1, 1, 0), refuse_map=False,
                        missed_enumerations=0)
        self.box.update(box)
        self.state = 0
        self.slaves = None
        self.log = []
        self.drop = set()
        self.frames = 0
        self.receive_timeouts = []
        self.is_open = False
        self.overrun = False
        self.al, self._pending, self._since = ec.INIT, None, 0.0
        self._last_good = self._last_pd = -1e9
        self.al_status = 0
        self.assign = {0x1C12: self.box["assign"][0], 0x1C13: self.box["assign"][1]}
        self.count = {0x1C12: 1, 0x1C13: 1}  # each assignment's :00
        self.obytes = self.ibytes = 0
        self._wkc = (0, 0)
        self.iomap = bytearray(512)
        self.counter = 0
        self.trips = 0

    # the box's state machine on wall-clock time
    def _request(self, state):
        # a pending request, not a target: SAFE-OP + ACK has the value of SAFE-OP + ERROR
        self.log.append(("request", state, self.al))
        self._pending, self._since = state, time.monotonic()

    def _poll(self):
        now = time.monotonic()
        if self.al == ec.OP and now - self._last_good > self.box["watchdog"]:
            self._error(0x001B)
            self.trips += 1
        if self._pending is None or now - self._since < self.box["transition"]:
            return
        t, self._pending = self._pending, None
        if t & ec.STATE_ACK:
            self.al, self.al_status = self.al & 0x0F, 0
            t &= 0x0F
        if t == self.al or self.al & ec.STATE_ERROR:
            return  # there already, or an error is acknowledged first (INIT too: the ESC
            # keeps its error indicator until the ack bit is written)
        if t == ec.OP:
            no_pd = self.box["op_needs_pd"] and now - self._last_pd > 0.1
            if self.al != ec.SAFEOP or self.box["never_op"] or no_pd:
                self._error(0x001B)
            else:
                self.al, self._last_good = ec.OP, now
        else:
            self.al, self.al_status = t, 0

    def _error(self, code):
        self.al = (self.al & 0x0F if self.al & 0x0F != ec.OP else ec.SAFEOP) | ec.STATE_ERROR
        self.al_status = code
        self.iomap[: self.obytes] = bytes(self.obytes)

    def _check_open(self):
        if not self.is_open:
            raise RuntimeError("SOEM Network interface is not initialized or has been closed")

    # pysoem.Master
    def open(self, ifname):
        self.ifname, self.is_open = ifname, True

    def config_init(self, usetable=False):
        self._check_open()
        self.slaves = []
        if self.box["missed_enumerations"] > 0:  # the answer came after SOEM's 20 ms
            self.box["missed_enumerations"] -= 1
            return -1  # ecx_BRD's EC_NOFRAME, which pysoem returns as it is
        self.slaves = [FakeSlave(self)]
        self._request(ec.PREOP)
        return len(self.slaves)

    def config_map(self):
        self._check_open()
        if self.box["refuse_map"]:  # SOEM read the mapping by SDO and the box aborted
            raise ConfigMapError([SdoError(1, 0x1C12, 0, 0x06020000,
                                           "The object does not exist in the object directory")])
        self.obytes = _PDO_BYTES[self.assign[0x1C12]]
        self.ibytes = _PDO_BYTES[self.assign[0x1C13]]
        self._wkc = (0, 0) if self.box["no_wkc"] else (1, 1)
        self._request(ec.SAFEOP)
        return self.obytes + self.ibytes

    @property
    def expected_wkc(self):
        return 2 * self._wkc[0] + self._wkc[1]

    def write_state(self):
        self._check_open()
        self._request(self.state)
        return 1

    def read_state(self):
        self._check_open()
        self._poll()
        self.slaves[0].state, self.slaves[0].al_status = self.al, self.al_status
        self.state = self.al & 0x0F
        return self.al & 0x0F

    def state_check(self, expected, timeout=50000):
        self._check_open()
        end = time.monotonic() + timeout * 1e-6
        while True:
            self._poll()
            if self.al & 0x0F == expected or time.monotonic() >= end:
                break
            time.sleep(0.0005)
        self.state = self.al
        return self.al & 0x0F

    def send_processdata(self):
        self._check_open()
        self.frames += 1
        return 1

    def receive_processdata(self, timeout=2000):
        self._check_open()
        self.receive_timeouts.append(timeout)
        self._poll()
        if self.frames in self.drop:
            time.sleep(timeout * 1e-6)
            return -1
        now = time.monotonic()
        state = self.al & 0x0F
        if state not in (ec.SAFEOP, ec.OP):
            return 0
        self.counter = (self.counter + 1) & 0xFF
        self.iomap[self.obytes: self.obytes + self.ibytes] = bytes(self.ibytes)
        if self.ibytes >= 2:
            self.iomap[self.obytes + 1] = self.counter
        self._last_pd = now
        if state == ec.SAFEOP:
            return self._wkc[1]
        self._last_good = now
        return self.expected_wkc

    def close(self):
        self.log.append(("close",))
        self.is_open = False


def _pysoem(monkeypatch, **box):
    """Put the stand-in in place of pysoem; returns the list of masters it makes."""
    made = []

    def Master():
        m = FakeMaster(**box)
        made.append(m)
        return m

    monkeypatch.setitem(sys.modules, "pysoem", types.SimpleNamespace(Master=Master))
    return made


def _fake_backend(monkeypatch, connect=True, **box):
    """A backend on the stand-in, whose watchdog is the shared machine's unless a test
    of the watchdog gives one (see _backend)."""
    made = _pysoem(monkeypatch, **{"watchdog": SHARED_MACHINE_WATCHDOG, **box})
    b = ec.EtherCATBackend(ec.open_master("eth7"), PARAMS)
    _OPEN.append(b)
    if connect:
        b.connect()
    return b, made[0]


# ------------------------------------------------------------ the process image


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


# ------------------------------------------------------------ runs on the emulator


def test_an_enumeration_a_busy_host_missed_is_tried_again(monkeypatch):
    # under load 8 the real SOEM master once found no slave on the software box
    # (config_init: one broadcast read with a 20 ms timeout)
    b, m = _fake_backend(monkeypatch, missed_enumerations=ENUMERATION_ATTEMPTS - 1)
    assert b.slaves_info[0]["name"] == "E/BOX" and m.read_state() == ec.OP


def test_a_bus_that_never_answers_is_one_clear_line(monkeypatch):
    b, m = _fake_backend(monkeypatch, connect=False, missed_enumerations=99)
    expected = (rf"no EtherCAT slaves answered .* in {ENUMERATION_ATTEMPTS} enumerations "
                r"\(config_init returned -1")
    with pytest.raises(ec.EtherCATError, match=expected):
        b.connect()
    assert not m.is_open  # the master is closed on the way out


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
    # the emulated box sampled the rig at rest before the run: another noise phase
    assert np.max(np.abs(r.y[:, 2] - ref.y[:, 2])) < 1e-3
    assert b.stats["counter_gaps"] == 0 and b.stats["lost_frames"] == 0


def test_lost_frames_are_booked_and_the_loop_goes_on():
    b, _ = _backend(drop={50, 120, 121})
    r = EBox(b, PARAMS).run(pd_controller(), 0.25, np.zeros((512, 2)))
    assert not r.aborted and b.stats["lost_frames"] == 3 and b.stats["wkc_errors"] == 0
    assert r.y.shape[0] == 512


def test_working_counter_errors_are_booked():
    b, _ = _backend(bad_wkc={10, 11})
    r = EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)))
    assert not r.aborted and b.stats["wkc_errors"] == 2 and b.stats["lost_frames"] == 0


def test_counter_gaps_are_counted():
    b, _ = _backend(counter_skip={30, 60})
    EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)))
    assert b.stats["counter_gaps"] == 2
    EBox(b, PARAMS).run(pd_controller(), 0.1, np.zeros((205, 2)))
    assert b.stats["counter_gaps"] == 0  # the statistics are per run


def test_watchdog_drop_to_safe_op_stops_the_run():
    # ~0.2 s of lost frames: the box's watchdog trips after 0.1 s; the next frame that
    # comes back shows it in SAFE-OP+ERROR
    b, m = _backend(drop=set(range(100, 800)), watchdog=0.1)
    b.max_consecutive_losses = 10_000
    r = EBox(b, PARAMS).run(pd_controller(), 1.0, np.full((2048, 2), 0.5))
    assert r.aborted and "left OP" in r.reason and "SAFE-OP+ERROR" in r.reason, r.reason
    assert r.dac[-1].tolist() == [0.0, 0.0]


def test_repeated_loss_stops_the_run():
    b, _ = _backend(drop=set(range(100, 10_000)), watchdog=10.0)
    r = EBox(b, PARAMS).run(pd_controller(), 1.0, np.zeros((2048, 2)))
    assert r.aborted and "in a row" in r.reason


def test_recovery_when_asked():
    # 300 lost frames of ~0.3 ms each (>= 88 ms): a 50 ms watchdog trips; 50 ms, not
    # less, leaves the way back to OP room on a busy machine
    b, m = _backend(drop=set(range(100, 400)), watchdog=0.05, recover=True)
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
    with pytest.raises(ec.EtherCATError, match="outside a run"):
        b.exchange(np.zeros(2))  # the keep-alive may own the bus
    b.start(10)
    written, _, _ = b.exchange(np.array([9.0, -9.0]))
    b.safe_stop()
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
    with pytest.raises(ec.EtherCATError, match=r"pysoem is not installed.*make venv"):
        ec.open_master("eth0")


def test_paced_loop_measures_every_cycle_and_marks_invalid_runs():
    b, _ = _backend()
    box = EBox(b, PARAMS)
    calls = {"n": 0}

    def slow_now_and_then(y, fs):
        calls["n"] += 1
        if calls["n"] % 100 == 0:
            time.sleep(0.003)  # six periods, then ~10 cycles of catch-up
        return np.zeros(2)

    r = box.run(slow_now_and_then, 0.5, np.zeros((1024, 2)), realtime=True, max_miss_rate=1e-3)
    t = r.timing
    # paced: no cycle before its slot (unpaced, the median would be ~0.25 s early) and
    # not slower than the rate; the median period is left out, as on a loaded machine
    # preemptions and their catch-up cycles can be half of them
    assert t["cycles"] == 1024 and t["lateness_p50"] >= 0 and t["period_p50"] <= 1.2 * T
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


def test_ebox_check_and_identify_through_the_emulator(tmp_path, shared_machine, capsys):
    """The commands against the emulated box, in this process. A functional test on a
    shared machine: the box's watchdog is 2 s (`shared_machine`, not the real 0.1 s a
    stalled process loses) and the runs accept any share of missed cycles (the check's
    --max-miss-rate 1); the watchdog is tested by the deliberate stall below."""
    import json

    from tmd.cli import main

    out = tmp_path / "check.json"
    code = main(["ebox", "check", "--emulate", "--max-miss-rate", "1", "--json", str(out)])
    assert code == 0, capsys.readouterr().err
    c = json.loads(out.read_text())
    assert c["slaves"][0]["name"] == "E/BOX" and c["timing"]["cycles"] == 2048 and c["valid"]
    capsys.readouterr()
    assert main(["ebox", "check"]) == 2
    err = capsys.readouterr().err
    assert "tmd ebox check needs --ifname IF" in err
    assert "--emulate" in err and "--rig" not in err
    frf = tmp_path / "frf.json"
    code = main(["identify", "frf", "--rig", "ebox", "--emulate", "--duration", "8",
                 "--resolution", "1", "--runs", str(tmp_path), "--no-rrd", "--json", str(frf)])
    assert code == 0, capsys.readouterr().err
    from tmd import runs

    rec = runs.load_run(json.loads(frf.read_text())["run"])
    assert rec.backend == "ebox-emulated" and not rec.run.aborted
    assert rec.run.y.shape[0] == 8 * 2048


def test_a_stalled_loop_loses_the_box_to_its_watchdog():
    """The box's own 0.1 s watchdog against a loop that stalls for 0.35 s (a controller
    that sleeps): the box drops to SAFE-OP+ERROR, the run stops with the reason and 0 V
    on the outputs. Load on the machine only lengthens the stall: the verdict holds."""
    b, m = _backend(watchdog=ec.WATCHDOG)
    assert m.watchdog == ec.WATCHDOG == 0.1
    inner = pd_controller()
    inner.reset(PARAMS.ebox.sample_rate)
    calls = {"n": 0}

    def stalling(y, fs):
        calls["n"] += 1
        if calls["n"] == 50:
            time.sleep(0.35)
        return inner(y, fs)

    r = EBox(b, PARAMS).run(stalling, 0.5, np.full((1024, 2), 0.5))
    assert r.aborted and "left OP" in r.reason and "SAFE-OP+ERROR" in r.reason, r.reason
    assert "watchdog" in r.reason
    assert 50 <= calls["n"] < 1024
    assert r.dac[-1].tolist() == [0.0, 0.0]
    assert m.read_state() == ec.SAFEOP and m.slaves[0].state == ec.SAFEOP | ec.STATE_ERROR
    assert m.slaves[0].al_status == ec.AL_SM_WATCHDOG


def test_a_lost_first_cycle_reports_unknown_inputs_not_a_crash():
    """The first frame lost: the inputs are unknown (NaN), the PD controller turns
    them into NaN and the loop stops safely at 0 V."""
    b, m = _backend(drop={1})
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)))
    assert b.stats["lost_frames"] == 1 and np.all(np.isnan(r.y[0]))
    assert r.aborted and "nan" in r.reason.lower()
    assert ec.unpack_outputs(m.slaves[0].output)[2] == (0, 0)


# ------------------------------------------- bring-up against pysoem's semantics


def test_pysoem_adapter_drives_a_pysoem_shaped_master(monkeypatch):
    b, m = _fake_backend(monkeypatch)
    assert m.ifname == "eth7" and b.needs_realtime  # a real bus always runs paced
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted and r.timing["cycles"] == 102


def test_the_working_counter_is_read_after_mapping(monkeypatch):
    """pysoem's expected_wkc is 0 until config_map(): the backend, built before it
    connects, must count good frames as good."""
    b, m = _fake_backend(monkeypatch, connect=False)
    assert m.expected_wkc == 0
    b.connect()
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted, r.reason
    assert b.stats["wkc_errors"] == 0 and np.all(np.isfinite(r.y))


def test_a_non_positive_expected_working_counter_is_refused(monkeypatch):
    with pytest.raises(ec.EtherCATError, match="working counter"):
        _fake_backend(monkeypatch, no_wkc=True)


def test_a_lost_frame_is_soems_no_frame_and_is_booked_as_lost(monkeypatch):
    b, m = _fake_backend(monkeypatch)
    b.keepalive.pause()
    m.drop = {m.frames + 30}
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted, r.reason
    assert b.stats["lost_frames"] == 1 and b.stats["wkc_errors"] == 0


def test_pdos_are_assigned_in_pre_op_and_the_sizes_checked(monkeypatch):
    """A box left in SOEM's stream mapping (0x1601/0x1A01: 1 byte out, 201 in) is put
    back to 0x1600/0x1A00 by SDO in PRE-OP, before the mapping."""
    b, m = _fake_backend(monkeypatch, assign=(0x1601, 0x1A01))
    writes = [e for e in m.log if e[0] == "sdo_write"]
    assert [(i, s, d) for _, i, s, d, _ in writes] == [  # CoE's order: :00 = 0, :01, :00 = 1
        (0x1C12, 0, b"\x00"), (0x1C12, 1, struct.pack("<H", 0x1600)), (0x1C12, 0, b"\x01"),
        (0x1C13, 0, b"\x00"), (0x1C13, 1, struct.pack("<H", 0x1A00)), (0x1C13, 0, b"\x01")]
    assert all(state == ec.PREOP for *_, state in writes)
    assert len(m.slaves[0].output) == 10 and len(m.slaves[0].input) == 23
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted and not m.overrun


@pytest.mark.parametrize("box, match", [
    (dict(assign=(0x1601, 0x1A01), ignore_assign=True), r"1 output bytes and 201 input bytes"),
    (dict(refuse_sdo=True), r"0x1C12"),
])
def test_a_box_in_another_mapping_is_refused(monkeypatch, box, match):
    made = _pysoem(monkeypatch, **box)
    b = ec.EtherCATBackend(ec.open_master("eth7"), PARAMS)
    with pytest.raises(ec.EtherCATError, match=match):
        b.connect()
    m = made[0]
    assert not m.overrun and not m.is_open and m.al == ec.INIT  # left cleanly


def test_process_data_flows_before_op_is_asked_for(monkeypatch):
    """The box refuses OP unless process data reached it in SAFE-OP (as a real slave's
    sync manager does), and each state takes a while to reach."""
    b, m = _fake_backend(monkeypatch, transition=0.02)
    assert m.read_state() == ec.OP
    op = next(i for i, e in enumerate(m.log) if e[0] == "request" and e[1] == ec.OP)
    assert m.log[op][2] == ec.SAFEOP and m.receive_timeouts  # asked in SAFE-OP ...
    assert m.frames >= 1 and m._last_pd > 0  # ... after process data


def test_a_state_not_reached_times_out_and_leaves_cleanly(monkeypatch):
    made = _pysoem(monkeypatch, never_op=True)
    b = ec.EtherCATBackend(ec.open_master("eth7"), PARAMS, state_timeout=0.3)
    t = time.monotonic()
    with pytest.raises(ec.EtherCATError, match=r"OP.*SAFE-OP\+ERROR.*0x001B"):
        b.connect()
    assert time.monotonic() - t < 2.0
    m = made[0]
    assert m.al == ec.INIT and not m.is_open


def _frames_flow(m, n=20, timeout=30.0):
    """True once the box has had `n` more frames: the keep-alive's, while no run owns
    the bus (a generous timeout, so a busy machine only makes it slower)."""
    start, end = m.frames, time.monotonic() + timeout
    while m.frames < start + n and time.monotonic() < end:
        time.sleep(0.01)
    return m.frames >= start + n


def test_the_bus_keeps_cycling_between_runs(monkeypatch):
    """Between connecting and a run, and between two runs, the keep-alive sends
    process data, so the box's ~100 ms watchdog is fed while the command does
    something else. (Whether a loaded machine feeds it in time is for `make bench`.)"""
    b, m = _fake_backend(monkeypatch)
    assert _frames_flow(m)
    r1 = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert _frames_flow(m)
    r2 = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r1.aborted and not r2.aborted, (r1.reason, r2.reason)
    assert m.trips == 0 and m.read_state() == ec.OP


def test_the_keep_alive_is_paused_while_a_run_owns_the_bus(monkeypatch):
    b, m = _fake_backend(monkeypatch)
    frames = []

    def ctl(y, fs):
        frames.append(m.frames)
        return np.zeros(2)

    EBox(b, PARAMS).run(ctl, 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert np.all(np.diff(frames) == 1)  # one frame per cycle: no other sender


def test_leaves_cleanly_also_on_an_exception(monkeypatch):
    made = _pysoem(monkeypatch)
    with pytest.raises(ZeroDivisionError):
        with ec.EtherCATBackend(ec.open_master("eth7"), PARAMS) as b:
            assert made[0].read_state() == ec.OP
            thread = b.keepalive
            1 / 0
    m = made[0]
    assert m.al == ec.INIT and not m.is_open and not thread.is_alive()
    assert m.slaves[0].output == bytes(10) or not m.is_open


# --------------------------------------------------------------------- timing


def test_a_lost_frame_is_not_retried_and_the_timeout_fits_the_cycle(monkeypatch):
    b, m = _fake_backend(monkeypatch)
    b.keepalive.pause()
    m.receive_timeouts.clear()
    m.drop = {m.frames + k for k in (20, 21, 60)}
    seen = []

    def ctl(y, fs):
        seen.append(len(m.receive_timeouts))
        return np.zeros(2)

    r = EBox(b, PARAMS).run(ctl, 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted, r.reason
    # cycle k has seen the start's frame and k exchanges: one receive a cycle, no
    # second try after a loss
    assert seen == [1 + k for k in range(102)]
    assert max(m.receive_timeouts) <= 0.75 * T * 1e6  # microseconds, within the period
    assert b.stats["lost_frames"] == 3


class _Clock:
    """The paced loop's clock, made virtual: each reading takes 1 us, a wait ends exactly
    at its deadline, and a stall is a jump. The loop's arithmetic of slots and gaps is
    then the same on a quiet machine and on one at load 17."""

    def __init__(self):
        self.now = 1000.0

    def perf_counter(self):
        self.now += 1e-6
        return self.now

    def wait_until(self, deadline):
        self.now = max(self.now, deadline)


def test_a_stall_is_skipped_booked_and_marked_not_caught_up(monkeypatch):
    """One 10 ms stall (~20 periods): the loop skips the cycles it missed and books
    them; the sample measured after the gap is marked; no burst of back-to-back
    cycles follows (the old loop sent ~20 cycles 60 us apart to catch up). The stall
    is injected on a virtual clock (old: a real 10 ms sleep, and a busy machine added
    gaps of its own)."""
    from tmd.ebox import loop

    clock = _Clock()
    monkeypatch.setattr(loop, "time", types.SimpleNamespace(
        perf_counter=clock.perf_counter, sleep=time.sleep, strftime=time.strftime,
        gmtime=time.gmtime))
    monkeypatch.setattr(loop, "wait_until", clock.wait_until)
    b, _ = _backend()
    calls = {"n": 0}

    def stall_once(y, fs):
        calls["n"] += 1
        if calls["n"] == 200:
            clock.now += 0.010
        return np.zeros(2)

    r = EBox(b, PARAMS).run(stall_once, 0.25, np.zeros((512, 2)), realtime=True,
                            max_miss_rate=0.01)
    t = r.timing
    stall = 0.010 * 2048  # the stall in periods: 20.48
    # the cycle after it starts in the first slot not yet half a period past, slot 219:
    # 19 slots skipped, each a missed deadline; the measurement after the gap (sample
    # 200) is booked 20 cycles late; nothing else is late
    skipped = int(np.ceil(stall - loop.LATE)) - 1
    assert t["gaps"] == [[200, round(stall)]], t["gaps"]
    assert t["skipped_cycles"] == t["missed_deadlines"] == skipped == 19, t
    assert not r.valid and "invalid" in r.reason
    assert t["cycles"] == 512  # every sample was run; the slots skipped are extra
    # no catch-up: every period is one slot but the stall's
    assert t["period_p50"] == pytest.approx(T, rel=1e-3)
    assert t["period_max"] == pytest.approx(stall * T, rel=1e-3)


# ------------------------------------------------- the emulator follows the box


@pytest.fixture(params=["emulator", "pysoem stand-in"])
def raw_master(request):
    if request.param == "emulator":
        m = ec.EmulatedMaster(VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1), PARAMS)
    else:
        m = FakeMaster(transition=0.002)
    m.open("eth7")
    yield m
    m.close()


def test_the_emulator_follows_pysoem_and_the_box(raw_master):
    m = raw_master
    assert m.config_init() == 1 and m.state_check(ec.PREOP, 200_000) == ec.PREOP
    assert m.expected_wkc == 0  # not before the mapping
    assert m.config_map() == 33 and m.expected_wkc == 3
    assert m.state_check(ec.SAFEOP, 200_000) == ec.SAFEOP  # config_map leaves SAFE-OP
    s = m.slaves[0]
    assert len(s.output) == 10 and len(s.input) == 23
    m.state = ec.OP
    m.write_state()
    assert m.state_check(ec.OP, 50_000) != ec.OP  # no process data yet: refused
    assert m.state & ec.STATE_ERROR
    assert m.read_state() == ec.SAFEOP and s.state & ec.STATE_ERROR and s.al_status == 0x001B
    s.state = ec.SAFEOP | ec.STATE_ACK
    s.write_state()
    # state_check masks the error bit: it returns SAFE-OP before the acknowledgement
    assert m.state_check(ec.SAFEOP, 200_000) == ec.SAFEOP
    end = time.monotonic() + 0.2
    while (m.read_state(), s.state) != (ec.SAFEOP, ec.SAFEOP) and time.monotonic() < end:
        time.sleep(0.001)
    assert s.state == ec.SAFEOP and s.al_status == 0
    m.send_processdata()
    assert m.receive_processdata(300) == 1  # SAFE-OP: the inputs only
    m.state = ec.OP
    m.write_state()
    assert m.state_check(ec.OP, 200_000) == ec.OP
    m.drop = {m.frames + 1}
    m.send_processdata()
    assert m.receive_processdata(300) == ec.NOFRAME == -1
    m.send_processdata()
    assert m.receive_processdata(300) == 3
    # the watchdog runs on wall-clock time, not on calls: many lost frames in a short
    # time do not trip it, a quiet 0.15 s does
    m.drop = set(range(m.frames + 1, m.frames + 301))
    t = time.monotonic()
    for _ in range(300):
        m.send_processdata()
        m.receive_processdata(10)
    if time.monotonic() - t < 0.08:
        assert m.read_state() == ec.OP
    m.send_processdata()
    assert m.receive_processdata(300) == 3
    time.sleep(0.15)
    assert m.read_state() == ec.SAFEOP and s.state == ec.SAFEOP | ec.STATE_ERROR
    assert s.al_status == 0x001B


# ------------------------------------------------- from the review of the driver


def test_closing_after_a_watchdog_trip_acknowledges_the_error(monkeypatch):
    """Old: close() after a trip asked for INIT without the ack bit; the box (its error
    indicator set) stayed in SAFE-OP+ERROR: "did not reach INIT"."""
    for b, m in (_fake_backend(monkeypatch, watchdog=0.05), _backend(watchdog=0.05)):
        b.keepalive.pause()  # no frames: the watchdog trips
        time.sleep(0.15)
        m.read_state()
        assert m.slaves[0].state == ec.SAFEOP | ec.STATE_ERROR
        b.close()  # no error
        assert b._closed


def test_a_refused_mapping_is_one_clear_line(monkeypatch, capsys):
    """Old: pysoem's ConfigMapError (its error list, no message) came out as a
    traceback."""
    from tmd import cli

    _pysoem(monkeypatch, refuse_map=True)
    code = cli.main(["ebox", "check", "--ifname", "eth7"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("tmd: error: mapping the process")
    assert "SDO 0x1C12:00 aborted" in err[0] and "0x06020000" in err[0]


def test_the_box_settings_are_read_in_pre_op_and_used(monkeypatch):
    """0x8001:01/02, the ADC summation filter: the box sends the sum of n samples; the
    driver divides by n. Old: ignored, the ADC read n times too large."""
    b4, m4 = _fake_backend(monkeypatch, settings=(4, 2, 0))
    reads = [e for e in m4.log if e[0] == "sdo_read" and e[1] == 0x8001]
    assert [e[2] for e in reads] == [1, 2, 3] and all(e[3] & 0x0F == ec.PREOP for e in reads)
    assert b4.slaves_info[0]["settings"] == {"adc_sum": [4, 2], "encoder_mode": 0, "read": True}
    emu_plain, _ = _backend()
    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    summed = ec.EmulatedMaster(rig, PARAMS, settings=(4, 4, 0), watchdog=2.0)
    bs = ec.EtherCATBackend(summed, PARAMS)
    _OPEN.append(bs)
    bs.connect()
    exc = np.zeros((512, 2))
    exc[:, 1] = 0.5
    r_plain = EBox(emu_plain, PARAMS).run(pd_controller(), 0.25, exc)
    r_sum = EBox(bs, PARAMS).run(pd_controller(), 0.25, exc)
    np.testing.assert_allclose(np.mean(r_sum.y[:, 2]), np.mean(r_plain.y[:, 2]), rtol=0.05)


def test_a_box_with_timestamped_encoders_is_refused(monkeypatch):
    b, m = _fake_backend(monkeypatch, connect=False, settings=(1, 1, 1))
    with pytest.raises(ec.EtherCATError, match=r"encoder mode 0x8001:03 is 1"):
        b.connect()
    assert m.log[-1] == ("close",)


def test_a_box_whose_settings_cannot_be_read_is_refused(monkeypatch):
    """Old (Rig-ready, 8): a failed read of 0x8001 silently meant "no summation filter";
    a box set to n = 4 would have read 4 times high."""
    b, m = _fake_backend(monkeypatch, connect=False, settings=None)
    with pytest.raises(ec.EtherCATError, match=r"cannot read the E/BOX's settings 0x8001 .*the "
                                               r"ADC scale is unknown"):
        b.connect()
    assert m.log[-1] == ("close",)


def test_an_interface_that_is_not_there_is_named_so(monkeypatch):
    """Old (Rig-ready, 8): `--ifname nope0` blamed the access rights, even for root."""
    from tmd.ebox import driver

    class NoSuchInterface:
        class Master:
            def open(self, ifname):
                raise ConnectionError(f"could not open interface {ifname}")

    monkeypatch.setitem(sys.modules, "pysoem", NoSuchInterface)
    with pytest.raises(ec.EtherCATError, match="no network interface of that name here"):
        driver.open_master("nope0")


# ------------------------------------------------- the box leaves OP, its WKC whole


@pytest.mark.parametrize("keep_wkc", [False, True])
def test_a_box_that_leaves_op_is_caught_whatever_its_working_counter(keep_wkc):
    """Old (Rig-ready, 1): the driver read the AL state only when the working counter was
    wrong; a slave that keeps it whole in SAFE-OP+ERROR (an independent one did, a real
    ESC may) left a run recorded with the box's outputs off in 11 706 of 12 288 samples,
    aborted = False. Now the state is read every STATE_EVERY_S (20 cycles at 2048 Hz)
    as well: the trip in the 300th cycle ends the run within them, 0 V last, the state named."""
    from tmd.ebox.driver import STATE_EVERY_S
    from tmd.ebox.protocol import AL_SM_WATCHDOG

    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    master = ec.EmulatedMaster(rig, PARAMS, watchdog=SHARED_MACHINE_WATCHDOG,
                               keep_wkc=keep_wkc)
    b = ec.EtherCATBackend(master, PARAMS)
    _OPEN.append(b)
    b.connect()
    calls = {"n": 0}

    def trip_at_300(y, fs):
        calls["n"] += 1
        if calls["n"] == 300:
            master._error(AL_SM_WATCHDOG)  # the box trips; its WKC as keep_wkc says
        return np.full(2, 0.5)

    r = EBox(b, PARAMS).run(trip_at_300, 1.0, np.zeros((2048, 2)), max_miss_rate=1.0)
    every = int(STATE_EVERY_S * 2048)
    assert r.aborted and "left OP during the run" in r.reason, r.reason
    assert "SAFE-OP+ERROR" in r.reason and "0x001B" in r.reason
    seen = r.y.shape[0] - 1  # the sample whose exchange saw the trip
    assert 299 <= seen <= 299 + every, (seen, every)  # the trip came in sample 299's cycle
    if not keep_wkc:  # a short working counter is seen on that very frame
        assert seen == 299
    assert r.dac[-1].tolist() == [0.0, 0.0]


def test_a_run_that_ends_whole_ramps_its_outputs_down():
    """Old (Rig-ready, 8): a normal end stepped the outputs straight to 0 V (1.59 V to 0
    seen on the wire); now as a stop does, over RAMP_SECONDS at the cycle rate."""
    from tmd.ebox import RAMP_SECONDS

    b, _ = _backend()
    sent = []
    exchange = b.exchange

    def recorded(u):
        sent.append(np.asarray(u, dtype=float).copy())
        return exchange(u)

    b.exchange = recorded
    r = EBox(b, PARAMS).run(lambda y, fs: np.array([1.5, -1.0]), 0.05, np.zeros((102, 2)),
                            max_miss_rate=1.0)
    assert not r.aborted and r.y.shape[0] == 102
    after = np.array(sent[102:])  # what went out after the record's last sample
    steps = int(RAMP_SECONDS * 2048)
    assert len(after) == steps and after[-1].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(after[:, 0], 1.5 * np.arange(steps - 1, -1, -1) / steps)
    assert np.all(np.diff(np.abs(after), axis=0) <= 0)


def test_a_reply_after_its_cycle_is_late_not_good(monkeypatch):
    """Old (Rig-ready, 4): a reply 2 ms late (four periods) was taken as a good exchange
    (1990 of 2000 in review). It is booked as a reply after its cycle, and the run's
    miss rate counts it."""
    b, m = _fake_backend(monkeypatch)
    b.keepalive.pause()
    receive = b.master.receive_processdata
    calls = {"n": 0}

    def slow_once(timeout_us):
        calls["n"] += 1
        if calls["n"] == 40:
            time.sleep(0.002)  # the frame comes back, 2 ms after it went out
        return receive(timeout_us)

    monkeypatch.setattr(b.master, "receive_processdata", slow_once)
    r = EBox(b, PARAMS).run(pd_controller(), 0.05, np.zeros((102, 2)), max_miss_rate=1.0)
    assert not r.aborted, r.reason
    assert r.timing["bus_late_replies"] >= 1  # that one (a busy machine may add others)
    assert r.timing["miss_rate"] >= 1 / (102 + r.timing.get("skipped_cycles", 0))


def test_the_box_is_found_by_its_product_code_or_its_name():
    """Old (Rig-ready, 7): the driver matched on the name "E/BOX" alone; the public TU/e
    master knows the box by its product codes 0x01107001 and 0x00904004."""
    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    master = ec.EmulatedMaster(rig, PARAMS, watchdog=SHARED_MACHINE_WATCHDOG)
    master.config_init()
    slave = master.slaves[0]
    slave.name, slave.id = "EBOX-2", 0x00904004  # another name, the second code
    master.config_init = lambda: 1  # keep this slave object (enumeration done above)
    b = ec.EtherCATBackend(master, PARAMS)
    _OPEN.append(b)
    info = b.connect()
    assert info[0]["product"] == "0x00904004" and info[0]["name"] == "EBOX-2"
    rig2 = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    other = ec.EmulatedMaster(rig2, PARAMS, watchdog=SHARED_MACHINE_WATCHDOG)
    other.config_init()
    other.slaves[0].name, other.slaves[0].id = "EL3102", 0x0C1E3052
    other.config_init = lambda: 1
    with pytest.raises(ec.EtherCATError, match=r"no E/BOX on the bus .*found: EL3102 "
                                               r"\(0x0C1E3052\)"):
        ec.EtherCATBackend(other, PARAMS).connect()


def test_an_adc_at_its_limit_is_flagged():
    """Old (Rig-ready, 7): a measurement clipped at +-(10 V - 1 LSB), which the TU/e
    master's ec.c flags, was taken as a value. The box's converter clips there (the
    emulator too), and the run says how many samples did."""
    small = PARAMS.replace("ebox", adc_range=1e-3)  # 1 mV full scale: the shunt clips
    rig = VirtualRig(small, "tmd", Nonidealities(), seed=1)
    b = ec.EtherCATBackend(ec.EmulatedMaster(rig, small, watchdog=SHARED_MACHINE_WATCHDOG),
                           small)
    _OPEN.append(b)
    b.connect()
    r = EBox(b, small).run(lambda y, fs: np.array([1.0, 1.0]), 0.1, np.zeros((205, 2)),
                           realtime=True, max_miss_rate=1.0)
    clipped = r.timing["bus_adc_clipped"]
    assert clipped > 0 and f"{clipped} samples with an ADC at its limit" in r.reason
    assert np.max(np.abs(r.y[:, 2:4])) <= 1e-3 * (1 - 1e-5) + 1e-15
