"""What one E/BOX is behind its bus, shared by the in-process emulator
(:mod:`tmd.ebox.emulator`, pysoem's API) and the software box on a raw socket
(:mod:`tmd.ebox.softbox`, the ESC's registers): the rig it measures and drives
through its process image, and its object dictionary."""

from __future__ import annotations

import struct

import numpy as np

from .image import ADC_FULL_SCALE, DAC_FULL_SCALE, Inputs, pack_inputs, unpack_outputs
from .protocol import PRODUCT_CODES, SLAVE_NAME, SM2_ASSIGN, SM3_ASSIGN

__all__ = ["BoxRig", "Assignment", "AssignmentAbort", "object_dictionary", "pdo_bytes", "PDO_ENTRIES", "VENDOR", "PRODUCT",
           "REVISION", "SERIAL"]


class BoxRig:
    """The virtual rig behind the box's process image: one sample per cycle.

    Parameters
    ----------
    rig : VirtualRig
    params : RigParams
        The E/BOX's DAC and ADC ranges and the encoders' counts per turn.
    samples : int
        The rig is restarted (at rest) after this many cycles (its noise is drawn
        for that many at a time).
    settings : sequence of int
        0x8001:01/02: each ADC value is the sum of that many samples (the box's
        summation filter); read at every cycle, so a write in PRE-OP takes effect.
    enc_offset : (int, int)
        The encoders' counts at rest (near the 32-bit wrap, as on a box that ran).
    """

    def __init__(self, rig, params, samples: int, settings, enc_offset):
        self.rig, self.params, self.samples = rig, params, int(samples)
        self.settings, self.enc_offset = settings, enc_offset
        self._k = None

    def _sample(self, dac) -> np.ndarray:
        if self._k is None or self._k >= self.samples - 1:
            self._k = 0
            return self.rig.start(self.samples)
        self._k += 1
        return self.rig.exchange(dac)[2]

    def cycle(self, outputs: bytes | None, counter: int, timestamp: int) -> bytes:
        """One cycle: the outputs just written act on the rig (None: SAFE-OP, the box
        holds 0 V), and the inputs image holds its next measurement."""
        if outputs is None:
            dac = np.zeros(2)
        else:
            _, _, counts = unpack_outputs(outputs)
            dac = np.array(counts, dtype=float) / DAC_FULL_SCALE * self.params.ebox.dac_range
        y = self._sample(dac)
        cpr, adc_range = self.params.rig.encoder_counts, self.params.ebox.adc_range
        enc = [int((int(np.round(y[j] / (2 * np.pi) * cpr)) + self.enc_offset[j] + 2**31)
                   % 2**32 - 2**31) for j in range(2)]
        top = ADC_FULL_SCALE - 1  # the converter clips at +-(10 V - 1 LSB)
        ain = [int(np.clip(np.round(y[2 + j] / adc_range * ADC_FULL_SCALE), -top, top))
               * max(1, self.settings[j]) for j in range(2)]
        return pack_inputs(Inputs(0, counter & 0xFF, 0, tuple(ain), timestamp & 0xFFFFFFFF,
                                  tuple(enc)))


#: The box's identity (0x1018:01-04, and the SII words): the first of the real box's
#: product codes (tmd.ebox.protocol.PRODUCT_CODES); its vendor id is not in the public
#: sources, so it stays 0 here.
VENDOR, PRODUCT, REVISION, SERIAL = 0x00000000, PRODUCT_CODES[0], 0x00010000, 0x00000001

#: The PDOs' entries (index << 16 | subindex << 8 | bits, in the order of ebox.c's
#: structs): the control PDOs 0x1600/0x1A00 and the streaming ones 0x1601/0x1A01.
PDO_ENTRIES = {
    0x1600: [0x70000108, 0x70000208, 0x70000310, 0x70000410, 0x70000510, 0x70000610],
    0x1A00: [0x60000108, 0x60000208, 0x60000308, 0x60000420, 0x60000520, 0x60000620,
             0x60000720, 0x60000820],
    0x1601: [0x70100108],
    0x1A01: [0x60100108] + [0x60100210] * 100,
}


