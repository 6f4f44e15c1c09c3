"""Forensics of chapter 3: the scenarios of data/scenarios, each computed.

A scenario is a named set of departures from the thesis as printed (parameter
overrides, criterion, protocol, grid) with the ledger rows it claims to explain.
This stage computes every claimed row under its scenario and writes it as
``forensics.<scenario>.<row id>``; the ledger (`pipeline/ledger.py`) compares
them with the published values and records, for each row, the scenario that
reproduces it best. The thesis as printed stays the main reproduction; the
scenarios stand beside it.

Also computed here, as evidence for or against the hypotheses:

- from the published numbers alone, the 1-D sweeps' J against the 2-D grid's
  maximum at 5 Hz (the sweep reports more than the grid's best);
- the normalized fraction from rest with the stated payload damping, over run
  lengths of 1 to 10 s: its smallest J_max at 30 and 70 Hz, against the printed
  0.79 and 0.73.
"""

from __future__ import annotations

import tomllib

import matplotlib.pyplot as plt
import numpy as np

import tmd
from tmd import models, study
from tmd.simulate import Protocol

from .ch3_setup import FREQS, published
from .stage import ROOT, Context, run_stage

SCENARIOS = ROOT / "data" / "scenarios"
K_RANGE = {5.0: (2e-3, 3e-3), 30.0: (0.065, 0.11), 70.0: (0.36, 0.60)}  # as energy_passive
RUN_LENGTHS = (1.0, 2.0, 3.0, 5.0, 7.0, 10.0)


def load_scenarios() -> list[dict]:
    """The scenarios of data/scenarios/*.toml, in name order."""
    out = []
    for path in sorted(SCENARIOS.glob("*.toml")):
        with open(path, "rb") as f:
            s = tomllib.load(f)
        for key in ("name", "hypothesis", "source", "criterion", "protocol", "claims"):
            if key not in s:
                raise ValueError(f"{path}: a scenario needs {key!r}")
        out.append(s)
    return out


def _params(s):
    p = tmd.load_params()
    for dotted, value in s.get("params", {}).items():
        group, _, key = dotted.partition(".")
        p = p.replace(group, **{key: value})
    return p


def _mean_power_d2(p, s):
    """Grid optima of the plain mean power in d2 [W] at 5, 30 and 70 Hz, and the rms
    form of the controller's power (unnormalized) over (Kp2, D2) at 30 Hz."""
    proto = Protocol.parse(s["protocol"])
    g = s["grid"]
    out = {}
    for f in FREQS:
        lo, hi, n = g["d2_70hz"] if f == 70.0 else g["d2"]
        d = np.logspace(lo, hi, int(n))
        k = np.geomspace(*K_RANGE[f], int(g["k_points"]))
        st = study.passive_study(p, f, proto, k, d)
        power = st.maps["J"] * st.maps["p_in"]
        i = np.unravel_index(np.nanargmax(power), power.shape)
        tag = f"{f:g}hz"
        out[f"grid_k_opt_{tag}"] = float(k[i[0]])
        out[f"grid_d_opt_{tag}"] = float(d[i[1]])
    f = 30.0
    w = 2 * np.pi * f
    k0 = p.tmd.I2 * w * w
    kp = np.linspace(*models.kp_for_stiffness(np.array([k0 / 1.3, 1.3 * k0]), p.tmd.k_rod,
                                              p.gain), 261)
    D2 = np.logspace(-6, -2, 81)
    st = study.active_study(p, f, proto, kp, D2, d2=0.0)
    power = st.maps["J_ctrl_rms"] * st.maps["p_in"]
    i = np.unravel_index(np.nanargmax(power), power.shape)
    out["active_kp_opt_30hz"] = float(kp[i[0]])
    return out


def _rms_payload_alone(p, s):
    """rms theta1 of the payload alone in the steady state, T = sin(2 pi f t) N m."""
    t = p.tmd
    out = {}
    for f in FREQS:
        w = 2 * np.pi * f
        out[f"rms_none_{f:g}hz"] = float(1.0 / abs(-t.I1 * w * w + 1j * w * t.d1 + t.k1)
                                         / np.sqrt(2))
    return out


CRITERIA = {"mean_power_d2": _mean_power_d2, "rms_payload_alone": _rms_payload_alone}


def evidence(ctx, params):
    """Numbers that speak for or against the hypotheses without a scenario."""
    sweep_5, grid_5 = published("ch3.J_krod_5hz", "ch3.grid_J_max_5hz")
    ctx.number("sweep_J_over_grid_J_max_5hz", sweep_5 / grid_5)
    p = params.replace("tmd", I2=2.40e-6)
    for f in (30.0, 70.0):
        jmax = []
        for T in RUN_LENGTHS:
            st = study.passive_study(p, f, Protocol.parse(f"rest-{T:g}s"),
                                     np.geomspace(*K_RANGE[f], 61), np.logspace(-7, -3, 61))
            jmax.append(st.optimum()["J"])
        ctx.number(f"normalized_J_max_min_{f:g}hz", float(min(jmax)))


def main(ctx: Context) -> None:
    params = tmd.load_params()
    scenarios = load_scenarios()
    fig, axs = plt.subplots(1, len(scenarios), figsize=(5.2 * len(scenarios), 4.2))
    for ax, s in zip(np.atleast_1d(axs), scenarios):
        if s["criterion"] not in CRITERIA:
            raise ValueError(f"scenario {s['name']}: unknown criterion {s['criterion']!r}")
        values = CRITERIA[s["criterion"]](_params(s), s)
        ids = list(s["claims"])
        pub = published(*ids)
        got = [values[s["claims"][i]] for i in ids]
        for rid, v in zip(ids, got):
            ctx.number(f"{s['name']}.{rid}", v)
        ratio = np.array(got) / np.array(pub)
        ax.barh(range(len(ids)), ratio - 1.0, color=["C2" if abs(r - 1) <= 0.01 else "C3"
                                                      for r in ratio])
        ax.set_yticks(range(len(ids)), ids, fontsize=7)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_xlabel("scenario / published - 1")
        ax.set_title(s["name"], fontsize=9)
    fig.tight_layout()
    ctx.savefig(fig, "fig-forensics-scenarios")
    evidence(ctx, params)


if __name__ == "__main__":
    run_stage("forensics", main)
