"""The two-hop exchange's ordering rules, driven deterministically (no timing): messages handed to the nodes'
callbacks in a chosen order, in a process of their own on its own domain.

With two hops the controller has the states at t_k + h as soon as the surface has solved, so an actuator can
get the next step's command before its own trajectory. The end-to-end suites meet that order only when the
machine's timing produces it; here every order is forced:

- an actuator keeps one command of the next step (stamp t_k + h, seq k + 1) that came before it advanced, and
  applies it there (before this rule: held back as "ahead", never applied, the run deadlocked until a stand-in);
- a second such command is a duplicate; one stamped further ahead is held back, never applied, and reported
  when the actuator has passed its step (or the run ends);
- surface_plant takes an actuator for lost only from step 2 on, and only while the controller's command of the
  step has come: counted from its arrival.
"""
from __future__ import annotations

import json
import subprocess
import sys

from actuation_core.ros import loopback_env
from actuation_bringup.runner import free_domain_id

H_NS = 1_000_000
NODES = 10

ACTUATOR = r"""
import json, sys
import rclpy
from actuation_core.params import default_params_file
rclpy.init(args=["x", "--ros-args", "--params-file", str(default_params_file())])
from actuation_core.actuator_node import ActuatorNode
from actuation_core.ros import set_stamp
from ha_plant.node import SPEC
from interfaces.msg import ActuatorCommand, ActuatorState, InterfaceTrajectory

H_NS, N, RUN = %(h_ns)d, %(nodes)d, (0x5EED << 32) | 7
node = ActuatorNode(SPEC)
out = {"advanced": [], "rejects": []}
publish = node._publish
def spy(next_step, next_nodes):
    out["advanced"].append([node._k, node._t_ns, node._u])
    publish(next_step, next_nodes)
node._publish = spy
reject = node.guard.reject
def spy_reject(topic, reason, detail):
    out["rejects"].append([topic, reason])
    reject(topic, reason, detail)
node.guard.reject = spy_reject

def traj(k, last=False):
    m = InterfaceTrajectory()
    set_stamp(m.header.stamp, k * H_NS)
    m.seq, m.run_id = k, RUN
    m.step, m.nodes = (0.0, 0) if k == 0 else (H_NS * 1e-9, N)
    m.position = [] if k == 0 else [1e-5 * k] * N
    m.next_step, m.next_nodes = (H_NS * 1e-9, 0 if last else N)
    return m

def cmd(k, current):
    m = ActuatorCommand()
    set_stamp(m.header.stamp, k * H_NS)
    m.seq, m.run_id, m.step, m.ha_current = k, RUN, H_NS * 1e-9, current
    m.ha_mode = m.eha_mode = ActuatorState.MODE_ACTIVE
    return m

for what, k, *rest in json.loads(sys.argv[1]):
    if what == "traj":
        node._on_trajectory(traj(k, *rest))
    else:
        node._on_command(cmd(k, *rest))
out["k"] = node._k
print("RESULT " + json.dumps(out), flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def run_script(script: str, *args: str) -> dict:
    """``script`` in a Python process of its own on a domain of its own: the JSON of its ``RESULT`` line."""
    p = subprocess.run([sys.executable, "-c", script, *args], env=loopback_env(free_domain_id()),
                       capture_output=True, text=True, timeout=120)
    lines = [line for line in p.stdout.splitlines() if line.startswith("RESULT ")]
    assert p.returncode == 0 and lines, (p.returncode, p.stdout[-2000:], p.stderr[-3000:])
    return json.loads(lines[-1][len("RESULT "):])


def drive_actuator(events: list) -> dict:
    """ha_plant's node fed ``events`` ([("traj", k[, last]) | ("cmd", k, current)], in that order)."""
    return run_script(ACTUATOR % {"h_ns": H_NS, "nodes": NODES}, json.dumps(events))


def test_the_next_steps_command_before_the_trajectory_is_kept_and_applied_there():
    out = drive_actuator([("traj", 0), ("cmd", 0, 1e-3),
                          ("cmd", 1, 2e-3),            # early: the actuator is still at step 0
                          ("traj", 1),                 # advances with step 0's command, keeps step 1's
                          ("traj", 2),                 # advances at once with the kept command: no wait
                          ("cmd", 2, 3e-3), ("traj", 3, True)])
    assert out["advanced"] == [[0, 0, 0.0], [1, H_NS, 1e-3], [2, 2 * H_NS, 2e-3], [3, 3 * H_NS, 3e-3]], out
    assert out["rejects"] == [] and out["k"] == 3, out


