"""identify: fit the physical parameters of the HA, the EHA and the surface to recorded runs.

    identify BAG [BAG ...] [--output-dir DIR] [--params BASE.yaml] [--groups ha eha surface]
             [--tolerance 0.02] [--plant] [--overwrite] [--no-plots]

Reads each bag's ``/ha/state``, ``/eha/state``, ``/surface/state`` and ``/surface/load`` (the
applied commands are the ones the actuators report in their state), fits every part with
:mod:`bags.identification` and writes into DIR (default ``<first bag>_identification``):

* ``identified.yaml``: a ROS 2 parameter file that every node accepts as it is: the base file's
  sections unchanged, and a ``sync_controller`` section whose ``ha.*`` / ``eha.*`` are the
  identified nominal models of the controller (``--plant``: also ``ha_plant``, ``eha_plant`` and
  ``surface_plant`` sections with the identified values, a digital twin of the recorded plant).
  Values the record does not identify keep the base's value and say so in a comment.
* ``identification.md`` / ``.json``: every quantity with its prior, estimate and 95 % interval,
  what was not identified and why, the Jacobian's rank and condition number, the excitation.
* ``<group>.png``: recorded and identified-model responses.

Exit status: 0 when every identifiable quantity of the chosen parts was identified, 1 when some
were not (the files are written and name them), 2 on bad input (one line naming the problem).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from .bagio import bag_paths
from .common import BagError, cli, emit, fail
from .identification import (GROUPS, RESOLUTION, GroupResult, IdentificationError, Record, identify, sources)
from .traces import TraceError, _at, read_columns

PROG = "identify"
FAULT_KINDS = {"ha": ("valve_jam", "supply_loss"), "eha": ("torque_loss",)}

#: topic -> fields read, and the groups that need the topic
_FIELDS = {
    "/surface/state": (("position", "velocity", "ha_force", "eha_force"), ("ha", "eha", "surface")),
    "/surface/load": (("force",), ("surface",)),
    "/ha/state": (("position", "velocity", "load_pressure", "force", "command", "mode"), ("ha", "surface")),
    "/eha/state": (("position", "velocity", "load_pressure", "force", "command", "mode", "motor_speed",
                    "motor_current"), ("eha", "surface")),
}
MODE_ACTIVE = 0   # interfaces/msg/ActuatorState.MODE_ACTIVE


def load_record(path: str | Path, groups: Sequence[str]) -> Record:
    """The :class:`~bags.identification.Record` of one bag, for fitting ``groups``.

    Raises :class:`bags.traces.TraceError` naming a topic the bag lacks.
    """
    topics = {t: f for t, (f, needs) in _FIELDS.items() if set(needs) & set(groups)}
    cols = read_columns(path, topics, "to identify the " + ", ".join(groups), decode=["/faults"])
    stamps = np.unique(cols["/surface/state"]["t_ns"])
    if stamps.size < 2:
        fail(f"bag {str(path)!r}: /surface/state holds {stamps.size} message(s), too few to identify anything")
    n = stamps.size
    nan = np.full(n, np.nan)
    sig: dict[str, np.ndarray] = {}

    def col(topic: str, field: str) -> np.ndarray:
        c = cols.get(topic)
        return nan.copy() if c is None else _at(c["t_ns"], c[field], stamps)

    def over_step(v: np.ndarray) -> np.ndarray:
        """A value reported at t_{k+1} for the step that ended there, as the value over [t_k, t_{k+1})."""
        return np.concatenate([v[1:], [np.nan]])

    sig["surface_position"], sig["surface_velocity"] = col("/surface/state", "position"), col("/surface/state",
                                                                                               "velocity")
    sig["ha_force"], sig["eha_force"] = col("/surface/state", "ha_force"), col("/surface/state", "eha_force")
    sig["load"] = col("/surface/load", "force")            # stamped at the start of the step it is held over
    for w in ("ha", "eha"):
        t = f"/{w}/state"
        sig[f"{w}_position"], sig[f"{w}_velocity"] = col(t, "position"), col(t, "velocity")
        sig[f"{w}_pressure"] = col(t, "load_pressure")
        if t in cols:  # the state's force is the actuator's own; the surface's copy is the same number
            sig[f"{w}_force"] = col(t, "force")
        cmd = over_step(col(t, "command"))
        sig["ha_current" if w == "ha" else "eha_voltage"] = cmd
        mode = over_step(col(t, "mode"))
        sig[f"{w}_active"] = np.where(np.isfinite(mode), (mode == MODE_ACTIVE).astype(float), np.nan)
    sig["eha_motor_speed"], sig["eha_motor_current"] = col("/eha/state", "motor_speed"), col("/eha/state",
                                                                                            "motor_current")
    end: dict[str, tuple[float, str]] = {}
    for t_ns, m in zip(cols.get("/faults", {}).get("t_ns", []), cols.get("/faults", {}).get("messages", [])):
        for w, kinds in FAULT_KINDS.items():
            if getattr(m, "source", "") == f"{w}_plant" and getattr(m, "kind", "") in kinds and w not in end:
                end[w] = (int(t_ns) * 1e-9, f"plant fault {m.kind} injected")
    return Record(name=str(path), t=stamps * 1e-9, signals=sig, end=end)


def untrusted(path: str | Path) -> str | None:
    """Why the record of ``path`` cannot be trusted for identification, or None.

    The bag's verdict as ``analyze`` gives it (its own checks and the runner's /run/verdict): an invalid or failed
    one means samples lost, a second publisher's messages on a topic the fit reads (a sample per stamp is taken,
    so another's with the same stamp could be fitted), non-finite values or a run that did not complete.
    """
    from actuation_core.verdict import FAILED, INVALID  # noqa: PLC0415

    from .analyze import bag_verdict, load_series  # noqa: PLC0415

    try:
        v = bag_verdict(load_series(path, progress=False))
    except TraceError as exc:  # a bag with only what the fit reads (not the runner's): say what was not checked
        print(f"{PROG}: note: bag {str(path)!r}: its verdict was not checked ({exc})", file=sys.stderr)
        return None
    if v.verdict not in (INVALID, FAILED):
        return None
    bad = [f"{r.kind}: {r.detail}" for r in v.sorted_reasons() if r.level in (INVALID, FAILED)]
    more = f"; and {len(bad) - 3} more" if len(bad) > 3 else ""
    return (f"bag {str(path)!r}: its record cannot be trusted for identification (verdict {v.verdict}: "
            f"{'; '.join(bad[:3])}{more}); `analyze {path}` gives the whole verdict")


def priors(base: Path, group: str) -> dict[str, Any]:
    """ROS values (without prefix) of ``group`` in ``base``: the controller's nominal model for ha/eha."""
    from actuation_core.params import load_section, subtree  # noqa: PLC0415

    if group == "surface":
        return load_section(base, "surface_plant")
    return subtree(load_section(base, "sync_controller"), GROUPS[group].prefix)


