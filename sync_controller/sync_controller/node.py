"""sync_controller: the controller node, closing the loop over topics at a fixed rate.

Each control step it waits for the samples of both actuators and of the
surface at ``t_k`` (``/ha/state``, ``/eha/state``, ``/surface/state``, all three published by
surface_plant as soon as it has solved the step: the actuators' from their output maps),
computes the commands of the selected controller and publishes them on
``/actuators/command`` (held over ``[t_k, t_k + 1/control_rate)``) together
with every component on ``/controller/state``.

Demands come from the built-in scenario profile or, with
``demand.source: topic``, from an external FCC on ``/fcc/demand`` (sender,
seq, stamp and value checks, deadlines and rate limits: see
:class:`sync_controller.demand.FCCDemand`; with ``demand.lockstep`` every
control step waits for the FCC's demand of that step). Operator services:
``/controller/select`` and ``/controller/set_mode``. Status (controller,
mode, FCC state and sender, demand counters, actuator health on simulated
time) on ``/controller/status``; sender changes, rejected senders, lock-step
misses and FCC state changes on ``/faults``. The fault monitor
(:mod:`sync_controller.monitor`, run by the Supervisor) reports what it
detects on ``/faults``.

Samples are taken only from the current run (its id adopted from the first samples of a run, seq 0 at
t = 0, under the rules of :mod:`actuation_core.integrity`), for the step the controller is at (stamp
and seq), once per topic, with finite values; the rest is rejected and reported
(``actuation_core.ros.Guard``). Once surface_plant stands in for an actuator (its samples come with
mode FAILED), that actuator's own late samples are ignored. A non-finite command (the controller's
own maths) is reported on ``/faults`` as ``non_finite`` and not sent: the master fails the run.
"""
from __future__ import annotations

import math
import re
import sys
import time
from collections import deque

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from actuation_core.integrity import non_finite, refuse_start, run_text
from actuation_core.topics import FCC_DEPTH, by_name
from actuation_core.steptrace import StepTrace
from actuation_core.ros import Guard, declare_and_validate, from_stamp, qos, run, set_stamp, to_stamp
from sync_controller.control import PID_SPECS, Limits, Measurement
from eha_plant.model import SPECS as EHA_SPECS, EHAParams
from ha_plant.model import SPECS as HA_SPECS, HAParams
from sync_controller.controllers import controller_specs
from sync_controller.demand import DemandProfile, FCCDemand
from sync_controller.faults import InputFault, Sample, Watchdog
from sync_controller.specs import PARAMETER_SPECS
from sync_controller.supervisor import Supervisor

FCC_STATE = {"internal": 0, "waiting": 1, "ok": 2, "hold": 3, "safe": 4}
#: shortest wall-clock time between two status messages triggered by rejected demands (a flood of bad
#: demands must not become a flood of status messages); the next timer tick publishes what is left
STATUS_MIN_INTERVAL = 0.1
#: demands taken from the intake per control step at most (20 per step: 20 kHz of simulated time at 1 kHz), so
#: a flooding FCC cannot starve the lock-step; what it sends beyond waits in the intake (FCC_DEPTH demands,
#: then the oldest go and count as lost by their seq). Taking one costs its deserialisation and checks
#: (tens of microseconds); queueing it costs a few.
INTAKE_PER_STEP = 20
#: when no control step runs (before and between runs): demands taken per INTAKE_IDLE_PERIOD of wall-clock time
INTAKE_IDLE, INTAKE_IDLE_PERIOD = 500, 0.05
#: what varies within one kind of rejected demand (names and numbers): stripped to tell the kinds apart
_NUMBER = re.compile(r"'[^']*'|[-+]?\d[\d.e+-]*")


#: what a running sync_controller applies when set (``ros2 param set``), by the method that applies it: the strategy,
#: the mode and every gain; every other parameter applies at start only (read-only). docs/interface.md's *live*
#: column is this table.
LIVE = {"controller": "_select_live", "mode": "_set_mode_live",
        **dict.fromkeys((spec.name for spec in PID_SPECS + controller_specs()), "_retune")}


