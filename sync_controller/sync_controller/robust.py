"""Robust synchronisation controller: adaptive inverse models and a force-fighting loop (no ROS imports).

Designed for a plant whose leakage, valve and motor coefficients are known to +-20 % only. The
integrated fuzzy controller (:mod:`sync_controller.integrated`) cancels the leakage and valve terms
exactly on the measured pressure (Eq. 10); an error of a few per cent in ``C_l``, ``K_q`` or ``K_c``
then drives the two rods apart at millimetres per second, i.e. tens of kN of force fighting at
K = 1e8 N/m. This controller keeps the paper's structure (trajectory, inverse-model feed-forward,
position loop per actuator, force-fighting loop) and changes what is uncertain:

1. **Velocity-command form.** Every loop produces a rod velocity [m/s]; each actuator's inverse
   model turns its velocity command into current or voltage. The position loop (PI on
   ``X_tr - x``) has the same gains in velocity units for both actuators, so its two integrators
   push the rods at the same speed instead of against each other.
2. **Online estimation of the inverse models** (recursive least squares with exponential
   forgetting, :class:`RecursiveLeastSquares`; the HA's by default, the EHA's with
   ``robust.adapt.eha``, off by default: the armature inductance, when the plant has it, is not in
   the regression and biases it): from the applied command, the measured rod velocity and load
   pressure, all passed through one state-variable filter ``F(s)``::

       HA:   F[I]  = th1 A F[v] + th2 s F[P] + th3 F[P]
             th1 = 1/(K_i K_q),  th2 = V/(4 E K_i K_q),  th3 = (K_c + C_l)/(K_i K_q)
       EHA:  F[U]  = th1 (A s F[v] + c s^2 F[P]) + th2 s F[P] + th3 (A F[v] + c s F[P]) + th4 F[P]
             th1 = R J/(K_m V_p),  th2 = R J C_l/(K_m V_p),  th3 = R B_me/(K_m V_p),
             th4 = R (B_me C_l/V_p + V_p)/K_m,  c = V/(4 E) (nominal)

   (the plant's own equations, linear in the unknowns, exact in continuous time). The estimates are
   relative factors on the nominal values, bounded to ``[robust.adapt.min_factor,
   robust.adapt.max_factor]``, updated only while the regressor carries information (its
   normalised size above ``robust.adapt.excitation``) and never while the command saturates.
3. **Pressure terms at a fraction** (``robust.feedforward.pressure_fraction``, 0.9) of their
   estimate: an error never removes all of the valve's natural pressure feedback.
4. **Force-fighting loop** on ``e_f = F_h - F_e``: a PI(D) whose output is a velocity difference,
   ``robust.force.ha_share`` of it (all, by default) taken from the HA (the valve acts at once) and
   the rest added to the EHA; its integral removes what the estimates have not (yet) learnt.
5. **Prefilter on the demand** (``robust.trajectory.prefilter``, 30 ms) ahead of the trajectory
   generator: the reference velocity starts smoothly, so the estimator has learnt K_q before the
   rods move fast.

What each choice buys is measured by ``study`` (docs/robustness.md, ablation table).

Every tunable value is a :class:`~actuation_core.params.Spec` in :data:`ROBUST_SPECS`
(``robust.*``; the trajectory shares the ``trajectory.*`` values of the integrated controller).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from actuation_core.params import ParameterError, Spec, non_negative, positive, validate
from eha_plant.model import EHAParams
from ha_plant.model import HAParams
from sync_controller.control import Command, Limits, Measurement, compose
from sync_controller.filters import StateVariableFilter
from sync_controller.trajectory import TRAJECTORY_SPECS, TrajectoryGenerator, trajectory_parameters

__all__ = ["ROBUST_SPECS", "RecursiveLeastSquares", "RobustSync"]

ROBUST_SPECS: tuple[Spec, ...] = (
    non_negative("robust.position.kp", "1/s",
                 "position loop per actuator, velocity command per metre of X_tr - x", default=20.0),
    non_negative("robust.position.ki", "1/s^2", "position loop integral gain", default=40.0),
    non_negative("robust.force.kp", "m/(s*N)", "force-fighting loop: velocity difference per newton of e_f",
                 default=1.2e-5),
    non_negative("robust.force.ki", "m/(s^2*N)", "force-fighting loop integral gain", default=2.0e-3),
    non_negative("robust.force.kd", "m/N", "force-fighting loop derivative gain (on the filtered e_f rate)",
                 default=0.0),
    Spec("robust.force.ha_share", "-", "share of the force-fighting velocity taken from the HA (the rest is "
         "added to the EHA): the valve acts at once, the motor lags", low=0.0, high=1.0, default=1.0),
    positive("robust.filter.frequency", "Hz", "corner of the state-variable filter on the measured pressures and e_f "
             "(feed-forward terms and their derivatives)", default=8.0),
    positive("robust.filter.damping", "-", "damping of that filter", default=0.70710678),
    positive("robust.adapt.filter_frequency", "Hz", "corner of the state-variable filter on the commands, "
             "velocities and pressures of the estimators' regressions", default=20.0),
    Spec("robust.adapt.ha", "-", "estimate the HA inverse model online (false: nominal model)", kind=bool,
         default=True),
    Spec("robust.adapt.eha", "-", "estimate the EHA inverse model online (false: nominal model; the default: "
         "the unmodelled armature inductance biases the estimate, see docs/robustness.md)", kind=bool,
         default=False),
    Spec("robust.adapt.forgetting", "-", "RLS forgetting factor per control period", low=0.9, high=1.0,
         default=0.9995),
    positive("robust.adapt.initial_covariance", "-", "initial RLS covariance of the relative factors",
             default=1.0),
    non_negative("robust.adapt.excitation", "-", "update only while |normalised regressor| exceeds this",
                 default=1e-3),
    positive("robust.adapt.min_factor", "-", "lower bound of every estimated factor on its nominal value",
             default=0.5),
    positive("robust.adapt.max_factor", "-", "upper bound of every estimated factor on its nominal value",
             default=2.0),
    Spec("robust.feedforward.pressure_fraction", "-", "share of the estimated pressure (leakage/valve/load "
         "torque) terms in the feed-forward", low=0.0, high=1.0, default=0.9),
    non_negative("robust.trajectory.prefilter", "s", "time constant of a first-order filter on the demand "
                 "before the trajectory generator (0: none): the reference velocity then starts smoothly, and "
                 "the estimators have learnt the valve gain before the rods move fast", default=0.03),
    non_negative("robust.align.transfer_time", "s", "bumpless transfer: the previous controller's command "
                 "difference decays with this time constant", default=0.1),
)


class RecursiveLeastSquares:
    """Bounded, excitation-aware RLS with exponential forgetting for ``y = phi . theta``.

    Parameters
    ----------
    theta0 : array_like
        Initial estimate (relative factors: 1 = nominal).
    forgetting : float
        Forgetting factor ``lambda`` per update, ``0 < lambda <= 1``.
    covariance : float
        Initial covariance ``P0 = covariance * I``.
    bounds : (float, float)
        Every estimate is clipped to this interval after each update.
    excitation : float
        No update while ``|phi| / scale`` is below this (no information, the covariance would wind up).
    """

    def __init__(self, theta0, forgetting: float, covariance: float, bounds: tuple[float, float],
                 excitation: float):
        self.theta0 = np.asarray(theta0, dtype=float).copy()
        self.lam, self.p0, self.bounds, self.excitation = float(forgetting), float(covariance), bounds, excitation
        self.reset()

    def reset(self) -> None:
        self.theta = self.theta0.copy()
        self.P = np.eye(self.theta.size) * self.p0
        self.updates = 0

    def update(self, phi: np.ndarray, y: float, scale: float) -> None:
        """One update with regressor ``phi`` and measurement ``y``; ``scale`` normalises both."""
        if not (scale > 0 and math.isfinite(scale)):
            return
        phi = phi / scale
        if float(np.dot(phi, phi)) < self.excitation ** 2 or not np.all(np.isfinite(phi)) or not math.isfinite(y):
            return
        y = y / scale
        Pphi = self.P @ phi
        gain = Pphi / (self.lam + float(phi @ Pphi))
        self.theta = np.clip(self.theta + gain * (y - float(phi @ self.theta)), *self.bounds)
        self.P = (self.P - np.outer(gain, Pphi)) / self.lam
        # keep the covariance bounded (forgetting without excitation would let it grow without limit)
        tr = float(np.trace(self.P))
        if tr > self.p0 * self.theta.size:
            self.P *= self.p0 * self.theta.size / tr
        self.updates += 1


class _FilteredSignals:
    """The same state-variable filter on every signal of one actuator's regression."""

    def __init__(self, n: int, omega: float, zeta: float, dt: float):
        self.f = [StateVariableFilter(omega, zeta, dt) for _ in range(n)]

    def reset(self, values) -> None:
        for f, v in zip(self.f, values):
            f.reset(v)

    def step(self, values):
        return [f.step(v) for f, v in zip(self.f, values)]


