"""The distributed run (every node its own process, lock-step over DDS on loopback) against the
monolithic reference of the same equations, and the PID rows of the paper on the distributed plant."""
from __future__ import annotations

import numpy as np
import pytest

from bags.traces import load_trace
from actuation_bringup.monolithic import System, simulate

PLANT_FIELDS = ("surface_position", "surface_velocity", "ha_position", "ha_pressure", "ha_force",
                "eha_position", "eha_pressure", "eha_force")


@pytest.mark.parametrize("scenario", ["square", "sine"])
def test_distributed_pid_matches_monolithic(distributed, scenario):
    tr = load_trace(distributed(scenario, "pid"))
    ref = simulate(System.from_file(None, scenario), "pid", duration=5.0, coupling="exact")
    assert tr["t"].size == ref["t"].size == 5001, "every sample of the 5 s run is in the bag"
    assert np.array_equal(np.round(tr["t"], 9), np.round(ref["t"], 9))
    ef, ef_ref = tr["ha_force"] - tr["eha_force"], ref["force_fighting"]
    # the bounds: 0.1 mm, 2 % of the peak force fighting, at every sample
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 1e-4
    assert np.max(np.abs(ef - ef_ref)) < 0.02 * np.max(np.abs(ef_ref))
    # measured margin: the coupling error is about 0.8 N and 7e-8 m; keep a tight guard on it
    assert np.max(np.abs(ef - ef_ref)) < 5.0
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 1e-6


@pytest.mark.parametrize("scenario", ["square", "sine"])
def test_distributed_equals_in_process_coupling(distributed, scenario):
    """DDS transports the interface exactly: same numbers as the nodes' code run in one process."""
    tr = load_trace(distributed(scenario, "pid"))
    ref = simulate(System.from_file(None, scenario), "pid", duration=5.0, coupling="interface")
    for key in PLANT_FIELDS:
        scale = max(1.0, np.max(np.abs(ref[key])))
        assert np.max(np.abs(tr[key] - ref[key])) <= 1e-12 * scale, key
    assert np.max(np.abs(tr["ha_current"][:-1] - ref["ha_current"][:-1])) < 1e-15
    assert np.max(np.abs(tr["eha_voltage"][:-1] - ref["eha_voltage"][:-1])) < 1e-9


def test_every_recorded_message_decodes_and_the_states_are_the_maps_evaluated(distributed):
    """Every message of a distributed bag decodes with rosbags from the bag's own definitions (an InterfaceMap
    with an empty float64[] was refused: Fast CDR sized it with alignment padding it did not write), and the
    /ha/state and /eha/state surface_plant published at t_k + h are the actuators' output maps of the step
    evaluated on the recorded trajectory and command (two hops per step: the controller used these)."""
    from rosbags.highlevel import AnyReader

    from actuation_core.cylinder import STATE_OUTPUTS

    bag = distributed("square", "pid")
    msgs: dict[str, dict[int, object]] = {}
    with AnyReader([bag]) as r:
        for c, _, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            if hasattr(m, "seq"):
                msgs.setdefault(c.topic, {})[m.seq] = m
    traj, cmd = msgs["/surface/interface_trajectory"], msgs["/actuators/command"]
    checked = 0
    for w, field in (("ha", "ha_current"), ("eha", "eha_voltage")):
        maps, states = msgs[f"/{w}/interface_map"], msgs[f"/{w}/state"]
        assert len(maps) == len(states) - 1 == 5000
        for k in range(0, 5000, 250):
            m = maps[k]
            y = (np.asarray(m.output_offset)
                 + np.asarray(m.output_surface_gain).reshape(len(STATE_OUTPUTS), m.nodes) @ traj[k + 1].position
                 + np.asarray(m.output_command_gain) * getattr(cmd[k], field))
            got = np.array([getattr(states[k + 1], f) for f in STATE_OUTPUTS])
            np.testing.assert_allclose(got, y, rtol=1e-12, atol=1e-12 * np.abs(y).max())
            checked += 1
        assert [getattr(states[0], f) for f in STATE_OUTPUTS] == list(maps[0].output_start)
    assert checked == 40


@pytest.mark.parametrize("scenario, loaded", [("square", -6800.0), ("sine", -4430.0)])
def test_distributed_pid_reproduces_paper_rows(distributed, scenario, loaded):
    tr = load_trace(distributed(scenario, "pid"))
    ef = tr["ha_force"] - tr["eha_force"]
    before = np.max(np.abs(ef[tr["t"] < 1.0]))
    under = ef[tr["load"] != 0.0]
    assert before == pytest.approx(8350.0, rel=0.05)
    assert under[np.argmax(np.abs(under))] == pytest.approx(loaded, rel=0.05)


