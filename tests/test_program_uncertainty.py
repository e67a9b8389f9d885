"""A program's task-specific uncertainty (diagrams/program_run.py ``_task_uncertainty``, the virtual
CMM of analysis/virtual_cmm.py) against closed forms, without time stepping: the touches are taken
as measured exactly where planned, and only the stated u and its simulated bias are checked."""
import math

import numpy as np
import pytest

from analysis.machine import load_machine
from diagrams.program import load_program, plan_features
from diagrams.program_run import (FeatureResult, _nominal_frame, _task_uncertainty, evaluate, fit_feature,
                                  scenario_with_part)
from diagrams.scenario import load_scenario

ONLY_PROBE = ["plant=kinematic", "components.laser_noise=false", "components.laser_linearity=false",
              "components.laser_quantisation=false", "components.laser_misalignment=false",
              "components.stage_backlash=false", "components.stage_positioning_error=false",
              "components.stage_quantisation=false"]


def _stated(program_name, overrides, n_trials=200):
    """Evaluations of ``program_name`` measured as planned, with u from ``_task_uncertainty``."""
    program = load_program(program_name)
    sc = scenario_with_part(load_scenario(None, overrides), program)
    machine = load_machine(sc.machine)
    job = sc.job.validate()
    rb = float(machine.probe.stylus_ball_radius)
    rb_fit = job.effective_ball_radius if job.effective_ball_radius > 0 else rb
    results = {}
    for fp in plan_features(program, rb):
        r = FeatureResult(name=fp.spec.name, kind=fp.spec.kind, inside=fp.spec.inside,
                          surface_nominal=fp.surface, normals=fp.normals)
        r.measured = fp.surface + rb_fit * fp.normals
        r.cov = np.repeat(np.eye(3)[None] * 1e-14, len(r.measured), axis=0)
        r.fit = fit_feature(r.kind, r.measured, r.cov, r.normals, r.inside, rb_fit)
        results[r.name] = r
    evals = evaluate(program, results, _nominal_frame(program))
    _task_uncertainty(program, sc, machine, job, results, evals, rb_fit, n_trials)
    return {e.name: e for e in evals}, sc


def test_unqualified_pretravel_is_a_bias_of_twice_the_lateral_pretravel_in_a_length():
    """Touching the two x faces of a gauge block, the probe triggers p(+x) and p(-x) late; the lobing
    term cos(3 phi) changes sign between opposite directions, so the length is short by
    p(+x) + p(-x) = 2 pretravel_xy. With the nominal ball radius that bias is uncorrected: it is the
    simulated bias, and u (which includes it) is at least |bias|."""
    ev, sc = _stated("gauge_block", ONLY_PROBE)
    length = ev["length"]
    expected = -2 * sc.devices.probe.pretravel_xy
    assert abs(length.bias / expected - 1) < 0.03, (length.bias * 1e6, expected * 1e6)
    assert length.u >= abs(length.bias)
    # what is left beside the bias is the repeatability: sigma sqrt(1/5 + 1/5) for two 5-point faces
    sigma = 0.5 * load_machine(sc.machine).probe.repeatability_2sigma
    spread = math.sqrt(length.u ** 2 - length.bias ** 2)
    assert spread < 3 * sigma * math.sqrt(2 / 5) + 0.05e-6
    assert length.u_geometry == "the preset exactly"


def test_qualified_radius_removes_the_bias_and_its_uncertainty_moves_both_faces():
    """A qualified ball radius (nominal less the lateral pre-travel) leaves no length bias; its own
    standard uncertainty u_q moves both faces the same way, so u(length) = 2 u_q (repeatability aside)."""
    sc0 = load_scenario(None, ONLY_PROBE)
    rb = float(load_machine(sc0.machine).probe.stylus_ball_radius)
    u_q = 1e-6
    ev, sc = _stated("gauge_block", ONLY_PROBE + [f"job.effective_ball_radius={rb - sc0.devices.probe.pretravel_xy}",
                                                   f"job.effective_ball_radius_u={u_q}"], n_trials=400)
    length = ev["length"]
    assert abs(length.bias) < 0.1 * sc.devices.probe.pretravel_xy
    assert length.u == pytest.approx(2 * u_q, rel=0.12)
    # the JCGM 101 interval of a normal result: value -+ 1.96 u (the spread is the radius error's)
    lo, hi = length.interval_95
    assert lo == pytest.approx(length.value - 1.96 * length.u, abs=0.25 * length.u)
    assert hi == pytest.approx(length.value + 1.96 * length.u, abs=0.25 * length.u)


