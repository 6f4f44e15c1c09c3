"""Chapters 2 and 5: the FRFs identified from recorded runs, against the models.

Figs 2.6-2.8 (PATO: the plant by the two-point method), 2.17-2.19 (TMD
configuration: the process sensitivity) and 5.5-5.6 (with Kp2 = -5 V/rad),
each from its run under data/runs, beside the parametric model. The
resonances and anti-resonances are read off the identified FRFs.
"""

from __future__ import annotations

import numpy as np

import control as ct

import tmd
from tmd import identify, models, runs

from .plots import MIN_FONT_PT, bode_axes, bode_curve, mark_frequencies
from .rig_runs import RUNS
from .stage import PARAMS_DIR, Context, run_stage

FIGURES = {
    # run, figure, FRF key, title, model (setup, output row or "tr")
    "fig-2-6": ("frf-pato", "theta1_over_u", r"PATO: $\theta_1/U$ [rad/V], two-point", ("pato", 0)),
    "fig-2-7": ("frf-pato", "theta2_over_u", r"PATO: $\theta_2/U$ [rad/V], two-point", ("pato", 1)),
    "fig-2-8": ("frf-pato", "theta2_over_theta1", r"PATO: $\theta_2/\theta_1$", ("pato", "tr")),
    "fig-2-17": ("frf-tmd", "theta1_over_U", r"TMD configuration: $\theta_1/U$ [rad/V]",
                 ("tmd", 0)),
    "fig-2-18": ("frf-tmd", "theta2_over_U", r"TMD configuration: $\theta_2/U$ [rad/V]",
                 ("tmd", 1)),
    "fig-2-19": ("frf-tmd", "theta2_over_theta1", r"TMD configuration: $\theta_2/\theta_1$",
                 ("tmd", "tr")),
    "fig-5-5": ("frf-tmd-kp-5", "theta1_over_U", r"$K_{p2}$ = -5 V/rad: $\theta_1/U$ [rad/V]",
                ("active", 0)),
    "fig-5-6": ("frf-tmd-kp-5", "theta2_over_U", r"$K_{p2}$ = -5 V/rad: $\theta_2/U$ [rad/V]",
                ("active", 1)),
}


def _model(params, setup, row, f_hz, controller):
    """The continuous parametric model the thesis compares with."""
    w = 2 * np.pi * f_hz
    if setup == "pato":
        H = ct.frequency_response(models.pato_system(params), w).complex
    else:
        # the payload's spring and damper are its PD controller (2.30, 2.31)
        g = params.gain
        p = params.replace("tmd", k1=controller["K1"] * g, d1=controller["D1"] * g)
        sys = (models.tmd_system(p) if setup == "tmd"
               else models.active_tmd_system(p, controller["Kp2"], controller["D2"]))
        H = ct.frequency_response(sys, w).complex
    return H[1, 0] / H[0, 0] if row == "tr" else H[row, 0]


def _peak(f, H, lo, hi, lowest=False):
    """Frequency of the largest (or smallest) |H| in [lo, hi], refined by a parabola
    through the three lines around it (in dB)."""
    band = np.flatnonzero((f >= lo) & (f <= hi))
    db = 20 * np.log10(np.abs(H[band]))
    i = int(np.argmin(db) if lowest else np.argmax(db))
    if 0 < i < band.size - 1:
        a, b, c = db[i - 1], db[i], db[i + 1]
        denom = a - 2 * b + c
        shift = 0.5 * (a - c) / denom if denom != 0 else 0.0
        return float(f[band[i]] + shift * (f[1] - f[0]))
    return float(f[band[i]])


def _worst_deviation(f, H, model, lo, hi):
    """Frequency in [lo, hi] where the recording departs most from the model."""
    band = (f >= lo) & (f <= hi)
    err = np.abs(20 * np.log10(np.abs(H[band] / model[band])))
    return float(f[band][np.argmax(err)])


