"""Discrete-time controller interface and the PID baseline (no ROS imports).

A controller is sampled once per control period ``dt``: it receives a
:class:`Measurement` taken at ``t_k`` and returns the :class:`Command` held
(zero-order hold) over ``[t_k, t_k + dt)``.

The PID baseline is the paper's comparison strategy: an independent position
loop per actuator on the demand ``X_r``, fed back from that actuator's own rod
position. Its default gains are the middle of the ranges the paper gives for
the FPTC (Sec. 3.2.2), which the paper says were found "by the simulation of
the conventional PI controller": HA ``Kp = 0.85 A/m``, ``Ki = 5.35 A/(m s)``;
EHA ``Kp = 9000 V/m``, ``Ki = 22000 V/(m s)``; no derivative action.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping, Protocol

from actuation_core.params import non_negative, positive, validate

__all__ = ["Measurement", "Command", "Controller", "PID", "PIDBaseline", "Limits", "PID_SPECS", "LIMIT_SPECS"]


@dataclass(frozen=True)
class Measurement:
    """Sampled plant outputs at ``t`` (SI units) and the demand in force then."""

    t: float
    demand: float
    ha_position: float
    ha_velocity: float
    ha_pressure: float
    ha_force: float
    eha_position: float
    eha_velocity: float
    eha_pressure: float
    eha_force: float
    surface_position: float
    surface_velocity: float
    # what the fault monitor also uses (NaN: not measured, the residual that needs it is not evaluated)
    ha_applied_current: float = math.nan   # the current the HA's valve applied over the step that ended [A]
    eha_motor_speed: float = math.nan      # [rad/s]
    eha_motor_current: float = math.nan    # armature current [A]

    @property
    def force_fighting(self) -> float:
        """e_f = F_h - F_e [N]."""
        return self.ha_force - self.eha_force


@dataclass
class Command:
    """Actuator commands for one control period and their components (for the record)."""

    ha_current: float = 0.0
    eha_voltage: float = 0.0
    reference_position: float = 0.0
    reference_velocity: float = 0.0
    reference_acceleration: float = 0.0
    ha_feedforward: float = 0.0
    ha_feedback: float = 0.0
    ha_force_fighting: float = 0.0
    eha_feedforward: float = 0.0
    eha_feedback: float = 0.0
    eha_force_fighting: float = 0.0
    ha_saturated: bool = False
    eha_saturated: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Controller(Protocol):
    """What the controller node and the monolithic run need of a controller."""

    name: str

    def step(self, m: Measurement) -> Command:
        """Command for the period starting at ``m.t``."""

    def reset(self) -> None:
        """Forget all internal state (integrators, filters, trajectory)."""

    def align(self, m: Measurement, previous: Command) -> None:
        """Set internal state so the next command continues ``previous`` (bumpless transfer)."""


LIMIT_SPECS = (
    positive("limits.servo_current", "A", "saturation of the HA servo-valve current |I_s|", default=0.1, high=10.0),
    positive("limits.motor_voltage", "V", "saturation of the EHA motor voltage |U_e|", default=540.0, high=1e4),
)


@dataclass(frozen=True)
class Limits:
    """Actuator command saturation, symmetric."""

    servo_current: float = 0.1
    motor_voltage: float = 540.0

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "sync_controller") -> "Limits":
        p = validate(LIMIT_SPECS, values, owner)
        return cls(servo_current=p["limits.servo_current"], motor_voltage=p["limits.motor_voltage"])


def compose(tr: Any, ha: tuple[float, float, float], eha: tuple[float, float, float], limits: Any) -> Command:
    """The command of an actuator pair from its parts, saturated, with the parts for the record.

    ``ha``: feed-forward, feedback and force-fighting current [A]; ``eha``: the same voltages [V], each
    summed in that order; ``tr`` the reference (position, velocity, acceleration); ``limits`` gives
    ``servo_current`` [A] and ``motor_voltage`` [V].
    """
    ih, ha_sat = saturate(ha[0] + ha[1] + ha[2], limits.servo_current)
    ue, eha_sat = saturate(eha[0] + eha[1] + eha[2], limits.motor_voltage)
    return Command(ih, ue, tr.position, tr.velocity, tr.acceleration, *ha, *eha, ha_sat, eha_sat)


def saturate(value: float, limit: float) -> tuple[float, bool]:
    """Clip ``value`` to ``[-limit, limit]``; also tell whether it was clipped."""
    if value > limit:
        return limit, True
    if value < -limit:
        return -limit, True
    return value, False


@dataclass
class PID:
    """Discrete PID with back-calculation-free conditional anti-windup.

    ``u = kp e + ki I + kd de/dt``; the integral advances by forward Euler and
    is frozen while the output is saturated in the direction of the error
    (conditional integration). The derivative acts on the error through a
    first-order filter of time constant ``tf``.
    """

    kp: float
    ki: float
    kd: float = 0.0
    tf: float = 1e-3
    integral: float = 0.0
    _last_error: float = field(default=math.nan, repr=False)
    _derivative: float = field(default=0.0, repr=False)

    def output(self, error: float, dt: float) -> float:
        """Unsaturated output for ``error`` (does not change the state)."""
        return self.kp * error + self.ki * self.integral + self.kd * self._next_derivative(error, dt)

    def _next_derivative(self, error: float, dt: float) -> float:
        if self.kd == 0.0 or math.isnan(self._last_error):
            return 0.0
        alpha = dt / (self.tf + dt)
        return self._derivative + alpha * ((error - self._last_error) / dt - self._derivative)

    def update(self, error: float, dt: float, saturated_sign: int = 0) -> None:
        """Advance the state after the output was applied; ``saturated_sign`` = sign of the clipping."""
        self._derivative = self._next_derivative(error, dt)
        self._last_error = error
        if saturated_sign == 0 or saturated_sign * error < 0:
            self.integral += error * dt

    def reset(self) -> None:
        self.integral, self._last_error, self._derivative = 0.0, math.nan, 0.0

    def align(self, error: float, target_output: float) -> None:
        """Choose the integral so the output for ``error`` equals ``target_output`` (bumpless)."""
        self._last_error, self._derivative = error, 0.0
        if self.ki != 0.0:
            self.integral = (target_output - self.kp * error) / self.ki


PID_SPECS = (
    non_negative("pid.ha.kp", "A/m", "HA proportional gain", default=0.85),
    non_negative("pid.ha.ki", "A/(m*s)", "HA integral gain", default=5.35),
    non_negative("pid.ha.kd", "A*s/m", "HA derivative gain", default=0.0),
    non_negative("pid.eha.kp", "V/m", "EHA proportional gain", default=9000.0),
    non_negative("pid.eha.ki", "V/(m*s)", "EHA integral gain", default=22000.0),
    non_negative("pid.eha.kd", "V*s/m", "EHA derivative gain", default=0.0),
    positive("pid.derivative_filter", "s", "time constant of the derivative filter", default=1e-3),
)


class PIDBaseline:
    """Independent PID position loop per actuator on the demand (the paper's baseline)."""

    name = "pid"

    def __init__(self, dt: float, values: Mapping[str, Any] | None = None, limits: Limits | None = None):
        p = validate(PID_SPECS, values or {}, "sync_controller")
        tf = p["pid.derivative_filter"]
        self.dt = dt
        self.limits = limits or Limits()
        self.ha = PID(p["pid.ha.kp"], p["pid.ha.ki"], p["pid.ha.kd"], tf)
        self.eha = PID(p["pid.eha.kp"], p["pid.eha.ki"], p["pid.eha.kd"], tf)

    def step(self, m: Measurement) -> Command:
        eh = m.demand - m.ha_position
        ee = m.demand - m.eha_position
        ih, ha_sat = saturate(self.ha.output(eh, self.dt), self.limits.servo_current)
        ue, eha_sat = saturate(self.eha.output(ee, self.dt), self.limits.motor_voltage)
        self.ha.update(eh, self.dt, int(math.copysign(1, ih)) if ha_sat else 0)
        self.eha.update(ee, self.dt, int(math.copysign(1, ue)) if eha_sat else 0)
        return Command(ha_current=ih, eha_voltage=ue, reference_position=m.demand,
                       ha_feedback=ih, eha_feedback=ue, ha_saturated=ha_sat, eha_saturated=eha_sat)

    def reset(self) -> None:
        self.ha.reset()
        self.eha.reset()

    def align(self, m: Measurement, previous: Command) -> None:
        self.ha.align(m.demand - m.ha_position, previous.ha_current)
        self.eha.align(m.demand - m.eha_position, previous.eha_voltage)
