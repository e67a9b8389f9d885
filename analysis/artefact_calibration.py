"""Artefact calibration: identify the machine from a calibrated artefact, no master CMM.

The thesis (seed 002, Ch. 6) identified its prototype against a master CMM that
measured the tip in the machine frame. Here the only reference is an artefact of
known geometry (ball centres in its own frame, ball radii; a ball plate, a ball
bar, or one sphere moved to known positions), set down at a few placements whose
poses in the machine frame are unknown. SI units throughout (m, rad).

Data per probed point j: stage readings s_j (3) and laser readings r_j (3). The
tip (stylus ball centre) is trilaterated from the pivots P_i(s_ij + o_i) and the
legs l_i = r_ij + d_i (``analysis.kinematics.trilaterate``). Residuals per point (4):
  - sphere: |T_j - c_k| - (R_k + r_stylus), c_k = placement pose applied to ball k's
    known centre (the tip is the stylus ball centre, so it lies R_k + r_stylus away);
  - rigidity (3): the law of cosines of each beam pair, (l_i^2 + l_j^2 - 2 l_i l_j
    cos beta_ij - |P_i - P_j|^2) / (2 L), L a nominal leg. The machine reads six
    numbers for three degrees of freedom, so every pose carries three closures that
    need no reference at all; they identify the beam angles (which the
    trilaterated tip never uses) and tie the dead distances to the stage offsets.
Each point's 4 residuals are whitened together by their covariance, propagated from
the stage noise, the laser noise and the probe's trigger scatter (they share the
readings, so they are correlated).

Unknowns: the free machine parameters (``identification.PARAM_NAMES``, slopes h, n
fixed by default as in ``identification.calibrate``) and each placement's pose
(6; 5 for a ball bar, whose spin about its axis is invisible; 3 for one ball).
An artefact cannot see where the machine frame is: moving every pivot line by a
rigid motion of the frame, and the placements with it, leaves every residual
unchanged. Exactly null (``frame_motions``): the translations x, y, z and, with the
slopes free, the rotation about z; with the slopes fixed the rotation about z is
only nearly null (it would tilt the lines by w*n_i, w*h_i: ~2 % of w on the
prototype, exactly null on vertical lines). Rotations about x and y are nearly null
with free slopes (they change a stage's scale by w * slope). ``identifiability``
finds these from the SVD of the Jacobian at the solution. The gauge fixes them
explicitly by the machine frame's own datum (BUILD.md, Frames): the centroid of the
line points at z = 0 (mean g, mean m), the mean stage zero (mean o), the line points'
orientation about z, and with free slopes the mean slopes; the identified machine
is then complete and runs as a preset.

The rigidity closures identify the machine's inner geometry so well that no ball
artefact design, not even one ball at one spot, leaves more than the frame motions
exactly null; the design sets the conditioning. The weakest identified direction
is the legs' common length (d_a = d_b = d_c with g_b: the machine's scale), which
rests on the artefact's calibrated lengths and radii (``named_directions``).

The design (where to set the artefact) is chosen D-optimally: max log det of the
Fisher information of the identifiable parameters, each placement's pose
marginalised (Schur complement), over candidate placements in the envelope
(greedy, then a Fedorov exchange; ``weight`` makes it I-optimal, the mean predicted
tip variance). ``synthesize`` makes the data a true (as-built) machine would give;
``heldout_errors`` compares a model with the truth in the gauge frame
(``to_gauge``). The input checks at the end serve this module and
``identification.calibrate`` (chi-square, units, budget, counts).

Prototype, Table 6, 2x2 ball plate (60 mm), 6 placements x 4 balls x 9 points, laser
20 um, stage 2.5 um, probe 0.25 um (20 twins): held-out RMS tip error 234 um before,
11.8 um after, against 11.6 um predicted by the covariance (the random floor);
noise-free data leave 0.35 um (the frame's turn about z would turn the fixed slopes by
w n_i, w h_i). D-optimal design: log det 87.2, condition 112, predicted 11.6 um;
the plate flat at 6 spots of one height: 84.4, 164, 18.0 um.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.linalg import null_space
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from analysis import as_built
from analysis import kinematics as K
from analysis.identification import PARAM_NAMES, pack, unpack
from analysis.machine import Machine, load_machine

NP = len(PARAM_NAMES)
SLOPES = ("h_a", "h_b", "h_c", "n_a", "n_b", "n_c")
IDX = {n: i for i, n in enumerate(PARAM_NAMES)}


def param_scale() -> np.ndarray:
    """Working unit of each parameter: 100 um for lengths, 1 mrad for beta, 1e-3 for slopes."""
    return np.array([1e-3 if n.startswith(("beta", "h_", "n_")) else 1e-4 for n in PARAM_NAMES])


# --------------------------------------------------------------------------
# Artefacts and probing strategy
# --------------------------------------------------------------------------
@dataclass
class Artefact:
    """Calibrated artefact: ball centres in its own frame (K, 3) [m], radii (K,) [m]."""

    name: str
    centres: np.ndarray
    radii: np.ndarray
    sigma_length: float = 0.0  # standard uncertainty of each calibrated centre coordinate [m]

    def __post_init__(self):
        c = np.atleast_2d(np.asarray(self.centres, float))
        r = np.broadcast_to(np.asarray(self.radii, float), (len(c),)).copy()
        if c.shape[1] != 3 or not np.all(np.isfinite(c)):
            raise ValueError(f"artefact '{self.name}': centres must be finite, shape (K, 3); got {c.shape}")
        if not np.all((r > 0) & (r < 0.05)):
            raise ValueError(f"artefact '{self.name}': radii {r.tolist()} must be in (0, 0.05) m (millimetres given?)")
        if np.abs(c).max() > 0.5:
            raise ValueError(f"artefact '{self.name}': centre coordinate {np.abs(c).max()!r} m is implausible "
                             "(millimetres given?)")
        self.centres, self.radii = c - c.mean(axis=0), r  # centred: a placement's translation is the centroid

    @property
    def rotation_axes(self) -> np.ndarray:
        """Basis (3, q) of the rotations a placement can show: 3, 2 (collinear balls) or 0 (one ball)."""
        if len(self.centres) == 1:
            return np.zeros((3, 0))
        u, s, vt = np.linalg.svd(self.centres, full_matrices=True)
        if len(s) < 2 or s[1] < 1e-9 * s[0]:
            return vt[1:].T  # perpendicular to the bar's axis
        return np.eye(3)

    @property
    def pose_dof(self) -> int:
        return 3 + self.rotation_axes.shape[1]


def ball_plate(nx: int = 2, ny: int = 2, pitch: float = 0.06, radius: float = 0.005, **kw) -> Artefact:
    """A flat nx x ny ball plate, centres on a square grid of ``pitch`` [m] in its z = 0 plane."""
    x, y = np.meshgrid(np.arange(nx) * pitch, np.arange(ny) * pitch, indexing="ij")
    c = np.column_stack([x.ravel(), y.ravel(), np.zeros(nx * ny)])
    return Artefact(kw.pop("name", f"ball plate {nx}x{ny}, {pitch * 1e3:g} mm"), c, radius, **kw)


def ball_bar(length: float = 0.08, radius: float = 0.005, **kw) -> Artefact:
    """Two balls ``length`` [m] apart along the artefact's x axis."""
    return Artefact(kw.pop("name", f"ball bar {length * 1e3:g} mm"), [[0, 0, 0], [length, 0, 0]], radius, **kw)


