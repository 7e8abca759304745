"""Run integrity, the runner and bag side (issue 9): verdicts and exit codes of the situations that used to
end as "finished, exit 0", checked domains, no orphans, validated options, interruptible play, clean recover.

Every run is real processes driven through the documented command line (``run``, ``analyze``, ``play``,
``recover``), signals and services; nothing asserts on wall-clock speed.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import replace
from pathlib import Path

import pytest

from actuation_core.ros import loopback_env
from actuation_bringup.runner import (RunConfig, RunError, check_config, claim_domain, control_rate_problem,
                                    domain_participants, free_domain_id, resolve_executable)

HERE = Path(__file__).parent
#: exit codes documented in README / docs/interface.md (actuation_core.verdict.EXIT_CODES)
NOMINAL, FAILED, USAGE, DEGRADED, INVALID = 0, 1, 2, 3, 4


def run_cli(*args, timeout=300, **kw) -> subprocess.CompletedProcess:
    exe = resolve_executable("actuation_bringup", "run")
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw)


def analyze(bag, out) -> tuple[int, dict, str]:
    exe = resolve_executable("bags", "analyze")
    p = subprocess.run([str(exe), str(bag), "--output-dir", str(out), "--no-plots"], capture_output=True,
                       text=True, timeout=300)
    doc = json.loads((Path(out) / "comparison.json").read_text()) if (Path(out) / "comparison.json").exists() else {}
    return p.returncode, doc, p.stdout + p.stderr


def kinds(doc: dict) -> set[str]:
    return {r["kind"] for r in doc["bags"][0]["verdict"]["reasons"]}


def bag_verdict(bag) -> dict:
    """The /run/verdict message recorded in ``bag`` (rosbags, definitions from the bag)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag)]) as r:
        conns = [c for c in r.connections if c.topic == "/run/verdict"]
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)] if conns else []
    assert len(msgs) == 1, f"{len(msgs)} /run/verdict messages in {bag}"
    m = msgs[0]
    return {"verdict": m.verdict_name, "exit_code": m.exit_code, "kinds": list(m.reason_kind),
            "duration": m.duration, "reached": m.reached}


# ----------------------------------------------------------------------------------- options
@pytest.mark.parametrize("args, words", [
    (["--control-rate", "0"], ["--control-rate 0", "positive"]),
    (["--control-rate", "3000"], ["--control-rate 3000", "333333.333 ns", "whole number of nanoseconds",
                                  "1e9/n Hz", "2500"]),
    (["--control-rate", "5"], ["--control-rate 5", "[10, 100000] Hz"]),
    (["--duration", "nan"], ["--duration nan", "not finite", "(0, 100000] s"]),
    (["--duration", "inf"], ["--duration inf", "not finite"]),
    (["--duration", "-1"], ["--duration -1", "out of range", "(0, 100000] s"]),
    (["--duration", "2", "--kill", "ha_plant@2.5"], ["--kill ha_plant@2.5", "[0, 2) s"]),
    (["--kill", "ha_plant@-1"], ["--kill ha_plant@-1", "inside the run"]),
    (["--kill", "nobody@1"], ["nobody", "not a process of this run"]),
    (["--set", "nobody.fault.kind=valve_jam"], ["unknown node 'nobody'", "surface_plant"]),
    (["--nodes", "0"], ["--nodes 0", "[1, 100]"]),
    # a fault that starts after the last step would never act, and the run would end nominal
    (["--duration", "0.2", "--set", "ha_plant.fault.kind=valve_jam", "--set", "ha_plant.fault.time=0.2"],
     ["ha_plant.fault.time = 0.2 s", "valve_jam", "last step", "0.199 s", "never act"]),
    (["--duration", "1", "--set", "sync_controller.fault.input.topic=/ha/state",
      "--set", "sync_controller.fault.input.start=5"], ["sync_controller.fault.input.start = 5 s", "never act"]),
])
def test_bad_options_are_refused_in_one_line_naming_the_limit(tmp_path, args, words):
    p = run_cli("--scenario", "step", "--out-dir", tmp_path, *args, timeout=120)
    assert p.returncode == USAGE, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, p.stderr
    assert all(w in lines[0] for w in words), lines[0]
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir()), "nothing was started"


