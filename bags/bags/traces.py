"""Reading time series out of bags: the one bag reader of the analysis, the tests and the demo.

:func:`read_columns` gives, per topic, the header stamps and float fields of every message,
sorted by stamp. Messages are decoded with the definitions embedded in the bag, so a bag
written by ``ros2 bag record`` reads the same way. For plain MCAP files the fields are read
straight from the CDR bytes, vectorised (:mod:`bags.columns`, after the raw scan of
:func:`bags.bagio.scan_mcap_raw`); otherwise each message is deserialised.

On top of it:

- :func:`load_trace` returns the layout of the monolithic reference (the keys of
  :data:`actuation_bringup.monolithic.TRACE_FIELDS`: plant values at the samples ``t_k``,
  commands and load over ``[t_k, t_k+1)``), so the distributed and monolithic runs
  compare field by field; a bag with lost samples is refused (:class:`TraceGapError`, one
  line naming the topic and the gap) or, if asked, read onto the whole step grid with NaN
  where samples are missing (:class:`TraceGapWarning`), never shifted or filled in silently;
- :func:`recorded_inputs` turns the recorded demand and load into parameters of a new run;
- :func:`bags.analyze.load_series` reads what the force-fighting analysis needs.
"""
from __future__ import annotations

import os
import sys
import warnings
from operator import attrgetter
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .bagio import bag_paths, fast_scan_supported, iter_raw, open_reader, scan_mcap_raw
from .columns import Columns, dtype_of
from .common import BagError

__all__ = ["TRACE_TOPICS", "read_columns", "load_trace", "recorded_inputs", "TraceError", "TraceGapError",
           "TraceGapWarning"]

PROGRESS_MIN = 200_000  # messages: show a progress bar by default from this size on


class TraceError(BagError, ValueError):
    """The bag cannot give the series (missing topic or field, no messages)."""


class TraceGapError(TraceError):
    """The bag misses samples of a trace topic (or holds two different ones of one step): the trace would be
    misaligned or hold values that are not the run's. ``gaps`` lists one line per topic."""

    def __init__(self, message: str, gaps: list[str]) -> None:
        super().__init__(message)
        self.gaps = gaps


class TraceGapWarning(UserWarning):
    """:func:`load_trace` with ``gaps="nan"``: samples of a topic are missing and NaN in the trace."""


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
        ``{topic: {"t_ns": int64 stamps [ns], field: array, ...}}``, sorted by stamp (stable: messages
        with the same stamp stay in file order); integer fields exact (int64, uint64 for ``uint64`` such
        as ``run_id``), the others float64.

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

        def field_kind(topic: str, name: str) -> str:
            fd = reader.typestore.fielddefs.get(conns[topic].msgtype)
            for f, (nodetype, args) in (fd[1] if fd else []):
                if f == name and int(getattr(nodetype, "value", nodetype)) == 1:
                    return str(args[0])
            return "float64"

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
        kinds = {t: {f: field_kind(t, f) for f in fields[t]} for t in topics}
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
            a = [arrs[k] for k in wanted[topic]]
        else:  # integers stay exact (run ids are 64 bits), as on the fast path
            kind = [np.int64, np.int64] + [dtype_of(kinds[topic][f]) for f in fields[topic]]
            a = [np.array([r[i] for r in rows[topic]], dtype=kind[i]) for i in range(len(wanted[topic]))]
        t_ns = a[0].astype(np.int64) * 1_000_000_000 + a[1].astype(np.int64)
        order = np.argsort(t_ns, kind="stable")
        d = {"t_ns": t_ns[order]}
        d.update({f: a[2 + i][order] for i, f in enumerate(fields[topic])})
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


def _runs(idx: np.ndarray) -> list[tuple[int, int]]:
    """Sorted indices as ``(first, last)`` runs of consecutive values."""
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > 1)
    return [(int(a), int(b)) for a, b in zip(idx[np.r_[0, cut + 1]], idx[np.r_[cut, idx.size - 1]])]


