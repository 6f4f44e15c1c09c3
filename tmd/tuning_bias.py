"""The criterion a rig measures against the one its true states give (the bias).

:class:`tmd.tuning_rig.RigExperiment` measures every criterion through the rig's
sensors and actuators: the disturbance torque as ``ampl Ke U1`` from the commanded
voltage, the velocities from the encoders. On the virtual rig the true states are at
hand: :class:`RecordingRig` is a :class:`tmd.virtual.VirtualRig` that keeps, sample by
sample, its mechanical state and the currents it applied, and :func:`true_criteria`
computes the same criteria from them over a measuring window -- the torques the
motors really put on the inertias (through the payload motor's lead), the true
angles and velocities. Where the two differ is the measuring chain's bias; the
``*-corrected`` criteria of :mod:`tmd.tuning_rig` remove the part the identified
dynamics explain (:func:`tmd.tuning_rig.rig_dynamics`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from .tuning_rig import _phasor, disturbance_phase
from .virtual import VirtualRig

__all__ = ["RecordingRig", "true_criteria", "bias_sweep", "peak", "TRUE_KEYS", "MEASURED_KEYS"]

#: The criteria :func:`true_criteria` gives, keyed as :data:`tmd.tuning_rig.RIG_CRITERIA`'s.
TRUE_KEYS = ("J_ctrl_mean", "J_extracted", "J_isolation")


class RecordingRig(VirtualRig):
    """A virtual rig that records its true state before each sample and the motor
    currents applied over it (the per-sample path that :class:`RigExperiment` drives).

    After a run: ``x`` (n + 1, states) with ``x[k]`` the state at sample k, ``current``
    (n, 2) the currents held from k to k + 1.
    """

    def start(self, n_max: int) -> np.ndarray:
        y = super().start(n_max)
        self.x = np.zeros((n_max + 1, self.A.shape[0]))
        self.current = np.zeros((n_max, 2))
        return y

    def exchange(self, u):
        k = self._k
        out = super().exchange(u)
        self.current[k] = self._i
        self.x[k + 1] = self._x
        return out


def true_criteria(rig: RecordingRig, start: int, n: int, freq: float,
                  disturbance: np.ndarray) -> dict:
    """The criteria of one measuring window from the rig's true states.

    Parameters
    ----------
    rig : RecordingRig
        After a run.
    start, n : int
        The window's first sample and length (:attr:`RigExperiment.windows`).
    freq : float
        The disturbance [Hz].
    disturbance : ndarray
        The disturbance on DAC 1 [V] at every sample of the run (as commanded).

    Returns
    -------
    dict
        ``J_ctrl_mean`` (the TMD motor's true torque times the true relative velocity),
        ``J_extracted`` (minus its torque times the TMD's velocity), each over the true
        input power of the disturbance torque (the disturbance's current through the
        payload motor's lead, as the rig applies it), ``J_isolation`` (as the rig's,
        from the true theta1), ``rms_theta1`` (true, over the window) and ``p_in``.
        Torques and velocities at the middle of each sample (held currents, the
        lead's fast state averaged exactly over the sample, the mechanics' as the mean of its ends), each one's harmonic by a lock-in.
    """
    p = rig.params
    fs = rig.sample_rate
    A, B, Ad, Bd = rig.A, rig.B, rig.Ad, rig.Bd
    mech = p.pato if rig.config == "pato" else p.tmd
    I1, I2 = mech.I1, mech.I2
    x, cur = rig.x, rig.current
    # the disturbance's share of motor 1's current, applied delay samples after its command
    d = rig.delay_samples
    i_dist = np.zeros(cur.shape[0])
    i_dist[d:] = p.actuators.ampl * np.asarray(disturbance[: cur.shape[0] - d], dtype=float)
    # its torque through the lead's state (state 4 is driven by motor 1's current alone)
    a = np.zeros(start + n + 1)
    a[1:] = lfilter([Bd[4, 0]], [1.0, -Ad[4, 4]], i_dist[:start + n])
    sl = slice(start, start + n)
    mid = 0.5 * (x[start:start + n] + x[start + 1:start + n + 1])
    lam = A[4, 4]  # the lead's pole (-wp; 0 without the lead): its state's exact mean over
    if lam != 0.0:  # a sample, a_ss + (a0 - a_ss)(1 - exp(lam h)) / (-lam h), a_ss its rest
        a_ss = -B[4, 0] / lam * i_dist[sl]
        a_mean = a_ss + (a[sl] - a_ss) * math.expm1(lam / fs) / (lam / fs)
    else:
        a_mean = a[sl]
    T = I1 * (B[2, 0] * i_dist[sl] + A[2, 4] * a_mean)
    tau2 = I2 * (B[3, 1] * cur[sl, 1] + A[3, 5] * mid[:, 5])
    phase = disturbance_phase(start + n, fs, freq)[start:] + math.pi * freq / fs  # mid-sample
    W1, W2 = _phasor(mid[:, 2], phase), _phasor(mid[:, 3], phase)
    Tp, tau = _phasor(T, phase), _phasor(tau2, phase)
    Th1 = _phasor(mid[:, 0], phase)

    def mean(P, Q):
        return 0.5 * float(np.real(P * np.conj(Q)))

    w = 2 * math.pi * freq
    p_in = mean(Tp, W1)
    th1 = x[start:start + n, 0]
    return {"J_ctrl_mean": mean(tau, W1 - W2) / p_in, "J_extracted": -mean(tau, W2) / p_in,
            "J_isolation": abs(Tp) / (I1 * w * w * abs(Th1)),
            "rms_theta1": float(np.sqrt(np.mean(th1 * th1))), "p_in": p_in}


#: The measured keys :func:`bias_sweep` keeps beside the true ones.
MEASURED_KEYS = ("J_ctrl_mean", "J_ctrl_mean_corrected", "J_extracted", "J_extracted_corrected",
                 "J_isolation")


def bias_sweep(params, rig: RecordingRig, freq: float, points, *, disturbance_V: float,
               max_seconds: float = 120.0) -> dict:
    """Measure `points` one after the other on `rig` (one run, the controller off first)
    and compute each window's criteria twice: as :class:`RigExperiment` measures them and
    from the rig's true states (:func:`true_criteria`).

    Returns
    -------
    dict of ndarray
        ``Kp2``, ``D2``; ``measured.<key>`` for :data:`MEASURED_KEYS` and
        ``measured.rms_theta1`` (the encoder's); ``true.<key>`` for :data:`TRUE_KEYS`
        and ``true.rms_theta1``; ``off.measured_rms``, ``off.true_rms`` (floats), the
        controller off.
    """
    from .tuning import Point
    from .tuning_rig import RigExperiment

    out: dict = {"Kp2": [], "D2": []}
    for k in MEASURED_KEYS + ("rms_theta1",):
        out[f"measured.{k}"] = []
    for k in TRUE_KEYS + ("rms_theta1",):
        out[f"true.{k}"] = []
    with RigExperiment(params, rig, freq, "mean", disturbance_V=disturbance_V,
                       max_seconds=max_seconds) as ex:
        for n, pt in enumerate([Point(0.0, 0.0)] + list(points)):
            (m,) = ex.measure([pt])
            if m.aborted:
                raise RuntimeError(f"the run ended at {pt}: {m.aborted}")
            s, w = ex.windows[-1]  # the last window measured for this point
            tc = true_criteria(rig, s, w, freq, ex.loop.exc1)
            if n == 0:
                out["off.measured_rms"], out["off.true_rms"] = m.rms_theta1, tc["rms_theta1"]
                continue
            out["Kp2"].append(pt.Kp2)
            out["D2"].append(pt.D2)
            for k in MEASURED_KEYS:
                out[f"measured.{k}"].append(m.criteria[k])
            out["measured.rms_theta1"].append(m.rms_theta1)
            for k in TRUE_KEYS + ("rms_theta1",):
                out[f"true.{k}"].append(tc[k])
    return {k: (np.asarray(v, dtype=float) if isinstance(v, list) else v)
            for k, v in out.items()}


def peak(x, y) -> tuple[float, int]:
    """Where `y` over the grid `x` peaks: the vertex of the parabola through the largest
    sample and its two neighbours (the sample itself on the grid's edge), and that
    sample's index."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    i = int(np.nanargmax(y))
    if 0 < i < len(x) - 1:
        c = np.polyfit(x[i - 1:i + 2], y[i - 1:i + 2], 2)
        if c[0] < 0:
            return float(np.clip(-c[1] / (2 * c[0]), x[i - 1], x[i + 1])), i
    return float(x[i]), i
