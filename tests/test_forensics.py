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


def _scen(name):
    return {x["name"]: x for x in forensics.load_scenarios()}[name]


def test_every_row_has_a_role_and_only_predictions_explain(records):
    """Each scenario entry is fitted (its scenario saw the row, or the same computed value)
    or predicted; an explanation is a prediction of a scenario with enough rows held out,
    within the row's engineering tolerance (max(rtol, 1 %, the scenario's grid step up to
    2 %))."""
    tried = 0
    for r in records.values():
        for sc in r["scenarios"]:
            tried += 1
            s = _scen(sc["name"])
            assert sc["role"] == scenarios.roles(s)[r["id"]]
            assert sc["kind"] == scenarios.kind(s)
            rtol = ENTRIES[r["id"]].rtol or 0.0
            tol = max(rtol, 0.01, min(sc["step"] or 0.0, 0.02))
            assert sc["tolerance_engineering"] == pytest.approx(tol, rel=1e-12)
            rel = abs(sc["value"] / r["published"] - 1)
            assert sc["rel_error"] == pytest.approx(rel, rel=1e-9, abs=1e-15)
            judged = max(rel, sc["sets_rel_error"] or 0.0)  # a gain: what it sets, too
            assert (sc["sets_rel_error"] is not None) == bool(ENTRIES[r["id"]].sets)
            counts = sc["role"] == "predicted" and sc["kind"] == "explanation"
            assert sc["explains"] == (counts and judged <= tol)
            assert sc["explains_printed"] == (counts and judged <= rtol)
    assert tried > 80
    for r in records.values():
        if r["best_scenario"]:
            sc = _scenario(records, r["id"], r["best_scenario"])
            assert sc["role"] == "predicted" and sc["explains"]
            assert r["verdict"].startswith(f"explained by scenario {r['best_scenario']}")
            assert r["status"] == "deviates"  # against the thesis as printed
        elif r["status"] == "deviates" and any(sc["role"] == "predicted" for sc in r["scenarios"]):
            assert r["verdict"].startswith("contradicts every scenario tried")
            for sc in r["scenarios"]:
                assert sc["name"] in r["verdict"]


def test_training_rows_are_the_fit_rows_the_grid_row_and_their_duplicates():
    """The grid logspace(-7, -4, 80) was chosen for its point 35: that row is a training
    row, and so is every row computed as the same value as a training row."""
    s = _scen("unnormalized-power")
    train = scenarios.training_rows(s)
    assert set(s["fit"]["rows"]) | {"ch3.grid_d_opt_5hz"} <= train
    # the 1-D sweep optima of K_rod are the grid's optimum computed again
    assert {"ch3.k_rod_opt_5hz", "ch3.k_rod_opt_30hz", "ch3.k_rod_opt_70hz"} <= train
    keys = {s["claims"][r] for r in train}
    for rid, key in s["claims"].items():
        assert (rid in train) == (key in keys), rid
    # payload-alone-d1 is fitted to the 5 Hz value; chapter 4's 5 Hz is the same value
    assert scenarios.training_rows(_scen("payload-alone-d1")) == {"ch3.rms_none_5hz",
                                                                   "ch4.rms_none_5hz"}
    assert scenarios.training_rows(_scen("inferred-I2")) == {"ch3.tmd_eigenfrequency"}


def test_too_few_held_out_rows_make_a_description(tmp_path):
    body = ('name = "x"\nhypothesis = "h"\nsource = "s"\nhistory = "set in advance"\n'
            'criterion = "rms_payload_alone"\n'
            'protocol = "steady"\n[fit]\nparam = "tmd.d1"\nlog10_range = [-2, 0, 5]\n'
            'rows = ["ch3.rms_none_5hz"]\n[claims]\n"ch3.rms_none_5hz" = "rms_none_5hz"\n'
            '"ch4.rms_none_5hz" = "rms_none_5hz"\n"ch3.rms_none_30hz" = "rms_none_30hz"\n')
    (tmp_path / "x.toml").write_text(body)
    s = scenarios.load_scenarios(tmp_path)[0]
    assert scenarios.roles(s) == {"ch3.rms_none_5hz": "fitted", "ch4.rms_none_5hz": "fitted",
                                  "ch3.rms_none_30hz": "predicted"}
    assert scenarios.MIN_HELD_OUT == 2 and scenarios.kind(s) == "description"
    (tmp_path / "x.toml").write_text(body + '"A.rms_none_70hz" = "rms_none_70hz"\n')
    assert scenarios.kind(scenarios.load_scenarios(tmp_path)[0]) == "explanation"
    # set after its rows were seen: a consistency check, however many are held out
    (tmp_path / "x.toml").write_text(body.replace('history = "set in advance"\n',
                                                  'history = "set by hand"\nconsistency = true\n')
                                     + '"A.rms_none_70hz" = "rms_none_70hz"\n')
    assert scenarios.kind(scenarios.load_scenarios(tmp_path)[0]) == "consistency"
    (tmp_path / "x.toml").write_text(body.replace('history = "set in advance"\n', ''))
    with pytest.raises(scenarios.ScenarioError, match="needs 'history'"):
        scenarios.load_scenarios(tmp_path)


