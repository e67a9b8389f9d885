"""Geometric LS fits (analysis/fits.py), tested the way ISO 10360-6 tests CMM software.

Reference data sets have KNOWN exact solutions: points placed exactly on a feature,
then displaced along the surface normal by a residual pattern r that satisfies the
LS stationarity condition J^T r = 0 at the true parameters (r is a random vector
projected onto the left null space of the Jacobian). For all these features the
Jacobian is unchanged by displacements along the normal, so the true feature is
exactly the LS solution of the displaced points. Sets: tilted axes, centres 0.3 m and
1 m from the origin, full and 90-degree arcs/caps, from the minimum number of points
(no residual pattern possible there) up to 1000 points.

Tolerances: 1e-6 of the feature size in position and size, 1e-6 rad in direction.
The 90-degree arcs/caps are worse conditioned (centre, radius and, for cylinders and
cones, axis tilt are strongly correlated): on the exact reference sets this only
amplifies rounding (errors stay < 1e-10 of the size), so the same 1e-6 is asserted;
where noise enters (comparison with the independent implementation on noisy data and
the Monte-Carlo covariance checks) the noise is kept small (1e-6 of the size) so the
linearisation holds, and the agreement of the two implementations is asserted to 1e-6
of the size / rad as well, since both converge to the same LS minimum.

The independent implementation is a generic scipy.optimize.least_squares ('trf',
finite-difference Jacobian) with a different parameterisation (axis by spherical angles
in a rotated frame, axis point in a fixed plane, cone by apex) written here.
"""

import numpy as np
import pytest
from scipy.optimize import least_squares, minimize

from analysis import fits as F
from analysis import fits_batch as FB
from analysis import fits_zone as FZ

C03 = np.array([0.05, -0.02, -0.30])  # ~0.3 m from the origin (the machine's work zone)
C1 = np.array([0.55, -0.45, -0.70])   # ~1 m from the origin
D_TILT = np.array([0.30, -0.20, 0.93]) / np.linalg.norm([0.30, -0.20, 0.93])
SIZE = 0.01  # feature size [m] (radius / half extent)


