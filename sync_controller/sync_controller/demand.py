"""Position demand X_r: the built-in scenario profile (no ROS imports).

The controller takes its demand either from this profile (``demand.source:
internal``, deterministic, used by the scenarios of Section 4) or from an
external flight-control computer on ``/fcc/demand``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from actuation_core.params import Spec, non_negative, validate

__all__ = ["DEMAND_SPECS", "DemandProfile"]

DEMAND_SPECS = (
    Spec("demand.source", "-", "where the demand comes from: the built-in profile or the /fcc/demand topic",
         kind=str, choices=("internal", "topic"), default="internal"),
    Spec("demand.profile", "-", "built-in profile", kind=str, choices=("step", "none"), default="step"),
    Spec("demand.amplitude", "m", "step size of the built-in profile (the paper: 30 mm)", low=-0.5, high=0.5,
         default=0.03),
    non_negative("demand.time", "s", "time of the step", default=0.0),
)


@dataclass(frozen=True)
class DemandProfile:
    """``amplitude`` from ``time`` on (``step``), or zero (``none``)."""

    source: str = "internal"
    profile: str = "step"
    amplitude: float = 0.03
    time: float = 0.0

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "sync_controller") -> "DemandProfile":
        p = validate(DEMAND_SPECS, values, owner)
        return cls(**{k.split(".", 1)[1]: v for k, v in p.items()})

    def __call__(self, t: float) -> float:
        if self.profile == "none" or t < self.time:
            return 0.0
        return self.amplitude
