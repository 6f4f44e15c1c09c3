"""Forensics of chapter 3 and appendices A, B: the scenarios of data/scenarios, each computed.

A scenario is a named set of departures from the thesis as printed (parameter
overrides, criterion, protocol, grid) with the ledger rows it is evaluated on.
This stage computes every such row under its scenario and writes it as
``forensics.<scenario>.<row id>``; the ledger (`pipeline/ledger.py`) compares
them with the published values and records, for each row, the scenario that
reproduces it best and the ones it contradicts. The thesis as printed stays the
main reproduction; the scenarios stand beside it.

A scenario's free parameter (``[fit]``) is fitted by least squares over the
rows it names, with a one-sigma interval (none with one row, solved exactly);
the scenario's rows are then computed at the fitted value. Each value read off
a grid comes with its grid step (``<scenario>.step.<row id>``), for the
ledger's engineering tier; which rows are fitted and which held out is the
scenario file's (pipeline/scenarios.py).

Beyond the scenarios: whether one payload damping serves both the optima and
the rms values without a TMD (``one_setting.*``); the printed update law's
trajectory from the starts the thesis could have used at 5, 30 and 70 Hz
against its tuned gains (``trajectory.*``, Fig. forensics-trajectory); and the
numbers the claims of data/claims.toml test that no stage writes as such
(``claims.*``).

Also computed here, as evidence for or against the hypotheses: from the
published numbers alone, the 1-D sweeps' J against the 2-D grid's maximum at
5 Hz (the sweep reports more than the grid's best); and the 70 Hz optimum as
the steady state's maximum power transfer (the TMD's dynamic stiffness there
should be minus the conjugate of the payload's, which gives the payload's
reactance and damping from the published optimum alone). The scenarios that
rule hypotheses out add their own evidence (the normalized fraction's least
maximum over run lengths, a loose solver's J over the exact one, the sign of
the integral of T theta1).
"""

from __future__ import annotations

import re
import textwrap

import matplotlib.pyplot as plt
import numpy as np
from scipy.integrate import solve_ivp

import tmd
from tmd import models, study, tuning
from tmd.simulate import Protocol, harmonic_moments, is_stable, tmd_matrices

from . import scenarios as scenario_files
from .ch3_setup import (AMPLITUDE, FREQS, chosen_protocol, published, simulation_params,
                        stage_numbers)
from .energy_passive import CORNER_5HZ, D_POINTS, D_RANGE, GRID_N, K_RANGE
from .ledger import engineering_tolerance, load_ledger, stage_number
from .plots import MIN_FONT_PT, PAGE_WIDTH_IN
from .scenarios import ScenarioError
from .stage import PARAMS_DIR, Context, run_stage

ACTIVE_FREQS = (30.0, 70.0)
POWER_ACTIVE_FREQS = (5.0, 30.0, 70.0)  # the active grids of unnormalized-power (3.4, B, 4.3)


def load_scenarios(folder=None) -> list[dict]:
    """The scenarios (pipeline/scenarios.py), each with a criterion this stage knows."""
    out = scenario_files.load_scenarios(folder)
    for s in out:
        if s["criterion"] not in CRITERIA:
            raise ScenarioError(f"{s['path']}: unknown criterion {s['criterion']!r}; "
                                f"one of {', '.join(CRITERIA)}")
        if s["criterion"] == "mean_power_d2" and "grid" not in s:
            raise ScenarioError(f"{s['path']}: criterion mean_power_d2 needs a [grid]")
    return out


def with_overrides(p: tmd.RigParams, overrides: dict) -> tmd.RigParams:
    """`p` with ``{"group.key": value}`` replaced."""
    for dotted, value in overrides.items():
        group, _, key = dotted.partition(".")
        p = p.replace(group, **{key: value})
    return p


def _tag(f: float) -> str:
    return f"{f:g}hz"


def _refined_argmax(x, y, Z, log_x=True):
    """The maximum of Z over the grid x (rows) by y (columns), refined between grid
    points by a parabola through the best point and its neighbours (in log x unless
    `log_x` is false, and log y), so that it moves continuously with the model's
    parameters."""
    i, j = np.unravel_index(np.nanargmax(Z), Z.shape)

    def refine(v, row, k, log):
        if 0 < k < len(v) - 1 and np.all(np.isfinite(row[k - 1:k + 2])):
            a, b, c = row[k - 1:k + 2]
            den = a - 2 * b + c
            if den < 0:
                u = np.log(v[k - 1:k + 2]) if log else v[k - 1:k + 2]
                u0 = u[1] + 0.5 * (a - c) / den * (u[2] - u[1])
                return float(np.exp(u0) if log else u0)
        return float(v[k])

    return refine(x, Z[:, j], i, log_x), refine(y, Z[i, :], j, True), (i, j)


def log_step(axis) -> float:
    """One step of a log-spaced axis, relative to the value."""
    return float(axis[1] / axis[0] - 1)


def lin_step(axis, value) -> float:
    """One step of an evenly spaced axis, relative to `value`."""
    return float(abs(axis[1] - axis[0]) / abs(value))


# ---- criteria: what a scenario computes -------------------------------------------------
# A criterion returns the values by name and, for a value read off a grid, one grid step
# relative to it as ``step.<name>`` (the ledger's engineering tier uses it).

def _passive_axes(s, f, for_fit=False):
    g = s["grid"]
    lo, hi, n = g["d2_70hz"] if f == 70.0 else g["d2"]
    if for_fit:  # the fit: fewer stiffnesses, the optimum refined between grid points
        return np.geomspace(*K_RANGE[f], 41), np.logspace(lo, hi, int(n))
    return np.geomspace(*K_RANGE[f], int(g["k_points"])), np.logspace(lo, hi, int(n))


def _active_axes(p, f, for_fit=False):
    w = 2 * np.pi * f
    k0 = p.tmd.I2 * w * w
    kp = np.linspace(*models.kp_for_stiffness(np.array([k0 / 1.3, 1.3 * k0]), p.tmd.k_rod,
                                              p.gain), 87 if for_fit else 261)
    return kp, np.logspace(-6, -2, 41 if for_fit else 81)


