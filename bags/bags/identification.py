"""Physical parameters of the HA, the EHA and the surface from recorded runs (no ROS imports).

Each part is fitted on its own, driven by what the record says acted on it, so an error in one
part's model never biases another's:

* HA: the applied servo current (held over each step) and the surface motion (cubic Hermite
  between the samples of position and velocity); compared with the rod position, velocity,
  load pressure and force.
* EHA: the applied motor voltage and the surface motion; compared with the rod position,
  velocity, load pressure, force, motor speed and armature current.
* surface: inside the coupled model of the three parts (:func:`actuation_core.assembly.assemble`)
  with the actuators at their identified (or given) parameters, driven by both applied commands
  and the air load, all held over each step, so nothing is interpolated; compared with the surface
  position and velocity. The actuators' forces are not interpolated between samples because they
  carry the rods' 260 Hz modes, of which a cubic between 1 kHz samples misses a few per cent: on
  the surface mass that alone was a bias of 1.7e-4, larger than its interval.

Two stages (:func:`identify`):

1. **Equation error**, linear least squares on the model equations where they are linear in the
   parameters, every signal passed through the same state-variable filter
   ``F(s) = w^2 / (s + w)^2`` so that ``s F[y]`` stands for the derivative (Young's method;
   the filter's exact discretisation with first-order hold on the continuous signals and
   zero-order hold on the commands). It gives a starting point that needs no prior.
2. **Output error**: ``scipy.optimize.least_squares`` on the response of the part's exact
   model (:mod:`actuation_core.lti`, the same pure models the nodes run) to the recorded inputs,
   started from each window's recorded initial state, against every recorded output weighted
   by its resolution.

What a record can tell: only combinations of parameters enter the equations, so the fit is made
in the identifiable quantities of each part (:data:`GROUPS`): for the HA ``E/V`` (not E and V),
``K_q K_i`` and ``K_c + C_hl``; the HA's valve gain K_c and leakage C_hl are one coefficient
in active mode. Each quantity gets a 95 % interval from the Jacobian of the weighted residuals
at the estimate (the wider of the white-noise interval, with each channel's error taken as its
residual RMS or its resolution, whichever is larger, and the Newey-West interval, which allows for
residuals correlated in time). A quantity whose interval is wider than ``tolerance`` is **not
identified**: it is reported as such, held at its prior and the others fitted again. The
Jacobian's rank (directions known better than ``tolerance``) and its condition number say how
well the record excites the part.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.linalg import matrix_balance
from scipy.optimize import least_squares
from scipy.signal import lfilter

from actuation_core.assembly import assemble
from actuation_core.lti import LinearModel, discretize_poly, hermite_coefficients
from eha_plant.model import EHAParams, eha_model
from ha_plant.model import HAParams, ha_model
from surface_plant.model import SurfaceParams, surface_model

__all__ = ["RESOLUTION", "GROUPS", "Record", "Quantity", "Group", "Estimate", "GroupResult", "identify",
           "windows", "IdentificationError"]

#: assumed measurement resolution of each kind of channel (one standard deviation, SI units): the floor
#: of the error used for the intervals, so that a noise-free simulated record gets the intervals a
#: rig with such sensors would give
RESOLUTION: dict[str, float] = {"position": 1e-6, "velocity": 1e-4, "pressure": 1e4, "force": 10.0,
                                "motor_speed": 0.1, "motor_current": 0.01}

#: record key (without the part's prefix) -> kind of resolution, for the recorded states
_KIND = {"position": "position", "velocity": "velocity", "pressure": "pressure", "motor_speed": "motor_speed",
         "motor_current": "motor_current"}

#: corner of the state-variable filter of the equation-error stage [rad/s]
SVF_FREQUENCY = 2.0 * math.pi * 20.0
#: filtered samples discarded at the start of each window (the filter's start-up, 8 / w)
SVF_SETTLE = 8.0 / SVF_FREQUENCY
#: an equation-error estimate further than this factor from the prior is not used as the start
START_FACTOR = 5.0
#: the output-error search stays within this factor of the prior
SEARCH_FACTOR = 20.0
#: the output-error response starts again from the recorded state every HORIZON seconds (multiple
#: shooting): an error of the model or of the input interpolation in one stretch (a sharp transient)
#: does not carry on into the rest of the record
HORIZON = 0.2
#: blocks of the delete-one-block jackknife: the spread of the estimates without one block each is the
#: part of the interval that model error (which does not average out like noise) contributes
JACKKNIFE = 5


class IdentificationError(ValueError):
    """The record cannot be used (too short, non-uniform steps, missing signals)."""


@dataclass
class Record:
    """Samples of one recorded run, SI units.

    ``signals`` holds arrays of the length of ``t`` (the samples ``t_k``); commands and load are
    the values acting over ``[t_k, t_{k+1})`` (the last entry unused). Keys: ``ha_position``,
    ``ha_velocity``, ``ha_pressure``, ``ha_force``, ``ha_current``, ``ha_active``, ``eha_position``,
    ``eha_velocity``, ``eha_pressure``, ``eha_force``, ``eha_motor_speed``, ``eha_motor_current``,
    ``eha_voltage``, ``eha_active``, ``surface_position``, ``surface_velocity``, ``load``
    (``*_active``: 1 where the actuator is in active mode over the step starting at ``t_k``).
    ``end`` gives, per group, the time from which the record may not be used (an injected
    plant fault), with the reason.
    """

    name: str
    t: np.ndarray
    signals: dict[str, np.ndarray]
    end: dict[str, tuple[float, str]] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.signals[key]


@dataclass(frozen=True)
class Quantity:
    """One identifiable quantity of a part: what the data determine."""

    key: str            # short name, e.g. "Kce"
    symbol: str         # as in the paper, e.g. "K_c + C_hl"
    unit: str
    description: str


@dataclass(frozen=True)
class Group:
    """One part of the system: its quantities, how they map to ROS parameters, its model and data."""

    name: str                                   # "ha", "eha", "surface"
    prefix: str                                 # ROS parameter prefix, "ha." ...
    quantities: tuple[Quantity, ...]
    to_quantities: Callable[[Mapping[str, Any]], dict[str, float]]
    to_values: Callable[[Mapping[str, float], Mapping[str, Any]], dict[str, Any]]
    held: Mapping[str, str]                     # ROS parameters the data cannot give, and why
    channels: tuple[tuple[str, str], ...]       # (record key, resolution kind) of the outputs compared
    derived: Mapping[str, tuple[str, str, dict[str, float]]] = field(default_factory=dict)
    # derived quantities: key -> (symbol, unit, {quantity: exponent})


def _cyl_q(v: Mapping[str, Any]) -> dict[str, float]:
    return {"K": v["transmission_stiffness"], "m": v["cylinder.rod_mass"], "A": v["cylinder.area"],
            "B": v["cylinder.viscous_damping"], "EV": v["cylinder.bulk_modulus"] / v["cylinder.volume"]}


def _cyl_v(q: Mapping[str, float], prior: Mapping[str, Any]) -> dict[str, Any]:
    return {"transmission_stiffness": q["K"], "cylinder.rod_mass": q["m"], "cylinder.area": q["A"],
            "cylinder.viscous_damping": q["B"], "cylinder.bulk_modulus": q["EV"] * prior["cylinder.volume"]}


_CYL = (Quantity("K", "K", "N/m", "transmission stiffness of the rod-surface attachment"),
        Quantity("m", "m", "kg", "rod mass"),
        Quantity("A", "A", "m^2", "piston area"),
        Quantity("B", "B", "N*s/m", "viscous damping in the cylinder"),
        Quantity("EV", "E/V", "Pa/m^3", "bulk modulus over cylinder volume (V held at its prior)"))
_CYL_CHANNELS = (("position", "position"), ("velocity", "velocity"), ("pressure", "pressure"), ("force", "force"))


def _ha_q(v: Mapping[str, Any]) -> dict[str, float]:
    q = _cyl_q(v)
    q["KqKi"] = v["servo_valve.flow_gain"] * v["servo_valve.opening_gain"]
    q["Kce"] = v["servo_valve.pressure_gain"] + v["cylinder.leakage"]
    return q


def _ha_v(q: Mapping[str, float], prior: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(prior)
    out.update(_cyl_v(q, prior))
    out["servo_valve.flow_gain"] = q["KqKi"] / prior["servo_valve.opening_gain"]
    # K_c and C_hl are one coefficient in active mode: the change goes to the leakage (what wear changes),
    # the valve's K_c is kept unless the total is below it
    leak = max(q["Kce"] - prior["servo_valve.pressure_gain"], 0.0)
    out["cylinder.leakage"] = leak
    out["servo_valve.pressure_gain"] = q["Kce"] - leak
    return out


def _eha_q(v: Mapping[str, Any]) -> dict[str, float]:
    q = _cyl_q(v)
    q.update({"Cl": v["cylinder.leakage"], "Vp": v["pump.displacement"], "J": v["motor.inertia"],
              "Km": v["motor.torque_constant"], "Re": v["motor.resistance"], "Ke": v["motor.back_emf_constant"],
              "Bm": v["motor.damping"]})
    if v.get("motor.model_inductance"):
        q["Le"] = v["motor.inductance"]
    return q


def _eha_v(q: Mapping[str, float], prior: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(prior)
    out.update(_cyl_v(q, prior))
    out.update({"cylinder.leakage": q["Cl"], "pump.displacement": q["Vp"], "motor.inertia": q["J"],
                "motor.torque_constant": q["Km"], "motor.resistance": q["Re"], "motor.back_emf_constant": q["Ke"],
                "motor.damping": q["Bm"]})
    if "Le" in q:
        out["motor.inductance"] = q["Le"]
    return out


def _surface_q(v: Mapping[str, Any]) -> dict[str, float]:
    return {"md": v["surface.mass"], "Bd": v["surface.damping"], "Kd": v["surface.aero_stiffness"]}


def _surface_v(q: Mapping[str, float], prior: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(prior)
    out.update({"surface.mass": q["md"], "surface.damping": q["Bd"], "surface.aero_stiffness": q["Kd"]})
    return out


GROUPS: dict[str, Group] = {
    "ha": Group(
        "ha", "ha.",
        _CYL + (Quantity("KqKi", "K_q K_i", "m^3/(s*A)", "valve flow per servo current"),
                Quantity("Kce", "K_c + C_hl", "m^3/(s*Pa)",
                         "valve flow/pressure gain plus leakage (one coefficient in active mode)")),
        _ha_q, _ha_v,
        held={"cylinder.volume": "only E/V enters the equations",
              "servo_valve.opening_gain": "only K_q K_i enters the equations",
              "servo_valve.pressure_gain": "only K_c + C_hl enters the equations in active mode (the change is "
                                           "given to the leakage)",
              "damping_mode.coefficient": "passive mode is not fitted"},
        channels=tuple((f"ha_{k}", r) for k, r in _CYL_CHANNELS)),
    "eha": Group(
        "eha", "eha.",
        _CYL + (Quantity("Cl", "C_el", "m^3/(s*Pa)", "cylinder leakage"),
                Quantity("Vp", "V", "m^3/rev", "pump displacement"),
                Quantity("J", "J_m", "kg*m^2", "motor, shaft and pump inertia"),
                Quantity("Km", "K_m", "N*m/A", "torque constant"),
                Quantity("Re", "R_e", "ohm", "armature resistance"),
                Quantity("Ke", "K_e", "V*s/rad", "back-EMF constant"),
                Quantity("Bm", "B_m", "N*m*s/rad", "motor damping"),
                Quantity("Le", "L_e", "H", "armature inductance (only with motor.model_inductance)")),
        _eha_q, _eha_v,
        held={"cylinder.volume": "only E/V enters the equations",
              "damping_mode.coefficient": "passive mode is not fitted",
              "motor.model_inductance": "a model choice, taken from the prior",
              "motor.inductance": "not in the model unless motor.model_inductance is true (then it is fitted)"},
        channels=tuple((f"eha_{k}", r) for k, r in _CYL_CHANNELS) + (("eha_motor_speed", "motor_speed"),
                                                                      ("eha_motor_current", "motor_current")),
        derived={"Re/Km": ("R_e/K_m", "A*ohm/(N*m)", {"Re": 1.0, "Km": -1.0})}),
    "surface": Group(
        "surface", "",
        (Quantity("md", "m_d", "kg", "equivalent surface mass"),
         Quantity("Bd", "B_d", "N*s/m", "surface damping"),
         Quantity("Kd", "K_d", "N/m", "aero-elastic stiffness")),
        _surface_q, _surface_v, held={},
        channels=(("surface_position", "position"), ("surface_velocity", "velocity"))),
}

#: record keys each group needs
NEEDS = {
    "ha": ("ha_position", "ha_velocity", "ha_pressure", "ha_force", "ha_current", "ha_active", "surface_position",
           "surface_velocity"),
    "eha": ("eha_position", "eha_velocity", "eha_pressure", "eha_force", "eha_motor_speed", "eha_motor_current",
            "eha_voltage", "eha_active", "surface_position", "surface_velocity"),
    "surface": ("ha_position", "ha_velocity", "ha_pressure", "ha_force", "ha_current", "ha_active", "eha_position",
                "eha_velocity", "eha_pressure", "eha_force", "eha_motor_speed", "eha_motor_current", "eha_voltage",
                "eha_active", "surface_position", "surface_velocity", "load"),
}


# ------------------------------------------------------------------------------------------ data
def windows(rec: Record, group: str, min_samples: int = 200) -> list[tuple[int, int]]:
    """Index ranges ``[a, b]`` (inclusive) of ``rec`` usable for ``group``.

    A step ``k -> k + 1`` is usable when every needed signal is finite at both samples, the
    actuator is active over it (both of them for the surface, fitted in the coupled model), it lies
    before the record's end for the group (for the surface: of either actuator) and has the
    record's step length. Windows shorter than
    ``min_samples`` are dropped.
    """
    t = rec.t
    if t.size < 2:
        return []
    ok = np.ones(t.size - 1, dtype=bool)
    for key in NEEDS[group]:
        v = rec[key]
        fin = np.isfinite(v)
        if key in ("ha_current", "eha_voltage", "load", "ha_active", "eha_active"):
            ok &= fin[:-1]          # acts over the step starting at t_k
        else:
            ok &= fin[:-1] & fin[1:]
    parts = ("ha", "eha") if group == "surface" else (group,)
    for w in parts:
        ok &= rec[f"{w}_active"][:-1] > 0.5
    dt = np.diff(t)
    h = float(np.median(dt))
    ok &= np.abs(dt - h) < 1e-9
    for w in parts:
        if w in rec.end:
            ok &= t[:-1] < rec.end[w][0] - 1e-12
    out = []
    k = 0
    n = ok.size
    while k < n:
        if not ok[k]:
            k += 1
            continue
        a = k
        while k < n and ok[k]:
            k += 1
        if k - a + 1 >= min_samples:
            out.append((a, k))       # samples a..k, steps a..k-1
        # next
    return out


def _step(rec: Record) -> float:
    return float(np.median(np.diff(rec.t)))


# ----------------------------------------------------------------------------- models and response
@dataclass(frozen=True)
class _Sim:
    """One part's model for given quantities: outputs over a window from the recorded inputs."""

    model: LinearModel
    C: np.ndarray        # rows: the group's channels, over the states
    D: np.ndarray        # rows: the group's channels, over the inputs
    state_keys: tuple[str, ...]


