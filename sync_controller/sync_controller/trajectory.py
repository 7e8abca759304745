"""Trajectory generator of Sec. 3.1 (pure Python, no ROS imports).

The desired motion is the demand ``X_r`` through a second-order filter::

    X_tr / X_r = w_i^2 / (s^2 + 2 zeta_i w_i s + w_i^2)

discretised exactly for the demand held over each control period
(:func:`sync_controller.filters.second_order_zoh`), so ``X_tr``, ``dX_tr`` are
exact samples of the continuous response and ``ddX_tr`` is the continuous
acceleration at the sample.

Choice of ``w_i`` and ``zeta_i`` ("taken according to the dynamic
characteristics of the EHA", Sec. 3.1; derivation in docs/controller.md):
the EHA is the slower actuator. With the armature inductance neglected
(Eq. 3) its voltage-to-rod-velocity dynamics are a first-order lag with the
mechanical pole ``p_m = B_me / J_m`` (98.6 rad/s for Table 5; the 37 Hz
hydraulic mode lies well above the trajectory's band). A reference model a
decade below the actuator pole keeps the motor lag negligible against the
trajectory (``w_i = p_m / 10 = 9.86 rad/s``) and ``zeta_i = 1`` is the fastest
response without overshoot, so neither actuator has to reverse. For the
paper's 30 mm step this asks the EHA feed-forward for at most about 270 V of
the 540 V available (inertia, damping and load-pressure terms together), and
the trajectory settles to 0.06 % of the step by 1 s, when the air load starts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from actuation_core.params import Spec, non_negative, positive, validate
from eha_plant.model import EHAParams
from sync_controller.filters import second_order_zoh

__all__ = ["TRAJECTORY_SPECS", "TrajectorySample", "TrajectoryGenerator", "eha_reference_frequency",
           "trajectory_parameters"]

TRAJECTORY_SPECS: tuple[Spec, ...] = (
    non_negative("trajectory.frequency", "rad/s",
                 "reference frequency w_i of the trajectory; 0 derives it from the EHA as "
                 "B_me / (trajectory.pole_ratio * J_m) (Sec. 3.1: taken from the EHA's dynamics)",
                 default=0.0, high=1e5),
    positive("trajectory.pole_ratio", "-",
             "ratio of the EHA's mechanical pole B_me/J_m to w_i when w_i is derived: a reference model a "
             "decade slower than the actuator keeps the motor lag negligible", default=10.0),
    positive("trajectory.damping", "-",
             "reference damping factor zeta_i; 1 = critically damped, the fastest response without overshoot "
             "(no actuator reversal)", default=1.0),
)


def eha_reference_frequency(eha: EHAParams, pole_ratio: float = 10.0) -> float:
    """``w_i = B_me / (pole_ratio J_m)`` [rad/s]: a decade (by default) below the EHA's mechanical pole."""
    if not pole_ratio > 0:
        raise ValueError(f"pole_ratio = {pole_ratio!r} must be positive")
    return eha.B_me / (pole_ratio * eha.J_m)


def trajectory_parameters(values: Mapping[str, Any], eha: EHAParams) -> tuple[float, float]:
    """``(w_i, zeta_i)`` from validated ``trajectory.*`` values and the nominal EHA."""
    p = validate(TRAJECTORY_SPECS, values, "sync_controller")
    w = p["trajectory.frequency"] or eha_reference_frequency(eha, p["trajectory.pole_ratio"])
    return w, p["trajectory.damping"]


@dataclass(frozen=True)
class TrajectorySample:
    """Reference at ``t_k`` and its means over the control period ``[t_k, t_k + dt)``.

    ``mean_velocity = (X_tr[k+1] - X_tr[k]) / dt`` is exact (the demand is held
    over the period), and is what a velocity command held over the period must
    deliver for the position to land on ``X_tr[k+1]``; likewise
    ``mean_acceleration = (dX_tr[k+1] - dX_tr[k]) / dt``.
    """

    position: float
    velocity: float
    acceleration: float
    mean_velocity: float
    mean_acceleration: float


class TrajectoryGenerator:
    """Discrete second-order reference generator (exact ZOH of the continuous filter).

    Parameters
    ----------
    omega : float
        Reference frequency w_i [rad/s].
    zeta : float
        Reference damping factor zeta_i.
    dt : float
        Control period [s].
    """

    def __init__(self, omega: float, zeta: float, dt: float):
        self.omega, self.zeta, self.dt = float(omega), float(zeta), float(dt)
        phi, gamma = second_order_zoh(omega, zeta, dt)
        (self._p00, self._p01), (self._p10, self._p11) = phi.tolist()
        self._g0, self._g1 = gamma.tolist()
        self._w2 = self.omega ** 2
        self._2zw = 2.0 * self.zeta * self.omega
        self._inv_dt = 1.0 / self.dt
        self.position = 0.0
        self.velocity = 0.0

    def reset(self, position: float = 0.0, velocity: float = 0.0) -> None:
        """Start the trajectory from ``position`` [m] moving at ``velocity`` [m/s]."""
        self.position, self.velocity = float(position), float(velocity)

    def step(self, demand: float) -> TrajectorySample:
        """Reference at this sample for demand ``X_r`` (held over the period); then advance."""
        x, v = self.position, self.velocity
        a = self._w2 * (demand - x) - self._2zw * v
        x1 = self._p00 * x + self._p01 * v + self._g0 * demand
        v1 = self._p10 * x + self._p11 * v + self._g1 * demand
        self.position, self.velocity = x1, v1
        return TrajectorySample(x, v, a, (x1 - x) * self._inv_dt, (v1 - v) * self._inv_dt)
