"""Fuzzy parts of the integrated controller: membership functions (Eq. 11, Tables 2 and 4), rule
tables (Tables 1 and 3), inference, Eq. (12), and a cross-check against scikit-fuzzy and simpful."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sync_controller.fuzzy import (
    INPUT_LABELS, OUTPUT_LABELS, TABLE1, TABLE2_CHANGE, TABLE2_ERROR, TABLE2_GAIN, TABLE3, TABLE4_CHANGE,
    TABLE4_ERROR, TABLE4_GAIN, TABLE4_GAIN_PE, FuzzyInference, FuzzyPI, TriangularSets, fftc_inference,
    fptc_inference, gain_map, validated, build_fftc, build_fptc,
)

# The tables as printed in the paper, transcribed a second time (a_r, b_r, c_r rows per set).
PAPER_TABLE2 = {
    "e_p": ((-15, -10, -5, 0, 5), (-10, -5, 0, 5, 10), (-5, 0, 5, 10, 15)),
    "de_p": ((-75, -50, -25, 0, 25), (-50, -25, 0, 25, 50), (-25, 0, 25, 50, 75)),
    "K'": ((0.1, 0.15, 0.30, 0.5, 0.7), (0.15, 0.3, 0.5, 0.7, 1), (0.3, 0.5, 0.7, 1, 1.15)),
}
PAPER_TABLE4 = {
    "e_f": ((-100, -10, -5, 0, 5), (-10, -5, 0, 5, 10), (-5, 0, 5, 10, 100)),
    "de_f": ((-100, -8, 4, 0, 4), (-8, -4, 0, 4, 8), (-4, 0, 4, 8, 100)),  # as printed: ZE a_r = 4
    "K'": ((0.1, 0.15, 0.3, 0.5, 0.7), (0.15, 0.3, 0.5, 0.7, 1), (0.3, 0.5, 0.7, 1, 1.15)),
    "K'_pe": ((0.87, 0.90, 0.92, 0.95, 0.97), (0.90, 0.92, 0.95, 0.97, 1), (0.92, 0.95, 0.97, 1, 1.15)),
}
# rows: change of error NB..PB; columns: error NB..PB
PAPER_TABLE1 = ["S S MS MS M", "S MS MS M MB", "MS MS M MB MB", "MS M MB MB B", "M MB MB B B"]
PAPER_TABLE3 = ["M MB B B B", "MS M MB MB B", "S MS M MB B", "S MS MS M MB", "S S S MS M"]

FAMILIES = {
    "table2 e_p": (TABLE2_ERROR, PAPER_TABLE2["e_p"]),
    "table2 de_p": (TABLE2_CHANGE, PAPER_TABLE2["de_p"]),
    "table2 K'": (TABLE2_GAIN, PAPER_TABLE2["K'"]),
    "table4 e_f": (TABLE4_ERROR, PAPER_TABLE4["e_f"]),
    "table4 de_f": (TABLE4_CHANGE, PAPER_TABLE4["de_f"]),
    "table4 K'": (TABLE4_GAIN, PAPER_TABLE4["K'"]),
    "table4 K'_pe": (TABLE4_GAIN_PE, PAPER_TABLE4["K'_pe"]),
}


# ---------------------------------------------------------------------------------------------
# membership functions


@pytest.mark.parametrize("name", FAMILIES)
def test_breakpoints_as_printed(name):
    sets, printed = FAMILIES[name]
    a, b, c = (np.array(r, dtype=float) for r in printed)
    if name == "table4 de_f":
        assert a[2] == 4.0, "the printed table has a_r = 4 for ZE"
        a[2] = -4.0  # the typo fix
    np.testing.assert_array_equal(sets.a, a)
    np.testing.assert_array_equal(sets.b, b)
    np.testing.assert_array_equal(sets.c, c)


def test_table4_typo_fixed_symmetric_ze():
    assert (TABLE4_CHANGE.a[2], TABLE4_CHANGE.b[2], TABLE4_CHANGE.c[2]) == (-4.0, 0.0, 4.0)
    mu = TABLE4_CHANGE([-4.0, -2.0, 0.0, 2.0, 4.0])[:, 2]
    np.testing.assert_allclose(mu, [0.0, 0.5, 1.0, 0.5, 0.0])


@pytest.mark.parametrize("name", FAMILIES)
def test_memberships_at_breakpoints(name):
    sets, _ = FAMILIES[name]
    n = len(sets)
    for k in range(n):
        a, b, c = sets.a[k], sets.b[k], sets.c[k]
        mu = sets(np.array([a, 0.5 * (a + b), b, 0.5 * (b + c), c]))[:, k]
        left_sh = sets.shoulders and k == 0
        right_sh = sets.shoulders and k == n - 1
        expect = [1.0 if left_sh else 0.0, 1.0 if left_sh else 0.5, 1.0,
                  1.0 if right_sh else 0.5, 1.0 if right_sh else 0.0]
        np.testing.assert_allclose(mu, expect, atol=1e-15, err_msg=f"{name} set {sets.labels[k]}")


@pytest.mark.parametrize("sets", [TABLE2_ERROR, TABLE2_CHANGE, TABLE4_ERROR, TABLE4_CHANGE],
                         ids=["e_p", "de_p", "e_f", "de_f"])
def test_input_shoulders_cover_the_real_line(sets):
    far = np.array([-1e9, sets.a[0] - 1.0, sets.b[0], sets.b[-1], sets.c[-1] + 1.0, 1e9])
    mu = sets(far)
    np.testing.assert_array_equal(mu[:3, 0], 1.0)
    np.testing.assert_array_equal(mu[3:, -1], 1.0)
    # a partition of unity everywhere: every input fires, with total weight 1
    x = np.linspace(sets.a[0] - 50, sets.c[-1] + 50, 20001)
    np.testing.assert_allclose(sets(x).sum(axis=1), 1.0, atol=1e-12)


def test_output_sets_are_plain_triangles():
    for sets in (TABLE2_GAIN, TABLE4_GAIN, TABLE4_GAIN_PE):
        assert not sets.shoulders
        mu = sets(np.array([sets.a[0] - 0.01, sets.c[-1] + 0.01]))
        np.testing.assert_array_equal(mu, 0.0)


@pytest.mark.parametrize("name", FAMILIES)
def test_scalar_and_vectorised_memberships_agree(name):
    sets, _ = FAMILIES[name]
    lo, hi = sets.universe
    x = np.concatenate([np.linspace(lo - 10, hi + 10, 997), sets.a, sets.b, sets.c])
    vec = sets(x)
    for xi, row in zip(x, vec):
        dense = np.zeros(len(sets))
        for i, mu in sets.active(float(xi)):
            dense[i] = mu
        np.testing.assert_allclose(dense, row, atol=1e-15)


def test_triangles_validated():
    with pytest.raises(ValueError, match="a < b < c"):
        TriangularSets([0, 1], [1, 1], [2, 3], ["x", "y"])


# ---------------------------------------------------------------------------------------------
# rule tables


@pytest.mark.parametrize("table, printed", [(TABLE1, PAPER_TABLE1), (TABLE3, PAPER_TABLE3)], ids=["table1", "table3"])
def test_rule_tables_as_printed(table, printed):
    for j, row in enumerate(printed):
        for i, label in enumerate(row.split()):
            assert table.cell(INPUT_LABELS[j], INPUT_LABELS[i]) == label


def _triangle_centroid(sets, k):
    return (sets.a[k] + sets.b[k] + sets.c[k]) / 3.0


@pytest.mark.parametrize("method", ["mamdani", "weighted_average"])
@pytest.mark.parametrize("which", ["fptc", "fftc"])
def test_every_rule_cell(which, method):
    """At the peaks of an error set and a change set exactly one rule fires, with strength 1: the output is
    that cell's consequent (its centroid for Mamdani, its peak for the weighted average)."""
    if which == "fptc":
        inf, printed, outs = fptc_inference(method, 20001), PAPER_TABLE1, (TABLE2_GAIN,)
        e_sets, d_sets = TABLE2_ERROR, TABLE2_CHANGE
    else:
        inf, printed, outs = fftc_inference(method, 20001), PAPER_TABLE3, (TABLE4_GAIN, TABLE4_GAIN_PE)
        e_sets, d_sets = TABLE4_ERROR, TABLE4_CHANGE
    for j, row in enumerate(printed):
        for i, label in enumerate(row.split()):
            k = OUTPUT_LABELS.index(label)
            got = inf.infer(e_sets.b[i], d_sets.b[j])
            for fam, value in zip(outs, got):
                want = _triangle_centroid(fam, k) if method == "mamdani" else fam.b[k]
                assert value == pytest.approx(want, abs=1e-6), (which, INPUT_LABELS[j], INPUT_LABELS[i])


