"""``study``: uncertainty studies over plant parameters, on Dask (no ROS imports but the optional re-run).

A study runs every controller, on its *nominal* model, against many *plants* (the ``ha_plant`` /
``eha_plant`` parameters changed) on the monolithic reference, and reports per case the paper's
force-fighting measures (:mod:`actuation_core.metrics`), the reduction against the PID on the same
plant, the HA current saturation and the tracking error. Designs:

- ``oat``: one parameter at a time at each of its ``levels`` (factors on the nominal value) or
  ``values`` (set as they are, e.g. ``true``), every other parameter nominal; plus the nominal plant;
- ``grid``: every combination of the parameters' levels/values;
- ``monte_carlo``: ``samples`` plants, each parameter drawn independently (``uniform: [lo, hi]`` or
  ``normal: [mean, sigma]`` factors on the nominal value) from ``seed``.

The study file (YAML)::

    design: oat                     # oat | grid | monte_carlo
    scenarios: [square, sine]
    controllers: [pid, integrated_fuzzy, robust]   # the first is the baseline of the reductions;
                                    # or {label: X, controller: robust, set: {robust.adapt.ha: false}}
    duration: 5.0                   # simulated seconds
    seed: 1                         # monte_carlo draws
    samples: 1000                   # monte_carlo plants
    parameters:
      ha_leakage:                   # a label
        keys: [ha_plant.ha.cylinder.leakage]       # NODE.PARAM, as run --set
        levels: [0.8, 1.2]          # oat / grid
        uniform: [0.9, 1.1]         # monte_carlo
      inductance:
        keys: [eha_plant.eha.motor.model_inductance]
        values: [true]

One Dask task is one (plant, scenario): it runs every controller on that plant. Tasks run on a
``distributed.LocalCluster`` (``--workers``, default 2) or on an existing cluster
(``--scheduler ADDRESS``). Each finished case is appended to ``cases.jsonl`` in the output folder
at once, so a study that stops keeps what it finished (``--resume`` runs only the rest), and a
task lost with a dying worker is resubmitted (``--retries``). Results: ``cases.csv`` (one row per
plant, scenario and controller), ``study.json`` (the spec, the cases and a summary) and plots
(``tornado.png`` for ``oat``, ``distribution.png`` for the others). ``--rerun CASE`` re-runs chosen
cases distributed (every node its own process, :mod:`actuation_bringup.runner`) and reports their
distance to the reference. ``study report DIR... -o FILE`` writes the robustness report from studies.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import sys
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from actuation_core.params import ParameterError, default_params_file, load_section, yaml_value
from sync_controller.controllers import CONTROLLERS
from actuation_bringup.scenarios import SCENARIOS

__all__ = ["StudySpec", "Variant", "Case", "load_spec", "parse_spec", "make_cases", "run_case", "run_study", "main"]

DESIGNS = ("oat", "grid", "monte_carlo")
PLANT_NODES = ("ha_plant", "eha_plant", "surface_plant")
#: per-run metrics in the table, in column order
METRICS = ("ef_initial", "ef_under_load", "reduction", "initial_vs_baseline", "ha_saturation",
           "tracking_error_max", "tracking_error_rms", "ef_rms")


class StudyError(ValueError):
    """A study file or option is wrong (names the entry and what is accepted)."""


@dataclass(frozen=True)
class Parameter:
    """One uncertain plant parameter (or several keys changed together, e.g. K of both actuators)."""

    label: str
    keys: tuple[str, ...]
    levels: tuple[float, ...] = ()
    values: tuple[Any, ...] = ()
    uniform: tuple[float, float] | None = None
    normal: tuple[float, float] | None = None


@dataclass(frozen=True)
class Variant:
    """A controller of the study: ``label`` in the results, the registry name, its parameter changes."""

    label: str
    controller: str
    settings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class StudySpec:
    design: str
    scenarios: tuple[str, ...]
    variants: tuple[Variant, ...]
    parameters: tuple[Parameter, ...]
    duration: float = 5.0
    seed: int = 0
    samples: int = 0
    params_file: str | None = None
    source: dict = field(default_factory=dict)

    @property
    def controllers(self) -> tuple[str, ...]:
        """Labels of the controllers, baseline first."""
        return tuple(v.label for v in self.variants)


@dataclass(frozen=True)
class Case:
    """One plant: its id, what changed (label -> factor or value) and the overrides per node."""

    id: str
    changes: dict[str, Any]
    overrides: dict[str, dict[str, Any]]


def _pair(v: Any, where: str) -> tuple[float, float]:
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v)):
        raise StudyError(f"{where}: expected two numbers [a, b], got {v!r}")
    return float(v[0]), float(v[1])


def load_spec(path: str | Path, **overrides: Any) -> StudySpec:
    """Read and check a study file; ``overrides`` (e.g. ``samples=20``) replace its top-level entries."""
    path = Path(path)
    try:
        doc = yaml_value(path.read_text())
    except OSError as exc:
        raise StudyError(f"study file {path}: cannot be read: {exc}") from None
    if not isinstance(doc, Mapping):
        raise StudyError(f"study file {path}: expected a mapping at the top level")
    doc = dict(doc)
    given = {k: v for k, v in overrides.items() if v is not None}
    doc.update(given)
    cli = f" (with --{', --'.join(k.replace('_', '-') for k in given)} from the command line)" if given else ""
    return parse_spec(doc, f"study file {path}{cli}")


def parse_spec(doc: Mapping[str, Any], where: str = "study") -> StudySpec:
    """Check a study given as a mapping (the content of a study file, or ``study.json``'s ``spec``)."""
    design = doc.get("design")
    if design not in DESIGNS:
        raise StudyError(f"{where}: 'design' = {design!r}; expected one of {', '.join(DESIGNS)}")
    scenarios = tuple(doc.get("scenarios", ("square", "sine")))
    for s in scenarios:
        if s not in SCENARIOS:
            raise StudyError(f"{where}: scenario {s!r}; expected one of {', '.join(SCENARIOS)}")
    controllers = []
    for entry in doc.get("controllers", CONTROLLERS):
        c = {"label": entry, "controller": entry} if isinstance(entry, str) else entry
        if not (isinstance(c, Mapping) and c.get("controller") in CONTROLLERS and isinstance(c.get("label"), str)
                and isinstance(c.get("set", {}), Mapping)):
            raise StudyError(f"{where}: controller {entry!r}; expected one of {', '.join(CONTROLLERS)} or a mapping "
                             f"{{label: NAME, controller: ONE_OF_THEM, set: {{PARAM: VALUE}}}}")
        controllers.append(Variant(c["label"], c["controller"], dict(c.get("set", {}))))
    if not controllers:
        raise StudyError(f"{where}: 'controllers' is empty")
    if len({v.label for v in controllers}) != len(controllers):
        raise StudyError(f"{where}: controller labels must be unique")
    duration = doc.get("duration", 5.0)
    if not (isinstance(duration, (int, float)) and 0 < duration <= 600):
        raise StudyError(f"{where}: 'duration' = {duration!r}; expected seconds in (0, 600]")
    seed = doc.get("seed", 0)
    samples = doc.get("samples", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise StudyError(f"{where}: 'seed' = {seed!r}; expected a non-negative integer")
    if design == "monte_carlo" and not (isinstance(samples, int) and samples >= 1):
        raise StudyError(f"{where}: 'samples' = {samples!r}; a monte_carlo study needs an integer >= 1")
    raw = doc.get("parameters")
    if not isinstance(raw, Mapping) or not raw:
        raise StudyError(f"{where}: 'parameters' must map labels to their ranges")
    params = []
    plant = {node: load_section(Path(doc["params_file"]) if doc.get("params_file") else default_params_file(), node)
             for node in PLANT_NODES}
    for label, entry in raw.items():
        w = f"{where}: parameter {label!r}"
        if not isinstance(entry, Mapping):
            raise StudyError(f"{w}: expected a mapping with keys, levels/values, uniform/normal")
        mapped = [v for v in entry.get("values", ()) if isinstance(v, Mapping)]
        if mapped and len(entry.get("values", ())) != 1:
            raise StudyError(f"{w}: a mapping in 'values' ({{NODE.PARAM: value, ...}}) must be the only value")
        keys = tuple(entry.get("keys", () if mapped else (label,)))
        for key in keys + tuple(k for v in mapped for k in v):
            node, _, name = str(key).partition(".")
            if node not in PLANT_NODES or not (name in plant[node] or (mapped and name)):
                raise StudyError(f"{w}: key {key!r} is not a plant parameter (NODE.PARAM with NODE one of "
                                 f"{', '.join(PLANT_NODES)} and PARAM in the parameter file)")
        p = Parameter(label=str(label), keys=keys, levels=tuple(float(x) for x in entry.get("levels", ())),
                      values=tuple(entry.get("values", ())),
                      uniform=_pair(entry["uniform"], f"{w}: uniform") if "uniform" in entry else None,
                      normal=_pair(entry["normal"], f"{w}: normal") if "normal" in entry else None)
        if any(not (x > 0 and math.isfinite(x)) for x in p.levels):
            raise StudyError(f"{w}: levels {p.levels} must be positive factors")
        if design in ("oat", "grid") and not (p.levels or p.values):
            raise StudyError(f"{w}: a {design} study needs 'levels' (factors) or 'values'")
        if design == "monte_carlo" and p.uniform is None and p.normal is None and not p.values:
            raise StudyError(f"{w}: a monte_carlo study needs 'uniform: [lo, hi]', 'normal: [mean, sigma]' or "
                             f"'values' (drawn with equal probability)")
        if p.uniform is not None and not 0 < p.uniform[0] <= p.uniform[1]:
            raise StudyError(f"{w}: uniform {list(p.uniform)} must be factors 0 < lo <= hi")
        if p.normal is not None and not (p.normal[0] > 0 and p.normal[1] >= 0):
            raise StudyError(f"{w}: normal {list(p.normal)} must be a positive mean factor and sigma >= 0")
        params.append(p)
    return StudySpec(design=design, scenarios=scenarios, variants=tuple(controllers), parameters=tuple(params),
                     duration=float(duration), seed=seed, samples=int(samples or 0),
                     params_file=doc.get("params_file"), source=doc)


def _nominal(spec: StudySpec) -> dict[str, dict[str, Any]]:
    path = Path(spec.params_file) if spec.params_file else default_params_file()
    return {node: load_section(path, node) for node in PLANT_NODES}


def _apply(nominal: Mapping[str, Mapping[str, Any]], p: Parameter, change: Any,
           over: dict[str, dict[str, Any]]) -> None:
    """Write ``change`` of parameter ``p`` into ``over``: a factor on a numeric nominal value, a value
    as it is otherwise, or a mapping ``{NODE.PARAM: value}`` set as it is (e.g. a plant fault)."""
    if isinstance(change, Mapping):
        for key, value in change.items():
            node, _, name = str(key).partition(".")
            over.setdefault(node, {})[name] = value
        return
    for key in p.keys:
        node, _, name = key.partition(".")
        base = nominal[node][name]
        if isinstance(change, bool) or not isinstance(base, (int, float)) or isinstance(base, bool):
            value = change
        else:
            value = float(base) * float(change)
        over.setdefault(node, {})[name] = value


def make_cases(spec: StudySpec) -> list[Case]:
    """The plants of the study, in a fixed order (``monte_carlo``: drawn from ``spec.seed``)."""
    nominal = _nominal(spec)

    def case(cid: str, changes: dict[str, Any]) -> Case:
        over: dict[str, dict[str, Any]] = {}
        for p in spec.parameters:
            if p.label in changes:
                _apply(nominal, p, changes[p.label], over)
        return Case(cid, changes, over)

    out = [case("nominal", {})]
    if spec.design == "oat":
        for p in spec.parameters:
            for lv in p.levels:
                out.append(case(f"{p.label}@{lv:g}", {p.label: lv}))
            for v in p.values:
                out.append(case(p.label if isinstance(v, Mapping) else f"{p.label}={v}", {p.label: v}))
    elif spec.design == "grid":
        axes = [[(p.label, lv) for lv in p.levels] + [(p.label, v) for v in p.values] for p in spec.parameters]
        for i, combo in enumerate(itertools.product(*axes)):
            out.append(case(f"grid-{i:04d}", dict(combo)))
    else:
        rng = np.random.default_rng(spec.seed)
        for i in range(spec.samples):
            changes = {}
            for p in spec.parameters:  # fixed draw order: parameters in file order, every sample
                if p.uniform is not None:
                    changes[p.label] = float(rng.uniform(*p.uniform))
                elif p.normal is not None:
                    changes[p.label] = float(max(1e-6, rng.normal(*p.normal)))
                else:
                    changes[p.label] = p.values[int(rng.integers(len(p.values)))]
            out.append(case(f"mc-{i:05d}", changes))
    from actuation_bringup.monolithic import System  # noqa: PLC0415

    for c in out:  # every plant is valid before anything runs (names the parameter and its range)
        try:
            System.from_file(spec.params_file, spec.scenarios[0], overrides=c.overrides)
        except (ParameterError, ValueError) as exc:
            raise StudyError(f"case {c.id}: {exc}") from None
    return out


def run_case(case: Case, scenario: str, variants: Sequence[Variant | str], duration: float = 5.0,
             params_file: str | None = None) -> list[dict[str, Any]]:
    """Every controller on the plant of ``case`` in ``scenario`` (monolithic reference, exact coupling).

    Returns one row per controller; the first controller is the baseline of ``reduction``. Each row also
    says what the fault monitor did (:func:`actuation_bringup.monitor_study.monitor_row`: detections, the
    operating mode, how close each residual came to its threshold, and for a plant fault its detection).
    """
    from sync_controller.control import LIMIT_SPECS, Limits  # noqa: PLC0415
    from actuation_bringup.monitor_study import monitor_row  # noqa: PLC0415
    from actuation_bringup.monolithic import System, simulate, trace_metrics  # noqa: PLC0415

    rows = []
    for v in variants:
        v = Variant(v, v) if isinstance(v, str) else v
        over = {node: dict(vals) for node, vals in case.overrides.items()}
        over.setdefault("sync_controller", {}).update(v.settings)
        system = System.from_file(params_file, scenario, overrides=over)
        limit = Limits.from_values({k: x for k, x in system.controller_values.items()
                                    if k in {s.name for s in LIMIT_SPECS}}).servo_current
        ctrl = v.label
        t0 = time.perf_counter()
        seen: list = []

        def watch(sup: Any) -> None:  # the monitor's residuals, for the row
            if sup.monitor is not None:
                sup.monitor.record()
                seen.append(sup.monitor)

        tr = simulate(system, v.controller, duration=duration, observe=watch)
        m = trace_metrics(tr)
        ih = np.abs(tr["ha_current"][:-1])
        finite = bool(np.all(np.isfinite(tr["force_fighting"])))
        rows.append({"case": case.id, "scenario": scenario, "controller": ctrl,
                     "ef_initial": m["ef_peak_before_load"], "ef_under_load": m["ef_extremum_under_load"],
                     "ef_rms": m["ef_rms"], "ha_saturation": float(np.mean(ih >= limit * (1.0 - 1e-9))),
                     "tracking_error_max": m["reference_error_max"], "tracking_error_rms": m["reference_error_rms"],
                     "demand_error_rms": m["demand_error_rms"], "settling_time": m["settling_time_before_load"],
                     "finite": finite, **monitor_row(tr, seen[0] if seen else None, system, v.controller, duration),
                     "seconds": time.perf_counter() - t0, **{f"p.{k}": v for k, v in case.changes.items()}})
    base = rows[0]
    for r in rows:
        r["reduction"] = _reduction(base["ef_under_load"], r["ef_under_load"])
        r["initial_vs_baseline"] = (abs(r["ef_initial"]) / abs(base["ef_initial"])
                                    if base["ef_initial"] else None)
    return rows


def _reduction(base: float | None, other: float | None) -> float | None:
    from actuation_core.metrics import reduction  # noqa: PLC0415

    return reduction(base, other)


def _task(args: tuple) -> list[dict[str, Any]]:
    return run_case(*args)


class _Checkpoint:
    """``cases.jsonl``: one line per finished (case, scenario), written as soon as it is known."""

    def __init__(self, path: Path, resume: bool, spec: Mapping[str, Any] | None = None):
        self.path = path
        self.done: dict[tuple[str, str], list[dict]] = {}
        if path.exists() and not resume:
            raise StudyError(f"{path} exists: choose a new output folder or pass --resume")
        if spec is not None:  # the study that made the rows: its case ids hold for that study only
            self._check_spec(path.with_name(path.stem + ".spec.json"), _jsonable(spec), path.exists())
        if path.exists():
            for n, line in enumerate(path.read_text().splitlines(), 1):
                try:
                    rec = json.loads(line)
                    self.done[(rec["case"], rec["scenario"])] = rec["rows"]
                except (ValueError, KeyError):  # a torn last line from a killed study: that case runs again
                    print(f"study: {path}:{n}: incomplete record ignored", file=sys.stderr)
        self._fh = open(path, "a")

    @staticmethod
    def _check_spec(stamp: Path, spec: Any, resuming: bool) -> None:
        """A checkpoint is resumed only by the study that wrote it (same plants, seed, controllers, duration)."""
        if resuming and stamp.exists():
            old = json.loads(stamp.read_text())
            if old != spec:
                keys = sorted(k for k in set(old) | set(spec) if old.get(k) != spec.get(k)) \
                    if isinstance(old, dict) and isinstance(spec, dict) else ["its content"]
                raise StudyError(f"{stamp.parent / (stamp.name.removesuffix('.spec.json') + '.jsonl')}: written by "
                                 f"another study (it differs in {', '.join(keys)}): resuming would mix the results "
                                 f"of two studies; choose a new output folder")
            return
        stamp.write_text(json.dumps(spec, sort_keys=True))

    def add(self, case: str, scenario: str, rows: list[dict]) -> None:
        self.done[(case, scenario)] = rows
        self._fh.write(json.dumps({"case": case, "scenario": scenario, "rows": rows}) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


#: worker processes of the LocalCluster started without --scheduler
DEFAULT_WORKERS = 2


def cluster_workers(workers: int | None, scheduler: str | None) -> int:
    """The LocalCluster's worker count from ``--workers`` (None: not given); StudyError when it is given with
    ``--scheduler`` (that cluster has its own workers) or is below 1."""
    if workers is not None and scheduler:
        raise StudyError(f"--workers {workers} with --scheduler: the cluster at {scheduler} has its own workers; "
                         f"--workers sizes the LocalCluster started without --scheduler")
    workers = DEFAULT_WORKERS if workers is None else workers
    if workers < 1:
        raise StudyError(f"--workers {workers}: expected at least 1")
    return workers


@contextmanager
def dask_client(scheduler: str | None = None, workers: int = DEFAULT_WORKERS) -> Iterator[Any]:
    """A ``distributed.Client`` on the scheduler at ``scheduler``, or on a new loopback LocalCluster of
    ``workers`` single-threaded processes (closed on exit)."""
    from distributed import Client, LocalCluster  # noqa: PLC0415

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, ValueError, TypeError) as exc:  # unreachable, timed out, or not an address
            raise StudyError(f"--scheduler {scheduler}: no Dask scheduler reached there ({exc})") from None
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address="127.0.0.1:0", host="127.0.0.1")
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_study(spec: StudySpec, out: str | Path, scheduler: str | None = None, workers: int = DEFAULT_WORKERS,
              resume: bool = False, retries: int = 3, progress: bool = True,
              client: Any = None, only: Iterable[str] | None = None) -> dict[str, Any]:
    """Run ``spec`` on Dask; write ``cases.csv``, ``study.json``, ``cases.jsonl`` and plots into ``out``.

    ``client``: a ``distributed.Client`` to use (else one on ``scheduler`` or a new LocalCluster).
    ``only``: run (and report) only these case ids, e.g. ``("nominal",)``.
    Raises :class:`StudyError` if a task still fails after ``retries`` resubmissions.
    """
    from distributed import as_completed  # noqa: PLC0415

    out = Path(out)
    with ExitStack() as stack:
        if client is None and scheduler:  # an address given: reach it before anything is written
            client = stack.enter_context(dask_client(scheduler, workers))
        out.mkdir(parents=True, exist_ok=True)
        cases = make_cases(spec)
        if only is not None:
            keep = set(only)
            unknown = keep - {c.id for c in cases}
            if unknown:
                raise StudyError(f"no such case: {', '.join(sorted(unknown))}")
            cases = [c for c in cases if c.id in keep]
        ckpt = _Checkpoint(out / "cases.jsonl", resume, spec.source)
        todo = [(c, s) for c in cases for s in spec.scenarios if (c.id, s) not in ckpt.done]
        say = (lambda msg: print(f"study: {msg}", file=sys.stderr, flush=True))
        say(f"{spec.design}: {len(cases)} plants x {len(spec.scenarios)} scenarios x {len(spec.controllers)} "
            f"controllers; {len(todo)} tasks to run ({len(ckpt.done)} done before)")
        n_workers = 0
        t0 = time.perf_counter()
        stack.callback(ckpt.close)
        if todo and client is None:
            client = stack.enter_context(dask_client(scheduler, workers))
        if todo:
            n_workers = len(client.scheduler_info()["workers"])
            say(f"Dask scheduler {client.scheduler.address}, {n_workers} workers")
            by_key = {}
            tries: dict[tuple[str, str], int] = {}

            def submit(c: Case, s: str):
                f = client.submit(_task, (c, s, spec.variants, spec.duration, spec.params_file), pure=False)
                by_key[f.key] = (c, s)
                return f

            pending = as_completed([submit(c, s) for c, s in todo])
            bar = _progress(len(todo), progress)
            for fut in pending:
                c, s = by_key.pop(fut.key)
                try:
                    rows = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker (KilledWorker) or a failing case
                    n = tries.get((c.id, s), 0) + 1
                    tries[(c.id, s)] = n
                    if n > retries:
                        raise StudyError(f"case {c.id} / {s} failed {n} times: {type(exc).__name__}: {exc}") from exc
                    say(f"case {c.id} / {s}: {type(exc).__name__} ({exc}); resubmitted ({n}/{retries})")
                    pending.add(submit(c, s))
                    continue
                finally:
                    fut.release()
                ckpt.add(c.id, s, rows)
                bar.update(1)
            bar.close()
    return write_results(spec, cases, ckpt.done, out, wall_time=time.perf_counter() - t0, workers=n_workers)


def write_results(spec: StudySpec, cases: Sequence[Case], done: Mapping[tuple[str, str], list[dict]], out: Path,
                  wall_time: float | None = None, workers: int = 0) -> dict[str, Any]:
    """``cases.csv``, ``study.json`` and the plots from the finished (case, scenario) rows ``done``.

    A study with cases missing is written with ``"complete": false`` and the number done, and
    every report made from it says so.
    """
    present = [(c, s) for c in cases for s in spec.scenarios if (c.id, s) in done]
    rows = [r for c, s in present for r in done[(c.id, s)]]
    total = len(cases) * len(spec.scenarios)
    result = {"spec": _jsonable(spec.source), "design": spec.design, "cases": len({c.id for c, _ in present}),
              "rows": rows, "summary": summarise(spec, rows), "wall_time": wall_time, "workers": workers,
              "complete": len(present) == total, "tasks_done": len(present), "tasks_total": total}
    write_table(out / "cases.csv", rows)
    (out / "study.json").write_text(json.dumps(result, indent=1, default=str))
    plots(spec, rows, out)
    say = (lambda msg: print(f"study: {msg}", file=sys.stderr, flush=True))
    if not result["complete"]:
        say(f"INCOMPLETE: {len(present)} of {total} tasks done; the table and plots hold only those")
    bad = [r for r in rows if not r["finite"]]
    if bad:
        say(f"WARNING: {len(bad)} runs diverged (non-finite force fighting): {', '.join(r['case'] for r in bad[:5])}")
    return result


def summarise_checkpoint(spec: StudySpec, out: Path) -> dict[str, Any]:
    """Write the results of what ``out/cases.jsonl`` holds (a study still running or stopped)."""
    path = Path(out) / "cases.jsonl"
    if not path.exists():
        raise StudyError(f"{path} does not exist: nothing to summarise")
    ckpt = _Checkpoint(path, resume=True, spec=spec.source)
    ckpt.close()
    return write_results(spec, make_cases(spec), ckpt.done, Path(out))


def _progress(total: int, enabled: bool):
    from tqdm import tqdm  # noqa: PLC0415

    return tqdm(total=total, desc="study", unit="task", disable=not enabled, file=sys.stderr, mininterval=1.0)


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=str))


