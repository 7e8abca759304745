"""A misbehaving FCC, run as its own process by tests/test_fcc.py, using only the documented interface.

It holds a valid demand of 10 mm at 100 Hz (simulated time, from /clock) and, at fixed simulated
times up to 5 s, sends a NaN, an infinite demand, one beyond the stroke, a jump of 60 mm for one sample (the
rate limiter follows it for those 10 ms, then comes back), a flood of 20000 valid demands at 10 kHz
published with a depth-10 writer (whose overflow the controller counts as lost), and a few messages
of a wrong type on /fcc/demand. It waits until its publisher has matched the controller's
subscription before its first demand, records every /controller/status it receives and writes them,
with what it sent, to the JSON file given as argument.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

WRONG_TYPE_FCC = """
import time, rclpy
from std_msgs.msg import Float64
rclpy.init()
node = rclpy.create_node("fcc_wrong_type")
pub = node.create_publisher(Float64, "/fcc/demand", 10)
for _ in range(200):
    pub.publish(Float64(data=123.0))
    rclpy.spin_once(node, timeout_sec=0.02)
node.destroy_node()
rclpy.try_shutdown()
"""
VALID = 0.01
BAD = {0.5: ("nan", math.nan), 0.6: ("inf", math.inf), 0.7: ("stroke", 0.5), 0.8: ("jump", -0.05)}
FLOOD = (3.2, 4.7)       # s of simulated time
FLOOD_RATE = 10000.0     # demands per wall-clock second: 10 x the control rate
FLOOD_MAX = 20000        # at most (2 s at 10 kHz, however slow the machine runs the simulation)
STOP = 5.0               # s of simulated time: the last demand; the run goes on to 6 s, so the
                         # controller takes and counts everything before its last status
WRONG_TYPE_AT = 1.0      # a second FCC process with a wrong type, for about 4 s


def main() -> int:
    out = sys.argv[1]
    rclpy.init()
    from interfaces.msg import ControllerStatus, Demand  # noqa: PLC0415
    from rosgraph_msgs.msg import Clock  # noqa: PLC0415

    node = Node("fcc_abuse")
    # depth 10, not the documented 5000: the flood overflows this writer's history, which must show as lost
    demand_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    status_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(Demand, "/fcc/demand", demand_qos)
    statuses = []
    node.create_subscription(ControllerStatus, "/controller/status", lambda m: statuses.append(
        {"t": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, "fcc": m.fcc, "demand": m.demand,
         "accepted": m.demands_accepted, "rejected": m.demands_rejected, "lost": m.demands_lost,
         "last": m.last_rejection, "wall": time.monotonic()}), status_qos)
    now = {"t": -1.0}
    node.create_subscription(Clock, "/clock", lambda m: now.update(t=m.clock.sec + m.clock.nanosec * 1e-9),
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    sent = {"valid": 0, "flood": 0, "wrong_type": 0}
    bad_sent = []
    seq = 0
    next_valid = 0.0
    wrong = None
    flood_start = None
    started = time.monotonic()
    match = {"done": False}

    def matched() -> bool:
        if not match["done"]:
            subs = node.get_subscriptions_info_by_topic("/fcc/demand")
            match["done"] = any(i.node_name == "sync_controller" for i in subs) and \
                pub.get_subscription_count() >= len(subs)
        return match["done"]

    def send(position: float, t: float) -> None:
        nonlocal seq
        d = Demand()
        d.header.stamp.sec = int(t)
        d.header.stamp.nanosec = int(round((t - int(t)) * 1e9)) % 1_000_000_000
        d.seq = seq
        d.position = position
        d.source = "fcc_abuse"
        pub.publish(d)
        seq += 1
        sent["last_wall"] = time.monotonic()

    try:
        last_t = -1.0
        while rclpy.ok() and time.monotonic() - started < 120:
            rclpy.spin_once(node, timeout_sec=0.0001)
            t = now["t"]
            if t < 0 or not matched():
                continue
            if t >= STOP or (t == last_t and time.monotonic() - started > 100):
                break
            last_t = t
            while next_valid <= t:
                send(VALID, next_valid)
                sent["valid"] += 1
                next_valid += 0.01
            for when, (name, value) in list(BAD.items()):
                if t >= when:
                    send(value, t)
                    bad_sent.append(name)
                    del BAD[when]
            if FLOOD[0] <= t < FLOOD[1]:
                if flood_start is None:
                    flood_start = time.monotonic()
                due = int((time.monotonic() - flood_start) * FLOOD_RATE)
                while sent["flood"] < min(due, FLOOD_MAX):  # 10 kHz of wall-clock time
                    send(VALID, t)
                    sent["flood"] += 1
            if t >= WRONG_TYPE_AT and wrong is None:
                # DDS refuses a second type on one topic within a process: another "FCC" process does it
                wrong = subprocess.Popen([sys.executable, "-c", WRONG_TYPE_FCC])
                sent["wrong_type"] = 200
        end = time.monotonic() + 5.0  # the last statuses: one well after the last demand
        while time.monotonic() < end and not (statuses and statuses[-1]["wall"] > sent.get("last_wall", 0) + 1.5):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if wrong is not None:
            wrong.wait(timeout=30)
        with open(out, "w") as f:
            json.dump({"sent": sent, "bad_sent": bad_sent, "total": seq, "statuses": statuses}, f)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
