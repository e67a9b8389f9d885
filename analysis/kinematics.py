"""Kinematics of the tetrahedral micro-CMM, vectorised over N points (SI units).

The mechanism: a rigid tetrahedron of three beams meets at the probe tip T. Beam i
has unit direction a_i = R u_i (u_i in the tetrahedron frame, fixed mutual angles
beta_ij) and slides through a runner block on the spherical joint whose pivot P_i
moves on the stage line P_i(z_i) = G_i + z_i H_i. Leg length l_i = |P_i - T|,
laser reading r_i = l_i - d_i. Closure: P_i = T + l_i a_i for i = a, b, c.

Forward kinematics (stage heights z -> pose): the pivots are known, so the legs
solve the three law-of-cosines equations D_ij^2 = l_i^2 + l_j^2 - 2 l_i l_j cos b_ij
(the perspective-three-point problem; up to four real roots). Newton from equal
legs selects the assembly branch of the machine (tip below the pivots, all legs
positive); ``forward`` checks the result by rebuilding the rigid body and flags
points that did not converge. The tip then follows from trilateration.

Inverse kinematics (tip -> stage heights): the beam through T must meet stage line
i, so a_i lies in the plane spanned by the line direction and T. With a_i =
cos(psi_i) e1_i + sin(psi_i) e2_i in that plane, the three angle constraints
a_i . a_j = cos b_ij are three equations in (psi_a, psi_b, psi_c), solved by a
batched Newton from the reference pose (no fsolve, no per-point Python).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.machine import Machine

PAIRS = ((0, 1), (1, 2), (2, 0))  # (a,b), (b,c), (c,a): order of cos_beta


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _inv3(m):
    """Batched inverse of (..., 3, 3) by cofactors (fast for many small matrices)."""
    a, b, c = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    d, e, f = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    g, h, i = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    inv = np.empty_like(m)
    inv[..., 0, 0], inv[..., 1, 0], inv[..., 2, 0] = A, B, C
    inv[..., 0, 1], inv[..., 1, 1], inv[..., 2, 1] = -(b * i - c * h), a * i - c * g, -(a * h - b * g)
    inv[..., 0, 2], inv[..., 1, 2], inv[..., 2, 2] = b * f - c * e, -(a * f - c * d), a * e - b * d
    return inv / det[..., None, None], det


def pivot_points(machine: Machine, z) -> np.ndarray:
    """Pivot positions P_i(z_i) [m], shape (N, 3 legs, 3 xyz)."""
    z = np.atleast_2d(np.asarray(z, dtype=float))
    return machine.G[None] + z[..., None] * machine.H[None]


# --------------------------------------------------------------------------
# Direct model: tip from pivots and legs (thesis eqs 12-22), two forms
# --------------------------------------------------------------------------
# Component-first cores: P (3 legs, 3 xyz, n), l (3, n). The (N, ...) functions below
# wrap them; the Monte-Carlo calls them directly with per-trial geometry.
def _pair_index(i: int, j: int) -> int:
    for p, (a, b) in enumerate(PAIRS):
        if {a, b} == {i, j}:
            return p
    raise ValueError((i, j))


def _trilat_c(P, l):
    """Tip (3, n) and ok (n,) from pivots P (3, 3, n) and legs l (3, n)."""
    pa, pb, pc = P[0], P[1], P[2]
    ab = pb - pa
    d = np.sqrt(ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2])
    ex = ab / d
    ac = pc - pa
    i = ex[0] * ac[0] + ex[1] * ac[1] + ex[2] * ac[2]
    t = ac - i * ex
    j = np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    ey = t / j
    ez = np.stack([ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2], ex[0] * ey[1] - ex[1] * ey[0]])
    la2, lb2, lc2 = l[0] * l[0], l[1] * l[1], l[2] * l[2]
    x = (la2 - lb2 + d * d) / (2 * d)
    y = (la2 - lc2 + i * i + j * j - 2 * i * x) / (2 * j)
    h2 = la2 - x * x - y * y
    ok = h2 >= 0
    h = np.sqrt(np.maximum(h2, 0.0)) * -np.sign(ez[2])  # branch below the pivot plane
    return pa + x * ex + y * ey + h * ez, ok


def _sequential_c(G, H, cosb, k, zk, l, prior):
    """Pivot heights (3, n) by the law of cosines from stationary stage k.

    G (3, 3) or (3, 3, n) line points (with the pivot offsets), H (3, 3),
    cosb (3,) or (3, n), zk (n,), l (3, n), prior (3, n). Returns (z, ok).
    """
    n = l.shape[1]
    Gc = G if G.ndim == 3 else G[..., None]
    cb = np.asarray(cosb, float)
    cb = cb if cb.ndim == 2 else cb[:, None]
    Pk = Gc[k] + H[k][:, None] * zk[None]
    z = np.empty((3, n))
    z[k] = zk
    ok = np.ones(n, dtype=bool)
    for j in range(3):
        if j == k:
            continue
        c = cb[_pair_index(k, j)]
        d2 = l[k] * l[k] + l[j] * l[j] - 2 * l[k] * l[j] * c
        w = Gc[j] - Pk
        qa = H[j] @ H[j]
        qb = 2 * (w[0] * H[j, 0] + w[1] * H[j, 1] + w[2] * H[j, 2])
        qc = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] - d2
        disc = qb * qb - 4 * qa * qc
        ok &= disc >= 0
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (qb + np.where(qb >= 0, sq, -sq))
        with np.errstate(divide="ignore", invalid="ignore"):
            r1 = q / qa
            r2 = np.where(q != 0, qc / q, r1)
        z[j] = np.where(np.abs(r1 - prior[j]) <= np.abs(r2 - prior[j]), r1, r2)
    return z, ok


def trilaterate(pivots, legs):
    """Tip T [m] from pivots (N,3,3) and legs (N,3): robust closed form.

    Works in the frame of the pivot triangle, so it never divides by pivot height
    differences (the thesis's form does). Picks the branch below the pivot
    plane. Ill-conditioned only when T approaches the pivot plane (never on this
    machine: the tip hangs about 0.3 m below). Returns (tip, ok) where ok is
    False where the spheres do not intersect (the square root is clamped at 0).
    """
    P = np.asarray(pivots, dtype=float)
    l = np.asarray(legs, dtype=float)
    tip, ok = _trilat_c(P.transpose(1, 2, 0), l.T)
    return tip.T, ok


def trilaterate_thesis(pivots, legs):
    """Tip from pivots and legs exactly as thesis eqs (12)-(22) / Appendix B-1.

    Heights are taken relative to pivot a (as Appendix B does: z_a = 0). The
    extraction garbles two signs, fixed here by re-deriving from eqs (12)-(14):
    eq (20) is z = F + D y (the code's form), and in eq (22) v = 2DF + 2 x_a B -
    2AB - 2 y_a (the code's form; the text prints +2 y_i).
    Divides by the height differences z_b - z_a and z_c - z_a: singular when
    two pivots are level, badly conditioned near it (the machine's centre).
    Of the two roots of eq (22) the one with the tip below the pivots is taken
    (the thesis's code chooses with a hand-set flag ``p``).
    """
    P = np.asarray(pivots, dtype=float)
    l = np.asarray(legs, dtype=float)
    x1, y1, z1 = P[:, 0, 0], P[:, 0, 1], P[:, 0, 2]
    x2, y2 = P[:, 1, 0], P[:, 1, 1]
    x3, y3 = P[:, 2, 0], P[:, 2, 1]
    z2 = P[:, 1, 2] - z1
    z3 = P[:, 2, 2] - z1
    c1 = l[:, 0] ** 2 - x1**2 - y1**2
    c2 = l[:, 1] ** 2 - x2**2 - y2**2 - z2**2
    c3 = l[:, 2] ** 2 - x3**2 - y3**2 - z3**2
    c21, c31 = c2 - c1, c3 - c1
    x12, y12, x13, y13 = x1 - x2, y1 - y2, x1 - x3, y1 - y3
    with np.errstate(divide="ignore", invalid="ignore"):
        den = x12 / z2 - x13 / z3
        A = (c21 / (2 * z2) - c31 / (2 * z3)) / den
        B = (y12 / z2 - y13 / z3) / den
        D = y12 / z2 - B * x12 / z2
        F = A * x12 / z2 - c21 / (2 * z2)
        k = 1 + B**2 + D**2
        v = 2 * D * F + 2 * x1 * B - 2 * A * B - 2 * y1
        m = A**2 + F**2 - 2 * x1 * A - c1
        sq = np.sqrt(v * v - 4 * k * m)
        y = np.stack([(-v + sq) / (2 * k), (-v - sq) / (2 * k)])
    z = F + D * y + z1
    pick = np.argmin(np.where(np.isfinite(z), z, np.inf), axis=0)  # the root below
    cols = np.arange(y.shape[1])
    y, z = y[pick, cols], z[pick, cols]
    x = A - B * y
    return np.column_stack([x, y, z])


def sequential_pivot_heights(machine: Machine, stationary: int, z_stationary, legs, z_prior):
    """Pivot heights from the law of cosines relative to one stationary stage.

    Thesis Ch. 5.3.1 / eqs (4)-(9): with pivot k at known height z_k, the
    distance to pivot j is d_kj^2 = l_k^2 + l_j^2 - 2 l_k l_j cos b_kj, and z_j
    solves |G_j + z_j H_j - P_k|^2 = d_kj^2 (a quadratic: the thesis's
    ea/eb/ec in Appendix B-4). Of its two roots the one nearest ``z_prior``
    (the commanded height) is taken: the thesis's sign ambiguity made explicit.
    Roots use the cancellation-free quadratic formula.

    Conditioning: dz_j/dd_kj = d_kj / (|H_j|^2 (z_j - z_j*)) where z_j* is the
    height of closest approach (pivots about level): near the centre the two
    roots merge and a leg-length error is amplified ~ d/dz (about 50x at
    dz = 9 mm). A negative discriminant (noise at the merge) is clamped to 0
    and reported in ``ok``.

    Returns (z (N,3), ok (N,)).
    """
    l = np.atleast_2d(np.asarray(legs, dtype=float))
    n = l.shape[0]
    zk = np.broadcast_to(np.asarray(z_stationary, dtype=float), (n,))
    prior = np.broadcast_to(np.atleast_2d(np.asarray(z_prior, dtype=float)), (n, 3))
    z, ok = _sequential_c(machine.G, machine.H, machine.cos_beta, stationary, zk, l.T, prior.T)
    return z.T, ok


# --------------------------------------------------------------------------
# Forward kinematics
# --------------------------------------------------------------------------
@dataclass
class Pose:
    """Kinematic state of N configurations (SI)."""

    z: np.ndarray  # pivot heights (N, 3) [m]
    tip: np.ndarray  # probe tip (N, 3) [m]
    R: np.ndarray  # tetrahedron orientation, body -> machine (N, 3, 3)
    legs: np.ndarray  # l_i (N, 3) [m]
    pivots: np.ndarray  # P_i (N, 3, 3) [m]
    laser: np.ndarray  # r_i = l_i - d_i (N, 3) [m]
    tilt: np.ndarray  # angle of the probe axis from vertical (N,) [rad]
    swing: np.ndarray  # spherical-joint swing from the reference pose (N, 3) [rad]
    converged: np.ndarray  # (N,) bool


def _orientation(machine: Machine, tip, pivots, legs):
    """R with R u_i = (P_i - T)/l_i, from the body beam matrix (exact if consistent)."""
    Wc = (pivots - tip[:, None, :]) / legs[..., None]  # rows: beam directions a_i
    U = machine.beam_directions_body()  # rows u_i
    Uinv = np.linalg.inv(U.T)  # R U^T = W^T  ->  R = W^T (U^T)^-1
    return np.einsum("nji,jk->nik", Wc, Uinv)


def _reference_orientation(machine: Machine):
    cache = getattr(machine, "_ref_R_cache", None)
    key = (tuple(machine.reference_heights), machine.beta_ab, machine.beta_bc, machine.beta_ca,
           tuple((p.g, p.h, p.m, p.n, p.o) for p in machine.pivot_lines))
    if cache is not None and cache[0] == key:
        return cache[1]
    legs, _ = _solve_legs(machine, pivot_points(machine, np.asarray(machine.reference_heights)[None]))
    P = pivot_points(machine, np.asarray(machine.reference_heights)[None])
    tip, _ = trilaterate(P, legs)
    R = _orientation(machine, tip, P, legs)[0]
    object.__setattr__(machine, "_ref_R_cache", (key, R))
    return R


def _solve_cyclic3(J, F):
    """Solve J x = F for batched cyclic-sparse 3x3 J = [[a,b,0],[0,e,f],[g,0,i]].

    Both Newton systems here have this pattern (equation p couples unknowns p
    and p+1). J is given as (a, b, e, f, g, i), each an (N,) array.
    """
    a, b, e, f, g, i = J
    f0, f1, f2 = F
    det = a * e * i + b * f * g
    x0 = (e * i * f0 - b * i * f1 + b * f * f2) / det
    x1 = (f * g * f0 + a * i * f1 - a * f * f2) / det
    x2 = (-e * g * f0 + b * g * f1 + a * e * f2) / det
    return x0, x1, x2


def _solve_legs(machine: Machine, P, iters: int = 40, tol: float = 1e-14):
    """Newton on the three law-of-cosines equations for the legs (P3P).

    Each point iterates until its step is below ``tol`` [m]; converged points
    leave the active set so that a few hard points do not slow the batch.
    """
    n = P.shape[0]
    c = machine.cos_beta
    D2 = np.empty((3, n))
    for p, (i, j) in enumerate(PAIRS):
        diff = P[:, i] - P[:, j]
        D2[p] = _dot(diff, diff)
    l = np.empty((3, n))
    l[:] = np.sqrt(D2 / (2 - 2 * c[:, None])).mean(axis=0)[None]  # equal legs
    active = np.arange(n)  # indices into the full batch of the working set
    la, lb, lc = l[0].copy(), l[1].copy(), l[2].copy()
    d2 = D2
    for _ in range(iters):
        F = (la * la + lb * lb - 2 * c[0] * la * lb - d2[0],
             lb * lb + lc * lc - 2 * c[1] * lb * lc - d2[1],
             lc * lc + la * la - 2 * c[2] * lc * la - d2[2])
        J = (2 * (la - c[0] * lb), 2 * (lb - c[0] * la), 2 * (lb - c[1] * lc), 2 * (lc - c[1] * lb),
             2 * (la - c[2] * lc), 2 * (lc - c[2] * la))
        s0, s1, s2 = _solve_cyclic3(J, F)
        la, lb, lc = la - s0, lb - s1, lc - s2
        done = np.maximum(np.maximum(np.abs(s0), np.abs(s1)), np.abs(s2)) < tol
        if done.all():
            break
        if done.mean() > 0.5:  # write back the converged ones, shrink the working set
            l[0, active], l[1, active], l[2, active] = la, lb, lc
            keep = ~done
            active, la, lb, lc, d2 = active[keep], la[keep], lb[keep], lc[keep], d2[:, keep]
    l[0, active], l[1, active], l[2, active] = la, lb, lc
    l = l.T.copy()
    F = np.empty((n, 3))
    for p, (i, j) in enumerate(PAIRS):
        F[:, p] = l[:, i] ** 2 + l[:, j] ** 2 - 2 * l[:, i] * l[:, j] * c[p] - D2[p]
    ok = np.all(np.isfinite(l), axis=1) & np.all(l > 0, axis=1) & (np.abs(F).max(axis=1) < 1e-12)
    return l, ok


def _tilt_swing(machine: Machine, R, beams=None):
    """Probe tilt from vertical [rad] and joint swing from the reference pose [rad].

    The probe axis is the tetrahedron's z axis (third column of R). The swing of
    joint i is the angle between beam i now and at the reference pose.
    """
    tilt = np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0))
    Rref = _reference_orientation(machine)
    a_ref = machine.beam_directions_body() @ Rref.T  # rows
    if beams is None:
        beams = np.einsum("nij,kj->nki", R, machine.beam_directions_body())
    cosang = beams[:, :, 0] * a_ref[:, 0] + beams[:, :, 1] * a_ref[:, 1] + beams[:, :, 2] * a_ref[:, 2]
    swing = np.arccos(np.clip(cosang, -1.0, 1.0))
    return tilt, swing


def forward(machine: Machine, z) -> Pose:
    """Stage pivot heights z (N,3) [m] -> full pose of the machine."""
    z = np.atleast_2d(np.asarray(z, dtype=float))
    P = pivot_points(machine, z)
    legs, ok = _solve_legs(machine, P)
    tip, ok_t = trilaterate(P, legs)
    beams = (P - tip[:, None, :]) / legs[..., None]  # rows a_i = R u_i
    R = np.einsum("nji,jk->nik", beams, np.linalg.inv(machine.beam_directions_body().T))
    # Branch check: tip below all pivots (the machine's assembly mode).
    ok = ok & ok_t & np.all(tip[:, None, 2] < P[:, :, 2], axis=1)
    tilt, swing = _tilt_swing(machine, R, beams)
    return Pose(z=z, tip=tip, R=R, legs=legs, pivots=P, laser=legs - machine.d[None],
                tilt=tilt, swing=swing, converged=ok)


# --------------------------------------------------------------------------
# Inverse kinematics
# --------------------------------------------------------------------------
def inverse(machine: Machine, tip, iters: int = 40, tol: float = 1e-13) -> Pose:
    """Probe tip (N,3) [m] -> pivot heights and pose. See module docstring.

    Newton in the three in-plane beam angles psi_i, started from the reference
    pose; each point leaves the active set once its step is below ``tol`` rad.
    """
    T = np.atleast_2d(np.asarray(tip, dtype=float))
    n = T.shape[0]
    G, H = machine.G, machine.H
    c = machine.cos_beta
    Hn = np.linalg.norm(H, axis=1)
    e1 = H / Hn[:, None]  # (3 legs, 3 xyz)
    w = G[None] - T[:, None, :]  # (N,3,3): tip -> line point at z = 0
    wpar = w @ e1.T  # (N,3,3) all pairs; keep the diagonal
    wpar = np.stack([wpar[:, i, i] for i in range(3)], axis=1)
    wperp = w - wpar[..., None] * e1[None]
    rho = np.sqrt(_dot(wperp, wperp))  # horizontal-ish distance tip -> line i
    e2 = wperp / rho[..., None]
    # Dot products between plane bases for each pair (i, j): a_i . a_j in psi.
    E11 = np.array([e1[i] @ e1[j] for i, j in PAIRS])
    E12 = np.stack([e2[:, j] @ e1[i] for i, j in PAIRS])  # e1_i . e2_j, (3,N)
    E21 = np.stack([e2[:, i] @ e1[j] for i, j in PAIRS])  # e2_i . e1_j
    E22 = np.stack([_dot(e2[:, i], e2[:, j]) for i, j in PAIRS])
    Rref = _reference_orientation(machine)
    a_ref = machine.beam_directions_body() @ Rref.T  # rows a_i at reference
    psi = np.arctan2(_dot(a_ref[None], e2), (a_ref * e1).sum(axis=1)[None]).T.copy()  # (3,N)
    active = np.arange(n)
    for _ in range(iters):
        ps = psi[:, active]
        cs, sn = np.cos(ps), np.sin(ps)
        F, dFi, dFj = [], [], []
        for p, (i, j) in enumerate(PAIRS):
            e12, e21, e22 = E12[p, active], E21[p, active], E22[p, active]
            ci, si, cj, sj = cs[i], sn[i], cs[j], sn[j]
            F.append(ci * cj * E11[p] + ci * sj * e12 + si * cj * e21 + si * sj * e22 - c[p])
            dFi.append(-si * cj * E11[p] - si * sj * e12 + ci * cj * e21 + ci * sj * e22)
            dFj.append(-ci * sj * E11[p] + ci * cj * e12 - si * sj * e21 + si * cj * e22)
        J = (dFi[0], dFj[0], dFi[1], dFj[1], dFj[2], dFi[2])
        # Damped: a step of at most 0.2 rad keeps Newton on the branch it starts on.
        s = [np.clip(sk, -0.2, 0.2) for sk in _solve_cyclic3(J, F)]
        smax = np.zeros_like(F[0])
        for k in range(3):
            psi[k, active] = ps[k] - s[k]
            smax = np.maximum(smax, np.abs(s[k]))
        active = active[~(smax < tol)]
        if active.size == 0:
            break
    psi = psi.T
    cs, sn = np.cos(psi), np.sin(psi)
    a = cs[..., None] * e1[None] + sn[..., None] * e2
    legs = rho / sn
    z = (legs * cs - wpar) / Hn[None]
    P = pivot_points(machine, z)
    U = machine.beam_directions_body()
    R = np.einsum("nji,jk->nik", a, np.linalg.inv(U.T))
    res = np.stack([_dot(a[:, i], a[:, j]) - c[p] for p, (i, j) in enumerate(PAIRS)], axis=1)
    ok = (np.all(np.isfinite(z), axis=1) & np.all((psi > 0) & (psi < np.pi), axis=1)
          & (np.abs(res).max(axis=1) < 1e-12))
    tilt, swing = _tilt_swing(machine, R, a)
    return Pose(z=z, tip=T.copy(), R=R, legs=legs, pivots=P, laser=legs - machine.d[None],
                tilt=tilt, swing=swing, converged=ok)


# --------------------------------------------------------------------------
# Reachability
# --------------------------------------------------------------------------
LIMITS = ("no_solution", "stage_travel", "leg_length", "laser_range", "joint_swing")


@dataclass
class Reach:
    reachable: np.ndarray  # (N,) bool
    violated: dict  # limit name -> (N,) bool
    reason: np.ndarray  # (N,) str: "" or the first violated limit with its value


def reachability(machine: Machine, pose: Pose) -> Reach:
    """Check a pose against every limit; name the first violated one per point."""
    s, las = machine.stage, machine.laser
    v = {
        "no_solution": ~pose.converged,
        "stage_travel": np.any((pose.z < s.z_min) | (pose.z > s.z_max), axis=1),
        "leg_length": np.any((pose.legs < machine.leg_min) | (pose.legs > machine.leg_max), axis=1),
        "laser_range": np.any((pose.laser < 0) | (pose.laser > las.measuring_range), axis=1),
        "joint_swing": np.any(pose.swing > machine.joint_swing_max, axis=1),
    }
    for k in v:
        if k != "no_solution":
            v[k] &= pose.converged
    reachable = ~np.any(np.stack(list(v.values())), axis=0)
    reason = np.full(pose.z.shape[0], "", dtype=object)
    bad = np.flatnonzero(~reachable)
    names = "abc"
    for idx in bad:
        if v["no_solution"][idx]:
            reason[idx] = "no_solution: kinematics did not converge (no assembly)"
            continue
        if v["stage_travel"][idx]:
            k = int(np.argmax(np.maximum(pose.z[idx] - s.z_max, s.z_min - pose.z[idx])))
            reason[idx] = (f"stage_travel: z_{names[k]} = {pose.z[idx, k] * 1e3:.3f} mm outside "
                           f"[{s.z_min * 1e3:.1f}, {s.z_max * 1e3:.1f}] mm")
        elif v["leg_length"][idx]:
            k = int(np.argmax(np.maximum(pose.legs[idx] - machine.leg_max, machine.leg_min - pose.legs[idx])))
            reason[idx] = (f"leg_length: l_{names[k]} = {pose.legs[idx, k] * 1e3:.3f} mm outside "
                           f"[{machine.leg_min * 1e3:.1f}, {machine.leg_max * 1e3:.1f}] mm")
        elif v["laser_range"][idx]:
            k = int(np.argmax(np.maximum(pose.laser[idx] - las.measuring_range, -pose.laser[idx])))
            reason[idx] = (f"laser_range: r_{names[k]} = {pose.laser[idx, k] * 1e3:.3f} mm outside "
                           f"[0, {las.measuring_range * 1e3:.1f}] mm")
        else:
            k = int(np.argmax(pose.swing[idx]))
            reason[idx] = (f"joint_swing: joint {names[k]} at {np.degrees(pose.swing[idx, k]):.2f} deg > "
                           f"{np.degrees(machine.joint_swing_max):.1f} deg")
    return Reach(reachable=reachable, violated=v, reason=reason)


def tip_sensitivity_to_legs(pose: Pose) -> np.ndarray:
    """d tip / d legs at fixed pivots, (N,3,3): rows x,y,z; from |T-P_i| = l_i.

    Differentiating gives a_i . dT = -dl_i ... with a_i the unit vector from the
    tip to pivot i: dT = -A^-1 dl where A has rows a_i.
    """
    A = (pose.pivots - pose.tip[:, None, :]) / pose.legs[..., None]
    Ainv, _ = _inv3(A)
    return -Ainv


def tip_sensitivity_sequential(machine: Machine, pose: Pose, stationary: int = 0) -> np.ndarray:
    """d tip / d legs (N,3,3) when the moved pivots' heights come from the law of cosines.

    The sequential estimator (thesis eqs 4-9) fixes pivot k's height and gets
    z_j from |P_j(z_j) - P_k|^2 = l_k^2 + l_j^2 - 2 l_k l_j cos b_kj.
    Implicitly: dz_j = [(l_k - l_j c) dl_k + (l_j - l_k c) dl_j] / ((P_j - P_k) . H_j).
    The tip then moves by A^-1 (diag(a_i . H_i) dz - dl) (a_i unit tip->pivot),
    which diverges where (P_j - P_k) . H_j -> 0 (the two roots merge).
    """
    P, l = pose.pivots, pose.legs
    H = machine.H
    n = P.shape[0]
    cos_pair = np.empty((3, 3))
    for p, (i, j) in enumerate(PAIRS):
        cos_pair[i, j] = cos_pair[j, i] = machine.cos_beta[p]
    k = stationary
    dzdl = np.zeros((n, 3, 3))
    for j in range(3):
        if j == k:
            continue
        den = _dot(P[:, j] - P[:, k], H[j][None])
        dzdl[:, j, k] = (l[:, k] - l[:, j] * cos_pair[k, j]) / den
        dzdl[:, j, j] = (l[:, j] - l[:, k] * cos_pair[k, j]) / den
    A = (P - pose.tip[:, None, :]) / l[..., None]
    aH = np.einsum("nij,ij->ni", A, H)
    Ainv, _ = _inv3(A)
    inner = aH[:, :, None] * dzdl - np.eye(3)[None]
    return np.einsum("nij,njk->nik", Ainv, inner)


def max_tip_speed(machine: Machine, speed: float, safety: float = 2.0) -> float:
    """Bound of the tip speed [m/s] when every stage moves at ``speed`` [m/s].

    max over the envelope corners and centre of ||d tip / d z||_2 * sqrt(3) speed,
    times ``safety`` (the Jacobian by forward differences of 1e-6 m).
    """
    c = np.asarray(machine.envelope_centre)
    h = 0.5 * machine.envelope_size
    pts = [c] + [c + h * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    z = inverse(machine, np.array(pts)).z
    eps = 1e-6
    base = forward(machine, z).tip
    for j in range(3):
        dz = z.copy()
        dz[:, j] += eps
        col = (forward(machine, dz).tip - base) / eps
        if j == 0:
            J = col[:, :, None]
        else:
            J = np.concatenate([J, col[:, :, None]], axis=2)
    worst = max(np.linalg.norm(J[k], 2) for k in range(J.shape[0]))
    return float(safety * worst * np.sqrt(3.0) * speed)
