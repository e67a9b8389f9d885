"""Tip estimators of the micro-CMM: measured stage heights + laser readings -> tip.

Three estimators, vectorised over N points (SI units). Each takes the machine
(nominal geometry), the three stage readings ``z_stage`` (N, 3) [m] and the three
laser readings ``laser`` (N, 3) [m] (leg l_i = r_i + d_i) and returns an
:class:`Estimate`.

``trilateration``
    Pivot heights are the stage readings; the tip is the intersection of the
    three spheres |T - P_i| = l_i (thesis eqs 12-22, robust closed form). The
    beam angles beta are not used.

``sequential``
    The thesis's movement algorithm (Ch. 5.3.1, eqs 4-9): one stage k is
    stationary and its reading is trusted; the other two pivot heights follow
    from the law of cosines, D_kj^2 = l_k^2 + l_j^2 - 2 l_k l_j cos(beta_kj),
    taking of the two roots the one nearest the stage reading. Then
    trilateration. Ill-conditioned where the pivots are nearly level (the gain
    dz_j/dD_kj = D_kj / ((P_j - P_k) . H_j) is ~50 at the prototype's centre and
    infinite for vertical pivot lines at level pivots).

``fused``
    Weighted least squares using all six measurements and the rigid geometry
    at once (metrological redundancy). The six measured quantities (z_i, l_i)
    and the uncertain geometry (pivot offsets eps_i, beam angles beta_p) are
    adjusted to the nearest point, in the metric of their covariance C, that
    satisfies the three rigid-body conditions

        g_p = |P_i - P_j|^2 - (l_i^2 + l_j^2 - 2 l_i l_j cos beta_p) = 0,
        P_i = G_i + eps_i + z_i H_i,   p = (i, j) in (ab, bc, ca),

    (a Gauss-Helmert / conditional adjustment, iterated: x <- m - C B^T
    (B C B^T)^-1 (g(x) + B (m - x))), and the tip is trilaterated from the
    adjusted values. Equivalent to Gauss-Newton on the tip with the residuals
    [z_meas - z(T), l_meas - l(T)] of the inverse kinematics, but needs no
    inner kinematic solve. Covariance: J_T (C - C B^T (B C B^T)^-1 B C) J_T^T,
    the (J^T W J)^-1 of the linearised problem; it is the best linear unbiased
    estimate, so its covariance is never larger than the trilateration's or
    the sequential's (Loewner order). ``chi2`` (3 degrees of freedom) checks
    the measurements against the geometry.

Observation-error vector used by the Jacobians (18 entries, this order):
``stage_z`` a,b,c | ``leg`` a,b,c | ``pivot_x`` a,b,c | ``pivot_y`` a,b,c |
``pivot_z`` a,b,c | ``beta`` ab,bc,ca.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.kinematics import PAIRS, _pair_index, _sequential_c, _trilat_c  # shared component-first cores
from analysis.machine import Machine

VARIABLES = ("stage_z", "leg", "pivot_x", "pivot_y", "pivot_z", "beta")
NVAR = 18
ESTIMATORS = ("trilateration", "sequential", "fused")
_FLOOR_VAR = 1e-30  # variance floor [m^2 or rad^2]: keeps B C B^T invertible


@dataclass
class Estimate:
    """Result of an estimator for N points (SI)."""

    tip: np.ndarray  # (N, 3) [m]
    z: np.ndarray  # pivot heights used (N, 3) [m]
    legs: np.ndarray  # legs used (N, 3) [m] (adjusted ones for fused)
    ok: np.ndarray  # (N,) bool: solution exists (no clamped root)
    cov: np.ndarray | None = None  # (N, 3, 3) [m^2], fused only
    chi2: np.ndarray | None = None  # (N,), fused only: 3 degrees of freedom
    iterations: int = 0


@dataclass
class FusedWeights:
    """Standard uncertainties the fused estimator weights with (SI).

    Arrays broadcast to the shapes given (a leading N axis is allowed).
    """

    stage_z: np.ndarray  # (3,) [m]
    leg: np.ndarray  # (3,) [m]
    pivot: np.ndarray  # (3 legs, 3 xyz) [m]
    beta: np.ndarray  # (3,) [rad]
    tip: np.ndarray | None = None  # (3,) [m]: probe, added to the covariance only

    def variances(self, n: int) -> np.ndarray:
        """Variance per observation (18, n) in the VARIABLES order."""
        z = np.broadcast_to(np.asarray(self.stage_z, float), (n, 3))
        l = np.broadcast_to(np.asarray(self.leg, float), (n, 3))
        p = np.broadcast_to(np.asarray(self.pivot, float), (n, 3, 3))
        b = np.broadcast_to(np.asarray(self.beta, float), (n, 3))
        s = np.concatenate([z, l, p[:, :, 0], p[:, :, 1], p[:, :, 2], b], axis=1)
        return np.maximum(s.T ** 2, _FLOOR_VAR)


def legs_from_laser(machine: Machine, laser) -> np.ndarray:
    return np.atleast_2d(np.asarray(laser, float)) + machine.d[None]


# --------------------------------------------------------------------------
# Cores on component-first arrays: P (3 legs, 3 xyz, n), l (3, n). Used by the
# public functions and by the Monte-Carlo (per-trial geometry).
# --------------------------------------------------------------------------
def _pivots_c(G, H, z):
    """P (3, 3, n) from line points G (3, 3[, n]), directions H (3, 3), heights z (3, n)."""
    Gc = G if G.ndim == 3 else G[..., None]
    return Gc + H[..., None] * z[:, None, :]


def _solve3_c(S, r):
    """Solve S x = r for S (3, 3, n), r (3, n) by cofactors."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, i = S[2, 0], S[2, 1], S[2, 2]
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    x0 = (r[0] * A + r[1] * (c * h - b * i) + r[2] * (b * f - c * e)) / det
    x1 = (r[0] * B + r[1] * (a * i - c * g) + r[2] * (c * d - a * f)) / det
    x2 = (r[0] * C + r[1] * (b * g - a * h) + r[2] * (a * e - b * d)) / det
    return np.stack([x0, x1, x2])


