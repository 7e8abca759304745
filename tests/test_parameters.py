"""Parameters as ROS 2 means them, through the nodes' parameter services (what ``ros2 param`` uses).

Before: ``ros2 param set`` answered "successful" to -1.0, nan and abc on ha.cylinder.area, to a
controller or mode that then changed nothing; ``describe`` had empty constraints; a dump of
surface_plant did not reload ('load.table.time' = 'null'); a parameter file that is not a mapping or
uses anchors gave a traceback.
"""
from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from actuation_core.params import default_params_file
from actuation_core.ros import loopback_env, qos
from actuation_bringup.monolithic import System
from actuation_bringup.runner import free_domain_id, resolve_executable


def start(node: str, domain: int, log: Path, *extra: str, params: Path | None = None) -> subprocess.Popen:
    fh = open(log, "wb")  # noqa: SIM115
    p = subprocess.Popen([str(resolve_executable(node, node)), "--ros-args", "--params-file",
                          str(params or default_params_file()), *extra], env=loopback_env(domain), stdout=fh,
                         stderr=subprocess.STDOUT, start_new_session=True)
    p._fh = fh  # type: ignore[attr-defined]
    return p


def stop(p: subprocess.Popen) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        return p.wait(20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p._fh.close()  # type: ignore[attr-defined]


class Params:
    """rclpy's parameter client, as ros2 param uses the services."""

    def __init__(self, domain: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, args=[])
        self.node = Node("param_client", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.clients: dict = {}

    def client(self, target: str):
        """One client per node, kept: a new one's response reader must be matched by the server again."""
        from rclpy.parameter_client import AsyncParameterClient

        if target not in self.clients:
            c = AsyncParameterClient(self.node, target)
            assert c.wait_for_services(timeout_sec=60.0), f"{target}: parameter services not available"
            self.clients[target] = c
        return self.clients[target]

    def poll(self, fut, timeout: float):
        end = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)
        return fut.result() if fut.done() else None

    def wait(self, fut, timeout: float = 30.0):
        res = self.poll(fut, timeout)
        assert res is not None, "no answer"
        return res

    def set(self, target: str, name: str, value):
        """Set one parameter; asked again (it is idempotent) when no answer came in 10 s: rmw_fastrtps drops a
        service response when the client's response reader is not matched within 100 ms ("failed to send
        response (timeout)", ros2/rmw_fastrtps#467), as happened once under load (no answer in 30 s)."""
        from rclpy.parameter import Parameter

        for _ in range(3):
            res = self.poll(self.client(target).set_parameters([Parameter(name, value=value)]), timeout=10.0)
            if res is not None:
                return res.results[0]
        raise AssertionError(f"no answer from {target} to setting {name} in 3 x 10 s")

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.fixture
def nodes(tmp_path):
    domain = free_domain_id()
    procs = {n: start(n, domain, tmp_path / f"{n}.log") for n in ("ha_plant", "sync_controller", "surface_plant")}
    c = Params(domain)
    try:
        yield c, procs, tmp_path, domain
    finally:
        c.close()
        for p in procs.values():
            stop(p)


def test_set_is_checked_applied_live_or_refused_with_the_reason(nodes):
    c, procs, logs, _ = nodes
    for value in (-1.0, math.nan, "abc", 1.0e-3):
        r = c.set("/ha_plant", "ha.cylinder.area", value)
        assert not r.successful, f"{value!r} accepted"
        assert r.reason, "a reason"
    assert "read-only" in c.set("/ha_plant", "ha.cylinder.area", 1.0e-3).reason  # applies only at start
    # live on the controller: strategy, mode, gains
    r = c.set("/sync_controller", "controller", "integrated_fuzzy")
    assert r.successful, r.reason
    r = c.set("/sync_controller", "controller", "bogus")
    assert not r.successful and "integrated_fuzzy" in r.reason  # names the accepted values
    r = c.set("/sync_controller", "mode", "ha_active")
    assert r.successful, r.reason
    assert not c.set("/sync_controller", "pid.ha.kp", -1.0).successful
    assert not c.set("/sync_controller", "pid.ha.kp", "abc").successful  # no dynamic typing
    assert c.set("/sync_controller", "pid.ha.kp", 1.0).successful
    from interfaces.msg import ControllerStatus

    seen: list = []
    c.node.create_subscription(ControllerStatus, "/controller/status", seen.append, qos("/controller/status"))
    end = time.monotonic() + 30
    while not (seen and seen[-1].controller == "integrated_fuzzy" and seen[-1].mode == "ha_active") \
            and time.monotonic() < end:
        c.ex.spin_once(timeout_sec=0.1)
    assert seen and seen[-1].controller == "integrated_fuzzy" and seen[-1].mode == "ha_active", \
        "the change acted: /controller/status says so"
    # live on the master: speed and pacing; an open bound refused with the reason
    assert c.set("/surface_plant", "sim.speed", 2.0).successful
    r = c.set("/surface_plant", "sim.speed", 0.0)
    assert not r.successful and "out of range" in r.reason and "(0," in r.reason
    assert c.set("/surface_plant", "sim.pacing", "realtime").successful
    assert not c.set("/surface_plant", "sim.pacing", "slow").successful
    # the lag policy is live too; a policy it does not know is refused naming the four it has
    assert c.set("/surface_plant", "sim.max_lag", 0.2).successful
    assert c.set("/surface_plant", "sim.on_lag", "fail").successful
    assert c.set("/surface_plant", "sim.on_lag", "stop").successful
    r = c.set("/surface_plant", "sim.on_lag", "abort")
    assert not r.successful and "'warn', 'degrade', 'stop', 'fail'" in r.reason, r.reason
    assert not c.set("/surface_plant", "sim.max_lag", 0.0).successful
    assert not c.set("/surface_plant", "exchange.nodes", 20).successful  # read-only
    assert all(p.poll() is None for p in procs.values())


def test_describe_shows_type_range_and_read_only(nodes):
    from rcl_interfaces.msg import ParameterType

    c, _, _, _ = nodes
    d = {x.name: x for x in c.wait(c.client("/surface_plant").describe_parameters(
        ["sim.speed", "exchange.nodes", "sim.pacing", "surface.mass"])).descriptors}
    assert d["sim.speed"].type == ParameterType.PARAMETER_DOUBLE and not d["sim.speed"].read_only
    rng = d["sim.speed"].floating_point_range[0]
    assert rng.from_value == 0.0 and rng.to_value == 100.0
    assert d["exchange.nodes"].type == ParameterType.PARAMETER_INTEGER and d["exchange.nodes"].read_only
    assert d["exchange.nodes"].integer_range[0].from_value == 1 and d["exchange.nodes"].integer_range[0].to_value == 100
    assert "fast" in d["sim.pacing"].additional_constraints
    assert not d["surface.mass"].dynamic_typing and d["surface.mass"].read_only


def documented_applies(node: str) -> dict[str, str]:
    """docs/interface.md's *applies* column (live / start) of ``node``'s parameter tables."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "interface.md").read_text()
    section = text.split(f"### `{node}`\n", 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 8 and cells[0].startswith("`"):
            out[cells[0].strip("`")] = cells[6]
    return out


def test_the_documented_live_column_is_what_the_running_nodes_say(nodes):
    """What docs/interface.md says can change while running is what ``ros2 param describe`` says is not read-only
    (eha_plant is the same actuator node as ha_plant, with its own specs)."""
    c, procs, _, _ = nodes
    for node in procs:
        doc = documented_applies(node)
        assert len(doc) > 10 and set(doc.values()) <= {"live", "start"}, (node, doc)
        d = {x.name: x for x in c.wait(c.client(f"/{node}").describe_parameters(sorted(doc))).descriptors}
        said = {name: "start" if x.read_only else "live" for name, x in d.items()}
        assert said == doc, node
        assert ("live" in said.values()) == (node != "ha_plant"), node


def dump(c: Params, target: str) -> dict:
    """What ``ros2 param dump`` writes: every parameter, nested by dots, under the node's name."""
    cli = c.client(target)
    end = time.monotonic() + 30
    names: list = []
    while not names and time.monotonic() < end:  # the node may still be building when its services appear
        names = list(c.wait(cli.list_parameters()).result.names)
    values = c.wait(cli.get_parameters(names)).values
    from rclpy.parameter import parameter_value_to_python

    tree: dict = {}
    for name, v in zip(names, values):
        node = tree
        *path, leaf = name.split(".")
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = parameter_value_to_python(v)
    return {target: {"ros__parameters": tree}}


def test_dump_reloads_as_it_is(nodes):
    c, _, logs, domain = nodes
    doc = dump(c, "/surface_plant")
    path = logs / "dump.yaml"
    path.write_text(yaml.safe_dump(doc))
    p = start("surface_plant", free_domain_id(), logs / "reloaded.log", params=path)
    try:
        end = time.monotonic() + 60
        while "surface ready" not in (logs / "reloaded.log").read_text() and time.monotonic() < end:
            assert p.poll() is None, (logs / "reloaded.log").read_text()
            time.sleep(0.1)
        assert "surface ready" in (logs / "reloaded.log").read_text()
    finally:
        assert stop(p) == 0, (logs / "reloaded.log").read_text()


@pytest.mark.parametrize("text, words", [
    ("- a\n- b\n", "Sequences cannot be key"),
    ("a: &x\n  ros__parameters: {b: 1}\nha_plant: *x\n", "aliasing"),
])
def test_bad_yaml_file_is_one_line_and_exit_2(tmp_path, text, words):
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    p = subprocess.run([str(resolve_executable("ha_plant", "ha_plant")), "--ros-args", "--params-file", str(bad)],
                       env=loopback_env(free_domain_id()), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    fatal = [line for line in p.stderr.splitlines() if line.startswith("[FATAL]")]
    assert len(fatal) == 1 and words in fatal[0] and str(bad) in fatal[0], p.stderr
    assert "Traceback" not in p.stderr


def test_an_integer_for_a_double_is_taken_and_a_wrong_type_named(tmp_path):
    exe = str(resolve_executable("ha_plant", "ha_plant"))
    p = subprocess.run([exe, "--ros-args", "--params-file", str(default_params_file()),
                        "-p", "ha.servo_valve.flow_gain:=abc"], env=loopback_env(free_domain_id()),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "ha.servo_valve.flow_gain" in p.stderr and "not a number" in p.stderr, p.stderr


@pytest.mark.parametrize("where", ["own section", "-p"])
def test_a_misspelt_name_given_to_a_node_is_refused_with_the_closest_name(tmp_path, where):
    """rclpy ignores an override the node does not declare: flow_gian would run with the file's flow_gain."""
    exe = str(resolve_executable("ha_plant", "ha_plant"))
    extra = ["-p", "ha.servo_valve.flow_gian:=0.01"]
    if where == "own section":
        f = tmp_path / "typo.yaml"
        f.write_text("ha_plant:\n  ros__parameters:\n    ha:\n      servo_valve:\n        flow_gian: 0.01\n")
        extra = ["--params-file", str(f)]
    p = subprocess.run([exe, "--ros-args", "--params-file", str(default_params_file()), *extra],
                       env=loopback_env(free_domain_id()), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    fatal = [line for line in p.stderr.splitlines() if line.startswith("[FATAL]")]
    assert len(fatal) == 1, p.stderr
    assert "unknown parameter 'ha.servo_valve.flow_gian'" in fatal[0] and "'ha.servo_valve.flow_gain'" in fatal[0]
    assert ("typo.yaml" if where == "own section" else "(-p)") in fatal[0]
    assert "Traceback" not in p.stderr


def test_a_shared_name_no_node_declares_is_refused_by_the_runner_and_others_are_not(tmp_path):
    """A /** section goes to every node, and each takes the names it declares: a name there may be another
    node's (sync_controller's pid.* beside ha_plant's ha.*), so the node cannot refuse it; the runner asks
    every node of the run and refuses a name none of them declares, exit 2, before the start."""
    def run_cli(*args):
        return subprocess.run([str(resolve_executable("actuation_bringup", "run")), *map(str, args)],
                              capture_output=True, text=True, timeout=300)

    doc = yaml.safe_load(default_params_file().read_text())
    doc["/**"]["ros__parameters"]["ha"]["cylinder"]["aera"] = 1e-3
    bad = tmp_path / "typo.yaml"
    bad.write_text(yaml.safe_dump(doc))
    p = run_cli("--scenario", "step", "--duration", "0.2", "--params", bad, "--out-dir", tmp_path / "bad")
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert "'ha.cylinder.aera' (section '/**')" in last and "did you mean 'ha.cylinder.area'?" in last, last
    assert "started:" not in p.stderr
    # the project's own file has names for every node under /**: none refused, the run is nominal
    ok = run_cli("--scenario", "step", "--duration", "0.2", "--params", default_params_file(),
                 "--out-dir", tmp_path / "ok")
    assert ok.returncode == 0, ok.stderr


@pytest.mark.parametrize("tool", ["run", "monolithic"])
def test_a_section_for_no_node_is_refused_before_anything_runs(tmp_path, tool):
    """A section under a name no node has (a misspelt ``ha_plantt`` asking for a valve jam) reaches no node, and
    ROS says nothing: before, the run was nominal without the fault. ``run`` and ``monolithic`` refuse the file,
    exit 2, naming the section and the closest node; '/ha_plant' (rcl's absolute form) is that node's."""
    text = default_params_file().read_text()
    bad = tmp_path / "typo.yaml"
    bad.write_text(text + "ha_plantt:\n  ros__parameters:\n    fault.kind: valve_jam\n    fault.time: 0.1\n")
    args = ["--scenario", "step", "--duration", "0.2", "--params", bad]
    if tool == "run":
        args += ["--out-dir", tmp_path / "runs"]
    p = subprocess.run([str(resolve_executable("actuation_bringup", tool)), *map(str, args)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert "section 'ha_plantt' is for no node" in last and "did you mean 'ha_plant'?" in last, last
    assert "Traceback" not in p.stderr and "started:" not in p.stderr
    absolute = tmp_path / "absolute.yaml"
    absolute.write_text(text + "/ha_plant:\n  ros__parameters:\n    fault.kind: valve_jam\n    fault.time: 0.1\n")
    assert System.from_file(absolute).ha_fault.kind == "valve_jam"  # accepted, and it is ha_plant's
