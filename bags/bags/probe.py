"""probe: subscribe to topics raw and log what arrives, for tests and benchmarks (one process).

    python -m bags.probe --topics /a,/b --count N --timeout S --out FILE.json

For every message it keeps (topic, header stamp [ns] or clock, seq if the topic is sequenced,
DDS receive time [ns], publisher's source time stamp [ns], both from the message info), in arrival order, and writes them as JSON
when ``--count`` messages arrived, after ``--timeout`` seconds, or on SIGINT/SIGTERM.
A line ``probe: ready`` on stderr tells the subscriptions exist.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from .common import cli, fail, import_msg_type, peek_seq, peek_stamp_ns, stop_flag, table_qos


def _run(argv: list[str] | None = None) -> int:
    from actuation_core.topics import by_name

    ap = argparse.ArgumentParser(prog="probe", description=__doc__.split("\n\n")[0])
    ap.add_argument("--topics", required=True, help="comma-separated topics of the topic table")
    ap.add_argument("--count", type=int, default=0, help="stop after this many messages (0: no limit)")
    ap.add_argument("--timeout", type=float, default=30.0, help="stop after this many seconds")
    ap.add_argument("--idle", type=float, default=0.0, help="stop when nothing arrived for this long (after the first)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    ap.add_argument("--priority", action="store_true", help="ask for real-time scheduling (SCHED_FIFO) if permitted")
    a = ap.parse_args(argv)
    try:
        topics = [by_name(t.strip()) for t in a.topics.split(",") if t.strip()]
    except KeyError as exc:
        fail(str(exc.args[0]))

    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.signals import SignalHandlerOptions

    if a.priority:  # DDS threads created below inherit it: receive times then show the sender's timing
        from .play import _raise_priority

        _raise_priority()
    rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_flag()
    rows: list[list[Any]] = []
    try:
        node = rclpy.create_node("bag_probe")
        subs = []
        for t in topics:
            q = table_qos(t)
            q.depth = max(q.depth, 1000)
            subs.append((node.create_subscription(import_msg_type(t.type), t.name, lambda m: None, q, raw=True), t))
        print("probe: ready", file=sys.stderr, flush=True)
        ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
        by_ptr = {s.handle.pointer: (s, t) for s, t in subs}
        t_end = time.monotonic() + a.timeout
        last_rx = None
        while not stop.is_set() and time.monotonic() < t_end and not (a.count and len(rows) >= a.count):
            if a.idle and last_rx is not None and time.monotonic() - last_rx > a.idle:
                break
            ws.clear_entities()
            for s, _ in subs:
                ws.add_subscription(s.handle)
            ws.wait(int(0.05 * 1e9))
            for ptr in ws.get_ready_entities("subscription"):
                s, t = by_ptr[ptr]
                while True:
                    got = s.handle.take_message(s.msg_type, True)
                    if got is None:
                        break
                    data, info = got
                    info = info or {}
                    rx = info.get("received_timestamp") or time.time_ns()
                    seq = peek_seq(data) if t.sequenced else None
                    rows.append([t.name, peek_stamp_ns(data), seq, rx, info.get("source_timestamp") or 0])
                    last_rx = time.monotonic()
    finally:
        rclpy.try_shutdown()
        with open(a.out, "w") as f:
            json.dump({"messages": rows}, f)
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli("probe", _run, argv)


if __name__ == "__main__":
    sys.exit(main())
