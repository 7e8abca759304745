"""The external FCC interface, from separate processes that know only the documented topics.

- the scripted multi-process test: every node as its own process (resolved like ``ros2 run``),
  the example FCC emulator as a further process, checked from what the emulator received;
- a misbehaving FCC (tests/fcc_abuse.py): NaN, infinite, beyond-stroke demands and a one-sample jump,
  a wrong-typed publisher and a 10 kHz flood; every node stays up, every demand is accounted for and
  the bag stays complete.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import assert_stayed_up, assert_verdict
from sync_controller.demand import FCCDemand
from actuation_bringup.fcc_profile import ProfileError, load_profile
from actuation_bringup.runner import RunConfig, free_domain_id, loopback_env, resolve_executable, run_scenario

HERE = Path(__file__).resolve().parent
PROFILE = HERE.parent / "actuation_bringup" / "config" / "fcc_profile.yaml"


# -- pure parts ---------------------------------------------------------------------------------
def fcc(**kw) -> FCCDemand:
    return FCCDemand({f"demand.{k}": v for k, v in kw.items()})


class Feed:
    """One FCC source with its own seq counter."""

    def __init__(self, f: FCCDemand, source: str = "fcc"):
        self.f, self.source, self.seq = f, source, 0

    def __call__(self, position: float, stamp: float, now: float | None = None):
        why = self.f.offer(position, stamp, stamp if now is None else now, self.source, self.seq)
        self.seq += 1
        return why


def test_demand_validation_names_the_limit():
    f = fcc()
    send = Feed(f)
    assert send(0.01, 0.0) is None
    assert "not finite" in send(math.nan, 0.01)
    assert "not finite" in send(math.inf, 0.02)
    assert "beyond the stroke [-0.1, 0.1] m" in send(0.2, 0.03)
    assert "Demand.source is empty" in f.offer(0.01, 0.04, 0.04, "", 0)
    assert f.value == 0.01 and f.accepted == 1 and f.rejected == 4


def test_stamps_ahead_old_or_wall_clock_are_rejected_and_do_not_lock_out():
    f = fcc(stamp_tolerance=0.01)
    send = Feed(f)
    assert send(0.01, 1.0) is None
    why = send(0.02, 1001.0, now=1.01)                       # the 1000 s ahead
    assert "1e+03 s ahead" in why and "demand.stamp_tolerance = 0.01 s" in why
    assert send(0.02, 1.02, now=1.02) is None                 # in-time demands after it: accepted
    assert "older than the last accepted" in send(0.03, 1.015, now=1.03)
    assert "/clock" in send(0.03, 1.75e9, now=1.03)           # a wall-clock stamp names /clock
    assert send(0.03, 1.03 + 0.009, now=1.03) is None          # within the tolerance
    assert f.state(1.05) == "ok" and f.value == 0.03


def test_rate_limit_follows_a_persistent_jump_whatever_the_stamps():
    f = fcc(max_rate=0.1)
    send = Feed(f)
    assert send(0.0, 0.0) is None
    f.step(0.0)
    out = []
    for k in range(1, 1001):                                  # 1 kHz control steps over 1 s
        t = k * 1e-3
        assert send(0.06, t) is None                          # full jumps, every step
        out.append(f.step(t))
    rates = np.diff([0.0] + out) / 1e-3
    assert np.max(rates) == pytest.approx(0.1)                # followed at demand.max_rate
    assert out[599 - 1] == pytest.approx(0.0599, abs=1e-9) and out[-1] == 0.06
    # stamps far apart change nothing: the limit is on the controller's time of the steps
    g = fcc(max_rate=5.0)
    s2 = Feed(g)
    assert s2(-0.1, 0.0) is None
    g.step(0.0)
    jumps = 0
    for k in range(1, 99):
        why = s2(0.1 if k % 2 else -0.1, k * 1000.0, now=k * 1e-3)
        jumps += why is None
        g.step(k * 1e-3)
    assert jumps == 0                                         # every stamp is far ahead: rejected
    assert g.output == -0.1


def test_second_sender_rejected_until_the_first_is_silent():
    f = fcc(timeout=0.1)
    a, b = Feed(f, "fcc_a"), Feed(f, "fcc_b")
    assert a(0.01, 0.0) is None
    why = b(0.02, 0.01)
    assert "'fcc_b' rejected: 'fcc_a' is the FCC in control" in why
    assert a(0.01, 0.05) is None and b(0.02, 0.06) is not None
    assert f.rejected_sender == "fcc_b" and f.sender == "fcc_a"
    events = f.pop_events()
    assert [e[:2] for e in events] == [("fcc_sender", "INFO"), ("fcc_sender_rejected", "DEGRADED")]
    assert b(0.02, 0.16) is None                              # fcc_a silent 0.11 s > demand.timeout
    assert f.sender == "fcc_b" and f.value == 0.02
    assert "takes over from 'fcc_a'" in f.pop_events()[0][2]
    assert "'fcc_a' rejected" in a(0.01, 0.17)


def test_a_sender_inventing_names_costs_no_memory_or_event_per_name():
    """A process that sends every demand under a new source name, while the FCC is in control."""
    from sync_controller.demand import MAX_SENDERS

    f = fcc()
    good = Feed(f, "fcc")
    assert good(0.01, 0.001) is None
    f.pop_events()
    for i in range(10 * MAX_SENDERS):
        assert "'fcc' is the FCC in control" in f.offer(0.05, 0.001 + i * 1e-6, 0.002, f"intruder-{i}", 0)
        if i % 50 == 0:
            assert good(0.01, 0.002 + i * 1e-6, 0.002) is None
    events = [e for e in f.pop_events() if e[0] == "fcc_sender_rejected"]
    assert len(events) == MAX_SENDERS + 1 and "more than 32 other senders" in events[-1][2], events[-2:]
    assert len(f._seqs) <= MAX_SENDERS and "fcc" in f._seqs  # noqa: SLF001 - the bound is the point
    assert f.sender == "fcc" and f.value == 0.01 and f.rejected == 10 * MAX_SENDERS


def test_seq_gaps_are_counted_lost_and_repeats_rejected():
    f = fcc()
    assert f.offer(0.0, 0.001, 0.001, "fcc", 10) is None      # counted from the first one received
    assert f.offer(0.0, 0.002, 0.002, "fcc", 11) is None
    assert f.offer(0.0, 0.003, 0.003, "fcc", 15) is None      # 12, 13, 14 lost
    assert "not above its last seq 15" in f.offer(0.0, 0.004, 0.004, "fcc", 15)
    assert f.offer(math.nan, 0.005, 0.005, "fcc", 16) is not None   # rejected: received, not lost
    assert f.offer(0.0, 0.006, 0.006, "fcc", 17) is None
    assert (f.accepted, f.rejected, f.lost) == (4, 2, 3)
    assert f.offer(0.0, 0.5, 0.5, "fcc", 0) is None            # silent past demand.timeout: a restart
    assert f.lost == 3


def test_hold_then_safe_ramp_and_ramped_recovery():
    f = fcc(timeout=0.1, safe_timeout=0.5, safe_position=0.0, safe_rate=0.05, max_rate=0.1)
    send = Feed(f)
    assert f.state(0.0) == "waiting" and f.step(0.0) == 0.0
    t, out = 0.0, {}
    for k in range(1, 4001):
        t = k * 1e-3
        if t <= 1.0 or t >= 2.5:
            assert send(0.02 if t <= 1.0 else 0.06, t) is None
        out[k] = (f.state(t), f.step(t))
    assert out[1000] == ("ok", pytest.approx(0.02))
    assert out[1150][0] == "hold" and out[1150][1] == pytest.approx(0.02)
    assert out[1501] == ("safe", pytest.approx(0.02 - 0.05e-3))  # the ramp starts
    assert out[1700][1] == pytest.approx(0.02 - 0.05 * 0.2)      # at demand.safe_rate
    assert out[2000][1] == 0.0
    assert out[2500][0] == "ok"
    assert out[3000][1] == pytest.approx(0.05 * 0.501)           # back at demand.safe_rate, not max_rate
    assert out[3700][1] == 0.06
    f.offer(0.0, 4.0, 4.0, "fcc", send.seq)                      # captured: max_rate again
    f.step(4.001)
    assert f.output == pytest.approx(0.06 - 0.1e-3)


def test_a_new_runs_first_demand_survives_the_reset():
    """The FCC answers the new run's first sample; its demand may reach the controller before that sample."""
    f = fcc(lockstep=True)
    send = Feed(f)
    for k in range(3):                                        # the end of a previous run
        send(0.01, 5.0 + k * 1e-3)
        f.step(5.0 + k * 1e-3)
    send(0.01, 5.003)                                         # after the last step: gone with the old run
    send(0.02, 0.0, now=5.004)                                # the new run's first demand, early
    f.reset()
    assert f.has_demand_for(0.0) and f.value == 0.02 and f.sender == "fcc" and f.sender_seq == 4
    assert (f.accepted, f.rejected, f.lost) == (1, 0, 0)
    assert send(0.02, 0.001) is None and f.lost == 0


