"""Tests of the error budgets, the analytical model and the Monte-Carlo."""
import math

import numpy as np
import pytest

from analysis import budgets as B
from analysis import uncertainty as U
from analysis.machine import load_machine


@pytest.fixture(scope="module")
def proto():
    return load_machine("thesis_prototype")


@pytest.fixture(scope="module")
def table6():
    return B.load_budget("table6")


def centre(m):
    return np.asarray(m.envelope_centre, float)


def budget_yaml(terms: str) -> str:
    return "name: t\nterms:\n" + terms


ALL_ZERO = """
  - {source: px, affects: [pivot_x], value: 0, distribution: rectangular}
  - {source: py, affects: [pivot_y], value: 0, distribution: rectangular}
  - {source: pz, affects: [pivot_z], value: 0, distribution: rectangular}
  - {source: sz, affects: [stage_z], value: 0, distribution: rectangular}
  - {source: l, affects: [leg], value: 0, distribution: rectangular}
  - {source: ab, affects: [abbe], value: 0, offset: 0, distribution: rectangular}
  - {source: co, affects: [cosine], value: 0, distribution: rectangular}
  - {source: be, affects: [beta], value: 0, distribution: rectangular}
  - {source: tp, affects: [tip_x, tip_y, tip_z], value: 0, distribution: rectangular}
"""


def custom(**vals):
    """A budget with every required term zero except those given (source -> (value, dist, k))."""
    text = ALL_ZERO
    for src, spec in vals.items():
        value, dist = spec[0], spec[1]
        extra = f", coverage_factor: {spec[2]}" if dist == "normal" else ""
        old = [ln for ln in text.splitlines() if f"source: {src}," in ln][0]
        new = old.replace("value: 0,", f"value: {value!r},").replace("distribution: rectangular", f"distribution: {dist}{extra}")
        if src == "ab":
            new = new.replace("offset: 0", "offset: 2.0e-4")
        text = text.replace(old, new)
    return B.load_budget_text(budget_yaml(text))


# --------------------------------------------------------------------------
# Budgets
# --------------------------------------------------------------------------
def test_shipped_budgets_load_and_hold_table6(table6):
    assert set(B.budget_names()) >= {"table6", "table7_design", "table5_actual", "table5_design"}
    for n in B.budget_names():
        B.load_budget(n)
    assert table6.term("x_i").value == pytest.approx(50e-6)
    assert table6.term("z_i").value == pytest.approx(250e-6)
    assert table6.term("d_i").value == pytest.approx(110e-6)
    assert table6.term("beta_i").value == pytest.approx(math.radians(0.05))
    assert table6.term("alpha_i").offset == pytest.approx(200e-6)


def test_gum_standard_uncertainties():
    b = custom(l=(30e-6, "rectangular"), sz=(40e-6, "normal", 2.0))
    assert b.term("l").standard_uncertainty()[0] == pytest.approx(30e-6 / math.sqrt(3))
    assert b.term("sz").standard_uncertainty()[0] == pytest.approx(20e-6)
    eq = B.as_eq35(b)
    assert eq.term("l").standard_uncertainty()[0] == pytest.approx(10e-6)  # thesis eq. 35: e/3
    # The Monte-Carlo draws of a rectangular term have sigma e/sqrt(3) too.
    nom = U.nominal(load_machine("thesis_prototype"), [load_machine("thesis_prototype").envelope_centre])
    s = U._Sampler(U._plan(b, "trilateration"), nom.laser[0])
    d = s.draw(np.random.default_rng(0), 400000) + s.offset[:, None]
    assert d[3].std() == pytest.approx(30e-6 / math.sqrt(3), rel=5e-3)
    assert abs(d[3]).max() <= 30e-6
    assert d[0].std() == pytest.approx(20e-6, rel=5e-3)


@pytest.mark.parametrize("edit, match", [
    (("value: 0, distribution: rectangular}", "distribution: rectangular}", "l"), "'l'.*'value' is missing"),
    (("value: 0,", "value: -1.0e-6,", "l"), "'l'.*negative"),
    (("distribution: rectangular", "distribution: triangular", "l"), "'l'.*distribution 'triangular' is unknown"),
    (("distribution: rectangular", "distribution: normal", "l"), "'l'.*coverage_factor"),
    (("affects: [leg]", "affects: [legs]", "l"), "'l'.*affects 'legs' is unknown"),
    (("offset: 0,", "", "ab"), "'ab'.*offset"),
    (("value: 0,", "value: 0.05,", "l"), "'l'.*millimetres"),
    (("value: 0,", "value: 0.5,", "be"), "'be'.*degrees"),
])
def test_bad_budget_terms_are_named(edit, match):
    old, new, src = edit
    lines = ALL_ZERO.splitlines()
    lines = [ln.replace(old, new) if f"source: {src}," in ln else ln for ln in lines]
    with pytest.raises(ValueError, match=match):
        B.load_budget_text(budget_yaml("\n".join(lines) + "\n"))


