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
is commanded, at every corner of a box of model error (:class:`Uncertainty`; on a
rig by default :data:`RIG_UNCERTAINTY`, I2 and k_rod +-10 %, the gain +-5 %, one more
sample of delay; on the model, which is its own twin, none): the effective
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

A tuning as ``tmd tune`` runs it:

- :class:`TuneRequest` -- what a tuning is asked to do (the options of ``tmd tune``);
- :func:`plan_tuning` -- check every setting of a request and resolve its defaults, as a
  :class:`TunePlan`, before any experiment runs;
- :class:`TunePlan` -- a checked request: the values it resolves to;
- :func:`run_tuning` -- build the tuning a request asks for and run it;
- :class:`Tuning` -- what :func:`run_tuning` returns;
- :func:`model_reference` -- the model's grid optimum over the sets the tuner may command,
  and its least payload motion there, for comparison;
- :data:`RUNNERS` -- the update laws ``tmd tune --method`` names (extremum seeking too);
- :data:`RIGS` -- where ``tmd tune --rig`` runs its experiments;
- :data:`RIG_UNCERTAINTY` -- the model error a set must survive on a rig by default;
- :data:`BIASED_ON_A_RIG` -- the criteria a rig measures biased by its actuator lead and
  encoder resonance, uncorrected.

The tuner and its laws:

- :func:`tune` -- run an update law on an experiment, every set checked by a
  :class:`Safety` first;
- :class:`TuneResult` -- where the tuner ended, why, and everything it measured;
- :data:`METHODS` -- the update laws of :func:`tune`;
- :data:`EXIT_CODES` -- each stop reason and the exit status of ``tmd tune`` it gives;
- :func:`thesis_law` -- the update law as printed, (4.3)-(4.10);
- :class:`ThesisSettings` -- its settings (4.2): perturbations and damped-Newton factors;
- :func:`newton_law` -- the sound maximizer: Newton on a local quadratic model, in a
  trust region;
- :class:`NewtonSettings` -- its settings;
- :class:`Point` -- a set of the TMD controller's gains: Kp2 [V/rad], D2 [V s/rad];
- :class:`Measurement` -- what one experiment returned;
- :exc:`TuningError` -- bad input to the tuner (a frequency, a start point, a setting).

Experiments and criteria on the model:

- :class:`ModelExperiment` -- each experiment a simulation under a protocol;
- :class:`WhiteNoiseExperiment` -- the stationary response to white-noise torque on the
  payload;
- :data:`CRITERIA` -- the criteria the tuner maximizes, by command-line name;
- :data:`ISOLATION_KEY` -- the criterion that tunes for isolation directly.

Where the tuner starts:

- :func:`default_start` -- a start from the disturbance frequency alone, made safe;
- :func:`absorber_point` -- the gains of an absorber of a given share of the tuned
  stiffness and a given relative damping;
- :func:`d2_floor` -- the smallest D2 the tuner starts from [V s/rad];
- :func:`check_start` -- a start, checked, or the default one;
- :func:`check_rod` -- the rod's stiffness [N m/rad] and damping [N m s/rad] to tune with.

The safety check:

- :class:`Safety` -- checks a set of gains before it is commanded, over a box of model
  uncertainty;
- :class:`Uncertainty` -- that box: how far the true rig may be from its files;
- :data:`CONSTRAINTS` -- the constraints :class:`Safety` checks, in the order it reports
  them;
- :func:`sampled_closed_loop` -- the transition matrix of the closed loop as the E-box
  runs it;
- :func:`decay_rate` -- the slowest decay rate [1/s] of a sampled loop;
- :func:`settle_time` -- the time [s] for the slowest mode of the sampled closed loop to
  decay.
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
