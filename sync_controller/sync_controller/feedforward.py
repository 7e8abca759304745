"""Feed-forward (inverse-model) controllers of Sec. 3.2.1 (pure Python, no ROS imports).

HA, Eq. (10), with the model's reading ``x_v = K_i I_s`` of Eq. (1)::

    I_s1 = [ A_h dX_tr + (V_h/(4 E_h) s + K_ce) P_h ] / (K_i K_q),     K_ce = K_c + C_hl

EHA, the analogous law from Eqs. (3)-(4) with L_e neglected (derivation in
docs/controller.md)::

    w*   = [ A_e dX_tr + (V_e/(4 E_e) s + C_el) P_e ] / V_p            pump speed for dx_e = dX_tr
    U_e1 = (R_e/K_m) [ (J_m s + B_me) w* + V_p P_e ],                   B_me = B_m + K_e K_m / R_e

Realisation (each choice a parameter of :data:`FEEDFORWARD_SPECS`):

* ``P`` is the MEASURED load pressure of the actuator. Its derivatives come
  from a second-order state-variable filter ``F(s)`` (default 8 Hz,
  ``zeta = 0.707``, :class:`~sync_controller.filters.StateVariableFilter`):
  ``s P -> s F P`` and ``s^2 P -> s^2 F P``. A raw backward difference
  destabilises the ~45 Hz mode of the surface on the two oil columns (the
  pressure terms are positive feedback of unit loop gain that cancels the
  mode's leakage damping); the filter passes the feed-forward only below that
  mode.
* Leakage terms (``C_hl P_h``, ``C_el P_e``) integrate into rod position, so
  their lag would leave a permanent position error ``C_l * lag * dP / A``
  after every load change. They use ``P_hat = (1 + tau s) F(s) P`` with
  ``tau = 2 zeta / w`` (the filter's lag): unit DC gain and zero integrated
  error after a pressure step (``1 - (1 + tau s) F = s^2 / (s^2 + 2 zeta w s + w^2)``).
  The same filter for both cylinders (``C_hl = C_el`` in Table 5) gives both
  actuators the same load droop (condition 2 of Eq. 9).
* When the two cylinders leak differently (an identified plant, a worn actuator), the part of
  each one's leakage above the smaller of the two (``feedforward.leakage_split``) is compensated
  with the raw measured pressure: both then droop alike through the filter, as condition 2 of
  Eq. 9 asks, and the ~45 Hz mode keeps the leakage damping of the smaller leakage in both
  cylinders (the raw term cancels only the extra). With equal leakages (Table 5) the extra is 0
  and nothing changes. Measured with the HA's leakage doubled and known to the controller
  (square load): peak force fighting before the load 877 -> 280 N, under the load -4226 -> -1464 N
  (nominal plant: 215 N, -981 N).
* That raw part is sampled at ``t_k`` and held over ``[t_k, t_k + dt)`` while the cylinder leaks
  with the pressure of each instant: after a load step the leakier cylinder droops by
  ``C_extra dP/dt dt/2`` more than the other: most of the remainder above comes from that half
  sample (it halves with the control period). ``feedforward.leakage_split_step_mean``
  compensates the HA's extra leakage with the pressure's mean over the period, extrapolated
  from the last two samples, ``P_k + (P_k - P_(k-1))/2`` (the pressure analogue of
  ``feedforward.step_mean``; the valve's flow follows the current within the period). Measured
  as above: 280 -> 223 N, -1464 -> -1077 N (1.04 and 1.10 of the nominal plant's). Not on the
  EHA's raw part: its motor speed lags the voltage (with the EHA's leakage doubled the same
  extrapolation was better in 5 and worse in 3 of 8 square/sine metrics).
* ``feedforward.leakage_pressure = common`` compensates the leakage terms (filtered and raw) on
  the load pressure each actuator would carry with the load shared and no force fighting,
  ``(A_h P_h + A_e P_e) / (2 A)`` (:func:`common_mode_pressures`), instead of its own: the
  differential part of the pressures (the force fighting itself) is left to the cylinders'
  leakage, which then damps the fighting mode, and both droop alike under a load (condition 2 of
  Eq. 9). The compressibility and valve/torque terms keep the own pressure. Default ``own``
  (Eq. 10 as printed): ``common`` changes the nominal plant's results (square load 215 -> 121 N,
  -981 -> -824 N; sine -153 -> -34 N).
* Terms that act instantly, not through an integration - the valve's
  flow/pressure gain ``K_c P_h`` and the load torque ``V_p P_e`` on the motor -
  use the raw measurement.
* The trajectory velocity (acceleration) is the mean over the control period
  (:class:`~sync_controller.trajectory.TrajectorySample`), what a command held
  over the period must deliver.
"""
from __future__ import annotations

