"""The corrected criteria as ``tmd tune`` options (mean-corrected, extracted-corrected),
and the virtual rig's true criterion in steady state (tmd.tuning_bias.true_steady_state,
true_optimum) that says whether a tuning on them lands on the true optimum."""

import json

import numpy as np
import pytest

import tmd
from tmd import models, tuning
from tmd.cli import main
from tmd.tuning_bias import RecordingRig, bias_sweep, true_optimum, true_steady_state
from tmd.virtual import Nonidealities

V = 1.5  # the default disturbance: half the drive limit of the shipped parameters
F = 30.0
CORRECTED = {"mean-corrected": "J_ctrl_mean", "extracted-corrected": "J_extracted"}


@pytest.fixture(scope="module")
def params():
    return tmd.load_params()


def _points(params, f=F):
    t = params.tmd
    k = t.I2 * (2 * np.pi * f) ** 2
    kp0 = float(models.kp_for_stiffness(k, t.k_rod, params.gain))
    return [tuning.Point(kp0 + (s - 1) * k / params.gain, d)
            for s, d in ((0.8, 0.0164), (1.0, 0.0164), (1.2, 0.03), (0.9, 0.008))]


def test_tune_help_names_the_corrected_criteria(capsys):
    with pytest.raises(SystemExit) as done:
        main(["tune", "--help"])
    assert done.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in CORRECTED:
        assert f"{name}:" in text
    assert "the correction's target" in text


@pytest.mark.parametrize("name", list(CORRECTED))
def test_on_the_model_a_corrected_criterion_is_its_target(tmp_path, name):
    """The model has no actuator lead and no encoder resonance: the corrected criterion
    is the plain one, and the tuning is the same."""
    out = {}
    for crit in (name, name.removesuffix("-corrected")):
        path = tmp_path / f"{crit}.json"
        assert main(["tune", "--freq", "30", "--criterion", crit, "--protocol", "steady",
                     "--json", str(path)]) == 0
        out[crit] = json.loads(path.read_text())
    got, plain = out[name], out[name.removesuffix("-corrected")]
    assert got["criterion"] == CORRECTED[name] and got["criterion_name"] == name
    assert got["stop_reason"] == "converged"
    for k in ("Kp2", "D2", "J"):
        assert got[k] == plain[k]
    assert got["model_key"] == CORRECTED[name]


@pytest.mark.parametrize("rig", ["virtual", "ebox"])
def test_a_corrected_criterion_is_refused_on_a_rig_without_the_dynamics(tmp_path, capsys, rig):
    (tmp_path / "runs").mkdir()
    path = tmp_path / "out.json"
    args = ["tune", "--rig", rig, "--ideal", "--freq", "30", "--criterion",
            "extracted-corrected", "--runs", str(tmp_path / "runs"), "--json", str(path)]
    if rig == "ebox":
        args.append("--emulate")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "tmd: error: --criterion extracted-corrected" in err and "--ideal" in err
    assert "use --criterion extracted" in err
    assert not path.exists() and not any((tmp_path / "runs").iterdir())


def test_the_library_refuses_a_corrected_criterion_on_an_ideal_virtual_rig(params):
    rig = tmd.virtual.VirtualRig(params, nonideal=Nonidealities(actuator_zero=False))
    with pytest.raises(tuning.TuningError, match="payload motor's lead"):
        tmd.tuning_rig.RigExperiment(params, rig, F, "mean-corrected", disturbance_V=V)
    # the plain criterion is fine there, and the corrected one on the full rig
    tmd.tuning_rig.RigExperiment(params, rig, F, "mean", disturbance_V=V)
    tmd.tuning_rig.RigExperiment(params, tmd.virtual.VirtualRig(params), F, "mean-corrected",
                                 disturbance_V=V)


@pytest.mark.parametrize("nonideal, rtol", [(Nonidealities.none(), 5e-4),
                                            (Nonidealities(), 3e-3)])
