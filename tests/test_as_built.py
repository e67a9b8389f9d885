"""The twin as built: deviations drawn from a budget, applied to the plant, lasers and probe only."""
import math

import numpy as np
import pytest

from analysis import as_built as AB
from analysis import identification as I
from analysis import kinematics as K
from analysis.budgets import load_budget_text
from analysis.machine import load_machine

NOM = load_machine("thesis_prototype")


def _col(name):
    return I.PARAM_NAMES.index(name)


def test_draws_are_rectangular_with_the_budget_half_widths():
    d = AB.draw_deviations("table6", seed=4, n=40000)
    for name, half in (("g_a", 50e-6), ("m_c", 50e-6), ("o_b", 250e-6), ("d_a", 110e-6),
                       ("beta_ca", math.radians(0.05))):
        x = d[:, _col(name)]
        assert np.abs(x).max() <= half
        assert np.abs(x).max() > 0.999 * half  # fills the interval
        assert x.std() == pytest.approx(half / math.sqrt(3), rel=0.02)  # uniform: e / sqrt(3)
    for name in ("h_a", "n_b"):  # slopes are not in Table 6
        assert np.all(d[:, _col(name)] == 0)
    # independent parameters: no correlation between two lines' offsets
    assert abs(np.corrcoef(d[:, _col("o_a")], d[:, _col("o_b")])[0, 1]) < 0.03


def test_a_normal_term_draws_its_standard_uncertainty():
    b = load_budget_text(_budget_yaml_with_normal_x())
    d = AB.draw_deviations(b, seed=1, n=40000)
    assert d[:, _col("g_b")].std() == pytest.approx(30e-6 / 2, rel=0.02)  # U = 30 um, k = 2
    assert np.abs(d[:, _col("g_b")]).max() > 30e-6  # not truncated: a normal has tails


def _budget_yaml_with_normal_x() -> str:
    from pathlib import Path

    src = (Path(AB.__file__).parent / "budgets" / "table6.yaml").read_text()
    return src.replace("""    value: 50.0e-6
    distribution: rectangular
    comment: "Table 6: x_i +-50 um.\"""", """    value: 30.0e-6
    distribution: normal
    coverage_factor: 2.0
    comment: "test: normal\"""")


def test_apply_moves_exactly_the_given_parameters_and_the_offset_moves_the_pivot():
    dev = np.zeros(21)
    dev[_col("o_a")] = 300e-6
    dev[_col("g_c")] = -40e-6
    m = AB.apply(NOM, dev)
    np.testing.assert_allclose(I.pack(m) - I.pack(NOM), dev, atol=1e-15)
    s = np.array([[0.01, -0.02, 0.03]])
    dP = K.pivot_points(m, s)[0] - K.pivot_points(NOM, s)[0]
    line_a = NOM.H[0]
    np.testing.assert_allclose(dP[0], 300e-6 * line_a, atol=1e-15)  # along the line, z by the offset
    np.testing.assert_allclose(dP[2], [-40e-6, 0, 0], atol=1e-15)
    np.testing.assert_allclose(dP[1], 0, atol=1e-15)


def test_bad_as_built_sections_name_the_field():
    from diagrams.scenario import load_scenario

    with pytest.raises(ValueError, match=r"as_built\.budget.*nope"):
        load_scenario(None, overrides=["as_built.budget=nope"])
    with pytest.raises(ValueError, match=r"as_built\.deviations\.g_a.*millimetres"):
        load_scenario(None, overrides=["as_built.deviations={g_a: 0.05}"])
    with pytest.raises(ValueError, match=r"as_built\.deviations\.x_q.*unknown parameter"):
        load_scenario(None, overrides=["as_built.deviations={x_q: 1.0e-5}"])
    with pytest.raises(ValueError, match=r"as_built\.preset"):
        load_scenario(None, overrides=["as_built.preset=no_such_machine"])
    with pytest.raises(ValueError, match=r"as_built\.seed"):
        load_scenario(None, overrides=["as_built.seed=-5"])


def test_the_station_is_the_machine_as_built_and_the_controller_keeps_the_preset():
    """Ideal devices: the true tip and the laser readings are the as-built machine's forward kinematics."""
    from diagrams.job import build_job_diagram
    from diagrams.scenario import as_built_report, load_scenario, twin_machine

    sc = load_scenario(None, overrides=["components.ideal=true", "plant=kinematic",
                                        "as_built.deviations={o_a: 3.0e-4, d_b: 2.0e-4, beta_ab: 1.0e-3}"])
    true = twin_machine(sc)
    parts = build_job_diagram(sc, None, commands=[])
    assert I.pack(parts.machine).tolist() == I.pack(NOM).tolist()  # the controller's preset
    ctx = parts.diagram.CreateDefaultContext()
    sctx = parts.station.GetMyContextFromRoot(ctx)
    z0 = np.asarray(NOM.reference_heights, float)
    fk_true = K.forward(true, z0[None])
    fk_nom = K.forward(NOM, z0[None])
    tip = parts.station.GetOutputPort("sim.tip_position").Eval(sctx)
    np.testing.assert_allclose(tip, fk_true.tip[0], atol=1e-9)
    assert np.linalg.norm(fk_true.tip[0] - fk_nom.tip[0]) > 100e-6
    laser = parts.station.GetOutputPort("lasers.distance").Eval(sctx)
    np.testing.assert_allclose(laser, fk_true.legs[0] - true.d, atol=1e-9)
    rep = as_built_report(sc)
    assert rep["deviations"]["o_a"]["value"] == pytest.approx(300.0)
    assert rep["deviations"]["beta_ab"]["unit"] == "urad"
