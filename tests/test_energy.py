"""Energy criteria, the harmonic moments and the grid studies."""

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

import tmd
from tmd import energy, simulate, study
from tmd.simulate import Protocol

PARAMS = tmd.load_params()
T = PARAMS.tmd
G = PARAMS.gain


def test_energy_ratio_normalization():
    """J is the share of the input energy dissipated in d2: 1 for a lone damper."""
    t = np.linspace(0, 1, 1001)
    w1 = np.sin(2 * np.pi * 5 * t)
    d2 = 2e-5
    # all the input goes into d2 when theta2 is held: T = d2 omega1
    assert energy.energy_ratio(energy.dissipation_d2(w1, 0 * w1, d2),
                               energy.input_power(d2 * w1, w1)) == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="input energy"):
        energy.energy_ratio(w1, -w1 * w1)


def test_signal_forms():
    w1, w2 = np.array([1.0, -2.0, 3.0]), np.array([0.5, 0.5, -1.0])
    tau = np.array([2.0, 1.0, 0.0])
    assert_allclose(energy.controller_power(tau, w1, w2), [1.0, -2.5, 0.0])
    assert energy.e_partial(w1, w2, tau) == pytest.approx(-0.5)
    assert energy.e_total(w1, w2, tau, 0.1) == pytest.approx(-0.5 + 0.1 * (0.25 + 6.25 + 16) / 3)
    assert energy.rms_power(np.array([3.0, -4.0])) == pytest.approx(np.sqrt(12.5))
    assert energy.torque_from_shunt(0.2, 0.1, 0.0439) == pytest.approx(0.0878)
    th = np.sin(np.linspace(0, 1, 2001) * 2 * np.pi)
    assert_allclose(energy.velocity(th, 2000)[1:-1],
                    2 * np.pi * np.cos(np.linspace(0, 1, 2001) * 2 * np.pi)[1:-1], rtol=0, atol=1e-4)


CASES = [(0.0024, 2e-6, 0.0, 0.0), (0.1, 1e-5, 1e-3, 2e-6), (0.3, 0.0, -2e-3, 5e-6)]


@pytest.mark.parametrize("protocol", ["steady", "rest-2s", "rest-3s-last-1s"])
def test_energy_balance_closes(protocol):
    """E_in = dE_stored + E_d1 + E_d2 + E_extracted, to 1e-6 of E_in."""
    k, d, ka, da = (np.array(v) for v in zip(*CASES))
    for f in (5.0, 30.0, 70.0):
        r = study.evaluate(PARAMS, f, Protocol.parse(protocol), k_rod=k, d2=d, k_act=ka, d_act=da)
        assert np.max(np.abs(r["balance_residual"])) < 1e-6


def test_energy_balance_from_sampled_signals():
    """tmd.energy.power_balance on a simulated run: the trapezoid residual is small,
    and the thesis's bookkeeping of the grounded motor differs from the true one."""
    fs = 20 * 2048.0
    k_act, d_act = -0.1 * G, 1e-3 * G
    A, B = simulate.tmd_matrices(T.I1, T.I2, T.k1, T.d1, T.k_rod, T.d2, k_act, d_act)
    Ad, Bd = simulate.discretize(A, B, 1 / fs)
    t = np.arange(int(0.5 * fs)) / fs
    u = np.sin(2 * np.pi * 30 * (t + 0.5 / fs))
    x = simulate.simulate(Ad, Bd, u)
    tau = k_act * (x[:, 0] - x[:, 1]) + d_act * (x[:, 2] - x[:, 3])
    b = energy.power_balance(t, x[:, 0], x[:, 1], x[:, 2], x[:, 3], u, tau, I1=T.I1, I2=T.I2,
                             k1=T.k1, d1=T.d1, k_rod=T.k_rod, d2=T.d2)
    assert abs(b.residual) < 1e-5 * abs(b.E_in)
    assert abs(b.E_ctrl_booked - b.E_extracted) > 1e-2 * abs(b.E_extracted)


