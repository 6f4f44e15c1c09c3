"""One call that builds and runs a tuning from its settings: :class:`TuneRequest`,
:func:`plan_tuning` (every setting checked, before a rig is opened) and
:func:`run_tuning` (the experiment, the law, on the model or on a rig's backend).

``tmd tune`` only parses its options into a :class:`TuneRequest`, opens the rig it
names and prints what :func:`run_tuning` returns.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from .. import study
from ..errors import TmdError
from ..limits import LimitError, check_record
from ..params import RigParams, plausible_range
from ..simulate import Protocol
from ..vocabulary import DEFAULT_PROTOCOL, RIGS, RUNNERS
from .base import Point, TuningError, check_frequency, check_rod
from .experiments import CRITERIA, ModelExperiment
from .laws import NewtonSettings
from .result import EXIT_CODES, TuneResult
from .safety import Safety, Uncertainty
from .tuner import check_start, default_start, tune



#: The model error a set must survive on a rig by default: I2, k_rod and the gain per
#: volt within 10 %, 10 % and 5 % of the files, one sample of delay more.
RIG_UNCERTAINTY = (0.1, 0.1, 0.05, 1)

#: The criteria a rig measures through its actuator lead and encoder resonance
#: uncorrected: their measured peak lies off the criterion of the rig's true states
#: (the bias study, :mod:`tmd.tuning_bias`). A tuning by one says so in its JSON.
BIASED_ON_A_RIG = {
    name: "measured from the rig's signals without correcting the actuator lead and the "
          "encoder resonance: its peak lies off the true criterion's (the -corrected "
          "criteria undo them)"
    for name in ("mean", "rms", "partial", "total", "extracted")}


@dataclasses.dataclass(frozen=True)
class TuneRequest:
    """What a tuning is asked to do (the options of ``tmd tune``).

    Attributes
    ----------
    freq : float
        Disturbance frequency [Hz].
    rig : {"model", "virtual", "ebox"}
        Where the experiments run.
    method : {"prior", "newton", "thesis", "esc"}
        "prior" (the default) takes the identified model as its prior: on the model
        the model, on a rig its sampled twin
        (:class:`tmd.tuning_rig.SampledModelExperiment`).
    criterion : str
        A name of :data:`CRITERIA` (default "mean-corrected": on a rig the booked power
        from signals corrected by the identified actuator lead and encoder resonance,
        unbiased where "mean" is not; on the model it is "mean"). A criterion that a
        rig measures through those dynamics uncorrected is marked biased
        (:data:`BIASED_ON_A_RIG`).
    protocol : str
        On the model: how a run becomes numbers (:meth:`tmd.simulate.Protocol.parse`);
        a rig always measures the steady state.
    iterations : int
    start : (Kp2, D2), optional
        Default :func:`default_start`.
    disturbance : float, optional
        Amplitude on the payload's DAC [V]; default half the drive limit.
    k_rod, d2 : float, optional
        The rod (default tmd.toml's; a rig's stiffness is its own).
    uncertainty : (I2, k_rod, gain, extra delay), optional
        The model error every set must survive (:class:`Uncertainty`); default none on
        the model (the model is the plant), :data:`RIG_UNCERTAINTY` on a rig.
    decay_time : float
        A transient decays to 1 % within this [s] (:class:`Safety`).
    window, settle_max, max_seconds : float
        A rig: the measuring window, the longest wait after a gain change and the
        run's planned length [s].
    realtime : bool
        Pace the virtual rig to the sample rate.
    ideal : bool
        The rig is a virtual rig without its non-idealities (--ideal): no criterion is
        biased there.
    """

    freq: float
    rig: str = "model"
    method: str = "prior"
    criterion: str = "mean-corrected"
    protocol: str = DEFAULT_PROTOCOL
    iterations: int = 15
    start: tuple | None = None
    disturbance: float | None = None
    k_rod: float | None = None
    d2: float | None = None
    uncertainty: tuple | None = None
    decay_time: float = 2.0
    window: float = 1.0
    settle_max: float = 3.0
    max_seconds: float = 600.0
    realtime: bool = False
    ideal: bool = False

    @property
    def criterion_bias(self) -> str | None:
        """Why the criterion is biased where it is measured, or None."""
        if self.rig == "model" or self.ideal:
            return None
        return BIASED_ON_A_RIG.get(self.criterion)


@dataclasses.dataclass
class TunePlan:
    """A checked :class:`TuneRequest`: the values it resolves to."""

    request: TuneRequest
    params: RigParams
    k_rod: float
    d2: float
    disturbance: float
    start: Point | None
    safety: Safety
    protocol: Protocol
    #: A rig: the samples of the run at most (--max-seconds); 0 on the model.
    samples: int = 0


def plan_tuning(request: TuneRequest, params: RigParams) -> TunePlan:
    """Check every setting of `request` and resolve its defaults (no experiment runs).

    Parameters
    ----------
    request : TuneRequest
    params : RigParams

    Returns
    -------
    TunePlan

    Raises
    ------
    TuningError
        Naming the option that is wrong.
    """
    r = request
    fs = params.ebox.sample_rate
    check_frequency(r.freq, fs)
    if r.rig not in RIGS:
        raise TuningError(f"--rig: unknown rig {r.rig!r}; choose from {', '.join(RIGS)}")
    if r.method not in RUNNERS:
        raise TuningError(f"--method: unknown method {r.method!r}; choose from "
                          f"{', '.join(RUNNERS)}")
    if r.criterion not in CRITERIA:
        raise TuningError(f"--criterion: unknown criterion {r.criterion!r}; choose from "
                          f"{', '.join(CRITERIA)}")
    if r.method == "esc" and r.rig == "model":
        raise TuningError("--method esc needs a rig (--rig virtual or ebox): extremum seeking "
                          "dithers the gains of a running loop")
    if not (isinstance(r.iterations, int) and r.iterations >= 1):
        raise TuningError(f"--iterations must be a positive integer, got {r.iterations!r}")
    k_rod, d2 = check_rod(params, r.k_rod, r.d2)
    if r.rig != "model" and r.k_rod is not None and k_rod != params.tmd.k_rod:
        raise TuningError("--k-rod: the rod of a rig is the rig's own (tmd.toml)")
    for name in ("disturbance", "window", "settle_max", "max_seconds", "decay_time"):
        v = getattr(r, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise TuningError(f"--{name.replace('_', '-')} must be positive, got {v!r}")
    samples = 0
    if r.rig != "model":  # the run's record, allocated before anything runs
        try:
            samples = check_record(r.max_seconds, fs, "--max-seconds: the tuning's run")
        except LimitError as exc:
            raise TuningError(str(exc)) from None
        window = max(r.window, 10.0 / r.freq)
        least = 2 * window + r.settle_max
        if r.max_seconds < least:
            raise TuningError(f"--max-seconds {r.max_seconds:g} s holds no tuning: the "
                              f"controller-off measurement and one experiment take at least "
                              f"{least:.3g} s (two windows of {window:.3g} s, --window or 10 "
                              f"periods at {r.freq:g} Hz, and --settle-max {r.settle_max:g} s)")
    limit = params.drive_limit_V
    disturbance = 0.5 * limit if r.disturbance is None else float(r.disturbance)
    if disturbance > limit:
        raise TuningError(f"--disturbance: {disturbance:g} V is beyond the drive limit "
                          f"{limit:.3g} V (the DAC's range or the current limit over the "
                          f"amplifier's gain)")
    start = None
    if r.start is not None:
        if not all(math.isfinite(v) for v in r.start):
            raise TuningError(f"--start: Kp2 and D2 must be finite, got {list(r.start)}")
        for name, v, unit in (("Kp2", r.start[0], "V/rad"), ("D2", r.start[1], "V s/rad")):
            hi = plausible_range(unit)[1]
            if abs(v) > hi:
                raise TuningError(f"--start: {name} = {v:g} {unit} is beyond the plausible "
                                  f"{hi:g} {unit} of a gain")
        start = Point(*map(float, r.start))
    uncertainty = r.uncertainty
    if uncertainty is None:
        uncertainty = (0, 0, 0, 0) if r.rig == "model" else RIG_UNCERTAINTY
    i2, kr, gn, dl = uncertainty
    if not float(dl).is_integer():
        raise TuningError(f"--uncertainty: the extra delay is a whole number of samples, "
                          f"got {dl:g}")
    try:
        box = Uncertainty(i2, kr, gn, int(dl))
    except TuningError as exc:
        raise TuningError(f"--uncertainty: {exc}") from None
    # on a rig its own dynamics (rig.toml) are in the loop the safety checks
    safety = Safety(params, r.freq, disturbance, k_rod=k_rod, d2=d2, uncertainty=box,
                    decay_time=r.decay_time, dynamics=r.rig != "model" and not r.ideal)
    try:
        proto = Protocol.parse(r.protocol if r.rig == "model" else "steady",
                               amplitude=params.gain * disturbance, sample_rate=fs)
    except ValueError as exc:
        raise TuningError(f"--protocol: {exc}") from None
    if start is not None:
        check_start(safety, start)
    return TunePlan(r, params, k_rod, d2, disturbance, start, safety, proto, samples)


@dataclasses.dataclass
class Tuning:
    """What :func:`run_tuning` returns.

    `result` is a :class:`TuneResult` (or, for extremum seeking, a
    :class:`tmd.tuning_rig.ESCResult`); on a rig, `run` is the recorded run,
    `record` the run file's experiment settings and `controller_off` the
    measurement with the TMD controller off. `summary` holds the JSON fields
    beyond the result's own (:meth:`as_dict`).

    The run is not saved: ``tmd tune`` saves it, and from Python
    ``tmd.save_run(path, tuning.run, experiment=tuning.record, controller={"type": "pd",
    "K1": ..., "D1": ..., "Kp2": "tuned", "D2": "tuned"}, backend="virtual:tmd", seed=S,
    params=params)`` does (:func:`tmd.runs.save_run`).
    """

    plan: TunePlan
    result: object
    key: str
    run: object = None
    record: dict | None = None
    controller_off: object = None
    summary: dict = dataclasses.field(default_factory=dict)

    def __repr__(self) -> str:
        r = self.plan.request
        return (f"Tuning({r.method}, {r.criterion} at {r.freq:g} Hz on the {r.rig}: "
                f"{self.result!r}{'' if self.run is None else '; its run ' + repr(self.run)})")

    @property
    def exit_code(self) -> int:
        """The stop reason's exit status (:data:`EXIT_CODES`); extremum seeking never
        decides it converged, its planned run is the iteration limit."""
        if isinstance(self.result, TuneResult):
            return self.result.exit_code
        return EXIT_CODES[{"seconds": "iterations", "ended": "nan"}.get(
            self.result.stop_reason, self.result.stop_reason)]

    def as_dict(self) -> dict:
        p, r = self.plan, self.plan.request
        out = {"freq_hz": r.freq, "params": str(p.params.directory), "rig": r.rig,
               "method": r.method, "criterion": self.key, "criterion_name": r.criterion,
               "criterion_description": CRITERIA[r.criterion][1],
               "criterion_bias": r.criterion_bias,
               "protocol": p.protocol.as_dict(), "disturbance_V": p.disturbance,
               "safety": p.safety.describe()}
        if isinstance(self.result, TuneResult):
            out.update(self.result.as_dict())
        else:
            res, g = self.result, p.params.gain
            from .. import models

            out.update({"Kp2": res.point.Kp2, "D2": res.point.D2,
                        "k_eff": float(models.effective_stiffness(p.k_rod, res.point.Kp2, g)),
                        "d_eff": float(models.active_damping(res.point.D2, g)), "J": res.J,
                        "stop_reason": res.stop_reason, "exit_code": self.exit_code,
                        "refused_updates": res.refused,
                        "rig_seconds": res.run.y.shape[0] / p.params.ebox.sample_rate,
                        "iterations": [], "experiments": [], "trajectory": res.trajectory,
                        "start": dataclasses.asdict(res.start)})
        out.update(self.summary)
        return out


def model_reference(plan: TunePlan, n: int = 61) -> dict:
    """The model's grid optimum of the tuning's criterion over the sets the tuner may
    command (safe, D2 at or above its floor :func:`d2_floor`), and its least payload
    motion there, under the plan's protocol, for comparison: ``grid_optimum`` and
    ``grid_min_rms``, each Kp2, D2, k_eff, d_eff, the criterion and rms theta1.

    Where no grid point may be commanded (a frequency at the edge of what the rig can
    tune), both are None and ``reference_unavailable`` says why: the tuning's own
    result stands without them.

    Parameters
    ----------
    plan : TunePlan
    n : int, optional
        Points of the grid's Kp2 axis and of its D2 axis before the floor cuts it
        (:func:`tmd.study.default_active_axes`).

    Returns
    -------
    dict
        ``grid_optimum``, ``grid_min_rms``, ``reference_unavailable``, and the
        ``model_protocol``, ``model_key`` and ``tuned_stiffness`` [N m/rad].
    """
    from .tuner import d2_floor

    r, params = plan.request, plan.params
    isolation = r.criterion == "isolation"
    mkey = "rms_theta1" if isolation else study.criterion_key(r.criterion)
    out = {"model_protocol": plan.protocol.name, "model_key": mkey,
           "tuned_stiffness": plan.safety.I2 * (2 * math.pi * r.freq) ** 2,
           "reference_unavailable": None}
    floor = d2_floor(params, r.freq, I2=plan.safety.I2)
    kp_ax, D_ax = study.default_active_axes(params, r.freq, n)
    D_ax = D_ax[D_ax >= floor]
    if D_ax.size == 0:
        return {**out, "grid_optimum": None, "grid_min_rms": None,
                "reference_unavailable": f"the model's grid holds no D2 at or above the "
                                         f"tuner's floor {floor:.3g} V s/rad"}
    grid = study.active_study(params, r.freq, plan.protocol, kp_ax, D_ax, k_rod=plan.k_rod,
                              d2=plan.d2, criterion="mean" if isolation else r.criterion)
    KP, DD = np.meshgrid(kp_ax, D_ax, indexing="ij")
    grid.maps["stable"] = grid.maps["stable"] & plan.safety.safe(KP, DD)
    try:
        opt, low = (grid.min_rms() if isolation else grid.optimum()), grid.min_rms()
    except study.StudyError:
        return {**out, "grid_optimum": None, "grid_min_rms": None,
                "reference_unavailable": f"no set of the model's {n} x {D_ax.size} grid "
                                         f"(D2 at or above the floor {floor:.3g} V s/rad) is "
                                         f"safe at {r.freq:g} Hz"}
    cols = ("Kp2", "D2", "k_eff", "d_eff", *dict.fromkeys((mkey, "rms_theta1")))
    return {**out, "grid_optimum": {k: opt[k] for k in cols},
            "grid_min_rms": {k: low[k] for k in cols}}


def run_tuning(request: TuneRequest | TunePlan, params: RigParams | None = None, *,
               backend=None, progress: Callable[[dict], None] | None = None,
               observer: Callable | None = None, reference: bool = True) -> Tuning:
    """Build the tuning `request` asks for and run it.

    Parameters
    ----------
    request : TuneRequest or TunePlan
        A request (checked here by :func:`plan_tuning` with `params`), or a plan.
    params : RigParams, optional
        With a request: the rig (a plan holds its own).
    backend : object, optional
        For ``rig != "model"``: the E-box backend to run on (the virtual rig, the
        emulated or the real E/BOX), already connected; the caller closes it. A stop
        request (:data:`tmd.ebox.STOP`, set by a signal under
        :func:`tmd.ebox.stop_on_signals`) ends the run, ramped to 0 V and kept,
        marked aborted.
    progress : callable, optional
        Called with each iteration's record.
    observer : callable, optional
        A rig: called after each experiment (:class:`tmd.tuning_rig.RigExperiment`).
    reference : bool
        Add the model's grid optimum (:func:`model_reference`) to the summary.

    Returns
    -------
    Tuning
    """
    plan = request if isinstance(request, TunePlan) else plan_tuning(request, params)
    r, params, safety = plan.request, plan.params, plan.safety
    summary: dict = {}
    if r.rig == "model":
        experiment = ModelExperiment(params, r.freq, plan.protocol, r.criterion,
                                     k_rod=plan.k_rod, d2=plan.d2)
        res = tune(experiment, safety, method=r.method, start=plan.start,
                   iterations=r.iterations, progress=progress, prior=experiment)
        summary["rms_theta1_without_tmd"] = experiment.without_tmd()
        out = Tuning(plan, res, experiment.key, summary=summary)
    else:
        if backend is None:
            raise TuningError(f"rig {r.rig!r} (--rig {r.rig}): a tuning on a rig needs its "
                              f"backend, run_tuning(..., backend=VirtualRig(...)) or an E/BOX "
                              f"backend")
        from ..tuning_rig import rig_has_dynamics

        safety.delay = int(getattr(backend, "delay_samples", 1))
        safety.dynamics = safety.dynamics and rig_has_dynamics(backend)
        out = (_run_esc(plan, backend) if r.method == "esc"
               else _run_rig(plan, backend, progress, observer))
    if reference:  # the tuning has ended: nothing the reference does may lose it
        try:
            out.summary.update(model_reference(plan))
        except TmdError as exc:
            out.summary.update(grid_optimum=None, grid_min_rms=None,
                               reference_unavailable=str(exc))
    return out


def _run_rig(plan: TunePlan, backend, progress, observer) -> Tuning:
    from ..tuning_rig import RigExperiment, SampledModelExperiment

    r, params, safety = plan.request, plan.params, plan.safety
    twin = SampledModelExperiment(params, r.freq, r.criterion, disturbance_V=plan.disturbance,
                                  delay=safety.delay, d2=plan.d2, window=r.window,
                                  settle_max=r.settle_max, dynamics=safety.dynamics)
    experiment = RigExperiment(params, backend, r.freq, r.criterion,
                               disturbance_V=plan.disturbance, window=r.window,
                               settle_max=r.settle_max, max_seconds=r.max_seconds,
                               realtime=r.realtime, d2=plan.d2, observer=observer,
                               dynamics=safety.dynamics)
    with experiment:
        off = experiment.controller_off()
        res = tune(experiment, safety, method=r.method, start=plan.start,
                   iterations=r.iterations, progress=progress,
                   newton=(NewtonSettings.for_prior() if r.method == "prior"
                           else NewtonSettings.for_rig()), prior=twin)
    run = experiment.run
    record = experiment.record_settings(
        method=r.method, stop_reason=res.stop_reason,
        result={"Kp2": res.point.Kp2, "D2": res.point.D2, "J": res.J})
    summary = {"controller_off": off.as_dict(), "rms_theta1_controller_off": off.rms_theta1,
               "rig_settings": experiment.describe(), "run_valid": run.valid,
               "run_reason": run.reason, "valid": bool(run.valid and not run.aborted),
               "aborted": bool(run.aborted)}
    return Tuning(plan, res, experiment.key, run, record, off, summary)


def _run_esc(plan: TunePlan, backend) -> Tuning:
    from ..files import plain
    from ..tuning_rig import ESCSettings, esc_tune, rig_criterion_key

    r, params, safety = plan.request, plan.params, plan.safety
    start = plan.start or default_start(params, r.freq, k_rod=plan.k_rod, safety=safety)
    settings = ESCSettings(seconds=r.max_seconds)
    res = esc_tune(params, backend, r.freq, r.criterion, safety,
                   disturbance_V=plan.disturbance, start=start, settings=settings, d2=plan.d2,
                   realtime=r.realtime)
    res.start = start
    key = rig_criterion_key(r.criterion)
    record = plain({"kind": "tune", "method": "esc", "freq_hz": r.freq, "criterion": key,
                    "settings": dataclasses.asdict(settings), "trajectory": res.trajectory,
                    "stop_reason": res.stop_reason})
    run = res.run
    summary = {"settings": dataclasses.asdict(settings), "run_valid": run.valid,
               "run_reason": run.reason, "valid": bool(run.valid and not run.aborted),
               "aborted": bool(run.aborted)}
    return Tuning(plan, res, key, run, record, None, summary)
