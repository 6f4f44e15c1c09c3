"""The Rerun viewer, seen in a real browser (long group): a recorded identification run
served on free loopback ports, opened in Debian's chromium with software WebGL, must
draw every series in its own view over the whole run and show the run's settings.

Screenshots go to build/viewer-screens. The picture takes 20-25 s of real time to
complete here; the test takes pictures until every series is drawn (at most
VIEWER_SHOTS) rather than sleeping a fixed time.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from pipeline.screens import CHROMIUM_ARGS
from tmd import load_params, rerun_log, runs

ROOT = Path(__file__).resolve().parent.parent
SCREENS = ROOT / "build" / "viewer-screens"
RUN = ROOT / "data" / "runs" / "frf-tmd-kp-5.h5"
VIEWPORT = {"width": 1600, "height": 1000}
#: Pictures taken at most, 5 s apart, before the view is judged incomplete: a count, not
#: a time, so that a machine at load 10 (each picture slower) gets as many.
VIEWER_SHOTS = 36

pytestmark = [
    pytest.mark.long,
    pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is missing"),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _near(img: np.ndarray, rgb, tol: int = 40) -> np.ndarray:
    return np.all(np.abs(img[..., :3].astype(int) - np.array(rgb)) <= tol, axis=-1)


def view_checks(img: np.ndarray) -> dict[str, bool]:
    """What a reader must see, from the screenshot's pixels: each series' colour inside
    its own view (four views stacked in the left three quarters), theta1's and
    theta2's lines across the whole width of their plot, and text in the settings
    panel (the right quarter)."""
    h, w = img.shape[:2]
    left = img[:, : int(0.74 * w)]
    top, bottom = int(0.06 * h), int(0.97 * h)
    quarter = (bottom - top) / 4
    bands = [left[int(top + i * quarter): int(top + (i + 1) * quarter)] for i in range(4)]
    out = {}
    for i, entities in enumerate((("angles/theta1", "angles/theta2"), ("dac/dac1", "dac/dac2"),
                                  ("current",), ("force",))):
        for e in entities:
            out[f"{e} drawn in view {i + 1}"] = int(_near(bands[i], rerun_log.COLORS[e]).sum()) > 200
    lines = _near(bands[0], rerun_log.COLORS["angles/theta2"])
    cols = np.flatnonzero(lines.any(axis=0))
    width = bands[0].shape[1]
    out["theta lines span the whole run"] = bool(cols.size and cols.min() < 0.1 * width
                                                 and cols.max() > 0.9 * width)
    panel = img[top:bottom, int(0.77 * w):, :3].astype(int)
    ink = np.abs(panel - np.median(panel.reshape(-1, 3), axis=0)).sum(axis=-1) > 120
    out["settings panel shows text"] = int(ink.sum()) > 3000
    return out


def test_view_checks_fail_on_a_blank_picture():
    blank = np.full((1000, 1600, 3), 255, dtype=np.uint8)
    assert not any(view_checks(blank).values())


@pytest.fixture()
def served(tmp_path):
    params = load_params()
    rrd = rerun_log.write_rrd(tmp_path / "frf-tmd-kp-5.rrd", runs.load_run(RUN),
                              shunt=params.actuators.shunt,
                              force_sensitivity=params.actuators.force_sensitivity)
    web, grpc = _free_port(), _free_port()
    exe = str(Path(sys.executable).parent / "rerun")
    proc = subprocess.Popen([exe, "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port",
                             str(web), "--port", str(grpc), str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2).close()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.5)
        yield (f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
               "&renderer=webgl")
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=20)


def test_an_identification_run_in_the_web_viewer(served):
    from PIL import Image
    from playwright.sync_api import sync_playwright

    SCREENS.mkdir(parents=True, exist_ok=True)
    shot = SCREENS / "frf-tmd-kp-5.png"
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(served, timeout=0)
            page.wait_for_selector("canvas", timeout=0)  # the viewer's own: it has started
            # each picture is taken when the browser can (a busy machine made one take
            # over playwright's 30 s); the series drawn are the signal that it is done
            for _ in range(VIEWER_SHOTS):
                time.sleep(5)
                page.screenshot(path=str(shot), timeout=0)
                checks = view_checks(np.asarray(Image.open(shot).convert("RGB")))
                if all(checks.values()):
                    break
        finally:
            browser.close()
    assert all(checks.values()), {k: v for k, v in checks.items() if not v}


def test_an_identification_run_holds_its_frfs_on_a_frequency_axis(tmp_path):
    import rerun.chunk as chunk

    params = load_params()
    rrd = rerun_log.write_rrd(tmp_path / "run.rrd", runs.load_run(RUN),
                              shunt=params.actuators.shunt,
                              force_sensitivity=params.actuators.force_sensitivity)
    freq = {}
    for c in chunk.RrdReader(str(rrd)).stream():
        rb = c.to_record_batch()
        if rerun_log.FREQUENCY_TIMELINE in rb.schema.names and "Scalars:scalars" in rb.schema.names:
            f = np.asarray(rb.column(rerun_log.FREQUENCY_TIMELINE)) / 1000.0
            freq[c.entity_path] = (f, np.asarray(rb.column("Scalars:scalars").flatten()))
    for kind in ("magnitude", "phase", "coherence"):
        for name in rerun_log.FRF_SHOWN:
            f, v = freq[f"/frf/{kind}/{name}"]
            assert f.min() > 0 and f.max() <= 250.0 + 1e-9 and f.size > 900
    f, coh = freq["/frf/coherence/theta1_over_U"]
    assert np.all((coh >= 0) & (coh <= 1 + 1e-12)) and np.median(coh) > 0.9
    f, ph = freq["/frf/phase/theta1_over_U"]
    assert np.all(np.abs(ph) <= 180.0)


def test_a_tuning_log_holds_iterations_experiments_and_refusals(tmp_path):
    """A tuning's .rrd: each iteration's Kp2, D2 and J on the iteration timeline, each
    experiment's J and rms theta1, and the safety's refusals as warnings."""
    import rerun.chunk as chunk

    from tmd.tuning import Measurement, Point

    log = rerun_log.TuningLog(tmp_path / "tune.rrd")
    for i, (kp, d, J) in enumerate([(-5.0, 1e-3, 0.2), (-7.5, 1.2e-3, 0.26)]):
        log.experiment(Measurement(point=Point(kp, d), J=J, rms_theta1=0.01 / (i + 1)))
        log.iteration({"iteration": i, "Kp2": kp, "D2": d, "J": J,
                       "gradient": [0.1, 2.0], "step": [-2.5, 2e-4]})
    log.experiment(Measurement(point=Point(-12.5, 1e-3), J=float("nan"), rms_theta1=float("nan"),
                               refused="effective stiffness below zero"))
    log.iteration({"iteration": 2, "Kp2": -7.5, "D2": 1.2e-3, "J": float("nan"),
                   "refused": "effective stiffness below zero"})
    path = log.close({"stop": "refused"})
    entities, texts = {}, []
    for c in chunk.RrdReader(str(path)).stream():
        rb = c.to_record_batch()
        if "Scalars:scalars" in rb.schema.names:
            entities.setdefault(c.entity_path, []).extend(
                np.asarray(rb.column("Scalars:scalars").flatten()).tolist())
        for name in rb.schema.names:
            if name.startswith("TextLog:text"):
                texts += [t for row in rb.column(name).to_pylist() for t in (row or [])]
    # (chunks come in no promised order: compare the values as sets of samples)
    assert sorted(entities["/tuning/gains/Kp2"]) == [-7.5, -7.5, -5.0]
    assert sorted(entities["/experiment/J"]) == [0.2, 0.26]  # the refused set has no J
    assert sorted(entities["/experiment/rms_theta1"]) == pytest.approx([0.005, 0.01])
    assert sum("refused: effective stiffness below zero" in t for t in texts) == 1
    assert sum(t.startswith("iteration 2: effective stiffness") for t in texts) == 1
