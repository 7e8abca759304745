"""Fault monitoring: each plant fault detected, isolated and answered with A/P within the bound, on the
distributed system (through the runner, every node its own process) and in the monolithic reference;
no false alarm on nominal runs of every scenario and controller, nor on +-10 % plants."""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from bags.traces import load_trace
from sync_controller.controllers import CONTROLLERS
from actuation_bringup.monolithic import System, simulate
from actuation_bringup.runner import RunConfig, run_scenario
from actuation_bringup.scenarios import SCENARIOS

BOUND = 0.05          # detection within 50 ms of the fault
FAULTS = {"valve_jam": "ha_plant", "supply_loss": "ha_plant", "torque_loss": "eha_plant"}
T_FAULT = 2.0         # the square load is released then: the jammed valve's command moves at once


def read(bag, topic: str) -> list:
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)] if conns else []


def stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def _after_switch(tr, t_switch: float, active: str) -> tuple[float, float]:
    """Largest |e_f| and largest load of the active actuator once the passive mode acts."""
    t = tr["t"]
    after = t > t_switch + 1e-3 + 1e-9
    ef = np.abs(tr["ha_force"][after] - tr["eha_force"][after])
    return float(ef.max()), float(np.abs(tr[f"{active}_force"][after]).max())


@pytest.fixture(scope="module", params=list(FAULTS))
def faulty_run(request, tmp_path_factory):
    kind = request.param
    node = FAULTS[kind]
    tmp = tmp_path_factory.mktemp(kind)
    bag = tmp / "bag"
    extra = {node: {"fault.kind": kind, "fault.time": T_FAULT}}
    res = run_scenario(RunConfig(scenario="square", controller="integrated_fuzzy", duration=4.0, record=bag,
                                 out_dir=tmp, quiet=True, extra=extra))
    return kind, node, bag, extra, res


def test_a_detected_plant_fault_makes_the_run_degraded(faulty_run):
    """The injected fault and the monitor's detection and mode change are /faults events of severity DEGRADED:
    the run completes, degraded (exit 3), nothing worse."""
    kind, node, bag, extra, res = faulty_run
    assert res.verdict == "degraded" and res.exit_code == 3, res.text()
    assert not res.unexpected("degraded"), res.text()
    faults = [r.detail for r in res.reasons if r.kind == "fault" and r.source == "sync_controller"]
    assert any(d.startswith(f"fault_detected ({node})") and kind in d for d in faults), res.text()
    assert any(d.startswith(f"mode_change ({node})") for d in faults), res.text()


def test_distributed_fault_detected_isolated_and_answered_with_ap(faulty_run):
    kind, node, bag, extra, _ = faulty_run
    who = node.split("_")[0]
    other = "eha" if who == "ha" else "ha"
    events = read(bag, "/faults")
    detected = [e for e in events if e.kind == "fault_detected"]
    assert len(detected) == 1, [(e.source, e.kind, e.target, e.detail) for e in events]
    d = detected[0]
    assert d.source == "sync_controller" and d.target == node and d.severity == d.SEVERITY_DEGRADED
    assert kind in d.detail
    injected = next(e for e in events if e.kind == kind)
    latency = stamp(d) - stamp(injected)
    assert stamp(injected) == pytest.approx(T_FAULT)
    assert 0.0 < latency <= BOUND, latency
    modes = [(stamp(m), m.mode) for m in read(bag, "/controller/state")]
    t_switch = next(t for t, m in modes if m != "active_active")
    assert t_switch == pytest.approx(stamp(d))
    assert {m for t, m in modes if t >= t_switch} == {f"{other}_active"}
    assert {m for t, m in modes if t < t_switch} == {"active_active"}
    assert any(e.kind == "mode_change" and e.target == node for e in events)
    tr = load_trace(bag)
    ef_after, load_after = _after_switch(tr, t_switch, other)
    print(f"{kind}: detected after {latency * 1e3:.0f} ms; max |e_f| after the switch {ef_after:.0f} N, "
          f"active actuator's load up to {load_after:.0f} N")
    assert ef_after <= 1.1 * load_after
    # the distributed run equals the monolithic run of the same code, detection included
    ref = simulate(System.from_file(None, "square", overrides=extra), "integrated_fuzzy", duration=4.0,
                   coupling="interface")
    assert [(x.actuator, x.kind) for x in ref.detections] == [(who, kind)]
    assert ref.detections[0].t == pytest.approx(stamp(d), abs=1e-9)
    n = tr["t"].size       # (a loaded machine has cut the bag's last samples short: compared where recorded)
    assert n > 3900 and np.array_equal(np.round(tr["t"], 9), np.round(ref["t"][:n], 9))
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"][:n])) < 1e-9
    assert np.max(np.abs(tr["ha_force"] - tr["eha_force"] - ref["force_fighting"][:n])) < 1e-3