@pytest.mark.parametrize("args, words", [
    (["--duration", "nan"], ["--duration nan", "not finite", "(0, 100000] s"]),  # before: "cannot convert float NaN"
    (["--duration", "-1"], ["--duration -1", "out of range"]),  # before: exit 0, a summary of nothing
    (["--duration", "1e9"], ["--duration 1000000000", "(0, 100000] s"]),  # before: a MemoryError traceback
    (["--control-rate", "0"], ["--control-rate 0", "positive"]),  # before: a ZeroDivisionError traceback
    (["--control-rate", "3000"], ["--control-rate 3000", "whole number of nanoseconds"]),  # before: ran
    (["--nodes", "0", "--coupling", "interface"], ["--nodes 0", "[1, 100]"]),
    # before: ignored (the exact coupling has no interface nodes)
    (["--nodes", "5"], ["--nodes 5", "--coupling interface", "--coupling exact has none"]),
])
def test_bad_options_of_the_monolithic_reference_are_refused_as_runs_are(args, words):
    p = subprocess.run([str(resolve_executable("actuation_bringup", "monolithic")), "--scenario", "step", *args],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == USAGE, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and all(w in lines[0] for w in words), p.stderr
    assert p.stdout == ""


def test_a_fault_in_the_last_step_is_accepted():
    """The bound of the refusal above is the last step's start, as the plant applies it (t_k >= fault.time)."""
    last = RunConfig(scenario="step", duration=0.2, extra={"eha_plant": {"fault.kind": "torque_loss",
                                                                          "fault.time": 0.199}})
    check_config(last)
    with pytest.raises(RunError, match="after the run's last step"):
        check_config(replace(last, extra={"eha_plant": {"fault.kind": "torque_loss", "fault.time": 0.1995}}))
    check_config(replace(last, extra={"eha_plant": {"fault.kind": "none", "fault.time": 7.0}}))  # no fault asked


@pytest.mark.parametrize("args, words", [
    (["--set", "recorder.compression=gzip"], "parameter 'compression' = 'gzip'; expected one of none, zstd, lz4"),
    ([], "cannot create bag directory"),  # --record under /proc
])
def test_the_recorder_s_refusal_is_repeated_by_the_runner(tmp_path, args, words):
    """Before: "recorder refused its parameters: exit code 2; see .../recorder.log"; the nodes' refusals were
    repeated, the recorder's (printed as "recorder: error: ...") were not."""
    bag = tmp_path / "bag" if args else Path("/proc/no/such/bag")
    p = run_cli("--scenario", "step", "--duration", "0.2", "--record", bag, "--out-dir", tmp_path, *args)
    assert p.returncode == USAGE, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("run: recorder refused its parameters: ") and words in last, last


def test_a_speed_without_realtime_pacing_is_refused(tmp_path):
    """--speed 0.5 without --pacing realtime: before, the run went as fast as it could without a word."""
    p = run_cli("--scenario", "step", "--duration", "0.2", "--speed", "0.5", "--out-dir", tmp_path)
    assert p.returncode == USAGE, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith("run: --speed 0.5: the speed paces a realtime run only"), \
        p.stderr
    assert not (tmp_path / "logs").exists(), "refused before anything started"


@pytest.mark.parametrize("args, line", [
    (["--set", "recorder.compression=zstd"], "run: --set recorder.compression: this run starts no recorder (give "
                                             "--record DIR)"),
    (["--record-timeout", "90"], "run: --record-timeout 90: this run has no recorder to wait for (give --record DIR "
                                 "or --record-external)"),
    # before: the run went on without waiting and ended invalid (its bag short)
    (["--record-timeout", "nan", "--record", "BAG"], "run: --record-timeout nan: expected (0, 3600] s"),
    (["--record-timeout", "-5", "--record", "BAG"], "run: --record-timeout -5: expected (0, 3600] s"),
])
def test_recorder_options_that_cannot_act_are_refused(tmp_path, args, line):
    """A recorder's setting without a recorder (before: the run went on without a word) or out of range: exit 2
    before anything starts."""
    args = [str(tmp_path / "bag") if a == "BAG" else a for a in args]
    p = run_cli("--scenario", "step", "--duration", "0.2", *args, "--out-dir", tmp_path)
    assert p.returncode == USAGE, p.stderr
    assert p.stderr.strip().splitlines()[-1] == line, p.stderr
    assert not (tmp_path / "logs").exists() and not (tmp_path / "bag").exists(), "refused before anything started"


def test_a_parameter_the_node_does_not_declare_is_refused(tmp_path):
    """--set ha_plant.fault.kindd=valve_jam (a typo): ROS ignores an override a node does not declare, so the
    run would have been nominal without the fault asked for. The node refuses it at start (exit 2) naming the
    closest parameter it declares, and the runner ends the run before the start with that line, exit 2."""
    p = run_cli("--scenario", "step", "--duration", "0.2", "--set", "ha_plant.fault.kindd=valve_jam",
                "--out-dir", tmp_path)
    assert p.returncode == USAGE, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert "unknown parameter 'fault.kindd'" in last and "did you mean 'fault.kind'?" in last, last
    assert "started:" not in p.stderr


def test_the_valid_control_rates_named_in_the_refusal_do_run(tmp_path):
    """2500 Hz (0.4 ms, a whole number of ns) runs; 3000 Hz (333333.33 ns) is refused before anything starts."""
    assert control_rate_problem(2500.0) is None and control_rate_problem(1000.0) is None
    assert control_rate_problem(3000.0) is not None
    p = run_cli("--scenario", "step", "--duration", "0.2", "--control-rate", "2500", "--out-dir", tmp_path)
    assert p.returncode == NOMINAL, p.stderr
    assert "verdict: nominal" in p.stderr


# ------------------------------------------------------------------------------ the verdicts
def test_nominal_run_records_its_verdict_and_analyze_agrees(distributed, tmp_path):
    """The session's nominal square/PID run (also compared with the monolithic reference in
    test_distributed.py): /run/verdict says nominal, analyze exits 0 with the verdict at the top."""
    bag = distributed("square", "pid")
    v = bag_verdict(bag)
    assert v["verdict"] == "nominal" and v["exit_code"] == 0 and v["reached"] == pytest.approx(5.0)
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == NOMINAL, out
    assert doc["verdict"] == "nominal" and list(doc)[0] == "verdict"
    assert out.lstrip().startswith("# Force fighting comparison") and "**Verdict: nominal**" in out
    assert "run_verdict" in kinds(doc)


def _find_pids(pattern: str) -> list[int]:
    """PIDs of live processes whose command line contains ``pattern`` (zombies excluded)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if pattern in cmd and state != "Z":
            pids.append(int(d.name))
    return pids


def _children(pid: int) -> list[int]:
    """The processes ``pid`` started (the runner: one per node, each in its own session)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_cli(tmp_path, *args) -> tuple[subprocess.Popen, Path]:
    exe = resolve_executable("actuation_bringup", "run")
    log = tmp_path / "runner.log"
    p = subprocess.Popen([str(exe), *map(str, args)], stdout=subprocess.DEVNULL, stderr=open(log, "wb"))
    return p, log


def _wait_for(log: Path, text: str, proc: subprocess.Popen, timeout: float = 180.0) -> None:
    end = time.monotonic() + timeout
    while text not in log.read_text():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < end, f"no {text!r} in:\n{log.read_text()}"
        time.sleep(0.1)


def test_recorder_paused_12_s_makes_the_run_invalid(tmp_path):
    """SIGSTOP of the recorder for 12 s mid-run: the lock-step topics overflow its history, the bag misses
    samples. Before: exit 0, "5596 lost" only in the recorder's own summary. Now: invalid (exit 4), the
    reasons name the topics and counts, and analyze finds the same gaps in the bag.

    Seen about once in ten on a loaded machine: after the pause the recorder never again received anything from
    one or two of the nodes' participants (and the runner's: no /run/verdict in the bag); its summary says "MATCH
    LOST mid-record". Then the record is short, not gapped, for those topics, and the bag lacks the verdict: the runner
    says so (record_unconfirmed) and analyze still finds the bag invalid from its own checks."""
    bag = tmp_path / "bag"
    p, log = _start_cli(tmp_path, "--scenario", "step", "--duration", "5", "--record", bag, "--out-dir", tmp_path)
    try:
        _wait_for(log, "started:", p)
        _wait_for(log, "run: t = ", p)  # mid-run (first progress line, 2 s wall in): samples came in before
        rec = _find_pids(f"output:={bag}")
        assert len(rec) == 1, rec
        os.kill(rec[0], signal.SIGSTOP)
        time.sleep(12.0)
        os.kill(rec[0], signal.SIGCONT)
        p.wait(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    err = log.read_text()
    assert p.returncode == INVALID, err
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == INVALID and "**Verdict: invalid**" in out, out
    assert "verdict: invalid" in err, err
    if "did not confirm /run/verdict" in err:  # the match lost after the pause (see above)
        assert "record_short" in err or "record_lost" in err, err
        assert {"record_short", "record_lost"} & kinds(doc) and "no_run_verdict" in kinds(doc), out
        return
    # Gaps when samples came in before the pause. Main's CI of 0ba692b stopped the recorder right at "started:"
    # (no progress line awaited then): nothing had arrived, the loss was all at the start, equally named and counted.
    assert re.search(r"record_lost: /\S+: \d+ message\(s\) missing (by seq gaps|at the start)", err), err
    assert "record_lost" in kinds(doc), out
    v = bag_verdict(bag)
    assert v["verdict"] == "invalid" and "record_lost" in v["kinds"], v


def test_outside_stop_at_1_s_of_3_s_is_degraded(tmp_path):
    """/sim/stop from an operator process at 1 s of a 3 s run: before, "finished, exit 0"; now degraded
    (exit 3, "stopped_early"), in the runner, in the bag's /run/verdict and in analyze."""
    domain = free_domain_id()
    answers = tmp_path / "operator.json"
    op = subprocess.Popen([sys.executable, str(HERE / "operator.py"), str(answers), "1.0:/sim/stop:"],
                          env=loopback_env(domain))
    bag = tmp_path / "bag"
    try:
        p = run_cli("--scenario", "step", "--duration", "3", "--pacing", "realtime", "--domain-id", domain,
                    "--record", bag, "--out-dir", tmp_path)
        op.wait(timeout=60)
    finally:
        if op.poll() is None:
            op.kill()
    answer = json.loads(answers.read_text())[0]
    assert answer["success"]
    assert p.returncode == DEGRADED, p.stderr
    assert "verdict: degraded" in p.stderr and "stopped_early" in p.stderr
    v = bag_verdict(bag)
    # where surface_plant says the stop took effect: after the request, by as much as the machine's load makes it
    t_stop = float(re.search(r"stopped by request at t = ([0-9.]+) s", answer["message"]).group(1))
    assert v["verdict"] == "degraded" and "stopped_early" in v["kinds"] and 1.0 <= t_stop < 3.0
    assert v["reached"] == pytest.approx(t_stop, abs=2e-3)
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == DEGRADED, out
    assert "stopped_early" in kinds(doc) and "record_short" not in kinds(doc)


@pytest.mark.parametrize("kills", [["eha_plant@0.5"], ["ha_plant@0.5", "eha_plant@0.5"]], ids=["eha", "both"])
def test_killed_actuator_is_degraded_through_the_command_line(tmp_path, kills):
    """--kill eha_plant@0.5 (before: "FAILED: node(s) failed during it", exit 1), and both actuators lost (before:
    "finished", exit 0): surface_plant stands in; degraded (exit 3), not invalid and not failed."""
    bag = tmp_path / "bag"
    p = run_cli("--scenario", "step", "--duration", "2", *[a for k in kills for a in ("--kill", k)], "--record", bag,
                "--out-dir", tmp_path)
    assert p.returncode == DEGRADED, p.stderr
    for k in kills:
        assert f"killed by --kill {k} as asked (SIGKILL at t = 0.50" in p.stderr, p.stderr
        assert f"actuator_lost ({k.split('@')[0]})" in p.stderr
    assert "invalid:" not in p.stderr and "failed:" not in p.stderr
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == DEGRADED, out


STIFF = "ha_plant.ha.transmission_stiffness=1e300"


def test_non_physical_parameter_is_refused_at_start(tmp_path):
    """ha.transmission_stiffness 1e300 (before: "finished", exit 0, all states NaN from the first step; analyze
    printed "-" and exited 0). ha_plant refuses the value (outside its range): the runner says so in one line
    naming the parameter and the range, exit 2 (bad input), and leaves no bag of a run that never ran."""
    bag = tmp_path / "bag"
    p = run_cli("--scenario", "step", "--duration", "0.5", "--set", STIFF, "--record", bag, "--out-dir", tmp_path)
    assert p.returncode == USAGE, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert "ha_plant refused its parameters" in last and "ha.transmission_stiffness" in last, p.stderr
    assert "[1000, 1e+10] N/m" in last and "Traceback" not in p.stderr
    assert "started:" not in p.stderr and not bag.exists()


def test_non_finite_values_in_a_bag_are_never_reported_as_nominal(tmp_path):
    """A bag whose states turn NaN (what 1e300 gave before the node refused it; also a bag from elsewhere):
    analyze says invalid (exit 4) naming the quantity, and shows NaN as nan, never as "-"."""
    from test_bags import _write_run_bag

    bag = tmp_path / "nan_bag"
    _write_run_bag(bag, "pid", nan_from=0.001)
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == INVALID, out
    assert doc["verdict"] == "invalid" and "non_finite" in kinds(doc) and "**Verdict: invalid**" in out
    assert "/surface/state.position: 3000 of 3001 samples not finite (first at t = 0.001 s)" in out
    assert " nan " in out and "| - |" not in out


def test_analyze_into_a_closed_pipe_keeps_the_verdict_exit_code(tmp_path):
    """`analyze BAG | true`: the reader is gone before the report is printed. Before: BrokenPipeError became
    exit 0 for an invalid bag; now the exit code is still the verdict's (4) and the files are written."""
    from test_bags import _write_run_bag

    bag = tmp_path / "nan_bag"
    _write_run_bag(bag, "pid", nan_from=0.001)
    exe = resolve_executable("bags", "analyze")
    p = subprocess.run(["bash", "-c", f'"{exe}" "{bag}" --output-dir "{tmp_path / "report"}" --no-plots | true; '
                        'exit "${PIPESTATUS[0]}"'], capture_output=True, text=True, timeout=300)
    assert p.returncode == INVALID, p.stderr
    assert "verdict invalid (exit code 4)" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert json.loads((tmp_path / "report" / "comparison.json").read_text())["verdict"] == "invalid"

def test_a_bag_whose_surface_state_stops_early_is_invalid(tmp_path):
    """A recorder that lost its match with surface_plant and ha_plant at seq 7 (seen after a 12 s SIGSTOP of
    the recorder) and kept the other nodes' topics to the end: before, analyze measured /surface/state against
    itself and found nothing short; now both topics are record_short against the furthest one."""
    from test_bags import _write_run_bag

    bag = tmp_path / "short_bag"
    _write_run_bag(bag, "pid", ends={"/surface/state": 7, "/ha/state": 7})
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == INVALID and "**Verdict: invalid**" in out, out
    assert "/surface/state ends at seq 7, /controller/state at seq 3000" in out, out
    assert "/ha/state ends at seq 7, /controller/state at seq 3000" in out, out
    assert "/eha/state ends" not in out, out


# ----------------------------------------------------------------------------------- orphans
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_signals_to_the_runner_stop_every_process(tmp_path, sig):
    """SIGINT, SIGTERM or SIGHUP mid-run: the runner stops every process it started, the recorder finalises
    the bag with the run's verdict (failed: interrupted), exit 1."""
    bag = tmp_path / "bag"
    p, log = _start_cli(tmp_path, "--scenario", "step", "--duration", "30", "--record", bag, "--out-dir", tmp_path)
    try:
        _wait_for(log, "started:", p)
        children = _children(p.pid)
        assert len(children) == 5, children
        p.send_signal(sig)
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    err = log.read_text()
    assert p.returncode == FAILED, err
    assert f"the runner got {signal.Signals(sig).name}" in err and "interrupted" in err
    assert not [c for c in children if _alive(c)]
    assert (bag / "metadata.yaml").exists()
    v = bag_verdict(bag)
    assert v["verdict"] == "failed" and "interrupted" in v["kinds"]


def _name(pid: int) -> str:
    """The executable's name (``recorder``, ``ha_plant``, ...) of a process, from its command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return str(pid)
    return Path(argv[1].decode() if len(argv) > 1 else argv[0].decode()).name


def _gone_within(pids: list[int], seconds: float) -> list[int]:
    """Those of ``pids`` still alive after up to ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end and any(_alive(c) for c in pids):
        time.sleep(0.05)
    return [c for c in pids if _alive(c)]


def test_sigkill_of_the_runner_leaves_no_process_and_a_usable_bag(tmp_path):
    """SIGKILL of the runner mid-run (before: every node kept running, the bag unfinalised): the kernel's
    parent-death signal stops every child, the recorder finalises the bag (else it is recoverable), and analyze
    says the run did not complete.

    Every child is gone within the nodes' own exit bound (TEARDOWN_LIMIT: a node whose DDS teardown hangs ends
    itself there; main's CI of 09a40bb once had a child still there 3 s after the SIGKILL). One still there after
    3 s is asked for its stacks (into its log) and named."""
    from actuation_core.ros import STACKS_SIGNAL, TEARDOWN_LIMIT

    bag = tmp_path / "bag"
    p, log = _start_cli(tmp_path, "--scenario", "step", "--duration", "30", "--record", bag, "--out-dir", tmp_path)
    left: list[int] = []
    try:
        _wait_for(log, "started:", p)
        time.sleep(1.0)
        children = _children(p.pid)
        assert len(children) == 5, children
        names = {c: _name(c) for c in children}
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        late = _gone_within(children, 3.0)
        for c in late:
            os.kill(c, STACKS_SIGNAL)  # faulthandler, at C level: where it is, in its own log
        left = _gone_within(late, TEARDOWN_LIMIT + 1.0 - 3.0)
    finally:
        if p.poll() is None:
            p.kill()
        for c in left:  # do not leave them to the next test
            os.kill(c, signal.SIGKILL)
    logs = {f.stem: f for f in tmp_path.glob("logs/*/*.log")}
    tails = {names[c]: logs[names[c]].read_text(errors="replace")[-3000:] if names[c] in logs else "(no log)"
             for c in late}
    assert not left, (f"processes of the run still alive {TEARDOWN_LIMIT + 1.0:g} s after the runner's SIGKILL: "
                      f"{[names[c] for c in left]}; their logs end:\n{tails}")
    if late:
        warnings.warn(f"left 3 to {TEARDOWN_LIMIT + 1.0:g} s after the runner's SIGKILL: {tails}", stacklevel=1)
    if not (bag / "metadata.yaml").exists():
        exe = resolve_executable("bags", "recover")
        r = subprocess.run([str(exe), str(bag)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        bag = bag.with_name(bag.name + ".recovered")
    code, doc, out = analyze(bag, tmp_path / "report")
    assert code == FAILED, out
    assert "unfinished" in kinds(doc) and "no_run_verdict" in kinds(doc)


# ----------------------------------------------------------------------------------- domains
def test_a_busy_domain_is_skipped(tmp_path):
    """A participant of another program on domain d: claim_domain sees it (UDP ports bound on this host) and
    takes the next candidate."""
    import rclpy

    busy = free_domain_id()
    sitter = subprocess.Popen([sys.executable, "-c", "import rclpy, time\nrclpy.init()\n"
                               "n = rclpy.create_node('sitter')\ntime.sleep(120)"], env=loopback_env(busy))
    try:
        end = time.monotonic() + 60
        while domain_participants(busy) == 0:
            assert sitter.poll() is None and time.monotonic() < end
            time.sleep(0.1)
        free = next(d for d in range(1, 102) if d != busy and domain_participants(d) == 0)
        domain, context, node, notes = claim_domain([busy, free])
        try:
            assert domain == free
            assert notes and f"domain {busy} busy" in notes[0]
            assert domain_participants(free) == 1  # the runner's own participant now holds it
        finally:
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    finally:
        sitter.kill()
        sitter.wait()


def test_eight_runs_in_two_parallel_streams_on_default_domains(tmp_path):
    """2 streams x 4 runs at once, each on the domain the runner picks: every run nominal, every bag whole
    and only its own (one /run/verdict, no repeated or missing seq), every run its own log folder."""
    results: dict[str, list] = {"a": [], "b": []}

    def stream(name: str) -> None:
        for i in range(4):
            bag = tmp_path / f"{name}{i}"
            p = run_cli("--scenario", "step", "--duration", "0.5", "--record", bag, "--out-dir", tmp_path / name)
            results[name].append((bag, p))

    threads = [threading.Thread(target=stream, args=(n,)) for n in results]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    domains = []
    for runs in results.values():
        for bag, p in runs:
            assert p.returncode == NOMINAL, p.stderr
            domains.append(int(p.stderr.split("ROS_DOMAIN_ID=")[1].split()[0]))
            assert bag_verdict(bag)["verdict"] == "nominal"
            code, doc, out = analyze(bag, bag.with_name(bag.name + "_report"))
            assert code == NOMINAL, out
            assert not {"record_lost", "record_out_of_sequence", "record_duplicate_stamps"} & kinds(doc)
    logs = [d for n in results for d in (tmp_path / n / "logs").iterdir()]
    assert len(logs) == 8
    print("domains taken:", domains)


@pytest.fixture(scope="module")
def shared_domain_runs(tmp_path_factory):
    """Two recorded runs given the same --domain-id, started at the same moment."""
    tmp = tmp_path_factory.mktemp("shared")
    domain = free_domain_id()
    procs = []
    for name in ("a", "b"):
        (tmp / name).mkdir()
        procs.append(_start_cli(tmp / name, "--scenario", "step", "--duration", "1", "--domain-id", domain,
                                "--record", tmp / name / "bag", "--out-dir", tmp / "out"))
    for p, _ in procs:
        try:
            p.wait(timeout=300)
        finally:
            if p.poll() is None:
                p.kill()
    return [(p.returncode, log.read_text()) for p, log in procs], tmp


def test_forced_shared_domain_is_never_nominal(shared_domain_runs):
    """Each run sees the other's lock-step traffic, so neither may end nominal or degraded; each has its own
    log folder although both started in the same second on the same domain. (Measured before the node side
    rejects foreign traffic: invalid with the recorder counting ~1000 seqs gone back per lock-step topic and
    failed with the actuators exited on the other run's messages; or both failed.)"""
    runs, tmp = shared_domain_runs
    for code, err in runs:
        assert code in (INVALID, FAILED), err
    folders = list((tmp / "out" / "logs").iterdir())
    assert len(folders) == 2 and len({f.name for f in folders}) == 2


def test_forced_shared_domain_ends_invalid(shared_domain_runs):
    """With the node side rejecting the other run's messages, both runs complete and end invalid (exit 4)."""
    runs, _ = shared_domain_runs
    assert [code for code, _ in runs] == [INVALID, INVALID], "\n\n".join(err for _, err in runs)


# --------------------------------------------------------------------------------- play, recover
def _far_off_bag(path: Path) -> None:
    """A bag of two /clock messages 600 s apart."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from bags.bagio import BagWriter
    from bags.msgdefs import full_definition, type_hash

    w = BagWriter(path)
    cid = w.add_topic("/clock", "rosgraph_msgs/msg/Clock", definition=full_definition("rosgraph_msgs/msg/Clock"),
                      type_hash=type_hash("rosgraph_msgs/msg/Clock"))
    for t in (0, 600):
        m = Clock()
        m.clock.sec = t
        w.write(cid, t * 1_000_000_000, serialize_message(m), 0)
    w.close()


def test_play_stops_soon_after_sigint_while_waiting_for_a_far_off_stamp(tmp_path):
    """Before: play slept toward the next stamp and could not be interrupted (SIGKILL after 11 min)."""
    bag = tmp_path / "far"
    _far_off_bag(bag)
    exe = resolve_executable("bags", "play")
    p = subprocess.Popen([str(exe), str(bag), "--no-priority"], env=loopback_env(free_domain_id()),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(4.0)  # it has sent the first message and sleeps toward the second, 600 s later
        assert p.poll() is None
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        p.wait(timeout=30)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    out = p.stderr.read()
    print(f"play left {took:.2f} s after SIGINT")
    assert p.returncode == 130, out
    assert "published 1 messages" in out


def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                          capture_output=True).returncode == 0


def test_recover_on_a_full_disk_leaves_nothing_behind(distributed, tmp_path):
    """recover into a 256 KiB tmpfs (the bag is megabytes): one line, exit 1, no OUT left (before: an empty
    *.recovered/ that blocked the retry); the retry with room succeeds."""
    small = tmp_path / "small"
    if not _mount_tmpfs(small, "256k"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        exe = resolve_executable("bags", "recover")
        out = small / "out"
        p = subprocess.run([str(exe), str(distributed("square", "pid")), "--output", str(out)], capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 1, p.stderr
        lines = [line for line in p.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and "No space left on device" in lines[0] and "nothing was left behind" in lines[0]
        assert not out.exists() and not any(small.iterdir())
    finally:
        subprocess.run(["umount", str(small)], check=False)
    retry = tmp_path / "retry"
    p = subprocess.run([str(exe), str(distributed("square", "pid")), "--output", str(retry)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (retry / "metadata.yaml").exists()
