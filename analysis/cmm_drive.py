"""Lumped CMM-drive model and adaptive-control math of Orbak (ACC 2004), seed 000.

Pure numpy/scipy (no pydrake): the model matrices of eqs (3)-(5), the parameter
vector of eq (2), the Slotine-Li regressor of eq (9), the single-input companion form
of eq (20) (re-derived), reference trajectories, Lyapunov functions and metrics.
The Drake systems in ``systems/adaptive_control.py`` call these functions.

Units: SI throughout (m, rad, s, kg, N, N*m).

Derivation of the model (the paper's Fig. 2 is lost; eq. (1) is garbled)
------------------------------------------------------------------------
Generalised coordinates q = (x, theta, x3): x is the x-translation of the centre of
mass G of the rigid body (beam M with carriage m attached), theta its small rotation
about the vertical axis through G, x3 the translation of the actuator mass m_a (motor
side, force F at Q). The paper writes q = (x, theta, x1) under eq (5); that is a typo for
x3 (eqs (1) and (3)-(5) only make sense with x3).

The beam is a straight body of length L lying along y, perpendicular to its x motion.
Belt 1 (k1, c1) is attached at point A, belt 2 (k2, c2) at point B; both run along x to
the actuator mass. With y measured along the beam from end A, G sits at
y_G = (M L/2 + m l_a)/(M + m), and l1 = y_G - y_A, l2 = y_B - y_G are the lever arms.
For small theta a point at signed distance r = y - y_G moves by x - r*theta, so
A moves x + l1*theta, B moves x - l2*theta and the belt stretches are
    delta1 = x + l1*theta - x3,   delta2 = x - l2*theta - x3.
The potential (1/2)(k1 delta1^2 + k2 delta2^2) and the Rayleigh function with c1, c2 and
the actuator's own viscous damping c (to ground, on x3 only) give exactly the K and C of
eqs (4)-(5), and H = diag(M + m, I_CM, m_a) of eq (3). I_CM = M L^2/12 + M (L/2 - y_G)^2
+ m (l_a - y_G)^2 (uniform slender beam plus point carriage, parallel-axis theorem).
The third line of eq (1), m_a x3'' = tau3 - (M+m) x'' - c x3', is the sum of the three
lines of eq (3) with tau1 = 0 and differs from (3) when tau1 != 0; we use (3)-(5).

Other places where the text is garbled or wrong, and what is used instead
-------------------------------------------------------------------------
* Section IV.A prints qdot_r = q_d - lam q_tilde; it must be qdot_d - lam q_tilde
  (otherwise s != qdot - qdot_r).
* Section IV.B: "|x_tilde| <= phi/lam^(n-1)" is Slotine-Li's bound for
  s = (d/dt + lam)^(n-1) x_tilde; here s = q_tilde' + lam q_tilde (n = 2), so
  |q_tilde_i| <= phi/lam, and from q_tilde(0) = 0 with |s_i| <= phi at all times.
* Section IV.C: eqs (22)-(26) write x''_r where x'''_r = x'''_d - 2 lam e'' - lam^2 e'
  is needed (h s' = h x''' - h x'''_r); eq (24) sums to 3 instead of 5 and eq (25)
  prints x~_r. Eq (20) has five regressors; the re-derivation (``companion_form``)
  gives seven, the paper's five being the special case a3 = a7 = 0.
* The single-input law needs x'' as a measured signal (the paper's "states x, x', x''");
  it is supplied by an accelerometer model on the plant side.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

# Names of the 10 lumped parameters of eq (2), in order a1..a10.
PARAMETER_NAMES = (
    "I_CM",         # a1  kg m^2
    "c1+c2",        # a2  N s/m
    "c1l1-c2l2",    # a3  N s
    "c1l1^2+c2l2^2",  # a4  N m s
    "c1+c2+c",      # a5  N s/m
    "k1+k2",        # a6  N/m
    "k1l1-k2l2",    # a7  N
    "k1l1^2+k2l2^2",  # a8  N m
    "M+m",          # a9  kg
    "m_a",          # a10 kg
)
STATE_NAMES = ("x", "theta", "x3", "xdot", "thetadot", "x3dot")
STATE_UNITS = ("m", "rad", "m", "m/s", "rad/s", "m/s")


def _check_positive(name: str, value: float, allow_zero: bool = False) -> None:
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {rel}, got {value!r}")


@dataclass(frozen=True)
class CmmDriveParams:
    """Table 1 of the paper plus the geometric assumptions its lost Fig. 2 held.

    All SI. The first ten fields are Table 1; the rest are assumptions (the paper gives
    none of them), each commented with the reason for the default.
    """

    l_a: float = 0.4      # m, position of carriage m along the beam (Table 1)
    L: float = 1.5        # m, beam length (Table 1)
    M: float = 200.0      # kg, beam mass (Table 1)
    m: float = 100.0      # kg, carriage (z-axis) mass (Table 1)
    m_a: float = 50.0     # kg, actuator mass referred to x3 (Table 1)
    c: float = 50.0       # N s/m, actuator damping to ground (Table 1)
    c1: float = 50.0      # N s/m, belt 1 damping (Table 1)
    c2: float = 45.0      # N s/m, belt 2 damping (Table 1)
    k1: float = 2000.0    # N/m, belt 1 stiffness (Table 1)
    k2: float = 1500.0    # N/m, belt 2 stiffness (Table 1)
    # --- assumptions (not in the paper) ---
    # l_a is measured from beam end A (where belt 1 is attached): the paper calls l_a
    # "the distance of the mass m" without a datum; end A is the only named point.
    l_a_datum: float = 0.0          # m, y of the datum of l_a along the beam
    # Belts are attached at the two beam ends: the encoders at A and B are the belt
    # attachment points in the text, and attaching at the ends maximises the lever arms.
    y_A: float = 0.0                # m, belt 1 attachment along the beam
    y_B: float | None = None        # m, belt 2 attachment (None: = L, the far end)
    # The beam is a uniform slender rod (I = M L^2/12 about its middle): a bridge beam
    # is long and thin; its cross-section inertia is negligible at L = 1.5 m.
    beam_inertia_factor: float = 1.0 / 12.0  # I_beam = factor * M * L^2
    # The carriage is a point mass on the beam: Table 1 gives no size for it.
    carriage_own_inertia: float = 0.0  # kg m^2 about its own centre

    def __post_init__(self) -> None:
        for name in ("L", "M", "m_a", "beam_inertia_factor"):
            _check_positive(name, getattr(self, name))
        for name in ("m", "c", "c1", "c2", "k1", "k2", "carriage_own_inertia"):
            _check_positive(name, getattr(self, name), allow_zero=True)
        if not (0.0 <= self.l_a + self.l_a_datum <= self.L):
            raise ValueError(f"l_a must put the carriage on the beam [0, L={self.L}], "
                             f"got l_a={self.l_a!r} from datum {self.l_a_datum!r}")
        if self.c1 + self.c2 <= 0:
            raise ValueError("c1 + c2 must be > 0 (else F -> x loses relative degree "
                             f"three), got c1={self.c1!r}, c2={self.c2!r}")

    # ---- derived geometry -------------------------------------------------------
    @property
    def y_carriage(self) -> float:
        """Carriage position along the beam from end A, m."""
        return self.l_a_datum + self.l_a

    @property
    def y_G(self) -> float:
        """Centre of mass of beam + carriage along the beam from end A, m."""
        return (self.M * self.L / 2 + self.m * self.y_carriage) / (self.M + self.m)

    @property
    def l1(self) -> float:
        """Lever arm G -> A (belt 1), m (positive: A on the -y side of G)."""
        return self.y_G - self.y_A

    @property
    def l2(self) -> float:
        """Lever arm G -> B (belt 2), m (positive: B on the +y side of G)."""
        y_B = self.L if self.y_B is None else self.y_B
        return y_B - self.y_G

    @property
    def I_CM(self) -> float:
        """Rotational inertia of beam + carriage about G (vertical axis), kg m^2."""
        beam = self.beam_inertia_factor * self.M * self.L**2 \
            + self.M * (self.L / 2 - self.y_G) ** 2
        carriage = self.carriage_own_inertia + self.m * (self.y_carriage - self.y_G) ** 2
        return beam + carriage

    # ---- lumped quantities ------------------------------------------------------
    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(H, C, K) of eqs (3)-(5) assembled from the physical parameters.

        Built from the belt geometry (stretch Jacobians), not from the a-vector, so that
        it is an independent implementation of the one in ``matrices_from_a``.
        """
        l1, l2 = self.l1, self.l2
        j1 = np.array([1.0, l1, -1.0])   # d(delta1)/dq
        j2 = np.array([1.0, -l2, -1.0])  # d(delta2)/dq
        e3 = np.array([0.0, 0.0, 1.0])
        H = np.diag([self.M + self.m, self.I_CM, self.m_a])
        C = self.c1 * np.outer(j1, j1) + self.c2 * np.outer(j2, j2) + self.c * np.outer(e3, e3)
        K = self.k1 * np.outer(j1, j1) + self.k2 * np.outer(j2, j2)
        return H, C, K

    def a_true(self) -> np.ndarray:
        """The ten lumped parameters a1..a10 of eq (2), SI units (see PARAMETER_NAMES)."""
        l1, l2 = self.l1, self.l2
        c1, c2, k1, k2 = self.c1, self.c2, self.k1, self.k2
        return np.array([
            self.I_CM,
            c1 + c2,
            c1 * l1 - c2 * l2,
            c1 * l1**2 + c2 * l2**2,
            c1 + c2 + self.c,
            k1 + k2,
            k1 * l1 - k2 * l2,
            k1 * l1**2 + k2 * l2**2,
            self.M + self.m,
            self.m_a,
        ])


