"""Tuning with the machine in the loop: experiments on a running E-box.

One run of the E-box loop carries the whole tuning. The loop keeps running
while the tuner changes the TMD controller's gains live
(:meth:`tmd.ebox.LinearController.set`); after each change it waits for the
transient to decay, then measures the criterion over a window, and hands the
measurement to the tuner. A disturbance, the harmonic torque of the thesis
(or one whose frequency drifts), is put on the payload's DAC throughout.

:class:`RigExperiment` gives :func:`tmd.tuning.tune` the same ``measure``
call as the model: the tuner runs unchanged on any backend (the virtual rig,
the emulated E/BOX, the real one). On a backend that is not paced (the
virtual rig running as fast as it can) the loop waits for the tuner between
experiments, so that the same seed gives the same run; on a paced one it keeps
cycling with the last gains while the tuner thinks.

The criteria from measured signals (each signal's component at the
disturbance by a lock-in on its phase, velocities ``j omega Theta``, the
disturbance torque ``T = ampl Ke U1`` from the commanded disturbance):

``mean``, ``rms``
    the PD output's booked power ``tau_cmd (omega1 - omega2)``
    (4.1; ``tau_cmd = ampl Ke U2``), mean or rms;
``partial``
    the same with the torque from the shunt current (5.1);
``total``
    ``partial`` plus ``d2 (omega1 - omega2)^2`` with the
    identified rod damping d2 (5.2);
``extracted``
    ``-tau_shunt omega2``, the power the grounded motor takes out;
``d2``
    ``d2 (omega1 - omega2)^2`` alone;

each over the window's mean input power ``T omega1``; and

``isolation``
    ``|T| / (I1 omega^2 |Theta1|)``, the payload's motion from the
    encoder against a free payload's (larger: it moves less);
``mean-corrected``, ``extracted-corrected``
    ``mean`` and ``extracted`` with the disturbance torque passed through
    the identified actuator lead of the payload motor and the angles
    through the encoders' decoupling resonance (:func:`rig_dynamics`,
    rig.toml): what the measured ones are biased by (the book's
    fig-tuning-bias).

Experiments:

- :class:`RigExperiment` -- experiments on an E-box backend with the loop running;
- :class:`SampledModelExperiment` -- the rig's digital twin: the steady state of the
  sampled closed loop, measured as :class:`RigExperiment` measures;
- :func:`harmonic_disturbance` -- the harmonic disturbance [V] on DAC 1, sample by sample;
- :func:`disturbance_phase` -- its phase [rad], of a fixed or a drifting frequency;
- :func:`stationarity` -- whether the harmonic in a window is the same over its two
  halves, against the sensors' noise.

Criteria:

- :data:`RIG_CRITERIA` -- criterion names (as ``tmd tune --criterion``) -> the key of
  the rig's measurement;
- :func:`rig_criterion_key` -- that key for a name, refused where a corrected criterion
  has nothing to correct;
- :func:`phasor_criteria` -- every criterion from the complex amplitudes at the
  disturbance of the sampled signals;
- :func:`rig_dynamics` -- the identified actuator lead and encoder resonance at a
  frequency;
- :data:`CORRECTED_DYNAMICS` -- the non-idealities the ``-corrected`` criteria undo.

Extremum seeking, for comparison:

- :func:`esc_tune` -- classic extremum-seeking control of (Kp2, D2) on a running E-box;
- :class:`ESCSettings` -- its dither, filters, gain and run length;
- :class:`ESCResult` -- its estimate at the end, the trajectory and the run.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading

import numpy as np

from . import energy
from .ebox import EBox, EndRun, StopRequest, pd_controller
from .params import RigParams
from .tuning import Measurement, Point, TuningError, check_frequency, settle_time
from .tuning.safety import ACTUATOR_POLE_RATIO

__all__ = ["RigExperiment", "SampledModelExperiment", "RIG_CRITERIA", "phasor_criteria",
           "rig_dynamics", "rig_criterion_key", "CORRECTED_DYNAMICS",
           "harmonic_disturbance", "disturbance_phase", "stationarity", "ESCSettings", "ESCResult", "esc_tune"]

#: Criterion names (as ``tmd tune --criterion``) -> the key of the rig's measurement.
RIG_CRITERIA = {"d2": "J", "mean": "J_ctrl_mean", "rms": "J_ctrl_rms", "partial": "J_partial",
                "total": "J_total", "extracted": "J_extracted", "isolation": "J_isolation",
                "mean-corrected": "J_ctrl_mean_corrected",
                "extracted-corrected": "J_extracted_corrected"}

#: The non-idealities (:class:`tmd.virtual.Nonidealities`) that the ``-corrected``
#: criteria undo, by what they undo.
CORRECTED_DYNAMICS = {"actuator_zero": "the payload motor's lead (rig.toml's actuator_zero)",
                      "encoder_resonance": "the encoders' resonance (rig.toml's "
                                           "encoder_resonance)"}


def rig_criterion_key(criterion: str, nonideal=None) -> str:
    """The key of the rig's measurement for `criterion` (a name of :data:`RIG_CRITERIA`).

    A ``-corrected`` criterion undoes the identified actuator lead and encoder resonance;
    on a rig whose `nonideal` (:class:`tmd.virtual.Nonidealities`, a virtual rig's) switches
    either off, as ``--ideal`` does, it would correct for dynamics that are not there (by
    a fifth or more at 30 Hz, the book's bias section), so it is refused there.

    Parameters
    ----------
    criterion : str
        A criterion's name, as ``tmd tune --criterion`` takes it (``"mean"``,
        ``"extracted-corrected"``...).
    nonideal : Nonidealities, optional
        The rig's non-idealities (a virtual rig's ``nonideal``); default: a rig with
        every dynamics of rig.toml (an E/BOX).

    Returns
    -------
    str
        The key of the measurement's criteria (``"J_ctrl_mean"``...).

    Raises
    ------
    TuningError
        An unknown criterion, or a corrected one on a rig without the dynamics.
    """
    if criterion not in RIG_CRITERIA:
        raise TuningError(f"--criterion: unknown criterion {criterion!r}; choose from "
                          f"{', '.join(RIG_CRITERIA)}")
    if criterion.endswith("-corrected") and nonideal is not None:
        missing = [what for name, what in CORRECTED_DYNAMICS.items()
                   if not getattr(nonideal, name, True)]
        if missing:
            raise TuningError(f"--criterion {criterion}: it corrects for {' and '.join(missing)}, "
                              f"which this rig does not have (--ideal?); use "
                              f"--criterion {criterion.removesuffix('-corrected')}")
    return RIG_CRITERIA[criterion]


_STOP = object()


def disturbance_phase(n: int, sample_rate: float, freq) -> np.ndarray:
    """The phase [rad] of a disturbance over n samples: ``2 pi f t``, or for a callable
    `freq(t)` [Hz] (a drifting disturbance) the integral of ``2 pi f``.

    Parameters
    ----------
    n : int
        Samples.
    sample_rate : float
        Sample rate [Hz].
    freq : float or callable
        The disturbance's frequency [Hz], or ``freq(t)`` of the samples' times t [s]
        (an array) for a drifting one.

    Returns
    -------
    ndarray
        The phase at each of the n samples [rad], 0 at the first (the frequency held
        over each sample).

    Examples
    --------
    >>> disturbance_phase(3, 4.0, 1.0) / np.pi
    array([0. , 0.5, 1. ])
    """
    t = np.arange(n) / sample_rate
    f = np.full(n, float(freq)) if not callable(freq) else np.asarray(freq(t), dtype=float)
    return 2 * np.pi * np.concatenate([[0.0], np.cumsum(f[:-1]) / sample_rate])


def harmonic_disturbance(n: int, sample_rate: float, amplitude: float, freq) -> np.ndarray:
    """``amplitude sin(phase)`` [V] over n samples (:func:`disturbance_phase`).

    Parameters
    ----------
    n : int
        Samples.
    sample_rate : float
        Sample rate [Hz].
    amplitude : float
        The disturbance's amplitude on DAC 1 [V].
    freq : float or callable
        The disturbance's frequency [Hz], or ``freq(t)`` [Hz] for a drifting one.

    Returns
    -------
    ndarray
        The disturbance at each of the n samples [V].
    """
    return amplitude * np.sin(disturbance_phase(n, sample_rate, freq))


def _phasor(x, phase):
    """Complex amplitude X of x ~ Re(X exp(j phase)) over the window (a lock-in)."""
    return 2.0 * np.mean(x * np.exp(-1j * phase))


def stationarity(x, phase) -> tuple[float, float]:
    """Is the harmonic in x the same over the window's two halves? A lock-in on each half
    (each a whole number of the disturbance's periods, so neither leaks), against their
    noise.

    Parameters
    ----------
    x : array_like
        The signal over the window, sample by sample (theta1 [rad] in
        :class:`RigExperiment`).
    phase : array_like
        The disturbance's phase at each sample [rad] (:func:`disturbance_phase`).

    Returns
    -------
    change, noise : float
        ``|X_a - X_b| / |X|``, the relative change of the complex amplitude between
        the halves, and its standard deviation from the sensors' noise alone (from
        the first differences of the fit's residual over the whole window); a settled
        window has ``change`` within a few ``noise``. NaN when the window holds fewer
        than two whole periods.
    """
    x, phase = np.asarray(x, dtype=float), np.unwrap(np.asarray(phase, dtype=float))
    rel = phase - phase[0]
    m = int(rel[-1] // (4 * np.pi))  # whole periods in each half
    if m < 1:
        return math.nan, math.nan
    a = rel < 2 * np.pi * m
    b = (rel >= 2 * np.pi * m) & (rel < 4 * np.pi * m)
    Xa, Xb = _phasor(x[a], phase[a]), _phasor(x[b], phase[b])
    X = _phasor(x[a | b], phase[a | b])
    resid = x[a | b] - np.real(X * np.exp(1j * phase[a | b]))
    # each half's phasor: 2 mean(x e^-j phi) over n samples; its noise 2 sigma / sqrt(n)
    # (complex, sqrt(2) sigma / sqrt(n) per part); the difference of the two halves. The
    # sensor noise sigma from the residual's first differences: a transient, smooth at the
    # sample rate, drops out of them, where it would inflate the residual's own spread
    sigma = float(np.std(np.diff(resid))) / math.sqrt(2)
    noise = 2 * sigma * math.sqrt(1 / a.sum() + 1 / b.sum())
    size = abs(X)
    return (float(abs(Xa - Xb) / size), noise / size) if size > 0 else (math.nan, math.nan)


def rig_has_dynamics(backend) -> bool:
    """Whether a rig has the dynamics of rig.toml (the payload motor's lead, the
    encoders' resonance): a virtual rig says so by its non-idealities; any other
    backend (an E/BOX) is taken to have them."""
    nonideal = getattr(backend, "nonideal", None)
    if nonideal is None:
        return True
    return all(getattr(nonideal, name, True) for name in CORRECTED_DYNAMICS)


def rig_dynamics(params: RigParams, w: float) -> tuple[complex, complex]:
    """The identified dynamics between the rig's true states and what the E-box sees, at
    `w` [rad/s]: the payload motor's lead ``(1 + s/wz) / (1 + s/wp)`` (rig.toml's
    actuator_zero, the pole at :data:`ACTUATOR_POLE_RATIO` wz), by which the real
    disturbance torque differs from ``ampl Ke U1``, and the encoders' decoupling
    resonance ``we^2 / (s^2 + 2 ze we s + we^2)`` (encoder_resonance, encoder_damping),
    by which a measured angle differs from the true one.

    Parameters
    ----------
    params : RigParams
        The rig: rig.toml's actuator_zero [Hz], encoder_resonance [Hz] and
        encoder_damping [-].
    w : float
        Angular frequency [rad/s].

    Returns
    -------
    actuator, encoder : complex
        The two frequency responses at ``s = j w``.
    """
    r = params.rig
    s = 1j * w
    wz = 2 * math.pi * r.actuator_zero
    actuator = (1 + s / wz) / (1 + s / (ACTUATOR_POLE_RATIO * wz))
    we, ze = 2 * math.pi * r.encoder_resonance, r.encoder_damping
    encoder = we**2 / (s * s + 2 * ze * we * s + we**2)
    return complex(actuator), complex(encoder)


def phasor_criteria(params: RigParams, w: float, Th1, Th2, U2, Ush, Exc, *, delay: int,
                    d2: float, dynamics: tuple[complex, complex] | None = None) -> dict:
    """Every criterion from the complex amplitudes at the disturbance of the sampled
    signals: theta1, theta2 [rad], the TMD's PD output U2 and the disturbance Exc on
    DAC 1 [V], the shunt voltage Ush [V]; `w` the disturbance [rad/s].

    Velocities are ``j w Theta``; mean powers ``Re(P conj(Q)) / 2``. An output
    computed at sample k acts from k + `delay` on, held over one sample: the held
    torque's fundamental lags the outputs by (delay + 1/2) samples. The shunt
    sampled at k reads the current held over the sample before, whose fundamental
    is half a sample later than that reading.

    `dynamics` (:func:`rig_dynamics`: the actuator's and the encoders' responses) gives
    the ``*_corrected`` keys: the disturbance torque times the actuator's response, the
    angles over the encoders'. Without it (a twin that has neither) they are the plain ones.

    Parameters
    ----------
    params : RigParams
        The rig: the torque per volt ``ampl Ke`` [N m/V], the shunt, the E-box's sample
        rate [Hz] and I1 [kg m^2].
    w : float
        The disturbance's angular frequency [rad/s].
    Th1, Th2 : complex
        Complex amplitudes of theta1 and theta2 [rad].
    U2 : complex
        Complex amplitude of the TMD's PD output [V].
    Ush : complex
        Complex amplitude of the shunt voltage [V].
    Exc : complex
        Complex amplitude of the disturbance on DAC 1 [V].
    delay : int
        Samples from computing an output to its acting.
    d2 : float
        The identified rod damping [N m s/rad], for ``J`` and ``J_total``.
    dynamics : tuple of complex, optional
        The actuator's and the encoders' responses at `w` (:func:`rig_dynamics`).

    Returns
    -------
    dict
        The criteria keyed as the values of :data:`RIG_CRITERIA` (``J``,
        ``J_ctrl_mean``, ``J_ctrl_rms``, ``J_partial``, ``J_total``, ``J_extracted``,
        ``J_isolation``, ``J_ctrl_mean_corrected``, ``J_extracted_corrected``) [-],
        and the mean input powers ``p_in`` and ``p_in_corrected`` [W].
    """
    a, g, fs = params.actuators, params.gain, float(params.ebox.sample_rate)
    W1, W2 = 1j * w * Th1, 1j * w * Th2
    E = W1 - W2
    half = np.exp(0.5j * w / fs)
    late = np.exp(-1j * w * delay / fs) / half
    T = g * Exc * late
    tau_cmd = g * U2 * late
    tau_shunt = energy.torque_from_shunt(Ush, a.shunt, a.Ke) * half

    def mean(P, Q):
        return 0.5 * float(np.real(P * np.conj(Q)))

    def rms(P, Q):  # rms of the product of two sinusoids of complex amplitudes P, Q
        return math.sqrt(mean(P, Q) ** 2 + abs(P * Q) ** 2 / 8)

    p_in = mean(T, W1)
    d2_power = 0.5 * d2 * abs(E) ** 2
    if dynamics is None:
        p_in_c = p_in
        mean_c, extracted_c = mean(tau_cmd, E) / p_in, -mean(tau_shunt, W2) / p_in
    else:
        actuator, encoder = dynamics
        Tc, W1c, W2c = T * actuator, W1 / encoder, W2 / encoder
        p_in_c = mean(Tc, W1c)
        mean_c = mean(tau_cmd, W1c - W2c) / p_in_c
        extracted_c = -mean(tau_shunt, W2c) / p_in_c
    return {
        "J": d2_power / p_in,
        "J_ctrl_mean": mean(tau_cmd, E) / p_in,
        "J_ctrl_rms": rms(tau_cmd, E) / p_in,
        "J_partial": mean(tau_shunt, E) / p_in,
        "J_total": (mean(tau_shunt, E) + d2_power) / p_in,
        "J_extracted": -mean(tau_shunt, W2) / p_in,
        # the payload's motion from the encoder: the torque over a free payload's response
        "J_isolation": abs(T) / (params.tmd.I1 * w * w * abs(Th1)) if abs(Th1) > 0 else math.inf,
        "p_in": p_in,
        "p_in_corrected": p_in_c,
        "J_ctrl_mean_corrected": mean_c,
        "J_extracted_corrected": extracted_c,
    }


class SampledModelExperiment:
    """The rig's digital twin: the steady state of the sampled closed loop, as the E-box
    runs it (:func:`tmd.tuning.sampled_closed_loop`: held outputs, backward-difference
    derivatives, the computation delay), measured the way :class:`RigExperiment` measures
    (:func:`phasor_criteria`). It predicts what the ideal rig gives, where the
    continuous model of chapter 4 does not: where the motor cancels most of the rod
    (Kp2 near -K_rod/(Ke ampl), the low frequencies) the held stiffness alone adds damping
    of the order of abs(Kp2) Ke ampl / (2 fs).

    Parameters as :class:`RigExperiment`; `delay` in samples (the E-box's 1). With
    `dynamics` the rig's own dynamics of rig.toml are in the twin's loop (the payload
    motor's lead, the encoders' resonance: :func:`tmd.tuning.sampled_closed_loop`) and
    the twin measures as the rig does, from the encoders' angles, its ``-corrected``
    criteria corrected by :func:`rig_dynamics`: without them, at 70 Hz the twin is 3 to
    9 % above what the rig measures, and its peak lies elsewhere.
    """

    def __init__(self, params: RigParams, freq: float, criterion: str = "mean", *,
                 disturbance_V: float, delay: int = 1, d2=None, window: float = 1.0,
                 settle_max: float = 3.0, dynamics: bool = False):
        fs = float(params.ebox.sample_rate)
        check_frequency(freq, fs)
        self.params, self.freq, self.criterion = params, float(freq), criterion
        self.key = rig_criterion_key(criterion)
        self.disturbance_V, self.delay = float(disturbance_V), int(delay)
        self.d2 = params.tmd.d2 if d2 is None else float(d2)
        self.window, self.settle_max = max(window, 10.0 / freq), settle_max
        self.dynamics = bool(dynamics)
        self.protocol = None
        self._mech = None

    def measure(self, points: list[Point]) -> list[Measurement]:
        p = self.params
        out = []
        for pt, (crit, th1) in zip(points, self._criteria(points)):
            settle = min(max(settle_time(p, pt.Kp2, pt.D2, d2=self.d2, delay=self.delay,
                                         dynamics=self.dynamics), 0.2), self.settle_max)
            out.append(Measurement(pt, float(crit[self.key]), float(abs(th1) / math.sqrt(2)),
                                   settle + self.window, crit))
        return out

    def values(self, points: list[Point]) -> np.ndarray:
        """The criterion at each point, without the rest of a measurement (the settle
        time): what a tuner that uses this twin as its prior asks of it."""
        return np.array([crit[self.key] for crit, _ in self._criteria(points)], dtype=float)

    def criteria(self, points: list[Point]) -> list[dict]:
        """Every criterion at each point (:func:`phasor_criteria`: the keys of
        :data:`RIG_CRITERIA`, the input power ``p_in``...)."""
        return [crit for crit, _ in self._criteria(points)]

    def _criteria(self, points):
        """Each point's criteria (:func:`phasor_criteria`) and theta1's complex amplitude
        (the steady states of all points solved at once)."""
        from .tuning.safety import _close_loop, _held_mechanics

        if not points:
            return
        p, fs = self.params, float(self.params.ebox.sample_rate)
        w = 2 * math.pi * self.freq
        z = np.exp(1j * w / fs)
        shunt_gain = p.actuators.ampl * p.actuators.shunt
        if self._mech is None:  # held once: only the gains change between points
            self._mech = _held_mechanics(p, d2=self.d2, dynamics=self.dynamics)
        kp = np.array([pt.Kp2 for pt in points], dtype=float)
        dd = np.array([pt.D2 for pt in points], dtype=float)
        M = _close_loop(self._mech, kp, dd, p.payload.K1, p.payload.D1, fs, self.delay)
        n, nm = M.shape[-1], self._mech[0].shape[0]
        exc = -1j * self.disturbance_V  # V sin(w t) = Re(-j V exp(j w t))
        b = np.zeros(n, dtype=complex)
        if self.delay == 0:
            b[:nm] = self._mech[1][:, 0] * exc
        else:
            b[nm + 2] = exc  # the disturbance enters with DAC 1's output, one sample late
        X = np.linalg.solve(z * np.eye(n) - M, np.broadcast_to(b, M.shape[:-1])[..., None])[..., 0]
        Y = X[:, :nm] @ self._mech[2].T  # the angles as the encoders give them
        dynamics = rig_dynamics(p, w) if self.dynamics else None
        for i, pt in enumerate(points):
            th1, th2 = Y[i, 0], Y[i, 1]
            e, e_prev = th1 - th2, X[i, nm + 1]
            u2 = pt.Kp2 * e + pt.D2 * fs * (e - e_prev)  # the PD's backward difference
            ush = shunt_gain * u2 * z ** (-(1 + self.delay))  # the current held before
            yield phasor_criteria(p, w, th1, th2, u2, ush, exc, delay=self.delay,
                                  d2=self.d2, dynamics=dynamics), th1

    def describe(self) -> dict:
        return {"runner": "sampled-model", "criterion": self.key, "delay_samples": self.delay,
                "disturbance_V": self.disturbance_V, "d2": self.d2,
                "rig_dynamics": self.dynamics}


@dataclasses.dataclass
class _Request:
    point: Point
    settle: int  # samples
    window: int  # samples
    prepared: tuple | None = None  # the PD's matrices, built in the tuner's thread
    extends: bool = False  # the same gains measured again: the window before was not settled


class _TuningLoop:
    """The controller of the tuning run: the payload's and the TMD's PD controllers,
    with the gains set, settled and measured on request."""

    def __init__(self, exp: "RigExperiment", exc1: np.ndarray, phase: np.ndarray):
        p = exp.params.payload
        self.exp = exp
        self.pd = pd_controller(K1=p.K1, D1=p.D1, Kp2=0.0, D2=0.0)
        self.exc1, self.phase_ref = exc1, phase
        self.k = 0
        self.req: _Request | None = None
        self.phase = "idle"
        self.count = 0
        self.buf = None
        self.schedule: list[dict] = []

    def reset(self, fs):
        self.pd.reset(fs)

    def skip(self, missed, y_before, y_after, fs):
        self.pd.skip(missed, y_before, y_after, fs)

    def span(self, limit: int):
        """(the PD, m): the next m calls would only run the PD and count the settling
        down, or fill the window, which :meth:`absorb` does from their samples; the
        calls that start or end a phase are the loop's own."""
        if self.phase == "settle":
            m = self.count - 1
        elif self.phase == "measure":
            m = self.req.window - self.count - 1
        else:
            m = 0
        return self.pd, max(0, min(m, limit))

    def absorb(self, y: np.ndarray, u: np.ndarray) -> None:
        """What the calls of :meth:`span`'s stretch would have done, from its
        measurements `y` (m, 4) and the PD's outputs `u` (m, 2)."""
        m = y.shape[0]
        if self.phase == "measure":
            k = np.minimum(np.arange(self.k, self.k + m), self.exc1.size - 1)
            rows = self.buf[self.count:self.count + m]
            rows[:, :3] = y[:, :3]
            rows[:, 3] = u[:, 1]
            rows[:, 4] = u[:, 0] + self.exc1[k]
            rows[:, 5] = self.exc1[k]
            rows[:, 6] = self.phase_ref[k]
        self.count += m if self.phase == "measure" else -m
        self.k += m

    def __call__(self, y, fs):
        u = self.pd(y, fs)
        exp = self.exp
        if self.phase == "idle":
            try:
                req = exp._requests.get() if exp.block else exp._requests.get_nowait()
            except queue.Empty:
                req = None
            if req is _STOP:
                raise EndRun("the tuner is done")
            if req is not None:
                self.req = req
                self.pd.swap(req.prepared)  # by reference, from the next sample
                self.phase, self.count = "settle", req.settle
                self.schedule.append({"sample": self.k + 1, "Kp2": req.point.Kp2,
                                      "D2": req.point.D2, "settle": req.settle,
                                      "window": req.window, "extends": req.extends})
        elif self.phase == "settle":
            self.count -= 1
            if self.count <= 0:
                self.phase, self.count = "measure", 0
                self.buf = np.empty((self.req.window, 7))
        if self.phase == "measure":
            k = min(self.k, self.exc1.size - 1)
            self.buf[self.count] = (y[0], y[1], y[2], u[1], u[0] + self.exc1[k], self.exc1[k],
                                    self.phase_ref[k])
            self.count += 1
            if self.count == self.req.window:
                start = self.k + 1 - self.req.window
                exp._results.put((self.req, self.buf, start))  # measured in the tuner's thread
                self.phase = "idle"
        self.k += 1
        return u


class RigExperiment:
    """Experiments on an E-box backend with the loop running (machine in the loop).

    Parameters
    ----------
    params : RigParams
    backend : object
        An E-box backend (:class:`tmd.virtual.VirtualRig`,
        :class:`tmd.ebox.EtherCATBackend`).
    freq : float or callable
        Disturbance frequency [Hz], or ``freq(t)`` for a drifting one (then
        `nominal_freq` is the one the settling and the window are sized for).
    criterion : str
        A name of :data:`RIG_CRITERIA`.
    disturbance_V : float
        Amplitude of the disturbance on DAC 1 [V].
    window : float
        Measuring window [s]; at least 10 periods of the disturbance.
    settle_max : float
        Upper bound of the settle time [s]: after a gain change the tuner waits
        for the slowest mode of the closed loop (from the identified damping,
        :func:`tmd.tuning.settle_time`) to decay to 1 %, at least 0.2 s, at most
        this.
    max_seconds : float
        The run's length at most [s] (the loop is planned for it; a tuning that
        needs more stops with reason "aborted").
    realtime : bool
        Pace the loop to the sample rate (always on a real E/BOX).
    max_limit_fraction : float
        A window with more of its samples at the amplifiers' current limit
        stops the tuning (reason "limit").
    d2 : float, optional
        The identified rod damping [N m s/rad] for the ``total`` and ``d2``
        criteria (default from tmd.toml).
    delay : int, optional
        Samples from computing an output to its acting (default the backend's
        ``delay_samples``, else the E-box's 1): the torques' phasors are
        corrected for it and for the hold.
    observer : callable, optional
        ``observer(measurement, window, first_sample, sample_rate)`` after each
        experiment, in the tuner's thread (for example :meth:`tmd.rerun_log.TuningLog.experiment`).
    max_extensions : int
        A window whose two halves disagree beyond their noise (:func:`stationarity`
        of theta1: more than 4 noise deviations and 0.5 %) is measured again with the
        same gains, at most this many times (each a window more of rig time); a
        point still moving then is kept, flagged (``criteria["stationary"] = 0``).
    """

    def __init__(self, params: RigParams, backend, freq, criterion: str = "mean", *,
                 disturbance_V: float, window: float = 1.0, settle_max: float = 3.0,
                 max_seconds: float = 600.0, realtime: bool = False,
                 max_limit_fraction: float = 0.01, d2=None, nominal_freq=None, delay=None,
                 observer=None, max_extensions: int = 2, dynamics: bool | None = None):
        fs = float(params.ebox.sample_rate)
        #: The settling is computed with rig.toml's dynamics in the loop (default: unless
        #: the backend is a virtual rig without them).
        self.dynamics = rig_has_dynamics(backend) if dynamics is None else bool(dynamics)
        self.nominal_freq = float(nominal_freq if nominal_freq is not None else
                                  (freq if not callable(freq) else math.nan))
        check_frequency(self.nominal_freq, fs)
        key = rig_criterion_key(criterion, getattr(backend, "nonideal", None))
        for name, v in (("window", window), ("settle_max", settle_max),
                        ("max_seconds", max_seconds), ("disturbance_V", disturbance_V)):
            if not (math.isfinite(v) and v > 0):
                raise TuningError(f"{name} must be positive, got {v!r}")
        self.params, self.backend, self.freq = params, backend, freq
        self.criterion, self.key = criterion, key
        self.protocol = None
        self.disturbance_V = float(disturbance_V)
        self.window = max(window, 10.0 / self.nominal_freq)
        self.settle_max, self.max_seconds = settle_max, max_seconds
        self.realtime = realtime
        self.max_limit_fraction = max_limit_fraction
        self.d2 = params.tmd.d2 if d2 is None else float(d2)
        self.delay = int(getattr(backend, "delay_samples", 1) if delay is None else delay)
        self.sample_rate = fs
        # the loop may wait for the tuner between samples only on a rig that can wait: an
        # E/BOX's watchdog trips after ~100 ms without frames (can_wait False)
        self.block = (not (realtime or getattr(backend, "needs_realtime", False))
                      and getattr(backend, "can_wait", True))
        self._requests: queue.Queue = queue.Queue()
        self._results: queue.Queue = queue.Queue()
        self._thread = None
        self.observer = observer
        self.max_extensions = int(max_extensions)
        self.extensions = 0  # windows measured again, over the run
        self.windows: list[tuple[int, int]] = []  # (first sample, samples) of each window
        self.run = None
        self.error: BaseException | None = None
        self.loop: _TuningLoop | None = None

    # -- the loop ------------------------------------------------------------------
    def start(self) -> "RigExperiment":
        """Start the loop with the disturbance on and the TMD controller off."""
        n = int(round(self.max_seconds * self.sample_rate))
        phase = disturbance_phase(n, self.sample_rate, self.freq)
        exc = np.zeros((n, 2))
        exc[:, 0] = self.disturbance_V * np.sin(phase)
        box = EBox(self.backend, self.params)
        box.check(self.max_seconds, exc)  # refuse what the rig cannot do before anything runs
        self.loop = _TuningLoop(self, exc[:, 0], phase)
        self._stop = StopRequest()

        def target():
            try:
                self.run = box.run(self.loop, self.max_seconds, exc, per_sample=True,
                                   realtime=self.realtime, stop=self._stop)
            except BaseException as e:  # noqa: BLE001 - handed to the tuner
                self.error = e
            finally:
                self._results.put(None)  # wake a waiting tuner

        self._thread = threading.Thread(target=target, name="tuning-loop", daemon=True)
        self._thread.start()
        return self

    def close(self):
        """End the run (the outputs ramped to 0 V) and return it."""
        if self._thread is None:
            return self.run
        self._requests.put(_STOP)
        self._thread.join()
        self._thread = None
        if self.error is not None:
            raise self.error
        return self.run

    def __enter__(self):
        return self.start()

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:  # a Ctrl-C or a fault in the tuner: the run is aborted
            self._stop.request(f"interrupted ({exc_type.__name__} in the tuner)")
        self.close()
        return False

    # -- measuring -----------------------------------------------------------------
    def _settle_samples(self, p: Point) -> int:
        ts = settle_time(self.params, p.Kp2, p.D2, d2=self.d2, delay=self.delay,
                         dynamics=self.dynamics)
        return int(round(min(max(ts, 0.2), self.settle_max) * self.sample_rate))

    def measure(self, points: list[Point]) -> list[Measurement]:
        """Command each set in turn, let it settle, measure over the window."""
        if self._thread is None:
            raise TuningError("the rig experiment is not running: use it as a context manager")
        out = []
        window = int(round(self.window * self.sample_rate))
        for p in points:
            prepared = self.loop.pd.prepare(self.sample_rate, Kp2=p.Kp2, D2=p.D2)
            req = _Request(p, self._settle_samples(p), window, prepared)
            spent = 0.0
            for extension in range(self.max_extensions + 1):
                self._requests.put(req)
                got = self._results.get()
                if got is None:  # the run ended: a fault, Ctrl-C, or its planned length
                    break
                done, window_samples, start = got
                m = self._measurement(done, window_samples)  # in the tuner's thread
                self.windows.append((start, len(window_samples)))
                spent += m.seconds
                if m.criteria.get("stationary", 1.0) or extension == self.max_extensions:
                    break
                self.extensions += 1  # still moving: the same gains, one window more
                req = _Request(p, 0, window,
                               self.loop.pd.prepare(self.sample_rate, Kp2=p.Kp2, D2=p.D2),
                               extends=True)
            if got is None:
                run = self.run
                why = (f"{type(self.error).__name__}: {self.error}" if self.error else
                       run.reason if run is not None and run.reason else
                       f"the run reached its planned {self.max_seconds:g} s")
                out.append(Measurement(p, math.nan, aborted=why))
                self._results.put(None)  # every later call sees the end too
                break
            m.seconds = spent
            if self.observer is not None:
                self.observer(m, window_samples, start, self.sample_rate)
            out.append(m)
        return out

    def _measurement(self, req: _Request, buf: np.ndarray) -> Measurement:
        """The criteria of one window (theta1, theta2, u_shunt, u2, dac1, exc, phase).

        Each signal's component at the disturbance is taken by a lock-in on the
        disturbance's own phase (:func:`phasor_criteria`): the encoders' counts
        and the sensors' noise, broadband, average out, where products of
        differentiated counts would bias the criteria (the D2 term and the
        velocity share the same quantization noise).
        """
        fs = self.sample_rate
        th1, th2, ush, u2, dac1, exc, phase = buf.T
        w = float(np.mean(np.gradient(np.unwrap(phase), 1.0 / fs)))  # angular frequency
        crit = phasor_criteria(self.params, w, _phasor(th1, phase), _phasor(th2, phase),
                               _phasor(u2, phase), _phasor(ush, phase), _phasor(exc, phase),
                               delay=self.delay, d2=self.d2,
                               dynamics=rig_dynamics(self.params, w))
        limit = 0.999 * self.params.drive_limit_V
        at_limit = float(np.mean((np.abs(dac1) >= limit) | (np.abs(u2) >= limit)))
        J = float(crit[self.key]) if crit["p_in"] > 0 else math.nan
        change, noise = stationarity(th1, phase)
        crit["stationarity_change"], crit["stationarity_noise"] = change, noise
        crit["stationary"] = float(not change > max(4 * noise, 5e-3))
        return Measurement(req.point, J, float(np.sqrt(np.mean(th1 * th1))),
                           (req.settle + req.window) / fs, crit, limit_fraction=at_limit)

    def controller_off(self) -> Measurement:
        """One experiment with the TMD controller off (Kp2 = D2 = 0, the bare rod): the
        reference the tuned payload motion is compared with on a rig."""
        (m,) = self.measure([Point(0.0, 0.0)])
        return m

    def record_settings(self, **extra) -> dict:
        """What a run file of this tuning holds as its experiment: the settings, the
        schedule of gain changes (first sample, gains, settle and window samples), the
        measuring windows and `extra` (the result, the stop reason...)."""
        from .files import plain

        return plain({"kind": "tune", "freq_hz": self.nominal_freq, **self.describe(),
                      "schedule": self.loop.schedule if self.loop else [],
                      "windows": self.windows, **extra})

    def describe(self) -> dict:
        return {"runner": "rig", "criterion": self.key, "window_s": self.window,
                "delay_samples": self.delay,
                "settle_max_s": self.settle_max, "disturbance_V": self.disturbance_V,
                "d2": self.d2, "realtime": self.realtime,
                "blocking_between_experiments": self.block,
                "max_extensions": self.max_extensions, "extensions": self.extensions}


# ------------------------------------------------------------ extremum seeking


@dataclasses.dataclass(frozen=True)
class ESCSettings:
    """Classic extremum-seeking control of the two gains, for comparison.

    The gains are dithered sinusoidally about their estimate, in the scaled
    coordinates of the Newton tuner (effective stiffness over I2 omega^2, and
    log10 D2), each at its own frequency; the criterion, estimated continuously
    by a lock-in with a low-pass of `lowpass` Hz, is high-passed (`highpass` Hz),
    demodulated by each dither and integrated into the estimate.
    """

    dither: tuple = (0.03, 0.15)  # amplitudes: stiffness share, decades of D2
    freqs: tuple = (0.2, 0.13)  # Hz, distinct so the two gradients separate
    gain: float = 0.5  # integrator gain per unit of J's relative change [1/s]
    highpass: float = 0.03  # Hz
    lowpass: float = 2.0  # Hz, of the criterion's lock-in (two poles)
    update: int = 16  # samples between updates of the estimate
    seconds: float = 120.0  # length of the run


@dataclasses.dataclass
class ESCResult:
    """What :func:`esc_tune` returns: the estimate at the end (`point`) and the
    criterion's last lock-in estimate there (`J`), the `trajectory` of the estimate (t
    [s], Kp2, D2, J at each update), the updates the safety check held back
    (`refused`), why the run ended (`stop_reason`), the `run` itself, and the `start`
    (set by :func:`tmd.tuning.run_tuning`)."""

    point: Point
    J: float
    trajectory: dict  # t [s], Kp2, D2, J (the estimate, at each update)
    refused: int  # updates the safety check held back
    stop_reason: str
    run: object = None
    start: Point | None = None

    def seconds_to_within(self, J_opt: float, rel: float = 0.01) -> float | None:
        """Rig-seconds until the lock-in estimate of J stays within `rel` of J_opt."""
        J = np.asarray(self.trajectory["J"])
        t = np.asarray(self.trajectory["t"])
        ok = J >= J_opt - rel * abs(J_opt)
        if not ok[-1]:
            return None
        bad = np.flatnonzero(~ok)
        return float(t[bad[-1] + 1]) if bad.size else float(t[0])


class _ESCLoop:
    """The controller of an extremum-seeking run."""

    def __init__(self, params, safety, freq, key, settings, start, phase, exc1, d2, delay):
        from .tuning import _scales

        p = params.payload
        self.params, self.safety, self.key, self.s = params, safety, key, settings
        self.pd = pd_controller(K1=p.K1, D1=p.D1, Kp2=start.Kp2, D2=start.D2)
        self.to_z, self.to_point = _scales(freq, safety.I2, safety.k_rod, params.gain)
        self.z = self.to_z(start)
        self.exc1 = exc1
        self.d2, self.delay = d2, delay
        self.fs = float(params.ebox.sample_rate)
        self.alpha = 1 - math.exp(-2 * math.pi * settings.lowpass / self.fs)
        self.P = [0j] * 5  # theta1, theta2, u2, u_shunt, exc
        self.P1 = [0j] * 5  # the first of the lock-in's two poles
        # 2 exp(-j phase) of every sample, once: the lock-in's per-sample work in Python
        # scalars (a run calls it fs times a rig-second; small numpy arrays cost ~5x more)
        self.rotor_array = 2.0 * np.exp(-1j * np.asarray(phase))
        self.rotor = self.rotor_array.tolist()
        self._weights = {}  # stretch length -> the lock-in's closed-form weights (absorb)
        self.w = 2 * math.pi * freq
        self.dynamics = rig_dynamics(params, self.w)  # what the -corrected criteria undo
        self.checked = None  # the estimate around which every dithered set was found safe
        self.k = 0
        self.J_lp = None
        self.J_hp = 0.0
        self.last = None
        self.refused = 0
        self.traj = {"t": [], "Kp2": [], "D2": [], "J": []}
        self.point = start

    def reset(self, fs):
        self.pd.reset(fs)

    def _lock_in(self, y, u) -> None:
        """One sample of the criterion's lock-in, in Python scalars (see `rotor`)."""
        k = min(self.k, self.exc1.size - 1)
        rot, a_ = self.rotor[k], self.alpha
        P, P1 = self.P, self.P1
        for i, v in enumerate((float(y[0]), float(y[1]), float(u[1]), float(y[2]),
                               float(self.exc1[k]))):
            P1[i] += a_ * (v * rot - P1[i])
            P[i] += a_ * (P1[i] - P[i])
        self.k += 1

    def span(self, limit: int):
        """(the PD, m): the calls up to the next update only run the PD and the lock-in."""
        return self.pd, min(-(self.k + 1) % self.s.update, limit)

    def absorb(self, y: np.ndarray, u: np.ndarray) -> None:
        """The lock-in over :meth:`span`'s stretch, from its measurements and the PD's
        outputs: its state at the stretch's end in closed form (two equal poles b = 1 -
        alpha over m samples: P1 -> b^m P1 + sum_j alpha b^(m-1-j) x_j, P -> b^m P + m
        alpha b^m P1 + sum_j alpha^2 (m - j) b^(m-1-j) x_j), which is all an update reads."""
        m = y.shape[0]
        k = np.minimum(np.arange(self.k, self.k + m), self.exc1.size - 1)
        x = np.empty((m, 5))
        x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, 4] = y[:, 0], y[:, 1], u[:, 1], y[:, 2], \
            self.exc1[k]
        x = x * self.rotor_array[k, None]
        if m not in self._weights:
            a, j = self.alpha, np.arange(m)
            bj = (1 - a) ** (m - 1 - j)
            self._weights[m] = ((1 - a) ** m, a * bj, a * a * (m - j) * bj)
        bm, w1, w2 = self._weights[m]
        P1, P = np.array(self.P1), np.array(self.P)
        self.P = (bm * P + m * self.alpha * bm * P1 + w2 @ x).tolist()
        self.P1 = (bm * P1 + w1 @ x).tolist()
        self.k += m

    def __call__(self, y, fs):
        u = self.pd(y, fs)
        self._lock_in(y, u)
        if self.k % self.s.update:
            return u
        t = self.k / fs
        if t < 1.0:  # let the lock-in fill and the start settle
            return u
        crit = phasor_criteria(self.params, self.w, *self.P, delay=self.delay, d2=self.d2,
                               dynamics=self.dynamics)
        J = crit[self.key] if crit["p_in"] > 0 else math.nan
        if not math.isfinite(J):
            raise EndRun(f"the criterion is not finite at t = {t:.2f} s")
        dt = self.s.update / fs
        if self.J_lp is None:
            self.J_lp, self.last = J, J
        # washout: J_hp = J - (its slow mean)
        beta = 1 - math.exp(-2 * math.pi * self.s.highpass * dt)
        self.J_lp += beta * (J - self.J_lp)
        self.J_hp = J - self.J_lp
        a = np.array(self.s.dither)
        wd = 2 * math.pi * np.array(self.s.freqs)
        grad = 2.0 / a * self.J_hp / max(abs(self.J_lp), 1e-12) * np.sin(wd * t)
        z_new = self.z + self.s.gain * dt * grad * a  # a step of gain x dither per unit gradient
        if self.checked is None or np.any(np.abs(z_new - self.checked) > 0.25 * a):
            # every set the dither reaches around the new estimate, checked before use
            box = [z_new + a * np.array(c) for c in ((1.5, 1.5), (1.5, -1.5), (-1.5, 1.5),
                                                     (-1.5, -1.5))]
            if all(not self.safety.check(self.to_point(b)) for b in box):
                self.checked = z_new
            else:
                self.refused += 1  # hold the estimate where it was
                z_new = self.z
        self.z = z_new
        cmd = self.to_point(self.z + a * np.sin(wd * (t + dt)))
        self.point = cmd
        self.pd.set(Kp2=cmd.Kp2, D2=cmd.D2)
        est = self.to_point(self.z)
        self.traj["t"].append(t)
        self.traj["Kp2"].append(est.Kp2)
        self.traj["D2"].append(est.D2)
        self.traj["J"].append(float(J))
        return u


def esc_tune(params: RigParams, backend, freq: float, criterion: str, safety, *,
             disturbance_V: float, start: Point, settings: ESCSettings = ESCSettings(),
             d2=None, realtime: bool = False) -> ESCResult:
    """Classic extremum-seeking control of (Kp2, D2) on a running E-box.

    Every dithered set is checked by `safety` before it is commanded (an update
    it refuses is held back). Returns the estimate at the end, the trajectory of
    the estimate and of the criterion's lock-in estimate, and the run.

    Parameters
    ----------
    params : RigParams
    backend : object
        An E-box backend (:class:`tmd.virtual.VirtualRig`,
        :class:`tmd.ebox.EtherCATBackend`).
    freq : float
        Disturbance frequency [Hz].
    criterion : str
        A name of :data:`RIG_CRITERIA` (:func:`rig_criterion_key`).
    safety : Safety
        The safe sets of gains (:class:`tmd.tuning.Safety`); the start must be one.
    disturbance_V : float
        Amplitude of the disturbance on DAC 1 [V].
    start : Point
        The gains Kp2 [V/rad] and D2 [V s/rad] the estimate starts from.
    settings : ESCSettings, optional
        The dither, the filters, the integrator's gain and the run's length.
    d2 : float, optional
        The identified rod damping [N m s/rad] for the ``total`` and ``d2`` criteria
        (default from tmd.toml).
    realtime : bool, optional
        Pace the loop to the sample rate (always on a real E/BOX).

    Returns
    -------
    ESCResult
        ``point`` the estimate at the end, ``J`` the criterion's last lock-in estimate
        (NaN without an update), ``trajectory``, ``refused`` the updates held back,
        ``stop_reason`` (``"seconds"`` when the run lasted ``settings.seconds``,
        ``"ended"`` when the criterion was not finite, ``"aborted"``) and ``run``;
        ``start`` is left None.

    Raises
    ------
    TuningError
        A frequency the E-box cannot sample, an unknown criterion, or a start that
        `safety` refuses.
    """
    check_frequency(freq, float(params.ebox.sample_rate))
    key = rig_criterion_key(criterion, getattr(backend, "nonideal", None))
    why = safety.check(start)
    if why:
        raise TuningError(f"the start point is not safe: {why}")
    fs = float(params.ebox.sample_rate)
    n = int(round(settings.seconds * fs))
    phase = disturbance_phase(n, fs, freq)
    exc = np.zeros((n, 2))
    exc[:, 0] = disturbance_V * np.sin(phase)
    box = EBox(backend, params)
    box.check(settings.seconds, exc)
    d2 = params.tmd.d2 if d2 is None else float(d2)
    loop = _ESCLoop(params, safety, freq, key, settings, start, phase,
                    exc[:, 0], d2, int(getattr(backend, "delay_samples", 1)))
    run = box.run(loop, settings.seconds, exc, per_sample=True, realtime=realtime)
    est = loop.to_point(loop.z)
    J = loop.traj["J"][-1] if loop.traj["J"] else math.nan
    reason = "aborted" if run.aborted else ("ended" if "ended by the controller" in run.reason
                                            else "seconds")
    return ESCResult(est, J, loop.traj, loop.refused, reason, run)
