"""The real E/BOX over EtherCAT, and a byte-level emulator of it.

The E/BOX's process image (public SOEM ``test/linux/ebox/ebox.c`` and the TU/e
``ec_Ebox`` S-function), packed little-endian:

- RxPDO 0x1600, 10 bytes out: u8 control, u8 dout, i16 aout[2], u16 pwmout[2];
- TxPDO 0x1A00, 23 bytes in: u8 status, u8 counter, u8 din, i32 ain[2],
  u32 tsain, i32 enc[2].

Scaling: ADC +-10 V <-> +-100000 counts; DAC +-10 V <-> +-32767 counts, clipped
before packing and never wrapped; encoder counts are int32 without overflow
protection and are unwrapped across the 32-bit wrap here. The u8 counter
advances every cycle.

Bring-up (:meth:`EtherCATBackend.connect`): enumerate (PRE-OP), read the
versions, assign 0x1600 to 0x1C12 and 0x1A00 to 0x1C13 by SDO while in PRE-OP,
map, check the mapped sizes (10 bytes out, 23 in) and the expected working
counter, wait for SAFE-OP, exchange process data, then ask for OP and keep
exchanging until it is reached. Every state is waited for with a timeout. While
the box is in OP and no run owns the bus, a keep-alive thread keeps exchanging
(zero outputs), so the box's ~100 ms watchdog does not trip between runs.
:meth:`EtherCATBackend.close` (also the context manager's exit) steps the box
down to SAFE-OP and INIT and closes the master.

Distributed clocks are not used. SOEM's ``ebox.c`` starts SYNC0 (``ec_dcsync0``,
8 us) only for the box's stream mapping (0x1601/0x1A01, 100 ADC samples per
frame at 125 kHz) and restores 0x1600/0x1A00 afterwards; in the standard mapping
used here each frame carries one sample, the box runs free, synchronous to the
frames, and the master's loop sets the pace (the u8 counter and the tsain
timestamp show what the box saw).

The backend talks to pysoem's ``Master`` surface: :func:`open_master` wraps
``pysoem.Master`` (``pip install .[ebox]``), and :class:`EmulatedMaster` is an
E/BOX made of bytes with pysoem's semantics, backed by the virtual rig, that can
drop frames, spoil the working counter or fall to SAFE-OP on its watchdog.
:class:`EtherCATBackend` is the E-box backend on either.
"""

from __future__ import annotations

import dataclasses
import struct
import threading
import time

import numpy as np

__all__ = [
    "RX_FORMAT", "TX_FORMAT", "Inputs", "pack_outputs", "unpack_inputs", "dac_counts",
    "adc_volts", "EncoderUnwrapper", "EtherCATError", "EmulatedMaster", "EtherCATBackend",
    "open_master", "SLAVE_NAME", "NOFRAME",
]

RX_FORMAT = "<BBhhHH"  # outputs to the box: 10 bytes
TX_FORMAT = "<BBBiiIii"  # inputs from the box: 23 bytes
assert struct.calcsize(RX_FORMAT) == 10 and struct.calcsize(TX_FORMAT) == 23
SLAVE_NAME = "E/BOX"
DAC_FULL_SCALE = 32767
ADC_FULL_SCALE = 100000

# EtherCAT states (SOEM ec_state); ACK shares the ERROR bit
INIT, PREOP, SAFEOP, OP = 0x01, 0x02, 0x04, 0x08
STATE_ERROR = STATE_ACK = 0x10
STATE_NAMES = {INIT: "INIT", PREOP: "PRE-OP", SAFEOP: "SAFE-OP", OP: "OP"}

#: SOEM's EC_NOFRAME: what receive_processdata returns when no frame came back.
NOFRAME = -1

# PDO assignment: sync manager 2 (outputs) and 3 (inputs), and the PDOs they hold
SM2_ASSIGN, SM3_ASSIGN = 0x1C12, 0x1C13
RX_PDO, TX_PDO = 0x1600, 0x1A00
#: Bytes of the E/BOX's PDOs: the standard mapping and the stream mapping of ebox.c.
PDO_BYTES = {0x1600: 10, 0x1601: 1, 0x1A00: 23, 0x1A01: 201}

WATCHDOG = 0.1  # [s] the box's sync-manager watchdog
AL_SM_WATCHDOG = 0x001B  # AL status code: sync manager watchdog
AL_STATUS_TEXT = {AL_SM_WATCHDOG: "sync manager watchdog",
                  0x001D: "invalid output configuration", 0x001E: "invalid input configuration"}


class EtherCATError(RuntimeError):
    """The bus or the slave failed: lost frames, a wrong working counter, a slave
    that left OP or did not reach a state, a wrong PDO mapping. The message says
    what and when."""


