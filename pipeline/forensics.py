"""Forensics of chapter 3 and appendices A, B: the scenarios of data/scenarios, each computed.

A scenario is a named set of departures from the thesis as printed (parameter
overrides, criterion, protocol, grid) with the ledger rows it is evaluated on.
This stage computes every such row under its scenario and writes it as
``forensics.<scenario>.<row id>``; the ledger (`pipeline/ledger.py`) compares
them with the published values and records, for each row, the scenario that
reproduces it best and the ones it contradicts. The thesis as printed stays the
main reproduction; the scenarios stand beside it.

A scenario's free parameter (``[fit]``) is fitted by least squares over the
rows it names, with an uncertainty from the curvature of the residual sum.

Also computed here, as evidence for or against the hypotheses:

- from the published numbers alone, the 1-D sweeps' J against the 2-D grid's
  maximum at 5 Hz (the sweep reports more than the grid's best);
- the normalized fraction from rest with the stated payload damping, over run
  lengths of 1 to 10 s: its smallest J_max at 30 and 70 Hz;
- the literal normalization by the integral of T theta1, whose sign is that of
  the payload's phase;
- a loose variable-step solver (Runge-Kutta 4(5), RelTol 1e-3, MaxStep = run/50,
  the defaults of Simulink's ode45) against the exact response at the optima.
"""

from __future__ import annotations

import tomllib

import matplotlib.pyplot as plt
import numpy as np
from scipy.integrate import solve_ivp

import tmd
from tmd import models, study
from tmd.simulate import Protocol, harmonic_moments, tmd_matrices

from .ch3_setup import FREQS, chosen_protocol, published, simulation_params, stage_numbers
from .ledger import load_ledger
from .stage import ROOT, Context, run_stage

SCENARIOS = ROOT / "data" / "scenarios"
K_RANGE = {5.0: (2e-3, 3e-3), 30.0: (0.065, 0.11), 70.0: (0.36, 0.60)}  # as energy_passive
D_RANGE_STEADY = (1e-7, 1e-2)  # the steady-state rms minimum sits at larger damping
RUN_LENGTHS = (1.0, 2.0, 3.0, 5.0, 7.0, 10.0)
ACTIVE_FREQS = (30.0, 70.0)
CORNER_5HZ = (0.002, 1e-6)  # the (K_rod, d2) the thesis compares the 5 Hz optimum with
SCENARIO_KEYS = ("name", "hypothesis", "source", "criterion", "protocol", "claims")


def load_scenarios() -> list[dict]:
    """The scenarios of data/scenarios/*.toml, in name order."""
    out = []
    for path in sorted(SCENARIOS.glob("*.toml")):
        with open(path, "rb") as f:
            s = tomllib.load(f)
        for key in SCENARIO_KEYS:
            if key not in s:
                raise ValueError(f"{path}: a scenario needs {key!r}")
        if s["criterion"] not in CRITERIA:
            raise ValueError(f"{path}: unknown criterion {s['criterion']!r}; "
                             f"one of {', '.join(CRITERIA)}")
        fit = s.get("fit")
        if fit is not None and not set(fit.get("rows", ())) <= set(s["claims"]):
            raise ValueError(f"{path}: [fit] rows must be rows the scenario claims")
        out.append(s)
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


# ---- criteria: what a scenario computes -------------------------------------------------

def _passive_axes(s, f, fine=False):
    g = s["grid"]
    lo, hi, n = g["d2_70hz"] if f == 70.0 else g["d2"]
    if fine:  # the fit: a coarser grid, the optimum refined between its points
        return np.geomspace(*K_RANGE[f], 41), np.logspace(lo, hi, int(n))
    return np.geomspace(*K_RANGE[f], int(g["k_points"])), np.logspace(lo, hi, int(n))


def _active_axes(p, f, fine=False):
    w = 2 * np.pi * f
    k0 = p.tmd.I2 * w * w
    kp = np.linspace(*models.kp_for_stiffness(np.array([k0 / 1.3, 1.3 * k0]), p.tmd.k_rod,
                                              p.gain), 87 if fine else 261)
    return kp, np.logspace(-6, -2, 41 if fine else 81)


