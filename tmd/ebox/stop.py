"""Stop requests: Ctrl-C (SIGINT), SIGTERM and SIGHUP (a closed terminal, a dropped ssh
session) become one request that every running loop obeys the same way as a fault:
outputs ramped to 0 V at the cycle rate, the run kept and marked aborted with the
reason.

A signal is delivered to the main thread, while the loop may run on another
(paced loops always do); raising KeyboardInterrupt there would leave the loop
cycling, or interrupt it at an arbitrary point. :func:`stop_on_signals` installs
handlers that only set :data:`STOP`; the loop polls it once a cycle. The
`escape`-th Ctrl-C (the third by default; :class:`tmd.recording.Recording` the fifth
while the experiment runs and never while its files are written) restores Python's
own handler and raises KeyboardInterrupt, for a process that hangs elsewhere.
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["StopRequest", "STOP", "stop_on_signals", "exit_status"]

SIGNAL_NAMES = {signal.SIGINT: "Ctrl-C (SIGINT)", signal.SIGTERM: "SIGTERM",
                signal.SIGHUP: "SIGHUP (the terminal closed)"}


class StopRequest:
    """A request to stop, with its reason; thread-safe, set once until cleared."""

    def __init__(self):
        self._event = threading.Event()
        self._lock = threading.Lock()
        self.reason = ""
        self.signum: int | None = None
        #: Ctrl-C presses after which the handler raises KeyboardInterrupt (None: never).
        self.escape: int | None = 3

    def request(self, reason: str, signum: int | None = None) -> None:
        with self._lock:
            if not self._event.is_set():
                self.reason, self.signum = reason, signum
                self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)

    def clear(self) -> None:
        with self._lock:
            self._event.clear()
            self.reason, self.signum = "", None

    def disarm(self) -> None:
        """No loop stops on this request any more, but its reason and signal stay, for
        :func:`exit_status` (what :func:`stop_on_signals` does on leaving)."""
        with self._lock:
            self._event.clear()


#: The process's stop request: signals are the process's, so is this. Every loop
#: (:meth:`tmd.ebox.EBox.run`) obeys it; :func:`stop_on_signals` sets it.
STOP = StopRequest()


@contextlib.contextmanager
def stop_on_signals(stop: StopRequest = STOP, escape: int | None = 3):
    """While inside, SIGINT, SIGTERM and SIGHUP set `stop` instead of raising or ending
    the process (the `escape`-th SIGINT raises KeyboardInterrupt; ``stop.escape`` may
    change it inside); the previous handlers come back on leaving, and `stop` is disarmed
    (:meth:`StopRequest.disarm`): a signal stops the runs inside, not a later run of
    the same process (a notebook's, a test's), while :func:`exit_status` still
    reads which signal came. Outside the main thread (where handlers cannot be
    installed) it does nothing but yield `stop`.

    Parameters
    ----------
    stop : StopRequest, optional
        The request the signals set (default the process's, :data:`STOP`).
    escape : int or None, optional
        The SIGINT that raises KeyboardInterrupt (None: none does).

    Yields
    ------
    StopRequest
        `stop`.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    presses = {"n": 0}

    def handler(signum, frame):
        presses["n"] += 1
        if signum == signal.SIGINT and stop.escape is not None and presses["n"] >= stop.escape:
            signal.signal(signal.SIGINT, signal.default_int_handler)
            raise KeyboardInterrupt
        stop.request(f"interrupted by {SIGNAL_NAMES.get(signum, f'signal {signum}')}", signum)

    stop.clear()
    stop.escape = escape
    old = {s: signal.signal(s, handler) for s in SIGNAL_NAMES}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        stop.escape = 3
        stop.disarm()


def exit_status(stop: StopRequest = STOP, failed: bool = False) -> int:
    """The exit status of a command that ran a loop: 128 + the signal's number after
    a signal (the shell's convention: 130 for SIGINT, 143 for SIGTERM), 1 when the run
    was aborted or is not valid, else 0.

    Parameters
    ----------
    stop : StopRequest, optional
        The request whose signal counts (default the process's, :data:`STOP`).
    failed : bool, optional
        The run was aborted or is not valid.

    Returns
    -------
    int
    """
    if stop.signum is not None:
        return 128 + int(stop.signum)
    return 1 if failed else 0
