"""Self-tuning of the active TMD: one tuner over an experiment (chapter 4).

The tuner changes the TMD controller's gains (Kp2 [V/rad], D2 [V s/rad]) so
that an energy criterion is maximal. It sees the system only through
*experiments*: given a set of gains, an experiment returns the criterion
measured with them (and rms theta1, and the time it took). Two kinds:

- :class:`ModelExperiment` -- the closed-form simulation of :mod:`tmd.study`
  under a named :class:`~tmd.simulate.Protocol` (each experiment a run from
  rest, as the thesis's Simulink runs were);
- :class:`RigExperiment` -- any E-box backend (the virtual rig, the emulated
  or the real E/BOX): the loop keeps running while the gains change; after
  each change the tuner waits for the transient to decay and then measures
  over a window (:mod:`tmd.tuning_rig`).

The update laws are generators (:func:`thesis_law`, :func:`newton_law`): they
yield the gain sets they want measured and receive the measurements, so the
same law runs on any experiment. :class:`Safety` checks every set before it
is commanded, at every corner of a box of model error (:class:`Uncertainty`:
I2 and k_rod +-10 %, the gain +-5 %, one more sample of delay): the effective
stiffness must stay positive (above a margin at the files' values), the
sampled closed loop with the E-box's delay must let a transient decay to 1 %
within 2 s, and the amplifiers stay out of their current limit at the present
disturbance. A maximum outside the safe set ends the Newton tuner on its edge
with the stop reason "boundary" and the active constraint named; each stop
reason has an exit status of ``tmd tune`` (:data:`EXIT_CODES`), 0 only for
"converged". ``criterion="isolation"`` tunes for the least payload motion.

The printed law (4.3)-(4.10) reduces, for each parameter, to
``x <- x - gamma J / J'``: a damped Newton step toward a *zero* of J (book,
Findings: the printed update law steps toward J = 0). It is implemented as
printed. :func:`newton_law` is a sound maximizer beside it: Newton on a local
quadratic model from central differences, in a trust region.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Generator

import numpy as np

from . import models, study
from .params import RigParams
from .simulate import Protocol, discretize, steady_state, tmd_matrices

__all__ = [
    "TuningError",
    "Point",
    "Measurement",
    "Safety",
    "ModelExperiment",
    "WhiteNoiseExperiment",
    "ThesisSettings",
    "NewtonSettings",
    "thesis_law",
    "newton_law",
    "METHODS",
    "TuneResult",
    "tune",
    "default_start",
    "absorber_point",
    "d2_floor",
    "check_rod",
    "sampled_closed_loop",
    "decay_rate",
    "settle_time",
    "Uncertainty",
    "CONSTRAINTS",
    "EXIT_CODES",
    "ISOLATION_KEY",
    "CRITERIA",
]


class TuningError(ValueError):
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
        The criterion being maximized (NaN if the experiment was refused or failed).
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

    def as_dict(self) -> dict:
        return {"Kp2": self.point.Kp2, "D2": self.point.D2, "J": self.J,
                "rms_theta1": self.rms_theta1, "seconds": self.seconds,
                "refused": self.refused, "limit_fraction": self.limit_fraction,
                "aborted": self.aborted}


def check_frequency(freq: float, sample_rate: float) -> None:
    """A disturbance frequency must be positive and below the E-box's Nyquist frequency."""
    if not (isinstance(freq, (int, float)) and math.isfinite(freq) and freq > 0):
        raise TuningError(f"--freq: the disturbance frequency must be positive, got {freq!r} Hz")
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


# ---------------------------------------------------------------------- safety


def sampled_closed_loop(params: RigParams, Kp2, D2, *, K1=None, D1=None, k_rod=None, d2=None,
                        I2=None, gain=None, delay: int = 1) -> np.ndarray:
    """The closed loop as the E-box runs it, sampled: its transition matrix.

    The mechanics (I1, I2 on the rod, no spring to ground: the payload's
    stiffness and damping are made by its PD controller K1, D1) are held over
    each sample (exact zero-order hold); both PD controllers take the
    derivative by a backward difference, as :func:`tmd.ebox.pd_controller`
    does, and the outputs computed at sample k are applied from sample
    k + `delay` on (the E-box's computation delay is one sample). Kp2 and D2
    may be arrays (broadcast); `gain` is the torque per DAC volt, ampl Ke
    [N m/V] (default from the parameters).

    Returns
    -------
    ndarray, shape (..., 6 + 2 delay, 6 + 2 delay)
        State ``[theta1, theta2, omega1, omega2, theta1[k-1], e[k-1],
        u[k-1], ..., u[k-delay]]`` (u the two DAC outputs); the loop is stable
        when every eigenvalue lies inside the unit circle.
    """
    pl = params.payload
    mech = _held_mechanics(params, k_rod=k_rod, d2=d2, I2=I2, gain=gain)
    return _close_loop(mech, Kp2, D2, pl.K1 if K1 is None else K1, pl.D1 if D1 is None else D1,
                       float(params.ebox.sample_rate), delay)


def _held_mechanics(params: RigParams, *, k_rod=None, d2=None, I2=None, gain=None):
    """The mechanics from the two DAC voltages, held over a sample: (Ad, Bd)."""
    t = params.tmd
    g = params.gain if gain is None else gain
    k_rod = t.k_rod if k_rod is None else k_rod
    d2 = t.d2 if d2 is None else d2
    I2 = t.I2 if I2 is None else I2
    A, _ = tmd_matrices(t.I1, I2, 0.0, 0.0, k_rod, d2)
    B = np.zeros((4, 2))
    B[2, 0], B[3, 1] = g / t.I1, g / I2  # DAC volts to angular accelerations
    return discretize(A, B, 1.0 / float(params.ebox.sample_rate))


