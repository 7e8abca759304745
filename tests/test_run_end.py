"""After a finished run: the real-time factor stays, the controller stays quiet, autostart does not restart.

The issue's smaller points: ``/sim/status.real_time_factor`` kept falling after FINISHED (it divided by
the current wall time), the controller warned ``no /ha/state sample for 0.25 s`` after a finished run,
and with ``sim.autostart:=true`` a ``/sim/reset`` restarted the run at once.
"""
from __future__ import annotations

import re
import signal
import subprocess
import time

import pytest

from actuation_core.params import default_params_file
from actuation_core.ros import loopback_env, qos
from actuation_bringup.runner import free_domain_id, resolve_executable

NODES = ("surface_plant", "ha_plant", "eha_plant", "sync_controller")


@pytest.fixture
def system(tmp_path):
    domain = free_domain_id()
    params = str(default_params_file())
    extra = {"surface_plant": ["-p", "sim.autostart:=true", "-p", "sim.duration:=0.5"],
             "ha_plant": [], "eha_plant": [], "sync_controller": []}
    procs = {}
    for n in NODES:
        fh = open(tmp_path / f"{n}.log", "wb")  # noqa: SIM115
        procs[n] = (subprocess.Popen([str(resolve_executable(n, n)), "--ros-args", "--params-file", params, *extra[n]],
                                     env=loopback_env(domain), stdout=fh, stderr=subprocess.STDOUT,
                                     start_new_session=True), fh)
    import rclpy
    from rclpy.node import Node

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, args=[])
    node = Node("end_probe", context=ctx)
    try:
        yield node, ctx, tmp_path
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for p, fh in procs.values():
            p.send_signal(signal.SIGINT)
        for p, fh in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            fh.close()


def test_after_finished_rtf_is_frozen_controller_quiet_and_reset_waits(system):
    from rclpy.executors import SingleThreadedExecutor
    from interfaces.msg import SimStatus
    from std_srvs.srv import Trigger

    node, ctx, logs = system
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    seen: list = []
    node.create_subscription(SimStatus, "/sim/status", seen.append, qos("/sim/status"))

    def spin_until(cond, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            ex.spin_once(timeout_sec=0.05)
        return cond()

    assert spin_until(lambda: any(m.state == SimStatus.STATE_FINISHED for m in seen), 180.0), \
        [m.message for m in seen[-5:]]
    i = next(k for k, m in enumerate(seen) if m.state == SimStatus.STATE_FINISHED)
    assert spin_until(lambda: len(seen) >= i + 4, 30.0), "status goes on at 1 Hz"
    finished = [m.real_time_factor for m in seen[i:] if m.state == SimStatus.STATE_FINISHED]
    assert len(finished) >= 3 and finished[0] > 0
    assert max(finished) == min(finished), f"real-time factor after FINISHED changes: {finished}"
    # the controller said nothing about missing samples after the run (3 status periods later); during
    # the run a loaded machine may miss the 0.25 s wall-clock deadline, which is a true warning
    def stamp(line):
        return float(re.match(r"\[\w+\] \[(\d+\.\d+)\]", line).group(1))

    end = max(stamp(line) for line in (logs / "surface_plant.log").read_text().splitlines()
              if "]: finished" in line)
    warned = [line for line in (logs / "sync_controller.log").read_text().splitlines()
              if "sample for" in line and stamp(line) > end]
    assert not warned, warned
    # /sim/reset with autostart: back to WAITING, and it stays there until /sim/start
    cli = node.create_client(Trigger, "/sim/reset")
    assert cli.wait_for_service(timeout_sec=30.0)
    fut = cli.call_async(Trigger.Request())
    assert spin_until(fut.done, 30.0) and fut.result().success, fut.result()
    n = len(seen)
    spin_until(lambda: False, 3.0)
    after = [m.state for m in seen[n:]]
    assert after and all(s == SimStatus.STATE_WAITING for s in after), after
