"""Physical parameters of a rig, loaded and validated from TOML files.

A parameter directory holds one file per part of the rig::

    pato.toml       the two-inertia PATO setup
    payload.toml    the payload (second-order) and its PD controller
    tmd.toml        the tuned-mass-damper configuration
    actuators.toml  amplifiers, motor, shunt and force sensor
    ebox.toml       the data-acquisition box
    rig.toml        the (virtual) rig's non-idealities

Each entry is a table with ``value``, ``unit`` and ``section`` (where the value
comes from) and an optional ``note``::

    [I1]
    value = 4.71e-6
    unit = "kg m^2"
    section = "2.1.3"

Values are SI. Loading checks every file against :data:`SCHEMA`: a missing key,
a wrong type, a wrong unit, NaN or inf, or a non-positive inertia, stiffness or
rate raises :class:`ParamsError` naming the file, the key and the value. Every
value whose unit :data:`PLAUSIBLE` lists must lie in that unit's plausible range
(a bench-top rig's to a large machine's, :data:`PLAUSIBLE_KEYS` for single keys):
an inertia of 1e-300 or 1e300 kg m^2 is a typing error, and the message names the
range. Besides the schema's keys a file may hold only those of :data:`OPTIONAL`
(masses, radii, the parts of an inertia); any other key is refused, naming the
keys the file may hold. A file must be a regular UTF-8 TOML file of at most
:data:`MAX_FILE_BYTES`.

The values must also make a rig this toolkit can serve: each mechanical mode
(:func:`check_modes`, the anti-resonance sqrt(k_rod / I2) and the resonances) lies
between :data:`MODE_BAND` [0] and the E-box's Nyquist frequency. A value in another
unit is caught there, and the message names the units it may have been typed in: I2 =
25.1 puts the TMD's anti-resonance at 0.0162 Hz; read as g cm^2 (2.51e-6 kg m^2) at 51.2 Hz.

Loading:

- :func:`load_params` -- load and validate every parameter file of a folder (default
  :data:`DEFAULT_DIR`) as a :class:`RigParams`;
- :data:`DEFAULT_DIR` -- the PATO rig's parameter folder, shipped with the package;
- :class:`RigParams` -- all parameter files of one folder, one :class:`ParamSet` per file;
- :class:`ParamSet` -- the validated contents of one file, a :class:`Quantity` per key;
- :class:`Quantity` -- one parameter: its value [SI], unit, the thesis section and a note;
- :exc:`ParamsError` -- a parameter file is missing, unreadable or fails validation.

The rules a rig's files are checked against:

- :data:`SCHEMA` -- the required keys of each file: key -> (unit, constraint, type);
- :data:`OPTIONAL` -- the keys a file may hold besides: what a value was derived from;
- :data:`PLAUSIBLE` -- the plausible range [lo, hi] of a value, by unit;
- :data:`PLAUSIBLE_KEYS` -- narrower ranges for single keys, (file, key) -> [lo, hi];
- :func:`plausible_range` -- the plausible [lo, hi] of a value of a unit (of a key in a
  file), or None;
- :data:`MODE_BAND` -- the band the rig's mechanical modes must lie in [Hz];
- :func:`check_modes` -- refuse a rig whose modes do not all lie in that band, up to the
  E-box's Nyquist frequency;
- :data:`MAX_FILE_BYTES` -- the largest parameter file read [bytes].
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path

from .errors import TmdError

__all__ = ["ParamsError", "Quantity", "ParamSet", "RigParams", "SCHEMA", "OPTIONAL",
           "PLAUSIBLE", "PLAUSIBLE_KEYS", "MODE_BAND", "MAX_FILE_BYTES", "plausible_range",
           "check_modes", "load_params", "DEFAULT_DIR"]

def _packaged_params() -> Path:
    """The PATO rig's parameter files shipped with the package (``tmd.pato_params``, the
    repository's data/params), found with importlib.resources; from a source tree that
    was not installed, that folder itself."""
    from importlib.resources import files

    try:
        return Path(str(files("tmd.pato_params")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "data" / "params"


#: Default parameter directory: the PATO parameters, from any working directory.
DEFAULT_DIR = _packaged_params()

# Constraint names: "positive" (> 0), "nonnegative" (>= 0), "finite".
_INERTIA = ("kg m^2", "positive", float)
_STIFFNESS = ("N m/rad", "positive", float)
_DAMPING = ("N m s/rad", "nonnegative", float)

#: Required keys per file: key -> (unit, constraint, type).
SCHEMA: dict[str, dict[str, tuple[str, str, type]]] = {
    "pato": {"I1": _INERTIA, "I2": _INERTIA, "k_rod": _STIFFNESS, "d2": _DAMPING},
    "payload": {
        "I1": _INERTIA,
        "f0": ("Hz", "positive", float),
        "zeta": ("1", "nonnegative", float),
        "K1": ("V/rad", "finite", float),
        "D1": ("V s/rad", "finite", float),
        "leadlag_pole": ("Hz", "positive", float),
    },
    "tmd": {
        "I1": _INERTIA,
        "I2": _INERTIA,
        "k1": _STIFFNESS,
        "d1": _DAMPING,
        "k_rod": _STIFFNESS,
        "d2": _DAMPING,
    },
    "actuators": {
        "ampl": ("A/V", "positive", float),
        "Ke": ("N m/A", "positive", float),
        "shunt": ("ohm", "positive", float),
        "force_sensitivity": ("N/V", "positive", float),
    },
    "ebox": {
        "sample_rate": ("Hz", "positive", float),
        "adc_range": ("V", "positive", float),
        "adc_bits": ("bit", "positive", int),
        "dac_range": ("V", "positive", float),
    },
    "rig": {
        "encoder_counts": ("counts/rev", "positive", int),
        "current_limit": ("A", "positive", float),
        "shunt_noise": ("V", "nonnegative", float),
        "force_noise": ("V", "nonnegative", float),
        "force_radius": ("m", "positive", float),
        "force_ac_coupling": ("Hz", "positive", float),
        "bearing_resonance": ("Hz", "positive", float),
        "bearing_damping": ("1", "positive", float),
        "encoder_resonance": ("Hz", "positive", float),
        "encoder_damping": ("1", "positive", float),
        "actuator_zero": ("Hz", "positive", float),
    },
}

_MASS = ("kg", "positive", float)
_RADIUS = ("m", "positive", float)
#: Keys a file may hold beside :data:`SCHEMA`'s: what a value was derived from.
OPTIONAL: dict[str, dict[str, tuple[str, str, type]]] = {
    "pato": {"m": _MASS, "r": _RADIUS},
    "payload": {"I1_geometric": _INERTIA, "I1_effective": _INERTIA, "m1": _MASS,
                "r1": _RADIUS},
    "tmd": {"m2": _MASS, "r2": _RADIUS},
    "actuators": {"I_motor": _INERTIA, "I_encoder": _INERTIA},
    "ebox": {},
    "rig": {},
}

#: The largest parameter file read [bytes]; the PATO rig's are about 2 kB.
MAX_FILE_BYTES = 2**18
#: The band the rig's mechanical modes must lie in [Hz], up to the E-box's Nyquist
#: frequency: below 0.1 Hz no record of this toolkit resolves a mode, and the
#: thesis's method needs its modes sampled.
MODE_BAND = (0.1, None)

# Units whose values must be positive wherever they appear (optional keys too).
_POSITIVE_UNITS = {"kg m^2", "N m/rad", "kg", "m", "Hz"}

#: The plausible range [lo, hi] of a value, by unit, wherever the unit appears: wide
#: enough for any rig from a gram-scale rotor to a machine-tool axis, narrow enough to
#: catch a wrong exponent. A value outside is refused, naming the range.
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "kg m^2": (1e-10, 1e3),      # inertia
    "kg": (1e-6, 1e4),           # mass
    "m": (1e-6, 10.0),           # radius
    "N m/rad": (1e-6, 1e7),      # torsional stiffness
    "N m s/rad": (0.0, 1e4),     # torsional damping
    "Hz": (1e-3, 1e6),           # frequencies (resonances, poles, couplings)
    "1": (0.0, 10.0),            # damping ratios
    "V/rad": (-1e6, 1e6),        # controller gains
    "V s/rad": (-1e4, 1e4),
    "A/V": (1e-4, 1e3),          # amplifier transconductance
    "N m/A": (1e-5, 1e3),        # torque constant
    "ohm": (1e-5, 1e6),          # shunt
    "N/V": (1e-4, 1e6),          # force-sensor sensitivity
    "V": (0.0, 1e3),             # converter ranges, noise levels
    "A": (1e-4, 1e4),            # current limit
    "bit": (1, 32),              # converter resolution
    "counts/rev": (1, 2**31 - 1),  # encoder counts (int32 on the E/BOX)
}
#: Narrower ranges for single keys, (file, key) -> [lo, hi].
PLAUSIBLE_KEYS: dict[tuple[str, str], tuple[float, float]] = {
    ("ebox", "sample_rate"): (10.0, 1e5),  # a control loop's rate [Hz]
    ("ebox", "adc_range"): (1e-3, 1e3),  # a converter's full scale [V] (not a noise level)
    ("ebox", "dac_range"): (1e-3, 1e3),
}

#: Other units a value may have been typed in, by the SI unit: (name, factor to SI).
#: A mode out of band that one of them brings into band names it.
_OTHER_UNITS = {
    "kg m^2": (("g cm^2", 1e-7), ("kg cm^2", 1e-4), ("g mm^2", 1e-9), ("kg mm^2", 1e-6)),
    "N m/rad": (("N mm/rad", 1e-3), ("N cm/rad", 1e-2), ("N m/deg", 180 / math.pi)),
    "Hz": (("rad/s", 1 / (2 * math.pi)), ("kHz", 1e3)),
}


class ParamsError(TmdError, ValueError):
    """A parameter file is missing, unreadable or fails validation."""


@dataclasses.dataclass(frozen=True)
class Quantity:
    """One parameter: its value [SI], unit, the thesis section and a note."""

    value: float
    unit: str
    section: str
    note: str = ""


class ParamSet(Mapping[str, Quantity]):
    """The validated contents of one parameter file.

    Mapping access gives the :class:`Quantity`; attribute access gives the
    value: ``params.tmd.I2`` is a float.
    """

    def __init__(self, name: str, path: Path, quantities: Mapping[str, Quantity]):
        self.name = name
        self.path = path
        self._q = dict(quantities)

    def __getitem__(self, key: str) -> Quantity:
        return self._q[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._q)

    def __len__(self) -> int:
        return len(self._q)

    def __getattr__(self, key: str) -> float:
        try:
            return self._q[key].value
        except KeyError:
            raise AttributeError(f"{self.path}: no parameter {key!r}") from None

    def replace(self, **values: float) -> "ParamSet":
        """A copy with some values changed (units and sections kept), validated."""
        quantities = dict(self._q)
        for key, value in values.items():
            if key not in quantities:
                raise ParamsError(f"{self.path}: no parameter {key!r} to replace; it has "
                              f"{', '.join(quantities)}")
            quantities[key] = dataclasses.replace(quantities[key], value=value)
            rule = {**SCHEMA[self.name], **OPTIONAL[self.name]}.get(key)
            _check_value(self.path, key, quantities[key], rule, self.name)
        return ParamSet(self.name, self.path, quantities)

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={q.value!r}" for k, q in self._q.items())
        return f"ParamSet({self.name}: {inner})"


@dataclasses.dataclass(frozen=True)
class RigParams:
    """All parameter files of one directory, one :class:`ParamSet` per file.

    Each configuration of the rig reads its own file, so a quantity can sit in two with
    different values, each right for its configuration. The inertia I2 is the PATO
    setup's second mass in ``pato`` (3.65e-6 kg m^2 in the PATO files) and the TMD's
    lighter cylinder in ``tmd`` (2.51e-6): a change to the TMD, its studies, its tuning
    and the virtual rig's ``"tmd"`` configuration goes into ``tmd``.

    Attributes
    ----------
    directory : Path
        The folder the files were read from.
    pato : ParamSet
        The PATO setup (two masses on the rod, chapter 2.1): I1, I2, k_rod, d2.
    payload : ParamSet
        The payload alone and its PD controller (2.2): I1, K1, D1, ...
    tmd : ParamSet
        The TMD configuration (2.3): the payload I1, k1, d1 and the TMD's I2, k_rod, d2;
        what the studies, the tuner and the virtual rig's ``"tmd"`` configuration read.
    actuators : ParamSet
        The amplifiers' gain ampl [A/V] and the motors' torque constant Ke [N m/A].
    ebox : ParamSet
        The E-box: sample rate [Hz], converter ranges.
    rig : ParamSet
        The real rig's imperfections the virtual rig simulates (encoder counts, current
        limit, noise, the payload motor's lead, the encoders' resonance).
    """

    directory: Path
    pato: ParamSet
    payload: ParamSet
    tmd: ParamSet
    actuators: ParamSet
    ebox: ParamSet
    rig: ParamSet

    @property
    def files(self) -> list[Path]:
        """The files the parameters were read from."""
        return [getattr(self, name).path for name in SCHEMA]

    @property
    def gain(self) -> float:
        """Torque per DAC volt, ampl * Ke [N m/V]."""
        return self.actuators.ampl * self.actuators.Ke

    @property
    def drive_limit_V(self) -> float:
        """The largest DAC voltage the TMD may be commanded [V]: the DAC's range or the
        voltage at which the amplifier reaches the rig's current limit, whichever is lower."""
        return min(self.ebox.dac_range, self.rig.current_limit / self.actuators.ampl)

    def replace(self, group: str, **values: float) -> "RigParams":
        """A copy with values of one file changed, e.g. ``replace("tmd", I2=2.4e-6)``."""
        if group not in SCHEMA:
            raise ParamsError(f"no parameter file {group!r}; expected one of {sorted(SCHEMA)}")
        return dataclasses.replace(self, **{group: getattr(self, group).replace(**values)})


