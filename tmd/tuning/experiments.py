"""Experiments on the model: each a simulation (chapter 4) or the stationary
response to white noise. (The rig's experiments are :mod:`tmd.tuning_rig`.)"""

from __future__ import annotations

import math

import numpy as np

from .. import study
from ..params import RigParams
from ..simulate import Protocol
from ..vocabulary import TUNE_CRITERIA as CRITERIA
from .base import Measurement, Point, TuningError, check_frequency
from .safety import settle_time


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

    def _evaluate(self, points):
        """Every criterion at the points (one batched simulation)."""
        k_act, d_act = self._motor(points)
        r = study.evaluate(self.params, self.freq, self.protocol, k_rod=self.k_rod, d2=self.d2,
                           k_act=k_act, d_act=d_act, I2=self.I2,
                           rms_power=self.key == "J_ctrl_rms")
        if self.key == ISOLATION_KEY:  # the disturbance torque over a free payload's response
            w = 2 * math.pi * self.freq
            r[ISOLATION_KEY] = self.protocol.amplitude / (
                self.params.tmd.I1 * w * w * math.sqrt(2) * np.asarray(r["rms_theta1"]))
        return r

    def values(self, points: list[Point]) -> np.ndarray:
        """The criterion at each point, without the rest of a measurement (the rig-time
        estimate's settle time, an eigenvalue problem a point): what the model-prior
        tuner asks of the model, at its many candidates."""
        if not points:
            return np.zeros(0)
        return np.asarray(self._evaluate(points)[self.key], dtype=float)

    def measure(self, points: list[Point]) -> list[Measurement]:
        """Measure every point (one batched simulation)."""
        if not points:
            return []
        r = self._evaluate(points)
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
