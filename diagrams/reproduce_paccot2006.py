"""``microcmm reproduce paccot2006``: seed 001's study (Paccot et al., Sec. IV) on the
force-driven micro-CMM, and part A's adaptive law against computed torque.

The machine: the thesis prototype (``thesis_prototype``) with its stages as linear
motors (``systems.force_motors``: force commands, force limit = the stage's peak
thrust), simulated as the closed-chain MultibodyPlant (SAP, 1 ms) with the
*true* geometry (nominal + one draw of the thesis's Table 6 geometric errors) and
the true masses. Controllers use the nominal geometry and a dynamic model with
10 % mass errors (``systems.computed_torque``).

Scaling of seed 001's Sec. IV to this machine
---------------------------------------------
* trajectory: a fifth-degree move corner to corner across the 100 mm work-envelope
  cube (100 mm along each of x, y, z, as seed 001's 100 mm along X, Y, Z), in
  ``move_time`` = 0.3 s: peak tip speed 1.08 m/s and acceleration 11.1 m/s^2
  (seed 001: 1.2 m/s, 20 m/s^2); the peak force (~45 N) stays below the motors'
  continuous thrust (100 N). Rest before (``t_pre``, lets the integrators settle)
  and after (``t_post``).
* geometric errors: uniform within Table 6's bounds (pivot x_i, y_i +-50 um,
  beam angles +-0.05 deg: the *mechanism*; dead distances +-110 um and stage
  zeros +-250 um: the sensors' *calibration*), one seeded draw.
* dynamic parameters: the model's masses 10 % off (carriage +10 %, runner -10 %,
  beams +10 %, platform -10 %).
* sensors: lasers +-50 um per reading (Table 6's r_i), rates 1 % (seed 001's
  velocity error); encoders +-1 um (seed 001's joint sensors), 0.1 um
  resolution, 1 % velocity error, 1 kHz. The exteroceptive measurement at
  1 kHz or 100 Hz with a zero-order hold; at 100 Hz optionally the predictor.
  (The optoNCDT 1302 itself runs at 750 Hz; 1 kHz is seed 001's rate.)
* gains: error dynamics (s + p)^3 (PID). p = 90 rad/s at 1 kHz (a scan over 30-150:
  the laser case's error is flat from 90 up, the forces grow); at 100 Hz with a
  plain hold the loop needs lower gains (seed 001 says so too): p = 40 rad/s, the
  best of a scan over 5-60 (60 rings). The predictor runs at both p = 40 and 90.
  Slotine-Li: lambda = 90 /s, K_D = 400 N s/m (K_D / M_a ~ 2 lambda, the same
  bandwidth), Gamma = 20.
* timing: plant step 0.25 ms (the symplectic-Euler velocity lags the position by
  half a step: at 1 ms that alone cost ~90 um), controllers and encoders at 1 kHz,
  force held between control instants (``systems.computed_torque`` docstring).

Cases ``*_calibration`` add the sensors' calibration errors (dead distances, stage
zeros) to the mechanism's; ``laser_1kHz_no_noise`` separates the noise from the
rest; ``ctc_joint_mass10`` and ``adaptive_*`` have no geometric errors (dynamics
only). The study runs the MultibodyPlant itself for every case (no reduced model:
~2-4 s per 0.7 s case; the whole study about 30 s with two workers).

Outputs: ``table.md`` and ``metrics.json`` (max tracking error and bias per
case, noise multiple, 100 Hz loss and predictor gain, adaptive vs computed
torque, inverse-dynamics checks) and figures fig12-fig15 (as seed 001's) plus
fig_adaptive.png and fig_inverse_dynamics.png.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from analysis import kinematics
from analysis import parallel_dynamics as pd
from analysis.budgets import load_budget
from analysis.machine import load_machine

CASE_NAMES = ("fk_1kHz", "joint_1kHz", "laser_1kHz", "laser_1kHz_no_noise", "laser_100Hz_zoh",
              "laser_100Hz_predictor", "laser_100Hz_predictor_full_gain", "fk_1kHz_calibration",
              "laser_1kHz_calibration", "ctc_joint_mass10", "adaptive_mass-30", "adaptive_mass+30")


@dataclass
class StudyConfig:
    preset: str = "thesis_prototype"
    budget: str = "table6"
    error_seed: int = 2006
    noise_seed: int = 1
    plant_step: float = 0.25e-3  # MultibodyPlant step [s]
    control_period: float = 1e-3  # controllers and encoders [s] (1 kHz)
    move_time: float = 0.3  # [s]
    t_pre: float = 0.2  # [s] at rest before the move
    t_post: float = 0.2  # [s] at rest after it
    laser_noise: float = 50e-6  # +- per reading [m] (Table 6 r_i)
    rate_error: float = 0.01  # relative, lasers and encoders (seed 001)
    encoder_noise: float = 1e-6  # +- [m] (seed 001)
    pole_1kHz: float = 90.0  # [rad/s]
    pole_100Hz: float = 40.0  # [rad/s]
    model_mass_scale: tuple = (1.1, 0.9, 1.1, 0.9)  # carriage, runner, beam, platform
    adaptive_lambda: float = 90.0  # [1/s] (the computed torque's pole)
    adaptive_KD: float = 400.0  # [N s/m] (K_D / M_a ~ 2 lambda: the same bandwidth)
    adaptive_gamma: tuple = (20.0, 20.0)  # adaptation gains [1/(N m)]: a_hat are scale factors

    @property
    def t_final(self) -> float:
        return self.t_pre + self.move_time + self.t_post


@dataclass
class Case:
    name: str
    controller: str  # "laser" | "fk" | "joint" | "adaptive"
    errors: str = "mechanism"  # "none" | "mechanism" | "all"
    rate: float = 1000.0  # exteroceptive sensor rate [Hz]
    predictor: bool = False
    pole: float | None = None  # None: the config's for the rate
    mass_model: str = "ctc10"  # "ctc10" (10 % errors) | "exact"
    a_hat0: float = 1.0  # adaptive: initial inertia-scale estimates
    noise: bool = True


def paper_cases(cfg: StudyConfig | None = None) -> dict:
    cfg = cfg or StudyConfig()
    c = [
        Case("fk_1kHz", "fk"),
        Case("joint_1kHz", "joint"),
        Case("laser_1kHz", "laser"),
        Case("laser_1kHz_no_noise", "laser", noise=False),
        Case("laser_100Hz_zoh", "laser", rate=100.0),
        Case("laser_100Hz_predictor", "laser", rate=100.0, predictor=True),
        Case("laser_100Hz_predictor_full_gain", "laser", rate=100.0, predictor=True, pole=cfg.pole_1kHz),
        Case("fk_1kHz_calibration", "fk", errors="all"),
        Case("laser_1kHz_calibration", "laser", errors="all"),
        # part A's adaptive law vs computed torque (dynamics only: no geometric errors)
        Case("ctc_joint_mass10", "joint", errors="none"),
        Case("adaptive_mass-30", "adaptive", errors="none", a_hat0=0.7),
        Case("adaptive_mass+30", "adaptive", errors="none", a_hat0=1.3),
    ]
    return {k.name: k for k in c}


# --------------------------------------------------------------------------
# One case
# --------------------------------------------------------------------------
def _setup(cfg: StudyConfig):
    machine = load_machine(cfg.preset)
    budget = load_budget(cfg.budget)
    err = pd.draw_errors(budget, np.random.default_rng(cfg.error_seed))
    c = np.asarray(machine.envelope_centre, float)
    half = 0.5 * machine.envelope_size
    move = pd.QuinticMove(c - half, c + half, cfg.t_pre, cfg.move_time)
    return machine, err, move


def _errors_for(case: Case, err: pd.GeometricErrors) -> pd.GeometricErrors:
    if case.errors == "none":
        return pd.GeometricErrors.zero()
    if case.errors == "mechanism":
        return err.only("mechanism")
    if case.errors == "all":
        return err.only("mechanism", "calibration")
    raise ValueError(f"case.errors must be none | mechanism | all, got {case.errors!r}")


def consistent_start(machine, err: pd.GeometricErrors, estimator: str, X0, iters: int = 8):
    """True stage heights at which the controller's (noise-free) estimate of the tip is X0.

    fk / joint / adaptive: the stage readings equal IK_nominal(X0); laser: Newton on the
    laser estimate. The machine starts there at rest: no start-up jump from the bias.
    """
    mt = pd.true_machine(machine, err)
    z_read = kinematics.inverse(machine, np.asarray(X0)[None]).z[0]
    if estimator in ("fk", "joint", "adaptive"):
        return z_read - err.stage_zero
    z = kinematics.inverse(mt, np.asarray(X0)[None]).z[0]
    for _ in range(iters):
        def est(zt):
            pose = kinematics.forward(mt, zt[None])
            zr = zt + err.stage_zero
            T, _ = kinematics.trilaterate(kinematics.pivot_points(machine, zr[None]),
                                          pose.legs - mt.d[None] + machine.d[None])
            return T[0]
        f = est(z) - X0
        J = np.column_stack([(est(z + 1e-7 * e) - est(z - 1e-7 * e)) / 2e-7 for e in np.eye(3)])
        z = z - np.linalg.solve(J, f)
    return z


@dataclass
class CaseResult:
    case: Case
    t: np.ndarray
    tip_true: np.ndarray  # (N, 3)
    tip_ref: np.ndarray
    angle_error: np.ndarray  # (N,) [rad] orientation error of the tetrahedron
    force: np.ndarray  # (N, 3) applied [N]
    measurement: np.ndarray | None  # (N, 6) what the controller used (tip state)
    laser_noise: np.ndarray | None  # (N, 3) noise part of the exteroceptive tip
    stage: np.ndarray  # (N, 3) true z
    stage_ref: np.ndarray | None
    estimates: np.ndarray | None
    wall_time: float
    t_from: float
    move_time: float
    bias_path: np.ndarray  # (N, 3) kinematic prediction of the geometric bias at X_d(t) [m]

    def metrics(self) -> dict:
        """Per-case figures (SI, plus _um / _deg copies). See ``analysis.parallel_dynamics.tracking_summary``.

        bias_end: the mean error over the last half of the final rest (the steady,
        geometric bias); max_tracking_error: max |e(t) - b(X_d(t))| with b the
        kinematic prediction of the geometric bias at the reference point (what is
        left when the bias is taken out: seed 001's "precision"); max_error: max |e|.
        """
        e = self.tip_true - self.tip_ref
        mask = self.t >= self.t_from
        m = pd.tracking_summary(self.t, e, self.t_from)
        end = self.t >= self.t[-1] - 0.5 * (self.t[-1] - self.t_from - self.move_time)
        bias_end = e[end].mean(axis=0)
        about = e[mask] - self.bias_path[mask]
        out = {"config": asdict(self.case),
               "max_error_um": m["max_error_m"] * 1e6,
               "max_tracking_error_um": float(np.max(np.linalg.norm(about, axis=1)) * 1e6),
               "rms_tracking_error_um": float(np.sqrt(np.mean(np.sum(about ** 2, axis=1))) * 1e6),
               "bias_end_um": float(np.linalg.norm(bias_end) * 1e6),
               "bias_end_vector_um": (bias_end * 1e6).tolist(),
               "bias_end_predicted_um": float(np.linalg.norm(self.bias_path[-1]) * 1e6),
               "bias_path_predicted_max_um": float(np.max(np.linalg.norm(self.bias_path[mask], axis=1)) * 1e6),
               "mean_error_um": m["bias_m"] * 1e6,
               "max_orientation_error_deg": float(np.degrees(np.max(self.angle_error[mask]))),
               "orientation_error_end_deg": float(np.degrees(np.mean(self.angle_error[end]))),
               "max_error_whole_run_um": float(np.max(np.linalg.norm(e, axis=1)) * 1e6),
               "peak_force_N": float(np.max(np.abs(self.force))),
               "peak_force_per_stage_N": np.max(np.abs(self.force), axis=0).tolist(),
               "wall_time_s": self.wall_time, "t_transient_s": self.t_from,
               # for ``microcmm reproduce``'s summary line
               "error_after_transient": {"tip": {"max_abs": m["max_error_m"]},
                                         "tip_about_bias": {"max_abs": float(np.max(np.linalg.norm(about, axis=1)))}},
               "peak_input_whole_run": np.max(np.abs(self.force), axis=0).tolist()}
        if self.laser_noise is not None and self.case.noise:
            n = np.linalg.norm(self.laser_noise[mask], axis=1)
            out["sensor_noise_max_um"] = float(n.max() * 1e6)
            out["sensor_noise_rms_um"] = float(np.sqrt(np.mean(n ** 2)) * 1e6)
            out["tracking_error_over_noise"] = out["max_tracking_error_um"] / out["sensor_noise_max_um"]
            out["tracking_error_over_noise_rms"] = out["rms_tracking_error_um"] / out["sensor_noise_rms_um"]
        if self.stage_ref is not None and self.case.errors == "none":
            es = self.stage[mask] - self.stage_ref[mask]
            out["max_stage_error_um"] = float(np.max(np.abs(es)) * 1e6)
        if self.estimates is not None:
            k = int(np.searchsorted(self.t, self.t_from))
            out["estimates_at_move_start"] = self.estimates[k].tolist()
            out["final_estimates"] = self.estimates[-1].tolist()
        return out


def run_case(case: Case, cfg: StudyConfig | None = None) -> CaseResult:
    from pydrake.math import RotationMatrix
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, ZeroOrderHold

    from systems import computed_torque as ct
    from systems import force_motors as fm
    from systems.plant import MassEstimates

    cfg = cfg or StudyConfig()
    machine, err_all, move = _setup(cfg)
    err = _errors_for(case, err_all)
    mt = pd.true_machine(machine, err)
    h, hc = cfg.plant_step, cfg.control_period
    X0 = move(0.0)[0]
    z0 = consistent_start(machine, err, case.controller, X0)
    encoder = fm.EncoderModel(noise=cfg.encoder_noise if case.noise else 0.0,
                              velocity_relative_error=cfg.rate_error if case.noise else 0.0,
                              zero_offset=list(err.stage_zero), period=hc)
    builder = DiagramBuilder()
    parts = fm.AddForceDrivenMachine(builder, mt, h, z0, encoder=encoder, random_seed=cfg.noise_seed)
    plant, hd, motors = parts["plant"], parts["handles"], parts["motors"]
    true_masses = MassEstimates()
    if case.mass_model == "ctc10" and case.controller != "adaptive":
        model_masses = fm.scaled_masses(true_masses, *cfg.model_mass_scale)
    else:
        model_masses = true_masses
    model = ct.StageDynamicsModel(machine, model_masses)
    pole = case.pole or (cfg.pole_1kHz if case.rate >= 999 else cfg.pole_100Hz)

    meas_port = noise_log = est_port = None
    z_ref = None
    t_grid = np.arange(0.0, cfg.t_final + 0.5 * hc, hc)
    zoh = builder.AddNamedSystem("reference_hold", ZeroOrderHold(hc, 9))
    if case.controller in ("laser", "fk"):
        ref = builder.AddNamedSystem("reference", ct.TipTrajectorySource(move, time_shift=h, accel_lead=0.5 * hc))
        builder.Connect(ref.get_output_port(), zoh.get_input_port())
        ctrl = builder.AddNamedSystem("controller", ct.CartesianComputedTorque(model, pole, hc))
        builder.Connect(zoh.get_output_port(), ctrl.GetInputPort("reference"))
        if case.controller == "laser":
            x_init = np.concatenate([X0, np.zeros(3)])
            sensor = builder.AddNamedSystem("lasers", ct.LaserTipSensor(
                plant, hd, machine, mt.d, fm.EncoderModel(**asdict(encoder)), 1.0 / case.rate,
                laser_noise=cfg.laser_noise if case.noise else 0.0,
                rate_relative_error=cfg.rate_error if case.noise else 0.0,
                random_seed=cfg.noise_seed + 7, initial_tip_state=x_init))
            builder.Connect(plant.get_state_output_port(), sensor.GetInputPort("plant_state"))
            src = sensor
            if case.predictor:
                pred = builder.AddNamedSystem("predictor", ct.TipPredictor(hc, h, 1.0, x_init))
                builder.Connect(sensor.GetOutputPort("tip_state"), pred.GetInputPort("tip_state"))
                builder.Connect(sensor.GetOutputPort("sample"), pred.GetInputPort("sample"))
                builder.Connect(ctrl.GetOutputPort("acceleration"), pred.GetInputPort("acceleration"))
                src = pred
            builder.Connect(src.GetOutputPort("tip_state"), ctrl.GetInputPort("tip_state"))
            meas_port = src.GetOutputPort("tip_state")
            noise_log = sensor
        else:
            fk = builder.AddNamedSystem("forward_kinematics", ct.EncoderTipFK(machine))
            builder.Connect(motors.GetOutputPort("position_reported"), fk.GetInputPort("position_reported"))
            builder.Connect(motors.GetOutputPort("velocity_reported"), fk.GetInputPort("velocity_reported"))
            builder.Connect(fk.GetOutputPort("tip_state"), ctrl.GetInputPort("tip_state"))
            meas_port = fk.GetOutputPort("tip_state")
        builder.Connect(ctrl.GetOutputPort("force_command"), motors.GetInputPort("force_command"))
    else:
        z_ref = pd.stage_reference(machine, move, t_grid)
        zs, zds, _ = pd.stage_reference(machine, move, t_grid + h)
        zdds = pd.stage_reference(machine, move, t_grid + h + 0.5 * hc)[2]  # the hold interval's mean
        ref = builder.AddNamedSystem("reference", ct.StageTrajectorySource(t_grid, zs, zds, zdds))
        builder.Connect(ref.get_output_port(), zoh.get_input_port())
        if case.controller == "joint":
            ctrl = builder.AddNamedSystem("controller", ct.JointComputedTorque(model, pole, hc))
        elif case.controller == "adaptive":
            ctrl = builder.AddNamedSystem("controller", ct.AdaptiveStageController(
                model, cfg.adaptive_lambda, cfg.adaptive_KD, cfg.adaptive_gamma, hc, [case.a_hat0] * 2))
            est_port = ctrl.GetOutputPort("estimates")
        else:
            raise ValueError(f"unknown controller {case.controller!r}")
        builder.Connect(zoh.get_output_port(), ctrl.GetInputPort("reference"))
        for p in ("position_reported", "velocity_reported"):
            builder.Connect(motors.GetOutputPort(p), ctrl.GetInputPort(p))
        builder.Connect(ctrl.GetOutputPort("force_command"), motors.GetInputPort("force_command"))

    logs = {"state": LogVectorOutput(plant.get_state_output_port(), builder, hc),
            "force": LogVectorOutput(motors.GetOutputPort("actuation"), builder, hc)}
    if meas_port is not None:
        logs["meas"] = LogVectorOutput(meas_port, builder, hc)
    if noise_log is not None:
        logs["noise"] = LogVectorOutput(noise_log.GetOutputPort("noise"), builder, hc)
    if est_port is not None:
        logs["est"] = LogVectorOutput(est_port, builder, hc)
    diagram = builder.Build()
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    # the reference hold starts holding the first reference (not zeros: a kick at t = 0)
    zoh.GetMyMutableContextFromRoot(root).SetDiscreteState(ref.get_output_port().Eval(ref.GetMyContextFromRoot(root)))
    t0 = time.perf_counter()
    sim.Initialize()
    sim.AdvanceTo(cfg.t_final)
    wall = time.perf_counter() - t0

    def data(name):
        return logs[name].FindLog(root)

    st = data("state")
    t = st.sample_times()
    X = st.data().T
    ctx = plant.CreateDefaultContext()
    tet = hd.bodies["tetrahedron"]
    nq = plant.num_positions()
    tips, ang = np.zeros((len(t), 3)), np.zeros(len(t))
    Xd = move(t)[0]
    ref_pose = kinematics.inverse(machine, Xd)
    for k in range(len(t)):
        plant.SetPositions(ctx, X[k, :nq])
        pose = tet.EvalPoseInWorld(ctx)
        tips[k] = pose.translation()
        Rerr = RotationMatrix(ref_pose.R[k].T @ pose.rotation().matrix())
        ang[k] = abs(Rerr.ToAngleAxis().angle())
    sel = fm.carriage_state_selector(plant, hd)
    stage = (X @ sel.T)[:, :3]
    meas = data("meas").data().T if "meas" in logs else None
    lnoise = data("noise").data().T if "noise" in logs else None
    est = data("est").data().T if "est" in logs else None
    sref = z_ref[0][:len(t)] if z_ref is not None else kinematics.inverse(machine, Xd).z
    sb = pd.static_bias(machine, err, Xd)
    if case.controller in ("joint", "adaptive"):
        bias_path = sb["joint_true_error"]
    else:  # the estimate is driven onto the reference: true = reference - (estimate - true)
        bias_path = -sb[case.controller]
    return CaseResult(case=case, t=t, tip_true=tips, tip_ref=Xd, angle_error=ang, force=data("force").data().T,
                      measurement=meas, laser_noise=lnoise, stage=stage, stage_ref=sref, estimates=est,
                      wall_time=wall, t_from=cfg.t_pre, move_time=cfg.move_time, bias_path=bias_path)


def run_cases(cases: list[Case], cfg: StudyConfig, workers: int = 1) -> list[CaseResult]:
    """Run cases serially or in ``workers`` processes (each case is independent)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    if workers == 1 or len(cases) < 2:
        return [run_case(c, cfg) for c in cases]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = [pool.submit(run_case, c, cfg) for c in cases]
        return [f.result() for f in futures]


# --------------------------------------------------------------------------
# Inverse dynamic model: checks against the plant
# --------------------------------------------------------------------------
def inverse_dynamics_check(cfg: StudyConfig | None = None, plant_steps=(1e-3, 0.25e-3),
                           horizon: float = 0.25, move_time: float = 0.2) -> dict:
    """Check the stage-coordinate inverse dynamics against the MultibodyPlant.

    * static: the model's u at rest against ``systems.plant.static_actuation`` (the
      constraint-Jacobian equilibrium, a second implementation), 5 configurations;
    * tree: the W^T projection of M vdot + C v - tau_g against the projection of
      ``CalcInverseDynamics`` (with gravity), random states;
    * feed-forward only: a quintic move of the three stages (20, -15, 10 mm in
      ``move_time``); u(t) from the model at the middle of each plant step, applied
      open loop to the force-driven plant; the largest stage deviation from the
      reference over ``horizon``, per plant step, and the same with the gravity
      forces only (static forces at the reference configuration).
    """
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from systems import computed_torque as ct
    from systems import force_motors as fm
    from systems import plant as pl

    cfg = cfg or StudyConfig()
    machine = load_machine(cfg.preset)
    model = ct.StageDynamicsModel(machine)
    rng = np.random.default_rng(6)
    static = []
    for z in [np.zeros(3), *rng.uniform(-0.08, 0.08, (4, 3))]:
        u = model.inverse_dynamics(z, np.zeros(3), np.zeros(3))
        pl.set_configuration(model.plant, model.ctx, machine, model.h, z)
        static.append(np.max(np.abs(u - pl.static_actuation(model.plant, model.ctx, model.h))))
    tree = []
    for _ in range(5):
        z, sd, sdd = rng.uniform(-0.08, 0.08, 3), rng.uniform(-1, 1, 3), rng.uniform(-10, 10, 3)
        tree.append(np.max(np.abs(model.inverse_dynamics(z, sd, sdd) - model.inverse_dynamics_tree(z, sd, sdd))))
    Hn = model.Hn
    z0 = np.zeros(3)
    mv = pd.QuinticMove(z0, np.array([0.02, -0.015, 0.01]), 0.0, move_time)
    out = {"static_max_abs_diff_N": float(max(static)), "tree_projection_max_abs_diff_N": float(max(tree)),
           "feed_forward": {}, "stage_move_mm": [20.0, -15.0, 10.0], "horizon_s": horizon}
    traces = {}
    for h in plant_steps:
        tk = np.arange(0.0, horizon + h, h)
        zr, zdr, zddr = mv(tk + 0.5 * h)
        u_id = np.array([model.inverse_dynamics(zr[k], Hn * zdr[k], Hn * zddr[k]) for k in range(len(tk))])
        zs = mv(tk)[0]
        u_g = np.array([model.inverse_dynamics(zs[k], np.zeros(3), np.zeros(3)) for k in range(len(tk))])
        for name, u in (("inverse_dynamics", u_id), ("gravity_only", u_g)):
            builder = DiagramBuilder()
            parts = fm.AddForceDrivenMachine(builder, machine, h, z0, encoder=fm.EncoderModel(
                noise=0.0, resolution=0.0, velocity_relative_error=0.0, period=h))
            src = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(tk, u.T)))
            builder.Connect(src.get_output_port(), parts["motors"].GetInputPort("force_command"))
            log = LogVectorOutput(parts["carriage_state"].get_output_port(), builder, h)
            diagram = builder.Build()
            sim = Simulator(diagram)
            sim.AdvanceTo(horizon)
            lg = log.FindLog(sim.get_context())
            tt = lg.sample_times()
            dev = lg.data()[:3].T - mv(tt)[0]
            out["feed_forward"].setdefault(f"plant_step_{h * 1e3:g}ms", {})[name] = {
                "max_stage_deviation_um": float(np.max(np.abs(dev)) * 1e6)}
            traces[(h, name)] = (tt, dev)
    out["_traces"] = traces
    return out


