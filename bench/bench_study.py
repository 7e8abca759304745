"""Study throughput (cases/s): a plain loop in one process against Dask with 1 and 2 workers, side by side.

One case = one plant in one scenario under every controller of the study (the unit a Dask task runs).
The same Monte Carlo plants run in each configuration (seeded), in one session, so the ratios compare
like with like. The Dask cluster's start-up (worker processes, imports) is measured apart: the
throughput is the study's, and the last column includes the start-up, as a user's ``study run`` pays it.
Benchmark, not a test: it prints and asserts nothing about speed; it exits 1 when a configuration
gives other numbers than the plain loop.

    source scripts/env.sh && python bench/bench_study.py [--samples N] [--duration S]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from actuation_bringup.study import dask_client, make_cases, parse_spec, run_case, run_study

from benchargs import count, number


def spec(samples: int, duration: float):
    return parse_spec({"design": "monte_carlo", "scenarios": ["square"], "controllers": ["pid", "robust"],
                       "duration": duration, "seed": 5, "samples": samples,
                       "parameters": {"ha_leakage": {"keys": ["ha_plant.ha.cylinder.leakage"], "uniform": [0.9, 1.1]},
                                      "K_q": {"keys": ["ha_plant.ha.servo_valve.flow_gain"], "uniform": [0.9, 1.1]}}},
                      "bench_study")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=count(1), default=15, help="Monte Carlo plants (plus the nominal one)")
    ap.add_argument("--duration", type=number(0.01, 3600, " s"), default=2.0, help="simulated seconds per run")
    a = ap.parse_args()
    sp = spec(a.samples, a.duration)
    cases = make_cases(sp)
    n = len(cases) * len(sp.scenarios)
    results = {}
    t0 = time.perf_counter()
    loop = [r for c in cases for s in sp.scenarios for r in run_case(c, s, sp.variants, sp.duration)]
    results["plain loop, one process"] = (time.perf_counter() - t0, loop)
    startup = {}
    for workers in (1, 2):
        name = f"Dask LocalCluster, {workers} worker{'s' if workers > 1 else ''}"
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            with dask_client(workers=workers) as client:  # the cluster a user's `study run` gets
                client.run(lambda: __import__("actuation_bringup.monolithic"))  # workers import the models once
                startup[name] = time.perf_counter() - t0
                t0 = time.perf_counter()
                res = run_study(sp, Path(tmp) / "out", progress=False, client=client)
                results[name] = (time.perf_counter() - t0, res["rows"])
    ref = [{k: v for k, v in r.items() if k != "seconds"} for r in loop]
    base = results["plain loop, one process"][0]
    print(f"\nstudy throughput: {n} cases ({len(cases)} plants x {len(sp.scenarios)} scenario, "
          f"{len(sp.variants)} controllers each, {a.duration:g} s simulated)")
    print(f"{'configuration':32s} {'start-up [s]':>12s} {'study [s]':>9s} {'cases/s':>8s} {'vs loop':>8s}"
          f" {'incl. start-up':>14s}  same numbers")
    differ = []
    for name, (wall, rows) in results.items():
        same = [{k: v for k, v in r.items() if k != "seconds"} for r in rows] == ref
        if not same:
            differ.append(name)
        up = startup.get(name, 0.0)
        print(f"{name:32s} {up:12.2f} {wall:9.2f} {n / wall:8.2f} {base / wall:8.2f} {base / (wall + up):14.2f}"
              f"  {'yes' if same else 'NO'}")
    if differ:
        print(f"bench_study: ERROR: {', '.join(differ)} gave other numbers than the plain loop", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
