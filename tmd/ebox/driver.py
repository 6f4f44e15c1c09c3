"""The E/BOX driver: :class:`EtherCATBackend` over a pysoem-shaped master, its
keep-alive, and :func:`open_master` for pysoem itself.

Bring-up (:meth:`EtherCATBackend.connect`): enumerate (PRE-OP), read the
versions, assign 0x1600 to 0x1C12 and 0x1A00 to 0x1C13 by SDO while in PRE-OP,
map, check the mapped sizes (10 bytes out, 23 in) and the expected working
counter, wait for SAFE-OP, exchange process data, then ask for OP and keep
exchanging until it is reached. Every state is waited for with a timeout. While
the box is in OP and no run owns the bus, a keep-alive thread keeps exchanging
(zero outputs), so the box's ~100 ms watchdog does not trip between runs.
:meth:`EtherCATBackend.close` (also the context manager's exit) steps the box
"""

from __future__ import annotations

import struct
import threading
import time

import numpy as np

from .image import (ADC_FULL_SCALE, DAC_FULL_SCALE, EncoderUnwrapper, adc_volts, dac_counts,
                    pack_outputs, unpack_inputs)
from .protocol import (INIT, OP, PDO_BYTES, PREOP, PRODUCT_CODES, RX_PDO, SAFEOP, SLAVE_NAME,
                       SM2_ASSIGN, SM3_ASSIGN, STATE_ACK, STATE_ERROR, STATE_NAMES, TX_PDO,
                       EtherCATError, state_text)

__all__ = ["EtherCATBackend", "open_master", "STATE_EVERY_S"]

#: The longest a run goes without reading the box's AL state [s]: a trip is caught
#: within it even when the box keeps its working counter whole in SAFE-OP.
STATE_EVERY_S = 0.010


class _PysoemMaster:
    """pysoem.Master, the calls the backend makes, passed through with pysoem's
    meanings (see the emulator's notes above)."""

    def __init__(self, pysoem, ifname):
        self._p = pysoem
        self._m = pysoem.Master()
        # SOEM busy-waits for a frame up to the receive timeout: without the GIL, so that
        # the caller's thread (waiting on the run, tuning) and the keep-alive go on
        self._m.always_release_gil = True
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
    """A pysoem Master on network interface `ifname` (needs root or CAP_NET_RAW).

    Parameters
    ----------
    ifname : str
        The network interface of the E/BOX.

    Returns
    -------
    object
        The master, opened (for :class:`EtherCATBackend`).

    Raises
    ------
    EtherCATError
        If pysoem is missing or the interface cannot be opened (with a hint why).
    """
    try:
        import pysoem
    except ImportError:
        raise EtherCATError("pysoem is not installed: a real E/BOX needs it (pip install "
                            "'tmd[ebox]', or make venv, which installs requirements.lock), and "
                            "root or CAP_NET_RAW") from None
    try:
        return _PysoemMaster(pysoem, ifname)
    except Exception as exc:  # pysoem raises ConnectionError and others
        raise EtherCATError(f"cannot open {ifname!r} for EtherCAT: {exc} ({_open_hint(ifname)})")\
            from None


def _open_hint(ifname: str) -> str:
    """Why an interface may not open: it is not there, it is down, or the process may
    not send raw frames."""
    import os
    import socket

    try:
        socket.if_nametoindex(ifname)
    except OSError:
        return "there is no network interface of that name here; ip link lists them"
    try:
        flags = int(open(f"/sys/class/net/{ifname}/flags").read(), 16)
    except (OSError, ValueError):
        flags = 1
    if not flags & 1:  # IFF_UP
        return f"the interface is down: ip link set {ifname} up"
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        return "as root: is another program holding it?"
    return "raw Ethernet needs root or CAP_NET_RAW: setcap cap_net_raw+ep on the Python binary"


def _product(slave) -> str:
    """A slave's product code from its SII (pysoem's slave.id), '0x01107001', or '?'."""
    code = getattr(slave, "id", None)
    return f"0x{int(code):08X}" if isinstance(code, int) else "?"


def _config_map_reason(exc: Exception) -> str:
    """pysoem's ConfigMapError carries SOEM's error list (SdoError, MailboxError,
    PacketError, none with a message of its own); one line of it."""
    errors = getattr(exc, "error_list", None)
    return "; ".join(_error_text(e) for e in errors) if errors else _error_text(exc)


def _error_text(e: Exception) -> str:
    index, sub = getattr(e, "index", None), getattr(e, "subindex", None)
    desc, code = getattr(e, "desc", None), getattr(e, "abort_code", None)
    if index is not None and code is not None:
        return f"SDO 0x{index:04X}:{sub:02X} aborted: {desc} (abort code 0x{code:08X})"
    code = getattr(e, "error_code", None)
    if code is not None:
        try:
            desc = getattr(e, "desc", None)
        except Exception:  # noqa: BLE001 - pysoem's PacketError.desc is a dict lookup
            desc = None
        return f"{type(e).__name__} {code}" + (f": {desc}" if desc else "")
    return f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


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


