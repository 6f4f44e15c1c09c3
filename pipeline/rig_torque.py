"""Chapters 2.1.3 and 3.5: stiffness and torque from recorded runs.

Fig. 2.5 (the angle-torque test and its line fit, K_rod), Fig. 3.17 (static
torque: force sensor against current), Figs 3.19 and 3.20 (dynamic torque:
force-sensor torque over current torque under noise to 500 and 1000 Hz, the
+-0.5 dB band), Fig. 3.21 (the amplifier's and the encoder's FRFs).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

import tmd
from tmd import identify, runs

from .plots import bode_axes, bode_curve, mark_frequencies
from .rig_runs import RUNS, TORQUE_BANDWIDTHS
from .stage import PARAMS_DIR, Context, run_stage

TORQUE_ACCURACY_DB = 0.5  # the required accuracy, 5 % (3.5.2)
F_MIN = 5.0  # Hz: the band is counted from above the force sensor's AC coupling


def _load(ctx, name):
    rec = runs.load_run(ctx.add_input(RUNS / f"{name}.h5"))
    if rec.run.aborted:
        raise runs.RunFileError(f"{rec.path}: the run was aborted ({rec.run.reason})")
    return rec


def stiffness(ctx, params):
    rec = _load(ctx, "static-stiffness")
    fit = identify.stiffness_fit(rec.run, params)
    ctx.number("k_rod_fit", fit["k_rod"])
    ctx.number("k_rod_fit_max_angle", fit["max_angle"])
    ctx.number("k_rod_fit_max_torque", fit["max_torque"])
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(fit["angle"], fit["torque"], ".", ms=1, color="C1", label="recorded (virtual rig)")
    a = np.array([-fit["max_angle"], fit["max_angle"]])
    ax.plot(a, fit["k_rod"] * a + fit["offset"], color="C0",
            label=f"line fit: $K_{{rod}}$ = {fit['k_rod']:.4f} N m/rad")
    ax.set_xlabel(r"angle $\theta_1$ [rad] ($\theta_2$ held)")
    ax.set_ylabel("torque from the force sensor [N m]")
    ax.set_title("Angle-torque test of the rod")
    ax.legend()
    ctx.savefig(fig, "fig-2-5", runs=["static-stiffness"])


def static_torque(ctx, params):
    rec = _load(ctx, "static-torque")
    run = rec.run
    fit = identify.static_torque_fit(run, params)
    slope, tau_f, tau_c = fit["force_over_current"], fit["force"], fit["current"]
    ctx.number("static_force_over_current", slope)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(run.dac[:, 1], tau_f, ".", ms=1, color="C1", label="force sensor")
    ax.plot(run.dac[:, 1], tau_c, ".", ms=1, color="C0", label="current (shunt)")
    ax.set_xlabel("DAC 2 [V]")
    ax.set_ylabel("torque [N m]")
    ax.set_title(f"Static torque, TMD mass held: force over current = {slope:.4f}")
    ax.legend(markerscale=10)
    ctx.savefig(fig, "fig-3-17", runs=["static-torque"])


def dynamic_torque(ctx, params):
    for bw, stem in zip(TORQUE_BANDWIDTHS, ("fig-3-19", "fig-3-20")):
        rec = _load(ctx, f"torque-{bw:g}hz")
        F = identify.torque_frfs(rec.run, params, rec.experiment["nperseg"])
        fo = F["force_over_current"]
        tag = f"{bw:g}hz"
        limit = identify.band_limit(fo, TORQUE_ACCURACY_DB, F_MIN)
        ctx.number(f"torque_band_limit_{tag}", limit)
        band = (fo.f_hz > 200) & (fo.f_hz < min(bw, 900))
        ctx.number(f"force_resonance_{tag}", float(fo.f_hz[band][np.argmax(np.abs(fo.H[band]))]))
        low = fo.f_hz > 0
        ctx.number(f"force_ac_corner_{tag}",
                   float(np.interp(-3.0, fo.mag_db[low][:40], fo.f_hz[low][:40])))
        sel = (fo.f_hz >= 0.25) & (fo.f_hz <= bw)
        fig, ax_m, ax_p = bode_axes(f"Torque from the force sensor over torque from the current, "
                                    f"noise to {bw:g} Hz")
        bode_curve(ax_m, ax_p, fo.f_hz[sel], fo.H[sel], color="C1", lw=0.8,
                   label="recorded (virtual rig)")
        for sign in (1, -1):
            ax_m.axhline(sign * TORQUE_ACCURACY_DB, color="k", lw=0.6, ls=":")
        mark_frequencies((ax_m, ax_p), {"within 0.5 dB to": limit})
        ax_m.set_ylim(-10, 20)
        ax_m.legend(loc="upper left")
        ctx.savefig(fig, stem, runs=[f"torque-{bw:g}hz"])
        if bw == TORQUE_BANDWIDTHS[-1]:  # the widest excitation shows the most
            amp, enc = F["amplifier"], F["encoder"]
            gain0 = np.abs(amp.H[(amp.f_hz > 1) & (amp.f_hz < 10)]).mean()
            flat = np.abs(20 * np.log10(np.abs(amp.H) / gain0)) <= TORQUE_ACCURACY_DB
            start = np.searchsorted(amp.f_hz, 1.0)
            bad = np.flatnonzero(~flat[start:])
            ctx.number("amplifier_gain_V_per_V", float(gain0))
            ctx.number("amplifier_flat_to_hz",
                       float(amp.f_hz[start + bad[0] - 1] if bad.size else amp.f_hz[-1]))
            ctx.number("encoder_frf_coherence_limit_hz", identify.coherence_limit(enc, 20.0))
            hi = (enc.f_hz > 600) & (enc.f_hz < 1000)
            ctx.number("encoder_frf_resonance_hz",
                       float(enc.f_hz[hi][np.argmax(np.abs(enc.H[hi] * enc.f_hz[hi] ** 2))]))
            fig, axs = plt.subplots(2, 1, figsize=(6.4, 6.0))
            keep = (amp.f_hz >= 1) & (amp.f_hz <= 1000)
            axs[0].semilogx(amp.f_hz[keep], amp.mag_db[keep], color="C1", lw=0.8)
            g_db = 20 * np.log10(gain0)
            axs[0].set_ylim(g_db - 3, g_db + 3)
            axs[0].set_title("(a) amplifier: shunt voltage over DAC 2")
            axs[0].set_ylabel("magnitude [dB] (V/V)")
            axs[1].semilogx(enc.f_hz[keep], enc.mag_db[keep], color="C1", lw=0.8)
            axs[1].set_title("(b) encoder: theta2 over shunt voltage")
            axs[1].set_ylabel("magnitude [dB] (rad/V)")
            axs[1].set_xlabel("frequency [Hz]")
            fig.tight_layout()
            ctx.savefig(fig, "fig-3-21", runs=[f"torque-{bw:g}hz"])


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    stiffness(ctx, params)
    static_torque(ctx, params)
    dynamic_torque(ctx, params)


if __name__ == "__main__":
    run_stage("rig_torque", main)