def matrices_from_a(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, C, K) of eqs (3)-(5) written in the lumped parameters a1..a10 of eq (2)."""
    a1, a2, a3, a4, a5, a6, a7, a8, a9, a10 = np.asarray(a, dtype=float)
    H = np.diag([a9, a1, a10])
    C = np.array([[a2, a3, -a2], [a3, a4, -a3], [-a2, -a3, a5]])
    K = np.array([[a6, a7, -a6], [a7, a8, -a7], [-a6, -a7, a6]])
    return H, C, K


def regressor(qdd: np.ndarray, qd: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Y (3x10) with Y a = H qdd + C qd + K q for every a (eq (9)); SI.

    In the controller it is evaluated at (qdd_r, qd, q): tau = Y a_hat - K_d s.
    Because C is a damping matrix (no Coriolis term) the paper's choice C*qd rather
    than C*qd_r keeps V_dot = -s^T K_d s exact.
    """
    x_dd, th_dd, x3_dd = qdd
    x_d, th_d, x3_d = qd
    x, th, x3 = q
    Y = np.zeros((3, 10))
    # row x:     a9 xdd + a2 (xd - x3d) + a3 thd + a6 (x - x3) + a7 th
    Y[0, 8] = x_dd
    Y[0, 1] = x_d - x3_d
    Y[0, 2] = th_d
    Y[0, 5] = x - x3
    Y[0, 6] = th
    # row theta: a1 thdd + a3 (xd - x3d) + a4 thd + a7 (x - x3) + a8 th
    Y[1, 0] = th_dd
    Y[1, 2] = x_d - x3_d
    Y[1, 3] = th_d
    Y[1, 6] = x - x3
    Y[1, 7] = th
    # row x3:    a10 x3dd - a2 xd - a3 thd + a5 x3d + a6 (x3 - x) - a7 th
    Y[2, 9] = x3_dd
    Y[2, 1] = -x_d
    Y[2, 2] = -th_d
    Y[2, 4] = x3_d
    Y[2, 5] = x3 - x
    Y[2, 6] = -th
    return Y


