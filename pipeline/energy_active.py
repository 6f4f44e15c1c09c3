"""Chapter 3.4 and appendix B: the active TMD's energy grids over (Kp2, D2).

The PD controller acts through the TMD's grounded motor on the rod without d2
(5.2), under the protocol the passive stage chose. The rms and mean forms of
the controller's dissipation (Figs 3.14a/b, B.1a/b) and rms theta1 (3.15, B.2),
each beside the steady state.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from tmd import models, study
from tmd.simulate import Protocol

from .ch3_setup import AMPLITUDE, chosen_protocol, published, simulation_params
from .plots import PAGE_WIDTH_IN, RELATIVE_LABEL, map_panel, mark_point, relative_db
from .stage import Context, run_stage

FREQS = (30.0, 70.0)
# Kp2 spans effective stiffnesses of I2 w^2 /1.3 .. x1.3; D2 from 1e-6 V s/rad, the
# lower bound of the thesis's grids (3.4.2, B), to 1e-2.
D2_RANGE = (1e-6, 1e-2)
GRID_N = 101
FIG = {30.0: ("fig-3-14", "fig-3-15"), 70.0: ("fig-B-1", "fig-B-2")}
# The thesis's optima on these maps: the rms form's (Kp2, D2) and the mean form's D2
# (its Kp2 is not printed).
THESIS = {30.0: ("ch3.active_kp_30hz", "ch3.active_d_bound", "ch3.active_D2_mean_30hz"),
          70.0: ("B.active_kp_70hz", "B.active_d_bound", "B.active_D2_mean_70hz")}


def main(ctx: Context) -> None:
    params = simulation_params()
    proto = chosen_protocol()
    steady = Protocol.parse("steady", amplitude=AMPLITUDE)
    t, g = params.tmd, params.gain
    ctx.number("protocol", proto.name)
    for f in FREQS:
        w = 2 * np.pi * f
        k0 = t.I2 * w * w
        kp = study.lin_axis(*models.kp_for_stiffness(np.array([k0 / 1.3, 1.3 * k0]), t.k_rod, g),
                            GRID_N, "Kp2")
        D2 = study.log_axis(*D2_RANGE, GRID_N, "D2")
        res = {name: study.active_study(params, f, p, kp, D2, d2=0.0)
               for name, p in (("protocol", proto), ("steady", steady))}
        a = res["protocol"]
        tag = f"{f:g}hz"
        o_rms, o_mean, low = a.optimum("rms"), a.optimum("mean"), a.min_rms()
        ctx.number(f"rms_form_Kp2_{tag}", o_rms["Kp2"])
        ctx.number(f"rms_form_D2_{tag}", o_rms["D2"])
        ctx.number(f"rms_form_k_eff_{tag}", o_rms["k_eff"])
        ctx.number(f"rms_form_fa_{tag}", models.antiresonance_hz(o_rms["k_eff"], t.I2))
        ctx.number(f"mean_form_Kp2_{tag}", o_mean["Kp2"])
        ctx.number(f"mean_form_D2_{tag}", o_mean["D2"])
        ctx.number(f"mean_form_d_eff_{tag}", o_mean["d_eff"])
        ctx.number(f"mean_form_J_{tag}", o_mean["J_ctrl_mean"])
        ctx.number(f"extracted_at_mean_form_{tag}", o_mean["J_extracted"])
        ctx.number(f"min_rms_Kp2_{tag}", low["Kp2"])
        ctx.number(f"min_rms_D2_{tag}", low["D2"])
        ctx.number(f"rms_min_{tag}", low["rms_theta1"])
        ctx.number(f"rms_none_{tag}", a.rms_none)
        ctx.number(f"reduction_{tag}", 100 * (1 - low["rms_theta1"] / a.rms_none))
        so = res["steady"].optimum("mean")
        ctx.number(f"steady_mean_form_Kp2_{tag}", so["Kp2"])
        ctx.number(f"steady_mean_form_D2_{tag}", so["D2"])

        kp_rms, d_rms, d_mean = published(*THESIS[f])
        fig, axs = plt.subplots(2, 2, figsize=(PAGE_WIDTH_IN, 6.6), sharex=True, sharey=True)
        for col, (name, st) in enumerate(res.items()):
            for row, (key, label, unit) in enumerate((
                    ("J_ctrl_rms", "rms form", "log10 (rms power / input power)"),
                    ("J_ctrl_mean", "mean form", "mean power / input power [-]"))):
                Z = np.log10(st.maps[key]) if key == "J_ctrl_rms" else st.maps[key]
                ax = axs[row, col]
                map_panel(ax, kp, D2, Z, title=f"{label}, {name}",
                          xlabel=r"$K_{p2}$ [V/rad]" if row else "",
                          ylabel=r"$D_2$ [V s/rad]" if not col else "",
                          log_x=False, stable=st.maps["stable"], label=unit)
                o = st.optimum("rms" if key == "J_ctrl_rms" else "mean")
                mark_point(ax, o["Kp2"], o["D2"], "X", "max")
                if key == "J_ctrl_rms":
                    mark_point(ax, kp_rms, d_rms, "*", "thesis's optimum", color="r", ms=12)
                else:
                    ax.axhline(d_mean, color="r", ls="--", lw=1.2, label=r"thesis's $D_2$")
                if not col:
                    ax.legend(loc="upper left", fontsize=9, framealpha=0.8)
        fig.tight_layout()
        ctx.savefig(fig, FIG[f][0])

        fig, axs = plt.subplots(2, 1, figsize=(PAGE_WIDTH_IN, 8.4))
        for ax, (name, st) in zip(axs, res.items()):
            map_panel(ax, kp, D2, relative_db(st.maps["rms_theta1"], st.rms_none),
                      title=f"{f:g} Hz, {name}", label=RELATIVE_LABEL,
                      xlabel=r"$K_{p2}$ [V/rad]", ylabel=r"$D_2$ [V s/rad]", log_x=False,
                      cmap="magma_r", stable=st.maps["stable"])
            m, o = st.min_rms(), st.optimum("mean")
            mark_point(ax, m["Kp2"], m["D2"], "o", r"min rms $\theta_1$")
            mark_point(ax, o["Kp2"], o["D2"], "X", "max mean dissipation")
        axs[0].legend(loc="lower left")
        fig.tight_layout()
        ctx.savefig(fig, FIG[f][1])


if __name__ == "__main__":
    run_stage("energy_active", main)
