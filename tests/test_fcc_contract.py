"""The FCC contract off the nominal path (issue 10), through real processes and topics.

Every FCC here is its own process (tests/fcc_client.py) that knows only the documented interface;
the system runs as in production (every node its own process, recorded to a bag). Checked from
what the FCC saw on /controller/status and from the bag:

- stamps: a demand stamped 1000 s ahead, a wall-clock stamp, an old stamp and 98 full-stroke jumps
  stamped 1000 s apart are rejected with their reason, and the FCC is never locked out;
- senders: a second FCC is rejected and reported while the first is in control, and takes over once
  the first has been silent (SAFE in between, ramped);
- loss: 2000 demands in one second, every one accepted, rejected or counted lost, and in the bag;
- ramps: SAFE entry and exit and a persistent jump (lock-step FCC: deterministic) follow
  demand.safe_rate and demand.max_rate, equal the monolithic reference's FCC path, and keep e_f
  within the documented bounds;
- health: the alive flags never flap (sim-time watchdog only).
"""
from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from bags.traces import load_trace, read_columns
from sync_controller.demand import FCC_SPECS
from conftest import assert_verdict
from actuation_bringup.runner import RunConfig, free_domain_id, loopback_env, resolve_executable, run_scenario

HERE = Path(__file__).resolve().parent
DEFAULTS = {s.name: s.default for s in FCC_SPECS}
MAX_RATE, SAFE_RATE = DEFAULTS["demand.max_rate"], DEFAULTS["demand.safe_rate"]
OK, HOLD, SAFE = 2, 3, 4


def run_with_fccs(tmp_path: Path, clients: list[list[str]], duration: float, pacing: str = "realtime",
                  controller: dict | None = None, scripts: list[Path] = (), must: tuple[str, ...] = ()):
    """Run the step scenario (no load) with the controller on /fcc/demand, the given FCC clients
    (tests/fcc_client.py arguments) and further FCC scripts (stopped with SIGINT after the run).

    The run's verdict: nominal but for the /faults events of the kinds ``must`` (all of them there; a realtime
    run on this loaded machine may also be degraded by a lag past ``sim.max_lag``: ``realtime_lag``)."""
    domain = free_domain_id()
    procs = []
    bag = tmp_path / "bag"
    argvs = [[sys.executable, str(HERE / "fcc_client.py"), mode, str(tmp_path / f"fcc{i}.json"), *args]
             for i, (mode, *args) in enumerate(clients)] + [[sys.executable, str(s)] for s in scripts]
    try:
        for i, argv in enumerate(argvs):
            log = open(tmp_path / f"fcc{i}.log", "wb")
            procs.append((subprocess.Popen(argv, env=loopback_env(domain), stdout=log, stderr=subprocess.STDOUT),
                          log))
        res = run_scenario(RunConfig(scenario="step", duration=duration, pacing=pacing, domain_id=domain,
                                     out_dir=tmp_path, quiet=True, record=bag,
                                     extra={"sync_controller": {"demand.source": "topic", **(controller or {})}}))
        for i, (p, _) in enumerate(procs):
            if i >= len(clients):
                p.send_signal(signal.SIGINT)
            p.wait(timeout=60)
    finally:
        for p, log in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
            log.close()
    assert_verdict(res, must=must, may=("realtime_lag",) if pacing == "realtime" else ())
    for i, (p, _) in enumerate(procs):
        assert p.returncode == 0, (tmp_path / f"fcc{i}.log").read_text()
    reports = [json.loads((tmp_path / f"fcc{i}.json").read_text()) for i in range(len(clients))]
    faults = read_columns(bag, {"/controller/state": ["demand"]}, "the test", decode=["/faults", "/controller/status"])
    events = [(int(t) * 1e-9, m) for t, m in zip(faults["/faults"]["t_ns"], faults["/faults"]["messages"])] \
        if "/faults" in faults else []
    if not clients:  # what the controller reported, from the bag
        reports = [[m for m in faults.get("/controller/status", {"messages": []})["messages"]]]
    return res, reports, load_trace(bag), events, bag


def assert_healthy(statuses: list[dict]) -> None:
    """No actuator was lost in these runs: the alive flags (sim-time watchdog) never went False."""
    assert statuses, "no /controller/status received"
    assert all(s["ha_alive"] and s["eha_alive"] for s in statuses), \
        [s for s in statuses if not (s["ha_alive"] and s["eha_alive"])][:3]


def slopes(tr) -> np.ndarray:
    return np.abs(np.diff(tr["demand"])) / np.diff(tr["t"])


