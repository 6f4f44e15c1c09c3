"""The update laws: generators that yield the gain sets they want measured and
receive the measurements, so the same law runs on any experiment."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Generator

import numpy as np

from .base import Measurement, Point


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
    #: The prior tuner says "converged" only where its measurements near the centre
    #: determine the rig's own curvature (a full quadratic: :func:`_verification`),
    #: not only the model's: a twin off the rig stops short of the optimum otherwise.
    verify: bool = False

    @classmethod
    def for_rig(cls) -> "NewtonSettings":
        """Settings for measured experiments: perturbations of 5 % in stiffness and a
        quarter decade in D2 move J by a few 1e-3 near the optimum, well above the
        spread of one 1-s window on the virtual rig (1e-3 of J, measured by repeating
        a set; the book's chapter 4), and a predicted gain below three times that
        spread ends the tuning."""
        return cls(h_stiffness=0.05, h_log_d2=0.25, radius=0.15, noise=1e-3)

    @classmethod
    def for_prior(cls) -> "NewtonSettings":
        """Settings of the prior tuner (:func:`prior_law`) on a rig: it fits only an offset
        and a gradient to the rig, so its probes may be longer (10 % in stiffness, a
        quarter decade in D2), which lifts a gradient out of the noise where the
        criterion is flat in stiffness (the mean criterion on the virtual rig changes
        by 1 % over 0.17 of the tuned stiffness at 30 Hz)."""
        return cls(h_stiffness=0.1, h_log_d2=0.25, radius=0.2, noise=1e-3, verify=True)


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

    Parameters
    ----------
    start : Point
        The first reference.
    settings : ThesisSettings
    history : list
        The law appends each iteration's record (a dict) to it.
    iterations : int, optional
        At most this many iterations.
    bound : callable, optional
        ``bound(x, new) -> Point``: the step from `x` to `new`, shortened.

    Yields
    ------
    list of Point
        The sets to measure: the reference and the two perturbed sets.

    Receives
    --------
    list of Measurement
        Their measurements, in the same order.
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


def _active_constraint(margins, point: Point) -> str:
    """The constraint `point` violates most (its margin the lowest), or "safety" without
    margins."""
    if margins is None:
        return "safety"
    m = margins(point)
    return min(m, key=lambda k: m[k])


def _edge_step(z, step_w, gw, Hw, scale, radius, settings, safe, margins, to_point, active):
    """The best safe step along the edge of the safe set, in trust-region coordinates.

    Two candidates: the step cut back (halved) until it is safe, and the step
    projected onto the active constraint's edge (its normal by finite
    differences of its margin; the model's maximum along the edge, within the
    radius, then cut back until safe). Returns the one the quadratic model
    prefers, and its length.
    """
    def cut(s):
        n = float(np.linalg.norm(s))
        while n > settings.radius_min and not safe(to_point(z + s * scale)):
            s, n = s / 2, n / 2
        return (s, n) if safe(to_point(z + s * scale)) else (np.zeros(2), 0.0)

    def gain(s):
        return float(gw @ s + 0.5 * s @ Hw @ s)

    best = cut(step_w.copy())
    if margins is None or active not in margins(to_point(z)):
        return best
    h = 1e-4
    m0 = margins(to_point(z))[active]
    normal = np.array([(margins(to_point(z + h * e * scale))[active] - m0) / h
                       for e in np.eye(2)])
    nn = float(np.linalg.norm(normal))
    if not (math.isfinite(nn) and nn > 0):
        return best
    normal /= nn  # into the safe set
    tangent = np.array([-normal[1], normal[0]])
    slope = float(gw @ tangent)
    if slope < 0:
        tangent, slope = -tangent, -slope
    curv = float(tangent @ Hw @ tangent)
    length = radius if curv >= 0 else min(radius, slope / -curv)
    along = cut(tangent * length)
    return along if gain(along[0]) > gain(best[0]) else best


def newton_law(start: Point, settings: NewtonSettings, history: list, *, freq: float, I2: float,
               k_rod: float, gain: float, iterations: int = 20,
               safe: Callable[[Point], bool] = lambda p: True,
               margins: Callable[[Point], dict] | None = None) -> Law:
    """A sound maximizer: Newton on a local quadratic model, in a trust region.

    Each iteration measures J around the centre: two points along each scaled
    coordinate (centred, or one-sided where the safety check refuses a side)
    and one diagonal point (5 experiments; the centre is known from the step
    before), fits the quadratic model through them (gradient and full
    Hessian), and steps to its maximum when the model is concave, else along
    the gradient, never beyond the trust radius and never onto a set `safe`
    refuses (the step is shortened first, at no cost). A step is taken only if
    the measured J rose; the radius grows after good steps and shrinks after
    bad ones, and after a bad step the model is reused.

    Where the safety check cuts the step (the model's maximum lies outside the
    safe set), the step is projected onto the edge: the component of the step
    across the active constraint's edge (its normal from `margins`, by finite
    differences, at no experiment's cost) is removed, and the model's best step
    along the edge is taken. When the gain the model predicts along the edge is
    below the convergence floor while the unconstrained step's is not, the
    gradient points out of the safe set: the stop is ``"boundary"``, and the
    iteration's record names the active constraint.

    Convergence is decided on the unconstrained step, before any cut. Returns
    the stop reason and the centre it ended on.

    Parameters
    ----------
    start : Point
        The first centre.
    settings : NewtonSettings
    history : list
        The law appends each iteration's record (a dict) to it.
    freq : float
        Disturbance frequency [Hz], for the scaled coordinates.
    I2 : float
        The TMD's inertia [kg m^2].
    k_rod : float
        Rod stiffness [N m/rad].
    gain : float
        Torque per DAC volt, ampl Ke [N m/V].
    iterations : int, optional
        At most this many iterations.
    safe : callable, optional
        ``safe(point) -> bool``: whether a set may be measured (default: every set).
    margins : callable, optional
        ``margins(point) -> dict``: each constraint's margin (>= 0 admitted), to
        find the active constraint and its edge; default none (the constraint is
        named "safety" and the step is only cut back).

    Yields
    ------
    list of Point
        The sets to measure: the start, then each iteration's stencil and trial step.

    Receives
    --------
    list of Measurement
        Their measurements, in the same order.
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
        predicted = float(gw @ step_w + 0.5 * step_w @ Hw @ step_w)
        rec.update(step=(step_w * scale).tolist(), predicted=predicted, concave=concave)
        floor = max(settings.rel_improvement, 3 * settings.noise) * abs(J0)
        if concave and (norm < settings.tol or predicted <= floor):
            rec["experiments"] = spent
            history.append(rec)
            return "converged", centre.point
        if not safe(to_point(z + step_w * scale)):
            active = _active_constraint(margins, to_point(z + step_w * scale))
            step_w, norm = _edge_step(z, step_w, gw, Hw, scale, radius, settings, safe, margins,
                                      to_point, active)
            predicted = float(gw @ step_w + 0.5 * step_w @ Hw @ step_w)
            rec.update(step=(step_w * scale).tolist(), predicted=predicted,
                       active_constraint=active)
            if norm < settings.tol or predicted <= floor:
                rec["experiments"] = spent
                history.append(rec)
                return "boundary", centre.point  # the gradient points out of the safe set
        z_new = z + step_w * scale
        (trial,) = yield [to_point(z_new)]
        spent += 1
        rec["experiments"] = spent
        spent = 0
        accepted, radius = _judged(trial, J0, predicted, radius, norm, settings, rec, history)
        if accepted:
            z, centre, model = z_new, trial, None
            rejected = 0
        else:
            rejected += 1
            if concave and predicted <= 2 * floor:  # what is left to gain is noise
                return ("boundary" if "active_constraint" in rec else "converged"), centre.point
            if radius < settings.radius_min or rejected >= 6:
                return "no-progress", centre.point
    return "iterations", centre.point


