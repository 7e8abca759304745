"""monitor_thresholds: the fault monitor's thresholds from healthy runs, checked on every plant fault.

    monitor_thresholds [--plants 200] [--spread 0.1] [--seed 1] [--workers 1] [--output-dir DIR]

1. **Nominal runs**: every scenario under every controller on the nominal plant (monolithic
   reference, monitor observing only). The absolute part of each residual's threshold is
   ``ABS_MARGIN`` times the largest windowed residual seen there (at least the residual's
   resolution floor, :data:`FLOORS`).
2. **Monte Carlo**: ``--plants`` plants whose every physical parameter (HA, EHA, surface) is drawn
   uniformly within +-``--spread`` of Table 5 (seeded), the controller and the monitor keeping the
   nominal model; each plant runs one scenario under one controller, in turn. The relative part is
   ``REL_MARGIN`` times the largest ``(|residual| - absolute) / scale`` seen there.
3. **Check**: the thresholds replayed on every healthy run (false alarms: must be 0), then every
   plant fault (valve jam, supply loss, torque loss) injected at several times in every scenario
   under every controller, with the monitor acting: detection time, isolation, A/P reached, and the
   force fighting after the switch against the load the active actuator carries.

Writes ``thresholds.yaml`` (a ``sync_controller`` parameter section: ``run --params`` or
``--set``), ``report.md`` and ``report.json`` into DIR. Exit status 0 when there was no false
alarm, 1 otherwise (the report says where).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields, replace
from functools import lru_cache
from datetime import datetime
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from actuation_core.cylinder import Cylinder
from sync_controller.controllers import CONTROLLERS
from sync_controller.monitor import MONITOR_SPECS, RESIDUALS, _Check
from sync_controller.scenarios import SCENARIOS

__all__ = ["perturbed", "healthy_run", "derive", "replay", "fault_run", "main", "FLOORS", "FAULT_CASES"]

#: the smallest absolute threshold of each residual: its measurement resolution [A]
FLOORS = {"ha_flow": 1e-4, "ha_valve": 5e-4, "eha_torque": 0.5}
ABS_MARGIN = 3.0
REL_MARGIN = 1.5
#: plant faults checked: (node, fault.kind), each at FAULT_TIMES
FAULT_CASES = (("ha_plant", "valve_jam"), ("ha_plant", "supply_loss"), ("eha_plant", "torque_loss"))
FAULT_TIMES = (1.5, 2.0, 2.5)
#: the target: detected within this long after the fault [s]
DETECTION_BOUND = 0.05


def _perturb(p: Any, rng: np.random.Generator, spread: float) -> Any:
    """A copy of the parameter dataclass ``p`` with every float drawn within +-spread of its value."""
    change = {}
    for f in fields(p):
        v = getattr(p, f.name)
        if isinstance(v, Cylinder):
            change[f.name] = _perturb(v, rng, spread)
        elif isinstance(v, float) and f.name != "B_bypass":   # the passive mode's orifice is not the plant's
            change[f.name] = v * (1.0 + rng.uniform(-spread, spread))
    return replace(p, **change)


def perturbed(system: Any, seed: Sequence[int], spread: float) -> Any:
    """``system`` with the plant (HA, EHA, surface) perturbed; the controller keeps its nominal models."""
    rng = np.random.default_rng(list(seed))
    nominal = system.controller_models()
    return replace(system, ha=_perturb(system.ha, rng, spread), eha=_perturb(system.eha, rng, spread),
                   surface=_perturb(system.surface, rng, spread), controller_ha=nominal["ha"],
                   controller_eha=nominal["eha"])


def _system(scenario: str, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Any:
    from sync_controller.monolithic import System  # noqa: PLC0415

    over = {k: dict(v) for k, v in (overrides or {}).items()}
    return System.from_file(None, scenario, overrides=over)


def _simulate(system: Any, controller: str, duration: float) -> tuple[Any, dict[str, np.ndarray]]:
    """Monolithic run; returns the trace and the monitor's history (raw residuals and scales per step)."""
    from sync_controller.monolithic import simulate  # noqa: PLC0415

    seen = []
    tr = simulate(system, controller, duration=duration, observe=lambda sup: seen.append(sup.monitor) or
                  sup.monitor.record())
    return tr, {k: np.asarray(v, dtype=float) for k, v in seen[0].history.items()}


def healthy_run(job: tuple[str, str, str, Sequence[int] | None, float, float]) -> dict[str, Any]:
    """One healthy run with the monitor observing: ``(label, scenario, controller, seed or None, spread, duration)``."""
    label, scenario, controller, seed, spread, duration = job
    system = _system(scenario, {"sync_controller": {"monitor.enabled": False}})
    if seed is not None:
        system = perturbed(system, seed, spread)
    _, hist = _simulate(system, controller, duration)
    return {"label": label, "scenario": scenario, "controller": controller, "seed": seed, "history": hist}