def probe_directions(rings=((45.0, 4), (90.0, 4)), pole: bool = True) -> np.ndarray:
    """Unit vectors ball centre -> contact (m, 3) in the machine frame: the pole (+z) and rings.

    ``rings``: (polar angle from +z [deg], number of points); successive rings are
    rotated by half their spacing. The probe approaches along -u (it hangs below the
    tetrahedron, so it reaches the upper hemisphere and the equator). Default 9 points.
    """
    u = [[0.0, 0.0, 1.0]] if pole else []
    for k, (polar, n) in enumerate(rings):
        th = math.radians(polar)
        for a in (np.arange(n) + 0.5 * (k % 2)) * 2 * math.pi / n:
            u.append([math.sin(th) * math.cos(a), math.sin(th) * math.sin(a), math.cos(th)])
    return np.array(u)


def placement_matrix(rotvec, translation) -> tuple[np.ndarray, np.ndarray]:
    """Placements (n, 6) = rotation vector [rad] + translation [m] -> R (n, 3, 3), t (n, 3)."""
    return Rotation.from_rotvec(np.atleast_2d(rotvec)).as_matrix(), np.atleast_2d(np.asarray(translation, float))


def ball_centres(artefact: Artefact, placements) -> np.ndarray:
    """Ball centres in the machine frame (n_placements, K, 3) [m] for placements (n, 6)."""
    pl = np.atleast_2d(np.asarray(placements, float))
    R, t = placement_matrix(pl[:, :3], pl[:, 3:])
    return np.einsum("nij,kj->nki", R, artefact.centres) + t[:, None, :]


def nominal_points(machine: Machine, artefact: Artefact, placements, directions=None):
    """Planned contacts: tips (N, 3) [m], placement index (N,), ball index (N,), direction (N, 3)."""
    u = probe_directions() if directions is None else np.asarray(directions, float)
    c = ball_centres(artefact, placements)  # (n, K, 3)
    n, k = c.shape[:2]
    rho = artefact.radii + machine.probe.stylus_ball_radius
    tips = c[:, :, None, :] + rho[None, :, None, None] * u[None, None]
    pl = np.broadcast_to(np.arange(n)[:, None, None], (n, k, len(u))).ravel()
    ball = np.broadcast_to(np.arange(k)[None, :, None], (n, k, len(u))).ravel()
    return tips.reshape(-1, 3), pl, ball, np.broadcast_to(u[None, None], (n, k) + u.shape).reshape(-1, 3)


# --------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------
@dataclass
class ArtefactData:
    """Probed points: stage readings (N, 3) [m], laser readings (N, 3) [m], and for each
    point its placement index and ball index (N,). ``placements_guess`` (n, 6) is optional:
    rough placement poses (rotation vector, translation); without it the poses are
    estimated from the nominal model's sphere fits."""

    artefact: Artefact
    stage: np.ndarray
    laser: np.ndarray
    placement: np.ndarray
    ball: np.ndarray
    placements_guess: np.ndarray | None = None

    def __post_init__(self):
        for name in ("stage", "laser"):
            a = np.asarray(getattr(self, name), float)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"artefact data '{name}' must have shape (N, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"artefact data '{name}' contains non-finite values")
            setattr(self, name, a)
        self.placement = np.asarray(self.placement, int)
        self.ball = np.asarray(self.ball, int)
        n = len(self.stage)
        if not (len(self.laser) == len(self.placement) == len(self.ball) == n):
            raise ValueError("artefact data: stage, laser, placement and ball must have the same length")
        if n and (self.ball.min() < 0 or self.ball.max() >= len(self.artefact.radii)):
            bad = self.ball[(self.ball < 0) | (self.ball >= len(self.artefact.radii))][0]
            raise ValueError(f"artefact data: ball index {bad} not in the artefact ({len(self.artefact.radii)} balls)")
        if n and self.placement.min() < 0:
            raise ValueError(f"artefact data: placement index {self.placement.min()} must be >= 0")
        used = np.unique(self.placement)
        if n and not np.array_equal(used, np.arange(len(used))):
            raise ValueError(f"artefact data: placement indices must be 0..n-1 without gaps, got {used.tolist()}")
        full = np.linalg.matrix_rank(self.artefact.centres, tol=1e-6)
        for pl in used:
            probed = np.unique(self.ball[self.placement == pl])
            c = self.artefact.centres[probed]
            if np.linalg.matrix_rank(c - c.mean(axis=0), tol=1e-6) < full:
                raise ValueError(f"artefact data: placement {pl} probes balls {probed.tolist()} only; their centres "
                                 "do not fix the artefact's pose (probe balls that span it)")
            for b in probed:
                m = int(np.sum((self.placement == pl) & (self.ball == b)))
                if m < 4:
                    raise ValueError(f"artefact data: placement {pl}, ball {b} has {m} points; a sphere needs >= 4")

    @property
    def n_placements(self) -> int:
        return int(self.placement.max()) + 1 if len(self.placement) else 0


def synthesize(true_machine: Machine, artefact: Artefact, placements, seed: int = 0,
               sigma_stage: float = 2.5e-6, sigma_laser: float = 20e-6, sigma_probe: float = 0.25e-6,
               directions=None) -> ArtefactData:
    """What the true (as-built) machine reads when it probes the artefact at ``placements`` (n, 6).

    The probe triggers on the true ball surface along each approach direction (plus
    N(0, sigma_probe) along it); the readings are the true machine's inverse kinematics
    at that tip, with N(0, sigma_stage) on each stage reading and N(0, sigma_laser) on
    each laser reading [m]. A placement the true machine cannot reach raises ValueError.
    """
    rng = np.random.default_rng(seed)
    tips, pl, ball, u = nominal_points(true_machine, artefact, placements, directions)
    tips = tips + rng.normal(0.0, sigma_probe, len(tips))[:, None] * u
    pose = K.inverse(true_machine, tips)
    reach = K.reachability(true_machine, pose)
    if not reach.reachable.all():
        j = int(np.flatnonzero(~reach.reachable)[0])
        raise ValueError(f"synthesize: placement {pl[j]} ball {ball[j]} is not reachable: {reach.reason[j]}")
    return ArtefactData(artefact, pose.z + rng.normal(0, sigma_stage, pose.z.shape),
                        pose.laser + rng.normal(0, sigma_laser, pose.laser.shape), pl, ball,
                        placements_guess=None)


# --------------------------------------------------------------------------
# Model
# --------------------------------------------------------------------------
def _model(p, stage, laser, lref: float):
    """Tips (B, N, 3) and rigidity residuals (B, N, 3) [m] for parameter sets p (B, 21)."""
    p = np.atleast_2d(p)
    b, n = p.shape[0], stage.shape[0]
    z = stage[None] + p[:, None, 18:21]
    x = p[:, None, 0:12:4] + p[:, None, 1:12:4] * z
    y = p[:, None, 2:12:4] + p[:, None, 3:12:4] * z
    P = np.stack([x, y, z], axis=-1)  # (B, N, leg, xyz)
    l = laser[None] + p[:, None, 15:18]
    tip, _ = K.trilaterate(P.reshape(-1, 3, 3), l.reshape(-1, 3))
    cb = np.cos(p[:, 12:15])
    rig = np.empty((b, n, 3))
    for k, (i, j) in enumerate(K.PAIRS):
        dp = P[:, :, i] - P[:, :, j]
        rig[..., k] = (l[..., i] ** 2 + l[..., j] ** 2 - 2 * l[..., i] * l[..., j] * cb[:, None, k]
                       - np.einsum("bni,bni->bn", dp, dp)) / (2 * lref)
    return tip.reshape(b, n, 3), rig


def _centres_of(x_pose, R0, t0, E, artefact, placement, ball):
    """Ball centre of each point (N, 3) from pose increments x_pose (n_pl, q + 3)."""
    q = E.shape[1]
    w = x_pose[:, :q] @ E.T if q else np.zeros((len(x_pose), 3))
    R = R0 @ Rotation.from_rotvec(w).as_matrix()
    c = np.einsum("nij,kj->nki", R, artefact.centres) + (t0 + x_pose[:, q:])[:, None, :]
    return c[placement, ball]


