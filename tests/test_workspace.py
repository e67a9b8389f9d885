"""Workspace: envelope fit, largest cube, summed-area windows."""
import numpy as np
import pytest

from analysis import workspace as W
from analysis.machine import load_machine

PROTO = load_machine("thesis_prototype")


def test_window_sums_match_brute_force():
    rng = np.random.default_rng(0)
    mask = rng.random((9, 8, 7)) < 0.8
    k = 3
    fast = W._cube_sums(mask, k)
    for i, j, l in [(0, 0, 0), (2, 3, 4), (6, 5, 4)]:
        assert fast[i, j, l] == mask[i:i + k, j:j + k, l:l + k].sum()


def test_largest_cube_of_a_known_block():
    grid = W.WorkspaceGrid(axes=tuple(np.arange(20) * 0.01 for _ in range(3)),
                           reachable=np.zeros((20, 20, 20), bool), violated={}, tilt=None, leg_gain=None)
    grid.reachable[2:9, 3:12, 5:15] = True  # 7 x 9 x 10 points: largest cube 7 points = 60 mm
    edge, centre = W.largest_cube(grid)
    assert edge == pytest.approx(0.06)
    assert 0.02 <= centre[0] - 0.03 <= 0.02 + 1e-12


def test_thesis_envelope_fits_the_prototype_workspace():
    env = W.check_envelope(PROTO)
    assert env["fits"], env
    # Thesis Ch. 3.5.2: the orientation changes by no more than about 14 deg.
    assert 10 < np.degrees(env["max_tilt_rad"]) < 15
    # Worst tip motion per leg error in the envelope: the tetrahedron's constant 1/sigma_min(U)
    # (closed form from the beam directions alone; see test_kinematics).
    expected = 1 / np.linalg.svd(PROTO.beam_directions_body(), compute_uv=False).min()
    assert env["max_leg_gain"] == pytest.approx(expected, rel=1e-9)


def test_grid_largest_cube_contains_the_envelope_size():
    grid = W.sample(PROTO, step=0.02)
    edge, centre = W.largest_cube(grid)
    assert edge >= 0.1 - 0.02
    # and the dense check confirms the cube found on the grid
    assert W.check_envelope(PROTO, centre=centre, edge=edge)["fits"]


def test_a_cube_far_too_large_does_not_fit():
    env = W.check_envelope(PROTO, edge=0.3)
    assert not env["fits"] and env["violated_limits"]
