"""Every parameter sync_controller declares, in one ROS-free place: the node declares them, and tools that must
refuse a bad controller setting before any node starts (``closed_loop``) check them here.

:data:`PARAMETER_SPECS` are the node's own parameters; its nominal plant models are :data:`MODEL_PREFIXES` +
the actuators' model specs (``ha.*``: :data:`ha_plant.model.SPECS`, ``eha.*``: :data:`eha_plant.model.SPECS`).
"""
from __future__ import annotations

from actuation_core.integrity import RUN_SPECS
from actuation_core.params import Spec, positive
from sync_controller.control import LIMIT_SPECS, PID_SPECS
from sync_controller.controllers import CONTROLLERS, controller_specs
from sync_controller.demand import DEMAND_SPECS, FCC_SPECS
from sync_controller.faults import INPUT_FAULT_SPECS, WATCHDOG_SPECS
from sync_controller.monitor import MONITOR_SPECS
from sync_controller.supervisor import MODES

__all__ = ["NODE_SPECS", "PARAMETER_SPECS", "MODEL_PREFIXES"]

NODE_SPECS = (
    positive("control_rate", "Hz", "sampling rate of the controller = 1 / exchange step", default=1000.0,
             high=100000.0),
    Spec("controller", "-", "control strategy at start", kind=str, choices=CONTROLLERS, default="pid"),
    Spec("mode", "-", "operating mode at start", kind=str, choices=MODES, default="active_active"),
)

#: every parameter of the node but its models, in the order it declares them
PARAMETER_SPECS = (NODE_SPECS + DEMAND_SPECS + FCC_SPECS + LIMIT_SPECS + PID_SPECS + controller_specs()
                   + WATCHDOG_SPECS + INPUT_FAULT_SPECS + RUN_SPECS + MONITOR_SPECS)

#: the prefixes of the controller's nominal plant models (the HA's and the EHA's parameters)
MODEL_PREFIXES = ("ha.", "eha.")