def _mean_power_d2(p, s, for_fit=False):
    """The plain mean power in d2 [W] as the criterion: its grid and sweep optima, the
    normalized fraction and the payload's rms there, and the unnormalized rms and mean
    forms of the controller's power over (Kp2, D2)."""
    proto = _protocol(s)
    out = {}
    for f in FREQS:
        tag = _tag(f)
        k, d = _passive_axes(s, f, for_fit)
        st = study.passive_study(p, f, proto, k, d)
        power = st.maps["J"] * st.maps["p_in"]
        k_opt, d_opt, idx = _refined_argmax(k, d, power)
        if for_fit:
            out[f"grid_k_opt_{tag}"], out[f"grid_d_opt_{tag}"] = k_opt, d_opt
            continue
        out[f"grid_k_opt_{tag}"], out[f"grid_d_opt_{tag}"] = float(k[idx[0]]), float(d[idx[1]])
        out[f"step.grid_k_opt_{tag}"], out[f"step.grid_d_opt_{tag}"] = log_step(k), log_step(d)
        out[f"rms_none_{tag}"] = st.rms_none
        out[f"J_at_opt_{tag}"] = float(st.maps["J"][idx])
        low = st.min_rms()
        out[f"rms_min_{tag}"] = low["rms_theta1"]
        out[f"reduction_{tag}"] = 100 * (1 - low["rms_theta1"] / st.rms_none)
        # 1-D sweeps through the grid optimum, as in 3.2
        d_fine = np.geomspace(d[0], d[-1], 801)
        ev = study.evaluate(p, f, proto, k_rod=k[idx[0]], d2=d_fine)
        j = np.nanargmax(ev["J"] * ev["p_in"])
        out[f"sweep_d_opt_{tag}"] = float(d_fine[j])
        out[f"step.sweep_d_opt_{tag}"] = log_step(d_fine)
        out[f"sweep_d_J_{tag}"] = float(ev["J"][j])
        if f == 30.0:  # the local maxima over K_rod (3.2 reports two more, below the optimum)
            k_sweep = np.geomspace(*K_RANGE[f], 801)
            ev = study.evaluate(p, f, proto, k_rod=k_sweep, d2=d[idx[1]])
            P = ev["J"] * ev["p_in"]
            peaks = k_sweep[1:-1][(P[1:-1] > P[:-2]) & (P[1:-1] >= P[2:])]
            out["k_sweep_maxima_first_30hz"] = float(peaks[0])
            out["step.k_sweep_maxima_first_30hz"] = log_step(k_sweep)
            out["step.k_sweep_maxima_second_30hz"] = log_step(k_sweep)
            out["k_sweep_maxima_second_30hz"] = float(peaks[min(1, peaks.size - 1)])
            out["evidence.unnormalized_k_sweep_maxima_30hz"] = peaks.tolist()
        if f == 5.0:
            corner = study.evaluate(p, f, proto, k_rod=CORNER_5HZ[0], d2=CORNER_5HZ[1])["J"]
            out["J_corner_5hz"] = float(corner)
            out["J_factor_5hz"] = float(st.maps["J"][idx] / corner)
    for f in POWER_ACTIVE_FREQS:
        if for_fit and f != 30.0:
            continue
        tag = _tag(f)
        kp, D2 = _active_axes(p, f, for_fit)
        st = study.active_study(p, f, proto, kp, D2, d2=0.0)
        rms_power = st.maps["J_ctrl_rms"] * st.maps["p_in"]
        kp_opt, _, i = _refined_argmax(kp, D2, rms_power, log_x=False)
        if for_fit:
            out[f"active_kp_opt_{tag}"] = kp_opt
            continue
        out[f"active_kp_opt_{tag}"] = float(kp[i[0]])
        out[f"step.active_kp_opt_{tag}"] = lin_step(kp, kp[i[0]])
        mean_power = st.maps["J_ctrl_mean"] * st.maps["p_in"]
        i = np.unravel_index(np.nanargmax(mean_power), mean_power.shape)
        out[f"active_kp_mean_{tag}"] = float(kp[i[0]])
        out[f"step.active_kp_mean_{tag}"] = lin_step(kp, kp[i[0]])
        out[f"active_D2_mean_{tag}"] = float(D2[i[1]])
        out[f"step.active_D2_mean_{tag}"] = log_step(D2)
        low = st.min_rms()
        out[f"active_rms_min_{tag}"] = low["rms_theta1"]
        out[f"active_reduction_{tag}"] = 100 * (1 - low["rms_theta1"] / st.rms_none)
    return out


def _rms_payload_alone(p, s, for_fit=False):
    """rms theta1 in the steady state, T = sin(2 pi f t) N m: the payload alone, and the
    least it can be with a TMD. In the steady state that least is zero: the undamped
    absorber tuned to I2 w^2 (passive K_rod, or the active k_eff with d2 = D2 = 0) holds
    the payload still, so the model has no finite least rms to compare."""
    proto = _protocol(s)
    out = {}
    for f in FREQS:
        tag = _tag(f)
        none = study.rms_without_tmd(p, f, proto)
        k0 = p.tmd.I2 * (2 * np.pi * f) ** 2
        least = float(study.evaluate(p, f, proto, k_rod=k0, d2=0.0)["rms_theta1"])
        out[f"rms_none_{tag}"] = none
        out[f"rms_min_{tag}"] = least
        out[f"reduction_{tag}"] = 100 * (1 - least / none)
        if f in ACTIVE_FREQS:
            kp = models.kp_for_stiffness(k0, p.tmd.k_rod, p.gain)
            act = study.evaluate(p, f, proto, k_rod=p.tmd.k_rod, d2=0.0, k_act=kp * p.gain,
                                 d_act=0.0)["rms_theta1"]
            out[f"active_rms_min_{tag}"] = float(act)
            out[f"active_reduction_{tag}"] = 100 * (1 - float(act) / none)
    return out


