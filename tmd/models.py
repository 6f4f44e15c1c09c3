"""Linear models of the PATO rig: two inertias, the payload, the (active) TMD.

All systems are python-control objects with named signals. Angles are in
rad, torques in N m, voltages in V. The DAC voltage U becomes a torque
``ampl * Ke * U`` (2.10); :attr:`tmd.params.RigParams.gain` is that product.

Factories (state space, from the equations of motion):

- :func:`two_inertia` -- the general model of Fig. 2.16 (PATO is k1 = d1 = 0);
- :func:`pato_system`, :func:`tmd_system` -- the rig's configurations, input U;
- :func:`active_tmd_system` -- Fig. 3.13, a PD controller (Kp2, D2) acting
  through the TMD's own grounded motor on I2 only;
- :func:`payload_plant`, :func:`payload_process_sensitivity` (2.23, 2.32).

Closed forms (the thesis's transfer functions, as polynomial coefficients):
:func:`pato_polynomials` (2.11, 2.13), :func:`tmd_polynomials` (2.41, 2.43),
:func:`resonance_hz` (2.16), :func:`antiresonance_hz` (2.15, 2.45, 3.10).

Controllers: :func:`pd` (2.24), :func:`leadlag` (2.28) and
:func:`leadlag_zero_for_phase` (phase matching, 2.29).

Conversions between controller gains and mechanical coefficients (3.4, 4.3):
:func:`effective_stiffness`, :func:`kp_for_stiffness`, :func:`active_damping`,
:func:`d_for_damping`, :func:`kp_lower_bound`.

Reference tunings: :func:`classic_tunings` -- the classic absorber tunings (Den Hartog,
the H2 optima of displacement and velocity) of a mass ratio on an undamped primary.
"""

from __future__ import annotations

import math

from typing import TYPE_CHECKING

import numpy as np

from .params import RigParams

if TYPE_CHECKING:
    import control as ct


def _control():
    """python-control, imported when a system is built (1-3 s on this machine; the
    energy studies and the tuner use only this module's closed forms)."""
    import control

    return control

__all__ = [
    "two_inertia",
    "pato_system",
    "tmd_system",
    "active_tmd_system",
    "payload_plant",
    "payload_process_sensitivity",
    "pato_polynomials",
    "tmd_polynomials",
    "resonance_hz",
    "antiresonance_hz",
    "pd",
    "leadlag",
    "leadlag_zero_for_phase",
    "effective_stiffness",
    "kp_for_stiffness",
    "active_damping",
    "d_for_damping",
    "kp_lower_bound",
    "classic_tunings",
]

_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- systems


def two_inertia(I1, I2, k_rod, d2, k1=0.0, d1=0.0, *, name="two_inertia") -> ct.StateSpace:
    """Two inertias on a rod, the first also on a spring k1 and damper d1 to ground.

    Equations of motion (2.35, 2.39)::

        I1 th1'' = T1 - k1 th1 - d1 th1' - k_rod (th1 - th2) - d2 (th1' - th2')
        I2 th2'' = T2 + k_rod (th1 - th2) + d2 (th1' - th2')

    Parameters
    ----------
    I1, I2 : float
        Inertias [kg m^2].
    k_rod, d2 : float
        Stiffness [N m/rad] and damping [N m s/rad] between the inertias.
    k1, d1 : float, optional
        Stiffness and damping of inertia 1 to the fixed world (0 for PATO).
    name : str, optional
        The system's name (python-control).

    Returns
    -------
    sys : control.StateSpace
        States ``theta1, theta2, omega1, omega2``; inputs ``T1, T2`` [N m];
        outputs ``theta1, theta2`` [rad] and ``omega1, omega2`` [rad/s].
    """
    A = np.array(
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [-(k1 + k_rod) / I1, k_rod / I1, -(d1 + d2) / I1, d2 / I1],
            [k_rod / I2, -k_rod / I2, d2 / I2, -d2 / I2],
        ]
    )
    B = np.array([[0.0, 0.0], [0.0, 0.0], [1.0 / I1, 0.0], [0.0, 1.0 / I2]])
    C = np.eye(4)
    D = np.zeros((4, 2))
    return _control().ss(
        A,
        B,
        C,
        D,
        states=["theta1", "theta2", "omega1", "omega2"],
        inputs=["T1", "T2"],
        outputs=["theta1", "theta2", "omega1", "omega2"],
        name=name,
    )


def _driven_by_voltage(sys: ct.StateSpace, gain: float, name: str) -> ct.StateSpace:
    """Input U [V] on inertia 1 (torque gain*U); outputs theta1, theta2."""
    A, B, C, D = sys.A, sys.B[:, :1] * gain, sys.C[:2, :], sys.D[:2, :1] * gain
    return _control().ss(A, B, C, D, states=sys.state_labels, inputs=["U"],
                 outputs=["theta1", "theta2"], name=name)