def _residual_raw(p, x_pose, ctx):
    """Unwhitened residuals (B, N, 4) [m] for parameter sets p (B, 21) at one pose set."""
    tip, rig = _model(p, ctx["stage"], ctx["laser"], ctx["lref"])
    c = _centres_of(x_pose, ctx["R0"], ctx["t0"], ctx["E"], ctx["art"], ctx["pl"], ctx["ball"])
    rad = np.linalg.norm(tip - c[None], axis=2) - ctx["rho"][None]
    return np.concatenate([rad[..., None], rig], axis=2)


def _kabsch(a, b):
    """R, t minimising |R a + t - b| for point sets (K, 3) (a centred)."""
    if len(a) == 1:
        return np.eye(3), b[0] - a[0]
    bc = b.mean(axis=0)
    u, _, vt = np.linalg.svd((b - bc).T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1, 1, d]) @ vt, bc - (u @ np.diag([1, 1, d]) @ vt) @ a.mean(axis=0)


def initial_placements(nominal: Machine, data: ArtefactData) -> np.ndarray:
    """Placement poses (n, 6) from the nominal model: a sphere fit per ball, then Kabsch."""
    tip, _ = _model(pack(nominal)[None], data.stage, data.laser, 0.4)
    tip = tip[0]
    art = data.artefact
    out = np.zeros((data.n_placements, 6))
    for pl in range(data.n_placements):
        balls = np.unique(data.ball[data.placement == pl])
        cen = []
        for b in balls:
            X = tip[(data.placement == pl) & (data.ball == b)]
            m = X.mean(axis=0)
            A = np.column_stack([2 * (X - m), np.ones(len(X))])
            sol = np.linalg.lstsq(A, np.sum((X - m) ** 2, axis=1), rcond=None)[0]
            cen.append(sol[:3] + m)
        R, t = _kabsch(art.centres[balls], np.array(cen))
        out[pl] = np.concatenate([Rotation.from_matrix(R).as_rotvec(), t])
    return out


def _whitening(p0, x_pose, ctx, sigma_stage, sigma_laser, sigma_probe, rigidity: bool = True):
    """Per-point inverse Cholesky factors (N, 4, 4) of the residuals' covariance
    (without ``rigidity``: the sphere residual alone, the rigidity rows weighted 0)."""
    base = _residual_raw(p0[None], x_pose, ctx)[0]
    n = len(ctx["stage"])
    C = np.zeros((n, 4, 4))
    eps = 1e-7
    for kind, sig in (("stage", sigma_stage), ("laser", sigma_laser)):
        for i in range(3):
            c2 = dict(ctx)
            a = ctx[kind].copy()
            a[:, i] += eps
            c2[kind] = a
            j = (_residual_raw(p0[None], x_pose, c2)[0] - base) / eps
            C += sig**2 * j[:, :, None] * j[:, None, :]
    C[:, 0, 0] += sigma_probe**2 + ctx["art"].sigma_length**2
    if not rigidity:
        W = np.zeros((n, 4, 4))
        W[:, 0, 0] = 1 / np.sqrt(C[:, 0, 0])
        return W
    C += 1e-30 * np.eye(4)[None]
    return np.linalg.inv(np.linalg.cholesky(C))


# --------------------------------------------------------------------------
# Gauge, frame motions, identifiability
# --------------------------------------------------------------------------
def frame_motions(machine: Machine) -> dict:
    """Parameter change (21,) per unit rigid motion of the machine frame (first order, SI).

    tx, ty, tz [per m], rz, rx, ry [per rad]: the pivot lines moved by that motion,
    re-expressed as g, h, m, n, o. tx, ty, tz and (slopes free) rz leave every artefact
    residual unchanged; rx, ry change each stage's scale by w * slope (not a parameter),
    so they are null only on vertical lines.
    """
    p = pack(machine)
    g, h, m, n = p[0:12:4], p[1:12:4], p[2:12:4], p[3:12:4]
    out = {k: np.zeros(NP) for k in ("tx", "ty", "tz", "rz", "rx", "ry")}
    for i, leg in enumerate("abc"):
        out["tx"][IDX[f"g_{leg}"]] = 1.0
        out["ty"][IDX[f"m_{leg}"]] = 1.0
        out["tz"][[IDX[f"o_{leg}"], IDX[f"g_{leg}"], IDX[f"m_{leg}"]]] = (1.0, -h[i], -n[i])
        out["rz"][[IDX[f"g_{leg}"], IDX[f"m_{leg}"], IDX[f"h_{leg}"], IDX[f"n_{leg}"]]] = (-m[i], g[i], -n[i], h[i])
        # about x (y -> y - w z, z -> z + w y): o += w m, n -= w, g -= w h m
        out["rx"][[IDX[f"o_{leg}"], IDX[f"n_{leg}"], IDX[f"g_{leg}"], IDX[f"h_{leg}"]]] = (m[i], -1.0, -h[i] * m[i],
                                                                                          -h[i] * n[i])
        # about y (x -> x + w z, z -> z - w x): o -= w g, h += w, m += w n g
        out["ry"][[IDX[f"o_{leg}"], IDX[f"h_{leg}"], IDX[f"m_{leg}"], IDX[f"n_{leg}"]]] = (-g[i], 1.0, n[i] * g[i],
                                                                                          h[i] * n[i])
    return out


def named_directions(machine: Machine) -> dict:
    """``frame_motions`` plus the common dead distance 'd_common' (d_a = d_b = d_c: the legs' common
    length, the machine's scale, which only the artefact's calibrated lengths and radii fix well)."""
    out = frame_motions(machine)
    out["d_common"] = np.isin(np.arange(NP), [IDX["d_a"], IDX["d_b"], IDX["d_c"]]).astype(float)
    return out


def gauge_rows(nominal: Machine, free) -> tuple[np.ndarray, list[str]]:
    """The frame datum as linear constraints C dp = 0 on the free parameters: (rows (q, 21), names)."""
    free = np.asarray(free, bool)
    G = nominal.G
    S = float(np.sum(G[:, 0] ** 2 + G[:, 1] ** 2))
    rows, names = [], []

    def add(name, coeffs):
        r = np.zeros(NP)
        for k, v in coeffs.items():
            r[IDX[k]] = v
        if np.any(r[free] != 0):
            rows.append(r * free)
            names.append(name)

    add("frame x: mean g", {f"g_{l}": 1 / 3 for l in "abc"})
    add("frame y: mean m", {f"m_{l}": 1 / 3 for l in "abc"})
    add("frame z: mean o", {f"o_{l}": 1 / 3 for l in "abc"})
    rz = {f"g_{l}": -G[i, 1] / S for i, l in enumerate("abc")}
    rz.update({f"m_{l}": G[i, 0] / S for i, l in enumerate("abc")})
    add("frame rotation about z: line points", rz)
    add("frame tilt about y: mean h", {f"h_{l}": 1 / 3 for l in "abc"})
    add("frame tilt about x: mean n", {f"n_{l}": -1 / 3 for l in "abc"})
    return np.array(rows).reshape(-1, NP), names


