"""The tuner with the identified model as its prior (method "prior"): the model's
best safe set first, the rig correcting only the model's offset and gradient."""

import math

import numpy as np
import pytest

import tmd
from tmd import study, tuning, tuning_rig
from tmd.simulate import Protocol
from tmd.virtual import Nonidealities, VirtualRig

PARAMS = tmd.load_params()
V = 1.5
PROTO = Protocol.parse("rest-5s", amplitude=PARAMS.gain * V)
GOAL = (8, 30.0)  # experiments and rig-seconds to within 1 % (the tuner issue's goal)


def _safe_grid_optimum(safety, freq, key="J_ctrl_mean", n=81, d2=None):
    kp, D = study.default_active_axes(PARAMS, freq, n)
    st = study.active_study(PARAMS, freq, PROTO, kp, D, d2=d2)
    KP, DD = np.meshgrid(kp, D, indexing="ij")
    return float(np.nanmax(np.where(safety.safe(KP, DD), st.maps[key], np.nan)))


@pytest.mark.parametrize("freq", [30.0, 45.0])
def test_on_the_model_the_prior_is_the_optimum(freq):
    """The prior is the experiment itself: its best safe set, measured, checked by two
    probes, is the optimum (3 experiments; Newton needs 30 at 30 Hz)."""
    safety = tuning.Safety(PARAMS, freq, V, d2=0.0)
    ex = tuning.ModelExperiment(PARAMS, freq, PROTO, "extracted", d2=0.0)
    r = tuning.tune(ex, safety, method="prior", prior=ex)
    assert r.stop_reason == "converged" and r.exit_code == 0
    assert len(r.experiments) <= 4
    assert r.J >= _safe_grid_optimum(safety, freq, "J_extracted", d2=0.0) * (1 - 1e-3)
    assert all(not safety.check(m.point) for m in r.experiments)


def test_the_prior_stops_on_the_safe_edge_and_says_so():
    """100 Hz, mean criterion, the files trusted: the maximum lies beyond the sampled
    loop's edge; the prior lands on the best safe set and calls it a boundary."""
    f = 100.0
    safety = tuning.Safety(PARAMS, f, V, uncertainty=tuning.Uncertainty.none(),
                           decay_time=math.log(100) / (1e-4 * 2048))
    ex = tuning.ModelExperiment(PARAMS, f, PROTO, "mean")
    r = tuning.tune(ex, safety, method="prior", prior=ex)
    assert r.stop_reason == "boundary" and r.active_constraint == "sampled-loop"
    assert r.J >= _safe_grid_optimum(safety, f) * (1 - 1e-3)


def test_the_prior_needs_its_model():
    safety = tuning.Safety(PARAMS, 30.0, V)
    ex = tuning.ModelExperiment(PARAMS, 30.0, PROTO, "mean")
    with pytest.raises(tuning.TuningError, match="prior"):
        tuning.tune(ex, safety, method="prior")


def _on_rig(freq, method, start=None, seed=1, criterion="mean"):
    safety = tuning.Safety(PARAMS, freq, V, delay=1)
    twin = tuning_rig.SampledModelExperiment(PARAMS, freq, criterion, disturbance_V=V)
    rig = VirtualRig(PARAMS, "tmd", nonideal=Nonidealities(), seed=seed)
    with tuning_rig.RigExperiment(PARAMS, rig, freq, criterion, disturbance_V=V) as ex:
        settings = (tuning.NewtonSettings.for_prior() if method == "prior"
                    else tuning.NewtonSettings.for_rig())
        r = tuning.tune(ex, safety, method=method, start=start, prior=twin, iterations=15,
                        newton=settings)
    assert all(not safety.check(m.point) for m in r.experiments)
    return r


def _goal(freq):
    """The prior on the virtual rig (all non-idealities, the mean criterion) against
    Newton from the default start, the reference the best J Newton measured: within
    1 % in at most 8 experiments and 30 rig-seconds, from the default start and from
    4x the tuned stiffness (a start the prior never commands; at 33 Hz the safety
    refuses it), in fewer experiments than Newton's in all and its end as high."""
    newton = _on_rig(freq, "newton")
    J_opt = max(m.J for m in newton.experiments)
    prior = _on_rig(freq, "prior")
    n, secs = prior.to_within(J_opt)
    assert prior.stop_reason == "converged", prior.iterations[-1]
    assert n is not None and n <= GOAL[0] and secs <= GOAL[1], (n, secs)
    assert newton.to_within(J_opt)[0] > n  # what the prior saves
    assert len(prior.experiments) < len(newton.experiments)
    assert prior.J >= (1 - 0.01) * J_opt
    far = tuning.absorber_point(PARAMS, freq, stiffness=4.0, zeta=0.1)
    r = _on_rig(freq, "prior", start=far)
    assert r.start == far and r.experiments[0].point != far
    n, secs = r.to_within(J_opt)
    assert n is not None and n <= GOAL[0] and secs <= GOAL[1], (n, secs)


def test_the_prior_meets_the_goal_on_the_virtual_rig_at_33_hz():
    _goal(33.0)


@pytest.mark.long  # a minute of wall time on a loaded machine
def test_the_prior_meets_the_goal_on_the_virtual_rig_at_30_hz():
    _goal(30.0)


def test_a_prior_stopped_before_its_first_iteration_ends_keeps_its_best_set():
    """Old: a stop (a signal, the rig's end) during the prior's first probes left the
    result without a point (AttributeError, the run's JSON never written). Now the
    result is the best set measured so far."""
    f = 30.0
    safety = tuning.Safety(PARAMS, f, V, d2=0.0)
    model = tuning.ModelExperiment(PARAMS, f, PROTO, "mean", d2=0.0)

    class StopsAfterOne:
        n = 0

        def measure(self, points):
            out = []
            for p in points:
                self.n += 1
                if self.n > 1:
                    out.append(tuning.Measurement(p, math.nan, aborted="the rig stopped"))
                    break
                out.extend(model.measure([p]))
            return out

    r = tuning.tune(StopsAfterOne(), safety, method="prior", prior=model)
    assert r.stop_reason == "aborted" and len(r.experiments) == 1
    assert r.point == r.experiments[0].point and math.isfinite(r.J) and r.J > 0
