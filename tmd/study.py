"""Energy studies of the TMD over grids of its parameters.

Passive studies vary the rod's stiffness k_rod and damping d2; active studies
vary the PD gains Kp2 and D2 of the TMD motor (grounded, Fig. 3.13) on a fixed
rod. Every result carries the protocol it was computed under
(:class:`tmd.simulate.Protocol`).

The criteria (see :mod:`tmd.energy` for the normalization):

``J``
    fraction of the input energy dissipated in the damper d2 (3.2);
``J_ctrl_mean``, ``J_ctrl_rms``
    mean and rms of the controller power as the thesis books it,
    tau (omega1 - omega2), over the mean input power (3.14a/b);
``J_extracted``
    the power the grounded motor really takes out, -tau omega2, over the
    mean input power;
``J_total``
    d2 and controller together (5.2);
``rms_theta1``
    rms of the payload angle [rad].

Every map is NaN where the parameter set is unstable (an eigenvalue of the
continuous-time closed loop in the right half-plane, for example where the
effective stiffness ``k_rod + Kp2 ampl Ke`` is negative); the ``stable`` map
says where. An optimum is only ever taken over stable points, and a grid with
none is an error.

Studies:

- :func:`passive_study` -- J and rms theta1 over a grid of the rod, k_rod x d2, of the
  passive TMD;
- :func:`active_study` -- the controller's criteria and rms theta1 over a grid of its
  gains, Kp2 x D2, on a fixed rod;
- :class:`Study` -- a grid study's axes, maps and optima;
- :func:`default_passive_axes`, :func:`default_active_axes` -- the axes ``tmd study``
  uses, about the tuned stiffness I2 omega^2;
- :func:`log_axis`, :func:`lin_axis` -- n log-spaced or evenly spaced values, checked;
- :func:`evaluate` -- every criterion for each parameter set (arrays broadcast);
- :func:`rms_without_tmd` -- rms theta1 [rad] of the payload alone, the TMD removed;
- :func:`perturbation_sweep` -- a criterion along one parameter, with its perturbation
  gradient (3.5, 3.8);
- :func:`white_noise_response` -- the stationary response to white-noise torque on the
  payload.

Names and checks:

- :data:`CRITERIA` -- the criteria by the names the commands take: (map key, what it
  is);
- :func:`criterion_key` -- the map key of a criterion given by its name;
- :data:`DEFAULT_PROTOCOL` -- the protocol a study uses unless told otherwise;
- :func:`as_protocol` -- a :class:`~tmd.simulate.Protocol`, or one from its name;
- :func:`check_frequency` -- refuse a disturbance frequency below the lowest mode a rig
  may have or, under a sampled protocol, at or above the Nyquist frequency;
- :func:`check_grid` -- refuse a grid whose maps would need more than
  :data:`MAX_GRID_BYTES`;
- :data:`MAX_GRID_BYTES` -- the memory a grid may take [bytes];
- :exc:`StudyError` -- bad input to a study: a frequency, a range or a grid size.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import models
from .errors import TmdError
from .params import MODE_BAND, RigParams
from .simulate import Protocol, harmonic_moments, is_stable, tmd_matrices
from .vocabulary import CRITERIA, DEFAULT_PROTOCOL

__all__ = [
    "StudyError",
    "Study",
    "evaluate",
    "rms_without_tmd",
    "passive_study",
    "active_study",
    "default_passive_axes",
    "default_active_axes",
    "log_axis",
    "lin_axis",
    "check_frequency",
    "white_noise_response",
    "perturbation_sweep",
    "MAX_GRID_BYTES",
    "CRITERIA",
    "DEFAULT_PROTOCOL",
    "criterion_key",
    "as_protocol", "check_grid"]



def criterion_key(name: str) -> str:
    """The map key of a criterion given by its name (:data:`CRITERIA`): ``"d2"`` -> ``"J"``,
    ``"mean"`` -> ``"J_ctrl_mean"``. The names are those of the command line and of the
    tuner; the keys name the maps of a :class:`Study`.

    Parameters
    ----------
    name : str
        A criterion's name, a key of :data:`CRITERIA`.

    Returns
    -------
    str
        The key of its map.

    Raises
    ------
    StudyError
        If `name` is no criterion's name (the message says so when it is a map's key).

    Examples
    --------
    >>> criterion_key("extracted")
    'J_extracted'
    """
    try:
        return CRITERIA[name][0]
    except (KeyError, TypeError):
        keys = {v[0]: k for k, v in reversed(CRITERIA.items())}
        hint = (f" ({name!r} is the key of its map; the criterion is called {keys[name]!r})"
                if name in keys else "")
        raise StudyError(f"unknown criterion {name!r}{hint}; choose from "
                         f"{', '.join(CRITERIA)}") from None


def as_protocol(protocol, params: RigParams | None = None) -> Protocol:
    """A :class:`~tmd.simulate.Protocol`, or one from its name (``"steady"``,
    ``"rest-5s"``, ``"rest-10s-last-2s"``) with a unit disturbance amplitude, held at the
    E-box rate of `params` (2048 Hz without), as ``tmd study --params`` makes it.

    Parameters
    ----------
    protocol : Protocol or str
        A protocol, returned as it is, or its name (:meth:`Protocol.parse`).
    params : RigParams, optional
        The rig whose ``ebox.sample_rate`` [Hz] a protocol given by name is sampled at.

    Returns
    -------
    Protocol

    Raises
    ------
    StudyError
        If `protocol` is neither, or its name is not a protocol's.

    Examples
    --------
    >>> as_protocol("rest-10s-last-2s").window
    2.0
    """
    if isinstance(protocol, Protocol):
        return protocol
    if isinstance(protocol, str):
        try:
            if params is None:
                return Protocol.parse(protocol)
            return Protocol.parse(protocol, sample_rate=params.ebox.sample_rate)
        except ValueError as exc:
            raise StudyError(str(exc)) from None
    raise StudyError(f"a protocol is a tmd.simulate.Protocol or its name, got {protocol!r}")


#: Memory a grid may take before it is refused [bytes].
MAX_GRID_BYTES = 4 * 2**30
_BYTES_PER_POINT = 8 * (25 + 4 * 100 + 60)  # moments, expm work space, streaming state


class StudyError(TmdError, ValueError):
    """Bad input to a study: frequency, range or grid size."""


def check_frequency(freq: float, protocol: Protocol) -> None:
    """A disturbance frequency must lie from :data:`tmd.params.MODE_BAND` [0] (the
    lowest mode a rig may have) up to, sampled, the Nyquist frequency.

    Parameters
    ----------
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol
        Its sample rate, if any, sets the Nyquist frequency (a steady protocol has none).

    Raises
    ------
    StudyError
        If `freq` is not positive and finite, lies below the band, or is at or above
        the Nyquist frequency.
    """
    if not (np.isfinite(freq) and freq > 0):
        raise StudyError(f"the disturbance frequency must be positive, got {freq!r} Hz")
    if freq < MODE_BAND[0]:
        raise StudyError(f"--freq {freq:g} Hz: the disturbance frequency lies below "
                         f"{MODE_BAND[0]:g} Hz, the lowest mode this toolkit resolves")
    if protocol.sample_rate is not None and freq >= protocol.sample_rate / 2:
        raise StudyError(f"the disturbance frequency {freq:g} Hz is at or above the Nyquist "
                         f"frequency {protocol.sample_rate / 2:g} Hz of the protocol's rate")


def log_axis(lo: float, hi: float, n: int, name: str) -> np.ndarray:
    """n log-spaced values from lo to hi; positive bounds required.

    Parameters
    ----------
    lo, hi : float
        First and last value, positive.
    n : int
        Number of values, at least 1.
    name : str
        The axis' name, for the messages.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    StudyError
        If `n` is less than 1, a bound is not positive and finite, or the range is empty
        (``hi <= lo`` with ``n > 1``).
    """
    if not n >= 1:
        raise StudyError(f"{name}: the grid needs at least one point, got {n}")
    if not (np.isfinite(lo) and np.isfinite(hi) and lo > 0 and hi > 0):
        raise StudyError(f"{name}: a log-spaced range needs positive bounds, got [{lo!r}, {hi!r}]")
    if not hi > lo and n > 1:
        raise StudyError(f"{name}: the range [{lo!r}, {hi!r}] is empty")
    return np.geomspace(lo, hi, n)


def lin_axis(lo: float, hi: float, n: int, name: str) -> np.ndarray:
    """n evenly spaced values from lo to hi.

    Parameters
    ----------
    lo, hi : float
        First and last value, finite.
    n : int
        Number of values, at least 1.
    name : str
        The axis' name, for the messages.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    StudyError
        If `n` is less than 1, a bound is not finite, or the range is empty
        (``hi <= lo`` with ``n > 1``).
    """
    if not n >= 1:
        raise StudyError(f"{name}: the grid needs at least one point, got {n}")
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise StudyError(f"{name}: the range bounds must be finite, got [{lo!r}, {hi!r}]")
    if not hi > lo and n > 1:
        raise StudyError(f"{name}: the range [{lo!r}, {hi!r}] is empty")
    return np.linspace(lo, hi, n)


def _check_rod(k_rod, d2) -> None:
    """The rod's stiffness finite and the damping finite and non-negative (NaN fails
    every comparison: the checks ask for what must hold, not for what must not)."""
    def shown(a):
        a = np.asarray(a, dtype=float)
        return f"{float(a):g}" if a.ndim == 0 else f"values from {np.min(a):g} to {np.max(a):g}"

    if not np.all(np.isfinite(np.asarray(k_rod, dtype=float))):
        raise StudyError(f"the rod stiffness k_rod must be finite, got {shown(k_rod)}")
    if not np.all(np.asarray(d2, dtype=float) >= 0) or not np.all(np.isfinite(d2)):
        raise StudyError(f"the damping d2 must be finite and non-negative, got {shown(d2)}")


def check_grid(shape) -> None:
    """Refuse a grid of `shape` whose maps would need more than MAX_GRID_BYTES, before
    anything of it is made (Python integers: no overflow however large).

    Parameters
    ----------
    shape : sequence of int
        Points along each axis of the grid (as ``(k_rod.size, d2.size)``).

    Raises
    ------
    StudyError
        If the grid's maps and work space would need more than
        :data:`MAX_GRID_BYTES`.

    Examples
    --------
    >>> check_grid((61, 61))
    """
    points = 1
    for k in shape:
        points *= int(k)
    need = points * _BYTES_PER_POINT
    if need > MAX_GRID_BYTES:
        big = need >= 2**100
        size = "more than 2**70 GiB" if big else f"{need / 2**30:.1f} GiB"
        raise StudyError(f"a grid of {'more than 2**60' if big else f'{points:.3g}'} points "
                         f"needs {'' if big else 'about '}{size}, more "
                         f"than the {MAX_GRID_BYTES / 2**30:.0f} GiB allowed; use fewer points")


def _quadratic_forms(shape, d1, d2, k_act, d_act):
    """Q matrices over z = [theta1, theta2, omega1, omega2, T] for each power."""
    def zeros():
        return np.zeros(shape + (5, 5))

    d1, d2, k_act, d_act = (np.broadcast_to(v, shape) for v in (d1, d2, k_act, d_act))
    Q = {}
    q = zeros()
    q[..., 2, 4] = q[..., 4, 2] = 0.5
    Q["in"] = q
    q = zeros()
    q[..., 2, 2] = d1
    Q["d1"] = q
    q = zeros()
    q[..., 2, 2] = q[..., 3, 3] = d2
    q[..., 2, 3] = q[..., 3, 2] = -d2
    Q["d2"] = q
    tau = np.zeros(shape + (5,))  # tau = k_act (th1 - th2) + d_act (w1 - w2)
    tau[..., 0], tau[..., 1], tau[..., 2], tau[..., 3] = k_act, -k_act, d_act, -d_act
    e = np.zeros(5)
    e[2], e[3] = 1.0, -1.0
    w2 = np.zeros(5)
    w2[3] = 1.0

    def sym(a, b):
        return 0.5 * (a[..., :, None] * b[..., None, :] + b[..., :, None] * a[..., None, :])

    Q["ctrl"] = sym(tau, np.broadcast_to(e, shape + (5,)))
    Q["ext"] = -sym(tau, np.broadcast_to(w2, shape + (5,)))
    q = zeros()
    q[..., 0, 0] = 1.0
    Q["theta1_sq"] = q
    return Q, (tau, np.broadcast_to(e, shape + (5,)))


def evaluate(params: RigParams, freq: float, protocol: Protocol, *, k_rod, d2, k_act=0.0,
             d_act=0.0, I2=None, rms_power: bool = False) -> dict:
    """Every criterion for each parameter set (arrays broadcast).

    Parameters
    ----------
    params : RigParams
        I1, k1, d1 (and I2 unless given) from ``params.tmd``.
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol or str
        How a response becomes numbers, or its name (:func:`as_protocol`).
    k_rod, d2 : array_like
        Rod stiffness [N m/rad] and damping [N m s/rad].
    k_act, d_act : array_like, optional
        Stiffness and damping made by the TMD motor, ``Kp2 ampl Ke`` and
        ``D2 ampl Ke`` [N m/rad, N m s/rad].
    I2 : float or array_like, optional
        The TMD's inertia [kg m^2] in place of ``params.tmd``'s.
    rms_power : bool
        Also compute ``J_ctrl_rms`` (rms of the sampled controller power);
        NaN otherwise.

    Returns
    -------
    dict of ndarray
        ``J``, ``J_ctrl_mean``, ``J_ctrl_rms``, ``J_extracted``, ``J_total``,
        ``rms_theta1`` [rad], ``p_in`` [W], ``balance_residual`` (relative),
        each NaN where the set is unstable, and ``stable`` (bool).
    """
    protocol = as_protocol(protocol, params)
    check_frequency(freq, protocol)
    _check_rod(k_rod, d2)
    t = params.tmd
    I2 = t.I2 if I2 is None else I2
    shape = np.broadcast_shapes(np.shape(k_rod), np.shape(d2), np.shape(k_act), np.shape(d_act))
    check_grid(shape)
    A, B = tmd_matrices(t.I1, I2, t.k1, t.d1, k_rod, d2, k_act, d_act)
    Q, product = _quadratic_forms(shape, t.d1, d2, k_act, d_act)
    # one eigen-decomposition for the stability check and the moments' modal closed form
    modes = None if protocol.start == "steady" else np.linalg.eig(A)
    stable = is_stable(A, None if modes is None else modes[0])
    # only the stable sets are simulated: an unstable one's response grows without bound
    sel = np.broadcast_to(stable, shape)
    m = harmonic_moments(A[sel], B[sel], 2 * np.pi * freq, protocol,
                         product=tuple(c[sel] for c in product) if rms_power else None,
                         modes=None if modes is None else tuple(x[sel] for x in modes))
    mean = {name: m.mean(q[sel]) for name, q in Q.items()}
    p_in = mean["in"]
    k_rod_s, I2_s = np.broadcast_to(k_rod, shape)[sel], np.broadcast_to(I2, shape)[sel]

    def stored(x):
        return 0.5 * (t.I1 * x[..., 2] ** 2 + I2_s * x[..., 3] ** 2 + t.k1 * x[..., 0] ** 2
                      + k_rod_s * (x[..., 0] - x[..., 1]) ** 2)

    d_stored = (stored(m.x_end) - stored(m.x_start)) / m.window
    residual = p_in - (d_stored + mean["d1"] + mean["d2"] + mean["ext"])
    values = {
        "J": mean["d2"] / p_in,
        "J_ctrl_mean": mean["ctrl"] / p_in,
        "J_ctrl_rms": m.product_rms / p_in,
        "J_extracted": mean["ext"] / p_in,
        "J_total": (mean["d2"] + mean["ctrl"]) / p_in,
        "rms_theta1": np.sqrt(mean["theta1_sq"]),
        "p_in": p_in,
        "balance_residual": residual / p_in,
    }
    out = {}
    for k, v in values.items():
        out[k] = np.full(shape, np.nan)
        out[k][sel] = v
    out["stable"] = np.array(sel)
    return out


def perturbation_sweep(params: RigParams, freq: float, protocol: Protocol, name: str, values,
                       step: float, criterion: str = "d2", **fixed):
    """A criterion along one parameter, with its perturbation gradient (3.5, 3.8).

    Parameters
    ----------
    params : RigParams
        The rig; k_rod and d2 default to ``params.tmd``'s.
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol or str
        How a response becomes numbers, or its name (:func:`as_protocol`).
    name : {"k_rod", "d2", "k_act", "d_act"}
        The parameter that varies; `fixed` gives the others.
    values : array_like
        Where to evaluate.
    step : float
        The perturbation: ``dJ ~ (J(x + step) - J(x)) / step``.
    criterion : str, optional
        The criterion's name (:data:`CRITERIA`: ``"d2"``, ``"mean"``, ...) to sweep.
    **fixed
        Keyword arguments of :func:`evaluate` (``k_rod``, ``d2``, ``k_act``, ``d_act``,
        ``I2``, ``rms_power``).

    Returns
    -------
    J, dJ : ndarray
        The criterion at `values` and its perturbation gradient there.
    """
    if name not in ("k_rod", "d2", "k_act", "d_act"):
        raise StudyError(f"cannot sweep {name!r}")
    if not step > 0:
        raise StudyError(f"the perturbation step must be positive, got {step!r}")
    x = np.asarray(values, dtype=float)
    kwargs = {"k_rod": params.tmd.k_rod, "d2": params.tmd.d2, **fixed}
    kwargs[name] = np.concatenate([x, x + step])
    J = evaluate(params, freq, protocol, **kwargs)[criterion_key(criterion)]
    return J[:x.size], (J[x.size:] - J[:x.size]) / step


def rms_without_tmd(params: RigParams, freq: float, protocol: Protocol) -> float:
    """rms theta1 [rad] of the payload alone (the TMD removed: no rod).

    Without the rod the TMD's state is a free double integrator, which has no
    eigenvector basis; it does not touch theta1, so it is tied to ground by a
    unit spring and damper here to keep the system diagonalizable.

    Parameters
    ----------
    params : RigParams
        I1, I2, k1, d1 from ``params.tmd``.
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol or str
        How a response becomes numbers, or its name (:func:`as_protocol`).

    Returns
    -------
    float
        rms theta1 [rad].
    """
    protocol = as_protocol(protocol, params)
    check_frequency(freq, protocol)
    t = params.tmd
    A, B = tmd_matrices(t.I1, t.I2, t.k1, t.d1, 0.0, 0.0)
    A[3, 1] = A[3, 3] = -1.0
    m = harmonic_moments(A, B, 2 * np.pi * freq, protocol)
    return float(np.sqrt(m.second[0, 0]))


@dataclasses.dataclass
class Study:
    """A grid study: axes, maps and optima.

    Attributes
    ----------
    kind : {"passive", "active"}
    freq : float
        The disturbance frequency [Hz].
    protocol : Protocol
    axes : dict
        Axis name -> 1-D array, in map order (``k_rod``, ``d2`` or ``Kp2``, ``D2``).
    maps : dict
        Map key (``J``, ``J_ctrl_mean``, ..., ``rms_theta1``, ``stable``) -> 2-D array.
    criterion : str
        The criterion's name (:data:`CRITERIA`) that :meth:`optimum` maximizes.
    rms_none : float
        rms theta1 [rad] of the payload without the TMD, under the same protocol.
    """

    kind: str
    freq: float
    protocol: Protocol
    axes: dict
    maps: dict
    criterion: str
    rms_none: float

    @property
    def key(self) -> str:
        """The key of the criterion's map in :attr:`maps`."""
        return criterion_key(self.criterion)

    def __repr__(self) -> str:
        names = list(self.axes)
        shape = "x".join(str(self.axes[n].size) for n in names)
        return (f"Study({self.kind}, {self.freq:g} Hz, {self.protocol.name}, {shape} over "
                f"({', '.join(names)}), criterion {self.criterion!r})")

    def _at(self, index) -> dict:
        names = list(self.axes)
        out = {names[0]: float(self.axes[names[0]][index[0]]),
               names[1]: float(self.axes[names[1]][index[1]])}
        return out

    def _best(self, key: str, sign: float) -> dict:
        z = np.where(self.maps["stable"], sign * self.maps[key], np.nan)
        if not np.any(np.isfinite(z)):
            names = list(self.axes)
            raise StudyError(
                f"no stable point on the {self.kind} grid at {self.freq:g} Hz: every "
                f"({names[0]}, {names[1]}) on it makes the closed loop unstable"
                + (" (the effective stiffness k_rod + Kp2 ampl Ke must stay positive)"
                   if self.kind == "active" else ""))
        index = np.unravel_index(np.nanargmax(z), z.shape)
        out = self._at(index)
        out.update({k: (bool(v[index]) if v.dtype == bool else float(v[index]))
                    for k, v in self.maps.items()})
        return out

    def optimum(self, criterion: str | None = None) -> dict:
        """The stable grid point where `criterion` is maximal.

        Parameters
        ----------
        criterion : str, optional
            A criterion's name (:data:`CRITERIA`: ``"d2"``, ``"mean"``, ``"rms"``,
            ``"extracted"``, ...); default the study's own.

        Returns
        -------
        dict
            The point's axis values and every map's value there, as plain numbers.
        """
        return self._best(criterion_key(criterion or self.criterion), 1.0)

    def min_rms(self) -> dict:
        """The stable grid point of least rms theta1, as :meth:`optimum` gives one."""
        return self._best("rms_theta1", -1.0)

    def as_dict(self) -> dict:
        return {
            "kind": self.kind,
            "freq_hz": self.freq,
            "protocol": self.protocol.as_dict(),
            "criterion": self.key,  # the map's key, as in the JSON of tmd study and tmd tune
            "criterion_name": self.criterion,
            "axes": {k: v.tolist() for k, v in self.axes.items()},
            "maps": {k: v.tolist() for k, v in self.maps.items()},
            "rms_theta1_without_tmd": self.rms_none,
        }


