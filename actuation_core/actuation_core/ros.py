"""What every node of the system shares on the ROS side: QoS, parameters, time stamps, ``main()``.

Thin on purpose: the maths lives in the pure modules; this only adapts them
to rclpy.
"""
from __future__ import annotations

import array
import faulthandler
import gc
import math
import os
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from actuation_core import stop
from actuation_core.params import ParameterError, Spec, default_params_file, validate, yaml_value
from actuation_core.topics import Topic, by_name

__all__ = ["qos", "declare_and_validate", "float_array", "set_stamp", "to_stamp", "from_stamp", "fault_event", "Guard",
           "loopback_env", "run", "ParameterError", "addressed_parameters", "unknown_parameter", "refuse_unknown_parameters"]

NS_PER_S = 1_000_000_000


def qos(topic: Topic | str) -> QoSProfile:
    """The QoS profile of ``topic`` from the topic table."""
    t = by_name(topic) if isinstance(topic, str) else topic
    profile = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=t.depth,
        reliability=ReliabilityPolicy.RELIABLE if t.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if t.durability == "transient_local"
                    else DurabilityPolicy.VOLATILE))
    if t.deadline > 0:
        profile.deadline = Duration(nanoseconds=round(t.deadline * 1e9))
    if t.lease > 0:
        profile.liveliness = LivelinessPolicy.AUTOMATIC
        profile.liveliness_lease_duration = Duration(nanoseconds=round(t.lease * 1e9))
    return profile


_ROS_TYPE = {float: Parameter.Type.DOUBLE, int: Parameter.Type.INTEGER, bool: Parameter.Type.BOOL,
             str: Parameter.Type.STRING, list: Parameter.Type.DOUBLE_ARRAY}


def _descriptor(spec: Spec, name: str, read_only: bool) -> ParameterDescriptor:
    """Type, machine-readable range and read-only flag of ``spec``, as ``ros2 param describe`` shows them.

    No dynamic typing: a value of another type is refused by rclpy. Open bounds (``(0, ...]``) cannot be
    said by a ROS range (its bounds are inclusive): the on-set check refuses the bound with a reason.
    """
    when = "applies only at start (read-only)" if read_only else "can be changed while running"
    d = ParameterDescriptor(name=name, type=_ROS_TYPE[spec.kind].value, read_only=read_only,
                            description=f"{spec.description} [{spec.unit}]; accepted {spec.range_text()}; {when}")
    finite = math.isfinite(spec.low) and math.isfinite(spec.high)
    if spec.kind in (float, list) and finite:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    elif spec.kind is int and finite:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)]
    if spec.kind is str and spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.kind is list and read_only:
        # an optional list that is not given has no value (an empty array has no ROS type): a statically
        # typed parameter without a value makes get_parameters, and so `ros2 param dump`, fail
        d.type, d.dynamic_typing = Parameter.Type.NOT_SET.value, True
    return d


def _ros_args(argv: list[str] | None = None) -> tuple[dict[str, str], list[str]]:
    """``-p name:=value`` (``--param``) items of this process's ``--ros-args``, as written, and its
    ``--params-file`` paths."""
    params: dict[str, str] = {}
    files: list[str] = []
    argv, inside = (sys.argv if argv is None else argv)[1:], False
    for i, a in enumerate(argv):
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a in ("-p", "--param") and i + 1 < len(argv):
            name, sep, value = argv[i + 1].partition(":=")
            if sep:
                params[name] = value
        elif inside and a == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return params, files


def _command_line_params() -> dict[str, str]:
    """``-p name:=value`` (``--param``) items of this process's ``--ros-args``, as written."""
    return _ros_args()[0]


#: parameters rclpy itself declares or reads: never refused as unknown
_RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


def addressed_parameters(node_name: str, fq_name: str, argv: list[str] | None = None) -> dict[str, str]:
    """The parameter names this process's command line gives to the node by its name, and where.

    The node's own sections of every ``--params-file`` (``name``, ``/name`` or its fully qualified name) and
    every ``-p``. Sections for every node (``/**`` or another pattern) are not the node's alone: a name there
    may be another node's (the runner checks those against every node of its run).
    """
    from actuation_core.params import flatten, read_parameter_file  # noqa: PLC0415

    params, files = _ros_args(argv)
    out = {name: "-p" for name in params}
    for path in files:
        try:
            doc = read_parameter_file(path)
        except ParameterError:
            continue  # rcl has read it already; its own errors were reported at init
        for key, section in doc.items():
            if str(key).strip() in (node_name, "/" + node_name, fq_name) and isinstance(section, Mapping):
                for name in flatten(section.get("ros__parameters") or {}):
                    out.setdefault(name, f"section '{key}' of {path}")
    return out


