"""Reading time series out of bags: the one bag reader of the analysis, the tests and the demo.

:func:`read_columns` gives, per topic, the header stamps and float fields of every message,
sorted by stamp. Messages are decoded with the definitions embedded in the bag, so a bag
written by ``ros2 bag record`` reads the same way. For plain MCAP files the fields are read
straight from the CDR bytes, vectorised (:mod:`bags.columns`, after the raw scan of
:func:`bags.bagio.scan_mcap_raw`); otherwise each message is deserialised.

On top of it:

- :func:`load_trace` returns the layout of the monolithic reference (the keys of
  :data:`sync_controller.monolithic.TRACE_FIELDS`: plant values at the samples ``t_k``,
  commands and load over ``[t_k, t_k+1)``), so the distributed and monolithic runs
  compare field by field;
- :func:`recorded_inputs` turns the recorded demand and load into parameters of a new run;
- :func:`bags.analyze.load_series` reads what the force-fighting analysis needs.
"""
from __future__ import annotations

import os
import sys
from operator import attrgetter
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .bagio import bag_paths, fast_scan_supported, iter_raw, open_reader, scan_mcap_raw
from .columns import Columns
from .common import BagError

__all__ = ["TRACE_TOPICS", "read_columns", "load_trace", "recorded_inputs", "TraceError"]

PROGRESS_MIN = 200_000  # messages: show a progress bar by default from this size on


class TraceError(BagError, ValueError):
    """The bag cannot give the series (missing topic or field, no messages)."""


#: topic -> [(trace key, field of the message)]
TRACE_TOPICS: dict[str, list[tuple[str, str]]] = {
    "/surface/state": [("surface_position", "position"), ("surface_velocity", "velocity"), ("load", "load"),
                       ("ha_force", "ha_force"), ("eha_force", "eha_force")],
    "/ha/state": [("ha_position", "position"), ("ha_velocity", "velocity"), ("ha_pressure", "load_pressure")],
    "/eha/state": [("eha_position", "position"), ("eha_velocity", "velocity"), ("eha_pressure", "load_pressure")],
    "/controller/state": [("demand", "demand"), ("reference_position", "reference_position")],
    "/actuators/command": [("ha_current", "ha_current"), ("eha_voltage", "eha_voltage")],
}


def read_columns(path: str | os.PathLike[str], fields: Mapping[str, Sequence[str]], purpose: str, *,
                 progress: bool | None = None, fast: bool = True,
                 first: Sequence[str] = (), decode: Sequence[str] = (),
                 optional: Mapping[str, Sequence[str]] | None = None) -> dict[str, dict[str, Any]]:
    """Header stamps and scalar fields of every message on the topics of ``fields``.

    Parameters
    ----------
    path : path-like
        Bag directory (or its metadata.yaml or .mcap file).
    fields : mapping
        ``{topic: [field, ...]}``; fields are top-level scalars of the topic's type, which must
        also have a ``header``.
    purpose : str
        What the series are for, named in the error when the bag lacks a topic.
    progress : bool or None
        Progress bar on stderr; None: only for bags of ``PROGRESS_MIN`` messages or more.
    fast : bool
        False deserialises every message (the reference the fast path is tested against).
    first : sequence of str
        Topics of ``fields`` whose first message (in file order) is also returned, deserialised,
        under the key ``"first"`` (None when the topic has no message).
    decode : sequence of str
        Further topics (e.g. events) whose every message is returned deserialised, in stamp
        order, as ``{"t_ns": ..., "messages": [...]}``; a topic the bag lacks gives no entry.
    optional : mapping
        Like ``fields`` (also for topics of ``fields``: further fields), but a topic the bag lacks
        gives no entry and a field its type lacks is left out, without an error (e.g. ``seq``
        for the integrity checks).

    Returns
    -------
    dict
        ``{topic: {"t_ns": int64 stamps [ns], field: float64 array, ...}}``, sorted by stamp
        (stable: messages with the same stamp stay in file order).

    Raises
    ------
    BagError
        Not a readable bag; :class:`TraceError` when a topic or field is missing.
    """
    bag, meta = bag_paths(path)
    reader = open_reader(bag, checked=True)
    try:
        conns = {c.topic: c for c in reader.connections}
        missing = [t for t in fields if t not in conns]
        if missing:
            raise TraceError(f"bag {str(path)!r} lacks {', '.join(missing)} (needed {purpose}; "
                             f"it has {', '.join(sorted(conns)) or 'no topics'})")

        def type_fields(topic: str) -> set[str]:
            fd = reader.typestore.fielddefs.get(conns[topic].msgtype)
            return {f[0] for f in fd[1]} if fd else set()

        for topic in fields:
            lack = [f for f in (*fields[topic], "header") if f not in type_fields(topic)]
            if lack:
                raise TraceError(f"bag {str(path)!r}: topic {topic} has type {conns[topic].msgtype} without "
                                 f"field(s) {', '.join(lack)}")
        fields = {t: list(f) for t, f in fields.items()}
        for topic, extra in (optional or {}).items():
            if topic not in conns or "header" not in type_fields(topic):
                continue
            have = type_fields(topic)
            got = fields.setdefault(topic, [])
            got += [f for f in extra if f in have and f not in got]
        topics = list(fields)
        wanted = {t: ["header.stamp.sec", "header.stamp.nanosec", *fields[t]] for t in topics}
        cols = {t: Columns(reader.typestore, conns[t].msgtype, wanted[t]) for t in topics} if fast else {}
        adders = {t: (cols[t].add if t in cols and cols[t].eligible else None) for t in topics}
        getters = {t: attrgetter(*wanted[t]) for t in topics}
        types = {t: conns[t].msgtype for t in topics}
        rows: dict[str, list[tuple]] = {t: [] for t in topics}
        decoded: dict[str, list[Any]] = {t: [] for t in decode if t in conns and t not in fields}
        types.update({t: conns[t].msgtype for t in decoded})
        scanned = topics + list(decoded)
        total = sum(conns[t].msgcount for t in scanned)
        bar = None
        if (total >= PROGRESS_MIN) if progress is None else progress:
            from tqdm import tqdm  # noqa: PLC0415

            bar = tqdm(total=total, unit="msg", unit_scale=True, file=sys.stderr, desc=Path(path).name,
                       mininterval=0.5, leave=False)
        if fast and fast_scan_supported(meta):
            # sorted by stamp below: file order is enough, so skip the log-time merge
            source = ((t, raw) for f in meta["relative_file_paths"] for t, raw in scan_mcap_raw(bag / f, scanned))
        else:
            source = ((conn.topic, raw) for conn, _, raw in iter_raw(reader, scanned))
        deser = reader.deserialize
        firsts: dict[str, Any] = {t: None for t in first}
        n = 0
        for topic, raw in source:
            n += 1
            if bar is not None and n % 2000 == 0:
                bar.update(2000)
            if topic in decoded:
                decoded[topic].append(deser(raw, types[topic]))
                continue
            add = adders[topic]
            if add is not None:
                add(raw)
            else:
                rows[topic].append(getters[topic](deser(raw, types[topic])))
            if topic in firsts and firsts[topic] is None:
                firsts[topic] = raw
        if bar is not None:
            bar.update(n % 2000)
            bar.close()
        firsts = {t: (None if raw is None else deser(raw, types[t])) for t, raw in firsts.items()}
    finally:
        reader.close()
    out: dict[str, dict[str, Any]] = {}
    for topic in topics:
        if adders[topic] is not None:
            arrs = cols[topic].arrays()
            a = np.column_stack([arrs[k] for k in wanted[topic]])
        else:
            a = np.array(rows[topic], dtype=float).reshape(-1, len(wanted[topic]))
        t_ns = a[:, 0].astype(np.int64) * 1_000_000_000 + a[:, 1].astype(np.int64)
        order = np.argsort(t_ns, kind="stable")
        d = {"t_ns": t_ns[order]}
        d.update({f: a[order, 2 + i] for i, f in enumerate(fields[topic])})
        if topic in firsts:
            d["first"] = firsts[topic]
        out[topic] = d
    for topic, msgs in decoded.items():
        stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in msgs],
                          dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        out[topic] = {"t_ns": stamps[order], "messages": [msgs[i] for i in order]}
    return out


