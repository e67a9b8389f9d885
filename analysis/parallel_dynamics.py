"""Dynamics of the closed-chain micro-CMM in its three stage coordinates, and the
pure math of seed 001's controllers (Paccot et al., "Vision-based Computed Torque
Control for Parallel Robots"). numpy only; the MultibodyPlant evaluations that feed
these functions live in ``systems/computed_torque.py``.

Inverse dynamic model (Khalil's method for parallel robots, seed 001 Sec. III)
-----------------------------------------------------------------------------
The plant is a tree (9 velocities v) closed by two ball constraints
(``J_c v = 0``, 6 rows). The actuated coordinates are the carriage joints
q_a = s_i (translation along stage line i, s_i = z_i |H_i|). Every consistent
velocity is v = W qd_a with

    W = [I on the carriage columns; -J_u^-1 J_a on the others]   (J_c W = 0),

and differentiating J_c v = 0 gives vdot = W qdd_a + w, w = [0; -J_u^-1 (Jdot_c v)].
With the tree's M vdot + C(q, v) v - tau_g = B u + J_c^T lambda and W^T B = I,
W^T J_c^T = 0:

    u = W^T [ M (W qdd_a + w) + C(q, v) v - tau_g ]  =  M_a qdd_a + h_a,
    M_a = W^T M W,   h_a = W^T (M w + C v - tau_g).

That is the projection of the tree's inverse dynamics onto the actuated
coordinates (seed 001 eq. 8 sums the legs' and the platform's contributions, each
projected with its Jacobians; W^T does all of it at once). W is exact (from the
plant's constraint Jacobians), no finite differences.

Coriolis matrix for the adaptive law: q_a are true coordinates, so the quadratic
term c_a(qd) = W^T (M w + C v) is Gamma(qd, qd) for the symmetric Christoffel
bilinear form Gamma, and C_a(q, qd) x = Gamma(qd, x) = (c_a(qd + x) - c_a(qd - x))/4
(polarisation). With this C_a, Mdot_a - 2 C_a is skew (tested), which the
Slotine-Li law needs.

Kinematics used by the controllers (warm-started, one point at a time)
----------------------------------------------------------------------
``WarmKinematics`` solves the forward and inverse kinematics for one point from
the previous solution (two Newton steps where ``analysis.kinematics`` starts
from scratch), and gives the exact tip Jacobian dT/dz from the closure
P_i(z_i) = T + l_i R u_i differentiated: H_i zdot_i = Tdot + ldot_i a_i + l_i omega x a_i
(9 equations, 9 unknowns).

Exteroceptive tip measurement (the lasers in the camera's role)
--------------------------------------------------------------
The lasers read the legs l_i = |P_i - T|. Legs alone cannot give the tip: a
translation of the whole machine along the (nearly parallel) stage lines leaves
every leg unchanged, so the common pivot height is unobservable
(``legs_only_conditioning`` quantifies it: a 1 um leg error moves the
law-of-cosines pivot heights by millimetres). The measurement used here is
therefore the lasers' legs with the pivots placed by the stage readings
(trilateration): it does not use the beam angles beta (nor any other property
of the tetrahedron: its deformation is seen, not modelled), which bias the
stages' forward kinematics; it is much less sensitive to the pivot-line offsets;
it shares the stage-reading errors with the forward kinematics (common-mode
height), and adds the lasers' calibration (dead distances d_i).
Tip velocity: differentiating |P_i - T| = l_i, a_i . (Pdot_i - Tdot) = ldot_i, so
Tdot = A^-1 (diag(a_i . H_i) zdot - ldot) with rows a_i = (P_i - T)/l_i.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from analysis import kinematics
from analysis.machine import Machine, PivotLine

PAIRS = kinematics.PAIRS


# --------------------------------------------------------------------------
# Projection of the tree dynamics onto the stage coordinates
# --------------------------------------------------------------------------
def velocity_basis(Jc: np.ndarray, actuated) -> np.ndarray:
    """W (nv, na) with J_c W = 0 and W[actuated] = I (v = W qd_a)."""
    Jc = np.asarray(Jc, dtype=float)
    nv = Jc.shape[1]
    act = np.asarray(actuated, dtype=int)
    other = np.setdiff1d(np.arange(nv), act)
    Ja, Ju = Jc[:, act], Jc[:, other]
    W = np.zeros((nv, act.size))
    W[act] = np.eye(act.size)
    W[other] = -np.linalg.solve(Ju, Ja)
    return W


def bias_acceleration(Jc: np.ndarray, Jcdot_v: np.ndarray, actuated) -> np.ndarray:
    """w (nv,) with vdot = W qdd_a + w on the constraint manifold (J_c vdot + Jdot_c v = 0)."""
    Jc = np.asarray(Jc, dtype=float)
    nv = Jc.shape[1]
    act = np.asarray(actuated, dtype=int)
    other = np.setdiff1d(np.arange(nv), act)
    w = np.zeros(nv)
    w[other] = -np.linalg.solve(Jc[:, other], np.asarray(Jcdot_v, dtype=float))
    return w


def reduced_dynamics(M, W, w, Cv, tau_g):
    """(M_a, h_a): u = M_a qdd_a + h_a (module docstring)."""
    M = np.asarray(M, dtype=float)
    Ma = W.T @ M @ W
    ha = W.T @ (M @ w + np.asarray(Cv) - np.asarray(tau_g))
    return 0.5 * (Ma + Ma.T), ha


def project(W, tau_tree) -> np.ndarray:
    """Actuator forces u = W^T tau_tree for a tree inverse dynamics tau_tree."""
    return W.T @ np.asarray(tau_tree, dtype=float)


def polarised_coriolis(c_plus, c_minus) -> np.ndarray:
    """C_a(q, qd) x = (c_a(qd + x) - c_a(qd - x)) / 4 from the quadratic Coriolis term."""
    return 0.25 * (np.asarray(c_plus) - np.asarray(c_minus))


# --------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------
@dataclass
class QuinticMove:
    """Fifth-degree point-to-point move x0 -> x1 in [t0, t0 + T], rest at both ends."""

    x0: np.ndarray
    x1: np.ndarray
    t0: float
    T: float

    def __post_init__(self):
        self.x0 = np.asarray(self.x0, dtype=float)
        self.x1 = np.asarray(self.x1, dtype=float)
        if not self.T > 0:
            raise ValueError(f"QuinticMove: T must be > 0, got {self.T!r}")

    def __call__(self, t):
        """(x, xdot, xddot) at time(s) t; shapes (3,) or (N, 3)."""
        t = np.asarray(t, dtype=float)
        tau = np.clip((t - self.t0) / self.T, 0.0, 1.0)
        s = tau**3 * (10 - 15 * tau + 6 * tau**2)
        sd = 30 * tau**2 * (1 - tau) ** 2 / self.T
        sdd = 60 * tau * (1 - tau) * (1 - 2 * tau) / self.T**2
        inside = (t > self.t0) & (t < self.t0 + self.T)
        sd, sdd = np.where(inside, sd, 0.0), np.where(inside, sdd, 0.0)
        D = self.x1 - self.x0
        return (self.x0 + s[..., None] * D, sd[..., None] * D, sdd[..., None] * D)

    @property
    def peak_speed(self) -> float:
        return 1.875 * float(np.linalg.norm(self.x1 - self.x0)) / self.T

    @property
    def peak_acceleration(self) -> float:
        return 10.0 / math.sqrt(3.0) * float(np.linalg.norm(self.x1 - self.x0)) / self.T**2


def stage_reference(machine: Machine, move: QuinticMove, t, h: float = 1e-4):
    """Joint-space reference of a Cartesian move: z_d = IK(X_d) and its rates (N, 3) each.

    Computed off line with the nominal geometry (the batched inverse kinematics);
    rates by central differences of step ``h`` [s] on the smooth quintic
    (error O(h^2), below 1e-9 relative here).
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    z = []
    for dt in (-h, 0.0, h):
        pose = kinematics.inverse(machine, move(t + dt)[0])
        if not pose.converged.all():
            raise ValueError("stage_reference: the move leaves the workspace")
        z.append(pose.z)
    zd = (z[2] - z[0]) / (2 * h)
    zdd = (z[2] - 2 * z[1] + z[0]) / h**2
    return z[1], zd, zdd


