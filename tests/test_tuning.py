"""The self-tuning TMD: update laws, safety and stop reasons, on the model runner."""

import math

import numpy as np
import pytest

import tmd
from tmd import models, study, tuning
from tmd.simulate import Protocol

PARAMS = tmd.load_params()
PROTO = Protocol.parse("rest-5s")
DISTURBANCE_V = 1.5  # half the amplifiers' range (1.5 A / 0.5 A/V = 3 V)


TRUSTED = tuning.Uncertainty.none()  # the laws on the model: its files are its truth
# (the box of model error is tested in test_tuning_stops)


def _setup(freq, criterion="mean", d2=0.0, params=PARAMS):
    ex = tuning.ModelExperiment(params, freq, PROTO, criterion, d2=d2)
    safety = tuning.Safety(params, freq, DISTURBANCE_V, d2=d2, uncertainty=TRUSTED)
    return ex, safety


def safe_grid_optimum(freq, criterion="mean", d2=0.0, n=61, params=PARAMS):
    """The grid optimum of the energy study over the sets the safety check accepts."""
    _, safety = _setup(freq, criterion, d2, params)
    kp, D = study.default_active_axes(params, freq, n)
    st = study.active_study(params, freq, PROTO, kp, D, d2=d2)
    key = study.criterion_key(criterion)
    KP, DD = np.meshgrid(kp, D, indexing="ij")
    ok = safety.safe(KP, DD)
    assert ok[::10, ::10].tolist() == [[not safety.check(tuning.Point(a, b)) for b in D[::10]]
                                       for a in kp[::10]]
    Z = np.where(ok, st.maps[key], np.nan)
    i = np.unravel_index(np.nanargmax(Z), Z.shape)
    return float(Z[i]), tuning.Point(float(kp[i[0]]), float(D[i[1]]))


@pytest.mark.parametrize("freq", [5.0, 30.0, 70.0, 45.0, 17.0])
@pytest.mark.parametrize("criterion", ["mean", "extracted"])
def test_newton_reaches_the_grid_optimum(freq, criterion):
    """Within 1 % of the best safe grid point's J, in a handful of iterations."""
    J_grid, _ = safe_grid_optimum(freq, criterion)
    ex, safety = _setup(freq, criterion)
    r = tuning.tune(ex, safety, method="newton", iterations=15)
    # at 70 Hz the maximum of the mean criterion lies beyond the sampled loop's edge
    assert r.stop_reason in ("converged", "boundary"), r.iterations[-1]
    assert (r.stop_reason == "boundary") == bool(r.active_constraint)
    assert r.J >= J_grid - 0.01 * abs(J_grid), (r.J, J_grid)
    assert len(r.iterations) <= 8
    assert r.k_eff == pytest.approx(PARAMS.tmd.k_rod + r.point.Kp2 * PARAMS.gain, rel=1e-12)


def test_newton_on_another_rig(params_dir):
    """A heavier TMD mass: the optimum follows I2 w^2 of that rig."""
    text = (params_dir / "tmd.toml").read_text().replace("value = 2.51e-6", "value = 4e-6")
    (params_dir / "tmd.toml").write_text(text)
    p = tmd.load_params(params_dir)
    J_grid, _ = safe_grid_optimum(25.0, "extracted", params=p)
    ex = tuning.ModelExperiment(p, 25.0, PROTO, "extracted", d2=0.0)
    r = tuning.tune(ex, tuning.Safety(p, 25.0, DISTURBANCE_V, d2=0.0, uncertainty=TRUSTED),
                    method="newton")
    assert r.J >= 0.99 * J_grid
    assert r.k_eff == pytest.approx(4e-6 * (2 * math.pi * 25) ** 2, rel=0.05)


def test_the_printed_law_steps_as_derived():
    """(4.3) with (4.4) is Kp <- Kp - gamma J / J': each step exactly that, and it
    walks away from the maximum (toward J = 0) on either side."""
    ex, safety = _setup(30.0)
    _, best = safe_grid_optimum(30.0)
    s = tuning.ThesisSettings()
    for offset in (-0.6, 0.6):  # Kp2 below and above the optimum
        start = tuning.Point(best.Kp2 + offset, best.D2)
        r = tuning.tune(ex, safety, method="thesis", start=start, iterations=4)
        first = r.iterations[0]
        J0 = first["J"]
        gk, gd = first["gradient"]
        assert first["law_step"][0] == pytest.approx(-s.gamma_k * J0 / gk, rel=1e-9)
        assert first["law_step"][1] == pytest.approx(-s.gamma_d * J0 / gd, rel=1e-9)
        assert first["curvature"] == pytest.approx([gk * gk, gd * gd], rel=1e-12)
        kps = [it["Kp2"] for it in r.iterations]
        distance = [abs(k - best.Kp2) for k in kps]
        assert distance[-1] > distance[0]  # away from the maximum
        assert r.iterations[-1]["J"] < J0


