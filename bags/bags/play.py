"""play: republish a bag's topics with their recorded timing, raw (never deserialised).

    play BAG [--rate R] [--start-offset S] [--loop] [--topics /a,/b] [--no-clock]
             [--wait-subscribers N] [--delay D]

Messages go out in bag-time order (MCAP log time: simulation time for bags of our recorder,
receive time for ``ros2 bag record`` bags), message k at ``wall_start + (t_k - t_first) / R``.
The recorded ``/clock`` is republished with the rest (so nodes with ``use_sim_time`` follow the
bag), also when ``--topics`` names other topics (``--no-clock`` to leave it out). Publishers use
the topic table's QoS for the system's topics and the QoS the bag recorded as offered for any
other (``--qos recorded``: the recorded offer for all, as ``ros2 bag play``). Publishing needs the message types installed (type support);
decoding does not happen. Ctrl-C stops.
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path
from typing import Any

from .bagio import bag_paths, iter_raw, open_reader
from .common import BagError, check_env, cli, fail, import_msg_type, qos_from_dict, stop_flag, table_qos

PROG = "play"
SPIN_S = 0.0003  # busy-wait at most this long before a message is due


def _topic_filter(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for v in values or []:
        out += [x.strip() for x in v.split(",") if x.strip()]
    return out


def _run(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("bag", metavar="BAG", help="rosbag2 bag directory")
    ap.add_argument("--rate", "-r", type=float, default=1.0, help="playback speed factor (default 1; 2 = twice as fast)")
    ap.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                    help="skip the first S seconds of bag time (default 0)")
    ap.add_argument("--loop", "-l", action="store_true", help="play again from the start until Ctrl-C")
    ap.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (space or comma separated)")
    ap.add_argument("--no-clock", action="store_true", help="do not republish the recorded /clock")
    ap.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                    help="before starting, wait until every played topic has N subscriptions")
    ap.add_argument("--wait-timeout", type=float, default=30.0, help="seconds --wait-subscribers waits (default 30)")
    ap.add_argument("--delay", type=float, default=0.0, help="seconds to wait after creating the publishers")
    ap.add_argument("--qos", choices=("auto", "recorded"), default="auto",
                    help="auto (default): the topic table's QoS for the system's topics, the recorded offer "
                         "for others; recorded: always the recorded offer (as ros2 bag play)")
    ap.add_argument("--no-priority", dest="priority", action="store_false",
                    help="do not ask for real-time scheduling (SCHED_FIFO, used when permitted: it keeps the "
                         "timing within ~0.1 ms on a busy machine)")
    ap.add_argument("--preload-max", type=int, default=2_000_000, metavar="N",
                    help="read the selected messages into memory first when there are at most N (default "
                         "2000000); larger bags are streamed")
    ap.add_argument("--quiet", "-q", action="store_true", help="no summary at the end")
    a = ap.parse_args(argv)
    if not (0 < a.rate <= 1000):
        fail(f"--rate {a.rate:g} must be in (0, 1000]")
    if not (a.start_offset >= 0):
        fail(f"--start-offset {a.start_offset:g} must be >= 0 s")
    if a.delay < 0 or a.wait_timeout < 0 or a.wait_subscribers < 0:
        fail("--delay, --wait-timeout and --wait-subscribers must be >= 0")

    path, _meta = bag_paths(a.bag)
    reader = open_reader(path)
    try:
        conns = {c.topic: c for c in reader.connections}
        wanted = _topic_filter(a.topics)
        unknown = [t for t in wanted if t not in conns]
        if unknown:
            fail(f"topic {', '.join(unknown)} not in bag {str(path)!r} (it has: {', '.join(sorted(conns))})")
        topics = wanted or sorted(conns)
        if wanted and not a.no_clock and "/clock" in conns and "/clock" not in topics:
            topics.append("/clock")
        if a.no_clock and "/clock" in topics:
            topics.remove("/clock")
        if not topics:
            fail(f"nothing to play: bag {str(path)!r} has no topics")
        classes = {t: import_msg_type(conns[t].msgtype) for t in topics}
        start_ns = reader.start_time
        return _play(a, reader, path, topics, conns, classes, start_ns)
    finally:
        reader.close()


def _chain(first: Any, rest: Any) -> Any:
    if first is not None:
        yield first
        yield from rest


def _raise_priority() -> None:
    """Real-time scheduling (SCHED_FIFO) for the timing thread when allowed, else a lower nice value."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return
    except (AttributeError, PermissionError, OSError):
        pass
    try:
        os.nice(-5)
    except (PermissionError, OSError):
        pass


