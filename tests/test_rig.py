"""The E-box interface, the virtual rig, recorded runs and the FRF identification."""

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import tmd
from conftest import run_tmd
from tmd import identify, recording, runs
from tmd.ebox import EBox, RigLimitError, pd_controller, white_noise
from tmd.virtual import Nonidealities, VirtualRig

PARAMS = tmd.load_params()
IDEAL = dataclasses.replace(Nonidealities.none(), internal_damping=True)
K1, D1 = PARAMS.payload.K1, PARAMS.payload.D1


def _frf(config, nonideal, seed=1):
    rig = VirtualRig(PARAMS, config, nonideal, seed=seed)
    run, exp, _ = identify.frf_experiment(PARAMS, rig, seed=seed + 1)
    F = identify.frfs_from_run(run, exp["nperseg"])
    f = F["theta1_over_U"].f_hz
    return f, F, identify.sampled_model_frfs(PARAMS, config, f, K1=K1, D1=D1)


def test_sampled_model_of_the_payload_alone():
    """The payload configuration is one inertia (payload.toml's I1) under its PD: its
    plant theta1/u is the sampled g/(I1 s^2), and theta2 does not move."""
    f = np.array([3.0, 10.0, 40.0, 200.0])
    M = identify.sampled_model_frfs(PARAMS, "payload", f, K1=K1, D1=D1, Kp2=-3.0, D2=1e-3)
    fs, g, I1 = PARAMS.ebox.sample_rate, PARAMS.gain, PARAMS.payload.I1
    z = np.exp(2j * np.pi * f / fs)
    h = 1 / fs
    plant = g / I1 * h * h * (z + 1) / (2 * (z - 1) ** 2)  # ZOH of a double integrator
    np.testing.assert_allclose(M["theta1_over_u"], plant, rtol=1e-9)
    assert np.all(M["theta2_over_U"] == 0)
    T = identify.sampled_model_frfs(PARAMS, "tmd", f, K1=K1, D1=D1)
    assert not np.allclose(T["theta1_over_u"], M["theta1_over_u"], rtol=0.05)
    with pytest.raises(ValueError, match="no sampled model"):
        identify.sampled_model_frfs(PARAMS, "clamped", f, K1=K1, D1=D1)


@pytest.mark.parametrize("config", ["tmd", "pato"])
def test_ideal_rig_matches_the_model(config):
    """Non-idealities off (the rod's damping kept): within 0.5 dB and 3 deg from 2 to
    150 Hz, coherence above 0.95."""
    f, F, M = _frf(config, IDEAL)
    band = (f >= 2) & (f <= 150)
    for key in ("theta1_over_U", "theta2_over_U", "theta2_over_theta1", "theta1_over_u"):
        ratio = F[key].H[band] / M[key][band]
        assert np.max(np.abs(20 * np.log10(np.abs(ratio)))) < 0.5, key
        assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 3.0, key
        assert np.min(F[key].coherence[band]) > 0.95, key


def test_nonidealities_show_where_the_thesis_saw_them():
    """All on: close below 100 Hz, off above 150 Hz and around 900 Hz."""
    f, F, M = _frf("tmd", Nonidealities())
    err = np.abs(20 * np.log10(np.abs(F["theta1_over_U"].H / M["theta1_over_U"])))
    coh = F["theta1_over_U"].coherence
    low, high, enc = (f >= 2) & (f <= 100), (f > 150) & (f < 800), (f > 850) & (f < 950)
    assert np.median(err[low]) < 0.5
    assert np.median(err[high]) > 3 * np.median(err[low]) and np.median(coh[high]) < 0.9
    assert np.max(err[enc]) > 6.0


