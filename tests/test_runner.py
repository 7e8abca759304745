"""The runner and the nodes against bad input and failing nodes (every node its own process)."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

import pytest
import yaml

from actuation_core.params import default_params_file
from actuation_bringup.runner import (RunConfig, RunError, free_domain_id, loopback_env, resolve_executable,
                                    run_scenario)


def bad_params(tmp_path, path: list[str], value):
    doc = yaml.safe_load(default_params_file().read_text())
    node = doc["/**"]["ros__parameters"]
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    out = tmp_path / "params.yaml"
    out.write_text(yaml.safe_dump(doc))
    return out


@pytest.mark.parametrize("path, value, words", [
    (["ha", "cylinder", "area"], -1.47e-3, "out of range"),
    (["eha", "motor", "resistance"], "abc", "is not a number"),
    (["surface", "mass"], KeyError, "is missing"),
    (["ha", "servo_valve", "flow_gain"], float("nan"), "not finite"),
])
def test_node_refuses_bad_parameter_file(tmp_path, path, value, words):
    params = bad_params(tmp_path, path, value)
    pkg = {"ha": "ha_plant", "eha": "eha_plant", "surface": "surface_plant"}[path[0]]
    exe = resolve_executable(pkg, pkg)
    p = subprocess.run([str(exe), "--ros-args", "--params-file", str(params)], env=loopback_env(77),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    name = ".".join(path)
    assert f"parameter '{name}'" in p.stderr and words in p.stderr
    assert "expected" in p.stderr  # names the accepted range
    assert "Traceback" not in p.stderr


def test_runner_names_a_node_that_refuses_to_start(tmp_path):
    """A node that refuses its parameters before the start is bad input (RunError, exit 2 on the command line),
    naming the node, the parameter and its range; nothing of the run is left running."""
    params = bad_params(tmp_path, ["surface", "damping"], -1.0)  # only surface_plant reads surface.*
    with pytest.raises(RunError) as e:
        run_scenario(RunConfig(scenario="step", duration=0.5, params_file=params, out_dir=tmp_path, quiet=True))
    msg = str(e.value)
    assert msg.startswith("surface_plant refused its parameters:") and "surface.damping" in msg, msg
    assert "[0, 1e+08] N*s/m" in msg and "\n" not in msg
    left = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and str(params) in (proc / "cmdline").read_bytes().decode(errors="replace"):
                left.append(proc.name)
        except OSError:
            pass  # gone meanwhile
    assert not left, f"processes of the run still running: {left}"


def test_runner_stops_everything_when_a_node_dies(tmp_path):
    """sync_controller killed: the run cannot go on (failed, exit 1), and nothing is left running."""
    res = run_scenario(RunConfig(scenario="step", duration=5.0, out_dir=tmp_path, quiet=True,
                                 kill=[("sync_controller", 0.5)]))
    assert res.verdict == "failed" and res.exit_code == 1, res.text()
    assert "sync_controller" in res.message and "-9" in res.message and "node_failed" in res.kinds("failed")
    assert res.exit_codes["sync_controller"] == -9
    assert all(code is not None for code in res.exit_codes.values()), "no process left running"


def test_runner_command_line_exit_codes(tmp_path):
    exe = resolve_executable("actuation_bringup", "run")
    bad = subprocess.run([str(exe), "--scenario", "step", "--duration", "0.2", "--out-dir", str(tmp_path),
                          "--kill", "nobody@0.1"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "nobody" in bad.stderr
    ok = subprocess.run([str(exe), "--scenario", "step", "--duration", "0.2", "--out-dir", str(tmp_path)],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert "finished" in ok.stderr


def test_unknown_scenario_is_refused(tmp_path):
    with pytest.raises(RunError, match="unknown scenario 'gust'"):
        run_scenario(RunConfig(scenario="gust", out_dir=tmp_path))


def test_nodes_start_in_any_order(tmp_path):
    res = run_scenario(RunConfig(scenario="step", duration=0.3, out_dir=tmp_path, quiet=True, reverse=True,
                                 stagger=0.7))
    assert res.ok, res.message


def test_start_timeout_names_who_is_missing(tmp_path):
    res = run_scenario(RunConfig(scenario="step", duration=0.3, out_dir=tmp_path, quiet=True,
                                 omit=("eha_plant",), start_timeout=20.0))  # the others are up by then, even loaded
    assert not res.ok
    assert "not ready after 20 s" in res.message
    assert "eha_plant (publisher of /eha/interface_map)" in res.message
    assert "ha_plant (publisher of /ha/interface_map)" not in res.message
    assert all(code is not None for code in res.exit_codes.values())


def test_master_services_answer_success_or_a_reason(tmp_path):
    """surface_plant alone: /sim/start names who is missing, /sim/stop says it is not running, /sim/reset works."""
    import rclpy
    from interfaces.srv import Start
    from std_srvs.srv import Trigger

    from actuation_bringup.runner import free_domain_id

    domain = free_domain_id()
    exe = resolve_executable("surface_plant", "surface_plant")
    proc = subprocess.Popen([str(exe), "--ros-args", "--params-file", str(default_params_file())],
                            env=loopback_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, args=[])
    try:
        node = rclpy.create_node("service_probe", context=ctx)
        answers = {}
        for name, typ, req in (("/sim/start", Start, Start.Request(duration=1.0)),
                               ("/sim/stop", Trigger, Trigger.Request()), ("/sim/reset", Trigger, Trigger.Request())):
            client = node.create_client(typ, name)
            assert client.wait_for_service(timeout_sec=30.0), name
            ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            # the first reply after discovery can be lost (the server's reply writer has not yet matched
            # this client's reader); every request here is idempotent, so ask again, as the runner does
            for _ in range(3):
                fut = client.call_async(req)
                ex.spin_until_future_complete(fut, timeout_sec=10.0)
                if fut.done():
                    break
            ex.remove_node(node)
            assert fut.done(), f"{name}: no answer to 3 requests of 10 s each"
            answers[name] = fut.result()
        assert not answers["/sim/start"].success
        assert "waiting for: " in answers["/sim/start"].message and "ha_plant" in answers["/sim/start"].message
        assert not answers["/sim/stop"].success and answers["/sim/stop"].message == "not running"
        assert answers["/sim/reset"].success and "waiting for /sim/start" in answers["/sim/reset"].message
    finally:
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(2)
        proc.wait(timeout=15)
    assert proc.returncode == 0


HUNG_NODE = '''
import sys, time
from rclpy.node import Node
from actuation_core.ros import run

class Hung(Node):
    def __init__(self):
        super().__init__("hung")
        self.create_timer(0.1, self.tick)

    def tick(self):
        print("hung: stuck in a callback", flush=True)
        while True:  # a callback that never returns, whatever signal comes
            try:
                time.sleep(10)
            except KeyboardInterrupt:
                pass

sys.exit(run(Hung))
'''


GIL_HOLDER = HUNG_NODE.replace("""        while True:  # a callback that never returns, whatever signal comes
            try:
                time.sleep(10)
            except KeyboardInterrupt:
                pass""", """        sum(range(10 ** 15))  # C code that holds the GIL: no Python thread, no Python signal handler runs""")


