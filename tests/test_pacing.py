"""actuation_core.pacing on its own: step-time statistics, the realtime pacer's lag, the lag policy."""
from __future__ import annotations

import math

import numpy as np
import pytest

from actuation_core.pacing import LAG_POLICIES, LagPolicy, RealtimePacer, StepStats, lag_of


def test_step_stats_quantiles_within_the_documented_resolution_of_the_exact_ones():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.lognormal(math.log(2e-3), 0.4, 20000), [0.9, 1.7]])  # two long stalls
    st = StepStats()
    for v in x:
        st.add(float(v))
    assert st.n == x.size
    assert st.max == pytest.approx(x.max(), rel=0, abs=0)  # exact
    assert st.mean == pytest.approx(x.mean(), rel=1e-12)
    for q in (0.5, 0.9, 0.99, 0.999):
        exact = np.sort(x)[math.ceil(q * x.size) - 1]
        assert st.quantile(q) == pytest.approx(exact, rel=0.012), q
    assert st.quantile(1.0) == st.max
    assert "20002 steps" in st.text()


def test_step_stats_empty_reset_and_bad_values():
    st = StepStats()
    assert (st.median(), st.p99(), st.max, st.mean) == (0.0, 0.0, 0.0, 0.0)
    st.add(0.0)  # below the histogram's range: counted, quantile clamped to the exact max
    assert st.median() == 0.0
    st.add(5e3)  # above the range: the max stays exact
    assert st.max == 5e3 and st.quantile(1.0) <= 5e3
    st.reset()
    assert st.n == 0 and st.max == 0.0
    for bad in (float("nan"), float("inf"), -1e-3):
        with pytest.raises(ValueError, match="step time"):
            st.add(bad)
    with pytest.raises(ValueError, match="quantile"):
        st.quantile(0.0)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.slept.append(dt)
        self.t += dt


def test_pacer_holds_each_step_to_its_wall_time_and_measures_the_lag():
    clk = FakeClock()
    p = RealtimePacer(h=1e-3, speed=0.5, clock=clk, sleep=clk.sleep)
    p.start()
    clk.t += 0.5e-3  # the exchange took 0.5 ms of a 2 ms wall step (speed 0.5)
    assert p.hold(1) == 0.0
    assert clk.slept == [pytest.approx(1.5e-3)]
    clk.t += 0.1   # a stall of 100 ms wall = 50 ms of simulated time at speed 0.5
    lag = p.hold(2)
    assert lag == pytest.approx(0.1 * 0.5 - 1e-3)
    assert len(clk.slept) == 1  # behind: no wait
    assert p.lag_max == pytest.approx(lag) and p.lag_max_at == pytest.approx(2e-3)
    assert p.lag(200) == 0.0 and p.lag_max == pytest.approx(lag)  # ahead again: lag 0, the max stays
    assert p.lags.n == 2 and p.lags.max == pytest.approx(lag)     # the lag at each held step (not lag() alone)
    # a new speed from step 2 on (live sim.speed): step 3 is due 1 ms of wall time after the anchor at speed 1
    p.anchor(2, speed=1.0)
    assert p.lag(2) == 0.0
    clk.t += 0.2e-3
    assert p.hold(3) == pytest.approx(0.0, abs=1e-12) and clk.slept[-1] == pytest.approx(0.8e-3)
    assert p.lag_max == pytest.approx(lag)  # the run's largest lag is kept across a new anchor
    p.start()
    assert p.lag_max == 0.0 and p.k0 == 0 and p.lags.n == 0
    assert lag_of(2.0, 1.0, 2.5) == 0.0 and lag_of(2.0, 2.0, 3.0) == pytest.approx(1.0)


@pytest.mark.parametrize("on_lag, severity, stop", [("warn", "INFO", False), ("degrade", "DEGRADED", False),
                                                    ("stop", "DEGRADED", True), ("fail", "DEGRADED", True)])
def test_lag_policy_fires_once_per_run_past_the_bound(on_lag, severity, stop):
    pol = LagPolicy(0.05, on_lag)
    assert pol.check(0.05, 1.0, 1.0) is None  # at the bound: not past it
    ev = pol.check(0.0512, 1.2, 1.0)
    assert (ev.severity, ev.stop, ev.fail) == (severity, stop, on_lag == "fail")
    assert "51.2 ms" in ev.detail and "sim.max_lag = 50 ms" in ev.detail and "t = 1.200 s" in ev.detail
    assert f"sim.on_lag = {on_lag}" in ev.detail
    assert pol.check(1.0, 2.0, 1.0) is None  # once per run
    pol.new_run()
    assert pol.check(1.0, 2.0, 1.0) is not None


def test_lag_policy_refuses_bad_settings_naming_them():
    assert LAG_POLICIES == ("warn", "degrade", "stop", "fail")
    with pytest.raises(ValueError, match="sim.on_lag = 'abort': expected one of warn, degrade, stop, fail"):
        LagPolicy(0.05, "abort")
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sim.max_lag"):
            LagPolicy(bad, "warn")


def test_step_trace_breakdown_of_a_known_chain(tmp_path, monkeypatch):
    """Marks of four processes written by StepTrace and read back: every part of the chain comes out as made."""
    from actuation_core import steptrace
    from actuation_core.steptrace import ENV, StepTrace, breakdown, load_traces

    monkeypatch.delenv(ENV, raising=False)
    assert StepTrace.from_env("x") is None  # off unless asked for
    monkeypatch.setenv(ENV, str(tmp_path))
    traces = {n: StepTrace.from_env(n) for n in ("surface_plant", "ha_plant", "eha_plant", "sync_controller")}
    us = 1000  # ns
    # per step: the states reach the controller 300 us after the trajectory went out, it works 50 us, the command
    # reaches the surface 120 us later, the surface works 130 us; beside that the actuators get the trajectory after
    # 300/280 us and send their maps 100/170 us later, the later map 100 us after the command
    t, cpu = 0, 0
    for j in range(300):
        marks = [("surface_plant", "out", t), ("ha_plant", "in", t + 300 * us), ("eha_plant", "in", t + 280 * us),
                 ("ha_plant", "out", t + 400 * us), ("eha_plant", "out", t + 450 * us),
                 ("sync_controller", "in", t + 300 * us), ("sync_controller", "out", t + 350 * us),
                 ("surface_plant", "in", t + 470 * us)]
        for node, ev, wall in marks:
            traces[node].marks[ev].append((j, wall, cpu))
        t += 600 * us
        cpu += 250 * us
    for tr in traces.values():
        tr.write()
    b = breakdown(load_traces(tmp_path))
    expect = {"hop1": 300, "controller": 50, "hop2": 120, "surface": 130, "step": 600, "trajectory hop": 300,
              "actuators": 150, "map after command": 100}
    for k, v in expect.items():
        assert b[k] == pytest.approx(v * 1e-6), k
    assert b["cpu ha_plant"] == pytest.approx(250e-6) and b["wait ha_plant"] == pytest.approx(350e-6)
    with pytest.raises(ValueError, match="only 0 steps"):
        breakdown(load_traces(tmp_path), skip=1000)
    assert steptrace.ENV == "ACTUATION_STEP_TRACE"
