"""How faithfully ``play`` reproduces a bag's timing, measured from another process.

Used by the test (``tests/test_bags.py``: order, pace, median) and by the benchmark
(``bench/bench_bags.py``: the whole distribution, which depends on the machine).

:func:`timing_bag` writes a bag with three topics at irregular times; :func:`measure` replays it
with ``python -m bags.play`` to a ``python -m bags.probe`` subscriber (both their own processes,
both asking for SCHED_FIFO) and compares the DDS receive times (and the player's send times, the
publisher's source stamps) with the bag's times divided by the rate.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from actuation_core.ros import loopback_env

from .readiness import wait_line

__all__ = ["TOPICS", "ReplayTiming", "timing_bag", "measure"]

TOPICS = ("/clock", "/surface/state", "/ha/state")


def timing_bag(path: Path, n: int = 400, seed: int = 7) -> list[tuple[str, int, int]]:
    """Write a bag of ``n`` messages on :data:`TOPICS`, 0.6 to 6 ms apart; returns (topic, seq or -1, t_ns)."""
    from rclpy.serialization import serialize_message  # noqa: PLC0415

    from actuation_core.topics import by_name  # noqa: PLC0415
    from interfaces.msg import ActuatorState, SurfaceState  # noqa: PLC0415
    from rosgraph_msgs.msg import Clock  # noqa: PLC0415

    from .bagio import BagWriter  # noqa: PLC0415
    from .common import qos_to_dict, table_qos  # noqa: PLC0415
    from .msgdefs import full_definition, type_hash  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    w = BagWriter(path)
    chans = {}
    for name in TOPICS:
        t = by_name(name)
        chans[name] = w.add_topic(name, t.type, definition=full_definition(t.type), type_hash=type_hash(t.type),
                                  qos=[qos_to_dict(table_qos(t))])
    order = []
    t_ns = 0
    seq = {"/surface/state": 0, "/ha/state": 0}
    for i in range(n):
        t_ns += int(rng.uniform(0.6e6, 6e6))
        name = TOPICS[i % 3]
        sec, nsec = divmod(t_ns, 10**9)
        if name == "/clock":
            m = Clock()
            m.clock.sec, m.clock.nanosec = sec, nsec
            s = -1
        else:
            m = SurfaceState() if name == "/surface/state" else ActuatorState()
            m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
            m.seq = s = seq[name]
            seq[name] += 1
        w.write(chans[name], t_ns, serialize_message(m), time.time_ns(), max(s, 0))
        order.append((name, s, t_ns))
    w.close()
    return order


@dataclass(frozen=True)
class ReplayTiming:
    """One replay, deviations from the bag's relative timing (median-centred) [ms]."""

    rate: float
    messages: int
    in_order: bool
    median_ms: float   # of |receive deviation|
    p90_ms: float
    p99_ms: float
    max_ms: float
    send_max_ms: float  # of |send deviation| (the player's own stamps)
    pace: float         # receive time per bag time / rate (Theil-Sen slope; 1 is exact)

    def line(self) -> str:
        return (f"replay x{self.rate:g}: {self.messages} messages, {'in order' if self.in_order else 'OUT OF ORDER'}; "
                f"receive timing off by median {self.median_ms:.3f} ms, 90th percentile {self.p90_ms:.3f} ms, "
                f"99th {self.p99_ms:.3f} ms, max {self.max_ms:.3f} ms; pace {self.pace:.5f}; "
                f"send timing off by max {self.send_max_ms:.3f} ms")


def measure(bag: Path, expected: list[tuple[str, int, int]], rate: float, workdir: Path, domain: int,
            tag: str = "") -> ReplayTiming:
    """Replay ``bag`` (written by :func:`timing_bag`, which returned ``expected``) at ``rate``; measure it.

    Raises RuntimeError when a process fails or messages are missing.
    """
    from scipy.stats import theilslopes  # noqa: PLC0415

    py = sys.executable
    out = workdir / f"probe{tag}.json"
    log_path = workdir / f"probe{tag}.log"
    with open(log_path, "w") as log:
        env = loopback_env(domain)
        probe = subprocess.Popen([py, "-m", "bags.probe", "--topics", ",".join(TOPICS), "--count", str(len(expected)),
                                  "--timeout", "60", "--out", str(out), "--priority"], env=env, stdout=log,
                                 stderr=subprocess.STDOUT)
        try:
            wait_line(probe, log_path, "probe: ready")
            res = subprocess.run([py, "-m", "bags.play", str(bag), "--rate", str(rate), "--wait-subscribers", "1",
                                  "--delay", "0.5"], env=env, capture_output=True, text=True, timeout=120)
            if res.returncode != 0:
                raise RuntimeError(f"play failed ({res.returncode}): {res.stderr}")
            probe.wait(60)
        finally:
            if probe.poll() is None:
                probe.kill()
                probe.wait()
    rows = json.loads(out.read_text())["messages"]
    if len(rows) != len(expected):
        raise RuntimeError(f"the probe got {len(rows)} of {len(expected)} messages")
    rows.sort(key=lambda r: r[3])  # by DDS receive time
    got = [(r[0], -1 if r[2] is None else r[2]) for r in rows]
    want = [(name, s) for name, s, _ in expected]
    rx = np.array([r[3] for r in rows], dtype=float)
    tb = np.array([t for _, _, t in expected], dtype=float) / rate
    dev = (rx - rx[0]) - (tb - tb[0])
    a = np.abs(dev - np.median(dev)) / 1e6
    src = np.array([r[4] for r in rows], dtype=float)  # the player's send times, stamped by DDS
    sdev = (src - src[0]) - (tb - tb[0])
    # Theil-Sen, so that a few messages delayed by a stall do not tilt the pace
    pace = float(theilslopes(rx - rx[0], tb - tb[0])[0])
    return ReplayTiming(rate=rate, messages=len(rows), in_order=got == want, median_ms=float(np.median(a)),
                        p90_ms=float(np.percentile(a, 90)), p99_ms=float(np.percentile(a, 99)), max_ms=float(a.max()),
                        send_max_ms=float(np.max(np.abs(sdev - np.median(sdev)))) / 1e6, pace=pace)
