"""``tmd tune``: self-tune the TMD controller (Kp2, D2), on the model or on a rig."""

from __future__ import annotations

import sys
from pathlib import Path

from ..vocabulary import DEFAULT_PROTOCOL, RIGS, RUNNERS, TUNE_CRITERIA
from ._common import add_json


def register(sub, shared) -> None:
    p = sub.add_parser(
        "tune", parents=[shared["rig"]],
        help="self-tune the TMD controller (Kp2, D2) to maximal dissipation",
        description="Tune the TMD's PD gains so that an energy criterion is maximal, with "
        "experiments on the model (chapter 4: each a simulation under --protocol) or on a rig. "
        "Every set is checked before it is commanded, at every corner of the model's "
        "uncertainty (--uncertainty): the effective stiffness stays above 0.2 I2 (2 pi F)^2, "
        "the sampled closed loop with the E-box's delay lets a transient decay to 1 % within "
        "--decay-time; and the amplifiers stay below their current limit at the disturbance.",
        epilog="methods: prior (the default: the identified model as the prior; the first "
        "set is the model's best safe one, the rig corrects only the model's offset and "
        "gradient, its curvature is the model's; a step costs one experiment, two more "
        "where the points near the centre do not span both gains; on a rig the model is "
        "its sampled twin with the E-box's delay), thesis (the printed Gauss-Newton law "
        "4.3-4.10, 3 experiments an iteration; it steps toward J = 0), newton (a trust-region Newton maximizer, 5-6 "
        "experiments an iteration), esc (classic extremum seeking: sinusoidal dither of the "
        "gains, high-pass, demodulation, integrator; a rig only). Exit status (stop_reason and "
        "exit_code in the JSON): 0 converged (only then); 2 bad input; 3 boundary (the "
        "maximum lies outside the safe set, the tuning stopped on its edge: "
        "active_constraint names it); 4 iterations (the limit reached; extremum seeking: its "
        "run ended); 5 no-progress; 6 refused (the law asked for an unsafe set); 7 nan (a "
        "measurement failed); 8 limit (the amplifiers' current limit); 9 aborted (the rig "
        "stopped); 130 interrupted (Ctrl-C).")
    p.add_argument("--rig", choices=list(RIGS), default="model",
                   help="where the experiments run (default model)")
    p.add_argument("--freq", type=float, required=True, metavar="F",
                   help="disturbance frequency [Hz], 0 < F < Nyquist")
    p.add_argument("--method", choices=list(RUNNERS), default="prior",
                   help="the update law (default prior: the identified model as the prior, "
                   "the rig measuring only its offset and gradient); esc, classic extremum "
                   "seeking, runs on a rig for --max-seconds")
    p.add_argument("--criterion", choices=list(TUNE_CRITERIA), metavar="NAME",
                   help="what is maximized (default mean-corrected: the thesis's 4.1, on a "
                   "rig from signals corrected by the identified actuator lead and encoder "
                   "resonance; with --ideal, mean): "
                   + "; ".join(f"{k}: {v[1]}" for k, v in TUNE_CRITERIA.items())
                   + ". On a rig mean, rms, partial, total and extracted are biased (their "
                   "measured peak lies off the true one): the JSON's criterion_bias says so")
    p.add_argument("--protocol", default=DEFAULT_PROTOCOL, metavar="NAME",
                   help=f"--rig model: how a run becomes numbers, as in tmd study (default "
                   f"{DEFAULT_PROTOCOL})")
    p.add_argument("--iterations", type=int, default=15, metavar="N",
                   help="at most N iterations (default 15)")
    p.add_argument("--start", type=float, nargs=2, metavar=("KP2", "D2"),
                   help="start gains Kp2 [V/rad] and D2 [V s/rad] (default: 20 %% below the tuned "
                   "stiffness, 5 %% damping, made safe)")
    p.add_argument("--disturbance", type=float, metavar="V",
                   help="disturbance amplitude on the payload's DAC [V] (default half the "
                   "amplifiers' range); the current check is made at it")
    p.add_argument("--k-rod", type=float, metavar="K",
                   help="rod stiffness k_rod [N m/rad] (default from tmd.toml)")
    p.add_argument("--d2", type=float, metavar="D",
                   help="rod damping d2 [N m s/rad] (default from tmd.toml)")
    p.add_argument("--uncertainty", type=float, nargs=4,
                   metavar=("I2", "K_ROD", "GAIN", "DELAY"),
                   help="the model error every set must survive, checked at the box's corners: "
                   "relative half-widths of I2, k_rod and the gain per volt, and extra samples "
                   "of delay (default on a rig 0.1 0.1 0.05 1; on the model, which is the "
                   "plant, 0 0 0 0, the parameter files trusted)")
    p.add_argument("--decay-time", type=float, default=2.0, metavar="S",
                   help="every set's closed loop, at every corner of --uncertainty, must let a "
                   "transient decay to 1 %% within S seconds (default 2)")
    p.add_argument("--window", type=float, default=1.0, metavar="S",
                   help="a rig: the measuring window of each experiment [s] (1, at least 10 "
                   "periods)")
    p.add_argument("--settle-max", type=float, default=3.0, metavar="S",
                   help="a rig: the longest wait after a gain change [s] (3); the wait is the "
                   "decay to 1 %% of the slowest mode of the sampled closed loop with the "
                   "E-box's delay")
    p.add_argument("--max-seconds", type=float, default=600.0, metavar="S",
                   help="a rig: the run's planned length at most [s] (600)")
    p.add_argument("--rrd", metavar="PATH",
                   help="log the tuning (iterations, experiments, signals) to this .rrd")
    p.add_argument("--live", action="store_true",
                   help="stream the tuning as it runs to a Rerun viewer this command starts "
                   "on a fresh port of 127.0.0.1 (never to another listener); the .rrd is "
                   "written as well")
    add_json(p)
    p.set_defaults(func=run)


