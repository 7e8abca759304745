"""A misbehaving FCC, run as its own process by tests/test_fcc.py, using only the documented interface.

It holds a valid demand of 10 mm at 100 Hz (simulated time, from /clock) and, at fixed simulated
times, sends a NaN, an infinite demand, one beyond the stroke, one beyond the rate limit, a flood
of valid demands at 10 kHz for 2 s, and a few messages of a wrong type on /fcc/demand. It records
every /controller/status it receives and writes them to the JSON file given as argument.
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
BAD = {0.5: ("nan", math.nan), 0.6: ("inf", math.inf), 0.7: ("stroke", 0.5), 0.8: ("rate", -0.05)}
FLOOD = (3.2, 5.2)       # s of simulated time
FLOOD_RATE = 10000.0     # demands per second: 10 x the control rate
WRONG_TYPE_AT = 1.0      # a second FCC process with a wrong type, for about 4 s


def main() -> int:
    out = sys.argv[1]
    rclpy.init()
    from interfaces.msg import ControllerStatus, Demand  # noqa: PLC0415
    from rosgraph_msgs.msg import Clock  # noqa: PLC0415

    node = Node("fcc_abuse")
    demand_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    status_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = node.create_publisher(Demand, "/fcc/demand", demand_qos)
    statuses = []
    node.create_subscription(ControllerStatus, "/controller/status", lambda m: statuses.append(
        {"t": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, "fcc": m.fcc, "demand": m.demand,
         "accepted": m.demands_accepted, "rejected": m.demands_rejected, "last": m.last_rejection}), status_qos)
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

    def send(position: float, t: float) -> None:
        nonlocal seq
        d = Demand()
        d.header.stamp.sec = int(t)
        d.header.stamp.nanosec = int(round((t - int(t)) * 1e9)) % 1_000_000_000
        d.seq = seq
        d.position = position
        pub.publish(d)
        seq += 1

    try:
        last_t = -1.0
        while rclpy.ok() and time.monotonic() - started < 120:
            rclpy.spin_once(node, timeout_sec=0.0001)
            t = now["t"]
            if t < 0:
                continue
            if t >= 5.5 or (t == last_t and time.monotonic() - started > 100):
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
                while sent["flood"] < due:  # 10 kHz of wall-clock time (realtime pacing: of sim time)
                    send(VALID, t)
                    sent["flood"] += 1
            if t >= WRONG_TYPE_AT and wrong is None:
                # DDS refuses a second type on one topic within a process: another "FCC" process does it
                wrong = subprocess.Popen([sys.executable, "-c", WRONG_TYPE_FCC])
                sent["wrong_type"] = 200
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # collect the last statuses
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        if wrong is not None:
            wrong.wait(timeout=30)
        with open(out, "w") as f:
            json.dump({"sent": sent, "bad_sent": bad_sent, "statuses": statuses}, f)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