def _build(group: str, values: Mapping[str, Any], context: Mapping[str, Mapping[str, Any]] | None = None) -> _Sim:
    """Model of ``group`` from ROS values (without prefix) and its output rows for the channels.

    The surface's model is the coupled plant, the actuators from ``context["ha"]``, ``context["eha"]``.
    """
    if group == "ha":
        m = ha_model(HAParams.from_values(values, owner="identify (ha)"))
        return _Sim(m, m.C[[1, 2, 3, 0]], m.D[[1, 2, 3, 0]], ("ha_position", "ha_velocity", "ha_pressure"))
    if group == "eha":
        p = EHAParams.from_values(values, owner="identify (eha)")
        m = eha_model(p)
        n = m.A.shape[0]
        C = np.zeros((6, n))
        D = np.zeros((6, 2))
        C[:4], D[:4] = m.C[[1, 2, 3, 0]], m.D[[1, 2, 3, 0]]
        C[4, 3] = 1.0
        if p.model_inductance:       # eha_plant.model.motor_current
            C[5, 4] = 1.0
        else:
            C[5, 3] = -p.K_e / p.R_e
            D[5, 0] = 1.0 / p.R_e
        keys = ("eha_position", "eha_velocity", "eha_pressure", "eha_motor_speed")
        return _Sim(m, C, D, keys + (("eha_motor_current",) if p.model_inductance else ()))
    ha, eha = _build("ha", context["ha"]), _build("eha", context["eha"])
    m = assemble(ha.model, eha.model, surface_model(SurfaceParams.from_values(values, owner="identify (surface)")))
    return _Sim(m, m.C[2:4], m.D[2:4], ha.state_keys + eha.state_keys + ("surface_position", "surface_velocity"))


