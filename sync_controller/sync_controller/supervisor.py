"""What sits around the control law: demand source, controller selection, operating mode (no ROS imports).

The same object runs inside the controller node and in the monolithic
reference, so mode changes and controller switches behave identically in both.

Operating modes:

- ``active_active``: both actuators follow their commands (the paper's A/A mode);
- ``ha_active``: the EHA is passive (damping mode: bypassed cylinder, command 0);
- ``eha_active``: the HA is passive.

A mode requested in the command of step k takes effect in the plant from step
k + 1 (the actuators have already sent their maps for step k; a mode valve
takes milliseconds to switch anyway). Switching is bumpless: at every change
of controller or of mode the newly active control law is aligned to the
commands actually applied, so the first new command continues the last one.

The fault monitor (:mod:`sync_controller.monitor`) runs first in every step; a detected actuator
fault switches to active/passive with the healthy actuator through :meth:`Supervisor.set_mode`,
in the same step, and is reported in the :class:`Decision`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

from sync_controller.control import Command, Controller, Limits, Measurement
from sync_controller.controllers import CONTROLLERS, make_controller
from sync_controller.demand import DemandProfile, FCCDemand
from sync_controller.monitor import Detection, Monitor

__all__ = ["MODES", "Supervisor", "Decision"]

MODES = ("active_active", "ha_active", "eha_active")


@dataclass(frozen=True)
class Decision:
    """What the supervisor decided for one control step."""

    command: Command
    measurement: Measurement   # with the demand in force
    ha_mode: str               # "active" or "damping", for the plant
    eha_mode: str
    detection: Detection | None = None   # an actuator fault the monitor found in this step


class Supervisor:
    """Demand, controller and mode management around a :class:`Controller`.

    Parameters
    ----------
    dt : float
        Control period [s].
    values : mapping
        Validated parameters (controller gains, limits, demand).
    controller : str
        Initial controller, one of :data:`CONTROLLERS`.
    """

    def __init__(self, dt: float, values: Mapping[str, Any], limits: Limits, controller: str,
                 demand: DemandProfile, fcc: FCCDemand | None = None, extra: Mapping[str, Any] | None = None):
        self.dt, self.values, self.limits = dt, values, limits
        self.extra = extra or {}
        self.demand_profile = demand
        self.fcc = fcc if demand.source == "topic" else None
        self.controller: Controller = self._build(controller)
        self.mode = "active_active"
        self.mode_since = 0.0
        self.mode_reason = "start"
        self._realign = False
        self.last: Command | None = None
        models = self.extra.get("ha"), self.extra.get("eha")
        self.monitor = Monitor(dt, values, *models) if all(models) else None
        self._plant_modes = ("active", "active")

    def _build(self, name: str) -> Controller:
        if name not in CONTROLLERS:
            raise ValueError(f"controller {name!r}: expected one of {', '.join(CONTROLLERS)}")
        return make_controller(name, self.dt, self.values, self.limits, **self.extra)

    # -- operator requests --------------------------------------------------------------------
    def select(self, name: str) -> str:
        """Switch to controller ``name`` (bumpless); returns a message, raises ValueError if refused."""
        if name == self.controller.name:
            return f"controller '{name}' already active"
        self.controller = self._build(name)
        self._realign = self.last is not None
        return f"controller '{name}' selected"

    def retune(self, values: Mapping[str, Any]) -> str:
        """New parameter values (gains) for the active controller, rebuilt and aligned (bumpless)."""
        self.values = values
        self.controller = self._build(self.controller.name)
        self._realign = self.last is not None
        return f"controller '{self.controller.name}' retuned"

    def set_mode(self, mode: str, t: float, reason: str = "operator") -> str:
        """Change the operating mode (bumpless); raises ValueError for an unknown mode."""
        if mode not in MODES:
            raise ValueError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
        if mode == self.mode:
            return f"mode '{mode}' already active"
        self.mode, self.mode_since, self.mode_reason = mode, t, reason
        self._realign = self.last is not None
        return f"mode '{mode}' from t = {t:.3f} s ({reason})"

    def reset(self) -> None:
        """Forget the run: integrators, filters, demand history; back to active/active."""
        self.controller.reset()
        if self.fcc is not None:
            self.fcc.reset()
        self.mode, self.mode_since, self.mode_reason = "active_active", 0.0, "start"
        self._realign = False
        self.last = None
        self._plant_modes = ("active", "active")
        if self.monitor is not None:
            self.monitor.reset()

    # -- the control step ---------------------------------------------------------------------
    def demand(self, t: float) -> float:
        """The demand in use at ``t``: the profile's, or the FCC's as the last step left it."""
        return self.fcc.output if self.fcc is not None else self.demand_profile(t)

    def step(self, m: Measurement) -> Decision:
        """Command for the period starting at ``m.t`` (``m.demand`` is ignored: the supervisor sets it).

        With an FCC, this is the one place its rate-limited demand advances (once per control step).
        """
        m = replace(m, demand=self.fcc.step(m.t) if self.fcc is not None else self.demand_profile(m.t))
        detection = self._monitor(m)
        if self._realign and self.last is not None:
            self.controller.align(m, self.last)
            self._realign = False
        c = self.controller.step(m)
        ha_mode = eha_mode = "active"
        if self.mode == "ha_active":
            c.eha_voltage, c.eha_feedforward, c.eha_feedback, c.eha_force_fighting = 0.0, 0.0, 0.0, 0.0
            eha_mode = "damping"
        elif self.mode == "eha_active":
            c.ha_current, c.ha_feedforward, c.ha_feedback, c.ha_force_fighting = 0.0, 0.0, 0.0, 0.0
            ha_mode = "damping"
        self.last = c
        self._plant_modes = (ha_mode, eha_mode)
        return Decision(command=c, measurement=m, ha_mode=ha_mode, eha_mode=eha_mode, detection=detection)

    def _monitor(self, m: Measurement) -> Detection | None:
        """Run the monitor on the step that ended at ``m.t``; on a detection go active/passive with the other."""
        if self.monitor is None:
            return None
        found = self.monitor.update(m, self.last, self._plant_modes,
                                    (self.mode != "eha_active", self.mode != "ha_active"))
        if found is None or not self.monitor.enabled:
            return None
        other = "eha" if found.actuator == "ha" else "ha"
        if self.mode == "active_active" and other not in self.monitor.detected:
            self.set_mode(f"{other}_active", m.t, f"monitor: {found.describe()}")
        return found
