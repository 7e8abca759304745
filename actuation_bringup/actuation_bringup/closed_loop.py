"""closed_loop: record an off-nominal plant, identify it, give the controller the identified model, run again.

    closed_loop [--set NODE.PARAM=VALUE ...] [--controller integrated_fuzzy] [--scenarios square sine]
                [--duration 5] [--out DIR]

Every run is the distributed system (every node its own process), recorded:

1. the controller on the **nominal** plant, per scenario: the force fighting to come back to;
2. the **identification** scenario on the off-nominal plant (``--set``, default the HA's leakage
   doubled: ``ha_plant.ha.cylinder.leakage=2e-11``), PID controller, then ``identify`` on that bag
   (HA and EHA) writes ``identified.yaml``;
3. the controller on the off-nominal plant with its nominal model (**before**), per scenario;
4. the same with ``--params identified.yaml`` (**after**): the plants still read the base values
   plus ``--set``, the controller its identified ``sync_controller`` section.

``--set sync_controller.PARAM=VALUE`` sets the controller of the runs 1, 3 and 4 (not the identification's
PID), e.g. ``feedforward.leakage_pressure=common``, on the default off-nominal plant unless a plant parameter is
set too; its model (``ha.*``, ``eha.*``) is refused: it is nominal, then identified.

Writes ``report.md`` (and ``report.json``) with the force-fighting metrics of the three runs per
scenario, the ratio after/nominal, and the identified quantities; plus the bags, ``identified/``
and the analysis of each scenario. Exit status 0 when every run and the identification succeeded
(the report gives the verdict against the 10 % target), 1 otherwise; 2 for bad options (checked before the
first run).
"""
from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import difflib

from actuation_core.params import ParameterError, validate, yaml_value
from actuation_bringup.runner import PLANT_NODES, RunConfig, RunError, check_config, run_scenario
from sync_controller.controllers import CONTROLLERS
from sync_controller.specs import MODEL_PREFIXES, PARAMETER_SPECS

DEFAULT_SET = ("ha_plant.ha.cylinder.leakage=2e-11",)
CONTROLLER_NODE = "sync_controller"
#: metrics compared (keys of actuation_core.metrics.run_metrics)
METRICS = ("ef_peak_before_load", "ef_extremum_under_load", "ef_rms_under_load", "ef_rms")
TARGET = 0.10


