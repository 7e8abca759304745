"""Run integrity of the lock-step (no ROS imports): run ids, finiteness, rejections, foreign publishers.

Every run has a **run id** (64 bits), drawn by the simulation master (``surface_plant``) at every start
and carried in every lock-step message (``run_id`` field) and every ``/faults`` event. Its upper 32 bits
identify the master (random for each ``surface_plant`` process), the lower 32 bits the run (random at
every start). A node adopts the run id of the start of a run (``InterfaceTrajectory`` with nodes = 0,
or the first samples of a run, seq 0 at t = 0) and from then on accepts only that run's messages:

- a node in no run yet accepts any start (with ``run.master_id`` set, as the runner sets it on every node
  of a run: only a start of that master);
- a node in a run accepts the start of a new run only from the same master (a restart), so another run
  on the same domain, or a stray start message, cannot reset it;
- a start of the run it is already in is refused (a run starts once).

Within a run, each receiver accepts a message only for the step it is at (stamp and ``seq``), once,
with finite values; everything else is rejected, counted (:class:`Rejections`) and reported. The
nodes decide what "the step it is at" means; this module holds what they share.
"""
from __future__ import annotations

import math
import secrets
from dataclasses import dataclass, field
from typing import Container, Iterable, Mapping, Sequence

import numpy as np

from .params import Spec

__all__ = ["MASTER_SPEC", "RUN_SPECS", "MAX_MASTER", "FAULT_KINDS", "MAX_STEP", "MAX_NODES", "new_master_id", "new_run_id", "run_text", "refuse_start", "finite",
           "non_finite", "Rejections", "foreign_publishers", "UNKNOWN_NODE"]

#: the longest exchange step [s] and the most interface nodes per step a run may have (surface_plant's
#: exchange.step and exchange.nodes ranges); the actuators refuse trajectories beyond them
MAX_STEP = 0.1
MAX_NODES = 100

#: the node name the ROS graph shows for an endpoint whose node is not known yet (discovery in progress)
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"

_LOW = (1 << 32) - 1

#: what the nodes report on /faults: kind -> (severity, who reports it, meaning). The severity decides the run's
#: verdict (the worst over the run); docs/interface.md lists this table.
FAULT_KINDS: dict[str, tuple[str, str, str]] = {
    "rejected_message": ("INVALID", "any plant node",
                         "a message on a lock-step topic was rejected: another run's, not for the receiver's step "
                         "(stamp or seq), a duplicate, not finite or of the wrong layout; the first of each topic "
                         "and reason, then its count at most once a second"),
    "foreign_publisher": ("INVALID", "the topic's publisher",
                          "another publisher on a topic the node publishes (seen in the ROS graph): another run on "
                          "the domain, or a process injecting messages; once per endpoint and run"),
    "non_finite": ("INVALID", "the node whose maths gave it",
                   "a non-finite value in the node's own physics or control law: the run stops as FAILED"),
    "actuator_lost": ("DEGRADED", "surface_plant",
                      "an actuator's force map was later than sim.peer_timeout: the surface stands in for it"),
    "stood_in": ("DEGRADED", "the actuator",
                 "the actuator resumed and learned it was stood in for: silent until the next run"),
    "mode_change": ("DEGRADED or INFO", "sync_controller",
                    "active/passive switch after a lost actuator (DEGRADED), or an operator's mode change (INFO)"),
    "stopped_early": ("DEGRADED", "surface_plant", "the run was stopped by /sim/stop before its end"),
    "sensor_<kind>": ("DEGRADED", "sync_controller", "an injected sensor-path fault (fault.input.*) starts acting"),
    "<fault.kind>": ("DEGRADED", "ha_plant, eha_plant", "an injected plant fault (valve_jam, supply_loss, "
                                                        "torque_loss) starts"),
    "fault_detected": ("DEGRADED", "sync_controller",
                       "the fault monitor detected and isolated a plant fault (sync_controller.monitor); "
                       "the mode_change to active/passive follows"),
    "fcc_state": ("DEGRADED or INFO", "sync_controller",
                  "the FCC demand state changed: SAFE (DEGRADED), FCC_OK or HOLD (INFO)"),
    "fcc_lockstep": ("INFO", "sync_controller", "demand.lockstep: the FCC's demands came back in lock-step"),
    "fcc_lockstep_miss": ("DEGRADED", "sync_controller",
                          "demand.lockstep: the FCC's demand of a control step did not come in time"),
    "fcc_wrong_type": ("DEGRADED", "sync_controller", "a publisher of another message type on /fcc/demand"),
}


#: the largest master id (the upper 32 bits of a run id)
MAX_MASTER = (1 << 32) - 1
#: the master a node belongs to: every node of a run started by the runner gets the runner's (random) id, so
#: its nodes take runs only from their own master even when another run shares the domain
MASTER_SPEC = Spec("run.master_id", "-", "id of the simulation master whose runs this node takes (the upper 32 bits "
                   "of their run ids; surface_plant: its own id). 0: surface_plant draws a random one, the other "
                   "nodes take the first start they hear", kind=int, low=0, high=MAX_MASTER, default=0)
