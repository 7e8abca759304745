"""The process's stop flag: SIGINT, SIGTERM and SIGHUP only set it (no ROS imports, nothing heavy).

Every executable of the project arms it first thing (:mod:`actuation_core.entry`), before numpy,
scipy or rclpy are imported, so a Ctrl-C at any moment, also while the process is still importing
or discovering its peers, ends in a clean exit 0 instead of a ``KeyboardInterrupt`` traceback. The
spin loops (:func:`actuation_core.ros.run`, the recorder, the player) look at the flag between two
callbacks, so a signal never lands inside a callback or a write, and the ROS context stays valid
until the node is destroyed. What remains: the interpreter's own start-up before the first line
of Python runs (a few tens of ms), where the kernel's default action applies.
"""
from __future__ import annotations

import os
import signal
import sys
import threading

__all__ = ["Flag", "STOP", "SIGNALS", "arm", "stopping"]


class Flag:
    """A flag that a signal handler may set at any moment: ``set`` and ``is_set`` take no lock.

    ``threading.Event.set`` takes the Event's lock, and a second signal arriving while the handler held it (two
    signals close together: launch's SIGINT then SIGTERM, a double Ctrl-C, a parent's death signal during a
    stop) ran the handler again inside that one, where it waited forever for the lock its own thread held:
    seen in main's CI of 6023315, a recorder and ha_plant deadlocked in ``_on_signal`` after the runner's
    SIGKILL, the bag never finalised. A plain attribute is set atomically under the GIL.
    """

    __slots__ = ("_flag",)

    def __init__(self) -> None:
        self._flag = False

    def set(self) -> None:
        self._flag = True

    def is_set(self) -> bool:
        return self._flag


#: set by the first SIGINT/SIGTERM/SIGHUP (or by code that wants the process to stop)
STOP = Flag()
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: the signal that set STOP (0: none yet)
received = [0]
#: True while nothing needs cleaning up (imports, building the node): a signal then ends the process at once
_exit_now = [False]


def _on_signal(signum: int, frame: object) -> None:  # noqa: ARG001
    received[0] = received[0] or signum
    STOP.set()
    if _exit_now[0]:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(0)


def arm(exit_now: bool = False) -> Flag:
    """Install the handlers (main thread only; idempotent); returns :data:`STOP`.

    ``exit_now``: until ``arm()`` is called again without it, a signal ends the process at once with
    exit code 0 (for the imports and the construction of a node, which can take seconds on a loaded
    machine and have nothing to clean up); afterwards a signal only sets the flag.
    """
    _exit_now[0] = exit_now
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNALS:
            if signal.getsignal(sig) is not _on_signal:
                signal.signal(sig, _on_signal)
    if exit_now and STOP.is_set():
        _on_signal(received[0], None)
    return STOP


def stopping() -> bool:
    return STOP.is_set()
