"""The tuner: an update law run on an experiment, every set checked first; its
start and the D2 floor."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from .. import models
from ..params import RigParams
from .base import Measurement, Point, TuningError
from .laws import NewtonSettings, ThesisSettings, newton_law, prior_law, thesis_law
from .result import METHODS, TuneResult
from .safety import Safety


def absorber_point(params: RigParams, freq: float, stiffness: float = 1.0, zeta: float = 0.05,
                   *, k_rod=None, I2=None) -> Point:
    """The gains that make the TMD an absorber with `stiffness` times the tuned stiffness
    I2 (2 pi f)^2 and the relative damping `zeta` at that frequency.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    stiffness : float, optional
        Effective stiffness as a share of the tuned stiffness [-].
    zeta : float, optional
        Relative damping [-].
    k_rod : float, optional
        Rod stiffness [N m/rad] (default tmd.toml's).
    I2 : float, optional
        The TMD's inertia [kg m^2] (default tmd.toml's).

    Returns
    -------
    Point
    """
    t, g = params.tmd, params.gain
    k_rod = t.k_rod if k_rod is None else k_rod
    I2 = t.I2 if I2 is None else I2
    w = 2 * math.pi * freq
    return Point(float(models.kp_for_stiffness(stiffness * I2 * w * w, k_rod, g)),
                 float(models.d_for_damping(2 * zeta * I2 * w, g)))


def d2_floor(params: RigParams, freq: float, *, I2=None, zeta: float = 1e-3) -> float:
    """The smallest D2 the tuner starts from [V s/rad]: the relative damping `zeta`
    (0.1 %) of the absorber tuned to `freq`, ``2 zeta I2 (2 pi freq) / (ampl Ke)``.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    I2 : float, optional
        The TMD's inertia [kg m^2] (default tmd.toml's).
    zeta : float, optional
        Relative damping [-].

    Returns
    -------
    float
        D2 [V s/rad].
    """
    I2 = params.tmd.I2 if I2 is None else I2
    return float(models.d_for_damping(2 * zeta * I2 * 2 * math.pi * freq, params.gain))


def default_start(params: RigParams, freq: float, *, k_rod=None, I2=None,
                  safety: "Safety | None" = None) -> Point:
    """A start for the tuner that assumes nothing but the disturbance frequency: the
    absorber 20 % soft of the tuned stiffness I2 (2 pi f)^2, with 5 % relative damping;
    with `safety`, the damping is raised (to 40 %, which the E-box's delay asks for at
    high frequencies) or lowered (to 0.5 %), and the stiffness moved toward the tuned
    one, until the set is safe.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    k_rod : float, optional
        Rod stiffness [N m/rad] (default tmd.toml's).
    I2 : float, optional
        The TMD's inertia [kg m^2] (default tmd.toml's).
    safety : Safety, optional
        The check the start must pass; default none (the first set, 80 % and 5 %).

    Returns
    -------
    Point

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


def check_start(safety: Safety, start: Point | None) -> Point:
    """The tuner's start: `start`, checked (at or above the D2 floor of :func:`d2_floor`,
    and safe), or :func:`default_start`.

    Parameters
    ----------
    safety : Safety
        The check, with the rig, frequency, rod and inertia of the tuning.
    start : Point or None
        The start asked for; None: :func:`default_start`.

    Returns
    -------
    Point

    Raises
    ------
    TuningError
        If `start` is below the floor or not safe (or no default start is safe).
    """
    if start is None:
        return default_start(safety.params, safety.freq, k_rod=safety.k_rod, I2=safety.I2,
                             safety=safety)
    floor = d2_floor(safety.params, safety.freq, I2=safety.I2)
    if not start.D2 >= floor:
        raise TuningError(f"--start: D2 = {start.D2:.4g} V s/rad is below the tuner's floor "
                          f"{floor:.3g} V s/rad (0.1 % relative damping of the absorber tuned "
                          f"to {safety.freq:g} Hz): the tuner steps D2 in decades, and a start "
                          f"at or near 0 would be pinned there; start at the floor or above")
    why = safety.check(start)
    if why:
        raise TuningError(f"the start point is not safe: {why}")
    return start