def _step_grid(t_ns: np.ndarray, seq: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None, str | None]:
    """The stamps of every step up to the last /surface/state sample, the step index of each (its seq where
    the bag has it: from seq 0 on; else from the first sample on), and None; a step the bag lacks is placed
    by the step size (lock-step samples are ``k h`` apart). Samples that do not lie on one step grid give
    back the stamps as they are, no step index, and why (the trace cannot be aligned)."""
    stamps = np.unique(t_ns)
    if stamps.size < 2:
        return stamps, None, None
    if seq is not None:
        seq = seq.astype(np.int64)
        pairs = np.unique(np.column_stack([t_ns, seq]), axis=0)
        if pairs.shape[0] != stamps.size or np.unique(seq).size != stamps.size:
            return stamps, None, (f"{pairs.shape[0]} (stamp, seq) pairs for {stamps.size} stamps and "
                                  f"{np.unique(seq).size} seqs: not one run's steps")
        k = pairs[:, 1]
        if np.any(np.diff(k) <= 0):
            return stamps, None, "seq does not grow with the stamp: not one run's steps"
    else:
        d = np.diff(stamps)
        h = int(np.min(d))
        if np.any(d % h):
            return stamps, None, f"stamps {h} ns apart and others not a whole number of steps apart"
        k = np.r_[0, np.cumsum(d // h)]
    dk = np.diff(k)
    h = int(np.round(np.median(np.diff(stamps) / dk)))
    if h <= 0 or np.any(np.diff(stamps) != dk * h):
        return stamps, None, f"stamps not k * {h} ns for their seq k: not one step grid"
    # with seqs, the run's steps start at seq 0: a bag that begins later lacks the first ones
    first = 0 if seq is not None and 0 <= k[0] and stamps[0] - k[0] * h >= 0 else int(k[0])
    steps = np.arange(first, int(k[-1]) + 1)
    return stamps[0] + (steps - k[0]) * h, steps, None


def load_trace(bag: Path | str, *, progress: bool | None = None,
               topics: Iterable[str] = tuple(TRACE_TOPICS), gaps: str = "raise") -> dict[str, np.ndarray]:
    """Arrays of one run from ``bag``, one sample per step of ``/surface/state`` (from seq 0 to its last).

    Parameters
    ----------
    bag : path-like
        Bag directory (or its metadata.yaml or .mcap file).
    progress : bool or None
        Progress bar on stderr (see :func:`read_columns`).
    topics : iterable of str
        Topics of :data:`TRACE_TOPICS` to read (``/surface/state`` always is).
    gaps : {"raise", "nan"}
        What a bag with lost samples gives: a step of the run that ``/surface/state`` lacks (seq gap), a
        step that another topic lacks, or two different samples of one step on a topic (a second
        publisher). ``"raise"`` (default): :class:`TraceGapError`, one line naming the topic and the gap.
        ``"nan"``: the trace still has one sample per step (a missing ``/surface/state`` step included, so
        arrays stay aligned with the monolithic reference), NaN where the bag has no value (or two), and
        one :class:`TraceGapWarning` per topic.

    Raises
    ------
    TraceError
        A missing topic, or no message; :class:`TraceGapError` for lost samples (``gaps="raise"``).
    """
    if gaps not in ("raise", "nan"):
        raise ValueError(f"gaps={gaps!r}: 'raise' or 'nan'")
    wanted = list(topics)
    if "/surface/state" not in wanted:
        wanted.insert(0, "/surface/state")
    cols = read_columns(bag, {t: [f for _, f in TRACE_TOPICS[t]] for t in wanted}, "for the force-fighting series",
                        progress=progress, optional={t: ["seq"] for t in wanted})
    surf = cols["/surface/state"]
    if surf["t_ns"].size == 0:
        raise TraceError(f"{bag}: /surface/state holds no message")
    grid, steps, misfit = _step_grid(surf["t_ns"], surf.get("seq"))

    def where(idx: np.ndarray) -> str:
        parts = []
        for a, b in _runs(idx)[:3]:
            span = f"t = {grid[a] * 1e-9:.3f}" + (f"..{grid[b] * 1e-9:.3f} s" if b > a else " s")
            if steps is not None:
                span += f" (step {steps[a]}" + (f"..{steps[b]})" if b > a else ")")
            parts.append(span)
        more = len(_runs(idx)) - 3
        return ", ".join(parts) + (f" and {more} more gap(s)" if more > 0 else "")

    problems: list[str] = [f"/surface/state: {misfit}"] if misfit else []
    out: dict[str, np.ndarray] = {"t": grid * 1e-9}
    for topic in wanted:
        c = cols[topic]
        t_ns = c["t_ns"]
        # a step's sample on this topic: one message, or several with one value (e.g. a stand-in repeating the
        # lost actuator's last state); several different values: not one run's sample
        i = np.searchsorted(t_ns, grid, side="left")
        j = np.searchsorted(t_ns, grid, side="right")
        have = j > i
        vals = np.column_stack([c[f] for _, f in TRACE_TOPICS[topic]]) if t_ns.size else np.empty((0, 1))
        mixed = np.zeros(grid.size, dtype=bool)
        multi = np.flatnonzero(j - i > 1)
        for g in multi:
            block = vals[i[g]:j[g]]
            mixed[g] = not np.all((block == block[0]) | (np.isnan(block) & np.isnan(block[0])))
        lost = np.flatnonzero(~have)
        if lost.size:
            problems.append(f"{topic} misses {lost.size} of {grid.size} samples: {where(lost)}")
        if mixed.any():
            problems.append(f"{topic} holds two different samples of {int(mixed.sum())} step(s), a second "
                            f"publisher: {where(np.flatnonzero(mixed))}")
        ok = have & ~mixed
        for key, field in TRACE_TOPICS[topic]:
            col = np.full(grid.size, np.nan)
            col[ok] = c[field][j[ok] - 1]
            out[key] = col
    if problems:
        if gaps == "raise":
            head = problems[0] + (f" (and {len(problems) - 1} more: "
                                  + "; ".join(p.split(" ", 1)[0] for p in problems[1:]) + ")"
                                  if len(problems) > 1 else "")
            raise TraceGapError(f"{bag}: {head}; the trace would be misaligned (load_trace(..., gaps='nan') reads "
                                f"it with NaN there)", problems)
        for p in problems:
            warnings.warn(f"{bag}: {p} (NaN in the trace)", TraceGapWarning, stacklevel=2)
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