#: the parameters every node of the lock-step declares
RUN_SPECS = (MASTER_SPEC,)


def new_master_id() -> int:
    """A random non-zero 32-bit master id (one per ``surface_plant`` process)."""
    while True:
        m = secrets.randbits(32)
        if m:
            return m


def new_run_id(master: int, previous: int = 0) -> int:
    """A random run id of ``master``: non-zero lower half, different from ``previous``."""
    while True:
        r = (master << 32) | secrets.randbits(32)
        if r & _LOW and r != previous:
            return r


def run_text(run_id: int) -> str:
    """``run_id`` as people read it in logs and events: 16 hex digits."""
    return f"{run_id:016x}"


def refuse_start(current: int, new: int, past: Container[int] = (), master: int = 0) -> str | None:
    """Why a node in run ``current`` (0: none) must not adopt run ``new``, or ``None`` if it may.

    ``past``: the runs the node was in before (a run starts once; an old start replayed is refused).
    ``master``: the node's ``run.master_id`` (0: none given): a start of another master is refused.
    """
    if new == 0:
        return "a start without a run id (run_id = 0)"
    if master and new >> 32 != master:
        return (f"a start of run {run_text(new)} from master {new >> 32:08x}; this node takes runs of master "
                f"{master:08x} only (run.master_id): another run on this domain")
    if new == current or new in past:
        return f"a second start of run {run_text(new)}, which {'is running' if new == current else 'ran before'} " \
               f"(a run starts once)"
    if current and current >> 32 != new >> 32:
        return (f"a start of run {run_text(new)} from another master than run {run_text(current)}, which this "
                f"node is in (another run on this domain?)")
    return None


def finite(*values: float | Sequence[float]) -> bool:
    """True when every number (scalars, or sequences of them) is finite: one sum per sequence.

    A sum that overflows (values near 1e308) counts as not finite, which no physical value of the
    system comes near.
    """
    total = 0.0
    for v in values:
        if isinstance(v, float):
            total += v
        elif isinstance(v, np.ndarray):
            total += float(v.sum())
        else:
            total += sum(v)
    return math.isfinite(total)


def non_finite(named: Mapping[str, float | Sequence[float]]) -> str:
    """Name the first non-finite entry of ``named`` (``"offset[3] = nan"``), for the report of :func:`finite`."""
    for name, v in named.items():
        if isinstance(v, (int, float)):
            if not math.isfinite(v):
                return f"{name} = {float(v)!r}"
            continue
        for i, x in enumerate(v):
            if not math.isfinite(x):
                return f"{name}[{i}] = {float(x)!r}"
    return "a sum of " + ", ".join(named) + " beyond 1e308"


@dataclass
class Rejections:
    """Rejected messages of a node, per ``(topic, reason)``: counted, each reported when it first happens,
    then again at most every ``interval`` seconds (wall clock) while more come, with the count."""

    interval: float = 1.0
    counts: dict[tuple[str, str], int] = field(default_factory=dict)
    _reported: dict[tuple[str, str], tuple[float, int]] = field(default_factory=dict)

    def add(self, topic: str, reason: str, now: float) -> int:
        """Count one rejection; returns the count to report now, or 0 when this one need not be reported."""
        key = (topic, reason)
        n = self.counts[key] = self.counts.get(key, 0) + 1
        last = self._reported.get(key)
        if last is None or (now - last[0] >= self.interval and n > last[1]):
            self._reported[key] = (now, n)
            return n
        return 0

    def pending(self, now: float) -> list[tuple[str, str, int]]:
        """``(topic, reason, count)`` whose count grew since their last report ``interval`` ago or more."""
        out = []
        for key, n in self.counts.items():
            t, reported = self._reported[key]
            if n > reported and now - t >= self.interval:
                self._reported[key] = (now, n)
                out.append((*key, n))
        return out

    def total(self) -> int:
        return sum(self.counts.values())

    def summary(self) -> str:
        """``"/ha/interface_map: 3 (not finite); /actuators/command: 50 (ahead of the step)"``."""
        return "; ".join(f"{topic}: {n} ({reason})" for (topic, reason), n in sorted(self.counts.items()))

    def clear(self) -> None:
        self.counts.clear()
        self._reported.clear()


def foreign_publishers(endpoints: Iterable[tuple[str, str]], allowed: Sequence[str]) -> tuple[list[str], list[str]]:
    """Publishers of a topic that are not the ones the run expects.

    ``endpoints`` are ``(node name, endpoint id)`` of every publisher on the topic; ``allowed`` the nodes
    that may publish on it, one endpoint each (a second endpoint of an allowed node's name is foreign:
    another run's node, or an impostor). Returns the foreign endpoint ids, and the ids of endpoints whose
    node the graph does not know yet (discovery in progress: check them again later).
    """
    foreign: list[str] = []
    seen: dict[str, int] = {}
    unknown: list[str] = []
    for name, ident in endpoints:
        if name == UNKNOWN_NODE or not name:
            unknown.append(ident)
            continue
        seen[name] = seen.get(name, 0) + 1
        if name not in allowed or seen[name] > 1:
            foreign.append(ident)
    return foreign, unknown
