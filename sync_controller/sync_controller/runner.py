"""``run``: start every node as its own OS process, run one scenario, stop them all.

Executables are resolved the way ``ros2 run`` resolves them (the ament index:
``<prefix>/lib/<package>/<executable>`` of the package's prefix on
``AMENT_PREFIX_PATH``). Every process gets the run's own ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so nothing leaves this machine
and parallel runs never see each other. The runner waits until the simulation
master reports every peer connected, starts the run through ``/sim/start``,
follows ``/sim/status`` (progress once a second), and stops the nodes with
SIGINT, then SIGTERM, then SIGKILL. Its exit code is non-zero, naming the
node, when any node failed.
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from actuation_core.params import default_params_file, yaml_value
from actuation_core.ros import loopback_env
from actuation_core.topics import RECORDED
from sync_controller.controllers import CONTROLLERS
from sync_controller.scenarios import SCENARIOS, scenario_overrides

__all__ = ["RunConfig", "RunResult", "run_scenario", "resolve_executable", "loopback_env", "main"]

PLANT_NODES = (("surface_plant", "surface_plant"), ("ha_plant", "ha_plant"), ("eha_plant", "eha_plant"),
               ("sync_controller", "sync_controller"))


#: processes that may end by themselves before the run does
MAY_FINISH = ("fcc_emulator",)
#: nodes the simulation survives: surface_plant stands in for a lost actuator with its damping model
SURVIVABLE = ("ha_plant", "eha_plant")


class RunError(RuntimeError):
    """A run could not be set up or did not complete."""


def resolve_executable(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>`` as ``ros2 run`` finds it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix  # noqa: PLC0415

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError:
        raise RunError(f"package '{package}' is not in the ament index (AMENT_PREFIX_PATH="
                       f"{os.environ.get('AMENT_PREFIX_PATH', '')!r}); run scripts/setup") from None
    exe = prefix / "lib" / package / executable
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise RunError(f"no executable '{executable}' in package '{package}' (looked for {exe})")
    return exe


def free_domain_id() -> int:
    """A random ROS domain id in 1..101 (ports stay below the ephemeral range)."""
    return random.SystemRandom().randint(1, 101)


@dataclass
class RunConfig:
    """One run of the distributed system."""

    scenario: str = "square"
    controller: str = "pid"
    duration: float = 5.0
    control_rate: float = 1000.0
    nodes: int = 10
    pacing: str = "fast"
    speed: float = 1.0
    params_file: Path | None = None
    record: Path | None = None            # bag directory to write, or None
    out_dir: Path = Path("runs")
    domain_id: int | None = None
    start_timeout: float = 60.0
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)  # more overrides per node
    kill: list[tuple[str, float]] = field(default_factory=list)     # fault injection: (node, sim time [s])
    stagger: float = 0.0                  # seconds between process starts (start-order tests)
    reverse: bool = False                 # start the processes in reverse order
    omit: tuple[str, ...] = ()            # do not start these nodes (tests of the start-up timeout)
    fcc_profile: Path | None = None       # start the example FCC emulator with this profile (demand from topic)
    fcc_summary: Path | None = None       # where the FCC emulator writes its JSON summary
    quiet: bool = False


@dataclass
class RunResult:
    ok: bool
    message: str
    wall_time: float = 0.0
    real_time_factor: float = 0.0
    bag: Path | None = None
    logs: Path | None = None
    exit_codes: dict[str, int] = field(default_factory=dict)


def _overrides(cfg: RunConfig) -> dict[str, dict[str, Any]]:
    over = scenario_overrides(cfg.scenario)
    over.setdefault("surface_plant", {}).update({"exchange.step": 1.0 / cfg.control_rate, "exchange.nodes": cfg.nodes,
                                                 "sim.duration": cfg.duration, "sim.pacing": cfg.pacing,
                                                 "sim.speed": cfg.speed})
    over.setdefault("sync_controller", {}).update({"control_rate": cfg.control_rate, "controller": cfg.controller})
    if cfg.fcc_profile is not None:
        over["sync_controller"]["demand.source"] = "topic"
    for node, vals in cfg.extra.items():
        over.setdefault(node, {}).update(vals)
    return over


def _ros_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"
    if isinstance(v, float):
        return repr(v)
    return str(v)


class _Proc:
    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path):
        self.name = name
        self.log = log
        self._fh = open(log, "wb")
        self.p = subprocess.Popen(argv, env=env, stdout=self._fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  start_new_session=True)

    def alive(self) -> bool:
        return self.p.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                os.killpg(self.p.pid, sig)
            except ProcessLookupError:
                pass

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in lines[-n:])

    def close(self) -> None:
        self._fh.close()


def _stop(procs: list[_Proc], grace: float = 5.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, each after a grace period; reap everything.

    A process still there after SIGINT's grace first gets ``STACKS_SIGNAL`` (it prints the stacks of its
    threads into its log, even when its Python threads cannot run), then SIGTERM.
    """
    from actuation_core.ros import STACKS_SIGNAL  # noqa: PLC0415

    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
        alive = [p for p in procs if p.alive()]
        if not alive:
            break
        for p in alive:
            if sig == signal.SIGTERM:
                p.signal(STACKS_SIGNAL)
                time.sleep(0.2)
            p.signal(sig)
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(p.alive() for p in alive):
            time.sleep(0.02)
    for p in procs:
        try:
            p.p.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            pass
        p.close()