# --------------------------------------------------------------------------
# Control-law pieces
# --------------------------------------------------------------------------
def pid_gains(pole: float):
    """(Kp, Kd, Ki) putting the error dynamics e''' + Kd e'' + Kp e' + Ki e = 0 at (s + pole)^3."""
    p = float(pole)
    if not p > 0:
        raise ValueError(f"pole must be > 0 rad/s, got {pole!r}")
    return 3 * p * p, 3 * p, p**3


def cartesian_acceleration_command(ref, X, Xd, integral, gains):
    """omega = Xdd_d + Kd (Xd_d - Xd) + Kp (X_d - X) + Ki int(X_d - X) (seed 001 eq. 2)."""
    Kp, Kd, Ki = gains
    return ref[6:9] + Kd * (ref[3:6] - Xd) + Kp * (ref[0:3] - X) + Ki * integral


def slotine_li_reference(ref, q, qd, lam):
    """(qd_r, qdd_r, s) of the Slotine-Li law: qd_r = qd_d - lam e, s = qd - qd_r."""
    e = q - ref[0:3]
    ed = qd - ref[3:6]
    qd_r = ref[3:6] - lam * e
    qdd_r = ref[6:9] - lam * ed
    return qd_r, qdd_r, ed + lam * e


# --------------------------------------------------------------------------
# Warm-started single-point kinematics
# --------------------------------------------------------------------------
def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


