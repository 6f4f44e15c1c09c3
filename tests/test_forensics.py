"""The forensics scenarios of chapter 3 and appendices A, B: each row computed, and judged."""

import json

import numpy as np
import pytest

from pipeline import forensics
from pipeline.ledger import LEDGER, load_ledger, scenario_claims

ENTRIES = {e.id: e for e in load_ledger(LEDGER)}


def test_scenarios_are_data_with_a_hypothesis_and_rows_that_exist():
    scenarios = forensics.load_scenarios()
    assert {s["name"] for s in scenarios} >= {"unnormalized-power", "payload-alone-d1",
                                               "inferred-I2"}
    for s in scenarios:
        assert s["hypothesis"] and s["source"] and s["criterion"] in forensics.CRITERIA
        assert set(s["claims"]) <= set(ENTRIES), s["name"]
    assert scenario_claims()["payload-alone-d1"]


@pytest.fixture(scope="module")
def records(pipeline_built):
    data = json.loads((pipeline_built / "numbers.json").read_text())["entries"]
    return {r["id"]: r for r in data}


@pytest.fixture(scope="module")
def evidence(pipeline_built):
    return json.loads((pipeline_built / "numbers" / "forensics.json").read_text())["numbers"]


# What each scenario was found to explain within 1 % or the row's tolerance
EXPLAINED = {
    "unnormalized-power": ["ch3.grid_k_opt_5hz", "ch3.grid_d_opt_5hz", "ch3.grid_k_opt_30hz",
                           "A.k_rod_opt_70hz", "ch3.k_rod_opt_5hz", "ch3.k_rod_opt_30hz",
                           "ch3.k_rod_opt_70hz", "ch3.d2_opt_70hz", "ch3.grid_J_corner_5hz"],
    "payload-alone-d1": ["ch3.rms_none_5hz", "ch3.rms_none_30hz", "A.rms_none_70hz"],
    "inferred-I2": ["ch3.tmd_eigenfrequency", "ch3.active_fa_30hz", "B.active_fa_70hz"],
}
# ... and what it contradicts, by at least this relative error
CONTRADICTED = {
    "unnormalized-power": {"ch3.grid_d_opt_30hz": 0.3, "ch3.active_kp_30hz": 0.01,
                           "A.d2_opt_70hz": 0.01, "ch3.J_d2_30hz": 0.3,
                           "ch3.grid_J_max_5hz": 0.5, "ch3.grid_J_factor_5hz": 0.5},
    "payload-alone-d1": {"ch3.rms_min_5hz": 0.3, "A.rms_min_70hz": 0.3,
                         "ch3.active_rms_min_30hz": 0.5},
}


@pytest.mark.parametrize("name", sorted(EXPLAINED))
def test_a_scenario_reproduces_its_rows(records, name):
    for rid in EXPLAINED[name]:
        sc = {s["name"]: s for s in records[rid]["scenarios"]}[name]
        assert sc["rel_error"] <= max(ENTRIES[rid].rtol, 0.01), (rid, sc)
        assert sc["explains"] and records[rid]["best_scenario"] == name
        assert records[rid]["verdict"].startswith(f"explained by scenario {name}")
        # the status against the thesis as printed is kept
        assert records[rid]["status"] == "deviates"


def test_what_a_scenario_contradicts_is_shown(records):
    for name, rows in CONTRADICTED.items():
        for rid, at_least in rows.items():
            sc = {s["name"]: s for s in records[rid]["scenarios"]}[name]
            assert sc["rel_error"] > at_least and not sc["explains"], (rid, sc)
            if records[rid]["best_scenario"] is None:
                assert records[rid]["verdict"].startswith("contradicts every scenario tried")
                assert name in records[rid]["verdict"]


def test_no_chapter_3_row_is_left_at_the_protocol(records):
    """Every deviating row of chapter 3, A and B from a simulation is explained by a named
    scenario or evaluated under at least one, and none keeps the bare protocol reason."""
    for r in records.values():
        if r["section"].split(".")[0] not in ("3", "A", "B") or r["status"] != "deviates":
            continue
        assert "Depends on the simulation protocol" not in r["note"], r["id"]
        if r["source"].split(".")[0] in ("energy_passive", "energy_active", "conversions"):
            assert r["scenarios"] and r["verdict"], r["id"]


