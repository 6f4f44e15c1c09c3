"""The models: closed forms against python-control, controllers, conversions."""

import math

import control as ct
import numpy as np
import pytest
from numpy.testing import assert_allclose

import tmd
from tmd import models
from tmd.modes import modes, setup_system

PARAMS = tmd.load_params()
G = PARAMS.gain


def _sorted_roots(r):
    r = np.asarray(r, dtype=complex)
    return r[np.lexsort((r.imag, r.real))]


def _random_tmd_sets(n, seed=1):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield dict(I1=10 ** rng.uniform(-6, -4), I2=10 ** rng.uniform(-6.5, -5),
                   k1=10 ** rng.uniform(-2, 0), d1=10 ** rng.uniform(-6, -3),
                   k_rod=10 ** rng.uniform(-3, 0), d2=10 ** rng.uniform(-7, -4))


TMD_CASES = [dict(I1=15e-6, I2=2.51e-6, k1=0.057, d1=1.8e-4, k_rod=0.26, d2=5e-5)]
TMD_CASES += list(_random_tmd_sets(6))


@pytest.mark.parametrize("p", TMD_CASES, ids=lambda p: f"I2={p['I2']:.3g},k_rod={p['k_rod']:.3g}")
def test_tmd_closed_form_matches_state_space(p):
    num1, num2, den = models.tmd_polynomials(**p, gain=G)
    sys = models.two_inertia(p["I1"], p["I2"], p["k_rod"], p["d2"], p["k1"], p["d1"])
    # poles: roots of the quartic (2.41)
    assert_allclose(_sorted_roots(ct.poles(sys)), _sorted_roots(np.roots(den)), rtol=1e-8)
    # zeros of theta1/T1 and theta2/T1: roots of the numerators
    assert_allclose(_sorted_roots(ct.zeros(sys[0, 0])), _sorted_roots(np.roots(num1)), rtol=1e-8)
    assert_allclose(_sorted_roots(ct.zeros(sys[1, 0])), _sorted_roots(np.roots(num2)), rtol=1e-8)
    # and the frequency responses, with the gain ampl*Ke
    w = 2 * np.pi * np.logspace(0, 3, 50)
    H = ct.frequency_response(sys, w).complex * G
    s = 1j * w
    assert_allclose(H[0, 0], np.polyval(num1, s) / np.polyval(den, s), rtol=1e-9)
    assert_allclose(H[1, 0], np.polyval(num2, s) / np.polyval(den, s), rtol=1e-9)


@pytest.mark.parametrize("I1,I2,k_rod,d2", [(4.71e-6, 3.65e-6, 0.26, 5e-5), (1e-5, 2e-6, 0.05, 0.0),
                                            (3e-6, 9e-6, 1.3, 1e-4)])
def test_pato_closed_form_and_frequencies(I1, I2, k_rod, d2):
    num1, num2, den = models.pato_polynomials(I1, I2, k_rod, d2, gain=G)
    sys = models.two_inertia(I1, I2, k_rod, d2)
    w = 2 * np.pi * np.logspace(0, 3, 50)
    H = ct.frequency_response(sys, w).complex * G
    assert_allclose(H[0, 0], np.polyval(num1, 1j * w) / np.polyval(den, 1j * w), rtol=1e-9)
    assert_allclose(H[1, 0], np.polyval(num2, 1j * w) / np.polyval(den, 1j * w), rtol=1e-9)
    m = modes(sys[0, 0])
    assert m.poles_hz[:2] == [0.0, 0.0] and m.damping[:2] == [None, None]
    assert_allclose(m.resonance_hz, [models.resonance_hz(k_rod, I1, I2)], rtol=1e-9)
    assert_allclose(m.antiresonance_hz, [models.antiresonance_hz(k_rod, I2)], rtol=1e-9)


def test_thesis_pato_frequencies():
    """Findings, the arithmetic of chapter 2: 42.48 Hz and 56.59 Hz from the stated parameters."""
    m = modes(setup_system(PARAMS, "pato"))
    assert_allclose(m.antiresonance_hz, [42.4776], rtol=1e-5)
    assert_allclose(m.resonance_hz, [56.5917], rtol=1e-5)


