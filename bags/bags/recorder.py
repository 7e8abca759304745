"""Recorder node: every topic of the system (raw CDR, never deserialised) into a rosbag2/MCAP bag.

    recorder --ros-args -p output:=runs/pid_square [-p topics:="[/clock,/surface/state]"]
             [-p compression:=zstd] [-p time_base:=sim|receive]

Parameters
----------
output : str (required)
    Bag directory to create; it must not exist yet.
topics : string array or comma-separated string (default: actuation_core.topics.RECORDED, every topic but its own status)
compression : ``none`` (default), ``zstd`` or ``lz4`` (MCAP chunk compression)
time_base : ``sim`` (default) or ``receive``
    ``sim``: the bag time (MCAP log time) of a message is its header.stamp (``/clock``: its clock),
    i.e. simulated time, and the wall-clock receive time goes into the publish time.
    ``receive``: the log time is the wall-clock receive time and the publish time the
    publisher's source time stamp, as ``ros2 bag record`` does.
chunk_size : int, bytes per MCAP chunk (default 1 MiB)
chunk_interval : float, seconds; a chunk is also written out when it is this old (default 0.5 s),
    which bounds what a SIGKILL can lose (see ``recover``)
executor : ``drain`` (default) or ``single``
    ``drain`` waits on the subscriptions directly and takes every queued message of a ready
    subscription in one go (measured: twice the lossless rate of ``single``, rclpy's
    SingleThreadedExecutor, which takes one message per subscription and wait).
summary : bool (default true) -- print per-topic counts and seq gaps at the end
reorder_window : float, seconds of log time (default 1.0)
    Messages come out of log-time order (from different publishers, and reliable DDS repairs a lost
    sample only at the next heartbeat): each one is held until a message ``reorder_window`` later in
    log time has come (or nothing came for 2 s wall, or at the end), so the file is in log-time
    order, as ``mcap doctor --strict-message-order`` wants. The summary reports the largest
    lateness seen (``max_lateness_s``) and messages that still came later than the window
    (``order_violations``: written all the same, never dropped). A SIGKILL loses what is held.

Readiness and completeness: it publishes on ``/recorder/status`` (std_msgs/String, JSON,
transient_local) how many publishers each of its subscriptions has matched (on every change,
checked every 50 ms) and, per topic, what it has recorded so far: count, first and last seq,
messages missing by seq gaps, seqs out of order (at most every ``STATUS_PERIOD`` s while messages
arrive). DDS matching can lag the graph by seconds on a loaded machine; a runner should start the
run only when, for every topic, the matched count equals ``Node.count_publishers(topic)``
(see :class:`bags.readiness.RecorderWatcher`), and judge the record by the per-topic counts: they
reach the runner over DDS, so the recorder need not share its host.

On SIGINT or SIGTERM, or when the service ``/recorder/finish`` (std_srvs/Trigger) is called, the bag is
finalised (summary, indexes, metadata.yaml) and the per-topic counts and sequence gaps are printed to stderr
and written to ``recording_summary.yaml`` in the bag directory (and to the bag's ``custom_data``). The service
is how a runner on another host ends a recorder it did not start (``run --record-external``): it answers
before the bag is finalised, and the last status the recorder publishes, once the bag is closed, has
``"finalised": true`` (and ``"finalise_error"`` if closing it failed). A line ``recorder: ready`` on stderr tells that
all subscriptions exist (DDS matching with the publishers still takes a moment; a runner should
wait until its publishers see the recorder, e.g. ``Publisher.get_subscription_count()``).
"""
from __future__ import annotations

import faulthandler
import gc
import json
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from actuation_core.steptrace import StepTrace

from .bagio import COMPRESSIONS, BagWriter
from .common import BagError, check_env, fail, import_msg_type, peek_seq, peek_stamp_ns, qos_to_dict, stop_flag, table_qos
from .msgdefs import DefinitionNotFound, full_definition, type_hash
from .readiness import matched_drops

