"""The forensics scenarios of chapter 3: each claimed row computed, and judged."""

import json

import pytest

from pipeline import forensics
from pipeline.ledger import LEDGER, load_ledger, scenario_claims

ENTRIES = {e.id: e for e in load_ledger(LEDGER)}


def test_scenarios_are_data_with_a_hypothesis_and_rows_that_exist():
    scenarios = forensics.load_scenarios()
    assert {s["name"] for s in scenarios} >= {"unnormalized-power", "payload-alone-d1"}
    for s in scenarios:
        assert s["hypothesis"] and s["source"] and s["criterion"] in forensics.CRITERIA
        assert set(s["claims"]) <= set(ENTRIES), s["name"]
    assert scenario_claims()["payload-alone-d1"]


@pytest.fixture(scope="module")
def records(pipeline_built):
    data = json.loads((pipeline_built / "numbers.json").read_text())["entries"]
    return {r["id"]: r for r in data}


# What each scenario was found to explain within 1 % (and what it was not).
EXPLAINED = {
    "unnormalized-power": ["ch3.grid_k_opt_5hz", "ch3.grid_d_opt_5hz", "ch3.grid_k_opt_30hz",
                           "A.k_rod_opt_70hz", "ch3.k_rod_opt_5hz", "ch3.k_rod_opt_30hz",
                           "ch3.k_rod_opt_70hz"],
    "payload-alone-d1": ["ch3.rms_none_5hz", "ch3.rms_none_30hz", "A.rms_none_70hz"],
}
NOT_EXPLAINED = {"unnormalized-power": {"ch3.grid_d_opt_30hz": 0.3, "ch3.active_kp_30hz": 0.01}}


@pytest.mark.parametrize("name", sorted(EXPLAINED))
def test_a_scenario_reproduces_its_rows(records, name):
    for rid in EXPLAINED[name]:
        sc = {s["name"]: s for s in records[rid]["scenarios"]}[name]
        assert sc["rel_error"] <= 0.01, (rid, sc)
        assert sc["explains"] and records[rid]["best_scenario"] == name
        # the status against the thesis as printed is kept
        assert records[rid]["status"] == "deviates"


def test_what_a_scenario_does_not_explain_is_shown(records):
    for name, rows in NOT_EXPLAINED.items():
        for rid, at_least in rows.items():
            sc = {s["name"]: s for s in records[rid]["scenarios"]}[name]
            assert sc["rel_error"] > at_least and not sc["explains"], (rid, sc)


def test_the_grid_was_logspace_and_the_sweep_used_another_J(pipeline_built):
    import numpy as np

    assert np.logspace(-7, -4, 80)[35] == pytest.approx(ENTRIES["ch3.grid_d_opt_5hz"].value,
                                                       rel=2e-4)
    n = json.loads((pipeline_built / "numbers" / "forensics.json").read_text())["numbers"]
    assert n["sweep_J_over_grid_J_max_5hz"] > 1.05  # the sweep beats the grid's best
    # ruled out: the normalized fraction from rest stays far above the printed J_max
    assert n["normalized_J_max_min_30hz"] > 0.85 > ENTRIES["ch3.J_d2_30hz"].value
    assert n["normalized_J_max_min_70hz"] > 0.9 > ENTRIES["ch3.J_krod_70hz"].value


def test_a_bad_scenario_is_refused(tmp_path, monkeypatch):
    (tmp_path / "x.toml").write_text('name = "x"\n')
    monkeypatch.setattr(forensics, "SCENARIOS", tmp_path)
    with pytest.raises(ValueError, match="needs 'hypothesis'"):
        forensics.load_scenarios()
