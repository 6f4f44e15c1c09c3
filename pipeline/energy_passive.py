"""Chapter 3 (3.2, 3.3) and appendix A: energy dissipation of the passive TMD.

1. The protocol: the steady state gives J -> 1 at d2 -> 0 (book, Findings: the steady state has no finite optimum),
   so the thesis's finite optima come from its time-domain protocol. From the
   family "from rest, run T seconds, means over the whole run" the run length
   that best reproduces all published grid optima at once is chosen.
2. With it: J and dJ/dK_rod over K_rod (Figs 3.2-3.4), J over d2 (3.5-3.7),
   the grids of J and rms theta1 (3.9-3.12, A.1, A.2), each beside the steady
   state, and how the optima move with the protocol.
3. Maximal J against minimal rms theta1, under the harmonic disturbance and
   under white noise (book, Findings: white noise and the classic tunings).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from tmd import models, study
from tmd.simulate import Protocol

from .ch3_setup import AMPLITUDE, FREQS, published, simulation_params
from .plots import (PAGE_WIDTH_IN, RELATIVE_LABEL, map_panel, mark_point, plain_log_ticks,
                    relative_db)
from .stage import Context, run_stage

# Grid ranges (3.3.1): stated for 5 Hz; for 30 and 70 Hz the thesis says only that
# they differ, so they are taken around its optima.
K_RANGE = {5.0: (2e-3, 3e-3), 30.0: (0.065, 0.11), 70.0: (0.36, 0.60)}
D_RANGE = {5.0: (1e-7, 1e-4), 30.0: (1e-7, 1e-4), 70.0: (1e-7, 1e-3)}
# The grids' damping axes: the thesis's range in logspace(-7, -4, 80), whose point 35 is
# its published 5 Hz optimum (book, report: forensics); at 70 Hz one decade more at about
# the same spacing.
D_POINTS = {5.0: 80, 30.0: 80, 70.0: 107}
GRID_N = 121
SEARCH_N = 61
GRADIENT_STEP = 1e-7  # perturbation of K_rod and d2 (3.5, 3.6, 3.8, 3.9)
RUN_LENGTHS = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 7.0, 10.0, 15.0, 20.0, 30.0)
# What the protocol is fitted to: the published optimum of each frequency.
TARGETS = {
    5.0: ("ch3.grid_k_opt_5hz", "ch3.grid_d_opt_5hz", "ch3.grid_J_max_5hz"),
    30.0: ("ch3.grid_k_opt_30hz", "ch3.grid_d_opt_30hz", "ch3.J_d2_30hz"),
    70.0: ("A.k_rod_opt_70hz", "A.d2_opt_70hz", "ch3.J_krod_70hz"),
}
FIG = {5.0: ("fig-3-2", "fig-3-5", "fig-3-9", "fig-3-10"),
       30.0: ("fig-3-3", "fig-3-6", "fig-3-11", "fig-3-12"),
       70.0: ("fig-3-4", "fig-3-7", "fig-A-1", "fig-A-2")}
CORNER_5HZ = (0.002, 1e-6)  # the (K_rod, d2) the thesis compares the 5 Hz optimum with


def _axes(f, n):
    return (study.log_axis(*K_RANGE[f], n, "k_rod"), study.log_axis(*D_RANGE[f], n, "d2"))


def _score(optimum, target):
    k, d, J = target
    return (np.log(optimum["k_rod"] / k) ** 2 + np.log(optimum["d2"] / d) ** 2
            + ((optimum["J"] - J) / J) ** 2)


def search_protocol(ctx, params):
    """Pick the run length whose grid optima are closest to the published ones."""
    targets = {f: published(*ids) for f, ids in TARGETS.items()}
    rows = []
    for T in RUN_LENGTHS:
        proto = Protocol.parse(f"rest-{T:g}s", amplitude=AMPLITUDE)
        optima = {f: study.passive_study(params, f, proto, *_axes(f, SEARCH_N)).optimum()
                  for f in FREQS}
        score = float(np.mean([_score(optima[f], targets[f]) for f in FREQS]))
        rows.append((T, score, optima))
    best = min(rows, key=lambda r: r[1])
    ctx.number("protocol", f"rest-{best[0]:g}s")
    ctx.number("protocol_run_length_s", best[0])
    ctx.number("protocol_score", best[1])
    ctx.number("protocol_search", {f"{T:g}": s for T, s, _ in rows})

    fig, axs = plt.subplots(3, 1, sharex=True, figsize=(PAGE_WIDTH_IN, 7.6))
    for i, (key, label) in enumerate((("k_rod", "optimal $K_{rod}$ / published"),
                                      ("d2", "optimal $d_2$ / published"),
                                      ("J", "$J_{max}$ / published"))):
        ratios = []
        for f, color in zip(FREQS, ("C0", "C1", "C2")):
            ref = targets[f][i]
            ratios += [r[2][f][key] / ref for r in rows]
            axs[i].plot([r[0] for r in rows], [r[2][f][key] / ref for r in rows], "o-",
                        color=color, label=f"{f:g} Hz", ms=3)
        axs[i].axhline(1.0, color="k", lw=0.8)
        axs[i].axvline(best[0], color="0.4", ls="--", lw=0.8)
        axs[i].set_ylabel(label)
        # plain tick labels (0.2, 0.5, 1): a log axis only where the ratios span a factor 3
        if max(ratios) / min(ratios) > 3:
            axs[i].set_yscale("log")
            plain_log_ticks(axs[i].yaxis)
    axs[0].set_title("Grid optima against the run length (from rest, means over the run)")
    axs[0].legend()
    axs[-1].set_xscale("log")
    plain_log_ticks(axs[-1].xaxis)
    axs[-1].set_xlabel("run length [s]")
    ctx.savefig(fig, "fig-3-protocol")
    return Protocol.parse(ctx.numbers["protocol"], amplitude=AMPLITUDE)


def _sweep(ctx, params, proto, steady, f, name, axis, fixed, stem, xlabel, ylabel, title, eq):
    """J and its perturbation gradient along one parameter (the thesis's equation `eq`),
    beside the steady state."""
    J, dJ = study.perturbation_sweep(params, f, proto, name, axis, GRADIENT_STEP, **fixed)
    J_steady, _ = study.perturbation_sweep(params, f, steady, name, axis, GRADIENT_STEP, **fixed)
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(PAGE_WIDTH_IN, 5.4))
    a1.plot(axis, J, label=f"protocol {proto.name}")
    a1.plot(axis, J_steady, "--", label="steady state")
    a1.set_ylabel("J [-]")
    a1.set_title(title)
    a1.legend()
    a2.plot(axis, dJ, label=f"perturbation gradient {eq}, step {GRADIENT_STEP:g}")
    a2.axhline(0.0, color="k", lw=0.8)
    a2.set_ylabel(ylabel)
    a2.set_xlabel(xlabel)
    a2.legend()
    return fig, J, dJ


def sweeps(ctx, params, proto, steady, f, grid):
    """1-D sweeps through the grid optimum with perturbation gradients (3.2-3.7)."""
    opt = grid.optimum()
    tag = f"{f:g}hz"
    k = study.log_axis(*K_RANGE[f], 400, "k_rod")
    fig, J, dJ = _sweep(ctx, params, proto, steady, f, "k_rod", k, {"d2": opt["d2"]}, FIG[f][0],
                        r"$K_{rod}$ [N m/rad]", r"$\partial J/\partial K_{rod}$ [rad/(N m)]",
                        f"J over $K_{{rod}}$ at {f:g} Hz, $d_2$ = {opt['d2']:.3g} N m s/rad",
                        "(3.5)")
    ctx.savefig(fig, FIG[f][0])
    i = int(np.argmax(J))
    ctx.number(f"sweep_k_opt_{tag}", k[i])
    ctx.number(f"sweep_k_J_{tag}", J[i])
    crossings = k[:-1][(np.sign(dJ[:-1]) > 0) & (np.sign(dJ[1:]) <= 0)]
    ctx.number(f"sweep_k_maxima_{tag}", crossings.tolist())

    d = study.log_axis(*D_RANGE[f], 400, "d2")
    fig, J, dJ = _sweep(ctx, params, proto, steady, f, "d2", d, {"k_rod": opt["k_rod"]},
                        FIG[f][1], r"$d_2$ [N m s/rad]", r"$\partial J/\partial d_2$ [rad s/(N m)]",
                        f"J over $d_2$ at {f:g} Hz, $K_{{rod}}$ = {opt['k_rod']:.4g} N m/rad",
                        "(3.8)")
    fig.axes[0].set_xscale("log")
    fig.axes[1].set_yscale("symlog", linthresh=1e2)
    ctx.savefig(fig, FIG[f][1])
    i = int(np.argmax(J))
    ctx.number(f"sweep_d_opt_{tag}", d[i])
    ctx.number(f"sweep_d_J_{tag}", J[i])


def grids(ctx, params, proto, steady, f):
    k = study.log_axis(*K_RANGE[f], GRID_N, "k_rod")
    d = study.log_axis(*D_RANGE[f], D_POINTS[f], "d2")
    g = study.passive_study(params, f, proto, k, d)
    s = study.passive_study(params, f, steady, k, d)
    tag = f"{f:g}hz"
    opt, low = g.optimum(), g.min_rms()
    ctx.number(f"grid_k_opt_{tag}", opt["k_rod"])
    ctx.number(f"grid_d_opt_{tag}", opt["d2"])
    ctx.number(f"grid_J_max_{tag}", opt["J"])
    ctx.number(f"grid_rms_at_Jmax_{tag}", opt["rms_theta1"])
    ctx.number(f"grid_k_min_rms_{tag}", low["k_rod"])
    ctx.number(f"grid_d_min_rms_{tag}", low["d2"])
    ctx.number(f"grid_rms_min_{tag}", low["rms_theta1"])
    ctx.number(f"rms_none_{tag}", g.rms_none)
    ctx.number(f"reduction_{tag}", 100 * (1 - low["rms_theta1"] / g.rms_none))
    ctx.number(f"steady_k_opt_{tag}", s.optimum()["k_rod"])
    ctx.number(f"steady_d_opt_{tag}", s.optimum()["d2"])
    ctx.number(f"steady_rms_none_{tag}", s.rms_none)
    ctx.number(f"tuned_stiffness_{tag}", params.tmd.I2 * (2 * np.pi * f) ** 2)
    ctx.number(f"balance_residual_max_{tag}", float(np.max(np.abs(g.maps["balance_residual"]))))
    if f == 5.0:
        corner = study.evaluate(params, f, proto, k_rod=CORNER_5HZ[0], d2=CORNER_5HZ[1])["J"]
        ctx.number("grid_J_corner_5hz", float(corner))
        ctx.number("grid_J_factor_5hz", opt["J"] / float(corner))
    pub_k, pub_d = published(*TARGETS[f][:2])
    for stem, key, label, cmap in ((FIG[f][2], "J", "J [-]", "viridis"),
                                   (FIG[f][3], "rms_theta1", RELATIVE_LABEL, "magma_r")):
        # stacked, each panel the page's width: the chosen protocol above the steady state
        fig, axs = plt.subplots(2, 1, figsize=(PAGE_WIDTH_IN, 8.4))
        for ax, st, title in ((axs[0], g, f"protocol {proto.name}"), (axs[1], s, "steady state")):
            Z = st.maps[key] if key == "J" else relative_db(st.maps[key], st.rms_none)
            map_panel(ax, k, d, Z, title=f"{f:g} Hz, {title}", xlabel=r"$K_{rod}$ [N m/rad]",
                      ylabel=r"$d_2$ [N m s/rad]", cmap=cmap, label=label)
            o, m = st.optimum(), st.min_rms()
            mark_point(ax, o["k_rod"], o["d2"], "X", "max J")
            mark_point(ax, m["k_rod"], m["d2"], "o", r"min rms $\theta_1$")
            mark_point(ax, pub_k, pub_d, "*", "thesis's optimum", color="r", ms=12)
        axs[0].legend(loc="lower left")
        fig.tight_layout()
        ctx.savefig(fig, stem)
    return g


def white_noise(ctx, params):
    """Under white-noise torque there is no disturbance frequency: the TMD tunes to
    the payload. Where is J maximal, and where does the payload move least?"""
    t = params.tmd
    mu = t.I2 / t.I1
    wp = np.sqrt(t.k1 / t.I1)  # the payload's natural frequency
    classic = models.classic_tunings(mu)
    f_v, z_v = classic["h2_velocity"]
    k0, d0 = t.I2 * (f_v * wp) ** 2, 2 * z_v * t.I2 * f_v * wp
    k = study.log_axis(k0 / 3, 3 * k0, 121, "k_rod")
    d = study.log_axis(d0 / 30, 30 * d0, 121, "d2")
    K, D = np.meshgrid(k, d, indexing="ij")
    r = study.white_noise_response(params, k_rod=K, d2=D)
    found = {"J_max": np.argmax(r["J"]), "min_var_omega1": np.argmin(r["var_omega1"]),
             "min_var_theta1": np.argmin(r["var_theta1"])}
    ctx.number("white_mass_ratio", mu)
    for name, flat in found.items():
        i = np.unravel_index(flat, K.shape)
        ctx.number(f"white_{name}_k", K[i])
        ctx.number(f"white_{name}_d", D[i])
    for name, (f, z) in classic.items():
        ctx.number(f"classic_{name}_k", t.I2 * (f * wp) ** 2)
        ctx.number(f"classic_{name}_d", 2 * z * t.I2 * f * wp)

    # the payload alone under the same white torque: var theta1 = W / (2 k1 d1)
    var_alone = 1.0 / (2 * t.k1 * t.d1)
    ctx.number("white_var_theta1_alone", var_alone)
    markers = {"J_max": ("X", "w", "max J"), "min_var_omega1": ("s", "c", r"min var $\omega_1$"),
               "min_var_theta1": ("o", "w", r"min var $\theta_1$")}
    classic_names = {"den_hartog": "Den Hartog", "h2_displacement": "H2, displacement",
                     "h2_velocity": "H2, velocity"}
    fig, axs = plt.subplots(2, 1, figsize=(PAGE_WIDTH_IN, 8.4))
    for ax, key, label, cmap in ((axs[0], "J", "J [-]", "viridis"),
                                 (axs[1], "var_theta1",
                                  r"var $\theta_1$ / var without TMD [dB]", "magma_r")):
        Z = r[key] if key == "J" else 10 * np.log10(r[key] / var_alone)
        map_panel(ax, k, d, Z, title="white-noise torque on the payload",
                  xlabel=r"$K_{rod}$ [N m/rad]", ylabel=r"$d_2$ [N m s/rad]", cmap=cmap,
                  label=label)
        for name, flat in found.items():
            i = np.unravel_index(flat, K.shape)
            marker, color, text = markers[name]
            mark_point(ax, K[i], D[i], marker, text, color=color)
        for j, (name, (f, z)) in enumerate(classic.items()):
            ax.plot(t.I2 * (f * wp) ** 2, 2 * z * t.I2 * f * wp, "P", color=f"C{j + 1}", mec="k",
                    ms=9, ls="none", label=classic_names.get(name, name), zorder=4)
    axs[0].legend(loc="lower left", ncol=2)
    fig.tight_layout()
    ctx.savefig(fig, "fig-3-white")


def main(ctx: Context) -> None:
    params = simulation_params()
    steady = Protocol.parse("steady", amplitude=AMPLITUDE)
    # The thesis's settings, as this stage uses them.
    ctx.number("gradient_step", GRADIENT_STEP)
    ctx.number("grid_k_lo_5hz", K_RANGE[5.0][0])
    ctx.number("grid_k_hi_5hz", K_RANGE[5.0][1])
    ctx.number("grid_d_lo_5hz", D_RANGE[5.0][0])
    ctx.number("grid_d_hi_5hz", D_RANGE[5.0][1])
    proto = search_protocol(ctx, params)
    for f in FREQS:
        g = grids(ctx, params, proto, steady, f)
        sweeps(ctx, params, proto, steady, f, g)
    white_noise(ctx, params)


if __name__ == "__main__":
    run_stage("energy_passive", main)
