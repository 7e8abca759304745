"""The lock-step node of one actuator (HA or EHA): its own model, its side of the interface coupling.

Per exchange step ``[t_k, t_k + h]``:

1. after finishing the previous step it publishes the affine maps of its force
   over the coming step and of its outputs at ``t_k + h`` (``/<name>/interface_map``,
   with its outputs and state at ``t_k``);
2. it receives its command for ``t_k`` (``/actuators/command``) and the
   surface trajectory solved by the surface (``/surface/interface_trajectory``),
   in either order;
3. it advances its state to ``t_k + h`` and starts again at 1.

It publishes no state of its own: surface_plant evaluates the output map as soon as it has solved the
step and publishes ``/<name>/state`` at ``t_k + h`` (one message hop earlier than this node could).

``ha_plant`` and ``eha_plant`` are this node with their own model.

Run integrity (:mod:`actuation_core.integrity`): the node adopts the run id of a start message
(``InterfaceTrajectory`` with nodes = 0) it may accept, and then takes only that run's trajectory and
command for the step it is at (stamp, seq), once, with finite values; anything else is rejected and
reported (``actuation_core.ros.Guard``). The command of the next step may come before this node has
advanced (the controller has the states at ``t_k + h`` from surface_plant as soon as the step is solved):
it is kept, once, and applied in that step. A command stamped further ahead is held back, never used,
and reported when the actuator reaches its step (or the run ends), unless the node was stood in for
meanwhile. Once a
trajectory names this actuator in ``stood_in``, or its own physics gives a non-finite value (reported
on ``/faults`` as ``non_finite``, which makes the master fail the run), the node stays silent until
the next run starts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from rclpy.node import Node

from actuation_core.coupling import ActuatorCoupling
from actuation_core.cylinder import MODES, state_readout
from actuation_core.integrity import MAX_NODES, MAX_STEP, RUN_SPECS, finite, non_finite, refuse_start, run_text
from actuation_core.lti import LinearModel
from actuation_core.params import Spec
from actuation_core.plant_fault import VALVE_JAM, PlantFault, fault_specs
from actuation_core.steptrace import StepTrace
from actuation_core.ros import Guard, declare_and_validate, float_array, from_stamp, qos, set_stamp

__all__ = ["ActuatorSpec", "ActuatorNode"]


@dataclass(frozen=True)
class ActuatorSpec:
    """What distinguishes the HA node from the EHA node."""

    name: str                                  # "ha" or "eha"
    specs: tuple[Spec, ...]                    # physical parameters
    build: Callable[[dict], tuple[Callable[[str, PlantFault | None], LinearModel],
                                  tuple[np.ndarray, np.ndarray] | None]]
    # build(values) -> (model(mode, fault or None), motor); motor: the (C, D) rows of the motor speed and current
    # in ActuatorState (actuation_core.cylinder.state_readout), None for an actuator without a motor
    command_field: str                         # field of ActuatorCommand: "ha_current" / "eha_voltage"
    faults: Mapping[str, str] = field(default_factory=dict)  # plant faults (fault.kind) -> what each does


class ActuatorNode(Node):
    """One actuator in the lock-step exchange."""

    #: commands stamped ahead of the step that are held back before the excess is rejected at once
    AHEAD_LIMIT = 1000

    def __init__(self, spec: ActuatorSpec):
        super().__init__(f"{spec.name}_plant")
        from interfaces.msg import (ActuatorCommand, ActuatorState, FaultEvent, InterfaceMap,  # noqa: PLC0415
                                    InterfaceTrajectory)

        self._State, self._Map, self._Fault = ActuatorState, InterfaceMap, FaultEvent
        self.spec = spec
        self.trace = StepTrace.from_env(self.get_name())
        values = declare_and_validate(self, spec.specs, prefix=f"{spec.name}.")
        values.update(declare_and_validate(self, fault_specs(spec.faults)))
        values.update(declare_and_validate(self, RUN_SPECS))
        self._master = values["run.master_id"]
        self._make_model, self._motor = spec.build(values)
        self.models = {mode: self._make_model(mode, None) for mode in MODES}
        self._fault = PlantFault(values["fault.kind"], values["fault.time"], values["fault.factor"])
        self._fault_on = False
        self._jammed: float | None = None
        self.mode = "active"             # mode of the current step
        self._next_mode = "active"       # mode asked for by the last command: from the next step on
        # per (mode, step, nodes): the coupling and its gains as message arrays (built once: surface_gain,
        # output_surface_gain, command_gain, output_command_gain)
        self._couplings: dict[tuple[str, float, int], tuple[ActuatorCoupling, tuple]] = {}
        self.done = False
        self.exit_code = 0
        self._coupling: ActuatorCoupling | None = None
        self._x = np.zeros(self.models["active"].A.shape[0])
        self._xd = 0.0                     # surface position at the start of the current step
        self._t_ns: int | None = None      # start of the current step
        self._k = 0                        # index (seq) of the current step
        self._u = 0.0                      # last applied command
        self._command: tuple[float, str] | None = None   # command of the current step
        self._early: tuple[float, str] | None = None     # command of the next step, come before this node advanced
        self._ahead: dict[int, int] = {}   # stamp -> count of commands stamped ahead of the step, held back
        self._trajectory = None
        self.run_id = 0
        self._previous_run = 0
        self._past_runs: set[int] = set()
        self._silent = ""                  # why this node takes no part in the rest of its run ("": it does)
        self._seq_map = 0
        self._pub_map = self.create_publisher(InterfaceMap, f"/{spec.name}/interface_map",
                                              qos(f"/{spec.name}/interface_map"))
        self._map_msg = InterfaceMap()
        self._map_msg.header.frame_id = spec.name
        self._pub_fault = self.create_publisher(FaultEvent, "/faults", qos("/faults"))
        self.guard = Guard(self, FaultEvent, self._pub_fault, lambda: self._t_ns or 0)
        self.create_subscription(ActuatorCommand, "/actuators/command", self._on_command, qos("/actuators/command"))
        self.create_subscription(InterfaceTrajectory, "/surface/interface_trajectory", self._on_trajectory,
                                 qos("/surface/interface_trajectory"))
        self.get_logger().info(f"{spec.name} model ready: states {', '.join(self.models['active'].states)}")

    # -- callbacks --------------------------------------------------------------------------------
    def _of_run(self, topic: str, msg) -> bool:
        """True for a message of the run this node takes part in; rejects another run's."""
        if msg.run_id == self.run_id and self.run_id:
            return not self._silent
        if self._previous_run and msg.run_id == self._previous_run:
            return False  # the last messages of the run before this one, still in flight at its end
        self.guard.reject(topic, "not this run's", f"run id {run_text(msg.run_id)}, stamp "
                          f"{from_stamp(msg.header.stamp) * 1e-9:.6f} s, seq {msg.seq}; "
                          + (f"this node is in run {run_text(self.run_id)}" if self.run_id else "no run started yet"))
        return False

    def _on_command(self, msg) -> None:
        topic = "/actuators/command"
        if not self._of_run(topic, msg):
            return
        value = getattr(msg, self.spec.command_field)
        mode_code = getattr(msg, f"{self.spec.name}_mode")
        if not math.isfinite(value + msg.step) or mode_code > self._State.MODE_DAMPING:
            self.guard.reject(topic, "not finite", f"{self.spec.command_field} {value!r}, step {msg.step!r} s, "
                              f"{self.spec.name}_mode {mode_code}")
            return
        t_ns = from_stamp(msg.header.stamp)
        command = (float(value), MODES[1] if mode_code == self._State.MODE_DAMPING else MODES[0])
        if t_ns > self._t_ns and self._coupling is not None and msg.seq == self._k + 1 \
                and t_ns == self._t_ns + round(self._coupling.dt * 1e9):
            if self._early is not None:
                self.guard.reject(topic, "duplicate", f"a second command for the step starting at "
                                  f"{t_ns * 1e-9:.6f} s (seq {msg.seq}), the next one of this actuator")
                return
            self._early = command  # the next step's, sent once the surface had solved this one: applied there
            return
        if t_ns > self._t_ns:  # never sent for a step this node has not reached: held back, reported there
            if len(self._ahead) >= self.AHEAD_LIMIT:
                self.guard.reject(topic, "stamp ahead of the step", f"stamp {t_ns * 1e-9:.6f} s while this actuator "
                                  f"is at {self._t_ns * 1e-9:.6f} s, and {self.AHEAD_LIMIT} more are held back")
                return
            self._ahead[t_ns] = self._ahead.get(t_ns, 0) + 1
            return
        if t_ns < self._t_ns or self._command is not None or msg.seq != self._k:
            reason = "stamp behind the step" if t_ns < self._t_ns else "duplicate" if self._command is not None \
                else "out of sequence"
            self.guard.reject(topic, reason, f"stamp {t_ns * 1e-9:.6f} s, seq {msg.seq}; this actuator is at the "
                              f"step starting at {self._t_ns * 1e-9:.6f} s (seq {self._k})")
            return
        self._command = command
        self._try_advance()

    def _on_trajectory(self, msg) -> None:
        topic = "/surface/interface_trajectory"
        if msg.nodes == 0:  # start of a run: initial state at the stamp
            why = refuse_start(self.run_id, msg.run_id, self._past_runs, self._master)
            if why is None and (from_stamp(msg.header.stamp) != 0 or msg.seq != 0 or not self._valid_next(msg)):
                why = (f"a start stamped {from_stamp(msg.header.stamp) * 1e-9:.6f} s, seq {msg.seq}, next step "
                       f"{msg.next_step!r} s with {msg.next_nodes} nodes (a run starts at t = 0, seq 0)")
            if why is not None:
                self.guard.reject(topic, "start refused", why)
                return
            self._start(msg)
            return
        if not self._of_run(topic, msg):
            return
        if self.spec.name in msg.stood_in:
            self._stood_in(msg)
            return
        end_ns = from_stamp(msg.header.stamp)
        c = self._coupling
        if not math.isfinite(sum(msg.position) + msg.step + msg.next_step) or not self._valid_next(msg) \
                or msg.nodes != c.nodes or abs(msg.step - c.dt) > 1e-12 or len(msg.position) != msg.nodes:
            self.guard.reject(topic, "not finite or wrong layout", f"stamp {end_ns * 1e-9:.6f} s: step {msg.step!r} s "
                              f"with {msg.nodes} nodes, {len(msg.position)} positions, next step {msg.next_step!r} s "
                              f"with {msg.next_nodes} nodes (finite? {finite(msg.position)}); this actuator's step "
                              f"is {c.dt} s with {c.nodes} nodes")
            return
        if end_ns - round(msg.step * 1e9) != self._t_ns or msg.seq != self._k + 1 or self._trajectory is not None:
            reason = ("duplicate" if self._trajectory is not None else "out of sequence"
                      if end_ns - round(msg.step * 1e9) == self._t_ns else "stamp not of the step")
            self.guard.reject(topic, reason, f"the trajectory of the step ending at {end_ns * 1e-9:.6f} s (seq "
                              f"{msg.seq}) does not follow this actuator's step starting at {self._t_ns * 1e-9:.6f} s "
                              f"(seq {self._k}): discarded, the actuator waits for its own step's trajectory")
            return
        self._trajectory = msg
        self._try_advance()

    @staticmethod
    def _valid_next(msg) -> bool:
        return msg.next_nodes == 0 or (0 < msg.next_step <= MAX_STEP and 0 < msg.next_nodes <= MAX_NODES)

    def _start(self, msg) -> None:
        """A new run: reset to the initial state, publish it and the map of the first step."""
        self.guard.new_run(msg.run_id)
        self._past_runs.add(self.run_id)
        self._previous_run, self.run_id = self.run_id, msg.run_id
        self._silent = ""
        self._x[:] = 0.0
        self._xd = 0.0
        self._u = 0.0
        self.mode = self._next_mode = "active"
        self._command = self._early = None
        self._ahead.clear()
        self._trajectory = None
        if self._fault_on:
            self.models = {mode: self._make_model(mode, None) for mode in MODES}
            self._couplings.clear()
        self._fault_on, self._jammed = False, None
        self._seq_map = 0
        self._k = 0
        self._t_ns = from_stamp(msg.header.stamp)
        self._publish(msg.next_step, msg.next_nodes)

    def _stood_in(self, msg) -> None:
        """The surface has taken this actuator over (it was silent past sim.peer_timeout): stay silent."""
        t = from_stamp(msg.header.stamp) * 1e-9
        why = (f"surface_plant stands in for {self.get_name()} (its map for t = {self._t_ns * 1e-9:.3f} s came too "
               f"late); this node resumed at t = {t:.3f} s of the run and stays silent until the next run starts")
        self.get_logger().error(why)
        self.guard.fault("stood_in", self.get_name(), why, self._Fault.SEVERITY_DEGRADED, from_stamp(msg.header.stamp))
        self._go_silent("stood in for")

    def _go_silent(self, why: str) -> None:
        self._silent = why
        self._ahead.clear()  # they were the run's commands for the stand-in's steps
        self._command = self._early = self._trajectory = None
        self.guard.end_of_run()

    # -- stepping ---------------------------------------------------------------------------------
    def _try_advance(self) -> None:
        traj = self._trajectory
        if traj is None or self._command is None:
            return
        self._trajectory = None
        if self.trace is not None:
            self.trace.mark("in", self._k + 1)
        u, self._next_mode = self._command
        self._command = None
        if self._jammed is not None:  # the spool is stuck where it was: the current has no effect
            u = self._jammed
        xd_nodes = np.asarray(traj.position)
        self._x = self._coupling.advance(self._x, self._xd, xd_nodes, u)
        self._xd = float(xd_nodes[-1])
        self._u = u
        self._t_ns = from_stamp(traj.header.stamp)
        self._k += 1
        self._command, self._early = self._early, None
        if self._ahead:
            self._reject_ahead(final=traj.next_nodes == 0)
        self._publish(traj.next_step, traj.next_nodes)
        if traj.next_nodes == 0:
            self.guard.end_of_run()

    def _reject_ahead(self, final: bool) -> None:
        """Commands held back for a step this node has now passed (or the run ended) were none of the run's.

        One held back for the step just reached is judged at the next step: until then a trajectory may
        still say that this node was stood in for (its commands then went to the stand-in).
        """
        due = [t for t in self._ahead if final or t < self._t_ns]
        for t in sorted(due):
            for _ in range(self._ahead.pop(t)):
                self.guard.reject("/actuators/command", "stamp ahead of the step",
                                  f"stamp {t * 1e-9:.6f} s arrived before this actuator reached the step before "
                                  f"it (the controller commands the step an actuator is at, or the next one once "
                                  f"the surface has solved this one): discarded, never applied")

    def _publish(self, next_step: float, next_nodes: int) -> None:
        """The map of the step starting now (the run's end: nothing, surface_plant publishes the final state)."""
        if next_nodes == 0:  # the run is over; else the map's offsets, affine in the state, tell
            if not finite(self._x):
                self._non_finite({"state": self._x})
            return
        if not self._fault_on and self._fault.due(self._t_ns):
            self._inject_fault()
        if self._next_mode != self.mode:
            self.get_logger().info(f"{self.spec.name}: {self.mode} -> {self._next_mode} mode at "
                                   f"t = {self._t_ns * 1e-9:.3f} s")
            self.mode = self._next_mode
        key = (self.mode, next_step, int(next_nodes))
        c, gains = self._couplings.get(key, (None, None))
        if c is None:
            try:
                model = self.models[self.mode]
                c = ActuatorCoupling(model, next_step, int(next_nodes), readout=state_readout(model, self._motor))
                why = None if finite(c.surface_gain.ravel(), c.command_gain, c.output_surface_gain.ravel(),
                                     c.output_command_gain) \
                    else non_finite({"surface_gain": c.surface_gain.ravel(), "command_gain": c.command_gain,
                                     "output_surface_gain": c.output_surface_gain.ravel(),
                                     "output_command_gain": c.output_command_gain})
            except (ValueError, np.linalg.LinAlgError) as exc:
                why = str(exc)
            if why is not None:  # checked once per model and step: the per-step check then covers the state
                self._non_finite({}, f"the {self.mode} model discretised over {next_step:g} s ({why})")
                return
            gains = tuple(float_array(g) for g in (c.surface_gain, c.output_surface_gain, c.command_gain,
                                                   c.output_command_gain))
            self._couplings[key] = c, gains
        self._coupling = c
        imap, omap = c.interface_map(self._x, self._xd), c.output_map(self._x, self._xd)
        if self._jammed is not None:  # the surface solves with the command sent: fold the held one in
            imap, omap = imap.with_command_held(self._jammed), omap.with_command_held(self._jammed)
        start = c.outputs(self._x, self._xd, self._u)
        if not math.isfinite(imap.force_start + float(imap.offset.sum()) + float(omap.offset.sum())
                             + float(start.sum())):  # affine in the state: covers it
            self._non_finite({"force_start": imap.force_start, "offset": imap.offset, "output_offset": omap.offset,
                              "output_start": start, "state": self._x, "command_gain": imap.command_gain},
                             f"the interface map of the step of {next_step:g} s with {next_nodes} nodes")
            return
        m = self._map_msg  # built once, every field filled in here (a new message cost more than its publication)
        set_stamp(m.header.stamp, self._t_ns)
        m.seq = self._seq_map
        m.run_id = self.run_id
        m.step = next_step
        m.nodes = int(next_nodes)
        m.force_start = imap.force_start
        m.offset = float_array(imap.offset)
        # in every map, never left empty: a map then stands alone (a bag cut anywhere, a late subscriber), and
        # Fast CDR sizes an empty float64[] with its alignment but writes it without: the payload then ends in
        # junk bytes that rosbags refuses ("CDR message size mismatch")
        m.surface_gain, m.output_surface_gain = gains[0], gains[1]
        if self._jammed is None:  # the coupling's own command gains
            m.command_gain, m.output_command_gain = gains[2], gains[3]
        else:
            m.command_gain, m.output_command_gain = float_array(imap.command_gain), float_array(omap.command_gain)
        m.mode = self._State.MODE_DAMPING if self.mode == "damping" else self._State.MODE_ACTIVE
        m.output_start = float_array(start)
        m.output_offset = float_array(omap.offset)
        m.state = float_array(self._x)
        self._pub_map.publish(m)
        self._seq_map += 1
        if self.trace is not None:
            self.trace.mark("out", self._k)

    def _non_finite(self, named: dict, what: str = "the model") -> None:
        """This node's own physics gave a non-finite value: report it (the master fails the run), stay silent."""
        why = (f"{self.get_name()}: non-finite value in {what} at t = {self._t_ns * 1e-9:.6f} s"
               + (f": {non_finite(named)}" if named else "") + f" (check the {self.spec.name}.* parameters)")
        self.get_logger().fatal(why)
        self.guard.fault("non_finite", self.get_name(), why, self._Fault.SEVERITY_INVALID)
        self._go_silent("non-finite physics")

    def close(self) -> None:
        """At shutdown: log what the last run rejected or ignored (actuation_core.ros.run calls it)."""
        self.guard.end_of_run()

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
        self.guard.fault(kind, self.get_name(), detail, self._Fault.SEVERITY_DEGRADED)