@dataclass
class _Window:
    """The recorded inputs of one window, as polynomial coefficients per step, and its outputs."""

    coeffs: tuple[np.ndarray, ...]      # c_0.. (up to c_3), each (steps, inputs); missing ones are zero
    w_samples: np.ndarray               # inputs at the samples (for the feed-through), (samples, inputs)
    xs: np.ndarray                      # recorded states, (samples, states): x0 of any stretch
    y: np.ndarray                       # recorded outputs, (samples, channels)
    t: np.ndarray

    @property
    def x0(self) -> np.ndarray:
        return self.xs[0]



def _window_data(rec: Record, group: str, a: int, b: int, sim: _Sim) -> _Window:
    s = slice(a, b + 1)
    h = _step(rec)
    xd, vd = rec["surface_position"][s], rec["surface_velocity"][s]
    if group in ("ha", "eha"):
        u = rec["ha_current" if group == "ha" else "eha_voltage"][a:b]
        hx = hermite_coefficients(xd[:-1], vd[:-1], xd[1:], vd[1:], h)
        z = np.zeros_like(u)
        coeffs = tuple(np.column_stack([u if j == 0 else z, hx[j]]) for j in range(4))
        # the feed-through at a sample uses the command of the step that ended there (as the nodes report)
        u_at = np.concatenate([[rec["ha_current" if group == "ha" else "eha_voltage"][max(a - 1, 0)]], u])
        w_samples = np.column_stack([u_at, xd])
    else:  # the coupled plant: both commands and the load, all held over the step
        u = np.column_stack([rec["ha_current"][a:b], rec["eha_voltage"][a:b], rec["load"][a:b]])
        coeffs = (u,)
        w_samples = np.zeros((b - a + 1, 3))     # no feed-through into the surface's position and velocity
    xs = np.column_stack([rec[k][s] for k in sim.state_keys])
    y = np.column_stack([rec[k][s] for k, _ in GROUPS[group].channels])
    return _Window(coeffs, w_samples, xs, y, rec.t[s])