def _antiresonance(p, s, for_fit=False):
    """The anti-resonance sqrt(k / I2) / 2 pi of the rod and of the two printed tuned
    effective stiffnesses, and the tuned absorber's stiffness I2 w^2 at each frequency."""
    k30, k70 = published("ch3.active_k_eff_30hz", "B.active_k_eff_70hz")
    out = {name: float(models.antiresonance_hz(k, p.tmd.I2))
           for name, k in (("tmd_eigenfrequency", p.tmd.k_rod), ("fa_30hz", k30),
                           ("fa_70hz", k70))}
    for f in FREQS:  # the tuned absorber's stiffness I2 w^2
        out[f"tuned_stiffness_{_tag(f)}"] = float(p.tmd.I2 * (2 * np.pi * f) ** 2)
    return out


def _protocol(s) -> Protocol:
    """The scenario's protocol; "as-main" is the one the main reproduction chose."""
    return chosen_protocol() if s["protocol"] == "as-main" else Protocol.parse(s["protocol"])


def _main_optima() -> dict:
    """The main reproduction's grid optimum (K_rod, d2) at each frequency."""
    main = stage_numbers("energy_passive")
    return {f: (main[f"grid_k_opt_{_tag(f)}"], main[f"grid_d_opt_{_tag(f)}"]) for f in FREQS}


def _normalized_from_rest(p, s, for_fit=False):
    """The normalized fraction E_d2 / E_in from rest with the stated payload damping: its
    grid maximum for each run length of ``run_lengths``, and the least of them (a printed
    J_max of this kind cannot lie below it)."""
    out = {}
    for f in FREQS:
        jmax = [study.passive_study(p, f, Protocol.parse(f"rest-{T:g}s"),
                                    np.geomspace(*K_RANGE[f], 61),
                                    np.logspace(-7, -3, 61)).optimum()["J"]
                for T in s["run_lengths"]]
        out[f"J_max_least_{_tag(f)}"] = float(min(jmax))
        out[f"evidence.normalized_J_max_min_{_tag(f)}"] = float(min(jmax))
    return out


def _loose_solver(p, s, for_fit=False):
    """J at the main reproduction's grid optima, from rest, integrated by an adaptive
    Runge-Kutta 4(5) with ``rtol`` and MaxStep = run / 50 (Simulink ode45's defaults),
    and its ratio to the exact J."""
    proto = _protocol(s)
    out = {}
    for f, (k, d) in _main_optima().items():
        J = _ode45_J(p, f, k, d, proto.duration, rtol=float(s.get("rtol", 1e-3)))
        exact = float(study.evaluate(p, f, proto, k_rod=k, d2=d)["J"])
        out[f"J_{_tag(f)}"] = J
        out[f"evidence.ode45_J_ratio_{_tag(f)}"] = J / exact
    return out


def _theta1_normalized(p, s, for_fit=False):
    """E_d2 over the integral of T theta1 (the literal normalization; a rate in 1/s, not
    a fraction) at the main reproduction's grid optima, and over a grid: the share of
    points where that denominator is negative, and its sign at the median."""
    proto = _protocol(s)
    t = p.tmd
    out = {}
    for f, (k, d) in _main_optima().items():
        tag = _tag(f)
        K, D = np.meshgrid(np.geomspace(*K_RANGE[f], 41), np.logspace(-7, -3, 41),
                           indexing="ij")
        for name, kk, dd in (("opt", k, d), ("grid", K, D)):
            A, B = tmd_matrices(t.I1, t.I2, t.k1, t.d1, kk, dd)
            m = harmonic_moments(A, B, 2 * np.pi * f, proto).second
            # m[..., i, j]: the window mean of z_i z_j, z = [th1, th2, w1, w2, T]
            T_theta1 = m[..., 0, 4]
            if name == "opt":
                e2 = m[..., 2, 2] - 2 * m[..., 2, 3] + m[..., 3, 3]
                out[f"J_{tag}"] = float(dd * e2 / T_theta1)
            else:
                out[f"evidence.T_theta1_negative_share_{tag}"] = float(np.mean(T_theta1 < 0))
                out[f"evidence.T_theta1_sign_{tag}"] = float(np.sign(np.median(T_theta1)))
    return out


TRAJECTORY_ITERATIONS = 15  # as chapter 4's tuning stage runs the printed law
TRAJECTORY_AT = 10  # "after roughly 10 iterations" (4.3)
TRAJECTORY_WINDOW = (8, 12)  # "roughly": the iterations that count
TRAJECTORY_TOL = {"Kp2": 0.01, "D2": 0.1}  # Kp2 within 1 %; D2 within 10 %
#: The trajectory's starts in words, for its figure, verdicts and table.
TRAJECTORY_START_WORDS = {"printed-optimum": "the thesis's chapter-3 optimum",
                          "main-optimum": "this reproduction's chapter-3 optimum",
                          "unnormalized-power": "the optimum of the unnormalized power",
                          "absorber-default": "the tuner's default start (absorber)"}
_TUNED = {5.0: ("ch4.kp_5hz", "ch4.d2_5hz"), 30.0: ("ch4.kp_30hz", "ch4.d2_30hz"),
          70.0: ("ch4.kp_70hz", "ch4.d2_70hz")}


class _ContinuousSafety:
    """What the thesis's continuous-time simulation (4.2) asks of a gain set, and no more:
    finite gains, D2 >= 0, a positive effective stiffness and a stable continuous loop
    (no E-box delay, no amplifier limit). It answers the tuner as `tmd.tuning.Safety`
    does: ``check(point)`` is '' or why not."""

    def __init__(self, params, freq):
        self.params, self.freq = params, float(freq)
        self.k_rod, self.I2, self.d2 = params.tmd.k_rod, params.tmd.I2, 0.0

    def check(self, point) -> str:
        Kp2, D2 = point.Kp2, point.D2
        if not (np.isfinite(Kp2) and np.isfinite(D2)) or D2 < 0:
            return f"not a gain set: Kp2 = {Kp2!r}, D2 = {D2!r}"
        g, t, pl = self.params.gain, self.params.tmd, self.params.payload
        if self.k_rod + Kp2 * g <= 0:
            return f"negative effective stiffness at Kp2 = {Kp2:.4g}"
        A, _ = tmd_matrices(t.I1, self.I2, pl.K1 * g, pl.D1 * g, self.k_rod, self.d2,
                            Kp2 * g, D2 * g)
        return "" if is_stable(A) else f"unstable at Kp2 = {Kp2:.4g}, D2 = {D2:.4g}"

    def violated(self, point) -> str:
        """The constraint `point` breaks ('' if none), as the tuner reports a refusal."""
        return self.check(point)


