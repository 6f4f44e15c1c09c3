"""A tuning judged on the true plant: where a virtual rig runs a plant of its own
(:mod:`tmd.plant`), the model of that plant says what the tuner should have found.

The tuner only knows the parameter files; the plant's model knows the truth. Its
optimum of the tuning's criterion, over the sets that are safe on the plant itself
(no box of model error) at or above the tuner's D2 floor, is found on a grid zoomed in
three times, on the plant's sampled twin (the E-box's loop with its delay: at 60 Hz
the continuous model's optimum is 6 % off it); the tuning's result is then the share of that optimum it reached, and each
commanded set is checked against the plant's own decay rule.
"""

from __future__ import annotations

import math

import numpy as np

from .. import study
from ..params import RigParams
from .base import Point
from .safety import Safety, Uncertainty
from .tuner import d2_floor

__all__ = ["plant_twin", "plant_optimum", "judge_on_plant"]


def plant_twin(plan, plant: RigParams):
    """The plant's sampled twin (:class:`tmd.tuning_rig.SampledModelExperiment`): the
    E-box's loop (held outputs, backward differences, its delay and, on a rig, the
    plant's own lead and encoder resonance) measured with the plant's exact correction,
    so that its criterion is the one of the plant's true states. A criterion that is
    biased on a rig (mean, extracted) is judged by its corrected form: the truth it
    stands for."""
    from ..tuning_rig import RIG_CRITERIA, SampledModelExperiment

    r = plan.request
    criterion = r.criterion
    if plan.safety.dynamics and f"{criterion}-corrected" in RIG_CRITERIA:
        criterion = f"{criterion}-corrected"
    return SampledModelExperiment(plant, r.freq, criterion, disturbance_V=plan.disturbance,
                                  delay=plan.safety.delay, d2=plant.tmd.d2,
                                  dynamics=plan.safety.dynamics)


def _values(twin, kp, dd) -> tuple[np.ndarray, np.ndarray]:
    """The twin's criterion and the input power it divides by at the points (kp, dd)."""
    shape = np.shape(kp)
    pts = [Point(float(a), float(b)) for a, b in zip(np.ravel(kp), np.ravel(dd))]
    crit = twin.criteria(pts)
    return (np.array([c[twin.key] for c in crit], dtype=float).reshape(shape),
            np.array([c["p_in_corrected" if twin.key.endswith("_corrected") else "p_in"]
                      for c in crit], dtype=float).reshape(shape))


def plant_optimum(twin, safety: Safety, *, min_power: float = 0.0, n: int = 31,
                  rounds: int = 3) -> dict | None:
    """The largest criterion of `twin` (a plant's :class:`SampledModelExperiment`) over the
    sets `safety` admits with D2 at or above the floor and an input power above
    `min_power` [W]: a grid of n x n over the model's default axes (D2 in log), then
    `rounds` grids of n x n, each a quarter of the span before, about the best point.
    None if no set qualifies.

    An energy criterion divides by the disturbance's input power; where the payload's
    own controller (its delay, its motor's lead) does the work on the payload that power
    passes through zero and the ratio has no bound (at 60 Hz on a plant 8 % off, 3427
    at a set whose input power is -5e-6 W; at 70 Hz, 79 where it is +1e-4 of its
    usual): such a set dissipates nothing the disturbance gave. The result carries
    ``p_in`` so that a reader sees where it lies."""
    plant, freq, key = twin.params, twin.freq, twin.key
    floor = d2_floor(plant, freq, I2=plant.tmd.I2)
    kp_ax, d_ax = study.default_active_axes(plant, freq, n)
    lo_k, hi_k = float(kp_ax[0]), float(kp_ax[-1])
    lo_d, hi_d = math.log10(max(float(d_ax[0]), floor)), math.log10(float(d_ax[-1]))
    best = None
    for _ in range(rounds + 1):
        KP, LD = np.meshgrid(np.linspace(lo_k, hi_k, n), np.linspace(lo_d, hi_d, n),
                             indexing="ij")
        DD = 10.0**LD
        ok = (DD >= floor) & np.asarray(safety.safe(KP, DD), dtype=bool)
        z = np.full(KP.shape, -np.inf)
        p_in = np.full(KP.shape, np.nan)
        if ok.any():
            z[ok], p_in[ok] = _values(twin, KP[ok], DD[ok])
        z[~(np.isfinite(z) & (p_in > max(min_power, 0.0)))] = -np.inf
        i = np.unravel_index(np.argmax(z), z.shape)
        if np.isfinite(z[i]) and (best is None or z[i] > best[key]):
            best = {"Kp2": float(KP[i]), "D2": float(DD[i]), key: float(z[i]),
                    "p_in": float(p_in[i])}
        if best is None:
            break
        wk, wd = (hi_k - lo_k) / 8, (hi_d - lo_d) / 8
        lo_k, hi_k = best["Kp2"] - wk, best["Kp2"] + wk
        c = math.log10(best["D2"])
        lo_d, hi_d = max(c - wd, math.log10(floor)), c + wd
    return best


def judge_on_plant(plan, plant: RigParams, point: Point, commanded) -> dict:
    """How the tuning of `plan` did on the true `plant`: the optimum of the plant's
    sampled twin (:func:`plant_optimum`) over the sets that draw at least half the input
    power the result draws (``min_input_power``), the criterion at the result `point`,
    its share of the optimum (``share_of_optimum``), and the commanded sets (Points)
    that the plant's own decay rule (no box of model error) refuses."""
    r = plan.request
    twin = plant_twin(plan, plant)
    safety = Safety(plant, r.freq, plan.disturbance, uncertainty=Uncertainty.none(),
                    decay_time=r.decay_time, dynamics=plan.safety.dynamics)
    safety.delay = plan.safety.delay
    ok = math.isfinite(point.Kp2) and math.isfinite(point.D2)
    # the optimum among sets where the disturbance still does the work: at least half
    # the input power it does at the result (plant_optimum: the ratio has no bound
    # where that power vanishes)
    min_power = 0.0
    if ok:
        z_at, p_at = (float(v[0]) for v in _values(twin, np.array([point.Kp2]),
                                                    np.array([point.D2])))
        min_power = 0.5 * p_at if math.isfinite(p_at) else 0.0
    opt = plant_optimum(twin, safety, min_power=min_power)
    out = {"key": twin.key, "optimum": opt, "min_input_power": min_power, "at_result": None,
           "share_of_optimum": None, "unsafe_commanded": [], "commanded": len(commanded)}
    for p in commanded:
        why = safety.check(p)
        if why:
            out["unsafe_commanded"].append({"Kp2": p.Kp2, "D2": p.D2, "why": why})
    if not ok:
        return out
    out["at_result"] = z_at
    if opt is not None and math.isfinite(z_at):
        out["share_of_optimum"] = z_at / opt[twin.key]
    return out