def pato_system(params: RigParams) -> ct.StateSpace:
    """The PATO setup (Fig. 2.3): input U [V] on I1, outputs theta1, theta2 [rad].

    Parameters
    ----------
    params : RigParams
        I1, I2, k_rod, d2 from ``params.pato``; the torque per volt ``params.gain``.

    Returns
    -------
    sys : control.StateSpace
        States ``theta1, theta2, omega1, omega2``; input ``U`` [V]; outputs
        ``theta1, theta2`` [rad].
    """
    p = params.pato
    return _driven_by_voltage(two_inertia(p.I1, p.I2, p.k_rod, p.d2), params.gain, "pato")


def tmd_system(params: RigParams) -> ct.StateSpace:
    """The passive TMD configuration (Fig. 2.16): input U [V] on the payload.

    Parameters
    ----------
    params : RigParams
        I1, I2, k1, d1, k_rod, d2 from ``params.tmd``; the torque per volt ``params.gain``.

    Returns
    -------
    sys : control.StateSpace
        States ``theta1, theta2, omega1, omega2``; input ``U`` [V] on I1; outputs
        ``theta1, theta2`` [rad].
    """
    p = params.tmd
    sys = two_inertia(p.I1, p.I2, p.k_rod, p.d2, p.k1, p.d1)
    return _driven_by_voltage(sys, params.gain, "tmd")


def active_tmd_system(params: RigParams, Kp2: float, D2: float, *, k_rod=None, d2=None) -> ct.StateSpace:
    """The active TMD of Fig. 3.13.

    The TMD motor applies ``gain * U2`` to I2 alone; its stator is grounded, so
    nothing reacts on I1 (book, Findings: the grounded motor's bookkeeping). The
    controller mimics a spring and damper from the measured relative motion::

        U2 = Kp2 (theta1 - theta2) + D2 (omega1 - omega2)

    so I2 sees the effective stiffness ``k_rod + Kp2*gain`` and damping
    ``d2 + D2*gain``, while I1 sees only the rod.

    Parameters
    ----------
    params : RigParams
    Kp2 : float
        Proportional gain [V/rad].
    D2 : float
        Derivative gain [V s/rad].
    k_rod, d2 : float, optional
        Override the rod's stiffness and damping of ``params.tmd``.

    Returns
    -------
    sys : control.StateSpace
        Input ``U`` [V] on the payload; outputs ``theta1, theta2`` [rad] and
        the controller voltage ``U2`` [V].
    """
    p = params.tmd
    k_rod = p.k_rod if k_rod is None else k_rod
    d2 = p.d2 if d2 is None else d2
    plant = two_inertia(p.I1, p.I2, k_rod, d2, p.k1, p.d1)
    g = params.gain
    K = np.array([[Kp2, -Kp2, D2, -D2]])  # U2 = K x
    A = plant.A + plant.B[:, 1:2] * g @ K
    B = plant.B[:, :1] * g
    C = np.vstack([plant.C[:2, :], K])
    D = np.zeros((3, 1))
    return _control().ss(A, B, C, D, states=plant.state_labels, inputs=["U"],
                 outputs=["theta1", "theta2", "U2"], name="active_tmd")


def payload_plant(params: RigParams) -> ct.TransferFunction:
    """The payload plant H = ampl Ke / (I1 s^2) from U [V] to theta1 [rad] (2.23).

    Parameters
    ----------
    params : RigParams
        I1 from ``params.payload``; ampl Ke is ``params.gain``.

    Returns
    -------
    H : control.TransferFunction
        Input ``U`` [V], output ``theta1`` [rad].
    """
    return _control().tf([params.gain], [params.payload.I1, 0.0, 0.0], inputs="U", outputs="theta1",
                 name="H")


def payload_process_sensitivity(params: RigParams, controller: ct.TransferFunction | None = None
                                ) -> ct.TransferFunction:
    """Process sensitivity PS = H / (1 + C H) of the payload loop (2.32).

    With the default PD controller (K1, D1 of ``payload.toml``) this is
    ``ampl Ke / (I1 s^2 + D1 ampl Ke s + K1 ampl Ke)``.

    Parameters
    ----------
    params : RigParams
        The payload (``params.payload``) and ``params.gain``.
    controller : control.TransferFunction, optional
        The payload's controller C from theta1 [rad] to U [V]; default
        ``pd(K1, D1)``.

    Returns
    -------
    PS : control.TransferFunction
        From a voltage U [V] at the plant's input to theta1 [rad].
    """
    if controller is None:
        controller = pd(params.payload.K1, params.payload.D1)
    H = payload_plant(params)
    return _control().feedback(H, controller, sign=-1)


# ----------------------------------------------------------------------- closed forms


