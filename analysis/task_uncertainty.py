"""The linear model of the devices' errors of one run, common and independent parts, pure numpy.

Programs state their results' uncertainty with the virtual CMM (``analysis/virtual_cmm.py``,
``diagrams/program_run.py: _task_uncertainty``); this linear model of the same device errors
gives the estimator's weights (``diagrams/job.py: task_error_model``, ``station_weights``) and is
the second implementation the virtual CMM's device-only part is tested against.

A point's covariance from the estimator treats every error source as independent
from point to point. Two of the machine's largest sources are not: the lead-screw
scale error of each stage (one factor per stage, so the error grows with the stage
height above home and is nearly the same for the nearby points of a feature) and
the laser linearity (one smooth curve per sensor, nearly the same at nearby
readings). In sizes and form they mostly cancel; in positions they do not. So the
uncertainty of each evaluated result is estimated by perturbing the measured points
``n_trials`` times with errors drawn from the error model, with those two sources
common to all points of the run, and re-evaluating:

    dz_i  = s_i (z_i - z_min) + e_z           s_i ~ U(+-stage_scale) per stage, e_z ~ N(0, stage_sigma)
    dl_i  = c_i + e_l                          c_i ~ U(+-laser_linearity) per sensor, e_l ~ N(0, laser_sigma)
    dtip  = J_z dz + J_l dl + d (u + e_p)      u ~ U(+-probe_halfwidth) per run, e_p ~ N(0, probe_sigma) per point

(J_z, J_l: the estimator's Jacobian of the tip with respect to the stage heights and
the legs, ``analysis.estimators.jacobian``; d: the approach direction). The mean
pre-travel is a bias a probe qualification removes (the effective ball radius), but
the pre-travel depends on the direction of the touch (the TP8's lobing, its larger
pre-travel in xy than along z): what the qualification on a sphere leaves for the
directions a feature is touched from is one error for all its touches, so ``u`` is
common to the run; only the repeatability is per point. The standard deviation of an evaluation over the trials
is its standard uncertainty.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TaskErrorModel:
    """Error sources of one run (SI: m, or - for the scale factor)."""

    stage_scale: float = 0.0  # bound of each stage's scale error [-], uniform, common to all points
    z_min: float = 0.0  # stage home height [m]: the scale error's lever is z - z_min
    stage_sigma: float = 0.0  # independent stage error per reading [m]
    laser_linearity: float = 0.0  # bound of each sensor's linearity error [m], uniform, common
    laser_sigma: float = 0.0  # independent leg error per reading [m]
    probe_halfwidth: float = 0.0  # pre-travel left by the qualification [m], uniform, common
    probe_sigma: float = 0.0  # probe repeatability [m], per point


def point_perturbations(model: TaskErrorModel, J, z, directions, n_trials: int, rng) -> np.ndarray:
    """(n_trials, N, 3) tip errors of N points drawn from ``model``.

    ``J`` (N, 3, 6): d tip / d (stage heights, legs); ``z`` (N, 3) stage heights [m];
    ``directions`` (N, 3) unit approach directions.
    """
    J = np.asarray(J, float)
    z = np.asarray(z, float)
    d = np.asarray(directions, float)
    n = len(z)
    s = rng.uniform(-1.0, 1.0, (n_trials, 1, 3)) * model.stage_scale
    dz = s * (z - model.z_min)[None] + rng.normal(0.0, 1.0, (n_trials, n, 3)) * model.stage_sigma
    c = rng.uniform(-1.0, 1.0, (n_trials, 1, 3)) * model.laser_linearity
    dl = c + rng.normal(0.0, 1.0, (n_trials, n, 3)) * model.laser_sigma
    e = np.concatenate([dz, dl], axis=2)  # (T, N, 6)
    tip = np.einsum("nij,tnj->tni", J, e)
    p = rng.uniform(-1.0, 1.0, (n_trials, 1, 1)) * model.probe_halfwidth + \
        rng.normal(0.0, 1.0, (n_trials, n, 1)) * model.probe_sigma
    return tip + p * d[None]


def spread(values) -> tuple[float, float]:
    """(standard deviation, mean) of an evaluation over the trials, ignoring failed trials (NaN)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return float("nan"), float("nan")
    return float(np.std(v, ddof=1)), float(np.mean(v))