def test_centre_of_tables_gives_middle_gains():
    # ZE/ZE -> M = (0.3, 0.5, 0.7): K' = 0.5, the middle of every Eq. 12 range. The default Mamdani
    # centroid sums over 101 points (MATLAB's default), which do not fall on 0.3/0.7: error ~2e-5.
    for method, tol in (("mamdani", 1e-4), ("weighted_average", 1e-12)):
        assert fptc_inference(method).infer(0.0, 0.0)[0] == pytest.approx(0.5, abs=tol)
        k, kpe = fftc_inference(method).infer(0.0, 0.0)
        assert k == pytest.approx(0.5, abs=tol)
        assert kpe == pytest.approx(0.95 if method == "weighted_average" else (0.92 + 0.95 + 0.97) / 3, abs=tol)


@pytest.mark.parametrize("method", ["mamdani", "weighted_average"])
def test_scalar_and_vectorised_inference_agree(method):
    rng = np.random.default_rng(1)
    for inf, (e_hi, d_hi) in ((fptc_inference(method), (20.0, 90.0)), (fftc_inference(method), (120.0, 120.0))):
        e = rng.uniform(-e_hi, e_hi, 300)
        de = rng.uniform(-d_hi, d_hi, 300)
        vec = inf.evaluate(e, de)
        for k in range(e.size):
            np.testing.assert_allclose(inf.infer(e[k], de[k]), vec[k], rtol=0, atol=1e-12)


