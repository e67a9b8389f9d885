"""Uncertainty of the probe tip: analytical model, Monte-Carlo, contributions.

Model (seed 002 Ch. 4.5, with the GUM)
--------------------------------------
The tip is computed by an estimator (``analysis.estimators``) from the stage
readings z_i, the laser readings (legs l_i = r_i + d_i) and the nominal
geometry (pivot lines, beam angles beta). Every budget term perturbs one of the
21 input quantities

    stage_z a,b,c | leg a,b,c | pivot_x/y/z a,b,c | beta ab,bc,ca | tip x,y,z

(the "observation errors": what the estimator is given differs from the truth
by them; the probe adds to the tip). The error model is the estimator's own:
for ``trilateration`` the stage readings are the pivot heights and the betas
do not enter; for ``sequential`` only the stationary stage's reading is used
and the other heights carry the law-of-cosines error of the legs and betas;
``fused`` weights everything by the budget.

Analytical model (AM): covariance S diag(u^2) S^T (thesis eq. 32, GUM 5.1.2),
with S the analytic Jacobian of the estimator (implicit-function derivatives,
``estimators.jacobian``), u the standard uncertainties of the inputs by the
GUM (rectangular +-e: e/sqrt(3); normal U, k: U/k). Per point: covariance,
sigma_x/y/z, sigma_vol = sqrt(trace), e_vol = 3 sigma_vol (the thesis's
volumetric error, Ch. 7.6) and each term's share of sigma_vol^2 (Fig. 59).

Non-linear, non-zero-mean terms. The Abbe error offset*tan(alpha) is linear
to first order (coefficient = offset). The cosine error r (cos(theta) - 1) has
zero first derivative at theta = 0, so the first-order law would drop it. It
is one-sided (<= 0) with a non-zero mean. Following the GUM (3.2.4, 4.1.4:
the input quantity is the error itself, with the expectation and standard
uncertainty of its own distribution) its exact mean and standard deviation are
computed from theta's distribution by quadrature; its standard deviation enters
the covariance like any leg term, and its mean is reported as a bias of the tip
(``bias``), to be applied as a correction (GUM 3.2.3) or, if left uncorrected,
added to the expanded uncertainty. It is a few nanometres for Table 6.

Monte-Carlo (MC), JCGM 101: every term is drawn from its own distribution
(rectangular: uniform in +-e; normal: sigma = U/k; the Abbe and cosine angles
are drawn and pushed through their non-linear formulas), all trials at once as
arrays in chunks of 2^14, through the same non-linear estimator the machine
runs (terms an estimator does not depend on, e.g. beta for trilateration, are
not drawn). Random numbers: numpy's SFC64 generator, one independent
SeedSequence stream per (point, chunk), so results are reproducible from the
seed and independent of the number of threads.
Outputs: mean (bias), covariance, sigmas, probabilistically symmetric coverage
intervals per axis, the radius of the 95 % ball, histograms. Optionally the
adaptive procedure of JCGM 101 7.9.4 (batches of M = max(100/(1-p), 10^4)
trials until twice the standard deviation of the batch results of the mean,
the standard uncertainty and both interval endpoints is below the numerical
tolerance delta = 1/2 10^l of n_dig significant digits, per axis).
"""
from __future__ import annotations

import math
import os
import random
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from analysis import estimators as E
from analysis import kinematics as K
from analysis.budgets import Budget, Term, load_budget
from analysis.machine import Machine, load_machine

VARIABLES = E.VARIABLES + ("tip",)  # 21 inputs, 3 each
NIN = 21
AXES = "xyz"
_AFF_INDEX = {"stage_z": 0, "leg": 3, "pivot_x": 6, "pivot_y": 9, "pivot_z": 12, "beta": 15,
              "abbe": 3, "cosine": 3}
_TIP_INDEX = {"tip_x": 18, "tip_y": 19, "tip_z": 20}


# --------------------------------------------------------------------------
# Nominal configuration of each point
# --------------------------------------------------------------------------
@dataclass
class Nominal:
    points: np.ndarray  # (N, 3) [m]
    z: np.ndarray  # (N, 3) [m]
    legs: np.ndarray  # (N, 3) [m]
    laser: np.ndarray  # (N, 3) [m]
    reachable: np.ndarray  # (N,) bool
    status: np.ndarray  # (N,) str: "ok" or why not


def nominal(machine: Machine, points) -> Nominal:
    """Inverse kinematics and reachability of each point (never raises per point)."""
    pts = np.atleast_2d(np.asarray(points, float))
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3) [m], got shape {pts.shape}")
    finite = np.all(np.isfinite(pts), axis=1)
    safe = np.where(finite[:, None], pts, np.asarray(machine.envelope_centre)[None])
    pose = K.inverse(machine, safe)
    reach = K.reachability(machine, pose)
    status = np.array(["ok" if r else f"outside workspace: {why}" for r, why in zip(reach.reachable, reach.reason)],
                      dtype=object)
    status[~finite] = "invalid point (not a finite number)"
    ok = reach.reachable & finite
    return Nominal(points=pts, z=pose.z, legs=pose.legs, laser=pose.laser, reachable=ok, status=status)