#: fault times at which each fault acts at once: a jam when the load changes fastest (the command must move
#: away from the stuck opening), a loss of flow or torque under load. Elsewhere a fault may have no effect
#: for a while, and is found only when it has one (docs/monitoring.md: latency and force fighting meanwhile).
ACTING = {"square": {"valve_jam": 2.0, "supply_loss": 2.0, "torque_loss": 2.0},
          "sine": {"valve_jam": 2.0, "supply_loss": 2.5, "torque_loss": 2.5}}


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("kind", list(FAULTS))
def test_monolithic_fault_detected_within_the_bound(kind, controller):
    node = FAULTS[kind]
    who, other = node.split("_")[0], "eha" if node == "ha_plant" else "ha"
    for scenario in ACTING:
        tf = ACTING[scenario][kind]
        tr = simulate(System.from_file(None, scenario, overrides={node: {"fault.kind": kind, "fault.time": tf}}),
                      controller, duration=4.0)
        assert [(d.actuator, d.kind) for d in tr.detections] == [(who, kind)], (scenario, tr.detections)
        d = tr.detections[0]
        assert 0.0 < d.t - tf <= BOUND, (scenario, d.t - tf)
        assert [m for _, m in tr.modes] == ["active_active", f"{other}_active"]
        ef_after, load_after = _after_switch(tr, d.t, other)
        assert ef_after <= 1.1 * load_after, (scenario, ef_after, load_after)


def test_a_jam_that_the_command_never_leaves_is_harmless_and_not_reported():
    """Step demand, no load: the command hardly moves after 2 s, so the stuck valve does what it would do anyway."""
    tr = simulate(System.from_file(None, "step", overrides={"ha_plant": {"fault.kind": "valve_jam",
                                                                         "fault.time": 2.0}}), "pid", duration=4.0)
    healthy = simulate(System.from_file(None, "step"), "pid", duration=4.0)
    assert tr.detections == []
    assert np.max(np.abs(tr["surface_position"] - healthy["surface_position"])) < 1e-5


def test_the_spool_monitor_resolution_sets_how_soon_a_jam_under_load_is_seen():
    """Square load, integrated fuzzy, jam at 1.5 s (docs/monitoring.md, the resolution table): the command stays
    within 20 uA of the stuck opening while the force fighting grows, so the default 0.5 mA monitor finds the jam
    only at the load change (about 0.5 s later) and a 10 uA one within 50 ms; both isolate the HA."""
    jam = {"fault.kind": "valve_jam", "fault.time": 1.5}
    late = []
    for resolution in (5e-4, 1e-5):
        ov = {"ha_plant": jam, "sync_controller": {"monitor.ha_valve.absolute": resolution}}
        tr = simulate(System.from_file(None, "square", overrides=ov), "integrated_fuzzy", duration=2.5)
        assert tr.detections and {d.residual for d in tr.detections} == {"ha_valve"}, tr.detections
        late.append(tr.detections[0].t - 1.5)
    assert late[0] > 0.4 and 0 < late[1] < 0.05, late


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_no_false_alarm_on_nominal_monolithic_runs(scenario, controller):
    tr = simulate(System.from_file(None, scenario), controller, duration=5.0)
    assert tr.detections == [] and [m for _, m in tr.modes] == ["active_active"]


@pytest.mark.parametrize("scenario, controller", [(s, c) for s in ("square", "sine") for c in CONTROLLERS]
                         + [("identification", "integrated_fuzzy"), ("step", "pid")])
def test_no_false_alarm_on_nominal_distributed_runs(distributed, scenario, controller):
    bag = distributed(scenario, controller)
    assert [e.kind for e in read(bag, "/faults") if e.kind in ("fault_detected", "mode_change")] == []
    assert {m.mode for m in read(bag, "/controller/state")} == {"active_active"}


