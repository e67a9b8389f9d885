"""Geometric (orthogonal-distance) least-squares feature fits with covariance.

Pure numpy/scipy, SI units (m, rad). Every fit minimises the sum of squared
*orthogonal* distances of the points from the feature (not an algebraic
surrogate); algebraic / closed-form solutions (SVD plane and line, Kasa circle
and sphere, a linearised cone) are used only as start values for a
Gauss-Newton / Levenberg-Marquardt iteration with analytic Jacobians. All
computation is done about the centroid of the points, so features 1 m from the
machine origin keep full precision.

Features and their minimal parameter vectors
--------------------------------------------
Every fit returns a :class:`FeatureFit`. ``covariance`` is the covariance of the
*minimal* parameter vector named by ``param_names``; the names mean (with the
fit's ``basis`` rows e1, e2, e3, e3 = ``direction``):

  x, y, z     shift of ``point`` along the machine axes [m]
  p1, p2, pn  shift of ``point`` along e1, e2, e3 [m]
  t1, t2      tilt of ``direction``: d' = normalise(d + t1 e1 + t2 e2) [rad];
              the tilt pivots about ``point``
  r           change of ``radius`` [m]
  psi         change of the cone half-angle [rad]

  kind      param_names                      point
  point     (x, y, z)                        mean of the points
  sphere    (x, y, z, r)                     centre
  plane     (pn, t1, t2)                     centroid projected onto the plane
  line      (p1, p2, t1, t2)                 axis point closest to the centroid
  line 2-D  (p1, t1)  e2 = plane normal      as line, inside the given plane
  circle    (p1, p2, pn, t1, t2, r)          centre (3-D circle, own plane)
  circle    (p1, p2, r)   e3 = plane normal  centre (circle in a given plane)
  cylinder  (p1, p2, t1, t2, r)              axis point closest to the centroid
  cone      (p1, p2, t1, t2, r, psi)         axis point closest to the centroid,
                                             radius at that point

Sign conventions of ``direction`` (unit vector): if ``orient`` is given the
direction has a non-negative dot product with it; otherwise for planes,
circles and cylinders its component of largest magnitude is positive (a circle
in a given plane keeps that plane's normal), for a line it points from the
first towards the last point, and a cone's axis points towards increasing
radius (away from the apex), half-angle > 0.

Results are frozen dataclasses with read-only arrays; equality is identity.

Residuals are signed orthogonal distances (outside / along the normal
positive). Exceptions: a 3-D line has unsigned distances (residuals >= 0,
``form`` = 2 max distance = the diameter of the cylinder about the LS line
containing the points); a point fit has the unsigned distances from the mean;
a 3-D circle reports the in-plane radial residuals in ``residuals`` (roundness)
and the out-of-plane distances in ``residuals_normal``. ``form`` is otherwise
max - min residual (the LS form; see ``minimum_zone_*`` for Chebyshev form).
The cone residual is the true orthogonal distance (rho - r - t tan psi) cos psi.

The 3-D circle is fitted as ISO 10360-6 / ASME B89.4.10 do: the LS plane of
the points, then the LS circle of the points projected into that plane. Its
6x6 covariance uses the joint Jacobian of the out-of-plane and the radial
residuals; to first order the two-step estimate and the joint LS estimate have
the same covariance (the coupling terms are proportional to the out-of-plane
residuals).

Covariance
----------
``covariance_residual`` = s^2 (J^T J)^-1 with s^2 = sum r^2 / (m - p), m the
number of residual components (N, or 2N for a 3-D line and a 3-D circle) and p
the number of parameters; NaN when m == p.

With ``point_cov`` (N, 3, 3) or (3, 3) [m^2] the fit is the *weighted* LS
(Gauss-Markov) fit: each residual component has variance var_i = g_i^T Sigma_i
g_i, g_i the residual's gradient w.r.t. the point (the surface normal), weight
1/var_i, and ``covariance`` = (J^T W J)^-1, the first-order covariance of that
estimator (correlations between the two residual components of one point of a
3-D line / 3-D circle are neglected; they vanish for isotropic Sigma_i). For
equal isotropic Sigma_i the weighted fit equals the unweighted one. Without
``point_cov``, ``covariance`` is ``covariance_residual``; ``covariance_source``
says which. A point fit is the plain mean; its covariance is sum Sigma_i / N^2
or the sample covariance / N.

Minimum-zone form: ``analysis/fits_zone.py``; batched sphere and circle fits and the
benchmark: ``analysis/fits_batch.py``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = [
    "FeatureFit", "FitUncertainty", "Geometry", "MIN_POINTS", "fit_point", "fit_plane", "fit_line",
    "fit_circle", "fit_cylinder", "fit_sphere", "fit_cone", "perpendicular_basis",
]

MIN_POINTS = {"point": 1, "plane": 3, "line": 2, "circle": 3, "cylinder": 5, "sphere": 4, "cone": 6}
_ANGLE_NAMES = frozenset({"t1", "t2", "psi"})
_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
_BASIS_INDEX = {"p1": 0, "p2": 1, "pn": 2}
_STEP_TOL = 1e-13  # convergence: max step, lengths relative to the point spread, angles in rad


# ----------------------------------------------------------------------------- results
class Geometry(NamedTuple):
    """Plain geometry of a feature (machine frame): point [m], unit direction or None,
    radius [m] (NaN if none), cone half-angle [rad] (NaN if none)."""
    kind: str
    point: np.ndarray
    direction: np.ndarray | None
    radius: float
    half_angle: float


@dataclass(frozen=True, eq=False)
class FitUncertainty:
    """Standard uncertainties of a fit: position [m] (root-sum-square over x, y, z of
    the position point), position_xyz [m], direction [rad] (total tilt), size = radius
    [m], half_angle [rad]; NaN where a feature has no such parameter."""
    position: float
    position_xyz: np.ndarray
    direction: float
    size: float
    half_angle: float


@dataclass(frozen=True, eq=False)
class FeatureFit:
    """Result of a geometric LS fit (see the module docstring for conventions).

    kind: 'point', 'plane', 'line', 'circle', 'cylinder', 'sphere' or 'cone';
    point (3,) [m]; direction (3,) unit normal / axis or None; radius [m] / NaN;
    half_angle [rad] / NaN; residuals (N,) [m]; rms [m]; form [m]; n_points;
    covariance, covariance_residual (p, p) in the order of param_names [m, rad];
    covariance_source 'point_cov' or 'residuals'; basis (3, 3) rows e1, e2, e3;
    residuals_normal (N,) out-of-plane residuals of circles [m] or None.
    """
    kind: str
    point: np.ndarray
    direction: np.ndarray | None
    radius: float
    half_angle: float
    residuals: np.ndarray
    rms: float
    form: float
    n_points: int
    covariance: np.ndarray
    covariance_residual: np.ndarray
    covariance_source: str
    param_names: tuple
    basis: np.ndarray
    residuals_normal: np.ndarray | None = None
    converged: bool = True
    iterations: int = 0

    def __post_init__(self):
        for name in ("point", "direction", "residuals", "covariance", "covariance_residual", "basis",
                     "residuals_normal"):
            v = getattr(self, name)
            if isinstance(v, np.ndarray):
                v.setflags(write=False)

    # convenience aliases
    @property
    def centre(self) -> np.ndarray:
        return self.point

    @property
    def normal(self) -> np.ndarray | None:
        return self.direction

    @property
    def axis(self) -> np.ndarray | None:
        return self.direction

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def geometry(self, delta=None) -> Geometry:
        """The feature's geometry, optionally perturbed by a minimal-parameter step delta (p,)."""
        if delta is None:
            return Geometry(self.kind, np.array(self.point), None if self.direction is None
                            else np.array(self.direction), self.radius, self.half_angle)
        p, d, r, psi = _apply_step(self.point, self.direction, self.radius, self.half_angle,
                                   self.basis, self.param_names, np.asarray(delta, float))
        return Geometry(self.kind, p, d, r, psi)

    def position_jacobian(self) -> np.ndarray:
        """(3, p): d(point)/d(minimal parameters) in the machine frame."""
        M = np.zeros((3, self.n_params))
        for j, name in enumerate(self.param_names):
            if name in _AXIS_INDEX:
                M[_AXIS_INDEX[name], j] = 1.0
            elif name in _BASIS_INDEX:
                M[:, j] = self.basis[_BASIS_INDEX[name]]
        return M

    def position_covariance(self, which: str = "covariance") -> np.ndarray:
        """(3, 3) covariance of ``point`` in the machine frame [m^2]."""
        M = self.position_jacobian()
        return M @ getattr(self, which) @ M.T

    def uncertainties(self, which: str = "covariance") -> FitUncertainty:
        """Standard uncertainties of position [m], direction [rad], size [m] (which:
        'covariance' or 'covariance_residual')."""
        C = getattr(self, which)
        Cp = self.position_covariance(which)
        idx = {n: j for j, n in enumerate(self.param_names)}
        tilt = [idx[n] for n in ("t1", "t2") if n in idx]
        u_dir = float(np.sqrt(sum(C[j, j] for j in tilt))) if tilt else float("nan")
        u_r = float(np.sqrt(C[idx["r"], idx["r"]])) if "r" in idx else float("nan")
        u_psi = float(np.sqrt(C[idx["psi"], idx["psi"]])) if "psi" in idx else float("nan")
        return FitUncertainty(position=float(np.sqrt(np.trace(Cp))), position_xyz=np.sqrt(np.diag(Cp)),
                              direction=u_dir, size=u_r, half_angle=u_psi)


