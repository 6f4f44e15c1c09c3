"""The hypothesis mapped over frequency: where maximal dissipation gives the least motion."""

import json

import numpy as np
import pytest

import tmd
from pipeline import hypothesis_map as hm
from tmd import models, study
from tmd.simulate import Protocol


def test_bands_are_the_runs_of_consecutive_frequencies():
    f = hm.FREQS
    holds = np.zeros(f.size, bool)
    holds[2:5] = holds[-3:] = True
    assert hm.bands(holds) == [[f[2], f[4]], [f[-3], f[-1]]]
    assert hm.bands(np.zeros(f.size, bool)) == []
    assert hm.bands(np.ones(f.size, bool)) == [[f[0], f[-1]]]


def test_the_active_criteria_part_at_45_hz():
    """At 45 Hz from rest for 5 s on the rig as stated, the booked controller power peaks
    at a stiffer k_eff than the power the motor really extracts, and the payload moves
    least in between, near I2 w^2 (0.227, 0.193 and 0.204 N m/rad, found independently)."""
    p = tmd.load_params()
    w = 2 * np.pi * 45.0
    k = np.linspace(0.15, 0.26, 111)
    st = study.active_study(p, 45.0, Protocol.parse("rest-5s"),
                            models.kp_for_stiffness(k, p.tmd.k_rod, p.gain),
                            np.logspace(-6, -1, 61))
    assert st.optimum("mean")["k_eff"] == pytest.approx(0.227, abs=0.002)
    assert st.optimum("extracted")["k_eff"] == pytest.approx(0.193, abs=0.002)
    assert st.min_rms()["k_eff"] == pytest.approx(0.204, abs=0.002)
    assert p.tmd.I2 * w * w == pytest.approx(0.2007, rel=1e-3)


@pytest.fixture(scope="module")
def numbers(pipeline_built):
    return json.loads((pipeline_built / "numbers" / "hypothesis_map.json").read_text())["numbers"]


def test_the_stage_maps_2_to_150_hz_and_agrees_at_45_hz(numbers, pipeline_built):
    assert numbers["freq_lo_hz"] == 2.0 and numbers["freq_hi_hz"] == 150.0
    k0 = tmd.load_params().tmd.I2 * (2 * np.pi * 45.0) ** 2
    # under the chosen protocol (a longer run) the same parting as above
    assert numbers["active.J_ctrl_mean.k_rel_45hz"] * k0 == pytest.approx(0.227, abs=0.004)
    assert numbers["active.J_extracted.k_rel_45hz"] * k0 == pytest.approx(0.193, abs=0.004)
    assert numbers["active.least.k_rel_45hz"] * k0 == pytest.approx(0.204, abs=0.004)
    # the stage's own example, from rest for 5 s: with the rod's damping they part,
    # without it they meet at I2 w^2
    assert numbers["example_45hz.rod.booked_k_eff"] == pytest.approx(0.227, abs=0.002)
    assert numbers["example_45hz.rod.extracted_k_eff"] == pytest.approx(0.193, abs=0.002)
    assert numbers["example_45hz.rod.least_k_eff"] == pytest.approx(0.204, abs=0.002)
    for c in ("booked", "extracted", "least"):
        assert numbers[f"example_45hz.no_d2.{c}_k_eff"] == pytest.approx(k0, rel=0.01)
    # each map is drawn: its PNG decodes, and more than 5 % of its pixels are not white
    import matplotlib.image as mpimg

    for kind in ("passive", "active"):
        img = mpimg.imread(pipeline_built / "figures" / f"fig-hypothesis-{kind}.png")[..., :3]
        assert img.shape[0] > 300 and img.shape[1] > 300
        assert np.mean(np.any(img < 0.9, axis=-1)) > 0.05, kind


def test_where_the_hypothesis_holds(numbers):
    # passive: the normalized fraction's peak moves the payload within 5 % of its least
    # only above the thesis's 30 Hz; the plain power in d2 never does
    assert numbers["passive.J.ratio_30hz"] > 1.05 >= numbers["passive.J.ratio_70hz"]
    assert numbers["passive.J.bands_hz"] and min(b[0] for b in numbers["passive.J.bands_hz"]) > 30
    assert numbers["passive.power.holds_share"] == 0.0
    # active: the thesis's booking never does; the extracted power does at low frequency
    assert numbers["active.J_ctrl_mean.holds_share"] == 0.0
    assert numbers["active.J_extracted.holds_share"] > 0.0
    assert max(b[1] for b in numbers["active.J_extracted.bands_hz"]) < 10.0
