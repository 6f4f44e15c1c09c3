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
import os
import sys
import threading
import time

import numpy as np

from ..vocabulary import MAX_SATURATION
from .controllers import LinearController
from .errors import EndRun, RigLimitError
from .stop import STOP, StopRequest

__all__ = ["EndRun", "RigLimitError", "Run", "EBox", "white_noise", "MAX_SATURATION", "INPUTS",
           "OUTPUTS", "RAMP_SECONDS"]

#: Input channel names and units, in the order of a measurement vector y.
INPUTS = (("theta1", "rad"), ("theta2", "rad"), ("u_shunt", "V"), ("force", "V"))
#: Output channel names and units, in the order of a run's dac columns.
OUTPUTS = (("dac1", "V"), ("dac2", "V"))




def white_noise(n: int, rms: float, seed: int, clip: float | None = None, *,
                bandwidth: float | None = None, sample_rate: float | None = None) -> np.ndarray:
    """Zero-mean Gaussian noise [V] of the given rms, seeded; optionally band-limited
    (8th-order Butterworth low-pass at `bandwidth` Hz) and clipped.

    Parameters
    ----------
    n : int
        Samples.
    rms : float
        rms of the noise [V] (before clipping).
    seed : int or numpy.random.SeedSequence
        Seeds ``numpy.random.default_rng``.
    clip : float, optional
        Clip at +-`clip` [V]; default no clipping.
    bandwidth : float, optional
        Low-pass corner [Hz], below the Nyquist frequency; default white.
    sample_rate : float, optional
        [Hz]; needed with `bandwidth`.

    Returns
    -------
    ndarray, shape (n,)
        The noise [V].
    """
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


#: Samples the unpaced loop runs at most in one compiled stretch of a held controller
#: (:meth:`EBox.run`): it polls its stop requests between stretches (2 s at 2048 Hz).
SPAN_SAMPLES = 4096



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

    def __repr__(self) -> str:
        n = self.y.shape[0]
        state = ("aborted: " + self.reason if self.aborted else
                 "valid" if self.valid else "not valid: " + self.reason)
        return f"Run({n} samples at {self.sample_rate:g} Hz, {n / self.sample_rate:g} s, {state})"

    @property
    def t(self) -> np.ndarray:
        """The samples' times from the run's start [s]."""
        return np.arange(self.y.shape[0]) / self.sample_rate

    #: Each channel by the name a run file gives it (:mod:`tmd.runs`): the field of the
    #: run that holds it, its column there, its unit.
    CHANNELS = {
        **{name: ("y", k, unit) for k, (name, unit) in enumerate(INPUTS)},
        **{name: ("dac", k, unit) for k, (name, unit) in enumerate(OUTPUTS)},
        "exc1": ("excitation", 0, "V"), "exc2": ("excitation", 1, "V"),
        "current1": ("current", 0, "A"), "current2": ("current", 1, "A"),
    }

    def channel(self, name: str) -> np.ndarray:
        """One channel's samples by its name in :attr:`CHANNELS`: the inputs ``theta1``,
        ``theta2`` [rad], ``u_shunt``, ``force`` [V]; the outputs ``dac1``, ``dac2`` [V];
        the excitation ``exc1``, ``exc2`` [V]; the currents ``current1``, ``current2``
        [A]. A name not among them raises a KeyError that lists them."""
        if name not in self.CHANNELS:
            raise KeyError(f"no channel {name!r}; a run has {', '.join(self.CHANNELS)}")
        field, column, _ = self.CHANNELS[name]
        return getattr(self, field)[:, column]


#: How long a stop takes the outputs to 0 V [s], paced at the cycle rate.
RAMP_SECONDS = 0.05

LATE = 0.5  # a cycle starting more than this many periods after its slot missed it

MAX_GAPS_LISTED = 100  # gaps listed one by one in Run.timing["gaps"]; all are counted