def _respond(sim: _Sim, wins: Sequence[_Window], h: float, sigma: np.ndarray | None = None,
             state_sigma: np.ndarray | None = None) -> list[np.ndarray]:
    """Outputs of ``sim`` over each window: exact response to the polynomial inputs from its initial state.

    The initial state is the recorded one, or with ``sigma`` (the outputs' errors) and ``state_sigma``
    (the recorded states' errors) the one that best explains the window given both (a linear least-squares
    problem per window, as the response is linear in it): a noisy recorded state must not start every
    stretch with an error the parameters would absorb.
    """
    step = discretize_poly(sim.model, h, order=max(len(w.coeffs) for w in wins) - 1)
    prop = Propagator(step.Phi)
    out = []
    free = None
    if sigma is not None:
        n = max(w.y.shape[0] for w in wins)
        powers = np.empty((n, *step.Phi.shape))     # Phi^k: the response to the initial state
        powers[0] = np.eye(step.Phi.shape[0])
        for k in range(1, n):
            powers[k] = step.Phi @ powers[k - 1]
        free = np.einsum("cs,kst->kct", sim.C, powers)   # (samples, channels, states)
        prior = np.diag(1.0 / state_sigma ** 2)
    for w in wins:
        drive = sum(c @ g.T for c, g in zip(w.coeffs, step.G))       # (steps, states)
        y = prop(drive, w.x0) @ sim.C.T + w.w_samples @ sim.D.T
        if free is not None:
            o = free[:y.shape[0]][1:] / sigma[None, :, None]            # compared from the second sample on
            r = ((y[1:] - w.y[1:]) / sigma).ravel()
            o = o.reshape(-1, o.shape[-1])
            dx = -np.linalg.solve(o.T @ o + prior, o.T @ r)
            y = y + free[:y.shape[0]] @ dx
        out.append(y)
    return out


class Propagator:
    """States ``x_0..x_n`` of ``x_{k+1} = phi x_k + drive_k``, for many drives.

    Along the eigenvectors of ``phi`` (states scaled to comparable magnitude first) each mode is
    a first-order recursion run by ``scipy.signal.lfilter``; a plain loop when ``phi`` is not
    safely diagonalisable.
    """

    def __init__(self, phi: np.ndarray):
        self.phi = phi
        # balanced first (states of very different units): ps = D^-1 phi D
        ps, (self.scale, _) = matrix_balance(phi, permute=False, separate=True)
        self.lam, self.vec = np.linalg.eig(ps)
        self.modal = bool(np.linalg.cond(self.vec) < 1e6)
        if self.modal:
            self.vinv = np.linalg.inv(self.vec)

    def __call__(self, drive: np.ndarray, x0: np.ndarray) -> np.ndarray:
        n = drive.shape[0]
        if self.modal:
            z0 = self.vinv @ (x0 / self.scale)
            dz = (drive / self.scale) @ self.vinv.T
            z = np.empty((n + 1, self.lam.size), dtype=complex)
            z[0] = z0
            for i, li in enumerate(self.lam):
                z[1:, i] = lfilter([1.0], [1.0, -li], dz[:, i], zi=[li * z0[i]])[0]
            return (z @ self.vec.T).real * self.scale
        x = np.empty((n + 1, self.phi.shape[0]))
        x[0] = xk = x0
        phi_t = self.phi.T
        for k in range(n):
            xk = xk @ phi_t + drive[k]
            x[k + 1] = xk
        return x