def test_bore_diameter_grows_by_the_pretravel_and_geometry_from_the_budget_dominates():
    """A bore touched from inside: the late trigger pushes the points out, the diameter grows by about
    2 pretravel_xy (bias > 0). With the as-built budget and the nominal preset, the virtual machines
    carry that budget's geometry, and the bore's position (not its size) grows by orders of magnitude."""
    ev, sc = _stated("ring_gauge", ONLY_PROBE)
    d = ev["bore_diameter"]
    assert 0.8 < d.bias / (2 * sc.devices.probe.pretravel_xy) < 1.2, d.bias * 1e6
    ev_b, _ = _stated("ring_gauge", ONLY_PROBE + ["as_built.budget=table6"], n_trials=100)
    assert ev_b["bore_diameter"].u_geometry == "drawn from the budget table6"
    assert ev_b["bore_diameter"].u > d.u


def test_a_calibrated_preset_carries_its_covariance_into_the_stated_u(tmp_path):
    """``microcmm calibrate`` writes the identification's covariance into the preset
    (``geometry_covariance``); a program on that preset draws its virtual machines from it. The
    dead distances (the legs' zeros) move the tip nearly uniformly, so a 10 mm length feels them
    through the gradient of that shift over the envelope (about 1/30 of it): 1 mm on each must
    raise the length's u well above the devices-only 8 um."""
    from analysis.identification import PARAM_NAMES
    from analysis.machine import dump_machine

    m = load_machine("thesis_prototype")
    cov = np.zeros((21, 21))
    for i, n in enumerate(PARAM_NAMES):
        if n.startswith("d_"):
            cov[i, i] = (1e-3) ** 2
    m.geometry_covariance = cov.tolist()
    path = tmp_path / "calibrated.yaml"
    path.write_text(dump_machine(m))
    assert np.allclose(load_machine(path).geometry_covariance, cov)
    ev0, _ = _stated("gauge_block", ONLY_PROBE)
    ev, _ = _stated("gauge_block", ONLY_PROBE + [f"machine={path}"])
    assert ev["length"].u_geometry.startswith("drawn from the calibration's covariance")
    assert ev["length"].u > 2 * ev0["length"].u, (ev["length"].u * 1e6, ev0["length"].u * 1e6)
    bad = m
    bad.geometry_covariance = (-cov).tolist()
    with pytest.raises(ValueError, match="geometry_covariance"):
        bad.validate()


def test_a_datum_that_could_not_be_fitted_leaves_its_dependants_not_evaluated():
    """A 3-2-1 alignment whose primary datum did not fit gives no part frame: the true position is
    'not evaluated' with the reason (it was once computed in the machine frame, 60 mm off), and an
    orientation against that datum too; the rest is evaluated."""
    from diagrams.program_run import _frame_from

    program = load_program("prismatic_part")
    rb = float(load_machine("thesis_prototype").probe.stylus_ball_radius)
    results = {}
    for fp in plan_features(program, rb):
        r = FeatureResult(name=fp.spec.name, kind=fp.spec.kind, inside=fp.spec.inside,
                          surface_nominal=fp.surface, normals=fp.normals)
        r.measured = fp.surface + rb * fp.normals
        r.fit = fit_feature(r.kind, r.measured, None, r.normals, r.inside, rb)
        results[r.name] = r
    results["top"].fit = None
    evals = {e.name: e for e in evaluate(program, results, _frame_from(program, results))}
    assert evals["bore_right_position"].verdict == "not evaluated"
    assert "321 alignment" in evals["bore_right_position"].problem
    assert evals["front_perpendicularity"].verdict == "not evaluated"
    assert abs(evals["bore_distance"].value - 0.024) < 1e-9