def test_closed_form_moments_match_stepping_and_forced_response():
    """The loop-free window statistics equal those of a simulated run."""
    rng = np.random.default_rng(11)
    n = 6
    k = 10 ** rng.uniform(-3, -0.5, n)
    d = 10 ** rng.uniform(-7, -4, n)
    A, B = simulate.tmd_matrices(T.I1, T.I2, T.k1, T.d1, k, d)
    proto = Protocol.parse("rest-1s-last-0.5s")
    w = 2 * np.pi * 30
    m = simulate.harmonic_moments(A, B, w, proto)
    fs = proto.sample_rate
    tt = np.arange(int(fs)) / fs
    u = np.sin(w * (tt + 0.5 / fs))
    for i in range(n):
        sys = ct.c2d(ct.ss(A[i], B[i], np.eye(4), np.zeros((4, 1))), 1 / fs, method="zoh")
        x = ct.forced_response(sys, T=tt, U=u).outputs.T
        win = slice(int(0.5 * fs), int(fs))
        # the sampled mean of theta1^2 approaches the exact one as O(h^2)
        exact = m.second[i, 0, 0]
        sampled = np.mean(x[win, 0] ** 2)
        assert sampled == pytest.approx(exact, rel=2e-2)
        assert_allclose(m.x_start[i], x[win.start], rtol=1e-8, atol=1e-12 * np.max(np.abs(x)))


def test_long_protocol_tends_to_steady_state():
    k, d = np.array([0.0024, 0.1]), np.array([5e-6, 2e-5])
    s = study.evaluate(PARAMS, 30.0, Protocol.parse("steady"), k_rod=k, d2=d)
    r = study.evaluate(PARAMS, 30.0, Protocol.parse("rest-60s-last-30s"), k_rod=k, d2=d)
    assert_allclose(r["J"], s["J"], rtol=2e-3)
    assert_allclose(r["rms_theta1"], s["rms_theta1"], rtol=2e-3)


def test_steady_state_absorber_limit():
    """Findings, the steady state has no finite optimum: tuned to I2 w^2, J -> 1 and theta1 -> 0 as d2 -> 0."""
    f = 30.0
    k0 = T.I2 * (2 * np.pi * f) ** 2
    d = np.array([1e-5, 1e-6, 1e-7, 1e-8])
    r = study.evaluate(PARAMS, f, Protocol.parse("steady"), k_rod=k0, d2=d)
    assert np.all(np.diff(r["J"]) > 0) and r["J"][-1] > 0.999
    # theta1 vanishes in proportion to d2
    assert_allclose(r["rms_theta1"][1:] / r["rms_theta1"][:-1], 0.1, rtol=0.05)


def _steady_J(k_rod, d2, f):
    A, B = simulate.tmd_matrices(T.I1, T.I2, T.k1, T.d1, k_rod, d2)
    w = 2 * np.pi * f
    X = simulate.steady_state(A, B, w)
    return X, A, B


def test_perturbation_gradient_matches_analytic():
    """dJ/dk_rod by a forward difference of 1e-7 (3.5, 3.6) against the derivative
    of the closed-form steady state, dX/dk = (jwI - A)^-1 (dA/dk) X."""
    f, d2 = 30.0, 2e-5
    w = 2 * np.pi * f
    for k in (0.07, 0.085, 0.1):
        X, A, B = _steady_J(k, d2, f)
        dA = np.zeros((4, 4))
        dA[2, 0], dA[2, 1], dA[3, 0], dA[3, 1] = -1 / T.I1, 1 / T.I1, 1 / T.I2, -1 / T.I2
        dX = np.linalg.solve(1j * w * np.eye(4) - A, dA @ X)
        e, de = 1j * w * (X[0] - X[1]), 1j * w * (dX[0] - dX[1])
        num, dnum = 0.5 * d2 * abs(e) ** 2, d2 * np.real(e * np.conj(de))
        den, dden = 0.5 * np.real(np.conj(1j * w * X[0])), 0.5 * np.real(np.conj(1j * w * dX[0]))
        analytic = (dnum * den - num * dden) / den**2
        r = study.evaluate(PARAMS, f, Protocol.parse("steady"), k_rod=np.array([k, k + 1e-7]), d2=d2)
        fd = (r["J"][1] - r["J"][0]) / 1e-7
        assert fd == pytest.approx(analytic, rel=1e-4)


def test_white_noise_input_power_and_balance():
    """Fact 6: mean input power W/(2 I1), whatever the TMD; it all ends in d1 and d2."""
    k, d = np.array([0.01, 0.1, 0.5]), np.array([1e-6, 1e-5, 1e-4])
    r = study.white_noise_response(PARAMS, k_rod=k, d2=d, intensity=2.0)
    assert_allclose(r["p_in"], 2.0 / (2 * T.I1))
    p_d1 = T.d1 * r["var_omega1"]
    assert_allclose(r["J"] + p_d1 / r["p_in"], 1.0, rtol=1e-9)
    # against scipy's Lyapunov solver
    import scipy.linalg
    A, B = simulate.tmd_matrices(T.I1, T.I2, T.k1, T.d1, k[1], d[1])
    P = scipy.linalg.solve_continuous_lyapunov(A, -2.0 * B @ B.T)
    assert r["var_theta1"][1] == pytest.approx(P[0, 0], rel=1e-9)