def _judged(trial, J0, predicted, radius, norm, settings, rec, history):
    """A trial step of length `norm` judged: taken if it raised J above `J0` (the record
    says so and is kept), and the trust radius after it: doubled after a good full
    step, halved after a poor one, and after a step that lowered J half the shorter of
    the radius and the step. Returns (taken, radius)."""
    actual = trial.J - J0 if math.isfinite(trial.J) else -math.inf
    rho = actual / predicted if predicted > 0 else -1.0
    rec["accepted"] = bool(actual > 0)
    history.append(rec)
    if not actual > 0:
        return False, min(radius, norm) / 2
    if rho > 0.75 and norm >= 0.99 * radius:
        return True, min(2 * radius, settings.radius_max)
    if rho < 0.25:
        return True, max(radius / 2, settings.radius_min)
    return True, radius


def _weak_directions(D: np.ndarray, h: float) -> list[np.ndarray]:
    """Unit directions (trust coordinates) in which the displacements `D` (rows) of the
    points around a centre span less than `h`: where the rig's gradient is not known."""
    if D.shape[0] == 0:
        return [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
    _, s, vt = np.linalg.svd(D, full_matrices=True)
    s = np.concatenate([s, np.zeros(2 - s.size)])
    return [vt[k] for k in range(2) if s[k] < 0.5 * h]


def prior_law(start: Point, settings: NewtonSettings, history: list, *, freq: float,
              I2: float, k_rod: float, gain: float, model: Callable[[list], np.ndarray],
              candidates: np.ndarray, iterations: int = 20,
              safe_many: Callable[[list], np.ndarray] = lambda pts: np.ones(len(pts), bool),
              margins: Callable[[Point], dict] | None = None, grid: int = 11) -> Law:
    """A tuner that takes the identified model as its prior and measures only what the
    model does not know: the rig's offset and gradient from the model.

    The surrogate of the rig's criterion is the model's plus a correction in the
    scaled gains z (stiffness share, log10 D2)::

        S(z) = J_model(z) + r0 + b . (z - z_c) + (z - z_c)' C (z - z_c) / 2

    its offset r0 and gradient correction b are fitted (weighted least squares,
    :func:`_correction`) to the rig's measurements near the centre z_c; its
    curvature is the model's, corrected (C) only as far as points beyond those an
    offset and a gradient need ask for it (a ridge toward C = 0: with the first
    three points C is 0; a rejected step is such a point). Each step goes to the surrogate's best safe set within the trust radius (a
    grid search on the model, at no experiment's cost); a step is taken if the measured
    J rose. The first experiment is the model's best safe set over `candidates` (the
    start only names where the tuning began: it is not measured, so a start far off, at
    4x the tuned stiffness, costs nothing). Where the points measured near the centre
    do not span both coordinates by a perturbation (`settings.h_*`), one is added
    along the missing direction: two at the first centre, then mostly none (each step
    adds a point), so after the first a step costs one experiment.

    `model(points)` returns the model's criterion at the points; `safe_many(points)`
    which are safe. Stops: "converged" when the surrogate's best gain is below the
    floor (``max(rel_improvement, 3 noise) |J|``), "boundary" when that best lies on
    the safe set's edge while the unconstrained one would gain more (the record names
    the active constraint), "no-progress", "refused", "nan", "iterations".
    """
    to_z, to_point = _scales(freq, I2, k_rod, gain)
    h = float(settings.h_stiffness)
    scale = np.array([1.0, settings.h_log_d2 / settings.h_stiffness])  # z = w * scale

    # the model's best safe set over the candidates, refined on finer grids around it
    C = np.asarray(candidates, dtype=float)
    pts = [to_point(z) for z in C]
    Jm = np.where(safe_many(pts), model(pts), -np.inf)
    if not np.isfinite(Jm).any():
        history.append({"iteration": 0, "Kp2": start.Kp2, "D2": start.D2, "J": math.nan,
                        "experiments": 0, "refused": "no candidate of the model is safe"})
        return "refused", start
    wc = C[int(np.argmax(Jm))] / scale
    for span in (0.05, 0.01, 0.002):
        u = np.linspace(-span, span, grid)
        W = wc + np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
        pts = [to_point(w * scale) for w in W]
        v = np.where(safe_many(pts), model(pts), -np.inf)
        if np.isfinite(v).any():
            wc = W[int(np.argmax(v))]
    first = to_point(wc * scale)
    (centre,) = yield [first]
    W_meas = [wc]
    J_meas = [centre.J]
    M_meas = [float(model([first])[0])]
    if not math.isfinite(centre.J):
        history.append({"iteration": 0, "Kp2": first.Kp2, "D2": first.D2, "J": centre.J,
                        "experiments": 1, "prior": True})
        return ("refused" if centre.refused else "nan"), first
    radius = settings.radius
    rejected = 0
    spent = 1

    def book(pairs, got) -> bool:
        """Keep the measured points (w, point) with their measurements; all finite?"""
        for (w, p), m in zip(pairs, got):
            W_meas.append(w)
            J_meas.append(m.J)
            M_meas.append(float(model([p])[0]))
        return all(math.isfinite(m.J) for m in got)

    for i in range(iterations):
        rec = {"iteration": i, "Kp2": centre.point.Kp2, "D2": centre.point.D2, "J": centre.J,
               "rms_theta1": centre.rms_theta1, "radius": radius}
        J0 = centre.J
        # the rig's points near the centre; perturbations where they do not span a direction
        reach = max(2 * radius, 2.5 * h)
        near = [k for k, w in enumerate(W_meas) if np.linalg.norm(w - wc) <= reach]
        D = np.array([W_meas[k] - wc for k in near if np.linalg.norm(W_meas[k] - wc) > 0])
        weak = _weak_directions(D.reshape(-1, 2), h)
        probes = []
        for e in weak:
            up, down = model([to_point((wc + c * h * e) * scale) for c in (1.0, -1.0)])
            for c in ((1.0, -1.0, 0.5, -0.5) if up >= down else (-1.0, 1.0, -0.5, 0.5)):
                p = to_point((wc + c * h * e) * scale)
                if safe_many([p])[0]:
                    probes.append((wc + c * h * e, p))
                    break
            else:
                rec["experiments"] = spent
                history.append(rec)
                return "refused", centre.point
        if probes:  # each on the side where the model is higher
            got = yield [p for _, p in probes]
            spent += len(probes)
            if not book(probes, got):
                rec["experiments"] = spent
                history.append(rec)
                return "nan", centre.point
            near += list(range(len(W_meas) - len(probes), len(W_meas)))
            k = int(np.argmax([m.J for m in got]))
            if got[k].J > J0:  # a probe did better than the centre: it is the centre now
                wc, centre, J0 = probes[k][0], got[k], got[k].J
                rec["probe_taken"] = True
        r0, b, Cq = _correction(np.array([W_meas[k] for k in near]) - wc,
                                np.array([J_meas[k] - M_meas[k] for k in near]), h, abs(J0))
        rec.update(correction=[r0, *(b / scale).tolist()],
                   curvature_correction=(Cq / np.outer(scale, scale)).tolist())
        S0 = M_meas[_index_of(W_meas, wc)] + r0

        def surrogate(W):
            d = W - wc
            return r0 + d @ b + 0.5 * np.einsum("ni,ij,nj->n", d, Cq, d)
        # the surrogate's best within the trust radius: a grid, then a finer one
        best_w, best_S, free_w, free_S = wc, S0, wc, S0
        for span in (radius, radius / (grid - 1) * 2):
            u = np.linspace(-span, span, grid)
            W = best_w + np.stack(np.meshgrid(u, u, indexing="ij"), -1).reshape(-1, 2)
            W = W[np.linalg.norm(W - wc, axis=1) <= radius * (1 + 1e-9)]
            pts = [to_point(w * scale) for w in W]
            S = model(pts) + surrogate(W)
            ok = safe_many(pts)
            if np.isfinite(np.where(ok, S, -np.inf)).any():
                k = int(np.argmax(np.where(ok, S, -np.inf)))
                if S[k] > best_S:
                    best_w, best_S = W[k], float(S[k])
            k = int(np.nanargmax(S))
            if S[k] > free_S:
                free_w, free_S = W[k], float(S[k])
        step = best_w - wc
        norm = float(np.linalg.norm(step))
        predicted = best_S - S0
        rec.update(step=(step * scale).tolist(), predicted=predicted)
        floor = max(settings.rel_improvement, 3 * settings.noise) * abs(J0)
        # on the edge: the unconstrained best lies beyond it and gains more than the
        # safe one by a share of the floor (the gradient points out of the safe set)
        edge = free_S - best_S > 0.1 * floor and not np.allclose(free_w, best_w)
        if edge:
            rec["active_constraint"] = _active_constraint(margins, to_point(free_w * scale))
        if predicted <= floor or norm < settings.tol:
            extra = [] if edge or not settings.verify else [
                (w, to_point(w * scale)) for w in _verification(W_meas, wc, reach, h)]
            extra = [(w, p) for w, p in extra if safe_many([p])[0]]
            if extra:  # the rig's curvature is not known here yet: measure it first
                got = yield [p for _, p in extra]
                spent += len(extra)
                rec.update(verification=len(extra), experiments=spent)
                history.append(rec)
                if not book(extra, got):
                    return "nan", centre.point
                spent = 0
                k = int(np.argmax([m.J for m in got]))
                if got[k].J > J0:
                    wc, centre = extra[k][0], got[k]
                continue
            rec["experiments"] = spent
            history.append(rec)
            return ("boundary" if edge else "converged"), centre.point
        new = to_point(best_w * scale)
        (trial,) = yield [new]
        spent += 1
        rec["experiments"] = spent
        spent = 0
        book([(best_w, new)], [trial])
        accepted, radius = _judged(trial, J0, predicted, radius, norm, settings, rec, history)
        if accepted:
            wc, centre = best_w, trial
            rejected = 0
        else:
            rejected += 1  # the trial is a point of the next fit: it corrects the curvature
            if radius < settings.radius_min or rejected >= 6:
                return "no-progress", centre.point
    return "iterations", centre.point


def _correction(D: np.ndarray, R: np.ndarray, h: float, J: float, ridge: float = 1e-3):
    """The rig's correction to the model near a centre, from the residuals `R` (rig
    minus model) at displacements `D` (trust coordinates): an offset and a gradient,
    fitted by weighted least squares (a point's weight falls with its distance beyond
    `h`), and a curvature correction that only the points beyond what the offset and
    gradient explain determine (ridge-regularized toward 0: with three points it is 0,
    the curvature the model's). Returns (r0, b, C)."""
    f = D / h
    wt = 1.0 / (1.0 + np.sum(f * f, axis=1))
    A = np.column_stack([np.ones(len(R)), f, 0.5 * f[:, 0] ** 2, 0.5 * f[:, 1] ** 2,
                         f[:, 0] * f[:, 1]])
    y = R / max(J, 1e-300)
    pen = np.zeros((3, 6))
    pen[:, 3:] = math.sqrt(ridge) * np.eye(3)
    coef = np.linalg.lstsq(np.vstack([A * wt[:, None], pen]),
                           np.concatenate([y * wt, np.zeros(3)]), rcond=None)[0] * J
    C = np.array([[coef[3], coef[5]], [coef[5], coef[4]]]) / (h * h)
    return float(coef[0]), coef[1:3] / h, C


def _design(F: np.ndarray) -> np.ndarray:
    """The quadratic's columns at scaled displacements F (rows): 1, f, f0^2/2, f1^2/2,
    f0 f1 (as :func:`_correction` fits them)."""
    return np.column_stack([np.ones(len(F)), F, 0.5 * F[:, 0] ** 2, 0.5 * F[:, 1] ** 2,
                            F[:, 0] * F[:, 1]])


def _verification(W_meas: list, wc: np.ndarray, reach: float, h: float) -> list[np.ndarray]:
    """The points to add around the centre `wc` so that the measured points within
    `reach` of it determine a full quadratic (offset, gradient and the rig's own
    curvature, six coefficients) with each coordinate probed on both sides: from
    ``wc +- h e1``, ``wc +- h e2`` and the diagonals, in turn, each that raises the
    design's rank or probes a side not yet probed, none within h/4 of a point measured.
    Empty where the points measured already do."""
    pts = [np.asarray(w) for w in W_meas if np.linalg.norm(np.asarray(w) - wc) <= reach]

    def scaled(ps):
        return np.array([(p - wc) / h for p in ps]).reshape(-1, 2)

    def rank(F):
        return int(np.linalg.matrix_rank(_design(F), tol=1e-6)) if len(F) else 0

    def both_sides(F, k):
        return bool((F[:, k] > 0.5).any() and (F[:, k] < -0.5).any())

    d = 1.0 / math.sqrt(2.0)
    out = []
    for u in ((1, 0), (-1, 0), (0, 1), (0, -1), (d, d), (-d, -d), (d, -d), (-d, d)):
        F = scaled(pts)
        if rank(F) >= 6 and both_sides(F, 0) and both_sides(F, 1):
            break
        u = np.asarray(u, dtype=float)
        w = wc + h * u
        if any(np.linalg.norm(w - p) < 0.25 * h for p in pts):
            continue
        k = int(np.argmax(np.abs(u)))
        new_side = not (len(F) and (F[:, k] * np.sign(u[k]) > 0.5).any())
        if rank(np.vstack([F, u[None, :]])) > rank(F) or new_side:
            out.append(w)
            pts.append(w)
    return out


def _index_of(W: list, w) -> int:
    return next(k for k, v in enumerate(W) if np.array_equal(v, w))
