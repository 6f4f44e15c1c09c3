"""tmd: self-tuning active tuned-mass-damper toolkit.

The models of a two-inertia torsion rig with a tuned-mass damper, the energy
criteria, grid studies, identification, the machine-in-the-loop tuner, recorded runs
and the rig itself (a virtual rig, or the E/BOX over EtherCAT). The entry points,
each loaded when first used (``import tmd`` alone takes a few milliseconds):

Parameters
    - :func:`load_params` -- a rig's parameter folder (default: the PATO rig's files
      shipped with the package) as :class:`RigParams`;
    - :func:`draw_plant` -- a plant that differs from the files by a stated spread.
Models and modes
    - :func:`setup_system` -- theta1/U of a configuration (``"pato"``, ``"payload"``,
      ``"tmd"``) as a python-control system;
    - :func:`tmd.modes.modes` -- its poles, zeros, resonances and damping [Hz] (the
      module :mod:`tmd.modes` and its function share the name, so the function is not
      an entry point of its own).
Energy studies
    - :func:`passive_study`, :func:`active_study` -- criteria and payload motion over
      a grid of the rod (k_rod, d2) or of the TMD controller (Kp2, D2), as a
      :class:`Study`; :class:`Protocol` says how a response becomes numbers.
Identification
    - :func:`frf_experiment` -- a white-noise FRF run on a rig;
      :func:`frfs_from_run` -- its FRFs; :func:`fit_frf_runs` -- the model fitted
      to such runs.
Tuning
    - :class:`TuneRequest` and :func:`run_tuning` -- one tuning of Kp2 and D2, on
      the model or a rig, as ``tmd tune`` runs it.
Rigs and runs
    - :class:`VirtualRig` -- the simulated rig; :class:`EBox` -- the fixed-rate
      loop that runs a controller on any rig; :class:`Run` -- what a run recorded;
    - :func:`save_run`, :func:`load_run` -- run files (HDF5), and
      :func:`write_rrd` -- their viewing copy for the Rerun viewer.
Errors
    - :class:`TmdError` -- the base of every error the package raises on bad input.

The modules (:mod:`tmd.study`, :mod:`tmd.tuning`, ...) hold more; each one's
docstring is its index. The command line ``tmd`` calls the same functions.
"""

import importlib

#: Each entry point and the module it lives in.
ENTRY_POINTS = {
    "load_params": "params", "RigParams": "params", "ParamsError": "params",
    "draw_plant": "plant",
    "setup_system": "modes",
    "passive_study": "study", "active_study": "study", "Study": "study",
    "Protocol": "simulate",
    "frf_experiment": "identify", "frfs_from_run": "identify", "fit_frf_runs": "fit",
    "TuneRequest": "tuning", "run_tuning": "tuning",
    "VirtualRig": "virtual", "EBox": "ebox", "Run": "ebox",
    "save_run": "runs", "load_run": "runs", "write_rrd": "rerun_log",
    "TmdError": "errors",
}

#: The modules a user imports, the book's API reference: one page each.
MODULES = ("params", "plant", "models", "modes", "simulate", "energy", "study", "identify",
           "fit", "tuning", "tuning_rig", "tuning_bias", "virtual", "ebox", "runs", "rerun_log",
           "recording", "files", "limits", "errors", "vocabulary")

__all__ = [*ENTRY_POINTS, "ENTRY_POINTS", "MODULES", "__version__"]


def __getattr__(name):
    if name in ENTRY_POINTS:
        module = importlib.import_module(f".{ENTRY_POINTS[name]}", __name__)
        return getattr(module, name)
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("tmd")
        except PackageNotFoundError:  # running from a source tree that is not installed
            value = "0+unknown"
        globals()["__version__"] = value
        return value
    if name in MODULES:  # tmd.study without "import tmd.study"
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'tmd' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *__all__, *MODULES})
