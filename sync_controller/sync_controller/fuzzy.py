"""Fuzzy gain scheduling of Secs. 3.2.2 and 3.3: membership functions, rule tables, inference,
Eq. (12), the FPTC (fuzzy PI) and the FFTC (fuzzy PID on the force fighting). Pure Python/NumPy.

Membership functions (Eq. 11) are triangles ``(a_r, b_r, c_r)``; the outermost
input sets (NB, PB) are shoulders - membership 1 beyond their peak - so every
input, however large, fires at least one rule (Table 2's NB starts at -15, the
edge of its universe; Table 4's NB/PB already reach out to -100/100). Output
sets are plain triangles. Table 4 prints ``a_r = 4`` for the ZE set of the
change of force error; the set must be symmetric like every other ZE set, so
:data:`TABLE4_CHANGE` uses ``(-4, 0, 4)``.

Inference (the paper does not say which; :data:`METHODS`):

``"mamdani"`` (default)
    min for AND, max aggregation of the clipped consequents, centroid over
    ``resolution`` points of the output universe: the defaults of MATLAB's
    Fuzzy Logic Toolbox (``mamfis``: 101 points), which the paper's
    MATLAB/Simulink study most likely used.
``"weighted_average"``
    product for AND and the firing-strength-weighted average of the
    consequents' peaks ``b_r`` (height / centre-of-sets defuzzification): a
    zero-order Sugeno reading, smooth and cheaper.

Both have a scalar path (:meth:`FuzzyInference.infer`, the 1 kHz loop: only
the at most 2 x 2 rules that fire are visited) and a vectorised one
(:meth:`FuzzyInference.evaluate`) that gives the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from actuation_core.params import Spec, non_negative, positive, validate
from sync_controller.filters import SecondOrderFilter

__all__ = [
    "INPUT_LABELS", "OUTPUT_LABELS", "METHODS", "TriangularSets", "RuleTable", "FuzzyInference", "gain_map",
    "TABLE1", "TABLE3", "TABLE2_ERROR", "TABLE2_CHANGE", "TABLE2_GAIN", "TABLE4_ERROR", "TABLE4_CHANGE",
    "TABLE4_GAIN", "TABLE4_GAIN_PE", "fptc_inference", "fftc_inference", "FUZZY_SPECS", "FPTC_SPECS",
    "FFTC_SPECS", "FuzzyPI", "FuzzyForceController", "FFTCOutput", "build_fptc", "build_fftc", "validated",
]

INPUT_LABELS = ("NB", "NS", "ZE", "PS", "PB")
OUTPUT_LABELS = ("S", "MS", "M", "MB", "B")
METHODS = ("mamdani", "weighted_average")


class TriangularSets:
    """A family of triangular membership functions (Eq. 11), evaluated all at once.

    Parameters
    ----------
    a, b, c : sequence of float
        Feet and peak of each set, ``a < b < c``.
    labels : sequence of str
        Set names, in order.
    shoulders : bool
        Make the first set 1 for ``x <= b[0]`` and the last 1 for ``x >= b[-1]``.
    """

    def __init__(self, a: Sequence[float], b: Sequence[float], c: Sequence[float], labels: Sequence[str],
                 shoulders: bool = False):
        self.a, self.b, self.c = (np.asarray(v, dtype=float) for v in (a, b, c))
        self.labels = tuple(labels)
        if not (self.a.shape == self.b.shape == self.c.shape == (len(self.labels),)):
            raise ValueError("membership functions: a, b, c and labels must have the same length")
        if np.any(self.a >= self.b) or np.any(self.b >= self.c):
            raise ValueError(f"membership functions {self.labels}: need a < b < c for every set")
        self.shoulders = bool(shoulders)
        self._abc = list(zip(self.a.tolist(), self.b.tolist(), self.c.tolist()))
        self._n = len(self.labels)

    def __len__(self) -> int:
        return self._n

    def __call__(self, x: Any) -> np.ndarray:
        """Memberships, shape ``x.shape + (n_sets,)`` (vectorised over ``x``)."""
        x = np.asarray(x, dtype=float)[..., None]
        rise = (x - self.a) / (self.b - self.a)
        fall = (self.c - x) / (self.c - self.b)
        mu = np.clip(np.minimum(rise, fall), 0.0, 1.0)
        if self.shoulders:
            mu[..., 0] = np.where(x[..., 0] <= self.b[0], 1.0, mu[..., 0])
            mu[..., -1] = np.where(x[..., 0] >= self.b[-1], 1.0, mu[..., -1])
        return mu

    def active(self, x: float) -> list[tuple[int, float]]:
        """``(index, membership)`` of the sets with non-zero membership at scalar ``x``."""
        out = []
        last = self._n - 1
        for i, (a, b, c) in enumerate(self._abc):
            if x <= a or x >= c:
                if self.shoulders and ((i == 0 and x <= b) or (i == last and x >= b)):
                    out.append((i, 1.0))
                continue
            if x <= b:
                mu = 1.0 if (self.shoulders and i == 0) else (x - a) / (b - a)
            else:
                mu = 1.0 if (self.shoulders and i == last) else (c - x) / (c - b)
            if mu > 0.0:
                out.append((i, mu))
        return out

    @property
    def universe(self) -> tuple[float, float]:
        """``(a[0], c[-1])``."""
        return float(self.a[0]), float(self.c[-1])


def _sets(rows: Sequence[Sequence[float]], labels: Sequence[str], shoulders: bool) -> TriangularSets:
    a, b, c = rows
    return TriangularSets(a, b, c, labels, shoulders)


# Table 2: FPTC; inputs e_p [mm], de_p [mm/s] (the scaling is D_p1, D_p2); output K'_p = K'_i
TABLE2_ERROR = _sets(((-15, -10, -5, 0, 5), (-10, -5, 0, 5, 10), (-5, 0, 5, 10, 15)), INPUT_LABELS, True)
TABLE2_CHANGE = _sets(((-75, -50, -25, 0, 25), (-50, -25, 0, 25, 50), (-25, 0, 25, 50, 75)), INPUT_LABELS, True)
TABLE2_GAIN = _sets(((0.1, 0.15, 0.30, 0.5, 0.7), (0.15, 0.3, 0.5, 0.7, 1.0), (0.3, 0.5, 0.7, 1.0, 1.15)),
                    OUTPUT_LABELS, False)
# Table 4: FFTC; inputs D_f1 e_f, D_f2 de_f; outputs K'_ph, K'_ih, K'_dh, K'_ie, K'_de (one family) and K'_pe
TABLE4_ERROR = _sets(((-100, -10, -5, 0, 5), (-10, -5, 0, 5, 10), (-5, 0, 5, 10, 100)), INPUT_LABELS, True)
# printed a_r of ZE is "4": a typo for -4 (a_r < b_r = 0 is required and every other ZE set is symmetric)
TABLE4_CHANGE = _sets(((-100, -8, -4, 0, 4), (-8, -4, 0, 4, 8), (-4, 0, 4, 8, 100)), INPUT_LABELS, True)
TABLE4_GAIN = _sets(((0.1, 0.15, 0.3, 0.5, 0.7), (0.15, 0.3, 0.5, 0.7, 1.0), (0.3, 0.5, 0.7, 1.0, 1.15)),
                    OUTPUT_LABELS, False)
TABLE4_GAIN_PE = _sets(((0.87, 0.90, 0.92, 0.95, 0.97), (0.90, 0.92, 0.95, 0.97, 1.0),
                        (0.92, 0.95, 0.97, 1.0, 1.15)), OUTPUT_LABELS, False)


@dataclass(frozen=True)
class RuleTable:
    """``rows[j][i]``: consequent label for change-of-error set ``j`` and error set ``i``."""

    rows: tuple[tuple[str, ...], ...]

    def indices(self) -> np.ndarray:
        """Consequent set index per (change, error) cell, shape (5, 5)."""
        return np.array([[OUTPUT_LABELS.index(v) for v in row] for row in self.rows], dtype=int)

    def cell(self, change: str, error: str) -> str:
        return self.rows[INPUT_LABELS.index(change)][INPUT_LABELS.index(error)]


# Table 1 (FPTC): rows change of error NB..PB, columns error NB..PB
TABLE1 = RuleTable((
    ("S", "S", "MS", "MS", "M"),
    ("S", "MS", "MS", "M", "MB"),
    ("MS", "MS", "M", "MB", "MB"),
    ("MS", "M", "MB", "MB", "B"),
    ("M", "MB", "MB", "B", "B"),
))
# Table 3 (FFTC)
TABLE3 = RuleTable((
    ("M", "MB", "B", "B", "B"),
    ("MS", "M", "MB", "MB", "B"),
    ("S", "MS", "M", "MB", "B"),
    ("S", "MS", "MS", "M", "MB"),
    ("S", "S", "S", "MS", "M"),
))


class FuzzyInference:
    """Two-input rule base with one or more output families sharing the rules.

    Parameters
    ----------
    error_sets, change_sets : TriangularSets
        Input families (error and change of error, already scaled).
    rules : RuleTable
        Consequent per (change, error) cell.
    outputs : sequence of TriangularSets
        One family per output (all use ``rules``).
    method : str
        ``"mamdani"`` or ``"weighted_average"`` (see the module docstring).
    resolution : int
        Points of the output universe for the Mamdani centroid.
    """

    def __init__(self, error_sets: TriangularSets, change_sets: TriangularSets, rules: RuleTable,
                 outputs: Sequence[TriangularSets], method: str = "mamdani", resolution: int = 101):
        if method not in METHODS:
            raise ValueError(f"fuzzy inference method {method!r}: expected one of {', '.join(METHODS)}")
        if resolution < 3:
            raise ValueError(f"fuzzy inference resolution = {resolution}: need at least 3 points")
        self.error_sets, self.change_sets, self.rules = error_sets, change_sets, rules
        self.outputs = tuple(outputs)
        self.method = method
        self.resolution = int(resolution)
        self._R = rules.indices()
        self._rule_list = self._R.tolist()
        self._masks = [self._R == k for k in range(len(OUTPUT_LABELS))]
        self._grids = []
        self._mus = []
        for fam in self.outputs:
            lo, hi = fam.universe
            y = np.linspace(lo, hi, self.resolution)
            self._grids.append(y)
            self._mus.append(fam(y).T.copy())  # (n_sets, resolution)
        self._peaks = [fam.b.tolist() for fam in self.outputs]

    def _activation(self, e: float, de: float) -> list[float]:
        """Per output set, the aggregated firing strength (max of min, or sum of products)."""
        act = [0.0] * len(OUTPUT_LABELS)
        mamdani = self.method == "mamdani"
        rl = self._rule_list
        de_act = self.change_sets.active(de)
        for i, mi in self.error_sets.active(e):
            for j, mj in de_act:
                k = rl[j][i]
                if mamdani:
                    w = mi if mi < mj else mj
                    if w > act[k]:
                        act[k] = w
                else:
                    act[k] += mi * mj
        return act

    def infer(self, e: float, de: float) -> tuple[float, ...]:
        """Crisp outputs, one per family, for scalar scaled inputs ``(e, de)``."""
        e, de = float(e), float(de)
        if not (math.isfinite(e) and math.isfinite(de)):
            raise ValueError(f"fuzzy inference: no rule fires for inputs ({e!r}, {de!r}); they must be finite")
        act = self._activation(e, de)
        if not any(act):  # pragma: no cover - the input shoulders make this unreachable
            raise ValueError(f"fuzzy inference: no rule fires for inputs ({e!r}, {de!r}); they must be finite")
        if self.method == "weighted_average":
            total = sum(act)
            return tuple(sum(w * c for w, c in zip(act, peaks)) / total for peaks in self._peaks)
        rows = [k for k, w in enumerate(act) if w > 0.0]
        a = np.array([act[k] for k in rows])[:, None]
        out = []
        for y, mu in zip(self._grids, self._mus):
            agg = np.minimum(a, mu[rows]).max(axis=0)
            out.append(float(agg @ y) / float(agg.sum()))
        return tuple(out)

    def evaluate(self, e: Any, de: Any) -> np.ndarray:
        """Vectorised :meth:`infer`: outputs of shape ``broadcast(e, de).shape + (n_outputs,)``."""
        e, de = np.broadcast_arrays(np.asarray(e, dtype=float), np.asarray(de, dtype=float))
        shape = e.shape
        me = self.error_sets(e.ravel())       # (n, 5) error sets
        md = self.change_sets(de.ravel())     # (n, 5) change sets
        if self.method == "mamdani":
            w = np.minimum(md[:, :, None], me[:, None, :])    # (n, change, error)
            act = np.stack([w[:, m].max(axis=1) for m in self._masks], axis=1)
        else:
            w = md[:, :, None] * me[:, None, :]
            act = np.stack([w[:, m].sum(axis=1) for m in self._masks], axis=1)
        outs = []
        for fam_i, (y, mu) in enumerate(zip(self._grids, self._mus)):
            if self.method == "mamdani":
                agg = np.minimum(act[:, :, None], mu[None, :, :]).max(axis=1)   # (n, resolution)
                outs.append(agg @ y / agg.sum(axis=1))
            else:
                outs.append(act @ np.asarray(self._peaks[fam_i]) / act.sum(axis=1))
        return np.stack(outs, axis=-1).reshape(shape + (len(self.outputs),))


def gain_map(k_prime: Any, k_min: float, k_max: float) -> Any:
    """Eq. (12): ``K = (K_max - K_min) K' + K_min``."""
    return (k_max - k_min) * k_prime + k_min


