"""Chapter 4 and 5.2: the self-tuning TMD on the model, as the thesis ran it.

Each experiment is a simulation from rest under the protocol the passive stage
chose, with the chapter-3 parameters (the inferred I2, the rod without d2) and
T = sin(2 pi f t) N m. Two update laws run on the same experiments from the
same start: the printed Gauss-Newton law (4.3-4.10, its settings of 4.2) and
the trust-region Newton maximizer of `tmd.tuning`. The criterion is (4.1),
the controller's booked power over the input power (`mean`).

- Figs 4.3, 4.5, 4.7: Kp2, D2 and J per iteration at 5, 30 and 70 Hz;
- Figs 4.4, 4.6, 4.8: theta1 with the tuned TMD and without it;
- Figs 5.2, 5.3: 5.2's simulation with the rod's damping d2 = 5e-5: tuning on
  the total energy (5.2) against the controller's part alone (5.1);
- beyond the thesis, white-noise torque on the payload: the tuner against the
  classic absorber tunings (fig-tuning-broadband).

Every set is checked by `tmd.tuning.Safety` before it is simulated: the
stiffness margin and the sampled loop with the E-box's delay of the real rig
(a transient decays to 1 % within 2 s; the parameters taken as exact),
and the amplifiers' current limit at a disturbance of half their range (the
model's 1 N m is far beyond the rig, and the criteria do not depend on the
amplitude).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

import tmd
from tmd import models, study, tuning
from tmd.simulate import discretize, simulate, tmd_matrices

from .ch3_setup import (AMPLITUDE, FREQS, chosen_protocol, published, simulation_params,
                        stage_numbers)
from .plots import MIN_FONT_PT, PAGE_WIDTH_IN
from .stage import PARAMS_DIR, Context, run_stage

ITERATIONS = 15
CRITERION = "mean"  # (4.1): the controller's booked dissipation over the input energy
FIG = {5.0: ("fig-4-3", "fig-4-4"), 30.0: ("fig-4-5", "fig-4-6"), 70.0: ("fig-4-7", "fig-4-8")}
PUBLISHED = {5.0: ("ch4.kp_5hz", "ch4.d2_5hz"), 30.0: ("ch4.kp_30hz", "ch4.d2_30hz"),
             70.0: ("ch4.kp_70hz", "ch4.d2_70hz")}
RESPONSE_PERIODS = 4  # of the disturbance, at the run's end, shown in Figs 4.4-4.8 and 5.3
F_52 = 30.0  # 5.2 states no frequency; its rms of 0.012 rad matches the 30 Hz cases of 4.3
D2_ROD = 5e-5  # N m s/rad, the rod's damping identified in 2.3.4 (5.2)
BROADBAND_V = 0.1  # V: the current check's sine at the payload's resonance, for white noise
CLASSIC_WORDS = {"den_hartog": "Den Hartog", "h2_displacement": "H2 optimum of the displacement",
                 "h2_velocity": "H2 optimum of the velocity"}
CRITERION_WORDS = {"total": "the total energy", "partial": "the controller's part"}  # 5.2, 5.1


def _safety(params, f, d2):
    """The safety of the real rig's loop (the E-box's delay, the current limit at half the
    drive), with the parameters taken as exact: here the model is the plant, so there is
    no model error to cover (the rig stages cover it)."""
    return tuning.Safety(params, f, 0.5 * params.drive_limit_V, d2=d2, I2=params.tmd.I2,
                         uncertainty=tuning.Uncertainty.none())


def _theta1(params, proto, f, point, d2, seconds):
    """theta1(t) from rest with the TMD at `point` (None: without the TMD) [rad]."""
    t, g = params.tmd, params.gain
    fs = proto.sample_rate
    if point is None:
        A, B = tmd_matrices(t.I1, t.I2, t.k1, t.d1, 0.0, 0.0)
    else:
        A, B = tmd_matrices(t.I1, t.I2, t.k1, t.d1, t.k_rod, d2, point.Kp2 * g, point.D2 * g)
    Ad, Bd = discretize(A, B, 1.0 / fs)
    n = int(round(seconds * fs))
    u = proto.amplitude * np.sin(2 * np.pi * f * (np.arange(n) + 0.5) / fs)
    return np.arange(n) / fs, simulate(Ad, Bd, u)


def _trajectory_figure(ctx, stem, f, results, pub):
    fig, axs = plt.subplots(3, 1, sharex=True, figsize=(PAGE_WIDTH_IN, 1.05 * PAGE_WIDTH_IN))
    for (name, r), style in zip(results.items(), ("o-", "s--")):
        it = np.arange(len(r.iterations))
        axs[0].plot(it, [x["Kp2"] for x in r.iterations], style, ms=3, label=name)
        axs[1].plot(it, [x["D2"] for x in r.iterations], style, ms=3, label=name)
        axs[2].plot(it, [x["J"] for x in r.iterations], style, ms=3, label=name)
    axs[0].axhline(pub[0], color="r", ls=":", lw=1, label="thesis, tuned")
    axs[1].axhline(pub[1], color="r", ls=":", lw=1, label="thesis, tuned")
    axs[0].set_ylabel(r"$K_{p2}$ [V/rad]")
    axs[1].set_ylabel(r"$D_2$ [V s/rad]")
    axs[1].set_yscale("log")
    axs[2].set_ylabel("J (4.1) [-]")
    axs[2].set_xlabel("iteration")
    axs[2].xaxis.set_major_locator(plt.MaxNLocator(integer=True))
    axs[0].set_title(f"Self-tuning at {f:g} Hz on the model: Kp2, D2 and J per iteration")
    axs[0].legend(fontsize=MIN_FONT_PT)
    fig.tight_layout()
    ctx.savefig(fig, stem)


def _steady_amplitude(x, fs, f):
    """The peak |x| over the last RESPONSE_PERIODS periods of `f` (the steady amplitude)."""
    return float(np.max(np.abs(x[-int(round(RESPONSE_PERIODS * fs / f)):])))


def _envelope(x, fs, f):
    """The running peak |x| over one period of `f` [Hz], centred (the envelope of a tone)."""
    n = max(int(np.ceil(fs / f)), 1)
    padded = np.pad(np.abs(x), (n // 2, n - 1 - n // 2), mode="edge")
    return np.lib.stride_tricks.sliding_window_view(padded, n).max(axis=1)


def _response_figure(ctx, stem, params, f, proto, t, x_none, x_tmd, rms_none, rms_tmd):
    """theta1 with the tuned TMD and without it, over the steady amplitude without it: the
    envelope over the whole run from rest, and the last periods. The model is linear, so
    the ratio does not depend on the disturbance's amplitude (the printed 1 N m moves the
    payload by radians no rig reaches; the book's Findings: the rms values without a TMD)."""
    fs = proto.sample_rate
    ref = _steady_amplitude(x_none, fs, f)
    # the envelope's window: a period of the disturbance or of the payload's own mode
    # (the transient from rest), whichever is longer
    f_slow = min(f, float(np.sqrt(params.tmd.k1 / params.tmd.I1)) / (2 * np.pi))
    ratio = rms_tmd / rms_none
    labels = ("without TMD", f"tuned TMD (Newton): rms {ratio:.3g} of that without "
              f"({20 * np.log10(ratio):+.1f} dB)")
    fig, axs = plt.subplots(2, 1, figsize=(PAGE_WIDTH_IN, 0.8 * PAGE_WIDTH_IN))
    for x, label, color in ((x_none, labels[0], "C0"), (x_tmd, labels[1], "C1")):
        axs[0].plot(t, _envelope(x, fs, f_slow) / ref, lw=1.2, color=color, label=label)
    axs[0].set_xlim(0, t[-1])
    axs[0].set_ylim(0, None)
    axs[0].set_xlabel("t [s]")
    axs[0].set_ylabel(r"envelope of $|\theta_1|$ [-]")
    axs[0].set_title(f"Payload at {f:g} Hz from rest ({proto.name} run), over its steady "
                     "amplitude without TMD")
    show = t >= t[-1] - RESPONSE_PERIODS / f
    for x, color in ((x_none, "C0"), (x_tmd, "C1")):
        axs[1].plot(1e3 * (t[show] - t[-1]), x[show] / ref, lw=1.2, color=color)
    axs[1].set_xlabel("t before the run's end [ms]")
    axs[1].set_ylabel(r"$\theta_1$ [-]")
    axs[1].set_title(f"The last {RESPONSE_PERIODS} periods")
    fig.legend(*axs[0].get_legend_handles_labels(), loc="lower center", ncol=1,
               fontsize=MIN_FONT_PT, frameon=False)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    ctx.savefig(fig, stem)