def default_passive_axes(params: RigParams, freq: float, n: int, I2=None):
    """A grid centred (in log) on the tuned stiffness I2 omega^2 (/1.3 to x1.3) and damping
    from 1e-4 to 3 times I2 omega (relative damping 5e-5 to 1.5).

    Parameters
    ----------
    params : RigParams
        I2 from ``params.tmd`` unless given.
    freq : float
        Disturbance frequency [Hz]; omega = 2 pi freq.
    n : int
        Points per axis.
    I2 : float, optional
        The TMD's inertia [kg m^2] in place of tmd.toml's.

    Returns
    -------
    k_rod, d2 : ndarray, shape (n,)
        Log-spaced stiffness [N m/rad] and damping [N m s/rad].
    """
    I2 = params.tmd.I2 if I2 is None else I2
    w = 2 * np.pi * freq
    k0 = I2 * w * w
    return (log_axis(k0 / 1.3, 1.3 * k0, n, "k_rod"),
            log_axis(1e-4 * I2 * w, 3 * I2 * w, n, "d2"))


def default_active_axes(params: RigParams, freq: float, n: int, I2=None):
    """Kp2 for effective stiffness I2 omega^2 /1.3 to x1.3, D2 for 1e-4 to 3 times I2 omega.

    Parameters
    ----------
    params : RigParams
        The rod's k_rod (and I2 unless given) from ``params.tmd``; ``params.gain``.
    freq : float
        Disturbance frequency [Hz]; omega = 2 pi freq.
    n : int
        Points per axis.
    I2 : float, optional
        The TMD's inertia [kg m^2] in place of tmd.toml's.

    Returns
    -------
    Kp2, D2 : ndarray, shape (n,)
        Evenly spaced gains Kp2 [V/rad] and log-spaced gains D2 [V s/rad].
    """
    k, d = default_passive_axes(params, freq, n, I2)
    g = params.gain
    kp = models.kp_for_stiffness(np.array([k[0], k[-1]]), params.tmd.k_rod, g)
    return (lin_axis(kp[0], kp[-1], n, "Kp2"), models.d_for_damping(d, g))