def _request(args):
    """The options of ``tmd tune`` as a :class:`tmd.tuning.TuneRequest`."""
    from ..tuning import TuneRequest

    criterion = args.criterion
    if criterion is None:  # the unbiased criterion; with --ideal there is nothing to correct
        criterion = "mean" if args.rig != "model" and args.ideal else "mean-corrected"
    return TuneRequest(
        freq=args.freq, rig=args.rig, method=args.method, criterion=criterion,
        protocol=args.protocol, iterations=args.iterations,
        start=None if args.start is None else tuple(args.start), disturbance=args.disturbance,
        k_rod=args.k_rod, d2=args.d2,
        uncertainty=None if args.uncertainty is None else tuple(args.uncertainty),
        decay_time=args.decay_time, window=args.window, settle_max=args.settle_max,
        max_seconds=args.max_seconds, realtime=args.realtime,
        ideal=bool(args.rig != "model" and args.ideal))


def run(args) -> int:
    import tqdm

    from .. import tuning
    from ..ebox.stop import exit_status
    from ..files import check_output, write_json
    from ..params import load_params
    from ..recording import Recording, RigOptions, check_json, closed_after

    check_json(args.json)
    if args.rrd is not None:
        check_output(args.rrd, "--rrd")
    params = load_params(args.params)
    plan = tuning.plan_tuning(_request(args), params)
    req = plan.request
    options = RigOptions.from_args(args)
    # the model records no run: only the options, not the runs folder
    options.check(samples=plan.samples, runs=req.rig != "model")
    if req.rig != "model" and args.ideal:  # before the rig opens (an emulated box hides it)
        from ..tuning_rig import rig_criterion_key
        from ..virtual import Nonidealities

        rig_criterion_key(req.criterion, Nonidealities.none())
    if req.criterion_bias:
        _warn(f"--criterion {req.criterion} is biased on a rig: {req.criterion_bias}")
    tag = f"tune-{req.method}-{req.criterion}-{req.freq:g}hz"
    log = None
    if req.method != "esc" and (args.rrd is not None or args.live):
        from ..rerun_log import TuningLog

        rrd = Path(args.rrd) if args.rrd else Path(args.runs) / f"{tag}.rrd"
        with _warnings_as_tmds():
            log = TuningLog(rrd, live=args.live, name=tag)
    bar = tqdm.tqdm(total=req.iterations, unit="it", desc=f"tune {req.method} {req.freq:g} Hz",
                    disable=(not sys.stderr.isatty() or str(args.json) == "-"
                             or req.method == "esc"), leave=False)

    def progress(rec):
        bar.update(1)
        bar.set_postfix(Kp2=f"{rec['Kp2']:.4g}", D2=f"{rec['D2']:.3g}", J=f"{rec['J']:.5g}")
        if log is not None:
            log.iteration(rec)

    if req.rig == "model":
        try:
            done = tuning.run_tuning(plan, progress=progress)
        except BaseException:
            if log is not None:
                log.abandon()
            raise
        finally:
            bar.close()
        out = done.as_dict()
        _close_log(log, out)
        write_json(args.json, out)
        if str(args.json) != "-":
            _print(args, done, out)
        return done.exit_code
    # a rig: from before it opens until the JSON is written, a signal ramps the outputs
    # to 0 V and the run is kept (tmd.recording)
    with Recording(options, params) as rec:
        try:
            backend = rec.open_rig({"config": "tmd"})
            with closed_after(backend):
                done = tuning.run_tuning(plan, backend=backend, progress=progress,
                                         observer=None if log is None else log.experiment)
        except BaseException:
            if log is not None:
                log.abandon()
            raise
        finally:
            bar.close()
        rec.saving()
        out = done.as_dict()
        if done.run is not None:
            controller = {"type": "pd", "K1": params.payload.K1, "D1": params.payload.D1,
                          **dict.fromkeys(("Kp2", "D2"), "dithered" if req.method == "esc"
                                          else "tuned")}
            path = rec.save(tag, done.run, experiment=done.record, controller=controller)
            out.update(run=str(path), backend=rec.label)
        out["plant"] = rec.plant_info
        if rec.plant_info is not None:  # the truth is known: judge the tuning on it
            from ..tuning.judge import judge_on_plant

            commanded = [m.point for m in getattr(done.result, "experiments", [])]
            out["on_plant"] = judge_on_plant(plan, rec.plant, done.result.point, commanded)
        _close_log(log, out)
        write_json(args.json, out)
        if str(args.json) != "-":
            _print(args, done, out)
        if done.run is not None and (done.run.aborted or not done.run.valid):
            # the rig's run was stopped or is not valid: a signal's status (128 + n), else 1
            return exit_status(failed=True)
        return exit_status() if exit_status() != 0 else done.exit_code


