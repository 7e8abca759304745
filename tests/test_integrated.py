"""The integrated fuzzy controller: filters (Eq. 13), trajectory generator, feed-forward (Eq. 10 and its EHA
analogue), the Controller protocol, and the closed loop on the monolithic plant against the PID baseline
(Section 4, Tables 6 and 7)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from actuation_core.assembly import assemble
from actuation_core.lti import discretize
from actuation_core.params import ParameterError, default_params_file, load_section
from eha_plant.model import eha_model
from ha_plant.model import ha_model
from surface_plant.loads import LoadProfile
from surface_plant.model import SurfaceParams, surface_model
from sync_controller.control import LIMIT_SPECS, PID_SPECS, Command, Limits, Measurement, PIDBaseline, saturate
from sync_controller.feedforward import (EHAFeedforward, HAFeedforward, common_mode_pressures,
                                         eha_feedforward_voltage, ha_feedforward_current)
from sync_controller.filters import SecondOrderFilter, StateVariableFilter
from sync_controller.integrated import INTEGRATED_SPECS, IntegratedFuzzy, nominal_models
from sync_controller.trajectory import TrajectoryGenerator, eha_reference_frequency, trajectory_parameters

DT = 1e-3
STEP = 0.03  # the paper's 30 mm step demand


@pytest.fixture(scope="module")
def models():
    ha, eha = nominal_models()
    surface = SurfaceParams.from_values(load_section(default_params_file(), "surface_plant"))
    return ha, eha, surface


# ---------------------------------------------------------------------------------------------
# monolithic closed loop: the project's runner (actuation_bringup.monolithic) once its controller registry
# builds "integrated_fuzzy"; until then this file's helper, which follows the same conventions (checked:
# both give the same numbers to the last digit printed in docs/controller.md)


def project_runner():
    """``actuation_bringup.monolithic`` if its registry can build the integrated controller, else None."""
    try:
        from sync_controller import monolithic
        from sync_controller.controllers import make_controller

        make_controller("integrated_fuzzy", DT, {}, Limits())
    except Exception:  # noqa: BLE001 - not registered yet (ValueError) or the runner not importable
        return None
    return monolithic


def closed_loop(ctrl, load: LoadProfile, models, duration: float = 5.0, demand: float = STEP) -> dict[str, np.ndarray]:
    """Exact monolithic run: plant outputs at t_k, command held over [t_k, t_k+1), load at the step midpoint."""
    ha, eha, surface = models
    full = assemble(ha_model(ha), eha_model(eha), surface_model(surface))
    step_map = discretize(full, DT)
    x = np.zeros(full.A.shape[0])
    n = round(duration / DT)
    keys = ("t", "ha_force", "eha_force", "ha_position", "eha_position", "ha_pressure", "eha_pressure",
            "surface_position", "reference_position", "load", "ha_current", "eha_voltage")
    out = {k: np.zeros(n + 1) for k in keys}
    cmds = []
    w = np.zeros(3)
    for k in range(n + 1):
        t = k * DT
        y = full.output(x, w)
        m = Measurement(t=t, demand=demand, ha_position=x[0], ha_velocity=x[1], ha_pressure=x[2], ha_force=y[0],
                        eha_position=x[3], eha_velocity=x[4], eha_pressure=x[5], eha_force=y[1],
                        surface_position=y[2], surface_velocity=y[3])
        c = ctrl.step(m)
        cmds.append(c)
        f_l = load.step_value(t, DT)
        for key, v in (("t", t), ("ha_force", y[0]), ("eha_force", y[1]), ("ha_position", x[0]),
                       ("eha_position", x[3]), ("ha_pressure", x[2]), ("eha_pressure", x[5]),
                       ("surface_position", y[2]), ("reference_position", c.reference_position), ("load", f_l),
                       ("ha_current", c.ha_current), ("eha_voltage", c.eha_voltage)):
            out[key][k] = v
        w = np.array([c.ha_current, c.eha_voltage, f_l])
        x = step_map(x, w, w)
    out["force_fighting"] = out["ha_force"] - out["eha_force"]
    out["commands"] = cmds
    return out


def trajectory_samples(eha, n: int, demand: float = STEP) -> np.ndarray:
    w, z = trajectory_parameters({}, eha)
    gen = TrajectoryGenerator(w, z, DT)
    return np.array([gen.step(demand).position for _ in range(n)])


def summary(run: dict, x_tr: np.ndarray) -> dict[str, float]:
    t, ef = run["t"], run["force_fighting"]
    on = np.flatnonzero(np.abs(run["load"]) > 1e-6)
    before = t < t[on[0]]
    window = (t >= t[on[0]]) & (t <= t[on[-1]])
    i = int(np.argmax(np.abs(ef[window])))
    dev = np.abs(run["surface_position"] - x_tr)[t >= 1.0]
    return {"initial": float(np.max(np.abs(ef[before]))), "extremum": float(ef[window][i]),
            "deviation": float(dev.max()), "deviation_rms": float(np.sqrt(np.mean(dev ** 2)))}


SCENARIOS = {"square": LoadProfile(profile="square", stop=5.0), "sine": LoadProfile(profile="sine")}
CONTROLLERS = {"pid": lambda: PIDBaseline(DT), "fuzzy": lambda: IntegratedFuzzy(DT)}
REGISTRY_NAMES = {"pid": "pid", "fuzzy": "integrated_fuzzy"}


@pytest.fixture(scope="module")
def runs(models):
    """PID and integrated fuzzy under both loads (5 s each), with the metrics of Tables 6 and 7."""
    x_tr = trajectory_samples(models[1], round(5.0 / DT) + 1)
    mono = project_runner()
    out = {}
    for scenario, load in SCENARIOS.items():
        for name, make in CONTROLLERS.items():
            if mono is not None:
                tr = mono.simulate(mono.System.from_file(None, scenario), REGISTRY_NAMES[name], duration=5.0)
                r = {k: np.asarray(tr[k]) for k in ("t", "force_fighting", "load", "surface_position")}
            else:
                r = closed_loop(make(), load, models)
            out[scenario, name] = (r, summary(r, x_tr))
    return out


# ---------------------------------------------------------------------------------------------
# Eq. (13) filters and the state-variable filter


@pytest.mark.parametrize("fc, measured", [(20.0, 19.987), (79.0, 78.214)])
def test_eq13_lowpass_dc_gain_and_cutoff(fc, measured):
    lp = SecondOrderFilter(2 * math.pi * fc, 1 / math.sqrt(2), DT)
    assert abs(lp.frequency_response(0.0)[0]) == pytest.approx(1.0, abs=1e-12)
    f3 = brentq(lambda f: abs(lp.frequency_response(f)[0]) - 1 / math.sqrt(2), 1.0, 400.0)
    # the ZOH equivalent at 1 kHz: -3 dB within 1.1 % of the continuous cut-off (measured 19.987 / 78.214 Hz)
    assert f3 == pytest.approx(measured, abs=0.01)
    assert abs(f3 - fc) / fc < 0.011
    mag = np.abs(lp.frequency_response(np.linspace(0.0, 400.0, 801)))
    assert np.all(np.diff(mag) <= 1e-12), "Butterworth: no resonance peak"
    assert abs(SecondOrderFilter(2 * math.pi * fc, 1 / math.sqrt(2), DT, gain=2.0).frequency_response(0.0)[0]) \
        == pytest.approx(2.0)


def test_filter_step_matches_its_frequency_response():
    lp = SecondOrderFilter(2 * math.pi * 20.0, 1 / math.sqrt(2), DT)
    f = 30.0
    k = np.arange(4000)
    y = np.array([lp.step(math.sin(2 * math.pi * f * kk * DT)) for kk in k])
    h = lp.frequency_response(f)[0]
    want = np.abs(h) * np.sin(2 * math.pi * f * k * DT + np.angle(h))
    np.testing.assert_allclose(y[2000:], want[2000:], atol=1e-9)


def test_filter_sampled_step_response_is_exact():
    w, z = 2 * math.pi * 20.0, 1 / math.sqrt(2)
    lp = SecondOrderFilter(w, z, DT)
    y = np.array([lp.step(1.0) for _ in range(200)])
    t = np.arange(200) * DT
    wd = w * math.sqrt(1 - z * z)
    exact = 1 - np.exp(-z * w * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    np.testing.assert_allclose(y, exact, atol=1e-12)


def test_state_variable_filter_derivatives_and_lag():
    svf = StateVariableFilter(2 * math.pi * 8.0, 1 / math.sqrt(2), DT)
    assert svf.lag == pytest.approx(2 / math.sqrt(2) / (2 * math.pi * 8.0))
    rate = 3e7  # Pa/s ramp
    for k in range(3000):
        y, dy, ddy = svf.step(rate * k * DT)
    t = 2999 * DT
    # the held ramp is the ramp delayed by dt/2 plus a zero-mean sawtooth the filter attenuates
    assert dy == pytest.approx(rate, rel=1e-3)
    # d2y/dt2 is the filter equation with the newest sample: it sees the half-sample lead of u[k]
    assert ddy == pytest.approx((2 * math.pi * 8.0) ** 2 * rate * DT / 2, rel=0.02)
    assert y == pytest.approx(rate * (t - svf.lag - DT / 2), rel=1e-4)


def test_leakage_lead_removes_the_integrated_lag():
    """After a pressure step, the plain filter's integrated error is its lag (it would integrate into rod
    position through the leakage term); with the lead P_f + lag dP_f/dt it vanishes."""
    svf = StateVariableFilter(2 * math.pi * 8.0, 1 / math.sqrt(2), DT)
    svf.reset(0.0)
    plain = lead = 0.0
    for _ in range(2000):
        y, dy, _ = svf.step(1.0)
        plain += (1.0 - y) * DT
        lead += (1.0 - (y + svf.lag * dy)) * DT
    assert plain == pytest.approx(svf.lag + 0.5 * DT, rel=0.02)   # + half a sample of the ZOH
    assert abs(lead) < 0.04 * svf.lag


# ---------------------------------------------------------------------------------------------
# trajectory generator


def test_trajectory_frequency_derived_from_the_eha(models):
    eha = models[1]
    w, z = trajectory_parameters({}, eha)
    assert w == pytest.approx(eha.B_me / (10 * eha.J_m))
    assert w == pytest.approx(9.86, abs=0.01)
    assert z == 1.0
    assert eha_reference_frequency(eha, 5.0) == pytest.approx(2 * w)
    assert trajectory_parameters({"trajectory.frequency": 15.0, "trajectory.damping": 0.8}, eha) == (15.0, 0.8)


@pytest.mark.parametrize("zeta", [1.0, 0.6])
def test_trajectory_is_the_exact_zoh_response(zeta):
    w = 9.86
    gen = TrajectoryGenerator(w, zeta, DT)
    s = [gen.step(STEP) for _ in range(1500)]
    t = np.arange(1500) * DT
    if zeta == 1.0:
        x = STEP * (1 - (1 + w * t) * np.exp(-w * t))
        v = STEP * w * w * t * np.exp(-w * t)
    else:
        wd = w * math.sqrt(1 - zeta ** 2)
        e = np.exp(-zeta * w * t)
        x = STEP * (1 - e * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t)))
        v = STEP * w / math.sqrt(1 - zeta ** 2) * e * np.sin(wd * t)
    a = w * w * (STEP - x) - 2 * zeta * w * v
    np.testing.assert_allclose([p.position for p in s], x, atol=1e-14)
    np.testing.assert_allclose([p.velocity for p in s], v, atol=1e-13)
    np.testing.assert_allclose([p.acceleration for p in s], a, atol=1e-11)
    # means over the period land exactly on the next sample
    np.testing.assert_allclose(np.cumsum([p.mean_velocity for p in s])[:-1] * DT, x[1:], atol=1e-14)
    np.testing.assert_allclose(np.cumsum([p.mean_acceleration for p in s])[:-1] * DT, v[1:], atol=1e-12)


def test_trajectory_restart_from_a_state():
    gen = TrajectoryGenerator(9.86, 1.0, DT)
    gen.reset(0.01, 0.05)
    s = gen.step(0.01)
    assert (s.position, s.velocity) == (0.01, 0.05)
    assert s.acceleration == pytest.approx(-2 * 9.86 * 0.05)


# ---------------------------------------------------------------------------------------------
# feed-forward laws: exact inverses of the plant models


def test_ha_feedforward_inverts_the_valve_and_cylinder(models):
    ha = models[0]
    m = ha_model(ha)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, v, p, dp = rng.uniform(-0.05, 0.05), rng.uniform(-0.2, 0.2), rng.uniform(-2e7, 2e7), rng.uniform(-1e9, 1e9)
        i = ha_feedforward_current(ha, v, dp, p)
        xd = x - ha.cyl.A * p / ha.cyl.K  # any surface position: the pressure equation does not see it
        d = m.derivative(np.array([x, v, p]), np.array([i, xd]))
        assert d[2] == pytest.approx(dp, rel=1e-9, abs=1e-3)
    # Eq. (10) literally: (A v + (V/4E s + K_ce) P) / (K_i K_q)
    assert ha_feedforward_current(ha, 0.1, 2e8, 5e6) == pytest.approx(
        (ha.cyl.A * 0.1 + ha.cyl.V / (4 * ha.cyl.E) * 2e8 + ha.K_ce * 5e6) / (ha.K_i * ha.K_q))


def test_eha_feedforward_inverts_motor_pump_and_cylinder(models):
    eha = models[1]
    m = eha_model(eha)
    c = eha.cyl
    rng = np.random.default_rng(5)
    for _ in range(50):
        x, v, a = rng.uniform(-0.05, 0.05), rng.uniform(-0.2, 0.2), rng.uniform(-5, 5)
        p, dp, ddp = rng.uniform(-2e7, 2e7), rng.uniform(-1e9, 1e9), rng.uniform(-1e11, 1e11)
        w = (c.A * v + c.V / (4 * c.E) * dp + c.C_l * p) / eha.V_p
        dw = (c.A * a + c.V / (4 * c.E) * ddp + c.C_l * dp) / eha.V_p
        u = eha_feedforward_voltage(eha, v, a, dp, ddp, p, dp)
        d = m.derivative(np.array([x, v, p, w]), np.array([u, x]))
        assert d[2] == pytest.approx(dp, rel=1e-9, abs=1e-3)     # flow balance: the cylinder moves at v
        assert d[3] == pytest.approx(dw, rel=1e-9, abs=1e-6)     # motor: the speed follows w*


def test_feedforward_alone_tracks_the_trajectory(models):
    """Feed-forward alone (FPTC and FFTC off), nominal plant, 30 mm step, no load: both rods stay within
    0.2 mm of X_tr (measured 0.157 mm HA, 0.144 mm EHA; 0.5 % of the step). Without the pressure terms the
    rods end up more than 20 mm from X_tr (the leakage under the K_d spring load is not compensated)."""
    ha, eha, _ = models
    n = round(2.0 / DT) + 1
    x_tr = trajectory_samples(eha, n)
    off = {"fptc.enable": False, "fftc.enable": False}
    r = closed_loop(IntegratedFuzzy(DT, off), LoadProfile(), models, duration=2.0)
    np.testing.assert_allclose(r["reference_position"], x_tr)
    err_h = np.abs(r["ha_position"] - x_tr).max()
    err_e = np.abs(r["eha_position"] - x_tr).max()
    assert err_h < 2e-4 and err_e < 2e-4
    assert abs(r["ha_position"][-1] - STEP) < 2e-4 and abs(r["eha_position"][-1] - STEP) < 2e-4
    r0 = closed_loop(IntegratedFuzzy(DT, {**off, "feedforward.pressure_compensation": False}), LoadProfile(), models,
                     duration=2.0)
    assert np.abs(r0["ha_position"] - x_tr).max() > 0.02


# ---------------------------------------------------------------------------------------------
# closed loop on the monolithic plant against the PID baseline (Tables 6 and 7)


def test_runner_reproduces_the_pid_rows(runs):
    sq, si = runs["square", "pid"], runs["sine", "pid"]
    assert sq[1]["initial"] == pytest.approx(8297, abs=2)
    assert sq[0]["force_fighting"].min() == pytest.approx(-6831, abs=2)   # paper -6800 (load onset)
    assert abs(sq[1]["extremum"]) < 6850                                # +6843 at the release at 4 s
    assert si[1]["extremum"] == pytest.approx(-4456, abs=2)


def test_initial_force_fighting_at_most_5_percent_of_pid(runs):
    pid, fuzzy = runs["square", "pid"][1]["initial"], runs["square", "fuzzy"][1]["initial"]
    assert fuzzy <= 0.05 * pid          # measured 215 N vs 8297 N: 2.6 %
    assert runs["sine", "fuzzy"][1]["initial"] == pytest.approx(fuzzy)


def test_square_load_force_fighting_reduced_at_least_79_percent(runs):
    pid, fuzzy = runs["square", "pid"][1]["extremum"], runs["square", "fuzzy"][1]["extremum"]
    assert 1 - abs(fuzzy) / abs(pid) >= 0.79   # paper 79.4 %; measured -981 N vs -6831 N: 85.6 %


def test_sine_load_force_fighting_reduced_at_least_90_percent(runs):
    pid, fuzzy = runs["sine", "pid"][1]["extremum"], runs["sine", "fuzzy"][1]["extremum"]
    assert 1 - abs(fuzzy) / abs(pid) >= 0.90   # paper 91 %; measured -153 N vs -4456 N: 96.6 %


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_surface_follows_the_trajectory_better_than_pid_under_load(runs, scenario):
    pid, fuzzy = runs[scenario, "pid"][1], runs[scenario, "fuzzy"][1]
    assert fuzzy["deviation"] < pid["deviation"]
    assert fuzzy["deviation_rms"] < pid["deviation_rms"]
    assert fuzzy["deviation"] < 1e-3   # measured 0.79 mm (square), 0.23 mm (sine) vs PID 4.8 / 6.8 mm


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_commands_are_the_sum_of_their_components(models, scenario):
    lim = Limits()
    cmds = closed_loop(IntegratedFuzzy(DT), SCENARIOS[scenario], models)["commands"]
    for c in cmds:
        fields = c.as_dict()
        assert all(math.isfinite(v) for v in fields.values() if not isinstance(v, bool))
        assert (c.ha_current, c.ha_saturated) == saturate(c.ha_feedforward + c.ha_feedback + c.ha_force_fighting,
                                                          lim.servo_current)
        assert (c.eha_voltage, c.eha_saturated) == saturate(
            c.eha_feedforward + c.eha_feedback + c.eha_force_fighting, lim.motor_voltage)
    # the trajectory is feasible: no saturation in the paper's scenarios (peak |U_e| ~ 271 V of 540 V)
    assert not any(c.ha_saturated or c.eha_saturated for c in cmds)
    assert max(abs(c.eha_voltage) for c in cmds) < 0.6 * lim.motor_voltage
    assert any(c.ha_force_fighting != 0.0 for c in cmds) and any(c.eha_feedback != 0.0 for c in cmds)


def test_robust_to_the_transmission_stiffness(models):
    """The same parameters stay stable and keep the initial force fighting small from K = 1e6 to 1e9 N/m."""
    ha, eha, surface = models
    for k in (1e6, 1e7, 1e9):
        hk = dataclasses.replace(ha, cyl=dataclasses.replace(ha.cyl, K=k))
        ek = dataclasses.replace(eha, cyl=dataclasses.replace(eha.cyl, K=k))
        r = closed_loop(IntegratedFuzzy(DT, ha=ha, eha=eha), SCENARIOS["square"], (hk, ek, surface), duration=3.0)
        ef = r["force_fighting"]
        assert np.abs(ef[r["t"] < 1.0]).max() < 300.0
        assert np.abs(ef[r["t"] > 2.8]).max() < 100.0


# ---------------------------------------------------------------------------------------------
# Controller protocol


def test_specs_have_defaults_units_and_reasons():
    names = [s.name for s in INTEGRATED_SPECS]
    assert len(names) == len(set(names))
    assert not set(names) & {s.name for s in PID_SPECS + LIMIT_SPECS}
    for s in INTEGRATED_SPECS:
        assert s.default is not None and s.unit and len(s.description) > 10, s.name
        assert s.check(None, "test") == s.default


@pytest.mark.parametrize("values, match", [
    ({"fftc.error_scale": -1.0}, "fftc.error_scale"),
    ({"fuzzy.inference": "sugeno"}, "fuzzy.inference"),
    ({"trajectory.damping": 0.0}, "trajectory.damping"),
    ({"feedforward.pressure_filter.frequency": "fast"}, "pressure_filter"),
    ({"feedforward.leakage_pressure": "mean"}, "feedforward.leakage_pressure"),
])
def test_bad_parameters_are_rejected(values, match):
    with pytest.raises(ParameterError, match=match):
        IntegratedFuzzy(DT, values)


def test_inverted_gain_range_is_rejected():
    with pytest.raises(ValueError, match="fptc.ha.kp_min"):
        IntegratedFuzzy(DT, {"fptc.ha.kp_min": 0.9})


def test_nominal_models_come_from_the_values(models):
    """The node passes its parameters; the plant values there (ha.*, eha.*) are the feed-forward's models."""
    ha, eha, _ = models
    assert IntegratedFuzzy(DT).ha_model == ha and IntegratedFuzzy(DT).eha_model == eha
    values = {f"ha.{k}": v for k, v in {
        "servo_valve.opening_gain": 2 * ha.K_i, "servo_valve.flow_gain": ha.K_q, "servo_valve.pressure_gain": ha.K_c,
        "cylinder.area": ha.cyl.A, "cylinder.bulk_modulus": ha.cyl.E, "cylinder.volume": ha.cyl.V,
        "cylinder.rod_mass": ha.cyl.m, "cylinder.viscous_damping": ha.cyl.B, "cylinder.leakage": ha.cyl.C_l,
        "transmission_stiffness": ha.cyl.K}.items()}
    other = IntegratedFuzzy(DT, values, eha=eha)
    assert other.ha_model.K_i == pytest.approx(2 * ha.K_i)
    assert other.eha_model == eha
    m = _measurement()
    assert other.step(m).ha_feedforward == pytest.approx(0.5 * IntegratedFuzzy(DT).step(m).ha_feedforward)


