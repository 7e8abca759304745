"""Time series of one run read back from a bag, in the layout of the monolithic reference.

``load_trace(bag)`` returns the same keys as :data:`sync_controller.monolithic.TRACE_FIELDS`
(plant values at the samples ``t_k``, commands and load over ``[t_k, t_k+1)``), so
the distributed and monolithic runs, and the offline analysis, compare field by
field. Messages are decoded with the definitions embedded in the bag (rosbags'
AnyReader), so a bag written by ``ros2 bag record`` reads the same way.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import numpy as np

__all__ = ["TRACE_TOPICS", "load_trace", "recorded_inputs", "TraceError"]


class TraceError(ValueError):
    """The bag cannot give the series (missing topic, inconsistent samples)."""


#: topic -> [(trace key, field of the message)]
TRACE_TOPICS: dict[str, list[tuple[str, str]]] = {
    "/surface/state": [("surface_position", "position"), ("surface_velocity", "velocity"), ("load", "load"),
                       ("ha_force", "ha_force"), ("eha_force", "eha_force")],
    "/ha/state": [("ha_position", "position"), ("ha_velocity", "velocity"), ("ha_pressure", "load_pressure")],
    "/eha/state": [("eha_position", "position"), ("eha_velocity", "velocity"), ("eha_pressure", "load_pressure")],
    "/controller/state": [("demand", "demand"), ("reference_position", "reference_position")],
    "/actuators/command": [("ha_current", "ha_current"), ("eha_voltage", "eha_voltage")],
}


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _read(bag: Path | str, fields: dict[str, list[str]], purpose: str,
          progress: Callable[[int], None] | None = None) -> dict[str, dict[int, tuple]]:
    """``{topic: {stamp_ns: (field values...)}}`` of ``bag``, decoded with its embedded definitions."""
    from rosbags.highlevel import AnyReader  # noqa: PLC0415

    series: dict[str, dict[int, tuple]] = {t: {} for t in fields}
    with AnyReader([Path(bag)]) as reader:
        have = {c.topic for c in reader.connections}
        missing = [t for t in fields if t not in have]
        if missing:
            raise TraceError(f"{bag}: bag has no topic {', '.join(missing)} (needed {purpose})")
        conns = [c for c in reader.connections if c.topic in series]
        for n, (conn, _, raw) in enumerate(reader.messages(connections=conns), 1):
            msg = reader.deserialize(raw, conn.msgtype)
            series[conn.topic][_stamp_ns(msg)] = tuple(float(getattr(msg, f)) for f in fields[conn.topic])
            if progress is not None and n % 1000 == 0:
                progress(n)
    return series


def load_trace(bag: Path | str, progress: Callable[[int], None] | None = None,
               topics: Iterable[str] = tuple(TRACE_TOPICS)) -> dict[str, np.ndarray]:
    """Arrays of one run from ``bag``; samples are those of ``/surface/state``.

    ``progress(n)`` is called with the number of messages read so far (every 1000).
    Raises :class:`TraceError` naming a missing topic.
    """
    wanted = list(topics)
    series = _read(bag, {t: [f for _, f in TRACE_TOPICS[t]] for t in wanted}, "for the force-fighting series",
                   progress)
    stamps = np.array(sorted(series["/surface/state"]), dtype=np.int64)
    if stamps.size == 0:
        raise TraceError(f"{bag}: /surface/state holds no message")
    out: dict[str, np.ndarray] = {"t": stamps * 1e-9}
    for topic in wanted:
        values = series[topic]
        for j, (key, _) in enumerate(TRACE_TOPICS[topic]):
            col = np.full(stamps.size, np.nan)
            for i, s in enumerate(stamps):
                v = values.get(int(s))
                if v is not None:
                    col[i] = v[j]
            out[key] = col
    return out


def recorded_inputs(bag: Path | str) -> dict[str, dict[str, object]]:
    """Parameter overrides that drive a fresh run with the demand and load recorded in ``bag``.

    The load comes from ``/surface/load`` (the value held over each step), the demand from
    ``/controller/state`` (the demand in use at each control step); both become piecewise-constant
    tables, keeping only the samples where the value changes. Raises :class:`TraceError` naming a
    missing topic.
    """
    series = _read(bag, {"/surface/load": ["force"], "/controller/state": ["demand"]}, "to replay its inputs")

    def table(rows: dict[int, tuple]) -> tuple[list[float], list[float]]:
        times, values = [], []
        for t_ns, (v,) in sorted(rows.items()):
            if not values or v != values[-1]:
                times.append(t_ns * 1e-9)
                values.append(v)
        return times, values

    lt, lv = table(series["/surface/load"])
    dt_, dv = table(series["/controller/state"])
    if not lt or not dt_:
        raise TraceError(f"{bag}: no recorded load or demand samples")
    return {"surface_plant": {"load.profile": "table", "load.table.time": lt, "load.table.force": lv},
            "sync_controller": {"demand.source": "internal", "demand.profile": "table", "demand.table.time": dt_,
                                "demand.table.position": dv}}
