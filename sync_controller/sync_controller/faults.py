"""Sensor-path fault injection at the controller's inputs, and the staleness watchdog (no ROS imports).

A fault acts on what the controller receives of one state topic, between
``fault.input.start`` and ``fault.input.stop`` (simulated time), so the
lock-step itself is untouched and every run is reproducible (seeded):

- ``drop``: each sample is lost with probability ``fault.input.probability``;
  the controller keeps using the last sample it got (zero-order hold);
- ``delay``: the controller gets the sample of ``fault.input.delay`` seconds earlier;
- ``freeze``: the controller keeps getting the sample taken at ``start``;
- ``bias``: ``fault.input.bias`` metres are added to the measured position;
- ``noise``: Gaussian noise of standard deviation ``fault.input.noise`` metres on the position.

The watchdog counts, per actuator, the control periods since the last fresh
sample; more than ``watchdog.periods`` declares the actuator lost.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from actuation_core.params import MAX_SIM_TIME, Spec, non_negative, validate

__all__ = ["INPUT_FAULT_SPECS", "WATCHDOG_SPECS", "Sample", "InputFault", "Watchdog"]

INPUT_FAULT_SPECS = (
    Spec("fault.input.topic", "-", "state topic whose samples the fault corrupts (none: no fault)", kind=str,
         choices=("none", "/ha/state", "/eha/state", "/surface/state"), default="none"),
    Spec("fault.input.kind", "-", "what happens to the samples", kind=str,
         choices=("drop", "delay", "freeze", "bias", "noise"), default="drop"),
    non_negative("fault.input.start", "s", "simulated time the fault starts", default=0.0, high=MAX_SIM_TIME),
    non_negative("fault.input.stop", "s", "simulated time the fault ends (0: never)", default=0.0, high=MAX_SIM_TIME),
    Spec("fault.input.probability", "-", "drop: probability that a sample is lost", low=0.0, high=1.0, default=0.1),
    non_negative("fault.input.delay", "s", "delay: age of the samples the controller gets", default=0.005,
                 high=10.0),
    Spec("fault.input.bias", "m", "bias: offset added to the measured position", low=-0.1, high=0.1, default=0.001),
    non_negative("fault.input.noise", "m", "noise: standard deviation added to the measured position",
                 default=1e-4, high=0.1),
    Spec("fault.input.seed", "-", "seed of the random drops and noise (runs are reproducible)", kind=int, low=0,
         high=2 ** 31, default=1),
)

WATCHDOG_SPECS = (
    Spec("watchdog.periods", "-", "control periods without a fresh sample after which an actuator is lost "
         "(active/passive fallback)", kind=int, low=1, high=10000, default=5),
)


@dataclass(frozen=True)
class Sample:
    """What the controller uses of one state message (the fields have the message's names)."""

    t: float
    position: float
    velocity: float
    load_pressure: float = 0.0
    force: float = 0.0
    failed: bool = False


class InputFault:
    """The configured sensor-path fault; :meth:`apply` returns the sample to use or ``None`` if lost."""

    def __init__(self, values: Mapping[str, Any], owner: str = "sync_controller"):
        p = validate(INPUT_FAULT_SPECS, values, owner)
        self.topic = p["fault.input.topic"]
        self.key = self.topic.split("/")[1] if self.topic != "none" else None
        self.kind = p["fault.input.kind"]
        self.start, self.stop = p["fault.input.start"], p["fault.input.stop"]
        self.p = p
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.p["fault.input.seed"])
        self.history: deque[Sample] = deque()
        self.frozen: Sample | None = None
        self.announced = False

    @property
    def active(self) -> bool:
        return self.key is not None

    def describe(self) -> str:
        detail = {"drop": f"probability {self.p['fault.input.probability']:g}",
                  "delay": f"{self.p['fault.input.delay'] * 1e3:g} ms", "freeze": "held at the start",
                  "bias": f"{self.p['fault.input.bias'] * 1e3:g} mm on the position",
                  "noise": f"{self.p['fault.input.noise'] * 1e3:g} mm RMS on the position"}[self.kind]
        until = f" until {self.stop:g} s" if self.stop > 0 else ""
        return f"{self.kind} on {self.topic} from {self.start:g} s{until}: {detail}"

    def acting(self, t: float) -> bool:
        return self.active and t >= self.start and (self.stop <= 0 or t < self.stop)

    def apply(self, key: str, s: Sample) -> Sample | None:
        if key != self.key:
            return s
        if self.kind == "delay":
            self.history.append(s)
        if not self.acting(s.t):
            self.frozen = None
            return s
        if self.kind == "drop":
            return None if self.rng.random() < self.p["fault.input.probability"] else s
        if self.kind == "delay":
            delay = self.p["fault.input.delay"]
            while len(self.history) > 1 and self.history[1].t <= s.t - delay + 1e-12:
                self.history.popleft()
            return replace(self.history[0], t=s.t)
        if self.kind == "freeze":
            if self.frozen is None:
                self.frozen = s
            return replace(self.frozen, t=s.t)
        if self.kind == "bias":
            return replace(s, position=s.position + self.p["fault.input.bias"])
        return replace(s, position=s.position + self.rng.normal(0.0, self.p["fault.input.noise"]))


class Watchdog:
    """Control periods since the last fresh sample, per actuator."""

    def __init__(self, values: Mapping[str, Any], owner: str = "sync_controller"):
        self.limit = validate(WATCHDOG_SPECS, values, owner)["watchdog.periods"]
        self.stale = {"ha": 0, "eha": 0}

    def reset(self) -> None:
        self.stale = {"ha": 0, "eha": 0}

    def update(self, key: str, fresh: bool) -> bool:
        """Count one period for ``key``; True when the bound is exceeded."""
        self.stale[key] = 0 if fresh else self.stale[key] + 1
        return self.stale[key] > self.limit