def _measurement(t=0.0, **kw) -> Measurement:
    base = dict(t=t, demand=STEP, ha_position=0.0, ha_velocity=0.0, ha_pressure=0.0, ha_force=0.0,
                eha_position=0.0, eha_velocity=0.0, eha_pressure=0.0, eha_force=0.0, surface_position=0.0,
                surface_velocity=0.0)
    base.update(kw)
    return Measurement(**base)


def test_reset_forgets_everything(models):
    ctrl = IntegratedFuzzy(DT)
    a = closed_loop(ctrl, SCENARIOS["square"], models, duration=1.3)
    ctrl.reset()
    b = closed_loop(ctrl, SCENARIOS["square"], models, duration=1.3)
    np.testing.assert_array_equal(a["ha_current"], b["ha_current"])
    np.testing.assert_array_equal(a["eha_voltage"], b["eha_voltage"])


@pytest.mark.parametrize("values", [{}, {"feedforward.leakage_pressure": "common"}])
def test_align_is_bumpless(models, values):
    """Run the PID for 0.5 s, then hand over: the integrated controller's first command equals the PID's
    last one, and the run continues without a jump."""
    ha, eha, surface = models

    class Switch:
        name = "switch"

        def __init__(self):
            self.pid, self.fuzzy, self.k, self.last = PIDBaseline(DT), IntegratedFuzzy(DT, values), 0, None
            self.handover = None

        def step(self, m):
            if self.k < 500:
                c = self.pid.step(m)
            else:
                if self.k == 500:
                    self.fuzzy.align(m, self.last)
                c = self.fuzzy.step(m)
                if self.k == 500:
                    self.handover = (self.last, c)
            self.k += 1
            self.last = c
            return c

    sw = Switch()
    r = closed_loop(sw, LoadProfile(), models, duration=1.5)
    prev, first = sw.handover
    assert first.ha_current == pytest.approx(prev.ha_current, abs=1e-12)
    assert first.eha_voltage == pytest.approx(prev.eha_voltage, abs=1e-9)
    di, du = np.abs(np.diff(r["ha_current"])), np.abs(np.diff(r["eha_voltage"]))
    assert di[499:510].max() < 3 * di[480:499].max() + 1e-4
    assert du[499:510].max() < 3 * du[480:499].max() + 1.0
    # and it then removes the force fighting the PID left (the transfer term decays in 0.1 s)
    before = np.abs(r["force_fighting"][450:500]).max()
    assert before > 500.0
    assert np.abs(r["force_fighting"][-300:]).max() < 0.25 * before


