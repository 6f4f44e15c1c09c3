"""The batched simulator against python-control, and the steady state."""

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

import tmd
from tmd import models, simulate

PARAMS = tmd.load_params()
FS = PARAMS.ebox.sample_rate


def _random_sets(n, seed):
    rng = np.random.default_rng(seed)
    return dict(I1=10 ** rng.uniform(-5.5, -4.5, n), I2=10 ** rng.uniform(-6, -5, n),
                k1=10 ** rng.uniform(-2, -1, n), d1=10 ** rng.uniform(-5, -3, n),
                k_rod=10 ** rng.uniform(-3, 0, n), d2=10 ** rng.uniform(-7, -4, n),
                k_act=rng.uniform(-0.1, 0.1, n) * 1e-3, d_act=10 ** rng.uniform(-7, -5, n))


def test_batched_matches_forced_response():
    """Random parameter sets, one batched call, each against control.forced_response."""
    p = _random_sets(8, seed=3)
    A, B = simulate.tmd_matrices(**p)
    Ad, Bd = simulate.discretize(A, B, 1 / FS)
    t = np.arange(2048) / FS
    rng = np.random.default_rng(7)
    u = 1e-3 * rng.standard_normal(t.size) + 2e-3 * np.sin(2 * np.pi * 30 * t)
    x = simulate.simulate(Ad, Bd, u)
    for i in range(8):
        sys = ct.c2d(ct.ss(A[i], B[i], np.eye(4), np.zeros((4, 1))), 1 / FS, method="zoh")
        ref = ct.forced_response(sys, T=t, U=u).outputs
        scale = np.max(np.abs(ref), axis=1, keepdims=True)
        assert_allclose(x[i].T / scale, ref / scale, rtol=0, atol=1e-9)


def test_matches_the_active_tmd_model():
    """The grounded actuator of tmd_matrices is the one of models.active_tmd_system."""
    t = PARAMS.tmd
    g = PARAMS.gain
    Kp2, D2 = -7.927, 1.048e-3
    A, B = simulate.tmd_matrices(t.I1, t.I2, t.k1, t.d1, t.k_rod, t.d2, Kp2 * g, D2 * g)
    sys = models.active_tmd_system(PARAMS, Kp2, D2)
    assert_allclose(A, sys.A, rtol=1e-14)
    assert_allclose(B[:, 0] * g, sys.B[:, 0], rtol=1e-14)


@pytest.mark.parametrize("f_hz", [5.0, 30.0, 70.0])
def test_steady_state_against_long_simulation(f_hz):
    t = PARAMS.tmd
    A, B = simulate.tmd_matrices(t.I1, t.I2, t.k1, t.d1, t.k_rod, t.d2)
    w = 2 * np.pi * f_hz
    X = simulate.steady_state(A, B, w, amplitude=1e-3)
    # Start exactly on the steady-state orbit (at t = 0) and hold it: the discrete
    # simulation of the sampled sine must stay on it to the ZOH error only.
    n = int(2 * FS)
    tt = np.arange(n) / FS
    Ad, Bd = simulate.discretize(A, B, 1 / FS)
    # Sample the input at the midpoint of each hold interval: second-order accurate.
    u = 1e-3 * np.sin(w * (tt + 0.5 / FS))
    x = simulate.simulate(Ad, Bd, u, x0=np.imag(X))
    expected = np.imag(X[None, :] * np.exp(1j * w * tt)[:, None])
    err = np.max(np.abs(x - expected), axis=0) / np.max(np.abs(expected), axis=0)
    assert np.all(err < (w / FS) ** 2), err


def test_long_simulation_from_rest_settles_to_steady_state():
    t = PARAMS.tmd
    A, B = simulate.tmd_matrices(t.I1, t.I2, t.k1, t.d1, t.k_rod, t.d2)
    w = 2 * np.pi * 30.0
    X = simulate.steady_state(A, B, w)
    fs = 20 * FS  # fine sampling: the hold error is negligible
    n = int(3.0 * fs)  # the slowest mode decays with time constant ~0.2 s
    tt = np.arange(n) / fs
    Ad, Bd = simulate.discretize(A, B, 1 / fs)
    x = simulate.simulate(Ad, Bd, np.sin(w * (tt + 0.5 / fs)))
    last = slice(n - int(0.1 * fs), n)
    expected = np.imag(X[None, :] * np.exp(1j * w * tt[last])[:, None])
    scale = np.max(np.abs(expected), axis=0)
    assert_allclose(x[last] / scale, expected / scale, atol=2e-3)


def test_bad_input():
    A, B = simulate.tmd_matrices(1e-5, 2e-6, 0.05, 1e-4, 0.2, 1e-5)
    with pytest.raises(ValueError, match="sample time must be positive"):
        simulate.discretize(A, B, 0.0)
    with pytest.raises(ValueError, match="omega must be positive"):
        simulate.steady_state(A, B, -1.0)
    Ad, Bd = simulate.discretize(A, B, 1e-3)
    with pytest.raises(ValueError, match="one-dimensional"):
        simulate.simulate(Ad, Bd, np.zeros((2, 3)))


