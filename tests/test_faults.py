"""Faults on the distributed system: a lost actuator node, mode changes (every node its own process)."""
from __future__ import annotations

import re

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from bags.traces import load_trace
from actuation_bringup.runner import RunConfig, run_scenario
from conftest import assert_stayed_up

PERIOD = 1e-3  # control period [s]
WATCHDOG_PERIODS = 5


def read(bag, topic: str) -> list:
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        if not conns:  # rosbags reads every topic when given no connection
            return []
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
    """A --kill of an actuator is a fault that was asked for: the run is degraded (exit 3), not invalid."""
    victim, res, _ = killed_run
    assert res.verdict == "degraded", res.text()
    lost = [r for r in res.reasons if r.kind == "node_lost"]
    assert len(lost) == 1 and victim in lost[0].detail and "as asked" in lost[0].detail
    assert "exit code -9" in lost[0].detail
    assert not res.kinds("invalid") and not res.kinds("failed")
    assert res.exit_code == 3
    assert res.exit_codes[victim] == -9
    assert_stayed_up(res, but=(victim,))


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
    import warnings

    victim, res, bag = killed_run
    who = victim.split("_")[0]
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        tr = load_trace(bag, gaps="nan")
    assert tr["t"].size == 5001          # every step of the run, the stand-in's included
    # the one thing the bag may lack: the killed actuator's last states, which it died with unsent, right before
    # its stand-in's first (standin_gap, degraded); everything else is whole
    lost = np.flatnonzero(np.isnan(tr[f"{who}_position"]))
    gap = [r for r in res.reasons if r.kind == "standin_gap"]
    if lost.size:
        assert gap and np.array_equal(lost, np.arange(lost[0], lost[-1] + 1)), (lost, gap)
        assert 2.5 <= tr["t"][lost[0]] and f"last {lost.size} state(s)" in gap[0].detail
    for key, col in tr.items():
        if not key.startswith(who):
            assert not np.isnan(col).any(), key
    after = tr["t"] >= 2.5
    # one actuator alone carries the aero-elastic load (27 kN at 30 mm) plus the 15 kN square load
    assert np.max(np.abs(tr["demand"][after] - tr["surface_position"][after])) < 0.015
    assert abs(tr["demand"][-1] - tr["surface_position"][-1]) < 0.01
    faults = read(bag, "/faults")
    kinds = [(f.source, f.kind, f.target) for f in faults]
    assert ("surface_plant", "actuator_lost", victim) in kinds
    assert ("sync_controller", "mode_change", victim) in kinds


def _run(tmp, name, verdict="nominal", **kw):
    bag = tmp / name
    res = run_scenario(RunConfig(duration=5.0, record=bag, out_dir=tmp, quiet=True, **kw))
    # a realtime run on a loaded machine may lag past sim.max_lag (degraded as a real-time run): not this test's
    assert not res.unexpected(verdict, allow=("realtime_lag",) if kw.get("pacing") == "realtime" else ()), \
        res.text()
    assert verdict == "nominal" or res.verdict == verdict, res.text()
    return bag


@pytest.fixture(scope="module")
def clean_fuzzy(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("clean"), "bag", scenario="square", controller="integrated_fuzzy")


def test_ten_percent_drop_on_an_actuator_state_degrades_within_bounds(tmp_path, clean_fuzzy):
    """Measured: peak |e_f| 981 -> 1031 N, largest e_f difference 124 N, surface within 0.006 mm."""
    bag = _run(tmp_path, "drop", "degraded", scenario="square", controller="integrated_fuzzy",
               extra={"sync_controller": {"fault.input.topic": "/eha/state", "fault.input.kind": "drop",
                                          "fault.input.probability": 0.1, "fault.input.seed": 7}})
    a, b = load_trace(clean_fuzzy), load_trace(bag)
    ef_a, ef_b = a["ha_force"] - a["eha_force"], b["ha_force"] - b["eha_force"]
    assert b["t"].size == 5001
    assert np.max(np.abs(ef_b)) <= 1.15 * np.max(np.abs(ef_a))
    assert np.max(np.abs(ef_b - ef_a)) < 300.0
    assert np.max(np.abs(b["surface_position"] - a["surface_position"])) < 0.05e-3
    assert {m.mode for m in read(bag, "/controller/state")} == {"active_active"}, "no false watchdog trip"
    events = read(bag, "/faults")
    assert [(e.kind, e.target) for e in events] == [("sensor_drop", "/eha/state")]


