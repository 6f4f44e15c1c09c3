"""The loop (tmd.ebox.loop): how every run stops (Ctrl-C, SIGTERM, a fault: one path),
the pace of the ramp, stalls without catch-up bursts, gains that cannot run, and
nothing heavy in the cycle thread. Each test names the fault of the old loop it pins."""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

import tmd
from tmd import cli, runs
from tmd.ebox import (RAMP_SECONDS, STOP, EBox, EmulatedMaster, EtherCATBackend, RigLimitError,
                      StopRequest, exit_status, leadlag_controller, pd_controller,
                      stop_on_signals)
from tmd.ebox.controllers import LinearController
from tmd.virtual import Nonidealities, VirtualRig

PARAMS = tmd.load_params()
FS = PARAMS.ebox.sample_rate
T = 1.0 / FS


@pytest.fixture(autouse=True)
def _clear_stop():
    STOP.clear()
    yield
    STOP.clear()


@pytest.fixture
def emulated():
    """A connected backend on the emulated E/BOX (its watchdog 2 s: a shared machine
    may stall a test for 100 ms)."""
    rig = VirtualRig(PARAMS, "tmd", Nonidealities(), seed=1)
    b = EtherCATBackend(EmulatedMaster(rig, PARAMS, watchdog=2.0), PARAMS)
    b.connect()
    yield b
    b.close()


def _signal_when(ready, signum, delay=0.2, timeout=60.0):
    """From a helper thread: once `ready()` holds, wait `delay` and send `signum` to
    this process (the main thread gets it, as a terminal's Ctrl-C)."""

    def run():
        end = time.monotonic() + timeout
        while not ready() and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(delay)
        os.kill(os.getpid(), signum)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _thread_alive(name):
    return lambda: any(t.name == name and t.is_alive() for t in threading.enumerate())


# ------------------------------------------------------------- stopping a run


def test_ctrl_c_in_the_caller_keeps_a_paced_run(emulated):
    """Old loop: Thread.join interrupted by KeyboardInterrupt (CPython 90882) left the
    live loop marked finished: KeyError 'run', the run lost, the loop still cycling."""
    calls = []

    def ctl(y, fs):
        calls.append(1)
        return np.array([1.0, -0.5])

    # Python's own Ctrl-C handler, put back afterwards: a suite started in the
    # background by a non-interactive shell (nohup ... &) inherits SIGINT ignored, and
    # the Ctrl-C then never reached this run (two loaded runs of the suite failed so)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    # The Ctrl-C comes after 200 cycles, however long a busy machine takes to run
    # them, into a run long enough that it is still going then.
    n = int(60 * FS)
    try:
        t = _signal_when(lambda: len(calls) >= 200, signal.SIGINT, delay=0.0)
        r = EBox(emulated, PARAMS).run(ctl, 60.0, np.zeros((n, 2)), realtime=True)
        t.join()
    finally:
        signal.signal(signal.SIGINT, old)
    # what a failure needs to be read (it failed once in 3 busy runs of the suite, with
    # the run not aborted): how far the run got, its reason, the calls at the signal
    seen = (r.y.shape[0], r.reason, len(calls), r.timing.get("miss_rate"))
    assert r.aborted and "Ctrl-C" in r.reason and 0 < r.y.shape[0] < n, seen
    assert np.all(r.dac[-1] == 0.0)
    assert not _thread_alive("ebox-loop")()  # the loop ended before run() returned


def test_sigterm_is_a_stop_request_not_the_end_of_the_process(emulated):
    """Old: SIGTERM was handled nowhere; nothing was saved, the box waited for its
    watchdog."""
    n = int(60 * FS)  # still running when the signal comes, however busy the machine
    with stop_on_signals():
        t = _signal_when(_thread_alive("ebox-loop"), signal.SIGTERM, delay=0.3)
        r = EBox(emulated, PARAMS).run(pd_controller(), 60.0, np.zeros((n, 2)), realtime=True)
        t.join()
    assert r.aborted and "SIGTERM" in r.reason and r.y.shape[0] < n
    assert STOP.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored on leaving


