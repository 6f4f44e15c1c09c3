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
(a bench-top rig's to a large machine's, :data:`PLAUSIBLE_KEYS` for the sample
rate): an inertia of 1e-300 or 1e300 kg m^2 is a typing error, and the message
names the range. Keys beyond the schema are allowed (masses, radii, alternative
values) and are checked for form, finiteness and the range of their unit. A file
that is not UTF-8 is refused like one that is not TOML.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterator, Mapping
from pathlib import Path

__all__ = ["ParamsError", "Quantity", "ParamSet", "RigParams", "SCHEMA", "PLAUSIBLE",
           "PLAUSIBLE_KEYS", "plausible_range", "load_params"]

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
}


class ParamsError(ValueError):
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
                raise ParamsError(f"{self.path}: no parameter {key!r} to replace")
            quantities[key] = dataclasses.replace(quantities[key], value=value)
            _check_value(self.path, key, quantities[key], SCHEMA[self.name].get(key), self.name)
        return ParamSet(self.name, self.path, quantities)

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={q.value!r}" for k, q in self._q.items())
        return f"ParamSet({self.name}: {inner})"


@dataclasses.dataclass(frozen=True)
class RigParams:
    """All parameter files of one directory."""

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
        ``actuators.toml`` and ``ebox.toml``.

    Raises
    ------
    ParamsError
        If the folder or a file is missing, a file is not valid TOML, or any
        entry fails validation. The message names the file, key and value.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ParamsError(f"parameter directory {directory} does not exist")
    sets = {name: _load_file(directory / f"{name}.toml", name) for name in SCHEMA}
    return RigParams(directory=directory, **sets)


def _load_file(path: Path, name: str) -> ParamSet:
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise ParamsError(f"{path}: parameter file is missing") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML: not UTF-8 text ({exc.reason} at byte "
                          f"{exc.start})") from None
    except IsADirectoryError:
        raise ParamsError(f"{path}: is a folder, not a parameter file") from None
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read the parameter file: {exc.strerror}") from None
    schema = SCHEMA[name]
    for key in schema:
        if key not in raw:
            raise ParamsError(f"{path}: required key {key!r} is missing")
    quantities = {}
    for key, entry in raw.items():
        quantities[key] = _parse_entry(path, key, entry)
        _check_value(path, key, quantities[key], schema.get(key), name)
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


def plausible_range(unit: str, name: str | None = None, key: str | None = None):
    """The plausible [lo, hi] of a value of `unit` (of `key` in file `name`), or None."""
    return PLAUSIBLE_KEYS.get((name, key), PLAUSIBLE.get(unit))


def _check_value(path: Path, key: str, q: Quantity, rule: tuple[str, str, type] | None,
                 name: str | None = None) -> None:
    value = q.value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParamsError(f"{path}: key {key!r}: value must be a number, got {value!r}")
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