def _printed_law(p, f, start):
    """The printed law from `start` on chapter 4's experiments at `f`: Kp2 and D2 per
    iteration, and why it stopped ("unsafe start: ..." if the start is not a stable set)."""
    safety = _ContinuousSafety(p, f)
    why = safety.check(start)
    if why:
        return np.array([]), np.array([]), f"unsafe start: {why}"
    ex = tuning.ModelExperiment(p, f, chosen_protocol(), "mean", d2=0.0)
    r = tuning.tune(ex, safety, method="thesis", start=start, iterations=TRAJECTORY_ITERATIONS)
    return (np.array([it["Kp2"] for it in r.iterations]),
            np.array([it["D2"] for it in r.iterations]), r.stop_reason)


def _absorber_default(p, f):
    return tuning.default_start(p, f, safety=_ContinuousSafety(p, f))


def _printed_law_iterate(p, s, for_fit=False):
    """The printed law's iterate after ``iteration`` iterations from the absorber default
    start, at each frequency: its Kp2 and D2 (NaN where it stopped before)."""
    n = int(s.get("iteration", TRAJECTORY_AT))
    out = {}
    for f in FREQS:
        kp, d2, _ = _printed_law(p, f, _absorber_default(p, f))
        out[f"kp_at_{_tag(f)}"] = float(kp[n]) if len(kp) > n else float("nan")
        out[f"d2_at_{_tag(f)}"] = float(d2[n]) if len(d2) > n else float("nan")
    return out


CRITERIA = {"mean_power_d2": _mean_power_d2, "rms_payload_alone": _rms_payload_alone,
            "printed_law_iterate": _printed_law_iterate,
            "antiresonance": _antiresonance, "normalized_from_rest": _normalized_from_rest,
            "loose_solver": _loose_solver, "theta1_normalized": _theta1_normalized}


def scenario_values(s: dict, params: tmd.RigParams | None = None, for_fit: bool = False) -> dict:
    """What scenario `s` computes, by name, on `params` (the rig's) with its overrides."""
    p = with_overrides(params or tmd.load_params(PARAMS_DIR), s.get("params", {}))
    return CRITERIA[s["criterion"]](p, s, for_fit)


# ---- the fit ------------------------------------------------------------------------------

def fit_parameter(values_at, targets: dict, xs, steps: int = 4) -> dict:
    """Least squares over a scalar parameter x > 0, in u = log10 x.

    ``values_at(x)`` gives the model's value for each key of `targets`; the residuals
    are r = log(model / target). The grid `xs` finds the basin (its least sum of
    squares); up to `steps` Gauss-Newton steps, du = -(J.r) / (J.J) with J = dr/du by
    central differences, then find the minimum. The one-sigma interval is
    sqrt(s^2 / J.J) in u, with s^2 = SSR / (n - 1); with one row the fit solves it
    exactly and has no interval (``x_lo``, ``x_hi`` and ``log10_sigma`` are None).
    Returns the fit, its interval, every point sampled with its residuals, and the sum
    of squares at the fit.
    """
    keys = list(targets)
    if not keys:
        raise ValueError("a fit needs at least one row")
    pts: dict[float, np.ndarray] = {}

    def r(u):
        if u not in pts:
            v = values_at(10.0 ** u)
            pts[u] = np.array([np.log(v[k] / targets[k]) for k in keys])
        return pts[u]

    grid = np.log10(np.asarray(xs, dtype=float))
    u = float(min(grid, key=lambda g: float(np.sum(r(float(g)) ** 2))))
    h = 0.01  # decades, for the derivative
    for _ in range(steps):
        J = (r(u + h) - r(u - h)) / (2 * h)
        if not np.dot(J, J) > 0:
            break
        du = float(np.clip(-np.dot(J, r(u)) / np.dot(J, J), -0.25, 0.25))
        if np.sum(r(u + du) ** 2) >= np.sum(r(u) ** 2):
            break  # no better: u is the least
        u += du
        if abs(du) < 1e-3:
            break
    J = (r(u + h) - r(u - h)) / (2 * h)
    ssr = float(np.sum(r(u) ** 2))
    if len(keys) < 2:
        sigma = None
    else:
        sigma = float(np.sqrt(ssr / (len(keys) - 1) / np.dot(J, J))) if np.dot(J, J) > 0 \
            else float("inf")
    us = np.array(sorted(pts))
    return {"x": float(10 ** u), "x_lo": None if sigma is None else float(10 ** (u - sigma)),
            "x_hi": None if sigma is None else float(10 ** (u + sigma)),
            "log10_sigma": sigma, "keys": keys,
            "xs": 10.0 ** us, "residuals": np.array([pts[v] for v in us]).T,
            "ssr": np.array([np.sum(pts[v] ** 2) for v in us]), "ssr_min": ssr,
            "at_fit": r(u)}


