"""Writing and opening rosbag2 bags with MCAP storage (metadata version 9).

A bag is a directory holding ``metadata.yaml`` and one ``<dir>_0.mcap``. The
MCAP file uses the ``ros2`` profile: ``cdr`` message encoding, ``ros2msg``
schemas with the full definition of each type, channel metadata
``offered_qos_profiles`` (YAML, v9 layout) and ``topic_type_hash``, chunks with
CRCs, message indexes, a summary (schemas, channels, statistics, chunk
indexes) and a ``rosbag2`` metadata record carrying the serialized bag metadata,
as rosbag2's own MCAP plugin writes it. ``ros2 bag info/play``, Foxglove,
rosbags and the ``mcap`` library read such bags.

Time stamps per message: MCAP ``log_time`` is the bag's time axis (what
rosbag2 calls the receive time and what readers order by); ``publish_time`` is
a second time. The recorder puts the simulation time in ``log_time`` and the
wall-clock receive time in ``publish_time`` (``time_base: sim``), or the
receive time in ``log_time`` and the publisher's source time stamp in
``publish_time`` (``time_base: receive``, as rosbag2 does).
"""
from __future__ import annotations

import bisect
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import yaml

from .common import BagError, fail

__all__ = ["BagWriter", "TopicInfo", "open_reader", "bag_paths", "COMPRESSIONS", "read_metadata"]

COMPRESSIONS = ("none", "zstd", "lz4")
#: the reorder window writes held messages out every this many messages (and at every flush)
_RELEASE_BATCH = 512
#: a late message is looked for among the last this many held ones first (then in all of them)
_LATE_TAIL = 64
_monotonic = time.monotonic
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


@dataclass
class TopicInfo:
    name: str
    type: str
    qos: list[dict[str, Any]]
    type_hash: str
    definition: str
    channel_id: int = 0
    count: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def _qos_yaml(qos: list[dict[str, Any]]) -> str:
    return yaml.safe_dump(qos, default_flow_style=False, sort_keys=False) if qos else ""


