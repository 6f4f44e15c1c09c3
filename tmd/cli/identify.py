"""``tmd identify``: the identification experiments, each recorded as a run."""

from __future__ import annotations

import argparse

from ..limits import LimitError, check_number, check_record
from ..vocabulary import MAX_SATURATION
from ._common import add_json, add_params, check_plausible


def register(sub, shared) -> None:
    p = sub.add_parser("identify", help="identification experiments on the rig",
                       description="Identification experiments, run through the E-box interface "
                       "and recorded under data/runs (HDF5, with a .rrd for the viewer).")
    common = argparse.ArgumentParser(add_help=False, parents=[shared["rig"]])
    common.add_argument("--rig", choices=["virtual", "ebox"], default="virtual",
                        help="the virtual rig (default) or a connected E/BOX")
    common.add_argument("--max-saturation", type=float, default=MAX_SATURATION, metavar="F",
                        help="share of the samples at the amplifiers' current limit beyond which "
                        f"the run is invalid (default {MAX_SATURATION:g}); an excitation that "
                        "alone reaches it is refused before running")
    add_json(common)
    idsub = p.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    q = idsub.add_parser(
        "frf", parents=[common], help="white-noise FRFs theta1/U, theta2/U and theta2/theta1",
        description="White noise on the payload's DAC in closed loop with the payload PD "
        "controller (payload.toml); by default the TMD controller is off, as in Figs 2.17-2.19. "
        "H1 estimates with Welch averaging and the coherence; theta1/u and theta2/u by the "
        "two-point method.")
    q.add_argument("--config", choices=["tmd", "pato", "payload"], default="tmd",
                   help="rig configuration (default tmd)")
    q.add_argument("--Kp2", type=float, default=0.0, metavar="KP",
                   help="TMD controller gain Kp2 [V/rad] (default 0: off)")
    q.add_argument("--D2", type=float, default=0.0, metavar="D",
                   help="TMD controller gain D2 [V s/rad] (default 0: off)")
    q.add_argument("--duration", type=float, default=120.0, help="record length [s] (120)")
    q.add_argument("--rms", type=float, default=1.0, help="excitation rms [V] (1)")
    q.add_argument("--resolution", type=float, default=0.25, help="frequency resolution [Hz] (default 0.25)")
    q.add_argument("--bandwidth", type=float, help="band-limit the noise [Hz] (default: white)")
    q.add_argument("--payload-controller", choices=["pd", "leadlag"], default="pd",
                   help="the payload's controller: its PD (default pd) or the lead-lag "
                   "filter (2.28-2.29)")
    q.set_defaults(func=run_frf)
    ramp = argparse.ArgumentParser(add_help=False)
    ramp.add_argument("--current", type=float, help="peak current [A] (default 90 %% of the limit)")
    ramp.add_argument("--period", type=float, default=20.0, help="period of the triangle [s]")
    q = idsub.add_parser(
        "stiffness", parents=[common, ramp],
        help="the static angle-torque test: K_rod by a line fit",
        description="The TMD mass held, the payload motor ramped slowly up and down, the torque "
        "read by a static force sensor: K_rod is the slope of torque over angle (2.1.3).")
    q.set_defaults(func=run_stiffness)
    q = idsub.add_parser(
        "static-torque", parents=[common, ramp],
        help="static torque: force sensor against current",
        description="The TMD mass held, the TMD motor ramped slowly: the torque from the shunt "
        "current against a static force sensor (3.5.1, Fig. 3.17).")
    q.set_defaults(func=run_static_torque)
    q = idsub.add_parser(
        "torque", parents=[common], help="torque from the current against the force sensor",
        description="Band-limited noise on the TMD motor; the torque from the shunt voltage "
        "against the force sensor's (3.5.2), and how far up they agree within a tolerance.")
    q.add_argument("--bandwidth", type=float, default=500.0, help="noise bandwidth [Hz] (500)")
    q.add_argument("--tolerance", type=float, default=0.5, help="agreement band [dB] (0.5)")
    q.add_argument("--duration", type=float, default=120.0, help="record length [s] (120)")
    q.add_argument("--rms", type=float, default=1.0, help="excitation rms [V] (1)")
    q.set_defaults(func=run_torque)
    q = idsub.add_parser(
        "fit", help="fit the model to recorded runs: a parameter folder for the twin",
        description="Fit the parametric model (I1, I2, k_rod, d2, the encoder resonance, "
        "the actuator's zero and, given a stiffness run, the torque constant Ke) to recorded "
        "white-noise FRF runs of the TMD configuration (tmd identify frf) and stiffness runs "
        "(tmd identify stiffness): a least-squares fit of the plant FRFs theta1/u and "
        "theta2/u as the E-box sees them, each bin weighted by its coherence, the standard "
        "errors from the Jacobian. Writes a parameter folder (--out) in the usual format, "
        "each fitted value's note naming its runs and standard error; tune with it as "
        "--params. A quantity the runs do not identify is refused by name.")
    q.add_argument("runs", nargs="+", metavar="RUN", help="run files (.h5)")
    q.add_argument("--out", required=True, metavar="DIR",
                   help="the parameter folder to write (must not exist, or be empty)")
    add_params(q, help="the parameter files the fit starts from and copies (default: "
               "data/params)")
    q.add_argument("--json", metavar="OUT", help="also write the fit as JSON")
    q.set_defaults(func=run_fit)