def _close_loop(mech, Kp2, D2, K1, D1, fs, delay):
    """The sampled closed loop of :func:`sampled_closed_loop` over held mechanics `mech`."""
    Ad, Bd = mech
    delay = int(delay)
    if delay < 0:
        raise TuningError(f"the computation delay must be 0 or more samples, got {delay}")
    Kp2, D2 = np.broadcast_arrays(np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float))
    shape = Kp2.shape
    # u = Cx x + Cp [theta1_prev, e_prev]
    Cx = np.zeros(shape + (2, 4))
    Cx[..., 0, 0] = -(K1 + D1 * fs)
    Cx[..., 1, 0] = Kp2 + D2 * fs
    Cx[..., 1, 1] = -(Kp2 + D2 * fs)
    Cp = np.zeros(shape + (2, 2))
    Cp[..., 0, 0] = D1 * fs
    Cp[..., 1, 1] = -D2 * fs
    Sx = np.array([[1.0, 0, 0, 0], [1.0, -1.0, 0, 0]])  # theta1 and e of the state
    if delay == 0:
        M = np.zeros(shape + (6, 6))
        M[..., :4, :4] = Ad + Bd @ Cx
        M[..., :4, 4:] = Bd @ Cp
        M[..., 4:, :4] = Sx
        return M
    n = 6 + 2 * delay
    M = np.zeros(shape + (n, n))
    M[..., :4, :4] = Ad
    M[..., :4, n - 2:] = Bd  # the oldest output acts now
    M[..., 4:6, :4] = Sx
    M[..., 6:8, :4] = Cx  # the newest output
    M[..., 6:8, 4:6] = Cp
    for j in range(1, delay):  # the outputs shift one place a sample
        M[..., 6 + 2 * j:8 + 2 * j, 4 + 2 * j:6 + 2 * j] = np.eye(2)
    return M


def decay_rate(M: np.ndarray, sample_rate: float) -> np.ndarray:
    """The slowest decay rate of a sampled loop of transition matrix `M` [1/s]:
    ``-ln(rho) fs`` with rho its spectral radius (negative when it grows)."""
    rho = np.max(np.abs(np.linalg.eigvals(M)), axis=-1)
    with np.errstate(divide="ignore"):
        return -np.log(rho) * sample_rate


def settle_time(params: RigParams, Kp2: float, D2: float, *, k_rod=None, d2=None, I2=None,
                decay: float = 0.01, delay: int = 1) -> float:
    """Time for the slowest mode of the sampled closed loop to decay to `decay` [s].

    The loop as the E-box runs it (:func:`sampled_closed_loop`, with its
    computation delay of `delay` samples): ``ln(1/decay) / sigma`` with sigma
    its slowest decay rate (:func:`decay_rate`). Infinite when a mode does not
    decay. (The continuous model's slowest mode decays several times faster
    than the sampled loop's where the delay takes damping out.)
    """
    M = sampled_closed_loop(params, Kp2, D2, k_rod=k_rod, d2=d2, I2=I2, delay=delay)
    sigma = float(decay_rate(M, float(params.ebox.sample_rate)))
    return math.inf if not sigma > 0 else math.log(1.0 / decay) / sigma


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """How far the true rig may be from its parameter files: a box the safety check
    covers at its corners.

    Attributes
    ----------
    I2, k_rod, gain : float
        Relative half-widths of the TMD inertia, the rod stiffness and the torque
        per DAC volt (amplifier gain times torque constant): the true value lies
        within ``(1 -+ share)`` times the file's.
    extra_delay : int
        Samples of computation delay the rig may add to the E-box's.
    """

    I2: float = 0.10
    k_rod: float = 0.10
    gain: float = 0.05
    extra_delay: int = 1

    def __post_init__(self):
        for name in ("I2", "k_rod", "gain"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v < 1):
                raise TuningError(f"uncertainty of {name}: a share between 0 and 1, got {v!r}")
        if not (isinstance(self.extra_delay, int) and 0 <= self.extra_delay <= 8):
            raise TuningError(f"uncertainty: extra delay 0 to 8 samples, got "
                              f"{self.extra_delay!r}")

    @classmethod
    def none(cls) -> "Uncertainty":
        """The parameter files taken as exact."""
        return cls(0.0, 0.0, 0.0, 0)

    def corners(self) -> list[tuple[float, float, float, int]]:
        """Factors (I2, k_rod, gain) and the extra delay at each corner of the box
        (the nominal rig first); a width of 0 gives one value."""
        def sides(w):
            return (1.0,) if w == 0 else (1.0 - w, 1.0 + w)
        out = [(1.0, 1.0, 1.0, 0)]
        for dl in sorted({0, self.extra_delay}):
            for a in sides(self.I2):
                for b in sides(self.k_rod):
                    for c in sides(self.gain):
                        if (a, b, c, dl) != out[0]:
                            out.append((a, b, c, dl))
        return out

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: The constraints :class:`Safety` checks, in the order it reports them.
CONSTRAINTS = ("stiffness", "sampled-loop", "current")


