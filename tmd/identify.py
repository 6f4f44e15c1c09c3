"""Identification on the rig: white-noise FRFs from recorded runs.

- :func:`frf_h1` -- the H1 estimate Pxy/Pxx with Welch averaging, and the
  coherence (scipy.signal);
- :func:`frf_experiment` -- white noise on the payload's DAC, in closed loop
  with the payload PD controller (and optionally the TMD's), run on an E-box;
- :func:`frfs_from_run` -- theta1/U, theta2/U (U the excitation: the process
  sensitivity, as in Figs 2.17-2.18), theta2/theta1, and the plant theta1/u,
  theta2/u by the two-point method (over the excitation-to-DAC response);
- :func:`sampled_model_frfs` -- the same transfers of the exactly sampled,
  ideal rig, to compare with;
- :class:`FRF` -- a frequency response: frequencies [Hz], H and the coherence;
- :data:`FRF_NAMES` -- the transfers :func:`frfs_from_run` gives, by name;
- :func:`nperseg_for` -- the Welch segment [samples] for a frequency resolution;
- :func:`coherence_limit` -- the frequency [Hz] where the coherence falls below a level.

White noise through the TMD motor (3.5.2):

- :func:`torque_experiment` -- band-limited white noise on DAC 2, the payload PD on;
- :func:`torque_frfs` -- the force sensor's torque over the current's, and the amplifier's
  and the encoder's FRFs (3.19-3.21);
- :func:`band_limit` -- the highest frequency [Hz] up to which an FRF stays within a
  tolerance of 0 dB.

Static tests, the TMD mass held (2.1.3, 3.5.1):

- :func:`static_ramp_experiment` -- a slow triangle of current through one motor;
- :func:`static_ramp_rig` -- how the virtual rig is set up for it;
- :func:`check_ramp_period` -- refuse a triangle period [s] too fast to be static;
- :func:`min_stiffness_current` -- the smallest peak current [A] of the angle-torque test;
- :data:`MIN_FIT_COUNTS` -- the encoder counts the angle-torque test turns the rod by, at
  least;
- :func:`stiffness_fit` -- the rod's stiffness [N m/rad] by a line fit through the
  angle-torque test;
- :func:`static_torque_fit` -- the force sensor's torque over the current's by a line fit;
- :func:`force_torque` -- a run's torque [N m] from the force sensor;
- :func:`current_torque` -- a run's torque [N m] from the TMD motor's current.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import models
from .ebox import (MAX_SATURATION, EBox, RigLimitError, Run, leadlag_controller, pd_controller,
                   white_noise)
from .limits import LimitError, check_record
from .params import RigParams
from .virtual import random_streams

__all__ = ["FRF", "frf_h1", "frf_experiment", "frfs_from_run", "sampled_model_frfs",
           "FRF_NAMES", "torque_experiment", "torque_frfs", "band_limit", "static_ramp_experiment",
           "static_ramp_rig", "stiffness_fit", "static_torque_fit", "force_torque", "current_torque",
           "coherence_limit", "nperseg_for", "check_ramp_period", "MIN_FIT_COUNTS", "min_stiffness_current"]

#: The transfers :func:`frfs_from_run` gives, by name: theta1 and theta2 over the excitation U,
#: theta2 over theta1, and the plant theta1/u, theta2/u (u the payload's DAC output).
FRF_NAMES = ("theta1_over_U", "theta2_over_U", "theta2_over_theta1", "theta1_over_u",
             "theta2_over_u")


@dataclasses.dataclass
class FRF:
    """A frequency response: f_hz [Hz], H (complex) and coherence [-]."""

    f_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray

    def __repr__(self) -> str:
        f = np.asarray(self.f_hz)
        span = f"{f[0]:g} to {f[-1]:g} Hz" if f.size else "empty"
        return (f"FRF({f.size} bins, {span}, median coherence "
                f"{float(np.nanmedian(self.coherence)) if f.size else float('nan'):.3g})")

    @property
    def mag_db(self):
        with np.errstate(divide="ignore", invalid="ignore"):
            return 20 * np.log10(np.abs(self.H))

    @property
    def phase_deg(self):
        return np.degrees(np.angle(self.H))

    def as_dict(self) -> dict:
        """Plain lists for JSON; a value that is not finite (no response) is null."""
        def clean(a):
            return [float(v) if np.isfinite(v) else None for v in np.asarray(a, dtype=float)]

        return {"mag_db": clean(self.mag_db), "phase_deg": clean(self.phase_deg),
                "coherence": clean(self.coherence)}


def frf_h1(x, y, fs: float, nperseg: int) -> FRF:
    """H1 = Pxy / Pxx over Hann-windowed, half-overlapping segments, and the coherence.

    Parameters
    ----------
    x, y : array_like
        The input and the output, sample by sample.
    fs : float
        Sample rate [Hz].
    nperseg : int
        Samples per Welch segment; the record needs at least two.

    Returns
    -------
    FRF
        H1 of y over x and the coherence, at the segments' frequencies.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size < 2 * nperseg:
        raise RigLimitError(f"a record of {x.size} samples is too short for segments of {nperseg} "
                            f"(a resolution of {fs / nperseg:g} Hz needs at least {2 * nperseg})")
    import scipy.signal  # at first use, as python-control below: ~1 s of imports

    f, Pxy = scipy.signal.csd(x, y, fs=fs, nperseg=nperseg, window="hann")
    _, Pxx = scipy.signal.welch(x, fs=fs, nperseg=nperseg, window="hann")
    _, Pyy = scipy.signal.welch(y, fs=fs, nperseg=nperseg, window="hann")
    with np.errstate(divide="ignore", invalid="ignore"):
        H = Pxy / Pxx
        coh = np.abs(Pxy) ** 2 / (Pxx * Pyy)
    return FRF(f, H, np.nan_to_num(coh))