def _summary(out: dict) -> dict:
    return {k: v for k, v in out.items() if k not in ("experiments", "iterations")}


def _close_log(log, out: dict) -> None:
    """Write the tuning's .rrd; one that cannot be written (a full disk) is a warning,
    and the tuning's JSON is kept."""
    from ..errors import TmdError

    if log is None:
        return
    try:
        with _warnings_as_tmds():
            out["rrd"] = str(log.close(_summary(out)))
    except (TmdError, OSError) as exc:
        out["rrd"] = None
        _warn(f"the tuning's log {log.path} was not written ({exc}); the tuning is in the "
              f"JSON")


def _warn(text: str) -> None:
    try:
        print(f"tmd: warning: {text}", file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


class _warnings_as_tmds:
    """The library's RuntimeWarnings (the live viewer's) as one ``tmd: warning:`` line."""

    def __enter__(self):
        import warnings

        self._catch = warnings.catch_warnings(record=True)
        self._seen = self._catch.__enter__()
        warnings.simplefilter("always", RuntimeWarning)

    def __exit__(self, *exc):
        self._catch.__exit__(*exc)
        for w in self._seen:
            _warn(str(w.message))


def _print(args, done, out) -> None:
    req, res, key = done.plan.request, done.result, done.key
    where = f"on the {req.rig} at {req.freq:g} Hz ({key})"
    if req.method == "esc":
        print(f"tune esc {where}: {res.stop_reason} after {out['rig_seconds']:.0f} rig-seconds "
              f"-> {args.json}")
        print(f"  Kp2 = {res.point.Kp2:.5g} V/rad, D2 = {res.point.D2:.4g} V s/rad: {key} = "
              f"{res.J:.5g}; run {out['run']}")
        return
    print(f"tune {req.method} {where}: {res.stop_reason} after {len(res.iterations)} "
          f"iterations, {len(res.experiments)} experiments, {res.rig_seconds:.1f} rig-seconds "
          f"-> {args.json}")
    print(f"  Kp2 = {res.point.Kp2:.5g} V/rad, D2 = {res.point.D2:.4g} V s/rad "
          f"(k_eff = {res.k_eff:.4g} N m/rad, d_eff = {res.d_eff:.3g} N m s/rad): "
          f"{key} = {res.J:.5g}, rms theta1 = {res.rms_theta1:.4g} rad")
    if "run" in out:
        print(f"  controller off: rms theta1 = {out['rms_theta1_controller_off']:.4g} rad; "
              f"run {out['run']}")
    judged = out.get("on_plant")
    if judged is not None and judged["optimum"] is not None:
        opt, jk = judged["optimum"], judged["key"]
        share = judged["share_of_optimum"]
        print(f"  on the true plant (--plant): optimum Kp2 = {opt['Kp2']:.5g}, D2 = "
              f"{opt['D2']:.4g}: {jk} = {opt[jk]:.5g}; the result reaches "
              + ("-" if share is None else f"{share:.4f}") + " of it; "
              f"{len(judged['unsafe_commanded'])} of {judged['commanded']} commanded sets "
              f"fail the plant's decay rule")
    opt, low, mkey = out["grid_optimum"], out["grid_min_rms"], out.get("model_key")
    if opt is None:
        print(f"  the model's reference: {out['reference_unavailable']}")
        return
    best = "" if req.criterion == "isolation" else (
        f"grid optimum Kp2 = {opt['Kp2']:.5g}, D2 = {opt['D2']:.4g}: {mkey} = "
        f"{opt[mkey]:.5g}, rms theta1 = {opt['rms_theta1']:.4g} rad; ")
    print(f"  the model ({out['model_protocol']}): {best}least payload motion at Kp2 = "
          f"{low['Kp2']:.5g}, D2 = {low['D2']:.4g}: {low['rms_theta1']:.4g} rad")
