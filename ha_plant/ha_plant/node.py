"""ha_plant: the HA servo-valve loop as a lock-step node (see actuation_core.actuator_node)."""
from __future__ import annotations

import sys

from actuation_core.actuator_node import ActuatorNode, ActuatorSpec
from actuation_core.ros import run
from ha_plant.model import FAULTS, SPECS, HAParams, ha_model, with_fault


def _build(values):
    p = HAParams.from_values(values)
    return (lambda mode, fault: ha_model(with_fault(p, fault.kind, fault.factor) if fault else p, mode)), None


SPEC = ActuatorSpec(name="ha", specs=SPECS, build=_build, command_field="ha_current", faults=FAULTS)


def main(args=None) -> None:
    sys.exit(run(lambda: ActuatorNode(SPEC), args))


if __name__ == "__main__":
    main()
