"""The thesis's conclusions, judged on the stages' numbers."""

import json

import pytest

from pipeline import claims


@pytest.fixture(scope="module")
def judged(pipeline_built):
    data = json.loads((pipeline_built / "numbers.json").read_text())
    return {c["id"]: c for c in data["claims"]}


def test_every_claim_has_a_verdict_from_its_checks(judged):
    assert set(judged) == {c["id"] for c in claims.load_claims()}
    for c in judged.values():
        assert c["verdict"] in claims.VERDICTS
        if c["verdict"] == "not reproduced":
            assert any(not k["ok"] for k in c["checks"])
        if c["verdict"].startswith("reproduced"):
            assert all(k["ok"] for k in c["checks"])
            assert bool(c["caveats"]) == (c["verdict"] == "reproduced with a caveat")


def _numbers(build):
    return {p.stem: json.loads(p.read_text())["numbers"]
            for p in (build / "numbers").glob("*.json")}


def _value(n, key):
    stage, _, name = key.partition(".")
    return n[stage][name]


def _rule(checks, caveats, untested):
    if untested:
        return "not tested"
    if not all(checks):
        return "not reproduced"
    return "reproduced with a caveat" if any(caveats) else "reproduced"


def test_each_verdict_follows_from_the_stages_numbers(judged, pipeline_built):
    """Every check recomputed here from build/numbers/*.json, each bound applied, and the
    verdict rule applied: the claims' records say the same (values exactly)."""
    n = _numbers(pipeline_built)

    def ok(chk):
        if chk.get("always"):
            return None, True
        v = (_value(n, chk["ratio"][0]) / _value(n, chk["ratio"][1]) if "ratio" in chk
             else _value(n, chk["number"]))
        good = (v == chk["equals"]) if "equals" in chk else True
        if "min" in chk:
            good = good and v >= chk["min"]
        if "max" in chk:
            good = good and v <= chk["max"]
        return v, good

    for c in claims.load_claims():
        rec = judged[c["id"]]
        assert rec["quote"] == c["quote"] and rec["text"] == c["text"]
        for group, got in [(c, rec)] + list(zip(c.get("lines", []), rec["lines"])):
            values = [ok(k) for k in group.get("checks", [])]
            assert [k["value"] for k in got["checks"]] == [v for v, _ in values]
            assert [k["ok"] for k in got["checks"]] == [g for _, g in values]
            cav = [ok(k)[1] for k in group.get("caveats", [])]
            assert got["verdict"] == _rule([g for _, g in values], cav, group.get("untested"))


def test_the_claims_test_what_the_quoted_sentences_say(judged):
    """4.4-1 compares the tuned k_eff and d_eff with the passive optimum at 5, 30 and 70 Hz,
    the printed law apart from the sound maximizer; 6.1-3 fails at 70 Hz, where the
    tuner stops at the safe region's edge below the grid's maximum; 6.1-5 is circular on
    the virtual rig; 5.6-2 and 6.1-4 are about the rig, with the virtual rig a line."""
    c = judged["4.4-1"]
    for group in (c, c["lines"][0]):
        of = [k["of"] for k in group["checks"]]
        for f in ("5hz", "30hz", "70hz"):
            for q, passive in (("k_eff", "grid_k_opt"), ("d_eff", "grid_d_opt")):
                assert any(o.startswith(("forensics.claims.thesis_", "ch4_tuning.newton_"))
                           and o.endswith(f"{q}_{f} / energy_passive.{passive}_{f}")
                           for o in of), (q, f)
    assert "thesis_" in c["checks"][0]["of"] and "Newton" in c["lines"][0]["name"]
    seventy = [k for k in judged["6.1-3"]["checks"] if "70hz" in k["of"]]
    assert {k["of"] for k in seventy} == {
        "ch4_tuning.newton_stop_70hz", "ch4_tuning.newton_J_70hz / energy_active.mean_form_J_70hz"}
    if not all(k["ok"] for k in seventy):
        assert judged["6.1-3"]["verdict"] == "not reproduced"
    assert judged["6.1-5"]["verdict"] == judged["5.6-1"]["verdict"] == "not tested"
    for rid in ("5.6-2", "6.1-4"):
        assert judged[rid]["verdict"] == "not tested" and "rig" in judged[rid]["untested"]
        assert judged[rid]["lines"] and judged[rid]["lines"][0]["name"].startswith(
            "on the virtual rig")
    of = [k["of"] for k in judged["6.1-4"]["lines"][0]["checks"]]
    assert "rig_tuning.noise_k_eff_mean / rig_tuning.twin_k_eff" in of
    assert "rig_tuning.noise_d_eff_mean / rig_tuning.twin_d_eff" in of
    assert [line["name"] for line in judged["6.1-1b"]["lines"]] == [
        "in the steady state (no run length to fit), on the same grids"]