def state_space(params: CmmDriveParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B_tau, B_d, C_x) of the plant with state z = (q, qd); output x (m)."""
    H, C, K = params.matrices()
    Hinv = np.linalg.inv(H)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Hinv @ K, -Hinv @ C]])
    B = np.vstack([np.zeros((3, 3)), Hinv])
    Cx = np.zeros((1, 6))
    Cx[0, 0] = 1.0
    return A, B, B.copy(), Cx


def f_to_x_transfer(params: CmmDriveParams) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (descending powers of s) of x(s)/F(s), closed form.

    x/F = [(a2 s + a6)(I s^2 + a4 s + a8) - (a3 s + a7)^2] / det(H s^2 + C s + K)
    (the (3,1) cofactor of the dynamic stiffness matrix). Three zeros, six poles.
    """
    a1, a2, a3, a4, a5, a6, a7, a8, a9, a10 = params.a_true()
    num = np.polysub(np.polymul([a2, a6], [a1, a4, a8]), np.polymul([a3, a7], [a3, a7]))
    H, C, K = params.matrices()
    # det of a 3x3 polynomial matrix by cofactor expansion (polynomials in s).
    Z = [[np.array([H[i, j], C[i, j], K[i, j]]) for j in range(3)] for i in range(3)]

    def pm(*ps):
        out = np.array([1.0])
        for p in ps:
            out = np.polymul(out, p)
        return out

    det = np.polysub(pm(Z[0][0], np.polysub(pm(Z[1][1], Z[2][2]), pm(Z[1][2], Z[2][1]))),
                     pm(Z[0][1], np.polysub(pm(Z[1][0], Z[2][2]), pm(Z[1][2], Z[2][0]))))
    det = np.polyadd(det, pm(Z[0][2], np.polysub(pm(Z[1][0], Z[2][1]), pm(Z[1][1], Z[2][0]))))
    return np.trim_zeros(num, "f"), np.trim_zeros(det, "f")