@dataclasses.dataclass(frozen=True)
class Inputs:
    status: int
    counter: int
    din: int
    ain: tuple[int, int]
    tsain: int
    enc: tuple[int, int]


def dac_counts(volts, dac_range: float = 10.0) -> tuple[int, int]:
    """DAC volts to counts, clipped to +-32767 before packing (never wrapped)."""
    v = np.clip(np.nan_to_num(np.asarray(volts, dtype=float), nan=0.0), -dac_range, dac_range)
    c = np.clip(np.round(v / dac_range * DAC_FULL_SCALE), -DAC_FULL_SCALE, DAC_FULL_SCALE)
    return int(c[0]), int(c[1])


def pack_outputs(volts, dac_range: float = 10.0, control: int = 0, dout: int = 0) -> bytes:
    """The 10-byte RxPDO for the two DAC voltages."""
    a0, a1 = dac_counts(volts, dac_range)
    return struct.pack(RX_FORMAT, control & 0xFF, dout & 0xFF, a0, a1, 0, 0)


def unpack_outputs(data: bytes) -> tuple[int, int, tuple[int, int]]:
    control, dout, a0, a1, _, _ = struct.unpack(RX_FORMAT, bytes(data))
    return control, dout, (a0, a1)


def pack_inputs(i: Inputs) -> bytes:
    return struct.pack(TX_FORMAT, i.status, i.counter, i.din, i.ain[0], i.ain[1], i.tsain,
                       i.enc[0], i.enc[1])


def unpack_inputs(data: bytes) -> Inputs:
    """The 23-byte TxPDO."""
    if len(data) != 23:
        raise EtherCATError(f"the E/BOX sent {len(data)} input bytes, expected 23")
    s, c, d, a0, a1, ts, e0, e1 = struct.unpack(TX_FORMAT, bytes(data))
    return Inputs(s, c, d, (a0, a1), ts, (e0, e1))


def adc_volts(counts, adc_range: float = 10.0) -> np.ndarray:
    """ADC counts to volts: +-100000 counts is +-10 V."""
    return np.asarray(counts, dtype=float) / ADC_FULL_SCALE * adc_range


class EncoderUnwrapper:
    """int32 encoder counts to a continuous count, across the 32-bit wrap."""

    def __init__(self):
        self.last = None
        self.total = 0

    def __call__(self, raw: int) -> int:
        if self.last is None:
            self.total = int(raw)
        else:
            delta = ((int(raw) - self.last + 2**31) % 2**32) - 2**31
            self.total += delta
        self.last = int(raw)
        return self.total


def state_text(state: int, al_status: int = 0) -> str:
    """An EtherCAT state as text: ``SAFE-OP+ERROR (AL status 0x001B: sync manager
    watchdog)``."""
    name = STATE_NAMES.get(state & 0x0F, f"state {state & 0x0F:#x}")
    if not state & STATE_ERROR:
        return name
    what = AL_STATUS_TEXT.get(al_status)
    return f"{name}+ERROR (AL status 0x{al_status:04X}{': ' + what if what else ''})"


def _wait(seconds: float) -> None:
    """Block for `seconds` (a receive that times out)."""
    end = time.perf_counter() + seconds
    if seconds > 0.002:
        time.sleep(seconds - 0.001)
    while time.perf_counter() < end:
        pass


# ----------------------------------------------------------------- the emulator
#
# The emulator answers what pysoem.Master answers, with the same meanings:
# - config_init() returns the number of slaves and leaves them requested to PRE-OP
#   (SOEM ecx_config_init);
# - expected_wkc is 2 * outputsWKC + inputsWKC of group 0, filled in by
#   config_map(); 0 before it (pysoem CdefMaster._get_expected_wkc);
# - config_map() returns the IO map size [bytes] and writes SAFE-OP to the slaves'
#   AL control (SOEM ecx_config_map_group without manual state change);
# - master.state + write_state() request a state for all slaves, slave.state +
#   slave.write_state() for one; state_check(state, timeout) waits up to `timeout`
#   microseconds and returns the state reached without the error bit, kept with it
#   in master.state (SOEM ecx_statecheck on slave 0); read_state() returns the
#   lowest state and refreshes each slave's state and al_status (SOEM ecx_readstate);
# - receive_processdata(timeout) waits up to `timeout` microseconds and returns the
#   working counter, EC_NOFRAME = -1 when the frame is lost (SOEM
#   ecx_receive_processdata): here 3 in OP, 0 below SAFE-OP, and 1 in SAFE-OP (the
#   inputs only; a real slave may count its outputs too, so the backend asks only
#   for a positive count there);
# - slave.output = b copies len(b) bytes into the IO map whatever the mapping
#   (pysoem _set_output is a memcpy); slave.input is as long as the mapped inputs;
# - slave.sdo_write(index, subindex, data) raises when the slave aborts; the PDO
#   assignment is writable in PRE-OP only (SOEM ebox.c: "this can only be done in
#   pre-OP state").
# And what the box does: its sync-manager watchdog drops it to SAFE-OP+ERROR (AL
# status 0x001B, outputs to 0 V) when no good exchange came for ~100 ms of
# wall-clock time; it refuses OP unless process data reached it in SAFE-OP; each
# state change takes a little while.