def test_thesis_tmd_modes():
    """Findings, the arithmetic of chapter 2: damped frequencies 9.02 and 55.4 Hz, anti-resonance 51.2 Hz."""
    sys = setup_system(PARAMS, "tmd")
    p = _sorted_roots(ct.poles(sys))
    damped_hz = np.sort(np.abs(p.imag[p.imag > 0])) / (2 * np.pi)
    assert_allclose(damped_hz, [9.024, 55.43], rtol=1e-3)
    assert_allclose(modes(sys).antiresonance_hz, [51.2236], rtol=1e-5)


def test_payload_process_sensitivity():
    p = PARAMS.payload
    ps = setup_system(PARAMS, "payload")
    expected = ct.tf([G], [p.I1, p.D1 * G, p.K1 * G])
    w = 2 * np.pi * np.logspace(0, 3, 40)
    assert_allclose(ct.frequency_response(ps, w).complex.ravel(),
                    ct.frequency_response(expected, w).complex.ravel(), rtol=1e-10)
    m = modes(ps)
    assert_allclose(m.poles_hz, [math.sqrt(p.K1 * G / p.I1) / (2 * math.pi)], rtol=1e-9)
    assert_allclose(m.damping, [p.D1 * G / (2 * math.sqrt(p.K1 * G * p.I1))], rtol=1e-9)


@pytest.mark.parametrize("phase,f,fp", [(11.47, 10.0, 100.0), (30.0, 5.0, 200.0), (5.0, 50.0, 400.0)])
def test_leadlag_phase_matching(phase, f, fp):
    fz = models.leadlag_zero_for_phase(phase, f, fp)
    C = models.leadlag(2.6, fz, fp)
    h = complex(ct.frequency_response(C, [2 * math.pi * f]).complex.ravel()[0])
    assert math.degrees(math.atan2(h.imag, h.real)) == pytest.approx(phase, rel=1e-10)
    assert float(ct.dcgain(C)) == pytest.approx(2.6, rel=1e-12)
    assert_allclose(ct.poles(C), [-2 * math.pi * fp], rtol=1e-12)
    assert_allclose(ct.zeros(C), [-2 * math.pi * fz], rtol=1e-12)


def test_leadlag_unreachable_phase():
    with pytest.raises(ValueError, match="out of reach"):
        models.leadlag_zero_for_phase(89.0, 10.0, 100.0)


def test_conversions_round_trip_and_bound():
    k = models.effective_stiffness(0.26, -7.927, G)
    assert k == pytest.approx(0.26 - 7.927 * 0.02195, rel=1e-14)
    assert models.kp_for_stiffness(k, 0.26, G) == pytest.approx(-7.927, rel=1e-12)
    assert models.d_for_damping(models.active_damping(1.048e-3, G), G) == pytest.approx(1.048e-3)
    kmin = models.kp_lower_bound(0.26, G)
    assert kmin == pytest.approx(-11.845, abs=1e-3)  # Findings: the stability bound
    assert models.effective_stiffness(0.26, kmin, G) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("Kp2,D2", [(-5.0, 0.0), (-7.927, 1e-3), (9.167, 1.265e-3), (0.0, 0.0)])
def test_active_tmd_is_grounded_absorber(Kp2, D2):
    """Fig. 3.13: the anti-resonance of theta1/U follows sqrt(k_eff/I2) and the
    controller adds D2*gain to the damping seen by I2 only."""
    sys = models.active_tmd_system(PARAMS, Kp2, D2)
    p = PARAMS.tmd
    k_eff = models.effective_stiffness(p.k_rod, Kp2, G)
    d_eff = p.d2 + models.active_damping(D2, G)
    # theta1/U zeros: I2 s^2 + d_eff s + k_eff
    assert_allclose(_sorted_roots(ct.zeros(sys[0, 0])),
                    _sorted_roots(np.roots([p.I2, d_eff, k_eff])), rtol=1e-8)
    # The controller output is U2 = Kp2 (th1 - th2) + D2 (w1 - w2).
    w = 2 * np.pi * np.array([3.0, 30.0, 300.0])
    H = ct.frequency_response(sys, w).complex
    expected_U2 = (Kp2 + D2 * 1j * w) * (H[0, 0] - H[1, 0])
    assert_allclose(H[2, 0], expected_U2, rtol=1e-9, atol=1e-18)
    # With Kp2 = D2 = 0 it is the passive TMD.
    if Kp2 == 0.0 and D2 == 0.0:
        passive = ct.frequency_response(models.tmd_system(PARAMS), w).complex
        assert_allclose(H[:2], passive, rtol=1e-10)


def test_modes_rejects_mimo():
    with pytest.raises(ValueError, match="SISO"):
        modes(models.tmd_system(PARAMS))
