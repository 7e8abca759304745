"""play: republish a bag's topics with their recorded timing, raw (never deserialised), under control.

    play BAG [--rate R] [--start-offset S] [--playback-duration D] [--start-paused] [--loop]
             [--topics /a,/b] [--no-clock] [--remap FROM:=TO ...] [--qos-profile-overrides-path FILE]
             [--wait-subscribers N] [--delay D]

Messages go out in bag-time order (MCAP log time: simulation time for bags of our recorder,
receive time for ``ros2 bag record`` bags), message k at ``wall_start + (t_k - t_first) / R``.
The recorded ``/clock`` is republished with the rest (so nodes with ``use_sim_time`` follow the
bag), also when ``--topics`` names other topics (``--no-clock`` to leave it out). Publishers use
the topic table's QoS for the system's topics and the QoS the bag recorded as offered for any
other (``--qos recorded``: the recorded offer for all, as ``ros2 bag play``); a
``--qos-profile-overrides-path`` YAML file (``topic: {reliability, durability, history, depth}``,
as rosbag2's) overrides per topic. Publishing needs the message types installed (type support);
decoding does not happen.

Control, as rosbag2's player (node ``bag_player``): services ``/bag_player/pause``, ``resume``,
``toggle_paused``, ``play_next`` (std_srvs/srv/Trigger), ``set_rate`` (interfaces/srv/SetRate),
``seek`` (interfaces/srv/Seek), ``burst`` (interfaces/srv/Burst), ``get_state``
(interfaces/srv/PlayerState). While paused nothing is published but ``/clock``, which stays at the
paused time (republished every 0.1 s); after a seek ``/clock`` jumps to the last recorded clock at
or before the seek time. On a terminal: space pauses/resumes, right arrow plays the next message,
up/down arrows change the rate by 10 %. Ctrl-C stops (exit 130).
"""
from __future__ import annotations

import argparse
import bisect
import gc
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from .bagio import bag_paths, iter_raw, open_reader
from .common import BagError, check_env, cli, fail, import_msg_type, qos_from_dict, stop_flag, table_qos

PROG = "play"
SPIN_S = 0.0003  # busy-wait at most this long before a message is due
STOP_S = 0.1  # longest single sleep: a stop signal is seen within this time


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
    ap.add_argument("--wait-timeout", type=float, default=None, help="seconds --wait-subscribers waits (default 30)")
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
    ap.add_argument("--playback-duration", type=float, default=0.0, metavar="D",
                    help="play only D seconds of bag time from the start (after --start-offset); 0: to the end")
    ap.add_argument("--start-paused", action="store_true", help="start paused (resume with the service or space)")
    ap.add_argument("--remap", nargs="+", action="extend", default=[], metavar="FROM:=TO",
                    help="publish topic FROM as TO (repeatable)")
    ap.add_argument("--qos-profile-overrides-path", type=Path, metavar="FILE",
                    help="YAML: topic -> {reliability, durability, history, depth} for its publisher")
    ap.add_argument("--quiet", "-q", action="store_true", help="no summary at the end")
    a = ap.parse_args(argv)
    if not (math.isfinite(a.playback_duration) and a.playback_duration >= 0):
        fail(f"--playback-duration {a.playback_duration:g} must be a finite number >= 0 s")
    if not (0 < a.rate <= 1000):
        fail(f"--rate {a.rate:g} must be in (0, 1000]")
    if not (math.isfinite(a.start_offset) and a.start_offset >= 0):
        fail(f"--start-offset {a.start_offset:g} must be a finite number >= 0 s")
    if not (math.isfinite(a.delay) and 0 <= a.delay <= 3600):
        fail(f"--delay {a.delay:g} must be in [0, 3600] s")
    if a.wait_subscribers < 0:
        fail(f"--wait-subscribers {a.wait_subscribers} must be >= 0")
    if a.wait_timeout is not None and not a.wait_subscribers:
        fail(f"--wait-timeout {a.wait_timeout:g}: it bounds --wait-subscribers, which is not given")
    a.wait_timeout = 30.0 if a.wait_timeout is None else a.wait_timeout
    if not (math.isfinite(a.wait_timeout) and 0 < a.wait_timeout <= 1e5):
        fail(f"--wait-timeout {a.wait_timeout:g} must be in (0, 100000] s")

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
        a.remap_of = _remaps(a.remap, topics)
        a.overrides = _qos_overrides(a.qos_profile_overrides_path, topics)
        start_ns = reader.start_time
        return _play(a, reader, path, topics, conns, classes, start_ns)
    finally:
        reader.close()


