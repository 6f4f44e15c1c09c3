"""Self-tuning of the active TMD: one tuner over an experiment (chapter 4).

The tuner changes the TMD controller's gains (Kp2 [V/rad], D2 [V s/rad]) so
that an energy criterion is maximal. It sees the system only through
*experiments*: given a set of gains, an experiment returns the criterion
measured with them (and rms theta1, and the time it took). Two kinds:

- :class:`ModelExperiment` -- the closed-form simulation of :mod:`tmd.study`
  under a named :class:`~tmd.simulate.Protocol` (each experiment a run from
  rest, as the thesis's Simulink runs were);
- :class:`RigExperiment` -- any E-box backend (the virtual rig, the emulated
  or the real E/BOX): the loop keeps running while the gains change; after
  each change the tuner waits for the transient to decay and then measures
  over a window (:mod:`tmd.tuning_rig`).

The update laws are generators (:func:`thesis_law`, :func:`newton_law`): they
yield the gain sets they want measured and receive the measurements, so the
same law runs on any experiment. :class:`Safety` checks every set before it
is commanded, at every corner of a box of model error (:class:`Uncertainty`:
I2 and k_rod +-10 %, the gain +-5 %, one more sample of delay): the effective
stiffness must stay positive (above a margin at the files' values), the
sampled closed loop with the E-box's delay must let a transient decay to 1 %
within 2 s, and the amplifiers stay out of their current limit at the present
disturbance. A maximum outside the safe set ends the Newton tuner on its edge
with the stop reason "boundary" and the active constraint named; each stop
reason has an exit status of ``tmd tune`` (:data:`EXIT_CODES`), 0 only for
"converged". ``criterion="isolation"`` tunes for the least payload motion.

The printed law (4.3)-(4.10) reduces, for each parameter, to
``x <- x - gamma J / J'``: a damped Newton step toward a *zero* of J (book,
Findings: the printed update law steps toward J = 0). It is implemented as
printed. :func:`newton_law` is a sound maximizer beside it: Newton on a local
quadratic model from central differences, in a trust region.
"""

from __future__ import annotations

from .base import Measurement, Point, TuningError, check_frequency, check_rod
from .experiments import CRITERIA, ISOLATION_KEY, ModelExperiment, WhiteNoiseExperiment
from .laws import NewtonSettings, ThesisSettings, _scales, newton_law, thesis_law
from .result import EXIT_CODES, METHODS, TuneResult
from .safety import (CONSTRAINTS, Safety, Uncertainty, _held_mechanics, decay_rate,
                     sampled_closed_loop, settle_time)
from .tuner import absorber_point, check_start, d2_floor, default_start, tune
from .request import (BIASED_ON_A_RIG, RIG_UNCERTAINTY, RIGS, RUNNERS, TunePlan, TuneRequest,
                      Tuning, model_reference, plan_tuning, run_tuning)


__all__ = [
    "BIASED_ON_A_RIG",
    "RIG_UNCERTAINTY",
    "TuningError",
    "Point",
    "Measurement",
    "Safety",
    "ModelExperiment",
    "WhiteNoiseExperiment",
    "ThesisSettings",
    "NewtonSettings",
    "thesis_law",
    "newton_law",
    "METHODS",
    "TuneResult",
    "tune",
    "default_start",
    "absorber_point",
    "d2_floor",
    "check_rod",
    "sampled_closed_loop",
    "decay_rate",
    "settle_time",
    "Uncertainty",
    "CONSTRAINTS",
    "EXIT_CODES",
    "ISOLATION_KEY",
    "CRITERIA",
    "check_start",
    "TuneRequest",
    "TunePlan",
    "Tuning",
    "RUNNERS",
    "RIGS",
    "plan_tuning",
    "run_tuning",
    "model_reference",
]
