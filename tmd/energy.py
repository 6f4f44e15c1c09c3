"""Energy criteria of the TMD, computed from signals.

Sign conventions: angles theta1 (payload) and theta2 (TMD) [rad], velocities
omega = theta' [rad/s], the disturbance torque T on the payload [N m], and the
TMD motor's torque ``tau`` on I2 [N m] (positive in the direction of theta2).

Sample by sample:

- :func:`input_power` -- the instantaneous power [W] put in by the disturbance torque,
  ``T omega1``;
- :func:`dissipation_d2` -- the power [W] dissipated in the rod's damper d2 (3.1);
- :func:`controller_power` -- the controller's power [W] as the thesis books it,
  ``tau (omega1 - omega2)`` (3.4.1);
- :func:`torque_from_shunt` -- the motor's torque [N m] from its shunt voltage (3.5);
- :func:`velocity` -- angular velocity [rad/s] from sampled angles, by central
  differences.

Their means and ratios over a window:

- :func:`mean_power`, :func:`rms_power` -- the mean and the rms of a power [W]
  (the 'mean' and 'rms' forms, 3.14b/a);
- :func:`energy_ratio` -- J, a power's sum over the input power's (3.2, 4.1) [-];
- :func:`e_partial` -- the mean power the controller dissipates [W];
- :func:`e_total` -- the mean power the controller and the damper d2 dissipate
  together (5.2) [W];
- :func:`power_balance` -- where the input energy went, as a :class:`PowerBalance`;
- :class:`PowerBalance` -- energies over a window [J]: put in, stored, dissipated in d1
  and d2, taken out by the grounded motor, and the controller's as booked.

Normalization
-------------
The thesis normalizes the dissipated energy by the input energy (3.2, 3.3;
gamma^-1 is printed as T theta1 but must be the work T theta1' to make a ratio
of energies). Here

    J = E_d2 / E_in = sum(d2 (omega1 - omega2)^2) / sum(T omega1)

over the same window: the *fraction* of the energy put in by the disturbance
that the TMD's damper dissipates. It is dimensionless (the thesis labels it W),
independent of the disturbance amplitude, and lies in [0, 1] when the stored
energy at the window's ends is equal (in steady state). It is what makes optima
at different frequencies and amplitudes comparable, and it needs no knowledge
of the disturbance beyond the input power, which is why the thesis divides by
it. The mean and rms forms of the controller's dissipation (3.14a/b) are
normalized by the same mean input power.

The grounded TMD motor
----------------------
The thesis books the controller's dissipation as ``tau (omega1 - omega2)``,
the power of an element between the masses. The motor's stator is grounded
(book, Findings: the grounded motor's bookkeeping): the power it takes out of the mechanism is
``-tau omega2``. :func:`power_balance` gives both, and the balance
``E_in = dE_stored + E_d1 + E_d2 + E_extracted`` that closes only with the
latter.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = [
    "dissipation_d2",
    "input_power",
    "energy_ratio",
    "mean_power",
    "rms_power",
    "controller_power",
    "torque_from_shunt",
    "e_partial",
    "e_total",
    "velocity",
    "PowerBalance",
    "power_balance",
]


def dissipation_d2(omega1, omega2, d2):
    """Instantaneous power dissipated in the damper d2 (3.1) [W].

    Parameters
    ----------
    omega1, omega2 : array_like
        Velocities of the payload and the TMD [rad/s].
    d2 : float
        Damping of the rod [N m s/rad].

    Returns
    -------
    ndarray
        ``d2 (omega1 - omega2)^2`` [W].
    """
    e = np.asarray(omega1) - np.asarray(omega2)
    return d2 * e * e


def input_power(T, omega1):
    """Instantaneous power put in by the disturbance torque, T theta1' [W].

    Parameters
    ----------
    T : array_like
        Disturbance torque on the payload [N m].
    omega1 : array_like
        Velocity of the payload [rad/s].

    Returns
    -------
    ndarray
        ``T omega1`` [W].
    """
    return np.asarray(T) * np.asarray(omega1)


def energy_ratio(power, p_in, axis=-1):
    """J = sum(power) / sum(p_in) over `axis` (3.2, 4.1), dimensionless.

    Parameters
    ----------
    power : array_like
        Instantaneous power of interest (e.g. :func:`dissipation_d2`) [W].
    p_in : array_like
        Instantaneous input power (:func:`input_power`) [W], sampled as `power`.
    axis : int, optional
        The time axis.

    Returns
    -------
    float or ndarray
        J, with `axis` summed out.

    Raises
    ------
    ValueError
        If the input energy over the window is not positive (nothing to
        normalize by).
    """
    e_in = np.sum(p_in, axis=axis)
    if np.any(~(e_in > 0)):
        raise ValueError("the input energy over the window is not positive; J is undefined")
    return np.sum(power, axis=axis) / e_in


def mean_power(power, axis=-1):
    """Mean of an instantaneous power [W] (the 'mean' form, 3.14b).

    Parameters
    ----------
    power : array_like
        Instantaneous power [W].
    axis : int, optional
        The time axis.

    Returns
    -------
    float or ndarray
        The mean [W], with `axis` taken out.
    """
    return np.mean(power, axis=axis)


def rms_power(power, axis=-1):
    """Root mean square of an instantaneous power [W] (the 'rms' form, 3.14a).

    Parameters
    ----------
    power : array_like
        Instantaneous power [W].
    axis : int, optional
        The time axis.

    Returns
    -------
    float or ndarray
        The rms [W], with `axis` taken out.
    """
    p = np.asarray(power)
    return np.sqrt(np.mean(p * p, axis=axis))


def controller_power(tau, omega1, omega2):
    """Controller power as the thesis books it, tau (omega1 - omega2) [W] (3.4.1).

    Parameters
    ----------
    tau : array_like
        The TMD motor's torque on I2 [N m].
    omega1, omega2 : array_like
        Velocities of the payload and the TMD [rad/s].

    Returns
    -------
    ndarray
        The instantaneous booked power [W].
    """
    return np.asarray(tau) * (np.asarray(omega1) - np.asarray(omega2))


def torque_from_shunt(u_shunt, shunt, Ke):
    """Motor torque from the shunt voltage: Ke * u_shunt / shunt [N m] (3.5).

    Parameters
    ----------
    u_shunt : array_like
        Voltage over the shunt resistor [V].
    shunt : float
        Shunt resistance [ohm].
    Ke : float
        Torque constant [N m/A].

    Returns
    -------
    ndarray
        The torque [N m], of `u_shunt`'s shape.

    Examples
    --------
    >>> float(torque_from_shunt(0.2, 0.1, 0.0439))
    0.0878
    """
    return Ke * np.asarray(u_shunt) / shunt


def e_partial(omega1, omega2, tau, axis=-1):
    """Mean power the controller dissipates, mean(tau (omega1 - omega2)) [W].

    The thesis prints (5.1) as mean((theta1' - theta2')^2 U2 amp Ke), a torque
    times a squared velocity, which is no power; this is the form of (3.1) and
    3.4.1 that (5.1) stands for.

    Parameters
    ----------
    omega1, omega2 : array_like
        Velocities of the payload and the TMD [rad/s].
    tau : array_like
        The TMD motor's torque on I2 [N m].
    axis : int, optional
        The time axis.

    Returns
    -------
    float or ndarray
        The mean booked controller power [W], with `axis` taken out.
    """
    return np.mean(controller_power(tau, omega1, omega2), axis=axis)


def e_total(omega1, omega2, tau, d2, axis=-1):
    """Mean power dissipated by the controller and the damper d2 together (5.2) [W].

    Parameters
    ----------
    omega1, omega2 : array_like
        Velocities of the payload and the TMD [rad/s].
    tau : array_like
        The TMD motor's torque on I2 [N m].
    d2 : float
        Damping of the rod [N m s/rad].
    axis : int, optional
        The time axis.

    Returns
    -------
    float or ndarray
        :func:`e_partial` plus the mean of :func:`dissipation_d2` [W].
    """
    return e_partial(omega1, omega2, tau, axis) + np.mean(dissipation_d2(omega1, omega2, d2),
                                                          axis=axis)


def velocity(theta, sample_rate):
    """Angular velocity [rad/s] from sampled angles, by central differences.

    One-sided differences at the ends; second-order accurate inside.

    Parameters
    ----------
    theta : array_like, shape (..., N)
        Angles sampled along the last axis [rad].
    sample_rate : float
        Sampling rate [Hz].

    Returns
    -------
    ndarray, shape (..., N)
        The velocity [rad/s].
    """
    theta = np.asarray(theta, dtype=float)
    return np.gradient(theta, 1.0 / sample_rate, axis=-1)


@dataclasses.dataclass(frozen=True)
class PowerBalance:
    """Energies over a window [J]: where the input went.

    ``E_in = dE_stored + E_d1 + E_d2 + E_extracted`` holds for the true
    bookkeeping; ``E_ctrl_booked`` is the thesis's tau (omega1 - omega2).
    """

    E_in: np.ndarray
    E_d1: np.ndarray
    E_d2: np.ndarray
    E_extracted: np.ndarray
    E_ctrl_booked: np.ndarray
    dE_stored: np.ndarray

    @property
    def residual(self):
        """E_in - (dE_stored + E_d1 + E_d2 + E_extracted) [J]."""
        return self.E_in - (self.dE_stored + self.E_d1 + self.E_d2 + self.E_extracted)


def power_balance(t, theta1, theta2, omega1, omega2, T, tau, *, I1, I2, k1, d1, k_rod, d2):
    """Energy balance of the TMD configuration from sampled signals.

    The disturbance torque `T` is taken as held over each sample (a DAC
    output): its work is ``sum T_k (theta1_{k+1} - theta1_k)``, exact for a
    held torque. The other powers are integrated with the trapezoidal rule, so
    the residual shrinks with the sample time squared; the simulator's exact
    integrals close it to rounding (see :func:`tmd.study.evaluate`).

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample instants [s].
    theta1, theta2 : array_like, shape (..., N)
        Angles of the payload and the TMD [rad].
    omega1, omega2 : array_like, shape (..., N)
        Their velocities [rad/s].
    T : array_like, shape (..., N)
        Disturbance torque on the payload, held over each sample [N m].
    tau : array_like, shape (..., N)
        The TMD motor's torque on I2 [N m].
    I1, I2 : float
        Inertias [kg m^2].
    k1, d1 : float
        Payload stiffness [N m/rad] and damping [N m s/rad] to ground.
    k_rod, d2 : float
        Rod stiffness [N m/rad] and damping [N m s/rad].

    Returns
    -------
    PowerBalance
        The energies over the window [J].
    """
    def integral(p):
        return np.trapezoid(p, t, axis=-1)

    def stored(i):
        th1, th2, w1, w2 = (np.take(s, i, axis=-1) for s in (theta1, theta2, omega1, omega2))
        return 0.5 * (I1 * w1**2 + I2 * w2**2 + k1 * th1**2 + k_rod * (th1 - th2) ** 2)

    omega1, omega2, tau = np.asarray(omega1), np.asarray(omega2), np.asarray(tau)
    T, theta1 = np.asarray(T), np.asarray(theta1)
    return PowerBalance(
        E_in=np.sum(T[..., :-1] * np.diff(theta1, axis=-1), axis=-1),
        E_d1=integral(d1 * omega1**2),
        E_d2=integral(dissipation_d2(omega1, omega2, d2)),
        E_extracted=integral(-tau * omega2),
        E_ctrl_booked=integral(controller_power(tau, omega1, omega2)),
        dE_stored=stored(-1) - stored(0),
    )