def test_bad_stamps_are_rejected_with_their_reason_and_never_lock_out(tmp_path):
    # lock-step: on this loaded machine a free-running FCC process lags by more than demand.timeout (0.1 s of
    # simulated time) now and then, and HOLD says so; waiting for it keeps the run independent of the load
    res, (rep,), tr, events, _ = run_with_fccs(tmp_path, [["stamps", "--lockstep", "--windows", "0-1.5"]],
                                               duration=3.0, pacing="fast", controller={"demand.lockstep": True},
                                               must=("fcc_state", "fcc_lockstep_miss"))   # SAFE, the miss: DEGRADED
    st = rep["statuses"]
    reasons = {s["last"] for s in st}
    assert any("1e+03 s ahead" in r and "demand.stamp_tolerance" in r for r in reasons), reasons
    assert any("wall-clock time" in r and "/clock" in r for r in reasons), reasons
    assert any("older than the last accepted" in r for r in reasons), reasons
    last = st[-1]
    # 3 single bad stamps + 98 jumps stamped 1000 s apart: all rejected, every other demand accepted
    assert last["rejected"] == 3 + 98
    assert last["accepted"] + last["rejected"] + last["lost"] == rep["sent"]
    assert last["source"] == "fcc_stamps"
    # the demand in use never took a bad one: 0 -> 10 mm at demand.max_rate, then 10 mm to the end
    assert np.max(tr["demand"]) == pytest.approx(0.01) and np.min(tr["demand"]) >= 0.0
    assert np.max(slopes(tr)) <= MAX_RATE * (1 + 1e-9)
    assert tr["demand"][np.searchsorted(tr["t"], 1.5)] == pytest.approx(0.01)
    # the FCC was never held nor sent to SAFE while it sent; silent after its stream (to 1.499 s): the step at
    # 1.5 s goes on without it after demand.lockstep_timeout (HOLD), SAFE 1 s after its last demand
    changes = [(round(t, 6), m.detail) for t, m in events if m.kind == "fcc_state"]
    assert [c[1].split(" at ")[0] for c in changes] == ["FCC demand state waiting -> ok", "FCC demand state ok -> hold",
                                                        "FCC demand state hold -> safe"], changes
    assert [c[0] for c in changes] == [0.0, 1.5, 2.5]
    assert [round(t, 6) for t, m in events if m.kind == "fcc_lockstep_miss"] == [1.5]
    assert_healthy(st)


def test_a_second_sender_is_rejected_and_reported_until_the_first_is_silent(tmp_path):
    # fcc_a holds 10 mm up to 2 s; fcc_b sends 30 mm over 1.0-1.5 s (rejected), then from 3.5 s: fcc_a is
    # silent from 2 s (HOLD at 2.1 s, SAFE at 3.0 s), so fcc_b takes over and the demand ramps back
    # (lock-step, for the same reason as above: fcc_a's silence is then its own, never the machine's load)
    res, (a, b), tr, events, bag = run_with_fccs(tmp_path, [
        ["sender", "--lockstep", "--source", "fcc_a", "--position", "0.01", "--windows", "0-2.0"],
        ["sender", "--lockstep", "--source", "fcc_b", "--position", "0.03", "--windows", "1.0-1.5,3.5-inf"]],
        duration=6.0, pacing="fast", controller={"demand.lockstep": True},
        must=("fcc_sender_rejected", "fcc_state", "fcc_lockstep_miss"))   # DEGRADED: fcc_b, SAFE, the step at 2 s
    seen = a["statuses"] + b["statuses"]
    rejected = [s for s in seen if s["rejected_source"] == "fcc_b" and s["source"] == "fcc_a"]
    assert rejected and any("'fcc_b' rejected: 'fcc_a' is the FCC in control" in s["last"] for s in rejected)
    kinds = [(m.kind, m.severity, m.detail) for _, m in events]
    assert any(k == "fcc_sender_rejected" and sev == 1 and "fcc_b" in d for k, sev, d in kinds), kinds
    assert any(k == "fcc_state" and sev == 1 and "-> safe" in d for k, sev, d in kinds), kinds
    assert any(k == "fcc_sender" and sev == 0 and "'fcc_b' takes over from 'fcc_a'" in d for k, sev, d in kinds)
    log = next(tmp_path.glob("logs/*/sync_controller.log")).read_text()
    assert "'fcc_b' rejected" in log
    t, d = tr["t"], tr["demand"]
    assert np.max(d[t < 3.5]) == pytest.approx(0.01)          # fcc_b's 30 mm never used before it took over
    assert d[-1] == pytest.approx(0.03)
    safe = (t > 3.0) & (t < 3.5)
    assert np.min(d[safe]) == 0.0                             # SAFE: ramped down to 0 ...
    assert np.max(slopes(tr)[(t[1:] > 2.9) & (t[1:] < 6.0)]) <= SAFE_RATE * (1 + 1e-9)   # ... and back
    assert_healthy(seen)