def test_the_stiffness_part_of_6_1_1_holds_and_its_damping_part_fails(judged):
    """6.1-1 is two claims: the stiffness of maximal dissipation is the stiffness of least
    payload motion, within 2 % at 5, 30 and 70 Hz; the damping of maximal dissipation is
    not the damping of least payload motion (the payload moves 6 % to 39 % more there)."""
    assert judged["6.1-1a"]["verdict"].startswith("reproduced")
    assert all(k["ok"] for k in judged["6.1-1a"]["checks"])
    assert judged["6.1-1b"]["verdict"] == "not reproduced"
    assert not any(k["ok"] for k in judged["6.1-1b"]["checks"])


def test_the_tuned_damping_is_not_the_passive_one(judged, pipeline_built):
    """Measured: the sound maximizer's tuned d_eff is several times the passive grid's
    optimal d2 at 5 Hz, where the printed k_eff and d_eff follow from the printed law's
    last iterate, K_rod + Kp2 Ke ampl and D2 Ke ampl."""
    import tmd

    n = _numbers(pipeline_built)
    p = tmd.load_params()
    for f in ("5hz", "30hz", "70hz"):
        kp, d2 = n["ch4_tuning"][f"thesis_Kp2_{f}"], n["ch4_tuning"][f"thesis_D2_{f}"]
        assert n["forensics"][f"claims.thesis_k_eff_{f}"] == pytest.approx(
            p.tmd.k_rod + kp * p.gain, rel=1e-12)
        assert n["forensics"][f"claims.thesis_d_eff_{f}"] == pytest.approx(d2 * p.gain, rel=1e-12)
    ratio = n["ch4_tuning"]["newton_d_eff_5hz"] / n["energy_passive"]["grid_d_opt_5hz"]
    assert ratio > 2 and not judged["4.4-1"]["lines"][0]["checks"][1]["ok"]


def test_the_quotes_are_the_thesis_verbatim():
    """Each quote is the thesis's sentence as printed (where the thesis's text is at hand:
    TMD_THESIS_TEXT names it)."""
    import os
    import re
    from pathlib import Path

    path = os.environ.get("TMD_THESIS_TEXT")
    # one quote per claim; a claim split into parts (6.1-1a, 6.1-1b) shares its quote
    parts = {re.sub(r"[a-z]$", "", c["id"]): c["quote"] for c in claims.load_claims()}
    quotes = list(parts.values())
    assert len(set(quotes)) == len(quotes)
    if not path or not Path(path).exists():
        pytest.skip("the thesis's text is not here (set TMD_THESIS_TEXT)")
    text = re.sub(r"\s+", " ", Path(path).read_text())
    for q in quotes:
        assert q in text, q


def _write(tmp_path, body):
    path = tmp_path / "claims.toml"
    path.write_text(body)
    return path


def test_a_bad_claims_file_is_refused(tmp_path):
    with pytest.raises(claims.ClaimError, match="needs 'text'"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\n'))
    with pytest.raises(claims.ClaimError, match="needs 'quote'"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'))
    with pytest.raises(claims.ClaimError, match="needs checks, or untested"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'
                                            'quote = "q"\n'))
    with pytest.raises(claims.ClaimError, match="a bound"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'
                                            'quote = "q"\nchecks = [{number = "a.b"}]\n'))
    with pytest.raises(claims.ClaimError, match="a line needs a name and checks"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'
                                            'quote = "q"\nuntested = "u"\n[[claim.lines]]\n'
                                            'name = "n"\n'))


def test_a_check_on_a_number_no_stage_wrote_is_an_error(tmp_path, pipeline_built):
    c = claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'
                                            'quote = "q"\n'
                                            'checks = [{number = "ch4_tuning.nope", min = 0}]\n'))
    with pytest.raises(claims.ClaimError, match="wrote no number 'nope'"):
        claims.evaluate(c)


def test_a_check_reads_numbers_ratios_and_bounds():
    cache = {"s": {"a": 2.0, "b": 4.0, "word": "converged", "flag": False}}
    assert claims._check({"number": "s.a", "min": 1.0, "max": 2.0}, cache) == (2.0, True)
    assert claims._check({"number": "s.a", "max": 1.9}, cache) == (2.0, False)
    assert claims._check({"ratio": ["s.a", "s.b"], "max": 0.5}, cache) == (0.5, True)
    assert claims._check({"ratio": ["s.b", "s.a"], "max": 0.5}, cache)[1] is False
    assert claims._check({"number": "s.word", "equals": "converged"}, cache)[1] is True
    assert claims._check({"number": "s.flag", "equals": False}, cache)[1] is True
    assert claims._check({"always": True}, cache) == (None, True)
