"""Task-specific uncertainty by simulation: the virtual CMM (ISO 15530-4 style), vectorised (SI units).

A measurement program's nominal touches (ball centre at contact ``c_k``, unit approach
direction ``d_k`` towards the surface) are run through N virtual machines at once, with
no time stepping. Each virtual machine is the machine as built (the 21 parameters of
``analysis.identification.PARAM_NAMES`` moved by a deviation, ``analysis.as_built``)
with its own device errors drawn from the twin's device models; the controller's
estimator keeps the preset it was given (nominal or calibrated). Per machine and touch:

1. the controller drives the believed tip along c_k + t d_k: stage readings
   z_r(t) = IK_preset(c_k + t d_k) (``analysis.kinematics.inverse``, quadratic in t
   from three solves);
2. the carriages (true pivot heights) are z_r + s_i (z_r - z_home) + drift_k,i
   (lead-screw scale error s_i, per machine; the per-move error accumulated over the
   program's moves, ``program_motion``) + the play if the estimator does not
   compensate it;
3. the true tip is the as-built forward kinematics of the carriages (per-machine
   law-of-cosines Newton and trilateration); the probe triggers where the true ball
   centre is ``rb - pretravel(n_probe) - repeatability`` from the true surface
   (``systems/probe.py``'s lobed pre-travel in the probe frame), solved for t by Newton;
4. the lasers read |P_i - T| - d_i(as built) plus the sensor's linearity curve, Abbe
   and cosine errors (per machine) and the mean of ``n_average`` noisy 14-bit samples
   (``systems/lasers.py``, ``analysis.laser_model``);
5. the estimator (fused or trilateration, ``analysis.estimators``) turns the readings
   into the measured ball centre with the preset's geometry.

Systematic parts (geometry, scale, per-move bias sign and drift, linearity, Abbe,
cosine) are common to all touches of one machine; laser noise, probe repeatability
and the backlash residual are drawn per touch. ``measure`` returns (N, P, 3) measured
and true ball centres; ``sphere_task`` fits them (``analysis.fits_batch``) and
``summarise`` gives each result's distribution: mean error, standard uncertainty and the
95 % probabilistically symmetric coverage interval (JCGM 101, 7.7).
``shared_vs_independent`` compares with propagating independent per-point covariances.

Deviations before calibration: ``analysis.as_built.draw_deviations`` (a budget); after:
``calibration_deviations`` (N(identified, covariance) of a ``CalibrationResult``). Any touches
on any surface: ``surface`` is a workpiece, an sdf callable (``scene_sdf`` for several) or the
tangent planes; ``program_errors`` gives a program's touch errors (``diagrams/program_run.py`` states
each result's uncertainty from them; ``analysis.task_uncertainty`` is the linear second implementation).

Checks (``tests/test_virtual_cmm.py``; the longer ones: ``study``, ``coverage_over_twins``,
``calibration_coverage``): the diagram's per-point errors for the same twin (``same_twin``,
``compare_points``), a per-touch reference with the public kinematics, the device systems' own
draws (``twin_devices``), task_uncertainty's linear model for the device-only part.

Limits: the readings along the approach line are quadratic in t (nanometres); the per-move drift
comes from the planned transits (not the sequential controller's iterations); the pre-travel
parameters are known (the scenario's; a qualified ball radius is passed, not simulated); the
stop's overshoot after the trigger is ignored (5 um/s touch); uncompensated backlash is the
carriage lagging b/2 behind the count along the slow touch (not checked against the diagram).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from analysis import estimators as E
from analysis import kinematics as K
from analysis import laser_model as LM
from analysis.identification import PARAM_NAMES, pack
from analysis.machine import Machine
from analysis.statistics import wilson_interval

NPAR = len(PARAM_NAMES)
_HARMONICS = 4


# --------------------------------------------------------------------------
# Device error model (the twin's devices: systems/motors.py, lasers.py, probe.py)
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class DeviceModel:
    """Error sources of the simulated devices (SI: m, rad, -). Zero = source off."""

    stage_scale: float = 0.0  # bound of each stage's lead-screw scale error [-], uniform, per machine
    z_home: float = -0.150  # home of the count: lever of the scale error z - z_home [m]
    per_move_bias: float = 0.0  # error per reference-length move [m], sign per stage per machine
    per_move_sigma: float = 0.0  # random error per reference-length move [m]
    move_length: float = 5e-3  # reference length of a move [m]
    microstep: float = 0.09921875e-6  # [m]
    backlash: float = 0.0  # play width of the stages [m]
    backlash_compensated: bool = True  # the estimator tracks the play (job.backlash_compensation)
    backlash_residual: float = 0.0  # half-width of the compensation's residual per touch [m], uniform
    measuring_range: float = 0.200  # laser MR [m]
    linearity: float = 0.0  # bound of each sensor's linearity curve [m]
    noise_sigma: float = 0.0  # laser noise per 750 Hz sample [m]
    n_average: int = 8  # laser samples averaged per reading
    quantise: bool = False  # 14-bit output
    abbe_offset: float = 0.0  # bound [m]
    abbe_angle: float = 0.0  # bound [rad]
    cosine_angle: float = 0.0  # bound [rad] (drawn in [0, bound])
    pretravel_xy: float = 0.0  # [m]
    pretravel_z: float = 0.0  # [m]
    pretravel_variation: float = 0.0  # lobing amplitude [m]
    lobing_phase: float = 0.0  # [rad]
    probe_sigma: float = 0.0  # repeatability, 1 sigma per touch [m]


def device_model(scenario, machine: Machine) -> DeviceModel:
    """The device model of a scenario (``diagrams.scenario.Scenario``, read by attribute), its switches honoured."""
    comp, dev = scenario.components, scenario.devices
    st, las, pr = machine.stage, machine.laser, machine.probe
    on = comp.on
    pos, pre = on("stage_positioning_error"), on("probe_pretravel")
    comp_bl = bool(scenario.job.backlash_compensation)
    sigma = dev.lasers.noise_sigma if dev.lasers.noise_sigma >= 0 else 0.5 * las.resolution_750hz
    return DeviceModel(
        stage_scale=dev.motors.scale_error if pos else 0.0, z_home=float(st.z_min),
        per_move_bias=dev.motors.per_move_bias if pos else 0.0,
        per_move_sigma=dev.motors.per_move_sigma if pos else 0.0,
        move_length=float(dev.motors.per_move_reference_length), microstep=float(st.microstep),
        backlash=float(st.backlash) if on("stage_backlash") else 0.0, backlash_compensated=comp_bl,
        backlash_residual=float(st.microstep) if (on("stage_backlash") and comp_bl) else 0.0,
        measuring_range=float(las.measuring_range), linearity=float(las.linearity) if on("laser_linearity") else 0.0,
        noise_sigma=float(sigma) if on("laser_noise") else 0.0, n_average=int(scenario.job.n_average),
        quantise=on("laser_quantisation"),
        abbe_offset=dev.lasers.abbe_offset if on("laser_misalignment") else 0.0,
        abbe_angle=dev.lasers.abbe_angle if on("laser_misalignment") else 0.0,
        cosine_angle=dev.lasers.cosine_angle if on("laser_misalignment") else 0.0,
        pretravel_xy=dev.probe.pretravel_xy if pre else 0.0, pretravel_z=dev.probe.pretravel_z if pre else 0.0,
        pretravel_variation=float(pr.pretravel_variation) if pre else 0.0, lobing_phase=float(dev.probe.lobing_phase),
        probe_sigma=0.5 * float(pr.repeatability_2sigma) if pre else 0.0)


@dataclass
class DeviceDraw:
    """Per-machine systematic device errors of n machines (SI)."""

    scale: np.ndarray  # (n, 3) stage scale errors [-]
    bias: np.ndarray  # (n, 3) signed per-move bias [m]
    lin_amp: np.ndarray  # (n, 3, H) linearity harmonics, normalised so that max |e| = linearity
    lin_phase: np.ndarray  # (n, 3, H)
    abbe_offset: np.ndarray  # (n, 3) [m]
    abbe_alpha: np.ndarray  # (n, 3) [rad]
    cos_theta: np.ndarray  # (n, 3) [rad]

    @property
    def n(self) -> int:
        return len(self.scale)

    def take(self, idx) -> "DeviceDraw":
        return DeviceDraw(*(getattr(self, f)[idx] for f in ("scale", "bias", "lin_amp", "lin_phase", "abbe_offset",
                                                             "abbe_alpha", "cos_theta")))


def _lin_curve(amp, phase, s):
    """sum_k amp_k sin(pi (k+1) s + phase_k); amp, phase (..., H), s (..., m) -> (..., m)."""
    k = np.arange(1, amp.shape[-1] + 1)
    return np.einsum("...h,...hm->...m", amp, np.sin(np.pi * k[:, None] * s[..., None, :] + phase[..., :, None]))


def draw_devices(model: DeviceModel, n: int, rng) -> DeviceDraw:
    """Systematic device errors of n virtual machines, from the same distributions as the twin's devices."""
    scale = rng.uniform(-1.0, 1.0, (n, 3)) * model.stage_scale
    bias = (2.0 * rng.integers(0, 2, (n, 3)) - 1.0) * model.per_move_bias
    amp = rng.uniform(0.2, 1.0, (n, 3, _HARMONICS)) / np.arange(1, _HARMONICS + 1)
    phase = rng.uniform(0.0, 2 * np.pi, (n, 3, _HARMONICS))
    # the curve's peak on a grid (<= 5e-4 of the bound off): sin(a + b) = sin a cos b + cos a sin b
    arg = np.pi * np.arange(1, _HARMONICS + 1)[:, None] * np.linspace(0.0, 1.0, 201)[None]
    e = (amp * np.cos(phase)).reshape(-1, _HARMONICS) @ np.sin(arg) + \
        (amp * np.sin(phase)).reshape(-1, _HARMONICS) @ np.cos(arg)
    amp = amp * (model.linearity / np.abs(e).max(axis=1).reshape(n, 3))[..., None]
    return DeviceDraw(scale=scale, bias=bias, lin_amp=amp, lin_phase=phase,
                      abbe_offset=rng.uniform(-1.0, 1.0, (n, 3)) * model.abbe_offset,
                      abbe_alpha=rng.uniform(-1.0, 1.0, (n, 3)) * model.abbe_angle,
                      cos_theta=rng.uniform(0.0, 1.0, (n, 3)) * model.cosine_angle)