#: The shortest Welch segment [samples]: a resolution coarser than fs / MIN_NPERSEG
#: leaves too few lines for an FRF.
MIN_NPERSEG = 16


def nperseg_for(resolution_hz: float, fs: float) -> int:
    """The Welch segment, a power of 2, for a resolution of at most `resolution_hz`.

    Parameters
    ----------
    resolution_hz : float
        The coarsest frequency resolution wanted [Hz]; at most fs / :data:`MIN_NPERSEG`.
    fs : float
        Sample rate [Hz].

    Returns
    -------
    int
        Samples per segment: the smallest power of 2 at least ``fs / resolution_hz``.

    Raises
    ------
    RigLimitError
        If `resolution_hz` is not positive and finite, or too coarse for an FRF.

    Examples
    --------
    >>> nperseg_for(0.25, 2048.0)
    8192
    """
    if not (math.isfinite(resolution_hz) and resolution_hz > 0):
        raise RigLimitError(f"the frequency resolution must be positive and finite, got "
                            f"{resolution_hz!r} Hz")
    if resolution_hz > fs / MIN_NPERSEG:
        raise RigLimitError(f"a frequency resolution of {resolution_hz:g} Hz is coarser than "
                            f"{fs / MIN_NPERSEG:g} Hz (segments of {MIN_NPERSEG} samples at "
                            f"{fs:g} Hz): it leaves too few lines for an FRF")
    return int(2 ** math.ceil(math.log2(fs / resolution_hz)))


