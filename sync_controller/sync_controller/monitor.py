"""Model-based fault monitoring of both actuators, run by the Supervisor every control step (no ROS imports).

Each control step the monitor compares what each actuator did over the last step with what the
controller's nominal model of it (``ha.*`` / ``eha.*``) predicts from the measured state at the
step's start, the command applied over it and the measured surface motion (cubic Hermite between
the samples of position and velocity, :func:`actuation_core.lti.hermite_coefficients`). The
prediction is the exact discretisation of the model (:func:`actuation_core.lti.discretize_poly`),
so on the nominal plant the residuals are the interpolation error alone (about 1e-6 of their
thresholds). Three residuals, each expressed in the unit of the input a fault takes away:

* HA **flow** residual [A]: measured load pressure minus its prediction, as the servo current
  that would explain it. A supply-pressure loss (flow gain K_q lost) makes it about minus the
  commanded current.
* HA **valve** residual [A]: the current the valve applies (its spool opening over K_i,
  reported in ``ActuatorState.command``: the spool-position monitor of a servo valve) minus the
  commanded one. A jammed spool makes it the change of the command since the jam. A jam is
  invisible in motion and pressure until the command moves away from the stuck opening by more
  than the model uncertainty allows (with +-10 % plants about a quarter of the operating current,
  measured: see docs/monitoring.md), so the jam monitor is the valve residual.
* EHA **torque** residual [A]: measured motor speed minus its prediction from the measured
  armature current (the motor's torque equation), as the armature current that would explain it.
  A torque loss (K_m lost) makes it about minus the current. (From the voltage instead, the
  back-EMF, 98 % of the voltage at speed, would hide a torque loss behind the K_e uncertainty.)
  The current between two samples is not measured: continuous with the armature inductance
  (L_e / R_e = 14 ms), jumping with the voltage at the sample without it. The monitor assumes
  neither: the residual is the one nearest zero between the two (a plant with the inductance under
  a controller model without it gave false alarms at 5 ms otherwise).

The defaults are those ``monitor_thresholds`` derived (docs/monitoring.md: 200 plants within +-10 %, rounded
up to three digits; 0 false alarms in 2412 runs on 200 fresh plants).

Detection: a residual's mean over the last ``monitor.window`` evaluations exceeds
``monitor.<residual>.absolute + monitor.<residual>.relative * scale``, where ``scale`` is the mean
magnitude of the terms of the same equation (the command and the flows or torques the model
balances against it: what a relative error of the model's parameters scales with), for
``monitor.persistence`` evaluations in a row. Both thresholds come from healthy runs
(``monitor_thresholds``: every scenario and controller on the nominal plant for the absolute
part, a Monte Carlo of +-10 % plants for the relative one, each with a margin).

Isolation is by construction: each residual belongs to one actuator. On a detection the
Supervisor switches to active/passive with the healthy actuator through ``set_mode`` (bumpless),
and the detection is reported (the node publishes it on ``/faults``). An actuator is monitored
only while it is active in the plant; a step whose samples are not fresh (the same values as the
step before: a held sample) is not evaluated.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from actuation_core.lti import LinearModel, discretize_poly
from actuation_core.params import Spec, non_negative, validate
from eha_plant.model import EHAParams, eha_model
from ha_plant.model import HAParams, ha_model

__all__ = ["MONITOR_SPECS", "RESIDUALS", "Detection", "Monitor"]

#: residual -> (actuator, unit, what it detects)
RESIDUALS: dict[str, tuple[str, str, str]] = {
    "ha_flow": ("ha", "A", "supply_loss"),
    "ha_valve": ("ha", "A", "valve_jam"),
    "eha_torque": ("eha", "A", "torque_loss"),
}

MONITOR_SPECS: tuple[Spec, ...] = (
    Spec("monitor.enabled", "-", "model-based fault monitoring: a detected actuator fault switches to active/passive "
         "with the healthy actuator", kind=bool, default=True),
    Spec("monitor.window", "-", "control periods over which each residual and its scale are averaged", kind=int,
         low=1, high=1000, default=5),
    Spec("monitor.persistence", "-", "consecutive evaluations above the threshold that make a detection", kind=int,
         low=1, high=1000, default=3),
    non_negative("monitor.ha_flow.absolute", "A", "HA flow residual: absolute part of the threshold "
                 "(3 x its largest magnitude over the nominal runs)", default=1e-4),
    non_negative("monitor.ha_flow.relative", "-", "HA flow residual: part of the threshold relative to the scale "
                 "(1.5 x its largest ratio over the +-10 % Monte Carlo)", default=0.226),
    non_negative("monitor.ha_valve.absolute", "A", "HA valve residual: absolute part of the threshold (the spool "
                 "monitor's resolution; healthy runs give exactly 0)", default=5e-4),
    non_negative("monitor.ha_valve.relative", "-", "HA valve residual: part relative to the commanded current",
                 default=0.0),
    non_negative("monitor.eha_torque.absolute", "A", "EHA torque residual: absolute part of the threshold "
                 "(3 x its largest magnitude over the nominal runs)", default=0.951),
    non_negative("monitor.eha_torque.relative", "-", "EHA torque residual: part relative to the scale "
                 "(1.5 x its largest ratio over the +-10 % Monte Carlo)", default=0.178),
)


@dataclass(frozen=True)
class Detection:
    """A fault the monitor found: which actuator, by which residual, when."""

    t: float                 # detection time [s]: the step at which the Supervisor acts
    actuator: str            # "ha" or "eha"
    residual: str            # key of RESIDUALS
    kind: str                # the plant fault it points to, e.g. "valve_jam"
    value: float             # the averaged residual at detection [unit of the residual]
    threshold: float         # the threshold it exceeded
    first: float             # time the residual first exceeded the threshold in this run of exceedances [s]

    def describe(self) -> str:
        unit = RESIDUALS[self.residual][1]
        return (f"{self.actuator.upper()} {self.residual.split('_', 1)[1]} residual {self.value * 1e3:+.3f} m{unit} "
                f"beyond its threshold {self.threshold * 1e3:.3f} m{unit} since t = {self.first:.3f} s: "
                f"{self.kind} suspected")


class _Check:
    """Windowed mean and persistence of one residual against ``absolute + relative * scale``."""

    def __init__(self, absolute: float, relative: float, window: int, persistence: int):
        self.absolute, self.relative = absolute, relative
        self.window, self.persistence = window, persistence
        self.reset()

    def reset(self) -> None:
        self.r: deque[float] = deque(maxlen=self.window)
        self.s: deque[float] = deque(maxlen=self.window)
        self.count = 0
        self.first = math.nan

    def update(self, t: float, r: float, scale: float) -> tuple[bool, float, float, float]:
        """Add one evaluation; returns (detected, mean residual, mean scale, threshold)."""
        self.r.append(r)
        self.s.append(scale)
        mean = sum(self.r) / len(self.r)
        mean_scale = sum(self.s) / len(self.s)
        thr = self.absolute + self.relative * mean_scale
        if abs(mean) > thr:
            if self.count == 0:
                self.first = t
            self.count += 1
        else:
            self.count = 0
        return self.count >= self.persistence, mean, mean_scale, thr


def _rows(step, row: int) -> tuple[list[float], list[list[float]]]:
    """Coefficients of one state's prediction: over the start state, and per input over c_0..c_3."""
    return ([float(v) for v in step.Phi[row]], [[float(g[row, j]) for g in step.G] for j in range(step.G[0].shape[1])])


