"""Reachable workspace, work-envelope fit, tilt and conditioning maps (SI units).

The workspace is sampled on a regular grid of tip positions: every grid point
runs the batched inverse kinematics and is checked against every limit
(stage travel, leg length, laser range, joint swing, existence of an assembly).
The largest axis-aligned cube is found on that grid with a 3-D summed-area
table (exact for the sampled set; its edge is known to within one grid step),
and then confirmed by a dense check of its faces and interior.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis import kinematics as K
from analysis.machine import Machine


@dataclass
class WorkspaceGrid:
    axes: tuple  # (xs, ys, zs) 1-D arrays [m]
    reachable: np.ndarray  # (nx, ny, nz) bool
    violated: dict  # limit -> (nx, ny, nz) bool
    tilt: np.ndarray  # (nx, ny, nz) [rad], nan where not reachable
    leg_gain: np.ndarray  # tip motion per leg error at measured pivots (trilateration), max singular value [m/m]
    leg_gain_sequential: np.ndarray = None  # the same with pivot heights from the law of cosines (stage a fixed)


def _bounds(machine: Machine):
    """A box surely containing the workspace: tip z from legs, xy from the pivots."""
    G = machine.G
    r = np.max(np.linalg.norm(G[:, :2], axis=1))
    zlo = machine.stage.z_min - machine.leg_max
    zhi = machine.stage.z_max - 0.3 * machine.leg_min
    return (-r, r), (-r, r), (zlo, zhi)


def sample(machine: Machine, step: float = 0.005, bounds=None, chunk: int = 200_000) -> WorkspaceGrid:
    """Sample the reachable workspace on a grid with spacing ``step`` [m]."""
    if bounds is None:
        bounds = _bounds(machine)
    axes = tuple(np.arange(lo, hi + step / 2, step) for lo, hi in bounds)
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    n = pts.shape[0]
    reach = np.zeros(n, bool)
    tilt = np.full(n, np.nan)
    gain = np.full(n, np.nan)
    gain_seq = np.full(n, np.nan)
    violated = {k: np.zeros(n, bool) for k in K.LIMITS}
    for s in range(0, n, chunk):
        sl = slice(s, min(n, s + chunk))
        pose = K.inverse(machine, pts[sl])
        r = K.reachability(machine, pose)
        reach[sl] = r.reachable
        for k in K.LIMITS:
            violated[k][sl] = r.violated[k]
        ok = r.reachable
        t = np.where(ok, pose.tilt, np.nan)
        tilt[sl] = t
        S = K.tip_sensitivity_to_legs(pose)
        with np.errstate(invalid="ignore"):
            sv = np.linalg.svd(np.where(ok[:, None, None], S, 0.0), compute_uv=False)[:, 0]
        gain[sl] = np.where(ok, sv, np.nan)
        Sq = K.tip_sensitivity_sequential(machine, pose, 0)
        with np.errstate(invalid="ignore"):
            Sq = np.where(ok[:, None, None] & np.isfinite(Sq).all(axis=(1, 2))[:, None, None], Sq, 0.0)
            sv = np.linalg.svd(Sq, compute_uv=False)[:, 0]
        gain_seq[sl] = np.where(ok, sv, np.nan)
    shape = X.shape
    return WorkspaceGrid(axes=axes, reachable=reach.reshape(shape),
                         violated={k: v.reshape(shape) for k, v in violated.items()},
                         tilt=tilt.reshape(shape), leg_gain=gain.reshape(shape),
                         leg_gain_sequential=gain_seq.reshape(shape))


def _cube_sums(mask: np.ndarray, k: int) -> np.ndarray:
    """Number of True cells in every k x k x k window (summed-area table)."""
    S = np.zeros(tuple(s + 1 for s in mask.shape), dtype=np.int64)
    S[1:, 1:, 1:] = mask.astype(np.int64).cumsum(0).cumsum(1).cumsum(2)
    a = S[k:, k:, k:] - S[:-k, k:, k:] - S[k:, :-k, k:] - S[k:, k:, :-k]
    a = a + S[:-k, :-k, k:] + S[:-k, k:, :-k] + S[k:, :-k, :-k] - S[:-k, :-k, :-k]
    return a


def largest_cube(grid: WorkspaceGrid):
    """Largest axis-aligned cube of grid points all reachable.

    Returns (edge [m], centre (3,) [m]); the centre is the window of maximal
    margin among those of maximal size (the one nearest the grid's middle).
    """
    mask = grid.reachable
    step = grid.axes[0][1] - grid.axes[0][0]
    lo, hi = 1, min(mask.shape)
    best = None
    while lo <= hi:  # binary search on the number of points per edge
        k = (lo + hi) // 2
        full = _cube_sums(mask, k) == k**3
        if full.any():
            best = (k, full)
            lo = k + 1
        else:
            hi = k - 1
    if best is None:
        return 0.0, np.full(3, np.nan)
    k, full = best
    idx = np.argwhere(full)
    mid = np.array(full.shape) / 2
    i = idx[np.argmin(np.linalg.norm(idx - mid, axis=1))]
    centre = np.array([grid.axes[d][i[d]] for d in range(3)]) + (k - 1) * step / 2
    return (k - 1) * step, centre


def cube_points(centre, edge: float, n: int = 11) -> np.ndarray:
    """A lattice of n^3 points filling the cube (faces included) [m]."""
    t = np.linspace(-edge / 2, edge / 2, n)
    X, Y, Z = np.meshgrid(t, t, t, indexing="ij")
    return np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]) + np.asarray(centre)[None]


def check_envelope(machine: Machine, centre=None, edge=None, n: int = 21):
    """Check that the work-envelope cube is reachable everywhere (dense lattice).

    Returns a dict: fits, the fraction reachable, the first reasons where not,
    the maximum tilt [rad] and the maximum leg-error gain inside the cube.
    """
    centre = np.asarray(machine.envelope_centre if centre is None else centre, float)
    edge = machine.envelope_size if edge is None else edge
    pts = cube_points(centre, edge, n)
    pose = K.inverse(machine, pts)
    r = K.reachability(machine, pose)
    S = K.tip_sensitivity_to_legs(pose)
    gain = np.linalg.svd(S[r.reachable], compute_uv=False)[:, 0] if r.reachable.any() else np.array([np.nan])
    reasons = sorted(set(str(s).split(":")[0] for s in r.reason[~r.reachable]))
    return {
        "centre_m": centre.tolist(),
        "edge_m": float(edge),
        "fits": bool(r.reachable.all()),
        "fraction_reachable": float(r.reachable.mean()),
        "violated_limits": reasons,
        "max_tilt_rad": float(np.nanmax(np.where(r.reachable, pose.tilt, np.nan))) if r.reachable.any() else float("nan"),
        "max_leg_gain": float(np.max(gain)),
        "stage_range_m": [pose.z[r.reachable].min(axis=0).tolist(), pose.z[r.reachable].max(axis=0).tolist()]
        if r.reachable.any() else None,
        "leg_range_m": [pose.legs[r.reachable].min(axis=0).tolist(), pose.legs[r.reachable].max(axis=0).tolist()]
        if r.reachable.any() else None,
    }


def envelope_centres(grid: WorkspaceGrid, edge: float) -> np.ndarray:
    """All grid centres at which a cube of ``edge`` [m] fits (M, 3) [m]."""
    step = grid.axes[0][1] - grid.axes[0][0]
    k = int(round(edge / step)) + 1
    if k > min(grid.reachable.shape):
        return np.zeros((0, 3))
    full = _cube_sums(grid.reachable, k) == k**3
    idx = np.argwhere(full)
    return np.column_stack([grid.axes[d][idx[:, d]] for d in range(3)]) + (k - 1) * step / 2
