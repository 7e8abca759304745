"""The scenarios of Section 4 as parameter overrides per node (no ROS imports).

A scenario is a 30 mm step demand at t = 0 plus an air-load profile. Each is one ROS 2 parameter file,
``actuation_core/config/scenarios/<name>.yaml`` (installed to ``share/actuation_core/config/scenarios``),
layered on top of ``system.yaml``: the launch files of ``actuation_bringup`` pass it to the nodes as a
``--params-file``, the runner passes its values as ``-p`` overrides, and the monolithic run reads the
same values, so all see one definition.
"""
from __future__ import annotations

from pathlib import Path

from actuation_core.params import default_params_file, load_section

__all__ = ["SCENARIOS", "scenario_file", "scenario_overrides"]

#: the nodes a scenario file sets parameters of
_NODES = ("surface_plant", "sync_controller")


def _scenario_dir() -> Path:
    return default_params_file().parent / "scenarios"


SCENARIOS: tuple[str, ...] = tuple(sorted(p.stem for p in _scenario_dir().glob("*.yaml")))


def scenario_file(name: str) -> Path:
    """The parameter file of scenario ``name``."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}")
    return _scenario_dir() / f"{name}.yaml"


def scenario_overrides(name: str) -> dict[str, dict[str, object]]:
    """Parameter overrides per node name for scenario ``name``."""
    path = scenario_file(name)
    return {node: load_section(path, node, shared=False) for node in _NODES}