# ----------------------------------------------------------------------------- helpers
def _check_points(points, feature: str, min_n: int | None = None) -> np.ndarray:
    try:
        P = np.array(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{feature} fit: points must be an (N, 3) array of numbers ({exc})") from None
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"{feature} fit: points must have shape (N, 3), got {P.shape}")
    n = P.shape[0]
    need = MIN_POINTS[feature] if min_n is None else min_n
    if n < need:
        raise ValueError(f"{feature} fit needs at least {need} points, got {n}")
    bad = ~np.all(np.isfinite(P), axis=1)
    if bad.any():
        raise ValueError(f"{feature} fit: non-finite coordinates in point(s) {np.flatnonzero(bad)[:10].tolist()}")
    return P


def _check_point_cov(point_cov, n: int, feature: str):
    if point_cov is None:
        return None
    S = np.array(point_cov, dtype=float)
    if S.shape == (3, 3):
        S = np.broadcast_to(S, (n, 3, 3))
    elif S.shape != (n, 3, 3):
        raise ValueError(f"{feature} fit: point_cov must have shape (3, 3) or ({n}, 3, 3), got {S.shape}")
    if not np.all(np.isfinite(S)):
        raise ValueError(f"{feature} fit: point_cov contains non-finite values")
    # symmetric to rounding, relative to each matrix's size (an estimator's covariance is symmetric
    # only to ~1e-16 of its diagonal; an off-diagonal near zero must not fail an elementwise check)
    scale = np.abs(S).max(axis=(1, 2), keepdims=True)
    if np.any(np.abs(S - np.swapaxes(S, 1, 2)) > 1e-9 * scale):
        raise ValueError(f"{feature} fit: point_cov matrices must be symmetric")
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    return S