def _qos_for(topic: str, conn: Any, mode: str = "auto") -> Any:
    """QoS to republish ``topic`` with.

    ``auto``: the topic table's QoS for the system's topics (what today's nodes request: a bag
    recorded when a topic was still volatile would otherwise not match their transient_local
    subscriptions), the recorded offer for any other topic. ``recorded``: always the recorded offer
    (reliability, durability; history depth from the table or at least 10), as ``ros2 bag play``.
    """
    from actuation_core.topics import by_name

    try:
        base = table_qos(by_name(topic))
    except KeyError:
        base = None
    if mode == "auto" and base is not None:
        return base
    offered = list(getattr(conn.ext, "offered_qos_profiles", []) or [])
    if not offered:
        return base or qos_from_dict({})
    q = offered[0]
    d = {"history": q.history.name, "depth": q.depth, "reliability": q.reliability.name,
         "durability": q.durability.name}
    prof = qos_from_dict(d, base)
    if base is not None:
        prof.depth = max(base.depth, 1)
    elif prof.depth < 10:
        prof.depth = 10
    return prof


def _play(a: Any, reader: Any, path: Path, topics: list[str], conns: dict, classes: dict, start_ns: int) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    check_env(PROG)
    rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_flag()
    if a.priority:
        _raise_priority()
    gc.collect()
    gc.freeze()  # no collection pauses of the long-lived objects during playback
    total = 0
    late_max = 0.0
    late_sum = 0.0
    late_1ms = 0
    t_wall0 = time.perf_counter()
    try:
        node = rclpy.create_node("bag_player")
        pubs = {t: node.create_publisher(classes[t], t, _qos_for(t, conns[t], a.qos)) for t in topics}
        if a.wait_subscribers:
            deadline = time.monotonic() + a.wait_timeout
            while any(p.get_subscription_count() < a.wait_subscribers for p in pubs.values()):
                if stop.is_set():
                    return 130
                if time.monotonic() > deadline:
                    lack = [t for t, p in pubs.items() if p.get_subscription_count() < a.wait_subscribers]
                    fail(f"fewer than {a.wait_subscribers} subscriber(s) on {', '.join(lack)} after "
                         f"{a.wait_timeout:g} s")
                time.sleep(0.02)
        if a.delay:
            time.sleep(a.delay)
        first_ns = start_ns + int(round(a.start_offset * 1e9))
        rate = a.rate
        n_sel = sum(conns[t].msgcount for t in topics)
        # Small enough bags are read into memory first: reading a chunk takes milliseconds, which
        # would delay the messages due meanwhile. Larger ones stream (lateness at chunk borders).
        preload = None
        if n_sel <= a.preload_max:
            pubs_of = {t: pubs[t] for t in topics}
            preload = [(pubs_of[c.topic], ts, raw) for c, ts, raw in iter_raw(reader, topics) if ts >= first_ns]
        pass_no = 0
        while not stop.is_set():
            pass_no += 1
            t_first = None
            n_pass = 0
            last_ns = first_ns
            source = iter(preload) if preload is not None else \
                ((pubs[c.topic], ts, raw) for c, ts, raw in iter_raw(reader, topics) if ts >= first_ns)
            first = next(source, None)  # the first read (a chunk) happens before the clock starts
            wall0 = time.perf_counter() + 0.002
            for pub, ts, raw in _chain(first, source):
                if t_first is None:
                    t_first = ts
                target = wall0 + (ts - t_first) / 1e9 / rate
                ahead = target - time.perf_counter()
                if ahead > 0:
                    # sleep, then spin the last SPIN_S only: a long busy wait on a loaded 2-core box
                    # would delay the very processes that receive
                    if ahead > SPIN_S:
                        time.sleep(ahead - SPIN_S)
                    while time.perf_counter() < target:
                        pass
                if stop.is_set():
                    break
                pub.publish(raw)
                late = time.perf_counter() - target  # how late the message went out
                late_sum += late
                if late > late_max:
                    late_max = late
                if late > 1e-3:
                    late_1ms += 1
                total += 1
                n_pass += 1
                last_ns = ts
            if not a.loop or stop.is_set() or n_pass == 0:
                break
            # the next pass starts one bag "step" after the last message of this one
            time.sleep(min(1.0, max(0.0, (last_ns - (t_first or last_ns)) / 1e9 / rate / max(n_pass, 1))))
        if n_pass == 0 and pass_no == 1:
            fail(f"nothing to play: --start-offset {a.start_offset:g} s is past the end of bag {str(path)!r}")
        # give reliable readers a moment to fetch the last samples before the writers go away
        time.sleep(0.3)
    finally:
        rclpy.try_shutdown()
    wall = time.perf_counter() - t_wall0
    if not a.quiet:
        print(f"{PROG}: published {total} messages on {len(topics)} topics in {wall:.2f} s wall "
              f"(rate x{a.rate:g}); sent late vs the bag's timing: mean "
              f"{(late_sum / total * 1e3) if total else 0:.3f} ms, max {late_max * 1e3:.2f} ms, "
              f"{late_1ms} more than 1 ms late", file=sys.stderr)
    return 130 if stop.is_set() else 0


def main(argv: list[str] | None = None) -> int:
    return cli(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["main", "BagError"]
