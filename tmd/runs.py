"""Recorded runs: one HDF5 file per run, self-describing and checked on reading.

A run file holds the raw channels with their units, and as attributes the
experiment and controller settings, the backend, the seed, the
non-idealities, the SHA-256 of every parameter file and the package version::

    /theta1 /theta2 /u_shunt /force     measured inputs      (rad, V)
    /dac1 /dac2                         outputs written      (V)
    /exc1 /exc2                         excitation added     (V)
    /current1 /current2                 motor currents       (A; NaN on the real rig)

Files are written to a temporary name and renamed, and contain no time
stamps: the same run gives the same bytes. Reading checks the schema: a
truncated, corrupt or foreign file raises :class:`RunFileError` naming it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import h5py
import numpy as np

from ._io import atomic_path
from .ebox import Run

__all__ = ["RunFileError", "RecordedRun", "save_run", "load_run", "param_hashes"]

SCHEMA = "tmd-run"
SCHEMA_VERSION = 1
_CHANNELS = {
    "theta1": ("y", 0, "rad"), "theta2": ("y", 1, "rad"),
    "u_shunt": ("y", 2, "V"), "force": ("y", 3, "V"),
    "dac1": ("dac", 0, "V"), "dac2": ("dac", 1, "V"),
    "exc1": ("excitation", 0, "V"), "exc2": ("excitation", 1, "V"),
    "current1": ("current", 0, "A"), "current2": ("current", 1, "A"),
}
_ATTRS = ("schema", "schema_version", "tmd_version", "backend", "seed", "sample_rate", "aborted",
          "reason", "experiment", "controller", "nonidealities", "params_sha256")


class RunFileError(ValueError):
    """A run file cannot be read or written, or is not a run of this schema."""


@dataclasses.dataclass
class RecordedRun:
    """A run read back from its file, with its metadata."""

    path: Path
    run: Run
    experiment: dict
    controller: dict
    backend: str
    seed: int | None
    nonidealities: dict
    params_sha256: dict
    tmd_version: str


def param_hashes(params) -> dict:
    """SHA-256 of each parameter file, by file name."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in params.files}


def save_run(path, run: Run, *, experiment: dict, controller: dict, backend: str, seed,
             params, nonidealities: dict | None = None, rrd: bool = False) -> Path:
    """Write `run` to `path` atomically; returns the path.

    With `rrd`, the run is also logged for the Rerun viewer, to the same name
    with the suffix .rrd (see :mod:`tmd.rerun_log`).

    Raises
    ------
    RunFileError
        If the folder does not exist or cannot be written, or the disk is
        full; no partial file is left behind.
    """
    from . import __version__

    path = Path(path)
    if not path.parent.is_dir():
        raise RunFileError(f"cannot write {path}: folder {path.parent} does not exist")
    try:
        with atomic_path(path) as tmp, h5py.File(tmp, "w", track_order=False) as f:
            for name, (field, col, unit) in _CHANNELS.items():
                data = np.ascontiguousarray(getattr(run, field)[:, col], dtype=np.float64)
                d = f.create_dataset(name, data=data, track_times=False)
                d.attrs["unit"] = unit
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["tmd_version"] = __version__
            f.attrs["backend"] = backend
            f.attrs["seed"] = -1 if seed is None else int(seed)
            f.attrs["sample_rate"] = float(run.sample_rate)
            f.attrs["aborted"] = bool(run.aborted)
            f.attrs["reason"] = run.reason
            f.attrs["experiment"] = json.dumps(experiment, sort_keys=True)
            f.attrs["controller"] = json.dumps(controller, sort_keys=True)
            f.attrs["nonidealities"] = json.dumps(nonidealities or {}, sort_keys=True)
            f.attrs["params_sha256"] = json.dumps(param_hashes(params), sort_keys=True)
            f.attrs["valid"] = bool(run.valid)
            f.attrs["timing"] = json.dumps(run.timing, sort_keys=True)
    except OSError as exc:
        raise RunFileError(f"cannot write {path}: {exc}") from None
    if rrd:
        from .rerun_log import write_rrd

        write_rrd(path.with_suffix(".rrd"), load_run(path), shunt=params.actuators.shunt,
                  force_sensitivity=params.actuators.force_sensitivity)
    return path


def load_run(path) -> RecordedRun:
    """Read a run file, checking its schema.

    Raises
    ------
    RunFileError
        If the file is missing, truncated, not HDF5, of another schema or
        version, or lacks a channel or attribute.
    """
    path = Path(path)
    if not path.is_file():
        raise RunFileError(f"{path}: no such run file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise RunFileError(f"{path}: not a readable HDF5 file (truncated or corrupt?): {exc}") from None
    with f:
        missing = [a for a in _ATTRS if a not in f.attrs]
        if f.attrs.get("schema") != SCHEMA:
            raise RunFileError(f"{path}: not a tmd run file (schema {f.attrs.get('schema')!r})")
        version = f.attrs.get("schema_version")
        if version != SCHEMA_VERSION:
            raise RunFileError(f"{path}: run schema version {version}, this tmd reads version "
                               f"{SCHEMA_VERSION}")
        if missing:
            raise RunFileError(f"{path}: attributes missing: {missing}")
        arrays = {}
        try:
            for name in _CHANNELS:
                if name not in f:
                    raise RunFileError(f"{path}: channel {name!r} is missing")
                arrays[name] = f[name][()]
        except (OSError, KeyError) as exc:
            raise RunFileError(f"{path}: cannot read the channels (corrupt?): {exc}") from None
        lengths = {a.shape for a in arrays.values()}
        if len(lengths) != 1 or len(next(iter(lengths))) != 1:
            raise RunFileError(f"{path}: channels of different shapes {sorted(lengths)}")
        a = dict(f.attrs)
    try:
        meta = {k: json.loads(a[k]) for k in ("experiment", "controller", "nonidealities",
                                              "params_sha256")}
    except (TypeError, json.JSONDecodeError) as exc:
        raise RunFileError(f"{path}: metadata is not valid JSON: {exc}") from None

    def stack(*names):
        return np.column_stack([arrays[n] for n in names])

    run = Run(float(a["sample_rate"]), stack("theta1", "theta2", "u_shunt", "force"),
              stack("dac1", "dac2"), stack("exc1", "exc2"), stack("current1", "current2"),
              bool(a["aborted"]), str(a["reason"]), json.loads(a.get("timing", "{}")),
              bool(a.get("valid", True)))
    seed = int(a["seed"])
    return RecordedRun(path, run, meta["experiment"], meta["controller"], str(a["backend"]),
                       None if seed < 0 else seed, meta["nonidealities"], meta["params_sha256"],
                       str(a["tmd_version"]))
