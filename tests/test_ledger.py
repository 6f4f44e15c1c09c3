"""The ledger's schema, and every row a stage reproduces."""

import collections
import json

import pytest

from pipeline.ledger import BASES, LEDGER, LedgerError, load_ledger

ENTRIES = load_ledger()


def test_schema():
    ids = [e.id for e in ENTRIES]
    assert len(ids) == len(set(ids)), [k for k, v in collections.Counter(ids).items() if v > 1]
    assert len(ENTRIES) > 80
    for e in ENTRIES:
        assert e.unit and e.section and e.quantity, e.id
        assert e.kind in ("output", "param", "open", "not-reproducible"), e.id
    sections = {e.section.split(".")[0] for e in ENTRIES}
    assert {"2", "3", "4", "5", "A", "B"} <= sections


def test_schema_errors(tmp_path):
    bad = tmp_path / "ledger.toml"
    good = LEDGER.read_text()
    bad.write_text(good + '\n[[entry]]\nid = "pato.m"\nsection = "2"\nwhere = "x"\n'
                   'quantity = "q"\nvalue = 1.0\nunit = "kg"\nstatus = "open"\n')
    with pytest.raises(LedgerError, match="duplicate id"):
        load_ledger(bad)
    bad.write_text('[[entry]]\nid = "x"\nsection = "2"\nwhere = "x"\nquantity = "q"\nvalue = 1.0\n'
                   'unit = "kg"\noutput = "s.k"\n')
    with pytest.raises(LedgerError, match="positive rtol"):
        load_ledger(bad)
    bad.write_text('[[entry]]\nid = "x"\nsection = "2"\nwhere = "x"\nquantity = "q"\nvalue = 1.0\n'
                   'unit = "kg"\noutput = "s.k"\nrtol = 0.01\n')
    with pytest.raises(LedgerError, match="needs a basis"):
        load_ledger(bad)
    bad.write_text('[[entry]]\nid = "x"\nsection = "2"\nwhere = "x"\nquantity = "q"\nvalue = 1.0\n'
                   'status = "open"\n')
    with pytest.raises(LedgerError, match=r"missing \['unit'\]"):
        load_ledger(bad)
    bad.write_text('[[entry]]\nid = "x"\nsection = "2"\nwhere = "x"\nquantity = "q"\nvalue = 1.0\n'
                   'unit = "1"\nstatus = "not-reproducible"\n')
    with pytest.raises(LedgerError, match="needs a reason"):
        load_ledger(bad)


@pytest.fixture(scope="module")
def records(pipeline_built):
    data = json.loads((pipeline_built / "numbers.json").read_text())["entries"]
    return {r["id"]: r for r in data}


def test_numbers_json_has_every_entry(records):
    assert set(records) == {e.id for e in ENTRIES}
    fields = {"id", "section", "quantity", "unit", "published", "reproduced", "rel_error",
              "tolerance", "status"}
    for r in records.values():
        assert fields <= set(r)


CHECKED = [e for e in ENTRIES if e.output or e.param]


@pytest.mark.parametrize("entry", CHECKED, ids=lambda e: e.id)
def test_row(entry, records):
    """Each reproduced, deviating or input row has the status the ledger expects,
    and its number is the stage's, compared with its own tolerance."""
    r = records[entry.id]
    assert r["reproduced"] is not None
    rel = abs(r["reproduced"] - entry.value) / abs(entry.value)
    assert r["rel_error"] == pytest.approx(rel, rel=1e-12, abs=1e-15)
    if entry.param:
        assert rel <= entry.rtol, f"{entry.id}: parameter file {entry.param} differs from the thesis"
        assert r["status"] == "input"
    elif entry.expect == "reproduced":
        assert rel <= entry.rtol, f"{entry.id}: {r['reproduced']} vs published {entry.value}"
        assert r["status"] == BASES[entry.basis]
    else:
        assert rel > entry.rtol, f"{entry.id}: expected to deviate but reproduces ({entry.reason})"
        assert r["status"] == "deviates"


def test_every_chapter2_number_is_accounted_for(records):
    """Nothing of chapter 2 is left open: each row is computed, an input, or says why not."""
    ch2 = [r for r in records.values() if r["section"].startswith("2.")]
    assert len(ch2) >= 40
    assert all(r["status"] in ("reproduced", "arithmetic", "round-trip", "deviates", "input",
                               "not-reproducible") for r in ch2)
    for r in ch2:
        if r["status"] in ("deviates", "not-reproducible"):
            assert r["note"], f"{r['id']} gives no reason"


def test_only_the_tuning_and_rig_settings_stay_open(records):
    opened = [e for e in ENTRIES if e.status == "open"]
    for e in opened:
        assert e.section.startswith(("4.", "5.")), f"{e.id} is still open"


def test_reproduced_counts_only_independent_computations(records):
    """Settings copied from the thesis are inputs, plain arithmetic on printed values
    and read-backs of what the virtual rig was given have their own statuses."""
    r = records
    assert r["ch5.kp2_frf"]["status"] == "input"  # the Kp2 of the FRF runs: a setting
    assert r["ch3.torque_bandwidth_500"]["status"] == "input"
    assert r["ch3.torque_accuracy"]["status"] == "input"  # 100 * 0.05
    assert r["pato.f_antiresonance"]["status"] == "arithmetic"  # sqrt(K/I2)/2pi
    assert r["ch4.k_eff_30hz"]["status"] == "arithmetic"
    assert r["pato.encoder_resonance"]["status"] == "round-trip"  # 900 Hz is in rig.toml
    assert r["ch3.bearing_resonance"]["status"] == "round-trip"
    assert r["pato.k_rod"]["status"] == "round-trip"  # the rig was given K_rod = 0.26
    for rec in r.values():
        if rec["status"] == "reproduced":
            assert rec["basis"] == "simulation", rec["id"]
