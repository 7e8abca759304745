"""Run integrity in the nodes: run ids, foreign traffic, stood-in actuators, non-finite physics.

The traffic cases run a hostile rclpy process (tests/hostile.py) on the run's domain, on the real topics;
the stall case pauses ha_plant with SIGSTOP/SIGCONT (tests/pause_node.py); a second run on the same domain
is a second set of plant nodes started beside the first. In every case the run's own messages must equal
the in-process coupling reference (the nodes' code in one process, as tests/test_distributed.py), no node
may crash, and what was rejected must be on /faults as INVALID, naming the topic.
"""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from actuation_core.integrity import (Rejections, finite, foreign_publishers, new_master_id, new_run_id, non_finite,
                                      refuse_start, UNKNOWN_NODE)
from actuation_bringup.monolithic import System, simulate
from actuation_bringup.runner import RunConfig, free_domain_id, loopback_env, resolve_executable, run_scenario
from conftest import assert_stayed_up
from actuation_bringup.scenarios import scenario_overrides

HERE = Path(__file__).parent
INVALID, DEGRADED = 2, 1


# ----------------------------------------------------------------------------------------- pure parts
def test_run_ids_carry_the_master_and_differ_per_start():
    m = new_master_id()
    ids = [new_run_id(m)]
    for _ in range(50):
        ids.append(new_run_id(m, ids[-1]))
    assert all(r >> 32 == m and r & 0xFFFFFFFF for r in ids)
    assert all(a != b for a, b in zip(ids, ids[1:]))


def test_which_starts_a_node_accepts():
    m, other = 0x1234, 0x5678
    a, b, c = (m << 32) | 1, (m << 32) | 2, (other << 32) | 3
    assert refuse_start(0, a) is None                      # not in a run: any start
    assert refuse_start(a, b) is None                      # a restart by the same master
    assert "another master" in refuse_start(a, c)          # another run on the domain
    assert "a run starts once" in refuse_start(a, a)       # the start of the running run again
    assert "ran before" in refuse_start(b, a, past={a})    # an old start replayed
    assert "run_id = 0" in refuse_start(a, 0)
    # a node given its master (run.master_id, as the runner gives every node of a run) takes no other's start,
    # not even as its first: two runs on one domain each keep their own nodes
    assert refuse_start(0, a, master=m) is None and refuse_start(a, b, master=m) is None
    assert "takes runs of master 00001234 only" in refuse_start(0, c, master=m)


def test_finite_and_the_name_of_the_culprit():
    assert finite(1.0, [1.0, 2.0], np.ones(3))
    assert not finite(1.0, [1.0, math.nan])
    assert not finite(math.inf, -math.inf)                 # inf - inf is nan: still caught
    assert not finite(np.array([1.0, math.inf]))
    assert non_finite({"force_start": 1.0, "offset": [0.0, 0.0, math.nan]}) == "offset[2] = nan"
    assert non_finite({"x": math.inf}) == "x = inf"
    assert non_finite({"g": np.array([1.0, math.nan])}) == "g[1] = nan"


def test_rejections_are_reported_first_then_with_their_count():
    r = Rejections(interval=1.0)
    assert r.add("/a", "not finite", 0.0) == 1            # the first one: report
    assert r.add("/a", "not finite", 0.1) == 0            # counted, not reported
    assert r.add("/b", "duplicate", 0.2) == 1
    assert r.pending(0.5) == []
    assert r.pending(1.2) == [("/a", "not finite", 2)]    # the count, once a second at most
    assert r.pending(3.0) == []                           # nothing new
    assert r.add("/a", "not finite", 3.5) == 3            # an interval after the last report: the caller reports 3
    assert r.pending(5.0) == []                           # and it is not reported twice
    assert r.total() == 4 and "/a: 3 (not finite)" in r.summary()