class WarmKinematics:
    """Forward/inverse kinematics of one point from the previous solution (see module doc)."""

    def __init__(self, machine: Machine):
        self.machine = machine
        self.G, self.H = machine.G, machine.H
        self.c = machine.cos_beta
        self.U = machine.beam_directions_body()
        self._Uinv_T = np.linalg.inv(self.U.T)
        ref = kinematics.forward(machine, np.asarray(machine.reference_heights)[None])
        self._legs = ref.legs[0].copy()
        self._z = ref.z[0].copy()

    def pivots(self, z):
        return self.G + np.asarray(z, dtype=float)[:, None] * self.H

    def forward(self, z, legs_guess=None, iters: int = 8, tol: float = 1e-13):
        """(legs, tip, R, A) at stage heights z; A has rows a_i = (P_i - T)/l_i.

        Newton from the previous legs; if it does not converge (a jump far from the
        last point) the batched solver (from equal legs: the machine's branch) is used.
        """
        z = np.asarray(z, dtype=float)
        P = self.pivots(z)
        D2 = np.array([np.sum((P[i] - P[j]) ** 2) for i, j in PAIRS])
        l = np.array(self._legs if legs_guess is None else legs_guess, dtype=float)
        c = self.c
        ok = False
        for _ in range(iters):
            la, lb, lc = l
            F = np.array([la * la + lb * lb - 2 * c[0] * la * lb - D2[0],
                          lb * lb + lc * lc - 2 * c[1] * lb * lc - D2[1],
                          lc * lc + la * la - 2 * c[2] * lc * la - D2[2]])
            J = np.array([[2 * (la - c[0] * lb), 2 * (lb - c[0] * la), 0.0],
                          [0.0, 2 * (lb - c[1] * lc), 2 * (lc - c[1] * lb)],
                          [2 * (la - c[2] * lc), 0.0, 2 * (lc - c[2] * la)]])
            step = np.linalg.solve(J, F)
            l = l - step
            if np.max(np.abs(step)) < tol:
                ok = True
                break
        if not ok or np.max(np.abs(l - self._legs)) > 0.05:
            l = kinematics.forward(self.machine, z[None]).legs[0]
        tip, _ = kinematics.trilaterate(P[None], l[None])
        tip = tip[0]
        A = (P - tip) / l[:, None]
        R = A.T @ self._Uinv_T
        self._legs = l
        return l, tip, R, A

    def tip_jacobian(self, legs, A):
        """dT/dz (3, 3) from the differentiated closure (module docstring)."""
        M = np.zeros((9, 9))
        B = np.zeros((9, 3))
        for i in range(3):
            r = slice(3 * i, 3 * i + 3)
            M[r, 0:3] = np.eye(3)
            M[r, 3:6] = -legs[i] * _skew(A[i])
            M[r, 6 + i] = A[i]
            B[r, i] = self.H[i]
        return np.linalg.solve(M, B)[0:3]

    def inverse(self, tip, z_guess=None, iters: int = 10, tol: float = 1e-12):
        """(z, legs, R, A) putting the tip at ``tip``: Newton on z with the exact dT/dz from
        the previous solution; the batched solver if that does not converge."""
        X = np.asarray(tip, dtype=float)
        z = np.array(self._z if z_guess is None else z_guess, dtype=float)
        ok = False
        for _ in range(iters):
            l, T, R, A = self.forward(z)
            step = np.linalg.solve(self.tip_jacobian(l, A), T - X)
            if np.max(np.abs(step)) > 0.02:  # far from the last point: not a tracking step
                break
            z = z - step
            if np.max(np.abs(step)) < tol:
                ok = True
                break
        if not ok:
            pose = kinematics.inverse(self.machine, X[None])
            z = pose.z[0]
            self._legs = pose.legs[0]
        l, T, R, A = self.forward(z)
        self._z = z
        return z, l, R, A