def test_unnormalized_power_predicts_what_it_did_not_see(records, evidence):
    """Held out from the fit: the 30 Hz grid damping, which the hypothesis says stays high,
    outside by far; the printed fractions contradicted. (The 70 Hz sweep's damping is the
    fitted 70 Hz grid's maximum: no held-out row.)"""
    name = "unnormalized-power"
    sc = _scenario(records, "ch3.d2_opt_70hz", name)
    assert sc["role"] == "fitted"
    sc = _scenario(records, "ch3.grid_d_opt_30hz", name)
    assert sc["role"] == "predicted" and _err(records, "ch3.grid_d_opt_30hz", name) > 0.3
    for rid in ("ch3.J_krod_5hz", "ch3.J_d2_30hz", "ch3.grid_J_max_5hz"):
        sc = _scenario(records, rid, name)
        assert sc["role"] == "predicted" and _err(records, rid, name) < -0.3
        assert not sc["explains"]
    # the fitted rows are computed on the thesis's grid, the fit refines between grid
    # points: each fitted row's error is the fit's worst at most, plus one grid step
    worst = evidence[f"{name}.fit.worst_row_error"]
    for rid in _scen(name)["fit"]["rows"]:
        sc = _scenario(records, rid, name)
        assert sc["role"] == "fitted"
        assert sc["rel_error"] <= worst + (sc["step"] or 0.0), rid


def test_the_payload_alone_is_the_closed_form_and_predicts_the_1_over_f_law(records, evidence):
    """The steady-state payload alone, rms = (1/sqrt 2) / |k1 - I1 w^2 + j w d1|, at the d1
    fitted to the 5 Hz value alone; the 30 and 70 Hz values are held out."""
    import tmd

    t = tmd.load_params().tmd
    d1 = evidence["payload-alone-d1.fit.tmd.d1"]
    name = "payload-alone-d1"
    for rid, f in (("ch3.rms_none_5hz", 5.0), ("ch3.rms_none_30hz", 30.0),
                   ("A.rms_none_70hz", 70.0), ("ch4.rms_none_70hz", 70.0)):
        w = 2 * np.pi * f
        closed = (1 / np.sqrt(2)) / abs(t.k1 - t.I1 * w * w + 1j * w * d1)
        assert _scenario(records, rid, name)["value"] == pytest.approx(closed, rel=1e-6), rid
    # the fit solves the 5 Hz row exactly
    assert _err(records, "ch3.rms_none_5hz", name) == pytest.approx(0.0, abs=1e-6)
    # held out, and within tolerance, but d1 = 0.18 was set with them in view: a
    # consistency check, which explains nothing
    assert _scen(name)["consistency"] and scenarios.kind(_scen(name)) == "consistency"
    for rid in ("ch3.rms_none_30hz", "A.rms_none_70hz", "ch3.active_rms_none_30hz"):
        sc = _scenario(records, rid, name)
        assert sc["role"] == "predicted" and sc["within_engineering"], rid
        assert not sc["explains"] and sc["kind"] == "consistency", rid
    # chapter 4's 0.0092 is 3 % above the law: outside its 1.1 % tolerance
    assert not _scenario(records, "ch4.rms_none_70hz", name)["explains"]
    # in the steady state the tuned undamped absorber holds the payload still
    for rid in ("ch3.rms_min_5hz", "ch3.rms_min_30hz", "A.rms_min_70hz",
                "ch3.active_rms_min_30hz", "B.active_rms_min_70hz", "ch4.rms_tmd_30hz"):
        assert _scenario(records, rid, name)["value"] < 1e-9, rid
        assert not _scenario(records, rid, name)["explains"]


def test_one_I2_fitted_to_52_4_hz_predicts_the_other_antiresonances(records, evidence):
    """I2 fitted to the eigenfrequency alone is K_rod / (2 pi 52.4)^2; the anti-resonances
    of the printed k_eff and the 5 Hz optimum I2 w^2 are held out."""
    import tmd

    I2 = evidence["inferred-I2.fit.tmd.I2"]
    assert I2 == pytest.approx(tmd.load_params().tmd.k_rod / (2 * np.pi * 52.4) ** 2, rel=1e-6)
    assert _scenario(records, "ch3.tmd_eigenfrequency", "inferred-I2")["role"] == "fitted"
    for rid in ("ch3.active_fa_30hz", "B.active_fa_70hz", "ch3.k_rod_opt_5hz"):
        sc = _scenario(records, rid, "inferred-I2")
        # agrees, but I2 was read off all the anti-resonances together: no prediction
        assert sc["role"] == "predicted" and not sc["explains"], rid
        assert sc["kind"] == "consistency" and sc["rel_error"] < 0.001, rid