def _weights(G: np.ndarray, S: np.ndarray | None):
    """1/var of each residual component; G (N, k, 3) residual gradients w.r.t. the point."""
    if S is None:
        return None
    var = np.einsum("nki,nij,nkj->nk", G, S, G)
    if not np.all(var > 0):
        raise ValueError("point_cov gives zero or negative variance along a residual direction")
    return 1.0 / var


def perpendicular_basis(D) -> np.ndarray:
    """Right-handed orthonormal bases (..., 3, 3), rows e1, e2, e3 = D (unit vectors (..., 3)).

    e1 is the machine axis least aligned with D, made perpendicular to D; e2 = D x e1.
    """
    D = np.asarray(D, dtype=float)
    flat = D.reshape(-1, 3)
    helper = np.eye(3)[np.argmin(np.abs(flat), axis=1)]
    e1 = helper - np.sum(helper * flat, axis=1)[:, None] * flat
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(flat, e1)
    return np.stack([e1, e2, flat], axis=1).reshape(D.shape[:-1] + (3, 3))


def _orient(D, orient=None, first_last=None):
    """Sign convention for unit vectors D (..., 3) (see the module docstring)."""
    D = np.asarray(D, dtype=float)
    flat = D.reshape(-1, 3)
    if orient is not None:
        o = np.asarray(orient, dtype=float).reshape(3)
        if not np.all(np.isfinite(o)) or not np.any(o):
            raise ValueError("orient must be a finite non-zero 3-vector")
        s = np.sign(flat @ o)
    elif first_last is not None:
        s = np.sign(flat @ first_last)
    else:
        s = np.sign(flat[np.arange(len(flat)), np.argmax(np.abs(flat), axis=1)])
    s = np.where(s == 0, 1.0, s)
    return (flat * s[:, None]).reshape(D.shape)


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be a finite 3-vector, got {v!r}")
    n = np.linalg.norm(v)
    if n == 0:
        raise ValueError(f"{what} must be non-zero")
    return v / n


def _apply_step(point, direction, radius, half_angle, basis, names, delta):
    """Apply a minimal-parameter step (see module docstring) to a geometry."""
    p = np.array(point, dtype=float)
    tilt = np.zeros(3)
    r, psi = radius, half_angle
    for name, v in zip(names, delta):
        if name in _AXIS_INDEX:
            p[_AXIS_INDEX[name]] += v
        elif name in _BASIS_INDEX:
            p += v * basis[_BASIS_INDEX[name]]
        elif name == "t1":
            tilt += v * basis[0]
        elif name == "t2":
            tilt += v * basis[1]
        elif name == "r":
            r = r + v
        elif name == "psi":
            psi = psi + v
    d = None
    if direction is not None:
        d = np.asarray(direction, float) + tilt
        d = d / np.linalg.norm(d)
    return p, d, float(r), float(psi)


def _spread(X: np.ndarray) -> float:
    s = float(np.sqrt(np.mean(np.einsum("ij,ij->i", X, X))))
    return s if s > 0 else 1.0


def _plane_arg(plane, centroid: np.ndarray, feature: str):
    """(unit normal, point) of a plane given as a plane FeatureFit/Geometry, a normal
    vector (plane through the points' centroid) or a (normal, point) pair."""
    if isinstance(plane, (FeatureFit, Geometry)):
        if plane.kind != "plane":
            raise ValueError(f"{feature} fit: plane must be a plane fit, got a {plane.kind}")
        return np.array(plane.direction, float), np.array(plane.point, float)
    if isinstance(plane, (tuple, list)) and len(plane) == 2 and np.size(plane[0]) == 3:
        return _unit(plane[0], f"{feature} fit: plane normal"), _unit_point(plane[1], feature)
    return _unit(plane, f"{feature} fit: plane normal"), centroid


