"""``run``: start every node as its own OS process, run one scenario, stop them all, and judge the run.

Executables are resolved the way ``ros2 run`` resolves them (the ament index:
``<prefix>/lib/<package>/<executable>`` of the package's prefix on
``AMENT_PREFIX_PATH``). Every process gets the run's own ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so nothing leaves this machine.
Without ``--domain-id`` the runner takes a domain nobody uses: no DDS participant
bound on this host, and none seen by DDS discovery before the run starts.

The runner waits until the simulation master reports every peer connected (and the
recorder has matched every publisher), starts the run through ``/sim/start``,
follows ``/sim/status`` (progress every 2 s), collects every ``/faults`` event, and
stops the nodes with SIGINT, then SIGTERM, then SIGKILL. SIGINT, SIGTERM or SIGHUP
of the runner stop every process it started; if the runner itself is killed, its
children get SIGTERM from the kernel (``PR_SET_PDEATHSIG``) and the recorder still
finalises its bag.

The run ends with a verdict (:mod:`actuation_core.verdict`): ``nominal`` (exit 0),
``degraded`` (3), ``invalid`` (4) or ``failed`` (1), printed with every reason and
published on ``/run/verdict`` (recorded in the bag). Bad options exit with 2.
"""
from __future__ import annotations

import argparse
import ctypes
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from actuation_core.dds import ADDRESS_VAR, DDSConfigError, check_local, network_mode
from actuation_core.integrity import MASTER_SPEC, new_master_id
from actuation_core.params import (ParameterError, check_sections, default_params_file, flatten, load_section,
                                   read_parameter_file, yaml_value)
from actuation_core.ros import EXIT_HUNG, TEARDOWN_SIGNAL, loopback_env
from actuation_core.topics import NODES, RECORDED, TOPICS, by_name
from actuation_bringup.options import control_rate_problem, option_problem
from surface_plant.sim import run_steps
from actuation_core.verdict import (DEGRADED, EXIT_CODES, EXIT_USAGE, FAILED, INFO, INVALID, LEVELS, NOMINAL, Reason,
                                    Verdict, fault_reasons)
from sync_controller.controllers import CONTROLLERS
from actuation_bringup.scenarios import SCENARIOS, scenario_overrides

__all__ = ["RunConfig", "RunResult", "RunError", "run_scenario", "resolve_executable", "loopback_env",
           "free_domain_id", "claim_domain", "domain_participants", "check_config", "control_rate_problem", "main"]

PLANT_NODES = tuple((n, n) for n in NODES)  # (package, executable)
NODE_NAMES = NODES

#: processes that may end by themselves before the run does
MAY_FINISH = ("fcc_emulator",)
#: nodes the simulation survives: surface_plant stands in for a lost actuator with its damping model
SURVIVABLE = ("ha_plant", "eha_plant")
#: the run's verdict topic (interfaces/msg/RunVerdict), published by the runner
VERDICT_TOPIC = "/run/verdict"

#: domains the runner picks from (Fast DDS ports 7400 + 250 d stay below the ephemeral range)
DOMAIN_RANGE = (1, 101)
#: Fast DDS port layout (RTPS defaults): a participant of domain d binds UDP ports in [base, base + 250)
_PORT_BASE, _DOMAIN_GAIN, _UNICAST_OFFSET, _PARTICIPANT_GAIN = 7400, 250, 10, 2

#: seconds the recorder gets, after the run ended, to confirm it holds the run's last samples
RECORD_TIMEOUT = 30.0

_PR_SET_PDEATHSIG = 1


class RunError(RuntimeError):
    """Bad input or set-up: nothing ran (exit code 2)."""


class _DomainBusy(Exception):
    """Nodes of another run or tool showed up on the domain before the run started."""


#: the longest wall-clock time without a /sim/status of the run before the runner gives it up [s]
#: (surface_plant publishes one every second while it runs, and fails a run that makes no progress itself)
STATUS_TIMEOUT = 30.0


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


# ----------------------------------------------------------------------------------------- domains
def domain_participants(domain: int) -> int:
    """DDS participants of ``domain`` on this host (this network namespace), from the UDP ports bound.

    A Fast DDS participant of domain d binds the unicast ports ``7400 + 250 d + 10 + 2 i`` (and
    ``+ 1``), i = its participant index; with discovery limited to LOCALHOST these are exactly the
    participants a run on d would talk to. Instant, and it sees non-ROS participants too.
    """
    base = _PORT_BASE + _DOMAIN_GAIN * domain
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            try:
                ports.add(int(line.split()[1].rsplit(":", 1)[1], 16))
            except (IndexError, ValueError):
                continue
    first = base + _UNICAST_OFFSET
    return sum(1 for p in ports if first <= p < base + _DOMAIN_GAIN and (p - first) % _PARTICIPANT_GAIN == 0)


def _candidates(rng: random.Random) -> list[int]:
    ids = list(range(DOMAIN_RANGE[0], DOMAIN_RANGE[1] + 1))
    rng.shuffle(ids)
    return ids


def claim_domain(candidates: Iterable[int] | None = None, *, node_name: str = "runner", settle: float = 0.3,
                 say: Callable[[str], None] = lambda _m: None):
    """Take a domain nobody uses: returns ``(domain, context, node, notes)`` with ``node`` on it.

    A domain is busy when a DDS participant of it is bound on this host. Once the runner's own
    participant exists (which claims the domain against any later runner), the count is taken again
    after ``settle`` seconds: a second participant means another runner chose the same domain at the
    same moment, and this one moves on. ``notes`` says which domains were skipped and why.
    """
    import rclpy  # noqa: PLC0415

    _loopback_here()
    notes: list[str] = []
    for domain in (candidates if candidates is not None else _candidates(random.SystemRandom())):
        n = domain_participants(domain)
        if n:
            notes.append(f"domain {domain} busy ({n} DDS participant(s) on this host)")
            continue
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain, args=[])
        node = rclpy.create_node(node_name, context=context)
        time.sleep(settle)
        n = domain_participants(domain)
        others = [name for name, _ in node.get_node_names_and_namespaces() if name != node_name]
        if n <= 1 and not others:
            if notes:
                say("; ".join(notes) + f": took {domain}")
            return domain, context, node, notes
        notes.append(f"domain {domain} taken at the same moment ({n} participants"
                     f"{', nodes ' + ', '.join(others) if others else ''})")
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    raise RunError("no free ROS domain: " + "; ".join(notes[-5:]))


def free_domain_id() -> int:
    """A ROS domain id with no DDS participant on this host now (for tools and tests that start their own
    processes; ``run`` itself keeps its claim with :func:`claim_domain`)."""
    for domain in _candidates(random.SystemRandom()):
        if domain_participants(domain) == 0:
            return domain
    raise RunError("no free ROS domain in 1..101")


def _loopback_here() -> None:
    """The runner's own participant talks as its children do: on loopback, or in the network mode of
    :mod:`actuation_core.dds` (``ACTUATION_DDS_ADDRESS``: then its nodes are on that address only)."""
    env = loopback_env(0)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE")})
    os.environ.pop("ROS_STATIC_PEERS", None)


