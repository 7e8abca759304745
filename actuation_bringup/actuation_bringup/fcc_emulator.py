"""fcc_emulator: an example flight-control computer that uses only the documented interface.

It publishes a scripted demand profile on ``/fcc/demand`` (``interfaces/Demand``,
stamped with simulated time, ``seq`` +1 per demand, ``source`` its name),
subscribes to ``/ha/state``, ``/eha/state``, ``/surface/state``,
``/controller/status`` and ``/sim/status``, prints the live force fighting
and tracking error about once per wall-clock second, and at the end of the
profile prints a summary (and writes it as JSON with ``-p summary:=FILE``).
After the profile it holds the profile's last value until the run finishes
(``/sim/status``), as an FCC does not fall silent when its script ends.

    fcc_emulator --ros-args -p use_sim_time:=true -p profile:=my_profile.yaml

Before the profile starts, the emulator holds the profile's first value
and waits until ``/controller/status`` reports that the controller accepts
its demands (``FCC_OK``): demands sent before DDS discovery has matched
the controller's subscription are lost, and a profile started then would
run ahead of what the controller sees.

With ``lockstep`` (for a controller with ``demand.lockstep: true``) it sends
one demand per surface sample, stamped with the sample's time: the
profile's value at its last instant (zero-order hold at the profile rate),
from ``start_delay`` after the run's first sample. The controller waits for
each, so the run is the same at any machine speed; the emulator waits for
DDS to match its publisher with every subscription before its first demand.

Parameters: ``profile`` (YAML file, default the package's example),
``summary`` (JSON output file, optional), ``start_delay`` (s of simulated
time after the start condition before the profile starts, default 0),
``wait_for_controller`` (bool, default true: start once the controller
reports FCC_OK; false: start at the first surface sample), ``lockstep``
(bool, default false: one demand per surface sample for a lock-step
controller), ``source`` (name sent in ``Demand.source``, default the
node's fully qualified name).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from rclpy.node import Node

from actuation_core.ros import from_stamp, qos, run, to_stamp
from actuation_bringup.fcc_profile import ProfileError, config_file, load_profile


def default_profile() -> Path:
    return config_file("fcc_profile.yaml")


class FCCEmulator(Node):
    def __init__(self):
        super().__init__("fcc_emulator")
        from interfaces.msg import ActuatorState, ControllerStatus, Demand, SimStatus, SurfaceState  # noqa: PLC0415

        from rclpy.exceptions import InvalidParameterTypeException  # noqa: PLC0415
        from rclpy.parameter import Parameter  # noqa: PLC0415

        from actuation_core.params import ParameterError  # noqa: PLC0415

        self._Demand = Demand
        given = self._parameter_overrides.get("start_delay")
        if given is not None and given.type_ == Parameter.Type.INTEGER:  # 2 for 2.0 s: as the user meant it
            self._parameter_overrides["start_delay"] = Parameter("start_delay", Parameter.Type.DOUBLE,
                                                                 float(given.value))
        try:
            path = self.declare_parameter("profile", str(default_profile())).value
            self.summary_path = self.declare_parameter("summary", "").value
            self.start_delay = float(self.declare_parameter("start_delay", 0.0).value)
            self.wait_for_controller = bool(self.declare_parameter("wait_for_controller", True).value)
            self.lockstep = bool(self.declare_parameter("lockstep", False).value)
            self.source = str(self.declare_parameter("source", self.get_fully_qualified_name()).value)
        except InvalidParameterTypeException as exc:  # before: its traceback, exit 1
            raise ParameterError(f"fcc_emulator: {exc.args[0] if exc.args else exc}") from None

        if not self.source:
            raise ParameterError("fcc_emulator: parameter 'source' is empty: the controller needs a name per FCC")
        if not (math.isfinite(self.start_delay) and self.start_delay >= 0.0):
            raise ParameterError(f"fcc_emulator: parameter 'start_delay' = {self.start_delay!r}: expected a finite "
                                 f"value >= 0 s")
        try:
            self.profile = load_profile(path)
        except ProfileError as exc:
            raise ParameterError(f"fcc_emulator: parameter 'profile': {exc}") from None
        self.done = False
        self.exit_code = 0
        self.pub = self.create_publisher(Demand, "/fcc/demand", qos("/fcc/demand"))
        self.create_subscription(SurfaceState, "/surface/state", self._on_surface, qos("/surface/state"))
        self.create_subscription(ActuatorState, "/ha/state", lambda m: None, qos("/ha/state"))
        self.create_subscription(ActuatorState, "/eha/state", lambda m: None, qos("/eha/state"))
        self.create_subscription(ControllerStatus, "/controller/status", self._on_status, qos("/controller/status"))
        self.create_subscription(SimStatus, "/sim/status", self._on_sim_status, qos("/sim/status"))
        self._FINISHED = SimStatus.STATE_FINISHED
        self._matched = False
        self.t0: float | None = None      # simulated time the profile starts
        self.next_k = 0                   # index of the next demand
        self._next_hold = -math.inf       # next hold demand before the start [s]
        self.seq = 0
        self.stats = {"samples": 0, "ef_max": 0.0, "ef_sq": 0.0, "err_max": 0.0, "err_sq": 0.0}
        self.status = None
        self.controller_ok = not self.wait_for_controller or self.lockstep
        self.profile_done = False
        self.summary_written = False
        self._FCC_OK, self._FCC_INTERNAL = ControllerStatus.FCC_OK, ControllerStatus.FCC_INTERNAL
        self._warned_internal = False
        self.last_print = time.monotonic()
        self.get_logger().info(f"profile {path}: {len(self.profile.segments)} segments, "
                               f"{self.profile.duration:g} s at {self.profile.rate:g} Hz")

    def _on_status(self, msg) -> None:
        self.status = msg
        if msg.fcc == self._FCC_OK and not self.controller_ok:
            self.controller_ok = True
            self.get_logger().info("controller accepts the demands (FCC_OK): profile starts")
        elif msg.fcc == self._FCC_INTERNAL and not self._warned_internal:
            self._warned_internal = True
            self.get_logger().warn("controller ignores /fcc/demand (demand.source = internal); "
                                   "start it with -p demand.source:=topic")

    def _on_sim_status(self, msg) -> None:
        if msg.state == self._FINISHED and self.t0 is not None:
            self.get_logger().info("the run finished")
            self._finish()
            self.done = True

    def _on_surface(self, msg) -> None:
        """Demands are sent against simulated time, read from the surface state stream."""
        t_ns = from_stamp(msg.header.stamp)
        t = t_ns * 1e-9
        if self.t0 is None:
            if not self.controller_ok:
                self._hold(t)
                return
            self.t0 = t + self.start_delay
        tau = t - self.t0
        if self.lockstep:  # the demand of this very step, which the controller waits for
            k = math.floor(tau * self.profile.rate + 1e-9) if tau >= 0 else 0
            self._send_ns(t_ns, self.profile(k / self.profile.rate))
        else:  # every demand instant up to now (none are skipped if the sim runs faster than wall time)
            while self.next_k / self.profile.rate <= tau:
                td = self.next_k / self.profile.rate
                self._send(self.t0 + td, self.profile(td))
                self.next_k += 1
        if 0 <= tau <= self.profile.duration:
            demand = self.profile(max(0.0, tau - 1.0 / self.profile.rate))
            ef = msg.force_fighting
            err = demand - msg.position
            s = self.stats
            s["samples"] += 1
            s["ef_max"] = max(s["ef_max"], abs(ef))
            s["ef_sq"] += ef * ef
            s["err_max"] = max(s["err_max"], abs(err))
            s["err_sq"] += err * err
            now = time.monotonic()
            if now - self.last_print >= 1.0:
                self.last_print = now
                self.get_logger().info(f"t = {t:6.2f} s  demand {demand * 1e3:7.2f} mm  surface "
                                       f"{msg.position * 1e3:7.2f} mm  e_f {ef:8.0f} N")
        if tau > self.profile.duration and not self.profile_done:
            self.profile_done = True
            self._finish()
            self.get_logger().info("profile done: holding its last value until the run finishes")

    def _hold(self, t: float) -> None:
        """Before the start: the profile's first value at the profile rate, until the controller takes it."""
        if t + 1e-9 < self._next_hold:
            return
        self._next_hold = t + 1.0 / self.profile.rate
        self._send(t, self.profile(0.0))

    def _send(self, t: float, position: float) -> None:
        """Publish one demand stamped ``t`` [s of simulated time]."""
        self._send_ns(round(t * 1e9), position)

    def _send_ns(self, t_ns: int, position: float) -> None:
        if self.lockstep and not self._matched:
            self._wait_for_match()
        d = self._Demand()
        d.header.stamp = to_stamp(t_ns)
        d.seq = self.seq
        d.position = float(position)
        d.source = self.source
        self.pub.publish(d)
        self.seq += 1

    def _wait_for_match(self, timeout: float = 10.0) -> None:
        """Lock-step: a demand sent before DDS matched the controller's subscription is lost, and the
        controller would wait for it in vain; block until every subscription in the graph is matched."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            subs = self.get_subscriptions_info_by_topic("/fcc/demand")
            if any(i.node_name == "sync_controller" for i in subs) and self.pub.get_subscription_count() >= len(subs):
                self._matched = True
                return
            time.sleep(0.01)
        self.get_logger().warn(f"/fcc/demand: sync_controller's subscription not matched after {timeout:g} s; "
                               f"sending anyway")
        self._matched = True

    def summary(self) -> dict:
        s = self.stats
        n = max(1, s["samples"])
        st = self.status
        return {"samples": s["samples"], "demands_sent": self.seq, "profile_start_s": self.t0,
                "profile_done": self.profile_done,
                "force_fighting_max_N": s["ef_max"], "force_fighting_rms_N": math.sqrt(s["ef_sq"] / n),
                "tracking_error_max_m": s["err_max"], "tracking_error_rms_m": math.sqrt(s["err_sq"] / n),
                "demands_accepted": int(st.demands_accepted) if st else None,
                "demands_rejected": int(st.demands_rejected) if st else None,
                "last_rejection": st.last_rejection if st else None}

    def close(self) -> None:
        """Called at shutdown: a run stopped before the profile ended still gets its summary; demands not yet
        acknowledged by every subscription (a recorder lagging on a loaded machine) are delivered first:
        a volatile writer's unacknowledged samples die with it."""
        self._finish()
        from rclpy.duration import Duration  # noqa: PLC0415

        if not self.pub.wait_for_all_acked(Duration(seconds=3.0)):
            self.get_logger().warn("/fcc/demand: not every subscription acknowledged the last demands within 3 s")

    def _finish(self) -> None:
        if self.done or self.summary_written:
            return
        self.summary_written = True
        s = self.summary()
        self.get_logger().info("summary: " + ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                                                       for k, v in s.items()))
        if self.summary_path:
            Path(self.summary_path).write_text(json.dumps(s, indent=2))


def main(args=None) -> None:
    sys.exit(run(FCCEmulator, args))


if __name__ == "__main__":
    main()