# --------------------------------------------------------------------------
# Budget terms -> input variances and biases
# --------------------------------------------------------------------------
_GL_X, _GL_W = np.polynomial.legendre.leggauss(64)
_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(64)


def _one_minus_cos_moments(term: Term):
    """Mean and standard deviation of c = 1 - cos(theta) per leg, (3,), (3,).

    c = 2 sin^2(theta/2) (no cancellation); exact moments by Gauss quadrature
    over theta's distribution (rectangular: Legendre; normal: Hermite).
    """
    v = term.per_leg()
    mean, sd = np.zeros(3), np.zeros(3)
    for i in range(3):
        if v[i] == 0:
            continue
        if term.distribution == "rectangular":
            th, w = v[i] * _GL_X, _GL_W / 2.0
        else:
            th, w = (v[i] / term.coverage_factor) * _GH_X, _GH_W / math.sqrt(2 * math.pi)
        c = 2.0 * np.sin(th / 2.0) ** 2
        mean[i] = w @ c
        sd[i] = math.sqrt(max(w @ (c - mean[i]) ** 2, 0.0))
    return mean, sd


def term_inputs(budget: Budget, nom: Nominal):
    """Per term: variance (N, 21) and mean (N, 21) of the inputs it perturbs.

    Returns (dict source -> variance array, total mean (N, 21)).
    """
    n = nom.points.shape[0]
    variances = {}
    mean = np.zeros((n, NIN))
    for t in budget.terms:
        V = np.zeros((n, NIN))
        u = t.standard_uncertainty()  # (3,) quantity's own standard uncertainty
        for a in t.affects:
            if a in _TIP_INDEX:
                V[:, _TIP_INDEX[a]] += u[0] ** 2
            elif a == "abbe":
                V[:, 3:6] += (t.offset * u) ** 2  # d(offset tan a)/da = offset at a = 0
            elif a == "cosine":
                m, sd = _one_minus_cos_moments(t)
                r = nom.laser  # (N, 3) the reading this error scales with
                V[:, 3:6] += (r * sd[None]) ** 2
                mean[:, 3:6] += -r * m[None]
            else:
                base = _AFF_INDEX[a]
                V[:, base:base + 3] += u[None] ** 2
        variances[t.source] = V
    return variances, mean


def fused_weights(budget: Budget | str, laser=None) -> E.FusedWeights:
    """FusedWeights (standard uncertainties) from a budget for the fused estimator.

    ``laser`` (N, 3) [m] sets the cosine term's scale (default: 0.12 m).
    """
    budget = load_budget(budget) if not isinstance(budget, Budget) else budget
    lz = np.atleast_2d(np.full(3, 0.12) if laser is None else np.asarray(laser, float))
    nom = Nominal(points=np.zeros((lz.shape[0], 3)), z=np.zeros_like(lz), legs=lz, laser=lz,
                  reachable=np.ones(lz.shape[0], bool), status=np.array(["ok"] * lz.shape[0], object))
    V, _ = term_inputs(budget, nom)
    tot = sum(V.values())
    s = np.sqrt(tot)
    squeeze = (lambda a: a[0]) if laser is None else (lambda a: a)
    return E.FusedWeights(stage_z=squeeze(s[:, 0:3]), leg=squeeze(s[:, 3:6]),
                          pivot=squeeze(np.stack([s[:, 6:9], s[:, 9:12], s[:, 12:15]], axis=-1)),
                          beta=squeeze(s[:, 15:18]), tip=squeeze(s[:, 18:21]))


# --------------------------------------------------------------------------
# Analytical model
# --------------------------------------------------------------------------
@dataclass
class AMResult:
    estimator: str
    budget: str
    points: np.ndarray  # (N, 3) [m]
    status: np.ndarray  # (N,) str
    cov: np.ndarray  # (N, 3, 3) [m^2]
    sigma: np.ndarray  # (N, 3) [m]
    sigma_vol: np.ndarray  # (N,) [m]
    e_vol: np.ndarray  # (N,) [m] = 3 sigma_vol
    bias: np.ndarray  # (N, 3) [m]: expectation of the tip error (cosine term)
    contributions: dict  # source -> (N,) contribution to sigma_vol^2 [m^2]
    contributions_axis: dict  # source -> (N, 3) contribution to sigma_x^2, ... [m^2]
    sensitivity: np.ndarray  # (N, 3, 21) d tip / d inputs


def _variances_18(V_total):
    return np.maximum(V_total[:, :18].T, E._FLOOR_VAR)


