"""Tuning for isolation directly: the payload's motion at the disturbance (the encoder's
lock-in), against maximal dissipation and the controller off, on the sampled twin of the
rig (the E-box's loop with its delay, measured as the rig measures)."""

import math

import pytest

import tmd
from tmd import tuning, tuning_rig
from tmd.simulate import Protocol

PARAMS = tmd.load_params()
V = 1.5


@pytest.mark.parametrize("freq,limit", [(30.0, 0.62), (33.0, 0.645)])
def test_isolation_tuning_quiets_the_payload_where_dissipation_does_not(freq, limit):
    """Tuned on isolation the payload moves about 0.6 times as much as with the
    controller off; tuned on the extracted power, about as much (0.94 and 1.05). Half
    is out of reach: the rod's own damping d2 bounds the absorber's depth (with
    d2 = 0 the best safe set gives 0.49 at 30 Hz and 0.50 at 33 Hz), and D2 may not go
    negative."""
    safety = tuning.Safety(PARAMS, freq, V)
    iso = tuning_rig.SampledModelExperiment(PARAMS, freq, "isolation", disturbance_V=V)
    (off,) = iso.measure([tuning.Point(0.0, 0.0)])
    r = tuning.tune(iso, safety, iterations=20)
    assert r.stop_reason == "boundary" and r.active_constraint == "d2-floor"
    assert r.point.D2 == pytest.approx(tuning.d2_floor(PARAMS, freq), rel=0.01)
    assert r.rms_theta1 / off.rms_theta1 < limit
    assert all(not safety.check(m.point) for m in r.experiments)
    ext = tuning.tune(tuning_rig.SampledModelExperiment(PARAMS, freq, "extracted",
                                                        disturbance_V=V), safety)
    (at,) = iso.measure([ext.point])
    assert at.rms_theta1 / off.rms_theta1 > 0.9
    # the criterion is the payload's motion, nothing else
    assert r.J == pytest.approx(V * PARAMS.gain / (PARAMS.tmd.I1 * (2 * math.pi * freq) ** 2
                                                   * math.sqrt(2) * r.rms_theta1), rel=2e-3)


def test_isolation_on_the_model_runner():
    """The model runner's isolation criterion is the torque over a free payload's rms."""
    f = 30.0
    proto = Protocol.parse("steady", amplitude=V * PARAMS.gain)
    ex = tuning.ModelExperiment(PARAMS, f, proto, "isolation")
    (m,) = ex.measure([tuning.Point(-7.0, 1e-3)])
    w = 2 * math.pi * f
    assert m.J == pytest.approx(proto.amplitude / (PARAMS.tmd.I1 * w * w * math.sqrt(2)
                                                   * m.rms_theta1), rel=1e-12)
    with pytest.raises(tuning.TuningError, match="isolation"):
        tuning.WhiteNoiseExperiment(PARAMS, "isolation")
