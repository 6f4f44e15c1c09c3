"""What a tuning returns, and the exit status of each stop reason."""

from __future__ import annotations

import dataclasses
import math

from .base import Point


#: The update laws of :func:`tmd.tuning.tune`: the printed law, the Newton maximizer, and the
#: tuner with the identified model as its prior.
METHODS = ("thesis", "newton", "prior")

#: Each stop reason of :func:`tune` and the exit status of ``tmd tune`` it gives. Only a
#: tuning that converged (a maximum inside the safe set, to the law's tolerance) exits 0;
#: 2 is bad input (any command).
EXIT_CODES = {
    "converged": 0,
    "boundary": 3,  # the maximum lies outside the safe set: stopped on its edge
    "iterations": 4,  # the iteration limit (or, for extremum seeking, its run length)
    "no-progress": 5,  # no step raised J (noise, a flat or rough criterion)
    "refused": 6,  # the law asked for a set the safety check refused
    "nan": 7,  # a measurement failed
    "limit": 8,  # a run hit the amplifiers' current limit
    "aborted": 9,  # the rig stopped
    "interrupted": 130,  # Ctrl-C (128 + SIGINT)
}


@dataclasses.dataclass
class TuneResult:
    """The tuner's result: where it ended, why, and everything it measured.

    Attributes
    ----------
    method : str
        The update law (:data:`METHODS`).
    start, point : Point
        The first set and the set it ended on: Kp2 [V/rad], D2 [V s/rad].
    J : float
        The tuning's own criterion at `point` (the one it maximized, e.g. ``mean``):
        not the map ``J`` of a study or of ``Measurement.criteria``, which is the share
        dissipated in the rod's damper d2.
    rms_theta1 : float
        rms of the payload angle at `point` [rad].
    stop_reason : str
        Why it stopped (a key of :data:`EXIT_CODES`).
    iterations : list of dict
        Each iteration's set, criterion, trust radius and step.
    experiments : list of Measurement
        Every experiment, in order.
    k_eff, d_eff : float
        The effective stiffness [N m/rad] and added damping [N m s/rad] at `point`.
    active_constraint : str
        The safety constraint a "boundary" or "refused" stop ran into ("" otherwise).
    """

    method: str
    start: Point
    point: Point
    J: float
    rms_theta1: float
    stop_reason: str
    iterations: list
    experiments: list  # Measurement, in order
    k_eff: float
    d_eff: float
    active_constraint: str = ""  # the constraint of a "boundary" (or "refused") stop

    def __repr__(self) -> str:
        return (f"TuneResult({self.method}: {self.stop_reason} after {len(self.experiments)} "
                f"experiments, {self.rig_seconds:.3g} rig-s; Kp2 = {self.point.Kp2:.4g} V/rad, "
                f"D2 = {self.point.D2:.4g} V s/rad, J = {self.J:.4g}; the experiments and "
                f"iterations in .experiments, .iterations)")

    @property
    def success(self) -> bool:
        """True only when the tuning converged."""
        return self.stop_reason == "converged"

    @property
    def exit_code(self) -> int:
        """The exit status of ``tmd tune`` for this stop (:data:`EXIT_CODES`)."""
        return EXIT_CODES[self.stop_reason]

    @property
    def rig_seconds(self) -> float:
        return float(sum(m.seconds for m in self.experiments))

    def to_within(self, J_opt: float, rel: float = 0.01) -> tuple[int | None, float | None]:
        """Experiments and rig-seconds until a measured J came within `rel` of `J_opt`
        (None, None if none did)."""
        seconds = 0.0
        for n, m in enumerate(self.experiments, 1):
            seconds += m.seconds
            if math.isfinite(m.J) and m.J >= J_opt - rel * abs(J_opt):
                return n, seconds
        return None, None

    def as_dict(self) -> dict:
        return {"method": self.method, "Kp2": self.point.Kp2, "D2": self.point.D2,
                "k_eff": self.k_eff, "d_eff": self.d_eff, "J": self.J,
                "rms_theta1": self.rms_theta1, "stop_reason": self.stop_reason,
                "active_constraint": self.active_constraint, "exit_code": self.exit_code,
                "start": dataclasses.asdict(self.start), "iterations": self.iterations,
                "experiments": [m.as_dict() for m in self.experiments],
                "n_experiments": len(self.experiments), "rig_seconds": self.rig_seconds}