# --------------------------------------------------------------------------------- the YAML file
def _float(v: float) -> str:
    """A float as rcl's parser and PyYAML both read it as a float (a dot in the mantissa)."""
    text = f"{float(v):.7g}"
    if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    if "e" in text and "." not in text.split("e")[0]:
        text = text.replace("e", ".0e", 1)
    return text


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def _emit(tree: Mapping[str, Any], comments: Mapping[str, str], indent: int, prefix: str = "") -> list[str]:
    lines = []
    for key, value in tree.items():
        name = f"{prefix}{key}"
        pad = "  " * indent
        if isinstance(value, Mapping):
            lines.append(f"{pad}{key}:")
            lines += _emit(value, comments, indent + 1, name + ".")
            continue
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (int, float)):
            text = _float(value)
        else:
            text = json.dumps(value)
        note = comments.get(name)
        lines.append(f"{pad}{key}: {text}" + (f"  # {note}" if note else ""))
    return lines


def _comments(res: GroupResult, prefix: str, prior: Mapping[str, Any]) -> dict[str, str]:
    """Per ROS parameter of the written section: identified (and how well), not identified, or held (why)."""
    by_key = {e.key: e for e in res.estimates}
    held = GROUPS[res.group].held
    out = {}
    for name, value in res.values.items():
        src = sources(res.group).get(name)
        if name in held and (value == prior.get(name) or not src):
            out[prefix + name] = f"base value: {held[name]}"
        elif src and all(k in by_key for k in src):
            ests = [by_key[k] for k in src]
            if all(e.identified for e in ests):
                out[prefix + name] = "identified: " + "; ".join(
                    f"{e.symbol} = {e.estimate:.6g} {e.unit} (95 % +-{100 * e.rel_halfwidth:.2g} %)" for e in ests)
            else:
                out[prefix + name] = "NOT identified, base value kept: " + "; ".join(
                    f"{e.symbol}: {e.reason}" for e in ests if not e.identified)
    return out