def unknown_parameter(name: str, declared: Iterable[str]) -> str | None:
    """``None`` when ``name`` is declared (or rclpy's own); else the closest declared name ("" if none is)."""
    import difflib  # noqa: PLC0415

    declared = sorted(declared)
    if name in declared or name in _RCLPY_PARAMETERS or name.startswith("qos_overrides."):
        return None
    close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
    return close[0] if close else ""


def refuse_unknown_parameters(node: Node, argv: list[str] | None = None) -> None:
    """Raise :class:`ParameterError` for a parameter given to ``node`` by name that it does not declare.

    rclpy ignores such an override without a word, so a misspelt name would run with the default. The
    message names the closest declared parameter.
    """
    declared = list(node._parameters)  # noqa: SLF001 - rclpy keeps no public list of the names
    for name, where in addressed_parameters(node.get_name(), node.get_fully_qualified_name(), argv).items():
        close = unknown_parameter(name, declared)
        if close is None:
            continue
        raise ParameterError(f"{node.get_name()}: unknown parameter '{name}' ({where}): "
                             + (f"did you mean '{close}'?" if close else "it declares no parameter of that name")
                             + " (docs/interface.md lists every node's parameters)")


class _Registry:
    """The specs of a node's parameters and what applies a change live; behind its on-set callback."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.specs: dict[str, Spec] = {}
        self.live: dict[str, Callable[[str, Any], None]] = {}
        self.declaring = False
        node.add_on_set_parameters_callback(self.on_set)

    def on_set(self, params: list[Parameter]):
        from rcl_interfaces.msg import SetParametersResult  # noqa: PLC0415

        if self.declaring:  # declare_parameter runs the callbacks too: those values were checked before
            return SetParametersResult(successful=True)
        owner = self.node.get_name()
        checked = []
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:  # e.g. use_sim_time: rclpy's own
                continue
            try:
                value = spec.check(p.value, owner)
            except ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc).replace(
                    f"parameter '{spec.name}'", f"parameter '{p.name}'", 1))
            apply = self.live.get(p.name)
            if apply is None:
                return SetParametersResult(successful=False, reason=f"{owner}: parameter '{p.name}' applies only at "
                                                                    f"start: restart the node with the new value")
            checked.append((apply, p.name, value))
        for apply, name, value in checked:
            try:
                apply(name, value)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=f"{owner}: parameter '{name}': {exc}")
            self.node.get_logger().info(f"parameter '{name}' set to {value!r} (applied live)")
        return SetParametersResult(successful=True)


def _registry(node: Node) -> _Registry:
    reg = getattr(node, "_actuation_params", None)
    if reg is None:
        reg = node._actuation_params = _Registry(node)  # noqa: SLF001
    return reg


def declare_and_validate(node: Node, specs: Iterable[Spec], prefix: str = "",
                         live: Mapping[str, Callable[[str, Any], None]] | None = None) -> dict[str, Any]:
    """Declare ``specs`` as ROS parameters ``prefix + name`` of ``node``; return the validated values.

    The returned keys are the specs' names, without ``prefix``.
    Required parameters (no default) must come from a parameter file or the
    command line; :class:`ParameterError` names the first one missing, of the wrong type or out
    of range. ``live`` maps the names (without prefix) that may change while the node runs to what
    applies a new value (``apply(full_name, value)``, raising ValueError to refuse it); every other
    parameter is read-only. Every later change (``ros2 param set``, a parameter service) is checked
    with the same spec and refused with the reason when it is out of range or not live.
    """
    reg = _registry(node)
    live = live or {}
    values: dict[str, Any] = {}
    specs = tuple(specs)
    overrides = getattr(node, "_parameter_overrides", {})
    cli = _command_line_params()
    for spec in specs:
        name = prefix + spec.name
        if name in cli:  # rcl keeps a parameter file's value over a -p of another type: the -p is what was meant
            given_text = cli[name]
            try:
                spec.check(yaml_value(given_text), node.get_name())
            except ParameterError as exc:
                raise ParameterError(str(exc).replace(f"parameter '{spec.name}'", f"parameter '{name}'", 1)) from None
        given = overrides.get(name)
        if given is not None and spec.kind is list and given.value == "null":
            # `ros2 param dump` writes a list that was never set as null, which rcl reads as the string
            # 'null': the dump reloads as it is
            del overrides[name]
            given = None
        if given is not None:
            value = given.value
            try:
                checked = spec.check(value, node.get_name())
            except ParameterError as exc:
                raise ParameterError(str(exc).replace(f"parameter '{spec.name}'", f"parameter '{name}'", 1)) from None
            if spec.kind is float or spec.kind is list:  # 5 for a double: as the user meant it, not a type error
                overrides[name] = Parameter(name, _ROS_TYPE[spec.kind], list(checked) if spec.kind is list else checked)
        default = spec.default if spec.kind is not list else None  # an empty list has no ROS type
        if spec.kind is list and spec.default:
            default = [float(v) for v in spec.default]
        if spec.kind is list and name in overrides and default is None:
            default = list(overrides[name].value)
        reg.specs[name] = spec
        if spec.name in live:
            reg.live[name] = live[spec.name]
        reg.declaring = True
        try:
            desc = _descriptor(spec, name, read_only=spec.name not in live)
            typed = desc.type != Parameter.Type.NOT_SET.value
            param = node.declare_parameter(name, _ROS_TYPE[spec.kind] if default is None and typed else default, desc)
        finally:
            reg.declaring = False
        values[spec.name] = None if param.type_ == Parameter.Type.NOT_SET else param.value
    try:
        return validate(specs, values, node.get_name())
    except ParameterError as exc:
        if prefix:  # name the parameter as the user writes it
            raise ParameterError(str(exc).replace("parameter '", f"parameter '{prefix}", 1)) from None
        raise


def float_array(values) -> array.array:
    """``values`` as ``array('d')``: the fast path of rosidl's ``float64[]`` setters (no per-element check)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def set_stamp(stamp, t_ns: int) -> None:
    """Set a ``builtin_interfaces/Time`` to ``t_ns`` nanoseconds in place (the per-step path: no new message)."""
    stamp.sec, stamp.nanosec = divmod(t_ns, NS_PER_S)