def _unit_point(q, feature):
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (3,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{feature} fit: plane point must be a finite 3-vector")
    return q


def _lm(evaluate, step, state, names, scale, S, max_iter=100):
    """Levenberg-Marquardt (Gauss-Newton first) on weighted residuals.

    evaluate(state) -> (R (N, k), G (N, k, 3), J (N, k, p)); step(state, delta) -> state.
    Returns (state, (R, G, J), iterations, converged).
    """
    p = len(names)
    sc = np.array([1.0 if n in _ANGLE_NAMES else 1.0 / scale for n in names])

    def system(st):
        ev = evaluate(st)
        R, G, J = ev
        w = _weights(G, S)
        if w is None:
            return R.ravel(), J.reshape(-1, p), ev
        sw = np.sqrt(w)
        return (R * sw).ravel(), (J * sw[..., None]).reshape(-1, p), ev

    r, A, ev = system(state)
    cost = float(r @ r)
    lam, converged, it = 0.0, False, 0
    for it in range(1, max_iter + 1):
        if lam == 0.0:
            delta = np.linalg.lstsq(A, -r, rcond=None)[0]
        else:
            dg = np.sqrt(lam * np.maximum(np.einsum("ij,ij->j", A, A), 1e-300))
            delta = np.linalg.lstsq(np.vstack([A, np.diag(dg)]), np.concatenate([-r, np.zeros(p)]),
                                    rcond=None)[0]
        small = bool(np.max(np.abs(delta * sc)) < _STEP_TOL)
        try:
            new = step(state, delta)
            r2, A2, ev2 = system(new)
            cost2 = float(r2 @ r2)
        except (ValueError, FloatingPointError):
            cost2 = np.inf
        if np.isfinite(cost2) and (cost2 <= cost or small):
            state, r, A, ev, cost = new, r2, A2, ev2, cost2
            lam = 0.0 if lam <= 1e-6 else lam / 10.0
            if small:
                converged = True
                break
        else:
            lam = 1e-3 if lam == 0.0 else lam * 10.0
            if lam > 1e10:  # no further decrease possible: at the rounding floor
                converged = True
                break
    return state, ev, it, converged


def _covariances(ev, S, feature, names, scale):
    """(covariance, covariance_residual, source) at the solution (see module docstring)."""
    R, G, J = ev
    p = J.shape[-1]
    A = J.reshape(-1, p)
    r = R.ravel()
    N_ = A.T @ A
    # a Jacobian column far below its natural size (e.g. the axis tilt of points on one
    # ring) would pass the scaled rank test: compare its rms with its natural size
    natural = np.array([scale if n in _ANGLE_NAMES else 1.0 for n in names])
    weak = np.sqrt(np.diag(N_) / len(r)) < 1e-6 * natural
    if weak.any():
        raise ValueError(f"{feature} fit: degenerate point set, parameter(s) "
                         f"{tuple(n for n, w in zip(names, weak) if w)} not determined")
    _check_rank(N_, feature, names)
    inv = np.linalg.inv(N_)
    dof = r.size - p
    s2 = float(r @ r) / dof if dof > 0 else float("nan")
    cov_res = 0.5 * (inv + inv.T) * s2
    if S is None:
        return cov_res, cov_res.copy(), "residuals"
    w = _weights(G, S).ravel()
    Nw = A.T @ (A * w[:, None])
    _check_rank(Nw, feature, names)
    cov = np.linalg.inv(Nw)
    return 0.5 * (cov + cov.T), cov_res, "point_cov"


def _check_rank(N_, feature, names):
    d = np.diag(N_)
    if not np.all(d > 0) or not np.all(np.isfinite(N_)):
        raise ValueError(f"{feature} fit: degenerate point set, parameters {tuple(names)} not all determined")
    s = 1.0 / np.sqrt(d)
    ev = np.linalg.eigvalsh(N_ * s[:, None] * s[None, :])
    if ev[0] < 1e-13 * ev[-1]:
        raise ValueError(f"{feature} fit: degenerate point set, parameters {tuple(names)} not all "
                         f"determined (scaled normal matrix condition {ev[-1] / max(ev[0], 1e-300):.1e})")


def _make(kind, point, direction, radius, half_angle, residuals, form, cov, names, basis, *,
          residuals_normal=None, converged=True, iterations=0):
    c, cr, src = cov
    res = np.asarray(residuals, float)
    return FeatureFit(kind=kind, point=np.asarray(point, float), direction=None if direction is None
                      else np.asarray(direction, float), radius=float(radius), half_angle=float(half_angle),
                      residuals=res, rms=float(np.sqrt(np.mean(res**2))), form=float(form),
                      n_points=int(res.shape[0]), covariance=c, covariance_residual=cr,
                      covariance_source=src, param_names=tuple(names), basis=np.asarray(basis, float),
                      residuals_normal=residuals_normal, converged=bool(converged), iterations=int(iterations))


def _svd(X):
    return np.linalg.svd(X, full_matrices=False)


# ----------------------------------------------------------------------------- point
def fit_point(points, *, point_cov=None) -> FeatureFit:
    """Mean of N >= 1 points [m]; residuals = distances from the mean [m].

    covariance (x, y, z) [m^2]: sum Sigma_i / N^2 with point_cov, else the sample
    covariance / N (NaN for N = 1).
    """
    P = _check_points(points, "point")
    n = P.shape[0]
    S = _check_point_cov(point_cov, n, "point")
    c = P.mean(axis=0)
    X = P - c
    d = np.linalg.norm(X, axis=1)
    cov_res = (X.T @ X) / (n - 1) / n if n > 1 else np.full((3, 3), np.nan)
    cov = (cov_res, cov_res.copy(), "residuals") if S is None else (S.sum(axis=0) / n**2, cov_res, "point_cov")
    return _make("point", c, None, np.nan, np.nan, d, d.max() - d.min(), cov, ("x", "y", "z"), np.eye(3))


# ----------------------------------------------------------------------------- plane
def _plane_model(X):
    names = ("pn", "t1", "t2")

    def evaluate(st):
        p, d = st
        B = perpendicular_basis(d)
        x = X - p
        n_ = len(X)
        J = np.empty((n_, 1, 3))
        J[:, 0, 0] = -1.0
        J[:, 0, 1] = x @ B[0]
        J[:, 0, 2] = x @ B[1]
        return (x @ d)[:, None], np.broadcast_to(d, (n_, 1, 3)), J

    def step(st, delta):
        p, d = st
        p2, d2, _, _ = _apply_step(p, d, np.nan, np.nan, perpendicular_basis(d), names, delta)
        return (p2 @ d2) * d2, d2  # keep the point at the projection of the centroid (origin)

    return names, evaluate, step


def fit_plane(points, *, orient=None, point_cov=None) -> FeatureFit:
    """LS plane through N >= 3 non-collinear points [m].

    point = centroid projected onto the plane, direction = unit normal.
    covariance order (pn, t1, t2): offset along the normal [m], tilts [rad].
    """
    P = _check_points(points, "plane")
    S = _check_point_cov(point_cov, len(P), "plane")
    c = P.mean(axis=0)
    X = P - c
    _, s, Vt = _svd(X)
    if s[0] == 0 or s[1] <= 1e-12 * s[0]:
        raise ValueError("plane fit: the points are collinear (or coincident); a plane is not determined")
    n = _orient(Vt[2], orient)
    names, evaluate, step = _plane_model(X)
    st, it, conv = (np.zeros(3), n), 0, True
    if S is not None:
        st, _, it, conv = _lm(evaluate, step, st, names, _spread(X), S)
    ev = evaluate(st)
    p, n = st
    res = ev[0][:, 0]
    cov = _covariances(ev, S, "plane", names, _spread(X))
    return _make("plane", c + p, n, np.nan, np.nan, res, res.max() - res.min(), cov, names,
                 perpendicular_basis(n), converged=conv, iterations=it)


# ----------------------------------------------------------------------------- line
def fit_line(points, *, plane=None, orient=None, point_cov=None) -> FeatureFit:
    """LS line through N >= 2 points [m] (3-D), or the 2-D line of the points projected
    into ``plane`` (a plane fit, a normal vector, or (normal, point)).

    point = point on the line closest to the centroid; direction from the first to the
    last point unless ``orient``. 3-D: residuals = distances (>= 0), form = 2 max
    distance, covariance order (p1, p2, t1, t2). In a plane: signed residuals along
    e1 = plane normal x direction, form = max - min, covariance order (p1, t1), the
    plane is taken as exact.
    """
    P = _check_points(points, "line")
    S = _check_point_cov(point_cov, len(P), "line")
    c = P.mean(axis=0)
    X = P - c
    first_last = P[-1] - P[0]
    if plane is not None:
        return _fit_line_in_plane(P, X, c, plane, orient, first_last, S)
    _, s, Vt = _svd(X)
    if s[0] <= 1e-15 * max(np.abs(P).max(), 1e-300):
        raise ValueError("line fit: all points coincide; a line is not determined")
    d = _orient(Vt[0], orient, first_last)
    names = ("p1", "p2", "t1", "t2")

    def evaluate(st):
        p, d = st
        B = perpendicular_basis(d)
        x = X - p
        t = x @ d
        q = x - t[:, None] * d
        n_ = len(X)
        R = np.stack([q @ B[0], q @ B[1]], axis=1)
        G = np.broadcast_to(B[:2], (n_, 2, 3))
        J = np.zeros((n_, 2, 4))
        J[:, 0, 0] = J[:, 1, 1] = -1.0
        J[:, 0, 2] = J[:, 1, 3] = -t
        return R, G, J

    def step(st, delta):
        p, d = st
        p2, d2, _, _ = _apply_step(p, d, np.nan, np.nan, perpendicular_basis(d), names, delta)
        return p2 - (p2 @ d2) * d2, d2

    st, it, conv = (np.zeros(3), d), 0, True
    if S is not None:
        st, _, it, conv = _lm(evaluate, step, st, names, _spread(X), S)
    ev = evaluate(st)
    p, d = st
    dist = np.linalg.norm(ev[0], axis=1)
    cov = _covariances(ev, S, "line", names, _spread(X))
    return _make("line", c + p, d, np.nan, np.nan, dist, 2.0 * dist.max(), cov, names,
                 perpendicular_basis(d), converged=conv, iterations=it)


def _line_basis(m, d):
    return np.stack([np.cross(m, d), m, d])


def _fit_line_in_plane(P, X, c, plane, orient, first_last, S):
    m, q0 = _plane_arg(plane, c, "line")
    Xp = X - np.outer(X @ m, m)
    _, s, Vt = _svd(Xp)
    if s[0] <= 1e-15 * max(np.abs(P).max(), 1e-300):
        raise ValueError("line fit: the points project onto one point of the plane; a line is not determined")
    d = Vt[0] - (Vt[0] @ m) * m
    d = _orient(d / np.linalg.norm(d), orient, first_last)
    names = ("p1", "t1")
    p0 = ((q0 - c) @ m) * m  # projection of the centroid onto the plane (centroid = origin)

    def evaluate(st):
        p, d = st
        B = _line_basis(m, d)
        x = X - p
        n_ = len(X)
        J = np.empty((n_, 1, 2))
        J[:, 0, 0] = -1.0
        J[:, 0, 1] = -(x @ d)
        return (x @ B[0])[:, None], np.broadcast_to(B[0], (n_, 1, 3)), J

    def step(st, delta):
        p, d = st
        p2, d2, _, _ = _apply_step(p, d, np.nan, np.nan, _line_basis(m, d), names, delta)
        return p2 - (p2 @ d2) * d2, d2

    # closed-form start: the line through the in-plane centroid along d
    st, it, conv = (p0, d), 0, True
    st, _, it, conv = _lm(evaluate, step, st, names, _spread(X), S)
    ev = evaluate(st)
    p, d = st
    res = ev[0][:, 0]
    cov = _covariances(ev, S, "line", names, _spread(X))
    return _make("line", c + p, d, np.nan, np.nan, res, res.max() - res.min(), cov, names,
                 _line_basis(m, d), converged=conv, iterations=it)


# ----------------------------------------------------------------------------- circle
def _kasa2(u, v):
    """Algebraic circle (centre (a, b), radius) of 2-D points; start value only."""
    A = np.column_stack([2 * u, 2 * v, np.ones_like(u)])
    sol = np.linalg.lstsq(A, u * u + v * v, rcond=None)[0]
    return sol[0], sol[1], float(np.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 0.0)))


