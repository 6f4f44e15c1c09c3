"""The tuner's vocabulary: a gain set, a measurement, the checks of a frequency and a rod."""

from __future__ import annotations

import dataclasses
import math
import numbers

from ..errors import TmdError
from ..params import MODE_BAND, RigParams


class TuningError(TmdError, ValueError):
    """Bad input to the tuner (a frequency, a start point, a setting)."""


@dataclasses.dataclass(frozen=True)
class Point:
    """A set of TMD controller gains: Kp2 [V/rad], D2 [V s/rad]."""

    Kp2: float
    D2: float


@dataclasses.dataclass
class Measurement:
    """What one experiment returned.

    Attributes
    ----------
    point : Point
    J : float
        The criterion being maximized (NaN if the experiment was refused or failed);
        ``criteria["J"]`` is another quantity, the share dissipated in d2.
    rms_theta1 : float
        rms of the payload angle over the window [rad].
    seconds : float
        Rig time the experiment takes: settling plus the measuring window [s].
    criteria : dict
        Every criterion the experiment measured, by map key.
    refused : str
        Why the set was not commanded (the safety check), or "" if it ran.
    limit_fraction : float
        Share of the window's samples at the amplifiers' current limit.
    aborted : str
        Why the rig stopped before the experiment ended, or "".
    """

    point: Point
    J: float
    rms_theta1: float = math.nan
    seconds: float = 0.0
    criteria: dict = dataclasses.field(default_factory=dict)
    refused: str = ""
    limit_fraction: float = 0.0
    aborted: str = ""

    def __post_init__(self):
        # plain numbers (a criterion computed with numpy printed as np.float64(0.25))
        self.J, self.rms_theta1 = float(self.J), float(self.rms_theta1)
        self.criteria = {k: float(v) if isinstance(v, numbers.Real) and not isinstance(v, bool)
                         else v for k, v in self.criteria.items()}

    def as_dict(self) -> dict:
        return {"Kp2": self.point.Kp2, "D2": self.point.D2, "J": self.J,
                "rms_theta1": self.rms_theta1, "seconds": self.seconds,
                "refused": self.refused, "limit_fraction": self.limit_fraction,
                "aborted": self.aborted}


def check_frequency(freq: float, sample_rate: float) -> None:
    """A disturbance frequency must be positive and below the E-box's Nyquist frequency."""
    if not (isinstance(freq, (int, float)) and math.isfinite(freq) and freq > 0):
        raise TuningError(f"--freq: the disturbance frequency must be positive, got {freq!r} Hz")
    if freq < MODE_BAND[0]:
        raise TuningError(f"--freq: {freq:g} Hz lies below {MODE_BAND[0]:g} Hz, the lowest mode "
                          f"this toolkit resolves")
    if freq >= sample_rate / 2:
        raise TuningError(f"--freq: {freq:g} Hz is at or above the Nyquist frequency "
                          f"{sample_rate / 2:g} Hz of the E-box")


def check_rod(params: RigParams, k_rod: float | None, d2: float | None) -> tuple[float, float]:
    """The rod stiffness [N m/rad] and damping [N m s/rad] to tune with: the given values,
    checked, or tmd.toml's.

    k_rod must be finite and positive, within a factor 10 of the parameter file's (a
    different rod belongs in its own parameter directory), with the TMD's natural
    frequency sqrt(k_rod / I2) below the E-box's Nyquist frequency; d2 finite, at
    least 0 and at most the rod's critical damping 2 sqrt(k_rod I2).

    Parameters
    ----------
    params : RigParams
    k_rod : float or None
        Rod stiffness [N m/rad]; None: tmd.toml's.
    d2 : float or None
        Rod damping [N m s/rad]; None: tmd.toml's.

    Returns
    -------
    k_rod, d2 : float
        [N m/rad], [N m s/rad].

    Raises
    ------
    TuningError
        Naming the option (--k-rod, --d2) and the range it must lie in.
    """
    t = params.tmd
    if k_rod is not None:
        k = float(k_rod)
        if not (math.isfinite(k) and k > 0):
            raise TuningError(f"--k-rod: the rod stiffness must be a positive number of "
                              f"N m/rad, got {k_rod!r}")
        if not t.k_rod / 10 <= k <= 10 * t.k_rod:
            raise TuningError(f"--k-rod: {k:g} N m/rad is more than a factor 10 from the "
                              f"parameter file's {t.k_rod:g} N m/rad; a different rod belongs "
                              f"in its own parameter directory (--params DIR)")
        f_n = math.sqrt(k / t.I2) / (2 * math.pi)
        if f_n >= params.ebox.sample_rate / 2:
            raise TuningError(f"--k-rod: {k:g} N m/rad puts the TMD's natural frequency at "
                              f"{f_n:.4g} Hz, beyond the E-box's Nyquist frequency")
    k = t.k_rod if k_rod is None else float(k_rod)
    if d2 is not None:
        d = float(d2)
        crit = 2 * math.sqrt(k * t.I2)
        if not (math.isfinite(d) and d >= 0):
            raise TuningError(f"--d2: the rod damping must be a number of N m s/rad, 0 or "
                              f"more, got {d2!r}")
        if d > crit:
            raise TuningError(f"--d2: {d:g} N m s/rad is beyond the rod's critical damping "
                              f"{crit:.3g} N m s/rad (2 sqrt(k_rod I2)); the identified rod "
                              f"damping is {t.d2:g}")
    return k, (t.d2 if d2 is None else float(d2))