def test_inference_rejects_non_finite_input():
    with pytest.raises(ValueError, match="no rule fires"):
        fptc_inference().infer(math.nan, 0.0)


def test_unknown_method_rejected():
    with pytest.raises(ValueError, match="mamdani"):
        fptc_inference("sugeno")


# ---------------------------------------------------------------------------------------------
# Eq. (12) and the FPTC / FFTC gains


def test_gain_map_ends():
    assert gain_map(0.0, 0.82, 0.88) == pytest.approx(0.82)
    assert gain_map(1.0, 0.82, 0.88) == pytest.approx(0.88)
    assert gain_map(0.5, 21900.0, 22100.0) == pytest.approx(22000.0)
    np.testing.assert_allclose(gain_map(np.array([0.0, 1.0]), 8950.0, 9050.0), [8950.0, 9050.0])


def test_fptc_gains_stay_in_the_paper_ranges():
    p = validated({})
    inf = fptc_inference()
    ha, eha = build_fptc(p, "ha", 1e-3, inf), build_fptc(p, "eha", 1e-3, inf)
    grid = [(e, de) for e in np.linspace(-0.03, 0.03, 41) for de in np.linspace(-0.2, 0.2, 41)]
    kp_h, ki_h = np.array([ha.gains(e, de) for e, de in grid]).T
    kp_e, ki_e = np.array([eha.gains(e, de) for e, de in grid]).T
    # Mamdani outputs lie between the centroids of S and B: K' in [0.1833, 0.95] (to the 101-point grid)
    lo, hi = (0.1 + 0.15 + 0.3) / 3, (0.7 + 1.0 + 1.15) / 3
    for k, (kmin, kmax) in ((kp_h, (0.82, 0.88)), (ki_h, (5.2, 5.5)), (kp_e, (8950, 9050)), (ki_e, (21900, 22100))):
        assert k.min() == pytest.approx(gain_map(lo, kmin, kmax), rel=1e-5)
        assert k.max() == pytest.approx(gain_map(hi, kmin, kmax), rel=1e-5)
        assert kmin < k.min() < k.max() < kmax
    # large positive error and rate -> B; large negative -> S (Table 1 corners)
    assert ha.gains(0.03, 0.2)[0] == pytest.approx(gain_map(hi, 0.82, 0.88), rel=1e-5)
    assert ha.gains(-0.03, -0.2)[0] == pytest.approx(gain_map(lo, 0.82, 0.88), rel=1e-5)


