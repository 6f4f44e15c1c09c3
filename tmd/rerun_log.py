"""Runs in the Rerun viewer: a .rrd beside each run file, with a blueprint.

The .rrd is the viewing copy (its format is not promised stable across Rerun
releases); the HDF5 run file is the record, with every sample of every
channel. The .rrd holds the channels the blueprint shows, on the ``time``
timeline (integer nanoseconds)::

    /angles/theta1, /angles/theta2   [rad]
    /dac/dac1, /dac/dac2             [V]
    /current                         TMD motor current from the shunt [A]
    /force                           force sensor [N]
    /run                             the run's metadata (static text)

An identification run (its experiment names ``nperseg``) also holds its FRFs on
the ``frequency_mHz`` timeline (a sequence: the frequency in mHz, as Rerun's views
plot against a timeline)::

    /frf/magnitude/<frf>   [dB]     /frf/phase/<frf>   [deg]     /frf/coherence/<frf>

Every view shows the whole run (not a window behind the time cursor), and each
series has its own colour and name.

A run of more than `max_points` samples is down-sampled for viewing: each
block of samples is shown by its smallest and its largest sample, at their
own times, so that the envelope, the peaks and the limits stay visible (a
2-minute run at 2048 Hz: blocks of 8, 512 points per second and series).

Writing:

- :func:`write_rrd` -- log a recorded run to an .rrd file, atomically;
- :func:`view_copy` -- write the viewing copy of a run file, beside it;
- :func:`envelope` -- the smallest and the largest sample of each block, for
  down-sampling;
- :data:`MAX_POINTS` -- samples per series beyond which a run is down-sampled;
- :class:`TuningLog` -- a tuning in the Rerun viewer: its iterations, experiments and,
  on a rig, each experiment's window of the angles.

Reading and viewing:

- :func:`check_rrd` -- an .rrd path, refused unless the file begins like a Rerun
  recording;
- :func:`read_rrd_scalars` -- the scalar series of an .rrd, by entity path;
- :func:`viewer_command` -- the command that opens an .rrd in the Rerun viewer;
- :func:`rerun_executable` -- the Rerun viewer of this environment, else the first on
  PATH.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np

from .files import atomic_write
from .runs import RunFileError

__all__ = ["write_rrd", "view_copy", "check_rrd", "read_rrd_scalars", "viewer_command",
           "rerun_executable", "envelope", "MAX_POINTS", "TuningLog"]


#: Series colours (matplotlib's first colours): theta1 blue, theta2 orange, and so on.
COLORS = {"angles/theta1": (31, 119, 180), "angles/theta2": (255, 127, 14),
          "dac/dac1": (44, 160, 44), "dac/dac2": (214, 39, 40),
          "current": (148, 103, 189), "force": (140, 86, 75)}
NAMES = {"angles/theta1": "θ1", "angles/theta2": "θ2", "dac/dac1": "DAC 1", "dac/dac2": "DAC 2",
         "current": "TMD current", "force": "force"}
#: The FRFs an identification run shows, with their colours.
FRF_SHOWN = {"theta1_over_U": (31, 119, 180), "theta2_over_U": (255, 127, 14),
             "theta2_over_theta1": (44, 160, 44)}
FREQUENCY_TIMELINE = "frequency_mHz"


def _whole(timeline: str):
    """A view's visible range: the whole timeline, whatever the time cursor."""
    import rerun.blueprint as rrb

    return rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                end=rrb.TimeRangeBoundary.infinite())