def _radial(x, n):
    """In-plane radial distance and unit direction of x (N, 3) for plane normal n."""
    h = x @ n
    xp = x - h[:, None] * n
    rho = np.linalg.norm(xp, axis=1)
    safe = np.where(rho > 0, rho, 1.0)
    g = xp / safe[:, None]
    return h, rho, g


def _circle_in_plane(X, n, p_plane, S, scale, feature="circle"):
    """LS circle of X (N, 3) projected into the plane (n, p_plane) (all about the centroid)."""
    B = perpendicular_basis(n)
    u = (X - p_plane) @ B[0]
    v = (X - p_plane) @ B[1]
    uv = np.column_stack([u, v])
    _, s, _ = _svd(uv - uv.mean(axis=0))
    if s[0] == 0 or s[1] <= 1e-12 * s[0]:
        raise ValueError(f"{feature} fit: the points are collinear in the circle's plane; a circle is not determined")
    a, b, r = _kasa2(u, v)
    names = ("p1", "p2", "r")

    def evaluate(st):
        p, r = st
        _, rho, g = _radial(X - p, n)
        n_ = len(X)
        J = np.empty((n_, 1, 3))
        J[:, 0, 0] = -(g @ B[0])
        J[:, 0, 1] = -(g @ B[1])
        J[:, 0, 2] = -1.0
        return (rho - r)[:, None], g[:, None, :], J

    def step(st, delta):
        p2, _, r2, _ = _apply_step(st[0], None, st[1], np.nan, B, names, delta)
        return p2, r2

    st, ev, it, conv = _lm(evaluate, step, (p_plane + a * B[0] + b * B[1], r), names, scale, S)
    return st, evaluate(st), it, conv, B, names