def load_params(directory: str | Path = DEFAULT_DIR) -> RigParams:
    """Load and validate every parameter file of `directory`.

    Parameters
    ----------
    directory : path
        Folder holding ``pato.toml``, ``payload.toml``, ``tmd.toml``,
        ``actuators.toml``, ``ebox.toml`` and ``rig.toml``; default the PATO rig's
        files shipped with the package.

    Returns
    -------
    RigParams
        The validated parameters, their modes in band (:func:`check_modes`).

    Raises
    ------
    ParamsError
        If the folder or a file is missing, a file is not valid TOML, or any
        entry fails validation. The message names the file, key and value.
    """
    if not str(directory).strip():
        raise ParamsError("the parameter directory is an empty name (--params ''); give a "
                          "folder of parameter files")
    directory = Path(directory)
    if not directory.is_dir():
        raise ParamsError(f"parameter directory {directory} does not exist")
    sets = {name: _load_file(directory / f"{name}.toml", name) for name in SCHEMA}
    params = RigParams(directory=directory, **sets)
    check_modes(params)
    return params


def _modes(params: RigParams) -> list[tuple[str, str, float, tuple]]:
    """The rig's mechanical modes: (what, formula, frequency [Hz], the (file, key) it is
    made of)."""
    def hz(x):
        return math.sqrt(x) / (2 * math.pi)

    p, t = params.pato, params.tmd
    return [
        ("the PATO setup's anti-resonance", "sqrt(k_rod / I2)", hz(p.k_rod / p.I2),
         (("pato", "k_rod"), ("pato", "I2"))),
        ("the PATO setup's resonance", "sqrt(k_rod (I1 + I2) / (I1 I2))",
         hz(p.k_rod * (p.I1 + p.I2) / (p.I1 * p.I2)),
         (("pato", "k_rod"), ("pato", "I1"), ("pato", "I2"))),
        ("the payload's resonance", "f0", params.payload.f0, (("payload", "f0"),)),
        ("the TMD's anti-resonance", "sqrt(k_rod / I2)", hz(t.k_rod / t.I2),
         (("tmd", "k_rod"), ("tmd", "I2"))),
        ("the payload's resonance on its spring", "sqrt(k1 / I1)", hz(t.k1 / t.I1),
         (("tmd", "k1"), ("tmd", "I1"))),
    ]


