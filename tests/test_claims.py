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


def test_what_the_numbers_say_of_the_thesis(judged):
    # measured here: the general hypothesis fails, the bookkeeping claim holds
    assert judged["6.1-2"]["verdict"] == "not reproduced"
    assert judged["6.1-6"]["verdict"] == "reproduced"
    assert judged["5.6-1"]["verdict"] == "not tested"
    assert judged["4.4-1"]["verdict"] == "reproduced with a caveat"


def _write(tmp_path, body):
    path = tmp_path / "claims.toml"
    path.write_text(body)
    return path


def test_a_bad_claims_file_is_refused(tmp_path):
    with pytest.raises(claims.ClaimError, match="needs 'text'"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\n'))
    with pytest.raises(claims.ClaimError, match="needs checks, or untested"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'))
    with pytest.raises(claims.ClaimError, match="a bound"):
        claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'
                                            'checks = [{number = "a.b"}]\n'))


def test_a_check_on_a_number_no_stage_wrote_is_an_error(tmp_path, pipeline_built):
    c = claims.load_claims(_write(tmp_path, '[[claim]]\nid = "x"\nsection = "6.1"\ntext = "t"\n'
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
