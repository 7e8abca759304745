"""Shared helpers of the bag tools: one-line errors, cheap CDR peeks, QoS and type lookup.

Nothing here deserialises a whole message: the recorder and the player stay on
raw CDR bytes, and only the header stamp and the ``seq`` field are read where
needed, straight from the buffer.
"""
from __future__ import annotations

import importlib
import os
import struct
import sys
from typing import TYPE_CHECKING, Any, Callable, NoReturn

if TYPE_CHECKING:
    from actuation_core.stop import Flag

__all__ = [
    "BagError", "fail", "cli", "peek_stamp_ns", "peek_seq", "import_msg_type",
    "table_qos", "qos_to_dict", "qos_from_dict", "check_env",
]


class BagError(Exception):
    """A problem the user can fix: bad input, a missing topic, an existing output.

    Commands print ``str(err)`` as one line to stderr and exit with status 2.
    """


def fail(msg: str) -> NoReturn:
    raise BagError(msg)


def drop_stdout() -> None:
    """Point stdout at /dev/null after EPIPE (as Python's docs advise), so the flush at exit cannot fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def emit(text: str) -> None:
    """Print a command's report on stdout; a reader that left (``... | head``) loses the rest of it, not the
    command's work or exit status."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        drop_stdout()


def cli(prog: str, main: Callable[[list[str] | None], int | None], argv: list[str] | None = None) -> int:
    """Run ``main(argv)``; turn :class:`BagError` (and Ctrl-C) into one line on stderr.

    Exit status: 0 ok, 2 bad input or usage, 1 a system error such as a full disk (one line, naming
    the file), 130 interrupted, 141 (a shell's SIGPIPE status) when the reader of stdout left before the
    command finished (``... | head``): not 0, since what it would have said is unknown. No traceback for
    expected problems. A command whose exit status carries a verdict (``analyze``) catches the broken
    pipe itself and keeps it.
    """
    try:
        rc = main(argv)
    except BagError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `info ... | head`
        drop_stdout()
        return 141
    except OSError as err:  # e.g. the disk is full
        where = f": {err.filename}" if err.filename else ""
        print(f"{prog}: error: {err.strerror or err}{where}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


# ---------------------------------------------------------------------------------------------
# CDR peeks. A ROS 2 message on the wire: 4-byte encapsulation header (0x00 0x01 = little endian
# CDR), then the fields, aligned relative to the byte after the encapsulation header.
# std_msgs/Header and rosgraph_msgs/Clock both start with builtin_interfaces/Time:
# int32 sec at 4, uint32 nanosec at 8. For a message starting with a Header, frame_id follows
# (uint32 length incl. NUL at 12, characters at 16) and the next uint64 (our ``seq``) is aligned to
# 8 bytes relative to offset 4.
# ---------------------------------------------------------------------------------------------
_LE_TIME = struct.Struct("<iI")
_BE_TIME = struct.Struct(">iI")
_LE_U32 = struct.Struct("<I")
_BE_U32 = struct.Struct(">I")
_LE_U64 = struct.Struct("<Q")
_BE_U64 = struct.Struct(">Q")


def peek_stamp_ns(data: bytes) -> int:
    """Header.stamp (or Clock.clock) of a CDR message starting with a Time, in ns."""
    if data[1] == 1:
        sec, nsec = _LE_TIME.unpack_from(data, 4)
    else:
        sec, nsec = _BE_TIME.unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def peek_seq(data: bytes) -> int:
    """The uint64 right after std_msgs/Header (our ``seq`` field) of a CDR message."""
    if data[1] == 1:
        (n,) = _LE_U32.unpack_from(data, 12)
        off = 4 + ((12 + n + 7) & ~7)
        return _LE_U64.unpack_from(data, off)[0]
    (n,) = _BE_U32.unpack_from(data, 12)
    off = 4 + ((12 + n + 7) & ~7)
    return _BE_U64.unpack_from(data, off)[0]


def import_msg_type(type_name: str) -> Any:
    """The generated Python class of ``pkg/msg/Name`` (needs the package's type support)."""
    try:
        pkg, sub, cls = type_name.split("/")
    except ValueError:
        fail(f"message type {type_name!r} is not of the form package/msg/Name")
    try:
        return getattr(importlib.import_module(f"{pkg}.{sub}"), cls)
    except (ImportError, AttributeError) as exc:
        fail(f"message type {type_name} is not installed in this Python ({exc}); "
             f"build and install the '{pkg}' package first (scripts/setup)")


# ---------------------------------------------------------------------------------------------
# QoS: the topic table's QoS as rclpy profiles, and the rosbag2 (metadata version 9) dict layout
# of an offered profile: names as strings, durations as {sec, nsec}.
# ---------------------------------------------------------------------------------------------
_INFINITE_NS = 0x7FFFFFFFFFFFFFFF


def table_qos(topic: Any) -> Any:
    """rclpy QoSProfile of a :class:`actuation_core.topics.Topic`: the one every node builds."""
    from actuation_core.ros import qos

    return qos(topic)


def _dur(d: Any) -> dict[str, int]:
    ns = int(getattr(d, "nanoseconds", d))
    if ns >= _INFINITE_NS or ns < 0:
        return {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 writes it
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(q: Any) -> dict[str, Any]:
    """rosbag2 v9 dict of an rclpy QoSProfile."""
    return {
        "history": q.history.name.lower(),
        "depth": int(q.depth),
        "reliability": q.reliability.name.lower(),
        "durability": q.durability.name.lower(),
        "deadline": _dur(q.deadline),
        "lifespan": _dur(q.lifespan),
        "liveliness": q.liveliness.name.lower(),
        "liveliness_lease_duration": _dur(q.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
    }


def qos_from_dict(d: dict[str, Any], fallback: Any = None) -> Any:
    """rclpy QoSProfile for republishing a recorded offer (history/depth kept, deadlines dropped)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    def pick(enum: Any, value: Any, default: Any) -> Any:
        if isinstance(value, int):
            try:
                return enum(value)
            except ValueError:
                return default
        try:
            return enum[str(value).upper()]
        except KeyError:
            return default

    base = fallback or QoSProfile(depth=10)
    history = pick(HistoryPolicy, d.get("history"), base.history)
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL):
        history = HistoryPolicy.KEEP_LAST
    reliability = pick(ReliabilityPolicy, d.get("reliability"), base.reliability)
    if reliability not in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        reliability = base.reliability
    durability = pick(DurabilityPolicy, d.get("durability"), base.durability)
    if durability not in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        durability = base.durability
    depth = int(d.get("depth") or base.depth or 10)
    return QoSProfile(history=history, depth=max(depth, 1), reliability=reliability, durability=durability)


def check_env(prog: str) -> None:
    """Warn (once, to stderr) when DDS discovery is not limited to this machine."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").upper() not in ("LOCALHOST", "OFF"):
        print(f"{prog}: warning: ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST; "
              "DDS discovery may leave this machine", file=sys.stderr)


def stop_flag() -> "Flag":
    """The process's stop flag (actuation_core.stop), armed: SIGINT/SIGTERM/SIGHUP only set it.

    The commands check the flag between two messages, so a signal never interrupts a write or a send.
    """
    from actuation_core.stop import arm  # noqa: PLC0415

    return arm()