# ---------------------------------------------------------------------------------------- options
def check_config(cfg: "RunConfig") -> None:
    """Refuse, with one line naming the limit, what the nodes would refuse later or never act on."""
    if cfg.scenario not in SCENARIOS:
        raise RunError(f"unknown scenario '{cfg.scenario}'; choose one of: {', '.join(SCENARIOS)}")
    why = option_problem(cfg.duration, cfg.control_rate, cfg.nodes, cfg.speed)
    if why:
        raise RunError(why)
    if cfg.pacing != "realtime" and cfg.speed != 1.0:
        raise RunError(f"--speed {cfg.speed:g}: the speed paces a realtime run only (--pacing realtime); this run is "
                       f"paced {cfg.pacing}, as fast as the exchange goes (a speed for a later live switch of "
                       f"sim.pacing: --set surface_plant.sim.speed={cfg.speed:g})")
    if not (math.isfinite(cfg.record_timeout) and 0 < cfg.record_timeout <= 3600):
        raise RunError(f"--record-timeout {cfg.record_timeout:g}: expected (0, 3600] s")
    if cfg.record is None and not cfg.record_external and cfg.record_timeout != RECORD_TIMEOUT:
        raise RunError(f"--record-timeout {cfg.record_timeout:g}: this run has no recorder to wait for (give --record "
                       f"DIR or --record-external)")
    if cfg.record_external and cfg.record is not None:
        raise RunError("--record-external and --record: the run has one recorder, yours or the runner's; give one")
    if cfg.record_external and cfg.domain_id is None:
        raise RunError("--record-external needs --domain-id: the recorder you started (on this or another host) "
                       "must be on the run's ROS_DOMAIN_ID")
    known = set(NODE_NAMES) | {"recorder"}
    procs = [n for n in (*NODE_NAMES, *(["recorder"] if cfg.record is not None else []),
                         *(["fcc_emulator"] if cfg.fcc_profile is not None else [])) if n not in cfg.omit]
    for name, when in cfg.kill:
        if name not in procs:
            raise RunError(f"--kill {name}@{when:g}: cannot kill '{name}': not a process of this run; expected "
                           f"one of {', '.join(procs)}")
        if not (math.isfinite(when) and 0.0 <= when < cfg.duration):
            raise RunError(f"--kill {name}@{when:g}: the time must lie inside the run, [0, {cfg.duration:g}) s "
                           f"of simulated time (--duration {cfg.duration:g})")
    for name in cfg.extra:
        if name not in known:
            raise RunError(f"--set {name}.*: unknown node '{name}'; expected one of {', '.join(sorted(known))}")
        if name == "recorder" and cfg.record is None and cfg.extra[name]:
            where = "; an external recorder takes its parameters where you start it" if cfg.record_external else ""
            raise RunError(f"--set recorder.{next(iter(cfg.extra[name]))}: this run starts no recorder (give --record "
                           f"DIR{where})")
    if cfg.params_file is not None:
        try:
            doc = read_parameter_file(cfg.params_file)
        except ParameterError:
            doc = {}  # the nodes refuse it, with rcl's reason
        try:
            check_sections(doc, NODE_NAMES, cfg.params_file)
        except ParameterError as exc:
            raise RunError(str(exc)) from None
    why = _fault_after_the_end(cfg)
    if why:
        raise RunError(why)
    if cfg.record is not None and Path(cfg.record).exists():
        raise RunError(f"bag directory {cfg.record} already exists; choose a new one")
    if cfg.domain_id is not None and not 0 <= cfg.domain_id <= 232:
        raise RunError(f"--domain-id {cfg.domain_id}: expected 0 .. 232 (DDS domain ids)")
    if not (cfg.start_timeout > 0 and math.isfinite(cfg.start_timeout)):
        raise RunError(f"--start-timeout {cfg.start_timeout!r}: expected a positive finite number of seconds")


def _fault_after_the_end(cfg: "RunConfig") -> str | None:
    """Why a fault asked for (parameter file or ``--set``) would never act: it starts after the run's last step
    (a plant fault acts from the first step that begins at or after ``fault.time``; an input fault on the samples
    from ``fault.input.start``). A run without it would end nominal, as if the fault had been survived."""
    try:
        over = _overrides(cfg)
        values = {n: {**load_section(cfg.params_file or default_params_file(), n), **over.get(n, {})}
                  for n in ("ha_plant", "eha_plant", "sync_controller")}
    except ParameterError:
        return None  # the nodes refuse the file, with rcl's reason
    h_ns = round(1e9 / cfg.control_rate)
    last = (run_steps(cfg.duration, h_ns * 1e-9) - 1) * h_ns  # the last step's start [ns], as the master counts
    asked = [(n, "fault.time", "fault.kind") for n in ("ha_plant", "eha_plant")
             if values[n].get("fault.kind", "none") != "none"]
    if values["sync_controller"].get("fault.input.topic", "none") != "none":
        asked.append(("sync_controller", "fault.input.start", "fault.input.kind"))
    for node, name, kind in asked:
        try:
            t = float(values[node][name])
        except (KeyError, TypeError, ValueError):
            continue  # the node refuses a missing or wrong value itself
        if math.isfinite(t) and round(t * 1e9) > last:
            return (f"{node}.{name} = {t:g} s ({kind} {values[node].get(kind)}) is after the run's last step, which "
                    f"starts at {last * 1e-9:g} s (--duration {cfg.duration:g}): the fault would never act; give a time "
                    f"inside the run")
    return None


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
    record_external: bool = False         # a recorder started by the user (any host of the domain) records the run
    out_dir: Path = Path("runs")
    domain_id: int | None = None          # None: a domain nobody uses (checked)
    start_timeout: float = 60.0
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)  # more overrides per node
    kill: list[tuple[str, float]] = field(default_factory=list)     # fault injection: (node, sim time [s])
    stagger: float = 0.0                  # seconds between process starts (start-order tests)
    reverse: bool = False                 # start the processes in reverse order
    omit: tuple[str, ...] = ()            # do not start these nodes (tests of the start-up timeout)
    fcc_profile: Path | None = None       # start the example FCC emulator with this demand profile (demand from topic)
    fcc_summary: Path | None = None       # where the FCC emulator writes its JSON summary
    record_timeout: float = RECORD_TIMEOUT
    quiet: bool = False


@dataclass
class RunResult:
    """What a run gave: its verdict with every reason, and where its bag and logs are.

    ``ok`` is True only for a ``nominal`` run; ``completed`` for any verdict but ``failed``.
    """

    verdict: str
    reasons: list[Reason] = field(default_factory=list)
    message: str = ""
    wall_time: float = 0.0
    real_time_factor: float = 0.0
    bag: Path | None = None
    logs: Path | None = None
    exit_codes: dict[str, int] = field(default_factory=dict)
    domain: int | None = None
    run_id: int = 0
    duration: float = 0.0                 # simulated time asked for [s]
    reached: float = 0.0                  # simulated time reached [s]
    steps: int = 0                        # exchange steps done (surface_plant's last /sim/status)
    step_time_median: float = 0.0         # wall-clock time of one exchange step [s] (SimStatus.step_time_*)
    step_time_p99: float = 0.0
    step_time_max: float = 0.0
    lag_max: float = 0.0                  # realtime pacing: the run's largest lag [s] (SimStatus.lag_max)
    lag_median: float = 0.0               # realtime pacing: median and p99 of the lag over the steps [s]
    lag_p99: float = 0.0

    @property
    def ok(self) -> bool:
        return self.verdict == NOMINAL

    @property
    def completed(self) -> bool:
        return self.verdict != FAILED

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.verdict]

    def unexpected(self, verdict: str, allow: Iterable[str] = ()) -> list[Reason]:
        """Reasons that make the run worse than ``verdict``, but for those of the kinds in ``allow``; a test
        that expects ``verdict`` asserts this is empty (e.g. ``allow=("realtime_lag",)`` for a realtime run on
        a loaded machine, where the lag past ``sim.max_lag`` makes it degraded as a real-time run). A kind in
        ``allow`` matches a reason of that kind or a ``/faults`` event of that kind (reason kind ``fault``)."""
        rank = LEVELS.index(INFO if verdict == NOMINAL else verdict)
        allow = set(allow)
        return [r for r in self.reasons if LEVELS.index(r.level) > rank and r.kind not in allow
                and not (r.kind == "fault" and r.detail.split(" ", 1)[0] in allow)]

    def kinds(self, level: str | None = None) -> list[str]:
        """Kinds of the reasons (of one level)."""
        return [r.kind for r in self.reasons if level is None or r.level == level]

    def text(self) -> str:
        return Verdict(list(self.reasons)).text("run: ")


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