def fptc_inference(method: str = "mamdani", resolution: int = 101) -> FuzzyInference:
    """Table 1 rules with Table 2 sets; one output, K'_p = K'_i (same rules, same sets)."""
    return FuzzyInference(TABLE2_ERROR, TABLE2_CHANGE, TABLE1, (TABLE2_GAIN,), method, resolution)


def fftc_inference(method: str = "mamdani", resolution: int = 101) -> FuzzyInference:
    """Table 3 rules with Table 4 sets; outputs (K'_ph = K'_ih = K'_dh = K'_ie = K'_de, K'_pe)."""
    return FuzzyInference(TABLE4_ERROR, TABLE4_CHANGE, TABLE3, (TABLE4_GAIN, TABLE4_GAIN_PE), method, resolution)


# ----------------------------------------------------------------------------------------------
# Parameters

FUZZY_SPECS: tuple[Spec, ...] = (
    Spec("fuzzy.inference", "-",
         "inference/defuzzification (the paper is silent): mamdani = min/max/centroid, MATLAB's default; "
         "weighted_average = product with weighted average of the consequent peaks", kind=str,
         choices=METHODS, default="mamdani"),
    Spec("fuzzy.resolution", "-", "points of the output universe for the Mamdani centroid (MATLAB: 101)",
         low=3, high=10001, kind=int, default=101),
)

