"""Chapter 2: the parametric models and their arithmetic.

Figure 2.13 (PD versus lead-lag); the FRF figures, recorded data beside these
models, come from the rig stages. Numbers: every chapter-2 quantity that
follows from the parameter files.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np

import tmd
from tmd import models
from tmd.modes import modes

from .plots import MIN_FONT_PT, bode_axes, bode_curve, mark_frequencies
from .stage import PARAMS_DIR, Context, run_stage

# Readings the thesis takes off its measured FRFs and then computes with.
# They are inputs to its arithmetic here; the rig stages read them off
# identified FRFs themselves.
H_AT_10HZ_DB = -8.6  # |H| of the payload plant at 10 Hz, Fig. 2.12 (2.2.3)
F_ANTIRESONANCE_TMD_HZ = 51.2  # TMD anti-resonance, Fig. 2.17 (2.45)

F_HZ = np.logspace(0, 3, 1500)  # 1 Hz to 1 kHz, the span of the thesis's FRFs


def _response(sys, f_hz=F_HZ):
    return ct.frequency_response(sys, 2 * np.pi * f_hz).complex


def pato(ctx: Context, params: tmd.RigParams) -> None:
    p, a = params.pato, params.actuators
    sys = models.pato_system(params)
    m = modes(sys[0, 0])
    I_mass = p.m * p.r**2 / 2  # printed as r^2/m; the values are m r^2/2
    ctx.number("pato_I_mass", I_mass)
    ctx.number("pato_I1_sum", I_mass + a.I_motor + a.I_encoder)
    ctx.number("pato_I2_sum", I_mass + a.I_encoder)
    (f_a,) = m.antiresonance_hz
    (f_r,) = m.resonance_hz
    ctx.number("pato_antiresonance_hz", f_a)
    ctx.number("pato_resonance_hz", f_r)
    fs = params.ebox.sample_rate
    # A zero-order hold delays by half a sample: phase lag pi f / fs at f = fs/2.
    ctx.number("sampling_phase_lag_nyquist_deg", math.degrees(math.pi * (fs / 2) / fs))


def payload(ctx: Context, params: tmd.RigParams) -> None:
    p, a = params.payload, params.actuators
    g = params.gain
    I_geo = p.m1 * p.r1**2 / 2
    ctx.number("payload_I1_geometric", I_geo)
    ctx.number("payload_I1_effective", p.I1_geometric + a.I_motor + a.I_encoder)
    w0 = 2 * np.pi * p.f0
    k1, d1 = w0**2 * I_geo, 2 * p.zeta * w0 * I_geo  # (2.22)
    ctx.number("payload_k1", k1)
    ctx.number("payload_d1", d1)
    factor = 10 ** (H_AT_10HZ_DB / 20)
    ctx.number("payload_H_factor_10hz", factor)
    ctx.number("payload_I1_from_H", g / ((2 * np.pi * 10.0) ** 2 * factor))  # (2.23)
    ctx.number("payload_H_10hz_db", 20 * np.log10(abs(_response(models.payload_plant(params),
                                                                  np.array([10.0]))[0])))
    ctx.number("payload_K1_from_k1", k1 / g)  # (2.25)
    ctx.number("payload_D1_from_d1", d1 / g)  # (2.26)

    # The controller as printed in (2.27), evaluated at f0.
    C = models.pd(p.K1, p.D1)
    c0 = complex(_response(C, np.array([p.f0]))[0])
    lead = math.degrees(math.atan2(c0.imag, c0.real))
    ctx.number("payload_C_f0_real", c0.real)
    ctx.number("payload_C_f0_imag", c0.imag)
    ctx.number("payload_phase_lead_deg", lead)
    ctx.number("payload_pd_breakpoint_hz", p.K1 / p.D1 / (2 * np.pi))

    fz = models.leadlag_zero_for_phase(lead, p.f0, p.leadlag_pole)
    ll = models.leadlag(p.K1, fz, p.leadlag_pole)
    ctx.number("leadlag_zero_hz", fz)
    ctx.number("leadlag_dc_gain", float(ct.dcgain(ll)))
    l0 = complex(_response(ll, np.array([p.f0]))[0])
    ctx.number("leadlag_magnitude_ratio_f0", abs(l0) / abs(c0))

    fig, ax_m, ax_p = bode_axes("Payload controller: PD (2.27) versus lead-lag (2.29)")
    bode_curve(ax_m, ax_p, F_HZ, _response(C), label=f"PD {p.K1:g} + {p.D1:g} s", color="C0")
    bode_curve(ax_m, ax_p, F_HZ, _response(ll),
               label=f"lead-lag: zero {fz:.1f} Hz, pole {p.leadlag_pole:g} Hz", color="C1")
    mark_frequencies((ax_m, ax_p), {"f0": p.f0, "PD breakpoint": p.K1 / p.D1 / (2 * np.pi)})
    ax_m.set_ylabel("magnitude [dB] (V/rad)")
    ax_m.legend(loc="upper left", fontsize=MIN_FONT_PT)
    ctx.savefig(fig, "fig-2-13")


def tmd_configuration(ctx: Context, params: tmd.RigParams) -> None:
    p, a = params.tmd, params.actuators
    I2_geo = p.m2 * p.r2**2 / 2
    ctx.number("tmd_I2_geometric", I2_geo)
    ctx.number("tmd_I2_sum", I2_geo + a.I_motor + a.I_encoder)
    ctx.number("tmd_I2_from_antiresonance", p.k_rod / (2 * np.pi * F_ANTIRESONANCE_TMD_HZ) ** 2)
    ctx.number("tmd_inertia_ratio", p.I1 / p.I2)
    ctx.number("tmd_resonance_closed_form_hz", models.resonance_hz(p.k_rod, p.I1, p.I2))  # (2.46)

    sys = models.tmd_system(params)
    m = modes(sys[0, 0])
    ctx.number("tmd_pole_hz", m.poles_hz)
    ctx.number("tmd_pole_damping", m.damping)
    (f_a,) = m.antiresonance_hz
    ctx.number("tmd_antiresonance_hz", f_a)


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    pato(ctx, params)
    payload(ctx, params)
    tmd_configuration(ctx, params)


if __name__ == "__main__":
    run_stage("ch2_models", main)
