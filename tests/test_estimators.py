"""Tests of the three tip estimators (analysis/estimators.py)."""
import copy

import numpy as np
import pytest

from analysis import estimators as E
from analysis import kinematics as K
from analysis import uncertainty as U
from analysis.machine import load_machine


@pytest.fixture(scope="module")
def proto():
    return load_machine("thesis_prototype")


@pytest.fixture(scope="module")
def rec():
    return load_machine("recommended")


def envelope_points(machine, n, seed=0):
    rng = np.random.default_rng(seed)
    c = np.asarray(machine.envelope_centre)
    pts = c + (rng.random((n, 3)) - 0.5) * machine.envelope_size
    pts[0] = c
    return pts


def weights(sz=1e-4, sl=5e-5, sp=3e-5, sb=5e-4):
    return E.FusedWeights(stage_z=np.full(3, sz), leg=np.full(3, sl), pivot=np.full((3, 3), sp), beta=np.full(3, sb))


@pytest.mark.parametrize("preset", ["thesis_prototype", "recommended"])
def test_noise_free_data_give_the_true_tip(preset):
    m = load_machine(preset)
    pts = envelope_points(m, 300)
    pose = K.inverse(m, pts)
    assert pose.converged.all()
    tri = E.trilateration(m, pose.z, pose.laser)
    assert tri.ok.all() and np.abs(tri.tip - pts).max() < 1e-9
    fu = E.fused(m, pose.z, pose.laser, weights())
    assert fu.ok.all() and np.abs(fu.tip - pts).max() < 1e-9
    assert np.abs(fu.z - pose.z).max() < 1e-9 and np.abs(fu.legs - pose.legs).max() < 1e-9
    for k in range(3):
        seq = E.sequential(m, pose.z, pose.laser, stationary=k)
        # Where the law of cosines has a double root (level pivots on vertical lines)
        # the sequential estimator is singular; everywhere else it is exact.
        P = pose.pivots
        gap = np.min([np.abs(np.einsum("ni,i->n", P[:, j] - P[:, k], m.H[j])) for j in range(3) if j != k], axis=0)
        good = gap > 1e-3
        assert good.sum() > 250
        assert np.abs(seq.tip[good] - pts[good]).max() < 1e-9
        assert np.abs(seq.z[good] - pose.z[good]).max() < 1e-9


def test_cores_match_kinematics(proto):
    pts = envelope_points(proto, 200, seed=3)
    pose = K.inverse(proto, pts)
    tip, _ = K.trilaterate(pose.pivots, pose.legs)
    assert np.abs(E.trilateration(proto, pose.z, pose.laser).tip - tip).max() < 1e-12
    zk, _ = K.sequential_pivot_heights(proto, 1, pose.z[:, 1] + 1e-5, pose.legs, pose.z)
    zs = E.sequential(proto, pose.z + np.array([0, 1e-5, 0]), pose.laser, stationary=1).z
    assert np.abs(zk - zs).max() < 1e-9


def test_fused_with_only_stage_information_is_forward_kinematics(proto):
    """Legs with a huge sigma: the fused tip must be the FK tip of the stage readings."""
    pts = envelope_points(proto, 50, seed=4)
    pose = K.inverse(proto, pts)
    rng = np.random.default_rng(1)
    z_meas = pose.z + rng.normal(0, 1e-4, pose.z.shape)
    laser = pose.laser + rng.normal(0, 1e-4, pose.z.shape)
    fu = E.fused(proto, z_meas, laser, E.FusedWeights(stage_z=np.full(3, 1e-6), leg=np.full(3, 10.0),
                                                      pivot=np.zeros((3, 3)), beta=np.zeros(3)))
    fk = K.forward(proto, z_meas)
    assert np.abs(fu.tip - fk.tip).max() < 1e-9


def _fd_jacobian(m, est, nom, p, wv, h=1e-7):
    fd = np.zeros((3, 21))
    for v in range(21):
        d = np.zeros((21, 2))
        d[v, 0], d[v, 1] = h, -h
        e, _ = U.tip_errors(m, est, nom.z[p], nom.legs[p], nom.points[p], d, 0, None if wv is None else wv[:, p:p + 1])
        fd[:, v] = (e[:, 0] - e[:, 1]) / (2 * h)
    return fd


@pytest.mark.parametrize("est", E.ESTIMATORS)
def test_analytic_jacobians_match_finite_differences(proto, est):
    c = np.asarray(proto.envelope_centre)
    pts = np.array([c + [0.04, -0.03, 0.02], c + [-0.045, 0.045, -0.045], c + [0.03, 0.04, 0.0]])
    nom = U.nominal(proto, pts)
    wv = np.broadcast_to(np.r_[np.full(3, 1e-8), np.full(3, 3e-9), np.full(9, 1e-9), np.full(3, 1e-7)][:, None],
                         (18, 3)).copy()
    S = U.sensitivity(proto, nom, est, 0, wv if est == "fused" else None)
    for p in range(3):
        fd = _fd_jacobian(proto, est, nom, p, wv)
        assert np.abs(S[p] - fd).max() < 1e-6 * max(1.0, np.abs(S[p]).max())