def _conditions_c(x, G, H):
    """Conditions g (3, n) and their Jacobian B (3, 18, n) at x (18, n)."""
    n = x.shape[1]
    z, l, beta = x[0:3], x[3:6], x[15:18]
    eps = np.stack([x[6:9], x[9:12], x[12:15]], axis=1)  # (3 legs, 3 xyz, n)
    Gc = G if G.ndim == 3 else G[..., None]
    P = Gc + eps + H[..., None] * z[:, None, :]
    g = np.empty((3, n))
    B = np.zeros((3, NVAR, n))
    cb, sb = np.cos(beta), np.sin(beta)
    for p, (i, j) in enumerate(PAIRS):
        w = P[i] - P[j]
        g[p] = (w * w).sum(0) - (l[i] * l[i] + l[j] * l[j] - 2 * l[i] * l[j] * cb[p])
        B[p, i] = 2 * (w * H[i][:, None]).sum(0)
        B[p, j] = -2 * (w * H[j][:, None]).sum(0)
        B[p, 3 + i] = -2 * (l[i] - l[j] * cb[p])
        B[p, 3 + j] = -2 * (l[j] - l[i] * cb[p])
        for c in range(3):
            B[p, 6 + 3 * c + i] = 2 * w[c]
            B[p, 6 + 3 * c + j] = -2 * w[c]
        B[p, 15 + p] = -2 * l[i] * l[j] * sb[p]
    return g, B, P


