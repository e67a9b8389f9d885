"""The virtual CMM (analysis/virtual_cmm.py): the fast path against closed forms, the device
systems it models, a per-touch second implementation and one full diagram job."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import brentq

from analysis import estimators as E
from analysis import kinematics as K
from analysis import virtual_cmm as V
from analysis.as_built import apply, draw_deviations
from analysis.features import iso10360_5_sphere_pattern
from analysis.identification import PARAM_NAMES
from analysis.machine import load_machine
from analysis.statistics import wilson_interval
from analysis.uncertainty import fused_weights
from diagrams.studies import scenario_task

CENTRE = np.array([0.0022, 0.0001, -0.3300])
R = 0.0125


@pytest.fixture(scope="module")
def machine():
    return load_machine("thesis_prototype")


@pytest.fixture(scope="module")
def touches(machine):
    c, n = iso10360_5_sphere_pattern(CENTRE, R + machine.probe.stylus_ball_radius)
    return c, -n


def _sphere():
    return SimpleNamespace(kind="sphere", position=list(CENTRE), radius=R, size=[0.0, 0.0, 0.0])


def _scenario(seed=2, extra=()):
    from diagrams.scenario import load_scenario

    return load_scenario(None, overrides=["as_built.budget=table6", f"random_seed={seed}", "plant=kinematic",
                                          *extra])


def test_ideal_machine_measures_the_truth(machine, touches):
    """No deviations, no device errors: every touch is on the sphere at the ball radius, measured exactly."""
    c, d = touches
    m = V.measure(machine, np.zeros((3, len(PARAM_NAMES))), c, d, V.DeviceModel(), np.random.default_rng(0),
                  surface=_sphere(), estimator="trilateration")
    assert m.ok.all()
    rb = machine.probe.stylus_ball_radius
    assert np.abs(np.linalg.norm(m.true - CENTRE, axis=2) - (R + rb)).max() < 1e-11
    assert np.abs(m.errors).max() < 1e-10
    assert np.abs(m.true - c[None]).max() < 1e-9  # the nominal touch itself
    res = V.sphere_results(m.measured, rb)
    assert abs(res["radius"][0] - R) < 1e-10 and np.abs(res["centre_x"] - CENTRE[0]).max() < 1e-10


def test_geometry_error_against_a_per_touch_reference(machine, touches):
    """Deviations only: each touch solved one at a time with the public kinematics and a scalar root find."""
    c, d = touches
    dev = draw_deviations("table6", 4, 2)
    w = fused_weights("table6")
    m = V.measure(machine, dev, c, d, V.DeviceModel(), np.random.default_rng(0), surface=_sphere(), weights=w)
    rb = machine.probe.stylus_ball_radius
    for j in range(2):
        true_m = apply(machine, dev[j])
        for k in (0, 7, 24):
            def tip(t):
                z = K.inverse(machine, (c[k] + t * d[k])[None]).z
                return z, K.forward(true_m, z)

            t = brentq(lambda t: np.linalg.norm(tip(t)[1].tip[0] - CENTRE) - R - rb, -5e-3, 5e-3, xtol=1e-15)
            z, pose = tip(t)
            est = E.fused(machine, z, pose.legs - true_m.d[None], w).tip[0]
            # nanometres: the fast path's stage readings along the line are quadratic in t
            assert np.abs(pose.tip[0] - m.true[j, k]).max() < 2e-8
            assert np.abs(est - m.measured[j, k]).max() < 2e-8
    # the errors are the budget's size: hundreds of micrometres
    assert 50e-6 < np.sqrt(np.mean(m.errors ** 2)) < 2e-3


def test_pretravel_matches_the_probe_system():
    from systems.probe import pretravel

    model = V.DeviceModel(pretravel_xy=4e-6, pretravel_z=2e-6, pretravel_variation=1e-6, lobing_phase=0.3)
    n = np.random.default_rng(1).normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ref = [pretravel(v, 4e-6, 2e-6, 1e-6, 0.3) for v in n]
    assert np.allclose(V._pretravel(n.T, model), ref, rtol=0, atol=1e-15)


def test_twin_devices_reproduce_the_device_systems():
    """The twin's laser fixed errors and stage scale errors, from the systems built with the same seed."""
    from diagrams.scenario import load_scenario
    from systems.lasers import OptoNcdtLasers
    from systems.motors import ZaberStages

    sc = load_scenario(None, overrides=["random_seed=5"])
    m = load_machine(sc.machine)
    model = V.device_model(sc, m)
    tw = V.twin_devices(model, 5)
    las = OptoNcdtLasers(m, sc.components, sc.devices.lasers, 5)
    r = np.linspace(0.0, m.laser.measuring_range, 37)
    mr = m.laser.measuring_range
    s = r / mr
    for i in range(3):
        lin = sum(tw.lin_amp[0, i, h] * np.sin(np.pi * (h + 1) * s + tw.lin_phase[0, i, h]) for h in range(4))
        mine = (lin + tw.abbe_offset[0, i] * np.tan(tw.abbe_alpha[0, i] * (2 * s - 1))
                + r * (np.cos(tw.cos_theta[0, i]) - 1))
        ref = np.array([las.fixed_error(i, x) for x in r])
        assert np.abs(mine - ref).max() < 1e-4 * m.laser.linearity
    stages = ZaberStages(m, sc.components, sc.devices.motors, 5, initial_heights=m.reference_heights)
    assert np.allclose(tw.scale[0], stages._scale, rtol=0, atol=1e-18)
    assert np.allclose(tw.bias[0], stages._bias, rtol=0, atol=1e-18)