def to_gauge(nominal: Machine, true: Machine) -> tuple[Machine, np.ndarray]:
    """The machine equivalent to ``true`` (the same readings give the same tips, moved rigidly)
    whose frame datum (mean g, m, o, rotation about z) equals the nominal's.

    Returns (machine, (w, tx, ty, tz)): rotation about z [rad] then translation [m]
    applied to ``true``'s pivot lines. Exact (no linearisation); the slopes rotate with it.
    """
    C, _ = gauge_rows(nominal, np.ones(NP, bool))
    C = C[:4]
    p0 = pack(nominal)

    def moved(q):
        w, tx, ty, tz = q
        m = unpack(true, pack(true))
        cw, sw = math.cos(w), math.sin(w)
        for line in m.pivot_lines:
            g, h, mm, n = line.g, line.h, line.m, line.n
            h2, n2 = cw * h - sw * n, sw * h + cw * n
            line.g, line.h = cw * g - sw * mm + tx - h2 * tz, h2
            line.m, line.n = sw * g + cw * mm + ty - n2 * tz, n2
            line.o = line.o + tz
        return m

    q = np.zeros(4)
    for _ in range(4):
        f = C @ (pack(moved(q)) - p0)
        J = np.column_stack([(C @ (pack(moved(q + 1e-7 * e)) - p0) - f) / 1e-7 for e in np.eye(4)])
        q = q - np.linalg.solve(J, f)
    return moved(q), q


def _name_vector(v, names, k: int = 4) -> str:
    """A parameter-space direction as its largest normalised terms, e.g. '+0.58 g_a +0.58 g_b ...'."""
    v = v / np.abs(v).max()
    top = np.argsort(-np.abs(v))[:k]
    return " ".join(f"{v[i]:+.2f} {names[i]}" for i in top if abs(v[i]) > 0.05)


@dataclass
class Identifiability:
    """SVD of the whitened Jacobian of the free parameters, placements' poses marginalised.

    Parameters in the working units of ``param_scale`` (100 um, 1 mrad, 1e-3)."""

    names: list  # free parameter names
    singular_values: np.ndarray  # descending
    vectors: np.ndarray  # (n_free, n_free) right singular vectors (columns), working units
    null: list  # [(singular value / max, named combination, {frame motion: fraction inside})]
    n_null: int  # directions below rel_null
    n_nearly_null: int  # directions below rel_nearly
    condition_number: float  # on the identifiable subspace (above rel_null)
    motion_residual: dict  # frame motion -> |J v| / |J| |v| (0: exactly null)


def _marginal(Jm, Jq, rows_pl=None):
    """Jm with the column space of Jq projected out (the poses marginalised).

    With ``rows_pl`` (the placement of each row) Jq is the compact (rows, q) form of
    ``_jacobians`` and each placement's block is projected out on its own."""
    if Jq.shape[1] == 0:
        return Jm
    if rows_pl is None:
        Q, _ = np.linalg.qr(Jq)
        return Jm - Q @ (Q.T @ Jm)
    out = Jm.copy()
    for k in np.unique(rows_pl):
        sel = rows_pl == k
        Q, _ = np.linalg.qr(Jq[sel])
        out[sel] -= Q @ (Q.T @ Jm[sel])
    return out


def identifiability(Jm_free, Jq, names, motions=None, rel_null: float = 1e-7,
                    rel_nearly: float = 1e-2, rows_pl=None) -> Identifiability:
    """Name what the data cannot separate. Jm_free (rows, n_free) and Jq (rows, n_pose) whitened,
    in working units (Jq compact with ``rows_pl``, see ``_marginal``); ``motions``: name ->
    (n_free,) frame motion in the same units."""
    Jr = _marginal(Jm_free, Jq, rows_pl)
    _, s, vt = np.linalg.svd(Jr, full_matrices=False)
    smax = s[0]
    n_null = int(np.sum(s < rel_null * smax))
    n_near = int(np.sum(s < rel_nearly * smax))
    motions = motions or {}
    mres, null = {}, []
    for k, v in motions.items():
        nv = np.linalg.norm(v)
        mres[k] = float(np.linalg.norm(Jr @ v) / (smax * nv)) if nv > 0 else float("nan")
    for j in range(len(s) - n_near, len(s)):
        v = vt[j]
        frac = {k: float(abs(v @ m) / np.linalg.norm(m)) for k, m in motions.items() if np.linalg.norm(m) > 0}
        null.append((float(s[j] / smax), _name_vector(v, names), {k: round(f, 3) for k, f in frac.items() if f > 0.1}))
    ok = s[s >= rel_null * smax]
    return Identifiability(names=list(names), singular_values=s, vectors=vt.T, null=null, n_null=n_null,
                           n_nearly_null=n_near, condition_number=float(ok[0] / ok[-1]), motion_residual=mres)


# --------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------
@dataclass
class ArtefactCalibrationResult:
    machine: Machine  # identified, complete (gauge parameters at the nominal datum)
    params: np.ndarray  # (21,) [m, rad, -]
    sigma: np.ndarray  # (21,) standard uncertainty (0: fixed)
    covariance: np.ndarray  # (21, 21), singular along the gauge and the fixed parameters
    correlation: np.ndarray  # (21, 21)
    placements: np.ndarray  # (n, 6) identified placement poses (rotation vector, translation)
    condition_number: float  # of the gauged problem, poses marginalised, working units
    identifiability: Identifiability  # before the gauge (all free parameters)
    gauge: list  # names of the datum constraints
    fixed: list  # parameters held at nominal
    chi2: float
    dof: int
    chi2_test: "Chi2Test"
    residual_rms_sphere: float  # [m]
    residual_rms_rigidity: float  # [m]
    n_points: int
    n_identifiable: int
    seconds: float
    names: tuple = tuple(PARAM_NAMES)


def _context(nominal, data, x0_pl):
    art = data.artefact
    R0, t0 = placement_matrix(x0_pl[:, :3], x0_pl[:, 3:])
    lref = float(np.mean(nominal.d) + nominal.laser.measuring_range / 2)  # a nominal leg [m]
    return {"stage": data.stage, "laser": data.laser, "lref": lref,
            "R0": R0, "t0": t0, "E": art.rotation_axes, "art": art, "pl": data.placement, "ball": data.ball,
            "rho": art.radii[data.ball] + nominal.probe.stylus_ball_radius}


def _jacobians(p, x_pose, ctx, Winv, D, qscale):
    """Whitened residual (4N,), machine Jacobian (4N, 21) per working unit, pose Jacobian (4N, q)
    (each row's derivative by its own placement's pose; ``_dense_pose`` spreads it out).

    Central differences of 1e-3 working units (0.1 um, 1 urad), all parameters in one batch;
    the poses move only the ball centres, so their columns reuse the tips.
    """
    n_pl, q = x_pose.shape
    h = 1e-3
    P = np.vstack([p, p[None] + h * np.diag(D), p[None] - h * np.diag(D)])
    tip, rig = _model(P, ctx["stage"], ctx["laser"], ctx["lref"])  # (43, N, 3)
    c = _centres_of(x_pose, ctx["R0"], ctx["t0"], ctx["E"], ctx["art"], ctx["pl"], ctx["ball"])
    rad = np.linalg.norm(tip - c[None], axis=2) - ctx["rho"][None]
    w = np.einsum("nij,bnj->bni", Winv, np.concatenate([rad[..., None], rig], axis=2))
    r = w[0].ravel()
    Jm = ((w[1:NP + 1] - w[NP + 1:]).reshape(NP, -1) / (2 * h)).T
    n = len(ctx["stage"])
    Jq = np.zeros((n, 4, q))
    for k in range(q):
        d = []
        for sgn in (1, -1):
            xp = x_pose.copy()
            xp[:, k] += sgn * h * qscale[k]
            ck = _centres_of(xp, ctx["R0"], ctx["t0"], ctx["E"], ctx["art"], ctx["pl"], ctx["ball"])
            d.append(np.linalg.norm(tip[0] - ck, axis=1))
        drad = (d[0] - d[1]) / (2 * h)
        Jq[:, :, k] = Winv[:, :, 0] * drad[:, None]
    return r, Jm, Jq.reshape(4 * n, q)