def sensitivity(machine: Machine, nom: Nominal, estimator: str, stationary: int = 0,
                weight_var=None) -> np.ndarray:
    """d(tip estimate)/d(inputs), (N, 3, 21); the probe columns are the identity."""
    n = nom.points.shape[0]
    S = np.zeros((n, 3, NIN))
    S[:, :, :18] = E.jacobian(machine, estimator, nom.z, nom.legs, nom.points, stationary=stationary,
                              variances=weight_var)
    S[:, :, 18:] = np.eye(3)[None]
    return S


def analytical(machine: Machine | str, budget: Budget | str, points, estimator: str = "trilateration",
               stationary: int = 0, weights_budget: Budget | str | None = None) -> AMResult:
    """Analytical covariance of the tip for each point (N, 3) [m].

    ``weights_budget``: the budget the fused estimator weights with (default:
    the evaluated budget, i.e. correctly weighted).
    """
    machine = load_machine(machine) if isinstance(machine, str) else machine
    budget = load_budget(budget) if not isinstance(budget, Budget) else budget
    if estimator not in E.ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; known: {', '.join(E.ESTIMATORS)}")
    nom = nominal(machine, points)
    n = nom.points.shape[0]
    ok = nom.reachable
    Vs, mean = term_inputs(budget, nom)
    wv = None
    if estimator == "fused":
        wb = budget if weights_budget is None else (
            load_budget(weights_budget) if not isinstance(weights_budget, Budget) else weights_budget)
        Vw, _ = term_inputs(wb, nom) if wb is not budget else (Vs, None)
        wv = _variances_18(sum(Vw.values()))
    S = np.full((n, 3, NIN), np.nan)
    if ok.any():
        sub = Nominal(nom.points[ok], nom.z[ok], nom.legs[ok], nom.laser[ok], nom.reachable[ok], nom.status[ok])
        with np.errstate(invalid="ignore", divide="ignore"):
            S[ok] = sensitivity(machine, sub, estimator, stationary, None if wv is None else wv[:, ok])
    cov = np.zeros((n, 3, 3))
    contrib, contrib_ax = {}, {}
    with np.errstate(invalid="ignore"):
        for src, V in Vs.items():
            c = np.einsum("nav,nv,nbv->nab", S, V, S)
            cov += c
            contrib[src] = np.trace(c, axis1=1, axis2=2)
            contrib_ax[src] = np.diagonal(c, axis1=1, axis2=2).copy()
        bias = np.einsum("nav,nv->na", S, mean)
    sigma = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    svol = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    status = nom.status.copy()
    bad = ok & ~np.all(np.isfinite(S), axis=(1, 2))
    for i in np.flatnonzero(bad):
        status[i] = (f"singular: the {estimator} estimator is not defined here "
                     "(pivot heights from the law of cosines with level pivots on parallel lines)")
    return AMResult(estimator=estimator, budget=budget.name, points=nom.points, status=status, cov=cov,
                    sigma=sigma, sigma_vol=svol, e_vol=3 * svol, bias=bias, contributions=contrib,
                    contributions_axis=contrib_ax, sensitivity=S)


# --------------------------------------------------------------------------
# Monte-Carlo (JCGM 101)
# --------------------------------------------------------------------------
@dataclass
class _Draw:
    kind: str  # "add" | "abbe" | "cosine"
    target: int  # first input index of 3
    dist: str
    scale: np.ndarray  # (3,) half-width or sigma of the drawn quantity
    offset: float = 0.0


def _plan(budget: Budget, estimator: str):
    """The draws per trial: only non-zero terms that the estimator depends on."""
    plan = []
    for t in budget.terms:
        if t.is_zero():
            continue
        v = t.per_leg()
        scale = v if t.distribution == "rectangular" else v / t.coverage_factor
        for a in t.affects:
            if a == "beta" and estimator == "trilateration":
                continue  # the trilateration does not use the beam angles
            if a in _TIP_INDEX:
                plan.append(_Draw("tip", _TIP_INDEX[a], t.distribution, np.full(1, scale[0])))
            elif a == "abbe":
                plan.append(_Draw("abbe", 3, t.distribution, scale, t.offset))
            elif a == "cosine":
                plan.append(_Draw("cosine", 3, t.distribution, scale))
            else:
                plan.append(_Draw("add", _AFF_INDEX[a], t.distribution, scale))
    return plan


def _tan(x, bound):
    """tan of angles |x| <= bound: x + x^3/3 below 1e-3 rad (relative error < 2e-13), else np.tan."""
    if bound < 1e-3:
        x2 = x * x
        x2 *= 1.0 / 3.0
        x2 += 1.0
        x2 *= x
        return x2
    return np.tan(x)


