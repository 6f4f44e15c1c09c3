"""``tmd ebox``: the real E/BOX over EtherCAT (``check``), and a software E/BOX to
dry-run against (``simulate``)."""

from __future__ import annotations

import dataclasses

from ..limits import LimitError, check_number, check_record, check_seed
from ._common import add_params, plant_options, rt_options


def register(sub, shared) -> None:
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
    rt_options(q)
    q.add_argument("--seconds", type=float, default=1.0, help="how long to read (1 s)")
    q.add_argument("--max-miss-rate", type=float, default=1e-3,
                   help="share of missed cycles beyond which the loop is not valid (0.001)")
    add_params(q)
    q.add_argument("--seed", type=int, default=0, help="seed of the emulated rig's noise")
    q.add_argument("--json", metavar="OUT", help="also write the report as JSON")
    q.set_defaults(func=run_check)

    q = esub.add_parser(
        "simulate", help="a software E/BOX on a network interface, the virtual rig behind it",
        description="Answer EtherCAT frames on IF as an E/BOX would (ESC registers, SII "
        "EEPROM, AL states, CoE mailbox with the SDO objects, FMMUs, the ~100 ms watchdog), "
        "with the virtual rig behind it: a real master (tmd ebox check --ifname, tmd "
        "identify --rig ebox, tmd tune --rig ebox through SOEM) on the other end of the "
        "link drives it unchanged. Use a veth pair, or a spare NIC cabled to the master's. "
        "Needs root or CAP_NET_RAW. Runs until Ctrl-C or SIGTERM (or --seconds).")
    q.add_argument("--ifname", required=True, metavar="IF", help="network interface to answer on")
    add_params(q)
    q.add_argument("--config", choices=["tmd", "pato", "payload"], default="tmd",
                   help="the rig behind the box (default tmd)")
    q.add_argument("--seed", type=int, default=0, help="seed of the rig's noise")
    plant_options(q)
    q.add_argument("--watchdog", type=float, default=0.1, metavar="S",
                   help="the sync-manager watchdog [s] (0.1, as the box)")
    q.add_argument("--seconds", type=float, help="stop after this long [s] (default: until "
                   "stopped)")
    q.add_argument("--faults", metavar="LIST",
                   help="comma-separated faults for tests: lose:FROM:N (N process-data frames "
                   "from the FROM-th after OP go unanswered), wkc:FROM:N (answered with a "
                   "working counter one short), sdo-abort (the PDO assignment is aborted), "
                   "refuse-map (the mapping's read is aborted)")
    q.set_defaults(func=run_simulate)


#: The fewest cycles `tmd ebox check` reads: fewer say nothing about the timing.
MIN_CHECK_CYCLES = 100


def run_check(args) -> int:
    import numpy as np

    from ..ebox import EBox, exit_status, pd_controller, stop_on_signals
    from ..files import check_output, write_json
    from ..params import load_params
    from ..recording import RigOptions, open_ebox

    params = load_params(args.params)
    check_output(args.json)
    check_seed("--seed", args.seed)
    check_number("--max-miss-rate", args.max_miss_rate, 0, 1)
    fs = params.ebox.sample_rate
    check_number("--seconds", args.seconds, MIN_CHECK_CYCLES / fs, unit="s",
                 why=f"a check reads at least {MIN_CHECK_CYCLES} cycles at {fs:g} Hz")
    n = check_record(args.seconds, fs, "--seconds: a check")
    if args.emulate and args.ifname:
        raise LimitError("--emulate and --ifname exclude each other: the emulated box, or the "
                         "one on the interface")
    if not (args.emulate or args.ifname):
        raise LimitError("tmd ebox check needs --ifname IF (the network interface of the "
                         "E/BOX), or --emulate to try it without one")
    options = dataclasses.replace(RigOptions.from_args(args), rig="ebox")
    with stop_on_signals(), open_ebox(options, params) as backend:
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
        print(f"  {sl['name']} (product code {sl.get('product', '?')}): hardware "
              f"{sl['hardware']}, software {sl['software']}")
        if "settings" in sl:  # 0x8001, read in PRE-OP
            st = sl["settings"]
            print(f"    settings 0x8001: ADC summation filters {st['adc_sum'][0]} and "
                  f"{st['adc_sum'][1]} (the inputs are divided by them), encoder mode "
                  f"{st['encoder_mode']} (counts)")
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


def run_simulate(args) -> int:
    import time

    from ..ebox import StopRequest, stop_on_signals
    from ..ebox.softbox import Faults, SoftBox
    from ..params import load_params
    from ..plant import resolve_plant
    from ..virtual import VirtualRig

    if args.seconds is not None:
        check_number("--seconds", args.seconds, 0, unit="s", lo_open=True)
    check_seed("--seed", args.seed)
    params = load_params(args.params)
    try:
        faults = Faults.parse(args.faults)
    except ValueError as exc:  # it names --faults itself
        raise LimitError(str(exc)) from None
    if not (args.watchdog > 0):
        raise LimitError(f"--watchdog must be positive, got {args.watchdog!r} s")
    plant, plant_info = resolve_plant(params, args.plant, args.plant_spread, args.plant_seed)
    box = SoftBox(VirtualRig(plant, args.config, seed=args.seed), params, faults,
                  watchdog=args.watchdog)
    if plant_info is not None:
        print(f"software E/BOX on {args.ifname}: the rig behind it is a plant of its own: "
              f"{plant_info['differs_from_params']}", flush=True)
    box.on_state = lambda text: print(f"software E/BOX on {args.ifname}: {text}", flush=True)
    end = time.monotonic() + (float("inf") if args.seconds is None else args.seconds)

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
    # stopped by a signal: 128 + n, as the epilog says (its own request's, not the process's)
    return 128 + int(stopped.signum) if stopped.signum is not None else 0
