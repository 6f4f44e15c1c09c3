"""The criterion measured through the rig's sensors and actuator against the one from its
true states (tmd.tuning_bias), and the corrected criteria (tmd.tuning_rig)."""

import dataclasses
import math

import numpy as np
import pytest

import tmd
from tmd import models, tuning, tuning_rig
from tmd.tuning_bias import RecordingRig, bias_sweep, peak
from tmd.virtual import Nonidealities

V = 1.5
F = 30.0
D2 = 0.0164  # V s/rad: near the sampled twin's most booked power at 30 Hz (stage rig_bias)


@pytest.fixture(scope="module")
def params():
    return tmd.load_params()


def _kp(params, share, f=F):
    t = params.tmd
    k = t.I2 * (2 * np.pi * f) ** 2
    return float(models.kp_for_stiffness(k, t.k_rod, params.gain)) + (share - 1) * k / params.gain


def _only(name):
    return Nonidealities(**{f.name: f.name == name for f in dataclasses.fields(Nonidealities)})


def _sweep(params, nonideal, shares, f=F):
    rig = RecordingRig(params, "tmd", nonideal=nonideal, seed=1)
    return bias_sweep(params, rig, f, [tuning.Point(_kp(params, s, f), D2) for s in shares],
                      disturbance_V=V, max_seconds=60.0)


def test_rig_dynamics_are_the_lead_and_the_resonance_of_rig_toml(params):
    r = params.rig
    act, enc = tuning_rig.rig_dynamics(params, 1e-6)
    assert act == pytest.approx(1.0, abs=1e-9) and enc == pytest.approx(1.0, abs=1e-9)
    # at the zero: (1 + j) / (1 + j / 4)
    act, _ = tuning_rig.rig_dynamics(params, 2 * math.pi * r.actuator_zero)
    assert abs(act) == pytest.approx(math.sqrt(2) / math.sqrt(1 + 1 / 16), rel=1e-12)
    # at the encoder's resonance: 1 / (2 j ze)
    _, enc = tuning_rig.rig_dynamics(params, 2 * math.pi * r.encoder_resonance)
    assert enc == pytest.approx(1 / (2j * r.encoder_damping), rel=1e-12)


def test_the_ideal_rig_measures_its_true_criterion(params):
    sw = _sweep(params, Nonidealities.none(), (0.8, 1.2))
    for key in ("J_ctrl_mean", "J_extracted", "J_isolation"):
        np.testing.assert_allclose(sw[f"measured.{key}"], sw[f"true.{key}"], rtol=3e-3)
    np.testing.assert_allclose(sw["measured.rms_theta1"], sw["true.rms_theta1"], rtol=1e-9)
    assert sw["off.measured_rms"] == pytest.approx(sw["off.true_rms"], rel=1e-9)


def test_the_actuator_zero_alone_biases_the_measured_criterion_and_the_correction_removes_it(
        params):
    sw = _sweep(params, _only("actuator_zero"), (1.0,))
    (mean_m, mean_c, mean_t, ext_m, ext_c, ext_t) = (
        sw[k][0] for k in ("measured.J_ctrl_mean", "measured.J_ctrl_mean_corrected",
                           "true.J_ctrl_mean", "measured.J_extracted",
                           "measured.J_extracted_corrected", "true.J_extracted"))
    # measured about a tenth low (seen: 0.9008 of the true mean, 0.8954 of the extracted);
    # corrected, the extracted power within 0.5 % (seen: 0.9989). The booked power's
    # correction also turns the angles by the encoders' resonance (0.19 degrees at 30 Hz),
    # which this rig lacks, and its relative velocity is that sensitive (seen: 1.0105)
    assert 0.85 < mean_m / mean_t < 0.95 and 0.85 < ext_m / ext_t < 0.95
    assert ext_c / ext_t == pytest.approx(1.0, abs=0.005)
    assert mean_c / mean_t == pytest.approx(1.0, abs=0.02)


def test_on_the_nonideal_rig_the_measured_peak_is_soft_and_the_corrected_one_is_not(params):
    shares = np.linspace(0.6, 1.4, 5)
    sw = _sweep(params, Nonidealities(), shares)
    t, m, c = (sw[k] for k in ("true.J_ctrl_mean", "measured.J_ctrl_mean",
                               "measured.J_ctrl_mean_corrected"))
    # the measured criterion is 12-16 % below the true one (stage rig_bias: 0.864 at the peak)
    assert np.all((m / t > 0.80) & (m / t < 0.92))
    # corrected within 2 % (stage: +0.9 % at the peak)
    np.testing.assert_allclose(c, t, rtol=0.02)
    s_true, s_meas, s_corr = (peak(shares, y)[0] for y in (t, m, c))
    assert 0.9 < s_true < 1.15
    assert s_meas < s_true - 0.15  # the measured peak on a softer TMD (stage: 0.73 vs 1.01)
    assert abs(s_corr - s_true) < 0.15
    # the payload moves more at the measured peak than at the true one
    rms = sw["true.rms_theta1"]
    assert np.interp(s_meas, shares, rms) > np.interp(s_true, shares, rms)


def test_the_twin_has_no_dynamics_to_correct(params):
    tw = tuning_rig.SampledModelExperiment(params, F, "mean-corrected", disturbance_V=V)
    (m,) = tw.measure([tuning.Point(_kp(params, 1.0), D2)])
    assert m.criteria["J_ctrl_mean_corrected"] == m.criteria["J_ctrl_mean"] == m.J
    assert m.criteria["J_extracted_corrected"] == m.criteria["J_extracted"]


def test_peak_is_the_vertex_inside_and_the_sample_on_the_edge():
    x = np.linspace(0, 1, 6)
    assert peak(x, -(x - 0.47) ** 2)[0] == pytest.approx(0.47, abs=1e-12)
    assert peak(x, x) == (1.0, 5)


def test_the_recording_rig_records_the_same_in_compiled_stretches(params):
    """The true states and currents of a tuning's run are the same, to the bit, whether
    the loop ran its held stretches compiled or every sample through exchange()."""

    class SampleBySample(RecordingRig):
        run_span = None

    out = []
    for cls in (RecordingRig, SampleBySample):
        rig = cls(params, "tmd", seed=2)
        with tuning_rig.RigExperiment(params, rig, F, "mean", disturbance_V=V,
                                      max_seconds=20.0) as ex:
            ex.measure([tuning.Point(_kp(params, s), D2) for s in (0.9, 1.1)])
        n = ex.run.y.shape[0]
        out.append((rig.x[: n + 1], rig.current[:n], ex.windows))
    (x_fast, i_fast, w_fast), (x_slow, i_slow, w_slow) = out
    assert w_fast == w_slow and len(w_fast) >= 2
    np.testing.assert_array_equal(x_fast, x_slow)
    np.testing.assert_array_equal(i_fast, i_slow)
    assert np.any(x_fast[-1] != 0)
