"""The E/BOX's process image: layouts, sizes, scaling and the encoder unwrapper.

The image (public SOEM ``test/linux/ebox/ebox.c`` and the TU/e ``ec_Ebox``
S-function), packed little-endian:

- RxPDO 0x1600, 10 bytes out: u8 control, u8 dout, i16 aout[2], u16 pwmout[2];
- TxPDO 0x1A00, 23 bytes in: u8 status, u8 counter, u8 din, i32 ain[2],
  u32 tsain, i32 enc[2].

Scaling: ADC +-10 V <-> +-100000 counts (times n with the box's summation
filter on, 0x8001); DAC +-10 V <-> +-32767 counts, clipped before packing and
never wrapped; encoder counts are int32 without overflow protection and are
unwrapped across the 32-bit wrap here. The u8 counter advances every cycle.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np

from .protocol import EtherCATError

__all__ = ["RX_FORMAT", "TX_FORMAT", "DAC_FULL_SCALE", "ADC_FULL_SCALE", "Inputs", "dac_counts",
           "pack_outputs", "unpack_outputs", "pack_inputs", "unpack_inputs", "adc_volts",
           "EncoderUnwrapper"]

#: The struct format of the outputs to the box (RxPDO, little-endian): 10 bytes.
RX_FORMAT = "<BBhhHH"
#: The struct format of the inputs from the box (TxPDO, little-endian): 23 bytes.
TX_FORMAT = "<BBBiiIii"
assert struct.calcsize(RX_FORMAT) == 10 and struct.calcsize(TX_FORMAT) == 23
DAC_FULL_SCALE = 32767
ADC_FULL_SCALE = 100000


@dataclasses.dataclass(frozen=True)
class Inputs:
    status: int
    counter: int
    din: int
    ain: tuple[int, int]
    tsain: int
    enc: tuple[int, int]


def dac_counts(volts, dac_range: float = 10.0) -> tuple[int, int]:
    """DAC volts to counts, clipped to +-32767 before packing (never wrapped).

    Parameters
    ----------
    volts : array_like
        The two DAC voltages [V]; NaN is written as 0 V.
    dac_range : float, optional
        The voltage of full scale [V].

    Returns
    -------
    (int, int)
        The two DACs' counts.
    """
    v = np.clip(np.nan_to_num(np.asarray(volts, dtype=float), nan=0.0), -dac_range, dac_range)
    c = np.clip(np.round(v / dac_range * DAC_FULL_SCALE), -DAC_FULL_SCALE, DAC_FULL_SCALE)
    return int(c[0]), int(c[1])


def pack_outputs(volts, dac_range: float = 10.0, control: int = 0, dout: int = 0) -> bytes:
    """The 10-byte RxPDO for the two DAC voltages.

    Parameters
    ----------
    volts : array_like
        The two DAC voltages [V] (:func:`dac_counts`).
    dac_range : float, optional
        The voltage of full scale [V].
    control, dout : int, optional
        The control byte and the digital outputs (their low 8 bits).

    Returns
    -------
    bytes
    """
    a0, a1 = dac_counts(volts, dac_range)
    return struct.pack(RX_FORMAT, control & 0xFF, dout & 0xFF, a0, a1, 0, 0)


def unpack_outputs(data: bytes) -> tuple[int, int, tuple[int, int]]:
    control, dout, a0, a1, _, _ = struct.unpack(RX_FORMAT, bytes(data))
    return control, dout, (a0, a1)


def pack_inputs(i: Inputs) -> bytes:
    return struct.pack(TX_FORMAT, i.status, i.counter, i.din, i.ain[0], i.ain[1], i.tsain,
                       i.enc[0], i.enc[1])


def unpack_inputs(data: bytes) -> Inputs:
    """The 23-byte TxPDO.

    Parameters
    ----------
    data : bytes
        The TxPDO as the box sent it.

    Returns
    -------
    Inputs

    Raises
    ------
    EtherCATError
        If `data` is not 23 bytes long.
    """
    if len(data) != 23:
        raise EtherCATError(f"the E/BOX sent {len(data)} input bytes, expected 23")
    s, c, d, a0, a1, ts, e0, e1 = struct.unpack(TX_FORMAT, bytes(data))
    return Inputs(s, c, d, (a0, a1), ts, (e0, e1))


def adc_volts(counts, adc_range: float = 10.0) -> np.ndarray:
    """ADC counts to volts: +-100000 counts is +-10 V.

    Parameters
    ----------
    counts : array_like
        ADC counts.
    adc_range : float, optional
        The voltage of full scale [V].

    Returns
    -------
    ndarray
        The voltages [V].
    """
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

