"""Position demand X_r: the built-in scenario profile (no ROS imports).

The controller takes its demand either from this profile (``demand.source:
internal``, deterministic, used by the scenarios of Section 4) or from an
external flight-control computer on ``/fcc/demand``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from actuation_core.params import Spec, non_negative, validate
from actuation_core.tables import check_table, table_value

__all__ = ["DEMAND_SPECS", "DemandProfile", "FCC_SPECS", "FCCDemand"]

DEMAND_SPECS = (
    Spec("demand.source", "-", "where the demand comes from: the built-in profile or the /fcc/demand topic",
         kind=str, choices=("internal", "topic"), default="internal"),
    Spec("demand.profile", "-", "built-in profile", kind=str, choices=("step", "none", "table"), default="step"),
    Spec("demand.amplitude", "m", "step size of the built-in profile (the paper: 30 mm)", low=-0.5, high=0.5,
         default=0.03),
    non_negative("demand.time", "s", "time of the step", default=0.0),
    Spec("demand.table.time", "s", "table profile: times from which each demand holds (increasing)", kind=list,
         low=0.0, default=()),
    Spec("demand.table.position", "m", "table profile: the demand from each time on (e.g. a recorded run's)",
         kind=list, low=-0.5, high=0.5, default=()),
)


@dataclass(frozen=True)
class DemandProfile:
    """``amplitude`` from ``time`` on (``step``), or zero (``none``)."""

    source: str = "internal"
    profile: str = "step"
    amplitude: float = 0.03
    time: float = 0.0
    table_time: tuple = ()
    table_position: tuple = ()

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "sync_controller") -> "DemandProfile":
        p = validate(DEMAND_SPECS, values, owner)
        out = cls(**{k.split(".", 1)[1].replace(".", "_"): v for k, v in p.items()})
        check_table(out.profile == "table", out.table_time, out.table_position, "demand.table", owner)
        return out

    def __call__(self, t: float) -> float:
        if self.profile == "table":
            return table_value(self.table_time, self.table_position, t)
        if self.profile == "none" or t < self.time:
            return 0.0
        return self.amplitude


#: a stamp beyond this many seconds is wall-clock time (1973 on): no run is that long (sim.duration <= 1e5 s)
WALL_CLOCK_STAMP = 1e8

FCC_SPECS = (
    Spec("demand.stroke_min", "m", "smallest accepted demand (retracted stroke end)", low=-1.0, high=1.0,
         default=-0.1),
    Spec("demand.stroke_max", "m", "largest accepted demand (extended stroke end)", low=-1.0, high=1.0,
         default=0.1),
    Spec("demand.max_rate", "m/s", "rate limit of the demand in use: it follows every accepted demand at most this "
         "fast (simulated time)", low=0.0, low_open=True, high=10.0, default=0.1),
    Spec("demand.safe_rate", "m/s", "rate of the ramp to demand.safe_position on entering SAFE, and of the ramp "
         "back to the FCC's demand after SAFE", low=0.0, low_open=True, high=10.0, default=0.05),
    Spec("demand.timeout", "s", "FCC silent this long (simulated time): hold the last valid demand",
         low=0.0, low_open=True, default=0.1),
    Spec("demand.safe_timeout", "s", "FCC silent this long: ramp the demand to demand.safe_position",
         low=0.0, low_open=True, default=1.0),
    Spec("demand.safe_position", "m", "demand of the safe state (neutral surface)", low=-1.0, high=1.0,
         default=0.0),
    Spec("demand.stamp_tolerance", "s", "largest lead of a demand's stamp over the controller's simulated time "
         "at its reception (the time of the control step that will use it)", low=0.0, high=1.0, default=0.01),
    Spec("demand.lockstep", "-", "wait at every control step for the FCC's demand stamped with that step's time "
         "(deterministic FCC-in-the-loop)", kind=bool, default=False),
    Spec("demand.lockstep_timeout", "s", "demand.lockstep: wall-clock time a control step waits for the FCC's "
         "demand before it goes on without it (HOLD); below surface_plant's sim.stall_timeout",
         low=0.0, low_open=True, high=5.0, default=2.0),
)


#: senders whose seq and rejection an FCCDemand keeps track of: a process that invents a name per demand
#: costs no memory per name, and no /faults event per name
MAX_SENDERS = 32


class FCCDemand:
    """The demands of an external FCC: sender, sequence, stamp and value checks, deadlines, rate limit.

    **Sender.** One FCC at a time, named by ``Demand.source`` (Jazzy's rclpy gives no publisher GID
    with a message). The first sender whose demand is accepted is in control; a demand from any other
    source is rejected, naming both, until the one in control has been silent (no accepted demand)
    for ``demand.timeout``: then the next valid demand of another source takes over.

    **Sequence.** ``seq`` must grow by one per demand of a source. A gap counts the missing demands
    as *lost* (from the first demand received of that source); a repeated or smaller ``seq`` is
    rejected, unless the source was silent past ``demand.timeout`` (a restarted FCC starts again).

    **Stamps** are simulated time (``/clock``). A demand stamped more than ``demand.stamp_tolerance``
    ahead of the controller's simulated time at its reception is rejected (a stamp past 1e8 s is
    named as wall-clock time), and so is one older than the last accepted demand. A zero stamp
    stands for the time of reception.

    **Value.** Finite and within ``[demand.stroke_min, demand.stroke_max]``.

    A rejected demand changes nothing. The demand in use follows the last accepted one at most at
    ``demand.max_rate`` (a jump that persists is followed at that rate, in simulated time of the
    control steps, whatever the stamps). All deadlines are simulated time, from the reception of the
    last accepted demand, checked at each control step (so they act within one control period of
    the timeout, whatever the machine's load). After ``demand.timeout`` without an accepted demand the
    last one is held (HOLD); after ``demand.safe_timeout`` the demand ramps to
    ``demand.safe_position`` at ``demand.safe_rate`` (SAFE); when valid demands return, the demand
    ramps back to them at ``demand.safe_rate`` until it has reached them, then follows at
    ``demand.max_rate`` again. Every demand received is counted once: accepted, rejected (with the
    reason) or lost.
    """

    WAITING, OK, HOLD, SAFE = "waiting", "ok", "hold", "safe"

    def __init__(self, values: Mapping[str, Any], owner: str = "sync_controller"):
        p = validate(FCC_SPECS, values, owner)
        self.lo, self.hi = p["demand.stroke_min"], p["demand.stroke_max"]
        if self.lo >= self.hi:
            from actuation_core.params import ParameterError  # noqa: PLC0415

            raise ParameterError(f"{owner}: parameter 'demand.stroke_min' = {self.lo} must be below "
                                 f"'demand.stroke_max' = {self.hi}")
        self.max_rate, self.safe_rate = p["demand.max_rate"], p["demand.safe_rate"]
        self.timeout, self.safe_timeout = p["demand.timeout"], p["demand.safe_timeout"]
        self.safe_position = p["demand.safe_position"]
        self.tolerance = p["demand.stamp_tolerance"]
        self.lockstep, self.lockstep_timeout = p["demand.lockstep"], p["demand.lockstep_timeout"]
        # per source: (last seq received, simulated time of reception); kept over runs, so a new run
        # of the same FCC is no gap
        self._seqs: dict[str, tuple[int, float]] = {}
        self._since_step: list[tuple] = []   # offers since the last control step
        self.reset()

    def reset(self) -> None:
        """A new run: counters, the sender in control, the demand in use (0) and its history.

        Demands offered since the last control step that are valid at t = 0 (stamped within
        ``demand.stamp_tolerance`` of it, or 0) are kept: they are the new run's first, which can
        arrive before the controller sees the run start (another writer, another path).
        """
        keep = [o for o in self._since_step if o[1] <= self.tolerance]
        self._since_step = []
        self.value = 0.0            # last accepted demand: the target of the demand in use [m]
        self.output = 0.0           # demand in use [m]
        self._t_out: float | None = None
        self._recovering = False    # ramping back from SAFE at safe_rate
        self.sender: str | None = None
        self.sender_seq = 0
        self.last_stamp: float | None = None
        self.last_arrival: float | None = None
        self.answered: float | None = None   # stamp of the last in-order demand of the sender in control
        self.accepted = self.rejected = self.lost = 0
        self.last_rejection = ""
        self.rejected_sender = ""
        self._rejected_senders: set[str] = set()
        self._senders_capped = False   # more than MAX_SENDERS other senders: no longer reported one by one
        self.lockstep_lost = False
        self.lockstep_misses = 0
        self.events: list[tuple[str, str, str]] = []   # (kind, severity name, detail) for the node to report
        for position, stamp, source, seq in keep:  # seq: already seen, not a gap nor a repeat
            if self.offer(position, stamp, 0.0, source) is None and seq is not None:
                self.sender_seq = seq

    # -- demands ------------------------------------------------------------------------------------
    def offer(self, position: float, stamp: float, now: float, source: str = "", seq: int | None = None) -> str | None:
        """Offer a demand of ``source`` (sequence number ``seq``) stamped ``stamp``, received at ``now``.

        ``stamp`` and ``now`` in seconds of simulated time. Returns ``None`` when accepted, else the
        reason it was rejected (naming the limit).
        """
        self._since_step.append((position, stamp, source, seq))
        reason = self._check(position, stamp, now, source, seq)
        if reason is not None:
            self.rejected += 1
            self.last_rejection = reason
            return reason
        if source != self.sender:
            if self.sender is not None:
                self.events.append(("fcc_sender", "INFO", f"FCC '{source}' takes over from '{self.sender}', silent "
                                    f"for {now - self.last_arrival:.3f} s (demand.timeout = {self.timeout:g} s)"))
            else:
                self.events.append(("fcc_sender", "INFO", f"FCC '{source}' in control"))
            self.sender = source
            self._rejected_senders.discard(source)
        self.value = position
        self.last_stamp = stamp if stamp > 0 else None
        self.last_arrival = now
        self.sender_seq = seq if seq is not None else self.sender_seq
        self.accepted += 1
        return None

    def _check(self, position: float, stamp: float, now: float, source: str, seq: int | None) -> str | None:
        if not source:
            return "Demand.source is empty: set it to the FCC's name (one FCC at a time is accepted)"
        live = self.sender is not None and self.last_arrival is not None and \
            now - self.last_arrival - 1e-9 <= self.timeout
        if live and source != self.sender:
            if source not in self._rejected_senders and len(self._rejected_senders) < MAX_SENDERS:
                self._rejected_senders.add(source)
                self.events.append(("fcc_sender_rejected", "DEGRADED",
                                    f"demands of '{source}' rejected: '{self.sender}' is the FCC in control"))
            elif source not in self._rejected_senders and not self._senders_capped:
                self._senders_capped = True  # a process inventing names: one event, not one per name
                self.events.append(("fcc_sender_rejected", "DEGRADED",
                                    f"demands of more than {MAX_SENDERS} other senders rejected (the latest "
                                    f"'{source}'): '{self.sender}' is the FCC in control; further senders are "
                                    f"counted, not reported one by one"))
            self.rejected_sender = source
            return (f"demand of '{source}' rejected: '{self.sender}' is the FCC in control (until it is silent for "
                    f"demand.timeout = {self.timeout:g} s)")
        if seq is not None:
            last = self._seqs.get(source)
            # a new source, one silent past the timeout (a restarted FCC) or a new run
            fresh = last is None or now - last[1] - 1e-9 > self.timeout or now < last[1]
            if not fresh and seq <= last[0]:
                return f"seq {seq} of '{source}' is not above its last seq {last[0]}: a repeated or reordered demand"
            if not fresh and seq > last[0] + 1:
                self.lost += seq - last[0] - 1
            self._seqs[source] = (seq, now)
            if len(self._seqs) > MAX_SENDERS:  # forget the sender silent longest (never the one in control)
                del self._seqs[min((k for k in self._seqs if k != self.sender), key=lambda k: self._seqs[k][1])]
        if stamp <= 0:
            stamp = now
        lead = stamp - now
        if lead > self.tolerance:
            if stamp > WALL_CLOCK_STAMP:
                return (f"stamp {stamp:.3f} s is wall-clock time (the controller is at t = {now:.3f} s of simulated "
                        f"time): stamp demands with the simulated time of /clock (use_sim_time:=true)")
            return (f"stamp {stamp:.6f} s is {lead:.3g} s ahead of the controller's simulated time {now:.6f} s, "
                    f"beyond demand.stamp_tolerance = {self.tolerance:g} s")
        if self.last_stamp is not None and stamp < self.last_stamp:
            return f"stamp {stamp:.6f} s is older than the last accepted demand's {self.last_stamp:.6f} s"
        self.answered = stamp  # in order: it answers the lock-step even when its value is rejected below
        if not math.isfinite(position):
            return f"demand {position!r} is not finite"
        if not self.lo <= position <= self.hi:
            return (f"demand {position:.6g} m is beyond the stroke [{self.lo:g}, {self.hi:g}] m "
                    f"(demand.stroke_min/max)")
        return None

    # -- deadlines ----------------------------------------------------------------------------------
    def state(self, now: float) -> str:
        """``waiting``, ``ok``, ``hold`` or ``safe`` at simulated time ``now``."""
        if self.last_arrival is None:
            return self.WAITING
        silent = now - self.last_arrival - 1e-9  # beyond float rounding of the step times
        if silent > self.safe_timeout:
            return self.SAFE
        if silent > self.timeout or self.lockstep_lost:
            return self.HOLD
        return self.OK

    # -- lock-step ----------------------------------------------------------------------------------
    def has_demand_for(self, t: float) -> bool:
        """demand.lockstep: the FCC has answered for the control step at ``t`` (or does not wait any more)."""
        return self.lockstep_lost or (self.answered is not None and self.answered >= t - 0.5e-9)

    def lockstep_missed(self, t: float) -> str:
        """demand.lockstep: no demand for the step at ``t`` within ``lockstep_timeout``: HOLD, stop waiting."""
        self.lockstep_lost = True
        self.lockstep_misses += 1
        return (f"lock-step: no demand for t = {t:.6f} s within demand.lockstep_timeout = {self.lockstep_timeout:g} s "
                f"(wall clock): holding {self.value:.6g} m and no longer waiting until the FCC catches up")

    def lockstep_resumed(self, t: float) -> bool:
        """demand.lockstep: after a miss, wait again once the FCC's answers reach the step at ``t``."""
        if self.lockstep_lost and self.answered is not None and self.answered >= t - 0.5e-9:
            self.lockstep_lost = False
            return True
        return False

    # -- the demand in use --------------------------------------------------------------------------
    def step(self, now: float) -> float:
        """Advance the demand in use to the control step at ``now`` and return it [m].

        Called once per control period: the rate limits act on the controller's simulated time.
        """
        # whole nanoseconds (the stamps' resolution): the same steps from stamps or from k * h
        dt = 0.0 if self._t_out is None else max(0, round((now - self._t_out) * 1e9)) * 1e-9
        self._since_step = []
        self._t_out = now
        st = self.state(now)
        if st == self.SAFE:
            target, rate = self.safe_position, self.safe_rate
            self._recovering = True
        else:
            target = self.value
            rate = self.safe_rate if self._recovering else self.max_rate
        step = rate * dt
        err = target - self.output
        if abs(err) <= step:
            self.output = target
            if st != self.SAFE:
                self._recovering = False
        else:
            self.output += math.copysign(step, err)
        return self.output

    def pop_events(self) -> list[tuple[str, str, str]]:
        """Sender events since the last call: ``(kind, severity, detail)``; severity INFO or DEGRADED."""
        out, self.events = self.events, []
        return out