def test_integrators_do_not_wind_up_while_saturated(models):
    """Tight limits saturate both actuators after the step: each integral is frozen while its actuator is
    clipped in the direction it would push."""
    ctrl = IntegratedFuzzy(DT, limits=Limits(servo_current=0.04, motor_voltage=200.0))
    ha, eha, surface = models
    full = assemble(ha_model(ha), eha_model(eha), surface_model(surface))
    sm = discretize(full, DT)
    x = np.zeros(full.A.shape[0])
    frozen = 0
    for k in range(1500):
        y = full.output(x, np.zeros(3))
        m = _measurement(k * DT, ha_position=x[0], ha_velocity=x[1], ha_pressure=x[2], ha_force=y[0],
                         eha_position=x[3], eha_velocity=x[4], eha_pressure=x[5], eha_force=y[1],
                         surface_position=y[2], surface_velocity=y[3])
        ih, ie = ctrl.ha_fptc.integral, ctrl.eha_fptc.integral
        c = ctrl.step(m)
        e_h = c.reference_position - m.ha_position
        if c.ha_saturated and math.copysign(1, c.ha_current) * e_h > 0:
            assert ctrl.ha_fptc.integral == ih
            frozen += 1
        if c.eha_saturated and math.copysign(1, c.eha_voltage) * (c.reference_position - m.eha_position) > 0:
            assert ctrl.eha_fptc.integral == ie
            frozen += 1
        w = np.array([c.ha_current, c.eha_voltage, 0.0])
        x = sm(x, w, w)
    assert frozen > 50
    assert abs(x[7] - STEP) < 1e-3  # and it still gets there


