"""Faults on the distributed system: a lost actuator node, mode changes (every node its own process)."""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from bags.traces import load_trace
from sync_controller.runner import RunConfig, run_scenario

PERIOD = 1e-3  # control period [s]
WATCHDOG_PERIODS = 5


def read(bag, topic: str) -> list:
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]


def stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


@pytest.fixture(scope="module", params=["eha_plant", "ha_plant"])
def killed_run(request, tmp_path_factory):
    victim = request.param
    tmp = tmp_path_factory.mktemp(f"kill-{victim}")
    bag = tmp / "bag"
    res = run_scenario(RunConfig(scenario="square", duration=5.0, record=bag, out_dir=tmp, quiet=True,
                                 kill=[(victim, 2.5)]))
    return victim, res, bag


def test_runner_reports_the_lost_node_and_nothing_else_crashed(killed_run):
    victim, res, _ = killed_run
    assert not res.ok
    assert victim in res.message and "exit -9" in res.message
    assert res.exit_codes[victim] == -9
    others = {n: c for n, c in res.exit_codes.items() if n != victim}
    assert all(c == 0 for c in others.values()), others


def test_controller_enters_active_passive_within_the_bound(killed_run):
    victim, _, bag = killed_run
    who = victim.split("_")[0]
    other = "eha" if who == "ha" else "ha"
    failed = [stamp(m) for m in read(bag, f"/{who}/state") if m.mode == m.MODE_FAILED]
    assert failed, "the surface stood in for the lost actuator"
    t_fail = failed[0]
    assert 2.5 <= t_fail < 3.0
    modes = [(stamp(m), m.mode) for m in read(bag, "/controller/state")]
    t_switch = next(t for t, mode in modes if mode == f"{other}_active")
    assert 0.0 <= t_switch - t_fail <= WATCHDOG_PERIODS * PERIOD
    assert all(mode == "active_active" for t, mode in modes if t < t_fail)
    assert all(mode == f"{other}_active" for t, mode in modes if t >= t_switch)
    # the lost actuator is commanded to its safe value and modelled in damping mode from then on
    cmds = [m for m in read(bag, "/actuators/command") if stamp(m) >= t_switch]
    assert all(getattr(m, f"{who}_mode") == 1 for m in cmds)
    assert all((m.ha_current if who == "ha" else m.eha_voltage) == 0.0 for m in cmds)


def test_surface_stays_near_the_demand_and_the_bag_is_whole(killed_run):
    victim, _, bag = killed_run
    tr = load_trace(bag)
    assert tr["t"].size == 5001          # every sample of every state topic, the stand-in's included
    after = tr["t"] >= 2.5
    # one actuator alone carries the aero-elastic load (27 kN at 30 mm) plus the 15 kN square load
    assert np.max(np.abs(tr["demand"][after] - tr["surface_position"][after])) < 0.015
    assert abs(tr["demand"][-1] - tr["surface_position"][-1]) < 0.01
    faults = read(bag, "/faults")
    kinds = [(f.source, f.kind, f.target) for f in faults]
    assert ("surface_plant", "actuator_lost", victim) in kinds
    assert ("sync_controller", "mode_change", victim) in kinds
