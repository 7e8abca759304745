"""Test helpers that drive the plant nodes directly (no runner): start them as processes, talk to the master.

``PlantNodes`` starts surface_plant, ha_plant, eha_plant and sync_controller as their own processes on one
domain, like the runner does (executables from the ament index, the project's parameter file, loopback
only). ``Master`` is an outside process's view of the run: the ``/sim/*`` services, ``/sim/status``,
``/surface/state`` and ``/faults``, on its own rclpy context.
"""
from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from actuation_core.params import default_params_file
from actuation_core.ros import EXIT_HUNG, from_stamp, loopback_env, qos
from actuation_bringup.runner import PLANT_NODES, _ros_value, resolve_executable

__all__ = ["PlantNodes", "Master"]


class PlantNodes:
    """The four plant processes on ``domain``; ``overrides`` per node as ``{node: {param: value}}``,
    ``commands`` per node the command that replaces its executable."""

    def __init__(self, domain: int, logs: Path, overrides: dict[str, dict[str, Any]] | None = None,
                 tag: str = "", commands: dict[str, list[str]] | None = None):
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = {}
        logs.mkdir(parents=True, exist_ok=True)
        for node, (pkg, exe) in zip((n for n, _ in PLANT_NODES), PLANT_NODES):
            command = (commands or {}).get(node) or [str(resolve_executable(pkg, exe))]  # e.g. a test's wrapper
            argv = [*command, "--ros-args", "--params-file", str(default_params_file())]
            for key, value in (overrides or {}).get(node, {}).items():
                argv += ["-p", f"{key}:={_ros_value(value)}"]
            log = logs / f"{node}{tag}.log"
            self.logs[node] = log
            self.procs[node] = subprocess.Popen(argv, env=loopback_env(domain), stdout=open(log, "wb"),
                                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def alive(self) -> dict[str, bool]:
        return {n: p.poll() is None for n, p in self.procs.items()}

    def log(self, node: str) -> str:
        return self.logs[node].read_text(errors="replace")

    def stop(self) -> dict[str, int]:
        """SIGINT every node; their exit codes (SIGKILL after 15 s, as a failure). A node whose DDS clean-up hung
        and that left by its own bound (exit 4 or SIGALRM, its stacks dumped in its log: what the runner reports
        as ``hung_at_exit``, not a crash) counts as 0, as ``conftest.assert_stayed_up`` counts it."""
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = {}
        for n, p in self.procs.items():
            try:
                codes[n] = p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[n] = p.wait()
            if codes[n] in (EXIT_HUNG, -signal.SIGALRM) and ("Timeout (" in self.log(n)  # the SIGALRM bound
                                                             or "stacks of all threads" in self.log(n)):  # watchdog
                codes[n] = 0
        return codes


class Master:
    """An outside process's handle on the run: services of surface_plant and what it publishes."""

    def __init__(self, domain: int):
        import rclpy  # noqa: PLC0415
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415

        from interfaces.msg import FaultEvent, SimStatus, SurfaceState  # noqa: PLC0415
        from interfaces.srv import Start  # noqa: PLC0415
        from std_srvs.srv import Trigger  # noqa: PLC0415

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain, args=[])
        self.node = rclpy.create_node("test_operator", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.status = None
        self.statuses: list[Any] = []
        self.states: list[tuple[int, int, int]] = []      # (run_id, seq, t_ns) of every /surface/state
        self.faults: list[Any] = []
        self.node.create_subscription(SimStatus, "/sim/status", self._on_status, qos("/sim/status"))
        self.node.create_subscription(SurfaceState, "/surface/state", lambda m: self.states.append(
            (getattr(m, "run_id", 0), m.seq, from_stamp(m.header.stamp))), qos("/surface/state"))
        self.node.create_subscription(FaultEvent, "/faults", self.faults.append, qos("/faults"))
        self.Start, self.Trigger = Start, Trigger
        self.clients = {"/sim/start": self.node.create_client(Start, "/sim/start"),
                        "/sim/stop": self.node.create_client(Trigger, "/sim/stop"),
                        "/sim/reset": self.node.create_client(Trigger, "/sim/reset")}

    def _on_status(self, m) -> None:
        self.status = m
        self.statuses.append(m)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def call(self, service: str, duration: float | None = None, timeout: float = 10.0):
        client = self.clients[service]
        if not client.wait_for_service(timeout_sec=60.0):
            raise AssertionError(f"{service} did not appear within 60 s")
        req = self.Start.Request(duration=duration) if service == "/sim/start" else self.Trigger.Request()
        fut = client.call_async(req)
        self.ex.spin_until_future_complete(fut, timeout_sec=timeout)
        if not fut.done():
            raise AssertionError(f"{service} did not answer within {timeout:g} s")
        return fut.result()

    def start_when_ready(self, duration: float = 0.0, timeout: float = 90.0):
        """Call /sim/start until it succeeds (it refuses, naming who is missing, until every peer is up)."""
        end = time.monotonic() + timeout
        while True:
            res = self.call("/sim/start", duration)
            if res.success or "waiting for" not in res.message or time.monotonic() > end:
                return res
            self.spin(0.3)

    def wait_state(self, states: tuple[int, ...], timeout: float, since: int = 0):
        """The first /sim/status (from index ``since`` on) whose state is in ``states``, or None."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in self.statuses[since:]:
                if m.state in states:
                    return m
            self.spin(0.05)
        return None

    def close(self) -> None:
        import rclpy  # noqa: PLC0415

        self.node.destroy_node()
        self.ex.shutdown()
        rclpy.try_shutdown(context=self.ctx)