def _die_with_parent(parent: int) -> Callable[[], None]:
    """preexec_fn of every child: SIGTERM from the kernel when the runner dies, even by SIGKILL."""
    libc = ctypes.CDLL(None, use_errno=True)

    def setup() -> None:
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the runner died before prctl took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return setup


class _Proc:
    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path):
        self.name = name
        self.log = log
        self._fh = open(log, "wb")
        # own process group (a terminal's Ctrl-C goes to the runner, which stops the run in order),
        # and the parent-death signal so that no child outlives a killed runner
        self.p = subprocess.Popen(argv, env=env, stdout=self._fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                  start_new_session=True, preexec_fn=_die_with_parent(os.getpid()))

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


def _stop(procs: list[_Proc], grace: float = 5.0) -> list[str]:
    """SIGINT, then SIGTERM, then SIGKILL, each after a grace period; reap everything.

    A process still there after SIGINT's grace first gets ``STACKS_SIGNAL`` (it prints the stacks of its
    threads into its log, even when its Python threads cannot run), then SIGTERM.
    Returns, per process that needed more than SIGINT, what it took."""
    from actuation_core.ros import STACKS_SIGNAL  # noqa: PLC0415

    escalated: dict[str, str] = {}
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 3.0), (signal.SIGKILL, 2.0)):
        alive = [p for p in procs if p.alive()]
        if not alive:
            break
        for p in alive:
            if sig != signal.SIGINT:
                escalated[p.name] = signal.Signals(sig).name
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
    return [f"{n} needed {s}" for n, s in escalated.items()]


