"""eha_plant: the EHA motor-pump loop as a lock-step node (see actuation_core.actuator_node)."""
from __future__ import annotations

import sys

from actuation_core.actuator_node import ActuatorNode, ActuatorSpec
from actuation_core.ros import run
from eha_plant.model import FAULTS, SPECS, EHAParams, eha_model, motor_readout, with_fault


def _build(values):
    p = EHAParams.from_values(values)
    return (lambda mode, fault: eha_model(with_fault(p, fault.kind, fault.factor) if fault else p, mode)), \
        motor_readout(p)


SPEC = ActuatorSpec(name="eha", specs=SPECS, build=_build, command_field="eha_voltage", faults=FAULTS)


def main(args=None) -> None:
    sys.exit(run(lambda: ActuatorNode(SPEC), args))


if __name__ == "__main__":
    main()