def _dense_pose(Jq, pl, n_pl):
    """(4N, q) per-row pose derivatives -> the dense (4N, n_pl * q) block-diagonal Jacobian."""
    q = Jq.shape[1]
    out = np.zeros((len(Jq), n_pl * q))
    rows = np.arange(len(Jq))
    for k in range(q):
        out[rows, np.repeat(pl, 4) * q + k] = Jq[:, k]
    return out


def _lm(x, evaluate, max_iter: int = 50, tol: float = 1e-9):
    """Levenberg-Marquardt on the normal equations (few unknowns, many residuals)."""
    r, J = evaluate(x)
    cost = r @ r
    lam = 1e-6
    for it in range(max_iter):
        A, g = J.T @ J, J.T @ r
        dA = np.diag(np.diag(A))
        while True:
            step = -np.linalg.solve(A + lam * dA, g)
            if np.max(np.abs(step)) < 1e-9:  # converged: a rounding-level step (working units)
                return x, r, J, it
            r2, J2 = evaluate(x + step)
            c2 = r2 @ r2
            if c2 <= cost:
                break
            if c2 - cost <= tol * cost:  # no descent left above the rounding of the differences
                return x, r, J, it
            lam *= 10
            if lam > 1e12:
                return x, r, J, it
        x, r, J = x + step, r2, J2
        lam = max(lam / 10, 1e-12)
        done = cost - c2 <= tol * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-7
        cost = c2
        if done:
            break
    return x, r, J, it


def calibrate_artefact(nominal: Machine, data: ArtefactData, sigma_stage: float = 2.5e-6,
                       sigma_laser: float = 20e-6, sigma_probe: float = 0.25e-6, fix=SLOPES,
                       scale_by_chi2: bool = False, alpha: float = 0.01,
                       rigidity: bool = True) -> ArtefactCalibrationResult:
    """Identify the machine from artefact data alone (module docstring).

    ``sigma_*``: standard uncertainties of a stage reading, a laser reading and the
    probe's trigger point [m]; ``fix``: parameters held at nominal (slopes by default);
    the frame's datum is held by the gauge. ``scale_by_chi2`` inflates the covariance by
    chi2/dof when above 1 (as ``identification.calibrate`` does); off by default, the
    chi-square test says whether the stated sigmas hold. ``rigidity=False`` uses the sphere
    residuals alone (then the beam angles must be in ``fix``: the tip does not depend on them).
    """
    t_start = time.perf_counter()
    unknown = [f for f in fix if f not in PARAM_NAMES]
    if unknown:
        raise ValueError(f"calibrate_artefact: unknown parameter(s) to fix {unknown}; known: {PARAM_NAMES}")
    for name, v in (("sigma_stage", sigma_stage), ("sigma_laser", sigma_laser), ("sigma_probe", sigma_probe)):
        if not (math.isfinite(v) and 0 <= v < 1e-3):
            raise ValueError(f"calibrate_artefact: {name} = {v!r} must be a standard uncertainty in metres "
                             "in [0, 1e-3)")
    if not rigidity and not {"beta_ab", "beta_bc", "beta_ca"} <= set(fix):
        raise ValueError("calibrate_artefact: rigidity=False needs beta_ab, beta_bc, beta_ca in fix "
                         "(the trilaterated tip does not depend on the beam angles)")
    check_reading_units(data.stage, data.laser, nominal)
    p0 = pack(nominal)
    free = np.array([n not in fix for n in PARAM_NAMES])
    D = param_scale()
    C, gauge_names = gauge_rows(nominal, free)
    F = np.eye(NP)[:, free]
    Bf = null_space(C @ np.diag(D) @ F) if len(C) else np.eye(free.sum())  # (n_free, n_id), working units
    B = np.diag(D) @ F @ Bf  # (21, n_id): SI per working unit
    n_id = B.shape[1]
    art = data.artefact
    q = art.pose_dof
    qscale = np.concatenate([np.full(q - 3, 1e-3), np.full(3, 1e-4)])
    n_pl = data.n_placements
    per = 4 if rigidity else 1
    check_enough_observations(per * len(data.stage), n_id + q * n_pl, f"residuals ({per} per point)")
    x0_pl = initial_placements(nominal, data) if data.placements_guess is None else \
        np.asarray(data.placements_guess, float)[:n_pl]
    ctx = _context(nominal, data, x0_pl)
    zero_pose = np.zeros((n_pl, q))
    Winv = _whitening(p0, zero_pose, ctx, sigma_stage, sigma_laser, sigma_probe, rigidity)

    def split(x):
        return p0 + B @ x[:n_id], x[n_id:].reshape(n_pl, q) * qscale

    def evaluate(x):
        p, xp = split(x)
        r, Jm, Jq = _jacobians(p, xp, ctx, Winv, D, qscale)
        return r, np.hstack([Jm @ (B / D[:, None]), _dense_pose(Jq, data.placement, n_pl)])

    # From the sphere-fit start (or the given guesses) a few Gauss-Newton steps converge.
    x, r, _, n_iter = _lm(np.zeros(n_id + n_pl * q), evaluate)
    p, xp = split(x)
    r, Jm, Jqc = _jacobians(p, xp, ctx, Winv, D, qscale)
    Jq = _dense_pose(Jqc, data.placement, n_pl)
    rows_pl = np.repeat(data.placement, 4)
    chi2 = float(r @ r)
    dof = per * len(data.stage) - (n_id + n_pl * q)
    test = chi2_test_value(chi2, dof, alpha)
    Jg = np.hstack([Jm @ (B / D[:, None]), Jq])
    cov_x = np.linalg.inv(Jg.T @ Jg)
    if scale_by_chi2:
        cov_x *= max(1.0, chi2 / dof)
    cov = B @ cov_x[:n_id, :n_id] @ B.T
    sig = np.sqrt(np.clip(np.diag(cov), 0, None))
    corr = np.eye(NP)
    nz = sig > 0
    corr[np.ix_(nz, nz)] = cov[np.ix_(nz, nz)] / np.outer(sig[nz], sig[nz])
    # Identifiability before the gauge: every free parameter, poses marginalised.
    Jfree = Jm[:, free]
    mot = {k: (v / D)[free] for k, v in named_directions(nominal).items()}
    ident = identifiability(Jfree, Jqc, [n for n, f in zip(PARAM_NAMES, free) if f], mot, rows_pl=rows_pl)
    sg = np.linalg.svd(_marginal(Jm @ (B / D[:, None]), Jqc, rows_pl), compute_uv=False)
    raw = _residual_raw(p[None], xp, ctx)[0]
    w = xp[:, :q - 3] @ art.rotation_axes.T if q > 3 else np.zeros((n_pl, 3))
    R0 = ctx["R0"] @ Rotation.from_rotvec(w).as_matrix()
    placements = np.column_stack([Rotation.from_matrix(R0).as_rotvec(), ctx["t0"] + xp[:, q - 3:]])
    return ArtefactCalibrationResult(
        machine=unpack(nominal, p), params=p, sigma=sig, covariance=cov, correlation=corr, placements=placements,
        condition_number=float(sg[0] / sg[-1]), identifiability=ident, gauge=gauge_names, fixed=list(fix),
        chi2=chi2, dof=dof, chi2_test=test, residual_rms_sphere=float(np.sqrt(np.mean(raw[:, 0] ** 2))),
        residual_rms_rigidity=float(np.sqrt(np.mean(raw[:, 1:] ** 2))), n_points=len(data.stage),
        n_identifiable=n_id, seconds=time.perf_counter() - t_start)