# ----------------------------------------------------------------------------- independent helpers
def frame(d):
    """Orthonormal (a, b) perpendicular to d, built differently from the module."""
    d = d / np.linalg.norm(d)
    a = np.cross(d, [0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.cross(d, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    return a, np.cross(d, a)


def sph(Q, th, ph):
    """Direction by spherical angles in the rotated frame Q (columns); (pi/2, 0) = Q[:, 0]."""
    return Q @ np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])


def rotated_frame(d0):
    a, b = frame(d0)
    return np.column_stack([d0 / np.linalg.norm(d0), a, b])


def angle_between(u, v, undirected=True):
    c = abs(u @ v) if undirected else u @ v
    return float(np.arctan2(np.linalg.norm(np.cross(u, v)), c))


def null_pattern(J, rng, amp):
    """Random residuals r with J^T r = 0, max |r| = amp (zero if J has no left null space)."""
    r0 = rng.normal(size=J.shape[0])
    r = r0 - J @ np.linalg.lstsq(J, r0, rcond=None)[0]
    m = np.max(np.abs(r))
    return r * (amp / m) if m > 1e-9 * np.max(np.abs(r0)) else np.zeros_like(r)


def lsq(fun, x0):
    return least_squares(fun, x0, method="trf", jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15,
                         x_scale="jac", max_nfev=4000).x


def indep_plane(P, d0):
    c = P.mean(axis=0)
    X = P - c
    Q = rotated_frame(d0)
    x = lsq(lambda x: X @ sph(Q, x[0], x[1]) - x[2], [np.pi / 2, 0.0, 0.0])
    n = sph(Q, x[0], x[1])
    return c + x[2] * n, n


def indep_line(P, d0):
    c = P.mean(axis=0)
    X = P - c
    Q = rotated_frame(d0)

    def fun(x):
        d = sph(Q, x[0], x[1])
        v = X - x[2] * Q[:, 1] - x[3] * Q[:, 2]
        return (v - np.outer(v @ d, d)).ravel()

    x = lsq(fun, [np.pi / 2, 0.0, 0.0, 0.0])
    d = sph(Q, x[0], x[1])
    p = c + x[2] * Q[:, 1] + x[3] * Q[:, 2]
    return p - ((p - c) @ d) * d, d


def indep_sphere(P, c_guess, r_guess):
    o = P.mean(axis=0)
    x = lsq(lambda x: np.linalg.norm(P - o - x[:3], axis=1) - x[3], np.r_[c_guess - o, r_guess])
    return x[:3] + o, x[3]


def indep_circle(P, d0, c_guess, r_guess):
    p_pl, n = indep_plane(P, d0)
    a, b = frame(n)
    u, v = (P - p_pl) @ a, (P - p_pl) @ b
    g = c_guess - p_pl
    x = lsq(lambda x: np.hypot(u - x[0], v - x[1]) - x[2], [g @ a, g @ b, r_guess])
    return p_pl + x[0] * a + x[1] * b, n, x[2]


def indep_cylinder(P, d0, r_guess):
    c = P.mean(axis=0)
    X = P - c
    Q = rotated_frame(d0)

    def fun(x):
        d = sph(Q, x[0], x[1])
        return np.linalg.norm(np.cross(X - x[2] * Q[:, 1] - x[3] * Q[:, 2], d), axis=1) - x[4]

    x = lsq(fun, [np.pi / 2, 0.0, 0.0, 0.0, r_guess])
    d = sph(Q, x[0], x[1])
    p = c + x[2] * Q[:, 1] + x[3] * Q[:, 2]
    return p - ((p - c) @ d) * d, d, x[4]


def cone_residual(apex, d, psi, P):
    v = P - apex
    t = v @ d
    rho = np.linalg.norm(v - np.outer(t, d), axis=1)
    return rho * np.cos(psi) - t * np.sin(psi)


def indep_cone(P, apex_guess, d0, psi_guess):
    c = P.mean(axis=0)
    Q = rotated_frame(d0)

    def fun(x):
        return cone_residual(c + x[:3], sph(Q, x[3], x[4]), x[5], P)

    x = lsq(fun, np.r_[apex_guess - c, np.pi / 2, 0.0, psi_guess])
    apex, d, psi = c + x[:3], sph(Q, x[3], x[4]), x[5]
    s = (c - apex) @ d
    return apex + s * d, d, s * np.tan(psi), psi


# ----------------------------------------------------------------------------- reference data sets
def ref_sphere(n, centre, cap_deg, rng, amp):
    """n points on a sphere of radius SIZE, polar angle <= cap/2 about D_TILT (360: whole sphere)."""
    a, b = frame(D_TILT)
    if n == 4:  # a regular tetrahedron (inside the cap if the cap is small)
        half = np.radians(min(cap_deg, 180.0)) / 2
        pol = np.array([0.0, half, half, half])
        az = np.array([0.0, 0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    else:
        cosmin = np.cos(np.radians(cap_deg) / 2) if cap_deg < 360 else -1.0
        pol = np.arccos(rng.uniform(cosmin, 1.0, n))
        az = rng.uniform(0, 2 * np.pi, n)
    e = (np.sin(pol) * np.cos(az))[:, None] * a + (np.sin(pol) * np.sin(az))[:, None] * b \
        + np.cos(pol)[:, None] * D_TILT
    J = np.column_stack([e, np.ones(n)])
    r = null_pattern(J, rng, amp)
    return centre + (SIZE + r)[:, None] * e


def ref_plane(n, centre, rng, amp):
    a, b = frame(D_TILT)
    if n == 3:
        uv = np.array([[1.0, 0.0], [-0.5, 0.8], [-0.5, -0.8]]) * SIZE
    else:
        uv = rng.uniform(-SIZE, SIZE, (n, 2)) * [1.0, 0.6]
    J = np.column_stack([np.ones(n), uv])
    r = null_pattern(J, rng, amp)
    P = centre + uv[:, :1] * a + uv[:, 1:] * b + r[:, None] * D_TILT
    return P, centre + (P.mean(axis=0) - centre) @ a * a + (P.mean(axis=0) - centre) @ b * b


def ref_line(n, centre, rng, amp):
    a, b = frame(D_TILT)
    t = np.linspace(-SIZE, SIZE, n) if n < 5 else np.sort(rng.uniform(-SIZE, SIZE, n))
    J = np.column_stack([np.ones(n), t])
    r1, r2 = null_pattern(J, rng, amp), null_pattern(J, rng, amp)
    return centre + t[:, None] * D_TILT + r1[:, None] * a + r2[:, None] * b


def ref_circle(n, centre, arc_deg, rng, amp):
    """3-D circle (radius SIZE, normal D_TILT): radial pattern, then out-of-plane pattern."""
    a, b = frame(D_TILT)
    ang = np.radians(arc_deg) * (np.arange(n) / n if arc_deg == 360 else np.linspace(0, 1, n)) + 0.3
    g = np.column_stack([np.cos(ang), np.sin(ang)])
    s = null_pattern(np.column_stack([g, np.ones(n)]), rng, amp)
    uv = (SIZE + s)[:, None] * g
    h = null_pattern(np.column_stack([np.ones(n), uv]), rng, amp)
    return centre + uv[:, :1] * a + uv[:, 1:] * b + h[:, None] * D_TILT


def ref_cylinder(n, centre, arc_deg, rng, amp, length=2 * SIZE):
    a, b = frame(D_TILT)
    if n == 5:
        ang = np.radians(arc_deg) * np.array([0.0, 0.25, 0.5, 0.75, 1.0 if arc_deg < 360 else 0.6])
        t = np.array([-1.0, 0.5, -0.3, 1.0, 0.1]) * length / 2
    else:
        ang = rng.uniform(0, np.radians(arc_deg), n)
        t = rng.uniform(-length / 2, length / 2, n)
    g = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b
    J = np.column_stack([np.cos(ang), np.sin(ang), t * np.cos(ang), t * np.sin(ang), np.ones(n)])
    r = null_pattern(J, rng, amp)
    return centre + t[:, None] * D_TILT + (SIZE + r)[:, None] * g


def ref_cone(n, centre, arc_deg, rng, amp, psi=np.radians(20.0)):
    """Cone, axis D_TILT, radius SIZE at `centre` (t = 0), half-angle psi; t in [-SIZE, SIZE]."""
    a, b = frame(D_TILT)
    if n == 6:
        ang = np.radians(arc_deg) * np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0 if arc_deg < 360 else 0.9])
        t = np.array([-1.0, 0.8, -0.2, 0.4, -0.7, 1.0]) * SIZE
    else:
        ang = rng.uniform(0, np.radians(arc_deg), n)
        t = rng.uniform(-SIZE, SIZE, n)
    g = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b
    P0 = centre + t[:, None] * D_TILT + (SIZE + t * np.tan(psi))[:, None] * g
    apex = centre - SIZE / np.tan(psi) * D_TILT
    nrm = np.cos(psi) * g - np.sin(psi) * D_TILT
    x_true = np.r_[apex, 0.0, 0.0, psi]
    a3 = rotated_frame(D_TILT)

    def fun(x):
        return cone_residual(x[:3], sph(a3, np.pi / 2 + x[3], x[4]), x[5], P0)

    J = np.empty((n, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1e-6
        J[:, j] = (fun(x_true + e) - fun(x_true - e)) / 2e-6
    r = null_pattern(J, rng, amp)
    return P0 + r[:, None] * nrm, apex, psi


def axis_point(p_on_axis, d, P):
    """Point on an axis closest to the centroid of P."""
    c = P.mean(axis=0)
    return p_on_axis + ((c - p_on_axis) @ d) * d


# ----------------------------------------------------------------------------- reference tests
CENTRES = [pytest.param(C03, id="0.3m"), pytest.param(C1, id="1m")]


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n,cap", [(4, 360), (4, 90), (25, 360), (25, 90), (1000, 360), (1000, 90)])
def test_sphere_reference(centre, n, cap):
    rng = np.random.default_rng(n + cap)
    P = ref_sphere(n, centre, cap, rng, amp=1e-4 * SIZE)
    f = F.fit_sphere(P)
    assert np.linalg.norm(f.point - centre) < 1e-6 * SIZE
    assert abs(f.radius - SIZE) < 1e-6 * SIZE
    assert f.kind == "sphere" and f.n_points == n and f.param_names == ("x", "y", "z", "r")
    np.testing.assert_allclose(f.residuals, np.linalg.norm(P - centre, axis=1) - SIZE, atol=1e-6 * SIZE)
    if n > 4:
        assert f.form == pytest.approx(np.ptp(np.linalg.norm(P - centre, axis=1)), rel=1e-6)


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n", [3, 10, 1000])
def test_plane_reference(centre, n):
    rng = np.random.default_rng(n)
    P, p_true = ref_plane(n, centre, rng, amp=1e-4 * SIZE)
    f = F.fit_plane(P, orient=D_TILT)
    assert angle_between(f.direction, D_TILT, undirected=False) < 1e-6
    assert np.linalg.norm(f.point - p_true) < 1e-6 * SIZE  # centroid projected onto the plane
    np.testing.assert_allclose(f.residuals, (P - centre) @ D_TILT, atol=1e-6 * SIZE)
    assert f.param_names == ("pn", "t1", "t2")


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n", [2, 10, 1000])
def test_line_reference(centre, n):
    rng = np.random.default_rng(n)
    P = ref_line(n, centre, rng, amp=1e-4 * SIZE)
    f = F.fit_line(P)
    assert angle_between(f.direction, D_TILT, undirected=False) < 1e-6  # first -> last point
    assert np.linalg.norm(f.point - axis_point(centre, D_TILT, P)) < 1e-6 * SIZE
    v = P - centre
    dist = np.linalg.norm(v - np.outer(v @ D_TILT, D_TILT), axis=1)
    np.testing.assert_allclose(f.residuals, dist, atol=1e-6 * SIZE)
    assert f.form == pytest.approx(2 * dist.max(), abs=1e-6 * SIZE)


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n", [2, 10, 1000])
def test_line_in_plane_reference(centre, n):
    """2-D line of points projected into a given plane: out-of-plane offsets do not matter."""
    rng = np.random.default_rng(n)
    a, b = frame(D_TILT)  # plane normal b, line along D_TILT
    t = np.linspace(-SIZE, SIZE, n)
    s = null_pattern(np.column_stack([np.ones(n), t]), rng, 1e-4 * SIZE)
    off = rng.uniform(-SIZE, SIZE, n)  # arbitrary out-of-plane offsets
    P = centre + t[:, None] * D_TILT + s[:, None] * a + off[:, None] * b
    f = F.fit_line(P, plane=(b, centre))
    assert angle_between(f.direction, D_TILT, undirected=False) < 1e-6
    assert abs(f.direction @ b) < 1e-15
    expected_point = centre + ((P.mean(axis=0) - centre) @ D_TILT) * D_TILT
    assert np.linalg.norm(f.point - expected_point) < 1e-6 * SIZE
    np.testing.assert_allclose(np.abs(f.residuals), np.abs(s), atol=1e-6 * SIZE)
    assert f.param_names == ("p1", "t1")


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n,arc", [(3, 360), (3, 90), (8, 360), (8, 90), (1000, 360), (1000, 90)])
def test_circle_reference(centre, n, arc):
    rng = np.random.default_rng(n + arc)
    P = ref_circle(n, centre, arc, rng, amp=1e-4 * SIZE)
    f = F.fit_circle(P, orient=D_TILT)
    assert np.linalg.norm(f.point - centre) < 1e-6 * SIZE
    assert abs(f.radius - SIZE) < 1e-6 * SIZE
    assert angle_between(f.direction, D_TILT, undirected=False) < 1e-6
    assert f.param_names == ("p1", "p2", "pn", "t1", "t2", "r")
    np.testing.assert_allclose(f.residuals_normal, (P - centre) @ D_TILT, atol=1e-6 * SIZE)


@pytest.mark.parametrize("n,arc", [(3, 90), (8, 360), (1000, 90)])
def test_circle_in_given_plane_reference(n, arc):
    """Circle constrained to a given plane: points off the plane are projected into it."""
    rng = np.random.default_rng(n)
    P = ref_circle(n, C1, arc, rng, amp=1e-4 * SIZE)
    P = P + rng.uniform(-SIZE, SIZE, (n, 1)) * D_TILT  # arbitrary offsets along the normal
    f = F.fit_circle(P, plane=(D_TILT, C1))
    assert np.linalg.norm(f.point - C1) < 1e-6 * SIZE
    assert abs(f.radius - SIZE) < 1e-6 * SIZE
    assert f.param_names == ("p1", "p2", "r")


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n,arc", [(5, 360), (5, 90), (30, 360), (30, 90), (1000, 360), (1000, 90)])
def test_cylinder_reference(centre, n, arc):
    rng = np.random.default_rng(n + arc)
    P = ref_cylinder(n, centre, arc, rng, amp=1e-4 * SIZE)
    # Five points generally lie on several cylinders (up to six): the solution is only
    # locally unique there, so the minimum-point set gets an approximate axis (0.05 rad off).
    hint = D_TILT + 0.05 * frame(D_TILT)[0] if n == 5 else None
    f = F.fit_cylinder(P, axis=hint, orient=D_TILT)
    assert angle_between(f.direction, D_TILT, undirected=False) < 1e-6
    assert np.linalg.norm(f.point - axis_point(centre, D_TILT, P)) < 1e-6 * SIZE
    assert abs(f.radius - SIZE) < 1e-6 * SIZE
    assert f.param_names == ("p1", "p2", "t1", "t2", "r")


@pytest.mark.parametrize("centre", CENTRES)
@pytest.mark.parametrize("n,arc", [(6, 360), (6, 90), (40, 360), (40, 90), (1000, 360), (1000, 90)])
def test_cone_reference(centre, n, arc):
    rng = np.random.default_rng(n + arc)
    P, apex, psi = ref_cone(n, centre, arc, rng, amp=1e-4 * SIZE)
    # six points: only locally unique (as for the cylinder) -> approximate axis given
    hint = D_TILT + 0.05 * frame(D_TILT)[0] if n == 6 else None
    f = F.fit_cone(P, axis=hint)
    assert angle_between(f.direction, D_TILT, undirected=False) < 1e-6  # towards increasing radius
    p_exp = axis_point(centre, D_TILT, P)
    assert np.linalg.norm(f.point - p_exp) < 1e-6 * SIZE
    r_exp = np.linalg.norm(p_exp - apex) * np.tan(psi)
    assert abs(f.radius - r_exp) < 1e-6 * SIZE
    assert abs(f.half_angle - psi) < 1e-6
    np.testing.assert_allclose(f.residuals, cone_residual(apex, D_TILT, psi, P), atol=1e-6 * SIZE)


@pytest.mark.parametrize("kind", ["sphere", "plane", "line", "circle", "cylinder", "cone"])
def test_reference_sets_to_rounding_level(kind):
    """Beyond the 1e-6 requirement: with a large residual pattern (1e-3 of the size) the
    true feature is still the exact LS solution, and the fits must reach it to ~rounding
    (1e-10 of the size / rad; 90-degree arcs where applicable, 1 m from the origin). A
    Gauss-Newton iteration with a wrong Jacobian converges to J_wrong^T r = 0 instead and
    misses this by ~ amp x (Jacobian error)."""
    rng = np.random.default_rng(21)
    amp, tol = 1e-3 * SIZE, 1e-10
    if kind == "sphere":
        f = F.fit_sphere(ref_sphere(200, C1, 90, rng, amp))
        errs = [np.linalg.norm(f.point - C1), abs(f.radius - SIZE)]
        ang = 0.0
    elif kind == "plane":
        P, p_true = ref_plane(200, C1, rng, amp)
        f = F.fit_plane(P)
        errs, ang = [np.linalg.norm(f.point - p_true)], angle_between(f.direction, D_TILT)
    elif kind == "line":
        P = ref_line(200, C1, rng, amp)
        f = F.fit_line(P)
        errs, ang = [np.linalg.norm(f.point - axis_point(C1, D_TILT, P))], angle_between(f.direction, D_TILT)
    elif kind == "circle":
        f = F.fit_circle(ref_circle(200, C1, 90, rng, amp))
        errs, ang = [np.linalg.norm(f.point - C1), abs(f.radius - SIZE)], angle_between(f.direction, D_TILT)
    elif kind == "cylinder":
        P = ref_cylinder(200, C1, 90, rng, amp)
        f = F.fit_cylinder(P)
        errs = [np.linalg.norm(f.point - axis_point(C1, D_TILT, P)), abs(f.radius - SIZE)]
        ang = angle_between(f.direction, D_TILT)
    else:
        P, apex, psi = ref_cone(200, C1, 90, rng, amp)
        f = F.fit_cone(P)
        pe = axis_point(C1, D_TILT, P)
        errs = [np.linalg.norm(f.point - pe), abs(f.radius - np.linalg.norm(pe - apex) * np.tan(psi))]
        ang = max(angle_between(f.direction, D_TILT), abs(f.half_angle - psi))
    assert max(errs) < tol * SIZE and ang < tol, (errs, ang)
    assert f.converged


def test_point_fit():
    rng = np.random.default_rng(0)
    P = C1 + rng.normal(0, 1e-6, (50, 3))
    f = F.fit_point(P)
    np.testing.assert_allclose(f.point, np.mean(P, axis=0), atol=1e-16)
    np.testing.assert_allclose(f.covariance, np.cov(P.T) / 50, rtol=1e-10)
    S = np.diag([1.0, 4.0, 9.0]) * 1e-12
    g = F.fit_point(P, point_cov=S)
    np.testing.assert_allclose(g.covariance, S / 50, rtol=1e-12)
    assert g.covariance_source == "point_cov"
    assert F.fit_point(P[:1]).n_points == 1


# ----------------------------------------------------------------------------- vs independent implementation
def test_against_independent_implementation():
    """Noisy (not null-projected) data, 90-degree arcs, 1 m from the origin: both
    implementations converge to the same LS minimum."""
    rng = np.random.default_rng(7)
    noise = 1e-6 * SIZE

    def noisy(P):
        return P + rng.normal(0, noise, P.shape)

    P = noisy(ref_sphere(40, C1, 90, rng, 0))
    f = F.fit_sphere(P)
    c, r = indep_sphere(P, C1 + 1e-4, SIZE * 1.01)
    assert np.linalg.norm(f.point - c) < 1e-6 * SIZE and abs(f.radius - r) < 1e-6 * SIZE

    P, _ = ref_plane(40, C1, rng, 0)
    P = noisy(P)
    f = F.fit_plane(P)
    p, n = indep_plane(P, D_TILT + 0.01)
    assert angle_between(f.direction, n) < 1e-6 and np.linalg.norm(f.point - p) < 1e-6 * SIZE

    P = noisy(ref_line(40, C1, rng, 0))
    f = F.fit_line(P)
    p, d = indep_line(P, D_TILT + 0.01)
    assert angle_between(f.direction, d) < 1e-6 and np.linalg.norm(f.point - p) < 1e-6 * SIZE

    P = noisy(ref_circle(30, C1, 90, rng, 0))
    f = F.fit_circle(P)
    c, n, r = indep_circle(P, D_TILT + 0.01, C1 + 1e-4, SIZE * 1.01)
    assert angle_between(f.direction, n) < 1e-6
    assert np.linalg.norm(f.point - c) < 1e-6 * SIZE and abs(f.radius - r) < 1e-6 * SIZE

    P = noisy(ref_cylinder(60, C1, 90, rng, 0))
    f = F.fit_cylinder(P)
    p, d, r = indep_cylinder(P, D_TILT + 0.02, SIZE * 1.01)
    assert angle_between(f.direction, d) < 1e-6
    assert np.linalg.norm(f.point - p) < 1e-6 * SIZE and abs(f.radius - r) < 1e-6 * SIZE

    P0, apex, psi = ref_cone(60, C1, 90, rng, 0)
    P = noisy(P0)
    f = F.fit_cone(P)
    p, d, r, ps = indep_cone(P, apex + 2e-4, D_TILT + 0.02, psi + 0.01)
    assert angle_between(f.direction, d, undirected=False) < 1e-6 and abs(f.half_angle - ps) < 1e-6
    assert np.linalg.norm(f.point - p) < 1e-6 * SIZE and abs(f.radius - r) < 1e-6 * SIZE


# ----------------------------------------------------------------------------- covariance (Monte Carlo)
def to_minimal(ref: F.FeatureFit, g: F.FeatureFit) -> np.ndarray:
    """Minimal parameters (ref's order and basis) that move ref onto g, first order,
    derived here from the geometry (not with the module's step function)."""
    e1, e2, e3 = ref.basis
    out = []
    if ref.kind in ("sphere", "point"):
        out = list(g.point - ref.point) + ([g.radius - ref.radius] if ref.kind == "sphere" else [])
        return np.array(out)
    d = g.direction * np.sign(g.direction @ ref.direction)
    tilts = [d @ e1 / (d @ e3), d @ e2 / (d @ e3)]
    if ref.kind == "plane":
        return np.array([d @ (g.point - ref.point) / (d @ e3)] + tilts)
    if ref.kind == "circle":
        v = g.point - ref.point
        return np.array([v @ e1, v @ e2, v @ e3] + tilts + [g.radius - ref.radius])
    # axis features: g's axis point in ref's plane through ref.point perpendicular to e3
    s = ((ref.point - g.point) @ e3) / (d @ e3)
    x = g.point + s * d
    v = x - ref.point
    out = [v @ e1, v @ e2] + tilts
    if ref.kind == "cylinder":
        out.append(g.radius - ref.radius)
    if ref.kind == "cone":
        along = s * np.sign(g.direction @ ref.direction)
        out += [g.radius + along * np.tan(g.half_angle) - ref.radius, g.half_angle - ref.half_angle]
    return np.array(out)


def num_jac(fun, x, h):
    x = np.asarray(x, float)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h[j]
        cols.append((np.atleast_1d(fun(x + e)) - np.atleast_1d(fun(x - e))) / (2 * h[j]))
    return np.column_stack(cols)


@pytest.mark.parametrize("kind", ["sphere", "plane", "line", "circle", "cylinder", "cone"])
def test_covariance_matches_independent_delta_method(kind):
    """sigma^2 (J^T J)^-1 from this file's residual function, parameterisation and
    numerical Jacobian, mapped to the module's minimal parameters by the delta method
    (numerical gradient of to_minimal), equals the module's covariance (noisy 90-degree
    arcs 1 m from the origin, point_cov = sigma^2 I)."""
    from types import SimpleNamespace as NS
    rng = np.random.default_rng(31)
    sig = 1e-6 * SIZE
    nan = float("nan")
    if kind == "sphere":
        P = ref_sphere(40, C1, 90, rng, 0)
    elif kind == "plane":
        P = ref_plane(30, C1, rng, 0)[0]
    elif kind == "line":
        P = ref_line(20, C1, rng, 0)
    elif kind == "circle":
        P = ref_circle(20, C1, 90, rng, 0)
    elif kind == "cylinder":
        P = ref_cylinder(60, C1, 90, rng, 0)
    else:
        P = ref_cone(60, C1, 90, rng, 0)[0]
    P = P + rng.normal(0, sig, P.shape)
    c = P.mean(axis=0)
    X = P - c
    fit = {"sphere": F.fit_sphere, "plane": F.fit_plane, "line": F.fit_line, "circle": F.fit_circle,
           "cylinder": F.fit_cylinder, "cone": F.fit_cone}[kind](P, point_cov=np.eye(3) * sig**2)
    Q = rotated_frame(fit.direction if fit.direction is not None else D_TILT)

    def closest(p, d):
        return p - ((p - c) @ d) * d

    if kind == "sphere":
        x0 = np.r_[fit.point - c, fit.radius]
        resid = lambda x: np.linalg.norm(X - x[:3], axis=1) - x[3]
        geom = lambda x: NS(kind=kind, point=c + x[:3], direction=None, radius=x[3], half_angle=nan)
    elif kind == "plane":
        x0 = np.r_[np.pi / 2, 0.0, (fit.point - c) @ fit.direction]
        resid = lambda x: X @ sph(Q, x[0], x[1]) - x[2]
        geom = lambda x: NS(kind=kind, point=c + x[2] * sph(Q, x[0], x[1]), direction=sph(Q, x[0], x[1]),
                            radius=nan, half_angle=nan)
    elif kind == "line":
        x0 = np.r_[np.pi / 2, 0.0, (fit.point - c) @ Q[:, 1], (fit.point - c) @ Q[:, 2]]

        def resid(x):
            d = sph(Q, x[0], x[1])
            v = X - x[2] * Q[:, 1] - x[3] * Q[:, 2]
            return (v - np.outer(v @ d, d)).ravel()
        geom = lambda x: NS(kind=kind, point=closest(c + x[2] * Q[:, 1] + x[3] * Q[:, 2], sph(Q, x[0], x[1])),
                            direction=sph(Q, x[0], x[1]), radius=nan, half_angle=nan)
    elif kind == "circle":  # joint residuals: distance from the plane and radial in-plane
        x0 = np.r_[np.pi / 2, 0.0, fit.point - c, fit.radius]

        def resid(x):
            n = sph(Q, x[0], x[1])
            v = X - x[2:5]
            h = v @ n
            return np.r_[h, np.linalg.norm(v - np.outer(h, n), axis=1) - x[5]]
        geom = lambda x: NS(kind=kind, point=c + x[2:5], direction=sph(Q, x[0], x[1]), radius=x[5],
                            half_angle=nan)
    elif kind == "cylinder":
        x0 = np.r_[np.pi / 2, 0.0, (fit.point - c) @ Q[:, 1], (fit.point - c) @ Q[:, 2], fit.radius]
        resid = lambda x: np.linalg.norm(np.cross(X - x[2] * Q[:, 1] - x[3] * Q[:, 2], sph(Q, x[0], x[1])),
                                         axis=1) - x[4]
        geom = lambda x: NS(kind=kind, point=closest(c + x[2] * Q[:, 1] + x[3] * Q[:, 2], sph(Q, x[0], x[1])),
                            direction=sph(Q, x[0], x[1]), radius=x[4], half_angle=nan)
    else:
        apex = fit.point - fit.radius / np.tan(fit.half_angle) * fit.direction
        x0 = np.r_[apex - c, np.pi / 2, 0.0, fit.half_angle]
        resid = lambda x: cone_residual(c + x[:3], sph(Q, x[3], x[4]), x[5], P)

        def geom(x):
            a, d = c + x[:3], sph(Q, x[3], x[4])
            s = (c - a) @ d
            return NS(kind=kind, point=a + s * d, direction=d, radius=s * np.tan(x[5]), half_angle=x[5])
    h = np.full(x0.size, 1e-7)
    assert np.max(np.abs(resid(x0))) < 10 * sig  # x0 is the module's solution in this parameterisation
    J = num_jac(resid, x0, h)
    C_ind = sig**2 * np.linalg.inv(J.T @ J)
    G = num_jac(lambda x: to_minimal(fit, geom(x)), x0, h)
    C_exp = G @ C_ind @ G.T
    s = 1 / np.sqrt(np.diag(fit.covariance))
    np.testing.assert_allclose(np.sqrt(np.diag(C_exp)) * s, 1.0, rtol=1e-4)
    np.testing.assert_allclose(C_exp * np.outer(s, s), fit.covariance * np.outer(s, s), atol=1e-4)


def check_mc(make_points, fit, reps, rng, sigma_mat, check_residual_cov=True):
    P0 = make_points()
    ref = fit(P0, sigma_mat)
    C = ref.covariance
    L = np.linalg.cholesky(sigma_mat)
    D, ratios = [], []
    for _ in range(reps):
        g = fit(P0 + rng.normal(size=P0.shape) @ L.T, sigma_mat)
        D.append(to_minimal(ref, g))
        ratios.append(np.diag(g.covariance_residual) / np.diag(C))
    D = np.array(D)
    p = C.shape[0]
    maha = np.einsum("ij,jk,ik->i", D, np.linalg.inv(C), D)
    # mean of chi2_p over reps has sd sqrt(2p/reps); allow 4 sd
    assert abs(maha.mean() - p) < 4 * np.sqrt(2 * p / reps), (maha.mean(), p)
    var_ratio = np.var(D, axis=0) / np.diag(C)
    assert np.all((var_ratio > 0.6) & (var_ratio < 1.5)), var_ratio
    if check_residual_cov:  # s^2 (J^T J)^-1 agrees on average for isotropic equal noise
        np.testing.assert_allclose(np.mean(ratios, axis=0), 1.0, atol=0.15)
    return ref


def test_covariance_monte_carlo_sphere_anisotropic():
    """Anisotropic point covariance: the weighted fit's (J^T W J)^-1 matches MC."""
    rng = np.random.default_rng(11)
    S = np.diag([1.0, 4.0, 16.0]) * (2e-7) ** 2
    ref = check_mc(lambda: ref_sphere(25, C03, 180, rng, 0), lambda P, S_: F.fit_sphere(P, point_cov=S_),
                   300, rng, S, check_residual_cov=False)
    assert ref.covariance_source == "point_cov"
    u = ref.uncertainties()
    assert u.size == pytest.approx(np.sqrt(ref.covariance[3, 3]))
    np.testing.assert_allclose(u.position_xyz, np.sqrt(np.diag(ref.covariance)[:3]))
    assert u.position == pytest.approx(np.sqrt(np.trace(ref.covariance[:3, :3])))


def test_line_in_plane_covariance_closed_form():
    """2-D line, isotropic sigma: the pivot is the centroid, so var(p1) = sigma^2 / N,
    var(t1) = sigma^2 / sum(t^2), uncorrelated (t: positions along the line from it)."""
    rng = np.random.default_rng(4)
    a, b = frame(D_TILT)
    t = np.sort(rng.uniform(-SIZE, SIZE, 15))
    P = C1 + t[:, None] * D_TILT + rng.normal(0, 1e-8, (15, 1)) * a + rng.uniform(-1e-3, 1e-3, (15, 1)) * b
    sig = 1e-7
    f = F.fit_line(P, plane=b, point_cov=np.eye(3) * sig**2)
    tc = (P - P.mean(axis=0)) @ f.direction
    np.testing.assert_allclose(np.diag(f.covariance), [sig**2 / 15, sig**2 / np.sum(tc**2)], rtol=1e-9)
    assert abs(f.covariance[0, 1]) < 1e-9 * np.sqrt(f.covariance[0, 0] * f.covariance[1, 1])
    assert f.uncertainties().direction == pytest.approx(sig / np.sqrt(np.sum(tc**2)), rel=1e-9)


@pytest.mark.parametrize("kind", ["plane", "line", "circle90", "cylinder90", "cone"])
def test_covariance_monte_carlo(kind):
    rng = np.random.default_rng(hash(kind) % 2**32)
    sig = 1e-6 * SIZE
    S = np.eye(3) * sig**2
    makers = {
        "plane": (lambda: ref_plane(30, C1, rng, 0)[0], lambda P, S_: F.fit_plane(P, point_cov=S_), 300),
        "line": (lambda: ref_line(20, C1, rng, 0), lambda P, S_: F.fit_line(P, point_cov=S_), 300),
        "circle90": (lambda: ref_circle(12, C1, 90, rng, 0), lambda P, S_: F.fit_circle(P, point_cov=S_), 300),
        "cylinder90": (lambda: ref_cylinder(40, C03, 90, rng, 0),
                       lambda P, S_: F.fit_cylinder(P, axis=D_TILT, point_cov=S_), 200),
        "cone": (lambda: ref_cone(40, C03, 360, rng, 0)[0], lambda P, S_: F.fit_cone(P, axis=D_TILT, point_cov=S_),
                 200),
    }
    make, fit, reps = makers[kind]
    ref = check_mc(make, fit, reps, rng, S)
    u = ref.uncertainties()
    assert np.isfinite(u.position) and np.isfinite(u.direction)


def test_weighted_fit_differs_when_weights_differ():
    """With unequal point covariances the fit is the weighted one: a heavily down-weighted
    outlier barely moves the plane."""
    rng = np.random.default_rng(3)
    P, _ = ref_plane(20, C03, rng, 0)
    P[0] += 5e-6 * D_TILT
    S = np.broadcast_to(np.eye(3) * 1e-14, (20, 3, 3)).copy()
    S[0] *= 1e8
    fw = F.fit_plane(P, point_cov=S, orient=D_TILT)
    fu = F.fit_plane(P, orient=D_TILT)
    dist_w = abs((fw.point - C03) @ D_TILT)
    dist_u = abs((fu.point - C03) @ D_TILT)
    assert dist_w < 1e-3 * dist_u
    assert fw.covariance_source == "point_cov" and fu.covariance_source == "residuals"


# ----------------------------------------------------------------------------- minimum zone
def test_minimum_zone_plane_known():
    """Upper contacts at (+-a, 0, +h/2), lower at (0, +-a, -h/2) (crossing segments =
    the optimality condition), other points strictly inside, asymmetric so that the LS
    plane is tilted against the minimum-zone plane."""
    rng = np.random.default_rng(5)
    h, a = 4e-6, SIZE
    contacts = np.array([[a, 0, h / 2], [-a, 0, h / 2], [0, a, -h / 2], [0, -a, -h / 2]])
    inner = np.column_stack([rng.uniform(0, a, 200) * 0.7, rng.uniform(-0.7 * a, 0.7 * a, 200),
                             rng.uniform(-0.1 * h, 0.45 * h, 200)])
    local = np.vstack([contacts, inner])
    e1, e2 = frame(D_TILT)
    P = C1 + local[:, :1] * e1 + local[:, 1:2] * e2 + local[:, 2:] * D_TILT
    z = FZ.minimum_zone_plane(P)
    assert z.width == pytest.approx(h, rel=1e-9)
    assert angle_between(z.direction, D_TILT) < 1e-9
    ls = F.fit_plane(P)
    assert z.width <= ls.form and ls.form > 1.03 * h  # the LS zone really is wider here
    assert z.ls_form == pytest.approx(ls.form)


def test_minimum_zone_circle_known():
    """Outer contacts at 0 and 180 deg, inner at 90 and 270 deg (alternation), other
    points strictly inside the ring; circle in a tilted plane 1 m from the origin."""
    rng = np.random.default_rng(6)
    h = 3e-6
    ang = np.r_[0, np.pi, np.pi / 2, 1.5 * np.pi, rng.uniform(0, 2 * np.pi, 100)]
    rad = np.r_[SIZE + h / 2, SIZE + h / 2, SIZE - h / 2, SIZE - h / 2,
                SIZE + rng.uniform(-0.1, 0.45, 100) * h]
    e1, e2 = frame(D_TILT)
    P = C1 + (rad * np.cos(ang))[:, None] * e1 + (rad * np.sin(ang))[:, None] * e2
    z = FZ.minimum_zone_circle(P)
    assert z.width == pytest.approx(h, rel=1e-9)
    assert np.linalg.norm(z.point - C1) < 1e-6 * h
    assert z.radius == pytest.approx(SIZE, abs=1e-6 * h)
    assert z.width <= F.fit_circle(P).form
    zp = FZ.minimum_zone_circle(P + 1e-4 * D_TILT * rng.uniform(-1, 1, (len(P), 1)), plane=(D_TILT, C1))
    assert zp.width == pytest.approx(h, rel=1e-9)  # projected into the given plane


def test_minimum_zone_sphere_known():
    """Outer contacts along a regular tetrahedron, inner along the opposite one (0 is
    inside the convex hull of both, the optimality condition)."""
    rng = np.random.default_rng(8)
    h = 2e-6
    T = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3)
    u = rng.normal(size=(300, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    u = u[u[:, 0] > -0.2]  # one-sided so the LS centre is off
    P = np.vstack([C03 + (SIZE + h / 2) * T, C03 - (SIZE - h / 2) * T,
                   C03 + (SIZE + rng.uniform(-0.1, 0.45, (len(u), 1)) * h) * u])
    z = FZ.minimum_zone_sphere(P)
    assert z.width == pytest.approx(h, rel=1e-9)
    assert np.linalg.norm(z.point - C03) < 1e-6 * h
    assert z.width <= F.fit_sphere(P).form


@pytest.mark.parametrize("kind", ["plane", "circle", "sphere"])
def test_minimum_zone_never_wider_than_ls_and_matches_direct_search(kind):
    """On random noisy data: MZ <= LS form, and no direct (Nelder-Mead) search on the exact
    max - min objective started at the MZ solution finds a narrower zone."""
    rng = np.random.default_rng(9)
    if kind == "plane":
        P = ref_plane(60, C03, rng, 0)[0] + rng.normal(0, 1e-6, (60, 3))
        z, ls = FZ.minimum_zone_plane(P), F.fit_plane(P)
        Q = rotated_frame(z.direction)
        X = P - P.mean(axis=0)

        def obj(x):
            return np.ptp(X @ sph(Q, np.pi / 2 + x[0], x[1]))
        x0 = [0.0, 0.0]
    elif kind == "circle":
        P = ref_circle(60, C03, 360, rng, 0) + rng.normal(0, 1e-6, (60, 3))
        z, ls = FZ.minimum_zone_circle(P), F.fit_circle(P)
        a, b = frame(z.direction)
        X = P - z.point
        u, v = X @ a, X @ b

        def obj(x):
            return np.ptp(np.hypot(u - x[0], v - x[1]))
        x0 = [0.0, 0.0]
    else:
        P = ref_sphere(60, C03, 360, rng, 0) + rng.normal(0, 1e-6, (60, 3))
        z, ls = FZ.minimum_zone_sphere(P), F.fit_sphere(P)
        X = P - z.point

        def obj(x):
            return np.ptp(np.linalg.norm(X - x, axis=1))
        x0 = [0.0, 0.0, 0.0]
    assert z.width <= ls.form + 1e-18
    assert z.width < ls.form  # strictly better on generic data
    res = minimize(obj, x0, method="Nelder-Mead",
                   options={"xatol": 1e-12, "fatol": 1e-16, "initial_simplex": None, "maxiter": 4000})
    assert z.width <= res.fun * (1 + 1e-9)
    assert z.width == pytest.approx(obj(x0), rel=1e-12)


# ----------------------------------------------------------------------------- batched fits
def test_sphere_batch_equals_single():
    rng = np.random.default_rng(12)
    P = np.stack([ref_sphere(25, C1 if b % 2 else C03, 90 if b % 3 == 0 else 360, rng, 0) for b in range(60)])
    P += rng.normal(0, 2e-7, P.shape)
    B = FB.fit_spheres_batch(P)
    assert B.converged.all()
    for b in range(len(P)):
        f = F.fit_sphere(P[b])
        assert np.max(np.abs(B.centres[b] - f.point)) < 1e-12
        assert abs(B.radii[b] - f.radius) < 1e-12
        np.testing.assert_allclose(B.residuals[b], f.residuals, atol=1e-12)
        np.testing.assert_allclose(B.covariance_residual[b], f.covariance_residual, rtol=1e-6,
                                   atol=1e-9 * np.abs(f.covariance_residual).max())
        assert B.form[b] == pytest.approx(f.form, abs=1e-12)


def test_circle_batch_equals_single():
    rng = np.random.default_rng(13)
    P = np.stack([ref_circle(8, C1 if b % 2 else C03, 90 if b % 3 == 0 else 360, rng, 0) for b in range(60)])
    P += rng.normal(0, 2e-7, P.shape)
    B = FB.fit_circles_batch(P)
    assert B.converged.all()
    for b in range(len(P)):
        f = F.fit_circle(P[b])
        assert np.max(np.abs(B.centres[b] - f.point)) < 1e-12
        assert abs(B.radii[b] - f.radius) < 1e-12
        assert angle_between(B.normals[b], f.direction, undirected=False) < 1e-12
        np.testing.assert_allclose(B.residuals_normal[b], f.residuals_normal, atol=1e-12)
        np.testing.assert_allclose(B.covariance_residual[b], f.covariance_residual, rtol=1e-6,
                                   atol=1e-9 * np.abs(f.covariance_residual).max())


def test_batch_input_checks():
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        FB.fit_spheres_batch(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="at least 4 points, got 3"):
        FB.fit_spheres_batch(np.zeros((2, 3, 3)))
    P = np.stack([ref_sphere(10, C03, 360, np.random.default_rng(0), 0)] * 3)
    P[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"non-finite.*\[1\]"):
        FB.fit_spheres_batch(P)
    Q = np.stack([ref_circle(8, C03, 360, np.random.default_rng(0), 0)] * 2)
    Q[1] = C03 + np.linspace(0, 1e-2, 8)[:, None] * D_TILT
    with pytest.raises(ValueError, match="collinear"):
        FB.fit_circles_batch(Q)
    with pytest.raises(ValueError, match="coplanar"):
        FB.fit_spheres_batch(Q[:1])


# ----------------------------------------------------------------------------- input checks, conventions
@pytest.mark.parametrize("fn,feature,need", [(F.fit_plane, "plane", 3), (F.fit_line, "line", 2),
                                             (F.fit_circle, "circle", 3), (F.fit_sphere, "sphere", 4),
                                             (F.fit_cylinder, "cylinder", 5), (F.fit_cone, "cone", 6),
                                             (F.fit_point, "point", 1)])
def test_too_few_points(fn, feature, need):
    P = np.random.default_rng(0).normal(size=(need - 1, 3))
    with pytest.raises(ValueError, match=rf"{feature} fit needs at least {need} points, got {need - 1}"):
        fn(P)


@pytest.mark.parametrize("fn", [F.fit_plane, F.fit_line, F.fit_circle, F.fit_sphere, F.fit_cylinder, F.fit_cone,
                                F.fit_point])
def test_bad_input(fn):
    P = np.random.default_rng(0).normal(size=(10, 3))
    P[4, 1] = np.inf
    with pytest.raises(ValueError, match=r"non-finite.*\[4\]"):
        fn(P)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        fn(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="point_cov"):
        fn(np.random.default_rng(1).normal(size=(10, 3)), point_cov=np.eye(2))


def test_degenerate_data():
    line = C03 + np.linspace(0, 0.01, 10)[:, None] * D_TILT
    with pytest.raises(ValueError, match="plane fit: the points are collinear"):
        F.fit_plane(line)
    with pytest.raises(ValueError, match="circle fit: the points are collinear"):
        F.fit_circle(line)
    with pytest.raises(ValueError, match="collinear"):
        F.fit_circle(line, plane=frame(D_TILT)[0])
    with pytest.raises(ValueError, match="line fit: all points coincide"):
        F.fit_line(np.tile(C03, (5, 1)))
    circle = ref_circle(12, C03, 360, np.random.default_rng(0), 0)
    with pytest.raises(ValueError, match="sphere fit: the points are coplanar"):
        F.fit_sphere(circle)
    with pytest.raises(ValueError, match="cylinder fit"):
        F.fit_cylinder(circle)  # a single ring does not determine the axis tilt
    with pytest.raises(ValueError, match="point_cov gives zero"):
        F.fit_sphere(ref_sphere(10, C03, 360, np.random.default_rng(0), 0), point_cov=np.zeros((3, 3)))


def test_sign_conventions():
    rng = np.random.default_rng(1)
    P, _ = ref_plane(20, C03, rng, 0)
    assert F.fit_plane(P, orient=-D_TILT).direction @ D_TILT < 0
    n = F.fit_plane(P).direction
    assert n[np.argmax(np.abs(n))] > 0  # default: largest component positive
    L = ref_line(10, C03, rng, 0)
    assert F.fit_line(L).direction @ (L[-1] - L[0]) > 0
    assert F.fit_line(L[::-1]).direction @ (L[-1] - L[0]) < 0
    assert F.fit_line(L, orient=L[0] - L[-1]).direction @ (L[-1] - L[0]) < 0
    P, _, _ = ref_cone(50, C03, 360, rng, 0)
    f = F.fit_cone(P)
    assert f.direction @ D_TILT > 0 and f.half_angle > 0  # towards increasing radius


def test_uncertainty_helpers_map_the_basis():
    rng = np.random.default_rng(2)
    P = ref_cylinder(50, C03, 360, rng, 0) + rng.normal(0, 1e-7, (50, 3))
    f = F.fit_cylinder(P)
    C = f.covariance
    e1, e2 = f.basis[0], f.basis[1]
    Cp = np.outer(e1, e1) * C[0, 0] + np.outer(e2, e2) * C[1, 1] + (np.outer(e1, e2) + np.outer(e2, e1)) * C[0, 1]
    np.testing.assert_allclose(f.position_covariance(), Cp, rtol=1e-12, atol=1e-30)
    u = f.uncertainties()
    assert u.direction == pytest.approx(np.sqrt(C[2, 2] + C[3, 3]))
    assert u.size == pytest.approx(np.sqrt(C[4, 4]))
    assert np.isnan(u.half_angle)
    # geometry(delta): a step in p1 moves the point along e1, a step in t1 tilts towards e1
    g = f.geometry(np.array([1e-6, 0, 1e-3, 0, 0]))
    np.testing.assert_allclose(g.point - f.point, 1e-6 * e1, atol=1e-18)
    assert g.direction @ e1 == pytest.approx(1e-3 / np.sqrt(1 + 1e-6), rel=1e-9)
    np.testing.assert_allclose(f.basis @ f.basis.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(f.basis) == pytest.approx(1.0)


def test_results_are_read_only():
    f = F.fit_sphere(ref_sphere(10, C03, 360, np.random.default_rng(0), 0))
    with pytest.raises(ValueError):
        f.point[0] = 0.0
    with pytest.raises(AttributeError):
        f.radius = 1.0


def test_benchmarks_keys():
    b = FB.benchmarks(batch=500, loop=20)
    for k in ("sphere25", "circle8"):
        assert b[f"{k}_batch_fits_per_s"] > 0 and b[f"{k}_scipy_loop_fits_per_s"] > 0
        assert b[f"{k}_speedup"] == pytest.approx(b[f"{k}_batch_fits_per_s"] / b[f"{k}_scipy_loop_fits_per_s"])
        assert b[f"{k}_max_centre_diff_vs_scipy_m"] < 1e-12
    assert all(isinstance(v, float) for v in b.values())


def test_point_covariance_symmetric_to_rounding_is_accepted_and_a_real_asymmetry_is_not():
    """An estimator's covariance is symmetric only to rounding of its diagonal (~1e-16 relative): an
    off-diagonal of 1e-27 m^2 against its mirror 0 once failed an elementwise check and lost the
    top plane of a 3-2-1 alignment. Relative to each matrix's size: accepted; a 1e-3 asymmetry is not."""
    rng = np.random.default_rng(4)
    P = np.c_[rng.uniform(-0.02, 0.02, (5, 2)), np.zeros(5)] + [0.0, 0.0, -0.34]
    S = np.repeat((np.eye(3) * 1e-12)[None], 5, axis=0)
    S_round = S.copy()
    S_round[:, 0, 2] = 1e-27  # the mirror S[:, 2, 0] stays 0
    f = F.fit_plane(P, orient=[0, 0, 1], point_cov=S_round)
    g = F.fit_plane(P, orient=[0, 0, 1], point_cov=S)
    assert np.allclose(f.point, g.point, atol=1e-15) and np.allclose(f.covariance, g.covariance, rtol=1e-9)
    S_bad = S.copy()
    S_bad[:, 0, 2] = 1e-15
    with pytest.raises(ValueError, match="symmetric"):
        F.fit_plane(P, orient=[0, 0, 1], point_cov=S_bad)