def laser_tip(machine: Machine, z, legs, zdot, legs_dot):
    """Exteroceptive tip (3,) and its velocity (3,) from legs and stage readings (module doc)."""
    P = machine.G + np.asarray(z, float)[:, None] * machine.H
    T, ok = kinematics.trilaterate(P[None], np.asarray(legs, float)[None])
    T = T[0]
    A = (P - T) / np.asarray(legs, float)[:, None]
    aH = np.sum(A * machine.H, axis=1)
    Td = np.linalg.solve(A, aH * np.asarray(zdot, float) - np.asarray(legs_dot, float))
    return T, Td, bool(ok[0])


def legs_only_conditioning(machine: Machine, z) -> dict:
    """How well the legs alone fix the pivot heights (law of cosines on the known lines).

    The three pairwise pivot distances D_ij follow from the legs and beta; the
    heights then solve |P_i(z_i) - P_j(z_j)| = D_ij. Returns the singular values
    of dD/dz [-] and the worst-case gain |dz| / |dl| [-] (legs -> heights).
    """
    z = np.asarray(z, dtype=float)
    pose = kinematics.forward(machine, z[None])
    P, l = pose.pivots[0], pose.legs[0]
    H = machine.H
    c = machine.cos_beta
    dDdz = np.zeros((3, 3))
    dDdl = np.zeros((3, 3))
    for p, (i, j) in enumerate(PAIRS):
        d = P[i] - P[j]
        D = np.linalg.norm(d)
        dDdz[p, i] = d @ H[i] / D
        dDdz[p, j] = -d @ H[j] / D
        dDdl[p, i] = (l[i] - c[p] * l[j]) / D
        dDdl[p, j] = (l[j] - c[p] * l[i]) / D
    sv = np.linalg.svd(dDdz, compute_uv=False)
    gain = np.linalg.solve(dDdz, dDdl)
    return {"singular_values": sv, "leg_to_height_gain": float(np.linalg.norm(gain, 2)),
            "common_mode_gain": float(1.0 / sv[-1])}


# --------------------------------------------------------------------------
# Geometric errors drawn from the thesis's budget
# --------------------------------------------------------------------------
GROUPS = {
    # mechanism geometry: what the stages' forward kinematics relies on
    "pivot_x": "mechanism", "pivot_y": "mechanism", "beta": "mechanism",
    # sensor calibration: the lasers' zero (dead distances) and the stages' zero
    "leg": "calibration", "stage_z": "calibration",
}


