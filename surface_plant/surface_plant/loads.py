"""Equivalent air-load profiles F_L(t) of Section 4 (no ROS imports).

All profiles are functions of simulation time in seconds returning newtons.
The load is held constant over each exchange step at its value at the step's
midpoint (:func:`step_value`), the same in the monolithic and distributed runs,
so that the edges of the square wave never fall ambiguously on a step boundary.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from actuation_core.params import MAX_SIM_TIME, Spec, non_negative, validate
from actuation_core.tables import check_table, table_value

__all__ = ["LOAD_SPECS", "LoadProfile", "PROFILES"]


PROFILES = ("none", "constant", "square", "sine", "table")

LOAD_SPECS = (
    Spec("load.profile", "-", "air-load profile", kind=str, choices=PROFILES, default="none"),
    Spec("load.amplitude", "N", "amplitude of the square/sine wave, value of the constant load",
         low=-1e6, high=1e6, default=15000.0),
    Spec("load.period", "s", "period of the square/sine wave", low=0.0, low_open=True, high=1e3, default=2.0),
    non_negative("load.start", "s", "time the load starts acting", default=1.0, high=MAX_SIM_TIME),
    non_negative("load.stop", "s", "time the load stops acting (0: never)", default=0.0, high=MAX_SIM_TIME),
    Spec("load.duty", "-", "fraction of the square-wave period the load is on", low=0.0, high=1.0, default=0.5),
    Spec("load.table.time", "s", "table profile: times from which each value holds (increasing)", kind=list,
         low=0.0, high=MAX_SIM_TIME, default=()),
    Spec("load.table.force", "N", "table profile: the load from each time on (e.g. recorded /surface/load)",
         kind=list, low=-1e6, high=1e6, default=()),
)


@dataclass(frozen=True)
class LoadProfile:
    """An air-load profile.

    ``square``: ``amplitude`` during the first ``duty`` of each ``period``
    counted from ``start`` (the paper: 15 kN, 2 s, 1 s delay, 50 %, 1 s to 5 s).
    ``sine``: ``amplitude * sin(2 pi (t - start) / period)`` from ``start``.
    ``constant``: ``amplitude`` from ``start``. ``none``: zero.
    """

    profile: str = "none"
    amplitude: float = 15000.0
    period: float = 2.0
    start: float = 1.0
    stop: float = 0.0
    duty: float = 0.5
    table_time: tuple = ()
    table_force: tuple = ()

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "surface_plant") -> "LoadProfile":
        p = validate(LOAD_SPECS, values, owner)
        out = cls(**{k.split(".", 1)[1].replace(".", "_"): v for k, v in p.items()})
        check_table(out.profile == "table", out.table_time, out.table_force, "load.table", owner)
        return out

    def __call__(self, t: float) -> float:
        if self.profile == "table":
            return table_value(self.table_time, self.table_force, t)
        if self.profile == "none" or t < self.start or (self.stop > 0.0 and t >= self.stop):
            return 0.0
        tau = t - self.start
        if self.profile == "constant":
            return self.amplitude
        if self.profile == "square":
            return self.amplitude if (tau % self.period) < self.duty * self.period else 0.0
        return self.amplitude * math.sin(2.0 * math.pi * tau / self.period)

    def step_value(self, t0: float, dt: float) -> float:
        """Load held over the step [t0, t0 + dt]: its value at the midpoint."""
        return self(t0 + 0.5 * dt)