def test_missing_source_category_is_an_error(tmp_path):
    text = budget_yaml("\n".join(ln for ln in ALL_ZERO.splitlines() if "source: be," not in ln) + "\n")
    with pytest.raises(ValueError, match="no term for 'beta'"):
        B.load_budget_text(text)
    f = tmp_path / "mine.yaml"
    f.write_text(text)
    with pytest.raises(ValueError, match="'beta'"):
        B.load_budget(str(f))
    f.write_text(budget_yaml(ALL_ZERO + "  - {source: q, affects: [leg], value: 1.0e-6, distribution: rectangular, "
                             "colour: red}\n"))
    with pytest.raises(ValueError, match="colour"):
        B.load_budget(str(f))
    with pytest.raises(ValueError, match="unknown budget"):
        B.load_budget("table99")


# --------------------------------------------------------------------------
# Analytical model
# --------------------------------------------------------------------------
def test_am_against_the_uncertainties_package(proto):
    """Independent propagation: the thesis's own formulas (eqs 12-22) in scalar form,
    differentiated by the `uncertainties` package, at a point with unequal pivot heights."""
    unc = pytest.importorskip("uncertainties")
    from uncertainties import umath

    p = centre(proto) + [0.04, -0.03, 0.02]
    nom = U.nominal(proto, p[None])
    sx, sy, sz, sl = 30e-6, 20e-6, 100e-6, 40e-6
    b = custom(px=(sx * math.sqrt(3), "rectangular"), py=(sy * 2, "normal", 2.0),
               sz=(sz * math.sqrt(3), "rectangular"), l=(sl * math.sqrt(3), "rectangular"))
    am = U.analytical(proto, b, p[None], "trilateration")
    lines = proto.pivot_lines
    X, Y, Zs, L = [], [], [], []
    for i in range(3):
        z = unc.ufloat(nom.z[0, i], sz)
        X.append(lines[i].g + lines[i].h * z + unc.ufloat(0, sx))
        Y.append(lines[i].m + lines[i].n * z + unc.ufloat(0, sy))
        Zs.append(z)
        L.append(unc.ufloat(nom.legs[0, i], sl))
    x1, x2, x3 = X
    y1, y2, y3 = Y
    z1 = Zs[0]
    z2, z3 = Zs[1] - z1, Zs[2] - z1
    assert abs(z2.nominal_value) > 5e-3 and abs(z3.nominal_value) > 5e-3
    c1 = L[0] ** 2 - x1 ** 2 - y1 ** 2
    c2 = L[1] ** 2 - x2 ** 2 - y2 ** 2 - z2 ** 2
    c3 = L[2] ** 2 - x3 ** 2 - y3 ** 2 - z3 ** 2
    c21, c31 = c2 - c1, c3 - c1
    x12, y12, x13, y13 = x1 - x2, y1 - y2, x1 - x3, y1 - y3
    den = x12 / z2 - x13 / z3
    A = (c21 / (2 * z2) - c31 / (2 * z3)) / den
    Bc = (y12 / z2 - y13 / z3) / den
    D = y12 / z2 - Bc * x12 / z2
    F = A * x12 / z2 - c21 / (2 * z2)
    k = 1 + Bc ** 2 + D ** 2
    v = 2 * D * F + 2 * x1 * Bc - 2 * A * Bc - 2 * y1
    mm = A ** 2 + F ** 2 - 2 * x1 * A - c1
    roots = [(-v + s * umath.sqrt(v * v - 4 * k * mm)) / (2 * k) for s in (1, -1)]
    tips = [(A - Bc * y, y, F + D * y + z1) for y in roots]
    tip = min(tips, key=lambda t: abs(t[0].nominal_value - p[0]) + abs(t[1].nominal_value - p[1]))
    assert np.allclose([t.nominal_value for t in tip], p, atol=1e-9)
    cov = np.array(unc.covariance_matrix(list(tip)))
    assert np.allclose(am.cov[0], cov, rtol=1e-6, atol=1e-9 * np.abs(cov).max())


