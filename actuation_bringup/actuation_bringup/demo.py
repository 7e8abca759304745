"""The main job: the Section 4 scenarios on the distributed plant, recorded, checked and analysed.

For each scenario (square load, sine load) and controller (PID baseline,
integrated fuzzy) it runs every node as its own process, records all traffic
to a bag, checks the run against the monolithic reference of the same
equations, and finally analyses all bags into a Table 6/7-style comparison
(Markdown, JSON, plots).
"""
from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path

import numpy as np

from sync_controller.controllers import CONTROLLERS
from actuation_bringup.monolithic import System, simulate
from actuation_bringup.runner import RunConfig, RunError, run_scenario


def fidelity(bag: Path, scenario: str, controller: str, duration: float) -> dict[str, float]:
    """Largest distance of the distributed run in ``bag`` to the monolithic reference, at any sample."""
    from bags.traces import load_trace  # noqa: PLC0415

    tr = load_trace(bag)
    ref = simulate(System.from_file(None, scenario), controller, duration=duration, coupling="exact")
    n = min(tr["t"].size, ref["t"].size)
    ef = tr["ha_force"][:n] - tr["eha_force"][:n]
    return {"samples": int(tr["t"].size), "expected_samples": int(ref["t"].size),
            "max_position_error_m": float(np.max(np.abs(tr["surface_position"][:n] - ref["surface_position"][:n]))),
            "max_force_fighting_error_N": float(np.max(np.abs(ef - ref["force_fighting"][:n]))),
            "peak_force_fighting_N": float(np.max(np.abs(ref["force_fighting"][:n])))}


#: the paper's published values, printed beside the measured ones for comparison (never used in a computation)
PAPER = {"square": {"table": 6, "pid": (8350.0, -6800.0), "integrated_fuzzy": (0.0, -1400.0)},
         "sine": {"table": 7, "pid": (8350.0, -4430.0), "integrated_fuzzy": (0.0, -400.0)}}


def paper_table(session: Path, scenarios: list[str], checks: dict) -> str:
    """Tables 6/7 of the paper next to the measured distributed runs, plus the fidelity checks."""
    lines = ["# Force fighting: distributed runs against the paper", ""]
    for scenario in scenarios:
        path = session / f"report-{scenario}" / "comparison.json"
        if not path.is_file():
            continue
        doc = json.loads(path.read_text())
        paper = PAPER.get(scenario, {})
        lines += [f"## {scenario} load (Table {paper.get('table', '-')})", "",
                  "| strategy | without load: peak \\|e_f\\| (N) | paper | with load: e_f (N) | paper | "
                  "reduction vs PID, with load | paper |", "|---|---:|---:|---:|---:|---:|---:|"]
        base = None
        for b in doc["bags"]:
            m = b["metrics"]
            ctrl = b["controller"]
            pp = paper.get(ctrl, (None, None))
            if base is None:
                base = m
            red = 100.0 * (1.0 - abs(m["ef_extremum_under_load"]) / abs(base["ef_extremum_under_load"]))
            p_red = (100.0 * (1.0 - abs(pp[1]) / abs(paper["pid"][1]))) if pp[1] is not None and "pid" in paper else None
            fmt = (lambda v: "-" if v is None else f"{v:.0f}")
            lines.append(f"| {ctrl} | {m['ef_peak_before_load']:.0f} | {fmt(pp[0])} | "
                         f"{m['ef_extremum_under_load']:.0f} | {fmt(pp[1])} | "
                         f"{'-' if b is doc['bags'][0] else f'{red:.1f} %'} | "
                         f"{'-' if b is doc['bags'][0] or p_red is None else f'{p_red:.1f} %'} |")
        lines.append("")
    lines += ["## Distributed run against the monolithic reference (same equations, one process)", "",
              "| run | samples | max \\|x_d error\\| (mm) | max \\|e_f error\\| (N) | real-time factor |",
              "|---|---:|---:|---:|---:|"]
    for run, f in checks.items():
        lines.append(f"| {run} | {f['samples']} | {f['max_position_error_m'] * 1e3:.2e} | "
                     f"{f['max_force_fighting_error_N']:.2f} | {f['real_time_factor']:.2f} |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("bags_out"), help="where bags and the report go")
    ap.add_argument("--scenarios", nargs="+", default=["square", "sine"])
    ap.add_argument("--controllers", nargs="+", default=list(CONTROLLERS))
    ap.add_argument("--duration", type=float, default=5.0)
    a = ap.parse_args(argv)
    session = a.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    session.mkdir(parents=True, exist_ok=True)
    print(f"demo: results in {session}", file=sys.stderr)
    bags: dict[tuple[str, str], Path] = {}
    checks = {}
    failed = []
    for scenario in a.scenarios:
        for controller in a.controllers:
            bag = session / f"{scenario}-{controller}"
            try:
                res = run_scenario(RunConfig(scenario=scenario, controller=controller, duration=a.duration,
                                             record=bag, out_dir=session))
            except RunError as exc:
                print(f"demo: {exc}", file=sys.stderr)
                return 2
            if not res.ok:  # not nominal: the demo's numbers must come from nominal runs only
                print(f"demo: {scenario}/{controller} {res.verdict.upper()}: {res.message}", file=sys.stderr)
                failed.append(f"{scenario}/{controller}")
                continue
            bags[(scenario, controller)] = bag
            f = fidelity(bag, scenario, controller, a.duration)
            f["real_time_factor"] = res.real_time_factor
            checks[f"{scenario}/{controller}"] = f
            print(f"demo: {scenario}/{controller}: bag {bag}; vs monolithic: max |dx_d| = "
                  f"{f['max_position_error_m'] * 1e3:.2e} mm, max |de_f| = {f['max_force_fighting_error_N']:.2f} N "
                  f"({100 * f['max_force_fighting_error_N'] / f['peak_force_fighting_N']:.3f} % of the peak); "
                  f"RTF {res.real_time_factor:.2f}", file=sys.stderr)
    (session / "fidelity.json").write_text(json.dumps(checks, indent=2))
    from bags.analyze import main as analyze  # noqa: PLC0415

    code = 0
    for scenario in a.scenarios:
        group = [bags[(scenario, c)] for c in a.controllers if (scenario, c) in bags]
        if group:
            code = max(code, analyze([*map(str, group), "--output-dir", str(session / f"report-{scenario}")]) or 0)
    summary = paper_table(session, a.scenarios, checks)
    (session / "report.md").write_text(summary)
    print(summary)
    print(f"demo: report {session / 'report.md'}; per scenario: {session}/report-<scenario>/comparison.md and "
          f"plots; bags in {session}", file=sys.stderr)
    if failed:
        print(f"demo: failed runs: {', '.join(failed)}", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":
    sys.exit(main())