@pytest.mark.parametrize("controller", ["integrated_fuzzy", "robust"])
@pytest.mark.parametrize("scenario", ["square", "sine"])
def test_distributed_model_based_controller_matches_monolithic(distributed, scenario, controller):
    """The model-based controllers (the robust one with its estimators and force loop) in the node
    equal the reference."""
    tr = load_trace(distributed(scenario, controller))
    ref = simulate(System.from_file(None, scenario), controller, duration=5.0, coupling="exact")
    assert tr["t"].size == ref["t"].size
    ef = tr["ha_force"] - tr["eha_force"]
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 0.05e-3
    assert np.max(np.abs(ef - ref["force_fighting"])) < 20.0


def _summary(tr):
    ef = tr["ha_force"] - tr["eha_force"]
    under = tr["load"] != 0.0
    return {"initial": np.max(np.abs(ef[tr["t"] < 1.0])),
            "extremum": ef[under][np.argmax(np.abs(ef[under]))],
            "deviation": np.max(np.abs(tr["surface_position"][under] - tr["reference_position"][under]))}


@pytest.mark.parametrize("scenario, reduction", [("square", 0.79), ("sine", 0.90)])
def test_distributed_integrated_fuzzy_beats_pid_as_in_tables_6_and_7(distributed, scenario, reduction):
    pid = _summary(load_trace(distributed(scenario, "pid")))
    fuzzy = _summary(load_trace(distributed(scenario, "integrated_fuzzy")))
    assert fuzzy["initial"] <= 0.05 * pid["initial"]
    assert abs(fuzzy["extremum"]) <= (1.0 - reduction) * abs(pid["extremum"])
    # surface deviation from the trajectory while the load acts (the PID's trajectory is the demand)
    assert fuzzy["deviation"] < pid["deviation"]


def test_recorded_inputs_drive_a_fresh_run(distributed, tmp_path):
    """A PID bag's demand and load drive an integrated-fuzzy run: the same inputs, so the fresh run
    equals the integrated-fuzzy run of the scenario itself."""
    from bags.traces import recorded_inputs
    from actuation_bringup.runner import RunConfig, run_scenario

    extra = recorded_inputs(distributed("sine", "pid"))
    assert extra["surface_plant"]["load.profile"] == "table"
    bag = tmp_path / "replayed"
    res = run_scenario(RunConfig(scenario="step", controller="integrated_fuzzy", duration=5.0, record=bag,
                                 out_dir=tmp_path, quiet=True, extra=extra))
    assert res.ok, res.message
    fresh, orig = load_trace(bag), load_trace(distributed("sine", "integrated_fuzzy"))
    assert np.array_equal(fresh["load"], orig["load"])
    assert np.array_equal(fresh["demand"][:-1], orig["demand"][:-1])
    assert np.max(np.abs(fresh["surface_position"] - orig["surface_position"])) < 1e-12


@pytest.mark.parametrize("leakage_pressure", ["own", "common"])
def test_distributed_equals_reference_under_controller_plant_mismatch(run_dir, leakage_pressure):
    """The controller's nominal model is off (its ha.cylinder.leakage twice the plant's, so its leakage split and
    the HA's period-mean extra leakage act; and with the leakage terms on the common-mode pressure, which takes
    the EHA's pressure into the HA's law and back): the reference represents that mismatch as the nodes do, and
    the distributed run equals it to the usual bounds."""
    from actuation_bringup.runner import RunConfig, run_scenario

    mismatch = {"sync_controller": {"ha.cylinder.leakage": 2e-11, "feedforward.leakage_pressure": leakage_pressure}}
    bag = run_dir / f"square-integrated_fuzzy-mismatch-{leakage_pressure}"
    res = run_scenario(RunConfig(scenario="square", controller="integrated_fuzzy", duration=5.0, record=bag,
                                 out_dir=run_dir, quiet=True, extra=mismatch))
    assert res.ok, res.message
    tr = load_trace(bag)
    ref = simulate(System.from_file(None, "square", overrides=mismatch), "integrated_fuzzy", duration=5.0)
    nominal = simulate(System.from_file(None, "square"), "integrated_fuzzy", duration=5.0)
    ef = tr["ha_force"] - tr["eha_force"]
    # the mismatch matters (tens of kN of force fighting instead of about 1 kN) ...
    assert np.max(np.abs(ref["force_fighting"])) > 10.0 * np.max(np.abs(nominal["force_fighting"][1000:]))
    # ... and the distributed run follows the reference, not the nominal case
    assert tr["t"].size == ref["t"].size
    assert np.max(np.abs(tr["surface_position"] - ref["surface_position"])) < 1e-4
    assert np.max(np.abs(ef - ref["force_fighting"])) < 0.02 * np.max(np.abs(ref["force_fighting"]))
    assert np.max(np.abs(ef - ref["force_fighting"])) < 20.0  # measured 2.6 N of a 60.7 kN peak

