"""Implicit interface coupling of the actuators and the surface over one exchange step (no ROS imports).

The plant is cut at the transmission springs: each actuator owns its rod and
its attachment stiffness K and exerts ``F = K (x_rod - x_d)`` on the surface;
the surface owns its mass, damping and air load. Over a step ``[t0, t0+h]``
with ``M`` node instants ``t_j = t0 + j h / M``:

1. each actuator sends the affine map of its force at the nodes as a function
   of the still unknown surface positions at the nodes and of its command
   (:meth:`ActuatorCoupling.interface_map`), computed from its own model only,
   with the surface position taken linear between nodes;
2. the surface solves its own model together with both maps, the forces taken
   linear between nodes (:meth:`SurfaceCoupling.solve`: one M x M linear solve),
   and returns the surface positions at the nodes;
3. each actuator advances its state with that surface trajectory
   (:meth:`ActuatorCoupling.advance`).

Each actuator also sends the affine map of its *outputs at the end of the step*
(:meth:`ActuatorCoupling.output_map`: the same unknowns, the same exactness), so
that whoever holds the solved surface trajectory and the command has the
actuator's outputs at ``t0 + h`` at once (:meth:`OutputMap.values`), without
waiting for the actuator to advance: the surface publishes them, which cuts the
exchange to two sequential message hops per step.

Each side integrates its own equations exactly for piecewise-linear interface
signals, so the only approximation is the piecewise-linear interpolation of
the interface variables between nodes; the error falls as ``(h/M)^2`` (see
the README's architecture section for measured values). The maps are exact
because the models are linear; a nonlinear model would need waveform
relaxation instead.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from actuation_core.lti import LinearModel, discretize

__all__ = ["AffineMap", "InterfaceMap", "OutputMap", "ActuatorCoupling", "SurfaceCoupling", "SurfaceSolution"]


@dataclass(frozen=True)
class AffineMap:
    """``y = offset + surface_gain @ x_d[1:] + command_gain * u``: what an actuator sends for one step, as an
    affine map of the surface positions at the step's nodes and of its command."""

    offset: np.ndarray
    surface_gain: np.ndarray
    command_gain: np.ndarray

    def values(self, xd_nodes: np.ndarray, u: float) -> np.ndarray:
        return self.offset + self.surface_gain @ xd_nodes + self.command_gain * u

    def with_command_held(self, u: float):
        """The map of an actuator that applies ``u`` whatever it is sent (a jammed servo valve)."""
        return replace(self, offset=self.offset + self.command_gain * u, command_gain=np.zeros_like(self.command_gain))


@dataclass(frozen=True)
class InterfaceMap(AffineMap):
    """``F[j] = offset[j] + surface_gain[j] @ x_d[1:] + command_gain[j] * u`` for j = 1..M [N]; ``force_start``
    is the force at the step's start."""

    force_start: float

    def forces(self, xd_nodes: np.ndarray, u: float) -> np.ndarray:
        return self.values(xd_nodes, u)


@dataclass(frozen=True)
class OutputMap(AffineMap):
    """An actuator's outputs at the end of a step.

    ``surface_gain`` is ``(K, M)``, ``offset`` and ``command_gain`` are ``(K,)`` for the ``K`` outputs of the
    actuator's readout (:class:`ActuatorCoupling`).
    """


def _affine_propagation(model: LinearModel, dt: float, nodes: int, fixed_inputs: tuple[int, ...]):
    """Propagate a model over ``nodes`` sub-steps as affine maps of its inputs.

    Inputs listed in ``fixed_inputs`` are held over the whole step (one value);
    every other input is piecewise linear through its values at the nodes
    ``0..M``. Returns ``(P, layout)`` where ``P[j]`` maps the stacked vector
    ``z = [x0, w_fixed..., w_var_0[0..M], w_var_1[0..M], ...]`` to the state at
    node ``j`` and ``layout`` gives each input's slice in ``z``.
    """
    n, m = model.B.shape
    sub = discretize(model, dt / nodes)
    layout: dict[int, slice] = {}
    pos = n
    for i in range(m):
        width = 1 if i in fixed_inputs else nodes + 1
        layout[i] = slice(pos, pos + width)
        pos += width
    size = pos

    def column(i: int, j: int) -> int:
        s = layout[i]
        return s.start if i in fixed_inputs else s.start + j

    P = np.zeros((nodes + 1, n, size))
    P[0, :, :n] = np.eye(n)
    for j in range(nodes):
        nxt = sub.Phi @ P[j]
        for i in range(m):
            nxt[:, column(i, j)] += sub.G0[:, i]
            nxt[:, column(i, j + 1)] += sub.G1[:, i]
        P[j + 1] = nxt
    return P, layout, column