def write_parameters(path: Path, base: Path, results: Mapping[str, GroupResult], sources_text: str,
                     plant: bool = False) -> None:
    """Write the parameter file: the base's sections, then the identified ones; read back and validate it."""
    from actuation_core.params import ParameterError, load_section, read_parameter_file, subtree  # noqa: PLC0415
    from eha_plant.model import EHAParams  # noqa: PLC0415
    from ha_plant.model import HAParams  # noqa: PLC0415
    from surface_plant.model import SurfaceParams  # noqa: PLC0415

    doc = read_parameter_file(base)
    ours = {"sync_controller"} | ({"ha_plant", "eha_plant", "surface_plant"} if plant else set())
    lines = [f"# Parameters identified by `identify` on {datetime.now().isoformat(timespec='seconds')} from",
             f"#   {sources_text}",
             f"# Base file: {base}. Every section of the base is kept as it is; the sections below it carry the",
             "# identified values (estimates and 95 % intervals: identification.md beside this file). A value the",
             "# record does not identify keeps the base's value and says so.", ""]
    kept = {k: v for k, v in doc.items() if k not in ours and k.lstrip("/") not in ours}
    if kept:
        lines.append(yaml.safe_dump(kept, sort_keys=False, default_flow_style=False).rstrip())
        lines.append("")
    for node in sorted(ours, key=["sync_controller", "ha_plant", "eha_plant", "surface_plant"].index):
        own = dict((doc.get(node) or doc.get("/" + node) or {}).get("ros__parameters", {}) or {})
        from actuation_core.params import flatten  # noqa: PLC0415

        flat = flatten(own)
        comments: dict[str, str] = {}
        for g, res in results.items():
            prefix = GROUPS[g].prefix
            if node == "sync_controller" and g == "surface":
                continue
            if node in ("ha_plant", "eha_plant") and g != node.split("_")[0]:
                continue
            if node == "surface_plant" and g != "surface":
                continue
            flat.update({prefix + k: v for k, v in res.values.items() if k in _spec_names(g)})
            comments.update(_comments(res, prefix, priors(base, g)))
        if node == "sync_controller":
            for g in ("ha", "eha"):
                if g not in results:  # the controller needs complete models: the base's
                    flat.update({GROUPS[g].prefix + k: v for k, v in priors(base, g).items() if k in _spec_names(g)})
        lines.append(f"{node}:")
        lines.append("  ros__parameters:")
        lines += _emit(_nest(flat), comments, 2)
        lines.append("")
    path.write_text("\n".join(lines))
    try:  # what the nodes will read
        c = load_section(path, "sync_controller")
        HAParams.from_values(subtree(c, "ha."), owner=f"{path} sync_controller")
        EHAParams.from_values(subtree(c, "eha."), owner=f"{path} sync_controller")
        if plant:
            HAParams.from_values(subtree(load_section(path, "ha_plant"), "ha."), owner=f"{path} ha_plant")
            EHAParams.from_values(subtree(load_section(path, "eha_plant"), "eha."), owner=f"{path} eha_plant")
            SurfaceParams.from_values(load_section(path, "surface_plant"), owner=f"{path} surface_plant")
    except ParameterError as exc:
        fail(f"the written parameter file is not valid: {exc}")


def _spec_names(group: str) -> set[str]:
    from eha_plant.model import SPECS as EHA  # noqa: PLC0415
    from ha_plant.model import SPECS as HA  # noqa: PLC0415
    from surface_plant.model import SPECS as SURF  # noqa: PLC0415

    return {s.name for s in {"ha": HA, "eha": EHA, "surface": SURF}[group]}


# ------------------------------------------------------------------------------------- reporting
def _fmt(v: float | None, digits: int = 6) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}g}"