def test_no_false_alarm_on_perturbed_plants():
    """A few plants of the monitor's Monte Carlo study (every physical parameter within +-10 %; the documented
    estimate has 200 for the thresholds and 200 fresh ones for the false alarms: monitor_thresholds), fresh seed."""
    from actuation_bringup.fcc_profile import config_file
    from actuation_bringup.study import load_spec, make_cases

    combos = [(s, c) for s in sorted(SCENARIOS) for c in CONTROLLERS]
    cases = make_cases(load_spec(config_file("study_monitor.yaml"), seed=7, samples=len(combos)))[1:]
    for case, (scenario, controller) in zip(cases, combos):
        system = System.from_file(None, scenario, overrides=case.overrides)
        assert system.ha != system.controller_models()["ha"] and system.surface != System.from_file().surface
        tr = simulate(system, controller, duration=5.0)
        assert tr.detections == [], (case.id, scenario, controller, tr.detections)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_no_false_alarm_with_the_armature_inductance_the_model_neglects(controller):
    """The plant's motor has its 14 ms armature time constant, the controller's model does not (issue 11's
    `inductance` plant): the current between samples is continuous, not the jump the nominal model implies."""
    over = {"eha_plant": {"eha.motor.model_inductance": True}}
    for scenario in ("square", "sine"):
        tr = simulate(System.from_file(None, scenario, overrides=over), controller, duration=5.0)
        assert tr.detections == [] and [m for _, m in tr.modes] == ["active_active"], (scenario, tr.detections)
    over["eha_plant"].update({"fault.kind": "torque_loss", "fault.time": 2.0})
    tr = simulate(System.from_file(None, "square", overrides=over), controller, duration=2.5)
    assert [(d.actuator, d.kind) for d in tr.detections] == [("eha", "torque_loss")]
    assert 0.0 < tr.detections[0].t - 2.0 <= BOUND


def test_monitor_off_keeps_both_actuators_active():
    over = {"ha_plant": {"fault.kind": "supply_loss", "fault.time": 2.0}, "sync_controller": {"monitor.enabled": False}}
    tr = simulate(System.from_file(None, "square", overrides=over), "pid", duration=3.0)
    assert tr.detections == [] and [m for _, m in tr.modes] == ["active_active"]


def test_thresholds_are_parameters_with_ranges():
    from actuation_core.params import ParameterError
    from sync_controller.monitor import MONITOR_SPECS

    names = {s.name for s in MONITOR_SPECS}
    assert {"monitor.enabled", "monitor.ha_flow.absolute", "monitor.eha_torque.relative"} <= names
    with pytest.raises(ParameterError, match="monitor.ha_flow.relative"):
        simulate(System.from_file(None, "step", overrides={"sync_controller": {"monitor.ha_flow.relative": -1.0}}),
                 "pid", duration=0.01)


MINI_STUDY = """design: monte_carlo
scenarios: [square]
controllers: [pid, robust]
duration: 2.2
seed: 3
samples: 2
parameters:
  K_q:  {keys: [ha_plant.ha.servo_valve.flow_gain], uniform: [0.9, 1.1]}
  C_el: {keys: [eha_plant.eha.cylinder.leakage], uniform: [0.9, 1.1]}
  K_m:  {keys: [eha_plant.eha.motor.torque_constant], uniform: [0.9, 1.1]}
"""