def test_a_second_early_command_is_a_duplicate_and_one_further_ahead_is_never_applied():
    out = drive_actuator([("traj", 0), ("cmd", 0, 1e-3),
                          ("cmd", 1, 2e-3), ("cmd", 1, 9.0),  # the second one for step 1: rejected, not applied
                          ("cmd", 3, 9.0),                    # two steps ahead of step 0: held back
                          ("traj", 1), ("traj", 2),
                          ("cmd", 2, 3e-3), ("traj", 3),      # at step 3 the held one is not applied ...
                          ("cmd", 3, 4e-3), ("traj", 4, True)])  # ... the run's own is; the held one is reported
    assert [a[2] for a in out["advanced"]] == [0.0, 1e-3, 2e-3, 3e-3, 4e-3], out
    assert out["rejects"] == [["/actuators/command", "duplicate"],
                              ["/actuators/command", "stamp ahead of the step"]], out


def test_without_the_current_steps_command_the_early_one_waits():
    """The next step's command alone does not advance the step: the current one is still missing."""
    out = drive_actuator([("traj", 0), ("cmd", 1, 2e-3), ("traj", 1)])
    assert out["advanced"] == [[0, 0, 0.0]] and out["k"] == 0, out


SURFACE = r"""
import copy, json, time
import rclpy
from rclpy.parameter import Parameter
from actuation_core.params import default_params_file
rclpy.init(args=["x", "--ros-args", "--params-file", str(default_params_file())])
from actuation_core.actuator_node import ActuatorNode
from actuation_core.ros import set_stamp
from eha_plant.node import SPEC as EHA
from ha_plant.node import SPEC as HA
from interfaces.msg import ActuatorCommand, ActuatorState
from surface_plant.node import SurfaceNode

TIMEOUT = %(timeout)r
surface, ha, eha = SurfaceNode(), ActuatorNode(HA), ActuatorNode(EHA)
assert surface.set_parameters([Parameter("sim.peer_timeout", value=TIMEOUT)])[0].successful
outbox = {"traj": [], "ha": [], "eha": []}  # what each published (copies: the nodes reuse their messages)
def tap(pub, box):
    send = pub.publish
    pub.publish = lambda m: (outbox[box].append(copy.deepcopy(m)), send(m))
tap(surface.pub_traj, "traj"); tap(ha._pub_map, "ha"); tap(eha._pub_map, "eha")
actuators = {"ha": ha, "eha": eha}

def trajectory(k, to):
    m = next(t for t in outbox["traj"] if t.seq == k)
    for w in to:
        actuators[w]._on_trajectory(m)

def map_(w, k):
    surface._on_map(w, next(m for m in outbox[w] if m.seq == k))

def command(k, to):
    m = ActuatorCommand()
    set_stamp(m.header.stamp, k * surface.h_ns)
    m.seq, m.run_id, m.step, m.ha_current, m.eha_voltage = k, surface.run_id, surface.h, 1e-4 * k, 0.5 * k
    m.ha_mode = m.eha_mode = ActuatorState.MODE_ACTIVE
    for w in to:
        (surface if w == "surface" else actuators[w])._on_command(m)

def watch(label):
    surface._watch_peers()
    seen.append([label, surface.k, sorted(surface.substitutes)])

seen = []
surface.duration = 0.02
surface._start()                                   # step 0: trajectory of the start
trajectory(0, ["ha", "eha"]); map_("ha", 0); map_("eha", 0)
command(0, ["surface", "ha", "eha"])               # step 0 solved: surface at k = 1
trajectory(1, ["eha"]); map_("eha", 1)             # ha_plant has not advanced: its map of step 1 is missing
command(1, ["surface", "eha"])
time.sleep(TIMEOUT * 1.2)
watch("k=1, ha's map late past the timeout")       # step 1: an actuator may not have found the controller yet
trajectory(1, ["ha"]); map_("ha", 1)               # it comes: step 1 solved, surface at k = 2
trajectory(2, ["eha"]); map_("eha", 2)
time.sleep(TIMEOUT * 1.2)
watch("k=2, ha's map and the command missing")    # the controller is late too: not the actuator's fault
command(2, ["surface", "eha"])
watch("k=2, the command just came")                # lateness counted from the command's arrival
time.sleep(TIMEOUT * 1.2)
watch("k=2, ha's map late past the timeout after the command")
print("RESULT " + json.dumps({"seen": seen, "stood_in": list(surface.stood_in)}), flush=True)
for n in (surface, ha, eha):
    n.destroy_node()
rclpy.try_shutdown()
"""


def test_the_surface_takes_an_actuator_for_lost_only_from_step_2_and_only_after_the_command():
    out = run_script(SURFACE % {"timeout": 0.5})
    assert out["seen"] == [["k=1, ha's map late past the timeout", 1, []],
                           ["k=2, ha's map and the command missing", 2, []],
                           ["k=2, the command just came", 2, []],
                           ["k=2, ha's map late past the timeout after the command", 3, ["ha"]]], out
    assert out["stood_in"] == ["ha"], out
