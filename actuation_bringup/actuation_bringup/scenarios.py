"""The scenarios of Section 4 and the identification scenario, as parameter overrides per node (no ROS imports).

A Section 4 scenario is a 30 mm step demand at t = 0 plus an air-load profile. Each is one ROS 2
parameter file, ``actuation_core/config/scenarios/<name>.yaml`` (installed to
``share/actuation_core/config/scenarios``), layered on top of ``system.yaml``: the launch files of
``actuation_bringup`` pass it to the nodes as a ``--params-file``, the runner passes its values as
``-p`` overrides, and the monolithic run reads the same values, so all see one definition.

``identification`` excites what a record can identify (``identify``, docs/identification.md):
the demand of ``actuation_bringup/config/identification.yaml`` (an FCC profile, so an FCC can fly
the same demand) and the load sweep :data:`IDENTIFICATION_LOAD`, both as table profiles
(``demand.table.*``, ``load.table.*``), 5 s long. It is computed from those profiles, so it has no
parameter file (the runner and the monolithic run take it; the launch files take the file scenarios).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from actuation_core.params import default_params_file, load_section
from actuation_bringup.fcc_profile import Profile, Segment, config_file, load_profile

__all__ = ["SCENARIOS", "FILE_SCENARIOS", "scenario_file", "scenario_overrides", "IDENTIFICATION_LOAD"]

#: the nodes a scenario file sets parameters of
_NODES = ("surface_plant", "sync_controller")

#: the load sweep of the identification scenario [N]: steps of both signs, ramps, a 0.5-5 Hz chirp
IDENTIFICATION_LOAD = Profile(rate=100.0, segments=(
    Segment("hold", 0.6), Segment("step", 0.4, position=8000.0), Segment("step", 0.4, position=-8000.0),
    Segment("step", 0.4, position=15000.0), Segment("step", 0.3, position=0.0),
    Segment("ramp", 0.6, position=-12000.0), Segment("ramp", 0.8, position=12000.0),
    Segment("sine_sweep", 1.0, amplitude=6000.0, f0=0.5, f1=5.0), Segment("step", 0.5, position=0.0)))


def _scenario_dir() -> Path:
    return default_params_file().parent / "scenarios"


#: scenarios that are a parameter file (Section 4): what the launch files' ``scenario`` argument takes
FILE_SCENARIOS: tuple[str, ...] = tuple(sorted(p.stem for p in _scenario_dir().glob("*.yaml")))
SCENARIOS: tuple[str, ...] = FILE_SCENARIOS + ("identification",)

#: the step demand of every Section 4 scenario (the identification scenario flies its own)
DEMAND = {"demand.profile": "step", "demand.amplitude": 0.03, "demand.time": 0.0}


def scenario_file(name: str) -> Path:
    """The parameter file of scenario ``name``."""
    if name not in FILE_SCENARIOS:
        raise ValueError(f"scenario {name!r} has no parameter file; those that do: {', '.join(FILE_SCENARIOS)}")
    return _scenario_dir() / f"{name}.yaml"


@lru_cache(maxsize=1)
def _identification() -> dict[str, dict[str, object]]:
    dt, dv = load_profile(config_file("identification.yaml")).table()
    lt, lv = IDENTIFICATION_LOAD.table()
    return {"surface_plant": {"load.profile": "table", "load.table.time": lt, "load.table.force": lv},
            "sync_controller": {**DEMAND, "demand.profile": "table", "demand.table.time": dt,
                                "demand.table.position": dv}}


def scenario_overrides(name: str) -> dict[str, dict[str, object]]:
    """Parameter overrides per node name for scenario ``name``."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    if name == "identification":
        return {node: dict(values) for node, values in _identification().items()}
    path = scenario_file(name)
    return {node: load_section(path, node, shared=False) for node in _NODES}