def test_contributions_add_up_and_z_dominates_for_table6(proto, table6):
    """Fig. 59: z_i first, then the leg terms."""
    pts = centre(proto) + np.array([[0, 0, 0], [0.04, 0.04, 0.04], [-0.04, 0.02, -0.03]])
    am = U.analytical(proto, table6, pts)
    tot = sum(am.contributions.values())
    assert np.allclose(tot, am.sigma_vol ** 2, rtol=1e-12)
    share = {k: v / am.sigma_vol ** 2 for k, v in am.contributions.items()}
    assert np.all(share["z_i"] > 0.5)
    assert np.all(share["d_i"] > share["r_i"])
    assert np.all(share["d_i"] + share["r_i"] > share["x_i"] + share["y_i"])
    assert np.all(share["beta_i"] == 0)  # trilateration does not use the beam angles
    assert np.allclose(am.e_vol, 3 * am.sigma_vol)


def test_cosine_term_bias_and_sigma_match_monte_carlo(proto):
    """One-sided second-order term: AM mean and sigma from its exact moments."""
    b = custom(co=(0.02, "rectangular"))
    p = centre(proto)[None]
    am = U.analytical(proto, b, p)
    mc = U.monte_carlo(proto, b, p, trials=400000, seed=3)
    assert np.linalg.norm(am.bias[0]) > 1e-6  # about 8 um at 0.02 rad
    assert np.allclose(mc.mean[0], am.bias[0], rtol=0.02, atol=0.02 * np.abs(am.bias[0]).max())
    assert np.allclose(mc.sigma[0], am.sigma[0], rtol=0.02)


# --------------------------------------------------------------------------
# Monte-Carlo
# --------------------------------------------------------------------------
def test_am_and_mc_agree_within_1pct_at_1e6_trials(proto, table6):
    c = centre(proto)
    pts = np.array([c, c + [0.05, -0.05, 0.05]])
    am = U.analytical(proto, table6, pts)
    mc = U.monte_carlo(proto, table6, pts, trials=10**6)
    assert np.all(mc.trials == 10**6)
    assert np.all(np.abs(mc.sigma / am.sigma - 1) < 0.01)
    assert np.all(np.abs(mc.sigma_vol / am.sigma_vol - 1) < 0.01)
    # The 95 % interval of a sum dominated by rectangular z_i errors is narrower than +-1.96 sigma.
    half = (mc.interval[:, :, 1] - mc.interval[:, :, 0]) / 2
    assert np.all(half < 1.96 * mc.sigma) and np.all(half > 1.5 * mc.sigma)


def test_fused_am_and_mc_agree(proto, table6):
    p = (centre(proto) + [0.03, 0.02, -0.04])[None]
    am = U.analytical(proto, table6, p, "fused")
    mc = U.monte_carlo(proto, table6, p, "fused", trials=200000, seed=5)
    assert np.all(np.abs(mc.sigma / am.sigma - 1) < 0.015)
    tri = U.analytical(proto, table6, p, "trilateration")
    assert np.all(am.sigma_vol < tri.sigma_vol)


def test_sequential_is_nonlinear_near_level_pivots(proto, table6):
    """At the centre the law of cosines amplifies ~50x and the MC departs from the AM;
    far from level (an envelope corner) they agree."""
    c = centre(proto)
    pts = np.array([c, c + [0.05, 0.05, 0.05]])
    am = U.analytical(proto, table6, pts, "sequential")
    mc = U.monte_carlo(proto, table6, pts, "sequential", trials=200000, seed=2)
    assert mc.ok_fraction[0] < 0.9  # discriminant clamped in many trials
    assert abs(mc.sigma_vol[0] / am.sigma_vol[0] - 1) > 0.2
    assert np.all(np.abs(mc.sigma[1] / am.sigma[1] - 1) < 0.015)
    tri = U.analytical(proto, table6, pts, "trilateration")
    assert np.all(am.sigma_vol > tri.sigma_vol)


def test_sequential_singular_on_vertical_lines_is_reported():
    rec = load_machine("recommended")
    am = U.analytical(rec, "table7_design", centre(rec)[None], "sequential")
    assert am.status[0].startswith("singular")


