"""Kinematics: closure, round trips, closed forms and an independent solver."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from analysis import kinematics as K
from analysis.machine import load_machine

PROTO = load_machine("thesis_prototype")
REC = load_machine("recommended")


def envelope_points(machine, n, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(machine.envelope_centre) + rng.uniform(-0.5, 0.5, (n, 3)) * machine.envelope_size


def test_symmetric_machine_reference_pose_matches_closed_form():
    # Vertical lines on a circle of radius Rc, equal angles beta: level pivots,
    # equal legs l = s / (2 sin(beta/2)) with s = Rc sqrt(3), tip on the axis.
    Rc = np.linalg.norm(REC.G[0, :2])
    l = Rc * np.sqrt(3) / (2 * np.sin(REC.beta_ab / 2))
    pose = K.forward(REC, np.zeros((1, 3)))
    np.testing.assert_allclose(pose.legs[0], l, atol=1e-12)
    np.testing.assert_allclose(pose.tip[0], [0, 0, -np.sqrt(l * l - Rc * Rc)], atol=1e-10)
    assert pose.tilt[0] < 1e-9


def test_equal_stage_moves_translate_the_tip_vertically_on_vertical_lines():
    dz = 0.037
    a = K.forward(REC, np.array([[0.01, -0.02, 0.005]]))
    b = K.forward(REC, np.array([[0.01 + dz, -0.02 + dz, 0.005 + dz]]))
    np.testing.assert_allclose(b.tip - a.tip, [[0, 0, dz]], atol=1e-12)
    np.testing.assert_allclose(b.legs, a.legs, atol=1e-12)


@pytest.mark.parametrize("machine", [PROTO, REC], ids=["prototype", "recommended"])
def test_forward_satisfies_the_rigid_closure(machine):
    z = np.random.default_rng(1).uniform(-0.1, 0.1, (2000, 3))
    pose = K.forward(machine, z)
    assert pose.converged.all()
    # Pivots on their lines, legs are distances, beams keep the tetrahedron's angles.
    np.testing.assert_allclose(pose.pivots, K.pivot_points(machine, z), atol=1e-15)
    vec = pose.pivots - pose.tip[:, None]
    np.testing.assert_allclose(np.linalg.norm(vec, axis=2), pose.legs, atol=1e-12)
    u = vec / pose.legs[..., None]
    for p, (i, j) in enumerate(K.PAIRS):
        np.testing.assert_allclose(np.sum(u[:, i] * u[:, j], axis=1), machine.cos_beta[p], atol=1e-12)
    # R is a rotation taking body beams to machine beams.
    np.testing.assert_allclose(np.einsum("nji,njk->nik", pose.R, pose.R), np.broadcast_to(np.eye(3), pose.R.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,kj->nki", pose.R, machine.beam_directions_body()), u, atol=1e-12)
    assert np.all(pose.tip[:, 2] < pose.pivots[:, :, 2].min(axis=1))  # probe below the pivots


def test_inverse_then_forward_returns_the_target_within_1nm_over_the_envelope():
    tips = envelope_points(PROTO, 20000)
    ik = K.inverse(PROTO, tips)
    reach = K.reachability(PROTO, ik)
    assert reach.reachable.all(), reach.reason[~reach.reachable][:3]
    fk = K.forward(PROTO, ik.z)
    assert np.abs(fk.tip - tips).max() < 1e-9
    np.testing.assert_allclose(fk.legs, ik.legs, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.14, 0.14), st.floats(-0.14, 0.14), st.floats(-0.14, 0.14))
def test_property_forward_then_inverse_recovers_reachable_stage_heights(za, zb, zc):
    """Over the whole stage travel, for every reachable pose whose tip lies within twice the work
    envelope (a 200 mm cube about its centre): beyond that, at tilts over 31 degrees, the inverse can
    have a second reachable solution or miss the reference branch (see the next test)."""
    z = np.array([[za, zb, zc]])
    fk = K.forward(PROTO, z)
    if not K.reachability(PROTO, fk).reachable[0]:
        return
    if np.abs(fk.tip[0] - PROTO.envelope_centre).max() > PROTO.envelope_size:
        return
    ik = K.inverse(PROTO, fk.tip)
    assert ik.converged[0]
    assert np.abs(ik.z - z).max() < 1e-9
    assert np.abs(K.forward(PROTO, ik.z).tip - fk.tip).max() < 1e-9


def test_far_outside_the_envelope_the_inverse_is_ambiguous_but_never_silently_wrong():
    """Found by the property above (hypothesis, stage heights at the ends of travel): 180 mm off the
    envelope centre, tilt 32 degrees, two reachable stage-height triples put the tip at the same point,
    and Newton from the reference pose takes the other one; 0.4 mm further it finds none and says so.
    In 3e5 uniform draws over the travel 157 of 290775 reachable poses did one of the two, none within
    157 mm of the centre (the envelope's half-size is 50 mm). Either way the answer is a valid pose or
    a named refusal, never a wrong tip."""
    z = np.array([[0.0, -0.14, 0.10582599226968395]])
    fk = K.forward(PROTO, z)
    ik = K.inverse(PROTO, fk.tip)
    assert K.reachability(PROTO, fk).reachable[0] and K.reachability(PROTO, ik).reachable[0]
    assert ik.converged[0] and np.abs(ik.z - z).max() > 0.01  # another assembly of the same tip
    assert np.abs(K.forward(PROTO, ik.z).tip - fk.tip).max() < 1e-9
    fk2 = K.forward(PROTO, np.array([[0.0, -0.14, 0.10546875]]))
    ik2 = K.inverse(PROTO, fk2.tip)
    reach = K.reachability(PROTO, ik2)
    assert not ik2.converged[0] and not reach.reachable[0]
    assert reach.reason[0].startswith("no_solution")


def test_forward_agrees_with_an_independent_nine_unknown_solver():
    """Second implementation: least squares on (tip, rotation vector, legs) for the 9 closure equations."""
    G, H, U = PROTO.G, PROTO.H, PROTO.beam_directions_body()
    rng = np.random.default_rng(7)
    for z in rng.uniform(-0.1, 0.1, (15, 3)):
        def res(v):
            T, rv, l = v[:3], v[3:6], v[6:]
            R = Rotation.from_rotvec(rv).as_matrix()
            return ((G + z[:, None] * H) - (T + l[:, None] * (U @ R.T))).ravel()

        # Start from a level guess (no information from our solver).
        sol = least_squares(res, np.r_[0, 0, -0.3, 0, 0, 0, 0.4, 0.4, 0.4], xtol=1e-15, ftol=1e-15, gtol=1e-15)
        fk = K.forward(PROTO, z[None])
        np.testing.assert_allclose(sol.x[:3], fk.tip[0], atol=1e-9)
        np.testing.assert_allclose(sol.x[6:], fk.legs[0], atol=1e-9)


def test_batch_equals_point_by_point():
    tips = envelope_points(PROTO, 50, seed=3)
    batch = K.inverse(PROTO, tips)
    for k in range(0, 50, 7):
        single = K.inverse(PROTO, tips[k:k + 1])
        np.testing.assert_allclose(single.z[0], batch.z[k], atol=1e-14)


def test_direct_models_agree_where_the_thesis_form_is_well_conditioned():
    # Tilted poses: pivot height differences of several cm.
    z = np.random.default_rng(5).uniform(-0.1, 0.1, (5000, 3))
    dz = np.abs(z[:, 1:] - z[:, :1]).min(axis=1)
    z = z[dz > 0.03]
    pose = K.forward(PROTO, z)
    robust, ok = K.trilaterate(pose.pivots, pose.legs)
    thesis = K.trilaterate_thesis(pose.pivots, pose.legs)
    assert ok.all()
    assert np.abs(robust - pose.tip).max() < 1e-9
    assert np.abs(thesis - pose.tip).max() < 1e-9


def test_thesis_direct_model_breaks_down_at_level_pivots_where_the_robust_one_does_not():
    pose = K.forward(PROTO, np.zeros((1, 3)))
    with np.errstate(all="ignore"):
        thesis = K.trilaterate_thesis(pose.pivots, pose.legs)
    robust, _ = K.trilaterate(pose.pivots, pose.legs)
    assert not np.all(np.isfinite(thesis))  # divides by z_b - z_a = 0
    np.testing.assert_allclose(robust, pose.tip, atol=1e-12)


def test_sequential_heights_are_exact_with_exact_legs_and_amplify_near_level():
    rng = np.random.default_rng(2)
    z = rng.uniform(-0.1, 0.1, (500, 3))
    pose = K.forward(PROTO, z)
    G, H = PROTO.G, PROTO.H
    for k in range(3):
        zs, ok = K.sequential_pivot_heights(PROTO, k, z[:, k], pose.legs, z_prior=z + 0.001)
        assert ok.all()
        for j in {0, 1, 2} - {k}:
            # The two roots are mirror images about the height of closest approach z*.
            Pk = G[k] + z[:, [k]] * H[k]
            zstar = -((G[j] - Pk) @ H[j]) / (H[j] @ H[j])
            clear = np.abs(z[:, j] - zstar) > 0.003  # prior is 1 mm off: unambiguous here
            assert clear.mean() > 0.9
            assert np.abs(zs[clear, j] - z[clear, j]).max() < 1e-8
    # Amplification: near the merge of the two roots (z_b at the height of closest
    # approach z*), dz_b/dl_b = (dD/dl_b) D / (|H_b|^2 (z_b - z*)) grows without bound.
    gains = []
    for offset in (0.009, 0.05):
        Pa = G[0]
        zstar = -((G[1] - Pa) @ H[1]) / (H[1] @ H[1])
        zz = np.array([[0.0, zstar + offset, 0.0]])
        p = K.forward(PROTO, zz)
        legs = p.legs.copy()
        legs[0, 1] += 1e-8
        zs, _ = K.sequential_pivot_heights(PROTO, 0, 0.0, legs, zz)
        gain = abs(zs[0, 1] - zz[0, 1]) / 1e-8
        dist = np.linalg.norm(p.pivots[0, 0] - p.pivots[0, 1])
        dDdl = (p.legs[0, 1] - p.legs[0, 0] * PROTO.cos_beta[0]) / dist
        expected = dDdl * dist / (H[1] @ H[1] * offset)
        assert gain == pytest.approx(expected, rel=0.02)
        gains.append(gain)
    assert gains[0] > 20 and gains[1] < 6  # ~26x at 9 mm from the merge, ~5x at 50 mm


def test_reachability_names_the_violated_limit_and_value():
    low = np.array([[0.0, 0.0, -0.60]])  # far too low: legs too long
    ik = K.inverse(PROTO, low)
    r = K.reachability(PROTO, ik)
    assert not r.reachable[0]
    assert r.reason[0].split(":")[0] in ("stage_travel", "leg_length", "laser_range")
    assert "mm" in r.reason[0]
    high = np.array([[0.0, 0.0, -0.10]])
    r = K.reachability(PROTO, K.inverse(PROTO, high))
    assert not r.reachable[0] and r.reason[0]
    z = np.array([[0.2, 0.0, 0.0]])  # beyond the 150 mm stage travel
    r = K.reachability(PROTO, K.forward(PROTO, z))
    assert r.reason[0].startswith("stage_travel: z_a = 200.000 mm")


def test_leg_sensitivity_matches_finite_differences():
    z = np.array([[0.02, -0.03, 0.01]])
    pose = K.forward(PROTO, z)
    S = K.tip_sensitivity_to_legs(pose)[0]
    for k in range(3):
        legs = pose.legs.copy()
        legs[0, k] += 1e-7
        t1, _ = K.trilaterate(pose.pivots, legs)
        np.testing.assert_allclose((t1[0] - pose.tip[0]) / 1e-7, S[:, k], atol=1e-5)


def test_trilateration_leg_gain_is_a_constant_of_the_tetrahedron():
    # A has rows a_i = R u_i, so A^-1 = R U^-1... its singular values are those of U^-1:
    # the same 1/sigma_min(U) at every pose (the beams keep their mutual angles).
    expected = 1 / np.linalg.svd(PROTO.beam_directions_body(), compute_uv=False).min()
    pose = K.forward(PROTO, np.random.default_rng(4).uniform(-0.1, 0.1, (300, 3)))
    gains = np.linalg.svd(K.tip_sensitivity_to_legs(pose), compute_uv=False)[:, 0]
    np.testing.assert_allclose(gains, expected, rtol=1e-9)


def test_sequential_sensitivity_matches_finite_differences():
    z = np.array([[0.0, 0.04, -0.03]])
    pose = K.forward(PROTO, z)
    S = K.tip_sensitivity_sequential(PROTO, pose, 0)[0]
    for k in range(3):
        legs = pose.legs.copy()
        legs[0, k] += 1e-8
        zs, _ = K.sequential_pivot_heights(PROTO, 0, z[0, 0], legs, z)
        tip, _ = K.trilaterate(K.pivot_points(PROTO, zs), legs)
        np.testing.assert_allclose((tip[0] - pose.tip[0]) / 1e-8, S[:, k], rtol=2e-5, atol=1e-5)
