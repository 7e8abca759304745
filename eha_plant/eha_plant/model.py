"""Electro-hydrostatic actuator (EHA): motor + pump + cylinder, Eqs. (3)-(4) (no ROS imports).

::

    U_e = K_e w + L_e di/dt + R_e i
    K_m i = V_p P_e + J_m dw/dt + B_m w,       V_p = V / (2 pi)
    Q_e = V_p w                                 (pump flow into the cylinder)

and the cylinder of :mod:`actuation_core.cylinder`. As in the paper the
armature inductance is neglected by default (``i = (U_e - K_e w) / R_e``, so
``B_me = K_e K_m / R_e + B_m``); ``motor.model_inductance: true`` keeps the
current as a state. States ``(x, v, P, w[, i])``; inputs
``(motor_voltage, surface_position)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np

from actuation_core.cylinder import CYLINDER_SPECS, OUTPUTS, Cylinder, cylinder_matrices
from actuation_core.lti import LinearModel
from actuation_core.params import Spec, non_negative, positive, validate

__all__ = ["SPECS", "FAULTS", "EHAParams", "eha_model", "motor_readout", "with_fault"]

SPECS: tuple[Spec, ...] = (
    Spec("motor.inductance", "H", "armature inductance L_e", low=1e-6, high=10.0),
    Spec("motor.resistance", "ohm", "armature resistance R_e", low=1e-4, high=1e3),
    positive("motor.back_emf_constant", "V*s/rad", "back-EMF constant K_e", high=100.0),
    Spec("motor.inertia", "kg*m^2", "inertia of rotor, shaft and pump J_m", low=1e-7, high=10.0),
    non_negative("motor.damping", "N*m*s/rad", "damping between motor and shaft B_m", high=100.0),
    positive("motor.torque_constant", "N*m/A", "electromagnetic torque constant K_m", high=100.0),
    Spec("motor.model_inductance", "-", "keep the armature current as a state (the paper neglects L_e)",
         kind=bool, default=False),
    Spec("pump.displacement", "m^3/rev", "pump displacement per revolution V", low=1e-9, high=1e-2),
) + CYLINDER_SPECS


#: plant faults of the EHA (``fault.kind`` of eha_plant) and what each does
FAULTS: dict[str, str] = {
    "torque_loss": "motor torque loss: the torque constant K_m falls to fault.factor of its value",
}


@dataclass(frozen=True)
class EHAParams:
    """EHA parameters in SI units (Table 5 symbols)."""

    L_e: float
    R_e: float
    K_e: float
    J_m: float
    B_m: float
    K_m: float
    displacement: float
    cyl: Cylinder
    model_inductance: bool = False

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "eha_plant") -> "EHAParams":
        """Validate a flat mapping of dotted ROS names (see :data:`SPECS`)."""
        p = validate(SPECS, values, owner)
        return cls(L_e=p["motor.inductance"], R_e=p["motor.resistance"], K_e=p["motor.back_emf_constant"],
                   J_m=p["motor.inertia"], B_m=p["motor.damping"], K_m=p["motor.torque_constant"],
                   displacement=p["pump.displacement"], cyl=Cylinder.from_validated(p),
                   model_inductance=p["motor.model_inductance"])

    @property
    def V_p(self) -> float:
        """Pump displacement per radian V / 2 pi [m^3/rad]."""
        return self.displacement / (2.0 * math.pi)

    @property
    def B_me(self) -> float:
        """Equivalent motor damping K_e K_m / R_e + B_m [N*m*s/rad]."""
        return self.K_e * self.K_m / self.R_e + self.B_m

    @property
    def velocity_gain(self) -> float:
        """No-load steady rod velocity per motor voltage [m/(s*V)] (leakage neglected)."""
        return self.K_m / self.R_e / self.B_me * self.V_p / self.cyl.A


def eha_model(p: EHAParams, mode: str = "active") -> LinearModel:
    """Continuous EHA model, inputs (motor_voltage [V], surface_position [m]).

    ``mode="damping"``: the pump is isolated from the bypassed cylinder (passive actuator);
    the motor keeps its own dynamics, unloaded.
    """
    n = 5 if p.model_inductance else 4
    a, b_xd, C, d_xd = cylinder_matrices(p.cyl, n, mode)
    k_oil = 4.0 * p.cyl.E / p.cyl.V
    b = np.zeros((n, 2))
    b[:, 1] = b_xd
    if mode == "active":
        a[2, 3] = k_oil * p.V_p                   # pump flow V_p w
        a[3, 2] = -p.V_p / p.J_m                  # load torque V_p P
    if p.model_inductance:
        a[3, 3] = -p.B_m / p.J_m
        a[3, 4] = p.K_m / p.J_m
        a[4, 3] = -p.K_e / p.L_e
        a[4, 4] = -p.R_e / p.L_e
        b[4, 0] = 1.0 / p.L_e
        states = ("position", "velocity", "load_pressure", "motor_speed", "motor_current")
    else:
        a[3, 3] = -p.B_me / p.J_m
        b[3, 0] = p.K_m / (p.R_e * p.J_m)
        states = ("position", "velocity", "load_pressure", "motor_speed")
    D = np.zeros((len(OUTPUTS), 2))
    D[:, 1] = d_xd
    return LinearModel(a, b, C, D, states=states, inputs=("motor_voltage", "surface_position"), outputs=OUTPUTS)


def motor_readout(p: EHAParams) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``(C, D)`` of the motor speed and armature current, linear in the state and ``(voltage, x_d)``
    (the current is a state when the inductance is modelled, else ``(voltage - K_e omega) / R_e``)."""
    n = 5 if p.model_inductance else 4
    c, d = np.zeros((2, n)), np.zeros((2, 2))
    c[0, 3] = 1.0
    if p.model_inductance:
        c[1, 4] = 1.0
    else:
        c[1, 3] = -p.K_e / p.R_e
        d[1, 0] = 1.0 / p.R_e
    return c, d


def motor_current(p: EHAParams, x: np.ndarray, voltage: float) -> float:
    """Armature current [A] for state ``x`` under ``voltage`` (a state when the inductance is modelled)."""
    if p.model_inductance:
        return float(x[4])
    return (voltage - p.K_e * float(x[3])) / p.R_e


def with_fault(p: EHAParams, kind: str, factor: float) -> EHAParams:
    """Parameters of the EHA under plant fault ``kind`` (see :data:`FAULTS`)."""
    if kind not in ("none", *FAULTS):
        raise ValueError(f"EHA plant fault {kind!r}: expected one of none, {', '.join(FAULTS)}")
    return replace(p, K_m=p.K_m * factor) if kind == "torque_loss" else p