# -------------------------------------------------------------------------------- equation error
def _svf(signals: np.ndarray, h: float, hold: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """``F[y]`` and ``s F[y]`` of each column, ``F = w^2/(s + w)^2``, exact for linear (or held) samples."""
    w = SVF_FREQUENCY
    filt = LinearModel(np.array([[-w, 0.0], [w, -w]]), np.array([[w], [0.0]]), np.eye(2), np.zeros((2, 1)),
                       ("z1", "z2"), ("u",), ("z1", "z2"))
    p = discretize_poly(filt, h, order=1)
    n, m = signals.shape
    held = np.asarray(hold, dtype=bool)
    y0 = signals[:-1]
    slope = np.where(held, 0.0, signals[1:] - signals[:-1])
    z = np.zeros((2, m))
    out = np.empty((n, 2, m))
    out[0] = z
    g0, g1 = p.G[0][:, 0][:, None], p.G[1][:, 0][:, None]
    for k in range(n - 1):
        z = p.Phi @ z + g0 * y0[k] + g1 * slope[k]
        out[k + 1] = z
    return out[:, 1, :], w * (out[:, 0, :] - out[:, 1, :])


def _lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """Least squares with column scaling; None when the regressors are (numerically) dependent or empty."""
    if X.shape[0] < 3 * X.shape[1]:
        return None
    scale = np.sqrt(np.sum(X * X, axis=0))
    if np.any(~np.isfinite(scale)) or np.any(scale == 0):
        return None
    sol, _, rank, sv = np.linalg.lstsq(X / scale, y, rcond=None)
    if rank < X.shape[1] or sv[-1] < 1e-9 * sv[0]:
        return None
    return sol / scale


def equation_error(rec_windows: Sequence[tuple[Record, int, int]], group: str) -> dict[str, float]:
    """Stage 1: quantities of ``group`` by linear least squares on the filtered model equations.

    Returns the quantities it could estimate (finite, positive); the others are missing.
    """
    rows: dict[str, list[list[np.ndarray]]] = {}
    stiff = {"ha": ([], []), "eha": ([], [])}

    def add(name: str, lhs: np.ndarray, *reg: np.ndarray) -> None:
        rows.setdefault(name, [[] for _ in range(len(reg) + 1)])
        rows[name][0].append(lhs)
        for i, r in enumerate(reg):
            rows[name][i + 1].append(r)

    for rec, a, b in rec_windows:
        h = _step(rec)
        s = slice(a, b + 1)
        skip = int(math.ceil(SVF_SETTLE / h))
        if b - a + 1 <= skip + 10:
            continue
        cut = slice(skip, None)
        if group in ("ha", "eha"):
            x, v, p, f = (rec[f"{group}_{k}"][s] for k in ("position", "velocity", "pressure", "force"))
            dx = x - rec["surface_position"][s]
            stiff[group][0].append(dx)
            stiff[group][1].append(f)
            u = np.concatenate([rec["ha_current" if group == "ha" else "eha_voltage"][a:b], [0.0]])
            sig = [v, p, f, u]
            hold = [False, False, False, True]
            if group == "eha":
                sig += [rec["eha_motor_speed"][s], rec["eha_motor_current"][s]]
                hold += [False, False]
            F, sF = _svf(np.column_stack(sig), h, hold)
            F, sF = F[cut], sF[cut]
            add("mech", sF[:, 0], F[:, 1], -F[:, 0], -F[:, 2])               # s v = A/m P - B/m v - F/m
            if group == "ha":
                add("flow", sF[:, 1], F[:, 3], -F[:, 1], -F[:, 0])           # s P = k KqKi I - k Kce P - k A v
            else:
                add("flow", sF[:, 1], F[:, 4], -F[:, 1], -F[:, 0])           # s P = k Vp w - k Cl P - k A v
                add("motor", sF[:, 4], F[:, 3], -F[:, 4], -F[:, 1])          # s w = Km/(Re J) U - Bme/J w - Vp/J P
                # armature current at t_k with the voltage of the step that ended there: i = (U - Ke w) / Re
                u_prev = rec["eha_voltage"][max(a - 1, 0):b]
                if u_prev.size == b - a:
                    u_prev = np.concatenate([[u_prev[0]], u_prev])
                add("current", rec["eha_motor_current"][s][1:], u_prev[1:], -rec["eha_motor_speed"][s][1:])
        else:
            xd, vd = rec["surface_position"][s], rec["surface_velocity"][s]
            load = np.concatenate([rec["load"][a:b], [0.0]])
            F, sF = _svf(np.column_stack([xd, vd, rec["ha_force"][s] + rec["eha_force"][s], load]), h,
                         [False, False, False, True])
            F, sF = F[cut], sF[cut]
            add("surface", sF[:, 1], F[:, 2] - F[:, 3], -F[:, 1], -F[:, 0])  # s v = (F - F_L)/m - B/m v - K/m x

    def solve(name: str) -> np.ndarray | None:
        if name not in rows:
            return None
        cols = [np.concatenate(c) for c in rows[name]]
        return _lstsq(np.column_stack(cols[1:]), cols[0])

    q: dict[str, float] = {}
    if group in ("ha", "eha") and stiff[group][0]:
        dx, f = np.concatenate(stiff[group][0]), np.concatenate(stiff[group][1])
        den = float(dx @ dx)
        if den > 0:
            q["K"] = float(dx @ f) / den
        mech = solve("mech")
        if mech is not None and mech[2] > 0:
            q["m"] = 1.0 / mech[2]
            q["A"], q["B"] = mech[0] * q["m"], mech[1] * q["m"]
            flow = solve("flow")
            if flow is not None and q["A"] > 0 and flow[2] > 0:
                k = flow[2] / q["A"]            # 4 E / V
                q["EV"] = k / 4.0
                if group == "ha":
                    q["KqKi"], q["Kce"] = flow[0] / k, flow[1] / k
                else:
                    q["Vp"], q["Cl"] = flow[0] / k * 2.0 * math.pi, flow[1] / k
                    cur = solve("current")
                    motor = solve("motor")
                    if cur is not None and cur[0] > 0:
                        q["Re"] = 1.0 / cur[0]
                        q["Ke"] = cur[1] * q["Re"]
                    if motor is not None and motor[2] > 0 and "Vp" in q:
                        q["J"] = q["Vp"] / (2.0 * math.pi) / motor[2]
                        km_re = motor[0] * q["J"]
                        bme = motor[1] * q["J"]
                        if "Re" in q:
                            q["Km"] = km_re * q["Re"]
                            q["Bm"] = bme - q["Ke"] * km_re
    elif group == "surface":
        sol = solve("surface")
        if sol is not None and sol[0] > 0:
            q["md"] = 1.0 / sol[0]
            q["Bd"], q["Kd"] = sol[1] * q["md"], sol[2] * q["md"]
    return {k: v for k, v in q.items() if math.isfinite(v) and v > 0}


# --------------------------------------------------------------------------------- output error
@dataclass
class Estimate:
    """One quantity: prior, estimate and 95 % interval (None when not identified)."""

    key: str
    symbol: str
    unit: str
    description: str
    prior: float
    estimate: float | None
    low: float | None
    high: float | None
    rel_halfwidth: float | None       # of the 95 % interval, relative to the estimate
    identified: bool
    reason: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class GroupResult:
    """The outcome for one part."""

    group: str
    windows: list[tuple[str, float, float]]     # (record, start [s], end [s])
    samples: int
    estimates: list[Estimate]
    derived: list[Estimate]
    values: dict[str, Any]                       # ROS values (without prefix) for the parameter file
    identified_values: set[str]                  # ROS names whose value comes from the data
    rank: int
    n_quantities: int
    condition: float
    singular_values: list[float]
    start: str                                   # where the output-error search started
    equation_error: dict[str, float]
    rms: dict[str, float]                        # residual RMS per channel at the estimate
    excitation: dict[str, tuple[float, float]]   # range of each input and output over the windows
    cost: float
    passes: int
    response: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)  # for plots
    notes: list[str] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return all(e.identified for e in self.estimates)