def _mean_power_d2(p, s, fine=False):
    """The plain mean power in d2 [W] as the criterion: its grid and sweep optima, the
    normalized fraction and the payload's rms there, and the unnormalized rms and mean
    forms of the controller's power over (Kp2, D2)."""
    proto = Protocol.parse(s["protocol"])
    out = {}
    for f in FREQS:
        tag = _tag(f)
        k, d = _passive_axes(s, f, fine)
        st = study.passive_study(p, f, proto, k, d)
        power = st.maps["J"] * st.maps["p_in"]
        k_opt, d_opt, idx = _refined_argmax(k, d, power)
        if fine:
            out[f"grid_k_opt_{tag}"], out[f"grid_d_opt_{tag}"] = k_opt, d_opt
            continue
        out[f"grid_k_opt_{tag}"], out[f"grid_d_opt_{tag}"] = float(k[idx[0]]), float(d[idx[1]])
        out[f"J_at_opt_{tag}"] = float(st.maps["J"][idx])
        low = st.min_rms()
        out[f"rms_min_{tag}"] = low["rms_theta1"]
        out[f"reduction_{tag}"] = 100 * (1 - low["rms_theta1"] / st.rms_none)
        # 1-D sweeps through the grid optimum, as in 3.2
        d_fine = np.geomspace(d[0], d[-1], 801)
        ev = study.evaluate(p, f, proto, k_rod=k[idx[0]], d2=d_fine)
        j = np.nanargmax(ev["J"] * ev["p_in"])
        out[f"sweep_d_opt_{tag}"] = float(d_fine[j])
        out[f"sweep_d_J_{tag}"] = float(ev["J"][j])
        if f == 5.0:
            corner = study.evaluate(p, f, proto, k_rod=CORNER_5HZ[0], d2=CORNER_5HZ[1])["J"]
            out["J_corner_5hz"] = float(corner)
            out["J_factor_5hz"] = float(st.maps["J"][idx] / corner)
    for f in ACTIVE_FREQS:
        if fine and f != 30.0:
            continue
        tag = _tag(f)
        kp, D2 = _active_axes(p, f, fine)
        st = study.active_study(p, f, proto, kp, D2, d2=0.0)
        rms_power = st.maps["J_ctrl_rms"] * st.maps["p_in"]
        kp_opt, _, i = _refined_argmax(kp, D2, rms_power, log_x=False)
        if fine:
            out[f"active_kp_opt_{tag}"] = kp_opt
            continue
        out[f"active_kp_opt_{tag}"] = float(kp[i[0]])
        mean_power = st.maps["J_ctrl_mean"] * st.maps["p_in"]
        i = np.unravel_index(np.nanargmax(mean_power), mean_power.shape)
        out[f"active_D2_mean_{tag}"] = float(D2[i[1]])
        low = st.min_rms()
        out[f"active_rms_min_{tag}"] = low["rms_theta1"]
        out[f"active_reduction_{tag}"] = 100 * (1 - low["rms_theta1"] / st.rms_none)
    return out


def _rms_payload_alone(p, s, fine=False):
    """rms theta1 in the steady state, T = sin(2 pi f t) N m: the payload alone, and its
    least value with the passive and the active TMD (the same model for both)."""
    proto = Protocol.parse(s["protocol"])
    out = {}
    for f in FREQS:
        tag = _tag(f)
        st = study.passive_study(p, f, proto, np.geomspace(*K_RANGE[f], 81),
                                 np.geomspace(*D_RANGE_STEADY, 81))
        out[f"rms_none_{tag}"] = st.rms_none
        out[f"rms_min_{tag}"] = st.min_rms()["rms_theta1"]
        out[f"reduction_{tag}"] = 100 * (1 - out[f"rms_min_{tag}"] / st.rms_none)
    for f in ACTIVE_FREQS:
        tag = _tag(f)
        st = study.active_study(p, f, proto, *_active_axes(p, f), d2=0.0)
        out[f"active_rms_min_{tag}"] = st.min_rms()["rms_theta1"]
        out[f"active_reduction_{tag}"] = 100 * (1 - out[f"active_rms_min_{tag}"] / st.rms_none)
    return out


def _antiresonance(p, s, fine=False):
    """The anti-resonance sqrt(k / I2) / 2 pi of the rod and of the two printed tuned
    effective stiffnesses."""
    k30, k70 = published("ch3.active_k_eff_30hz", "B.active_k_eff_70hz")
    return {name: float(models.antiresonance_hz(k, p.tmd.I2))
            for name, k in (("tmd_eigenfrequency", p.tmd.k_rod), ("fa_30hz", k30),
                            ("fa_70hz", k70))}