class Safety:
    """Checks a gain set before it is commanded, over a box of model uncertainty.

    A set is admitted when, at every corner of `uncertainty` (the TMD inertia,
    the rod stiffness and the gain per volt off by their shares, and the delay
    one sample longer):

    - ``stiffness``: the effective stiffness k_rod + Kp2 ampl Ke stays positive
      (and, at the files' values, at least `stiffness_margin` times the tuned
      stiffness I2 (2 pi freq)^2);
    - ``sampled-loop``: the sampled closed loop with the E-box's delay
      (:func:`sampled_closed_loop`) decays so that a transient falls to `decay`
      within `decay_time` seconds, i.e. its slowest decay rate is at least
      ``ln(1/decay) / decay_time`` (2.3 1/s by default);

    and, at the parameter files' values, ``current``: the steady-state peak of
    each DAC at the disturbance stays below `current_margin` of the drive limit.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    disturbance_V : float
        Amplitude of the disturbance on the payload's DAC [V]: the current
        check is made at it.
    stiffness_margin : float
        Share of the tuned stiffness (default 0.2: the TMD's anti-resonance at
        least 0.45 times the disturbance frequency).
    decay_time, decay : float
        A transient must decay to `decay` (1 %) within `decay_time` [s] (2 s).
    current_margin : float
        Share of the drive limit (:attr:`RigParams.drive_limit_V`) a DAC's peak may reach.
    delay : int
        Samples of computation delay of the E-box (1).
    uncertainty : Uncertainty
        The box of model error covered (default :class:`Uncertainty`: I2 and k_rod
        +-10 %, the gain +-5 %, one more sample of delay);
        :meth:`Uncertainty.none` trusts the files.
    k_rod, d2, I2 : float, optional
        The rod and TMD inertia (default from tmd.toml).
    """

    def __init__(self, params: RigParams, freq: float, disturbance_V: float, *,
                 stiffness_margin: float = 0.2, decay_time: float = 2.0, decay: float = 0.01,
                 current_margin: float = 0.8, delay: int = 1,
                 uncertainty: Uncertainty | None = None, k_rod=None, d2=None, I2=None):
        t = params.tmd
        self.params, self.freq = params, float(freq)
        self.k_rod = t.k_rod if k_rod is None else float(k_rod)
        self.d2 = t.d2 if d2 is None else float(d2)
        self.I2 = t.I2 if I2 is None else float(I2)
        self.disturbance_V = float(disturbance_V)
        if not (math.isfinite(decay_time) and decay_time > 0 and 0 < decay < 1):
            raise TuningError(f"the safety's decay: a transient to 0 < decay < 1 within a "
                              f"positive time; got {decay!r} within {decay_time!r} s")
        self.stiffness_margin, self.current_margin = stiffness_margin, current_margin
        self.decay_time, self.decay = float(decay_time), float(decay)
        self.delay = int(delay)
        self.uncertainty = Uncertainty() if uncertainty is None else uncertainty
        self.dac_limit = params.drive_limit_V
        self.k_tuned = self.I2 * (2 * math.pi * freq) ** 2
        self.k_min = stiffness_margin * self.k_tuned
        self._mechanics: dict = {}

    @property
    def min_decay_rate(self) -> float:
        """The slowest decay rate admitted [1/s]: ``ln(1/decay) / decay_time``."""
        return math.log(1.0 / self.decay) / self.decay_time

    def describe(self) -> dict:
        return {"stiffness_margin": self.stiffness_margin, "decay": self.decay,
                "decay_time_s": self.decay_time, "min_decay_rate": self.min_decay_rate,
                "current_margin": self.current_margin, "delay_samples": self.delay,
                "uncertainty": self.uncertainty.as_dict(), "k_rod": self.k_rod,
                "d2": self.d2, "I2": self.I2}

    def _continuous(self, Kp2, D2):
        t, pl, g = self.params.tmd, self.params.payload, self.params.gain
        return tmd_matrices(t.I1, self.I2, pl.K1 * g, pl.D1 * g, self.k_rod, self.d2,
                            np.asarray(Kp2) * g, np.asarray(D2) * g)

    def dac_peaks(self, Kp2, D2):
        """Steady-state peaks of DAC 1 (disturbance and payload PD) and DAC 2 (the TMD's PD)
        at the disturbance [V] (arrays broadcast)."""
        pl, g = self.params.payload, self.params.gain
        A, B = self._continuous(Kp2, D2)
        X = steady_state(A, B, 2 * math.pi * self.freq, amplitude=g * self.disturbance_V)
        u1 = self.disturbance_V - (pl.K1 * X[..., 0] + pl.D1 * X[..., 2])
        u2 = Kp2 * (X[..., 0] - X[..., 1]) + D2 * (X[..., 2] - X[..., 3])
        if np.ndim(u1) == 0:
            return float(abs(u1)), float(abs(u2))
        return np.abs(u1), np.abs(u2)

    def _evaluate(self, Kp2, D2):
        """Each constraint's margin (>= 0 admitted; arrays broadcast) and the details:
        the worst k_eff, decay rate and its corner, the DAC peaks."""
        Kp2, D2 = np.broadcast_arrays(np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float))
        finite = np.isfinite(Kp2) & np.isfinite(D2) & (D2 >= 0)
        kp, d = np.where(finite, Kp2, 0.0), np.where(finite, D2, 0.0)
        g, fs = self.params.gain, float(self.params.ebox.sample_rate)
        k_eff = np.full(kp.shape, np.inf)
        sigma = np.full(kp.shape, np.inf)
        worst = np.zeros(kp.shape, dtype=int)
        corners = self.uncertainty.corners()
        pl = self.params.payload
        for n, (fI, fk, fg, dl) in enumerate(corners):
            k_eff = np.minimum(k_eff, self.k_rod * fk + kp * g * fg)
            mech = self._mechanics.get((fI, fk, fg))
            if mech is None:  # held once per corner: only the gains change between checks
                mech = self._mechanics[fI, fk, fg] = _held_mechanics(
                    self.params, k_rod=self.k_rod * fk, d2=self.d2, I2=self.I2 * fI, gain=g * fg)
            M = _close_loop(mech, kp, d, pl.K1, pl.D1, fs, self.delay + dl)
            s = decay_rate(M, fs)
            worst = np.where(s < sigma, n, worst)
            sigma = np.minimum(sigma, s)
        u1, u2 = self.dac_peaks(kp, d)
        cap = self.current_margin * self.dac_limit
        k_nominal = self.k_rod + kp * g
        margins = {"stiffness": np.minimum(k_nominal - self.k_min, k_eff) / self.k_tuned,
                   "sampled-loop": sigma / self.min_decay_rate - 1.0,
                   "current": 1.0 - np.maximum(u1, u2) / cap}
        for k in margins:
            margins[k] = np.where(finite, margins[k], -np.inf)
        return margins, {"k_eff": k_nominal, "k_worst": k_eff, "sigma": sigma, "corner": worst, "u1": u1, "u2": u2,
                         "cap": cap, "corners": corners}

    def margins(self, point: "Point") -> dict:
        """Each constraint's margin at `point` (>= 0: admitted) by name (:data:`CONSTRAINTS`):
        stiffness as a share of the tuned stiffness, the decay rate's over the least
        admitted minus 1, the current's share of its cap left."""
        m, _ = self._evaluate(point.Kp2, point.D2)
        return {k: float(v) for k, v in m.items()}

    def safe(self, Kp2, D2) -> np.ndarray:
        """Which sets (arrays broadcast) pass :meth:`check`, all at once."""
        m, _ = self._evaluate(Kp2, D2)
        return (m["stiffness"] >= 0) & (m["sampled-loop"] >= 0) & (m["current"] >= 0)

    def violated(self, point: "Point") -> str:
        """The name of the first constraint `point` violates, or ''."""
        m = self.margins(point)
        return next((k for k in CONSTRAINTS if not m[k] >= 0), "")

    def check(self, point: "Point") -> str:
        """'' if `point` may be commanded, else why not."""
        Kp2, D2 = point.Kp2, point.D2
        if not (math.isfinite(Kp2) and math.isfinite(D2)):
            return f"not finite: Kp2 = {Kp2!r}, D2 = {D2!r}"
        if D2 < 0:
            return f"D2 = {D2:.4g} V s/rad is negative (negative damping)"
        m, x = self._evaluate(Kp2, D2)
        box = "" if len(x["corners"]) == 1 else " (the worst corner of the model's uncertainty)"
        g = self.params.gain
        if not m["stiffness"] >= 0:
            k_eff, k_worst = float(x["k_eff"]), float(x["k_worst"])
            if k_eff >= self.k_min:
                return (f"effective stiffness {k_worst:.4g} N m/rad{box} at Kp2 = {Kp2:.4g} "
                        f"V/rad is negative: the TMD mass would be statically unstable")
            return (f"effective stiffness {k_eff:.4g} N m/rad at Kp2 = {Kp2:.4g} V/rad is "
                    f"below the margin {self.k_min:.4g} ({self.stiffness_margin:g} I2 w^2; Kp2 "
                    f"must stay above {(self.k_min - self.k_rod) / g:.4g} V/rad)")
        if not m["sampled-loop"] >= 0:
            fI, fk, fg, dl = x["corners"][int(x["corner"])]
            sigma = float(x["sigma"])
            where = "" if len(x["corners"]) == 1 else (
                f" with I2 x{fI:g}, k_rod x{fk:g}, gain x{fg:g} and {self.delay + dl} samples "
                f"of delay")
            state = ("unstable" if sigma <= 0 else
                     f"too slow: a transient decays to {self.decay:.0%} in "
                     f"{math.log(1 / self.decay) / sigma:.3g} s")
            return (f"the sampled closed loop (delay {self.delay}) is {state} at Kp2 = "
                    f"{Kp2:.4g}, D2 = {D2:.4g}{where}; decay rate {sigma:.3g} 1/s against the "
                    f"least {self.min_decay_rate:.3g} 1/s (to {self.decay:.0%} within "
                    f"{self.decay_time:g} s)")
        if not m["current"] >= 0:
            cap = x["cap"]
            return (f"the amplifiers would saturate at Kp2 = {Kp2:.4g}, D2 = {D2:.4g}: DAC peaks "
                    f"{float(x['u1']):.3g} V and {float(x['u2']):.3g} V against {cap:.3g} V "
                    f"({self.current_margin:g} of {self.dac_limit:.3g} V, the drive limit)")
        return ""