class BagWriter:
    """Write one rosbag2/MCAP bag. ``path`` (a directory) must not exist.

    Parameters
    ----------
    path : directory of the bag, created here.
    compression : ``"none"``, ``"zstd"`` or ``"lz4"`` chunk compression (MCAP storage-level
        compression, what rosbag2 does with ``--storage-preset-profile``/storage config; the
        metadata's ``compression_mode`` stays empty so every reader sees a plain MCAP file).
    chunk_size : uncompressed bytes per chunk before it is written out.
    reorder_window : log time [ns] a message is held back before it is written, so that messages
        which arrive out of log-time order (other publishers, reliable repairs) are written in
        order: a message goes out once a message with a log time ``reorder_window`` later has come,
        or when nothing has come for ``reorder_hold`` s of wall-clock time, or at :meth:`close`.
        0 (default): written as they come. A message older than one already written cannot be
        placed in order: it is written all the same (never dropped) and counted in
        :attr:`order_violations`; :attr:`max_lateness_ns` is the largest lateness seen (how far a
        message's log time was behind the latest one when it came), what the window is sized from.
    reorder_hold : wall-clock seconds without a new message after which everything held is written.
    """

    def __init__(self, path: str | os.PathLike[str], *, compression: str = "none",
                 chunk_size: int = 1 << 20, library: str = "bags", reorder_window: int = 0,
                 reorder_hold: float = 2.0) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        self.path = Path(path)
        if compression not in COMPRESSIONS:
            fail(f"compression {compression!r} is not supported; expected one of {', '.join(COMPRESSIONS)}")
        if self.path.exists():
            fail(f"output {str(self.path)!r} already exists; give a new directory (a bag is never overwritten)")
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            fail(f"cannot create bag directory {str(self.path)!r}: {exc.strerror}")
        self.mcap_name = f"{self.path.name}_0.mcap"
        self.mcap_path = self.path / self.mcap_name
        self._file = open(self.mcap_path, "xb", buffering=1 << 20)  # noqa: SIM115 - closed in close()
        ctype = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}[compression]
        self.compression = compression
        try:
            self._w = Writer(self._file, chunk_size=int(chunk_size), compression=ctype,
                             index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                             use_chunking=True, use_statistics=True, use_summary_offsets=True,
                             enable_crcs=True)
        except Exception as exc:  # unsupported compression library
            self._file.close()
            fail(f"cannot use compression {compression!r}: {exc}")
        self._w.start(profile="ros2", library=library)
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, TopicInfo] = {}
        self.start_ns: int | None = None
        self.end_ns = 0
        self.count = 0
        self.closed = False
        self._add = self._w.add_message
        self.reorder_window = max(0, int(reorder_window))
        self.reorder_hold = float(reorder_hold)
        self._held: list[tuple[int, int, int, bytes, int, int]] = []  # (log_time, n, channel, data, pub, seq)
        self._n_in = 0
        self._next_release = _RELEASE_BATCH
        self._latest_in = -1          # largest log time received
        self._latest_out = -1         # largest log time written
        self._last_in_wall = 0.0
        self.max_lateness_ns = 0
        self.order_violations = 0

    # -- writing ----------------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, *, definition: str, type_hash: str,
                  qos: Sequence[dict[str, Any]] = (), serialization_format: str = "cdr") -> int:
        """Register a topic (schema + channel); returns the channel id for :meth:`write`."""
        if name in self.topics:
            return self.topics[name].channel_id
        sid = self._schemas.get(msgtype)
        if sid is None:
            sid = self._w.register_schema(name=msgtype, encoding="ros2msg", data=definition.encode())
            self._schemas[msgtype] = sid
        qos = list(qos)
        cid = self._w.register_channel(topic=name, message_encoding=serialization_format, schema_id=sid,
                                       metadata={"offered_qos_profiles": _qos_yaml(qos),
                                                 "topic_type_hash": type_hash})
        self.topics[name] = TopicInfo(name, msgtype, qos, type_hash, definition, cid)
        self._by_id = {t.channel_id: t for t in self.topics.values()}
        return cid

    def write(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """Append one serialized message (times in ns); held back by the reorder window, if any."""
        if log_time < 0:
            log_time = 0
        if log_time < self._latest_in:
            late = self._latest_in - log_time
            if late > self.max_lateness_ns:
                self.max_lateness_ns = late
        else:
            self._latest_in = log_time
        self._by_id[channel_id].count += 1
        if self.start_ns is None or log_time < self.start_ns:
            self.start_ns = log_time
        if log_time > self.end_ns:
            self.end_ns = log_time
        self.count += 1
        pub = publish_time if publish_time >= 0 else 0
        if not self.reorder_window:
            self._emit(log_time, channel_id, data, pub, sequence)
            return
        # the held list stays sorted by (log time, arrival): most messages arrive in order and are appended
        # (O(1)); a late one is inserted where it belongs (bisect; a memmove in C). Written in batches.
        # (A heap cost 17 us more per message here; sorting the held list at every batch, 4 us.)
        self._n_in += 1
        self._last_in_wall = _monotonic()
        held = self._held
        item = (log_time, self._n_in, channel_id, data, pub, sequence)
        if not held or log_time >= held[-1][0]:
            held.append(item)
        else:  # late by a few messages, as a rule: search the tail first
            n = len(held)
            lo = n - _LATE_TAIL if n > _LATE_TAIL and held[n - _LATE_TAIL][0] <= log_time else 0
            bisect.insort(held, item, lo)
        if len(held) >= self._next_release:
            self._release(self._latest_in - self.reorder_window)

    def _emit(self, log_time: int, channel_id: int, data: bytes, pub: int, sequence: int) -> None:
        if log_time < self._latest_out:
            self.order_violations += 1
        else:
            self._latest_out = log_time
        self._add(channel_id, log_time, data, pub, sequence & 0xFFFFFFFF)

    def _release(self, upto: int) -> None:
        """Write every held message with a log time <= ``upto``, in log-time order."""
        held = self._held  # sorted (see write)
        cut = bisect.bisect_right(held, (upto, float("inf")))
        emit = self._emit
        for t, _, cid, data, pub, seq in held[:cut]:
            emit(t, cid, data, pub, seq)
        del held[:cut]
        self._next_release = len(held) + _RELEASE_BATCH

    @property
    def held(self) -> int:
        """Messages received but not written yet (reorder window)."""
        return len(self._held)

    def flush(self) -> None:
        """Write the pending chunk out now (bounds what a crash can lose).

        Messages inside the reorder window stay held unless nothing came for ``reorder_hold`` s
        (the stream stopped, e.g. at the end of a run): then they are written too.
        """
        if self._held:
            now = time.monotonic()
            if now - self._last_in_wall >= self.reorder_hold:  # nothing new for a while: write all
                self._release(self._latest_in)
            else:
                self._release(self._latest_in - self.reorder_window)
        self._w.flush()

    # -- closing ----------------------------------------------------------------------------
    def metadata(self, custom_data: dict[str, str] | None = None) -> dict[str, Any]:
        start = self.start_ns or 0
        duration = max(0, self.end_ns - start) if self.count else 0
        return {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos, "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for t in self.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_name],
            "files": [{"path": self.mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": self.count}],
            "custom_data": dict(custom_data or {}),
            "ros_distro": "jazzy",
        }

    def close(self, custom_data: dict[str, str] | None = None) -> Path:
        """Finish the MCAP file (summary, indexes) and write metadata.yaml. Returns the bag path."""
        if self.closed:
            return self.path
        self.closed = True
        if self._held:
            self._release(self._latest_in)
        info = self.metadata(custom_data)
        self._w.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(info, sort_keys=False)})
        self._w.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
        tmp.replace(self.path / "metadata.yaml")
        return self.path

    def abort(self) -> None:
        """Give up: close the file without finishing it (the caller removes what was written)."""
        if self.closed:
            return
        self.closed = True
        try:
            self._file.close()
        except OSError:
            pass

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------
def bag_paths(path: str | os.PathLike[str]) -> tuple[Path, dict[str, Any]]:
    """Validate a bag directory: returns (directory, parsed metadata). One-line BagError otherwise."""
    p = Path(path)
    if not p.exists():
        fail(f"bag {str(p)!r} does not exist")
    if p.is_file():
        if p.name == "metadata.yaml":
            p = p.parent
        elif p.suffix == ".mcap" and (p.parent / "metadata.yaml").is_file():
            p = p.parent
        elif p.suffix == ".mcap":
            fail(f"{str(p)!r} is an MCAP file without a bag directory (no metadata.yaml beside it); "
                 f"run `recover {p.parent}` to rebuild a bag from it")
        else:
            fail(f"{str(p)!r} is not a bag: expected a rosbag2 directory with metadata.yaml and an .mcap file")
    meta_path = p / "metadata.yaml"
    if not meta_path.is_file():
        if any(p.glob("*.mcap")):
            fail(f"bag {str(p)!r} has no metadata.yaml (recording not finalised, e.g. the recorder was "
                 f"killed); run `recover {p}` to rebuild it")
        fail(f"{str(p)!r} is not a bag: no metadata.yaml and no .mcap file in it")
    return p, read_metadata(meta_path)


def read_metadata(meta_path: Path) -> dict[str, Any]:
    try:
        doc = yaml.load(meta_path.read_text(), Loader=_YAML_LOADER)  # noqa: S506 - a safe loader
        info = doc["rosbag2_bagfile_information"]
        files = info.get("relative_file_paths") or []
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        fail(f"{str(meta_path)!r} is not a rosbag2 metadata file ({type(exc).__name__}: {exc})")
    if info.get("storage_identifier") not in ("mcap", "sqlite3"):
        fail(f"{str(meta_path)!r}: storage {info.get('storage_identifier')!r} is not supported (mcap or sqlite3)")
    for f in files:
        fp = meta_path.parent / f
        if not fp.is_file():
            fail(f"bag {str(meta_path.parent)!r}: storage file {f!r} named in metadata.yaml is missing")
    return info


def open_reader(path: str | os.PathLike[str], *, checked: bool = False) -> Any:
    """An opened rosbags AnyReader of the bag, using only the definitions embedded in it.

    Raises one-line :class:`BagError` for anything that is not a readable bag (truncated MCAP,
    bad metadata, no definitions, hash mismatch).
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    p = Path(path) if checked else bag_paths(path)[0]
    try:
        reader = AnyReader([p])
        reader.open()
    except (AnyReaderError, Exception) as exc:  # rosbags raises several kinds
        if isinstance(exc, BagError):
            raise
        msg = " ".join(str(a) for a in exc.args) or type(exc).__name__
        fail(f"bag {str(p)!r} cannot be read: {msg.strip()} (a truncated or damaged MCAP file can be "
             f"rebuilt with `recover`)")
    return reader


def iter_raw(reader: Any, topics: Sequence[str] | None = None) -> Iterator[tuple[Any, int, bytes]]:
    """(connection, log_time, raw CDR) in log-time order, with read errors as one-line BagError."""
    conns = [c for c in reader.connections if topics is None or c.topic in topics]
    try:
        yield from reader.messages(connections=conns)
    except BagError:
        raise
    except Exception as exc:
        fail(f"bag {str(reader.paths[0])!r} is damaged while reading: {exc} "
             f"(rebuild what is readable with `recover`)")




# ---------------------------------------------------------------------------------------------
# Fast raw scan of MCAP files (file order), for bulk readers that do not need log-time order
# ---------------------------------------------------------------------------------------------
# Why not the mcap library here: its record stream (mcap.stream_reader.StreamReader, which
# builds a Python object per record) scanned the analyze topics of a demo bag at 51k msg/s,
# this loop at 500k msg/s (bench/bench_bags.py prints the ratio). The writer side, the
# recovery and every other reader use the mcap library and rosbags.
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def fast_scan_supported(meta: dict[str, Any]) -> bool:
    """True for bags whose data is plain MCAP files (no file or message compression)."""
    return meta.get("storage_identifier") == "mcap" and not meta.get("compression_mode") \
        and all(str(f).endswith(".mcap") for f in meta.get("relative_file_paths") or [])


def scan_mcap_raw(path: str | os.PathLike[str], topics: Sequence[str]) -> Iterator[tuple[str, bytes]]:
    """(topic, raw CDR) of every message on ``topics``, in file order, straight from the chunks.

    Checks each chunk's size and CRC; a truncated or damaged file raises a one-line BagError.
    """
    import struct
    import zlib

    p = Path(path)
    wanted = set(topics)
    q = struct.Struct("<Q").unpack_from
    hiqq = struct.Struct("<HIQQ").unpack_from
    chunk_hdr = struct.Struct("<QQQI").unpack_from
    u32 = struct.Struct("<I").unpack_from
    with open(p, "rb") as f:
        data = f.read()
    if data[:8] != _MCAP_MAGIC:
        fail(f"{str(p)!r} is not an MCAP file")
    topic_of: dict[int, str] = {}

    def channel(body: memoryview) -> None:
        cid = struct.unpack_from("<H", body, 0)[0]
        (n,) = u32(body, 4)
        topic_of[cid] = bytes(body[8:8 + n]).decode()

    def damaged(what: str, off: int) -> None:
        fail(f"bag file {str(p)!r} is damaged: {what} at byte {off} of {len(data)} "
             f"(rebuild what is readable with `recover`)")

    off, end = 8, len(data)
    mv = memoryview(data)
    while True:
        if off + 9 > end:
            damaged("file ends inside a record (no footer)", off)
        op = data[off]
        (n,) = q(data, off + 1)
        body_start = off + 9
        if body_start + n > end:
            damaged(f"truncated record 0x{op:02x}", off)
        if op == 0x06:  # chunk
            _, _, usize, crc = chunk_hdr(data, body_start)
            (clen,) = u32(data, body_start + 28)
            comp = data[body_start + 32:body_start + 32 + clen].decode()
            o = body_start + 32 + clen
            (rlen,) = q(data, o)
            raw = data[o + 8:o + 8 + rlen]
            if comp == "zstd":
                import zstandard

                raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
            elif comp == "lz4":
                import lz4.frame

                raw = lz4.frame.decompress(raw)
            elif comp:
                damaged(f"unsupported chunk compression {comp!r}", off)
            if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
                damaged("chunk size or CRC mismatch", off)
            cmv = memoryview(raw)
            co, cend = 0, len(raw)
            while co < cend:
                cop = raw[co]
                (cn,) = q(raw, co + 1)
                if cop == 0x05:
                    cid = hiqq(raw, co + 9)[0]
                    t = topic_of.get(cid)
                    if t in wanted:
                        yield t, bytes(cmv[co + 31:co + 9 + cn])
                elif cop == 0x04:
                    channel(cmv[co + 9:co + 9 + cn])
                co += 9 + cn
        elif op == 0x05:  # message outside chunks
            cid = hiqq(data, body_start)[0]
            t = topic_of.get(cid)
            if t in wanted:
                yield t, bytes(mv[body_start + 22:body_start + n])
        elif op == 0x04:
            channel(mv[body_start:body_start + n])
        elif op in (0x0F, 0x02):  # data end / footer: done
            return
        off = body_start + n
