"""Force-fighting metrics on hand-made arrays with known answers (no ROS)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from actuation_core.metrics import (
    METRIC_KEYS, extremum, load_window, peak_abs, reduction, reductions, rms, run_metrics, settling_time, zoh,
)


def test_basic_statistics():
    assert peak_abs([1.0, -5.0, 3.0]) == 5.0
    assert extremum([1.0, -5.0, 3.0]) == -5.0
    assert extremum([2.0, -2.0]) == 2.0  # first of equal magnitudes
    assert rms([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert rms(np.full(10, -7.0)) == pytest.approx(7.0)
    assert peak_abs([]) is None and extremum([]) is None and rms([]) is None


def test_zero_order_hold():
    ts, vs = [0.0, 1.0, 2.0], [10.0, 20.0, 30.0]
    np.testing.assert_array_equal(zoh(ts, vs, [-1.0, 0.0, 0.5, 1.0, 1.999, 2.0, 9.0]),
                                  [10, 10, 10, 20, 20, 30, 30])
    assert np.isnan(zoh([], [], [1.0])).all()


def test_load_window():
    t = np.arange(0, 6, 0.5)
    load = np.where((t >= 1.0) & (t < 5.0), 15e3, 0.0)
    assert load_window(t, load) == (1.0, 4.5)
    assert load_window(t, np.zeros_like(t)) == (None, None)
    assert load_window(t, np.full_like(t, 1e-9)) == (None, None)  # below the threshold


def test_settling_time_first_order():
    t = np.arange(0, 2.0001, 1e-4)
    y = 0.03 * (1 - np.exp(-t / 0.1))
    # enters the 2 % band for good when exp(-t/0.1) <= 0.02: t = 0.1 ln 50
    assert settling_time(t, y, 0.03) == pytest.approx(0.1 * math.log(50), abs=2e-4)
    assert settling_time(t, np.full_like(t, 0.03), 0.03) == 0.0
    assert settling_time(t, np.zeros_like(t), 0.03) is None  # never settles
    assert settling_time(t, y, 0.0) is None  # no band around zero
    # an excursion after settling counts, unless it is after t_until
    y2 = y.copy()
    y2[t > 1.5] = 0.0
    assert settling_time(t, y2, 0.03) is None
    assert settling_time(t, y2, 0.03, t_until=1.5) == pytest.approx(0.1 * math.log(50), abs=2e-4)
    assert settling_time(t, y, 0.03, t_from=0.5) == 0.0


def _square_run():
    """Paper-like run: step demand 30 mm at 0, square load from 1 s, known e_f and pressures."""
    dt = 1e-3
    t = np.round(np.arange(0, 5 + dt / 2, dt), 9)
    load = np.where((t >= 1.0) & (t < 4.0) & (np.floor(t - 1.0) % 2 == 0), 15e3, 0.0)  # on 1-2 s, 3-4 s
    ef = np.where(t < 1.0, 8350.0 * np.exp(-t / 0.05), -6800.0 * np.exp(-(t - 1.0) / 0.05))
    xd = 0.03 * (1 - np.exp(-t / 0.1))
    demand = np.full_like(t, 0.03)
    reference = 0.03 * (1 - np.exp(-t / 0.08))
    ph = 2e6 + 0 * t
    te = t + dt / 2  # EHA on a shifted grid: interpolated onto the HA times
    pe = 1.5e6 + 0 * te
    return dict(t=t, force_fighting=ef, load=load, position=xd, t_controller=t, demand=demand,
                reference_position=reference, t_ha=t, ha_load_pressure=ph, t_eha=te, eha_load_pressure=pe)


def test_run_metrics_known_answers():
    r = _square_run()
    m = run_metrics(**r)
    assert m["load_onset"] == pytest.approx(1.0)
    assert m["load_end"] == pytest.approx(3.999)
    assert m["ef_peak_before_load"] == pytest.approx(8350.0)
    assert m["ef_extremum_under_load"] == pytest.approx(-6800.0)
    # the transient when the load is released (load back to 0) is not "under load"
    r2 = dict(r, force_fighting=np.where((r["t"] >= 2.0) & (r["t"] < 2.01), 7000.0, r["force_fighting"]))
    assert run_metrics(**r2)["ef_extremum_under_load"] == pytest.approx(-6800.0)
    assert run_metrics(**r2)["ef_extremum"] == pytest.approx(8350.0)
    under = r["load"] > 0  # while the load acts: 1-2 s and 3-4 s
    assert m["ef_rms_under_load"] == pytest.approx(np.sqrt(np.mean(r["force_fighting"][under] ** 2)))
    assert m["ef_rms"] == pytest.approx(np.sqrt(np.mean(r["force_fighting"] ** 2)))
    assert m["demand_error_max"] == pytest.approx(0.03)  # at t = 0
    assert m["demand_error_rms"] == pytest.approx(np.sqrt(np.mean((0.03 - r["position"]) ** 2)))
    ref_err = r["reference_position"] - r["position"]
    assert m["reference_error_max"] == pytest.approx(np.max(np.abs(ref_err)))
    assert m["settling_time"] == pytest.approx(0.1 * math.log(50), abs=1.5e-3)
    assert m["settling_time_before_load"] == pytest.approx(m["settling_time"])
    assert m["dp_max"] == pytest.approx(0.5e6) and m["dp_rms"] == pytest.approx(0.5e6)
    assert m["final_demand"] == 0.03


def test_run_metrics_without_load_and_controller():
    t = np.arange(0, 1, 0.01)
    ef = np.sin(2 * np.pi * t) * 100
    m = run_metrics(t=t, force_fighting=ef, load=np.zeros_like(t), position=np.zeros_like(t))
    assert m["load_onset"] is None
    assert m["ef_peak_before_load"] == pytest.approx(np.max(np.abs(ef)))
    assert m["ef_extremum_under_load"] is None and m["ef_rms_under_load"] is None
    assert m["demand_error_max"] is None and m["dp_max"] is None and m["settling_time"] is None


def test_run_metrics_rejects_ragged_input():
    with pytest.raises(ValueError):
        run_metrics(t=[0, 1], force_fighting=[0], load=[0, 0], position=[0, 0])


def test_unsorted_input_is_sorted_by_time():
    r = _square_run()
    perm = np.random.default_rng(1).permutation(r["t"].size)
    shuffled = dict(r, t=r["t"][perm], force_fighting=r["force_fighting"][perm], load=r["load"][perm],
                    position=r["position"][perm])
    a, b = run_metrics(**r), run_metrics(**shuffled)
    for k in METRIC_KEYS:
        assert a[k] == pytest.approx(b[k]), k


def test_reduction_matches_the_paper():
    # Table 6: with load PID -6800 N, integrated fuzzy -1400 N: "reduced 79.4 %"
    assert reduction(-6800.0, -1400.0) == pytest.approx(79.4, abs=0.05)
    assert reduction(8350.0, 0.0) == 100.0
    assert reduction(100.0, 150.0) == pytest.approx(-50.0)
    assert reduction(0.0, 5.0) is None and reduction(None, 1.0) is None and reduction(1.0, None) is None
    red = reductions({"ef_rms": 10.0, "dp_max": 4.0}, {"ef_rms": 5.0, "dp_max": 1.0}, keys=("ef_rms", "dp_max"))
    assert red == {"ef_rms": 50.0, "dp_max": 75.0}