PROG = "recorder"
#: topics whose header.stamp may be wall time (an external FCC): they never move the sim clock
_MAYBE_WALL = {"/fcc/demand"}
_WALL_JUMP_NS = 60 * 1_000_000_000
_MAX_GAPS_LISTED = 20
#: minimum history depth of the recorder's subscriptions
RECORDER_DEPTH = 1000
#: default reorder window [s of log time]: see the module docstring for how it was sized
REORDER_WINDOW = 1.0
#: std_msgs/String (JSON, transient_local): {"node", "bag", "matched_publishers": {topic: n}, "messages",
#: "messages_lost", "topics": {topic: {"count", "first_seq", "last_seq", "missing", "out_of_order", "gaps"}}}
STATUS_TOPIC = "/recorder/status"
#: while messages arrive, the status (with the per-topic counts) goes out at most this often [s]
STATUS_PERIOD = 0.2
#: std_srvs/Trigger: finish the recording (what SIGINT does), for a client that cannot signal the process
FINISH_SERVICE = "/recorder/finish"
#: the topic whose messages mark the recorder's steps for the benchmarks' CPU per step (actuation_core.steptrace)
STEP_TOPIC = "/surface/state"


@dataclass
class TopicStats:
    name: str
    sequenced: bool
    count: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    expected: int = 0
    missing: int = 0
    out_of_order: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (first missing, last missing)
    bytes: int = 0

    def see(self, seq: int) -> None:
        if self.first_seq is None:
            self.first_seq = seq
            self.expected = seq + 1
        elif seq == self.expected:
            self.expected = seq + 1
        elif seq > self.expected:
            self.missing += seq - self.expected
            if len(self.gaps) < _MAX_GAPS_LISTED:
                self.gaps.append((self.expected, seq - 1))
            self.expected = seq + 1
        else:
            self.out_of_order += 1
        self.last_seq = seq if self.last_seq is None else max(self.last_seq, seq)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"count": self.count, "bytes": self.bytes}
        if self.sequenced:
            d.update(first_seq=self.first_seq, last_seq=self.last_seq, missing=self.missing,
                     missing_at_start=self.first_seq or 0,
                     out_of_order=self.out_of_order, gaps=[list(g) for g in self.gaps])
        return d


