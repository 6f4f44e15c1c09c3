"""Honest stops and robust safety: the stop reasons (boundary, converged), the exit
codes of ``tmd tune``, the checks of its options, and the safety's box of model error."""

import json
import math

import numpy as np
import pytest

import tmd
from conftest import run_tmd
from tmd import study, tuning
from tmd.simulate import Protocol

PARAMS = tmd.load_params()
V = 1.5
PROTO = Protocol.parse("rest-5s", amplitude=PARAMS.gain * V)
#: The safety as it was: the files trusted, a spectral radius below 1 - 1e-4.
NOMINAL = dict(uncertainty=tuning.Uncertainty.none(),
               decay_time=math.log(100) / (1e-4 * 2048))


def _safe_grid_optimum(safety, freq, key="J_ctrl_mean", n=81):
    kp, D = study.default_active_axes(PARAMS, freq, n)
    st = study.active_study(PARAMS, freq, PROTO, kp, D, d2=safety.d2)
    KP, DD = np.meshgrid(kp, D, indexing="ij")
    return float(np.nanmax(np.where(safety.safe(KP, DD), st.maps[key], np.nan)))


def test_a_maximum_outside_the_safe_set_is_a_boundary_stop_on_the_safe_optimum():
    """100 Hz, mean criterion: the model's maximum lies beyond the sampled loop's edge.
    The tuner slides along the edge to the best safe set and says so: "boundary", the
    sampled loop the active constraint, J within 0.1 % of the best safe grid point
    (it used to stop 2.6 % short and call it converged)."""
    f = 100.0
    safety = tuning.Safety(PARAMS, f, V, **NOMINAL)
    r = tuning.tune(tuning.ModelExperiment(PARAMS, f, PROTO, "mean"), safety, iterations=15)
    assert r.stop_reason == "boundary"
    assert r.active_constraint == "sampled-loop"
    assert r.exit_code == 3 and not r.success
    assert r.J >= _safe_grid_optimum(safety, f) * (1 - 1e-3)
    assert all(not safety.check(m.point) for m in r.experiments)
    assert r.iterations[-1]["active_constraint"] == "sampled-loop"


@pytest.mark.parametrize("freq", [30.0, 45.0])
def test_a_maximum_inside_the_safe_set_converges(freq):
    safety = tuning.Safety(PARAMS, freq, V)
    r = tuning.tune(tuning.ModelExperiment(PARAMS, freq, PROTO, "mean", d2=0.0),
                    tuning.Safety(PARAMS, freq, V, d2=0.0))
    assert r.stop_reason == "converged" and r.success and r.exit_code == 0
    assert r.active_constraint == ""
    assert safety.violated(r.point) == ""


@pytest.mark.parametrize("D2", [0.0, 1e-300, -1e-4])
def test_a_start_at_no_damping_is_refused(D2):
    safety = tuning.Safety(PARAMS, 70.0, V, d2=0.0)
    ex = tuning.ModelExperiment(PARAMS, 70.0, PROTO, "mean", d2=0.0)
    start = tuning.Point(tuning.default_start(PARAMS, 70.0, safety=safety).Kp2, D2)
    with pytest.raises(tuning.TuningError, match="floor"):
        tuning.tune(ex, safety, start=start)
    floor = tuning.d2_floor(PARAMS, 70.0)
    assert floor == pytest.approx(2e-3 * PARAMS.tmd.I2 * 2 * math.pi * 70 / PARAMS.gain)


@pytest.mark.parametrize("freq", [90.0, 100.0])
def test_a_file_that_overstates_I2_never_commands_an_unstable_set(freq):
    """The parameter file's I2 10 % above the true rig's: every set the tuner commands
    (from the default start, on the true rig) decays to 1 % within 2 s on the true rig,
    or the tuner refuses to start. With the files trusted, it commanded sets that
    grow (spectral radius 1.0004 at 90 Hz, 1.0008 at 100 Hz)."""
    true = PARAMS.replace("tmd", I2=PARAMS.tmd.I2 / 1.1)
    safety = tuning.Safety(PARAMS, freq, V)
    ex = tuning.ModelExperiment(true, freq, PROTO, "mean")
    try:
        r = tuning.tune(ex, safety, iterations=15)
    except tuning.TuningError as exc:
        assert "no safe start" in str(exc) and "--uncertainty" in str(exc)
        return
    assert r.experiments
    fs = PARAMS.ebox.sample_rate
    for m in r.experiments:
        M = tuning.sampled_closed_loop(true, m.point.Kp2, m.point.D2)
        assert tuning.decay_rate(M, fs) >= math.log(100) / 2.0, m.point