# ----------------------------------------------------------------- experiments


class _ModelBase:
    """What the model experiments share: the rod and TMD inertia, the criterion, and
    the gains of a list of points as the motor's stiffness and damping."""

    def __init__(self, params, criterion, k_rod, d2, I2):
        t = params.tmd
        self.params, self.criterion = params, criterion
        self.key = ISOLATION_KEY if criterion == "isolation" else study.criterion_key(criterion)
        self.k_rod = t.k_rod if k_rod is None else float(k_rod)
        self.d2 = t.d2 if d2 is None else float(d2)
        self.I2 = t.I2 if I2 is None else float(I2)

    def _motor(self, points):
        """k_act = Kp2 ampl Ke and d_act = D2 ampl Ke of each point [N m/rad, N m s/rad]."""
        g = self.params.gain
        return (np.array([p.Kp2 for p in points]) * g, np.array([p.D2 for p in points]) * g)


class ModelExperiment(_ModelBase):
    """Experiments on the model: each a simulation under `protocol` (chapter 4).

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol
        How a response becomes numbers, as in ``tmd study``.
    criterion : str
        A name of :data:`tmd.study.CRITERIA`.
    k_rod, d2, I2 : float, optional
        Override the rod and the TMD inertia (default from tmd.toml).
    settle : float, optional
        Rig-seconds to wait after a gain change before measuring, for the
        rig-time estimate [s]. Default: the protocol's run (each experiment
        starts from rest).
    """

    def __init__(self, params: RigParams, freq: float, protocol: Protocol, criterion: str = "mean",
                 *, k_rod=None, d2=None, I2=None):
        check_frequency(freq, params.ebox.sample_rate)
        _ModelBase.__init__(self, params, criterion, k_rod, d2, I2)
        self.freq, self.protocol = float(freq), protocol
        # what one experiment costs on a rig: a run from rest of the protocol's length, or
        # for the steady state, settling from the last set plus one period
        self._seconds = protocol.duration if protocol.start == "rest" else None

    def measure(self, points: list[Point]) -> list[Measurement]:
        """Measure every point (one batched simulation)."""
        if not points:
            return []
        k_act, d_act = self._motor(points)
        r = study.evaluate(self.params, self.freq, self.protocol, k_rod=self.k_rod, d2=self.d2,
                           k_act=k_act, d_act=d_act, I2=self.I2,
                           rms_power=self.key == "J_ctrl_rms")
        if self.key == ISOLATION_KEY:  # the disturbance torque over a free payload's response
            w = 2 * math.pi * self.freq
            r[ISOLATION_KEY] = self.protocol.amplitude / (
                self.params.tmd.I1 * w * w * math.sqrt(2) * np.asarray(r["rms_theta1"]))
        out = []
        for i, p in enumerate(points):
            seconds = self._seconds
            if seconds is None:
                seconds = min(settle_time(self.params, p.Kp2, p.D2, k_rod=self.k_rod, d2=self.d2,
                                          I2=self.I2), 60.0) + 1.0 / self.freq
            out.append(Measurement(p, float(r[self.key][i]), float(r["rms_theta1"][i]), seconds,
                                   {k: float(v[i]) for k, v in r.items() if k != "stable"}))
        return out

    def without_tmd(self) -> float:
        """rms theta1 of the payload alone under the same protocol [rad]."""
        return study.rms_without_tmd(self.params.replace("tmd", I2=self.I2), self.freq,
                                     self.protocol)

    def describe(self) -> dict:
        return {"runner": "model", "protocol": self.protocol.as_dict(), "criterion": self.key,
                "k_rod": self.k_rod, "d2": self.d2, "I2": self.I2}


#: The criteria the tuner maximizes, by command-line name: (key, description).
CRITERIA = {**study.CRITERIA, "isolation": (
    "J_isolation", "isolation: the disturbance torque over the payload's motion at the "
    "disturbance, |T| / (I1 w^2 |theta1|) (the encoder's lock-in on a rig): the least payload "
    "motion, not the most dissipation")}

#: The criterion that tunes for isolation directly (``--criterion isolation``): the
#: amplitude of the disturbance torque over that of a free payload's response,
#: ``|T| / (I1 omega^2 |theta1|)`` at the disturbance (larger: the payload moves less).
ISOLATION_KEY = "J_isolation"