def test_the_grid_was_logspace_and_the_sweep_used_another_J(evidence):
    assert np.logspace(-7, -4, 80)[35] == pytest.approx(ENTRIES["ch3.grid_d_opt_5hz"].value,
                                                       rel=2e-4)
    assert evidence["sweep_J_over_grid_J_max_5hz"] > 1.05  # the sweep beats the grid's best


def test_the_ruled_out_hypotheses_fail_by_the_numbers(evidence):
    # the normalized fraction from rest stays far above the printed J_max
    assert evidence["normalized_J_max_min_30hz"] > 0.85 > ENTRIES["ch3.J_d2_30hz"].value
    assert evidence["normalized_J_max_min_70hz"] > 0.9 > ENTRIES["ch3.J_krod_70hz"].value
    # a loose solver moves J by under 1 %: far from the 18 % or more it would take
    for f in ("5hz", "30hz", "70hz"):
        assert abs(evidence[f"ode45_J_ratio_{f}"] - 1) < 0.01
    # the mean of T theta1 is positive below the payload's resonance and negative above:
    # as a denominator it gives no fraction
    assert evidence["T_theta1_sign_5hz"] == 1.0
    assert evidence["T_theta1_sign_30hz"] == evidence["T_theta1_sign_70hz"] == -1.0
    assert evidence["T_theta1_negative_share_30hz"] > 0.5


def test_the_fitted_payload_damping_and_its_interval(evidence):
    key = "unnormalized-power.fit.tmd.d1"
    lo, x, hi = evidence[key + ".lo"], evidence[key], evidence[key + ".hi"]
    assert lo < x < hi
    assert 0.005 < x < 0.03  # near the 0.01 the hypothesis names, far from the stated 1.8e-4
    assert evidence["unnormalized-power.fit.rms_residual"] < 0.15


def test_fit_parameter_recovers_an_exact_power_law():
    def values_at(x):
        return {"a": x ** 2, "b": 3 * x, "c": np.sqrt(x)}

    x0 = 0.0317
    res = forensics.fit_parameter(values_at, values_at(x0), np.logspace(-3, -1, 21))
    assert res["x"] == pytest.approx(x0, rel=1e-6)
    assert res["ssr_min"] == pytest.approx(0.0, abs=1e-9)


def test_the_fit_recovers_a_known_damping_from_synthetic_optima():
    """Optima made by the scenario's own model at d1 = 0.02 are fitted back to 0.02."""
    s = {x["name"]: x for x in forensics.load_scenarios()}["unnormalized-power"]
    rows = s["fit"]["rows"]
    import tmd

    base = tmd.load_params()

    def values_at(x):
        v = forensics.scenario_values({**s, "params": {**s["params"], "tmd.d1": float(x)}},
                                      base, fine=True)
        return {r: v[s["claims"][r]] for r in rows}

    res = forensics.fit_parameter(values_at, values_at(0.02), np.logspace(-2.2, -1.2, 9))
    assert res["x"] == pytest.approx(0.02, rel=0.05)
    assert res["x_lo"] <= 0.02 * 1.05 and res["x_hi"] >= 0.02 / 1.05


def test_a_bad_scenario_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(forensics, "SCENARIOS", tmp_path)
    (tmp_path / "x.toml").write_text('name = "x"\n')
    with pytest.raises(ValueError, match="needs 'hypothesis'"):
        forensics.load_scenarios()
    (tmp_path / "x.toml").write_text(
        'name = "x"\nhypothesis = "h"\nsource = "s"\ncriterion = "nope"\nprotocol = "steady"\n'
        '[claims]\n"ch3.rms_none_5hz" = "rms_none_5hz"\n')
    with pytest.raises(ValueError, match="unknown criterion 'nope'"):
        forensics.load_scenarios()