def _timing(starts, compute, fs, t0, slots=None) -> dict:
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
        perf_counter time [s] of the schedule's slot 0: slot j is due at t0 + j/fs.
    slots : ndarray of int, optional
        The slot each cycle ran in (default: cycle k in slot k). After a stall the
        loop skips the slots it missed, so cycles and slots part.

    Returns
    -------
    dict
        Period percentiles, jitter and compute time, and the lateness against
        the schedule, ``starts[k] - (t0 + slots[k]/fs)``: its percentiles, maximum
        and ``missed_deadlines``, the cycles that started more than half a period
        late plus the slots skipped after stalls (``skipped_cycles``).
    """
    if starts.size < 1:
        return {"cycles": 0}
    T = 1.0 / fs
    slots = np.arange(starts.size) if slots is None else np.asarray(slots)
    late = starts - (t0 + slots * T)
    skipped = int(slots[-1] - (starts.size - 1))
    out = {
        "cycles": int(starts.size),
        "lateness_p50": float(np.percentile(late, 50)),
        "lateness_p99": float(np.percentile(late, 99)),
        "lateness_max": float(late.max()),
        "skipped_cycles": skipped,
        "missed_deadlines": int(np.sum(late > LATE * T)) + skipped,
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


def wait_until(deadline: float) -> None:
    """Sleep to just before `deadline` (perf_counter seconds), then spin.

    Parameters
    ----------
    deadline : float
        A time of :func:`time.perf_counter` [s].
    """
    remaining = deadline - time.perf_counter()
    if remaining > 0.002:
        time.sleep(remaining - 0.001)
    while time.perf_counter() < deadline:
        pass



@dataclasses.dataclass(frozen=True)
class RealTime:
    """Real-time settings of a paced loop's thread, as SOEM's ``ebox.c`` takes them:
    SCHED_FIFO at `priority` (its cyclic thread runs at 40; keep below 50, above it
    the kernel's network threads starve) and, optionally, pinned to one CPU (best one
    kept free of other work: ``isolcpus=``)."""

    priority: int = 40
    cpu: int | None = None


def apply_realtime(rt: RealTime) -> str:
    """Put the calling thread under `rt`; returns what was done, or why not (no
    rights: root or CAP_SYS_NICE)."""
    done = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.priority))
        done.append(f"SCHED_FIFO {rt.priority}")
    except (OSError, AttributeError) as exc:
        done.append(f"SCHED_FIFO refused ({exc})")
    if rt.cpu is not None:
        try:
            os.sched_setaffinity(0, {rt.cpu})
            done.append(f"CPU {rt.cpu}")
        except (OSError, AttributeError) as exc:
            done.append(f"CPU {rt.cpu} refused ({exc})")
    return ", ".join(done)


class _Stops:
    """The stop requests one run obeys: its own (a KeyboardInterrupt in the caller)
    and the process's (:data:`tmd.ebox.STOP`, set by signals)."""

    def __init__(self, *requests: StopRequest):
        self.requests = requests

    def __call__(self) -> bool:  # once a cycle: allocates nothing
        for r in self.requests:
            if r.is_set():
                return True
        return False

    @property
    def reason(self) -> str:
        return next((r.reason for r in self.requests if r.is_set()), "")


