"""Checks before a machine moves: the stages homed (or a safe homing order), the lasers consistent.

Pure functions on the machine description (``analysis``), used by the measurement job on
hardware (``diagrams/hardware_job.py``), ``microcmm measure --home`` and ``microcmm hw``:

``check_consistency(machine, z, laser, weights)``
    The six readings (three stage heights, three laser distances) of a rigid tetrahedron
    satisfy three conditions (``analysis.estimators``, the fused estimator). Its chi-square
    (3 degrees of freedom) measures how far the readings are from any pose of the machine,
    in units of their stated uncertainties. Above ``CHI2_REFUSE`` the setup is refused;
    the reason names what fits better: the lasers read the same value (one URL given for
    several lasers), or a permutation of the laser channels that is consistent (laser
    cables swapped). ``CHI2_REFUSE`` is ``4 x CHI2_3_95`` (about 31; p < 1e-6 under the
    stated uncertainties) so that a correct setup with its systematic errors (lead-screw
    scale, laser linearity, both inside the weights as uniform terms) is not refused, while
    a cable swap at the reference pose gives a chi-square of several thousand (the legs
    differ by millimetres; the lasers' uncertainty is about 0.2 mm).

``heights_from_legs(machine, legs)``
    Unhomed stages report no usable height (a T-series stage reports its maximum range at
    power-up). The legs alone fix the pose up to the three rigid-body conditions: every
    stage-height triple on a grid over the travel whose legs match the lasers within a
    tolerance (3 x half the grid step x the largest |dl_i/dz_k|, plus 3 u of the lasers)
    is a candidate pose. The set is conservative: it holds every pose the readings allow (near the level pose
    the legs barely depend on the heights, so the set is large there).

``plan_homing(machine, candidates, workpieces)``
    Homing drives a stage to its home sensor (z_min) at constant speed; one stage at a
    time moves the tip sideways and down. Candidate orders: the six sequences of one stage
    at a time, and all three together. An order is safe when, from every candidate pose,
    every sampled pose along its stage motion assembles, keeps every limit of
    ``analysis.kinematics.reachability`` other than the stage travel it ends on (legs,
    lasers' range, tilt), and keeps the stylus (ball and shank) ``margin`` clear of the
    scenario's workpieces (``analysis.workpieces.probe_clearance`` along the sampled motion). The candidate poses are
    those the lasers allow with the probe seated (``start_poses``: no stylus inside a part).
    An order safe from every candidate is proven; otherwise the order safe from the most
    candidates is taken and the plan says it is not proven (``HomingPlan.checked``: per
    order, from how many poses it is safe and what fails where). Homing itself watches the
    probe (``execute_homing``): a trigger stops every stage. With the default sphere job
    at the reference pose the lasers leave poses near the part possible (the legs barely
    depend on the heights near the level pose), so no order is proven there: homing is
    done in the best order and the checks are reported.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from analysis import estimators as E
from analysis import kinematics as K
from analysis.statistics import CHI2_3_95

CHI2_REFUSE = 4.0 * CHI2_3_95
DLDZ_MAX = 0.8  # bound of |dl_i/dz_k| over the travel (0.79 for thesis_prototype, 0.76 for recommended)
LEGS = "abc"


# --------------------------------------------------------------------------------------
# Laser / stage consistency
# --------------------------------------------------------------------------------------


@dataclass
class Consistency:
    ok: bool
    chi2: float
    threshold: float
    reason: str = ""
    permutation_chi2: dict = field(default_factory=dict)  # "abc"-order of the channels -> chi2


def _chi2(machine, z, r, weights) -> float:
    est = E.fused(machine, np.asarray(z, float)[None], np.asarray(r, float)[None], weights)
    c = float(est.chi2[0]) if est.chi2 is not None else math.nan
    return c if est.ok[0] and math.isfinite(c) else math.inf


def check_consistency(machine, z, laser, weights: E.FusedWeights, threshold: float = CHI2_REFUSE) -> Consistency:
    """Are the stage heights ``z`` (3, m) and laser readings ``laser`` (3, m from the start of
    the range) one pose of the machine? See the module docstring."""
    z = np.asarray(z, float)
    r = np.asarray(laser, float)
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(r))):
        bad = [f"stage {LEGS[i]}" for i in range(3) if not math.isfinite(z[i])] + \
              [f"laser {LEGS[i]}" for i in range(3) if not math.isfinite(r[i])]
        return Consistency(False, math.inf, threshold, f"no reading from {', '.join(bad)}")
    chi2 = _chi2(machine, z, r, weights)
    perms = {}
    for p in itertools.permutations(range(3)):
        perms["".join(LEGS[i] for i in p)] = chi2 if p == (0, 1, 2) else _chi2(machine, z, r[list(p)], weights)
    if chi2 <= threshold:
        return Consistency(True, chi2, threshold, "", perms)
    sig = np.sqrt(np.asarray(weights.leg, float) ** 2 * np.ones(3))
    spread = float(np.max(r) - np.min(r))
    reading = ", ".join(f"{LEGS[i]} {r[i] * 1e3:.3f}" for i in range(3))
    heights = ", ".join(f"{LEGS[i]} {z[i] * 1e3:.3f}" for i in range(3))
    head = (f"the laser readings ({reading} mm) do not fit the stage heights ({heights} mm) and the machine's "
            f"kinematics: chi-square {chi2:.1f} > {threshold:.1f} (3 dof)")
    if spread < 3.0 * float(np.max(sig)):
        return Consistency(False, chi2, threshold, head + "; the lasers read the same value: one laser URL given "
                           "for several lasers?", perms)
    best = min((c, k) for k, c in perms.items() if k != "abc")
    if best[0] <= threshold:
        pairs = [f"{LEGS[i]}<-{best[1][i]}" for i in range(3) if best[1][i] != LEGS[i]]
        return Consistency(False, chi2, threshold, head + f"; they fit with the laser channels read as "
                           f"{', '.join(pairs)} (chi-square {best[0]:.1f}): laser cables or URLs swapped?", perms)
    return Consistency(False, chi2, threshold, head + "; no permutation of the laser channels fits either "
                       "(wrong machine preset, a laser misaligned or a stage slipped?)", perms)


# --------------------------------------------------------------------------------------
# Unhomed stages: the poses the lasers allow, and a safe homing order
# --------------------------------------------------------------------------------------


def heights_from_legs(machine, legs, u_leg: float = 0.2e-3, step: float = 4e-3, limit: int = 120) -> np.ndarray:
    """Stage-height triples (M, 3) [m] on a grid over the travel whose legs match ``legs``
    (3, m) within 3 x step/2 x max |dl_i/dz_k| + 3 ``u_leg`` (see the module docstring); at
    most ``limit`` of them, spread over the set (the nearest first)."""
    st = machine.stage
    legs = np.asarray(legs, float)
    g = np.arange(st.z_min, st.z_max + 1e-12, step)
    Z = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    out, dist = [], []
    for chunk in np.array_split(Z, max(1, len(Z) // 100000)):
        fk = K.forward(machine, chunk)
        d = np.max(np.abs(fk.legs - legs[None]), axis=1)
        d[~fk.converged] = np.inf
        out.append(chunk)
        dist.append(d)
    Z, d = np.concatenate(out), np.concatenate(dist)
    # max |dl_i/dz_k| over the travel: 0.79 (thesis_prototype), 0.76 (recommended), on a 21^3 grid
    tol = 0.5 * step * 3.0 * DLDZ_MAX + 3.0 * u_leg  # |dl_i| <= sum_k |dl_i/dz_k| step/2 within a cell
    keep = np.flatnonzero(d <= tol)
    if len(keep) > limit:
        keep = keep[np.argsort(d[keep])]
        keep = np.concatenate([keep[:limit // 2], keep[limit // 2:][np.linspace(0, len(keep) - limit // 2 - 1,
                                                                                 limit - limit // 2).astype(int)]])
    return Z[keep]


@dataclass
class HomingPlan:
    order: tuple | None  # e.g. (("a",), ("b",), ("c",)) or (("a", "b", "c"),); None: none usable
    proven: bool  # safe from every pose the readings allow
    checked: list  # one line per candidate order: from how many poses it is safe, what fails and where
    n_poses: int  # candidate poses the check covered

    @property
    def safe(self) -> bool:
        return self.order is not None

    def describe(self) -> str:
        if self.order is None:
            return "no usable homing order"
        return ("home " + ", then ".join("+".join(g) for g in self.order)
                + ("" if self.proven else " (NOT proven safe: see the checks)"))


ORDERS = tuple(tuple((LEGS[i],) for i in p) for p in itertools.permutations(range(3))) + ((("a", "b", "c"),),)


def _label(order) -> str:
    return "all together" if len(order) == 1 else "one at a time " + ", ".join(g[0] for g in order)


def _steps(z0: np.ndarray, order, z_home: float) -> list[np.ndarray]:
    z, out = z0.copy(), []
    for group in order:
        z = z.copy()
        for name in group:
            z[LEGS.index(name)] = z_home
        out.append(z)
    return out


def _path_faults(machine, Z0, order, z_home, workpieces, margin, n) -> list[str]:
    """Per start pose in ``Z0`` (M, 3): '' when homing in ``order`` keeps every check, else what
    fails (the first failing sample). Each stage of a group moves at the home speed."""
    from analysis import workpieces as W

    M = len(Z0)
    faults = [""] * M
    z = Z0.copy()
    for z1 in (np.stack([_steps(z0, order, z_home)[k] for z0 in Z0]) for k in range(len(order))):
        d = z1 - z  # (M, 3)
        f = np.linspace(0.0, 1.0, n + 1)[1:]  # fraction of the longest move
        t = f[None, :, None] * np.max(np.abs(d), axis=1)[:, None, None]
        path = (z[:, None] + np.sign(d)[:, None] * np.minimum(t, np.abs(d)[:, None])).reshape(-1, 3)
        fk = K.forward(machine, path)
        reach = K.reachability(machine, fk)
        why = np.array([r if (r and not r.startswith("stage_travel")) else "" for r in reach.reason], dtype=object)
        why[~fk.converged] = "no assembly of the tetrahedron on the way"
        if workpieces:
            ok = fk.converged
            gap = np.full(len(path), np.inf)
            gap[ok] = W.probe_clearance(tuple(workpieces), fk.tip[ok], fk.R[ok][:, :, 2],
                                        float(machine.probe.stylus_ball_radius), float(machine.probe.stylus_length),
                                        margin)
            for k in np.flatnonzero((gap < 0.0) & (why == "")):
                why[k] = f"the stylus within {margin * 1e3:.1f} mm of a workpiece (gap {(gap[k] + margin) * 1e3:.2f} mm)"
        why = why.reshape(M, n)
        for i in range(M):
            if not faults[i]:
                bad = [w for w in why[i] if w]
                if bad:
                    faults[i] = bad[0]
        z = z1
    return faults


def start_poses(machine, candidates, workpieces=(), margin: float = 0.0) -> np.ndarray:
    """The candidate poses the machine can be in with a seated probe: every limit kept and the
    stylus clear of the workpieces (a stylus inside a part would have triggered the probe)."""
    c = np.atleast_2d(np.asarray(candidates, float))
    if len(c) == 0:
        return c
    fk = K.forward(machine, c)
    reach = K.reachability(machine, fk)
    ok = fk.converged & np.array([not r or r.startswith("stage_travel") for r in reach.reason])
    if workpieces:
        from analysis import workpieces as W

        gap = W.probe_clearance(tuple(workpieces), fk.tip, fk.R[:, :, 2], float(machine.probe.stylus_ball_radius),
                                float(machine.probe.stylus_length), margin)
        ok &= np.asarray(gap) > 0.0
    return c[ok]


def plan_homing(machine, candidates, workpieces=(), margin: float = 1e-3, n: int = 48) -> HomingPlan:
    """The order of ``ORDERS`` safe from the most poses in ``candidates`` (M, 3); ``proven`` when
    safe from all of them; no order when none is safe from any (module docstring)."""
    st = machine.stage
    cands = np.atleast_2d(np.asarray(candidates, float))
    z_home = float(st.z_min) + 1e-9  # the home sensor, a hair inside the travel for the checks
    if len(cands) == 0:
        return HomingPlan(None, False, ["no stage heights fit the laser readings with the probe seated: "
                                        "the pose is unknown"], 0)
    checked, best = [], (-1, None)
    for order in ORDERS:
        faults = _path_faults(machine, cands, order, z_home, workpieces, margin, n)
        n_ok = sum(1 for f in faults if not f)
        first = next((i for i, f in enumerate(faults) if f), None)
        line = f"{_label(order)}: safe from {n_ok} of {len(cands)} pose(s)"
        if first is not None:
            line += f"; from z {np.round(cands[first] * 1e3, 1).tolist()} mm: {faults[first]}"
        checked.append(line)
        if n_ok > best[0]:
            best = (n_ok, order)
        if n_ok == len(cands):
            break  # proven: no need to look further
    n_ok, order = best
    if n_ok <= 0:
        return HomingPlan(None, False, checked, len(cands))
    return HomingPlan(order, n_ok == len(cands), checked, len(cands))


def homing_plan_from_lasers(machine, laser, workpieces=(), u_leg: float = 0.2e-3, margin: float = 1e-3) -> HomingPlan:
    """``plan_homing`` over the poses the laser readings (3, m from range start) allow with the probe seated."""
    legs = np.asarray(laser, float) + machine.d
    cands = start_poses(machine, heights_from_legs(machine, legs, u_leg, limit=300), workpieces)

    return plan_homing(machine, cands, workpieces, margin)


# --------------------------------------------------------------------------------------
# Motion outside a job, watching the probe (homing, ``microcmm hw move``)
# --------------------------------------------------------------------------------------


class TriggeredDuringMove(RuntimeError):
    """The probe triggered while stages moved outside a measurement: every stage was sent Stop."""

    def __init__(self, message: str, positions=None):
        super().__init__(message)
        self.positions = positions


def watched_motion(chain, requests, probe=None, timeout: float = 60.0, what: str = "move",
                   poll_s: float = 0.002):
    """Wait for the motion ``requests`` (``ZaberRequest`` from ``chain.send_*``) to end, watching
    ``probe`` (a ``ProbeLine``, or None): an edge into the triggered state (the stylus touched
    something) sends Stop to every stage at once and raises ``TriggeredDuringMove`` naming the
    stages' positions. Returns the final positions (m from home) of the requests."""
    t_end = time.monotonic() + timeout
    count0 = probe.latest().trigger_count if probe is not None else 0
    while not all(r.done() for r in requests):
        if probe is not None:
            s = probe.latest()
            if s.triggered or s.trigger_count != count0:
                for d in chain.device_numbers:
                    try:
                        chain.send_stop(d)
                    except Exception:
                        pass
                time.sleep(0.3)
                pos = []
                for d in chain.device_numbers:
                    try:
                        pos.append(chain.position(d, timeout=0.5))
                    except Exception:
                        pos.append(math.nan)
                raise TriggeredDuringMove(
                    f"the probe triggered during the {what}: Stop sent to every stage (stages from home: "
                    + ", ".join(f"{LEGS[i]} {p * 1e3:.3f} mm" for i, p in enumerate(pos)) + "); free the stylus "
                    "and check the setup before moving again", pos)
        if time.monotonic() > t_end:
            break
        time.sleep(poll_s)
    return tuple(chain.config.units.data_to_position(r.wait(max(0.0, t_end - time.monotonic())).data)
                 for r in requests)