@dataclass
class GeometricErrors:
    """One draw of the geometric errors [m, rad] (true minus nominal)."""

    pivot_x: np.ndarray  # (3,)
    pivot_y: np.ndarray  # (3,)
    beta: np.ndarray  # (3,) ab, bc, ca
    dead_distance: np.ndarray  # (3,) true d_i - nominal d_i
    stage_zero: np.ndarray  # (3,) stage reading - true pivot height

    @staticmethod
    def zero():
        z = np.zeros(3)
        return GeometricErrors(z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    def only(self, *groups):
        """A copy keeping only the errors of the named groups ("mechanism", "calibration")."""
        keep = set(groups)
        g = copy.deepcopy(self)
        if "mechanism" not in keep:
            g.pivot_x[:] = g.pivot_y[:] = g.beta[:] = 0.0
        if "calibration" not in keep:
            g.dead_distance[:] = g.stage_zero[:] = 0.0
        return g

    def as_dict(self) -> dict:
        return {"pivot_x_um": (self.pivot_x * 1e6).tolist(), "pivot_y_um": (self.pivot_y * 1e6).tolist(),
                "beta_deg": np.degrees(self.beta).tolist(),
                "dead_distance_um": (self.dead_distance * 1e6).tolist(),
                "stage_zero_um": (self.stage_zero * 1e6).tolist()}


def budget_bounds(budget) -> dict:
    """Half-widths per affected quantity (3,) of a rectangular budget (Table 6), SI.

    ``leg`` collects only the dead distance (the laser reading r_i is the sensor
    noise, drawn per sample, not a geometric error).
    """
    out = {}
    for t in budget.terms:
        for a in t.affects:
            if a in ("pivot_x", "pivot_y", "beta", "stage_z"):
                out[a] = out.get(a, 0.0) + t.per_leg()
            if a == "leg" and t.source.startswith("d"):
                out["dead_distance"] = t.per_leg()
            if a == "leg" and t.source.startswith("r"):
                out["laser_noise"] = t.per_leg()
    return out


def draw_errors(budget, rng: np.random.Generator) -> GeometricErrors:
    """Uniform draw within the budget's bounds (the thesis's Monte-Carlo distribution)."""
    b = budget_bounds(budget)

    def u(key):
        return rng.uniform(-1.0, 1.0, 3) * b.get(key, np.zeros(3))

    return GeometricErrors(pivot_x=u("pivot_x"), pivot_y=u("pivot_y"), beta=u("beta"),
                           dead_distance=u("dead_distance"), stage_zero=u("stage_z"))


def true_machine(machine: Machine, err: GeometricErrors) -> Machine:
    """The machine as built: nominal geometry plus the mechanism errors and true d_i."""
    m = copy.deepcopy(machine)
    m.pivot_lines = [PivotLine(g=p.g + err.pivot_x[i], h=p.h, m=p.m + err.pivot_y[i], n=p.n, o=p.o)
                     for i, p in enumerate(machine.pivot_lines)]
    m.beta_ab = machine.beta_ab + err.beta[0]
    m.beta_bc = machine.beta_bc + err.beta[1]
    m.beta_ca = machine.beta_ca + err.beta[2]
    m.dead_distance = list(machine.d + err.dead_distance)
    if hasattr(m, "_ref_R_cache"):
        object.__delattr__(m, "_ref_R_cache")
    return m


def static_bias(machine: Machine, err: GeometricErrors, tips) -> dict:
    """Tip error of each estimate at rest (estimate - true, (N, 3) [m]) for true tips ``tips``.

    fk: forward kinematics of the stage readings with the nominal geometry.
    laser: trilateration of the lasers' legs (reading + nominal d) about the
    nominal pivots placed by the stage readings. joint: the joint-space
    controller's target z = IK_nominal(X_d) reached exactly -> true tip error
    (true - target). A controller that drives its estimate onto the reference
    leaves the true tip at -(estimate - true) to first order.
    """
    tips = np.atleast_2d(np.asarray(tips, dtype=float))
    mt = true_machine(machine, err)
    true = kinematics.inverse(mt, tips)
    z_read = true.z + err.stage_zero[None]
    fk = kinematics.forward(machine, z_read).tip - tips
    laser_read = true.legs - mt.d[None]
    T, _ = kinematics.trilaterate(kinematics.pivot_points(machine, z_read), laser_read + machine.d[None])
    z_cmd = kinematics.inverse(machine, tips).z  # the joint controller's targets (readings)
    joint = kinematics.forward(mt, z_cmd - err.stage_zero[None]).tip - tips
    return {"fk": fk, "laser": T - tips, "joint_true_error": joint}


# --------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------
def tracking_summary(t, err, t_from: float) -> dict:
    """Bias (time-mean error vector) and maximum error about it, for t >= t_from [m].

    ``max_error``: max |e|; ``max_tracking_error``: max |e - bias| (seed 001's
    "precision" of the biased controller); ``bias``: |mean e|.
    """
    t = np.asarray(t)
    e = np.asarray(err)[t >= t_from]
    bias = e.mean(axis=0)
    return {"bias_m": float(np.linalg.norm(bias)), "bias_vector_m": bias.tolist(),
            "max_error_m": float(np.max(np.linalg.norm(e, axis=1))),
            "max_tracking_error_m": float(np.max(np.linalg.norm(e - bias, axis=1))),
            "rms_tracking_error_m": float(np.sqrt(np.mean(np.sum((e - bias) ** 2, axis=1))))}