def test_a_signal_stops_the_runs_inside_the_block_not_a_later_one():
    """Old: the process's stop request stayed set after the block, so every later run
    of the same process outside one (a notebook's, or the next test's in an xdist
    worker: test_tuning_corrected failed so) aborted at sample 0."""
    with stop_on_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        assert STOP.is_set()
    assert exit_status() == 128 + signal.SIGTERM  # what the command returns
    n = 512
    r = EBox(VirtualRig(PARAMS), PARAMS).run(pd_controller(), n / FS, np.zeros((n, 2)),
                                             per_sample=True)
    assert not r.aborted and r.y.shape[0] == n, r.reason


def test_a_stop_ramps_to_zero_paced_at_the_cycle_rate(emulated):
    """Old: the ramp's 102 steps went out back to back, in 10.5 ms instead of 50 ms."""
    sent = []
    exchange = emulated.exchange

    def timed(u):
        sent.append((time.perf_counter(), np.array(u, dtype=float)))
        return exchange(u)

    emulated.exchange = timed
    stop = StopRequest()
    calls = {"n": 0}

    def ctl(y, fs):
        calls["n"] += 1
        if calls["n"] == 100:
            stop.request("test stop")
        return np.array([2.0, -1.0])

    r = EBox(emulated, PARAMS).run(ctl, 1.0, np.zeros((int(FS), 2)), realtime=True, stop=stop)
    assert r.aborted and "test stop" in r.reason
    ramp = sent[-int(RAMP_SECONDS * FS):]
    assert np.allclose(ramp[-1][1], 0.0) and np.allclose(ramp[0][1], [2.0, -1.0], atol=0.05)
    assert ramp[-1][0] - ramp[0][0] >= 0.9 * RAMP_SECONDS  # paced: ~50 ms, never faster


def test_a_fault_takes_the_same_path_as_a_stop(emulated):
    calls = {"n": 0}

    def ctl(y, fs):
        calls["n"] += 1
        if calls["n"] == 50:
            raise ZeroDivisionError("boom")
        return np.array([1.0, 0.0])

    r = EBox(emulated, PARAMS).run(ctl, 0.5, np.zeros((int(0.5 * FS), 2)), realtime=True)
    assert r.aborted and "ZeroDivisionError" in r.reason and r.dac[-1].tolist() == [0.0, 0.0]
    assert emulated.master.read_state() == 8  # still in OP, the keep-alive has it again


def test_the_compiled_path_obeys_a_stop_request():
    """Old: the compiled kernel ran to its end whatever came (a Ctrl-C waited for it,
    then killed the process); it now runs in chunks and polls the stop request."""

    class After(StopRequest):
        def __init__(self, polls):
            super().__init__()
            self.polls = polls

        def is_set(self):
            self.polls -= 1
            if self.polls <= 0 and not super().is_set():
                self.request("test stop")
            return super().is_set()

    rig = VirtualRig(PARAMS, "tmd", seed=0)
    n = int(20 * FS)
    r = EBox(rig, PARAMS).run(pd_controller(K1=PARAMS.payload.K1, D1=PARAMS.payload.D1), 20.0,
                              np.full((n, 2), 0.3), stop=After(3))
    assert r.aborted and "test stop" in r.reason and 0 < r.y.shape[0] < n
    assert r.dac[-1].tolist() == [0.0, 0.0] and r.excitation.shape[0] == r.y.shape[0]
    full = EBox(rig, PARAMS).run(pd_controller(K1=PARAMS.payload.K1, D1=PARAMS.payload.D1), 20.0,
                                 np.full((n, 2), 0.3))
    m = r.y.shape[0]
    np.testing.assert_array_equal(r.y, full.y[:m])  # the chunks are the one kernel's run


def test_end_run_after_a_stop_request_is_an_abort(emulated):
    """Old: a Ctrl-C during a tuning ended its run through the tuner's EndRun, saved as
    a normal end."""
    from tmd.ebox import EndRun

    stop = StopRequest()

    def ctl(y, fs):
        if stop.is_set():
            raise EndRun("the tuner is done")
        stop.request("interrupted by Ctrl-C (SIGINT)")
        return np.zeros(2)

    r = EBox(emulated, PARAMS).run(ctl, 0.5, np.zeros((int(0.5 * FS), 2)), stop=stop)
    assert r.aborted and "Ctrl-C" in r.reason