def fit_scenario(ctx, s) -> dict:
    """Fit a scenario's free parameter over its [fit] rows; returns the scenario with
    the fitted value among its parameters."""
    fit = s["fit"]
    param, rows = fit["param"], fit["rows"]
    lo, hi, n = fit["log10_range"]
    targets = dict(zip(rows, published(*rows)))
    base = tmd.load_params(PARAMS_DIR)

    def values_at(x):
        v = scenario_values({**s, "params": {**s.get("params", {}), param: float(x)}}, base,
                            for_fit=True)
        return {r: v[s["claims"][r]] for r in rows}

    res = fit_parameter(values_at, targets, np.logspace(lo, hi, int(n)),
                        steps=int(fit.get("steps", 4)))
    name = s["name"]
    ctx.number(f"{name}.fit.{param}", res["x"])
    if res["x_lo"] is not None:
        ctx.number(f"{name}.fit.{param}.lo", res["x_lo"])
        ctx.number(f"{name}.fit.{param}.hi", res["x_hi"])
    ctx.number(f"{name}.fit.rows", len(rows))
    ctx.number(f"{name}.fit.rms_residual", float(np.sqrt(res["ssr_min"] / len(rows))))
    ctx.number(f"{name}.fit.worst_row_error", float(np.max(np.abs(np.expm1(res["at_fit"])))))

    # drawn at the 75 % of the page it is shown at, so that its 9 pt stay 9 pt there; the
    # rows' legend, one row a line, below both axes
    width = 0.75 * PAGE_WIDTH_IN
    legend_in = 0.2 + 0.17 * len(rows)
    fig, (ax, ax2) = plt.subplots(2, 1, sharex=True, figsize=(width, width + legend_in))
    for r, row in zip(row_labels(rows, width=60), res["residuals"]):
        ax.plot(res["xs"], 100 * np.expm1(row), "o-", ms=3, lw=1, label=r)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylabel("scenario / published - 1 [%]")
    ax.set_ylim(-60, 60)
    words = param_words(param)
    ax.set_title(f"The rows of the fit against {words}",
                 fontsize=MIN_FONT_PT + 1)
    ax2.plot(res["xs"], res["ssr"], "ko-", ms=3)
    for a in (ax, ax2):
        if res["x_lo"] is not None:
            a.axvspan(res["x_lo"], res["x_hi"], color="C2", alpha=0.2)
        a.axvline(res["x"], color="C2")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel(param_label(param))
    ax2.set_ylabel("sum of squared log residuals")
    def g(x):  # 3 digits, as printed: 2.4×10⁻⁶, not 2.4e-06
        m, _, e = f"{x:.3g}".partition("e")
        return f"{m}×10" + str(int(e)).translate(SUPERSCRIPT) if e else m

    interval = (f" ({g(res['x_lo'])} .. {g(res['x_hi'])}, one sigma)"
                if res["x_lo"] is not None else " (one row: solved exactly, no interval)")
    ax2.set_title(f"fit: {words.split()[-1]} = {g(res['x'])}{interval}",
                  fontsize=MIN_FONT_PT + 1)
    # the rows' legend below both axes (inside, at 6 pt, it was unreadable and covered lines)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=1, fontsize=MIN_FONT_PT, frameon=False)
    fig.tight_layout(rect=(0, legend_in / (width + legend_in), 1, 1))
    ctx.savefig(fig, f"fig-forensics-fit-{name}", runs=[])
    return {**s, "params": {**s.get("params", {}), param: res["x"]}}


# ---- evidence without a scenario ----------------------------------------------------------

def _ode45_J(p, f, k, d, T, rtol=1e-3):
    """J = E_d2 / E_in from rest over T seconds with an adaptive Runge-Kutta 4(5), the
    energies integrated as extra states (as integrator blocks would be)."""
    t = p.tmd
    A, B = tmd_matrices(t.I1, t.I2, t.k1, t.d1, k, d)
    w = 2 * np.pi * f

    def rhs(time, z):
        u = np.sin(w * time)
        e = z[2] - z[3]
        return np.concatenate([A @ z[:4] + B[:, 0] * u, [d * e * e, u * z[2]]])

    sol = solve_ivp(rhs, (0.0, T), np.zeros(6), method="RK45", rtol=rtol, atol=1e-6,
                    max_step=T / 50)
    return float(sol.y[4, -1] / sol.y[5, -1])


def evidence(ctx):
    """Numbers that speak for or against the hypotheses without a scenario (the
    scenarios add theirs, as ``evidence.<name>`` values)."""
    sweep_5, grid_5 = published("ch3.J_krod_5hz", "ch3.grid_J_max_5hz")
    ctx.number("sweep_J_over_grid_J_max_5hz", sweep_5 / grid_5)
    t = simulation_params().tmd

    # maximum power transfer at 70 Hz: the TMD's dynamic stiffness at the published
    # optimum, K_t = -w^2 I2 (k + j w d) / (k + j w d - w^2 I2), against the payload's
    # K_p = k1 - w^2 I1 + j w d1; power is largest where K_t = -conj(K_p)
    k, d = published("A.k_rod_opt_70hz", "A.d2_opt_70hz")
    w = 2 * np.pi * 70.0
    z = k + 1j * w * d
    K_t = -w * w * t.I2 * z / (z - w * w * t.I2)
    ctx.number("conjugate_reactance_ratio_70hz", float(-K_t.real / (t.k1 - w * w * t.I1)))
    ctx.number("conjugate_implied_d1_70hz", float(K_t.imag / w))

    # chapter 4's reductions against its own printed rms values: 1 - rms_tmd / rms_none
    for f in FREQS:
        tag = _tag(f)
        tuned, none = published(f"ch4.rms_tmd_{tag}", f"ch4.rms_none_{tag}")
        ctx.number(f"ch4_reduction_from_printed_rms_{tag}", 100 * (1 - tuned / none))


# ---- the figure of each scenario ----------------------------------------------------------

NBSP = "\u00a0"
SUPERSCRIPT = {ord(c): s for c, s in zip("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")}
#: A fitted parameter in words, for the fit's figure: the name in the parameter files ->
#: what it is (the unit is the parameter file's).
PARAM_WORDS = {"tmd.d1": "payload damping d1", "tmd.I2": "TMD inertia I2",
               "tmd.k1": "payload stiffness k1", "tmd.I1": "payload inertia I1"}


def param_words(name: str) -> str:
    """A fitted parameter in words ("payload damping d1"), not its key ("tmd.d1")."""
    return PARAM_WORDS.get(name, name.rsplit(".", 1)[-1])


def param_label(name: str) -> str:
    """A parameter's axis label: "payload damping d1 [N m s/rad]"."""
    group, key = name.split(".", 1)
    unit = tmd.params.SCHEMA.get(group, {}).get(key, ("",))[0].replace("^2", "²")
    return f"{param_words(name)} [{unit}]" if unit else param_words(name)


