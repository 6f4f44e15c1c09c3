"""The forensics scenarios of chapter 3 and appendices A, B: each row computed, and judged."""

import json

import numpy as np
import pytest

from pipeline import forensics, scenarios
from pipeline.ledger import LEDGER, load_ledger

ENTRIES = {e.id: e for e in load_ledger(LEDGER)}


def test_scenarios_are_data_with_a_hypothesis_and_rows_that_exist():
    found = forensics.load_scenarios()
    assert {s["name"] for s in found} >= {"unnormalized-power", "payload-alone-d1",
                                           "inferred-I2"}
    for s in found:
        assert s["hypothesis"] and s["source"] and s["criterion"] in forensics.CRITERIA
        assert set(s["claims"]) <= set(ENTRIES), s["name"]
    assert scenarios.claims()["payload-alone-d1"]


@pytest.fixture(scope="module")
def records(pipeline_built):
    data = json.loads((pipeline_built / "numbers.json").read_text())["entries"]
    return {r["id"]: r for r in data}


@pytest.fixture(scope="module")
def evidence(pipeline_built):
    return json.loads((pipeline_built / "numbers" / "forensics.json").read_text())["numbers"]


def _scenario(records, rid, name):
    return {s["name"]: s for s in records[rid]["scenarios"]}[name]


def _err(records, rid, name):
    sc = _scenario(records, rid, name)
    return sc["value"] / records[rid]["published"] - 1


def test_unnormalized_power_gives_the_optima_the_hypothesis_names(records):
    """Hypothesis a of the forensics issue, at the fitted payload damping."""
    name = "unnormalized-power"
    for rid in ("ch3.k_rod_opt_5hz", "ch3.k_rod_opt_30hz", "ch3.k_rod_opt_70hz",
                "ch3.grid_k_opt_5hz", "ch3.grid_d_opt_5hz"):
        assert abs(_err(records, rid, name)) <= 0.011, rid  # "within 1 %"
    for rid in ("A.k_rod_opt_70hz", "A.d2_opt_70hz"):
        assert abs(_err(records, rid, name)) <= 0.024, rid  # "within 2.4 %"
    # the 30 Hz damping stays high, as the hypothesis says
    assert 0.3 < _err(records, "ch3.grid_d_opt_30hz", name) < 0.7
    # the active 30 Hz Kp: the hypothesis said within 1 %; measured here within 2.5 %
    assert abs(_err(records, "ch3.active_kp_30hz", name)) <= 0.025
    # ... and what it does not claim, it contradicts: the printed fractions
    for rid in ("ch3.J_krod_5hz", "ch3.J_d2_30hz", "ch3.grid_J_max_5hz"):
        assert _err(records, rid, name) < -0.3 and not _scenario(records, rid, name)["explains"]


def test_a_row_a_scenario_explains_carries_it_as_best_and_keeps_its_status(records):
    explained = [r for r in records.values() if r["best_scenario"]]
    assert {r["best_scenario"] for r in explained} == {"unnormalized-power", "payload-alone-d1",
                                                       "inferred-I2"}
    for r in explained:
        sc = _scenario(records, r["id"], r["best_scenario"])
        assert sc["explains"] and sc["rel_error"] <= max(ENTRIES[r["id"]].rtol, 0.01)
        assert r["verdict"].startswith(f"explained by scenario {r['best_scenario']}")
        assert r["status"] == "deviates"  # against the thesis as printed
    for r in records.values():
        if r["scenarios"] and not r["best_scenario"] and r["status"] == "deviates":
            assert r["verdict"].startswith("contradicts every scenario tried")
            assert all(sc["name"] in r["verdict"] for sc in r["scenarios"])


def test_the_payload_alone_gives_the_values_without_a_tmd_and_no_least_rms(records):
    name = "payload-alone-d1"
    for rid in ("ch3.rms_none_5hz", "ch3.rms_none_30hz", "A.rms_none_70hz"):
        assert abs(_err(records, rid, name)) <= 0.01, rid
    # in the steady state the tuned undamped absorber holds the payload still
    for rid in ("ch3.rms_min_5hz", "ch3.rms_min_30hz", "A.rms_min_70hz",
                "ch3.active_rms_min_30hz", "B.active_rms_min_70hz"):
        assert _scenario(records, rid, name)["value"] < 1e-9, rid
        assert not _scenario(records, rid, name)["explains"]


def test_one_I2_gives_the_three_antiresonances(records):
    for rid in ("ch3.tmd_eigenfrequency", "ch3.active_fa_30hz", "B.active_fa_70hz"):
        assert abs(_err(records, rid, "inferred-I2")) <= 0.001, rid


def test_no_chapter_3_row_is_left_at_the_protocol(records):
    """Every deviating row of chapter 3, A and B from a simulation is explained by a named
    scenario or evaluated under at least one, and none keeps the bare protocol reason."""
    for r in records.values():
        if (r["section"].split(".")[0] not in ("3", "A", "B")
                or r["status"] not in ("deviates", "not-reproducible")):
            continue
        assert "depends on the simulation protocol" not in r["note"].lower(), r["id"]
        if not r["section"].startswith("3.5"):  # 3.5: the torque sensor, not a simulation
            assert r["scenarios"] and r["verdict"], r["id"]


