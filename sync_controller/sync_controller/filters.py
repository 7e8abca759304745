"""Discrete second-order filters of the integrated controller (pure Python/NumPy, no ROS imports).

One continuous prototype serves three purposes::

    T(s) = K_f w^2 / (s^2 + 2 zeta w s + w^2)        (Eq. 13 of the paper)

* the output low-pass filters of the FFTC (Eq. 13: about 20 Hz on the HA
  current, 79 Hz on the EHA voltage), :class:`SecondOrderFilter`;
* the trajectory generator of Sec. 3.1 (:mod:`sync_controller.trajectory`);
* the state-variable filter that gives the feed-forward the load pressure and
  its first two derivatives, :class:`StateVariableFilter`.

All are discretised exactly for a zero-order-hold input (the controller's
input samples are held over the control period): with states
``z = (y, dy/dt)`` and ``dz/dt = A z + B u``, ``z[k+1] = Phi z[k] + Gamma u[k]``,
``Phi = exp(A dt)``, ``Gamma = int_0^dt exp(A s) ds B`` (Franklin, Powell &
Workman, *Digital Control of Dynamic Systems*, Sec. 4.3.3). The output at
sample ``k`` is ``y[k] = z[k][0]``: the sampled response of the continuous
filter to the held input, i.e. the ZOH equivalent
``H(z) = [1 0] (z I - Phi)^-1 Gamma``. The per-sample update is written out in
scalar arithmetic because NumPy's call overhead on 2x2 arrays would dominate
a 1 kHz loop.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

__all__ = ["second_order_zoh", "SecondOrderFilter", "StateVariableFilter"]


def second_order_zoh(omega: float, zeta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``w^2 / (s^2 + 2 zeta w s + w^2)`` with states ``(y, dy/dt)``.

    Parameters
    ----------
    omega : float
        Natural (cut-off) frequency w [rad/s], > 0.
    zeta : float
        Damping ratio, > 0.
    dt : float
        Sampling period [s], > 0.

    Returns
    -------
    Phi : ndarray, shape (2, 2)
    Gamma : ndarray, shape (2,)
    """
    for name, v in (("omega", omega), ("zeta", zeta), ("dt", dt)):
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"second-order filter: {name} = {v!r} must be a positive finite number")
    big = np.zeros((3, 3))
    big[0, 1] = 1.0
    big[1, 0] = -omega * omega
    big[1, 1] = -2.0 * zeta * omega
    big[1, 2] = omega * omega
    e = expm(big * dt)
    return e[:2, :2].copy(), e[:2, 2].copy()


class SecondOrderFilter:
    """Eq. (13): ``K_f w_c^2 / (s^2 + 2 zeta w_c s + w_c^2)``, exact ZOH discretisation.

    ``step(u)`` returns the output at the current sample (from the past inputs)
    and then advances the state with ``u`` held over the period. With
    ``zeta = 1/sqrt(2)`` the continuous filter is a Butterworth filter and
    ``w_c`` is its -3 dB frequency.

    Parameters
    ----------
    omega : float
        Cut-off frequency w_c [rad/s].
    zeta : float
        Damping ratio.
    dt : float
        Sampling period [s].
    gain : float
        Pass-band gain K_f (the paper: 1).
    """

    def __init__(self, omega: float, zeta: float, dt: float, gain: float = 1.0):
        if not math.isfinite(gain):
            raise ValueError(f"second-order filter: gain = {gain!r} must be finite")
        self.omega, self.zeta, self.dt, self.gain = float(omega), float(zeta), float(dt), float(gain)
        self.Phi, self.Gamma = second_order_zoh(omega, zeta, dt)
        (self._p00, self._p01), (self._p10, self._p11) = self.Phi.tolist()
        self._g0, self._g1 = (self.Gamma * self.gain).tolist()
        self.y = 0.0
        self.dy = 0.0

    def reset(self, output: float = 0.0) -> None:
        """Put the filter at rest with output ``output`` (the steady state for input ``output / K_f``)."""
        self.y, self.dy = float(output), 0.0

    def step(self, u: float) -> float:
        """Output at this sample; the state then advances with ``u`` held for one period."""
        y, dy = self.y, self.dy
        self.y = self._p00 * y + self._p01 * dy + self._g0 * u
        self.dy = self._p10 * y + self._p11 * dy + self._g1 * u
        return y

    def frequency_response(self, f: float | np.ndarray) -> np.ndarray:
        """Discrete transfer function ``H(e^{j 2 pi f dt})`` at frequencies ``f`` [Hz]."""
        f = np.atleast_1d(np.asarray(f, dtype=float))
        z = np.exp(2j * np.pi * f * self.dt)
        c = np.array([1.0, 0.0])
        g = self.Gamma * self.gain
        out = np.empty(f.shape, dtype=complex)
        for i, zi in enumerate(z):
            out[i] = c @ np.linalg.solve(zi * np.eye(2) - self.Phi, g)
        return out


class StateVariableFilter(SecondOrderFilter):
    """Filtered signal and its first two derivatives from one second-order filter (unit DC gain).

    ``step(u)`` returns ``(y, dy/dt, d2y/dt2)`` of the filtered signal
    ``y = F(s) u`` at the current sample, ``F(s) = w^2 / (s^2 + 2 zeta w s + w^2)``:
    ``y`` and ``dy/dt`` are the filter states (exact samples of the continuous
    filter driven by the held input), ``d2y/dt2 = w^2 (u - y) - 2 zeta w dy/dt``
    is the filter's own equation evaluated with the present input. The three
    are mutually consistent derivatives of one smooth signal, so ``s P`` and
    ``s^2 P`` in a feed-forward law become ``s F(s) P`` and ``s^2 F(s) P``:
    proper, with a known phase lag and no differencing noise.
    """

    def __init__(self, omega: float, zeta: float, dt: float):
        super().__init__(omega, zeta, dt, gain=1.0)
        self._w2 = self.omega * self.omega
        self._2zw = 2.0 * self.zeta * self.omega

    @property
    def lag(self) -> float:
        """Low-frequency time lag 2 zeta / w [s]: ``y ~ u(t - lag)`` for slow signals."""
        return self._2zw / self._w2

    def step(self, u: float) -> tuple[float, float, float]:  # type: ignore[override]
        y, dy = self.y, self.dy
        ddy = self._w2 * (u - y) - self._2zw * dy
        self.y = self._p00 * y + self._p01 * dy + self._g0 * u
        self.dy = self._p10 * y + self._p11 * dy + self._g1 * u
        return y, dy, ddy
