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

- :func:`save_run` -- write a run and its settings to a run file, atomically;
- :func:`load_run` -- read a run file, checking its schema, as a :class:`RecordedRun`;
- :class:`RecordedRun` -- a run read back from its file, with its metadata;
- :func:`param_hashes` -- the SHA-256 of each parameter file, by file name;
- :exc:`RunFileError` -- a run file cannot be read or written, or is not a run of this
  schema.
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
from .errors import TmdError
from .files import plain
from .limits import MAX_RUN_SAMPLES as _MAX_SAMPLES

__all__ = ["RunFileError", "RecordedRun", "save_run", "load_run", "param_hashes"]

SCHEMA = "tmd-run"
SCHEMA_VERSION = 2
# the converter whose whole counts a channel may hold (stored as integers), by channel
_CONVERTERS = {"theta1": "encoder", "theta2": "encoder", "u_shunt": "adc", "force": "adc",
               "dac1": "dac", "dac2": "dac"}
# name -> (Run field, column, unit, converter whose counts it may hold): Run's channels
_CHANNELS = {name: (*where, _CONVERTERS.get(name)) for name, where in Run.CHANNELS.items()}
_ATTRS = ("schema", "schema_version", "tmd_version", "backend", "recorded_at", "seed",
          "sample_rate", "aborted", "reason", "valid", "timing", "saturation", "experiment",
          "controller", "nonidealities", "params_sha256")
_CHUNK = 2**16  # samples per chunk
_IF_EXISTS = ("error", "replace", "number")


class RunFileError(TmdError, ValueError):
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

    def __repr__(self) -> str:
        return (f"RecordedRun({self.path.name}: {self.experiment.get('name', '?')} on "
                f"{self.backend}, seed {self.seed}, {self.run!r}"
                f"{', recorded ' + self.recorded_at if self.recorded_at else ''})")


def param_hashes(params) -> dict:
    """SHA-256 of each parameter file, by file name.

    Parameters
    ----------
    params : RigParams

    Returns
    -------
    dict
        File name -> hex digest.
    """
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


def _image(run: Run, params, attrs: dict) -> bytes:
    """The run file's bytes, made in memory (HDF5's core driver): the file is then
    written with plain writes, so that a full disk is one error and no partial file."""
    with h5py.File(f"run-{id(run)}.h5", "w", driver="core", backing_store=False,
                   track_order=False) as f:
        _write(f, run, _scales(params))
        for key, value in attrs.items():
            if isinstance(value, dict):  # strict JSON: what is not finite is null
                value = json.dumps(plain(value), sort_keys=True, allow_nan=False)
            f.attrs[key] = value
        f.flush()
        return f.id.get_file_image()


def save_run(path, run: Run, *, experiment: dict, controller: dict, backend: str, seed,
             params, nonidealities: dict | None = None, if_exists: str = "error",
             timestamp: bool = True) -> Path:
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
    if_exists : {"error", "replace", "number"}
        If `path` exists: raise (the default),
        replace it, or write the next free name ``<stem>-2.h5``, ``<stem>-3.h5``...
        A recording is never replaced by another without "replace".
    timestamp : bool
        Store when the run was recorded (``run.recorded_at``, else now; ISO
        8601, UTC). Without it the same run gives the same bytes.

    Returns
    -------
    Path
        The path written (with ``if_exists="number"``, the free name taken).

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
    image = _image(run, params, {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "tmd_version": __version__,
        "backend": backend, "recorded_at": recorded_at, "seed": -1 if seed is None else int(seed),
        "sample_rate": float(run.sample_rate), "aborted": bool(run.aborted),
        "reason": run.reason, "valid": bool(run.valid), "experiment": experiment,
        "controller": controller, "nonidealities": nonidealities or {},
        "params_sha256": param_hashes(params), "timing": run.timing,
        "saturation": run.saturation})
    tmp = None
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name[:96]}.", suffix=".tmp")
        tmp = Path(name)
        try:
            view = memoryview(image)
            while view:  # a full disk is an OSError here, never a crash inside HDF5
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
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
    except OSError as exc:  # named by the user's path, not the temporary file's
        raise RunFileError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    # an .rrd left by the run this one replaced would show the old data; the viewing
    # copy of this one is made from the file (tmd.rerun_log.view_copy, tmd.recording)
    path.with_suffix(".rrd").unlink(missing_ok=True)
    return path