def markdown(results: Mapping[str, GroupResult], bags: Sequence[str], tolerance: float, wall: Mapping[str, float]
             ) -> str:
    lines = ["# Identification", "", "Bags: " + ", ".join(f"`{b}`" for b in bags) + ".", "",
             f"A quantity is identified when its 95 % interval is within +-{100 * tolerance:g} % of the estimate; "
             "intervals use each channel's residual RMS or its resolution, whichever is larger ("
             + ", ".join(f"{k} {v:g}" for k, v in RESOLUTION.items()) + " SI), widened for residuals correlated in "
             "time (Newey-West) and for model error (block jackknife).", ""]
    for g, r in results.items():
        lines += [f"## {g}", "",
                  f"{r.samples} samples in {len(r.windows)} stretch(es): "
                  + ", ".join(f"{Path(n).name} {a:.3f}-{b:.3f} s" for n, a, b in r.windows)
                  + f". Jacobian rank {r.rank} of {r.n_quantities} (directions known within the tolerance), "
                  f"condition number {r.condition:.3g} (columns scaled to unit norm); started from the {r.start}, "
                  f"{r.passes} pass(es), {wall.get(g, float('nan')):.1f} s.", ""]
        lines += ["| quantity | unit | prior | estimate | 95 % interval | +- | identified |",
                  "|---|---|---:|---:|---|---:|---|"]
        for e in r.estimates + r.derived:
            interval = f"{_fmt(e.low)} .. {_fmt(e.high)}" if e.identified else "-"
            pm = f"{100 * e.rel_halfwidth:.3g} %" if e.identified else "-"
            ok = "yes" if e.identified else f"**no**: {e.reason}"
            lines.append(f"| {e.symbol} | {e.unit} | {_fmt(e.prior)} | {_fmt(e.estimate)} | {interval} | {pm} | {ok} |")
        lines += ["", "Held at the base value (the record cannot give them): "
                  + "; ".join(f"`{GROUPS[g].prefix}{k}` ({why})" for k, why in GROUPS[g].held.items()) + "."
                  if GROUPS[g].held else "", ""]
        lines.append("Excitation (range over the stretches used): "
                     + ", ".join(f"{k} [{a:.4g}, {b:.4g}]" for k, (a, b) in r.excitation.items()) + ".")
        lines.append("Residual RMS at the estimate: " + ", ".join(f"{k} {v:.3g}" for k, v in r.rms.items()) + ".")
        for note in r.notes:
            lines.append(f"Note: {note}.")
        lines.append("")
    return "\n".join(lines)


