"""fcc_emulator: an example flight-control computer that uses only the documented interface.

It publishes a scripted demand profile on ``/fcc/demand`` (``interfaces/Demand``,
stamped with simulated time), subscribes to ``/ha/state``, ``/eha/state``,
``/surface/state`` and ``/controller/status``, prints the live force fighting
and tracking error about once per wall-clock second, and at the end of the
profile prints a summary (and writes it as JSON with ``-p summary:=FILE``).

    fcc_emulator --ros-args -p use_sim_time:=true -p profile:=my_profile.yaml

Before the profile starts, the emulator holds the profile's first value
and waits until ``/controller/status`` reports that the controller accepts
its demands (``FCC_OK``): demands sent before DDS discovery has matched
the controller's subscription are lost, and a profile started then would
run ahead of what the controller sees.

Parameters: ``profile`` (YAML file, default the package's example),
``summary`` (JSON output file, optional), ``start_delay`` (s of simulated
time after the start condition before the profile starts, default 0),
``wait_for_controller`` (bool, default true: start once the controller
reports FCC_OK; false: start at the first surface sample).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from rclpy.node import Node

from actuation_core.ros import from_stamp, qos, run, to_stamp
from sync_controller.fcc_profile import ProfileError, config_file, load_profile


def default_profile() -> Path:
    return config_file("fcc_profile.yaml")


class FCCEmulator(Node):
    def __init__(self):
        super().__init__("fcc_emulator")
        from interfaces.msg import ActuatorState, ControllerStatus, Demand, SurfaceState  # noqa: PLC0415

        self._Demand = Demand
        path = self.declare_parameter("profile", str(default_profile())).value
        self.summary_path = self.declare_parameter("summary", "").value
        self.start_delay = float(self.declare_parameter("start_delay", 0.0).value)
        self.wait_for_controller = bool(self.declare_parameter("wait_for_controller", True).value)
        from actuation_core.params import ParameterError  # noqa: PLC0415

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
        self.t0: float | None = None      # simulated time the profile starts
        self.next_k = 0                   # index of the next demand
        self._next_hold = -math.inf       # next hold demand before the start [s]
        self.seq = 0
        self.stats = {"samples": 0, "ef_max": 0.0, "ef_sq": 0.0, "err_max": 0.0, "err_sq": 0.0}
        self.status = None
        self.controller_ok = not self.wait_for_controller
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

    def _on_surface(self, msg) -> None:
        """Demands are sent against simulated time, read from the surface state stream."""
        t = from_stamp(msg.header.stamp) * 1e-9
        if self.t0 is None:
            if not self.controller_ok:
                self._hold(t)
                return
            self.t0 = t + self.start_delay
        tau = t - self.t0
        # publish every demand instant up to now (none are skipped if the sim runs faster than wall time)
        while self.next_k / self.profile.rate <= tau and self.next_k / self.profile.rate <= self.profile.duration:
            td = self.next_k / self.profile.rate
            self._send(self.t0 + td, self.profile(td))
            self.next_k += 1
        if tau >= 0:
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
        if tau > self.profile.duration:
            self._finish()

    def _hold(self, t: float) -> None:
        """Before the start: the profile's first value at the profile rate, until the controller takes it."""
        if t + 1e-9 < self._next_hold:
            return
        self._next_hold = t + 1.0 / self.profile.rate
        self._send(t, self.profile(0.0))

    def _send(self, t: float, position: float) -> None:
        """Publish one demand stamped ``t`` [s of simulated time]."""
        d = self._Demand()
        d.header.stamp = to_stamp(round(t * 1e9))
        d.seq = self.seq
        d.position = float(position)
        self.pub.publish(d)
        self.seq += 1

    def summary(self) -> dict:
        s = self.stats
        n = max(1, s["samples"])
        st = self.status
        return {"samples": s["samples"], "demands_sent": self.seq, "profile_start_s": self.t0,
                "force_fighting_max_N": s["ef_max"], "force_fighting_rms_N": math.sqrt(s["ef_sq"] / n),
                "tracking_error_max_m": s["err_max"], "tracking_error_rms_m": math.sqrt(s["err_sq"] / n),
                "demands_accepted": int(st.demands_accepted) if st else None,
                "demands_rejected": int(st.demands_rejected) if st else None,
                "last_rejection": st.last_rejection if st else None}

    def close(self) -> None:
        """Called at shutdown: a run stopped before the profile ended still gets its summary."""
        self._finish()

    def _finish(self) -> None:
        if self.done:
            return
        s = self.summary()
        self.get_logger().info("summary: " + ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else f"{k} = {v}"
                                                       for k, v in s.items()))
        if self.summary_path:
            Path(self.summary_path).write_text(json.dumps(s, indent=2))
        self.done = True


def main(args=None) -> None:
    sys.exit(run(FCCEmulator, args))


if __name__ == "__main__":
    main()
