"""Poles, zeros, resonances and anti-resonances of a SISO system, in Hz.

- :func:`modes` -- the poles, zeros and modal frequencies [Hz] and damping of a SISO
  system, as :class:`Modes`;
- :class:`Modes` -- modal data: natural frequencies, damping ratios, resonances and
  anti-resonances;
- :func:`setup_system` -- the transfer theta1/U of one of the rig's configurations;
- :data:`SETUPS` -- the configurations :func:`setup_system` knows, with the transfer it
  returns.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from . import models
from .errors import InputError
from .params import RigParams
from .vocabulary import SETUPS

if TYPE_CHECKING:
    import control as ct

__all__ = ["Modes", "modes", "setup_system", "SETUPS"]



@dataclasses.dataclass(frozen=True)
class Modes:
    """Modal data of a SISO system.

    Attributes
    ----------
    poles_hz, zeros_hz : list of float
        Natural frequencies ``abs(p) / (2 pi)`` [Hz], one per real root or per
        complex-conjugate pair, ascending.
    damping : list of float or None
        Damping ratio of each entry of `poles_hz`; None for a pole at the
        origin (a rigid-body mode), where it is undefined.
    resonance_hz, antiresonance_hz : list of float
        Natural frequencies of the complex pole pairs and zero pairs [Hz].
    """

    poles_hz: list
    zeros_hz: list
    damping: list
    resonance_hz: list
    antiresonance_hz: list

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _roots_by_frequency(roots: np.ndarray, origin: float):
    """Roots at the origin (as 0) and upper-half-plane roots (one per conjugate
    pair), sorted by |root|."""
    at_origin = [0j for r in roots if abs(r) < origin]
    others = [r for r in roots if abs(r) >= origin and r.imag >= -1e-12 * abs(r)]
    return at_origin + sorted(others, key=lambda r: (abs(r), r.imag))


def modes(sys: ct.LTI) -> Modes:
    """Poles, zeros and modal frequencies of the SISO system `sys`.

    Parameters
    ----------
    sys : control.LTI
        Continuous-time SISO system.

    Returns
    -------
    Modes
    """
    if not sys.issiso():
        raise InputError(f"modes needs a SISO system, got {sys.ninputs} inputs and {sys.noutputs} outputs")
    import control as ct  # at first use: python-control takes ~1 s to import

    poles = np.asarray(ct.poles(sys), dtype=complex)
    zeros = np.asarray(ct.zeros(sys), dtype=complex)
    scale = max(np.max(np.abs(poles), initial=0.0), np.max(np.abs(zeros), initial=0.0), 1.0)
    origin = 1e-7 * scale
    poles_hz, damping, res = [], [], []
    for p in _roots_by_frequency(poles, origin):
        wn = abs(p)
        if wn < origin:
            poles_hz.append(0.0)
            damping.append(None)
            continue
        poles_hz.append(wn / (2 * math.pi))
        damping.append(-p.real / wn)
        if abs(p.imag) > 1e-9 * wn:
            res.append(wn / (2 * math.pi))
    zeros_hz, anti = [], []
    for z in _roots_by_frequency(zeros, origin):
        wn = abs(z)
        zeros_hz.append(0.0 if wn < origin else wn / (2 * math.pi))
        if wn >= origin and abs(z.imag) > 1e-9 * wn:
            anti.append(wn / (2 * math.pi))
    plain = [[None if v is None else float(v) for v in values]  # print as numbers
             for values in (poles_hz, zeros_hz, damping, res, anti)]
    return Modes(*plain)


def setup_system(params: RigParams, setup: str) -> ct.LTI:
    """The SISO transfer theta1/U of one of :data:`SETUPS`.

    Parameters
    ----------
    params : RigParams
        The rig.
    setup : {"pato", "payload", "tmd"}
        Which configuration: :func:`tmd.models.pato_system`,
        :func:`tmd.models.payload_process_sensitivity` or :func:`tmd.models.tmd_system`.

    Returns
    -------
    control.LTI
        From U [V] to theta1 [rad]: a state-space system for ``"pato"`` and ``"tmd"``, a
        transfer function for ``"payload"``.

    Raises
    ------
    ValueError
        If `setup` is none of :data:`SETUPS`.
    """
    if setup == "pato":
        return models.pato_system(params)[0, 0]
    if setup == "payload":
        return models.payload_process_sensitivity(params)
    if setup == "tmd":
        return models.tmd_system(params)[0, 0]
    raise InputError(f"unknown setup {setup!r}; expected one of {', '.join(SETUPS)}")