def prior_candidates(safety: Safety, floor: float, n: int = 31) -> np.ndarray:
    """Where the prior tuner looks for the model's best set: scaled gains (stiffness
    share of the tuned stiffness, log10 D2), 0.5 to 2 times the tuned stiffness and D2
    from the floor up 3 decades, n x n."""
    k = np.linspace(0.5, 2.0, n)
    d = np.linspace(math.log10(floor), math.log10(floor) + 3.0, n)
    return np.stack(np.meshgrid(k, d, indexing="ij"), -1).reshape(-1, 2)


def _safe_many(safety: Safety, floor: float, pts) -> np.ndarray:
    kp = np.array([p.Kp2 for p in pts], dtype=float)
    d = np.array([p.D2 for p in pts], dtype=float)
    return (d >= floor) & np.asarray(safety.safe(kp, d), dtype=bool)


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
         newton: NewtonSettings = NewtonSettings(), prior=None,
         progress: Callable[[dict], None] | None = None) -> TuneResult:
    """Run an update law on an experiment, every set checked by `safety` first.

    Parameters
    ----------
    experiment : ModelExperiment or RigExperiment
        ``measure(points) -> measurements``.
    safety : Safety
    method : {"thesis", "newton", "prior"}
    prior : experiment, optional
        For "prior": the identified model the tuner takes as its prior (its
        ``values(points)``, else ``measure``): on a rig its digital twin
        (:class:`tmd.tuning_rig.SampledModelExperiment`), on the model the model.
    start : Point, optional
        Default :func:`default_start`.
    iterations : int
        At most this many iterations.
    progress : callable, optional
        Called with each iteration's record as it completes.
    thesis : ThesisSettings, optional
        Settings of the "thesis" law (:func:`thesis_law`).
    newton : NewtonSettings, optional
        Settings of the "newton" and "prior" laws (:func:`newton_law`).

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
    floor = d2_floor(params, safety.freq, I2=safety.I2)
    history: list = []

    def margins(p):
        return {**safety.margins(p), "d2-floor": (math.log10(p.D2 / floor) if p.D2 > 0
                                                  else -math.inf)}

    if method == "prior":  # the start is never commanded: the first set is the model's best
        if prior is None:
            raise TuningError("--method prior needs the model to use as its prior")
        values = getattr(prior, "values", None) or (lambda pts: np.array(
            [m.J for m in prior.measure(pts)], dtype=float))
        law = prior_law(start or Point(math.nan, math.nan), newton, history, freq=safety.freq,
                        I2=safety.I2, k_rod=safety.k_rod, gain=params.gain,
                        iterations=iterations, model=values,
                        candidates=prior_candidates(safety, floor),
                        safe_many=lambda pts: _safe_many(safety, floor, pts), margins=margins)
    else:
        start = check_start(safety, start)
    if method == "thesis":
        law = thesis_law(start, thesis, history, iterations=iterations,
                         bound=_bounder(params, safety.freq, safety.I2, safety.k_rod))
    elif method == "newton":
        law = newton_law(start, newton, history, freq=safety.freq, I2=safety.I2,
                         k_rod=safety.k_rod, gain=params.gain, iterations=iterations,
                         safe=lambda p: p.D2 >= floor and bool(safety.safe(p.Kp2, p.D2)),
                         margins=margins)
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
    if start is None:  # the prior's: where it began measuring
        start = measured[0].point if measured else Point(math.nan, math.nan)
    if point is None:  # the prior stopped before its first iteration ended: its best so far
        done_J = [m for m in measured if math.isfinite(m.J)]
        point = max(done_J, key=lambda m: m.J).point if done_J else start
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
