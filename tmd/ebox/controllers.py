"""Controllers of the loop: discrete state space from the measurements y =
[theta1, theta2, u_shunt, force] to the DAC outputs, and the thesis's PD and
lead-lag controllers built on it."""

from __future__ import annotations

import math
import threading

import numpy as np

from .errors import RigLimitError

__all__ = ["LinearController", "pd_controller", "leadlag_controller"]


class LinearController:
    """``u = Cc xc + Dc y``, ``xc+ = Ac xc + Bc y`` from y = [theta1, theta2, u_shunt,
    force] to u = [dac1, dac2].

    Built from named gains by a function ``build(gains, sample_rate) -> (Ac, Bc,
    Cc, Dc)``. Gains that are NaN or infinite are refused (:class:`RigLimitError`),
    and so are matrices that are not finite, on every path (the loop and the
    compiled one).

    Changing gains while the loop runs: :meth:`prepare` builds the matrices (in
    the caller's thread: a lead-lag's rebuild takes ~0.2 ms, up to ~12 ms, too
    long for a 488 us cycle) and :meth:`swap` puts them in by reference, in the
    loop, from the next sample; :meth:`set` does both at once in the caller's
    thread. The state is kept.
    """

    def __init__(self, build, **gains):
        self._build = build
        _check_gains(gains)
        self._gains = dict(gains)
        self._lock = threading.Lock()
        self._cache = None  # (sample_rate, gains, matrices)
        self._fs = None
        self.state = None

    @property
    def gains(self) -> dict:
        with self._lock:
            return dict(self._gains)

    def prepare(self, sample_rate: float | None = None, **gains) -> tuple:
        """The matrices for the present gains changed by `gains`, built here (not in
        the loop); hand the result to :meth:`swap`."""
        with self._lock:
            unknown = set(gains) - set(self._gains)
            merged = {**self._gains, **gains}
            fs = self._fs if sample_rate is None else float(sample_rate)
        if unknown:
            raise KeyError(f"unknown gains {sorted(unknown)}; this controller has "
                           f"{sorted(merged)}")
        _check_gains(gains)
        return (fs, merged, None if fs is None else self._matrices_for(merged, fs))

    def swap(self, prepared: tuple) -> None:
        """Use matrices from :meth:`prepare` from the next sample (a swap of references)."""
        with self._lock:
            fs, gains, mats = prepared
            self._gains = gains
            self._cache = None if mats is None else (fs, mats)

    def set(self, **gains) -> None:
        """Change gains while the loop runs (applies from the next sample); builds the
        matrices in the caller's thread."""
        self.swap(self.prepare(**gains))

    def _matrices_for(self, gains: dict, sample_rate: float):
        mats = tuple(np.ascontiguousarray(m, dtype=float) for m in self._build(gains, sample_rate))
        if not all(np.all(np.isfinite(m)) for m in mats):
            raise RigLimitError(f"the controller's matrices are not finite for the gains "
                                f"{gains} at {sample_rate:g} Hz")
        return mats

    def matrices(self, sample_rate: float):
        with self._lock:
            cache, gains = self._cache, self._gains
        if cache is None or cache[0] != sample_rate:
            mats = self._matrices_for(gains, sample_rate)
            with self._lock:
                if self._gains is gains:
                    self._cache = (sample_rate, mats)
            return mats
        return cache[1]

    def reset(self, sample_rate: float) -> None:
        self._fs = float(sample_rate)
        self.state = np.zeros(self.matrices(sample_rate)[0].shape[0])

    def skip(self, missed: int, y_before: np.ndarray, y_after: np.ndarray,
             sample_rate: float) -> None:
        """Advance the state over `missed` cycles that never ran (a stall), fed with
        the inputs interpolated between the samples either side of the gap: the next
        call's backward difference then spans one period of the real spacing, not
        the whole gap (a PD's D fs (y_after - y_before) would be `missed` + 1 times too
        large)."""
        Ac, Bc, _, _ = self.matrices(sample_rate)
        a, b = np.asarray(y_before, dtype=float), np.asarray(y_after, dtype=float)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            return
        for j in range(1, int(missed) + 1):
            self.state = Ac @ self.state + Bc @ (a + (b - a) * (j / (missed + 1)))

    def __call__(self, y: np.ndarray, sample_rate: float) -> np.ndarray:
        Ac, Bc, Cc, Dc = self.matrices(sample_rate)
        u = Cc @ self.state + Dc @ y
        self.state = Ac @ self.state + Bc @ y
        return u