#: Enumerations tried before the bus counts as empty, and the pause between two [s]:
#: about 2 s of tries, for a busy host (at load 16 the suite's three tries in a row all
#: missed the software box's answer); an empty bus says so after them.
ENUMERATION_ATTEMPTS = 10
ENUMERATION_PAUSE = 0.2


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

    #: The loop may not wait between samples (for a tuner, say): the box's watchdog
    #: trips after ~100 ms without frames, and the keep-alive is paused during a run.
    can_wait = False
    #: A run that ends whole ramps the outputs to 0 V over RAMP_SECONDS, as a stopped
    #: one does (a step from 1.59 V to 0 was seen at the end of a run).
    ramp_at_end = True

    def __init__(self, master, params, *, max_consecutive_losses: int = 10,
                 recover: bool = False, receive_timeout: float | None = None,
                 state_timeout: float = 2.0, keepalive_period: float = 0.005):
        self.master = master
        self.params = params
        self.sample_rate = float(params.ebox.sample_rate)
        # a real bus runs paced, always; the emulator says it may run as fast as it can
        self.needs_realtime = bool(getattr(master, "needs_pacing", True))
        self.max_consecutive_losses = max_consecutive_losses
        self.recover = recover
        rx = 0.6 / self.sample_rate if receive_timeout is None else float(receive_timeout)
        self._rx_us = max(1, int(round(rx * 1e6)))  # pysoem takes microseconds
        self.state_timeout = float(state_timeout)
        self.keepalive_period = float(keepalive_period)
        self.stats = {"lost_frames": 0, "wkc_errors": 0, "counter_gaps": 0, "recoveries": 0,
                      "state_reads": 0, "late_replies": 0, "adc_clipped": 0}
        self._period = 1.0 / self.sample_rate
        # the AL state is read every this many good cycles: a box that leaves OP but
        # keeps its working counter whole (some ESCs do) is caught within STATE_EVERY_S
        self._state_every = max(1, int(STATE_EVERY_S * self.sample_rate))
        self._since_state = 0
        self.idle_stats = {"frames": 0, "lost_frames": 0, "wkc_errors": 0, "errors": 0}
        self.keepalive = None
        self.slave = None
        self.slaves_info = None
        self._expected_wkc = None  # known after config_map()
        self.box_settings = {"adc_sum": [1, 1], "encoder_mode": 0, "read": False}
        self._adc_sum = np.ones(2)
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

    def _enumerate(self) -> int:
        """SOEM's enumeration (config_init) with :data:`ENUMERATION_ATTEMPTS` tries: its
        one broadcast read waits 20 ms (EC_TIMEOUTSAFE) for the answer, and a master
        descheduled past that on a busy host reads no slaves (-1, SOEM's EC_NOFRAME)."""
        n = None
        for attempt in range(ENUMERATION_ATTEMPTS):
            if attempt:
                time.sleep(ENUMERATION_PAUSE)
            n = self.master.config_init()
            if n is not None and n > 0:
                return n
        raise EtherCATError(f"no EtherCAT slaves answered on the interface in "
                            f"{ENUMERATION_ATTEMPTS} enumerations (config_init returned {n}; "
                            f"is the E/BOX powered and cabled to it?)")

    def _bring_up(self) -> list[dict]:
        m = self.master
        self._enumerate()
        found = [s for s in m.slaves
                 if getattr(s, "id", None) in PRODUCT_CODES or s.name == SLAVE_NAME]
        if not found:
            names = ", ".join(f"{s.name} ({_product(s)})" for s in m.slaves)
            raise EtherCATError(f"no E/BOX on the bus (product code "
                                f"{' or '.join(f'0x{c:08X}' for c in PRODUCT_CODES)}, or the "
                                f"name {SLAVE_NAME!r}); found: {names}")
        self.slave = found[0]
        self._wait_state(PREOP, "after enumeration")
        info = [{"name": s.name, "product": _product(s), "hardware": self._sdo(s, 0x1009),
                 "software": self._sdo(s, 0x100A)} for s in m.slaves]
        self.box_settings = self._read_settings()
        self._adc_sum = np.array(self.box_settings["adc_sum"], dtype=float)
        info[m.slaves.index(self.slave)]["settings"] = dict(self.box_settings)
        for index, pdo in ((SM2_ASSIGN, RX_PDO), (SM3_ASSIGN, TX_PDO)):
            # in PRE-OP, in CoE's order: :00 = 0, the entry, :00 = 1 (a strict box takes
            # an entry only while :00 is 0; SOEM's ebox.c writes :01 alone)
            try:
                for sub, data in ((0, b"\x00"), (1, struct.pack("<H", pdo)), (0, b"\x01")):
                    self.slave.sdo_write(index, sub, data)
            except Exception as exc:  # pysoem raises SdoError, MailboxError, WkcError
                if self._assigned(index) == pdo:  # a box of fixed PDOs, holding the right one
                    continue
                raise EtherCATError(f"cannot assign PDO 0x{pdo:04X} to 0x{index:04X}:01 of the "
                                    f"E/BOX in PRE-OP: {_sdo_reason(exc)}") from None
        try:
            m.config_map()
        except Exception as exc:  # pysoem's ConfigMapError: a slave refused its mapping
            self._mapped = True  # the slaves may be on their way to SAFE-OP: step them down
            raise EtherCATError(f"mapping the process data failed: {_config_map_reason(exc)}; "
                                f"the E/BOX is in {self._describe()}") from None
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

    def _assigned(self, index: int) -> int | None:
        """The one PDO the assignment `index` holds (read by SDO), or None."""
        try:
            n = bytes(self.slave.sdo_read(index, 0))[:1]
            entry = bytes(self.slave.sdo_read(index, 1))[:2]
        except Exception:  # noqa: BLE001 - unreadable: not known to be right
            return None
        if n != b"\x01" or len(entry) != 2:
            return None
        return struct.unpack("<H", entry)[0]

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

    def _read_settings(self) -> dict:
        """The box's settings 0x8001, read in PRE-OP, and used or refused.

        0x8001:01 and :02 are the ADC summation filters of ADC 1 and 2 (u8: the
        value is a sum of n samples, +-n 100000 counts for +-10 V; 0 and 1 mean
        one sample); the inputs are divided by n. 0x8001:03 is the encoder mode
        (u8: 0 counts; with timestamping on, the second encoder word is a time):
        anything but 0 is refused, the TMD angle would be a time. A box whose
        settings cannot be read is refused: a summation filter of n unknown would
        scale the ADCs by n without a word.
        """
        out = {"adc_sum": [1, 1], "encoder_mode": 0, "read": False}
        try:
            raw = [bytes(self.slave.sdo_read(0x8001, sub)) for sub in (1, 2, 3)]
        except Exception as exc:  # noqa: BLE001 - SdoError, MailboxError, WkcError
            raise EtherCATError(f"cannot read the E/BOX's settings 0x8001 (the ADC summation "
                                f"filters and the encoder mode) in PRE-OP: {_sdo_reason(exc)}; "
                                f"without them the ADC scale is unknown") from None
        values = [int.from_bytes(r[:1] or b"\0", "little") for r in raw]
        out.update(adc_sum=[max(1, values[0]), max(1, values[1])], encoder_mode=values[2],
                   read=True)
        if values[2] != 0:
            raise EtherCATError(
                f"the E/BOX's encoder mode 0x8001:03 is {values[2]} (timestamping: the second "
                f"encoder word is a time, not the TMD's angle); set it to 0 (counts) first")
        return out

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
                m.read_state()
                if any(int(s.state) & STATE_ERROR for s in m.slaves):
                    # a tripped box (SAFE-OP+ERROR) changes state only with its error
                    # acknowledged: INIT with the ack bit, as SOEM's examples do
                    steps = (INIT | STATE_ACK,)
                else:
                    steps = (SAFEOP, INIT) if self._mapped else (INIT,)
                for state in steps:
                    m.state = state
                    m.write_state()
                    reached = m.state_check(state & 0x0F, int(self.state_timeout * 1e6))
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
            self._since_state = 0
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
        limit = self.params.drive_limit_V  # the DAC's range and the amplifier's current limit
        dac = np.clip(np.asarray(u, dtype=float), -limit, limit)  # enforced here too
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
        sent = time.perf_counter()
        self.master.send_processdata()
        wkc = self.master.receive_processdata(self._rx_us)
        if time.perf_counter() - sent > self._period and self.needs_realtime:
            # a reply after the cycle's end (SOEM's wait for a lost frame is a kernel
            # jiffy, 4 ms at HZ = 250, whatever the timeout asked): late, not good
            self.stats["late_replies"] += 1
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
        self._since_state += 1
        if self._since_state >= self._state_every:  # whatever the working counter says
            self._since_state = 0
            self.stats["state_reads"] += 1
            self._check_state()
        inputs = unpack_inputs(self.slave.input)
        if self._last_counter is not None and (inputs.counter - self._last_counter) & 0xFF != 1:
            self.stats["counter_gaps"] += 1
        self._last_counter = inputs.counter
        cpr = self.params.rig.encoder_counts
        counts = [u(c) for u, c in zip(self._unwrap, inputs.enc)]
        if self._enc0 is None:
            self._enc0 = counts
        theta = [(c - c0) * 2 * np.pi / cpr for c, c0 in zip(counts, self._enc0)]
        ain = adc_volts(inputs.ain, self.params.ebox.adc_range) / self._adc_sum
        if max(abs(inputs.ain[0]) / self._adc_sum[0], abs(inputs.ain[1]) / self._adc_sum[1]) \
                >= ADC_FULL_SCALE - 1:  # at +-(10 V - 1 LSB): clipped, as ec.c flags it
            self.stats["adc_clipped"] += 1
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