def fit_circle(points, *, plane=None, orient=None, point_cov=None) -> FeatureFit:
    """LS circle through N >= 3 non-collinear points [m].

    Without ``plane``: a 3-D circle in the points' own LS plane (two-step fit, see the
    module docstring); covariance order (p1, p2, pn, t1, t2, r) about the centre.
    With ``plane`` (a plane fit, a normal vector, or (normal, point)): the circle of
    the points projected into that plane, taken as exact; order (p1, p2, r).
    residuals = in-plane radial residuals; residuals_normal = distances from the plane.
    """
    P = _check_points(points, "circle")
    S = _check_point_cov(point_cov, len(P), "circle")
    c = P.mean(axis=0)
    X = P - c
    scale = _spread(X)
    if plane is not None:
        n, q0 = _plane_arg(plane, c, "circle")
        n = _orient(n, orient) if orient is not None else n
        p_plane = ((q0 - c) @ n) * n
        (p, r), ev, it, conv, B, names = _circle_in_plane(X, n, p_plane, S, scale)
        h = (X - p) @ n
        res = ev[0][:, 0]
        cov = _covariances(ev, S, "circle", names, scale)
        return _make("circle", c + p, n, r, np.nan, res, res.max() - res.min(), cov, names, B,
                     residuals_normal=h, converged=conv, iterations=it)
    s = _svd(X)[1]
    if s[0] == 0 or s[1] <= 1e-12 * s[0]:
        raise ValueError("circle fit: the points are collinear (or coincident); a circle is not determined")
    pl = fit_plane(P, orient=orient, point_cov=S)
    n = np.array(pl.direction)
    p_plane = np.array(pl.point) - c
    (p, r), ev2, it, conv, B, _ = _circle_in_plane(X, n, p_plane, S, scale)
    names = ("p1", "p2", "pn", "t1", "t2", "r")
    ev = _circle3d_system(X - p, n, r, B)
    cov = _covariances(ev, S, "circle", names, scale)
    res = ev[0][:, 1]
    return _make("circle", c + p, n, r, np.nan, res, res.max() - res.min(), cov, names, B,
                 residuals_normal=ev[0][:, 0].copy(), converged=conv and pl.converged,
                 iterations=it + pl.iterations)