def _loewner_ge(A, B, rel=1e-9):
    """A >= B in the Loewner order (A - B positive semidefinite)."""
    w = np.linalg.eigvalsh(A - B)
    return w.min() >= -rel * np.abs(np.linalg.eigvalsh(A)).max()


def test_fused_covariance_shrinks_versus_each_input_set(proto):
    """Fused <= trilateration, sequential, stages alone (FK), lasers alone."""
    pts = envelope_points(proto, 20, seed=7)
    pose = K.inverse(proto, pts)
    w = weights()
    fu = E.fused(proto, pose.z, pose.laser, w)
    var = w.variances(len(pts))
    Cm = np.diag(var[:, 0])
    nom = U.nominal(proto, pts)
    for name in ("trilateration", "sequential"):
        S = E.jacobian(proto, name, pose.z, pose.legs, pts)
        C = np.einsum("nav,v,nbv->nab", S, var[:, 0], S)
        for i in range(len(pts)):
            assert _loewner_ge(C[i], fu.cov[i]), (name, i)
    # Stages alone: forward kinematics from z (differentiated numerically here, independently
    # of the estimators' code), with the uncertain pivots and betas.
    h = 1e-7
    for i in range(5):
        J = np.zeros((3, 18))
        for v in range(18):
            if 3 <= v < 6:
                continue  # legs are not used by FK
            out = []
            for s in (h, -h):
                dm = copy.deepcopy(proto)
                z = pose.z[i].copy()
                if v < 3:
                    z[v] += s
                elif v < 15:
                    leg, ax = (v - 6) % 3, (v - 6) // 3
                    pl = dm.pivot_lines[leg]
                    if ax == 0:
                        pl.g += s
                    elif ax == 1:
                        pl.m += s
                    else:  # a pure z offset of the pivot: shift along the line, undo its x/y part
                        z[leg] += s
                        pl.g -= pl.h * s
                        pl.m -= pl.n * s
                else:
                    attr = ("beta_ab", "beta_bc", "beta_ca")[v - 15]
                    setattr(dm, attr, getattr(dm, attr) + s)
                out.append(K.forward(dm, z[None]).tip[0])
            J[:, v] = (out[0] - out[1]) / (2 * h)
        C_fk = J @ Cm @ J.T
        assert _loewner_ge(C_fk, fu.cov[i], rel=1e-6), i
    # Lasers alone: the fused estimator told the stage readings are worthless.
    wl = weights(sz=10.0)
    lo = E.fused(proto, pose.z, pose.laser, wl)
    for i in range(len(pts)):
        assert _loewner_ge(lo.cov[i], fu.cov[i])
        assert np.trace(lo.cov[i]) > 2 * np.trace(fu.cov[i])
    del nom


def test_fused_chi2_is_chi2_with_3_dof(proto):
    """With noise matching the weights, chi2 has mean 3 and variance 6."""
    c = np.asarray(proto.envelope_centre) + [0.02, -0.01, 0.03]
    n = 20000
    pose = K.inverse(proto, np.repeat(c[None], n, axis=0))
    rng = np.random.default_rng(11)
    sz, sl = 2e-5, 1e-5
    w = E.FusedWeights(stage_z=np.full(3, sz), leg=np.full(3, sl), pivot=np.zeros((3, 3)), beta=np.zeros(3))
    fu = E.fused(proto, pose.z + rng.normal(0, sz, (n, 3)), pose.laser + rng.normal(0, sl, (n, 3)), w)
    assert abs(fu.chi2.mean() - 3) < 0.1
    assert abs(fu.chi2.var() - 6) < 0.6
    # ... and the tip errors scatter as the reported covariance says.
    err = fu.tip - c
    emp = np.cov(err.T)
    assert np.allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(fu.cov[0])), rtol=0.03)


def test_bad_inputs(proto):
    with pytest.raises(ValueError, match="must both be"):
        E.trilateration(proto, np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="stationary"):
        E.sequential(proto, np.zeros((1, 3)), np.full((1, 3), 0.11), stationary=3)
    with pytest.raises(ValueError, match="unknown estimator"):
        E.estimate(proto, "magic", np.zeros((1, 3)), np.full((1, 3), 0.11))
    with pytest.raises(ValueError, match="weights"):
        E.estimate(proto, "fused", np.zeros((1, 3)), np.full((1, 3), 0.11))


def test_fused_covariance_from_a_budget_equals_the_analytical_model(proto):
    """The estimator's own covariance (weights from table6) is the AM of the fused estimator."""
    pts = envelope_points(proto, 6, seed=8)
    pose = K.inverse(proto, pts)
    w = U.fused_weights("table6", pose.laser)
    fu = E.fused(proto, pose.z, pose.laser, w)
    am = U.analytical(proto, "table6", pts, "fused")
    assert np.allclose(fu.cov, am.cov, rtol=1e-8, atol=1e-20)
