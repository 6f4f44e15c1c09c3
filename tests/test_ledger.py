"""The ledger's schema, and every row a stage reproduces."""

import collections
import contextlib
import json
import math

import numpy as np
import pytest

from pipeline.ledger import (BASES, ENGINEERING_FLOOR, LEDGER, LedgerError, engineering_tolerance,
                             load_ledger)

ENTRIES = load_ledger()
BY_ID = {e.id: e for e in ENTRIES}
ROOT_BUILD = LEDGER.parent.parent / "build"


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


def _within(entry, r, tol: float) -> str:
    """The status a row within `tol` has: an input, fitted, forced where its null model is
    within `tol` too, else what its basis makes it."""
    if entry.param:
        return "input"
    if entry.fitted:
        return "fitted"
    if entry.null and max(r["null_rel_error"], r["null_sets_rel_error"] or 0.0) <= tol:
        return "forced"
    return BASES[entry.basis]


def _judged(r) -> float:
    """The error a row is judged on: the gain's, or what it sets where that is worse."""
    return max(r["rel_error"], r["sets_rel_error"] or 0.0)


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
        assert _judged(r) <= entry.rtol, f"{entry.id}: {r['reproduced']} vs {entry.value}"
        assert r["status"] == _within(entry, r, entry.rtol)
    else:
        assert _judged(r) > entry.rtol, f"{entry.id}: expected to deviate ({entry.reason})"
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


def test_no_row_is_left_open():
    """Every published number is computed, an input, or says why it cannot be: none is
    left for later."""
    assert [e.id for e in ENTRIES if e.status == "open"] == []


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


# ---- the two tiers ----------------------------------------------------------------------

@pytest.mark.parametrize("entry", CHECKED, ids=lambda e: e.id)
def test_both_tiers(entry, records):
    """As printed: within rtol. Within engineering tolerance: within max(rtol, 1 %, one
    grid step); a row within the first is within the second."""
    r = records[entry.id]
    tol = max(entry.rtol, 0.01, min(entry.step or 0.0, 0.02))  # a step counts up to 2 %
    assert r["tolerance_engineering"] == pytest.approx(tol, rel=1e-12)
    tols = {"printed": entry.rtol, "engineering": tol}
    ok = {tier: _judged(r) <= t for tier, t in tols.items()}
    for tier, good in ok.items():
        assert r[f"status_{tier}"] == (_within(entry, r, tols[tier]) if good else "deviates"), tier
    assert r["status"] == r["status_printed"]
    assert ok["engineering"] or not ok["printed"]


def test_the_engineering_tolerance_is_stated_once():
    assert ENGINEERING_FLOOR == 0.01
    assert engineering_tolerance(1e-4) == 0.01
    assert engineering_tolerance(0.05) == 0.05
    assert engineering_tolerance(1e-4, 0.015) == 0.015
    assert engineering_tolerance(1e-4, 0.09) == 0.02  # a coarse step counts up to 2 %


def test_tiers_counted(records):
    """The counts of each tier, from the records (what `make numbers` and the report print)."""
    from pipeline import book, numbers

    rows = list(records.values())
    c = numbers.tier_counts(rows)
    copies = [e.id for e in ENTRIES if e.copies]
    assert len(copies) >= 2  # a number booked twice counts once, here and in the book
    assert sum(c["printed"].values()) == sum(c["engineering"].values()) == \
        len(ENTRIES) - len(copies)
    # the engineering tier can only move rows out of "deviates"
    for s in ("reproduced", "arithmetic", "round-trip", "input"):
        assert c["engineering"][s] >= c["printed"][s], s
    lines = book.summary_table(rows).strip().splitlines()
    head = next(ln for ln in lines if ln.startswith("| chapter |"))
    last = lines[-1]
    assert last.startswith("| **all** |")
    names = [x.strip() for x in head.strip("|").split("|")[1:-1]]
    cells = [x.strip() for x in last.strip("|").split("|")[1:-1]]
    from pipeline.ledger import STATUSES

    # every status some row has, in either tier, is a column; its total is both counts
    assert set(names) == {s for s in STATUSES if c["printed"][s] or c["engineering"][s]}
    for s, cell in zip(names, cells):
        assert cell == f"{c['printed'][s]} / {c['engineering'][s]}", s


def _log_step(lo, hi, n):
    return (hi / lo) ** (1 / (n - 1)) - 1


