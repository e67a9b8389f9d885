"""Parameter identification and calibration (thesis Ch. 6), by least squares.

Data: poses at which the machine's own readings (stage heights s_i, laser
readings r_i) were recorded together with the tip measured by a master CMM in
the machine frame (thesis Ch. 6.2: a Mitutoyo Bright Apex 710, 5 um volumetric).

Parameters (21): per pivot line (g_i, h_i, m_i, n_i); the beam angles
beta_ab, beta_bc, beta_ca; the dead distances d_i; and a zero offset o_i per stage
(pivot height z_i = s_i + o_i, ``PivotLine.o``: part of the identified machine, so the
calibrated preset runs wherever a preset runs). Residuals per pose (6):
  - tip: the master tip minus the tip trilaterated from the model's pivots
    P_i(s_i + o_i) and legs r_i + d_i (3, in metres);
  - rigidity: the cosine of the angle between (P_i - T) and (P_j - T) at the
    master tip T minus cos beta_ij (3, scaled by a nominal leg length to metres).
Each pose's tip residual is whitened by its covariance sigma_tip^2 I +
sigma_laser^2 S S^T (S: tip motion per leg error), the rigidity residuals by
sigma_tip; solved with scipy's trust-region least squares. The parameter covariance is
sigma^2 (J^T W J)^-1 at the solution; its condition number and the correlation
matrix say what the data can and cannot separate.
"""
import copy
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from analysis import kinematics as K
from analysis.machine import Machine

PARAM_NAMES = ([f"{k}_{leg}" for leg in "abc" for k in ("g", "h", "m", "n")]
               + ["beta_ab", "beta_bc", "beta_ca"] + [f"d_{leg}" for leg in "abc"]
               + [f"o_{leg}" for leg in "abc"])


@dataclass
class CalibrationData:
    """N poses: stage readings s (N,3) [m], laser readings r (N,3) [m], master tip (N,3) [m]."""

    stage: np.ndarray
    laser: np.ndarray
    tip: np.ndarray

    def __post_init__(self):
        for name in ("stage", "laser", "tip"):
            a = np.asarray(getattr(self, name), float)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"calibration data '{name}' must have shape (N, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"calibration data '{name}' contains non-finite values")
            setattr(self, name, a)
        if not (len(self.stage) == len(self.laser) == len(self.tip)):
            raise ValueError("calibration data: stage, laser and tip must have the same number of poses")
        if len(self.stage) < 4:
            raise ValueError(f"calibration needs at least 4 poses (21 parameters, 6 residuals each); got {len(self.stage)}")


@dataclass
class CalibrationResult:
    machine: Machine  # the identified machine, stage offsets included (PivotLine.o)
    params: np.ndarray  # (21,)
    sigma: np.ndarray  # standard uncertainty of each parameter (21,)
    correlation: np.ndarray  # (21, 21)
    condition_number: float
    residual_rms_tip: float  # [m]
    residual_rms_angle: float  # [m] (scaled cosine)
    fixed: list  # names held fixed (not identifiable with these data)
    names: tuple = tuple(PARAM_NAMES)
    chi2: float = float("nan")  # sum of the squared whitened residuals at the solution
    dof: int = 0  # residuals minus free parameters (artefact_calibration.chi2_test_value(chi2, dof))


def covariance(result: CalibrationResult, birge: bool = False) -> np.ndarray:
    """(21, 21) covariance of the identified parameters (fixed ones: zero rows and columns).

    ``birge``: scaled by chi2 / dof when that exceeds 1 (the residuals larger than the stated
    sigmas say: the misfit is not noise alone), so that the stated geometry is not over-trusted.
    """
    sig = np.asarray(result.sigma, float)
    c = np.nan_to_num(np.asarray(result.correlation, float)) * np.outer(sig, sig)
    c = 0.5 * (c + c.T)
    if birge and getattr(result, "dof", 0) > 0 and np.isfinite(result.chi2):
        c = c * max(1.0, float(result.chi2) / float(result.dof))
    return c


def pack(machine: Machine) -> np.ndarray:
    """The machine's 21 geometric parameters in ``PARAM_NAMES`` order [m, -, rad]."""
    p = []
    for line in machine.pivot_lines:
        p += [line.g, line.h, line.m, line.n]
    p += [machine.beta_ab, machine.beta_bc, machine.beta_ca]
    p += list(machine.dead_distance)
    p += [line.o for line in machine.pivot_lines]
    return np.array(p, float)


def unpack(machine: Machine, p) -> Machine:
    """A copy of ``machine`` carrying the 21 parameters ``p`` (lines, angles, dead distances, stage offsets)."""
    m = copy.deepcopy(machine)
    for i, line in enumerate(m.pivot_lines):
        line.g, line.h, line.m, line.n = (float(v) for v in p[4 * i:4 * i + 4])
        line.o = float(p[18 + i])
    m.beta_ab, m.beta_bc, m.beta_ca = (float(v) for v in p[12:15])
    m.dead_distance = [float(v) for v in p[15:18]]
    for attr in ("_ref_R_cache",):
        if hasattr(m, attr):
            object.__delattr__(m, attr)
    return m