import math

from actuation_core.params import Spec, positive
from eha_plant.model import EHAParams
from ha_plant.model import HAParams
from sync_controller.filters import StateVariableFilter

__all__ = ["FEEDFORWARD_SPECS", "LEAKAGE_PRESSURES", "ha_feedforward_current", "eha_feedforward_voltage",
           "common_mode_pressures", "HAFeedforward", "EHAFeedforward"]

#: what ``feedforward.leakage_pressure`` can choose
LEAKAGE_PRESSURES = ("own", "common")

FEEDFORWARD_SPECS: tuple[Spec, ...] = (
    Spec("feedforward.pressure_compensation", "-",
         "use the measured load pressure in Eq. 10 and its EHA analogue (false: velocity/acceleration "
         "terms only)", kind=bool, default=True),
    positive("feedforward.pressure_filter.frequency", "Hz",
             "corner of the state-variable filter that gives P, dP/dt, d2P/dt2: well below the ~45 Hz "
             "surface/oil-column mode, whose damping the pressure terms would otherwise cancel", default=8.0,
             high=1e4),
    positive("feedforward.pressure_filter.damping", "-", "damping of the pressure state-variable filter",
             default=0.70710678),
    Spec("feedforward.leakage_lead", "-",
         "leakage terms use P_hat = P_f + (2 zeta/w) dP_f/dt, removing the filter's lag, which would "
         "integrate into a rod position error after each load change", kind=bool, default=True),
    Spec("feedforward.leakage_split", "-",
         "the part of each cylinder's leakage above the smaller of the two uses the raw measured pressure, so "
         "that both actuators droop alike through the filter (no effect with equal leakages)", kind=bool,
         default=True),
    Spec("feedforward.leakage_split_step_mean", "-",
         "the HA's raw part uses the pressure's mean over the control period, P_k + (P_k - P_k-1)/2: the current "
         "is held over the period while the extra leakage flows with the pressure of each instant (no effect "
         "unless the HA's modelled leakage is the larger)", kind=bool, default=True),
    Spec("feedforward.leakage_pressure", "-",
         "pressure the leakage terms compensate: 'own' the actuator's measured load pressure (Eq. 10), 'common' "
         "the one it would carry with no force fighting, (A_h P_h + A_e P_e) / (2 A), leaving the force "
         "fighting's part to the leakage, which damps it", kind=str, choices=LEAKAGE_PRESSURES, default="own"),
    Spec("feedforward.step_mean", "-",
         "use the trajectory's mean velocity/acceleration over the control period (exact for a command "
         "held over the period) instead of its value at the sample", kind=bool, default=True),
)


def ha_feedforward_current(p: HAParams, velocity: float, pressure_rate: float = 0.0,
                           leakage_pressure: float = 0.0, valve_pressure: float | None = None) -> float:
    """Eq. (10): servo current [A] for rod velocity ``velocity`` against the load pressure.

    ``I = [A v + V/(4E) dP/dt + C_hl P_leak + K_c P_valve] / (K_i K_q)``; with
    ``P_leak = P_valve = P`` this is Eq. (10) with ``K_ce = K_c + C_hl``.
    ``valve_pressure`` defaults to ``leakage_pressure``.
    """
    c = p.cyl
    pv = leakage_pressure if valve_pressure is None else valve_pressure
    return (c.A * velocity + c.V / (4.0 * c.E) * pressure_rate + c.C_l * leakage_pressure + p.K_c * pv) / (
        p.K_i * p.K_q)


def eha_feedforward_voltage(p: EHAParams, velocity: float, acceleration: float = 0.0,
                            pressure_rate: float = 0.0, pressure_accel: float = 0.0,
                            leakage_pressure: float = 0.0, leakage_rate: float = 0.0,
                            torque_pressure: float | None = None) -> float:
    """EHA analogue of Eq. (10): motor voltage [V] for rod velocity ``velocity``, acceleration ``acceleration``.

    ``w* = [A v + V/(4E) dP + C_el P_leak] / V_p``,
    ``dw*/dt = [A a + V/(4E) d2P + C_el dP_leak] / V_p``,
    ``U = (R_e/K_m) [J_m dw*/dt + B_me w* + V_p P_torque]`` (armature inductance
    neglected, as in the paper). ``torque_pressure`` defaults to ``leakage_pressure``.
    """
    c = p.cyl
    comp = c.V / (4.0 * c.E)
    w = (c.A * velocity + comp * pressure_rate + c.C_l * leakage_pressure) / p.V_p
    dw = (c.A * acceleration + comp * pressure_accel + c.C_l * leakage_rate) / p.V_p
    pt = leakage_pressure if torque_pressure is None else torque_pressure
    return p.R_e / p.K_m * (p.J_m * dw + p.B_me * w + p.V_p * pt)