def twin_devices(model: DeviceModel, random_seed: int) -> DeviceDraw:
    """The systematic device errors the twin's devices draw from ``random_seed`` (one machine).

    Reproduces the draws of ``systems/motors.py`` (scale, bias sign: ``stage_model.draw_stage_errors``)
    and ``systems/lasers.py`` (``laser_model.LinearityProfile``, then Abbe offset and angle, cosine
    angle); the linearity is evaluated as the sines, not the 2001-point table (< 1e-4 of the bound).
    """
    from analysis.stage_model import draw_stage_errors

    rng = np.random.default_rng([int(random_seed), 0x5A8E])
    scale, sign = draw_stage_errors(rng, 3, 1.0, 1.0)
    rng = np.random.default_rng([int(random_seed), 0x1A5E])
    amp, phase = np.empty((3, _HARMONICS)), np.empty((3, _HARMONICS))
    for i in range(3):  # LinearityProfile's order of draws
        amp[i] = rng.uniform(0.2, 1.0, _HARMONICS) / np.arange(1, _HARMONICS + 1)
        phase[i] = rng.uniform(0, 2 * np.pi, _HARMONICS)
    grid = np.linspace(0.0, 1.0, 2001)
    peak = np.abs(_lin_curve(amp, phase, np.broadcast_to(grid, (3, grid.size)))).max(axis=1)
    offset = rng.uniform(-model.abbe_offset, model.abbe_offset, 3)
    alpha = rng.uniform(-model.abbe_angle, model.abbe_angle, 3)
    theta = rng.uniform(0.0, model.cosine_angle, 3)
    return DeviceDraw(scale=(scale * model.stage_scale)[None], bias=(sign * model.per_move_bias)[None],
                      lin_amp=(amp * (model.linearity / peak)[:, None])[None], lin_phase=phase[None],
                      abbe_offset=offset[None], abbe_alpha=alpha[None], cos_theta=theta[None])