def test_same_seed_same_bytes(tmp_path):
    paths = []
    for i in range(2):
        rig = VirtualRig(PARAMS, "tmd", seed=5)
        run, exp, ctl = identify.frf_experiment(PARAMS, rig, seed=5, duration=20.0)
        paths.append(runs.save_run(tmp_path / f"r{i}.h5", run, experiment=exp, controller=ctl,
                                   backend="virtual:tmd", seed=5, params=PARAMS, timestamp=False))
    assert paths[0].read_bytes() == paths[1].read_bytes()
    rig = VirtualRig(PARAMS, "tmd", seed=6)
    run, exp, ctl = identify.frf_experiment(PARAMS, rig, seed=6, duration=20.0)
    other = runs.save_run(tmp_path / "r2.h5", run, experiment=exp, controller=ctl,
                          backend="virtual:tmd", seed=6, params=PARAMS, timestamp=False)
    assert other.read_bytes() != paths[0].read_bytes()


def _saved(tmp_path, name="run.h5"):
    rig = VirtualRig(PARAMS, "tmd", seed=1)
    run, exp, ctl = identify.frf_experiment(PARAMS, rig, seed=1, duration=16.0)
    return run, runs.save_run(tmp_path / name, run, experiment=exp, controller=ctl,
                              backend="virtual:tmd", seed=1, params=PARAMS,
                              nonidealities=Nonidealities().as_dict())


def test_run_file_round_trip(tmp_path):
    run, path = _saved(tmp_path)
    r = runs.load_run(path)
    np.testing.assert_array_equal(r.run.y, run.y)
    np.testing.assert_array_equal(r.run.dac, run.dac)
    assert r.seed == 1 and r.backend == "virtual:tmd" and not r.run.aborted
    assert r.controller["K1"] == K1 and r.experiment["name"] == "frf"
    assert set(r.params_sha256) == {p.name for p in PARAMS.files}
    with h5py.File(path) as f:
        assert f["theta1"].attrs["unit"] == "rad" and f["u_shunt"].attrs["unit"] == "V"


def test_truncated_corrupt_and_foreign_files(tmp_path):
    _, path = _saved(tmp_path)
    data = path.read_bytes()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(runs.RunFileError, match="trunc.h5: not a readable HDF5"):
        runs.load_run(trunc)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all" * 100)
    with pytest.raises(runs.RunFileError, match="junk.h5"):
        runs.load_run(junk)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(runs.RunFileError, match="foreign.h5: not a tmd run file"):
        runs.load_run(foreign)
    old = tmp_path / "old.h5"
    old.write_bytes(data)
    with h5py.File(old, "r+") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(runs.RunFileError, match="schema version 99"):
        runs.load_run(old)
    gone = tmp_path / "gone.h5"
    gone.write_bytes(data)
    with h5py.File(gone, "r+") as f:
        del f["force"]
    with pytest.raises(runs.RunFileError, match="channel 'force' is missing"):
        runs.load_run(gone)
    with pytest.raises(runs.RunFileError, match="no such run file"):
        runs.load_run(tmp_path / "nothing.h5")


def test_unwritable_folder_leaves_nothing(tmp_path, read_only_dir):
    """A folder that is missing, and one on a read-only mount (which root cannot write
    either; a folder's mode bits root writes through): one error, nothing left."""
    run, _ = _saved(tmp_path)
    with pytest.raises(runs.RunFileError, match="does not exist"):
        runs.save_run(tmp_path / "no" / "r.h5", run, experiment={}, controller={},
                      backend="virtual", seed=1, params=PARAMS)
    with pytest.raises(runs.RunFileError, match="cannot write .*r.h5: Read-only file system"):
        runs.save_run(read_only_dir / "r.h5", run, experiment={}, controller={},
                      backend="virtual", seed=1, params=PARAMS)
    assert list(read_only_dir.iterdir()) == []


def test_full_disk_leaves_nothing(tmp_path, small_disk):
    """On a real full disk (a 64 KiB tmpfs) saving is one error naming the run, and
    leaves no partial or temporary file (h5py writing the file itself crashed the
    process with a segmentation fault there)."""
    run, _ = _saved(tmp_path, "first.h5")
    assert (tmp_path / "first.h5").stat().st_size > 64 * 1024
    with pytest.raises(runs.RunFileError, match=r"cannot write .*second.h5: No space left"):
        runs.save_run(small_disk / "second.h5", run, experiment={}, controller={},
                      backend="virtual", seed=1, params=PARAMS)
    assert list(small_disk.iterdir()) == []