CRITERIA = {"mean_power_d2": _mean_power_d2, "rms_payload_alone": _rms_payload_alone,
            "antiresonance": _antiresonance}


def scenario_values(s: dict, params: tmd.RigParams | None = None, fine: bool = False) -> dict:
    """What scenario `s` computes, by name, on `params` (the rig's) with its overrides."""
    p = with_overrides(params or tmd.load_params(), s.get("params", {}))
    return CRITERIA[s["criterion"]](p, s, fine)


# ---- the fit ------------------------------------------------------------------------------

def fit_parameter(values_at, targets: dict, xs) -> dict:
    """Least squares over a scalar parameter on a log grid `xs`.

    ``values_at(x)`` gives the model's value for each key of `targets` at `x`. The
    residuals are log(model / target); their sum of squares is fitted by a parabola in
    log x around its least grid point, and the uncertainty is the standard error
    sqrt(s^2 / a) with s^2 = SSR_min / (n - 1) and a the parabola's curvature.
    Returns the fitted x, its one-sigma interval, the residuals (keys x points) and the
    sum of squares.
    """
    keys = list(targets)
    xs = np.asarray(xs, dtype=float)
    if len(keys) < 2:
        raise ValueError("a fit needs at least two rows")
    values = [values_at(x) for x in xs]
    R = np.array([[np.log(v[k] / targets[k]) for k in keys] for v in values]).T
    ssr = np.sum(R * R, axis=0)
    i = int(np.clip(np.argmin(ssr), 1, xs.size - 2))
    u = np.log10(xs[i - 1:i + 2])
    a2, a1, a0 = np.polyfit(u, ssr[i - 1:i + 2], 2)
    if not a2 > 0:
        raise ValueError("the residual sum has no minimum inside the fit's range")
    u0 = -a1 / (2 * a2)
    ssr_min = max(a0 - a1 * a1 / (4 * a2), 0.0)
    sigma = np.sqrt(ssr_min / (len(keys) - 1) / a2)
    return {"x": float(10 ** u0), "x_lo": float(10 ** (u0 - sigma)),
            "x_hi": float(10 ** (u0 + sigma)), "log10_sigma": float(sigma), "keys": keys,
            "xs": xs, "residuals": R, "ssr": ssr, "ssr_min": float(ssr_min)}


def _fit_scenario(ctx, s):
    fit = s["fit"]
    param = fit["param"]
    lo, hi, n = fit["log10_range"]
    rows = fit["rows"]
    targets = dict(zip(rows, published(*rows)))
    base = tmd.load_params()

    def values_at(x):
        v = scenario_values({**s, "params": {**s["params"], param: float(x)}}, base, fine=True)
        return {r: v[s["claims"][r]] for r in rows}

    res = fit_parameter(values_at, targets, np.logspace(lo, hi, int(n)))
    name = s["name"]
    ctx.number(f"{name}.fit.{param}", res["x"])
    ctx.number(f"{name}.fit.{param}.lo", res["x_lo"])
    ctx.number(f"{name}.fit.{param}.hi", res["x_hi"])
    ctx.number(f"{name}.fit.rms_residual", float(np.sqrt(res["ssr_min"] / len(rows))))
    at_fit = values_at(res["x"])
    ctx.number(f"{name}.fit.worst_row_error",
               float(max(abs(at_fit[r] / targets[r] - 1) for r in rows)))

    fig, (ax, ax2) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 6.4))
    for r, row in zip(rows, res["residuals"]):
        ax.plot(res["xs"], 100 * (np.exp(row) - 1), "o-", ms=3, lw=1, label=r)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_ylabel("scenario / published - 1 [%]")
    ax.set_ylim(-60, 60)
    ax.legend(fontsize=6, ncol=2)
    ax.set_title(f"{name}: the rows of the fit against {param}", fontsize=9)
    ax2.plot(res["xs"], res["ssr"], "ko-", ms=3)
    for a in (ax, ax2):
        a.axvspan(res["x_lo"], res["x_hi"], color="C2", alpha=0.2)
        a.axvline(res["x"], color="C2")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel(f"{param}")
    ax2.set_ylabel("sum of squared log residuals")
    ax2.set_title(f"fit: {param} = {res['x']:.3g} ({res['x_lo']:.3g} .. {res['x_hi']:.3g}, "
                  "one sigma)", fontsize=9)
    fig.tight_layout()
    ctx.savefig(fig, f"fig-forensics-fit-{name}")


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


