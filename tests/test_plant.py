"""A virtual rig whose plant is not the parameter files (tmd.plant): drawn plants, the
options every rig command takes, and what the run and the JSON record of them."""

import json
import math

import h5py
import pytest

from conftest import PARAMS, run_tmd
from tmd import plant as plants
from tmd.errors import TmdError
from tmd.params import load_params

P = load_params(PARAMS)


def test_a_drawn_plant_is_the_files_times_its_factors():
    plant, f = plants.draw_plant(P, 0.1, seed=7)
    again, g = plants.draw_plant(P, 0.1, seed=7)
    assert f == g and plant.tmd.I2 == again.tmd.I2  # the same seed, the same plant
    other, h = plants.draw_plant(P, 0.1, seed=8)
    assert h != f
    assert set(f) == set(plants.SPREAD_QUANTITIES)
    for name, factor in f.items():
        if name == "d2":
            assert 10**-0.5 <= factor <= 10**0.5
        else:
            assert 0.9 <= factor <= 1.1
        for group, key in plants.SPREAD_QUANTITIES[name]:
            assert math.isclose(getattr(plant, group)[key].value,
                                getattr(P, group)[key].value * factor, rel_tol=1e-12)
    # one rod, one payload: the same factor wherever a file holds it
    assert plant.tmd.k_rod == plant.pato.k_rod and plant.tmd.I1 == plant.payload.I1
    assert plant.ebox.sample_rate == P.ebox.sample_rate  # the box's clock is not the plant's
    assert plant.payload.K1 == P.payload.K1  # the controller is not the plant


def test_draws_cover_the_spread():
    """Over 200 seeds the factors fill [1 - S, 1 + S] and d2's decade: a draw stuck near
    1 would make every 'random' plant the files."""
    fs = [plants.draw_plant(P, 0.2, seed=s)[1] for s in range(200)]
    i2 = [f["I2"] for f in fs]
    d2 = [math.log10(f["d2"]) for f in fs]
    assert min(i2) < 0.82 and max(i2) > 1.18
    assert min(d2) < -0.45 and max(d2) > 0.45


@pytest.mark.parametrize("spread,seed,message", [
    (0.0, 0, "--plant-spread"), (0.6, 0, "--plant-spread"), (float("nan"), 0, "--plant-spread"),
    (0.1, -1, "--plant-seed"), (0.1, 1.5, "--plant-seed"),
])
def test_a_bad_spread_or_seed_is_refused(spread, seed, message):
    with pytest.raises(TmdError, match=message):
        plants.draw_plant(P, spread, seed)


def test_resolve_plant(params_dir, tmp_path):
    assert plants.resolve_plant(P) == (P, None)
    with pytest.raises(TmdError, match="--plant-seed draws a plant: it needs --plant-spread"):
        plants.resolve_plant(P, seed=3)
    # --plant DIR: its own files, recorded with what differs
    text = (params_dir / "tmd.toml").read_text().replace("value = 2.51e-6", "value = 2.71e-6")
    (params_dir / "tmd.toml").write_text(text)
    plant, info = plants.resolve_plant(P, params_dir)
    assert plant.tmd.I2 == 2.71e-6 and info["differs_from_params"] == {"tmd": {"I2": 2.71e-6}}
    assert info["plant_params"] == str(params_dir)
    # a spread about DIR's files
    drawn, info = plants.resolve_plant(P, params_dir, 0.05, 2)
    assert math.isclose(drawn.tmd.I2, 2.71e-6 * info["factors"]["I2"], rel_tol=1e-12)
    bad = tmp_path / "bad"
    bad.mkdir()
    with pytest.raises(TmdError, match="--plant: parameter directory|--plant: .*"):
        plants.resolve_plant(P, bad)
    text = (params_dir / "ebox.toml").read_text().replace("value = 2048.0", "value = 4096.0")
    (params_dir / "ebox.toml").write_text(text)
    with pytest.raises(TmdError, match="sample_rate 4096 Hz is not the E-box's 2048 Hz"):
        plants.resolve_plant(P, params_dir)


def test_the_stiffness_test_measures_the_plant_not_the_files(tmp_path):
    """The static test's line fit is the plant's k_rod, 1 % off the files' here; the run
    file and the JSON hold the plant."""
    out = tmp_path / "s.json"
    proc = run_tmd("identify", "stiffness", "--runs", tmp_path, "--json", out,
                   "--plant-spread", "0.2", "--plant-seed", "4")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(out.read_text())
    k_plant = s["plant"]["differs_from_params"]["tmd"]["k_rod"]
    assert abs(k_plant / P.tmd.k_rod - 1) > 0.03  # this seed's rod is not the files'
    assert s["k_rod"] == pytest.approx(k_plant, rel=0.005)
    assert s["plant"]["seed"] == 4 and s["plant"]["spread"] == 0.2
    with h5py.File(s["run"]) as f:
        experiment = json.loads(f.attrs["experiment"])
    assert experiment["plant"] == s["plant"]


@pytest.mark.parametrize("args,message", [
    (["--plant-spread", "0.1"], "on --rig model the model is the plant"),
    (["--rig", "ebox", "--ifname", "lo", "--plant-seed", "1"], "a real E/BOX drives its own"),
    (["--rig", "virtual", "--plant-seed", "1"], "--plant-seed draws a plant"),
    (["--rig", "virtual", "--plant-spread", "0.7"], "--plant-spread"),
])
def test_plant_options_that_do_not_apply_are_one_line(tmp_path, args, message):
    out = tmp_path / "t.json"
    proc = run_tmd("tune", "--freq", "30", *args, "--runs", tmp_path, "--json", out)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tmd: error: ") and message in lines[0]
    assert not out.exists()


def test_the_software_box_takes_a_plant_and_refuses_a_seed_alone():
    proc = run_tmd("ebox", "simulate", "--ifname", "lo", "--plant-seed", "1", "--seconds", "0.1")
    assert proc.returncode == 2 and "--plant-seed draws a plant" in proc.stderr
    proc = run_tmd("ebox", "simulate", "--help")
    assert "--plant-spread" in proc.stdout and "--plant" in proc.stdout
