"""monitor_thresholds: the fault monitor's thresholds from healthy runs, their false-alarm rate on fresh
plants, and every plant fault; every run is a case of a study (:mod:`actuation_bringup.study`, on Dask).

    monitor_thresholds -o DIR [--study FILE] [--plants 200] [--seed 1] [--validation-plants N]
                       [--validation-seed S] [--scenarios S...] [--controllers C...] [--duration T]
                       [--workers 2 | --scheduler ADDRESS] [--no-faults | --faults-only] [--resume]

The study file (default ``actuation_bringup/config/study_monitor.yaml``) gives the scenarios, the
controllers, the duration and the plant parameters drawn (every physical parameter of the HA, the EHA
and the surface, uniform within +-10 %); the controller and the monitor keep the nominal model. Four
stages, each a study in its own folder of DIR:

1. ``nominal``: every scenario under every controller on the nominal plant, the monitor observing
   (``monitor.enabled: false``). The absolute part of each threshold is ``ABS_MARGIN`` times the
   largest windowed residual, at least the residual's floor (:data:`FLOORS`).
2. ``derivation``: ``--plants`` plants drawn from ``--seed`` (and the nominal one), the monitor
   observing with those absolute parts. The relative part is ``REL_MARGIN`` times the largest
   ``(|windowed residual| - absolute) / windowed scale``. No run of this stage can exceed the
   thresholds (they are made from it): it is no test of them.
3. ``validation``: ``--validation-plants`` fresh plants (``--validation-seed``) and the nominal one,
   the monitor acting with the derived thresholds: every detection is a false alarm. The report
   gives the false-alarm rate per run with its exact (Clopper-Pearson) one-sided 95 % upper bound.
4. ``faults``: every plant fault (:data:`FAULT_CASES`) at each of :data:`FAULT_TIMES` in every
   scenario under every controller, the monitor acting: detection latency, isolation, A/P, and the
   force fighting until the detection (against the healthy run) and after the switch (against the
   load the active actuator carries).

Writes ``thresholds.yaml`` (a ``sync_controller`` parameter section: ``run --params`` or ``--set``),
``report.md`` and ``report.json`` into DIR. Exit status 0 when there was no false alarm, 1 otherwise
(the report says where), 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from actuation_core.params import ParameterError, load_section, validate
from actuation_core.plant_fault import PlantFault
from actuation_bringup.fcc_profile import config_file
from sync_controller.monitor import MONITOR_SPECS, RESIDUALS

__all__ = ["monitor_row", "derive", "false_alarms", "upper_bound", "main", "FLOORS", "FAULT_CASES", "FAULT_TIMES"]

#: the smallest absolute threshold of each residual: its measurement resolution [A]
FLOORS = {"ha_flow": 1e-4, "ha_valve": 5e-4, "eha_torque": 0.5}
ABS_MARGIN = 3.0
REL_MARGIN = 1.5
#: plant faults checked: (node, fault.kind), each at FAULT_TIMES
FAULT_CASES = (("ha_plant", "valve_jam"), ("ha_plant", "supply_loss"), ("eha_plant", "torque_loss"))
FAULT_TIMES = (1.5, 2.0, 2.5)
#: the target: detected within this long after the fault [s]
DETECTION_BOUND = 0.05


# -- what one run tells about the monitor (a study row's monitor columns) --------------------------

def monitor_row(tr: Any, monitor: Any, system: Any, controller: str, duration: float) -> dict[str, Any]:
    """The monitor's columns of a study row for the monolithic run ``tr`` of ``system``.

    ``monitor``: the run's :class:`sync_controller.monitor.Monitor` with its history recorded (None:
    no monitor). Columns: ``monitor_detections`` and the first detection (time, actuator, residual),
    ``mode_final`` and ``mode_switch_time``; per residual ``<r>_peak`` (largest windowed residual),
    ``<r>_margin`` (largest windowed residual over its threshold: 1 is the threshold) and ``<r>_ratio``
    (largest ``(|windowed residual| - absolute) / windowed scale``); with a plant fault in ``system``:
    its time and actuator, detections before it, the detection latency, isolation, whether A/P was
    reached, the force fighting from the fault to the detection and in the healthy run over the same
    stretch (one more run, up to the detection), and after the switch against the active actuator's load.
    """
    dets = list(tr.detections)
    first = dets[0] if dets else None
    row: dict[str, Any] = {
        "monitor_detections": len(dets), "detection_time": first.t if first else None,
        "detection_actuator": first.actuator if first else None, "detection_residual": first.residual if first else None,
        "mode_final": tr.modes[-1][1] if tr.modes else "active_active",
        "mode_switch_time": next((t for t, m in tr.modes if m != "active_active"), None)}
    hist = monitor.history if monitor is not None else None
    for key in RESIDUALS:
        peak = margin = ratio = None
        if hist is not None and hist[key]:
            m = np.abs(np.asarray(hist[key], float))
            s = np.asarray(hist[key + ".scale"], float)
            thr = np.asarray(hist[key + ".threshold"], float)
            ok = np.isfinite(m)
            if ok.any():
                peak = float(m[ok].max())
                margin = float(np.max(m[ok] / thr[ok])) if np.all(thr[ok] > 0) else math.inf
                good = ok & (s > 0)
                if good.any():
                    ratio = float(np.max((m[good] - monitor.checks[key].absolute) / s[good]))
        row[f"{key}_peak"], row[f"{key}_margin"], row[f"{key}_ratio"] = peak, margin, ratio
    faults = [(w, f) for w, f in (("ha", system.ha_fault), ("eha", system.eha_fault)) if f.kind != "none"]
    if faults:
        row.update(_fault_columns(tr, system, controller, duration, *faults[0]))
    return row


def _fault_columns(tr: Any, system: Any, controller: str, duration: float, who: str, fault: PlantFault
                   ) -> dict[str, Any]:
    from actuation_bringup.monolithic import simulate  # noqa: PLC0415

    tf, other = fault.time, "eha" if who == "ha" else "ha"
    t = tr["t"]
    dt = float(t[1] - t[0])
    ef = np.abs(tr["force_fighting"])
    det = [d for d in tr.detections if d.t >= tf - 1e-9]
    col: dict[str, Any] = {"fault_kind": fault.kind, "fault_actuator": who, "fault_time": tf,
                           "false_before_fault": len(tr.detections) - len(det)}
    if det:
        d = det[0]
        col.update(detected=True, detection_latency=d.t - tf, isolated=d.actuator == who, first_exceeded=d.first)
        switched = next((ts for ts, m in tr.modes if m == f"{other}_active" and ts >= tf - 1e-9), None)
        col["ap_reached"] = switched is not None
        if switched is not None:
            after = t > switched + dt + 1e-9            # the mode acts from the next step
            if after.any():
                load = float(np.abs(tr[f"{other}_force"][after]).max())
                col.update(ef_after_switch=float(ef[after].max()), active_load_after_switch=load,
                           ef_over_active_load=float(ef[after].max() / load) if load > 0 else math.inf)
    else:
        col.update(detected=False, detection_latency=None, isolated=False, ap_reached=False)
        # a jam whose command never leaves the stuck opening is harmless: how far the command went
        u = tr["ha_current" if who == "ha" else "eha_voltage"][max(0, int(round(tf / dt)) - 1):-1]
        col["max_command_change"] = float(np.max(np.abs(u - u[0]), initial=0.0))
    end = det[0].t if det else float(t[-1])
    until = (t >= tf - 1e-9) & (t <= end + 1e-9)
    col["ef_until_detection"] = float(ef[until].max()) if until.any() else None
    if until.any():
        healthy = simulate(replace(system, ha_fault=PlantFault(), eha_fault=PlantFault()), controller,
                           duration=min(duration, end + dt))
        n = healthy["t"].size
        col["ef_healthy_until_detection"] = float(np.abs(healthy["force_fighting"][until[:n]]).max())
    return col


# -- thresholds and false alarms from study rows ---------------------------------------------------

def derive(nominal_rows: Sequence[Mapping[str, Any]], absolute: Mapping[str, float] | None = None,
           derivation_rows: Sequence[Mapping[str, Any]] = ()) -> dict[str, dict[str, float]]:
    """Thresholds ``{residual: {absolute, relative, nominal_max, mc_ratio_max}}``.

    The absolute part from the nominal rows' peaks; the relative part from the derivation rows' ratios
    (which must have been run with ``absolute`` as their absolute thresholds; none: relative 0).
    """
    out = {}
    for key in RESIDUALS:
        nmax = max((r[f"{key}_peak"] for r in nominal_rows if r.get(f"{key}_peak") is not None), default=0.0)
        a = max(FLOORS[key], ABS_MARGIN * nmax) if absolute is None else absolute[key]
        ratio = max((r[f"{key}_ratio"] for r in derivation_rows if r.get(f"{key}_ratio") is not None), default=0.0)
        out[key] = {"absolute": a, "relative": REL_MARGIN * max(ratio, 0.0), "nominal_max": nmax,
                    "mc_ratio_max": max(ratio, 0.0)}
    return out


def false_alarms(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Healthy runs with a detection, one line each."""
    return [f"{r['case']} / {r['scenario']} / {r['controller']}: {r['detection_residual']} at "
            f"{r['detection_time']:.3f} s" for r in rows if r.get("monitor_detections") and not r.get("fault_kind")]