def row_labels(ids: list[str], width: int = 44) -> list[str]:
    """Ledger rows in a reader's words, for a figure: the quantity and its place in the
    thesis ("Fig. 3.10: rms θ1 without TMD at 5 Hz"), the ledger's asides in parentheses
    dropped, wrapped at `width` characters; rows that would read alike get their printed
    value ("(printed 0.0123 N m/rad)")."""
    entries = {e.id: e for e in load_ledger()}

    def words(e):
        where = e.where[0].upper() + e.where[1:] if e.where != "text" else f"Sec. {e.section}"
        q = re.sub(r"\s*\([^()]*\)", "", e.quantity)
        q = re.sub(r"\bthat\b", "the", q)  # "that" points at the ledger's row before
        freq = re.search(r"_(\d+)hz$", e.id)
        if freq and "Hz" not in q:
            q += f" at {freq.group(1)} Hz"
        q = re.sub(r"\btheta(?=\d)", "θ", q)
        q = re.sub(r"\b1e(-?\d+)\b", lambda m: "10" + m.group(1).translate(SUPERSCRIPT), q)
        return f"{where}: {q}".replace(" Hz", NBSP + "Hz")

    plain = [words(entries[i]) for i in ids]
    twice = {w for w in plain if plain.count(w) > 1}
    out = []
    for i, w in zip(ids, plain):
        if w in twice:
            e = entries[i]
            w += f" (printed {e.value:g}{NBSP + e.unit if e.unit != '1' else ''})"
        out.append("\n".join(textwrap.wrap(w, width)))
    return out


#: The most rows one scenario figure draws: a longer scenario is drawn in parts of equal
#: size (unnormalized-power's 56 rows made a 7 x 17.7 in figure, in the PDF shrunk to its
#: page at 0.38: 3.4 pt text).
ROWS_PER_FIGURE = 16