def run_fit(args) -> int:
    from ..files import check_output, write_json
    from ..fit import fit_frf_runs, write_fit
    from ..params import load_params

    check_output(args.json)
    params = load_params(args.params)
    fit = fit_frf_runs(args.runs, params)
    out = write_fit(fit, params, args.out)
    load_params(out)  # what was written is a parameter folder
    print(f"fit of {len(fit.runs)} run(s), {fit.bins} FRF bins -> {out}")
    for name, v in fit.values.items():
        s, f0 = fit.sigma[name], fit.files[name]
        print(f"  {name:18s} {v:.6g} +- {s:.2g} ({100 * s / v:.2g} %)   files {f0:.6g} "
              f"({100 * (v / f0 - 1):+.1f} %)")
    if "Ke" not in fit.values:
        print("  (no stiffness run: Ke is the files', and the inertias, the rod and d2 are "
              "relative to it)")
    if args.json:
        write_json(args.json, {**fit.as_dict(), "out": str(out)})
    return 0


def _record(args, rig_kw: dict, experiment_fn, name, *, samples, analyse, check=None, **kwargs):
    """Run an identification experiment on a rig built with `rig_kw`, record it, analyse
    it and write the JSON: one :class:`tmd.recording.Recording`, from the options'
    checks to the JSON. `check(params)` refuses bad options before the rig is opened;
    `samples(params)` is the record's length, for the runs folder's room; `analyse(params,
    run, experiment, path)` gives the JSON's fields and the summary line (not called for
    an aborted run, whose record is partial)."""
    from ..ebox import RigLimitError
    from ..params import load_params
    from ..recording import Recording, RigOptions, check_json, closed_after

    params = load_params(args.params)
    check_json(args.json)
    options = RigOptions.from_args(args)
    if not 0 <= args.max_saturation <= 1:
        raise RigLimitError(f"--max-saturation is a share of the samples, between 0 and 1; got "
                            f"{args.max_saturation:g}")
    if check is not None:
        check(params)
    options.check(samples=samples(params))
    with Recording(options, params) as rec:  # a signal: the run ramps to 0 V and is kept
        backend = rec.open_rig(rig_kw)
        with closed_after(backend):
            run, experiment, controller = experiment_fn(params, backend, realtime=args.realtime,
                                                        max_saturation=args.max_saturation,
                                                        **kwargs)
        rec.saving()
        experiment["rig"] = rig_kw
        path = rec.save(name, run, experiment=experiment, controller=controller)
        if run.aborted:
            out, summary = {"run": str(path)}, f"run {path} aborted, not analysed: {run.reason}"
        else:
            out, summary = analyse(params, run, experiment, controller, path)
        return rec.finish(args.json, out, summary, run)


def _check_gains(args) -> None:
    for option, attr, unit in (("--Kp2", "Kp2", "V/rad"), ("--D2", "D2", "V s/rad")):
        check_plausible(option, getattr(args, attr), unit)


def _check_noise(args, params, resolution=None) -> None:
    """--duration, --resolution, --rms and --bandwidth of a noise experiment, before
    the rig is opened: the record fits in memory and holds four segments."""
    from ..identify import nperseg_for

    fs = params.ebox.sample_rate
    check_number("--duration", args.duration, 0, unit="s", lo_open=True)
    check_number("--rms", args.rms, 0, params.ebox.dac_range, unit="V", lo_open=True,
                 why="the DAC's range")
    res = args.resolution if resolution is None else resolution
    check_number("--resolution", res, 0, unit="Hz", lo_open=True)
    if args.bandwidth is not None:
        check_number("--bandwidth", args.bandwidth, res, fs / 2, unit="Hz", hi_open=True,
                     why=f"from the frequency resolution to the Nyquist frequency at {fs:g} Hz")
    try:
        nperseg = nperseg_for(res, fs)
    except ValueError as exc:
        raise LimitError(f"--resolution: {exc}") from None
    n = check_record(args.duration, fs, "--duration: a record")
    if n < 4 * nperseg:
        raise LimitError(f"--duration {args.duration:g} s is too short for a resolution of "
                         f"{res:g} Hz: it needs at least {4 * nperseg / fs:g} s (4 segments)")