def _at(t_ns: np.ndarray, values: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    """``values`` at the stamps ``at_ns`` (the last message of a stamp wins), NaN where none."""
    col = np.full(at_ns.size, np.nan)
    if t_ns.size == 0:
        return col
    i = np.searchsorted(t_ns, at_ns, side="right") - 1
    ok = (i >= 0) & (t_ns[np.maximum(i, 0)] == at_ns)
    col[ok] = values[i[ok]]
    return col


def load_trace(bag: Path | str, *, progress: bool | None = None,
               topics: Iterable[str] = tuple(TRACE_TOPICS)) -> dict[str, np.ndarray]:
    """Arrays of one run from ``bag``; samples are those of ``/surface/state``.

    Raises :class:`TraceError` naming a missing topic.
    """
    wanted = list(topics)
    if "/surface/state" not in wanted:
        wanted.insert(0, "/surface/state")
    cols = read_columns(bag, {t: [f for _, f in TRACE_TOPICS[t]] for t in wanted}, "for the force-fighting series",
                        progress=progress)
    stamps = np.unique(cols["/surface/state"]["t_ns"])
    if stamps.size == 0:
        raise TraceError(f"{bag}: /surface/state holds no message")
    out: dict[str, np.ndarray] = {"t": stamps * 1e-9}
    for topic in wanted:
        c = cols[topic]
        for key, field in TRACE_TOPICS[topic]:
            out[key] = _at(c["t_ns"], c[field], stamps)
    return out


def recorded_inputs(bag: Path | str) -> dict[str, dict[str, object]]:
    """Parameter overrides that drive a fresh run with the demand and load recorded in ``bag``.

    The load comes from ``/surface/load`` (the value held over each step), the demand from
    ``/controller/state`` (the demand in use at each control step); both become piecewise-constant
    tables, keeping only the samples where the value changes. Raises :class:`TraceError` naming a
    missing topic.
    """
    cols = read_columns(bag, {"/surface/load": ["force"], "/controller/state": ["demand"]}, "to replay its inputs")

    def table(c: dict[str, np.ndarray], field: str) -> tuple[list[float], list[float]]:
        t_ns = np.unique(c["t_ns"])
        v = _at(c["t_ns"], c[field], t_ns)
        keep = np.ones(v.size, dtype=bool)
        keep[1:] = v[1:] != v[:-1]
        return (t_ns[keep] * 1e-9).tolist(), v[keep].tolist()

    lt, lv = table(cols["/surface/load"], "force")
    dt_, dv = table(cols["/controller/state"], "demand")
    if not lt or not dt_:
        raise TraceError(f"{bag}: no recorded load or demand samples")
    return {"surface_plant": {"load.profile": "table", "load.table.time": lt, "load.table.force": lv},
            "sync_controller": {"demand.source": "internal", "demand.profile": "table", "demand.table.time": dt_,
                                "demand.table.position": dv}}