def to_stamp(t_ns: int):
    """``builtin_interfaces/Time`` for ``t_ns`` nanoseconds."""
    from builtin_interfaces.msg import Time  # noqa: PLC0415

    return Time(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S)


def from_stamp(stamp) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def fault_event(msg_type: Any, t_ns: int, source: str, kind: str, target: str, detail: str, *,
                severity: int, run_id: int) -> Any:
    """An ``interfaces/msg/FaultEvent`` (``msg_type``) stamped ``t_ns`` of simulated time.

    ``severity`` is one of ``msg_type.SEVERITY_INFO``, ``SEVERITY_DEGRADED``, ``SEVERITY_INVALID``: what the
    event does to the run's verdict; ``run_id`` the run it belongs to (0: before any run).
    """
    ev = msg_type()
    ev.header.stamp = to_stamp(t_ns)
    ev.source, ev.kind, ev.target, ev.detail = source, kind, target, detail
    ev.severity = severity
    ev.run_id = run_id
    return ev


class Guard:
    """Run integrity of one node on the ROS side: what it rejects and who else publishes its topics.

    - :meth:`reject` counts a rejected message (:class:`actuation_core.integrity.Rejections`); the first of
      each ``(topic, reason)`` is logged, naming the publishers the graph shows on the topic, and reported
      on ``/faults`` as INVALID; more of the same are reported with their count at most once a second.
    - :meth:`ignore` counts a message that is dropped without harm to the run (a stood-in actuator's late
      messages): logged once, no event (the stand-in itself is reported).
    - Once a wall-clock second it looks up the publishers of every topic the node owns
      (:func:`actuation_core.topics.owned_by`); any other publisher is logged and reported on ``/faults``
      as INVALID, once per endpoint. No graph query runs per message.

    ``now_ns`` gives the node's simulated time for the events' stamps.
    """

    GRAPH_PERIOD = 1.0     # s of wall-clock time between two looks at the graph
    UNKNOWN_GRACE = 5.0    # s an endpoint may stay without a known node before it counts as foreign

    def __init__(self, node: Node, fault_type: Any, publisher: Any, now_ns: Callable[[], int]):
        from rclpy.clock import Clock, ClockType  # noqa: PLC0415

        from actuation_core.integrity import Rejections  # noqa: PLC0415
        from actuation_core.topics import owned_by  # noqa: PLC0415

        self.node, self._Fault, self._pub, self._now_ns = node, fault_type, publisher, now_ns
        self.name = node.get_name()
        self.run_id = 0
        self.rejections = Rejections()
        self.ignored: dict[tuple[str, str], int] = {}
        self._watched = owned_by(self.name)
        self._reported: set[tuple[str, str]] = set()
        self._unknown_since: dict[tuple[str, str], float] = {}
        node.create_timer(self.GRAPH_PERIOD, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def fault(self, kind: str, target: str, detail: str, severity: int, t_ns: int | None = None) -> None:
        self._pub.publish(fault_event(self._Fault, self._now_ns() if t_ns is None else t_ns, self.name, kind,
                                      target, detail, severity=severity, run_id=self.run_id))

    def new_run(self, run_id: int) -> None:
        """Count from zero for run ``run_id`` (the log keeps what the previous run rejected); foreign publishers
        still in the graph are reported again, for this run."""
        self.end_of_run()
        self.run_id = run_id
        self._reported.clear()
        self.check_graph()

    def end_of_run(self) -> None:
        """Log what this run rejected and ignored, if anything; counts start again at the next run."""
        from actuation_core.integrity import run_text  # noqa: PLC0415

        if self.rejections.counts or self.ignored:
            parts = [f"rejected {self.rejections.total()}: {self.rejections.summary()}"] if self.rejections.counts \
                else []
            parts += [f"ignored {n} on {topic} ({why})" for (topic, why), n in self.ignored.items()]
            self.node.get_logger().warn(f"run {run_text(self.run_id)}: " + "; ".join(parts))
        self.rejections.clear()
        self.ignored.clear()

    def reject(self, topic: str, reason: str, detail: str) -> None:
        """A message on ``topic`` was rejected for ``reason`` (a short class of reasons, the counting key);
        ``detail`` says what was wrong with it, with values."""
        n = self.rejections.add(topic, reason, time.monotonic())
        if n == 0:
            return
        if n > 1:  # more of a kind already reported, the last report an interval ago or more
            self._report_count(topic, reason, n)
            return
        why = (f"rejected a message on {topic} ({reason}): {detail}; publishers on {topic}: "
               f"{self.publishers_text(topic)}")
        self.node.get_logger().error(why)
        self.fault("rejected_message", topic, why, self._Fault.SEVERITY_INVALID)

    def _report_count(self, topic: str, reason: str, n: int) -> None:
        self.fault("rejected_message", topic, f"{n} messages on {topic} rejected so far in this run ({reason})",
                   self._Fault.SEVERITY_INVALID)

    def ignore(self, topic: str, why: str) -> None:
        key = (topic, why)
        self.ignored[key] = self.ignored.get(key, 0) + 1
        if self.ignored[key] == 1:
            self.node.get_logger().warn(f"ignoring messages on {topic}: {why}")

    def publishers_text(self, topic: str) -> str:
        infos = self.node.get_publishers_info_by_topic(topic)
        return ", ".join(f"{_node_text(i)} ({_gid_text(i.endpoint_gid)})" for i in infos) or "none in the graph"

    def _tick(self) -> None:
        for topic, reason, n in self.rejections.pending(time.monotonic()):
            self._report_count(topic, reason, n)
        self.check_graph()

    def check_graph(self) -> None:
        from actuation_core.integrity import foreign_publishers  # noqa: PLC0415

        now = time.monotonic()
        for topic in self._watched:
            infos = {_gid_text(i.endpoint_gid): i for i in self.node.get_publishers_info_by_topic(topic.name)}
            foreign, unknown = foreign_publishers(((i.node_name, g) for g, i in infos.items()), topic.publishers)
            for g in unknown:
                if now - self._unknown_since.setdefault((topic.name, g), now) >= self.UNKNOWN_GRACE:
                    foreign.append(g)
            for g in foreign:
                if (topic.name, g) in self._reported:
                    continue
                self._reported.add((topic.name, g))
                why = (f"a foreign publisher on {topic.name}: {_node_text(infos[g])} (endpoint {g}); only "
                       f"{' and '.join(topic.publishers)} of this run may publish it (another run on this domain, "
                       f"or a process injecting messages); every message on it is checked for this run's id, "
                       f"step, sequence and finite values, but the record has its traffic")
                self.node.get_logger().error(why)
                self.fault("foreign_publisher", topic.name, why, self._Fault.SEVERITY_INVALID)


def _gid_text(gid) -> str:
    return bytes(gid[:16]).hex()


def _node_text(info) -> str:
    from actuation_core.integrity import UNKNOWN_NODE  # noqa: PLC0415

    if info.node_name == UNKNOWN_NODE:
        return "a publisher of no known ROS node"
    return f"node {info.node_namespace.rstrip('/')}/{info.node_name}"


def fastdds_profile() -> Path:
    """The Fast DDS profile of a run: UDPv4 on 127.0.0.1 only, no shared memory (see the file's comment)."""
    return default_params_file().parent / "fastdds_loopback.xml"


def loopback_env(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a DDS process of this run: own domain, discovery and traffic on loopback only.

    Unless ``base`` (default: this process's environment) selects the network mode
    (``ACTUATION_DDS_ADDRESS``, ``ACTUATION_DDS_PEERS``: see :mod:`actuation_core.dds`): then traffic
    goes over that address only, to those peers only, with the profile written for them.
    """
    from actuation_core.dds import network_mode, write_network_profile  # noqa: PLC0415

    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    mode = network_mode(env)
    if mode is not None:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"  # discovery as the profile says
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(write_network_profile(*mode))
        return env
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(fastdds_profile()))
    return env


def run(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """Spin the node built by ``make_node`` until shutdown; return the process exit code.

    Exit codes: 0 clean stop (SIGINT/SIGTERM/SIGHUP or the node finished), 2 bad
    parameter (the message names it and its accepted range), 1 any other error, :data:`EXIT_HUNG` (4) the
    node's work ended but its shutdown hung (it left by its own watchdog, its log has the stacks), and death by
    :data:`TEARDOWN_SIGNAL` (SIGALRM) the same where the hang held the GIL (see :func:`_bound_teardown`).

    A signal only sets a flag (:mod:`actuation_core.stop`): the spin loop leaves at the next turn (within
    ``SPIN_PERIOD``), then the node is closed and destroyed while its context is
    still valid. rclpy's own handlers would shut the context down under a running
    callback, which then fails ("context is invalid") and ends the process with 1.
    A process still running ``EXIT_GRACE`` s after its shutdown began (a signal, the
    node done) prints the stacks of all threads and leaves with :data:`EXIT_HUNG`. A process
    whose Python threads cannot run at all (a C call or a collection holding the GIL)
    prints them on SIGUSR1 (:data:`STACKS_SIGNAL`, at C level, without the GIL): the
    runner sends it before it escalates to SIGTERM, so its log says where it hung.
    """
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

    try:
        rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl refuses the command line or a parameter file (not a mapping, anchors, ...)
        print(f"[FATAL] {_rcl_reason(exc)}", file=sys.stderr, flush=True)
        return 2
    proc = _Exit()
    faulthandler.register(STACKS_SIGNAL, all_threads=True)
    threading.Thread(target=proc.watch, name="exit-watchdog", daemon=True).start()
    executor = None
    try:
        proc.node = make_node()
        refuse_unknown_parameters(proc.node, args)
        # what start-up built lives until the end: out of the collector's way (cheaper collections while
        # running, none of it traversed again at exit)
        gc.freeze()
        stop.arm()  # from here on a signal only sets the flag: the loop below leaves, the node is destroyed
        executor = _executor()
        executor.add_node(proc.node)
        while proc.running():
            executor.spin_once(timeout_sec=SPIN_PERIOD)
        proc.code = getattr(proc.node, "exit_code", 0)
    except ParameterError as exc:
        print(f"[FATAL] {exc}", file=sys.stderr, flush=True)
        proc.code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        proc.code = getattr(proc.node, "exit_code", 0)
    finally:
        stop.STOP.set()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)  # no callback runs while the node's entities are destroyed
        _bound_teardown()
        if proc.node is not None:
            close = getattr(proc.node, "close", None)
            if close is not None:
                close()
            trace = getattr(proc.node, "trace", None)  # actuation_core.steptrace (benchmarks): on when asked
            if trace is not None:
                trace.write()
            proc.node.destroy_node()
        rclpy.try_shutdown()
        # the alarm stays armed: the DDS participant itself goes when the context is collected, at interpreter exit
        # leaving: Python resets its own handlers to the default at finalisation, and a SIGINT then (a runner
        # stopping everything as this node finishes by itself) killed the process with -2 while DDS was torn
        # down; the exit watchdog still ends a hang
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)
    return proc.code


def _rcl_reason(exc: Exception) -> str:
    """rcl's error as one line, without its source locations (``, at /project/src/parse.c:835``)."""
    text = " ".join(str(exc).split())
    text = re.sub(r",? at /\S+:\d+", "", text)
    return text.replace("failed to initialize rcl: ", "")


def _bound_teardown() -> None:
    """End the process within :data:`TEARDOWN_LIMIT` s of now even if the clean-up blocks in C with the GIL held.

    rclpy's ``destroy_node`` does the DDS teardown in C without releasing the GIL, and on a loaded machine it
    sometimes did not come back (once in each of two full suites: a sync_controller and an ha_plant, both
    after complete runs, stuck over 5.5 s in ``Node.destroy_node`` -> ``destroy_when_not_in_use``; before that a
    surface_plant beside a second run's nodes, until SIGKILL); no Python thread, the exit watchdog included, runs
    meanwhile. Two things that need no Python then: faulthandler's own C thread prints the stacks half a second
    before the limit, and the kernel ends the process with :data:`TEARDOWN_SIGNAL` at the limit (its default
    action, armed here). Both stay armed to the end (the participant is deleted when the context is collected,
    at interpreter exit). The runner reports such an exit as ``hung_at_exit`` with the stacks."""
    faulthandler.dump_traceback_later(TEARDOWN_LIMIT - 0.5, exit=False)
    signal.signal(TEARDOWN_SIGNAL, signal.SIG_DFL)
    signal.setitimer(signal.ITIMER_REAL, TEARDOWN_LIMIT)


#: signal on which a node prints the stacks of all its threads (C level: works while the GIL is held)
STACKS_SIGNAL = signal.SIGUSR1

#: exit code of a node whose work ended but whose shutdown (spin loop or clean-up) hung past EXIT_GRACE
EXIT_HUNG = 4

#: the signal that ends a process whose clean-up hangs with the GIL held (its default action: terminate)
TEARDOWN_SIGNAL = signal.SIGALRM

#: longest time the spin loop blocks before it looks at the stop flag [s]
SPIN_PERIOD = 0.1

#: seconds a process may take to leave once its shutdown began (SIGINT/SIGTERM, or its node is done);
#: less than the runner's SIGINT grace (5 s), so a hang is reported with stacks instead of ending in SIGKILL
EXIT_GRACE = 4.0

#: seconds the clean-up (close, destroy_node, shutdown) may take before the kernel ends the process
#: (:func:`_bound_teardown`): after the exit watchdog's EXIT_GRACE, still under the runner's 5 s
TEARDOWN_LIMIT = EXIT_GRACE + 0.4


class _Exit:
    """The process's node, exit code and stop flag, watched by a daemon thread (:meth:`watch`).

    The spin loop itself may never return after a signal (a callback that hangs), and clean-up may
    hang: either way the process leaves.
    """

    def __init__(self) -> None:
        self.node: Node | None = None
        self.code = 0

    def running(self) -> bool:
        return not stop.STOP.is_set() and rclpy.ok() and not getattr(self.node, "done", False)

    def watch(self) -> None:
        while self.running():
            time.sleep(0.1)
        time.sleep(EXIT_GRACE)
        print(f"[WARN] still running {EXIT_GRACE:g} s after the shutdown began (spin loop or clean-up hangs); "
              f"stacks of all threads:", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(self.code or getattr(self.node, "exit_code", 0) or EXIT_HUNG)


def _executor():
    """EventsExecutor (about half the per-message latency of the default one, see the notes), unless disabled."""
    if os.environ.get("ACTUATION_EXECUTOR", "events") == "events":
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415

    return SingleThreadedExecutor()


def missing_lockstep_peers(node: Node) -> list[str]:
    """Lock-step connections ``node`` does not yet see in the ROS graph, as ``name (role topic)``."""
    from actuation_core.topics import LOCKSTEP_EDGES  # noqa: PLC0415

    missing = []
    for topic, role, name in LOCKSTEP_EDGES:
        infos = node.get_subscriptions_info_by_topic(topic) if role == "sub" else node.get_publishers_info_by_topic(topic)
        if not any(i.node_name == name for i in infos):
            missing.append(f"{name} ({'subscription to' if role == 'sub' else 'publisher of'} {topic})")
    return missing
