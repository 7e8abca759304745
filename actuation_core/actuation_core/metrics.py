"""Force-fighting and tracking metrics of one run, on plain arrays (NumPy only, no ROS).

Used by ``bags analyze`` (arrays read from a bag) and by the monolithic reference
run (arrays straight from the simulation), so both report the same numbers.

The paper (Section 4, Tables 6 and 7) compares the force fighting
``e_f = F_h - F_e`` "without load" (the first second, before the air load is
applied: the peak magnitude, 8350 N for PID) and "with load" (the value of
largest magnitude once the load acts, e.g. -6800 N). :func:`run_metrics`
computes those and the companions used in the comparison tables:

========================== =====================================================================
key                        meaning
========================== =====================================================================
load_onset                 first time with ``|F_L| > load_threshold`` [s] (None: no load)
load_end                   last time with ``|F_L| > load_threshold`` [s]
ef_peak_before_load        max ``|e_f|`` for ``t < load_onset`` (whole run if no load) [N]
ef_extremum_under_load     signed ``e_f`` of largest magnitude over the samples with ``|F_L| > load_threshold``
                           (the load acts) [N]
ef_rms_under_load          RMS of ``e_f`` over the same samples [N]
ef_rms                     RMS of ``e_f`` over the whole run [N]
ef_extremum                signed ``e_f`` of largest magnitude over the whole run [N]
demand_error_max / _rms    max ``|X_r - x_d|`` and its RMS [m] (demand held as a zero-order hold)
reference_error_max / _rms max ``|X_tr - x_d|`` and its RMS [m]
settling_time              time from the last demand change until ``x_d`` stays within
                           ``band * |final demand|`` of the final demand to the end [s]
settling_time_before_load  the same, but "stays" only up to ``load_onset`` [s]
dp_max / dp_rms            max ``|P_h - P_e|`` and its RMS [Pa] (P_e interpolated onto HA times)
========================== =====================================================================

A value that cannot be computed (empty window, no demand, never settles) is ``None``.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "peak_abs", "extremum", "rms", "zoh", "load_window", "settling_time", "run_metrics",
    "reduction", "reductions", "METRIC_KEYS", "LABELS",
]

#: metrics compared between runs (reduction in per cent), in table order
METRIC_KEYS: tuple[str, ...] = (
    "ef_peak_before_load", "ef_extremum_under_load", "ef_rms_under_load", "ef_rms",
    "demand_error_max", "demand_error_rms", "reference_error_max", "reference_error_rms",
    "settling_time", "settling_time_before_load", "dp_max", "dp_rms",
)

#: column titles and units for tables: key -> (title, unit, scale to display unit)
LABELS: dict[str, tuple[str, str, float]] = {
    "ef_peak_before_load": ("peak |e_f| before load", "N", 1.0),
    "ef_extremum_under_load": ("e_f extremum under load", "N", 1.0),
    "ef_rms_under_load": ("RMS e_f under load", "N", 1.0),
    "ef_rms": ("RMS e_f overall", "N", 1.0),
    "demand_error_max": ("max |X_r - x_d|", "mm", 1e3),
    "demand_error_rms": ("RMS X_r - x_d", "mm", 1e3),
    "reference_error_max": ("max |X_tr - x_d|", "mm", 1e3),
    "reference_error_rms": ("RMS X_tr - x_d", "mm", 1e3),
    "settling_time": ("settling time (2 %)", "s", 1.0),
    "settling_time_before_load": ("settling time before load", "s", 1.0),
    "dp_max": ("max |P_h - P_e|", "MPa", 1e-6),
    "dp_rms": ("RMS P_h - P_e", "MPa", 1e-6),
}


def _arr(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=float).ravel()


def peak_abs(x: Any) -> float | None:
    """max |x| (None for an empty array)."""
    a = _arr(x)
    return float(np.max(np.abs(a))) if a.size else None


def extremum(x: Any) -> float | None:
    """The signed value of largest magnitude (first one on ties; None for an empty array)."""
    a = _arr(x)
    return float(a[int(np.argmax(np.abs(a)))]) if a.size else None


def rms(x: Any) -> float | None:
    """Root mean square (None for an empty array)."""
    a = _arr(x)
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def zoh(t_src: Any, v_src: Any, t_dst: Any) -> np.ndarray:
    """Zero-order hold of samples (t_src, v_src) at times t_dst: the latest sample with t <= t_dst.

    Times before the first sample take the first value. ``t_src`` must be non-decreasing.
    """
    ts, vs, td = _arr(t_src), _arr(v_src), _arr(t_dst)
    if ts.size == 0:
        return np.full(td.shape, np.nan)
    idx = np.searchsorted(ts, td, side="right") - 1
    return vs[np.clip(idx, 0, ts.size - 1)]


def load_window(t: Any, load: Any, threshold: float = 1e-6) -> tuple[float | None, float | None]:
    """(first, last) time with ``|load| > threshold``; (None, None) if the load never acts."""
    ta, la = _arr(t), _arr(load)
    on = np.flatnonzero(np.abs(la) > threshold)
    if on.size == 0:
        return None, None
    return float(ta[on[0]]), float(ta[on[-1]])


def settling_time(t: Any, y: Any, target: float, *, band: float = 0.02, t_from: float | None = None,
                  t_until: float | None = None) -> float | None:
    """Time from ``t_from`` (default t[0]) until ``y`` stays within ``band*|target|`` of ``target``.

    "Stays" is checked up to ``t_until`` (default: the end). Returns 0 if ``y`` is within the band
    from ``t_from`` on, None if it is not within the band at the last checked sample or the band
    is zero (target 0).
    """
    ta, ya = _arr(t), _arr(y)
    if ta.size == 0 or not math.isfinite(target) or target == 0.0:
        return None
    t0 = ta[0] if t_from is None else t_from
    sel = ta >= t0
    if t_until is not None:
        sel &= ta < t_until
    ts, ys = ta[sel], ya[sel]
    if ts.size == 0:
        return None
    outside = np.abs(ys - target) > band * abs(target)
    if outside[-1]:
        return None
    out_idx = np.flatnonzero(outside)
    if out_idx.size == 0:
        return 0.0
    # first sample after the last excursion
    return float(ts[out_idx[-1] + 1] - t0)


def run_metrics(
    *,
    t: Sequence[float],
    force_fighting: Sequence[float],
    load: Sequence[float],
    position: Sequence[float],
    t_controller: Sequence[float] | None = None,
    demand: Sequence[float] | None = None,
    reference_position: Sequence[float] | None = None,
    t_ha: Sequence[float] | None = None,
    ha_load_pressure: Sequence[float] | None = None,
    t_eha: Sequence[float] | None = None,
    eha_load_pressure: Sequence[float] | None = None,
    load_threshold: float = 1e-6,
    band: float = 0.02,
) -> dict[str, Any]:
    """All metrics of one run (see the module doc).

    ``t``, ``force_fighting``, ``load`` and ``position`` are the surface samples (/surface/state);
    ``t_controller``/``demand``/``reference_position`` the controller samples (/controller/state),
    held between samples; ``t_ha``/``ha_load_pressure`` and ``t_eha``/``eha_load_pressure`` the
    actuator states. Times in s, SI units.
    """
    ts, ef, fl, xd = _arr(t), _arr(force_fighting), _arr(load), _arr(position)
    if not (ts.size == ef.size == fl.size == xd.size):
        raise ValueError("t, force_fighting, load and position must have the same length")
    order = np.argsort(ts, kind="stable")
    ts, ef, fl, xd = ts[order], ef[order], fl[order], xd[order]
    out: dict[str, Any] = {"samples": int(ts.size),
                           "t_start": float(ts[0]) if ts.size else None,
                           "t_end": float(ts[-1]) if ts.size else None}

    onset, end = load_window(ts, fl, load_threshold)
    out["load_onset"], out["load_end"] = onset, end
    before = ts < onset if onset is not None else np.ones(ts.shape, bool)
    # "while the load acts": the samples whose step had a load (the transient after a square
    # load is released happens with the load gone and belongs to no "with load" value)
    under = np.abs(fl) > load_threshold
    out["ef_peak_before_load"] = peak_abs(ef[before])
    out["ef_extremum_before_load"] = extremum(ef[before])
    out["ef_extremum_under_load"] = extremum(ef[under])
    out["ef_rms_under_load"] = rms(ef[under])
    out["ef_rms"] = rms(ef)
    out["ef_extremum"] = extremum(ef)
    out["load_peak"] = peak_abs(fl)

    for key in ("demand_error_max", "demand_error_rms", "reference_error_max", "reference_error_rms",
                "settling_time", "settling_time_before_load", "final_demand"):
        out[key] = None
    if t_controller is not None and demand is not None and len(t_controller):
        tc, dm = _arr(t_controller), _arr(demand)
        co = np.argsort(tc, kind="stable")
        tc, dm = tc[co], dm[co]
        d_at = zoh(tc, dm, ts)
        err = d_at - xd
        out["demand_error_max"], out["demand_error_rms"] = peak_abs(err), rms(err)
        final = float(dm[-1])
        out["final_demand"] = final
        changes = np.flatnonzero(np.diff(dm) != 0)
        t_step = float(tc[changes[-1] + 1]) if changes.size else float(tc[0])
        t_step = max(t_step, float(ts[0])) if ts.size else t_step
        out["settling_time"] = settling_time(ts, xd, final, band=band, t_from=t_step)
        if onset is not None:
            out["settling_time_before_load"] = settling_time(ts, xd, final, band=band, t_from=t_step, t_until=onset)
        else:
            out["settling_time_before_load"] = out["settling_time"]
        if reference_position is not None:
            rp = _arr(reference_position)[co]
            rerr = zoh(tc, rp, ts) - xd
            out["reference_error_max"], out["reference_error_rms"] = peak_abs(rerr), rms(rerr)

    out["dp_max"] = out["dp_rms"] = None
    if t_ha is not None and t_eha is not None and ha_load_pressure is not None and eha_load_pressure is not None:
        th, ph = _arr(t_ha), _arr(ha_load_pressure)
        te, pe = _arr(t_eha), _arr(eha_load_pressure)
        if th.size and te.size:
            ho, eo = np.argsort(th, kind="stable"), np.argsort(te, kind="stable")
            th, ph, te, pe = th[ho], ph[ho], te[eo], pe[eo]
            # compare where both exist
            sel = (th >= te[0]) & (th <= te[-1])
            dp = ph[sel] - np.interp(th[sel], te, pe)
            out["dp_max"], out["dp_rms"] = peak_abs(dp), rms(dp)
    return out


def reduction(base: float | None, other: float | None) -> float | None:
    """Reduction of ``|other|`` relative to ``|base|`` in per cent: ``100 (1 - |other|/|base|)``."""
    if base is None or other is None or base == 0 or not math.isfinite(base) or not math.isfinite(other):
        return None
    return 100.0 * (1.0 - abs(other) / abs(base))


def reductions(base: Mapping[str, Any], other: Mapping[str, Any],
               keys: Sequence[str] = METRIC_KEYS) -> dict[str, float | None]:
    """:func:`reduction` for every key of ``keys``."""
    return {k: reduction(base.get(k), other.get(k)) for k in keys}