def write_table(path: Path, rows: list[dict[str, Any]]) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


def summarise(spec: StudySpec, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per scenario and controller: reduction quantiles, worst initial ratio, worst saturation."""
    out: dict[str, Any] = {}
    for s in spec.scenarios:
        for c in spec.controllers:
            sel = [r for r in rows if r["scenario"] == s and r["controller"] == c]
            red = np.array([r["reduction"] if r["reduction"] is not None else np.nan for r in sel], float)
            ini = np.array([r["initial_vs_baseline"] if r["initial_vs_baseline"] is not None else np.nan
                            for r in sel], float)
            sat = np.array([r["ha_saturation"] for r in sel], float)
            err = np.array([r["tracking_error_max"] if r["tracking_error_max"] is not None else np.nan for r in sel])
            worst = sel[int(np.nanargmin(red))]["case"] if np.any(np.isfinite(red)) else None
            # a run that diverged has no reduction (it drops out of the quantiles): worse than the baseline
            diverged = sum(not r["finite"] for r in sel)
            out[f"{s}/{c}"] = {
                "n": len(sel), "reduction_min": _q(red, 0), "reduction_p5": _q(red, 5),
                "reduction_median": _q(red, 50), "worst_case": worst,
                "worse_than_baseline": int(np.sum(red < 0)) + diverged, "diverged": diverged,
                "initial_ratio_max": _q(ini, 100), "ha_saturation_max": _q(sat, 100),
                "tracking_error_max": _q(err, 100), "nominal_reduction": next(
                    (r["reduction"] for r in sel if r["case"] == "nominal"), None)}
    return out


def _q(a: np.ndarray, q: float) -> float | None:
    a = a[np.isfinite(a)]
    return float(np.percentile(a, q)) if a.size else None


# -- plots ---------------------------------------------------------------------------------------

def plots(spec: StudySpec, rows: list[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    made = []
    if spec.design == "oat":
        made.append(tornado(spec, rows, out / "tornado.png"))
    made.append(distribution(spec, rows, out / "distribution.png"))
    return made


def tornado(spec: StudySpec, rows: list[dict[str, Any]], path: Path) -> Path:
    """One-at-a-time sensitivities: bars from the nominal reduction to the reduction at each level.

    One panel per scenario and non-baseline controller; parameters sorted by their largest swing
    (largest on top); values below -100 % are drawn at -100 % and written out.
    """
    import matplotlib.pyplot as plt  # noqa: PLC0415

    ctrls = [c for c in spec.controllers[1:]] or list(spec.controllers)
    n = len(spec.parameters)
    fig, axes = plt.subplots(len(spec.scenarios), len(ctrls), figsize=(4.6 * len(ctrls),
                             (0.42 * n + 1.3) * len(spec.scenarios)), squeeze=False)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    for i, s in enumerate(spec.scenarios):
        for j, c in enumerate(ctrls):
            ax = axes[i][j]
            red = {r["case"]: r["reduction"] for r in rows if r["scenario"] == s and r["controller"] == c}
            nom = red.get("nominal") or 0.0
            entries = []
            for p in spec.parameters:
                ids = [(f"{p.label}@{lv:g}", f"x{lv:g}") for lv in p.levels] + [
                    (p.label, "set") if isinstance(v, Mapping) else (f"{p.label}={v}", f"={v}") for v in p.values]
                vals = [(tag, red.get(cid)) for cid, tag in ids]
                swing = max((abs((v if v is not None else -1e9) - nom) for _, v in vals), default=0.0)
                entries.append((swing, p.label, vals))
            entries.sort(key=lambda e: e[0])
            tags = list(dict.fromkeys(tag for _, _, vals in entries for tag, _ in vals))
            seen: set[str] = set()
            for k, (_, label, vals) in enumerate(entries):
                for q, (tag, v) in enumerate(vals):
                    shown = -100.0 if v is None or v < -100.0 else v
                    ax.barh(k + (q - (len(vals) - 1) / 2) * 0.38, shown - nom, left=nom, height=0.36,
                            color=colours[tags.index(tag) % len(colours)], label=None if tag in seen else tag)
                    seen.add(tag)
                    if v is None or v < -100.0:
                        ax.text(-98, k + (q - (len(vals) - 1) / 2) * 0.38,
                                "diverged" if v is None else f"{v:.0f} %", va="center", fontsize=6, color="white")
            ax.axvline(nom, color="k", lw=0.8, ls="--")
            ax.set_xlim(-100, 100)
            ax.set_yticks(range(len(entries)), [e[1] for e in entries], fontsize=8)
            ax.set_title(f"{c}, {s} (nominal {nom:.1f} %)", fontsize=9)
            ax.set_xlabel("reduction of e_f under load vs PID on the same plant [%]", fontsize=8)
            ax.grid(axis="x", alpha=0.3)
            ax.legend(fontsize=7, loc="lower right", title="level", title_fontsize=7)
    fig.suptitle("One at a time: reduction at each parameter level (bars from the nominal value)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def distribution(spec: StudySpec, rows: list[dict[str, Any]], path: Path) -> Path:
    """Histogram of the reduction against the baseline per controller and scenario."""
    import matplotlib.pyplot as plt  # noqa: PLC0415

    ctrls = [c for c in spec.controllers[1:]] or list(spec.controllers)
    fig, axes = plt.subplots(1, len(spec.scenarios), figsize=(5.5 * len(spec.scenarios), 3.6), squeeze=False)
    for i, s in enumerate(spec.scenarios):
        ax = axes[0][i]
        for c in ctrls:
            red = np.array([r["reduction"] for r in rows if r["scenario"] == s and r["controller"] == c
                            and r["reduction"] is not None], float)
            if red.size:
                ax.hist(np.clip(red, -100, 100), bins=np.linspace(-100, 100, 81), alpha=0.6,
                        label=f"{c} (median {np.median(red):.1f} %, 5th pct {np.percentile(red, 5):.1f} %)")
        ax.set_title(f"{s}: {len([r for r in rows if r['scenario'] == s and r['controller'] == ctrls[0]])} plants",
                     fontsize=9)
        ax.set_xlabel("reduction of e_f under load vs PID on the same plant [%] (clipped at -100)", fontsize=8)
        ax.set_ylabel("plants", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- distributed re-run --------------------------------------------------------------------------

def rerun_distributed(spec: StudySpec, case_ids: Iterable[str], out: Path) -> list[dict[str, Any]]:
    """Re-run chosen cases with every node its own process and compare with the monolithic reference."""
    from bags.traces import load_trace  # noqa: PLC0415
    from actuation_bringup.monolithic import System, simulate  # noqa: PLC0415
    from actuation_bringup.runner import RunConfig, run_scenario  # noqa: PLC0415

    cases = {c.id: c for c in make_cases(spec)}
    report = []
    for cid in case_ids:
        if cid not in cases:
            raise StudyError(f"--rerun {cid!r}: no such case (e.g. {', '.join(list(cases)[:4])})")
        c = cases[cid]
        for s in spec.scenarios:
            for v in spec.variants:
                over = {node: dict(vals) for node, vals in c.overrides.items()}
                over.setdefault("sync_controller", {}).update(v.settings)
                bag = out / "rerun" / f"{cid}-{s}-{v.label}".replace("@", "_").replace("=", "_")
                res = run_scenario(RunConfig(scenario=s, controller=v.controller, duration=spec.duration, record=bag,
                                             out_dir=out / "rerun", quiet=True, extra=over,
                                             params_file=Path(spec.params_file) if spec.params_file else None))
                row = {"case": cid, "scenario": s, "controller": v.label, "ok": res.ok, "message": res.message}
                if res.ok:
                    tr = load_trace(bag)
                    ref = simulate(System.from_file(spec.params_file, s, overrides=over), v.controller,
                                   duration=spec.duration)
                    ef = tr["ha_force"] - tr["eha_force"]
                    row["max_position_error"] = float(np.max(np.abs(tr["surface_position"] - ref["surface_position"])))
                    row["max_ef_error"] = float(np.max(np.abs(ef - ref["force_fighting"])))
                    row["ef_peak_reference"] = float(np.max(np.abs(ref["force_fighting"])))
                    row["within_bounds"] = bool(row["max_position_error"] < 1e-4
                                                and row["max_ef_error"] < 0.02 * row["ef_peak_reference"])
                report.append(row)
                print(f"study: rerun {cid} / {s} / {v.label}: {json.dumps(row)}", file=sys.stderr, flush=True)
    (out / "rerun.json").write_text(json.dumps(report, indent=1))
    return report


# -- command line --------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="study", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a study file")
    r.add_argument("spec", type=Path, help="study file (YAML, see the module doc)")
    r.add_argument("-o", "--out", type=Path, required=True, help="output folder (new, or with --resume)")
    r.add_argument("--scheduler", help="address of an existing Dask scheduler (default: a LocalCluster)")
    r.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default 2; not with "
                                                              "--scheduler: that cluster has its own)")
    r.add_argument("--seed", type=int, help="replace the study file's seed")
    r.add_argument("--samples", type=int, help="replace the study file's number of Monte Carlo plants")
    r.add_argument("--resume", action="store_true", help="keep the cases already in OUT/cases.jsonl")
    r.add_argument("--retries", type=int, default=3, help="resubmissions of a lost or failed task (default 3)")
    r.add_argument("--rerun", action="append", default=[], metavar="CASE",
                   help="also re-run this case distributed (every node its own process) and compare")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--summarise", action="store_true",
                   help="run nothing: write the table, JSON and plots of what OUT/cases.jsonl holds (marked "
                        "incomplete if cases are missing; exit 1 then)")
    rep = sub.add_parser("report", help="write the robustness report from finished studies")
    rep.add_argument("studies", type=Path, nargs="+", help="output folders of study run")
    rep.add_argument("-o", "--output", type=Path, required=True, help="Markdown file to write")
    a = ap.parse_args(argv)
    try:
        if a.command == "report":
            from actuation_bringup.robustness_report import write_report  # noqa: PLC0415

            try:
                write_report(a.studies, a.output)
            except (ValueError, OSError) as exc:  # before: a traceback
                raise StudyError(f"report: {exc}") from None
            print(f"study: report written to {a.output}", file=sys.stderr)
            return 0
        a.workers = cluster_workers(a.workers, a.scheduler)
        if a.retries < 0:
            raise StudyError(f"--retries {a.retries}: expected 0 or more resubmissions")
        spec = load_spec(a.spec, seed=a.seed, samples=a.samples)
        if a.samples is not None and spec.design != "monte_carlo":
            raise StudyError(f"--samples {a.samples}: only a monte_carlo study draws plants; {a.spec} is a "
                             f"{spec.design} study (its plants are its levels)")
        ids = {c.id for c in make_cases(spec)}
        unknown = [c for c in a.rerun if c not in ids]
        if unknown:  # before hours of study, not after
            raise StudyError(f"--rerun {', '.join(unknown)}: no such case (cases: {', '.join(sorted(ids)[:6])}, ...)")
        if a.summarise:
            res = summarise_checkpoint(spec, a.out)
            print(json.dumps(res["summary"], indent=1))
            return 0 if res["complete"] else 1
        res = run_study(spec, a.out, scheduler=a.scheduler, workers=a.workers, resume=a.resume, retries=a.retries,
                        progress=not a.no_progress)
        if a.rerun:
            rr = rerun_distributed(spec, a.rerun, a.out)
            failed = [x for x in rr if not x["ok"] or not x.get("within_bounds")]
            if failed:
                print(f"study: FAILED: {len(failed)} distributed re-runs failed or left the reference bounds "
                      f"(see {a.out / 'rerun.json'})", file=sys.stderr)
                return 1
    except (StudyError, ParameterError) as exc:
        print(f"study: {exc}", file=sys.stderr)
        return 2
    for key, s in res["summary"].items():
        print(f"{key:28s} reduction median {_fmt(s['reduction_median'])} %, 5th pct {_fmt(s['reduction_p5'])} %, "
              f"min {_fmt(s['reduction_min'])} % ({s['worst_case']}), initial/baseline max "
              f"{_fmt(s['initial_ratio_max'], 3)}, HA saturation max {_fmt(s['ha_saturation_max'], 3)}")
    print(f"study: {res['cases']} plants in {res['wall_time']:.1f} s; table {a.out / 'cases.csv'}, "
          f"{a.out / 'study.json'}", file=sys.stderr)
    bad = [r for r in res["rows"] if not r["finite"]]
    return 1 if bad else 0


def _fmt(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


if __name__ == "__main__":
    sys.exit(main())
