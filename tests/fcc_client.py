"""FCC clients for tests/test_fcc_contract.py, each run as its own process, using only the documented interface.

    python fcc_client.py MODE OUT.json [options]

Modes; the stream of valid demands goes at 100 Hz of simulated time (from ``/clock``) within
``--windows`` ("A-B,C-D" s), or with ``--lockstep`` one per ``/surface/state`` sample, stamped with its
time (for a controller with ``demand.lockstep``); its value is ``--position`` or, with ``--schedule``
("T:X,T:X,...", X in m or ``nan``), the value from each time T on:

- ``sender``: the stream alone, named ``--source``;
- ``stamps``: 10 mm at 100 Hz, and once each: a demand stamped 1000 s ahead, one stamped with the wall
  clock, one stamped older than the last; then 98 full-stroke jumps stamped 1000 s apart (the issue's
  rate-limit bypass);
- ``burst``: 10 mm at 100 Hz within ``--windows``, and 0.5 s after it starts a burst of ``--count`` demands
  within ``--seconds`` of wall-clock time (every tenth NaN: rejected), published with the topic table's QoS
  (depth 1000);

Every mode waits until DDS has matched its publisher with every subscription in the graph (the
controller's among them) before its first demand, records every ``/controller/status`` and writes
``{"sent": n, "first_seq": ..., "statuses": [...]}`` to OUT.json when the run finishes
(``/sim/status``) or after ``--wall-limit`` s.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import rclpy
from rclpy.node import Node

from actuation_core.ros import from_stamp, qos, to_stamp


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("sender", "stamps", "burst"))
    ap.add_argument("out")
    ap.add_argument("--source", default="")
    ap.add_argument("--position", type=float, default=0.01)
    ap.add_argument("--windows", default="0-inf", help="sender: when it sends, 'A-B,C-D' [s]")
    ap.add_argument("--count", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--schedule", default="")
    ap.add_argument("--lockstep", action="store_true")
    ap.add_argument("--wall-limit", type=float, default=300.0)
    a = ap.parse_args()
    rclpy.init()
    from interfaces.msg import ControllerStatus, Demand, SimStatus, SurfaceState  # noqa: PLC0415
    from rosgraph_msgs.msg import Clock  # noqa: PLC0415

    source = a.source or f"fcc_{a.mode}"
    node = Node(source)
    pub = node.create_publisher(Demand, "/fcc/demand", qos("/fcc/demand"))
    statuses: list[dict] = []
    state = {"t": -1.0, "t_ns": -1, "finished": False, "sent": 0, "seq": 0, "matched": False}

    def on_status(m) -> None:
        statuses.append({"wall": time.monotonic(), "t": from_stamp(m.header.stamp) * 1e-9, "fcc": m.fcc,
                         "demand": m.demand, "accepted": m.demands_accepted, "rejected": m.demands_rejected,
                         "lost": m.demands_lost, "last": m.last_rejection, "source": m.fcc_source,
                         "seq": m.fcc_seq, "rejected_source": m.rejected_source, "ha_alive": m.ha_alive,
                         "eha_alive": m.eha_alive, "lockstep_misses": m.lockstep_misses})

    node.create_subscription(ControllerStatus, "/controller/status", on_status, qos("/controller/status"))
    node.create_subscription(SimStatus, "/sim/status", lambda m: state.update(
        finished=state["finished"] or (m.state == SimStatus.STATE_FINISHED and state["t"] > 0)), qos("/sim/status"))

    def matched() -> bool:
        if not state["matched"]:
            subs = node.get_subscriptions_info_by_topic("/fcc/demand")
            state["matched"] = (any(i.node_name == "sync_controller" for i in subs)
                                and pub.get_subscription_count() >= len(subs))
        return state["matched"]

    def send(position: float, t_ns: int) -> None:
        d = Demand()
        d.header.stamp = to_stamp(max(0, t_ns))
        d.seq = state["seq"]
        d.position = position
        d.source = source
        pub.publish(d)
        state["seq"] += 1
        state["sent"] += 1
        state["last_send_wall"] = time.monotonic()

    windows = [tuple(float(x) for x in w.split("-")) for w in a.windows.split(",")]
    schedule = sorted((float(t), float(x)) for t, x in (i.split(":") for i in a.schedule.split(",") if i))

    def value(t: float) -> float:
        x = [x for at, x in schedule if at <= t + 1e-12]
        return (x[-1] if x else 0.0) if schedule else a.position

    if a.lockstep:
        def on_surface(m) -> None:
            t_ns = from_stamp(m.header.stamp)
            state.update(t_ns=t_ns, t=t_ns * 1e-9)
            while not matched():
                time.sleep(0.005)
            if any(lo <= state["t"] < hi for lo, hi in windows):
                send(value(state["t"]), t_ns)

        node.create_subscription(SurfaceState, "/surface/state", on_surface, qos("/surface/state"))
    else:
        node.create_subscription(Clock, "/clock", lambda m: state.update(t_ns=from_stamp(m.clock),
                                                                          t=from_stamp(m.clock) * 1e-9), qos("/clock"))
    next_t = 0.0
    once = {"ahead": 0.5, "wall": 0.6, "older": 0.7, "jumps": 0.8}
    burst_done = False
    started = time.monotonic()
    try:
        while rclpy.ok() and not state["finished"] and time.monotonic() - started < a.wall_limit:
            rclpy.spin_once(node, timeout_sec=0.001)
            if state["t"] < 0 or not matched():
                continue
            t, t_ns = state["t"], state["t_ns"]
            if a.lockstep:
                pass  # the stream goes with the surface samples
            elif any(lo <= t < hi for lo, hi in windows):
                while next_t <= t:  # the 100 Hz stream, every instant up to now
                    send(value(next_t), round(next_t * 1e9))
                    next_t += 0.01
            else:
                next_t = math.floor(t * 100.0 + 1.0) / 100.0
            if a.mode == "stamps":
                for what, when in list(once.items()):
                    if t < when:
                        continue
                    del once[what]
                    if what == "ahead":
                        send(0.02, t_ns + 1000 * 10 ** 9)
                    elif what == "wall":
                        send(0.02, time.time_ns())
                    elif what == "older":
                        send(0.02, t_ns - 5 * 10 ** 7)
                    else:
                        for k in range(1, 99):
                            send(0.1 if k % 2 else -0.1, t_ns + k * 1000 * 10 ** 9)
            if a.mode == "burst" and not burst_done and t >= windows[0][0] + 0.5:
                burst_done = True
                t0 = time.monotonic()
                for k in range(a.count):
                    while time.monotonic() - t0 < k * a.seconds / a.count:
                        pass
                    rclpy.spin_once(node, timeout_sec=0.0)  # keep /clock current: stamps follow the run
                    send(math.nan if k % 10 == 9 else a.position, max(state["t_ns"], round(next_t * 1e9) - 10 ** 7))
                next_t = math.floor(state["t"] * 100.0 + 1.0) / 100.0
                print(f"burst: {a.count} demands in {time.monotonic() - t0:.3f} s", flush=True)
        # the last statuses: until one sent well after the last demand (the controller publishes at least
        # once per wall-clock second), so the counters include every demand
        state["last_send_wall"] = state.get("last_send_wall", time.monotonic())
        end = time.monotonic() + 5.0
        while time.monotonic() < end and not (statuses and statuses[-1]["wall"] > state["last_send_wall"] + 1.5):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        with open(a.out, "w") as f:
            json.dump({"source": source, "sent": state["sent"], "statuses": statuses}, f)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