class EmulatedSdoError(EtherCATError):
    """An SDO transfer the emulated box aborted (pysoem raises SdoError)."""

    def __init__(self, index, subindex, abort_code, desc):
        super().__init__(f"SDO 0x{index:04X}:{subindex} aborted: {desc} "
                         f"(abort code 0x{abort_code:08X})")
        self.abort_code, self.desc = abort_code, desc


class _EmulatedSlave:
    """The E/BOX as pysoem's CdefSlave shows it."""

    def __init__(self, bus: "EmulatedMaster"):
        self._bus = bus
        self.name = SLAVE_NAME
        self.state = 0  # what read_state() last found, or a state to request
        self.al_status = 0  # refreshed by read_state()
        self.counter = 0
        self.sdo = {(0x1009, 0): b"1.0", (0x100A, 0): b"2.1"}

    def sdo_read(self, index, subindex=0, size=0, ca=False):
        self._bus._check_open()
        try:
            return self.sdo[(index, subindex)]
        except KeyError:
            raise EmulatedSdoError(index, subindex, 0x06020000,
                                   "the object does not exist in the object directory") from None

    def sdo_write(self, index, subindex, data, ca=False):
        bus = self._bus
        bus._check_open()
        bus._poll()
        if bus._al & 0x0F != PREOP:
            raise EmulatedSdoError(index, subindex, 0x08000022,
                                   "data cannot be transferred because of the present device "
                                   "state")
        value = struct.unpack("<H", bytes(data))[0] if len(data) == 2 else None
        if (index, subindex) not in ((SM2_ASSIGN, 1), (SM3_ASSIGN, 1)) or value not in PDO_BYTES:
            raise EmulatedSdoError(index, subindex, 0x06090030, "value range of parameter "
                                   "exceeded")
        bus.assign[index] = value

    @property
    def output(self) -> bytes:
        return bytes(self._bus._iomap[: self._bus._obytes])

    @output.setter
    def output(self, value: bytes):
        self._bus._iomap[: len(value)] = value  # a memcpy of len(value) bytes, like pysoem's

    @property
    def input(self) -> bytes:
        b = self._bus
        return bytes(b._iomap[b._obytes: b._obytes + b._ibytes])

    def write_state(self):
        self._bus._check_open()
        self._bus._request(self.state)
        return 1


