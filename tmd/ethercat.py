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

The pysoem calls sit behind a small transport boundary (:class:`Master`):
:func:`open_master` wraps ``pysoem.Master`` (``pip install .[ebox]``), and
:class:`EmulatedMaster` is an E/BOX made of bytes, backed by the virtual rig,
that can drop frames, spoil the working counter or fall to SAFE-OP on its
watchdog. :class:`EtherCATBackend` is the E-box backend on either.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np

__all__ = [
    "RX_FORMAT", "TX_FORMAT", "Inputs", "pack_outputs", "unpack_inputs", "dac_counts",
    "adc_volts", "EncoderUnwrapper", "EtherCATError", "EmulatedMaster", "EtherCATBackend",
    "open_master", "SLAVE_NAME",
]

RX_FORMAT = "<BBhhHH"  # outputs to the box: 10 bytes
TX_FORMAT = "<BBBiiIii"  # inputs from the box: 23 bytes
assert struct.calcsize(RX_FORMAT) == 10 and struct.calcsize(TX_FORMAT) == 23
SLAVE_NAME = "E/BOX"
DAC_FULL_SCALE = 32767
ADC_FULL_SCALE = 100000

# EtherCAT states
INIT, PREOP, SAFEOP, OP = 0x01, 0x02, 0x04, 0x08
STATE_ERROR = 0x10
STATE_NAMES = {INIT: "INIT", PREOP: "PRE-OP", SAFEOP: "SAFE-OP", OP: "OP"}


class EtherCATError(RuntimeError):
    """The bus or the slave failed: lost frames, a wrong working counter, a slave
    that left OP. The message says what and when."""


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


# ----------------------------------------------------------------- the emulator


class _EmulatedSlave:
    """An E/BOX on bytes: its outputs drive the virtual rig, its inputs report it."""

    def __init__(self, adc_range, counts_per_rev, enc_offset):
        self.name = SLAVE_NAME
        self.state = INIT
        self.al_status = 0
        self.output = bytes(10)
        self.input = bytes(23)
        self.counter = 0
        self.adc_range = adc_range
        self.counts_per_rev = counts_per_rev
        self.enc_offset = enc_offset
        self.sdo = {(0x1009, 0): b"1.0", (0x100A, 0): b"2.1"}

    def sdo_read(self, index, subindex=0):
        try:
            return self.sdo[(index, subindex)]
        except KeyError:
            raise EtherCATError(f"SDO 0x{index:04X}:{subindex} not found") from None