# --------------------------------------------------------------------------
# Static conditioning / bias numbers (kinematics only)
# --------------------------------------------------------------------------
def bias_table(cfg: StudyConfig | None = None, draws: int = 2000) -> dict:
    """Which geometric error biases which estimate: one source at a time at its Table 6
    bound, and Monte-Carlo over uniform draws (mean and 95th percentile of |bias|),
    over the move's path. Also the legs-only conditioning."""
    cfg = cfg or StudyConfig()
    machine, err, move = _setup(cfg)
    budget = load_budget(cfg.budget)
    b = pd.budget_bounds(budget)
    tips = move(np.linspace(cfg.t_pre, cfg.t_pre + cfg.move_time, 9))[0]
    one = {}
    for key, field_name, bound in (("pivot_x", "pivot_x", b["pivot_x"]), ("pivot_y", "pivot_y", b["pivot_y"]),
                                   ("beta", "beta", b["beta"]), ("dead_distance", "dead_distance", b["dead_distance"]),
                                   ("stage_zero", "stage_zero", b["stage_z"])):
        rows = {"fk": 0.0, "laser": 0.0}
        for leg in range(3):
            e = pd.GeometricErrors.zero()
            getattr(e, field_name)[leg] = bound[leg]
            sb = pd.static_bias(machine, e, tips)
            for k in rows:
                rows[k] = max(rows[k], float(np.max(np.linalg.norm(sb[k], axis=1)) * 1e6))
        one[key] = {f"{k}_max_um": v for k, v in rows.items()}
    rng = np.random.default_rng(cfg.error_seed + 1)
    mc = {g: {"fk": [], "laser": []} for g in ("mechanism", "calibration", "all")}
    for _ in range(draws // 10):
        e = pd.draw_errors(budget, rng)
        for g, kept in (("mechanism", ("mechanism",)), ("calibration", ("calibration",)),
                        ("all", ("mechanism", "calibration"))):
            sb = pd.static_bias(machine, e.only(*kept), tips[::4])
            for k in ("fk", "laser"):
                mc[g][k].append(np.max(np.linalg.norm(sb[k], axis=1)))
    mcs = {g: {f"{k}_mean_um": float(np.mean(v) * 1e6) for k, v in d.items()} |
           {f"{k}_p95_um": float(np.percentile(v, 95) * 1e6) for k, v in d.items()} for g, d in mc.items()}
    cond = pd.legs_only_conditioning(machine, np.asarray(machine.reference_heights, float))
    return {"one_source_at_bound": one, "monte_carlo_max_over_path": mcs, "draws": len(mc["all"]["fk"]),
            "drawn_errors": err.as_dict(),
            "legs_only": {"singular_values_dD_dz": cond["singular_values"].tolist(),
                          "leg_to_height_gain": cond["leg_to_height_gain"],
                          "common_mode_gain": cond["common_mode_gain"]}}


# --------------------------------------------------------------------------
# Figures and table
# --------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(results: dict, idc: dict | None, out: Path) -> list[str]:
    plt = _plt()
    files = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)

    def finish(fig, ax, ylabel, title, name, which="major"):
        ax.set_ylabel(ylabel)
        ax.set_xlabel("t [s]")
        ax.grid(True, which=which)
        ax.legend(fontsize=8)
        ax.set_title(title)
        save(fig, name)

    def orientation_fig(names, title, name):
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for n in names:
            ax.plot(results[n].t, np.degrees(results[n].angle_error), label=n)
        finish(fig, ax, "orientation error [deg]", title, name)

    def err(r):
        return (r.tip_true - r.tip_ref) * 1e6

    if all(k in results for k in ("fk_1kHz", "laser_1kHz")):
        fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for name, style in (("fk_1kHz", "-"), ("joint_1kHz", ":"), ("laser_1kHz", "-")):
            if name not in results:
                continue
            r = results[name]
            for k in range(3):
                ax[k].plot(r.t, err(r)[:, k], style, label=name)
        for k, c in enumerate("xyz"):
            ax[k].set_ylabel(f"e_{c} [um]")
            ax[k].grid(True)
        ax[0].legend(fontsize=8)
        ax[0].set_title("Fig. 12 analogue: tip position error, FK-based vs laser-based CTC (1 kHz)")
        ax[-1].set_xlabel("t [s]")
        save(fig, "fig12_position_error_1kHz.png")
        orientation_fig([n for n in ("fk_1kHz", "joint_1kHz", "laser_1kHz") if n in results],
                        "Fig. 13 analogue: tetrahedron orientation error (1 kHz)", "fig13_orientation_error_1kHz.png")
    names100 = [n for n in ("laser_1kHz", "laser_100Hz_zoh", "laser_100Hz_predictor",
                            "laser_100Hz_predictor_full_gain") if n in results]
    if "laser_100Hz_zoh" in results:
        fig, ax = plt.subplots(figsize=(8, 4))
        for n in names100:
            ax.semilogy(results[n].t, np.linalg.norm(err(results[n]), axis=1) + 1e-3, label=n)
        finish(fig, ax, "|tip error| [um]", "Fig. 14 analogue: laser-based CTC at 100 Hz (hold, predictor)",
               "fig14_position_error_100Hz.png", which="both")
        orientation_fig(names100, "Fig. 15 analogue: orientation error at 100 Hz", "fig15_orientation_error_100Hz.png")
    ad = [n for n in ("ctc_joint_mass10", "adaptive_mass-30", "adaptive_mass+30") if n in results]
    if ad:
        fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        for n in ad:
            r = results[n]
            ax[0].plot(r.t, np.linalg.norm(err(r), axis=1), label=n)
            ax[1].plot(r.t, np.max(np.abs(r.force), axis=1), label=n)
            if r.estimates is not None:
                for k, g in enumerate(("carriage", "suspended")):
                    ax[2].plot(r.t, r.estimates[:, k], label=f"{n}: {g}")
        ax[0].set_ylabel("|tip error| [um]")
        ax[1].set_ylabel("max |force| [N]")
        ax[2].set_ylabel("inertia scale estimate [-]")
        ax[2].axhline(1.0, color="k", lw=0.5)
        for a in ax:
            a.grid(True)
            a.legend(fontsize=7)
        ax[0].set_title("Adaptive (mass +-30 %) vs computed torque (10 % model error)")
        ax[-1].set_xlabel("t [s]")
        save(fig, "fig_adaptive_vs_ctc.png")
    if idc and idc.get("_traces"):
        fig, ax = plt.subplots(figsize=(8, 4))
        for (h, name), (tt, dev) in idc["_traces"].items():
            ax.semilogy(tt, np.max(np.abs(dev), axis=1) * 1e6 + 1e-4, label=f"{name}, plant step {h * 1e3:g} ms")
        finish(fig, ax, "max stage deviation [um]", "Inverse dynamic model: feed-forward only, open loop",
               "fig_inverse_dynamics_check.png", which="both")
    return files