# --------------------------------------------------------------------------
# Optimal design
# --------------------------------------------------------------------------
def candidate_placements(machine: Machine, artefact: Artefact, n_grid: int = 3, margin: float = 0.0,
                         tilts_deg=(0.0, 45.0, 90.0), spins_deg=(0.0, 45.0), directions=None) -> np.ndarray:
    """Placements (M, 6) whose ball centres lie in the work envelope and whose probe points all reach.

    Orientations: the artefact's z axis tilted by each of ``tilts_deg`` about each of 4
    horizontal axes (x, y, the diagonals), after a spin about its own z by ``spins_deg``;
    positions: an n_grid^3 grid of the centroid over the range that keeps every ball centre
    inside the envelope (less ``margin``).
    """
    rots = []
    for spin in spins_deg:
        Rs = Rotation.from_euler("z", spin, degrees=True)
        for tilt in tilts_deg:
            axes = [0.0] if tilt == 0 else [0.0, 45.0, 90.0, 135.0]
            for az in axes:
                ax = np.array([math.cos(math.radians(az)), math.sin(math.radians(az)), 0.0])
                rots.append((Rotation.from_rotvec(math.radians(tilt) * ax) * Rs).as_rotvec())
    c = np.asarray(machine.envelope_centre)
    half = machine.envelope_size / 2 - margin
    u = np.linspace(-1.0, 1.0, n_grid) if n_grid > 1 else np.zeros(1)
    unit = np.stack(np.meshgrid(u, u, u, indexing="ij"), axis=-1).reshape(-1, 3)
    cand = []
    for r in rots:
        ext = np.abs(Rotation.from_rotvec(r).apply(artefact.centres)).max(axis=0)  # per axis [m]
        room = half - ext
        if np.any(room < 0):
            continue
        pos = np.unique(np.round(c + unit * room, 12), axis=0)  # the centroid's range keeps every ball inside
        cand += [np.concatenate([r, t]) for t in pos]
    cand = np.array(cand).reshape(-1, 6)
    tips, pl, _, _ = nominal_points(machine, artefact, cand, directions)
    reach = K.reachability(machine, K.inverse(machine, tips)).reachable
    ok = np.ones(len(cand), bool)
    np.logical_and.at(ok, pl, reach)
    return cand[ok]


def placement_information(machine: Machine, artefact: Artefact, placements, sigma_stage: float = 2.5e-6,
                          sigma_laser: float = 20e-6, sigma_probe: float = 0.25e-6, fix=SLOPES, directions=None,
                          gauge: bool = True, rigidity: bool = True):
    """Fisher information of the machine parameters from each placement, its pose marginalised.

    Returns (info (M, n, n), names or basis): with ``gauge`` on the identifiable subspace
    (n = n_identifiable, basis B (21, n), SI per working unit), else on the free
    parameters (working units). Evaluated at ``machine`` (a local design).
    """
    pl_arr = np.atleast_2d(np.asarray(placements, float))
    tips, pl, ball, _ = nominal_points(machine, artefact, pl_arr, directions)
    pose = K.inverse(machine, tips)
    data = ArtefactData(artefact, pose.z, pose.laser, pl, ball, placements_guess=pl_arr)
    p0 = pack(machine)
    free = np.array([n not in fix for n in PARAM_NAMES])
    D = param_scale()
    q = artefact.pose_dof
    qscale = np.concatenate([np.full(q - 3, 1e-3), np.full(3, 1e-4)])
    ctx = _context(machine, data, pl_arr)
    xp = np.zeros((len(pl_arr), q))
    Winv = _whitening(p0, xp, ctx, sigma_stage, sigma_laser, sigma_probe, rigidity)
    _, Jm, Jq = _jacobians(p0, xp, ctx, Winv, D, qscale)
    if gauge:
        C, _ = gauge_rows(machine, free)
        Bf = null_space(C @ np.diag(D) @ np.eye(NP)[:, free])
        A = Jm[:, free] @ Bf
        basis = np.diag(D) @ np.eye(NP)[:, free] @ Bf
    else:
        A = Jm[:, free]
        basis = [n for n, f in zip(PARAM_NAMES, free) if f]
    m = A.shape[0] // len(pl_arr)  # rows per placement (nominal_points orders them by placement)
    Ab = A.reshape(len(pl_arr), m, -1)
    Q, _ = np.linalg.qr(Jq.reshape(len(pl_arr), m, q))
    Ar = Ab - Q @ (np.swapaxes(Q, 1, 2) @ Ab)
    info = np.swapaxes(Ar, 1, 2) @ Ar
    return info, basis


def _logdet(M):
    s, v = np.linalg.slogdet(M)
    return v if s > 0 else -np.inf


def tip_moment(machine: Machine, basis, n: int = 200, seed: int = 0) -> np.ndarray:
    """W = mean over n envelope tips of G^T G (G: d tip / d x, x the identifiable coordinates of
    ``basis``): trace(W M^-1) is the mean tip variance over the envelope [m^2] for information M."""
    Gt = tip_parameter_jacobian(machine, envelope_points(machine, n, seed)) @ basis  # (n, 3, n_id)
    return np.einsum("nip,niq->pq", Gt, Gt) / len(Gt)


def d_optimal_design(info, n: int, exchange_passes: int = 3, weight=None) -> tuple[np.ndarray, float]:
    """Choose n of the M placements maximising log det(sum of their information) (D-optimal);
    with ``weight`` W (``tip_moment``) minimising trace(W M^-1) instead (I-optimal: the mean
    predicted tip variance over the envelope).

    Greedy (a tiny ridge lets it start from a rank-deficient sum), then a Fedorov
    exchange: swap a chosen placement for an unchosen one while the criterion improves.
    Returns (indices, criterion): log det, or the mean tip variance [m^2] with ``weight``.
    """
    info = np.asarray(info)
    M, p, _ = info.shape
    if n > M:
        raise ValueError(f"d_optimal_design: n = {n} placements asked, only {M} candidates")
    ridge = 1e-9 * np.trace(info.sum(axis=0)) / p * np.eye(p)

    def crit(S):
        if weight is None:
            return _logdet(S)
        try:
            return -float(np.trace(weight @ np.linalg.inv(S)))
        except np.linalg.LinAlgError:
            return -np.inf

    chosen: list[int] = []
    S = ridge.copy()
    for _ in range(n):
        scores = np.array([crit(S + info[k]) if k not in chosen else -np.inf for k in range(M)])
        k = int(np.argmax(scores))
        chosen.append(k)
        S = S + info[k]
    best = crit(S)
    for _ in range(exchange_passes):
        improved = False
        for a in range(n):
            base = S - info[chosen[a]]
            scores = np.array([crit(base + info[k]) if k not in chosen else -np.inf for k in range(M)])
            k = int(np.argmax(scores))
            if scores[k] > best + 1e-12 * abs(best):
                S, best, chosen[a], improved = base + info[k], scores[k], k, True
        if not improved:
            break
    final = crit(S - ridge)
    return np.array(chosen), float(final if weight is None else -final)


def naive_design(machine: Machine, n: int = 6) -> np.ndarray:
    """A placement plan without thought: the artefact flat (untilted, unspun) at n spots of a
    horizontal circle at the envelope centre's height (no vertical spread, no tilt)."""
    c = np.asarray(machine.envelope_centre)
    a = np.arange(n) * 2 * np.pi / n
    r = 0.2 * machine.envelope_size
    return np.column_stack([np.zeros((n, 3)), c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full(n, c[2])])


@dataclass
class DesignSummary:
    log_det: float  # of the information on the identifiable subspace (working units)
    condition_number: float  # sqrt(max/min eigenvalue) of that information
    sigma: np.ndarray  # predicted standard uncertainty of each parameter (21,) [SI]
    rms_tip_sigma: float  # predicted RMS tip standard uncertainty over the held-out envelope points [m]