class EmulatedMaster:
    """A pysoem-like master with one emulated E/BOX on the bus.

    Faults to inject: ``drop`` (set of cycle numbers whose frames are lost),
    ``bad_wkc`` (cycles with a wrong working counter), ``watchdog_cycles`` (the
    slave drops to SAFE-OP+ERROR after this many cycles without a good
    exchange, ~100 ms at 2048 Hz), ``counter_skip`` (cycles where the box's
    counter jumps).
    """

    expected_wkc = 3

    def __init__(self, rig, params, *, drop=(), bad_wkc=(), counter_skip=(),
                 watchdog_cycles=205, enc_offset=(2**31 - 1000, -(2**31) + 500)):
        self.rig = rig
        self.params = params
        self.slaves = []
        self.cycle = 0
        self.drop, self.bad_wkc, self.counter_skip = set(drop), set(bad_wkc), set(counter_skip)
        self.watchdog_cycles = watchdog_cycles
        self.missed = 0
        self._enc_offset = enc_offset
        self._started = False
        self.opened = None

    # the pysoem surface the backend uses
    def open(self, ifname):
        self.opened = ifname

    def config_init(self):
        e = self.params.ebox
        self.slaves = [_EmulatedSlave(e.adc_range, self.params.rig.encoder_counts,
                                      self._enc_offset)]
        return len(self.slaves)

    def config_map(self):
        for s in self.slaves:
            s.state = PREOP

    def write_state(self, state):
        for s in self.slaves:
            if s.state & STATE_ERROR and state == OP:
                continue  # an error must be acknowledged first
            s.state = state
            if state == OP:
                self.missed = 0

    def read_state(self):
        return min(s.state for s in self.slaves)

    def ack_error(self):
        for s in self.slaves:
            s.state = SAFEOP
            s.al_status = 0

    def send_processdata(self):
        self.cycle += 1

    def receive_processdata(self, timeout=2000):
        k = self.cycle
        slave = self.slaves[0]
        if slave.state != OP:
            return 0
        if k in self.drop:
            self.missed += 1
            self._watchdog(slave)
            return 0
        # the box applies its outputs and samples its inputs
        _, _, counts = unpack_outputs(slave.output)
        dac = np.array(counts, dtype=float) / DAC_FULL_SCALE * self.params.ebox.dac_range
        if not self._started:
            y = self.rig.start(1 << 24)
            self._started = True
        else:
            _, _, y = self.rig.exchange(dac)
        cpr = slave.counts_per_rev
        enc = [int((int(np.round(y[j] / (2 * np.pi) * cpr)) + slave.enc_offset[j] + 2**31)
                   % 2**32 - 2**31) for j in range(2)]
        ain = [int(np.round(y[2 + j] / slave.adc_range * ADC_FULL_SCALE)) for j in range(2)]
        slave.counter = (slave.counter + (2 if k in self.counter_skip else 1)) & 0xFF
        slave.input = pack_inputs(Inputs(0, slave.counter, 0, tuple(ain), k & 0xFFFFFFFF,
                                         tuple(enc)))
        self.missed = 0
        return self.expected_wkc - 1 if k in self.bad_wkc else self.expected_wkc

    def _watchdog(self, slave):
        if self.missed >= self.watchdog_cycles:
            slave.state = SAFEOP | STATE_ERROR
            slave.al_status = 0x001B  # sync manager watchdog
            slave.output = bytes(10)

    def close(self):
        self.opened = None


class _PysoemMaster:
    """pysoem.Master seen through the transport boundary the backend uses (the
    same calls the emulator answers)."""

    def __init__(self, pysoem, ifname):
        self._p = pysoem
        self._m = pysoem.Master()
        self._m.open(ifname)

    @property
    def slaves(self):
        return self._m.slaves

    @property
    def expected_wkc(self):
        return getattr(self._m, "expected_wkc", 3)

    def config_init(self):
        return self._m.config_init()

    def config_map(self):
        return self._m.config_map()

    def write_state(self, state):
        self._m.state = state
        self._m.write_state()
        self._m.state_check(state, 50_000)

    def read_state(self):
        return self._m.read_state()

    def ack_error(self):
        for s in self._m.slaves:
            if s.state & STATE_ERROR:
                s.state = SAFEOP + STATE_ERROR  # SAFE-OP + ACK
                s.write_state()

    def send_processdata(self):
        self._m.send_processdata()

    def receive_processdata(self, timeout=2000):
        return self._m.receive_processdata(timeout)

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


# ------------------------------------------------------------------ the backend


