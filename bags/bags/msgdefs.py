"""Full ``ros2msg`` message definitions and RIHS01 type hashes, as rosbag2 embeds them.

A bag must carry, per type, the ``.msg`` text of the type followed by the text
of every type it uses (recursively), each introduced by a line of 80 ``=`` and
``MSG: pkg/Name`` -- the layout of rosbag2's ``LocalMessageDefinitionSource``.
With that, readers (rosbags, Foxglove, mcap-ros2-support, rosbag2) decode the
bag without having the types installed.

The texts come from ``share/<pkg>/msg/<Name>.msg`` of the installed packages
(AMENT_PREFIX_PATH, this Python's prefix), the hash from the ``.json`` type
description rosidl installs beside it. When a package is not installed the
definition falls back to the source tree (``interfaces/msg`` of this repository)
or, for the standard ROS 2 types, to the rosbags type store; the hash is then
computed from the definition with rosbags.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

__all__ = ["full_definition", "type_hash", "msg_text", "DefinitionNotFound"]

SEP = "=" * 80 + "\n"
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
               "int32", "uint32", "int64", "uint64", "string", "wstring"}


class DefinitionNotFound(LookupError):
    pass


def _prefixes() -> list[Path]:
    out: list[Path] = []
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if p:
            out.append(Path(p))
    out.append(Path(sys.prefix))
    here = Path(__file__).resolve()
    # installed as <prefix>/lib/python3.X/site-packages/bags/msgdefs.py
    if len(here.parents) > 4:
        out.append(here.parents[4])
    return out


def _source_tree_msg(pkg: str, name: str) -> Path | None:
    """``<repo>/<pkg>/msg/<Name>.msg`` when running from the source tree."""
    here = Path(__file__).resolve()
    for up in here.parents[:4]:
        cand = up / pkg / "msg" / f"{name}.msg"
        if cand.is_file():
            return cand
    return None


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise DefinitionNotFound(f"type name {type_name!r} not understood")


@lru_cache(maxsize=None)
def _find_file(pkg: str, name: str, ext: str) -> Path | None:
    for prefix in _prefixes():
        cand = prefix / "share" / pkg / "msg" / f"{name}{ext}"
        if cand.is_file():
            return cand
    return None


@lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The ``.msg`` text of one type (``pkg/msg/Name`` or ``pkg/Name``)."""
    pkg, name = _split(type_name)
    path = _find_file(pkg, name, ".msg") or _source_tree_msg(pkg, name)
    if path is not None:
        return path.read_text()
    try:  # standard types known to rosbags (no comments, same fields)
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_JAZZY)
        full = f"{pkg}/msg/{name}"
        if full in store.fielddefs:
            text, _ = store.generate_msgdef(full, ros_version=2)
            return text.split("\n" + SEP, 1)[0].rstrip("\n") + "\n"
    except Exception:  # pragma: no cover - rosbags missing
        pass
    raise DefinitionNotFound(f"no .msg definition found for {type_name} (looked in share/{pkg}/msg of "
                             f"AMENT_PREFIX_PATH and {sys.prefix})")


def _deps(text: str, pkg: str) -> list[str]:
    deps: set[str] = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{pkg}/{t}")
    return sorted(deps)


@lru_cache(maxsize=None)
def full_definition(type_name: str) -> str:
    """Concatenated definition of ``type_name`` and all its dependencies (rosbag2 layout)."""
    seen: set[str] = set()

    def rec(t: str, depth: int) -> str:
        if depth > 50:
            raise DefinitionNotFound(f"recursion too deep resolving {type_name}")
        pkg, _ = _split(t)
        text = msg_text(t)
        out = text
        for dep in _deps(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + SEP + f"MSG: {dep}\n" + rec(dep, depth + 1)
        return out

    return rec(type_name, 0)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 hash of ``pkg/msg/Name`` (from rosidl's .json, else computed with rosbags)."""
    pkg, name = _split(type_name)
    path = _find_file(pkg, name, ".json")
    full = f"{pkg}/msg/{name}"
    if path is not None:
        try:
            doc = json.loads(path.read_text())
            for h in doc.get("type_hashes", []):
                if h.get("type_name") == full:
                    return str(h["hash_string"])
        except (OSError, ValueError, KeyError):
            pass
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(full_definition(type_name), full))
    return store.hash_rihs01(full)