class RobustSync:
    """Trajectory + adaptive inverse models + position PI per actuator + force-fighting PI (Controller protocol).

    Parameters
    ----------
    dt : float
        Control period [s].
    values : mapping, optional
        Parameter values by dotted name (:data:`ROBUST_SPECS` and ``trajectory.*``; others ignored).
    limits : Limits, optional
        Command saturation.
    ha, eha : HAParams, EHAParams
        Nominal models (the controller node's ``ha.*`` / ``eha.*``).
    """

    name = "robust"

    def __init__(self, dt: float, values: Mapping[str, Any] | None = None, limits: Limits | None = None,
                 ha: HAParams | None = None, eha: EHAParams | None = None):
        from sync_controller.integrated import model_based_setup  # noqa: PLC0415

        p, ha, eha = model_based_setup(dt, values, ROBUST_SPECS + TRAJECTORY_SPECS, ha, eha)
        values = dict(values or {})
        if p["robust.adapt.min_factor"] >= p["robust.adapt.max_factor"]:
            raise ParameterError("sync_controller: parameter 'robust.adapt.min_factor' must be below "
                                 f"'robust.adapt.max_factor' ({p['robust.adapt.min_factor']:g} >= "
                                 f"{p['robust.adapt.max_factor']:g})")
        self.dt, self.params, self.ha_model, self.eha_model = dt, p, ha, eha
        self.limits = limits or Limits()
        w_i, z_i = trajectory_parameters(values, eha)
        self.trajectory = TrajectoryGenerator(w_i, z_i, dt)
        tp = p["robust.trajectory.prefilter"]
        self._pre_gain = 1.0 - math.exp(-dt / tp) if tp > 0 else 1.0
        self.kp, self.ki = p["robust.position.kp"], p["robust.position.ki"]
        self.kpf, self.kif, self.kdf = p["robust.force.kp"], p["robust.force.ki"], p["robust.force.kd"]
        self.share = p["robust.force.ha_share"]
        self.pfrac = p["robust.feedforward.pressure_fraction"]
        w, z = 2.0 * math.pi * p["robust.filter.frequency"], p["robust.filter.damping"]
        # nominal coefficients of the two inverse models (see the module docstring)
        c = ha.cyl
        kqi = ha.K_i * ha.K_q
        self.a_h, self.c_h = c.A, c.V / (4.0 * c.E)
        self.nom_h = np.array([1.0 / kqi, self.c_h / kqi, (ha.K_c + c.C_l) / kqi])
        # instant terms (valve flow/pressure gain, load torque) act on the raw pressure, leakage on the
        # lag-free filtered one: the shares of each in the combined coefficient, from the nominal model
        self.valve_share = ha.K_c / (ha.K_c + c.C_l) if ha.K_c + c.C_l > 0 else 1.0
        ce = eha.cyl
        g = eha.R_e / (eha.K_m * eha.V_p)
        self.a_e, self.c_e = ce.A, ce.V / (4.0 * ce.E)
        self.nom_e = np.array([g * eha.J_m, g * eha.J_m * ce.C_l, g * eha.B_me,
                               eha.R_e / eha.K_m * (eha.B_me * ce.C_l / eha.V_p + eha.V_p)])
        torque, leak = eha.V_p, eha.B_me * ce.C_l / eha.V_p
        self.torque_share = torque / (torque + leak)
        rls = dict(forgetting=p["robust.adapt.forgetting"], covariance=p["robust.adapt.initial_covariance"],
                   bounds=(p["robust.adapt.min_factor"], p["robust.adapt.max_factor"]),
                   excitation=p["robust.adapt.excitation"])
        self.adapt_h, self.adapt_e = p["robust.adapt.ha"], p["robust.adapt.eha"]
        self.rls_h = RecursiveLeastSquares(np.ones(3), **rls)
        self.rls_e = RecursiveLeastSquares(np.ones(4), **rls)
        # filtered signals: HA (I, v, P), EHA (U, v, P), force fighting
        wa = 2.0 * math.pi * p["robust.adapt.filter_frequency"]
        self.sig_h = _FilteredSignals(3, wa, z, dt)
        self.sig_e = _FilteredSignals(3, wa, z, dt)
        self.f_ph = StateVariableFilter(w, z, dt)
        self.f_pe = StateVariableFilter(w, z, dt)
        self.f_ef = StateVariableFilter(w, z, dt)
        self.lead = self.f_ef.lag  # low-frequency lag of F: leakage terms use F P + lag sF P
        tau = p["robust.align.transfer_time"]
        self._transfer_decay = math.exp(-dt / tau) if tau > 0 else 0.0
        self.reset()

    # -- Controller protocol -------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all state, including what the estimators learnt."""
        self.rls_h.reset()
        self.rls_e.reset()
        self.trajectory.reset()
        self.int_h = self.int_e = self.int_f = 0.0
        self._transfer_h = self._transfer_e = 0.0
        self._last_cmd = (0.0, 0.0)
        self._fresh = True

    def _start(self, m: Measurement) -> None:
        self.trajectory.reset(0.5 * (m.ha_position + m.eha_position), 0.5 * (m.ha_velocity + m.eha_velocity))
        self._demand = self.trajectory.position
        self.sig_h.reset((self._last_cmd[0], m.ha_velocity, m.ha_pressure))
        self.sig_e.reset((self._last_cmd[1], m.eha_velocity, m.eha_pressure))
        self.f_ef.reset(m.force_fighting)
        self.f_ph.reset(m.ha_pressure)
        self.f_pe.reset(m.eha_pressure)
        self._fresh = False

    @property
    def ha_factors(self) -> np.ndarray:
        """Estimated HA inverse-model coefficients relative to nominal (th1, th2, th3)."""
        return self.rls_h.theta.copy()

    @property
    def eha_factors(self) -> np.ndarray:
        """Estimated EHA inverse-model coefficients relative to nominal (th1..th4)."""
        return self.rls_e.theta.copy()

    def _estimate(self, m: Measurement) -> tuple[tuple, tuple]:
        """Advance the filters with the command applied over the last period; update the estimates."""
        ih, ue = self._last_cmd
        (fi, _, _), (fv, _, _), (fp, dfp, _) = self.sig_h.step((ih, m.ha_velocity, m.ha_pressure))
        if self.adapt_h and not self._sat[0]:
            phi = np.array([self.a_h * fv, dfp, fp]) * self.nom_h
            self.rls_h.update(phi, fi, abs(self.nom_h[0] * self.a_h) * 0.01 + abs(fi))
        (fu, _, _), (gv, dgv, _), (gp, dgp, ddgp) = self.sig_e.step((ue, m.eha_velocity, m.eha_pressure))
        if self.adapt_e and not self._sat[1]:
            phi = np.array([self.a_e * dgv + self.c_e * ddgp, dgp, self.a_e * gv + self.c_e * dgp, gp]) * self.nom_e
            self.rls_e.update(phi, fu, abs(self.nom_e[2] * self.a_e) * 0.01 + abs(fu))
        fp, dfp, _ = self.f_ph.step(m.ha_pressure)
        gp, dgp, ddgp = self.f_pe.step(m.eha_pressure)
        return (fp, dfp), (gp, dgp, ddgp)

    def step(self, m: Measurement) -> Command:
        if self._fresh:
            self._start(m)
            self._sat = (False, False)
        (fp, dfp), (gp, dgp, ddgp) = self._estimate(m)
        demand = self._demand
        self._demand += self._pre_gain * (m.demand - self._demand)
        tr = self.trajectory.step(demand if self._pre_gain < 1.0 else m.demand)
        v_ref, a_ref = tr.mean_velocity, tr.mean_acceleration
        # position loop per actuator, in velocity units
        eh, ee = tr.position - m.ha_position, tr.position - m.eha_position
        vh = v_ref + self.kp * eh + self.ki * self.int_h
        ve = v_ref + self.kp * ee + self.ki * self.int_e
        # force-fighting loop: the HA gives way (and the EHA takes over) when it pushes harder
        ef = m.force_fighting
        _, def_, _ = self.f_ef.step(ef)
        vf = self.kpf * ef + self.kif * self.int_f + self.kdf * def_
        vh -= self.share * vf
        ve += (1.0 - self.share) * vf
        # inverse models (estimated coefficients) on the velocity commands and the filtered pressures
        th = self.nom_h * self.rls_h.theta
        pl_h = fp + self.lead * dfp
        i_ff = th[0] * self.a_h * v_ref + self.pfrac * (th[1] * dfp + th[2] * (
            self.valve_share * m.ha_pressure + (1.0 - self.valve_share) * pl_h))
        i_fb = th[0] * self.a_h * (vh - v_ref)
        te = self.nom_e * self.rls_e.theta
        pl_e = gp + self.lead * dgp
        u_ff = (te[0] * (self.a_e * a_ref + self.c_e * ddgp) + te[2] * (self.a_e * v_ref + self.c_e * dgp)
                + self.pfrac * (te[1] * (dgp + self.lead * ddgp) + te[3] * (
                    self.torque_share * m.eha_pressure + (1.0 - self.torque_share) * pl_e)))
        u_fb = te[2] * self.a_e * (ve - v_ref)
        i_f = -th[0] * self.a_h * self.share * vf
        u_f = te[2] * self.a_e * (1.0 - self.share) * vf
        i_fb -= i_f
        u_fb -= u_f
        if self._transfer_h or self._transfer_e:
            i_fb += self._transfer_h
            u_fb += self._transfer_e
            self._transfer_h *= self._transfer_decay
            self._transfer_e *= self._transfer_decay
        c = compose(tr, (i_ff, i_fb, i_f), (u_ff, u_fb, u_f), self.limits)
        ih, ue, ha_sat, eha_sat = c.ha_current, c.eha_voltage, c.ha_saturated, c.eha_saturated
        # integrators, conditional on saturation
        if not ha_sat or ih * eh < 0:
            self.int_h += eh * self.dt
        if not eha_sat or ue * ee < 0:
            self.int_e += ee * self.dt
        if not (ha_sat or eha_sat):
            self.int_f += ef * self.dt
        self._last_cmd = (ih, ue)
        self._sat = (ha_sat, eha_sat)
        return c

    def align(self, m: Measurement, previous: Command) -> None:
        """Bumpless transfer: restart from ``m``; the next command continues ``previous`` per actuator.

        The estimates are kept (a mode change realigns the running controller; a controller
        selected anew starts from the nominal models); the difference between
        ``previous`` and this controller's command from ``m`` decays with ``robust.align.transfer_time``.
        """
        theta = (self.rls_h.theta.copy(), self.rls_e.theta.copy())
        self.reset()
        self.rls_h.theta, self.rls_e.theta = theta
        self._last_cmd = (previous.ha_current, previous.eha_voltage)
        self._start(m)
        self._sat = (False, False)
        state = self._snapshot()
        c = self.step(m)
        self._restore(state)
        dh, de = previous.ha_current - c.ha_current, previous.eha_voltage - c.eha_voltage
        self._transfer_h, self._transfer_e = dh, de

    def _filters(self) -> list:
        return self.sig_h.f + self.sig_e.f + [self.f_ph, self.f_pe, self.f_ef]

    def _snapshot(self):
        return (self.trajectory.position, self.trajectory.velocity, self._demand, self.int_h, self.int_e, self.int_f,
                [(f.y, f.dy) for f in self._filters()],
                self.rls_h.theta.copy(), self.rls_h.P.copy(), self.rls_e.theta.copy(), self.rls_e.P.copy(),
                self._last_cmd, self._sat, self._transfer_h, self._transfer_e)

    def _restore(self, s) -> None:
        (self.trajectory.position, self.trajectory.velocity, self._demand, self.int_h, self.int_e, self.int_f, filt,
         self.rls_h.theta, self.rls_h.P, self.rls_e.theta, self.rls_e.P, self._last_cmd, self._sat,
         self._transfer_h, self._transfer_e) = s
        for f, (y, dy) in zip(self._filters(), filt):
            f.y, f.dy = y, dy
