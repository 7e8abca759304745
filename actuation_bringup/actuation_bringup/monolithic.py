"""The monolithic reference: the same models and controllers in one process (no ROS imports).

``coupling="exact"`` integrates the assembled plant exactly (matrix
exponential over each control step, inputs held): the yardstick for the
distributed run. ``coupling="interface"`` runs the very code the nodes run
(:mod:`actuation_core.coupling`: actuator maps, surface solve, actuator
advance, and the controller's samples of the actuators evaluated from their
output maps, as surface_plant publishes them) in one process, without DDS;
the distributed run must equal it to the last bit, and its distance to
``exact`` is the coupling error.

Samples follow the distributed run: plant outputs at ``t_k = k h``,
``k = 0..N``; the command computed from the samples at ``t_k`` is held over
``[t_k, t_k+1)``. As in the nodes, the controller's nominal models (``ha.*`` / ``eha.*`` of
the ``sync_controller`` section, :attr:`System.controller_ha` / :attr:`System.controller_eha`)
are read independently of the plant's true parameters (the ``ha_plant`` / ``eha_plant``
sections), so a controller/plant mismatch is represented. Plant faults (``fault.*`` of ``ha_plant`` / ``eha_plant``,
:mod:`actuation_core.plant_fault`) act as in the nodes: from the first step
starting at or after ``fault.time``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from actuation_core.assembly import assemble
from actuation_core.coupling import ActuatorCoupling, SurfaceCoupling
from actuation_core.cylinder import MODES, state_readout
from actuation_core.lti import discretize
from actuation_core.metrics import run_metrics
from actuation_core.params import (ParameterError, check_sections, default_params_file, load_section,
                                   read_parameter_file, subtree, validate)
from actuation_core.plant_fault import VALVE_JAM, PlantFault
from actuation_core.topics import NODES
from eha_plant.model import FAULTS as EHA_FAULTS
from eha_plant.model import EHAParams, eha_model, motor_current, motor_readout
from eha_plant.model import with_fault as eha_with_fault
from ha_plant.model import FAULTS as HA_FAULTS
from ha_plant.model import HAParams, ha_model
from ha_plant.model import with_fault as ha_with_fault
from surface_plant.loads import LoadProfile
from surface_plant.model import SurfaceParams, surface_model
from surface_plant.sim import SIM_SPECS
from sync_controller.control import LIMIT_SPECS, PID_SPECS, Limits, Measurement
from sync_controller.controllers import CONTROLLERS, controller_specs
from sync_controller.demand import FCC_SPECS, DemandProfile, FCCDemand
from actuation_bringup.options import option_problem
from actuation_bringup.scenarios import scenario_overrides
from sync_controller.supervisor import Supervisor

__all__ = ["System", "Trace", "simulate", "trace_metrics", "main"]

TRACE_FIELDS = ("t", "demand", "reference_position", "ha_position", "ha_velocity", "ha_pressure", "ha_force",
                "eha_position", "eha_velocity", "eha_pressure", "eha_force", "eha_motor_speed", "surface_position",
                "surface_velocity", "load", "ha_current", "eha_voltage")


@dataclass
class Trace:
    """Time series of one run, SI units; plant values at ``t``, commands/load over ``[t, t + h)``."""

    data: dict[str, np.ndarray] = field(default_factory=dict)
    detections: list = field(default_factory=list)   # actuator faults the monitor found (monitor.Detection)
    modes: list = field(default_factory=list)        # (t, mode) at every change of the operating mode

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "force_fighting":
            return self.data["ha_force"] - self.data["eha_force"]
        return self.data[key]


@dataclass(frozen=True)
class System:
    """Validated parameters of one configuration of the whole system.

    ``ha`` / ``eha`` are the plant's true parameters; ``controller_ha`` / ``controller_eha`` the
    nominal models of the model-based controllers (None: the plant's own, no mismatch).
    """

    ha: HAParams
    eha: EHAParams
    surface: SurfaceParams
    load: LoadProfile
    demand: DemandProfile
    controller_values: Mapping[str, Any]
    ha_fault: PlantFault = PlantFault()
    eha_fault: PlantFault = PlantFault()
    controller_ha: HAParams | None = None
    controller_eha: EHAParams | None = None

    def controller_models(self) -> dict[str, Any]:
        """The nominal models the controller is built with (``ha``, ``eha``)."""
        return {"ha": self.controller_ha or self.ha, "eha": self.controller_eha or self.eha}

    @classmethod
    def from_file(cls, params_file: str | Path | None = None, scenario: str = "square",
                  overrides: Mapping[str, Mapping[str, Any]] | None = None) -> "System":
        """Read ``params_file`` (default: the project's Table 5 file) and apply ``scenario``.

        ``overrides`` maps node names to parameter values, as ``run --set NODE.PARAM=VALUE``:
        ``ha_plant`` / ``eha_plant`` change the plant, ``sync_controller`` the controller (its
        ``ha.*`` / ``eha.*`` entries are its nominal models).
        """
        path = Path(params_file) if params_file else default_params_file()
        check_sections(read_parameter_file(path), NODES, path)
        over = scenario_overrides(scenario)
        for node, vals in (overrides or {}).items():
            over.setdefault(node, {}).update(vals)

        def section(node: str) -> dict[str, Any]:
            values = load_section(path, node)
            values.update(over.get(node, {}))
            return values

        surf = section("surface_plant")
        ctrl = section("sync_controller")
        ha, eha = section("ha_plant"), section("eha_plant")
        return cls(ha=HAParams.from_values(subtree(ha, "ha.")),
                   eha=EHAParams.from_values(subtree(eha, "eha.")),
                   surface=SurfaceParams.from_values(surf), load=LoadProfile.from_values(surf),
                   demand=DemandProfile.from_values(ctrl), controller_values=ctrl,
                   ha_fault=PlantFault.from_values(ha, HA_FAULTS, "ha_plant"),
                   eha_fault=PlantFault.from_values(eha, EHA_FAULTS, "eha_plant"),
                   controller_ha=HAParams.from_values(subtree(ctrl, "ha."), owner="sync_controller (nominal ha.*)"),
                   controller_eha=EHAParams.from_values(subtree(ctrl, "eha."),
                                                        owner="sync_controller (nominal eha.*)"))


def simulate(system: System, controller: str = "pid", duration: float = 5.0, dt: float = 1e-3,
             coupling: str = "exact", nodes: int = 10,
             events: Sequence[tuple[float, str, str]] = (), observe: Callable[[Supervisor], Any] | None = None,
             demands: Sequence[tuple[float, float]] = ()) -> Trace:
    """Run ``controller`` on the plant for ``duration`` seconds at control period ``dt``.

    ``events`` are operator requests ``(t, "mode" | "controller", value)`` applied before the
    control step at the first sample with ``t_k >= t``, as the node applies service calls.
    ``observe(supervisor)`` is called once before the run (e.g. to record the fault monitor's residuals).

    ``demands`` are an FCC's demands ``(t, position)`` (with ``demand.source: topic``): each is
    stamped ``t`` and offered to the same :class:`~sync_controller.demand.FCCDemand` the node uses
    (validation, deadlines, rate limits) before the control step at the first sample with
    ``t_k >= t``, received at ``t_k``: as the node with ``demand.lockstep`` receives the demand of
    the step it waits for (``position`` may be NaN: a rejected demand).
    """
    def actuator_models(faulty: dict[str, bool]) -> dict[tuple[str, str], Any]:
        ha = ha_with_fault(system.ha, system.ha_fault.kind, system.ha_fault.factor) if faulty["ha"] else system.ha
        eha = eha_with_fault(system.eha, system.eha_fault.kind, system.eha_fault.factor) if faulty["eha"] \
            else system.eha
        return {(w, mode): (ha_model(ha, mode) if w == "ha" else eha_model(eha, mode))
                for w in ("ha", "eha") for mode in MODES}

    faults = {"ha": system.ha_fault, "eha": system.eha_fault}
    faulty = {"ha": False, "eha": False}
    jammed: float | None = None  # HA valve jam: the current applied over the step before the fault
    models = actuator_models(faulty)
    sm = surface_model(system.surface)
    vals = validate(LIMIT_SPECS + PID_SPECS + controller_specs(), system.controller_values, "sync_controller")
    vals.update({k: v for k, v in system.controller_values.items() if k not in vals})
    fcc = None
    if system.demand.source == "topic":
        fcc = FCCDemand(validate(FCC_SPECS, system.controller_values, "sync_controller"))
    elif demands:
        raise ValueError("demands need the FCC demand path: set sync_controller's demand.source to 'topic'")
    sup = Supervisor(dt, vals, Limits.from_values(vals), controller, system.demand, fcc,
                     extra=system.controller_models())
    if observe is not None:
        observe(sup)
    pending = sorted(events)
    offers = sorted(demands)
    seq = 0
    n_steps = max(1, round(duration / dt))
    nh, ne = models["ha", "active"].A.shape[0], models["eha", "active"].A.shape[0]
    out = {k: np.zeros(n_steps + 1) for k in TRACE_FIELDS}
    mode_h = mode_e = "active"
    if coupling == "exact":
        cache: dict[tuple[str, str], tuple] = {}

        def plant(mh: str, me: str):
            key = (mh, me, faulty["ha"], faulty["eha"])
            if key not in cache:
                full = assemble(models["ha", mh], models["eha", me], sm)
                cache[key] = (full, discretize(full, dt))
            return cache[key]

        x = np.zeros(nh + ne + sm.A.shape[0])
    elif coupling == "interface":
        motors = {"ha": None, "eha": motor_readout(system.eha)}

        def make_couplings():  # each with the readout of its ActuatorState, as the nodes
            return {key: ActuatorCoupling(m, dt, nodes, readout=state_readout(m, motors[key[0]]))
                    for key, m in models.items()}

        couplings = make_couplings()
        cs = SurfaceCoupling(sm, dt, nodes)
        xh, xe, xs = np.zeros(nh), np.zeros(ne), np.zeros(sm.A.shape[0])
        # what the controller measures: the actuators' outputs (STATE_OUTPUTS), as surface_plant publishes them
        yh = couplings["ha", "active"].outputs(xh, 0.0, 0.0)
        ye = couplings["eha", "active"].outputs(xe, 0.0, 0.0)
        fh_surface, fe_surface = yh[0], ye[0]
    else:
        raise ValueError(f"coupling {coupling!r}: expected 'exact' or 'interface'")
    uh = ue = load = 0.0
    detections: list = []
    modes: list = []
    for k in range(n_steps + 1):
        t = k * dt
        if coupling == "exact":
            full, step_map = plant(mode_h, mode_e)
            w = np.array([uh, ue, load])
            y = full.output(x, w)
            fh, fe, xd, vd = y[0], y[1], y[2], y[3]
            sh, se = x[:nh], x[nh:nh + ne]
            yh = (fh, sh[0], sh[1], sh[2], uh, 0.0, 0.0)
            ye = (fe, se[0], se[1], se[2], ue, se[3], motor_current(system.eha, se, ue))
        else:
            ch, ce = couplings["ha", mode_h], couplings["eha", mode_e]
            fh, fe = fh_surface, fe_surface
            xd, vd = xs[0], xs[1]
        while pending and pending[0][0] <= t + 1e-12:
            _, what, value = pending.pop(0)
            if what == "mode":
                sup.set_mode(value, t)
            else:
                sup.select(value)
        while offers and offers[0][0] <= t + 1e-12:
            stamp, position = offers.pop(0)
            sup.fcc.offer(position, stamp, t, "monolithic", seq)
            seq += 1
        m = Measurement(t=t, demand=0.0, ha_position=yh[1], ha_velocity=yh[2], ha_pressure=yh[3],
                        ha_force=yh[0], eha_position=ye[1], eha_velocity=ye[2], eha_pressure=ye[3], eha_force=ye[0],
                        surface_position=xd, surface_velocity=vd, ha_applied_current=yh[4], eha_motor_speed=ye[5],
                        eha_motor_current=ye[6])
        for key, value in (("t", t), ("ha_position", yh[1]), ("ha_velocity", yh[2]),
                           ("ha_pressure", yh[3]), ("ha_force", fh), ("eha_position", ye[1]),
                           ("eha_velocity", ye[2]), ("eha_pressure", ye[3]), ("eha_force", fe), ("eha_motor_speed", ye[5]),
                           ("surface_position", xd), ("surface_velocity", vd), ("load", load)):
            out[key][k] = value
        d = sup.step(m)  # the node also answers the last samples; the command is not applied
        if d.detection is not None:
            detections.append(d.detection)
        if not modes or modes[-1][1] != sup.mode:
            modes.append((t, sup.mode))
        out["demand"][k] = d.measurement.demand
        out["reference_position"][k] = d.command.reference_position
        if k == n_steps:
            break
        for w, fault in faults.items():  # as the nodes: the fault starts with the step beginning now
            if not faulty[w] and fault.due(round(t * 1e9)):
                faulty[w] = True
                if fault.kind == VALVE_JAM:
                    jammed = uh
                else:
                    models = actuator_models(faulty)
                    if coupling == "exact":
                        full, step_map = plant(mode_h, mode_e)
                    else:
                        couplings = make_couplings()
                        ch, ce = couplings["ha", mode_h], couplings["eha", mode_e]
        out["ha_current"][k], out["eha_voltage"][k] = d.command.ha_current, d.command.eha_voltage
        uh = d.command.ha_current if jammed is None else jammed
        ue = d.command.eha_voltage
        load = system.load.step_value(t, dt)
        if coupling == "exact":
            w = np.array([uh, ue, load])
            x = step_map(x, w, w)
        else:
            mh, me = ch.interface_map(xh, xs[0]), ce.interface_map(xe, xs[0])
            sol = cs.solve(xs, mh, me, uh, ue, load)
            yh = ch.output_map(xh, xs[0]).values(sol.positions, uh)
            ye = ce.output_map(xe, xs[0]).values(sol.positions, ue)
            fh_surface, fe_surface = float(sol.ha_forces[-1]), float(sol.eha_forces[-1])
            xh = ch.advance(xh, xs[0], sol.positions, uh)
            xe = ce.advance(xe, xs[0], sol.positions, ue)
            xs = sol.state
        mode_h, mode_e = d.ha_mode, d.eha_mode  # a mode asked for in step k acts from step k + 1
    return Trace(out, detections, modes)


def trace_metrics(trace: Trace) -> dict[str, Any]:
    """:func:`actuation_core.metrics.run_metrics` of a monolithic run (the numbers ``bags analyze`` gives)."""
    d = trace.data
    return run_metrics(t=d["t"], force_fighting=trace["force_fighting"], load=d["load"],
                       position=d["surface_position"], t_controller=d["t"], demand=d["demand"],
                       reference_position=d["reference_position"], t_ha=d["t"], ha_load_pressure=d["ha_pressure"],
                       t_eha=d["t"], eha_load_pressure=d["eha_pressure"])


def main(argv: list[str] | None = None) -> int:
    """``monolithic``: run the reference in one process and print its force-fighting summary."""
    ap = argparse.ArgumentParser(prog="monolithic", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="square", help="square, sine or step (default: square)")
    ap.add_argument("--controller", default="pid", choices=CONTROLLERS, help="default: pid")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default: 5)")
    ap.add_argument("--control-rate", type=float, default=1000.0, help="Hz (default: 1000)")
    ap.add_argument("--coupling", default="exact", choices=("exact", "interface"))
    ap.add_argument("--nodes", type=int, default=None,
                    help="interface nodes per step for --coupling interface (default 10)")
    ap.add_argument("--params", help="ROS 2 parameter file (default: the project's Table 5 file)")
    ap.add_argument("--json", help="write the summary to this JSON file")
    a = ap.parse_args(argv)
    if a.nodes is not None and a.coupling != "interface":
        print(f"monolithic: --nodes {a.nodes}: the interface nodes are the nodes' coupling (--coupling interface); "
              f"--coupling {a.coupling} has none", file=sys.stderr)
        return 2
    a.nodes = next(sp.default for sp in SIM_SPECS if sp.name == "exchange.nodes") if a.nodes is None else a.nodes
    why = option_problem(a.duration, a.control_rate, a.nodes)
    if why:
        print(f"monolithic: {why}", file=sys.stderr)
        return 2
    try:
        system = System.from_file(a.params, a.scenario)
        t0 = time.perf_counter()
        tr = simulate(system, a.controller, a.duration, 1.0 / a.control_rate, a.coupling, a.nodes)
        wall = time.perf_counter() - t0
    except (ParameterError, ValueError) as exc:
        print(f"monolithic: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"monolithic: --duration {a.duration:g}: the traces of {a.duration * a.control_rate:.3g} steps do not "
              f"fit in this machine's memory", file=sys.stderr)
        return 2
    summary = trace_metrics(tr)
    summary["real_time_factor"] = a.duration / wall
    print(json.dumps(summary, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