FPTC_SPECS: tuple[Spec, ...] = (
    Spec("fptc.enable", "-", "fuzzy position tracking controller on (Sec. 3.2.2)", kind=bool, default=True),
    non_negative("fptc.ha.kp_min", "A/m", "HA K_p range, low end (Sec. 3.2.2; SI, like the PID baseline)",
                 default=0.82),
    non_negative("fptc.ha.kp_max", "A/m", "HA K_p range, high end", default=0.88),
    non_negative("fptc.ha.ki_min", "A/(m*s)", "HA K_i range, low end", default=5.20),
    non_negative("fptc.ha.ki_max", "A/(m*s)", "HA K_i range, high end", default=5.50),
    non_negative("fptc.eha.kp_min", "V/m", "EHA K_p range, low end", default=8950.0),
    non_negative("fptc.eha.kp_max", "V/m", "EHA K_p range, high end", default=9050.0),
    non_negative("fptc.eha.ki_min", "V/(m*s)", "EHA K_i range, low end", default=21900.0),
    non_negative("fptc.eha.ki_max", "V/(m*s)", "EHA K_i range, high end", default=22100.0),
    positive("fptc.error_scale", "1/m",
             "D_p1: position error into the Table 2 universe [-15, 15]; 1000 = millimetres (half the 30 mm "
             "design step spans the universe)", default=1000.0),
    positive("fptc.rate_scale", "s/m",
             "D_p2: change of position error into the Table 2 universe [-75, 75]; 1000 = mm/s", default=1000.0),
)

