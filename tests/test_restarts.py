"""Restarts through the master's services, from an outside process (issue 10 item 6, issue 9 item 7).

One set of plant nodes (tests/nodes.py) serves every test of this module, in order: the services are
called as an operator would, and each run must move and finish. Semantics (docs/interface.md):
``/sim/start`` begins a new run at t = 0 in any state but RUNNING, with a new run id; duration 0 runs
``sim.duration``; ``/sim/reset`` while RUNNING is refused (``/sim/stop`` first); a stop is DEGRADED.
"""
from __future__ import annotations

import math

import pytest

from actuation_bringup.runner import free_domain_id

SIM_DURATION = 0.3   # s: the nodes' sim.duration parameter
INVALID, DEGRADED = 2, 1


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    from nodes import Master, PlantNodes

    domain = free_domain_id()
    nodes = PlantNodes(domain, tmp_path_factory.mktemp("restarts"), {"surface_plant": {"sim.duration": SIM_DURATION}})
    m = Master(domain)
    m.nodes = nodes
    try:
        yield m
    finally:
        m.close()
        codes = nodes.stop()
        assert codes == {n: 0 for n in codes}, codes  # no node crashed, whatever it was asked


def S():
    from interfaces.msg import SimStatus

    return SimStatus


def run_once(master, duration: float, reset: bool = True):
    """(reset,) start, wait for the end: the final /sim/status and the start's answer."""
    if reset:
        assert master.call("/sim/reset").success
    n = len(master.statuses)
    res = master.start_when_ready(duration)
    assert res.success, res.message
    end = master.wait_state((S().STATE_FINISHED, S().STATE_FAILED), 120, n)
    assert end is not None, "the run never ended"
    return end, res


def states_of(master, run_id: int) -> list[int]:
    return sorted(seq for rid, seq, _ in master.states if rid == run_id)


@pytest.mark.parametrize("duration", [math.inf, math.nan, -1.0, 1e9])
def test_start_refuses_a_duration_outside_sim_duration_s_range(master, duration):
    """Measured before: /sim/start(inf) crashed surface_plant (OverflowError)."""
    res = master.start_when_ready(duration)
    assert not res.success and res.run_id == 0
    assert "sim.duration" in res.message and "(0, 100000] s" in res.message, res.message
    assert "\n" not in res.message
    assert all(master.nodes.alive().values())


def test_start_zero_runs_sim_duration_not_the_last_start_s(master):
    """Measured before: start(0) after start(0.2) ran 0.2 s again."""
    end, res = run_once(master, 0.2)
    assert end.state == S().STATE_FINISHED and end.duration == pytest.approx(0.2)
    end, res = run_once(master, 0.0, reset=False)       # straight after FINISHED: no reset needed
    assert end.state == S().STATE_FINISHED, end.message
    assert end.duration == pytest.approx(SIM_DURATION) and end.run_id == res.run_id
    master.spin(0.5)
    assert states_of(master, res.run_id) == list(range(round(SIM_DURATION * 1000) + 1))


def test_reset_while_running_is_refused_and_stop_is_degraded(master):
    """Measured before: /sim/reset while RUNNING succeeded and silently ended the run."""
    assert master.call("/sim/reset").success
    n = len(master.statuses)
    res = master.start_when_ready(30.0)
    assert res.success
    assert master.wait_state((S().STATE_RUNNING,), 30, n) is not None
    refused = master.call("/sim/reset")
    assert not refused.success and "call /sim/stop first" in refused.message, refused.message
    master.spin(0.5)
    assert master.status.state == S().STATE_RUNNING and master.status.run_id == res.run_id
    stopped = master.call("/sim/stop")
    assert stopped.success and "stopped by request" in stopped.message
    master.spin(0.5)
    assert master.status.state == S().STATE_FINISHED
    events = [(e.source, e.kind, e.severity) for e in master.faults if e.run_id == res.run_id]
    assert events == [("surface_plant", "stopped_early", DEGRADED)], events
    assert master.call("/sim/reset").success
    master.spin(0.5)
    assert master.status.state == S().STATE_WAITING


def test_twenty_reset_start_cycles_all_move_and_finish(master):
    """Measured before: 10 of 20 cycles never moved ('no progress ... waiting for sync_controller command':
    the controller kept the old run's step). Each run has its own id and every one of its samples."""
    ids = []
    for _ in range(20):
        end, res = run_once(master, 0.2)
        assert end.state == S().STATE_FINISHED, end.message
        ids.append(res.run_id)
    master.spin(0.5)
    assert len(set(ids)) == 20 and len({rid >> 32 for rid in ids}) == 1, "new ids, one master"
    for rid in ids:
        assert states_of(master, rid) == list(range(201)), rid
    assert not [e for e in master.faults if e.severity == INVALID], \
        [(e.source, e.kind, e.detail) for e in master.faults if e.severity == INVALID]
