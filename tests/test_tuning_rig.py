"""Tuning with the machine in the loop, on the virtual rig and the emulated E/BOX."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

import tmd
from conftest import run_tmd
from tmd import runs, tuning, tuning_rig
from tmd.simulate import Protocol
from tmd.virtual import Nonidealities, VirtualRig

PARAMS = tmd.load_params()
IDEAL = dataclasses.replace(Nonidealities.none(), internal_damping=True)
V = 1.5  # disturbance amplitude on DAC 1 [V]
NOISY = dataclasses.replace(Nonidealities(), actuator_zero=False, encoder_resonance=False,
                            force_sensor_dynamics=False)  # counts, noise, delay: what is modelled


def _rig(seed=1, nonideal=None):
    return VirtualRig(PARAMS, "tmd", nonideal=nonideal, seed=seed)


def test_newton_tunes_the_virtual_rig_safely():
    """The whole tuning in one loop: every set it commanded passed the safety check with
    the rig's delay, J rose above the start's and the controller-off reference's, the run
    ended normally with its outputs at 0 V."""
    f = 30.0
    rig = _rig(seed=2, nonideal=NOISY)
    safety = tuning.Safety(PARAMS, f, V, delay=rig.delay_samples)
    with tuning_rig.RigExperiment(PARAMS, rig, f, "extracted", disturbance_V=V) as ex:
        off = ex.controller_off()
        r = tuning.tune(ex, safety, newton=tuning.NewtonSettings.for_rig(), iterations=10)
    run = ex.run
    assert r.stop_reason == "converged", r.iterations[-1]
    assert r.J > r.iterations[0]["J"] > off.J
    sched = [s for s in ex.loop.schedule if not s["extends"]]  # windows measured again aside
    assert len(sched) == len(r.experiments) + 1  # and the controller-off reference
    assert all(safety.safe(s["Kp2"], s["D2"]) for s in sched[1:])
    assert [s["sample"] for s in sched] == sorted(s["sample"] for s in sched)
    assert not run.aborted and "ended by the controller" in run.reason
    assert np.all(run.dac[-1] == 0)
    assert r.rig_seconds == pytest.approx(sum(w[1] for w in ex.windows[1:]) / 2048
                                          + sum(s["settle"] for s in sched[1:]) / 2048)
    assert all(m.criteria["stationary"] for m in r.experiments)


def test_rig_stops_on_the_current_limit():
    f = 30.0
    lax = tuning.Safety(PARAMS, f, 2.95, current_margin=10.0)  # lets the saturating sets pass
    with tuning_rig.RigExperiment(PARAMS, _rig(), f, "extracted", disturbance_V=2.95,
                                  max_limit_fraction=0.0) as ex:
        r = tuning.tune(ex, lax, iterations=3)
    assert r.stop_reason == "limit"
    assert r.experiments[-1].limit_fraction > 0


def test_a_disturbance_beyond_the_amplifiers_is_refused_before_anything_runs():
    from tmd.ebox import RigLimitError

    ex = tuning_rig.RigExperiment(PARAMS, _rig(), 30.0, "extracted", disturbance_V=3.5)
    with pytest.raises(RigLimitError, match="current limit"):
        ex.start()
    assert ex._thread is None


def test_rig_stops_when_the_run_ends():
    f = 30.0
    with tuning_rig.RigExperiment(PARAMS, _rig(), f, "extracted", disturbance_V=V,
                                  max_seconds=4.0) as ex:
        r = tuning.tune(ex, tuning.Safety(PARAMS, f, V), iterations=5)
    assert r.stop_reason == "aborted"
    assert ex.run.y.shape[0] <= 4 * 2048


class _FailingRig(VirtualRig):
    """A virtual rig whose bus fails after `after` samples."""

    def __init__(self, *a, after, **kw):
        super().__init__(*a, **kw)
        self.after = after

    def exchange(self, u):
        if self._k >= self.after:
            raise OSError("the bus went away")
        return super().exchange(u)


def test_a_fault_aborts_the_tuning_with_the_outputs_at_zero():
    f = 30.0
    rig = _FailingRig(PARAMS, "tmd", seed=1, after=3 * 2048)
    with tuning_rig.RigExperiment(PARAMS, rig, f, "extracted", disturbance_V=V) as ex:
        r = tuning.tune(ex, tuning.Safety(PARAMS, f, V), iterations=5)
    assert r.stop_reason == "aborted"
    assert ex.run.aborted and "bus went away" in ex.run.reason
    assert np.all(ex.run.dac[-1] == 0)
    assert r.experiments and all(np.isfinite(m.J) for m in r.experiments)


def test_bad_rig_settings():
    with pytest.raises(tuning.TuningError, match="--criterion"):
        tuning_rig.RigExperiment(PARAMS, _rig(), 30.0, "loudest", disturbance_V=V)
    with pytest.raises(tuning.TuningError, match="window must be positive"):
        tuning_rig.RigExperiment(PARAMS, _rig(), 30.0, disturbance_V=V, window=0.0)
    with pytest.raises(tuning.TuningError, match="Nyquist"):
        tuning_rig.RigExperiment(PARAMS, _rig(), 2000.0, disturbance_V=V)
    ex = tuning_rig.RigExperiment(PARAMS, _rig(), 30.0, disturbance_V=V)
    with pytest.raises(tuning.TuningError, match="not running"):
        ex.measure([tuning.Point(-8.0, 1e-3)])


def _tmd(*args):
    proc = subprocess.run([sys.executable, "-m", "tmd", *args], capture_output=True, text=True)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.long  # minutes of rig time
def test_tune_virtual_records_the_run_and_never_overwrites(tmp_path):
    out = tmp_path / "t.json"
    args = ("tune", "--rig", "virtual", "--freq", "30", "--criterion", "extracted",
            "--iterations", "2", "--runs", str(tmp_path), "--rrd", str(tmp_path / "log.rrd"),
            "--json", str(out))
    code, stdout, err = _tmd(*args)
    s = json.loads(out.read_text())
    assert code == s["exit_code"] == {"iterations": 4, "converged": 0}[s["stop_reason"]], err
    assert s["rig"] == "virtual" and s["stop_reason"] in ("iterations", "converged")
    assert s["rig_settings"]["delay_samples"] == 1
    rec = runs.load_run(s["run"])
    assert rec.experiment["kind"] == "tune" and s["method"] == "prior"  # the default
    sched = [x for x in rec.experiment["schedule"] if not x["extends"]]
    assert len(sched) == 1 + s["n_experiments"] >= 4  # the controller off, then the tuning
    assert rec.backend == "virtual:tmd" and rec.recorded_at
    # the viewing copy carries the run's own samples: every theta1 it shows is one the
    # run file recorded, exactly
    from tmd import rerun_log

    shown = rerun_log.read_rrd_scalars(tmp_path / "log.rrd")["/signals/theta1"]
    assert shown.size > 0 and np.isin(shown, rec.run.y[:, 0]).all()
    assert s["rms_theta1_controller_off"] > 0 and s["rig_seconds"] > 0
    code, _, err = _tmd(*args)
    assert code in (0, 4), err
    assert json.loads(out.read_text())["run"] != s["run"]  # a second run: a new file


def test_tune_on_the_emulated_ebox(tmp_path, shared_machine):
    """The same tuner over the bytes of an emulated E/BOX, paced in real time (in this
    process, so that the box has the shared machine's watchdog and miss bound)."""
    out = tmp_path / "t.json"
    proc = run_tmd("tune", "--rig", "ebox", "--emulate", "--freq", "30", "--method",
                   "thesis", "--iterations", "1", "--window", "0.34", "--settle-max", "0.2",
                   "--criterion", "extracted", "--runs", tmp_path, "--no-rrd", "--json", out)
    s = json.loads(out.read_text())
    assert s["backend"] == "ebox-emulated"
    assert runs.load_run(s["run"]).experiment["schedule"]
    assert len(s["experiments"]) == 3 and all(np.isfinite(m["J"]) for m in s["experiments"])
    assert s["stop_reason"] == "iterations" and proc.returncode == 4, proc.stderr


@pytest.mark.parametrize("freq", [12.0, 30.0, 70.0])
def test_the_sampled_twin_is_the_ideal_rig(freq):
    """The steady state of the sampled closed loop is what the ideal virtual rig measures,
    to 1e-3, where the continuous model is off by far more at low frequency."""
    # the twin's fidelity, not the safety's box: the files trusted
    safety = tuning.Safety(PARAMS, freq, V, delay=0, uncertainty=tuning.Uncertainty.none())
    pts = [tuning.default_start(PARAMS, freq, safety=safety)]
    twin = tuning_rig.SampledModelExperiment(PARAMS, freq, "extracted", disturbance_V=V, delay=0)
    with tuning_rig.RigExperiment(PARAMS, _rig(nonideal=IDEAL), freq, "extracted",
                                  disturbance_V=V) as ex:
        (g,) = ex.measure(pts)
    (m,) = twin.measure(pts)
    for key in ("J", "J_ctrl_mean", "J_extracted", "J_total", "J_partial"):
        assert g.criteria[key] == pytest.approx(m.criteria[key], rel=1e-3, abs=1e-4), key
    assert g.rms_theta1 == pytest.approx(m.rms_theta1, rel=1e-3)


@pytest.mark.long  # minutes of rig time
def test_tuned_on_the_noisy_rig_within_the_spread_of_the_twins_optimum():
    """Encoder counts, ADC noise and the delay on: over seeds the tuned J lies within
    three spreads of the sampled twin's optimum; the gains, on a flat top, nearby."""
    f = 30.0
    safety = tuning.Safety(PARAMS, f, V, delay=1)
    twin = tuning.tune(tuning_rig.SampledModelExperiment(PARAMS, f, "extracted",
                                                         disturbance_V=V, delay=1), safety)
    got = []
    for seed in range(4):
        with tuning_rig.RigExperiment(PARAMS, _rig(seed, NOISY), f, "extracted",
                                      disturbance_V=V) as ex:
            r = tuning.tune(ex, safety, newton=tuning.NewtonSettings.for_rig())
        assert r.stop_reason == "converged"
        got.append((r.J, r.k_eff, r.d_eff))
    J, k, d = np.array(got).T
    spread = max(J.std(ddof=1), 1e-3 * twin.J)
    assert abs(J.mean() - twin.J) < 3 * spread
    assert np.all(np.abs(k / twin.k_eff - 1) < 0.15)  # 11.6-12.7 % with the 2-s settling
    assert np.all((d > twin.d_eff / 3) & (d < twin.d_eff * 3))


def test_extremum_seeking_runs_safely_and_climbs():
    """Classic ESC on the virtual rig: every dithered set safe, the run kept, J's estimate
    above where it started after a while."""
    f = 30.0
    safety = tuning.Safety(PARAMS, f, V, delay=1)
    start = tuning.absorber_point(PARAMS, f, stiffness=0.6, zeta=0.1)  # far from the optimum
    r = tuning_rig.esc_tune(PARAMS, _rig(1, NOISY), f, "extracted", safety, disturbance_V=V,
                            start=start, settings=tuning_rig.ESCSettings(seconds=40.0))
    J = np.array(r.trajectory["J"])
    assert r.stop_reason == "seconds" and not r.run.aborted
    assert np.mean(J[-100:]) > np.mean(J[:100])
    assert not safety.check(r.point)
    with pytest.raises(tuning.TuningError, match="start point is not safe"):
        tuning_rig.esc_tune(PARAMS, _rig(), f, "extracted", safety, disturbance_V=V,
                            start=tuning.Point(-20.0, 1e-3))


@pytest.mark.parametrize("signum,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_stops_extremum_seeking_as_it_stops_newton(tmp_path, signum, code):
    """Old: tune --method esc ran outside the signal handlers; a Ctrl-C raised in the
    waiting main thread, the run was lost and the exit was Python's. Now it takes the
    one stop path: ramped to 0 V, the run saved aborted with the reason, exit 128 + N."""
    import os
    import signal
    import threading
    import time

    from tmd import cli

    sig = getattr(signal, signum)

    def send():
        end = time.monotonic() + 60
        while time.monotonic() < end and not any(
                t.name == "ebox-loop" and t.is_alive() for t in threading.enumerate()):
            time.sleep(0.01)
        time.sleep(0.5)
        os.kill(os.getpid(), sig)

    t = threading.Thread(target=send, daemon=True)
    t.start()
    out = tmp_path / "o.json"
    got = cli.main(["tune", "--rig", "virtual", "--method", "esc", "--freq", "33",
                    "--realtime", "--max-seconds", "60", "--runs", str(tmp_path), "--no-rrd",
                    "--json", str(out)])
    t.join()
    doc = json.loads(out.read_text())
    rec = runs.load_run(doc["run"])
    assert got == code and doc["aborted"] and doc["valid"] is False
    assert doc["stop_reason"] == "aborted"
    assert rec.run.aborted and signum in rec.run.reason
    assert rec.run.dac[-1].tolist() == [0.0, 0.0]
    assert 0 < rec.run.y.shape[0] < 60 * PARAMS.ebox.sample_rate


class _SampleBySample(VirtualRig):
    """The virtual rig without its compiled stretches: every sample through exchange()."""

    run_span = None


def _the_same_run(a, b):
    for name in ("y", "dac", "current", "excitation"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.aborted, a.reason) == (b.aborted, b.reason)


def test_a_tuning_on_compiled_stretches_is_the_tuning_sample_by_sample():
    """The loop runs the settling and the windows of a held PD compiled: the same run,
    to the bit, and the same experiments as the loop's per-sample path (which a real
    E/BOX always takes)."""
    f = 30.0
    safety = tuning.Safety(PARAMS, f, V, delay=1)
    start = tuning.absorber_point(PARAMS, f, stiffness=0.6, zeta=0.1)
    out = []
    for rig in (_rig(seed=3), _SampleBySample(PARAMS, "tmd", seed=3)):
        with tuning_rig.RigExperiment(PARAMS, rig, f, "total", disturbance_V=V) as ex:
            r = tuning.tune(ex, safety, start=start, iterations=4,
                            newton=tuning.NewtonSettings.for_rig())
        out.append((r, ex))
    (fast, ex_fast), (slow, ex_slow) = out
    assert len(fast.experiments) == len(slow.experiments) >= 5
    assert [m.J for m in fast.experiments] == [m.J for m in slow.experiments]
    assert ex_fast.windows == ex_slow.windows
    _the_same_run(ex_fast.run, ex_slow.run)


def test_extremum_seeking_on_compiled_stretches_is_extremum_seeking_sample_by_sample():
    """Between two updates the seeker's lock-in takes a stretch in closed form: its
    estimate differs from the per-sample recursion's only by rounding."""
    f = 30.0
    safety = tuning.Safety(PARAMS, f, V, delay=1)
    start = tuning.absorber_point(PARAMS, f, stiffness=0.6, zeta=0.1)
    settings = tuning_rig.ESCSettings(seconds=6.0)
    fast, slow = (tuning_rig.esc_tune(PARAMS, rig, f, "total", safety, disturbance_V=V,
                                      start=start, settings=settings)
                  for rig in (_rig(seed=4), _SampleBySample(PARAMS, "tmd", seed=4)))
    assert len(fast.trajectory["t"]) == len(slow.trajectory["t"]) > 300
    for key in ("Kp2", "D2", "J"):
        np.testing.assert_allclose(fast.trajectory[key], slow.trajectory[key], rtol=1e-12,
                                   err_msg=key)
    np.testing.assert_allclose(fast.run.y, slow.run.y, rtol=0, atol=1e-12)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the point of it
def test_a_stretch_that_diverges_is_run_again_sample_by_sample():
    """A held controller that destabilizes the rig: the compiled stretch is undone and the
    per-sample loop stops the run where the output first is not finite, as without
    compiled stretches."""
    from tmd.ebox import EBox, pd_controller

    class Held:
        def __init__(self):
            self.pd = pd_controller(K1=-1e308)  # its output overflows once |theta1| > 1.8 rad
            self.calls = 0

        def reset(self, fs):
            self.pd.reset(fs)

        def span(self, limit):
            return self.pd, limit

        def absorb(self, y, u):
            pass

        def __call__(self, y, fs):
            self.calls += 1
            return self.pd(y, fs)

    exc = np.zeros((4096, 2))
    exc[:10, 0] = 0.1
    runs_ = []
    for rig in (_rig(nonideal=Nonidealities.none()),
                _SampleBySample(PARAMS, "tmd", nonideal=Nonidealities.none())):
        held = Held()
        runs_.append((EBox(rig, PARAMS).run(held, 2.0, exc, per_sample=True), held))
    (fast, held_fast), (slow, _) = runs_
    assert slow.aborted and "controller FloatingPointError" in slow.reason
    assert held_fast.calls > 0  # the stretch was undone, the samples called one by one
    _the_same_run(fast, slow)