def _fused_c(G, H, beta, zm, lm, var, eps_obs=None, iters: int = 8, tol: float = 1e-15, chi2: bool = True):
    """Conditional adjustment of (z, l, eps, beta); returns (x, tip, ok, chi2, its).

    G (3, 3[, n]) nominal line points, beta (3[, n]) observed beam angles, zm, lm
    (3, n) readings, var (18, n) or (18, 1) variances, eps_obs (3 legs, 3 xyz[, n])
    observed pivot offsets (default 0). Exploits the sparsity of B (each
    condition touches two legs and one angle) instead of dense (3, 18) products;
    ``_conditions_c`` is the dense reference the tests compare with.
    Iterates x <- m - C B^T (B C B^T)^-1 (g(x) + B (m - x)) until the largest
    step is below ``tol`` (convergence is linear with a rate ~ the relative
    size of the corrections, ~1e-3 here: 4-5 iterations reach 1e-16 m).
    """
    n = zm.shape[1]
    Gc = G if G.ndim == 3 else G[..., None]
    Cz, Cl, Cb = var[0:3], var[3:6], var[15:18]
    Ce = np.stack([var[6:9], var[9:12], var[12:15]], axis=1)  # (3 legs, 3 xyz, n|1)
    mz, ml = zm, lm
    me = np.zeros((3, 3, 1)) if eps_obs is None else (eps_obs if eps_obs.ndim == 3 else eps_obs[..., None])
    bb = np.asarray(beta, float)
    mb = bb if bb.ndim == 2 else bb[:, None]
    z, l = mz.copy(), ml.copy()
    e = np.broadcast_to(me, (3, 3, n)).copy()
    b = np.broadcast_to(mb, (3, n)).copy()
    Hc = H[..., None]
    its = 0

    def linearise():
        P = Gc + e + Hc * z[:, None, :]
        cb, sb = np.cos(b), np.sin(b)
        rows = []  # per pair: (i, j, g, czi, czj, cli, clj, cei (3,n), cb)
        for p, (i, j) in enumerate(PAIRS):
            w = P[i] - P[j]
            g = (w * w).sum(0) - (l[i] * l[i] + l[j] * l[j] - 2 * l[i] * l[j] * cb[p])
            czi = 2 * (w * Hc[i]).sum(0)
            czj = -2 * (w * Hc[j]).sum(0)
            cli = -2 * (l[i] - l[j] * cb[p])
            clj = -2 * (l[j] - l[i] * cb[p])
            rows.append((i, j, g, czi, czj, cli, clj, 2 * w, -2 * l[i] * l[j] * sb[p]))
        return P, rows

    def system(rows):
        dz, dl, de, db = mz - z, ml - l, me - e, mb - b
        coef = {}  # (pair, leg) -> (cz, cl, ce)
        S = np.empty((3, 3, n))
        r = np.empty((3, n))
        for p, (i, j, g, czi, czj, cli, clj, w2, cbp) in enumerate(rows):
            coef[p, i] = (czi, cli, w2)
            coef[p, j] = (czj, clj, -w2)
            r[p] = (g + czi * dz[i] + czj * dz[j] + cli * dl[i] + clj * dl[j]
                    + (w2 * (de[i] - de[j])).sum(0) + cbp * db[p])
            S[p, p] = (czi * czi * Cz[i] + czj * czj * Cz[j] + cli * cli * Cl[i] + clj * clj * Cl[j]
                       + (w2 * w2 * (Ce[i] + Ce[j])).sum(0) + cbp * cbp * Cb[p])
        for p, q in ((0, 1), (1, 2), (0, 2)):
            k = ({PAIRS[p][0], PAIRS[p][1]} & {PAIRS[q][0], PAIRS[q][1]}).pop()
            a, c = coef[p, k], coef[q, k]
            S[p, q] = S[q, p] = a[0] * c[0] * Cz[k] + a[1] * c[1] * Cl[k] + (a[2] * c[2] * Ce[k]).sum(0)
        return S, r, coef

    for its in range(1, iters + 1):
        _, rows = linearise()
        S, r, coef = system(rows)
        lam = _solve3_c(S, r)
        sz, sl, se = np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, 3, n))
        for (p, k), (cz, cl, ce) in coef.items():
            sz[k] += cz * lam[p]
            sl[k] += cl * lam[p]
            se[k] += ce * lam[p]
        z_new, l_new = mz - Cz * sz, ml - Cl * sl
        e_new = me - Ce * se
        b_new = mb - Cb * np.stack([rows[p][8] for p in range(3)]) * lam
        step = np.maximum(np.maximum(np.abs(z_new - z).max(0), np.abs(l_new - l).max(0)),
                          np.maximum(np.abs(e_new - e).max(axis=(0, 1)), np.abs(b_new - b).max(0)))
        z, l, e, b = z_new, l_new, e_new, b_new
        if np.all(step < tol):
            break
    if chi2:
        P, rows = linearise()
        S, r, _ = system(rows)
        chi2 = (r * _solve3_c(S, r)).sum(0)
    else:
        P, chi2 = Gc + e + Hc * z[:, None, :], None
    tip, ok = _trilat_c(P, l)
    x = np.concatenate([z, l, e[:, 0], e[:, 1], e[:, 2], b])
    ok &= np.all(np.isfinite(x), axis=0)
    return x, tip, ok, chi2, its


# --------------------------------------------------------------------------
# Public estimators
# --------------------------------------------------------------------------
def _inputs(machine, z_stage, laser):
    z = np.atleast_2d(np.asarray(z_stage, float))
    l = legs_from_laser(machine, laser)
    if z.shape != l.shape or z.shape[1] != 3:
        raise ValueError(f"z_stage {z.shape} and laser {l.shape} must both be (N, 3)")
    return z, l


