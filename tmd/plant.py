"""A virtual rig's plant apart from the twin: the parameter files the model, the tuner's
twin and the safety check read, and the rig they are tried on, need not be the same.

At a real rig the files are an estimate; a virtual rig run from the very files its
twin reads proves nothing about the twin. :func:`draw_plant` makes a plant that differs
from the files as a rig may: every physical quantity off by a random factor, the rod's
damping (the least known) over a decade. :func:`resolve_plant` turns the options every
rig command takes (``--plant DIR``, ``--plant-spread S``, ``--plant-seed N``) into the
plant and the description a run file and a JSON record of it.

- :func:`draw_plant` -- a plant drawn about the files: each quantity of
  :data:`SPREAD_QUANTITIES` times a random factor, and the factors drawn;
- :func:`resolve_plant` -- the plant of the options ``--plant``, ``--plant-spread`` and
  ``--plant-seed``, and its description (or the files, and None);
- :func:`describe_plant` -- what a run file and a JSON record of a plant: how it was
  made and every value where it differs from the files';
- :data:`SPREAD_QUANTITIES` -- what a drawn plant varies: one factor per physical
  quantity, applied to every (file, key) that holds it;
- :data:`MAX_SPREAD` -- the largest spread: a drawn value stays within a factor 2 of
  the files'.
"""

from __future__ import annotations

import math

import numpy as np

from .limits import LimitError, check_number, check_seed
from .params import ParamsError, RigParams, check_modes, load_params

__all__ = ["SPREAD_QUANTITIES", "MAX_SPREAD", "draw_plant", "resolve_plant", "describe_plant"]

#: What a drawn plant varies: one factor per physical quantity, applied to every
#: (file, key) that holds it (the payload's inertia is in payload.toml and tmd.toml, the
#: rod is the PATO setup's and the TMD's). "d2" is drawn log-uniform over a decade about
#: the files' value, the others uniform within +-spread.
SPREAD_QUANTITIES = {
    "I1": (("tmd", "I1"), ("payload", "I1")),
    "I2": (("tmd", "I2"),),
    "pato_I1": (("pato", "I1"),),
    "pato_I2": (("pato", "I2"),),
    "k_rod": (("tmd", "k_rod"), ("pato", "k_rod")),
    "d2": (("tmd", "d2"), ("pato", "d2")),
    "Ke": (("actuators", "Ke"),),
    "encoder_resonance": (("rig", "encoder_resonance"),),
    "actuator_zero": (("rig", "actuator_zero"),),
}
#: The largest spread: every drawn value stays within a factor 2 of the files'.
MAX_SPREAD = 0.5


def draw_plant(params: RigParams, spread: float, seed: int = 0) -> tuple[RigParams, dict]:
    """A plant drawn about `params`: each quantity of :data:`SPREAD_QUANTITIES` times a
    factor uniform in [1 - spread, 1 + spread], d2 times ``10**u``, u uniform in
    [-0.5, 0.5]; returns the plant and the factors drawn (name -> factor).

    The draw is ``numpy.random.default_rng(seed)``: the same seed and spread give the
    same plant. The plant is validated as parameter files are (its modes in band).

    Parameters
    ----------
    params : RigParams
        The files the plant is drawn about.
    spread : float
        Relative half-width of the uniform factors, within (0, :data:`MAX_SPREAD`].
    seed : int, optional
        Seed of the draw, from 0 to :data:`tmd.limits.MAX_SEED`.

    Returns
    -------
    plant : RigParams
    factors : dict
        Quantity name (:data:`SPREAD_QUANTITIES`) -> the factor drawn.

    Raises
    ------
    LimitError
        If `spread` is not within (0, :data:`MAX_SPREAD`] or `seed` is not a seed.
    ParamsError
        If the drawn plant is not a rig (a mode out of band).
    """
    spread = check_number("--plant-spread", spread, 0.0, MAX_SPREAD, lo_open=True,
                          why="a relative half-width")
    seed = check_seed("--plant-seed", seed)
    rng = np.random.default_rng(seed)
    factors = {}
    for name in SPREAD_QUANTITIES:  # a fixed order: the same seed, the same plant
        u = rng.uniform(-1.0, 1.0)
        factors[name] = float(10.0 ** (0.5 * u) if name == "d2" else 1.0 + spread * u)
    plant = params
    for name, places in SPREAD_QUANTITIES.items():
        for group, key in places:
            if key in getattr(plant, group):
                value = getattr(plant, group)[key].value * factors[name]
                plant = plant.replace(group, **{key: value})
    check_modes(plant)
    return plant, factors


