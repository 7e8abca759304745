"""Vectorised extraction of scalar fields from many raw CDR messages of one type (NumPy).

``Columns(typestore, msgtype, fields)`` takes the layout of ``msgtype`` from a rosbags type store
(so from the definitions embedded in the bag) and, for messages whose wanted fields are all
top-level scalars (or inside nested messages such as ``header.stamp``) that come before any array
or sequence, reads them straight from the bytes: messages are grouped by length, the field
offsets computed from the first message of a group, the group's string lengths checked to be the
same in every message, and each field read for the whole group with one NumPy view. Messages
that do not fit (another layout within a group, big-endian CDR) are walked one by one. Types that
are not eligible report ``eligible = False`` so the caller deserialises them instead.
"""
from __future__ import annotations

import struct
from typing import Any, Sequence

import numpy as np

__all__ = ["Columns", "dtype_of"]

_PRIM = {"bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "octet": ("B", 1), "int8": ("b", 1),
         "uint8": ("B", 1), "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
         "int64": ("q", 8), "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8)}
_U32 = struct.Struct("<I")


def dtype_of(kind: str) -> type:
    """The NumPy dtype a field of ROS type ``kind`` is read into: integers exactly (``uint64`` as uint64, e.g.
    run ids, which float64 would round), everything else as float64."""
    if kind == "uint64":
        return np.uint64
    if kind in _PRIM and kind not in ("bool", "float32", "float64"):
        return np.int64
    return np.float64


def _flatten(typestore: Any, msgtype: str, prefix: str, out: list, depth: int = 0) -> bool:
    """Append (path, kind) of the leading scalar/string fields; False once an array/sequence comes."""
    if depth > 20:
        return False
    for name, (nodetype, args) in typestore.fielddefs[msgtype][1]:
        path = f"{prefix}{name}"
        nt = int(getattr(nodetype, "value", nodetype))
        if nt == 1:  # BASE
            typ = args[0]
            if typ == "string":
                out.append((path, "string"))
            elif typ in _PRIM:
                out.append((path, typ))
            else:
                return False
        elif nt == 2:  # NAME: nested message
            if not _flatten(typestore, args, path + ".", out, depth + 1):
                return False
        else:  # ARRAY / SEQUENCE
            return False
    return True


class Columns:
    """Collect raw messages of one type, then :meth:`arrays` gives the wanted fields as arrays (integers exact,
    the rest float64: :func:`dtype_of`)."""

    def __init__(self, typestore: Any, msgtype: str, fields: Sequence[str]) -> None:
        self.fields = list(fields)
        plan: list[tuple[str, str]] = []
        _flatten(typestore, msgtype, "", plan)
        names = [p for p, _ in plan]
        self.eligible = all(f in names for f in self.fields)
        if self.eligible:
            last = max(names.index(f) for f in self.fields)
            self.plan = plan[: last + 1]
            for f in self.fields:
                if dict(self.plan)[f] == "string":
                    self.eligible = False
        self.raws: list[bytes] = []
        self.add = self.raws.append

    def _walk(self, data: bytes) -> tuple[dict[str, int], list[int]] | None:
        """Offsets of the wanted fields and of every string length in one LE message (None: too short)."""
        pos = 0  # relative to the byte after the encapsulation header
        offs: dict[str, int] = {}
        strs: list[int] = []
        n = len(data) - 4
        for path, kind in self.plan:
            if kind == "string":
                pos = (pos + 3) & ~3
                if pos + 4 > n:
                    return None
                strs.append(pos)
                pos += 4 + _U32.unpack_from(data, 4 + pos)[0]
            else:
                size = _PRIM[kind][1]
                pos = (pos + size - 1) // size * size
                if path in self.fields:
                    offs[path] = pos
                pos += size
            if pos > n:
                return None
        return offs, strs

    def _one(self, data: bytes) -> list[float | int]:
        """Slow path for one message (either endianness)."""
        end = "<" if data[1] == 1 else ">"
        u32 = struct.Struct(end + "I")
        pos = 0
        vals: dict[str, float] = {}
        for path, kind in self.plan:
            if kind == "string":
                pos = (pos + 3) & ~3
                pos += 4 + u32.unpack_from(data, 4 + pos)[0]
            else:
                fmt, size = _PRIM[kind]
                pos = (pos + size - 1) // size * size
                if path in self.fields:
                    vals[path] = struct.unpack_from(end + fmt, data, 4 + pos)[0]
                pos += size
        return [vals[f] for f in self.fields]

    def arrays(self) -> dict[str, np.ndarray]:
        """Wanted fields of every added message, in the order added (:func:`dtype_of` each field's type)."""
        n = len(self.raws)
        kinds = dict(self.plan) if self.eligible else {}
        out = {f: np.empty(n, dtype=dtype_of(kinds.get(f, "float64"))) for f in self.fields}
        if not n:
            return out
        lengths = np.fromiter((len(r) for r in self.raws), dtype=np.int64, count=n)
        order = np.argsort(lengths, kind="stable")
        bounds = np.flatnonzero(np.diff(lengths[order])) + 1
        for idx in np.split(order, bounds):
            first = self.raws[idx[0]]
            size = len(first)
            lay = self._walk(first) if first[1] == 1 else None
            if lay is None:
                for i in idx:
                    for f, v in zip(self.fields, self._one(self.raws[i])):
                        out[f][i] = v
                continue
            offs, strs = lay
            buf = np.frombuffer(b"".join(self.raws[i] for i in idx), dtype=np.uint8).reshape(len(idx), size)
            same = buf[:, 1] == 1  # little-endian CDR
            for s in strs:
                col = np.ascontiguousarray(buf[:, 4 + s:8 + s]).view("<u4")[:, 0]
                same &= col == _U32.unpack_from(first, 4 + s)[0]
            for f in self.fields:
                fmt, k = _PRIM[dict(self.plan)[f]]
                o = 4 + offs[f]
                col = np.ascontiguousarray(buf[:, o:o + k]).view("<" + fmt)[:, 0]
                out[f][idx[same]] = col[same]
            for i in idx[~same]:  # another layout with the same length: walk it
                for f, v in zip(self.fields, self._one(self.raws[i])):
                    out[f][i] = v
        return out