def _dot(a, b) -> float:
    return sum(x * y for x, y in zip(a, b))


class Monitor:
    """Residuals of both actuators against the nominal models; see the module docstring.

    Parameters
    ----------
    dt : float
        Control period [s].
    values : mapping
        Parameters (``monitor.*``; the others are ignored), validated with :data:`MONITOR_SPECS`.
    ha, eha : HAParams, EHAParams
        The controller's nominal models.
    """

    def __init__(self, dt: float, values: Mapping[str, Any], ha: HAParams, eha: EHAParams):
        p = validate(MONITOR_SPECS, {k: v for k, v in values.items() if k.startswith("monitor.")}, "sync_controller")
        self.enabled = p["monitor.enabled"]
        self.dt = dt
        self.checks = {k: _Check(p[f"monitor.{k}.absolute"], p[f"monitor.{k}.relative"], p["monitor.window"],
                                 p["monitor.persistence"]) for k in RESIDUALS}
        self.ha, self.eha = ha, eha
        # HA: load-pressure row of the exact step, inputs (servo current held, surface position cubic)
        ha_step = discretize_poly(ha_model(ha), dt, order=3)
        self._ha_phi, (self._ha_gi, self._ha_gx) = _rows(ha_step, 2)
        self._ha_gain = self._ha_gi[0]
        c = ha.cyl
        self._ha_terms = (c.A / (ha.K_q * ha.K_i), ha.K_ce / (ha.K_q * ha.K_i),
                          c.V / (4.0 * c.E) / (ha.K_q * ha.K_i) / dt)
        # EHA driven by its armature current: the motor's torque equation K_m i = J dw/dt + B_m w + V_p P
        full = eha_model(replace(eha, model_inductance=True))
        m = LinearModel(full.A[:4, :4], np.column_stack([full.A[:4, 4], full.B[:4, 1]]), np.eye(4), np.zeros((4, 2)),
                        full.states[:4], ("motor_current", "surface_position"), full.states[:4])
        eha_step = discretize_poly(m, dt, order=3)
        self._eha_phi, (self._eha_gi, self._eha_gx) = _rows(eha_step, 3)
        self._eha_gain = self._eha_gi[0]
        self._eha_terms = (eha.J_m / eha.K_m / dt, eha.B_m / eha.K_m, eha.V_p / eha.K_m)
        self.history: dict[str, list[float]] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the run (previous sample, commands, averaging, detections)."""
        for c in self.checks.values():
            c.reset()
        self._prev = None
        self._fresh = {"ha": False, "eha": False}  # the previous sample of each actuator was a new one
        self._modes: deque = deque(maxlen=2)      # plant modes decided in the last two steps
        self.detected: dict[str, Detection] = {}  # actuator -> its detection
        if self.history is not None:
            self.record()

    def record(self) -> None:
        """Keep every evaluation in :attr:`history` (threshold studies): time, and per residual what the check
        compared: the windowed mean of the residual (key), of its scale (``.scale``) and the threshold
        (``.threshold``); NaN where it was not evaluated (the window restarts after such a step)."""
        self.history = {"t": []}
        for k in RESIDUALS:
            self.history.update({f"{k}": [], f"{k}.scale": [], f"{k}.threshold": []})

    # -- one control step -------------------------------------------------------------------------
    def update(self, m, command, modes: tuple[str, str], watch: tuple[bool, bool] = (True, True)
               ) -> Detection | None:
        """Evaluate the step that ended at ``m.t``; ``command`` is the one applied over it, ``modes``
        the plant modes ("active"/"damping") decided with it (they act over the next step), ``watch``
        whether the HA and the EHA are still to be monitored (not when the operating mode has just made
        one passive, e.g. a lost node).

        Returns the first new detection, or None.
        """
        prev, self._prev = self._prev, m
        self._modes.append(modes)
        if prev is None:
            return None
        # a step is evaluated only between two new samples (after a held one the step before is unknown)
        fresh = {w: _fresh(prev, m, w) for w in ("ha", "eha")}
        ok = {w: fresh[w] and self._fresh[w] for w in fresh}
        self._fresh = fresh
        if command is None or len(self._modes) < 2:
            return None
        plant = self._modes[0]           # decided one step earlier: the modes over the step just ended
        h = self.dt
        hv0, hv1 = h * prev.surface_velocity, h * m.surface_velocity
        dx = m.surface_position - prev.surface_position
        xd = (prev.surface_position, hv0, 2.0 * (3.0 * dx - 2.0 * hv0 - hv1), 6.0 * (-2.0 * dx + hv0 + hv1))
        found: Detection | None = None
        rows: dict[str, tuple[float, float]] = {}
        if watch[0] and plant[0] == "active" and ok["ha"]:
            x0 = (prev.ha_position, prev.ha_velocity, prev.ha_pressure)
            u = command.ha_current
            pred = _dot(self._ha_phi, x0) + self._ha_gi[0] * u + _dot(self._ha_gx, xd)
            r = (m.ha_pressure - pred) / self._ha_gain
            ka, kc, kv = self._ha_terms
            scale = abs(u) + ka * abs(prev.ha_velocity + m.ha_velocity) * 0.5 \
                + kc * abs(prev.ha_pressure + m.ha_pressure) * 0.5 + kv * abs(m.ha_pressure - prev.ha_pressure)
            rows["ha_flow"] = (r, scale)
            applied = getattr(m, "ha_applied_current", math.nan)
            if math.isfinite(applied):
                rows["ha_valve"] = (applied - u, abs(u))
        i0, i1 = getattr(prev, "eha_motor_current", math.nan), getattr(m, "eha_motor_current", math.nan)
        w0 = getattr(prev, "eha_motor_speed", math.nan)
        if watch[1] and plant[1] == "active" and ok["eha"] and math.isfinite(i0 + i1 + w0):
            # The current between the samples is not measured: with the armature inductance (L_e / R_e = 14 ms)
            # it is continuous (linear between the samples), without it it jumps with the voltage at the sample
            # and then follows the speed (i = i_1 + K_e (w_1 - w) / R_e). Which one the plant does is not the
            # monitor's to assume: the residual is the one nearest zero between the two (0 if they differ in sign).
            x0 = (prev.eha_position, prev.eha_velocity, prev.eha_pressure, w0)
            free = _dot(self._eha_phi, x0) + _dot(self._eha_gx, xd)
            back = self.eha.K_e / self.eha.R_e * (m.eha_motor_speed - w0)
            r_cont = (m.eha_motor_speed - free - self._eha_gi[0] * i0 - self._eha_gi[1] * (i1 - i0)) / self._eha_gain
            r_jump = (m.eha_motor_speed - free - self._eha_gi[0] * (i1 + back) + self._eha_gi[1] * back) \
                / self._eha_gain
            r = 0.0 if r_cont * r_jump <= 0.0 else math.copysign(min(abs(r_cont), abs(r_jump)), r_cont)
            kj, kb, kp = self._eha_terms
            scale = abs(i0 + i1) * 0.5 + kj * abs(m.eha_motor_speed - w0) + kb * abs(w0 + m.eha_motor_speed) * 0.5 \
                + kp * abs(prev.eha_pressure + m.eha_pressure) * 0.5
            rows["eha_torque"] = (r, scale)
        hist = self.history
        if hist is not None:
            hist["t"].append(m.t)
        for key, check in self.checks.items():
            got = rows.get(key)
            if got is None:
                check.reset()
                if hist is not None:
                    for suffix in ("", ".scale", ".threshold"):
                        hist[key + suffix].append(math.nan)
                continue
            hit, mean, mean_scale, thr = check.update(m.t, *got)
            if hist is not None:
                hist[key].append(mean)
                hist[key + ".scale"].append(mean_scale)
                hist[key + ".threshold"].append(thr)
            who = RESIDUALS[key][0]
            if hit and who not in self.detected:
                d = Detection(m.t, who, key, RESIDUALS[key][2], mean, thr, check.first)
                self.detected[who] = d
                found = found or d
        return found


def _fresh(prev, m, who: str) -> bool:
    """False when the actuator's sample repeats the one before (a held sample carries no new information)."""
    return (getattr(prev, f"{who}_position") != getattr(m, f"{who}_position")
            or getattr(prev, f"{who}_velocity") != getattr(m, f"{who}_velocity")
            or getattr(prev, f"{who}_pressure") != getattr(m, f"{who}_pressure"))