def _hac_cov(jac: np.ndarray, res: np.ndarray, n_samples: int, n_channels: int, bandwidth: int) -> np.ndarray:
    """Newey-West (Bartlett) sandwich covariance of the weighted least-squares estimate."""
    p = jac.shape[1]
    g = (jac * res[:, None]).reshape(n_samples, n_channels, p).sum(axis=1)   # score per sample
    s = g.T @ g
    for lag in range(1, bandwidth + 1):
        w = 1.0 - lag / (bandwidth + 1.0)
        gl = g[lag:].T @ g[:-lag]
        s += w * (gl + gl.T)
    jtj_inv = _inverse(jac)
    with np.errstate(invalid="ignore"):
        out = jtj_inv @ s @ jtj_inv
    return np.where(np.isnan(out), np.inf, out)


def _inverse(jac: np.ndarray) -> np.ndarray:
    """``(J^T J)^-1``, infinite along directions the Jacobian does not see (a zero singular value)."""
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    if sv.size < jac.shape[1]:
        sv = np.concatenate([sv, np.zeros(jac.shape[1] - sv.size)])
        vt = np.linalg.svd(jac.T @ jac)[2]
    with np.errstate(divide="ignore", over="ignore"):
        inv = np.where(sv > sv.max(initial=0.0) * 1e-14, 1.0 / np.maximum(sv, 1e-300) ** 2, np.inf)
    with np.errstate(invalid="ignore"):
        out = (vt.T * inv) @ vt
    return np.where(np.isnan(out), np.inf, out)


