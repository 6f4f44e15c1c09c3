"""The software E/BOX: a real EtherCAT slave on a raw network interface, with the
virtual rig behind it, that SOEM (through pysoem) drives unchanged.

``tmd ebox simulate --ifname IF`` runs it. It answers EtherCAT frames (ethertype
0x88A4) on an AF_PACKET socket and echoes each frame with its datagrams processed,
as one ESC on the bus would:

- **The ESC register space**: 64 KiB, registers below 0x1000, process RAM above;
  every datagram command SOEM uses (APRD/APWR/APRW, FPRD/FPWR/FPRW, BRD/BWR/BRW,
  LRD/LWR/LRW, ARMW/FRMW) with the working-counter rules (read +1, write +1, a
  read-write +3; logical: a read FMMU +1, a write FMMU +2 in an LRW), auto-increment
  addressing (the position is the ADP on arrival, incremented on the way) and the
  configured station address 0x0010.
- **The SII EEPROM** (0x0502 control, 0x0504 address, 0x0508 data, 8-byte reads):
  identity, the mailbox words, the categories strings (the slave name is string 1),
  general (CoE with SDO, no complete access) and sync managers; SOEM programs SM2/SM3
  only from that section.
- **The AL state machine** (0x0120 control, 0x0130 status, 0x0134 code): INIT,
  PRE-OP, SAFE-OP, OP; an error flag that only a write with the ack bit clears,
  whatever state is asked for; SAFE-OP needs the mapped sizes 10 and 23 bytes in
  SM2/SM3 (else 0x001D/0x001E); OP needs process data in SAFE-OP; in OP the
  sync-manager watchdog (:data:`~tmd.ebox.protocol.WATCHDOG`, wall-clock time since
  the last write of the outputs) drops the box to SAFE-OP+ERROR with 0x001B and the
  outputs at 0 V.
- **A CoE mailbox** (SM0 at 0x1000 in, SM1 at 0x1080 out, 128 bytes): the SM1 full
  bit (0x080D bit 3) SOEM polls, reading the mailbox's last byte empties it, an
  empty read or a write into a full mailbox does not count in the working counter,
  and the SM status bytes are read-only. Its SDO server answers expedited and
  normal uploads and downloads, and aborts as CoE service 2 with command 0x80.
- **The object dictionary**: identity 0x1000/0x1008/0x1009/0x100A/0x1018, the
  sync-manager types 0x1C00, the assignment 0x1C12/0x1C13 (writable in PRE-OP
  only), the PDO contents 0x1600/0x1A00 and the stream mapping 0x1601/0x1A01 of
  SOEM's ``test/linux/ebox/ebox.c``, and the box's settings 0x8001:01-03.
- **FMMUs** (0x0600) for the logical LRW.

Assumed where the real box is not known (the public sources give the process
image, not the rest): vendor 0x00000000 and product code 0x00000001 of "E/BOX",
the versions "1.0"/"2.1", the mailbox at 0x1000/0x1080 of 128 bytes, SM2 at 0x1100,
SM3 at 0x1180, the PDO entries' objects (0x7000/0x6000 subindices), 0x8001 as u8.

The rig advances one sample per process-data frame (as with the emulator): the
frames set the pace, and the keep-alive frames between runs advance it too.

Faults (``--faults``, for tests): ``lose:FROM:N`` does not answer N process-data
frames from the FROM-th after OP was reached; ``wkc:FROM:N`` answers them with a
working counter one short; ``sdo-abort`` aborts the write of the PDO assignment;
``refuse-map`` aborts SOEM's read of the mapping (0x1C12:00), so ``config_map``
fails; ``keep-wkc`` counts the outputs' datagram in SAFE-OP as in OP, so that the
working counter stays whole after a trip while the outputs are not applied (what an
independent slave did in review, and a real ESC may do): only the AL state tells;
``stream-default`` starts the box in SOEM's stream mapping (0x1601/0x1A01), so that
the driver must assign the PDOs (with ``sdo-abort``: and cannot).
"""

from __future__ import annotations

import dataclasses
import socket
import struct
import time

import numpy as np

from .protocol import (AL_SM_WATCHDOG, INIT, OP, PREOP, SAFEOP, SLAVE_NAME, STATE_ACK,
                       STATE_ERROR, WATCHDOG, state_text)