def passive_study(params: RigParams, freq: float, protocol=DEFAULT_PROTOCOL, k_rod=None,
                  d2=None, *, I2=None, criterion: str = "d2", grid: int = 61) -> Study:
    """J and rms theta1 over the grid k_rod x d2 of the passive TMD (no actuator).

    Parameters
    ----------
    params : RigParams
        The rig (:func:`tmd.params.load_params`).
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol or str, optional
        How a response becomes numbers (:func:`as_protocol`); default
        :data:`DEFAULT_PROTOCOL`, as ``tmd study``.
    k_rod, d2 : array_like, optional
        The axes: rod stiffness [N m/rad] and damping [N m s/rad]; default
        :func:`default_passive_axes` with `grid` points each, as ``tmd study``.
    I2 : float, optional
        The TMD's inertia [kg m^2] in place of tmd.toml's.
    criterion : str, optional
        The criterion's name that :meth:`Study.optimum` maximizes; a passive TMD has
        no controller, so ``"d2"`` (the energy dissipated in the rod's damper).
    grid : int, optional
        Points per default axis.

    Returns
    -------
    Study

    Examples
    --------
    >>> import tmd
    >>> st = passive_study(tmd.load_params(), 40.0, "steady", grid=21)
    >>> k = st.optimum()["k_rod"]
    >>> round(k / (tmd.load_params().tmd.I2 * (2 * 3.14159265 * 40) ** 2), 2)
    1.0
    """
    protocol = as_protocol(protocol, params)
    if criterion != "d2":
        raise StudyError(f"criterion {criterion!r}: a passive study has no controller; its "
                         f"criterion is d2")
    if k_rod is None or d2 is None:
        k_default, d_default = default_passive_axes(params, freq, grid, I2)
        k_rod = k_default if k_rod is None else k_rod
        d2 = d_default if d2 is None else d2
    k_rod, d2 = np.asarray(k_rod, dtype=float), np.asarray(d2, dtype=float)
    _check_rod(k_rod, d2)
    check_grid((k_rod.size, d2.size))
    K, D = np.meshgrid(k_rod, d2, indexing="ij")
    maps = evaluate(params, freq, protocol, k_rod=K, d2=D, I2=I2)
    p = params if I2 is None else params.replace("tmd", I2=I2)
    return Study("passive", freq, protocol, {"k_rod": k_rod, "d2": d2}, maps, criterion,
                 rms_without_tmd(p, freq, protocol))