def describe_plant(plant: RigParams, params: RigParams, **how) -> dict:
    """What a run file and a JSON record of a plant: `how` (its folder, spread, seed,
    factors) and every value where it differs from the files' (file -> key -> value).

    Parameters
    ----------
    plant : RigParams
        The plant.
    params : RigParams
        The files it is compared with (``--params``).
    **how
        What made the plant (``plant_params``, ``spread``, ``seed``, ``factors``), copied
        into the description.

    Returns
    -------
    dict
        `how` and ``differs_from_params``: file -> key -> the plant's value, for every
        value that is not the files' (to a relative 1e-12).
    """
    differs: dict = {}
    for group in ("pato", "payload", "tmd", "actuators", "ebox", "rig"):
        mine, theirs = getattr(plant, group), getattr(params, group)
        for key in mine:
            v = mine[key].value
            if key not in theirs or not math.isclose(v, theirs[key].value, rel_tol=1e-12):
                differs.setdefault(group, {})[key] = v
    return {**how, "differs_from_params": differs}


def resolve_plant(params: RigParams, plant_dir=None, spread=None, seed=None):
    """The plant of the options ``--plant DIR`` (its own parameter files), ``--plant-spread
    S`` and ``--plant-seed N`` (:func:`draw_plant` about DIR's files, or `params`):
    ``(plant, description)``, or ``(params, None)`` when none is given (the rig is the
    files).

    Parameters
    ----------
    params : RigParams
        The parameter files (``--params``).
    plant_dir : path, optional
        ``--plant``: a folder of the plant's own parameter files, at the sample rate of
        `params`.
    spread : float, optional
        ``--plant-spread``: draw the plant (:func:`draw_plant`) with this spread.
    seed : int, optional
        ``--plant-seed``: the draw's seed (default 0); only with `spread`.

    Returns
    -------
    plant : RigParams
    description : dict or None
        :func:`describe_plant` of it, or None when the plant is `params`.

    Raises
    ------
    LimitError
        --plant-seed without --plant-spread, a spread or seed out of range.
    ParamsError
        If DIR's files are not valid, or the drawn plant is not a rig.
    """
    if plant_dir is None and spread is None:
        if seed is not None:
            raise LimitError("--plant-seed draws a plant: it needs --plant-spread S")
        return params, None
    base, how = params, {}
    if plant_dir is not None:
        try:
            base = load_params(plant_dir)
        except ParamsError as exc:
            raise ParamsError(f"--plant: {exc}") from None
        how["plant_params"] = str(plant_dir)
        if base.ebox.sample_rate != params.ebox.sample_rate:
            raise LimitError(f"--plant {plant_dir}: its sample_rate "
                             f"{base.ebox.sample_rate:g} Hz is not the E-box's "
                             f"{params.ebox.sample_rate:g} Hz (--params): the box's clock is "
                             f"the controller's, not the plant's")
    if spread is None:
        return base, describe_plant(base, params, **how)
    seed = 0 if seed is None else seed
    plant, factors = draw_plant(base, spread, seed)
    how.update(spread=float(spread), seed=int(seed), factors=factors)
    return plant, describe_plant(plant, params, **how)