# ------------------------------------------------------------- gains and stalls


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_gains_that_are_not_finite_are_refused(bad):
    """Old: --Kp2 nan recorded a run of NaN outputs marked valid (the compiled path
    skipped the check)."""
    with pytest.raises(RigLimitError, match="finite"):
        pd_controller(Kp2=bad)
    c = pd_controller()
    with pytest.raises(RigLimitError, match="finite"):
        c.set(D2=bad)
    assert c.gains["D2"] == 0.0
    with pytest.raises(RigLimitError, match="not finite"):  # a build that yields NaN
        LinearController(lambda g, fs: (np.zeros((1, 1)), np.zeros((1, 4)),
                                        np.zeros((2, 1)), np.full((2, 4), np.nan))).reset(FS)


def test_a_nan_gain_on_the_command_line_is_a_clear_error(tmp_path, capsys):
    code = cli.main(["identify", "frf", "--Kp2", "nan", "--duration", "8", "--resolution", "1",
                     "--runs", str(tmp_path), "--json", str(tmp_path / "o.json")])
    err = capsys.readouterr().err
    # refused before the run starts, naming the option and the value
    assert code == 2 and err.startswith("tmd: error:") and "--Kp2" in err and "nan" in err
    assert err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_after_a_gap_the_derivative_uses_the_real_spacing():
    """A ramp theta2 = c t seen with 9 cycles missed: the TMD PD's D2 term must be
    D2 c, not (9 + 1) D2 c as the backward difference over the gap gives."""
    D2, c = 0.01, 2.0
    pd = pd_controller(D2=D2)
    pd.reset(FS)
    y = lambda k: np.array([0.0, c * k * T, 0.0, 0.0])  # noqa: E731
    pd(y(0), FS)
    pd(y(1), FS)
    pd.skip(9, y(1), y(11), FS)
    u = pd(y(11), FS)
    np.testing.assert_allclose(u[1], -D2 * c, rtol=1e-9)  # dac2 = Kp2 e + D2 de/dt, e = th1 - th2
    plain = pd_controller(D2=D2)
    plain.reset(FS)
    plain(y(0), FS), plain(y(1), FS)
    np.testing.assert_allclose(plain(y(11), FS)[1], -10 * D2 * c, rtol=1e-9)


def test_a_gain_change_is_built_outside_the_loop_and_swapped_in():
    """Old: set() left the lead-lag's rebuild (0.2 ms median, 12.5 ms at worst) to the
    next call in the cycle thread."""
    builds = []

    def counting(g, fs):
        builds.append(threading.current_thread().name)
        return leadlag_controller(**g)._build(g, fs)

    c = LinearController(counting, K1=2.6, zero_hz=32.4, pole_hz=100.0, Kp2=0.0, D2=0.0)
    c.reset(FS)
    prepared = c.prepare(Kp2=-3.0)  # in the tuner's thread
    n = len(builds)
    c.swap(prepared)
    c(np.zeros(4), FS)  # the loop: no build
    assert len(builds) == n and c.gains["Kp2"] == -3.0


# ------------------------------------------------------------- the commands


def _load_only_run(folder):
    (h5,) = sorted(folder.glob("*.h5"))
    return runs.load_run(h5)


