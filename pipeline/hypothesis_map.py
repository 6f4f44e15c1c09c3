"""The thesis's hypothesis over frequency: does maximal dissipation give the least payload motion?

The thesis tests it at 5, 30 and 70 Hz. Here it is mapped from 2 to 150 Hz on the
rig as stated (its parameters, the rod with its own damping), for the passive TMD
over (K_rod, d2) and for the active one with its grounded motor over (Kp2, D2).
At each frequency, under the protocol the passive stage chose:

- where each criterion peaks: for the passive TMD the normalized fraction
  E_d2 / E_in and the plain mean power in d2; for the active one the thesis's
  booking of the controller's power (relative velocity, normalized and not) and
  the power the motor really extracts from the TMD mass;
- where the payload moves least, under the protocol and in the steady state;
- the payload's rms at each criterion's peak over its least.

The hypothesis holds at a frequency where that ratio is within HOLDS of 1.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

import tmd
from tmd import models, study
from tmd.simulate import Protocol

from .ch3_setup import AMPLITUDE, chosen_protocol
from .plots import PAGE_WIDTH_IN, plain_log_ticks
from .stage import PARAMS_DIR, Context, run_stage

FREQS = np.unique(np.round(np.concatenate([np.geomspace(2.0, 150.0, 41),
                                           [5.0, 30.0, 45.0, 70.0]]), 3))
K_SPAN = 3.0       # stiffness from I2 w^2 / K_SPAN to K_SPAN I2 w^2
D_SPAN = (1e-3, 10.0)  # damping from 1e-3 to 10 times I2 w
N = (91, 61)
HOLDS = 1.05       # rms at the criterion's peak within 5 % of the least

PASSIVE = {"J": "normalized fraction $E_{d2}/E_{in}$", "power": "mean power in $d_2$ [W]"}
ACTIVE = {"J_total": "total booked share ($d_2$ and controller)",
          "J_ctrl_mean": "booked controller power, normalized",
          "ctrl_power": "booked controller power [W]",
          "J_extracted": "power the motor extracts, normalized",
          "extracted_power": "power the motor extracts [W]"}
MAIN = {"passive": "J", "active": "J_ctrl_mean"}


def _axes(p, f):
    w = 2 * np.pi * f
    k0, c0 = p.tmd.I2 * w * w, p.tmd.I2 * w
    return (np.geomspace(k0 / K_SPAN, k0 * K_SPAN, N[0]),
            np.geomspace(D_SPAN[0] * c0, D_SPAN[1] * c0, N[1]), k0, c0)


def _point(st, Z, k_map, d_map, sign=1.0):
    """Stiffness, damping and rms theta1 at the stable maximum of sign * Z, and whether it
    lies on the grid's boundary (then the criterion has no peak inside the grid)."""
    z = np.where(st.maps["stable"], sign * Z, np.nan)
    i = np.unravel_index(np.nanargmax(z), z.shape)
    edge = any(ix in (0, n - 1) for ix, n in zip(i, z.shape))
    return float(k_map[i]), float(d_map[i]), float(st.maps["rms_theta1"][i]), edge


