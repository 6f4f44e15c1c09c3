"""The virtual PATO rig: the E-box's other side, simulated.

The rig's mechanics (two inertias on the rod, the payload and TMD motors) and
its sensors are one linear system, discretized exactly for the held DAC
outputs at the E-box rate. Around it sit the static non-idealities: the
amplifiers' current limit, the encoders' counts, the ADC's resolution and
noise, the DAC's resolution and a computation delay. Every one of them, and
every sensor dynamic, can be switched off (:class:`Nonidealities`).

Channels, as the E-box sees them:

- inputs: encoder 1 and 2 [rad], ADC 1 = the TMD motor's shunt voltage [V],
  ADC 2 = the force sensor [V];
- outputs: DAC 1 (payload amplifier), DAC 2 (TMD amplifier) [V].

The converters have the driver's scales (:mod:`tmd.ethercat`): the ADC
+-100000 counts for +-10 V, the DAC +-32767 counts, the encoders' counts per
revolution; a value the virtual rig reads or writes is a whole number of
counts, computed as the driver computes it.

Randomness: one seed gives independent streams (:func:`random_streams`) for
the excitation and for each noise source, so that the sensor noise is
independent of the excitation, as the H1 estimator assumes.

Configurations: ``"tmd"`` (tmd.toml), ``"pato"`` (pato.toml), ``"clamped"``
(the TMD configuration with the TMD mass held, for the static tests) and
``"payload"`` (the payload of payload.toml alone, 2.2).

- :class:`VirtualRig` -- the linear mechanics and sensors, exactly discretized, with the
  static non-idealities: an E-box backend;
- :class:`Nonidealities` -- which of the real rig's imperfections the virtual rig has
  (all on by default);
- :data:`CONFIGS` -- the configurations a :class:`VirtualRig` simulates;
- :func:`random_streams` -- the independent random streams of one seed;
- :data:`STREAMS` -- their names, in the order they are spawned.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._jit import njit
from .ebox.image import ADC_FULL_SCALE, DAC_FULL_SCALE
from .errors import InputError
from .params import RigParams
from .simulate import discretize

__all__ = ["Nonidealities", "VirtualRig", "CONFIGS", "STREAMS", "random_streams"]

#: The configurations a :class:`VirtualRig` simulates (see the module's text).
CONFIGS = ("tmd", "pato", "clamped", "payload")

#: The random streams one seed gives, in the order of SeedSequence(seed).spawn.
STREAMS = ("excitation", "shunt_noise", "force_noise")


def random_streams(seed: int) -> dict:
    """Independent random streams for the excitation and each noise source.

    Parameters
    ----------
    seed : int

    Returns
    -------
    dict
        :data:`STREAMS` -> :class:`numpy.random.SeedSequence`, the children of
        ``SeedSequence(seed).spawn(len(STREAMS))``; each seeds its own
        ``numpy.random.default_rng``.
    """
    return dict(zip(STREAMS, np.random.SeedSequence(int(seed)).spawn(len(STREAMS))))


@dataclasses.dataclass(frozen=True)
class Nonidealities:
    """Which of the real rig's imperfections the virtual rig has (all on by default)."""

    delay: bool = True  # one sample of computation delay
    encoder_quantization: bool = True  # counts per revolution (rig.toml)
    current_saturation: bool = True  # the amplifiers' current limit
    adc: bool = True  # ADC counts (the driver's scale) and sensor noise
    dac_quantization: bool = True  # 16-bit DAC (the driver's scale)
    force_sensor_dynamics: bool = True  # 1 Hz AC coupling, ~500 Hz bearing resonance
    encoder_resonance: bool = True  # ~900 Hz encoder decoupling
    actuator_zero: bool = True  # the ~250 Hz zero of 2.2.4
    internal_damping: bool = True  # the rod's d2

    @classmethod
    def none(cls) -> "Nonidealities":
        return cls(**{f.name: False for f in dataclasses.fields(cls)})

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class VirtualRig:
    """Linear mechanics and sensors, exactly discretized, with static non-idealities.

    Parameters
    ----------
    params : RigParams
    config : {"tmd", "pato", "clamped"}
    nonideal : Nonidealities, optional
    seed : int
        Seeds the sensor noise: each source draws from its own stream of
        :func:`random_streams`, independent of the excitation's stream of the
        same seed. The same seed and settings give the same run.
    """

    def __init__(self, params: RigParams, config: str = "tmd",
                 nonideal: Nonidealities | None = None, seed: int = 0, *, force_on: int = 2,
                 static_force_sensor: bool = False):
        if config not in CONFIGS:
            raise InputError(f"unknown configuration {config!r}; expected one of "
                             f"{', '.join(CONFIGS)}")
        if force_on not in (1, 2):
            raise InputError(f"the force sensor measures motor 1 or 2, got {force_on!r}")
        self.params, self.config, self.seed = params, config, int(seed)
        self.force_on, self.static_force_sensor = force_on, static_force_sensor
        self.nonideal = nonideal or Nonidealities()
        self.sample_rate = float(params.ebox.sample_rate)
        self._build()

    # -- the linear part -------------------------------------------------------------
    def _build(self) -> None:
        p, a, r, ni = self.params, self.params.actuators, self.params.rig, self.nonideal
        mech = p.pato if self.config == "pato" else p.tmd
        I1, I2, k_rod = mech.I1, mech.I2, mech.k_rod
        d2 = mech.d2 if ni.internal_damping else 0.0
        if self.config == "payload":  # the payload alone (2.2): no rod, no TMD mass
            I1, k_rod, d2 = p.payload.I1, 0.0, 0.0
        # states: th1 th2 w1 w2 | act1 act2 | enc1 p,v | enc2 p,v | bearing p,v | ac
        n = 13
        A = np.zeros((n, n))
        B = np.zeros((n, 2))  # inputs: the two motor currents [A]
        A[0, 2] = A[1, 3] = 1.0
        A[2, 0], A[2, 1], A[2, 2], A[2, 3] = -k_rod / I1, k_rod / I1, -d2 / I1, d2 / I1
        A[3, 0], A[3, 1], A[3, 2], A[3, 3] = k_rod / I2, -k_rod / I2, d2 / I2, -d2 / I2
        if self.config in ("clamped", "payload"):
            A[1, :] = A[3, :] = 0.0  # the TMD mass is held (or absent)
        # motor torques Ke * L(s) i, L = (1 + s/wz)/(1 + s/wp): y = g i + (1 - g) a, a' = wp (i - a)
        torque_rows = []
        for j, (row, act) in enumerate(((2, 4), (3, 5))):
            inertia = I1 if j == 0 else I2
            if ni.actuator_zero and j == 0:  # seen in the payload's process sensitivity
                wz = 2 * np.pi * r.actuator_zero
                wp = 4 * wz
                g = wp / wz
                A[act, act] = -wp
                B[act, j] = wp
                direct, via_state = g, 1.0 - g
            else:
                direct, via_state = 1.0, 0.0
            if not (self.config in ("clamped", "payload") and j == 1):
                B[row, j] += a.Ke * direct / inertia
                A[row, act] += a.Ke * via_state / inertia
            torque_rows.append((direct, act, via_state))
        # encoders: a resonant low-pass on each angle
        C = np.zeros((4, n))
        D = np.zeros((4, 2))
        for k, (th, pv) in enumerate(((0, 6), (1, 8))):
            if ni.encoder_resonance:
                we, ze = 2 * np.pi * r.encoder_resonance, r.encoder_damping
                A[pv, pv + 1] = 1.0
                A[pv + 1, th] += we**2
                A[pv + 1, pv] = -we**2
                A[pv + 1, pv + 1] = -2 * ze * we
                C[k, pv] = 1.0
            else:
                C[k, th] = 1.0
        # shunt: R * i2, measured with the current present at the sample
        D[2, 1] = a.shunt
        # force sensor: a motor's torque / radius, through the bearing resonance and the
        # AC coupling, in volts
        motor = self.force_on - 1
        direct, act, via_state = torque_rows[motor]
        scale = a.Ke / r.force_radius / a.force_sensitivity
        if ni.force_sensor_dynamics and not self.static_force_sensor:
            wb, zb, wc = 2 * np.pi * r.bearing_resonance, r.bearing_damping, 2 * np.pi * r.force_ac_coupling
            A[10, 11] = 1.0
            A[11, 10] = -wb**2
            A[11, 11] = -2 * zb * wb
            A[11, act] += wb**2 * scale * via_state
            B[11, motor] += wb**2 * scale * direct
            A[12, 10] = wc  # h' = wc (q - h); output q - h
            A[12, 12] = -wc
            C[3, 10], C[3, 12] = 1.0, -1.0
        else:
            C[3, act] = scale * via_state
            D[3, motor] = scale * direct
        self.A, self.B, self.C, self.D = A, B, C, D
        Ad, Bd = discretize(A, B, 1.0 / self.sample_rate)
        self.Ad, self.Bd = np.ascontiguousarray(Ad), np.ascontiguousarray(Bd)

    # -- runs -------------------------------------------------------------------------
    def _static(self):
        p, r, a, ni = self.params, self.params.rig, self.params.actuators, self.nonideal
        e = p.ebox
        return dict(
            ampl=a.ampl,
            i_max=r.current_limit if ni.current_saturation else np.inf,
            dac_range=e.dac_range,
            dac_fs=float(DAC_FULL_SCALE) if ni.dac_quantization else 0.0,
            enc_cpr=float(r.encoder_counts) if ni.encoder_quantization else 0.0,
            adc_fs=float(ADC_FULL_SCALE) if ni.adc else 0.0,
            adc_range=e.adc_range,
            delay=1 if ni.delay else 0,
        )

    def noise(self, n: int) -> np.ndarray:
        """Sensor noise [V] of the two ADC channels for `n` samples.

        Gaussian, of the rms of rig.toml (shunt_noise, force_noise); each
        channel from its own stream of :func:`random_streams` (``n`` samples are
        the first ``n`` of any longer draw).
        """
        out = np.zeros((n, 2))
        if not self.nonideal.adc:
            return out
        streams = random_streams(self.seed)
        r = self.params.rig
        for j, (name, sigma) in enumerate((("shunt_noise", r.shunt_noise),
                                           ("force_noise", r.force_noise))):
            if sigma > 0:
                out[:, j] = np.random.default_rng(streams[name]).standard_normal(n) * sigma
        return out

    def run_linear(self, controller, excitation: np.ndarray, stop=None) -> dict:
        """Run a linear controller in closed loop (compiled; the fast path).

        Parameters
        ----------
        controller : tmd.ebox.LinearController
            ``u = Cc xc + Dc y + excitation``, ``xc+ = Ac xc + Bc y`` with
            y = [encoder 1, encoder 2, ADC 1, ADC 2].
        excitation : ndarray, shape (N, 2)
            Added to the controller's DAC outputs [V].
        stop : callable, optional
            Polled between chunks of :data:`CHUNK` samples (the compiled kernel
            cannot be interrupted inside; a signal waits for it): when it returns
            true, the run ends there, the outputs of its last sample at 0 V.

        Returns
        -------
        dict
            ``y`` (M, 4) measured inputs, ``dac`` (M, 2) outputs written [V],
            ``current`` (M, 2) motor currents [A]; M = N unless stopped.
        """
        exc = np.ascontiguousarray(excitation, dtype=float)
        if exc.ndim != 2 or exc.shape[1] != 2:
            raise InputError(f"excitation must have shape (N, 2), got {exc.shape}")
        Ac, Bc, Cc, Dc = controller.matrices(self.sample_rate)
        s = self._static()
        n = exc.shape[0]
        noise = self.noise(n)
        Y, U, I = np.empty((n, 4)), np.empty((n, 2)), np.empty((n, 2))
        state = (np.zeros(self.Ad.shape[0]), np.zeros(Ac.shape[0]), np.zeros(2), np.zeros(2))
        k = 0
        while k < n:
            if stop is not None and stop():
                break
            m = min(n, k + CHUNK)
            state = self._kernel(s, (Ac, Bc, Cc, Dc), exc, noise, k, m, state, Y, U, I)
            k = m
        if k < n:
            Y, U, I = Y[:k], U[:k], I[:k]
            if k:
                U[k - 1] = 0.0
        return {"y": Y, "dac": U, "current": I}

    # -- one sample at a time (any controller, live changes, faults) --------------------
    @property
    def delay_samples(self) -> int:
        """Samples from the controller's output to its acting on the rig (1, or 0 with
        the delay switched off)."""
        return 1 if self.nonideal.delay else 0

    def start(self, n_max: int) -> np.ndarray:
        """Reset to rest; returns the first measurement y_0."""
        self._x = np.zeros(self.A.shape[0])
        self._i = np.zeros(2)
        self._pending = np.zeros(2)
        self._k = 0
        self._noise = self.noise(n_max + 1)
        self._s = self._static()
        return self._measure()

    def _measure(self) -> np.ndarray:
        s = self._s
        return _measure(self._x, self._i, self.C, self.D, self._noise[self._k], s["enc_cpr"],
                        s["adc_fs"], s["adc_range"])

    def exchange(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Write the DAC outputs `u` [V]; advance one sample.

        Returns the DAC values written, the currents and the next measurement.
        """
        s = self._s
        dac = _dac(np.asarray(u, dtype=float), s["dac_range"], s["dac_fs"])
        applied = self._pending if s["delay"] else dac
        self._pending = dac
        self._i = _current(applied, s["ampl"], s["i_max"])
        self._x = self.Ad @ self._x + self.Bd @ self._i
        self._k += 1
        return dac, self._i.copy(), self._measure()

    def snapshot(self) -> tuple:
        """The state of a run between samples, for :meth:`restore`."""
        return self._x.copy(), self._i.copy(), self._pending.copy(), self._k

    def restore(self, state: tuple) -> None:
        x, i, pending, k = state
        self._x, self._i, self._pending, self._k = x.copy(), i.copy(), pending.copy(), k

    def run_span(self, controller, excitation: np.ndarray, k1: int, Y, U, I, commands,
                 states=None):
        """The samples from the present one to `k1` - 1 with `controller` held, compiled:
        what as many calls of ``exchange(controller(y) + excitation[k])`` give.

        For the loop's stretches in which a controller is its linear part alone
        (:meth:`tmd.ebox.EBox.run`); between :meth:`start` and the run's end, the
        rig's sample count equal to the loop's. Fills rows k..k1-1 of the
        measurements `Y`, the DAC outputs `U`, the currents `I` and the
        controller's own outputs `commands` (before the excitation), and, given
        `states`, its rows k0+1..k1 with the mechanical state after each sample;
        advances the controller's state; returns the measurement of sample `k1`.
        """
        state = (self._x, controller.state, self._i, self._pending)
        self._x, controller.state, self._i, self._pending = self._kernel(
            self._s, controller.matrices(self.sample_rate), excitation, self._noise, self._k,
            k1, state, Y, U, I, commands, states)
        self._k = k1
        return self._measure()

    def _kernel(self, s, matrices, exc, noise, k0, k1, state, Y, U, I, commands=None,
                states=None):
        """:func:`_run` with this rig's mechanics and static settings `s`
        (:meth:`_static`), the controller's `matrices` and the run's `state`
        (x, xc, i, pending); returns the state after sample k1 - 1."""
        return _run(self.Ad, self.Bd, self.C, self.D, *matrices, exc, noise, s["ampl"],
                    s["i_max"], s["dac_range"], s["dac_fs"], s["enc_cpr"], s["adc_fs"],
                    s["adc_range"], s["delay"], k0, k1, *state, Y, U, I,
                    _NO_ROWS if commands is None else commands,
                    _NO_ROWS if states is None else states)

    def safe_stop(self) -> None:
        """Both DACs to 0 V (and no pending output)."""
        self._pending = np.zeros(2)
        self._i = np.zeros(2)


# ------------------------------------------------------------- compiled kernels


@njit(cache=True)
def _quantize(v, full_scale, span):
    """`v` to the nearest of `full_scale` counts per `span`, and back as the driver
    computes it (counts / full_scale * span); unchanged if full_scale is 0."""
    if full_scale > 0.0:
        return np.floor(v / span * full_scale + 0.5) / full_scale * span
    return v


@njit(cache=True)
def _measure(x, i, C, D, noise, enc_cpr, adc_fs, adc_range):
    y = C @ x + D @ i
    out = np.empty(4)
    for k in range(2):
        if enc_cpr > 0.0:  # whole counts, as the driver converts them: c 2 pi / cpr
            out[k] = np.floor(y[k] / (2 * np.pi) * enc_cpr) * 2.0 * np.pi / enc_cpr
        else:
            out[k] = y[k]
    for k in range(2):
        v = y[2 + k] + noise[k]
        v = min(max(v, -adc_range), adc_range)
        out[2 + k] = _quantize(v, adc_fs, adc_range)
    return out


@njit(cache=True)
def _dac(u, dac_range, dac_fs):
    out = np.empty(2)
    for j in range(2):
        out[j] = _quantize(min(max(u[j], -dac_range), dac_range), dac_fs, dac_range)
    return out


@njit(cache=True)
def _current(dac, ampl, i_max):
    out = np.empty(2)
    for j in range(2):
        out[j] = min(max(ampl * dac[j], -i_max), i_max)
    return out


#: Samples the compiled loop runs between two polls of a stop request (2 s at 2048 Hz).
CHUNK = 4096


#: No rows: :func:`_run` keeps no controller outputs, or no states.
_NO_ROWS = np.empty((0, 2))


@njit(cache=True)
def _run(Ad, Bd, C, D, Ac, Bc, Cc, Dc, exc, noise, ampl, i_max, dac_range, dac_fs, enc_cpr,
         adc_fs, adc_range, delay, k0, k1, x, xc, i, pending, Y, U, I, commands, states):
    """Samples k0 to k1 - 1 into Y, U, I (and, unless they have no rows, the
    controller's outputs before the excitation into `commands`, the state after
    sample k into states[k + 1]), from the state (x, xc, i, pending); returns the
    state after them."""
    keep = commands.shape[0] > 0
    record = states.shape[0] > 0
    for k in range(k0, k1):
        y = _measure(x, i, C, D, noise[k], enc_cpr, adc_fs, adc_range)
        uc = Cc @ xc + Dc @ y
        if keep:
            commands[k] = uc
        u = uc + exc[k]
        xc = Ac @ xc + Bc @ y
        dac = _dac(u, dac_range, dac_fs)
        applied = pending if delay else dac
        pending = dac
        i = _current(applied, ampl, i_max)
        x = Ad @ x + Bd @ i
        if record:
            states[k + 1] = x
        Y[k] = y
        U[k] = dac
        I[k] = i
    return x, xc, i, pending