def common_mode_pressures(ha_area: float, eha_area: float, ha_pressure: float,
                          eha_pressure: float) -> tuple[float, float]:
    """Load pressures of the HA and the EHA with their load shared equally (no force fighting).

    Parameters
    ----------
    ha_area, eha_area : float
        Piston areas A_h, A_e [m^2].
    ha_pressure, eha_pressure : float
        Measured load pressures P_h, P_e [Pa].

    Returns
    -------
    tuple of float
        ``(F / (2 A_h), F / (2 A_e))`` [Pa] with ``F = A_h P_h + A_e P_e`` the load the two carry.
    """
    half = 0.5 * (ha_area * ha_pressure + eha_area * eha_pressure)
    return half / ha_area, half / eha_area


class _PressureFeedforward:
    """Common part: the state-variable filters on the measured pressures and the leakage lead.

    ``separate_leakage``: the leakage terms get a pressure of their own (``leakage_pressure`` of
    ``step``, e.g. :func:`common_mode_pressures`) through a second filter; else they use the
    actuator's pressure. ``split_step_mean``: the raw (split) leakage pressure is the mean over the
    coming period extrapolated from the last two samples (the HA only, see
    ``feedforward.leakage_split_step_mean``).
    """

    def __init__(self, dt: float, filter_hz: float, filter_zeta: float, leakage_lead: bool,
                 pressure_compensation: bool, separate_leakage: bool = False, split_step_mean: bool = False):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"feed-forward: dt = {dt!r} must be a positive finite number of seconds")
        self.dt = dt
        self.compensate = bool(pressure_compensation)
        self.filter = StateVariableFilter(2.0 * math.pi * filter_hz, filter_zeta, dt)
        self.leak_filter = StateVariableFilter(2.0 * math.pi * filter_hz, filter_zeta, dt) if separate_leakage \
            else None
        self.lead = self.filter.lag if leakage_lead else 0.0
        self.split_step_mean = bool(split_step_mean)
        self._primed = False
        self._last_leak = 0.0

    def reset(self, pressure: float | None = None, leakage_pressure: float | None = None) -> None:
        """Forget the filter state; it restarts at rest at ``pressure`` (None: at the next sample).

        ``leakage_pressure`` (default ``pressure``): where the leakage terms' filter restarts (built with
        ``separate_leakage``; else ignored, as in :meth:`step`).
        """
        if pressure is None:
            self._primed = False
            return
        lp = pressure if leakage_pressure is None or self.leak_filter is None else leakage_pressure
        self.filter.reset(pressure)
        if self.leak_filter is not None:
            self.leak_filter.reset(lp)
        self._last_leak = lp
        self._primed = True

    def snapshot(self) -> tuple:
        """The state :meth:`restore` puts back (to undo a step)."""
        filters = (self.filter,) if self.leak_filter is None else (self.filter, self.leak_filter)
        return self._primed, self._last_leak, tuple((f.y, f.dy) for f in filters)

    def restore(self, state: tuple) -> None:
        """Put back a :meth:`snapshot`."""
        self._primed, self._last_leak, ys = state
        for f, (y, dy) in zip((self.filter, self.leak_filter), ys):
            f.y, f.dy = y, dy

    def _pressures(self, pressure: float, leakage_pressure: float | None
                   ) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
        """Filtered pressure, filtered leakage pressure (each with two derivatives) and the raw leakage pressure."""
        lp = pressure if leakage_pressure is None or self.leak_filter is None else leakage_pressure
        if not self._primed:
            self.reset(pressure, lp)
        f = self.filter.step(pressure)
        fl = f if self.leak_filter is None else self.leak_filter.step(lp)
        raw = lp + 0.5 * (lp - self._last_leak) if self.split_step_mean else lp
        self._last_leak = lp
        return f, fl, raw


def _split(own: float, other: float | None) -> tuple[float, float]:
    """(filtered, raw) parts of a cylinder's leakage ``own`` against the other cylinder's (None: no split)."""
    if other is None or other >= own:
        return own, 0.0
    return other, own - other


