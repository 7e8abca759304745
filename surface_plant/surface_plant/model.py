"""Control-surface dynamics, Eq. (5) of the paper (no ROS imports).

::

    m_d a_d = F_h + F_e - B_d v_d - K_d x_d - F_L

The surface moves by small angles, so the linear displacement ``x_d = r_d theta_d``
is used throughout. Table 5 gives ``B_d`` in N*m*s/rad; it is used here as the
linear coefficient in N*s/m, the only reading that fits Eq. (5). A positive
load ``F_L`` opposes positive displacement. States ``(x_d, v_d)``; inputs
``(ha_force, eha_force, load)``; outputs ``(position, velocity, acceleration)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from actuation_core.lti import LinearModel
from actuation_core.params import Spec, non_negative, positive, validate

__all__ = ["SPECS", "SurfaceParams", "surface_model"]

SPECS: tuple[Spec, ...] = (
    Spec("surface.mass", "kg", "equivalent mass of the control surface m_d", low=1e-2, high=1e6),
    non_negative("surface.damping", "N*s/m", "viscous damping coefficient B_d", high=1e8),
    non_negative("surface.aero_stiffness", "N/m", "aero-elastic stiffness K_d", high=1e10),
)


@dataclass(frozen=True)
class SurfaceParams:
    """Surface parameters in SI units."""

    m: float
    B: float
    K: float

    @classmethod
    def from_values(cls, values: Mapping[str, Any], owner: str = "surface_plant") -> "SurfaceParams":
        p = validate(SPECS, values, owner)
        return cls(m=p["surface.mass"], B=p["surface.damping"], K=p["surface.aero_stiffness"])


def surface_model(p: SurfaceParams) -> LinearModel:
    """Continuous surface model, inputs (ha_force [N], eha_force [N], load [N])."""
    a = np.array([[0.0, 1.0], [-p.K / p.m, -p.B / p.m]])
    b = np.array([[0.0, 0.0, 0.0], [1.0 / p.m, 1.0 / p.m, -1.0 / p.m]])
    C = np.vstack([np.eye(2), a[1]])
    D = np.vstack([np.zeros((2, 3)), b[1]])
    return LinearModel(a, b, C, D, states=("position", "velocity"),
                       inputs=("ha_force", "eha_force", "load"), outputs=("position", "velocity", "acceleration"))
