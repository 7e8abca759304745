"""ha_plant: the HA servo-valve loop as a lock-step node (see actuation_core.actuator_node)."""
from __future__ import annotations

import sys
from dataclasses import replace

from actuation_core.actuator_node import ActuatorNode, ActuatorSpec
from actuation_core.ros import run
from ha_plant.model import SPECS, HAParams, ha_model


def _build(values):
    p = HAParams.from_values(values)
    # supply pressure loss: the valve's flow gain falls to fault.factor of its value
    faulty = replace(p, K_q=p.K_q * values["fault.factor"])
    return (lambda mode, fault: ha_model(faulty if fault else p, mode)), (lambda x, u: {})


SPEC = ActuatorSpec(name="ha", specs=SPECS, build=_build, command_field="ha_current",
                    faults=("valve_jam", "supply_loss"),
                    fault_help="valve_jam (spool stuck at its opening), supply_loss (flow gain K_q times fault.factor)")


def main(args=None) -> None:
    sys.exit(run(lambda: ActuatorNode(SPEC), args))


if __name__ == "__main__":
    main()
