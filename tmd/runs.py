"""Recorded runs: one HDF5 file per run, self-describing and checked on reading.

A run file holds the raw channels with their units, and as attributes the
experiment and controller settings, the backend, when the run was recorded,
the seed, the non-idealities, the share of samples at the current limit, the
timing, the SHA-256 of every parameter file and the package version::

    /theta1 /theta2 /u_shunt /force     measured inputs      (rad, V)
    /dac1 /dac2                         outputs written      (V)
    /exc1 /exc2                         excitation added     (V)
    /current1 /current2                 motor currents       (A; NaN on the real rig)

Storage (schema version 2): every channel is chunked, with the shuffle,
gzip and Fletcher-32 filters (lossless). A channel that holds whole counts of
its converter -- encoder counts, ADC and DAC counts at the driver's scales
(:mod:`tmd.ethercat`) -- is stored as integers, with the attributes
``scale = [num, den]`` and ``scale_order``: the value is ``counts / den * num``
(``"div-mul"``) or ``counts * num / den`` (``"mul-div"``), the very arithmetic
of the driver, so that the values read back are the values recorded. Other
channels (an ideal rig's, the excitation, the currents) are float64.

A recording is never replaced unless asked (`if_exists` of :func:`save_run`).
Files are written to a temporary name and renamed; with ``timestamp=False``
(the pipeline's copies) they hold no time, and the same run gives the same
bytes. Reading checks the schema: a truncated, corrupt, foreign or older file
raises :class:`RunFileError` naming it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from .ebox import Run

__all__ = ["RunFileError", "RecordedRun", "save_run", "load_run", "param_hashes"]

SCHEMA = "tmd-run"
SCHEMA_VERSION = 2
# name -> (Run field, column, unit, converter whose counts it may hold)
_CHANNELS = {
    "theta1": ("y", 0, "rad", "encoder"), "theta2": ("y", 1, "rad", "encoder"),
    "u_shunt": ("y", 2, "V", "adc"), "force": ("y", 3, "V", "adc"),
    "dac1": ("dac", 0, "V", "dac"), "dac2": ("dac", 1, "V", "dac"),
    "exc1": ("excitation", 0, "V", None), "exc2": ("excitation", 1, "V", None),
    "current1": ("current", 0, "A", None), "current2": ("current", 1, "A", None),
}
_ATTRS = ("schema", "schema_version", "tmd_version", "backend", "recorded_at", "seed",
          "sample_rate", "aborted", "reason", "valid", "timing", "saturation", "experiment",
          "controller", "nonidealities", "params_sha256")
_CHUNK = 2**16  # samples per chunk
_IF_EXISTS = ("error", "replace", "number")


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
    recorded_at: str | None = None  # ISO 8601, UTC; None when left out


def param_hashes(params) -> dict:
    """SHA-256 of each parameter file, by file name."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in params.files}


def _scales(params) -> dict:
    """Converter -> (num, den): one count is num / den of the unit, at the driver's scale."""
    from .ethercat import ADC_FULL_SCALE, DAC_FULL_SCALE

    return {"encoder": (2 * np.pi, float(params.rig.encoder_counts)),
            "adc": (float(params.ebox.adc_range), float(ADC_FULL_SCALE)),
            "dac": (float(params.ebox.dac_range), float(DAC_FULL_SCALE))}


def _decode(counts, num, den, order):
    c = np.asarray(counts, dtype=np.float64)
    return c * num / den if order == "mul-div" else c / den * num


def _encode(x, num, den):
    """`x` as integer counts that decode to exactly `x`, or None (then it stays float)."""
    if x.size == 0 or not np.all(np.isfinite(x)):
        return None
    c = np.rint(x / num * den)
    top = float(np.max(np.abs(c)))
    if top >= 2**31:
        return None
    counts = c.astype(np.int16 if top < 2**15 else np.int32)
    for order in ("div-mul", "mul-div"):
        if np.array_equal(_decode(counts, num, den, order), x):
            return counts, order
    return None


def _write(f, run, scales) -> None:
    for name, (field, col, unit, converter) in _CHANNELS.items():
        data = np.ascontiguousarray(getattr(run, field)[:, col], dtype=np.float64)
        coded = _encode(data, *scales[converter]) if converter else None
        values = data if coded is None else coded[0]
        filters = (dict(chunks=(min(values.size, _CHUNK),), shuffle=True, compression="gzip",
                        compression_opts=4, fletcher32=True) if values.size else {})
        d = f.create_dataset(name, data=values, track_times=False, **filters)
        d.attrs["unit"] = unit
        if coded is not None:
            d.attrs["scale"] = np.array(scales[converter], dtype=np.float64)
            d.attrs["scale_order"] = coded[1]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _free(path: Path) -> bool:
    """Neither the run file nor a viewing copy of that name exists (an .rrd without
    its .h5 is another run's copy, and is not shown beside a new run)."""
    return not path.exists() and not path.with_suffix(".rrd").exists()


