"""The robust synchronisation controller: its estimator, the Controller protocol, bumpless switching,
bad parameters, and the issue's one-at-a-time targets at +-20 % for leakage and K_q (monolithic plant,
through the study's own case runner)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from actuation_core.params import ParameterError
from sync_controller.control import Limits, Measurement
from sync_controller.controllers import CONTROLLERS, make_controller
from actuation_bringup.monolithic import System, simulate
from sync_controller.robust import ROBUST_SPECS, RecursiveLeastSquares, RobustSync
from actuation_bringup.study import Case, Variant, run_case


def test_registry_has_robust_with_specs():
    assert "robust" in CONTROLLERS
    c = make_controller("robust", 1e-3, {}, Limits())
    assert isinstance(c, RobustSync) and c.name == "robust"
    names = [s.name for s in ROBUST_SPECS]
    assert len(names) == len(set(names)) and all(n.startswith("robust.") for n in names)
    assert all(s.unit and s.description for s in ROBUST_SPECS)


def test_rls_recovers_parameters_respects_bounds_and_ignores_no_excitation():
    rng = np.random.default_rng(3)
    true = np.array([1.25, 0.9, 1.1])
    rls = RecursiveLeastSquares(np.ones(3), forgetting=0.999, covariance=1.0, bounds=(0.5, 2.0), excitation=1e-3)
    for _ in range(400):
        phi = rng.normal(size=3)
        rls.update(phi, float(phi @ true), scale=1.0)
    assert np.allclose(rls.theta, true, atol=2e-3)  # the prior P0 = I weighs like one sample in 1/k
    # a plant outside the bounds: the estimate stops at the bound
    rls.reset()
    for _ in range(400):
        phi = rng.normal(size=3)
        rls.update(phi, float(phi @ np.array([5.0, 1.0, 1.0])), scale=1.0)
    assert rls.theta[0] == pytest.approx(2.0)
    # no excitation, NaN: no update, no covariance wind-up
    rls.reset()
    for _ in range(1000):
        rls.update(np.zeros(3), 1.0, scale=1.0)
        rls.update(np.array([np.nan, 1.0, 1.0]), 1.0, scale=1.0)
    assert rls.updates == 0 and np.array_equal(rls.theta, np.ones(3))
    assert np.trace(rls.P) <= 3.0 + 1e-12


def test_estimator_learns_the_valve_gain_on_the_plant():
    """K_q 20 % low on the plant: the HA estimate of 1/(K_i K_q) moves to about 1/0.8 of nominal."""
    system = System.from_file(None, "square", overrides={"ha_plant": {"ha.servo_valve.flow_gain": 0.8 * 2.7}})
    from sync_controller import supervisor

    made = []
    orig = supervisor.make_controller
    try:
        supervisor.make_controller = lambda *a, **k: made.append(orig(*a, **k)) or made[-1]
        simulate(system, "robust", duration=1.0)
    finally:
        supervisor.make_controller = orig
    assert made[0].ha_factors[0] == pytest.approx(1.25, rel=0.05)


@pytest.mark.parametrize("name, value", [("robust.force.kp", -1.0), ("robust.adapt.forgetting", 1.5),
                                         ("robust.force.ha_share", math.nan), ("robust.adapt.ha", "yes")])
def test_bad_parameters_are_refused_with_name_and_range(name, value):
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        RobustSync(1e-3, {name: value})


def test_min_factor_must_be_below_max_factor():
    with pytest.raises(ParameterError, match="min_factor"):
        RobustSync(1e-3, {"robust.adapt.min_factor": 2.0, "robust.adapt.max_factor": 1.5})


def _measurement(t=0.0, demand=0.03):
    return Measurement(t=t, demand=demand, ha_position=0.01, ha_velocity=0.02, ha_pressure=3e6, ha_force=4000.0,
                       eha_position=0.01, eha_velocity=0.02, eha_pressure=3.1e6, eha_force=3900.0,
                       surface_position=0.01, surface_velocity=0.02)


def test_align_makes_the_next_command_continue_the_previous_one():
    c = RobustSync(1e-3)
    prev = make_controller("pid", 1e-3, {}, Limits()).step(_measurement())
    c.align(_measurement(), prev)
    first = c.step(_measurement())
    assert first.ha_current == pytest.approx(prev.ha_current, abs=1e-12)
    assert first.eha_voltage == pytest.approx(prev.eha_voltage, abs=1e-9)


def test_bumpless_switch_from_pid_in_closed_loop():
    """PID for 0.5 s, then the robust controller: no jump in either command at the switch."""
    system = System.from_file(None, "square")
    tr = simulate(system, "pid", duration=1.5, events=[(0.5, "controller", "robust")])
    k = 500
    for key in ("ha_current", "eha_voltage"):
        u = tr[key][:-1]
        jump = abs(u[k] - u[k - 1])
        typical = np.max(np.abs(np.diff(u[k - 100:k])))
        assert jump <= 2.0 * typical + 1e-12, key
    ef = tr["force_fighting"]
    assert np.max(np.abs(ef[900:1000])) < 0.5 * np.max(np.abs(ef[:500]))  # and it then removes the fighting


def test_reset_forgets_what_was_learnt():
    c = RobustSync(1e-3)
    for k in range(200):
        c.step(_measurement(k * 1e-3))
    c.reset()
    assert np.array_equal(c.ha_factors, np.ones(3)) and c.int_f == 0.0


LEAK_AND_KQ = [("ha_plant", "ha.cylinder.leakage", 1e-11), ("eha_plant", "eha.cylinder.leakage", 1e-11),
               ("ha_plant", "ha.servo_valve.flow_gain", 2.7)]


@pytest.mark.parametrize("scenario, target", [("square", 79.0), ("sine", 90.0)])
@pytest.mark.parametrize("factor", [0.8, 1.2])
@pytest.mark.parametrize("node, key, nominal", LEAK_AND_KQ)
def test_one_at_a_time_targets_for_leakage_and_valve_gain(node, key, nominal, factor, scenario, target):
    """The issue's targets, controller on its nominal model, plant parameter at +-20 %."""
    case = Case(f"{key}@{factor}", {key: factor}, {node: {key: nominal * factor}})
    pid, robust = run_case(case, scenario, [Variant("pid", "pid"), Variant("robust", "robust")])
    assert robust["reduction"] >= target, robust
    assert robust["ef_initial"] <= 0.05 * pid["ef_initial"], robust
    assert robust["ha_saturation"] <= 0.01
    assert robust["tracking_error_max"] < 2e-3  # within 2 mm of its own trajectory