class ActuatorCoupling:
    """Actuator side of the interface for a model with inputs ``(command, surface_position)``.

    Parameters
    ----------
    model : LinearModel
        Inputs ``(command, surface_position)``; output 0 is the force on the surface.
    dt : float
        Exchange step [s].
    nodes : int
        Number of interface nodes M per step.
    readout : (ndarray, ndarray), optional
        ``(C_y, D_y)``, ``(K, n)`` and ``(K, 2)``: the outputs ``y = C_y x + D_y (command, surface_position)``
        that :meth:`outputs` and :meth:`output_map` give; the model's own ``(C, D)`` by default.
    """

    def __init__(self, model: LinearModel, dt: float, nodes: int,
                 readout: tuple[np.ndarray, np.ndarray] | None = None):
        if nodes < 1:
            raise ValueError(f"interface nodes = {nodes} must be >= 1")
        self.model, self.dt, self.nodes = model, dt, nodes
        n = model.A.shape[0]
        P, layout, column = _affine_propagation(model, dt, nodes, fixed_inputs=(0,))
        xd = layout[1]
        c_f = model.C[0]
        d_f = model.D[0, 1]
        forces = np.einsum("k,jkz->jz", c_f, P)  # F at nodes 0..M from the state part
        for j in range(nodes + 1):
            forces[j, column(1, j)] += d_f
        self._x0_to_force = forces[1:, :n]             # (M, n)
        self._xd0_to_force = forces[1:, xd.start]      # (M,)
        self.surface_gain = forces[1:, xd.start + 1:xd.stop].copy()   # (M, M)
        self.surface_gain.setflags(write=False)  # SurfaceCoupling.solve keeps its matrix of it
        self.command_gain = forces[1:, layout[0].start].copy()        # (M,)
        end = P[nodes]
        self._x_end = end[:, :n]
        self._x_end_xd0 = end[:, xd.start]
        self._x_end_xd = end[:, xd.start + 1:xd.stop]
        self._x_end_u = end[:, layout[0].start]
        self._c_f, self._d_f = c_f, d_f
        c_y, d_y = (model.C, model.D) if readout is None else (np.asarray(readout[0]), np.asarray(readout[1]))
        self._c_y, self._d_y = c_y, d_y
        # the feed-through columns as arrays of their own: outputs() multiplies them every step (the same values
        # and products as the column views, without a view made per call)
        self._d_y_u, self._d_y_xd = d_y[:, 0].copy(), d_y[:, 1].copy()
        self._y_x0 = c_y @ self._x_end                 # (K, n)
        self._y_xd0 = c_y @ self._x_end_xd0            # (K,)
        y_xd = c_y @ self._x_end_xd                    # (K, M): the feed-through acts at the last node
        y_xd[:, -1] += d_y[:, 1]
        self.output_surface_gain = y_xd
        self.output_command_gain = c_y @ self._x_end_u + d_y[:, 0]

    def force(self, x: np.ndarray, xd: float) -> float:
        """Force on the surface [N] for actuator state ``x`` and surface position ``xd``."""
        return float(self._c_f @ x + self._d_f * xd)

    def interface_map(self, x0: np.ndarray, xd0: float) -> InterfaceMap:
        """The affine force map for the step starting from state ``x0`` with surface at ``xd0``."""
        return InterfaceMap(force_start=self.force(x0, xd0),
                            offset=self._x0_to_force @ x0 + self._xd0_to_force * xd0,
                            surface_gain=self.surface_gain, command_gain=self.command_gain)

    def outputs(self, x: np.ndarray, xd: float, u: float) -> np.ndarray:
        """The readout's outputs for state ``x``, surface position ``xd`` and command ``u`` (held up to now)."""
        return self._c_y @ x + self._d_y_u * u + self._d_y_xd * xd

    def output_map(self, x0: np.ndarray, xd0: float) -> OutputMap:
        """The affine map of the outputs at the end of the step starting from ``x0`` with surface at ``xd0``."""
        return OutputMap(offset=self._y_x0 @ x0 + self._y_xd0 * xd0, surface_gain=self.output_surface_gain,
                         command_gain=self.output_command_gain)

    def advance(self, x0: np.ndarray, xd0: float, xd_nodes: np.ndarray, u: float) -> np.ndarray:
        """State at the end of the step, given the surface positions at nodes 1..M and the command."""
        return self._x_end @ x0 + self._x_end_xd0 * xd0 + self._x_end_xd @ xd_nodes + self._x_end_u * u


