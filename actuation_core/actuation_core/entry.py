"""Entry points of the executables: the stop flag is armed before the node's module is imported.

``console_scripts`` name these functions, so ``ros2 run``, ``ros2 launch`` and the runner start
every executable through here; a signal during the imports (numpy, scipy, rclpy: about a second on
a loaded machine) then sets the flag instead of raising ``KeyboardInterrupt`` in the middle of an
import (see :mod:`actuation_core.stop`). The runner (``run``) leaves the same way, without the flag
(:func:`runner`).
"""
from __future__ import annotations

import faulthandler
import importlib
import os
import sys
from typing import NoReturn

from actuation_core.stop import arm

__all__ = ["leave", "runner", "start"]


def start(module: str, function: str = "main") -> int:
    """Arm the stop flag, import ``module``, run its ``function()`` and leave with its exit code.

    The process leaves through ``os._exit`` once ``function`` is done (:func:`leave`; its node destroyed, the ROS
    context shut down, which flushes the ROS log files): the interpreter's own finalisation (a full garbage
    collection and the teardown of numpy, scipy and rclpy) took 0.3 to 0.7 s on a loaded 2-core machine and was
    the main thread's ``gc_collect_main`` that py-spy showed after a SIGINT.
    """
    arm(exit_now=True)
    leave(_call(module, function))


def runner() -> int:
    """``run`` (actuation_bringup.runner): leaves as the nodes do (:func:`leave`), with faulthandler on.

    Its DDS participants (the runner's own node, the judge's) were otherwise deleted by the interpreter's
    finalisation, with DDS threads still running: main's CI of e6918dc had the runner end by SIGSEGV (-11), with
    no stack, right after surface_plant refused a parameter (exit 2 expected). Not reproduced in 15 tries;
    faulthandler prints the stacks of a crash from here on. The stop flag is not armed: the runner has its own
    signal handling (a signal during its imports still interrupts it, and it does not exit 0 then).
    """
    faulthandler.enable()
    leave(_call("actuation_bringup.runner", "main"))


def _call(module: str, function: str) -> int:
    """``module.function()``'s exit code (``sys.exit`` inside it included), as an int."""
    try:
        code = getattr(importlib.import_module(module), function)()
    except SystemExit as exc:
        code = exc.code
    if code is None:
        return 0
    if not isinstance(code, int):  # sys.exit("message")
        print(code, file=sys.stderr)
        return 1
    return code


def leave(code: int) -> NoReturn:
    """Flush stdout and stderr, then end the process with ``code`` (``os._exit``: no interpreter finalisation)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def surface_plant() -> int:
    return start("surface_plant.node")


def ha_plant() -> int:
    return start("ha_plant.node")


def eha_plant() -> int:
    return start("eha_plant.node")


def sync_controller() -> int:
    return start("sync_controller.node")


def fcc_emulator() -> int:
    return start("actuation_bringup.fcc_emulator")


def recorder() -> int:
    return start("bags.recorder")


def play() -> int:
    return start("bags.play")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(start(sys.argv.pop(1)))