class Recorder:
    """The recording logic, independent of how messages are taken from DDS."""

    def __init__(self, node: Any, topics: list[Any], writer: BagWriter, time_base: str) -> None:
        self.node = node
        self.topics = topics
        self.writer = writer
        self.sim = time_base == "sim"
        self.last_sim: int | None = None
        self.stats = {t.name: TopicStats(t.name, t.sequenced) for t in topics}
        self.channels: dict[str, int] = {}
        self.defs = {t.name: (full_definition(t.type), type_hash(t.type)) for t in topics}
        self.by_name = {t.name: t for t in topics}
        self.started_wall = time.time()
        self.first_rx: int | None = None
        self.last_rx = 0
        self.status_pub: Any = None
        self._last_matched: dict[str, int] | None = None
        #: every drop of a matched-publisher count once recording began: {after_messages, wall_s, publishers}
        self.unmatched: list[dict[str, Any]] = []
        self._last_count = 0
        self._last_status = 0.0
        self.subs: list[Any] = []  # the subscriptions, for the last status
        #: the benchmarks' per-step CPU mark (off unless ACTUATION_STEP_TRACE is set): one per STEP_TOPIC message
        self.trace = StepTrace.from_env(PROG)

    def channel(self, name: str) -> int:
        cid = self.channels.get(name)
        if cid is None:
            t = self.by_name[name]
            try:
                offered = [qos_to_dict(i.qos_profile) for i in self.node.get_publishers_info_by_topic(name)]
            except Exception:  # graph query failed: fall back to the table
                offered = []
            if not offered:
                offered = [qos_to_dict(table_qos(t))]
            definition, thash = self.defs[name]
            cid = self.writer.add_topic(name, t.type, definition=definition, type_hash=thash, qos=offered)
            self.channels[name] = cid
        return cid

    def publish_status(self, subs: list[Any], force: bool = False, **final: Any) -> None:
        """Publish on STATUS_TOPIC how many publishers each subscription has matched, when it changed.

        A runner compares these counts with the publishers it sees in the graph
        (``Node.count_publishers``) and starts the run only when the recorder has matched every
        one: a late DDS match would otherwise lose the first samples beyond the history depth.
        """
        if self.status_pub is None:
            return
        matched = {s.topic_name: s.get_publisher_count() for s in subs}
        now = time.monotonic()
        counted = self.writer.count != self._last_count and now - self._last_status >= STATUS_PERIOD
        if matched == self._last_matched and not force and not counted:
            return
        if self._last_matched is not None and self.writer.count:
            dropped = {n: list(ab) for n, ab in matched_drops(self._last_matched, matched).items()}
            if dropped:  # the nodes leaving at the end, or a match DDS dropped mid-record: summary() tells which
                self.unmatched.append({"after_messages": self.writer.count, "stepped": self._stepped(),
                                       "wall_s": round(time.time() - self.started_wall, 3), "publishers": dropped})
        self._last_matched = matched
        self._last_count = self.writer.count
        self._last_status = now
        from std_msgs.msg import String

        topics = {n: {"count": st.count, "first_seq": st.first_seq, "last_seq": st.last_seq, "missing": st.missing,
                      "out_of_order": st.out_of_order, "gaps": st.gaps} for n, st in self.stats.items()}
        self.status_pub.publish(String(data=json.dumps({"node": self.node.get_name(), "bag": str(self.writer.path),
                                                        "matched_publishers": matched,
                                                        "messages": self.writer.count,
                                                        "messages_lost": sum(st.missing for st in self.stats.values()),
                                                        "topics": topics, **final}, separators=(",", ":"))))

    def discover(self, pending: list[Any]) -> None:
        """Create the bag channel of every topic that has a publisher now, before its first
        message arrives (so the graph query is not in the data path); prunes ``pending``."""
        for sub in list(pending):
            if sub.topic_name in self.channels:
                pending.remove(sub)
            elif sub.get_publisher_count() > 0:
                self.channel(sub.topic_name)
                pending.remove(sub)

    def make_handler(self, topic: Any):  # noqa: ANN201 - returns a fast closure
        name = topic.name
        st = self.stats[name]
        is_clock = topic.type == "rosgraph_msgs/msg/Clock"
        maybe_wall = name in _MAYBE_WALL
        sequenced = topic.sequenced
        sim = self.sim
        write = self.writer.write
        channel = self.channel
        cid_box: list[int] = []
        self_ = self
        mark = self.trace.mark if self.trace is not None and name == STEP_TOPIC else None

        def handle(data: bytes, info: dict | None) -> None:
            rx = (info.get("received_timestamp") if info else 0) or time.time_ns()
            src = (info.get("source_timestamp") if info else 0) or rx
            if not cid_box:
                cid_box.append(channel(name))
            if self_.first_rx is None:
                self_.first_rx = rx
            self_.last_rx = rx
            seq = 0
            if sequenced:
                try:
                    seq = peek_seq(data)
                    st.see(seq)
                    if mark is not None:
                        mark("out", seq)
                except Exception:  # short/odd message: record it anyway
                    pass
            if sim:
                try:
                    stamp = peek_stamp_ns(data)
                except Exception:
                    stamp = self_.last_sim or 0
                last = self_.last_sim
                if is_clock:
                    self_.last_sim = stamp
                elif maybe_wall:
                    if last is not None and abs(stamp - last) > _WALL_JUMP_NS:
                        stamp = last
                elif last is None or stamp > last:
                    self_.last_sim = stamp
                write(cid_box[0], stamp, data, rx, seq)
            else:
                write(cid_box[0], rx, data, src, seq)
            st.count += 1
            st.bytes += len(data)

        return handle

    def _stepped(self) -> int:
        """Sequenced (lock-step) messages recorded so far: they stop when the run ends, whatever else comes."""
        return sum(st.count for st in self.stats.values() if st.sequenced)

    def summary(self) -> dict[str, Any]:
        w = self.writer
        stepped = self._stepped()
        return {
            "bag": str(w.path),
            "messages": w.count,
            "time_base": "sim" if self.sim else "receive",
            "log_time_start_ns": w.start_ns or 0,
            "log_time_end_ns": w.end_ns,
            "wall_receive_span_s": ((self.last_rx - self.first_rx) / 1e9) if self.first_rx else 0.0,
            "topics": {n: s.as_dict() for n, s in self.stats.items()},
            "messages_lost": sum(s.missing for s in self.stats.values()),
            # seq starts at 0 by definition: a first seq of N means N messages before the recording
            "missed_at_start": sum(s.first_seq or 0 for s in self.stats.values()),
            # log-time order of the file: how late (behind the latest log time) a message came at the
            # most, the window that held messages back to write them in order, and how many still could
            # not be placed in order (later than the window: written all the same)
            "reorder_window_s": w.reorder_window / 1e9,
            "max_lateness_s": w.max_lateness_ns / 1e9,
            "order_violations": w.order_violations,
            # publishers that unmatched while the run still stepped (not the nodes leaving at its end): a node
            # gone, or a match DDS dropped (seen after a 12 s SIGSTOP of the recorder: nothing more came from
            # two nodes' participants); their topics end short in the bag
            "unmatched_mid_record": [{k: v for k, v in u.items() if k != "stepped"} for u in self.unmatched
                                     if u["stepped"] < stepped],
        }


