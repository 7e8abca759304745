"""The scenarios of Section 4 and the identification scenario, as parameter overrides per node (no ROS imports).

A Section 4 scenario is a 30 mm step demand at t = 0 plus an air-load profile; the
runner passes these values to the nodes as ROS parameters and the monolithic
run reads the same values, so both see one definition.

``identification`` excites what a record can identify (``identify``, docs/identification.md):
the demand of ``sync_controller/config/identification.yaml`` (an FCC profile, so an FCC can fly
the same demand) and the load sweep :data:`IDENTIFICATION_LOAD`, both as table profiles
(``demand.table.*``, ``load.table.*``), 5 s long.
"""
from __future__ import annotations

from functools import lru_cache

from sync_controller.fcc_profile import Profile, Segment, config_file, load_profile

__all__ = ["SCENARIOS", "scenario_overrides", "IDENTIFICATION_LOAD"]

#: the load sweep of the identification scenario [N]: steps of both signs, ramps, a 0.5-5 Hz chirp
IDENTIFICATION_LOAD = Profile(rate=100.0, segments=(
    Segment("hold", 0.6), Segment("step", 0.4, position=8000.0), Segment("step", 0.4, position=-8000.0),
    Segment("step", 0.4, position=15000.0), Segment("step", 0.3, position=0.0),
    Segment("ramp", 0.6, position=-12000.0), Segment("ramp", 0.8, position=12000.0),
    Segment("sine_sweep", 1.0, amplitude=6000.0, f0=0.5, f1=5.0), Segment("step", 0.5, position=0.0)))

SCENARIOS: dict[str, dict[str, dict[str, object]]] = {
    # Sec. 4.1: 15 kN square wave, period 2 s, 1 s delay, 50 % duty, acting from 1 s to 5 s
    "square": {"surface_plant": {"load.profile": "square", "load.amplitude": 15000.0, "load.period": 2.0,
                                 "load.start": 1.0, "load.stop": 5.0, "load.duty": 0.5}},
    # Sec. 4.2: 15 kN amplitude sine, period 2 s, from 1 s
    "sine": {"surface_plant": {"load.profile": "sine", "load.amplitude": 15000.0, "load.period": 2.0,
                               "load.start": 1.0, "load.stop": 0.0}},
    # the step demand alone
    "step": {"surface_plant": {"load.profile": "none"}},
    # chirps and steps of the demand under a load sweep (filled in by _identification())
    "identification": {},
}

DEMAND = {"demand.profile": "step", "demand.amplitude": 0.03, "demand.time": 0.0}


@lru_cache(maxsize=1)
def _identification() -> dict[str, dict[str, object]]:
    dt, dv = load_profile(config_file("identification.yaml")).table()
    lt, lv = IDENTIFICATION_LOAD.table()
    return {"surface_plant": {"load.profile": "table", "load.table.time": lt, "load.table.force": lv},
            "sync_controller": {"demand.profile": "table", "demand.table.time": dt, "demand.table.position": dv}}


def scenario_overrides(name: str) -> dict[str, dict[str, object]]:
    """Parameter overrides per node name for scenario ``name``."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    own = _identification() if name == "identification" else SCENARIOS[name]
    out = {node: dict(values) for node, values in own.items()}
    out["sync_controller"] = {**DEMAND, **out.get("sync_controller", {})}
    return out
