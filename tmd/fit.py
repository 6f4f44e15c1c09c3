"""A twin fitted to the rig: the parametric model fitted to recorded FRF runs.

The tuner's twin, its safety check and the corrected criteria all read the parameter
files; at a real rig those are estimates. :func:`fit_frf_runs` fits the model to
white-noise FRF runs (``tmd identify frf``): the plant transfers theta1/u and theta2/u
from the payload's DAC to the encoders (the two-point FRFs, independent of the
controller that ran), as the E-box sees them: the mechanics held over a sample, the
payload motor's lead and the encoders' resonance (the held mechanics of
:mod:`tmd.tuning.safety`, with the rig's dynamics), the computation delay.

The fit is a least-squares fit (scipy's ``least_squares``) of the relative complex
error, each bin weighted by its coherence as the H1 estimate's spread is,
``sqrt(coh / (1 - coh))``, over the bins of coherence at least :data:`MIN_COHERENCE`.
The quantities are fitted in log (each a factor on the files' value); the standard
errors come from the Jacobian at the optimum, scaled by the residual's spread.

The FRFs from a voltage determine the inertias, the rod and its damping only over the
torque per volt ``ampl Ke``. Given a stiffness run too (``tmd identify stiffness``: the
rod's stiffness from the force sensor, whatever the gain), the torque constant Ke is
fitted as well, the run's k_rod a residual of its line fit's standard error; without
one, Ke is the files' and every fitted inertia, stiffness and damping is relative to
it (off by the factor the files' Ke is off). A quantity whose relative standard error exceeds
:data:`MAX_RELATIVE_SIGMA` is not identified by the runs and is refused by name.

- :func:`fit_frf_runs` -- the model fitted to FRF runs (and stiffness runs), as a
  :class:`Fit`;
- :class:`Fit` -- a fitted twin: each quantity's value and standard error, the files'
  values, the runs, the bins used and the residual;
- :func:`write_fit` -- a parameter folder of the files with the fitted values in place;
- :func:`model_frfs` -- theta1/u and theta2/u [rad/V] of a rig's files as the E-box sees
  them;
- :data:`FIT_QUANTITIES` -- what the fit determines: name -> the (file, key) its value is
  read from;
- :exc:`FitError` -- the runs cannot be fitted, or do not identify a quantity.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from pathlib import Path

import numpy as np

from .errors import TmdError
from .params import RigParams
from .plant import SPREAD_QUANTITIES

__all__ = ["FIT_QUANTITIES", "FitError", "Fit", "model_frfs", "fit_frf_runs", "write_fit"]

#: What the fit determines (Ke only with a stiffness run): name -> the (file, key) its
#: value is read from; it is written wherever a file holds the same physical quantity
#: (:data:`tmd.plant.SPREAD_QUANTITIES`: one rod, one payload).
FIT_QUANTITIES = {name: SPREAD_QUANTITIES[name][0] for name in
                  ("I1", "I2", "k_rod", "d2", "encoder_resonance", "actuator_zero", "Ke")}
#: Bins of lower coherence are left out of the fit.
MIN_COHERENCE = 0.5
#: A quantity of larger relative standard error is not identified by the runs.
MAX_RELATIVE_SIGMA = 0.1
#: A quantity with a frequency of its own is identified only where the coherent bins
#: reach this share of it: a resonance far above the band excited moves nothing (a
#: record of noise to 20 Hz put the 900 Hz encoder at 431 +- 78 Hz).
REACH = 0.5


class FitError(TmdError, ValueError):
    """The runs cannot be fitted, or do not identify a quantity."""


@dataclasses.dataclass
class Fit:
    """A fitted twin: `values` and `sigma` (absolute, in the files' units) by name of
    :data:`FIT_QUANTITIES`, the files' values, the runs, the bins used and the residual."""

    values: dict
    sigma: dict
    files: dict
    runs: list
    bins: int
    rms_residual: float
    params: RigParams  # the files with the fitted values

    def __repr__(self) -> str:
        values = ", ".join(f"{k} = {v:.5g} +- {self.sigma[k]:.2g}" for k, v in self.values.items())
        return (f"Fit({len(self.runs)} run{'s' * (len(self.runs) != 1)}, {self.bins} bins, "
                f"rms residual {self.rms_residual:.3g}: {values})")

    def as_dict(self) -> dict:
        return {"values": self.values, "sigma": self.sigma, "files": self.files,
                "relative_sigma": {k: self.sigma[k] / self.values[k] for k in self.values},
                "runs": [str(r) for r in self.runs], "bins": self.bins,
                "rms_residual": self.rms_residual}


def _with(params: RigParams, values: dict) -> RigParams:
    out = params
    for name, v in values.items():
        for group, key in SPREAD_QUANTITIES[name]:
            if key in getattr(out, group):
                out = out.replace(group, **{key: float(v)})
    return out


def model_frfs(params: RigParams, f_hz, delay: int = 1) -> np.ndarray:
    """theta1/u and theta2/u of the rig `params` describes, as the E-box sees them, at
    `f_hz`: shape (2, F), complex [rad/V].

    Parameters
    ----------
    params : RigParams
        The rig, with its dynamics of rig.toml.
    f_hz : array_like
        Frequencies [Hz].
    delay : int, optional
        Computation delay [samples].

    Returns
    -------
    ndarray, shape (2, F)
        theta1/u and theta2/u [rad/V].
    """
    from .tuning.safety import _held_mechanics

    fs = float(params.ebox.sample_rate)
    Ad, Bd, Cm = _held_mechanics(params, dynamics=True)
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) / fs)
    n = Ad.shape[0]
    X = np.linalg.solve(z[:, None, None] * np.eye(n) - Ad, np.broadcast_to(Bd[:, 0],
                                                                          (z.size, n))[..., None])
    return ((Cm @ X)[..., 0] * z[:, None] ** (-delay)).T


