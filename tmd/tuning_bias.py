"""The criterion a rig measures against the one its true states give (the bias).

:class:`tmd.tuning_rig.RigExperiment` measures every criterion through the rig's
sensors and actuators: the disturbance torque as ``ampl Ke U1`` from the commanded
voltage, the velocities from the encoders. On the virtual rig the true states are at
hand: :class:`RecordingRig` is a :class:`tmd.virtual.VirtualRig` that keeps, sample by
sample, its mechanical state and the currents it applied, and :func:`true_criteria`
computes the same criteria from them over a measuring window -- the torques the
motors really put on the inertias (through the payload motor's lead), the true
angles and velocities. Where the two differ is the measuring chain's bias; the
``*-corrected`` criteria of :mod:`tmd.tuning_rig` remove the part the identified
dynamics explain (:func:`tmd.tuning_rig.rig_dynamics`).

On the virtual rig's runs:

- :class:`RecordingRig` -- a virtual rig that records its true states and the currents
  it applied;
- :func:`true_criteria` -- the criteria of one measuring window from those true states;
- :func:`bias_sweep` -- gain sets measured in one run, each window's criteria as the rig
  measures them and from its true states;
- :data:`TRUE_KEYS` -- the criteria :func:`true_criteria` gives;
- :data:`MEASURED_KEYS` -- the measured criteria :func:`bias_sweep` keeps beside them.

Without a run:

- :func:`true_steady_state` -- the true criteria of the virtual rig's linear part in its
  steady state, for many gain sets at once;
- :func:`true_optimum` -- the virtual rig's true optimum over Kp2 and D2, among the safe
  sets;
- :func:`peak` -- where a criterion over a grid peaks, by a parabola through its largest
  sample.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from .simulate import discretize
from .tuning_rig import _phasor, disturbance_phase
from .virtual import VirtualRig

__all__ = ["RecordingRig", "true_criteria", "true_steady_state", "true_optimum", "bias_sweep",
           "peak", "TRUE_KEYS", "MEASURED_KEYS"]

#: The criteria :func:`true_criteria` gives, keyed as :data:`tmd.tuning_rig.RIG_CRITERIA`'s.
TRUE_KEYS = ("J_ctrl_mean", "J_extracted", "J_isolation")


class RecordingRig(VirtualRig):
    """A virtual rig that records its true state before each sample and the motor
    currents applied over it, on the per-sample path and in compiled stretches alike.

    After a run: ``x`` (n + 1, states) with ``x[k]`` the state at sample k, ``current``
    (n, 2) the currents held from k to k + 1.
    """

    def start(self, n_max: int) -> np.ndarray:
        y = super().start(n_max)
        self.x = np.zeros((n_max + 1, self.A.shape[0]))
        self.current = np.zeros((n_max, 2))
        return y

    def exchange(self, u):
        k = self._k
        out = super().exchange(u)
        self.current[k] = self._i
        self.x[k + 1] = self._x
        return out

    def run_span(self, controller, excitation, k1, Y, U, I, commands):
        k0 = self._k
        y = super().run_span(controller, excitation, k1, Y, U, I, commands, states=self.x)
        self.current[k0:k1] = I[k0:k1]
        return y


def true_criteria(rig: RecordingRig, start: int, n: int, freq: float,
                  disturbance: np.ndarray) -> dict:
    """The criteria of one measuring window from the rig's true states.

    Parameters
    ----------
    rig : RecordingRig
        After a run.
    start, n : int
        The window's first sample and length (:attr:`RigExperiment.windows`).
    freq : float
        The disturbance [Hz].
    disturbance : ndarray
        The disturbance on DAC 1 [V] at every sample of the run (as commanded).

    Returns
    -------
    dict
        ``J_ctrl_mean`` (the TMD motor's true torque times the true relative velocity),
        ``J_extracted`` (minus its torque times the TMD's velocity), each over the true
        input power of the disturbance torque (the disturbance's current through the
        payload motor's lead, as the rig applies it), ``J_isolation`` (as the rig's,
        from the true theta1), ``rms_theta1`` (true, over the window) and ``p_in``.
        The powers are the exact time averages of torque times velocity within each
        sample (the state between samples from the recorded state and the held
        current, at Gauss-Legendre nodes), each factor's harmonic by a lock-in;
        ``J_isolation`` from the torque's mean over each sample and theta1's mean of
        its ends.
    """
    p = rig.params
    fs = rig.sample_rate
    A, B, Ad, Bd = rig.A, rig.B, rig.Ad, rig.Bd
    mech = p.pato if rig.config == "pato" else p.tmd
    I1, I2 = mech.I1, mech.I2
    x, cur = rig.x, rig.current
    # the disturbance's share of motor 1's current, applied delay samples after its command
    d = rig.delay_samples
    i_dist = np.zeros(cur.shape[0])
    i_dist[d:] = p.actuators.ampl * np.asarray(disturbance[: cur.shape[0] - d], dtype=float)
    # its torque through the lead's state (state 4 is driven by motor 1's current alone)
    a = np.zeros(start + n + 1)
    a[1:] = lfilter([Bd[4, 0]], [1.0, -Ad[4, 4]], i_dist[:start + n])
    sl = slice(start, start + n)
    mid = 0.5 * (x[start:start + n] + x[start + 1:start + n + 1])
    lam = A[4, 4]  # the lead's pole (-wp; 0 without the lead): its state's exact mean over
    if lam != 0.0:  # a sample, a_ss + (a0 - a_ss)(1 - exp(lam h)) / (-lam h), a_ss its rest
        a_ss = -B[4, 0] / lam * i_dist[sl]
        a_mean = a_ss + (a[sl] - a_ss) * math.expm1(lam / fs) / (lam / fs)
    else:
        a_mean = a[sl]
    T = I1 * (B[2, 0] * i_dist[sl] + A[2, 4] * a_mean)
    phase = disturbance_phase(start + n, fs, freq)[start:] + math.pi * freq / fs  # mid-sample
    Tp = _phasor(T, phase)
    Th1 = _phasor(mid[:, 0], phase)

    def mean(P, Q):
        return 0.5 * float(np.real(P * np.conj(Q)))

    w = 2 * math.pi * freq
    # the powers: the exact time averages of torque times velocity within each sample
    # (Gauss-Legendre nodes; the state there from x_k and the held current), not the
    # product of the sample means, which the lead's torque and the velocities' curvature
    # within a sample set apart by about 1 % of the booked power
    ctrl = ext = p_in = 0.0
    at_k = phase - math.pi * freq / fs
    for tau, wt, (E, G) in zip(*_nodes(A, B, fs)):
        xj = x[sl] @ E.T + cur[sl] @ G.T
        aj = np.exp(lam * tau) * a[sl] + (math.expm1(lam * tau) / lam if lam else tau) \
            * B[4, 0] * i_dist[sl]
        ph = at_k + w * tau
        Tj = _phasor(I1 * (B[2, 0] * i_dist[sl] + A[2, 4] * aj), ph)
        tj = _phasor(I2 * (B[3, 1] * cur[sl, 1] + A[3, 5] * xj[:, 5]), ph)
        W1, W2 = _phasor(xj[:, 2], ph), _phasor(xj[:, 3], ph)
        ctrl += wt * mean(tj, W1 - W2)
        ext -= wt * mean(tj, W2)
        p_in += wt * mean(Tj, W1)
    th1 = x[start:start + n, 0]
    return {"J_ctrl_mean": ctrl / p_in, "J_extracted": ext / p_in,
            "J_isolation": abs(Tp) / (I1 * w * w * abs(Th1)),
            "rms_theta1": float(np.sqrt(np.mean(th1 * th1))), "p_in": p_in}


def _nodes(A, B, fs):
    """Gauss-Legendre nodes within a sample: their times tau [s], weights (summing to
    1) and propagators (:func:`tmd.simulate.discretize` over tau: the state tau into a
    sample from its start, and the held input's share)."""
    nodes, weights = np.polynomial.legendre.leggauss(_NODES)
    taus = (nodes + 1) / (2 * fs)
    return taus, weights / 2, [discretize(A, B, tau) for tau in taus]


def true_steady_state(params, freq: float, points, *, disturbance_V: float,
                      nonideal=None, rig: VirtualRig | None = None) -> dict:
    """The true criteria of the virtual rig's linear part in its steady state: what
    :func:`true_criteria` measures over a settled window, without the noise, the
    quantization and the current limit, for many sets at no simulation's cost.

    The rig's exact discretization (every state of :class:`tmd.virtual.VirtualRig`: the
    payload motor's lead, the encoders' resonance, the force sensor), the E-box's PD
    controllers (:func:`tmd.ebox.pd_controller`, the payload's from payload.toml), the
    computation delay and the held currents, solved for the complex amplitudes at the
    disturbance; then the powers as :func:`true_criteria` takes them: the exact time
    averages of torque times velocity within each sample.

    Parameters
    ----------
    params : RigParams
        The rig (as the virtual rig's).
    freq : float
        Disturbance frequency [Hz].
    points : sequence of Point
        The TMD controller's gains.
    disturbance_V : float
        The disturbance's amplitude on DAC 1 [V] (the criteria do not depend on it; the
        rms does, linearly).
    nonideal : Nonidealities, optional
        The virtual rig's (default all on).
    rig : VirtualRig, optional
        The rig itself, built once for many calls (then `nonideal` is its own).

    Returns
    -------
    dict of ndarray
        ``J_ctrl_mean``, ``J_extracted``, ``J_isolation``, ``rms_theta1`` [rad] and
        ``p_in`` [W] per point, as :func:`true_criteria`; ``J_ctrl_mean_per_sample``,
        ``J_extracted_per_sample``, the same powers as the products of each sample's mean
        torque and mean velocity (the ends' mean), which read about 1 % (booked) and
        0.2 % (extracted) lower at 30 Hz. NaN where the sampled closed loop is unstable
        (``stable`` False).
    """
    from .ebox import pd_controller

    if rig is None:
        rig = VirtualRig(params, "tmd", nonideal=nonideal)
    fs, d = rig.sample_rate, rig.delay_samples
    A, B, Ad, Bd, C, D = rig.A, rig.B, rig.Ad, rig.Bd, rig.C, rig.D
    # the states a switched-off non-ideality leaves idle (no dynamics, no input): constant
    # zeros, whose eigenvalue 1 is no instability; left out of the stability check
    idle = np.flatnonzero((A == 0).all(axis=1) & (A == 0).all(axis=0) & (B == 0).all(axis=1))
    ampl, I1, I2 = params.actuators.ampl, params.tmd.I1, params.tmd.I2
    n = Ad.shape[0]
    w = 2 * math.pi * freq
    z = np.exp(1j * w / fs)
    exc = -1j * float(disturbance_V)  # V sin(w t) = Re(-j V exp(j w t))
    lam = A[4, 4]
    i_dist = ampl * exc * z ** (-d)  # the disturbance's share of motor 1's current
    a_dist = Bd[4, 0] * i_dist / (z - Ad[4, 4])  # the lead's state from it alone
    if lam != 0.0:
        a_ss = -B[4, 0] / lam * i_dist
        a_mean = a_ss + (a_dist - a_ss) * math.expm1(lam / fs) / (lam / fs)
    else:
        a_mean = a_dist
    T = I1 * (B[2, 0] * i_dist + A[2, 4] * a_mean)
    # within a sample (Gauss-Legendre nodes): the state from x_k and the held current, and
    # the lead's disturbance share, for the powers' exact time averages
    taus, weights, EG = _nodes(A, B, fs)
    T_in = [I1 * (B[2, 0] * i_dist + A[2, 4] * (
        math.exp(lam * tau) * a_dist + (math.expm1(lam * tau) / lam if lam else tau)
        * B[4, 0] * i_dist)) for tau in taus]
    pay = params.payload
    keys = ("J_ctrl_mean", "J_extracted", "J_isolation", "rms_theta1", "p_in",
            "J_ctrl_mean_per_sample", "J_extracted_per_sample")
    out = {k: np.full(len(points), np.nan) for k in keys}
    out["stable"] = np.zeros(len(points), bool)

    def mean(P, Q):
        return 0.5 * float(np.real(P * np.conj(Q)))

    for i, pt in enumerate(points):
        Ac, Bc, Cc, Dc = pd_controller(K1=pay.K1, D1=pay.D1, Kp2=pt.Kp2, D2=pt.D2).matrices(fs)
        m = Ac.shape[0]
        # the closed loop over one sample: [x, controller state, the currents' pipeline]
        # checked for stability on its own matrix; the steady state by one complex solve
        Acl = _sampled_loop(Ad, Bd, C, D, Ac, Bc, Cc, Dc, ampl, d)
        keep = np.setdiff1d(np.arange(Acl.shape[0]), idle)
        if not np.all(np.abs(np.linalg.eigvals(Acl[np.ix_(keep, keep)])) < 1.0):
            continue
        K = Cc @ np.linalg.solve(z * np.eye(m) - Ac, Bc) + Dc if m else Dc
        # (z - Ad) X = Bd I, I = ampl z^-d U; U = K (C X + D I / z) + [exc, 0]
        M = np.zeros((n + 2, n + 2), dtype=complex)
        M[:n, :n] = z * np.eye(n) - Ad
        M[:n, n:] = -Bd * ampl * z ** (-d)
        M[n:, :n] = -K @ C
        M[n:, n:] = np.eye(2) - K @ D * ampl * z ** (-d - 1)
        rhs = np.zeros(n + 2, dtype=complex)
        rhs[n] = exc
        sol = np.linalg.solve(M, rhs)
        X, cur = sol[:n], ampl * z ** (-d) * sol[n:]
        mid = X * (1 + z) / 2
        tau2 = I2 * (B[3, 1] * cur[1] + A[3, 5] * mid[5])
        W1, W2 = mid[2], mid[3]
        p_in = mean(T, W1)
        out["J_ctrl_mean_per_sample"][i] = mean(tau2, W1 - W2) / p_in
        out["J_extracted_per_sample"][i] = -mean(tau2, W2) / p_in
        out["J_isolation"][i] = abs(T) / (I1 * w * w * abs(mid[0]))
        out["rms_theta1"][i] = abs(X[0]) / math.sqrt(2)
        # the exact time averages of the instantaneous powers over the sample
        ctrl = ext = inp = 0.0
        for wt, (E, G), Tj in zip(weights, EG, T_in):
            xj = E @ X + G @ cur
            tj = I2 * (B[3, 1] * cur[1] + A[3, 5] * xj[5])
            ctrl += wt * mean(tj, xj[2] - xj[3])
            ext -= wt * mean(tj, xj[3])
            inp += wt * mean(Tj, xj[2])
        out["J_ctrl_mean"][i] = ctrl / inp
        out["J_extracted"][i] = ext / inp
        out["p_in"][i] = inp
        out["stable"][i] = True
    return out


#: Gauss-Legendre nodes a sample for the exact time averages of :func:`true_steady_state`
#: (the lead's pole, 4 x 250 Hz, decays by e^-3 over a sample at 2048 Hz: 8 nodes resolve it).
_NODES = 8


def true_optimum(params, freq: float, *, disturbance_V: float, key: str = "J_ctrl_mean",
                 safety=None, nonideal=None, stiffness=(0.6, 1.5), d2=(1e-3, 0.1),
                 n: int = 31) -> dict:
    """The virtual rig's true optimum over Kp2 and D2 (:func:`true_steady_state`): the
    best of an n x n grid over the effective stiffness's share of the tuned one
    (`stiffness`, linear) and D2 (`d2` [V s/rad], log), the sets `safety` refuses left
    out, refined by a Nelder-Mead search from it (held to the grid's box and the safe
    sets).

    Parameters
    ----------
    params : RigParams
        The rig (as the virtual rig's).
    freq : float
        Disturbance frequency [Hz].
    disturbance_V : float
        The disturbance's amplitude on DAC 1 [V].
    key : str, optional
        The criterion maximized: a key of :func:`true_steady_state`'s result, as a rule
        one of :data:`TRUE_KEYS`.
    safety : Safety, optional
        The safe sets of gains (:class:`tmd.tuning.Safety`); default: every stable set.
    nonideal : Nonidealities, optional
        The virtual rig's (default all on).
    stiffness : (float, float), optional
        The grid's range of the effective stiffness's share of the tuned one
        ``I2 (2 pi freq)^2`` [-], linear.
    d2 : (float, float), optional
        The grid's range of D2 [V s/rad], logarithmic.
    n : int, optional
        Points per axis of the grid.

    Returns
    -------
    dict
        ``Kp2``, ``D2``, ``stiffness`` (k_eff over I2 omega^2), `key` and the other
        criteria at the optimum, ``on_edge`` (the grid's best on the grid's border: the
        box is too small).

    Raises
    ------
    ValueError
        If no set of the grid is stable and safe.
    """
    from scipy.optimize import minimize

    from . import models
    from .tuning import Point

    t, g = params.tmd, params.gain
    k_tuned = t.I2 * (2 * math.pi * freq) ** 2
    kp0 = float(models.kp_for_stiffness(k_tuned, t.k_rod, g))

    def point(share, log_d2):
        return Point(kp0 + (share - 1.0) * k_tuned / g, 10.0 ** log_d2)

    rig = VirtualRig(params, "tmd", nonideal=nonideal)
    sh = np.linspace(*stiffness, n)
    ld = np.linspace(math.log10(d2[0]), math.log10(d2[1]), n)
    pts = [point(a, b) for a in sh for b in ld]
    J = true_steady_state(params, freq, pts, disturbance_V=disturbance_V,
                          rig=rig)[key]
    if safety is not None:
        J = np.where(safety.safe(np.array([p.Kp2 for p in pts]), np.array([p.D2 for p in pts])),
                     J, np.nan)
    if not np.isfinite(J).any():
        raise ValueError("no set of the grid is stable and safe")
    i, j = np.unravel_index(int(np.nanargmax(J)), (n, n))
    box = ((sh[0], sh[-1]), (ld[0], ld[-1]))

    def cost(v):
        if not all(lo <= x <= hi for x, (lo, hi) in zip(v, box)):
            return math.inf
        p = point(*v)
        if safety is not None and safety.check(p):
            return math.inf
        val = true_steady_state(params, freq, [p], disturbance_V=disturbance_V,
                                rig=rig)[key][0]
        return -val if math.isfinite(val) else math.inf

    step = (sh[1] - sh[0], ld[1] - ld[0])
    x0 = np.array([sh[i], ld[j]])
    res = minimize(cost, x0, method="Nelder-Mead",
                   options=dict(initial_simplex=[x0, x0 + (step[0], 0), x0 + (0, step[1])],
                                xatol=1e-4, fatol=1e-7))
    best = point(*res.x)
    at = true_steady_state(params, freq, [best], disturbance_V=disturbance_V, rig=rig)
    return {"Kp2": float(best.Kp2), "D2": float(best.D2), "stiffness": float(res.x[0]),
            **{k: float(v[0]) for k, v in at.items() if k != "stable"},
            "on_edge": bool(i in (0, n - 1) or j in (0, n - 1))}


def _sampled_loop(Ad, Bd, C, D, Ac, Bc, Cc, Dc, ampl, d):
    """The virtual rig's closed loop over one sample, as :meth:`VirtualRig.exchange` runs it
    with a linear controller: the state [x, the controller's, the current held over the
    last sample, and with a delay the output waiting to act]."""
    n, m = Ad.shape[0], Ac.shape[0]
    # y_k = C x_k + D i_prev; u_k = Cc xc_k + Dc y_k; i_k = ampl (u_{k-d})
    size = n + m + 2 + 2 * d
    M = np.zeros((size, size))
    ix, ic, ii, ip = slice(0, n), slice(n, n + m), slice(n + m, n + m + 2), slice(n + m + 2, size)
    # u_k as a row map of the state
    U = np.zeros((2, size))
    U[:, ix] = Dc @ C
    U[:, ic] = Cc
    U[:, ii] = Dc @ D
    cur = ampl * (U if d == 0 else np.eye(size)[ip])  # the current over sample k
    M[ix] = Ad @ np.eye(size)[ix] + Bd @ cur
    Y = np.zeros((4, size))
    Y[:, ix], Y[:, ii] = C, D
    M[ic] = Ac @ np.eye(size)[ic] + Bc @ Y
    M[ii] = cur
    if d:
        M[ip] = U
    return M


#: The measured keys :func:`bias_sweep` keeps beside the true ones.
MEASURED_KEYS = ("J_ctrl_mean", "J_ctrl_mean_corrected", "J_extracted", "J_extracted_corrected",
                 "J_isolation")


def bias_sweep(params, rig: RecordingRig, freq: float, points, *, disturbance_V: float,
               max_seconds: float = 120.0) -> dict:
    """Measure `points` one after the other on `rig` (one run, the controller off first)
    and compute each window's criteria twice: as :class:`RigExperiment` measures them and
    from the rig's true states (:func:`true_criteria`).

    Parameters
    ----------
    params : RigParams
        The rig (as `rig`'s).
    rig : RecordingRig
        The virtual rig the sweep runs on (in one run).
    freq : float
        Disturbance frequency [Hz].
    points : sequence of Point
        The TMD controller's gains, Kp2 [V/rad] and D2 [V s/rad], in the order measured.
    disturbance_V : float
        The disturbance's amplitude on DAC 1 [V].
    max_seconds : float, optional
        The run's length at most [s] (:class:`tmd.tuning_rig.RigExperiment`).

    Returns
    -------
    dict of ndarray
        ``Kp2``, ``D2``; ``measured.<key>`` for :data:`MEASURED_KEYS` and
        ``measured.rms_theta1`` (the encoder's); ``true.<key>`` for :data:`TRUE_KEYS`
        and ``true.rms_theta1``; ``off.measured_rms``, ``off.true_rms`` (floats), the
        controller off.

    Raises
    ------
    RuntimeError
        If the run ends before every point is measured (its planned length, a fault).
    """
    from .tuning import Point
    from .tuning_rig import RigExperiment

    out: dict = {"Kp2": [], "D2": []}
    for k in MEASURED_KEYS + ("rms_theta1",):
        out[f"measured.{k}"] = []
    for k in TRUE_KEYS + ("rms_theta1",):
        out[f"true.{k}"] = []
    with RigExperiment(params, rig, freq, "mean", disturbance_V=disturbance_V,
                       max_seconds=max_seconds) as ex:
        for n, pt in enumerate([Point(0.0, 0.0)] + list(points)):
            (m,) = ex.measure([pt])
            if m.aborted:
                raise RuntimeError(f"the run ended at {pt}: {m.aborted}")
            s, w = ex.windows[-1]  # the last window measured for this point
            tc = true_criteria(rig, s, w, freq, ex.loop.exc1)
            if n == 0:
                out["off.measured_rms"], out["off.true_rms"] = m.rms_theta1, tc["rms_theta1"]
                continue
            out["Kp2"].append(pt.Kp2)
            out["D2"].append(pt.D2)
            for k in MEASURED_KEYS:
                out[f"measured.{k}"].append(m.criteria[k])
            out["measured.rms_theta1"].append(m.rms_theta1)
            for k in TRUE_KEYS + ("rms_theta1",):
                out[f"true.{k}"].append(tc[k])
    return {k: (np.asarray(v, dtype=float) if isinstance(v, list) else v)
            for k, v in out.items()}


def peak(x, y) -> tuple[float, int]:
    """Where `y` over the grid `x` peaks: the vertex of the parabola through the largest
    sample and its two neighbours (the sample itself on the grid's edge), and that
    sample's index.

    Parameters
    ----------
    x : array_like
        The grid, increasing.
    y : array_like
        The values over it; NaN are passed over in finding the largest.

    Returns
    -------
    x_peak : float
        Where the parabola peaks, within the largest sample's neighbours (the sample's
        own x where the parabola opens upward or the sample lies on the edge).
    i : int
        The index of the largest sample.

    Examples
    --------
    >>> x_peak, i = peak([0.0, 1.0, 2.0, 3.0], [0.0, 3.0, 4.0, 3.0])
    >>> round(x_peak, 9), i
    (2.0, 2)
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    i = int(np.nanargmax(y))
    if 0 < i < len(x) - 1:
        c = np.polyfit(x[i - 1:i + 2], y[i - 1:i + 2], 2)
        if c[0] < 0:
            return float(np.clip(-c[1] / (2 * c[0]), x[i - 1], x[i + 1])), i
    return float(x[i]), i