def test_ctrl_c_during_identify_on_the_virtual_rig_keeps_the_run(tmp_path, monkeypatch):
    """Old: a Ctrl-C in the compiled kernel was ignored or killed Python; now the run
    ends at the next chunk, is saved aborted with 0 V at its end, and the exit is 130."""
    started = threading.Event()
    run_linear = VirtualRig.run_linear

    def flagged(self, controller, exc, stop):
        def polled():  # the kernel is about to run its first chunk
            started.set()
            return stop()

        return run_linear(self, controller, exc, stop=polled)

    monkeypatch.setattr(VirtualRig, "run_linear", flagged)
    t = _signal_when(started.is_set, signal.SIGINT, delay=0.05)
    out = tmp_path / "o.json"
    code = cli.main(["identify", "frf", "--duration", "3000", "--runs", str(tmp_path),
                     "--no-rrd", "--json", str(out)])
    t.join()
    rec = _load_only_run(tmp_path)
    doc = json.loads(out.read_text())
    assert code == 130 and doc["aborted"] and doc["valid"] is False
    assert rec.run.aborted and "SIGINT" in rec.run.reason
    assert rec.run.y.shape[0] < int(3000 * FS) and rec.run.dac[-1].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_a_paced_identify_keeps_the_run(tmp_path, signum):
    out = tmp_path / "o.json"
    t = _signal_when(_thread_alive("ebox-loop"), signum, delay=0.3)
    code = cli.main(["identify", "frf", "--realtime", "--duration", "20", "--resolution", "1",
                     "--runs", str(tmp_path), "--no-rrd", "--json", str(out)])
    t.join()
    doc = json.loads(out.read_text())
    rec = _load_only_run(tmp_path)
    assert code == 128 + signum and doc["aborted"] and doc["valid"] is False
    assert rec.run.aborted and signal.Signals(signum).name in rec.run.reason
    assert rec.run.dac[-1].tolist() == [0.0, 0.0] and 0 < rec.run.y.shape[0] < int(20 * FS)


def test_sigterm_during_tune_on_the_box_keeps_the_run(tmp_path, monkeypatch):
    from tmd.ebox import emulator

    monkeypatch.setattr(emulator, "WATCHDOG", 2.0)  # a shared machine stalls for 100 ms
    out = tmp_path / "o.json"
    t = _signal_when(_thread_alive("tuning-loop"), signal.SIGTERM, delay=1.0)
    code = cli.main(["tune", "--rig", "ebox", "--emulate", "--freq", "33", "--iterations", "3",
                     "--runs", str(tmp_path), "--no-rrd", "--json", str(out)])
    t.join()
    doc = json.loads(out.read_text())
    rec = _load_only_run(tmp_path)
    assert code == 143 and doc["aborted"] and doc["valid"] is False
    assert rec.run.aborted and "SIGTERM" in rec.run.reason
    assert rec.run.dac[-1].tolist() == [0.0, 0.0]


def test_an_invalid_run_exits_non_zero_and_says_so(tmp_path):
    """Old: a run at the current limit in 99 % of its samples exited 0."""
    out = tmp_path / "o.json"
    code = cli.main(["identify", "frf", "--Kp2", "-400", "--duration", "8", "--resolution", "1",
                     "--runs", str(tmp_path), "--no-rrd", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert code == 1 and doc["valid"] is False and doc["aborted"] is False
    assert "invalid" in doc["reason"]


def test_tune_live_without_a_viewer_keeps_the_tuning(tmp_path, monkeypatch, capsys):
    """Old: --live with no viewer reachable raised from the gRPC flush at the end and
    the tuning was lost."""
    from tmd import rerun_log

    monkeypatch.setattr(rerun_log, "rerun_executable", lambda: "/nonexistent/rerun")
    rrd, out = tmp_path / "t.rrd", tmp_path / "t.json"
    code = cli.main(["tune", "--freq", "33", "--iterations", "1", "--live", "--rrd",
                     str(rrd), "--json", str(out)])
    warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warned) == 1 and warned[0].startswith("tmd: warning: --live: cannot start "
                                                     "the Rerun viewer")
    # one iteration stops on the iteration limit: its documented code, the tuning kept
    from tmd.tuning import EXIT_CODES

    result = json.loads(out.read_text())
    assert code == EXIT_CODES[result["stop_reason"]] and rrd.stat().st_size > 0
    assert result["rrd"] == str(rrd)


def test_ebox_simulate_gives_the_process_its_ctrl_c_back():
    """Old: `tmd ebox simulate` put in SIGINT and SIGTERM handlers that only appended to a
    list, and never restored them: called in-process (a script calling tmd.cli.main,
    the test suite), every later Ctrl-C in that process was swallowed. The box serves on
    loopback for 0.2 s here (as root; without root it fails to open the socket, after
    the same handlers went in)."""
    from conftest import run_tmd

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    proc = run_tmd("ebox", "simulate", "--ifname", "lo", "--seconds", "0.2")
    assert proc.returncode in (0, 2), proc.stderr
    assert {s: signal.getsignal(s) for s in before} == before
