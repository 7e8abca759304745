"""A hostile process on the run's domain, run by the tests: it injects traffic into the lock-step.

    python tests/hostile.py ACTION OUT.json

It follows ``/surface/state`` to learn the run's id, the current step and the surface position, and
copies them into what it sends (the most dangerous variant: the run id and stamp checks alone do not
catch it). ACTION, at simulated times:

- ``nan_map``: at 0.5 s, one ``/ha/interface_map`` with NaN forces, stamped 20 steps ahead;
- ``ahead_commands``: from 0.5 s, every 10 ms a full-scale ``/actuators/command`` stamped 200 ms ahead (far
  enough that it still is ahead when it arrives, however much this process lags behind the run);
- ``start_midrun``: at 1.0 s an ``InterfaceTrajectory`` with nodes = 0 with the run's id, and right after
  it one with another run's id;
- ``wrong_stamp_traj``: at 1.0 s one ``/surface/interface_trajectory`` stamped 0.5 s ahead.

It writes what it sent (and the run ids it saw) to OUT.json when the run finishes.
"""
from __future__ import annotations

import json
import math
import sys
import time

import rclpy
from rclpy.node import Node

from actuation_core.ros import float_array, qos, to_stamp

STEP_NS = 1_000_000


def main() -> int:
    action, out = sys.argv[1], sys.argv[2]
    rclpy.init()
    from interfaces.msg import ActuatorCommand, InterfaceMap, InterfaceTrajectory, SimStatus, SurfaceState  # noqa

    node = Node("hostile")
    seen = {"t_ns": -1, "seq": 0, "run_id": 0, "position": 0.0, "state": None}
    run_ids: set[int] = set()

    def on_state(m) -> None:
        t_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        rid = getattr(m, "run_id", 0)
        run_ids.add(rid)
        if t_ns >= seen["t_ns"]:
            seen.update(t_ns=t_ns, seq=m.seq, run_id=rid, position=m.position)

    node.create_subscription(SurfaceState, "/surface/state", on_state, qos("/surface/state"))
    node.create_subscription(SimStatus, "/sim/status", lambda m: seen.update(state=m.state), qos("/sim/status"))
    pubs = {"map": node.create_publisher(InterfaceMap, "/ha/interface_map", qos("/ha/interface_map")),
            "cmd": node.create_publisher(ActuatorCommand, "/actuators/command", qos("/actuators/command")),
            "traj": node.create_publisher(InterfaceTrajectory, "/surface/interface_trajectory",
                                          qos("/surface/interface_trajectory"))}
    sent: list[dict] = []

    def stamp_run(msg, t_ns: int, seq: int, run_id: int | None = None) -> None:
        msg.header.stamp = to_stamp(t_ns)
        msg.seq = seq
        if hasattr(msg, "run_id"):
            msg.run_id = seen["run_id"] if run_id is None else run_id

    def nan_map() -> None:
        m = InterfaceMap()
        ahead = 20
        stamp_run(m, seen["t_ns"] + ahead * STEP_NS, seen["seq"] + ahead)
        m.header.frame_id = "ha"
        m.step, m.nodes = 1e-3, 10
        m.force_start = math.nan
        m.offset = float_array([math.nan] * 10)
        m.command_gain = float_array([0.0] * 10)
        m.state = float_array([0.0] * 3)
        pubs["map"].publish(m)

    def ahead_command() -> None:
        c = ActuatorCommand()
        stamp_run(c, seen["t_ns"] + 200 * STEP_NS, seen["seq"] + 200)
        c.step, c.ha_current, c.eha_voltage = 1e-3, 0.1, 540.0
        pubs["cmd"].publish(c)

    def start(run_id: int | None) -> None:
        tr = InterfaceTrajectory()
        stamp_run(tr, 0, 0, run_id)
        tr.nodes, tr.step, tr.next_step, tr.next_nodes = 0, 0.0, 1e-3, 10
        pubs["traj"].publish(tr)

    def wrong_stamp() -> None:
        tr = InterfaceTrajectory()
        stamp_run(tr, seen["t_ns"] + 500 * STEP_NS, seen["seq"] + 1)
        tr.step, tr.nodes, tr.next_step, tr.next_nodes = 1e-3, 10, 1e-3, 10
        tr.position = float_array([seen["position"]] * 10)
        pubs["traj"].publish(tr)

    plans = {
        "nan_map": [(0.5, "map", nan_map)],
        "ahead_commands": [(0.5 + 0.01 * i, "cmd", ahead_command) for i in range(50)],
        # both at 1.0 s: a hostile that lags the run under load (it follows /surface/state at 1 kHz) may see
        # the run's end before it sees 1.2 s, and then sends nothing more (seen in a CI run at load 10)
        "start_midrun": [(1.0, "traj", lambda: start(None)), (1.0, "traj", lambda: start(0x0BAD_0000_0000_0001))],
        "wrong_stamp_traj": [(1.0, "traj", wrong_stamp)],
    }
    plan = list(plans[action])
    deadline = time.monotonic() + 180
    try:
        # the publisher must be matched by the nodes it targets before it sends (else the message is lost)
        need = {"map": 1, "cmd": 3, "traj": 2}
        while rclpy.ok() and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.001)
            if seen["state"] is not None and seen["state"] >= SimStatus.STATE_FINISHED and seen["t_ns"] > 0:
                break
            if plan and seen["t_ns"] >= plan[0][0] * 1e9:
                _, topic, act = plan.pop(0)
                if pubs[topic].get_subscription_count() < need[topic]:
                    print(f"hostile: {topic} publisher matched only {pubs[topic].get_subscription_count()} "
                          f"subscriptions", file=sys.stderr, flush=True)
                act()
                sent.append({"at_ns": seen["t_ns"], "topic": topic, "run_id": seen["run_id"]})
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        with open(out, "w") as f:
            json.dump({"sent": sent, "run_ids": sorted(run_ids), "left": len(plan)}, f)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
