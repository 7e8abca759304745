"""Hydraulic actuator (HA): servo valve + cylinder, Eqs. (1)-(2) of the paper (no ROS imports).

Reading of Eq. (1): the paper prints ``dx_v/dt = K_i I_s``, but its units
(K_i in m/A), its block diagram and the feed-forward law Eq. (10) only make
sense with the spool displacement proportional to the current, ``x_v = K_i I_s``
(a valve much faster than the actuator). This module uses ``x_v = K_i I_s``::

    Q_h = K_q K_i I_s - K_c P_h          (valve, linearised at null)

and the cylinder of :mod:`actuation_core.cylinder`. States ``(x, v, P)``;
inputs ``(servo_current, surface_position)``; outputs
``(force, position, velocity, load_pressure)``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from actuation_core.cylinder import CYLINDER_SPECS, OUTPUTS, Cylinder, cylinder_matrices
from actuation_core.lti import LinearModel
from actuation_core.params import Spec, non_negative, positive, validate

__all__ = ["SPECS", "FAULTS", "HAParams", "ha_model", "with_fault"]

SPECS: tuple[Spec, ...] = (
    positive("servo_valve.opening_gain", "m/A", "spool opening per current K_i", high=1.0),
    positive("servo_valve.flow_gain", "m^2/s", "flow per spool opening at null pressure drop K_q", high=1e3),
    non_negative("servo_valve.pressure_gain", "m^3/(s*Pa)", "valve flow/pressure gain K_c", high=1e-6),
) + CYLINDER_SPECS


#: plant faults of the HA (``fault.kind`` of ha_plant) and what each does
FAULTS: dict[str, str] = {
    "valve_jam": "servo-valve spool stuck at its opening: the current has no effect",
    "supply_loss": "supply pressure loss: the valve's flow gain K_q falls to fault.factor of its value",
}


@dataclass(frozen=True)
class HAParams:
    """HA parameters in SI units (Table 5 symbols)."""

    K_i: float
    K_q: float
    K_c: float
    cyl: Cylinder

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "ha_plant") -> "HAParams":
        """Validate a flat mapping of dotted ROS names (see :data:`SPECS`)."""
        p = validate(SPECS, values, owner)
        return cls(K_i=p["servo_valve.opening_gain"], K_q=p["servo_valve.flow_gain"],
                   K_c=p["servo_valve.pressure_gain"], cyl=Cylinder.from_validated(p))

    @property
    def K_ce(self) -> float:
        """Total flow/pressure coefficient K_c + C_hl [m^3/(s*Pa)]."""
        return self.K_c + self.cyl.C_l

    @property
    def velocity_gain(self) -> float:
        """No-load rod velocity per servo current K_q K_i / A [m/(s*A)]."""
        return self.K_q * self.K_i / self.cyl.A


def ha_model(p: HAParams, mode: str = "active") -> LinearModel:
    """Continuous HA model, states (x, v, P), inputs (servo_current [A], surface_position [m]).

    ``mode="damping"``: the servo valve is isolated and the cylinder bypassed (passive actuator).
    """
    a, b_xd, C, d_xd = cylinder_matrices(p.cyl, 3, mode)
    k_oil = 4.0 * p.cyl.E / p.cyl.V
    b = np.zeros((3, 2))
    if mode == "active":
        a[2, 2] -= k_oil * p.K_c
        b[2, 0] = k_oil * p.K_q * p.K_i
    b[:, 1] = b_xd
    D = np.zeros((len(OUTPUTS), 2))
    D[:, 1] = d_xd
    return LinearModel(a, b, C, D, states=("position", "velocity", "load_pressure"),
                       inputs=("servo_current", "surface_position"), outputs=OUTPUTS)


def with_fault(p: HAParams, kind: str, factor: float) -> HAParams:
    """Parameters of the HA under plant fault ``kind`` (see :data:`FAULTS`).

    ``valve_jam`` changes no parameter: the held command is the caller's (``actuation_core.plant_fault``).
    """
    if kind not in ("none", *FAULTS):
        raise ValueError(f"HA plant fault {kind!r}: expected one of none, {', '.join(FAULTS)}")
    return replace(p, K_q=p.K_q * factor) if kind == "supply_loss" else p