def test_2000_demands_in_one_second_are_all_accounted_for(tmp_path):
    res, (rep,), tr, _, bag = run_with_fccs(tmp_path, [["burst", "--windows", "0.5-3.0", "--count", "2000"]],
                                            duration=5.0, must=("fcc_state",))   # SAFE after the burst
    last = rep["statuses"][-1]
    # every tenth demand of the burst is NaN: rejected with its reason; none lost, none unaccounted for
    assert last["rejected"] == 200 and "not finite" in last["last"]
    assert last["lost"] == 0
    assert last["accepted"] + last["rejected"] + last["lost"] == rep["sent"]
    summary = yaml.safe_load((bag / "recording_summary.yaml").read_text())["topics"]["/fcc/demand"]
    assert summary["count"] == rep["sent"] and summary["missing"] == 0, summary
    assert_healthy(rep["statuses"])


SCHEDULE = "0:0.02,2:nan,4:0.06,6:-0.04"   # the lock-step FCC: 20 mm, 2 s of NaN, 60 mm, a jump to -40 mm
#: e_f bounds [N] of the documented ramps (docs/fcc_response.md; the monolithic reference gives
#: 715, 1242 and 2436 N with the PID)
EF_BOUNDS = {"safe_entry": 800.0, "safe_exit": 1400.0, "jump": 2700.0}


def schedule_value(t: float) -> float:
    return [float(x) for a, x in (i.split(":") for i in SCHEDULE.split(",")) if float(a) <= t + 1e-12][-1]


def test_safe_entry_exit_and_a_persistent_jump_follow_the_rate_limits(tmp_path):
    from actuation_bringup.monolithic import System, simulate

    res, (rep,), tr, events, _ = run_with_fccs(tmp_path, [["sender", "--lockstep", "--schedule", SCHEDULE]],
                                               duration=8.0, pacing="fast", controller={"demand.lockstep": True},
                                               must=("fcc_state",))   # SAFE: DEGRADED
    t, d = tr["t"], tr["demand"]
    ef = tr["ha_force"] - tr["eha_force"]
    rate = slopes(tr)

    def at(x: float) -> float:
        return d[np.argmin(np.abs(t - x))]

    # SAFE at 3.0 s (last valid demand at 1.999 s + demand.safe_timeout): 20 mm -> 0 at safe_rate (0.4 s)
    assert at(2.999) == pytest.approx(0.02) and at(3.0) < 0.02
    assert at(3.2) == pytest.approx(0.02 - SAFE_RATE * 0.201, abs=1e-9)
    assert at(3.5) == 0.0
    # valid demands again at 4 s: 0 -> 60 mm at safe_rate (1.2 s), then a 100 mm jump at max_rate (1 s)
    assert at(4.6) == pytest.approx(SAFE_RATE * 0.601, abs=1e-9)
    assert at(5.3) == pytest.approx(0.06)
    assert at(6.5) == pytest.approx(0.06 - MAX_RATE * 0.501, abs=1e-9)
    assert d[-1] == pytest.approx(-0.04)
    windows = {"safe_entry": (2.5, 4.0, SAFE_RATE), "safe_exit": (4.0, 6.0, SAFE_RATE), "jump": (6.0, 8.0, MAX_RATE)}
    for name, (lo, hi, limit) in windows.items():
        inside = (t >= lo) & (t < hi)
        assert np.max(rate[inside[1:]]) <= limit * (1 + 1e-9), name
        assert np.max(np.abs(ef[inside])) < EF_BOUNDS[name], (name, np.max(np.abs(ef[inside])))
    # deterministic: the same demand path as the monolithic reference (the nodes' coupling in one process)
    demands = [(k * 1e-3, schedule_value(k * 1e-3)) for k in range(8001)]
    ref = simulate(System.from_file(None, "step", overrides={"sync_controller": {"demand.source": "topic"}}),
                   "pid", duration=8.0, demands=demands, coupling="interface")
    assert np.max(np.abs(d - ref["demand"])) == 0.0, np.flatnonzero(d != ref["demand"])[:5]
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 1e-12
    assert np.max(np.abs(ef - ref["force_fighting"])) < 1e-6
    kinds = [(m.kind, m.severity) for _, m in events]
    assert ("fcc_state", 1) in kinds                          # SAFE is DEGRADED
    assert ("fcc_lockstep_miss", 1) not in kinds              # the FCC answered every step
    last = rep["statuses"][-1]
    assert last["lockstep_misses"] == 0 and last["rejected"] == 2000    # the NaN seconds
    assert_healthy(rep["statuses"])