def _one_minus_cos(x, bound):
    """1 - cos(x) for |x| <= bound without cancellation: x^2/2 - x^4/24 below 1e-3 rad
    (relative error < 3e-15), else 2 sin^2(x/2)."""
    if bound < 1e-3:
        x2 = x * x
        t = x2 * (-1.0 / 24.0)
        t += 0.5
        t *= x2
        return t
    s = np.sin(0.5 * x)
    return 2.0 * s * s


class _Sampler:
    """Draws the 21 input errors for a chunk of trials (buffers reused per call).

    All rectangular rows come from one ``rng.random`` call and all normal rows
    from one ``rng.standard_normal`` call. A rectangular draw e (2u - 1) is
    written as 2e u into its input row, and the constant -e is folded into
    ``offset`` (added once to the nominal values by ``tip_errors``), which
    saves passes over the arrays. The Abbe and cosine rows go through their
    non-linear formulas.
    """

    def __init__(self, plan, laser):
        self.rows = []  # (dist, kind, target, scale, extra)
        for p in plan:
            for i in range(p.scale.size):
                if p.scale[i] == 0:
                    continue
                tgt = p.target + (i if p.kind in ("add", "abbe", "cosine") else 0)
                extra = p.offset if p.kind == "abbe" else (float(laser[i]) if p.kind == "cosine" else 1.0)
                self.rows.append((p.dist, p.kind, tgt, float(p.scale[i]), extra))
        # linear rows first, then the non-linear ones
        self.rows.sort(key=lambda r: r[1] in ("abbe", "cosine"))
        self.nrect = sum(r[0] == "rectangular" for r in self.rows)
        self.nnorm = len(self.rows) - self.nrect
        self.offset = np.zeros(NIN)
        for dist, kind, tgt, e, _ in self.rows:
            if dist == "rectangular" and kind in ("add", "tip"):
                self.offset[tgt] -= e
        self.n = 0

    def draw(self, rng, n):
        if n != self.n:
            self.U = np.empty((self.nrect, n))
            self.Z = np.empty((self.nnorm, n))
            self.d = np.zeros((NIN, n))
            self.tmp = np.empty(n)
            self.n = n
        d = self.d
        if self.nrect:
            rng.random(out=self.U)
        if self.nnorm:
            rng.standard_normal(out=self.Z)
        written = set()
        ir = iz = 0
        for dist, kind, tgt, e, extra in self.rows:
            if dist == "rectangular":
                x = self.U[ir]
                ir += 1
            else:
                x = self.Z[iz]
                iz += 1
            rect = dist == "rectangular"
            if kind in ("add", "tip"):
                out = d[tgt] if tgt not in written else x
                np.multiply(x, 2 * e if rect else e, out=out)
                if out is x:
                    d[tgt] += x
            else:
                if rect:
                    x *= 2 * e
                    x -= e
                else:
                    x *= e
                bound = e * (1.0 if rect else 8.0)  # a normal draw beyond 8 sigma is not expected
                val = _tan(x, bound) if kind == "abbe" else _one_minus_cos(x, bound)
                coef = extra if kind == "abbe" else -extra
                if tgt in written:
                    np.multiply(val, coef, out=self.tmp)
                    d[tgt] += self.tmp
                else:
                    np.multiply(val, coef, out=d[tgt])
            written.add(tgt)
        return d


def tip_errors(machine: Machine, estimator: str, z0, l0, tip0, d, stationary: int = 0, weight_var=None,
               offset=None):
    """Non-linear tip error (3, n) for input errors d (21, n) (+ ``offset`` (21,)) at one point.

    The estimator is given z0 + d_stage, l0 + d_leg, the pivot offsets d_pivot
    and beam angles beta + d_beta (its assumed geometry), exactly as the
    machine would compute; the probe error is added. Returns (error, ok).
    """
    G, H = machine.G, machine.H
    off = np.zeros(NIN) if offset is None else offset
    z0 = z0 + off[0:3]
    zm = z0[:, None] + d[0:3]
    lm = (l0 + off[3:6])[:, None] + d[3:6]
    eps = d[6:15].reshape(3, 3, -1).transpose(1, 0, 2)  # (3 legs, 3 xyz, n) view
    G = G + off[6:15].reshape(3, 3).T
    beta0 = E.betas(machine) + off[15:18]
    tip0 = tip0 - off[18:21]
    if estimator == "trilateration":
        # P = G + eps + H (z0 + dz) with the constant part summed once
        P = (G + H * z0[:, None])[..., None] + eps + H[..., None] * d[0:3][:, None, :]
        tip, ok = K._trilat_c(P, lm)
    elif estimator == "sequential":
        beta = beta0[:, None] + d[15:18]
        Ge = G[..., None] + eps
        zs, ok = K._sequential_c(Ge, H, np.cos(beta), stationary, zm[stationary], lm, zm)
        tip, ok_t = K._trilat_c(Ge + H[..., None] * zs[:, None, :], lm)
        ok &= ok_t
    elif estimator == "fused":
        beta = beta0[:, None] + d[15:18]
        # tol 1e-13 m: the iteration's own error is far below any budget's sigma
        _, tip, ok, _, _ = E._fused_c(machine.G, H, beta, zm, lm, weight_var,
                                      eps_obs=eps + off[6:15].reshape(3, 3).T[..., None], tol=1e-13, chi2=False)
    else:
        raise ValueError(f"unknown estimator {estimator!r}")
    return tip - tip0[:, None] + d[18:21], ok