def pdo_bytes(pdo: int) -> int:
    """The bytes of a PDO, from its entries."""
    return sum(e & 0xFF for e in PDO_ENTRIES[pdo]) // 8


class AssignmentAbort(Exception):
    """A write to the PDO assignment refused, with its CoE abort code."""

    def __init__(self, code: int, text: str):
        super().__init__(text)
        self.code, self.text = code, text


class Assignment:
    """The PDO assignment objects 0x1C12 (outputs) and 0x1C13 (inputs) of a box, by
    CoE's rule (ETG.1000.6, as a strict ESC keeps it): subindex 0 is the number of
    PDOs assigned; an entry may be written only while subindex 0 is 0, and subindex 0
    set back to the entries written. The emulator and the software box share it; the
    driver writes :00 = 0, :01 = the PDO, :00 = 1 (SOEM's ebox.c writes :01 alone, which
    only a lenient box takes)."""

    #: The PDOs each assignment may hold (the box's RxPDOs, its TxPDOs).
    PDOS = {SM2_ASSIGN: (0x1600, 0x1601), SM3_ASSIGN: (0x1A00, 0x1A01)}

    def __init__(self, rx: int = 0x1600, tx: int = 0x1A00):
        self.entry = {SM2_ASSIGN: int(rx), SM3_ASSIGN: int(tx)}
        self.count = {SM2_ASSIGN: 1, SM3_ASSIGN: 1}

    def pdo(self, index: int) -> int | None:
        """The PDO assigned to `index`, or None while subindex 0 is 0."""
        return self.entry[index] if self.count[index] else None

    def write(self, index: int, sub: int, data: bytes) -> None:
        """One SDO download to the assignment (the caller checks the AL state)."""
        data = bytes(data)
        if sub == 0:
            if len(data) < 1:
                raise AssignmentAbort(0x06070010, "data type does not match")
            if data[0] > 1:
                raise AssignmentAbort(0x06090031, "value of parameter written too high")
            self.count[index] = data[0]
        elif sub == 1:
            if self.count[index]:
                raise AssignmentAbort(0x06010003, "subindex cannot be written, SI0 must be 0 "
                                                  "for write access")
            value = struct.unpack("<H", data[:2])[0] if len(data) >= 2 else None
            if value not in self.PDOS[index]:
                raise AssignmentAbort(0x06090030, "value range of parameter exceeded")
            self.entry[index] = value
        else:
            raise AssignmentAbort(0x06090011, "the subindex does not exist")


def object_dictionary(assign: Assignment, settings) -> dict:
    """The box's objects, ``{(index, subindex): bytes}``: device type, name, hardware
    and software versions, identity, the sync managers' types, the PDO assignment
    (`assign`), the PDOs' entries and the settings 0x8001:01-03 (`settings`)."""
    u8, u16, u32 = (lambda v: struct.pack("<B", v)), (lambda v: struct.pack("<H", v)), \
        (lambda v: struct.pack("<I", v))
    od = {(0x1000, 0): u32(0), (0x1008, 0): SLAVE_NAME.encode(), (0x1009, 0): b"1.0",
          (0x100A, 0): b"2.1", (0x1018, 0): u8(4),
          **{(0x1018, i + 1): u32(v) for i, v in enumerate((VENDOR, PRODUCT, REVISION, SERIAL))},
          (0x1C00, 0): u8(4), **{(0x1C00, i): u8(i) for i in (1, 2, 3, 4)},
          (SM2_ASSIGN, 0): u8(assign.count[SM2_ASSIGN]),
          (SM2_ASSIGN, 1): u16(assign.entry[SM2_ASSIGN]),
          (SM3_ASSIGN, 0): u8(assign.count[SM3_ASSIGN]),
          (SM3_ASSIGN, 1): u16(assign.entry[SM3_ASSIGN]),
          (0x8001, 0): u8(3), **{(0x8001, i + 1): u8(v) for i, v in enumerate(settings)}}
    for pdo, entries in PDO_ENTRIES.items():
        od[(pdo, 0)] = u8(len(entries))
        od.update({(pdo, i + 1): u32(e) for i, e in enumerate(entries)})
    return od