def test_at_5_hz_the_default_box_admits_nothing_and_says_why():
    """At 5 Hz the motor cancels 99 % of the rod: 10 % of k_rod is ten times the tuned
    stiffness, so no set is stiff enough at the box's soft corner."""
    safety = tuning.Safety(PARAMS, 5.0, V)
    with pytest.raises(tuning.TuningError, match="no safe start.*effective stiffness.*"
                       "worst corner.*statically unstable.*--uncertainty"):
        tuning.default_start(PARAMS, 5.0, safety=safety)
    ok = tuning.Safety(PARAMS, 5.0, V, uncertainty=tuning.Uncertainty(0.1, 0.002, 0.0, 1))
    assert not ok.check(tuning.default_start(PARAMS, 5.0, safety=ok))


def test_the_box_is_checked_at_its_corners():
    box = tuning.Uncertainty()
    corners = box.corners()
    assert len(corners) == 17 and corners[0] == (1.0, 1.0, 1.0, 0)  # nominal, 16 corners
    assert {c[3] for c in corners} == {0, 1}
    assert len(tuning.Uncertainty.none().corners()) == 1
    with pytest.raises(tuning.TuningError, match="share"):
        tuning.Uncertainty(I2=1.5)
    # sets the trusted files admit and one more sample of delay does not
    f = 90.0
    trusted = tuning.Safety(PARAMS, f, V, uncertainty=tuning.Uncertainty.none())
    late = tuning.Safety(PARAMS, f, V, uncertainty=tuning.Uncertainty(0, 0, 0, 1))
    kp, D = study.default_active_axes(PARAMS, f, 21)
    KP, DD = np.meshgrid(kp, D, indexing="ij")
    only = trusted.safe(KP, DD) & ~late.safe(KP, DD)
    assert only.any()
    i = tuple(np.argwhere(only)[0])
    why = late.check(tuning.Point(KP[i], DD[i]))
    assert "sampled closed loop" in why and "2 samples of delay" in why
    assert late.violated(tuning.Point(KP[i], DD[i])) == "sampled-loop"


def test_the_sampled_loop_with_more_delay_is_the_loop_with_a_longer_queue():
    """delay 2: the output acts two samples after it was computed. Checked against a
    step-by-step run of the same loop."""
    Kp2, D2 = -8.0, 1.5e-3
    M = tuning.sampled_closed_loop(PARAMS, Kp2, D2, delay=2)
    assert M.shape == (10, 10)
    M1 = tuning.sampled_closed_loop(PARAMS, Kp2, D2, delay=1)
    x = np.zeros(10)
    x[0] = 1e-3
    y = np.zeros(8)
    y[0] = 1e-3
    # delay 2 from the state of delay 1 with the queue's second slot holding u[k-2]
    hist = []
    for _ in range(50):
        x = M @ x
        hist.append(x[:4].copy())
    # the same by hand: x_{k+1} = Ad x_k + Bd u_{k-2}
    Ad, Bd, _ = tuning._held_mechanics(PARAMS)
    fs = PARAMS.ebox.sample_rate
    pl = PARAMS.payload
    s = np.zeros(4)
    s[0] = 1e-3
    prev = np.zeros(2)
    u = [np.zeros(2), np.zeros(2)]
    for k in range(50):
        e = s[0] - s[1]
        out = np.array([-(pl.K1 * s[0] + pl.D1 * fs * (s[0] - prev[0])),
                        Kp2 * e + D2 * fs * (e - prev[1])])
        s_new = Ad @ s + Bd @ u[-1]
        u = [out, u[0]]
        prev = np.array([s[0], e])
        s = s_new
        np.testing.assert_allclose(s, hist[k], rtol=1e-9, atol=1e-15)
    assert M1.shape == (8, 8)


def test_settle_time_is_the_sampled_loops():
    """From the sampled loop with the E-box's delay: the decay to 1 % of its slowest mode."""
    p = tuning.Point(-8.0, 1.5e-3)
    M = tuning.sampled_closed_loop(PARAMS, p.Kp2, p.D2, delay=1)
    rho = np.max(np.abs(np.linalg.eigvals(M)))
    ts = tuning.settle_time(PARAMS, p.Kp2, p.D2)
    assert ts == pytest.approx(math.log(100) / (-math.log(rho) * 2048), rel=1e-9)
    assert rho ** (ts * 2048) == pytest.approx(0.01, rel=1e-6)


# ------------------------------------------------------------------------ the CLI


def _tmd(*args):
    """`tmd tune args` in this process (an interpreter per case cost 3 s of imports)."""
    proc = run_tmd("tune", *args)
    return proc.returncode, proc.stdout, proc.stderr


