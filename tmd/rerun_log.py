"""Runs in the Rerun viewer: a .rrd beside each run file, with a blueprint.

The .rrd is the viewing copy (its format is not promised stable across Rerun
releases); the HDF5 run file is the record. Entities, on the ``sample``
timeline (and ``time``, integer nanoseconds)::

    /angles/theta1, /angles/theta2   [rad]
    /dac/dac1, /dac/dac2             [V]
    /excitation/exc1, /exc2          [V]
    /current                         TMD motor current from the shunt [A]
    /force                           force sensor [N]
    /run                             the run's metadata (static text)
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from ._io import atomic_path

__all__ = ["write_rrd", "read_rrd_scalars", "viewer_command"]


def _blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/angles", name="theta1, theta2 [rad]"),
                rrb.TimeSeriesView(origin="/dac", name="DAC [V]"),
                rrb.TimeSeriesView(origin="/current", name="TMD current [A]"),
                rrb.TimeSeriesView(origin="/force", name="force [N]"),
            ),
            rrb.TextDocumentView(origin="/run", name="run"),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def write_rrd(path, recorded, *, shunt: float, force_sensitivity: float) -> Path:
    """Log a recorded run to the .rrd file `path` (atomically)."""
    import rerun as rr

    run = recorded.run
    path = Path(path)
    n = run.y.shape[0]
    k = np.arange(n)
    ns = np.round(k * (1e9 / run.sample_rate)).astype(np.int64).astype("timedelta64[ns]")
    index = [rr.TimeColumn("sample", sequence=k), rr.TimeColumn("time", duration=ns)]
    series = {
        "angles/theta1": run.y[:, 0], "angles/theta2": run.y[:, 1],
        "dac/dac1": run.dac[:, 0], "dac/dac2": run.dac[:, 1],
        "excitation/exc1": run.excitation[:, 0], "excitation/exc2": run.excitation[:, 1],
        "current": run.y[:, 2] / shunt,
        "force": run.y[:, 3] * force_sensitivity,
    }
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream("tmd", recording_id=recorded.path.stem)
        rec.save(str(tmp), default_blueprint=_blueprint())
        for entity, values in series.items():
            rec.send_columns(entity, indexes=index, columns=rr.Scalars.columns(scalars=values))
        meta = {"run": str(recorded.path.name), "backend": recorded.backend, "seed": recorded.seed,
                "aborted": run.aborted, "reason": run.reason, "valid": run.valid,
                "timing": run.timing, "experiment": recorded.experiment,
                "controller": recorded.controller, "nonidealities": recorded.nonidealities,
                "tmd_version": recorded.tmd_version}
        rec.log("run", rr.TextDocument("```json\n" + json.dumps(meta, indent=1) + "\n```",
                                       media_type=rr.MediaType.MARKDOWN), static=True)
        rec.flush()
        rec.disconnect()
    return path


def read_rrd_scalars(path) -> dict:
    """The scalar series of an .rrd, by entity path, in sample order."""
    import rerun.chunk as chunk

    out: dict[str, list] = {}
    for c in chunk.RrdReader(str(path)).stream():
        rb = c.to_record_batch()
        names = rb.schema.names
        if "Scalars:scalars" not in names or "sample" not in names:
            continue
        order = np.asarray(rb.column("sample"))
        values = np.asarray(rb.column("Scalars:scalars").flatten())
        out.setdefault(c.entity_path, []).append((order, values))
    result = {}
    for entity, parts in out.items():
        order = np.concatenate([p[0] for p in parts])
        values = np.concatenate([p[1] for p in parts])
        result[entity] = values[np.argsort(order, kind="stable")]
    return result


def viewer_command(rrd, web: bool = False) -> list[str]:
    """The command that opens `rrd` in the Rerun viewer (web: served on 127.0.0.1)."""
    exe = shutil.which("rerun")
    if exe is None:
        import sys

        candidate = Path(sys.executable).parent / "rerun"
        if not candidate.exists():
            raise OSError("the Rerun viewer is not installed: pip install rerun-sdk")
        exe = str(candidate)
    cmd = [exe]
    if web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
    return cmd + [str(rrd)]
