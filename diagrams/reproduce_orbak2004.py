"""Reproduction of seed 000 (Orbak, ACC 2004) as Drake diagrams: cases, figures, metrics.

``reproduce(out_dir)`` runs the paper's cases with its gains (Gamma, lambda = 50,
K_d = 20 I, q_d = (sin 4t, 0, sin 3t), D = 10, k_d phi = D; x_d = sin^2 t for the
single-input case), writes PNG figures like the paper's Figs 3-10 and ``metrics.json``.

The paper gives no initial state and no initial estimates; both are explicit
configuration here (``InitialConfig``) and every case names its choice.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from analysis import cmm_drive as cd
from systems import adaptive_control as ac

PAPER_GAMMA = (10.0, 2.0, 4.0, 5.0, 5.0, 2.0, 9.0, 7.0, 10.0, 11.0)  # section IV.A
PAPER_LAMBDA = 50.0    # 1/s
PAPER_KD = 20.0        # N s/m (and N m s for theta), K_d = 20 I
PAPER_D = 10.0         # N, disturbance bound of section IV.B

# Single-input gains (ours; the paper prints none and says only that they are "very
# high"). Picked from a sweep over lambda in {5, 10, 20} 1/s, k in {2e3, 1e4} N s^2/m,
# gamma in {1e1, 1e2, 1e3, 1e4} from rest with zero estimates: max |x - x_d| after 10 s
# is about 0.1 mm (20x inside the 2 mm target) with a peak F of about 16 kN; gamma
# <= 100 misses 2 mm at lambda <= 10 unless k is raised, and k = 1e4 doubles peak F.
SI_LAMBDA = 10.0       # 1/s, s = e'' + 2 lam e' + lam^2 e
SI_K = 2000.0          # N s^2/m
SI_GAMMA = (1000.0,)   # one gain for h and every b_i, as in the paper's eq (26)

INITIAL_STATES = ("rest", "on_trajectory", "explicit")
INITIAL_ESTIMATES = ("zero", "true", "scaled", "explicit")
CONTROLLERS = ("multi_input", "single_input")


@dataclass(frozen=True)
class InitialConfig:
    """Initial plant state and initial estimates (the paper gives neither)."""

    state: str = "rest"            # rest: z = 0; on_trajectory: q = q_d(0), q' = q_d'(0)
    state_values: tuple = ()       # 6 SI values when state == "explicit"
    estimates: str = "zero"        # zero | true | scaled (scale * true) | explicit
    estimates_scale: float = 0.5   # used by "scaled"
    estimates_values: tuple = ()   # when estimates == "explicit"

    def __post_init__(self) -> None:
        if self.state not in INITIAL_STATES:
            raise ValueError(f"initial.state must be one of {INITIAL_STATES}, "
                             f"got {self.state!r}")
        if self.estimates not in INITIAL_ESTIMATES:
            raise ValueError(f"initial.estimates must be one of {INITIAL_ESTIMATES}, "
                             f"got {self.estimates!r}")
        if self.state == "explicit" and len(self.state_values) != 6:
            raise ValueError(f"initial.state_values must have 6 entries, "
                             f"got {self.state_values!r}")

    @property
    def label(self) -> str:
        est = (f"{self.estimates_scale:g}x true" if self.estimates == "scaled"
               else self.estimates)
        return f"{self.state.replace('_', '-')}, a_hat(0) = {est}"


@dataclass(frozen=True)
class CaseConfig:
    """One simulation case. Gains default to the paper's; SI units."""

    name: str
    controller: str = "multi_input"          # multi_input (IV.A/B) | single_input (IV.C)
    t_final: float = 20.0                    # s; the paper's time axes are lost
    t_transient: float = 10.0                # s; metrics use t >= t_transient
    lam: float = PAPER_LAMBDA                # 1/s
    Kd: tuple = (PAPER_KD,) * 3              # multi-input, diagonal of K_d
    Gamma: tuple = PAPER_GAMMA               # multi-input adaptation gains
    boundary_layer: bool = False             # IV.B: phi = D / k_d and dead zone on s_Delta
    disturbance: ac.DisturbanceConfig = field(default_factory=ac.DisturbanceConfig)
    # single-input gains (our choice: the paper prints none for IV.C)
    k_si: float = SI_K                       # N s^2/m, gain on s = e'' + 2 lam e' + lam^2 e
    gamma_si: tuple = SI_GAMMA               # adaptation gains (h, b_1..b_n), scalar or n+1
    regressors: str = "full"                 # companion regressor set, see cmm_drive
    initial: InitialConfig = field(default_factory=InitialConfig)
    integrator: str = "runge_kutta5"         # error-controlled explicit (loop mildly stiff)
    accuracy: float = 1e-6                   # integrator target accuracy
    max_step: float = 0.01                   # s
    log_period: float = 0.005                # s, logging period (peaks are of these samples)

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, "
                             f"got {self.controller!r}")
        for name in ("t_final", "lam", "k_si", "accuracy", "max_step", "log_period"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not 0 <= self.t_transient < self.t_final:
            raise ValueError(f"t_transient must be in [0, t_final={self.t_final}), "
                             f"got {self.t_transient!r}")
        for name in ("Kd", "Gamma", "gamma_si"):
            v = np.asarray(getattr(self, name), dtype=float)
            if (v <= 0).any() or not np.isfinite(v).all():
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.controller == "single_input" and self.disturbance.kind != "none":
            raise ValueError("disturbance is only wired for controller='multi_input' "
                             f"(section IV.C has none), got kind={self.disturbance.kind!r}")
        if self.boundary_layer and len(set(self.Kd)) != 1:
            raise ValueError(f"boundary_layer needs K_d = k_d I (k_d phi = D), got Kd={self.Kd!r}")

    @property
    def phi(self) -> float:
        """Boundary-layer thickness phi = D / k_d (m/s), 0 without a boundary layer."""
        return self.disturbance.D / self.Kd[0] if self.boundary_layer else 0.0

    @property
    def bound_q_tilde(self) -> float:
        """The dead-zone bound phi/lambda with phi = D/k_d (m, rad), dead zone or not."""
        return self.disturbance.D / self.Kd[0] / self.lam


@dataclass
class CaseResult:
    """Logged signals of one run, SI; arrays are (channels, samples)."""

    config: CaseConfig
    t: np.ndarray          # (N,)
    z: np.ndarray          # (6, N) plant state
    ref: np.ndarray        # (k, N) stacked reference (y_d, y_d', ...)
    tau: np.ndarray        # (3, N)
    est: np.ndarray        # (p, N)
    s: np.ndarray          # (3 or 1, N)
    d: np.ndarray          # (3, N)
    a_true: np.ndarray     # true value of each estimate
    wall_time: float       # s, simulation only

    def errors(self) -> tuple[np.ndarray, tuple[str, ...]]:
        """Tracking errors (rows) and their names."""
        if self.config.controller == "multi_input":
            e = np.vstack([self.z[:3] - self.ref[0:3], self.z[3:6] - self.ref[3:6]])
            return e, cd.STATE_NAMES
        e = np.vstack([self.z[0] - self.ref[0], self.z[3] - self.ref[1]])
        return e, ("x", "xdot")

    def metrics(self) -> dict:
        """Per-case numbers for metrics.json (SI units, names carry no unit suffix)."""
        c = self.config
        e, names = self.errors()
        late = self.t >= c.t_transient
        out = {
            "label": c.initial.label,
            "controller": c.controller,
            "disturbance": c.disturbance.kind if c.controller == "multi_input" else "none",
            "t_transient_s": c.t_transient,
            "t_final_s": c.t_final,
            "error_after_transient": cd.tracking_metrics(self.t, e, names, c.t_transient),
            "error_whole_run_max_abs": {n: float(np.max(np.abs(e[i])))
                                        for i, n in enumerate(names)},
            "peak_input_whole_run": [float(v) for v in np.max(np.abs(self.tau), axis=1)],
            "peak_input_after_transient": [float(v) for v in
                                           np.max(np.abs(self.tau[:, late]), axis=1)],
            "final_estimates_over_true": [float(v) for v in self.est[:, -1] / self.a_true],
            "sim_seconds_per_wall_second": c.t_final / self.wall_time,
            "max_norm_d": float(np.max(np.linalg.norm(self.d, axis=0))),
        }
        if c.controller == "multi_input":
            out["estimate_names"] = list(cd.PARAMETER_NAMES)
            out["dead_zone"] = c.boundary_layer
            G = np.diag(c.Gamma)
            out["lyapunov_V_start_end_J"] = [
                float(cd.lyapunov_multi_input(self.z[:, i], self.ref[:, i], self.est[:, i],
                                              self.a_true, c.lam, G, c.phi)) for i in (0, -1)]
            if c.disturbance.kind != "none":
                bound = c.bound_q_tilde
                out["phi"] = c.disturbance.D / c.Kd[0]
                out["bound_phi_over_lambda"] = bound
                out["max_abs_q_tilde_over_bound_whole_run"] = float(np.max(np.abs(e[:3])) / bound)
                out["max_abs_q_tilde_over_bound_after_transient"] = float(
                    np.max(np.abs(e[:3, late])) / bound)
        else:
            out["estimate_names"] = ["h"] + list(cd.COMPANION_REGRESSORS[c.regressors])
            out["gains"] = {"lambda": c.lam, "k": c.k_si, "gamma": list(c.gamma_si)}
        return out


# ---------------------------------------------------------------------------------
# Building and running
# ---------------------------------------------------------------------------------
def _initial_state(cfg: CaseConfig, traj: cd.SineTrajectory,
                   params: cd.CmmDriveParams) -> np.ndarray:
    ic = cfg.initial
    if ic.state == "rest":
        return np.zeros(6)
    if ic.state == "explicit":
        return np.asarray(ic.state_values, dtype=float)
    ref = traj.derivatives(0.0, 2)
    if cfg.controller == "multi_input":
        return np.concatenate([ref[0:3], ref[3:6]])
    # single input: x, x' on the reference, theta = theta' = 0, and x3 (x3' = x') chosen
    # so that the belts give x'' = x_d''(0): (M+m) x'' = a6 (x3 - x).
    a = params.a_true()
    x, xd, xdd = ref
    return np.array([x, 0.0, x + a[8] * xdd / a[5], xd, 0.0, xd])


def _initial_estimates(ic: InitialConfig, a_true: np.ndarray) -> np.ndarray:
    if ic.estimates == "zero":
        return np.zeros_like(a_true)
    if ic.estimates == "true":
        return a_true.copy()
    if ic.estimates == "scaled":
        return ic.estimates_scale * a_true
    vals = np.asarray(ic.estimates_values, dtype=float)
    if vals.shape != a_true.shape:
        raise ValueError(f"initial.estimates_values must have {a_true.size} entries, "
                         f"got {ic.estimates_values!r}")
    return vals


def true_estimates(cfg: CaseConfig, params: cd.CmmDriveParams) -> np.ndarray:
    """True values of the quantities the case's controller estimates (SI)."""
    a = params.a_true()
    if cfg.controller == "multi_input":
        return a
    cf = cd.companion_form(a, cfg.regressors)
    return np.concatenate([[cf.h], cf.b])


def build_case(cfg: CaseConfig, params: cd.CmmDriveParams | None = None):
    """Diagram, simulator-ready context and loggers for one case.

    Returns (diagram, context, loggers: dict, systems: dict).
    """
    params = params or cd.CmmDriveParams()
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", ac.CmmDrivePlant(params))
    a_est_true = true_estimates(cfg, params)
    est0 = _initial_estimates(cfg.initial, a_est_true)
    if cfg.controller == "multi_input":
        traj = cd.paper_multi_input_trajectory()
        ref = b.AddNamedSystem("reference", ac.SineTrajectorySource(traj, order=2))
        ctrl = b.AddNamedSystem("controller", ac.MultiInputAdaptiveController(
            cfg.lam, cfg.Kd, cfg.Gamma, phi=cfg.phi, a_hat0=est0))
        b.Connect(ref.get_output_port(), ctrl.GetInputPort("q_desired"))
        dist = b.AddNamedSystem("disturbance", ac.DisturbanceSource(cfg.disturbance, params))
        if dist.s_port is not None:
            b.Connect(ctrl.GetOutputPort("s"), dist.s_port)
    else:
        traj = cd.paper_single_input_trajectory()
        ref = b.AddNamedSystem("reference", ac.SineTrajectorySource(traj, order=3))
        ctrl = b.AddNamedSystem("controller", ac.SingleInputAdaptiveController(
            cfg.lam, cfg.k_si, cfg.gamma_si, cfg.regressors, est0=est0))
        b.Connect(ref.get_output_port(), ctrl.GetInputPort("x_desired"))
        # Section IV.C has no disturbance; the d port gets zeros.
        dist = b.AddNamedSystem("disturbance", ConstantVectorSource(np.zeros(3)))
        acc = b.AddNamedSystem("accelerometer", ac.XAccelerometer(params))
        b.Connect(plant.GetOutputPort("state"), acc.GetInputPort("state"))
        b.Connect(dist.get_output_port(), acc.GetInputPort("d"))
        b.Connect(acc.get_output_port(), ctrl.GetInputPort("x_ddot"))
    if getattr(dist, "state_port", None) is not None:
        b.Connect(plant.GetOutputPort("state"), dist.state_port)
    b.Connect(plant.GetOutputPort("state"), ctrl.GetInputPort("state"))
    b.Connect(ctrl.GetOutputPort("tau"), plant.GetInputPort("tau"))
    b.Connect(dist.get_output_port(), plant.GetInputPort("d"))
    p = cfg.log_period
    loggers = {
        "z": LogVectorOutput(plant.GetOutputPort("state"), b, p),
        "ref": LogVectorOutput(ref.get_output_port(), b, p),
        "tau": LogVectorOutput(ctrl.GetOutputPort("tau"), b, p),
        "est": LogVectorOutput(ctrl.GetOutputPort("estimates"), b, p),
        "s": LogVectorOutput(ctrl.GetOutputPort("s"), b, p),
        "d": LogVectorOutput(dist.get_output_port(), b, p),
    }
    diagram = b.Build()
    context = diagram.CreateDefaultContext()
    plant.GetMyMutableContextFromRoot(context).SetContinuousState(
        _initial_state(cfg, traj, params))
    return diagram, context, loggers, {"plant": plant, "controller": ctrl, "disturbance": dist,
                                       "reference": ref, "a_true": a_est_true}


def run_case(cfg: CaseConfig, params: cd.CmmDriveParams | None = None) -> CaseResult:
    """Simulate one case with an error-controlled explicit integrator; SI logs."""
    params = params or cd.CmmDriveParams()
    diagram, context, loggers, sys = build_case(cfg, params)
    sim = Simulator(diagram, context)
    integ = ResetIntegratorFromFlags(sim, cfg.integrator, cfg.max_step)
    integ.set_target_accuracy(cfg.accuracy)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(cfg.t_final)
    wall = time.perf_counter() - t0
    logs = {k: v.FindLog(context) for k, v in loggers.items()}
    t = logs["z"].sample_times()
    return CaseResult(config=cfg, t=t, z=logs["z"].data(), ref=logs["ref"].data(),
                      tau=logs["tau"].data(), est=logs["est"].data(), s=logs["s"].data(),
                      d=logs["d"].data(), a_true=sys["a_true"], wall_time=wall)


# ---------------------------------------------------------------------------------
# The paper's cases
# ---------------------------------------------------------------------------------
REST_ZERO = InitialConfig("rest", estimates="zero")
REST_TRUE = InitialConfig("rest", estimates="true")
ONTRAJ_TRUE = InitialConfig("on_trajectory", estimates="true")
ONTRAJ_HALF = InitialConfig("on_trajectory", estimates="scaled", estimates_scale=0.5)
DISTURBANCE_KINDS = ("constant", "sinusoid", "multisine", "belt", "adversarial")


def paper_cases() -> dict[str, CaseConfig]:
    """All cases of the reproduction, keyed by name (paper gains for A and B)."""
    cases: dict[str, CaseConfig] = {}

    def add(cfg: CaseConfig) -> None:
        cases[cfg.name] = cfg

    # IV.A, no disturbance: four starts, since the paper gives none.
    for tag, ic in (("rest_zero", REST_ZERO), ("rest_true", REST_TRUE),
                    ("ontraj_half", ONTRAJ_HALF), ("ontraj_true", ONTRAJ_TRUE)):
        add(CaseConfig(f"A_{tag}", initial=ic))
    # IV.B, D = 10, k_d phi = D: the figure run from rest, then every disturbance kind
    # from an on-trajectory start with true estimates (the dead-zone bound check), and
    # the adversarial kind without the dead zone.
    add(CaseConfig("B_multisine_rest_zero", boundary_layer=True, initial=REST_ZERO,
                   disturbance=ac.DisturbanceConfig("multisine", PAPER_D)))
    for kind in DISTURBANCE_KINDS:
        add(CaseConfig(f"B_{kind}_ontraj_true", boundary_layer=True, initial=ONTRAJ_TRUE,
                       disturbance=ac.DisturbanceConfig(kind, PAPER_D)))
    add(CaseConfig("B_adversarial_ontraj_true_no_deadzone", boundary_layer=False,
                   initial=ONTRAJ_TRUE, disturbance=ac.DisturbanceConfig("adversarial", PAPER_D)))
    # IV.C, single input F, x_d = sin^2 t, our gains.
    for tag, ic, reg in (("rest_zero", REST_ZERO, "full"), ("rest_true", REST_TRUE, "full"),
                         ("rest_zero_paper5", REST_ZERO, "paper5")):
        add(CaseConfig(f"C_{tag}", controller="single_input", lam=SI_LAMBDA, k_si=SI_K,
                       gamma_si=SI_GAMMA, regressors=reg, initial=ic))
    return cases


def get_case(name: str) -> CaseConfig:
    """A named case of the reproduction (ValueError naming it if unknown)."""
    cases = paper_cases()
    if name not in cases:
        raise ValueError(f"case must be one of {sorted(cases)}, got {name!r}")
    return cases[name]


# ---------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _fig_three_panels(path: Path, title: str, labels, draw, legend: bool) -> None:
    """Three stacked panels over t; ``draw(i, ax)`` plots the curves of panel i."""
    plt = _plt()
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, ax in enumerate(axs):
        draw(i, ax)
        ax.set_ylabel(labels[i])
        ax.grid(True)
    if legend:
        axs[0].legend(loc="upper right")
    axs[0].set_title(title)
    axs[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_states(res: CaseResult, path: Path, title: str) -> None:
    def draw(i, ax):
        ax.plot(res.t, res.z[i], label="actual")
        ax.plot(res.t, res.ref[i], "--", label="desired")
    _fig_three_panels(path, title, ("x [m]", "theta [rad]", "x3 [m]"), draw, legend=True)


def _fig_errors(res: CaseResult, path: Path, title: str) -> None:
    e, _ = res.errors()

    def draw(i, ax):
        ax.plot(res.t, e[i])
        if res.config.boundary_layer:
            bnd = res.config.bound_q_tilde
            ax.axhline(bnd, color="r", ls=":", lw=1, label="phi/lambda")
            ax.axhline(-bnd, color="r", ls=":", lw=1)
    _fig_three_panels(path, title, ("x - x_d [m]", "theta - theta_d [rad]", "x3 - x3_d [m]"), draw,
                      legend=res.config.boundary_layer)


def _fig_inputs(res: CaseResult, path: Path, title: str) -> None:
    _fig_three_panels(path, title, ("tau1 [N]", "tau2 [N m]", "tau3 [N]"),
                      lambda i, ax: ax.plot(res.t, res.tau[i]), legend=False)


def _fig_estimates(res: CaseResult, path: Path, title: str, names) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, n in enumerate(names):
        ax.plot(res.t, res.est[i] / res.a_true[i], label=n)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("estimate / true value [-]")
    ax.set_title(title)
    ax.grid(True)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_single_input(res: CaseResult, out: Path, title: str) -> list[str]:
    plt = _plt()
    e, _ = res.errors()
    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axs[0].plot(res.t, res.z[0], label="x")
    axs[0].plot(res.t, res.ref[0], "--", label="x_d = sin^2 t")
    axs[0].plot(res.t, res.z[2], ":", label="x3 (internal)")
    axs[0].set_ylabel("[m]")
    axs[0].legend(loc="upper right")
    axs[0].grid(True)
    axs[0].set_title("(a) " + title)
    axs[1].plot(res.t, e[0] * 1e3)
    axs[1].axhline(2.0, color="r", ls=":", lw=1)
    axs[1].axhline(-2.0, color="r", ls=":", lw=1, label="+-2 mm")
    axs[1].set_ylim(-10, 10)
    axs[1].set_ylabel("x - x_d [mm] (clipped view)")
    axs[1].set_xlabel("t [s]")
    axs[1].legend(loc="upper right")
    axs[1].grid(True)
    fig.tight_layout()
    p9 = out / "fig09_single_input_states_errors.png"
    fig.savefig(p9, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(res.t, res.tau[2])
    ax.set_xlabel("t [s]")
    ax.set_ylabel("F [N]")
    ax.set_title("Control input F. " + title)
    ax.grid(True)
    fig.tight_layout()
    p10 = out / "fig10_single_input_control.png"
    fig.savefig(p10, dpi=110)
    plt.close(fig)
    return [p9.name, p10.name]


def _fig_initial_conditions(results: dict[str, CaseResult], names, path: Path) -> None:
    """|x - x_d| of case A for each start: the paper's gains depend on it strongly."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for n in names:
        r = results[n]
        ax.semilogy(r.t, np.maximum(np.abs(r.z[0] - r.ref[0]), 1e-12), label=r.config.initial.label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|x - x_d| [m]")
    ax.set_title("Case A (paper gains): tracking error for different starts")
    ax.grid(True, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_dead_zone(results: dict[str, CaseResult], names, path: Path) -> None:
    """max_i |q_tilde_i| / (phi/lambda) along the run for each disturbance kind."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for n in names:
        r = results[n]
        e, _ = r.errors()
        ratio = np.max(np.abs(e[:3]), axis=0) / r.config.bound_q_tilde
        lab = r.config.disturbance.kind + ("" if r.config.boundary_layer else " (no dead zone)")
        ax.plot(r.t, ratio, label=lab)
    ax.axhline(1.0, color="k", ls="--", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("max_i |q_tilde_i| / (phi/lambda) [-]")
    ax.set_title("Dead-zone bound from an on-trajectory start, true initial estimates")
    ax.grid(True)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# Which run each paper figure shows.
FIGURE_CASES = {"A": "A_rest_zero", "B": "B_multisine_rest_zero", "C": "C_rest_zero"}


def write_figures(results: dict[str, CaseResult], out: Path) -> list[str]:
    """PNG figures like the paper's Figs 3-10 (plus estimate histories)."""
    files = []
    ra = results[FIGURE_CASES["A"]]
    lab = ra.config.initial.label
    for fn, fname, what in ((_fig_states, "fig03_states_no_disturbance.png", "States"),
                            (_fig_errors, "fig04_errors_no_disturbance.png", "Tracking error"),
                            (_fig_inputs, "fig05_inputs_no_disturbance.png", "Control inputs")):
        fn(ra, out / fname, f"{what}, no disturbance ({lab})")
        files.append(fname)
    rb = results[FIGURE_CASES["B"]]
    lab = f"{rb.config.initial.label}, d: {rb.config.disturbance.kind}, D = {rb.config.disturbance.D:g} N"
    for fn, fname, what in ((_fig_states, "fig06_states_disturbance.png", "States"),
                            (_fig_errors, "fig07_errors_disturbance.png", "Tracking error"),
                            (_fig_inputs, "fig08_inputs_disturbance.png", "Control inputs")):
        fn(rb, out / fname, f"{what}, with disturbance ({lab})")
        files.append(fname)
    rc = results[FIGURE_CASES["C"]]
    files += _fig_single_input(rc, out, f"single input ({rc.config.initial.label})")
    a_names = [n for n in results if n.startswith("A_")]
    if len(a_names) > 1:
        _fig_initial_conditions(results, a_names, out / "figA_initial_conditions.png")
        files.append("figA_initial_conditions.png")
    b_names = [n for n in results if n.startswith("B_") and "ontraj_true" in n]
    if b_names:
        _fig_dead_zone(results, b_names, out / "figB_dead_zone_bound.png")
        files.append("figB_dead_zone_bound.png")
    for key, res, names in (("A", ra, cd.PARAMETER_NAMES), ("B", rb, cd.PARAMETER_NAMES),
                            ("C", rc, ["h"] + list(cd.COMPANION_REGRESSORS[rc.config.regressors]))):
        fname = f"estimates_{key}.png"
        _fig_estimates(res, out / fname, f"Estimates, case {res.config.name}", names)
        files.append(fname)
    return files


# ---------------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------------
def _default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_cases(cases: list[CaseConfig], params: cd.CmmDriveParams,
              workers: int = 1) -> list[CaseResult]:
    """Run cases serially or in ``workers`` processes (each case is independent)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    if workers == 1 or len(cases) < 2:
        return [run_case(c, params) for c in cases]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    # Longest cases first so that the two workers finish together.
    order = sorted(range(len(cases)), key=lambda i: cases[i].initial.estimates == "true")
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {i: pool.submit(run_case, cases[i], params) for i in order}
        return [futures[i].result() for i in range(len(cases))]


def reproduce(out_dir: Path | str, case_names: list[str] | None = None,
              params: cd.CmmDriveParams | None = None, workers: int | None = None) -> dict:
    """Run the cases, write figures and metrics.json into out_dir; returns the metrics.

    ``workers`` processes run the cases (default: 2 on a machine with 2+ cores)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = params or cd.CmmDriveParams()
    cases = paper_cases()
    names = list(cases) if case_names is None else list(case_names)
    for n in names:
        if n not in cases:
            raise ValueError(f"case must be one of {sorted(cases)}, got {n!r}")
    t0 = time.perf_counter()
    workers = _default_workers() if workers is None else workers
    results = dict(zip(names, run_cases([cases[n] for n in names], params, workers)))
    figures = (write_figures(results, out)
               if all(v in results for v in FIGURE_CASES.values()) else [])
    a = params.a_true()
    metrics = {
        "study": "orbak2004",
        "paper": "Orbak, Modeling and Adaptive Control of a CMM, ACC 2004",
        "params": cd.dataclass_dict(params),
        "derived": {"y_G_m": params.y_G, "l1_m": params.l1, "l2_m": params.l2,
                    "I_CM_kg_m2": params.I_CM,
                    "a_true": dict(zip(cd.PARAMETER_NAMES, a.tolist())),
                    "zeros_F_to_x": [[z.real, z.imag] for z in
                                     np.roots(cd.f_to_x_transfer(params)[0])]},
        "cases": {n: {**r.metrics(), "config": _config_dict(r.config)}
                  for n, r in results.items()},
        "figures": figures,
        "figure_cases": FIGURE_CASES,
        "wall_time_s": time.perf_counter() - t0,
        "workers": workers,
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def _config_dict(cfg: CaseConfig) -> dict:
    return cd.dataclass_dict(cfg)


def benchmarks() -> dict:
    """Measured figures for ``microcmm bench`` (seconds are wall-clock on this machine):
    the full reproduction (all cases, figures, metrics) and, in this process, the
    simulated seconds per wall second of case A from rest (true estimates) and case C."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m = reproduce(tmp)
        wall = time.perf_counter() - t0
    rates = {}
    for name in ("A_rest_true", "C_rest_zero"):
        r = run_case(get_case(name))
        rates[name] = r.config.t_final / r.wall_time
    return {
        "orbak2004_reproduce_wall_s": wall,
        "orbak2004_reproduce_cases": len(m["cases"]),
        "orbak2004_reproduce_workers": m["workers"],
        "orbak2004_caseA_sim_s_per_wall_s": rates["A_rest_true"],
        "orbak2004_caseC_sim_s_per_wall_s": rates["C_rest_zero"],
    }