def test_no_simulated_row_is_left_without_a_verdict(records):
    """Every deviating row of chapters 3, 4, 5 and appendices A, B carries a verdict
    against the scenarios (or says none computes it), and none keeps the bare protocol
    reason."""
    for r in records.values():
        if (r["section"].split(".")[0] not in ("3", "4", "5", "A", "B")
                or r["status"] not in ("deviates", "not-reproducible")):
            continue
        assert "depends on the simulation protocol" not in r["note"].lower(), r["id"]
        assert r["verdict"], r["id"]
        if r["section"].split(".")[0] in ("3", "A", "B") and not r["section"].startswith("3.5"):
            assert r["scenarios"], r["id"]  # 3.5: the torque sensor, not a simulation
    for rid in ("ch4.rms_none_30hz", "ch4.rms_tmd_5hz", "ch4.kp_70hz", "ch4.reduction_70hz"):
        assert records[rid]["scenarios"], rid


def test_no_single_payload_damping_gives_both_the_optima_and_the_rms_without_tmd(evidence):
    """With the amplitude free, the rms without a TMD want d1 ~ 0.18 and the optima
    d1 ~ 0.01; no d1 of the scan gives both within 10 %."""
    opt = np.array(evidence["one_setting.optima_worst_error"])
    rms = np.array(evidence["one_setting.rms_none_worst_error"])
    assert len(opt) == len(rms) == len(evidence["one_setting.d1_scan"])
    assert evidence["one_setting.best_joint_worst_error"] == pytest.approx(
        float(np.min(np.maximum(opt, rms))), rel=1e-12)
    assert evidence["one_setting.best_joint_worst_error"] > 0.1
    assert evidence["one_setting.at_alone_d1.optima_worst_error"] > 0.5
    assert evidence["one_setting.at_power_d1.rms_none_worst_error"] > 0.1
    assert evidence["one_setting.at_power_d1.optima_worst_error"] < 0.03
    assert evidence["one_setting.at_alone_d1.rms_none_worst_error"] < 0.01


def test_the_sweep_used_another_J_than_the_grid(evidence):
    # from the published numbers alone: the 5 Hz sweep reports more than the grid's best
    assert evidence["sweep_J_over_grid_J_max_5hz"] == pytest.approx(0.7468 / 0.7087, rel=1e-9)
    assert evidence["sweep_J_over_grid_J_max_5hz"] > 1.05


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