@dataclass
class MCResult:
    estimator: str
    budget: str
    points: np.ndarray
    status: np.ndarray
    trials: np.ndarray  # (N,) int
    mean: np.ndarray  # (N, 3) [m] (bias of the estimate)
    cov: np.ndarray  # (N, 3, 3) [m^2]
    sigma: np.ndarray  # (N, 3)
    sigma_vol: np.ndarray  # (N,)
    e_vol: np.ndarray  # (N,)
    coverage: float
    interval: np.ndarray  # (N, 3, 2) [m] probabilistically symmetric coverage interval of the error
    radius: np.ndarray  # (N,) [m] radius of the ball about the mean holding `coverage` of the trials
    ok_fraction: np.ndarray  # (N,) share of trials the estimator solved without clamping
    histograms: list = field(default_factory=list)  # per point: (edges (3, B+1), counts (3, B)) or None
    seconds: float = 0.0


class Progress:
    """A simple stderr progress line."""

    def __init__(self, total: int, label: str = "mc", stream=None, every: float = 0.5):
        self.total, self.label, self.stream, self.every = max(total, 1), label, stream or sys.stderr, every
        self.done, self.t0, self.last = 0, time.perf_counter(), 0.0

    def __call__(self, inc: int, note: str = ""):
        self.done += inc
        now = time.perf_counter()
        if now - self.last >= self.every or self.done >= self.total:
            self.last = now
            el = now - self.t0
            frac = min(self.done / self.total, 1.0)
            eta = el / frac - el if frac > 0 else float("nan")
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r[{self.label}] [{bar:<30}] {100 * frac:5.1f}% {self.done:.3g} trials "
                              f"{el:6.1f} s eta {eta:5.1f} s {note}   ")
            if self.done >= self.total:
                self.stream.write("\n")
            self.stream.flush()

    def finish(self):
        if self.done < self.total:
            self.total = self.done
            self.last = 0.0
            self(0, "done")


def _tolerance(u: float, digits: int) -> float:
    """JCGM 101 7.9.2: u = c 10^l with c of `digits` digits -> delta = 10^l / 2."""
    if not (u > 0) or not math.isfinite(u):
        return math.inf
    l = math.floor(math.log10(u)) - (digits - 1)
    return 0.5 * 10.0 ** l


class _Moments:
    """Streaming mean and covariance (Chan et al. pairwise update)."""

    def __init__(self):
        self.n, self.mean, self.M2 = 0, np.zeros(3), np.zeros((3, 3))

    def add(self, x):  # x (3, m)
        mu = x.mean(axis=1)
        c = x - mu[:, None]
        self.combine(x.shape[1], mu, c @ c.T)

    def combine(self, m, mu, M2):
        if m == 0:
            return
        delta = mu - self.mean
        n = self.n + m
        self.mean = self.mean + delta * (m / n)
        self.M2 = self.M2 + M2 + np.outer(delta, delta) * (self.n * m / n)
        self.n = n

    def cov(self):
        return self.M2 / max(self.n - 1, 1)


def _quantiles_inplace(x, probs):
    """np.quantile(x, probs) (linear interpolation) by one in-place partition of the 1-D array x."""
    n = x.size
    pos = [(n - 1) * p for p in probs]
    ks = sorted({min(int(math.floor(h)) + j, n - 1) for h in pos for j in (0, 1)})
    x.partition(ks)
    out = []
    for h in pos:
        k = int(math.floor(h))
        lo, hi = float(x[k]), float(x[min(k + 1, n - 1)])
        out.append(lo + (h - k) * (hi - lo))
    return out


def _chunk_rng(seed: int, point: int, k: int) -> np.random.Generator:
    """Independent stream per (point, chunk): results do not depend on workers or other points."""
    return np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(point, k))))


