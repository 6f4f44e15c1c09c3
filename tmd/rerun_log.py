"""Runs in the Rerun viewer: a .rrd beside each run file, with a blueprint.

The .rrd is the viewing copy (its format is not promised stable across Rerun
releases); the HDF5 run file is the record, with every sample of every
channel. The .rrd holds the channels the blueprint shows, on the ``time``
timeline (integer nanoseconds)::

    /angles/theta1, /angles/theta2   [rad]
    /dac/dac1, /dac/dac2             [V]
    /current                         TMD motor current from the shunt [A]
    /force                           force sensor [N]
    /run                             the run's metadata (static text)

A run of more than `max_points` samples is down-sampled for viewing: each
block of samples is shown by its smallest and its largest sample, at their
own times, so that the envelope, the peaks and the limits stay visible (a
2-minute run at 2048 Hz: blocks of 8, 512 points per second and series).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from ._io import atomic_path

__all__ = ["write_rrd", "read_rrd_scalars", "viewer_command", "envelope", "MAX_POINTS"]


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


#: Samples per series beyond which a run is down-sampled for viewing.
MAX_POINTS = 2**16


def envelope(values: np.ndarray, block: int) -> np.ndarray:
    """Indices of the smallest and the largest sample of each block of `block`
    samples, in time order (NaN samples are skipped; one index if they coincide)."""
    n = values.size
    if block <= 1 or n == 0:
        return np.arange(n)
    m = -(-n // block) * block
    padded = np.full(m, np.nan)
    padded[:n] = values
    blocks = padded.reshape(-1, block)
    valid = ~np.all(np.isnan(blocks), axis=1)
    safe = np.where(np.isnan(blocks), 0.0, blocks)
    lo = np.where(np.isnan(blocks), np.inf, safe).argmin(axis=1)
    hi = np.where(np.isnan(blocks), -np.inf, safe).argmax(axis=1)
    start = np.arange(blocks.shape[0]) * block
    idx = np.concatenate([(start + lo)[valid], (start + hi)[valid]])
    return np.unique(idx)


def write_rrd(path, recorded, *, shunt: float, force_sensitivity: float,
              max_points: int = MAX_POINTS) -> Path:
    """Log a recorded run to the .rrd file `path` (atomically).

    Parameters
    ----------
    path : path
    recorded : tmd.runs.RecordedRun
    shunt : float
        The shunt resistance [ohm], for the current.
    force_sensitivity : float
        [N/V], for the force.
    max_points : int
        A run of more samples is down-sampled to about this many points per
        series by :func:`envelope`.
    """
    import rerun as rr

    run = recorded.run
    path = Path(path)
    n = run.y.shape[0]
    if max_points < 2:
        raise ValueError(f"max_points must be at least 2, got {max_points!r}")
    block = 1 if n <= max_points else -(-2 * n // max_points)
    series = {
        "angles/theta1": run.y[:, 0], "angles/theta2": run.y[:, 1],
        "dac/dac1": run.dac[:, 0], "dac/dac2": run.dac[:, 1],
        "current": run.y[:, 2] / shunt,
        "force": run.y[:, 3] * force_sensitivity,
    }
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream("tmd", recording_id=recorded.path.stem)
        rec.save(str(tmp), default_blueprint=_blueprint())
        for entity, values in series.items():
            k = envelope(values, block)
            ns = np.round(k * (1e9 / run.sample_rate)).astype(np.int64).astype("timedelta64[ns]")
            rec.send_columns(entity, indexes=[rr.TimeColumn("time", duration=ns)],
                             columns=rr.Scalars.columns(scalars=values[k]))
        meta = {"run": str(recorded.path.name), "backend": recorded.backend,
                "recorded_at": recorded.recorded_at, "seed": recorded.seed,
                "aborted": run.aborted, "reason": run.reason, "valid": run.valid,
                "saturation": run.saturation, "timing": run.timing,
                "viewing_copy": ("every sample" if block == 1 else
                                 f"smallest and largest of every {block} samples; every sample "
                                 f"of every channel is in {recorded.path.name}"),
                "experiment": recorded.experiment,
                "controller": recorded.controller, "nonidealities": recorded.nonidealities,
                "tmd_version": recorded.tmd_version}
        rec.log("run", rr.TextDocument("```json\n" + json.dumps(meta, indent=1) + "\n```",
                                       media_type=rr.MediaType.MARKDOWN), static=True)
        rec.flush()
        rec.disconnect()
    return path


def read_rrd_scalars(path) -> dict:
    """The scalar series of an .rrd, by entity path, in time order."""
    import rerun.chunk as chunk

    out: dict[str, list] = {}
    for c in chunk.RrdReader(str(path)).stream():
        rb = c.to_record_batch()
        names = rb.schema.names
        if "Scalars:scalars" not in names or "time" not in names:
            continue
        order = np.asarray(rb.column("time")).astype(np.int64)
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