class _Signals:
    """SIGINT, SIGTERM and SIGHUP of the runner set a flag (main thread only); restored afterwards."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.got: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "_Signals":
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._on)
        return self

    def _on(self, signum: int, frame: Any) -> None:  # noqa: ARG002
        self.got = self.got or signal.Signals(signum).name

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


# -------------------------------------------------------------------------------------------- run
def run_scenario(cfg: RunConfig) -> RunResult:
    """Run ``cfg`` with every node in its own process; judge it; never leaves a process behind.

    Raises :class:`RunError` (before anything is started) for bad input.
    """
    check_config(cfg)
    params = Path(cfg.params_file) if cfg.params_file else default_params_file()
    if not params.is_file():
        raise RunError(f"parameter file {params} does not exist")
    try:  # the network mode (actuation_core.dds): valid variables and an address of this host
        mode = network_mode(os.environ)
        if mode is not None:
            check_local(mode[0])
    except DDSConfigError as exc:
        raise RunError(str(exc)) from None
    say = (lambda *_: None) if cfg.quiet else (lambda msg: print(f"run: {msg}", file=sys.stderr, flush=True))
    t_wall0 = time.monotonic()
    with _Signals() as sigs:
        tried: list[int] = []
        while True:
            run = _Run(cfg, params, say, sigs)
            try:
                result = run.execute(tried)
                break
            except _DomainBusy as busy:
                tried.append(run.domain)
                say(f"ROS_DOMAIN_ID={run.domain} is in use ({busy}); starting again on another domain")
                if len(tried) >= 3:
                    raise RunError(f"three domains in a row were taken by others while this run started: "
                                   f"{', '.join(map(str, tried))}") from None
    result.wall_time = time.monotonic() - t_wall0
    say(f"finished in {result.wall_time:.1f} s wall on ROS_DOMAIN_ID={result.domain}")
    for line in result.text().splitlines():
        say(line[len("run: "):])
    return result


class _Run:
    """One attempt of a run on one domain: processes, supervision, verdict."""

    def __init__(self, cfg: RunConfig, params: Path, say: Callable[[str], None], sigs: _Signals) -> None:
        self.cfg, self.params, self.say, self.sigs = cfg, params, say, sigs
        self.domain: int | None = None
        self.procs: list[_Proc] = []
        self.verdict = Verdict()
        self.status: Any = None           # last /sim/status
        self.status_wall = 0.0            # time.monotonic() it came
        self.run_id = 0
        self.started = False
        self.finished: Any = None         # /sim/status that ended the run (FINISHED)
        self.faults: list[Any] = []
        self.other_runs: dict[int, float] = {}  # run id of another master's /sim/status -> sim time first seen
        self.lost: list[str] = []         # survivable nodes that exited during the run
        self.kills = sorted(cfg.kill, key=lambda k: k[1])
        self.killed: dict[str, float] = {}     # name -> the time --kill asked for [s]
        self.killed_at: dict[str, float] = {}  # name -> simulated time of the SIGKILL [s]
        self.silent: dict[str, float] = {}  # actuator -> sim time the controller reported it silent (DDS deadline)
        self.h_ns = round(1e9 / cfg.control_rate)
        # the master of this run (run.master_id of every node): its nodes take runs of this master only, and
        # its surface_plant answers only this run's /sim/start, though another run may share the domain
        self.master_id = new_master_id()
        # the names of the parameter file's sections for several nodes (/**, patterns): name -> section
        try:
            doc = read_parameter_file(params)
        except ParameterError:
            doc = {}  # the nodes refuse it, with rcl's reason
        self.shared_names = {name: str(key) for key, section in doc.items()
                             if "*" in str(key) and isinstance(section, Mapping)
                             and isinstance(section.get("ros__parameters"), Mapping)
                             for name in flatten(section["ros__parameters"])}

    # -- set-up ---------------------------------------------------------------------------------
    def _plan(self) -> list[tuple[str, list[str]]]:
        cfg = self.cfg
        over = _overrides(cfg)
        plan = []
        for node, (pkg, exe) in zip(NODE_NAMES, PLANT_NODES):
            # no use_sim_time: the nodes take every step's time from its messages' stamps and never read the ROS
            # clock, and each /clock subscription costs every step (README, "Nodes, topics, time base")
            argv = [str(resolve_executable(pkg, exe)), "--ros-args", "--params-file", str(self.params)]
            for key, value in over.get(node, {}).items():
                argv += ["-p", f"{key}:={_ros_value(value)}"]
            argv += ["-p", f"{MASTER_SPEC.name}:={self.master_id}"]
            plan.append((node, argv))
        if cfg.record is not None:
            argv = [str(resolve_executable("bags", "recorder")), "--ros-args", "-p", f"output:={cfg.record}"]
            for key, value in over.get("recorder", {}).items():
                argv += ["-p", f"{key}:={_ros_value(value)}"]
            plan.insert(0, ("recorder", argv))
        if cfg.fcc_profile is not None:
            argv = [str(resolve_executable("actuation_bringup", "fcc_emulator")), "--ros-args", "-p",
                    "use_sim_time:=true", "-p", f"profile:={Path(cfg.fcc_profile).resolve()}"]
            if cfg.fcc_summary is not None:
                argv += ["-p", f"summary:={Path(cfg.fcc_summary).resolve()}"]
            if over["sync_controller"].get("demand.lockstep") is True:  # the controller waits for each step's demand
                argv += ["-p", "lockstep:=true"]
            plan.append(("fcc_emulator", argv))
        plan = [step for step in plan if step[0] not in cfg.omit]
        if cfg.reverse:
            plan.reverse()
        return plan

    def _logs(self) -> Path:
        """A log folder of its own, also for runs started in the same second (mkdir is the claim)."""
        cfg = self.cfg
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        root = Path(cfg.out_dir) / "logs"
        root.mkdir(parents=True, exist_ok=True)
        for i in range(1, 1000):
            logs = root / (f"{cfg.scenario}-{cfg.controller}-{stamp}-d{self.domain}" + ("" if i == 1 else f"-{i}"))
            try:
                logs.mkdir()
                return logs
            except FileExistsError:
                continue
        raise RunError(f"cannot create a log folder in {root}")

    def execute(self, tried: list[int]) -> RunResult:
        import rclpy  # noqa: PLC0415

        cfg = self.cfg
        plan = self._plan()
        if cfg.domain_id is not None:
            _loopback_here()
            self.domain = cfg.domain_id
            context = rclpy.Context()
            rclpy.init(context=context, domain_id=self.domain, args=[])
            node = rclpy.create_node("runner", context=context)
            n = domain_participants(self.domain) - 1
            if n > 0:
                self.say(f"warning: ROS_DOMAIN_ID={self.domain} (--domain-id) already has {n} other DDS "
                         f"participant(s) on this host")
        else:
            pool = [d for d in _candidates(random.SystemRandom()) if d not in tried]
            self.domain, context, node, _notes = claim_domain(pool, say=self.say)
        bag_created = False
        busy: _DomainBusy | None = None
        try:
            self.logs = self._logs()
            env = loopback_env(self.domain)
            where = f"network mode, {env[ADDRESS_VAR]} only" if ADDRESS_VAR in env else "loopback only"
            self.say(f"{cfg.scenario} / {cfg.controller}: {len(plan)} processes on ROS_DOMAIN_ID={self.domain} "
                     f"({where}), logs in {self.logs}")
            for name, argv in plan:
                if self.sigs.got:
                    break
                self.procs.append(_Proc(name, argv, env, self.logs / f"{name}.log"))
                bag_created = bag_created or name == "recorder"
                if cfg.stagger > 0:
                    time.sleep(cfg.stagger)
            try:
                self._supervise(node, context)
            except (_DomainBusy, RunError) as exc:
                busy = exc
        finally:
            self._shutdown(node, context, busy is None)
        if busy is not None:
            if bag_created and cfg.record is not None and Path(cfg.record).exists():
                shutil.rmtree(cfg.record, ignore_errors=True)  # this attempt's bag: created by its recorder
            raise busy
        return self._result()

    # -- supervision ----------------------------------------------------------------------------
    def _supervise(self, node, context) -> None:
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415

        from actuation_core.ros import qos  # noqa: PLC0415
        from interfaces.msg import ControllerStatus, FaultEvent, RunVerdict, SimStatus  # noqa: PLC0415
        from interfaces.srv import Start  # noqa: PLC0415

        cfg = self.cfg
        ex = SingleThreadedExecutor(context=context)
        ex.add_node(node)
        self.ex, self.node = ex, node
        node.create_subscription(SimStatus, "/sim/status", self._on_status, qos("/sim/status"))
        node.create_subscription(FaultEvent, "/faults", self._on_fault, qos("/faults"))
        node.create_subscription(ControllerStatus, "/controller/status", self._on_controller_status,
                                 qos("/controller/status"))
        self.pub_verdict = node.create_publisher(RunVerdict, VERDICT_TOPIC, qos(VERDICT_TOPIC))
        client = node.create_client(Start, "/sim/start")
        self.watcher = None
        if cfg.record is not None or cfg.record_external:
            from bags.readiness import RecorderWatcher  # noqa: PLC0415

            self.watcher = RecorderWatcher(node)
        if self.kills:
            from rosgraph_msgs.msg import Clock  # noqa: PLC0415

            node.create_subscription(Clock, "/clock", self._on_clock, qos("/clock"))

        # 1. wait for every peer, then start
        deadline = time.monotonic() + cfg.start_timeout
        last_reason = "surface_plant's /sim/start service is not available"
        expected = {p.name for p in self.procs} | {"runner"}
        checked = not self.shared_names
        while not self.started:
            if self._interrupted() or self._dead_node():
                return
            if cfg.domain_id is None:
                self._check_foreign(node, expected)
            if time.monotonic() > deadline:
                from actuation_core.ros import missing_lockstep_peers  # noqa: PLC0415

                missing = missing_lockstep_peers(node)
                if missing and "waiting for:" not in last_reason:  # surface_plant's answer already names them
                    last_reason += "; not seen in the ROS graph: " + ", ".join(missing)
                self.verdict.add(FAILED, "not_started", f"not ready after {cfg.start_timeout:g} s: {last_reason}")
                return
            if cfg.record is not None or cfg.record_external:
                ready, why = _recorder_ready(node, self.watcher)
                if ready and cfg.record_external:
                    _check_fresh_recorder(self.watcher)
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
            if not checked:
                self._check_shared_parameters(node, ex, deadline)
                checked = True
            future = client.call_async(Start.Request(duration=float(cfg.duration), master_id=self.master_id))
            ex.spin_until_future_complete(future, timeout_sec=5.0)
            if future.done() and future.result().success and future.result().run_id >> 32 != self.master_id:
                # cannot be: a master answers success only for its own id; never follow another master's run
                last_reason = f"/sim/start answered by another master (run {future.result().run_id:#x})"
                time.sleep(0.2)
            elif future.done() and future.result().success:
                self.started = True
                # the run's id (every /sim/status, lock-step message and /faults event of the run carries it):
                # only this run's status is followed (another master on the domain answers with its own)
                self.run_id = int(getattr(future.result(), "run_id", 0) or 0)
                if self.status is not None and self.run_id and getattr(self.status, "run_id", 0) != self.run_id:
                    self.status = None
            else:
                last_reason = future.result().message if future.done() else "/sim/start did not answer"
                time.sleep(0.2)
        self.say(f"started: {cfg.duration:g} s of simulated time, pacing {cfg.pacing}")
        if self.watcher is not None:  # publishers the recorder loses from here to the finish: record_unmatched
            self.watcher.watching = lambda: _sim_s(self.status)
        # 2. follow the run
        t_start = time.monotonic()
        last_print = t_start
        S = SimStatus
        while True:
            ex.spin_once(timeout_sec=0.1)
            msg = self.status
            if msg is not None and msg.state == S.STATE_FAILED:
                self.verdict.add(FAILED, "sim_failed", f"surface_plant reports failure: {msg.message}",
                                 "surface_plant")
                self.say(_timing_text(msg))  # the steps it held, as for a finished run
                # the /faults event that made it fail (e.g. realtime_lag with sim.on_lag = fail) is published just
                # before this status: without a wait the verdict missed it (once in a fresh-clone suite)
                _drain(ex, 0.3)
                return
            if msg is not None and msg.state == S.STATE_FINISHED:
                self.finished = msg
                if self.watcher is not None:  # the nodes leaving after the finish are no loss
                    self.watcher.watching = None
                self.say(f"finished: {msg.message}, real-time factor {msg.real_time_factor:.2f} "
                         f"({time.monotonic() - t_start:.1f} s wall)")
                self.say(_timing_text(msg))
                break
            if self._interrupted() or self._dead_node():
                return
            now = time.monotonic()
            if now - max(self.status_wall, t_start) > STATUS_TIMEOUT:
                t = f"t = {_sim_s(msg):.3f} s" if msg is not None else "its start"
                self.verdict.add(FAILED, "status_lost", f"no /sim/status of run {self.run_id:#x} for "
                                 f"{STATUS_TIMEOUT:g} s (wall; surface_plant publishes it every second), last at {t}: "
                                 f"its master is gone or cut off", "runner")
                return
            if now - last_print >= 2.0 and msg is not None:
                last_print = now
                lag = (f", lag {msg.lag * 1e3:.0f} ms (max {msg.lag_max * 1e3:.0f} ms, sim.max_lag "
                       f"{msg.max_lag * 1e3:g} ms)" if msg.pacing == "realtime" else "")
                self.say(f"t = {_sim_s(msg):6.2f} / {cfg.duration:g} s, real-time factor "
                         f"{msg.real_time_factor:.2f}{lag}")
        # 3. the record: wait until the recorder holds the run's last samples
        if self.watcher is not None:
            self._confirm_record()
        else:  # let the last events reach us
            _drain(ex, 0.3)

    def _check_shared_parameters(self, node, ex, deadline: float) -> None:
        """Every parameter in a section of the parameter file for several nodes (``/**``, patterns) is declared
        by at least one node of the run: a node ignores a shared name it does not declare (it may be
        another's), so a misspelt one would run with the default. The nodes refuse names given to them by
        name (their own section, ``-p``, ``--set``) themselves. Asked through each node's ``list_parameters``
        service; raises RunError (exit 2) naming the parameter and the closest declared one."""
        from rcl_interfaces.srv import ListParameters  # noqa: PLC0415

        from actuation_core.ros import unknown_parameter  # noqa: PLC0415

        declared: set[str] = set()
        for name in (n for n in NODE_NAMES if n in {p.name for p in self.procs}):
            client = node.create_client(ListParameters, f"/{name}/list_parameters")
            try:
                while not client.service_is_ready():
                    if time.monotonic() > deadline or self.sigs.got:
                        return  # the start timeout or the signal is reported by the caller
                    ex.spin_once(timeout_sec=0.1)
                future = client.call_async(ListParameters.Request())
                ex.spin_until_future_complete(future, timeout_sec=10.0)
                if not future.done() or future.result() is None:
                    self.say(f"{name} did not list its parameters: the shared sections of {self.params} are not "
                             f"checked for unknown names")
                    return
                declared |= set(future.result().result.names)
            finally:
                node.destroy_client(client)
        for key, where in self.shared_names.items():
            close = unknown_parameter(key, declared)
            if close is None:
                continue
            raise RunError(f"parameter file {self.params}: '{key}' (section '{where}') is declared by no node of "
                           f"the run (a node ignores a shared parameter it does not declare): "
                           + (f"did you mean '{close}'?" if close else "see docs/interface.md"))

    def _interrupted(self) -> bool:
        if self.sigs.got:
            t = f" at t = {_sim_s(self.status):.3f} s" if self.status is not None and self.started else ""
            self.verdict.add(FAILED, "interrupted", f"the runner got {self.sigs.got}{t}: every process was stopped")
            return True
        return False

    def _dead_node(self) -> bool:
        """Record nodes that exited; True when the run cannot go on."""
        for p in self.procs:
            if p.alive() or (p.name in MAY_FINISH and p.p.returncode == 0) or p.name in self.lost:
                continue  # an external client such as the FCC emulator may finish on its own
            asked = p.name in self.killed
            now = f"t = {_sim_s(self.status):.3f} s" if self.status is not None else "the start"
            how = (f"killed by --kill {p.name}@{self.killed[p.name]:g} as asked (SIGKILL at t = "
                   f"{self.killed_at[p.name]:.3f} s)" if asked
                   else f"exited with code {p.p.returncode}, not asked for (noticed by {now})")
            if p.name in SURVIVABLE and self.started:
                self.lost.append(p.name)
                # what follows is surface_plant's to say (actuator_lost on /faults): it stands in once the node's map
                # is sim.peer_timeout late, and only for a node that has taken part in a step (killed at t = 0 the
                # run stalls and fails instead)
                self.say(f"{p.name} {how} during the run; surface_plant stands in for it with its damping model "
                         f"once its map is late (sim.peer_timeout)")
                self.verdict.add(DEGRADED, "node_lost",
                                 f"{p.name} {how}: surface_plant stands in for it with its damping model once its "
                                 f"map is late (exit code {p.p.returncode})")
                continue
            if not self.started and p.p.returncode == EXIT_USAGE:
                # the node refused its parameters (a value outside its range: e.g. --set of 1e300): bad input,
                # refused before anything ran, like the runner's own checks
                # the nodes log it as [FATAL]; the bag commands print "PROG: error: ..." (bags.common.cli)
                why = next((ln.split("[FATAL]", 1)[1].strip() if "[FATAL]" in ln else ln.split(": error: ", 1)[1]
                            for ln in reversed(p.tail(40).splitlines())
                            if "[FATAL]" in ln or ln.strip().startswith(f"{p.name}: error: ")),
                           f"exit code {EXIT_USAGE}; see {p.log}")
                raise RunError(f"{p.name} refused its parameters: {why}")
            self.verdict.add(FAILED, "node_failed",
                             f"node '{p.name}' {how} before the run finished (exit code {p.p.returncode}); last lines "
                             f"of {p.log}:\n{p.tail()}", p.name)
            return True
        return False

    def _check_foreign(self, node, expected: set[str]) -> None:
        """Before the start: nodes that are not this run's (or a second node of one name) mean the domain
        is shared after all (DDS discovery sees what the port check could not, e.g. another host)."""
        names = [n for n, _ in node.get_node_names_and_namespaces()]
        foreign = sorted({n for n in names if n not in expected} | {n for n in names if names.count(n) > 1})
        if foreign:
            raise _DomainBusy("nodes not of this run: " + ", ".join(foreign))

    def _on_status(self, msg) -> None:
        rid = int(getattr(msg, "run_id", 0) or 0)
        if self.started and self.run_id and rid != self.run_id:
            if rid and msg.state == msg.STATE_RUNNING and rid >> 32 != self.master_id and rid not in self.other_runs:
                self.other_runs[rid] = _sim_s(msg)
            return  # another master's status (or this master's before the run): not this run's
        self.status, self.status_wall = msg, time.monotonic()
        if self.started and not self.run_id:
            self.run_id = rid

    def _on_fault(self, msg) -> None:
        self.faults.append(msg)

    def _on_controller_status(self, msg) -> None:
        if not self.started or self.finished is not None:
            return
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        # the DDS deadline misses it counts (wall clock), not its alive flags (sim-time watchdog: a lost actuator)
        for key, misses in (("ha", msg.ha_deadline_misses), ("eha", msg.eha_deadline_misses)):
            if misses and key not in self.silent:
                self.silent[key] = t

    def _on_clock(self, msg) -> None:
        t = msg.clock.sec + msg.clock.nanosec * 1e-9
        while self.kills and t >= self.kills[0][1]:
            name, when = self.kills.pop(0)
            victim = next((p for p in self.procs if p.name == name), None)
            if victim is None:
                continue
            self.say(f"fault injection: SIGKILL {name} at t = {t:.3f} s (asked for {when:g} s)")
            self.killed[name] = when
            self.killed_at[name] = t
            victim.signal(signal.SIGKILL)

    def _tails(self) -> dict[str, int]:
        """The last seq each lock-step topic of the run's nodes must reach in the record: k - 1 for the run's
        last step k (states, commands and trajectory end at k, force maps and the load, which announce the
        coming step, at k - 1: one bound for all, as analyze uses); topics of a lost node end with it."""
        k = round(_sim_ns(self.finished) / self.h_ns)
        gone = set(self.lost) | set(self._stood_in())
        return {t.name: k - 1 for t in RECORDED if t.sequenced and t.publisher in NODE_NAMES and t.publisher not in gone}

    def _stood_in(self) -> dict[str, int]:
        """Actuators surface_plant stood in for (its actuator_lost events: killed, or stalled and told to stay
        silent) -> the step its stand-in took over."""
        out: dict[str, int] = {}
        for ev in self.faults:
            if ev.kind == "actuator_lost" and ev.source == "surface_plant" and ev.target in ("ha_plant", "eha_plant") \
                    and int(getattr(ev, "run_id", 0) or 0) in (0, self.run_id):
                out.setdefault(ev.target, round(_sim_ns(ev) / self.h_ns))
        return out

    def _short(self, topics: dict[str, Any]) -> dict[str, Any]:
        """Topics whose record has not reached its tail yet: {topic: last seq recorded}."""
        last = {n: (topics.get(n) or {}).get("last_seq") for n in self._tails()}
        return {n: last[n] for n, want in self._tails().items() if last[n] is None or last[n] < want}

    def _confirm_record(self) -> None:
        """Wait until the recorder reports every lock-step topic's last sample of the run and nothing more
        arrives (a reliable sample lost on loopback is repaired at the writer's next heartbeat, seconds later:
        the nodes stay up meanwhile)."""
        deadline = time.monotonic() + self.cfg.record_timeout
        seen, since = None, time.monotonic()
        warned = False
        while time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.05)
            st = self.watcher.status or {}
            if st is not seen:
                seen, since = st, time.monotonic()
            short = self._short(st.get("topics") or {})
            if not short and time.monotonic() - since >= 0.5:
                return
            if not self._recorder_alive() or self._interrupted():
                return
            if not warned and time.monotonic() - since > 3.0:
                warned = True
                self.say(f"waiting for the recorder to confirm the run's last samples (up to "
                         f"{self.cfg.record_timeout:g} s; still short: "
                         + ", ".join(f"{n} at seq {s_}" for n, s_ in short.items()) + ")")
        # what is still missing is judged in _judge_record (record_short)

    # -- the verdict ----------------------------------------------------------------------------
    def _judge_run(self) -> None:
        """Reasons from everything seen during the run (before the verdict is published)."""
        v = self.verdict
        v.extend(fault_reasons(({"source": ev.source, "kind": ev.kind, "target": ev.target, "detail": ev.detail,
                                 "t": ev.header.stamp.sec + ev.header.stamp.nanosec * 1e-9, "severity": ev.severity,
                                 "run_id": int(getattr(ev, "run_id", 0) or 0)} for ev in self.faults), self.run_id))
        for rid, t in self.other_runs.items():
            v.add(INVALID, "other_run", f"/sim/status of another run (run id {rid:#x}, this run {self.run_id:#x}) "
                  f"on ROS_DOMAIN_ID={self.domain}, running at t = {t:.3f} s: another simulation master shares the "
                  f"domain, its traffic reaches this run's nodes and record", "runner")
        realtime = self.cfg.pacing == "realtime"
        for key, t in self.silent.items():
            name = f"{key}_plant"
            if name in self.lost:
                continue  # the loss itself is the reason
            v.add(INFO, "deadline_missed",
                  f"sync_controller reported no /{key}/state sample within the DDS deadline "
                  f"({by_name(f'/{key}/state').deadline:g} s wall) around t = {t:.3f} s: the lock-step waited"
                  + ("; how far the run fell behind the wall clock is judged by sim.max_lag (realtime_lag)"
                     if realtime else " (fast pacing: simulated time is not affected)"), "sync_controller")
        for name, when in self.kills:
            v.add(INFO, "kill_not_done", f"--kill {name}@{when:g}: the run ended at t = "
                  f"{_sim_s(self.finished or self.status):.3f} s, before that time")
        if self.finished is not None:
            reached = _sim_s(self.finished)
            if _sim_ns(self.finished) + self.h_ns // 2 < round(self.cfg.duration * 1e9):
                v.add(DEGRADED, "stopped_early", f"the run ended at t = {reached:.3f} s of {self.cfg.duration:g} s "
                      f"asked for (surface_plant: {self.finished.message})", "surface_plant")
        if self.watcher is not None and self.started:
            self._judge_record()

    def _judge_record(self) -> None:
        """The record, from the recorder's own counts (over DDS: it need not share this host)."""
        v = self.verdict
        st = self.watcher.status or {}
        topics = st.get("topics")
        if topics is None:
            v.add(INVALID, "record_unconfirmed", "the recorder never reported what it recorded", "recorder")
            return
        for name, before, after, t_drop in self.watcher.drops:
            v.add(INFO, "record_unmatched", f"the recorder's match with {name}'s publishers fell from {before} to "
                  f"{after} around t = {t_drop:.3f} s, while the run went on (a node gone, or a match DDS dropped): "
                  f"its record of {name} ends there unless the match came back", "recorder")
        takeover = self._takeovers()
        for t in RECORDED:
            d = topics.get(t.name)
            if d is None or not t.sequenced:
                continue
            own = t.publisher in NODE_NAMES
            problems = []
            k_t = takeover.get(t.name)
            if k_t is not None:
                d = self._standin_record(t.name, d, k_t)
            if d.get("missing"):
                problems.append(("record_lost", f"{d['missing']} message(s) missing by seq gaps"))
            if d.get("first_seq"):
                problems.append(("record_lost", f"{d['first_seq']} message(s) missing at the start (first seq "
                                                f"{d['first_seq']})"))
            if d.get("out_of_order"):
                problems.append(("record_out_of_sequence",
                                 f"{d['out_of_order']} message(s) with a seq that went back or repeated (a second "
                                 f"publisher: another run on the domain, or a node that came back beside its "
                                 f"stand-in)"))
            if own and not d.get("count"):
                problems.append(("record_lost", "no message recorded"))
            for kind, what in problems:
                if own:
                    v.add(INVALID, kind, f"{t.name}: {what}; {d.get('count', 0)} recorded", "recorder")
                else:
                    v.add(INFO, "record_external", f"{t.name} (published outside the run): {what}", "recorder")
        if self.finished is not None:
            k_final = round(_sim_ns(self.finished) / self.h_ns)
            for name, last in self._short(topics).items():
                v.add(INVALID, "record_short", f"{name}: the record ends at seq {last}, the run's last is "
                      f"{self._tails()[name]} (step {k_final}, t = {_sim_s(self.finished):.3f} s)", "recorder")

    def _takeovers(self) -> dict[str, int]:
        """State topic of each actuator stood in for -> the step its stand-in took over: the stand-in's first
        state has that seq."""
        return {f"/{name.split('_')[0]}/state": k for name, k in self._stood_in().items()}

    def _standin_record(self, name: str, d: dict[str, Any], k_t: int) -> dict[str, Any]:
        """A lost actuator's state topic at the takeover: the actuator's last states that never reached the
        recorder (it died with them unsent) and the step both the actuator and its stand-in published (the
        actuator's just before it was lost, or when a stalled one resumed) are consequences of the loss,
        reported as such; anything else is judged as usual (a stalled actuator that published more beside its
        stand-in came back: out of sequence, invalid)."""
        d = dict(d)
        for a, b in d.get("gaps") or []:
            if b == k_t - 1:
                self.verdict.add(DEGRADED, "standin_gap", f"{name}: the lost actuator's last {b - a + 1} state(s) "
                                 f"(seq {a}..{b}) never reached the recorder; its stand-in continues from seq {k_t}",
                                 "recorder")
                d["missing"] = max(0, int(d.get("missing") or 0) - (b - a + 1))
        if d.get("out_of_order") == 1:
            self.verdict.add(INFO, "standin_overlap", f"{name}: one seq repeated, at the stand-in's takeover (seq "
                             f"{k_t}): the actuator's own state of that step and the stand-in's", "recorder")
            d["out_of_order"] = 0
        return d

    def _publish_verdict(self) -> None:
        from interfaces.msg import RunVerdict  # noqa: PLC0415

        v = self.verdict
        m = RunVerdict()
        src = self.finished or self.status
        t_ns = _sim_ns(src) if src is not None else 0
        m.header.stamp.sec, m.header.stamp.nanosec = t_ns // 1_000_000_000, t_ns % 1_000_000_000
        m.run_id = self.run_id
        m.verdict = {NOMINAL: m.VERDICT_NOMINAL, DEGRADED: m.VERDICT_DEGRADED, INVALID: m.VERDICT_INVALID,
                     FAILED: m.VERDICT_FAILED}[v.verdict]
        m.verdict_name = v.verdict
        m.exit_code = v.exit_code
        m.duration = float(self.cfg.duration)
        m.reached = t_ns * 1e-9
        rs = v.sorted_reasons()
        m.reason_level = [r.level for r in rs]
        m.reason_kind = [r.kind for r in rs]
        m.reason_source = [r.source for r in rs]
        m.reason_detail = [r.detail.splitlines()[0] if r.detail else "" for r in rs]
        self.pub_verdict.publish(m)
        if self.watcher is None:
            return
        deadline = time.monotonic() + 5.0
        while self._recorder_alive() and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.05)
            if (((self.watcher.status or {}).get("topics") or {}).get(VERDICT_TOPIC) or {}).get("count"):
                return
        v.add(INFO, "record_unconfirmed", "the recorder did not confirm /run/verdict within 5 s: the bag may lack "
              "the run's verdict (analyze then judges it by its checks alone)", "recorder")

    def _shutdown(self, node, context, judge: bool) -> None:
        import rclpy  # noqa: PLC0415

        try:
            nodes = [p for p in self.procs if p.name != "recorder"]
            recorder = [p for p in self.procs if p.name == "recorder"]
            if judge and hasattr(self, "ex"):
                self._judge_run()
                notes = _stop(nodes)
                self._judge_exits(nodes, notes)
                self._publish_verdict()
            else:
                notes = _stop(nodes)
            rec_notes = _stop(recorder, grace=60.0)
            if judge:
                self._judge_exits(recorder, rec_notes)
            if self.cfg.record_external and hasattr(self, "ex") and self.started:  # (not started: left for a retry)
                self._finish_external(judge)
        finally:
            if hasattr(self, "ex"):
                self.ex.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)

    def _recorder_alive(self) -> bool:
        """The run's recorder is still there: the runner's process, or (--record-external) a node named recorder in
        the graph."""
        rec = next((p for p in self.procs if p.name == "recorder"), None)
        if rec is not None:
            return rec.alive()
        return self.cfg.record_external and "recorder" in self.node.get_node_names()

    def _finish_external(self, judge: bool) -> None:
        """Ask the recorder the runner did not start to finish (``/recorder/finish``) and wait for its last status,
        which says the bag is finalised; the bag is on the recorder's host, the runner never reads it."""
        from std_srvs.srv import Trigger  # noqa: PLC0415

        from bags.recorder import FINISH_SERVICE  # noqa: PLC0415

        client = self.node.create_client(Trigger, FINISH_SERVICE)
        deadline = time.monotonic() + max(10.0, self.cfg.record_timeout)
        answer = None
        while answer is None and time.monotonic() < deadline and client.wait_for_service(timeout_sec=1.0):
            future = client.call_async(Trigger.Request())
            self.ex.spin_until_future_complete(future, timeout_sec=5.0)
            answer = future.result() if future.done() else None
        st: dict = {}
        while answer is not None and time.monotonic() < deadline:
            st = self.watcher.status or {}
            if "finalised" in st:
                break
            self.ex.spin_once(timeout_sec=0.1)
        if not judge:
            return
        if answer is None:
            self.verdict.add(INVALID, "record_not_finalised", f"the external recorder did not answer {FINISH_SERVICE} "
                             "(gone, or cut off): its bag may not be finalised", "recorder")
        elif not st.get("finalised"):
            why = st.get("finalise_error") or f"no final status within {max(10.0, self.cfg.record_timeout):g} s"
            self.verdict.add(INVALID, "record_not_finalised", f"the external recorder's bag {st.get('bag', '?')} "
                             f"may not be finalised: {why}", "recorder")
        else:
            self.say(f"external recorder: bag {st.get('bag')} finalised, {st.get('messages')} message(s) (on its host)")

    def _judge_exits(self, procs: list[_Proc], notes: list[str]) -> None:
        for p in procs:
            code = p.p.returncode
            if p.name in self.lost or code == 0 or (code is None and not p.alive()):
                continue
            if any(v.kind == "node_failed" and v.source == p.name for v in self.verdict.reasons):
                continue
            how = next((n for n in notes if n.startswith(p.name + " ")), "")
            if p.name == "recorder":
                self.verdict.add(INVALID, "record_not_finalised",
                                 f"the recorder exited with code {code}{' (' + how + ')' if how else ''}: the bag "
                                 f"{self.cfg.record} may not be finalised; last lines:\n{p.tail(5)}", "recorder")
            elif p.name in self.killed:
                continue
            elif code in (EXIT_HUNG, -TEARDOWN_SIGNAL) and not how:
                self.verdict.add(INFO, "hung_at_exit",
                                 f"{p.name}'s shutdown hung after the run; it left by its own bound "
                                 f"({'exit code ' + str(code) if code > 0 else signal.Signals(-code).name}); last "
                                 f"lines of {p.log} (its stacks among them):\n{p.tail(40)}", p.name)
            else:
                self.verdict.add(DEGRADED, "exit_at_shutdown",
                                 f"{p.name} exited with code {code} when stopped after the run"
                                 f"{' (' + how + ')' if how else ''}; last lines of {p.log} (a hung node's stacks among them):\n"
                                 f"{p.tail(40)}", p.name)

    def _result(self) -> RunResult:
        v = self.verdict
        msg = self.finished or self.status
        res = RunResult(verdict=v.verdict, reasons=v.sorted_reasons(), logs=self.logs, bag=self.cfg.record,
                        domain=self.domain, run_id=self.run_id, duration=float(self.cfg.duration),
                        reached=_sim_s(msg) if msg is not None and self.started else 0.0,
                        real_time_factor=float(getattr(self.finished, "real_time_factor", 0.0) or 0.0))
        if msg is not None and self.started:
            res.steps = int(msg.steps)
            res.step_time_median, res.step_time_p99, res.step_time_max = (
                float(msg.step_time_median), float(msg.step_time_p99), float(msg.step_time_max))
            res.lag_max, res.lag_median, res.lag_p99 = float(msg.lag_max), float(msg.lag_median), float(msg.lag_p99)
        res.exit_codes = {p.name: p.p.returncode for p in self.procs}
        worst = res.reasons[0] if res.reasons and v.verdict != NOMINAL else None
        res.message = ("finished" if worst is None else f"{v.verdict}: {worst.kind}: {worst.detail}")
        return res


def _drain(ex, seconds: float) -> None:
    """Spin ``ex`` for ``seconds`` of wall-clock time: the messages already on their way reach their callbacks."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)


def _timing_text(msg) -> str:
    """The step-time statistics (and, realtime, the lag) of a /sim/status in one line."""
    line = (f"timing: {msg.steps} exchange steps, step time median {msg.step_time_median * 1e3:.3f} ms, p99 "
            f"{msg.step_time_p99 * 1e3:.3f} ms, max {msg.step_time_max * 1e3:.3f} ms")
    if msg.pacing == "realtime":
        line += (f"; realtime lag median {msg.lag_median * 1e3:.1f} ms, p99 {msg.lag_p99 * 1e3:.1f} ms, max "
                 f"{msg.lag_max * 1e3:.1f} ms (sim.max_lag {msg.max_lag * 1e3:g} ms, sim.on_lag {msg.on_lag})")
    return line


def _sim_ns(msg) -> int:
    return 0 if msg is None else msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _sim_s(msg) -> float:
    return _sim_ns(msg) * 1e-9


def _recorder_ready(node, watcher) -> tuple[bool, str]:
    """The recorder has matched every publisher of the run's nodes and the runner's verdict publisher (seen in
    the graph is not enough: a late DDS match lost the first samples although the lock-step topics are
    transient-local)."""
    from rclpy.node import NodeNameNonExistentError  # noqa: PLC0415

    try:
        subs = dict(node.get_subscriber_names_and_types_by_node("recorder", "/"))
    except NodeNameNonExistentError:  # the recorder is not discovered yet
        return False, "recorder not discovered yet"
    if not all(t.name in subs for t in RECORDED):
        return False, "recorder has not subscribed to every topic"
    own = [t.name for t in RECORDED if t.publisher in NODE_NAMES]
    unseen = [t for t in own if node.count_publishers(t) == 0]
    if unseen:
        return False, f"publishers of {', '.join(unseen)} not in the graph yet"
    return watcher.matched(node, own + [VERDICT_TOPIC])


def _check_fresh_recorder(watcher) -> None:
    """An external recorder must be a fresh one (one bag per run): no lock-step message recorded yet; else
    RunError (exit 2), and the recorder is left as it is."""
    st = watcher.status or {}
    sequenced = {t.name for t in RECORDED if t.sequenced}
    held = sum(int(d.get("count") or 0) for name, d in (st.get("topics") or {}).items() if name in sequenced)
    if held:
        raise RunError(f"the external recorder (bag {st.get('bag', '?')}) already holds {held} lock-step message(s) "
                       f"of an earlier run: start a fresh recorder for this run (one bag per run)")


# ------------------------------------------------------------------------------------------- main
def _fail_usage(msg: str) -> int:
    print(f"run: {msg}", file=sys.stderr)
    return EXIT_USAGE


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 nominal, 3 degraded, 4 invalid, 1 failed (did not complete), 2 bad options."""
    ap = argparse.ArgumentParser(prog="run", description=__doc__.split("\n\n")[0],
                                 epilog="Exit codes: 0 nominal, 3 degraded, 4 invalid, 1 failed (the run did not "
                                        "complete), 2 bad options. The verdict and every reason are printed at "
                                        "the end and published on /run/verdict (recorded in the bag).")
    ap.add_argument("--scenario", default="square", choices=sorted(SCENARIOS))
    ap.add_argument("--controller", default="pid", choices=CONTROLLERS)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5; (0, 1e5])")
    ap.add_argument("--control-rate", type=float, default=1000.0,
                    help="controller rate = exchange rate [Hz]: 1e9/n for a whole n in [1e4, 1e8] ns (default 1000)")
    ap.add_argument("--nodes", type=int, default=10, help="interface nodes per exchange step (default 10; 1..100)")
    ap.add_argument("--pacing", default="fast", choices=("fast", "realtime"))
    ap.add_argument("--speed", type=float, default=1.0, help="realtime pacing: simulated s per wall s ((0, 100])")
    ap.add_argument("--params", type=Path, help="ROS 2 parameter file (default: Table 5)")
    ap.add_argument("--record", type=Path, help="write a bag to this new directory")
    ap.add_argument("--record-external", action="store_true",
                    help="a recorder you started (on this or another host; needs --domain-id) records the run: the "
                         "runner waits for it, judges the record by its counts and ends it through /recorder/finish")
    ap.add_argument("--out-dir", type=Path, default=Path("runs"), help="where logs go (default ./runs)")
    ap.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: one with no DDS participant on this host)")
    ap.add_argument("--start-timeout", type=float, default=60.0, help="seconds to wait for every node")
    ap.add_argument("--record-timeout", type=float, default=RECORD_TIMEOUT,
                    help="seconds the recorder gets after the run to confirm its last samples (default 30)")
    ap.add_argument("--fcc-profile", type=Path, help="run the example FCC emulator with this demand profile")
    ap.add_argument("--inputs-from", type=Path, metavar="BAG",
                    help="drive the run with the demand and load recorded in BAG (compare controllers on the "
                         "same recorded inputs)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="set a ROS parameter of one node, e.g. ha_plant.fault.kind=valve_jam or "
                         "sync_controller.fault.input.topic=/eha/state (repeatable)")
    ap.add_argument("--kill", action="append", default=[], metavar="NODE@T",
                    help="fault injection: SIGKILL node NODE at simulated time T seconds, 0 <= T < duration "
                         "(repeatable)")
    a = ap.parse_args(argv)
    extra: dict[str, dict[str, Any]] = {}
    nodes = NODE_NAMES + ("recorder",)
    for item in a.set:
        target, eq, value = item.partition("=")
        node_name, dot, param = target.partition(".")
        if not (eq and dot and param):
            return _fail_usage(f"--set {item!r}: expected NODE.PARAM=VALUE, e.g. ha_plant.fault.kind=valve_jam")
        if node_name not in nodes:
            return _fail_usage(f"--set {item!r}: unknown node '{node_name}'; expected one of {', '.join(nodes)}")
        extra.setdefault(node_name, {})[param] = yaml_value(value)
    if a.inputs_from is not None:
        from bags.common import BagError  # noqa: PLC0415
        from bags.traces import recorded_inputs  # noqa: PLC0415

        try:
            for node_name, vals in recorded_inputs(a.inputs_from).items():
                extra.setdefault(node_name, {}).update(vals)
        except (BagError, OSError, ValueError) as exc:
            return _fail_usage(f"--inputs-from {a.inputs_from}: {exc}")
    kills = []
    for item in a.kill:
        name, _, when = item.partition("@")
        try:
            kills.append((name, float(when)))
        except ValueError:
            return _fail_usage(f"--kill {item!r}: expected NODE@SECONDS, e.g. eha_plant@2.5")
    cfg = RunConfig(scenario=a.scenario, controller=a.controller, duration=a.duration, control_rate=a.control_rate,
                    nodes=a.nodes, pacing=a.pacing, speed=a.speed, params_file=a.params, record=a.record,
                    record_external=a.record_external, out_dir=a.out_dir, domain_id=a.domain_id,
                    start_timeout=a.start_timeout, kill=kills, fcc_profile=a.fcc_profile, extra=extra,
                    record_timeout=a.record_timeout)
    try:
        res = run_scenario(cfg)
    except RunError as exc:
        return _fail_usage(str(exc))
    if res.bag and Path(res.bag).exists():
        print(f"run: bag written to {res.bag}", file=sys.stderr)
    print(f"run: {res.verdict} (exit code {res.exit_code})", file=sys.stderr)
    return res.exit_code


if __name__ == "__main__":
    sys.exit(main())
