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
is commanded: the effective stiffness must stay positive with a margin, the
sampled closed loop (with the E-box's one-sample delay) stable, and the
amplifiers out of their current limit at the present disturbance.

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
from .simulate import Protocol, discretize, is_stable, steady_state, tmd_matrices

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
    "sampled_closed_loop",
    "settle_time",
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


# ---------------------------------------------------------------------- safety


def sampled_closed_loop(params: RigParams, Kp2, D2, *, K1=None, D1=None, k_rod=None, d2=None,
                        I2=None, delay: int = 1) -> np.ndarray:
    """The closed loop as the E-box runs it, sampled: its transition matrix.

    The mechanics (I1, I2 on the rod, no spring to ground: the payload's
    stiffness and damping are made by its PD controller K1, D1) are held over
    each sample (exact zero-order hold); both PD controllers take the
    derivative by a backward difference, as :func:`tmd.ebox.pd_controller`
    does, and with ``delay=1`` the outputs computed at sample k are applied at
    sample k+1 (the E-box's computation delay). Kp2 and D2 may be arrays
    (broadcast).

    Returns
    -------
    ndarray, shape (..., 8, 8), or (..., 6, 6) without the delay
        State ``[theta1, theta2, omega1, omega2, theta1[k-1], e[k-1]
        (, u1[k-1], u2[k-1])]``; the loop is stable when every eigenvalue lies
        inside the unit circle.
    """
    t, pl, g = params.tmd, params.payload, params.gain
    K1 = pl.K1 if K1 is None else K1
    D1 = pl.D1 if D1 is None else D1
    k_rod = t.k_rod if k_rod is None else k_rod
    d2 = t.d2 if d2 is None else d2
    I2 = t.I2 if I2 is None else I2
    fs = float(params.ebox.sample_rate)
    A, _ = tmd_matrices(t.I1, I2, 0.0, 0.0, k_rod, d2)
    B = np.zeros((4, 2))
    B[2, 0], B[3, 1] = g / t.I1, g / I2  # DAC volts to angular accelerations
    Ad, Bd = discretize(A, B, 1.0 / fs)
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
    M = np.zeros(shape + (8, 8))
    M[..., :4, :4] = Ad
    M[..., :4, 6:] = Bd
    M[..., 4:6, :4] = Sx
    M[..., 6:, :4] = Cx
    M[..., 6:, 4:6] = Cp
    return M


def settle_time(params: RigParams, Kp2: float, D2: float, *, k_rod=None, d2=None, I2=None,
                decay: float = 0.01) -> float:
    """Time for the slowest mode of the closed loop to decay to `decay` [s].

    From the continuous-time model with the identified damping (d1 of the
    payload, d2 of the rod, the controller's D2): ``ln(1/decay) / sigma_min``
    with sigma_min the smallest decay rate of its modes. Infinite when a mode
    does not decay.
    """
    t, g = params.tmd, params.gain
    A, _ = tmd_matrices(t.I1, t.I2 if I2 is None else I2, t.k1, t.d1,
                        t.k_rod if k_rod is None else k_rod, t.d2 if d2 is None else d2,
                        Kp2 * g, D2 * g)
    sigma = -np.max(np.linalg.eigvals(A).real)
    return math.inf if sigma <= 0 else math.log(1.0 / decay) / sigma


class Safety:
    """Checks a gain set before it is commanded.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    disturbance_V : float
        Amplitude of the disturbance on the payload's DAC [V]: the current
        check is made at it.
    stiffness_margin : float
        The effective stiffness k_rod + Kp2 ampl Ke must be at least this share
        of the tuned stiffness I2 (2 pi freq)^2 (default 0.2: the TMD's
        anti-resonance at least 0.45 times the disturbance frequency).
    radius_margin : float
        The sampled closed loop's eigenvalues must lie within 1 - radius_margin.
    current_margin : float
        The steady-state peak of each DAC may reach this share of the smaller of
        the DAC range and the current limit over the amplifier's gain.
    delay : int
        Samples of computation delay of the E-box (1).
    k_rod, d2, I2 : float, optional
        The rod and TMD inertia (default from tmd.toml).
    """

    def __init__(self, params: RigParams, freq: float, disturbance_V: float, *,
                 stiffness_margin: float = 0.2, radius_margin: float = 1e-4,
                 current_margin: float = 0.8, delay: int = 1, k_rod=None, d2=None, I2=None):
        t = params.tmd
        self.params, self.freq = params, float(freq)
        self.k_rod = t.k_rod if k_rod is None else float(k_rod)
        self.d2 = t.d2 if d2 is None else float(d2)
        self.I2 = t.I2 if I2 is None else float(I2)
        self.disturbance_V = float(disturbance_V)
        self.stiffness_margin, self.radius_margin = stiffness_margin, radius_margin
        self.current_margin, self.delay = current_margin, delay
        a, r, e = params.actuators, params.rig, params.ebox
        self.dac_limit = min(e.dac_range, r.current_limit / a.ampl)
        self.k_min = stiffness_margin * self.I2 * (2 * math.pi * freq) ** 2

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

    def safe(self, Kp2, D2) -> np.ndarray:
        """Which sets (arrays broadcast) pass :meth:`check`, all at once."""
        Kp2, D2 = np.broadcast_arrays(np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float))
        ok = np.isfinite(Kp2) & np.isfinite(D2) & (D2 >= 0)
        ok &= self.k_rod + Kp2 * self.params.gain >= self.k_min
        A, _ = self._continuous(np.where(ok, Kp2, 0.0), np.where(ok, D2, 0.0))
        ok &= is_stable(A)
        M = sampled_closed_loop(self.params, np.where(ok, Kp2, 0.0), np.where(ok, D2, 0.0),
                                k_rod=self.k_rod, d2=self.d2, I2=self.I2, delay=self.delay)
        ok &= np.max(np.abs(np.linalg.eigvals(M)), axis=-1) < 1 - self.radius_margin
        u1, u2 = self.dac_peaks(np.where(ok, Kp2, 0.0), np.where(ok, D2, 0.0))
        ok &= np.maximum(u1, u2) <= self.current_margin * self.dac_limit
        return ok

    def check(self, point: Point) -> str:
        """'' if `point` may be commanded, else why not."""
        Kp2, D2 = point.Kp2, point.D2
        if not (math.isfinite(Kp2) and math.isfinite(D2)):
            return f"not finite: Kp2 = {Kp2!r}, D2 = {D2!r}"
        if D2 < 0:
            return f"D2 = {D2:.4g} V s/rad is negative (negative damping)"
        g = self.params.gain
        k_eff = self.k_rod + Kp2 * g
        if k_eff < self.k_min:
            return (f"effective stiffness {k_eff:.4g} N m/rad at Kp2 = {Kp2:.4g} V/rad is below "
                    f"the margin {self.k_min:.4g} ({self.stiffness_margin:g} I2 w^2; Kp2 must "
                    f"stay above {(self.k_min - self.k_rod) / g:.4g} V/rad)")
        t, pl = self.params.tmd, self.params.payload
        A, _ = tmd_matrices(t.I1, self.I2, pl.K1 * g, pl.D1 * g, self.k_rod, self.d2,
                            Kp2 * g, D2 * g)
        if not is_stable(A):
            return f"the closed loop is unstable at Kp2 = {Kp2:.4g}, D2 = {D2:.4g}"
        M = sampled_closed_loop(self.params, Kp2, D2, k_rod=self.k_rod, d2=self.d2, I2=self.I2,
                                delay=self.delay)
        rho = float(np.max(np.abs(np.linalg.eigvals(M))))
        if rho >= 1 - self.radius_margin:
            return (f"the sampled closed loop (delay {self.delay}) is unstable at Kp2 = "
                    f"{Kp2:.4g}, D2 = {D2:.4g}: spectral radius {rho:.6f}")
        u1, u2 = self.dac_peaks(Kp2, D2)
        cap = self.current_margin * self.dac_limit
        if max(u1, u2) > cap:
            return (f"the amplifiers would saturate at Kp2 = {Kp2:.4g}, D2 = {D2:.4g}: DAC peaks "
                    f"{u1:.3g} V and {u2:.3g} V against {cap:.3g} V ({self.current_margin:g} of "
                    f"{self.dac_limit:.3g} V, the current limit over the amplifier's gain)")
        return ""