def _remaps(items: list[str], topics: list[str]) -> dict[str, str]:
    """``--remap FROM:=TO`` as {bag topic: published name}; FROM must be a played topic."""
    out: dict[str, str] = {}
    for item in items:
        src, sep, dst = item.partition(":=")
        if not sep or not src.startswith("/") or not dst.startswith("/") or " " in dst:
            fail(f"--remap {item!r}: expected /FROM:=/TO (absolute topic names)")
        if src not in topics:
            fail(f"--remap {item!r}: {src} is not a played topic (played: {', '.join(topics)})")
        out[src] = dst
    return out


def _qos_overrides(path: Path | None, topics: list[str]) -> dict[str, dict[str, Any]]:
    """rosbag2's QoS override file: ``topic: {reliability, durability, history, depth}``."""
    if path is None:
        return {}
    import yaml  # noqa: PLC0415

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        fail(f"--qos-profile-overrides-path {str(path)!r}: cannot be read: {str(exc).splitlines()[0]}")
    if not isinstance(doc, dict):
        fail(f"--qos-profile-overrides-path {str(path)!r}: expected a mapping of topic names")
    keys = {"history", "depth", "reliability", "durability"}
    values = {"history": {"keep_last", "keep_all"}, "reliability": {"reliable", "best_effort"},
              "durability": {"volatile", "transient_local"}}
    for topic, prof in doc.items():
        if topic not in topics:
            fail(f"--qos-profile-overrides-path: topic {topic!r} is not played (played: {', '.join(topics)})")
        if not isinstance(prof, dict) or not set(prof) <= keys:
            fail(f"--qos-profile-overrides-path: {topic}: expected a mapping with keys among "
                 f"{', '.join(sorted(keys))}")
        for k, allowed in values.items():
            if k in prof and str(prof[k]).lower() not in allowed:
                fail(f"--qos-profile-overrides-path: {topic}: {k} {prof[k]!r}; expected one of "
                     f"{', '.join(sorted(allowed))}")
        if "depth" in prof and not (isinstance(prof["depth"], int) and 1 <= prof["depth"] <= 100000):
            fail(f"--qos-profile-overrides-path: {topic}: depth {prof['depth']!r}; expected 1 .. 100000")
    return doc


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


class _Cursor:
    """Position in the selected messages: (publisher topic, log time, raw) in log-time order, seekable.

    Preloaded (a list, bisected on log time) or streamed from the reader (a seek restarts the read).
    """

    def __init__(self, reader: Any, topics: list[str], first_ns: int, end_ns: int | None, preload: bool) -> None:
        self.reader, self.topics, self.first_ns, self.end_ns = reader, topics, first_ns, end_ns
        self.items: list[tuple[str, int, bytes]] | None = None
        if preload:
            self.items = [(c.topic, ts, raw) for c, ts, raw in iter_raw(reader, topics)
                          if ts >= first_ns and (end_ns is None or ts <= end_ns)]
            self.times = [ts for _, ts, _ in self.items]
        self.seek(first_ns)

    def seek(self, t_ns: int) -> None:
        t_ns = max(t_ns, self.first_ns)
        if self.items is not None:
            self.i = bisect.bisect_left(self.times, t_ns)
            return
        self._it = ((c.topic, ts, raw) for c, ts, raw in iter_raw(self.reader, self.topics)
                    if ts >= t_ns and (self.end_ns is None or ts <= self.end_ns))
        self._next = next(self._it, None)

    def peek(self) -> tuple[str, int, bytes] | None:
        if self.items is not None:
            return self.items[self.i] if self.i < len(self.items) else None
        return self._next

    def advance(self) -> None:
        if self.items is not None:
            self.i += 1
        else:
            self._next = next(self._it, None)

    def last_before(self, topic: str, t_ns: int) -> bytes | None:
        """The last message on ``topic`` at or before ``t_ns`` (preloaded only), e.g. the clock after a seek."""
        if self.items is None:
            return None
        for k in range(min(bisect.bisect_right(self.times, t_ns), len(self.items)) - 1, -1, -1):
            if self.items[k][0] == topic:
                return self.items[k][2]
        return None


