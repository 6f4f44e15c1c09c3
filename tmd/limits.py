"""Checks made before work starts: a number within its range, a seed, and the memory
a record or an array will need.

Everything here raises :class:`LimitError` (a ``ValueError``) with a message that
names the quantity, the value and the range it must lie in, so that a command can
refuse bad input before any measurement is spent on it.

- :func:`check_number` -- a value as a float if it is a finite number within its range;
- :func:`check_seed` -- a seed: an integer from 0 to :data:`MAX_SEED`;
- :func:`check_record` -- the samples of a record of a duration at a sample rate, refused
  if it is empty, longer than a run file holds or too large for the memory;
- :func:`check_memory` -- refuse an allocation larger than :data:`MAX_BYTES` or half the
  memory available now;
- :func:`memory_available` -- the memory available to a new allocation [bytes];
- :data:`MAX_SEED` -- the largest seed, as run files store it (int64);
- :data:`MAX_BYTES` -- the most memory any one record or array may take [bytes];
- :data:`BYTES_PER_SAMPLE` -- the memory a recorded sample takes, up to the saved file and
  its FRFs [bytes];
- :data:`MAX_RUN_SAMPLES` -- the longest record a command makes, and a run file may hold
  [samples];
- :exc:`LimitError` -- a value outside its range, or a size that will not fit in memory.
"""

from __future__ import annotations

import math
import os

from .errors import TmdError

__all__ = ["LimitError", "check_number", "check_seed", "check_memory", "check_record",
           "memory_available", "MAX_SEED", "MAX_BYTES", "BYTES_PER_SAMPLE",
           "MAX_RUN_SAMPLES"]

#: Seeds are stored in run files as int64: 0 <= seed <= MAX_SEED.
MAX_SEED = 2**63 - 1
#: The most memory any one record or array may take [bytes], whatever the machine has.
MAX_BYTES = 16 * 2**30
#: The longest record a command makes, and a run file may hold [samples]: 2**24, 2.3 hours
#: at 2048 Hz (its ten channels decode to 1.3 GB when the run is read back).
MAX_RUN_SAMPLES = 2**24
#: Memory a recorded sample takes from the excitation to the saved file and its FRFs
#: [bytes]: `tmd identify frf --no-rrd` on the virtual rig peaked at 595 MB for 1200 s
#: and 1213 MB for 3600 s, 126 bytes a sample; 192 (24 float64) leaves room for the
#: viewing copy.
BYTES_PER_SAMPLE = 8 * 24


class LimitError(TmdError, ValueError):
    """A value outside its range, or a size that will not fit in memory."""


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def check_number(name: str, value, lo=None, hi=None, *, unit: str = "", lo_open: bool = False,
                 hi_open: bool = False, why: str = "") -> float:
    """`value` as a float if it is a finite number within [lo, hi] (an open end with
    `lo_open`/`hi_open`; None: unbounded); otherwise :class:`LimitError` naming `name`,
    the value, the range and `why`.

    Parameters
    ----------
    name : str
        The quantity's name in the message (an option, ``"--plant-spread"``).
    value : object
        The value to check; anything ``float()`` takes.
    lo, hi : float, optional
        The bounds; None leaves that end unbounded.
    unit : str, optional
        The unit, shown after the value and the bounds.
    lo_open, hi_open : bool, optional
        Exclude that bound itself.
    why : str, optional
        Why the range is what it is, appended to the message.

    Returns
    -------
    float
        ``float(value)``.

    Raises
    ------
    LimitError
        If `value` is not a number, not finite, or out of range.

    Examples
    --------
    >>> check_number("--rms", "0.5", 0.0, 10.0, unit="V", lo_open=True)
    0.5
    """
    u = f" {unit}" if unit else ""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise LimitError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise LimitError(f"{name} must be finite, got {value!r}")
    low_bad = lo is not None and (v <= lo if lo_open else v < lo)
    high_bad = hi is not None and (v >= hi if hi_open else v > hi)
    if low_bad or high_bad:
        if lo is not None and hi is not None:
            rng = (f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
                   f"{u}")
            what = f"within {rng}"
        elif lo is not None:
            what = ("positive" if lo == 0 and lo_open else
                    "non-negative" if lo == 0 else
                    f"{'above' if lo_open else 'at least'} {_fmt(lo)}{u}")
        else:
            what = f"{'below' if hi_open else 'at most'} {_fmt(hi)}{u}"
        raise LimitError(f"{name} must be {what}, got {_fmt(v)}{u}" + (f": {why}" if why else ""))
    return v


def check_seed(name: str, value) -> int:
    """A seed: an integer from 0 to :data:`MAX_SEED` (run files store it as int64).

    Parameters
    ----------
    name : str
        The seed's name in the message (``"--seed"``).
    value : object
        The value to check: an int (a bool is refused).

    Returns
    -------
    int
        `value`.

    Raises
    ------
    LimitError
        If `value` is not such an integer.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise LimitError(f"{name} must be an integer from 0 to 2**63 - 1, got {value!r}")
    return value


def memory_available() -> int:
    """Memory available to a new allocation [bytes]: MemAvailable of /proc/meminfo,
    else the free physical pages.

    Returns
    -------
    int
        The memory [bytes]; :data:`MAX_BYTES` where neither can be read.
    """
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return MAX_BYTES


def check_memory(nbytes: float, what: str) -> None:
    """Refuse `what` if its `nbytes` exceed :data:`MAX_BYTES` or half the memory
    available now, before anything is allocated.

    Parameters
    ----------
    nbytes : float
        The memory it will need [bytes].
    what : str
        What needs it, for the message.

    Raises
    ------
    LimitError
        If `nbytes` is not finite or more than allowed.
    """
    allowed = min(MAX_BYTES, memory_available() // 2)
    if not math.isfinite(nbytes):
        raise LimitError(f"{what} needs more memory than any machine has")
    if nbytes > allowed:
        raise LimitError(f"{what} needs about {nbytes / 2**30:.3g} GiB, more than the "
                         f"{allowed / 2**30:.3g} GiB allowed (half the memory available, at "
                         f"most {MAX_BYTES / 2**30:g} GiB)")


def check_record(duration: float, fs: float, what: str = "the record") -> int:
    """The samples of a record of `duration` seconds at `fs` [Hz], refused before
    anything is allocated if it is not positive, holds no sample, is longer than a
    run file holds (:data:`MAX_RUN_SAMPLES`) or will not fit in memory
    (:data:`BYTES_PER_SAMPLE` a sample, :func:`check_memory`); `what` names it in the
    message.

    Parameters
    ----------
    duration : float
        Length of the record [s].
    fs : float
        Sample rate [Hz].
    what : str, optional
        The record's name in the messages.

    Returns
    -------
    int
        The number of samples, ``round(duration * fs)``.

    Raises
    ------
    LimitError
        If the record is refused.
    """
    if not duration > 0:
        raise LimitError(f"the record length must be positive, got {duration!r} s")
    samples = duration * fs
    if samples > MAX_RUN_SAMPLES:
        raise LimitError(f"{what} of {duration:g} s is {samples:.4g} samples at {fs:g} Hz, more "
                         f"than the {MAX_RUN_SAMPLES} a run file holds "
                         f"({MAX_RUN_SAMPLES / fs:.0f} s)")
    check_memory(samples * BYTES_PER_SAMPLE,
                 f"{what} of {duration:g} s ({samples:.4g} samples at {fs:g} Hz)")
    n = int(round(samples))
    if n < 1:
        raise LimitError(f"{what}: {duration:g} s at {fs:g} Hz is less than one sample")
    return n