def test_each_step_is_one_step_of_the_grid_that_made_the_number():
    """The steps stated in the ledger are the stages' grids (to the 3 digits stated)."""
    from pipeline import energy_active as ea
    from pipeline import energy_passive as ep

    tag = {5.0: "5hz", 30.0: "30hz", 70.0: "70hz"}
    want = {}
    for f, t in tag.items():
        k_lo, k_hi = ep.K_RANGE[f]
        d_lo, d_hi = ep.D_RANGE[f]
        want[f"ch3.k_rod_opt_{t}"] = _log_step(k_lo, k_hi, 400)  # the sweeps
        want[f"ch3.d2_opt_{t}"] = _log_step(d_lo, d_hi, 400)
        k_id = "A.k_rod_opt_70hz" if f == 70.0 else f"ch3.grid_k_opt_{t}"
        d_id = "A.d2_opt_70hz" if f == 70.0 else f"ch3.grid_d_opt_{t}"
        want[k_id] = _log_step(k_lo, k_hi, ep.GRID_N)
        want[d_id] = _log_step(d_lo, d_hi, ep.D_POINTS[f])
    conv = json.loads((ROOT_BUILD / "numbers" / "conversions.json").read_text())["numbers"]
    import tmd
    from tmd import models

    p = tmd.load_params()
    for f, rid in ((30.0, "ch3.active_kp_30hz"), (70.0, "B.active_kp_70hz")):
        k0 = conv["I2_inferred"] * (2 * np.pi * f) ** 2
        kp = models.kp_for_stiffness(np.array([k0 / 1.3, 1.3 * k0]), p.tmd.k_rod, p.gain)
        want[rid] = (kp[1] - kp[0]) / (ea.GRID_N - 1) / abs(BY_ID[rid].value)
    for rid in ("ch3.active_D2_mean_30hz", "B.active_D2_mean_70hz"):
        want[rid] = _log_step(*ea.D2_RANGE, ea.GRID_N)
    want["ch4.iterations_5hz"] = 1 / BY_ID["ch4.iterations_5hz"].value  # one iteration
    want["ch5.iterations_total"] = 1 / BY_ID["ch5.iterations_total"].value
    stated = {e.id: e.step for e in ENTRIES if e.step}
    assert set(stated) == set(want)
    for rid, step in want.items():
        assert stated[rid] == pytest.approx(step, rel=0.005), rid


# ---- grid bounds and identities are never reproductions ---------------------------------

def test_an_optimum_on_its_grid_edge_is_the_grid_bound(records, pipeline_built):
    """The rms form's D2 optimum lies on the lower edge of energy_active's D2 grid, which is
    the thesis's bound: those rows are inputs."""
    from pipeline import energy_active as ea

    for rid in ("ch3.active_d_bound", "B.active_d_bound"):
        r = records[rid]
        assert r["reproduced"] == pytest.approx(ea.D2_RANGE[0], rel=1e-12)
        assert r["published"] == ea.D2_RANGE[0]
        assert r["status_printed"] == r["status_engineering"] == "input"


def test_no_reproduction_is_a_setting_copied_back(records):
    """No row counted as reproduced in either tier has, as its value, a setting of the
    thesis (a grid bound, a bandwidth, a step) that a stage was given."""
    settings = [r["published"] for r in records.values() if r["basis"] == "setting"]
    for r in records.values():
        if "reproduced" in (r["status_printed"], r["status_engineering"]):
            assert not any(math.isclose(r["reproduced"], s, rel_tol=1e-9) for s in settings), \
                r["id"]


@contextlib.contextmanager
def _monkeypatch():
    mp = pytest.MonkeyPatch()
    try:
        yield mp
    finally:
        mp.undo()


def test_every_identity_is_found_by_perturbing_the_inputs(records):
    """Every number of the arithmetic stages that follows one input one-to-one, or none,
    is found; each is a ledger row marked as the identity it is (a round-trip) or a
    setting, and no row the ledger counts as arithmetic is among them."""
    from _identities import identities

    found = identities(ENTRIES, _monkeypatch)
    by_output = {e.output: e for e in ENTRIES if e.output}
    rows = {by_output[k].id: v for k, v in found.items() if k in by_output}
    for rid, what in rows.items():
        e = BY_ID[rid]
        assert e.basis in ("round-trip", "setting"), f"{rid} reads back {what}: not arithmetic"
        if e.basis == "round-trip":
            assert e.identity == what, rid
    marked = {e.id for e in ENTRIES if e.identity}
    assert marked <= set(rows), marked - set(rows)
    # the four the audit named, and the eigenfrequency of 3.3.2 (the same 51.2 Hz)
    assert {"payload.C_f0_real", "payload.leadlag_gain", "ebox.phase_lag_nyquist",
            "tmd.f_antiresonance", "ch3.tmd_eigenfrequency"} <= marked
    for rid in marked:
        assert records[rid]["status_printed"] in ("round-trip", "deviates"), rid
        assert records[rid]["status_engineering"] in ("round-trip", "deviates"), rid