class EtherCATBackend:
    """The E-box backend over an EtherCAT master (pysoem's, or the emulator).

    Parameters
    ----------
    master : pysoem.Master or EmulatedMaster
    params : RigParams
    retries : int
        Attempts to exchange within one cycle after a lost frame or a wrong
        working counter.
    max_consecutive_losses : int
        More consecutive failed cycles than this stop the run.
    recover : bool
        When the slave leaves OP: try to acknowledge and bring it back (True),
        or stop with the reason (False, the default).
    """

    def __init__(self, master, params, *, retries: int = 2, max_consecutive_losses: int = 10,
                 recover: bool = False):
        self.master = master
        self.params = params
        self.sample_rate = float(params.ebox.sample_rate)
        # a real bus runs paced, always; the emulator may run as fast as it can
        self.needs_realtime = not isinstance(master, EmulatedMaster)
        self.retries = retries
        self.max_consecutive_losses = max_consecutive_losses
        self.recover = recover
        self.stats = {"lost_frames": 0, "wkc_errors": 0, "counter_gaps": 0, "recoveries": 0,
                      "retries": 0}
        self._unwrap = [EncoderUnwrapper(), EncoderUnwrapper()]
        self._enc0 = None
        self._last_counter = None
        self._consecutive = 0
        self._expected_wkc = getattr(master, "expected_wkc", 3)

    # -- bring up ------------------------------------------------------------------
    def connect(self) -> list[dict]:
        n = self.master.config_init()
        if n <= 0:
            raise EtherCATError("no EtherCAT slaves found on the interface")
        found = [s for s in self.master.slaves if s.name == SLAVE_NAME]
        if not found:
            names = ", ".join(s.name for s in self.master.slaves)
            raise EtherCATError(f"no slave named {SLAVE_NAME!r} on the bus (found: {names})")
        self.slave = found[0]
        self.master.config_map()
        self.master.write_state(SAFEOP)
        self.master.write_state(OP)
        if self.master.read_state() != OP:
            raise EtherCATError(f"the E/BOX did not reach OP (state {self.master.read_state():#x})")
        return [{"name": s.name,
                 "hardware": self._sdo(s, 0x1009), "software": self._sdo(s, 0x100A)}
                for s in self.master.slaves]

    @staticmethod
    def _sdo(slave, index):
        try:
            return bytes(slave.sdo_read(index, 0)).decode(errors="replace").strip("\x00")
        except Exception:
            return "?"

    # -- the E-box backend interface -----------------------------------------------
    def start(self, n_max: int) -> np.ndarray:
        self.stats = dict.fromkeys(self.stats, 0)  # per run
        self._consecutive = 0
        self._unwrap = [EncoderUnwrapper(), EncoderUnwrapper()]
        self._enc0 = None
        self._last_counter = None
        self._last_y = np.full(4, np.nan)  # what a lost first cycle reports
        self.slave.output = pack_outputs([0.0, 0.0], self.params.ebox.dac_range)
        return self._cycle()

    def exchange(self, u):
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
        self.slave.output = pack_outputs([0.0, 0.0], self.params.ebox.dac_range)
        try:
            self.master.send_processdata()
            self.master.receive_processdata(2000)
        except Exception:
            pass

    # -- one cycle -----------------------------------------------------------------
    def _cycle(self) -> np.ndarray:
        for attempt in range(self.retries + 1):
            self.master.send_processdata()
            wkc = self.master.receive_processdata(2000)
            if wkc == self._expected_wkc:
                break
            if wkc == 0:
                self.stats["lost_frames"] += 1
            else:
                self.stats["wkc_errors"] += 1
            if attempt < self.retries:
                self.stats["retries"] += 1
        else:
            self._consecutive += 1
            self._check_state()
            if self._consecutive > self.max_consecutive_losses:
                raise EtherCATError(f"{self._consecutive} cycles in a row without a good exchange "
                                    f"(lost frames {self.stats['lost_frames']}, working-counter "
                                    f"errors {self.stats['wkc_errors']})")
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

    def _check_state(self):
        state = self.master.read_state()
        if state == OP:
            return
        name = STATE_NAMES.get(state & 0x0F, hex(state))
        err = "+ERROR" if state & STATE_ERROR else ""
        if not self.recover:
            raise EtherCATError(f"the E/BOX left OP: it is in {name}{err} (its watchdog trips "
                                f"after ~100 ms without process data); outputs set to 0 V")
        self.master.ack_error()
        self.master.write_state(OP)
        if self.master.read_state() != OP:
            raise EtherCATError(f"recovery failed: the E/BOX stays in {name}{err}")
        self.stats["recoveries"] += 1
        self._consecutive = 0