def test_fftc_gains_in_the_paper_ranges_and_signs():
    p = validated({})
    fftc = build_fftc(p, 1e-3, fftc_inference())
    g = fftc.gains(0.0, 0.0)
    assert g["kph"] == pytest.approx(4.8e-6, rel=1e-5)
    assert g["kih"] == pytest.approx(1.19e-6, rel=1e-5)
    assert g["kdh"] == pytest.approx(2.0e-7, rel=1e-4)
    assert g["kie"] == pytest.approx(1.99e-6, rel=1e-5)
    assert g["kde"] == pytest.approx(8.99e-3, rel=1e-5)
    assert g["kpe"] == pytest.approx(0.097 + 0.002 * (0.92 + 0.95 + 0.97) / 3, rel=1e-5)
    # a positive force fighting (HA pushing more) retracts the HA and advances the EHA
    fftc.reset(0.0)
    out = fftc.evaluate(1000.0)
    assert out.ha < 0.0 < out.eha
    assert out.e == pytest.approx(10.0)  # D_f1 = 0.01 1/N


def test_fuzzy_pi_integrates_ki_e_with_conditional_anti_windup():
    pi = FuzzyPI(fptc_inference(), (0.82, 0.88), (5.2, 5.5), 1000.0, 1000.0, 1e-3)
    u, kp, ki = pi.output(0.0, 0.0)
    assert (u, kp, ki) == pytest.approx((0.0, 0.85, 5.35), rel=1e-5)
    pi.update(0.001, ki)
    assert pi.integral == pytest.approx(ki * 1e-6)
    frozen = pi.integral
    pi.update(0.001, ki, saturated_sign=+1)   # saturated high, error pushes higher: frozen
    assert pi.integral == frozen
    pi.update(-0.001, ki, saturated_sign=+1)  # error pulls back: integrates
    assert pi.integral == pytest.approx(0.0, abs=1e-18)
    kp2, _ = pi.gains(0.002, 0.0)
    pi.align(0.002, kp2, 0.01)
    assert pi.output(0.002, 0.0)[0] == pytest.approx(0.01, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# cross-check against independent implementations (test-only dependencies)


def _random_inputs(e_sets, d_sets, n, rng):
    lo_e, hi_e = e_sets.universe
    lo_d, hi_d = d_sets.universe
    pad_e, pad_d = 0.1 * (hi_e - lo_e), 0.1 * (hi_d - lo_d)
    e = rng.uniform(lo_e - pad_e, hi_e + pad_e, n)
    de = rng.uniform(lo_d - pad_d, hi_d + pad_d, n)
    # also exact breakpoints and the rule-cell peaks
    grid = np.array(list(itertools.product(e_sets.b, d_sets.b)))
    return np.concatenate([e, grid[:, 0]]), np.concatenate([de, grid[:, 1]])


def _skfuzzy_system(e_sets, d_sets, table, out_sets, universe_pad, points):
    skfuzzy = pytest.importorskip("skfuzzy")
    ctrl = pytest.importorskip("skfuzzy.control")
    lo_e, hi_e = e_sets.universe
    lo_d, hi_d = d_sets.universe
    # antecedent grids on which every breakpoint is a grid point (skfuzzy interpolates memberships)
    ue = np.linspace(lo_e - universe_pad[0], hi_e + universe_pad[0], points[0])
    ud = np.linspace(lo_d - universe_pad[1], hi_d + universe_pad[1], points[1])
    e = ctrl.Antecedent(ue, "e")
    de = ctrl.Antecedent(ud, "de")
    for var, sets, u in ((e, e_sets, ue), (de, d_sets, ud)):
        for k, lab in enumerate(INPUT_LABELS):
            a, b, c = sets.a[k], sets.b[k], sets.c[k]
            if k == 0:
                var[lab] = skfuzzy.trapmf(u, [u[0] - 1, u[0] - 1, b, c])
            elif k == len(INPUT_LABELS) - 1:
                var[lab] = skfuzzy.trapmf(u, [a, b, u[-1] + 1, u[-1] + 1])
            else:
                var[lab] = skfuzzy.trimf(u, [a, b, c])
    outs = []
    for n_out, fam in enumerate(out_sets):
        lo, hi = fam.universe
        y = ctrl.Consequent(np.linspace(lo, hi, 2001), f"k{n_out}", defuzzify_method="centroid")
        for k, lab in enumerate(OUTPUT_LABELS):
            y[lab] = skfuzzy.trimf(y.universe, [fam.a[k], fam.b[k], fam.c[k]])
        outs.append(y)
    rules = []
    for j, row in enumerate(table.rows):
        for i, lab in enumerate(row):
            rules.append(ctrl.Rule(e[INPUT_LABELS[i]] & de[INPUT_LABELS[j]], [y[lab] for y in outs]))
    return ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules)), [y.label for y in outs]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
