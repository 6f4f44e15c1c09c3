"""Settling before a rig measurement: the wait from the sampled loop, and the lock-in's
check that the window's two halves agree (else the window is measured again)."""

import numpy as np
import pytest

import tmd
from tmd import tuning, tuning_rig
from tmd.virtual import VirtualRig

PARAMS = tmd.load_params()
FS = 2048.0


def _window(f=30.0, seconds=1.0, transient=0.0, decay=1.0, noise=1e-4, seed=0):
    n = int(seconds * FS)
    t = np.arange(n) / FS
    phase = 2 * np.pi * f * t + 0.3
    rng = np.random.default_rng(seed)
    x = 0.02 * np.sin(phase + 0.4) + noise * rng.standard_normal(n)
    x += transient * np.exp(-decay * t) * np.sin(2 * np.pi * 41.0 * t)  # a decaying mode
    x += transient * np.exp(-decay * t) * np.sin(phase)  # and its share at the tone
    return x, phase


@pytest.mark.parametrize("seed", range(5))
def test_a_settled_window_is_stationary(seed):
    change, noise = tuning_rig.stationarity(*_window(seed=seed))
    assert change < 4 * noise
    assert noise == pytest.approx(2 * 1e-4 * np.sqrt(2 / 1024) / 0.02, rel=0.1)  # halves of 15 periods


def test_a_window_on_a_decaying_transient_is_not():
    change, noise = tuning_rig.stationarity(*_window(transient=0.005, decay=2.0))
    assert change > 10 * noise and change > 5e-3


def test_too_short_a_wait_is_measured_again_on_the_rig():
    """Settling cut to 0.2 s where the sampled loop needs about 2 s: the first window's
    halves disagree, the same gains are measured again, and the point that is kept
    had settled; the rig time counts every window."""
    f = 30.0
    safety = tuning.Safety(PARAMS, f, 1.5)
    p = tuning.default_start(PARAMS, f, safety=safety)
    assert tuning.settle_time(PARAMS, p.Kp2, p.D2) > 1.0
    rig = VirtualRig(PARAMS, "tmd", seed=1)
    with tuning_rig.RigExperiment(PARAMS, rig, f, "extracted", disturbance_V=1.5,
                                  settle_max=0.2, max_extensions=3) as ex:
        (m,) = ex.measure([p])
    assert ex.extensions >= 1
    extends = [s for s in ex.loop.schedule if s["extends"]]
    assert len(extends) == ex.extensions
    assert m.seconds == pytest.approx(0.2 + (1 + ex.extensions) * ex.window, rel=1e-3)
    assert m.criteria["stationary"] == 1.0 or ex.extensions == 3
