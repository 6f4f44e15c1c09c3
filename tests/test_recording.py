"""Every command keeps its run, whatever stops it (tmd.recording): a signal at each phase
of a recording (the experiment, the .h5, the .rrd, the JSON), one to three times, and
outside a recording (the model stage, a study); the runs folder checked before the
experiment; the viewer's command and the live stream.

Signals are sent by the process to itself from inside the phase under test (a wrapper
of the library function that phase calls), so each lands where it is meant to,
whatever the scheduler does."""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
from pathlib import Path

import pytest

from conftest import run_tmd
from tmd import identify, recording, rerun_log, runs

STIFF = ["identify", "stiffness", "--period", "1"]


def _kill_in(monkeypatch, module, name, signals):
    """Wrap ``module.name`` so that it sends `signals` to this process before it runs."""
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        for s in signals:
            os.kill(os.getpid(), s)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".tmp"))


@pytest.mark.parametrize("phase", ["experiment", "h5", "rrd", "json"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_in_any_phase_keeps_the_run_and_its_json(tmp_path, monkeypatch, phase, sig):
    """Old: SIGHUP mid-run killed the process with no run; a signal while the .h5 was
    written left no run and a .h5.*.tmp; one while the .rrd was written kept the .h5,
    with a traceback or a .rrd.*.tmp, and no JSON."""
    from tmd.ebox.stop import SIGNAL_NAMES

    where = {"experiment": (identify, "static_ramp_experiment"), "h5": (runs, "save_run"),
             "rrd": (rerun_log, "view_copy"), "json": (recording, "write_json")}[phase]
    _kill_in(monkeypatch, *where, [sig])
    runs_dir, out = tmp_path / "runs", tmp_path / "out.json"
    runs_dir.mkdir()
    proc = run_tmd(*STIFF, "--runs", runs_dir, "--json", out)
    assert proc.returncode == 128 + sig, proc.stderr
    assert "Traceback" not in proc.stderr
    doc = json.loads(out.read_text())
    (h5,) = runs_dir.glob("*.h5")
    assert doc["run"] == str(h5)
    recorded = runs.load_run(h5)
    if phase == "experiment":  # cut at once: kept, marked aborted with the signal's name
        assert recorded.run.y.shape[0] == 0 and not h5.with_suffix(".rrd").exists()
        assert "holds no samples (stopped before the first): no viewing copy" in proc.stderr
        assert doc["aborted"] and recorded.run.aborted
        assert SIGNAL_NAMES[sig] in doc["reason"] and "k_rod" not in doc
    else:  # the run was complete: analysed, and the status still says a signal came
        assert h5.with_suffix(".rrd").is_file()
        assert not doc["aborted"] and doc["valid"]
        assert doc["k_rod"] == pytest.approx(0.26, rel=0.05)
    assert _leftovers(tmp_path) == []


def test_three_signals_while_the_files_are_written_still_keep_everything(tmp_path,
                                                                         monkeypatch):
    """Old: a second Ctrl-C 0.05-0.5 s after the first gave a traceback from `import
    rerun`, and the third raised KeyboardInterrupt wherever the process was."""
    _kill_in(monkeypatch, runs, "save_run", [signal.SIGINT] * 3)
    _kill_in(monkeypatch, rerun_log, "view_copy", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
    runs_dir, out = tmp_path / "runs", tmp_path / "out.json"
    runs_dir.mkdir()
    proc = run_tmd(*STIFF, "--runs", runs_dir, "--json", out)
    assert proc.returncode == 130 and "Traceback" not in proc.stderr  # the first signal's
    assert json.loads(out.read_text())["valid"]
    assert len(list(runs_dir.glob("*.h5"))) == 1 and len(list(runs_dir.glob("*.rrd"))) == 1
    assert _leftovers(tmp_path) == []


def test_the_escape_is_the_fifth_ctrl_c_of_an_experiment_never_one_of_the_save():
    """Three presses stop a run and keep it; the fifth gives up for a loop that hangs;
    while the files are written no number of presses interrupts."""
    from tmd.ebox.stop import STOP

    params = __import__("tmd").load_params()
    with recording.Recording(recording.RigOptions(), params):
        for _ in range(4):
            os.kill(os.getpid(), signal.SIGINT)
        assert STOP.is_set()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between two bytecodes
                pass
    with recording.Recording(recording.RigOptions(), params) as rec:
        rec.saving()
        for _ in range(10):
            os.kill(os.getpid(), signal.SIGINT)
        assert STOP.reason.startswith("interrupted by Ctrl-C")


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_signal_in_the_model_stage_is_one_line_and_leaves_no_file(tmp_path, monkeypatch,
                                                                    sig, code):
    """Old: SIGTERM and SIGHUP killed `tmd tune` mid-tuning leaving a .tmp, and Ctrl-C in
    the model or safety stage printed a KeyboardInterrupt traceback."""
    from tmd import tuning

    _kill_in(monkeypatch, tuning, "run_tuning", [sig])
    out, rrd = tmp_path / "t.json", tmp_path / "t.rrd"
    proc = run_tmd("tune", "--freq", "30", "--iterations", "1", "--rrd", rrd, "--json", out)
    assert proc.returncode == code and proc.stderr.strip().splitlines() == [
        f"tmd: stopped by {signal.Signals(sig).name}; nothing was recorded"]
    assert not out.exists() and not rrd.exists() and _leftovers(tmp_path) == []


def test_ctrl_c_in_a_study_is_one_line(tmp_path, monkeypatch):
    from tmd import study

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(study, "passive_study", interrupted)
    out = tmp_path / "s.json"
    proc = run_tmd("study", "passive", "--freq", "30", "--grid", "3", "--json", out)
    assert proc.returncode == 130
    assert proc.stderr.strip() == "tmd: interrupted by Ctrl-C (SIGINT); nothing was recorded"
    assert not out.exists()


def _no_experiment(monkeypatch):
    def refused(*args, **kwargs):
        raise AssertionError("the experiment ran before the runs folder was checked")

    monkeypatch.setattr(identify, "static_ramp_experiment", refused)


def test_a_read_only_runs_folder_is_refused_before_the_experiment(tmp_path, monkeypatch,
                                                                  read_only_dir):
    """Old: `identify stiffness` ran the whole experiment into a read-only --runs, then
    failed 'cannot write' (only is_dir() was checked; root writes through mode bits)."""
    _no_experiment(monkeypatch)
    proc = run_tmd(*STIFF, "--runs", read_only_dir, "--json", tmp_path / "o.json")
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"tmd: error: the runs folder {read_only_dir} cannot be "
                                   f"written: Read-only file system")


def test_a_runs_folder_without_room_is_refused_before_the_experiment(tmp_path, monkeypatch,
                                                                     small_disk):
    """Old: on a 64 KiB tmpfs `identify frf` segfaulted (exit 139) after the run, leaving a
    69 KB .tmp. A 120 s record of 245760 samples needs up to 43 MB with its .rrd."""
    _no_experiment(monkeypatch)
    proc = run_tmd(*STIFF, "--period", "60", "--runs", small_disk, "--json", tmp_path / "o.json")
    assert proc.returncode == 2 and "MB free; the run and its viewing copy need up to" in \
        proc.stderr
    need = 2 * 60 * 2048 * recording.RUN_BYTES_PER_SAMPLE + recording.RUN_BYTES_EXTRA
    assert f"need up to {need / 1e6:.3g} MB" in proc.stderr
    assert list(small_disk.iterdir()) == []


def test_a_viewing_copy_that_does_not_fit_is_a_warning_and_the_run_is_kept(tmp_path,
                                                                           small_disk):
    """The .h5 first: a full disk for the .rrd (a real 64 KiB tmpfs) costs the viewing
    copy only; `tmd view` makes it again. Old: exit 1 and no JSON."""
    from tmd.ebox import Run

    import numpy as np

    n = 400  # a run whose .h5 fits in 64 KiB, with an .rrd that does not
    run = Run(2048.0, np.random.default_rng(0).normal(size=(n, 4)),
              np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)))
    filler = small_disk / "filler"
    params = __import__("tmd").load_params()
    h5 = runs.save_run(small_disk / "r.h5", run, experiment={}, controller={}, backend="test",
                       seed=0, params=params)
    size = h5.stat().st_size
    h5.unlink()
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    filler.write_bytes(b"\0" * max(0, free - size - 8192))
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        path = recording.save(small_disk / "r.h5", run, params=params, experiment={},
                              controller={}, backend="test", seed=0)
    assert runs.load_run(path).run.y.shape == (n, 4)
    assert not path.with_suffix(".rrd").exists()
    assert "the viewing copy" in err.getvalue() and "was not written" in err.getvalue()
    assert _leftovers(small_disk) == []