class _Transport:
    """What the services and the keyboard ask for, read by the timing loop; one condition guards it all."""

    def __init__(self, rate: float, paused: bool) -> None:
        self.cond = threading.Condition()
        self.rate = rate
        self.paused = paused
        self.seek_to: int | None = None
        self.changed = False          # rate, pause or seek changed: the loop re-anchors its timing
        self.step_request = 0         # messages to publish at once while paused (play_next, burst); -1: all left
        self.step_done: int | None = None
        self.position_ns = 0          # bag time of the next message
        self.published = 0

    # -- requests (service / keyboard threads) ---------------------------------------------------
    def set_paused(self, paused: bool) -> str:
        with self.cond:
            was, self.paused = self.paused, paused
            self.changed = True
            self.cond.notify_all()
        return ("paused" if paused else "playing") + (" (already)" if was == paused else "")

    def toggle(self) -> str:
        with self.cond:
            paused = not self.paused
        return self.set_paused(paused)

    def set_rate(self, rate: float) -> tuple[bool, str]:
        if not (0 < rate <= 1000) or rate != rate:
            return False, f"rate {rate!r} refused: expected (0, 1000]"
        with self.cond:
            self.rate = rate
            self.changed = True
            self.cond.notify_all()
        return True, f"rate {rate:g}"

    def seek(self, t_ns: int) -> None:
        with self.cond:
            self.seek_to = t_ns
            self.changed = True
            self.cond.notify_all()

    def step(self, n: int, timeout: float = 10.0) -> int:
        """Publish ``n`` messages now (-1: all that are left) if paused; returns how many went out."""
        with self.cond:
            if not self.paused:
                return 0
            self.step_request, self.step_done = n, None
            self.cond.notify_all()
            self.cond.wait_for(lambda: self.step_done is not None, timeout)
            done, self.step_done, self.step_request = self.step_done or 0, None, 0
            return done