def _check_gains(gains: dict) -> None:
    bad = {k: v for k, v in gains.items() if not (isinstance(v, (int, float, np.floating,
                                                                  np.integer))
                                                   and math.isfinite(float(v)))}
    if bad:
        raise RigLimitError("controller gains must be finite numbers, got "
                            + ", ".join(f"{k} = {v!r}" for k, v in bad.items()))


def _pd_build(g, fs):
    """Payload: dac1 = -(K1 th1 + D1 th1'); TMD: dac2 = Kp2 e + D2 e', e = th1 - th2.

    Derivatives by backward differences of the measured angles; the state is
    the previous sample of (th1, e).
    """
    K1, D1, Kp2, D2 = g["K1"], g["D1"], g["Kp2"], g["D2"]
    Ac = np.zeros((2, 2))
    Bc = np.array([[1.0, 0.0, 0.0, 0.0], [1.0, -1.0, 0.0, 0.0]])
    Cc = np.array([[D1 * fs, 0.0], [0.0, -D2 * fs]])
    Dc = np.array([[-(K1 + D1 * fs), 0.0, 0.0, 0.0],
                   [Kp2 + D2 * fs, -(Kp2 + D2 * fs), 0.0, 0.0]])
    return Ac, Bc, Cc, Dc


def pd_controller(K1=0.0, D1=0.0, Kp2=0.0, D2=0.0) -> LinearController:
    """The payload PD (K1 [V/rad], D1 [V s/rad]) and the TMD PD (Kp2, D2).

    The payload controller pushes theta1 back, as a spring k1 = K1 ampl Ke and
    damper d1 = D1 ampl Ke to ground (2.25, 2.26); the TMD controller acts on
    the relative angle through the TMD's grounded motor (Fig. 3.13).

    Parameters
    ----------
    K1, D1 : float, optional
        The payload PD's gains [V/rad], [V s/rad].
    Kp2, D2 : float, optional
        The TMD PD's gains on theta1 - theta2 [V/rad], [V s/rad].

    Returns
    -------
    LinearController
    """
    return LinearController(_pd_build, K1=K1, D1=D1, Kp2=Kp2, D2=D2)


def _leadlag_build(g, fs):
    """Payload lead-lag: dac1 = -C(z) theta1, C = K (wp/wz)(s + wz)/(s + wp) by Tustin
    (2.28); the TMD PD as in :func:`pd_controller`."""
    import scipy.signal

    wz, wp = 2 * np.pi * g["zero_hz"], 2 * np.pi * g["pole_hz"]
    K = g["K1"]
    num, den = [K * wp / wz, K * wp], [1.0, wp]
    a, b, c, d, _ = scipy.signal.cont2discrete(scipy.signal.tf2ss(num, den), 1 / fs,
                                               method="bilinear")
    Ap, Bp, Cp, Dp = _pd_build(dict(K1=0.0, D1=0.0, Kp2=g["Kp2"], D2=g["D2"]), fs)
    n = a.shape[0]
    Ac = np.zeros((n + 2, n + 2))
    Ac[:n, :n] = a
    Bc = np.zeros((n + 2, 4))
    Bc[:n, 0] = b[:, 0]
    Bc[n:, :] = Bp
    Cc = np.zeros((2, n + 2))
    Cc[0, :n] = -c[0]
    Cc[:, n:] = Cp
    Dc = Dp.copy()
    Dc[0, 0] = -d[0, 0]
    return Ac, Bc, Cc, Dc


def leadlag_controller(K1, zero_hz, pole_hz, Kp2=0.0, D2=0.0) -> LinearController:
    """The payload's lead-lag filter (2.28-2.29) in place of its PD, and the TMD PD.

    Parameters
    ----------
    K1 : float
        The filter's gain at 0 Hz [V/rad]: K of C = K (wp/wz)(s + wz)/(s + wp).
    zero_hz, pole_hz : float
        The filter's zero and pole [Hz].
    Kp2, D2 : float, optional
        The TMD PD's gains on theta1 - theta2 [V/rad], [V s/rad].

    Returns
    -------
    LinearController
    """
    return LinearController(_leadlag_build, K1=K1, zero_hz=zero_hz, pole_hz=pole_hz, Kp2=Kp2,
                            D2=D2)