def test_plant_faults_are_injected_and_recorded(tmp_path):
    """Valve jam at 2 s, EHA torque loss to half at 3 s: both in the bag, and the distributed run equals
    the monolithic reference given the same parameters (the same coupling code: to rounding)."""
    from actuation_bringup.monolithic import System, simulate

    faults = {"ha_plant": {"fault.kind": "valve_jam", "fault.time": 2.0},
              "eha_plant": {"fault.kind": "torque_loss", "fault.time": 3.0, "fault.factor": 0.5}}
    bag = _run(tmp_path, "plant", "degraded", scenario="step", extra=faults)
    events = {(e.source, e.kind): stamp(e) for e in read(bag, "/faults")}
    assert events[("ha_plant", "valve_jam")] == pytest.approx(2.0)
    assert events[("eha_plant", "torque_loss")] == pytest.approx(3.0)
    tr = load_trace(bag)
    # the HA's command keeps changing but its valve no longer follows: its applied current is frozen
    ha = read(bag, "/ha/state")
    applied = {round(stamp(m), 3): m.command for m in ha if stamp(m) > 2.01}
    assert len(set(applied.values())) == 1
    assert np.all(np.isfinite(tr["surface_position"]))
    system = System.from_file(None, "step", overrides=faults)
    same = simulate(system, "pid", duration=5.0, coupling="interface")
    assert np.max(np.abs(tr["surface_position"] - same["surface_position"])) < 1e-9
    assert np.max(np.abs(tr["ha_force"] - tr["eha_force"] - same["force_fighting"])) < 1e-3
    exact = simulate(system, "pid", duration=5.0)
    assert np.max(np.abs(tr["surface_position"] - exact["surface_position"])) < 1e-6


