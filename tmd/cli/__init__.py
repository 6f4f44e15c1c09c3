"""The ``tmd`` command line: it only parses, and each command is one call into the
library with its settings.

Each command lives in its own module (:data:`COMMANDS`) with its parser
(``register``) beside the call that runs it; the modules import nothing heavy at
the top, so ``tmd --help``, ``tmd CMD --help`` and an argument error answer without
loading numpy, python-control, numba or Rerun. What stops a command:

- an error of the library (:class:`tmd.errors.TmdError`) or of the system
  (OSError): one line ``tmd: error: ...``, exit status 2;
- Ctrl-C outside a recording: one line, exit status 130; SIGTERM and SIGHUP
  likewise, 143 and 129 (a file being written is removed on the way out);
- inside a recording (:mod:`tmd.recording`) a signal stops the run, which is kept.
"""

from __future__ import annotations

import importlib
import signal
import sys

from ..errors import Stopped, TmdError
from ._common import Parser, rig_options

__all__ = ["main", "build_parser", "COMMANDS"]

#: The commands, in the order ``tmd --help`` lists them: module names of this package.
COMMANDS = ("modes", "study", "tune", "identify", "ebox", "view")


def build_parser() -> Parser:
    parser = Parser(
        prog="tmd",
        description="Self-tuning active tuned-mass-damper: models, identification and tuning "
        "of a two-inertia rig.",
        epilog="Exit status: 0 done; 1 a run aborted or not valid; 2 bad input or a failure "
        "(one line 'tmd: error: ...'); tmd tune: its stop reasons 3-9 (tmd tune --help); "
        "128 + n after signal n (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP).",
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"tmd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    shared = {"rig": rig_options()}
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub, shared)
    return parser


class _Signals:
    """main's handlers of SIGINT, SIGTERM and SIGHUP outside a recording: the first
    signal raises where the process is (KeyboardInterrupt, :class:`Stopped`), so that a
    file being written is removed on the way out; later ones are only noted (a second
    Ctrl-C while the first is handled gave a traceback)."""

    HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self):
        self.got: int | None = None

    def __call__(self, signum, frame):
        if self.got is not None:
            return
        self.got = signum
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Stopped(signum, signal.Signals(signum).name)

    def install(self) -> dict:
        return {s: signal.signal(s, self) for s in self.HANDLED}


def _say(text: str) -> None:
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):  # the terminal went away (SIGHUP)
        pass


def _written() -> str:
    """What the last recording of this process wrote, for the line a signal ends with."""
    recording = sys.modules.get("tmd.recording")
    files = recording.Recording.written_last() if recording is not None else []
    return ("its files were written: " + ", ".join(map(str, files)) if files else
            "nothing was recorded")


def main(argv: list[str] | None = None) -> int:
    """Run ``tmd`` with `argv` (default: the process's arguments); the exit status."""
    signals, old = _Signals(), {}
    recording = sys.modules.get("tmd.recording")
    if recording is not None:  # a caller's earlier command is not this one's
        recording.Recording._last = None
    try:
        if _main_thread():
            old = signals.install()
        args = build_parser().parse_args(argv)
        code = _run(args)
        if signals.got is not None:  # it came as the command ended (and was swallowed)
            _say(f"tmd: {signal.Signals(signals.got).name} came as the command ended; "
                 f"{_written()}")
            return 128 + signals.got
        return code
    except KeyboardInterrupt:
        _say(f"tmd: interrupted by Ctrl-C (SIGINT); {_written()}")
        return 128 + signal.SIGINT
    except Stopped as exc:
        _say(f"tmd: {exc}; {_written()}")
        return 128 + exc.signum
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _run(args) -> int:
    from threadpoolctl import threadpool_limits

    try:
        # the studies and the tuner work on stacks of small matrices: a second BLAS
        # thread only slows them, and much so on a machine whose other core is busy
        with threadpool_limits(limits=1, user_api="blas"):
            return args.func(args)
    except (TmdError, OSError) as exc:
        _say(f"tmd: error: {exc}")
        return 2