def _check_ramp(args, params) -> None:
    from ..identify import check_ramp_period

    if args.current is not None:
        from ..identify import MIN_FIT_COUNTS, min_stiffness_current

        low = min_stiffness_current(params) if args.experiment == "stiffness" else 0
        check_number("--current", args.current, low, params.rig.current_limit, unit="A",
                     lo_open=low == 0, why="the amplifier's current limit (rig.toml)"
                     + (f" and the least current that turns the rod by {MIN_FIT_COUNTS} "
                        f"encoder counts" if low else ""))
    check_number("--period", args.period, 0, unit="s", lo_open=True)
    try:
        check_ramp_period(params, args.period)
    except ValueError as exc:
        raise LimitError(f"--period: {exc}") from None
    check_record(2 * args.period, params.ebox.sample_rate, "--period: a static test (2 periods)")


def run_frf(args) -> int:
    from .. import identify

    def check(params):
        _check_gains(args)
        _check_noise(args, params)

    def analyse(params, run, experiment, controller, path):
        frfs = identify.frfs_from_run(run, experiment["nperseg"])
        out = {"f_hz": frfs["theta1_over_U"].f_hz.tolist(), "run": str(path),
               "config": args.config, "controller": controller,
               **{k: v.as_dict() for k, v in frfs.items()}}
        return out, (f"frf of the {args.config} configuration: {len(out['f_hz'])} lines, run "
                     f"{path}")

    return _record(
        args, {"config": args.config}, identify.frf_experiment,
        f"frf-{args.config}-kp{args.Kp2:g}-d{args.D2:g}", check=check, analyse=analyse,
        samples=lambda params: _samples(args.duration, params), duration=args.duration,
        rms=args.rms, seed=args.seed, Kp2=args.Kp2, D2=args.D2, resolution_hz=args.resolution,
        payload_controller=args.payload_controller, bandwidth=args.bandwidth)


def _samples(seconds: float, params) -> int:
    return check_record(seconds, params.ebox.sample_rate)


def run_stiffness(args) -> int:
    from .. import identify

    def analyse(params, run, experiment, controller, path):
        fit = identify.stiffness_fit(run, params)
        out = {"k_rod": fit["k_rod"], "offset": fit["offset"], "max_angle": fit["max_angle"],
               "max_torque": fit["max_torque"], "run": str(path)}
        return out, f"K_rod = {fit['k_rod']:.5g} N m/rad from the line fit, run {path}"

    return _record(
        args, identify.static_ramp_rig(1), identify.static_ramp_experiment, "static-stiffness",
        check=lambda p: _check_ramp(args, p), analyse=analyse,
        samples=lambda params: _samples(2 * args.period, params), dac=1, current=args.current,
        period=args.period)


def run_static_torque(args) -> int:
    from .. import identify

    def analyse(params, run, experiment, controller, path):
        fit = identify.static_torque_fit(run, params)
        out = {k: fit[k] for k in ("force_over_current", "offset", "max_torque_current")}
        out["run"] = str(path)
        return out, (f"static torque: force sensor over current = "
                     f"{fit['force_over_current']:.4f}, run {path}")

    return _record(
        args, identify.static_ramp_rig(2), identify.static_ramp_experiment, "static-torque",
        check=lambda p: _check_ramp(args, p), analyse=analyse,
        samples=lambda params: _samples(2 * args.period, params), dac=2, current=args.current,
        period=args.period)


#: `identify torque`: agreement is counted from this frequency [Hz], above the force
#: sensor's AC coupling; and the widest agreement band it takes [dB].
TORQUE_F_MIN = 5.0
MAX_TOLERANCE_DB = 20.0


def run_torque(args) -> int:
    from .. import identify

    def check(params):
        check_number("--tolerance", args.tolerance, 0, MAX_TOLERANCE_DB, unit="dB", lo_open=True)
        _check_noise(args, params, resolution=0.25)

    def analyse(params, run, experiment, controller, path):
        F = identify.torque_frfs(run, params, experiment["nperseg"])
        fo = F["force_over_current"]
        limit = identify.band_limit(fo, args.tolerance, TORQUE_F_MIN)
        out = {"f_hz": fo.f_hz.tolist(), "run": str(path), "tolerance_db": args.tolerance,
               "within_tolerance_up_to_hz": limit, **{k: v.as_dict() for k, v in F.items()}}
        where = (f"up to {limit:.1f} Hz" if limit == limit else
                 f"nowhere from {TORQUE_F_MIN:g} Hz on")
        return out, (f"torque from the current within {args.tolerance:g} dB of the force "
                     f"sensor {where}, run {path}")

    return _record(
        args, {"config": "tmd"}, identify.torque_experiment, f"torque-{args.bandwidth:g}hz",
        check=check, analyse=analyse, samples=lambda params: _samples(args.duration, params),
        bandwidth=args.bandwidth, duration=args.duration, rms=args.rms, seed=args.seed)