@pytest.mark.parametrize("kwargs,match", [
    (dict(freq=0.0), "must be positive"),
    (dict(freq=-5.0), "must be positive"),
    (dict(freq=1024.0), "Nyquist"),
    (dict(freq=2000.0), "Nyquist"),
])
def test_bad_frequency(kwargs, match):
    with pytest.raises(study.StudyError, match=match):
        study.evaluate(PARAMS, kwargs["freq"], Protocol.parse("rest-1s"), k_rod=0.1, d2=1e-5)


def test_bad_ranges_and_sizes():
    with pytest.raises(study.StudyError, match="empty"):
        study.log_axis(1e-3, 1e-4, 10, "k_rod")
    with pytest.raises(study.StudyError, match="positive bounds"):
        study.log_axis(0.0, 1e-4, 10, "d2")
    with pytest.raises(study.StudyError, match="positive bounds"):
        study.log_axis(-1e-6, 1e-4, 10, "d2")
    with pytest.raises(study.StudyError, match="non-negative"):
        study.passive_study(PARAMS, 30.0, Protocol.parse("steady"), [0.1], [-1e-6])
    with pytest.raises(study.StudyError, match="GiB"):
        study.evaluate(PARAMS, 30.0, Protocol.parse("steady"), k_rod=np.zeros((4000, 1)) + 0.1,
                       d2=np.zeros((1, 4000)))
    with pytest.raises(ValueError, match="unknown protocol"):
        Protocol.parse("forever")
    with pytest.raises(ValueError, match="window"):
        Protocol.parse("rest-1s-last-2s")
    with pytest.raises(ValueError, match="amplitude"):
        Protocol.parse("steady", amplitude=-1.0)


def test_an_active_study_without_the_rms_form_keeps_every_other_map():
    # off-thesis set-up: a heavier TMD and 41 Hz, from rest for 2 s
    p = tmd.load_params().replace("tmd", I2=1.3 * tmd.load_params().tmd.I2)
    kp, D2 = study.default_active_axes(p, 41.0, 7)
    pr = Protocol.parse("rest-2s")
    full = study.active_study(p, 41.0, pr, kp, D2)
    lean = study.active_study(p, 41.0, pr, kp, D2, rms_power=False)
    assert np.isnan(lean.maps["J_ctrl_rms"]).all() and np.isfinite(full.maps["J_ctrl_rms"]).any()
    for key in ("J", "J_ctrl_mean", "J_extracted", "J_total", "rms_theta1", "p_in"):
        assert_allclose(lean.maps[key], full.maps[key], rtol=1e-12, err_msg=key)


def test_default_axes_follow_any_frequency():
    for f in (3.0, 12.0, 150.0):
        k, d = study.default_passive_axes(PARAMS, f, 21)
        k0 = T.I2 * (2 * np.pi * f) ** 2
        assert k[0] < k0 < k[-1] and k[10] == pytest.approx(k0, rel=0.02)
        s = study.passive_study(PARAMS, f, Protocol.parse("steady"), k, d)
        assert s.optimum()["k_rod"] == pytest.approx(k0, rel=0.05)


def test_the_stage_backs_its_ledger_claims(pipeline_built):
    """Claims the ledger makes in words, checked against the stage's numbers."""
    import json

    n = json.loads((pipeline_built / "numbers" / "energy_passive.json").read_text())["numbers"]
    # ch3.k_rod_local_a/b_30hz: a single maximum of J over K_rod at 30 Hz
    assert len(n["sweep_k_maxima_30hz"]) == 1
    # white noise: maximal J is minimal payload velocity variance (fact 6)
    assert n["white_J_max_k"] == n["white_min_var_omega1_k"]
    assert n["white_J_max_d"] == n["white_min_var_omega1_d"]
    # the steady-state optimum sits on the lowest damping of the grid (fact 3)
    assert n["steady_d_opt_5hz"] == n["grid_d_lo_5hz"]
    assert max(n[f"balance_residual_max_{f}hz"] for f in (5, 30, 70)) < 1e-6
    a = json.loads((pipeline_built / "numbers" / "energy_active.json").read_text())["numbers"]
    # the thesis's bookkeeping of the grounded motor can exceed the input power
    assert a["mean_form_J_70hz"] > 1.0 > a["extracted_at_mean_form_70hz"]