def design_summary(machine: Machine, info, basis, n_heldout: int = 200, seed: int = 0) -> DesignSummary:
    """What a design's information promises: log det, condition, parameter sigmas, tip sigma."""
    M = np.asarray(info).sum(axis=0) if np.ndim(info) == 3 else np.asarray(info)
    ev = np.linalg.eigvalsh(M)
    cov_x = np.linalg.pinv(M)
    cov = basis @ cov_x @ basis.T
    Gt = tip_parameter_jacobian(machine, envelope_points(machine, n_heldout, seed))
    ct = np.einsum("nip,pq,njq->nij", Gt, cov, Gt)
    return DesignSummary(log_det=_logdet(M), condition_number=float(np.sqrt(ev.max() / max(ev.min(), 1e-300))),
                         sigma=np.sqrt(np.clip(np.diag(cov), 0, None)),
                         rms_tip_sigma=float(np.sqrt(np.mean(np.trace(ct, axis1=1, axis2=2)))))


# --------------------------------------------------------------------------
# Evaluation on held-out poses
# --------------------------------------------------------------------------
def envelope_points(machine: Machine, n: int, seed: int = 0) -> np.ndarray:
    """n tips uniform in the work-envelope cube (n, 3) [m]."""
    rng = np.random.default_rng(seed)
    return np.asarray(machine.envelope_centre) + rng.uniform(-0.5, 0.5, (n, 3)) * machine.envelope_size


def tip_parameter_jacobian(machine: Machine, tips) -> np.ndarray:
    """d tip / d params at fixed readings (N, 3, 21), at the readings of ``tips`` on ``machine``."""
    pose = K.inverse(machine, tips)
    p = pack(machine)
    D = param_scale()
    h = 1e-3
    P = np.vstack([p, p[None] + h * np.diag(D)])
    t, _ = _model(P, pose.z, pose.laser, 0.4)
    return np.transpose((t[1:] - t[0]) / (h * D[:, None, None]), (1, 2, 0))


def rigid_residual(measured, true) -> np.ndarray:
    """``measured`` (n, 3) less the rigid motion (Kabsch, no scale) that best maps ``true`` onto it [m]:
    the part of a tip error field that no choice of the machine frame removes."""
    A, B = np.asarray(true, float), np.asarray(measured, float)
    a0, b0 = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - a0).T @ (B - b0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return B - ((A - a0) @ R.T + b0)


def heldout_errors(model: Machine, true: Machine, n: int = 500, seed: int = 12) -> np.ndarray:
    """Tip errors (n, 3) [m] of ``model`` against ``true`` at n envelope poses (noise-free readings).

    Compare in one frame: pass ``true`` through ``to_gauge`` first when ``model`` comes
    from an artefact calibration (its frame datum is the nominal's).
    """
    tips = envelope_points(true, n, seed)
    pose = K.inverse(true, tips)
    est, _ = _model(pack(model)[None], pose.z, pose.laser, 0.4)
    return est[0] - tips


# --------------------------------------------------------------------------
# Input checks (shared with identification.calibrate)
# --------------------------------------------------------------------------
@dataclass
class Chi2Test:
    chi2: float
    dof: int
    p_value: float  # P(chi2_dof >= chi2)
    alpha: float
    fits: bool  # the model fits the data with the stated sigmas at level alpha
    verdict: str  # "fits" | "does not fit"
    message: str

    def require(self):
        """Raise ValueError (naming chi2/dof) if the data do not fit."""
        if not self.fits:
            raise ValueError(self.message)
        return self


def chi2_test_value(chi2: float, dof: int, alpha: float = 0.01) -> Chi2Test:
    """Chi-square of whitened residuals against the stated sigmas: two-sided at level ``alpha``.

    Too large: the model or the sigmas are wrong (or outliers); too small: the stated
    sigmas are pessimistic. ValueError names a non-finite chi2 or dof < 1.
    """
    if not (isinstance(dof, (int, np.integer)) and dof >= 1):
        raise ValueError(f"chi-square test: dof = {dof!r} must be an integer >= 1 (more residuals than unknowns)")
    if not (math.isfinite(chi2) and chi2 >= 0):
        raise ValueError(f"chi-square test: chi2 = {chi2!r} must be finite and >= 0")
    p_hi = float(stats.chi2.sf(chi2, dof))
    p_lo = float(stats.chi2.cdf(chi2, dof))
    fits = min(p_hi, p_lo) >= alpha / 2
    big = " (residuals larger than the stated sigmas: wrong model, wrong sigmas or outliers)"
    small = " (residuals smaller than the stated sigmas: sigmas too pessimistic)"
    why = "" if fits else big if p_hi < alpha / 2 else small
    msg = (f"chi2 = {chi2:.1f} for dof = {dof} (chi2/dof = {chi2 / dof:.3f}, p = {p_hi:.3g}): "
           f"{'fits' if fits else 'does not fit'}{why}")
    return Chi2Test(chi2=float(chi2), dof=int(dof), p_value=p_hi, alpha=alpha, fits=fits,
                    verdict="fits" if fits else "does not fit", message=msg)


def chi2_test(whitened_residuals, dof: int, alpha: float = 0.01) -> Chi2Test:
    """``chi2_test_value`` of the sum of squares of the whitened residual vector."""
    r = np.asarray(whitened_residuals, float).ravel()
    if not np.all(np.isfinite(r)):
        raise ValueError(f"chi-square test: residual {int(np.flatnonzero(~np.isfinite(r))[0])} is not finite")
    return chi2_test_value(float(r @ r), dof, alpha)


def check_unit(name: str, values, low: float, high: float, unit: str = "m") -> None:
    """ValueError naming the first value of ``name`` outside [low, high] [unit], with a
    millimetre hint when the value / 1000 would have fitted."""
    a = np.asarray(values, float)
    bad = ~np.isfinite(a) | (a < low) | (a > high)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        v = float(a[idx])
        hint = " (millimetres given for metres?)" if unit == "m" and math.isfinite(v) and low <= v / 1e3 <= high else ""
        raise ValueError(f"{name}{list(idx)} = {v!r} {unit} is outside [{low:g}, {high:g}] {unit}{hint}")


def check_reading_units(stage, laser, machine: Machine, tip=None) -> None:
    """Stage readings within the stage travel (+10 mm), laser readings within [-10 mm, MR + 10 mm],
    master tips (if given) within 1 m of the envelope centre; all in metres."""
    s = machine.stage
    check_unit("stage reading", stage, s.z_min - 0.01, s.z_max + 0.01)
    check_unit("laser reading", laser, -0.01, machine.laser.measuring_range + 0.01)
    if tip is not None:
        c = np.asarray(machine.envelope_centre)
        t = np.asarray(tip, float)
        check_unit("master tip", t, float(c.min()) - 1.0, float(c.max()) + 1.0)


@dataclass
class BudgetCheck:
    offenders: list  # [(name, move, bound)] in SI
    message: str

    @property
    def ok(self) -> bool:
        return not self.offenders

    def require(self):
        if self.offenders:
            raise ValueError(self.message)
        return self


def budget_check(moves, scale, normal=None, sigma=None, k: float = 3.0, names=PARAM_NAMES) -> BudgetCheck:
    """Parameters that moved (identified - nominal) by more than their budget allows.

    ``scale``/``normal``: ``as_built.budget_halfwidths(budget)`` (half-width of a
    rectangular term, sigma of a normal one). Bound: the half-width, or k sigma for a
    normal term, plus k times the parameter's own standard uncertainty ``sigma`` if given.
    Parameters without a budget (scale 0) are not checked.
    """
    moves = np.asarray(moves, float)
    scale = np.asarray(scale, float)
    normal = np.zeros(len(scale), bool) if normal is None else np.asarray(normal, bool)
    sig = np.zeros(len(scale)) if sigma is None else np.asarray(sigma, float)
    bound = np.where(normal, k * scale, scale) + k * sig
    bad = (scale > 0) & (np.abs(moves) > bound)
    off = [(names[i], float(moves[i]), float(bound[i])) for i in np.flatnonzero(bad)]
    unit = {True: "urad", False: "um"}
    msg = "; ".join(f"parameter {n} moved by {m * 1e6:.1f} {unit[n.startswith('beta')]}, more than its budget "
                    f"{b * 1e6:.1f} {unit[n.startswith('beta')]}" for n, m, b in off) or "all moves within budget"
    return BudgetCheck(offenders=off, message=msg)


def check_enough_observations(n_observations: int, n_parameters: int, what: str = "residuals") -> None:
    """ValueError when there are not more observations than identifiable unknowns."""
    if n_observations <= n_parameters:
        raise ValueError(f"{n_observations} {what} for {n_parameters} identifiable unknowns: need more than "
                         f"{n_parameters} (add poses or points)")


# --------------------------------------------------------------------------
# Report, recovery study, benchmarks
# --------------------------------------------------------------------------
def strong_correlations(result, threshold: float = 0.9) -> list:
    """Pairs of identified parameters correlated beyond ``threshold``: [(name_i, name_j, rho)]."""
    c = result.correlation
    ok = result.sigma > 0
    out = [(PARAM_NAMES[i], PARAM_NAMES[j], float(c[i, j])) for i in range(NP) for j in range(i + 1, NP)
           if ok[i] and ok[j] and abs(c[i, j]) > threshold]
    return sorted(out, key=lambda t: -abs(t[2]))


def report(result: ArtefactCalibrationResult, nominal: Machine) -> dict:
    """A JSON-ready summary: parameters (identified, move, sigma), identifiability, chi-square."""
    idt = result.identifiability
    p0 = pack(nominal)
    unit = ["rad" if n.startswith("beta") else "-" if n.startswith(("h_", "n_")) else "m" for n in PARAM_NAMES]
    return {
        "points": result.n_points, "placements": int(len(result.placements)),
        "identifiable_parameters": result.n_identifiable, "fixed": result.fixed, "gauge": result.gauge,
        "chi2": result.chi2, "dof": result.dof, "chi2_p_value": result.chi2_test.p_value,
        "chi2_verdict": result.chi2_test.verdict, "chi2_message": result.chi2_test.message,
        "condition_number": result.condition_number,
        "residual_rms_sphere_um": result.residual_rms_sphere * 1e6,
        "residual_rms_rigidity_um": result.residual_rms_rigidity * 1e6,
        "identifiability": {
            "null_directions": idt.n_null, "nearly_null_directions": idt.n_nearly_null,
            "condition_number_identifiable": idt.condition_number,
            "weakest": [{"relative_singular_value": s, "combination": v, "named": f} for s, v, f in idt.null],
            "named_direction_residual": idt.motion_residual,
        },
        "strong_correlations": [{"a": a, "b": b, "rho": r} for a, b, r in strong_correlations(result)],
        "parameters": {n: {"unit": u, "identified": float(v), "move": float(v - v0), "std_uncertainty": float(s)}
                       for n, u, v, v0, s in zip(PARAM_NAMES, unit, result.params, p0, result.sigma)},
        "placements_rotvec_translation": result.placements.tolist(),
        "seconds": result.seconds,
    }


def evaluate_recovery(nominal: Machine, true: Machine, result: ArtefactCalibrationResult, n: int = 500,
                      seed: int = 12) -> dict:
    """Held-out tip errors before (nominal) and after (identified) against the truth in the
    gauge frame, with the random floor the covariance predicts, and the normalised parameter
    errors (the truth is known only in simulation) [m]."""
    truth, motion = to_gauge(nominal, true)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))  # noqa: E731
    before = heldout_errors(nominal, truth, n, seed)
    after = heldout_errors(result.machine, truth, n, seed)
    G = tip_parameter_jacobian(nominal, envelope_points(nominal, n, seed))
    floor = float(np.sqrt(np.mean(np.einsum("nip,pq,niq->n", G, result.covariance, G))))
    free = result.sigma > 0
    z = (result.params - pack(truth))[free] / result.sigma[free]
    tips = envelope_points(truth, n, seed)
    return {"rms_before": rms(before), "max_before": float(np.linalg.norm(before, axis=1).max()),
            "rms_after": rms(after), "max_after": float(np.linalg.norm(after, axis=1).max()),
            # what a length, a form or an angle sees: the errors left after the best rigid motion
            "rms_before_rigid": rms(rigid_residual(tips + before, tips)),
            "rms_after_rigid": rms(rigid_residual(tips + after, tips)),
            "predicted_rms_after": floor, "normalised_errors": z.tolist(),
            "max_abs_normalised_error": float(np.abs(z).max()), "frame_motion_w_tx_ty_tz": motion.tolist()}