# ----------------------------------------------------------------- experiments


class _ModelBase:
    """What the model experiments share: the rod and TMD inertia, the criterion, and
    the gains of a list of points as the motor's stiffness and damping."""

    def __init__(self, params, criterion, k_rod, d2, I2):
        t = params.tmd
        self.params, self.criterion = params, criterion
        self.key = study.criterion_key(criterion)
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
        if self.key == "J_ctrl_rms":
            raise TuningError("--criterion rms: white noise gives no rms of the power here")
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


def newton_law(start: Point, settings: NewtonSettings, history: list, *, freq: float, I2: float,
               k_rod: float, gain: float, iterations: int = 20,
               safe: Callable[[Point], bool] = lambda p: True) -> Law:
    """A sound maximizer: Newton on a local quadratic model, in a trust region.

    Each iteration measures J around the centre: two points along each scaled
    coordinate (centred, or one-sided where the safety check refuses a side)
    and one diagonal point (5 experiments; the centre is known from the step
    before), fits the quadratic model through them (gradient and full
    Hessian), and steps to its maximum when the model is concave, else along
    the gradient, never beyond the trust radius and never onto a set `safe`
    refuses (the step is shortened first, at no cost). A step is taken only if
    the measured J rose; the radius grows after good steps and shrinks after
    bad ones, and after a bad step the model is reused. Returns the stop
    reason and the centre it ended on.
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
        while not safe(to_point(z + step_w * scale)) and norm > settings.radius_min:
            step_w /= 2  # never onto a refused set: shorten the step first
            norm /= 2
        predicted = float(gw @ step_w + 0.5 * step_w @ Hw @ step_w)
        rec.update(step=(step_w * scale).tolist(), predicted=predicted, concave=concave)
        floor = max(settings.rel_improvement, 3 * settings.noise) * abs(J0)
        if concave and (norm < settings.tol or predicted <= floor):
            rec["experiments"] = spent
            history.append(rec)
            return "converged", centre.point
        if not safe(to_point(z + step_w * scale)):
            rec["experiments"] = spent
            history.append(rec)
            return "no-progress", centre.point  # pressed against the safe region's edge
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
                return "converged", centre.point
            if radius < settings.radius_min or rejected >= 6:
                return "no-progress", centre.point
    return "iterations", centre.point


METHODS = ("thesis", "newton")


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
                      f"--start KP2 D2")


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
        The stop reason is one of "converged", "iterations", "no-progress",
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
                         safe=lambda p: not safety.check(p))
    measured: list[Measurement] = []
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
    return TuneResult(method, start, point, final.J, final.rms_theta1, stop, history, measured,
                      float(models.effective_stiffness(safety.k_rod, point.Kp2, g)),
                      float(models.active_damping(point.D2, g)))