def run_scenario(cfg: RunConfig) -> RunResult:
    """Run ``cfg`` with every node in its own process; never leaves a process behind."""
    if cfg.scenario not in SCENARIOS:
        raise RunError(f"unknown scenario '{cfg.scenario}'; choose one of: {', '.join(SCENARIOS)}")
    params = Path(cfg.params_file) if cfg.params_file else default_params_file()
    if not params.is_file():
        raise RunError(f"parameter file {params} does not exist")
    domain = cfg.domain_id if cfg.domain_id is not None else free_domain_id()
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    logs = Path(cfg.out_dir) / "logs" / f"{cfg.scenario}-{cfg.controller}-{stamp}-d{domain}"
    logs.mkdir(parents=True, exist_ok=True)
    env = loopback_env(domain)
    over = _overrides(cfg)
    plan = []
    for node, (pkg, exe) in zip((n for n, _ in PLANT_NODES), PLANT_NODES):
        argv = [str(resolve_executable(pkg, exe)), "--ros-args", "--params-file", str(params)]
        if node != "surface_plant":
            argv += ["-p", "use_sim_time:=true"]
        for key, value in over.get(node, {}).items():
            argv += ["-p", f"{key}:={_ros_value(value)}"]
        plan.append((node, argv))
    if cfg.record is not None:
        if Path(cfg.record).exists():
            raise RunError(f"bag directory {cfg.record} already exists; choose a new one")
        argv = [str(resolve_executable("bags", "recorder")), "--ros-args", "-p", f"output:={cfg.record}",
                "-p", "use_sim_time:=true"]
        for key, value in over.get("recorder", {}).items():
            argv += ["-p", f"{key}:={_ros_value(value)}"]
        plan.insert(0, ("recorder", argv))
    if cfg.fcc_profile is not None:
        argv = [str(resolve_executable("sync_controller", "fcc_emulator")), "--ros-args", "-p", "use_sim_time:=true",
                "-p", f"profile:={Path(cfg.fcc_profile).resolve()}"]
        if cfg.fcc_summary is not None:
            argv += ["-p", f"summary:={Path(cfg.fcc_summary).resolve()}"]
        plan.append(("fcc_emulator", argv))

    say = (lambda *_: None) if cfg.quiet else (lambda msg: print(f"run: {msg}", file=sys.stderr, flush=True))
    say(f"{cfg.scenario} / {cfg.controller}: {len(plan)} processes on ROS_DOMAIN_ID={domain} (loopback only), "
        f"logs in {logs}")
    import rclpy  # noqa: PLC0415

    procs: list[_Proc] = []
    t_wall0 = time.monotonic()
    result = RunResult(ok=False, message="not started", logs=logs, bag=cfg.record)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain, args=[])
    plan = [step for step in plan if step[0] not in cfg.omit]
    if cfg.reverse:
        plan.reverse()
    try:
        for name, argv in plan:
            procs.append(_Proc(name, argv, env, logs / f"{name}.log"))
            if cfg.stagger > 0:
                time.sleep(cfg.stagger)
        result = _supervise(cfg, procs, context, say)
    finally:
        recorder = [p for p in procs if p.name == "recorder"]
        _stop([p for p in procs if p.name != "recorder"])
        _stop(recorder, grace=60.0)
        rclpy.try_shutdown(context=context)
    for p in procs:
        result.exit_codes[p.name] = p.p.returncode
    bad = [f"{p.name} (exit {p.p.returncode})" for p in procs if p.p.returncode not in (0, None)]
    if bad and result.ok:
        result.ok = False
        result.message = "node(s) failed at shutdown: " + ", ".join(bad) + "".join(
            f"\n  last lines of {p.log}:\n{p.tail(40)}" for p in procs if p.p.returncode not in (0, None))
    result.wall_time = time.monotonic() - t_wall0
    return result