def test_controller_fault_stops_safely():
    """A controller that raises, or returns NaN, sets the DACs to 0 V; the run is kept."""
    rig = VirtualRig(PARAMS, "tmd", seed=1)
    box = EBox(rig, PARAMS)
    n = 2048
    exc = np.zeros((n, 2))
    calls = {"n": 0}

    def faulty(y, fs):
        calls["n"] += 1
        if calls["n"] == 100:
            raise RuntimeError("sensor went away")
        return np.array([0.5, -0.5])

    r = box.run(faulty, 1.0, exc)
    assert r.aborted and "sample 99" in r.reason and "sensor went away" in r.reason
    assert r.y.shape[0] == 100 and np.all(r.dac[-1] == 0.0)
    assert np.all(rig._pending == 0.0) and np.all(rig._i == 0.0)

    def nan_controller(y, fs):
        return np.array([np.nan, 0.0])

    r = box.run(nan_controller, 1.0, exc)
    assert r.aborted and "nan" in r.reason.lower()


def test_gains_change_while_running():
    rig = VirtualRig(PARAMS, "tmd", seed=1)
    box = EBox(rig, PARAMS)
    c = pd_controller(K1=K1, D1=D1)
    seen = []

    def ctl(y, fs):
        if len(seen) == 1000:
            c.set(Kp2=-5.0)
        seen.append(c.gains["Kp2"])
        return c(y, fs)

    ctl.reset = c.reset
    exc = np.zeros((2048, 2))
    exc[:, 0] = white_noise(2048, 0.5, seed=1)
    r = box.run(ctl, 1.0, exc)
    assert not r.aborted and seen[999] == 0.0 and seen[1000] == -5.0
    assert np.all(r.dac[:1001, 1] == 0.0) and np.any(r.dac[1002:, 1] != 0.0)
    with pytest.raises(KeyError, match="unknown gains"):
        c.set(K3=1.0)


def test_compiled_and_per_sample_loops_agree():
    rig = VirtualRig(PARAMS, "tmd", seed=2)
    box = EBox(rig, PARAMS)
    exc = np.zeros((4096, 2))
    exc[:, 0] = white_noise(4096, 1.0, seed=3)
    c = pd_controller(K1=K1, D1=D1, Kp2=-5.0, D2=1e-3)
    a = box.run(c, 2.0, exc)
    b = box.run(c, 2.0, exc, per_sample=True)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.dac, b.dac)


def test_limits_are_checked_before_running():
    box = EBox(VirtualRig(PARAMS, "tmd"), PARAMS)
    c = pd_controller()
    with pytest.raises(RigLimitError, match="beyond the DAC"):
        box.run(c, 1.0, np.full((2048, 2), 11.0))
    with pytest.raises(RigLimitError, match="shape"):
        box.run(c, 1.0, np.zeros((100, 2)))
    with pytest.raises(RigLimitError, match="positive"):
        box.run(c, -1.0, np.zeros((0, 2)))
    with pytest.raises(RigLimitError, match="NaN"):
        box.run(c, 1.0, np.full((2048, 2), np.nan))
    with pytest.raises(RigLimitError, match="too short"):
        identify.frf_experiment(PARAMS, VirtualRig(PARAMS, "tmd"), duration=5.0)
    for bad in (-1.0, 0.0, float("nan")):
        with pytest.raises(RigLimitError, match="record length must be positive"):
            identify.frf_experiment(PARAMS, VirtualRig(PARAMS, "tmd"), duration=bad)
    with pytest.raises(RigLimitError, match="rms must be positive"):
        identify.frf_experiment(PARAMS, VirtualRig(PARAMS, "tmd"), rms=-1.0)


def test_current_saturates():
    rig = VirtualRig(PARAMS, "tmd", seed=1)
    r = EBox(rig, PARAMS).run(pd_controller(), 0.5, np.full((1024, 2), 9.0), max_saturation=1.0)
    assert r.saturation["fraction"] > 0.99 and r.valid
    assert np.max(np.abs(r.current)) == pytest.approx(PARAMS.rig.current_limit)
    assert np.max(np.abs(r.y[:, 2])) == pytest.approx(PARAMS.rig.current_limit * PARAMS.actuators.shunt,
                                                      rel=1e-2)


