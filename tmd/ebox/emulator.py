"""The emulated E/BOX: a master with pysoem's semantics over one E/BOX made of
bytes, backed by the virtual rig, with fault injection (for fast unit tests; the
software E/BOX of :mod:`tmd.ebox.softbox` puts real SOEM in the loop)."""

from __future__ import annotations

import struct
import time

import numpy as np

from .protocol import (AL_SM_WATCHDOG, INIT, NOFRAME, OP, PDO_BYTES, PREOP, RX_PDO, SAFEOP,
                       SLAVE_NAME, SM2_ASSIGN, SM3_ASSIGN, STATE_ACK, STATE_ERROR, TX_PDO,
                       WATCHDOG, EtherCATError)
from .slave import (PRODUCT, REVISION, VENDOR, Assignment, AssignmentAbort, BoxRig,
                    object_dictionary)

__all__ = ["EmulatedMaster", "EmulatedSdoError"]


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
        self.man, self.id, self.rev = VENDOR, PRODUCT, REVISION  # from the box's SII
        self.state = 0  # what read_state() last found, or a state to request
        self.al_status = 0  # refreshed by read_state()
        self.counter = 0

    def sdo_read(self, index, subindex=0, size=0, ca=False):
        bus = self._bus
        bus._check_open()
        od = object_dictionary(bus.assign, bus.settings)  # the software box's, too
        try:
            return od[(index, subindex)]
        except KeyError:
            if any(k[0] == index for k in od):
                raise EmulatedSdoError(index, subindex, 0x06090011,
                                       "the subindex does not exist") from None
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
        if index not in (SM2_ASSIGN, SM3_ASSIGN):
            raise EmulatedSdoError(index, subindex, 0x06010002, "attempt to write a read only "
                                   "object")
        try:
            bus.assign.write(index, subindex, data)
        except AssignmentAbort as exc:
            raise EmulatedSdoError(index, subindex, exc.code, exc.text) from None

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
    watchdog : float, optional
        The box's sync-manager watchdog [s] of wall-clock time since the last good
        exchange in OP (default :data:`WATCHDOG`, 0.1 s).
    transition : float
        How long a state change takes [s].
    assign : (int, int)
        The PDOs the box holds in 0x1C12 and 0x1C13 before anyone assigns them.
    settings : (int, int, int)
        The box's 0x8001:01/02 (ADC summation filter: each ADC value is the sum of
        n samples) and 0x8001:03 (encoder mode, 0: counts).
    keep_wkc : bool
        In SAFE-OP (after a trip, say) answer with OP's working counter, the outputs
        not applied: what some ESCs do, so that only the AL state shows the trip.

    Notes
    -----
    The master is open when made (as :func:`open_master` returns it) and stays
    open until :meth:`close`.
    """

    needs_pacing = False  # in-process: it may run faster than real time
    RIG_SAMPLES = 1 << 22  # the rig is restarted (at rest) after this many frames

    def __init__(self, rig, params, *, drop=(), bad_wkc=(), counter_skip=(),
                 watchdog: float | None = None, transition: float = 0.002,
                 assign=(RX_PDO, TX_PDO), enc_offset=(2**31 - 1000, -(2**31) + 500),
                 settings=(1, 1, 0), keep_wkc: bool = False):
        self.rig = rig
        self.keep_wkc = bool(keep_wkc)  # SAFE-OP answers with OP's working counter
        self.settings = tuple(settings)  # 0x8001:01/02 (ADC sums), :03 (encoder mode)
        self.params = params
        self.watchdog = float(WATCHDOG if watchdog is None else watchdog)
        self.transition = float(transition)
        self.state = 0
        self.slaves = None
        self.opened = "emulated"  # open, as what open_master() returns; None once closed
        self.frames = 0  # frames sent
        self.assign = Assignment(*assign)
        self._al, self._pending, self._since, self._al_status = INIT, None, 0.0, 0
        self._last_good = self._last_pd = -np.inf
        self._obytes = self._ibytes = 0
        self._wkc = (0, 0)
        self._iomap = bytearray(4096)  # pysoem's IO map is 4096 bytes
        self._box_rig = BoxRig(rig, params, self.RIG_SAMPLES, self.settings, enc_offset)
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
        if t == self._al or self._al & STATE_ERROR:
            return  # there already, or an error to acknowledge first (any state, INIT too)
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
        self._obytes = PDO_BYTES.get(self.assign.pdo(SM2_ASSIGN), 0)
        self._ibytes = PDO_BYTES.get(self.assign.pdo(SM3_ASSIGN), 0)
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
        slave.counter = (slave.counter + (2 if k in self.counter_skip else 1)) & 0xFF
        self._iomap[self._obytes: self._obytes + 23] = self._box_rig.cycle(
            slave.output if state == OP else None, slave.counter, self.frames)
        now = time.monotonic()
        self._last_pd = now
        if state == SAFEOP:  # the outputs are not applied; a box may still count them
            return self.expected_wkc if self.keep_wkc else self._wkc[1]
        self._last_good = now
        return self.expected_wkc - 1 if k in self.bad_wkc else self.expected_wkc

    def close(self):
        self.opened = None