def execute_homing(chain, plan: HomingPlan, probe=None, log=None) -> None:
    """Home the stages in ``plan.order`` (group by group, each group together), watching the probe."""
    if not plan.safe:
        raise ValueError("no usable homing order: " + "; ".join(plan.checked))
    for group in plan.order:
        devs = [LEGS.index(n) + 1 for n in group]
        if log is not None:
            log(f"homing stage(s) {', '.join(group)} ...")
        reqs = [chain.send_home(d) for d in devs]
        timeout = max(chain.motion_timeout(d, None) for d in devs)
        watched_motion(chain, reqs, probe, timeout, what=f"homing of stage(s) {', '.join(group)}")


# --------------------------------------------------------------------------------------
# A stylus touching a workpiece before the job (a run that faulted mid-touch): back off
# --------------------------------------------------------------------------------------


def backoff_target(machine, z, workpieces, distance: float = 1.5e-3, max_depth: float = 3e-3):
    """(stage heights [m], '') that move the stylus ``distance`` off the workpiece it touches,
    along the surface normal at the contact (the gradient of the stylus's clearance), or
    (None, why) when the stylus is not at a workpiece of the scenario (something else
    triggered it: a person must look) or no such pose is reachable."""
    from analysis import workpieces as W

    z = np.asarray(z, float)
    rb, L = float(machine.probe.stylus_ball_radius), float(machine.probe.stylus_length)
    fk = K.forward(machine, z[None])
    if not fk.converged[0] or not workpieces:
        return None, "the stylus is at no workpiece of the scenario" if fk.converged[0] else "no assembly"
    tip, ax = fk.tip[0], fk.R[0][:, 2]

    def gap(p):
        return float(W.probe_clearance(tuple(workpieces), np.asarray(p)[None], ax[None], rb, L, 0.0)[0])

    g0 = gap(tip)
    if not -max_depth <= g0 <= max_depth:
        return None, (f"the probe is triggered but the stylus is {g0 * 1e3:.2f} mm from the nearest workpiece of the "
                      f"scenario: something else touches it")
    h = 1e-5
    grad = np.array([(gap(tip + h * e) - gap(tip - h * e)) / (2 * h) for e in np.eye(3)])
    if not np.all(np.isfinite(grad)) or np.linalg.norm(grad) < 1e-6:
        return None, "no surface normal at the contact"
    n = grad / np.linalg.norm(grad)
    target = tip + n * (distance + max(0.0, -g0))
    ik = K.inverse(machine, target[None])
    if not np.all(np.isfinite(ik.z[0])):
        return None, f"the back-off pose {np.round(target * 1e3, 3).tolist()} mm is not reachable"
    reach = K.reachability(machine, ik)
    if not reach.reachable[0]:
        return None, f"the back-off pose is not safe: {reach.reason[0]}"
    return ik.z[0], ""
