"""Entry points of the executables: the stop flag is armed before the node's module is imported.

``console_scripts`` name these functions, so ``ros2 run``, ``ros2 launch`` and the runner start
every executable through here; a signal during the imports (numpy, scipy, rclpy: about a second on
a loaded machine) then sets the flag instead of raising ``KeyboardInterrupt`` in the middle of an
import (see :mod:`actuation_core.stop`).
"""
from __future__ import annotations

import importlib
import os
import sys

from actuation_core.stop import arm

__all__ = ["start"]


def start(module: str, function: str = "main") -> int:
    """Arm the stop flag, import ``module``, run its ``function()`` and leave with its exit code.

    The process leaves through ``os._exit`` once ``function`` is done (its node destroyed, the ROS
    context shut down, which flushes the ROS log files; stdout and stderr are flushed here): the
    interpreter's own finalisation (a full garbage collection and the teardown of numpy, scipy and
    rclpy) took 0.3 to 0.7 s on a loaded 2-core machine and was the main thread's ``gc_collect_main``
    that py-spy showed after a SIGINT.
    """
    arm(exit_now=True)
    try:
        code = getattr(importlib.import_module(module), function)()
    except SystemExit as exc:
        code = exc.code
    if code is None:
        code = 0
    elif not isinstance(code, int):  # sys.exit("message")
        print(code, file=sys.stderr)
        code = 1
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