def benchmarks(quick: bool = False) -> dict:
    """Identification time of the typical design (2x2 ball plate, 6 D-optimal placements, 9 points
    per ball: 216 points) side by side with scipy's least_squares on the same whitened residuals
    (its own 2-point Jacobian), their largest parameter difference, and the design time."""
    nom = load_machine("thesis_prototype")
    art = ball_plate(2, 2, 0.06)
    t0 = time.perf_counter()
    cand = candidate_placements(nom, art, n_grid=2 if quick else 3)
    info, _ = placement_information(nom, art, cand)
    idx, _ = d_optimal_design(info, 6)
    t_design = time.perf_counter() - t0
    true = as_built.apply(nom, as_built.draw_deviations("table6", 1))
    data = synthesize(true, art, cand[idx], seed=3)
    data.placements_guess = None
    calibrate_artefact(nom, data)  # warm-up
    t0 = time.perf_counter()
    res = calibrate_artefact(nom, data)
    t_ours = time.perf_counter() - t0
    # Reference: the same problem through scipy (trust region, finite-difference Jacobian).
    free = np.array([n not in SLOPES for n in PARAM_NAMES])
    D = param_scale()
    C, _ = gauge_rows(nom, free)
    B = np.diag(D) @ np.eye(NP)[:, free] @ null_space(C @ np.diag(D) @ np.eye(NP)[:, free])
    x0_pl = initial_placements(nom, data)
    ctx = _context(nom, data, x0_pl)
    q = art.pose_dof
    qscale = np.concatenate([np.full(q - 3, 1e-3), np.full(3, 1e-4)])
    Winv = _whitening(pack(nom), np.zeros((data.n_placements, q)), ctx, 2.5e-6, 20e-6, 0.25e-6)
    p0 = pack(nom)

    def f(x):
        p, xp = p0 + B @ x[:B.shape[1]], x[B.shape[1]:].reshape(-1, q) * qscale
        return np.einsum("nij,nj->ni", Winv, _residual_raw(p[None], xp, ctx)[0]).ravel()

    t0 = time.perf_counter()
    sol = least_squares(f, np.zeros(B.shape[1] + data.n_placements * q), x_scale=1.0, xtol=1e-12, ftol=1e-12)
    t_ref = time.perf_counter() - t0
    p_ref = p0 + B @ sol.x[:B.shape[1]]
    return {"artefact_calibration_points": float(res.n_points), "artefact_calibration_s": t_ours,
            "artefact_calibration_scipy_fd_s": t_ref, "artefact_calibration_speedup": t_ref / t_ours,
            "artefact_calibration_max_param_diff_vs_scipy_sigma": float(np.max(np.abs(res.params - p_ref)[free]
                                                                              / res.sigma[free])),
            "artefact_design_candidates": float(len(cand)), "artefact_design_s": t_design}