class ControllerNode(Node):
    def __init__(self):
        super().__init__("sync_controller")
        from interfaces.msg import (ActuatorCommand, ActuatorState, ControllerState,  # noqa: PLC0415
                                    ControllerStatus, Demand, FaultEvent, SimStatus, SurfaceState)
        from interfaces.srv import SelectController, SetMode  # noqa: PLC0415

        self._Cmd, self._CState, self._Status, self._AState = ActuatorCommand, ControllerState, ControllerStatus, \
            ActuatorState
        # changed while running (ros2 param set): the strategy, the mode and every gain; the rest at start
        live = {name: getattr(self, method) for name, method in LIVE.items()}
        self._Demand = Demand
        self.trace = StepTrace.from_env(self.get_name())
        v = declare_and_validate(self, PARAMETER_SPECS, live=live)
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
        self._master = v["run.master_id"]
        self.sup.set_mode(self.initial_mode, 0.0, "start")
        self.done = False
        self.exit_code = 0
        self.seq = 0
        self.t_now = 0.0
        self.t_next = 0.0   # the next control step: what a demand received now is used for
        self.dt_ns = round(self.dt * 1e9)
        self.run_id = self.previous_run = 0
        self.past_runs: set[int] = set()
        self.slot: dict[str, object] = {}   # the samples of the step being gathered (stamp seq * dt_ns)
        self.stood_in: set[str] = set()     # actuators whose samples come from surface_plant's stand-in
        self.halted = False                 # a non-finite command: no part in the rest of the run
        self.pub_cmd = self.create_publisher(ActuatorCommand, "/actuators/command", qos("/actuators/command"))
        self.pub_state = self.create_publisher(ControllerState, "/controller/state", qos("/controller/state"))
        self._cmd_msg, self._cstate_msg = ActuatorCommand(), ControllerState()
        self.pub_status = self.create_publisher(ControllerStatus, "/controller/status", qos("/controller/status"))
        self.pub_fault = self.create_publisher(FaultEvent, "/faults", qos("/faults"))
        self._Fault = FaultEvent
        self.guard = Guard(self, FaultEvent, self.pub_fault, lambda: round(self.t_now * 1e9))
        self.last_controlled = -1
        self.lost: set[str] = set()
        self.silent: set[str] = set()      # actuators whose DDS deadline or liveliness was missed (log only)
        self.deadline_misses = {"ha": 0, "eha": 0}   # times in this run (status: diagnostics, never alive)
        self._last_sample_wall = 0.0
        # the master's run state: the DDS watchdogs only speak while a run is going on (after a finished
        # run no sample comes, by design)
        self._SimStatus = SimStatus
        self._sim_state: int | None = None
        self.create_subscription(SimStatus, "/sim/status", self._on_sim_status, qos("/sim/status"))
        self._pending: tuple[int, dict, float] | None = None   # demand.lockstep: a step waiting for its demand
        self._status_wall = 0.0
        self._status_due = False
        self._logged_kinds: dict[str, float] = {}   # kind of rejection -> wall-clock time last logged
        self._status_kind = ""                     # kind of the last rejection in a published status
        self._inbox: deque[bytes] = deque(maxlen=FCC_DEPTH)   # received demands, not yet taken (raw CDR)
        self._budget = INTAKE_IDLE
        self._stepped = False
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
        self.create_subscription(Demand, "/fcc/demand", self._on_demand_raw, qos("/fcc/demand"), raw=True,
                                 event_callbacks=events)
        self.create_service(SelectController, "/controller/select", self._on_select)
        self.create_service(SetMode, "/controller/set_mode", self._on_set_mode)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(STATUS_MIN_INTERVAL, self._on_status_timer, clock=wall)
        if self.sup.fcc is not None:
            self.create_timer(INTAKE_IDLE_PERIOD, self._on_intake_timer, clock=wall)
        if self.sup.fcc is not None and self.sup.fcc.lockstep:
            self.create_timer(0.02, self._check_lockstep, clock=wall)
        self._wrong_publishers: set[bytes] = set()
        self.create_timer(0.2, self._check_demand_publishers, clock=wall)
        self._last_fcc = None if self.sup.fcc is None else "waiting"
        source = "the scenario"
        if self.sup.fcc is not None:
            source = "/fcc/demand" + (" in lock-step" if self.sup.fcc.lockstep else "")
        self.get_logger().info(f"controller '{self.sup.controller.name}' at {v['control_rate']:g} Hz, mode "
                               f"{self.sup.mode}, demand from {source}")

    # -- inputs -----------------------------------------------------------------------------------
    def _on_sample(self, key: str, msg) -> None:
        topic = f"/{key}/state"
        t_ns = from_stamp(msg.header.stamp)
        if msg.run_id != self.run_id or not msg.run_id:  # run id 0: no run's (refuse_start says so)
            if self.previous_run and msg.run_id == self.previous_run:
                return  # the last samples of the run before this one, still in flight at its end
            why = refuse_start(self.run_id, msg.run_id, self.past_runs, self._master)
            if why is None and (t_ns != 0 or msg.seq != 0):
                why = f"not the first sample of a run (stamp {t_ns * 1e-9:.6f} s, seq {msg.seq})"
            if why is not None:
                self.guard.reject(topic, "not this run's", f"run id {run_text(msg.run_id)}: {why}; this node is in "
                                  + (f"run {run_text(self.run_id)}" if self.run_id else "no run yet"))
                return
            self._new_run(msg.run_id)
        if self.halted:
            return
        failed = key != "surface" and msg.mode == self._AState.MODE_FAILED
        if key in self.stood_in and not failed:
            self.guard.ignore(topic, f"{key}_plant's late samples after surface_plant stood in for it")
            return
        if not math.isfinite(msg.position + msg.velocity + msg.load_pressure + msg.force + msg.command
                             + msg.motor_speed + msg.motor_current if key != "surface" else
                             msg.position + msg.velocity + msg.acceleration + msg.load + msg.ha_force
                             + msg.eha_force + msg.force_fighting):
            fields = ("position", "velocity", "load_pressure", "force", "command", "motor_speed", "motor_current") \
                if key != "surface" else ("position", "velocity", "acceleration", "load", "ha_force", "eha_force",
                                          "force_fighting")
            self.guard.reject(topic, "not finite", f"{non_finite({f: getattr(msg, f) for f in fields})} in the sample "
                              f"stamped {t_ns * 1e-9:.6f} s, seq {msg.seq}: discarded, the step waits for a finite one")
            return
        expected = self.seq * self.dt_ns
        if t_ns != expected or msg.seq != self.seq or key in self.slot:
            if failed and t_ns < expected:
                return  # the stand-in's first sample repeats the step already controlled
            if failed and key in self.slot and t_ns == expected:
                self._mark_stood_in(key, t_ns)  # the stand-in's version of a sample already here: keep that one
                return
            reason = ("duplicate" if key in self.slot and t_ns == expected else "out of sequence" if t_ns == expected
                      else "stamp ahead of the step" if t_ns > expected else "stamp behind the step")
            self.guard.reject(topic, reason, f"stamp {t_ns * 1e-9:.6f} s, seq {msg.seq}; the controller gathers the "
                              f"samples of the step at {expected * 1e-9:.6f} s (seq {self.seq})")
            return
        if failed:
            self._mark_stood_in(key, t_ns)
        self._last_sample_wall = time.monotonic()
        if key in self.silent and not failed:
            self.silent.discard(key)
        self.slot[key] = msg
        if len(self.slot) == 3:
            slot, self.slot = self.slot, {}
            self.last_controlled = t_ns
            self._step_when_ready(t_ns, slot)

    def _new_run(self, run_id: int) -> None:
        """The first samples of a new run: forget the last one."""
        self.guard.new_run(run_id)
        self.past_runs.add(self.run_id)
        self.previous_run, self.run_id = self.run_id, run_id
        self.get_logger().info(f"run {run_text(run_id)} starts")
        self.slot = {}
        self.stood_in = set()
        self.halted = False
        self.sup.reset()
        self.sup.set_mode(self.initial_mode, 0.0, "start")
        self.seq = 0
        self.t_now = self.t_next = 0.0
        self.last_controlled = -1
        self._pending = None
        self.lost = set()
        self.deadline_misses = {"ha": 0, "eha": 0}
        if self.sup.fcc is not None:  # every run reports its FCC states from the start (waiting -> ...)
            self._last_fcc = "waiting"
        self.input_fault.reset()
        self.watchdog.reset()
        self.used = {}

    def _mark_stood_in(self, key: str, t_ns: int) -> None:
        if key not in self.stood_in:
            self.stood_in.add(key)
            if key not in self.lost:
                self._actuator_lost(key, t_ns * 1e-9)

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

    def _detected(self, det) -> None:
        """The monitor found an actuator fault (the Supervisor has switched to A/P if it could): report it."""
        who = f"{det.actuator}_plant"
        self.get_logger().error(f"fault detected at t = {det.t:.3f} s: {det.describe()}; mode {self.sup.mode}")
        self._fault("fault_detected", who, f"{det.describe()} (detected at t = {det.t:.3f} s)", det.t,
                    severity=self._Fault.SEVERITY_DEGRADED)
        if self.sup.mode_since == det.t and self.sup.mode_reason.startswith("monitor"):
            self._fault("mode_change", who, f"active_active -> {self.sup.mode}: {self.sup.mode_reason}", det.t,
                        severity=self._Fault.SEVERITY_DEGRADED)
        self._publish_status()

    def _fault(self, kind: str, target: str, detail: str, t: float | None = None, *, severity: int) -> None:
        self.guard.fault(kind, target, detail, severity, round((self.t_now if t is None else t) * 1e9))

    def _now(self) -> float:
        """The controller's simulated time for a demand received now: the next control step, which uses it [s].

        Deterministic: a demand the FCC sends on seeing the samples or /clock at t_k can only arrive
        after the command of step k-1, so it is received at t_k (the lock-step FCC's demand too).
        """
        return self.t_next

    def _on_demand_raw(self, data: bytes) -> None:
        """Queue a demand (cheap), then take what the intake budget allows."""
        if self.sup.fcc is None:
            return
        self._inbox.append(data)
        self._take_demands()

    def _take_demands(self) -> None:
        """Offer queued demands: up to INTAKE_PER_STEP per control step, all while a lock-step step waits."""
        while self._inbox and (self._budget > 0 or self._pending is not None):
            self._budget -= 1
            self._on_demand(deserialize_message(self._inbox.popleft(), self._Demand))

    def _on_intake_timer(self) -> None:
        if not self._stepped:  # no control step since the last tick: not running
            self._budget = INTAKE_IDLE
            self._take_demands()
        self._stepped = False

    def _on_demand(self, msg) -> None:
        fcc = self.sup.fcc
        why = fcc.offer(float(msg.position), from_stamp(msg.header.stamp) * 1e-9, self._now(), msg.source,
                        int(msg.seq))
        if fcc.events:
            self._status_soon()
        if why is not None:
            # each kind of rejection (the reason without its numbers) in the log at most once a second, and in a
            # status at once when it differs from the last one published
            kind = _NUMBER.sub("#", why)
            now = time.monotonic()
            if now - self._logged_kinds.get(kind, -1e9) >= 1.0:
                self._logged_kinds[kind] = now
                self.get_logger().warn(f"rejected demand seq {msg.seq} of '{msg.source}': {why}; demand "
                                       f"{fcc.value:.6g} m stays")
            self._status_soon(force=kind != self._status_kind)
        if self._pending is not None and fcc.has_demand_for(self._pending[0] * 1e-9):
            t_ns, slot, _ = self._pending
            self._pending = None
            self._control(t_ns, slot)

    # -- demand.lockstep: each control step waits for the FCC's demand of that step ------------------
    def _step_when_ready(self, t_ns: int, slot: dict) -> None:
        fcc = self.sup.fcc
        if fcc is not None and fcc.lockstep:
            t = t_ns * 1e-9
            if fcc.lockstep_resumed(t):
                self.get_logger().info(f"lock-step: the FCC's demands reach t = {t:.6f} s again: waiting for them "
                                       f"at every step")
                self._fault("fcc_lockstep", "/fcc/demand", f"lock-step resumed at t = {t:.6f} s", t,
                            severity=self._Fault.SEVERITY_INFO)
            if not fcc.has_demand_for(t):
                self._pending = (t_ns, slot, time.monotonic())
                return
        self._control(t_ns, slot)

    def _check_lockstep(self) -> None:
        """Wall-clock timer: a step that waited demand.lockstep_timeout goes on without the FCC (HOLD)."""
        if self._pending is None:
            return
        t_ns, slot, since = self._pending
        fcc = self.sup.fcc
        if time.monotonic() - since < fcc.lockstep_timeout:
            return
        self._pending = None
        why = fcc.lockstep_missed(t_ns * 1e-9)
        self.get_logger().warn(why)
        self._fault("fcc_lockstep_miss", "/fcc/demand", why, t_ns * 1e-9, severity=self._Fault.SEVERITY_DEGRADED)
        self._control(t_ns, slot)

    # -- DDS watchdogs (wall clock): they tell why the lock-step stalls; the sim-time watchdog acts --
    def _on_sim_status(self, msg) -> None:
        self._sim_state = msg.state

    def _running(self) -> bool:
        if self._sim_state is not None and self._sim_state != self._SimStatus.STATE_RUNNING:
            return False
        return self.last_controlled >= 0 and time.monotonic() - self._last_sample_wall < 5.0

    def _on_deadline(self, key: str, event) -> None:
        """Diagnostics only: the alive flags and the A/P fallback follow the sim-time watchdog."""
        if self._running() and key not in self.silent:
            self.silent.add(key)
            self.deadline_misses[key] += 1
            self._status_soon()
            self.get_logger().warn(f"{key}_plant: no /{key}/state sample for {by_name(f'/{key}/state').deadline:g} s "
                                   f"of wall-clock time (DDS deadline missed {event.total_count} times): the "
                                   f"lock-step waits for it (surface_plant publishes it once it has {key}_plant's "
                                   f"map and the command)")

    def _on_liveliness(self, key: str, event) -> None:
        """Diagnostics only, like :meth:`_on_deadline`."""
        if event.alive_count == 0 and event.not_alive_count_change > 0:
            self.get_logger().warn(f"/{key}/state lost its DDS liveliness (lease expired): its publisher, "
                                   f"surface_plant, may be gone")
            self.silent.add(key)

    def _on_incompatible_type(self, event=None, who: str = "a publisher") -> None:
        why = f"{who} on /fcc/demand has another message type than interfaces/msg/Demand: ignored"
        self.get_logger().error(why)
        if self.sup.fcc is not None:  # not a demand: reported, not counted
            self.sup.fcc.last_rejection = why
        self._fault("fcc_wrong_type", "/fcc/demand", why, severity=self._Fault.SEVERITY_DEGRADED)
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

    def _select_live(self, name: str, value: str) -> None:
        self.sup.select(value)

    def _set_mode_live(self, name: str, value: str) -> None:
        self._set_mode(value)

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
        if self.trace is not None:
            self.trace.mark("in", self.seq)
        if self.sup.fcc is not None:  # the demands that arrived for this step (received at t_next = t_k)
            self._stepped = True
            self._budget = INTAKE_PER_STEP
            self._take_demands()
            self._report_sender_events(t_ns * 1e-9)
        t = self.t_now = t_ns * 1e-9
        self.t_next = t + self.dt
        u = self._inputs(t, s)
        ha, eha, sf = u["ha"], u["eha"], u["surface"]
        m = Measurement(t=t, demand=0.0, ha_position=ha.position, ha_velocity=ha.velocity,
                        ha_pressure=ha.load_pressure, ha_force=ha.force, eha_position=eha.position,
                        eha_velocity=eha.velocity, eha_pressure=eha.load_pressure, eha_force=eha.force,
                        surface_position=sf.position, surface_velocity=sf.velocity,
                        ha_applied_current=s["ha"].command, eha_motor_speed=s["eha"].motor_speed,
                        eha_motor_current=s["eha"].motor_current)
        d = self.sup.step(m)
        if d.detection is not None:
            self._detected(d.detection)
        c = d.command
        if not math.isfinite(c.ha_current + c.eha_voltage + c.reference_position + c.reference_velocity
                             + c.reference_acceleration + c.ha_feedforward + c.ha_feedback + c.ha_force_fighting
                             + c.eha_feedforward + c.eha_feedback + c.eha_force_fighting + d.measurement.demand):
            self._non_finite(t_ns, c, d.measurement.demand)
            return
        cmd = self._cmd_msg  # both messages built once, every field filled in here (cheaper than new ones)
        set_stamp(cmd.header.stamp, t_ns)
        cmd.seq = self.seq
        cmd.run_id = self.run_id
        cmd.step = self.dt
        cmd.ha_current = float(c.ha_current)
        cmd.eha_voltage = float(c.eha_voltage)
        damping, active = self._AState.MODE_DAMPING, self._AState.MODE_ACTIVE
        cmd.ha_mode = damping if d.ha_mode == "damping" else active
        cmd.eha_mode = damping if d.eha_mode == "damping" else active
        self.pub_cmd.publish(cmd)
        if self.trace is not None:
            self.trace.mark("out", self.seq)
        st = self._cstate_msg
        set_stamp(st.header.stamp, t_ns)
        st.seq = self.seq
        st.run_id = self.run_id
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
                    self._fcc_state_change(self._last_fcc, fcc_state, t)
                self._last_fcc = fcc_state
                self._publish_status()

    def _report_sender_events(self, t: float) -> None:
        """Sender events (log, /faults) at the step that uses the demands: a new run's reset drops those of the
        demands it replays, so a run reports each once (deterministic in lock-step)."""
        for kind, severity, detail in self.sup.fcc.pop_events():
            if severity == "INFO":  # one call site per severity: rclpy refuses a changing one
                self.get_logger().info(detail)
            else:
                self.get_logger().warn(detail)
            self._fault(kind, "/fcc/demand", detail, t, severity=getattr(self._Fault, f"SEVERITY_{severity}"))

    def _fcc_state_change(self, before: str, after: str, t: float) -> None:
        """Log and /faults: SAFE (the FCC was lost) is DEGRADED; any other change is part of a normal run."""
        fcc = self.sup.fcc
        detail = f"FCC demand state {before} -> {after} at t = {t:.3f} s"
        if after == fcc.SAFE:
            detail += (f": no valid demand for {t - fcc.last_arrival:.3f} s (demand.safe_timeout = "
                       f"{fcc.safe_timeout:g} s); the demand ramps to {fcc.safe_position:g} m at "
                       f"demand.safe_rate = {fcc.safe_rate:g} m/s")
        elif after == fcc.HOLD:
            detail += f": holding {fcc.value:.6g} m"
        if after in (fcc.HOLD, fcc.SAFE):
            self.get_logger().warn(detail)
        else:
            self.get_logger().info(detail)
        severity = self._Fault.SEVERITY_DEGRADED if after == fcc.SAFE else self._Fault.SEVERITY_INFO
        self._fault("fcc_state", "/fcc/demand", detail, t, severity=severity)

    def _status_soon(self, force: bool = False) -> None:
        """Publish the status now, or at the next timer tick if one went out less than STATUS_MIN_INTERVAL ago
        (``force``: less than 10 ms ago, for a new kind of rejection)."""
        if time.monotonic() - self._status_wall >= (0.01 if force else STATUS_MIN_INTERVAL):
            self._publish_status()
        else:
            self._status_due = True

    def _on_status_timer(self) -> None:
        if self._status_due or time.monotonic() - self._status_wall >= 1.0:
            self._publish_status()
    def close(self) -> None:
        """At shutdown: log what the last run rejected or ignored (actuation_core.ros.run calls it)."""
        self.guard.end_of_run()

    def _non_finite(self, t_ns: int, c, demand: float) -> None:
        """The control law gave a non-finite value from finite samples: report it (the master fails the run)."""
        names = ("ha_current", "eha_voltage", "reference_position", "reference_velocity", "reference_acceleration",
                 "ha_feedforward", "ha_feedback", "ha_force_fighting", "eha_feedforward", "eha_feedback",
                 "eha_force_fighting")
        what = non_finite({"demand": demand, **{n: float(getattr(c, n)) for n in names}})
        why = (f"sync_controller: non-finite value in the '{self.sup.controller.name}' controller's output at "
               f"t = {t_ns * 1e-9:.6f} s: {what} (no command sent; check the controller's parameters)")
        self.get_logger().fatal(why)
        self.guard.fault("non_finite", "sync_controller", why, self._Fault.SEVERITY_INVALID, t_ns)
        self.halted = True

    def _publish_status(self) -> None:
        self._status_wall = time.monotonic()
        self._status_due = False
        if self.sup.fcc is not None:
            self._status_kind = _NUMBER.sub("#", self.sup.fcc.last_rejection)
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
            s.fcc_source, s.fcc_seq, s.fcc_demand = fcc.sender or "", fcc.sender_seq, fcc.value
            s.demands_lost, s.rejected_source, s.lockstep_misses = fcc.lost, fcc.rejected_sender, \
                fcc.lockstep_misses
        s.ha_alive = "ha" not in self.lost
        s.eha_alive = "eha" not in self.lost
        s.ha_deadline_misses, s.eha_deadline_misses = self.deadline_misses["ha"], self.deadline_misses["eha"]
        self.pub_status.publish(s)


def main(args=None) -> None:
    sys.exit(run(ControllerNode, args))


if __name__ == "__main__":
    main()