def _parse_set(items: list[str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    nodes = {n for n, _ in PLANT_NODES} | {CONTROLLER_NODE}
    for item in items:
        target, eq, value = item.partition("=")
        node, dot, param = target.partition(".")
        if not (eq and dot and param and node in nodes):
            raise ValueError(f"--set {item!r}: expected NODE.PARAM=VALUE with NODE one of {', '.join(sorted(nodes))}")
        out.setdefault(node, {})[param] = yaml_value(value)
    return out


def _controller_problem(control: dict[str, Any]) -> str | None:
    """What sync_controller would refuse in ``control`` (its settings of --set), found before any run starts."""
    specs = {s.name: s for s in PARAMETER_SPECS}
    for name in control:
        if name not in specs:
            close = difflib.get_close_matches(name, specs, n=1)
            return (f"--set {CONTROLLER_NODE}.{name}: {CONTROLLER_NODE} declares no parameter of that name"
                    + (f"; did you mean '{close[0]}'?" if close else " (docs/interface.md lists them)"))
    try:
        validate([specs[n] for n in control], control, CONTROLLER_NODE)
    except ParameterError as exc:
        return f"--set: {exc}"
    return None


def _run(session: Path, name: str, say, **kw) -> Path:
    bag = session / name
    say(f"run {name} ...")
    res = run_scenario(RunConfig(record=bag, out_dir=session, quiet=True, **kw))
    if not res.ok:
        raise RunError(f"run {name} failed: {res.message}")
    say(f"run {name}: done (real-time factor {res.real_time_factor:.2f})")
    return bag


def main(argv: list[str] | None = None) -> int:
    from bags.analyze import analyze_bag  # noqa: PLC0415
    from bags.identify import main as identify  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="closed_loop", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", default=None, metavar="NODE.PARAM=VALUE",
                    help=f"the off-nominal plant (repeatable; default {DEFAULT_SET[0]}); sync_controller.PARAM: "
                         "the controller of every run but the identification's (not its model: ha.*, eha.*)")
    ap.add_argument("--controller", default="integrated_fuzzy", choices=CONTROLLERS)
    ap.add_argument("--scenarios", nargs="+", default=["square", "sine"])
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--out", type=Path, default=Path("bags_out"), help="parent of the session folder")
    a = ap.parse_args(argv)
    try:
        plant = _parse_set(a.set or list(DEFAULT_SET))
    except ValueError as exc:
        print(f"closed_loop: {exc}", file=sys.stderr)
        return 2
    control = plant.pop(CONTROLLER_NODE, {})
    model = sorted(k for k in control if k.startswith(MODEL_PREFIXES))
    if model:
        print(f"closed_loop: --set {CONTROLLER_NODE}.{model[0]}: the controller's model is nominal, then identified; "
              f"--set gives it other settings only (not {', '.join(p + '*' for p in MODEL_PREFIXES)})", file=sys.stderr)
        return 2
    why = _controller_problem(control)
    if why:
        print(f"closed_loop: {why}", file=sys.stderr)
        return 2
    if not plant:  # controller settings only: the default off-nominal plant
        plant = _parse_set(list(DEFAULT_SET))
    ctrl = {CONTROLLER_NODE: control} if control else {}
    try:  # every run's options, before the first of them starts
        for s in a.scenarios:
            check_config(RunConfig(scenario=s, controller=a.controller, duration=a.duration, extra={**plant, **ctrl}))
    except RunError as exc:
        print(f"closed_loop: {exc}", file=sys.stderr)
        return 2
    session = a.out / f"closed_loop-{datetime.now():%Y%m%d-%H%M%S}"
    session.mkdir(parents=True)

    def say(msg: str) -> None:
        print(f"closed_loop: {msg}", file=sys.stderr, flush=True)

    say(f"results in {session}; off-nominal plant: {plant}" + (f"; controller: {control}" if control else ""))
    common = dict(controller=a.controller, duration=a.duration)
    try:
        nominal = {s: _run(session, f"nominal-{s}", say, scenario=s, extra=ctrl, **common) for s in a.scenarios}
        ident = _run(session, "identification", say, scenario="identification", controller="pid", duration=5.0,
                     extra=plant)
        ident_dir = session / "identified"
        say("identify ...")
        rc = identify([str(ident), "--output-dir", str(ident_dir), "--groups", "ha", "eha"])
        if rc != 0:
            say(f"identify ended with status {rc}: see {ident_dir}/identification.md")
            return 1
        params = ident_dir / "identified.yaml"
        before = {s: _run(session, f"before-{s}", say, scenario=s, extra={**plant, **ctrl}, **common)
                  for s in a.scenarios}
        after = {s: _run(session, f"after-{s}", say, scenario=s, extra={**plant, **ctrl}, params_file=params,
                         **common) for s in a.scenarios}
    except RunError as exc:
        say(str(exc))
        return 1
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for s in a.scenarios:
        rows[s] = {label: analyze_bag(bags[s])[1] for label, bags in (("nominal", nominal), ("before", before),
                                                                       ("after", after))}
    doc = json.loads((ident_dir / "identification.json").read_text())
    lines = [f"# Closing the loop: {a.controller} on an off-nominal plant", "",
             "Off-nominal plant: " + ", ".join(f"`{n}.{k} = {v}`" for n, kv in plant.items() for k, v in kv.items())
             + f". Identified from `{ident}` (identification scenario, PID); the controller's `sync_controller` "
             f"section of `{params}` holds the identified models. Distributed runs of {a.duration:g} s."
             + ("" if not control else " Controller settings of the nominal, before and after runs: "
                + ", ".join(f"`{CONTROLLER_NODE}.{k} = {v}`" for k, v in control.items()) + "."), "",
             "| scenario | metric | nominal plant (N) | before: nominal model (N) | after: identified model (N) | "
             f"after / nominal | within {100 * TARGET:g} % |", "|---|---|---:|---:|---:|---:|---|"]
    verdict = {}
    for s, r in rows.items():
        for k in METRICS:
            nom, bef, aft = (r[x].get(k) for x in ("nominal", "before", "after"))
            ratio = abs(aft) / abs(nom) if nom else float("nan")
            ok = abs(ratio - 1.0) <= TARGET
            verdict[f"{s}/{k}"] = ok
            lines.append(f"| {s} | {k} | {nom:.0f} | {bef:.0f} | {aft:.0f} | {ratio:.3f} | {'yes' if ok else '**no**'} |")
    lines += ["", "Identified (HA):"]
    for e in doc["groups"]["ha"]["estimates"]:
        if e["identified"]:
            lines.append(f"- {e['symbol']} = {e['estimate']:.6g} {e['unit']} (95 % +-{100 * e['rel_halfwidth']:.2g} %), "
                         f"prior {e['prior']:.6g}")
    lines.append("")
    md = "\n".join(lines)
    (session / "report.md").write_text(md)
    (session / "report.json").write_text(json.dumps({"plant": plant, "controller_settings": control, "metrics": rows,
                                                     "within_target": verdict, "identified": str(params)}, indent=2))
    print(md)
    say(f"report {session / 'report.md'}: within {100 * TARGET:g} % of the nominal plant's force fighting in "
        f"{sum(verdict.values())} of {len(verdict)} metrics")
    return 0


if __name__ == "__main__":
    sys.exit(main())
