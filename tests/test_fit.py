"""tmd identify fit: the model fitted to runs of a virtual rig whose plant is hidden
(drawn about the files), against that plant."""

import json

import pytest

from conftest import PARAMS, run_tmd
from tmd.fit import FIT_QUANTITIES
from tmd.params import load_params
from tmd.plant import draw_plant

P = load_params(PARAMS)


@pytest.fixture(scope="module")
def hidden_runs(tmp_path_factory):
    """An FRF run (60 s) and a stiffness run of a plant drawn within +-10 % (seed 3)."""
    d = tmp_path_factory.mktemp("fit")
    plant = ("--plant-spread", "0.1", "--plant-seed", "3")
    for cmd in (("frf", "--duration", "60"), ("stiffness",)):
        proc = run_tmd("identify", *cmd, *plant, "--runs", d, "--no-rrd", "--json",
                       d / f"{cmd[0]}.json")
        assert proc.returncode == 0, proc.stderr
    return d, draw_plant(P, 0.1, 3)[0]


def test_the_fit_recovers_the_hidden_plant(hidden_runs, tmp_path):
    """Against the hidden plant: I1, I2 and d2 within 3 sigma; every value within 1 %
    (the files were 4-14 % off); sigma under 2 % for I1, I2 and k_rod. The folder
    written is a parameter folder whose notes name the fit."""
    d, plant = hidden_runs
    out, js = tmp_path / "fitted", tmp_path / "fit.json"
    proc = run_tmd("identify", "fit", *sorted(d.glob("*.h5")), "--out", out, "--json", js)
    assert proc.returncode == 0, proc.stderr
    fit = json.loads(js.read_text())
    assert set(fit["values"]) == set(FIT_QUANTITIES)  # a stiffness run: Ke fitted too
    for name, (group, key) in FIT_QUANTITIES.items():
        true = getattr(plant, group)[key].value
        v, s = fit["values"][name], fit["sigma"][name]
        assert v == pytest.approx(true, rel=0.01), name
        assert abs(fit["files"][name] / true - 1) > 0.002 or name == "encoder_resonance"
        if name in ("I1", "I2", "d2"):
            assert abs(v - true) <= 3 * s, (name, v, true, s)
        if name in ("I1", "I2", "k_rod"):
            assert s / v < 0.02
    fitted = load_params(out)
    assert fitted.tmd.I2 == fit["values"]["I2"] and fitted.payload.I1 == fit["values"]["I1"]
    assert fitted.pato.k_rod == fit["values"]["k_rod"]
    assert "Fitted:" in fitted.tmd["I2"].note and "frf-tmd" in fitted.tmd["I2"].note
    assert "+-" in proc.stdout and "files" in proc.stdout


def test_without_a_stiffness_run_ke_is_the_files(hidden_runs, tmp_path):
    d, _ = hidden_runs
    proc = run_tmd("identify", "fit", *d.glob("frf-*.h5"), "--out", tmp_path / "o",
                   "--json", tmp_path / "f.json")
    assert proc.returncode == 0, proc.stderr
    assert "Ke" not in json.loads((tmp_path / "f.json").read_text())["values"]
    assert "no stiffness run" in proc.stdout


def test_what_the_runs_do_not_identify_is_refused_by_name(tmp_path):
    """Noise to 20 Hz excites neither the encoder's 900 Hz nor the actuator's 250 Hz."""
    proc = run_tmd("identify", "frf", "--duration", "30", "--bandwidth", "20", "--rms", "0.3",
                   "--runs", tmp_path, "--no-rrd", "--json", tmp_path / "f.json")
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "o"
    proc = run_tmd("identify", "fit", *tmp_path.glob("*.h5"), "--out", out)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "do not identify" in lines[0] and "encoder_resonance" in lines[0]
    assert not out.exists()


def test_runs_that_cannot_be_fitted_are_refused(hidden_runs, tmp_path):
    d, _ = hidden_runs
    proc = run_tmd("identify", "fit", *d.glob("static-*.h5"), "--out", tmp_path / "o")
    assert proc.returncode == 2 and "no FRF run" in proc.stderr
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    proc = run_tmd("identify", "fit", *d.glob("frf-*.h5"), "--out", tmp_path / "full")
    assert proc.returncode == 2 and "not an empty folder" in proc.stderr
    proc = run_tmd("identify", "frf", "--duration", "16", "--Kp2", "2", "--runs", tmp_path,
                   "--no-rrd", "--json", tmp_path / "k.json")
    assert proc.returncode == 0, proc.stderr
    proc = run_tmd("identify", "fit", *tmp_path.glob("frf-tmd-kp2*.h5"), "--out",
                   tmp_path / "o2")
    assert proc.returncode == 2 and "the TMD's controller ran" in proc.stderr
