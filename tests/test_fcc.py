"""The external FCC interface, from separate processes that know only the documented topics.

- the scripted multi-process test: every node as its own process (resolved like ``ros2 run``),
  the example FCC emulator as a further process, checked from what the emulator received;
- a misbehaving FCC (tests/fcc_abuse.py): NaN, infinite, beyond-stroke and beyond-rate demands,
  a wrong-typed publisher and a 10 kHz flood; every node stays up and the bag stays complete.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sync_controller.demand import FCCDemand
from sync_controller.fcc_profile import ProfileError, load_profile
from sync_controller.runner import RunConfig, free_domain_id, loopback_env, resolve_executable, run_scenario

HERE = Path(__file__).resolve().parent
PROFILE = HERE.parent / "sync_controller" / "config" / "fcc_profile.yaml"


# -- pure parts ---------------------------------------------------------------------------------
def fcc(**kw) -> FCCDemand:
    return FCCDemand({f"demand.{k}": v for k, v in kw.items()})


def test_demand_validation_names_the_limit():
    f = fcc()
    assert f.offer(0.01, 0.0, 0.0) is None
    assert "not finite" in f.offer(math.nan, 0.01, 0.01)
    assert "not finite" in f.offer(math.inf, 0.02, 0.02)
    assert "beyond the stroke [-0.1, 0.1] m" in f.offer(0.2, 0.03, 0.03)
    assert "demand.max_rate = 5 m/s" in f.offer(-0.05, 0.005, 0.005)  # 60 mm in 5 ms: 12 m/s
    assert f.value == 0.01 and f.accepted == 1 and f.rejected == 4


def test_rate_is_measured_between_accepted_demands():
    f = fcc(max_rate=1.0)
    assert f.offer(0.0, 1.0, 1.0) is None
    assert f.offer(0.009, 1.01, 1.01) is None        # 0.9 m/s
    assert f.offer(0.03, 1.02, 1.02) is not None      # 2.1 m/s
    assert f.offer(0.03, 1.05, 1.05) is None          # 0.53 m/s from the last accepted one


def test_fcc_deadline_hold_then_safe_state():
    f = fcc(timeout=0.1, safe_timeout=0.5, safe_position=0.0)
    assert f.state(0.0) == "waiting" and f.demand(0.0) == 0.0
    f.offer(0.02, 1.0, 1.0)
    assert f.state(1.05) == "ok" and f.demand(1.05) == 0.02
    assert f.state(1.2) == "hold" and f.demand(1.2) == 0.02
    assert f.state(1.6) == "safe" and f.demand(1.6) == 0.0
    f.offer(0.02, 1.7, 1.7)
    assert f.state(1.7) == "ok"


def test_profile_file_errors_name_the_segment(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("segments:\n  - {type: step, duration: 1}\n")
    with pytest.raises(ProfileError, match="segment 1: 'position' is missing"):
        load_profile(p)
    prof = load_profile(PROFILE)
    assert prof(0.1) == 0.0 and prof(0.5) == 0.02 and prof(2.0) == pytest.approx(0.005)


# -- processes ----------------------------------------------------------------------------------
@pytest.mark.parametrize("param, words", [("start_delay:=-1.0", ["start_delay", ">= 0 s"]),
                                         ("profile:=/no/such/profile.yaml", ["profile", "/no/such/profile.yaml"])])
def test_fcc_emulator_refuses_bad_parameters(param, words):
    exe = resolve_executable("sync_controller", "fcc_emulator")
    res = subprocess.run([str(exe), "--ros-args", "-p", param], env=loopback_env(free_domain_id()),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    assert all(w in res.stderr + res.stdout for w in words), res.stderr + res.stdout


def test_scripted_run_with_the_fcc_emulator(tmp_path):
    """Nodes + FCC emulator as separate processes; closed-loop checked from the emulator's view."""
    domain = free_domain_id()
    summary = tmp_path / "fcc_summary.json"
    exe = resolve_executable("sync_controller", "fcc_emulator")
    log = open(tmp_path / "fcc.log", "wb")
    emu = subprocess.Popen([str(exe), "--ros-args", "-p", "use_sim_time:=true", "-p", f"profile:={PROFILE}",
                            "-p", f"summary:={summary}"], env=loopback_env(domain), stdout=log,
                           stderr=subprocess.STDOUT)
    try:
        # 7 s for the 5 s profile: it starts once the controller has taken the first demand
        res = run_scenario(RunConfig(scenario="step", duration=7.0, pacing="realtime", domain_id=domain,
                                     out_dir=tmp_path, quiet=True,
                                     extra={"sync_controller": {"demand.source": "topic"}}))
        assert not res.unexpected("nominal", allow=("deadline_missed",)), res.text()  # realtime, loaded machine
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
    # PID baseline on a 20 mm step: initial force fighting about 2/3 of the 30 mm step's 8.3 kN
    assert 3000.0 < s["force_fighting_max_N"] < 7000.0
    assert s["force_fighting_rms_N"] < 1000.0
    # PI loops with a 0.2 s time constant: the 20 mm step is the largest error
    assert s["tracking_error_max_m"] < 0.021
    assert s["tracking_error_rms_m"] < 0.006


def test_misbehaving_fcc_is_rejected_and_nothing_is_lost(tmp_path):
    from bags.traces import load_trace

    domain = free_domain_id()
    out = tmp_path / "abuse.json"
    log = open(tmp_path / "abuse.log", "wb")
    abuser = subprocess.Popen([sys.executable, str(HERE / "fcc_abuse.py"), str(out)], env=loopback_env(domain),
                              stdout=log, stderr=subprocess.STDOUT)
    bag = tmp_path / "bag"
    try:
        res = run_scenario(RunConfig(scenario="step", duration=5.5, pacing="realtime", domain_id=domain,
                                     out_dir=tmp_path, quiet=True, record=bag,
                                     extra={"sync_controller": {"demand.source": "topic"}}))
        abuser.wait(timeout=60)
    finally:
        if abuser.poll() is None:
            abuser.kill()
        log.close()
    assert not res.unexpected("nominal", allow=("deadline_missed",)), res.text()  # every node stayed up
    assert all(code == 0 for code in res.exit_codes.values()), res.exit_codes
    report = json.loads(out.read_text())
    assert sorted(report["bad_sent"]) == ["inf", "nan", "rate", "stroke"]
    assert report["sent"]["flood"] > 10000          # about 10 kHz for 2 s of simulated time
    reasons = {s["last"] for s in report["statuses"]}
    assert any("not finite" in r for r in reasons)
    assert any("beyond the stroke" in r for r in reasons)
    assert any("demand.max_rate" in r for r in reasons)
    assert any("another message type" in r for r in reasons)
    last = report["statuses"][-1]
    assert last["rejected"] >= 5
    # the demand in use was never one of the bad ones
    tr = load_trace(bag)
    used = np.unique(np.round(tr["demand"], 12))
    assert set(used) <= {0.0, 0.01}, used
    assert np.all(np.isfinite(tr["surface_position"]))
    # nothing recorded was lost: every sample of the run is in the bag
    assert tr["t"].size == 5501
    import yaml

    topics = yaml.safe_load((bag / "recording_summary.yaml").read_text())["topics"]
    assert topics["/fcc/demand"]["count"] > 10000   # the flood is in the bag too
    for name in ("/ha/state", "/eha/state", "/surface/state", "/actuators/command", "/controller/state"):
        assert topics[name]["count"] == 5501 and topics[name]["missing"] == 0, (name, topics[name])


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
