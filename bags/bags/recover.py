"""recover: rebuild a valid bag from an unfinished recording (e.g. the recorder got SIGKILL).

    recover BAG [--output OUT]

BAG is a bag directory without (or with) metadata.yaml, or an .mcap file. The MCAP data is
read record by record from the start; every complete chunk whose size and CRC check out is
kept, with its schemas, channels (offered QoS, type hash) and messages (log and publish
times, sequence). Reading stops at the first truncated or damaged record: what comes after
it is lost. A new bag is written to OUT (default: ``BAG.recovered`` beside BAG; it must not
exist) with a fresh summary, indexes and metadata.yaml. The input is only read, never changed.

What it cannot get back: the chunk that was still being filled in memory when the recorder
died (at most ``chunk_size`` bytes or ``chunk_interval`` seconds of data), anything after a
damaged record, and the recorder's per-topic seq summary (it is recomputed here from the
recovered messages).
"""
from __future__ import annotations

import argparse
import shutil
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .bagio import BagWriter
from .common import BagError, cli, emit, fail, peek_seq

PROG = "recover"


@dataclass
class Scan:
    """What was found in one MCAP file."""

    path: Path
    size: int = 0
    profile: str = ""
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # id -> (name, encoding, data)
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)  # id -> topic...
    chunks: int = 0
    complete: bool = False  # reached DataEnd: the file was finished
    stopped_at: int = 0  # offset of the first byte not recovered
    problem: str = ""


def scan(path: Path) -> tuple[Scan, list[tuple[int, int, int, int, bytes]]]:
    """Read ``path``; returns the scan and the messages (channel, sequence, log, publish, data).

    The records come from the mcap library's stream reader; a chunk counts only when it is
    complete, its CRC checks out and all of its records parse.
    """
    import io

    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    sc = Scan(path)
    msgs: list[tuple[int, int, int, int, bytes]] = []
    data = path.read_bytes()
    sc.size = len(data)
    if data[:8] != b"\x89MCAP0\r\n":
        fail(f"{str(path)!r} is not an MCAP file (no MCAP magic at the start)")
    stream = io.BytesIO(data)
    records = StreamReader(stream, emit_chunks=True, validate_crcs=True,
                           record_size_limit=len(data)).records
    ok = 8  # end of the last record taken

    def take(items: list, schemas: dict, channels: dict, out: list) -> None:
        for r in items:
            if isinstance(r, Schema):
                schemas[r.id] = (r.name, r.encoding, bytes(r.data))
            elif isinstance(r, Channel):
                channels[r.id] = (r.topic, r.schema_id, r.message_encoding, dict(r.metadata))
            elif isinstance(r, Message):
                out.append((r.channel_id, r.sequence, r.log_time, r.publish_time, bytes(r.data)))

    while True:
        try:
            rec = next(records)
            if isinstance(rec, Chunk):
                s_new: dict = {}
                c_new: dict = {}
                m_new: list = []
                take(breakup_chunk(rec, validate_crc=True), s_new, c_new, m_new)
                # only a chunk that parsed completely counts
                sc.schemas.update(s_new)
                sc.channels.update(c_new)
                msgs.extend(m_new)
                sc.chunks += 1
            elif isinstance(rec, Header):
                sc.profile = rec.profile
            else:
                take([rec], sc.schemas, sc.channels, msgs)
        except StopIteration:
            break
        except Exception as exc:  # noqa: BLE001 - the mcap reader raises several kinds on damage
            if ok == len(data):
                sc.problem = "file ends without a footer (recording was not finished)"
            else:
                what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                sc.problem = f"truncated or damaged record at byte {ok} of {len(data)}: {what}"
            break
        ok = stream.tell()
        if isinstance(rec, DataEnd):
            sc.complete = True
            break
        if isinstance(rec, Footer):
            break
        # message indexes, attachments, metadata...: not needed, skipped
    sc.stopped_at = ok
    return sc, msgs


def _type_hash(meta: dict[str, str], name: str, definition: str) -> str:
    h = meta.get("topic_type_hash", "")
    if h:
        return h
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(definition, name))
        return store.hash_rihs01(name)
    except Exception:
        return ""


def _inputs(bag: Path) -> list[Path]:
    if not bag.exists():
        fail(f"{str(bag)!r} does not exist")
    if bag.is_file():
        return [bag]
    files = sorted(bag.glob("*.mcap"))
    if not files:
        other = sorted(p.name for p in bag.iterdir())[:5]
        fail(f"{str(bag)!r} holds no .mcap file to recover (found: {', '.join(other) or 'nothing'})")
    return files


def recover(bag: str | Path, output: str | Path | None = None, *, quiet: bool = False) -> dict[str, Any]:
    """Rebuild ``bag`` into ``output``; returns a report dict."""
    bag = Path(bag)
    files = _inputs(bag)
    out = Path(output) if output else bag.with_name(bag.name + ".recovered")
    if out.exists():
        fail(f"output {str(out)!r} already exists; pass another --output (nothing is overwritten)")
    if any(out.resolve() == f.resolve() or out.resolve() == bag.resolve() for f in files):
        fail("output must differ from the input")
    holder: list[BagWriter] = []
    try:
        return _rebuild(bag, files, out, quiet, holder)
    except BaseException as exc:
        # nothing half-written stays behind: an empty or partial OUT would block the retry (e.g. after
        # the disk filled up); OUT did not exist before (checked above), so all of it is ours
        if holder:
            holder[0].abort()
        shutil.rmtree(out, ignore_errors=True)
        if isinstance(exc, OSError):
            raise OSError(exc.errno, f"writing {str(out)!r} failed: {exc.strerror or exc}; nothing was left "
                                     f"behind (free some space or pass another --output, then run recover "
                                     f"again)") from None
        raise