def _noise_plan(params, box, duration, rms, clip, resolution_hz, max_saturation):
    """Check a noise excitation against the rig before it runs: (samples, segment).

    Refused: peaks (`clip` sigma) beyond the DAC's range, and an rms whose
    Gaussian samples would lie beyond the amplifier's current limit in more
    than `max_saturation` of the run even before the controller adds to them.
    """
    nperseg = nperseg_for(resolution_hz, box.sample_rate)
    n = _record_samples(duration, box.sample_rate)
    if not (math.isfinite(rms) and rms > 0):
        raise RigLimitError(f"the excitation rms must be positive, got {rms!r} V")
    if clip * rms > params.ebox.dac_range:
        raise RigLimitError(f"an excitation of {rms:g} V rms clipped at {clip:g} sigma reaches "
                            f"{clip * rms:g} V, beyond the DAC's +-{params.ebox.dac_range:g} V")
    v = box.current_limit_voltage()
    beyond = math.erfc(v / (rms * math.sqrt(2))) if clip * rms > v else 0.0
    if beyond > max_saturation:
        raise RigLimitError(f"an excitation of {rms:g} V rms is beyond the current limit of "
                            f"{params.rig.current_limit:g} A ({v:g} V) in {beyond:.1%} of its "
                            f"samples, more than max_saturation = {max_saturation:.1%}: lower the "
                            f"rms")
    if n < 4 * nperseg:
        raise RigLimitError(f"{duration:g} s is too short for a resolution of {resolution_hz:g} Hz: "
                            f"it needs at least {4 * nperseg / box.sample_rate:g} s (4 segments)")
    return n, nperseg


def _record_samples(duration, fs, what="the record") -> int:
    try:
        return check_record(duration, fs, what)
    except LimitError as exc:
        raise RigLimitError(str(exc)) from None


def coherence_limit(frf: FRF, start: float = 20.0, level: float = 0.9) -> float:
    """The first frequency above `start` where a 5 Hz running mean of the coherence
    falls below `level`: where the signal-to-noise ratio gives out.

    Parameters
    ----------
    frf : FRF
    start : float, optional
        Frequency above which to look [Hz].
    level : float, optional
        The coherence [-] it must stay at or above.

    Returns
    -------
    float
        That frequency [Hz], or NaN if the smoothed coherence stays at `level` or above.
    """
    df = frf.f_hz[1] - frf.f_hz[0]
    width = max(1, int(round(5.0 / df)))
    smooth = np.convolve(frf.coherence, np.ones(width) / width, mode="same")
    low = np.flatnonzero((frf.f_hz > start) & (smooth < level))
    return float(frf.f_hz[low[0]]) if low.size else float("nan")


def frf_experiment(params: RigParams, backend, *, duration: float = 120.0, rms: float = 1.0,
                   seed: int = 0, Kp2: float = 0.0, D2: float = 0.0, resolution_hz: float = 0.25,
                   clip: float = 4.0, payload_controller: str = "pd", realtime: bool = False,
                   bandwidth: float | None = None, max_saturation: float = MAX_SATURATION):
    """White noise on DAC 1, in closed loop with the payload's controller (payload.toml)
    and the TMD's PD (off unless `Kp2` or `D2` is given).

    `bandwidth` [Hz] band-limits the noise (5.4 used 250 Hz); by default it is
    white to the Nyquist frequency. The noise draws from the excitation's
    stream of `seed` (:func:`tmd.virtual.random_streams`), independent of the
    virtual rig's sensor noise of the same seed. A run with more than
    `max_saturation` of its samples at the current limit is invalid, and an
    rms that would reach it on its own is refused (:meth:`tmd.ebox.EBox.check`).

    With ``payload_controller="leadlag"`` the payload runs its lead-lag filter
    (2.28-2.29: phase matched to the PD at f0, pole from payload.toml) instead.

    Parameters
    ----------
    params : RigParams
    backend : object
        The E-box backend to run on (:class:`tmd.ebox.EBox`).
    duration : float, optional
        Length of the run [s].
    rms : float, optional
        rms of the noise [V].
    seed : int, optional
        Seed of the excitation's stream.
    Kp2, D2 : float, optional
        The TMD PD's gains [V/rad], [V s/rad] (default 0: off).
    resolution_hz : float, optional
        The FRFs' frequency resolution at most [Hz]; it sets the Welch segment.
    clip : float, optional
        The noise is clipped at this many rms [sigma].
    payload_controller : {"pd", "leadlag"}, optional
        The payload's controller.
    realtime : bool, optional
        Pace the loop to the sample rate (:meth:`tmd.ebox.EBox.run`).
    bandwidth : float, optional
        Low-pass corner of the noise [Hz]; default none (white).
    max_saturation : float, optional
        Share of samples at the current limit [-] beyond which the run is invalid.

    Returns
    -------
    run : Run
    experiment : dict
        The settings, to store with the run; on a virtual rig also its configuration
        (``experiment["rig"]["config"]``, which :func:`tmd.fit.fit_frf_runs` reads; on
        the E/BOX the rig's configuration is the caller's to record, as
        ``tmd identify frf --config`` does).
    controller : dict
    """
    box = EBox(backend, params)
    n, nperseg = _noise_plan(params, box, duration, rms, clip, resolution_hz, max_saturation)
    exc = np.zeros((n, 2))
    exc[:, 0] = white_noise(n, rms, random_streams(seed)["excitation"], clip=clip * rms,
                            bandwidth=bandwidth, sample_rate=box.sample_rate)
    p = params.payload
    if payload_controller == "pd":
        gains = dict(K1=p.K1, D1=p.D1, Kp2=Kp2, D2=D2)
        controller = pd_controller(**gains)
    elif payload_controller == "leadlag":
        lead = math.degrees(math.atan2(p.D1 * 2 * math.pi * p.f0, p.K1))
        gains = dict(K1=p.K1, zero_hz=models.leadlag_zero_for_phase(lead, p.f0, p.leadlag_pole),
                     pole_hz=p.leadlag_pole, Kp2=Kp2, D2=D2)
        controller = leadlag_controller(**gains)
    else:
        raise RigLimitError(f"unknown payload controller {payload_controller!r}; pd or leadlag")
    run = box.run(controller, duration, exc, realtime=realtime, max_saturation=max_saturation)
    experiment = {"name": "frf", "duration_s": duration, "excitation": "white noise on dac1",
                  "bandwidth_hz": bandwidth, "rms_V": rms, "clip_sigma": clip, "excitation_seed": seed,
                  "excitation_stream": _STREAM_NOTE, "resolution_hz": resolution_hz,
                  "nperseg": nperseg, "max_saturation": max_saturation}
    if getattr(backend, "config", None) is not None:  # a virtual rig knows its configuration
        experiment["rig"] = {"config": backend.config}
    return run, experiment, {"type": payload_controller, **gains}


