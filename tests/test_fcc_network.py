"""An FCC on another host (issue 10, item 9): the network mode of actuation_core.dds between two network
namespaces joined by a veth pair.

The test creates two namespaces of its own (a "simulator host" and an "FCC host"), joins them with a
veth pair, gives the ends 10.200.X.1/30 and 10.200.X.2/30 itself (IPv6 off: no router or neighbour
solicitations), runs the whole system with ``run`` (its README form) in the first and the example FCC
emulator in the second, both with ACTUATION_DDS_ADDRESS / ACTUATION_DDS_PEERS, and counts every frame on
the veth: the FCC completes its profile, and every packet goes between the two addresses (no
multicast, nothing else). The namespaces (and the veth with them) are removed afterwards. Skipped,
with the reason, where namespaces cannot be created (not root, no ``ip``, no CAP_SYS_ADMIN).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sync_controller.runner import free_domain_id, loopback_env, resolve_executable

HERE = Path(__file__).resolve().parent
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


def test_fcc_in_another_namespace_completes_its_profile_over_the_veth_only(tmp_path, two_hosts,
                                                                           short_fcc_profile):
    sim_ns, fcc_ns, a_sim, a_fcc, veth = two_hosts
    domain = free_domain_id()
    profile = short_fcc_profile
    summary, bag = tmp_path / "fcc_summary.json", tmp_path / "bag"

    def host_env(address: str, peer: str) -> dict[str, str]:
        base = dict(os.environ, ACTUATION_DDS_ADDRESS=address, ACTUATION_DDS_PEERS=peer)
        return loopback_env(domain, base)

    sim_env, fcc_env = host_env(a_sim, a_fcc), host_env(a_fcc, a_sim)
    assert sim_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert a_sim in Path(sim_env["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text()
    sniffed = tmp_path / "sniffed.json"
    procs = []

    def start(ns: str, argv: list[str], env: dict[str, str], name: str) -> subprocess.Popen:
        log = open(tmp_path / f"{name}.log", "wb")
        p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], env=env, stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        procs.append((p, log))
        return p

    try:
        sniff = start(sim_ns, [sys.executable, str(HERE / "netns_sniff.py"), veth, str(sniffed)], sim_env, "sniff")
        time.sleep(0.5)
        emu = start(fcc_ns, [str(resolve_executable("sync_controller", "fcc_emulator")), "--ros-args", "-p",
                             "use_sim_time:=true", "-p", f"profile:={profile}", "-p", f"summary:={summary}"],
                    fcc_env, "fcc_emulator")
        run = start(sim_ns, [str(resolve_executable("sync_controller", "run")), "--scenario", "step", "--duration",
                             "6", "--pacing", "realtime", "--set", "sync_controller.demand.source=topic",
                             "--record", str(bag), "--out-dir", str(tmp_path), "--domain-id", str(domain)],
                    sim_env, "run")
        assert run.wait(timeout=600) == 0, (tmp_path / "run.log").read_text()
        assert emu.wait(timeout=60) == 0, (tmp_path / "fcc_emulator.log").read_text()
    finally:
        for p, _ in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p, log in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            log.close()
    # the FCC on the other host ran its whole profile against the simulator, and every demand was taken
    s = json.loads(summary.read_text())
    assert s["profile_start_s"] is not None and s["samples"] >= 2000, s
    # (its 200 demands at 100 Hz; the status it quotes is up to a wall-clock second old)
    assert s["demands_rejected"] == 0 and s["demands_accepted"] >= 100, s
    from bags.traces import load_trace

    tr = load_trace(bag)
    assert max(tr["demand"]) == pytest.approx(0.02)       # the FCC's 20 mm step, from the other host
    # every frame on the veth: IPv4 between the two addresses (and their ARP), nothing else
    seen = json.loads(sniffed.read_text())
    pair = {f"{a_sim}>{a_fcc}", f"{a_fcc}>{a_sim}"}
    assert seen["frames"] > 100 and set(seen["ipv4"]) == pair, seen
    assert set(seen["arp"]) <= pair and not seen["other"], seen


def test_network_mode_variables_are_checked_and_the_profile_keeps_to_them(tmp_path):
    import xml.etree.ElementTree as ET

    from actuation_core.dds import DDSConfigError, network_mode, network_profile

    assert network_mode({}) is None
    env = {"ACTUATION_DDS_ADDRESS": "10.0.0.2", "ACTUATION_DDS_PEERS": "10.0.0.1, 10.0.0.3"}
    assert network_mode(env) == ("10.0.0.2", ("10.0.0.1", "10.0.0.3"))
    for bad, words in (({"ACTUATION_DDS_ADDRESS": "10.0.0", "ACTUATION_DDS_PEERS": "10.0.0.1"}, "IPv4 address"),
                       ({"ACTUATION_DDS_ADDRESS": "127.0.0.1", "ACTUATION_DDS_PEERS": "10.0.0.1"}, "loopback"),
                       ({"ACTUATION_DDS_ADDRESS": "10.0.0.2", "ACTUATION_DDS_PEERS": "239.255.0.1"}, "multicast"),
                       ({"ACTUATION_DDS_ADDRESS": "10.0.0.2"}, "ACTUATION_DDS_PEERS is empty"),
                       ({"ACTUATION_DDS_PEERS": "10.0.0.1"}, "ACTUATION_DDS_ADDRESS is not")):
        with pytest.raises(DDSConfigError, match=words):
            network_mode(bad)
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.fromstring(network_profile("10.0.0.2", ("10.0.0.1",)))
    assert [a.text for a in root.iterfind(".//d:interfaceWhiteList/d:address", ns)] == ["10.0.0.2"]
    assert [a.text for a in root.iterfind(".//d:initialPeersList//d:address", ns)] == ["10.0.0.2", "10.0.0.1"]
    assert [a.text for a in root.iterfind(".//d:metatrafficUnicastLocatorList//d:address", ns)] == ["10.0.0.2"]
    assert root.find(".//d:metatrafficMulticastLocatorList", ns) is None
    assert root.find(".//d:useBuiltinTransports", ns).text == "false"     # no shared memory, no other UDP
    # the runner's environment follows the variables; env.sh refuses bad ones with the reason
    run_env = loopback_env(7, dict(os.environ, **env))
    assert run_env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert "10.0.0.3" in Path(run_env["FASTRTPS_DEFAULT_PROFILES_FILE"]).read_text()
    assert loopback_env(7, {"PATH": os.environ["PATH"]})["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    root_dir = HERE.parent
    res = subprocess.run(["bash", "-c", f"source {root_dir}/scripts/env.sh && echo $FASTRTPS_DEFAULT_PROFILES_FILE"],
                         env=dict(os.environ, ACTUATION_DDS_ADDRESS="10.0.0.300", ACTUATION_DDS_PEERS="10.0.0.1"),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "ACTUATION_DDS_ADDRESS = '10.0.0.300'" in res.stderr, res
    res = subprocess.run(["bash", "-c", f"source {root_dir}/scripts/env.sh && echo $ROS_AUTOMATIC_DISCOVERY_RANGE "
                          f"$FASTRTPS_DEFAULT_PROFILES_FILE"], env=dict(os.environ, **env),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    rng, profile = res.stdout.split()
    assert rng == "SYSTEM_DEFAULT" and "<address>10.0.0.2</address>" in Path(profile).read_text()