def test_drawn_devices_have_their_bounds(machine):
    model = V.DeviceModel(stage_scale=3e-4, per_move_bias=0.5e-6, linearity=400e-6, abbe_offset=0.2e-3,
                          abbe_angle=1e-4, cosine_angle=2e-4)
    dv = V.draw_devices(model, 4000, np.random.default_rng(2))
    assert np.abs(dv.scale).max() <= 3e-4 and abs(np.std(dv.scale) - 3e-4 / math.sqrt(3)) < 1e-5
    assert set(np.unique(dv.bias)) == {-0.5e-6, 0.5e-6}
    s = np.linspace(0, 1, 2001)
    peak = np.abs(sum(dv.lin_amp[:50, :, h, None] * np.sin(np.pi * (h + 1) * s + dv.lin_phase[:50, :, h, None])
                      for h in range(4))).max(axis=2)
    assert np.allclose(peak, 400e-6, rtol=2e-3)
    assert dv.cos_theta.min() >= 0 and dv.cos_theta.max() <= 2e-4


def test_shared_errors_against_independent_points(machine, touches):
    """Geometry errors shared by a machine's touches: the centre's uncertainty is larger than an
    independent-point propagation says, the radius's far smaller; the linear and the permuted
    independent estimates agree."""
    c, d = touches
    task = V.sphere_task(machine, draw_deviations("table6", 8, 3000), c, d, V.DeviceModel(),
                         np.random.default_rng(3), sphere_centre=CENTRE, sphere_radius=R,
                         weights=fused_weights("table6"))
    sv = V.shared_vs_independent(task, point_cov=V.stated_point_covariance(machine, c, fused_weights("table6")))
    for k in ("centre_x", "centre_y", "centre_z", "radius"):
        assert abs(sv[k]["u_indep_permuted"] / sv[k]["u_indep_linear"] - 1) < 0.1
    assert sv["centre_x"]["ratio_shared_to_indep"] > 2 and sv["centre_y"]["ratio_shared_to_indep"] > 2
    assert sv["radius"]["ratio_shared_to_indep"] < 0.2
    assert np.isfinite(sv["radius"]["u_stated"])