def format_summary(s: dict[str, Any]) -> str:
    t0, t1 = s["log_time_start_ns"] / 1e9, s["log_time_end_ns"] / 1e9
    lines = [f"{PROG}: bag {s['bag']}: {s['messages']} messages, log time {t0:.3f} .. {t1:.3f} s "
             f"({s['time_base']}), {s['messages_lost']} lost by seq gaps, "
             f"{s['missed_at_start']} before the first recorded seq"]
    if "order_violations" in s:
        lines.append(f"  log-time order: messages came up to {s['max_lateness_s'] * 1e3:.1f} ms late, reorder "
                     f"window {s['reorder_window_s'] * 1e3:.0f} ms, "
                     + (f"{s['order_violations']} WRITTEN OUT OF ORDER (later than the window: raise "
                        f"reorder_window)" if s["order_violations"] else "file in log-time order"))
    for u in s.get("unmatched_mid_record", ()):
        lines.append(f"  MATCH LOST mid-record, after {u['after_messages']} messages ({u['wall_s']:.1f} s after the "
                     f"start): " + ", ".join(f"{n} {a} -> {b} publisher(s)" for n, (a, b) in sorted(
                         u["publishers"].items())))
    lines.append(f"  {'topic':32s} {'count':>8s} {'seq first..last':>19s} {'missing':>8s} {'reord':>6s}  gaps")
    for name, d in s["topics"].items():
        if "first_seq" in d:
            rng = f"{d['first_seq']}..{d['last_seq']}" if d["first_seq"] is not None else "-"
            gaps = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in d["gaps"]) or "none"
            if d["missing"] and len(d["gaps"]) >= _MAX_GAPS_LISTED:
                gaps += ", ..."
            lines.append(f"  {name:32s} {d['count']:8d} {rng:>19s} {d['missing']:8d} {d['out_of_order']:6d}  {gaps}")
        else:
            lines.append(f"  {name:32s} {d['count']:8d} {'(no seq)':>19s} {'-':>8s} {'-':>6s}")
    return "\n".join(lines)


def _param(node: Any, name: str, default: Any) -> Any:
    """The parameter ``name`` (declared with dynamic typing), of the kind of ``default``: a number for a float, a
    whole number for an int, true/false for a bool, text for a string (a number given for a string is taken as its
    text); anything else is refused naming the parameter (before: a traceback, or ``bool('maybe')``)."""
    from rcl_interfaces.msg import ParameterDescriptor

    node.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True))
    value = node.get_parameter(name).value
    kind = type(default)
    if kind is bool and not isinstance(value, bool):
        fail(f"parameter '{name}' = {value!r}; expected true or false")
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        fail(f"parameter '{name}' = {value!r}; expected a whole number")
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(f"parameter '{name}' = {value!r}; expected a number")
        value = float(value)
    if kind is str and name != "topics":
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            fail(f"parameter '{name}' = {value!r}; expected text")
        value = str(value)
    return value


def _topic_list(value: Any) -> list[str]:
    if value in (None, "", []):
        return []
    if isinstance(value, str):
        v = value.strip().strip("[]")
        return [x.strip().strip("'\"") for x in v.split(",") if x.strip()]
    if isinstance(value, (list, tuple)) and all(isinstance(x, str) for x in value):
        return list(value)
    fail(f"parameter 'topics' = {value!r}; expected a list of topic names or a comma-separated string")


def _take_all(sub: Any, handler: Any) -> int:
    """Hand every message queued on ``sub`` to ``handler`` (raw bytes, message info); returns how many."""
    take = sub.handle.take_message
    cls = sub.msg_type
    n = 0
    while True:
        got = take(cls, True)
        if got is None:
            return n
        handler(got[0], got[1])
        n += 1


def _drain_all(subs: list[tuple[Any, Any]]) -> int:
    """Take every message queued on any subscription right now; returns how many."""
    return sum(_take_all(sub, handler) for sub, handler in subs)