def _services(node: Any, tr: _Transport, end_ns: int) -> None:
    from builtin_interfaces.msg import Time  # noqa: PLC0415
    from interfaces.srv import Burst, PlayerState, Seek, SetRate  # noqa: PLC0415
    from std_srvs.srv import Trigger  # noqa: PLC0415

    def trigger(act):
        def cb(request, response):
            response.success, response.message = act()
            return response
        return cb

    def play_next():
        n = tr.step(1)
        return n == 1, ("published the next message" if n else
                        ("not paused" if not tr.paused else "at the end of the bag"))

    def set_rate(request, response):
        response.success, response.message = tr.set_rate(float(request.rate))
        return response

    def seek(request, response):
        t = request.time.sec * 1_000_000_000 + request.time.nanosec
        if t > end_ns:
            response.success = False
            response.message = f"seek to {t / 1e9:.3f} s refused: the bag ends at {end_ns / 1e9:.3f} s"
        else:
            tr.seek(t)
            response.success, response.message = True, f"continuing from {t / 1e9:.3f} s"
        return response

    def burst(request, response):
        n = int(request.num_messages)
        response.actually_burst = tr.step(n if n > 0 else -1)
        response.message = "not paused" if not tr.paused else f"published {response.actually_burst} messages"
        return response

    def state(request, response):
        with tr.cond:
            response.paused, response.rate, response.published = tr.paused, tr.rate, tr.published
            response.time = Time(sec=tr.position_ns // 1_000_000_000, nanosec=tr.position_ns % 1_000_000_000)
        return response

    node.create_service(Trigger, "~/pause", trigger(lambda: (True, tr.set_paused(True))))
    node.create_service(Trigger, "~/resume", trigger(lambda: (True, tr.set_paused(False))))
    node.create_service(Trigger, "~/toggle_paused", trigger(lambda: (True, tr.toggle())))
    node.create_service(Trigger, "~/play_next", trigger(play_next))
    node.create_service(SetRate, "~/set_rate", set_rate)
    node.create_service(Seek, "~/seek", seek)
    node.create_service(Burst, "~/burst", burst)
    node.create_service(PlayerState, "~/get_state", state)


def _keyboard(tr: _Transport, stop: Any) -> Any:
    """Space: pause/resume; right arrow: play next; up/down arrow: rate +/- 10 %. Only on a terminal."""
    if not sys.stdin.isatty():
        return None
    import termios  # noqa: PLC0415
    import tty  # noqa: PLC0415

    fd = sys.stdin.fileno()
    try:
        saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
    except termios.error:
        return None
    print(f"{PROG}: keys: space pause/resume, right arrow next message, up/down arrow rate +/- 10 %",
          file=sys.stderr, flush=True)

    def loop() -> None:
        import select  # noqa: PLC0415

        buf = b""
        while not stop.is_set():
            if not select.select([fd], [], [], 0.1)[0]:
                continue
            buf += os.read(fd, 16)
            while buf:
                if buf.startswith(b" "):
                    print(f"{PROG}: {tr.toggle()}", file=sys.stderr, flush=True)
                    buf = buf[1:]
                elif buf.startswith((b"\x1b[C", b"\x1b[A", b"\x1b[B")):
                    key, buf = buf[:3], buf[3:]
                    if key == b"\x1b[C":
                        tr.step(1)
                    else:
                        ok, msg = tr.set_rate(tr.rate * (1.1 if key == b"\x1b[A" else 1 / 1.1))
                        print(f"{PROG}: {msg}", file=sys.stderr, flush=True)
                elif buf.startswith(b"\x1b") and len(buf) < 3:
                    break  # the rest of an escape sequence is still to come
                else:
                    buf = buf[1:]

    threading.Thread(target=loop, name="keyboard", daemon=True).start()
    return lambda: termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _play(a: Any, reader: Any, path: Path, topics: list[str], conns: dict, classes: dict, start_ns: int) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    check_env(PROG)
    rclpy.init(args=[sys.argv[0]], signal_handler_options=SignalHandlerOptions.NO)  # our options are no ROS args
    stop = stop_flag()
    if a.priority:
        _raise_priority()
    total = late_1ms = 0
    late_max = late_sum = 0.0
    t_wall0 = time.perf_counter()
    node = executor = restore_tty = spinner = None
    first_ns = start_ns + int(round(a.start_offset * 1e9))
    end_ns = first_ns + int(round(a.playback_duration * 1e9)) if a.playback_duration > 0 else None
    bag_end = reader.end_time if end_ns is None else min(end_ns, reader.end_time)
    try:
        node = rclpy.create_node("bag_player")
        pubs = {}
        for t in topics:
            prof = _qos_for(t, conns[t], a.qos)
            if t in a.overrides:
                prof = qos_from_dict(a.overrides[t], prof)
            pubs[t] = node.create_publisher(classes[t], a.remap_of.get(t, t), prof)
        tr = _Transport(a.rate, a.start_paused)
        _services(node, tr, bag_end)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=lambda: _spin(executor, stop), name="services", daemon=True)
        spinner.start()
        restore_tty = _keyboard(tr, stop)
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
        end = time.monotonic() + a.delay
        while not stop.is_set() and time.monotonic() < end:
            time.sleep(min(STOP_S, max(0.0, end - time.monotonic())))
        # Small enough bags are read into memory first: reading a chunk takes milliseconds, which would
        # delay the messages due meanwhile. Larger ones stream (lateness at chunk borders; seek re-reads).
        n_sel = sum(conns[t].msgcount for t in topics)
        cur = _Cursor(reader, topics, first_ns, end_ns, preload=n_sel <= a.preload_max)
        if cur.peek() is None:
            fail(f"nothing to play: --start-offset {a.start_offset:g} s is past the end of bag {str(path)!r}")
        clock_pub = pubs.get("/clock")
        gc.collect()
        gc.freeze()  # no collection pauses of the long-lived objects during playback
        last_clock: bytes | None = None
        next_clock_repeat = 0.0
        tr.changed = True
        tr.position_ns = cur.peek()[1]
        anchor_wall = anchor_bag = 0.0
        while not stop.is_set():
            with tr.cond:
                if tr.seek_to is not None:
                    cur.seek(tr.seek_to)
                    raw = cur.last_before("/clock", tr.seek_to) if clock_pub is not None else None
                    if raw is not None:
                        clock_pub.publish(raw)
                        last_clock = raw
                    tr.position_ns, tr.seek_to = max(tr.seek_to, first_ns), None
                item = cur.peek()
                if tr.changed:  # re-anchor: the bag position now plays from this wall-clock instant
                    anchor_wall, anchor_bag, rate = time.perf_counter() + 0.002, tr.position_ns, tr.rate
                    tr.changed = False
                if tr.paused:
                    if tr.step_request:
                        n = 0
                        while (tr.step_request < 0 or n < tr.step_request) and (item := cur.peek()) is not None:
                            pubs[item[0]].publish(item[2])
                            last_clock = item[2] if item[0] == "/clock" else last_clock
                            cur.advance()
                            n += 1
                        tr.published += n
                        total += n
                        nxt = cur.peek()
                        tr.position_ns = nxt[1] if nxt is not None else tr.position_ns
                        tr.step_done, tr.step_request = n, 0
                        tr.changed = True
                        tr.cond.notify_all()
                        continue
                    now = time.perf_counter()
                    if last_clock is not None and now >= next_clock_repeat:  # /clock stays at the paused time
                        clock_pub.publish(last_clock)
                        next_clock_repeat = now + 0.1
                    tr.cond.wait(0.1)
                    continue
            if item is None:
                if not a.loop:
                    break
                with tr.cond:
                    cur.seek(first_ns)
                    tr.position_ns, tr.changed = first_ns, True
                time.sleep(0.001)
                continue
            topic, ts, raw = item
            target = anchor_wall + (ts - anchor_bag) / 1e9 / rate
            ahead = target - time.perf_counter()
            if ahead > SPIN_S:
                # sleep (woken early by a pause, seek or rate change), then spin the last SPIN_S only:
                # a long busy wait on a loaded 2-core box would delay the very processes that receive
                with tr.cond:
                    if not (tr.changed or tr.seek_to is not None or tr.paused):
                        tr.cond.wait(min(ahead - SPIN_S, STOP_S))  # slices: a stop signal is seen at any time
                continue  # look again: something changed, or the message is due within SPIN_S
            while time.perf_counter() < target:
                pass
            if stop.is_set():
                break
            pubs[topic].publish(raw)
            if topic == "/clock":
                last_clock = raw
            late = time.perf_counter() - target  # how late the message went out
            late_sum += late
            late_max = max(late_max, late)
            late_1ms += late > 1e-3
            total += 1
            with tr.cond:
                cur.advance()
                tr.published += 1
                nxt = cur.peek()
                tr.position_ns = nxt[1] if nxt is not None else ts
        # give reliable readers a moment to fetch the last samples before the writers go away
        if not stop.is_set():
            time.sleep(0.3)
    finally:
        stop.set()
        if restore_tty is not None:
            restore_tty()
        if spinner is not None:
            spinner.join(2.0)  # out of spin_once before the executor goes away
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    wall = time.perf_counter() - t_wall0
    if not a.quiet:
        timed = max(1, total)
        print(f"{PROG}: published {total} messages on {len(topics)} topics in {wall:.2f} s wall "
              f"(rate x{a.rate:g}); sent late vs the bag's timing: mean "
              f"{(late_sum / timed * 1e3) if total else 0:.3f} ms, max {late_max * 1e3:.2f} ms, "
              f"{late_1ms} more than 1 ms late", file=sys.stderr)
    return 130 if stop_flag_signalled() else 0


def _spin(executor: Any, stop: Any) -> None:
    while not stop.is_set():
        try:
            executor.spin_once(timeout_sec=0.1)
        except Exception:  # shut down under us at the end
            return


def stop_flag_signalled() -> bool:
    from actuation_core.stop import received  # noqa: PLC0415

    return bool(received[0])


def main(argv: list[str] | None = None) -> int:
    return cli(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["main", "BagError"]