def monte_carlo(machine: Machine | str, budget: Budget | str, points, estimator: str = "trilateration",
                trials: int = 10**6, adaptive: bool = False, seed: int = 20140101, chunk: int = 1 << 14,
                coverage: float = 0.95, digits: int = 2, max_trials: int = 10**7, batch: int | None = None,
                stationary: int = 0, weights_budget: Budget | str | None = None, bins: int = 0,
                workers: int | None = None, progress: bool | Progress = False) -> MCResult:
    """Monte-Carlo propagation (JCGM 101) through the non-linear estimator.

    ``trials`` per point (fixed), or with ``adaptive`` the JCGM 101 7.9.4
    procedure in batches of ``batch`` (default max(100/(1-p), 10^4)) up to
    ``max_trials``. Random numbers: SFC64 generators, one independent stream
    per (point, chunk) from SeedSequence(seed), so a result depends only on
    the seed and the chunk size, not on the other points or on ``workers``
    (threads, default min(2, cpu count); numpy releases the GIL in its array loops).
    ``bins`` > 0 keeps a histogram per point. Trials the estimator could not
    solve without clamping (``ok`` False, e.g. a negative discriminant in the
    sequential estimator, clamped as the machine would) are kept and counted
    in ``ok_fraction``.
    """
    t_start = time.perf_counter()
    machine = load_machine(machine) if isinstance(machine, str) else machine
    budget = load_budget(budget) if not isinstance(budget, Budget) else budget
    if estimator not in E.ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; known: {', '.join(E.ESTIMATORS)}")
    if not 0 < coverage < 1:
        raise ValueError(f"coverage probability must be in (0, 1), got {coverage}")
    if not adaptive and trials < 2:
        raise ValueError(f"trials must be >= 2, got {trials}")
    nom = nominal(machine, points)
    n = nom.points.shape[0]
    plan = _plan(budget, estimator)
    wv_all = None
    if estimator == "fused":
        wb = budget if weights_budget is None else (
            load_budget(weights_budget) if not isinstance(weights_budget, Budget) else weights_budget)
        Vw, _ = term_inputs(wb, nom)
        wv_all = _variances_18(sum(Vw.values()))  # (18, N)
    if batch is None:
        batch = max(int(math.ceil(100 / (1 - coverage))), 10**4)
    if adaptive:
        chunk = min(chunk, batch)
    if estimator == "fused":
        chunk = min(chunk, 1 << 13)
    plo, phi = (1 - coverage) / 2, 1 - (1 - coverage) / 2
    out = dict(trials=np.zeros(n, int), mean=np.full((n, 3), np.nan), cov=np.full((n, 3, 3), np.nan),
               interval=np.full((n, 3, 2), np.nan), radius=np.full(n, np.nan), okf=np.full(n, np.nan))
    hists = [None] * n
    todo = np.flatnonzero(nom.reachable)
    if isinstance(progress, Progress):
        prog = progress
    elif progress:
        prog = Progress(len(todo) * (max_trials if adaptive else trials), label=f"mc {estimator}")
    else:
        prog = None
    if workers is None or workers <= 0:
        workers = min(2, os.cpu_count() or 1)
    local = threading.local()
    pool = ThreadPoolExecutor(max_workers=workers) if workers > 1 else None

    def chunk_task(idx, k, c, store, offset):
        sampler = getattr(local, "samplers", {}).get(idx)
        if sampler is None:
            local.samplers = {idx: _Sampler(plan, nom.laser[idx])}
            sampler = local.samplers[idx]
        wv = None if wv_all is None else wv_all[:, idx:idx + 1]
        d = sampler.draw(_chunk_rng(seed, int(idx), k), c)
        err, ok = tip_errors(machine, estimator, nom.z[idx], nom.legs[idx], nom.points[idx], d, stationary, wv,
                             sampler.offset)
        store[:, offset:offset + c] = err
        mu = err.mean(axis=1)
        cen = err - mu[:, None]
        return c, mu, cen @ cen.T, int(ok.sum())

    try:
        for count, idx in enumerate(todo):
            mom = _Moments()
            nok = 0
            note = f"point {count + 1}/{len(todo)}"

            def run(m, k0, store, offset):
                nonlocal nok
                sizes = [min(chunk, m - s) for s in range(0, m, chunk)]
                offs = np.cumsum([0] + sizes[:-1]) + offset
                args = [(idx, k0 + q, c, store, o) for q, (c, o) in enumerate(zip(sizes, offs))]
                results = pool.map(lambda a: chunk_task(*a), args) if pool else (chunk_task(*a) for a in args)
                for c, mu, M2, okc in results:
                    mom.combine(c, mu, M2)
                    nok += okc
                    if prog is not None:
                        prog(c, note)
                return len(sizes)

            if not adaptive:
                store = np.empty((3, int(trials)), np.float32)
                run(int(trials), 0, store, 0)
            else:
                stores, batch_stats, k = [], [], 0
                while True:
                    st = np.empty((3, batch), np.float32)
                    k += run(batch, k, st, 0)
                    stores.append(st)
                    q = np.quantile(st, [plo, phi], axis=1)
                    batch_stats.append(np.stack([st.mean(axis=1, dtype=float), st.std(axis=1, ddof=1, dtype=float),
                                                 q[0], q[1]]))  # (4 quantities, 3 axes)
                    h = len(batch_stats)
                    if h < 2:
                        continue
                    sd = np.array(batch_stats).std(axis=0, ddof=1) / math.sqrt(h)  # (4, 3)
                    delta = np.array([_tolerance(u, digits) for u in np.sqrt(np.diag(mom.cov()))])
                    if np.all(2 * sd <= delta[None]) or mom.n + batch > max_trials:
                        break
                store = np.concatenate(stores, axis=1)
                del stores
                if prog is not None:  # the bar was sized for max_trials
                    prog.total -= max_trials - mom.n
                    prog(0, note)
            out["trials"][idx] = mom.n
            out["mean"][idx] = mom.mean
            out["cov"][idx] = mom.cov()
            if bins:
                edges = np.stack([np.histogram_bin_edges(store[a], bins=bins) for a in range(3)])
                counts = np.stack([np.histogram(store[a], bins=edges[a])[0] for a in range(3)])
                hists[idx] = (edges, counts)
            mu32 = mom.mean.astype(np.float32)
            r2 = np.zeros(store.shape[1], np.float32)
            for a in range(3):
                cen = store[a] - mu32[a]
                cen *= cen
                r2 += cen
            out["radius"][idx] = math.sqrt(_quantiles_inplace(r2, [coverage])[0])
            for a in range(3):  # partitions the stored samples in place (their order is not needed)
                out["interval"][idx, a] = _quantiles_inplace(store[a], [plo, phi])
            out["okf"][idx] = nok / mom.n
            del store, cen, r2
    finally:
        if pool is not None:
            pool.shutdown()
    if prog is not None and not isinstance(progress, Progress):
        prog.finish()
    cov = out["cov"]
    with np.errstate(invalid="ignore"):
        sigma = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
        svol = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    return MCResult(estimator=estimator, budget=budget.name, points=nom.points, status=nom.status.copy(),
                    trials=out["trials"], mean=out["mean"], cov=cov, sigma=sigma, sigma_vol=svol, e_vol=3 * svol,
                    coverage=coverage, interval=out["interval"], radius=out["radius"], ok_fraction=out["okf"],
                    histograms=hists, seconds=time.perf_counter() - t_start)


