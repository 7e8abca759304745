"""Position demand X_r: the built-in scenario profile (no ROS imports).

The controller takes its demand either from this profile (``demand.source:
internal``, deterministic, used by the scenarios of Section 4) or from an
external flight-control computer on ``/fcc/demand``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from actuation_core.params import Spec, non_negative, validate
from actuation_core.tables import check_table, table_value

__all__ = ["DEMAND_SPECS", "DemandProfile", "FCC_SPECS", "FCCDemand"]

DEMAND_SPECS = (
    Spec("demand.source", "-", "where the demand comes from: the built-in profile or the /fcc/demand topic",
         kind=str, choices=("internal", "topic"), default="internal"),
    Spec("demand.profile", "-", "built-in profile", kind=str, choices=("step", "none", "table"), default="step"),
    Spec("demand.amplitude", "m", "step size of the built-in profile (the paper: 30 mm)", low=-0.5, high=0.5,
         default=0.03),
    non_negative("demand.time", "s", "time of the step", default=0.0),
    Spec("demand.table.time", "s", "table profile: times from which each demand holds (increasing)", kind=list,
         low=0.0, default=()),
    Spec("demand.table.position", "m", "table profile: the demand from each time on (e.g. a recorded run's)",
         kind=list, low=-0.5, high=0.5, default=()),
)


@dataclass(frozen=True)
class DemandProfile:
    """``amplitude`` from ``time`` on (``step``), or zero (``none``)."""

    source: str = "internal"
    profile: str = "step"
    amplitude: float = 0.03
    time: float = 0.0
    table_time: tuple = ()
    table_position: tuple = ()

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "sync_controller") -> "DemandProfile":
        p = validate(DEMAND_SPECS, values, owner)
        out = cls(**{k.split(".", 1)[1].replace(".", "_"): v for k, v in p.items()})
        check_table(out.profile == "table", out.table_time, out.table_position, "demand.table", owner)
        return out

    def __call__(self, t: float) -> float:
        if self.profile == "table":
            return table_value(self.table_time, self.table_position, t)
        if self.profile == "none" or t < self.time:
            return 0.0
        return self.amplitude


FCC_SPECS = (
    Spec("demand.stroke_min", "m", "smallest accepted demand (retracted stroke end)", low=-1.0, high=1.0,
         default=-0.1),
    Spec("demand.stroke_max", "m", "largest accepted demand (extended stroke end)", low=-1.0, high=1.0,
         default=0.1),
    Spec("demand.max_rate", "m/s", "largest accepted rate of change between consecutive demands (by their stamps)",
         low=0.0, low_open=True, default=5.0),
    Spec("demand.timeout", "s", "FCC silent this long (simulated time): hold the last valid demand",
         low=0.0, low_open=True, default=0.1),
    Spec("demand.safe_timeout", "s", "FCC silent this long: move the demand to demand.safe_position",
         low=0.0, low_open=True, default=1.0),
    Spec("demand.safe_position", "m", "demand of the safe state (neutral surface)", low=-1.0, high=1.0,
         default=0.0),
)


class FCCDemand:
    """Validation and deadline monitoring of the demands of an external FCC.

    A demand is accepted when it is finite, within ``[stroke_min, stroke_max]``
    and changes from the last accepted one no faster than ``max_rate`` (by the
    senders' stamps, or by arrival time when the sender does not stamp).
    A rejected demand changes nothing: the last valid demand is held. If no
    valid demand arrives for ``timeout`` the last one is held and the state
    says so; after ``safe_timeout`` the demand goes to ``safe_position``.
    """

    WAITING, OK, HOLD, SAFE = "waiting", "ok", "hold", "safe"

    def __init__(self, values: Mapping[str, Any], owner: str = "sync_controller"):
        p = validate(FCC_SPECS, values, owner)
        self.lo, self.hi = p["demand.stroke_min"], p["demand.stroke_max"]
        if self.lo >= self.hi:
            from actuation_core.params import ParameterError  # noqa: PLC0415

            raise ParameterError(f"{owner}: parameter 'demand.stroke_min' = {self.lo} must be below "
                                 f"'demand.stroke_max' = {self.hi}")
        self.max_rate = p["demand.max_rate"]
        self.timeout, self.safe_timeout = p["demand.timeout"], p["demand.safe_timeout"]
        self.safe_position = p["demand.safe_position"]
        self.reset()

    def reset(self) -> None:
        self.value = 0.0
        self.last_stamp: float | None = None
        self.last_arrival: float | None = None
        self.accepted = 0
        self.rejected = 0
        self.last_rejection = ""

    def offer(self, position: float, stamp: float, now: float) -> str | None:
        """Offer a demand stamped ``stamp`` by its sender, arriving at simulated time ``now``.

        Returns ``None`` when accepted, else the reason it was rejected (naming the limit).
        """
        reason = None
        if not math.isfinite(position):
            reason = f"demand {position!r} is not finite"
        elif not self.lo <= position <= self.hi:
            reason = (f"demand {position:.6g} m is beyond the stroke [{self.lo:g}, {self.hi:g}] m "
                      f"(demand.stroke_min/max)")
        elif self.last_arrival is not None:
            dt = stamp - self.last_stamp if (stamp > 0 and self.last_stamp) else now - self.last_arrival
            rate = abs(position - self.value) / dt if dt > 0 else (math.inf if position != self.value else 0.0)
            if rate > self.max_rate:
                reason = (f"demand {position:.6g} m changes at {rate:.3g} m/s from {self.value:.6g} m, beyond "
                          f"demand.max_rate = {self.max_rate:g} m/s")
        if reason is not None:
            self.rejected += 1
            self.last_rejection = reason
            return reason
        self.value = position
        self.last_stamp = stamp if stamp > 0 else None
        self.last_arrival = now
        self.accepted += 1
        return None

    def state(self, now: float) -> str:
        """``waiting``, ``ok``, ``hold`` or ``safe`` at simulated time ``now``."""
        if self.last_arrival is None:
            return self.WAITING
        silent = now - self.last_arrival
        if silent > self.safe_timeout:
            return self.SAFE
        if silent > self.timeout:
            return self.HOLD
        return self.OK

    def demand(self, now: float) -> float:
        """The demand in force at ``now``."""
        return self.safe_position if self.state(now) == self.SAFE else self.value