def upper_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """Exact (Clopper-Pearson) one-sided upper confidence bound of a rate from ``k`` events in ``n`` trials."""
    from scipy.stats import beta  # noqa: PLC0415

    return 1.0 if k >= n else float(beta.ppf(confidence, k + 1, n - k))


def monitor_values(thr: Mapping[str, Mapping[str, float]], enabled: bool) -> dict[str, Any]:
    """The ``sync_controller`` parameters that give the monitor the thresholds ``thr``."""
    values: dict[str, Any] = {"monitor.enabled": enabled}
    for key, v in thr.items():
        values[f"monitor.{key}.absolute"], values[f"monitor.{key}.relative"] = float(v["absolute"]), float(v["relative"])
    return values


def _spec(doc: Mapping[str, Any], settings: Mapping[str, Any], where: str, **top: Any) -> Any:
    """The study ``doc`` with ``settings`` given to every controller and ``top`` replacing top-level entries."""
    from sync_controller.controllers import CONTROLLERS  # noqa: PLC0415
    from actuation_bringup.study import parse_spec  # noqa: PLC0415

    doc = {**doc, **top}
    ctrls = []
    for entry in doc.get("controllers", CONTROLLERS):
        c = {"label": entry, "controller": entry} if isinstance(entry, str) else dict(entry)
        c["set"] = {**dict(c.get("set", {})), **settings}
        ctrls.append(c)
    doc["controllers"] = ctrls
    return parse_spec(doc, where)