def _out_of_band(params: RigParams):
    """The first mode of `params` outside [:data:`MODE_BAND` [0], Nyquist], or None."""
    lo, hi = MODE_BAND[0], params.ebox.sample_rate / 2
    return next((mode for mode in _modes(params) if not lo <= mode[2] <= hi), None)


def check_modes(params: RigParams) -> None:
    """Refuse a rig whose mechanical modes do not all lie between :data:`MODE_BAND` [0]
    and the E-box's Nyquist frequency; the message names the mode, the values it is made
    of and, where a value in another unit would bring it into band, that unit.

    Parameters
    ----------
    params : RigParams
        The rig; the band's top is half of ``params.ebox.sample_rate``.

    Raises
    ------
    ParamsError
    """
    mode = _out_of_band(params)
    if mode is None:
        return
    what, formula, f, keys = mode
    fs = params.ebox.sample_rate
    lo, hi = MODE_BAND[0], fs / 2
    made_of = ", ".join(f"{key} = {getattr(params, name)[key].value:g} "
                        f"{getattr(params, name)[key].unit} ({name}.toml)" for name, key in keys)
    side = (f"below {lo:g} Hz, the lowest mode this toolkit resolves" if f < lo else
            f"above the Nyquist frequency {hi:g} Hz of ebox.toml's sample_rate {fs:g} Hz")
    raise ParamsError(f"{params.directory}: {what} {formula} / (2 pi) = {f:.3g} Hz lies "
                      f"{side}; from {made_of}{_unit_hint(params, keys)}")


