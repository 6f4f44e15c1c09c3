"""The ``tmd`` program's first lines: SIGINT, SIGTERM and SIGHUP are taken in hand
before the command line's modules are imported, so that a signal at start-up ends
the program with one line and 128 + n, never a traceback or a silent kill (only the
interpreter's own start, before this file, is out of reach)."""

import signal
import sys


def _early(signum, frame):
    raise KeyboardInterrupt if signum == signal.SIGINT else SystemExit(128 + signum)


def main() -> int:
    """Import the command line and run it (:func:`tmd.cli.main`, which puts its own
    handlers in for the command and these back after)."""
    old = {s: signal.signal(s, _early) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        try:
            from .cli import main as run
        except KeyboardInterrupt:
            print("tmd: interrupted by Ctrl-C (SIGINT) while starting; nothing was recorded",
                  file=sys.stderr)
            return 128 + signal.SIGINT
        except SystemExit as exc:
            print(f"tmd: stopped by {signal.Signals(exc.code - 128).name} while starting; "
                  f"nothing was recorded", file=sys.stderr)
            return exc.code
        return run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