def test_command_fields_and_name():
    ctrl = IntegratedFuzzy(DT)
    assert ctrl.name == "integrated_fuzzy"
    c = ctrl.step(_measurement())
    assert isinstance(c, Command)
    assert c.reference_position == 0.0 and c.reference_velocity == 0.0
    assert c.reference_acceleration == pytest.approx(trajectory_parameters({}, ctrl.eha_model)[0] ** 2 * STEP)
    assert c.eha_feedforward > 0 and c.ha_feedforward > 0   # the step starts both actuators at once


def test_feedforward_classes_match_the_laws(models):
    ha, eha, _ = models
    fh = HAFeedforward(ha, DT, leakage_lead=False)
    fe = EHAFeedforward(eha, DT, leakage_lead=False)
    fh.reset(4e6)
    fe.reset(4e6)
    assert fh.step(0.1, 4e6) == pytest.approx(ha_feedforward_current(ha, 0.1, 0.0, 4e6))
    assert fe.step(0.1, 2.0, 4e6) == pytest.approx(eha_feedforward_voltage(eha, 0.1, 2.0, 0.0, 0.0, 4e6, 0.0))


def test_common_mode_pressures_share_the_load():
    """Each actuator's pressure with the load the two carry shared equally: equal forces, the same load."""
    ah, ae = 1.5e-3, 1.0e-3
    ph, pe = common_mode_pressures(ah, ae, 6e6, 2e6)
    assert ah * ph == pytest.approx(ae * pe)
    assert ah * ph + ae * pe == pytest.approx(ah * 6e6 + ae * 2e6)
    assert common_mode_pressures(1.47e-3, 1.47e-3, 4e6, 4e6) == (4e6, 4e6)   # no force fighting: unchanged