def _blueprint(frf: bool = False):
    import rerun.blueprint as rrb

    def series(origin, name, timeline="time"):
        whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                              end=rrb.TimeRangeBoundary.infinite())
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=[_whole(timeline)],
                                  axis_x=rrb.TimeAxis(view_range=whole))

    signals = rrb.Vertical(
        series("/angles", "theta1, theta2 [rad]"),
        series("/dac", "DAC [V]"),
        series("/current", "TMD current [A]"),
        series("/force", "force [N]"),
        name="time series",
    )
    left = signals
    if frf:
        frfs = rrb.Vertical(
            series("/frf/magnitude", "FRF magnitude [dB]", FREQUENCY_TIMELINE),
            series("/frf/phase", "FRF phase [deg]", FREQUENCY_TIMELINE),
            series("/frf/coherence", "coherence [-]", FREQUENCY_TIMELINE),
            name=f"FRF (timeline {FREQUENCY_TIMELINE})",
        )
        left = rrb.Tabs(signals, frfs, active_tab=0)
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.TextDocumentView(origin="/run", name="run"),
                       column_shares=[3, 1]),
        rrb.TimePanel(timeline="time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _log_frfs(rec, recorded, band_hz=None) -> list[str]:
    """Log the run's FRFs on the frequency timeline; the names logged."""
    import rerun as rr

    from .identify import frfs_from_run

    frfs = frfs_from_run(recorded.run, int(recorded.experiment["nperseg"]))
    logged = []
    for name, color in FRF_SHOWN.items():
        frf = frfs.get(name)
        if frf is None:
            continue
        keep = (frf.f_hz > 0) & (frf.f_hz <= (band_hz or recorded.run.sample_rate / 2))
        f, H = frf.f_hz[keep], frf.H[keep]
        mhz = np.round(f * 1000).astype(np.int64)
        phase = np.degrees(np.angle(H))
        with np.errstate(divide="ignore", invalid="ignore"):  # no magnitude where H is 0
            db = np.where(np.abs(H) > 0, 20 * np.log10(np.abs(H)), np.nan)
        for kind, values in (("magnitude", db), ("phase", phase),
                             ("coherence", frf.coherence[keep])):
            entity = f"frf/{kind}/{name}"
            rec.log(entity, rr.SeriesLines(colors=[color], names=[name]), static=True)
            rec.send_columns(entity, indexes=[rr.TimeColumn(FREQUENCY_TIMELINE, sequence=mhz)],
                             columns=rr.Scalars.columns(scalars=values))
        logged.append(name)
    return logged


#: Samples per series beyond which a run is down-sampled for viewing.
MAX_POINTS = 2**16


def envelope(values: np.ndarray, block: int) -> np.ndarray:
    """Indices of the smallest and the largest sample of each block of `block`
    samples, in time order (NaN samples are skipped; one index if they coincide).

    Parameters
    ----------
    values : ndarray
        One series, sample by sample.
    block : int
        Samples per block; 1 or less keeps every sample.

    Returns
    -------
    ndarray of int
        The indices kept, ascending.
    """
    n = values.size
    if block <= 1 or n == 0:
        return np.arange(n)
    m = -(-n // block) * block
    padded = np.full(m, np.nan)
    padded[:n] = values
    blocks = padded.reshape(-1, block)
    valid = ~np.all(np.isnan(blocks), axis=1)
    safe = np.where(np.isnan(blocks), 0.0, blocks)
    lo = np.where(np.isnan(blocks), np.inf, safe).argmin(axis=1)
    hi = np.where(np.isnan(blocks), -np.inf, safe).argmax(axis=1)
    start = np.arange(blocks.shape[0]) * block
    idx = np.concatenate([(start + lo)[valid], (start + hi)[valid]])
    return np.unique(idx)


def write_rrd(path, recorded, *, shunt: float, force_sensitivity: float,
              max_points: int = MAX_POINTS) -> Path:
    """Log a recorded run to the .rrd file `path` (atomically).

    Parameters
    ----------
    path : path
    recorded : tmd.runs.RecordedRun
    shunt : float
        The shunt resistance [ohm], for the current.
    force_sensitivity : float
        [N/V], for the force.
    max_points : int
        A run of more samples is down-sampled to about this many points per
        series by :func:`envelope`.

    Returns
    -------
    Path
        `path`.
    """
    import rerun as rr

    run = recorded.run
    path = Path(path)
    n = run.y.shape[0]
    if max_points < 2:
        raise ValueError(f"max_points must be at least 2, got {max_points!r}")
    if not (np.isfinite(run.sample_rate) and run.sample_rate > 0):
        raise RunFileError(f"{recorded.path}: the sample rate must be positive and finite, got "
                           f"{run.sample_rate!r} Hz")
    block = 1 if n <= max_points else -(-2 * n // max_points)
    series = {
        "angles/theta1": run.y[:, 0], "angles/theta2": run.y[:, 1],
        "dac/dac1": run.dac[:, 0], "dac/dac2": run.dac[:, 1],
        "current": run.y[:, 2] / shunt,
        "force": run.y[:, 3] * force_sensitivity,
    }
    frf = bool(recorded.experiment) and "nperseg" in recorded.experiment
    frf_skipped = ""
    if frf:  # the FRFs of a partial record are not shown (nor analysed, tmd.recording)
        nperseg = int(recorded.experiment["nperseg"])
        if run.aborted or n < 2 * nperseg:
            frf, frf_skipped = False, (
                f"not computed: the run {'was aborted' if run.aborted else 'is too short'} "
                f"at {n} samples; its FRFs need the whole record (segments of {nperseg})")
    rec = rr.RecordingStream("tmd", recording_id=recorded.path.stem)
    memory = rec.memory_recording()
    # active, not only default: in memory the recording's data comes before the
    # blueprint, and a viewer would keep the layout it made for the data first
    rec.send_blueprint(_blueprint(frf), make_active=True, make_default=True)
    for entity, values in series.items():
        rec.log(entity, rr.SeriesLines(colors=[COLORS[entity]], names=[NAMES[entity]]),
                static=True)
        k = envelope(values, block)
        ns = np.round(k * (1e9 / run.sample_rate)).astype(np.int64).astype("timedelta64[ns]")
        rec.send_columns(entity, indexes=[rr.TimeColumn("time", duration=ns)],
                         columns=rr.Scalars.columns(scalars=values[k]))
    meta = {"run": str(recorded.path.name), "backend": recorded.backend,
            "recorded_at": recorded.recorded_at, "seed": recorded.seed,
            "aborted": run.aborted, "reason": run.reason, "valid": run.valid,
            "saturation": run.saturation, "timing": run.timing,
            "viewing_copy": ("every sample" if block == 1 else
                             f"smallest and largest of every {block} samples; every sample "
                             f"of every channel is in {recorded.path.name}"),
            "experiment": recorded.experiment,
            "controller": recorded.controller, "nonidealities": recorded.nonidealities,
            "tmd_version": recorded.tmd_version}
    if frf_skipped:
        meta["frf"] = frf_skipped
    if frf:
        band = (recorded.experiment.get("bandwidth_hz") or None)
        meta["frf"] = (f"{', '.join(_log_frfs(rec, recorded, band))} over frequency: "
                       f"pick the timeline {FREQUENCY_TIMELINE} in the time panel and the "
                       "FRF tab (Rerun's views plot against the selected timeline)")
    rec.log("run", rr.TextDocument("```json\n" + json.dumps(meta, indent=1) + "\n```",
                                   media_type=rr.MediaType.MARKDOWN), static=True)
    return _publish(rec, memory, path)


def _publish(rec, memory, path: Path) -> Path:
    """Write a recording made in memory to `path` atomically, with plain writes: a full
    disk is one OutputError and no partial file (Rerun's own file sink would report it
    from a thread of its own, or not at all)."""
    rec.flush()
    data = memory.drain_as_bytes()
    rec.disconnect()
    atomic_write(path, data)
    return path


def view_copy(path, params) -> Path:
    """Write the viewing copy of the run file `path` (its .rrd, beside it) from the run
    as saved, with the units of `params`; returns the .rrd's path.

    Parameters
    ----------
    path : path
        The run file (.h5).
    params : RigParams
        For the shunt and the force sensor's sensitivity.

    Returns
    -------
    Path
        The .rrd written.
    """
    from .runs import load_run

    path = Path(path)
    return write_rrd(path.with_suffix(".rrd"), load_run(path), shunt=params.actuators.shunt,
                     force_sensitivity=params.actuators.force_sensitivity)


#: The first bytes of a Rerun recording (the .rrd stream header's FourCC, RRF0 to RRF2).
RRD_MAGIC = b"RRF"


def check_rrd(path) -> Path:
    """`path` if it is a file that begins like a Rerun recording; else RunFileError (a
    text file named .rrd is not handed to the viewer).

    Parameters
    ----------
    path : path

    Returns
    -------
    Path
        `path`.
    """
    path = Path(path)
    if not path.is_file():
        raise RunFileError(f"{path}: no such file" if not path.exists() else
                           f"{path}: is not a file")
    with open(path, "rb") as f:
        head = f.read(4)
    if not (head[:3] == RRD_MAGIC and head[3:4].isdigit()):
        raise RunFileError(f"{path}: not a Rerun recording (it does not begin with "
                           f"{RRD_MAGIC.decode()}n); remove it, and `tmd view` makes it again "
                           f"from the .h5")
    return path


def read_rrd_scalars(path) -> dict:
    """The scalar series of an .rrd, by entity path, in time order.

    Parameters
    ----------
    path : path
        The .rrd.

    Returns
    -------
    dict
        Entity path -> ndarray of its scalars (on the ``time`` timeline).
    """
    import rerun.chunk as chunk

    out: dict[str, list] = {}
    for c in chunk.RrdReader(str(path)).stream():
        rb = c.to_record_batch()
        names = rb.schema.names
        if "Scalars:scalars" not in names or "time" not in names:
            continue
        order = np.asarray(rb.column("time")).astype(np.int64)
        values = np.asarray(rb.column("Scalars:scalars").flatten())
        out.setdefault(c.entity_path, []).append((order, values))
    result = {}
    for entity, parts in out.items():
        order = np.concatenate([p[0] for p in parts])
        values = np.concatenate([p[1] for p in parts])
        result[entity] = values[np.argsort(order, kind="stable")]
    return result


def rerun_executable() -> str:
    """The Rerun viewer of this environment (beside this Python, the version the SDK
    writes), else the first ``rerun`` on PATH.

    Returns
    -------
    str
        The executable's path.

    Raises
    ------
    OSError
        If there is none.
    """
    exe = Path(sys.executable).parent / "rerun"
    if exe.is_file() and os.access(exe, os.X_OK):
        return str(exe)
    found = shutil.which("rerun")
    if found is None:
        raise OSError("the Rerun viewer is not installed: pip install rerun-sdk")
    return found


def viewer_command(rrd, web: bool = False) -> list[str]:
    """The command that opens `rrd` in the Rerun viewer (web: served on 127.0.0.1). The
    path comes after ``--``: a file named ``--bind=0.0.0.0.rrd`` is a file.

    Parameters
    ----------
    rrd : path
        The recording to open.
    web : bool, optional
        Serve the web viewer on 127.0.0.1 instead of the native viewer.

    Returns
    -------
    list of str
        The command's arguments (:func:`rerun_executable` first).
    """
    cmd = [rerun_executable()]
    if web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
    return cmd + ["--", str(rrd)]


def _tuning_blueprint():
    import rerun.blueprint as rrb

    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                          end=rrb.TimeRangeBoundary.infinite())

    def series(origin, name):
        return rrb.TimeSeriesView(
            origin=origin, name=name, axis_x=rrb.TimeAxis(view_range=whole),
            time_ranges=[_whole(t) for t in ("iteration", "experiment", "time")])

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                series("/tuning/gains/Kp2", "Kp2 [V/rad] per iteration"),
                series("/tuning/gains/D2", "D2 [V s/rad] per iteration"),
                series("/tuning/J", "J per iteration"),
                series("/tuning/model", "gradient, curvature, step"),
            ),
            rrb.Vertical(
                series("/experiment", "each experiment: J, rms theta1, Kp2, D2"),
                series("/signals", "theta1, theta2 [rad] (rig)"),
                rrb.TextLogView(origin="/safety", name="safety: refused sets"),
            ),
            rrb.TextDocumentView(origin="/tune", name="tuning"),
            column_shares=[2, 2, 1],
        ),
        rrb.TimePanel(timeline="iteration", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


#: The tuning's series: name and colour.
TUNING_SERIES = {"tuning/gains/Kp2": ("Kp2", (31, 119, 180)),
                 "tuning/gains/D2": ("D2", (255, 127, 14)),
                 "tuning/J": ("J", (44, 160, 44)),
                 "experiment/J": ("J", (44, 160, 44)),
                 "experiment/rms_theta1": ("rms θ1", (214, 39, 40)),
                 "experiment/Kp2": ("Kp2", (31, 119, 180)),
                 "experiment/D2": ("D2", (255, 127, 14)),
                 "signals/theta1": ("θ1", COLORS["angles/theta1"]),
                 "signals/theta2": ("θ2", COLORS["angles/theta2"])}


def _free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (the kernel's choice)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _listener_inodes(port: int) -> set[str]:
    """The socket inodes listening on 127.0.0.1:`port` (/proc/net/tcp; empty elsewhere)."""
    inodes = set()
    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return inodes
    for line in lines:
        f = line.split()
        if len(f) > 9 and f[3] == "0A" and f[1] == f"0100007F:{port:04X}":
            inodes.add(f[9])
    return inodes


def _owns(pid: int, inodes: set[str]) -> bool:
    """Whether process `pid` holds one of the socket `inodes`."""
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:[") and target[8:-1] in inodes:
            return True
    return False


def _live_viewer(wait: float = 10.0):
    """A Rerun viewer of our own, listening on a fresh port of 127.0.0.1: (port, None), or
    (None, what went wrong). The stream goes only to a listener that is the viewer this
    process started (its socket is the child's, /proc), never to whatever else listens
    on the viewer's usual port."""
    import subprocess
    import time

    port = _free_port()
    try:
        proc = subprocess.Popen([rerun_executable(), "--bind", "127.0.0.1", "--port", str(port),
                                 "--hide-welcome-screen"], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
    except OSError as exc:
        return None, f"cannot start the Rerun viewer ({exc})"
    end = time.monotonic() + wait
    while time.monotonic() < end:
        inodes = _listener_inodes(port)
        if inodes and _owns(proc.pid, inodes):
            return port, None
        if inodes or (not Path("/proc/net/tcp").exists() and _listening(port)):
            if not Path("/proc/net/tcp").exists():
                return port, None  # no /proc to tell whose the listener is
            proc.terminate()
            return None, (f"another process took 127.0.0.1:{port} before the viewer started "
                          f"there; nothing is streamed to it")
        if proc.poll() is not None:
            return None, (f"the Rerun viewer exited at once (status {proc.returncode}; no "
                          f"display?)")
        time.sleep(0.1)
    proc.terminate()
    return None, f"the Rerun viewer did not listen on 127.0.0.1:{port} within {wait:g} s"


class TuningLog:
    """A tuning in the Rerun viewer: each iteration's gains, J, gradient, curvature and
    step on the ``iteration`` timeline, each experiment's J and rms theta1 on the
    ``experiment`` timeline, and on a rig each experiment's window of theta1 and theta2
    on the ``time`` timeline (integer ns from the run's start).

    Parameters
    ----------
    path : path
        The .rrd written (atomically, on :meth:`close`; the recording is kept in memory
        until then).
    live : bool
        Also stream to a Rerun viewer of this process's own, spawned on a fresh port of
        127.0.0.1, so that the tuning can be watched as it runs (nothing is sent to a
        listener that is not that viewer).
    """

    def __init__(self, path, *, live: bool = False, name: str = "tune"):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.rec = rr.RecordingStream("tmd-tune", recording_id=name)
        self._memory = self.rec.memory_recording()  # the file: written on close()
        self.rec.send_blueprint(_tuning_blueprint(), make_active=True, make_default=True)
        self._live = None
        self.live_problem = None
        if live:
            port, self.live_problem = _live_viewer()
            if self.live_problem is None:
                self._live = rr.RecordingStream("tmd-tune", recording_id=name)
                self._live.connect_grpc(f"rerun+http://127.0.0.1:{port}/proxy",
                                        default_blueprint=_tuning_blueprint())
            else:  # the tuning goes on, into the file
                warnings.warn(f"--live: {self.live_problem}; the tuning is written to "
                              f"{self.path} only", RuntimeWarning, stacklevel=2)
        for entity, (label, color) in TUNING_SERIES.items():
            self._log(entity, rr.SeriesLines(colors=[color], names=[label]), static=True)
        self._n = 0

    def _streams(self):
        return (self.rec,) if self._live is None else (self.rec, self._live)

    def _log(self, entity, value, **kw):
        for rec in self._streams():
            rec.log(entity, value, **kw)

    def _set_time(self, timeline, **kw):
        for rec in self._streams():
            rec.set_time(timeline, **kw)

    def _scalar(self, entity, value):
        if value is not None and np.isfinite(value):
            self._log(entity, self._rr.Scalars(float(value)))

    def iteration(self, it: dict) -> None:
        """Log one iteration record of :func:`tmd.tuning.tune`."""
        self._set_time("iteration", sequence=int(it["iteration"]))
        self._scalar("tuning/gains/Kp2", it.get("Kp2"))
        self._scalar("tuning/gains/D2", it.get("D2"))
        self._scalar("tuning/J", it.get("J"))
        for name in ("gradient", "step", "law_step"):
            for axis, v in zip(("Kp2", "D2"), it.get(name) or ()):
                self._scalar(f"tuning/model/{name}/{axis}", v)
        if it.get("refused"):
            self._log("safety", self._rr.TextLog(
                f"iteration {int(it['iteration'])}: {it['refused']}", level="WARN"))
        curvature = it.get("curvature")
        if curvature is not None:
            diag = np.diag(curvature) if np.ndim(curvature) == 2 else curvature
            for axis, v in zip(("Kp2", "D2"), diag):
                self._scalar(f"tuning/model/curvature/{axis}", v)

    def experiment(self, m, window=None, start: int = 0, sample_rate: float = 1.0) -> None:
        """Log one experiment (a :class:`tmd.tuning.Measurement`), and on a rig its
        window of samples (columns theta1, theta2, ...) starting at sample `start`."""
        self._set_time("experiment", sequence=self._n)
        self._n += 1
        self._scalar("experiment/J", m.J)
        self._scalar("experiment/rms_theta1", m.rms_theta1)
        self._scalar("experiment/Kp2", m.point.Kp2)
        self._scalar("experiment/D2", m.point.D2)
        if getattr(m, "refused", ""):
            self._log("safety", self._rr.TextLog(
                f"experiment {self._n - 1} (Kp2 {m.point.Kp2:.4g}, D2 {m.point.D2:.3g}): "
                f"refused: {m.refused}", level="WARN"))
        if window is not None and len(window):
            rr = self._rr
            k = start + np.arange(len(window))
            ns = np.round(k * (1e9 / sample_rate)).astype(np.int64).astype("timedelta64[ns]")
            for j, name in enumerate(("theta1", "theta2")):
                for rec in self._streams():
                    rec.send_columns(f"signals/{name}",
                                     indexes=[rr.TimeColumn("time", duration=ns)],
                                     columns=rr.Scalars.columns(scalars=window[:, j]))

    def close(self, summary: dict | None = None) -> Path:
        """Log the summary and write the file (atomically; a full disk is one
        OutputError, no partial file)."""
        if summary is not None:
            self._log("tune", self._rr.TextDocument(
                "```json\n" + json.dumps(summary, indent=1, default=str) + "\n```",
                media_type=self._rr.MediaType.MARKDOWN), static=True)
        self._close_live()
        return _publish(self.rec, self._memory, self.path)

    def _close_live(self) -> None:
        if self._live is None:
            return
        try:
            self._live.flush()
            self._live.disconnect()
        except RuntimeError as exc:  # the live viewer went away; the file has it all
            warnings.warn(f"--live: the viewer did not take the tuning ({exc})", RuntimeWarning,
                          stacklevel=3)
        self._live = None

    def abandon(self) -> None:
        """Drop the recording (on an error before the tuning ended): no file is written."""
        self._close_live()
        self.rec.disconnect()