# ---------------------------------------------------------------------------------
# Single-input companion form (section IV.C), re-derived.
# ---------------------------------------------------------------------------------
COMPANION_REGRESSORS = {
    # Exact for the model (3)-(5): differentiate row x of (3) once and substitute
    # theta'' from row theta and x3'' from row x3 (the paper's own recipe). Seven
    # signals: x'', x', x, theta', theta, x3', x3.
    "full": ("xddot", "xdot", "x", "thetadot", "theta", "x3dot", "x3"),
    # The paper's eq (20) sums five terms. Five is what the recipe gives when the
    # rotation decouples from x (a3 = a7 = 0, i.e. c1 l1 = c2 l2 and k1 l1 = k2 l2):
    # x'', x', x, x3', x3. With Table 1 a3, a7 != 0, so this set is approximate.
    "paper5": ("xddot", "xdot", "x", "x3dot", "x3"),
}


@dataclass(frozen=True)
class CompanionForm:
    """h x''' + sum_i b_i f_i = F + w, F the actuator force (N); w collects d terms.

    h in N s^3/m; b_i in the units that make b_i f_i a force. ``names`` lists f_i.
    With disturbances w = d3 + (m_a/a2) d1' - (m_a a3 /(a2 I)) d2 (note d1').
    """

    h: float
    b: np.ndarray
    names: tuple[str, ...]


def companion_form(a: np.ndarray, regressors: str = "full") -> CompanionForm:
    """True h and b_i of the single-input companion form from the lumped parameters a.

    Derivation (differs from the paper's eq (20): seven regressors, not five; the
    paper's five are the a3 = a7 = 0 special case, see COMPANION_REGRESSORS):
      (M+m) x''' + a2 x'' + a6 x' + a3 th'' + a7 th' - a2 x3'' - a6 x3' = d1'
      th''  = (-a4 th' - a8 th - a3 x' - a7 x + a3 x3' + a7 x3 + d2) / I
      x3''  = (F + d3 - a5 x3' - a6 x3 + a2 x' + a6 x + a3 th' + a7 th) / m_a
    Multiply by r = m_a/a2: h = (M+m) m_a / a2.
    """
    if regressors not in COMPANION_REGRESSORS:
        raise ValueError(f"regressors must be one of {sorted(COMPANION_REGRESSORS)}, "
                         f"got {regressors!r}")
    a1, a2, a3, a4, a5, a6, a7, a8, a9, a10 = np.asarray(a, dtype=float)
    r = a10 / a2
    I = a1
    coeffs = {
        "xddot": a10,
        "xdot": r * (a6 - a3**2 / I) - a2,
        "x": -r * a3 * a7 / I - a6,
        "thetadot": r * (a7 - a3 * a4 / I) - a3,
        "theta": -r * a3 * a8 / I - a7,
        "x3dot": r * (a3**2 / I - a6) + a5,
        "x3": r * a3 * a7 / I + a6,
    }
    if regressors == "paper5":  # the same recipe with a3 = a7 = 0
        coeffs = {"xddot": a10, "xdot": r * a6 - a2, "x": -a6,
                  "x3dot": -r * a6 + a5, "x3": a6}
    names = COMPANION_REGRESSORS[regressors]
    return CompanionForm(h=a9 * r, b=np.array([coeffs[n] for n in names]), names=names)


