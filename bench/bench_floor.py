"""The transport floor of the lock-step and the distributed run's step broken down per hop and per process,
measured side by side in one session (issue 13, item 1).

Configurations, run in turn ``--repeats`` times (interleaved, so that a change of the machine's load hits all):

- **floor**: bench/floor_node.py, the same four processes, hops, topics, QoS, executor and message sizes as the
  distributed run without any physics (messages built once, restamped): the latency and CPU floor of rclpy +
  EventsExecutor + Fast DDS over UDP loopback on this machine, for two sequential hops per step (surface ->
  controller -> surface, with surface -> actuators -> surface beside them);
- **distributed**: the real run (``run_scenario``: square load, PID, no recorder);
- **distributed + recorder**: the same with the bag recorder.

Every process marks its steps (actuation_core.steptrace); the table gives, per configuration, the median of each
part of a step (hop1: the three states to the controller, its work, hop2: the command to the surface, its solve
and publication; beside them the trajectory to the actuators, their work, and how much later than the command
their maps went out), the mean step and the real-time factor it gives (h / mean step), each process's CPU per
step (all its threads) and the time it waits, and the ratios to the floor.
Not a test: the numbers depend on the machine and its load (printed with them).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from actuation_core.ros import loopback_env
from actuation_core.steptrace import ENV, PARTS, breakdown, load_traces
from actuation_bringup.runner import RunConfig, free_domain_id, run_scenario

HERE = Path(__file__).resolve().parent
ROLES = ("surface_plant", "ha_plant", "eha_plant", "sync_controller")
H = 1e-3


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def floor_run(steps: int, trace: Path) -> dict[str, float]:
    env = loopback_env(free_domain_id())
    env[ENV] = str(trace)
    procs = [subprocess.Popen([sys.executable, str(HERE / "floor_node.py"), role, str(steps)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for role in ROLES]
    deadline = time.monotonic() + 120 + steps * 0.05
    try:
        for p in procs:
            p.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    bad = [(r, p.returncode, p.stderr.read()[-500:]) for r, p in zip(ROLES, procs) if p.returncode != 0]
    if bad:
        raise SystemExit(f"bench_floor: floor processes failed: {bad}")
    return breakdown(load_traces(trace))


def distributed_run(duration: float, trace: Path, record: bool) -> dict[str, float]:
    os.environ[ENV] = str(trace)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            res = run_scenario(RunConfig(scenario="square", duration=duration, out_dir=Path(tmp), quiet=True,
                                         record=Path(tmp) / "bag" if record else None))
    finally:
        del os.environ[ENV]
    if not res.ok:
        raise SystemExit(f"bench_floor: the distributed run was not nominal: {res.message}")
    out = breakdown(load_traces(trace))
    out["master p99"] = res.step_time_p99
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run (steps of 1 ms)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-record", action="store_true", help="skip the run with the recorder")
    a = ap.parse_args(argv)
    configs = ["floor", "distributed"] + ([] if a.no_record else ["distributed + recorder"])
    got: dict[str, list[dict[str, float]]] = {c: [] for c in configs}
    loads = [load()]
    steps = round(a.duration / H)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.repeats):
            for c in configs:
                trace = Path(tmp) / f"{c.replace(' ', '_')}-{i}"
                got[c].append(floor_run(steps, trace) if c == "floor" else
                              distributed_run(a.duration, trace, c.endswith("recorder")))
                loads.append(load())
                print(f"bench_floor: {c} #{i + 1}: mean step {got[c][-1]['step mean'] * 1e3:.3f} ms ({loads[-1]})",
                      file=sys.stderr, flush=True)
    med = {c: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for c, runs in got.items()}
    print(f"\nlock-step exchange per step, median of {a.repeats} interleaved runs of {steps} steps (square load, PID; "
          f"the first 100 steps left out); {loads[0]} before, {loads[-1]} after")
    print(f"{'part [ms]':28s}" + "".join(f"{c:>24s}" for c in configs) + f"{'distributed / floor':>22s}")
    keys = list(PARTS) + sorted(k for k in med["distributed"] if k.startswith(("cpu ", "wait ")))
    for k in keys:
        row = f"{k:28s}" + "".join(f"{med[c].get(k, float('nan')) * 1e3:24.3f}" for c in configs)
        f = med["floor"].get(k)
        row += f"{med['distributed'][k] / f:22.2f}" if f else ""
        print(row)
    rtf = {c: H / med[c]["step mean"] for c in configs}
    print(f"{'real-time factor (h / mean step)':28s}" + "".join(f"{rtf[c]:24.3f}" for c in configs))
    print(f"\ndistributed RTF / floor RTF (same two hops): {rtf['distributed'] / rtf['floor']:.3f} "
          f"(issue 13 target >= 0.85)")
    if "distributed + recorder" in rtf:
        cost = 1 - rtf["distributed + recorder"] / rtf["distributed"]
        print(f"recorder's cost on the exchange: {cost * 100:.1f} % of the distributed RTF (target <= 20 %)")
    print(f"the floor's hops (hop1 + hop2, medians): {(med['floor']['hop1'] + med['floor']['hop2']) * 1e3:.3f} ms; "
          f"the distributed run's: {(med['distributed']['hop1'] + med['distributed']['hop2']) * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
