"""Ctrl-C at any moment: every node leaves within 2 s of SIGINT, exit 0, no traceback, no FATAL.

The nodes are started as ``ros2 launch`` starts them (each its own process, the parameter file and
``-p`` overrides, ``sim.autostart``), and each process gets SIGINT directly, as launch sends it
(launch escalates to SIGTERM when a process is still there 5 s later). Before the stop-flag
(actuation_core.ros.run), a SIGINT mid-run raised KeyboardInterrupt inside a callback: launch printed
``[FATAL] ... Exception in 'subscriptions' callback`` (measured: 2 of 3 stops after 45 s).

The one exception is the README's: a node whose DDS teardown (rclpy's ``destroy_node``, GIL held) does not return
leaves by its own alarm within TEARDOWN_LIMIT, its stacks in its log (:func:`bounded_teardown_hang`, counted).
"""
from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import time
import warnings
from pathlib import Path

import pytest

from actuation_core.params import default_params_file
from actuation_core.ros import SPIN_PERIOD, TEARDOWN_LIMIT, TEARDOWN_SIGNAL, loopback_env
from actuation_bringup.runner import free_domain_id, resolve_executable

#: what the issue asks: every node gone within 2 s of SIGINT (launch waits 5 s, then SIGTERM)
EXIT_WITHIN = 2.0
BAD = re.compile(r"Traceback|FATAL|Exception in|Error occurred|Unable to convert|still running .* after the shutdown")
NODES = ("surface_plant", "ha_plant", "eha_plant", "sync_controller")


def start_system(tmp: Path, domain: int, duration: float, record: Path | None = None) -> dict[str, tuple]:
    params = str(default_params_file())
    env = loopback_env(domain)
    extra = {"surface_plant": ["-p", "sim.autostart:=true", "-p", f"sim.duration:={duration}",
                               "-p", "load.profile:=sine"],
             "ha_plant": [], "eha_plant": [], "sync_controller": []}
    plan = {n: [str(resolve_executable(n, n)), "--ros-args", "--params-file", params, *extra[n]] for n in NODES}
    if record is not None:
        plan = {"recorder": [str(resolve_executable("bags", "recorder")), "--ros-args", "-p", f"output:={record}"],
                **plan}
    procs = {}
    for name, argv in plan.items():
        log = tmp / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - closed in stop_all
        procs[name] = (subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True), fh, log)
    return procs


def wait_for(log: Path, text: str, procs: dict, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text(errors="replace"):
            return
        dead = {n: p.returncode for n, (p, _, _) in procs.items() if p.poll() is not None}
        assert not dead, f"exited before {text!r}: {dead}"
        time.sleep(0.05)
    pytest.fail(f"no {text!r} in {log.name} within {timeout:g} s")


def sigint_all(procs: dict) -> dict[str, tuple[float | None, int | None]]:
    """SIGINT to every process at once; (seconds to exit, exit code) of each; SIGKILL what stays."""
    t0 = time.monotonic()
    for p, _, _ in procs.values():
        p.send_signal(signal.SIGINT)
    out: dict[str, tuple[float | None, int | None]] = {}
    deadline = t0 + 15.0
    while len(out) < len(procs) and time.monotonic() < deadline:
        for name, (p, _, _) in procs.items():
            if name not in out and p.poll() is not None:
                out[name] = (time.monotonic() - t0, p.returncode)
        time.sleep(0.01)
    for name, (p, fh, _) in procs.items():
        if p.poll() is None:
            p.kill()
            p.wait()
            out[name] = (None, None)
        fh.close()
    return out


#: the documented exception (README, "Ctrl-C stops every node within 2 s"): rclpy's destroy_node, in DDS teardown
#: with the GIL held, rarely does not return on a loaded machine (once in main's CI of 3e0887c: 1 of 20 attempts, a
#: sync_controller); the node then leaves by its own C-level bound (actuation_core.ros._bound_teardown) with its
#: stacks. Accepted only with that stack, within that bound, and at most this many times per session
HUNG_TEARDOWNS_ALLOWED = 2
HUNG_TEARDOWNS: list[str] = []


def bounded_teardown_hang(text: str, dt: float | None, code: int | None) -> bool:
    """The node left by the teardown alarm, its clean-up stuck in rclpy's destroy_node (not in the project's code)."""
    stacks = text.split("Timeout (", 1)
    return (code == -TEARDOWN_SIGNAL and dt is not None and dt <= TEARDOWN_LIMIT + SPIN_PERIOD + 0.5
            and len(stacks) == 2 and re.search(r'rclpy/node\.py", line \d+ in destroy_node', stacks[1]) is not None)


def check_clean(procs: dict, exits: dict, when: str) -> None:
    for name, (dt, code) in exits.items():
        text = procs[name][2].read_text(errors="replace")
        if bounded_teardown_hang(text, dt, code):
            HUNG_TEARDOWNS.append(f"{when}: {name} left after {dt:.2f} s by the teardown alarm (destroy_node hung)")
            warnings.warn(HUNG_TEARDOWNS[-1], stacklevel=2)
            assert len(HUNG_TEARDOWNS) <= HUNG_TEARDOWNS_ALLOWED, HUNG_TEARDOWNS
            before = [line for line in text.split("Timeout (", 1)[0].splitlines() if BAD.search(line)]
            assert not before, f"{when}: {name} printed {before[:5]} before its teardown hung"
            continue
        bad = [line for line in text.splitlines() if BAD.search(line)]
        assert dt is not None, f"{when}: {name} still running 15 s after SIGINT:\n{text[-3000:]}"
        assert code == 0, f"{when}: {name} exit {code}:\n{text[-3000:]}"
        assert dt <= EXIT_WITHIN, f"{when}: {name} took {dt:.2f} s to leave after SIGINT (limit {EXIT_WITHIN:g} s)"
        assert not bad, f"{when}: {name} printed {bad[:5]}"


def test_sigint_after_a_long_run_every_node_leaves_clean(tmp_path):
    """60 s of running (the issue: after about 45 s launch escalated to SIGTERM), recorder on, then Ctrl-C."""
    bag = tmp_path / "bag"
    procs = start_system(tmp_path, free_domain_id(), duration=100000.0, record=bag)
    try:
        wait_for(procs["surface_plant"][2], "start of run", procs, 120.0)
        time.sleep(60.0)
        alive = {n: p.poll() for n, (p, _, _) in procs.items()}
        assert all(v is None for v in alive.values()), alive
    finally:
        exits = sigint_all(procs)
    check_clean(procs, exits, "after 60 s")
    assert (bag / "metadata.yaml").is_file(), "the recorder finalised the bag"
    assert "finished" not in procs["surface_plant"][2].read_text(), "the run was still going when stopped"


def wait_until(procs: dict, ready, what: str, timeout: float = 120.0) -> None:
    """Poll until ``ready(pid)`` holds for every process."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        dead = {n: p.returncode for n, (p, _, _) in procs.items() if p.poll() is not None}
        assert not dead, f"exited before {what}: {dead}"
        if all(ready(p.pid) for p, _, _ in procs.values()):
            return
        time.sleep(0.005)
    pytest.fail(f"not every process reached {what} within {timeout:g} s")


def importing_numpy(pid: int) -> bool:
    """The process is in the project's imports (numpy's extension is mapped): after the stop flag is armed."""
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def constructed(procs: dict, timeout: float = 120.0) -> None:
    """Every node has logged at the end of its constructor (then it discovers its peers, waits for the start)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        dead = {n: p.returncode for n, (p, _, _) in procs.items() if p.poll() is not None}
        assert not dead, f"exited before its node was built: {dead}"
        if all(f"[{n}]: " in log.read_text(errors="replace") for n, (_, _, log) in procs.items()):
            return
        time.sleep(0.01)
    pytest.fail(f"not every node was built within {timeout:g} s")


