"""Which ledger rows are identities: an input read back, found by perturbing the inputs.

The arithmetic stages (ch2_models, conversions) are run on the parameter files and
their module constants (the readings and settings the thesis computes with), each
input moved by a small factor in turn. A number that follows one input one-to-one
(elasticity 1) and no other, or that no input moves at all, is that input read back,
not arithmetic. Parameters the thesis itself derived from such a computation (a
parameter whose ledger row of the same id is one of these stages' outputs, e.g.
tmd.I2 from the 51.2 Hz) follow their derivation in a second pass, so that a chain
input -> parameter -> the same input is seen as the round trip it is.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import tmd  # noqa: E402
from pipeline import ch2_models, conversions  # noqa: E402

MODULES = {"ch2_models": ch2_models, "conversions": conversions}
FACTOR = 1.01  # each input moved by 1 %
ELASTICITY_TOL = 0.01  # "one-to-one": elasticity 1 within this, every other within 0 +- this


class _Ctx:
    def __init__(self):
        self.numbers = {}

    def number(self, key, value):
        self.numbers[key] = value

    def savefig(self, fig, *args, **kwargs):
        plt.close(fig)


def outputs(params, monkeypatch) -> dict[str, float]:
    """Every scalar number the arithmetic stages compute, on `params`."""
    monkeypatch.setattr(tmd, "load_params", lambda *a, **k: params)
    out = {}
    for name, mod in MODULES.items():
        ctx = _Ctx()
        mod.main(ctx)
        out.update({f"{name}.{k}": float(v) for k, v in ctx.numbers.items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool)})
    return out


def constants():
    """(name, getter, setter) for each module constant of the arithmetic stages: floats,
    and the floats inside their dicts of floats or tuples."""
    found = []
    for mname, mod in MODULES.items():
        for attr in dir(mod):
            if not attr.isupper():
                continue
            value = getattr(mod, attr)
            if isinstance(value, float):
                found.append((f"{mname}.{attr}", (mod, attr, None, None)))
            elif isinstance(value, dict):
                for key, v in value.items():
                    if isinstance(v, float):
                        found.append((f"{mname}.{attr}[{key}]", (mod, attr, key, None)))
                    elif isinstance(v, tuple):
                        for i, x in enumerate(v):
                            if isinstance(x, float):
                                found.append((f"{mname}.{attr}[{key}][{i}]", (mod, attr, key, i)))
    return found


def _set_constant(monkeypatch, where, factor):
    mod, attr, key, i = where
    value = getattr(mod, attr)
    if key is None:
        monkeypatch.setattr(mod, attr, value * factor)
        return
    new = dict(value)
    if i is None:
        new[key] = value[key] * factor
    else:
        t = list(value[key])
        t[i] = t[i] * factor
        new[key] = tuple(t)
    monkeypatch.setattr(mod, attr, new)


def identities(entries, monkeypatch_factory) -> dict[str, str]:
    """Each output the stages compute -> the input it reads back ("group.key" or the
    module constant), or "constant"; outputs that are not identities are left out."""
    base = tmd.load_params()
    params = [(f"{g}.{k}", g, k) for g in ("pato", "payload", "tmd", "actuators", "ebox", "rig")
              for k in getattr(base, g)
              if isinstance(getattr(base, g)[k].value, float) and getattr(base, g)[k].value != 0]
    ids = {e.id: e for e in entries}
    derived = {name: ids[name].output for name, _, _ in params
               if name in ids and ids[name].output
               and ids[name].output.split(".")[0] in MODULES}

    with monkeypatch_factory() as mp:
        o0 = outputs(base, mp)

    def elasticities(move, chained):
        with monkeypatch_factory() as mp:
            p = move(mp, base)
            o1 = outputs(p, mp)
            if chained:
                for name, out in derived.items():
                    g, _, k = name.partition(".")
                    p = p.replace(g, **{k: getattr(base, g)[k].value * o1[out] / o0[out]})
                o1 = outputs(p, mp)
        return {k: math.log(o1[k] / o0[k]) / math.log(FACTOR) for k in o0
                if o0[k] != 0 and o1.get(k, 0) / o0[k] > 0}

    inputs = {}
    for name, g, k in params:
        def move(mp, p, g=g, k=k):
            return p.replace(g, **{k: getattr(p, g)[k].value * FACTOR})
        inputs[name] = move
    for name, where in constants():
        def move(mp, p, where=where):
            _set_constant(mp, where, FACTOR)
            return p
        inputs[name] = move

    found = {}
    for chained in (False, True):
        table = {name: elasticities(move, chained) for name, move in inputs.items()
                 if not (chained and name in derived)}
        for key in o0:
            moved = {n: e[key] for n, e in table.items()
                     if key in e and abs(e[key]) > ELASTICITY_TOL}
            if not moved:
                found.setdefault(key, "constant")
            elif len(moved) == 1 and abs(next(iter(moved.values())) - 1) <= ELASTICITY_TOL:
                found.setdefault(key, next(iter(moved)))
    return found
