"""Safety: every set is checked before it is commanded, over a box of model error
(the sampled closed loop with the E-box's delay, the stiffness, the current)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..params import RigParams
from ..simulate import discretize, steady_state, tmd_matrices
from .base import Point, TuningError


def sampled_closed_loop(params: RigParams, Kp2, D2, *, K1=None, D1=None, k_rod=None, d2=None,
                        I2=None, gain=None, delay: int = 1,
                        dynamics: bool = False) -> np.ndarray:
    """The closed loop as the E-box runs it, sampled: its transition matrix.

    The mechanics (I1, I2 on the rod, no spring to ground: the payload's
    stiffness and damping are made by its PD controller K1, D1) are held over
    each sample (exact zero-order hold); both PD controllers take the
    derivative by a backward difference, as :func:`tmd.ebox.pd_controller`
    does, and the outputs computed at sample k are applied from sample
    k + `delay` on (the E-box's computation delay is one sample). Kp2 and D2
    may be arrays (broadcast); `gain` is the torque per DAC volt, ampl Ke
    [N m/V] (default from the parameters). With `dynamics`, the rig's own
    dynamics of rig.toml are in the loop (:func:`_held_mechanics`): the payload
    motor's lead and the encoders' resonance, the controllers seeing the
    encoders' angles.

    Parameters
    ----------
    params : RigParams
    Kp2, D2 : float or array_like
        The TMD PD's gains [V/rad], [V s/rad].
    K1, D1 : float, optional
        The payload PD's gains [V/rad], [V s/rad] (default payload.toml's).
    k_rod : float, optional
        Rod stiffness [N m/rad] (default tmd.toml's).
    d2 : float, optional
        Rod damping [N m s/rad] (default tmd.toml's).
    I2 : float, optional
        The TMD's inertia [kg m^2] (default tmd.toml's).
    gain : float, optional
        Torque per DAC volt, ampl Ke [N m/V] (default ``params.gain``).
    delay : int, optional
        Computation delay [samples].
    dynamics : bool, optional
        The rig's own dynamics in the loop.

    Returns
    -------
    ndarray, shape (..., n + 2 + 2 delay, n + 2 + 2 delay)
        State ``[x (n), theta1[k-1], e[k-1], u[k-1], ..., u[k-delay]]`` with x the
        held mechanics' n states (4: theta1, theta2, omega1, omega2; 9 with
        `dynamics`), theta1 and e as measured, u the two DAC outputs; the loop is
        stable when every eigenvalue lies inside the unit circle.
    """
    pl = params.payload
    mech = _held_mechanics(params, k_rod=k_rod, d2=d2, I2=I2, gain=gain, dynamics=dynamics)
    return _close_loop(mech, Kp2, D2, pl.K1 if K1 is None else K1, pl.D1 if D1 is None else D1,
                       float(params.ebox.sample_rate), delay)


#: The pole of the payload motor's lead, in multiples of its zero (rig.toml's
#: actuator_zero: the pole "at 4 wz (assumed)", as the virtual rig has it).
ACTUATOR_POLE_RATIO = 4.0

#: Where the held mechanics with the rig's dynamics keep what (:func:`_held_mechanics`).
STATE_ACTUATOR, STATE_ENCODER1, STATE_ENCODER2 = 4, 5, 7


def _held_mechanics(params: RigParams, *, k_rod=None, d2=None, I2=None, gain=None,
                    dynamics: bool = False):
    """The mechanics from the two DAC voltages, held over a sample: (Ad, Bd, Cm), Cm the
    angles the controllers see.

    Without `dynamics` the states are theta1, theta2, omega1, omega2 and the controllers
    see the angles. With it, rig.toml's dynamics are added as the virtual rig has them:
    the payload motor's torque through the lead ``(1 + s/wz) / (1 + s/wp)`` (wp =
    :data:`ACTUATOR_POLE_RATIO` wz, a state a in volts: ``a' = wp (u1 - a)``, torque
    ``gain (wp/wz u1 + (1 - wp/wz) a)``), and each encoder a resonant low-pass of its
    angle (encoder_resonance, encoder_damping), whose output the controllers see."""
    t = params.tmd
    g = params.gain if gain is None else gain
    k_rod = t.k_rod if k_rod is None else k_rod
    d2 = t.d2 if d2 is None else d2
    I2 = t.I2 if I2 is None else I2
    A4, _ = tmd_matrices(t.I1, I2, 0.0, 0.0, k_rod, d2)
    if not dynamics:
        B = np.zeros((4, 2))
        B[2, 0], B[3, 1] = g / t.I1, g / I2  # DAC volts to angular accelerations
        Cm = np.eye(2, 4)
        return (*discretize(A4, B, 1.0 / float(params.ebox.sample_rate)), Cm)
    r = params.rig
    n = 9
    A = np.zeros((n, n))
    A[:4, :4] = A4
    B = np.zeros((n, 2))
    wz = 2 * math.pi * r.actuator_zero
    wp = ACTUATOR_POLE_RATIO * wz
    a = STATE_ACTUATOR
    A[a, a], B[a, 0] = -wp, wp
    B[2, 0] = g * (wp / wz) / t.I1
    A[2, a] = g * (1.0 - wp / wz) / t.I1
    B[3, 1] = g / I2
    we, ze = 2 * math.pi * r.encoder_resonance, r.encoder_damping
    Cm = np.zeros((2, n))
    for k, pe in enumerate((STATE_ENCODER1, STATE_ENCODER2)):
        A[pe, pe + 1] = 1.0
        A[pe + 1, k] = we**2
        A[pe + 1, pe] = -we**2
        A[pe + 1, pe + 1] = -2 * ze * we
        Cm[k, pe] = 1.0
    return (*discretize(A, B, 1.0 / float(params.ebox.sample_rate)), Cm)


def _close_loop(mech, Kp2, D2, K1, D1, fs, delay):
    """The sampled closed loop of :func:`sampled_closed_loop` over held mechanics `mech`
    ((Ad, Bd, Cm); Ad and Bd may carry leading axes of corners)."""
    Ad, Bd, Cm = mech
    nm = Ad.shape[-1]
    delay = int(delay)
    if delay < 0:
        raise TuningError(f"the computation delay must be 0 or more samples, got {delay}")
    Kp2, D2 = np.broadcast_arrays(np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float))
    shape = Kp2.shape
    # u = K (Cm x) + Cp [theta1_prev, e_prev], the angles as measured
    K = np.zeros(shape + (2, 2))
    K[..., 0, 0] = -(K1 + D1 * fs)
    K[..., 1, 0] = Kp2 + D2 * fs
    K[..., 1, 1] = -(Kp2 + D2 * fs)
    Cx = K @ Cm
    Cp = np.zeros(shape + (2, 2))
    Cp[..., 0, 0] = D1 * fs
    Cp[..., 1, 1] = -D2 * fs
    Sx = np.array([[1.0, 0.0], [1.0, -1.0]]) @ Cm  # theta1 and e as measured
    if delay == 0:
        M = np.zeros(shape + (nm + 2, nm + 2))
        M[..., :nm, :nm] = Ad + Bd @ Cx
        M[..., :nm, nm:] = Bd @ Cp
        M[..., nm:, :nm] = Sx
        return M
    n = nm + 2 + 2 * delay
    M = np.zeros(shape + (n, n))
    M[..., :nm, :nm] = Ad
    M[..., :nm, n - 2:] = Bd  # the oldest output acts now
    M[..., nm:nm + 2, :nm] = Sx
    M[..., nm + 2:nm + 4, :nm] = Cx  # the newest output
    M[..., nm + 2:nm + 4, nm:nm + 2] = Cp
    for j in range(1, delay):  # the outputs shift one place a sample
        M[..., nm + 2 + 2 * j:nm + 4 + 2 * j, nm + 2 * j:nm + 2 + 2 * j] = np.eye(2)
    return M


def decay_rate(M: np.ndarray, sample_rate: float) -> np.ndarray:
    """The slowest decay rate of a sampled loop of transition matrix `M` [1/s]:
    ``-ln(rho) fs`` with rho its spectral radius (negative when it grows).

    Parameters
    ----------
    M : ndarray, shape (..., n, n)
        Transition matrices (:func:`sampled_closed_loop`).
    sample_rate : float
        [Hz].

    Returns
    -------
    ndarray, shape (...)
        The decay rate [1/s].
    """
    rho = np.max(np.abs(np.linalg.eigvals(M)), axis=-1)
    with np.errstate(divide="ignore"):
        return -np.log(rho) * sample_rate


def settle_time(params: RigParams, Kp2: float, D2: float, *, k_rod=None, d2=None, I2=None,
                decay: float = 0.01, delay: int = 1, dynamics: bool = False) -> float:
    """Time for the slowest mode of the sampled closed loop to decay to `decay` [s].

    The loop as the E-box runs it (:func:`sampled_closed_loop`, with its
    computation delay of `delay` samples): ``ln(1/decay) / sigma`` with sigma
    its slowest decay rate (:func:`decay_rate`). Infinite when a mode does not
    decay. (The continuous model's slowest mode decays several times faster
    than the sampled loop's where the delay takes damping out.) `dynamics`: the rig's
    own in the loop (:func:`sampled_closed_loop`).

    Parameters
    ----------
    params : RigParams
    Kp2, D2 : float
        The TMD PD's gains [V/rad], [V s/rad].
    k_rod : float, optional
        Rod stiffness [N m/rad] (default tmd.toml's).
    d2 : float, optional
        Rod damping [N m s/rad] (default tmd.toml's).
    I2 : float, optional
        The TMD's inertia [kg m^2] (default tmd.toml's).
    decay : float, optional
        The share of a transient left [-].
    delay : int, optional
        Computation delay [samples].
    dynamics : bool, optional
        The rig's own dynamics in the loop.

    Returns
    -------
    float
        [s]; ``inf`` when a mode does not decay.
    """
    M = sampled_closed_loop(params, Kp2, D2, k_rod=k_rod, d2=d2, I2=I2, delay=delay,
                            dynamics=dynamics)
    sigma = float(decay_rate(M, float(params.ebox.sample_rate)))
    return math.inf if not sigma > 0 else math.log(1.0 / decay) / sigma


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """How far the true rig may be from its parameter files: a box the safety check
    covers at its corners.

    Attributes
    ----------
    I2, k_rod, gain : float
        Relative half-widths of the TMD inertia, the rod stiffness and the torque
        per DAC volt (amplifier gain times torque constant): the true value lies
        within ``(1 -+ share)`` times the file's.
    extra_delay : int
        Samples of computation delay the rig may add to the E-box's.
    """

    I2: float = 0.10
    k_rod: float = 0.10
    gain: float = 0.05
    extra_delay: int = 1

    def __post_init__(self):
        for name in ("I2", "k_rod", "gain"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v < 1):
                raise TuningError(f"uncertainty of {name}: a share between 0 and 1, got {v!r}")
        if not (isinstance(self.extra_delay, int) and 0 <= self.extra_delay <= 8):
            raise TuningError(f"uncertainty: extra delay 0 to 8 samples, got "
                              f"{self.extra_delay!r}")

    @classmethod
    def none(cls) -> "Uncertainty":
        """The parameter files taken as exact."""
        return cls(0.0, 0.0, 0.0, 0)

    def corners(self) -> list[tuple[float, float, float, int]]:
        """Factors (I2, k_rod, gain) and the extra delay at each corner of the box
        (the nominal rig first); a width of 0 gives one value."""
        def sides(w):
            return (1.0,) if w == 0 else (1.0 - w, 1.0 + w)
        out = [(1.0, 1.0, 1.0, 0)]
        for dl in sorted({0, self.extra_delay}):
            for a in sides(self.I2):
                for b in sides(self.k_rod):
                    for c in sides(self.gain):
                        if (a, b, c, dl) != out[0]:
                            out.append((a, b, c, dl))
        return out

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


#: How many of its latest :meth:`Safety.safe` queries a safety remembers.
SAFE_MEMO = 32

#: The constraints :class:`Safety` checks, in the order it reports them.
CONSTRAINTS = ("stiffness", "sampled-loop", "current")


class Safety:
    """Checks a gain set before it is commanded, over a box of model uncertainty.

    A set is admitted when, at every corner of `uncertainty` (the TMD inertia,
    the rod stiffness and the gain per volt off by their shares, and the delay
    one sample longer):

    - ``stiffness``: the effective stiffness k_rod + Kp2 ampl Ke stays positive
      (and, at the files' values, at least `stiffness_margin` times the tuned
      stiffness I2 (2 pi freq)^2);
    - ``sampled-loop``: the sampled closed loop with the E-box's delay
      (:func:`sampled_closed_loop`) decays so that a transient falls to `decay`
      within `decay_time` seconds, i.e. its slowest decay rate is at least
      ``ln(1/decay) / decay_time`` (2.3 1/s by default);

    and, at the parameter files' values, ``current``: the steady-state peak of
    each DAC at the disturbance stays below `current_margin` of the drive limit.

    Parameters
    ----------
    params : RigParams
    freq : float
        Disturbance frequency [Hz].
    disturbance_V : float
        Amplitude of the disturbance on the payload's DAC [V]: the current
        check is made at it.
    stiffness_margin : float
        Share of the tuned stiffness (default 0.2: the TMD's anti-resonance at
        least 0.45 times the disturbance frequency).
    decay_time, decay : float
        A transient must decay to `decay` (1 %) within `decay_time` [s] (2 s).
    current_margin : float
        Share of the drive limit (:attr:`RigParams.drive_limit_V`) a DAC's peak may reach.
    delay : int
        Samples of computation delay of the E-box (1).
    uncertainty : Uncertainty
        The box of model error covered (default :class:`Uncertainty`: I2 and k_rod
        +-10 %, the gain +-5 %, one more sample of delay);
        :meth:`Uncertainty.none` trusts the files.
    k_rod, d2, I2 : float, optional
        The rod and TMD inertia (default from tmd.toml).
    dynamics : bool
        Check the loop with the rig's own dynamics of rig.toml in it (the payload
        motor's lead, the encoders' resonance: :func:`sampled_closed_loop`), as on a
        rig; the model (chapter 4) has neither (the default).
    """

    def __init__(self, params: RigParams, freq: float, disturbance_V: float, *,
                 stiffness_margin: float = 0.2, decay_time: float = 2.0, decay: float = 0.01,
                 current_margin: float = 0.8, delay: int = 1,
                 uncertainty: Uncertainty | None = None, k_rod=None, d2=None, I2=None,
                 dynamics: bool = False):
        t = params.tmd
        self.params, self.freq = params, float(freq)
        self.k_rod = t.k_rod if k_rod is None else float(k_rod)
        self.d2 = t.d2 if d2 is None else float(d2)
        self.I2 = t.I2 if I2 is None else float(I2)
        self.disturbance_V = float(disturbance_V)
        if not (math.isfinite(decay_time) and decay_time > 0 and 0 < decay < 1):
            raise TuningError(f"the safety's decay: a transient to 0 < decay < 1 within a "
                              f"positive time; got {decay!r} within {decay_time!r} s")
        self.stiffness_margin, self.current_margin = stiffness_margin, current_margin
        self.decay_time, self.decay = float(decay_time), float(decay)
        self.delay = int(delay)
        self.dynamics = bool(dynamics)
        self.uncertainty = Uncertainty() if uncertainty is None else uncertainty
        self.dac_limit = params.drive_limit_V
        self.k_tuned = self.I2 * (2 * math.pi * freq) ** 2
        self.k_min = stiffness_margin * self.k_tuned
        self._mechanics: dict = {}
        self._safe_memo: dict = {}

    @property
    def min_decay_rate(self) -> float:
        """The slowest decay rate admitted [1/s]: ``ln(1/decay) / decay_time``."""
        return math.log(1.0 / self.decay) / self.decay_time

    def describe(self) -> dict:
        return {"stiffness_margin": self.stiffness_margin, "decay": self.decay,
                "decay_time_s": self.decay_time, "min_decay_rate": self.min_decay_rate,
                "current_margin": self.current_margin, "delay_samples": self.delay,
                "uncertainty": self.uncertainty.as_dict(), "k_rod": self.k_rod,
                "d2": self.d2, "I2": self.I2, "rig_dynamics": self.dynamics}

    def _continuous(self, Kp2, D2):
        t, pl, g = self.params.tmd, self.params.payload, self.params.gain
        return tmd_matrices(t.I1, self.I2, pl.K1 * g, pl.D1 * g, self.k_rod, self.d2,
                            np.asarray(Kp2) * g, np.asarray(D2) * g)

    def dac_peaks(self, Kp2, D2):
        """Steady-state peaks of DAC 1 (disturbance and payload PD) and DAC 2 (the TMD's PD)
        at the disturbance [V] (arrays broadcast)."""
        pl, g = self.params.payload, self.params.gain
        A, B = self._continuous(Kp2, D2)
        X = steady_state(A, B, 2 * math.pi * self.freq, amplitude=g * self.disturbance_V)
        u1 = self.disturbance_V - (pl.K1 * X[..., 0] + pl.D1 * X[..., 2])
        u2 = Kp2 * (X[..., 0] - X[..., 1]) + D2 * (X[..., 2] - X[..., 3])
        if np.ndim(u1) == 0:
            return float(abs(u1)), float(abs(u2))
        return np.abs(u1), np.abs(u2)

    def _held(self, fI, fk, fg):
        """The held mechanics at a corner's factors, made once: only the gains change
        between checks."""
        key = (fI, fk, fg, self.dynamics)
        mech = self._mechanics.get(key)
        if mech is None:
            g = self.params.gain
            mech = self._mechanics[key] = _held_mechanics(
                self.params, k_rod=self.k_rod * fk, d2=self.d2, I2=self.I2 * fI, gain=g * fg,
                dynamics=self.dynamics)
        return mech

    def _evaluate(self, Kp2, D2):
        """Each constraint's margin (>= 0 admitted; arrays broadcast) and the details:
        the worst k_eff, decay rate and its corner, the DAC peaks."""
        Kp2, D2 = np.broadcast_arrays(np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float))
        finite = np.isfinite(Kp2) & np.isfinite(D2) & (D2 >= 0)
        kp, d = np.where(finite, Kp2, 0.0), np.where(finite, D2, 0.0)
        g, fs = self.params.gain, float(self.params.ebox.sample_rate)
        k_eff = np.full(kp.shape, np.inf)
        sigma = np.full(kp.shape, np.inf)
        worst = np.zeros(kp.shape, dtype=int)
        corners = self.uncertainty.corners()
        pl = self.params.payload
        rates = [None] * len(corners)
        for dl in sorted({c[3] for c in corners}):
            # the corners of one delay, their loops stacked: one batched eigenvalue call
            group = [n for n, c in enumerate(corners) if c[3] == dl]
            mechs = [self._held(*corners[n][:3]) for n in group]
            lead = (len(group),) + (1,) * kp.ndim
            nm = mechs[0][0].shape[0]
            Ad = np.stack([m[0] for m in mechs]).reshape(lead + (nm, nm))
            Bd = np.stack([m[1] for m in mechs]).reshape(lead + (nm, 2))
            M = _close_loop((Ad, Bd, mechs[0][2]), np.broadcast_to(kp, lead[:1] + kp.shape),
                            np.broadcast_to(d, lead[:1] + d.shape), pl.K1, pl.D1, fs,
                            self.delay + dl)
            for n, s in zip(group, decay_rate(M, fs)):
                rates[n] = s
        for n, (fI, fk, fg, dl) in enumerate(corners):
            k_eff = np.minimum(k_eff, self.k_rod * fk + kp * g * fg)
            s = rates[n]
            worst = np.where(s < sigma, n, worst)
            sigma = np.minimum(sigma, s)
        u1, u2 = self.dac_peaks(kp, d)
        cap = self.current_margin * self.dac_limit
        k_nominal = self.k_rod + kp * g
        margins = {"stiffness": np.minimum(k_nominal - self.k_min, k_eff) / self.k_tuned,
                   "sampled-loop": sigma / self.min_decay_rate - 1.0,
                   "current": 1.0 - np.maximum(u1, u2) / cap}
        for k in margins:
            margins[k] = np.where(finite, margins[k], -np.inf)
        return margins, {"k_eff": k_nominal, "k_worst": k_eff, "sigma": sigma, "corner": worst, "u1": u1, "u2": u2,
                         "cap": cap, "corners": corners}

    def margins(self, point: "Point") -> dict:
        """Each constraint's margin at `point` (>= 0: admitted) by name (:data:`CONSTRAINTS`):
        stiffness as a share of the tuned stiffness, the decay rate's over the least
        admitted minus 1, the current's share of its cap left."""
        m, _ = self._evaluate(point.Kp2, point.D2)
        return {k: float(v) for k, v in m.items()}

    def safe(self, Kp2, D2) -> np.ndarray:
        """Which sets (arrays broadcast) pass :meth:`check`, all at once.

        A query repeated on the same safety (the prior tuner's grid of candidates, once
        per tuning) is answered from a memo of the last :data:`SAFE_MEMO` queries."""
        Kp2, D2 = np.broadcast_arrays(np.asarray(Kp2, dtype=float), np.asarray(D2, dtype=float))
        key = (self._settings(), Kp2.shape, Kp2.tobytes(), D2.tobytes())
        hit = self._safe_memo.pop(key, None)
        if hit is None:
            m, _ = self._evaluate(Kp2, D2)
            hit = (m["stiffness"] >= 0) & (m["sampled-loop"] >= 0) & (m["current"] >= 0)
            if len(self._safe_memo) >= SAFE_MEMO:
                self._safe_memo.pop(next(iter(self._safe_memo)))
        self._safe_memo[key] = hit  # the most recent last
        return hit.copy()

    def _settings(self) -> tuple:
        """What the checks depend on besides the gains (so that a setting changed after
        construction is not answered from the memo)."""
        return (id(self.params), self.freq, self.k_rod, self.d2, self.I2, self.disturbance_V,
                self.stiffness_margin, self.current_margin, self.decay_time, self.decay,
                self.delay, self.uncertainty, self.dac_limit, self.k_tuned, self.k_min,
                self.dynamics)

    def violated(self, point: "Point") -> str:
        """The name of the first constraint `point` violates, or ''."""
        m = self.margins(point)
        return next((k for k in CONSTRAINTS if not m[k] >= 0), "")

    def check(self, point: "Point") -> str:
        """'' if `point` may be commanded, else why not."""
        Kp2, D2 = point.Kp2, point.D2
        if not (math.isfinite(Kp2) and math.isfinite(D2)):
            return f"not finite: Kp2 = {Kp2!r}, D2 = {D2!r}"
        if D2 < 0:
            return f"D2 = {D2:.4g} V s/rad is negative (negative damping)"
        m, x = self._evaluate(Kp2, D2)
        box = "" if len(x["corners"]) == 1 else " (the worst corner of the model's uncertainty)"
        g = self.params.gain
        if not m["stiffness"] >= 0:
            k_eff, k_worst = float(x["k_eff"]), float(x["k_worst"])
            if k_eff >= self.k_min:
                return (f"effective stiffness {k_worst:.4g} N m/rad{box} at Kp2 = {Kp2:.4g} "
                        f"V/rad is negative: the TMD mass would be statically unstable")
            return (f"effective stiffness {k_eff:.4g} N m/rad at Kp2 = {Kp2:.4g} V/rad is "
                    f"below the margin {self.k_min:.4g} ({self.stiffness_margin:g} I2 w^2; Kp2 "
                    f"must stay above {(self.k_min - self.k_rod) / g:.4g} V/rad)")
        if not m["sampled-loop"] >= 0:
            fI, fk, fg, dl = x["corners"][int(x["corner"])]
            sigma = float(x["sigma"])
            where = "" if len(x["corners"]) == 1 else (
                f" with I2 x{fI:g}, k_rod x{fk:g}, gain x{fg:g} and {self.delay + dl} samples "
                f"of delay")
            state = ("unstable" if sigma <= 0 else
                     f"too slow: a transient decays to {self.decay:.0%} in "
                     f"{math.log(1 / self.decay) / sigma:.3g} s")
            return (f"the sampled closed loop (delay {self.delay}"
                    f"{', with the rig.toml dynamics' if self.dynamics else ''}) is {state} at Kp2 = "
                    f"{Kp2:.4g}, D2 = {D2:.4g}{where}; decay rate {sigma:.3g} 1/s against the "
                    f"least {self.min_decay_rate:.3g} 1/s (to {self.decay:.0%} within "
                    f"{self.decay_time:g} s)")
        if not m["current"] >= 0:
            cap = x["cap"]
            return (f"the amplifiers would saturate at Kp2 = {Kp2:.4g}, D2 = {D2:.4g}: DAC peaks "
                    f"{float(x['u1']):.3g} V and {float(x['u2']):.3g} V against {cap:.3g} V "
                    f"({self.current_margin:g} of {self.dac_limit:.3g} V, the drive limit)")
        return ""
