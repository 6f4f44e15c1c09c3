"""The criterion measured at the rig against the rig's true one (fig-tuning-bias).

On the virtual rig with all its non-idealities, at 30 and 33 Hz, Kp2 is swept at the
D2 of the sampled twin's most booked power (4.1); each window's criterion is
computed twice: as the rig measures it (`tmd.tuning_rig.RigExperiment`: the
disturbance torque from the commanded voltage, the velocities from the encoders) and
from the simulation's true states and torques (`tmd.tuning_bias`), with the measured
one corrected by the identified actuator lead and encoder resonance beside them.
Where each peaks, the payload's rms there, and where the prior tuner lands on the
measured and on the corrected criterion, with the true criterion at its set.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

import tmd
from tmd import models, tuning, tuning_rig
from tmd.tuning_bias import RecordingRig, bias_sweep, peak, true_optimum, true_steady_state
from tmd.virtual import Nonidealities

from .plots import MIN_FONT_PT, PAGE_WIDTH_IN
from .stage import PARAMS_DIR, Context, run_stage

SEED = 1
V = 1.5  # disturbance on DAC 1 [V], as rig_tuning
FREQS = (30.0, 33.0)
KP_SWEEP = (0.6, 1.5, 16)  # times the tuned stiffness, as k_eff
SERIES = (("true.J_ctrl_mean", "true (the rig's states)", "k", "-"),
          ("measured.J_ctrl_mean", "measured (sensors, actuator)", "C3", "--"),
          ("measured.J_ctrl_mean_corrected", "measured, corrected", "C0", ":"))


def _rig(params):
    return RecordingRig(params, "tmd", nonideal=Nonidealities(), seed=SEED)


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    g, t = params.gain, params.tmd
    fig, axs = plt.subplots(2, len(FREQS), figsize=(PAGE_WIDTH_IN, 0.9 * PAGE_WIDTH_IN),
                            sharex=True, gridspec_kw=dict(height_ratios=(1.4, 1)))
    for col, f in enumerate(FREQS):
        tag = f"{f:g}hz"
        safety = tuning.Safety(params, f, V, delay=1)
        k_tuned = t.I2 * (2 * np.pi * f) ** 2
        twin = tuning_rig.SampledModelExperiment(params, f, "mean", disturbance_V=V)
        d2 = tuning.tune(twin, safety).point.D2
        lo, hi, n = KP_SWEEP
        share = np.linspace(lo, hi, n)
        kp0 = float(models.kp_for_stiffness(k_tuned, t.k_rod, g))
        pts = [tuning.Point(kp0 + (s - 1.0) * k_tuned / g, d2) for s in share]
        keep = [not safety.check(p) for p in pts]
        pts, share = [p for p, k in zip(pts, keep) if k], share[keep]
        sw = bias_sweep(params, _rig(params), f, pts, disturbance_V=V)
        ctx.number(f"D2_{tag}", d2)
        ctx.number(f"rms_off_{tag}", sw["off.true_rms"])
        for key, name in (("true.J_ctrl_mean", "true"), ("measured.J_ctrl_mean", "measured"),
                          ("measured.J_ctrl_mean_corrected", "corrected")):
            s_pk, i = peak(share, sw[key])
            ctx.number(f"{name}_peak_stiffness_{tag}", s_pk)
            ctx.number(f"{name}_peak_J_{tag}", float(sw[key][i]))
            ctx.number(f"{name}_peak_true_J_{tag}", float(sw["true.J_ctrl_mean"][i]))
            ctx.number(f"{name}_peak_rms_ratio_{tag}",
                       float(sw["true.rms_theta1"][i] / sw["off.true_rms"]))
        ctx.number(f"measured_over_true_at_peak_{tag}",
                   float(sw["measured.J_ctrl_mean"][np.argmax(sw["true.J_ctrl_mean"])]
                         / np.max(sw["true.J_ctrl_mean"])))
        ctx.number(f"corrected_over_true_at_peak_{tag}",
                   float(sw["measured.J_ctrl_mean_corrected"][np.argmax(sw["true.J_ctrl_mean"])]
                         / np.max(sw["true.J_ctrl_mean"])))
        # the prior tuner on the measured and on the corrected criterion
        landed = {}
        for crit in ("mean", "mean-corrected"):
            with tuning_rig.RigExperiment(params, _rig(params), f, crit, disturbance_V=V,
                                          max_seconds=120.0) as ex:
                prior = tuning_rig.SampledModelExperiment(params, f, crit, disturbance_V=V)
                r = tuning.tune(ex, safety, method="prior", prior=prior,
                                newton=tuning.NewtonSettings.for_prior())
            landed[crit] = r
            name = "tuned_measured" if crit == "mean" else "tuned_corrected"
            ctx.number(f"{name}_stiffness_{tag}", r.k_eff / k_tuned)
            ctx.number(f"{name}_D2_{tag}", r.point.D2)
            ctx.number(f"{name}_experiments_{tag}", len(r.experiments))
        at = bias_sweep(params, _rig(params), f, [r.point for r in landed.values()],
                        disturbance_V=V)
        # the true optimum over Kp2 and D2 (the rig's linear part in steady state), and how
        # close each tuner's true criterion comes to it
        best = true_optimum(params, f, disturbance_V=V, safety=safety)
        ctx.number(f"true_opt_J_{tag}", best["J_ctrl_mean"])
        ctx.number(f"true_opt_stiffness_{tag}", best["stiffness"])
        ctx.number(f"true_opt_D2_{tag}", best["D2"])
        off = true_steady_state(params, f, [tuning.Point(0.0, 0.0)], disturbance_V=V)
        ctx.number(f"true_opt_rms_ratio_{tag}",
                   best["rms_theta1"] / float(off["rms_theta1"][0]))
        steady = true_steady_state(params, f, [r.point for r in landed.values()],
                                   disturbance_V=V)["J_ctrl_mean"]
        for n_, name in enumerate(("tuned_measured", "tuned_corrected")):
            ctx.number(f"{name}_true_J_{tag}", float(at["true.J_ctrl_mean"][n_]))
            ctx.number(f"{name}_over_true_opt_{tag}", float(steady[n_]) / best["J_ctrl_mean"])
            ctx.number(f"{name}_rms_ratio_{tag}",
                       float(at["true.rms_theta1"][n_] / at["off.true_rms"]))
        ax, bx = axs[0, col], axs[1, col]
        for n_, (crit, r) in enumerate(landed.items()):
            ax.plot([r.k_eff / k_tuned], [at["true.J_ctrl_mean"][n_]], "v^"[n_], ms=7,
                    color="C3" if crit == "mean" else "C0", mfc="none", mew=1.4,
                    label=f"tuner on the {'measured' if crit == 'mean' else 'corrected'} "
                          "criterion (its true value)")
        for key, label, color, ls in SERIES:
            ax.plot(share, sw[key], ls, color=color, lw=1.2, marker="o", ms=2.5, label=label)
            s_pk, _ = peak(share, sw[key])
            ax.axvline(s_pk, color=color, ls=ls, lw=0.8)
            bx.axvline(s_pk, color=color, ls=ls, lw=0.8)
        bx.plot(share, sw["true.rms_theta1"] / sw["off.true_rms"], "-", color="C2", marker="s",
                ms=2.5, label=r"rms $\theta_1$ (true)")
        bx.axhline(1.0, color="0.4", lw=0.8, label="controller off")
        ax.set_title(f"{f:g} Hz, $D_2$ = {d2:.3g} V s/rad", fontsize=MIN_FONT_PT + 1)
        ax.set_ylabel("booked power / input (4.1) [-]" if col == 0 else "")
        bx.set_ylabel(r"rms $\theta_1$ / off [-]" if col == 0 else "")
        bx.set_xlabel(r"$k_{eff}$ / $I_2\omega^2$ [-]")
        for a_ in (ax, bx):
            a_.tick_params(labelsize=MIN_FONT_PT)
    handles = [h for a_ in (axs[0, 0], axs[1, 0]) for h in a_.get_legend_handles_labels()[0]]
    fig.legend(handles=handles, fontsize=MIN_FONT_PT, loc="lower center", ncol=2,
               frameon=False)
    fig.suptitle("Virtual rig, all non-idealities: the criterion true, measured, corrected "
                 "(vertical lines: the peaks)", fontsize=MIN_FONT_PT + 1)
    fig.tight_layout(rect=(0, 0.17, 1, 1))
    ctx.savefig(fig, "fig-tuning-bias", runs=[])


if __name__ == "__main__":
    run_stage("rig_bias", main)