#: The longest run a file may hold [samples per channel]: 2**24, 2.3 hours at 2048 Hz
#: (:data:`tmd.limits.MAX_RUN_SAMPLES`; no command records a longer one). Ten channels
#: of it decode to 1.3 GB.
MAX_RUN_SAMPLES = _MAX_SAMPLES
#: gzip (deflate) packs at most about 1032 bytes into one: a channel that claims more
#: samples than 1100 times its stored bytes (plus 1 MiB) is a crafted or broken file.
MAX_PACKING = 1100
_PACKING_SLACK = 2**20
#: The largest chunk a channel may declare [bytes]: one chunk is decompressed whole.
MAX_CHUNK_BYTES = 2**24
#: The largest attribute a run file may hold [bytes] (its metadata is a few kB).
MAX_ATTR_BYTES = 2**20
#: How deep the run's metadata (JSON) may nest: the writer's is at most 4 deep.
MAX_META_DEPTH = 32
#: The sample rates a run file may state [Hz] (tmd.params.PLAUSIBLE_KEYS for the E-box).
SAMPLE_RATES = (10.0, 1e5)
#: The filters a channel may be stored with: those the writer uses, built into HDF5
#: (deflate 1, shuffle 2, Fletcher-32 3). Any other would load a plugin.
_FILTERS = {1: "deflate", 2: "shuffle", 3: "fletcher32"}
_STRING_ATTRS = ("schema", "tmd_version", "backend", "recorded_at", "reason")
_JSON_ATTRS = ("experiment", "controller", "nonidealities", "params_sha256", "timing",
               "saturation")


def _attr(path: Path, f, name: str):
    """The root attribute `name`, checked to be a scalar of bounded size before it is
    read; a string as str."""
    try:
        aid = f.attrs.get_id(name)
        if aid.shape not in ((), None):
            raise RunFileError(f"{path}: attribute {name!r} is an array of shape {aid.shape}, "
                               f"not a single value")
        if aid.get_storage_size() > MAX_ATTR_BYTES:
            raise RunFileError(f"{path}: attribute {name!r} holds {aid.get_storage_size()} "
                               f"bytes, more than the {MAX_ATTR_BYTES} a run's metadata may")
        value = f.attrs[name]
    except (OSError, TypeError, ValueError) as exc:
        raise RunFileError(f"{path}: attribute {name!r} cannot be read (corrupt?): {exc}") \
            from None
    if isinstance(value, bytes):
        try:
            value = value.decode()
        except UnicodeDecodeError:
            raise RunFileError(f"{path}: attribute {name!r} is not UTF-8 text") from None
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    return value


def _shown(v) -> str:
    """A value of a file's attribute as a message shows it: short, plain."""
    if _number(v):
        v = v.item() if hasattr(v, "item") else v
    return f"{v!r:.80}"


def _number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_))


def _check_attrs(path: Path, attrs: dict) -> None:
    """The attributes a run is built from, of the right type and range."""
    for key in _STRING_ATTRS + _JSON_ATTRS:
        if not isinstance(attrs[key], str):
            raise RunFileError(f"{path}: attribute {key!r} is not text: {attrs[key]!r:.80}")
    fs = attrs["sample_rate"]
    if not (_number(fs) and SAMPLE_RATES[0] <= float(fs) <= SAMPLE_RATES[1]):
        raise RunFileError(f"{path}: the sample rate {fs!r} is not a number within "
                           f"[{SAMPLE_RATES[0]:g}, {SAMPLE_RATES[1]:g}] Hz")
    seed = attrs["seed"]
    if not (_number(seed) and np.isfinite(float(seed)) and float(seed).is_integer()
            and -1 <= float(seed) < 2**63):
        raise RunFileError(f"{path}: the seed {seed!r} is not an integer from -1 (none) to "
                           f"2**63 - 1")
    for key in ("aborted", "valid"):
        if not isinstance(attrs[key], (bool, np.bool_)):
            raise RunFileError(f"{path}: attribute {key!r} is not true or false: {attrs[key]!r}")


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def _depth(obj, limit: int, depth: int = 1) -> int:
    if depth > limit:
        return depth
    children = obj.values() if isinstance(obj, dict) else obj if isinstance(obj, list) else ()
    return max((_depth(c, limit, depth + 1) for c in children), default=depth)


def _finite(obj) -> bool:
    if isinstance(obj, float):
        return np.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    return True