def test_the_fitted_payload_damping_agrees_with_maximum_power_transfer(evidence):
    """Two estimates of the payload damping: the least-squares fit over the optima, and,
    with nothing fitted, the 70 Hz optimum as the steady state's maximum power transfer
    (the TMD's dynamic stiffness minus the conjugate of the payload's). The second lies
    within the first's one-sigma interval, and the payload's reactance it implies is the
    real one within 3 %."""
    key = "unnormalized-power.fit.tmd.d1"
    lo, x, hi = evidence[key + ".lo"], evidence[key], evidence[key + ".hi"]
    assert lo < x < hi
    assert lo <= evidence["conjugate_implied_d1_70hz"] <= hi
    assert evidence["conjugate_reactance_ratio_70hz"] == pytest.approx(1.0, abs=0.03)
    assert evidence["unnormalized-power.fit.worst_row_error"] < 0.03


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
    # one row: solved exactly, no interval
    res = forensics.fit_parameter(lambda x: {"b": 3 * x}, {"b": 3 * x0}, np.logspace(-3, -1, 9),
                                  steps=8)
    assert res["x"] == pytest.approx(x0, rel=1e-6) and res["x_lo"] is None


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
    good = ('name = "x"\nhypothesis = "h"\nsource = "s"\nhistory = "h"\nprotocol = "steady"\n'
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
    (tmp_path / "x.toml").write_text('criterion = "rms_payload_alone"\n'
                                     'fitted_to = "ch3.rms_none_5hz"\n' + good)
    with pytest.raises(scenarios.ScenarioError, match="fitted_to must be a list"):
        forensics.load_scenarios(tmp_path)
    (tmp_path / "x.toml").write_text("name = [")
    with pytest.raises(scenarios.ScenarioError, match="not valid TOML"):
        forensics.load_scenarios(tmp_path)


def test_the_printed_law_from_each_start(evidence, records):
    """The printed law's iterates at 5, 30 and 70 Hz from each start: the verdict follows
    from the lists with its stated tolerances (Kp2 within 1 %, D2 within 10 %, at
    iterations 8-12), and the scenario printed-law-iterate's values are the absorber
    default's tenth iterate. At 5 Hz Kp2 is nearly forced: 1 % of Kp2 there is more than
    the whole tuned stiffness I2 w^2 (k_eff = K_rod + Kp2 Ke ampl with Kp2 Ke ampl nearly
    -K_rod), so every start, tuned to an absorber, begins within 0.3 % of -11.73 V/rad
    (the absorber default, at 80 % of it, too)."""
    pub = {f: (ENTRIES[f"ch4.kp_{f}"].value, ENTRIES[f"ch4.d2_{f}"].value)
           for f in ("5hz", "30hz", "70hz")}
    for f, (kp_pub, d2_pub) in pub.items():
        holds = False
        for start in ("printed-optimum", "main-optimum", "unnormalized-power",
                      "absorber-default"):
            key = f"trajectory.{start}.{f}"
            assert f"{key}.start" in evidence, key
            if f"{key}.Kp2" not in evidence:
                assert evidence[f"{key}.stop"].startswith("unsafe start")
                continue
            kp, d2 = np.array(evidence[f"{key}.Kp2"]), np.array(evidence[f"{key}.D2"])
            closest = int(np.argmin(np.abs(np.log(d2 / d2_pub))))
            assert evidence[f"{key}.closest_iteration"] == closest
            ok = [j for j in range(8, min(12, len(kp) - 1) + 1)
                  if abs(kp[j] / kp_pub - 1) <= 0.01 and abs(d2[j] / d2_pub - 1) <= 0.1]
            holds = holds or bool(ok)
            if f == "5hz":
                assert abs(kp[0] / kp_pub - 1) < 0.003, start
        assert evidence[f"trajectory.holds_{f}"] == holds, f
        d = np.array(evidence[f"trajectory.absorber-default.{f}.D2"])
        k = np.array(evidence[f"trajectory.absorber-default.{f}.Kp2"])
        if len(k) > 10:
            assert _scenario(records, f"ch4.kp_{f}", "printed-law-iterate")["value"] == \
                pytest.approx(k[10], rel=1e-12)
            assert _scenario(records, f"ch4.d2_{f}", "printed-law-iterate")["value"] == \
                pytest.approx(d[10], rel=1e-12)
    import tmd

    p = tmd.load_params()
    I2 = 2.40e-6
    for f, hz in (("5hz", 5.0), ("70hz", 70.0)):
        share = 0.01 * abs(pub[f][0]) * p.gain / (I2 * (2 * np.pi * hz) ** 2)
        assert (share > 1.0) if f == "5hz" else (share < 0.05), (f, share)
    # the hypothesis holds at 5 Hz (from the absorber default, D2 within 10 % near the
    # tenth iteration) and at neither 30 nor 70 Hz
    assert evidence["trajectory.holds_5hz"] and not evidence["trajectory.holds_30hz"]
    assert not evidence["trajectory.holds_70hz"]


def test_a_row_that_measures_a_fit_rows_quantity_is_fitted(records):
    """The 70 Hz sweep's optimal damping and the 70 Hz grid's are one maximum: with the grid
    row fitted, the sweep row is no prediction (its name differs, its quantity does not)."""
    s = _scen("unnormalized-power")
    assert "A.d2_opt_70hz" in s["fit"]["rows"]
    assert scenarios.roles(s)["ch3.d2_opt_70hz"] == "fitted"
    assert _scenario(records, "ch3.d2_opt_70hz", "unnormalized-power")["role"] == "fitted"


def test_same_quantity_names_rows_the_scenario_claims(tmp_path):
    body = ('name = "x"\nhypothesis = "h"\nsource = "s"\nhistory = "h"\n'
            'criterion = "rms_payload_alone"\nprotocol = "steady"\n'
            'same_quantity = {"ch3.rms_none_30hz" = "ch3.rms_none_5hz"}\n'
            '[claims]\n"ch3.rms_none_30hz" = "rms_none_30hz"\n')
    (tmp_path / "x.toml").write_text(body)
    with pytest.raises(scenarios.ScenarioError, match="same_quantity maps rows"):
        scenarios.load_scenarios(tmp_path)
    (tmp_path / "x.toml").write_text(body + '"ch3.rms_none_5hz" = "rms_none_5hz"\n')
    assert scenarios.load_scenarios(tmp_path)[0]["same_quantity"]
