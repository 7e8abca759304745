"""Registry of the controllers the node and the monolithic run can select (no ROS imports)."""
from __future__ import annotations

from typing import Any, Mapping

from sync_controller.control import Controller, Limits, PIDBaseline

__all__ = ["CONTROLLERS", "make_controller", "controller_specs"]

CONTROLLERS = ("pid", "integrated_fuzzy", "robust")


def controller_specs() -> tuple:
    """Parameter specs of every controller besides the PID's."""
    from sync_controller.integrated import INTEGRATED_SPECS  # noqa: PLC0415
    from sync_controller.robust import ROBUST_SPECS  # noqa: PLC0415

    return INTEGRATED_SPECS + ROBUST_SPECS


def make_controller(name: str, dt: float, values: Mapping[str, Any], limits: Limits, **models: Any) -> Controller:
    """Build controller ``name`` for control period ``dt`` [s] from validated parameter values.

    ``models`` are the nominal plant parameters a model-based controller needs (``ha``, ``eha``).
    """
    if name == "pid":
        return PIDBaseline(dt, values, limits)
    if name == "integrated_fuzzy":
        from sync_controller.integrated import IntegratedFuzzy  # noqa: PLC0415

        return IntegratedFuzzy(dt, values, limits, ha=models.get("ha"), eha=models.get("eha"))
    if name == "robust":
        from sync_controller.robust import RobustSync  # noqa: PLC0415

        return RobustSync(dt, values, limits, ha=models.get("ha"), eha=models.get("eha"))
    raise ValueError(f"controller {name!r}: choose one of {', '.join(CONTROLLERS)}")

