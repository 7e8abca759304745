"""The scenarios of Section 4 as parameter overrides per node (no ROS imports).

A scenario is a 30 mm step demand at t = 0 plus an air-load profile; the
runner passes these values to the nodes as ROS parameters and the monolithic
run reads the same values, so both see one definition.
"""
from __future__ import annotations

__all__ = ["SCENARIOS", "scenario_overrides"]

SCENARIOS: dict[str, dict[str, dict[str, object]]] = {
    # Sec. 4.1: 15 kN square wave, period 2 s, 1 s delay, 50 % duty, acting from 1 s to 5 s
    "square": {"surface_plant": {"load.profile": "square", "load.amplitude": 15000.0, "load.period": 2.0,
                                 "load.start": 1.0, "load.stop": 5.0, "load.duty": 0.5}},
    # Sec. 4.2: 15 kN amplitude sine, period 2 s, from 1 s
    "sine": {"surface_plant": {"load.profile": "sine", "load.amplitude": 15000.0, "load.period": 2.0,
                               "load.start": 1.0, "load.stop": 0.0}},
    # the step demand alone
    "step": {"surface_plant": {"load.profile": "none"}},
}

DEMAND = {"demand.profile": "step", "demand.amplitude": 0.03, "demand.time": 0.0}


def scenario_overrides(name: str) -> dict[str, dict[str, object]]:
    """Parameter overrides per node name for scenario ``name``."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    out = {node: dict(values) for node, values in SCENARIOS[name].items()}
    out.setdefault("sync_controller", {}).update(DEMAND)
    return out