def chapter4(ctx, params, proto):
    for f in FREQS:
        tag = f"{f:g}hz"
        ex = tuning.ModelExperiment(params, f, proto, CRITERION, d2=0.0)
        safety = _safety(params, f, 0.0)
        start = tuning.default_start(params, f, safety=safety)
        results = {"printed law (4.3-4.10)": tuning.tune(ex, safety, method="thesis",
                                                          start=start, iterations=ITERATIONS),
                   "trust-region Newton": tuning.tune(ex, safety, method="newton", start=start,
                                                      iterations=ITERATIONS)}
        th, nw = results.values()
        pub = published(*PUBLISHED[f])
        _trajectory_figure(ctx, FIG[f][0], f, results, pub)
        ctx.number(f"start_Kp2_{tag}", start.Kp2)
        ctx.number(f"start_D2_{tag}", start.D2)
        for name, r in (("thesis", th), ("newton", nw)):
            ctx.number(f"{name}_Kp2_{tag}", r.point.Kp2)
            ctx.number(f"{name}_D2_{tag}", r.point.D2)
            ctx.number(f"{name}_J_{tag}", r.J)
            ctx.number(f"{name}_stop_{tag}", r.stop_reason)
            ctx.number(f"{name}_iterations_{tag}", len(r.iterations))
            ctx.number(f"{name}_experiments_{tag}", len(r.experiments))
        ctx.number(f"thesis_J_start_{tag}", th.iterations[0]["J"])
        ctx.number(f"newton_k_eff_{tag}", nw.k_eff)
        ctx.number(f"newton_d_eff_{tag}", nw.d_eff)
        # the thesis's own tuned gains, simulated here
        pk, pd = pub
        at_pub = ex.measure([tuning.Point(pk, pd)])[0]
        ctx.number(f"J_at_published_{tag}", at_pub.J)
        ctx.number(f"published_safe_{tag}", not safety.check(tuning.Point(pk, pd)))

        t, x_tmd = _theta1(params, proto, f, nw.point, 0.0, proto.duration)
        _, x_none = _theta1(params, proto, f, None, 0.0, proto.duration)
        rms_tmd, rms_none = nw.rms_theta1, ex.without_tmd()  # over the whole run
        ctx.number(f"rms_tmd_{tag}", rms_tmd)
        ctx.number(f"rms_none_{tag}", rms_none)
        ctx.number(f"reduction_{tag}", 100 * (1 - rms_tmd / rms_none))
        _response_figure(ctx, FIG[f][1], params, f, proto, t, x_none[:, 0], x_tmd[:, 0], rms_none,
                         rms_tmd)
    # 4.3: the tuned damping at 70 Hz against the passive grid's optimum of 3.3 (its 14 %)
    d_grid = stage_numbers("energy_passive")["grid_d_opt_70hz"]
    d_tuned = ctx.numbers["newton_d_eff_70hz"]
    ctx.number("damping_difference_70hz", 100 * (d_tuned - d_grid) / d_tuned)
    ctx.number("delta_kp", tuning.ThesisSettings().delta_kp)
    ctx.number("delta_d2", tuning.ThesisSettings().delta_d2)
    ctx.number("gamma_k", tuning.ThesisSettings().gamma_k)
    ctx.number("gamma_d", tuning.ThesisSettings().gamma_d)