class WhiteNoiseExperiment(_ModelBase):
    """Experiments under white-noise torque on the payload (beyond the thesis's single
    tones): the stationary response (:func:`tmd.study.white_noise_response`), each
    criterion as a share of the input power, which white noise fixes at W / (2 I1).

    Parameters as :class:`ModelExperiment`; `seconds` is what one experiment would
    take on a rig (a long window: a broadband criterion averages slowly).
    """

    def __init__(self, params: RigParams, criterion: str = "extracted", *, k_rod=None, d2=None,
                 I2=None, seconds: float = 20.0):
        super().__init__(params, criterion, k_rod, d2, I2)
        if self.key in ("J_ctrl_rms", ISOLATION_KEY):
            raise TuningError(f"--criterion {criterion}: white noise gives no single "
                              f"{'rms of the power' if self.key == 'J_ctrl_rms' else 'tone'} "
                              f"here")
        self.seconds = seconds
        self.protocol = None

    def measure(self, points: list[Point]) -> list[Measurement]:
        if not points:
            return []
        k_act, d_act = self._motor(points)
        r = study.white_noise_response(self.params, k_rod=self.k_rod, d2=self.d2, k_act=k_act,
                                       d_act=d_act, I2=self.I2)
        return [Measurement(p, float(r[self.key][i]), float(r["rms_theta1"][i]), self.seconds,
                            {k: float(v[i]) for k, v in r.items() if k != "stable"})
                for i, p in enumerate(points)]


# ----------------------------------------------------------------- update laws


@dataclasses.dataclass(frozen=True)
class ThesisSettings:
    """The printed law's settings (4.2): perturbations and damped-Newton factors."""

    delta_kp: float = 1e-6  # V/rad
    delta_d2: float = 1e-7  # V s/rad
    gamma_k: float = 0.015
    gamma_d: float = 0.025
    tol: float = 1e-6  # relative change of both gains that counts as converged


@dataclasses.dataclass(frozen=True)
class NewtonSettings:
    """The sound maximizer's settings.

    The gains are tuned in scaled coordinates: the effective stiffness as a
    share of the tuned stiffness I2 (2 pi f)^2, and log10 of D2. The
    perturbations are large enough that a difference of J stands well above
    the noise of one measurement on a rig: 2 % in stiffness and 0.1 decade in
    D2 change J by about 0.1 % and 1 % near the optimum, against a spread of
    J between repeated windows on the virtual rig of about 1e-4 (see the
    book's chapter 4).
    """

    h_stiffness: float = 0.02  # perturbation of k_eff / (I2 w^2)
    h_log_d2: float = 0.1  # perturbation of log10 D2 [decades]
    radius: float = 0.1  # initial trust radius, in k_eff / (I2 w^2) (and 5x in decades)
    radius_max: float = 0.4
    radius_min: float = 1e-3
    tol: float = 2e-3  # a step shorter than this (scaled) is convergence
    rel_improvement: float = 1e-5  # a predicted gain of J below this share is convergence
    noise: float = 0.0  # relative spread of one measurement of J: gains below 3x are noise

    @classmethod
    def for_rig(cls) -> "NewtonSettings":
        """Settings for measured experiments: perturbations of 5 % in stiffness and a
        quarter decade in D2 move J by a few 1e-3 near the optimum, well above the
        spread of one 1-s window on the virtual rig (1e-3 of J, measured by repeating
        a set; the book's chapter 4), and a predicted gain below three times that
        spread ends the tuning."""
        return cls(h_stiffness=0.05, h_log_d2=0.25, radius=0.15, noise=1e-3)


def _scales(freq, I2, k_rod, gain):
    k_tuned = I2 * (2 * math.pi * freq) ** 2

    def to_z(p: Point):
        return np.array([(k_rod + p.Kp2 * gain) / k_tuned, math.log10(max(p.D2, 1e-300))])

    def to_point(z):
        return Point(float((z[0] * k_tuned - k_rod) / gain), float(10.0 ** z[1]))

    return to_z, to_point


Law = Generator[list[Point], list[Measurement], tuple[str, Point]]


def thesis_law(start: Point, settings: ThesisSettings, history: list, *,
               iterations: int = 20, bound: Callable[[Point, Point], Point] | None = None) -> Law:
    """The update law as printed, (4.3)-(4.10), in the sequence of Fig. 4.2.

    Each iteration runs three experiments: the reference (Kp2, D2), Kp2
    perturbed by delta_kp and D2 perturbed by delta_d2 (both from the
    reference). With the gradients g_k, g_d and the Hessian approximations
    H = g^2 (4.4, 4.9), the update (4.3, 4.8) is::

        Kp2 <- Kp2 - gamma_k H_k^-1 g_k J = Kp2 - gamma_k J / g_k
        D2  <- D2  - gamma_d J / g_d

    `bound` (from the tuner) may shorten a step; the iteration records say so.
    Returns the stop reason and the last gains measured.
    """
    x = last = start
    for i in range(iterations):
        pts = [x, Point(x.Kp2 + settings.delta_kp, x.D2), Point(x.Kp2, x.D2 + settings.delta_d2)]
        m = yield pts
        J0, Jk, Jd = (mm.J for mm in m)
        rec = {"iteration": i, "Kp2": x.Kp2, "D2": x.D2, "J": J0, "rms_theta1": m[0].rms_theta1,
               "experiments": 3}
        if not all(math.isfinite(v) for v in (J0, Jk, Jd)):
            history.append(rec)
            refused = [mm.refused for mm in m if mm.refused]
            if refused:
                rec["refused"] = refused[0]
            return ("refused" if refused else "nan"), last
        last = x
        gk, gd = (Jk - J0) / settings.delta_kp, (Jd - J0) / settings.delta_d2
        rec.update(gradient=[gk, gd], curvature=[gk * gk, gd * gd])
        if gk == 0 or gd == 0:
            rec["step"] = [0.0, 0.0]
            history.append(rec)
            return "no-progress", x
        new = Point(x.Kp2 - settings.gamma_k * J0 / gk, x.D2 - settings.gamma_d * J0 / gd)
        rec["law_step"] = [new.Kp2 - x.Kp2, new.D2 - x.D2]  # as printed, before any bound
        if bound is not None:
            bounded = bound(x, new)
            rec["bounded"] = bounded != new
            new = bounded
        rec["step"] = [new.Kp2 - x.Kp2, new.D2 - x.D2]
        history.append(rec)
        if (abs(new.Kp2 - x.Kp2) <= settings.tol * max(abs(x.Kp2), 1e-12)
                and abs(new.D2 - x.D2) <= settings.tol * max(abs(x.D2), 1e-12)):
            return "converged", x
        x = new
    return "iterations", Point(history[-1]["Kp2"], history[-1]["D2"])  # the last one measured


def _quadratic_1d(f0, a1, f1, a2, f2):
    """Slope and curvature at 0 of the parabola through (0, f0), (a1, f1), (a2, f2)."""
    s1, s2 = (f1 - f0) / a1, (f2 - f0) / a2
    curv = 2 * (s1 - s2) / (a1 - a2)
    return s1 - 0.5 * curv * a1, curv


