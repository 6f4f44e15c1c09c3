"""The null model of a simulated ledger row: the simplest closed form that could give its
number, from printed values alone. A row the null model gets within the same tolerance as
the simulation is *forced* (pipeline/ledger.py): the simulation adds nothing to it.

- ``tuned-stiffness``: the tuned absorber, K = I2 omega^2;
- ``tuned-gain``: the TMD gain that sets that stiffness on the rod,
  Kp2 = (I2 omega^2 - K_rod) / (ampl Ke).

I2 is the one the thesis's printed TMD eigenfrequency gives with its rod (3.3.2: 52.4 Hz
for K_rod = 0.26 N m/rad, the ledger's row ``ch3.tmd_eigenfrequency``):
I2 = K_rod / (2 pi 52.4)^2. That is the closed form's only input beyond the frequency;
no grid, no protocol, no fit.
"""

from __future__ import annotations

import math

import tmd

#: The formulas a ledger row may name as its null model (``null = ...``).
FORMULAS = ("tuned-stiffness", "tuned-gain")
#: The row whose printed value (the TMD's eigenfrequency for the rod, Hz) gives I2.
EIGENFREQUENCY_ROW = "ch3.tmd_eigenfrequency"


def inertia(params: tmd.RigParams, published: dict) -> float:
    """I2 [kg m^2] from the printed TMD eigenfrequency and the rod: K_rod / omega_a^2."""
    return params.tmd.k_rod / (2 * math.pi * published[EIGENFREQUENCY_ROW]) ** 2


def effective_stiffness(kp2: float, params: tmd.RigParams) -> float:
    """The stiffness a TMD gain sets on the rod: K_rod + Kp2 ampl Ke [N m/rad]."""
    return params.tmd.k_rod + kp2 * params.gain


def value(formula: str, freq: float, params: tmd.RigParams, published: dict) -> float:
    """The null model's value of a row: `formula` (:data:`FORMULAS`) at `freq` [Hz]."""
    K = inertia(params, published) * (2 * math.pi * freq) ** 2
    if formula == "tuned-stiffness":
        return K
    if formula == "tuned-gain":
        return (K - params.tmd.k_rod) / params.gain
    raise ValueError(f"unknown null model {formula!r}; one of {', '.join(FORMULAS)}")