def test_coverage_over_repeated_twins(machine, touches):
    """Twins drawn independently of the population: ~95 % of their true values lie in the stated intervals."""
    c, d = touches
    model = V.DeviceModel(stage_scale=3e-4, linearity=400e-6, noise_sigma=50e-6, quantise=True,
                          pretravel_xy=4e-6, pretravel_z=2e-6, pretravel_variation=1e-6, probe_sigma=0.25e-6)
    cov = V.coverage_over_twins(machine, lambda n, rng: draw_deviations("table6", int(rng.integers(2**31)), n),
                                c, d, model, sphere_centre=CENTRE, sphere_radius=R, n_virtual=3000, n_twins=600,
                                seed=4, surface=_sphere(), weights=fused_weights("table6"))
    lo, hi = wilson_interval(int(0.95 * 600), 600, z=3.3)
    for k, v in cov.items():
        assert lo <= v["inside_ps95"] <= hi, (k, v)


def test_calibration_deviations_have_the_stated_covariance(machine):
    rng = np.random.default_rng(5)
    sig = np.abs(rng.normal(size=21)) * 1e-5
    A = rng.normal(size=(21, 21))
    C = A @ A.T
    corr = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    from analysis.identification import pack

    cal = SimpleNamespace(sigma=sig, correlation=corr, params=pack(machine) + 1e-5)
    dev = V.calibration_deviations(cal, machine, 40000, rng)
    assert np.allclose(dev.mean(axis=0), 1e-5, atol=4 * sig.max() / 200)
    assert np.allclose(np.cov(dev.T), corr * np.outer(sig, sig), atol=0.05 * sig.max() ** 2)


def test_tangent_planes_and_sdf_callable_agree_with_the_workpiece(machine, touches):
    """Any surface: a workpiece, an sdf callable, or tangent planes (exact for a plane touched along its normal)."""
    c, d = touches
    dev = draw_deviations("table6", 9, 4)
    rng = lambda: np.random.default_rng(1)  # noqa: E731
    kw = dict(estimator="trilateration")
    a = V.measure(machine, dev, c, d, V.DeviceModel(), rng(), surface=_sphere(), **kw)
    b = V.measure(machine, dev, c, d, V.DeviceModel(), rng(),
                  surface=lambda X: np.linalg.norm(X - CENTRE, axis=1) - R, **kw)
    assert np.abs(a.true - b.true).max() < 1e-9
    # a plate's top face, touched from above at five points
    top = np.array([[0.0, 0.0, -0.33], [0.01, 0.0, -0.33], [0.0, 0.01, -0.33], [-0.01, 0.0, -0.33],
                    [0.0, -0.01, -0.33]])
    cc = top + [0, 0, machine.probe.stylus_ball_radius]
    dd = np.tile([0.0, 0.0, -1.0], (5, 1))
    plate = SimpleNamespace(kind="plane", position=[0.0, 0.0, -0.335], radius=0.0, size=[0.1, 0.1, 0.01])
    p = V.measure(machine, dev, cc, dd, V.DeviceModel(), rng(), surface=None, **kw)
    q = V.measure(machine, dev, cc, dd, V.DeviceModel(), rng(), surface=plate, **kw)
    assert np.abs(p.true[..., 2] - q.true[..., 2]).max() < 1e-9


# --------------------------------------------------------------------------
# One full diagram job (kinematic plant) against the fast path
# --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def diagram_job(tmp_path_factory):
    from diagrams.job import run_job

    sc = _scenario(2)
    res = run_job(sc, tmp_path_factory.mktemp("vcmm_job"))
    assert res.ok and np.all(np.isfinite(res.true))
    return sc, res