_STREAM_NOTE = "tmd.virtual.random_streams(seed)['excitation']"


def frfs_from_run(run: Run, nperseg: int) -> dict:
    """The FRFs of :data:`FRF_NAMES` from a white-noise run on DAC 1.

    Parameters
    ----------
    run : Run
    nperseg : int
        Samples per Welch segment (the experiment's ``nperseg``).

    Returns
    -------
    dict
        :data:`FRF_NAMES` -> :class:`FRF`; a ratio's coherence is the lesser of its two.
    """
    fs = run.sample_rate
    r = run.excitation[:, 0]
    th1, th2, u = run.y[:, 0], run.y[:, 1], run.dac[:, 0]
    a, b, c = frf_h1(r, th1, fs, nperseg), frf_h1(r, th2, fs, nperseg), frf_h1(r, u, fs, nperseg)

    def ratio(num, den):  # NaN at a bin where the denominator's channel did not move
        with np.errstate(divide="ignore", invalid="ignore"):
            H = np.where(den.H != 0, num.H / den.H, np.nan)
        return FRF(a.f_hz, H, np.minimum(num.coherence, den.coherence))

    return {
        "theta1_over_U": a,
        "theta2_over_U": b,
        "theta2_over_theta1": ratio(b, a),
        "theta1_over_u": ratio(a, c),
        "theta2_over_u": ratio(b, c),
    }


