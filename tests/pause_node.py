"""Pause a node of a run with SIGSTOP, then resume it with SIGCONT, as a loaded machine can; run by the tests.

    python tests/pause_node.py NODE AT SECONDS OUT.json

Follows ``/clock`` on its domain; at simulated time AT it stops the process of NODE that runs on the same
``ROS_DOMAIN_ID`` (found in /proc: this host only, a test's own processes), resumes it SECONDS of wall-clock
time later and writes the pid and the simulated times of both signals to OUT.json.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node

from actuation_core.ros import qos


def find_pid(name: str, domain: str) -> int:
    """The process whose command line runs executable ``name`` with ROS_DOMAIN_ID ``domain``."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            argv = (proc / "cmdline").read_bytes().split(b"\0")
            env = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(Path(a.decode(errors="replace")).name == name for a in argv[:2]) and \
                f"ROS_DOMAIN_ID={domain}".encode() in env:
            return int(proc.name)
    raise SystemExit(f"pause_node: no process '{name}' on ROS_DOMAIN_ID={domain}")


def main() -> int:
    name, at, seconds, out = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
    rclpy.init()
    from rosgraph_msgs.msg import Clock  # noqa: PLC0415

    node = Node("pauser")
    now = {"t": -1.0}
    node.create_subscription(Clock, "/clock", lambda m: now.update(t=m.clock.sec + m.clock.nanosec * 1e-9),
                             qos("/clock"))
    record = {}
    try:
        deadline = time.monotonic() + 120
        while now["t"] < at and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
        pid = find_pid(name, os.environ["ROS_DOMAIN_ID"])
        os.kill(pid, signal.SIGSTOP)
        record.update(pid=pid, stopped_at=now["t"])
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        os.kill(pid, signal.SIGCONT)
        record["resumed_at"] = now["t"]
    finally:
        Path(out).write_text(json.dumps(record))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