def start_script(tmp_path: Path, name: str, source: str, ready: str):
    """``source`` run as its own process (the runner's _Proc, its log in tmp_path) once its log shows ``ready``."""
    import sys

    from actuation_bringup.runner import _Proc

    script = tmp_path / f"{name}.py"
    script.write_text(source)
    log = tmp_path / f"{name}.log"
    proc = _Proc(name, [sys.executable, str(script)], loopback_env(free_domain_id()), log)
    deadline = time.monotonic() + 60
    while ready not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert ready in log.read_text(), log.read_text()
    return proc, log


def test_a_node_holding_the_gil_is_stopped_and_its_log_says_where(tmp_path):
    """The runner's stop sequence on a node whose Python threads cannot run (its watchdog cannot either):
    before SIGTERM it sends SIGUSR1, on which the node prints its stacks at C level into its log; the run's
    failure message carries that log's tail."""
    from actuation_bringup.runner import _stop

    proc, log = start_script(tmp_path, "held", GIL_HOLDER, "stuck in a callback")
    _stop([proc])
    assert proc.p.returncode == -9  # nothing but SIGKILL ends it
    text = log.read_text()
    assert "in tick" in text and "held.py" in text, text  # the stack names the callback that holds the GIL


def test_a_node_stuck_after_a_signal_leaves_with_its_stacks(tmp_path):
    """The exit watchdog of actuation_core.ros.run: SIGINT to a node whose callback never returns; the process
    leaves within EXIT_GRACE (4.5 s, under the runner's 5 s before SIGTERM) and prints where it hung."""
    import signal
    import sys

    script = tmp_path / "hung.py"
    script.write_text(HUNG_NODE)
    p = subprocess.Popen([sys.executable, str(script)], env=loopback_env(free_domain_id()), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    try:
        assert "stuck in a callback" in p.stdout.readline()
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    from actuation_core.ros import EXIT_HUNG

    assert p.returncode == EXIT_HUNG  # not 0: the hang is the node's to report
    assert "still running 4 s after the shutdown began" in out, out
    assert "in tick" in out  # the stack names the stuck callback


CLEANUP_HOLDER = """
import sys
from rclpy.node import Node
from actuation_core.ros import run

class Holder(Node):
    def __init__(self):
        super().__init__("holder")
        self.create_timer(0.1, lambda: print("holder: spinning", flush=True))

    def close(self):
        print("holder: closing", flush=True)
        sum(range(10 ** 15))  # clean-up stuck in C with the GIL held, as DDS teardown in destroy_node was seen to

sys.exit(run(Holder))
"""


def test_a_clean_up_that_holds_the_gil_ends_by_the_teardown_alarm_with_its_stacks(tmp_path):
    """actuation_core.ros bounds the clean-up at C level: a node whose clean-up never gives the GIL back (its
    exit watchdog cannot run) leaves by SIGALRM within TEARDOWN_LIMIT of SIGINT, before the runner's 5 s grace, and
    faulthandler's C thread printed the stacks first; the runner reports that exit as hung_at_exit (INFO)."""
    import signal

    from actuation_core.ros import TEARDOWN_LIMIT, TEARDOWN_SIGNAL
    from actuation_bringup.runner import _stop

    proc, log = start_script(tmp_path, "holder", CLEANUP_HOLDER, "holder: spinning")
    t0 = time.monotonic()
    notes = _stop([proc])
    left = time.monotonic() - t0
    text = log.read_text()
    assert proc.p.returncode == -TEARDOWN_SIGNAL, (proc.p.returncode, text)
    assert notes == [], notes  # SIGINT's grace was enough: no SIGTERM, no SIGKILL
    assert left > TEARDOWN_LIMIT - 0.5, left  # it waited for the alarm (the clean-up never returned)
    assert "holder: closing" in text and "in close" in text, text  # faulthandler's stacks name the stuck clean-up
    assert signal.Signals(-proc.p.returncode) is signal.SIGALRM
    # the runner's judgement of that exit after a run: reported with the stacks, the run not tainted by it
    from actuation_core.verdict import NOMINAL, Verdict
    from actuation_bringup.runner import _Run

    judge = object.__new__(_Run)
    judge.verdict, judge.lost, judge.killed = Verdict(), [], {}
    judge._judge_exits([proc], notes)
    assert [(r.level, r.kind, r.source) for r in judge.verdict.reasons] == [("info", "hung_at_exit", "holder")]
    assert "SIGALRM" in judge.verdict.reasons[0].detail and "in close" in judge.verdict.reasons[0].detail
    assert judge.verdict.verdict == NOMINAL
