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
from sync_controller.monolithic import System, simulate
from sync_controller.runner import RunConfig, RunError, run_scenario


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
            if not res.ok:
                print(f"demo: {scenario}/{controller} FAILED: {res.message}", file=sys.stderr)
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
            code |= analyze([*map(str, group), "--output-dir", str(session / f"report-{scenario}")]) or 0
    if failed:
        print(f"demo: failed runs: {', '.join(failed)}", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":
    sys.exit(main())
