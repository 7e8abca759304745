"""Real-time factor of the distributed run next to the monolithic run, measured in one session.

Prints simulated seconds per wall-clock second for:
- the monolithic reference (exact matrix exponential, one process),
- the nodes' coupling code in one process (no DDS),
- the distributed run (every node its own process, lock-step over DDS), without and with the recorder,
and their ratios. Not a test: numbers depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from actuation_bringup.monolithic import System, simulate
from actuation_bringup.runner import RunConfig, run_scenario

from benchargs import count, number


def monolithic_rtf(coupling: str, duration: float, repeats: int) -> float:
    system = System.from_file(None, "square")
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(system, "pid", duration=duration, coupling=coupling)
        rates.append(duration / (time.perf_counter() - t0))
    return statistics.median(rates)


def distributed_rtf(duration: float, repeats: int, record: bool, executor: str = "events") -> float:
    import os

    os.environ["ACTUATION_EXECUTOR"] = executor
    rates = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            cfg = RunConfig(scenario="square", duration=duration, out_dir=Path(tmp), quiet=True,
                            record=Path(tmp) / f"bag{i}" if record else None)
            res = run_scenario(cfg)
            if not res.ok:
                raise SystemExit(f"bench: distributed run failed: {res.message}")
            rates.append(res.real_time_factor)
    return statistics.median(rates)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=number(0.01, 3600, " s"), default=5.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=count(1), default=3)
    ap.add_argument("--no-record", action="store_true", help="skip the run with the recorder")
    a = ap.parse_args(argv)
    rows = []
    rows.append(("monolithic, exact (matrix exponential)", monolithic_rtf("exact", a.duration, a.repeats)))
    rows.append(("monolithic, nodes' interface coupling", monolithic_rtf("interface", a.duration, a.repeats)))
    rows.append(("distributed, 4 processes, EventsExecutor", distributed_rtf(a.duration, a.repeats, False)))
    rows.append(("distributed, 4 processes, SingleThreadedExecutor",
                 distributed_rtf(a.duration, a.repeats, False, "single")))
    if not a.no_record:
        rows.append(("distributed + recorder", distributed_rtf(a.duration, a.repeats, True)))
    base = rows[0][1]
    print(f"\nreal-time factor (simulated s / wall s), median of {a.repeats}, {a.duration:g} s square-load runs, PID")
    print(f"{'configuration':52s} {'RTF':>8s} {'vs monolithic':>14s}")
    for name, rtf in rows:
        print(f"{name:52s} {rtf:8.2f} {rtf / base:14.4f}")
    dist = rows[2][1]
    print(f"\ndistributed / monolithic exact: {dist / base:.4f}; distributed {'meets' if dist >= 1 else 'misses'} "
          f"real time (RTF >= 1)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
