"""Shared fixtures: distributed runs (every node its own process, on loopback) recorded to bags."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE",
                      str(Path(__file__).resolve().parents[1] / "actuation_core" / "config" / "fastdds_loopback.xml"))


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="session")
def distributed(run_dir):
    """``distributed(scenario, controller)``: the bag of that run (run once per session)."""
    from sync_controller.runner import RunConfig, run_scenario

    cache: dict[tuple[str, str], Path] = {}

    def get(scenario: str, controller: str = "pid") -> Path:
        key = (scenario, controller)
        if key not in cache:
            bag = run_dir / f"{scenario}-{controller}"
            res = run_scenario(RunConfig(scenario=scenario, controller=controller, duration=5.0, record=bag,
                                         out_dir=run_dir, quiet=True))
            assert res.verdict == "nominal", res.text()
            cache[key] = bag
        return cache[key]

    return get