def map_setup(p, kind: str, proto: Protocol, steady: Protocol) -> dict:
    """For each frequency: the peaks of each criterion and the least motion (relative
    stiffness k / I2 w^2 and damping d / I2 w), and the rms at each peak over the least."""
    crit = PASSIVE if kind == "passive" else ACTIVE
    points = (*crit, "least", "least_steady")
    out = {"k": {c: [] for c in points}, "d": {c: [] for c in points},
           "ratio": {c: [] for c in crit}, "edge": {c: [] for c in points}}
    g = p.gain
    for f in FREQS:
        k, d, k0, c0 = _axes(p, f)
        runs = {}
        for name, pr in (("protocol", proto), ("steady", steady)):
            if kind == "passive":
                st = study.passive_study(p, f, pr, k, d)
                K, D = np.meshgrid(k, d, indexing="ij")
            else:
                kp = models.kp_for_stiffness(k, p.tmd.k_rod, g)
                st = study.active_study(p, f, pr, kp, models.d_for_damping(d, g), rms_power=False)
                K, D = st.maps["k_eff"], st.maps["d_eff"]
            runs[name] = (st, K, D)
        st, K, D = runs["protocol"]
        maps = dict(st.maps)
        maps["power"] = st.maps["J"] * st.maps["p_in"]
        maps["ctrl_power"] = st.maps["J_ctrl_mean"] * st.maps["p_in"]
        maps["extracted_power"] = st.maps["J_extracted"] * st.maps["p_in"]
        least = _point(st, st.maps["rms_theta1"], K, D, -1.0)
        for c in crit:
            kc, dc, rms, edge = _point(st, maps[c], K, D)
            out["edge"][c].append(edge)
            out["k"][c].append(kc / k0)
            out["d"][c].append(dc / c0)
            out["ratio"][c].append(rms / least[2])
        st_s, K_s, D_s = runs["steady"]
        for key, pt in (("least", least),
                        ("least_steady", _point(st_s, st_s.maps["rms_theta1"], K_s, D_s, -1.0))):
            out["k"][key].append(pt[0] / k0)
            out["d"][key].append(pt[1] / c0)
            out["edge"][key].append(pt[3])
    return {a: {c: np.array(v) for c, v in b.items()} for a, b in out.items()}


def holds_at(res: dict, c: str) -> np.ndarray:
    """Where criterion `c` peaks inside the grid and its peak moves the payload within
    HOLDS of its least (a peak on the grid's edge is no peak: the criterion runs on)."""
    return (res["ratio"][c] <= HOLDS) & ~res["edge"][c]


def bands(holds: np.ndarray) -> list[list[float]]:
    """The frequency ranges [first, last] of consecutive points where `holds`."""
    out, start = [], None
    for i, h in enumerate(holds):
        if h and start is None:
            start = i
        if start is not None and (not h or i == len(holds) - 1):
            end = i if h else i - 1
            out.append([float(FREQS[start]), float(FREQS[end])])
            start = None
    return out


def _figure(ctx, kind, res, proto):
    """Small multiples: one row per criterion, its peak's stiffness beside the least
    motion's (left) and the payload's rms at its peak over the least (right); shaded
    where the hypothesis holds for that criterion, ringed where the peak is on the grid's
    edge."""
    crit = PASSIVE if kind == "passive" else ACTIVE
    n = len(crit)
    fig, axs = plt.subplots(n, 2, sharex=True, squeeze=False,
                            figsize=(PAGE_WIDTH_IN, 1.2 + 2.0 * n))
    stiff = "$K_{rod}$" if kind == "passive" else r"$k_{eff}$"
    for row, (c, label) in enumerate(crit.items()):
        ak, ar = axs[row]
        e = res["edge"][c]
        ak.plot(FREQS, res["k"]["least"], color="k", lw=2, label=f"least motion, {proto.name}")
        ak.plot(FREQS, res["k"]["least_steady"], color="0.5", ls="--", lw=1.5,
                label="least motion, steady state")
        ak.plot(FREQS, res["k"][c], color="C0", marker="o", ms=3, lw=1, label="criterion's peak")
        ar.plot(FREQS, res["ratio"][c], color="C0", marker="o", ms=3, lw=1)
        for ax, key in ((ak, "k"), (ar, "ratio")):
            ax.plot(FREQS[e], res[key][c][e], ls="none", marker="o", ms=7, mfc="none",
                    color="C3", label="peak on the grid's edge" if ax is ak else None)
            ax.set_yscale("log")
            plain_log_ticks(ax.yaxis)
            for lo, hi in bands(holds_at(res, c)):
                ax.axvspan(lo, hi, color="C2", alpha=0.15, lw=0)
        ak.axhline(1.0, color="0.7", lw=0.8)
        ar.axhline(HOLDS, color="k", lw=0.8, ls=":")
        ak.set_ylabel(f"{stiff} / $I_2\\omega^2$")
        ar.set_ylabel("rms at peak / least")
        ak.set_title(label, loc="left")
    for ax in axs[-1]:
        ax.set_xscale("log")
        ax.set_xlabel("disturbance frequency [Hz]")
    handles, labels = axs[0, 0].get_legend_handles_labels()
    handles.append(plt.Rectangle((0, 0), 1, 1, color="C2", alpha=0.15))
    labels.append(f"holds: peak inside the grid, rms within {100 * (HOLDS - 1):.0f} % of the least")
    fig.legend(handles, labels, loc="lower center", ncol=2, frameon=False)
    fig.suptitle(f"{kind} TMD, {proto.name}: where each criterion peaks")
    fig.tight_layout(rect=(0, 0.75 / fig.get_figheight(), 1, 1))
    ctx.savefig(fig, f"fig-hypothesis-{kind}", runs=[])