def active_study(params: RigParams, freq: float, protocol=DEFAULT_PROTOCOL, Kp2=None, D2=None,
                 *, k_rod=None, d2=None, I2=None, criterion: str = "mean",
                 rms_power: bool = True, grid: int = 61) -> Study:
    """Controller criteria and rms theta1 over the grid Kp2 x D2 on a fixed rod.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    protocol : Protocol or str, optional
        As in :func:`passive_study`; default :data:`DEFAULT_PROTOCOL`.
    Kp2, D2 : array_like, optional
        The TMD controller's gains [V/rad], [V s/rad]; default
        :func:`default_active_axes` with `grid` points each.
    k_rod, d2 : float, optional
        The rod [N m/rad], [N m s/rad]; default tmd.toml's.
    I2 : float, optional
        The TMD's inertia [kg m^2] in place of tmd.toml's.
    criterion : str, optional
        The criterion's name (:data:`CRITERIA`) that :meth:`Study.optimum` maximizes;
        default ``"mean"`` (3.14b, 4.1), as ``tmd study active``.
    rms_power : bool, optional
        False leaves ``J_ctrl_rms`` NaN, for a study that does not read it: from rest,
        its sampled product makes the grid about 2.4 times slower.
    grid : int, optional
        Points per default axis.

    Returns
    -------
    Study
        Its maps also hold ``k_eff`` and ``d_eff``, the effective stiffness
        k_rod + Kp2 ampl Ke and the added damping D2 ampl Ke of each point.
    """
    protocol = as_protocol(protocol, params)
    criterion_key(criterion)
    if Kp2 is None or D2 is None:
        kp_default, d_default = default_active_axes(params, freq, grid, I2)
        Kp2 = kp_default if Kp2 is None else Kp2
        D2 = d_default if D2 is None else D2
    Kp2, D2 = np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float)
    t, g = params.tmd, params.gain
    k_rod = t.k_rod if k_rod is None else k_rod
    d2 = t.d2 if d2 is None else d2
    check_grid((Kp2.size, D2.size))
    KP, DD = np.meshgrid(Kp2, D2, indexing="ij")
    maps = evaluate(params, freq, protocol, k_rod=k_rod, d2=d2, k_act=KP * g, d_act=DD * g, I2=I2,
                    rms_power=rms_power)
    maps["k_eff"] = models.effective_stiffness(k_rod, KP, g)
    maps["d_eff"] = models.active_damping(DD, g)
    p = params if I2 is None else params.replace("tmd", I2=I2)
    return Study("active", freq, protocol, {"Kp2": Kp2, "D2": D2}, maps, criterion,
                 rms_without_tmd(p, freq, protocol))


