"""Unit tests of the pure models against hand-derived values (no ROS)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from actuation_core.assembly import assemble
from actuation_core.coupling import ActuatorCoupling, SurfaceCoupling
from actuation_core.lti import discretize
from actuation_core.params import ParameterError, default_params_file, load_section, subtree
from eha_plant.model import EHAParams, eha_model
from ha_plant.model import HAParams, ha_model
from surface_plant.loads import LoadProfile
from surface_plant.model import surface_model
from actuation_bringup.monolithic import System, simulate


@pytest.fixture(scope="module")
def system() -> System:
    return System.from_file(None, "square")


def steady_state(model, u):
    """x with A x + B u = 0."""
    return np.linalg.solve(model.A, -model.B @ u)


def test_table5_values_are_read(system):
    assert system.ha.K_i == 3.04e-3 and system.ha.K_q == 2.7 and system.ha.K_c == 1.75e-11
    assert system.eha.R_e == 0.245 and system.eha.K_m == 0.179 and system.eha.displacement == 1e-6
    assert system.ha.cyl.K == 1e8 and system.eha.cyl.E == 8e8
    assert system.surface.m == 600.0 and system.surface.K == 9.14e5


def test_ha_blocked_steady_state(system):
    """Rod held by the surface at x_d = 0: flow balance K_q K_i I = K_ce P, force F = A P = K x."""
    p = system.ha
    model = ha_model(p)
    current = 0.01
    x = steady_state(model, np.array([current, 0.0]))
    pressure = p.K_q * p.K_i * current / p.K_ce
    assert x[2] == pytest.approx(pressure, rel=1e-12)
    assert x[1] == pytest.approx(0.0, abs=1e-12)
    assert model.output(x, np.array([current, 0.0]))[0] == pytest.approx(p.cyl.A * pressure, rel=1e-12)
    # free rod, no load: velocity per current is K_q K_i / A = 5.5837 m/(s A)
    assert p.velocity_gain == pytest.approx(2.7 * 3.04e-3 / 1.47e-3, rel=1e-12)


def test_eha_blocked_steady_state(system):
    """Blocked rod: pump flow V_p w = C_l P, torque K_m U / R = B_me w + V_p P."""
    p = system.eha
    model = eha_model(p)
    volts = 10.0
    x = steady_state(model, np.array([volts, 0.0]))
    vp, cl = p.V_p, p.cyl.C_l
    # w = cl P / vp, K_m U / R = (B_me cl / vp + vp) P
    pressure = p.K_m * volts / p.R_e / (p.B_me * cl / vp + vp)
    assert x[2] == pytest.approx(pressure, rel=1e-9)
    assert x[3] == pytest.approx(cl * pressure / vp, rel=1e-9)
    assert p.B_me == pytest.approx(0.215 * 0.179 / 0.245 + 6e-4, rel=1e-12)


def test_eha_inductance_option_has_the_same_steady_state(system):
    p = system.eha
    q = EHAParams(**{**p.__dict__, "model_inductance": True})
    a = steady_state(eha_model(p), np.array([5.0, 0.0]))
    b = steady_state(eha_model(q), np.array([5.0, 0.0]))
    assert b[:4] == pytest.approx(a, rel=1e-9)
    assert b[4] == pytest.approx((5.0 - p.K_e * a[3]) / p.R_e, rel=1e-9)


def test_surface_static_deflection(system):
    model = surface_model(system.surface)
    x = steady_state(model, np.array([3000.0, 2000.0, 1000.0]))
    assert x[0] == pytest.approx(4000.0 / 9.14e5, rel=1e-12)


def test_rod_mode_frequency(system):
    """HA rod on the attachment plus the oil column: f = sqrt((K + 4 E A^2 / V) / m) / 2 pi ~ 260 Hz."""
    c = system.ha.cyl
    f_hand = math.sqrt((c.K + c.hydraulic_stiffness) / c.m) / (2 * math.pi)
    modes = ha_model(system.ha).modes()
    f_model = max(abs(modes)) / (2 * math.pi)
    assert f_hand == pytest.approx(260.1, abs=0.2)
    assert f_model == pytest.approx(f_hand, rel=0.02)


def test_assembled_modes(system):
    """The coupled plant has the lightly damped rod modes near 260-270 Hz and a 48 Hz mode."""
    m = assemble(ha_model(system.ha), eha_model(system.eha), surface_model(system.surface)).modes()
    f = np.abs(m) / (2 * math.pi)
    zeta = -m.real / np.abs(m)
    rod = (f > 200) & (f < 300)
    assert rod.sum() == 4
    assert np.all((zeta[rod] > 0.05) & (zeta[rod] < 0.12))
    assert np.any(np.abs(f - 48.0) < 1.0)
    assert np.all(m.real < 0)


def test_foh_discretisation_matches_scipy(system):
    model = ha_model(system.ha)
    dt = 1e-4
    ours = discretize(model, dt)
    ad, bd, _, _, _ = cont2discrete((model.A, model.B, model.C, model.D), dt, method="foh")
    # scipy's foh state is shifted: compare the response to a ramp instead
    x0 = np.array([1e-3, 0.01, 1e5])
    w0, w1 = np.array([0.01, 1e-4]), np.array([0.02, 2e-4])
    fine = x0.copy()
    n = 2000
    for i in range(n):  # RK4 reference on the linear input ramp
        h = dt / n
        w = lambda s: w0 + (w1 - w0) * s / dt  # noqa: E731
        t = i * h
        k1 = model.derivative(fine, w(t))
        k2 = model.derivative(fine + h / 2 * k1, w(t + h / 2))
        k3 = model.derivative(fine + h / 2 * k2, w(t + h / 2))
        k4 = model.derivative(fine + h * k3, w(t + h))
        fine = fine + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert ours(x0, w0, w1) == pytest.approx(fine, rel=1e-9, abs=1e-12)
    assert ours.Phi == pytest.approx(ad, rel=1e-12, abs=1e-15)
    assert bd.shape == (3, 2)


def test_interface_coupling_converges_second_order(system):
    """Coupling error falls as (h/M)^2: halving the node spacing divides it by about 4."""
    errs = []
    exact = simulate(system, "pid", duration=1.5, coupling="exact")
    for nodes in (5, 10):
        tr = simulate(system, "pid", duration=1.5, coupling="interface", nodes=nodes)
        errs.append(np.max(np.abs(tr["force_fighting"] - exact["force_fighting"])))
    assert errs[1] < 1.0  # N, default M = 10
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.15)


def test_actuator_map_is_what_advance_does(system):
    """The force map sent to the surface is exactly the force the actuator then reaches."""
    model = eha_model(system.eha)
    c = ActuatorCoupling(model, 1e-3, 10)
    rng = np.random.default_rng(1)
    x0 = rng.normal(size=4) * np.array([1e-3, 1e-2, 1e6, 10.0])
    xd = np.cumsum(rng.normal(size=11)) * 1e-5
    u = 50.0
    imap = c.interface_map(x0, xd[0])
    x1 = c.advance(x0, xd[0], xd[1:], u)
    assert imap.forces(xd[1:], u)[-1] == pytest.approx(c.force(x1, xd[-1]), rel=1e-10)
    s = SurfaceCoupling(surface_model(system.surface), 1e-3, 10)
    sol = s.solve(np.zeros(2), imap, imap, u, u, 0.0)
    assert sol.ha_forces == pytest.approx(imap.forces(sol.positions, u), rel=1e-12)
    # a jammed valve: the held map gives the held command's forces whatever command is sent
    held = imap.with_command_held(u)
    for sent in (0.0, -120.0, 300.0):
        np.testing.assert_allclose(held.forces(xd[1:], sent), imap.forces(xd[1:], u), rtol=1e-12)


@pytest.mark.parametrize("inductance", [False, True])
def test_output_map_is_the_state_advance_then_reaches(system, inductance):
    """The output map (what surface_plant publishes as /eha/state and /ha/state at the step's end) equals the
    outputs of the state the actuator then reaches, every ActuatorState field; with a jammed valve, whatever
    current is sent."""
    from dataclasses import replace

    from actuation_core.cylinder import STATE_OUTPUTS, state_readout
    from eha_plant.model import motor_current, motor_readout

    p = replace(system.eha, model_inductance=inductance)
    model = eha_model(p)
    n = model.A.shape[0]
    c = ActuatorCoupling(model, 1e-3, 10, readout=state_readout(model, motor_readout(p)))
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=n) * np.array([1e-3, 1e-2, 1e6, 10.0, 5.0][:n])
    xd = np.cumsum(rng.normal(size=11)) * 1e-5
    u = 37.0
    x1 = c.advance(x0, xd[0], xd[1:], u)
    y = c.output_map(x0, xd[0]).values(xd[1:], u)
    assert y.shape == (len(STATE_OUTPUTS),)
    want = np.array([*model.output(x1, np.array([u, xd[-1]])), u, x1[3], motor_current(p, x1, u)])
    np.testing.assert_allclose(y, want, rtol=1e-10, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(c.outputs(x1, xd[-1], u), want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    ha = ha_model(system.ha)
    h = ActuatorCoupling(ha, 1e-3, 10, readout=state_readout(ha))
    xh = np.array([1e-3, 2e-2, 3e6])
    held = h.output_map(xh, xd[0]).with_command_held(0.004)
    for sent in (0.0, -0.01, 0.02):
        got = held.values(xd[1:], sent)
        np.testing.assert_allclose(got, h.output_map(xh, xd[0]).values(xd[1:], 0.004), rtol=1e-12)
        assert got[4] == pytest.approx(0.004) and got[5] == got[6] == 0.0


@pytest.mark.parametrize("t, square, sine", [
    (0.5, 0.0, 0.0), (1.0, 15000.0, 0.0), (1.5, 15000.0, 15000.0), (2.5, 0.0, -15000.0),
    (3.2, 15000.0, math.sin(2 * math.pi * 2.2 / 2) * 15000.0), (4.99, 0.0, None), (5.5, 0.0, None)])
def test_load_profiles(t, square, sine):
    sq = LoadProfile(profile="square", stop=5.0)
    assert sq(t) == pytest.approx(square)
    if sine is not None:
        assert LoadProfile(profile="sine")(t) == pytest.approx(sine, abs=1e-9)


def test_load_held_at_step_midpoint():
    sq = LoadProfile(profile="square", stop=5.0)
    assert sq.step_value(0.999, 1e-3) == 0.0
    assert sq.step_value(1.0, 1e-3) == 15000.0


@pytest.mark.parametrize("value, words", [
    (None, "is missing"), ("abc", "is not a number"), (-1.0, "out of range"), (float("nan"), "not finite"),
    (0.0, "out of range")])
def test_bad_parameter_is_named_with_its_range(value, words):
    values = subtree(load_section(default_params_file(), "ha_plant"), "ha.")
    if value is None:
        del values["cylinder.area"]
    else:
        values["cylinder.area"] = value
    with pytest.raises(ParameterError) as exc:
        HAParams.from_values(values)
    text = str(exc.value)
    assert "cylinder.area" in text and words in text and "[1e-06, 1] m^2" in text


def test_yaml_reads_ros_style_floats(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    a: 1e8\n    b: 2.5e-3\nnode:\n  ros__parameters:\n    a: 3\n")
    assert load_section(f, "node") == {"a": 3, "b": 2.5e-3}
    assert load_section(f, "other") == {"a": 1e8, "b": 2.5e-3}


@pytest.mark.parametrize("node, kind, factor", [("ha_plant", "valve_jam", 0.0), ("ha_plant", "supply_loss", 0.0),
                                                ("ha_plant", "supply_loss", 0.5), ("eha_plant", "torque_loss", 0.0)])
def test_plant_faults_in_the_monolithic_reference(node, kind, factor):
    """A plant fault at 2 s (sine load, PID): nothing changes before it; after it the faulty actuator fights
    the healthy one (measured |e_f| 14-43 kN against 4.5 kN); the interface coupling stays within its
    bounds of the exact run (measured 6.8e-8 m, 0.8 N)."""
    clean = simulate(System.from_file(None, "sine"), "pid", duration=4.0)
    s = System.from_file(None, "sine", overrides={node: {"fault.kind": kind, "fault.time": 2.0, "fault.factor": factor}})
    exact, interface = simulate(s, "pid", duration=4.0), simulate(s, "pid", duration=4.0, coupling="interface")
    t = clean["t"]
    before, after = t < 2.0 - 1e-9, t > 2.1
    for key in ("surface_position", "ha_force", "eha_force", "ha_current", "eha_voltage"):
        np.testing.assert_array_equal(exact[key][before], clean[key][before], err_msg=key)
    assert np.max(np.abs(exact["surface_position"][after] - clean["surface_position"][after])) > 1e-3
    assert np.max(np.abs(exact["force_fighting"][after])) > 3 * np.max(np.abs(clean["force_fighting"][after]))
    assert np.max(np.abs(exact["surface_position"] - interface["surface_position"])) < 1e-6
    assert np.max(np.abs(exact["force_fighting"] - interface["force_fighting"])) < 2.0


def test_plant_fault_parameters_are_checked():
    with pytest.raises(ParameterError, match="fault.kind"):
        System.from_file(None, "sine", overrides={"eha_plant": {"fault.kind": "valve_jam"}})
    with pytest.raises(ParameterError, match="fault.factor"):
        System.from_file(None, "sine", overrides={"ha_plant": {"fault.kind": "supply_loss", "fault.factor": 1.5}})