def example_45hz(ctx, p) -> None:
    """The active criteria at 45 Hz from rest for 5 s on the rig as stated, over a fine
    grid of k_eff and D2: with the rod's own damping they part, with d2 = 0 they meet."""
    f = 45.0
    k0 = p.tmd.I2 * (2 * np.pi * f) ** 2
    k = np.linspace(0.75 * k0, min(1.3 * k0, p.tmd.k_rod), 111)
    kp = models.kp_for_stiffness(k, p.tmd.k_rod, p.gain)
    D2 = np.logspace(-6, -1, 61)
    ctx.number("example_45hz.I2_w2", float(k0))
    ctx.number("example_45hz.d2", float(p.tmd.d2))
    for tag, d2 in (("rod", p.tmd.d2), ("no_d2", 0.0)):
        st = study.active_study(p, f, Protocol.parse("rest-5s"), kp, D2, d2=d2, rms_power=False)
        ctx.number(f"example_45hz.{tag}.booked_k_eff", st.optimum("mean")["k_eff"])
        ctx.number(f"example_45hz.{tag}.extracted_k_eff", st.optimum("extracted")["k_eff"])
        ctx.number(f"example_45hz.{tag}.least_k_eff", st.min_rms()["k_eff"])


def main(ctx: Context) -> None:
    p = tmd.load_params(PARAMS_DIR)
    proto = chosen_protocol()
    steady = Protocol.parse("steady", amplitude=AMPLITUDE)
    ctx.number("protocol", proto.name)
    ctx.number("freq_lo_hz", float(FREQS[0]))
    ctx.number("freq_hi_hz", float(FREQS[-1]))
    ctx.number("freq_points", int(FREQS.size))
    ctx.number("holds_within", HOLDS - 1.0)
    for kind in ("passive", "active"):
        res = map_setup(p, kind, proto, steady)
        crit = PASSIVE if kind == "passive" else ACTIVE
        for c in crit:
            ratio = res["ratio"][c]
            holds = holds_at(res, c)
            ctx.number(f"{kind}.{c}.holds_share", float(np.mean(holds)))
            ctx.number(f"{kind}.{c}.bands_hz", bands(holds))
            ctx.number(f"{kind}.{c}.worst_ratio", float(np.max(ratio)))
            ctx.number(f"{kind}.{c}.worst_hz", float(FREQS[np.argmax(ratio)]))
            ctx.number(f"{kind}.{c}.edge_share", float(np.mean(res["edge"][c])))
            where = ", ".join(f"{lo:.3g}-{hi:.3g} Hz" if lo != hi else f"{lo:.3g} Hz"
                              for lo, hi in bands(holds))
            edges = int(np.sum(res["edge"][c]))
            ctx.number(f"{kind}.{c}.verdict",
                       f"holds at {int(holds.sum())} of {holds.size} frequencies"
                       + (f" ({where})" if where else "")
                       + (f"; its peak is on the grid's edge at {edges}" if edges else "")
                       + f"; at worst the payload moves {float(np.max(ratio)):.3g} times its "
                       f"least ({float(FREQS[np.argmax(ratio)]):.3g} Hz)")
        for f in (5.0, 30.0, 45.0, 70.0):
            i = int(np.flatnonzero(FREQS == f)[0])
            for c in crit:
                ctx.number(f"{kind}.{c}.k_rel_{f:g}hz", float(res["k"][c][i]))
                ctx.number(f"{kind}.{c}.ratio_{f:g}hz", float(res["ratio"][c][i]))
            ctx.number(f"{kind}.least.k_rel_{f:g}hz", float(res["k"]["least"][i]))
        _figure(ctx, kind, res, proto)
    example_45hz(ctx, p)


if __name__ == "__main__":
    run_stage("hypothesis_map", main)
