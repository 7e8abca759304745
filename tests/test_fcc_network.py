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
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import stop_process_groups

from actuation_core.verdict import DEGRADED, EXIT_CODES, NOMINAL
from actuation_bringup.runner import RunConfig, RunError, free_domain_id, loopback_env, run_scenario

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
def readme_two_host_lines(a_sim: str, a_fcc: str, domain: int) -> tuple[str, str]:
    """The README's two-host block (simulator line, FCC line), its addresses and domain replaced by ours."""
    from test_readme import README, TWO_HOSTS, commands, sh_blocks

    blocks = [commands(body) for _, body in sh_blocks(README.read_text())]
    two = [cmds for cmds in blocks if any(TWO_HOSTS in c for c in cmds)]
    assert len(two) == 1 and len(two[0]) == 2, f"README: expected one two-host block of two lines, found {two}"
    sim_line, fcc_line = two[0]
    assert " run " in f" {sim_line.replace('/', ' ')} " and "fcc_emulator" in fcc_line, two[0]

    def ours(line: str) -> str:
        line = re.sub(r"\b10\.0\.0\.1\b", a_sim, re.sub(r"\b10\.0\.0\.2\b", a_fcc, line))
        line = line.replace("--domain-id 42", f"--domain-id {domain}").replace("ROS_DOMAIN_ID=42",
                                                                               f"ROS_DOMAIN_ID={domain}")
        assert "10.0.0." not in line and " 42" not in line and "=42" not in line, line
        return line

    return ours(sim_line), ours(fcc_line)


def test_fcc_in_another_namespace_completes_its_profile_over_the_veth_only(tmp_path, two_hosts):
    """The README's two lines, one per namespace; the test adds only where to write (bag, logs, summary)."""
    sim_ns, fcc_ns, a_sim, a_fcc, veth = two_hosts
    domain = free_domain_id()
    summary, bag = tmp_path / "fcc_summary.json", tmp_path / "bag"
    sim_line, fcc_line = readme_two_host_lines(a_sim, a_fcc, domain)
    sim_line += f" --record {bag} --out-dir {tmp_path}"
    assert fcc_line.endswith("'"), fcc_line
    fcc_line = fcc_line[:-1] + f" -p summary:={summary}'"
    # the shell the README's lines are typed into: this checkout's, after `source scripts/env.sh` (loopback)
    shell_env = {k: v for k, v in os.environ.items() if not k.startswith(("ACTUATION_DDS_", "ROS_DOMAIN_ID"))}
    sniffed = tmp_path / "sniffed.json"
    procs = []

    def start(ns: str, argv: list[str], name: str) -> subprocess.Popen:
        log = open(tmp_path / f"{name}.log", "wb")
        p = subprocess.Popen(["ip", "netns", "exec", ns, *argv], env=shell_env, cwd=ROOT, stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        procs.append((p, log))
        return p

    def shell(line: str) -> list[str]:
        return ["bash", "-c", f"set -eo pipefail\nsource scripts/env.sh\n{line}\n"]

    try:
        start(sim_ns, [sys.executable, str(HERE / "netns_sniff.py"), veth, str(sniffed)], "sniff")
        time.sleep(0.5)
        emu = start(fcc_ns, shell(fcc_line), "fcc_emulator")
        run = start(sim_ns, shell(sim_line), "run")
        # nominal, or degraded as a real-time run only (realtime_lag: this loaded machine), checked below
        code = run.wait(timeout=900)
        assert code in (EXIT_CODES[NOMINAL], EXIT_CODES[DEGRADED]), (tmp_path / "run.log").read_text()
        assert emu.wait(timeout=120) == 0, (tmp_path / "fcc_emulator.log").read_text()
    finally:
        stop_process_groups(procs)
    # the FCC on the other host ran its whole profile against the simulator, and every demand was taken
    s = json.loads(summary.read_text())
    assert s["profile_done"] and s["profile_start_s"] is not None, s
    assert s["demands_rejected"] == 0, s
    from bags.traces import load_trace, read_columns

    # every demand the FCC sent reached the controller and was accepted (none rejected nor lost)
    c = read_columns(bag, {"/controller/state": ["demand"]}, "the demand counters",
                     decode=["/controller/status", "/run/verdict"])
    v = c["/run/verdict"]["messages"][-1]
    beyond = [(k, d) for lvl, k, d in zip(v.reason_level, v.reason_kind, v.reason_detail)
              if lvl != "info" and not (k == "fault" and d.startswith("realtime_lag"))]
    assert not beyond and v.exit_code == code, (code, list(zip(v.reason_level, v.reason_kind, v.reason_detail)))
    last = c["/controller/status"]["messages"][-1]
    assert last.demands_rejected == 0 and last.demands_lost == 0 and last.demands_accepted >= 500, last
    tr = load_trace(bag)
    # the example profile (actuation_bringup/config/fcc_profile.yaml) from the other host: its 20 mm step, its ramp
    # to -10 mm held 0.5 s, its sweep of 4 mm about -10 mm
    assert max(tr["demand"]) == pytest.approx(0.02, abs=1e-9), s
    held = tr["t"][np.abs(tr["demand"] + 0.01) < 1e-9]
    assert held.size and held[-1] - held[0] >= 0.4, s
    assert min(tr["demand"]) == pytest.approx(-0.014, abs=2e-4), s
    # every frame on the veth: IPv4 between the two addresses (and their ARP), nothing else
    seen = json.loads(sniffed.read_text())
    pair = {f"{a_sim}>{a_fcc}", f"{a_fcc}>{a_sim}"}
    assert seen["frames"] > 100 and set(seen["ipv4"]) == pair, seen
    assert set(seen["arp"]) <= pair and not seen["other"], seen


def test_network_mode_variables_are_checked_and_the_profile_keeps_to_them(tmp_path, monkeypatch):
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
    # reliable writers heartbeat every 50 ms in both profiles (a missed sample repaired at once, not in 3 s)
    loop = ET.parse(HERE.parent / "actuation_core" / "config" / "fastdds_loopback.xml").getroot()
    for profile in (root, loop):
        w = profile.find(".//d:data_writer[@is_default_profile='true']/d:times/d:heartbeatPeriod", ns)
        assert (w.find("d:sec", ns).text, w.find("d:nanosec", ns).text) == ("0", "50000000")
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
    # an address that is not this host's (Fast DDS would only log "All whitelist interfaces were filtered out" and
    # discover nothing): env.sh and the runner refuse it, naming it; the namespace test above runs both with an
    # address of their host
    res = subprocess.run(["bash", "-c", f"source {root_dir}/scripts/env.sh && echo $ROS_AUTOMATIC_DISCOVERY_RANGE"],
                         env=dict(os.environ, **env), capture_output=True, text=True, timeout=60)
    not_here = "ACTUATION_DDS_ADDRESS = '10.0.0.2' is not an address of this host"
    assert res.returncode != 0 and not_here in res.stderr, res
    monkeypatch.setenv("ACTUATION_DDS_ADDRESS", "10.0.0.2")
    monkeypatch.setenv("ACTUATION_DDS_PEERS", "10.0.0.1")
    with pytest.raises(RunError, match=not_here):
        run_scenario(RunConfig(scenario="step", duration=1.0, out_dir=tmp_path, quiet=True))
