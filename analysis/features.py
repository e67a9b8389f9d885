"""Feature fitting and probing patterns (SI units, numpy/scipy only).

Sphere fit
----------
``fit_sphere`` is the geometric (orthogonal-distance) least-squares sphere: it
minimises sum_i (|p_i - c| - r)^2 over the centre c and radius r with
``scipy.optimize.least_squares`` (analytic Jacobian, trust-region), started
from the algebraic (Kasa) fit. The algebraic fit alone minimises
sum_i (|p_i - c|^2 - r^2)^2, which weights residuals by the radius and is
biased for partial spheres; it is only the starting point here.

Form error = max - min of the radial residuals |p_i - c| - r (ISO 10360-5's
"probing form error" P_FTU is this range for the 25-point test).

Probe-radius compensation
-------------------------
The machine's tip is the centre of the stylus ball. For touches on the outside
of a sphere (the reference-sphere test) the ball centres lie on a sphere of
radius R + r_ball, so the fitted radius of measured centres is R + r_ball and
``compensate_probe_radius(fit, r_ball)`` subtracts r_ball (an inside feature,
a ring, would add it). Pre-travel of a real probe makes the effective ball
radius smaller than the nominal; a probe qualification would find the
effective value. Centre and form error are unchanged by the compensation.

ISO 10360-5 25-point pattern
----------------------------
``iso10360_5_sphere_pattern`` places, as we read ISO 10360-5 (2010), clause on
the single-stylus probing test: 1 point at the pole; 4 points equally spaced at
22.5 deg below the pole (polar angle 22.5 deg); 8 points at 45 deg, rotated
22.5 deg in azimuth against the previous group; 4 points at 67.5 deg, rotated
22.5 deg again; 8 points on the equator (90 deg), rotated 22.5 deg again —
1 + 4 + 8 + 4 + 8 = 25 points on the upper hemisphere. Why this pattern: it is
the standard's, it covers the hemisphere evenly enough to expose
direction-dependent probing errors, and every touch is from above or the side,
which the TP8 probe can sense (+Z, +-X, +-Y; it cannot sense touches from
below). The exact azimuth phase is not critical for the form test.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares


@dataclass
class SphereFit:
    centre: np.ndarray  # (3,) [m]
    radius: float  # [m] (of the fitted points; see compensate_probe_radius)
    residuals: np.ndarray  # (N,) radial residuals |p - c| - r [m]
    form_error: float  # max - min residual [m]
    rms: float  # rms residual [m]
    n_points: int
    covariance: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))  # (cx, cy, cz, r) [m^2]
    probe_radius_compensation: float = 0.0  # subtracted from the fitted radius [m]
    converged: bool = True

    @property
    def sigma_radius(self) -> float:
        return float(np.sqrt(self.covariance[3, 3]))

    @property
    def sigma_centre(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance)[:3])

    def as_dict(self, unit: str = "mm") -> dict:
        """Plain dict for reports; lengths in mm (form error, residuals in um)."""
        s = 1e3 if unit == "mm" else 1.0
        return {
            f"centre_{unit}": [float(v * s) for v in self.centre],
            f"radius_{unit}": float(self.radius * s),
            f"sigma_radius_{unit}": float(self.sigma_radius * s),
            f"sigma_centre_{unit}": [float(v * s) for v in self.sigma_centre],
            "form_error_um": float(self.form_error * 1e6),
            "rms_residual_um": float(self.rms * 1e6),
            "n_points": int(self.n_points),
            f"probe_radius_compensation_{unit}": float(self.probe_radius_compensation * s),
            "converged": bool(self.converged),
        }


def fit_sphere_algebraic(points) -> tuple[np.ndarray, float]:
    """Kasa fit: linear least squares of |p|^2 = 2 c.p + (r^2 - |c|^2). Start value only."""
    p = np.asarray(points, dtype=float)
    A = np.column_stack([2 * p, np.ones(len(p))])
    b = np.einsum("ij,ij->i", p, p)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    r = float(np.sqrt(max(sol[3] + c @ c, 0.0)))
    return c, r


def fit_sphere(points, centre0=None, radius0=None) -> SphereFit:
    """Geometric least-squares sphere through N >= 4 points [m].

    Residuals are computed about the centroid (numerically kind to points far
    from the origin, as on this machine at z ~ -0.3 m). The covariance is
    s^2 (J^T J)^-1 with s^2 = sum(res^2) / (N - 4).
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got shape {p.shape}")
    n = p.shape[0]
    if n < 4:
        raise ValueError(f"a sphere fit needs at least 4 points, got {n}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain non-finite values")
    o = p.mean(axis=0)
    q = p - o
    if centre0 is None or radius0 is None:
        c0, r0 = fit_sphere_algebraic(q)
    else:
        c0, r0 = np.asarray(centre0, float) - o, float(radius0)

    def fun(x):
        return np.linalg.norm(q - x[:3], axis=1) - x[3]

    def jac(x):
        d = q - x[:3]
        dist = np.linalg.norm(d, axis=1)
        J = np.empty((n, 4))
        J[:, :3] = -d / dist[:, None]
        J[:, 3] = -1.0
        return J

    scale = max(r0, 1e-9)
    sol = least_squares(fun, np.r_[c0, r0], jac=jac, method="lm", xtol=1e-14, ftol=1e-15,
                        gtol=1e-15, x_scale=scale)
    res = fun(sol.x)
    J = jac(sol.x)
    dof = max(n - 4, 1)
    s2 = float(res @ res) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((4, 4), np.nan)
    return SphereFit(centre=sol.x[:3] + o, radius=float(sol.x[3]), residuals=res,
                     form_error=float(res.max() - res.min()), rms=float(np.sqrt(np.mean(res**2))),
                     n_points=n, covariance=cov, converged=bool(sol.success))


