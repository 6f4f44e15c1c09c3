"""The classic absorber tunings of :func:`tmd.models.classic_tunings`, checked on the
project's own model (an undamped payload with a passive absorber on the rod)."""

import math

import numpy as np
import pytest
from scipy.signal import find_peaks

import tmd
from tmd import models
from tmd.simulate import tmd_matrices

PARAMS = tmd.load_params()


def _payload_frf(mu, f, zeta, I1=1.0, k1=1.0, n=200001):
    """|theta1| over the static deflection T/k1 of an undamped payload with an absorber
    of mass ratio mu, frequency ratio f and damping ratio zeta referred to the absorber's
    own frequency (d = 2 zeta I2 omega_a), over the frequency ratio r."""
    w1 = math.sqrt(k1 / I1)
    I2 = mu * I1
    wa = f * w1
    A, B = tmd_matrices(I1, I2, k1, 0.0, I2 * wa ** 2, 2 * zeta * I2 * wa)
    r = np.linspace(0.6, 1.4, n)
    M = 1j * (r * w1)[:, None, None] * np.eye(4) - A
    X = np.linalg.solve(M, np.broadcast_to(B, (n, 4, 1)))[..., 0, 0]
    return r, np.abs(X) * k1


@pytest.mark.parametrize("mu", [0.05, PARAMS.tmd.I2 / PARAMS.tmd.I1, 0.25])
def test_den_hartog_gives_equal_peaks_at_the_fixed_point_height(mu):
    """Den Hartog's tuning: the two peaks of the payload's FRF equal within 0.5 %, at the
    fixed points' height sqrt(1 + 2/mu) (his damping is the mean of the two fixed points'
    optima, so the peaks sit slightly above it: 0.4 % at mu = 0.25)."""
    f, zeta = models.classic_tunings(mu)["den_hartog"]
    r, H = _payload_frf(mu, f, zeta)
    peaks, _ = find_peaks(H)
    assert len(peaks) == 2, r[peaks]
    h1, h2 = H[peaks]
    assert h1 == pytest.approx(h2, rel=5e-3)
    height = math.sqrt(1 + 2 / mu)
    assert h1 == pytest.approx(height, rel=5e-3)
    assert h2 == pytest.approx(height, rel=5e-3)


def test_den_hartog_is_referred_to_the_absorbers_frequency():
    """zeta = sqrt(3 mu / (8 (1 + mu))): Den Hartog's sqrt(3 mu / (8 (1+mu)^3)) on the
    primary's frequency, times 1 + mu."""
    mu = 0.2
    f, zeta = models.classic_tunings(mu)["den_hartog"]
    assert f == pytest.approx(1 / (1 + mu), rel=1e-12)
    assert zeta == pytest.approx(math.sqrt(3 * mu / (8 * (1 + mu) ** 3)) * (1 + mu), rel=1e-12)
