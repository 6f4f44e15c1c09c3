"""``tmd study``: energy dissipation and payload motion over a grid of TMD settings."""

from __future__ import annotations

from ..limits import check_number
from ..params import plausible_range
from ..vocabulary import CRITERIA, DEFAULT_PROTOCOL
from ._common import add_json, add_params, check_plausible, not_for


def register(sub, shared) -> None:
    p = sub.add_parser(
        "study",
        help="energy dissipation and payload motion over a grid of TMD settings",
        description="Map J (the share of the input energy the TMD dissipates) and rms theta1 "
        "over a grid: passive over (k_rod, d2), active over the PD gains (Kp2, D2) of the TMD "
        "motor on a fixed rod. Without ranges the grid is centred on the tuned stiffness "
        "I2 (2 pi F)^2 of the given frequency.",
        epilog="protocols: 'steady' (closed-form steady state), 'rest-<T>s' (from rest, run T "
        "seconds, means over the run), 'rest-<T>s-last-<W>s' (means over the last W seconds). "
        "In the steady state J tends to 1 as d2 tends to 0, so its optimum sits on the grid's "
        "lowest damping.",
    )
    p.add_argument("kind", choices=["passive", "active"])
    p.add_argument("--freq", type=float, required=True, metavar="F",
                   help="disturbance frequency [Hz], 0 < F < Nyquist")
    add_params(p)
    p.add_argument("--protocol", default=DEFAULT_PROTOCOL, metavar="NAME",
                   help=f"simulation protocol (default {DEFAULT_PROTOCOL}; the thesis states none)")
    p.add_argument("--amplitude", type=float, default=1.0, metavar="T0",
                   help="disturbance amplitude [N m] (default 1)")
    p.add_argument("--grid", type=int, default=61, metavar="N", help="N x N points (default 61)")
    p.add_argument("--k-rod-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="passive: range of the rod stiffness k_rod [N m/rad], log-spaced")
    p.add_argument("--d2-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="passive: range of the rod damping d2 [N m s/rad], log-spaced")
    p.add_argument("--Kp2-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="active: range of the controller gain Kp2 [V/rad], linear")
    p.add_argument("--D2-range", type=float, nargs=2, metavar=("LO", "HI"),
                   help="active: range of the controller gain D2 [V s/rad], log-spaced")
    p.add_argument("--k-rod", type=float, metavar="K",
                   help="active: rod stiffness k_rod [N m/rad] (default from tmd.toml)")
    p.add_argument("--d2", type=float, metavar="D",
                   help="active: rod damping d2 [N m s/rad] (default from tmd.toml)")
    p.add_argument("--criterion", choices=list(CRITERIA),
                   help="what is maximized (default: d2 for passive, mean for active): "
                   + "; ".join(f"{k}: {v[1]}" for k, v in CRITERIA.items()))
    add_json(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from .. import models, study
    from ..files import check_output, write_json
    from ..params import load_params
    from ..simulate import Protocol

    check_output(args.json)
    if args.kind == "passive":
        not_for(args, {"Kp2_range": "--Kp2-range", "D2_range": "--D2-range", "k_rod": "--k-rod",
                        "d2": "--d2"}, "a passive study (it maps k_rod and d2: --k-rod-range, "
                 "--d2-range)")
    else:
        not_for(args, {"k_rod_range": "--k-rod-range", "d2_range": "--d2-range"},
                 "an active study (it maps Kp2 and D2 on a fixed rod: --Kp2-range, --D2-range, "
                 "--k-rod, --d2)")
    check_number("--amplitude", args.amplitude, 0, 1e6, unit="N m", lo_open=True)
    check_plausible("--k-rod", args.k_rod, "N m/rad")
    check_plausible("--d2", args.d2, "N m s/rad")
    for option, attr, unit in (("--k-rod-range", "k_rod_range", "N m/rad"),
                               ("--d2-range", "d2_range", "N m s/rad"),
                               ("--Kp2-range", "Kp2_range", "V/rad"),
                               ("--D2-range", "D2_range", "V s/rad")):
        for v in getattr(args, attr) or ():
            if np.isfinite(v):  # NaN, inf and the sign: the axis says what a range needs
                check_number(f"{option}: each bound's size", abs(v), None,
                             plausible_range(unit)[1], unit=unit)
    params = load_params(args.params)
    try:
        proto = Protocol.parse(args.protocol, amplitude=args.amplitude,
                               sample_rate=params.ebox.sample_rate)
    except ValueError as exc:
        raise study.StudyError(str(exc)) from None
    study.check_frequency(args.freq, proto)
    if proto.sample_rate is None and args.freq >= params.ebox.sample_rate / 2:
        raise study.StudyError(f"the disturbance frequency {args.freq:g} Hz is at or above the "
                               f"Nyquist frequency {params.ebox.sample_rate / 2:g} Hz of the E-box")
    n = args.grid
    if not n >= 1:
        raise study.StudyError(f"--grid must be at least 1, got {n}")
    study.check_grid((n, n))  # before the axes are made: --grid 10**9 would take them 8 GB
    criterion = args.criterion or ("d2" if args.kind == "passive" else "mean")
    key = study.criterion_key(criterion)
    if args.kind == "passive":
        k_ax, d_ax = study.default_passive_axes(params, args.freq, n)
        if args.k_rod_range:
            k_ax = study.log_axis(*args.k_rod_range, n, "--k-rod-range")
        if args.d2_range:
            d_ax = study.log_axis(*args.d2_range, n, "--d2-range")
        res = study.passive_study(params, args.freq, proto, k_ax, d_ax, criterion=criterion)
        keys = ("k_rod", "d2")
    else:
        kp_ax, D_ax = study.default_active_axes(params, args.freq, n)
        if args.Kp2_range:
            kp_ax = study.lin_axis(*args.Kp2_range, n, "--Kp2-range")
        if args.D2_range:
            D_ax = study.log_axis(*args.D2_range, n, "--D2-range")
        res = study.active_study(params, args.freq, proto, kp_ax, D_ax, k_rod=args.k_rod,
                                 d2=args.d2, criterion=criterion)
        keys = ("Kp2", "D2", "k_eff", "d_eff")
    opt, low = res.optimum(), res.min_rms()
    out = {
        "kind": args.kind,
        "freq_hz": args.freq,
        "params": str(params.directory),
        "protocol": proto.as_dict(),
        "criterion": key,
        "criterion_name": criterion,
        "criterion_description": study.CRITERIA[criterion][1],
        "axes": res.axes,
        key: res.maps[key],
        "rms_theta1": res.maps["rms_theta1"],
        "stable": res.maps["stable"],
        "optimum": {k: opt[k] for k in (*keys, key, "rms_theta1")},
        "min_rms": {k: low[k] for k in (*keys, key, "rms_theta1")},
        "rms_theta1_without_tmd": res.rms_none,
        "tuned_stiffness": params.tmd.I2 * (2 * np.pi * args.freq) ** 2,
    }
    if args.kind == "active":
        out["kp_lower_bound"] = float(models.kp_lower_bound(
            params.tmd.k_rod if args.k_rod is None else args.k_rod, params.gain))
    write_json(args.json, out)
    if str(args.json) != "-":
        o, m = out["optimum"], out["min_rms"]
        unstable = int(np.size(res.maps["stable"]) - np.count_nonzero(res.maps["stable"]))
        print(f"{args.kind} study at {args.freq:g} Hz, protocol {proto.name}, {n}x{n} grid"
              f"{f' ({unstable} unstable points masked)' if unstable else ''} -> {args.json}")
        print(f"  max {key}: " + ", ".join(f"{k} = {o[k]:.4g}" for k in (*keys, key)))
        print("  min rms th1:  " + ", ".join(f"{k} = {m[k]:.4g}" for k in (*keys, "rms_theta1")))
    return 0
