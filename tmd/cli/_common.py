"""What the commands share: the parser class, option groups, the checks of a physical
option. Light to import: nothing here loads numpy, scipy, python-control or Rerun."""

from __future__ import annotations

import argparse
import re
import sys

from ..limits import LimitError, check_number
from ..params import DEFAULT_DIR, plausible_range

# argparse takes '-1e1', '-1E-3', '-inf' and '-nan' for options, since its own pattern
# of a negative number (Python 3.11: '^-\d+$|^-\d*\.\d+$') has no exponent.
_NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^-(?:inf|infinity|nan)$",
                              re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """argparse that reads negative numbers in every float form as values, and ends
    with one ``tmd: error: ...`` line (exit status 2) like the commands' own errors."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(2, f"tmd: error: {message} (see '{self.prog} --help')\n")


def check_plausible(option: str, value, unit: str, lo_open: bool = False):
    """A value of a physical option within the plausible range of its unit (the range
    a parameter file's value of that unit must lie in, tmd.params.PLAUSIBLE)."""
    if value is None:
        return None
    lo, hi = plausible_range(unit)
    return check_number(option, value, lo, hi, unit=unit, lo_open=lo_open)


def not_for(args, options: dict, what: str) -> None:
    """Refuse the options given (attribute -> option) that do not apply to `what`."""
    given = [opt for attr, opt in options.items()
             if getattr(args, attr, None) is not None and getattr(args, attr) is not False]
    if given:
        raise LimitError(f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply "
                         f"to {what}")


def fmt(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def add_params(p: argparse.ArgumentParser, help: str | None = None) -> None:
    """The ``--params DIR`` every command that reads the rig's parameters takes."""
    p.add_argument("--params", default=DEFAULT_DIR, metavar="DIR",
                   help=help or f"parameter directory (default: {DEFAULT_DIR})")


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", required=True, metavar="OUT", help="output file ('-': stdout)")


def rt_options(p: argparse.ArgumentParser, which: str = "") -> None:
    p.add_argument("--rt", action="store_true",
                   help=f"{which}run the cycle thread under SCHED_FIFO (root or CAP_SYS_NICE), "
                   "as SOEM's ebox example does")
    p.add_argument("--rt-priority", type=int, default=40, metavar="P",
                   help="SCHED_FIFO priority with --rt (40; keep below 50)")
    p.add_argument("--rt-cpu", type=int, metavar="N",
                   help="with --rt, pin the cycle thread to CPU N (one kept free: isolcpus=)")


def plant_options(p: argparse.ArgumentParser) -> None:
    """``--plant DIR``, ``--plant-spread S``, ``--plant-seed N``: the virtual rig's own
    plant (tmd.plant), apart from the files the model, the twin and the safety read."""
    p.add_argument("--plant", metavar="DIR",
                   help="the virtual rig's own parameter files (default: --params); the "
                   "model, the tuner's twin and the safety check still read --params")
    p.add_argument("--plant-spread", type=float, metavar="S",
                   help="a virtual rig drawn about the plant's files: every inertia, the "
                   "rod's stiffness, the torque constant, the encoder resonance and the "
                   "actuator's zero times a factor uniform in [1-S, 1+S] (0 < S <= 0.5), the "
                   "rod's damping d2 log-uniform over a decade; the run and the JSON record "
                   "the plant")
    p.add_argument("--plant-seed", type=int, metavar="N",
                   help="seed of the plant's draw (default 0; needs --plant-spread)")


def rig_options() -> argparse.ArgumentParser:
    """The options of every command that records a run on a rig (identify, tune): the
    fields of :class:`tmd.recording.RigOptions`."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--ifname", metavar="IF", help="--rig ebox: the E/BOX's network interface")
    p.add_argument("--emulate", action="store_true",
                   help="--rig ebox: the emulated E/BOX (bytes over the virtual rig)")
    p.add_argument("--recover", action="store_true",
                   help="--rig ebox: when the box leaves OP, acknowledge and bring it back "
                   "(default: stop the run with 0 V on the outputs)")
    rt_options(p, "--rig ebox: ")
    add_params(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the excitation and the noise")
    p.add_argument("--ideal", action="store_true",
                   help="switch the rig's non-idealities off (the rod's damping stays)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the virtual rig to the sample rate (default: as fast as it runs)")
    p.add_argument("--runs", default="data/runs", metavar="DIR",
                   help="where the run file goes (default data/runs); checked writable and "
                   "with room for the run before it starts")
    plant_options(p)
    p.add_argument("--no-rrd", action="store_true", help="do not write the .rrd for the viewer")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run file of the same name (default: a recording never "
                   "replaces another; it gets the next free name, NAME-2.h5, ...)")
    return p