class EmulatedMaster:
    """A master with pysoem's semantics and one emulated E/BOX on the bus, backed by
    the virtual rig.

    Parameters
    ----------
    rig : VirtualRig
        What the box measures; advanced one sample per frame in SAFE-OP (outputs at
        0 V) and OP, so idle frames between runs advance it too.
    params : RigParams
    drop, bad_wkc, counter_skip : iterable of int
        Faults, by frame number from the frame after :meth:`arm` (the first frame
        when given here): lost frames (``receive_processdata`` waits its timeout and
        returns -1), a working counter one short, the box's counter jumping by two.
    watchdog : float
        The box's sync-manager watchdog [s] of wall-clock time since the last good
        exchange in OP.
    transition : float
        How long a state change takes [s].
    assign : (int, int)
        The PDOs the box holds in 0x1C12 and 0x1C13 before anyone assigns them.

    The master is open when made (as :func:`open_master` returns it) and stays
    open until :meth:`close`.
    """

    RIG_SAMPLES = 1 << 22  # the rig is restarted (at rest) after this many frames

    def __init__(self, rig, params, *, drop=(), bad_wkc=(), counter_skip=(),
                 watchdog: float = WATCHDOG, transition: float = 0.002,
                 assign=(RX_PDO, TX_PDO), enc_offset=(2**31 - 1000, -(2**31) + 500)):
        self.rig = rig
        self.params = params
        self.watchdog = float(watchdog)
        self.transition = float(transition)
        self.state = 0
        self.slaves = None
        self.opened = "emulated"  # open, as what open_master() returns; None once closed
        self.frames = 0  # frames sent
        self.assign = {SM2_ASSIGN: assign[0], SM3_ASSIGN: assign[1]}
        self._enc_offset = enc_offset
        self._al, self._pending, self._since, self._al_status = INIT, None, 0.0, 0
        self._last_good = self._last_pd = -np.inf
        self._obytes = self._ibytes = 0
        self._wkc = (0, 0)
        self._iomap = bytearray(4096)  # pysoem's IO map is 4096 bytes
        self._rig_k = None
        self.arm(drop=drop, bad_wkc=bad_wkc, counter_skip=counter_skip)

    def arm(self, *, drop=(), bad_wkc=(), counter_skip=()) -> None:
        """Faults by frame number, counted from the next frame (1)."""
        self._armed_at = self.frames
        self.drop, self.bad_wkc, self.counter_skip = set(drop), set(bad_wkc), set(counter_skip)

    # -- the box's state machine, on wall-clock time ----------------------------------
    def _request(self, state):
        # a pending request, not a target state: SAFE-OP + ACK (0x14) has the value
        # of SAFE-OP + ERROR
        self._pending, self._since = int(state), time.monotonic()

    def _poll(self):
        now = time.monotonic()
        if self._al == OP and now - self._last_good > self.watchdog:
            self._error(AL_SM_WATCHDOG)
        if self._pending is None or now - self._since < self.transition:
            return
        t, self._pending = self._pending, None
        if t & STATE_ACK:
            self._al, self._al_status = self._al & 0x0F, 0  # error acknowledged
            t &= 0x0F
        if t == self._al or (self._al & STATE_ERROR and t != INIT):
            return  # there already, or an error to acknowledge first
        if t == OP:
            if self._al != SAFEOP or now - self._last_pd > self.watchdog:
                self._error(AL_SM_WATCHDOG)  # no process data: the sync manager refuses
            else:
                self._al, self._last_good = OP, now
        else:
            self._al, self._al_status = t, 0

    def _error(self, code):
        self._al = (SAFEOP if self._al & 0x0F == OP else self._al & 0x0F) | STATE_ERROR
        self._al_status = code
        self._iomap[: self._obytes] = bytes(self._obytes)  # the box sets its outputs to 0 V

    def _check_open(self):
        if self.opened is None:
            raise EtherCATError("the emulated master is not open (open() it, or it was closed)")

    # -- pysoem.Master ----------------------------------------------------------------
    def open(self, ifname):
        self.opened = ifname

    def config_init(self, usetable=False):
        self._check_open()
        self.slaves = [_EmulatedSlave(self)]
        self._request(PREOP)
        return len(self.slaves)

    def config_map(self):
        self._check_open()
        self._obytes = PDO_BYTES[self.assign[SM2_ASSIGN]]
        self._ibytes = PDO_BYTES[self.assign[SM3_ASSIGN]]
        self._wkc = (1, 1)  # one output FMMU, one input FMMU
        self._request(SAFEOP)
        return self._obytes + self._ibytes

    @property
    def expected_wkc(self) -> int:
        return 2 * self._wkc[0] + self._wkc[1]

    def write_state(self):
        self._check_open()
        self._request(self.state)
        return 1

    def read_state(self):
        self._check_open()
        self._poll()
        for s in self.slaves or ():
            s.state, s.al_status = self._al, self._al_status
        self.state = self._al & 0x0F
        return self._al & 0x0F

    def state_check(self, expected, timeout=50000):
        self._check_open()
        end = time.monotonic() + timeout * 1e-6
        while True:
            self._poll()
            if self._al & 0x0F == expected or time.monotonic() >= end:
                break
            time.sleep(min(0.0005, max(0.0, end - time.monotonic())))
        self.state = self._al
        return self._al & 0x0F

    def send_processdata(self):
        self._check_open()
        self.frames += 1
        return 1 if self._obytes + self._ibytes else 0

    def receive_processdata(self, timeout=2000):
        self._check_open()
        self._poll()
        k = self.frames - self._armed_at
        if k in self.drop:
            _wait(timeout * 1e-6)
            return NOFRAME
        state = self._al & 0x0F
        if state not in (SAFEOP, OP) or self._ibytes != 23:
            return 0
        slave = self.slaves[0]
        if state == OP:
            _, _, counts = unpack_outputs(slave.output)
            dac = np.array(counts, dtype=float) / DAC_FULL_SCALE * self.params.ebox.dac_range
        else:
            dac = np.zeros(2)  # SAFE-OP: the box keeps its outputs at 0 V
        y = self._sample(dac)
        cpr = self.params.rig.encoder_counts
        enc = [int((int(np.round(y[j] / (2 * np.pi) * cpr)) + self._enc_offset[j] + 2**31)
                   % 2**32 - 2**31) for j in range(2)]
        adc_range = self.params.ebox.adc_range
        ain = [int(np.round(y[2 + j] / adc_range * ADC_FULL_SCALE)) for j in range(2)]
        slave.counter = (slave.counter + (2 if k in self.counter_skip else 1)) & 0xFF
        self._iomap[self._obytes: self._obytes + 23] = pack_inputs(
            Inputs(0, slave.counter, 0, tuple(ain), self.frames & 0xFFFFFFFF, tuple(enc)))
        now = time.monotonic()
        self._last_pd = now
        if state == SAFEOP:
            return self._wkc[1]
        self._last_good = now
        return self.expected_wkc - 1 if k in self.bad_wkc else self.expected_wkc

    def _sample(self, dac):
        if self._rig_k is None or self._rig_k >= self.RIG_SAMPLES - 1:
            self._rig_k = 0
            return self.rig.start(self.RIG_SAMPLES)
        self._rig_k += 1
        return self.rig.exchange(dac)[2]

    def close(self):
        self.opened = None


