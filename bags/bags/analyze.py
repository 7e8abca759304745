"""analyze: force-fighting comparison of one or more bags (Tables 6/7 and Figs. 11/12 of the paper).

    analyze BAG [BAG...] [--output-dir DIR] [--overwrite] [--no-plots] [--progress|--no-progress]

Per bag it reads /surface/state, /ha/state, /eha/state and /controller/state with the
definitions embedded in the bag (any rosbag2 bag with these topics, e.g. one from
``ros2 bag record``; the project's message package need not be installed), takes each
message's header.stamp as its time, and computes the metrics of
:func:`actuation_core.metrics.run_metrics`. The first bag is the baseline (e.g. PID): every
other bag gets the reduction ``100 (1 - |m|/|m_base|)`` per metric.

Before it reports, it checks each bag (:func:`bag_verdict`): seq gaps and repeats per topic,
duplicate stamps, non-finite values, the recorded duration against the run's, the verdict the
runner recorded on /run/verdict, and every /faults event. The report and the JSON carry each bag's
verdict (nominal, degraded, invalid, failed) with its reasons at the top; the exit code is that of
the worst bag: 0 nominal, 3 degraded, 4 invalid, 1 failed (2: bad input, nothing analysed).

Writes to DIR (default: ``<first bag>_analysis`` beside the first bag; it must not exist unless
--overwrite): ``comparison.md`` (verdicts, Table 6/7 style and the full metrics), ``comparison.json``,
``<label>.png`` per bag (positions, force fighting, load pressures vs time) and ``overlay.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .bagio import bag_paths
from .common import BagError, cli, emit, fail
from .traces import read_columns

PROG = "analyze"
NEEDED = ("/surface/state", "/ha/state", "/eha/state", "/controller/state")
#: fields read per topic (all must exist in the bag's type)
_EXPECTED_TYPES = {
    "/surface/state": ("position", "velocity", "load", "ha_force", "eha_force", "force_fighting"),
    "/ha/state": ("position", "load_pressure", "force"),
    "/eha/state": ("position", "load_pressure", "force"),
    "/controller/state": ("demand", "reference_position"),
}
#: read where the bag has them, for the integrity checks: seq of every sequenced topic, the commands
_CHECKED = {"/actuators/command": ("ha_current", "eha_voltage"), "/ha/state": ("mode",), "/eha/state": ("mode",)}
_MODE_FAILED = 2  # ActuatorState.MODE_FAILED: a state published by surface_plant's stand-in
FAULTS = "/faults"
SIM_STATUS = "/sim/status"
RUN_VERDICT = "/run/verdict"
#: half-width of the window around a fault event in which the force fighting is reported [s]
FAULT_WINDOW = 0.1


def _checked_topics() -> dict[str, list[str]]:
    from actuation_core.topics import TOPICS

    out = {t.name: ["seq", "run_id"] for t in TOPICS if t.sequenced}
    for topic, extra in _CHECKED.items():
        out.setdefault(topic, []).extend(extra)
    return out


def load_series(path: str | os.PathLike[str], *, progress: bool | None = None, fast: bool = True) -> dict[str, Any]:
    """Arrays of the four needed topics of a bag, times from header.stamp [s], its fault events, and what
    the integrity checks need (seq of every sequenced topic, the commands, /sim/status, /run/verdict).

    Read in one pass with :func:`bags.traces.read_columns`; ``fast=False`` deserialises every message.

    Returns ``{"surface": {"t": ..., "position": ..., ...}, "ha": {...}, "eha": {...},
    "controller": {..., "name": str}, "faults": [event, ...], "columns": {topic: {...}}, "status": [...],
    "run_verdict": message or None, "path": str, "messages": int}``; the events of ``/faults``
    (injected faults, lost nodes, mode changes) are in time order, [] without the topic.
    """
    cols = read_columns(path, _EXPECTED_TYPES, f"analyze needs {', '.join(NEEDED)}", progress=progress, fast=fast,
                        first=["/controller/state"], decode=[FAULTS, SIM_STATUS, RUN_VERDICT],
                        optional=_checked_topics())
    empty = [t for t in NEEDED if cols[t]["t_ns"].size == 0]
    if empty:
        fail(f"bag {str(path)!r}: no messages on {', '.join(empty)}")
    out: dict[str, Any] = {"path": str(path), "messages": sum(cols[t]["t_ns"].size for t in NEEDED)}
    for topic, key in zip(NEEDED, ("surface", "ha", "eha", "controller")):
        c = cols[topic]
        out[key] = {"t": c["t_ns"] * 1e-9, **{f: c[f] for f in _EXPECTED_TYPES[topic]}}
    out["controller"]["name"] = str(getattr(cols["/controller/state"]["first"], "controller", "") or "")
    faults = cols.get(FAULTS, {"t_ns": [], "messages": []})
    out["faults"] = [{"t": int(t) * 1e-9, "source": m.source, "kind": m.kind, "target": m.target, "detail": m.detail,
                      "severity": getattr(m, "severity", None), "run_id": int(getattr(m, "run_id", 0) or 0)}
                     for t, m in zip(faults["t_ns"], faults["messages"])
                     if all(hasattr(m, f) for f in ("source", "kind", "target", "detail"))]
    out["columns"] = {t: c for t, c in cols.items() if t not in (FAULTS, SIM_STATUS, RUN_VERDICT)}
    out["status"] = list(cols.get(SIM_STATUS, {}).get("messages", []))
    verdicts = cols.get(RUN_VERDICT, {}).get("messages", [])
    out["run_verdict"] = verdicts[-1] if verdicts else None
    out["run_verdicts"] = len(verdicts)
    return out


def _takeover(c: dict[str, Any]) -> dict[str, Any] | None:
    """For an actuator state topic whose stand-in took over (states with MODE_FAILED): where it did, and what
    the loss itself did to the record there: the actuator's last states that never reached the recorder (a
    seq gap right before the stand-in's first state) or its state of the takeover step repeated by the
    stand-in (same stamp and seq). None without a stand-in."""
    if "mode" not in c or "seq" not in c:
        return None
    failed = np.flatnonzero(c["mode"] == _MODE_FAILED)
    if failed.size == 0 or failed[0] == 0:
        return None
    t_ns, seq, i = c["t_ns"], c["seq"].astype(np.int64), int(failed[0])
    out: dict[str, Any] = {"t": t_ns[i] * 1e-9, "seq": int(seq[i]), "keep": None, "gap": None}
    # the samples of the takeover stamp (contiguous: sorted by stamp); the actuator's own one may come before
    # the stand-in's (published just before it was lost) or after it (a stalled actuator's, sent when it resumed)
    lo, hi = np.searchsorted(t_ns, t_ns[i], "left"), np.searchsorted(t_ns, t_ns[i], "right")
    own = [j for j in range(lo, hi) if seq[j] == seq[i] and c["mode"][j] != _MODE_FAILED]
    if len(own) == 1 and hi - lo == 2:
        keep = np.ones(t_ns.size, dtype=bool)
        keep[own[0]] = False
        out["keep"] = keep
    if lo > 0 and seq[i] - seq[lo - 1] > 1:
        out["gap"] = (int(seq[lo - 1]) + 1, int(seq[i]) - 1)
    return out


_STATE = {0: "WAITING", 1: "RUNNING", 2: "FINISHED", 3: "FAILED"}  # SimStatus.STATE_*


def _first_t(t_ns: np.ndarray, mask: np.ndarray) -> str:
    i = int(np.argmax(mask))
    return f"{t_ns[i] * 1e-9:.3f} s"


def bag_verdict(s: dict[str, Any]) -> Any:
    """The checks of one bag (:func:`load_series`) as an :class:`actuation_core.verdict.Verdict`.

    Seq gaps, repeats and a late first seq per sequenced topic; duplicate stamps; non-finite states,
    forces and commands; the recorded duration against the run's (from /run/verdict, else /sim/status);
    the verdict the runner recorded (/run/verdict) with its reasons; every /faults event.
    """
    from actuation_core.topics import NODES, TOPICS
    from actuation_core.verdict import DEGRADED, FAILED, INFO, INVALID, LEVELS, Reason, Verdict, fault_reasons

    v = Verdict()
    src = "analyze"
    node_topics = {t.name for t in TOPICS if t.publisher in NODES}
    # -- the runner's verdict, if recorded
    rv = s.get("run_verdict")
    if rv is None:
        v.add(INFO, "no_run_verdict", "the bag holds no /run/verdict (not recorded by the runner, e.g. "
              "`ros2 bag record`): the verdict comes from the bag's checks alone", src)
    else:
        name = str(getattr(rv, "verdict_name", "") or "")
        if name not in ("nominal", "degraded", "invalid", "failed"):
            v.add(INVALID, "run_verdict", f"/run/verdict holds an unknown verdict {name!r}", src)
        elif name == "nominal":
            v.add(INFO, "run_verdict", "the runner recorded the verdict nominal", "runner")
        else:
            v.add(name, "run_verdict", f"the runner recorded the verdict {name}", "runner")
        for level, kind, source, detail in zip(rv.reason_level, rv.reason_kind, rv.reason_source, rv.reason_detail):
            v.extend([Reason(level if level in LEVELS else INVALID, kind, detail, source)])
        if s.get("run_verdicts", 1) > 1:
            v.add(INVALID, "record_out_of_sequence", f"{s['run_verdicts']} /run/verdict messages in one bag: "
                  f"more than one run was recorded (another run on the domain?)", src)
    # -- every /faults event, worded as the runner words it (found by both: listed once)
    v.extend(fault_reasons(s.get("faults", []), int(getattr(rv, "run_id", 0) or 0) if rv is not None else 0))
    # -- seq and stamps per topic
    stood_in: set[str] = set()      # "ha", "eha": actuators continued by surface_plant's stand-in
    last_seq: dict[str, int] = {}
    for topic, c in sorted(s.get("columns", {}).items(), key=lambda kv: (not kv[0].endswith("/state"), kv[0])):
        t_ns = c["t_ns"]
        if t_ns.size == 0:
            continue
        own = topic in node_topics
        found = []
        take = _takeover(c)
        allowed_gap = 0
        if take is not None:
            stood_in.add(topic.split("/")[1])
            if take["keep"] is not None:  # the takeover step's state, from the actuator and from its stand-in
                keep = take["keep"]
                v.add(INFO, "standin_overlap", f"{topic}: the state of t = {take['t']:.3f} s is in the bag twice, "
                      f"from the actuator (its state of that step, published as it was lost or when it resumed) and from surface_plant's stand-in", src)
                c = {k: (a[keep] if isinstance(a, np.ndarray) and a.shape == keep.shape else a) for k, a in c.items()}
                t_ns = c["t_ns"]
            if take["gap"] is not None:
                g0, g1 = take["gap"]
                allowed_gap = g1 - g0 + 1
                v.add(DEGRADED, "standin_gap", f"{topic}: the lost actuator's last {allowed_gap} state(s) (seq "
                      f"{g0}..{g1}) are not in the bag; its stand-in continues from seq {take['seq']} "
                      f"(t = {take['t']:.3f} s)", src)
        if own and "run_id" in c:
            ids, n_id = np.unique(c["run_id"], return_counts=True)
            rid = int(getattr(rv, "run_id", 0) or 0) if rv is not None else 0
            if rid and (ids != rid).any():
                found.append(("other_run", f"{int(n_id[ids != rid].sum())} of {c['run_id'].size} messages of another "
                                           f"run id than the run's {rid:#x}: " + ", ".join(
                                               f"{int(i):#x} x{int(n)}" for i, n in zip(ids, n_id) if i != rid)))
            elif not rid and ids.size > 1:
                found.append(("other_run", f"messages of {ids.size} run ids: " + ", ".join(
                    f"{int(i):#x} x{int(n)}" for i, n in zip(ids, n_id)) + " (more than one run in the bag)"))
        if "seq" in c:
            seq = c["seq"].astype(np.int64)
            uniq = np.unique(seq)
            repeated = seq.size - uniq.size
            gaps = int(uniq[-1] - uniq[0] + 1 - uniq.size) - allowed_gap
            last_seq[topic] = int(uniq[-1])
            in_order = seq[np.argsort(t_ns, kind="stable")]
            back = int(np.count_nonzero(np.diff(in_order) < 0))
            if gaps:
                found.append(("record_lost", f"{gaps} message(s) missing by seq gaps (seq {int(uniq[0])}.."
                                             f"{int(uniq[-1])}, {uniq.size} distinct)"))
            if uniq[0] > 0:
                found.append(("record_lost", f"{int(uniq[0])} message(s) missing at the start (first seq "
                                             f"{int(uniq[0])})"))
            if repeated or back:
                found.append(("record_out_of_sequence", f"{repeated} repeated seq(s), {back} step(s) back in stamp "
                                                        f"order: a second publisher or a node beside its stand-in"))
        dup = np.diff(t_ns) == 0
        if own and dup.any():
            found.append(("record_duplicate_stamps", f"{int(dup.sum())} message(s) with the stamp of the one "
                                                     f"before (first at t = {_first_t(t_ns[1:], dup)})"))
        for kind, what in found:
            if own:
                v.add(INVALID, kind, f"{topic}: {what}", src)
            else:
                v.add(INFO, "record_external", f"{topic} (published outside the run): {what}", src)
    # -- every lock-step topic of the nodes reaches the last step of the furthest one (or the one before: force
    #    maps and the load announce the coming step); a lost actuator's force map ends with it. The furthest,
    #    not /surface/state: a recorder that lost its match with surface_plant has a short /surface/state too
    judged = {t: last for t, last in last_seq.items()
              if t in node_topics and not (t.split("/")[1] in stood_in and "interface_map" in t)}
    if judged:
        ref = max(judged, key=lambda t: (judged[t], t == "/surface/state"))
        k = judged[ref]
        for topic, last in sorted(judged.items()):
            if last < k - 1:
                v.add(INVALID, "record_short", f"{topic} ends at seq {last}, {ref} at seq {k}", src)
    # -- non-finite values
    for topic, key in zip(NEEDED, ("surface", "ha", "eha", "controller")):
        for f in _EXPECTED_TYPES[topic]:
            x = s[key][f]
            bad = ~np.isfinite(x)
            if bad.any():
                v.add(INVALID, "non_finite", f"{topic}.{f}: {int(bad.sum())} of {x.size} samples not finite "
                      f"(first at t = {_first_t(s[key]['t'] * 1e9, bad)})", src)
    for topic, fields in _CHECKED.items():
        c = s.get("columns", {}).get(topic)
        for f in fields if c is not None else ():
            if f not in c:
                continue
            bad = ~np.isfinite(c[f])
            if bad.any():
                v.add(INVALID, "non_finite", f"{topic}.{f}: {int(bad.sum())} of {bad.size} samples not finite "
                      f"(first at t = {_first_t(c['t_ns'], bad)})", src)
    # -- the recorded duration against the run's
    end = float(s["surface"]["t"][-1])
    duration = reached = None
    if rv is not None:
        duration, reached = float(rv.duration), float(rv.reached)
    elif s.get("status"):
        last = s["status"][-1]
        duration = float(last.duration)
        finished = [m for m in s["status"] if m.state == 2]  # SimStatus.STATE_FINISHED
        if finished:
            reached = finished[-1].header.stamp.sec + finished[-1].header.stamp.nanosec * 1e-9
            if reached + 0.5e-3 < duration:
                v.add(DEGRADED, "stopped_early", f"the run ended at t = {reached:.3f} s of {duration:g} s "
                      f"(/sim/status: {finished[-1].message})", src)
        else:
            t_last = last.header.stamp.sec + last.header.stamp.nanosec * 1e-9
            v.add(FAILED, "unfinished", f"the last /sim/status (t = {t_last:.3f} s) reports state "
                  f"{_STATE.get(last.state, last.state)}, never FINISHED: {last.message}", src)
    if duration is None:
        v.add(INFO, "no_duration", "neither /run/verdict nor /sim/status is in the bag: the recorded duration "
              "cannot be checked against the run's", src)
    elif reached is not None and end + 0.5e-3 < reached:
        v.add(INVALID, "record_short", f"/surface/state ends at t = {end:.3f} s, the run at t = {reached:.3f} s "
              f"(of {duration:g} s)", src)
    return v


def fault_timeline(s: dict[str, Any], events: list[dict[str, Any]], window: float = FAULT_WINDOW) -> list[dict]:
    """Each event with the force fighting just before it and its extremum in ``[t - window, t + window]``."""
    sf = s["surface"]
    t, ef, x = sf["t"], sf["force_fighting"], sf["position"]
    out = []
    for e in events:
        before = t < e["t"]
        win = (t >= e["t"] - window) & (t <= e["t"] + window)
        row = dict(e)
        row["ef_before"] = float(ef[before][-1]) if before.any() else None
        row["ef_extremum_window"] = float(ef[win][np.argmax(np.abs(ef[win]))]) if win.any() else None
        row["surface_position_span_window"] = float(np.ptp(x[win])) if win.any() else None
        out.append(row)
    return out


def series_metrics(s: dict[str, Any], *, load_threshold: float = 1e-6, band: float = 0.02) -> dict[str, Any]:
    from actuation_core.metrics import run_metrics

    sf, ha, eha, c = s["surface"], s["ha"], s["eha"], s["controller"]
    return run_metrics(t=sf["t"], force_fighting=sf["force_fighting"], load=sf["load"], position=sf["position"],
                       t_controller=c["t"], demand=c["demand"], reference_position=c["reference_position"],
                       t_ha=ha["t"], ha_load_pressure=ha["load_pressure"],
                       t_eha=eha["t"], eha_load_pressure=eha["load_pressure"],
                       load_threshold=load_threshold, band=band)


def analyze_bag(path: str | os.PathLike[str], **kw: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """(series, metrics) of one bag."""
    progress = kw.pop("progress", None)
    s = load_series(path, progress=progress)
    return s, series_metrics(s, **kw)


# ----------------------------------------------------------------------------------- reporting
#: how far another bag's demand (X_r) and load (F_L) may lie from the baseline's, RMS over the baseline's steps,
#: as a fraction of the baseline's RMS, for its reductions to mean anything (the same task, flown again)
COMPARABLE = 0.05


def not_comparable(base: dict[str, Any], other: dict[str, Any]) -> str | None:
    """Why the force fighting of ``other`` cannot be set against the baseline's, or None.

    A reduction compares two controllers on one task: the same duration, demand X_r and load F_L (within
    :data:`COMPARABLE`, which leaves room for an FCC's demands landing a step apart). Runs of two scenarios (a
    step load against a square one) or durations would give numbers without meaning.
    """
    tb, to = base["surface"]["t"], other["surface"]["t"]
    h = float(np.median(np.diff(tb))) if tb.size > 1 else 0.0
    span_b, span_o = float(tb[-1] - tb[0]), float(to[-1] - to[0])
    if abs(span_b - span_o) > 2.0 * h:
        return f"it lasts {span_o:.3f} s of simulated time, the baseline {span_b:.3f} s"
    for what, key, field_, unit, floor in (("demand X_r", "controller", "demand", "mm", 1e-4),
                                          ("load F_L", "surface", "load", "N", 1.0)):
        t0, v0 = base[key]["t"], np.asarray(base[key][field_], dtype=float)
        t1, v1 = other[key]["t"], np.asarray(other[key][field_], dtype=float)
        ok0, ok1 = np.isfinite(v0), np.isfinite(v1)
        if not (ok0.any() and ok1.any()):
            continue
        d = np.interp(t0[ok0], t1[ok1], v1[ok1]) - v0[ok0]
        rms_diff, rms_base = float(np.sqrt(np.mean(d * d))), float(np.sqrt(np.mean(v0[ok0] ** 2)))
        scale = 1e3 if unit == "mm" else 1.0
        if rms_diff > max(COMPARABLE * rms_base, floor):
            return (f"its {what} differs from the baseline's by {rms_diff * scale:.3g} {unit} RMS (the baseline's "
                    f"RMS is {rms_base * scale:.3g} {unit}; at most {100 * COMPARABLE:g} % for the same task)")
    return None


def _fmt(v: Any, scale: float = 1.0, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # nan, inf: never shown as if the metric did not apply
    x = v * scale
    if x == 0:
        return "0"
    return f"{x:.{digits}g}" if abs(x) < 1e5 else f"{x:.0f}"


def _labels(series: list[dict[str, Any]]) -> list[str]:
    raw = [(s["controller"]["name"] or Path(s["path"]).name) for s in series]
    out = []
    for i, r in enumerate(raw):
        lab = r if raw.count(r) == 1 else f"{r} ({Path(series[i]['path']).name})"
        while lab in out:
            lab += "'"
        out.append(lab)
    return out


_WARNING = {
    "nominal": "",
    "degraded": " -- a bag is degraded: its numbers are those of a run with the faults listed below, not of "
                "a nominal run.",
    "invalid": " -- a bag is invalid: its numbers cannot be trusted (see the reasons below).",
    "failed": " -- a bag is of a run that did not complete: its numbers cover only part of the run.",
}


def markdown(labels: list[str], metrics: list[dict[str, Any]], reds: dict[str, dict[str, Any]],
             paths: list[str], timelines: list[list[dict[str, Any]]] | None = None,
             verdicts: list[Any] | None = None, apart: dict[str, str] | None = None) -> str:
    from actuation_core.metrics import LABELS, METRIC_KEYS
    from actuation_core.verdict import NOMINAL, combine

    verdicts = verdicts or []
    lines = ["# Force fighting comparison", ""]
    if verdicts:
        overall = combine(v.verdict for v in verdicts)
        lines.append(f"**Verdict: {overall}**" + _WARNING[overall])
        lines.append("")
        for lab, v in zip(labels, verdicts):
            lines.append(f"- `{lab}`: **{v.verdict}**")
            for r in v.sorted_reasons():
                detail = r.detail.splitlines()[0] if r.detail else ""
                lines.append(f"  - {r.level}: {r.kind}: {detail} [{r.source}]")
        lines.append("")
    lines.append("Bags: " + ", ".join(f"`{lab}` = {p}" for lab, p in zip(labels, paths)) + ".")
    lines.append("")
    onset = [m.get("load_onset") for m in metrics]
    names = [v.verdict for v in verdicts] if verdicts else ["-"] * len(labels)
    lines.append("## Force fighting before and under the load (Tables 6/7 of the paper)")
    lines.append("")
    lines.append("| Control strategy | verdict | Without load: peak \\|e_f\\| (N) | With load: e_f extremum (N) | "
                 "RMS e_f under load (N) | load onset (s) |")
    lines.append("|---|---|---:|---:|---:|---:|")
    for lab, m, o, vn in zip(labels, metrics, onset, names):
        lines.append(f"| {lab} | {vn} | {_fmt(m['ef_peak_before_load'])} | {_fmt(m['ef_extremum_under_load'])} | "
                     f"{_fmt(m['ef_rms_under_load'])} | {_fmt(o)} |")
    lines.append("")
    lines.append("## All metrics")
    lines.append("")
    lines.append("| metric | unit | " + " | ".join(labels) + " |")
    lines.append("|---|---|" + "---:|" * len(labels))
    for k in METRIC_KEYS:
        title, unit, scale = LABELS[k]
        title = title.replace("|", "\\|")
        lines.append(f"| {title} | {unit} | " + " | ".join(_fmt(m.get(k), scale) for m in metrics) + " |")
    if len(labels) > 1:
        lines.append("")
        lines.append(f"## Reduction against `{labels[0]}` (per cent, 100 (1 - |m| / |m_{labels[0]}|))")
        lines.append("")
        lines.append("| metric | " + " | ".join(labels[1:]) + " |")
        lines.append("|---|" + "---:|" * (len(labels) - 1))
        for k in METRIC_KEYS:
            title = LABELS[k][0].replace("|", "\\|")
            lines.append(f"| {title} | " + " | ".join("not comparable" if lab in (apart or {})
                                                      else _fmt(reds[lab].get(k), 1.0, 3) for lab in labels[1:]) + " |")
        for lab, why in (apart or {}).items():
            lines.append("")
            lines.append(f"**`{lab}` is not comparable with `{labels[0]}`**: {why}. No reductions are given.")
    for lab, events in zip(labels, timelines or []):
        if not events:
            continue
        lines.append("")
        lines.append(f"## Fault timeline of `{lab}`")
        lines.append("")
        lines.append(f"| t (s) | source | event | target | e_f before (N) | e_f extremum +-{FAULT_WINDOW * 1e3:g} ms (N) "
                     f"| x_d span +-{FAULT_WINDOW * 1e3:g} ms (mm) | detail |")
        lines.append("|---:|---|---|---|---:|---:|---:|---|")
        for e in events:
            detail = e["detail"].replace("|", "\\|")
            lines.append(f"| {e['t']:.3f} | {e['source']} | {e['kind']} | {e['target']} | {_fmt(e['ef_before'])} | "
                         f"{_fmt(e['ef_extremum_window'])} | {_fmt(e['surface_position_span_window'], 1e3)} | "
                         f"{detail} |")
    lines.append("")
    return "\n".join(lines)


def plot_bag(s: dict[str, Any], label: str, path: Path, events: list[dict[str, Any]] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sf, ha, eha, c = s["surface"], s["ha"], s["eha"], s["controller"]
    fig, ax = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    ax[0].step(c["t"], c["demand"] * 1e3, where="post", label="demand $X_r$", color="k", lw=1)
    ax[0].plot(c["t"], c["reference_position"] * 1e3, label="reference $X_{tr}$", ls="--", lw=1)
    ax[0].plot(ha["t"], ha["position"] * 1e3, label="HA rod $x_h$", lw=1)
    ax[0].plot(eha["t"], eha["position"] * 1e3, label="EHA rod $x_e$", lw=1)
    ax[0].plot(sf["t"], sf["position"] * 1e3, label="surface $x_d$", lw=1.2)
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(loc="best", fontsize=8)
    ax[1].plot(sf["t"], sf["force_fighting"], label="$e_f = F_h - F_e$", color="C3", lw=1)
    ax[1].plot(sf["t"], sf["load"], label="air load $F_L$", color="0.6", lw=0.8, ls=":")
    ax[1].set_ylabel("force [N]")
    ax[1].legend(loc="best", fontsize=8)
    ax[2].plot(ha["t"], ha["load_pressure"] * 1e-6, label="HA $P_h$", lw=1)
    ax[2].plot(eha["t"], eha["load_pressure"] * 1e-6, label="EHA $P_e$", lw=1)
    ax[2].set_ylabel("load pressure [MPa]")
    ax[2].set_xlabel("simulation time [s]")
    ax[2].legend(loc="best", fontsize=8)
    for a in ax:
        a.grid(True, alpha=0.3)
        for e in events or []:
            a.axvline(e["t"], color="C3", lw=0.8, ls="--", alpha=0.7)
    for e in events or []:
        ax[0].annotate(e["kind"], (e["t"], 1.0), xycoords=("data", "axes fraction"), rotation=90, fontsize=7,
                       va="top", ha="right", color="C3")
    fig.suptitle(f"{label}: positions, force fighting, load pressures")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_overlay(series: list[dict[str, Any]], labels: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 10), sharex=True)
    c0 = series[0]["controller"]
    ax[0].step(c0["t"], c0["demand"] * 1e3, where="post", label="demand $X_r$", color="k", lw=1)
    for i, (s, lab) in enumerate(zip(series, labels)):
        col = f"C{i}"
        ax[0].plot(s["surface"]["t"], s["surface"]["position"] * 1e3, color=col, lw=1.2, label=f"{lab}: $x_d$")
        ax[0].plot(s["controller"]["t"], s["controller"]["reference_position"] * 1e3, color=col, lw=0.8, ls="--",
                   label=f"{lab}: $X_{{tr}}$")
        ax[1].plot(s["surface"]["t"], s["surface"]["force_fighting"], color=col, lw=1, label=f"{lab}: $e_f$")
        ax[2].plot(s["ha"]["t"], s["ha"]["load_pressure"] * 1e-6, color=col, lw=1, label=f"{lab}: $P_h$")
        ax[2].plot(s["eha"]["t"], s["eha"]["load_pressure"] * 1e-6, color=col, lw=1, ls="--", label=f"{lab}: $P_e$")
    ax[1].plot(series[0]["surface"]["t"], series[0]["surface"]["load"], color="0.6", lw=0.8, ls=":",
               label="air load $F_L$")
    ax[0].set_ylabel("position [mm]")
    ax[1].set_ylabel("force fighting [N]")
    ax[2].set_ylabel("load pressure [MPa]")
    ax[2].set_xlabel("simulation time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=7)
    fig.suptitle("comparison: " + " vs ".join(labels))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name) or "bag"


def _run(argv: list[str] | None = None) -> int:
    from actuation_core.metrics import reductions
    from actuation_core.verdict import EXIT_CODES, NOMINAL, combine

    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 epilog="The first bag is the baseline of the reductions.")
    ap.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 bag directories (first = baseline)")
    ap.add_argument("--output-dir", "-o", help="where to write comparison.md/.json and the plots "
                                               "(default: <first bag>_analysis beside it)")
    ap.add_argument("--overwrite", action="store_true", help="allow an existing output directory")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--progress", dest="progress", action="store_true", default=None, help="always show a progress bar")
    g.add_argument("--no-progress", dest="progress", action="store_false", help="never show a progress bar")
    ap.add_argument("--load-threshold", type=float, default=1e-6,
                    help="|F_L| above this [N] counts as load acting (default 1e-6)")
    ap.add_argument("--band", type=float, default=0.02, help="settling band, fraction of the final demand (0.02)")
    args = ap.parse_args(argv)
    if not (0 < args.band < 1):
        fail(f"--band {args.band} must be in (0, 1)")
    if not (args.load_threshold >= 0):
        fail(f"--load-threshold {args.load_threshold} must be >= 0")

    dirs = [bag_paths(b)[0] for b in args.bags]  # validates every bag before any work
    out_dir = Path(args.output_dir) if args.output_dir else dirs[0].parent / f"{dirs[0].name}_analysis"
    if out_dir.exists() and not args.overwrite:
        fail(f"output directory {str(out_dir)!r} already exists; pass --overwrite or another --output-dir")
    if any(out_dir.resolve() == d.resolve() for d in dirs):
        fail(f"output directory {str(out_dir)!r} is one of the input bags")
    series = [load_series(d, progress=args.progress) for d in dirs]
    verdicts = [bag_verdict(s) for s in series]
    metrics = [series_metrics(s, load_threshold=args.load_threshold, band=args.band) for s in series]
    timelines = [fault_timeline(s, s["faults"]) for s in series]
    labels = _labels(series)
    apart = {lab: why for lab, s in zip(labels[1:], series[1:]) if (why := not_comparable(series[0], s))}
    reds = {lab: ({k: None for k in reductions(metrics[0], m)} if lab in apart else reductions(metrics[0], m))
            for lab, m in zip(labels, metrics)}
    overall = combine(v.verdict for v in verdicts)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"cannot create output directory {str(out_dir)!r}: {exc.strerror}")
    doc = {
        "verdict": overall,
        "exit_code": EXIT_CODES[overall],
        "verdicts": {lab: v.as_dict() for lab, v in zip(labels, verdicts)},
        "baseline": labels[0],
        "bags": [{"label": lab, "verdict": v.as_dict(), "path": str(d), "controller": s["controller"]["name"],
                  "messages": s["messages"], "metrics": _json_safe(m), "faults": _json_safe(tl)}
                 for lab, v, d, s, m, tl in zip(labels, verdicts, dirs, series, metrics, timelines)],
        "reductions_percent": {lab: _json_safe(reds[lab]) for lab in labels[1:]},
        "not_comparable": apart,
    }
    (out_dir / "comparison.json").write_text(json.dumps(doc, indent=2))
    md = markdown(labels, metrics, reds, [str(d) for d in dirs], timelines, verdicts, apart)
    (out_dir / "comparison.md").write_text(md)
    if not args.no_plots:
        for s, lab, tl in zip(series, labels, timelines):
            plot_bag(s, lab, out_dir / f"{_safe(lab)}.png", tl)
        plot_overlay(series, labels, out_dir / "overlay.png")
    emit(md)  # a reader that left (`| head`) changes nothing of the verdict below and its exit code
    print(f"{PROG}: wrote {out_dir}/comparison.md, comparison.json" + ("" if args.no_plots else ", *.png"),
          file=sys.stderr)
    for lab, v in zip(labels, verdicts):
        if v.verdict != NOMINAL:
            worst_reason = v.sorted_reasons()[0]
            print(f"{PROG}: {lab}: {v.verdict}: {worst_reason.kind}: {worst_reason.detail.splitlines()[0]}"
                  + (f" (and {len(v.reasons) - 1} more reasons in the report)" if len(v.reasons) > 1 else ""),
                  file=sys.stderr)
    for lab, why in apart.items():
        print(f"{PROG}: {lab}: not comparable with {labels[0]} ({why}): no reductions given", file=sys.stderr)
    print(f"{PROG}: verdict {overall} (exit code {EXIT_CODES[overall]})", file=sys.stderr)
    return EXIT_CODES[overall]


def _json_safe(x: Any) -> Any:
    """NaN and infinities as the strings "nan", "inf", "-inf" (JSON has no such numbers)."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def main(argv: list[str] | None = None) -> int:
    """Console entry point: one-line errors, exit status 2 on bad input."""
    return cli(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["load_series", "bag_verdict", "fault_timeline", "series_metrics", "analyze_bag", "main", "BagError"]