def _table(metrics: dict) -> str:
    rows = ["| case | controller | errors | sensor | max tracking error about bias [um] | bias at rest [um] "
            "(predicted) | max error [um] | noise max [um] | tracking / noise | max orientation error [deg] "
            "| peak force [N] |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, m in metrics["cases"].items():
        c = m["config"]
        sensor = (f"{c['rate']:g} Hz" + (" + predictor" if c["predictor"] else " hold")
                  if c["controller"] == "laser" else "encoders 1 kHz")
        noise = (f"{m['sensor_noise_max_um']:.0f}" if "sensor_noise_max_um" in m
                 else "0 (off)" if not c["noise"] else "1 (encoder)")
        ratio = f"{m['tracking_error_over_noise']:.2f}" if "tracking_error_over_noise" in m else "-"
        rows.append(f"| {n} | {c['controller']} | {c['errors']} | {sensor} | {m['max_tracking_error_um']:.1f} | "
                    f"{m['bias_end_um']:.1f} ({m['bias_end_predicted_um']:.1f}) | {m['max_error_um']:.1f} | {noise} | "
                    f"{ratio} | {m['max_orientation_error_deg']:.3f} | {m['peak_force_N']:.1f} |")
    return "\n".join(rows) + "\n"


def _summary(metrics: dict) -> dict:
    c = metrics["cases"]
    s = {}
    if all(k in c for k in ("fk_1kHz", "laser_1kHz")):
        s["bias_fk_vs_laser_um"] = [c["fk_1kHz"]["bias_end_um"], c["laser_1kHz"]["bias_end_um"]]
        s["laser_tracking_over_noise_1kHz"] = c["laser_1kHz"]["tracking_error_over_noise"]
    if all(k in c for k in ("laser_1kHz", "laser_100Hz_zoh", "laser_100Hz_predictor")):
        e1, e100, ep = (c[k]["max_error_um"] for k in ("laser_1kHz", "laser_100Hz_zoh", "laser_100Hz_predictor"))
        s["loss_100Hz_hold_over_1kHz"] = e100 / e1
        s["predictor_gain_same_gains"] = e100 / ep
        if "laser_100Hz_predictor_full_gain" in c:
            ef = c["laser_100Hz_predictor_full_gain"]["max_error_um"]
            s["predictor_gain_1kHz_gains"] = e100 / ef
            s["fraction_of_loss_recovered"] = (e100 - ef) / (e100 - e1)
    if all(k in c for k in ("ctc_joint_mass10", "adaptive_mass-30")):
        s["adaptive_vs_ctc"] = {k: {"max_error_um": c[k]["max_error_um"],
                                    "max_error_whole_run_um": c[k]["max_error_whole_run_um"],
                                    "peak_force_N": c[k]["peak_force_N"]}
                                for k in ("ctc_joint_mass10", "adaptive_mass-30", "adaptive_mass+30") if k in c}
    return s


def reproduce(out_dir: Path | str, case_names: list[str] | None = None, cfg: StudyConfig | None = None,
              workers: int | None = None, checks: bool = True) -> dict:
    """Run the cases, the inverse-dynamics and bias checks; write table.md, metrics.json, figures."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = cfg or StudyConfig()
    cases = paper_cases(cfg)
    names = list(cases) if case_names is None else list(case_names)
    for n in names:
        if n not in cases:
            raise ValueError(f"case must be one of {sorted(cases)}, got {n!r}")
    t0 = time.perf_counter()
    workers = max(1, min(2, os.cpu_count() or 1)) if workers is None else workers
    results = dict(zip(names, run_cases([cases[n] for n in names], cfg, workers)))
    idc = inverse_dynamics_check(cfg) if checks else None
    bt = bias_table(cfg) if checks else None
    machine, err, move = _setup(cfg)
    metrics = {
        "study": "paccot2006",
        "paper": "Paccot, Andreff, Martinet, Khalil: Vision-based Computed Torque Control for Parallel Robots",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "trajectory": {"from_m": move.x0.tolist(), "to_m": move.x1.tolist(), "move_time_s": move.T,
                       "peak_speed_m_s": move.peak_speed, "peak_acceleration_m_s2": move.peak_acceleration},
        "geometric_errors_drawn": err.as_dict(),
        "cases": {n: r.metrics() for n, r in results.items()},
        "workers": workers,
    }
    metrics["summary"] = _summary(metrics)
    if idc is not None:
        metrics["inverse_dynamics_check"] = {k: v for k, v in idc.items() if not k.startswith("_")}
    if bt is not None:
        metrics["bias_sources"] = bt
    metrics["figures"] = write_figures(results, idc, out)
    metrics["wall_time_s"] = time.perf_counter() - t0
    (out / "table.md").write_text(_table(metrics))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float))
    return metrics


def benchmarks() -> dict:
    """Measured figures for ``microcmm bench``: the full reproduction's wall time, and the
    simulated seconds per wall second of the laser-based 1 kHz case against the bare
    force-driven plant (same plant step, constant forces, no Python controller)."""
    import tempfile

    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from systems import force_motors as fm
    from systems import plant as pl

    cfg = StudyConfig()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m = reproduce(tmp)
        wall = time.perf_counter() - t0
    r = run_case(paper_cases(cfg)["laser_1kHz"], cfg)
    machine = load_machine(cfg.preset)
    builder = DiagramBuilder()
    parts = fm.AddForceDrivenMachine(builder, machine, cfg.plant_step, np.zeros(3))
    ctx = parts["plant"].CreateDefaultContext()
    u0 = pl.static_actuation(parts["plant"], ctx, parts["handles"])
    src = builder.AddSystem(ConstantVectorSource(u0))
    builder.Connect(src.get_output_port(), parts["motors"].GetInputPort("force_command"))
    sim = Simulator(builder.Build())
    t1 = time.perf_counter()
    sim.AdvanceTo(cfg.t_final)
    bare = time.perf_counter() - t1
    return {"paccot2006_reproduce_wall_s": wall, "paccot2006_cases": len(m["cases"]),
            "paccot2006_laser_1kHz_sim_s_per_wall_s": cfg.t_final / r.wall_time,
            "paccot2006_bare_force_plant_sim_s_per_wall_s": cfg.t_final / bare}