class _PysoemMaster:
    """pysoem.Master, the calls the backend makes, passed through with pysoem's
    meanings (see the emulator's notes above)."""

    def __init__(self, pysoem, ifname):
        self._p = pysoem
        self._m = pysoem.Master()
        self._m.open(ifname)
        self.ifname = ifname

    @property
    def slaves(self):
        return self._m.slaves

    @property
    def state(self):
        return self._m.state

    @state.setter
    def state(self, value):
        self._m.state = value

    @property
    def expected_wkc(self) -> int:
        return self._m.expected_wkc  # 0 until config_map()

    def config_init(self):
        return self._m.config_init()

    def config_map(self):
        return self._m.config_map()

    def write_state(self):
        return self._m.write_state()

    def read_state(self):
        return self._m.read_state()

    def state_check(self, expected, timeout_us):
        return self._m.state_check(expected, timeout_us)

    def send_processdata(self):
        return self._m.send_processdata()

    def receive_processdata(self, timeout_us):
        return self._m.receive_processdata(timeout_us)

    def close(self):
        self._m.close()


def open_master(ifname: str):
    """A pysoem Master on network interface `ifname` (needs root or CAP_NET_RAW)."""
    try:
        import pysoem
    except ImportError:
        raise EtherCATError("pysoem is not installed: pip install '.[ebox]' (or pip install "
                            "pysoem); a real E/BOX also needs root or CAP_NET_RAW") from None
    try:
        return _PysoemMaster(pysoem, ifname)
    except Exception as exc:  # pysoem raises ConnectionError and others
        raise EtherCATError(f"cannot open {ifname!r} for EtherCAT: {exc} (root or CAP_NET_RAW "
                            f"needed)") from None


def _sdo_reason(exc: Exception) -> str:
    desc, code = getattr(exc, "desc", None), getattr(exc, "abort_code", None)
    if desc is not None and code is not None:
        return f"{desc} (abort code 0x{code:08X})"
    return f"{type(exc).__name__}: {exc}"


# ------------------------------------------------------------------ the backend


class _KeepAlive(threading.Thread):
    """Exchanges process data every `period` seconds while no run owns the bus."""

    def __init__(self, backend: "EtherCATBackend", period: float):
        super().__init__(name="ebox-keepalive", daemon=True)
        self._backend = backend
        self.period = period
        self._cv = threading.Condition()
        self._owned = False
        self._stopping = False

    def run(self):
        with self._cv:
            while not self._stopping:
                if self._owned:
                    self._cv.wait()
                    continue
                try:
                    self._backend._idle_frame()
                except Exception:  # noqa: BLE001 - booked; start() checks the box's state
                    self._backend.idle_stats["errors"] += 1
                self._cv.wait(self.period)

    def pause(self) -> None:
        """Take the bus: returns once no keep-alive frame is under way."""
        with self._cv:
            self._owned = True

    def resume(self) -> None:
        """Give the bus back to the keep-alive."""
        with self._cv:
            self._owned = False
            self._cv.notify_all()

    def stop(self) -> None:
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        if self.is_alive() and threading.current_thread() is not self:
            self.join()


