"""Plant faults of one actuator: what is injected, when, and how much remains (no ROS imports).

A plant fault starts with the first exchange step that begins at or after ``fault.time``
and lasts to the end of the run. What it does to the model is the actuator's own
(``ha_plant.model.with_fault``, ``eha_plant.model.with_fault``); the one fault that is not a
parameter change is :data:`VALVE_JAM`: the servo-valve spool stays where it was, so the
actuator keeps applying the command of the step before the fault, whatever it is sent.

The actuator nodes and the monolithic reference (:func:`actuation_bringup.monolithic.simulate`)
read the same parameters, so a faulty distributed run can be checked sample by sample.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from actuation_core.params import MAX_SIM_TIME, Spec, validate

__all__ = ["VALVE_JAM", "PlantFault", "fault_specs"]

VALVE_JAM = "valve_jam"


def fault_specs(faults: Mapping[str, str]) -> tuple[Spec, ...]:
    """Parameters ``fault.kind``, ``fault.time``, ``fault.factor`` of an actuator with plant faults ``faults``.

    ``faults`` maps each fault kind to what it does (it goes into the parameter's description).
    """
    help_ = ", ".join(f"{k} ({v})" for k, v in faults.items())
    return (
        Spec("fault.kind", "-", f"plant fault to inject: {help_}", kind=str, choices=("none", *faults),
             default="none"),
        Spec("fault.time", "s", "simulated time the fault starts", low=0.0, high=MAX_SIM_TIME, default=1.0),
        Spec("fault.factor", "-", "fraction of the faulty quantity that remains (0: total loss)", low=0.0, high=1.0,
             default=0.0),
    )


@dataclass(frozen=True)
class PlantFault:
    """One actuator's plant fault (``kind`` "none": no fault)."""

    kind: str = "none"
    time: float = 1.0     # start [s, simulated time]
    factor: float = 0.0   # fraction of the faulty quantity that remains

    @classmethod
    def from_values(cls, values: Mapping[str, Any], faults: Mapping[str, str], owner: str) -> "PlantFault":
        """Validated from the ``fault.*`` entries of a node's parameters (others are ignored)."""
        p = validate(fault_specs(faults), {k: v for k, v in values.items() if k.startswith("fault.")}, owner)
        return cls(p["fault.kind"], p["fault.time"], p["fault.factor"])

    @property
    def start_ns(self) -> int | None:
        """Start [ns], None without a fault."""
        return None if self.kind == "none" else round(self.time * 1e9)

    def due(self, t_ns: int) -> bool:
        """True if a step starting at ``t_ns`` is faulty."""
        s = self.start_ns
        return s is not None and t_ns >= s
