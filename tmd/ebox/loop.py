"""The E-box interface: a fixed-rate loop of measurements, controller and outputs.

Each sample the E-box reads two encoder angles [rad] and two ADC channels
(the TMD motor's shunt voltage and the force sensor) [V], a controller
computes the two DAC voltages, and the box writes them. The same interface
drives the virtual rig (:mod:`tmd.virtual`) and, in its own module, the real
E/BOX.

- :class:`LinearController` -- discrete state space from the measurements to
  the DACs; :func:`pd_controller` builds the thesis's payload and TMD PD
  controllers. Its gains may change while the loop runs (:meth:`set`).
- :class:`EBox` -- runs a controller with an excitation for a given time and
  returns a :class:`Run`. A controller that raises, or returns NaN or inf,
  sets the DACs to 0 V at once; the run is kept and marked aborted.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import threading
import time

import numpy as np

from .controllers import LinearController

__all__ = ["EndRun", "RigLimitError", "Run", "EBox", "white_noise", "MAX_SATURATION", "INPUTS",
           "OUTPUTS", "RAMP_SECONDS"]

#: Input channel names and units, in the order of a measurement vector y.
INPUTS = (("theta1", "rad"), ("theta2", "rad"), ("u_shunt", "V"), ("force", "V"))
OUTPUTS = (("dac1", "V"), ("dac2", "V"))


class EndRun(Exception):
    """Raised by a controller to end a run normally before its planned length (a tuner
    that is done): the outputs are ramped to 0 V and the run is kept, not aborted."""


class RigLimitError(ValueError):
    """An experiment asks for more than the rig can do (checked before it runs)."""


def white_noise(n: int, rms: float, seed: int, clip: float | None = None, *,
                bandwidth: float | None = None, sample_rate: float | None = None) -> np.ndarray:
    """Zero-mean Gaussian noise [V] of the given rms, seeded; optionally band-limited
    (8th-order Butterworth low-pass at `bandwidth` Hz) and clipped."""
    x = np.random.default_rng(seed).standard_normal(n)
    if bandwidth is not None:
        import scipy.signal

        if not 0 < bandwidth < sample_rate / 2:
            raise RigLimitError(f"a noise bandwidth of {bandwidth:g} Hz is not below the Nyquist "
                                f"frequency {sample_rate / 2:g} Hz")
        sos = scipy.signal.butter(8, bandwidth, fs=sample_rate, output="sos")
        x = scipy.signal.sosfilt(sos, x)
    x *= rms / np.std(x)
    return x if clip is None else np.clip(x, -clip, clip)


#: Default share of a run's samples at the amplifiers' current limit beyond which
#: the run is invalid (:meth:`EBox.run`). The Kp2 = -5 V/rad FRF run, "the most the
#: amplifier allows" (5.4), is at the limit in about 1 % of its samples.
MAX_SATURATION = 0.02


@dataclasses.dataclass
class Run:
    """What one run recorded, sample by sample, and how it ended.

    `saturation` holds the share of samples at the current limit (``fraction``,
    either amplifier; ``fraction_dac1``, ``fraction_dac2``), the threshold
    (``max_fraction``) and the DAC voltage of the limit (``limit_V``);
    `recorded_at` is when the run started (ISO 8601, UTC; empty if unknown).
    """

    sample_rate: float
    y: np.ndarray  # (N, 4) measured inputs
    dac: np.ndarray  # (N, 2) outputs written [V]
    excitation: np.ndarray  # (N, 2) [V]
    current: np.ndarray  # (N, 2) motor currents [A] (virtual rig only, else NaN)
    aborted: bool = False
    reason: str = ""
    timing: dict = dataclasses.field(default_factory=dict)  # cycle statistics (paced loops)
    valid: bool = True  # False when the loop missed deadlines or saturated more than allowed
    saturation: dict = dataclasses.field(default_factory=dict)
    recorded_at: str = ""

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.y.shape[0]) / self.sample_rate

    def channel(self, name: str) -> np.ndarray:
        names = [c for c, _ in INPUTS]
        if name in names:
            return self.y[:, names.index(name)]
        if name in ("dac1", "dac2"):
            return self.dac[:, int(name[-1]) - 1]
        raise KeyError(name)


RAMP_SECONDS = 0.05  # how fast Ctrl-C takes the outputs to 0 V


LATE = 0.5  # a cycle starting more than this many periods after its slot missed it


def _timing(starts, compute, fs, t0) -> dict:
    """Cycle statistics of a paced loop [s].

    Parameters
    ----------
    starts : ndarray
        perf_counter time [s] at which each cycle started.
    compute : ndarray
        The controller's time [s] in each cycle.
    fs : float
        Sample rate [Hz].
    t0 : float
        perf_counter time [s] of the schedule's slot 0: cycle k is due at t0 + k/fs.

    Returns
    -------
    dict
        Period percentiles, jitter and compute time, and the lateness against
        the schedule, ``starts[k] - (t0 + k/fs)``: its percentiles, maximum and
        ``missed_deadlines``, the cycles that started more than half a period
        late. A stall followed by back-to-back catch-up cycles counts every
        cycle until the loop is on schedule again (the periods alone show one
        long period and hide the catch-up).
    """
    if starts.size < 1:
        return {"cycles": 0}
    T = 1.0 / fs
    late = starts - (t0 + np.arange(starts.size) * T)
    out = {
        "cycles": int(starts.size),
        "lateness_p50": float(np.percentile(late, 50)),
        "lateness_p99": float(np.percentile(late, 99)),
        "lateness_max": float(late.max()),
        "missed_deadlines": int(np.sum(late > LATE * T)),
        "compute_p50": float(np.percentile(compute, 50)),
        "compute_max": float(compute.max()),
    }
    if starts.size >= 2:
        period = np.diff(starts)
        out.update({
            "period_p50": float(np.percentile(period, 50)),
            "period_p99": float(np.percentile(period, 99)),
            "period_p999": float(np.percentile(period, 99.9)),
            "period_max": float(period.max()),
            "jitter_rms": float(np.std(period - T)),
        })
    return out


def _wait_until(deadline: float) -> None:
    """Sleep to just before `deadline` (perf_counter seconds), then spin."""
    remaining = deadline - time.perf_counter()
    if remaining > 0.002:
        time.sleep(remaining - 0.001)
    while time.perf_counter() < deadline:
        pass


class EBox:
    """The loop around a backend (the virtual rig, or the real E/BOX).

    Parameters
    ----------
    backend : object
        ``sample_rate``, ``start(n) -> y0``, ``exchange(u) -> (dac, current, y)``
        and ``safe_stop()``; a backend with ``run_linear`` runs linear
        controllers compiled, faster than real time.
    params : RigParams
        For the limits (DAC range, Nyquist).
    """

    def __init__(self, backend, params):
        self.backend = backend
        self.params = params
        self.sample_rate = float(backend.sample_rate)

    def _ramp_down(self, u) -> None:
        """Take the outputs linearly from `u` to 0 V over RAMP_SECONDS, then stop."""
        steps = max(1, int(RAMP_SECONDS * self.sample_rate))
        try:
            for j in range(steps, 0, -1):
                self.backend.exchange(np.asarray(u, dtype=float) * (j - 1) / steps)
        finally:
            self.backend.safe_stop()

    def current_limit_voltage(self) -> float:
        """The DAC voltage [V] at which an amplifier reaches its current limit: the
        tighter of the DAC range and the current limit over the amplifier's gain."""
        return min(self.params.ebox.dac_range,
                   self.params.rig.current_limit / self.params.actuators.ampl)

    def check(self, duration: float, excitation: np.ndarray,
              max_saturation: float = MAX_SATURATION) -> int:
        """Refuse, before anything runs, what the rig cannot do; returns the samples.

        Refused: a run length that is not positive, an excitation of the wrong
        shape or with NaN, a sample beyond the DAC's range, and an excitation
        that on its own is beyond the amplifier's current limit
        (:meth:`current_limit_voltage`) in more than `max_saturation` of its
        samples, on either channel: that run could never be valid. A noise
        excitation has Gaussian peaks, so single samples beyond the limit are
        not refused here; :meth:`run` counts the samples at the limit, with the
        controller's output, and marks the run invalid above `max_saturation`.

        Raises
        ------
        RigLimitError
            Naming the limit, or `max_saturation` if it is not in [0, 1].
        """
        if not (math.isfinite(duration) and duration > 0):
            raise RigLimitError(f"the run length must be positive, got {duration!r} s")
        if not (isinstance(max_saturation, (int, float)) and 0 <= max_saturation <= 1):
            raise RigLimitError(f"max_saturation is a share of the samples, between 0 and 1; got "
                                f"{max_saturation!r}")
        n = int(round(duration * self.sample_rate))
        exc = np.asarray(excitation)
        if exc.shape != (n, 2):
            raise RigLimitError(f"the excitation must have shape ({n}, 2) for {duration} s at "
                                f"{self.sample_rate:g} Hz, got {exc.shape}")
        if not np.all(np.isfinite(exc)):
            raise RigLimitError("the excitation holds NaN or inf")
        limit = self.params.ebox.dac_range
        peak = float(np.max(np.abs(exc))) if exc.size else 0.0
        if peak > limit:
            raise RigLimitError(f"the excitation reaches {peak:.3g} V, beyond the DAC's +-{limit:g} V")
        v = self.current_limit_voltage()
        beyond = np.mean(np.abs(exc) > v, axis=0) if n else np.zeros(2)
        for j in range(2):
            if beyond[j] > max_saturation:
                raise RigLimitError(
                    f"the excitation on dac{j + 1} is beyond the current limit of "
                    f"{self.params.rig.current_limit:g} A ({v:g} V at "
                    f"{self.params.actuators.ampl:g} A/V) in {beyond[j]:.2%} of its samples, "
                    f"more than max_saturation = {max_saturation:.2%}")
        return n

    def _saturation(self, run: Run, max_saturation: float) -> Run:
        """Count the samples at the current limit; mark the run invalid above the bound.

        A sample is at the limit when a DAC output is within one DAC step of
        :meth:`current_limit_voltage` (a driver that clips to the limit writes
        the step below it).
        """
        from .image import DAC_FULL_SCALE

        v = self.current_limit_voltage()
        at = np.abs(run.dac) >= v - self.params.ebox.dac_range / DAC_FULL_SCALE
        n = max(1, run.dac.shape[0])
        fraction = float(np.count_nonzero(at.any(axis=1))) / n
        run.saturation = {"fraction": fraction,
                          "fraction_dac1": float(np.count_nonzero(at[:, 0])) / n,
                          "fraction_dac2": float(np.count_nonzero(at[:, 1])) / n,
                          "max_fraction": float(max_saturation), "limit_V": float(v)}
        if fraction > max_saturation:
            run.valid = False
            run.reason = (run.reason + "; " if run.reason else "") + (
                f"invalid: at the current limit ({v:g} V on the DAC) in {fraction:.2%} of the "
                f"samples, more than max_saturation = {max_saturation:.2%}")
        return run

    def run(self, controller, duration: float, excitation: np.ndarray, *,
            per_sample: bool = False, realtime: bool = False,
            max_miss_rate: float = 1e-3, max_saturation: float = MAX_SATURATION) -> Run:
        """Run `controller` for `duration` seconds with `excitation` added to the DACs.

        `controller` is a :class:`LinearController` or any callable
        ``controller(y, sample_rate) -> u``. A linear controller on a backend
        that can compile it runs at once, unless `per_sample` asks for the loop
        (needed to change its gains while it runs). `realtime` paces the loop
        to the sample rate on a dedicated thread, with garbage collection paused,
        and measures every cycle (period, compute time, missed deadlines); a
        run whose share of missed deadlines or bad frames exceeds `max_miss_rate`
        is marked invalid. A real E/BOX always runs paced.

        A run with more than `max_saturation` of its samples at the amplifiers'
        current limit is marked invalid too (:attr:`Run.saturation`); an
        excitation that alone exceeds it is refused before running
        (:meth:`check`).
        """
        n = self.check(duration, excitation, max_saturation)
        exc = np.ascontiguousarray(excitation, dtype=float)
        started = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())
        if (not per_sample and not realtime and isinstance(controller, LinearController)
                and hasattr(self.backend, "run_linear")):
            r = self.backend.run_linear(controller, exc)
            run = Run(self.sample_rate, r["y"], r["dac"], exc, r["current"])
        elif not (realtime or getattr(self.backend, "needs_realtime", False)):
            run = self._run_per_sample(controller, n, exc)
        else:
            run = self._run_paced(controller, n, exc, max_miss_rate)
        run.recorded_at = started
        return self._saturation(run, max_saturation)

    def _run_paced(self, controller, n, exc, max_miss_rate) -> Run:
        """The per-sample loop on its own thread; Ctrl-C in the caller stops it."""
        stop = threading.Event()
        result = {}

        def target():
            gc_was = gc.isenabled()
            gc.disable()
            try:
                result["run"] = self._run_per_sample(controller, n, exc, True, stop)
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                result["error"] = e
            finally:
                if gc_was:
                    gc.enable()

        thread = threading.Thread(target=target, name="ebox-loop", daemon=True)
        thread.start()
        try:
            while thread.is_alive():
                thread.join(0.05)
        except KeyboardInterrupt:
            stop.set()
            thread.join()
        if "error" in result:
            raise result["error"]
        run = result["run"]
        t = run.timing
        stats = getattr(self.backend, "stats", {})
        parts = {"late against the schedule": t.get("missed_deadlines", 0),
                 "lost frames": stats.get("lost_frames", 0),
                 "working-counter errors": stats.get("wkc_errors", 0),
                 "counter gaps": stats.get("counter_gaps", 0)}
        bad = sum(parts.values())
        t["miss_rate"] = bad / max(1, run.y.shape[0])
        t["max_miss_rate"] = max_miss_rate
        t.update({f"bus_{k}": v for k, v in stats.items()})
        if t["miss_rate"] > max_miss_rate:
            run.valid = False
            what = ", ".join(f"{v} {k}" for k, v in parts.items() if v)
            run.reason = (run.reason + "; " if run.reason else "") + (
                f"invalid: {bad} missed cycles of {run.y.shape[0]} ({t['miss_rate']:.2%}: {what}) "
                f"exceed the bound {max_miss_rate:.2%}")
        return run

    def _run_per_sample(self, controller, n, exc, realtime=False, stop=None) -> Run:
        fs = self.sample_rate
        Y = np.full((n, 4), np.nan)
        U = np.zeros((n, 2))
        I = np.full((n, 2), np.nan)
        if hasattr(controller, "reset"):
            controller.reset(fs)
        y = self.backend.start(n)
        aborted, ended, reason = False, False, ""
        starts = np.zeros(n) if realtime else None
        compute = np.zeros(n) if realtime else None
        t0 = time.perf_counter()
        u_last = np.zeros(2)
        for k in range(n):
            if realtime:
                _wait_until(t0 + k / fs)
                starts[k] = time.perf_counter()
                if stop is not None and stop.is_set():
                    self._ramp_down(u_last)
                    aborted, reason = True, f"sample {k}: interrupted (Ctrl-C); outputs ramped to 0 V"
                    break
            Y[k] = y
            try:
                u = np.asarray(controller(y, fs), dtype=float) + exc[k]
                if u.shape != (2,) or not np.all(np.isfinite(u)):
                    raise FloatingPointError(f"the controller returned {u!r}")
            except EndRun as end:  # the controller is done: a normal end
                self._ramp_down(u_last)
                ended, reason = True, f"sample {k}: ended by the controller ({end})"
                break
            except KeyboardInterrupt:
                self._ramp_down(u_last)
                aborted, reason = True, f"sample {k}: interrupted (Ctrl-C); outputs ramped to 0 V"
                break
            except Exception as exc_info:  # any fault of the controller: outputs to 0 V
                self.backend.safe_stop()
                aborted = True
                reason = f"sample {k}: controller {type(exc_info).__name__}: {exc_info}"
                break
            if realtime:
                compute[k] = time.perf_counter() - starts[k]
            try:
                U[k], I[k], y = self.backend.exchange(u)
            except KeyboardInterrupt:
                self._ramp_down(u)
                aborted, reason = True, f"sample {k}: interrupted (Ctrl-C); outputs ramped to 0 V"
                break
            except Exception as exc_info:  # the rig or the bus failed
                self.backend.safe_stop()
                aborted = True
                reason = f"sample {k}: backend {type(exc_info).__name__}: {exc_info}"
                break
            u_last = u
        else:
            self.backend.safe_stop()
        if aborted or ended:
            Y, U, I, exc = Y[: k + 1], U[: k + 1], I[: k + 1], exc[: k + 1]
            U[k] = 0.0
        timing = _timing(starts[: Y.shape[0]], compute[: Y.shape[0]], fs, t0) if realtime else {}
        return Run(fs, Y, U, exc, I, aborted, reason, timing)
