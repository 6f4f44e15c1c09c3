"""Chapter 5.5 and beyond: energy experiments and self-tuning on the virtual rig.

Everything here runs through the E-box interface on the virtual rig with all its
non-idealities (the same code drives a connected E/BOX), with the machine in the
loop: one run per experiment series, the gains changed live, each window
measured by a lock-in on the disturbance (`tmd.tuning_rig`).

- Figs 5.7, 5.8 (5.5): at 33 Hz, D2 swept at the Kp2 that puts the TMD's
  anti-resonance on the disturbance, then Kp2 swept at the D2 of maximal
  dissipation; the dissipation of all dissipative elements (the controller's,
  from the shunt, and the rod's d2) and rms theta1, each over its value with the
  controller off, measured first in the same run. The runs are recorded.
- The noise study: the prior tuner (tmd tune's default) on the virtual rig over seeds
  at 30 Hz, the spread of its results beside the optimum of the sampled twin (the E-box's
  loop, modelled) and of the continuous model of chapter 4; on the extracted power, the
  booked power (4.1) and the corrected booked power, each judged on the rig's true
  criterion against its true optimum (tmd.tuning_bias). Each seed's tuning runs once
  (the isolation table's 30 Hz rows on the booked and extracted power are seed 1's).
- A drifting disturbance, 30 to 36 Hz over a minute: the tuner, restarted from
  where it ended each time it converges, follows it.
- The printed law, the Newton tuner, the prior tuner and classic extremum seeking
  from one start: rig-seconds to within 1 % of the best J.
- Which criterion isolates (fig-tuning-isolation): at 30 and 33 Hz, tuned for the
  most dissipation and for the least payload motion, against the controller off.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import tqdm

import tmd
from tmd import models, recording, runs, tuning, tuning_rig
from tmd.simulate import Protocol
from tmd.tuning_bias import true_optimum, true_steady_state
from tmd.virtual import Nonidealities, VirtualRig

from .plots import MIN_FONT_PT, PAGE_WIDTH_IN
from .rig_runs import RUNS
from .stage import PARAMS_DIR, Context, run_stage

SEED = 1
V = 1.5  # disturbance on DAC 1 [V]: half the amplifiers' range
F_55 = 33.0  # Hz, the experiments of 5.5 (the amplifiers saturate at 5, 30 and 70 Hz)
D2_SWEEP = np.geomspace(1e-5, 3e-2, 25)  # V s/rad
# Kp2 swept from 0.4 to 1.5 times the tuned stiffness: wide enough that the dissipation
# peaks inside (on the sampled twin near 0.55, the least rms near 1.2; over +-25 % the
# maximum lay on the sweep's edge), and above the stiffness margin and the loop's decay
KP_SWEEP = (0.4, 1.5, 23)
F_NOISE, CRITERION_NOISE, SEEDS = 30.0, "extracted", 10
# the same seed study on the thesis's booked power, plain and corrected. The prior tuner's
# spread over seeds is tight: on the extracted power 10 seeds gave the 20 seeds' means
# (k_eff to 7 digits, J to 2e-5, 4.2 +- 0.6 experiments); on the booked power 8 seeds
# commanded the very same sets (spread 0), so 3 seeds each
SEED_CRITERIA = {"mean": 3, "mean-corrected": 3}
DRIFT = (30.0, 36.0, 60.0)  # from, to [Hz], over [s]
TRACK_WINDOW, TRACK_SETTLE = 0.5, 0.5  # s: shorter experiments to follow the drift
ESC_SECONDS = 300.0  # of extremum seeking in the comparison
METHOD_WORDS = {"thesis": "printed law (4.3-4.10)", "newton": "trust-region Newton",
                "prior": "model-prior tuner"}


def _rig(params, seed):
    return VirtualRig(params, "tmd", nonideal=Nonidealities(), seed=seed)


def _record(ctx, params, name, ex, **extra):
    path = recording.save(RUNS / f"{name}.h5", ex.run, experiment=ex.record_settings(**extra),
                         controller={"type": "pd", "K1": params.payload.K1,
                                     "D1": params.payload.D1, "Kp2": "swept", "D2": "swept"},
                         backend="virtual:tmd", seed=SEED, params=params,
                         nonidealities=Nonidealities().as_dict(), rrd=True, if_exists="replace",
                         timestamp=False)
    ctx.add_output(path)
    ctx.add_output(path.with_suffix(".rrd"))
    return path


def _sweep_figure(ctx, stem, title, x, ms, off, xlabel, log, run):
    """Total dissipation [W] and rms theta1 over a sweep, drawn relative to the
    experiment with the controller off in the same run (`off`): the power over its input
    power, the rms over its rms (the disturbance's amplitude is the experimenter's
    choice, so only such ratios carry over). Returns the indices of the largest
    dissipation and of the least motion, and both series (in W and rad)."""
    fig, ax = plt.subplots(figsize=(PAGE_WIDTH_IN, 0.6 * PAGE_WIDTH_IN))
    E = [m.criteria["J_total"] * m.criteria["p_in"] for m in ms]
    rms = [m.rms_theta1 for m in ms]
    ax.plot(x, np.array(E) / off.criteria["p_in"], "o-", ms=3, color="C0",
            label="total dissipation (5.2)")
    ax.set_ylabel("dissipated power /\ninput power, controller off [-]", color="C0")
    ax.set_xlabel(xlabel)
    if log:
        ax.set_xscale("log")
    ax2 = ax.twinx()
    ax2.plot(x, np.array(rms) / off.rms_theta1, "s--", ms=3, color="C3",
             label=r"rms $\theta_1$")
    ax2.axhline(1.0, color="C3", lw=0.6, alpha=0.5)  # the controller off
    ax2.set_ylabel(r"rms $\theta_1$ / controller off [-]", color="C3")
    i, j = int(np.argmax(E)), int(np.argmin(rms))
    ax.axvline(x[i], color="C0", lw=0.8, ls=":")
    ax2.axvline(x[j], color="C3", lw=0.8, ls=":")
    for k, name, color in ((i, "most dissipation", "C0"), (j, "least motion", "C3")):
        edge = " (the sweep's edge)" if k in (0, len(x) - 1) else ""
        ax.annotate(name + edge, xy=(x[k], 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 3), textcoords="offset points", ha="center", va="bottom",
                    fontsize=MIN_FONT_PT, color=color)
    ax.set_title(title, pad=16)
    fig.tight_layout()
    ctx.savefig(fig, stem, runs=[run])
    return i, j, E, rms


def section55(ctx, params):
    """Figs 5.7 and 5.8: two sweeps at 33 Hz, the machine in the loop."""
    g, t = params.gain, params.tmd
    k_tuned = t.I2 * (2 * np.pi * F_55) ** 2
    kp0 = float(models.kp_for_stiffness(k_tuned, t.k_rod, g))
    safety = tuning.Safety(params, F_55, V, delay=1)
    ctx.number("f_disturbance", F_55)
    ctx.number("kp_at_antiresonance", kp0)
    pts = [tuning.Point(kp0, d) for d in D2_SWEEP]
    pts = [p for p in pts if not safety.check(p)]
    with tuning_rig.RigExperiment(params, _rig(params, SEED), F_55, "total",
                                  disturbance_V=V) as ex:
        off = ex.controller_off()  # the sweeps' reference, first in the same run
        ms = ex.measure(pts)
        D = np.array([p.D2 for p in pts])
        i, j, E, rms = _sweep_figure(
            ctx, "fig-5-7", f"{F_55:g} Hz, Kp2 = {kp0:.3g} V/rad: D2 swept on the virtual rig",
            D, ms, off, r"$D_2$ [V s/rad]", log=True, run="sweeps-33hz")
        ctx.number("sweep_rms_off", off.rms_theta1)
        ctx.number("sweep_p_in_off", off.criteria["p_in"])
        d_best = pts[i].D2
        ctx.number("sweep_d2_E_max", E[i])
        ctx.number("sweep_d2_rms_at_E_max", rms[i])
        ctx.number("sweep_d2_D2_at_E_max", d_best)
        ctx.number("sweep_d2_d_eff_at_E_max", d_best * g)
        ctx.number("sweep_d2_D2_at_rms_min", pts[j].D2)
        ctx.number("sweep_d2_rms_min", rms[j])
        ctx.number("sweep_d2_E_ratio_max", E[i] / off.criteria["p_in"])
        ctx.number("sweep_d2_rms_ratio_at_E_max", rms[i] / off.rms_theta1)
        ctx.number("sweep_d2_rms_ratio_min", rms[j] / off.rms_theta1)
        lo, hi, n = KP_SWEEP
        kps = kp0 + (np.linspace(lo, hi, n) - 1.0) * k_tuned / g
        pts2 = [p for p in (tuning.Point(k, d_best) for k in kps) if not safety.check(p)]
        ms2 = ex.measure(pts2)
    _record(ctx, params, "sweeps-33hz", ex, figures="5.7, 5.8", points_off=1,
            points_d2=len(pts), points_kp2=len(pts2))
    K = np.array([p.Kp2 for p in pts2])
    i, j, E, rms = _sweep_figure(
        ctx, "fig-5-8", f"{F_55:g} Hz, D2 = {d_best:.3g} V s/rad: Kp2 swept on the virtual rig",
        K, ms2, off, r"$K_{p2}$ [V/rad]", log=False, run="sweeps-33hz")
    ctx.number("sweep_kp_E_max", E[i])
    ctx.number("sweep_kp_rms_at_E_max", rms[i])
    ctx.number("sweep_kp_Kp2_at_E_max", pts2[i].Kp2)
    ctx.number("sweep_kp_Kp2_at_rms_min", pts2[j].Kp2)
    ctx.number("sweep_kp_rms_min", rms[j])
    ctx.number("sweep_kp_E_ratio_max", E[i] / off.criteria["p_in"])
    ctx.number("sweep_kp_rms_ratio_at_E_max", rms[i] / off.rms_theta1)
    ctx.number("sweep_kp_rms_ratio_min", rms[j] / off.rms_theta1)


def noise_study(ctx, params):
    """20 seeds of the prior tuner on the virtual rig, against the twin and the model."""
    f = F_NOISE
    safety = tuning.Safety(params, f, V, delay=1)
    twin_ex = tuning_rig.SampledModelExperiment(params, f, CRITERION_NOISE, disturbance_V=V,
                                                delay=1)
    twin = tuning.tune(twin_ex, safety)
    steady = Protocol.parse("steady", amplitude=V * params.gain)
    cont = tuning.tune(tuning.ModelExperiment(params, f, steady, CRITERION_NOISE), safety)
    res = []
    for seed in tqdm.trange(SEEDS, desc="noise study", unit="seed"):
        r, off = _seed_run(params, f, CRITERION_NOISE, seed, safety)
        res.append((r.k_eff, r.d_eff, r.J, r.rms_theta1, off.rms_theta1, len(r.experiments),
                    r.rig_seconds, r.stop_reason == "converged"))
    _true_over_seeds(ctx, params, f, safety)
    a = np.array(res, dtype=float)
    names = ("k_eff", "d_eff", "J", "rms_theta1", "rms_off", "experiments", "rig_seconds",
             "converged")
    for col, name in enumerate(names):
        ctx.number(f"noise_{name}_mean", float(a[:, col].mean()))
        ctx.number(f"noise_{name}_std", float(a[:, col].std(ddof=1)))
    for name, r in (("twin", twin), ("model", cont)):
        ctx.number(f"{name}_k_eff", r.k_eff)
        ctx.number(f"{name}_d_eff", r.d_eff)
        ctx.number(f"{name}_J", r.J)
        ctx.number(f"{name}_rms_theta1", r.rms_theta1)
    ctx.number("tuned_stiffness_30hz", params.tmd.I2 * (2 * np.pi * f) ** 2)
    fig, axs = plt.subplots(2, 1, figsize=(PAGE_WIDTH_IN, 1.05 * PAGE_WIDTH_IN),
                            gridspec_kw=dict(height_ratios=(1.6, 1)))
    # the prior tuner lands many seeds on the same set: one marker per distinct set (to 3
    # significant digits), its area and its label giving how many seeds landed there
    sets = {}
    for k_eff, d_eff in a[:, :2]:
        key = (float(f"{k_eff:.3g}"), float(f"{d_eff:.3g}"))
        sets.setdefault(key, []).append((k_eff, d_eff))
    for i, (key, pts) in enumerate(sorted(sets.items(), key=lambda kv: -len(kv[1]))):
        k_eff, d_eff = np.mean(pts, axis=0)
        axs[0].plot([k_eff], [d_eff], "o", ms=4 + 2 * np.sqrt(len(pts)), mfc="none", color="C0",
                    label=f"virtual rig, {SEEDS} seeds" if i == 0 else None)
        if i == 0:
            ctx.number("noise_sets", len(sets))  # distinct tuned sets, to 3 digits
            ctx.number("noise_seeds_at_commonest_set", len(pts))
        axs[0].annotate(f"{len(pts)} seed{'s' if len(pts) > 1 else ''}", (k_eff, d_eff),
                        xytext=(0, 12), textcoords="offset points", ha="center",
                        fontsize=MIN_FONT_PT, color="C0")
    for name, r, m, c in (("sampled twin", twin, "X", "C1"),
                          ("continuous model", cont, "*", "C2")):
        axs[0].plot([r.k_eff], [r.d_eff], m, ms=10, color=c, label=name)
    axs[0].axvline(params.tmd.I2 * (2 * np.pi * f) ** 2, color="0.5", ls=":",
                   label=r"$I_2\omega^2$")
    axs[0].set_xlabel(r"$k_{eff}$ [N m/rad]")
    axs[0].set_ylabel(r"$d_{eff}$ [N m s/rad]")
    axs[0].set_yscale("log")
    axs[0].set_title(f"Tuned at {f:g} Hz on the {CRITERION_NOISE} power")
    axs[0].legend(fontsize=MIN_FONT_PT, loc="lower right")
    # the payload's rms per seed over its own controller-off rms: the bins span the values
    # with a margin (one value, or all alike, gets a +-1 % range, not matplotlib's +-0.5)
    ratio = a[:, 3] / a[:, 4]
    ctx.number("noise_rms_ratio_mean", float(ratio.mean()))
    ctx.number("noise_rms_ratio_std", float(ratio.std(ddof=1)))
    lo, hi = min(ratio.min(), 1.0), max(ratio.max(), 1.0)
    pad = max(0.1 * (hi - lo), 0.01)
    axs[1].hist(ratio, bins=np.linspace(lo - pad, hi + pad, 25), color="C0", alpha=0.8,
                label=f"tuned, {SEEDS} seeds")
    axs[1].axvline(1.0, color="k", lw=1.2, label="controller off")
    axs[1].set_xlabel(r"rms $\theta_1$ tuned / rms $\theta_1$ controller off [-]")
    axs[1].set_ylabel("seeds")
    axs[1].yaxis.set_major_locator(plt.MaxNLocator(integer=True))
    axs[1].legend(fontsize=MIN_FONT_PT, loc="upper left")
    axs[1].set_title("Payload motion over the seeds")
    fig.tight_layout()
    ctx.savefig(fig, "fig-tuning-noise", runs=[])


_SEED_RUNS: dict = {}  # (freq, criterion, seed) -> (result, controller off): run once


def _seed_run(params, f, crit, seed, safety):
    """The prior tuner on the virtual rig with `seed` (the controller off measured first),
    its sampled twin the prior; each (f, crit, seed) simulated once in the stage."""
    key = (f, crit, seed)
    if key not in _SEED_RUNS:
        with tuning_rig.RigExperiment(params, _rig(params, seed), f, crit,
                                      disturbance_V=V) as ex:
            off = ex.controller_off()
            twin = tuning_rig.SampledModelExperiment(params, f, crit, disturbance_V=V, delay=1)
            r = tuning.tune(ex, safety, method="prior", prior=twin,
                            newton=tuning.NewtonSettings.for_prior())
        _SEED_RUNS[key] = (r, off)
    return _SEED_RUNS[key]


def _true_over_seeds(ctx, params, f, safety):
    """Each criterion's seed study judged on the rig's true criterion (its linear part in
    steady state, tmd.tuning_bias): the true value at every commanded set over the true
    optimum, the experiments and rig-seconds until a set came within 1 % of it."""
    rig = VirtualRig(params, "tmd", nonideal=Nonidealities())
    for crit, n in {CRITERION_NOISE: SEEDS, **SEED_CRITERIA}.items():
        key = "J_extracted" if crit.startswith("extracted") else "J_ctrl_mean"
        best = true_optimum(params, f, disturbance_V=V, key=key, safety=safety, n=21)
        rows = []
        for seed in tqdm.trange(n, desc=f"seeds, {crit}", unit="seed"):
            r, _ = _seed_run(params, f, crit, seed, safety)
            J = true_steady_state(params, f, [m.point for m in r.experiments],
                                  disturbance_V=V, rig=rig)[key] / best[key]
            secs = np.cumsum([m.seconds for m in r.experiments])
            hit = np.flatnonzero(J >= 0.99)
            final = true_steady_state(params, f, [r.point], disturbance_V=V, rig=rig)[key][0]
            rows.append((len(r.experiments), r.rig_seconds, r.k_eff, final / best[key],
                         hit[0] + 1 if hit.size else np.nan,
                         secs[hit[0]] if hit.size else np.nan, r.stop_reason == "converged"))
        a = np.array(rows, dtype=float)
        tag = crit.replace("-", "_")
        ctx.number(f"seeds_{tag}_n", n)
        ctx.number(f"seeds_{tag}_true_opt", best[key])
        for col, name in enumerate(("experiments", "rig_seconds", "k_eff", "true_over_opt")):
            mean, std = float(a[:, col].mean()), float(a[:, col].std(ddof=1))
            ctx.number(f"seeds_{tag}_{name}_mean", mean)
            # the same sets on every seed: a spread of rounding (1e-17) is none
            ctx.number(f"seeds_{tag}_{name}_std", std if std > 1e-12 * abs(mean) else 0.0)
        reached = np.isfinite(a[:, 4])
        ctx.number(f"seeds_{tag}_within_1pct", int(reached.sum()))
        ctx.number(f"seeds_{tag}_converged", int(a[:, 6].sum()))
        for col, name in ((4, "experiments_to_1pct"), (5, "seconds_to_1pct")):
            ctx.number(f"seeds_{tag}_{name}_mean",
                       float(a[reached, col].mean()) if reached.any() else "none")
            ctx.number(f"seeds_{tag}_{name}_max",
                       float(a[reached, col].max()) if reached.any() else "none")


def drift(ctx, params):
    """A disturbance drifting from 30 to 36 Hz over a minute: the tuner, restarted from
    where it ended whenever it converges, follows it; beside it, the optimum the same
    tuner reaches at a fixed 30, 33 and 36 Hz on the same rig."""
    f0, f1, T = DRIFT

    def freq(t):
        return f0 + (f1 - f0) * np.clip(t / T, 0.0, 1.0)

    fast = dict(window=TRACK_WINDOW, settle_max=TRACK_SETTLE)
    safety = tuning.Safety(params, 0.5 * (f0 + f1), V, delay=1)
    fixed = {}
    for f in (f0, 0.5 * (f0 + f1), f1):
        with tuning_rig.RigExperiment(params, _rig(params, SEED), f, CRITERION_NOISE,
                                      disturbance_V=V, **fast) as ex:
            fixed[f] = tuning.tune(ex, tuning.Safety(params, f, V, delay=1),
                                   newton=tuning.NewtonSettings.for_rig()).k_eff
    laps = 0
    with tuning_rig.RigExperiment(params, _rig(params, SEED), freq, CRITERION_NOISE,
                                  disturbance_V=V, nominal_freq=f0, max_seconds=T + 40,
                                  **fast) as ex:
        start = None
        while ex.loop.k / params.ebox.sample_rate < T + 30:
            r = tuning.tune(ex, safety, start=start, newton=tuning.NewtonSettings.for_rig(),
                            iterations=3)
            laps += 1
            start = r.point
            if r.stop_reason not in ("converged", "iterations", "no-progress"):
                break
    _record(ctx, params, "drift-30-36hz", ex, figures="tracking", laps=laps)
    sched = ex.loop.schedule
    ts = np.array([s["sample"] for s in sched]) / params.ebox.sample_rate
    k_eff = np.array([models.effective_stiffness(params.tmd.k_rod, s["Kp2"], params.gain)
                      for s in sched])
    tt = np.linspace(0, ts[-1], 200)
    fig, ax = plt.subplots(figsize=(PAGE_WIDTH_IN, 0.6 * PAGE_WIDTH_IN))
    ax.plot(ts, k_eff, ".", ms=3, label=r"commanded $k_{eff}$ (every experiment)")
    ax.plot(tt, params.tmd.I2 * (2 * np.pi * freq(tt)) ** 2, "-", lw=1,
            label=r"$I_2\omega(t)^2$ of the disturbance")
    for f, k in fixed.items():
        t_at = T * (f - f0) / (f1 - f0)
        ax.plot([t_at], [k], "D", ms=7, mfc="none", color="k",
                label="tuned at a fixed 30, 33, 36 Hz" if f == f0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(r"$k_{eff}$ [N m/rad]")
    ax.set_title(f"Tracking a disturbance drifting {f0:g} to {f1:g} Hz over {T:g} s "
                 f"({CRITERION_NOISE} power)")
    ax.legend(fontsize=MIN_FONT_PT)
    fig.tight_layout()
    ctx.savefig(fig, "fig-tuning-drift", runs=["drift-30-36hz"])
    late = ts > T
    ctx.number("drift_laps", laps)
    ctx.number("drift_final_k_eff", float(np.median(k_eff[late])))
    ctx.number("drift_fixed_k_eff_36hz", float(fixed[f1]))
    ctx.number("drift_fixed_k_eff_30hz", float(fixed[f0]))
    ctx.number("drift_start_k_eff", float(k_eff[0]))


def comparison(ctx, params):
    """The printed law, the Newton tuner, the prior tuner (the sampled twin its prior) and
    classic extremum seeking from the same far start on the same rig (30 Hz, the total dissipation of 5.2): rig-seconds until J is
    within 1 % of the best the Newton tuner measured."""
    f = F_NOISE
    safety = tuning.Safety(params, f, V, delay=1)
    start = tuning.absorber_point(params, f, stiffness=0.6, zeta=0.1)  # far from the optimum
    laws = {}
    twin = tuning_rig.SampledModelExperiment(params, f, "total", disturbance_V=V, delay=1)
    for method in tuning.METHODS:
        with tuning_rig.RigExperiment(params, _rig(params, SEED), f, "total",
                                      disturbance_V=V) as ex:
            laws[method] = tuning.tune(
                ex, safety, method=method, start=start, iterations=15, prior=twin,
                newton=(tuning.NewtonSettings.for_prior() if method == "prior"
                        else tuning.NewtonSettings.for_rig()))
        ctx.number(f"compare_{method}_experiments", len(laws[method].experiments))
        ctx.number(f"compare_{method}_rig_seconds", laws[method].rig_seconds)
    esc = tuning_rig.esc_tune(params, _rig(params, SEED), f, "total", safety, disturbance_V=V,
                              start=start, settings=tuning_rig.ESCSettings(seconds=ESC_SECONDS))
    J_opt = max(m.J for m in laws["newton"].experiments if np.isfinite(m.J))
    ctx.number("compare_J_opt", J_opt)
    ctx.number("compare_J_start", laws["newton"].experiments[0].J)
    fig, ax = plt.subplots(figsize=(PAGE_WIDTH_IN, 0.75 * PAGE_WIDTH_IN))
    for method, r in laws.items():
        n, secs = r.to_within(J_opt)
        ctx.number(f"compare_{method}_experiments_to_1pct", n)
        ctx.number(f"compare_{method}_seconds_to_1pct", secs)
        t = np.cumsum([m.seconds for m in r.experiments])
        ax.plot(t, [m.J for m in r.experiments], ".-", ms=3, lw=0.8,
                label=f"{METHOD_WORDS.get(method, method)}, per experiment")
    esc_secs = esc.seconds_to_within(J_opt)
    ctx.number("compare_esc_seconds_to_1pct", esc_secs)
    ctx.number("compare_esc_result", (
        f"stays within 1 % after {esc_secs:.0f} rig-seconds" if esc_secs is not None else
        f"does not stay within 1 % in its {ESC_SECONDS:g} rig-seconds (its estimate ends at "
        f"{esc.J / J_opt:.4f} of the best)"))
    ax.plot(esc.trajectory["t"], esc.trajectory["J"], lw=0.8, label="extremum seeking (lock-in)")
    ax.axhline(J_opt * 0.99, color="0.4", ls=":", lw=0.8, label="1 % below the best")
    ax.set_xscale("log")
    ax.set_xlabel("rig-seconds")
    ax.set_ylabel("total dissipation over the input [-]")
    ax.set_title(f"{len(laws) + 1} tuners from one start on the virtual rig, {f:g} Hz")
    # below the axes: inside, the legend hid the model-prior tuner's climb
    ax.legend(fontsize=MIN_FONT_PT, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    fig.tight_layout()
    ctx.savefig(fig, "fig-tuning-esc", runs=[])


ISOLATION_FREQS = (30.0, 33.0)
ISOLATION_CRITERIA = ("mean", "extracted", "isolation")


def isolation(ctx, params):
    """Which criterion isolates: at 30 and 33 Hz on the virtual rig (all its
    non-idealities), the payload's rms with the controller off, tuned for the most
    dissipation (the thesis's booked power, the extracted power) and tuned for the least
    payload motion (the encoder's lock-in); beside it the sampled twin's best for
    isolation, with the rod's damping and without it (what bounds the depth)."""
    rows = {}
    for f in ISOLATION_FREQS:
        tag = f"{f:g}hz"
        safety = tuning.Safety(params, f, V, delay=1)
        for crit in ISOLATION_CRITERIA:  # at 30 Hz, mean and extracted: the seed study's
            r, off = _seed_run(params, f, crit, SEED, safety)
            rows[f, crit] = r.rms_theta1 / off.rms_theta1
            if crit == ISOLATION_CRITERIA[0]:  # the same reference in every run (one seed)
                ctx.number(f"iso_rms_off_{tag}", off.rms_theta1)
            ctx.number(f"iso_{crit}_rms_{tag}", r.rms_theta1)
            ctx.number(f"iso_{crit}_ratio_{tag}", rows[f, crit])
            ctx.number(f"iso_{crit}_stop_{tag}", r.stop_reason)
            ctx.number(f"iso_{crit}_experiments_{tag}", len(r.experiments))
            ctx.number(f"iso_{crit}_k_eff_{tag}", r.k_eff)
        for name, d2 in (("twin", None), ("twin_no_rod_damping", 0.0)):
            tw = tuning_rig.SampledModelExperiment(params, f, "isolation", disturbance_V=V,
                                                   d2=d2)
            (off,) = tw.measure([tuning.Point(0.0, 0.0)])
            r = tuning.tune(tw, safety, iterations=20)
            ctx.number(f"iso_{name}_ratio_{tag}", r.rms_theta1 / off.rms_theta1)
    fig, ax = plt.subplots(figsize=(PAGE_WIDTH_IN, 0.6 * PAGE_WIDTH_IN))
    width = 0.25
    labels = {"mean": "most booked power (4.1)", "extracted": "most extracted power",
              "isolation": "least payload motion (isolation)"}
    for n, crit in enumerate(ISOLATION_CRITERIA):
        x = np.arange(len(ISOLATION_FREQS)) + (n - 1) * width
        ax.bar(x, [rows[f, crit] for f in ISOLATION_FREQS], width, label=labels[crit])
    ax.axhline(1.0, color="k", lw=0.8, label="controller off")
    ax.axhline(0.5, color="0.5", ls=":", lw=0.8, label="half the controller-off motion")
    ax.set_xticks(np.arange(len(ISOLATION_FREQS)), [f"{f:g} Hz" for f in ISOLATION_FREQS])
    ax.set_ylabel(r"rms $\theta_1$ / controller off [-]")
    ax.set_title("Tuned on the virtual rig: what each criterion does to the payload")
    ax.legend(fontsize=MIN_FONT_PT, loc="upper right")
    ax.set_ylim(0, 1.7)
    fig.tight_layout()
    ctx.savefig(fig, "fig-tuning-isolation", runs=[])


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    _SEED_RUNS.clear()
    section55(ctx, params)
    noise_study(ctx, params)
    drift(ctx, params)
    comparison(ctx, params)
    isolation(ctx, params)



if __name__ == "__main__":
    run_stage("rig_tuning", main)
