"""Chapters 3, 4 and appendix B: controller gains as mechanical coefficients.

The thesis turns each optimal PD setting (Kp2, D2) into an effective stiffness
``k_rod + Kp2 ampl Ke`` and damping ``D2 ampl Ke``, and a stiffness into an
anti-resonance ``sqrt(k/I2)/2pi`` (3.10). This stage redoes that arithmetic from
the settings the thesis prints (its own tuning results are reproduced by the
energy and tuning stages). The anti-resonances and the TMD eigenfrequency are
evaluated with the I2 of tmd.toml and, beside it, with the single I2 that best
explains the printed frequencies.
"""

from __future__ import annotations

import numpy as np

import tmd
from tmd import models

from .stage import PARAMS_DIR, Context, run_stage

# Optimal settings printed by the thesis: name -> (Kp2 [V/rad], D2 [V s/rad]).
PRINTED_SETTINGS = {
    "active_30hz_rms": (-7.927, None),  # 3.4.2, Fig. 3.14a
    "active_30hz_mean": (None, 1.048e-3),  # 3.4.2, Fig. 3.14b
    "active_70hz_rms": (9.167, None),  # B, Fig. B.1a
    "active_70hz_mean": (None, 1.265e-3),  # B, Fig. B.1b
    "tuned_5hz": (-11.73, 7.82e-5),  # 4.3, Fig. 4.3
    "tuned_30hz": (-8.013, 1.631e-3),  # 4.3, Fig. 4.5
    "tuned_70hz": (7.55, 3.849e-3),  # 4.3, Fig. 4.7
}
# Anti-resonances the thesis computes with (3.10): name -> (setting, printed f [Hz]).
PRINTED_ANTIRESONANCES = {
    "active_30hz_rms": 30.12,  # 3.4.2
    "active_70hz_rms": 69.8,  # B
}
PRINTED_TMD_EIGENFREQUENCY_HZ = 52.4  # 3.3.2, for k_rod = 0.26
TORQUE_ACCURACY = 0.05  # required relative accuracy of the torque estimate (3.5.2)


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    p, g = params.tmd, params.gain
    ctx.number("gain", g)
    ctx.number("kp_lower_bound", models.kp_lower_bound(p.k_rod, g))
    k_eff = {}
    for name, (Kp2, D2) in PRINTED_SETTINGS.items():
        if Kp2 is not None:
            k_eff[name] = models.effective_stiffness(p.k_rod, Kp2, g)
            ctx.number(f"{name}_k_eff", k_eff[name])
        if D2 is not None:
            ctx.number(f"{name}_d_eff", models.active_damping(D2, g))

    stiffness = {name: k_eff[name] for name in PRINTED_ANTIRESONANCES}
    stiffness["tmd_eigenfrequency"] = p.k_rod
    for name, k in stiffness.items():
        ctx.number(f"{name}_antiresonance_hz", models.antiresonance_hz(k, p.I2))

    # The one I2 that fits the printed frequencies best (least squares in f^2).
    printed = dict(PRINTED_ANTIRESONANCES, tmd_eigenfrequency=PRINTED_TMD_EIGENFREQUENCY_HZ)
    k = np.array([stiffness[n] for n in printed])
    w2 = (2 * np.pi * np.array(list(printed.values()))) ** 2
    I2_fit = float(np.sum(k * w2) / np.sum(w2 * w2))
    ctx.number("I2_inferred", I2_fit)
    for name, kk in stiffness.items():
        ctx.number(f"{name}_antiresonance_hz_inferred_I2", models.antiresonance_hz(kk, I2_fit))
    ctx.number("tuned_stiffness_5hz_inferred_I2", I2_fit * (2 * np.pi * 5.0) ** 2)

    # The accuracy of the torque estimate as a band in dB (3.5.2).
    ctx.number("torque_accuracy_percent", 100 * TORQUE_ACCURACY)
    ctx.number("torque_accuracy_db", 20 * np.log10(1 + TORQUE_ACCURACY))


if __name__ == "__main__":
    run_stage("conversions", main)