class EtherCATBackend:
    """The E-box backend over an EtherCAT master (pysoem's, or the emulator).

    Use it as a context manager (``with EtherCATBackend(...) as b:``), or call
    :meth:`connect` and :meth:`close`.

    Parameters
    ----------
    master : _PysoemMaster or EmulatedMaster
        From :func:`open_master`, or the emulator.
    params : RigParams
    max_consecutive_losses : int
        More consecutive failed cycles than this stop the run.
    recover : bool
        When the slave leaves OP: try to acknowledge and bring it back (True),
        or stop with the reason (False, the default).
    receive_timeout : float, optional
        How long a cycle waits for its frame [s]; default 0.6 of the sample
        period (293 us at 2048 Hz). A frame not back by then is booked as lost,
        never retried within the cycle.
    state_timeout : float
        How long to wait for each state change [s].
    keepalive_period : float
        Interval [s] of the keep-alive frames while no run owns the bus.
    """

    def __init__(self, master, params, *, max_consecutive_losses: int = 10,
                 recover: bool = False, receive_timeout: float | None = None,
                 state_timeout: float = 2.0, keepalive_period: float = 0.005):
        self.master = master
        self.params = params
        self.sample_rate = float(params.ebox.sample_rate)
        # a real bus runs paced, always; the emulator may run as fast as it can
        self.needs_realtime = not isinstance(master, EmulatedMaster)
        self.max_consecutive_losses = max_consecutive_losses
        self.recover = recover
        rx = 0.6 / self.sample_rate if receive_timeout is None else float(receive_timeout)
        self._rx_us = max(1, int(round(rx * 1e6)))  # pysoem takes microseconds
        self.state_timeout = float(state_timeout)
        self.keepalive_period = float(keepalive_period)
        self.stats = {"lost_frames": 0, "wkc_errors": 0, "counter_gaps": 0, "recoveries": 0}
        self.idle_stats = {"frames": 0, "lost_frames": 0, "wkc_errors": 0, "errors": 0}
        self.keepalive = None
        self.slave = None
        self.slaves_info = None
        self._expected_wkc = None  # known after config_map()
        self._mapped = False
        self._image_ok = False  # the mapped sizes are the E/BOX's 10 and 23 bytes
        self._running = False  # a run owns the bus (start() to safe_stop())
        self._closed = False
        self._unwrap = [EncoderUnwrapper(), EncoderUnwrapper()]
        self._enc0 = None
        self._last_counter = None
        self._last_y = np.full(4, np.nan)
        self._consecutive = 0

    # -- bring up and leave --------------------------------------------------------
    def __enter__(self) -> "EtherCATBackend":
        if self.slaves_info is None:
            self.connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._close(quiet=exc_type is not None)

    def connect(self) -> list[dict]:
        """Bring the E/BOX to OP; returns the slaves' names and versions.

        On any failure the box is stepped down and the master closed before the
        error is raised.
        """
        if self.slaves_info is not None:
            return self.slaves_info
        if self._closed:
            raise EtherCATError("this E/BOX backend was closed; open a new master")
        try:
            self.slaves_info = self._bring_up()
        except BaseException:
            self._close(quiet=True)
            raise
        return self.slaves_info

    def _bring_up(self) -> list[dict]:
        m = self.master
        n = m.config_init()
        if n is None or n <= 0:
            raise EtherCATError("no EtherCAT slaves answered on the interface (is the E/BOX "
                                "powered and cabled to it?)")
        found = [s for s in m.slaves if s.name == SLAVE_NAME]
        if not found:
            names = ", ".join(s.name for s in m.slaves)
            raise EtherCATError(f"no slave named {SLAVE_NAME!r} on the bus (found: {names})")
        self.slave = found[0]
        self._wait_state(PREOP, "after enumeration")
        info = [{"name": s.name, "hardware": self._sdo(s, 0x1009),
                 "software": self._sdo(s, 0x100A)} for s in m.slaves]
        for index, pdo in ((SM2_ASSIGN, RX_PDO), (SM3_ASSIGN, TX_PDO)):
            # as SOEM's ebox.c does: subindex 1 of the assignment, in PRE-OP
            try:
                self.slave.sdo_write(index, 1, struct.pack("<H", pdo))
            except Exception as exc:  # pysoem raises SdoError, MailboxError, WkcError
                raise EtherCATError(f"cannot assign PDO 0x{pdo:04X} to 0x{index:04X}:01 of the "
                                    f"E/BOX in PRE-OP: {_sdo_reason(exc)}") from None
        m.config_map()
        self._mapped = True
        wkc = int(m.expected_wkc)
        out_n, in_n = len(self.slave.output), len(self.slave.input)
        self._image_ok = (out_n, in_n) == (PDO_BYTES[RX_PDO], PDO_BYTES[TX_PDO])
        if not self._image_ok:
            raise EtherCATError(
                f"the E/BOX maps {out_n} output bytes and {in_n} input bytes, expected 10 "
                f"(RxPDO 0x1600) and 23 (TxPDO 0x1A00); not running on another mapping, the "
                f"process image would be overrun")
        if wkc <= 0:
            raise EtherCATError(f"the expected working counter after mapping is {wkc}: no "
                                f"process data is mapped")
        self._expected_wkc = wkc
        self._wait_state(SAFEOP, "after mapping")
        self.slave.output = pack_outputs([0.0, 0.0], self.params.ebox.dac_range)
        self._go_op()
        self.keepalive = _KeepAlive(self, self.keepalive_period)
        self.keepalive.start()
        return info

    def _wait_state(self, state: int, when: str) -> None:
        reached = self.master.state_check(state, int(self.state_timeout * 1e6))
        if reached != state:
            raise EtherCATError(f"the E/BOX did not reach {STATE_NAMES[state]} {when} within "
                                f"{self.state_timeout:g} s: it is in {self._describe()}")

    def _wait_acknowledged(self) -> None:
        """Wait until the box is in SAFE-OP without the error bit. state_check masks
        the error bit (SOEM ecx_statecheck), so read_state() it is; asking for OP
        before would overwrite the acknowledgement in the AL control register."""
        deadline = time.monotonic() + self.state_timeout
        while True:
            state = self.master.read_state()
            if state == SAFEOP and not self.slave.state & STATE_ERROR:
                return
            if time.monotonic() > deadline:
                raise EtherCATError(f"the E/BOX did not acknowledge its error within "
                                    f"{self.state_timeout:g} s: it is in {self._describe()}")
            time.sleep(0.001)

    def _go_op(self) -> None:
        """SAFE-OP to OP: process data first, then ask for OP and keep the frames
        coming until the box is there."""
        m = self.master
        deadline = time.monotonic() + self.state_timeout
        requested = False
        while True:
            m.send_processdata()
            wkc = m.receive_processdata(self._rx_us)
            if not requested and wkc > 0:  # the box has seen process data
                m.state = OP
                m.write_state()
                requested = True
            if requested:
                reached = m.state_check(OP, 10_000)  # 10 ms, well inside the watchdog
                if reached == OP:
                    return
                if m.state & STATE_ERROR:
                    break
            if time.monotonic() > deadline:
                break
        what = "process data never came back" if not requested else self._describe()
        raise EtherCATError(f"the E/BOX did not reach OP within {self.state_timeout:g} s: {what}")

    def _describe(self) -> str:
        """The E/BOX's state and AL status, read from the bus."""
        try:
            self.master.read_state()
            return state_text(int(self.slave.state), int(getattr(self.slave, "al_status", 0)))
        except Exception as exc:  # noqa: BLE001 - a description, not a failure of its own
            return f"unknown state ({type(exc).__name__}: {exc})"

    @staticmethod
    def _sdo(slave, index):
        try:
            return bytes(slave.sdo_read(index, 0)).decode(errors="replace").strip("\x00")
        except Exception:
            return "?"

    def close(self) -> None:
        """Outputs to 0 V, the box down to SAFE-OP and INIT, the master closed.

        Raises EtherCATError when the box did not reach INIT (the master is closed
        all the same). Closing twice does nothing.
        """
        self._close(quiet=False)

    def _close(self, quiet: bool) -> None:
        if self._closed:
            return
        self._closed = True
        m = self.master
        failure = None
        try:
            if self.keepalive is not None:
                self.keepalive.stop()
            if self._image_ok:  # never write 10 bytes into another mapping
                self.slave.output = pack_outputs([0.0, 0.0], self.params.ebox.dac_range)
                m.send_processdata()
                m.receive_processdata(self._rx_us)
            if m.slaves:
                for state in (SAFEOP, INIT) if self._mapped else (INIT,):
                    m.state = state
                    m.write_state()
                    reached = m.state_check(state, int(self.state_timeout * 1e6))
                if reached != INIT:
                    failure = (f"the E/BOX did not reach INIT on closing: it is in "
                               f"{self._describe()}")
        except Exception as exc:  # noqa: BLE001 - still close the master
            failure = f"stepping the E/BOX down failed: {type(exc).__name__}: {exc}"
        finally:
            try:
                m.close()
            except Exception as exc:  # noqa: BLE001
                failure = failure or f"closing the EtherCAT master failed: {exc}"
        if failure and not quiet:
            raise EtherCATError(failure)

    # -- the E-box backend interface -----------------------------------------------
    def start(self, n_max: int) -> np.ndarray:
        """Take the bus from the keep-alive, check the box is in OP; the first
        measurement."""
        if self.slaves_info is None or self._closed:
            raise EtherCATError("the E/BOX is not connected (connect() it first)")
        self.keepalive.pause()
        self._running = True
        try:
            self.stats = dict.fromkeys(self.stats, 0)  # per run
            self._consecutive = 0
            self._unwrap = [EncoderUnwrapper(), EncoderUnwrapper()]
            self._enc0 = None
            self._last_counter = None
            self._last_y = np.full(4, np.nan)  # what a lost first cycle reports
            if self.master.read_state() != OP:
                self._left_op("before the run")
            self.slave.output = pack_outputs([0.0, 0.0], self.params.ebox.dac_range)
            return self._cycle()
        except BaseException:
            self._running = False
            self.keepalive.resume()
            raise

    def exchange(self, u):
        if not self._running:
            raise EtherCATError("exchange() outside a run: start() takes the bus from the "
                                "keep-alive first")
        dac = np.clip(np.asarray(u, dtype=float), -self.params.ebox.dac_range,
                      self.params.ebox.dac_range)
        limit = self.params.rig.current_limit / self.params.actuators.ampl
        dac = np.clip(dac, -limit, limit)  # the amplifier's current limit, enforced here too
        counts = dac_counts(dac, self.params.ebox.dac_range)
        self.slave.output = pack_outputs(dac, self.params.ebox.dac_range)
        y = self._cycle()
        written = np.array(counts, dtype=float) / DAC_FULL_SCALE * self.params.ebox.dac_range
        return written, np.full(2, np.nan), y

    def safe_stop(self) -> None:
        """Outputs to 0 V now; the bus goes back to the keep-alive."""
        try:
            self.slave.output = pack_outputs([0.0, 0.0], self.params.ebox.dac_range)
            self.master.send_processdata()
            self.master.receive_processdata(self._rx_us)
        except Exception:  # noqa: BLE001 - the keep-alive sends the zeros again
            pass
        finally:
            self._running = False
            if self.keepalive is not None:
                self.keepalive.resume()

    # -- one cycle -----------------------------------------------------------------
    def _cycle(self) -> np.ndarray:
        """One frame: outputs out, inputs in. A frame lost or with a wrong working
        counter is booked and the inputs keep their last value; no retry."""
        self.master.send_processdata()
        wkc = self.master.receive_processdata(self._rx_us)
        if wkc != self._expected_wkc:
            if wkc <= 0:  # SOEM's EC_NOFRAME (-1), or no slave took the frame (0)
                self.stats["lost_frames"] += 1
            else:
                self.stats["wkc_errors"] += 1
            self._consecutive += 1
            if wkc >= 0:  # a frame came back short: has the box left OP?
                self._check_state()
            if self._consecutive > self.max_consecutive_losses:
                raise EtherCATError(f"{self._consecutive} cycles in a row without a good exchange "
                                    f"(lost frames {self.stats['lost_frames']}, working-counter "
                                    f"errors {self.stats['wkc_errors']}); the E/BOX is in "
                                    f"{self._describe()}")
            return self._last_y
        self._consecutive = 0
        inputs = unpack_inputs(self.slave.input)
        if self._last_counter is not None and (inputs.counter - self._last_counter) & 0xFF != 1:
            self.stats["counter_gaps"] += 1
        self._last_counter = inputs.counter
        cpr = self.params.rig.encoder_counts
        counts = [u(c) for u, c in zip(self._unwrap, inputs.enc)]
        if self._enc0 is None:
            self._enc0 = counts
        theta = [(c - c0) * 2 * np.pi / cpr for c, c0 in zip(counts, self._enc0)]
        ain = adc_volts(inputs.ain, self.params.ebox.adc_range)
        self._last_y = np.array([theta[0], theta[1], ain[0], ain[1]])
        return self._last_y

    def _idle_frame(self) -> None:
        """One keep-alive frame (the outputs stay as they are: 0 V between runs)."""
        self.master.send_processdata()
        wkc = self.master.receive_processdata(self._rx_us)
        self.idle_stats["frames"] += 1
        if wkc <= 0:
            self.idle_stats["lost_frames"] += 1
        elif wkc != self._expected_wkc:
            self.idle_stats["wkc_errors"] += 1

    def _check_state(self):
        if self.master.read_state() == OP and not self.slave.state & STATE_ERROR:
            return
        self._left_op("during the run")

    def _left_op(self, when: str) -> None:
        text = state_text(int(self.slave.state), int(getattr(self.slave, "al_status", 0)))
        if not self.recover:
            raise EtherCATError(f"the E/BOX left OP {when}: it is in {text} (its watchdog trips "
                                f"after ~100 ms without process data); outputs set to 0 V")
        for s in self.master.slaves:  # acknowledge: SAFE-OP + ACK
            if s.state & STATE_ERROR:
                s.state = SAFEOP | STATE_ACK
                s.write_state()
        try:
            self._wait_acknowledged()
            self._go_op()
        except EtherCATError as exc:
            raise EtherCATError(f"recovery failed: the E/BOX was in {text}; {exc}") from None
        self.stats["recoveries"] += 1
        self._consecutive = 0
