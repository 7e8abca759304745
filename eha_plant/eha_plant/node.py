"""eha_plant: the EHA motor-pump loop as a lock-step node (see actuation_core.actuator_node)."""
from __future__ import annotations

import sys
from dataclasses import replace

from actuation_core.actuator_node import ActuatorNode, ActuatorSpec
from actuation_core.ros import run
from eha_plant.model import SPECS, EHAParams, eha_model, motor_current


def _build(values):
    p = EHAParams.from_values(values)
    # motor torque loss: the torque constant falls to fault.factor of its value
    faulty = replace(p, K_m=p.K_m * values["fault.factor"])
    return (lambda mode, fault: eha_model(faulty if fault else p, mode)), (
        lambda x, u: {"motor_speed": float(x[3]), "motor_current": motor_current(p, x, u)})


SPEC = ActuatorSpec(name="eha", specs=SPECS, build=_build, command_field="eha_voltage",
                    faults=("torque_loss",), fault_help="torque_loss (torque constant K_m times fault.factor)")


def main(args=None) -> None:
    sys.exit(run(lambda: ActuatorNode(SPEC), args))


if __name__ == "__main__":
    main()