def identify(records: Sequence[Record], group: str, prior: Mapping[str, Any], *, tolerance: float = 0.02,
             max_passes: int = 4, keep_response: bool = False,
             actuators: Mapping[str, Mapping[str, Any]] | None = None) -> GroupResult:
    """Fit the quantities of ``group`` to ``records``, starting from the ROS values ``prior``.

    Parameters
    ----------
    records : sequence of Record
        Recorded runs; every usable window of each (:func:`windows`) is fitted with one set of
        quantities, each window from its own recorded initial state.
    group : str
        ``"ha"``, ``"eha"`` or ``"surface"``.
    prior : mapping
        ROS values of the part without prefix (e.g. ``{"cylinder.area": ...}``): the prior, the
        values held, and the fallback of every quantity not identified.
    tolerance : float
        Largest relative half-width of a 95 % interval for a quantity to count as identified.
    actuators : mapping, optional
        For the surface: ROS values (without prefix) of the HA and the EHA (``{"ha": ..., "eha": ...}``)
        of the coupled model it is fitted in, best their identified values.

    Raises
    ------
    IdentificationError
        When no record has a usable window for the group.
    """
    g = GROUPS[group]
    if group == "surface" and not (actuators and "ha" in actuators and "eha" in actuators):
        raise ValueError("the surface is fitted in the coupled model: give the actuators' values (actuators=)")
    sim0 = _build(group, prior, actuators)
    qprior = g.to_quantities(prior)
    keys = [k for k in (q.key for q in g.quantities) if k in qprior]
    meta = {q.key: q for q in g.quantities}
    wins = [(rec, a, b) for rec in records for a, b in windows(rec, group)]
    notes: list[str] = []
    for rec in records:
        if group in rec.end:
            notes.append(f"{rec.name}: used only before t = {rec.end[group][0]:.3f} s ({rec.end[group][1]})")
    if not wins:
        raise IdentificationError(f"no usable stretch of at least 200 samples for the {group} in "
                                  f"{', '.join(r.name for r in records)} (needs every signal finite and the actuator "
                                  f"in active mode)")
    h = _step(wins[0][0])
    horizon = max(10, int(round(HORIZON / h)))
    data = [_window_data(rec, group, a0, min(a0 + horizon, b), sim0)
            for rec, a, b in wins for a0 in range(a, b, horizon) if min(a0 + horizon, b) - a0 >= 10]
    res_floor = np.array([RESOLUTION[kind] for _, kind in g.channels])
    # the recorded states' errors: the error of the same signal as an output where it is one, else its resolution
    chan = [key for key, _ in g.channels]
    state_res = np.array([RESOLUTION[_KIND[k.split("_", 1)[1]]] for k in sim0.state_keys])
    state_chan = [chan.index(k) if k in chan else -1 for k in sim0.state_keys]

    def state_sigma_of(sigma: np.ndarray) -> np.ndarray:
        return np.array([max(r, sigma[i]) if i >= 0 else r for r, i in zip(state_res, state_chan)])
    n_samples = sum(w.y.shape[0] - 1 for w in data)     # compared from each window's second sample on
    n_ch = len(g.channels)

    def values_of(q: Mapping[str, float]) -> dict[str, Any]:
        full = dict(qprior)
        full.update(q)
        return g.to_values(full, prior)

    def residual(theta: np.ndarray, free: Sequence[str], sigma: np.ndarray) -> np.ndarray:
        q = {k: qprior[k] * math.exp(t) for k, t in zip(free, theta)}
        sim = _build(group, values_of(q), actuators)
        ys = _respond(sim, data, h, sigma, state_sigma_of(sigma))
        return np.concatenate([((y[1:] - w.y[1:]) / sigma).ravel() for y, w in zip(ys, data)])

    # stage 1: equation error, used as the start where it is within START_FACTOR of the prior and fits better
    ee = equation_error(wins, group)
    start_q = {k: (ee[k] if k in ee and 1.0 / START_FACTOR <= ee[k] / qprior[k] <= START_FACTOR else qprior[k])
               for k in keys}
    sigma = res_floor.copy()
    theta_ee = np.array([math.log(start_q[k] / qprior[k]) for k in keys])
    c_ee = float(np.sum(residual(theta_ee, keys, sigma) ** 2))
    c_pr = float(np.sum(residual(np.zeros(len(keys)), keys, sigma) ** 2))
    start = "equation error" if c_ee <= c_pr else "prior"
    current = {k: qprior[k] * math.exp(t) for k, t in zip(keys, theta_ee if c_ee <= c_pr else np.zeros(len(keys)))}
    bound = math.log(SEARCH_FACTOR)
    bandwidth = max(1, int(4 * (n_samples / 100.0) ** (2.0 / 9.0)))

    def fit_pass(free: list[str], sigma: np.ndarray):
        """Stage 2 on ``free``; re-weighted once if a channel's residual RMS exceeds its resolution."""
        for _ in range(2):
            x0 = np.clip([math.log(current[k] / qprior[k]) for k in free], -bound * 0.99, bound * 0.99)
            fit = least_squares(residual, x0, args=(free, sigma), method="trf", bounds=(-bound, bound), x_scale="jac",
                                diff_step=1e-7, xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=100 * len(free))
            fit.x, fit.fun = _polish(lambda th: residual(th, free, sigma), fit.x, fit.fun, -bound, bound)
            current.update({k: qprior[k] * math.exp(t) for k, t in zip(free, fit.x)})
            r = (fit.fun * np.tile(sigma, n_samples)).reshape(n_samples, n_ch)
            new_sigma = np.maximum(res_floor, np.sqrt(np.mean(r * r, axis=0)))
            changed = np.any(new_sigma > 1.1 * sigma)
            sigma = new_sigma
            if not changed:
                break
        res = residual(fit.x, free, sigma)
        jac = _jacobian(lambda th: residual(th, free, sigma), fit.x, res)
        var_j = _jackknife_var(jac, res, n_samples, n_ch, JACKKNIFE)
        cov = _combine(_inverse(jac), _hac_cov(jac, res, n_samples, n_ch, bandwidth), var_j)
        return fit, sigma, jac, cov

    unidentified: dict[str, str] = {}
    passes = 0
    fit = None
    jac = cov = np.zeros((0, 0))
    free = list(keys)
    while free:
        passes += 1
        fit, sigma, jac, cov = fit_pass(free, sigma)
        half = 1.96 * np.sqrt(np.diag(cov))
        new = {k: (f"95 % interval +-{_pct(math.expm1(hw))} of the estimate, more than the tolerance "
                   f"{_pct(tolerance)}" if math.isfinite(hw) else "not excited: the recorded response does not "
                   "depend on it") for k, hw in zip(free, half) if not math.expm1(hw) <= tolerance}
        if not new:
            break
        unidentified.update(new)
        for k in new:
            current[k] = qprior[k]
        free = [k for k in keys if k not in unidentified]
        if passes >= max_passes:     # one last fit of what is left, without further checks
            if free:
                passes += 1
                fit, sigma, jac, cov = fit_pass(free, sigma)
            break
    est: list[Estimate] = []
    if free:
        jac_id = jac
    else:  # nothing left to fit: the Jacobian at the prior tells how little the record says
        f0 = residual(np.zeros(len(keys)), keys, sigma)
        jac_id = _jacobian(lambda th: residual(th, keys, sigma), np.zeros(len(keys)), f0)
    sv_raw = np.linalg.svd(jac_id, compute_uv=False)
    rank = int(np.sum(1.96 / np.maximum(sv_raw, 1e-300) <= tolerance))
    colnorm = np.sqrt(np.sum(jac_id * jac_id, axis=0))
    sv = np.linalg.svd(jac_id / np.where(colnorm > 0, colnorm, 1.0), compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv.size and sv[-1] > 0 else float("inf")
    idx = {k: i for i, k in enumerate(free)}
    for k in keys:
        q = meta[k]
        if k in idx:
            i = idx[k]
            hw = 1.96 * math.sqrt(cov[i, i])
            e = current[k]
            est.append(Estimate(k, q.symbol, q.unit, q.description, qprior[k], e, e * math.exp(-hw), e * math.exp(hw),
                                math.expm1(hw), True))
        else:
            est.append(Estimate(k, q.symbol, q.unit, q.description, qprior[k], None, None, None, None, False,
                                unidentified.get(k, "not fitted")))
    derived = []
    for dk, (symbol, unit, powers) in g.derived.items():
        if not all(k in qprior for k in powers):
            continue
        prior_v = math.prod(qprior[k] ** p for k, p in powers.items())
        if all(k in idx for k in powers):
            a = np.zeros(len(free))
            for k, p in powers.items():
                a[idx[k]] = p
            hw = 1.96 * math.sqrt(max(float(a @ cov @ a), 0.0))
            v = math.prod(current[k] ** p for k, p in powers.items())
            ok = hw <= tolerance
            derived.append(Estimate(dk, symbol, unit, "derived", prior_v, v if ok else None,
                                    v * math.exp(-hw) if ok else None, v * math.exp(hw) if ok else None,
                                    math.expm1(hw) if ok else None, ok,
                                    "" if ok else f"95 % interval +-{_pct(hw)} of the estimate"))
        else:
            derived.append(Estimate(dk, symbol, unit, "derived", prior_v, None, None, None, None, False,
                                    "needs " + ", ".join(meta[k].symbol for k in powers if k not in idx)))
    final = {k: (current[k] if k in idx else qprior[k]) for k in keys}
    values = values_of(final)
    identified_values = {name for name in values if _maps_identified(group, name, idx)}
    sim = _build(group, values, actuators)
    rms = {}
    response = []
    resid = [(y - w.y)[1:] for y, w in zip(_respond(sim, data, h, sigma, state_sigma_of(sigma)), data)]
    allres = np.concatenate(resid)
    for i, (key, _) in enumerate(g.channels):
        rms[key] = float(np.sqrt(np.mean(allres[:, i] ** 2)))
    if keep_response:
        response = [{"t": w.t[1:], "measured": w.y[1:], "model": w.y[1:] + r, "channels": [c for c, _ in g.channels]}
                    for w, r in zip(data, resid)]
    excitation = _excitation(wins, group)
    return GroupResult(group=group, windows=[(rec.name, float(rec.t[a]), float(rec.t[b])) for rec, a, b in wins],
                       samples=n_samples, estimates=est, derived=derived, values=values,
                       identified_values=identified_values, rank=rank, n_quantities=len(keys), condition=cond,
                       singular_values=[float(s) for s in sv], start=start, equation_error=ee, rms=rms,
                       excitation=excitation, cost=float(fit.cost) if fit is not None else float("nan"),
                       passes=passes, response=response, notes=notes)


def _polish(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f: np.ndarray, lo: float, hi: float,
            steps: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton steps from ``least_squares``' result, each kept only if it lowers the cost.

    ``least_squares`` can stop on its step tolerance before the optimum where the response is far more
    sensitive to one quantity than to the others (the 215 Hz rod mode makes K and m so): measured on a
    distributed bag of the identification scenario, the cost fell from 7.05 to 0.157 in two steps and the
    HA rod mass moved from +0.14 % (outside its interval) to -0.03 % of the truth.
    """
    cost = float(f @ f)
    for _ in range(steps):
        jac = _jacobian(fun, x, f)
        xn = np.clip(x - np.linalg.lstsq(jac, f, rcond=None)[0], lo, hi)
        fn = fun(xn)
        cn = float(fn @ fn)
        if not cn < cost:
            break
        done = cn > cost * (1.0 - 1e-6)
        x, f, cost = xn, fn, cn
        if done:
            break
    return x, f


def _combine(cov_w: np.ndarray, cov_h: np.ndarray, var_j: np.ndarray) -> np.ndarray:
    """The white-noise covariance, scaled up per parameter where the Newey-West or the jackknife variance is larger."""
    dw = np.diag(cov_w)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        d = np.sqrt(np.maximum.reduce([np.diag(cov_h), dw, var_j]) / np.maximum(dw, 1e-300))
        out = cov_w * np.outer(d, d)
    out[~np.isfinite(out)] = np.inf
    return out


def _jackknife_var(jac: np.ndarray, res: np.ndarray, n_samples: int, n_channels: int, n_blocks: int) -> np.ndarray:
    """Delete-one-block jackknife variance of the estimate, linearised (one Gauss-Newton step per block).

    Model error does not average out like noise: the estimates without one block each spread by
    as much as it moves them.
    """
    edges = np.linspace(0, n_samples, n_blocks + 1).round().astype(int) * n_channels
    steps = []
    for b in range(n_blocks):
        keep = np.ones(res.size, dtype=bool)
        keep[edges[b]:edges[b + 1]] = False
        jb, rb = jac[keep], res[keep]
        steps.append(-np.linalg.lstsq(jb, rb, rcond=None)[0])
    return np.var(steps, axis=0) * (n_blocks - 1)


def _jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f0: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """Forward-difference Jacobian of ``fun`` at ``x`` (``f0 = fun(x)``)."""
    jac = np.empty((f0.size, x.size))
    for i in range(x.size):
        xi = x.copy()
        xi[i] += step
        jac[:, i] = (fun(xi) - f0) / step
    return jac


#: ROS parameter -> the quantities it is computed from, per group (for the parameter file's comments)
_SOURCES = {
    "ha": {"transmission_stiffness": ("K",), "cylinder.rod_mass": ("m",), "cylinder.area": ("A",),
           "cylinder.viscous_damping": ("B",), "cylinder.bulk_modulus": ("EV",), "servo_valve.flow_gain": ("KqKi",),
           "cylinder.leakage": ("Kce",), "servo_valve.pressure_gain": ("Kce",)},
    "eha": {"transmission_stiffness": ("K",), "cylinder.rod_mass": ("m",), "cylinder.area": ("A",),
            "cylinder.viscous_damping": ("B",), "cylinder.bulk_modulus": ("EV",), "cylinder.leakage": ("Cl",),
            "pump.displacement": ("Vp",), "motor.inertia": ("J",), "motor.torque_constant": ("Km",),
            "motor.resistance": ("Re",), "motor.back_emf_constant": ("Ke",), "motor.damping": ("Bm",),
            "motor.inductance": ("Le",)},
    "surface": {"surface.mass": ("md",), "surface.damping": ("Bd",), "surface.aero_stiffness": ("Kd",)},
}


def sources(group: str) -> dict[str, tuple[str, ...]]:
    """ROS parameter -> the quantities of ``group`` it is computed from."""
    return _SOURCES[group]


def _maps_identified(group: str, name: str, idx: Mapping[str, int]) -> bool:
    src = _SOURCES[group].get(name)
    return bool(src) and all(k in idx for k in src)


def _excitation(wins: Sequence[tuple[Record, int, int]], group: str) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for key in NEEDS[group]:
        if key.endswith("_active"):
            continue
        vals = np.concatenate([rec[key][a:b + 1] for rec, a, b in wins])
        vals = vals[np.isfinite(vals)]
        if vals.size:
            out[key] = (float(vals.min()), float(vals.max()))
    return out


def _pct(x: float) -> str:
    return "inf" if not math.isfinite(x) else f"{100.0 * x:.3g} %"