class EBox:
    """The loop around a backend (the virtual rig, or the real E/BOX).

    Parameters
    ----------
    backend : object
        ``sample_rate``, ``start(n) -> y0``, ``exchange(u) -> (dac, current, y)``
        and ``safe_stop()``; a backend with ``run_linear`` runs linear
        controllers compiled, faster than real time, and one with ``run_span``
        (with ``snapshot`` and ``restore``) the stretches of an unpaced run in
        which a controller holds its linear part (:meth:`run`).
    params : RigParams
        For the limits (DAC range, current limit, Nyquist).
    stop : StopRequest, optional
        A stop request this box's runs obey besides the process's
        (:data:`tmd.ebox.STOP`).

    Notes
    -----
    Every way a run stops early -- a stop request (Ctrl-C, SIGTERM), a fault of the
    controller or of the backend -- takes one path: the outputs go to 0 V (ramped
    over :data:`RAMP_SECONDS`, paced at the cycle rate, when the backend still
    answers), and the run is kept and marked aborted with the reason.
    """

    def __init__(self, backend, params, stop: StopRequest | None = None):
        self.backend = backend
        self.params = params
        self.sample_rate = float(backend.sample_rate)
        self.stop = stop

    def _ramp_down(self, u, paced: bool) -> None:
        """Take the outputs linearly from `u` to 0 V over RAMP_SECONDS (one step a
        cycle, paced to the sample rate when the loop is), then stop."""
        steps = max(1, int(RAMP_SECONDS * self.sample_rate))
        r = self.params.ebox.dac_range  # what the DAC writes of u at most
        u = np.clip(np.nan_to_num(np.asarray(u, dtype=float)), -r, r)
        t0 = time.perf_counter()
        try:
            for j in range(steps, 0, -1):
                if paced:
                    wait_until(t0 + (steps - j) / self.sample_rate)
                self.backend.exchange(u * (j - 1) / steps)
        except Exception:  # noqa: BLE001 - the backend failed on the way down: 0 V now
            pass
        finally:
            self.backend.safe_stop()

    def current_limit_voltage(self) -> float:
        """The DAC voltage [V] at which an amplifier reaches its current limit
        (``params.drive_limit_V``)."""
        return self.params.drive_limit_V

    def check(self, duration: float, excitation: np.ndarray,
              max_saturation: float = MAX_SATURATION) -> int:
        """Refuse, before anything runs, what the rig cannot do; returns the samples.

        Refused: a run length that is not positive, an excitation of the wrong
        shape or with NaN, a sample beyond the DAC's range, and an excitation
        that on its own is beyond the amplifier's current limit
        (``params.drive_limit_V``) in more than `max_saturation` of its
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
        v = self.params.drive_limit_V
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
        ``params.drive_limit_V`` (a driver that clips to the limit writes
        the step below it).
        """
        from .image import DAC_FULL_SCALE

        v = self.params.drive_limit_V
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
            max_miss_rate: float = 1e-3, max_saturation: float = MAX_SATURATION,
            stop: StopRequest | None = None) -> Run:
        """Run `controller` for `duration` seconds with `excitation` added to the DACs.

        `controller` is a :class:`LinearController` or any callable
        ``controller(y, sample_rate) -> u``. A linear controller on a backend
        that can compile it runs at once, unless `per_sample` asks for the loop
        (needed to change its gains while it runs). `realtime` paces the loop
        to the sample rate on a dedicated thread, with garbage collection paused,
        and measures every cycle (period, compute time, missed deadlines); a
        run whose share of missed deadlines or bad frames exceeds `max_miss_rate`
        is marked invalid. A real E/BOX always runs paced.

        A controller that is, for stretches, its linear part alone says so: its
        ``span(limit) -> (linear, m)`` promises that its next m calls (m <= limit)
        would return ``linear(y, fs)`` and change nothing else but what its
        ``absorb(y, u)`` then does with those samples' measurements and the linear
        part's outputs. An unpaced run on a backend with ``run_span`` runs such
        stretches compiled, with the same result as the calls one by one (to the
        bit on the virtual rig); a paced run calls the controller every sample.

        After a stall the paced loop does not catch up with bursts of cycles: it
        skips the slots it missed, books them (``timing["skipped_cycles"]``, and
        ``timing["gaps"]``: the samples measured after a gap, from the frames'
        times, and the cycles missed before each, ``timing["gap_count"]``), and a
        controller with ``skip(missed, y_before, y_after,
        fs)`` (:class:`LinearController`) advances over the gap, so that its
        derivative sees the real spacing.

        A run with more than `max_saturation` of its samples at the amplifiers'
        current limit is marked invalid too (:attr:`Run.saturation`); an
        excitation that alone exceeds it is refused before running
        (:meth:`check`). The run stops early, aborted, on a stop request: `stop`,
        the box's own, or the process's (Ctrl-C and SIGTERM under
        :func:`tmd.ebox.stop_on_signals`).
        """
        n = self.check(duration, excitation, max_saturation)
        exc = np.ascontiguousarray(excitation, dtype=float)
        started = time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())
        own = StopRequest()  # a KeyboardInterrupt in the caller
        stops = _Stops(own, STOP, *(r for r in (self.stop, stop) if r is not None))
        if (not per_sample and not realtime and isinstance(controller, LinearController)
                and hasattr(self.backend, "run_linear")):
            try:
                r = self.backend.run_linear(controller, exc, stop=stops)
            except KeyboardInterrupt:  # without stop_on_signals: after the kernel's chunk
                own.request("interrupted (Ctrl-C, KeyboardInterrupt)")
                r = {"y": np.zeros((0, 4)), "dac": np.zeros((0, 2)), "current": np.zeros((0, 2))}
            m = r["y"].shape[0]
            run = Run(self.sample_rate, r["y"], r["dac"], exc[:m], r["current"])
            if m < n:
                run.aborted = True
                run.reason = f"sample {m}: {stops.reason or 'stopped'}; outputs at 0 V"
        elif not (realtime or getattr(self.backend, "needs_realtime", False)):
            gc_was = gc.isenabled()
            gc.disable()  # a full collection can outlast a box's 100 ms watchdog
            try:
                run = self._run_per_sample(controller, n, exc, False, stops)
            finally:
                if gc_was:
                    gc.enable()
        else:
            run = self._run_paced(controller, n, exc, max_miss_rate, stops, own)
        run.recorded_at = started
        return self._saturation(run, max_saturation)

    def _run_paced(self, controller, n, exc, max_miss_rate, stops, own) -> Run:
        """The per-sample loop on its own thread. The caller waits on an event, not on
        Thread.join (which a KeyboardInterrupt can leave marking a live thread finished,
        CPython issue 90882): Ctrl-C in the caller becomes a stop request, and the
        loop ramps to 0 V and returns the run."""
        done = threading.Event()
        result = {}

        rt = getattr(self.backend, "rt", None)

        def target():
            gc_was = gc.isenabled()
            gc.disable()
            try:
                rt_state = apply_realtime(rt) if rt is not None else None
                result["run"] = self._run_per_sample(controller, n, exc, True, stops)
                if rt_state is not None:
                    result["run"].timing["rt"] = rt_state
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                result["error"] = e
            finally:
                if gc_was:
                    gc.enable()
                done.set()

        thread = threading.Thread(target=target, name="ebox-loop", daemon=True)
        # another Python thread (a tuner) holds the GIL for up to the switch interval at a
        # time, 5 ms by default: ten periods; the loop asks for it back sooner
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, 0.2 / self.sample_rate))
        thread.start()
        try:
            while True:
                try:
                    if done.wait(0.05):
                        # the thread has set `done` and has only its return left: wait
                        # for it (is_alive, not join: CPython 90882), so that no loop
                        # thread outlives run(); a busy machine made that visible
                        while thread.is_alive():
                            time.sleep(0.0005)
                        break
                except KeyboardInterrupt:
                    own.request("interrupted (Ctrl-C, KeyboardInterrupt)")
        finally:
            sys.setswitchinterval(switch)
        if "error" in result:
            raise result["error"]
        run = result["run"]
        t = run.timing
        stats = getattr(self.backend, "stats", {})
        parts = {"late against the schedule": t.get("missed_deadlines", 0),
                 "lost frames": stats.get("lost_frames", 0),
                 "working-counter errors": stats.get("wkc_errors", 0),
                 "counter gaps": stats.get("counter_gaps", 0),
                 "replies after their cycle": stats.get("late_replies", 0)}
        bad = sum(parts.values())
        slots = run.y.shape[0] + t.get("skipped_cycles", 0)  # the cycles due, run or skipped
        # a cycle late and with a counter gap is two faults of one slot: the share of
        # slots is at most 1, the counts say which faults there were
        t["miss_rate"] = min(1.0, bad / max(1, slots))
        t["max_miss_rate"] = max_miss_rate
        t.update({f"bus_{k}": v for k, v in stats.items()})
        if stats.get("adc_clipped"):  # a measurement at the converter's limit is not one
            run.reason = (run.reason + "; " if run.reason else "") + (
                f"{stats['adc_clipped']} samples with an ADC at its limit +-(10 V - 1 LSB): "
                f"the shunt or force signal clipped there")
        if t["miss_rate"] > max_miss_rate:
            run.valid = False
            what = ", ".join(f"{v} {k}" for k, v in parts.items() if v)
            run.reason = (run.reason + "; " if run.reason else "") + (
                f"invalid: {bad} missed cycles of {slots} ({t['miss_rate']:.2%}: {what}) "
                f"exceed the bound {max_miss_rate:.2%}")
        return run

    def _run_span(self, controller, held, k0, k1, exc, Y, U, I, commands):
        """Samples k0..k1-1 on the backend's compiled path with `held` (the
        controller's linear part), and the controller told of them
        (``controller.absorb(y, commands)``); returns the next measurement and
        the last output, or None for a stretch that is not finite to its end: it
        is undone, for the per-sample loop, whose checks stop the run where it fails."""
        state = self.backend.snapshot()
        xc = held.state.copy()
        y_next = self.backend.run_span(held, exc, k1, Y, U, I, commands)
        if not (np.all(np.isfinite(commands[k0:k1])) and np.all(np.isfinite(y_next))):
            self.backend.restore(state)
            held.state = xc
            Y[k0:k1], U[k0:k1], I[k0:k1] = np.nan, 0.0, np.nan  # as the run found them
            return None
        controller.absorb(Y[k0:k1], commands[k0:k1])
        return y_next, commands[k1 - 1] + exc[k1 - 1]

    def _run_per_sample(self, controller, n, exc, realtime, stops) -> Run:
        fs = self.sample_rate
        T = 1.0 / fs
        Y = np.full((n, 4), np.nan)
        U = np.zeros((n, 2))
        I = np.full((n, 2), np.nan)
        if hasattr(controller, "reset"):
            controller.reset(fs)
        skip = getattr(controller, "skip", None)
        y = self.backend.start(n)
        aborted, ended, reason = False, False, ""
        starts = np.zeros(n) if realtime else None
        compute = np.zeros(n) if realtime else None
        slots = np.zeros(n, dtype=np.int64) if realtime else None
        gaps: list[list[int]] = []  # [sample after the gap, cycles missed]
        n_gaps = 0
        gap_after = 0  # cycles missed before the measurement the exchange returns
        gap = 0  # cycles missed before this sample's measurement
        last_sent = 0.0
        y_prev = None
        slot = 0
        t0 = time.perf_counter()
        u_last = np.zeros(2)
        # an unpaced loop on a backend that can run a held controller compiled runs the
        # stretches in which the controller says it is its linear part alone that way
        spans = (None if realtime or getattr(self.backend, "run_span", None) is None
                 else getattr(controller, "span", None))
        commands = np.zeros((n, 2)) if spans is not None else None
        k = 0
        while k < n:
            if realtime:
                late = time.perf_counter() - (t0 + slot * T)
                if late > LATE * T:  # a stall: skip the slots it took, no catch-up burst
                    slot += int(math.ceil(late / T - LATE))
                wait_until(t0 + slot * T)
                starts[k] = time.perf_counter()
                slots[k] = slot
            if stops():
                self._ramp_down(u_last, realtime)
                aborted, reason = True, f"sample {k}: {stops.reason}; outputs ramped to 0 V"
                break
            if spans is not None:
                held, m = spans(min(n - k, SPAN_SAMPLES))
                if m > 0:
                    got = self._run_span(controller, held, k, k + m, exc, Y, U, I, commands)
                    if got is not None:
                        y, u_last = got
                        k += m
                        continue
                    spans = None  # not finite: sample by sample, whose checks stop the run
            Y[k] = y
            try:
                if gap and skip is not None:  # y follows a gap: the controller steps over it
                    skip(gap, y_prev, y, fs)
                u = np.asarray(controller(y, fs), dtype=float) + exc[k]
                if u.shape != (2,) or not (math.isfinite(u[0]) and math.isfinite(u[1])):
                    raise FloatingPointError(f"the controller returned {u!r}")
            except EndRun as end:  # the controller is done: a normal end
                self._ramp_down(u_last, realtime)
                ended, reason = True, f"sample {k}: ended by the controller ({end})"
                break
            except KeyboardInterrupt:
                self._ramp_down(u_last, realtime)
                aborted, reason = True, f"sample {k}: interrupted (Ctrl-C, KeyboardInterrupt); outputs ramped to 0 V"
                break
            except Exception as exc_info:  # any fault of the controller: outputs to 0 V
                self._ramp_down(u_last, realtime)
                aborted = True
                reason = f"sample {k}: controller {type(exc_info).__name__}: {exc_info}"
                break
            if realtime:
                compute[k] = time.perf_counter() - starts[k]
            y_prev = y
            try:
                if realtime:  # the frame goes out, the box samples: the measurement's time
                    sent = time.perf_counter()
                    missed = int(round((sent - last_sent) * fs)) - 1 if k else 0
                    if missed > 0:  # the measurement now taken follows a gap
                        gap_after, n_gaps = missed, n_gaps + 1
                        if len(gaps) < MAX_GAPS_LISTED:
                            gaps.append([k + 1, missed])
                    last_sent = sent
                U[k], I[k], y = self.backend.exchange(u)
            except KeyboardInterrupt:
                self._ramp_down(u, realtime)
                aborted, reason = True, f"sample {k}: interrupted (Ctrl-C, KeyboardInterrupt); outputs ramped to 0 V"
                break
            except Exception as exc_info:  # the rig or the bus failed
                self._ramp_down(u, realtime)
                aborted = True
                reason = f"sample {k}: backend {type(exc_info).__name__}: {exc_info}"
                break
            u_last = u
            slot += 1
            gap, gap_after = gap_after, 0
            k += 1
        else:  # the whole run: a bus's outputs ramp to 0 V too, never a step
            if getattr(self.backend, "ramp_at_end", False) and np.any(u_last):
                self._ramp_down(u_last, realtime)
            else:
                self.backend.safe_stop()
        if aborted or ended:
            Y, U, I, exc = Y[: k + 1], U[: k + 1], I[: k + 1], exc[: k + 1]
            U[k] = 0.0
        m = Y.shape[0]
        timing = _timing(starts[:m], compute[:m], fs, t0, slots[:m]) if realtime else {}
        if realtime:
            timing["gaps"] = gaps
            timing["gap_count"] = n_gaps
        return Run(fs, Y, U, exc, I, aborted, reason, timing)