def _stencil(z, h, safe, to_point):
    """Probe offsets around z: along each axis two points, centred where both are safe,
    else one-sided toward the safe side; then one diagonal point. None if no safe
    stencil (even with the perturbation quartered)."""
    for shrink in (1.0, 0.5, 0.25):
        axes = []
        for k in range(2):
            e = np.zeros(2)
            e[k] = h[k] * shrink
            for a in ((1, -1), (-1, -2), (1, 2)):
                if all(safe(to_point(z + c * e)) for c in a):
                    axes.append([c * e for c in a])
                    break
            else:
                break
        if len(axes) < 2:
            continue
        su = 1.0 if axes[0][0][0] > 0 else -1.0
        sv = 1.0 if axes[1][0][1] > 0 else -1.0
        for cu, cv in ((su, sv), (su, -sv), (-su, sv), (-su, -sv)):
            d = np.array([cu * h[0] * shrink, cv * h[1] * shrink])
            if safe(to_point(z + d)):
                return axes[0] + axes[1] + [d]
    return None


def _active_constraint(margins, point: Point) -> str:
    """The constraint `point` violates most (its margin the lowest), or "safety" without
    margins."""
    if margins is None:
        return "safety"
    m = margins(point)
    return min(m, key=lambda k: m[k])


def _edge_step(z, step_w, gw, Hw, scale, radius, settings, safe, margins, to_point, active):
    """The best safe step along the edge of the safe set, in trust-region coordinates.

    Two candidates: the step cut back (halved) until it is safe, and the step
    projected onto the active constraint's edge (its normal by finite
    differences of its margin; the model's maximum along the edge, within the
    radius, then cut back until safe). Returns the one the quadratic model
    prefers, and its length.
    """
    def cut(s):
        n = float(np.linalg.norm(s))
        while n > settings.radius_min and not safe(to_point(z + s * scale)):
            s, n = s / 2, n / 2
        return (s, n) if safe(to_point(z + s * scale)) else (np.zeros(2), 0.0)

    def gain(s):
        return float(gw @ s + 0.5 * s @ Hw @ s)

    best = cut(step_w.copy())
    if margins is None or active not in margins(to_point(z)):
        return best
    h = 1e-4
    m0 = margins(to_point(z))[active]
    normal = np.array([(margins(to_point(z + h * e * scale))[active] - m0) / h
                       for e in np.eye(2)])
    nn = float(np.linalg.norm(normal))
    if not (math.isfinite(nn) and nn > 0):
        return best
    normal /= nn  # into the safe set
    tangent = np.array([-normal[1], normal[0]])
    slope = float(gw @ tangent)
    if slope < 0:
        tangent, slope = -tangent, -slope
    curv = float(tangent @ Hw @ tangent)
    length = radius if curv >= 0 else min(radius, slope / -curv)
    along = cut(tangent * length)
    return along if gain(along[0]) > gain(best[0]) else best


def newton_law(start: Point, settings: NewtonSettings, history: list, *, freq: float, I2: float,
               k_rod: float, gain: float, iterations: int = 20,
               safe: Callable[[Point], bool] = lambda p: True,
               margins: Callable[[Point], dict] | None = None) -> Law:
    """A sound maximizer: Newton on a local quadratic model, in a trust region.

    Each iteration measures J around the centre: two points along each scaled
    coordinate (centred, or one-sided where the safety check refuses a side)
    and one diagonal point (5 experiments; the centre is known from the step
    before), fits the quadratic model through them (gradient and full
    Hessian), and steps to its maximum when the model is concave, else along
    the gradient, never beyond the trust radius and never onto a set `safe`
    refuses (the step is shortened first, at no cost). A step is taken only if
    the measured J rose; the radius grows after good steps and shrinks after
    bad ones, and after a bad step the model is reused.

    Where the safety check cuts the step (the model's maximum lies outside the
    safe set), the step is projected onto the edge: the component of the step
    across the active constraint's edge (its normal from `margins`, by finite
    differences, at no experiment's cost) is removed, and the model's best step
    along the edge is taken. When the gain the model predicts along the edge is
    below the convergence floor while the unconstrained step's is not, the
    gradient points out of the safe set: the stop is ``"boundary"``, and the
    iteration's record names the active constraint.

    Convergence is decided on the unconstrained step, before any cut. Returns
    the stop reason and the centre it ended on.
    """
    to_z, to_point = _scales(freq, I2, k_rod, gain)
    h = np.array([settings.h_stiffness, settings.h_log_d2])
    scale = np.array([1.0, h[1] / h[0]])  # decades per unit of stiffness share, trust region
    z = to_z(start)
    (centre,) = yield [start]
    if not math.isfinite(centre.J):
        history.append({"iteration": 0, "Kp2": start.Kp2, "D2": start.D2, "J": centre.J,
                        "experiments": 1})
        return ("refused" if centre.refused else "nan"), start
    radius = settings.radius
    rejected = 0
    spent = 1
    model = None
    for i in range(iterations):
        rec = {"iteration": i, "Kp2": centre.point.Kp2, "D2": centre.point.D2, "J": centre.J,
               "rms_theta1": centre.rms_theta1, "radius": radius}
        J0 = centre.J
        if model is None:
            offsets = _stencil(z, h, safe, to_point)
            if offsets is None:
                rec["experiments"] = spent
                history.append(rec)
                return "refused", centre.point
            m = yield [to_point(z + o) for o in offsets]
            spent += len(offsets)
            J = [mm.J for mm in m]
            if not all(math.isfinite(v) for v in J):
                rec["experiments"] = spent
                history.append(rec)
                return "nan", centre.point
            (u1, u2, v1, v2, d) = offsets
            gu, huu = _quadratic_1d(J0, u1[0], J[0], u2[0], J[1])
            gv, hvv = _quadratic_1d(J0, v1[1], J[2], v2[1], J[3])
            huv = (J[4] - J0 - gu * d[0] - gv * d[1] - 0.5 * huu * d[0] ** 2
                   - 0.5 * hvv * d[1] ** 2) / (d[0] * d[1])
            model = (np.array([gu, gv]), np.array([[huu, huv], [huv, hvv]]))
        g, H = model
        rec.update(gradient=g.tolist(), curvature=H.tolist())
        gw, Hw = g * scale, H * np.outer(scale, scale)  # trust-region coordinates
        concave = bool(np.all(np.linalg.eigvalsh(Hw) < 0))
        if concave:
            step_w = -np.linalg.solve(Hw, gw)
        else:
            step_w = gw / max(np.linalg.norm(gw), 1e-300) * radius
        norm = float(np.linalg.norm(step_w))
        if norm > radius:
            step_w *= radius / norm
            norm = radius
        predicted = float(gw @ step_w + 0.5 * step_w @ Hw @ step_w)
        rec.update(step=(step_w * scale).tolist(), predicted=predicted, concave=concave)
        floor = max(settings.rel_improvement, 3 * settings.noise) * abs(J0)
        if concave and (norm < settings.tol or predicted <= floor):
            rec["experiments"] = spent
            history.append(rec)
            return "converged", centre.point
        if not safe(to_point(z + step_w * scale)):
            active = _active_constraint(margins, to_point(z + step_w * scale))
            step_w, norm = _edge_step(z, step_w, gw, Hw, scale, radius, settings, safe, margins,
                                      to_point, active)
            predicted = float(gw @ step_w + 0.5 * step_w @ Hw @ step_w)
            rec.update(step=(step_w * scale).tolist(), predicted=predicted,
                       active_constraint=active)
            if norm < settings.tol or predicted <= floor:
                rec["experiments"] = spent
                history.append(rec)
                return "boundary", centre.point  # the gradient points out of the safe set
        z_new = z + step_w * scale
        (trial,) = yield [to_point(z_new)]
        spent += 1
        rec["experiments"] = spent
        spent = 0
        actual = trial.J - J0 if math.isfinite(trial.J) else -math.inf
        rho = actual / predicted if predicted > 0 else -1.0
        rec["accepted"] = bool(actual > 0)
        history.append(rec)
        if actual > 0:
            z, centre, model = z_new, trial, None
            rejected = 0
            if rho > 0.75 and norm >= 0.99 * radius:
                radius = min(2 * radius, settings.radius_max)
            elif rho < 0.25:
                radius = max(radius / 2, settings.radius_min)
        else:
            rejected += 1
            radius = min(radius, norm) / 2
            if concave and predicted <= 2 * floor:  # what is left to gain is noise
                return ("boundary" if "active_constraint" in rec else "converged"), centre.point
            if radius < settings.radius_min or rejected >= 6:
                return "no-progress", centre.point
    return "iterations", centre.point