def _residuals(p, base: Machine, data: CalibrationData, Winv, w_ang: float, scale: float):
    m = unpack(base, p)
    P = K.pivot_points(m, data.stage)
    legs = data.laser + p[15:18][None]
    tip, _ = K.trilaterate(P, legs)
    r_tip = np.einsum("nij,nj->ni", Winv, data.tip - tip)
    v = P - data.tip[:, None, :]
    v = v / np.linalg.norm(v, axis=2, keepdims=True)
    cb = np.cos(p[12:15])
    r_ang = np.column_stack([np.sum(v[:, i] * v[:, j], axis=1) - cb[k] for k, (i, j) in enumerate(K.PAIRS)])
    return np.concatenate([r_tip.ravel(), (r_ang * scale * w_ang).ravel()])


# Held at nominal by default: the pivot-line slopes (see ``calibrate``).
DEFAULT_FIX = ("h_a", "h_b", "h_c", "n_a", "n_b", "n_c")


def calibrate(nominal: Machine, data: CalibrationData, sigma_tip: float = 2e-6, sigma_laser: float = 20e-6,
              fix=DEFAULT_FIX) -> CalibrationResult:
    """Identify the machine's parameters from calibration poses.

    ``sigma_tip``: standard uncertainty of the master CMM per axis [m];
    ``sigma_laser``: of a laser reading [m] (sets the weight of the rigidity
    residuals). ``fix``: parameter names held at their nominal values. The line
    slopes are fixed by default: over a stage travel of a few cm they are poorly
    separated from the offsets (Ch. 6.2.2 identifies them separately, by
    measuring reference balls along the travel); pass ``fix=()`` to free them.
    """
    unknown = [f for f in fix if f not in PARAM_NAMES]
    if unknown:
        raise ValueError(f"calibrate: unknown parameter(s) to fix {unknown}; known: {PARAM_NAMES}")
    p0 = pack(nominal)
    free = np.array([n not in fix for n in PARAM_NAMES])
    scale = float(np.mean(nominal.d) + nominal.laser.measuring_range / 2)
    pose = K.inverse(nominal, data.tip)
    S = K.tip_sensitivity_to_legs(pose)
    C = sigma_tip**2 * np.eye(3)[None] + sigma_laser**2 * np.einsum("nij,nkj->nik", S, S)
    Winv = np.linalg.inv(np.linalg.cholesky(C))  # whitening per pose
    w_ang = 1 / sigma_tip

    def f(x):
        p = p0.copy()
        p[free] = x
        return _residuals(p, nominal, data, Winv, w_ang, scale)

    sol = least_squares(f, p0[free], x_scale=1e-4, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=5000)
    p = p0.copy()
    p[free] = sol.x
    J = sol.jac
    dof = max(1, J.shape[0] - J.shape[1])
    s2 = max(1.0, 2 * sol.cost / dof)  # inflate by the residual if the weights were optimistic
    JTJ = J.T @ J
    cov_free = np.linalg.pinv(JTJ) * s2
    sig = np.zeros(len(PARAM_NAMES))
    sig[free] = np.sqrt(np.diag(cov_free))
    corr = np.eye(len(PARAM_NAMES))
    d = np.sqrt(np.diag(cov_free))
    corr_free = cov_free / np.outer(d, d)
    corr[np.ix_(free, free)] = corr_free
    ev = np.linalg.eigvalsh(JTJ)
    res = f(sol.x)
    n = len(data.tip)
    P = K.pivot_points(unpack(nominal, p), data.stage)
    r_tip = data.tip - K.trilaterate(P, data.laser + p[15:18][None])[0]
    r_ang = res[3 * n:] / w_ang
    return CalibrationResult(
        machine=unpack(nominal, p), params=p, sigma=sig, correlation=corr,
        condition_number=float(np.sqrt(ev.max() / max(ev.min(), 1e-300))),
        residual_rms_tip=float(np.sqrt(np.mean(r_tip**2))), residual_rms_angle=float(np.sqrt(np.mean(r_ang**2))),
        fixed=list(fix), chi2=float(2 * sol.cost), dof=int(J.shape[0] - J.shape[1]))


def synthesize(true_machine: Machine, n_poses: int, seed: int = 0, sigma_tip: float = 2e-6,
               sigma_laser: float = 20e-6) -> CalibrationData:
    """Calibration poses spread over the work envelope, observed with noise.

    The truth is ``true_machine`` (its stage offsets included); the master tip
    carries N(0, sigma_tip) per axis and each laser reading N(0, sigma_laser).
    """
    rng = np.random.default_rng(seed)
    c = np.asarray(true_machine.envelope_centre)
    tips = c + rng.uniform(-0.5, 0.5, (n_poses, 3)) * true_machine.envelope_size
    pose = K.inverse(true_machine, tips)
    if not K.reachability(true_machine, pose).reachable.all():
        raise ValueError("synthesize: some calibration poses are not reachable on the true machine")
    stage = pose.z
    laser = pose.laser + rng.normal(0, sigma_laser, pose.laser.shape)
    return CalibrationData(stage=stage, laser=laser, tip=tips + rng.normal(0, sigma_tip, tips.shape))