def compensate_probe_radius(fit: SphereFit, ball_radius: float, outside: bool = True) -> SphereFit:
    """Radius of the feature from the fit of ball centres (outside touches: minus r_ball)."""
    delta = ball_radius if outside else -ball_radius
    return SphereFit(centre=fit.centre.copy(), radius=fit.radius - delta, residuals=fit.residuals.copy(),
                     form_error=fit.form_error, rms=fit.rms, n_points=fit.n_points,
                     covariance=fit.covariance.copy(), probe_radius_compensation=delta,
                     converged=fit.converged)


# Groups (polar angle from the pole [deg], number of points, azimuth of the first [deg]).
ISO10360_5_GROUPS = ((0.0, 1, 0.0), (22.5, 4, 0.0), (45.0, 8, 22.5), (67.5, 4, 45.0), (90.0, 8, 67.5))


def iso10360_5_sphere_pattern(centre, radius: float, pole=(0.0, 0.0, 1.0)):
    """The 25 probing points and outward normals on a sphere (see module docstring).

    Returns (points (25, 3), normals (25, 3)) in the order pole, then each ring
    by increasing polar angle and azimuth (a short path around each ring).
    """
    c = np.asarray(centre, dtype=float)
    ez = np.asarray(pole, dtype=float)
    ez = ez / np.linalg.norm(ez)
    tmp = np.array([1.0, 0.0, 0.0]) if abs(ez[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    ex = tmp - (tmp @ ez) * ez
    ex /= np.linalg.norm(ex)
    ey = np.cross(ez, ex)
    normals = []
    for polar, count, az0 in ISO10360_5_GROUPS:
        th = np.radians(polar)
        for k in range(count):
            ph = np.radians(az0 + 360.0 * k / count)
            normals.append(np.sin(th) * np.cos(ph) * ex + np.sin(th) * np.sin(ph) * ey + np.cos(th) * ez)
    n = np.array(normals)
    return c + radius * n, n


def sphere_point_errors(points, centre, radius) -> np.ndarray:
    """Radial deviation of each point from a given sphere [m]."""
    p = np.asarray(points, dtype=float)
    return np.linalg.norm(p - np.asarray(centre, float), axis=1) - radius