METHODS = ("thesis", "newton")

#: Each stop reason of :func:`tune` and the exit status of ``tmd tune`` it gives. Only a
#: tuning that converged (a maximum inside the safe set, to the law's tolerance) exits 0;
#: 2 is bad input (any command).
EXIT_CODES = {
    "converged": 0,
    "boundary": 3,  # the maximum lies outside the safe set: stopped on its edge
    "iterations": 4,  # the iteration limit (or, for extremum seeking, its run length)
    "no-progress": 5,  # no step raised J (noise, a flat or rough criterion)
    "refused": 6,  # the law asked for a set the safety check refused
    "nan": 7,  # a measurement failed
    "limit": 8,  # a run hit the amplifiers' current limit
    "aborted": 9,  # the rig stopped
    "interrupted": 130,  # Ctrl-C (128 + SIGINT)
}


@dataclasses.dataclass
class TuneResult:
    """The tuner's result: where it ended, why, and everything it measured."""

    method: str
    start: Point
    point: Point
    J: float
    rms_theta1: float
    stop_reason: str
    iterations: list
    experiments: list  # Measurement, in order
    k_eff: float
    d_eff: float
    active_constraint: str = ""  # the constraint of a "boundary" (or "refused") stop

    @property
    def success(self) -> bool:
        """True only when the tuning converged."""
        return self.stop_reason == "converged"

    @property
    def exit_code(self) -> int:
        """The exit status of ``tmd tune`` for this stop (:data:`EXIT_CODES`)."""
        return EXIT_CODES[self.stop_reason]

    @property
    def rig_seconds(self) -> float:
        return float(sum(m.seconds for m in self.experiments))

    def to_within(self, J_opt: float, rel: float = 0.01) -> tuple[int | None, float | None]:
        """Experiments and rig-seconds until a measured J came within `rel` of `J_opt`
        (None, None if none did)."""
        seconds = 0.0
        for n, m in enumerate(self.experiments, 1):
            seconds += m.seconds
            if math.isfinite(m.J) and m.J >= J_opt - rel * abs(J_opt):
                return n, seconds
        return None, None

    def as_dict(self) -> dict:
        return {"method": self.method, "Kp2": self.point.Kp2, "D2": self.point.D2,
                "k_eff": self.k_eff, "d_eff": self.d_eff, "J": self.J,
                "rms_theta1": self.rms_theta1, "stop_reason": self.stop_reason,
                "active_constraint": self.active_constraint, "exit_code": self.exit_code,
                "start": dataclasses.asdict(self.start), "iterations": self.iterations,
                "experiments": [m.as_dict() for m in self.experiments],
                "n_experiments": len(self.experiments), "rig_seconds": self.rig_seconds}


def absorber_point(params: RigParams, freq: float, stiffness: float = 1.0, zeta: float = 0.05,
                   *, k_rod=None, I2=None) -> Point:
    """The gains that make the TMD an absorber with `stiffness` times the tuned stiffness
    I2 (2 pi f)^2 and the relative damping `zeta` at that frequency."""
    t, g = params.tmd, params.gain
    k_rod = t.k_rod if k_rod is None else k_rod
    I2 = t.I2 if I2 is None else I2
    w = 2 * math.pi * freq
    return Point(float(models.kp_for_stiffness(stiffness * I2 * w * w, k_rod, g)),
                 float(models.d_for_damping(2 * zeta * I2 * w, g)))


def d2_floor(params: RigParams, freq: float, *, I2=None, zeta: float = 1e-3) -> float:
    """The smallest D2 the tuner starts from [V s/rad]: the relative damping `zeta`
    (0.1 %) of the absorber tuned to `freq`, ``2 zeta I2 (2 pi freq) / (ampl Ke)``."""
    I2 = params.tmd.I2 if I2 is None else I2
    return float(models.d_for_damping(2 * zeta * I2 * 2 * math.pi * freq, params.gain))


