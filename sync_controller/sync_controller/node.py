"""sync_controller: the controller node, closing the loop over topics at a fixed rate.

Each control step it waits for the samples of both actuators and of the
surface at ``t_k`` (``/ha/state``, ``/eha/state``, ``/surface/state``),
computes the commands of the selected controller and publishes them on
``/actuators/command`` (held over ``[t_k, t_k + 1/control_rate)``) together
with every component on ``/controller/state``.
"""
from __future__ import annotations

import sys

from rclpy.node import Node

from actuation_core.params import Spec, positive
from actuation_core.ros import declare_and_validate, from_stamp, qos, run, to_stamp
from sync_controller.control import LIMIT_SPECS, PID_SPECS, Command, Limits, Measurement
from sync_controller.controllers import CONTROLLERS, make_controller, controller_specs
from sync_controller.demand import DEMAND_SPECS, DemandProfile

NODE_SPECS = (
    positive("control_rate", "Hz", "sampling rate of the controller = 1 / exchange step", default=1000.0,
             high=100000.0),
    Spec("controller", "-", "control strategy at start", kind=str, choices=CONTROLLERS, default="pid"),
)


class ControllerNode(Node):
    def __init__(self):
        super().__init__("sync_controller")
        from interfaces.msg import ActuatorCommand, ActuatorState, ControllerState, SurfaceState  # noqa: PLC0415

        self._Cmd, self._CState = ActuatorCommand, ControllerState
        v = declare_and_validate(self, NODE_SPECS + DEMAND_SPECS + LIMIT_SPECS + PID_SPECS + controller_specs())
        self.values = v
        self.dt = 1.0 / v["control_rate"]
        self.limits = Limits.from_values(v)
        self.demand = DemandProfile.from_values(v)
        self.controller = make_controller(v["controller"], self.dt, v, self.limits)
        self.done = False
        self.exit_code = 0
        self.seq = 0
        self.samples: dict[int, dict[str, object]] = {}
        self.pub_cmd = self.create_publisher(ActuatorCommand, "/actuators/command", qos("/actuators/command"))
        self.pub_state = self.create_publisher(ControllerState, "/controller/state", qos("/controller/state"))
        for topic, typ in (("/ha/state", ActuatorState), ("/eha/state", ActuatorState),
                           ("/surface/state", SurfaceState)):
            key = topic.split("/")[1]
            self.create_subscription(typ, topic, lambda m, key=key: self._on_sample(key, m), qos(topic))
        self.get_logger().info(f"controller '{self.controller.name}' at {v['control_rate']:g} Hz, "
                               f"demand {self.demand.source}")

    def _on_sample(self, key: str, msg) -> None:
        t_ns = from_stamp(msg.header.stamp)
        if key == "ha" and msg.seq == 0:  # a new run starts: forget the last one
            self.samples = {k: s for k, s in self.samples.items() if k >= t_ns}
            self.controller.reset()
            self.seq = 0
        slot = self.samples.setdefault(t_ns, {})
        slot[key] = msg
        if len(slot) == 3:
            del self.samples[t_ns]
            self._control(t_ns, slot)

    def _control(self, t_ns: int, s: dict) -> None:
        ha, eha, sf = s["ha"], s["eha"], s["surface"]
        t = t_ns * 1e-9
        m = Measurement(t=t, demand=self.demand(t), ha_position=ha.position, ha_velocity=ha.velocity,
                        ha_pressure=ha.load_pressure, ha_force=ha.force, eha_position=eha.position,
                        eha_velocity=eha.velocity, eha_pressure=eha.load_pressure, eha_force=eha.force,
                        surface_position=sf.position, surface_velocity=sf.velocity)
        c: Command = self.controller.step(m)
        stamp = to_stamp(t_ns)
        cmd = self._Cmd()
        cmd.header.stamp = stamp
        cmd.seq = self.seq
        cmd.step = self.dt
        cmd.ha_current = float(c.ha_current)
        cmd.eha_voltage = float(c.eha_voltage)
        self.pub_cmd.publish(cmd)
        st = self._CState()
        st.header.stamp = stamp
        st.seq = self.seq
        st.controller = self.controller.name
        st.mode = "active_active"
        st.demand = m.demand
        for key, value in c.as_dict().items():
            if key not in ("ha_current", "eha_voltage"):
                setattr(st, key, type(getattr(st, key))(value))
        self.pub_state.publish(st)
        self.seq += 1


def main(args=None) -> None:
    sys.exit(run(ControllerNode, args))


if __name__ == "__main__":
    main()
