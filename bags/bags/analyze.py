"""analyze: force-fighting comparison of one or more bags (Tables 6/7 and Figs. 11/12 of the paper).

    analyze BAG [BAG...] [--output-dir DIR] [--overwrite] [--no-plots] [--progress|--no-progress]

Per bag it reads /surface/state, /ha/state, /eha/state and /controller/state with the
definitions embedded in the bag (any rosbag2 bag with these topics, e.g. one from
``ros2 bag record``; the project's message package need not be installed), takes each
message's header.stamp as its time, and computes the metrics of
:func:`actuation_core.metrics.run_metrics`. The first bag is the baseline (e.g. PID): every
other bag gets the reduction ``100 (1 - |m|/|m_base|)`` per metric.

Writes to DIR (default: ``<first bag>_analysis`` beside the first bag; it must not exist unless
--overwrite): ``comparison.md`` (Table 6/7 style and the full metrics), ``comparison.json``,
``<label>.png`` per bag (positions, force fighting, load pressures vs time) and ``overlay.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .bagio import bag_paths
from .common import BagError, cli, fail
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
FAULTS = "/faults"
#: half-width of the window around a fault event in which the force fighting is reported [s]
FAULT_WINDOW = 0.1


def load_series(path: str | os.PathLike[str], *, progress: bool | None = None, fast: bool = True) -> dict[str, Any]:
    """Arrays of the four needed topics of a bag, times from header.stamp [s], and its fault events.

    Read in one pass with :func:`bags.traces.read_columns`; ``fast=False`` deserialises every message.

    Returns ``{"surface": {"t": ..., "position": ..., ...}, "ha": {...}, "eha": {...},
    "controller": {..., "name": str}, "faults": [event, ...], "path": str, "messages": int}``; the
    events of ``/faults`` (injected faults, lost nodes, mode changes) are in time order, [] without
    the topic.
    """
    cols = read_columns(path, _EXPECTED_TYPES, f"analyze needs {', '.join(NEEDED)}", progress=progress, fast=fast,
                        first=["/controller/state"], decode=[FAULTS])
    empty = [t for t in NEEDED if cols[t]["t_ns"].size == 0]
    if empty:
        fail(f"bag {str(path)!r}: no messages on {', '.join(empty)}")
    out: dict[str, Any] = {"path": str(path), "messages": sum(cols[t]["t_ns"].size for t in NEEDED)}
    for topic, key in zip(NEEDED, ("surface", "ha", "eha", "controller")):
        c = cols[topic]
        out[key] = {"t": c["t_ns"] * 1e-9, **{f: c[f] for f in _EXPECTED_TYPES[topic]}}
    out["controller"]["name"] = str(getattr(cols["/controller/state"]["first"], "controller", "") or "")
    faults = cols.get(FAULTS, {"t_ns": [], "messages": []})
    out["faults"] = [{"t": int(t) * 1e-9, "source": m.source, "kind": m.kind, "target": m.target, "detail": m.detail}
                     for t, m in zip(faults["t_ns"], faults["messages"])
                     if all(hasattr(m, f) for f in ("source", "kind", "target", "detail"))]
    return out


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
def _fmt(v: Any, scale: float = 1.0, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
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


def markdown(labels: list[str], metrics: list[dict[str, Any]], reds: dict[str, dict[str, Any]],
             paths: list[str], timelines: list[list[dict[str, Any]]] | None = None) -> str:
    from actuation_core.metrics import LABELS, METRIC_KEYS

    lines = ["# Force fighting comparison", ""]
    lines.append("Bags: " + ", ".join(f"`{lab}` = {p}" for lab, p in zip(labels, paths)) + ".")
    lines.append("")
    onset = [m.get("load_onset") for m in metrics]
    lines.append("## Force fighting before and under the load (Tables 6/7 of the paper)")
    lines.append("")
    lines.append("| Control strategy | Without load: peak \\|e_f\\| (N) | With load: e_f extremum (N) | "
                 "RMS e_f under load (N) | load onset (s) |")
    lines.append("|---|---:|---:|---:|---:|")
    for lab, m, o in zip(labels, metrics, onset):
        lines.append(f"| {lab} | {_fmt(m['ef_peak_before_load'])} | {_fmt(m['ef_extremum_under_load'])} | "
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
            lines.append(f"| {title} | " + " | ".join(_fmt(reds[lab].get(k), 1.0, 3) for lab in labels[1:]) + " |")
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
    metrics = [series_metrics(s, load_threshold=args.load_threshold, band=args.band) for s in series]
    timelines = [fault_timeline(s, s["faults"]) for s in series]
    labels = _labels(series)
    reds = {lab: reductions(metrics[0], m) for lab, m in zip(labels, metrics)}
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"cannot create output directory {str(out_dir)!r}: {exc.strerror}")
    doc = {
        "baseline": labels[0],
        "bags": [{"label": lab, "path": str(d), "controller": s["controller"]["name"], "messages": s["messages"],
                  "metrics": m, "faults": tl} for lab, d, s, m, tl in zip(labels, dirs, series, metrics, timelines)],
        "reductions_percent": {lab: reds[lab] for lab in labels[1:]},
    }
    (out_dir / "comparison.json").write_text(json.dumps(doc, indent=2))
    md = markdown(labels, metrics, reds, [str(d) for d in dirs], timelines)
    (out_dir / "comparison.md").write_text(md)
    if not args.no_plots:
        for s, lab, tl in zip(series, labels, timelines):
            plot_bag(s, lab, out_dir / f"{_safe(lab)}.png", tl)
        plot_overlay(series, labels, out_dir / "overlay.png")
    print(md)
    print(f"{PROG}: wrote {out_dir}/comparison.md, comparison.json" + ("" if args.no_plots else ", *.png"),
          file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console entry point: one-line errors, exit status 2 on bad input."""
    return cli(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["load_series", "fault_timeline", "series_metrics", "analyze_bag", "main", "BagError"]
