"""sync_controller: the controller node, closing the loop over topics at a fixed rate.

Each control step it waits for the samples of both actuators and of the
surface at ``t_k`` (``/ha/state``, ``/eha/state``, ``/surface/state``),
computes the commands of the selected controller and publishes them on
``/actuators/command`` (held over ``[t_k, t_k + 1/control_rate)``) together
with every component on ``/controller/state``.

Demands come from the built-in scenario profile or, with
``demand.source: topic``, from an external FCC on ``/fcc/demand`` (validated:
see :class:`sync_controller.demand.FCCDemand`). Operator services:
``/controller/select`` and ``/controller/set_mode``. Status (controller,
mode, FCC state, rejected demands) on ``/controller/status``.
"""
from __future__ import annotations

import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from actuation_core.params import Spec, positive
from actuation_core.topics import by_name
from actuation_core.ros import declare_and_validate, fault_event, from_stamp, qos, run, to_stamp
from sync_controller.control import LIMIT_SPECS, PID_SPECS, Limits, Measurement
from eha_plant.model import SPECS as EHA_SPECS, EHAParams
from ha_plant.model import SPECS as HA_SPECS, HAParams
from sync_controller.controllers import CONTROLLERS, controller_specs
from sync_controller.demand import DEMAND_SPECS, FCC_SPECS, DemandProfile, FCCDemand
from sync_controller.faults import INPUT_FAULT_SPECS, WATCHDOG_SPECS, InputFault, Sample, Watchdog
from sync_controller.supervisor import MODES, Supervisor

NODE_SPECS = (
    positive("control_rate", "Hz", "sampling rate of the controller = 1 / exchange step", default=1000.0,
             high=100000.0),
    Spec("controller", "-", "control strategy at start", kind=str, choices=CONTROLLERS, default="pid"),
    Spec("mode", "-", "operating mode at start", kind=str, choices=MODES, default="active_active"),
)

FCC_STATE = {"internal": 0, "waiting": 1, "ok": 2, "hold": 3, "safe": 4}