def scenario_figure_stems(name: str, n_rows: int) -> list[str]:
    """The figures of a scenario of `n_rows` rows: fig-forensics-<name>, then -part2, ..."""
    parts = -(-n_rows // ROWS_PER_FIGURE)
    return [f"fig-forensics-{name}"] + [f"fig-forensics-{name}-part{k}"
                                         for k in range(2, parts + 1)]


def _scenario_figure(ctx, s, got, as_printed, tol):
    """Each row of scenario `s`: published against the main reproduction and against the
    scenario; a prediction within the engineering tier green, outside red, a fitted row
    (training) grey. In parts of at most :data:`ROWS_PER_FIGURE` rows, on one x axis."""
    ids = list(s["claims"])
    roles = scenario_files.roles(s)
    explanation = scenario_files.kind(s) == "explanation"
    pub = np.array(published(*ids))
    scen = np.array([got[i] for i in ids]) / pub
    ref = np.array([as_printed.get(i, np.nan) for i in ids]) / pub
    within = np.array([abs(got[i] / v - 1) <= tol[i] for i, v in zip(ids, pub)])
    fitted = np.array([roles[i] == "fitted" for i in ids])
    floor = 1e-3  # a ratio below is drawn at the floor, as a left-pointing triangle
    colors = np.where(fitted, "0.55", np.where(within & explanation, "C2", "C3"))
    finite = np.concatenate([np.maximum(scen[np.isfinite(scen)], floor),
                             ref[np.isfinite(ref) & (ref > 0)]])
    log = finite.max() / finite.min() > 3
    lim = (min(finite.min(), floor) * (0.6 if log else 1) - (0 if log else 0.02),
           finite.max() * (1.6 if log else 1) + (0 if log else 0.02))
    name = s["name"].replace("-", " ")
    held = int((~fitted).sum())
    good = int((within & ~fitted).sum()) if explanation else 0
    what = {"explanation": "", "description": " (a description: too few rows held out)",
            "consistency": " (a consistency check: its values were set after its rows were "
                           "seen)"}[scenario_files.kind(s)]
    stems = scenario_figure_stems(s["name"], len(ids))
    size = -(-len(ids) // len(stems))
    for k, stem in enumerate(stems):
        part = slice(k * size, (k + 1) * size)
        rows = row_labels(ids[part])
        lines = [lab.count("\n") + 1 for lab in rows]
        # the rows in words (the quantity and its thesis place, 9 pt), spaced by their lines
        y = np.cumsum([0.0] + [0.5 * (a + b) for a, b in zip(lines, lines[1:])])
        fig, ax = plt.subplots(figsize=(PAGE_WIDTH_IN, 1.6 + 0.22 * (y[-1] + 1.2)))
        sc, rf, col, fit = scen[part], ref[part], colors[part], fitted[part]
        low = sc < floor
        ax.scatter(rf, y, marker="o", facecolors="none", edgecolors="0.4",
                   label="as printed (main reproduction)")
        for mask, label in ((~fit, f"scenario {name}, predicted (green: within the "
                                   "engineering tier)"),
                            (fit, "fitted row (training: no evidence)")):
            sel = mask & ~low
            if sel.any():
                ax.scatter(sc[sel], y[sel], marker="D", color=col[sel], label=label, zorder=3)
        if low.any():
            ax.scatter(np.full(low.sum(), floor), y[low], marker="<", color=col[low],
                       zorder=3, label=f"scenario below {floor:g} of published, or negative")
        ax.axvline(1.0, color="k", lw=0.8)
        if log:
            ax.set_xscale("log")
        if len(stems) > 1:  # the parts share one x axis
            ax.set_xlim(*lim)
        ax.set_yticks(y, rows, fontsize=MIN_FONT_PT)
        ax.set_ylim(y[-1] + 0.6 * lines[-1], -0.6 * lines[0])  # the first row on top
        ax.set_xlabel("reproduced / published")
        handles, labels = ax.get_legend_handles_labels()
        fig.set_figheight(fig.get_figheight() + 0.18 * len(labels))
        height = fig.get_figheight()
        rows_of = (f" (rows {k * size + 1}–{min((k + 1) * size, len(ids))} of {len(ids)})"
                   if len(stems) > 1 else "")
        # over the whole figure, in two lines (over the axes alone, beside the rows' labels,
        # it ran past the figure's right edge)
        fig.suptitle(f"Scenario {name}{rows_of}: {good} of {held} held-out rows predicted\n"
                     f"within the engineering tier; {int(fitted.sum())} fitted{what}",
                     fontsize=MIN_FONT_PT, y=1 - 0.08 / height, va="top")
        fig.legend(handles, labels, fontsize=MIN_FONT_PT, loc="lower center", ncol=1,
                   frameon=False)
        fig.tight_layout(rect=(0, (0.1 + 0.18 * len(labels)) / height, 1, 1))  # and the title
        ctx.savefig(fig, stem, runs=[])


def one_setting(ctx, fitted: dict) -> None:
    """Can one payload damping serve both the optima (unnormalized-power, d1 ~ 0.01) and
    the rms without a TMD (payload-alone-d1, d1 ~ 0.18)? The optima do not depend on
    the disturbance's amplitude and the rms values scale with it, so the amplitude is
    left free for the rms (its best value in the log least-squares sense). Over a scan
    of d1: the optima's worst error (the [fit] rows of unnormalized-power), the rms
    values' worst error, and the joint worst; and each at the other scenario's d1."""
    scen = {s["name"]: s for s in load_scenarios()}
    power, alone = scen["unnormalized-power"], scen["payload-alone-d1"]
    rows = power["fit"]["rows"]
    rms_rows = ["ch3.rms_none_5hz", "ch3.rms_none_30hz", "A.rms_none_70hz"]
    base = tmd.load_params(PARAMS_DIR)
    target, rms_target = np.array(published(*rows)), np.array(published(*rms_rows))

    def errors(d1):
        v = scenario_values({**power, "params": {**power["params"], "tmd.d1": d1}}, base,
                            for_fit=True)
        opt = np.array([v[power["claims"][r]] for r in rows]) / target - 1
        a = scenario_values({**alone, "params": {**alone["params"], "tmd.d1": d1}}, base)
        log_r = np.log(np.array([a[alone["claims"][r]] for r in rms_rows]) / rms_target)
        rel = np.expm1(log_r - log_r.mean())  # at the best common amplitude
        return float(np.max(np.abs(opt))), float(np.max(np.abs(rel)))

    scan = np.logspace(-2.5, 0.0, 11)
    worst = np.array([errors(float(d)) for d in scan])
    joint = np.max(worst, axis=1)
    i = int(np.argmin(joint))
    ctx.number("one_setting.d1_scan", scan.tolist())
    ctx.number("one_setting.optima_worst_error", worst[:, 0].tolist())
    ctx.number("one_setting.rms_none_worst_error", worst[:, 1].tolist())
    ctx.number("one_setting.best_d1", float(scan[i]))
    ctx.number("one_setting.best_joint_worst_error", float(joint[i]))
    for name, key in (("power", "unnormalized-power"), ("alone", "payload-alone-d1")):
        opt, rms = errors(fitted[key])
        ctx.number(f"one_setting.at_{name}_d1", fitted[key])
        ctx.number(f"one_setting.at_{name}_d1.optima_worst_error", opt)
        ctx.number(f"one_setting.at_{name}_d1.rms_none_worst_error", rms)


def _trajectory_starts(p, f, power_values) -> dict:
    """The starts the thesis could have used at `f`: its chapter-3 optimum as printed, the
    main reproduction's grid optimum, unnormalized-power's, and the absorber default."""
    tag = _tag(f)
    g, k_rod = p.gain, p.tmd.k_rod

    def from_passive(k, d):
        return tuning.Point(float(models.kp_for_stiffness(k, k_rod, g)), float(d / g))

    main_p, main_a = stage_numbers("energy_passive"), stage_numbers("energy_active")
    if f == 5.0:  # chapter 3 tuned the active TMD at 30 and 70 Hz only: the passive optimum
        printed = from_passive(*published("ch3.grid_k_opt_5hz", "ch3.grid_d_opt_5hz"))
        main = from_passive(main_p["grid_k_opt_5hz"], main_p["grid_d_opt_5hz"])
    else:
        ids = (("ch3.active_kp_30hz", "ch3.active_D2_mean_30hz") if f == 30.0
               else ("B.active_kp_70hz", "B.active_D2_mean_70hz"))
        printed = tuning.Point(*published(*ids))
        main = tuning.Point(main_a[f"mean_form_Kp2_{tag}"], main_a[f"mean_form_D2_{tag}"])
    return {"printed-optimum": printed, "main-optimum": main,
            "unnormalized-power": tuning.Point(power_values[f"active_kp_mean_{tag}"],
                                               power_values[f"active_D2_mean_{tag}"])}


def trajectory(ctx, power_values: dict) -> None:
    """The hypothesis that the thesis's tuned gains (4.3) are the printed law's iterate
    after about 10 iterations, not an optimum: the printed law (4.3-4.10) on chapter 4's
    experiments (the chosen protocol, the criterion (4.1), the rod without d2), from each
    start the thesis could have used, at 5, 30 and 70 Hz; Kp2 and D2 per iteration
    against the thesis's. At 5 Hz Kp2 is nearly forced (k_eff near I2 w^2 puts it near
    -11.74 V/rad whatever the start), so there only D2 tests the hypothesis."""
    scen = {x["name"]: x for x in load_scenarios()}["printed-law-iterate"]
    p = with_overrides(tmd.load_params(PARAMS_DIR), scen.get("params", {}))
    fig, axs = plt.subplots(2, 3, figsize=(PAGE_WIDTH_IN, 0.9 * PAGE_WIDTH_IN), sharex=True)
    for col, f in enumerate(FREQS):
        tag = _tag(f)
        kp_pub, d2_pub = published(*_TUNED[f])
        starts = _trajectory_starts(p, f, power_values)
        starts["absorber-default"] = _absorber_default(p, f)
        holds = []
        for name, start in starts.items():
            key = f"trajectory.{name}.{tag}"
            ctx.number(f"{key}.start", [start.Kp2, start.D2])
            kp, d2, stop = _printed_law(p, f, start)
            ctx.number(f"{key}.stop", stop)
            if not len(kp):
                continue
            kp_err, d2_err = kp / kp_pub - 1, d2 / d2_pub - 1
            ctx.number(f"{key}.Kp2", kp.tolist())
            ctx.number(f"{key}.D2", d2.tolist())
            at = TRAJECTORY_AT if len(kp) > TRAJECTORY_AT else None
            ctx.number(f"{key}.kp_error_at_10", None if at is None else float(kp_err[at]))
            ctx.number(f"{key}.d2_error_at_10", None if at is None else float(d2_err[at]))
            i = int(np.argmin(np.abs(np.log(d2 / d2_pub))))
            ctx.number(f"{key}.closest_iteration", i)
            ctx.number(f"{key}.closest_d2_error", float(d2_err[i]))
            ctx.number(f"{key}.closest_kp_error", float(kp_err[i]))
            lo, hi = TRAJECTORY_WINDOW
            near = [j for j in range(lo, min(hi, len(kp) - 1) + 1)
                    if abs(kp_err[j]) <= TRAJECTORY_TOL["Kp2"]
                    and abs(d2_err[j]) <= TRAJECTORY_TOL["D2"]]
            if near:
                holds.append(f"{TRAJECTORY_START_WORDS[name]} (iteration {near[0]})")
            it = np.arange(len(kp))
            axs[0, col].plot(it, kp, "o-", ms=3, lw=1, label=TRAJECTORY_START_WORDS[name])
            axs[1, col].plot(it, d2, "o-", ms=3, lw=1, label=TRAJECTORY_START_WORDS[name])
        for row, (v, label) in enumerate(((kp_pub, r"$K_{p2}$ [V/rad]"),
                                          (d2_pub, r"$D_2$ [V s/rad]"))):
            axs[row, col].axhline(v, color="r", ls=":", lw=1.2, label="thesis, tuned (4.3)")
            axs[row, col].axvline(TRAJECTORY_AT, color="0.6", lw=0.8)
            axs[row, col].set_ylabel(label)
        axs[1, col].set_yscale("log")
        axs[1, col].set_xlabel("iteration")
        axs[0, col].set_title(f"{f:g} Hz", fontsize=MIN_FONT_PT + 1)
        ctx.number(f"trajectory.holds_{tag}", bool(holds))
        ctx.number(f"trajectory.verdict_{tag}",
                   ("the thesis's Kp2 within 1 % and D2 within 10 % at iteration 8-12 from: "
                    + ", ".join(holds)) if holds else
                   "from no start does an iterate at 8-12 iterations come within 1 % in Kp2 and "
                   "10 % in D2 of the thesis's")
    handles, labels = axs[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=MIN_FONT_PT, frameon=False,
               title="the printed law started from", title_fontsize=MIN_FONT_PT)
    fig.suptitle("The printed law (4.3-4.10) from each start: Kp2 and D2 per\niteration "
                 "against the thesis's tuned values (dotted)", fontsize=MIN_FONT_PT + 1)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    ctx.savefig(fig, "fig-forensics-trajectory", runs=[])


def claim_evidence(ctx) -> None:
    """Numbers the claims of data/claims.toml test that no stage writes as such: the printed
    law's tuned k_eff and d_eff (chapter 4's tuning stage, read by key), and, beside the
    fitted protocol, the steady state's payload rms at the passive grid's maximal J over
    its least on the same grid (energy_passive's axes)."""
    p = simulation_params()
    tuned = stage_numbers("ch4_tuning")
    steady = Protocol.parse("steady", amplitude=AMPLITUDE)
    for f in FREQS:
        tag = _tag(f)
        kp, D2 = tuned[f"thesis_Kp2_{tag}"], tuned[f"thesis_D2_{tag}"]
        ctx.number(f"claims.thesis_k_eff_{tag}", float(models.effective_stiffness(p.tmd.k_rod,
                                                                                   kp, p.gain)))
        ctx.number(f"claims.thesis_d_eff_{tag}", float(models.active_damping(D2, p.gain)))
        g = study.passive_study(p, f, steady, study.log_axis(*K_RANGE[f], GRID_N, "k_rod"),
                                study.log_axis(*D_RANGE[f], D_POINTS[f], "d2"))
        ctx.number(f"claims.steady_rms_at_Jmax_over_min_{tag}",
                   float(g.optimum()["rms_theta1"] / g.min_rms()["rms_theta1"]))


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    entries = {e.id: e for e in load_ledger()}
    cache: dict = {}
    fitted_d1, power_values = {}, {}

    def main_value(rid):  # the main reproduction's value of a row, where it has one
        return stage_number(entries[rid].output, cache) if entries[rid].output else np.nan

    for s in load_scenarios():
        if "fit" in s:
            s = fit_scenario(ctx, s)
            if s["fit"]["param"] == "tmd.d1":
                fitted_d1[s["name"]] = s["params"]["tmd.d1"]
        values = scenario_values(s, params)
        if s["name"] == "unnormalized-power":
            power_values = values
        for key, value in values.items():
            if key.startswith("evidence."):
                ctx.number(key.removeprefix("evidence."), value)
        got, tol = {}, {}
        for rid, key in s["claims"].items():
            if key not in values:
                raise ScenarioError(f"scenario {s['name']}: criterion {s['criterion']} "
                                    f"computes no {key!r} (for {rid})")
            got[rid] = values[key]
            ctx.number(f"{s['name']}.{rid}", got[rid])
            step = values.get(f"step.{key}")
            if step is not None:
                ctx.number(f"{s['name']}.step.{rid}", step)
            tol[rid] = engineering_tolerance(entries[rid].rtol, step)
        _scenario_figure(ctx, s, got, {rid: main_value(rid) for rid in s["claims"]}, tol)
    evidence(ctx)
    one_setting(ctx, fitted_d1)
    claim_evidence(ctx)
    trajectory(ctx, power_values)


if __name__ == "__main__":
    run_stage("forensics", main)