@pytest.mark.parametrize("attempt", range(20))
def test_sigint_at_any_moment(tmp_path, attempt):
    """20 stops at random moments: most mid-run (mid-step), some while the nodes import, build or discover.

    Not covered (nor coverable from the project): the interpreter's own start-up before the first line
    of the executable runs (the ROS wheels' bootstrapper re-executes Python there), where the default
    action of SIGINT applies, as for every Python program.
    """
    rng = random.Random(1000 + attempt)
    procs = start_system(tmp_path, free_domain_id(), duration=100000.0)
    try:
        if attempt % 10 == 0:
            wait_until(procs, importing_numpy, "the imports")
            when = "while importing"
        elif attempt % 5 == 0:
            constructed(procs)
            time.sleep(rng.uniform(0.0, 1.5))
            when = "while building the nodes or discovering"
        else:
            wait_for(procs["surface_plant"][2], "start of run", procs, 120.0)
            time.sleep(rng.uniform(0.05, 4.0))
            when = "mid-run"
            assert "finished" not in procs["surface_plant"][2].read_text()
    finally:
        exits = sigint_all(procs)
    check_clean(procs, exits, f"attempt {attempt} ({when})")


def test_only_a_bounded_hang_in_rclpy_destroy_node_is_excused():
    """The exception is narrow: main's CI log of the hang is excused; the same alarm with the project's code on
    top of the stack, a late exit or a plain non-zero code is not."""
    ci = ("[INFO] [1797467241.590013320] [sync_controller]: run a70c58ddd439aa42 starts\n"
          "Timeout (0:00:03.900001)!\nThread 0x00007f9ad141b740 (most recent call first):\n"
          '  File "/check/work/main/.venv/lib/python3.11/site-packages/rclpy/node.py", line 1965 in destroy_node\n'
          '  File "/check/work/main/actuation_core/actuation_core/ros.py", line 523 in run\n')
    assert bounded_teardown_hang(ci, 4.45, -TEARDOWN_SIGNAL)
    assert not bounded_teardown_hang(ci, 4.45, 1)
    assert not bounded_teardown_hang(ci, 9.0, -TEARDOWN_SIGNAL)
    ours = ci.replace("rclpy/node.py\", line 1965 in destroy_node", "surface_plant/node.py\", line 12 in close")
    assert not bounded_teardown_hang(ours, 4.45, -TEARDOWN_SIGNAL)
    assert not bounded_teardown_hang(ci.split("Timeout (")[0], 4.45, -TEARDOWN_SIGNAL)