def pato_polynomials(I1, I2, k_rod, d2, gain=1.0):
    """Numerators and denominator of (2.11) and (2.13), highest power first.

    Parameters
    ----------
    I1, I2 : float
        Inertias [kg m^2].
    k_rod, d2 : float
        Rod stiffness [N m/rad] and damping [N m s/rad].
    gain : float, optional
        Torque per volt ampl Ke [N m/V]; 1 gives the transfers from the torque [N m].

    Returns
    -------
    num1, num2, den : ndarray
        theta1/U = num1/den, theta2/U = num2/den.
    """
    den = np.array([I1 * I2, d2 * (I1 + I2), (I1 + I2) * k_rod, 0.0, 0.0])
    num1 = gain * np.array([I2, d2, k_rod])
    num2 = gain * np.array([d2, k_rod])
    return num1, num2, den


def tmd_polynomials(I1, I2, k1, d1, k_rod, d2, gain=1.0):
    """Numerators and denominator of (2.42) and (2.44), highest power first.

    The denominator is ``I1 I2 s^4 + e1 s^3 + e2 s^2 + e3 s + e4`` with the
    epsilons of (2.41).

    Parameters
    ----------
    I1, I2 : float
        Inertias of the payload and the TMD [kg m^2].
    k1, d1 : float
        Payload stiffness [N m/rad] and damping [N m s/rad] to ground.
    k_rod, d2 : float
        Rod stiffness [N m/rad] and damping [N m s/rad].
    gain : float, optional
        Torque per volt ampl Ke [N m/V]; 1 gives the transfers from the torque [N m].

    Returns
    -------
    num1, num2, den : ndarray
        theta1/U = num1/den, theta2/U = num2/den.
    """
    e1 = I1 * d2 + I2 * (d1 + d2)
    e2 = I1 * k_rod + I2 * (k1 + k_rod) + d1 * d2
    e3 = d1 * k_rod + d2 * k1
    e4 = k1 * k_rod
    den = np.array([I1 * I2, e1, e2, e3, e4])
    num1 = gain * np.array([I2, d2, k_rod])
    num2 = gain * np.array([d2, k_rod])
    return num1, num2, den


def antiresonance_hz(k, I2):
    """Anti-resonance sqrt(k/I2)/(2 pi) [Hz] of the collocated FRF (2.15, 3.10).

    Parameters
    ----------
    k : float or array_like
        Stiffness between the inertias (the rod's, or an effective one) [N m/rad].
    I2 : float
        Inertia of the TMD [kg m^2].

    Returns
    -------
    float or ndarray
        The anti-resonance [Hz], of `k`'s shape.
    """
    return np.sqrt(np.asarray(k) / I2) / _TWO_PI


def resonance_hz(k, I1, I2):
    """Resonance sqrt(k (I1+I2)/(I1 I2))/(2 pi) [Hz] of two free inertias (2.16).

    Parameters
    ----------
    k : float or array_like
        Stiffness between the inertias [N m/rad].
    I1, I2 : float
        Inertias [kg m^2].

    Returns
    -------
    float or ndarray
        The resonance [Hz], of `k`'s shape.
    """
    return np.sqrt(np.asarray(k) * (I1 + I2) / (I1 * I2)) / _TWO_PI


# ------------------------------------------------------------------------ controllers


def pd(K, D) -> ct.TransferFunction:
    """PD controller C(s) = K + D s (2.24); K [V/rad], D [V s/rad].

    Parameters
    ----------
    K : float
        Proportional gain [V/rad].
    D : float
        Derivative gain [V s/rad].

    Returns
    -------
    C : control.TransferFunction
    """
    return _control().tf([D, K], [1.0])


def leadlag(gain, zero_hz, pole_hz) -> ct.TransferFunction:
    """Lead-lag filter ``gain * (wp/wz) (s + wz)/(s + wp)`` (2.28).

    Its low-frequency gain is `gain`, its high-frequency gain ``gain*wp/wz``.

    Parameters
    ----------
    gain : float
        Low-frequency gain (the payload's K1 [V/rad] in the pipeline).
    zero_hz, pole_hz : float
        Zero fz and pole fp [Hz]; ``wz = 2 pi fz``, ``wp = 2 pi fp``.

    Returns
    -------
    C : control.TransferFunction
    """
    wz, wp = _TWO_PI * zero_hz, _TWO_PI * pole_hz
    return _control().tf([gain * wp / wz, gain * wp], [1.0, wp])