def test_leakage_terms_on_their_own_pressure(models):
    """Built with ``separate_leakage``, the leakage terms compensate the pressure given for them and the other
    terms the actuator's own: with the two equal it is the own-pressure law, at rest the static laws."""
    ha, eha, _ = models
    own_h, own_e = HAFeedforward(ha, DT), EHAFeedforward(eha, DT)
    sep_h, sep_e = HAFeedforward(ha, DT, separate_leakage=True), EHAFeedforward(eha, DT, separate_leakage=True)
    for ff in (own_h, own_e, sep_h, sep_e):
        ff.reset(4e6)
    for p in (4e6, 5e6, 3e6, 3e6):
        assert sep_h.step(0.1, p, p) == own_h.step(0.1, p)
        assert sep_e.step(0.1, 2.0, p, p) == own_e.step(0.1, 2.0, p)
    sep_h.reset(6e6, 4e6)
    sep_e.reset(6e6, 4e6)
    assert sep_h.step(0.0, 6e6, 4e6) == pytest.approx((ha.K_c * 6e6 + ha.cyl.C_l * 4e6) / (ha.K_i * ha.K_q))
    assert sep_e.step(0.0, 0.0, 6e6, 4e6) == pytest.approx(
        eha.R_e / eha.K_m * (eha.B_me * eha.cyl.C_l * 4e6 / eha.V_p + eha.V_p * 6e6))


