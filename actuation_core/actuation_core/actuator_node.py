"""The lock-step node of one actuator (HA or EHA): its own model, its side of the interface coupling.

Per exchange step ``[t_k, t_k + h]``:

1. after finishing the previous step it publishes its state at ``t_k`` and the
   affine map of its force over the coming step (``/<name>/interface_map``);
2. it receives its command for ``t_k`` (``/actuators/command``) and the
   surface trajectory solved by the surface (``/surface/interface_trajectory``),
   in either order;
3. it advances its state to ``t_k + h`` and starts again at 1.

``ha_plant`` and ``eha_plant`` are this node with their own model.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from rclpy.node import Node

from actuation_core.coupling import ActuatorCoupling
from actuation_core.cylinder import MODES
from actuation_core.lti import LinearModel
from actuation_core.params import Spec
from actuation_core.plant_fault import VALVE_JAM, PlantFault, fault_specs
from actuation_core.ros import declare_and_validate, fault_event, float_array, from_stamp, qos, to_stamp

__all__ = ["ActuatorSpec", "ActuatorNode"]


@dataclass(frozen=True)
class ActuatorSpec:
    """What distinguishes the HA node from the EHA node."""

    name: str                                  # "ha" or "eha"
    specs: tuple[Spec, ...]                    # physical parameters
    build: Callable[[dict], tuple[Callable[[str, PlantFault | None], LinearModel],
                                  Callable[[np.ndarray, float], dict]]]
    # build(values) -> (model(mode, fault or None), extra(x, u)); extra gives the additional ActuatorState fields
    command_field: str                         # field of ActuatorCommand: "ha_current" / "eha_voltage"
    faults: Mapping[str, str] = field(default_factory=dict)  # plant faults (fault.kind) -> what each does


class ActuatorNode(Node):
    """One actuator in the lock-step exchange."""

    def __init__(self, spec: ActuatorSpec):
        super().__init__(f"{spec.name}_plant")
        from interfaces.msg import (ActuatorCommand, ActuatorState, FaultEvent, InterfaceMap,  # noqa: PLC0415
                                    InterfaceTrajectory)

        self._State, self._Map, self._Fault = ActuatorState, InterfaceMap, FaultEvent
        self.spec = spec
        values = declare_and_validate(self, spec.specs, prefix=f"{spec.name}.")
        values.update(declare_and_validate(self, fault_specs(spec.faults)))
        self._make_model, self._extra = spec.build(values)
        self.models = {mode: self._make_model(mode, None) for mode in MODES}
        self._fault = PlantFault(values["fault.kind"], values["fault.time"], values["fault.factor"])
        self._fault_on = False
        self._jammed: float | None = None
        self.mode = "active"             # mode of the current step
        self._next_mode = "active"       # mode asked for by the last command: from the next step on
        self._couplings: dict[tuple[str, float, int], ActuatorCoupling] = {}
        self.done = False
        self.exit_code = 0
        self._coupling: ActuatorCoupling | None = None
        self._gain_sent_for: ActuatorCoupling | None = None
        self._x = np.zeros(self.models["active"].A.shape[0])
        self._xd = 0.0                     # surface position at the start of the current step
        self._t_ns: int | None = None      # start of the current step
        self._u = 0.0                      # last applied command
        self._commands: dict[int, float] = {}
        self._trajectory = None
        self._seq_state = 0
        self._seq_map = 0
        self._pub_state = self.create_publisher(ActuatorState, f"/{spec.name}/state", qos(f"/{spec.name}/state"))
        self._pub_map = self.create_publisher(InterfaceMap, f"/{spec.name}/interface_map",
                                              qos(f"/{spec.name}/interface_map"))
        self._pub_fault = self.create_publisher(FaultEvent, "/faults", qos("/faults"))
        self.create_subscription(ActuatorCommand, "/actuators/command", self._on_command, qos("/actuators/command"))
        self.create_subscription(InterfaceTrajectory, "/surface/interface_trajectory", self._on_trajectory,
                                 qos("/surface/interface_trajectory"))
        self.get_logger().info(f"{spec.name} model ready: states {', '.join(self.models['active'].states)}")

    # -- callbacks --------------------------------------------------------------------------------
    def _on_command(self, msg) -> None:
        mode = MODES[1] if getattr(msg, f"{self.spec.name}_mode") == self._State.MODE_DAMPING else MODES[0]
        self._commands[from_stamp(msg.header.stamp)] = (float(getattr(msg, self.spec.command_field)), mode)
        self._try_advance()

    def _on_trajectory(self, msg) -> None:
        if msg.nodes == 0:  # start of a run: initial state at the stamp
            self._x[:] = 0.0
            self._xd = 0.0
            self._u = 0.0
            self.mode = self._next_mode = "active"
            self._commands.clear()
            if self._fault_on:
                self.models = {mode: self._make_model(mode, None) for mode in MODES}
                self._couplings.clear()
            self._fault_on, self._jammed = False, None
            self._seq_state = self._seq_map = 0
            self._t_ns = from_stamp(msg.header.stamp)
            self._gain_sent_for = None
            self._publish(msg.next_step, msg.next_nodes)
            return
        self._trajectory = msg
        self._try_advance()

    # -- stepping ---------------------------------------------------------------------------------
    def _try_advance(self) -> None:
        traj = self._trajectory
        if traj is None or self._t_ns is None or self._t_ns not in self._commands:
            return
        end_ns = from_stamp(traj.header.stamp)
        if end_ns - round(traj.step * 1e9) != self._t_ns:
            self._fail(f"surface trajectory for the step ending at {end_ns * 1e-9:.6f} s does not follow "
                       f"this actuator's step starting at {self._t_ns * 1e-9:.6f} s")
            return
        self._trajectory = None
        u, self._next_mode = self._commands.pop(self._t_ns)
        if self._jammed is not None:  # the spool is stuck where it was: the current has no effect
            u = self._jammed
        xd_nodes = np.asarray(traj.position)
        self._x = self._coupling.advance(self._x, self._xd, xd_nodes, u)
        self._xd = float(xd_nodes[-1])
        self._u = u
        self._t_ns = end_ns
        self._publish(traj.next_step, traj.next_nodes)

    def _publish(self, next_step: float, next_nodes: int) -> None:
        stamp = to_stamp(self._t_ns)
        y = self.models[self.mode].output(self._x, np.array([self._u, self._xd]))
        st = self._State()
        st.header.stamp = stamp
        st.header.frame_id = self.spec.name
        st.seq = self._seq_state
        st.mode = self._State.MODE_DAMPING if self.mode == "damping" else self._State.MODE_ACTIVE
        st.force, st.position, st.velocity, st.load_pressure = (float(v) for v in y[:4])
        st.command = self._u
        for key, value in self._extra(self._x, self._u).items():
            setattr(st, key, value)
        self._pub_state.publish(st)
        self._seq_state += 1
        if next_nodes == 0:  # the run is over
            return
        if not self._fault_on and self._fault.due(self._t_ns):
            self._inject_fault()
        if self._next_mode != self.mode:
            self.get_logger().info(f"{self.spec.name}: {self.mode} -> {self._next_mode} mode at "
                                   f"t = {self._t_ns * 1e-9:.3f} s")
            self.mode = self._next_mode
        key = (self.mode, next_step, int(next_nodes))
        c = self._couplings.get(key)
        if c is None:
            c = self._couplings[key] = ActuatorCoupling(self.models[self.mode], next_step, int(next_nodes))
        self._coupling = c
        imap = c.interface_map(self._x, self._xd)
        if self._jammed is not None:  # the surface solves with the command sent: fold the held one in
            imap = imap.with_command_held(self._jammed)
        m = self._Map()
        m.header.stamp = stamp
        m.header.frame_id = self.spec.name
        m.seq = self._seq_map
        m.step = next_step
        m.nodes = int(next_nodes)
        m.force_start = imap.force_start
        m.offset = float_array(imap.offset)
        if c is not self._gain_sent_for:  # constant for a given model and step: send it when it changes
            m.surface_gain = float_array(imap.surface_gain)
            self._gain_sent_for = c
        m.command_gain = float_array(imap.command_gain)
        m.mode = self._State.MODE_DAMPING if self.mode == "damping" else self._State.MODE_ACTIVE
        m.state = float_array(self._x)
        self._pub_map.publish(m)
        self._seq_map += 1

    def _inject_fault(self) -> None:
        """The plant fault starts with the step beginning now."""
        self._fault_on = True
        kind = self._fault.kind
        if kind == VALVE_JAM:
            self._jammed = self._u
            detail = f"servo-valve spool stuck at the opening of {self._u * 1e3:.3f} mA"
        else:
            self.models = {mode: self._make_model(mode, self._fault) for mode in MODES}
            self._couplings.clear()
            detail = f"{self.spec.faults[kind]} (fault.factor = {self._fault.factor:g})"
        t = self._t_ns * 1e-9
        self.get_logger().warn(f"fault injected at t = {t:.3f} s: {kind}: {detail}")
        self._pub_fault.publish(fault_event(self._Fault, self._t_ns, self.get_name(), kind, self.get_name(), detail,
                                            severity=self._Fault.SEVERITY_DEGRADED))

    def _fail(self, why: str) -> None:
        self.get_logger().fatal(why)
        self.exit_code = 1
        self.done = True
