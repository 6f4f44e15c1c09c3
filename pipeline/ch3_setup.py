"""What the chapter-3 simulations of the thesis used, as far as it can be told.

- I2: the thesis's frequencies 52.4, 30.12 and 69.8 Hz and its 5 Hz optimum
  follow from I2 = 2.4e-6 kg m^2, not the 2.51e-6 of 2.3.3; the conversions
  stage infers it, and the simulations here use that value.
- d2: "for the simulations in Chapter 3, the initial value of the damping d2
  was chosen at zero" (5.2): the active studies run on the rod without d2.
- The disturbance: T = sin(2 pi f t) (3.3.2), amplitude 1 N m.
- The protocol (run length, start, averaging window) is not stated; the
  passive stage picks, from one family, the protocol that best reproduces the
  published optima, and the later stages use the same one.
"""

from __future__ import annotations


import tmd
from tmd.simulate import Protocol

from .ledger import load_ledger
from .stage import PARAMS_DIR, stage_record

FREQS = (5.0, 30.0, 70.0)
AMPLITUDE = 1.0  # N m, T = sin(2 pi f t) (3.3.2)


def stage_numbers(stage: str) -> dict:
    """The numbers another stage wrote (declare the read in pipeline/stages.mk)."""
    return stage_record(stage)["numbers"]


def simulation_params() -> tmd.RigParams:
    """The rig's parameters with the inferred I2 of the thesis's simulations."""
    return tmd.load_params(PARAMS_DIR).replace("tmd", I2=stage_numbers("conversions")["I2_inferred"])


def chosen_protocol() -> Protocol:
    """The protocol the passive stage found to reproduce the thesis best."""
    name = stage_numbers("energy_passive")["protocol"]
    return Protocol.parse(name, amplitude=AMPLITUDE)


def published(*ids: str) -> list[float]:
    """Published values from the ledger, by id."""
    by_id = {e.id: e.value for e in load_ledger()}
    return [by_id[i] for i in ids]
