"""Real-time honesty from outside, as a user drives it (README "Realtime pacing and lag"): ``run --pacing realtime``
with ``surface_plant``'s ``sim.max_lag`` / ``sim.on_lag``, the controller stopped with SIGSTOP for 2 s of wall-clock
time (tests/pause_node.py) so that the run falls behind the wall clock by about 0.2 s of simulated time at speed
0.1 (a speed this loaded machine holds: the exchange needs a few ms of the 10 ms a step has).

- ``degrade`` (the default) and a bound of 0.1 s: the run completes and ends degraded (exit 3) with the
  ``realtime_lag`` reason, raised after the pause began;
- ``stop``: the run is stopped at the lag, before its duration, and ends degraded (``stopped_early`` too);
- ``fail``: the run is stopped at the lag and fails (FAILED, ``sim_failed``, exit 1);
- ``warn``: the run completes nominal (exit 0), the lag listed as information;
- a generous bound (10 s): the same pause, nominal, and the lag it had is in ``/sim/status`` (recorded) and in
  the runner's end-of-run summary with the step-time statistics.
No assertion on wall-clock speed: the lag asserted is the one the pause causes, bounded by the pause itself.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from actuation_bringup.runner import free_domain_id, loopback_env, resolve_executable

HERE = Path(__file__).resolve().parent
SPEED, DURATION, PAUSE_AT, PAUSE = 0.1, 1.0, 0.4, 2.0   # [-], [s sim], [s sim], [s wall]


def paused_run(tmp_path: Path, *options: str, record: bool = False) -> tuple[subprocess.CompletedProcess, dict, Path]:
    """``run`` (the command line) at speed 0.1 with sync_controller paused 2 s wall at t = 0.4 s."""
    domain = free_domain_id()
    out = tmp_path / "pause.json"
    bag = tmp_path / "bag"
    pauser = subprocess.Popen([sys.executable, str(HERE / "pause_node.py"), "sync_controller", str(PAUSE_AT),
                               str(PAUSE), str(out)], env=loopback_env(domain))
    try:
        argv = [str(resolve_executable("actuation_bringup", "run")), "--scenario", "step", "--duration", str(DURATION),
                "--pacing", "realtime", "--speed", str(SPEED), "--domain-id", str(domain), "--out-dir",
                str(tmp_path), *options] + (["--record", str(bag)] if record else [])
        p = subprocess.run(argv, capture_output=True, text=True, timeout=600)
        try:
            pauser.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass  # the run ended before it reached the pause (the tests say why)
    finally:
        if pauser.poll() is None:
            pauser.kill()
            pauser.wait()
    pause = json.loads(out.read_text()) if out.exists() else {}
    return p, pause, bag


def lag_reason(stderr: str) -> tuple[str, float, float]:
    """(level, lag [s], t [s]) of the one realtime_lag reason the runner printed."""
    found = re.findall(r"- (\w+): fault: realtime_lag \(sim\.max_lag\) at t = [\d.]+ s: realtime pacing at speed "
                       r"[\d.]+: simulated time ([\d.]+) ms behind the wall clock at t = ([\d.]+) s", stderr)
    assert len(found) == 1, stderr[-3000:]
    level, lag_ms, t = found[0]
    return level, float(lag_ms) * 1e-3, float(t)


def timing(stderr: str) -> dict[str, float]:
    m = re.search(r"timing: (\d+) exchange steps, step time median ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; "
                  r"realtime lag median ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms \(sim\.max_lag ([\d.]+) ms, "
                  r"sim\.on_lag (\w+)\)", stderr)
    assert m, stderr[-3000:]
    steps, med, p99, mx, lag_med, lag_p99, lag, bound = (float(x) for x in m.groups()[:8])
    return dict(steps=steps, median=med * 1e-3, p99=p99 * 1e-3, max=mx * 1e-3, lag_median=lag_med * 1e-3,
                lag_p99=lag_p99 * 1e-3, lag_max=lag * 1e-3, max_lag=bound * 1e-3, on_lag=m.group(9))


def require_pause_first(pause: dict, lag: float, t: float, tm: dict[str, float]) -> None:
    """Skip, with the numbers, when the run passed the lag bound on its own before the pause: nothing is then left
    to tell the pause's lag from the machine's (seen at load 10-15 on 2 cores, my own stress runs beside: the bound
    crossed at t = 0.377 s, before the pause at 0.4 s). Otherwise the pause must have come, and ended."""
    if "stopped_at" not in pause or t < pause["stopped_at"] - 0.01:
        pytest.skip(f"machine too loaded for a realtime test: the run fell {lag * 1e3:.0f} ms behind at t = {t:.3f} s, "
                    f"before the pause at t = {PAUSE_AT:g} s (step time median {tm['median'] * 1e3:.1f} ms, p99 "
                    f"{tm['p99'] * 1e3:.1f} ms of a {1e-3 / SPEED * 1e3:g} ms budget at speed {SPEED:g})")
    assert "resumed_at" in pause or "stopped_at" in pause, pause


def reasons(stderr: str) -> list[tuple[str, str]]:
    """(level, kind) of every reason the runner printed."""
    return re.findall(r"^run:   - (\w+): (\w+):", stderr, flags=re.M)


@pytest.mark.parametrize("on_lag", ["degrade", "stop", "warn", "fail"])
def test_a_run_that_falls_behind_the_wall_clock_is_not_nominal_unless_told_to_warn(tmp_path, on_lag):
    p, pause, _ = paused_run(tmp_path, "--set", "surface_plant.sim.max_lag=0.1", "--set",
                             f"surface_plant.sim.on_lag={on_lag}")
    tm = timing(p.stderr)
    level, lag, t = lag_reason(p.stderr)
    require_pause_first(pause, lag, t, tm)
    # the pause made it: raised once the pause had begun, the lag past the bound and at most what the pause gives
    assert 0.1 < lag <= PAUSE * SPEED + 0.05, lag
    assert (tm["max_lag"], tm["on_lag"]) == (0.1, on_lag)
    assert tm["lag_max"] >= lag
    kinds = reasons(p.stderr)
    if on_lag == "warn":
        assert p.returncode == 0, p.stderr[-3000:]
        assert level == "info" and "verdict: nominal" in p.stderr
        assert "warning only (sim.on_lag = warn)" in p.stderr
        assert tm["steps"] == round(DURATION * 1000)
    elif on_lag == "degrade":
        assert p.returncode == 3, p.stderr[-3000:]
        assert level == "degraded" and "verdict: degraded" in p.stderr
        assert [k for lv, k in kinds if lv != "info"] == ["fault"], kinds
        assert tm["steps"] == round(DURATION * 1000)  # it went on to the end
    elif on_lag == "fail":
        assert p.returncode == 1, p.stderr[-3000:]  # the exit code of a failed run
        assert level == "degraded" and "verdict: failed" in p.stderr
        assert "sim_failed" in {k for lv, k in kinds if lv == "failed"}, kinds
        assert re.search(r"stopped at t = [\d.]+ s of 1 s: lag [\d.]+ ms past sim.max_lag = 100 ms "
                         r"\(sim.on_lag = fail\)", p.stderr), p.stderr[-3000:]
        assert tm["steps"] < DURATION * 1000
    else:
        assert p.returncode == 3, p.stderr[-3000:]
        assert level == "degraded"
        assert sorted(k for lv, k in kinds if lv != "info") == ["fault", "stopped_early"], kinds
        stopped = re.search(r"stopped at t = ([\d.]+) s of 1 s: lag ([\d.]+) ms past sim.max_lag = 100 ms "
                            r"\(sim.on_lag = stop\)", p.stderr)
        assert stopped, p.stderr[-3000:]
        assert float(stopped.group(1)) == pytest.approx(t, abs=1e-3) and float(stopped.group(1)) < DURATION
        assert tm["steps"] < DURATION * 1000


def test_the_same_stall_within_a_generous_bound_is_nominal_and_its_lag_is_reported(tmp_path):
    p, pause, bag = paused_run(tmp_path, "--set", "surface_plant.sim.max_lag=10", record=True)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "verdict: nominal" in p.stderr and "fault: realtime_lag" not in p.stderr
    assert "resumed_at" in pause, (pause, p.stderr[-3000:])
    tm = timing(p.stderr)
    # the 2 s pause at speed 0.1 put simulated time about 0.2 s behind (measured 0.203 s; 0.50 s with Fast DDS's
    # default heartbeat period of 3 s, before the profile set 50 ms: the repair after the pause took 3 s more)
    assert tm["lag_max"] > 0.1, tm
    assert tm["steps"] == round(DURATION * 1000) and tm["max_lag"] == 10.0 and tm["on_lag"] == "degrade"
    # the step that waited for the paused controller is the longest; the median is a normal step
    assert tm["max"] >= PAUSE * 0.9 and tm["median"] < PAUSE / 10 and tm["median"] <= tm["p99"] <= tm["max"], tm
    # the master's own record of it: the last /sim/status (FINISHED) in the bag
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/sim/status"]
        status = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]
    last = status[-1]
    assert last.state == 2 and last.pacing == "realtime", last
    assert last.steps == 1000 and last.lag_max == pytest.approx(tm["lag_max"], abs=1e-4)
    assert last.max_lag == 10.0 and last.on_lag == "degrade"
    assert last.step_time_max == pytest.approx(tm["max"], abs=1e-6)
    assert 0 < last.step_time_median <= last.step_time_p99 <= last.step_time_max
    # the lag distribution over the steps: the pause in its tail (the ~0.2 s it gave lasts until the run has caught
    # up, more than 1 % of the steps); the same in the summary
    assert last.lag_median <= last.lag_p99 <= last.lag_max
    assert last.lag_p99 > 0.05 and last.lag_max > 0.1, (last.lag_median, last.lag_p99, last.lag_max)
    # most steps on time where the machine has the room to catch up (a 10 ms step at speed 0.1; at load 10 a run
    # whose p99 step took more than half of it still lagged 116 ms at its median step)
    if tm["p99"] < 0.5e-3 / SPEED:
        assert last.lag_median < 0.05, (last.lag_median, last.lag_p99, last.lag_max, tm)
    assert (tm["lag_median"], tm["lag_p99"]) == (pytest.approx(last.lag_median, abs=1e-4),
                                                 pytest.approx(last.lag_p99, abs=1e-4))
    # while it ran, /sim/status (1 Hz) reported the lag of that moment: during the 2 s pause it grew by 0.1 s a second
    running = [s for s in status if s.state == 1]
    assert max(s.lag for s in running) > 0.05, [round(s.lag, 4) for s in running]


def test_lag_parameters_are_checked_before_anything_runs(tmp_path):
    """A bad sim.on_lag or sim.max_lag: surface_plant refuses it naming the accepted values, exit 2."""
    run = str(resolve_executable("actuation_bringup", "run"))
    for setting, expect in (("surface_plant.sim.on_lag=abort", "one of 'warn', 'degrade', 'stop', 'fail'"),
                            ("surface_plant.sim.max_lag=-1", "sim.max_lag")):
        p = subprocess.run([run, "--scenario", "step", "--duration", "0.1", "--pacing", "realtime", "--set", setting,
                            "--out-dir", str(tmp_path)], capture_output=True, text=True, timeout=300)
        assert p.returncode == 2, p.stderr[-2000:]
        assert expect in p.stderr, p.stderr[-2000:]