from .slave import (PRODUCT, REVISION, SERIAL, VENDOR, Assignment, AssignmentAbort, BoxRig,
                    object_dictionary, pdo_bytes)

__all__ = ["SoftBox", "Faults", "ETHERTYPE"]

ETHERTYPE = 0x88A4
ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4

# ESC registers
REG_TYPE, REG_STADR, REG_DLSTAT = 0x0000, 0x0010, 0x0110
REG_ALCTL, REG_ALSTAT, REG_ALCODE = 0x0120, 0x0130, 0x0134
REG_EEPCTL, REG_EEPADR, REG_EEPDAT = 0x0502, 0x0504, 0x0508
REG_FMMU, REG_SM = 0x0600, 0x0800
MBX_OUT, MBX_IN, MBX_LEN = 0x1000, 0x1080, 128  # SM0 master->slave, SM1 slave->master
SM2_START, SM3_START = 0x1100, 0x1180
OUT_BYTES, IN_BYTES = 10, 23


def _eeprom() -> bytes:
    """The SII image: the fixed words, then the categories (word addresses)."""
    w = [0] * 0x40
    w[0x04] = 0  # configured station alias
    w[0x08], w[0x09] = VENDOR & 0xFFFF, VENDOR >> 16
    w[0x0A], w[0x0B] = PRODUCT & 0xFFFF, PRODUCT >> 16
    w[0x0C], w[0x0D] = REVISION & 0xFFFF, REVISION >> 16
    w[0x0E], w[0x0F] = SERIAL & 0xFFFF, SERIAL >> 16
    w[0x18], w[0x19] = MBX_OUT, MBX_LEN  # receive (master-to-slave) mailbox
    w[0x1A], w[0x1B] = MBX_IN, MBX_LEN  # send mailbox
    w[0x1C] = 0x0004  # mailbox protocols: CoE
    w[0x3E] = 0x0001  # EEPROM size (1 kbit units - 1), version
    w[0x3F] = 0x0001
    body = struct.pack(f"<{len(w)}H", *w)

    def category(kind, data: bytes) -> bytes:
        if len(data) % 2:
            data += b"\0"
        return struct.pack("<HH", kind, len(data) // 2) + data

    name = SLAVE_NAME.encode()
    strings = bytes([1, len(name)]) + name
    # general: group, image, order, name (string indices), reserved, CoE details
    # (0x01 SDO, 0x04 PDO assign, 0x08 PDO config, 0x10 upload at start-up; no SDO
    # complete access), FoE, EoE, SoE, DS402, SysmanClass, flags, current, pad...
    general = bytes([0, 0, 0, 1, 0, 0x1D, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]) + bytes(16)
    sm = b"".join(struct.pack("<HHBBBB", start, length, ctrl, 0, enable, kind)
                  for start, length, ctrl, enable, kind in (
                      (MBX_OUT, MBX_LEN, 0x26, 1, 1), (MBX_IN, MBX_LEN, 0x22, 1, 2),
                      (SM2_START, OUT_BYTES, 0x64, 1, 3), (SM3_START, IN_BYTES, 0x20, 1, 4)))
    cats = category(10, strings) + category(30, general) + category(41, sm)
    return body + cats + struct.pack("<H", 0xFFFF) + bytes(64)


@dataclasses.dataclass
class Faults:
    """Faults of the software box (see the module's notes)."""

    lose: tuple[int, int] | None = None  # (first process-data frame after OP, count)
    wkc: tuple[int, int] | None = None
    sdo_abort: bool = False
    refuse_map: bool = False
    keep_wkc: bool = False  # SAFE-OP counts the outputs like OP (and ignores them)
    stream_default: bool = False  # the box holds SOEM's stream PDOs 0x1601/0x1A01 at start

    @classmethod
    def parse(cls, text: str | None) -> "Faults":
        f = cls()
        for item in filter(None, (text or "").split(",")):
            name, *args = item.strip().split(":")
            try:
                if name in ("lose", "wkc") and len(args) == 2:
                    setattr(f, name, (int(args[0]), int(args[1])))
                elif name in ("sdo-abort", "refuse-map", "keep-wkc", "stream-default") \
                        and not args:
                    setattr(f, name.replace("-", "_"), True)
                else:
                    raise ValueError
            except ValueError:
                raise ValueError(f"--faults: cannot read {item!r}; give lose:FROM:N, wkc:FROM:N, "
                                 f"sdo-abort, refuse-map, keep-wkc or stream-default, separated by "
                                 f"commas") \
                    from None
        return f


class SdoAbort(Exception):
    def __init__(self, code: int):
        self.code = code


class SoftBox:
    """One E/BOX as an ESC, fed frame by frame (:meth:`process`), or on a raw socket
    (:meth:`serve`).

    Parameters
    ----------
    rig : VirtualRig
        What the box measures; one sample per process-data frame.
    params : RigParams
    faults : Faults, optional
    watchdog : float
        The sync-manager watchdog [s] of wall-clock time.
    settings : (int, int, int)
        0x8001:01/02 (ADC sums) and :03 (encoder mode).
    """

    RIG_SAMPLES = 1 << 20

    def __init__(self, rig, params, faults: Faults | None = None, watchdog: float = WATCHDOG,
                 settings=(1, 1, 0), enc_offset=(2**31 - 1000, -(2**31) + 500)):
        self.rig, self.params = rig, params
        self.faults = faults or Faults()
        self.watchdog = float(watchdog)
        self.mem = bytearray(0x10000)
        self.eeprom = _eeprom()
        self.al, self.al_code = INIT, 0
        self.assign = Assignment(*((0x1601, 0x1A01) if self.faults.stream_default else
                                   (0x1600, 0x1A00)))
        self.settings = list(settings)
        self.box_rig = BoxRig(rig, params, self.RIG_SAMPLES, self.settings, enc_offset)
        self._last_out = -np.inf  # last write of the outputs (the watchdog's time)
        self._pd_in_safeop = False
        self._mbx_full = False
        self._pd_frames = 0  # process-data frames since OP was reached
        self._counter = 0
        self.stats = {"frames": 0, "pd_frames": 0, "lost": 0, "trips": 0}
        self.on_state = None  # called with the state's text on every change of AL status
        self._told = (self.al, self.al_code)
        m = self.mem
        m[REG_TYPE:REG_TYPE + 8] = bytes([0x11, 0x00, 0x00, 0x00, 8, 8, 8, 0x0F])
        struct.pack_into("<H", m, 0x0008, 0x0000)  # ESC features: no DC
        struct.pack_into("<H", m, REG_DLSTAT, 0x0210)  # port 0: link, communication
        struct.pack_into("<H", m, 0x0140, 0x0005)  # PDI: MII... (not a "no PDI" box)
        struct.pack_into("<H", m, REG_EEPCTL, 0x0040)  # 8-byte reads, not busy
        self.box_rig.cycle(None, 0, 0)  # the rig at rest

    # -- the rig ---------------------------------------------------------------------
    def _exchange(self):
        """The box's cycle at a process-data frame: the outputs just written act on the
        rig, the inputs are its next measurement."""
        m = self.mem
        out = bytes(m[SM2_START:SM2_START + OUT_BYTES]) if self.al == OP else None
        self._counter = (self._counter + 1) & 0xFF
        m[SM3_START:SM3_START + IN_BYTES] = self.box_rig.cycle(
            out, self._counter, int(time.monotonic() * 1e6))

    # -- the AL state machine ----------------------------------------------------------
    def _error(self, code):
        self.al = (SAFEOP if self.al & 0x0F == OP else self.al & 0x0F) | STATE_ERROR
        self.al_code = code
        self.mem[SM2_START:SM2_START + OUT_BYTES] = bytes(OUT_BYTES)  # outputs to 0 V
        self.stats["trips"] += code == AL_SM_WATCHDOG

    def _check_watchdog(self):
        if self.al == OP and time.monotonic() - self._last_out > self.watchdog:
            self._error(AL_SM_WATCHDOG)

    def _sm(self, n):
        start, length, ctrl, _, enable, _ = struct.unpack_from("<HHBBBB", self.mem, REG_SM + 8 * n)
        return start, length, ctrl, enable & 1

    def _al_control(self, value):
        req = value & 0x0F
        if value & STATE_ACK:
            self.al &= 0x0F
            self.al_code = 0
        elif self.al & STATE_ERROR:
            return  # the error stays until acknowledged, whatever is asked for
        cur = self.al & 0x0F
        if req == cur or req == 0:
            return
        if req == INIT:
            self.al, self._mbx_full = INIT, False
        elif req == PREOP and cur in (INIT, SAFEOP, OP):
            self.al = PREOP
        elif req == SAFEOP and cur in (PREOP, OP):
            if cur == PREOP:
                sm2, sm3 = self._sm(2), self._sm(3)
                want = tuple(0 if self.assign.pdo(i) is None else pdo_bytes(self.assign.pdo(i))
                             for i in (0x1C12, 0x1C13))
                if not (sm2[3] and sm2[1] == want[0] == OUT_BYTES):
                    return self._error(0x001D)  # invalid output configuration
                if not (sm3[3] and sm3[1] == want[1] == IN_BYTES):
                    return self._error(0x001E)  # invalid input configuration
            self.al, self._pd_in_safeop = SAFEOP, False
        elif req == OP and cur == SAFEOP:
            if not self._pd_in_safeop:
                return self._error(AL_SM_WATCHDOG)
            self.al, self._last_out, self._pd_frames = OP, time.monotonic(), 0
        else:
            self._error(0x0011)  # invalid requested state change

    # -- the object dictionary -----------------------------------------------------
    def _od_read(self, index, sub) -> bytes:
        if self.faults.refuse_map and index in (0x1C12, 0x1C13):
            raise SdoAbort(0x06020000)
        od = object_dictionary(self.assign, self.settings)
        try:
            return od[(index, sub)]
        except KeyError:
            raise SdoAbort(0x06020000 if not any(k[0] == index for k in od) else 0x06090011) \
                from None

    def _od_write(self, index, sub, data: bytes) -> None:
        if index in (0x1C12, 0x1C13):
            if self.faults.sdo_abort:
                raise SdoAbort(0x08000020)
            if self.al & 0x0F != PREOP:
                raise SdoAbort(0x08000022)  # not in the present device state
            try:
                self.assign.write(index, sub, data)
            except AssignmentAbort as exc:
                raise SdoAbort(exc.code) from None
        elif index == 0x8001 and sub in (1, 2, 3):
            if self.al & 0x0F != PREOP:
                raise SdoAbort(0x08000022)
            self.settings[sub - 1] = data[0]
        else:
            self._od_read(index, sub)  # aborts if it does not exist
            raise SdoAbort(0x06010002)  # read only

    # -- the mailbox -----------------------------------------------------------------
    def _mailbox(self, req: bytes) -> None:
        length, _, _, mtype = struct.unpack_from("<HHBB", req, 0)
        if mtype & 0x0F != 3 or length < 10:
            return  # CoE only
        cnt = mtype & 0xF0
        _, cmd, index, sub = struct.unpack_from("<HBHB", req, 6)
        body = req[12:6 + length]
        try:
            if cmd & 0xE0 == 0x20:  # download
                if cmd & 0x02:  # expedited: 4 - n bytes unused
                    data = body[:4 - ((cmd >> 2) & 3) if cmd & 0x01 else 4]
                else:
                    size = struct.unpack_from("<I", body)[0]
                    data = body[4:4 + size]
                self._od_write(index, sub, bytes(data))
                resp = struct.pack("<HBHBI", 3 << 12, 0x60, index, sub, 0)
            elif cmd & 0xE0 == 0x40:  # upload
                data = self._od_read(index, sub)
                if len(data) <= 4:
                    resp = struct.pack("<HBHB", 3 << 12, 0x43 | ((4 - len(data)) << 2), index,
                                       sub) + data.ljust(4, b"\0")
                else:
                    resp = struct.pack("<HBHBI", 3 << 12, 0x41, index, sub, len(data)) + data
            else:
                raise SdoAbort(0x05040001)  # command specifier not valid
        except SdoAbort as a:  # CoE service 2, command 0x80: what SOEM takes as an abort
            resp = struct.pack("<HBHBI", 2 << 12, 0x80, index, sub, a.code)
        out = struct.pack("<HHBB", len(resp), 0, 0, 0x03 | cnt) + resp
        self.mem[MBX_IN:MBX_IN + MBX_LEN] = out.ljust(MBX_LEN, b"\0")
        self._mbx_full = True

    # -- the registers ------------------------------------------------------------------
    def _read(self, addr: int, n: int) -> tuple[bytes, bool]:
        """Bytes of the ESC at `addr`; False when the read must not count (an empty
        mailbox)."""
        m = self.mem
        struct.pack_into("<H", m, REG_ALSTAT, self.al)
        struct.pack_into("<H", m, REG_ALCODE, self.al_code)
        m[REG_SM + 5] = 0x00  # SM0 status: empty (requests are taken at once)
        m[REG_SM + 8 + 5] = 0x08 if self._mbx_full else 0x00
        if addr < MBX_IN + MBX_LEN and addr + n > MBX_IN:  # the send mailbox
            if not self._mbx_full:
                return bytes(n), False
            data = bytes(m[addr:addr + n])
            if addr + n >= MBX_IN + MBX_LEN:  # its last byte read: empty again
                self._mbx_full = False
            return data, True
        return bytes(m[addr:addr + n]), True

    def _write(self, addr: int, data: bytes) -> bool:
        """Write into the ESC; False when the write must not count (a full mailbox)."""
        m, n = self.mem, len(data)
        end = addr + n
        if addr < MBX_OUT + MBX_LEN and end > MBX_OUT:  # the receive mailbox
            m[addr:end] = data
            if end >= MBX_OUT + MBX_LEN:
                self._mailbox(bytes(m[MBX_OUT:MBX_OUT + MBX_LEN]))
            return True
        keep = {}
        for k in range(8):  # the SM status bytes are read-only
            s = REG_SM + 8 * k + 5
            if addr <= s < end:
                keep[s] = m[s]
        m[addr:end] = data
        for s, v in keep.items():
            m[s] = v
        if addr <= REG_ALCTL < end:
            self._al_control(struct.unpack_from("<H", m, REG_ALCTL)[0])
        if addr <= REG_EEPCTL + 1 and end > REG_EEPCTL:
            ctl = struct.unpack_from("<H", m, REG_EEPCTL)[0]
            if ctl & 0x0700 == 0x0100:  # read: 8 bytes from the word address
                a = 2 * struct.unpack_from("<I", m, REG_EEPADR)[0]
                m[REG_EEPDAT:REG_EEPDAT + 8] = self.eeprom[a:a + 8].ljust(8, b"\0")
            struct.pack_into("<H", m, REG_EEPCTL, 0x0040)  # done, not busy, no error
        if addr < SM2_START + OUT_BYTES and end > SM2_START:
            self._last_out = time.monotonic()
        return True

    def _fmmus(self):
        for k in range(8):
            log, length, _, _, phys, _, kind, act = struct.unpack_from("<IHBBHBBB", self.mem,
                                                                        REG_FMMU + 16 * k)
            if act & 1 and length:
                yield log, length, phys, kind

    # -- frames -----------------------------------------------------------------------
    def process(self, frame: bytes) -> bytes | None:
        """A frame in, the frame out (None: not answered)."""
        if len(frame) < 16 or struct.unpack_from("!H", frame, 12)[0] != ETHERTYPE:
            return None
        self._check_watchdog()
        self.stats["frames"] += 1
        out = bytearray(frame)
        pos = 16
        pd, wkc_short = False, False
        while pos + 12 <= len(out):
            cmd, _, adp, ado, flags = struct.unpack_from("<BBHHH", out, pos + 0)
            n = flags & 0x07FF
            data = pos + 10
            wkc_at = data + n
            if wkc_at + 2 > len(out):
                break
            wkc = struct.unpack_from("<H", out, wkc_at)[0]
            wkc += self._datagram(cmd, adp, ado, out, data, n, pos)
            if 10 <= cmd <= 12:
                pd = True
            struct.pack_into("<H", out, wkc_at, wkc & 0xFFFF)
            if not flags & 0x8000:
                break
            pos = wkc_at + 2
        if self.on_state is not None and (self.al, self.al_code) != self._told:
            self._told = (self.al, self.al_code)
            self.on_state(state_text(self.al, self.al_code))
        if pd:
            self.stats["pd_frames"] += 1
            if self.al == OP:
                self._pd_frames += 1
            k, f = self._pd_frames, self.faults
            if f.lose and self.al == OP and f.lose[0] <= k < f.lose[0] + f.lose[1]:
                self.stats["lost"] += 1
                return None
            wkc_short = bool(f.wkc and self.al == OP and f.wkc[0] <= k < f.wkc[0] + f.wkc[1])
            if wkc_short:
                w = struct.unpack_from("<H", out, pos + 10 + (struct.unpack_from(
                    "<H", out, pos + 6)[0] & 0x07FF))[0]
                struct.pack_into("<H", out, pos + 10 + (struct.unpack_from(
                    "<H", out, pos + 6)[0] & 0x07FF), max(0, w - 1))
        return bytes(out)

    def _datagram(self, cmd, adp, ado, out, data, n, pos) -> int:
        """Process one datagram in place; returns what it adds to the working counter."""
        if cmd in (1, 2, 3, 13):  # auto-increment: addressed at position 0
            hit = adp == 0
            struct.pack_into("<H", out, pos + 2, (adp + 1) & 0xFFFF)
        elif cmd in (4, 5, 6, 14):  # configured address
            hit = adp == struct.unpack_from("<H", self.mem, REG_STADR)[0]
        elif cmd in (7, 8, 9):  # broadcast
            hit = True
            struct.pack_into("<H", out, pos + 2, (adp + 1) & 0xFFFF)
        elif cmd in (10, 11, 12):
            return self._logical(cmd, adp | (ado << 16), out, data, n)
        else:
            return 0
        if not hit:
            return 0
        payload = bytes(out[data:data + n])
        read, write = cmd in (1, 3, 4, 6, 7, 9, 13, 14), cmd in (2, 3, 5, 6, 8, 9)
        count = 0
        if read:
            got, ok = self._read(ado, n)
            if cmd in (7, 9):  # broadcast read: OR into the datagram
                got = bytes(a | b for a, b in zip(got, payload))
            out[data:data + n] = got
            count += ok
        if write and self._write(ado, payload):
            count += 2 if read else 1
        return count

    def _logical(self, cmd, log, out, data, n) -> int:
        first = True
        count = 0
        for flog, length, phys, kind in self._fmmus():
            lo, hi = max(log, flog), min(log + n, flog + length)
            if lo >= hi:
                continue
            if first:  # one box cycle per process-data frame, before the inputs are read
                first = False
                for flog2, length2, phys2, kind2 in self._fmmus():
                    lo2, hi2 = max(log, flog2), min(log + n, flog2 + length2)
                    if kind2 == 2 and lo2 < hi2 and cmd in (11, 12):
                        self._write(phys2 + lo2 - flog2, bytes(out[data + lo2 - log:data + hi2 - log]))
                if self.al & 0x0F in (SAFEOP, OP) and not self.al & STATE_ERROR:
                    self._exchange()
                    if self.al == SAFEOP:
                        self._pd_in_safeop = True
            a, b = data + lo - log, data + hi - log
            if kind == 1 and cmd in (10, 12) and self.al & 0x0F in (SAFEOP, OP):
                out[a:b] = self.mem[phys + lo - flog:phys + hi - flog]
                count += 1
            elif kind == 2 and cmd in (11, 12) and (
                    self.al & 0x0F == OP or (self.faults.keep_wkc and self.al & 0x0F == SAFEOP)):
                count += 2 if cmd == 12 else 1
        return count

    # -- the wire ------------------------------------------------------------------------
    def serve(self, ifname: str, stop=None, ready=None) -> None:
        """Answer frames on `ifname` until `stop()` is true (checked at least every 10 ms).
        Needs root or CAP_NET_RAW."""
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE))
        try:
            s.bind((ifname, ETHERTYPE))
            s.settimeout(0.01)
            if ready is not None:
                ready()
            while stop is None or not stop():
                try:
                    frame, addr = s.recvfrom(2048)
                except socket.timeout:
                    self._check_watchdog()
                    continue
                if addr[2] == PACKET_OUTGOING:
                    continue
                reply = self.process(frame)
                if reply is not None:
                    s.send(reply)
        finally:
            s.close()
