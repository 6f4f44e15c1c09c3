"""Naming a recorded run: the next free name, and no stale viewing copy beside it."""

import numpy as np

import tmd
from tmd import recording, runs
from tmd.ebox import Run

PARAMS = tmd.load_params()


def _run(value=0.0):
    n = 64
    return Run(PARAMS.ebox.sample_rate, np.full((n, 4), value), np.zeros((n, 2)),
               np.zeros((n, 2)), np.zeros((n, 2)))


def _save(path, run, rrd=False, **kw):
    return recording.save(path, run, experiment={}, controller={}, backend="test", seed=0,
                          params=PARAMS, rrd=rrd, **kw)


def test_the_next_free_name_is_name_2_name_3_not_a_chain(tmp_path):
    """Old: NAME-2, NAME-2-3, NAME-2-3-4... until "file name too long" at the 78th."""
    names = [_save(tmp_path / "frf.h5", _run(), if_exists="number").name for _ in range(80)]
    assert names[:4] == ["frf.h5", "frf-2.h5", "frf-3.h5", "frf-4.h5"]
    assert names[-1] == "frf-80.h5" and len(set(names)) == 80


def test_overwrite_without_rrd_leaves_no_stale_rrd(tmp_path):
    """Old: --overwrite --no-rrd left the old .rrd beside the new .h5 and `tmd view`
    showed the old data."""
    p = _save(tmp_path / "r.h5", _run(1.0), rrd=True)
    assert p.with_suffix(".rrd").exists()
    _save(p, _run(2.0), if_exists="replace", rrd=False)
    assert not p.with_suffix(".rrd").exists()
    assert runs.load_run(p).run.y[0, 0] == 2.0


def test_an_orphan_rrd_takes_its_name(tmp_path):
    (tmp_path / "r.rrd").write_bytes(b"old")
    assert _save(tmp_path / "r.h5", _run(), if_exists="number").name == "r-2.h5"
