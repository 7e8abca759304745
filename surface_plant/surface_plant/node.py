"""surface_plant: the control-surface dynamics and the simulation master.

It owns the surface model (Eq. 5), the air load, and the time base: it
publishes ``/clock``, starts the run on ``/sim/start`` once every peer is
connected, and closes each exchange step by solving the coupled interface
from the two actuators' force maps (see :mod:`actuation_core.coupling`).
Two pacings: ``fast`` (as fast as the exchange allows) and ``realtime``
(simulated time follows wall-clock time scaled by ``sim.speed``). With realtime pacing the lag
(simulated time behind wall-clock time x speed) is reported in ``/sim/status``, and a lag past
``sim.max_lag`` is a ``realtime_lag`` event on ``/faults`` whose effect ``sim.on_lag`` chooses (warn,
degrade, stop: :mod:`actuation_core.pacing`). ``/sim/status`` also carries the step-time statistics
of the run (median, p99, max wall-clock time of one exchange step).

Run control (``/sim/start``, ``/sim/stop``, ``/sim/reset``): a start draws a new run id
(:mod:`actuation_core.integrity`) and begins a run at t = 0 in any state but RUNNING (also after
FINISHED or FAILED: no reset needed); its duration must be 0 (``sim.duration``) or within
``sim.duration``'s range. A stop ends the run early (FINISHED, a DEGRADED ``/faults`` event); a reset
while RUNNING is refused (stop first), otherwise it returns to WAITING. Only the maps and commands of
the current run, for the current step, once each, with finite values are used; the rest is rejected
and reported (``actuation_core.ros.Guard``). A non-finite value in the run's own physics (here or
reported by another node of the run on ``/faults``) stops the run as FAILED.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from actuation_core.coupling import InterfaceMap, OutputMap, SurfaceCoupling
from actuation_core.cylinder import STATE_OUTPUTS
from actuation_core.steptrace import StepTrace
from actuation_core.pacing import LagPolicy, RealtimePacer, StepStats
from actuation_core.integrity import RUN_SPECS, new_master_id, new_run_id, non_finite, run_text
from actuation_core.ros import (Guard, declare_and_validate, float_array, from_stamp, missing_lockstep_peers, qos, run,
                               set_stamp, to_stamp)
from surface_plant.loads import LOAD_SPECS, LoadProfile
from eha_plant.model import SPECS as EHA_SPECS, EHAParams, eha_model, motor_readout
from ha_plant.model import SPECS as HA_SPECS, HAParams, ha_model
from surface_plant.model import SPECS, SurfaceParams, surface_model
from surface_plant.sim import SIM_SPECS, run_steps
from surface_plant.substitute import Substitute


#: what a running surface_plant applies when set (``ros2 param set``), by the method that applies it; every other
#: parameter applies at start only (read-only). docs/interface.md's *live* column is this table.
LIVE = {"sim.speed": "_set_pacing", "sim.pacing": "_set_pacing", "sim.duration": "_set_duration",
        "sim.autostart": "_set_autostart", "sim.stall_timeout": "_set_timeout", "sim.peer_timeout": "_set_timeout",
        "sim.max_lag": "_set_lag_policy", "sim.on_lag": "_set_lag_policy"}


class SurfaceNode(Node):
    """Surface dynamics, air load and lock-step master."""

    def __init__(self):
        super().__init__("surface_plant")
        from interfaces.msg import (ActuatorCommand, InterfaceMap as MapMsg, InterfaceTrajectory,  # noqa: PLC0415
                                    Load, SimStatus, SurfaceState)
        from interfaces.srv import Start  # noqa: PLC0415
        from std_srvs.srv import Trigger  # noqa: PLC0415
        from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: PLC0415

        from interfaces.msg import ActuatorState, FaultEvent  # noqa: PLC0415

        self._msgs = dict(traj=InterfaceTrajectory, load=Load, status=SimStatus, state=SurfaceState, clock=ClockMsg,
                          astate=ActuatorState, fault=FaultEvent)
        self._Fault = FaultEvent
        live = {name: getattr(self, method) for name, method in LIVE.items()}
        v = declare_and_validate(self, SPECS + LOAD_SPECS + SIM_SPECS + RUN_SPECS, live=live)
        # the actuators' own models, to stand in for a lost one (same /** values as the actuators use)
        hp = HAParams.from_values(declare_and_validate(self, HA_SPECS, prefix="ha."))
        ep = EHAParams.from_values(declare_and_validate(self, EHA_SPECS, prefix="eha."))
        self.actuator_models = {"ha": lambda mode: ha_model(hp, mode), "eha": lambda mode: eha_model(ep, mode)}
        self.actuator_motors = {"ha": None, "eha": motor_readout(ep)}
        self.peer_timeout = v["sim.peer_timeout"]
        self.params = SurfaceParams.from_values(v)
        self.load = LoadProfile.from_values(v)
        self.model = surface_model(self.params)
        self.h = v["exchange.step"]
        self.h_ns = round(self.h * 1e9)
        if abs(self.h_ns * 1e-9 - self.h) > 1e-15:
            self.h = self.h_ns * 1e-9
        self.nodes = v["exchange.nodes"]
        self.duration_param = self.duration = v["sim.duration"]
        self.pacing, self.speed = v["sim.pacing"], v["sim.speed"]
        self.stall_timeout = v["sim.stall_timeout"]
        self.pacer = RealtimePacer(self.h, self.speed)
        self.lag_policy = LagPolicy(v["sim.max_lag"], v["sim.on_lag"])
        self.step_stats = StepStats()
        self.trace = StepTrace.from_env(self.get_name())
        self.coupling = SurfaceCoupling(self.model, self.h, self.nodes)
        self.done = False
        self.exit_code = 0
        self.state_code = SimStatus.STATE_WAITING
        self.message = "waiting for peers"
        self.master_id = v["run.master_id"] or new_master_id()
        self.run_id = self.previous_run = 0
        self.steps = 0
        self._reset()

        self.pub_traj = self.create_publisher(InterfaceTrajectory, "/surface/interface_trajectory",
                                              qos("/surface/interface_trajectory"))
        self.pub_state = self.create_publisher(SurfaceState, "/surface/state", qos("/surface/state"))
        self.pub_load = self.create_publisher(Load, "/surface/load", qos("/surface/load"))
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", qos("/clock"))
        self.pub_status = self.create_publisher(SimStatus, "/sim/status", qos("/sim/status"))
        self.pub_fault = self.create_publisher(FaultEvent, "/faults", qos("/faults"))
        self.guard = Guard(self, FaultEvent, self.pub_fault, lambda: self.k * self.h_ns)
        # the actuators' states, evaluated from their output maps as soon as a step is solved (or the stand-in's)
        self.pub_astate = {w: self.create_publisher(ActuatorState, f"/{w}/state", qos(f"/{w}/state"))
                           for w in ("ha", "eha")}
        # every message of a step, built once and filled in at each step (_publish_time_and_state)
        self._out = {"traj": InterfaceTrajectory(), "state": SurfaceState(), "clock": ClockMsg(), "load": Load(),
                     "ha": ActuatorState(), "eha": ActuatorState()}
        for w in ("ha", "eha"):
            self._out[w].header.frame_id = w
        # per actuator, the gains of the last map used (they change only with the actuator's mode, step or fault):
        # their bytes, and as read-only arrays, the same objects while the gains stay (SurfaceCoupling.solve then
        # reuses its matrix of them)
        self._gains: dict[str, tuple[tuple[bytes, ...], tuple[np.ndarray, ...]]] = {}
        self._map_subs = {
            "ha": self.create_subscription(MapMsg, "/ha/interface_map", lambda m: self._on_map("ha", m),
                                           qos("/ha/interface_map")),
            "eha": self.create_subscription(MapMsg, "/eha/interface_map", lambda m: self._on_map("eha", m),
                                            qos("/eha/interface_map")),
        }
        self._cmd_sub = self.create_subscription(ActuatorCommand, "/actuators/command", self._on_command,
                                                qos("/actuators/command"))
        self.create_subscription(FaultEvent, "/faults", self._on_fault, qos("/faults"))
        self.create_service(Start, "/sim/start", self._on_start)
        self.create_service(Trigger, "/sim/stop", self._on_stop)
        self.create_service(Trigger, "/sim/reset", self._on_reset)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._on_status_timer, clock=wall)
        self.create_timer(0.05, self._watch_peers, clock=wall)
        self.autostart = v["sim.autostart"]
        self.get_logger().info(
            f"surface ready: step {self.h * 1e3:g} ms, {self.nodes} interface nodes, {self.duration:g} s, "
            f"load '{self.load.profile}', pacing {self.pacing}")
        self._publish_status()

    # -- parameters changed while running ---------------------------------------------------------
    def _set_pacing(self, name: str, value) -> None:
        """sim.pacing / sim.speed: from the current step on (the wall-clock anchor moves with it)."""
        if name == "sim.pacing":
            self.pacing = value
        else:
            self.speed = value
        self.pacer.anchor(self.k, self.speed)
        self._publish_status()

    def _set_autostart(self, name: str, value: bool) -> None:
        self.autostart = value

    def _set_timeout(self, name: str, value: float) -> None:
        """sim.stall_timeout / sim.peer_timeout: from the next check on."""
        setattr(self, name.removeprefix("sim."), value)

    def _set_lag_policy(self, name: str, value) -> None:
        """sim.max_lag / sim.on_lag: judged from the next step on."""
        setattr(self.lag_policy, name.removeprefix("sim."), value)

    def _set_duration(self, name: str, value: float) -> None:
        S = self._msgs["status"]
        if self.state_code == S.STATE_RUNNING:
            steps = run_steps(value, self.h)
            if steps <= self.k:
                raise ValueError(f"{value:g} s is not after the current time {self.k * self.h:.3f} s of the running run")
            self.steps = steps
            self.duration = value
        self.duration_param = value
        self._publish_status()

    # -- run control ------------------------------------------------------------------------------
    def _reset(self) -> None:
        self.k = 0
        self.xs = np.zeros(self.model.A.shape[0])
        self.force_h = self.force_e = 0.0
        self.maps: dict[str, object] = {}        # this step's force map of each actuator
        self.command: tuple[float, float] | None = None   # this step's command
        self.command_at = 0.0                    # time.monotonic() when it came
        self.wall_start = 0.0
        self.wall_end: float | None = None       # wall clock at the end of the run (FINISHED/stopped/FAILED)
        self.last_progress = self.step_begun = time.monotonic()
        self.step_stats.reset()
        self.lag_policy.new_run()
        self.substitutes: dict[str, Substitute] = {}
        self.stood_in: list[str] = []            # in the order they were taken over, sent in every trajectory
        self.last_step: dict[str, object] = {}   # what a substitute needs of the last solved step

    def _running(self) -> bool:
        return self.state_code == self._msgs["status"].STATE_RUNNING

    def missing_peers(self) -> list[str]:
        """Lock-step connections not yet seen in the ROS graph, as ``node (role topic)``."""
        return missing_lockstep_peers(self)

    def _on_start(self, request, response):
        master = int(getattr(request, "master_id", 0) or 0)
        if master and master != self.master_id:
            response.success = False
            response.message = (f"a start for master {master:08x}; this is master {self.master_id:08x} (two "
                                f"simulation masters on this domain: another run's)")
            return response
        if self._running():
            if master:  # the caller of this master's run asks again: its first reply was lost
                response.success, response.run_id = True, self.run_id
                response.message = (f"already running run {run_text(self.run_id)} (started by an earlier call), at "
                                    f"t = {self.k * self.h:.3f} s")
                return response
            response.success, response.message = False, f"already running at t = {self.k * self.h:.3f} s"
            return response
        d = request.duration
        spec = next(s for s in SIM_SPECS if s.name == "sim.duration")
        if not math.isfinite(d) or d < 0 or d > spec.high:
            response.success = False
            response.message = (f"duration {d!r} s refused: expected 0 (run sim.duration = {self.duration_param:g} s) "
                                f"or a value in {spec.range_text()} (the range of sim.duration)")
            self.get_logger().warn(f"/sim/start: {response.message}")
            return response
        missing = self.missing_peers()
        if missing:
            response.success, response.message = False, "waiting for: " + ", ".join(missing)
            return response
        self.duration = float(d) if d > 0 else self.duration_param
        self._start()
        response.success, response.run_id = True, self.run_id
        response.message = f"running {self.duration:g} s of simulated time (run {run_text(self.run_id)})"
        return response

    def _on_stop(self, request, response):
        S = self._msgs["status"]
        if not self._running():
            response.success, response.message = False, "not running"
            return response
        self._end_run()
        self.state_code = S.STATE_FINISHED
        self.wall_end = time.monotonic()
        self.message = f"stopped by request at t = {self.k * self.h:.3f} s of {self.duration:g} s"
        self.get_logger().info(self.message)
        self.guard.fault("stopped_early", "surface_plant", f"run {self.message} (/sim/stop): it did not complete",
                         self._Fault.SEVERITY_DEGRADED)
        self._publish_status()
        response.success, response.message = True, self.message
        return response

    def _on_reset(self, request, response):
        S = self._msgs["status"]
        if self._running():
            response.success = False
            response.message = (f"running at t = {self.k * self.h:.3f} s of {self.duration:g} s: call /sim/stop "
                                f"first (a reset would end the run without saying so)")
            self.get_logger().warn(f"/sim/reset refused: {response.message}")
            return response
        self._reset()
        self.state_code = S.STATE_WAITING
        self.message = "reset: waiting for /sim/start"
        self._publish_status()
        response.success, response.message = True, self.message
        return response

    def _start(self) -> None:
        self._reset()
        self.previous_run, self.run_id = self.run_id, new_run_id(self.master_id, self.run_id)
        self.guard.new_run(self.run_id)
        self.steps = run_steps(self.duration, self.h)
        self.state_code = self._msgs["status"].STATE_RUNNING
        self.message = "running"
        self.pacer.start(self.speed)  # realtime pacing: step 0 at this wall time (re-anchored by a live sim.speed)
        self.wall_start = self.pacer.wall_start
        self.get_logger().info(f"start of run {run_text(self.run_id)}: {self.steps} steps of {self.h * 1e3:g} ms"
                               + (f", realtime at speed {self.speed:g}, sim.max_lag {self.lag_policy.max_lag:g} s, "
                                  f"sim.on_lag {self.lag_policy.on_lag}" if self.pacing == "realtime" else ""))
        self._publish_time_and_state(0, np.zeros(self.nodes), next_nodes=self.nodes, start=True)
        self.step_begun = time.monotonic()
        self._publish_status()

    def _end_run(self) -> None:
        self.guard.end_of_run()

    # -- exchange ---------------------------------------------------------------------------------
    def _of_run(self, topic: str, msg) -> bool:
        """True for a message of the current run while it runs; rejects another run's."""
        if msg.run_id == self.run_id:
            return self._running()  # a message of this run after its end changes nothing
        if self.previous_run and msg.run_id == self.previous_run:
            return False  # the last messages of the run before this one, still in flight at its end
        self.guard.reject(topic, "not this run's", f"run id {run_text(msg.run_id)}, stamp "
                          f"{from_stamp(msg.header.stamp) * 1e-9:.6f} s, seq {msg.seq}; this is run "
                          f"{run_text(self.run_id)}" + ("" if self._running() else " (not running)"))
        return False

    def _this_step(self, topic: str, msg, t_ns: int) -> bool:
        """True for the message of the current step (stamp and seq); rejects any other."""
        if t_ns != self.k * self.h_ns:
            what = "ahead of" if t_ns > self.k * self.h_ns else "behind"
            self.guard.reject(topic, f"stamp {what} the step", f"stamp {t_ns * 1e-9:.6f} s, seq {msg.seq}; the "
                              f"exchange is at the step starting at {self.k * self.h:.6f} s (seq {self.k})")
            return False
        if msg.seq != self.k:
            self.guard.reject(topic, "out of sequence", f"seq {msg.seq} for the step starting at "
                              f"{t_ns * 1e-9:.6f} s, which is seq {self.k}")
            return False
        return True

    def _on_map(self, who: str, msg) -> None:
        topic = f"/{who}/interface_map"
        if not self._of_run(topic, msg):
            return
        if who in self.substitutes:  # its node came back after the stand-in took over: told to stop
            self.guard.ignore(topic, f"{who}_plant's late maps after surface_plant stood in for it")
            return
        gain_bytes = _gain_bytes(msg)
        known = gain_bytes == self._gains.get(who, (None,))[0]  # the gains of a map used before: finite
        gains = 0.0 if known else (sum(msg.command_gain) + sum(msg.surface_gain) + sum(msg.output_surface_gain)
                                   + sum(msg.output_command_gain))
        if not math.isfinite(msg.force_start + sum(msg.offset) + sum(msg.state) + sum(msg.output_start)
                             + sum(msg.output_offset) + gains):
            what = non_finite({"force_start": msg.force_start, "offset": msg.offset,
                               "command_gain": msg.command_gain, "surface_gain": msg.surface_gain,
                               "state": msg.state, "output_start": msg.output_start, "output_offset": msg.output_offset,
                               "output_surface_gain": msg.output_surface_gain,
                               "output_command_gain": msg.output_command_gain})
            self.guard.reject(topic, "not finite", f"{what} in the map stamped "
                              f"{from_stamp(msg.header.stamp) * 1e-9:.6f} s; discarded, the exchange waits for a "
                              f"finite map of the step")
            return
        t_ns = from_stamp(msg.header.stamp)
        if not self._this_step(topic, msg, t_ns):
            return
        gains, outputs, ogains = len(msg.surface_gain), len(STATE_OUTPUTS), len(msg.output_surface_gain)
        if msg.nodes != self.nodes or abs(msg.step - self.h) > 1e-12 or len(msg.offset) != self.nodes \
                or len(msg.command_gain) != self.nodes or gains != self.nodes * self.nodes \
                or ogains != outputs * self.nodes \
                or not len(msg.output_start) == len(msg.output_offset) == len(msg.output_command_gain) == outputs:
            self.guard.reject(topic, "wrong layout", f"M = {msg.nodes}, step {msg.step} s, {len(msg.offset)} "
                              f"offsets, {len(msg.command_gain)} command gains, {gains} surface gains, "
                              f"{len(msg.output_start)}/{len(msg.output_offset)}/{len(msg.output_command_gain)}/{ogains} "
                              f"output start/offsets/command gains/surface gains; the exchange runs M = {self.nodes}, "
                              f"step {self.h} s: {self.nodes} offsets and command gains, {self.nodes * self.nodes} "
                              f"surface gains, {outputs} output start values, offsets and command gains and "
                              f"{outputs * self.nodes} output surface gains ({outputs} outputs: "
                              f"{', '.join(STATE_OUTPUTS)})")
            return
        if who in self.maps:
            self.guard.reject(topic, "duplicate", f"a second map for the step starting at {t_ns * 1e-9:.6f} s")
            return
        self.maps[who] = msg
        if not known:
            self._gains[who] = (gain_bytes, (
                _read_only(msg.surface_gain, (self.nodes, self.nodes)), _read_only(msg.command_gain, (self.nodes,)),
                _read_only(msg.output_surface_gain, (len(STATE_OUTPUTS), self.nodes)),
                _read_only(msg.output_command_gain, (len(STATE_OUTPUTS),))))
        if self.k == 0:  # the run's first state of this actuator (later ones: from the solved step's output map)
            self._publish_actuator_state(who, msg.output_start, msg.mode)
        self._try_step()

    def _on_command(self, msg) -> None:
        topic = "/actuators/command"
        if not self._of_run(topic, msg):
            return
        t_ns = from_stamp(msg.header.stamp)
        if t_ns >= self.steps * self.h_ns and msg.seq == self.steps:
            return  # the command for the final state: nothing follows it
        if not math.isfinite(msg.ha_current + msg.eha_voltage + msg.step) or max(msg.ha_mode, msg.eha_mode) > 1:
            self.guard.reject(topic, "not finite", f"HA current {msg.ha_current!r} A, EHA voltage "
                              f"{msg.eha_voltage!r} V, step {msg.step!r} s, modes {msg.ha_mode}/{msg.eha_mode}")
            return
        if not self._this_step(topic, msg, t_ns):
            return
        if self.command is not None:
            self.guard.reject(topic, "duplicate", f"a second command for the step starting at {t_ns * 1e-9:.6f} s")
            return
        if abs(msg.step - self.h) > 1e-12:
            self._fail(f"sync_controller commands steps of {msg.step} s but exchange.step is {self.h} s: "
                       f"set the controller's control_rate to {1.0 / self.h:g} Hz")
            return
        self.command = (msg.ha_current, msg.eha_voltage)
        self.command_at = time.monotonic()
        self._try_step()

    def _on_fault(self, ev) -> None:
        """A node of this run found a non-finite value in its own physics: the run cannot go on."""
        if ev.kind == "non_finite" and ev.run_id == self.run_id and self._running() and ev.source != self.get_name():
            self._fail(ev.detail if ev.detail.startswith(ev.source) else f"{ev.source}: {ev.detail}")

    def _try_step(self) -> None:
        if not self._running() or self.command is None or any(w not in self.maps for w in ("ha", "eha")
                                                              if w not in self.substitutes):
            return
        t_ns = self.k * self.h_ns
        if self.trace is not None:
            self.trace.mark("in", self.k)
        uh, ue = self.command
        self.command = None
        xd0 = float(self.xs[0])
        msgs, self.maps = self.maps, {}
        mh, me = (self.substitutes[w].interface_map(xd0) if w in self.substitutes else self._as_map(w, msgs[w])
                  for w in ("ha", "eha"))
        uh = 0.0 if "ha" in self.substitutes else uh  # a stand-in is passive: no command
        ue = 0.0 if "eha" in self.substitutes else ue
        load = self.load.step_value(t_ns * 1e-9, self.h)
        try:
            sol = self.coupling.solve(self.xs, mh, me, uh, ue, load)
            # the forces are affine in the positions (and the finite maps and commands): these two cover them
            what = None if math.isfinite(float(sol.positions.sum()) + float(sol.state.sum())) else non_finite(
                {"surface position": sol.positions, "surface state": sol.state, "HA force": sol.ha_forces,
                 "EHA force": sol.eha_forces})
        except np.linalg.LinAlgError as exc:  # a singular interface: no finite solution
            what = f"the interface equations have no solution ({exc})"
        if what is not None:
            why = (f"surface_plant: non-finite physics in the step starting at t = {t_ns * 1e-9:.6f} s: {what} "
                   f"(from the maps of {', '.join(w + ('_plant' if w in msgs else ' stand-in') for w in ('ha', 'eha'))} "
                   f"and the commands {uh!r} A, {ue!r} V)")
            self.guard.fault("non_finite", "surface_plant", why, self._Fault.SEVERITY_INVALID, t_ns)
            self._fail(why)
            return
        self.xs = sol.state
        self.last_step = {"xd0": xd0, "positions": sol.positions, "maps": msgs, "u": {"ha": uh, "eha": ue}}
        for w, sub in self.substitutes.items():
            sub.advance(xd0, sol.positions)
        self.force_h, self.force_e = float(sol.ha_forces[-1]), float(sol.eha_forces[-1])
        outputs = {w: self.substitutes[w].state_outputs(float(sol.positions[-1])) if w in self.substitutes
                   else self._as_output_map(w, msgs[w]).values(sol.positions, uh if w == "ha" else ue)
                   for w in ("ha", "eha")}
        self.k += 1
        self.last_progress = time.monotonic()
        self.step_stats.add(self.last_progress - self.step_begun)
        lag = self.pacer.hold(self.k) if self.pacing == "realtime" else 0.0
        final = self.k >= self.steps
        self._publish_time_and_state(self.k * self.h_ns, sol.positions, next_nodes=0 if final else self.nodes,
                                     load=load, outputs=outputs,
                                     modes={w: None if w in self.substitutes else msgs[w].mode for w in outputs})
        self.step_begun = time.monotonic()
        if self.pacing == "realtime" and self._check_lag(lag):
            return
        if final:
            self._end_run()
            self.state_code = self._msgs["status"].STATE_FINISHED
            self.wall_end = time.monotonic()
            self.message = f"finished {self.k * self.h:g} s"
            self.get_logger().info(f"{self.message}: real-time factor {self._rtf():.2f}; {self._timing_text()}")
            self._publish_status()

    # -- realtime honesty -------------------------------------------------------------------------
    def _timing_text(self) -> str:
        """The run's step-time statistics (and, realtime, its lag) in one line."""
        p = self.pacer
        lag = (f"; lag median {p.lags.median() * 1e3:.1f} ms, p99 {p.lags.p99() * 1e3:.1f} ms, max "
               f"{p.lag_max * 1e3:.1f} ms at t = {p.lag_max_at:.3f} s (sim.max_lag {self.lag_policy.max_lag * 1e3:g} ms)"
               if self.pacing == "realtime" else "")
        return self.step_stats.text() + lag

    def _check_lag(self, lag: float) -> bool:
        """Apply sim.on_lag to a lag [s] (realtime pacing): once per run, when it first passes sim.max_lag.
        True when the run was stopped."""
        ev = self.lag_policy.check(lag, self.k * self.h, self.speed)
        if ev is None:
            return False
        self.get_logger().warn(ev.detail)
        self.guard.fault("realtime_lag", "sim.max_lag", ev.detail,
                         self._Fault.SEVERITY_INFO if ev.severity == "INFO" else self._Fault.SEVERITY_DEGRADED)
        if not ev.stop:
            self._publish_status()
            return False
        why = (f"stopped at t = {self.k * self.h:.3f} s of {self.duration:g} s: lag {lag * 1e3:.1f} ms past "
               f"sim.max_lag = {self.lag_policy.max_lag * 1e3:g} ms (sim.on_lag = {self.lag_policy.on_lag})")
        if ev.fail:
            self._fail(f"{why}; {self._timing_text()}")
            return True
        self._end_run()
        self.state_code = self._msgs["status"].STATE_FINISHED
        self.message = why
        self.get_logger().warn(f"{self.message}; {self._timing_text()}")
        self._publish_status()
        return True

    def _publish_time_and_state(self, t_ns: int, positions: np.ndarray, next_nodes: int, start: bool = False,
                                load: float = 0.0, outputs: dict | None = None, modes: dict | None = None) -> None:
        # critical path first: the actuators wait for the trajectory, the controller for the three states.
        # The messages are built once (self._out) and only filled in: a message's construction (its header, its
        # stamp, the imports rosidl's __init__ does) cost more CPU than its publication
        o = self._out
        tr = o["traj"]
        set_stamp(tr.header.stamp, t_ns)
        tr.seq = self.k
        tr.run_id = self.run_id
        tr.step = 0.0 if start else self.h
        tr.nodes = 0 if start else self.nodes
        tr.position = float_array(positions if not start else [])
        tr.next_step = self.h
        tr.next_nodes = next_nodes
        tr.stood_in = self.stood_in
        self.pub_traj.publish(tr)
        if self.trace is not None:
            self.trace.mark("out", self.k)
        for w, y in (outputs or {}).items():
            self._publish_actuator_state(w, y, modes[w])
        st = o["state"]
        set_stamp(st.header.stamp, t_ns)
        st.seq = self.k
        st.run_id = self.run_id
        w = np.array([self.force_h, self.force_e, load])
        y = self.model.output(self.xs, w)
        st.position, st.velocity, st.acceleration = y.tolist()
        st.load = load
        st.ha_force, st.eha_force = self.force_h, self.force_e
        st.force_fighting = self.force_h - self.force_e
        self.pub_state.publish(st)
        clock = o["clock"]
        set_stamp(clock.clock, t_ns)
        self.pub_clock.publish(clock)
        if next_nodes:  # announce the load held over the coming step
            lm = o["load"]
            set_stamp(lm.header.stamp, t_ns)
            lm.seq = self.k
            lm.run_id = self.run_id
            lm.force = self.load.step_value(t_ns * 1e-9, self.h)
            lm.profile = self.load.profile
            self.pub_load.publish(lm)

    def _publish_actuator_state(self, w: str, y, mode: int | None) -> None:
        """``/<w>/state`` at the current step from the outputs ``y`` (STATE_OUTPUTS); mode None: a stand-in's."""
        st = self._out[w]
        set_stamp(st.header.stamp, self.k * self.h_ns)
        st.seq = self.k
        st.run_id = self.run_id
        st.mode = st.MODE_FAILED if mode is None else mode
        st.force, st.position, st.velocity, st.load_pressure, st.command, st.motor_speed, st.motor_current = y.tolist()
        self.pub_astate[w].publish(st)

    def _as_output_map(self, who: str, msg) -> OutputMap:
        """The output map of ``who``'s map message of this step."""
        _, _, gains, command_gains = self._gains[who][1]
        return OutputMap(offset=np.asarray(msg.output_offset), surface_gain=gains, command_gain=command_gains)

    def _as_map(self, who: str, msg) -> InterfaceMap:
        """The coupling map of ``who``'s map message of this step."""
        gains, command_gains, _, _ = self._gains[who][1]
        return InterfaceMap(force_start=msg.force_start, offset=np.asarray(msg.offset), surface_gain=gains,
                            command_gain=command_gains)

    # -- lost actuators ---------------------------------------------------------------------------
    def _watch_peers(self) -> None:
        """Take over an actuator whose force map is late by more than sim.peer_timeout (its node is lost).

        Counted from when the controller's command of the step came: an actuator needs the command of the step
        before to send its map, and a stalled controller may have sent that one to the surface but not yet to
        the actuator (measured: a controller stopped for 2 s had an actuator stood in for after 1.5 s). While
        the command is missing the controller is late too: the stall watch (sim.stall_timeout) decides.
        Only an actuator that has sent a map which needed a command (step 1 or later) can be taken for lost: until
        then it may not yet have discovered the controller (measured: with a second run's eight nodes on the same
        domain an actuator got its first command only after 1.5 s; before the cut to two hops the controller's
        wait for the actuator's own state held step 0 instead, where no stand-in is made).
        """
        if not self._running() or self.k < 2 or self.command is None:  # k >= 2: each has sent a map after a command
            return
        if time.monotonic() - max(self.last_progress, self.command_at) < self.peer_timeout:
            return
        t_ns = self.k * self.h_ns
        late = [w for w in ("ha", "eha") if w not in self.substitutes and w not in self.maps]
        if not late or not self.last_step:
            return
        for w in late:
            last = self.last_step["maps"].get(w)
            if last is None:
                continue
            mode = "damping" if last.mode == self._msgs["astate"].MODE_DAMPING else "active"
            self.substitutes[w] = Substitute(self.actuator_models[w], self.h, self.nodes, np.asarray(last.state),
                                             mode, self.last_step["xd0"], self.last_step["positions"],
                                             self.last_step["u"][w], self.actuator_motors[w])
            self.stood_in.append(w)
            alive = w + "_plant" in self.get_node_names()
            why = (f"{w}_plant sent no force map for t = {t_ns * 1e-9:.3f} s within {self.peer_timeout:g} s "
                   f"(node {'still in the graph but silent' if alive else 'gone from the graph'}): surface_plant "
                   f"continues it with its damping model and publishes its state with mode FAILED; {w}_plant is "
                   f"told to stay silent until the next run (InterfaceTrajectory.stood_in)")
            self.get_logger().error(why)
            self.message = why
            self.guard.fault("actuator_lost", f"{w}_plant", why, self._Fault.SEVERITY_DEGRADED)
        self._publish_status()
        self._try_step()

    # -- status -----------------------------------------------------------------------------------
    def _rtf(self) -> float:
        """Simulated over wall time of the run so far; frozen at the end of the run (not diluted by idle time)."""
        end = self.wall_end if self.wall_end is not None else time.monotonic()
        wall = end - self.wall_start
        return self.k * self.h / wall if wall > 0 else 0.0

    def _publish_status(self) -> None:
        s = self._msgs["status"]()
        s.header.stamp = to_stamp(self.k * self.h_ns)
        s.state = self.state_code
        s.run_id = self.run_id
        s.pacing = self.pacing
        s.duration = float(self.duration)
        running = self.state_code == s.STATE_RUNNING
        s.real_time_factor = self._rtf() if self.state_code in (s.STATE_RUNNING, s.STATE_FINISHED) else 0.0
        if self.pacing == "realtime":
            s.lag = self.pacer.lag(self.k) if running else 0.0
            s.lag_max, s.max_lag, s.on_lag = self.pacer.lag_max, self.lag_policy.max_lag, self.lag_policy.on_lag
            s.lag_median, s.lag_p99 = self.pacer.lags.median(), self.pacer.lags.p99()
        st = self.step_stats
        s.steps = st.n
        s.step_time_median, s.step_time_p99, s.step_time_max = st.median(), st.p99(), st.max
        s.message = self.message
        self.pub_status.publish(s)

    def _on_status_timer(self) -> None:
        S = self._msgs["status"]
        if self.state_code == S.STATE_WAITING:
            missing = self.missing_peers()
            self.message = ("waiting for: " + ", ".join(missing)) if missing else "ready: waiting for /sim/start"
            if not missing and self.autostart:
                # sim.autostart starts the first run only: after /sim/reset the next run waits for /sim/start
                self.autostart = False
                self.duration = self.duration_param
                self._start()
        elif self._running() and self.pacing == "realtime" and self._check_lag(self.pacer.lag(self.k)):
            return  # a stalled exchange lags too: the policy acts without waiting for the next step
        elif self._running() and time.monotonic() - self.last_progress > self.stall_timeout:
            t_ns = self.k * self.h_ns
            waiting = [name for name, ok in (("sync_controller command", self.command is not None),
                                             ("ha_plant map", "ha" in self.maps or "ha" in self.substitutes),
                                             ("eha_plant map", "eha" in self.maps or "eha" in self.substitutes))
                       if not ok]
            self._fail(f"no progress for {self.stall_timeout:g} s at t = {t_ns * 1e-9:.3f} s: "
                       f"waiting for {', '.join(waiting)}")
            return
        self._publish_status()

    def close(self) -> None:
        """At shutdown: log what the last run rejected or ignored (actuation_core.ros.run calls it)."""
        self.guard.end_of_run()

    def _fail(self, why: str) -> None:
        self.get_logger().fatal(why)
        if self.wall_end is None:
            self.wall_end = time.monotonic()
        if self._running():
            self._end_run()
        self.state_code = self._msgs["status"].STATE_FAILED
        self.message = why
        self._publish_status()
        self.exit_code = 1


def _gain_bytes(msg) -> tuple[bytes, ...]:
    """The bytes of the four gain arrays of an ``InterfaceMap`` message."""
    return (msg.surface_gain.tobytes(), msg.command_gain.tobytes(), msg.output_surface_gain.tobytes(),
            msg.output_command_gain.tobytes())


def _read_only(values, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only copy of a message's ``float64[]`` of that shape."""
    a = np.array(values, dtype=np.float64).reshape(shape)
    a.setflags(write=False)
    return a


def main(args=None) -> None:
    sys.exit(run(SurfaceNode, args))


if __name__ == "__main__":
    main()