def _measured(paths, params, f_band):
    """The plant FRFs of the FRF run files, (f, H (2, F), coherence (2, F)) stacked, and
    the stiffness runs' (k_rod, its standard error)."""
    from . import identify, runs

    fs_all, H_all, C_all, used, stiff = [], [], [], [], []
    for path in paths:
        rec = runs.load_run(path)
        exp, config = rec.experiment, rec.experiment.get("rig", {}).get("config")
        if exp.get("name") == "static_ramp" and exp.get("dac") == 1:
            fit = identify.stiffness_fit(rec.run, params)
            x, y = fit["angle"], fit["torque"]
            r = y - (fit["k_rod"] * x + fit["offset"])
            se = float(np.sqrt(np.sum(r * r) / max(len(x) - 2, 1) / np.sum((x - x.mean())**2)))
            stiff.append((fit["k_rod"], max(se, 1e-4 * abs(fit["k_rod"]))))
            used.append(Path(path))
            continue
        if exp.get("name") != "frf" or "nperseg" not in exp:
            raise FitError(f"{path}: neither a white-noise FRF run (tmd identify frf) nor a "
                           f"stiffness run (tmd identify stiffness); its experiment is "
                           f"{exp.get('name', '?')!r}")
        if config is None:
            raise FitError(f"{path}: the run does not say the rig's configuration (its "
                           f"experiment's rig.config; tmd identify frf --config records it); "
                           f"the fit is of the TMD configuration")
        if config != "tmd":
            raise FitError(f"{path}: a run of the {config!r} configuration; the fit is of the "
                           f"TMD configuration (tmd identify frf --config tmd)")
        if rec.controller.get("Kp2", 0) or rec.controller.get("D2", 0):
            raise FitError(f"{path}: the TMD's controller ran (Kp2 = "
                           f"{rec.controller.get('Kp2')}, D2 = {rec.controller.get('D2')}): "
                           f"theta/u is then not the plant's; record with --Kp2 0 --D2 0")
        frfs = identify.frfs_from_run(rec.run, int(exp["nperseg"]))
        a, b = frfs["theta1_over_u"], frfs["theta2_over_u"]
        keep = (a.f_hz >= f_band[0]) & (a.f_hz <= f_band[1])
        fs_all.append(a.f_hz[keep])
        H_all.append(np.vstack([a.H[keep], b.H[keep]]))
        C_all.append(np.vstack([a.coherence[keep], b.coherence[keep]]))
        used.append(Path(path))
    if not fs_all:
        raise FitError("no FRF run among the runs named: the fit needs at least one "
                       "(tmd identify frf)")
    return (np.concatenate(fs_all), np.hstack(H_all), np.hstack(C_all), used, stiff)


