"""Continuous linear time-invariant models and their exact discretisation.

A model is ``dx/dt = A x + B w``, ``y = C x + D w`` with named states, inputs
and outputs. :func:`discretize` gives the exact map over a step of length
``dt`` for inputs that are piecewise linear in time (first-order hold); a
zero-order-hold input is the special case ``w1 = w0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

__all__ = ["LinearModel", "StepMap", "discretize"]


@dataclass(frozen=True)
class LinearModel:
    """``dx/dt = A x + B w``, ``y = C x + D w`` in SI units.

    Attributes
    ----------
    A, B, C, D : ndarray
        System matrices, shapes (n, n), (n, m), (p, n), (p, m).
    states, inputs, outputs : tuple of str
        Names, in matrix order.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]

    def index(self, kind: str, name: str) -> int:
        """Position of state/input/output ``name`` (``kind`` is one of those words)."""
        return {"state": self.states, "input": self.inputs, "output": self.outputs}[kind].index(name)

    def derivative(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        return self.A @ x + self.B @ w

    def output(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        return self.C @ x + self.D @ w

    def modes(self) -> np.ndarray:
        """Eigenvalues of A [1/s]."""
        return np.linalg.eigvals(self.A)


@dataclass(frozen=True)
class StepMap:
    """Exact map over one step: ``x1 = Phi x0 + G0 w0 + G1 w1``.

    ``w0``/``w1`` are the input values at the start and end of the step, the
    input being linear in between.
    """

    Phi: np.ndarray
    G0: np.ndarray
    G1: np.ndarray
    dt: float

    def __call__(self, x0: np.ndarray, w0: np.ndarray, w1: np.ndarray) -> np.ndarray:
        return self.Phi @ x0 + self.G0 @ w0 + self.G1 @ w1


def discretize(model: LinearModel, dt: float) -> StepMap:
    """Exact first-order-hold discretisation of ``model`` over ``dt`` seconds.

    Uses the matrix exponential of the block matrix
    ``[[A, B, 0], [0, 0, I], [0, 0, 0]] * dt`` (Franklin, Powell & Workman,
    *Digital Control of Dynamic Systems*, sec. 6.3.2).
    """
    if not (dt > 0 and np.isfinite(dt)):
        raise ValueError(f"step dt = {dt!r} must be a positive finite number of seconds")
    n, m = model.B.shape
    big = np.zeros((n + 2 * m, n + 2 * m))
    big[:n, :n] = model.A * dt
    big[:n, n:n + m] = model.B * dt
    big[n:n + m, n + m:] = np.eye(m)
    e = expm(big)
    phi = e[:n, :n]
    gamma1 = e[:n, n:n + m]  # response to a constant input
    gamma2 = e[:n, n + m:]   # response to a unit ramp (per unit of w1 - w0)
    return StepMap(Phi=phi, G0=gamma1 - gamma2, G1=gamma2, dt=dt)