def _metadata(path: Path, attrs: dict) -> dict:
    """The run's JSON metadata: each an object, strict JSON (no NaN or Infinity),
    nested at most :data:`MAX_META_DEPTH` deep, with the settings an analysis reads
    (``nperseg``, ``bandwidth_hz``) of the right type."""
    meta = {}
    for key in _JSON_ATTRS:
        try:
            value = json.loads(attrs[key], parse_constant=_refuse_constant)
        except RecursionError:
            raise RunFileError(f"{path}: metadata {key!r} is nested too deeply") from None
        except ValueError as exc:  # JSONDecodeError, NaN or Infinity, a 5000-digit integer
            raise RunFileError(f"{path}: metadata {key!r} is not valid JSON: {exc}") from None
        if not isinstance(value, dict):
            raise RunFileError(f"{path}: metadata {key!r} is not an object but "
                               f"{type(value).__name__}: {value!r:.80}")
        if _depth(value, MAX_META_DEPTH) > MAX_META_DEPTH:
            raise RunFileError(f"{path}: metadata {key!r} nests more than {MAX_META_DEPTH} deep")
        if not _finite(value):
            raise RunFileError(f"{path}: metadata {key!r} holds a number that is not finite")
        meta[key] = value
    exp = meta["experiment"]
    if "nperseg" in exp:
        v = exp["nperseg"]
        if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= MAX_RUN_SAMPLES:
            raise RunFileError(f"{path}: the experiment's nperseg {v!r} is not a segment length "
                               f"(an integer from 2 to {MAX_RUN_SAMPLES})")
    if exp.get("bandwidth_hz") is not None:
        v = exp["bandwidth_hz"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise RunFileError(f"{path}: the experiment's bandwidth_hz {v!r} is not a positive "
                               f"number of Hz (or null: white)")
    for key, value in meta["params_sha256"].items():
        if not isinstance(value, str):
            raise RunFileError(f"{path}: params_sha256 of {key!r} is not text: {value!r:.80}")
    return meta


def _check_storage(path: Path, name: str, d) -> None:
    """A channel stored in this file, by filters HDF5 has built in, in chunks of
    bounded size: no external raw storage, no virtual dataset, no plugin. Checked
    before a byte of it is read (a run file is data, never a path to other files)."""
    import h5py

    dcpl = d.id.get_create_plist()
    layout = dcpl.get_layout()
    if layout == h5py.h5d.VIRTUAL or d.is_virtual:
        raise RunFileError(f"{path}: channel {name!r} is a virtual dataset (it maps other "
                           f"files); a run file holds its own data")
    if dcpl.get_external_count() > 0:
        raise RunFileError(f"{path}: channel {name!r} keeps its data in external files; a "
                           f"run file holds its own data")
    for i in range(dcpl.get_nfilters()):
        code = dcpl.get_filter(i)[0]
        if code not in _FILTERS:
            raise RunFileError(f"{path}: channel {name!r} is stored with filter {code}, not "
                               f"one of HDF5's built-in {sorted(_FILTERS.values())}")
    if d.chunks is not None:
        chunk = int(np.prod(d.chunks)) * d.dtype.itemsize
        if chunk > MAX_CHUNK_BYTES:
            raise RunFileError(f"{path}: channel {name!r} declares chunks of {chunk} bytes, "
                               f"more than {MAX_CHUNK_BYTES}")


def _check_channels(path: Path, f) -> int:
    """Every channel a 1-D numeric dataset of this file, of one length up to
    :data:`MAX_RUN_SAMPLES`, its size consistent with the bytes the file stores for
    it, and all of them, decoded, within memory; checked before anything is read.
    Returns the length."""
    import h5py

    from .limits import LimitError, check_memory

    lengths = {}
    for name in _CHANNELS:
        link = f.get(name, getlink=True)
        if link is None:
            raise RunFileError(f"{path}: channel {name!r} is missing")
        if not isinstance(link, h5py.HardLink):
            raise RunFileError(f"{path}: channel {name!r} is a {type(link).__name__} (to "
                               f"another place or file); a run file holds its own data")
        d = f[name]
        if not isinstance(d, h5py.Dataset) or d.dtype.kind not in "iuf" or d.shape is None \
                or len(d.shape) != 1:  # (an empty dataspace has no shape at all)
            raise RunFileError(f"{path}: channel {name!r} is not a 1-D numeric dataset "
                               f"({type(d).__name__}, shape {getattr(d, 'shape', None)})")
        _check_storage(path, name, d)
        n = d.shape[0]
        if n > MAX_RUN_SAMPLES:
            raise RunFileError(f"{path}: channel {name!r} claims {n} samples, more than the "
                               f"{MAX_RUN_SAMPLES} a run file may hold")
        stored = d.id.get_storage_size()
        if n * d.dtype.itemsize > MAX_PACKING * stored + _PACKING_SLACK:
            raise RunFileError(f"{path}: channel {name!r} claims {n} samples "
                               f"({n * d.dtype.itemsize} bytes) but the file stores {stored} "
                               f"bytes of it: crafted or broken")
        lengths[name] = n
    if len(set(lengths.values())) != 1:
        raise RunFileError(f"{path}: channels of different lengths {lengths}")
    try:
        check_memory(8 * len(_CHANNELS) * n, f"reading {path} ({n} samples a channel)")
    except LimitError as exc:
        raise RunFileError(str(exc)) from None
    return n


def _scale(path: Path, name: str, d):
    """(num, den, order) of a channel stored as counts, checked: both finite and
    positive."""
    scale = np.asarray(d.attrs["scale"])
    order = d.attrs.get("scale_order")
    order = order.decode() if isinstance(order, bytes) else order
    if (scale.shape != (2,) or scale.dtype.kind not in "iuf" or not np.all(np.isfinite(scale))
            or not np.all(scale > 0) or order not in ("div-mul", "mul-div")):
        raise RunFileError(f"{path}: channel {name!r} has a bad scale {scale.tolist()!r} "
                           f"or scale order {order!r} (two positive numbers, div-mul or "
                           f"mul-div)")
    return float(scale[0]), float(scale[1]), order


def load_run(path) -> RecordedRun:
    """Read a run file, checking its schema.

    A run file is data, never a path to other files: channels kept in external
    files, external or soft links, virtual datasets and filters that need a plugin
    are refused before a byte is read.

    Parameters
    ----------
    path : path
        The run file (.h5).

    Returns
    -------
    RecordedRun

    Raises
    ------
    RunFileError
        If the file is missing, not a regular file, truncated, not HDF5, of another
        schema or version, or lacks a channel or attribute; if an attribute is not a
        single value of its type, or the metadata is not strict JSON objects of
        bounded depth; if a channel is not a 1-D numeric dataset of this file, if the
        run holds no sample but is not marked aborted, if a channel claims more samples
        than :data:`MAX_RUN_SAMPLES` or than its stored bytes can hold
        (:data:`MAX_PACKING`), declares chunks above
        :data:`MAX_CHUNK_BYTES`, or would not fit in memory; if the sample rate is not
        a number within :data:`SAMPLE_RATES`. Sizes are checked before any channel is
        read.
    """
    import stat

    path = Path(path)
    try:
        st = os.stat(path)
    except OSError:
        raise RunFileError(f"{path}: no such run file") from None
    if not stat.S_ISREG(st.st_mode):
        raise RunFileError(f"{path}: not a regular file (a folder, device or FIFO is not a run)")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise RunFileError(f"{path}: not a readable HDF5 file (truncated or corrupt?): {exc}") from None
    with f:
        missing = [a for a in _ATTRS if a not in f.attrs]
        schema = _attr(path, f, "schema") if "schema" in f.attrs else None
        if schema != SCHEMA:
            raise RunFileError(f"{path}: not a tmd run file (schema {_shown(schema)})")
        version = _attr(path, f, "schema_version") if "schema_version" in f.attrs else None
        if not _number(version) or version != SCHEMA_VERSION:
            raise RunFileError(f"{path}: run schema version {_shown(version)}, this tmd reads "
                               f"version {SCHEMA_VERSION} (version 2 stores counts as integers, "
                               f"with the time of recording and the current limit): record it "
                               f"again")
        if missing:
            raise RunFileError(f"{path}: attributes missing: {missing}")
        a = {k: _attr(path, f, k) for k in _ATTRS}
        _check_attrs(path, a)
        meta = _metadata(path, a)
        n = _check_channels(path, f)
        if n == 0 and not a["aborted"]:
            raise RunFileError(f"{path}: the run holds no samples, and only a run stopped "
                               f"before its first sample (aborted) may")
        fields = {"y": np.empty((n, 4)), "dac": np.empty((n, 2)), "excitation": np.empty((n, 2)),
                  "current": np.empty((n, 2))}
        try:
            for name, (field, col, _, _) in _CHANNELS.items():
                d = f[name]
                values = d[()]
                fields[field][:, col] = (_decode(values, *_scale(path, name, d))
                                         if "scale" in d.attrs else values)
                del values
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise RunFileError(f"{path}: cannot read the channels (corrupt?): {exc}") from None

    recorded_at = a["recorded_at"]
    run = Run(float(a["sample_rate"]), fields["y"], fields["dac"], fields["excitation"],
              fields["current"], bool(a["aborted"]), a["reason"], meta["timing"],
              bool(a["valid"]), meta["saturation"], recorded_at)
    seed = int(a["seed"])
    return RecordedRun(path, run, meta["experiment"], meta["controller"], a["backend"],
                       None if seed < 0 else seed, meta["nonidealities"], meta["params_sha256"],
                       a["tmd_version"], recorded_at or None)
