"""The ``tmd`` command line."""

from __future__ import annotations

import argparse
import json
import sys

from . import __version__
from .modes import SETUPS, modes, setup_system
from .params import DEFAULT_DIR, ParamsError, load_params


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def _cmd_modes(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    m = modes(setup_system(params, args.setup))
    if args.json:
        print(json.dumps(m.as_dict(), indent=2))
        return 0
    print(f"{args.setup}: {SETUPS[args.setup]}  (parameters: {params.directory})")
    print(f"{'pole [Hz]':>12} {'damping':>10}")
    for f, z in zip(m.poles_hz, m.damping):
        print(f"{_fmt(f):>12} {_fmt(z):>10}")
    print("zeros [Hz]:       " + (", ".join(_fmt(f) for f in m.zeros_hz) or "none"))
    print("resonance [Hz]:   " + (", ".join(_fmt(f) for f in m.resonance_hz) or "none"))
    print("anti-resonance [Hz]: " + (", ".join(_fmt(f) for f in m.antiresonance_hz) or "none"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tmd",
        description="Self-tuning active tuned-mass-damper: models, identification and tuning "
        "of a two-inertia rig.",
    )
    parser.add_argument("--version", action="version", version=f"tmd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "modes",
        help="poles, zeros, resonances and anti-resonances of a setup",
        description="Print the poles and zeros of theta1/U in Hz with their damping ratios, "
        "and the resonance and anti-resonance frequencies, computed from the parameter files.",
        epilog="setups: " + "; ".join(f"{k}: {v}" for k, v in SETUPS.items()),
    )
    p.add_argument("--setup", required=True, choices=list(SETUPS), help="which configuration")
    p.add_argument("--params", default=DEFAULT_DIR, metavar="DIR",
                   help=f"parameter directory (default: {DEFAULT_DIR})")
    p.add_argument("--json", action="store_true",
                   help="print a JSON object with poles_hz, zeros_hz, damping, resonance_hz, "
                   "antiresonance_hz (damping is null for poles at the origin)")
    p.set_defaults(func=_cmd_modes)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParamsError as exc:
        print(f"tmd: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
