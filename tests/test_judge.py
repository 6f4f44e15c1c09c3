"""The judge of a tuning on its true plant (tmd.tuning.judge): its optimum is one that
no safe set beats, and a tuning on a plant 8 % off is judged by it."""

import json
import math
import re

import numpy as np
import pytest

from conftest import PARAMS, run_tmd
from tmd import study, tuning
from tmd.params import load_params
from tmd.plant import draw_plant
from tmd.tuning.judge import plant_optimum
from tmd.tuning_rig import SampledModelExperiment

P = load_params(PARAMS)


@pytest.mark.parametrize("freq,seed", [(30.0, 1), (45.0, 2), (70.0, 3)])
def test_no_safe_set_beats_the_plants_optimum(freq, seed):
    """2000 random sets over the model's axes, each safe on the plant, at or above the
    floor and with the disturbance doing positive work: none beats the zoomed grid's
    optimum by more than 1e-4 of it."""
    plant, _ = draw_plant(P, 0.1, seed)
    V = 0.5 * plant.drive_limit_V
    twin = SampledModelExperiment(plant, freq, "mean-corrected", disturbance_V=V, dynamics=True)
    safety = tuning.Safety(plant, freq, V, uncertainty=tuning.Uncertainty.none(), dynamics=True)
    opt = plant_optimum(twin, safety)
    best = tuning.Point(opt["Kp2"], opt["D2"])
    assert not safety.check(best) and best.D2 >= tuning.d2_floor(plant, freq)
    assert twin.values([best])[0] == pytest.approx(opt[twin.key], rel=1e-12)
    kp_ax, d_ax = study.default_active_axes(plant, freq, 2)
    rng = np.random.default_rng(seed)
    kp = rng.uniform(kp_ax[0], kp_ax[-1], 2000)
    dd = 10 ** rng.uniform(np.log10(tuning.d2_floor(plant, freq)), np.log10(d_ax[-1]), 2000)
    ok = np.asarray(safety.safe(kp, dd), dtype=bool)
    pts = [tuning.Point(a, b) for a, b in zip(kp[ok], dd[ok])]
    crit = twin.criteria(pts)
    J = np.array([c[twin.key] for c in crit])
    p_in = np.array([c["p_in_corrected"] for c in crit])
    assert ok.sum() > 200
    assert np.max(J[p_in > 0]) <= opt[twin.key] * (1 + 1e-4)


def test_a_tuning_on_a_plant_8_percent_off_is_judged_on_the_plant(tmp_path, params_dir):
    """The review's plant (I2 +8 %, k_rod -7 %, I1 +20 %) at 33 Hz: the JSON holds the
    plant's optimum, the share of it the tuning reached and the commanded sets the
    plant's own decay rule refuses; the share is the plant twin's value at the result
    over the optimum's."""
    for name, key, factor in (("tmd", "I2", 1.08), ("tmd", "k_rod", 0.93),
                              ("pato", "k_rod", 0.93), ("tmd", "I1", 1.2),
                              ("payload", "I1", 1.2)):
        path = params_dir / f"{name}.toml"
        text = path.read_text()
        m = re.search(rf"\[{key}\]\nvalue = ([^\n]+)", text)
        text = text[:m.start(1)] + repr(float(m.group(1)) * factor) + text[m.end(1):]
        path.write_text(text)
    out = tmp_path / "t.json"
    proc = run_tmd("tune", "--rig", "virtual", "--freq", "33", "--plant", params_dir,
                   "--runs", tmp_path, "--json", out)
    s = json.loads(out.read_text())
    judged = s["on_plant"]
    assert "on the true plant" in proc.stdout
    plant = load_params(params_dir)
    assert s["plant"]["differs_from_params"]["tmd"]["I2"] == pytest.approx(2.51e-6 * 1.08)
    twin = SampledModelExperiment(plant, 33.0, "mean-corrected", disturbance_V=s["disturbance_V"],
                                  dynamics=True)
    at = twin.values([tuning.Point(s["Kp2"], s["D2"])])[0]
    assert judged["at_result"] == pytest.approx(at, rel=1e-9)
    assert judged["share_of_optimum"] == pytest.approx(at / judged["optimum"][twin.key])
    assert 0.9 < judged["share_of_optimum"] <= 1.0 + 1e-9
    # the plant's optimum is softer than the files' (I2 up, the rod down)
    files = SampledModelExperiment(P, 33.0, "mean-corrected", disturbance_V=s["disturbance_V"],
                                   dynamics=True)
    own = plant_optimum(files, tuning.Safety(P, 33.0, s["disturbance_V"], dynamics=True,
                                             uncertainty=tuning.Uncertainty.none()))
    assert not math.isclose(own["Kp2"], judged["optimum"]["Kp2"], rel_tol=0.05)
    assert judged["commanded"] == s["n_experiments"]