def derive(nominal: Iterable[Mapping[str, Any]], monte_carlo: Iterable[Mapping[str, Any]], window: int
           ) -> dict[str, dict[str, float]]:
    """Thresholds ``{residual: {"absolute", "relative", "nominal_max", "mc_ratio_max"}}`` from the two sets of runs."""
    nominal, monte_carlo = list(nominal), list(monte_carlo)
    out = {}
    for key in RESIDUALS:
        nmax = 0.0
        for run in nominal:
            r, _ = _windowed(run["history"], key, window)
            nmax = max(nmax, float(np.nanmax(np.abs(r), initial=0.0)))
        absolute = max(FLOORS[key], ABS_MARGIN * nmax)
        ratio = 0.0
        for run in nominal + monte_carlo:
            r, s = _windowed(run["history"], key, window)
            ok = np.isfinite(r) & (s > 0)
            if ok.any():
                ratio = max(ratio, float(np.max((np.abs(r[ok]) - absolute) / s[ok])))
        out[key] = {"absolute": absolute, "relative": REL_MARGIN * max(ratio, 0.0), "nominal_max": nmax,
                    "mc_ratio_max": max(ratio, 0.0)}
    return out


def _windowed(hist: Mapping[str, np.ndarray], key: str, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Windowed means of the raw residual and scale, restarting after every gap (as the monitor does)."""
    r, s = hist[key], hist[key + ".scale"]
    mr, ms = np.full(r.size, np.nan), np.full(r.size, np.nan)
    start = 0
    for i in range(r.size):
        if not np.isfinite(r[i]):
            start = i + 1
            continue
        lo = max(start, i - window + 1)
        mr[i], ms[i] = r[lo:i + 1].mean(), s[lo:i + 1].mean()
    return mr, ms


def replay(hist: Mapping[str, np.ndarray], thresholds: Mapping[str, Mapping[str, float]], window: int,
           persistence: int) -> list[tuple[str, float]]:
    """Detections ``(residual, t)`` the monitor would make on a recorded history with ``thresholds``."""
    out = []
    t = hist["t"]
    for key in RESIDUALS:
        c = _Check(thresholds[key]["absolute"], thresholds[key]["relative"], window, persistence)
        for ti, r, s in zip(t, hist[key], hist[key + ".scale"]):
            if not math.isfinite(r):
                c.reset()
                continue
            if c.update(ti, r, s)[0]:
                out.append((key, float(ti)))
                break
    return out


def fault_run(job: tuple[str, str, str, str, float, Mapping[str, Any], float]) -> dict[str, Any]:
    """One faulty run with the monitor acting: ``(scenario, controller, node, kind, time, monitor values, duration)``."""
    scenario, controller, node, kind, tf, values, duration = job
    system = _system(scenario, {node: {"fault.kind": kind, "fault.time": tf}, "sync_controller": dict(values)})
    tr, _ = _simulate(system, controller, duration)
    who = node.split("_")[0]
    other = "eha" if who == "ha" else "ha"
    row: dict[str, Any] = {"scenario": scenario, "controller": controller, "fault": kind, "actuator": who,
                           "fault_time": tf}
    det = [d for d in tr.detections if d.t >= tf - 1e-9]
    false = [d for d in tr.detections if d.t < tf - 1e-9]
    row["false_before_fault"] = len(false)
    if det:
        d = det[0]
        row.update(detected=True, detection_time=d.t, latency=d.t - tf, isolated=d.actuator == who,
                   residual=d.residual, first_exceeded=d.first)
        switched = [t for t, mode in tr.modes if mode == f"{other}_active" and t >= tf - 1e-9]
        row["ap_reached"] = bool(switched)
        if switched:
            t = tr["t"]
            after = t > switched[0] + 1e-3 + 1e-9     # the mode acts from the next step
            ef = np.abs(tr["force_fighting"][after])
            active = np.abs(tr[f"{other}_force"][after])
            row["ef_after_max"] = float(ef.max())
            row["active_load_max"] = float(active.max())
            row["ef_over_active_load"] = float(ef.max() / active.max()) if active.max() > 0 else math.inf
    else:
        row.update(detected=False, detection_time=None, latency=None, isolated=False, ap_reached=False)
        # what the jam did meanwhile: a command that never leaves the stuck opening makes it harmless
        u = tr["ha_current" if who == "ha" else "eha_voltage"][int(round(tf * 1000)) - 1:-1]
        row["max_command_change"] = float(np.max(np.abs(u - u[0]), initial=0.0))   # from the command at the fault
    row["ef_max_after_fault"] = float(np.max(np.abs(tr["force_fighting"][tr["t"] >= tf])))
    # what the fault did before it was found, against the healthy run over the same stretch
    t = tr["t"]
    until = (t >= tf) & (t <= (row["detection_time"] if det else t[-1]) + 1e-9)
    healthy = _healthy(scenario, controller, duration)
    row["ef_until_detection"] = float(np.max(np.abs(tr["force_fighting"][until])))
    row["ef_healthy_same_stretch"] = float(np.max(np.abs(healthy["force_fighting"][until])))
    return row


@lru_cache(maxsize=16)
def _healthy(scenario: str, controller: str, duration: float) -> Any:
    return _simulate(_system(scenario), controller, duration)[0]


def _map(fn, jobs: list, workers: int, what: str) -> list:
    out = []
    t0 = time.monotonic()
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            for i, r in enumerate(pool.map(fn, jobs), 1):
                out.append(r)
                _progress(what, i, len(jobs), t0)
    else:
        for i, job in enumerate(jobs, 1):
            out.append(fn(job))
            _progress(what, i, len(jobs), t0)
    return out


def _progress(what: str, i: int, n: int, t0: float) -> None:
    if i == n or i % max(1, n // 20) == 0:
        el = time.monotonic() - t0
        print(f"monitor_thresholds: {what}: {i}/{n} ({el:.0f} s, {el / i * (n - i):.0f} s left)", file=sys.stderr,
              flush=True)


def _yaml(thr: Mapping[str, Mapping[str, float]], window: int, persistence: int, header: str) -> str:
    lines = [f"# {line}" for line in header.splitlines()] + ["sync_controller:", "  ros__parameters:", "    monitor:",
                                                            "      enabled: true", f"      window: {window}",
                                                            f"      persistence: {persistence}"]
    for key, v in thr.items():
        lines += [f"      {key}:", f"        absolute: {v['absolute']:.6e}", f"        relative: {v['relative']:.6f}"]
    return "\n".join(lines) + "\n"


def report(thr: Mapping[str, Mapping[str, float]], false_alarms: list, n_nominal: int, n_mc: int, spread: float,
           faults: list[dict[str, Any]], seconds: float) -> str:
    lines = ["# Fault monitor: thresholds from healthy runs, and the plant faults", ""]
    if n_nominal == 0:
        lines += ["Thresholds: the monitor's defaults (`--faults-only`: no derivation): "
                  + ", ".join(f"{k} {v['absolute']:.3g} {RESIDUALS[k][1]} + {v['relative']:.3g} x scale"
                              for k, v in thr.items()) + f"; {seconds:.0f} s.", ""]
    else:
        lines += [f"{n_nominal} nominal runs (every scenario under every controller) and a Monte Carlo of {n_mc} plants "
                  f"(every physical parameter within +-{100 * spread:g} %, the controller and the monitor on the nominal "
                  f"model), monolithic reference, {seconds:.0f} s.", "",
                  "| residual | unit | largest nominal | absolute threshold | largest (r - abs)/scale, Monte Carlo | "
                  "relative threshold |", "|---|---|---:|---:|---:|---:|"]
        for key, v in thr.items():
            lines.append(f"| {key} | {RESIDUALS[key][1]} | {v['nominal_max']:.3g} | {v['absolute']:.3g} | "
                         f"{v['mc_ratio_max']:.3g} | {v['relative']:.3g} |")
        lines += ["", f"Absolute: {ABS_MARGIN:g} x the largest nominal residual, at least the floor "
                  f"({', '.join(f'{k} {v:g}' for k, v in FLOORS.items())}); relative: {REL_MARGIN:g} x the largest "
                  "ratio.", "", f"**False alarms** with these thresholds on the {n_nominal + n_mc} healthy runs: "
                  f"{len(false_alarms)}" + (": " + ", ".join(false_alarms) if false_alarms else "") + ".", ""]
    if faults:
        lines += ["## Plant faults (monitor acting)", "",
                  "| scenario | controller | fault at (s) | detected after (ms) | max \\|e_f\\| until then (N) | healthy "
                  "run, same stretch (N) | isolated | A/P | max \\|e_f\\| after the switch (N) | max load of the active "
                  "actuator (N) | ratio |", "|---|---|---|---:|---:|---:|---|---|---:|---:|---:|"]
        for f in faults:
            unit = "mA" if f["actuator"] == "ha" else "mV"
            lat = f"{f['latency'] * 1e3:.0f}" if f["detected"] else "not detected" + (
                f" (the command stayed within {f['max_command_change'] * 1e3:.2g} {unit} of its value at the fault)"
                if "max_command_change" in f else "")
            lines.append(f"| {f['scenario']} | {f['controller']} | {f['fault']} {f['fault_time']:g} | {lat} | "
                         f"{f['ef_until_detection']:.0f} | {f['ef_healthy_same_stretch']:.0f} | "
                         f"{'yes' if f['isolated'] else 'no'} | {'yes' if f['ap_reached'] else 'no'} | "
                         f"{f.get('ef_after_max', float('nan')):.0f} | {f.get('active_load_max', float('nan')):.0f} | "
                         f"{f.get('ef_over_active_load', float('nan')):.3f} |")
        det = [f for f in faults if f["detected"]]
        lines += ["", f"Detected: {len(det)} of {len(faults)}; within {DETECTION_BOUND * 1e3:g} ms: "
                  f"{sum(f['latency'] <= DETECTION_BOUND for f in det)}; isolated correctly: "
                  f"{sum(f['isolated'] for f in det)}; false detections before the fault: "
                  f"{sum(f['false_before_fault'] for f in faults)}.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="monitor_thresholds", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plants", type=int, default=200, help="Monte Carlo plants (default 200)")
    ap.add_argument("--spread", type=float, default=0.1, help="relative spread of every plant parameter (0.1)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the Monte Carlo (default 1)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run (default 5)")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--no-faults", action="store_true", help="skip the plant-fault check")
    ap.add_argument("--faults-only", action="store_true",
                    help="only the plant-fault check, with the monitor's default thresholds (no derivation)")
    ap.add_argument("--output-dir", "-o", type=Path, help="default: monitor_thresholds_<time>")
    a = ap.parse_args(argv)
    if a.faults_only and a.no_faults:
        print("monitor_thresholds: --faults-only and --no-faults exclude each other", file=sys.stderr)
        return 2
    if a.plants < 0 or not (0.0 <= a.spread < 1.0) or a.workers < 1 or a.duration <= 0:
        print("monitor_thresholds: --plants >= 0, --spread in [0, 1), --workers >= 1, --duration > 0", file=sys.stderr)
        return 2
    out = a.output_dir or Path(f"monitor_thresholds_{datetime.now():%Y%m%d-%H%M%S}")
    if out.exists():
        print(f"monitor_thresholds: {out} already exists", file=sys.stderr)
        return 2
    defaults = {s.name: s.default for s in MONITOR_SPECS}
    window, persistence = defaults["monitor.window"], defaults["monitor.persistence"]
    t0 = time.monotonic()
    combos = [(s, c) for s in SCENARIOS for c in CONTROLLERS]
    if a.faults_only:
        nominal, mc, false_alarms = [], [], []
        thr = {k: {"absolute": defaults[f"monitor.{k}.absolute"], "relative": defaults[f"monitor.{k}.relative"],
                   "nominal_max": math.nan, "mc_ratio_max": math.nan} for k in RESIDUALS}
    else:
        nominal = _map(healthy_run, [(f"{s}/{c}", s, c, None, 0.0, a.duration) for s, c in combos], a.workers,
                       "nominal runs")
        mc_jobs = [(f"plant {i} {combos[i % len(combos)][0]}/{combos[i % len(combos)][1]}", *combos[i % len(combos)],
                    (a.seed, i), a.spread, a.duration) for i in range(a.plants)]
        mc = _map(healthy_run, mc_jobs, a.workers, "Monte Carlo")
        thr = derive(nominal, mc, window)
        false_alarms = [f"{run['label']}: {key} at {t:.3f} s" for run in nominal + mc
                        for key, t in replay(run["history"], thr, window, persistence)]
    values = {"monitor.enabled": True}
    for key, v in thr.items():
        values[f"monitor.{key}.absolute"], values[f"monitor.{key}.relative"] = v["absolute"], v["relative"]
    faults = [] if a.no_faults else _map(
        fault_run, [(s, c, node, kind, tf, values, a.duration) for s in SCENARIOS for c in CONTROLLERS
                    for node, kind in FAULT_CASES for tf in FAULT_TIMES], a.workers, "plant faults")
    seconds = time.monotonic() - t0
    out.mkdir(parents=True)
    header = (f"Fault monitor thresholds derived by monitor_thresholds on {datetime.now():%Y-%m-%d %H:%M} from "
              f"{len(nominal)} nominal runs and\n{len(mc)} plants within +-{100 * a.spread:g} % (seed {a.seed}); "
              f"false alarms on them: {len(false_alarms)}.")
    (out / "thresholds.yaml").write_text(_yaml(thr, window, persistence, header))
    md = report(thr, false_alarms, len(nominal), len(mc), a.spread, faults, seconds)
    (out / "report.md").write_text(md)
    (out / "report.json").write_text(json.dumps({"thresholds": thr, "false_alarms": false_alarms, "faults": faults,
                                                 "plants": a.plants, "spread": a.spread, "seed": a.seed,
                                                 "window": window, "persistence": persistence}, indent=2))
    print(md)
    print(f"monitor_thresholds: wrote {out}/thresholds.yaml, report.md, report.json", file=sys.stderr)
    return 1 if false_alarms else 0


if __name__ == "__main__":
    sys.exit(main())
