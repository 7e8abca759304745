"""Per-step timing marks of one process, for the benchmarks' per-process and per-hop breakdown (no ROS imports).

Off unless the environment variable ``ACTUATION_STEP_TRACE`` names a directory: then each node of the
lock-step marks, per exchange step ``j``, when its inputs of that step were complete (``in``) and when it
had published its outputs (``out``), with ``time.monotonic_ns()`` and the process's CPU time
(``time.process_time_ns()``, every thread of the process: rclpy and the DDS threads too), and writes
``<dir>/<node>.npz`` when it exits. ``bench/bench_floor.py`` reads them after the run.

Step ``j`` of each node (the chain of one exchange step: two sequential hops, surface -> controller ->
surface, and the actuators' path surface -> actuators -> surface beside it):

- ``surface_plant`` ``out`` j: the trajectory of the step ending at t_j published (the three states at t_j,
  ``/clock`` and the load follow at once);
  ``in`` j: both force maps and the command of the step starting at t_j there (the solve of that step follows);
- ``ha_plant`` / ``eha_plant`` ``in`` j: the trajectory ending at t_j (and the command of the step before) there;
  ``out`` j: its maps of the step starting at t_j published;
- ``sync_controller`` ``in`` j: the three states at t_j there; ``out`` j: the command of the step starting at t_j
  published.

Marks from several processes compare only on one host (one monotonic clock): a benchmark tool, never used by the
nodes to talk to each other.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

__all__ = ["ENV", "PARTS", "StepTrace", "load_traces", "breakdown"]

#: the environment variable that turns tracing on (a directory to write the traces into)
ENV = "ACTUATION_STEP_TRACE"

#: the parts of one step :func:`breakdown` gives: the critical path, then the actuators' path beside it
PARTS = ("hop1", "controller", "hop2", "surface", "step", "step mean", "trajectory hop", "actuators",
         "map after command")


class StepTrace:
    """The marks of one process; :meth:`from_env` gives None when tracing is off."""

    def __init__(self, name: str, directory: Path) -> None:
        self.name, self.directory = name, Path(directory)
        self.marks: dict[str, list[tuple[int, int, int]]] = {"in": [], "out": []}

    @classmethod
    def from_env(cls, name: str) -> "StepTrace | None":
        d = os.environ.get(ENV)
        return cls(name, Path(d)) if d else None

    def mark(self, event: str, j: int) -> None:
        self.marks[event].append((j, time.monotonic_ns(), time.process_time_ns()))

    def write(self) -> Path:
        import numpy as np  # noqa: PLC0415 - here, not at import: the recorder imports this module and no numpy

        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"{self.name}.npz"
        np.savez(path, **{e: np.array(v, dtype=np.int64).reshape(-1, 3) for e, v in self.marks.items()})
        return path


def load_traces(directory: Path) -> dict[str, dict[str, np.ndarray]]:
    """``{node: {"in": (n, 3), "out": (n, 3)}}`` of every trace in ``directory`` (columns: step, wall ns, CPU ns).
    A step marked twice (a new run on the same node) keeps its last mark."""
    import numpy as np  # noqa: PLC0415

    out = {}
    for f in sorted(Path(directory).glob("*.npz")):
        with np.load(f) as z:
            out[f.stem] = {e: z[e] for e in z.files}
    return out


def _by_step(a: np.ndarray, col: int) -> dict[int, int]:
    return {int(j): int(v) for j, v in zip(a[:, 0], a[:, col])}


def breakdown(traces: dict[str, dict[str, np.ndarray]], skip: int = 100) -> dict[str, float]:
    """Median times [s] of the parts of one exchange step, over the steps every node marked (the first ``skip``
    steps left out: start-up).

    The critical path: ``hop1`` surface ``out`` j -> controller ``in`` j (the three states), ``controller`` its
    work, ``hop2`` controller ``out`` j -> surface ``in`` j (the command, or the later map if it came after it),
    ``surface`` surface ``in`` j -> ``out`` j + 1 (solve and publish); ``step`` surface ``out`` j -> ``out`` j + 1
    (``step mean``: its mean). Beside it, the actuators' path: ``trajectory hop`` surface ``out`` j -> the later
    actuator's ``in`` j, ``actuators`` that actuator's work to its maps published, and ``map after command`` the
    later actuator's ``out`` j -> controller ``out`` j, negated (positive: the surface waited for a map after the
    command had gone out: the actuators' path was the longer one). Per node ``cpu <node>`` (mean CPU time per
    step, all its threads) and ``wait <node>`` (mean step minus that: the time it waited).
    """
    import numpy as np  # noqa: PLC0415

    s_in, s_out = _by_step(traces["surface_plant"]["in"], 1), _by_step(traces["surface_plant"]["out"], 1)
    acts = [n for n in ("ha_plant", "eha_plant") if n in traces]
    a_in = [_by_step(traces[n]["in"], 1) for n in acts]
    a_out = [_by_step(traces[n]["out"], 1) for n in acts]
    c_in, c_out = _by_step(traces["sync_controller"]["in"], 1), _by_step(traces["sync_controller"]["out"], 1)
    steps = sorted(j for j in s_out if j >= skip and j + 1 in s_out and j in s_in and j in c_in and j in c_out
                   and all(j in d for d in a_in + a_out))
    if len(steps) < 10:
        raise ValueError(f"only {len(steps)} steps marked by every node (after the first {skip}): no breakdown")
    parts: dict[str, list[float]] = {k: [] for k in PARTS if k != "step mean"}
    for j in steps:
        last_in = max(d[j] for d in a_in)
        last_out = max(d[j] for d in a_out)
        parts["hop1"].append(c_in[j] - s_out[j])
        parts["controller"].append(c_out[j] - c_in[j])
        parts["hop2"].append(s_in[j] - c_out[j])
        parts["surface"].append(s_out[j + 1] - s_in[j])
        parts["step"].append(s_out[j + 1] - s_out[j])
        parts["trajectory hop"].append(last_in - s_out[j])
        parts["actuators"].append(last_out - last_in)
        parts["map after command"].append(last_out - c_out[j])
    res = {k: float(np.median(v)) * 1e-9 for k, v in parts.items() if v}
    res["step mean"] = float(np.mean(parts["step"])) * 1e-9
    for n, tr in traces.items():
        out = tr["out"]
        sel = out[out[:, 0] >= skip]
        if len(sel) > 10:  # mean CPU per step over the same steps (every thread of the process)
            res[f"cpu {n}"] = float(sel[-1, 2] - sel[0, 2]) / (len(sel) - 1) * 1e-9
            res[f"wait {n}"] = max(0.0, res["step mean"] - res[f"cpu {n}"])
    return res