def sampled_model_frfs(params: RigParams, config: str, f_hz, *, K1, D1, Kp2=0.0, D2=0.0,
                       d2=None) -> dict:
    """The transfers of :func:`frfs_from_run` for the ideal, exactly sampled rig.

    The mechanics discretized for held DAC outputs, with the discrete PD
    controllers of :func:`tmd.ebox.pd_controller`, no delay and no sensor
    dynamics; `d2` overrides the rod's damping (0 for a rig without it). The
    ``"payload"`` configuration is the payload of payload.toml alone (2.2): one
    inertia, no rod, no TMD mass (its theta2 transfers are 0).

    Parameters
    ----------
    params : RigParams
    config : {"tmd", "pato", "payload"}
        The configuration whose mechanics are sampled.
    f_hz : array_like
        Frequencies [Hz].
    K1, D1 : float
        The payload PD's gains [V/rad], [V s/rad].
    Kp2, D2 : float, optional
        The TMD PD's gains [V/rad], [V s/rad].
    d2 : float, optional
        The rod's damping [N m s/rad] in place of the configuration's.

    Returns
    -------
    dict
        :data:`FRF_NAMES` -> complex ndarray of H at `f_hz`.
    """
    if config not in ("tmd", "pato", "payload"):
        raise ValueError(f"no sampled model of the {config!r} configuration; "
                         f"expected tmd, pato or payload")
    fs = params.ebox.sample_rate
    g = params.gain
    if config == "payload":
        sys = models.two_inertia(params.payload.I1, params.tmd.I2, 0.0, 0.0)
    else:
        mech = params.pato if config == "pato" else params.tmd
        sys = models.two_inertia(mech.I1, mech.I2, mech.k_rod, mech.d2 if d2 is None else d2)
    import control as ct

    sysd = ct.c2d(sys, 1 / fs, method="zoh")
    z = np.exp(2j * np.pi * np.asarray(f_hz) / fs)
    H = ct.frequency_response(sysd, 2 * np.pi * np.asarray(f_hz)).complex  # (4, 2, F)
    G = g * H[:2, :, :]  # dac1, dac2 -> theta1, theta2
    if config == "payload":
        G[1, :, :] = G[:, 1, :] = 0.0  # no TMD mass: theta2 stays 0, DAC 2 drives nothing
    diff = (1 - 1 / z) * fs  # backward difference
    C1 = -(K1 + D1 * diff)  # dac1 = C1 theta1
    C2 = Kp2 + D2 * diff  # dac2 = C2 (theta1 - theta2)
    # closed loop: theta = G [r + C1 th1, C2 (th1 - th2)]
    out = {k: [] for k in FRF_NAMES}
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(z.size):
            _closed_loop(G[:, :, i], C1[i], C2[i], out)
    return {k: np.array(v) for k, v in out.items()}


def _closed_loop(Gi, C1, C2, out):
    """theta = Gi [r + C1 theta1, C2 (theta1 - theta2)] solved for a unit r."""
    K = np.array([[C1, 0.0], [C2, -C2]])
    T = np.linalg.solve(np.eye(2) - Gi @ K, Gi[:, 0])
    u = 1.0 + C1 * T[0]
    out["theta1_over_U"].append(T[0])
    out["theta2_over_U"].append(T[1])
    out["theta2_over_theta1"].append(T[1] / T[0])
    out["theta1_over_u"].append(T[0] / u)
    out["theta2_over_u"].append(T[1] / u)


# ----------------------------------------------------------------- torque and stiffness


