"""The robustness report (docs/robustness.md) from finished studies (no ROS imports).

``study report OAT_DIR ABLATION_DIR MC_DIR -o docs/robustness.md`` reads each folder's
``study.json`` (written by ``study run``) and writes the Markdown report, with the plots copied
made again from the studies' rows next to it (``<report stem>/``). The study folders are recognised by their content: the
Monte Carlo study by its design, the one-at-a-time study of the registry's controllers, and any
one-at-a-time study with controller variants (``{label, controller, set}``) as the ablation.
Every number in the report is read from the studies; nothing is typed in.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from sync_controller.controllers import CONTROLLERS
from actuation_bringup.study import distribution, parse_spec, tornado

__all__ = ["write_report", "TARGETS"]

#: the issue's targets: (key, text, scenario, measure, comparison, threshold)
TARGETS = (
    ("oat_square", "one at a time: reduction vs PID, square", "square", "reduction_min", ">=", 79.0),
    ("oat_sine", "one at a time: reduction vs PID, sine", "sine", "reduction_min", ">=", 90.0),
    ("oat_initial", "one at a time: initial e_f / PID's", None, "initial_ratio_max", "<=", 0.05),
    ("oat_saturation", "one at a time: HA current saturated, fraction of steps", None, "ha_saturation_max", "<=",
     0.01),
    ("mc_median_square", "Monte Carlo: median reduction, square", "square", "reduction_median", ">=", 85.0),
    ("mc_median_sine", "Monte Carlo: median reduction, sine", "sine", "reduction_median", ">=", 93.0),
    ("mc_p5_square", "Monte Carlo: 5th percentile, square", "square", "reduction_p5", ">=", 70.0),
    ("mc_p5_sine", "Monte Carlo: 5th percentile, sine", "sine", "reduction_p5", ">=", 85.0),
    ("mc_worse", "Monte Carlo: plants worse than PID", None, "worse_than_baseline", "<=", 0),
)


#: the study files' ``report:`` entry -> the part of the report it feeds
ROLES = {"one_at_a_time": "oat", "ablation": "ablation", "monte_carlo": "mc", "issue_table": "issue"}


def _load(dirs: Iterable[Path]) -> dict[str, tuple[Path, dict]]:
    found: dict[str, tuple[Path, dict]] = {}
    for d in dirs:
        path = Path(d) / "study.json"
        if not path.is_file():
            raise ValueError(f"{d}: no study.json (run `study run ... -o {d}` first)")
        try:
            res = json.loads(path.read_text())
            labels = {r["controller"] for r in res["rows"]}
            role = res["spec"].get("report")
            if "design" not in res:
                raise KeyError("design")
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"{path}: not a finished study's result ({type(exc).__name__}: {exc}); run `study run "
                             f"... -o {d}` again, or `study run ... -o {d} --summarise`") from None
        if role in ROLES:
            kind = ROLES[role]
        elif res["design"] == "monte_carlo":
            kind = "mc"
        elif res["design"] == "oat" and labels <= set(CONTROLLERS):
            kind = "oat"
        elif res["design"] == "oat":
            kind = "ablation"
        else:
            kind = res["design"]
        if kind in found:
            raise ValueError(f"{d} and {found[kind][0]} are both a {kind} study: give one of each")
        if not res.get("complete", True):
            res["incomplete_note"] = (f"**INCOMPLETE: {res['tasks_done']} of {res['tasks_total']} (plant, scenario) "
                                      f"runs were finished when this report was written; the numbers below hold "
                                      f"only those.**")
        found[kind] = (Path(d), res)
    return found


def _measure(res: dict, controller: str, scenario: str | None, measure: str) -> float | None:
    summ = res["summary"]
    scen = [scenario] if scenario else sorted({k.split("/")[0] for k in summ})
    vals = [summ[f"{s}/{controller}"][measure] for s in scen if f"{s}/{controller}" in summ]
    vals = [v for v in vals if v is not None]
    if not vals:
        return None
    if measure in ("initial_ratio_max", "ha_saturation_max", "worse_than_baseline", "tracking_error_max"):
        return max(vals)
    return min(vals)


def _ok(value: float | None, op: str, threshold: float) -> str:
    if value is None:
        return "n/a"
    return "yes" if (value >= threshold if op == ">=" else value <= threshold) else "**no**"


def _f(x: Any, digits: int = 1, scale: float = 1.0) -> str:
    if x is None:
        return "n/a"
    return f"{x * scale:.{digits}f}"


def _fmt_target(key: str, value: float | None) -> str:
    if value is None:
        return "n/a"
    if key in ("oat_initial", "oat_saturation"):
        return f"{value * 100:.1f} %"
    if key == "mc_worse":
        return f"{int(value)}"
    return f"{value:.1f} %"


def targets_table(found: dict, controllers: Sequence[str]) -> list[str]:
    lines = ["| target | threshold | " + " | ".join(f"`{c}`" for c in controllers) + " | met by the last |",
             "|---|---|" + "---|" * len(controllers) + "---|"]
    for key, text, scen, measure, op, thr in TARGETS:
        study = found.get("mc" if key.startswith("mc") else "oat")
        if study is None:
            continue
        res = study[1]
        vals = [_measure(res, c, scen, measure) if any(r["controller"] == c for r in res["rows"]) else None
                for c in controllers]
        thr_s = (f"{op} {thr * 100:g} %" if key in ("oat_initial", "oat_saturation")
                 else f"{op} {thr:g}" + ("" if key == "mc_worse" else " %"))
        verdict = _ok(vals[-1], op, thr)
        if not res.get("complete", True):
            text += f" (INCOMPLETE: {res['tasks_done']} of {res['tasks_total']} runs)"
            verdict = f"{verdict} so far, not final"
        diverged = sum(res["summary"].get(f"{sc}/{controllers[-1]}", {}).get("diverged", 0)
                       for sc in ([scen] if scen else sorted({k.split("/")[0] for k in res["summary"]})))
        if diverged:  # their quantiles leave them out: the target cannot be met
            text += f" ({diverged} runs of `{controllers[-1]}` diverged)"
            verdict = "**no**"
        lines.append(f"| {text} | {thr_s} | " + " | ".join(_fmt_target(key, v) for v in vals) + f" | {verdict} |")
    oat = found.get("oat")
    if oat is not None:
        res = oat[1]
        for scen in ("square", "sine"):
            nom = {c: res["summary"].get(f"{scen}/{c}", {}).get("nominal_reduction") for c in controllers}
            if None in (nom.get("integrated_fuzzy"), nom.get(controllers[-1])):
                continue
            diff = nom[controllers[-1]] - nom["integrated_fuzzy"]
            lines.append(f"| nominal plant: reduction, {scen} (no worse than integrated_fuzzy by > 2 points) | "
                         f">= {nom['integrated_fuzzy'] - 2:.1f} % | "
                         + " | ".join(_f(nom[c]) + " %" for c in controllers)
                         + f" | {'yes' if diff >= -2 else '**no**'} ({diff:+.1f} points) |")
        settle = {r["controller"]: r.get("settling_time") for r in res["rows"]
                  if r["case"] == "nominal" and r["scenario"] == "square"}
        err = {r["controller"]: r.get("tracking_error_max") for r in res["rows"]
               if r["case"] == "nominal" and r["scenario"] == "square"}
        lines.append("| nominal plant: settling time (2 %) of the 30 mm step (the price, no target) | - | "
                     + " | ".join(f"{_f(settle.get(c), 3)} s" for c in controllers) + " | - |")
        lines.append("| nominal plant: max \\|X_tr - x_d\\| (PID: its reference is the step itself) | - | "
                     + " | ".join(f"{_f(err.get(c), 2, 1e3)} mm" for c in controllers) + " | - |")
    return lines


def oat_table(res: dict, controllers: Sequence[str]) -> list[str]:
    cases = []
    for r in res["rows"]:
        if r["case"] not in cases:
            cases.append(r["case"])
    by = {(r["case"], r["scenario"], r["controller"]): r for r in res["rows"]}
    head = "| plant (controllers nominal) | " + " | ".join(
        f"`{c}` square / sine | `{c}` initial" for c in controllers[1:]) + " | PID e_f square / sine |"
    lines = [head, "|---|" + "---|---|" * (len(controllers) - 1) + "---|"]
    for case in cases:
        cells = []
        for c in controllers[1:]:
            sq, si = by.get((case, "square", c)), by.get((case, "sine", c))
            red = f"{_f(sq and sq['reduction'])} / {_f(si and si['reduction'])} %"
            sat = max((x["ha_saturation"] for x in (sq, si) if x), default=0.0)
            if sat > 0.01:
                red += f" (HA saturated {sat * 100:.0f} %)"
            ini = sq and sq["initial_vs_baseline"]
            cells += [red, f"{_f(ini, 1, 100)} %"]
        p_sq, p_si = by.get((case, "square", controllers[0])), by.get((case, "sine", controllers[0]))
        cells.append(f"{_f(p_sq and p_sq['ef_under_load'], 0)} / {_f(p_si and p_si['ef_under_load'], 0)} N")
        switched = sorted({(r["controller"], r["scenario"], r["mode_switch_time"]) for r in res["rows"]
                           if r["case"] == case and r.get("mode_switch_time") is not None})
        note = (" (the fault monitor switched to active/passive: " + ", ".join(
            f"{c} {s} at {t:.3f} s" for c, s, t in switched) + "; e_f is then the active actuator's load, "
            "not force fighting)") if switched else ""
        lines.append(f"| {case}{note} | " + " | ".join(cells) + " |")
    return lines


def ablation_table(res: dict) -> list[str]:
    labels = []
    for r in res["rows"]:
        if r["controller"] not in labels:
            labels.append(r["controller"])
    summ = res["summary"]
    lines = ["| variant | changed | worst reduction square / sine | nominal square / sine | worst initial / PID | "
             "max HA saturation | max tracking error | settling time (2 %), nominal |", "|---|---|---|---|---|---|---|---|"]
    settle = {r["controller"]: r.get("settling_time") for r in res["rows"]
              if r["case"] == "nominal" and r["scenario"] == "square"}
    changes = {v["label"] if isinstance(v, dict) else v: (v.get("set", {}) if isinstance(v, dict) else {})
               for v in res["spec"].get("controllers", [])}
    for lab in labels[1:]:
        sq, si = summ.get(f"square/{lab}", {}), summ.get(f"sine/{lab}", {})
        what = ", ".join(f"`{k}: {v}`" for k, v in changes.get(lab, {}).items()) or "(the design)"
        ini = max((x for x in (sq.get("initial_ratio_max"), si.get("initial_ratio_max")) if x is not None),
                  default=None)
        sat = max(sq.get("ha_saturation_max") or 0, si.get("ha_saturation_max") or 0)
        err = max(sq.get("tracking_error_max") or 0, si.get("tracking_error_max") or 0)
        lines.append(f"| `{lab}` | {what} | {_f(sq.get('reduction_min'))} / {_f(si.get('reduction_min'))} % "
                     f"({sq.get('worst_case')}) | {_f(sq.get('nominal_reduction'))} / "
                     f"{_f(si.get('nominal_reduction'))} % | {_f(ini, 1, 100)} % | {sat * 100:.1f} % | "
                     f"{err * 1e3:.2f} mm | {_f(settle.get(lab), 3)} s |")
    return lines


def mc_table(res: dict, controllers: Sequence[str]) -> list[str]:
    lines = ["| controller | scenario | plants | median | 5th percentile | minimum (plant) | worse than PID | "
             "max initial / PID | max HA saturation |", "|---|---|---|---|---|---|---|---|---|"]
    for c in controllers[1:]:
        for s in ("square", "sine"):
            x = res["summary"].get(f"{s}/{c}")
            if not x:
                continue
            lines.append(f"| `{c}` | {s} | {x['n']} | {_f(x['reduction_median'])} % | {_f(x['reduction_p5'])} % | "
                         f"{_f(x['reduction_min'])} % ({x['worst_case']}) | {x['worse_than_baseline']} | "
                         f"{_f(x['initial_ratio_max'], 1, 100)} % | {_f(x['ha_saturation_max'], 1, 100)} % |")
    return lines


def write_report(dirs: Sequence[Path], output: Path) -> Path:
    """Write the report from the study folders ``dirs`` to ``output`` (plots into ``output``'s stem folder)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    found = _load(dirs)
    output = Path(output)
    fig_dir = output.parent / output.stem
    fig_dir.mkdir(parents=True, exist_ok=True)
    controllers = [c for c in CONTROLLERS if any(c in {r["controller"] for r in res["rows"]}
                                                 for _, res in found.values())]
    out = ["# Robustness of the synchronisation controllers", "",
           "Generated by `study report` from the studies below; every number is measured (monolithic reference, "
           "exact coupling, 1 kHz, controllers on their nominal model, the plant changed). Regenerate with:", "",
           "```sh"]
    for kind in ("oat", "issue", "ablation", "mc"):
        if kind in found:
            out.append(f".venv/lib/actuation_bringup/study run actuation_bringup/config/study_{kind}.yaml "
                       f"-o study_out/{kind}")
    out += [".venv/lib/actuation_bringup/study report " + " ".join(f"study_out/{k}" for k in ("oat", "issue", "ablation", "mc")
                                                                  if k in found) + f" -o docs/{output.name}",
            "```", "",
            "Reduction = `100 (1 - |e_f extremum under load| / |PID's on the same plant|)`; initial = peak |e_f| "
            "before the load acts, relative to the PID's on the same plant; HA saturation = fraction of control "
            "steps with |I_s| at its 0.1 A limit; tracking error = max |X_tr - x_d| (each controller's own "
            "reference). The controller design is in [controller.md](controller.md) (integrated fuzzy) and "
            "`sync_controller/sync_controller/robust.py` (robust).", "",
            "## Why the integrated fuzzy controller is fragile, and what the robust one does", "",
            "The integrated fuzzy controller's feed-forward (Eq. 10 and its EHA analogue) cancels the "
            "leakage and valve terms exactly on the measured pressure. At the 5 MPa each cylinder carries "
            "under 15 kN, Table 5 gives a leakage flow C_l P / A of 35 mm/s of rod velocity and a valve term "
            "K_c P / A of 60 mm/s (computed, not measured); a 10-20 % error in those coefficients is a velocity difference of millimetres per second "
            "between two rods that K = 1e8 N/m holds together, i.e. kN of force fighting within "
            "milliseconds, which the FFTC (a slow loop, tuned for an exact feed-forward) does not catch. An "
            "over-estimated K_c or leakage also turns the cancellation into net positive pressure feedback "
            "(limit cycles, HA current saturation).", "",
            "`robust` (`sync_controller/sync_controller/robust.py`, parameters `robust.*`):", "",
            "1. every loop produces a rod velocity; each actuator's inverse model turns it into current "
            "or voltage, so the two position-loop integrators push the rods at the same speed;",
            "2. the HA inverse model (1/(K_i K_q), V/(4 E K_i K_q), (K_c + C_l)/(K_i K_q)) is estimated "
            "online by recursive least squares with forgetting on filtered command, rod velocity and "
            "pressure (the plant's own equation, linear in the unknowns), bounded to [0.5, 2] x nominal, "
            "updated only with excitation and without saturation; the EHA model stays nominal (its "
            "estimate is biased by the unmodelled armature inductance, see `eha_estimation` below);",
            "3. the pressure terms are applied at 0.9 of their estimate, so an error never removes all of "
            "the valve's natural pressure feedback;",
            "4. a PI on e_f with a velocity output acts on the HA alone (the valve acts at once, the motor "
            "lags by its mechanical and electrical time constants);",
            "5. a 30 ms first-order prefilter on the demand ahead of the trajectory generator: the reference "
            "velocity starts smoothly and the estimator has learnt K_q before the rods move fast.", "",
            "The ablation table at the end measures each of these choices; its `force_gain_half` and "
            "`force_gain_x2` rows measure the force loop's gain margin on these plants, and the "
            "`no_estimation` row what a +20 % K_q (a 20 % higher HA loop gain) does to that loop without "
            "the estimator.", "",
            "## Targets", ""]
    out += targets_table(found, controllers)
    out.append("")
    def section(key: str, title: str, intro: Callable[[dict], list[str]], table: Callable[[dict], list[str]],
                plot: Callable | None = None) -> None:
        """One study's section: title, intro, the note of an incomplete study, its table, its plot."""
        if key not in found:
            return
        res = found[key][1]
        out.extend([f"## {title}", "", *intro(res), ""])
        if res.get("incomplete_note"):
            out.extend([res["incomplete_note"], ""])
        out.extend(table(res))
        if plot is not None:
            plot(parse_spec(res["spec"]), res["rows"], fig_dir / f"{plot.__name__}.png")
            out.extend(["", f"![{plot.__name__}]({output.stem}/{plot.__name__}.png)"])
        out.append("")

    section("oat", "One parameter at a time (+-20 %, and the armature inductance modelled)",
            lambda res: [f"{res['cases']} plants, {len(res['rows'])} runs{_wall(res)}"
                         + (f" on {res['workers']} Dask workers." if res.get("workers") else ".")],
            lambda res: oat_table(res, controllers), tornado)
    section("issue", "The plants of the issue's table",
            lambda res: ["The plant changes of issue 11's table (controllers on their nominal model), for every "
                         "controller:"],
            lambda res: oat_table(res, controllers))
    section("mc", "Monte Carlo",
            lambda res: [f"{res['cases'] - 1} plants (plus the nominal one), every parameter independently uniform "
                         f"{_ranges(res['spec'])}, seed {res['spec'].get('seed')} (the controller was tuned on the "
                         f"one-at-a-time plants, not on these draws){_wall(res)}."],
            lambda res: mc_table(res, controllers), distribution)
    section("ablation", "What each design choice bought",
            lambda res: ["The robust controller with one choice undone at a time, on the one-at-a-time plants "
                         "(worst case over the plants; the worst plant in brackets):"],
            ablation_table)
    output.write_text("\n".join(out) + "\n")
    return output


def _wall(res: dict) -> str:
    return f", {res['wall_time']:.0f} s" if res.get("wall_time") else ""


def _ranges(spec: dict) -> str:
    rng = {tuple(v.get("uniform", ())) for v in spec.get("parameters", {}).values() if isinstance(v, dict)}
    if len(rng) == 1:
        lo, hi = next(iter(rng))
        return f"in [{lo:g}, {hi:g}] x nominal"
    return "as in the study file"