def white_noise_response(params: RigParams, *, k_rod, d2, k_act=0.0, d_act=0.0, I2=None,
                         intensity: float = 1.0) -> dict:
    """Stationary response to white-noise torque on the payload (book, Findings: white
    noise and the classic tunings).

    Solves the Lyapunov equation ``A P + P A^T + B W B^T = 0`` for every
    parameter set at once. The mean input power is ``W / (2 I1)`` whatever the
    rest of the system (the same finding).

    Parameters
    ----------
    params : RigParams
        I1, k1, d1 (and I2 unless given) from ``params.tmd``.
    k_rod, d2 : array_like
        Rod stiffness [N m/rad] and damping [N m s/rad].
    k_act, d_act : array_like, optional
        Stiffness and damping made by the TMD motor, ``Kp2 ampl Ke`` and
        ``D2 ampl Ke`` [N m/rad, N m s/rad].
    I2 : float or array_like, optional
        The TMD's inertia [kg m^2] in place of ``params.tmd``'s.
    intensity : float, optional
        Intensity W of the white-noise torque on the payload,
        ``E[T(t) T(t + s)] = W delta(s)`` [N^2 m^2 s].

    Returns
    -------
    dict of ndarray
        ``J`` (share of the input power dissipated in d2), ``J_ctrl_mean`` and
        ``J_extracted`` (the motor's booked and extracted power over the input
        power), ``J_total``, ``var_theta1`` [rad^2], ``var_omega1``
        [rad^2/s^2], ``rms_theta1`` [rad], ``p_in`` [W], each NaN where the set
        is unstable (no stationary response), and ``stable``.
    """
    t = params.tmd
    I2 = t.I2 if I2 is None else I2
    shape = np.broadcast_shapes(np.shape(k_rod), np.shape(d2), np.shape(k_act), np.shape(d_act))
    check_grid(shape)
    A, B = tmd_matrices(t.I1, I2, t.k1, t.d1, k_rod, d2, k_act, d_act)
    n = 4
    eye = np.eye(n)
    # vec(A P + P A^T) = (I kron A + A kron I) vec(P), row-major vec
    L = np.einsum("...ij,kl->...ikjl", A, eye).reshape(shape + (n * n, n * n)) \
        + np.einsum("ij,...kl->...ikjl", eye, A).reshape(shape + (n * n, n * n))
    rhs = -(intensity * B @ np.swapaxes(B, -1, -2)).reshape(shape + (n * n,))
    P = np.linalg.solve(L, rhs[..., None])[..., 0].reshape(shape + (n, n))
    d2b = np.broadcast_to(d2, shape)
    ka, da = np.broadcast_to(k_act, shape), np.broadcast_to(d_act, shape)
    var_e = P[..., 2, 2] + P[..., 3, 3] - 2 * P[..., 2, 3]
    p_in = intensity / (2 * t.I1)
    # the motor's torque tau = k_act (th1 - th2) + d_act (w1 - w2): its booked power
    # E[tau (w1 - w2)] and the power it takes out, E[-tau w2]
    booked = ka * (P[..., 0, 2] - P[..., 0, 3] - P[..., 1, 2] + P[..., 1, 3]) + da * var_e
    extracted = -(ka * (P[..., 0, 3] - P[..., 1, 3]) + da * (P[..., 2, 3] - P[..., 3, 3]))
    stable = is_stable(A)
    out = {"J": d2b * var_e / p_in, "J_ctrl_mean": booked / p_in,
           "J_extracted": extracted / p_in, "J_total": (d2b * var_e + booked) / p_in,
           "var_theta1": P[..., 0, 0], "var_omega1": P[..., 2, 2],
           "rms_theta1": np.sqrt(np.abs(P[..., 0, 0])), "p_in": np.full(shape, p_in)}
    out = {k: np.where(stable, v, np.nan) for k, v in out.items()}  # no stationary state
    out["stable"] = stable
    return out