def _describe(parameters: Sequence[Any]) -> str:
    ranges = {p.uniform for p in parameters}
    if len(ranges) == 1 and None not in ranges:
        lo, hi = next(iter(ranges))
        return f"{len(parameters)} plant parameters, each uniform in [{lo:g}, {hi:g}] x nominal"
    return "plant parameters " + ", ".join(p.label for p in parameters)


def _fault_doc(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The plant-fault study: every fault of FAULT_CASES at each of FAULT_TIMES within the study's duration."""
    duration = float(doc.get("duration", 5.0))
    times = [tf for tf in FAULT_TIMES if tf + DETECTION_BOUND < duration]
    if not times:
        raise ParameterError(f"duration {duration:g} s: the plant faults start at {FAULT_TIMES} s; a run must last "
                             f"at least {FAULT_TIMES[0] + DETECTION_BOUND:g} s to check one")
    params = {f"{kind}@{tf:g}": {"values": [{f"{node}.fault.kind": kind, f"{node}.fault.time": tf}]}
              for node, kind in FAULT_CASES for tf in times}
    keep = {k: v for k, v in doc.items() if k in ("scenarios", "controllers", "duration", "params_file")}
    return {**keep, "design": "oat", "parameters": params}


# -- report ------------------------------------------------------------------------------------------

def _f(x: Any, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def report(thr: Mapping[str, Mapping[str, float]], stages: Mapping[str, Mapping[str, Any]], spread: str,
           seconds: float) -> str:
    lines = ["# Fault monitor: thresholds from healthy runs, false alarms on fresh plants, the plant faults", ""]
    if "derivation" in stages:
        nom, der = stages["nominal"], stages["derivation"]
        lines += [f"Thresholds from {len(nom['rows'])} nominal runs (every scenario under every controller) and "
                  f"{len(der['rows'])} runs of {der['cases']} plants (seed {der['seed']}; {spread}; the controller "
                  f"and the monitor on the nominal model), monolithic reference, monitor observing; {seconds:.0f} s "
                  "for every stage.", "",
                  "| residual | unit | largest nominal | absolute threshold | largest (r - abs)/scale, Monte Carlo | "
                  "relative threshold |", "|---|---|---:|---:|---:|---:|"]
        for key, v in thr.items():
            lines.append(f"| {key} | {RESIDUALS[key][1]} | {v['nominal_max']:.3g} | {v['absolute']:.3g} | "
                         f"{v['mc_ratio_max']:.3g} | {v['relative']:.3g} |")
        lines += ["", f"Absolute: {ABS_MARGIN:g} x the largest nominal residual, at least the floor "
                  f"({', '.join(f'{k} {v:g}' for k, v in FLOORS.items())}); relative: {REL_MARGIN:g} x the largest "
                  "ratio (the runs they are made from cannot exceed them: the false alarms are counted on fresh "
                  "plants).", ""]
    else:
        lines += ["Thresholds: the monitor's defaults (`--faults-only`: no derivation): "
                  + ", ".join(f"{k} {v['absolute']:.3g} {RESIDUALS[k][1]} + {v['relative']:.3g} x scale"
                              for k, v in thr.items()) + f"; {seconds:.0f} s.", ""]
    if "validation" in stages:
        val = stages["validation"]
        rows, fa = val["rows"], val["false_alarms"]
        plants_hit = sorted({r["case"] for r in rows if r.get("monitor_detections")})
        n, k = len(rows), len({(r["case"], r["scenario"], r["controller"]) for r in rows if r.get("monitor_detections")})
        lines += ["## False alarms on fresh plants (monitor acting)", "",
                  f"{val['cases']} plants (the nominal one and {val['cases'] - 1} drawn from seed {val['seed']}, "
                  f"{spread}) x every scenario x every controller: **{k} false alarms in {n} runs** "
                  f"(rate {k / n:.3g}, 95 % upper bound {upper_bound(k, n):.3g}); plants with one: {len(plants_hit)} "
                  f"of {val['cases']} (95 % upper bound {upper_bound(len(plants_hit), val['cases']):.3g})."
                  + (" " + "; ".join(fa) + "." if fa else ""), "",
                  "Closest approach: the largest windowed residual over its threshold (1 = alarm) per scenario and "
                  "controller, over every plant:", "",
                  "| scenario | controller | runs | false alarms | " + " | ".join(RESIDUALS) + " |",
                  "|---|---|---:|---:|" + "---:|" * len(RESIDUALS)]
        for s in dict.fromkeys(r["scenario"] for r in rows):
            for c in dict.fromkeys(r["controller"] for r in rows):
                sel = [r for r in rows if r["scenario"] == s and r["controller"] == c]
                mx = [max((r[f"{key}_margin"] for r in sel if r.get(f"{key}_margin") is not None), default=None)
                      for key in RESIDUALS]
                lines.append(f"| {s} | {c} | {len(sel)} | {sum(1 for r in sel if r.get('monitor_detections'))} | "
                             + " | ".join(_f(x, ".3f") for x in mx) + " |")
        lines.append("")
    if "faults" in stages:
        faults = stages["faults"]["fault_rows"]
        healthy_fa = stages["faults"]["false_alarms"]
        lines += ["## Plant faults (monitor acting)", "",
                  "| scenario | controller | fault at (s) | detected after (ms) | max \\|e_f\\| until then (N) | healthy "
                  "run, same stretch (N) | isolated | A/P | max \\|e_f\\| after the switch (N) | max load of the active "
                  "actuator (N) | ratio |", "|---|---|---|---:|---:|---:|---|---|---:|---:|---:|"]
        for f in faults:
            unit, scale = ("mA", 1e3) if f["fault_actuator"] == "ha" else ("V", 1.0)
            lat = f"{f['detection_latency'] * 1e3:.0f}" if f["detected"] else "not detected" + (
                f" (the command stayed within {f['max_command_change'] * scale:.2g} {unit} of its value at the fault)"
                if f.get("max_command_change") is not None else "")
            lines.append(f"| {f['scenario']} | {f['controller']} | {f['fault_kind']} {f['fault_time']:g} | {lat} | "
                         f"{_f(f.get('ef_until_detection'), '.0f')} | {_f(f.get('ef_healthy_until_detection'), '.0f')} | "
                         f"{'yes' if f['isolated'] else 'no'} | {'yes' if f['ap_reached'] else 'no'} | "
                         f"{_f(f.get('ef_after_switch'), '.0f')} | {_f(f.get('active_load_after_switch'), '.0f')} | "
                         f"{_f(f.get('ef_over_active_load'), '.3f')} |")
        det = [f for f in faults if f["detected"]]
        lines += ["", f"Detected: {len(det)} of {len(faults)}; within {DETECTION_BOUND * 1e3:g} ms: "
                  f"{sum(f['detection_latency'] <= DETECTION_BOUND + 1e-9 for f in det)}; isolated correctly: "
                  f"{sum(bool(f['isolated']) for f in det)}; A/P reached: {sum(bool(f['ap_reached']) for f in det)}; "
                  f"false detections before the fault: {sum(f['false_before_fault'] for f in faults)}; false alarms "
                  f"on the healthy runs of this stage: {len(healthy_fa)}.", ""]
        lines += _fault_summary(faults)
    return "\n".join(lines)


def _fault_summary(faults: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = ["| fault | controller | detected | within 50 ms | median latency (ms) | isolated | max \\|e_f\\| after the "
             "switch / active load |", "|---|---|---:|---:|---:|---:|---:|"]
    for kind in dict.fromkeys(f["fault_kind"] for f in faults):
        for c in dict.fromkeys(f["controller"] for f in faults):
            sel = [f for f in faults if f["fault_kind"] == kind and f["controller"] == c]
            det = [f for f in sel if f["detected"]]
            lat = [f["detection_latency"] * 1e3 for f in det]
            ratio = [f["ef_over_active_load"] for f in det if f.get("ef_over_active_load") is not None]
            lines.append(f"| {kind} | {c} | {len(det)} of {len(sel)} | "
                         f"{sum(x <= DETECTION_BOUND * 1e3 + 1e-6 for x in lat)} | "
                         f"{_f(float(np.median(lat)) if lat else None, '.0f')} | {sum(bool(f['isolated']) for f in det)} | "
                         f"{_f(max(ratio) if ratio else None, '.3f')} |")
    return lines + [""]


def _yaml(thr: Mapping[str, Mapping[str, float]], window: int, persistence: int, header: str) -> str:
    lines = [f"# {line}" for line in header.splitlines()] + ["sync_controller:", "  ros__parameters:", "    monitor:",
                                                            "      enabled: true", f"      window: {window}",
                                                            f"      persistence: {persistence}"]
    for key, v in thr.items():
        lines += [f"      {key}:", f"        absolute: {v['absolute']:.6e}", f"        relative: {v['relative']:.6f}"]
    return "\n".join(lines) + "\n"


# -- command line --------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    from actuation_bringup.study import StudyError, cluster_workers, dask_client, load_spec, run_study  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="monitor_thresholds", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output-dir", "-o", type=Path, required=True, help="output folder (new, or with --resume)")
    ap.add_argument("--study", type=Path, default=config_file("study_monitor.yaml"),
                    help="study file: scenarios, controllers, duration, plant parameters (default: %(default)s)")
    ap.add_argument("--plants", type=int, help="Monte Carlo plants of the derivation (default: the file's samples)")
    ap.add_argument("--seed", type=int, help="seed of the derivation's plants (default: the file's seed)")
    ap.add_argument("--validation-plants", type=int, help="fresh plants for the false alarms (default: --plants)")
    ap.add_argument("--validation-seed", type=int, help="their seed (default: the derivation's + 1000)")
    ap.add_argument("--scenarios", nargs="+", help="replace the study file's scenarios")
    ap.add_argument("--controllers", nargs="+", help="replace the study file's controllers")
    ap.add_argument("--duration", type=float, help="replace the study file's simulated seconds per run")
    ap.add_argument("--workers", type=int, default=None,
                    help="LocalCluster worker processes (default 2; not with --scheduler: that cluster has its own)")
    ap.add_argument("--scheduler", help="address of an existing Dask scheduler (default: a LocalCluster)")
    ap.add_argument("--no-faults", action="store_true", help="skip the plant-fault stage")
    ap.add_argument("--faults-only", action="store_true",
                    help="only the plant-fault stage, with the monitor's default thresholds (no derivation)")
    ap.add_argument("--resume", action="store_true", help="keep what each stage already finished in DIR")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    say = (lambda msg: print(f"monitor_thresholds: {msg}", file=sys.stderr, flush=True))
    if a.faults_only and a.no_faults:
        say("--faults-only and --no-faults exclude each other")
        return 2
    try:
        a.workers = cluster_workers(a.workers, a.scheduler)
    except StudyError as exc:
        say(str(exc))
        return 2
    drawn = [f"--{k.replace('_', '-')}" for k in ("plants", "seed", "validation_plants", "validation_seed")
             if getattr(a, k) is not None]
    if a.faults_only and drawn:
        say(f"{', '.join(drawn)} with --faults-only: that stage runs the nominal plant with the default thresholds "
            f"and draws no plants")
        return 2
    if (a.plants is not None and a.plants < 1) or (a.validation_plants is not None and a.validation_plants < 1):
        say("--plants and --validation-plants must be at least 1")
        return 2
    out = a.output_dir
    if out.exists() and not a.resume:
        say(f"{out} already exists (choose a new folder, or --resume)")
        return 2
    try:
        base = load_spec(a.study, seed=a.seed, samples=a.plants, scenarios=a.scenarios, controllers=a.controllers,
                         duration=a.duration)
        if base.design != "monte_carlo" and not a.faults_only:
            raise StudyError(f"study file {a.study}: design {base.design!r}; monitor_thresholds draws plants: "
                             "expected monte_carlo")
        doc = dict(base.source)
        seed, plants = base.seed, base.samples
        vseed = a.validation_seed if a.validation_seed is not None else seed + 1000
        vplants = a.validation_plants or plants
        spread = _describe(base.parameters)
        defaults = {s.name: s.default for s in MONITOR_SPECS}
        window, persistence = defaults["monitor.window"], defaults["monitor.persistence"]
        common = {"resume": a.resume, "progress": not a.no_progress}
        fdoc = None if a.no_faults else _fault_doc(doc)   # checked before anything runs
        stages: dict[str, dict[str, Any]] = {}
        t0 = time.monotonic()
        out.mkdir(parents=True, exist_ok=True)
        with dask_client(a.scheduler, a.workers) as client:
            if a.faults_only:
                thr = {k: {"absolute": defaults[f"monitor.{k}.absolute"], "relative": defaults[f"monitor.{k}.relative"],
                           "nominal_max": math.nan, "mc_ratio_max": math.nan} for k in RESIDUALS}
            else:
                say("stage 1 of 4: nominal plant, monitor observing")
                observe = {"monitor.enabled": False}
                res = run_study(_spec(doc, observe, "nominal stage"), out / "nominal", client=client,
                                only=("nominal",), **common)
                stages["nominal"] = {"rows": res["rows"], "cases": res["cases"]}
                absolute = {k: v["absolute"] for k, v in derive(res["rows"]).items()}
                say(f"stage 2 of 4: {plants} plants (seed {seed}), monitor observing")
                res = run_study(_spec(doc, {**observe, **{f"monitor.{k}.absolute": v for k, v in absolute.items()}},
                                      "derivation stage"), out / "derivation", client=client, **common)
                stages["derivation"] = {"rows": res["rows"], "cases": res["cases"], "seed": seed}
                thr = derive(stages["nominal"]["rows"], absolute, res["rows"])
                say(f"stage 3 of 4: {vplants} fresh plants (seed {vseed}), monitor acting")
                res = run_study(_spec(doc, monitor_values(thr, True), "validation stage", seed=vseed, samples=vplants),
                                out / "validation", client=client, **common)
                stages["validation"] = {"rows": res["rows"], "cases": res["cases"], "seed": vseed,
                                        "false_alarms": false_alarms(res["rows"])}
            if fdoc is not None:
                say(f"stage 4 of 4: {len(fdoc['parameters'])} plant faults, monitor acting")
                res = run_study(_spec(fdoc, monitor_values(thr, True), "fault stage"), out / "faults",
                                client=client, **common)
                stages["faults"] = {"fault_rows": [r for r in res["rows"] if r.get("fault_kind")],
                                    "false_alarms": false_alarms(res["rows"])}
        seconds = time.monotonic() - t0
    except (StudyError, ParameterError) as exc:
        say(str(exc))
        return 2
    fa = stages.get("validation", {}).get("false_alarms", []) + stages.get("faults", {}).get("false_alarms", [])
    # a detection before the fault starts is a false alarm too (the exit status says so, not only the report)
    fa += [f"{r['case']} / {r['scenario']} / {r['controller']}: {r['false_before_fault']} detection(s) before the fault"
           for r in stages.get("faults", {}).get("fault_rows", []) if r.get("false_before_fault")]
    header = (f"The monitor's default thresholds (monitor_thresholds --faults-only, {datetime.now():%Y-%m-%d %H:%M}: "
              "nothing derived)." if a.faults_only else
              f"Fault monitor thresholds derived by monitor_thresholds on {datetime.now():%Y-%m-%d %H:%M} from the "
              f"nominal plant and {plants} plants (seed {seed}, {a.study.name});\nfalse alarms on {vplants} fresh "
              f"plants (seed {vseed}) and the nominal one: {len(stages['validation']['false_alarms'])}.")
    (out / "thresholds.yaml").write_text(_yaml(thr, window, persistence, header))
    validate(MONITOR_SPECS, load_section(out / "thresholds.yaml", "sync_controller"), str(out / "thresholds.yaml"))
    md = report(thr, stages, spread, seconds)
    (out / "report.md").write_text(md)
    summary = {"thresholds": thr, "window": window, "persistence": persistence, "study": str(a.study),
               "seed": seed, "plants": plants, "validation_seed": vseed, "validation_plants": vplants,
               "false_alarms": fa, "seconds": seconds}
    if "validation" in stages:
        rows = stages["validation"]["rows"]
        k = sum(1 for r in rows if r.get("monitor_detections"))
        summary["validation"] = {"runs": len(rows), "false_alarm_runs": k, "rate_upper_95": upper_bound(k, len(rows))}
    if "faults" in stages:
        summary["faults"] = stages["faults"]["fault_rows"]
    (out / "report.json").write_text(json.dumps(summary, indent=1, default=str))
    print(md)
    say(f"wrote {out}/thresholds.yaml, report.md, report.json (the studies in {out}/*/)")
    if fa:
        say(f"FALSE ALARMS: {len(fa)} (see {out}/report.md)")
    return 1 if fa else 0


if __name__ == "__main__":
    sys.exit(main())
