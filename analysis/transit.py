"""Planning where the tip goes: IK verdicts and safe transits around workpieces (SI units).

``plan_tips`` solves the inverse kinematics of N tips at once and gives each a
``Plan`` with a reachability verdict (the reason names the violated limit and
value; it never raises). ``arc_path`` and ``safe_waypoints`` make the transit
between probing points: waypoints around a keep-out zone, subdivided until the
tip path the stages really take (one stage at a time, or all together) keeps
its clearance. The keep-out zone is a sphere (``centre``, ``keep_out``) or, more
generally, any ``clearance(pose) -> (N,) distances`` function that must stay
>= 0 (``analysis.workpieces.probe_clearance``: the stylus's distance to the
nearest workpiece less the margin).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from analysis import kinematics as K
from analysis.machine import Machine


@dataclass
class Plan:
    target: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # tip [m]
    z: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # stage targets [m]
    reachable: bool = False
    reason: str = "no target"
    legs: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # predicted legs [m]
    laser: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # predicted readings [m]

    def matches(self, target, tol: float = 1e-12) -> bool:
        t = np.asarray(target, dtype=float)
        return bool(np.all(np.isfinite(self.target)) and np.max(np.abs(self.target - t)) <= tol)


def _fmt_mm(p) -> str:
    return "(" + ", ".join(f"{v * 1e3:.4f}" for v in p) + ") mm"


def plan_tips(machine: Machine, tips) -> list[Plan]:
    """Batched planning of N tips (one vectorised IK solve); never raises on a bad target."""
    T = np.atleast_2d(np.asarray(tips, dtype=float))
    out = []
    finite = np.all(np.isfinite(T), axis=1)
    if not finite.any():
        return [Plan(target=t.copy(), reason=f"target {t} is not finite") for t in T]
    pose = K.inverse(machine, np.where(finite[:, None], T, 0.0))
    reach = K.reachability(machine, pose)
    for i, t in enumerate(T):
        if not finite[i]:
            out.append(Plan(target=t.copy(), reason=f"target {t} is not finite"))
        elif reach.reachable[i]:
            out.append(Plan(target=t.copy(), z=pose.z[i].copy(), reachable=True, reason="",
                            legs=pose.legs[i].copy(), laser=pose.laser[i].copy()))
        else:
            out.append(Plan(target=t.copy(), reachable=False,
                            reason=f"target {_fmt_mm(t)} unreachable: {reach.reason[i]}"))
    return out


def plan_tip(machine: Machine, tip) -> Plan:
    return plan_tips(machine, tip)[0]


# --------------------------------------------------------------------------
# Transit paths around a keep-out zone
# --------------------------------------------------------------------------
def arc_path(centre, p_from, p_to, step: float, clearance: float = 0.0) -> np.ndarray:
    """Waypoints from p_from to p_to around a sphere centred at ``centre``.

    Along the great circle through both points (antipodal ends go over the
    pole, +z), at a radius that blends the two end radii and bulges outwards by
    ``clearance`` in the middle (sin profile), in steps of at most ``step``.
    Returns (K, 3) without p_from, ending with p_to.
    """
    c = np.asarray(centre, float)
    a, b = np.asarray(p_from, float) - c, np.asarray(p_to, float) - c
    ra, rb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    ua, ub = a / ra, b / rb
    ang = float(np.arccos(np.clip(ua @ ub, -1.0, 1.0)))
    if ang < 1e-9:
        return np.array([np.asarray(p_to, float)])
    axis = np.cross(ua, ub)
    if np.linalg.norm(axis) < 1e-9:  # antipodal: rotate through the pole
        axis = np.cross(ua, [0.0, 0.0, 1.0])
        if np.linalg.norm(axis) < 1e-9:
            axis = np.array([1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    length = ang * max(ra, rb) + abs(rb - ra)
    n = max(1, int(np.ceil(length / step)))
    pts = []
    for k in range(1, n + 1):
        f = k / n
        th = ang * f
        u = ua * np.cos(th) + np.cross(axis, ua) * np.sin(th) + axis * (axis @ ua) * (1 - np.cos(th))
        r = ra + (rb - ra) * f + clearance * np.sin(np.pi * f)
        pts.append(c + r * u)
    pts[-1] = np.asarray(p_to, float)
    return np.array(pts)


def _trapezoid(t, d, v, a):
    """Distance covered at times t by a rest-to-rest move of length d >= 0 (limits v, a)."""
    t = np.asarray(t, float)
    if d <= 0:
        return np.zeros_like(t)
    if d >= v * v / a:
        ta, T = v / a, d / v + v / a
        s = np.where(t < ta, 0.5 * a * t * t, np.where(t < T - ta, 0.5 * a * ta * ta + v * (t - ta),
                                                       d - 0.5 * a * np.maximum(T - t, 0) ** 2))
    else:
        ta = np.sqrt(d / a)
        T = 2 * ta
        s = np.where(t < ta, 0.5 * a * t * t, d - 0.5 * a * np.maximum(T - t, 0) ** 2)
    return np.clip(s, 0, d)


def _move_samples(z0, z1, strategy: str, speed: float = 4e-3, accel: float = 0.05, n: int = 12) -> np.ndarray:
    """Stage heights visited by a move z0 -> z1, sampled (M, 3).

    sequential: stage a, then b, then c, each alone; coordinated: all three
    start together, each with its own rest-to-rest trapezoid (same speed and
    acceleration limits), so the short moves finish first.
    """
    z0, z1 = np.asarray(z0, float), np.asarray(z1, float)
    out = []
    if strategy == "sequential":
        z = z0.copy()
        for k in range(3):
            for f in np.linspace(0, 1, n // 3 + 1)[1:]:
                zz = z.copy()
                zz[k] = z0[k] + f * (z1[k] - z0[k])
                out.append(zz)
            z[k] = z1[k]
        return np.array(out)
    d = z1 - z0
    dur = [(abs(x) / speed + speed / accel) if abs(x) >= speed * speed / accel else 2 * np.sqrt(abs(x) / accel)
           for x in d]
    T = max(dur)
    ts = np.linspace(0, T, n + 1)[1:]
    prof = np.stack([np.sign(d[k]) * _trapezoid(ts, abs(d[k]), speed, accel) for k in range(3)], axis=1)
    return z0[None] + prof


def safe_waypoints(machine: Machine, start_z, waypoints, centre, keep_out: float, strategy: str,
                   max_depth: int = 6, clearance=None, first_failure: bool = False):
    """Subdivide waypoint moves until every sampled tip stays ``keep_out`` from ``centre``.

    With ``clearance`` (a function of the sampled ``kinematics.Pose`` -> (N,) distances
    [m]) the test is ``clearance(pose) >= 0`` instead, and the reported distance is the
    smallest clearance; ``centre`` is still the point subdivided midpoints are pushed
    away from.

    ``start_z``: stage heights at the start. Returns (waypoints (K', 3), min distance
    found [m], reason: "" or why a segment could not be made safe / reached).
    Straight lines in tip space between waypoints; each move is checked with
    the stage motion the controller will make (``_move_samples``). ``first_failure``: return at the
    first move still unsafe at ``max_depth`` (the path is then unsafe whatever follows; its distance
    is that move's, not the smallest of all), instead of subdividing every later move too.
    """
    c = np.asarray(centre, float)
    wps = [np.asarray(w, float) for w in waypoints]
    plans = plan_tips(machine, np.array(wps))
    for p in plans:
        if not p.reachable:
            return np.array(wps), float("nan"), p.reason
    out, zs = [], np.asarray(start_z, float)
    prev_tip = K.forward(machine, zs[None]).tip[0]
    min_d = np.inf
    stack = [(w, p.z, 0) for w, p in zip(wps, plans)][::-1]
    while stack:
        w, zw, depth = stack.pop()
        samples = _move_samples(zs, zw, strategy, machine.stage.max_speed, machine.stage.max_acceleration)
        fk = K.forward(machine, samples)
        if clearance is None:
            d = np.linalg.norm(fk.tip - c[None], axis=1)
            limit = keep_out
        else:
            d = np.asarray(clearance(fk), float)
            limit = 0.0
        dmin = float(d.min()) if fk.converged.all() else -np.inf
        if dmin < limit and depth < max_depth:
            mid = 0.5 * (prev_tip + w)
            # keep the midpoint on the outside of the keep-out sphere
            r = np.linalg.norm(mid - c)
            rw = max(np.linalg.norm(prev_tip - c), np.linalg.norm(w - c))
            if r < rw:
                mid = c + (mid - c) * (rw / r) if r > 0 else mid
            pm = plan_tip(machine, mid)
            if not pm.reachable:
                return np.array(out + [w]), dmin, pm.reason
            stack.append((w, zw, depth + 1))
            stack.append((mid, pm.z, depth + 1))
            continue
        min_d = min(min_d, dmin)
        out.append(w)
        if first_failure and dmin < limit:
            return np.array(out), float(min_d), ""
        zs = zw
        prev_tip = w
    return np.array(out), float(min_d), ""


def plan_transit(machine: Machine, job, scene, z, here, pre, start=None, near=None) -> np.ndarray:
    """Waypoints from ``here`` (stage heights ``z``) to ``pre`` (then ``start``, if given) [m].

    The first safe one of: an arc around the workpiece of ``scene`` nearest to
    ``near`` (default ``pre``) bulging outwards, the same bulging inwards (bores),
    the straight line, up-over-down through the height above every workpiece;
    each subdivided until the stage motion (``job.transit_moves``; the last leg
    ``job.controller``'s) keeps every workpiece at least min(approach, retract) / 2
    from the stylus, ball and shank (``analysis.workpieces.probe_clearance``).
    ``job`` is a ``systems.job_spec.JobSpec`` (or anything with its fields).
    A ValueError names why a target cannot be reached safely.
    """
    from analysis import workpieces as W

    margin = 0.5 * min(job.approach_distance, job.retract_distance)
    rb, L = float(machine.probe.stylus_ball_radius), float(machine.probe.stylus_length)
    scene = tuple(scene)

    def clearance(pose):
        return W.probe_clearance(scene, pose.tip, pose.R[:, :, 2], rb, L, margin)

    near = pre if near is None else near
    wp = W.nearest_workpiece(scene, near)
    centre = W.bounding_centre(wp) if wp is not None else np.asarray(near, float) + [0.0, 0.0, 0.1]
    here, pre = np.asarray(here, float), np.asarray(pre, float)
    # Candidate paths, tried in turn: an arc around the workpiece bulging outwards (round
    # the outside of a sphere or boss) or inwards (inside a bore), the straight line,
    # and up-over-down through the height above every workpiece.
    top = max((float(W.top_height(w)) for w in scene), default=max(here[2], pre[2]))
    z_safe = top + rb + margin + job.transit_clearance

    def candidates(here):
        zs = max(z_safe, here[2], pre[2])
        up = [p for p in (np.r_[here[:2], zs], np.r_[pre[:2], zs]) if np.linalg.norm(p - here) > 1e-9] + [pre]
        return [(centre, arc_path(centre, here, pre, job.transit_step, job.transit_clearance)),
                (centre, arc_path(centre, here, pre, job.transit_step, -job.transit_clearance)),
                (centre, np.array([pre])),
                (np.r_[0.5 * (here[:2] + pre[:2]), top - 1.0], np.array(up))]

    # A start closer than the margin (a resumed run, a Stop next to the surface) first backs
    # straight away from the nearest surface, as a retract would, to the margin plus the
    # arc's clearance; the transit is planned (and checked) from there.
    lead = []
    if scene:
        fk = K.forward(machine, np.asarray(z, float)[None])
        gap = float(clearance(fk)[0])
        if gap < 0.0:
            eps = 1e-6
            w0 = W.nearest_workpiece(scene, here)
            d0 = W.surface_distance(w0, here)[0]
            grad = np.array([(W.surface_distance(w0, here + eps * e)[0] - d0) / eps for e in np.eye(3)])
            n = grad / np.linalg.norm(grad) if np.linalg.norm(grad) > 0 else np.array([0.0, 0.0, 1.0])
            away = here + (job.transit_clearance - gap) * n
            plan = plan_tips(machine, away[None])[0]
            if not plan.reachable:
                raise ValueError(f"the stylus is {(-gap) * 1e3:.3f} mm inside its keep-out margin and cannot back "
                                 f"away: {plan.reason}")
            lead, here, z = [away], away, plan.z
    reasons = []
    for c, path in candidates(here):
        wps, dmin, why = safe_waypoints(machine, z, path, c, 0.0, job.transit_moves, clearance=clearance,
                                        first_failure=True)
        if not why and start is not None:
            zpre = K.inverse(machine, wps[-1][None]).z[0]
            last, dmin2, why = safe_waypoints(machine, zpre, [start], c, 0.0, job.controller, clearance=clearance,
                                              first_failure=True)
            wps, dmin = np.vstack([wps, last]), min(dmin, dmin2)
        if why:
            reasons.append(why)
            continue
        if not scene or dmin >= 0.0:
            return np.vstack(lead + [wps]) if lead else wps
        reasons.append(f"the stylus would come at least {(margin - dmin) * 1e3:.3f} mm closer than its keep-out margin "
                       f"({margin * 1e3:.3f} mm) to a workpiece")
    goal = pre * 1e3
    raise ValueError(f"no safe path to ({goal[0]:.4f}, {goal[1]:.4f}, {goal[2]:.4f}) mm: " + "; ".join(reasons))


def move_clearance(machine: Machine, z0, z1, scene, margin: float = 0.0, strategy: str = "coordinated") -> float:
    """Smallest gap [m] between the stylus (ball and shank) and ``scene``, less ``margin``, along the
    stage motion from heights ``z0`` to ``z1`` (sampled as the stages move: ``strategy``); inf
    without workpieces, -inf where the kinematics has no assembly."""
    from analysis import workpieces as W

    samples = np.vstack([np.asarray(z0, float)[None],
                         _move_samples(z0, z1, strategy, machine.stage.max_speed, machine.stage.max_acceleration,
                                       n=48)])
    fk = K.forward(machine, samples)
    if not fk.converged.all():
        return -np.inf
    gap = W.probe_clearance(tuple(scene), fk.tip, fk.R[:, :, 2], float(machine.probe.stylus_ball_radius),
                            float(machine.probe.stylus_length), margin)
    return float(np.min(gap))