# --------------------------------------------------------------------------
# The thesis's way: a plain per-trial Python loop (for the benchmark only)
# --------------------------------------------------------------------------
def plain_loop_mc(machine: Machine, budget: Budget, point, trials: int = 20000, seed: int = 1):
    """Per-trial scalar Python loop (as Appendix B-5 does), trilateration, all sources.

    Returns (sigma (3,), seconds). Same model as ``monte_carlo``; slow on purpose.
    """
    rnd = random.Random(seed)
    nom = nominal(machine, np.atleast_2d(point))
    z0, l0, r0, t0 = nom.z[0], nom.legs[0], nom.laser[0], nom.points[0]
    G, H = machine.G.tolist(), machine.H.tolist()
    terms = [(t, a) for t in budget.terms if not t.is_zero() for a in t.affects if a != "beta"]
    t_start = time.perf_counter()
    s1 = [0.0, 0.0, 0.0]
    s2 = [0.0, 0.0, 0.0]
    for _ in range(trials):
        dz = [0.0] * 3
        dl = [0.0] * 3
        de = [[0.0] * 3 for _ in range(3)]
        dt = [0.0] * 3
        for t, a in terms:
            for i in range(3):
                v = t.values[i] if t.values else t.value
                x = rnd.uniform(-v, v) if t.distribution == "rectangular" else rnd.gauss(0.0, v / t.coverage_factor)
                if a == "stage_z":
                    dz[i] += x
                elif a == "leg":
                    dl[i] += x
                elif a in ("pivot_x", "pivot_y", "pivot_z"):
                    de[i]["xyz".index(a[-1])] += x
                elif a == "abbe":
                    dl[i] += t.offset * math.tan(x)
                elif a == "cosine":
                    dl[i] += r0[i] * (math.cos(x) - 1.0)
                elif a in _TIP_INDEX and i == 0:
                    dt["xyz".index(a[-1])] += x
        P = [[G[i][c] + de[i][c] + (z0[i] + dz[i]) * H[i][c] for c in range(3)] for i in range(3)]
        l = [l0[i] + dl[i] for i in range(3)]
        pa, pb, pc = P
        ab = [pb[c] - pa[c] for c in range(3)]
        d = math.sqrt(sum(v * v for v in ab))
        ex = [v / d for v in ab]
        ac = [pc[c] - pa[c] for c in range(3)]
        ii = sum(ex[c] * ac[c] for c in range(3))
        tt = [ac[c] - ii * ex[c] for c in range(3)]
        j = math.sqrt(sum(v * v for v in tt))
        ey = [v / j for v in tt]
        ez = [ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2], ex[0] * ey[1] - ex[1] * ey[0]]
        x = (l[0] ** 2 - l[1] ** 2 + d * d) / (2 * d)
        y = (l[0] ** 2 - l[2] ** 2 + ii * ii + j * j - 2 * ii * x) / (2 * j)
        h = math.sqrt(max(l[0] ** 2 - x * x - y * y, 0.0)) * (-1.0 if ez[2] > 0 else 1.0)
        for c in range(3):
            e = pa[c] + x * ex[c] + y * ey[c] + h * ez[c] - t0[c] + dt[c]
            s1[c] += e
            s2[c] += e * e
    secs = time.perf_counter() - t_start
    sigma = np.sqrt([(s2[c] - s1[c] ** 2 / trials) / (trials - 1) for c in range(3)])
    return sigma, secs


