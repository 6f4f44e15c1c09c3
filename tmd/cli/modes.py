"""``tmd modes``: the poles, zeros, resonances and anti-resonances of a setup."""

from __future__ import annotations

import json

from ..vocabulary import SETUPS
from ._common import add_params, fmt


def register(sub, shared) -> None:
    p = sub.add_parser(
        "modes",
        help="poles, zeros, resonances and anti-resonances of a setup",
        description="Print the poles and zeros of theta1/U in Hz with their damping ratios, "
        "and the resonance and anti-resonance frequencies, computed from the parameter files.",
        epilog="setups: " + "; ".join(f"{k}: {v}" for k, v in SETUPS.items()),
    )
    p.add_argument("--setup", required=True, choices=list(SETUPS), help="which configuration")
    add_params(p)
    p.add_argument("--json", action="store_true",
                   help="print a JSON object with poles_hz, zeros_hz, damping, resonance_hz, "
                   "antiresonance_hz (damping is null for poles at the origin)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..modes import modes, setup_system
    from ..params import load_params

    params = load_params(args.params)
    m = modes(setup_system(params, args.setup))
    if args.json:
        print(json.dumps(m.as_dict(), indent=2))
        return 0
    print(f"{args.setup}: {SETUPS[args.setup]}  (parameters: {params.directory})")
    print(f"{'pole [Hz]':>12} {'damping':>10}")
    for f, z in zip(m.poles_hz, m.damping):
        print(f"{fmt(f):>12} {fmt(z):>10}")
    print("zeros [Hz]:       " + (", ".join(fmt(f) for f in m.zeros_hz) or "none"))
    print("resonance [Hz]:   " + (", ".join(fmt(f) for f in m.resonance_hz) or "none"))
    print("anti-resonance [Hz]: " + (", ".join(fmt(f) for f in m.antiresonance_hz) or "none"))
    return 0