def test_same_twin_matches_the_diagram_point_by_point(diagram_job):
    """The diagram's per-point errors against the fast path for the same as-built machine and the
    same devices' systematic draws: the difference is within the per-touch noise."""
    sc, res = diagram_job
    st = scenario_task(sc)
    fast = V.same_twin(st, draw_deviations("table6", 2), 2, n=1000)
    cmp_ = V.compare_points(res.measured - res.true, fast)
    assert cmp_["rms_systematic_um"] > 100  # the geometry's error: hundreds of um
    assert 0.3 < cmp_["chi2_per_dof"] < 2.0, cmp_
    assert cmp_["max_abs_z"] < 4.5
    # with the devices drawn afresh (only the geometry known), still within that wider spread
    other = V.measure(st.machine, np.repeat(draw_deviations("table6", 2)[None], 1000, 0), st.contacts,
                      st.directions, st.model, np.random.default_rng(1), surface=st.workpiece, motion=st.motion,
                      weights=st.weights)
    assert V.compare_points(res.measured - res.true, other)["chi2_per_dof"] < 2.0


def test_diagram_results_inside_the_fast_path_intervals(diagram_job):
    sc, res = diagram_job
    st = scenario_task(sc)
    pop = V.sphere_task(st.machine, draw_deviations("table6", 77, 3000), st.contacts, st.directions, st.model,
                        np.random.default_rng(7), sphere_centre=st.sphere_centre, sphere_radius=st.sphere_radius,
                        ball_radius=st.ball_radius, surface=st.workpiece, motion=st.motion, weights=st.weights)
    y = {"centre_x": res.fit.centre[0], "centre_y": res.fit.centre[1], "centre_z": res.fit.centre[2],
         "radius": res.fit.radius, "form": res.fit.form_error}
    for k, dist in pop.distributions.items():
        lo, hi = dist.coverage_interval(y[k])
        assert lo <= pop.truth[k] <= hi, (k, y[k], dist.as_dict())


def test_device_only_part_agrees_with_task_uncertainty():
    """With the geometry exact and no per-move drift, the sphere centre's uncertainty from the virtual
    CMM equals that of analysis/task_uncertainty.py's linear perturbation model (a second implementation)."""
    from analysis.fits_batch import fit_spheres_batch
    from analysis.task_uncertainty import point_perturbations
    from diagrams.job import task_error_model

    from diagrams.scenario import load_scenario

    sc = load_scenario(None, overrides=["random_seed=1", "plant=kinematic"])
    st = scenario_task(sc)
    m = st.machine
    pose = K.inverse(m, st.contacts)
    jac = E.jacobian(m, "fused", pose.z, pose.legs, st.contacts, weights=st.weights)[:, :, :6]
    P = point_perturbations(task_error_model(sc, m, sc.job.n_average), jac, pose.z, st.directions, 3000,
                            np.random.default_rng(1))
    u_ref = fit_spheres_batch(st.contacts[None] + P).centres.std(axis=0)
    t = V.sphere_task(m, np.zeros((3000, len(PARAM_NAMES))), st.contacts, st.directions, st.model,
                      np.random.default_rng(2), sphere_centre=st.sphere_centre, sphere_radius=st.sphere_radius,
                      ball_radius=st.ball_radius, surface=st.workpiece, weights=st.weights)
    u = np.array([t.distributions[k].u for k in ("centre_x", "centre_y", "centre_z")])
    assert np.allclose(u, u_ref, rtol=0.06), (u * 1e6, u_ref * 1e6)


def test_program_errors_on_a_scene(machine, touches):
    """The drop-in for task_uncertainty.point_perturbations: errors of touches on a scene of workpieces."""
    c, d = touches
    plate = SimpleNamespace(kind="plane", position=[0.0, 0.0, -0.36], radius=0.0, size=[0.1, 0.1, 0.01])
    e = V.program_errors(machine, np.zeros((5, len(PARAM_NAMES))), c, d, V.DeviceModel(), np.random.default_rng(0),
                         scene=[_sphere(), plate], estimator="trilateration")
    assert e.shape == (5, 25, 3) and np.abs(e).max() < 1e-10