def test_lockstep_waits_for_the_demand_of_each_step():
    f = fcc(lockstep=True)
    send = Feed(f)
    assert not f.has_demand_for(0.0)
    assert send(0.0, 0.0) is None and f.has_demand_for(0.0) and not f.has_demand_for(0.001)
    assert send(math.nan, 0.001) is not None and f.has_demand_for(0.001)   # answered, though rejected
    assert "demand.lockstep_timeout" in f.lockstep_missed(0.002)
    assert f.state(0.002) == "hold" and f.has_demand_for(0.003)            # no more waiting
    assert not f.lockstep_resumed(0.003)
    assert send(0.0, 0.004) is None and f.lockstep_resumed(0.004) and f.state(0.004) == "ok"
    assert f.lockstep_misses == 1


def test_profile_file_errors_name_the_segment(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("segments:\n  - {type: step, duration: 1}\n")
    with pytest.raises(ProfileError, match="segment 1: 'position' is missing"):
        load_profile(p)
    prof = load_profile(PROFILE)
    assert prof(0.1) == 0.0 and prof(0.5) == 0.02 and prof(2.0) == pytest.approx(0.005)
    # numbers written as in parameter files: 1e3 is a number (PyYAML's YAML 1.1 read it as the string '1e3',
    # refused as "not a finite number")
    p.write_text("rate: 1e3\nsegments:\n  - {type: step, position: 2e-2, duration: 1}\n")
    prof = load_profile(p)
    assert prof.rate == 1000.0 and prof(0.5) == 0.02


# -- processes ----------------------------------------------------------------------------------
@pytest.mark.parametrize("param, words", [("start_delay:=-1.0", ["start_delay", ">= 0 s"]),
                                         ("start_delay:=-1", ["start_delay", "= -1.0", ">= 0 s"]),  # an int: as meant
                                         ("profile:=/no/such/profile.yaml", ["profile", "/no/such/profile.yaml"]),
                                         # before: rclpy's InvalidParameterTypeException traceback, exit 1
                                         ("lockstep:=maybe", ["'lockstep'", "expecting type 'BOOL'"]),
                                         ("wait_for_controller:=nan", ["'wait_for_controller'", "'BOOL'"])])
def test_fcc_emulator_refuses_bad_parameters(param, words):
    exe = resolve_executable("actuation_bringup", "fcc_emulator")
    res = subprocess.run([str(exe), "--ros-args", "-p", param], env=loopback_env(free_domain_id()),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr + res.stdout
    assert all(w in res.stderr + res.stdout for w in words), res.stderr + res.stdout
    assert "Traceback" not in res.stderr + res.stdout, res.stderr


def test_scripted_run_with_the_fcc_emulator(tmp_path):
    """Nodes + FCC emulator as separate processes; closed-loop checked from the emulator's view."""
    domain = free_domain_id()
    summary = tmp_path / "fcc_summary.json"
    exe = resolve_executable("actuation_bringup", "fcc_emulator")
    log = open(tmp_path / "fcc.log", "wb")
    emu = subprocess.Popen([str(exe), "--ros-args", "-p", "use_sim_time:=true", "-p", f"profile:={PROFILE}",
                            "-p", f"summary:={summary}"], env=loopback_env(domain), stdout=log,
                           stderr=subprocess.STDOUT)
    try:
        # 7 s for the 5 s profile: it starts once the controller has taken the first demand
        res = run_scenario(RunConfig(scenario="step", duration=7.0, pacing="realtime", domain_id=domain,
                                     out_dir=tmp_path, quiet=True,
                                     extra={"sync_controller": {"demand.source": "topic"}}))
        assert not res.unexpected("nominal", allow=("realtime_lag",)), res.text()  # realtime, loaded machine
        emu.wait(timeout=30)
    finally:
        if emu.poll() is None:
            emu.kill()
        log.close()
    assert emu.returncode == 0, (tmp_path / "fcc.log").read_text()
    s = json.loads(summary.read_text())
    # what the FCC received: every surface sample of the profile, its demands accepted, bounded behaviour
    assert s["samples"] >= 5000
    assert 0.0 <= s["profile_start_s"] < 2.0
    assert s["demands_sent"] >= 500
    assert s["demands_rejected"] == 0
    # PID baseline on the profile, its 20 mm step ramped at demand.max_rate = 0.1 m/s: the monolithic reference
    # of this profile gives 768 N peak and 360 N rms; here the demands arrive with the emulator's jitter
    assert 500.0 < s["force_fighting_max_N"] < 1500.0
    assert s["force_fighting_rms_N"] < 600.0
    # PI loops with a 0.2 s time constant: the 20 mm step is the largest error. The rms follows the emulator's
    # timing (free-running, wall clock): under 0.006 m in earlier suites, 0.0064 m with two test suites beside it
    assert s["tracking_error_max_m"] < 0.021
    assert s["tracking_error_rms_m"] < 0.0075


def test_misbehaving_fcc_is_rejected_and_nothing_is_lost(tmp_path):
    from bags.traces import load_trace

    domain = free_domain_id()
    out = tmp_path / "abuse.json"
    log = open(tmp_path / "abuse.log", "wb")
    abuser = subprocess.Popen([sys.executable, str(HERE / "fcc_abuse.py"), str(out)], env=loopback_env(domain),
                              stdout=log, stderr=subprocess.STDOUT)
    bag = tmp_path / "bag"
    try:
        res = run_scenario(RunConfig(scenario="step", duration=6.0, pacing="realtime", domain_id=domain,
                                     out_dir=tmp_path, quiet=True, record=bag,
                                     extra={"sync_controller": {"demand.source": "topic"}}))
        abuser.wait(timeout=60)
    finally:
        if abuser.poll() is None:
            abuser.kill()
        log.close()
    # every node stayed up; the wrong-typed publisher is DEGRADED, and so is SAFE if the step at 6 s comes 1 s after
    # its last accepted demand
    assert_verdict(res, must=("fcc_wrong_type",), may=("fcc_state", "realtime_lag"))
    assert_stayed_up(res)
    report = json.loads(out.read_text())
    assert sorted(report["bad_sent"]) == ["inf", "jump", "nan", "stroke"]
    assert report["sent"]["flood"] == 20000         # at 10 kHz of wall-clock time
    reasons = {s["last"] for s in report["statuses"]}
    assert any("not finite" in r for r in reasons)
    assert any("beyond the stroke" in r for r in reasons)
    assert any("another message type" in r for r in reasons)
    last = report["statuses"][-1]
    # NaN, inf, stroke (and "older" stamps where the flood's stamps ran ahead of the 100 Hz stream's); the
    # wrong type is reported, not a demand
    assert last["rejected"] >= 3
    # every demand is accepted, rejected or counted lost (the flood overflows its depth-10 writer)
    assert last["accepted"] + last["rejected"] + last["lost"] == report["total"]
    # the demand in use was never a rejected one, and every change was rate limited: the one-sample jump
    # to -50 mm moved it at demand.max_rate until the next valid demand, then back to 10 mm
    tr = load_trace(bag)
    d = tr["demand"]
    assert np.max(d) == pytest.approx(0.01) and -0.05 < np.min(d) < 0.01
    assert np.max(np.abs(np.diff(d))) <= 0.1e-3 * (1 + 1e-9)
    assert d[np.searchsorted(tr["t"], 5.0)] == pytest.approx(0.01)   # its last demand (then silent: SAFE at 6 s)
    assert np.all(np.isfinite(tr["surface_position"]))
    # nothing recorded was lost: every sample of the run is in the bag
    assert tr["t"].size == 6001
    import yaml

    topics = yaml.safe_load((bag / "recording_summary.yaml").read_text())["topics"]
    # the flood is in the bag too, and what its depth-10 writer dropped before the recorder took it is counted
    # missing by seq, never silently gone (how much it drops depends on the load: 6005 of 20504 in a run of 28 s
    # of wall time, 11607 in one of 53 s in the full suite)
    fd = topics["/fcc/demand"]
    assert fd["first_seq"] == 0 and fd["last_seq"] == report["total"] - 1 and fd["out_of_order"] == 0, fd
    assert fd["count"] + fd["missing"] == report["total"], fd
    assert fd["count"] > report["total"] - report["sent"]["flood"], fd
    for name in ("/ha/state", "/eha/state", "/surface/state", "/actuators/command", "/controller/state"):
        assert topics[name]["count"] == 6001 and topics[name]["missing"] == 0, (name, topics[name])


def test_sensor_path_faults():
    from sync_controller.faults import InputFault, Sample, Watchdog

    def fault(kind, **kw):
        v = {"fault.input.topic": "/eha/state", "fault.input.kind": kind, "fault.input.start": 0.01}
        v.update({f"fault.input.{k}": x for k, x in kw.items()})
        return InputFault(v)

    samples = [Sample(t=k * 1e-3, position=k * 1e-4, velocity=0.1) for k in range(40)]
    delay = fault("delay", delay=0.005)
    got = [delay.apply("eha", s) for s in samples]
    assert got[5].position == samples[5].position          # before the start: untouched
    assert got[30].position == samples[25].position and got[30].t == samples[30].t
    assert delay.apply("ha", samples[30]) is samples[30]   # other topics untouched
    freeze = fault("freeze")
    got = [freeze.apply("eha", s) for s in samples]
    assert {g.position for g in got[10:]} == {samples[10].position}
    bias = fault("bias", bias=0.002)
    assert bias.apply("eha", samples[20]).position == pytest.approx(samples[20].position + 0.002)
    noise = fault("noise", noise=1e-3, seed=3)
    err = np.array([noise.apply("eha", s).position - s.position for s in samples[10:]] * 1)
    assert 0.3e-3 < np.std(err) < 2e-3
    again = fault("noise", noise=1e-3, seed=3)
    assert [again.apply("eha", s).position for s in samples[10:]] == [s.position + e for s, e in
                                                                       zip(samples[10:], err)]
    drop = fault("drop", probability=0.5, seed=1)
    lost = sum(drop.apply("eha", s) is None for s in samples[10:] * 20)
    assert 250 < lost < 350
    w = Watchdog({"watchdog.periods": 5})
    assert not any(w.update("ha", False) for _ in range(5))
    assert w.update("ha", False)
    assert not w.update("ha", True)
