"""The ``tmd`` command line."""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
from pathlib import Path

from . import __version__
from .files import check_output as _check_output, write_json
from .limits import LimitError, check_number, check_record, check_seed
from .modes import SETUPS, modes, setup_system
from .params import DEFAULT_DIR, ParamsError, load_params, plausible_range
from .ebox import EtherCATBackend, EtherCATError
from .ebox.stop import StopRequest, exit_status, stop_on_signals
from .study import CRITERIA

# argparse takes '-1e1', '-1E-3', '-inf' and '-nan' for options, since its own pattern
# of a negative number (Python 3.11: '^-\d+$|^-\d*\.\d+$') has no exponent.
_NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^-(?:inf|infinity|nan)$",
                              re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """argparse that reads negative numbers in every float form as values, and ends
    with one ``tmd: error: ...`` line (exit status 2) like the commands' own errors."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(2, f"tmd: error: {message} (see '{self.prog} --help')\n")


def _check_plausible(option: str, value, unit: str, lo_open: bool = False):
    """A value of a physical option within the plausible range of its unit (the range
    a parameter file's value of that unit must lie in, tmd.params.PLAUSIBLE)."""
    if value is None:
        return None
    lo, hi = plausible_range(unit)
    return check_number(option, value, lo, hi, unit=unit, lo_open=lo_open)


def _not_for(args, options: dict, what: str) -> None:
    """Refuse the options given (attribute -> option) that do not apply to `what`."""
    given = [opt for attr, opt in options.items()
             if getattr(args, attr, None) is not None and getattr(args, attr) is not False]
    if given:
        raise LimitError(f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not apply "
                         f"to {what}")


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


def _cmd_study(args: argparse.Namespace) -> int:
    import numpy as np

    from . import models, study
    from .simulate import Protocol

    _check_output(args.json)
    if args.kind == "passive":
        _not_for(args, {"Kp2_range": "--Kp2-range", "D2_range": "--D2-range", "k_rod": "--k-rod",
                        "d2": "--d2"}, "a passive study (it maps k_rod and d2: --k-rod-range, "
                 "--d2-range)")
    else:
        _not_for(args, {"k_rod_range": "--k-rod-range", "d2_range": "--d2-range"},
                 "an active study (it maps Kp2 and D2 on a fixed rod: --Kp2-range, --D2-range, "
                 "--k-rod, --d2)")
    check_number("--amplitude", args.amplitude, 0, 1e6, unit="N m", lo_open=True)
    _check_plausible("--k-rod", args.k_rod, "N m/rad")
    _check_plausible("--d2", args.d2, "N m s/rad")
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
        if criterion != "d2":
            raise study.StudyError(f"--criterion {criterion}: a passive study has no controller; "
                                   f"its criterion is d2")
        k_ax, d_ax = study.default_passive_axes(params, args.freq, n)
        if args.k_rod_range:
            k_ax = study.log_axis(*args.k_rod_range, n, "--k-rod-range")
        if args.d2_range:
            d_ax = study.log_axis(*args.d2_range, n, "--d2-range")
        res = study.passive_study(params, args.freq, proto, k_ax, d_ax)
        keys = ("k_rod", "d2")
    else:
        kp_ax, D_ax = study.default_active_axes(params, args.freq, n)
        if args.Kp2_range:
            kp_ax = study.lin_axis(*args.Kp2_range, n, "--Kp2-range")
        if args.D2_range:
            D_ax = study.log_axis(*args.D2_range, n, "--D2-range")
        res = study.active_study(params, args.freq, proto, kp_ax, D_ax, k_rod=args.k_rod,
                                 d2=args.d2, criterion=key)
        keys = ("Kp2", "D2", "k_eff", "d_eff")
    opt, low = res.optimum(), res.min_rms()
    out = {
        "kind": args.kind,
        "freq_hz": args.freq,
        "params": str(params.directory),
        "protocol": proto.as_dict(),
        "criterion": key,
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


def _tune_request(args: argparse.Namespace):
    """The options of ``tmd tune`` as a :class:`tmd.tuning.TuneRequest`."""
    from .tuning import TuneRequest

    return TuneRequest(
        freq=args.freq, rig=args.rig, method=args.method, criterion=args.criterion,
        protocol=args.protocol, iterations=args.iterations,
        start=None if args.start is None else tuple(args.start), disturbance=args.disturbance,
        k_rod=args.k_rod, d2=args.d2, uncertainty=tuple(args.uncertainty),
        decay_time=args.decay_time, window=args.window, settle_max=args.settle_max,
        max_seconds=args.max_seconds, realtime=args.realtime)


def _cmd_tune(args: argparse.Namespace) -> int:
    import tqdm

    from . import tuning

    _check_output(args.json)
    if args.rrd is not None:
        _check_output(args.rrd, "--rrd")
    params = load_params(args.params)
    _check_rig_options(args, runs=args.rig != "model")
    plan = tuning.plan_tuning(_tune_request(args), params)
    req = plan.request
    if req.rig != "model" and args.ideal:  # before the rig opens (an emulated box hides it)
        from .tuning_rig import rig_criterion_key
        from .virtual import Nonidealities

        rig_criterion_key(req.criterion, Nonidealities.none())
    tag = f"tune-{req.method}-{req.criterion}-{req.freq:g}hz"
    log = None
    if req.method != "esc" and (args.rrd is not None or args.live):
        from .rerun_log import TuningLog

        rrd = Path(args.rrd) if args.rrd else Path(args.runs) / f"{tag}.rrd"
        log = TuningLog(rrd, live=args.live, name=tag)
    bar = tqdm.tqdm(total=req.iterations, unit="it", desc=f"tune {req.method} {req.freq:g} Hz",
                    disable=(not sys.stderr.isatty() or str(args.json) == "-"
                             or req.method == "esc"), leave=False)

    def progress(rec):
        bar.update(1)
        bar.set_postfix(Kp2=f"{rec['Kp2']:.4g}", D2=f"{rec['D2']:.3g}", J=f"{rec['J']:.5g}")
        if log is not None:
            log.iteration(rec)

    try:
        if req.rig == "model":
            done = tuning.run_tuning(plan, progress=progress)
        else:
            with stop_on_signals():  # a signal: the outputs ramped to 0 V, the run kept
                backend, label, where, nonideal = _open_rig(args, params, {"config": "tmd"})
                with _closed_after(backend):
                    done = tuning.run_tuning(plan, backend=backend, progress=progress,
                                             observer=None if log is None else log.experiment)
    except BaseException:
        if log is not None:
            log.abandon()
        raise
    finally:
        bar.close()
    out = done.as_dict()
    if done.run is not None:
        controller = {"type": "pd", "K1": params.payload.K1, "D1": params.payload.D1,
                      **dict.fromkeys(("Kp2", "D2"), "dithered" if req.method == "esc"
                                      else "tuned")}
        path = _save(args, params, tag, where, done.run, experiment=done.record,
                     controller=controller, label=label, nonideal=nonideal)
        out.update(run=str(path), backend=label)
    if log is not None:
        out["rrd"] = str(log.close({k: v for k, v in out.items()
                                    if k not in ("experiments", "iterations")}))
    write_json(args.json, out)
    if str(args.json) != "-":
        _print_tuning(args, done, out)
    if done.run is not None and (done.run.aborted or not done.run.valid):
        # the rig's run was stopped or is not valid: a signal's status (130/143), else 1
        return exit_status(failed=True)
    return done.exit_code


def _print_tuning(args, done, out) -> None:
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
    opt, low, mkey = out["grid_optimum"], out["grid_min_rms"], out["model_key"]
    best = "" if req.criterion == "isolation" else (
        f"grid optimum Kp2 = {opt['Kp2']:.5g}, D2 = {opt['D2']:.4g}: {mkey} = "
        f"{opt[mkey]:.5g}, rms theta1 = {opt['rms_theta1']:.4g} rad; ")
    print(f"  the model ({out['model_protocol']}): {best}least payload motion at Kp2 = "
          f"{low['Kp2']:.5g}, D2 = {low['D2']:.4g}: {low['rms_theta1']:.4g} rad")


def _ebox_backend(args, params, rig=None):
    """The E/BOX backend, connected (the box in OP): on `--ifname`, or with
    `--emulate` the emulated box (backed by `rig`, or the virtual TMD rig).

    The backend is closed (the box stepped down to INIT, the master closed) when
    the process exits, if the command did not close it before.
    """
    import atexit

    from . import ethercat
    from .virtual import VirtualRig

    if args.emulate:
        master = ethercat.EmulatedMaster(rig or VirtualRig(params, "tmd", seed=args.seed), params)
    elif not args.ifname:
        who = ("tmd ebox check" if getattr(args, "ebox_command", None) == "check"
               else "--rig ebox")
        raise OSError(f"{who} needs --ifname IF (the network interface of the E/BOX), "
                      "or --emulate to try it without one")
    else:
        master = ethercat.open_master(args.ifname)
    backend = ethercat.EtherCATBackend(master, params, recover=getattr(args, "recover", False))
    if getattr(args, "rt", False):
        from .ebox.loop import RealTime

        if not 1 <= args.rt_priority <= 99:
            raise OSError(f"--rt-priority is a SCHED_FIFO priority, 1 to 99 (40 is SOEM's); got "
                          f"{args.rt_priority}")

        backend.rt = RealTime(priority=args.rt_priority, cpu=args.rt_cpu)
    backend.connect()  # closes the master itself when it fails
    atexit.register(backend._close, quiet=True)
    return backend


#: The fewest cycles `tmd ebox check` reads: fewer say nothing about the timing.
MIN_CHECK_CYCLES = 100


def _cmd_ebox_check(args: argparse.Namespace) -> int:
    import numpy as np

    from .ebox import EBox, pd_controller

    params = load_params(args.params)
    _check_output(args.json)
    check_seed("--seed", args.seed)
    check_number("--max-miss-rate", args.max_miss_rate, 0, 1)
    fs = params.ebox.sample_rate
    check_number("--seconds", args.seconds, MIN_CHECK_CYCLES / fs, unit="s",
                 why=f"a check reads at least {MIN_CHECK_CYCLES} cycles at {fs:g} Hz")
    n = check_record(args.seconds, fs, "--seconds: a check")
    if args.emulate and args.ifname:
        raise LimitError("--emulate and --ifname exclude each other: the emulated box, or the "
                         "one on the interface")
    with stop_on_signals(), _ebox_backend(args, params) as backend:
        slaves = backend.slaves_info
        box = EBox(backend, params)
        run = box.run(pd_controller(), args.seconds, np.zeros((n, 2)), realtime=True,
                      max_miss_rate=args.max_miss_rate)
    out = {"interface": "emulated" if args.emulate else args.ifname, "slaves": slaves,
           "inputs_mean": {name: float(np.mean(run.y[:, i])) for i, (name, _) in
                           enumerate((("theta1", "rad"), ("theta2", "rad"), ("u_shunt", "V"),
                                      ("force", "V")))},
           "timing": run.timing, "valid": run.valid, "aborted": run.aborted,
           "reason": run.reason, "keepalive": dict(backend.idle_stats)}
    t = run.timing
    print(f"E/BOX check on {out['interface']}: {len(slaves)} slave(s)")
    for sl in slaves:
        print(f"  {sl['name']}: hardware {sl['hardware']}, software {sl['software']}")
    if "period_p50" in t:
        print(f"  {t['cycles']} cycles at {box.sample_rate:g} Hz: period p50 "
              f"{t['period_p50'] * 1e6:.0f} us, p99 {t['period_p99'] * 1e6:.0f} us, p99.9 "
              f"{t['period_p999'] * 1e6:.0f} us, max {t['period_max'] * 1e6:.0f} us; late "
              f"against the schedule p99 {t['lateness_p99'] * 1e6:.0f} us, max "
              f"{t['lateness_max'] * 1e6:.0f} us; missed deadlines {t['missed_deadlines']}, "
              f"lost frames {t.get('bus_lost_frames', 0)}, "
              f"working-counter errors {t.get('bus_wkc_errors', 0)}, counter gaps "
              f"{t.get('bus_counter_gaps', 0)}")
    if "rt" in t:
        print(f"  real-time: {t['rt']}")
    print("  " + ("valid" if run.valid and not run.aborted else f"NOT valid: {run.reason}"))
    if args.json:
        write_json(args.json, out)
    return exit_status(failed=run.aborted or not run.valid)


def _cmd_ebox_simulate(args: argparse.Namespace) -> int:
    import time

    from .ebox.softbox import Faults, SoftBox
    from .virtual import VirtualRig

    params = load_params(args.params)
    try:
        faults = Faults.parse(args.faults)
    except ValueError as exc:
        raise OSError(str(exc)) from None
    if not (args.watchdog > 0):
        raise OSError(f"--watchdog must be positive, got {args.watchdog!r} s")
    box = SoftBox(VirtualRig(params, args.config, seed=args.seed), params, faults,
                  watchdog=args.watchdog)
    box.on_state = lambda text: print(f"software E/BOX on {args.ifname}: {text}", flush=True)
    end = time.monotonic() + (args.seconds if args.seconds else float("inf"))

    def ready():
        print(f"software E/BOX on {args.ifname}: ready (watchdog {args.watchdog:g} s"
              f"{', faults ' + args.faults if args.faults else ''})", flush=True)

    # Ctrl-C and SIGTERM end the box; the process's own handlers come back after (a
    # caller of main() in the same process keeps its Ctrl-C).
    try:
        with stop_on_signals(StopRequest()) as stopped:
            box.serve(args.ifname, stop=lambda: stopped.is_set() or time.monotonic() > end,
                      ready=ready)
    except OSError as exc:
        raise OSError(f"cannot serve EtherCAT on {args.ifname!r}: {exc} (root or CAP_NET_RAW "
                      f"needed)") from None
    st = box.stats
    print(f"software E/BOX on {args.ifname}: {st['frames']} frames, {st['pd_frames']} with "
          f"process data, {st['lost']} not answered (faults), {st['trips']} watchdog trips",
          flush=True)
    return 0


@contextlib.contextmanager
def _closed_after(backend):
    """An E/BOX backend is closed (the box stepped down to INIT, the keep-alive ended)
    when the experiment is done, not only when the process exits; a box that does not
    step down is a warning, the run is kept."""
    try:
        yield backend
    finally:
        if isinstance(backend, EtherCATBackend):
            try:
                backend.close()
            except EtherCATError as exc:
                print(f"tmd: warning: {exc}", file=sys.stderr)


def _open_rig(args, params, rig_kw: dict):
    """The rig `args` ask for: the virtual rig built with `rig_kw`, or the E/BOX (real or
    emulated over that rig). Returns the backend, its label, the file-name tag and the
    virtual rig's non-idealities."""
    import dataclasses
    import re

    from .virtual import Nonidealities, VirtualRig

    nonideal = Nonidealities()
    if args.ideal:
        nonideal = dataclasses.replace(Nonidealities.none(), internal_damping=True)
    rig = VirtualRig(params, nonideal=nonideal, seed=args.seed, **rig_kw)
    if args.rig != "ebox":
        return rig, f"virtual:{rig_kw['config']}", "virtual", nonideal
    backend = _ebox_backend(args, params, rig)
    if args.emulate:
        return backend, "ebox-emulated", "ebox-emulated", nonideal
    return (backend, f"ebox:{args.ifname}",
            "ebox-" + re.sub(r"[^A-Za-z0-9_.]+", "_", args.ifname), nonideal)


def _save(args, params, name: str, where: str, run, *, experiment, controller, label,
          nonideal):
    """Record `run` as ``<runs>/<name>-seed<S>[-ideal]-<where>.h5`` (with its .rrd); if
    that exists, the next free ``...-2.h5``: a recording never replaces another unless
    --overwrite asks. Warns when the run was aborted or is not valid."""
    from . import runs

    path = runs.save_run(
        Path(args.runs) / f"{name}-seed{args.seed}{'-ideal' if args.ideal else ''}-{where}.h5",
        run, experiment=experiment, controller=controller, backend=label, seed=args.seed,
        params=params, nonidealities=nonideal.as_dict(), rrd=not args.no_rrd,
        if_exists="replace" if args.overwrite else "number")
    if run.aborted or not run.valid:
        print(f"tmd: warning: {path}: {'aborted' if run.aborted else 'not valid'}: {run.reason}",
              file=sys.stderr)
    return path


def _runs_dir(args) -> Path:
    runs_dir = Path(args.runs)
    if not runs_dir.is_dir():
        raise OSError(f"the runs folder {runs_dir} does not exist")
    return runs_dir


def _check_rig_options(args, runs: bool = True) -> None:
    """The options every command that records a run shares (identify, tune), checked
    before a rig is opened: the seed, the E/BOX's options only with --rig ebox (its
    interface present on this machine), and (with `runs`) the runs folder."""
    import socket

    check_seed("--seed", args.seed)
    if args.rig != "ebox":
        _not_for(args, {"emulate": "--emulate", "ifname": "--ifname", "recover": "--recover"},
                 f"--rig {args.rig} (they are the E/BOX's: --rig ebox)")
    elif args.emulate and args.ifname:
        raise LimitError("--emulate and --ifname exclude each other: the emulated box, or the "
                         "one on the interface")
    elif args.ideal and not args.emulate:
        raise LimitError("--ideal switches the virtual rig's non-idealities off; a real E/BOX "
                         "has its own (use it with --emulate, or --rig virtual)")
    elif not args.emulate:
        if not args.ifname:
            raise LimitError("--rig ebox needs --ifname IF (the network interface of the "
                             "E/BOX), or --emulate to try it without one")
        try:
            socket.if_nametoindex(args.ifname)
        except OSError:
            raise LimitError(f"--ifname: no network interface named {args.ifname!r} on this "
                             f"machine (ip link lists them)") from None
    if runs:
        _runs_dir(args)


def _record(args, rig_kw: dict, experiment_fn, name, check=None, **kwargs):
    """Run an identification experiment on a rig built with `rig_kw` and record it;
    returns the parameters, the run, its settings, the controller and the run file.
    `check(params)` refuses bad options before the rig is opened.

    The file is ``<name>-seed<S>[-ideal]-<backend>.h5`` (see :func:`_save`); it holds
    the backend and when the run was recorded.
    """
    from .ebox import RigLimitError

    params = load_params(args.params)
    _check_output(args.json)
    _check_rig_options(args)
    if not 0 <= args.max_saturation <= 1:
        raise RigLimitError(f"--max-saturation is a share of the samples, between 0 and 1; got "
                            f"{args.max_saturation:g}")
    if check is not None:
        check(params)
    with stop_on_signals():  # Ctrl-C and SIGTERM: the run ramps to 0 V and is kept, aborted
        backend, label, where, nonideal = _open_rig(args, params, rig_kw)
        with _closed_after(backend):
            run, experiment, controller = experiment_fn(params, backend, realtime=args.realtime,
                                                        max_saturation=args.max_saturation,
                                                        **kwargs)
    experiment["rig"] = rig_kw
    path = _save(args, params, name, where, run, experiment=experiment, controller=controller,
                 label=label, nonideal=nonideal)
    return params, run, experiment, controller, path


def _finish(args, out, summary, run):
    """Write the JSON with how the run ended (``valid``, ``aborted``, ``reason``); the
    exit status is 0 only for a complete, valid run (:func:`tmd.ebox.exit_status`)."""
    out = {"valid": bool(run.valid and not run.aborted), "aborted": bool(run.aborted),
           "reason": run.reason, **out}
    write_json(args.json, out)
    if str(args.json) != "-":
        print(f"{summary} -> {args.json}")
    return exit_status(failed=run.aborted or not run.valid)


def _aborted(args, run, path):
    """An aborted run is saved, but not analysed: its record is partial."""
    return _finish(args, {"run": str(path)}, f"run {path} aborted, not analysed: {run.reason}",
                   run)


def _check_gains(args) -> None:
    for option, attr, unit in (("--Kp2", "Kp2", "V/rad"), ("--D2", "D2", "V s/rad")):
        _check_plausible(option, getattr(args, attr), unit)


def _check_noise(args, params, resolution=None) -> None:
    """--duration, --resolution, --rms and --bandwidth of a noise experiment, before
    the rig is opened: the record fits in memory and holds four segments."""
    from .identify import nperseg_for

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
    from .identify import check_ramp_period

    if args.current is not None:
        from .identify import MIN_FIT_COUNTS, min_stiffness_current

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


def _cmd_identify_frf(args: argparse.Namespace) -> int:
    from . import identify

    def check(params):
        _check_gains(args)
        _check_noise(args, params)

    params, run, experiment, controller, path = _record(
        args, {"config": args.config}, identify.frf_experiment, f"frf-{args.config}-kp{args.Kp2:g}-d{args.D2:g}",
        check=check,
        duration=args.duration, rms=args.rms, seed=args.seed, Kp2=args.Kp2, D2=args.D2,
        resolution_hz=args.resolution, payload_controller=args.payload_controller,
        bandwidth=args.bandwidth)
    if run.aborted:
        return _aborted(args, run, path)
    frfs = identify.frfs_from_run(run, experiment["nperseg"])
    out = {"f_hz": frfs["theta1_over_U"].f_hz.tolist(), "run": str(path), "config": args.config,
           "controller": controller, **{k: v.as_dict() for k, v in frfs.items()}}
    return _finish(args, out, f"frf of the {args.config} configuration: {len(out['f_hz'])} lines, "
                              f"run {path}", run)


def _cmd_identify_stiffness(args: argparse.Namespace) -> int:
    from . import identify

    params, run, _, _, path = _record(
        args, identify.static_ramp_rig(1),
        identify.static_ramp_experiment, "static-stiffness", check=lambda p: _check_ramp(args, p),
        dac=1, current=args.current, period=args.period)
    if run.aborted:
        return _aborted(args, run, path)
    fit = identify.stiffness_fit(run, params)
    out = {"k_rod": fit["k_rod"], "offset": fit["offset"], "max_angle": fit["max_angle"],
           "max_torque": fit["max_torque"], "run": str(path)}
    return _finish(args, out, f"K_rod = {fit['k_rod']:.5g} N m/rad from the line fit, run {path}",
                   run)


def _cmd_identify_static_torque(args: argparse.Namespace) -> int:
    from . import identify

    params, run, _, _, path = _record(
        args, identify.static_ramp_rig(2),
        identify.static_ramp_experiment, "static-torque", check=lambda p: _check_ramp(args, p),
        dac=2, current=args.current, period=args.period)
    if run.aborted:
        return _aborted(args, run, path)
    fit = identify.static_torque_fit(run, params)
    out = {k: fit[k] for k in ("force_over_current", "offset", "max_torque_current")}
    out["run"] = str(path)
    return _finish(args, out, f"static torque: force sensor over current = "
                              f"{fit['force_over_current']:.4f}, run {path}", run)


#: `identify torque`: agreement is counted from this frequency [Hz], above the force
#: sensor's AC coupling; and the widest agreement band it takes [dB].
TORQUE_F_MIN = 5.0
MAX_TOLERANCE_DB = 20.0


def _cmd_identify_torque(args: argparse.Namespace) -> int:
    from . import identify

    def check(params):
        check_number("--tolerance", args.tolerance, 0, MAX_TOLERANCE_DB, unit="dB", lo_open=True)
        _check_noise(args, params, resolution=0.25)

    params, run, experiment, _, path = _record(
        args, {"config": "tmd"}, identify.torque_experiment, f"torque-{args.bandwidth:g}hz",
        check=check, bandwidth=args.bandwidth, duration=args.duration, rms=args.rms,
        seed=args.seed)
    if run.aborted:
        return _aborted(args, run, path)
    F = identify.torque_frfs(run, params, experiment["nperseg"])
    fo = F["force_over_current"]
    limit = identify.band_limit(fo, args.tolerance, TORQUE_F_MIN)
    out = {"f_hz": fo.f_hz.tolist(), "run": str(path), "tolerance_db": args.tolerance,
           "within_tolerance_up_to_hz": limit, **{k: v.as_dict() for k, v in F.items()}}
    where = (f"up to {limit:.1f} Hz" if limit == limit else
             f"nowhere from {TORQUE_F_MIN:g} Hz on")
    return _finish(args, out, f"torque from the current within {args.tolerance:g} dB of the "
                              f"force sensor {where}, run {path}", run)


def _cmd_view(args: argparse.Namespace) -> int:
    import subprocess

    from . import rerun_log, runs

    path = Path(args.run)
    rrd = path.with_suffix(".rrd")
    if path.suffix not in (".h5", ".rrd"):
        raise OSError(f"{path}: expected a run file (.h5) or its viewing copy (.rrd)")
    if rrd.exists():
        rerun_log.check_rrd(rrd)
    if not rrd.exists():
        params = load_params(args.params)
        rerun_log.write_rrd(rrd, runs.load_run(path.with_suffix(".h5")),
                            shunt=params.actuators.shunt,
                            force_sensitivity=params.actuators.force_sensitivity)
    cmd = rerun_log.viewer_command(rrd, web=args.web)
    if args.print_only:
        print(" ".join(cmd))
        return 0
    return subprocess.call(cmd)


def _rt_options(p: argparse.ArgumentParser, which: str = "") -> None:
    p.add_argument("--rt", action="store_true",
                   help=f"{which}run the cycle thread under SCHED_FIFO (root or CAP_SYS_NICE), "
                   "as SOEM's ebox example does")
    p.add_argument("--rt-priority", type=int, default=40, metavar="P",
                   help="SCHED_FIFO priority with --rt (40; keep below 50)")
    p.add_argument("--rt-cpu", type=int, metavar="N",
                   help="with --rt, pin the cycle thread to CPU N (one kept free: isolcpus=)")


def _add_params(p: argparse.ArgumentParser, help: str | None = None) -> None:
    """The ``--params DIR`` every command that reads the rig's parameters takes."""
    p.add_argument("--params", default=DEFAULT_DIR, metavar="DIR",
                   help=help or f"parameter directory (default: {DEFAULT_DIR})")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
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
    _add_params(p)
    p.add_argument("--json", action="store_true",
                   help="print a JSON object with poles_hz, zeros_hz, damping, resonance_hz, "
                   "antiresonance_hz (damping is null for poles at the origin)")
    p.set_defaults(func=_cmd_modes)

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
    _add_params(p)
    p.add_argument("--protocol", default="rest-5s", metavar="NAME",
                   help="simulation protocol (default: rest-5s)")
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
    p.add_argument("--json", required=True, metavar="OUT", help="output file ('-': stdout)")
    p.set_defaults(func=_cmd_study)

    # the options of every command that records a run on a rig (identify, tune)
    rig_options = argparse.ArgumentParser(add_help=False)
    rig_options.add_argument("--ifname", metavar="IF",
                             help="--rig ebox: the E/BOX's network interface")
    rig_options.add_argument("--emulate", action="store_true",
                             help="--rig ebox: the emulated E/BOX (bytes over the virtual rig)")
    rig_options.add_argument("--recover", action="store_true",
                             help="--rig ebox: when the box leaves OP, acknowledge and bring it back "
                             "(default: stop the run with 0 V on the outputs)")
    _rt_options(rig_options, "--rig ebox: ")
    _add_params(rig_options)
    rig_options.add_argument("--seed", type=int, default=0,
                             help="seed of the excitation and the noise")
    rig_options.add_argument("--ideal", action="store_true",
                             help="switch the rig's non-idealities off (the rod's damping stays)")
    rig_options.add_argument("--realtime", action="store_true",
                             help="pace the virtual rig to the sample rate (default: as fast as it runs)")
    rig_options.add_argument("--runs", default="data/runs", metavar="DIR",
                             help="where the run file goes (default data/runs)")
    rig_options.add_argument("--no-rrd", action="store_true",
                             help="do not write the .rrd for the viewer")
    rig_options.add_argument("--overwrite", action="store_true",
                             help="replace the run file of the same name (default: a recording never "
                             "replaces another; it gets the next free name, NAME-2.h5, ...)")
    p = sub.add_parser(
        "tune", parents=[rig_options],
        help="self-tune the TMD controller (Kp2, D2) to maximal dissipation",
        description="Tune the TMD's PD gains so that an energy criterion is maximal, with "
        "experiments on the model (chapter 4: each a simulation under --protocol) or on a rig. "
        "Every set is checked before it is commanded, at every corner of the model's "
        "uncertainty (--uncertainty): the effective stiffness stays above 0.2 I2 (2 pi F)^2, "
        "the sampled closed loop with the E-box's delay lets a transient decay to 1 %% within "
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
    from .tuning import CRITERIA as TUNE_CRITERIA, RIGS as TUNE_RIGS, RUNNERS

    p.add_argument("--rig", choices=list(TUNE_RIGS), default="model",
                   help="where the experiments run (default model)")
    p.add_argument("--freq", type=float, required=True, metavar="F",
                   help="disturbance frequency [Hz], 0 < F < Nyquist")
    p.add_argument("--method", choices=list(RUNNERS), default="prior",
                   help="the update law (default prior: the identified model as the prior, "
                   "the rig measuring only its offset and gradient); esc, classic extremum "
                   "seeking, runs on a rig for --max-seconds")
    p.add_argument("--criterion", choices=list(TUNE_CRITERIA), default="mean",
                   help="what is maximized (default mean, the thesis's 4.1): "
                   + "; ".join(f"{k}: {v[1]}" for k, v in TUNE_CRITERIA.items()))
    p.add_argument("--protocol", default="rest-5s", metavar="NAME",
                   help="--rig model: how a run becomes numbers, as in tmd study (default rest-5s)")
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
    p.add_argument("--uncertainty", type=float, nargs=4, default=(0.1, 0.1, 0.05, 1),
                   metavar=("I2", "K_ROD", "GAIN", "DELAY"),
                   help="the model error every set must survive, checked at the box's corners: "
                   "relative half-widths of I2, k_rod and the gain per volt, and extra samples "
                   "of delay (default 0.1 0.1 0.05 1; 0 0 0 0 trusts the parameter files)")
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
                   help="stream the tuning to a Rerun viewer on 127.0.0.1 as it runs (one is "
                   "spawned if none is listening); the .rrd is written as well")
    p.add_argument("--json", required=True, metavar="OUT", help="output file ('-': stdout)")
    p.set_defaults(func=_cmd_tune)

    p = sub.add_parser("identify", help="identification experiments on the rig",
                       description="Identification experiments, run through the E-box interface "
                       "and recorded under data/runs (HDF5, with a .rrd for the viewer).")
    from .ebox import MAX_SATURATION

    common = argparse.ArgumentParser(add_help=False, parents=[rig_options])
    common.add_argument("--rig", choices=["virtual", "ebox"], default="virtual",
                        help="the virtual rig (default) or a connected E/BOX")
    common.add_argument("--max-saturation", type=float, default=MAX_SATURATION, metavar="F",
                        help="share of the samples at the amplifiers' current limit beyond which "
                        f"the run is invalid (default {MAX_SATURATION:g}); an excitation that "
                        "alone reaches it is refused before running")
    common.add_argument("--json", required=True, metavar="OUT", help="output file ('-': stdout)")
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
    q.add_argument("--resolution", type=float, default=0.25, help="frequency resolution [Hz]")
    q.add_argument("--bandwidth", type=float, help="band-limit the noise [Hz] (default: white)")
    q.add_argument("--payload-controller", choices=["pd", "leadlag"], default="pd",
                   help="the payload's controller: its PD or the lead-lag filter (2.14)")
    q.set_defaults(func=_cmd_identify_frf)
    ramp = argparse.ArgumentParser(add_help=False)
    ramp.add_argument("--current", type=float, help="peak current [A] (default 90 %% of the limit)")
    ramp.add_argument("--period", type=float, default=20.0, help="period of the triangle [s]")
    q = idsub.add_parser(
        "stiffness", parents=[common, ramp],
        help="the static angle-torque test: K_rod by a line fit",
        description="The TMD mass held, the payload motor ramped slowly up and down, the torque "
        "read by a static force sensor: K_rod is the slope of torque over angle (2.1.3).")
    q.set_defaults(func=_cmd_identify_stiffness)
    q = idsub.add_parser(
        "static-torque", parents=[common, ramp],
        help="static torque: force sensor against current",
        description="The TMD mass held, the TMD motor ramped slowly: the torque from the shunt "
        "current against a static force sensor (3.5.1, Fig. 3.17).")
    q.set_defaults(func=_cmd_identify_static_torque)
    q = idsub.add_parser(
        "torque", parents=[common], help="torque from the current against the force sensor",
        description="Band-limited noise on the TMD motor; the torque from the shunt voltage "
        "against the force sensor's (3.5.2), and how far up they agree within a tolerance.")
    q.add_argument("--bandwidth", type=float, default=500.0, help="noise bandwidth [Hz] (500)")
    q.add_argument("--tolerance", type=float, default=0.5, help="agreement band [dB] (0.5)")
    q.add_argument("--duration", type=float, default=120.0, help="record length [s] (120)")
    q.add_argument("--rms", type=float, default=1.0, help="excitation rms [V] (1)")
    q.set_defaults(func=_cmd_identify_torque)

    p = sub.add_parser(
        "ebox", help="the real E/BOX over EtherCAT",
        description="The real E/BOX over EtherCAT (through pysoem), and a software E/BOX to "
        "dry-run against (tmd ebox simulate). Wiring: "
        "the E/BOX on its own network interface; encoders 1 and 2 on the payload and the TMD "
        "mass; ADC 1 the TMD motor's shunt voltage, ADC 2 the force sensor; DAC 1 the payload "
        "amplifier, DAC 2 the TMD amplifier. Raw Ethernet needs root or CAP_NET_RAW "
        "(setcap cap_net_raw+ep on the Python binary). Dependable timing at 2048 Hz needs a "
        "PREEMPT_RT kernel and an isolated CPU (isolcpus=, taskset).")
    esub = p.add_subparsers(dest="ebox_command", required=True, metavar="COMMAND")
    q = esub.add_parser("check", help="find the E/BOX, read its inputs, report the cycle timing",
                        description="Brings the E/BOX to OP (PDOs 0x1600/0x1A00 assigned and "
                        "their sizes checked), lists the slaves and their versions (SDO 0x1009, "
                        "0x100A), reads the inputs for a while with the outputs at 0 V, reports "
                        "the cycle statistics (lateness against the schedule, lost frames, "
                        "working-counter errors, counter gaps) and leaves the box in INIT. Needs "
                        "--ifname IF, or --emulate. Exit status 1 when the loop missed too much.")
    q.add_argument("--ifname", metavar="IF", help="network interface of the E/BOX")
    q.add_argument("--emulate", action="store_true", help="check against the emulated E/BOX")
    q.add_argument("--recover", action="store_true",
                   help="when the box leaves OP, acknowledge and bring it back")
    _rt_options(q)
    q.add_argument("--seconds", type=float, default=1.0, help="how long to read (1 s)")
    q.add_argument("--max-miss-rate", type=float, default=1e-3,
                   help="share of missed cycles beyond which the loop is not valid (0.001)")
    _add_params(q)
    q.add_argument("--seed", type=int, default=0, help="seed of the emulated rig's noise")
    q.add_argument("--json", metavar="OUT", help="also write the report as JSON")
    q.set_defaults(func=_cmd_ebox_check)

    q = esub.add_parser(
        "simulate", help="a software E/BOX on a network interface, the virtual rig behind it",
        description="Answer EtherCAT frames on IF as an E/BOX would (ESC registers, SII "
        "EEPROM, AL states, CoE mailbox with the SDO objects, FMMUs, the ~100 ms watchdog), "
        "with the virtual rig behind it: a real master (tmd ebox check --ifname, tmd "
        "identify --rig ebox, tmd tune --rig ebox through SOEM) on the other end of the "
        "link drives it unchanged. Use a veth pair, or a spare NIC cabled to the master's. "
        "Needs root or CAP_NET_RAW. Runs until Ctrl-C or SIGTERM (or --seconds).")
    q.add_argument("--ifname", required=True, metavar="IF", help="network interface to answer on")
    _add_params(q)
    q.add_argument("--config", choices=["tmd", "pato", "payload"], default="tmd",
                   help="the rig behind the box (default tmd)")
    q.add_argument("--seed", type=int, default=0, help="seed of the rig's noise")
    q.add_argument("--watchdog", type=float, default=0.1, metavar="S",
                   help="the sync-manager watchdog [s] (0.1, as the box)")
    q.add_argument("--seconds", type=float, help="stop after this long [s]")
    q.add_argument("--faults", metavar="LIST",
                   help="comma-separated faults for tests: lose:FROM:N (N process-data frames "
                   "from the FROM-th after OP go unanswered), wkc:FROM:N (answered with a "
                   "working counter one short), sdo-abort (the PDO assignment is aborted), "
                   "refuse-map (the mapping's read is aborted)")
    q.set_defaults(func=_cmd_ebox_simulate)

    p = sub.add_parser("view", help="open a recorded run in the Rerun viewer",
                       description="Open a run (its .h5 or .rrd) in the Rerun viewer: theta1, "
                       "theta2, the DAC voltages, the TMD current and the force, with the run's "
                       "settings. A missing .rrd is made from the .h5.")
    p.add_argument("run", metavar="RUN", help="data/runs/NAME.h5 or .rrd")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer on 127.0.0.1 instead of opening a window")
    p.add_argument("--print", dest="print_only", action="store_true",
                   help="print the viewer command instead of running it")
    _add_params(p, help="parameter directory, for the units of a missing .rrd")
    p.set_defaults(func=_cmd_view)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .ebox import RigLimitError
    from .ethercat import EtherCATError
    from .runs import RunFileError
    from .study import StudyError
    from .tuning import TuningError

    from threadpoolctl import threadpool_limits

    try:
        # the studies and the tuner work on stacks of small matrices: a second BLAS
        # thread only slows them, and much so on a machine whose other core is busy
        with threadpool_limits(limits=1, user_api="blas"):
            return args.func(args)
    except (ParamsError, StudyError, TuningError, RigLimitError, RunFileError, OSError,
            EtherCATError, LimitError) as exc:
        print(f"tmd: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