def test_lockstep_fcc_runs_are_identical_and_never_hold(tmp_path):
    """demand.lockstep: the README's command (the example emulator, fast pacing), twice: identical bags, equal to
    the monolithic reference fed the emulator's demands; no HOLD on this loaded machine (the controller waits)."""
    from actuation_bringup.fcc_profile import load_profile
    from actuation_bringup.monolithic import System, simulate
    from test_determinism import WALL_CLOCK_TOPICS, contents

    root = HERE.parent
    line = next(x for x in (root / "README.md").read_text().splitlines() if "demand.lockstep=true --record" in x)
    argv = line.split()
    assert argv[0] == ".venv/lib/actuation_bringup/run" and argv[-2] == "--record"
    profile = root / argv[argv.index("--fcc-profile") + 1]
    duration = float(argv[argv.index("--duration") + 1])
    bags, traces = [], []
    for i in range(2):
        bag = tmp_path / f"run{i}"
        res = subprocess.run([str(resolve_executable("actuation_bringup", "run")), *argv[1:-1], str(bag),
                              "--out-dir", str(tmp_path)], cwd=root, env=loopback_env(free_domain_id()),
                             capture_output=True, text=True, timeout=900)
        assert res.returncode == 0, res.stderr[-3000:]
        bags.append(contents(bag))
        traces.append(load_trace(bag))
    a, b = bags
    steps = round(duration * 1000) + 1
    assert "/fcc/demand" in a and "/faults" in a and not set(a) & WALL_CLOCK_TOPICS
    assert len(a["/fcc/demand"]) == len(a["/surface/state"]) == steps   # one demand per step
    for topic in a:
        assert a[topic] == b[topic], f"{topic} differs between two identical lock-step runs"
    # the emulator's demand of step t_k: the profile at its last instant (100 Hz), from the run's start
    prof = load_profile(profile)
    demands = [(k * 1e-3, prof(math.floor(k * 1e-3 * prof.rate + 1e-9) / prof.rate)) for k in range(steps)]
    ref = simulate(System.from_file(None, "step", overrides={"sync_controller": {"demand.source": "topic"}}),
                   "pid", duration=duration, demands=demands, coupling="interface")
    tr = traces[0]
    assert np.max(np.abs(tr["demand"] - ref["demand"])) == 0.0
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 1e-12
    events = read_columns(tmp_path / "run0", {"/controller/state": ["demand"]}, "the test", decode=["/faults"])
    details = [m.detail for m in events["/faults"]["messages"]]
    assert [d for d in details if "FCC demand state" in d] == ["FCC demand state waiting -> ok at t = 0.000 s"], \
        details
    assert not any(m.kind == "fcc_lockstep_miss" for m in events["/faults"]["messages"])


def test_the_readme_fcc_example_drives_the_surface(tmp_path):
    """The README's minimal FCC (also the one in docs/interface.md), run as it is printed."""
    readme = (HERE.parent / "README.md").read_text().split("### Connecting your own FCC", 1)[1]
    script = tmp_path / "my_fcc.py"
    script.write_text(re.findall(r"```python\n(.*?)```", readme, flags=re.S)[0])
    res, (statuses,), tr, events, bag = run_with_fccs(tmp_path, [], duration=4.0, scripts=[script])
    last = statuses[-1]
    assert last.fcc_source == "my_fcc" and last.demands_rejected == 0 and last.demands_accepted > 100
    assert last.demands_lost == 0
    # its 20 mm sine at 0.5 Hz from FCC_OK on reached the controller: both peaks, and the surface follows
    d = tr["demand"]
    assert np.max(d) == pytest.approx(0.02, abs=2e-4) and np.min(d) == pytest.approx(-0.02, abs=2e-4)
    assert np.max(tr["surface_position"]) > 0.015
    summary = yaml.safe_load((bag / "recording_summary.yaml").read_text())["topics"]["/fcc/demand"]
    assert summary["missing"] == 0 and summary["out_of_order"] == 0   # seq +1 per demand