def _rebuild(bag: Path, files: list[Path], out: Path, quiet: bool, holder: list[BagWriter]) -> dict[str, Any]:
    scans = []
    writer: BagWriter | None = None
    per_topic: dict[str, dict[str, Any]] = {}
    for f in files:
        sc, msgs = scan(f)
        scans.append(sc)
        if sc.profile and sc.profile != "ros2":
            fail(f"{str(f)!r}: MCAP profile {sc.profile!r} is not ros2")
        if not msgs and not sc.channels:
            continue
        if writer is None:
            writer = BagWriter(out, library="bags.recover (mcap-python)")
            holder.append(writer)
        chan_map: dict[int, int] = {}
        for cid, (topic, sid, enc, meta) in sc.channels.items():
            if sid not in sc.schemas:
                continue  # channel without its schema: its messages cannot be decoded
            name, _senc, sdata = sc.schemas[sid]
            definition = sdata.decode("utf-8", "replace")
            try:
                qos = yaml.safe_load(meta.get("offered_qos_profiles", "") or "") or []
                if not isinstance(qos, list):
                    qos = []
            except yaml.YAMLError:
                qos = []
            chan_map[cid] = writer.add_topic(topic, name, definition=definition,
                                             type_hash=_type_hash(meta, name, definition), qos=qos,
                                             serialization_format=enc)
            per_topic.setdefault(topic, {"type": name, "messages": 0, "start_ns": None, "end_ns": None,
                                         "_seqs": [], "_has_seq": has_seq(definition)})
        topic_of = {cid: sc.channels[cid][0] for cid in chan_map}
        for cid, seq, log, pub, data in msgs:
            nc = chan_map.get(cid)
            if nc is None:
                continue
            writer.write(nc, log, data, pub, seq)
            d = per_topic[topic_of[cid]]
            d["messages"] += 1
            d["start_ns"] = log if d["start_ns"] is None else min(d["start_ns"], log)
            d["end_ns"] = log if d["end_ns"] is None else max(d["end_ns"], log)
            if d["_has_seq"]:
                try:
                    d["_seqs"].append(peek_seq(data))
                except struct.error:
                    pass
    if writer is None:
        fail(f"nothing recoverable in {str(bag)!r}: no complete chunk with messages "
             f"({'; '.join(s.problem for s in scans if s.problem) or 'empty'})")
    report = {
        "input": str(bag), "output": str(out), "messages": writer.count,
        "start_ns": writer.start_ns or 0, "end_ns": writer.end_ns,
        "files": [{"path": str(s.path), "bytes": s.size, "chunks": s.chunks, "finished": s.complete,
                   "recovered_bytes": s.stopped_at, "lost_bytes": s.size - s.stopped_at if not s.complete else 0,
                   "problem": s.problem} for s in scans],
        "topics": {},
    }
    for topic, d in per_topic.items():
        seqs = d.pop("_seqs")
        d.pop("_has_seq")
        entry = dict(d)
        if seqs:
            entry["seq_first"], entry["seq_last"] = min(seqs), max(seqs)
            entry["seq_missing"] = (max(seqs) - min(seqs) + 1) - len(set(seqs))
        report["topics"][topic] = entry
    writer.close({"bags.recovered_from": str(bag)})
    if not quiet:
        print(format_report(report), file=sys.stderr)
    return report


def has_seq(definition: str) -> bool:
    """True if the type starts with ``std_msgs/Header header`` then ``uint64 seq`` (the project's layout)."""
    fields = []
    for line in definition.split("\n" + "=" * 80, 1)[0].splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line:
            continue
        parts = line.split()
        if len(parts) >= 2:
            fields.append((parts[0], parts[1]))
        if len(fields) == 2:
            break
    return len(fields) == 2 and fields[0][0] in ("std_msgs/Header", "std_msgs/msg/Header") and \
        fields[1] == ("uint64", "seq")


def format_report(r: dict[str, Any]) -> str:
    t0, t1 = r["start_ns"] / 1e9, r["end_ns"] / 1e9
    lines = [f"{PROG}: {r['input']} -> {r['output']}: {r['messages']} messages, log time {t0:.3f} .. {t1:.3f} s"]
    for f in r["files"]:
        state = "finished file, rewritten" if f["finished"] else (
            f"{f['chunks']} complete chunks, {f['lost_bytes']} bytes at the end not recoverable ({f['problem']})")
        lines.append(f"  {Path(f['path']).name}: {f['bytes']} bytes, {state}")
    lines.append(f"  {'topic':32s} {'messages':>9s} {'first [s]':>10s} {'last [s]':>10s}  seq")
    for topic, d in r["topics"].items():
        a = "-" if d["start_ns"] is None else f"{d['start_ns'] / 1e9:.3f}"
        b = "-" if d["end_ns"] is None else f"{d['end_ns'] / 1e9:.3f}"
        seq = (f"{d['seq_first']}..{d['seq_last']}, {d['seq_missing']} missing" if "seq_first" in d else "")
        lines.append(f"  {topic:32s} {d['messages']:9d} {a:>10s} {b:>10s}  {seq}")
    return "\n".join(lines)


def _run(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("bag", metavar="BAG", help="bag directory (or .mcap file) of the unfinished recording")
    ap.add_argument("--output", "-o", help="new bag directory to write (default: BAG.recovered)")
    ap.add_argument("--json", action="store_true", help="also print the report as JSON on stdout")
    a = ap.parse_args(argv)
    rep = recover(a.bag, a.output)
    if a.json:
        import json

        emit(json.dumps(rep, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli(PROG, _run, argv)


if __name__ == "__main__":
    sys.exit(main())

__all__ = ["recover", "scan", "main", "BagError"]