def test_split_step_mean_extrapolates_the_ha_extra_leakage(models):
    """With the HA's modelled leakage above the EHA's, its extra part is compensated with the period mean
    P_k + (P_k - P_(k-1))/2 of the pressure; with equal leakages the option changes nothing."""
    ha, eha, _ = models
    leaky = dataclasses.replace(ha, cyl=dataclasses.replace(ha.cyl, C_l=2.0 * eha.cyl.C_l))
    plain = HAFeedforward(leaky, DT, other_leakage=eha.cyl.C_l)
    mean = HAFeedforward(leaky, DT, other_leakage=eha.cyl.C_l, split_step_mean=True)
    equal = [HAFeedforward(ha, DT, other_leakage=eha.cyl.C_l, split_step_mean=s) for s in (False, True)]
    for ff in (plain, mean, *equal):
        ff.reset(4e6)
    assert mean.step(0.1, 4e6) == pytest.approx(plain.step(0.1, 4e6), rel=1e-12)   # no change yet
    extra = (leaky.cyl.C_l - eha.cyl.C_l) / (ha.K_i * ha.K_q)
    assert mean.step(0.1, 5e6) - plain.step(0.1, 5e6) == pytest.approx(extra * 0.5e6, rel=1e-6)
    for p in (4e6, 5e6, 3e6):
        assert equal[0].step(0.1, p) == equal[1].step(0.1, p)


