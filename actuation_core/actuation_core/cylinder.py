"""The hydraulic cylinder and rod attachment shared by the HA and the EHA (no ROS imports).

Eqs. (2)/(4) of the paper plus the attachment Eq. (6)::

    dP/dt    = 4 E / V (Q - A v - C_l P)        Q: flow delivered by the valve or pump
    m dv/dt  = A P - B v - F
    F        = K (x - x_d)

States are ordered ``(x, v, P, ...)``; models append their own states after these.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from actuation_core.params import Spec, non_negative, positive

__all__ = ["CYLINDER_SPECS", "Cylinder", "OUTPUTS", "STATE_OUTPUTS", "cylinder_matrices", "state_readout"]

CYLINDER_SPECS: tuple[Spec, ...] = (
    Spec("cylinder.area", "m^2", "piston area A", low=1e-6, high=1.0),
    Spec("cylinder.bulk_modulus", "Pa", "effective bulk modulus E", low=1e6, high=1e10),
    Spec("cylinder.volume", "m^3", "total cylinder volume V", low=1e-8, high=1.0),
    Spec("cylinder.rod_mass", "kg", "mass of the cylinder rod m", low=1e-3, high=1e5),
    non_negative("cylinder.viscous_damping", "N*s/m", "viscous resistance in the cylinder B", high=1e8),
    non_negative("cylinder.leakage", "m^3/(s*Pa)", "leakage coefficient C_l", high=1e-6),
    Spec("transmission_stiffness", "N/m", "stiffness K of the rod-surface attachment (missing from Table 5)",
         low=1e3, high=1e10),
    positive("damping_mode.coefficient", "N*s/m",
             "passive (damping) mode: viscous coefficient of the bypassed cylinder, chambers joined by an orifice",
             default=5.0e4, high=1e8),
)

#: operating modes of an actuator model
MODES = ("active", "damping")

OUTPUTS = ("force", "position", "velocity", "load_pressure")

#: what an actuator reports of itself (interfaces/msg/ActuatorState, in this order): the model's outputs, the
#: command applied over the step, the EHA motor's speed and current (0 for the HA)
STATE_OUTPUTS = OUTPUTS + ("command", "motor_speed", "motor_current")


def state_readout(model, motor: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(C_y, D_y)`` of :data:`STATE_OUTPUTS` for an actuator ``model`` (inputs ``(command, surface_position)``).

    ``motor``: the ``(2, n)`` and ``(2, 2)`` rows of the motor speed and current (the EHA's); zero without.
    """
    n = model.A.shape[0]
    c = np.zeros((len(STATE_OUTPUTS), n))
    d = np.zeros((len(STATE_OUTPUTS), 2))
    c[:len(OUTPUTS)], d[:len(OUTPUTS)] = model.C[:len(OUTPUTS)], model.D[:len(OUTPUTS)]
    d[len(OUTPUTS), 0] = 1.0
    if motor is not None:
        c[len(OUTPUTS) + 1:], d[len(OUTPUTS) + 1:] = motor
    return c, d


@dataclass(frozen=True)
class Cylinder:
    """Cylinder and attachment parameters, SI units."""

    A: float
    E: float
    V: float
    m: float
    B: float
    C_l: float
    K: float
    B_bypass: float = 5.0e4

    @classmethod
    def from_validated(cls, p: Mapping[str, float]) -> "Cylinder":
        return cls(A=p["cylinder.area"], E=p["cylinder.bulk_modulus"], V=p["cylinder.volume"],
                   m=p["cylinder.rod_mass"], B=p["cylinder.viscous_damping"], C_l=p["cylinder.leakage"],
                   K=p["transmission_stiffness"], B_bypass=p["damping_mode.coefficient"])

    @property
    def hydraulic_stiffness(self) -> float:
        """Oil-column stiffness 4 E A^2 / V [N/m]."""
        return 4.0 * self.E * self.A ** 2 / self.V


def cylinder_matrices(c: Cylinder, n: int, mode: str = "active"
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cylinder part of an ``n``-state actuator model.

    Returns ``(A, b_xd, C, d_xd)``: the rows of the state matrix for
    ``(x, v, P)`` (the flow source still to be added to row 2 by the caller,
    in ``active`` mode only), the column of the surface-position input, and
    the output matrix rows for :data:`OUTPUTS` with their surface-position
    feed-through.

    In ``damping`` mode (the passive actuator of the A/P mode) the chambers
    are joined through a bypass orifice of conductance ``G = A^2 / B_bypass``,
    so that at low frequency the rod feels the viscous force ``B_bypass v``.
    """
    if mode not in MODES:
        raise ValueError(f"actuator mode {mode!r}: expected one of {', '.join(MODES)}")
    a = np.zeros((n, n))
    b_xd = np.zeros(n)
    k_oil = 4.0 * c.E / c.V
    a[0, 1] = 1.0
    a[1, 0] = -c.K / c.m
    a[1, 1] = -c.B / c.m
    a[1, 2] = c.A / c.m
    b_xd[1] = c.K / c.m
    a[2, 1] = -k_oil * c.A
    a[2, 2] = -k_oil * (c.C_l + (c.A ** 2 / c.B_bypass if mode == "damping" else 0.0))
    C = np.zeros((len(OUTPUTS), n))
    C[0, 0] = c.K
    C[1, 0] = 1.0
    C[2, 1] = 1.0
    C[3, 2] = 1.0
    d_xd = np.array([-c.K, 0.0, 0.0, 0.0])
    return a, b_xd, C, d_xd