# ------------------------------------------------------------------ the viewer


def test_the_viewer_gets_the_path_after_a_double_dash_and_the_venvs_rerun(tmp_path,
                                                                          monkeypatch):
    """Old: a file named --bind=0.0.0.0.h5 became an option of the viewer, and a `rerun`
    earlier on PATH was taken before the environment's own."""
    fake = tmp_path / "bin"
    fake.mkdir()
    (fake / "rerun").write_text("#!/bin/sh\nexit 0\n")
    (fake / "rerun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    cmd = rerun_log.viewer_command(tmp_path / "--bind=0.0.0.0.rrd", web=True)
    assert cmd[0] == str(Path(sys.executable).parent / "rerun")
    assert cmd[-2:] == ["--", str(tmp_path / "--bind=0.0.0.0.rrd")]
    assert cmd[1:4] == ["--web-viewer", "--bind", "127.0.0.1"]


def test_the_live_stream_goes_only_to_the_viewer_it_started(monkeypatch):
    """Old: `tmd tune --live` sent its stream to whatever listened on 127.0.0.1:9876.
    Here another process holds the port the viewer was to take: nothing is streamed to
    it, the tuning goes to its file only."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(("127.0.0.1", 0))
    listener.listen(4)
    listener.settimeout(0.0)
    port = listener.getsockname()[1]
    monkeypatch.setattr(rerun_log, "_free_port", lambda: port)
    try:
        got, problem = rerun_log._live_viewer(wait=30)
        assert got is None and "another process" in problem or "exited" in problem
        with pytest.raises(BlockingIOError):
            listener.accept()  # no connection was made to the stranger
    finally:
        listener.close()


def test_the_live_viewer_listens_as_a_child_of_the_command(tmp_path, monkeypatch):
    """The listener the stream goes to is a socket of the viewer this process started
    (a stand-in that listens as `rerun --bind 127.0.0.1 --port P` does: no display
    here)."""
    viewer = tmp_path / "rerun"
    viewer.write_text(f"#!{sys.executable}\n"
                      "import socket, sys, time\n"
                      "port = int(sys.argv[sys.argv.index('--port') + 1])\n"
                      "s = socket.socket(); s.bind(('127.0.0.1', port)); s.listen(1)\n"
                      "time.sleep(60)\n")
    viewer.chmod(0o755)
    monkeypatch.setattr(rerun_log, "rerun_executable", lambda: str(viewer))
    port, problem = rerun_log._live_viewer(wait=60)
    try:
        assert problem is None and rerun_log._listener_inodes(port)
    finally:
        import subprocess

        subprocess.run(["pkill", "-f", str(viewer)], check=False)


def test_an_early_stop_of_an_frf_keeps_its_run_json_and_status(tmp_path, monkeypatch):
    """Old (Rig-ready, 2): Ctrl-C in the first seconds of `identify frf` exited 2 with
    "a record of 2460 samples is too short for segments of 8192": the viewing copy
    computed the FRFs of the partial record, and the 130, the warning and the JSON were
    lost. Here the stop comes at sample 2460 (the loop's own stop request, set from the
    excitation's generator as a signal would set it)."""
    from tmd.ebox import loop

    original = loop.EBox.run

    def stopped_at(self, controller, duration, exc, **kw):
        def stopping(y, fs, k=[0]):
            k[0] += 1
            if k[0] == 2460:
                os.kill(os.getpid(), signal.SIGINT)
            return controller(y, fs)
        stopping.reset = getattr(controller, "reset", None) or (lambda fs: None)
        return original(self, stopping, duration, exc, **kw)

    monkeypatch.setattr(loop.EBox, "run", stopped_at)
    runs_dir, out = tmp_path / "runs", tmp_path / "o.json"
    runs_dir.mkdir()
    proc = run_tmd("identify", "frf", "--duration", "30", "--runs", runs_dir, "--json", out)
    assert proc.returncode == 130 and "Traceback" not in proc.stderr, proc.stderr
    doc = json.loads(out.read_text())
    assert doc["aborted"] and "f_hz" not in doc
    (h5,) = runs_dir.glob("*.h5")
    assert runs.load_run(h5).run.y.shape[0] == 2461  # up to the sample that saw the stop
    assert h5.with_suffix(".rrd").is_file()
    assert "aborted" in proc.stderr and "too short" not in proc.stderr


# ------------------------------------------------------- the review's signal windows


def test_a_second_ctrl_c_while_the_first_is_handled_is_only_noted(tmp_path, monkeypatch):
    """Old: two SIGINT 1 ms apart outside a recording gave a traceback from main's own
    clean-up (6 of 6 tries in review)."""
    from tmd import cli, study

    def interrupted(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # the first press, through main's handler
        raise AssertionError("the first Ctrl-C did not interrupt")

    say = cli._say

    def say_after_another(text):
        os.kill(os.getpid(), signal.SIGINT)  # the second press, while the first is handled
        say(text)

    monkeypatch.setattr(study, "passive_study", interrupted)
    monkeypatch.setattr(cli, "_say", say_after_another)
    proc = run_tmd("study", "passive", "--freq", "30", "--grid", "3", "--json",
                   tmp_path / "s.json")
    assert proc.returncode == 130 and "Traceback" not in proc.stderr


def test_a_signal_as_a_recording_ends_names_what_was_written(tmp_path, monkeypatch):
    """Old: a SIGHUP just after the JSON was written said "nothing was recorded" (or, in
    a tqdm's __del__, exited 0 with an ignored exception) though the run, its .rrd and
    the JSON were all there."""
    original = recording.Recording.__exit__

    def then_hup(self, *exc):
        out = original(self, *exc)
        os.kill(os.getpid(), signal.SIGHUP)
        return out

    monkeypatch.setattr(recording.Recording, "__exit__", then_hup)
    runs_dir, out = tmp_path / "runs", tmp_path / "o.json"
    runs_dir.mkdir()
    proc = run_tmd(*STIFF, "--runs", runs_dir, "--json", out)
    assert proc.returncode == 129 and "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    (h5,) = runs_dir.glob("*.h5")
    assert last.startswith("tmd: stopped by SIGHUP; its files were written: ") and str(h5) in last
    assert json.loads(out.read_text())["valid"]


def test_ctrl_c_while_the_command_line_is_imported_is_one_line(monkeypatch, capsys):
    """Old: a Ctrl-C in the first 0.02-0.12 s (1.5 s at load 11), while `tmd.cli` was
    imported, printed a KeyboardInterrupt traceback; SIGTERM and SIGHUP killed silently."""
    import importlib.abc

    from tmd import _start

    class Interrupting(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name == "tmd.cli":
                raise KeyboardInterrupt  # as a press in the middle of the import
            return None

    for name in [m for m in sys.modules if m == "tmd.cli" or m.startswith("tmd.cli.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    assert _start.main() == 130
    assert capsys.readouterr().err.strip() == ("tmd: interrupted by Ctrl-C (SIGINT) while "
                                               "starting; nothing was recorded")


def test_a_tuning_log_that_does_not_fit_keeps_the_tuning(tmp_path, small_disk):
    """Old: a full disk for `tune --rrd` lost the JSON with a bare "No space left"."""
    filler = small_disk / "filler"
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    filler.write_bytes(b"\0" * max(0, free - 4096))
    out = tmp_path / "t.json"
    proc = run_tmd("tune", "--freq", "30", "--iterations", "2", "--rrd", small_disk / "t.rrd",
                   "--json", out)
    assert "Traceback" not in proc.stderr
    assert f"tmd: warning: the tuning's log {small_disk / 't.rrd'} was not written" in \
        proc.stderr and "No space left on device" in proc.stderr
    doc = json.loads(out.read_text())
    assert doc["rrd"] is None and proc.returncode == doc["exit_code"]
    assert _leftovers(small_disk) == []