def companion_signals(z: np.ndarray, xddot: float, names: tuple[str, ...]) -> np.ndarray:
    """The regressor signals f_i (SI) from the plant state z = (q, qd) and x''."""
    lookup = {"x": z[0], "theta": z[1], "x3": z[2], "xdot": z[3], "thetadot": z[4],
              "x3dot": z[5], "xddot": xddot}
    return np.array([lookup[n] for n in names])


# ---------------------------------------------------------------------------------
# Reference trajectories
# ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class SineTrajectory:
    """Per component y_i(t) = offset_i + amp_i sin(omega_i t + phase_i) (SI).

    q_d = (sin 4t, 0, sin 3t) is amp=(1,0,1), omega=(4,0,3); x_d = sin^2 t is
    offset 0.5, amp -0.5, omega 2, phase pi/2 (sin^2 t = (1 - cos 2t)/2).
    """

    offset: tuple[float, ...]
    amplitude: tuple[float, ...]
    omega: tuple[float, ...]   # rad/s
    phase: tuple[float, ...]   # rad

    def __post_init__(self) -> None:
        n = len(self.offset)
        for name in ("amplitude", "omega", "phase"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have {n} entries, got {getattr(self, name)!r}")
        # Cached flat tables per derivative order (evaluated at every integrator stage):
        # d^k/dt^k [A sin(w t + p)] = A w^k sin(w t + p + k pi/2).
        object.__setattr__(self, "_tables", {})

    @property
    def size(self) -> int:
        return len(self.offset)

    def _table(self, order: int):
        tab = self._tables.get(order)
        if tab is None:
            k = np.repeat(np.arange(order + 1), self.size)
            w = np.tile(np.asarray(self.omega, dtype=float), order + 1)
            amp = np.tile(np.asarray(self.amplitude, dtype=float), order + 1) * w**k
            ph = np.tile(np.asarray(self.phase, dtype=float), order + 1) + k * (math.pi / 2)
            off = np.zeros((order + 1) * self.size)
            off[:self.size] = self.offset
            tab = self._tables[order] = (w, ph, amp, off)
        return tab

    def derivatives(self, t: float, order: int = 3) -> np.ndarray:
        """Stacked (y, y', ..., y^(order)) at time t, shape ((order+1)*n,)."""
        w, ph, amp, off = self._table(order)
        return amp * np.sin(w * t + ph) + off


def paper_multi_input_trajectory() -> SineTrajectory:
    """q_d = (sin 4t, 0, sin 3t) of section IV.A (m, rad, m)."""
    return SineTrajectory((0.0, 0.0, 0.0), (1.0, 0.0, 1.0), (4.0, 0.0, 3.0), (0.0, 0.0, 0.0))


def paper_single_input_trajectory() -> SineTrajectory:
    """x_d = sin^2 t of section IV.C (m)."""
    return SineTrajectory((0.5,), (-0.5,), (2.0,), (math.pi / 2,))


# ---------------------------------------------------------------------------------
# Controller math (shared by the LeafSystems and by the tests' reference code)
# ---------------------------------------------------------------------------------
def sat(x: np.ndarray) -> np.ndarray:
    """Component-wise saturation to [-1, 1]."""
    return np.clip(x, -1.0, 1.0)


def s_delta(s: np.ndarray, phi: float) -> np.ndarray:
    """s_Delta = s - phi sat(s/phi) (eq (15)); phi = 0 gives s (no dead zone)."""
    if phi <= 0:
        return np.asarray(s, dtype=float)
    return s - phi * sat(s / phi)


def multi_input_law(z, qd_stack, a_hat, lam, Kd, Gamma, phi=0.0):
    """Slotine-Li multi-input law. Returns (tau N|N m, a_hat_dot, s).

    s = qdot - qdot_r with qdot_r = qdot_d - lam q_tilde (the paper prints q_d for
    qdot_d); qdd_r = qdd_d - lam (qdot - qdot_d); tau = Y(qdd_r, qdot, q) a_hat - Kd s;
    a_hat_dot = -Gamma Y^T s_Delta (s_Delta = s when phi = 0). Kd and Gamma are
    matrices (diagonal in the paper).
    """
    q, qdot = z[:3], z[3:6]
    ed = qdot - qd_stack[3:6]
    s = ed + lam * (q - qd_stack[0:3])
    qdd_r = qd_stack[6:9] - lam * ed
    Y = regressor(qdd_r, qdot, q)
    tau = Y @ a_hat - Kd @ s
    a_hat_dot = -(Gamma @ (Y.T @ (s_delta(s, phi) if phi > 0 else s)))
    return tau, a_hat_dot, s


def single_input_law(z, xddot, xd_stack, est, lam, k, gamma, names, phi=0.0):
    """Adaptive sliding control in companion form (eqs (21)-(26), corrected).

    est = (h_hat, b_hat_1..n). s = e'' + 2 lam e' + lam^2 e with e = x - x_d;
    x'''_r = x'''_d - 2 lam e'' - lam^2 e' (the paper writes x''_r here; the third
    derivative is what makes h s' = u - sum b f - h x'''_r). F = h_hat x'''_r +
    sum b_hat f - k s; est_dot = -gamma * sgn(h) * s_Delta * (x'''_r, f) with h > 0.
    Returns (F in N, est_dot, s in m/s^2).
    """
    x, xdot = z[0], z[3]
    x_d, xdot_d, xdd_d, xddd_d = xd_stack[0], xd_stack[1], xd_stack[2], xd_stack[3]
    e, ed, edd = x - x_d, xdot - xdot_d, xddot - xdd_d
    s = edd + 2 * lam * ed + lam**2 * e
    xddd_r = xddd_d - 2 * lam * edd - lam**2 * ed
    f = companion_signals(z, xddot, names)
    phi_vec = np.concatenate([[xddd_r], f])
    F = est @ phi_vec - k * s
    sd = float(s_delta(np.array([s]), phi)[0])
    est_dot = -np.asarray(gamma) * sd * phi_vec
    return F, est_dot, s


def lyapunov_multi_input(z, qd_stack, a_hat, a, lam, Gamma, phi=0.0):
    """V = 1/2 s_D^T H s_D + 1/2 a_tilde^T Gamma^-1 a_tilde (eqs (7), (14)), J."""
    H, _, _ = matrices_from_a(a)
    q, qdot = z[:3], z[3:6]
    s = qdot - qd_stack[3:6] + lam * (q - qd_stack[0:3])
    sD = s_delta(s, phi)
    at = np.asarray(a_hat) - np.asarray(a)
    return 0.5 * sD @ H @ sD + 0.5 * at @ np.linalg.solve(Gamma, at)


# ---------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------
def tracking_metrics(t: np.ndarray, err: np.ndarray, names, t_from: float) -> dict:
    """Max |e| and RMS e per channel for t >= t_from (err shape (n, N), SI units)."""
    t = np.asarray(t)
    mask = t >= t_from
    if not mask.any():
        raise ValueError(f"t_from={t_from!r} is after the end of the run (t_end={t[-1]!r})")
    e = np.asarray(err)[:, mask]
    return {name: {"max_abs": float(np.max(np.abs(e[i]))),
                   "rms": float(np.sqrt(np.mean(e[i] ** 2)))}
            for i, name in enumerate(names)}


def dataclass_dict(obj) -> dict:
    """dataclasses.asdict with numpy arrays turned into lists (for JSON)."""
    def conv(v):
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        return v
    return {k: conv(v) for k, v in dataclasses.asdict(obj).items()}
