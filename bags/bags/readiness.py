"""For runners: is the recorder matched with every publisher of the topics it records?

The recorder publishes ``/recorder/status`` (std_msgs/String with JSON) whenever the number of
publishers matched by one of its subscriptions changes. A run must not start before every
publisher in the graph is matched by the recorder: with a late DDS match the first samples
beyond the history depth are never recorded (seen on a loaded 2-core machine: a 1.4 s gap at the
start of /ha/state).

    watcher = RecorderWatcher(node)             # subscribes to /recorder/status
    ...spin...
    ok, why = watcher.matched(node, topics)     # True when every publisher is matched
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Iterable

__all__ = ["RecorderWatcher", "STATUS_TOPIC", "matched_drops", "wait_line"]

STATUS_TOPIC = "/recorder/status"


def matched_drops(before: dict[str, Any] | None, after: dict[str, Any]) -> dict[str, tuple[int, int]]:
    """Topic -> (before, after) for every matched-publisher count that fell from ``before`` to ``after``
    (the recorder's ``matched_publishers``; what both the recorder and :class:`RecorderWatcher` report)."""
    before = before or {}
    return {n: (int(before[n]), int(k)) for n, k in sorted(after.items()) if int(k) < int(before.get(n, 0))}


class RecorderWatcher:
    """Keeps the latest recorder status; :meth:`matched` compares it with the graph.

    While :attr:`watching` is a callable (the runner sets it for the run's duration, returning the
    current simulated time), every drop of a matched-publisher count is kept in :attr:`drops` as
    ``(topic, before, after, t)``: the recorder lost a publisher mid-run (its node gone, or a match DDS
    dropped), so its record of that topic ends there.
    """

    def __init__(self, node: Any, topic: str = STATUS_TOPIC) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        self.status: dict[str, Any] | None = None
        self.watching: Any = None
        self.drops: list[tuple[str, int, int, float]] = []
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._sub = node.create_subscription(String, topic, self._on, qos)

    def _on(self, msg: Any) -> None:
        try:
            status = json.loads(msg.data)
        except ValueError:
            return
        if self.watching is not None:
            for name, (a, b) in matched_drops((self.status or {}).get("matched_publishers"),
                                              status.get("matched_publishers") or {}).items():
                self.drops.append((name, a, b, float(self.watching())))
        self.status = status

    def matched(self, node: Any, topics: Iterable[str]) -> tuple[bool, str]:
        """(True, "") when, for every topic, the recorder matched as many publishers as the graph
        shows (and at least one where the graph has one); else (False, what is missing)."""
        if self.status is None:
            return False, "no status from the recorder yet"
        m = self.status.get("matched_publishers", {})
        lacking = []
        for t in topics:
            want = node.count_publishers(t)
            have = int(m.get(t, 0))
            if have < want:
                lacking.append(f"{t} ({have}/{want})")
        if lacking:
            return False, "recorder not yet matched with the publishers of " + ", ".join(lacking)
        return True, ""


def wait_line(proc: Any, log: Path, text: str, timeout: float = 30.0) -> None:
    """Wait until ``text`` (e.g. ``recorder: ready``) appears in the log file of process ``proc``.

    Raises RuntimeError with the log when the process exits first or ``timeout`` seconds pass.
    """
    end = time.monotonic() + timeout
    while text not in log.read_text():
        if proc.poll() is not None:
            raise RuntimeError(f"process exited ({proc.returncode}) before '{text}':\n{log.read_text()}")
        if time.monotonic() > end:
            raise RuntimeError(f"no '{text}' after {timeout:g} s:\n{log.read_text()}")
        time.sleep(0.05)