def _unit_hint(params: RigParams, keys) -> str:
    """'; I2 = 25.1 looks like kg mm^2 (2.51e-05 kg m^2 puts it at 16.2 Hz) or g cm^2
    (2.51e-06 kg m^2 puts it at 51.2 Hz)', or ''.

    Of the values in another unit (:data:`_OTHER_UNITS`) that bring all the rig's modes
    into band, the two that put this mode nearest the band's logarithmic middle are
    named: which unit was meant the values alone cannot tell."""
    middle = math.log(math.sqrt(MODE_BAND[0] * params.ebox.sample_rate / 2))
    found = []
    for name, key in keys:
        q = getattr(params, name)[key]
        for unit, factor in _OTHER_UNITS.get(q.unit, ()):
            value = q.value * factor
            try:
                trial = params.replace(name, **{key: value})
            except ParamsError:
                continue
            if _out_of_band(trial) is None:
                f = next(m[2] for m in _modes(trial) if m[3] == keys)
                found.append((abs(math.log(f) - middle), key, q, unit, value, f))
    found = sorted(found, key=lambda c: c[0])[:2]
    hints = []
    for i, (_, key, q, unit, value, f) in enumerate(found):
        lead = f"{key} = {q.value:g} looks like " if i == 0 or key != found[i - 1][1] else ""
        hints.append(f"{lead}{unit} ({value:.4g} {q.unit} puts it at {f:.3g} Hz)")
    return "; " + " or ".join(hints) if hints else ""


