"""Recording a run on a rig: open the rig, run the experiment, save the run file
(.h5), its viewing copy (.rrd) and the command's JSON, whatever stops it.

Every command that records (``tmd identify``, ``tmd tune`` on a rig, ``tmd ebox
check``) gets one guarantee from here:

- **Before the experiment** the options are checked (:meth:`RigOptions.check`): the
  E/BOX's options only with the E/BOX, the runs folder a folder that can be written
  (a file is made there and removed: a read-only mount, a folder of another user) and
  with room for the run and its viewing copy.
- **From before the rig opens until the JSON is written** (:class:`Recording`),
  SIGINT, SIGTERM and SIGHUP (a closed terminal, a dropped ssh session) only request a
  stop (:mod:`tmd.ebox.stop`): a run under way ramps its outputs to 0 V and ends,
  kept and marked aborted with the signal's name; a signal while the files are
  written is noted and the writing goes on. One, two or three signals: the same. A
  fifth Ctrl-C during the experiment itself gives up (for a loop that hangs).
- **The .h5 first**: the run file is written (atomically) before the .rrd; a viewing
  copy that cannot be written (a full disk) is a warning, and the measurement and the
  JSON are kept. ``tmd view`` makes the .rrd again from the .h5.
- **The exit status** (:func:`tmd.ebox.exit_status`): 0 for a complete, valid run; 1
  when it was aborted or is not valid; 128 + n after signal n (130 Ctrl-C, 143
  SIGTERM, 129 SIGHUP).

The names:

- :class:`RigOptions` -- where a run is recorded and how (the options every recording
  command shares);
- :class:`Recording` -- the span of one recording, in which signals only request a stop;
- :func:`open_ebox` -- the E/BOX backend, connected (real, or emulated);
- :func:`closed_after` -- an E/BOX backend closed when the ``with`` block's experiment is
  done;
- :func:`save` -- save a run to its run file, then its viewing copy beside it;
- :func:`check_json` -- refuse a command's JSON output that cannot be written or would
  replace a run file;
- :data:`RUN_BYTES_PER_SAMPLE` -- what a run takes on disk per sample, the .h5 and the
  .rrd together at most [bytes].
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import sys
import tempfile
from pathlib import Path

from .ebox.stop import STOP, exit_status, stop_on_signals
from .files import write_json
from .limits import LimitError, check_seed

__all__ = ["RigOptions", "Recording", "save", "open_ebox", "check_json", "RUN_BYTES_PER_SAMPLE", "closed_after"]

#: What a run takes on disk per sample, the .h5 and the .rrd together at most [bytes]:
#: ten channels of 8 bytes in the .h5 before compression and a viewing copy of at most
#: the same size (measured: 6.9 MB for the 2-minute FRF run of 245760 samples).
RUN_BYTES_PER_SAMPLE = 160
#: Room a run's files need beyond their samples (metadata, the FRFs of the .rrd) [bytes].
RUN_BYTES_EXTRA = 2**22


def _say(text: str) -> None:
    """A warning on stderr; a terminal that went away (SIGHUP) does not stop the save."""
    try:
        print(f"tmd: warning: {text}", file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


@dataclasses.dataclass(frozen=True)
class RigOptions:
    """Where a run is recorded and how (the options every recording command shares).

    Attributes
    ----------
    rig : {"virtual", "ebox"}
        The virtual rig, or an E/BOX (``ifname``, or ``emulate`` the emulated box of
        bytes over the virtual rig).
    recover : bool
        When the box leaves OP, acknowledge and bring it back (default: stop the run).
    rt, rt_priority, rt_cpu
        The cycle thread under SCHED_FIFO at `rt_priority`, pinned to CPU `rt_cpu`.
    seed : int
        The virtual rig's noise (and the excitation's, where the experiment has one).
    ideal : bool
        The virtual rig without its non-idealities (the rod's damping stays).
    realtime : bool
        Pace the virtual rig to the sample rate.
    runs : path
        The folder the run file goes to.
    rrd : bool
        Also write the viewing copy.
    overwrite : bool
        Replace a run file of the same name (default: the next free name).
    plant, plant_spread, plant_seed
        The virtual rig's own parameter folder, and a plant drawn about it (or about
        the parameter files) within a relative spread (:func:`tmd.plant.resolve_plant`):
        the rig then differs from the files the model, the twin and the safety read.
    """

    rig: str = "virtual"
    ifname: str | None = None
    emulate: bool = False
    recover: bool = False
    rt: bool = False
    rt_priority: int = 40
    rt_cpu: int | None = None
    seed: int = 0
    ideal: bool = False
    realtime: bool = False
    runs: str | Path = "data/runs"
    rrd: bool = True
    overwrite: bool = False
    plant: str | None = None
    plant_spread: float | None = None
    plant_seed: int | None = None

    @classmethod
    def from_args(cls, args) -> "RigOptions":
        """The options of a parsed command line (absent ones keep their defaults)."""
        names = {f.name for f in dataclasses.fields(cls)} - {"rrd"}
        kw = {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
        kw["rrd"] = not getattr(args, "no_rrd", False)
        return cls(**kw)

    def check(self, *, samples: int | None = None, runs: bool = True) -> None:
        """Refuse options that cannot record, before a rig is opened: the seed, the
        E/BOX's options without the E/BOX (its interface present on this machine), the
        real-time options and, with `runs`, the runs folder (writable, with room for
        `samples` samples).

        Raises
        ------
        LimitError
        """
        import socket

        check_seed("--seed", self.seed)
        if self.plant_seed is not None:
            check_seed("--plant-seed", self.plant_seed)
        given = [opt for opt, on in (("--plant", self.plant is not None),
                                     ("--plant-spread", self.plant_spread is not None),
                                     ("--plant-seed", self.plant_seed is not None)) if on]
        if given and (self.rig == "model" or (self.rig == "ebox" and not self.emulate)):
            raise LimitError(f"{', '.join(given)} {'gives' if len(given) == 1 else 'give'} "
                             f"the virtual rig its plant; "
                             + ("on --rig model the model is the plant (--rig virtual)"
                                if self.rig == "model" else "a real E/BOX drives its own "
                                "(use --emulate, or --rig virtual)"))
        if self.rig != "ebox":
            given = [opt for opt, on in (("--emulate", self.emulate), ("--ifname", self.ifname),
                                         ("--recover", self.recover), ("--rt", self.rt),
                                         ("--rt-cpu", self.rt_cpu is not None)) if on]
            if given:
                raise LimitError(f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not "
                                 f"apply to --rig {self.rig} (they are the E/BOX's: --rig ebox)")
        elif self.emulate and self.ifname:
            raise LimitError("--emulate and --ifname exclude each other: the emulated box, or "
                             "the one on the interface")
        elif self.ideal and not self.emulate:
            raise LimitError("--ideal switches the virtual rig's non-idealities off; a real "
                             "E/BOX has its own (use it with --emulate, or --rig virtual)")
        elif not self.emulate:
            if not self.ifname:
                raise LimitError("--rig ebox needs --ifname IF (the network interface of the "
                                 "E/BOX), or --emulate to try it without one")
            try:
                socket.if_nametoindex(self.ifname)
            except OSError:
                raise LimitError(f"--ifname: no network interface named {self.ifname!r} on "
                                 f"this machine (ip link lists them)") from None
        check_realtime(self.rt, self.rt_priority, self.rt_cpu)
        if runs:
            check_runs_folder(self.runs, samples)

    def where(self) -> str:
        """The backend's tag in a run file's name."""
        if self.rig != "ebox":
            return "virtual"
        if self.emulate:
            return "ebox-emulated"
        return "ebox-" + re.sub(r"[^A-Za-z0-9_.]+", "_", self.ifname)


def check_realtime(rt: bool, priority: int, cpu: int | None) -> None:
    """--rt-priority a SCHED_FIFO priority, --rt-cpu a CPU of this machine, both only
    with --rt."""
    if not rt:
        if cpu is not None:
            raise LimitError("--rt-cpu pins the real-time cycle thread: it needs --rt")
        if priority != RigOptions.rt_priority:
            raise LimitError(f"--rt-priority {priority} is the real-time cycle thread's: it "
                             f"needs --rt")
        return
    if not 1 <= priority <= 99:
        raise LimitError(f"--rt-priority is a SCHED_FIFO priority, 1 to 99 (40 is SOEM's); got "
                         f"{priority}")
    if cpu is not None:
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            list(range(os.cpu_count() or 1))
        if cpu not in cpus:
            raise LimitError(f"--rt-cpu {cpu}: this process may run on CPU "
                             f"{', '.join(map(str, cpus))}")


def check_runs_folder(runs, samples: int | None = None) -> Path:
    """The runs folder, refused unless it is a folder this process can write a file in
    (tried: a read-only mount or another user's folder fails here, not after the run)
    with room for a run of `samples` samples (:data:`RUN_BYTES_PER_SAMPLE`)."""
    if not str(runs).strip():
        raise LimitError("--runs is empty: name the folder the run goes to (data/runs, '.')")
    folder = Path(runs)
    if not folder.is_dir():
        raise LimitError(f"the runs folder {folder} does not exist" if not folder.exists()
                         else f"the runs folder {folder} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".tmd-write-test."):
            pass
    except OSError as exc:
        raise LimitError(f"the runs folder {folder} cannot be written: "
                         f"{exc.strerror or exc}") from None
    if samples is not None:
        need = samples * RUN_BYTES_PER_SAMPLE + RUN_BYTES_EXTRA
        st = os.statvfs(folder)
        free = st.f_bavail * st.f_frsize
        if free < need:
            raise LimitError(f"the runs folder {folder} has {free / 1e6:.3g} MB free; the run "
                             f"and its viewing copy need up to {need / 1e6:.3g} MB")
    return folder


def check_json(path) -> None:
    """The JSON of a recording command: an output (:func:`tmd.files.check_output`) whose
    name is not a run file's (a --json of NAME.h5 replaced the run it described).

    Parameters
    ----------
    path : path or None
        The --json option's value (``None`` or ``"-"``: standard output).

    Raises
    ------
    OutputError
        If it cannot be written (:func:`tmd.files.check_output`).
    LimitError
        If `path` names a run file (.h5) or a viewing copy (.rrd).
    """
    from .files import check_output

    check_output(path)
    if path is not None and Path(str(path)).suffix in (".h5", ".rrd"):
        raise LimitError(f"--json {path}: the name of a run file or of its viewing copy; "
                         f"the JSON goes under a name of its own (OUT.json)")


def open_ebox(options: RigOptions, params, rig=None):
    """The E/BOX backend, connected (the box in OP): on ``options.ifname``, or with
    ``options.emulate`` the emulated box (backed by `rig`, or the virtual TMD rig).

    The backend is closed (the box stepped down to INIT, the master closed) when the
    process exits, if it was not closed before.

    Parameters
    ----------
    options : RigOptions
        ``ifname`` or ``emulate``, ``recover``, the real-time options and ``seed``.
    params : RigParams
    rig : object, optional
        The rig behind the emulated box (default a :class:`tmd.virtual.VirtualRig` of
        the TMD configuration with ``options.seed``).

    Returns
    -------
    EtherCATBackend
    """
    import atexit

    from . import ethercat
    from .virtual import VirtualRig

    check_realtime(options.rt, options.rt_priority, options.rt_cpu)
    if options.emulate:
        master = ethercat.EmulatedMaster(rig or VirtualRig(params, "tmd", seed=options.seed),
                                         params)
    elif not options.ifname:
        raise LimitError("the E/BOX needs --ifname IF (the network interface of the E/BOX), "
                         "or --emulate to try it without one")
    else:
        master = ethercat.open_master(options.ifname)
    backend = ethercat.EtherCATBackend(master, params, recover=options.recover)
    if options.rt:
        from .ebox.loop import RealTime

        backend.rt = RealTime(priority=options.rt_priority, cpu=options.rt_cpu)
    backend.connect()  # closes the master itself when it fails
    atexit.register(backend._close, quiet=True)
    return backend


@contextlib.contextmanager
def closed_after(backend):
    """An E/BOX backend is closed (the box stepped down to INIT, the keep-alive ended)
    when the experiment is done, not only when the process exits; a box that does not
    step down is a warning, the run is kept.

    Parameters
    ----------
    backend : object
        The rig the experiment runs on (:meth:`Recording.open_rig`); only an
        :class:`tmd.ebox.EtherCATBackend` is closed, any other (a virtual rig) is
        left as it is.

    Yields
    ------
    object
        `backend` itself, for the ``with`` block's experiment.
    """
    from .ebox import EtherCATBackend, EtherCATError

    try:
        yield backend
    finally:
        if isinstance(backend, EtherCATBackend):
            try:
                backend.close()
            except EtherCATError as exc:
                _say(str(exc))


def save(path, run, *, params, rrd: bool = True, **kw) -> Path:
    """Save `run` to the run file `path` (:func:`tmd.runs.save_run`, with `kw`), then,
    with `rrd`, its viewing copy beside it; returns the path written. A viewing copy
    that cannot be written is a warning: the run file is the record.

    Parameters
    ----------
    path : path
        The run file (.h5).
    run : tmd.ebox.Run
    params : RigParams
    rrd : bool, optional
        Also write the viewing copy (.rrd).
    **kw
        The other keywords of :func:`tmd.runs.save_run`.

    Returns
    -------
    Path
        The run file written.
    """
    from . import runs

    path = runs.save_run(path, run, params=params, **kw)
    if rrd and run.y.shape[0] == 0:
        _say(f"{path} holds no samples (stopped before the first): no viewing copy")
    elif rrd:
        from .errors import TmdError
        from .rerun_log import view_copy

        try:
            view_copy(path, params)
        except (TmdError, OSError) as exc:
            _say(f"the viewing copy {path.with_suffix('.rrd')} was not written ({exc}); the "
                 f"run is in {path}, and `tmd view {path}` makes it again")
    return path


class Recording:
    """The span of one recording, from before the rig opens until the JSON is written:
    SIGINT, SIGTERM and SIGHUP only request a stop inside it (see the module's text).

    Use it as a context manager::

        with Recording(options, params) as rec:
            backend = rec.open_rig({"config": "tmd"})
            with closed_after(backend):
                run, experiment, controller = experiment_fn(params, backend, ...)
            path = rec.save("frf-tmd", run, experiment=experiment, controller=controller)
            return rec.finish(json_path, out, summary, run)
    """

    #: Ctrl-C presses during the experiment after which the recording gives up.
    ESCAPE_PRESSES = 5
    _last: "Recording | None" = None

    def __init__(self, options: RigOptions, params):
        from .plant import resolve_plant

        self.options = options
        self.params = params
        #: The virtual rig's parameters (the files unless --plant, --plant-spread) and what
        #: the run file and the JSON record of them (None: the files).
        self.plant, self.plant_info = resolve_plant(params, options.plant,
                                                    options.plant_spread, options.plant_seed)
        self.label = self.nonideal = None
        self.written: list[Path] = []  # the files this recording wrote, in order
        self._signals = None

    @classmethod
    def written_last(cls) -> list[Path]:
        """The files the last recording of this process wrote."""
        return list(cls._last.written) if cls._last is not None else []

    def __enter__(self) -> "Recording":
        Recording._last = self
        self._signals = stop_on_signals(STOP, escape=self.ESCAPE_PRESSES)
        self._signals.__enter__()
        return self

    def __exit__(self, *exc):
        return self._signals.__exit__(*exc)

    def open_rig(self, rig_kw: dict):
        """The rig the options ask for: the virtual rig built with `rig_kw` (its
        configuration and holds), or the E/BOX (real, or emulated over that rig)."""
        from .virtual import Nonidealities, VirtualRig

        o = self.options
        nonideal = Nonidealities()
        if o.ideal:
            nonideal = dataclasses.replace(Nonidealities.none(), internal_damping=True)
        rig = VirtualRig(self.plant, nonideal=nonideal, seed=o.seed, **rig_kw)
        self.nonideal = nonideal
        if o.rig != "ebox":
            self.label = f"virtual:{rig_kw['config']}"
            return rig
        backend = open_ebox(o, self.params, rig)
        self.label = "ebox-emulated" if o.emulate else f"ebox:{o.ifname}"
        return backend

    def saving(self) -> None:
        """The experiment is over: from here on a signal never interrupts (the files
        are being written)."""
        STOP.escape = None

    def save(self, name: str, run, *, experiment: dict, controller: dict) -> Path:
        """Record `run` as ``<runs>/<name>-seed<S>[-ideal]-<where>.h5`` with its .rrd (the
        next free ``...-2.h5`` if that exists, unless --overwrite). Warns when the run
        was aborted or is not valid."""
        self.saving()
        o = self.options
        path = save(Path(o.runs) / f"{name}-seed{o.seed}{'-ideal' if o.ideal else ''}-"
                                   f"{o.where()}.h5",
                    run, params=self.params, rrd=o.rrd,
                    experiment=experiment if self.plant_info is None else
                    {**experiment, "plant": self.plant_info},
                    controller=controller, backend=self.label, seed=o.seed,
                    nonidealities=self.nonideal.as_dict(),
                    if_exists="replace" if o.overwrite else "number")
        self.written += [p for p in (path, path.with_suffix(".rrd")) if p.exists()]
        if run.aborted or not run.valid:
            _say(f"{path}: {'aborted' if run.aborted else 'not valid'}: {run.reason}")
        return path

    def finish(self, json_path, out: dict, summary: str, run) -> int:
        """Write the JSON with how the run ended (``valid``, ``aborted``, ``reason``) and
        print `summary`; the exit status (see the module's text)."""
        self.saving()
        out = {"valid": bool(run.valid and not run.aborted), "aborted": bool(run.aborted),
               "reason": run.reason, **out, "plant": self.plant_info}
        write_json(json_path, out)
        self.written.append(Path(json_path))
        if str(json_path) != "-":
            try:
                print(f"{summary} -> {json_path}", flush=True)
            except (OSError, ValueError):
                pass
        return exit_status(failed=run.aborted or not run.valid)