def test_thresholds_command_writes_a_parameter_file_the_controller_accepts(tmp_path):
    """`monitor_thresholds` on a small study of its own (the README runs the documented one): thresholds from
    the nominal plant and two drawn ones, checked on three fresh plants with the monitor acting, the faults
    found, every stage a study (Dask) with its table; the thresholds written as a sync_controller section.
    Two plants are too few to cover +-10 %: one fresh plant raises the EHA torque residual past its threshold,
    and the command says so (exit 1, the false alarms listed) instead of reporting success."""
    import csv
    import json
    import subprocess
    import sys

    from actuation_core.params import load_section, validate
    from sync_controller.monitor import MONITOR_SPECS

    study = tmp_path / "mini.yaml"
    study.write_text(MINI_STUDY)
    out = tmp_path / "thr"
    r = subprocess.run([sys.executable, "-m", "actuation_bringup.monitor_study", "--study", str(study), "--no-progress",
                        "--validation-plants", "3", "--output-dir", str(out)], capture_output=True, text=True,
                       timeout=3600)
    assert r.returncode == 1, r.stderr[-3000:]
    assert "FALSE ALARMS: 2" in r.stderr
    values = load_section(out / "thresholds.yaml", "sync_controller")
    v = validate(MONITOR_SPECS, values, "thresholds.yaml")
    doc = json.loads((out / "report.json").read_text())
    assert doc["validation"]["runs"] == 4 * 2 and doc["validation"]["false_alarm_runs"] == 2
    assert [a.split(":")[0] for a in doc["false_alarms"]] == ["mc-00002 / square / pid", "mc-00002 / square / robust"]
    assert all("eha_torque" in a for a in doc["false_alarms"])
    assert doc["validation"]["rate_upper_95"] == pytest.approx(0.6, abs=0.01)   # 2 of 8, Clopper-Pearson
    md = (out / "report.md").read_text()
    assert "**2 false alarms in 8 runs**" in md and "mc-00002 / square / pid: eha_torque" in md
    for key, t in doc["thresholds"].items():
        assert v[f"monitor.{key}.absolute"] == pytest.approx(t["absolute"], rel=1e-6)
        assert t["absolute"] >= 3.0 * t["nominal_max"] and t["relative"] == pytest.approx(1.5 * t["mc_ratio_max"])
    assert doc["thresholds"]["ha_flow"]["relative"] > 0 and doc["thresholds"]["eha_torque"]["relative"] > 0
    # every stage is a study: its table has the monitor's columns, the validation ran the monitor acting
    with open(out / "validation" / "cases.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and sorted(r["monitor_detections"] for r in rows) == ["0"] * 6 + ["1"] * 2
    assert all(0.0 < float(r["ha_flow_margin"]) < 1.0 for r in rows)
    assert all((float(r["eha_torque_margin"]) > 1.0) == (r["monitor_detections"] == "1") for r in rows)
    spec = json.loads((out / "validation" / "study.json").read_text())["spec"]
    assert all(c["set"]["monitor.enabled"] is True for c in spec["controllers"]) and spec["seed"] == 1003
    # the faults (at 1.5 and 2 s: 2.5 s is beyond the run) detected and isolated, A/P reached
    faults = doc["faults"]
    assert len(faults) == 3 * 2 * 2 and all(f["isolated"] and f["ap_reached"] for f in faults if f["detected"])
    assert sum(f["detected"] for f in faults) >= 10 and all(f["false_before_fault"] == 0 for f in faults)
    # the thresholds work: the run with them answers a supply loss as the defaults do
    tr = simulate(System.from_file(None, "square",
                                   overrides={"ha_plant": {"fault.kind": "supply_loss", "fault.time": 2.0},
                                              "sync_controller": values}), "pid", duration=2.5)
    assert [(d.actuator, d.kind) for d in tr.detections] == [("ha", "supply_loss")]


def test_thresholds_command_refuses_bad_input(tmp_path):
    import subprocess
    import sys

    def run(*args):
        return subprocess.run([sys.executable, "-m", "actuation_bringup.monitor_study", *args], capture_output=True,
                              text=True, timeout=600)

    r = run("-o", str(tmp_path / "a"), "--faults-only", "--no-faults")
    assert r.returncode == 2 and "exclude each other" in r.stderr
    # before: ignored without a word (the fault stage draws no plants; a given cluster has its own workers)
    r = run("-o", str(tmp_path / "a"), "--faults-only", "--plants", "5", "--validation-seed", "3")
    assert r.returncode == 2 and "--plants, --validation-seed with --faults-only" in r.stderr, r.stderr
    r = run("-o", str(tmp_path / "a"), "--workers", "3", "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode == 2 and "--workers 3 with --scheduler" in r.stderr, r.stderr
    r = run("-o", str(tmp_path / "a"), "--faults-only", "--duration", "nan")  # before: blamed on the study file alone
    assert r.returncode == 2 and "(with --duration from the command line): 'duration' = nan" in r.stderr, r.stderr
    assert not (tmp_path / "a").exists()
    (tmp_path / "b").mkdir()
    r = run("-o", str(tmp_path / "b"))
    assert r.returncode == 2 and "already exists" in r.stderr
    study = tmp_path / "short.yaml"
    study.write_text(MINI_STUDY.replace("duration: 2.2", "duration: 1.0"))
    r = run("-o", str(tmp_path / "c"), "--study", str(study))
    assert r.returncode == 2 and "duration 1 s" in r.stderr and not (tmp_path / "c").exists()
    study.write_text(MINI_STUDY.replace("uniform: [0.9, 1.1]}\n", "uniform: [0.9, 1.1]}\n", 1)
                     .replace("ha_plant.ha.servo_valve.flow_gain", "ha_plant.ha.servo_valve.no_such"))
    r = run("-o", str(tmp_path / "d"), "--study", str(study))
    assert r.returncode == 2 and "no_such" in r.stderr