def torque_experiment(params: RigParams, backend, *, bandwidth: float = 500.0,
                      duration: float = 120.0, rms: float = 1.0, seed: int = 0,
                      resolution_hz: float = 0.25, clip: float = 4.0, realtime: bool = False,
                      max_saturation: float = MAX_SATURATION):
    """White noise on DAC 2 (the TMD motor), band-limited (3.5.2), the payload PD on.

    The run holds the shunt voltage (the current) and the force sensor on the
    TMD motor; :func:`torque_frfs` compares the two torques. The noise and
    `max_saturation` as in :func:`frf_experiment`.

    Parameters
    ----------
    params : RigParams
    backend : object
        The E-box backend to run on (:class:`tmd.ebox.EBox`).
    bandwidth : float, optional
        Low-pass corner of the noise [Hz].
    duration : float, optional
        Length of the run [s].
    rms : float, optional
        rms of the noise [V].
    seed : int, optional
        Seed of the excitation's stream.
    resolution_hz : float, optional
        The FRFs' frequency resolution at most [Hz]; it sets the Welch segment.
    clip : float, optional
        The noise is clipped at this many rms [sigma].
    realtime : bool, optional
        Pace the loop to the sample rate (:meth:`tmd.ebox.EBox.run`).
    max_saturation : float, optional
        Share of samples at the current limit [-] beyond which the run is invalid.

    Returns
    -------
    run : Run
    experiment : dict
        The settings, to store with the run.
    controller : dict
    """
    box = EBox(backend, params)
    n, nperseg = _noise_plan(params, box, duration, rms, clip, resolution_hz, max_saturation)
    exc = np.zeros((n, 2))
    exc[:, 1] = white_noise(n, rms, random_streams(seed)["excitation"], clip=clip * rms,
                            bandwidth=bandwidth, sample_rate=box.sample_rate)
    gains = dict(K1=params.payload.K1, D1=params.payload.D1, Kp2=0.0, D2=0.0)
    run = box.run(pd_controller(**gains), duration, exc, realtime=realtime,
                  max_saturation=max_saturation)
    experiment = {"name": "torque", "duration_s": duration, "excitation": "noise on dac2",
                  "bandwidth_hz": bandwidth, "rms_V": rms, "excitation_seed": seed,
                  "excitation_stream": _STREAM_NOTE, "resolution_hz": resolution_hz,
                  "nperseg": nperseg, "max_saturation": max_saturation}
    return run, experiment, {"type": "pd", **gains}


def torque_frfs(run: Run, params: RigParams, nperseg: int) -> dict:
    """Torque from the force sensor over torque from the current (3.19, 3.20), and
    the amplifier (shunt voltage over DAC 2) and encoder (theta2 over shunt
    voltage) FRFs (3.21).

    Parameters
    ----------
    run : Run
        A run of :func:`torque_experiment`.
    params : RigParams
        For the torque constant, the shunt and the force sensor.
    nperseg : int
        Samples per Welch segment.

    Returns
    -------
    dict
        ``force_over_current``, ``amplifier`` and ``encoder`` -> :class:`FRF`.
    """
    fs = run.sample_rate
    tau_current, tau_force = current_torque(run, params), force_torque(run, params)
    return {
        "force_over_current": frf_h1(tau_current, tau_force, fs, nperseg),
        "amplifier": frf_h1(run.dac[:, 1], run.y[:, 2], fs, nperseg),
        "encoder": frf_h1(run.y[:, 2], run.y[:, 1], fs, nperseg),
    }


def band_limit(frf: FRF, tolerance_db: float, f_min: float) -> float:
    """The highest frequency up to which ``abs(H)`` stays within +-tolerance_db of 0 dB,
    counting from `f_min` (above the sensor's AC coupling); NaN when it is outside
    the tolerance already at the first line from `f_min`.

    Parameters
    ----------
    frf : FRF
    tolerance_db : float
        The band's half-width about 0 dB [dB].
    f_min : float
        Frequency to count from [Hz].

    Returns
    -------
    float
        The limit [Hz], or NaN.
    """
    if not (math.isfinite(tolerance_db) and tolerance_db > 0):
        raise RigLimitError(f"the tolerance must be positive, got {tolerance_db!r} dB")
    ok = np.abs(frf.mag_db) <= tolerance_db
    start = int(np.searchsorted(frf.f_hz, f_min))
    bad = np.flatnonzero(~ok[start:])
    if start >= frf.f_hz.size or (bad.size and bad[0] == 0):
        return float("nan")  # not within the tolerance at its first line from f_min
    return float(frf.f_hz[start + bad[0] - 1] if bad.size else frf.f_hz[-1])


def static_ramp_rig(dac: int) -> dict:
    """How the virtual rig is set up for :func:`static_ramp_experiment` on `dac`: the
    TMD mass held and a static force sensor on the driven motor.

    Parameters
    ----------
    dac : {1, 2}
        The motor driven.

    Returns
    -------
    dict
        The virtual rig's keywords (``config``, ``force_on``, ``static_force_sensor``).
    """
    return {"config": "clamped", "force_on": dac, "static_force_sensor": True}


#: The angle-torque test turns the rod by at least this many encoder counts.
MIN_FIT_COUNTS = 10