# --------------------------------------------------------------------------
# Budget comparison (Table 8) and benchmarks
# --------------------------------------------------------------------------
def compare_budgets(machine: Machine | str, budgets, estimators=("trilateration",), method: str = "am",
                    point=None, trials: int = 10**6, seed: int = 20140101, stationary: int = 0,
                    progress: bool = False) -> list[dict]:
    """AM (and/or MC) sigmas at one point (default: machine.envelope_centre) per budget and estimator."""
    machine = load_machine(machine) if isinstance(machine, str) else machine
    pt = np.asarray(machine.envelope_centre if point is None else point, float)[None]
    rows = []
    for b in budgets:
        bud = load_budget(b) if not isinstance(b, Budget) else b
        for est in estimators:
            row = {"budget": bud.name, "estimator": est}
            if method in ("am", "both"):
                am = analytical(machine, bud, pt, est, stationary)
                row.update(am_sigma=am.sigma[0], am_sigma_vol=am.sigma_vol[0], am_e_vol=am.e_vol[0],
                           am_status=am.status[0])
            if method in ("mc", "both"):
                mc = monte_carlo(machine, bud, pt, est, trials=trials, seed=seed, stationary=stationary,
                                 progress=progress)
                row.update(mc_sigma=mc.sigma[0], mc_sigma_vol=mc.sigma_vol[0], mc_e_vol=mc.e_vol[0],
                           mc_ok_fraction=mc.ok_fraction[0])
            rows.append(row)
    return rows


def benchmarks(quick: bool = False, workers: int = 1) -> dict:
    """Performance figures (for ``microcmm bench``); quick=True shrinks the runs ~10x.

    Keys (wall-clock; the machine is shared, so ``load_average`` is reported too):
    mc_trials_per_s (trilateration, table6, all sources, one point, 3e6 trials),
    mc_trials_per_s_2_workers, mc_30pts_seconds (30 envelope points x 1e6 trials),
    am_1e4_seconds (and per estimator), plain_loop_trials_per_s (the thesis's
    per-trial Python loop), vectorised_over_plain_loop, and the sequential and
    fused MC throughputs.
    """
    machine = load_machine("thesis_prototype")
    budget = load_budget("table6")
    c = np.asarray(machine.envelope_centre)
    res = {"load_average_1min": os.getloadavg()[0], "workers": workers}
    monte_carlo(machine, budget, c[None], trials=10**5)  # warm up
    n1 = 3 * 10**5 if quick else 3 * 10**6
    for w, key in ((workers, "mc_trials_per_s"), (2, "mc_trials_per_s_2_workers")):
        t = time.perf_counter()
        monte_carlo(machine, budget, c[None], trials=n1, workers=w)
        res[key] = n1 / (time.perf_counter() - t)
    res["mc_trials"] = n1
    rng = np.random.default_rng(5)
    pts = c[None] + (rng.random((30, 3)) - 0.5) * machine.envelope_size
    per = 10**5 if quick else 10**6
    t = time.perf_counter()
    monte_carlo(machine, budget, pts, trials=per, workers=workers)
    res["mc_30pts_trials_per_point"] = per
    res["mc_30pts_seconds"] = time.perf_counter() - t
    pts4 = c[None] + (rng.random((10**4, 3)) - 0.5) * machine.envelope_size
    analytical(machine, budget, pts4[:100])
    for est in E.ESTIMATORS:
        t = time.perf_counter()
        analytical(machine, budget, pts4, est)
        res["am_1e4_seconds" + ("" if est == "trilateration" else f"_{est}")] = time.perf_counter() - t
    res["am_points_per_s"] = 10**4 / res["am_1e4_seconds"]
    nloop = 5000 if quick else 20000
    _, secs = plain_loop_mc(machine, budget, c, trials=nloop)
    res["plain_loop_trials"] = nloop
    res["plain_loop_trials_per_s"] = nloop / secs
    res["vectorised_over_plain_loop"] = res["mc_trials_per_s"] / res["plain_loop_trials_per_s"]
    nf = 10**5 if quick else 10**6
    for est in ("sequential", "fused"):
        t = time.perf_counter()
        monte_carlo(machine, budget, c[None], est, trials=nf, workers=workers)
        res[f"mc_{est}_trials_per_s"] = nf / (time.perf_counter() - t)
    return res