def test_rows_the_protocol_was_fitted_to_are_fitted_not_reproduced(records):
    """The main reproduction's run length is the one that best reproduces energy_passive's
    TARGETS: those rows match in sample, and so does a row that measures the same maximum
    as one of them (the 30 Hz sweep finds the 30 Hz grid's optimum, to 0.03 %)."""
    from pipeline import energy_passive

    targets = {rid for rows in energy_passive.TARGETS.values() for rid in rows}
    same_maximum = {"ch3.k_rod_opt_30hz": "ch3.grid_k_opt_30hz"}
    assert {e.id for e in ENTRIES if e.fitted} == targets | set(same_maximum)
    for rid, target in same_maximum.items():
        assert records[rid]["reproduced"] == pytest.approx(records[target]["reproduced"],
                                                           rel=1e-3)
    for rid in targets | set(same_maximum):
        assert BY_ID[rid].fitted == "energy_passive.protocol"
        for tier in ("printed", "engineering"):
            assert records[rid][f"status_{tier}"] in ("fitted", "deviates"), rid
    assert records["ch3.grid_k_opt_30hz"]["status_engineering"] == "fitted"  # 0.39 % off


def test_the_torque_accuracy_in_db_is_5_percent_not_half_a_db(records):
    """20 log10(1.05) = 0.424 dB: the printed 0.5 dB is 5.9 %. One digit printed of one
    formula: the tolerance is half a unit (the value rounds to the print), so it deviates."""
    r = records["ch3.torque_accuracy_db"]
    assert r["reproduced"] == pytest.approx(20 * np.log10(1.05), rel=1e-12)
    assert BY_ID["ch3.torque_accuracy_db"].rtol == 0.1
    assert r["status_printed"] == r["status_engineering"] == "deviates"
    assert round(r["reproduced"], 1) != r["published"]


# ---- the null model -----------------------------------------------------------------------

def test_the_null_model_is_the_closed_form_from_printed_numbers(records):
    """K = I2 omega^2 with I2 = 0.26 / (2 pi 52.4)^2 (3.3.2's printed eigenfrequency for the
    rod), and the Kp2 that sets it, (K - K_rod) / (ampl Ke): computed here by hand."""
    I2 = 0.26 / (2 * math.pi * 52.4) ** 2
    gain = 0.5 * 0.0439  # ampl [A/V] x Ke [N m/A] of actuators.toml
    for rid, f in (("ch3.k_rod_opt_5hz", 5.0), ("ch3.k_rod_opt_30hz", 30.0),
                   ("A.k_rod_opt_70hz", 70.0)):
        assert records[rid]["null"] == pytest.approx(I2 * (2 * math.pi * f) ** 2, rel=1e-9)
    for rid, f in (("ch4.kp_5hz", 5.0), ("ch4.kp_30hz", 30.0), ("B.active_kp_70hz", 70.0)):
        kp = (I2 * (2 * math.pi * f) ** 2 - 0.26) / gain
        assert records[rid]["null"] == pytest.approx(kp, rel=1e-9)


def test_a_row_the_closed_form_also_gets_is_forced_not_reproduced(records):
    """The 5 Hz stiffness optimum: the simulation within 1 % (0.6 %), and I2 omega^2 too
    (0.01 %): forced. No row with a null model within its tolerance counts as reproduced."""
    r = records["ch3.k_rod_opt_5hz"]
    assert r["null_rel_error"] < 0.001 and r["rel_error"] <= r["tolerance_engineering"]
    assert r["status_engineering"] == "forced"
    for rec in records.values():
        if rec["null"] is not None and rec["status_engineering"] == "reproduced":
            worst = max(rec["null_rel_error"], rec["null_sets_rel_error"] or 0.0)
            assert worst > rec["tolerance_engineering"], rec["id"]