def trilateration(machine: Machine, z_stage, laser) -> Estimate:
    """Tip from the stage readings (pivot heights) and the lasers (thesis eqs 12-22)."""
    z, l = _inputs(machine, z_stage, laser)
    P = _pivots_c(machine.G, machine.H, z.T)
    tip, ok = _trilat_c(P, l.T)
    return Estimate(tip=tip.T.copy(), z=z.copy(), legs=l, ok=ok)


def sequential(machine: Machine, z_stage, laser, stationary: int = 0) -> Estimate:
    """Thesis's movement algorithm: law of cosines from one stationary stage, then trilateration.

    Only ``z_stage[:, stationary]`` is trusted; the other two readings only
    choose between the two roots of each quadratic (nearest wins).
    """
    z, l = _inputs(machine, z_stage, laser)
    if stationary not in (0, 1, 2):
        raise ValueError(f"stationary stage must be 0, 1 or 2 (a, b, c), got {stationary!r}")
    zs, ok = _sequential_c(machine.G, machine.H, machine.cos_beta, stationary, z[:, stationary], l.T, z.T)
    P = _pivots_c(machine.G, machine.H, zs)
    tip, ok_t = _trilat_c(P, l.T)
    return Estimate(tip=tip.T.copy(), z=zs.T.copy(), legs=l, ok=ok & ok_t)


def betas(machine: Machine) -> np.ndarray:
    return np.array([machine.beta_ab, machine.beta_bc, machine.beta_ca])


def fused(machine: Machine, z_stage, laser, weights: FusedWeights, iters: int = 8) -> Estimate:
    """Weighted least squares on all six measurements with the rigid geometry.

    ``weights`` gives the standard uncertainties of the stage readings, the
    legs, the pivot coordinates and the beam angles (see FusedWeights; build
    one from a budget with ``uncertainty.fused_weights``). Returns the tip, the
    adjusted pivot heights and legs, the covariance of the tip (including
    ``weights.tip``, the probe) and chi2 (3 dof).
    """
    z, l = _inputs(machine, z_stage, laser)
    n = z.shape[0]
    var = weights.variances(n)
    x, tip, ok, chi2, its = _fused_c(machine.G, machine.H, betas(machine), z.T, l.T, var, iters=iters)
    J = _tip_jacobian_c(machine.H, _pivots_c(machine.G, machine.H, x[0:3]) + _eps_c(x), tip, x[3:6])
    Q = np.einsum("avn,vn,bvn->abn", J, var, J)
    _, B, _ = _conditions_c(x, machine.G, machine.H)
    CBt = B * var[None]
    S = np.einsum("pvn,qvn->pqn", CBt, B)
    JCBt = np.einsum("avn,pvn->apn", J, CBt)  # (3, 3, n)
    Sinv = _inv3_c(S)
    cov = Q - np.einsum("apn,pqn,bqn->abn", JCBt, Sinv, JCBt)
    cov = np.moveaxis(cov, -1, 0)
    if weights.tip is not None:
        t = np.broadcast_to(np.asarray(weights.tip, float), (n, 3))
        cov = cov + np.einsum("ni,ij->nij", t ** 2, np.eye(3))
    return Estimate(tip=tip.T.copy(), z=x[0:3].T.copy(), legs=x[3:6].T.copy(), ok=ok, cov=cov,
                    chi2=chi2, iterations=its)


def _eps_c(x):
    return np.stack([x[6:9], x[9:12], x[12:15]], axis=1)


def _inv3_c(S):
    n = S.shape[-1]
    out = np.empty_like(S)
    for c in range(3):
        e = np.zeros((3, n))
        e[c] = 1.0
        out[:, c] = _solve3_c(S, e)
    return out


# --------------------------------------------------------------------------
# Jacobians of the estimators with respect to the 18 observation errors
# --------------------------------------------------------------------------
def _tip_jacobian_c(H, P, T, l):
    """d tip / d (z, l, eps, beta) of the trilateration, (3, 18, n).

    From |T - P_i|^2 = l_i^2:  a_i . dT = a_i . dP_i - dl_i with a_i = (P_i - T)/l_i,
    dP_i = H_i dz_i + deps_i, so dT = A^-1 (diag(a_i . dP_i) - dl).
    """
    n = T.shape[1]
    a = (P - T[None]) / l[:, None, :]  # (3 legs, 3 xyz, n)
    A = a  # rows a_i: A[i, c]
    Ainv = _inv3_c(A)  # (3 xyz, 3 legs, n)
    J = np.zeros((3, NVAR, n))
    for i in range(3):
        aH = (a[i] * H[i][:, None]).sum(0)
        J[:, i] = Ainv[:, i] * aH
        J[:, 3 + i] = -Ainv[:, i]
        for c in range(3):
            J[:, 6 + 3 * c + i] = Ainv[:, i] * a[i, c]
    return J


