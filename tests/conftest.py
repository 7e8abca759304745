"""Shared fixtures: distributed runs (every node its own process, on loopback) recorded to bags."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE",
                      str(Path(__file__).resolve().parents[1] / "actuation_core" / "config" / "fastdds_loopback.xml"))


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="session")
def distributed(run_dir):
    """``distributed(scenario, controller)``: the bag of that run (run once per session)."""
    from actuation_bringup.runner import RunConfig, run_scenario

    cache: dict[tuple[str, str], Path] = {}

    def get(scenario: str, controller: str = "pid") -> Path:
        key = (scenario, controller)
        if key not in cache:
            bag = run_dir / f"{scenario}-{controller}"
            res = run_scenario(RunConfig(scenario=scenario, controller=controller, duration=5.0, record=bag,
                                         out_dir=run_dir, quiet=True))
            assert res.verdict == "nominal", res.text()
            cache[key] = bag
        return cache[key]

    return get


#: a 2 s demand profile of the FCC emulator (format: actuation_bringup/fcc_profile.py): 20 mm step, ramp, chirp
SHORT_FCC_PROFILE = """rate: 100.0
segments:
  - {type: hold, duration: 0.1}
  - {type: step, position: 0.02, duration: 0.6}
  - {type: ramp, position: -0.01, duration: 0.5}
  - {type: sine_sweep, amplitude: 0.004, f0: 1.0, f1: 5.0, duration: 0.8}
"""


@pytest.fixture
def short_fcc_profile(tmp_path) -> Path:
    """The path of SHORT_FCC_PROFILE, written for this test."""
    path = tmp_path / "short_profile.yaml"
    path.write_text(SHORT_FCC_PROFILE)
    return path


def stop_process_groups(procs, grace: float = 10.0) -> None:
    """SIGINT to each ``(Popen, log file)`` still running (its process group: start_new_session=True), SIGKILL
    after ``grace`` s; reap all, close the logs."""
    for p, _ in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p, log in procs:
        try:
            p.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        log.close()


def assert_stayed_up(res, but=()) -> None:
    """Every node of ``res`` (a RunResult) but those in ``but`` exited 0 when stopped, or left by its own bound
    after its shutdown hung (exit code 4 or SIGALRM, a DDS clean-up seen to hang on a loaded machine), which the
    verdict then reports as ``hung_at_exit``: no node crashed or was killed."""
    hung = {r.source for r in res.reasons if r.kind == "hung_at_exit"}
    bad = {n: c for n, c in res.exit_codes.items() if n not in but and c != 0 and n not in hung}
    assert not bad, (bad, res.exit_codes)


def assert_verdict(res, must=(), may=()) -> None:
    """The verdict of ``res`` (a RunResult): every reason beyond nominal is a ``/faults`` event of a kind in
    ``must`` or ``may``, or a reason of a kind in ``may`` (e.g. ``realtime_lag``: a realtime run on a loaded
    machine lags past sim.max_lag and is degraded as a real-time run); each kind in ``must`` is among them. Without any, nominal."""
    from actuation_core.verdict import NOMINAL  # noqa: PLC0415

    def kind(r) -> str:
        return r.detail.split(" ", 1)[0] if r.kind == "fault" else r.kind

    seen = {kind(r) for r in res.unexpected(NOMINAL)}
    assert seen <= set(must) | set(may) and set(must) <= seen, res.text()


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


@pytest.fixture
def two_hosts():
    """Two namespaces joined by a veth pair: yields (sim ns, fcc ns, sim address, fcc address, sim veth)."""
    if shutil.which("ip") is None:
        pytest.skip("no 'ip' command (iproute2): cannot create network namespaces")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = f"{os.getpid() % 100000}"
    sim, fcc, vs, vf = f"as{tag}s", f"as{tag}f", f"vs{tag}", f"vf{tag}"
    octet = os.getpid() % 250 + 1
    a_sim, a_fcc = f"10.200.{octet}.1", f"10.200.{octet}.2"
    made = []
    try:
        for ns in (sim, fcc):
            r = ip("netns", "add", ns, check=False)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {r.stderr.strip()}")
            made.append(ns)
        ip("link", "add", vs, "netns", sim, "type", "veth", "peer", "name", vf, "netns", fcc)
        for ns, dev, addr in ((sim, vs, a_sim), (fcc, vf, a_fcc)):
            subprocess.run(["ip", "netns", "exec", ns, "sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1",
                            "net.ipv6.conf.default.disable_ipv6=1"], check=True, timeout=30)
            ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
            ip("netns", "exec", ns, "ip", "addr", "add", f"{addr}/30", "dev", dev)
            ip("netns", "exec", ns, "ip", "link", "set", dev, "up")
        # Fast DDS leaves out an interface that is not up yet ("All whitelist interfaces were filtered out"):
        # wait for both ends to carry
        end = time.monotonic() + 20.0
        while not all("LOWER_UP" in ip("netns", "exec", ns, "ip", "-o", "link", "show", "dev", dev).stdout
                      and "state UP" in ip("netns", "exec", ns, "ip", "-o", "link", "show", "dev", dev).stdout
                      for ns, dev in ((sim, vs), (fcc, vf))):
            assert time.monotonic() < end, "the veth pair did not come up within 20 s"
            time.sleep(0.05)
        yield sim, fcc, a_sim, a_fcc, vs
    finally:
        for ns in made:
            ip("netns", "del", ns, check=False)
        left = ip("netns", "list", check=False).stdout
        assert not any(ns in left.split() for ns in made), f"namespaces left behind: {left}"