def _circle3d_system(x, n, r, B):
    """Joint residuals (h, rho - r), gradients and Jacobian of a 3-D circle, x = X - centre."""
    h, rho, g = _radial(x, n)
    n_ = len(x)
    g1, g2 = g @ B[0], g @ B[1]
    R = np.stack([h, rho - r], axis=1)
    G = np.stack([np.broadcast_to(n, (n_, 3)), g], axis=1)
    J = np.zeros((n_, 2, 6))
    J[:, 0, 2] = -1.0
    J[:, 0, 3] = x @ B[0]
    J[:, 0, 4] = x @ B[1]
    J[:, 1, 0] = -g1
    J[:, 1, 1] = -g2
    J[:, 1, 3] = -h * g1
    J[:, 1, 4] = -h * g2
    J[:, 1, 5] = -1.0
    return R, G, J


# ----------------------------------------------------------------------------- sphere
def _kasa3(X):
    A = np.column_stack([2 * X, np.ones(len(X))])
    sol = np.linalg.lstsq(A, np.einsum("ij,ij->i", X, X), rcond=None)[0]
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


def fit_sphere(points, *, point_cov=None) -> FeatureFit:
    """LS sphere through N >= 4 non-coplanar points [m]; covariance order (x, y, z, r)."""
    P = _check_points(points, "sphere")
    S = _check_point_cov(point_cov, len(P), "sphere")
    c = P.mean(axis=0)
    X = P - c
    _, s, _ = _svd(X)
    if s[0] == 0 or s[2] <= 1e-12 * s[0]:
        raise ValueError("sphere fit: the points are coplanar (e.g. on one circle); a sphere is not determined")
    names = ("x", "y", "z", "r")

    def evaluate(st):
        ctr, r = st
        x = X - ctr
        rho = np.linalg.norm(x, axis=1)
        g = x / np.where(rho > 0, rho, 1.0)[:, None]
        J = np.empty((len(X), 1, 4))
        J[:, 0, :3] = -g
        J[:, 0, 3] = -1.0
        return (rho - r)[:, None], g[:, None, :], J

    def step(st, delta):
        return st[0] + delta[:3], st[1] + delta[3]

    st, _, it, conv = _lm(evaluate, step, _kasa3(X), names, _spread(X), S)
    ev = evaluate(st)
    res = ev[0][:, 0]
    cov = _covariances(ev, S, "sphere", names, _spread(X))
    return _make("sphere", c + st[0], None, st[1], np.nan, res, res.max() - res.min(), cov, names,
                 np.eye(3), converged=conv, iterations=it)


# ----------------------------------------------------------------------------- cylinder / cone
def _axis_candidates(X, axis):
    if axis is not None:
        return [_unit(axis, "axis")]
    _, _, Vt = _svd(X)
    return [Vt[0], Vt[2], Vt[1]]


def _cyl_model(X):
    names = ("p1", "p2", "t1", "t2", "r")

    def evaluate(st):
        p, d, r = st
        B = perpendicular_basis(d)
        x = X - p
        t = x @ d
        q = x - t[:, None] * d
        rho = np.linalg.norm(q, axis=1)
        g = q / np.where(rho > 0, rho, 1.0)[:, None]
        g1, g2 = g @ B[0], g @ B[1]
        J = np.empty((len(X), 1, 5))
        J[:, 0, 0] = -g1
        J[:, 0, 1] = -g2
        J[:, 0, 2] = -t * g1
        J[:, 0, 3] = -t * g2
        J[:, 0, 4] = -1.0
        return (rho - r)[:, None], g[:, None, :], J

    def step(st, delta):
        p, d, r = st
        p2, d2, r2, _ = _apply_step(p, d, r, np.nan, perpendicular_basis(d), names, delta)
        return p2 - (p2 @ d2) * d2, d2, r2

    return names, evaluate, step