def test_the_grid_was_logspace_and_the_sweep_used_another_J(evidence, records):
    # the scenario's grid is the thesis's range as printed, and its point 35 is the optimum
    s = {x["name"]: x for x in forensics.load_scenarios()}["unnormalized-power"]
    lo, hi, n = s["grid"]["d2"]
    assert np.logspace(lo, hi, int(n))[35] == pytest.approx(
        ENTRIES["ch3.grid_d_opt_5hz"].value, rel=2e-4)
    assert abs(_err(records, "ch3.grid_d_opt_5hz", "unnormalized-power")) < 2e-4
    assert evidence["sweep_J_over_grid_J_max_5hz"] > 1.05  # the sweep beats the grid's best


def test_the_ruled_out_hypotheses_are_scenarios_that_contradict_the_fractions(records):
    for rid in ("ch3.J_krod_30hz", "ch3.J_d2_30hz", "ch3.J_krod_70hz"):
        tried = {sc["name"]: sc for sc in records[rid]["scenarios"]}
        assert {"normalized-from-rest", "loose-solver", "theta1-normalization",
                "unnormalized-power"} <= set(tried), rid
        assert not any(sc["explains"] for sc in tried.values()), rid
        assert records[rid]["verdict"].startswith("contradicts every scenario tried")
        # the normalized fraction from rest and the loose solver both lie above the print
        assert tried["normalized-from-rest"]["value"] > records[rid]["published"] * 1.1
        assert tried["loose-solver"]["value"] > records[rid]["published"] * 1.1
        assert tried["theta1-normalization"]["value"] < 0  # no fraction at all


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
    assert lo < x < hi < 1.2 * lo
    assert 0.005 < x < 0.02  # near the 0.01 the hypothesis names, far from the stated 1.8e-4
    assert evidence["unnormalized-power.fit.worst_row_error"] < 0.03
    # with nothing fitted, the 70 Hz optimum as maximum power transfer gives the payload's
    # reactance within 3 % and a damping that agrees with the fit within 10 %
    assert evidence["conjugate_reactance_ratio_70hz"] == pytest.approx(1.0, abs=0.03)
    assert evidence["conjugate_implied_d1_70hz"] == pytest.approx(x, rel=0.1)


def test_fit_parameter_recovers_an_exact_power_law():
    def values_at(x):
        return {"a": x ** 2, "b": 3 * x, "c": np.sqrt(x)}

    x0 = 0.0317
    res = forensics.fit_parameter(values_at, values_at(x0), np.logspace(-3, -1, 9))
    assert res["x"] == pytest.approx(x0, rel=1e-6)
    assert res["ssr_min"] == pytest.approx(0.0, abs=1e-9)
    # noisy targets: the interval widens and still holds the truth
    t = {k: v * (1.05 if k == "a" else 0.97) for k, v in values_at(x0).items()}
    res = forensics.fit_parameter(values_at, t, np.logspace(-3, -1, 9))
    assert res["x_lo"] < x0 < res["x_hi"] and res["log10_sigma"] > 0


def test_the_fit_recovers_a_known_damping_from_synthetic_optima():
    """Optima made by the scenario's own model at d1 = 0.02 are fitted back to 0.02."""
    s = {x["name"]: x for x in forensics.load_scenarios()}["unnormalized-power"]
    rows = s["fit"]["rows"]
    import tmd

    base = tmd.load_params()

    def values_at(x):
        v = forensics.scenario_values({**s, "params": {**s["params"], "tmd.d1": float(x)}},
                                      base, for_fit=True)
        return {r: v[s["claims"][r]] for r in rows}

    res = forensics.fit_parameter(values_at, values_at(0.02), np.logspace(-2.5, -1, 4))
    assert res["x"] == pytest.approx(0.02, rel=0.05)
    assert res["x_lo"] <= 0.02 * 1.05 and res["x_hi"] >= 0.02 / 1.05


def test_a_bad_scenario_is_refused(tmp_path):
    (tmp_path / "x.toml").write_text('name = "x"\n')
    with pytest.raises(scenarios.ScenarioError, match="needs 'hypothesis'"):
        forensics.load_scenarios(tmp_path)
    good = ('name = "x"\nhypothesis = "h"\nsource = "s"\nprotocol = "steady"\n'
            '[claims]\n"ch3.rms_none_5hz" = "rms_none_5hz"\n')
    (tmp_path / "x.toml").write_text('criterion = "nope"\n' + good)
    with pytest.raises(scenarios.ScenarioError, match="unknown criterion 'nope'"):
        forensics.load_scenarios(tmp_path)
    (tmp_path / "x.toml").write_text('criterion = "mean_power_d2"\n' + good)
    with pytest.raises(scenarios.ScenarioError, match=r"needs a \[grid\]"):
        forensics.load_scenarios(tmp_path)
    (tmp_path / "x.toml").write_text('criterion = "rms_payload_alone"\n' + good
                                     + '[fit]\nparam = "tmd.d1"\nlog10_range = [-3, -1, 5]\n'
                                     'rows = ["ch3.rms_min_5hz"]\n')
    with pytest.raises(scenarios.ScenarioError, match="rows the scenario claims"):
        forensics.load_scenarios(tmp_path)
    (tmp_path / "x.toml").write_text("name = [")
    with pytest.raises(scenarios.ScenarioError, match="not valid TOML"):
        forensics.load_scenarios(tmp_path)