def evidence(ctx, params):
    """Numbers that speak for or against the hypotheses without a scenario."""
    sweep_5, grid_5 = published("ch3.J_krod_5hz", "ch3.grid_J_max_5hz")
    ctx.number("sweep_J_over_grid_J_max_5hz", sweep_5 / grid_5)
    p = simulation_params()
    for f in (30.0, 70.0):
        jmax = []
        for T in RUN_LENGTHS:
            st = study.passive_study(p, f, Protocol.parse(f"rest-{T:g}s"),
                                     np.geomspace(*K_RANGE[f], 61), np.logspace(-7, -3, 61))
            jmax.append(st.optimum()["J"])
        ctx.number(f"normalized_J_max_min_{f:g}hz", float(min(jmax)))

    proto = chosen_protocol()
    main = stage_numbers("energy_passive")
    for f in FREQS:
        tag = _tag(f)
        k, d = main[f"grid_k_opt_{tag}"], main[f"grid_d_opt_{tag}"]
        # the literal normalization: the window mean of T theta1 (not a power)
        K, D = np.meshgrid(np.geomspace(*K_RANGE[f], 41), np.logspace(-7, -3, 41), indexing="ij")
        t = p.tmd
        A, B = tmd_matrices(t.I1, t.I2, t.k1, t.d1, K, D)
        m = harmonic_moments(A, B, 2 * np.pi * f, proto)
        T_theta1 = m.second[..., 0, 4]
        ctx.number(f"T_theta1_negative_share_{tag}", float(np.mean(T_theta1 < 0)))
        ctx.number(f"T_theta1_sign_{tag}", float(np.sign(np.median(T_theta1))))
        # a loose solver at the optimum of the main reproduction
        exact = main[f"grid_J_max_{tag}"]
        ctx.number(f"ode45_J_ratio_{tag}", _ode45_J(p, f, k, d, proto.duration) / exact)


# ---- the figure of each scenario ----------------------------------------------------------

def _scenario_figure(ctx, s, got, as_printed):
    ids = list(s["claims"])
    pub = np.array(published(*ids))
    y = np.arange(len(ids))
    fig, ax = plt.subplots(figsize=(6.8, 1.4 + 0.28 * len(ids)))
    scen = np.array([got[i] for i in ids]) / pub
    ref = np.array([as_printed.get(i, np.nan) for i in ids]) / pub
    ax.scatter(ref, y, marker="o", facecolors="none", edgecolors="0.4",
               label="as printed (main reproduction)")
    ax.scatter(scen, y, marker="D", color=["C2" if abs(r - 1) <= 0.01 else "C3" for r in scen],
               label=f"scenario {s['name']}", zorder=3)
    ax.axvline(1.0, color="k", lw=0.8)
    ax.axvspan(0.99, 1.01, color="C2", alpha=0.15, label="within 1 %")
    ax.set_xscale("log")
    ax.set_yticks(y, ids, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("reproduced / published")
    ax.set_title(f"{s['name']}: {len(ids)} rows", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    ctx.savefig(fig, f"fig-forensics-{s['name']}")


def main(ctx: Context) -> None:
    params = tmd.load_params()
    scenarios = load_scenarios()
    sources = {e.id: e.output for e in load_ledger() if e.output}
    stage_cache: dict = {}

    def main_value(rid):
        stage, _, key = (sources.get(rid) or "").partition(".")
        if not stage:
            return np.nan
        if stage not in stage_cache:
            stage_cache[stage] = stage_numbers(stage)
        return stage_cache[stage].get(key, np.nan)

    for s in scenarios:
        values = scenario_values(s, params)
        got = {}
        for rid, key in s["claims"].items():
            if key not in values:
                raise ValueError(f"scenario {s['name']}: criterion {s['criterion']} computes "
                                 f"no {key!r} (for {rid})")
            got[rid] = values[key]
            ctx.number(f"{s['name']}.{rid}", got[rid])
        _scenario_figure(ctx, s, got, {rid: main_value(rid) for rid in s["claims"]})
        if "fit" in s:
            _fit_scenario(ctx, s)
    evidence(ctx, params)


if __name__ == "__main__":
    run_stage("forensics", main)