def test_foreign_publishers_by_node_name_and_count():
    eps = [("ha_plant", "g1"), ("surface_plant", "g2"), ("hostile", "g3"), ("ha_plant", "g4"), (UNKNOWN_NODE, "g5")]
    foreign, unknown = foreign_publishers(eps, ("ha_plant", "surface_plant"))
    assert foreign == ["g3", "g4"] and unknown == ["g5"]


def test_physical_parameters_have_finite_ranges():
    """Every physical parameter of the plant is refused outside a finite, physical range (1e300 never runs)."""
    from eha_plant.model import SPECS as EHA
    from ha_plant.model import SPECS as HA
    from surface_plant.model import SPECS as SURFACE

    for spec in HA + EHA + SURFACE:
        if spec.kind is float:
            assert math.isfinite(spec.low) and math.isfinite(spec.high), spec.name


def test_every_fault_kind_the_nodes_report_is_documented():
    from actuation_core.integrity import FAULT_KINDS

    root = HERE.parent
    used = set()
    for src in [root / "actuation_core/actuation_core/actuator_node.py", root / "surface_plant/surface_plant/node.py",
                root / "sync_controller/sync_controller/node.py"]:
        for fstr, kind in re.findall(r'(?:guard\.fault|self\._fault)\(\s*(f?)"([^"]+)"', src.read_text()):
            used.add(re.sub(r"\{[^}]*\}", "<kind>", kind) if fstr else kind)
    assert used and used <= set(FAULT_KINDS), used - set(FAULT_KINDS)


# ------------------------------------------------------------------------------------ reading bags
def read(bag: Path, topic: str) -> list:
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        if not conns:
            return []
        return [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]