def _read(path: Path) -> bytes:
    """The bytes of a regular file of at most :data:`MAX_FILE_BYTES` (a FIFO, a device
    or a link to /dev/zero is refused without waiting or reading on)."""
    import os
    import stat

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ParamsError(f"{path}: parameter file is missing") from None
    except IsADirectoryError:
        raise ParamsError(f"{path}: is a folder, not a parameter file") from None
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read the parameter file: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ParamsError(f"{path}: is a folder, not a parameter file")
        if not stat.S_ISREG(st.st_mode):
            raise ParamsError(f"{path}: not a regular file (a FIFO or a device is not a "
                              f"parameter file)")
        if st.st_size > MAX_FILE_BYTES:
            raise ParamsError(f"{path}: {st.st_size} bytes, more than the {MAX_FILE_BYTES} a "
                              f"parameter file may hold")
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while size <= MAX_FILE_BYTES:
            chunk = os.read(fd, MAX_FILE_BYTES + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read the parameter file: {exc.strerror}") from None
    finally:
        os.close(fd)
    if size > MAX_FILE_BYTES:
        raise ParamsError(f"{path}: more than the {MAX_FILE_BYTES} bytes a parameter file may "
                          f"hold")
    return b"".join(chunks)


def _load_file(path: Path, name: str) -> ParamSet:
    data = _read(path)
    try:
        raw = tomllib.loads(data.decode())
    except UnicodeDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML: not UTF-8 text ({exc.reason} at byte "
                          f"{exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ParamsError(f"{path}: not valid TOML for a parameter file: nested too deeply")\
            from None
    schema = SCHEMA[name]
    for key in schema:
        if key not in raw:
            raise ParamsError(f"{path}: required key {key!r} is missing")
    known = {**schema, **OPTIONAL[name]}
    quantities = {}
    for key, entry in raw.items():
        if key not in known:
            optional = f" (and may hold {', '.join(OPTIONAL[name])})" if OPTIONAL[name] else ""
            raise ParamsError(f"{path}: unknown key {key!r}; {path.name} holds "
                              f"{', '.join(schema)}{optional}")
        quantities[key] = _parse_entry(path, key, entry)
        _check_value(path, key, quantities[key], known[key], name)
    return ParamSet(name, path, quantities)


def _parse_entry(path: Path, key: str, entry: object) -> Quantity:
    if not isinstance(entry, dict):
        raise ParamsError(
            f"{path}: key {key!r} must be a table with value, unit and section, got {entry!r}"
        )
    for field in ("value", "unit", "section"):
        if field not in entry:
            raise ParamsError(f"{path}: key {key!r} has no {field!r}")
    for field in ("unit", "section", "note"):
        if field in entry and not isinstance(entry[field], str):
            raise ParamsError(f"{path}: key {key!r}: {field} must be a string, got {entry[field]!r}")
    unknown = set(entry) - {"value", "unit", "section", "note"}
    if unknown:
        raise ParamsError(f"{path}: key {key!r} has unknown fields {sorted(unknown)}")
    return Quantity(entry["value"], entry["unit"], entry["section"], entry.get("note", ""))


def _short(value) -> str:
    """A value as a message shows it: at most 40 characters (a 401-digit integer too)."""
    text = repr(value) if not isinstance(value, int) or abs(value) < 10**30 else \
        f"{str(value)[:12]}... ({len(str(abs(value)))} digits)"
    return text if len(text) <= 40 else text[:37] + "..."


def plausible_range(unit: str, name: str | None = None, key: str | None = None):
    """The plausible [lo, hi] of a value of `unit` (of `key` in file `name`), or None.

    Parameters
    ----------
    unit : str
        The value's unit, a key of :data:`PLAUSIBLE` (``"kg m^2"``, ``"Hz"``, ...).
    name, key : str, optional
        The file (``"ebox"``) and key (``"sample_rate"``): a range of
        :data:`PLAUSIBLE_KEYS` for that key takes precedence over the unit's.

    Returns
    -------
    tuple or None
        The range ``(lo, hi)``, or None where neither the key nor the unit has one.

    Examples
    --------
    >>> plausible_range("Hz"), plausible_range("Hz", "ebox", "sample_rate")
    ((0.001, 1000000.0), (10.0, 100000.0))
    """
    return PLAUSIBLE_KEYS.get((name, key), PLAUSIBLE.get(unit))


def _check_value(path: Path, key: str, q: Quantity, rule: tuple[str, str, type] | None,
                 name: str | None = None) -> None:
    value = q.value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamsError(f"{path}: key {key!r}: value must be a number, got {_short(value)}")
    if isinstance(value, int) and not -2**63 <= value < 2**63:
        raise ParamsError(f"{path}: key {key!r}: value {_short(value)} is far outside any "
                          f"plausible range")
    if not math.isfinite(value):
        raise ParamsError(f"{path}: key {key!r}: value must be finite, got {value!r}")
    if rule is None:
        if q.unit in _POSITIVE_UNITS and value <= 0:
            raise ParamsError(f"{path}: key {key!r}: value must be positive [{q.unit}], got {value!r}")
        _check_plausible(path, key, q, name)
        return
    unit, constraint, kind = rule
    if kind is int and not isinstance(value, int):
        raise ParamsError(f"{path}: key {key!r}: value must be an integer, got {value!r}")
    if q.unit != unit:
        raise ParamsError(f"{path}: key {key!r}: unit must be {unit!r}, got {q.unit!r}")
    if constraint == "positive" and value <= 0:
        raise ParamsError(f"{path}: key {key!r}: value must be positive [{unit}], got {value!r}")
    if constraint == "nonnegative" and value < 0:
        raise ParamsError(f"{path}: key {key!r}: value must be non-negative [{unit}], got {value!r}")
    _check_plausible(path, key, q, name)


def _check_plausible(path: Path, key: str, q: Quantity, name: str | None) -> None:
    bounds = plausible_range(q.unit, name, key)
    if bounds is not None and not bounds[0] <= q.value <= bounds[1]:
        lo, hi = (str(b) if isinstance(b, int) else f"{b:g}" for b in bounds)
        raise ParamsError(f"{path}: key {key!r}: {q.value!r} {q.unit} is outside the plausible "
                          f"range [{lo}, {hi}] {q.unit}")
