"""The transport floor of the lock-step and the distributed run's step broken down per hop and per process,
measured side by side in one session (issue 13, item 1).

Configurations, run in turn ``--repeats`` times (interleaved, so that a change of the machine's load hits all):

- **floor**: bench/floor_node.py, the same four processes, hops, topics, QoS, executor and message sizes as the
  distributed run without any physics (messages built once, restamped): the latency and CPU floor of rclpy +
  EventsExecutor + Fast DDS over UDP loopback on this machine, for two sequential hops per step (surface ->
  controller -> surface, with surface -> actuators -> surface beside them);
- **distributed**: the real run (``run_scenario``: square load, PID, no recorder);
- **floor + recorder**: the floor with the project's bag recorder on every topic: what a recorder costs this
  transport, whatever the nodes compute (the floor of the recorder's cost and of realtime with the recorder);
- **distributed + recorder**: the same with the bag recorder.

Every process marks its steps (actuation_core.steptrace); the table gives, per configuration, the median of each
part of a step (hop1: the three states to the controller, its work, hop2: the command to the surface, its solve
and publication; beside them the trajectory to the actuators, their work, and how much later than the command
their maps went out), the mean step and the real-time factor it gives (h / mean step), each process's CPU per
step (all its threads; the recorder's too, marked per /surface/state it records) and the time it waits, their sum,
and the ratios to the floor.
Not a test: the numbers depend on the machine and its load (printed with them).
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from actuation_core.ros import loopback_env
from actuation_core.steptrace import ENV, PARTS, breakdown, load_traces
from actuation_bringup.runner import RunConfig, free_domain_id, resolve_executable, run_scenario

from benchargs import count, number

HERE = Path(__file__).resolve().parent
ROLES = ("surface_plant", "ha_plant", "eha_plant", "sync_controller")
H = 1e-3


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def floor_run(steps: int, trace: Path, record: bool) -> dict[str, float]:
    env = loopback_env(free_domain_id())
    env[ENV] = str(trace)
    recorder = None
    with tempfile.TemporaryDirectory() as bag_dir:
        if record:  # the project's recorder, as the runner starts it, on every topic of the floor
            recorder = subprocess.Popen([str(resolve_executable("bags", "recorder")), "--ros-args", "-p",
                                         f"output:={Path(bag_dir) / 'bag'}", "-p", "summary:=false"], env=env,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs = [subprocess.Popen([sys.executable, str(HERE / "floor_node.py"), role, str(steps), str(int(record))],
                                  env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for role in ROLES]
        deadline = time.monotonic() + 120 + steps * 0.05
        try:
            for p in procs:
                p.wait(timeout=max(1.0, deadline - time.monotonic()))
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
            if recorder is not None and recorder.poll() is None:
                recorder.send_signal(signal.SIGINT)  # finalise the bag
                try:
                    recorder.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    recorder.kill()
                    recorder.wait()
        bad = [(r, p.returncode, p.stderr.read()[-500:]) for r, p in zip(ROLES, procs) if p.returncode != 0]
        if recorder is not None and recorder.returncode != 0:
            bad.append(("recorder", recorder.returncode, recorder.stderr.read()[-500:]))
        if bad:
            raise SystemExit(f"bench_floor: floor processes failed: {bad}")
        out = breakdown(load_traces(trace))
        if record:
            summary = yaml.safe_load((Path(bag_dir) / "bag" / "recording_summary.yaml").read_text())
            out["recorded"] = float(summary["messages"])
            out["recorder lost"] = float(summary.get("messages_lost", 0))
    return out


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
    ap.add_argument("--duration", type=number(0.2, 3600, " s (the first 100 steps are left out)"), default=3.0,
                    help="simulated seconds per run (steps of 1 ms)")
    ap.add_argument("--repeats", type=count(1), default=3)
    ap.add_argument("--no-record", action="store_true", help="skip the run with the recorder")
    a = ap.parse_args(argv)
    configs = ["floor", "distributed"] + ([] if a.no_record else ["floor + recorder", "distributed + recorder"])
    got: dict[str, list[dict[str, float]]] = {c: [] for c in configs}
    loads = [load()]
    steps = round(a.duration / H)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.repeats):
            for c in configs:
                trace = Path(tmp) / f"{c.replace(' ', '_')}-{i}"
                rec = c.endswith("recorder")
                got[c].append(floor_run(steps, trace, rec) if c.startswith("floor") else
                              distributed_run(a.duration, trace, rec))
                loads.append(load())
                print(f"bench_floor: {c} #{i + 1}: mean step {got[c][-1]['step mean'] * 1e3:.3f} ms ({loads[-1]})",
                      file=sys.stderr, flush=True)
    med = {c: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for c, runs in got.items()}
    print(f"\nlock-step exchange per step, median of {a.repeats} interleaved runs of {steps} steps (square load, PID; "
          f"the first 100 steps left out); {loads[0]} before, {loads[-1]} after")
    print(f"{'part [ms]':28s}" + "".join(f"{c:>24s}" for c in configs) + f"{'distributed / floor':>22s}")
    cpu_keys = sorted({k for m in med.values() for k in m if k.startswith(("cpu ", "wait "))})
    for m in med.values():
        m["cpu sum"] = sum(v for k, v in m.items() if k.startswith("cpu "))
    for k in [*PARTS, *cpu_keys, "cpu sum"]:
        row = f"{k:28s}" + "".join(f"{med[c].get(k, float('nan')) * 1e3:24.3f}" for c in configs)
        f = med["floor"].get(k)
        row += f"{med['distributed'][k] / f:22.2f}" if f and k in med["distributed"] else ""
        print(row)
    rtf = {c: H / med[c]["step mean"] for c in configs}
    print(f"{'real-time factor (h / mean step)':28s}" + "".join(f"{rtf[c]:24.3f}" for c in configs))
    print(f"\ndistributed RTF / floor RTF (same two hops): {rtf['distributed'] / rtf['floor']:.3f} "
          f"(issue 13 target >= 0.85)")
    if "distributed + recorder" in rtf:
        cost = 1 - rtf["distributed + recorder"] / rtf["distributed"]
        floor_cost = 1 - rtf["floor + recorder"] / rtf["floor"]
        print(f"recorder's cost on the exchange: {cost * 100:.1f} % of the distributed RTF (target <= 20 %); on the "
              f"floor (the same recorder, topics and message sizes, no physics): {floor_cost * 100:.1f} %")
        fr, dr = med["floor + recorder"], med["distributed + recorder"]
        added_f, added_d = fr["cpu sum"] - med["floor"]["cpu sum"], dr["cpu sum"] - med["distributed"]["cpu sum"]
        print(f"CPU per step the recorder adds, all processes: floor {added_f * 1e3:.3f} ms (the recorder itself "
              f"{fr.get('cpu recorder', float('nan')) * 1e3:.3f}), distributed {added_d * 1e3:.3f} ms (itself "
              f"{dr.get('cpu recorder', float('nan')) * 1e3:.3f})")
        print(f"realtime at speed 1 with the recorder needs RTF >= 1: the floor with the recorder gives "
              f"{rtf['floor + recorder']:.3f}, the distributed run {rtf['distributed + recorder']:.3f}")
        lost = [r["recorder lost"] for r in got["floor + recorder"]]
        if any(lost):
            print(f"warning: the floor's recorder lost {lost} message(s) by seq gaps: its runs were not lossless")
    print(f"the floor's hops (hop1 + hop2, medians): {(med['floor']['hop1'] + med['floor']['hop2']) * 1e3:.3f} ms; "
          f"the distributed run's: {(med['distributed']['hop1'] + med['distributed']['hop2']) * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
