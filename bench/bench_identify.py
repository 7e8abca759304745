"""Identification time per bag and per parameter set, measured side by side in one run.

Records one distributed run of the identification scenario on a perturbed plant (or takes
``--bag``), then times, for each part (HA, EHA, surface): reading the bag, the equation-error
stage alone, and the whole identification on one bag and on the same bag given twice (the cost
per bag). Not a test: the numbers depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from actuation_core.params import default_params_file
from bags.identification import GROUPS, equation_error, identify, windows
from bags.identify import load_record, priors

from benchargs import count

PERTURBED = {"ha_plant": {"ha.servo_valve.flow_gain": 3.24, "ha.cylinder.leakage": 1.2e-11},
             "eha_plant": {"eha.motor.resistance": 0.294, "eha.cylinder.bulk_modulus": 9.6e8},
             "surface_plant": {"surface.mass": 720.0}}


def _time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bag", type=Path, help="an identification bag to use instead of recording one")
    ap.add_argument("--repeats", type=count(1), default=1)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bag = a.bag
        if bag is None:
            from actuation_bringup.runner import RunConfig, run_scenario  # noqa: PLC0415

            bag = Path(tmp) / "ident"
            res = run_scenario(RunConfig(scenario="identification", controller="pid", duration=5.0, record=bag,
                                         out_dir=Path(tmp), quiet=True, extra=PERTURBED))
            if not res.ok:
                raise SystemExit(f"bench: distributed run failed: {res.message}")
        groups = list(GROUPS)
        t_read = _time(lambda: load_record(bag, groups), a.repeats)
        rec = load_record(bag, groups)
        base = default_params_file()
        rows = []
        actuators = {w: priors(base, w) for w in ("ha", "eha")}
        for g in groups:
            prior = priors(base, g)
            wins = [(rec, x, y) for x, y in windows(rec, g)]
            t_ee = _time(lambda: equation_error(wins, g), a.repeats)
            one = [None]

            def run(records, keep=one):
                keep[0] = identify(records, g, prior, actuators=actuators)

            t1 = _time(lambda: run([rec]), a.repeats)
            t2 = _time(lambda: run([rec, rec]), a.repeats)
            r = one[0]
            rows.append((g, r.n_quantities, sum(e.identified for e in r.estimates), t_ee, t1, t2))
            if g in ("ha", "eha"):
                actuators[g] = r.values
    print(f"\nidentification of one 5 s bag ({rec.t.size} samples), median of {a.repeats}; reading the bag: "
          f"{t_read:.2f} s")
    print(f"{'part':8s} {'quantities':>10s} {'identified':>10s} {'eq. error s':>12s} {'1 bag s':>9s} {'2 bags s':>9s}"
          f" {'2 / 1':>6s} {'s per quantity':>15s}")
    for g, n, ok, t_ee, t1, t2 in rows:
        print(f"{g:8s} {n:10d} {ok:10d} {t_ee:12.3f} {t1:9.2f} {t2:9.2f} {t2 / t1:6.2f} {t1 / n:15.2f}")
    total = sum(r[4] for r in rows)
    print(f"all parts, one bag: {total + t_read:.1f} s (bag read {t_read:.2f} s); the equation-error stage is "
          f"{sum(r[3] for r in rows) / total * 100:.1f} % of it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
