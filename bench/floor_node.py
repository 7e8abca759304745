"""The transport floor of the lock-step: the same processes, hops, topics, QoS, executor and message sizes as the
distributed run, without any physics (bench only; run by bench/bench_floor.py).

    python bench/floor_node.py ROLE STEPS [READERS]   # ROLE: surface_plant, ha_plant, eha_plant, sync_controller

READERS (default 0): readers of every topic beside the lock-step's own, e.g. 1 with the bag recorder running:
surface_plant starts the chain only when it sees them on every topic (and 1 s later, for the other writers to
match them).

Per exchange step, as the real nodes do: surface_plant publishes the trajectory (M = 10 positions), both
actuators' states, its own state, ``/clock`` and the load; each actuator, holding the trajectory and the command
of the step before, publishes its maps (M offsets, M command gains, K = 7 output values at the start, K output
offsets and command gains, the M x M surface gains and K x M output gains, its model state); the controller,
holding the three states, publishes the command and its state; surface_plant, holding both maps and the
command, closes the step. Messages are built once and only restamped: what is left is
the cost of rclpy, the executor and DDS. Every process marks its steps (actuation_core.steptrace) when
ACTUATION_STEP_TRACE is set, and the nodes are named like the real ones, so one breakdown serves both.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from actuation_core.ros import float_array, qos, run, to_stamp
from actuation_core.steptrace import StepTrace

M, K, H_NS = 10, 7, 1_000_000


class Floor(Node):
    def __init__(self, role: str, steps: int, readers: int = 0) -> None:
        super().__init__(role)  # no use_sim_time, as the runner starts the nodes
        from interfaces.msg import (ActuatorCommand, ActuatorState, ControllerState, InterfaceMap,  # noqa: PLC0415
                                    InterfaceTrajectory, Load, SurfaceState)
        from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: PLC0415

        self.role, self.steps, self.k, self.done, self.final = role, steps, 0, False, False
        self.readers = readers  # readers of every topic beside the lock-step's own (1: a recorder)
        self.trace = StepTrace.from_env(role)
        self.last = 0.0  # time.monotonic() of the last message (0: none yet)
        self.wall = Clock(clock_type=ClockType.STEADY_TIME)  # timers on wall time: /clock stops with the run
        self.create_timer(0.5, self._idle, clock=self.wall)
        self.have: dict[str, int] = {}
        pub = lambda typ, topic: self.create_publisher(typ, topic, qos(topic))  # noqa: E731
        sub = lambda typ, topic, key: self.create_subscription(  # noqa: E731
            typ, topic, lambda m: self._on(key, m), qos(topic))
        if role == "surface_plant":
            self.p = [pub(InterfaceTrajectory, "/surface/interface_trajectory"), pub(SurfaceState, "/surface/state"),
                      pub(ClockMsg, "/clock"), pub(Load, "/surface/load"), pub(ActuatorState, "/ha/state"),
                      pub(ActuatorState, "/eha/state")]
            self.traj, self.state, self.clock, self.load = InterfaceTrajectory(), SurfaceState(), ClockMsg(), Load()
            self.astate = {"ha": ActuatorState(), "eha": ActuatorState()}
            for w, st in self.astate.items():
                st.header.frame_id = w
            self.traj.step, self.traj.nodes, self.traj.next_step, self.traj.next_nodes = 1e-3, M, 1e-3, M
            self.traj.position = float_array(np.linspace(0, 1e-3, M))
            self.load.profile = "square"
            self.need = {"ha": "map", "eha": "map", "cmd": "cmd"}
            sub(InterfaceMap, "/ha/interface_map", "ha")
            sub(InterfaceMap, "/eha/interface_map", "eha")
            sub(ActuatorCommand, "/actuators/command", "cmd")
            self.started, self.settle = False, None
            self.create_timer(0.05, self._try_start, clock=self.wall)
        elif role in ("ha_plant", "eha_plant"):
            w = role.split("_")[0]
            self.p = [pub(InterfaceMap, f"/{w}/interface_map")]
            self.map = InterfaceMap()
            self.map.header.frame_id = w
            self.map.step, self.map.nodes = 1e-3, M
            self.offset, self.gain = float_array(np.ones(M)), float_array(np.ones(M))
            self.outputs = float_array(np.ones(K))
            self.x = float_array(np.ones(3 if w == "ha" else 4))
            self.gains, self.output_gains = float_array(np.ones(M * M)), float_array(np.ones(K * M))
            sub(InterfaceTrajectory, "/surface/interface_trajectory", "traj")
            sub(ActuatorCommand, "/actuators/command", "cmd")
        else:
            self.p = [pub(ActuatorCommand, "/actuators/command"), pub(ControllerState, "/controller/state")]
            self.cmd, self.cstate = ActuatorCommand(), ControllerState()
            self.cmd.step = 1e-3
            self.cstate.controller, self.cstate.mode = "pid", "active_active"
            sub(ActuatorState, "/ha/state", "ha")
            sub(ActuatorState, "/eha/state", "eha")
            sub(SurfaceState, "/surface/state", "surface")

    # -- surface_plant -------------------------------------------------------------------------------
    def _try_start(self) -> None:
        if self.started:
            return
        if self.settle is not None:  # every reader is there: give the other writers time to match the recorder
            if time.monotonic() >= self.settle:
                self.started = True
                self._publish_surface(start=True)
            return
        p, r = self.p, self.readers
        if all(pub.get_subscription_count() >= n + r for pub, n in zip(p, (2, 1, 0, 0, 1, 1))) and \
                all(self.count_publishers(t) >= 1 for t in ("/ha/interface_map", "/eha/interface_map",
                                                            "/actuators/command")) and \
                all(self.count_subscribers(t) >= n + r for t, n in (("/ha/interface_map", 1), ("/eha/interface_map", 1),
                                                                    ("/actuators/command", 3),
                                                                    ("/controller/state", 0))):
            self.settle = time.monotonic() + (1.0 if r else 0.0)

    def _publish_surface(self, start: bool = False) -> None:
        stamp = to_stamp(self.k * H_NS)
        tr = self.traj
        tr.header.stamp, tr.seq = stamp, self.k
        tr.nodes = 0 if start else M
        final = self.k >= self.steps
        tr.next_nodes = 0 if final else M
        self.p[0].publish(tr)
        if self.trace is not None:
            self.trace.mark("out", self.k)
        if not start:  # the actuators' states at the start come with their first maps
            self._publish_states(stamp)
        self.state.header.stamp, self.state.seq = stamp, self.k
        self.p[1].publish(self.state)
        self.clock.clock = stamp
        self.p[2].publish(self.clock)
        if not final:
            self.load.header.stamp, self.load.seq = stamp, self.k
            self.p[3].publish(self.load)
        if final:
            self._finish()

    def _publish_states(self, stamp) -> None:
        for i, st in enumerate(self.astate.values()):
            st.header.stamp, st.seq = stamp, self.k
            self.p[4 + i].publish(st)

    # -- every role ----------------------------------------------------------------------------------
    def _idle(self) -> None:
        """Leave 3 s after the last message (the run is over even if its last sample did not come)."""
        if self.last and time.monotonic() - self.last > 3.0:
            self.done = True

    def _on(self, key: str, msg) -> None:
        j = msg.seq
        self.last = time.monotonic()
        if self.role == "surface_plant":
            self.have[key] = j
            if self.k == 0 and key != "cmd" and j == 0:  # an actuator's first state comes with its first map
                st = self.astate[key]
                st.header.stamp, st.seq = to_stamp(0), 0
                self.p[4 if key == "ha" else 5].publish(st)
            if all(self.have.get(n) == self.k for n in ("ha", "eha", "cmd")):
                if self.trace is not None:
                    self.trace.mark("in", self.k)
                self.k += 1
                self._publish_surface()
        elif self.role in ("ha_plant", "eha_plant"):
            if key == "traj":
                self.have["traj"], self.final = j, msg.next_nodes == 0
            else:
                self.have["cmd"] = j
            # step k: the trajectory ending at t_k (seq k) and the command of the step before (seq k - 1)
            if self.have.get("traj") == self.k and (self.k == 0 or self.have.get("cmd") == self.k - 1):
                self._publish_actuator(self.k)
        else:
            self.have[key] = j
            if all(self.have.get(n) == self.k for n in ("ha", "eha", "surface")):
                if self.trace is not None:
                    self.trace.mark("in", self.k)
                stamp = to_stamp(self.k * H_NS)
                self.cmd.header.stamp, self.cmd.seq = stamp, self.k
                self.p[0].publish(self.cmd)
                if self.trace is not None:
                    self.trace.mark("out", self.k)
                self.cstate.header.stamp, self.cstate.seq = stamp, self.k
                self.p[1].publish(self.cstate)
                self.k += 1
                if self.k > self.steps:
                    self._finish()

    def _finish(self) -> None:
        """Done: leave in a second (the reliable samples just published still reach their readers)."""
        self.create_timer(2.0, lambda: setattr(self, "done", True), clock=self.wall)

    def _publish_actuator(self, t: int) -> None:
        if self.trace is not None and t > 0:
            self.trace.mark("in", t)
        if self.final:
            self.k = t + 1
            self._finish()
            return
        m = self.map
        m.header.stamp, m.seq = to_stamp(t * H_NS), t
        m.offset, m.command_gain, m.state = self.offset, self.gain, self.x
        m.output_start, m.output_offset, m.output_command_gain = self.outputs, self.outputs, self.outputs
        m.surface_gain, m.output_surface_gain = self.gains, self.output_gains
        self.p[0].publish(m)
        if self.trace is not None:
            self.trace.mark("out", t)
        self.k = t + 1


def main() -> int:
    role, steps = sys.argv[1], int(sys.argv[2])
    readers = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    return run(lambda: Floor(role, steps, readers), args=[])


if __name__ == "__main__":
    sys.exit(main())