def payload(ctx, params, frfs):
    """Figs 2.12 (the plant H by the two-point method) and 2.14 (the process
    sensitivity under the PD and under the lead-lag filter)."""
    pd, ll = frfs["frf-payload-pd"], frfs["frf-payload-leadlag"]
    f = pd["theta1_over_u"].f_hz
    band = (f >= 1.0) & (f <= 1000.0)
    w = 2 * np.pi * f[band]
    H_model = ct.frequency_response(models.payload_plant(params), w).complex.ravel()
    H = pd["theta1_over_u"].H[band]
    ctx.number("payload_H_10hz_db", float(np.interp(10.0, f[band], 20 * np.log10(np.abs(H)))))
    ratio_db = 20 * np.log10(np.abs(H / H_model))
    above = np.flatnonzero((f[band] > 20) & (ratio_db >= 3.0))
    ctx.number("payload_ps_zero_hz", float(f[band][above[0]]) if above.size else float("nan"))
    fig, ax_m, ax_p = bode_axes(r"Payload plant $H = \theta_1/u$ [rad/V], two-point")
    bode_curve(ax_m, ax_p, f[band], H, label="recorded (virtual rig)", color="C1", lw=0.8)
    bode_curve(ax_m, ax_p, f[band], H_model, label="model (2.23)", color="C0")
    mark_frequencies((ax_m, ax_p), {"10 Hz": 10.0})
    ax_m.legend(loc="lower left", fontsize=MIN_FONT_PT)
    ctx.savefig(fig, "fig-2-12", runs=["frf-payload-pd"])

    p = params.payload
    lead = np.degrees(np.arctan2(p.D1 * 2 * np.pi * p.f0, p.K1))
    ll_model = models.leadlag(p.K1, models.leadlag_zero_for_phase(lead, p.f0, p.leadlag_pole),
                              p.leadlag_pole)
    fig, ax_m, ax_p = bode_axes(r"Payload process sensitivity $\theta_1/U$ [rad/V]")
    for (name, rec, ctl), color in zip((("PD", pd, None), ("lead-lag", ll, ll_model)),
                                       (("C1", "C0"), ("C3", "C2"))):
        model = ct.frequency_response(models.payload_process_sensitivity(params, ctl),
                                      w).complex.ravel()
        bode_curve(ax_m, ax_p, f[band], rec["theta1_over_U"].H[band], color=color[0], lw=0.8,
                   label=f"recorded, {name}")
        bode_curve(ax_m, ax_p, f[band], model, color=color[1], label=f"model (2.32), {name}")
    ax_m.legend(loc="lower left", fontsize=MIN_FONT_PT)
    ctx.savefig(fig, "fig-2-14", runs=["frf-payload-pd", "frf-payload-leadlag"])


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    frfs, controllers = {}, {}
    for name in sorted({v[0] for v in FIGURES.values()} | {"frf-payload-pd", "frf-payload-leadlag"}):
        rec = runs.load_run(ctx.add_input(RUNS / f"{name}.h5"))
        if rec.run.aborted:
            raise runs.RunFileError(f"{rec.path}: the run was aborted ({rec.run.reason})")
        frfs[name] = identify.frfs_from_run(rec.run, rec.experiment["nperseg"])
        controllers[name] = rec.controller

    f = frfs["frf-pato"]["theta1_over_u"].f_hz
    pato = frfs["frf-pato"]
    ctx.number("pato_res_measured_hz", _peak(f, pato["theta1_over_u"].H, 45, 80))
    ctx.number("pato_antires_measured_hz", _peak(f, pato["theta1_over_u"].H, 30, 55, lowest=True))
    t = frfs["frf-tmd"]
    ctx.number("tmd_res1_measured_hz", _peak(f, t["theta1_over_U"].H, 5, 20))
    ctx.number("tmd_res2_measured_hz", _peak(f, t["theta1_over_U"].H, 53, 80))
    ctx.number("tmd_antires_measured_hz", _peak(f, t["theta1_over_U"].H, 40, 54, lowest=True))
    ctx.number("tmd_transmissibility_peak_hz", _peak(f, t["theta2_over_theta1"].H, 40, 70))
    a = frfs["frf-tmd-kp-5"]
    ctx.number("kp5_res_measured_hz", _peak(f, a["theta1_over_U"].H, 40, 80))
    ctx.number("kp5_antires_measured_hz", _peak(f, a["theta1_over_U"].H, 25, 50, lowest=True))
    ctx.number("kp5_model_antires_hz",
               float(models.antiresonance_hz(models.effective_stiffness(
                   params.tmd.k_rod, -5.0, params.gain), params.tmd.I2)))

    ctx.number("pato_coherence_limit_hz", identify.coherence_limit(pato["theta1_over_u"]))
    ctx.number("tmd_coherence_limit_hz", identify.coherence_limit(t["theta1_over_U"]))
    ctx.number("kp5_coherence_limit_hz", identify.coherence_limit(a["theta1_over_U"]))
    model = _model(params, "pato", 0, f[1:], controllers["frf-pato"])
    ctx.number("pato_encoder_resonance_hz",
               _worst_deviation(f[1:], pato["theta1_over_u"].H[1:], model, 600, 1000))

    payload(ctx, params, frfs)

    band = (f >= 1.0) & (f <= 1000.0)
    for stem, (run, key, title, (setup, row)) in FIGURES.items():
        frf = frfs[run][key]
        fig, ax_m, ax_p = bode_axes(title)
        bode_curve(ax_m, ax_p, f[band], frf.H[band], label="recorded (virtual rig)", color="C1",
                   lw=0.8)
        bode_curve(ax_m, ax_p, f[band], _model(params, setup, row, f[band], controllers[run]),
                   label="parametric model", color="C0")
        mark_frequencies((ax_m, ax_p), {"SNR limit of the thesis": 150.0})
        ax_m.legend(loc="lower left", fontsize=MIN_FONT_PT)
        ctx.savefig(fig, stem, runs=[run])


if __name__ == "__main__":
    run_stage("rig_frf", main)