def _supervise(cfg: RunConfig, procs: list[_Proc], context, say) -> RunResult:
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.node import Node  # noqa: PLC0415

    from actuation_core.ros import qos  # noqa: PLC0415
    from interfaces.msg import SimStatus  # noqa: PLC0415
    from interfaces.srv import Start  # noqa: PLC0415

    node = Node("runner", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    status: dict[str, Any] = {}
    node.create_subscription(SimStatus, "/sim/status", lambda m: status.update(msg=m), qos("/sim/status"))
    client = node.create_client(Start, "/sim/start")
    watcher = None
    if cfg.record is not None:
        from bags.readiness import RecorderWatcher  # noqa: PLC0415

        watcher = RecorderWatcher(node)
    kills = sorted(cfg.kill, key=lambda k: k[1])
    unknown = [n for n, _ in kills if n not in {p.name for p in procs}]
    if unknown:
        raise RunError(f"cannot kill {', '.join(unknown)}: not a node of this run "
                       f"({', '.join(p.name for p in procs)})")
    if kills:
        from rosgraph_msgs.msg import Clock  # noqa: PLC0415

        def on_clock(msg) -> None:
            t = msg.clock.sec + msg.clock.nanosec * 1e-9
            while kills and t >= kills[0][1]:
                name, when = kills.pop(0)
                victim = next(p for p in procs if p.name == name)
                say(f"fault injection: SIGKILL {name} at t = {t:.3f} s (asked for {when:g} s)")
                victim.signal(signal.SIGKILL)

        node.create_subscription(Clock, "/clock", on_clock, qos("/clock"))

    lost: list[str] = []

    def dead() -> _Proc | None:
        for p in procs:
            if p.alive() or (p.name in MAY_FINISH and p.p.returncode == 0):
                continue  # an external client such as the FCC emulator may finish on its own
            if p.name in SURVIVABLE and started:
                if p.name not in lost:
                    lost.append(p.name)
                    say(f"{p.name} exited with code {p.p.returncode} during the run; the run goes on with "
                        f"surface_plant's damping-model stand-in")
                continue
            return p
        return None

    def failed(p: _Proc) -> RunResult:
        return RunResult(ok=False, message=f"node '{p.name}' exited with code {p.p.returncode} before the run "
                         f"finished; last lines of {p.log}:\n{p.tail()}")

    try:
        # 1. wait for every peer, then start
        deadline = time.monotonic() + cfg.start_timeout
        last_reason = "surface_plant's /sim/start service is not available"
        started = False
        while not started:
            if (p := dead()) is not None:
                return failed(p)
            if time.monotonic() > deadline:
                return RunResult(ok=False, message=f"not ready after {cfg.start_timeout:g} s: {last_reason}")
            if cfg.record is not None:
                ready, why = _recorder_ready(node, watcher)
                if not ready:
                    last_reason = why
                    ex.spin_once(timeout_sec=0.1)
                    continue
            if cfg.fcc_profile is not None and not any(
                    i.node_name == "fcc_emulator" for i in node.get_subscriptions_info_by_topic("/surface/state")):
                last_reason = "fcc_emulator has not subscribed to /surface/state"
                ex.spin_once(timeout_sec=0.1)
                continue
            if not client.service_is_ready():
                ex.spin_once(timeout_sec=0.1)
                continue
            future = client.call_async(Start.Request(duration=float(cfg.duration)))
            ex.spin_until_future_complete(future, timeout_sec=5.0)
            if future.done() and future.result().success:
                started = True
            else:
                last_reason = future.result().message if future.done() else "/sim/start did not answer"
                time.sleep(0.2)
        say(f"started: {cfg.duration:g} s of simulated time, pacing {cfg.pacing}")
        # 2. follow the run
        t_start = time.monotonic()
        last_print = t_start
        while True:
            ex.spin_once(timeout_sec=0.1)
            msg = status.get("msg")
            if msg is not None and msg.state == SimStatus.STATE_FAILED:
                return RunResult(ok=False, message=f"surface_plant reports failure: {msg.message}")
            if msg is not None and msg.state == SimStatus.STATE_FINISHED:
                # let the last states and commands reach the recorder
                end = time.monotonic() + 0.5
                while time.monotonic() < end:
                    ex.spin_once(timeout_sec=0.05)
                say(f"finished: real-time factor {msg.real_time_factor:.2f} "
                    f"({time.monotonic() - t_start:.1f} s wall)")
                if lost:
                    codes = ", ".join(f"{n} (exit {next(p for p in procs if p.name == n).p.returncode})" for n in lost)
                    return RunResult(ok=False, real_time_factor=msg.real_time_factor,
                                     message=f"the run finished, but node(s) failed during it: {codes}; "
                                             f"surface_plant stood in for them")
                return RunResult(ok=True, message="finished", real_time_factor=msg.real_time_factor)
            if (p := dead()) is not None:
                return failed(p)
            now = time.monotonic()
            if now - last_print >= 2.0 and msg is not None:
                last_print = now
                t_sim = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                lag = f", lag {msg.lag * 1e3:.0f} ms" if msg.pacing == "realtime" else ""
                say(f"t = {t_sim:6.2f} / {cfg.duration:g} s, real-time factor {msg.real_time_factor:.2f}{lag}")
    finally:
        node.destroy_node()
        ex.shutdown()


def _recorder_ready(node, watcher) -> tuple[bool, str]:
    """The recorder has matched every publisher of the run's nodes (seen in the graph is not enough:
    a late DDS match lost the first samples although the lock-step topics are transient-local)."""
    try:
        subs = dict(node.get_subscriber_names_and_types_by_node("recorder", "/"))
    except Exception:  # the recorder is not discovered yet
        return False, "recorder not discovered yet"
    if not all(t.name in subs for t in RECORDED):
        return False, "recorder has not subscribed to every topic"
    nodes = {n for n, _ in PLANT_NODES}
    own = [t.name for t in RECORDED if t.publisher in nodes]
    unseen = [t for t in own if node.count_publishers(t) == 0]
    if unseen:
        return False, f"publishers of {', '.join(unseen)} not in the graph yet"
    return watcher.matched(node, own)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="square", choices=sorted(SCENARIOS))
    ap.add_argument("--controller", default="pid", choices=CONTROLLERS)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5)")
    ap.add_argument("--control-rate", type=float, default=1000.0, help="controller rate = exchange rate [Hz]")
    ap.add_argument("--nodes", type=int, default=10, help="interface nodes per exchange step (default 10)")
    ap.add_argument("--pacing", default="fast", choices=("fast", "realtime"))
    ap.add_argument("--speed", type=float, default=1.0, help="realtime pacing: simulated s per wall s")
    ap.add_argument("--params", type=Path, help="ROS 2 parameter file (default: Table 5)")
    ap.add_argument("--record", type=Path, help="write a bag to this new directory")
    ap.add_argument("--out-dir", type=Path, default=Path("runs"), help="where logs go (default ./runs)")
    ap.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: random)")
    ap.add_argument("--start-timeout", type=float, default=60.0, help="seconds to wait for every node")
    ap.add_argument("--fcc-profile", type=Path, help="run the example FCC emulator with this demand profile")
    ap.add_argument("--inputs-from", type=Path, metavar="BAG",
                    help="drive the run with the demand and load recorded in BAG (compare controllers on the "
                         "same recorded inputs)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="set a ROS parameter of one node, e.g. ha_plant.fault.kind=valve_jam or "
                         "sync_controller.fault.input.topic=/eha/state (repeatable)")
    ap.add_argument("--kill", action="append", default=[], metavar="NODE@T",
                    help="fault injection: SIGKILL node NODE at simulated time T seconds (repeatable)")
    a = ap.parse_args(argv)
    extra: dict[str, dict[str, Any]] = {}
    for item in a.set:
        target, eq, value = item.partition("=")
        node_name, dot, param = target.partition(".")
        if not (eq and dot and param and node_name in {n for n, _ in PLANT_NODES} | {"recorder"}):
            ap.error(f"--set {item!r}: expected NODE.PARAM=VALUE with NODE one of "
                     f"{', '.join(n for n, _ in PLANT_NODES)}")
        extra.setdefault(node_name, {})[param] = yaml_value(value)
    if a.inputs_from is not None:
        from bags.common import BagError  # noqa: PLC0415
        from bags.traces import recorded_inputs  # noqa: PLC0415

        try:
            for node_name, vals in recorded_inputs(a.inputs_from).items():
                extra.setdefault(node_name, {}).update(vals)
        except (BagError, OSError, ValueError) as exc:
            print(f"run: --inputs-from {a.inputs_from}: {exc}", file=sys.stderr)
            return 2
    kills = []
    for item in a.kill:
        name, _, when = item.partition("@")
        try:
            kills.append((name, float(when)))
        except ValueError:
            ap.error(f"--kill {item!r}: expected NODE@SECONDS, e.g. eha_plant@2.5")
    cfg = RunConfig(scenario=a.scenario, controller=a.controller, duration=a.duration, control_rate=a.control_rate,
                    nodes=a.nodes, pacing=a.pacing, speed=a.speed, params_file=a.params, record=a.record,
                    out_dir=a.out_dir, domain_id=a.domain_id, start_timeout=a.start_timeout, kill=kills,
                    fcc_profile=a.fcc_profile, extra=extra)
    try:
        res = run_scenario(cfg)
    except RunError as exc:
        print(f"run: {exc}", file=sys.stderr)
        return 2
    if not res.ok:
        print(f"run: FAILED: {res.message}", file=sys.stderr)
        return 1
    if res.bag:
        print(f"run: bag written to {res.bag}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