def test_exit_code_follows_the_stop_reason(tmp_path):
    out = tmp_path / "t.json"
    code, _, err = _tmd("--freq", "30", "--method", "newton", "--iterations", "1", "--json",
                        str(out))
    s = json.loads(out.read_text())
    assert s["stop_reason"] == "iterations" and s["exit_code"] == 4
    assert code == 4, err  # it used to exit 0
    code, _, err = _tmd("--freq", "30", "--json", str(out))
    s = json.loads(out.read_text())
    assert code == 0 and s["stop_reason"] == "converged" and s["exit_code"] == 0, err
    # on the model, which is the plant, no box of model error by default
    assert s["safety"]["uncertainty"] == {"I2": 0, "k_rod": 0, "gain": 0, "extra_delay": 0}
    assert s["criterion_name"] == "mean-corrected" and s["criterion_bias"] is None


@pytest.mark.parametrize("args,message", [
    (["--d2", "nan"], "--d2: the rod damping must be a number"),
    (["--d2=-1e-5"], "--d2: the rod damping must be a number"),
    (["--d2", "1"], "--d2: 1 N m s/rad is beyond the rod's critical damping"),
    (["--k-rod", "nan"], "--k-rod: the rod stiffness must be a positive"),
    (["--k-rod", "-0.26"], "--k-rod: the rod stiffness must be a positive"),
    (["--k-rod", "0"], "--k-rod: the rod stiffness must be a positive"),
    (["--k-rod", "26"], "--k-rod: 26 N m/rad is more than a factor 10"),
    (["--start", "-8", "0"], "--start: D2 = 0 V s/rad is below the tuner's floor"),
    (["--disturbance", "5"], "--disturbance: 5 V is beyond the drive limit"),
    (["--uncertainty", "0.1", "0.1", "0.05", "0.5"], "--uncertainty: the extra delay"),
    (["--uncertainty", "2", "0.1", "0.05", "1"], "--uncertainty"),
    (["--decay-time", "0"], "--decay-time must be positive"),
    (["--rig", "ebox", "--runs", "/nonexistent/runs"], "--rig ebox needs --ifname IF"),
    (["--rig", "ebox", "--ifname", "nosuchif0", "--runs", "/nonexistent/runs"],
     "--ifname: no network interface named 'nosuchif0'"),
    (["--rig", "virtual", "--ifname", "lo"], "--ifname does not apply to --rig virtual"),
])
def test_bad_options_are_one_clear_line(tmp_path, args, message):
    out = tmp_path / "t.json"
    code, _, err = _tmd("--freq", "30", *args, "--json", str(out))
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tmd: error: "), err
    assert message in lines[0], err
    assert not out.exists()


def test_the_reference_respects_the_d2_floor_and_never_loses_a_tuning(tmp_path):
    """The model's least payload motion is sought among sets the tuner may command (it
    was at D2 = 2.2e-6, under the floor, 4.5 times less motion than any of them); where
    no set is safe (5 Hz on a rig's default box) the tuning that ended keeps its JSON
    and its run, and the reference says why it is missing."""
    out = tmp_path / "t.json"
    code, _, err = _tmd("--freq", "30", "--json", str(out))
    s = json.loads(out.read_text())
    floor = tuning.d2_floor(PARAMS, 30.0)
    assert code == 0, err
    assert s["grid_min_rms"]["D2"] >= floor and s["grid_optimum"]["D2"] >= floor
    assert s["reference_unavailable"] is None
    code, stdout, err = _tmd("--rig", "virtual", "--freq", "5", "--runs", str(tmp_path),
                             "--json", str(out))
    s = json.loads(out.read_text())
    assert code == 6 and s["stop_reason"] == "refused", err
    assert s["grid_optimum"] is None and "is safe at 5 Hz" in s["reference_unavailable"]
    assert (tmp_path / "tune-prior-mean-corrected-5hz-seed0-virtual.h5").exists()
    assert s["run"].endswith("-5hz-seed0-virtual.h5") and "reference" in stdout


def test_a_biased_criterion_on_a_rig_says_so(tmp_path):
    out = tmp_path / "t.json"
    code, _, err = _tmd("--rig", "virtual", "--freq", "30", "--criterion", "extracted",
                        "--iterations", "1", "--runs", str(tmp_path), "--json", str(out))
    s = json.loads(out.read_text())
    assert "biased" in err and "--criterion extracted" in err
    assert "lead" in s["criterion_bias"] and s["criterion_name"] == "extracted"
    code, _, err = _tmd("--rig", "virtual", "--freq", "30", "--iterations", "1",
                        "--runs", str(tmp_path), "--json", str(out))
    s = json.loads(out.read_text())
    assert s["criterion_name"] == "mean-corrected" and s["criterion_bias"] is None
    assert s["safety"]["uncertainty"] == {"I2": 0.1, "k_rod": 0.1, "gain": 0.05,
                                          "extra_delay": 1}
    assert "biased" not in err