def t_ns(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


#: trace key -> (topic, field), as bags.traces.TRACE_TOPICS, plus the commands
FIELDS = {"surface_position": ("/surface/state", "position"), "surface_velocity": ("/surface/state", "velocity"),
          "ha_force": ("/surface/state", "ha_force"), "eha_force": ("/surface/state", "eha_force"),
          "ha_position": ("/ha/state", "position"), "ha_pressure": ("/ha/state", "load_pressure"),
          "eha_position": ("/eha/state", "position"), "eha_pressure": ("/eha/state", "load_pressure"),
          "ha_current": ("/actuators/command", "ha_current"), "eha_voltage": ("/actuators/command", "eha_voltage")}


#: the runner stops the nodes 0.5 s of wall-clock time after the run finished, the recorder after them; on a
#: loaded machine (load 16 on 2 cores) the messages of the final step had not reached the recorder by then in
#: 3 of about 20 runs (a runner/recorder matter: the recorder's summary shows every topic ending a step early)
TAIL_LOSS = 1


def own_trace(bag: Path, run_id: int, samples: int, foreign=lambda topic, m: False) -> dict[str, np.ndarray]:
    """The run's own messages only (its run id, and not ``foreign``): exactly one per step on every topic, from
    t = 0 on, to the end of the run (but for the final :data:`TAIL_LOSS` steps the recorder may miss)."""
    out = {}
    for topic in {t for t, _ in FIELDS.values()}:
        msgs = [m for m in read(bag, topic) if m.run_id == run_id and not foreign(topic, m)]
        stamps = sorted(t_ns(m) for m in msgs)
        assert samples - TAIL_LOSS <= len(stamps) <= samples, (topic, len(stamps), samples)
        assert stamps == [k * 1_000_000 for k in range(len(stamps))], f"{topic}: one message per step"
        msgs.sort(key=t_ns)
        for key, (tp, field) in FIELDS.items():
            if tp == topic:
                out[key] = np.array([getattr(m, field) for m in msgs])
    return out


def assert_exact(tr: dict[str, np.ndarray], scenario: str, duration: float) -> None:
    """Equal to the nodes' coupling code run in one process (tests/test_distributed.py's bound)."""
    ref = simulate(System.from_file(None, scenario), "pid", duration=duration, coupling="interface")
    for key in FIELDS:
        scale = max(1.0, float(np.max(np.abs(ref[key]))))
        n = min(len(tr[key]), len(ref[key]) - 1)  # the command at the final state is held over no step
        assert np.max(np.abs(tr[key][:n] - ref[key][:n])) <= 1e-9 * scale, key


def run_id_of(bag: Path, duration: float | None = None) -> int:
    """The run id surface_plant announced on /sim/status (of the run of ``duration`` if several are in the bag)."""
    ids = {m.run_id for m in read(bag, "/sim/status") if m.run_id and duration in (None, m.duration)}
    assert len(ids) == 1, ids
    return ids.pop()


def logs_of(tmp_path: Path) -> Path:
    """The log folder of the one run under ``tmp_path`` (RunResult.logs is not set after a run)."""
    (logs,) = (tmp_path / "logs").iterdir()
    return logs


def rejected_counts(log: Path, run_id: int) -> dict[str, int]:
    """Per topic, the messages a node says (in its end-of-run summary) it rejected in run ``run_id``."""
    counts: dict[str, int] = {}
    for line in log.read_text(errors="replace").splitlines():
        m = re.search(rf"run {run_id:016x}: rejected \d+: ([^;]+(?:; /[^;]+)*)", line)
        if m:
            for part in re.findall(r"(/[\w/]+): (\d+) \(", m.group(1)):
                counts[part[0]] = counts.get(part[0], 0) + int(part[1])
    return counts


# --------------------------------------------------------------------------- a hostile process
HOSTILE = {  # action: (topic it attacks, nodes that must reject, messages each must reject)
    "nan_map": ("/ha/interface_map", ("surface_plant",), 1),
    "ahead_commands": ("/actuators/command", ("surface_plant", "ha_plant", "eha_plant"), 50),
    "start_midrun": ("/surface/interface_trajectory", ("ha_plant", "eha_plant"), 2),
    "wrong_stamp_traj": ("/surface/interface_trajectory", ("ha_plant", "eha_plant"), 1),
}
DURATION = 2.0


@pytest.mark.parametrize("action", list(HOSTILE))
def test_hostile_traffic_is_rejected_and_the_run_stays_exact(tmp_path, action):
    """Measured before (main, 2 s square load): nan_map made 1480 of 2001 surface samples NaN; ahead_commands
    took over the plant (1.7 mm, 13.5 kN off); start_midrun reset both actuators (45 mm off); wrong_stamp_traj
    made both actuators exit. All with the run reported as finished."""
    topic, rejecters, count = HOSTILE[action]
    domain = free_domain_id()
    out = tmp_path / "hostile.json"
    hostile = subprocess.Popen([sys.executable, str(HERE / "hostile.py"), action, str(out)], env=loopback_env(domain))
    bag = tmp_path / "bag"
    try:
        res = run_scenario(RunConfig(scenario="square", duration=DURATION, record=bag, out_dir=tmp_path, quiet=True,
                                     domain_id=domain))
        hostile.wait(timeout=60)
    finally:
        if hostile.poll() is None:
            hostile.kill()
    sent = json.loads(out.read_text())
    assert sent["left"] == 0 and sent["sent"], sent
    # traffic from outside the run: the run completes, exact, and ends invalid (exit 4), never "finished, exit 0"
    assert res.completed and res.verdict == "invalid" and res.exit_code == 4, res.text()
    assert not res.kinds("failed")
    assert_stayed_up(res)
    rid = run_id_of(bag)
    assert all(s["run_id"] == rid for s in sent["sent"]), "the hostile copied the run's id"
    # the hostile's commands carry the run's id, stamp and seq: in the bag they are told by their full-scale values
    hostile_cmd = lambda topic, m: topic == "/actuators/command" and (m.ha_current, m.eha_voltage) == (0.1, 540.0)
    assert_exact(own_trace(bag, rid, round(DURATION * 1000) + 1, hostile_cmd), "square", DURATION)
    for node in rejecters:
        assert rejected_counts(logs_of(tmp_path) / f"{node}.log", rid).get(topic, 0) == count, (node, topic)
    events = [e for e in read(bag, "/faults") if e.run_id == rid]
    assert events and all(e.severity == INVALID for e in events), [(e.source, e.kind) for e in events]
    sources = {e.source for e in events if e.kind == "rejected_message" and e.target == topic}
    assert sources == set(rejecters)
    # the hostile's publisher is seen in the graph by the node that owns the topic
    owner = {"/ha/interface_map": "ha_plant", "/actuators/command": "sync_controller",
             "/surface/interface_trajectory": "surface_plant"}[topic]
    assert any(e.kind == "foreign_publisher" and e.source == owner and e.target == topic and "hostile" in e.detail
               for e in events)


A_DURATION = 3.0   # s of run A


def test_a_second_run_on_the_same_domain_is_rejected_by_run_id(tmp_path):
    """Two sets of plant nodes on one domain, each running its own run (autostart; no runner: today's runner
    cannot tell two masters apart on one domain, the other engineer's domain check keeps runs apart), and a
    recorder. Run B starts first and runs on; run A starts beside it. Measured before (the second set started
    during the first run): run A failed ('ha_plant sent an interface map with 0 surface gains') and B's
    surface_plant exited 1. Now A completes and equals the reference while B runs beside it, each node
    rejecting the other run's messages by run id."""
    from nodes import Master, PlantNodes

    from interfaces.msg import SimStatus as S

    domain = free_domain_id()
    bag = tmp_path / "bag"
    recorder = subprocess.Popen([str(resolve_executable("bags", "recorder")), "--ros-args", "-p", f"output:={bag}",
                                 "-p", "use_sim_time:=true"], env=loopback_env(domain),
                                stdout=open(tmp_path / "recorder.log", "wb"), stderr=subprocess.STDOUT)
    watch = Master(domain)
    sets: dict[str, PlantNodes] = {}
    try:
        sets["B"] = PlantNodes(domain, tmp_path, {"surface_plant": {"sim.autostart": True, "sim.duration": 600.0,
                                                                    "sim.stall_timeout": 3600.0}}, tag="-B")
        running = watch.wait_state((S.STATE_RUNNING,), 180)
        assert running is not None, "run B did not start"
        rid_b = running.run_id
        # a node that starts while another run is in its first 1000 steps gets that run's start from the
        # transient-local history and joins it (docs/interface.md, run integrity): A starts after 1.5 s of B
        end = time.monotonic() + 300
        while time.monotonic() < end and not any(r == rid_b and t >= 1_500_000_000 for r, _, t in watch.states):
            watch.spin(0.1)
        a = scenario_overrides("square")
        a["surface_plant"].update({"sim.autostart": True, "sim.duration": A_DURATION})
        sets["A"] = PlantNodes(domain, tmp_path, a, tag="-A")
        end = time.monotonic() + 600
        done = None
        while done is None and time.monotonic() < end:
            watch.spin(0.2)
            done = next((m for m in watch.statuses if m.run_id not in (0, rid_b)
                         and m.state in (S.STATE_FINISHED, S.STATE_FAILED)), None)
        assert done is not None and done.state == S.STATE_FINISHED, done
        rid = done.run_id
        watch.spin(1.0)  # the last messages reach the recorder
        assert watch.status is not None
        b_still = [m for m in watch.statuses if m.run_id == rid_b][-1]
        assert b_still.state == S.STATE_RUNNING, b_still.message
    finally:
        watch.close()
        codes = {name: nodes.stop() for name, nodes in sets.items()}
        recorder.send_signal(2)
        recorder.wait(timeout=60)
    assert codes == {name: {n: 0 for n in c} for name, c in codes.items()}, codes
    assert rid >> 32 != rid_b >> 32, "two masters"
    assert_exact(own_trace(bag, rid, round(A_DURATION * 1000) + 1), "square", A_DURATION)
    for node in ("surface_plant", "ha_plant", "eha_plant", "sync_controller"):
        log = sets["A"].logs[node]
        assert sum(rejected_counts(log, rid).values()) > 100, (node, log.read_text()[-1500:])
    events = [e for e in read(bag, "/faults") if e.run_id == rid]
    assert {e.source for e in events if e.kind == "rejected_message" and "not this run's" in e.detail} == \
        {"surface_plant", "ha_plant", "eha_plant", "sync_controller"}
    assert {e.source for e in events if e.kind == "foreign_publisher"} == \
        {"surface_plant", "ha_plant", "eha_plant", "sync_controller"}, "each node sees B's twin of itself"
    assert all(e.severity == INVALID for e in events)


# ------------------------------------------------------------------------------- a stalled actuator
def test_a_paused_actuator_is_stood_in_for_and_does_not_come_back(tmp_path):
    """ha_plant stopped (SIGSTOP) at 1 s for 3 s of wall-clock time. Measured before: 170 /ha/state samples of
    the resumed ha_plant beside its stand-in's, then ha_plant exited 1. Now it is told to stay silent: at most
    the one state it was publishing when paused is late, no node uses it, and the run is DEGRADED only."""
    domain = free_domain_id()
    out = tmp_path / "pause.json"
    pauser = subprocess.Popen([sys.executable, str(HERE / "pause_node.py"), "ha_plant", "1.0", "3.0", str(out)],
                              env=loopback_env(domain))
    bag = tmp_path / "bag"
    try:
        res = run_scenario(RunConfig(scenario="square", duration=3.0, record=bag, out_dir=tmp_path, quiet=True,
                                     domain_id=domain))
        pauser.wait(timeout=60)
    finally:
        if pauser.poll() is None:
            pauser.kill()
    assert "resumed_at" in json.loads(out.read_text())
    # stood in for and silent afterwards: degraded (exit 3), not invalid; its one late state of the takeover
    # step is the standin_overlap the runner names (info)
    assert res.verdict == "degraded" and res.exit_code == 3, res.text()
    assert not res.kinds("invalid") and not res.kinds("failed")
    assert_stayed_up(res)
    rid = run_id_of(bag)
    ha = [m for m in read(bag, "/ha/state") if m.run_id == rid]
    failed = sorted(t_ns(m) for m in ha if m.mode == m.MODE_FAILED)
    assert failed, "surface_plant stood in for ha_plant"
    t_fail = failed[0]
    assert failed == list(range(t_fail, 3_000_000_001, 1_000_000)), "one stand-in sample per step to the end"
    late = [t_ns(m) for m in ha if m.mode != m.MODE_FAILED and t_ns(m) >= t_fail]
    assert len(late) <= 1 and all(t == t_fail for t in late), late
    assert len({t_ns(m) for m in ha}) == 3001
    events = [(e.source, e.kind, e.severity) for e in read(bag, "/faults") if e.run_id == rid]
    assert ("surface_plant", "actuator_lost", DEGRADED) in events
    assert ("ha_plant", "stood_in", DEGRADED) in events          # it heard that it was stood in for
    assert all(sev == DEGRADED for _, _, sev in events), events
    # the controller took the stand-in: its log says so; the one late genuine state of the takeover step is either
    # ignored there (it came after the stand-in's) or was the one used (it came first: the stand-in's copy of that
    # step is then dropped without a word), so the log need not name it
    ctl_log = (logs_of(tmp_path) / "sync_controller.log").read_text()
    assert "ha_plant lost at t = " in ctl_log, ctl_log[-2000:]
    # analyze of the bag agrees: degraded (exit 3); the late state of the takeover step is the standin_overlap
    from bags.analyze import main as analyze

    report = tmp_path / "report"
    assert analyze([str(bag), "--output-dir", str(report), "--no-plots"]) == 3
    doc = json.loads((report / "comparison.json").read_text())
    assert doc["verdict"] == "degraded", doc["bags"][0]["verdict"]
    assert ("standin_overlap" in {r["kind"] for r in doc["bags"][0]["verdict"]["reasons"]}) == bool(late)


# ---------------------------------------------------------------------------- non-finite physics
# ha.transmission_stiffness 1e300, refused at start: tests/test_integrity.py
# (test_non_physical_parameter_is_refused_at_start, through the command line: exit 2 naming the range)


NAN_HA = """
import dataclasses, math, sys
import ha_plant.node as node
# the supply-loss fault, from fault.time on, gives the valve a NaN flow gain: no parameter within its range does
node.with_fault = lambda p, kind, factor: dataclasses.replace(p, K_q=math.nan)
node.main()
"""
NAN_CONTROLLER = """
import math
from sync_controller import supervisor
step = supervisor.Supervisor.step
def nan_after(self, m):
    d = step(self, m)
    if m.t >= 0.3:  # the control law breaks down at 0.3 s
        d.command.ha_current = math.nan
    return d
supervisor.Supervisor.step = nan_after
from sync_controller.node import main
main()
"""


@pytest.mark.parametrize("node, script, overrides, quantity", [
    ("ha_plant", NAN_HA, {"fault.kind": "supply_loss", "fault.time": 0.3}, "model discretised over 0.001 s (surface_gain[0] = nan)"),
    ("sync_controller", NAN_CONTROLLER, {}, "ha_current"),
])
def test_non_finite_physics_fails_the_run_at_once(tmp_path, node, script, overrides, quantity):
    """A node's own model or control law gives NaN at 0.3 s (the real node, its maths broken by the test):
    the run stops as FAILED at that step, naming the node and the quantity, with a non_finite INVALID event;
    no process crashes."""
    from nodes import Master, PlantNodes

    from interfaces.msg import SimStatus as S

    wrapper = tmp_path / "wrapper.py"
    wrapper.write_text(script)
    domain = free_domain_id()
    nodes = PlantNodes(domain, tmp_path, {node: overrides}, commands={node: [sys.executable, str(wrapper)]})
    master = Master(domain)
    try:
        assert master.start_when_ready(1.0).success
        end = master.wait_state((S.STATE_FAILED, S.STATE_FINISHED), 120)
        assert end is not None and end.state == S.STATE_FAILED, end
        assert end.message.startswith(f"{node}: non-finite value") and quantity in end.message, end.message
        t_end = end.header.stamp.sec + end.header.stamp.nanosec * 1e-9
        assert 0.3 <= t_end <= 0.302, t_end
        end_wait = time.monotonic() + 20
        while not any(e.kind == "non_finite" for e in master.faults) and time.monotonic() < end_wait:
            master.spin(0.1)  # the event is transient-local: it arrives once the controller's writer has matched
        master.spin(0.5)
        bad = [e for e in master.faults if e.kind == "non_finite"]
        assert [(e.source, e.severity, e.run_id) for e in bad] == [(node, INVALID, end.run_id)]
        assert all(nodes.alive().values()), nodes.alive()
    finally:
        master.close()
        codes = nodes.stop()
    assert codes == {"surface_plant": 1, "ha_plant": 0, "eha_plant": 0, "sync_controller": 0}, codes


def test_a_nominal_run_is_one_run_and_reports_nothing(distributed):
    """Every lock-step message of a nominal run carries the run's id, and no node reports anything."""
    bag = distributed("square", "pid")
    rid = run_id_of(bag)
    for topic in ("/surface/state", "/ha/state", "/eha/state", "/actuators/command", "/ha/interface_map",
                  "/surface/interface_trajectory", "/controller/state", "/surface/load"):
        assert {m.run_id for m in read(bag, topic)} == {rid}, topic
    assert read(bag, "/faults") == []

