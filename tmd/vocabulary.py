"""The names the commands take, and what each means: the rig's setups, the energy
criteria, the tuner's methods and rigs, the default saturation share.

They live here, apart from the modules that use them, so that ``tmd --help`` lists
them without importing python-control, scipy or numba (the modules that compute with
them import them from here).

- :data:`SETUPS` -- the configurations :func:`tmd.modes.setup_system` knows, with the
  transfer it returns;
- :data:`CRITERIA` -- the energy criteria by the names the commands take: (map key,
  what it is);
- :data:`TUNE_CRITERIA` -- the criteria the tuner maximizes: those and ``isolation``;
- :data:`RUNNERS` -- the update laws ``tmd tune --method`` names;
- :data:`RIGS` -- where ``tmd tune --rig`` runs its experiments;
- :data:`MAX_SATURATION` -- the default share of a run's samples at the current limit
  beyond which the run is invalid;
- :data:`DEFAULT_PROTOCOL` -- the simulation protocol a study or a model tuning uses
  unless told otherwise.
"""

from __future__ import annotations

__all__ = ["SETUPS", "CRITERIA", "TUNE_CRITERIA", "RUNNERS", "RIGS", "MAX_SATURATION",
           "DEFAULT_PROTOCOL"]

#: The configurations :func:`setup_system` knows, with the transfer it returns.
SETUPS = {
    "pato": "PATO setup, theta1/U (2.11)",
    "payload": "payload in closed loop with its PD controller, theta1/U (2.32)",
    "tmd": "passive TMD configuration, theta1/U (2.42)",
}

#: The criteria by the names the commands take: (map key, what it is).
CRITERIA = {
    "d2": ("J", "energy dissipated in the rod's damper d2 over the input energy (3.2)"),
    "mean": ("J_ctrl_mean", "the controller's power as the thesis books it, the mean of "
             "tau (omega1 - omega2), over the mean input power (3.14b, 4.1)"),
    "rms": ("J_ctrl_rms", "the rms of that booked controller power over the mean input power "
            "(3.14a)"),
    "partial": ("J_ctrl_mean", "the booked controller power from the motor's torque (5.1) over "
                "the input power; in the model the torque is the commanded one, so this is "
                "'mean'"),
    "total": ("J_total", "d2 and the booked controller power together (5.2) over the input "
              "power"),
    "extracted": ("J_extracted", "the power the grounded motor really takes out, -tau omega2, "
                  "over the input power"),
    # the corrected criteria: on a rig, the measured signals corrected by the identified
    # actuator lead and encoder resonance (tmd.tuning_rig.phasor_criteria), an estimate of
    # the criterion of the rig's true states. The model has neither dynamics: its states
    # are the true ones, so here each is the criterion it corrects, its target
    "mean-corrected": ("J_ctrl_mean", "on a rig, 'mean' from the measured signals corrected "
                       "by the identified actuator lead and encoder resonance (rig.toml), an "
                       "estimate of the booked power of the rig's true states; in the model, "
                       "whose states are the true ones, it is 'mean', the correction's target"),
    "extracted-corrected": ("J_extracted", "on a rig, 'extracted' so corrected; in the model "
                            "it is 'extracted', the correction's target"),
}

#: The criteria the tuner maximizes, by command-line name: (key, description).
TUNE_CRITERIA = {**CRITERIA, "isolation": (
    "J_isolation", "the disturbance torque over the payload's motion at the "
    "disturbance, |T| / (I1 w^2 |theta1|) (the encoder's lock-in on a rig): the least payload "
    "motion, not the most dissipation")}

#: The update laws ``tmd tune --method`` names: those of :func:`tune`, and extremum
#: seeking (a rig only, :func:`tmd.tuning_rig.esc_tune`).
RUNNERS = ("prior", "newton", "thesis", "esc")
#: Where ``tmd tune --rig`` runs its experiments: the closed-form model, the virtual rig, or
#: the E/BOX over EtherCAT.
RIGS = ("model", "virtual", "ebox")

#: Default share of a run's samples at the amplifiers' current limit beyond which
#: the run is invalid (:meth:`EBox.run`). The Kp2 = -5 V/rad FRF run, "the most the
#: amplifier allows" (5.4), is at the limit in about 1 % of its samples.
MAX_SATURATION = 0.02

#: The simulation protocol a study or a model tuning uses unless told otherwise, in Python
#: and on the command line alike: from rest, a 5 s run, the means over all of it. It is
#: this package's convention, not the thesis's: the thesis states no protocol (its finite
#: optimal dampings depend on one). The book's chapters use the run length the
#: reproduction fits to the thesis's published optima, named in its chapter 3; pass that
#: protocol to reproduce them. ``steady`` is the closed-form steady state, whose J has no
#: finite optimal damping.
DEFAULT_PROTOCOL = "rest-5s"