def _spin_drain(node: Any, subs: list[tuple[Any, Any]], rec: Recorder, chunk_interval: float,
                stop: Any, finish: Any) -> None:
    """Wait on the subscriptions (and the finish service) directly; take everything queued of each ready one."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    ctx = node.context
    handles = [s.handle for s, _ in subs]
    by_ptr = {s.handle.pointer: (s, h) for s, h in subs}
    ws = _rclpy.WaitSet(len(handles), 0, 0, 0, 1, 0, ctx.handle)
    last_flush = time.monotonic()
    timeout = int(min(0.05, chunk_interval) * 1e9)
    pending = [s for s, _ in subs]  # subscriptions whose topic has no channel in the bag yet
    all_subs = list(pending)
    next_discover = 0.0
    while not stop.is_set() and ctx.ok():
        ws.clear_entities()
        for h in handles:
            ws.add_subscription(h)
        ws.add_service(finish.handle)
        ws.wait(timeout)
        for ptr in ws.get_ready_entities("subscription"):
            _take_all(*by_ptr[ptr])
        if ws.get_ready_entities("service"):
            got = finish.handle.service_take_request(finish.srv_type.Request)
            if got is not None and got[0] is not None:
                finish.send_response(_on_finish(rec, stop), got[1])
        now = time.monotonic()
        if now - last_flush >= chunk_interval:
            rec.writer.flush()
            last_flush = now
        if now >= next_discover:
            if pending:
                rec.discover(pending)
            rec.publish_status(all_subs)
            next_discover = now + 0.05


def _on_finish(rec: Recorder, stop: Any, request: Any = None, response: Any = None) -> Any:
    """/recorder/finish: stop recording as SIGINT does; the answer comes before the bag is finalised (the last
    status says when it is)."""
    from std_srvs.srv import Trigger

    response = response if response is not None else Trigger.Response()
    stop.set()
    response.success = True
    response.message = f"finishing {rec.writer.path}: {rec.writer.count} message(s) so far"
    print(f"{PROG}: {FINISH_SERVICE} called: {response.message}", file=sys.stderr, flush=True)
    return response


def run(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from actuation_core.topics import RECORDED, by_name

    args = sys.argv if argv is None else argv
    if any(a in ("-h", "--help") for a in args[1:]) and "--ros-args" not in args:
        print(__doc__)
        return 0
    check_env(PROG)
    # Our own SIGINT/SIGTERM handlers only set a flag: the loop then stops between two messages,
    # so an interrupt never lands in the middle of writing a record.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    # the runner sends SIGUSR1 (actuation_core.ros.STACKS_SIGNAL) to a process that outlived SIGINT's grace,
    # for its stacks: by default it would end the recorder in the middle of finalising the bag
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    writer: BagWriter | None = None
    rec: Recorder | None = None
    failure: str | None = None
    stop = stop_flag()
    try:
        node = rclpy.create_node("recorder")
        output = _param(node, "output", "")
        names = _topic_list(_param(node, "topics", ""))
        compression = _param(node, "compression", "none")
        time_base = _param(node, "time_base", "sim")
        chunk_size = _param(node, "chunk_size", 1 << 20)
        chunk_interval = _param(node, "chunk_interval", 0.5)
        executor = _param(node, "executor", "drain")
        show = _param(node, "summary", True)
        reorder_window = _param(node, "reorder_window", REORDER_WINDOW)
        if not output:
            fail("parameter 'output' is required: the bag directory to create "
                 "(--ros-args -p output:=DIR)")
        if Path(output).exists():
            fail(f"output {output!r} already exists; give a new directory (a bag is never overwritten)")
        if compression not in COMPRESSIONS:
            fail(f"parameter 'compression' = {compression!r}; expected one of {', '.join(COMPRESSIONS)}")
        if time_base not in ("sim", "receive"):
            fail(f"parameter 'time_base' = {time_base!r}; expected 'sim' or 'receive'")
        if executor not in ("drain", "single"):
            fail(f"parameter 'executor' = {executor!r}; expected 'drain' or 'single'")
        if not 1024 <= chunk_size <= 1 << 30:
            fail(f"parameter 'chunk_size' = {chunk_size}; expected 1024 .. {1 << 30} bytes")
        if not 0.01 <= chunk_interval <= 3600:
            fail(f"parameter 'chunk_interval' = {chunk_interval}; expected 0.01 .. 3600 s")
        if not 0.0 <= reorder_window <= 60.0:
            fail(f"parameter 'reorder_window' = {reorder_window}; expected 0 .. 60 s of log time")
        try:
            topics = [by_name(n) for n in names] if names else list(RECORDED)
        except KeyError as exc:
            fail(f"parameter 'topics': {exc.args[0]}")
        classes = {t.name: import_msg_type(t.type) for t in topics}
        try:
            for t in topics:
                full_definition(t.type), type_hash(t.type)
        except DefinitionNotFound as exc:
            fail(str(exc))

        writer = BagWriter(output, compression=compression, chunk_size=chunk_size,
                           library="bags.recorder (mcap-python)", reorder_window=round(reorder_window * 1e9))
        rec = Recorder(node, topics, writer, time_base)
        subs = []
        for t in topics:
            handler = rec.make_handler(t)
            if executor == "drain":
                cb = _noop
            else:
                cb = (lambda h: (lambda msg, info: h(msg, info)))(handler)
            qos = table_qos(t)
            # The reader's history depth is local (no effect on QoS matching): keep at least
            # RECORDER_DEPTH so a short stall of the recorder never overwrites unread samples.
            qos.depth = max(qos.depth, RECORDER_DEPTH)
            sub = node.create_subscription(classes[t.name], t.name, cb, qos, raw=True)
            subs.append((sub, handler))
        rec.subs = [s for s, _ in subs]
        if STATUS_TOPIC:
            from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
            from std_msgs.msg import String

            rec.status_pub = node.create_publisher(
                String, STATUS_TOPIC, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                 durability=DurabilityPolicy.TRANSIENT_LOCAL))
            rec.publish_status([s for s, _ in subs], force=True)
        from std_srvs.srv import Trigger

        finish = node.create_service(Trigger, FINISH_SERVICE, lambda req, resp: _on_finish(rec, stop, req, resp))
        print(f"{PROG}: ready: recording {len(topics)} topics to {output} "
              f"(time_base={time_base}, compression={compression}, executor={executor})",
              file=sys.stderr, flush=True)

        # what exists now lives as long as the process: keep it out of the collector's full passes, which then
        # scan only what recording makes (measured: the collector was 6 % of the recorder's CPU)
        gc.freeze()
        try:
            if executor == "drain":
                _spin_drain(node, subs, rec, chunk_interval, stop, finish)
            else:
                from rclpy.executors import SingleThreadedExecutor

                ex = SingleThreadedExecutor()
                ex.add_node(node)
                node.create_timer(chunk_interval, writer.flush)
                node.create_timer(0.05, lambda: rec.publish_status([s for s, _ in subs]))
                while not stop.is_set() and node.context.ok():
                    ex.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        # what is still queued in the readers' histories belongs to the run: take it too
        try:
            _drain_all(subs)
        except Exception:  # context already shut down
            pass
    except BagError as exc:
        failure = str(exc)
        raise
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            if writer is not None and not writer.closed:
                _finish(writer, rec, show)
        except OSError as exc:
            failure = f"writing the bag failed: {exc}"
            raise
        finally:
            if rec is not None:  # a client on another host learns here that the bag is closed (or why not)
                _announce_finalised(rec, failure)
            rclpy.try_shutdown()
    return 0


def _announce_finalised(rec: Recorder, failure: str | None) -> None:
    """The last status: the bag is finalised (``finalise_error``: what went wrong); waits up to 2 s for every
    reader to acknowledge it, so it is not lost with the process."""
    try:
        rec.publish_status(rec.subs, force=True, finalised=failure is None,
                           **({"finalise_error": failure} if failure else {}))
        from rclpy.duration import Duration

        rec.status_pub.wait_for_all_acked(Duration(seconds=2))
    except Exception:  # the context is gone (a signal during start-up): nobody to tell
        pass


def _noop(msg: Any, info: Any = None) -> None:  # pragma: no cover - drain mode takes messages itself
    pass


def _finish(writer: BagWriter, rec: Recorder | None, show: bool) -> None:
    summary = rec.summary() if rec else {}
    if rec is not None and rec.trace is not None:
        rec.trace.write()
    custom = {"bags.recording_summary": json.dumps(summary, separators=(",", ":"))} if summary else {}
    writer.close(custom)
    if summary:
        (writer.path / "recording_summary.yaml").write_text(yaml.safe_dump(summary, sort_keys=False))
        if show:
            print(format_summary(summary), file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    try:
        return run(argv)
    except BagError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # e.g. the disk is full
        print(f"{PROG}: error: writing the bag failed: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["main", "Recorder", "TopicStats", "format_summary"]