def test_the_true_steady_state_is_what_the_rigs_true_states_give(params, nonideal, rtol):
    """Against the simulated windows' true criteria (:func:`bias_sweep`): on the ideal rig
    seen within 1e-4 (the window's residual transient), with every non-ideality within
    1.1e-3 (noise and quantization; the rms within 0.5 %, which they raise)."""
    pts = _points(params)
    ss = true_steady_state(params, F, pts, disturbance_V=V, nonideal=nonideal)
    sw = bias_sweep(params, RecordingRig(params, "tmd", nonideal=nonideal, seed=1), F, pts,
                    disturbance_V=V, max_seconds=60.0)
    assert ss["stable"].all()
    for key in ("J_ctrl_mean", "J_extracted", "J_isolation"):
        np.testing.assert_allclose(ss[key], sw[f"true.{key}"], rtol=rtol)
    np.testing.assert_allclose(ss["rms_theta1"], sw["true.rms_theta1"], rtol=max(rtol, 6e-3))


def test_the_true_steady_state_is_nan_where_the_sampled_loop_is_unstable(params):
    t = params.tmd
    # a motor that more than cancels the rod: negative effective stiffness
    kp = float(models.kp_for_stiffness(-0.5 * t.k_rod, t.k_rod, params.gain))
    ss = true_steady_state(params, F, [tuning.Point(kp, 0.01)], disturbance_V=V)
    assert not ss["stable"][0] and np.isnan(ss["J_ctrl_mean"][0])


def test_mean_corrected_on_the_virtual_rig_lands_on_the_true_optimum(tmp_path, params):
    """``tmd tune --rig virtual --criterion mean-corrected`` at 30 Hz: the true booked
    power at the set it lands on within 0.5 % of the true optimum's over Kp2 and D2 (seen:
    0.27128 against 0.27154, 0.1 % below); the optimum inside its search box."""
    (tmp_path / "runs").mkdir()
    path = tmp_path / "out.json"
    assert main(["tune", "--rig", "virtual", "--freq", "30", "--criterion", "mean-corrected",
                 "--runs", str(tmp_path / "runs"), "--json", str(path)]) == 0
    out = json.loads(path.read_text())
    assert out["criterion"] == "J_ctrl_mean_corrected" and out["stop_reason"] == "converged"
    best = true_optimum(params, F, disturbance_V=V, safety=tuning.Safety(params, F, V, delay=1))
    assert not best["on_edge"]
    landed = true_steady_state(params, F, [tuning.Point(out["Kp2"], out["D2"])],
                               disturbance_V=V)["J_ctrl_mean"][0]
    assert landed <= best["J_ctrl_mean"] * (1 + 1e-9)
    assert landed > best["J_ctrl_mean"] * (1 - 0.005), (landed, best)
    # the corrected criterion the rig measured there reads the true one within 1.5 %
    # (the booked power's residual, the book's bias section: +0.6 to +0.9 %)
    assert out["J"] == pytest.approx(landed, rel=0.015)


def test_without_noise_the_corrected_criteria_are_the_true_ones(params):
    """The corrected criteria's residual (0.6-0.9 % of the booked power over the true one,
    the book's bias section before) was the reference's: the product of each sample's
    mean torque and mean velocity is not the mean of their product. On the rig with its
    actuator zero, encoder resonance and delay but no noise or quantization, the
    corrected criteria equal the exact time averages within 1e-4 (seen: 0.99999-1.00009);
    the per-sample products read 0.9 % (booked) and 0.2 % (extracted) below them."""
    ni = Nonidealities(adc=False, encoder_quantization=False, dac_quantization=False)
    pts = _points(params)[:3]
    ss = true_steady_state(params, F, pts, disturbance_V=V, nonideal=ni)
    sw = bias_sweep(params, RecordingRig(params, "tmd", nonideal=ni, seed=1), F, pts,
                    disturbance_V=V, max_seconds=60.0)
    for key in ("J_ctrl_mean", "J_extracted"):
        np.testing.assert_allclose(sw[f"measured.{key}_corrected"], ss[key], rtol=3e-4)
        np.testing.assert_allclose(sw[f"true.{key}"], ss[key], rtol=3e-4)
    assert np.all(ss["J_ctrl_mean_per_sample"] / ss["J_ctrl_mean"] < 0.995)