def test_points_outside_the_workspace_are_reported_per_row(proto, table6):
    pts = np.array([centre(proto), [0.5, 0.0, -0.3], [np.nan, 0, 0]])
    am = U.analytical(proto, table6, pts)
    mc = U.monte_carlo(proto, table6, pts, trials=1000)
    assert am.status[0] == "ok" and "outside workspace" in am.status[1] and "invalid" in am.status[2]
    assert np.isfinite(am.sigma[0]).all() and mc.trials[0] == 1000
    assert mc.trials[1] == 0 and np.isnan(mc.sigma[1]).all()


def test_adaptive_stopping_rule(proto, table6):
    """JCGM 101 7.9.4: batches of 10^4 until 2 s < delta for the mean, u and both endpoints."""
    p = centre(proto)[None]
    mc = U.monte_carlo(proto, table6, p, adaptive=True, digits=2, seed=1)
    assert mc.trials[0] % 10**4 == 0 and 2 * 10**4 <= mc.trials[0] < 5 * 10**6
    am = U.analytical(proto, table6, p)
    # Two significant digits of sigma: delta = 5 um for sigma ~ 1.6e2 um.
    assert np.all(np.abs(mc.sigma[0] - am.sigma[0]) < 5e-6)
    fewer = U.monte_carlo(proto, table6, p, adaptive=True, digits=1, seed=1)
    assert 2 * 10**4 <= fewer.trials[0] < mc.trials[0]
    assert U._tolerance(163.99e-6, 2) == pytest.approx(5e-6)
    assert U._tolerance(0.0742e-6, 2) == pytest.approx(0.5e-9)


def test_reproducible_and_independent_of_workers(proto, table6):
    p = centre(proto)[None]
    a = U.monte_carlo(proto, table6, p, trials=50000, seed=9, workers=1)
    b = U.monte_carlo(proto, table6, p, trials=50000, seed=9, workers=2)
    c = U.monte_carlo(proto, table6, p, trials=50000, seed=10)
    assert np.array_equal(a.cov, b.cov)
    assert not np.array_equal(a.cov, c.cov)


def test_plain_loop_agrees_with_vectorised(proto, table6):
    sig, _ = U.plain_loop_mc(proto, table6, centre(proto), trials=6000)
    am = U.analytical(proto, table6, centre(proto)[None])
    assert np.all(np.abs(sig / am.sigma[0] - 1) < 0.06)


def test_table7_design_is_submicron(proto):
    am = U.analytical(proto, "table7_design", centre(proto)[None])
    assert am.e_vol[0] < 1e-6
    am6 = U.analytical(proto, "table6", centre(proto)[None])
    assert am6.e_vol[0] > 100 * am.e_vol[0]


# --------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------
def test_cli_points_and_compare(tmp_path, capsys):
    from diagrams.cli import main

    pin = tmp_path / "in.csv"
    pin.write_text("x_mm,y_mm,z_mm\n2.2,0.1,-309\n500,0,-300\nfoo,1,2\n")
    out = tmp_path / "out.csv"
    rc = main(["uncertainty", "--points", str(pin), "--method", "both", "--trials", "20000", "--out", str(out),
               "--quiet", "--plots", str(tmp_path / "plots")])
    assert rc == 0
    import csv

    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 3
    assert rows[0]["status"] == "ok" and float(rows[0]["am_sigma_x_um"]) > 100
    for col in ("mc_sigma_vol_um", "am_e_vol_um", "am_cov_xy_um2", "mc_cov_zz_um2", "mc_ci95_z_hi_um",
                "am_contrib_z_i_pct"):
        assert rows[0][col] != ""
    assert "outside workspace" in rows[1]["status"] and rows[1]["am_sigma_x_um"] == ""
    assert "invalid row" in rows[2]["status"]
    assert (tmp_path / "plots" / "histogram_point000.png").exists()
    rc = main(["uncertainty", "--compare-budgets", "table6", "table7_design", "--estimator", "trilateration",
               "fused"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "table7_design" in text and "fused" in text


def test_cli_bad_budget_names_the_term(tmp_path, capsys):
    from diagrams.cli import main

    f = tmp_path / "bad.yaml"
    f.write_text(budget_yaml(ALL_ZERO.replace("value: 0, distribution: rectangular}\n  - {source: ab",
                                              "value: -2.0e-6, distribution: rectangular}\n  - {source: ab")))
    rc = main(["uncertainty", "--budget", str(f)])
    assert rc == 2
    assert "'l'" in capsys.readouterr().err