def fit_cylinder(points, *, axis=None, orient=None, point_cov=None) -> FeatureFit:
    """LS cylinder through N >= 5 points [m].

    Start: for each candidate axis (``axis`` if given, else the three principal
    directions of the points) the Kasa circle of the points projected along it, then
    LM; the lowest cost wins. point = axis point closest to the centroid; covariance
    order (p1, p2, t1, t2, r).
    """
    P = _check_points(points, "cylinder")
    S = _check_point_cov(point_cov, len(P), "cylinder")
    c = P.mean(axis=0)
    X = P - c
    scale = _spread(X)
    names, evaluate, step = _cyl_model(X)
    best = None
    for d in _axis_candidates(X, axis):
        B = perpendicular_basis(d)
        u, v = X @ B[0], X @ B[1]
        try:
            a, b, r = _kasa2(u, v)
            st, ev, it, conv = _lm(evaluate, step, (a * B[0] + b * B[1], d, r), names, scale, S)
        except (np.linalg.LinAlgError, ValueError):
            continue
        rr = ev[0].ravel()
        w = _weights(ev[1], S)
        cost = float(np.sum(rr**2 * (1.0 if w is None else w.ravel())))
        if np.isfinite(cost) and st[2] < 1e6 * scale and (best is None or cost < best[0]):
            best = (cost, st, it, conv)
    if best is None:
        raise ValueError("cylinder fit: no start value converged; the point set is degenerate")
    _, (p, d, r), it, conv = best
    d = _orient(d, orient)
    ev = evaluate((p, d, r))
    cov = _covariances(ev, S, "cylinder", names, scale)
    res = ev[0][:, 0]
    return _make("cylinder", c + p, d, r, np.nan, res, res.max() - res.min(), cov, names,
                 perpendicular_basis(d), converged=conv, iterations=it)


def _cone_model(X):
    names = ("p1", "p2", "t1", "t2", "r", "psi")

    def evaluate(st):
        p, d, r, psi = st
        B = perpendicular_basis(d)
        x = X - p
        t = x @ d
        q = x - t[:, None] * d
        rho = np.linalg.norm(q, axis=1)
        g = q / np.where(rho > 0, rho, 1.0)[:, None]
        g1, g2 = g @ B[0], g @ B[1]
        cs, sn = np.cos(psi), np.sin(psi)
        lever = t * cs + rho * sn
        J = np.empty((len(X), 1, 6))
        J[:, 0, 0] = -cs * g1
        J[:, 0, 1] = -cs * g2
        J[:, 0, 2] = -lever * g1
        J[:, 0, 3] = -lever * g2
        J[:, 0, 4] = -cs
        J[:, 0, 5] = -(rho - r) * sn - t * cs
        G = (cs * g - sn * d)[:, None, :]
        return (rho * cs - r * cs - t * sn)[:, None], G, J

    def step(st, delta):
        p, d, r, psi = st
        p2, d2, r2, psi2 = _apply_step(p, d, r, psi, perpendicular_basis(d), names, delta)
        if not abs(psi2) < 0.5 * np.pi:
            raise ValueError("cone half-angle left (-90, 90) deg")
        s = -(p2 @ d2)
        return p2 + s * d2, d2, r2 + s * np.tan(psi2), psi2

    return names, evaluate, step


def fit_cone(points, *, axis=None, point_cov=None) -> FeatureFit:
    """LS cone through N >= 6 points [m] (half-angle in (0, 90) deg).

    Start: for each candidate axis (``axis`` or the principal directions) the linear
    LS solution of |q - c|^2 = (r0 + k t)^2 (q: projection ⊥ axis, t: along it),
    then LM. point = axis point closest to the centroid, radius = cone radius there,
    direction towards increasing radius; covariance order (p1, p2, t1, t2, r, psi).
    """
    P = _check_points(points, "cone")
    S = _check_point_cov(point_cov, len(P), "cone")
    c = P.mean(axis=0)
    X = P - c
    scale = _spread(X)
    names, evaluate, step = _cone_model(X)
    best = None
    for d in _axis_candidates(X, axis):
        B = perpendicular_basis(d)
        u, v, t = X @ B[0], X @ B[1], X @ d
        A = np.column_stack([2 * u, 2 * v, np.ones_like(u), t, t * t])
        try:
            sol = np.linalg.lstsq(A, u * u + v * v, rcond=None)[0]
        except np.linalg.LinAlgError:
            continue
        pc = sol[0] * B[0] + sol[1] * B[1]  # axis point in the plane through the centroid
        r0sq = sol[2] + sol[0] ** 2 + sol[1] ** 2
        if not r0sq > 0:
            continue
        r0 = np.sqrt(r0sq)
        k = sol[3] / (2 * r0)  # tan(psi)
        if k < 0:  # same cone, axis reversed so that the radius grows along it
            d, k = -d, -k
        psi = float(np.arctan(max(k, 1e-3)))
        try:
            st, ev, it, conv = _lm(evaluate, step, (pc, d, r0, psi), names, scale, S)
        except (np.linalg.LinAlgError, ValueError):
            continue
        rr = ev[0].ravel()
        w = _weights(ev[1], S)
        cost = float(np.sum(rr**2 * (1.0 if w is None else w.ravel())))
        if np.isfinite(cost) and abs(st[3]) < np.radians(89.0) and (best is None or cost < best[0]):
            best = (cost, st, it, conv)
    if best is None:
        raise ValueError("cone fit: no start value converged; the point set is degenerate")
    _, (p, d, r, psi), it, conv = best
    if psi < 0:  # same cone, axis reversed so that the radius grows along it
        d, psi = -d, -psi
    ev = evaluate((p, d, r, psi))
    cov = _covariances(ev, S, "cone", names, scale)
    res = ev[0][:, 0]
    return _make("cone", c + p, d, r, psi, res, res.max() - res.min(), cov, names,
                 perpendicular_basis(d), converged=conv, iterations=it)
