"""identify: physical parameters from bags of the distributed system (every node its own process).

The plant of the recorded run is perturbed by known amounts (+-20 %); ``identify`` runs as a user
runs it (its own process, the documented options) and must give the identifiable quantities
within 2 % with 95 % intervals that cover the truth, say what it cannot identify in a badly
excited bag instead of returning numbers, and refuse a bag without a needed topic in one line.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from actuation_core.params import default_params_file, load_section, subtree
from actuation_core.ros import loopback_env
from bags.identification import GROUPS

#: the perturbed plant: ROS parameter of each node -> factor on its Table 5 value
PERTURBED = {
    "ha_plant": {"ha.servo_valve.flow_gain": 1.2, "ha.servo_valve.pressure_gain": 0.8, "ha.cylinder.leakage": 1.2,
                 "ha.cylinder.bulk_modulus": 0.8, "ha.cylinder.viscous_damping": 1.2},
    "eha_plant": {"eha.cylinder.leakage": 0.8, "eha.cylinder.bulk_modulus": 1.2, "eha.cylinder.viscous_damping": 0.8,
                  "eha.motor.resistance": 1.2, "eha.motor.torque_constant": 0.8, "eha.motor.back_emf_constant": 1.2,
                  "eha.motor.inertia": 0.8},
    "surface_plant": {"surface.mass": 1.2, "surface.damping": 0.8, "surface.aero_stiffness": 1.2},
}
#: the issue's targets: quantity keys per part that must come within 2 %
TARGETS = {"ha": ("Kce", "KqKi", "EV", "B"), "eha": ("Cl", "EV", "B", "Re/Km"), "surface": ("Bd",)}


def _true_values() -> dict[str, dict[str, float]]:
    base = default_params_file()
    out = {}
    for node, factors in PERTURBED.items():
        values = load_section(base, node)
        values.update({k: values[k] * f for k, f in factors.items()})
        out[node] = values
    return out


def _truth(group: str) -> dict[str, float]:
    node = {"ha": "ha_plant", "eha": "eha_plant", "surface": "surface_plant"}[group]
    values = _true_values()[node]
    q = GROUPS[group].to_quantities(subtree(values, GROUPS[group].prefix) if group != "surface" else values)
    for key, (_, _, powers) in GROUPS[group].derived.items():
        q[key] = math.prod(q[k] ** p for k, p in powers.items())
    return q


def _identify(*args: str, timeout: float = 900.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bags.identify", *args], capture_output=True, text=True,
                          timeout=timeout, env=loopback_env(0))


@pytest.fixture(scope="module")
def perturbed_bag(tmp_path_factory):
    from actuation_bringup.runner import RunConfig, run_scenario

    tmp = tmp_path_factory.mktemp("ident")
    bag = tmp / "perturbed"
    extra = {node: {k: v for k, v in _true_values()[node].items() if k in PERTURBED[node]} for node in PERTURBED}
    res = run_scenario(RunConfig(scenario="identification", controller="pid", duration=5.0, record=bag, out_dir=tmp,
                                 quiet=True, extra=extra))
    assert res.ok, res.message
    return bag


@pytest.fixture(scope="module")
def identified(perturbed_bag):
    out = perturbed_bag.parent / "identified"
    res = _identify(str(perturbed_bag), "--output-dir", str(out))
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "identification.json").read_text()), res


def test_identification_recovers_the_perturbed_plant_within_2_percent(identified):
    out, doc, res = identified
    rows = []
    for group, keys in TARGETS.items():
        g = doc["groups"][group]
        truth = _truth(group)
        assert g["rank"] == g["quantities"], (group, g["rank"])
        est = {e["key"]: e for e in g["estimates"] + g["derived"]}
        for key in keys:
            e = est[key]
            assert e["identified"], (group, key, e["reason"])
            err = e["estimate"] / truth[key] - 1.0
            rows.append((group, e["symbol"], truth[key], e["estimate"], err, e["rel_halfwidth"]))
            assert abs(err) < 0.02, (group, key, err)
            assert e["low"] <= truth[key] <= e["high"], (group, key, e["low"], truth[key], e["high"])
        # every quantity it says it identified is right and its interval covers the truth
        for e in g["estimates"]:
            if e["identified"] and e["key"] in truth:
                assert abs(e["estimate"] / truth[e["key"]] - 1.0) < 0.02, (group, e["key"])
                assert e["low"] <= truth[e["key"]] <= e["high"], (group, e["key"], e["low"], truth[e["key"]],
                                                                   e["high"])
    for r in rows:
        print("%-8s %-12s truth %-12.6g estimate %-12.6g error %+.2e  95 %% +-%.2e" % r)
    # the perturbation is far outside the intervals: the prior would not have passed
    ha = {e["key"]: e for e in doc["groups"]["ha"]["estimates"]}
    assert not ha["KqKi"]["low"] <= ha["KqKi"]["prior"] <= ha["KqKi"]["high"]
    md = (out / "identification.md").read_text()
    assert "| K_q K_i |" in md and "Jacobian rank 7 of 7" in md
    for png in ("ha.png", "eha.png", "surface.png"):
        assert (out / png).stat().st_size > 10_000


def test_identified_parameter_file_is_what_the_nodes_read(identified):
    from eha_plant.model import EHAParams
    from ha_plant.model import HAParams

    out, doc, _ = identified
    path = out / "identified.yaml"
    ctrl = load_section(path, "sync_controller")
    ha, eha = HAParams.from_values(subtree(ctrl, "ha.")), EHAParams.from_values(subtree(ctrl, "eha."))
    true_ha = _true_values()["ha_plant"]
    assert ha.K_q * ha.K_i == pytest.approx(true_ha["ha.servo_valve.flow_gain"] * true_ha["ha.servo_valve.opening_gain"],
                                            rel=0.02)
    assert ha.K_c + ha.cyl.C_l == pytest.approx(true_ha["ha.servo_valve.pressure_gain"] + true_ha["ha.cylinder.leakage"],
                                                rel=0.02)
    assert eha.R_e / eha.K_m == pytest.approx(_truth("eha")["Re/Km"], rel=0.02)
    # the plants keep the base file's values: only the controller's nominal model changes
    assert load_section(path, "ha_plant") == load_section(default_params_file(), "ha_plant")
    text = path.read_text()
    assert "# identified: K_q K_i" in text and "base value: only E/V enters the equations" in text


def test_badly_excited_bag_is_reported_as_not_identifying(tmp_path):
    """Constant demand, no load: nothing moves, so nothing can be identified; no numbers come out."""
    from actuation_bringup.runner import RunConfig, run_scenario

    bag = tmp_path / "constant"
    res = run_scenario(RunConfig(scenario="step", controller="pid", duration=2.0, record=bag, out_dir=tmp_path,
                                 quiet=True, extra={"sync_controller": {"demand.profile": "none"}}))
    assert res.ok, res.message
    out = tmp_path / "id"
    r = _identify(str(bag), "--output-dir", str(out), "--groups", "ha", "eha", "--no-plots")
    assert r.returncode == 1, r.stderr
    assert "NOT identified" in r.stderr and "K_q K_i" in r.stderr
    doc = json.loads((out / "identification.json").read_text())
    for group in ("ha", "eha"):
        g = doc["groups"][group]
        assert g["rank"] == 0
        assert all(not e["identified"] and e["estimate"] is None and e["low"] is None for e in g["estimates"])
        assert all("not excited" in e["reason"] for e in g["estimates"])
    text = (out / "identified.yaml").read_text()
    assert "NOT identified, base value kept" in text
    ctrl = load_section(out / "identified.yaml", "sync_controller")
    assert subtree(ctrl, "ha.") == subtree(load_section(default_params_file(), "sync_controller"), "ha.")


def test_a_record_that_cannot_be_trusted_is_refused(perturbed_bag, tmp_path):
    """The bag of the fixture with one /ha/state message recorded twice (as a second publisher's sample with a stamp
    of the run's own would be: the recorder records every publisher). The fit takes one sample per stamp, so it could
    fit the stranger's. Before: identified without a word. Now: exit 2 with the verdict's reasons, nothing written."""
    from rosbags.highlevel import AnyReader

    from bags.bagio import BagWriter
    from bags.msgdefs import full_definition, type_hash

    copy = tmp_path / "tampered"
    w = BagWriter(copy)
    with AnyReader([perturbed_bag]) as r:
        ids = {c.id: w.add_topic(c.topic, c.msgtype, definition=full_definition(c.msgtype),
                                 type_hash=type_hash(c.msgtype)) for c in r.connections}
        n = 0
        for c, t, raw in r.messages():
            w.write(ids[c.id], t, raw, t)
            n += c.topic == "/ha/state"
            if c.topic == "/ha/state" and n == 2000:
                w.write(ids[c.id], t, raw, t)
    w.close()
    res = _identify(str(copy), "--groups", "ha", "--output-dir", str(tmp_path / "out"), timeout=300)
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert "cannot be trusted for identification (verdict invalid" in last and "record_duplicate_stamps" in last, last
    assert not (tmp_path / "out").exists()


def test_bag_without_a_needed_topic_gets_one_line(tmp_path):
    from bags.bagio import BagWriter
    from bags.msgdefs import full_definition, type_hash

    bag = tmp_path / "partial"
    w = BagWriter(bag)
    for topic, typ in (("/surface/state", "interfaces/msg/SurfaceState"), ("/ha/state", "interfaces/msg/ActuatorState")):
        w.add_topic(topic, typ, definition=full_definition(typ), type_hash=type_hash(typ))
    w.close()
    r = _identify(str(bag), "--output-dir", str(tmp_path / "out"), timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "lacks" in lines[0] and "/eha/state" in lines[0] and lines[0].startswith("identify: error:")
    assert not (tmp_path / "out").exists()
    # the HA alone needs only what the bag has
    r = _identify(str(bag), "--groups", "ha", "--output-dir", str(tmp_path / "out2"), timeout=120)
    assert r.returncode == 2 and "too few" in r.stderr


def test_hermite_discretisation_is_exact_for_cubic_inputs():
    """discretize_poly with hermite_coefficients integrates a cubic input exactly (against a fine ODE solve)."""
    from scipy.integrate import solve_ivp

    from actuation_core.lti import LinearModel, discretize, discretize_poly, hermite_coefficients

    a = np.array([[0.0, 1.0], [-400.0, -3.0]])
    m = LinearModel(a, np.array([[0.0], [2.0]]), np.eye(2), np.zeros((2, 1)), ("x", "v"), ("u",), ("x", "v"))
    h = 0.01
    c = np.array([0.3, -2.0, 40.0, -700.0])           # u(t) = c0 + c1 t + c2 t^2 + c3 t^3
    u = lambda t: c[0] + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3   # noqa: E731
    du = lambda t: c[1] + 2 * c[2] * t + 3 * c[3] * t ** 2          # noqa: E731
    sol = solve_ivp(lambda t, x: a @ x + m.B[:, 0] * u(t), (0, h), [0.01, -0.2], rtol=1e-12, atol=1e-15,
                    method="DOP853")
    step = discretize_poly(m, h, 3)
    coeffs = [np.array([v]) for v in hermite_coefficients(u(0.0), du(0.0), u(h), du(h), h)]
    x1 = step(np.array([0.01, -0.2]), *coeffs)
    assert np.allclose(x1, sol.y[:, -1], rtol=1e-9, atol=1e-13)
    # the first-order hold is the same construction with order 1
    foh = discretize(m, h)
    assert np.allclose(foh.G0 + foh.G1, discretize_poly(m, h, 1).G[0])


def test_identification_scenario_flown_by_the_fcc_emulator(tmp_path):
    """The FCC profile of the identification scenario, flown by the example FCC over /fcc/demand (the load
    sweep from the scenario): the record identifies the HA and the EHA as well."""
    from actuation_bringup.fcc_profile import config_file, load_profile
    from actuation_bringup.runner import RunConfig, run_scenario

    profile = config_file("identification.yaml")
    bag = tmp_path / "fcc"
    res = run_scenario(RunConfig(scenario="identification", controller="pid", duration=6.0, record=bag,
                                 out_dir=tmp_path, quiet=True, fcc_profile=profile, fcc_summary=tmp_path / "fcc.json"))
    assert res.ok, res.message
    summary = json.loads((tmp_path / "fcc.json").read_text())
    assert summary["demands_rejected"] == 0
    demands = _read(bag, "/fcc/demand")
    expected = load_profile(profile)
    t0 = summary["profile_start_s"]
    sent = {round((_stamp(m) - t0) * expected.rate): m.position for m in demands if _stamp(m) >= t0 - 1e-9}
    assert len(sent) >= 0.9 * expected.duration * expected.rate
    assert all(abs(v - expected(k / expected.rate)) < 1e-12 for k, v in sent.items())
    out = tmp_path / "id"
    r = _identify(str(bag), "--output-dir", str(out), "--groups", "ha", "eha", "--no-plots")
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((out / "identification.json").read_text())
    ha = {e["key"]: e for e in doc["groups"]["ha"]["estimates"]}
    assert ha["KqKi"]["estimate"] == pytest.approx(ha["KqKi"]["prior"], rel=0.005)   # the nominal plant


def _read(bag, topic):
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)] if conns else []


def _stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def test_closed_loop_command(tmp_path):
    """`closed_loop --scenarios square`: the integrated fuzzy controller on the HA-leakage-x2 plant, before and
    after it is given the identified model (distributed runs): back within 10 % of the nominal plant's force
    fighting (issue 14, item 3; measured 1.039, 1.097 and 1.071 of it, 0.05-0.39 % of the excess left)."""
    # a controller setting (the default one: the numbers stay those of the docstring) goes to the nominal, before
    # and after runs, on the default off-nominal plant
    r = subprocess.run([sys.executable, "-m", "actuation_bringup.closed_loop", "--scenarios", "square", "--duration",
                        "3", "--out", str(tmp_path), "--set", "sync_controller.feedforward.leakage_pressure=own"],
                       capture_output=True, text=True, timeout=3600, env=loopback_env(0))
    assert r.returncode == 0, r.stderr[-3000:]
    session = next(tmp_path.glob("closed_loop-*"))
    doc = json.loads((session / "report.json").read_text())
    m = doc["metrics"]["square"]
    for k in ("ef_peak_before_load", "ef_extremum_under_load", "ef_rms"):
        nominal, before, after = (abs(m[x][k]) for x in ("nominal", "before", "after"))
        print(f"{k}: nominal {nominal:.0f} N, before {before:.0f} N, after {after:.0f} N")
        assert before > 10 * nominal                     # the unknown leakage is a large mismatch
        assert after - nominal < 0.005 * (before - nominal)  # the identified model removes 99.5 % of it
        assert abs(after / nominal - 1.0) <= 0.10             # and the controller is back within 10 %
    assert all(doc["within_target"].values()), doc["within_target"]
    ctrl = load_section(session / "identified" / "identified.yaml", "sync_controller")
    assert ctrl["ha.servo_valve.pressure_gain"] + ctrl["ha.cylinder.leakage"] == pytest.approx(3.75e-11, rel=0.02)
    assert "| square | ef_peak_before_load |" in (session / "report.md").read_text()
    assert doc["plant"] == {"ha_plant": {"ha.cylinder.leakage": 2e-11}}
    assert doc["controller_settings"] == {"feedforward.leakage_pressure": "own"}
    assert "`sync_controller.feedforward.leakage_pressure = own`" in (session / "report.md").read_text()


@pytest.mark.parametrize("args, words", [
    (["--scenarios", "square", "nonsense"], "unknown scenario 'nonsense'"),  # before: after the nominal square run
    (["--duration", "-1"], "--duration -1.0: out of range"),
    (["--set", "ha_plant.fault.kind=valve_jam", "--set", "ha_plant.fault.time=9"], "the fault would never act"),
    (["--controller", "lqr"], "invalid choice: 'lqr'"),
    (["--set", "sync_controller.feedforward.leakage_pressure=both"],
     "parameter 'feedforward.leakage_pressure' = 'both' is not accepted; expected one of 'own', 'common'"),
    (["--set", "sync_controller.feedforward.leakage_presure=common"], "did you mean 'feedforward.leakage_pressure'?"),
    (["--set", "sync_controller.ha.cylinder.leakage=2e-11"], "the controller's model is nominal, then identified"),
])
def test_closed_loop_refuses_bad_options_before_any_run(tmp_path, args, words):
    r = subprocess.run([sys.executable, "-m", "actuation_bringup.closed_loop", *args, "--out", str(tmp_path / "cl")],
                       capture_output=True, text=True, timeout=120, env=loopback_env(0))
    assert r.returncode == 2 and words in r.stderr.strip().splitlines()[-1], r.stderr
    assert "run " not in r.stderr and not (tmp_path / "cl").exists(), r.stderr


def test_noisy_record_intervals_cover_the_truth():
    """The pure module on a monolithic record of a +-20 % HA with white noise at three times the resolution on
    every compared HA signal (the states each stretch starts from are noisy too): all identified within 2 %,
    every interval covering the truth."""
    from dataclasses import replace

    from bags.identification import RESOLUTION, Record, identify
    from actuation_bringup.monolithic import System, simulate

    s = System.from_file(None, "identification")
    ha = replace(s.ha, K_q=s.ha.K_q * 1.2, K_c=s.ha.K_c * 0.8,
                 cyl=replace(s.ha.cyl, E=s.ha.cyl.E * 0.8, B=s.ha.cyl.B * 1.2, C_l=s.ha.cyl.C_l * 1.2))
    tr = simulate(replace(s, ha=ha, controller_ha=s.ha), "pid", duration=5.0)
    d = tr.data
    n = d["t"].size
    sig = {k: np.array(v, dtype=float) for k, v in d.items()}
    sig["ha_active"] = np.ones(n)
    sig["load"] = np.concatenate([d["load"][1:], [np.nan]])     # the trace's load is that of the step before
    rng = np.random.default_rng(0)
    for key, kind in GROUPS["ha"].channels:
        sig[key] = sig[key] + rng.normal(0.0, 3.0 * RESOLUTION[kind], n)
    r = identify([Record("noisy", d["t"], sig)], "ha", subtree(load_section(default_params_file(), "sync_controller"),
                                                             "ha."))
    truth = {"K": ha.cyl.K, "m": ha.cyl.m, "A": ha.cyl.A, "B": ha.cyl.B, "EV": ha.cyl.E / ha.cyl.V,
             "KqKi": ha.K_q * ha.K_i, "Kce": ha.K_c + ha.cyl.C_l}
    for e in r.estimates:
        assert e.identified, (e.key, e.reason)
        assert abs(e.estimate / truth[e.key] - 1.0) < 0.02, e.key
        assert e.low <= truth[e.key] <= e.high, (e.key, e.low, truth[e.key], e.high)
    assert r.rms["ha_pressure"] == pytest.approx(3.0 * RESOLUTION["pressure"], rel=0.1)   # what the noise was