def leadlag_zero_for_phase(phase_deg, f_hz, pole_hz):
    """Zero [Hz] of a lead-lag with pole `pole_hz` giving `phase_deg` lead at `f_hz`.

    Solves ``atan(f/fz) - atan(f/fp) = phase`` (2.29).

    Parameters
    ----------
    phase_deg : float
        Phase lead wanted [deg].
    f_hz : float
        Frequency of that lead [Hz].
    pole_hz : float
        The lead-lag's pole [Hz].

    Returns
    -------
    float
        The zero fz [Hz].

    Raises
    ------
    ValueError
        If the lead cannot be reached with that pole (no positive zero).

    Examples
    --------
    >>> round(leadlag_zero_for_phase(30.0, 10.0, 100.0), 2)
    13.91
    """
    total = math.radians(phase_deg) + math.atan(f_hz / pole_hz)
    if not 0.0 < total < math.pi / 2:
        raise ValueError(
            f"a lead of {phase_deg} deg at {f_hz} Hz is out of reach of a lead-lag "
            f"with its pole at {pole_hz} Hz"
        )
    return f_hz / math.tan(total)


# ------------------------------------------------------------------------ conversions


def effective_stiffness(k_rod, Kp2, gain):
    """Stiffness seen by I2: ``k_rod + Kp2 * ampl * Ke`` [N m/rad] (3.4, 4.3).

    Parameters
    ----------
    k_rod : float
        Rod stiffness [N m/rad].
    Kp2 : float or array_like
        Proportional gain of the TMD controller [V/rad].
    gain : float
        Torque per volt ampl Ke [N m/V].

    Returns
    -------
    float or ndarray
        The effective stiffness [N m/rad].
    """
    return k_rod + np.asarray(Kp2) * gain


def kp_for_stiffness(k_eff, k_rod, gain):
    """Gain Kp2 [V/rad] that gives the effective stiffness `k_eff`.

    Parameters
    ----------
    k_eff : float or array_like
        Effective stiffness wanted [N m/rad].
    k_rod : float
        Rod stiffness [N m/rad].
    gain : float
        Torque per volt ampl Ke [N m/V].

    Returns
    -------
    float or ndarray
        ``(k_eff - k_rod) / gain`` [V/rad].
    """
    return (np.asarray(k_eff) - k_rod) / gain


def active_damping(D2, gain):
    """Damping added by the controller: ``D2 * ampl * Ke`` [N m s/rad] (3.11, B.1).

    Parameters
    ----------
    D2 : float or array_like
        Derivative gain of the TMD controller [V s/rad].
    gain : float
        Torque per volt ampl Ke [N m/V].

    Returns
    -------
    float or ndarray
        The added damping [N m s/rad].
    """
    return np.asarray(D2) * gain


def d_for_damping(d, gain):
    """Gain D2 [V s/rad] that adds the damping `d` [N m s/rad].

    Parameters
    ----------
    d : float or array_like
        Damping to add [N m s/rad].
    gain : float
        Torque per volt ampl Ke [N m/V].

    Returns
    -------
    float or ndarray
        ``d / gain`` [V s/rad].
    """
    return np.asarray(d) / gain


def kp_lower_bound(k_rod, gain):
    """Kp2 [V/rad] below which the effective stiffness is negative: -k_rod/gain.

    Parameters
    ----------
    k_rod : float
        Rod stiffness [N m/rad].
    gain : float
        Torque per volt ampl Ke [N m/V].

    Returns
    -------
    float
        The bound [V/rad].
    """
    return -k_rod / gain


# ------------------------------------------------------------ classic absorber tunings


def classic_tunings(mu):
    """Classic tunings of an absorber of mass ratio `mu` on an undamped primary.

    Parameters
    ----------
    mu : float
        Mass ratio, the absorber's over the primary's (here I2 / I1).

    Returns
    -------
    dict of (f, zeta)
        Frequency ratio f = omega_absorber/omega_primary and damping ratio
        zeta = d / (2 m_a omega_absorber) of:

        ``den_hartog``       harmonic force, equal peaks: f = 1/(1+mu),
                             zeta = sqrt(3 mu / (8 (1+mu))) (Den Hartog's
                             sqrt(3 mu / (8 (1+mu)^3)) is referred to the
                             primary's frequency; times 1 + mu it is referred
                             to the absorber's, as here);
        ``h2_displacement``  white force, least displacement variance
                             (Warburton 1982): f = sqrt(1+mu/2)/(1+mu),
                             zeta = sqrt(mu (1+3mu/4) / (4 (1+mu)(1+mu/2)));
        ``h2_velocity``      white force, least velocity variance:
                             f = 1/sqrt(1+mu), zeta = sqrt(mu)/2.
    """
    mu = float(mu)
    return {
        "den_hartog": (1 / (1 + mu), math.sqrt(3 * mu / (8 * (1 + mu)))),
        "h2_displacement": (math.sqrt(1 + mu / 2) / (1 + mu),
                            math.sqrt(mu * (1 + 3 * mu / 4) / (4 * (1 + mu) * (1 + mu / 2)))),
        "h2_velocity": (1 / math.sqrt(1 + mu), math.sqrt(mu) / 2),
    }