# --------------------------------------------------------------------------
# The program's motion: per-move error accumulated up to each touch
# --------------------------------------------------------------------------
@dataclass
class Motion:
    """Per touch k and stage i: reference-length move units accumulated before the reading (P, 3),
    ``bias_units`` = sum of min(1, |move| / L_ref) (the bias lever) and ``var_units`` = sum of its
    squares (the random walk's variance in per_move_sigma^2), both cumulative since the start."""

    bias_units: np.ndarray
    var_units: np.ndarray


def no_motion(n_points: int) -> Motion:
    return Motion(np.zeros((n_points, 3)), np.zeros((n_points, 3)))


def program_motion(machine: Machine, contacts, directions, job, scene, start_heights, move_length: float = 5e-3
                   ) -> Motion:
    """The stage moves of a PtMeas program as the executor plans them (``analysis.transit.plan_transit``).

    For each touch: the transit from the last retract point (the start heights for the first)
    through the planned waypoints (one coordinated move each), then the approach, the double
    touch and the reading, streamed in small steps (their per-move error is in proportion to
    their length); the retract after the reading counts for the next touch. ``job`` has the
    fields of ``systems.job_spec.JobSpec``; ``scene`` the workpieces.
    """
    from analysis.transit import plan_transit

    c = np.atleast_2d(np.asarray(contacts, float))
    d = np.atleast_2d(np.asarray(directions, float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    z = np.asarray(start_heights, float)
    here = K.forward(machine, z[None]).tip[0]
    U, V = np.zeros((len(c), 3)), np.zeros((len(c), 3))
    u, v = np.zeros(3), np.zeros(3)
    for k in range(len(c)):
        start = c[k] - job.approach_distance * d[k]
        wps = plan_transit(machine, job, scene, z, here, start - job.preposition_distance * d[k], start, c[k])
        zs = K.inverse(machine, np.asarray(wps, float).reshape(-1, 3)).z
        path = np.vstack([z[None], zs])
        frac = np.minimum(1.0, np.abs(np.diff(path, axis=0)) / move_length)
        u, v = u + frac.sum(axis=0), v + (frac ** 2).sum(axis=0)
        # approach to contact, back off and the slow touch (streamed): about 2 x approach + backoff
        zc = K.inverse(machine, np.array([start, c[k], c[k] - job.retract_distance * d[k]])).z
        u = u + (np.abs(zc[1] - zc[0]) + 2 * job.touch_backoff) / move_length
        U[k], V[k] = u, v
        u = u + np.abs(zc[2] - zc[1]) / move_length  # the retract
        z, here = zc[2], c[k] - job.retract_distance * d[k]
    return Motion(U, V)


# --------------------------------------------------------------------------
# Geometry of N machines, kinematics per machine
# --------------------------------------------------------------------------
def _geometry(params):
    """(N, 21) parameters -> G (N, 3, 3), H (N, 3, 3), beta (N, 3), d (N, 3) (``Machine.G`` convention)."""
    p = np.atleast_2d(np.asarray(params, float))
    g, h, m, nn = (p[:, [4 * i + j for i in range(3)]] for j in range(4))
    o = p[:, 18:21]
    G = np.stack([g + h * o, m + nn * o, o], axis=2)
    H = np.stack([h, nn, np.ones_like(h)], axis=2)
    return G, H, p[:, 12:15], p[:, 15:18]


def _legs_newton(P, cosb, l, iters: int = 6):
    """Legs (3, M) solving the law-of-cosines system for pivots P (3, 3, M), cos beta (3, M), from l (3, M)."""
    D2 = np.stack([((P[i] - P[j]) ** 2).sum(0) for i, j in K.PAIRS])
    la, lb, lc = l[0].copy(), l[1].copy(), l[2].copy()
    c = cosb
    for _ in range(iters):
        F = (la * la + lb * lb - 2 * c[0] * la * lb - D2[0], lb * lb + lc * lc - 2 * c[1] * lb * lc - D2[1],
             lc * lc + la * la - 2 * c[2] * lc * la - D2[2])
        J = (2 * (la - c[0] * lb), 2 * (lb - c[0] * la), 2 * (lb - c[1] * lc), 2 * (lc - c[1] * lb),
             2 * (la - c[2] * lc), 2 * (lc - c[2] * la))
        s0, s1, s2 = K._solve_cyclic3(J, F)
        la, lb, lc = la - s0, lb - s1, lc - s2
        if max(np.abs(s0).max(), np.abs(s1).max(), np.abs(s2).max()) < 1e-13:
            break
    return np.stack([la, lb, lc])


def _forward(G, H, cosb, z, l0):
    """Tip (3, M), pivots (3, 3, M), legs (3, M) of machines (G, H: (3, 3, M), cosb (3, M)) at heights z (3, M)."""
    P = G + H * z[:, None, :]
    l = _legs_newton(P, cosb, l0)
    tip, _ = K._trilat_c(P, l)
    return tip, P, l


# --------------------------------------------------------------------------
# Surfaces
# --------------------------------------------------------------------------
def _surface_fn(surface, contacts, directions, ball_radius):
    """(sdf, grad): sdf(X (M, 3), k (M,)) -> (M,) signed distance of ball centres X to the true
    surface [m], grad(X, k) -> (M, 3) its unit gradient (outward normal; analytic for a sphere and
    the planes, central differences otherwise).

    ``surface``: a workpiece (``kind``, ``position``, ``radius``, ``size``: ``analysis.workpieces``),
    a callable sdf(points (M, 3)) -> (M,), or None: the tangent planes at the nominal contacts
    (surface point c_k + rb d_k, normal -d_k).
    """
    if surface is None:
        p0 = contacts + ball_radius * directions
        return (lambda X, k: np.einsum("mi,mi->m", X - p0[k], -directions[k])), (lambda X, k: -directions[k])
    if callable(surface):
        f = lambda X, k: np.asarray(surface(X), float)  # noqa: E731
        return f, lambda X, k: _grad(f, X, k)
    if getattr(surface, "kind", "") == "sphere":
        C, R = np.asarray(surface.position, float), float(surface.radius)

        def grad(X, k):
            u = X - C
            return u / np.linalg.norm(u, axis=1, keepdims=True)

        return (lambda X, k: np.linalg.norm(X - C, axis=1) - R), grad
    from analysis.workpieces import surface_distance

    f = lambda X, k: surface_distance(surface, X)  # noqa: E731
    return f, lambda X, k: _grad(f, X, k)


def _grad(sdf, X, k, h: float = 1e-6):
    g = np.empty_like(X)
    for a in range(3):
        e = np.zeros(3)
        e[a] = h
        g[:, a] = (sdf(X + e, k) - sdf(X - e, k)) / (2 * h)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _pretravel(n_p, m: DeviceModel):
    """``systems.probe.pretravel`` vectorised: n_p (3, M) deflection direction in the probe frame."""
    c = np.clip(n_p[2], -1.0, 1.0)
    lateral = m.pretravel_xy + m.pretravel_variation * np.cos(3.0 * (np.arctan2(n_p[1], n_p[0]) - m.lobing_phase))
    return np.where(c <= 0.0, lateral, lateral * (1.0 - c * c) + m.pretravel_z * c * c)


# --------------------------------------------------------------------------
# The measurement
# --------------------------------------------------------------------------
@dataclass
class Measurement:
    """N virtual machines x P touches (SI)."""

    measured: np.ndarray  # (N, P, 3) measured ball centres (the estimator's tip)
    true: np.ndarray  # (N, P, 3) true ball centres at the reading
    contact_t: np.ndarray  # (N, P) where along the approach line the touch stopped [m]
    sdf_residual: float  # largest |distance - trigger distance| of the solved touches [m]
    ok: np.ndarray  # (N,) every touch of the machine solved and finite
    seconds: float = 0.0

    @property
    def errors(self) -> np.ndarray:
        return self.measured - self.true


def _ik_quadratic(machine: Machine, contacts, directions, h: float = 1e-3):
    """Stage readings along each approach line: z(t) = z0 + z1 t + z2 t^2, each (P, 3), and the legs at t = 0."""
    P = len(contacts)
    pts = np.concatenate([contacts - h * directions, contacts, contacts + h * directions])
    pose = K.inverse(machine, pts)
    if not pose.converged.all():
        bad = np.flatnonzero(~pose.converged) % P
        raise ValueError(f"virtual CMM: the preset cannot reach touch(es) {sorted(set(bad.tolist()))}")
    zm, z0, zp = pose.z[:P], pose.z[P:2 * P], pose.z[2 * P:]
    return z0, (zp - zm) / (2 * h), (zp - 2 * z0 + zm) / (2 * h * h), pose.legs[P:2 * P]


def measure(estimator_machine: Machine, deviations, contacts, directions, model: DeviceModel, rng, *,
            devices: DeviceDraw | None = None, surface=None, motion: Motion | None = None,
            estimator: str = "fused", weights: E.FusedWeights | None = None, newton: int = 3, fused_iters: int = 3,
            chunk: int = 200_000) -> Measurement:
    """Measured and true ball centres of N virtual machines at P nominal touches (see the module docstring).

    ``estimator_machine``: the preset the controller uses (nominal or calibrated); ``deviations``
    (N, 21): the true machines are its parameters plus these (``PARAM_NAMES``); ``contacts`` (P, 3):
    nominal ball centres at contact; ``directions`` (P, 3): approach directions (towards the
    surface, = -normal); ``model``: the device error model; ``devices``: per-machine systematic
    device errors (default: drawn with ``rng``; a one-machine draw is broadcast); ``surface``: the
    true surface (a workpiece, an sdf callable or None for the tangent planes); ``motion``: the
    program's moves (``program_motion``; default none: no per-move drift); ``weights``: the fused
    estimator's (required for 'fused'). Per-touch random errors are drawn with ``rng``.
    """
    t0 = time.perf_counter()
    dev = np.atleast_2d(np.asarray(deviations, float))
    N = len(dev)
    c = np.atleast_2d(np.asarray(contacts, float))
    d = np.atleast_2d(np.asarray(directions, float))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    P = len(c)
    if devices is None:
        devices = draw_devices(model, N, rng)
    elif devices.n == 1 and N > 1:
        devices = devices.take(np.zeros(N, int))
    motion = no_motion(P) if motion is None else motion
    rb = float(estimator_machine.probe.stylus_ball_radius)
    sdf, sdf_grad = _surface_fn(surface, c, d, rb)
    z0, z1, z2, l_nom = _ik_quadratic(estimator_machine, c, d)
    p_true = pack(estimator_machine)[None] + dev
    G, H, beta, dd = _geometry(p_true)
    cosb = np.cos(beta)
    # per-machine drift of the stages at each touch (N, P, 3)
    walk = np.cumsum(rng.standard_normal((N, P, 3)) * np.sqrt(np.diff(motion.var_units, axis=0, prepend=0.0))[None],
                     axis=1) * model.per_move_sigma
    drift = devices.bias[:, None, :] * motion.bias_units[None] + walk
    # per-touch random parts
    z_res = rng.uniform(-1.0, 1.0, (N, P, 3)) * model.backlash_residual
    rep = rng.standard_normal((N, P)) * model.probe_sigma
    noise = rng.standard_normal((N, P, 3, max(model.n_average, 1))) * model.noise_sigma
    U = estimator_machine.beam_directions_body()
    Uinv = np.linalg.inv(U)
    Ge, He, be = estimator_machine.G, estimator_machine.H, E.betas(estimator_machine)
    var = weights.variances(1) if weights is not None else None
    if estimator == "fused" and var is None:
        raise ValueError("virtual CMM: the fused estimator needs its weights (FusedWeights)")
    out_meas, out_true = np.empty((N, P, 3)), np.empty((N, P, 3))
    out_t, ok = np.empty((N, P)), np.ones(N, bool)
    worst = 0.0
    per = max(1, chunk // P)
    for a in range(0, N, per):
        sl = slice(a, min(N, a + per))
        n = sl.stop - sl.start
        M = n * P
        mi = np.repeat(np.arange(sl.start, sl.stop), P)  # machine of each flattened touch
        k = np.tile(np.arange(P), n)
        Gm = np.moveaxis(G[mi], 0, -1)  # (3, 3, M)
        Hm = np.moveaxis(H[mi], 0, -1)
        cm = cosb[mi].T
        scale = devices.scale[mi].T  # (3, M)
        dz = drift[sl].reshape(M, 3).T
        zr0, zr1, zr2 = z0[k].T, z1[k].T, z2[k].T
        t = np.zeros(M)
        l = l_nom[k].T.copy()
        thr_rep = rep[sl].ravel()

        def carriage(t):
            zr = zr0 + zr1 * t + zr2 * t * t
            zc = zr + scale * (zr - model.z_home) + dz
            if model.backlash > 0 and not model.backlash_compensated:  # the carriage lags the count by b/2
                zc = zc - np.sign(zr1) * 0.5 * model.backlash
            return zr, zc

        for it in range(newton + 1):
            zr, zc = carriage(t)
            T, Pv, l = _forward(Gm, Hm, cm, zc, l)
            X = T.T
            s = sdf(X, k)
            nrm = sdf_grad(X, k)
            W = (Pv - T[None]) / l[:, None, :]  # beams a_i (3 legs, 3 xyz, M)
            n_p = Uinv @ np.einsum("ixm,mx->im", W, nrm)
            thr = np.maximum(_pretravel(n_p, model) + thr_rep, 0.0) if model.probe_sigma or model.pretravel_xy \
                or model.pretravel_z or model.pretravel_variation else np.zeros(M)
            f = s - (rb - thr)
            if it == newton:
                break
            t = t - f / np.einsum("mi,mi->m", nrm, d[k])
        worst = max(worst, float(np.nanmax(np.abs(f))))
        # lasers: true reading, fixed errors of the machine's sensor, n noisy 14-bit samples averaged
        r = l - dd[mi].T
        mr = model.measuring_range
        s_r = np.clip(r / mr, 0.0, 1.0)
        fixed = np.zeros_like(r)
        if model.linearity > 0:
            amp, ph = devices.lin_amp[mi], devices.lin_phase[mi]  # (M, 3, H)
            for h in range(_HARMONICS):
                fixed += amp[:, :, h].T * np.sin(np.pi * (h + 1) * s_r + ph[:, :, h].T)
        fixed = fixed + devices.abbe_offset[mi].T * np.tan(devices.abbe_alpha[mi].T * (2.0 * s_r - 1.0)) \
            + r * (np.cos(devices.cos_theta[mi].T) - 1.0)
        samples = (r + fixed)[..., None] + np.moveaxis(noise[sl].reshape(M, 3, -1), 0, 1)
        if model.quantise:
            samples = (np.round((samples / mr + 0.01) * LM.DIGITAL_SCALE) * 1.02 / 16368 - 0.01) * mr
        reading = samples.mean(axis=2)
        z_est = zr + z_res[sl].reshape(M, 3).T
        legs = reading + estimator_machine.d[:, None]
        if estimator == "trilateration":
            tip, okm = K._trilat_c(E._pivots_c(Ge, He, z_est), legs)
        elif estimator == "fused":
            _, tip, okm, _, _ = E._fused_c(Ge, He, be, z_est, legs, var, iters=fused_iters, chi2=False)
        else:
            raise ValueError(f"virtual CMM: estimator {estimator!r} (use 'fused' or 'trilateration')")
        out_meas[sl] = tip.T.reshape(n, P, 3)
        out_true[sl] = X.reshape(n, P, 3)
        out_t[sl] = t.reshape(n, P)
        good = okm & np.all(np.isfinite(tip), axis=0) & (np.abs(f) < 1e-9)
        ok[sl] &= good.reshape(n, P).all(axis=1)
    return Measurement(measured=out_meas, true=out_true, contact_t=out_t, sdf_residual=worst, ok=ok,
                       seconds=time.perf_counter() - t0)


def scene_sdf(workpieces):
    """sdf(points (M, 3)) -> (M,): the signed distance to the nearest of several workpieces [m]
    (``analysis.workpieces.surface_distance``), for ``measure``'s ``surface``."""
    from analysis.workpieces import surface_distance

    wps = list(workpieces)
    return lambda X: np.min(np.stack([surface_distance(w, X) for w in wps]), axis=0)


def program_errors(estimator_machine: Machine, deviations, contacts, directions, model: DeviceModel, rng, *,
                   scene, job=None, start_heights=None, estimator: str = "fused", weights=None,
                   ball_radius: float | None = None, ball_radius_u: float = 0.0) -> np.ndarray:
    """(n, P, 3) errors of a program's touches on n virtual machines (NaN where a machine failed).

    ``scene``: the workpieces in the machine frame; ``job`` (with ``start_heights``): the
    ``JobSpec`` whose transits give the per-move drift (``program_motion``; None: no drift).
    ``ball_radius`` None: measured - true ball centre at the reading (the pre-travel is in the
    truth). A radius (the one the fits compensate, nominal or qualified): measured - the ideal
    centre, the point ``ball_radius`` out from the true surface along its normal, so the error
    holds what the fit will not remove: the pre-travel left over, and with ``ball_radius_u``
    (the qualification's standard uncertainty) one radius error per machine. Add them to the
    ideal centres of the nominal touches and refit: the measured results' distribution.
    """
    motion = None
    if job is not None and (model.per_move_bias or model.per_move_sigma):  # no per-move error: no drift
        z0 = estimator_machine.reference_heights if start_heights is None else start_heights
        motion = program_motion(estimator_machine, contacts, directions, job, scene, z0, model.move_length)
    sdf = scene_sdf(scene)
    m = measure(estimator_machine, deviations, contacts, directions, model, rng, surface=sdf,
                motion=motion, estimator=estimator, weights=weights)
    e = m.errors
    if ball_radius is not None:
        X = m.true.reshape(-1, 3)
        h = 1e-6
        g = np.stack([(sdf(X + h * u) - sdf(X - h * u)) / (2 * h) for u in np.eye(3)], axis=1)
        g = g / np.linalg.norm(g, axis=1, keepdims=True)  # the surface normal, into the free side
        off = (float(ball_radius) - sdf(X))[:, None] * g  # from the true centre to the ideal one
        e = e - off.reshape(e.shape)
        if ball_radius_u > 0:
            e = e + rng.standard_normal((len(e), 1, 1)) * float(ball_radius_u) * g.reshape(e.shape)
    e[~m.ok] = np.nan
    return e


def calibration_deviations(calibration, estimator_machine: Machine, n: int, rng) -> np.ndarray:
    """(n, 21) deviations of true machines drawn from a calibration: N(identified, covariance).

    Relative to ``estimator_machine``'s parameters (usually ``calibration.machine``: then zero
    mean); fixed parameters (sigma 0) stay at the identified values.
    """
    from analysis.identification import covariance

    mean = np.asarray(calibration.params, float) - pack(estimator_machine)
    return mean[None] + covariance_deviations(covariance(calibration), n, rng)


def covariance_deviations(cov, n: int, rng) -> np.ndarray:
    """(n, 21) draws of N(0, cov) (a semi-definite ``cov``: its null directions stay zero)."""
    cov = np.asarray(cov, float)
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    L = v * np.sqrt(np.clip(w, 0.0, None))
    return rng.standard_normal((int(n), NPAR)) @ L.T


# --------------------------------------------------------------------------
# Results: sphere fit, distributions, coverage intervals
# --------------------------------------------------------------------------
SPHERE_RESULTS = ("centre_x", "centre_y", "centre_z", "radius", "form")


def sphere_results(centres, ball_radius: float) -> dict:
    """Batched LS sphere of (N, P, 3) ball centres: results (N,) each, radius compensated by ``ball_radius``."""
    from analysis.fits_batch import fit_spheres_batch

    f = fit_spheres_batch(centres)
    return {"centre_x": f.centres[:, 0], "centre_y": f.centres[:, 1], "centre_z": f.centres[:, 2],
            "radius": f.radii - ball_radius, "form": f.form}


def sphere_truth(centre, radius: float) -> dict:
    return {"centre_x": float(centre[0]), "centre_y": float(centre[1]), "centre_z": float(centre[2]),
            "radius": float(radius), "form": 0.0}


def ps_interval(x, p: float = 0.95):
    """Probabilistically symmetric coverage interval of samples x (JCGM 101, 7.7): the (1-p)/2 and (1+p)/2 quantiles."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.quantile(x, 0.5 * (1 - p))), float(np.quantile(x, 0.5 * (1 + p)))


@dataclass
class ResultDistribution:
    """A result's error distribution over the virtual machines (SI): error = result - true value."""

    name: str
    mean_error: float
    u: float  # standard uncertainty (std of the error)
    interval: tuple  # 95 % PS interval of the error
    n: int

    def coverage_interval(self, measured: float) -> tuple:
        """95 % coverage interval of the measurand for a measured value: [y - q97.5, y - q2.5]."""
        return measured - self.interval[1], measured - self.interval[0]

    def as_dict(self, unit: float = 1e6) -> dict:
        return {"mean_error_um": self.mean_error * unit, "u_um": self.u * unit,
                "interval95_error_um": [self.interval[0] * unit, self.interval[1] * unit], "n": self.n}


def summarise(results: dict, truth: dict, ok=None, p: float = 0.95) -> dict:
    """name -> ResultDistribution of results (N,) against their true values."""
    out = {}
    for name, v in results.items():
        e = np.asarray(v, float) - truth[name]
        if ok is not None:
            e = e[np.asarray(ok, bool)]
        e = e[np.isfinite(e)]
        u = float(e.std(ddof=1)) if e.size > 1 else float("nan")
        out[name] = ResultDistribution(name, float(e.mean()), u, ps_interval(e, p), int(e.size))
    return out


@dataclass
class SphereTask:
    """A sphere program on N virtual machines: the measurement, the results and their distributions."""

    measurement: Measurement
    results: dict  # name -> (N,)
    truth: dict
    distributions: dict  # name -> ResultDistribution
    ball_radius: float


def sphere_task(estimator_machine: Machine, deviations, contacts, directions, model: DeviceModel, rng, *,
                sphere_centre, sphere_radius: float, ball_radius: float | None = None, **kw) -> SphereTask:
    """``measure`` on a sphere workpiece, fitted: each result's distribution (``summarise``).

    ``ball_radius``: the radius the fit compensates (the qualified one; default the nominal).
    """
    rb = float(estimator_machine.probe.stylus_ball_radius) if ball_radius is None else float(ball_radius)

    kw.setdefault("surface", SimpleNamespace(kind="sphere", position=list(sphere_centre), radius=float(sphere_radius),
                                             size=[0.0, 0.0, 0.0]))
    m = measure(estimator_machine, deviations, contacts, directions, model, rng, **kw)
    res = sphere_results(m.measured, rb)
    truth = sphere_truth(sphere_centre, sphere_radius)
    return SphereTask(m, res, truth, summarise(res, truth, m.ok), rb)


# --------------------------------------------------------------------------
# Shared systematic errors against independent per-point propagation
# --------------------------------------------------------------------------
def _sphere_influence(points, centre, radius_ball):
    """A_k (P, 4, 3): d(centre, radius)/d(point k) of the LS sphere at its solution."""
    u = points - centre[None]
    rho = np.linalg.norm(u, axis=1)
    u = u / rho[:, None]
    J = np.concatenate([-u, -np.ones((len(u), 1))], axis=1)  # dr_k / d(c, R)
    Ninv = np.linalg.inv(J.T @ J)
    return -np.einsum("ab,kb,ki->kai", Ninv, J, u)


def shared_vs_independent(task: SphereTask, rng=None, point_cov=None) -> dict:
    """Standard uncertainties of the sphere results with the errors as they are (shared systematic
    parts within each machine) and as if each point's error were independent of the others.

    Independent, two ways: (a) linear propagation of each point's error covariance (over the
    machines, 3x3 per point) through the fit, cov = sum_k A_k S_k A_k^T (what a per-point
    covariance with an independent-points fit states); (b) the same Monte-Carlo with the machine
    of each point's error permuted independently per point (no linearisation). ``point_cov``
    (P, 3, 3), e.g. the estimator's stated covariance of each point (``stated_point_covariance``),
    is propagated the same way (u_stated). Returns per result u_shared, u_indep_linear,
    u_indep_permuted (and u_stated) [m] and the ratio u_shared / u_indep_linear.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    m = task.measurement
    ok = m.ok
    e = m.errors[ok]
    N, P, _ = e.shape
    nominal_true = m.true[ok].mean(axis=0)
    from analysis.fits_batch import fit_spheres_batch

    f0 = fit_spheres_batch(nominal_true[None])
    A = _sphere_influence(nominal_true, f0.centres[0], None)
    S = np.einsum("nki,nkj->kij", e - e.mean(0), e - e.mean(0)) / (N - 1)
    cov_lin = np.einsum("kai,kij,kbj->ab", A, S, A)
    perm = np.stack([rng.permutation(N) for _ in range(P)], axis=1)  # (N, P)
    e_perm = e[perm, np.arange(P)[None]]
    res_perm = sphere_results(m.true[ok] + e_perm, task.ball_radius)
    names = ("centre_x", "centre_y", "centre_z", "radius")
    out = {}
    for j, name in enumerate(names):
        u_sh = task.distributions[name].u
        u_lin = float(np.sqrt(cov_lin[j, j]))
        u_perm = float(np.std(res_perm[name] - task.truth[name], ddof=1))
        out[name] = {"u_shared": u_sh, "u_indep_linear": u_lin, "u_indep_permuted": u_perm,
                     "ratio_shared_to_indep": u_sh / u_lin if u_lin > 0 else math.inf}
        if point_cov is not None:
            cs = np.einsum("kai,kij,kbj->ab", A, np.asarray(point_cov, float), A)
            out[name]["u_stated"] = float(np.sqrt(cs[j, j]))
    return out


def stated_point_covariance(estimator_machine: Machine, contacts, weights: E.FusedWeights) -> np.ndarray:
    """(P, 3, 3) the fused estimator's covariance of each touch at its nominal pose [m^2] (what the
    job reports per point: the weights' sources, independent from point to point)."""
    pose = K.inverse(estimator_machine, np.atleast_2d(np.asarray(contacts, float)))
    return E.fused(estimator_machine, pose.z, pose.laser, weights).cov


# --------------------------------------------------------------------------
# Validation over repeated twins (fast path)
# --------------------------------------------------------------------------
def coverage_over_twins(estimator_machine: Machine, draw, contacts, directions, model: DeviceModel, *,
                        sphere_centre, sphere_radius: float, n_virtual: int = 10000, n_twins: int = 2000,
                        seed: int = 1, **kw) -> dict:
    """Fraction of twins whose true results lie in the 95 % interval stated from a virtual-CMM population.

    ``draw(n, rng) -> (n, 21)`` deviations (the distribution both come from, e.g. a budget). The
    population (``n_virtual`` machines) and the twins (``n_twins``, each measured once: its own
    geometry, devices and noise) use independent random streams; each twin's stated interval is
    [y - q97.5, y - q2.5] of the population's errors, and also y - mean +- 2u.
    """
    ss = np.random.SeedSequence(seed)
    r_pop, r_twin = (np.random.default_rng(s) for s in ss.spawn(2))
    pop = sphere_task(estimator_machine, draw(n_virtual, r_pop), contacts, directions, model, r_pop,
                      sphere_centre=sphere_centre, sphere_radius=sphere_radius, **kw)
    tw = sphere_task(estimator_machine, draw(n_twins, r_twin), contacts, directions, model, r_twin,
                     sphere_centre=sphere_centre, sphere_radius=sphere_radius, **kw)
    out = {}
    okt = tw.measurement.ok
    for name, dist in pop.distributions.items():
        y = tw.results[name][okt]
        lo, hi = dist.coverage_interval(y)
        inside = (lo <= tw.truth[name]) & (tw.truth[name] <= hi)
        k = int(inside.sum())
        yc = y - dist.mean_error
        k2 = int(np.sum(np.abs(yc - tw.truth[name]) <= 2 * dist.u))
        out[name] = {"inside_ps95": k / len(y), "wilson95": wilson_interval(k, len(y)),
                     "inside_2u_bias_corrected": k2 / len(y), "n_twins": int(len(y)),
                     "u_um": dist.u * 1e6, "mean_error_um": dist.mean_error * 1e6}
    return out


def calibration_coverage(nominal: Machine, budget: str, contacts, directions, model: DeviceModel, *,
                         sphere_centre, sphere_radius: float, n_twins: int = 100, n_virtual: int = 2000,
                         n_poses: int = 40, sigma_tip: float = 2e-6, seed: int = 1, **kw) -> dict:
    """The statement after a master-CMM calibration, over repeated twins.

    Each twin: as-built deviations drawn from ``budget``, calibrated from ``n_poses`` synthetic
    master-CMM poses (``identification.synthesize`` / ``calibrate``); the virtual machines are
    drawn from that calibration's N(identified, covariance) around the calibrated preset the
    controller then uses; the twin itself is measured once (its own devices and noise). Returns
    per result the fraction of twins whose true value lies in their 95 % PS interval.
    """
    from analysis import identification as I
    from analysis.as_built import apply, draw_deviations

    rng = np.random.default_rng(seed)
    inside = {k: [] for k in SPHERE_RESULTS}
    u = {k: [] for k in SPHERE_RESULTS}
    for j in range(int(n_twins)):
        true_m = apply(nominal, draw_deviations(budget, int(rng.integers(2**31))))
        cal = I.calibrate(nominal, I.synthesize(true_m, n_poses, seed=int(rng.integers(2**31)), sigma_tip=sigma_tip),
                          sigma_tip=sigma_tip)
        pop = sphere_task(cal.machine, calibration_deviations(cal, cal.machine, n_virtual, rng), contacts, directions,
                          model, rng, sphere_centre=sphere_centre, sphere_radius=sphere_radius, **kw)
        tw = sphere_task(cal.machine, (pack(true_m) - pack(cal.machine))[None], contacts, directions, model, rng,
                         sphere_centre=sphere_centre, sphere_radius=sphere_radius, **kw)
        for k, dist in pop.distributions.items():
            lo, hi = dist.coverage_interval(tw.results[k][0])
            inside[k].append(lo <= tw.truth[k] <= hi)
            u[k].append(dist.u)
    return {k: {"inside_ps95": float(np.mean(v)), "wilson95": wilson_interval(int(np.sum(v)), len(v)),
                "n_twins": len(v), "median_u_um": float(np.median(u[k]) * 1e6)} for k, v in inside.items()}


# --------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------
def benchmarks(quick: bool = False) -> dict:
    """Virtual machines x 25 sphere touches (measurement + batched fit) per second, against a
    per-trial Python loop (``measure`` for one machine + ``fit_sphere``, the same model; a few
    hundred trials, extrapolated), and the ratio; wall and CPU seconds (the CPU time is what the
    run costs on an idle machine). Prototype preset, table6 deviations, the default scenario's
    device errors, fused estimator weighted by the table6 budget, no per-move drift."""
    from analysis.as_built import draw_deviations
    from analysis.features import iso10360_5_sphere_pattern
    from analysis.machine import load_machine
    from analysis.uncertainty import fused_weights

    m = load_machine("thesis_prototype")
    centre, R = np.array([0.0022, 0.0001, -0.3300]), 0.0125
    rb = m.probe.stylus_ball_radius
    c, nrm = iso10360_5_sphere_pattern(centre, R + rb)
    d = -nrm
    model = DeviceModel(stage_scale=3e-4, per_move_bias=0.5e-6, per_move_sigma=1.25e-6, linearity=400e-6,
                        noise_sigma=50e-6, quantise=True, abbe_offset=0.2e-3, abbe_angle=math.radians(50 / 3600),
                        cosine_angle=math.radians(85 / 3600), pretravel_xy=4e-6, pretravel_z=2e-6,
                        pretravel_variation=1e-6, probe_sigma=0.25e-6, backlash_residual=m.stage.microstep)
    w = fused_weights("table6")
    n = 2000 if quick else 10000
    n_loop = 20 if quick else 200
    dev = draw_deviations("table6", 1, n)
    rng = np.random.default_rng(1)
    sphere_task(m, dev[:50], c, d, model, rng, sphere_centre=centre, sphere_radius=R, weights=w)  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    task = sphere_task(m, dev, c, d, model, rng, sphere_centre=centre, sphere_radius=R, weights=w)
    t_fast, c_fast = time.perf_counter() - t0, time.process_time() - c0

    from analysis.fits import fit_sphere

    surf = SimpleNamespace(kind="sphere", position=list(centre), radius=R, size=[0.0, 0.0, 0.0])
    t0, c0 = time.perf_counter(), time.process_time()
    for j in range(n_loop):  # the same model, one machine at a time
        mj = measure(m, dev[j:j + 1], c, d, model, rng, surface=surf, weights=w)
        fit_sphere(mj.measured[0])
    t_loop, c_loop = time.perf_counter() - t0, time.process_time() - c0
    return {"virtual_machines": float(n), "points": 25.0, "fast_s": t_fast, "fast_cpu_s": c_fast,
            "loop_cpu_s_extrapolated": c_loop / n_loop * n,
            "fast_machines_per_s": n / t_fast, "loop_trials": float(n_loop),
            "loop_machines_per_s": n_loop / t_loop, "loop_s_extrapolated": t_loop / n_loop * n,
            "speedup": (n / t_fast) / (n_loop / t_loop), "ok_fraction": float(task.measurement.ok.mean())}


# --------------------------------------------------------------------------
# The fast path against the full diagram
# --------------------------------------------------------------------------


@dataclass
class ScenarioTask:
    """What the fast path needs of a sphere-job scenario (``scenario_task``)."""

    machine: Machine  # the preset the controller uses
    contacts: np.ndarray  # (P, 3) nominal ball centres
    directions: np.ndarray  # (P, 3) approach directions
    model: DeviceModel
    weights: object  # FusedWeights of the job's estimator
    motion: Motion
    workpiece: object
    sphere_centre: np.ndarray
    sphere_radius: float
    ball_radius: float  # the radius the job's fit compensates
    estimator: str


def same_twin(st: ScenarioTask, deviation, random_seed: int, n: int = 2000, seed: int = 0) -> Measurement:
    """The fast path for one twin: its deviation and its devices' systematic draws (``twin_devices``),
    n repetitions of the per-touch random parts (noise, repeatability, per-move random walk)."""
    return measure(st.machine, np.repeat(np.atleast_2d(deviation), n, axis=0), st.contacts, st.directions, st.model,
                   np.random.default_rng(seed), devices=twin_devices(st.model, random_seed), surface=st.workpiece,
                   motion=st.motion, estimator=st.estimator, weights=st.weights)


def compare_points(diagram_errors, fast: Measurement) -> dict:
    """The diagram's per-point errors (P, 3) against the fast path's for the same twin: z-scores
    against the fast path's per-point spread (its device noise), chi2 per degree of freedom."""
    e = fast.errors[fast.ok]
    mu, sd = e.mean(axis=0), e.std(axis=0, ddof=1)
    z = (np.asarray(diagram_errors, float) - mu) / sd
    return {"chi2_per_dof": float(np.mean(z ** 2)), "max_abs_z": float(np.abs(z).max()),
            "rms_difference_um": float(np.sqrt(np.mean((diagram_errors - mu) ** 2)) * 1e6),
            "rms_systematic_um": float(np.sqrt(np.mean(mu ** 2)) * 1e6),
            "rms_noise_um": float(np.sqrt(np.mean(sd ** 2)) * 1e6), "z": z, "mean_errors": mu}
