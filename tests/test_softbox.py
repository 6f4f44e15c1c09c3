"""Real SOEM (pysoem 1.1.13) against the software E/BOX, over a veth pair inside a
private network namespace that each test makes and removes. Only raw EtherCAT frames
cross the link (IPv6 is off in the namespace, no address is set).

The tests assert function -- states, objects, runs saved, how each fault ends --
never latency: the machines are shared, and SOEM busy-waits a core while it waits
for a frame. The software box runs under SCHED_FIFO where it can (it blocks in
recv, so it takes the CPU only to answer a frame); the master at normal priority.
Without root (no namespaces, no raw sockets) they skip and say why.
"""

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

import tmd
from conftest import SHARED_MACHINE_WATCHDOG
from tmd import runs
from tmd.ebox.driver import ENUMERATION_PAUSE

pytestmark = pytest.mark.long

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]
PARAMS = tmd.load_params()


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root: network namespaces and raw sockets (CI runs as root)"
    if shutil.which("ip") is None:
        return "needs iproute2's ip"
    try:
        import pysoem  # noqa: F401
    except ImportError:
        return "needs pysoem (requirements.lock)"
    return None


class Link:
    """A private namespace with a veth pair: the master's end and the box's end."""

    def __init__(self):
        self.ns = f"tmdsb-{uuid.uuid4().hex[:8]}"
        self.master_if, self.box_if = "ecm0", "ecs0"
        self.box = None

    def ip(self, *args):
        subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)

    def __enter__(self):
        self.ip("netns", "add", self.ns)
        try:
            subprocess.run(["ip", "netns", "exec", self.ns, "sysctl", "-qw",
                            "net.ipv6.conf.all.disable_ipv6=1",
                            "net.ipv6.conf.default.disable_ipv6=1"], check=True,
                           capture_output=True, timeout=30)
            self.ip("-n", self.ns, "link", "add", self.master_if, "type", "veth", "peer", "name",
                    self.box_if)
            for i in (self.master_if, self.box_if):
                self.ip("-n", self.ns, "link", "set", i, "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc):
        self.stop_box()
        subprocess.run(["ip", "netns", "del", self.ns], capture_output=True, timeout=30)

    def run(self, *args, timeout=120, **kw):
        """`python -m tmd ARGS` in the namespace."""
        return subprocess.run(["ip", "netns", "exec", self.ns, PY, "-m", "tmd", *args],
                              capture_output=True, text=True, timeout=timeout, cwd=ROOT, **kw)

    def popen(self, *args):
        return subprocess.Popen(["ip", "netns", "exec", self.ns, PY, "-m", "tmd", *args],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=ROOT)

    def start_box(self, *extra, watchdog=SHARED_MACHINE_WATCHDOG):
        """The box, with the watchdog of a shared machine unless a test of the watchdog
        gives the real box's 0.1 s (tests/conftest.py)."""
        rt = ["chrt", "-f", "10"] if shutil.which("chrt") else []
        self.box = subprocess.Popen(
            ["ip", "netns", "exec", self.ns, *rt, PY, "-m", "tmd", "ebox", "simulate",
             "--ifname", self.box_if, "--watchdog", str(watchdog), "--seconds", "120", *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        line = self.box.stdout.readline()  # "software E/BOX on ecs0: ready ..."
        if "ready" not in line:
            self.box.kill()
            raise RuntimeError(f"the software box did not start: {line}{self.box.stderr.read()}")
        return self.box

    def wait_box(self, what: str, timeout=60.0):
        """Read the box's lines until one says `what` (a state: "OP")."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            line = self.box.stdout.readline()
            if not line:
                break
            if line.rstrip().endswith(": " + what):
                return
        raise AssertionError(f"the software box never said {what!r}")

    def stop_box(self):
        if self.box is not None and self.box.poll() is not None:
            err = self.box.stderr.read()
            assert self.box.returncode in (0, 143, -9) and not err.strip(), \
                f"the software box failed ({self.box.returncode}): {err}"
        if self.box is not None and self.box.poll() is None:
            self.box.send_signal(signal.SIGTERM)
            try:
                self.box.wait(10)
            except subprocess.TimeoutExpired:
                self.box.kill()
                self.box.wait()
        self.box = None


def _make_link():
    why = _why_not()
    if why:
        pytest.skip(why)
    try:
        return Link().__enter__()
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot make a network namespace with a veth pair here: "
                    f"{exc.stderr.decode(errors='replace').strip()}")


@pytest.fixture
def link():
    ln = _make_link()
    try:
        yield ln
    finally:
        ln.__exit__()


@pytest.fixture(scope="module")
def box_link():
    """One namespace and one software box (no faults) for the tests of function."""
    ln = _make_link()
    try:
        ln.start_box()
        yield ln
    finally:
        ln.__exit__()


def _tmd(link, *args):
    """`tmd ARGS` in this process, its sockets opened in the link's namespace (saves a
    Python start-up per test); returns the exit status."""
    from tmd import cli

    with _InNamespace(link.ns):
        return cli.main(list(args))


def _only_run(folder: Path):
    (h5,) = sorted(folder.glob("*.h5"))
    return runs.load_run(h5)


def _ends_aborted(code, folder, why):
    """A fault's end: non-zero exit, a saved run marked aborted with the reason, 0 V
    last commanded."""
    assert code not in (0, 2), code
    rec = _only_run(folder)
    assert rec.run.aborted and why in rec.run.reason, rec.run.reason
    assert rec.run.dac[-1].tolist() == [0.0, 0.0]
    return rec


def _frf(link, folder, duration="3"):
    return ("identify", "frf", "--rig", "ebox", "--ifname", link.master_if, "--duration",
            duration, "--resolution", "2", "--runs", str(folder), "--no-rrd", "--json",
            str(folder / "o.json"))


# ------------------------------------------------------------- function


def test_ebox_check_through_soem(box_link, tmp_path):
    out = tmp_path / "check.json"
    code = _tmd(box_link, "ebox", "check", "--ifname", box_link.master_if, "--seconds", "0.5",
                "--json", str(out))
    assert code in (0, 1)  # 1: the timing missed its bound (a busy machine)
    doc = json.loads(out.read_text())
    assert doc["slaves"][0]["name"] == "E/BOX" and doc["slaves"][0]["software"] == "2.1"
    # the real box's product code, read by SOEM from the software box's SII
    assert doc["slaves"][0]["product"] == "0x01107001"
    assert doc["slaves"][0]["settings"] == {"adc_sum": [1, 1], "encoder_mode": 0, "read": True}
    assert doc["timing"]["cycles"] == 1024 and not doc["aborted"]


def test_identify_frf_through_soem(box_link, tmp_path):
    code = _tmd(box_link, *_frf(box_link, tmp_path))
    assert code in (0, 1)
    doc = json.loads((tmp_path / "o.json").read_text())
    rec = _only_run(tmp_path)
    assert rec.backend == f"ebox:{box_link.master_if}" and not rec.run.aborted, rec.run.reason
    assert rec.run.y.shape[0] == 3 * int(PARAMS.ebox.sample_rate)
    assert len(doc["f_hz"]) == 513 and doc["aborted"] is False
    assert np.std(rec.run.y[:, 0]) > 0  # the rig behind the box moved under the noise


def test_tune_through_soem_at_33_hz(box_link, tmp_path):
    out = tmp_path / "tune.json"
    code = _tmd(box_link, "tune", "--rig", "ebox", "--ifname", box_link.master_if, "--freq", "33",
                "--iterations", "1", "--window", "0.35", "--settle-max", "0.2",
                "--max-seconds", "20", "--runs", str(tmp_path), "--no-rrd", "--json", str(out))
    assert code in (0, 1)
    doc = json.loads(out.read_text())
    rec = _only_run(tmp_path)
    assert rec.backend == f"ebox:{box_link.master_if}" and not rec.run.aborted, rec.run.reason
    assert len(doc["experiments"]) >= 3 and np.isfinite(doc["J"])


# ------------------------------------------------------------- faults


def test_lost_frames_through_soem(link, tmp_path):
    link.start_box("--faults", "lose:300:40")
    rec = _ends_aborted(_tmd(link, *_frf(link, tmp_path)), tmp_path, "without a good exchange")
    assert rec.run.timing["bus_lost_frames"] >= 10


def test_working_counter_errors_through_soem(link, tmp_path):
    link.start_box("--faults", "wkc:300:40")
    rec = _ends_aborted(_tmd(link, *_frf(link, tmp_path)), tmp_path, "without a good exchange")
    assert rec.run.timing["bus_wkc_errors"] >= 10


@pytest.mark.parametrize("faults", [(), ("--faults", "keep-wkc")])
def test_a_master_stalled_past_the_watchdog(link, tmp_path, faults):
    """The master's process stopped (SIGSTOP) for four watchdog periods: the box drops to
    SAFE-OP+ERROR; the driver sees it (on the next frame; with keep-wkc, a box that keeps
    its working counter whole there, at its next read of the AL state) and ends the run.
    Old: with keep-wkc the run went on blind and was saved not aborted."""
    link.start_box(*faults, watchdog=0.1)  # the real box's
    proc = link.popen(*_frf(link, tmp_path, "6"))
    link.wait_box("OP")
    time.sleep(1.0)  # cycling in the run
    py = _child_python(proc.pid)
    os.kill(py, signal.SIGSTOP)
    time.sleep(0.4)
    os.kill(py, signal.SIGCONT)
    proc.communicate(timeout=60)
    rec = _ends_aborted(proc.returncode, tmp_path, "left OP")
    assert "SAFE-OP+ERROR" in rec.run.reason and "0x001B" in rec.run.reason


def test_the_box_ended_mid_run(link, tmp_path):
    import threading

    box = link.start_box()

    def kill_when_cycling():
        link.wait_box("OP")
        time.sleep(1.0)
        box.kill()  # the box's process ends

    t = threading.Thread(target=kill_when_cycling, daemon=True)
    t.start()
    code = _tmd(link, *_frf(link, tmp_path, "6"))
    t.join()
    box.wait()
    _ends_aborted(code, tmp_path, "without a good exchange")


@pytest.mark.parametrize("fault, message", [
    ("sdo-abort,stream-default", "cannot assign PDO 0x1600 to 0x1C12:01"),
    ("refuse-map", "mapping the process data failed: SDO 0x1C12:00 aborted"),
])
def test_bring_up_faults_are_one_clear_line(link, tmp_path, capsys, fault, message):
    """The box refuses the PDO assignment or the mapping: no run starts (nothing is
    commanded); one line says why, exit 2."""
    link.start_box("--faults", fault)
    code = _tmd(link, *_frf(link, tmp_path))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    assert not list(tmp_path.glob("*.h5"))


@pytest.mark.parametrize("faults", ["stream-default", "sdo-abort"])
def test_the_pdos_are_assigned_in_coes_order_or_found_assigned(link, tmp_path, faults):
    """The software box keeps CoE's rule (an entry only while :00 is 0): from the stream
    mapping the driver assigns 0x1600/0x1A00 (:00 = 0, :01, :00 = 1), and a box that
    refuses every write to the assignment but holds the right PDOs runs (old: SOEM's
    ebox.c order, :01 alone, which a strict box aborts, and a refusal ended the run
    before it started whatever the box held)."""
    link.start_box("--faults", faults)
    code = _tmd(link, *_frf(link, tmp_path, "2"))
    assert code in (0, 1), code  # 1: a busy machine missed deadlines
    assert _only_run(tmp_path).run.y.shape[0] == 2 * 2048


def _child_python(pid: int) -> int:
    """The python under `ip netns exec` (it execs, so usually `pid` itself)."""
    for _ in range(100):
        try:
            exe = os.readlink(f"/proc/{pid}/exe")
        except OSError:
            exe = ""
        if "python" in exe:
            return pid
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        if children:
            pid = int(children[0])
            continue
        time.sleep(0.05)
    return pid


# ------------------------------------------------------------- the stand-ins follow SOEM


_libc = ctypes.CDLL(None, use_errno=True)
CLONE_NEWNET = 0x40000000


class _InNamespace:
    """Run this thread in the namespace while inside (sockets opened there stay there)."""

    def __init__(self, ns):
        self.ns = ns

    def __enter__(self):
        self._home = os.open("/proc/self/ns/net", os.O_RDONLY)
        fd = os.open(f"/run/netns/{self.ns}", os.O_RDONLY)
        try:
            if _libc.setns(fd, CLONE_NEWNET) != 0:
                raise OSError(ctypes.get_errno(), "setns")
        finally:
            os.close(fd)

    def __exit__(self, *exc):
        _libc.setns(self._home, CLONE_NEWNET)
        os.close(self._home)


#: How often :func:`_observe` asks for the enumeration (a try is 20 ms and a pause).
ENUMERATION_TRIES = 1000


def _observe(m, sdo_error, watchdog):
    """What the backend relies on, through a pysoem-shaped master `m` (opened), whose
    box trips after `watchdog` seconds without process data."""
    from tmd import ethercat as ec

    seen = {}
    # SOEM waits 20 ms for the enumeration's answer, which a busy host can miss: the
    # backend tries ENUMERATION_ATTEMPTS times, ENUMERATION_PAUSE apart. What is observed
    # here is what comes after, so this tries until the box (which said "ready") has
    # answered once: at load 16, with the box in a Python process of its own, tries for
    # 10 s all missed. The bound only ends a test whose box is gone.
    tries = 0
    while True:
        seen["slaves"] = m.config_init()
        tries += 1
        if seen["slaves"] > 0 or tries >= ENUMERATION_TRIES:
            break
        time.sleep(ENUMERATION_PAUSE)
    assert seen["slaves"] > 0, f"no slave enumerated in {tries} tries (config_init: " \
        f"{seen['slaves']})"
    s = m.slaves[0]
    seen["name"] = s.name
    seen["preop"] = m.state_check(ec.PREOP, 2_000_000)
    seen["input_before_map"] = len(s.input)
    try:
        s.sdo_read(0x5555, 0)
        seen["missing"] = "no error"
    except sdo_error as exc:
        seen["missing"] = hex(exc.abort_code)
    for index, pdo in ((0x1C12, 0x1600), (0x1C13, 0x1A00)):  # CoE's order, as the driver
        for sub, data in ((0, b"\x00"), (1, pdo.to_bytes(2, "little")), (0, b"\x01")):
            s.sdo_write(index, sub, data)
    try:  # an entry while :00 is 1: a strict box (the software box) aborts it
        s.sdo_write(0x1C12, 1, (0x1600).to_bytes(2, "little"))
        seen["entry_while_assigned"] = "taken"
    except sdo_error as exc:
        seen["entry_while_assigned"] = hex(exc.abort_code)
    m.config_map()
    seen["sizes"] = (len(s.output), len(s.input), m.expected_wkc)
    seen["safeop"] = m.state_check(ec.SAFEOP, 2_000_000)
    for _ in range(5):
        m.send_processdata()
        m.receive_processdata(2000)
    m.state = ec.OP
    m.write_state()
    for _ in range(200):
        m.send_processdata()
        m.receive_processdata(2000)
        if m.state_check(ec.OP, 1000) == ec.OP:
            break
    m.send_processdata()
    seen["op_wkc"] = m.receive_processdata(2000)  # a frame in OP
    time.sleep(watchdog + 0.3)  # no frames: the watchdog trips
    seen["read_state_after_trip"] = m.read_state()
    seen["slave_state_after_trip"] = s.state
    seen["al_status_after_trip"] = hex(s.al_status)
    seen["state_check_after_trip"] = m.state_check(ec.OP, 10_000)
    seen["master_state_after_check"] = m.state
    m.state = ec.INIT | ec.STATE_ACK
    m.write_state()
    seen["init_after_ack"] = m.state_check(ec.INIT, 2_000_000)
    m.close()
    try:  # pysoem: NetworkInterfaceNotOpenError "... has been closed ..."
        m.read_state()
        seen["read_state_after_close"] = "no error"
    except Exception as exc:  # noqa: BLE001 - which one differs; that it raises does not
        seen["read_state_after_close"] = f"raises, says closed: {'closed' in str(exc)}"
    return seen


def test_the_emulator_and_the_stand_in_follow_real_soem(box_link):
    """The list from the issue: read_state/state_check values, master.state with the
    error bit, al_status after a trip, SdoError for a missing object, the input
    before mapping, calls after close(). Each fake must give what SOEM gives on the
    software box."""
    import pysoem

    from tmd import ethercat as ec
    from tmd.virtual import VirtualRig

    sys.path.insert(0, str(Path(__file__).parent))
    from test_ethercat import FakeMaster, SdoError

    with _InNamespace(box_link.ns):
        real_m = pysoem.Master()
        real_m.open(box_link.master_if)
    real = _observe(real_m, pysoem.SdoError, SHARED_MACHINE_WATCHDOG)
    emu = ec.EmulatedMaster(VirtualRig(PARAMS, "tmd", seed=0), PARAMS, watchdog=0.1)
    emulated = _observe(emu, ec.EmulatedSdoError, 0.1)
    fake = FakeMaster()
    fake.open("fake0")
    stand_in = _observe(fake, SdoError, 0.1)
    for name, seen in (("emulator", emulated), ("stand-in", stand_in)):
        diff = {k: (real[k], seen.get(k)) for k in real if seen.get(k) != real[k]}
        assert not diff, f"{name} differs from SOEM: {diff}"