class ControllerNode(Node):
    def __init__(self):
        super().__init__("sync_controller")
        from interfaces.msg import (ActuatorCommand, ActuatorState, ControllerState,  # noqa: PLC0415
                                    ControllerStatus, Demand, FaultEvent, SimStatus, SurfaceState)
        from interfaces.srv import SelectController, SetMode  # noqa: PLC0415

        self._Cmd, self._CState, self._Status, self._AState = ActuatorCommand, ControllerState, ControllerStatus, \
            ActuatorState
        # changed while running (ros2 param set): the strategy, the mode and every gain; the rest at start
        live = {"controller": lambda n, v: self.sup.select(v), "mode": lambda n, v: self._set_mode(v)}
        live.update({spec.name: self._retune for spec in PID_SPECS + controller_specs()})
        v = declare_and_validate(self, NODE_SPECS + DEMAND_SPECS + FCC_SPECS + LIMIT_SPECS + PID_SPECS
                                 + controller_specs() + WATCHDOG_SPECS + INPUT_FAULT_SPECS, live=live)
        self.input_fault = InputFault(v)
        self.watchdog = Watchdog(v)
        self.used: dict[str, Sample] = {}
        # nominal plant models of the model-based controllers (the same /** values as the plants by default)
        models = {"ha": HAParams.from_values(declare_and_validate(self, HA_SPECS, prefix="ha.")),
                  "eha": EHAParams.from_values(declare_and_validate(self, EHA_SPECS, prefix="eha."))}
        self.dt = 1.0 / v["control_rate"]
        demand = DemandProfile.from_values(v)
        self.sup = Supervisor(self.dt, v, Limits.from_values(v), v["controller"], demand,
                              FCCDemand(v) if demand.source == "topic" else None, models)
        self.initial_mode = v["mode"]
        self.sup.set_mode(self.initial_mode, 0.0, "start")
        self.done = False
        self.exit_code = 0
        self.seq = 0
        self.t_now = 0.0
        self.samples: dict[int, dict[str, object]] = {}
        self.pub_cmd = self.create_publisher(ActuatorCommand, "/actuators/command", qos("/actuators/command"))
        self.pub_state = self.create_publisher(ControllerState, "/controller/state", qos("/controller/state"))
        self.pub_status = self.create_publisher(ControllerStatus, "/controller/status", qos("/controller/status"))
        self.pub_fault = self.create_publisher(FaultEvent, "/faults", qos("/faults"))
        self._Fault = FaultEvent
        self.last_controlled = -1
        self.lost: set[str] = set()
        self.silent: set[str] = set()      # actuators whose DDS deadline or liveliness was missed
        self._last_sample_wall = 0.0
        # the master's run state: the DDS watchdogs only speak while a run is going on (after a finished
        # run no sample comes, by design)
        self._SimStatus = SimStatus
        self._sim_state: int | None = None
        self.create_subscription(SimStatus, "/sim/status", self._on_sim_status, qos("/sim/status"))
        for topic, typ in (("/ha/state", ActuatorState), ("/eha/state", ActuatorState),
                           ("/surface/state", SurfaceState)):
            key = topic.split("/")[1]
            watch = SubscriptionEventCallbacks(
                deadline=lambda e, key=key: self._on_deadline(key, e),
                liveliness=lambda e, key=key: self._on_liveliness(key, e)) if key != "surface" else None
            self.create_subscription(typ, topic, lambda m, key=key: self._on_sample(key, m), qos(topic),
                                     event_callbacks=watch)
        events = SubscriptionEventCallbacks(incompatible_type=self._on_incompatible_type,
                                            incompatible_qos=self._on_incompatible_qos)
        self.create_subscription(Demand, "/fcc/demand", self._on_demand, qos("/fcc/demand"),
                                 event_callbacks=events)
        self.create_service(SelectController, "/controller/select", self._on_select)
        self.create_service(SetMode, "/controller/set_mode", self._on_set_mode)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_status, clock=wall)
        self._wrong_publishers: set[bytes] = set()
        self.create_timer(0.2, self._check_demand_publishers, clock=wall)
        self._last_fcc = None
        self.get_logger().info(f"controller '{self.sup.controller.name}' at {v['control_rate']:g} Hz, mode "
                               f"{self.sup.mode}, demand from {'/fcc/demand' if self.sup.fcc else 'the scenario'}")

    # -- inputs -----------------------------------------------------------------------------------
    def _on_sample(self, key: str, msg) -> None:
        t_ns = from_stamp(msg.header.stamp)
        if key == "surface" and msg.seq == 0:  # a new run starts: forget the last one
            self.samples = {k: s for k, s in self.samples.items() if k >= t_ns}
            self.sup.reset()
            self.sup.set_mode(self.initial_mode, 0.0, "start")
            self.seq = 0
            self.last_controlled = -1
            self.lost = set()
            self.input_fault.reset()
            self.watchdog.reset()
            self.used = {}
        if t_ns <= self.last_controlled:  # a stand-in repeating a sample already used
            return
        if key != "surface" and msg.mode == self._AState.MODE_FAILED and key not in self.lost:
            self._actuator_lost(key, t_ns * 1e-9)
        self._last_sample_wall = time.monotonic()
        if key in self.silent and msg.mode != self._AState.MODE_FAILED:
            self.silent.discard(key)
        slot = self.samples.setdefault(t_ns, {})
        slot[key] = msg
        if len(slot) == 3:
            del self.samples[t_ns]
            self.last_controlled = t_ns
            self._control(t_ns, slot)

    def _actuator_lost(self, key: str, t: float, why: str | None = None) -> None:
        """An actuator is lost (stand-in state or stale samples): continue with the other one (A/P)."""
        self.lost.add(key)
        other = "eha" if key == "ha" else "ha"
        why = why or f"{key}_plant lost at t = {t:.3f} s (its state now comes from surface_plant's damping model)"
        if other in self.lost:
            self.get_logger().error(why + "; both actuators are lost: the surface is uncontrolled")
            return
        self.get_logger().error(why + f": switching to {other}_active")
        self.sup.set_mode(f"{other}_active", t, why)
        self._fault("mode_change", f"{key}_plant", f"active_active -> {other}_active: {why}", t,
                    severity=self._Fault.SEVERITY_DEGRADED)
        self._publish_status()

    def _fault(self, kind: str, target: str, detail: str, t: float | None = None, *, severity: int) -> None:
        t_ns = round((self.t_now if t is None else t) * 1e9)
        self.pub_fault.publish(fault_event(self._Fault, t_ns, "sync_controller", kind, target, detail,
                                           severity=severity))

    def _on_demand(self, msg) -> None:
        fcc = self.sup.fcc
        if fcc is None:
            return
        why = fcc.offer(float(msg.position), from_stamp(msg.header.stamp) * 1e-9, self.t_now)
        if why is not None:
            self.get_logger().warn(f"rejected demand seq {msg.seq}: {why}; holding {fcc.value:.6g} m",
                                   throttle_duration_sec=1.0)
            self._publish_status()

    # -- DDS watchdogs (wall clock): they tell why the lock-step stalls; the sim-time watchdog acts --
    def _on_sim_status(self, msg) -> None:
        self._sim_state = msg.state

    def _running(self) -> bool:
        if self._sim_state is not None and self._sim_state != self._SimStatus.STATE_RUNNING:
            return False
        return self.last_controlled >= 0 and time.monotonic() - self._last_sample_wall < 5.0

    def _on_deadline(self, key: str, event) -> None:
        if self._running() and key not in self.silent:
            self.silent.add(key)
            self.get_logger().warn(f"{key}_plant: no /{key}/state sample for {by_name(f'/{key}/state').deadline:g} s "
                                   f"(DDS deadline missed {event.total_count} times): the lock-step waits for it")
            self._publish_status()

    def _on_liveliness(self, key: str, event) -> None:
        if event.alive_count == 0 and event.not_alive_count_change > 0:
            self.get_logger().warn(f"{key}_plant lost its DDS liveliness (lease expired): its process may be gone")
            self.silent.add(key)
            self._publish_status()

    def _on_incompatible_type(self, event=None, who: str = "a publisher") -> None:
        why = f"{who} on /fcc/demand has another message type than interfaces/msg/Demand: ignored"
        self.get_logger().error(why)
        if self.sup.fcc is not None:
            self.sup.fcc.rejected += 1
            self.sup.fcc.last_rejection = why
        self._publish_status()

    def _check_demand_publishers(self) -> None:
        """Fast DDS does not raise the incompatible-type event: look for wrong-typed publishers in the graph."""
        wrong = {bytes(i.endpoint_gid): f"{i.node_namespace.rstrip('/')}/{i.node_name} ({i.topic_type})"
                 for i in self.get_publishers_info_by_topic("/fcc/demand") if i.topic_type != "interfaces/msg/Demand"}
        for gid in wrong.keys() - self._wrong_publishers:
            self._on_incompatible_type(who=f"publisher {wrong[gid]}")
        self._wrong_publishers = set(wrong)

    def _on_incompatible_qos(self, event) -> None:
        self.get_logger().error(f"a publisher on /fcc/demand offers an incompatible QoS (policy "
                                f"{event.last_policy_kind}): publish reliable, volatile, keep last")

    # -- services ---------------------------------------------------------------------------------
    def _on_select(self, request, response):
        return self._answer("select controller", response, lambda: self.sup.select(request.controller))

    def _on_set_mode(self, request, response):
        return self._answer("set mode", response, lambda: self._set_mode(request.mode))

    def _retune(self, name: str, value) -> None:
        values = dict(self.sup.values)
        values[name] = value
        self.sup.retune(values)
        self._publish_status()

    def _set_mode(self, mode: str) -> str:
        needs = {"active_active": {"ha", "eha"}, "ha_active": {"ha"}, "eha_active": {"eha"}}.get(mode, set())
        if needs & self.lost:
            raise ValueError(f"mode {mode!r} needs {', '.join(sorted(needs & self.lost))}_plant, which is lost")
        before = self.sup.mode
        message = self.sup.set_mode(mode, self.t_now)
        if self.sup.mode != before:
            self._fault("mode_change", "sync_controller", f"{before} -> {self.sup.mode} by the operator",
                        severity=self._Fault.SEVERITY_INFO)
        return message

    def _answer(self, what: str, response, act):
        """Answer a service: success and ``act()``'s message, or the reason it refused (ValueError)."""
        try:
            response.message = act()
            response.success = True
        except ValueError as exc:
            response.success, response.message = False, str(exc)
        self.get_logger().info(f"{what}: {response.message}")
        self._publish_status()
        return response

    # -- the control step -------------------------------------------------------------------------
    def _inputs(self, t: float, s: dict) -> dict:
        """The samples the control law sees: after the injected sensor-path fault, with the watchdog.

        Without a sensor-path fault these are the messages themselves (no copy on the control step).
        """
        failed = self._AState.MODE_FAILED
        f = self.input_fault
        if not f.active:
            for key in ("ha", "eha"):
                self._watch(key, s[key].mode != failed, t)
            return s
        raw = {"ha": Sample(t, s["ha"].position, s["ha"].velocity, s["ha"].load_pressure, s["ha"].force,
                            s["ha"].mode == failed),
               "eha": Sample(t, s["eha"].position, s["eha"].velocity, s["eha"].load_pressure, s["eha"].force,
                             s["eha"].mode == failed),
               "surface": Sample(t, s["surface"].position, s["surface"].velocity)}
        if f.acting(t) and not f.announced:
            f.announced = True
            self._fault(f"sensor_{f.kind}", f.topic, f.describe(), t, severity=self._Fault.SEVERITY_DEGRADED)
        for key, sample in raw.items():
            got = f.apply(key, sample)
            if got is not None or key not in self.used:
                self.used[key] = got if got is not None else sample
            if key != "surface":
                self._watch(key, got is not None and not sample.failed, t)
        return self.used

    def _watch(self, key: str, fresh: bool, t: float) -> None:
        """One control period of the staleness watchdog for actuator ``key``."""
        if self.watchdog.update(key, fresh) and key not in self.lost:
            self._actuator_lost(key, t, f"{key}_plant: no fresh sample for {self.watchdog.limit} control "
                                        f"periods at t = {t:.3f} s (watchdog.periods)")

    def _control(self, t_ns: int, s: dict) -> None:
        t = self.t_now = t_ns * 1e-9
        u = self._inputs(t, s)
        ha, eha, sf = u["ha"], u["eha"], u["surface"]
        m = Measurement(t=t, demand=0.0, ha_position=ha.position, ha_velocity=ha.velocity,
                        ha_pressure=ha.load_pressure, ha_force=ha.force, eha_position=eha.position,
                        eha_velocity=eha.velocity, eha_pressure=eha.load_pressure, eha_force=eha.force,
                        surface_position=sf.position, surface_velocity=sf.velocity)
        d = self.sup.step(m)
        c = d.command
        stamp = to_stamp(t_ns)
        cmd = self._Cmd()
        cmd.header.stamp = stamp
        cmd.seq = self.seq
        cmd.step = self.dt
        cmd.ha_current = float(c.ha_current)
        cmd.eha_voltage = float(c.eha_voltage)
        damping, active = self._AState.MODE_DAMPING, self._AState.MODE_ACTIVE
        cmd.ha_mode = damping if d.ha_mode == "damping" else active
        cmd.eha_mode = damping if d.eha_mode == "damping" else active
        self.pub_cmd.publish(cmd)
        st = self._CState()
        st.header.stamp = stamp
        st.seq = self.seq
        st.controller = self.sup.controller.name
        st.mode = self.sup.mode
        st.demand = d.measurement.demand
        st.reference_position, st.reference_velocity = c.reference_position, c.reference_velocity
        st.reference_acceleration = c.reference_acceleration
        st.ha_feedforward, st.ha_feedback, st.ha_force_fighting = c.ha_feedforward, c.ha_feedback, \
            c.ha_force_fighting
        st.eha_feedforward, st.eha_feedback, st.eha_force_fighting = c.eha_feedforward, c.eha_feedback, \
            c.eha_force_fighting
        st.ha_saturated, st.eha_saturated = bool(c.ha_saturated), bool(c.eha_saturated)
        self.pub_state.publish(st)
        self.seq += 1
        if self.sup.fcc is not None:
            fcc_state = self.sup.fcc.state(t)
            if fcc_state != self._last_fcc:
                if self._last_fcc is not None:
                    self.get_logger().warn(f"FCC demand state {self._last_fcc} -> {fcc_state} at t = {t:.3f} s")
                self._last_fcc = fcc_state
                self._publish_status()

    def _publish_status(self) -> None:
        s = self._Status()
        s.header.stamp = to_stamp(round(self.t_now * 1e9))
        s.controller = self.sup.controller.name
        s.mode = self.sup.mode
        s.mode_since = self.sup.mode_since
        s.mode_reason = self.sup.mode_reason
        fcc = self.sup.fcc
        s.fcc = FCC_STATE["internal"] if fcc is None else FCC_STATE[fcc.state(self.t_now)]
        s.demand = self.sup.demand(self.t_now)
        if fcc is not None:
            s.demands_accepted, s.demands_rejected, s.last_rejection = fcc.accepted, fcc.rejected, \
                fcc.last_rejection
        s.ha_alive = not ({"ha"} & (self.lost | self.silent))
        s.eha_alive = not ({"eha"} & (self.lost | self.silent))
        self.pub_status.publish(s)


def main(args=None) -> None:
    sys.exit(run(ControllerNode, args))


if __name__ == "__main__":
    main()
