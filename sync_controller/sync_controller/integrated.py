"""The integrated fuzzy controller of Sec. 3 (Fig. 6), pure Python (no ROS imports).

Per control period, from the measurement at ``t_k``:

1. trajectory generator (Sec. 3.1): ``X_tr, dX_tr, ddX_tr`` from the demand ``X_r``;
2. feed-forward (Sec. 3.2.1): ``I_s1`` (Eq. 10) and ``U_e1`` (its EHA analogue) on
   the measured load pressures (the leakage terms on their common mode with
   ``feedforward.leakage_pressure = common``);
3. FPTC (Sec. 3.2.2): fuzzy PI per actuator on ``e_p = X_tr - x`` -> ``I_s2, U_e2``;
4. FFTC (Sec. 3.3): fuzzy PID on ``e_f = F_h - F_e`` with opposite signs and the
   Eq. (13) output filters -> ``I_s3, U_e3``;
5. ``I_s = I_s1 + I_s2 + I_s3``, ``U_e = U_e1 + U_e2 + U_e3``, saturated
   (:func:`sync_controller.control.saturate`); every integrator has conditional
   anti-windup on its actuator's saturation.

Every tunable value is a :class:`~actuation_core.params.Spec` in
:data:`INTEGRATED_SPECS` (defaults, unit and reason), so the ROS node can
declare them. The feed-forward's nominal models are the HA/EHA plant
parameters (``ha.*``/``eha.*`` in the project's parameter file, or passed in).
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from actuation_core.params import ParameterError, Spec, default_params_file, load_section, non_negative, validate
from eha_plant.model import EHAParams
from ha_plant.model import HAParams
from sync_controller.control import Command, Limits, Measurement, compose
from sync_controller.feedforward import FEEDFORWARD_SPECS, EHAFeedforward, HAFeedforward, common_mode_pressures
from sync_controller.fuzzy import (FFTC_SPECS, FPTC_SPECS, FUZZY_SPECS, build_fftc, build_fptc, fftc_inference,
                                   fptc_inference)
from sync_controller.trajectory import TRAJECTORY_SPECS, TrajectoryGenerator, trajectory_parameters

__all__ = ["INTEGRATED_SPECS", "ALIGN_SPECS", "IntegratedFuzzy", "nominal_models", "model_based_setup"]

ALIGN_SPECS: tuple[Spec, ...] = (
    non_negative("align.transfer_time", "s",
                 "bumpless transfer: the difference between the previous controller's last command and this "
                 "controller's decays with this time constant (0: it is loaded into the FPTC integrals, which "
                 "bleed it off only at the slow position-loop rate)", default=0.1),
)

INTEGRATED_SPECS = TRAJECTORY_SPECS + FEEDFORWARD_SPECS + FUZZY_SPECS + FPTC_SPECS + FFTC_SPECS + ALIGN_SPECS


def _subtree(values: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    return {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}


def nominal_models(values: Mapping[str, Any] | None = None) -> tuple[HAParams, EHAParams]:
    """Nominal HA/EHA models for the feed-forward.

    From the ``ha.*``/``eha.*`` entries of ``values`` when present (the
    controller node's parameters: the project's file puts the plant values
    under ``/**`` so every node sees them), else from the project's parameter
    file.
    """
    values = values or {}
    ha, eha = _subtree(values, "ha."), _subtree(values, "eha.")
    if not ha or not eha:
        path = default_params_file()
        fv = load_section(path, "sync_controller")
        ha = ha or _subtree(fv, "ha.") or load_section(path, "ha_plant")
        eha = eha or _subtree(fv, "eha.") or load_section(path, "eha_plant")
    return (HAParams.from_values(ha, owner="sync_controller (nominal ha.*)"),
            EHAParams.from_values(eha, owner="sync_controller (nominal eha.*)"))


def model_based_setup(dt: float, values: Mapping[str, Any] | None, specs: tuple[Spec, ...],
                      ha: HAParams | None, eha: EHAParams | None) -> tuple[dict[str, Any], HAParams, EHAParams]:
    """Checked control period, validated ``specs`` values and the nominal models of a model-based controller.

    ``ha`` / ``eha`` default to :func:`nominal_models` of ``values``.
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ParameterError(f"sync_controller: control period dt = {dt!r} must be a positive number of seconds")
    values = dict(values or {})
    p = validate(specs, values, "sync_controller")
    if ha is None or eha is None:
        nh, ne = nominal_models(values)
        ha, eha = ha or nh, eha or ne
    return p, ha, eha


def _sign(clipped: bool, value: float) -> int:
    return (1 if value > 0 else -1) if clipped else 0


class IntegratedFuzzy:
    """Trajectory generator + feed-forward + FPTC per actuator + FFTC (Sec. 3), Controller protocol.

    Parameters
    ----------
    dt : float
        Control period [s].
    values : mapping, optional
        Parameter values by dotted name (:data:`INTEGRATED_SPECS`; other keys are ignored).
    limits : Limits, optional
        Command saturation.
    ha, eha : HAParams, EHAParams, optional
        Nominal models for the feed-forward; default :func:`nominal_models` of ``values``.
    """

    name = "integrated_fuzzy"

    def __init__(self, dt: float, values: Mapping[str, Any] | None = None, limits: Limits | None = None,
                 ha: HAParams | None = None, eha: EHAParams | None = None):
        p, ha, eha = model_based_setup(dt, values, INTEGRATED_SPECS, ha, eha)
        self.dt, self.params, self.ha_model, self.eha_model = dt, p, ha, eha
        self.limits = limits or Limits()
        w_i, z_i = trajectory_parameters(p, eha)
        self.trajectory = TrajectoryGenerator(w_i, z_i, dt)
        ff = dict(filter_hz=p["feedforward.pressure_filter.frequency"],
                  filter_zeta=p["feedforward.pressure_filter.damping"],
                  leakage_lead=p["feedforward.leakage_lead"],
                  pressure_compensation=p["feedforward.pressure_compensation"],
                  separate_leakage=p["feedforward.leakage_pressure"] == "common")
        self.common_mode = ff["separate_leakage"]
        split = p["feedforward.leakage_split"]
        self.ha_ff = HAFeedforward(ha, dt, **ff, other_leakage=eha.cyl.C_l if split else None,
                                   split_step_mean=p["feedforward.leakage_split_step_mean"])
        self.eha_ff = EHAFeedforward(eha, dt, **ff, other_leakage=ha.cyl.C_l if split else None)
        self.step_mean = p["feedforward.step_mean"]
        method, res = p["fuzzy.inference"], p["fuzzy.resolution"]
        fp = fptc_inference(method, res)
        self.fptc_enabled = p["fptc.enable"]
        self.ha_fptc = build_fptc(p, "ha", dt, fp)
        self.eha_fptc = build_fptc(p, "eha", dt, fp)
        self.fftc_enabled = p["fftc.enable"]
        self.fftc = build_fftc(p, dt, fftc_inference(method, res))
        tau = p["align.transfer_time"]
        self._transfer_decay = math.exp(-dt / tau) if tau > 0 else 0.0
        self._transfer_h = self._transfer_e = 0.0
        self._fresh = True

    # -- Controller protocol -------------------------------------------------------------------

    def reset(self) -> None:
        """Forget all state; the next :meth:`step` starts the trajectory and filters from its measurement."""
        self.ha_fptc.reset()
        self.eha_fptc.reset()
        self.fftc.reset()
        self.ha_ff.reset()
        self.eha_ff.reset()
        self.trajectory.reset()
        self._transfer_h = self._transfer_e = 0.0
        self._fresh = True

    def _leakage_pressures(self, m: Measurement) -> tuple[float | None, float | None]:
        """What each feed-forward's leakage terms compensate (None: its own measured pressure)."""
        if not self.common_mode:
            return None, None
        return common_mode_pressures(self.ha_model.cyl.A, self.eha_model.cyl.A, m.ha_pressure, m.eha_pressure)

    def _feedforward(self, tr: Any, m: Measurement) -> tuple[float, float]:
        """Feed-forward current and voltage of the trajectory sample ``tr`` on the measured pressures."""
        v = tr.mean_velocity if self.step_mean else tr.velocity
        a = tr.mean_acceleration if self.step_mean else tr.acceleration
        lh, le = self._leakage_pressures(m)
        return self.ha_ff.step(v, m.ha_pressure, lh), self.eha_ff.step(v, a, m.eha_pressure, le)

    def _start(self, m: Measurement) -> None:
        """Trajectory from the mean rod position/velocity, pressure filters at rest at the measurement."""
        self.trajectory.reset(0.5 * (m.ha_position + m.eha_position), 0.5 * (m.ha_velocity + m.eha_velocity))
        lh, le = self._leakage_pressures(m)
        self.ha_ff.reset(m.ha_pressure, lh)
        self.eha_ff.reset(m.eha_pressure, le)
        self.fftc.reset(m.force_fighting)
        self._fresh = False

    def step(self, m: Measurement) -> Command:
        if self._fresh:
            self._start(m)
        tr = self.trajectory.step(m.demand)
        i1, u1 = self._feedforward(tr, m)  # 1. feed-forward
        # 2. FPTC on the trajectory
        eh, deh = tr.position - m.ha_position, tr.velocity - m.ha_velocity
        ee, dee = tr.position - m.eha_position, tr.velocity - m.eha_velocity
        if self.fptc_enabled:
            i2, _, kih = self.ha_fptc.output(eh, deh)
            u2, _, kie = self.eha_fptc.output(ee, dee)
        else:
            i2 = u2 = kih = kie = 0.0
        if self._transfer_h or self._transfer_e:  # bumpless-transfer term (see align), decaying
            i2 += self._transfer_h
            u2 += self._transfer_e
            self._transfer_h *= self._transfer_decay
            self._transfer_e *= self._transfer_decay
        # 3. FFTC on the force fighting
        ef = m.ha_force - m.eha_force
        if self.fftc_enabled:
            f = self.fftc.evaluate(ef)
            i3, u3 = self.fftc.filter(f)
        else:
            f, i3, u3 = None, 0.0, 0.0
        c = compose(tr, (i1, i2, i3), (u1, u2, u3), self.limits)
        hs, es = _sign(c.ha_saturated, c.ha_current), _sign(c.eha_saturated, c.eha_voltage)
        if self.fptc_enabled:
            self.ha_fptc.update(eh, kih, hs)
            self.eha_fptc.update(ee, kie, es)
        if f is not None:
            self.fftc.update(ef, f, hs, es)
        return c

    def align(self, m: Measurement, previous: Command) -> None:
        """Bumpless transfer: restart from the measurement and make the next command continue ``previous``.

        The trajectory restarts at the mean rod position and velocity, the
        pressure filters at rest at the measured pressures, the FFTC and the
        FPTC integrals at zero. The difference between ``previous`` and what
        this controller computes from ``m`` is added to the FPTC output and
        decays with ``align.transfer_time`` (reported in ``*_feedback``), so
        the command computed from ``m`` equals ``previous`` per actuator and
        then moves smoothly to this controller's own. With
        ``align.transfer_time = 0`` the difference is loaded into the FPTC
        integrals instead (classic PI alignment); they bleed it off only at
        the slow position-loop rate, and the force fighting the previous
        controller left stays for seconds.
        """
        self.reset()
        self._start(m)
        tr0 = (self.trajectory.position, self.trajectory.velocity)
        filt = [ff.snapshot() for ff in (self.ha_ff, self.eha_ff)]
        tr = self.trajectory.step(m.demand)
        i1, u1 = self._feedforward(tr, m)
        # undo the advance: the next step() recomputes this sample
        self.trajectory.reset(*tr0)
        for ff, state in zip((self.ha_ff, self.eha_ff), filt):
            ff.restore(state)
        eh, deh = tr.position - m.ha_position, tr.velocity - m.ha_velocity
        ee, dee = tr.position - m.eha_position, tr.velocity - m.eha_velocity
        i2 = self.ha_fptc.output(eh, deh)[0] if self.fptc_enabled else 0.0
        u2 = self.eha_fptc.output(ee, dee)[0] if self.fptc_enabled else 0.0
        dh, de = previous.ha_current - i1 - i2, previous.eha_voltage - u1 - u2
        if self._transfer_decay > 0.0 or not self.fptc_enabled:
            self._transfer_h, self._transfer_e = dh, de
        else:
            self.ha_fptc.integral += dh
            self.eha_fptc.integral += de