@pytest.mark.parametrize("which", ["fptc", "fftc"])
def test_mamdani_matches_scikit_fuzzy(which):
    """min/max/centroid against scikit-fuzzy's control API on 300 random inputs and the 25 rule peaks.

    Both sides use 2001-point output grids; scikit-fuzzy integrates the piecewise-linear aggregate exactly,
    ours sums it (MATLAB's way), so the remaining difference is the discretisation of the centroid."""
    if which == "fptc":
        e_sets, d_sets, table, outs = TABLE2_ERROR, TABLE2_CHANGE, TABLE1, (TABLE2_GAIN,)
        pad, points = (5.0, 25.0), (4001, 4001)      # steps 0.01 and 0.05
    else:
        e_sets, d_sets, table, outs = TABLE4_ERROR, TABLE4_CHANGE, TABLE3, (TABLE4_GAIN, TABLE4_GAIN_PE)
        pad, points = (20.0, 20.0), (2401, 2401)     # steps 0.1
    sim, labels = _skfuzzy_system(e_sets, d_sets, table, outs, pad, points)
    ours = FuzzyInference(e_sets, d_sets, table, outs, "mamdani", 2001)
    rng = np.random.default_rng(7)
    E, D = _random_inputs(e_sets, d_sets, 300, rng)
    worst = 0.0
    for e, de in zip(E, D):
        sim.input["e"] = e
        sim.input["de"] = de
        sim.compute()
        got = ours.infer(e, de)
        for lab, v in zip(labels, got):
            worst = max(worst, abs(sim.output[lab] - v))
    assert worst < 1e-6


@pytest.mark.parametrize("which", ["fptc", "fftc"])
def test_weighted_average_matches_simpful(which):
    """product AND + weighted average of the consequent peaks against simpful's zero-order Sugeno."""
    simpful = pytest.importorskip("simpful")
    if which == "fptc":
        e_sets, d_sets, table, outs = TABLE2_ERROR, TABLE2_CHANGE, TABLE1, (TABLE2_GAIN,)
    else:
        e_sets, d_sets, table, outs = TABLE4_ERROR, TABLE4_CHANGE, TABLE3, (TABLE4_GAIN, TABLE4_GAIN_PE)
    fs = simpful.FuzzySystem(operators=["AND_PRODUCT"], show_banner=False, verbose=False)
    for name, sets in (("e", e_sets), ("de", d_sets)):
        terms = []
        for k, lab in enumerate(INPUT_LABELS):
            a, b, c = sets.a[k], sets.b[k], sets.c[k]
            if k == 0:
                mf = simpful.Trapezoidal_MF(-1e12, -1e12, b, c)
            elif k == len(INPUT_LABELS) - 1:
                mf = simpful.Trapezoidal_MF(a, b, 1e12, 1e12)
            else:
                mf = simpful.Triangular_MF(a, b, c)
            terms.append(simpful.FuzzySet(function=mf, term=lab))
        fs.add_linguistic_variable(name, simpful.LinguisticVariable(terms, universe_of_discourse=[-1e3, 1e3]))
    rules = []
    for n_out, fam in enumerate(outs):
        for k, lab in enumerate(OUTPUT_LABELS):
            fs.set_crisp_output_value(f"k{n_out}_{lab}", float(fam.b[k]))
        for j, row in enumerate(table.rows):
            for i, lab in enumerate(row):
                rules.append(f"IF (e IS {INPUT_LABELS[i]}) AND (de IS {INPUT_LABELS[j]}) "
                             f"THEN (k{n_out} IS k{n_out}_{lab})")
    fs.add_rules(rules)
    ours = FuzzyInference(e_sets, d_sets, table, outs, "weighted_average")
    rng = np.random.default_rng(11)
    E, D = _random_inputs(e_sets, d_sets, 1000, rng)
    worst = 0.0
    for e, de in zip(E, D):
        fs.set_variable("e", float(e))
        fs.set_variable("de", float(de))
        res = fs.Sugeno_inference([f"k{n}" for n in range(len(outs))])
        got = ours.infer(e, de)
        for n, v in enumerate(got):
            worst = max(worst, abs(res[f"k{n}"] - v))
    assert worst < 1e-12
