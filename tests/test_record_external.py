"""A recorder the runner does not start (``run --record-external``): started apart, as on a logging host, it records
the run; the runner judges the record by the counts the recorder publishes and ends it through /recorder/finish,
all over DDS (the runner never reads the bag, nor signals the recorder).

Each command is the installed one, in its own process, as the README gives it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import yaml
from conftest import stop_process_groups

from actuation_core.verdict import EXIT_CODES, INVALID, NOMINAL
from actuation_bringup.runner import free_domain_id, loopback_env, resolve_executable
from bags.readiness import wait_line

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RUN = str(resolve_executable("actuation_bringup", "run"))
RECORDER = str(resolve_executable("bags", "recorder"))


def _start(argv: list[str], env: dict[str, str], log: Path, procs: list) -> subprocess.Popen:
    f = open(log, "wb")
    p = subprocess.Popen(argv, env=env, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    procs.append((p, f))
    return p


def _bag_counts(bag: Path) -> dict[str, int]:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}


def test_a_recorder_started_apart_records_the_run_and_the_runner_ends_it(tmp_path):
    domain = free_domain_id()
    env = loopback_env(domain)
    bag, procs = tmp_path / "bag", []
    try:
        rec = _start([RECORDER, "--ros-args", "-p", f"output:={bag}"], env, tmp_path / "rec.log", procs)
        wait_line(rec, tmp_path / "rec.log", "recorder: ready", timeout=120)
        run = subprocess.run([RUN, "--scenario", "step", "--duration", "1", "--record-external", "--domain-id",
                              str(domain), "--out-dir", str(tmp_path)], env=env, capture_output=True, text=True,
                             timeout=900)
        assert run.returncode == EXIT_CODES[NOMINAL], run.stderr[-3000:]
        assert "external recorder: bag" in run.stderr and "finalised" in run.stderr, run.stderr[-2000:]
        assert rec.wait(timeout=60) == 0, (tmp_path / "rec.log").read_text()[-3000:]
    finally:
        stop_process_groups(procs)
    log = (tmp_path / "rec.log").read_text()
    assert "/recorder/finish called" in log, log[-2000:]
    counts = _bag_counts(bag)
    # the whole run: steps 0..1000 of the master's state, and the runner's verdict
    assert counts["/surface/state"] == 1001 and counts["/run/verdict"] == 1, counts
    summary = yaml.safe_load((bag / "recording_summary.yaml").read_text())
    assert summary["messages_lost"] == 0, summary


def test_the_external_recorder_must_be_fresh_and_the_options_must_fit(tmp_path):
    domain = free_domain_id()
    env = loopback_env(domain)
    for args, words in ((["--record-external"], "--record-external needs --domain-id"),
                        (["--record-external", "--domain-id", str(domain), "--record", str(tmp_path / "b")],
                         "--record-external and --record")):
        r = subprocess.run([RUN, "--duration", "0.5", *args, "--out-dir", str(tmp_path)], env=env,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 2 and words in r.stderr, r.stderr[-2000:]
    # a recorder that has already recorded a run (here one the runner was not told about) is refused, and left alone
    procs = []
    try:
        rec = _start([RECORDER, "--ros-args", "-p", f"output:={tmp_path / 'old'}"], env, tmp_path / "rec.log", procs)
        wait_line(rec, tmp_path / "rec.log", "recorder: ready", timeout=120)
        first = subprocess.run([RUN, "--scenario", "step", "--duration", "0.5", "--domain-id", str(domain),
                                "--out-dir", str(tmp_path)], env=env, capture_output=True, text=True, timeout=600)
        assert first.returncode == EXIT_CODES[NOMINAL], first.stderr[-2000:]
        again = subprocess.run([RUN, "--scenario", "step", "--duration", "0.5", "--record-external", "--domain-id",
                                str(domain), "--out-dir", str(tmp_path)], env=env, capture_output=True, text=True,
                               timeout=600)
        assert again.returncode == 2, again.stderr[-2000:]
        assert "already holds" in again.stderr and "start a fresh recorder" in again.stderr, again.stderr[-2000:]
        assert rec.poll() is None, "a refused recorder is not ended"
    finally:
        stop_process_groups(procs)


def test_an_external_recorder_killed_mid_run_makes_the_run_invalid(tmp_path):
    domain = free_domain_id()
    env = loopback_env(domain)
    procs = []
    try:
        rec = _start([RECORDER, "--ros-args", "-p", f"output:={tmp_path / 'bag'}"], env, tmp_path / "rec.log",
                     procs)
        wait_line(rec, tmp_path / "rec.log", "recorder: ready", timeout=120)
        run = subprocess.Popen([RUN, "--scenario", "step", "--duration", "6", "--record-external", "--domain-id",
                                str(domain), "--record-timeout", "5", "--out-dir", str(tmp_path)], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
        deadline = time.monotonic() + 300
        for line in run.stderr:  # the run's progress lines: kill the recorder once it is under way
            if line.startswith("run: t = ") or time.monotonic() > deadline:
                break
        os.killpg(rec.pid, signal.SIGKILL)
        err = run.stderr.read()
        code = run.wait(timeout=600)
    finally:
        stop_process_groups(procs)
    assert code == EXIT_CODES[INVALID], err[-3000:]
    assert "record_short" in err or "record_lost" in err, err[-3000:]
    assert "record_not_finalised" in err, err[-3000:]


def test_a_recorder_on_another_host_records_the_run_over_the_link(tmp_path, two_hosts):
    """The simulator's host runs `run --record-external`, the logging host the recorder, each in the network mode
    with the other as its peer (README, "The recorder on another host")."""
    sim_ns, rec_ns, a_sim, a_rec, _ = two_hosts
    domain = free_domain_id()
    base = {k: v for k, v in os.environ.items() if not k.startswith(("ACTUATION_DDS_", "ROS_DOMAIN_ID"))}
    bag, procs = tmp_path / "bag", []

    def shell(ns: str, addr: str, peer: str, line: str, name: str) -> subprocess.Popen:
        script = (f"set -eo pipefail\nexport ACTUATION_DDS_ADDRESS={addr} ACTUATION_DDS_PEERS={peer} "
                  f"ROS_DOMAIN_ID={domain}\nsource scripts/env.sh\n{line}\n")
        f = open(tmp_path / f"{name}.log", "wb")
        p = subprocess.Popen(["ip", "netns", "exec", ns, "bash", "-c", script], env=base, cwd=ROOT, stdout=f,
                             stderr=subprocess.STDOUT, start_new_session=True)
        procs.append((p, f))
        return p

    try:
        rec = shell(rec_ns, a_rec, a_sim, f".venv/lib/bags/recorder --ros-args -p output:={bag}", "recorder")
        wait_line(rec, tmp_path / "recorder.log", "recorder: ready", timeout=120)
        run = shell(sim_ns, a_sim, a_rec, f".venv/lib/actuation_bringup/run --scenario step --duration 1 "
                    f"--record-external --domain-id {domain} --out-dir {tmp_path}", "run")
        code = run.wait(timeout=900)
        assert code == EXIT_CODES[NOMINAL], (tmp_path / "run.log").read_text()[-3000:]
        assert rec.wait(timeout=60) == 0, (tmp_path / "recorder.log").read_text()[-3000:]
    finally:
        stop_process_groups(procs)
    counts = _bag_counts(bag)
    assert counts["/surface/state"] == 1001 and counts["/ha/interface_map"] == 1000, counts
    assert counts["/run/verdict"] == 1, counts
    assert "finalised" in (tmp_path / "run.log").read_text()
    assert json.loads(json.dumps(yaml.safe_load((bag / "recording_summary.yaml").read_text())))["messages_lost"] == 0
