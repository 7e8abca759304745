"""Piecewise-constant tables: recorded inputs (load, demand) replayed into a fresh run (no ROS imports)."""
from __future__ import annotations

import bisect

from actuation_core.params import ParameterError

__all__ = ["table_value", "check_table"]


def table_value(times, values, t: float) -> float:
    """Value of a piecewise-constant table at ``t``: the last entry whose time is <= t (0 before the first)."""
    i = bisect.bisect_right(times, t) - 1
    return float(values[i]) if i >= 0 else 0.0


def check_table(used: bool, times, values, name: str, owner: str) -> None:
    """A table profile needs as many values as times, times increasing."""
    if not used:
        return
    if not times or len(times) != len(values):
        raise ParameterError(f"{owner}: parameters '{name}.*' need as many values as times, at least one "
                             f"(got {len(times)} times, {len(values)} values)")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ParameterError(f"{owner}: parameter '{name}.time' must be strictly increasing")