def test_nothing_unsafe_is_commanded_near_the_instability_bound():
    """At 5 Hz the optimum sits just above Kp2 = -K_rod/(Ke ampl): starting next to
    it, neither law commands a set that is unstable or saturates."""
    ex, safety = _setup(5.0)
    bound = float(models.kp_lower_bound(PARAMS.tmd.k_rod, PARAMS.gain))
    k_min = safety.k_min
    start = tuning.Point((1.2 * k_min - PARAMS.tmd.k_rod) / PARAMS.gain, 1e-4)
    assert start.Kp2 - bound < 0.05  # V/rad from the bound
    for method in ("thesis", "newton"):
        r = tuning.tune(ex, safety, method=method, start=start, iterations=10)
        assert r.experiments
        for m in r.experiments:
            assert not safety.check(m.point), m.point
            assert PARAMS.tmd.k_rod + m.point.Kp2 * PARAMS.gain >= k_min
            M = tuning.sampled_closed_loop(PARAMS, m.point.Kp2, m.point.D2, d2=0.0)
            assert np.max(np.abs(np.linalg.eigvals(M))) < 1
            u1, u2 = safety.dac_peaks(m.point.Kp2, m.point.D2)
            assert max(u1, u2) <= 0.8 * 3.0


def test_safety_refuses_what_it_must():
    _, safety = _setup(30.0)
    bound = float(models.kp_lower_bound(PARAMS.tmd.k_rod, PARAMS.gain))
    assert "effective stiffness" in safety.check(tuning.Point(bound - 1, 1e-3))
    assert "negative" in safety.check(tuning.Point(-8.0, -1e-3))
    assert "not finite" in safety.check(tuning.Point(math.nan, 1e-3))
    # at 70 Hz the continuous model's optimum is unstable with the E-box's delay
    _, safety70 = _setup(70.0)
    why = safety70.check(tuning.Point(9.32, 0.00158))
    assert "sampled closed loop" in why
    # a disturbance near the amplifiers' limit saturates them
    big = tuning.Safety(PARAMS, 30.0, 2.9, d2=0.0, uncertainty=TRUSTED)
    assert "saturate" in big.check(tuning.Point(-7.98, 1.7e-3))


def test_a_repeated_safety_query_is_the_same_and_a_changed_setting_is_asked_again():
    """Safety.safe remembers its latest queries (the prior tuner asks for the same grid once
    per tuning): a repeat gives the same answer, a caller's change to the answer does not
    stick, and a setting changed after construction is checked anew."""
    safety = tuning.Safety(PARAMS, 30.0, DISTURBANCE_V, delay=1)
    kp = np.linspace(-12.0, 4.0, 41)
    d = np.full_like(kp, 2e-3)
    first = safety.safe(kp, d)
    assert first.any() and not first.all()  # the grid crosses the safe set's edge
    first[:] = False
    again = safety.safe(kp, d)
    assert np.array_equal(again, [safety.check(tuning.Point(a, b)) == "" for a, b in zip(kp, d)])
    safety.current_margin = 1e-6  # now every set that moves the amplifiers is refused
    assert not safety.safe(kp, d).any()


class _Fake:
    """An experiment that returns what it is told to."""

    def __init__(self, fn, **extra):
        self.fn, self.extra = fn, extra

    def measure(self, points):
        out = []
        for p in points:
            m = tuning.Measurement(p, self.fn(p), 0.1, 1.0)
            for k, v in self.extra.items():
                setattr(m, k, v)
            out.append(m)
        return out


@pytest.mark.parametrize("method", ["thesis", "newton"])
def test_each_stop_reason_on_the_model(method):
    ex, safety = _setup(30.0)
    assert tuning.tune(ex, safety, method=method, iterations=1).stop_reason == "iterations"
    nan = tuning.tune(_Fake(lambda p: math.nan), safety, method=method)
    assert nan.stop_reason == "nan"
    flat = tuning.tune(_Fake(lambda p: 0.5), safety, method=method)
    assert flat.stop_reason == "no-progress"
    limit = _Fake(lambda p: 0.5, limit_fraction=0.2)
    limit.max_limit_fraction = 0.01
    assert tuning.tune(limit, safety, method=method).stop_reason == "limit"
    aborted = _Fake(lambda p: 0.5, aborted="the bus failed")
    assert tuning.tune(aborted, safety, method=method).stop_reason == "aborted"


def test_converged_and_refused():
    ex, safety = _setup(30.0)
    assert tuning.tune(ex, safety, method="newton").stop_reason == "converged"
    # the printed law walks off toward J = 0 until the safety check refuses it
    r = tuning.tune(ex, safety, method="thesis", iterations=40)
    assert r.stop_reason == "refused"
    assert all(not safety.check(m.point) for m in r.experiments)


@pytest.mark.parametrize("freq,match", [(0.0, "--freq.*positive"), (-3.0, "--freq"),
                                        (1024.0, "Nyquist"), (math.nan, "--freq")])
def test_bad_frequency(freq, match):
    with pytest.raises(tuning.TuningError, match=match):
        tuning.ModelExperiment(PARAMS, freq, PROTO)


def test_bad_start_and_settings():
    ex, safety = _setup(30.0)
    with pytest.raises(tuning.TuningError, match="start point is not safe"):
        tuning.tune(ex, safety, start=tuning.Point(-20.0, 1e-3))
    with pytest.raises(tuning.TuningError, match="--method"):
        tuning.tune(ex, safety, method="simplex")
    with pytest.raises(tuning.TuningError, match="--iterations"):
        tuning.tune(ex, safety, iterations=0)
