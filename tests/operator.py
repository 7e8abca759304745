"""An operator, run as its own process by the tests: calls the documented services at simulated times.

    python tests/operator.py OUT.json 2.5:/controller/set_mode:ha_active 3.5:/controller/set_mode:active_active

Writes the answers (time requested, time answered in simulated seconds, success, message) to OUT.json.
"""
from __future__ import annotations

import json
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy


def main() -> int:
    out, calls = sys.argv[1], [c.split(":", 2) for c in sys.argv[2:]]
    rclpy.init()
    from interfaces.srv import SelectController, SetMode  # noqa: PLC0415
    from rosgraph_msgs.msg import Clock  # noqa: PLC0415
    from std_srvs.srv import Trigger  # noqa: PLC0415

    node = Node("operator")
    now = {"t": -1.0}
    node.create_subscription(Clock, "/clock", lambda m: now.update(t=m.clock.sec + m.clock.nanosec * 1e-9),
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    clients = {"/controller/set_mode": (node.create_client(SetMode, "/controller/set_mode"), "mode"),
               "/controller/select": (node.create_client(SelectController, "/controller/select"), "controller"),
               "/sim/stop": (node.create_client(Trigger, "/sim/stop"), None),
               "/sim/reset": (node.create_client(Trigger, "/sim/reset"), None)}
    answers = []
    deadline = time.monotonic() + 120
    try:
        # a request sent before discovery has matched the server is lost: wait for every server first
        for service in {c[1] for c in calls}:
            if not clients[service][0].wait_for_service(timeout_sec=60.0):
                raise SystemExit(f"operator: service {service} did not appear within 60 s")
        for when, service, value in sorted(calls, key=lambda c: float(c[0])):
            while now["t"] < float(when) and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.01)
            client, field = clients[service]
            req = client.srv_type.Request()
            if field is not None:
                setattr(req, field, value)
            fut = client.call_async(req)
            rclpy.spin_until_future_complete(node, fut, timeout_sec=10.0)
            res = fut.result()
            answers.append({"requested": float(when), "answered": now["t"], "service": service, "value": value,
                            "success": bool(res and res.success), "message": res.message if res else "no answer"})
    finally:
        with open(out, "w") as f:
            json.dump(answers, f)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
