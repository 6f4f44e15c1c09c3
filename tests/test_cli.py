"""The `tmd` command line, on the thesis's parameters and on others."""

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import run_tmd
from tmd import cli
from tmd.cli import main


def run(*args):
    """`tmd args` in this process: (exit status, stdout, stderr)."""
    proc = run_tmd(*args)
    return proc.returncode, proc.stdout, proc.stderr


def test_modes_json_keys_and_values():
    """Through `python -m tmd`, as a user runs it (the other tests call main())."""
    proc = subprocess.run([sys.executable, "-m", "tmd", "modes", "--setup", "tmd", "--json"],
                          capture_output=True, text=True)
    code, out = proc.returncode, proc.stdout
    assert code == 0
    m = json.loads(out)
    assert set(m) == {"poles_hz", "zeros_hz", "damping", "resonance_hz", "antiresonance_hz"}
    assert m["antiresonance_hz"] == pytest.approx([51.2236], rel=1e-5)
    assert m["resonance_hz"] == pytest.approx([9.0603, 55.4677], rel=1e-4)
    assert len(m["damping"]) == len(m["poles_hz"])


def test_modes_pato_has_rigid_body_poles(capsys):
    assert main(["modes", "--setup", "pato", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["poles_hz"][:2] == [0.0, 0.0]
    assert m["damping"][:2] == [None, None]
    assert m["resonance_hz"] == pytest.approx([56.5917], rel=1e-5)


def test_modes_table(capsys):
    assert main(["modes", "--setup", "payload"]) == 0
    out = capsys.readouterr().out
    assert "payload" in out and "pole [Hz]" in out


def _set(path, key, value):
    text = path.read_text()
    new = re.sub(rf"(\[{key}\]\nvalue = )[^\n]+", rf"\g<1>{value}", text)
    assert new != text
    path.write_text(new)


def test_modes_follow_other_parameters(params_dir):
    """A different rig: the numbers follow the files, nothing is hard-coded."""
    _set(params_dir / "tmd.toml", "k_rod", "1.04")  # 4x the rod: anti-resonance x2
    _set(params_dir / "pato.toml", "I2", "1e-5")
    code, out, _ = run("modes", "--setup", "tmd", "--params", str(params_dir), "--json")
    assert code == 0
    m = json.loads(out)
    assert m["antiresonance_hz"] == pytest.approx([2 * 51.2236], rel=1e-5)
    code, out, _ = run("modes", "--setup", "pato", "--params", str(params_dir), "--json")
    m = json.loads(out)
    assert m["antiresonance_hz"] == pytest.approx([math.sqrt(0.26 / 1e-5) / (2 * math.pi)], rel=1e-9)
    assert m["resonance_hz"] == pytest.approx(
        [math.sqrt(0.26 * (4.71e-6 + 1e-5) / (4.71e-6 * 1e-5)) / (2 * math.pi)], rel=1e-9)


def test_modes_bad_parameters(params_dir):
    _set(params_dir / "tmd.toml", "I2", "-1.0")
    code, out, err = run("modes", "--setup", "tmd", "--params", str(params_dir))
    assert code == 2 and out == ""
    assert "tmd.toml: key 'I2': value must be positive" in err


def test_modes_unknown_setup():
    code, _, err = run("modes", "--setup", "nope")
    assert code == 2 and "invalid choice" in err


def test_help():
    code, out, _ = run("modes", "--help")
    assert code == 0 and "--params DIR" in out and "--json" in out


def test_study_passive_json(tmp_path, params_dir):
    out = tmp_path / "s.json"
    code, stdout, err = run("study", "passive", "--freq", "12", "--grid", "31", "--protocol",
                            "steady", "--json", str(out))
    assert code == 0, err
    s = json.loads(out.read_text())
    assert {"axes", "J", "rms_theta1", "stable", "optimum", "min_rms", "protocol"} <= set(s)
    assert s["criterion"] == "J"
    assert set(s["optimum"]) == {"k_rod", "d2", "J", "rms_theta1"}
    assert set(s["min_rms"]) == {"k_rod", "d2", "J", "rms_theta1"}
    assert s["protocol"]["name"] == "steady"
    k0 = 2.51e-6 * (2 * math.pi * 12) ** 2
    assert s["optimum"]["k_rod"] == pytest.approx(k0, rel=0.02)  # tuned to I2 w^2
    assert s["optimum"]["d2"] == s["axes"]["d2"][0]  # steady state: J -> 1 as d2 -> 0
    assert len(s["J"]) == 31 and len(s["J"][0]) == 31
    # another rig: the grid follows its I2
    _set(params_dir / "tmd.toml", "I2", "5e-6")
    code, _, err = run("study", "passive", "--freq", "12", "--grid", "31", "--protocol", "steady",
                       "--params", str(params_dir), "--json", str(out))
    assert code == 0, err
    s = json.loads(out.read_text())
    assert s["optimum"]["k_rod"] == pytest.approx(5e-6 * (2 * math.pi * 12) ** 2, rel=0.02)


def test_study_active_json(tmp_path):
    out = tmp_path / "a.json"
    code, _, err = run("study", "active", "--freq", "40", "--grid", "25", "--protocol", "rest-2s",
                       "--d2", "0", "--json", str(out))
    assert code == 0, err
    s = json.loads(out.read_text())
    assert s["criterion"] == "J_ctrl_mean" and "J" not in s
    assert set(s["optimum"]) == {"Kp2", "D2", "k_eff", "d_eff", "J_ctrl_mean", "rms_theta1"}
    o = s["optimum"]
    assert o["k_eff"] == pytest.approx(0.26 + o["Kp2"] * 0.02195, rel=1e-12)
    assert o["d_eff"] == pytest.approx(o["D2"] * 0.02195, rel=1e-12)
    assert s["protocol"] == {"name": "rest-2s", "start": "rest", "duration": 2.0, "window": None,
                             "amplitude": 1.0, "sample_rate": 2048.0}


@pytest.mark.parametrize("args,message", [
    (["--freq", "0"], "must be positive"),
    (["--freq", "1024"], "Nyquist"),
    (["--freq", "30", "--k-rod-range", "0.1", "0.05"], "empty"),
    (["--freq", "30", "--d2-range", "-0.000001", "1e-4"], "positive bounds"),
    (["--freq", "30", "--grid", "0"], "--grid must be at least 1"),
    (["--freq", "30", "--criterion", "mean"], "has no controller"),
    (["--freq", "30", "--grid", "4000"], "GiB"),
    (["--freq", "30", "--protocol", "rest-0s"], "positive run"),
])
def test_study_bad_input(tmp_path, args, message):
    out = tmp_path / "x.json"
    code, _, err = run("study", "passive", *args, "--json", str(out))
    assert code == 2 and message in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_study_active_never_reports_an_unstable_optimum(tmp_path):
    """At 5 Hz the optimum sits just above Kp2 = -K_rod/(Ke ampl); past it the
    effective stiffness is negative and the loop unstable: masked, never reported."""
    out = tmp_path / "a.json"
    code, stdout, err = run("study", "active", "--freq", "5", "--Kp2-range", "-14", "0",
                            "--grid", "29", "--protocol", "steady", "--json", str(out))
    assert code == 0, err
    s = json.loads(out.read_text())
    bound = s["kp_lower_bound"]
    assert bound == pytest.approx(-0.26 / 0.02195, rel=1e-3)
    kp = np.array(s["axes"]["Kp2"])
    stable = np.array(s["stable"])
    assert stable.shape == (29, 29)
    assert np.array_equal(stable.all(axis=1), kp > bound)  # the bound, whatever D2
    assert not stable[kp < bound].any()
    assert s["optimum"]["Kp2"] > bound and s["optimum"]["k_eff"] > 0
    assert s["min_rms"]["Kp2"] > bound
    crit = np.array(s["J_ctrl_mean"], dtype=float)  # null where unstable
    assert np.all(np.isnan(crit[kp < bound])) and np.all(np.isfinite(crit[kp > bound]))
    assert "unstable points masked" in stdout


def test_study_active_all_unstable_is_a_clear_error(tmp_path):
    out = tmp_path / "a.json"
    code, _, err = run("study", "active", "--freq", "5", "--Kp2-range", "-20", "-13",
                       "--grid", "9", "--json", str(out))
    assert code == 2 and "no stable point" in err and "Traceback" not in err
    assert not out.exists()


def test_tune_model_json(tmp_path):
    out = tmp_path / "t.json"
    code, stdout, err = run("tune", "--freq", "30", "--d2", "0", "--criterion", "extracted",
                            "--json", str(out))
    assert code == 0, err
    s = json.loads(out.read_text())
    need = {"Kp2", "D2", "k_eff", "d_eff", "J", "rms_theta1", "iterations", "experiments",
            "rig_seconds", "stop_reason", "grid_optimum", "grid_min_rms", "protocol"}
    assert need <= set(s)
    assert s["stop_reason"] == "converged" and s["criterion"] == "J_extracted"
    assert s["J"] >= 0.99 * s["grid_optimum"]["J_extracted"]
    assert s["k_eff"] == pytest.approx(0.26 + s["Kp2"] * 0.02195, rel=1e-12)
    assert s["rig_seconds"] == pytest.approx(5.0 * len(s["experiments"]))
    assert all({"Kp2", "D2", "J"} <= set(it) for it in s["iterations"])
    assert "converged" in stdout and "least payload motion" in stdout


def test_tune_printed_law_stops_with_its_reason(tmp_path):
    out = tmp_path / "t.json"
    code, _, err = run("tune", "--freq", "30", "--method", "thesis", "--iterations", "40",
                       "--json", str(out))
    assert code == 6, err  # refused: it walked off toward J = 0 (exit codes: tmd tune -h)
    s = json.loads(out.read_text())
    assert s["stop_reason"] == "refused"
    assert s["iterations"][-1]["refused"]


@pytest.mark.parametrize("args,message", [
    (["--freq", "0"], "--freq"),
    (["--freq", "1024"], "Nyquist"),
    (["--freq", "nan"], "--freq"),
    (["--freq", "5", "--start", "-12", "1e-4"], "start point is not safe"),
    (["--freq", "5", "--start", "nan", "1e-4"], "--start"),
    (["--freq", "30", "--iterations", "0"], "--iterations"),
    (["--freq", "30", "--disturbance", "-1"], "--disturbance"),
    (["--freq", "30", "--protocol", "rest-x"], "--protocol"),
])
def test_tune_bad_input(tmp_path, args, message):
    out = tmp_path / "t.json"
    code, _, err = run("tune", *args, "--json", str(out))
    assert code == 2 and message in err, err
    assert not out.exists()


def test_a_command_runs_with_blas_on_one_thread(monkeypatch, tmp_path):
    """Even where the caller's BLAS has two threads: the studies' stacks of small matrices
    only slow down with a second one (an active forensics scenario beside a busy core:
    67 s on two threads, 6.8 s on one)."""
    import threadpoolctl

    def blas_threads():
        return [i["num_threads"] for i in threadpoolctl.threadpool_info()
                if i["user_api"] == "blas"]

    seen = {}

    def fake(args):
        seen["threads"] = blas_threads()
        return 0

    from tmd.cli import study as study_command

    monkeypatch.setattr(study_command, "run", fake)
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        outside = blas_threads()
        assert cli.main(["study", "passive", "--freq", "30",
                         "--json", str(tmp_path / "s.json")]) == 0
    assert max(outside) == 2
    assert seen["threads"] and set(seen["threads"]) == {1}