class HAFeedforward(_PressureFeedforward):
    """Eq. (10) on the measured HA load pressure (see the module docstring for the realisation).

    ``other_leakage``: the EHA cylinder's leakage, for ``feedforward.leakage_split`` (None: no split);
    ``separate_leakage``, ``split_step_mean``: see :class:`_PressureFeedforward`.
    """

    def __init__(self, p: HAParams, dt: float, filter_hz: float = 8.0, filter_zeta: float = 0.70710678,
                 leakage_lead: bool = True, pressure_compensation: bool = True, other_leakage: float | None = None,
                 separate_leakage: bool = False, split_step_mean: bool = False):
        super().__init__(dt, filter_hz, filter_zeta, leakage_lead, pressure_compensation, separate_leakage,
                         split_step_mean)
        c = p.cyl
        k = 1.0 / (p.K_i * p.K_q)
        leak, extra = _split(c.C_l, other_leakage)
        self._kv = k * c.A
        self._kdp = k * c.V / (4.0 * c.E)
        self._kleak = k * leak
        self._kvalve = k * p.K_c
        self._kextra = k * extra              # the extra leakage acts instantly, like the valve's K_c
        self.params = p

    def step(self, velocity: float, pressure: float, leakage_pressure: float | None = None) -> float:
        """Servo current [A] for reference velocity ``velocity`` and measured pressure ``pressure``.

        ``leakage_pressure`` [Pa]: what the leakage terms compensate when built with ``separate_leakage``
        (default ``pressure``).
        """
        if not self.compensate:
            return self._kv * velocity
        (_, dpf, _), (lf, dlf, _), raw = self._pressures(pressure, leakage_pressure)
        return (self._kv * velocity + self._kdp * dpf + self._kleak * (lf + self.lead * dlf)
                + self._kvalve * pressure + self._kextra * raw)


class EHAFeedforward(_PressureFeedforward):
    """EHA analogue of Eq. (10) on the measured EHA load pressure.

    ``other_leakage``: the HA cylinder's leakage, for ``feedforward.leakage_split`` (None: no split);
    ``separate_leakage``: see :class:`_PressureFeedforward`. The raw (split) part uses the sampled
    pressure: the motor's speed lags the voltage by its mechanical time constant, so the
    period-mean argument of the HA's valve does not apply (measured: mixed, worse in 3 of 8
    metrics with the EHA's leakage doubled).
    """

    def __init__(self, p: EHAParams, dt: float, filter_hz: float = 8.0, filter_zeta: float = 0.70710678,
                 leakage_lead: bool = True, pressure_compensation: bool = True, other_leakage: float | None = None,
                 separate_leakage: bool = False):
        super().__init__(dt, filter_hz, filter_zeta, leakage_lead, pressure_compensation, separate_leakage)
        c = p.cyl
        leak, extra = _split(c.C_l, other_leakage)
        g = p.R_e / (p.K_m * p.V_p)
        self._kv = g * p.B_me * c.A            # per m/s of rod velocity
        self._ka = g * p.J_m * c.A             # per m/s^2 of rod acceleration
        comp = c.V / (4.0 * c.E)
        self._kb_dp = g * p.B_me * comp        # B_me * compressibility * dP
        self._kb_leak = g * p.B_me * leak      # B_me * leakage * P_leak
        self._kb_raw = g * p.B_me * extra      # the extra leakage on the raw pressure
        self._kj_ddp = g * p.J_m * comp        # J_m * compressibility * d2P
        self._kj_leak = g * p.J_m * c.C_l      # J_m * leakage * dP_leak
        self._ktorque = p.R_e / p.K_m * p.V_p  # load torque
        self.params = p

    def step(self, velocity: float, acceleration: float, pressure: float,
             leakage_pressure: float | None = None) -> float:
        """Motor voltage [V] for reference velocity/acceleration and measured pressure ``pressure``.

        ``leakage_pressure`` [Pa]: what the leakage terms compensate when built with ``separate_leakage``
        (default ``pressure``).
        """
        u = self._kv * velocity + self._ka * acceleration
        if not self.compensate:
            return u
        (_, dpf, ddpf), (lf, dlf, ddlf), raw = self._pressures(pressure, leakage_pressure)
        lead = self.lead
        return (u + self._kb_dp * dpf + self._kb_leak * (lf + lead * dlf) + self._kj_ddp * ddpf
                + self._kj_leak * (dlf + lead * ddlf) + self._ktorque * pressure + self._kb_raw * raw)
