"""Synthetic publisher of every topic of the system, for tests and benchmarks (one process).

Publishes each lock-step topic of :data:`actuation_core.topics.TOPICS` (rate "once per ...")
once per simulated step and the status/event topics every ``--status-every`` steps, with the table's QoS,
``header.stamp`` = simulation time ``k*dt``, ``/clock`` = the same time and
consecutive ``seq`` from 0 on every sequenced topic. Messages are serialized
once into templates and only the stamp and seq bytes are patched, so one
Python process reaches well over 12 k msg/s.

    python -m bags.synth --rate 1000 --steps 5000 --wait-subscribers 1

prints a JSON line with per-topic counts and the achieved rate on stdout.
"""
from __future__ import annotations

import argparse
import json
import struct
import sys
import time

from .common import BagError, cli, fail, import_msg_type, table_qos

_TIME = struct.Struct("<iI")
_U64 = struct.Struct("<Q")


def _template(topic, msg_cls):  # noqa: ANN001
    """Serialized example message and the offset of its seq field (None if none)."""
    from rclpy.serialization import serialize_message

    m = msg_cls()
    name = topic.type.split("/")[-1]
    if hasattr(m, "header"):
        m.header.frame_id = {"/ha/state": "ha", "/eha/state": "eha", "/ha/interface_map": "ha",
                             "/eha/interface_map": "eha"}.get(topic.name, "surface")
    if name == "InterfaceMap":
        m.step, m.nodes, m.force_start = 1e-3, 4, 1.0
        m.offset = [1.0, 2.0, 3.0, 4.0]
        m.surface_gain = [float(i) for i in range(16)]
        m.command_gain = [0.5, 0.6, 0.7, 0.8]
        m.output_start = m.output_offset = m.output_command_gain = [0.1 * i for i in range(7)]
        m.output_surface_gain = [float(i) for i in range(28)]
        m.state = [0.0, 0.0, 0.0]
    elif name == "InterfaceTrajectory":
        m.step, m.nodes, m.next_step = 1e-3, 4, 1e-3
        m.position = [0.001, 0.002, 0.003, 0.004]
    elif name == "ControllerState":
        m.controller, m.mode = "pid", "active_active"
        m.demand = 0.03
    elif name == "Load":
        m.profile = "square"
    elif name == "SimStatus":
        m.pacing, m.message = "fast", "synthetic"
    data = bytearray(serialize_message(m))
    seq_off = None
    if topic.sequenced:
        (n,) = struct.unpack_from("<I", data, 12)
        seq_off = 4 + ((12 + n + 7) & ~7)
    return data, seq_off


def main(argv: list[str] | None = None) -> int:
    from actuation_core.topics import RECORDED, by_name

    ap = argparse.ArgumentParser(prog="synth", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="simulated steps per wall second (default 1000)")
    ap.add_argument("--steps", type=int, default=1000, help="number of steps (default 1000)")
    ap.add_argument("--dt", type=float, default=1e-3, help="simulated step [s] (default 0.001)")
    ap.add_argument("--t0", type=float, default=0.0, help="simulated time of step 0 [s]")
    ap.add_argument("--topics", default="", help="comma-separated subset of topics (default: all)")
    ap.add_argument("--status-every", type=int, default=1000,
                    help="publish the status/event topics (/sim/status, ...) every N steps (default 1000)")
    ap.add_argument("--wait-subscribers", type=int, default=0,
                    help="wait until every topic has this many subscriptions before starting")
    ap.add_argument("--wait-recorder", action="store_true",
                    help="also wait until /recorder/status shows every publisher matched by the recorder")
    ap.add_argument("--wait-timeout", type=float, default=20.0, help="seconds to wait for subscribers")
    ap.add_argument("--linger", type=float, default=1.0, help="seconds to stay up after the last message")
    args = ap.parse_args(argv)

    topics = list(RECORDED)
    if args.topics:
        try:
            topics = [by_name(t.strip()) for t in args.topics.split(",") if t.strip()]
        except KeyError as exc:
            fail(str(exc.args[0]))

    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=None)
    try:
        node = rclpy.create_node("synth_publisher")
        pubs = []
        for t in topics:
            cls = import_msg_type(t.type)
            data, seq_off = _template(t, cls)
            # lock-step topics ("once per ... step/period") every step, status/event topics rarely
            per_step = "once per" in t.rate
            pubs.append((t, node.create_publisher(cls, t.name, table_qos(t)), data, seq_off, per_step))
        if args.wait_subscribers > 0:
            deadline = time.monotonic() + args.wait_timeout
            while any(p.get_subscription_count() < args.wait_subscribers for _, p, _, _, _ in pubs):
                if time.monotonic() > deadline:
                    missing = [t.name for t, p, _, _, _ in pubs if p.get_subscription_count() < args.wait_subscribers]
                    fail(f"no subscriber on {', '.join(missing)} after {args.wait_timeout:g} s")
                time.sleep(0.02)
            time.sleep(0.2)  # let the reliable readers finish matching
        if args.wait_recorder:
            # the writers seeing the recorder is not enough: the recorder's readers must have matched
            # the writers too, or the first samples are dropped (see bags.readiness)
            from rclpy.executors import SingleThreadedExecutor

            from .readiness import RecorderWatcher

            ex = SingleThreadedExecutor()
            ex.add_node(node)
            watcher = RecorderWatcher(node)
            deadline = time.monotonic() + args.wait_timeout
            names = [t.name for t in topics]
            while True:
                ex.spin_once(timeout_sec=0.05)
                ok, why = watcher.matched(node, names)
                if ok and watcher.status and all(watcher.status["matched_publishers"].get(n, 0) >= 1 for n in names):
                    break
                if time.monotonic() > deadline:
                    fail(f"recorder not ready after {args.wait_timeout:g} s: {why or 'no publisher matched'}")
        counts = {t.name: 0 for t in topics}
        seqs = {t.name: 0 for t in topics}
        step_ns = int(round(args.dt * 1e9))
        t0_ns = int(round(args.t0 * 1e9))
        period = 1.0 / args.rate if args.rate > 0 else 0.0
        start = time.perf_counter()
        for k in range(args.steps):
            if period:
                target = start + k * period
                while True:
                    ahead = target - time.perf_counter()
                    if ahead <= 0:
                        break
                    if ahead > 0.002:
                        time.sleep(ahead - 0.001)
            stamp = t0_ns + k * step_ns
            sec, nsec = divmod(stamp, 1_000_000_000)
            for t, pub, data, seq_off, per_step in pubs:
                if not per_step and k % max(1, args.status_every):
                    continue
                _TIME.pack_into(data, 4, sec, nsec)
                if seq_off is not None:
                    _U64.pack_into(data, seq_off, seqs[t.name])
                    seqs[t.name] += 1
                pub.publish(bytes(data))
                counts[t.name] += 1
        elapsed = time.perf_counter() - start
        total = sum(counts.values())
        time.sleep(args.linger)
        print(json.dumps({"counts": counts, "messages": total, "elapsed": elapsed,
                          "rate": total / elapsed if elapsed > 0 else 0.0}), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        rclpy.try_shutdown()
    return 0


def entry() -> None:  # pragma: no cover
    sys.exit(cli("synth", main))


if __name__ == "__main__":  # pragma: no cover
    entry()


__all__ = ["main", "BagError"]