def jacobian(machine: Machine, estimator: str, z, legs, tip, stationary: int = 0,
             weights: FusedWeights | None = None, variances=None) -> np.ndarray:
    """d(estimated tip)/d(observation errors), (N, 3, 18), at consistent (z, legs, tip).

    Analytic implicit-function derivatives (no finite differences):
    trilateration from the sphere equations; sequential adds the law-of-
    cosines heights, dz_j = [dD^2/2 - w.(deps_j - H_k dz_k - deps_k)] / (w.H_j)
    with w = P_j - P_k (infinite where w.H_j = 0: level pivots on vertical
    lines); fused is J_T (I - C B^T (B C B^T)^-1 B) with the weights' C.
    """
    z = np.atleast_2d(np.asarray(z, float)).T
    l = np.atleast_2d(np.asarray(legs, float)).T
    T = np.atleast_2d(np.asarray(tip, float)).T
    n = z.shape[1]
    G, H = machine.G, machine.H
    P = _pivots_c(G, H, z)
    JT = _tip_jacobian_c(H, P, T, l)
    if estimator == "trilateration":
        return np.moveaxis(JT, -1, 0)
    if estimator == "sequential":
        k = stationary
        Z = np.zeros((3, NVAR, n))  # d z_used / d observations
        Z[k, k] = 1.0
        cb = machine.cos_beta
        sb = np.sin(betas(machine))
        for j in range(3):
            if j == k:
                continue
            p = _pair_index(k, j)
            w = P[j] - P[k]
            den = (w * H[j][:, None]).sum(0)
            row = np.zeros((NVAR, n))
            # dD^2 / 2
            row[3 + k] = l[k] - l[j] * cb[p]
            row[3 + j] = l[j] - l[k] * cb[p]
            row[15 + p] = l[k] * l[j] * sb[p]
            # - w . (deps_j - H_k dz_k - deps_k)
            row[k] += (w * H[k][:, None]).sum(0)
            for c in range(3):
                row[6 + 3 * c + j] -= w[c]
                row[6 + 3 * c + k] += w[c]
            with np.errstate(divide="ignore", invalid="ignore"):
                Z[j] = row / den
        # chain: d tip = JT[:, z] Z + JT[:, non-z]
        out = np.einsum("aun,uvn->avn", JT[:, 0:3], Z)
        out[:, 3:] += JT[:, 3:]
        return np.moveaxis(out, -1, 0)
    if estimator == "fused":
        if variances is None:
            if weights is None:
                raise ValueError("the fused estimator's Jacobian needs its weights")
            variances = weights.variances(n)
        var = np.broadcast_to(variances, (NVAR, n))
        x = np.concatenate([z, l, np.zeros((9, n)), np.broadcast_to(betas(machine)[:, None], (3, n))])
        _, B, _ = _conditions_c(x, G, H)
        CBt = B * var[None]
        S = np.einsum("pvn,qvn->pqn", CBt, B)
        JCBt = np.einsum("avn,pvn->apn", JT, CBt)
        K = np.einsum("apn,pqn->aqn", JCBt, _inv3_c(S))
        out = JT - np.einsum("aqn,qvn->avn", K, B)
        return np.moveaxis(out, -1, 0)
    raise ValueError(f"unknown estimator {estimator!r}; known: {', '.join(ESTIMATORS)}")


def estimate(machine: Machine, name: str, z_stage, laser, stationary: int = 0,
             weights: FusedWeights | None = None) -> Estimate:
    """Dispatch by name: 'trilateration', 'sequential' or 'fused'."""
    if name == "trilateration":
        return trilateration(machine, z_stage, laser)
    if name == "sequential":
        return sequential(machine, z_stage, laser, stationary)
    if name == "fused":
        if weights is None:
            raise ValueError("the fused estimator needs weights (uncertainty.fused_weights(budget, ...))")
        return fused(machine, z_stage, laser, weights)
    raise ValueError(f"unknown estimator {name!r}; known: {', '.join(ESTIMATORS)}")
