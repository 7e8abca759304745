"""Real-time pacing of the lock-step, its lag policy and step-time statistics (no ROS imports).

The simulation master (``surface_plant``) closes exchange step k at simulated time ``t_k = k h``. With
``sim.pacing = realtime`` it holds each step until the wall clock has reached ``t_k / speed`` after the
start (:class:`RealtimePacer`). The **lag** is how far simulated time is behind wall-clock time times the
speed, in simulated seconds::

    lag_k = max(0, (wall_k - wall_start) * speed - t_k)

A paced exchange that is fast enough keeps the lag at the pacer's wake-up jitter (well under a step);
an exchange slower than ``h / speed`` per step, or a stall (a stopped process, a loaded machine), makes
it grow. The lag policy (:class:`LagPolicy`, parameters ``sim.max_lag`` and ``sim.on_lag``) decides what
a lag past ``sim.max_lag`` does to the run, once per run, when it first passes the bound:

``warn``
    log a warning and report it as an INFO ``realtime_lag`` event on ``/faults``: the verdict lists it
    and stays nominal;
``degrade``
    a DEGRADED ``realtime_lag`` event: the run goes on, and ends ``degraded``;
``stop``
    a DEGRADED ``realtime_lag`` event, and the master stops the run there (it ends ``degraded``, stopped
    early);
``fail``
    the same event, and the master stops the run there as FAILED (``/sim/status`` STATE_FAILED with the reason:
    the verdict is ``failed``, exit 1).

:class:`StepStats` keeps, with constant memory for runs of any length, the wall-clock time of each
exchange step (from the master's publication of a step's start to the solution of that step, the
pacer's wait excluded: what the exchange costs, to compare with ``h / speed``): count, mean, max exactly,
median and p99 from a logarithmic histogram of 100 bins per decade (a quantile within 1.2 %).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["LAG_POLICIES", "StepStats", "RealtimePacer", "LagPolicy", "LagEvent", "lag_of"]

#: what sim.on_lag accepts
LAG_POLICIES = ("warn", "degrade", "stop", "fail")


def lag_of(elapsed_wall: float, speed: float, sim_time: float) -> float:
    """Lag [s of simulated time] of ``sim_time`` reached ``elapsed_wall`` wall-clock seconds after the start at
    ``speed`` simulated seconds per wall-clock second (0 when simulated time is ahead)."""
    return max(0.0, elapsed_wall * speed - sim_time)


class StepStats:
    """Streaming statistics of per-step wall-clock times [s].

    Count, mean and max are exact; :meth:`quantile` comes from a histogram with ``BINS_PER_DECADE`` bins per
    decade between ``LOW`` and ``HIGH`` seconds (values outside are clamped into the end bins; the max stays
    exact), reported at the geometric centre of the bin: within 1.2 % of the exact order statistic.
    """

    BINS_PER_DECADE = 100
    LOW, HIGH = 1e-7, 1e3

    def __init__(self) -> None:
        self._log_low = math.log10(self.LOW)
        self._nbins = int(round((math.log10(self.HIGH) - self._log_low) * self.BINS_PER_DECADE))
        self.counts = np.zeros(self._nbins, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        self.counts[:] = 0
        self.n = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, dt: float) -> None:
        """One step's wall-clock time ``dt`` [s] (non-finite or negative values are refused)."""
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f"step time {dt!r} s: expected a finite value >= 0")
        self.n += 1
        self.total += dt
        if dt > self.max:
            self.max = dt
        x = max(dt, self.LOW)
        i = int((math.log10(x) - self._log_low) * self.BINS_PER_DECADE)
        self.counts[min(max(i, 0), self._nbins - 1)] += 1

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else 0.0

    def quantile(self, q: float) -> float:
        """The ``q`` quantile (0 < q <= 1) of the step times so far [s]; 0 without any step."""
        if not 0.0 < q <= 1.0:
            raise ValueError(f"quantile {q!r}: expected 0 < q <= 1")
        if not self.n:
            return 0.0
        rank = max(1, math.ceil(q * self.n))   # the rank-th smallest value
        if rank >= self.n:
            return self.max
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        centre = 10.0 ** (self._log_low + (i + 0.5) / self.BINS_PER_DECADE)
        return min(centre, self.max)

    def median(self) -> float:
        return self.quantile(0.5)

    def p99(self) -> float:
        return self.quantile(0.99)

    def text(self) -> str:
        """One line: steps, median, p99, max (ms)."""
        return (f"{self.n} steps, step time median {self.median() * 1e3:.3f} ms, p99 {self.p99() * 1e3:.3f} ms, "
                f"max {self.max * 1e3:.3f} ms")


