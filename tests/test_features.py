"""Feature fitting and the ISO 10360-5 probing pattern (analysis/features.py)."""
import numpy as np
import pytest

from analysis import features as F

C = np.array([0.0022, 0.0001, -0.33])


def test_pattern_is_iso_10360_5():
    pts, n = F.iso10360_5_sphere_pattern(C, 0.0145)
    assert pts.shape == (25, 3) and n.shape == (25, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(pts - C, axis=1), 0.0145, atol=1e-15)
    polar = np.degrees(np.arccos(np.clip(n[:, 2], -1, 1)))
    groups = {0.0: 1, 22.5: 4, 45.0: 8, 67.5: 4, 90.0: 8}
    for angle, count in groups.items():
        assert np.sum(np.abs(polar - angle) < 1e-9) == count
    assert np.all(n[:, 2] >= -1e-12)  # upper hemisphere only: the TP8 cannot sense touches from below
    # consecutive rings rotated against each other by 22.5 deg in azimuth
    az = np.degrees(np.arctan2(n[:, 1], n[:, 0])) % 360
    assert np.isclose(az[1], 0.0) and np.isclose(az[5], 22.5) and np.isclose(az[13], 45.0)
    assert np.isclose(az[17], 67.5)


def test_fit_exact_points():
    pts, _ = F.iso10360_5_sphere_pattern(C, 0.0145)
    f = F.fit_sphere(pts)
    assert abs(f.radius - 0.0145) < 1e-13
    np.testing.assert_allclose(f.centre, C, atol=1e-13)
    assert f.form_error < 1e-12 and f.converged


def test_fit_is_geometric_not_algebraic():
    """On a partial sphere with noise the algebraic fit is biased; the geometric one is not."""
    rng = np.random.default_rng(3)
    pts, n = F.iso10360_5_sphere_pattern(C, 0.0145)
    pts = pts[:13]  # a cap (down to 45 deg): the algebraic fit is poorly conditioned here
    geo, alg = [], []
    for _ in range(300):
        q = pts + n[:13] * rng.normal(0, 2e-6, (13, 1))  # radial noise 2 um
        geo.append(F.fit_sphere(q).radius)
        alg.append(F.fit_sphere_algebraic(q)[1])
    geo, alg = np.array(geo) - 0.0145, np.array(alg) - 0.0145
    # residuals of the geometric fit are orthogonal distances: check directly
    q = pts + n[:13] * rng.normal(0, 2e-6, (13, 1))
    f = F.fit_sphere(q)
    np.testing.assert_allclose(f.residuals, np.linalg.norm(q - f.centre, axis=1) - f.radius, atol=1e-15)
    assert abs(geo.mean()) < 3 * geo.std() / np.sqrt(len(geo))  # unbiased within its standard error
    # and it is the least-squares minimum: perturbing the solution increases the cost
    cost = np.sum(f.residuals ** 2)
    for d in np.eye(3) * 1e-7:
        assert np.sum((np.linalg.norm(q - (f.centre + d), axis=1) - f.radius) ** 2) > cost


def test_fit_uncertainty_matches_scatter():
    rng = np.random.default_rng(5)
    pts, n = F.iso10360_5_sphere_pattern(C, 0.0145)
    radii, sig = [], []
    for _ in range(200):
        q = pts + n * rng.normal(0, 1e-6, (25, 1))
        f = F.fit_sphere(q)
        radii.append(f.radius)
        sig.append(f.sigma_radius)
    assert 0.7 < np.std(radii) / np.mean(sig) < 1.3


def test_form_error_is_range_of_radial_residuals():
    pts, n = F.iso10360_5_sphere_pattern(C, 0.0145)
    q = pts.copy()
    q[7] += 3e-6 * n[7]  # one point 3 um outside
    f = F.fit_sphere(q)
    assert np.isclose(f.form_error, f.residuals.max() - f.residuals.min())
    assert 2.5e-6 < f.form_error < 3.1e-6


def test_probe_radius_compensation():
    pts, _ = F.iso10360_5_sphere_pattern(C, 0.0125 + 0.002)  # ball centres on R + r_ball
    f = F.compensate_probe_radius(F.fit_sphere(pts), 0.002)
    assert abs(f.radius - 0.0125) < 1e-12
    assert f.probe_radius_compensation == 0.002
    inside = F.compensate_probe_radius(F.fit_sphere(pts), 0.002, outside=False)
    assert abs(inside.radius - 0.0165) < 1e-12
    d = f.as_dict()
    assert d["radius_mm"] == pytest.approx(12.5) and "form_error_um" in d


@pytest.mark.parametrize("bad", [np.zeros((3, 3)), np.zeros((5, 2)), np.full((5, 3), np.nan)])
def test_fit_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        F.fit_sphere(bad)