def fit_frf_runs(paths, params: RigParams, *, f_band=(2.0, None), delay: int = 1) -> Fit:
    """Fit :data:`FIT_QUANTITIES` to the FRF run files `paths` (see the module's text).

    Parameters
    ----------
    paths : path, RecordedRun or a list of them
        Run files (.h5), or the runs :func:`tmd.runs.load_run` read from them, of
        white-noise FRF runs of the TMD configuration with the TMD's
        controller off (``tmd identify frf``), and optionally stiffness runs (``tmd
        identify stiffness``), which add Ke to the fit.
    params : RigParams
        The parameter files: the model fitted and the values it starts from.
    f_band : (float, float or None), optional
        The band of bins fitted [Hz]; an upper end of None is the Nyquist frequency.
    delay : int, optional
        Computation delay of the model [samples].

    Returns
    -------
    Fit

    Raises
    ------
    FitError
        No run, too few bins of coherence, or a quantity the runs do not identify
        (named, with its relative standard error).
    """
    from scipy.optimize import least_squares

    from .runs import RecordedRun

    if isinstance(paths, (str, os.PathLike, RecordedRun)):
        paths = [paths]
    paths = [p.path if isinstance(p, RecordedRun) else p for p in paths]
    if not paths:
        raise FitError("name at least one FRF run (tmd identify frf --json ...; its .h5)")
    fs = float(params.ebox.sample_rate)
    band = (f_band[0], fs / 2 if f_band[1] is None else f_band[1])
    f, H, C, used, stiff = _measured(paths, params, band)
    ok = np.isfinite(H) & (C >= MIN_COHERENCE) & (np.abs(H) > 0)
    if ok.sum() < 4 * len(FIT_QUANTITIES):
        raise FitError(f"only {int(ok.sum())} FRF bins of coherence {MIN_COHERENCE:g} or more "
                       f"between {band[0]:g} and {band[1]:g} Hz: excite more (--rms) or "
                       f"record longer (--duration)")
    w = np.sqrt(np.clip(C, 0, 1 - 1e-6) / (1 - np.clip(C, 0, 1 - 1e-6)))
    names = [n for n in FIT_QUANTITIES if n != "Ke" or stiff]
    files = {n: getattr(params, FIT_QUANTITIES[n][0])[FIT_QUANTITIES[n][1]].value
             for n in names}

    def values_of(x):
        return {n: files[n] * math.exp(v) for n, v in zip(names, x)}

    def residual(x):
        try:
            M = model_frfs(_with(params, values_of(x)), f, delay)
        except TmdError:
            return np.full(2 * int(ok.sum()), 1e3)
        e = (M - H) / np.abs(H) * w
        e = e[ok]
        k_rod = values_of(x)["k_rod"]
        return np.concatenate([e.real, e.imag, [(k_rod - k) / sk for k, sk in stiff]])

    sol = least_squares(residual, np.zeros(len(names)), method="trf", x_scale=1.0,
                        bounds=(np.full(len(names), -3.0), np.full(len(names), 3.0)))
    J = sol.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    s2 = 2 * sol.cost / dof
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        rel = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        rel = np.full(len(names), np.inf)
    bad = [f"{n} (relative standard error {r:.2g})" for n, r in zip(names, rel)
           if not (np.isfinite(r) and r <= MAX_RELATIVE_SIGMA)]
    f_top = float(np.max(np.broadcast_to(f, ok.shape)[ok]))
    t = params.tmd
    own = {"encoder_resonance": files["encoder_resonance"],
           "actuator_zero": files["actuator_zero"],
           "I2": math.sqrt(t.k_rod / t.I2) / (2 * math.pi)}  # the TMD's anti-resonance
    bad += [f"{n} (its {hz:.3g} Hz lies beyond the coherent bins, which end at "
            f"{f_top:.3g} Hz)" for n, hz in own.items()
            if f_top < REACH * hz and not any(n in b for b in bad)]
    if bad:
        raise FitError(f"the runs do not identify {', '.join(bad)}: no mode excites it "
                       f"enough; add a run that does (a longer record, more excitation)")
    vals = values_of(sol.x)
    # the sigma of a log-parameter is the relative sigma of the value
    sigma = {n: vals[n] * float(r) for n, r in zip(names, rel)}
    return Fit(vals, sigma, files, used, int(ok.sum()),
               float(math.sqrt(2 * sol.cost / max(J.shape[0], 1))), _with(params, vals))


def write_fit(fit: Fit, src: RigParams, out) -> Path:
    """Write the parameter folder `out`: `src`'s files, each fitted value replaced and
    its note naming the fit, its standard error and the runs. `out` must not exist (or
    be an empty folder); each file is written whole (tmd.files.atomic_write).

    Parameters
    ----------
    fit : Fit
    src : RigParams
        The parameter folder fitted (its files and its .py files are copied).
    out : path
        The folder to write.

    Returns
    -------
    Path
        `out`.
    """
    from .files import atomic_write

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FitError(f"--out {out}: exists and is not an empty folder; the fitted "
                       f"parameters go into a folder of their own")
    out.mkdir(parents=True, exist_ok=True)
    runs = ", ".join(p.name for p in fit.runs)
    targets: dict = {}
    for name in fit.values:
        for group, key in SPREAD_QUANTITIES[name]:
            targets.setdefault(group, []).append((key, name))
    for path in src.files:
        text = path.read_text()
        for key, name in targets.get(path.stem, ()):
            v, s = fit.values[name], fit.sigma[name]
            pat = re.compile(rf"(\[{re.escape(key)}\]\n(?:[^\[]*?\n)?)value = [^\n]+")
            if not pat.search(text):
                continue
            text = pat.sub(lambda m: m.group(1) + f"value = {v!r}", text, count=1)
            note = (f'note = "Fitted: {v:.6g} +- {s:.2g} (1 sigma, {100 * s / v:.2g} %) to '
                    f'the runs {runs}; the files had {fit.files[name]:.6g}."')
            sec = re.compile(rf"(\[{re.escape(key)}\]\n(?:(?!\n\[)[\s\S])*?)note = [^\n]+")
            if sec.search(text):
                text = sec.sub(lambda m: m.group(1) + note, text, count=1)
        atomic_write(out / path.name, text)
    for extra in sorted(p for p in src.directory.iterdir() if p.suffix == ".py"):
        atomic_write(out / extra.name, extra.read_bytes())
    return out