@dataclass(frozen=True)
class SurfaceSolution:
    """Result of the interface solve for one step."""

    positions: np.ndarray   # x_d at nodes 1..M [m]
    ha_forces: np.ndarray   # F_h at nodes 1..M [N]
    eha_forces: np.ndarray  # F_e at nodes 1..M [N]
    state: np.ndarray       # surface state at the end of the step


class SurfaceCoupling:
    """Surface side of the interface for a model with inputs ``(ha_force, eha_force, load)``.

    The load is held over the step; the forces are linear between nodes. The matrix of the interface equations
    depends on the actuators' surface gains alone: :meth:`solve` keeps it while it is given the same two gain
    array objects (never changed in place) as in the step before.
    """

    def __init__(self, model: LinearModel, dt: float, nodes: int):
        if nodes < 1:
            raise ValueError(f"interface nodes = {nodes} must be >= 1")
        self.model, self.dt, self.nodes = model, dt, nodes
        n = model.A.shape[0]
        P, layout, _ = _affine_propagation(model, dt, nodes, fixed_inputs=(2,))
        c_x = model.C[0]
        pos = np.einsum("k,jkz->jz", c_x, P)[1:]  # x_d at nodes 1..M
        fh, fe, fl = layout[0], layout[1], layout[2]
        self._pos_x0 = pos[:, :n]
        self._pos_fh0, self._pos_fe0 = pos[:, fh.start], pos[:, fe.start]
        self._pos_fh, self._pos_fe = pos[:, fh.start + 1:fh.stop], pos[:, fe.start + 1:fe.stop]
        self._pos_fl = pos[:, fl.start]
        end = P[nodes]
        self._end_x0 = end[:, :n]
        self._end_fh0, self._end_fe0 = end[:, fh.start], end[:, fe.start]
        self._end_fh, self._end_fe = end[:, fh.start + 1:fh.stop], end[:, fe.start + 1:fe.stop]
        self._end_fl = end[:, fl.start]
        self._eye = np.eye(nodes)
        self._lhs_of: tuple[np.ndarray, np.ndarray] | None = None   # the surface gains self._lhs was built from
        self._lhs: np.ndarray | None = None

    def solve(self, xs0: np.ndarray, ha: InterfaceMap, eha: InterfaceMap,
              ha_command: float, eha_command: float, load: float) -> SurfaceSolution:
        """Solve the coupled interface over the step and advance the surface state."""
        fh_free = ha.offset + ha.command_gain * ha_command
        fe_free = eha.offset + eha.command_gain * eha_command
        rhs = (self._pos_x0 @ xs0 + self._pos_fh0 * ha.force_start + self._pos_fe0 * eha.force_start
               + self._pos_fl * load + self._pos_fh @ fh_free + self._pos_fe @ fe_free)
        if self._lhs_of is None or self._lhs_of[0] is not ha.surface_gain or self._lhs_of[1] is not eha.surface_gain:
            self._lhs = self._eye - self._pos_fh @ ha.surface_gain - self._pos_fe @ eha.surface_gain
            self._lhs_of = (ha.surface_gain, eha.surface_gain)
        xd = np.linalg.solve(self._lhs, rhs)
        fh = fh_free + ha.surface_gain @ xd
        fe = fe_free + eha.surface_gain @ xd
        state = (self._end_x0 @ xs0 + self._end_fh0 * ha.force_start + self._end_fe0 * eha.force_start
                 + self._end_fh @ fh + self._end_fe @ fe + self._end_fl * load)
        return SurfaceSolution(positions=xd, ha_forces=fh, eha_forces=fe, state=state)
