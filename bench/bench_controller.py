"""Per-control-step cost of the controllers and of the fault monitor (median and p99 microseconds), side by side.

Each controller is stepped on the samples of a monolithic square-load run (the inputs it would see
in the loop), so the cost includes the fuzzy inference at realistic operating points; the fault
monitor (which the Supervisor runs before the controller) on the same samples and commands.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from sync_controller.control import Limits, Measurement
from sync_controller.controllers import CONTROLLERS, controller_specs, make_controller
from eha_plant.model import motor_current
from sync_controller.monitor import Monitor
from actuation_bringup.monolithic import System, simulate
from actuation_core.params import validate
from sync_controller.control import LIMIT_SPECS, PID_SPECS


def main() -> int:
    system = System.from_file(None, "square")
    tr = simulate(system, "pid", duration=5.0)
    ms = [Measurement(t=tr["t"][k], demand=tr["demand"][k], ha_position=tr["ha_position"][k],
                      ha_velocity=tr["ha_velocity"][k], ha_pressure=tr["ha_pressure"][k], ha_force=tr["ha_force"][k],
                      eha_position=tr["eha_position"][k], eha_velocity=tr["eha_velocity"][k],
                      eha_pressure=tr["eha_pressure"][k], eha_force=tr["eha_force"][k],
                      surface_position=tr["surface_position"][k], surface_velocity=tr["surface_velocity"][k],
                      ha_applied_current=tr["ha_current"][k - 1] if k else 0.0,
                      eha_motor_speed=tr["eha_motor_speed"][k],
                      eha_motor_current=motor_current(system.eha, np.array([0, 0, 0, tr["eha_motor_speed"][k]]),
                                                      tr["eha_voltage"][k - 1] if k else 0.0))
          for k in range(tr["t"].size)]
    vals = validate(LIMIT_SPECS + PID_SPECS + controller_specs(), system.controller_values, "bench")
    rows = []
    variants = [(name, {}) for name in CONTROLLERS] + [("integrated_fuzzy", {"fuzzy.inference": "weighted_average"})]
    for name, extra in variants:
        v = dict(vals)
        v.update({k: x for k, x in extra.items() if k in v})
        ctrl = make_controller(name, 1e-3, v, Limits.from_values(v), ha=system.ha, eha=system.eha)
        costs = np.empty(4 * len(ms))
        i = 0
        for _ in range(4):
            ctrl.reset()
            for m in ms:
                t0 = time.perf_counter_ns()
                ctrl.step(m)
                costs[i] = time.perf_counter_ns() - t0
                i += 1
        label = name + (" (" + ", ".join(f"{k}={x}" for k, x in extra.items()) + ")" if extra else "")
        rows.append((label, np.median(costs) / 1e3, np.percentile(costs, 99) / 1e3))
    mon = Monitor(1e-3, vals, system.ha, system.eha)
    cmds = [make_controller("pid", 1e-3, vals, Limits.from_values(vals)).step(m) for m in ms]
    costs = np.empty(4 * len(ms))
    i = 0
    for _ in range(4):
        mon.reset()
        last = None
        for m, c in zip(ms, cmds):
            t0 = time.perf_counter_ns()
            mon.update(m, last, ("active", "active"))
            costs[i] = time.perf_counter_ns() - t0
            last = c
            i += 1
    rows.append(("fault monitor (Monitor.update, both actuators)", np.median(costs) / 1e3,
                 np.percentile(costs, 99) / 1e3))
    print(f"\nper-control-step cost, {len(ms) * 4} steps each (us)")
    print(f"{'controller':55s} {'median':>8s} {'p99':>8s} {'median / PID':>13s}")
    for label, med, p99 in rows:
        print(f"{label:55s} {med:8.1f} {p99:8.1f} {med / rows[0][1]:13.1f}")
    print("budget at 1 kHz: 1000 us per step; the exchange itself takes about 700-1000 us (bench_rtf)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
