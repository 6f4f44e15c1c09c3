"""Batched simulation of the TMD configuration over many parameter sets at once.

The state is ``x = [theta1, theta2, omega1, omega2]``, the input the
disturbance torque T on I1 [N m]. Every parameter may be an array; arrays
broadcast against each other, so a grid over (k_rod, d2) is simulated in one
call. The discretization is exact for an input held over each sample
(zero-order hold), through the matrix exponential of the augmented matrix.

- :func:`tmd_matrices` -- continuous-time A and B, batched;
- :func:`discretize` -- exact zero-order-hold Ad and Bd, batched;
- :func:`simulate` -- the response to a sampled input, batched;
- :func:`is_stable` -- which of the batched systems ``x' = A x`` are stable;
- :func:`steady_state` -- the closed-form response to one harmonic;
- :class:`Protocol` and :func:`harmonic_moments` -- the window statistics of
  the response to ``T = amplitude sin(omega t)`` under a stated protocol
  (steady state, or from rest over a given run), batched and streaming;
- :class:`Moments` -- those statistics: the mean of ``z z^T`` over the window, the
  states at its ends, and the mean and rms of a product of two outputs.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from ._jit import njit
from .errors import InputError

__all__ = ["tmd_matrices", "is_stable", "discretize", "simulate", "steady_state", "Protocol",
           "Moments", "harmonic_moments"]

#: Relative tolerance on the real part of an eigenvalue counted as zero (rigid-body modes).
STABILITY_TOL = 1e-9


def tmd_matrices(I1, I2, k1, d1, k_rod, d2, k_act=0.0, d_act=0.0):
    """Continuous-time matrices of the (active) TMD configuration.

    Equations of motion (2.35, 2.39), with the TMD motor's torque
    ``k_act (theta1 - theta2) + d_act (omega1 - omega2)`` acting on I2 alone
    (its stator is grounded, Fig. 3.13; for a PD controller
    ``k_act = Kp2 ampl Ke`` and ``d_act = D2 ampl Ke``).

    Parameters
    ----------
    I1, I2 : float or array_like
        Inertias [kg m^2].
    k1, d1 : float or array_like
        Payload stiffness [N m/rad] and damping [N m s/rad] to ground.
    k_rod, d2 : float or array_like
        Stiffness and damping of the rod between the inertias.
    k_act, d_act : float or array_like, optional
        Stiffness [N m/rad] and damping [N m s/rad] made by the TMD motor.

    Returns
    -------
    A : ndarray, shape (..., 4, 4)
    B : ndarray, shape (..., 4, 1)
        Input: the torque T on I1 [N m].
    """
    I1, I2, k1, d1, k_rod, d2, k_act, d_act = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (I1, I2, k1, d1, k_rod, d2, k_act, d_act)))
    shape = I1.shape
    A = np.zeros(shape + (4, 4))
    A[..., 0, 2] = 1.0
    A[..., 1, 3] = 1.0
    A[..., 2, 0] = -(k1 + k_rod) / I1
    A[..., 2, 1] = k_rod / I1
    A[..., 2, 2] = -(d1 + d2) / I1
    A[..., 2, 3] = d2 / I1
    A[..., 3, 0] = (k_rod + k_act) / I2
    A[..., 3, 1] = -(k_rod + k_act) / I2
    A[..., 3, 2] = (d2 + d_act) / I2
    A[..., 3, 3] = -(d2 + d_act) / I2
    B = np.zeros(shape + (4, 1))
    B[..., 2, 0] = 1.0 / I1
    return A, B


def is_stable(A, eigenvalues=None) -> np.ndarray:
    """Which of the (batched) systems ``x' = A x`` are stable.

    Stable means no eigenvalue with a positive real part beyond
    ``STABILITY_TOL`` times the largest eigenvalue's magnitude; a rigid-body
    mode (an eigenvalue at 0, a free payload) counts as stable.

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
    eigenvalues : ndarray, shape (..., n), optional
        A's eigenvalues, where they were already computed (A is then not read).

    Returns
    -------
    ndarray of bool, shape (...)
    """
    s = np.linalg.eigvals(np.asarray(A, dtype=float)) if eigenvalues is None else eigenvalues
    scale = np.max(np.abs(s), axis=-1)
    return np.max(s.real, axis=-1) <= STABILITY_TOL * np.maximum(scale, 1e-300)


def discretize(A, B, dt: float):
    """Exact zero-order-hold discretization, batched over leading axes.

    Returns ``Ad = expm(A dt)`` and ``Bd = int_0^dt expm(A s) ds B`` from the
    exponential of the augmented matrix ``[[A, B], [0, 0]] dt``.

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
        Continuous-time state matrices (:func:`tmd_matrices`).
    B : ndarray, shape (..., n, m)
        Continuous-time input matrices.
    dt : float
        Sample time [s].

    Returns
    -------
    Ad : ndarray, shape (..., n, n)
    Bd : ndarray, shape (..., n, m)

    Raises
    ------
    ValueError
        If `dt` is not positive.
    """
    if not dt > 0:
        raise InputError(f"the sample time must be positive, got {dt!r}")
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = A.shape[-1], B.shape[-1]
    M = np.zeros(A.shape[:-2] + (n + m, n + m))
    M[..., :n, :n] = A * dt
    M[..., :n, n:] = B * dt
    E = _expm(M)
    return E[..., :n, :n], E[..., :n, n:]


def simulate(Ad, Bd, u, x0=None):
    """Response of ``x[k+1] = Ad x[k] + Bd u[k]`` to the sampled input `u`.

    Parameters
    ----------
    Ad : ndarray, shape (..., n, n)
    Bd : ndarray, shape (..., n, 1)
    u : array_like, shape (N,)
        Input samples, shared by every parameter set [N m].
    x0 : array_like, shape (..., n), optional
        Initial states (default: at rest).

    Returns
    -------
    x : ndarray, shape (..., N, n)
        The state at each sample instant, ``x[..., 0, :] = x0``.
    """
    Ad, Bd = np.asarray(Ad), np.asarray(Bd)
    u = np.asarray(u, dtype=float)
    if u.ndim != 1:
        raise InputError(f"u must be one-dimensional, got shape {u.shape}")
    batch, n = Ad.shape[:-2], Ad.shape[-1]
    x = np.zeros(batch + (n,)) if x0 is None else np.broadcast_to(x0, batch + (n,)).astype(float)
    out = np.empty(batch + (u.size, n))
    AdT = np.swapaxes(Ad, -1, -2)
    b = Bd[..., 0]
    for k in range(u.size):
        out[..., k, :] = x
        x = np.matmul(x[..., None, :], AdT)[..., 0, :] + b * u[k]
    return out


def steady_state(A, B, omega: float, amplitude: float = 1.0):
    """Complex state amplitudes under ``T = amplitude * sin(omega t)``.

    The steady state is ``x(t) = Im(X exp(j omega t))`` with
    ``X = (j omega I - A)^-1 B amplitude``.

    Parameters
    ----------
    A : ndarray, shape (..., n, n)
        State matrices (:func:`tmd_matrices`).
    B : ndarray, shape (..., n, 1)
        Input matrices.
    omega : float
        Disturbance frequency [rad/s], positive.
    amplitude : float, optional
        Disturbance amplitude [N m].

    Returns
    -------
    X : ndarray, shape (..., n), complex
    """
    if not omega > 0:
        raise InputError(f"omega must be positive, got {omega!r}")
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n = A.shape[-1]
    M = 1j * omega * np.eye(n) - A
    return np.linalg.solve(M, B * amplitude)[..., 0]


def _expm(M):
    """scipy.linalg.expm, imported at first use (0.1-0.2 s that ``import tmd.study`` need
    not pay)."""
    import scipy.linalg

    return scipy.linalg.expm(M)


# --------------------------------------------------------------------- protocols

_PROTOCOL_RE = re.compile(r"^rest-(?P<T>[0-9.]+)s(?:-last-(?P<W>[0-9.]+)s)?$")


@dataclasses.dataclass(frozen=True)
class Protocol:
    """How a harmonic response is turned into numbers: stored with every result.

    Attributes
    ----------
    name : str
        ``"steady"``, or ``"rest-<T>s"`` / ``"rest-<T>s-last-<W>s"``.
    start : {"steady", "rest"}
        Already settled on the steady-state orbit (closed form), or starting
        from rest at t = 0 with the transient kept in the means.
    duration : float or None
        Length of the run [s] (None for the steady state).
    window : float or None
        Means are taken over the last `window` seconds of the run (None: the
        whole run; for the steady state, one period).
    amplitude : float
        Disturbance amplitude [N m]: T = amplitude sin(omega t).
    sample_rate : float or None
        Rate of the zero-order-held input [Hz]; None for the steady state.
    """

    name: str
    start: str
    duration: float | None = None
    window: float | None = None
    amplitude: float = 1.0
    sample_rate: float | None = None

    @classmethod
    def parse(cls, name: str, *, amplitude: float = 1.0, sample_rate: float = 2048.0) -> "Protocol":
        """A protocol from its name: ``steady``, ``rest-5s`` or ``rest-5s-last-1s``."""
        if not (amplitude > 0 and np.isfinite(amplitude)):
            raise InputError(f"the disturbance amplitude must be positive, got {amplitude!r}")
        if name == "steady":
            return cls("steady", "steady", amplitude=amplitude)
        m = _PROTOCOL_RE.match(name)
        if not m:
            raise InputError(f"unknown protocol {name!r}; use 'steady', 'rest-<T>s' or "
                             f"'rest-<T>s-last-<W>s' (e.g. rest-5s, rest-10s-last-2s)")
        T = float(m["T"])
        W = float(m["W"]) if m["W"] else None
        if not T > 0 or (W is not None and not 0 < W <= T):
            raise InputError(f"protocol {name!r}: need a positive run and 0 < window <= run")
        if not sample_rate > 0:
            raise InputError(f"the sample rate must be positive, got {sample_rate!r}")
        return cls(name, "rest", T, W, amplitude, float(sample_rate))

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Moments:
    """Window statistics of ``z = [theta1, theta2, omega1, omega2, T]``.

    Attributes
    ----------
    second : ndarray, shape (..., 5, 5)
        (1/window) * integral of z z^T over the window, exact (for the held
        input). The mean of any quadratic form z^T Q z is ``trace(Q second)``.
    x_start, x_end : ndarray, shape (..., 4)
        The state at the start and the end of the window.
    product_mean, product_rms : ndarray, shape (...)
        Mean and rms over the window's samples of the product of the two
        linear outputs ``c1 z`` and ``c2 z`` asked for (NaN if none).
    window : float
        Length of the window [s].
    """

    second: np.ndarray
    x_start: np.ndarray
    x_end: np.ndarray
    product_mean: np.ndarray
    product_rms: np.ndarray
    window: float

    def mean(self, Q) -> np.ndarray:
        """Window mean of z^T Q z for Q of shape (..., 5, 5)."""
        return np.einsum("...ij,...ji->...", np.asarray(Q), self.second)


def harmonic_moments(A, B, omega: float, protocol: Protocol, product=None,
                     modes=None) -> Moments:
    """Window statistics of the response to ``T = amplitude sin(omega t)``.

    Parameters
    ----------
    A, B : ndarray, shapes (..., 4, 4) and (..., 4, 1)
        From :func:`tmd_matrices`; all leading axes are simulated at once.
    omega : float
        Disturbance frequency [rad/s].
    protocol : Protocol
    product : tuple of two arrays of shape (..., 5), optional
        ``(c1, c2)``: also return the mean and rms of (c1 z)(c2 z) over the
        window's samples (for example the controller power, whose rms is not
        a quadratic form).
    modes : tuple of two arrays, optional
        ``np.linalg.eig(A)``, where the caller already made it (a steady
        protocol does not use it).

    Returns
    -------
    Moments
        The window statistics, batched over the leading axes of `A`.

    Raises
    ------
    ValueError
        If `omega` is not positive, or (from rest) at or above the Nyquist frequency of
        the protocol's sample rate.

    Notes
    -----
    From rest, the input is held over each sample at its value in the middle
    of the interval (second-order close to the continuous sine) and the state
    is stepped exactly; the moments accumulate sample by sample (nothing of
    size run length x grid is stored) and the integral over each interval is
    made exact at the end through Van Loan's matrix exponential.
    """
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    if not omega > 0:
        raise InputError(f"omega must be positive, got {omega!r}")
    batch = A.shape[:-2]
    a = protocol.amplitude
    c1 = c2 = None
    if product is not None:
        c1, c2 = (np.broadcast_to(np.asarray(c, dtype=float), batch + (5,)) for c in product)

    if protocol.start == "steady":
        X = steady_state(A, B, omega, a)
        Z = np.concatenate([X, np.full(batch + (1,), a, dtype=complex)], axis=-1)
        second = 0.5 * np.real(Z[..., :, None] * np.conj(Z[..., None, :]))
        x0 = np.imag(X)
        if c1 is not None:
            p, q = np.sum(c1 * Z, -1), np.sum(c2 * Z, -1)
            pm = 0.5 * np.real(p * np.conj(q))
            prms = np.sqrt(pm**2 + np.abs(p * q) ** 2 / 8)
        else:
            pm = prms = np.full(batch, np.nan)
        return Moments(second, x0, x0, pm, prms, 2 * np.pi / omega)

    fs = protocol.sample_rate
    h = 1.0 / fs
    n = int(round(protocol.duration * fs))
    n_w = n if protocol.window is None else int(round(protocol.window * fs))
    k0 = n - n_w
    if omega * h >= np.pi:
        raise InputError(f"the disturbance ({omega / 2 / np.pi:g} Hz) is at or above the "
                         f"Nyquist frequency of the protocol's rate {fs:g} Hz")
    u_all = a * np.sin(omega * (np.arange(n) + 0.5) * h)
    P = int(np.prod(batch, dtype=np.int64))
    Af, Bf = A.reshape((P, 4, 4)), B.reshape((P, 4, 1))
    c1f = None if c1 is None else c1.reshape((P, 5))
    c2f = None if c2 is None else c2.reshape((P, 5))
    S = np.zeros((P, 5, 5))
    integral = np.zeros((P, 5, 5))
    x_start = np.zeros((P, 4))
    x_end = np.zeros((P, 4))
    psum = np.zeros(P)
    psq = np.zeros(P)
    # Closed form in modal coordinates where the eigenvectors are well conditioned and
    # no mode is in resonance with the input; step the state elsewhere.
    if modes is None:
        s_c, V = np.linalg.eig(Af)
    else:
        s_c, V = (np.asarray(m).reshape((P,) + np.shape(m)[len(batch):]) for m in modes)
    ok = _closed_form_ok(s_c, V, omega)
    idx = np.flatnonzero(ok)
    if idx.size:
        out = _moments_closed_form(Bf[idx], s_c[idx], V[idx], omega, h, a, n, k0,
                                   None if c1f is None else c1f[idx],
                                   None if c2f is None else c2f[idx])
        S[idx], x_start[idx], x_end[idx], psum[idx], psq[idx] = out
        integral[idx] = _interval_integral_modal(Af[idx], Bf[idx], s_c[idx], V[idx], S[idx], h)
    idx = np.flatnonzero(~ok)
    if idx.size:
        Ad, Bd = discretize(Af[idx], Bf[idx], h)
        out = _moments_direct(Ad, Bd, u_all, k0,
                              None if c1f is None else c1f[idx], None if c2f is None else c2f[idx])
        S[idx], x_start[idx], x_end[idx], psum[idx], psq[idx] = out
        integral[idx] = _interval_integral_expm(Af[idx], Bf[idx], S[idx], h)
    integral = integral.reshape(batch + (5, 5))
    x_start, x = x_start.reshape(batch + (4,)), x_end.reshape(batch + (4,))
    psum, psq = psum.reshape(batch), psq.reshape(batch)
    window = n_w * h
    if c1 is None:
        pm = prms = np.full(batch, np.nan)
    else:
        pm, prms = psum / n_w, np.sqrt(psq / n_w)
    return Moments(integral / window, x_start, x, pm, prms, window)


def _closed_form_ok(s, V, omega):
    """Where the modal closed form is safe: distinct, well-conditioned modes, none
    (nearly) undamped at the disturbance frequency, and no mode at 0 (a free payload
    makes A singular, and the held input's modal integral needs A^-1 B)."""
    with np.errstate(all="ignore"):
        cond = np.linalg.cond(V)
    scale = np.maximum(np.max(np.abs(s), axis=-1), omega)
    detune = np.min(np.minimum(np.abs(s - 1j * omega), np.abs(s + 1j * omega)), axis=-1)
    regular = np.min(np.abs(s), axis=-1) > 1e-6 * scale  # a double 0 splits to ~sqrt(eps)
    return np.isfinite(cond) & (cond < 1e6) & (detune > 1e-9 * scale) & regular


def _geometric(ell, k0, count):
    """sum_{k=k0}^{k0+count-1} exp(ell k), accurate for ell near 0."""
    with np.errstate(all="ignore"):
        ratio = np.expm1(ell * count) / np.expm1(ell)
    ratio = np.where(np.abs(ell) < 1e-300, count, ratio)
    return np.exp(ell * k0) * ratio


# The closed form's exponents, sums of E = (+j theta, -j theta, s_1 h .. s_4 h): the 21
# pairs E_m + E_n (m <= n), where (m, n) and (n, m) share one; and the 231 pairs of
# those, which are only 126 distinct sums of four, each one's pairs consecutive.
_IU, _JU = np.triu_indices(6)
_PAIR = np.zeros((6, 6), dtype=int)
_PAIR[_IU, _JU] = _PAIR[_JU, _IU] = np.arange(_IU.size)
_IA, _JA = np.triu_indices(_IU.size)
_QUAD_OF_PAIR = np.sort(np.stack([_IU[_IA], _JU[_IA], _IU[_JA], _JU[_JA]]), axis=0)
_QUAD_ORDER = np.lexsort(_QUAD_OF_PAIR[::-1])
_QUADS, _QUAD_START = np.unique(_QUAD_OF_PAIR[:, _QUAD_ORDER], axis=1, return_index=True)


def _moments_closed_form(B, s, V, omega, h, a, n, k0, c1, c2):
    """Exact window sums of the sampled response from rest, with no time loop.

    With Ad = V diag(exp(s h)) V^-1 and the held input
    u_k = a sin(omega (k + 1/2) h), every component of z_k = [x_k, u_k] is a
    sum of six exponentials in k: exp(+-j omega h k) (the steady state) and
    exp(s_i h k) (the transient that starts it from rest). Sums over the
    window of products of such terms are geometric series.
    """
    P = B.shape[0]
    theta = omega * h
    ap = a * np.exp(0.5j * theta)  # u_k = Im(ap exp(j theta k))
    lam = np.exp(s * h)
    # modal input of the held sample: V^-1 Bd = (exp(s h) - 1)/s V^-1 B
    with np.errstate(all="ignore"):
        hold = np.where(s == 0, h, np.expm1(s * h) / s)
    beta = hold * np.linalg.solve(V, B.astype(complex))[..., 0]  # (P, 4)
    Ap = ap / 2j * beta / (np.exp(1j * theta) - lam)  # coefficient of exp(+j theta k)
    Am = -np.conj(ap) / 2j * beta / (np.exp(-1j * theta) - lam)  # of exp(-j theta k)
    C = -(Ap + Am)  # transient from rest: q_0 = 0
    # z_a = sum_m Z[a, m] exp(E[m] k), m over (+j theta, -j theta, s_1 h .. s_4 h)
    E = np.concatenate([np.full((P, 1), 1j * theta), np.full((P, 1), -1j * theta), s * h], axis=1)
    Z = np.zeros((P, 5, 6), dtype=complex)
    Z[:, :4, 0] = np.einsum("pij,pj->pi", V, Ap)
    Z[:, :4, 1] = np.einsum("pij,pj->pi", V, Am)
    Z[:, :4, 2:] = V * C[:, None, :]
    Z[:, 4, 0] = ap / 2j
    Z[:, 4, 1] = -np.conj(ap) / 2j
    count = n - k0
    Ey = E[:, _IU] + E[:, _JU]  # (P, 21)
    Gy = _geometric(Ey, k0, count)
    S = np.real(np.einsum("pam,pbn,pmn->pab", Z, Z, Gy[:, _PAIR]))

    def at(k):
        return np.real(np.einsum("pam,pm->pa", Z[:, :4], np.exp(E * k)))

    psum = np.zeros(P)
    psq = np.zeros(P)
    if c1 is not None:
        y1 = np.einsum("pa,pam->pm", c1, Z)  # (P, 6)
        y2 = np.einsum("pa,pam->pm", c2, Z)
        # The product y1 y2: 21 exponentials E_m + E_n (m <= n) ...
        yy = y1[:, :, None] * y2[:, None, :]
        yy = np.where(_IU == _JU, yy[:, _IU, _JU], yy[:, _IU, _JU] + yy[:, _JU, _IU])
        psum = np.real(np.sum(yy * Gy, axis=1))
        # ... and its square: pairs of those, each unordered pair once, their
        # coefficients gathered on the 126 distinct sums of four exponents.
        weight = np.where(_IA == _JA, 1.0, 2.0)
        coef = (weight * yy[:, _IA] * yy[:, _JA])[:, _QUAD_ORDER]
        E4 = (E[:, _QUADS[0]] + E[:, _QUADS[1]]) + (E[:, _QUADS[2]] + E[:, _QUADS[3]])
        psq = np.real(np.sum(np.add.reduceat(coef, _QUAD_START, axis=1)
                             * _geometric(E4, k0, count), axis=1))
    return S, at(k0), at(n), psum, psq


def _moments_direct(Ad, Bd, u_all, k0, c1, c2):
    """Step the state itself (for systems whose eigenvectors are ill conditioned):
    the window sums of z z^T, z = [x, u], the states at the window's start and at
    the end, and the sums of the sampled product (c1 z)(c2 z) and of its square."""
    P = Ad.shape[0]
    product = c1 is not None
    c1 = np.zeros((P, 5)) if c1 is None else np.ascontiguousarray(c1, dtype=float)
    c2 = np.zeros((P, 5)) if c2 is None else np.ascontiguousarray(c2, dtype=float)
    return _step_moments(np.ascontiguousarray(Ad, dtype=float),
                         np.ascontiguousarray(Bd[..., 0], dtype=float),
                         np.ascontiguousarray(u_all, dtype=float), int(k0), c1, c2, product)


@njit(cache=True)
def _step_moments(Ad, bd, u_all, k0, c1, c2, product):
    """:func:`_moments_direct` compiled: each point's state stepped sample by sample."""
    P, n = Ad.shape[0], u_all.size
    S = np.zeros((P, 5, 5))
    x_start = np.zeros((P, 4))
    x_end = np.zeros((P, 4))
    psum = np.zeros(P)
    psq = np.zeros(P)
    z = np.zeros(5)
    xn = np.zeros(4)
    for p in range(P):
        acc = np.zeros((5, 5))
        z[:] = 0.0
        for k in range(n):
            u = u_all[k]
            z[4] = u
            if k == k0:
                x_start[p] = z[:4]
            if k >= k0:
                for i in range(5):
                    for j in range(i, 5):
                        acc[i, j] += z[i] * z[j]
                if product:
                    a = 0.0
                    b = 0.0
                    for i in range(5):
                        a += c1[p, i] * z[i]
                        b += c2[p, i] * z[i]
                    psum[p] += a * b
                    psq[p] += (a * b) * (a * b)
            for i in range(4):
                xn[i] = (Ad[p, i, 0] * z[0] + Ad[p, i, 1] * z[1] + Ad[p, i, 2] * z[2]
                         + Ad[p, i, 3] * z[3] + bd[p, i] * u)
            z[:4] = xn
        x_end[p] = z[:4]
        for i in range(5):
            for j in range(i, 5):
                S[p, i, j] = acc[i, j]
                S[p, j, i] = acc[i, j]
    return S, x_start, x_end, psum, psq


def _interval_integral_expm(A, B, S, h):
    """sum_k int_0^h e^{F t} z_k z_k^T e^{F^T t} dt from S = sum_k z_k z_k^T, with
    F = [[A, B], [0, 0]] (the state and the held input), by Van Loan's exponential.

    The exponential's off-diagonal block is linear in S, so S goes in scaled to a
    largest entry of 1 and the block is scaled back: S's size (a window's sum, up
    to ~1e8) would otherwise set the exponential's norm, and its squarings lose
    the small entries (the mean squares came out negative at a payload damping of
    1 N m s/rad; scaled, they agree with a 16-node quadrature within 1e-7)."""
    F = np.zeros(A.shape[:-2] + (5, 5))
    F[..., :4, :4] = A
    F[..., :4, 4:] = B
    scale = np.max(np.abs(S), axis=(-2, -1), keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)
    M = np.zeros(A.shape[:-2] + (10, 10))
    M[..., :5, :5] = -F * h
    M[..., :5, 5:] = S / scale
    M[..., 5:, 5:] = np.swapaxes(F, -1, -2) * h
    E = _expm(M)
    return np.swapaxes(E[..., 5:, 5:], -1, -2) @ E[..., :5, 5:] * (h * scale)


def _interval_integral_modal(A, B, s, V, S, h):
    """The same integral through the eigenvectors of F: F = W diag(mu) W^-1 with mu =
    (s_1..s_4, 0) and W = [[V, -A^-1 B], [0, 1]]; then the integral is
    W ((W^-1 S W^-T) o Phi) W^T with Phi_ij = (exp((mu_i + mu_j) h) - 1)/(mu_i + mu_j)."""
    P = A.shape[0]
    W = np.zeros((P, 5, 5), dtype=complex)
    W[:, :4, :4] = V
    W[:, :4, 4] = -np.linalg.solve(A, B)[..., 0]
    W[:, 4, 4] = 1.0
    mu = np.concatenate([s, np.zeros((P, 1))], axis=1)
    ell = mu[:, :, None] + mu[:, None, :]
    with np.errstate(all="ignore"):
        phi = np.where(np.abs(ell) == 0, h, np.expm1(ell * h) / ell)
    Winv = np.linalg.inv(W)
    inner = Winv @ S.astype(complex) @ np.swapaxes(Winv, -1, -2)
    return np.real(W @ (inner * phi) @ np.swapaxes(W, -1, -2))
