"""Registry of the controllers the node and the monolithic run can select (no ROS imports)."""
from __future__ import annotations

from typing import Any, Mapping

from sync_controller.control import Controller, Limits, PIDBaseline

__all__ = ["CONTROLLERS", "make_controller", "controller_specs", "available_controllers"]

CONTROLLERS = ("pid", "integrated_fuzzy")


def controller_specs() -> tuple:
    """Parameter specs of every controller besides the PID's."""
    return ()


def make_controller(name: str, dt: float, values: Mapping[str, Any], limits: Limits, **models: Any) -> Controller:
    """Build controller ``name`` for control period ``dt`` [s] from validated parameter values.

    ``models`` are the nominal plant parameters a model-based controller needs (``ha``, ``eha``).
    """
    if name == "pid":
        return PIDBaseline(dt, values, limits)
    raise ValueError(f"controller {name!r} is not available yet; choose one of: pid")


def available_controllers() -> tuple[str, ...]:
    """The controllers that can be built in this installation."""
    out = []
    for name in CONTROLLERS:
        try:
            make_controller(name, 1e-3, {}, Limits())
        except ValueError:
            continue
        out.append(name)
    return tuple(out)
