"""The measurement job: station + IK planner + estimator + controller + point logger.

``run_job(scenario, out_dir)`` builds the application diagram, runs it with a
Simulator until the controller is DONE or in FAULT (or the time limit), and
writes into ``out_dir``:

* ``points.csv``       measured and true tip per point (appended as measured),
* ``positioning.csv``  each laser-corrected move: target, believed, true tip,
* ``report.json`` / ``report.txt``  the sphere fit (geometric least squares,
  probe-radius compensated), errors against the truth, coverage of the
  predicted 95 % regions, timing (time per point, real-time factor), the fault
  (``diagrams/job_report.py``),
* ``sphere.png``       the measured points, fitted sphere and residuals,
* ``replay.html``      (``meshcat=True``) a self-contained Meshcat replay.

Targets: ``diagrams/job_targets.py`` (the executor plans the transits); the same job on the machine:
``diagrams/hardware_job.py``; its benchmarks: ``diagrams/benchmarks.py``.

The controller connects only to station ports; the true tip
(``sim.tip_position``) goes only to the logger, for the error columns.

Error model of the estimate (the 95 % regions): the fused estimator is
weighted with, and its covariance describes, the error sources that the
simulated devices of the scenario contain (``station_weights``); the same
weights give the trilateration's covariance when that estimator is chosen.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from analysis import estimators as E
from analysis import features as F
from analysis.machine import load_machine
from analysis.statistics import CHI2_3_95
from diagrams.job_report import make_report, plot_job, write_replay, write_reports
from diagrams.job_targets import SphereJobGeometry, effective_ball_radius, sphere_targets
from diagrams.scenario import Scenario, as_built_report, initial_heights
from diagrams.station import MakeStation
from systems.controller_records import MeasuredPoint
from systems.estimator import TipEstimator
from systems.ik_planner import IkPlanner
from systems.job_spec import JobSpec
from systems.point_logger import PointLogger
from systems.commands import CommandQueue, CommandSource, PtMeas
from systems.executor import MeasurementExecutor
from systems.station_ports import CONTROL_OUTPUTS


# --------------------------------------------------------------------------
# Error model of the simulated devices -> estimator weights
# --------------------------------------------------------------------------
def station_weights(scenario: Scenario, machine, n_average: int) -> E.FusedWeights:
    """Standard uncertainties of the estimator's inputs for the scenario's devices.

    Stage readings: lead-screw scale error (uniform, |s| <= scale_error, over the
    travel from home at mid-travel), backlash (the carriage sits anywhere in
    the play: uniform +-b/2), microsteps (uniform +-step/2). Not included: the
    per-move error accumulated since homing (it depends on the move count).
    With ``job.backlash_compensation`` the estimator tracks the carriage in the
    play (see ``build_job_diagram``) and the backlash term shrinks to its residual,
    uniform +-1 microstep: the clamp is exact at every reversal the estimator's
    samples see (in the default job, kinematic plant, positioning errors off,
    the compensated heights equal the true carriage at every sample), and a
    reversal between two samples while streaming (a stage turning along an
    approach line) overshoots the sampled positions by less than one streamed
    step near the turning point, below a microstep; the simulated play width is
    the preset's exactly. (On hardware the uncertainty of the play width itself
    would add to this.)
    Legs: linearity (a fixed curve whose worst value is the datasheet bound;
    read as uniform +-linearity), white noise averaged over n samples,
    14-bit quantisation, Abbe error. Probe: pre-travel (uniform in
    [0, nominal + variation], as a symmetric +-half), repeatability.
    Pivot lines and beam angles: the simulation uses the nominal geometry, so 0.
    """
    m = task_error_model(scenario, machine, n_average)  # the same sources, split by correlation
    st = machine.stage
    travel = 0.5 * (st.z_max - st.z_min)
    vz = (m.stage_scale * travel) ** 2 / 3 + m.stage_sigma ** 2
    vl = m.laser_linearity ** 2 / 3 + m.laser_sigma ** 2
    vt = m.probe_halfwidth ** 2 / 3 + m.probe_sigma ** 2
    floor = 1e-12
    return E.FusedWeights(stage_z=np.full(3, math.sqrt(vz) + floor), leg=np.full(3, math.sqrt(vl) + floor),
                          pivot=np.full((3, 3), floor), beta=np.full(3, 1e-12),
                          tip=np.full(3, math.sqrt(vt)))


def task_error_model(scenario: Scenario, machine, n_average: int):
    """The scenario's device errors split into common and independent parts (``analysis.task_uncertainty``).

    The sources and bounds of the simulated devices (``station_weights`` combines them into
    the estimator's weights): the stages' scale error, the lasers' linearity and the pre-travel
    left after qualification are common to all points of a run, the rest independent per point.
    Stage readings: per-move error, backlash (with ``job.backlash_compensation`` its residual,
    uniform +-1 microstep), microsteps. Legs: noise averaged over ``n_average`` samples, 14-bit
    quantisation, Abbe error. Probe: the pre-travel left after qualification (or all of it,
    without one) and the qualification's uncertainty, common; the repeatability per point.
    """
    from analysis.task_uncertainty import TaskErrorModel

    comp, dev = scenario.components, scenario.devices
    st, las, pr = machine.stage, machine.laser, machine.probe
    vz = 0.0
    if comp.on("stage_positioning_error"):
        vz += dev.motors.per_move_sigma ** 2
    if comp.on("stage_backlash"):
        vz += st.microstep ** 2 / 3 if scenario.job.backlash_compensation else (0.5 * st.backlash) ** 2 / 3
    if comp.on("stage_quantisation"):
        vz += st.microstep ** 2 / 12
    vl = 0.0
    if comp.on("laser_noise"):
        sigma = dev.lasers.noise_sigma if dev.lasers.noise_sigma >= 0 else 0.5 * las.resolution_750hz
        vl += sigma ** 2 / max(int(n_average), 1)
    if comp.on("laser_quantisation"):
        vl += (las.measuring_range * 1.02 / 16368) ** 2 / 12
    if comp.on("laser_misalignment"):
        vl += (dev.lasers.abbe_offset * math.tan(dev.lasers.abbe_angle)) ** 2 / 3
    pre = comp.on("probe_pretravel")
    # Pre-travel common to a run: after a qualification (job.effective_ball_radius) its mean is
    # removed and what is left is the spread over directions, +-(p_max + variation) / 2, plus the
    # qualification's own uncertainty; without one, the whole pre-travel (0..p_max + variation,
    # one-sided) is an uncorrected bias, covered by +-(p_max + variation).
    p_span = max(dev.probe.pretravel_xy, dev.probe.pretravel_z) + pr.pretravel_variation
    qualified = scenario.job.effective_ball_radius > 0
    half = (0.5 if qualified else 1.0) * p_span if pre else 0.0
    u_q = scenario.job.effective_ball_radius_u if qualified else 0.0
    return TaskErrorModel(
        stage_scale=dev.motors.scale_error if comp.on("stage_positioning_error") else 0.0, z_min=float(st.z_min),
        stage_sigma=math.sqrt(vz), laser_linearity=float(las.linearity) if comp.on("laser_linearity") else 0.0,
        laser_sigma=math.sqrt(vl),
        probe_halfwidth=math.sqrt(half**2 + 3 * u_q**2),  # same variance as uniform(+-half) + N(0, u_q)
        probe_sigma=0.5 * pr.repeatability_2sigma if pre else 0.0)


# --------------------------------------------------------------------------
# Diagram
# --------------------------------------------------------------------------
@dataclass
class JobParts:
    diagram: object
    station: object
    planner: IkPlanner
    estimator: TipEstimator
    controller: MeasurementExecutor
    logger: PointLogger | None
    geometry: SphereJobGeometry | None  # the sphere job's targets (None for a program)
    machine: object
    tip_log: object = None
    carriage_log: object = None


def qualified_ball_radius(result: JobResult) -> float:
    """Probe qualification on a sphere of known radius: the effective ball radius [m].

    The fit of the measured ball centres has radius R + r_eff (outside touches),
    so r_eff = (fitted radius + the compensation applied) - R, with R the
    sphere's certified (true) radius: the nominal radius less the mean pre-travel
    (and whatever else shifts every touch along its normal).
    """
    if result.fit is None:
        raise ValueError("probe qualification needs a sphere fit (at least 5 points measured)")
    return float(result.fit.radius + result.fit.probe_radius_compensation - result.true_radius)


def resolve_estimator(job: JobSpec) -> str:
    return "fused" if job.estimator in ("", "default") else job.estimator


def build_job_diagram(scenario: Scenario, out_dir=None, plant: str | None = None, interpose=None,
                      replay_log: bool = False, instrument=None, truth=None, resume: bool = False,
                      first_point: int = 1, queue: CommandQueue | None = None, commands=None) -> JobParts:
    """Build the application diagram.

    ``interpose(builder, station) -> {port name: OutputPort}`` may replace any of
    the station outputs the controller reads (tests use it to inject faults).
    ``instrument`` goes to ``MakeStation`` (loggers inside the station); ``truth``
    too (the hardware station's source of the ``sim.`` ports). ``resume``: the point
    logger appends to the CSVs already in ``out_dir`` instead of replacing them.

    The sphere job is a program of PtMeas commands, one per target of
    ``sphere_targets`` from ``first_point`` on (1-based: a resumed run skips the
    points on disk), on the executor's command stream from t = 0; the executor
    plans each transit around the scenario's workpieces. ``queue``: further
    commands from a client thread (Stop, Abort, ...). ``commands``: run these
    instead of the sphere job (a measurement program; ``geometry`` is then None).
    """
    job = scenario.job.validate()
    machine = load_machine(scenario.machine)
    geom = sphere_targets(scenario, machine, job) if commands is None else None
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, plant=plant, instrument=instrument,
                                                                  truth=truth))
    src = {name: station.GetOutputPort(name) for name in CONTROL_OUTPUTS}
    if interpose is not None:
        src.update(interpose(builder, station) or {})
    planner = builder.AddNamedSystem("planner", IkPlanner(machine))
    method = resolve_estimator(job)
    weights = station_weights(scenario, machine, job.n_average)
    # Backlash the estimator compensates: the preset's, if the job asks for it and the
    # stages have play (on hardware always; simulated only with the stage_backlash
    # component on, else the simulated stages have none to compensate).
    hardware = station.plant_kind == "hardware"
    backlash = float(machine.stage.backlash) if job.backlash_compensation and (
        hardware or scenario.components.on("stage_backlash")) else 0.0
    estimator = builder.AddNamedSystem("estimator", TipEstimator(
        machine, method=method, weights=weights, n_average=job.n_average, rate=job.control_rate,
        backlash=backlash))
    z0 = initial_heights(scenario, machine)
    controller = builder.AddNamedSystem("controller", MeasurementExecutor(
        machine, job, scene=scenario.workpieces, initial_command=z0))
    if commands is None:
        commands = [PtMeas(id=k + 1, nominal=tuple(t.contact), direction=tuple(t.direction))
                    for k, t in enumerate(geom.targets) if k + 1 >= first_point]
    source = builder.AddNamedSystem("commands", CommandSource(queue, controller.period, initial=commands))
    builder.Connect(source.GetOutputPort("commands"), controller.GetInputPort("commands"))
    for name in CONTROL_OUTPUTS:
        builder.Connect(src[name], controller.GetInputPort(name))
    builder.Connect(src["motors.position_reported"], estimator.GetInputPort("motors.position_reported"))
    builder.Connect(src["lasers.distance"], estimator.GetInputPort("lasers.distance"))
    builder.Connect(src["lasers.status"], estimator.GetInputPort("lasers.status"))
    builder.Connect(controller.GetOutputPort("target_tip"), planner.GetInputPort("target_tip"))
    builder.Connect(planner.GetOutputPort("plan"), controller.GetInputPort("plan"))
    builder.Connect(estimator.GetOutputPort("estimate"), controller.GetInputPort("estimate"))
    builder.Connect(estimator.GetOutputPort("window"), controller.GetInputPort("window"))
    builder.Connect(controller.GetOutputPort("motors.position_command"),
                    station.GetInputPort("motors.position_command"))
    builder.Connect(controller.GetOutputPort("motors.stop"), station.GetInputPort("motors.stop"))
    builder.Connect(controller.GetOutputPort("motors.speed"), station.GetInputPort("motors.speed"))
    logger = None
    if out_dir is not None:
        out = Path(out_dir)
        logger = builder.AddNamedSystem("logger", PointLogger(out / "points.csv", rate=job.control_rate,
                                                              positioning_path=out / "positioning.csv",
                                                              resume=resume, first_point=first_point))
        builder.Connect(controller.GetOutputPort("points"), logger.GetInputPort("points"))
        builder.Connect(controller.GetOutputPort("positionings"), logger.GetInputPort("positionings"))
        builder.Connect(station.GetOutputPort("sim.tip_position"), logger.GetInputPort("true_tip"))
    tip_log = carriage_log = None
    if replay_log:
        from pydrake.systems.primitives import LogVectorOutput

        tip_log = LogVectorOutput(station.GetOutputPort("sim.tip_position"), builder, 0.05)
        carriage_log = LogVectorOutput(station.GetOutputPort("sim.carriage_position"), builder, 0.05)
    diagram = builder.Build()
    diagram.set_name("measurement_job")
    return JobParts(diagram=diagram, station=station, planner=planner, estimator=estimator,
                    controller=controller, logger=logger, geometry=geom, machine=machine,
                    tip_log=tip_log, carriage_log=carriage_log)


# --------------------------------------------------------------------------
# Running and reporting
# --------------------------------------------------------------------------
@dataclass
class JobResult:
    ok: bool  # all points measured (mode DONE)
    mode: str  # final controller mode
    fault: str  # "" or the fault reason
    n_targets: int
    n_points: int  # points recorded
    controller: str
    estimator: str
    plant: str
    sim_time: float  # [s]
    wall_time: float  # [s] simulation only
    rtf: float  # real-time factor of the closed loop
    motors_stopped: bool  # stages idle and stop asserted at the end (FAULT) / idle (DONE)
    measured: np.ndarray  # (N, 3) [m]
    true: np.ndarray  # (N, 3) [m] true ball centre at each reading
    cov: np.ndarray  # (N, 3, 3) [m^2]
    point_times: np.ndarray  # (N,) duration of each point (transit start -> next) [s]
    fit: F.SphereFit | None = None  # of the measured centres, probe-radius compensated
    fit_true: F.SphereFit | None = None  # of the true centres, compensated
    true_radius: float = float("nan")
    true_centre: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    mahalanobis2: np.ndarray = field(default_factory=lambda: np.zeros(0))
    coverage95: float = float("nan")  # fraction of points inside their predicted 95 % ellipsoid
    positioning_error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # |true - target| [m]
    out_dir: Path | None = None
    report: dict = field(default_factory=dict)

    @property
    def radius_error(self) -> float:
        return float(self.fit.radius - self.true_radius) if self.fit is not None else float("nan")

    @property
    def form_error(self) -> float:
        return float(self.fit.form_error) if self.fit is not None else float("nan")

    @property
    def errors(self) -> np.ndarray:
        return self.measured - self.true


def estimate_duration(job: JobSpec, n_points: int) -> float:
    """A generous bound of the simulated time ``n_points`` PtMeas take [s] (the run's time limit)."""
    per = (job.approach_distance + job.approach_overrun) / job.approach_speed
    per += 2 * job.retract_distance / job.retract_speed + 30.0
    if job.touch_speed > 0:
        per += (job.touch_backoff + job.touch_overrun + job.approach_speed / job.control_rate) / job.touch_speed
    return 30.0 + n_points * per


class JobRun:
    """A job diagram's Simulator and its chunked loop (``run_job``; ``run_hardware_job`` at real-time rate).

    ``status`` is the controller's status after the last chunk (None before the
    first), kept when the loop ends by an exception (Ctrl-C on the machine);
    ``elapsed()`` is the wall time since ``run`` initialized the Simulator (before
    that: since construction).
    """

    def __init__(self, parts: JobParts, realtime_rate: float | None = None):
        self.parts = parts
        self.sim = Simulator(parts.diagram)
        if realtime_rate is not None:
            self.sim.set_target_realtime_rate(realtime_rate)
        self.ctx = self.sim.get_mutable_context()
        self.cctx = parts.controller.GetMyContextFromRoot(self.ctx)
        self.status = None
        self._wall0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self._wall0

    def run(self, t_limit: float, chunk: float, progress=None, check=None, until=None):
        """Initialize, advance in ``chunk`` s steps until DONE or FAULT or the time limit, settle.

        After each chunk: ``progress(t, status)``, then ``check(t, status)``; a true
        ``check`` ends the loop too. ``until(t, status)``: the run has finished (default:
        DONE); it may queue further commands and return False. Then 0.3 s more, for the
        stages to come to rest (a fault stops them: the result shows that they did).
        Returns the last status before that settling.
        """
        status_port = self.parts.controller.GetOutputPort("status")
        self.sim.Initialize()
        self._wall0 = time.perf_counter()
        t = 0.0
        while t < t_limit:
            t = min(t + chunk, t_limit)
            self.sim.AdvanceTo(t)
            self.status = status = status_port.Eval(self.cctx)
            if progress is not None:
                progress(t, status)
            stop = check is not None and check(t, status)
            if status.failed or stop or (until(t, status) if until is not None else status.done):
                break
        self.sim.AdvanceTo(self.ctx.get_time() + 0.3)
        return self.status


@dataclass
class JobPoints:
    """The measured points a JobResult is made of: from the run (``run_points``) or from the CSVs on disk."""
    measured: np.ndarray  # (N, 3) [m]
    true: np.ndarray  # (N, 3) [m], NaN where there is no truth
    cov: np.ndarray  # (N, 3, 3) [m^2]
    point_times: np.ndarray  # (N,) [s]
    positioning_error: np.ndarray = field(default_factory=lambda: np.zeros(0))  # |true - target| [m]


def run_points(parts: JobParts, cctx, job: JobSpec) -> JobPoints:
    """The points the controller recorded in this run, with the logger's true tips and positioning errors."""
    points: list[MeasuredPoint] = list(parts.controller.state(cctx).points)
    if parts.logger is not None and parts.logger.true_tips:
        true = np.array(parts.logger.true_tips[:len(points)])
    else:
        true = np.full((len(points), 3), np.nan)
    # Time per point: from the start of its transit to the start of the next one (the
    # last: to its reading plus the retract).
    starts = np.array([p.t_start for p in points])
    point_times = np.diff(np.r_[starts, points[-1].t + job.retract_distance / job.retract_speed]) \
        if points else np.zeros(0)
    res = JobPoints(measured=np.array([p.tip for p in points]).reshape(-1, 3), true=true,
                    cov=np.array([p.cov for p in points]).reshape(-1, 3, 3), point_times=point_times)
    if parts.logger is not None and parts.logger.positioning_rows:
        res.positioning_error = np.array([float(r[11]) * 1e-6 if r[11] else np.nan
                                          for r in parts.logger.positioning_rows])
    return res


def run_to_end(parts: JobParts, run: "JobRun", session, measure):
    """``measure()`` (which runs ``run`` and returns the last status) to its end, the same way
    for every command run: Ctrl-C on the machine (``session``, a ``HardwareSession``, or None)
    ends it defined, the session is closed (its stages stopped unless the run finished), the
    point logger flushed. Returns (status, wall time [s], fault text)."""
    status_port = parts.controller.GetOutputPort("status")
    try:
        status = measure()
    except KeyboardInterrupt:
        if session is None:
            raise
        session.interrupted = True
        status = status_port.Eval(run.cctx)
    finally:
        if session is not None:
            session.close(ok=bool(status_port.Eval(run.cctx).done))
    wall = session.wall if session is not None else run.elapsed()
    if parts.logger is not None and session is None:
        parts.diagram.ForcedPublish(run.ctx)
    fault = session.fault_text(status) if session is not None and (session.cause or session.interrupted) \
        else (status.fault if status is not None else "")
    return status, wall, fault


def run_job(scenario: Scenario, out_dir=None, plant: str | None = None, meshcat: bool = False,
            interpose=None, progress=None, write_outputs: bool = True) -> JobResult:
    """Build and run the job; write the outputs into ``out_dir`` (if given).

    A folder that holds measured points is not reused: the run goes to the first free
    ``<out_dir>.2``, ``.3``, ... (``result.out_dir``; ``result.report["note"]`` says so).
    """
    from diagrams import run_folder as RF

    job = scenario.job.validate()
    out, note = RF.fresh_folder(out_dir, refuse=False) if out_dir is not None else (None, "")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    parts = build_job_diagram(scenario, out, plant=plant, interpose=interpose, replay_log=meshcat)
    if out is not None:
        RF.write_manifest(out, job_manifest(scenario, parts))
    run = JobRun(parts)
    t_limit = job.max_sim_time if job.max_sim_time > 0 else estimate_duration(job, len(parts.geometry.targets))
    status = run.run(t_limit, chunk=0.5, progress=progress)
    wall = run.elapsed()
    if parts.logger is not None:
        parts.diagram.ForcedPublish(run.ctx)
    mstat = parts.station.GetOutputPort("motors.status").Eval(parts.station.GetMyContextFromRoot(run.ctx))
    stop = parts.controller.GetOutputPort("motors.stop").Eval(run.cctx)[0]
    return finish_job(scenario, parts, run.ctx, run_points(parts, run.cctx, job), ok=bool(status.done),
                      mode=status.mode, fault=status.fault,
                      motors_stopped=bool(np.all(mstat == 0) and (stop > 0.5 or status.done)), wall=wall,
                      out=out, write_outputs=write_outputs, meshcat=meshcat,
                      sections={"note": note} if note else None)


def job_manifest(scenario: Scenario, parts: JobParts) -> dict:
    """What a sphere job's points belong to (``diagrams/run_folder.py``): checked on resume."""
    from diagrams import run_folder as RF

    g = parts.geometry
    return {"job": scenario.job.kind, "machine": scenario.machine, "as_built": as_built_report(scenario),
            "workpiece": scenario.job.workpiece,
            "sphere_centre_um": [round(float(v) * 1e6) for v in g.centre], "sphere_radius_um": round(g.radius * 1e6),
            "points_planned": len(g.targets),
            "nominal_touches_um": [[round(float(v) * 1e6) for v in t.contact] for t in g.targets],
            "scenario_hash": RF.scenario_hash(scenario), "versions": RF.software_versions()}


def finish_job(scenario: Scenario, parts: JobParts, ctx, pts: JobPoints, *, ok: bool, mode: str, fault: str,
               motors_stopped: bool, wall: float, out: Path | None = None, write_outputs: bool = True,
               meshcat: bool = False, sections: dict | None = None, text_lines=(),
               json_default=float) -> JobResult:
    """The JobResult of a finished job (sphere fit, coverage, report) and its outputs in ``out``.

    ``ctx`` is the job diagram's root context at the end; ``pts`` the points to
    fit. ``sections`` are added to the report (``run_hardware_job``: ``hardware``),
    ``text_lines`` to report.txt; ``json_default`` serialises what JSON cannot.
    With ``out`` and ``write_outputs``: sphere.png, report.json, report.txt and
    (``meshcat``) replay.html.
    """
    job = scenario.job
    g = parts.geometry
    sim_time = ctx.get_time()
    measured, true, cov = pts.measured, pts.true, pts.cov
    res = JobResult(ok=ok, mode=mode, fault=fault, n_targets=len(g.targets), n_points=len(measured),
                    controller=job.controller, estimator=resolve_estimator(job), plant=parts.station.plant_kind,
                    sim_time=sim_time, wall_time=wall, rtf=sim_time / wall if wall > 0 else math.inf,
                    motors_stopped=motors_stopped, measured=measured, true=true, cov=cov,
                    point_times=pts.point_times, true_radius=g.true_radius, true_centre=g.true_centre,
                    out_dir=out, positioning_error=pts.positioning_error)
    if len(measured) >= 5:
        # The measured centres: the qualified (effective) ball radius if the job has one;
        # the true ball centres: the ball's own radius.
        res.fit = F.compensate_probe_radius(F.fit_sphere(measured), effective_ball_radius(job, g))
        if np.all(np.isfinite(true)):
            res.fit_true = F.compensate_probe_radius(F.fit_sphere(true), g.ball_radius)
    predicted = len(measured) and np.all(np.isfinite(cov)) and \
        float(np.min(np.trace(cov, axis1=1, axis2=2))) > (1e-9) ** 2  # an error model to compare with
    if predicted and np.all(np.isfinite(true)):
        e = measured - true
        with np.errstate(invalid="ignore"):
            m2 = np.array([ei @ np.linalg.solve(ci, ei) if np.linalg.cond(ci) < 1e20 else np.nan
                           for ei, ci in zip(e, cov)])
        res.mahalanobis2 = m2
        if np.all(np.isfinite(m2)):
            res.coverage95 = float(np.mean(m2 <= CHI2_3_95))
    points = list(parts.controller.state(parts.controller.GetMyContextFromRoot(ctx)).points)
    res.report = make_report(scenario, res, parts, points)
    res.report.update(sections or {})
    if out is not None and write_outputs:
        try:
            plot_job(res, out / "sphere.png")
        except Exception as exc:  # a plot must never lose the measurement
            res.report["plot_error"] = str(exc)
        write_reports(res, out, text_lines=text_lines, json_default=json_default)
        if meshcat and parts.tip_log is not None:
            tl = parts.tip_log.FindLog(ctx)
            cl = parts.carriage_log.FindLog(ctx)
            write_replay(parts, res, out / "replay.html", (tl.sample_times(), tl.data(), cl.data()))
    return res
