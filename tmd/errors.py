"""The one base of every error a ``tmd`` command reports in a line.

Each module raises its own error (:class:`tmd.params.ParamsError`,
:class:`tmd.runs.RunFileError`, :class:`tmd.limits.LimitError`...), each a
:class:`TmdError` as well as the built-in kind it is (ValueError, OSError,
RuntimeError): the command line catches this one class without importing the
modules that define the others, and a caller of the library can too.

- :exc:`TmdError` -- bad input, a file that cannot be read or written, a rig that
  refused: what ``tmd`` prints as ``tmd: error: ...`` with exit status 2;
- :exc:`InputError` -- bad input to a module without an error of its own (an unknown
  setup, configuration or protocol, a shape, a rate): a :class:`TmdError` and a
  ValueError;
- :exc:`Stopped` -- SIGTERM or SIGHUP outside a recording, raised where the process is
  (like KeyboardInterrupt for Ctrl-C).
"""

from __future__ import annotations

__all__ = ["TmdError", "InputError", "Stopped"]


class TmdError(Exception):
    """Bad input, a file that cannot be read or written, a rig that refused: what
    ``tmd`` prints as ``tmd: error: ...`` with exit status 2."""


class InputError(TmdError, ValueError):
    """Bad input to a module without an error of its own (:mod:`tmd.modes`,
    :mod:`tmd.simulate`, :mod:`tmd.virtual`): the message names what was wrong and what
    is valid."""


class Stopped(BaseException):
    """SIGTERM or SIGHUP outside a recording: raised where the process is, like
    KeyboardInterrupt for Ctrl-C, so that temporary files are removed on the way out
    (the exit status is 128 + `signum`)."""

    def __init__(self, signum: int, name: str):
        super().__init__(f"stopped by {name}")
        self.signum = signum
