"""How a run is refused or ended early."""

from __future__ import annotations

from ..errors import TmdError

__all__ = ["EndRun", "RigLimitError"]


class EndRun(Exception):
    """Raised by a controller to end a run normally before its planned length (a tuner
    that is done): the outputs are ramped to 0 V and the run is kept, not aborted."""


class RigLimitError(TmdError, ValueError):
    """An experiment asks for more than the rig can do, or for what no rig can do (a
    gain that is NaN or infinite); checked before it runs."""