def _publish(tmp: Path, path: Path, replace: bool) -> None:
    """Rename `tmp` to `path`; unless `replace`, fail with FileExistsError if it exists."""
    if replace:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)  # atomic, and never over an existing file
    except FileExistsError:
        raise
    except OSError:  # a file system without hard links: reserve the name, then rename
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def save_run(path, run: Run, *, experiment: dict, controller: dict, backend: str, seed,
             params, nonidealities: dict | None = None, rrd: bool = False,
             if_exists: str = "error", timestamp: bool = True) -> Path:
    """Write `run` to `path` atomically; returns the path written.

    Parameters
    ----------
    path : path
        The run file (.h5).
    run : tmd.ebox.Run
    experiment, controller : dict
        Settings, stored as JSON.
    backend : str
        What ran it (``"virtual:tmd"``, ``"ebox:eth0"``...).
    seed : int or None
    params : RigParams
        Hashed into the file; its converters' scales store the counts.
    nonidealities : dict, optional
    rrd : bool
        Also log the run for the Rerun viewer, to the same name with the
        suffix .rrd (a viewing copy, see :mod:`tmd.rerun_log`).
    if_exists : {"error", "replace", "number"}
        If `path` (or, with `rrd`, its .rrd) exists: raise (the default),
        replace it, or write the next free name ``<stem>-2.h5``, ``<stem>-3.h5``...
        A recording is never replaced by another without "replace".
    timestamp : bool
        Store when the run was recorded (``run.recorded_at``, else now; ISO
        8601, UTC). Without it the same run gives the same bytes.

    Raises
    ------
    RunFileError
        If the file exists (``if_exists="error"``), the folder does not exist
        or cannot be written, or the disk is full; no partial file is left
        behind.
    """
    from . import __version__

    path = Path(path)
    if if_exists not in _IF_EXISTS:
        raise RunFileError(f"if_exists must be one of {_IF_EXISTS}, got {if_exists!r}")
    if not path.parent.is_dir():
        raise RunFileError(f"cannot write {path}: folder {path.parent} does not exist")
    if if_exists == "error" and not _free(path):
        raise RunFileError(f"{path} exists: a recorded run is not replaced unless asked "
                           f"(if_exists='replace', --overwrite)")
    recorded_at = ""
    if timestamp:
        recorded_at = run.recorded_at or time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime())
    tmp = None
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        tmp = Path(name)
        with h5py.File(tmp, "w", track_order=False) as f:
            _write(f, run, _scales(params))
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["tmd_version"] = __version__
            f.attrs["backend"] = backend
            f.attrs["recorded_at"] = recorded_at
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
            f.attrs["saturation"] = json.dumps(run.saturation, sort_keys=True)
        os.chmod(tmp, 0o666 & ~_umask())
        if if_exists == "number":
            base = path  # NAME, NAME-2, NAME-3...: every candidate from the first name
            candidates = itertools.chain([base], (base.with_name(f"{base.stem}-{i}{base.suffix}")
                                                  for i in itertools.count(2)))
            for path in candidates:
                if not _free(path):
                    continue
                try:
                    _publish(tmp, path, replace=False)
                    break
                except FileExistsError:
                    continue
        else:
            try:
                _publish(tmp, path, replace=if_exists == "replace")
            except FileExistsError:
                raise RunFileError(f"{path} exists: a recorded run is not replaced unless asked "
                                   f"(if_exists='replace', --overwrite)") from None
    except OSError as exc:
        raise RunFileError(f"cannot write {path}: {exc}") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    if not rrd:  # an .rrd left by the run this one replaced would show the old data
        path.with_suffix(".rrd").unlink(missing_ok=True)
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
                               f"{SCHEMA_VERSION} (version 2 stores counts as integers, with "
                               f"the time of recording and the current limit): record it again")
        if missing:
            raise RunFileError(f"{path}: attributes missing: {missing}")
        arrays = {}
        try:
            for name in _CHANNELS:
                if name not in f:
                    raise RunFileError(f"{path}: channel {name!r} is missing")
                d = f[name]
                arrays[name] = (_decode(d[()], *d.attrs["scale"], str(d.attrs["scale_order"]))
                                if "scale" in d.attrs else np.asarray(d[()], dtype=np.float64))
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise RunFileError(f"{path}: cannot read the channels (corrupt?): {exc}") from None
        lengths = {a.shape for a in arrays.values()}
        if len(lengths) != 1 or len(next(iter(lengths))) != 1:
            raise RunFileError(f"{path}: channels of different shapes {sorted(lengths)}")
        a = dict(f.attrs)
    try:
        meta = {k: json.loads(a[k]) for k in ("experiment", "controller", "nonidealities",
                                              "params_sha256", "timing", "saturation")}
    except (TypeError, json.JSONDecodeError) as exc:
        raise RunFileError(f"{path}: metadata is not valid JSON: {exc}") from None

    def stack(*names):
        return np.column_stack([arrays[n] for n in names])

    recorded_at = str(a["recorded_at"])
    run = Run(float(a["sample_rate"]), stack("theta1", "theta2", "u_shunt", "force"),
              stack("dac1", "dac2"), stack("exc1", "exc2"), stack("current1", "current2"),
              bool(a["aborted"]), str(a["reason"]), meta["timing"], bool(a["valid"]),
              meta["saturation"], recorded_at)
    seed = int(a["seed"])
    return RecordedRun(path, run, meta["experiment"], meta["controller"], str(a["backend"]),
                       None if seed < 0 else seed, meta["nonidealities"], meta["params_sha256"],
                       str(a["tmd_version"]), recorded_at or None)