FFTC_SPECS: tuple[Spec, ...] = (
    Spec("fftc.enable", "-", "fuzzy force tracking controller on (Sec. 3.3)", kind=bool, default=True),
    non_negative("fftc.ha.kp_min", "A", "K_ph range, low end, per unit of D_f1 e_f (Sec. 3.3)", default=4.7e-6),
    non_negative("fftc.ha.kp_max", "A", "K_ph range, high end", default=4.9e-6),
    non_negative("fftc.ha.ki_min", "A/s", "K_ih range, low end, per unit of D_f1 e_f", default=1.18e-6),
    non_negative("fftc.ha.ki_max", "A/s", "K_ih range, high end", default=1.2e-6),
    non_negative("fftc.ha.kd_min", "A", "K_dh range, low end, per unit of D_f2 de_f", default=1.9e-7),
    non_negative("fftc.ha.kd_max", "A", "K_dh range, high end", default=2.1e-7),
    non_negative("fftc.eha.kp_min", "V", "K_pe range, low end, per unit of D_f1 e_f", default=0.097),
    non_negative("fftc.eha.kp_max", "V", "K_pe range, high end", default=0.099),
    non_negative("fftc.eha.ki_min", "V/s", "K_ie range, low end", default=1.98e-6),
    non_negative("fftc.eha.ki_max", "V/s", "K_ie range, high end", default=2.0e-6),
    non_negative("fftc.eha.kd_min", "V", "K_de range, low end, per unit of D_f2 de_f", default=8.98e-3),
    non_negative("fftc.eha.kd_max", "V", "K_de range, high end", default=9.0e-3),
    positive("fftc.error_scale", "1/N",
             "D_f1: the FFTC (rule base and PID) works on D_f1 e_f. 0.01 = e_f/K in micrometres of relative "
             "rod displacement at K = 1e8 N/m: Table 4's universe core +-10 is +-1 kN, its shoulders +-10 kN. "
             "Literal SI (1) limit-cycles at the saturation for K >= 1e6 N/m; with 0.01 the force-fighting mode "
             "sits at 2.4 Hz (zeta 0.77) and D_f1 may grow 30x before instability (docs/controller.md)",
             default=0.01),
    positive("fftc.rate_scale", "s/N",
             "D_f2: the FFTC works on D_f2 de_f; 0.01 = micrometres per second of relative rod velocity at "
             "K = 1e8 N/m, the same reading as D_f1. The derivative channel sets the stability margin: unstable "
             "above about 0.035 (gain margin 3.5, 11 dB)", default=0.01),
    positive("fftc.ha_filter.frequency", "Hz", "cut-off of the Eq. 13 low-pass filter on I_s3 (Sec. 3.3: 20 Hz)",
             default=20.0, high=1e4),
    positive("fftc.eha_filter.frequency", "Hz", "cut-off of the Eq. 13 low-pass filter on U_e3 (Sec. 3.3: 79 Hz)",
             default=79.0, high=1e4),
    positive("fftc.filter.damping", "-", "damping factor of both Eq. 13 filters (0.707: Butterworth, the cut-off "
             "is the -3 dB frequency)", default=0.70710678),
    Spec("fftc.filter.gain", "-", "pass-band gain K_f of the Eq. 13 filters (the paper: 1)", low=0.0, high=10.0,
         default=1.0),
)


