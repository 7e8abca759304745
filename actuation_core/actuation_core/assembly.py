"""Assembly of the actuator and surface models into one monolithic linear model (no ROS imports).

The three sub-models are connected exactly as the distributed nodes connect
them: each actuator's ``surface_position`` input is the surface position, the
surface's ``ha_force``/``eha_force`` inputs are the actuators' force outputs.
The result is the yardstick for the distributed run.
"""
from __future__ import annotations

import numpy as np

from actuation_core.lti import LinearModel

__all__ = ["assemble"]


def assemble(ha: LinearModel, eha: LinearModel, surface: LinearModel) -> LinearModel:
    """Couple ``ha`` and ``eha`` (inputs ``(command, surface_position)``, output 0 = force) with
    ``surface`` (inputs ``(ha_force, eha_force, load)``, output 0 = position, no feed-through).

    States ``[ha..., eha..., surface...]``; inputs ``(ha_command, eha_command, load)``; outputs
    ``(ha_force, eha_force, surface_position, surface_velocity, surface_acceleration)``.
    """
    if np.any(surface.D[0]):
        raise ValueError("surface position must not depend directly on the forces")
    nh, ne, ns = ha.A.shape[0], eha.A.shape[0], surface.A.shape[0]
    n = nh + ne + ns
    sh, se, ss = slice(0, nh), slice(nh, nh + ne), slice(nh + ne, n)
    cpos = np.zeros((1, n))
    cpos[0, ss] = surface.C[0]
    # force outputs as rows over the full state (feed-through of the surface position)
    f_h = np.zeros((1, n))
    f_h[0, sh] = ha.C[0]
    f_h += ha.D[0, 1] * cpos
    f_e = np.zeros((1, n))
    f_e[0, se] = eha.C[0]
    f_e += eha.D[0, 1] * cpos
    A = np.zeros((n, n))
    A[sh, sh] = ha.A
    A[se, se] = eha.A
    A[ss, ss] = surface.A
    A[sh] += np.outer(ha.B[:, 1], cpos)
    A[se] += np.outer(eha.B[:, 1], cpos)
    A[ss] += np.outer(surface.B[:, 0], f_h) + np.outer(surface.B[:, 1], f_e)
    B = np.zeros((n, 3))
    B[sh, 0] = ha.B[:, 0]
    B[se, 1] = eha.B[:, 0]
    B[ss, 2] = surface.B[:, 2]
    # outputs: forces, surface position, velocity, acceleration
    acc = np.zeros((1, n))
    acc[0, ss] = surface.C[2]
    acc += surface.D[2, 0] * f_h + surface.D[2, 1] * f_e
    C = np.vstack([f_h, f_e, cpos, np.eye(n)[ss][1:2] if ns > 1 else np.zeros((1, n)), acc])
    D = np.zeros((5, 3))
    D[4, 2] = surface.D[2, 2]
    states = tuple(f"ha.{s}" for s in ha.states) + tuple(f"eha.{s}" for s in eha.states) + tuple(
        f"surface.{s}" for s in surface.states)
    return LinearModel(A, B, C, D, states=states, inputs=("ha_command", "eha_command", "load"),
                       outputs=("ha_force", "eha_force", "surface_position", "surface_velocity",
                                "surface_acceleration"))