@pytest.mark.parametrize("k1, d1", [(0.0, 0.0), (0.0, 1.8e-4)], ids=["pato", "free-damped"])
def test_moments_of_a_free_payload_match_stepping(k1, d1):
    """k1 = 0 makes A singular (a rigid-body mode): the moments take the direct path
    and agree with stepping the sampled system itself (the PATO configuration)."""
    t = PARAMS.pato
    A, B = simulate.tmd_matrices(t.I1, t.I2, k1, d1, t.k_rod, 1e-5)
    w = 2 * np.pi * 30.0
    proto = simulate.Protocol.parse("rest-0.5s", sample_rate=FS)
    m = simulate.harmonic_moments(A, B, w, proto)
    n = int(0.5 * FS)
    fine = 16  # the held input's intervals, integrated finely
    Ad, Bd = simulate.discretize(A, B, 1 / (FS * fine))
    u = np.repeat(np.sin(w * (np.arange(n) + 0.5) / FS), fine)
    x = simulate.simulate(Ad, Bd, u)
    ref = np.mean(x[:, 0] ** 2)
    assert np.isfinite(m.second[0, 0])
    assert_allclose(m.second[0, 0], ref, rtol=2e-3)
    assert_allclose(m.second[2, 2], np.mean(x[:, 2] ** 2), rtol=2e-3)


@pytest.mark.parametrize("d1", [1.8e-4, 1e-2, 1.0])
def test_the_direct_path_agrees_with_the_modal_closed_form(d1):
    """The two ways of the window's moments on one system: stepping the state with Van
    Loan's exponential for the interval integral, and the modal closed form. At a payload
    damping of 1 N m s/rad (forensics' largest) the window sums are ~1e3 and the unscaled
    exponential gave mean squares wrong by a factor of 2e8 (negative ones among them)."""
    t = PARAMS.tmd
    A, B = simulate.tmd_matrices(t.I1, t.I2, t.k1, d1, t.k_rod, t.d2)
    A, B = A[None], B[None]
    w, h, n = 2 * np.pi * 30.0, 1 / FS, int(2 * FS)
    s, V = np.linalg.eig(A)
    S, x0, x1, _, _ = simulate._moments_closed_form(B, s, V, w, h, 1.0, n, n // 2, None, None)
    modal = simulate._interval_integral_modal(A, B, s, V, S, h)
    Ad, Bd = simulate.discretize(A, B, h)
    u = np.sin(w * (np.arange(n) + 0.5) * h)
    S2, x0_2, x1_2, _, _ = simulate._moments_direct(Ad, Bd, u, n // 2, None, None)
    direct = simulate._interval_integral_expm(A, B, S2, h)
    assert_allclose(S2, S, rtol=1e-9, atol=1e-12 * np.max(np.abs(S)))
    assert_allclose(x1_2, x1, rtol=1e-9, atol=1e-12 * np.max(np.abs(x1)))
    diag = np.diagonal(direct, 0, 1, 2)
    assert np.all(diag > 0)
    assert_allclose(diag, np.diagonal(modal, 0, 1, 2), rtol=1e-5)


@pytest.mark.parametrize("freq, k_act, d_act", [(30.0, -0.05, 2e-4), (70.0, 0.4, 5e-5)])
def test_the_sampled_products_mean_and_rms_agree_with_stepping(freq, k_act, d_act):
    """The closed form's window mean and rms of a sampled product (the controller power
    tau (w1 - w2), whose square gathers 231 pairs of exponentials on 126 distinct sums)
    against stepping the sampled state sample by sample, on an active TMD."""
    t = PARAMS.tmd
    A, B = simulate.tmd_matrices(t.I1, t.I2, t.k1, t.d1, t.k_rod, t.d2, k_act, d_act)
    c1 = np.array([k_act, -k_act, d_act, -d_act, 0.0])  # tau
    c2 = np.array([0.0, 0.0, 1.0, -1.0, 0.0])  # w1 - w2
    w, a = 2 * np.pi * freq, 1e-3
    proto = simulate.Protocol.parse("rest-2s-last-1s", amplitude=a, sample_rate=FS)
    s, V = np.linalg.eig(A[None])
    assert simulate._closed_form_ok(s, V, w).all()  # the closed form is what is tested
    m = simulate.harmonic_moments(A[None], B[None], w, proto, product=(c1[None], c2[None]))
    n, n_w = int(2 * FS), int(FS)
    Ad, Bd = simulate.discretize(A[None], B[None], 1 / FS)
    u = a * np.sin(w * (np.arange(n) + 0.5) / FS)
    _, _, _, psum, psq = simulate._moments_direct(Ad, Bd, u, n - n_w, c1[None], c2[None])
    assert_allclose(m.product_mean, psum / n_w, rtol=1e-8)
    assert_allclose(m.product_rms, np.sqrt(psq / n_w), rtol=1e-8)
    assert m.product_rms[0] > abs(m.product_mean[0]) > 0


def test_is_stable_follows_the_effective_stiffness():
    """The active TMD loses stability where k_rod + k_act turns negative; the free
    payload's rigid-body mode counts as stable."""
    t = PARAMS.tmd
    k_act = np.array([-0.5, -0.27, -0.25, 0.0, 0.3]) * t.k_rod / 0.26
    A, _ = simulate.tmd_matrices(t.I1, t.I2, t.k1, t.d1, t.k_rod, t.d2, k_act, 1e-6)
    assert simulate.is_stable(A).tolist() == [False, False, True, True, True]
    p = PARAMS.pato
    A, _ = simulate.tmd_matrices(p.I1, p.I2, 0.0, 1e-4, p.k_rod, 1e-5)
    assert bool(simulate.is_stable(A))
