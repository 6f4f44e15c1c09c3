"""Batched simulation of the TMD configuration over many parameter sets at once.

The state is ``x = [theta1, theta2, omega1, omega2]``, the input the
disturbance torque T on I1 [N m]. Every parameter may be an array; arrays
broadcast against each other, so a grid over (k_rod, d2) is simulated in one
call. The discretization is exact for an input held over each sample
(zero-order hold), through the matrix exponential of the augmented matrix.

- :func:`tmd_matrices` -- continuous-time A and B, batched;
- :func:`discretize` -- exact zero-order-hold Ad and Bd, batched;
- :func:`simulate` -- the response to a sampled input, batched;
- :func:`steady_state` -- the closed-form response to one harmonic.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["tmd_matrices", "discretize", "simulate", "steady_state"]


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


def discretize(A, B, dt: float):
    """Exact zero-order-hold discretization, batched over leading axes.

    Returns ``Ad = expm(A dt)`` and ``Bd = int_0^dt expm(A s) ds B`` from the
    exponential of the augmented matrix ``[[A, B], [0, 0]] dt``.
    """
    if not dt > 0:
        raise ValueError(f"the sample time must be positive, got {dt!r}")
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = A.shape[-1], B.shape[-1]
    M = np.zeros(A.shape[:-2] + (n + m, n + m))
    M[..., :n, :n] = A * dt
    M[..., :n, n:] = B * dt
    E = scipy.linalg.expm(M)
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
        raise ValueError(f"u must be one-dimensional, got shape {u.shape}")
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

    Returns
    -------
    X : ndarray, shape (..., n), complex
    """
    if not omega > 0:
        raise ValueError(f"omega must be positive, got {omega!r}")
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n = A.shape[-1]
    M = 1j * omega * np.eye(n) - A
    return np.linalg.solve(M, B * amplitude)[..., 0]