def section52(ctx, params, proto):
    """5.2: with the rod's own damping, tuning on the total energy or on the controller's
    part alone."""
    f = F_52
    safety = _safety(params, f, D2_ROD)
    start = tuning.default_start(params, f, safety=safety)
    res = {}
    for crit in ("total", "partial"):
        ex = tuning.ModelExperiment(params, f, proto, crit, d2=D2_ROD)
        res[crit] = tuning.tune(ex, safety, method="newton", start=start, iterations=ITERATIONS)
    both = tuning.ModelExperiment(params, f, proto, "total", d2=D2_ROD)
    fig, mosaic = plt.subplot_mosaic([["J", "J"], ["K", "D"]],
                                     figsize=(PAGE_WIDTH_IN, 0.95 * PAGE_WIDTH_IN))
    axs = [mosaic["J"], mosaic["K"], mosaic["D"]]
    for crit, style, c in zip(res, ("o-", "s-"), ("C0", "C1")):
        r = res[crit]
        pts = [tuning.Point(x["Kp2"], x["D2"]) for x in r.iterations]
        m = both.measure(pts)  # both energies at each iterate
        it = np.arange(len(pts))
        axs[0].plot(it, [mm.criteria["J_total"] for mm in m], style, color=c, ms=4,
                    label=f"tuned on {CRITERION_WORDS[crit]}: total (5.2)")
        part = [mm.criteria["J_ctrl_mean"] for mm in m]
        axs[0].plot(it, part, style[0] + "--", color=c, ms=4, mfc="none",
                    label=f"tuned on {CRITERION_WORDS[crit]}: controller's part (5.1)")
        ctx.number(f"{crit}_controller_peak_iteration", int(np.argmax(part)))
        axs[1].plot(it, [p.Kp2 for p in pts], style, color=c, ms=4)
        axs[2].plot(it, [p.D2 for p in pts], style, color=c, ms=4)
        ctx.number(f"{crit}_Kp2", r.point.Kp2)
        ctx.number(f"{crit}_D2", r.point.D2)
        ctx.number(f"{crit}_iterations", len(r.iterations))
        ctx.number(f"{crit}_stop", r.stop_reason)
        # iterations until the criterion is within 1 % of its final value
        J = np.array([x["J"] for x in r.iterations])
        ctx.number(f"{crit}_iterations_to_1pct", int(np.argmax(J >= J[-1] - 0.01 * abs(J[-1]))))
    axs[0].set_ylabel("energy / input energy [-]")
    axs[0].set_title(f"5.2 at {f:g} Hz, the rod's damping $d_2$ = {D2_ROD:g} N m s/rad")
    axs[0].legend(fontsize=MIN_FONT_PT, loc="center right")
    axs[1].set_ylabel(r"$K_{p2}$ [V/rad]")
    axs[2].set_ylabel(r"$D_2$ [V s/rad]")
    axs[2].set_yscale("log")
    axs[1].set_title("the PD settings per iteration (colours as above)", loc="left")
    for ax in axs:
        ax.set_xlabel("iteration")
    fig.tight_layout()
    ctx.savefig(fig, "fig-5-2")

    fig, axs = plt.subplots(2, 1, figsize=(PAGE_WIDTH_IN, 0.8 * PAGE_WIDTH_IN), sharex=True,
                            sharey=True)
    _, x_none = _theta1(params, proto, f, None, D2_ROD, proto.duration)
    ref = _steady_amplitude(x_none[:, 0], proto.sample_rate, f)  # theta1 without the TMD
    rms_none = both.without_tmd()  # over the whole run, as the tuned rms
    for ax, crit in zip(axs, res):
        t, x = _theta1(params, proto, f, res[crit].point, D2_ROD, proto.duration)
        rms = res[crit].rms_theta1  # over the whole run, as the tuner measured it
        ctx.number(f"rms_{crit}", rms)
        show = t >= t[-1] - RESPONSE_PERIODS / f
        ms = 1e3 * (t[show] - t[-1])
        ax.plot(ms, x[show, 0] / ref, lw=1.2, label=r"payload $\theta_1$")
        ax.plot(ms, x[show, 1] / ref, lw=1.2, label=r"TMD $\theta_2$")
        rel = rms / rms_none
        ctx.number(f"rms_ratio_{crit}", rel)  # the prose's rms, relative (the amplitude is free)
        ax.set_title(f"tuned on {CRITERION_WORDS[crit]}: rms $\\theta_1$ over the run {rel:.3g} "
                     "of that without TMD", fontsize=MIN_FONT_PT + 1)
        ax.set_ylabel(r"angle / $\theta_1$ without TMD [-]", fontsize=MIN_FONT_PT)
    axs[1].set_xlabel("t before the run's end [ms]")
    axs[0].legend(fontsize=MIN_FONT_PT, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    ctx.savefig(fig, "fig-5-3")


def broadband(ctx):
    """Beyond the thesis: tuned under white-noise torque on the payload, against the
    classic absorber tunings (Den Hartog, and the H2 optima of the payload's
    displacement and velocity). White noise fixes the input power, so the largest
    share the motor extracts is the least payload velocity variance."""
    params = tmd.load_params(PARAMS_DIR)
    t, g = params.tmd, params.gain
    w1 = float(np.sqrt(t.k1 / t.I1))  # the payload's natural frequency [rad/s]
    f1 = w1 / (2 * np.pi)
    ex = tuning.WhiteNoiseExperiment(params, "extracted", d2=0.0)
    safety = tuning.Safety(params, f1, BROADBAND_V, d2=0.0,
                           uncertainty=tuning.Uncertainty.none())
    r = tuning.tune(ex, safety, start=tuning.default_start(params, f1, safety=safety))
    mu = t.I2 / t.I1
    classic = {name: (t.I2 * (f * w1) ** 2, 2 * z * t.I2 * f * w1)
               for name, (f, z) in models.classic_tunings(mu).items()}
    k_dh, d_dh = classic["den_hartog"]
    k = np.linspace(0.3, 1.6, 161) * k_dh
    d = np.geomspace(0.2, 30.0, 121) * d_dh
    K, D = np.meshgrid(k, d, indexing="ij")
    wn = study.white_noise_response(params, k_rod=t.k_rod, d2=0.0, k_act=K - t.k_rod, d_act=D)
    i_j = np.unravel_index(np.nanargmax(wn["J_extracted"]), K.shape)
    i_v = np.unravel_index(np.nanargmin(wn["var_omega1"]), K.shape)
    i_x = np.unravel_index(np.nanargmin(wn["var_theta1"]), K.shape)
    ctx.number("broadband_stop", r.stop_reason)
    ctx.number("broadband_iterations", len(r.iterations))
    ctx.number("broadband_k_eff", r.k_eff)
    ctx.number("broadband_d_eff", r.d_eff)
    ctx.number("broadband_J", r.J)
    for name, (kc, dc) in classic.items():
        ctx.number(f"broadband_{name}_k", kc)
        ctx.number(f"broadband_{name}_d", dc)
    ctx.number("broadband_grid_max_J_k", float(K[i_j]))
    ctx.number("broadband_grid_min_var_omega1_k", float(K[i_v]))
    ctx.number("broadband_grid_max_J_d", float(D[i_j]))
    ctx.number("broadband_grid_min_var_omega1_d", float(D[i_v]))
    ctx.number("broadband_grid_min_var_theta1_k", float(K[i_x]))
    ctx.number("broadband_grid_min_var_theta1_d", float(D[i_x]))
    fig, ax = plt.subplots(figsize=(PAGE_WIDTH_IN, 0.72 * PAGE_WIDTH_IN))
    cs = ax.contourf(K / k_dh, D / d_dh, wn["J_extracted"], levels=30, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="extracted power over the input power [-]")
    ax.contour(K / k_dh, D / d_dh, wn["var_theta1"] / np.nanmin(wn["var_theta1"]),
               levels=[1.01, 1.05, 1.2], colors="w", linewidths=0.7)
    for name, (kc, dc), m in zip(classic, classic.values(), ("s", "^", "v")):
        ax.plot([kc / k_dh], [dc / d_dh], m, mfc="none", mec="r", ms=9,
                label=CLASSIC_WORDS.get(name, name))
    ax.plot([r.k_eff / k_dh], [r.d_eff / d_dh], "X", color="w", mec="k", ms=10,
            label="tuned (Newton, extracted power)")
    ax.plot([K[i_x] / k_dh], [D[i_x] / d_dh], "o", color="w", mec="k", ms=6, clip_on=False,
            zorder=5,
            label=r"least var $\theta_1$ (white contours: +1, 5, 20 %)")
    ax.set_yscale("log")
    ax.set_xlabel(r"$k_{eff}$ / Den Hartog's")
    ax.set_ylabel(r"$d_{eff}$ / Den Hartog's")
    ax.set_title(f"White-noise torque on the payload (mass ratio {mu:.3f})")
    ax.legend(fontsize=MIN_FONT_PT, loc="upper right")
    fig.tight_layout()
    ctx.savefig(fig, "fig-tuning-broadband")


def main(ctx: Context) -> None:
    params = simulation_params()
    proto = chosen_protocol()
    assert proto.amplitude == AMPLITUDE
    ctx.number("protocol", proto.name)
    chapter4(ctx, params, proto)
    section52(ctx, params, proto)
    broadband(ctx)


if __name__ == "__main__":
    run_stage("ch4_tuning", main)