def default_start(params: RigParams, freq: float, *, k_rod=None, I2=None,
                  safety: "Safety | None" = None) -> Point:
    """A start for the tuner that assumes nothing but the disturbance frequency: the
    absorber 20 % soft of the tuned stiffness I2 (2 pi f)^2, with 5 % relative damping;
    with `safety`, the damping is raised (to 40 %, which the E-box's delay asks for at
    high frequencies) or lowered (to 0.5 %), and the stiffness moved toward the tuned
    one, until the set is safe.

    Raises
    ------
    TuningError
        If no such set is safe.
    """
    tried = []
    for stiffness in (0.8, 0.9, 1.0):
        for zeta in (0.05, 0.1, 0.2, 0.4, 0.02, 0.01, 0.005):
            p = absorber_point(params, freq, stiffness, zeta, k_rod=k_rod, I2=I2)
            why = safety.check(p) if safety is not None else ""
            if not why:
                return p
            tried.append(why)
    raise TuningError(f"no safe start at {freq:g} Hz between 80 and 100 % of the tuned "
                      f"stiffness with 0.5 to 40 % damping (last: {tried[-1]}); give one with "
                      f"--start KP2 D2, or, where the parameters are known better, a narrower "
                      f"--uncertainty")


def _bounder(params, freq, I2, k_rod, max_stiffness_step=0.25, max_d2_factor=3.0):
    """Bound a step: at most `max_stiffness_step` of I2 w^2 in effective stiffness and a
    factor `max_d2_factor` in D2 (and D2 stays positive)."""
    g = params.gain
    dk = max_stiffness_step * I2 * (2 * math.pi * freq) ** 2 / g

    def bound(x: Point, new: Point) -> Point:
        kp = min(max(new.Kp2, x.Kp2 - dk), x.Kp2 + dk)
        d = new.D2 if new.D2 > 0 else x.D2 / max_d2_factor
        d = min(max(d, x.D2 / max_d2_factor), x.D2 * max_d2_factor)
        return Point(kp, d)

    return bound


def tune(experiment, safety: Safety, *, method: str = "newton", start: Point | None = None,
         iterations: int = 20, thesis: ThesisSettings = ThesisSettings(),
         newton: NewtonSettings = NewtonSettings(),
         progress: Callable[[dict], None] | None = None) -> TuneResult:
    """Run an update law on an experiment, every set checked by `safety` first.

    Parameters
    ----------
    experiment : ModelExperiment or RigExperiment
        ``measure(points) -> measurements``.
    safety : Safety
    method : {"thesis", "newton"}
    start : Point, optional
        Default :func:`default_start`.
    iterations : int
        At most this many iterations.
    progress : callable, optional
        Called with each iteration's record as it completes.

    Returns
    -------
    TuneResult
        The stop reason is one of "converged", "boundary" (the maximum lies
        outside the safe set, or, for "d2-floor", below the D2 floor of
        :func:`d2_floor`, which the Newton law keeps to; the result's
        `active_constraint` names the edge it stopped on), "iterations",
        "no-progress",
        "nan" (a measurement failed), "refused" (the law asked for a set the
        safety check refused), "limit" (a run hit the amplifiers' limit),
        "aborted" (the rig stopped) or "interrupted" (Ctrl-C; on a rig the loop then
        ramps its outputs to 0 V and the run is kept).
    """
    if method not in METHODS:
        raise TuningError(f"--method: unknown method {method!r}; choose from {', '.join(METHODS)}")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise TuningError(f"--iterations must be a positive integer, got {iterations!r}")
    params = safety.params
    start = start or default_start(params, safety.freq, k_rod=safety.k_rod, I2=safety.I2,
                                   safety=safety)
    floor = d2_floor(params, safety.freq, I2=safety.I2)
    if not start.D2 >= floor:
        raise TuningError(f"--start: D2 = {start.D2:.4g} V s/rad is below the tuner's floor "
                          f"{floor:.3g} V s/rad (0.1 % relative damping of the absorber tuned "
                          f"to {safety.freq:g} Hz): the tuner steps D2 in decades, and a start "
                          f"at or near 0 would be pinned there; start at the floor or above")
    why = safety.check(start)
    if why:
        raise TuningError(f"the start point is not safe: {why}")
    history: list = []
    if method == "thesis":
        law = thesis_law(start, thesis, history, iterations=iterations,
                         bound=_bounder(params, safety.freq, safety.I2, safety.k_rod))
    else:
        law = newton_law(start, newton, history, freq=safety.freq, I2=safety.I2,
                         k_rod=safety.k_rod, gain=params.gain, iterations=iterations,
                         safe=lambda p: p.D2 >= floor and bool(safety.safe(p.Kp2, p.D2)),
                         margins=lambda p: {**safety.margins(p), "d2-floor": (
                             math.log10(p.D2 / floor) if p.D2 > 0 else -math.inf)})
    measured: list[Measurement] = []
    refused_at = None
    reported = 0
    stop, point = "", start
    try:
        points = next(law)
        while True:
            out: list[Measurement] = []
            todo = []
            for p in points:
                why = safety.check(p)
                out.append(Measurement(p, math.nan, refused=why))
                if why:
                    refused_at = p
                if not why:
                    todo.append(len(out) - 1)
            got = experiment.measure([points[i] for i in todo])
            for n, i in enumerate(todo):  # a rig that stopped returns fewer
                out[i] = got[n] if n < len(got) else Measurement(points[i], math.nan,
                                                                  aborted="not run: the rig "
                                                                  "stopped")
            measured.extend(m for m in out if not (m.refused or m.aborted))
            if progress is not None:
                for rec in history[reported:]:
                    progress(rec)
                reported = len(history)
            if any(m.aborted for m in out):
                stop = "aborted"
                break
            limit = getattr(experiment, "max_limit_fraction", 1.0)
            if any(m.limit_fraction > limit for m in out):
                stop = "limit"
                break
            points = law.send(out)
    except StopIteration as done:
        stop, point = done.value
    except KeyboardInterrupt:  # Ctrl-C: the tuning ends where it is, its result kept
        stop = "interrupted"
    finally:
        law.close()
    if stop in ("aborted", "limit", "interrupted") and history:
        point = Point(history[-1]["Kp2"], history[-1]["D2"])
    if progress is not None:
        for rec in history[reported:]:
            progress(rec)
    at = [m for m in measured if m.point == point]
    final = at[-1] if at else Measurement(point, math.nan)
    g = params.gain
    active = ""
    if stop == "boundary":
        active = next((r["active_constraint"] for r in reversed(history)
                       if "active_constraint" in r), "")
    elif stop == "refused" and refused_at is not None:  # (a bound of the law's own is none)
        active = safety.violated(refused_at)
    return TuneResult(method, start, point, final.J, final.rms_theta1, stop, history, measured,
                      float(models.effective_stiffness(safety.k_rod, point.Kp2, g)),
                      float(models.active_damping(point.D2, g)), active)
