"""Stand-in for a lost actuator: its damping (bypassed-cylinder) model, run by the surface (no ROS imports).

When an actuator's node is gone the lock-step would wait for its force map
forever. The surface then takes over that actuator with the actuator's own
damping-mode model (the passive actuator of the A/P mode): it first finishes
the step the actuator was in (from the state the actuator sent with its last
map, the surface trajectory solved for that step and the command applied),
then integrates the damping model itself, step after step, with the same
interface coupling as a live actuator.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from actuation_core.coupling import ActuatorCoupling, InterfaceMap
from actuation_core.cylinder import state_readout
from actuation_core.lti import LinearModel

__all__ = ["Substitute"]


class Substitute:
    """A lost actuator continued by its damping model.

    Parameters
    ----------
    model : callable
        ``model(mode)`` -> the actuator's :class:`LinearModel` in ``"active"`` or ``"damping"`` mode.
    h, nodes : float, int
        Exchange step [s] and interface nodes.
    last_state, last_mode : ndarray, str
        State the actuator reported at the start of the last step it took part in, and its mode then.
    xd0, positions, command : float, ndarray, float
        Surface position at the start of that step, the surface positions solved at its nodes, and the
        command the actuator held over it.
    motor : (ndarray, ndarray), optional
        The actuator's motor rows of :func:`actuation_core.cylinder.state_readout` (the EHA's).
    """

    def __init__(self, model: Callable[[str], LinearModel], h: float, nodes: int, last_state: np.ndarray,
                 last_mode: str, xd0: float, positions: np.ndarray, command: float,
                 motor: tuple[np.ndarray, np.ndarray] | None = None):
        finish = ActuatorCoupling(model(last_mode), h, nodes)
        self.x = finish.advance(np.asarray(last_state, dtype=float), xd0, positions, command)
        self.model = model("damping")
        self.coupling = ActuatorCoupling(self.model, h, nodes, readout=state_readout(self.model, motor))

    def interface_map(self, xd0: float) -> InterfaceMap:
        return self.coupling.interface_map(self.x, xd0)

    def advance(self, xd0: float, positions: np.ndarray) -> None:
        self.x = self.coupling.advance(self.x, xd0, positions, 0.0)

    def state_outputs(self, xd: float) -> np.ndarray:
        """:data:`~actuation_core.cylinder.STATE_OUTPUTS` at surface position ``xd`` (no command: passive)."""
        return self.coupling.outputs(self.x, xd, 0.0)