def test_a_gain_is_judged_on_the_stiffness_it_sets(records):
    """At 5 Hz a Kp2 0.28 % from the printed -11.73 V/rad sets a k_eff 29 % from the
    printed one (K_rod + Kp2 ampl Ke is a small difference of large terms): it deviates,
    in both tiers, and so does the row of that k_eff."""
    r = records["ch4.kp_5hz"]
    assert r["rel_error"] < 0.01 < r["sets_rel_error"]
    assert r["sets_published"] == pytest.approx(0.26 - 11.73 * 0.5 * 0.0439, rel=1e-9)
    assert r["status_engineering"] == "deviates"
    t = records["ch4.tuned_k_eff_5hz"]
    assert t["reproduced"] == pytest.approx(r["sets_reproduced"], rel=1e-9)
    assert t["status_engineering"] == "deviates"


def test_rows_the_audit_reassigned():
    assert BY_ID["ch5.d2_opt"].status == "not-reproducible"  # measured on the rig, as its siblings
    assert BY_ID["ch3.k_rod_opt_30hz"].fitted  # the same maximum as the fitted grid row


@pytest.mark.parametrize("extra, message", [
    ('null = "den-hartog"\nnull_hz = 5.0\n', "a null model belongs"),
    ('null = "tuned-stiffness"\n', "a null model belongs"),
    ('null_hz = 5.0\n', "null_hz without"),
    ('sets = "k_eff"\n', "sets names what a gain"),
])
def test_the_ledger_refuses_a_bad_null_model(tmp_path, extra, message):
    path = tmp_path / "ledger.toml"
    path.write_text('[[entry]]\nid = "x"\nsection = "3.1"\nwhere = "text"\nquantity = "q"\n'
                    'value = 1.0\nunit = "N m/rad"\noutput = "s.x"\nbasis = "simulation"\n'
                    'rtol = 0.01\n' + extra)
    with pytest.raises(LedgerError, match=message):
        load_ledger(path)


def test_no_row_passes_on_a_grid_step_above_2_percent(records):
    """A 40 % step once made a row 'reproduced': a step counts up to 2 % at most."""
    assert engineering_tolerance(0.001, 0.4) == 0.02
    for r in records.values():
        if r["status_engineering"] in ("reproduced", "forced", "fitted") and r["rel_error"]:
            assert r["rel_error"] <= max(r["tolerance"], 0.02), r["id"]


def test_a_row_that_books_a_number_again_points_to_its_row(records):
    """The rms without the TMD at 30 and at 70 Hz: the active studies compute the passive
    studies' quantity again, one printed number each. The copy keeps its row (and its
    value), the counts take the number once."""
    for rid, src in (("ch3.active_rms_none_30hz", "ch3.rms_none_30hz"),
                     ("B.active_rms_none_70hz", "A.rms_none_70hz")):
        assert BY_ID[rid].copies == src
        assert records[rid]["reproduced"] == pytest.approx(records[src]["reproduced"], rel=1e-6)
    from pipeline.ledger import counted

    assert {r["id"] for r in counted(list(records.values()))} == {
        e.id for e in ENTRIES if not e.copies}


def test_the_ledger_refuses_a_copy_of_another_number(tmp_path):
    path = tmp_path / "ledger.toml"
    row = ('[[entry]]\nid = "{id}"\nsection = "3.1"\nwhere = "text"\nquantity = "q"\n'
           'value = {v}\nunit = "rad"\nstatus = "open"\n')
    path.write_text(row.format(id="a", v=1.0) + row.format(id="b", v=2.0) + 'copies = "a"\n')
    with pytest.raises(LedgerError, match="copies names the row"):
        load_ledger(path)


def test_the_first_screen_counts_what_make_numbers_counts(records):
    """The landing page's and the report's first screen: the counts of make numbers (a
    number booked twice once), and a line per kind of simulated quantity."""
    import re

    from pipeline import book, numbers

    rows = list(records.values())
    c = numbers.tier_counts(rows)
    text = book.first_screen(rows)
    total = len(ENTRIES) - sum(1 for e in ENTRIES if e.copies)
    assert text.startswith(f"**{c['printed']['reproduced']} of the thesis's {total} printed "
                           "numbers reproduce as printed.**")
    e = c["engineering"]
    for n, what in ((e["reproduced"], "are reproduced by a simulation"), (e["forced"], "forced"),
                    (e["fitted"], "fitted"), (e["deviates"], "deviate")):
        assert re.search(rf"\b{n} {what}", text), what
    kinds = [ln for ln in text.splitlines() if ln.startswith("| ") and "simulated" not in ln]
    assert len(kinds) == len(book.KINDS)