def min_stiffness_current(params: RigParams) -> float:
    """The smallest peak current [A] of the angle-torque test: the payload motor's torque
    Ke I must turn the rod (k_rod, tmd.toml) by :data:`MIN_FIT_COUNTS` encoder counts.

    Parameters
    ----------
    params : RigParams
        The rig: its encoder's counts per turn, the rod's stiffness k_rod [N m/rad] and
        the motors' torque constant Ke [N m/A].

    Returns
    -------
    float
        The peak current [A] below which :func:`static_ramp_experiment` with ``dac=1``
        is refused.
    """
    count = 2 * math.pi / params.rig.encoder_counts
    return MIN_FIT_COUNTS * count * params.tmd.k_rod / params.actuators.Ke


def _line_fit(x, y, what: str):
    """Slope and offset of y over x; RigLimitError when x does not vary."""
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))) or np.ptp(x) == 0:
        raise RigLimitError(f"{what}: the run gives no line to fit (the input does not vary, "
                            f"or the run holds NaN)")
    slope, offset = np.polyfit(x, y, 1)
    return float(slope), float(offset)


def min_ramp_period(params: RigParams) -> float:
    """The shortest period of a static test's triangle [s]: 20 periods of the held rig's
    resonance sqrt(k_rod / I1) (tmd.toml), so that the test stays quasi-static."""
    t = params.tmd
    return 20 * 2 * math.pi / math.sqrt(t.k_rod / t.I1)


def check_ramp_period(params: RigParams, period: float) -> None:
    """Refuse a triangle period that is not finite or too fast to be static.

    Parameters
    ----------
    params : RigParams
        The rig, whose held resonance sqrt(k_rod / I1) (tmd.toml) sets the shortest
        period (:func:`min_ramp_period`).
    period : float
        Period of the static test's triangle [s].

    Raises
    ------
    RigLimitError
        If `period` is not positive and finite, or shorter than :func:`min_ramp_period`.
    """
    if not (math.isfinite(period) and period > 0):
        raise RigLimitError(f"the period of the triangle must be positive, got {period!r} s")
    low = min_ramp_period(params)
    if period < low:
        raise RigLimitError(f"a period of {period:g} s is too fast for a static test: at least "
                            f"{low:.3g} s (20 periods of the held rig's resonance "
                            f"sqrt(k_rod/I1) = {1 / low * 20:.3g} Hz)")


def static_ramp_experiment(params: RigParams, backend, *, dac: int = 1,
                           current: float | None = None, period: float = 20.0, cycles: int = 2,
                           realtime: bool = False, max_saturation: float = MAX_SATURATION):
    """A slow triangle of current through one motor, the TMD mass held.

    With ``dac=1`` (the payload motor against the rod, a static force sensor on
    it) this is the angle-torque test of 2.1.3 (Fig. 2.5); with ``dac=2`` (the
    TMD motor) the static torque test of 3.5.1 (Fig. 3.17). `current` is the
    peak current [A] (default: 90 % of the amplifier's limit); a peak beyond
    the limit is refused. `max_saturation` as in :meth:`tmd.ebox.EBox.run`.

    Parameters
    ----------
    params : RigParams
    backend : object
        The E-box backend to run on (:class:`tmd.ebox.EBox`), set up by
        :func:`static_ramp_rig`.
    dac : {1, 2}, optional
        The motor driven.
    current : float, optional
        Peak current [A].
    period : float, optional
        Period of the triangle [s]; at least :func:`min_ramp_period`.
    cycles : int, optional
        Periods of the triangle the run lasts.
    realtime : bool, optional
        Pace the loop to the sample rate (:meth:`tmd.ebox.EBox.run`).
    max_saturation : float, optional
        Share of samples at the current limit [-] beyond which the run is invalid.

    Returns
    -------
    run : Run
    experiment : dict
        The settings, to store with the run.
    controller : dict
        ``{"type": "none"}``: no controller acts.
    """
    if dac not in (1, 2):
        raise RigLimitError(f"dac must be 1 or 2, got {dac!r}")
    ampl = params.actuators.ampl
    peak = 0.9 * params.rig.current_limit if current is None else current
    if not peak > 0:
        raise RigLimitError(f"the peak current must be positive, got {peak!r} A")
    if peak > params.rig.current_limit:
        raise RigLimitError(f"a peak current of {peak:g} A is beyond the amplifier's current "
                            f"limit of {params.rig.current_limit:g} A")
    if peak / ampl > params.ebox.dac_range:
        raise RigLimitError(f"{peak:g} A needs {peak / ampl:g} V, beyond the DAC's range")
    if dac == 1 and peak < min_stiffness_current(params):
        raise RigLimitError(f"a peak current of {peak:g} A turns the rod by less than "
                            f"{MIN_FIT_COUNTS} encoder counts: the line fit needs at least "
                            f"{min_stiffness_current(params):.3g} A")
    box = EBox(backend, params)
    check_ramp_period(params, period)
    duration = period * cycles
    n = _record_samples(duration, box.sample_rate, "a static test")
    t = np.arange(n) / box.sample_rate
    tri = 4 * np.abs((t / period + 0.25) % 1.0 - 0.5) - 1  # a triangle from 0, between -1 and 1
    exc = np.zeros((n, 2))
    exc[:, dac - 1] = -tri * peak / ampl
    run = box.run(pd_controller(), duration, exc, realtime=realtime, max_saturation=max_saturation)
    experiment = {"name": "static_ramp", "dac": dac, "peak_current_A": peak, "period_s": period,
                  "cycles": cycles, "max_saturation": max_saturation}
    return run, experiment, {"type": "none"}


