"""The verdict of a run or of a bag: ``nominal``, ``degraded``, ``invalid`` or ``failed``, with every reason.

No ROS imports: the runner (``actuation_bringup.runner``), the bag analysis (``bags.analyze``), the
documentation generator and the tests share it.

Verdicts, from the best to the worst (the worst reason wins):

``nominal``
    The run completed and nothing the user must know happened. Exit code 0.
``degraded``
    It completed, but something the user must know happened: a fault fired (injected or detected), a
    node was stood in for, it was stopped early, ... The numbers are those of a faulty run. Exit code 3.
``invalid``
    The physics or the record cannot be trusted: a non-finite value in the lock-step, traffic from
    outside the run, duplicate or missing lock-step samples, a bag shorter than the run. Exit code 4.
``failed``
    The run did not complete (a node that the run cannot do without died, the master reported failure,
    the start timed out, the runner was interrupted). Exit code 1, as before verdicts existed.

Exit code 2 stays what it is everywhere in the project: bad input or usage, refused before anything ran.

A :class:`Reason` has a level (``info`` leaves a run nominal), a kind (a stable key, listed with its
meaning in :data:`REASONS`), who found it and a one-line detail with the values and units.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Mapping

__all__ = ["NOMINAL", "DEGRADED", "INVALID", "FAILED", "VERDICTS", "LEVELS", "EXIT_CODES", "EXIT_USAGE",
           "Reason", "Verdict", "REASONS", "level_of_severity", "fault_reason", "fault_reasons", "worst", "combine"]

INFO = "info"
NOMINAL, DEGRADED, INVALID, FAILED = "nominal", "degraded", "invalid", "failed"
#: verdicts in order of gravity
VERDICTS = (NOMINAL, DEGRADED, INVALID, FAILED)
#: reason levels in order of gravity; a reason of level ``info`` leaves the verdict nominal
LEVELS = (INFO, DEGRADED, INVALID, FAILED)
#: process exit code of each verdict (runner and analyze)
EXIT_CODES = {NOMINAL: 0, FAILED: 1, DEGRADED: 3, INVALID: 4}
#: exit code of bad input or usage (nothing ran)
EXIT_USAGE = 2
#: what each verdict means (README and docs/interface.md are generated from this)
MEANING = {
    NOMINAL: "the run completed; nothing the user must know happened (informational reasons may be listed)",
    DEGRADED: "it completed, but something the user must know happened: a fault fired, a node was stood in "
              "for, the run was stopped early, a node failed at shutdown; the numbers are those of that run",
    INVALID: "the physics or the record cannot be trusted: a non-finite value, traffic from outside the run, "
             "missing, duplicate or out-of-sequence lock-step samples, a record shorter than the run",
    FAILED: "the run did not complete: a node the run cannot do without died, the master reported failure, "
            "the start timed out, or the runner was interrupted",
}

#: FaultEvent.severity (interfaces/msg/FaultEvent) -> reason level
_SEVERITY_LEVEL = {0: INFO, 1: DEGRADED, 2: INVALID}

#: kind -> (level, who finds it, meaning). Levels given as "a/b" depend on the case (see the meaning).
REASONS: dict[str, tuple[str, str, str]] = {
    "fault": ("severity", "runner, analyze",
              "a /faults event of the run, at the level of its severity (INFO, DEGRADED, INVALID); the detail "
              "names the node, the event kind, its target and time"),
    "node_lost": (DEGRADED, "runner",
                  "an actuator node (ha_plant, eha_plant) exited during the run and surface_plant stood in for it; "
                  "says whether it was a --kill that was asked for"),
    "node_failed": (FAILED, "runner", "a node the run cannot do without exited before the run finished"),
    "exit_at_shutdown": (DEGRADED, "runner", "a node exited with a non-zero code after the run finished"),
    "hung_at_exit": (INFO, "runner",
                     "a node's work ended cleanly but its shutdown (spin loop or DDS clean-up) hung: it left by its "
                     "own bound (exit code 4, or SIGALRM where the hang held the GIL) within the runner's grace; "
                     "the detail carries the stacks it printed. What it published is judged by the other checks "
                     "(the bag's seq gaps among them), so the hang alone does not taint the run"),
    "other_run": (INVALID, "runner, analyze",
                  "another run on the run's domain: the runner saw a /sim/status of another master's run (e.g. two "
                  "runs given one --domain-id), analyze lock-step messages of another run id than the run's (or of "
                  "several run ids in a bag without /run/verdict)"),
    "kill_not_done": (INFO, "runner", "a --kill was asked for at a time the run did not reach"),
    "stopped_early": (DEGRADED, "runner, analyze",
                      "the run ended before its duration (e.g. an outside /sim/stop): simulated time reached "
                      "against the duration asked for"),
    "sim_failed": (FAILED, "runner", "surface_plant reported STATE_FAILED; its message is the detail"),
    "unfinished": (FAILED, "analyze", "the bag's last /sim/status says the run was still running or had failed: "
                                      "the record is of a run that did not complete (e.g. the runner was killed)"),
    "status_lost": (FAILED, "runner", "no /sim/status of the run for 30 s of wall-clock time: its master is gone "
                                      "or cut off (the master publishes one every second)"),
    "not_started": (FAILED, "runner", "not every node was connected within --start-timeout"),
    "interrupted": (FAILED, "runner", "the runner got SIGINT, SIGTERM or SIGHUP and stopped every process"),
    "deadline_missed": (INFO, "runner",
                        "sync_controller counted an actuator's DDS deadline (0.25 s wall) missed (ControllerStatus "
                        "ha/eha_deadline_misses): the lock-step waited for it. Informational: with fast pacing "
                        "simulated time does not depend on the wall clock; with realtime pacing how far the run "
                        "fell behind the wall clock is judged by the lag policy (sim.max_lag, sim.on_lag: the "
                        "realtime_lag /faults event)"),
    "record_lost": (INVALID, "runner, analyze",
                    "the bag misses lock-step samples: seq gaps on a topic of the system's nodes (counted by the "
                    "recorder during the run; by analyze in the bag), or samples missing at the start"),
    "record_out_of_sequence": (INVALID, "runner, analyze",
                               "a lock-step topic's seq went backwards or repeated: a second publisher (another "
                               "run on the domain, a node that came back beside its stand-in) or a replayed bag"),
    "record_duplicate_stamps": (INVALID, "analyze", "two or more messages of one lock-step topic with one stamp"),
    "record_short": (INVALID, "runner, analyze",
                     "the record of a lock-step topic ends before the run did (its last seq against the run's last "
                     "step; analyze: against the furthest lock-step topic and the time the run reached)"),
    "record_unconfirmed": ("invalid/info", "runner",
                           "the recorder never reported what it recorded (invalid), or did not confirm within 5 s "
                           "that it recorded /run/verdict (info: analyze then judges the bag by its checks alone)"),
    "record_unmatched": (INFO, "runner",
                         "the recorder lost a publisher while the run went on (a node gone, or a match DDS dropped, "
                         "seen after a 12 s SIGSTOP of the recorder): why a topic's record ends short; the loss "
                         "itself is judged by record_short / record_lost"),
    "record_not_finalised": (INVALID, "runner",
                             "the recorder exited with an error or was killed, or (run --record-external) did not "
                             "answer /recorder/finish or confirm its bag closed: the bag is not finalised (recover "
                             "it with `recover`)"),
    "record_external": (INFO, "runner, analyze",
                        "seq irregularities on a topic of an outside publisher (/fcc/demand): an FCC need not "
                        "number its demands, so they are reported, not judged"),
    "standin_gap": (DEGRADED, "runner, analyze",
                    "the record lacks a lost actuator's last states, right before its stand-in's first (the process "
                    "died with them unsent): a consequence of the loss, which is itself degraded"),
    "standin_overlap": (INFO, "runner, analyze",
                        "the lost actuator's state of the takeover step is in the bag twice: its own (published as it "
                        "was lost, or by a stalled actuator when it resumed) and the stand-in's (the only repeat "
                        "tolerated on that topic)"),
    "non_finite": (INVALID, "analyze", "NaN or infinite values in the recorded states, commands or forces"),
    "run_verdict": ("verdict", "analyze",
                    "the verdict the runner recorded in the bag (/run/verdict), at its level"),
    "no_run_verdict": (INFO, "analyze",
                       "the bag holds no /run/verdict (e.g. `ros2 bag record`): the verdict comes from the bag's "
                       "checks alone"),
    "no_duration": (INFO, "analyze", "the bag says nothing about the run's duration (no /run/verdict, no "
                                     "/sim/status): the recorded duration cannot be checked"),
}


def level_of_severity(severity: int) -> str:
    """Reason level of a ``FaultEvent.severity`` (unknown values count as invalid: never silent)."""
    return _SEVERITY_LEVEL.get(int(severity), INVALID)


def fault_reason(source: str, kind: str, target: str, t: float, detail: str, severity: int | None) -> "Reason":
    """The reason of one ``/faults`` event; the runner and analyze word it alike, so that the same event
    found by both is listed once. ``severity`` None (a bag from before FaultEvent had one): degraded."""
    level = DEGRADED if severity is None else level_of_severity(severity)
    return Reason(level, "fault", f"{kind} ({target}) at t = {t:.3f} s: {detail}", source or "?")


def fault_reasons(events: Iterable[Mapping[str, Any]], run_id: int = 0) -> list["Reason"]:
    """The reasons of a run's ``/faults`` events, one per (source, kind, target) at its worst severity, worded
    by :func:`fault_reason` from the first such event, with how many there were (a node reports a rejection
    when it first happens, then its count at most once a second: one line, not one per report).

    ``events``: mappings with ``source, kind, target, t, detail, severity`` and ``run_id`` (0 or absent:
    unknown). Events of another run id than ``run_id`` (when it is known) are not this run's: one invalid
    reason per other run, with its event kinds ("traffic from outside the run")."""
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    other: dict[int, list[Mapping[str, Any]]] = {}
    for e in events:
        rid = int(e.get("run_id") or 0)
        if run_id and rid and rid != run_id:
            other.setdefault(rid, []).append(e)
        else:
            groups.setdefault((e["source"], e["kind"], e["target"]), []).append(e)
    out = []
    for evs in groups.values():
        first = evs[0]
        sev = [e.get("severity") for e in evs]
        worst_sev = None if all(s is None for s in sev) else max((s for s in sev if s is not None), key=lambda s: (
            LEVELS.index(level_of_severity(s))))
        detail = first["detail"] + (f" ({len(evs)} events of this kind, the last at t = {evs[-1]['t']:.3f} s)"
                                    if len(evs) > 1 else "")
        out.append(fault_reason(first["source"], first["kind"], first["target"], first["t"], detail, worst_sev))
    for rid, evs in other.items():
        kinds: dict[str, int] = {}
        for e in evs:
            kinds[f"{e['source']}: {e['kind']}"] = kinds.get(f"{e['source']}: {e['kind']}", 0) + 1
        out.append(Reason(INVALID, "fault", f"{len(evs)} /faults event(s) of another run (run id {rid:#x}, this run "
                          f"{run_id:#x}) from t = {evs[0]['t']:.3f} s: " + ", ".join(
                              f"{k} x{n}" for k, n in kinds.items()) + ": traffic from outside the run", "/faults"))
    return out


def worst(levels: Iterable[str]) -> str:
    """The verdict of a set of reason levels (``info`` and none: nominal)."""
    rank = max((LEVELS.index(lv) for lv in levels), default=0)
    return NOMINAL if rank == 0 else LEVELS[rank]


def combine(verdicts: Iterable[str]) -> str:
    """The worst of several verdicts (e.g. of the bags of one report); none: nominal."""
    return VERDICTS[max((VERDICTS.index(v) for v in verdicts), default=0)]


@dataclass(frozen=True)
class Reason:
    """One finding: ``level`` (info, degraded, invalid, failed), ``kind`` (a key of :data:`REASONS`),
    who found it (``source``) and a one-line ``detail`` with values and units."""

    level: str
    kind: str
    detail: str
    source: str = "runner"

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"reason level {self.level!r}; expected one of {', '.join(LEVELS)}")

    def line(self) -> str:
        return f"{self.level}: {self.kind}: {self.detail} [{self.source}]"


@dataclass
class Verdict:
    """The reasons found so far; :attr:`verdict` is the worst of their levels."""

    reasons: list[Reason] = field(default_factory=list)

    def add(self, level: str, kind: str, detail: str, source: str = "runner") -> Reason:
        r = Reason(level, kind, detail, source)
        if r not in self.reasons:
            self.reasons.append(r)
        return r

    def extend(self, reasons: Iterable[Reason]) -> None:
        for r in reasons:
            if r not in self.reasons:
                self.reasons.append(r)

    @property
    def verdict(self) -> str:
        return worst(r.level for r in self.reasons)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.verdict]

    def sorted_reasons(self) -> list[Reason]:
        """Worst first, then in the order found."""
        return sorted(self.reasons, key=lambda r: -LEVELS.index(r.level))  # stable: found order within a level

    def text(self, prefix: str = "") -> str:
        """``verdict: X`` and one line per reason, worst first."""
        lines = [f"{prefix}verdict: {self.verdict} (exit code {self.exit_code})"]
        lines += [f"{prefix}  - {r.line()}" for r in self.sorted_reasons()]
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "exit_code": self.exit_code,
                "reasons": [asdict(r) for r in self.sorted_reasons()]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Verdict":
        return cls([Reason(**r) for r in d.get("reasons", [])])