def _square(over):
    from actuation_bringup.monolithic import System, simulate, trace_metrics

    return trace_metrics(simulate(System.from_file(None, "square", overrides=over), "integrated_fuzzy",
                                  duration=5.0))


LEAK_X2_KNOWN = {"ha_plant": {"ha.cylinder.leakage": 2e-11}, "sync_controller": {"ha.cylinder.leakage": 2e-11}}
EF_METRICS = ("ef_peak_before_load", "ef_extremum_under_load", "ef_rms_under_load", "ef_rms")


def test_ha_leakage_x2_known_to_the_controller_within_10_percent_of_the_nominal_plant():
    """Issue 14 item 3 without identification error: the HA's leakage doubled in plant and model, square load.
    With ``feedforward.leakage_split_step_mean`` (default) every force-fighting metric is within 10 % of the
    nominal plant's (measured 223 / -1077 / 142 / 138 N against 215 / -981 / 133 / 130 N); without it the
    extra leakage's half sample of lag leaves 1.30-1.49 x (280 / -1464 / 184 / 175 N)."""
    nominal, after = _square({}), _square(LEAK_X2_KNOWN)
    sampled = _square({node: {**v, "feedforward.leakage_split_step_mean": False} if node == "sync_controller" else v
                       for node, v in LEAK_X2_KNOWN.items()})
    assert nominal["ef_peak_before_load"] == pytest.approx(215.0, abs=1.0)   # the paper's reading, unchanged
    for k in EF_METRICS:
        assert abs(after[k] / nominal[k] - 1.0) <= 0.10, (k, after[k], nominal[k])
        assert abs(sampled[k] / nominal[k]) > 1.25, (k, sampled[k], nominal[k])


def test_common_mode_leakage_pressure_leaves_the_force_fighting_to_the_leakage():
    """``feedforward.leakage_pressure: common``: the differential (force-fighting) part of the pressures is not
    compensated, so the leakage damps it: square-load force fighting on the nominal plant 215 -> 121 N before
    the load, -981 -> -824 N under it, and with the HA's leakage doubled and known not above that."""
    common = {"feedforward.leakage_pressure": "common"}
    nominal = _square({"sync_controller": common})
    leak = _square({**LEAK_X2_KNOWN, "sync_controller": {**LEAK_X2_KNOWN["sync_controller"], **common}})
    assert nominal["ef_peak_before_load"] == pytest.approx(121.0, rel=0.02)
    assert nominal["ef_extremum_under_load"] == pytest.approx(-824.0, rel=0.02)
    for k in EF_METRICS:
        assert abs(leak[k]) <= abs(nominal[k]), (k, leak[k], nominal[k])