@dataclass
class RealtimePacer:
    """Holds step k until its wall-clock time; tracks the lag (its maximum, and in :attr:`lags` its value at every
    held step: the lag distribution of the run).

    Step ``k`` is due ``(k - k0) h / speed`` of wall-clock time after the anchor ``wall_start`` (step ``k0``):
    :meth:`start` anchors step 0 at the start, :meth:`anchor` moves the anchor to the current step when the
    speed changes during the run (``sim.speed`` is a live parameter). ``clock`` and ``sleep`` are injectable
    (tests); by default the monotonic clock and ``time.sleep``.
    """

    h: float
    speed: float
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    wall_start: float = 0.0
    k0: int = 0
    lag_max: float = 0.0
    lag_max_at: float = 0.0      # simulated time of the largest lag [s]
    lags: StepStats = field(default_factory=lambda: StepStats())  # the lag at each held step (distribution)

    def start(self, speed: float | None = None) -> None:
        """A new run: step 0 now; the largest lag and the lag distribution forgotten."""
        self.anchor(0, speed)
        self.lag_max = self.lag_max_at = 0.0
        self.lags.reset()

    def anchor(self, k: int, speed: float | None = None) -> None:
        """Step ``k`` is due now (from here on at ``speed``, if given)."""
        if speed is not None:
            self.speed = speed
        self.wall_start, self.k0 = self.clock(), k

    def lag(self, k: int) -> float:
        """The lag now with step ``k`` reached [s of simulated time]; counted into :attr:`lag_max`."""
        lag = lag_of(self.clock() - self.wall_start, self.speed, (k - self.k0) * self.h)
        if lag > self.lag_max:
            self.lag_max, self.lag_max_at = lag, k * self.h
        return lag

    def hold(self, k: int) -> float:
        """Wait until step ``k`` is due; the lag then."""
        delay = self.wall_start + (k - self.k0) * self.h / self.speed - self.clock()
        if delay > 0:
            self.sleep(delay)
        lag = self.lag(k)
        self.lags.add(lag)
        return lag


@dataclass(frozen=True)
class LagEvent:
    """What the lag policy asks for when the lag first passes the bound: the ``/faults`` severity
    (``"INFO"`` or ``"DEGRADED"``), whether to stop the run, whether the run then fails (state FAILED, verdict
    failed) rather than ends, and the one-line detail."""

    severity: str
    stop: bool
    detail: str
    fail: bool = False


@dataclass
class LagPolicy:
    """``sim.max_lag`` [s] and ``sim.on_lag`` (one of :data:`LAG_POLICIES`); fires once per run."""

    max_lag: float
    on_lag: str
    fired: bool = field(default=False)

    def __post_init__(self) -> None:
        if self.on_lag not in LAG_POLICIES:
            raise ValueError(f"sim.on_lag = {self.on_lag!r}: expected one of {', '.join(LAG_POLICIES)}")
        if not (self.max_lag > 0 and math.isfinite(self.max_lag)):
            raise ValueError(f"sim.max_lag = {self.max_lag!r} s: expected a positive finite number")

    def new_run(self) -> None:
        self.fired = False

    def check(self, lag: float, sim_time: float, speed: float) -> LagEvent | None:
        """The event for a lag of ``lag`` [s] at simulated time ``sim_time`` [s], the first time it passes
        ``max_lag`` in this run; None otherwise."""
        if self.fired or not lag > self.max_lag:
            return None
        self.fired = True
        then = {"warn": "warning only (sim.on_lag = warn): the run goes on",
                "degrade": "the run goes on and ends degraded (sim.on_lag = degrade)",
                "stop": "the run is stopped here and ends degraded (sim.on_lag = stop)",
                "fail": "the run is stopped here and fails (sim.on_lag = fail)"}[self.on_lag]
        detail = (f"realtime pacing at speed {speed:g}: simulated time {lag * 1e3:.1f} ms behind the wall clock at "
                  f"t = {sim_time:.3f} s, past sim.max_lag = {self.max_lag * 1e3:g} ms; {then}")
        return LagEvent("INFO" if self.on_lag == "warn" else "DEGRADED", self.on_lag in ("stop", "fail"), detail,
                        fail=self.on_lag == "fail")
