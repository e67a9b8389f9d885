"""Kinematics throughput: batched FK/IK vs a per-point fsolve loop (the thesis's way)."""
import time

import numpy as np
from scipy.optimize import fsolve

from analysis import kinematics as K
from analysis.machine import Machine


def _best_of(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _fsolve_ik_point(machine: Machine, tip, z0):
    """Reference IK for one point: fsolve on 9 unknowns (z, R as rotation vector, legs)."""
    G, H, U = machine.G, machine.H, machine.beam_directions_body()
    from scipy.spatial.transform import Rotation

    def f(v):
        z, rv, l = v[:3], v[3:6], v[6:]
        R = Rotation.from_rotvec(rv).as_matrix() @ K._reference_orientation(machine)
        res = (G + z[:, None] * H) - (tip[None] + l[:, None] * (U @ R.T))
        return res.ravel()

    v0 = np.concatenate([z0, np.zeros(3), np.full(3, 0.407)])
    return fsolve(f, v0, xtol=1e-13)[:3]


def _fsolve_fk_point(machine: Machine, z):
    """Reference FK for one point: fsolve on the legs, then trilateration."""
    P = K.pivot_points(machine, z[None])[0]
    c = machine.cos_beta
    D2 = [np.sum((P[i] - P[j]) ** 2) for i, j in K.PAIRS]

    def f(l):
        return [l[i] ** 2 + l[j] ** 2 - 2 * l[i] * l[j] * c[p] - D2[p] for p, (i, j) in enumerate(K.PAIRS)]

    l = fsolve(f, np.full(3, 0.407), xtol=1e-13)
    return K.trilaterate(P[None], l[None])[0][0]


def benchmarks(machine: Machine, n: int = 100_000, n_ref: int = 300, seed: int = 0) -> dict:
    """Measured points/s of batched FK and IK over the work envelope, and the reference loop."""
    rng = np.random.default_rng(seed)
    c = np.asarray(machine.envelope_centre)
    tips = c + rng.uniform(-0.5, 0.5, (n, 3)) * machine.envelope_size
    z = K.inverse(machine, tips).z
    t_fk = _best_of(lambda: K.forward(machine, z))
    t_ik = _best_of(lambda: K.inverse(machine, tips))
    t0 = time.perf_counter()
    for k in range(n_ref):
        _fsolve_fk_point(machine, z[k])
    t_fk_ref = (time.perf_counter() - t0) / n_ref
    t0 = time.perf_counter()
    for k in range(n_ref):
        _fsolve_ik_point(machine, tips[k], z[k] * 0)
    t_ik_ref = (time.perf_counter() - t0) / n_ref
    fk_rate, ik_rate = n / t_fk, n / t_ik
    return {
        "fk_points_per_s": fk_rate,
        "ik_points_per_s": ik_rate,
        "fk_fsolve_loop_points_per_s": 1 / t_fk_ref,
        "ik_fsolve_loop_points_per_s": 1 / t_ik_ref,
        "fk_speedup_vs_loop": fk_rate * t_fk_ref,
        "ik_speedup_vs_loop": ik_rate * t_ik_ref,
        "batch": n,
        "target_fk_points_per_s": 1e6,
        "target_ik_points_per_s": 1e5,
    }