def test_commanded_mode_changes_are_bumpless(tmp_path):
    """A/A -> A/P (EHA passive) at about 2.5 s and back at about 3.5 s, through the service, with the
    integrated fuzzy controller. Bounds (measured 1.25 mm and 0.4 mm on the monolithic run): the surface
    leaves the un-switched run by less than 2 mm; the active actuator's command has no step."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from actuation_bringup.monolithic import System, simulate
    from actuation_bringup.runner import free_domain_id, loopback_env

    domain = free_domain_id()
    answers = tmp_path / "operator.json"
    op = subprocess.Popen([sys.executable, str(Path(__file__).parent / "operator.py"), str(answers),
                           "2.5:/controller/set_mode:ha_active", "3.5:/controller/set_mode:active_active"],
                          env=loopback_env(domain))
    try:
        bag = _run(tmp_path, "modes", scenario="step", controller="integrated_fuzzy", domain_id=domain,
                   pacing="realtime")
        op.wait(timeout=30)
    finally:
        if op.poll() is None:
            op.kill()
    calls = json.loads(answers.read_text())
    assert [c["success"] for c in calls] == [True, True], calls
    states = read(bag, "/controller/state")
    modes = [(stamp(m), m.mode) for m in states]
    t_ap = next(t for t, m in modes if m == "ha_active")
    t_aa = next(t for t, m in modes if m == "active_active" and t > t_ap)
    # each after its request; how long after is the loaded machine's (a stop requested at 1.0 s took effect at
    # 1.307 s in main's fresh-clone CI of bcfd1c6)
    assert 2.5 <= t_ap < 3.5 <= t_aa < 4.5
    tr = load_trace(bag)
    ref = simulate(System.from_file(None, "step"), "integrated_fuzzy", duration=5.0)
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 2e-3
    # the distributed run equals the monolithic run with the same switching instants
    same = simulate(System.from_file(None, "step"), "integrated_fuzzy", duration=5.0,
                    events=[(t_ap, "mode", "ha_active"), (t_aa, "mode", "active_active")])
    assert np.max(np.abs(tr["surface_position"] - same["surface_position"])) < 1e-6
    # no step in the active actuator's command at the switches
    i_ap, i_aa = (int(round(t * 1000)) for t in (t_ap, t_aa))
    du = np.abs(np.diff(tr["ha_current"][:-1]))
    typical = np.max(du[i_ap - 50:i_ap - 1])
    assert du[i_ap - 1] <= 5 * typical + 1e-4 and du[i_aa - 1] <= 5 * typical + 1e-4
    # the two mode changes are the only events (but for the lag a realtime run on a loaded machine may report)
    faults = [(e.kind, e.detail) for e in read(bag, "/faults") if e.kind != "realtime_lag"]
    assert [k for k, _ in faults] == ["mode_change", "mode_change"]


def test_analysis_report_has_the_fault_timeline(killed_run, tmp_path):
    import json

    from bags.analyze import main as analyze

    victim, _, bag = killed_run
    out = tmp_path / "report"
    assert analyze([str(bag), "--output-dir", str(out), "--no-plots"]) == 3  # degraded
    doc = json.loads((out / "comparison.json").read_text())
    assert doc["verdict"] == "degraded" and doc["bags"][0]["verdict"]["verdict"] == "degraded"
    events = doc["bags"][0]["faults"]
    assert {(e["source"], e["kind"]) for e in events} == {("surface_plant", "actuator_lost"),
                                                         ("sync_controller", "mode_change")}
    assert all(2.5 <= e["t"] < 3.0 and e["ef_extremum_window"] is not None for e in events)
    md = (out / "comparison.md").read_text()
    assert "Fault timeline" in md and "actuator_lost" in md and victim in md


def _operated_run(tmp_path, calls, **kw):
    import json
    import subprocess
    import sys
    from pathlib import Path

    from actuation_bringup.runner import free_domain_id, loopback_env

    domain = free_domain_id()
    answers = tmp_path / "operator.json"
    op = subprocess.Popen([sys.executable, str(Path(__file__).parent / "operator.py"), str(answers), *calls],
                          env=loopback_env(domain))
    try:
        bag = tmp_path / "bag"
        res = run_scenario(RunConfig(duration=5.0, record=bag, out_dir=tmp_path, quiet=True, domain_id=domain,
                                     pacing="realtime", **kw))
        op.wait(timeout=30)
    finally:
        if op.poll() is None:
            op.kill()
    return res, bag, json.loads(answers.read_text())


def test_controller_switch_through_the_service_is_bumpless(tmp_path):
    """PID -> integrated fuzzy at about 1.5 s: the distributed run equals the monolithic run switched at the
    same sample, and the force fighting then falls to the integrated controller's level."""
    from actuation_bringup.monolithic import System, simulate

    res, bag, calls = _operated_run(tmp_path, ["1.5:/controller/select:integrated_fuzzy",
                                               "2.0:/controller/select:nonsense"], scenario="step")
    assert not res.unexpected("nominal", allow=("realtime_lag",)), res.text()  # realtime, loaded machine
    assert [c["success"] for c in calls] == [True, False]
    assert "expected one of pid, integrated_fuzzy" in calls[1]["message"]
    names = [(stamp(m), m.controller) for m in read(bag, "/controller/state")]
    t_sw = next(t for t, c in names if c == "integrated_fuzzy")
    # after the request; how long after is the loaded machine's (a stop requested at 1.0 s took effect at 1.307 s
    # in main's fresh-clone CI of bcfd1c6); the checks below need a second of the run after the switch
    assert 1.5 <= t_sw < 3.5
    tr = load_trace(bag)
    same = simulate(System.from_file(None, "step"), "pid", duration=5.0, events=[(t_sw, "controller",
                                                                                   "integrated_fuzzy")])
    assert np.max(np.abs(tr["surface_position"] - same["surface_position"])) < 1e-6
    ef = tr["ha_force"] - tr["eha_force"]
    i = int(round(t_sw * 1000))
    # no jump at the switch: the first commands continue the PID's
    du = np.abs(np.diff(tr["eha_voltage"][:-1]))
    assert du[i - 1] <= 5 * np.max(du[i - 50:i - 1]) + 1e-3
    assert np.max(np.abs(ef[i:i + 100])) < 2 * np.max(np.abs(ef[i - 100:i])) + 500.0
    assert np.max(np.abs(ef[t_sw + 1.0 <= tr["t"]])) < 500.0


def test_stop_and_reset_services(tmp_path):
    """An outside /sim/stop at 1 s of a 5 s run: it completed, but stopped early (degraded, exit 3)."""
    res, bag, calls = _operated_run(tmp_path, ["1.0:/sim/stop:", "1.0:/sim/stop:"], scenario="step")
    assert res.verdict == "degraded", res.text()
    assert "stopped_early" in res.kinds("degraded") and not res.kinds("invalid")
    assert calls[0]["success"] and "stopped by request" in calls[0]["message"]
    assert not calls[1]["success"] and calls[1]["message"] == "not running"
    # where the stop took effect, as surface_plant answered it: after the request (how long after is the loaded
    # machine's: main's fresh-clone CI of bcfd1c6 stopped at 1.307 s, and a bound of 1.3 s failed it)
    t_stop = float(re.search(r"stopped by request at t = ([0-9.]+) s", calls[0]["message"]).group(1))
    assert 1.0 <= t_stop < 5.0 and res.duration == 5.0
    assert res.reached == pytest.approx(t_stop, abs=2e-3)
    tr = load_trace(bag)
    assert tr["t"][-1] == pytest.approx(t_stop, abs=2e-3)   # the run ended where it was stopped