def test_identify_frf_cli(tmp_path):
    out = tmp_path / "frf.json"
    proc = run_tmd("identify", "frf", "--seed", "4",
                   "--duration", "20", "--runs", str(tmp_path), "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    s = json.loads(out.read_text())
    assert {"f_hz", "theta1_over_U", "theta2_over_U", "theta2_over_theta1", "run"} <= set(s)
    for key in ("theta1_over_U", "theta2_over_U", "theta2_over_theta1"):
        assert set(s[key]) == {"mag_db", "phase_deg", "coherence"}
        assert len(s[key]["mag_db"]) == len(s["f_hz"])
    r = runs.load_run(s["run"])
    assert r.controller["Kp2"] == 0.0 and r.seed == 4


def test_rrd_reads_back_the_same_samples(tmp_path):
    from tmd import rerun_log

    run, path = _saved(tmp_path)
    rerun_log.write_rrd(tmp_path / "run.rrd", runs.load_run(path), shunt=PARAMS.actuators.shunt,
                        force_sensitivity=PARAMS.actuators.force_sensitivity)
    s = rerun_log.read_rrd_scalars(tmp_path / "run.rrd")
    np.testing.assert_array_equal(s["/angles/theta1"], run.y[:, 0])
    np.testing.assert_array_equal(s["/angles/theta2"], run.y[:, 1])
    np.testing.assert_array_equal(s["/dac/dac1"], run.dac[:, 0])
    np.testing.assert_allclose(s["/current"], run.y[:, 2] / PARAMS.actuators.shunt, rtol=1e-15)
    np.testing.assert_allclose(s["/force"], run.y[:, 3] * PARAMS.actuators.force_sensitivity,
                               rtol=1e-15)


def test_view_command(tmp_path):
    _, path = _saved(tmp_path)
    proc = run_tmd("view", str(path), "--web", "--print")
    assert proc.returncode == 0, proc.stderr
    assert "--web-viewer --bind 127.0.0.1" in proc.stdout and proc.stdout.strip().endswith(".rrd")
    assert path.with_suffix(".rrd").exists()


@pytest.mark.parametrize("nonideal", [Nonidealities(), IDEAL], ids=["real", "ideal"])
def test_k_rod_fit_within_two_percent(nonideal):
    rig = VirtualRig(PARAMS, "clamped", nonideal, seed=3, force_on=1, static_force_sensor=True)
    run, _, _ = identify.static_ramp_experiment(PARAMS, rig)
    assert not run.aborted
    fit = identify.stiffness_fit(run, PARAMS)
    assert fit["k_rod"] == pytest.approx(PARAMS.tmd.k_rod, rel=0.02)


def test_k_rod_fit_follows_the_rod():
    other = PARAMS.replace("tmd", k_rod=0.4)
    rig = VirtualRig(other, "clamped", IDEAL, seed=3, force_on=1, static_force_sensor=True)
    run, _, _ = identify.static_ramp_experiment(other, rig)
    assert identify.stiffness_fit(run, other)["k_rod"] == pytest.approx(0.4, rel=0.02)


def test_torque_from_current_matches_the_force_sensor():
    """Flat to well below the bearing resonance, off near it (3.19)."""
    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    run, exp, _ = identify.torque_experiment(PARAMS, rig, bandwidth=500.0, seed=2, duration=60.0)
    F = identify.torque_frfs(run, PARAMS, exp["nperseg"])
    fo = F["force_over_current"]
    limit = identify.band_limit(fo, 0.5, 5.0)
    assert 80.0 < limit < 300.0
    near = (fo.f_hz > 450) & (fo.f_hz < 550)
    assert np.max(fo.mag_db[near]) > 10.0  # the bearing resonance
    assert np.interp(0.5, fo.f_hz, fo.mag_db) < -3.0  # the AC coupling


def test_band_limited_noise_checks_nyquist():
    with pytest.raises(RigLimitError, match="Nyquist"):
        white_noise(1000, 1.0, seed=1, bandwidth=1024.0, sample_rate=2048.0)
    x = white_noise(2**16, 0.7, seed=1, bandwidth=200.0, sample_rate=2048.0)
    assert np.std(x) == pytest.approx(0.7, rel=1e-12)


def test_realtime_paces_the_loop():
    import time

    box = EBox(VirtualRig(PARAMS, "tmd", seed=1), PARAMS)
    exc = np.zeros((512, 2))
    t0 = time.perf_counter()
    r = box.run(pd_controller(K1=K1, D1=D1), 0.25, exc, realtime=True)
    elapsed = time.perf_counter() - t0
    assert not r.aborted and elapsed >= 0.24


def test_identify_stiffness_and_torque_cli(tmp_path):
    out = tmp_path / "k.json"
    proc = run_tmd("identify", "stiffness", "--runs",
                   str(tmp_path), "--no-rrd", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["k_rod"] == pytest.approx(0.26, rel=0.02)
    proc = run_tmd("identify", "torque", "--bandwidth", "1500",
                   "--runs", str(tmp_path), "--json", str(out))
    assert proc.returncode == 2 and "Nyquist" in proc.stderr


def test_identify_static_torque_and_leadlag_cli(tmp_path):
    out = tmp_path / "s.json"
    proc = run_tmd("identify", "static-torque", "--runs",
                   str(tmp_path), "--no-rrd", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["force_over_current"] == pytest.approx(1.0, rel=0.01)
    proc = run_tmd("identify", "frf", "--config", "payload",
                   "--payload-controller", "leadlag", "--duration", "20", "--runs",
                   str(tmp_path), "--no-rrd", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert runs.load_run(json.loads(out.read_text())["run"]).controller["type"] == "leadlag"


# ------------------------------------------------- the rig's limits and noise (issue 8.2)


def _vlimit():
    """The DAC voltage at which the amplifier reaches its current limit [V]."""
    return min(PARAMS.ebox.dac_range, PARAMS.rig.current_limit / PARAMS.actuators.ampl)


def test_current_limit_is_checked_before_and_counted_after(tmp_path):
    """Refused before running: an excitation beyond the current limit in more of its
    samples than allowed (rms 2 V: 13 % of a Gaussian's samples beyond 3 V). Counted
    after: the share of samples at the limit, with the controller's output, goes into
    the run and the file; above the threshold the run is invalid."""
    box = EBox(VirtualRig(PARAMS, "tmd", seed=1), PARAMS)
    n = 4096
    exc = np.zeros((n, 2))
    exc[:, 0] = white_noise(n, 2.0, seed=1, clip=8.0)
    with pytest.raises(RigLimitError, match="current limit"):
        box.run(pd_controller(), 2.0, exc)
    with pytest.raises(RigLimitError, match="rms"):
        identify.frf_experiment(PARAMS, VirtualRig(PARAMS, "tmd"), rms=2.0, duration=16.0)
    with pytest.raises(RigLimitError, match="max_saturation"):
        box.run(pd_controller(), 2.0, np.zeros((n, 2)), max_saturation=1.5)
    # within the limit alone (a 2 V sine), beyond it with the controller's 2 V offset
    v = _vlimit()
    exc = np.zeros((n, 2))
    exc[:, 0] = 0.66 * v * np.sin(2 * np.pi * 4 * np.arange(n) / 2048)

    def offset(y, fs):
        return np.array([0.66 * v, 0.0])

    r = box.run(offset, 2.0, exc)
    expected = np.mean(np.abs(0.66 * v + exc[:, 0]) >= v - PARAMS.ebox.dac_range / 32767)
    assert r.saturation["fraction"] == pytest.approx(expected, abs=2 / n)
    assert not r.valid and "current limit" in r.reason
    ok = box.run(offset, 2.0, exc, max_saturation=0.5)
    assert ok.valid and ok.saturation["max_fraction"] == 0.5
    path = runs.save_run(tmp_path / "sat.h5", r, experiment={}, controller={}, backend="virtual",
                         seed=1, params=PARAMS)
    back = runs.load_run(path)
    assert not back.run.valid and back.run.saturation == r.saturation
    # the default FRF run is at the limit now and then, and valid
    rig = VirtualRig(PARAMS, "tmd", seed=1)
    run, _, _ = identify.frf_experiment(PARAMS, rig, seed=1, duration=16.0)
    assert 0 < run.saturation["fraction"] < run.saturation["max_fraction"] and run.valid


def test_virtual_adc_has_the_drivers_scale():
    """The virtual rig's converters are the driver's (+-100000 ADC counts per +-10 V):
    its shunt and force voltages are whole counts, the very volts the driver makes
    of them, and so are its encoder angles and DAC outputs."""
    from tmd import ethercat as ec

    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    exc = np.zeros((2048, 2))
    exc[:, 1] = white_noise(2048, 0.5, seed=2)
    c = pd_controller(K1=K1, D1=D1)
    for run in (EBox(rig, PARAMS).run(c, 1.0, exc), EBox(rig, PARAMS).run(c, 1.0, exc,
                                                                           per_sample=True)):
        counts = np.rint(run.y[:, 2:] / PARAMS.ebox.adc_range * ec.ADC_FULL_SCALE)
        np.testing.assert_array_equal(ec.adc_volts(counts, PARAMS.ebox.adc_range), run.y[:, 2:])
        assert np.unique(counts[:, 0]).size > 10
        cpr = PARAMS.rig.encoder_counts
        enc = np.rint(run.y[:, :2] / (2 * np.pi) * cpr)
        np.testing.assert_array_equal(enc * 2 * np.pi / cpr, run.y[:, :2])
        dac = np.array([ec.dac_counts(u, PARAMS.ebox.dac_range) for u in run.dac], dtype=float)
        np.testing.assert_array_equal(dac / ec.DAC_FULL_SCALE * PARAMS.ebox.dac_range, run.dac)


def test_excitation_and_noise_sources_draw_from_independent_streams():
    """The same seed for the rig and the excitation (as `tmd identify` and the pipeline
    use): the sensor noise does not reuse the excitation's draws."""
    n = 2**15
    rig = VirtualRig(PARAMS, "tmd", seed=3)
    noise = rig.noise(n) / np.array([PARAMS.rig.shunt_noise, PARAMS.rig.force_noise])
    run, _, _ = identify.frf_experiment(PARAMS, rig, seed=3, duration=n / 2048)
    x = run.excitation[:, 0]
    bound = 5 / np.sqrt(n / 2)

    def corr(a, b):
        m = min(a.size, b.size)
        return abs(np.corrcoef(a[:m], b[:m])[0, 1])

    for j in range(2):
        for a in (x, x[0::2], x[1::2]):
            assert corr(a, noise[:, j]) < bound
    assert corr(noise[:, 0], noise[:, 1]) < bound
    # each noise source has its own stream: the shunt's noise is the same without the force's
    quiet = VirtualRig(PARAMS.replace("rig", force_noise=0.0), "tmd", seed=3).noise(n)
    np.testing.assert_array_equal(quiet[:, 0], rig.noise(n)[:, 0])
    assert np.all(quiet[:, 1] == 0.0)


def _mb(path):
    return path.stat().st_size / 1e6


def test_runs_are_stored_compactly(tmp_path):
    """A 2-minute FRF run: counts as integers, chunked and compressed, read back exactly;
    the .rrd a viewing copy of the blueprint's channels."""
    from tmd import rerun_log

    rig = VirtualRig(PARAMS, "tmd", seed=1)
    run, exp, ctl = identify.frf_experiment(PARAMS, rig, seed=1)
    path = recording.save(tmp_path / "long.h5", run, experiment=exp, controller=ctl,
                         backend="virtual:tmd", seed=1, params=PARAMS, rrd=True)
    assert _mb(path) < 8.0, _mb(path)  # 19.7 MB as float64
    rrd = path.with_suffix(".rrd")
    # 42 MB with every sample of every channel; about 6 MB of time series, and since the
    # viewer shows an identification run's FRFs (magnitude, phase and coherence per
    # frequency bin, on their own timeline) 6.86 MB in all
    assert _mb(rrd) < 7.5, _mb(rrd)
    with h5py.File(path) as f:
        for name in ("theta1", "theta2", "u_shunt", "force", "dac1", "dac2"):
            assert f[name].dtype.kind == "i", name
        for name in f:
            assert f[name].chunks is not None and f[name].compression is not None, name
    back = runs.load_run(path)
    for field in ("y", "dac", "excitation", "current"):
        np.testing.assert_array_equal(getattr(back.run, field), getattr(run, field))
    s = rerun_log.read_rrd_scalars(rrd)
    assert not any(k.startswith("/excitation") for k in s)
    # down-sampled by min and max: the extremes (the limits) are kept
    assert np.max(s["/dac/dac1"]) == np.max(run.dac[:, 0])
    assert np.min(s["/angles/theta1"]) == np.min(run.y[:, 0])
    # an ideal run (no quantization) is kept as floats, exactly
    rig = VirtualRig(PARAMS, "tmd", IDEAL, seed=1)
    run, exp, ctl = identify.frf_experiment(PARAMS, rig, seed=1, duration=16.0)
    p = runs.save_run(tmp_path / "ideal.h5", run, experiment=exp, controller=ctl,
                      backend="virtual:tmd", seed=1, params=PARAMS)
    np.testing.assert_array_equal(runs.load_run(p).run.y, run.y)


def test_old_run_files_get_a_clear_error(tmp_path):
    _, path = _saved(tmp_path)
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = 1
    with pytest.raises(runs.RunFileError, match="schema version 1.*record it again"):
        runs.load_run(path)


def _identify(tmp_path, *extra):
    out = tmp_path / "out.json"
    proc = run_tmd("identify", "frf", "--duration", "4",
                   "--resolution", "1", "--runs", str(tmp_path), "--no-rrd", "--json",
                   str(out), *extra)
    assert proc.returncode == 0, proc.stderr
    return Path(json.loads(out.read_text())["run"])


def test_a_recorded_run_is_never_overwritten(tmp_path, shared_machine):
    """The same settings twice, then on the emulated E/BOX: three files, each with its
    backend and time of recording; --overwrite replaces the file of that name."""
    from datetime import datetime

    first = _identify(tmp_path)
    data = first.read_bytes()
    second = _identify(tmp_path)
    ebox = _identify(tmp_path, "--rig", "ebox", "--emulate")
    assert len({first, second, ebox}) == 3 and first.read_bytes() == data
    assert sorted(tmp_path.glob("*.h5")) == sorted([first, second, ebox])
    for p, backend in ((first, "virtual:tmd"), (second, "virtual:tmd"), (ebox, "ebox-emulated")):
        r = runs.load_run(p)
        assert r.backend == backend
        assert datetime.fromisoformat(r.recorded_at).tzinfo is not None
    assert "virtual" in first.name and "ebox" in ebox.name
    again = _identify(tmp_path, "--overwrite")
    assert again == first and first.read_bytes() != data
    assert len(list(tmp_path.glob("*.h5"))) == 3
    run, _ = _saved(tmp_path, "fixed.h5")
    with pytest.raises(runs.RunFileError, match="exists"):
        runs.save_run(tmp_path / "fixed.h5", run, experiment={}, controller={},
                      backend="virtual", seed=1, params=PARAMS)


def test_pipeline_recordings_have_fixed_names_and_bytes(tmp_path, monkeypatch):
    from pipeline import rig_runs
    from pipeline.stage import Context

    monkeypatch.setattr(rig_runs, "RUNS", tmp_path)
    monkeypatch.setattr(rig_runs, "EXPERIMENTS", {
        "frf-tmd": (dict(config="tmd"), identify.frf_experiment, dict(duration=16.0), "-")})
    rig_runs.main(Context("rig_runs"))
    data = (tmp_path / "frf-tmd.h5").read_bytes()
    rig_runs.main(Context("rig_runs"))
    assert (tmp_path / "frf-tmd.h5").read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frf-tmd.h5", "frf-tmd.rrd"]
    r = runs.load_run(tmp_path / "frf-tmd.h5")
    assert r.recorded_at is None and r.backend == "virtual:tmd"