def _ranges(p: Mapping[str, Any], prefix: str, names: Sequence[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for n in names:
        lo, hi = p[f"{prefix}.{n}_min"], p[f"{prefix}.{n}_max"]
        if lo > hi:
            raise ValueError(f"sync_controller: {prefix}.{n}_min = {lo} exceeds {prefix}.{n}_max = {hi}")
        out[n] = (lo, hi)
    return out


# ----------------------------------------------------------------------------------------------
# Controllers


class FuzzyPI:
    """FPTC of one actuator (Fig. 9): PI whose gains the Table 1/2 rule base schedules by Eq. (12).

    ``u = K_p e + I`` with ``dI/dt = K_i e`` (the integral of ``K_i e``, so a
    change of ``K_i`` does not step the output), ``K_z = (K_z,max - K_z,min)
    K'(D_p1 e, D_p2 de) + K_z,min``. The integral is frozen while the actuator
    is saturated and the increment would push further (conditional
    integration, like :class:`sync_controller.control.PID`).
    """

    def __init__(self, inference: FuzzyInference, kp_range: tuple[float, float], ki_range: tuple[float, float],
                 error_scale: float, rate_scale: float, dt: float):
        self.inference = inference
        self.kp_range, self.ki_range = kp_range, ki_range
        self.error_scale, self.rate_scale, self.dt = error_scale, rate_scale, dt
        self.integral = 0.0

    def gains(self, error: float, rate: float) -> tuple[float, float]:
        """``(K_p, K_i)`` for position error ``error`` [m] and its rate ``rate`` [m/s]."""
        k = self.inference.infer(self.error_scale * error, self.rate_scale * rate)[0]
        return gain_map(k, *self.kp_range), gain_map(k, *self.ki_range)

    def output(self, error: float, rate: float) -> tuple[float, float, float]:
        """``(u, K_p, K_i)`` without changing the state."""
        kp, ki = self.gains(error, rate)
        return kp * error + self.integral, kp, ki

    def update(self, error: float, ki: float, saturated_sign: int = 0) -> None:
        """Advance the integral after the command was applied; ``saturated_sign``: sign of the clipping."""
        inc = ki * error * self.dt
        if saturated_sign == 0 or saturated_sign * inc < 0.0:
            self.integral += inc

    def reset(self) -> None:
        self.integral = 0.0

    def align(self, error: float, kp: float, target: float) -> None:
        """Choose the integral so the output for ``error`` with gain ``kp`` equals ``target``."""
        self.integral = target - kp * error


@dataclass(frozen=True)
class FFTCOutput:
    """One FFTC evaluation (before the Eq. 13 filters)."""

    ha: float    # unfiltered I_s3 [A]
    eha: float   # unfiltered U_e3 [V]
    e: float     # D_f1 e_f
    de: float    # D_f2 de_f
    kih: float
    kie: float


class FuzzyForceController:
    """FFTC (Fig. 10): fuzzy-scheduled PID on the force fighting, opposite signs on the two actuators.

    With ``E = D_f1 e_f``, ``dE = D_f2 de_f`` (``e_f = F_h - F_e``)::

        I_s3 = LP_h[ -(K_ph E + int K_ih E dt + K_dh dE) ]
        U_e3 = LP_e[ +(K_pe E + int K_ie E dt + K_de dE) ]

    so a positive ``e_f`` (HA pushing more) retracts the HA and advances the
    EHA. ``LP_h``, ``LP_e`` are the Eq. (13) filters. ``de_f`` is the backward
    difference of the measured ``e_f``; the Eq. (13) filters are its noise
    filter. Each integral has conditional anti-windup on its own actuator's
    saturation.
    """

    def __init__(self, inference: FuzzyInference, ha_ranges: Mapping[str, tuple[float, float]],
                 eha_ranges: Mapping[str, tuple[float, float]], error_scale: float, rate_scale: float, dt: float,
                 ha_filter: SecondOrderFilter, eha_filter: SecondOrderFilter):
        self.inference = inference
        self.ha_ranges, self.eha_ranges = dict(ha_ranges), dict(eha_ranges)
        self.error_scale, self.rate_scale, self.dt = error_scale, rate_scale, dt
        self.ha_filter, self.eha_filter = ha_filter, eha_filter
        self.ha_integral = 0.0
        self.eha_integral = 0.0
        self.last_error: float | None = None

    def gains(self, e: float, de: float) -> dict[str, float]:
        """The six PID gains for scaled inputs ``(e, de)`` (Eq. 12)."""
        k, kpe = self.inference.infer(e, de)
        h, x = self.ha_ranges, self.eha_ranges
        return {"kph": gain_map(k, *h["kp"]), "kih": gain_map(k, *h["ki"]), "kdh": gain_map(k, *h["kd"]),
                "kpe": gain_map(kpe, *x["kp"]), "kie": gain_map(k, *x["ki"]), "kde": gain_map(k, *x["kd"])}

    def evaluate(self, force_fighting: float) -> FFTCOutput:
        """Unfiltered outputs for the measured ``e_f`` [N] (no state change)."""
        rate = 0.0 if self.last_error is None else (force_fighting - self.last_error) / self.dt
        e, de = self.error_scale * force_fighting, self.rate_scale * rate
        g = self.gains(e, de)
        ha = -(g["kph"] * e + g["kdh"] * de) + self.ha_integral
        eha = g["kpe"] * e + g["kde"] * de + self.eha_integral
        return FFTCOutput(ha, eha, e, de, g["kih"], g["kie"])

    def filter(self, out: FFTCOutput) -> tuple[float, float]:
        """Filtered ``(I_s3, U_e3)`` at this sample; advances the Eq. (13) filters."""
        return self.ha_filter.step(out.ha), self.eha_filter.step(out.eha)

    def update(self, force_fighting: float, out: FFTCOutput, ha_sign: int = 0, eha_sign: int = 0) -> None:
        """Advance the integrals (conditional anti-windup) and remember ``e_f`` for the derivative."""
        inc_h = -out.kih * out.e * self.dt
        inc_e = out.kie * out.e * self.dt
        if ha_sign == 0 or ha_sign * inc_h < 0.0:
            self.ha_integral += inc_h
        if eha_sign == 0 or eha_sign * inc_e < 0.0:
            self.eha_integral += inc_e
        self.last_error = force_fighting

    def reset(self, force_fighting: float | None = None) -> None:
        """Zero the integrals and the filters; ``force_fighting`` seeds the derivative (None: none yet)."""
        self.ha_integral = self.eha_integral = 0.0
        self.ha_filter.reset()
        self.eha_filter.reset()
        self.last_error = force_fighting


def build_fptc(p: Mapping[str, Any], actuator: str, dt: float, inference: FuzzyInference) -> FuzzyPI:
    """FPTC for ``actuator`` ("ha" or "eha") from validated :data:`FPTC_SPECS` values."""
    r = _ranges(p, f"fptc.{actuator}", ("kp", "ki"))
    return FuzzyPI(inference, r["kp"], r["ki"], p["fptc.error_scale"], p["fptc.rate_scale"], dt)


def build_fftc(p: Mapping[str, Any], dt: float, inference: FuzzyInference) -> FuzzyForceController:
    """FFTC from validated :data:`FFTC_SPECS` values."""
    zeta, gain = p["fftc.filter.damping"], p["fftc.filter.gain"]
    lp_h = SecondOrderFilter(2.0 * math.pi * p["fftc.ha_filter.frequency"], zeta, dt, gain)
    lp_e = SecondOrderFilter(2.0 * math.pi * p["fftc.eha_filter.frequency"], zeta, dt, gain)
    return FuzzyForceController(inference, _ranges(p, "fftc.ha", ("kp", "ki", "kd")),
                                _ranges(p, "fftc.eha", ("kp", "ki", "kd")), p["fftc.error_scale"],
                                p["fftc.rate_scale"], dt, lp_h, lp_e)


def validated(values: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validate the fuzzy, FPTC and FFTC parameters (defaults filled in)."""
    return validate(FUZZY_SPECS + FPTC_SPECS + FFTC_SPECS, values or {}, "sync_controller")