def force_torque(run: Run, params: RigParams) -> np.ndarray:
    """Torque from the force sensor [N m]: volts x sensitivity x radius.

    Parameters
    ----------
    run : Run
    params : RigParams
        For the force sensor's sensitivity and radius.

    Returns
    -------
    ndarray
        The torque, sample by sample [N m].
    """
    return run.y[:, 3] * params.actuators.force_sensitivity * params.rig.force_radius


def current_torque(run: Run, params: RigParams) -> np.ndarray:
    """Torque from the TMD motor's current [N m]: Ke x shunt voltage / shunt.

    Parameters
    ----------
    run : Run
    params : RigParams
        For the torque constant and the shunt.

    Returns
    -------
    ndarray
        The torque, sample by sample [N m].
    """
    return params.actuators.Ke * run.y[:, 2] / params.actuators.shunt


def static_torque_fit(run: Run, params: RigParams) -> dict:
    """Line fit of the force sensor's torque over the current's, through a static test.

    Parameters
    ----------
    run : Run
        A run of :func:`static_ramp_experiment` on DAC 2.
    params : RigParams

    Returns
    -------
    dict
        ``force_over_current`` (the slope [-]) and ``offset`` [N m] of the line, the
        torques ``force`` and ``current`` [N m], and ``max_torque_current`` [N m].
    """
    tau_f, tau_c = force_torque(run, params), current_torque(run, params)
    slope, offset = _line_fit(tau_c, tau_f, "the static torque test")
    return {"force_over_current": slope, "offset": offset, "force": tau_f,
            "current": tau_c, "max_torque_current": float(np.max(np.abs(tau_c)))}


def stiffness_fit(run: Run, params: RigParams) -> dict:
    """Line fit torque = K_rod theta1 (+ offset) through the angle-torque test.

    Parameters
    ----------
    run : Run
        A run of :func:`static_ramp_experiment` on DAC 1.
    params : RigParams

    Returns
    -------
    dict
        ``k_rod`` [N m/rad] and ``offset`` [N m] of the line, the samples ``angle``
        [rad] and ``torque`` [N m], and ``max_angle`` [rad], ``max_torque`` [N m].
    """
    torque = force_torque(run, params)
    angle = run.y[:, 0]
    slope, offset = _line_fit(angle, torque, "the angle-torque test")
    return {"k_rod": slope, "offset": offset, "angle": angle, "torque": torque,
            "max_angle": float(np.max(np.abs(angle))), "max_torque": float(np.max(np.abs(torque)))}