def plot(res: GroupResult, path: Path) -> None:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    chans = res.response[0]["channels"] if res.response else []
    fig, ax = plt.subplots(len(chans), 1, figsize=(9, 2.0 * len(chans) + 1), sharex=True, squeeze=False)
    for i, ch in enumerate(chans):
        a = ax[i, 0]
        for j, seg in enumerate(res.response):
            a.plot(seg["t"], seg["measured"][:, i], color="k", lw=1.0, label="recorded" if j == 0 else None)
            a.plot(seg["t"], seg["model"][:, i], color="C3", lw=0.8, ls="--", label="identified model" if j == 0
                   else None)
        a.set_ylabel(ch, fontsize=8)
        a.grid(True, alpha=0.3)
    if chans:
        ax[0, 0].legend(loc="best", fontsize=8)
        ax[-1, 0].set_xlabel("simulation time [s]")
    fig.suptitle(f"{res.group}: recorded and identified-model response (restarted from the record every "
                 f"stretch)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer)):
        return _jsonable(x.item())
    return x


def _run(argv: list[str] | None = None) -> int:
    from actuation_core.params import ParameterError, default_params_file  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Exit status: 0 all identified, 1 some quantity not identified, 2 bad input.")
    ap.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 bag directories, fitted together")
    ap.add_argument("--output-dir", "-o", help="where identified.yaml and the report go "
                                               "(default: <first bag>_identification beside it)")
    ap.add_argument("--params", type=Path, help="base parameter file: priors, values held, and the sections "
                                                "copied into identified.yaml (default: the project's Table 5 file)")
    ap.add_argument("--groups", nargs="+", default=list(GROUPS), choices=list(GROUPS),
                    help="parts to identify (default: all)")
    ap.add_argument("--tolerance", type=float, default=0.02,
                    help="largest relative half-width of a 95 %% interval to count as identified (default 0.02)")
    ap.add_argument("--plant", action="store_true",
                    help="also write ha_plant, eha_plant and surface_plant sections (a digital twin of the record)")
    ap.add_argument("--overwrite", action="store_true", help="allow an existing output directory")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    a = ap.parse_args(argv)
    if not (0.0 < a.tolerance < 1.0):
        fail(f"--tolerance {a.tolerance} must be in (0, 1)")
    base = a.params or default_params_file()
    if not Path(base).is_file():
        fail(f"--params {str(base)!r} does not exist")
    dirs = [bag_paths(b)[0] for b in a.bags]
    out = Path(a.output_dir) if a.output_dir else dirs[0].parent / f"{dirs[0].name}_identification"
    if out.exists() and not a.overwrite:
        fail(f"output directory {str(out)!r} already exists; pass --overwrite or another --output-dir")
    if any(out.resolve() == d.resolve() for d in dirs):
        fail(f"output directory {str(out)!r} is one of the input bags")
    records = [load_record(d, a.groups) for d in dirs]
    for d in dirs:
        why = untrusted(d)
        if why:
            fail(why)
    results: dict[str, GroupResult] = {}
    wall: dict[str, float] = {}
    for g in a.groups:
        try:
            prior = priors(base, g)
        except ParameterError as exc:
            fail(str(exc))
        print(f"{PROG}: {g}: fitting ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        # the surface is fitted in the coupled model: the actuators at their values identified just now, or the base's
        actuators = {w: (results[w].values if w in results else priors(base, w)) for w in ("ha", "eha")}
        try:
            results[g] = identify(records, g, prior, tolerance=a.tolerance, keep_response=not a.no_plots,
                                  actuators=actuators)
        except (IdentificationError, ParameterError) as exc:
            fail(f"{g}: {exc}")
        wall[g] = time.perf_counter() - t0
        r = results[g]
        missing = [e.symbol for e in r.estimates if not e.identified]
        print(f"{PROG}: {g}: {r.n_quantities - len(missing)} of {r.n_quantities} identified in {wall[g]:.1f} s"
              + (f"; NOT identified: {', '.join(missing)}" if missing else ""), file=sys.stderr, flush=True)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"cannot create output directory {str(out)!r}: {exc.strerror}")
    write_parameters(out / "identified.yaml", Path(base), results, ", ".join(map(str, dirs)), plant=a.plant)
    md = markdown(results, [str(d) for d in dirs], a.tolerance, wall)
    (out / "identification.md").write_text(md)
    doc = {"bags": [str(d) for d in dirs], "base": str(base), "tolerance": a.tolerance, "resolution": RESOLUTION,
           "groups": {g: {"estimates": [e.as_dict() for e in r.estimates], "derived": [e.as_dict() for e in r.derived],
                          "rank": r.rank, "quantities": r.n_quantities, "condition": r.condition,
                          "singular_values": r.singular_values, "windows": r.windows, "samples": r.samples,
                          "start": r.start, "equation_error": r.equation_error, "rms": r.rms,
                          "excitation": r.excitation, "passes": r.passes, "seconds": wall[g], "notes": r.notes,
                          "values": r.values, "identified_values": sorted(r.identified_values)}
                      for g, r in results.items()}}
    (out / "identification.json").write_text(json.dumps(_jsonable(doc), indent=2))
    if not a.no_plots:
        for g, r in results.items():
            plot(r, out / f"{g}.png")
    emit(md)
    incomplete = [f"{g}: {', '.join(e.symbol for e in r.estimates if not e.identified)}" for g, r in results.items()
                  if not r.complete]
    print(f"{PROG}: wrote {out}/identified.yaml, identification.md, identification.json"
          + ("" if a.no_plots else ", *.png"), file=sys.stderr)
    if incomplete:
        print(f"{PROG}: NOT identified (base values kept in identified.yaml): {'; '.join(incomplete)}",
              file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Console entry point: one-line errors, exit status 2 on bad input."""
    return cli(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["load_record", "write_parameters", "priors", "main", "BagError"]
