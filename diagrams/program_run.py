"""Running a measurement program on the executor, and what it measured.

``run_program(program, scenario, out_dir)`` validates and plans the program
(``diagrams/program.py``; nothing moves when it is refused), places the part's
workpieces in the simulated machine (they are the truth the probe touches),
sends one PtMeas per nominal touch to the executor and runs the simulation (the
hardware station with ``hardware=True``). With an alignment, the datum features
are measured first; the part frame they give (``analysis.evaluations``) moves the
nominal touches of the other features before they are sent. Then every feature
is fitted (``analysis.fits``, weighted by the points' covariances, the stylus
ball radius compensated) and evaluated against its tolerance with a pass / fail
/ undecided verdict (ISO 14253-1, k = 2).

Outputs in ``out_dir``: ``points.csv`` (every point, appended as it is
measured), ``points_<feature>.csv``, ``features.csv`` (fitted parameters with
standard uncertainties), ``report.json``, ``report.txt`` and ``report.html``
(``diagrams/program_html.py``: the evaluations against their tolerances, the points
and fitted features in 3-D, the residuals per feature).
"""
from __future__ import annotations

import copy
import csv
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from analysis import evaluations as EV
from analysis import fits as FT
from analysis.machine import load_machine
from diagrams import job as J
from diagrams import run_folder as RF
from diagrams.program import (FORM_EVALUATIONS, Program, check_reachable, plan_features, placed_workpieces,
                              to_machine, validate_program)
from diagrams.scenario import Scenario, as_built_report, initial_heights
from systems.commands import CommandQueue, PtMeas


@dataclass
class FeatureResult:
    name: str
    kind: str
    inside: bool
    surface_nominal: np.ndarray  # (N, 3) nominal surface points as sent (machine frame) [m]
    normals: np.ndarray  # (N, 3) outward normals as sent
    measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # ball centres [m]
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))  # [m^2]
    true: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # true ball centres (simulation) [m]
    fit: object = None  # FeatureFit of the surface (ball radius compensated)
    fit_true: object = None  # the same of the true ball centres (simulation)
    problem: str = ""
    z_used: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # pivot heights each estimate used [m]
    laser: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # laser readings [m]


@dataclass
class EvaluationResult:
    name: str
    kind: str
    features: list
    value: float
    u: float  # standard uncertainty
    nominal: float
    lower: float | None  # tolerance limits (absolute), None: open
    upper: float | None
    verdict: str  # pass | fail | undecided | not evaluated
    true_value: float = math.nan  # from the true ball centres (simulation)
    unit: str = "m"
    problem: str = ""
    u_points: float = math.nan  # the fits' propagation of the points' covariances (points independent)
    bias: float = math.nan  # the virtual CMM's mean error of this result, inside u (see _task_uncertainty)
    u_geometry: str = ""  # what the virtual machines' geometry stood for
    interval_95: tuple = (math.nan, math.nan)  # the true value's 95 % coverage interval from the virtual CMM

    @property
    def deviation(self) -> float:
        return self.value - self.nominal


@dataclass
class ProgramResult:
    ok: bool
    fault: str
    program: str
    features: list
    evaluations: list
    frame: object = None  # PartFrame from the alignment (None: nominal placement)
    sim_time: float = 0.0
    wall_time: float = 0.0
    out_dir: Path | None = None
    report: dict = field(default_factory=dict)


def _orient(fp) -> np.ndarray:
    m = np.mean(fp.normals, axis=0)
    return m / np.linalg.norm(m) if np.linalg.norm(m) > 1e-9 else np.array([0.0, 0.0, 1.0])


def fit_feature(kind: str, points, cov, normals, inside: bool, ball_radius: float):
    """The feature's surface fit from ball centres: fitted, then the ball radius compensated.

    Planes, lines and points move by the ball radius against their outward normal;
    circles, cylinders and spheres change radius (a bore grows, a boss shrinks).
    """
    pts = np.asarray(points, float)
    nrm = np.mean(normals, axis=0)
    nrm = nrm / np.linalg.norm(nrm) if np.linalg.norm(nrm) > 1e-9 else np.array([0.0, 0.0, 1.0])
    axis_up = np.array([0.0, 0.0, 1.0])
    if kind == "point":
        f = FT.fit_point(pts, point_cov=cov)
        return replace(f, point=np.asarray(f.point) - ball_radius * nrm)
    if kind == "plane":
        f = FT.fit_plane(pts, orient=nrm, point_cov=cov)
        return replace(f, point=np.asarray(f.point) - ball_radius * np.asarray(f.direction))
    if kind == "line":
        f = FT.fit_line(pts, point_cov=cov)
        return replace(f, point=np.asarray(f.point) - ball_radius * nrm)
    sign = 1.0 if inside else -1.0
    if kind == "circle":
        f = FT.fit_circle(pts, orient=axis_up, point_cov=cov)
    elif kind == "cylinder":
        f = FT.fit_cylinder(pts, orient=axis_up, point_cov=cov)
    elif kind == "sphere":
        f = FT.fit_sphere(pts, point_cov=cov)
    else:
        raise ValueError(f"unknown feature kind {kind!r}")
    return replace(f, radius=float(f.radius) + sign * ball_radius)


def _point_sigma_normal(cov, normals) -> float:
    """Rms standard uncertainty of the points along their normals [m]."""
    v = np.einsum("ni,nij,nj->n", normals, cov, normals)
    return float(np.sqrt(np.mean(np.clip(v, 0, None)))) if len(v) else math.nan


def evaluate(program: Program, features: dict, frame, use_true: bool = False) -> list[EvaluationResult]:
    """Every evaluation of the program on the fitted features (``use_true``: on the true-centre fits)."""
    out = []
    for e in program.evaluations:
        fr = [features[n] for n in e.features]
        fits = [f.fit_true if use_true else f.fit for f in fr]
        if e.datum:  # orientation: the datum's fit is needed too
            d = features[e.datum]
            fits.append(d.fit_true if use_true else d.fit)
        tol = list(e.tolerance)
        if e.kind in FORM_EVALUATIONS or e.kind in ("parallelism", "perpendicularity"):
            lower, upper = None, e.nominal + tol[-1]
        else:
            lower, upper = (e.nominal + tol[0], e.nominal + tol[1]) if len(tol) == 2 else (None, e.nominal + tol[0])
        res = EvaluationResult(name=e.name, kind=e.kind, features=list(e.features), value=math.nan, u=math.nan,
                               nominal=e.nominal, lower=lower, upper=upper, verdict="not evaluated",
                               unit="rad" if e.kind == "angle" else "m")
        if any(f is None for f in fits):
            res.problem = "a feature was not measured or could not be fitted"
            out.append(res)
            continue
        if e.kind == "position" and frame is None:
            al = program.part.alignment
            res.problem = (f"no part frame: a datum of the {al.method} alignment ({al.primary}, {al.secondary}, "
                           f"{al.tertiary}) was not measured or could not be fitted")
            out.append(res)
            continue
        try:
            if e.kind in ("diameter", "radius"):
                ev = EV.size(fits[0], e.kind)
            elif e.kind == "distance":
                ev = EV.distance(fits[0], fits[1])
            elif e.kind == "angle":
                ev = EV.angle(fits[0], fits[1])
            elif e.kind == "position":
                ev = EV.true_position(fits[0], frame, np.asarray(e.position, float))
            elif e.kind in FORM_EVALUATIONS:
                f0 = fr[0]
                pts = f0.true if use_true else f0.measured
                ev = EV.form(fits[0], pts, u_point=_point_sigma_normal(f0.cov, f0.normals))
            else:
                f0, datum = fr[0], features[e.datum]
                dfit = datum.fit_true if use_true else datum.fit
                pts = f0.true if use_true else f0.measured
                fn = EV.parallelism if e.kind == "parallelism" else EV.perpendicularity
                ev = fn(pts, dfit, feature=f0.kind, u_point=_point_sigma_normal(f0.cov, f0.normals))
            res.value, res.u = float(ev.value), float(ev.u)
            res.verdict = EV.decide(res.value, res.u, lower, upper)
        except (ValueError, np.linalg.LinAlgError) as exc:
            res.problem = str(exc)
        out.append(res)
    return out


def _frame_from(program: Program, features: dict, use_true: bool = False):
    al = program.part.alignment
    if not al.method:
        return None
    fits = [getattr(features[n], "fit_true" if use_true else "fit") for n in (al.primary, al.secondary, al.tertiary)]
    if any(f is None for f in fits):
        return None
    fn = EV.align_321 if al.method == "321" else EV.align_plane_line_point
    return fn(*fits)


def _nominal_frame(program: Program, plans=None, ball_radius: float = 0.0):
    """The part frame at the part's nominal placement (machine frame).

    With an alignment: the frame its datum features give at their nominal geometry
    (``plans``' nominal touches), so that the measured frame moves the nominal touches
    by the part's real displacement; without: the placement (``part.position``, ``yaw``).
    """
    from diagrams.program import part_rotation

    al = program.part.alignment
    if al.method and plans is not None:
        nominal = {}
        for fp in plans:
            if fp.spec.name in (al.primary, al.secondary, al.tertiary):
                r = FeatureResult(name=fp.spec.name, kind=fp.spec.kind, inside=fp.spec.inside,
                                  surface_nominal=fp.surface, normals=fp.normals)
                r.fit = fit_feature(fp.spec.kind, fp.contacts, None, fp.normals, fp.spec.inside, ball_radius)
                nominal[fp.spec.name] = r
        return _frame_from(program, nominal)
    return EV.frame_from(part_rotation(program.part), np.asarray(program.part.position, float))


def scenario_with_part(scenario: Scenario, program: Program, urls: dict | None = None) -> Scenario:
    """The scenario whose workpieces are the program's part at its nominal placement (and ``urls``)."""
    sc = copy.deepcopy(scenario)
    sc.workpieces = placed_workpieces(program.part)
    if urls:
        sc.hardware = {**(sc.hardware or {}), **{k: v for k, v in urls.items() if v}}
    return sc


def run_program(program: Program, scenario: Scenario, out_dir=None, *, plant: str | None = None,
                progress=None, chunk: float = 0.5, queue: CommandQueue | None = None, hardware: bool = False,
                urls: dict | None = None, truth=None, realtime_rate: float = 1.0,
                open_timeout: float = 5.0, resume: bool = False, n_trials: int = 150) -> ProgramResult:
    """Validate, plan, measure, fit and evaluate ``program`` (see the module docstring).

    ``hardware``: on the hardware station (``urls`` or ``scenario.hardware``; ``truth``:
    sim-backed emulators' ``SimulatedMachine``, started with ``scenario_with_part``'s
    scenario so that they hold the part), at ``realtime_rate``; the devices are opened
    and the pre-flight walks the touches from where the stages are before anything moves.

    Each result's uncertainty is task-specific (``_task_uncertainty``: ``n_trials`` virtual
    machines of ``analysis/virtual_cmm.py`` measure the nominal part along the same touches);
    ``u_points`` keeps the fits' propagation of independent point covariances for
    comparison. ``n_trials = 0``: that propagation only.

    Measured points are never overwritten: ``out_dir`` holding points is refused unless
    ``resume``, which checks ``manifest.json`` (the same program, machine and touches)
    and every row on disk, keeps those points and measures the rest.
    """
    from diagrams.hardware_job import HardwareNotStarted, HardwareSession
    from diagrams.hardware_station import hardware_urls

    validate_program(program)
    sc = scenario_with_part(scenario, program, urls)
    if hardware:
        hardware_urls(sc)  # fail early, naming what is missing
        plant = "hardware"
    job = sc.job.validate()
    machine = load_machine(sc.machine)
    rb = float(machine.probe.stylus_ball_radius)
    plans = plan_features(program, rb)
    if not hardware:
        check_reachable(machine, job, plans, sc.workpieces, initial_heights(sc, machine))
    # the ball radius the fits compensate: the qualified (effective) one if the job has it
    # (``microcmm simulate --qualify``: the nominal less the mean pre-travel), else the nominal
    rb_fit = job.effective_ball_radius if job.effective_ball_radius > 0 else rb
    out = Path(out_dir) if out_dir is not None else None
    al = program.part.alignment
    datums = [al.primary, al.secondary, al.tertiary] if al.method else []
    order = [i for i, fp in enumerate(plans) if fp.spec.name in datums] + \
            [i for i, fp in enumerate(plans) if fp.spec.name not in datums]
    owner: dict[int, tuple[int, int]] = {}  # command id -> (feature index, point index)
    next_id = [1]

    def commands_for(i, transform=None):
        fp = plans[i]
        c, d = fp.contacts, fp.directions
        if transform is not None:
            c, d = transform(c, d)
        cmds = []
        for k in range(len(c)):
            if (i, k) in prior:  # measured in an earlier run (resume)
                continue
            cid = next_id[0]
            next_id[0] += 1
            owner[cid] = (i, k)
            cmds.append(PtMeas(id=cid, nominal=tuple(map(float, c[k])), direction=tuple(map(float, d[k]))))
        return cmds

    phase1 = [i for i in order if plans[i].spec.name in datums or not datums]
    rest = [i for i in order if datums and plans[i].spec.name not in datums]
    sequence = [(i, k) for i in phase1 + rest for k in range(len(plans[i].contacts))]
    manifest = _manifest(program, sc, plans, sequence)
    prior = _prior_points(out, manifest, sequence, resume) if out is not None else {}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        RF.write_manifest(out, manifest)
    first = [c for i in phase1 for c in commands_for(i)]
    queue = queue if queue is not None else CommandQueue()
    parts = J.build_job_diagram(sc, out, plant=plant, queue=queue, commands=first, truth=truth,
                                resume=bool(prior), first_point=len(prior) + 1)
    run = J.JobRun(parts, realtime_rate=realtime_rate if hardware else None)
    session = None
    if hardware:
        session = HardwareSession(parts, run, open_timeout)
        try:  # the pre-flight (hw_interface/preflight.py): homed stages, probe, laser consistency
            session.open(preflight=dict(scenario=sc, home=False, log=None, resume=bool(prior)))
        except HardwareNotStarted:
            session.close(ok=False)
            raise RuntimeError(f"the devices did not open: {session.cause}") from None
        try:  # the pre-flight from where the stages are, before anything moves
            check_reachable(machine, job, plans, sc.workpieces, parts.controller.state(run.cctx).z_cmd)
        except ValueError:
            session.close(ok=True)
            raise
    n_total = sum(len(fp.contacts) for fp in plans)
    t_limit = job.max_sim_time if job.max_sim_time > 0 else J.estimate_duration(job, n_total)
    results = {fp.spec.name: FeatureResult(name=fp.spec.name, kind=fp.spec.kind, inside=fp.spec.inside,
                                           surface_nominal=fp.surface, normals=fp.normals) for fp in plans}
    status, wall, fault = J.run_to_end(parts, run, session, lambda: _measure(
        program, parts, run, session, queue, plans, results, rest, owner, commands_for, rb, rb_fit, t_limit, chunk,
        progress, prior))
    _collect(parts, run, owner, plans, results, rb_fit, prior)
    frame = _frame_from(program, results) if al.method else None
    true_frame = _frame_from(program, results, use_true=True) if al.method else None
    evals = evaluate(program, results, frame if al.method else _nominal_frame(program))
    true_evals = evaluate(program, results, true_frame if al.method else _nominal_frame(program), use_true=True)
    for e, tr in zip(evals, true_evals):
        e.true_value = tr.value
    _task_uncertainty(program, sc, machine, job, results, evals, rb_fit, n_trials)
    ok = bool(status is not None and not status.failed and (session is None or session.ok) and
              all(len(r.measured) == len(p.contacts) for r, p in zip(results.values(), plans)))
    res = ProgramResult(ok=ok, fault=fault, program=program.name,
                        features=list(results.values()), evaluations=evals, frame=frame,
                        sim_time=run.ctx.get_time(), wall_time=wall, out_dir=out)
    res.report = program_report(program, sc, res)
    if session is not None:
        res.report["hardware"] = session.section(realtime_rate)
    if out is not None:
        write_program_outputs(res, out)
    return res


def _measure(program, parts, run, session, queue, plans, results, rest, owner, commands_for, rb, rb_fit,
             t_limit, chunk, progress, prior):
    """The run: chunks of simulated time until every command has ended, a fault, or the time limit.

    With an alignment, the moment the datums are measured the part frame they give
    moves the remaining features' touches, which are then queued. Returns the last status.
    """
    sent_rest = [not rest]

    def until(t, status):
        if not status.done:
            return False
        if not sent_rest[0]:
            # the datums are measured: the part frame moves the other features' touches
            _collect(parts, run, owner, plans, results, rb_fit, prior)
            T = _transform(_nominal_frame(program, plans, rb), _frame_from(program, results))
            for i in rest:
                for c in commands_for(i, T):
                    queue.put(c)
            sent_rest[0] = True
            return False
        return _all_finished(parts, run, owner)

    run.run(t_limit, chunk, progress=progress, check=session.check if session is not None else None, until=until)
    return parts.controller.GetOutputPort("status").Eval(run.cctx)


def _manifest(program: Program, scenario: Scenario, plans, sequence) -> dict:
    """What a run's points belong to: checked on resume so that two setups never mix."""
    import hashlib

    from pydrake.common.yaml import yaml_dump_typed

    touches = [[round(float(v) * 1e6) for v in plans[i].contacts[k]] for i, k in sequence]  # um
    return {"program": program.name,
            "program_sha256": hashlib.sha256(yaml_dump_typed(program).encode()).hexdigest(),
            "machine": scenario.machine, "touches": len(sequence), "nominal_touches_um": touches,
            "scenario_hash": RF.scenario_hash(scenario), "versions": RF.software_versions()}


def _prior_points(out: Path, manifest: dict, sequence, resume: bool) -> dict:
    """The points already in ``out`` (resume), validated row by row against the manifest."""
    if not resume:
        RF.fresh_folder(out, refuse=True)
        return {}
    rows = RF.point_rows(out / "points.csv")
    if not rows:
        return {}
    RF.check_manifest(out, manifest)
    if len(rows) > len(sequence):
        raise ValueError(f"cannot resume: {out / 'points.csv'} holds {len(rows)} points, the program plans "
                         f"{len(sequence)}")

    def mm3(r, keys):
        try:
            return np.array([float(r[k]) for k in keys]) * 1e-3
        except (KeyError, TypeError, ValueError):
            return np.full(3, np.nan)

    prior = {}
    for n, r in enumerate(rows, start=1):
        v = np.array([float(r[k]) for k in RF.POINT_FIELDS])
        c = v[3:] * 1e-12
        cov = np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])
        prior[sequence[n - 1]] = (v[:3] * 1e-3, cov, mm3(r, ("true_x_mm", "true_y_mm", "true_z_mm")),
                                  mm3(r, ("carriage_a_mm", "carriage_b_mm", "carriage_c_mm")),
                                  mm3(r, ("ra_mm", "rb_mm", "rc_mm")))
    return prior


def _geometry_deviations(scenario: Scenario, machine, n: int, rng):
    """(n, 21) deviations of the virtual machines' geometry from the preset, and what they stand for.

    The twin's own deviations are never used (they are the truth). A calibrated preset carries
    its identification's covariance (``Machine.geometry_covariance``): the virtual machines are
    drawn from it. With an as-built budget and the controller on the nominal preset the twin
    deviates from, from that budget (the geometry known only to it). Otherwise (an ideal twin)
    the preset is exact.
    """
    from analysis import virtual_cmm as V
    from analysis.as_built import draw_deviations
    from analysis.identification import PARAM_NAMES

    ab = scenario.as_built
    if machine.geometry_covariance:
        return (V.covariance_deviations(machine.geometry_covariance, n, rng),
                f"drawn from the calibration's covariance of {machine.name}")
    if ab.active and ab.budget and not ab.preset:
        return draw_deviations(ab.budget, int(rng.integers(2**31)), n), f"drawn from the budget {ab.budget}"
    why = "the preset exactly" if not ab.active else f"the preset {scenario.machine} taken as exact"
    return np.zeros((n, len(PARAM_NAMES))), why


def _task_uncertainty(program, scenario, machine, job, results, evals, rb, n_trials: int, seed: int = 20141):
    """Each evaluation's u from the virtual CMM (``analysis/virtual_cmm.py``), ISO 15530-4 style.

    ``n_trials`` virtual machines measure the nominal part along the same touches: the
    geometry from ``_geometry_deviations``, each machine's own device errors (stage scale and
    per-move drift, laser linearity, Abbe and cosine errors drawn per machine; noise and probe
    repeatability per touch; the pre-travel the fit does not remove). Their points are the ideal
    ball centres (``rb`` out from the nominal surface) plus the simulated errors, refitted and
    evaluated like the measured ones. ``u = sqrt(s^2 + b^2)``: s the spread of the results, b
    their mean error against the ideal points' result, an uncorrected systematic error
    (``bias``; the one-sided pre-travel of an unqualified probe is one, a form's own noise
    floor another), so that u covers what the measurement is expected to err by.
    """
    from analysis import virtual_cmm as V
    from analysis.task_uncertainty import spread

    for e in evals:
        e.u_points = e.u
    feats = [r for r in results.values() if len(r.measured)]
    if n_trials <= 0 or not feats or any(r.fit is None for r in results.values()):
        return
    S = np.vstack([r.surface_nominal for r in feats])
    Nn = np.vstack([r.normals for r in feats])
    rb_nominal = float(machine.probe.stylus_ball_radius)
    rng = np.random.default_rng(seed + int(scenario.random_seed))
    dev, geometry = _geometry_deviations(scenario, machine, n_trials, rng)
    qualified = job.effective_ball_radius > 0
    try:
        E = V.program_errors(machine, dev, S + rb_nominal * Nn, -Nn, V.device_model(scenario, machine), rng,
                             scene=scenario.workpieces, job=job, start_heights=initial_heights(scenario, machine),
                             estimator=J.resolve_estimator(job),
                             weights=J.station_weights(scenario, machine, job.n_average), ball_radius=rb,
                             ball_radius_u=job.effective_ball_radius_u if qualified else 0.0)
    except ValueError as exc:  # an estimator or a touch the virtual CMM cannot model: u_points stays
        for e in evals:
            e.problem = (e.problem + "; " if e.problem else "") + f"task uncertainty not simulated: {exc}"
        return
    ideal = S + rb * Nn
    idx = np.cumsum([0] + [len(r.measured) for r in feats])

    def evaluate_points(points):
        trial = {r.name: copy.copy(r) for r in results.values()}
        for j, r in enumerate(feats):
            q = trial[r.name]
            q.measured = points[idx[j]:idx[j + 1]]
            try:
                q.fit = fit_feature(r.kind, q.measured, r.cov, r.normals, r.inside, rb)
            except (ValueError, np.linalg.LinAlgError):
                q.fit = None
        frame = _frame_from(program, trial) if program.part.alignment.method else _nominal_frame(program)
        return {ev.name: ev.value for ev in evaluate(program, trial, frame)}

    reference = evaluate_points(ideal)
    values = {e.name: [] for e in evals}
    for t in range(n_trials):
        if not np.all(np.isfinite(E[t])):
            continue
        for name, v in evaluate_points(ideal + E[t]).items():
            values[name].append(v)
    for e in evals:
        s, mean = spread(values[e.name])
        b = mean - reference.get(e.name, math.nan)
        if np.isfinite(s) and np.isfinite(b) and np.isfinite(e.value):
            lo, hi = V.ps_interval(np.asarray(values[e.name], float) - reference[e.name])
            e.interval_95 = (float(e.value - hi), float(e.value - lo))  # where the true value lies (JCGM 101)
            e.bias = float(b)
            e.u = float(math.hypot(s, b))
            e.u_geometry = geometry
            e.verdict = EV.decide(e.value, e.u, e.lower, e.upper)


def _all_finished(parts, run, owner) -> bool:
    done = {e.id for e in parts.controller.state(run.cctx).events if e.status in ("done", "failed")}
    return all(cid in done for cid in owner)


def _transform(nominal, measured):
    """Map nominal machine-frame touches through (measured frame) o (nominal frame)^-1."""
    if measured is None:
        return None

    def T(c, d):
        cp = nominal.to_part(c)
        dp = nominal.direction_to_part(d)
        return measured.to_machine(cp), measured.direction_to_machine(dp)
    return T


def _collect(parts, run, owner, plans, results, rb, prior=None):
    """Each feature's measured points from the executor's events (and ``prior``: those on disk), by point."""
    st = parts.controller.state(run.cctx)
    pts = list(st.points)
    true = parts.logger.true_tips if parts.logger is not None else []
    got = dict(prior or {})  # (feature index, point index) -> (tip, cov, true)
    for e in st.events:
        if e.status == "done" and e.point >= 0 and e.id in owner:
            p = pts[e.point]
            got[owner[e.id]] = (p.tip, p.cov, true[e.point] if e.point < len(true) else np.full(3, np.nan),
                                p.z_carriage, p.laser)
    for i, fp in enumerate(plans):
        r = results[fp.spec.name]
        ks = sorted(k for (j, k) in got if j == i)
        m = [got[(i, k)][0] for k in ks]
        c = [got[(i, k)][1] for k in ks]
        tr = [got[(i, k)][2] for k in ks]
        r.z_used = np.array([got[(i, k)][3] for k in ks]).reshape(-1, 3)
        r.laser = np.array([got[(i, k)][4] for k in ks]).reshape(-1, 3)
        r.measured = np.array(m).reshape(-1, 3)
        r.cov = np.array(c).reshape(-1, 3, 3)
        r.true = np.array(tr).reshape(-1, 3)
        if len(ks):
            r.normals = fp.normals[ks]
        r.fit = r.fit_true = None
        r.problem = ""
        if len(r.measured) == len(fp.contacts):
            try:
                r.fit = fit_feature(r.kind, r.measured, r.cov, r.normals, r.inside, rb)
                if np.all(np.isfinite(r.true)):
                    r.fit_true = fit_feature(r.kind, r.true, None, r.normals, r.inside, rb)
            except (ValueError, np.linalg.LinAlgError) as exc:
                r.problem = f"fit failed: {exc}"
        else:
            r.problem = f"{len(r.measured)} of {len(fp.contacts)} points measured"


# --------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------
def _mm(v):
    return None if v is None or not np.all(np.isfinite(v)) else (np.asarray(v, float) * 1e3).tolist()


def _scaled(v, unit):
    if v is None or not math.isfinite(v):
        return None
    return float(v) * (1e3 if unit == "m" else 180.0 / math.pi)


def _geometry_note(res: ProgramResult) -> str:
    notes = {e.u_geometry for e in res.evaluations if e.u_geometry}
    return ", ".join(sorted(notes)) if notes else "(not simulated: u is the points' propagation)"


def program_report(program: Program, scenario: Scenario, res: ProgramResult) -> dict:
    feats = []
    for f in res.features:
        d = {"name": f.name, "kind": f.kind, "inside": f.inside, "points": int(len(f.measured)),
             "problem": f.problem}
        if f.fit is not None:
            u = f.fit.uncertainties()
            d.update(position_mm=_mm(f.fit.point), direction=None if f.fit.direction is None else
                     np.asarray(f.fit.direction).tolist(), radius_mm=_scaled(f.fit.radius, "m"),
                     u_position_um=float(u.position) * 1e6, u_direction_urad=float(u.direction) * 1e6
                     if math.isfinite(u.direction) else None, u_size_um=float(u.size) * 1e6
                     if math.isfinite(u.size) else None, form_um=float(f.fit.form) * 1e6,
                     rms_residual_um=float(f.fit.rms) * 1e6)
        feats.append(d)
    evals = []
    for e in res.evaluations:
        unit = "mm" if e.unit == "m" else "deg"
        evals.append({"name": e.name, "kind": e.kind, "features": e.features, "unit": unit,
                      "measured": _scaled(e.value, e.unit), "nominal": _scaled(e.nominal, e.unit),
                      "deviation": _scaled(e.deviation, e.unit), "lower": _scaled(e.lower, e.unit),
                      "upper": _scaled(e.upper, e.unit), "u": _scaled(e.u, e.unit),
                      "U_k2": _scaled(2 * e.u, e.unit), "verdict": e.verdict,
                      "u_points_independent": _scaled(e.u_points, e.unit),
                      "simulated_bias": _scaled(e.bias, e.unit),
                      "interval_95": [_scaled(v, e.unit) for v in e.interval_95],
                      "true": _scaled(e.true_value, e.unit),
                      "error": _scaled(e.value - e.true_value, e.unit), "problem": e.problem})
    return {"program": program.name, "machine": scenario.machine, "as_built": as_built_report(scenario),
            "ideal_components": bool(scenario.components.ideal), "random_seed": scenario.random_seed,
            "result": "done" if res.ok else "fault", "fault": res.fault, "features": feats, "evaluations": evals,
            "alignment": program.part.alignment.method or "nominal placement",
            "uncertainty": "task-specific, by the virtual CMM (analysis/virtual_cmm.py): virtual machines measure "
                           "the nominal part along the same touches, each with its own device errors (stage scale "
                           "and drift, laser linearity, Abbe and cosine errors per machine; noise and probe "
                           "repeatability per touch; the pre-travel the fit does not remove) and the geometry "
                           f"{_geometry_note(res)}; u = sqrt(spread^2 + simulated_bias^2) (the mean error kept "
                           "as an uncorrected systematic); u_points_independent: the fits' propagation of the "
                           "points' covariances as if independent; verdicts per ISO 14253-1 with U = 2u",
            "timing": {"sim_time_s": res.sim_time, "wall_time_s": res.wall_time}}


def write_program_outputs(res: ProgramResult, out: Path) -> None:
    """points_<feature>.csv, features.csv, report.json, report.txt (each written atomically)."""
    for f in res.features:
        rows = ["point,x_mm,y_mm,z_mm,sigma_x_um,sigma_y_um,sigma_z_um,cov_xx_um2,cov_xy_um2,cov_xz_um2,"
                "cov_yy_um2,cov_yz_um2,cov_zz_um2,nominal_x_mm,nominal_y_mm,nominal_z_mm,normal_i,normal_j,normal_k,"
                "true_x_mm,true_y_mm,true_z_mm"]
        for k in range(len(f.measured)):
            c = f.cov[k] * 1e12
            vals = [k + 1, *(f.measured[k] * 1e3), *np.sqrt(np.clip(np.diag(c), 0, None)),
                    c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2], *(f.surface_nominal[k] * 1e3),
                    *f.normals[k], *(f.true[k] * 1e3)]
            rows.append(",".join("" if isinstance(v, float) and not math.isfinite(v) else f"{v:.9g}"
                                 if isinstance(v, float) else str(v) for v in vals))
        RF.write_atomic(out / f"points_{f.name}.csv", "\n".join(rows) + "\n")
    rep = res.report
    lines = ["feature,kind,points,x_mm,y_mm,z_mm,i,j,k,radius_mm,u_position_um,u_direction_urad,u_size_um,"
             "form_um,problem"]
    for d in rep["features"]:
        p = d.get("position_mm") or [None] * 3
        dr = d.get("direction") or [None] * 3
        vals = [d["name"], d["kind"], d["points"], *p, *dr, d.get("radius_mm"), d.get("u_position_um"),
                d.get("u_direction_urad"), d.get("u_size_um"), d.get("form_um"), d["problem"]]
        lines.append(",".join("" if v is None else (f"{v:.9g}" if isinstance(v, float) else str(v)) for v in vals))
    RF.write_atomic(out / "features.csv", "\n".join(lines) + "\n")
    RF.write_atomic(out / "report.json", json.dumps(rep, indent=2))
    txt = [f"program {rep['program']} on {rep['machine']}: {rep['result'].upper()}"
           + (f" -- {rep['fault']}" if rep["fault"] else ""), f"alignment: {rep['alignment']}", "",
           f"{'evaluation':24s} {'measured':>14s} {'nominal':>12s} {'deviation':>11s} {'U (k=2)':>9s} "
           f"{'tolerance':>21s}  verdict"]
    for e in rep["evaluations"]:
        def f6(v):
            return "-" if v is None else f"{v:.6f}"
        tol = f"[{f6(e['lower'])}, {f6(e['upper'])}]"
        txt.append(f"{e['name']:24s} {f6(e['measured']):>14s} {f6(e['nominal']):>12s} {f6(e['deviation']):>11s} "
                   f"{f6(e['U_k2']):>9s} {tol:>21s}  {e['verdict'].upper()} {e['unit']}"
                   + (f"  ({e['problem']})" if e["problem"] else ""))
    biased = [f"{e['name']} {e['simulated_bias'] * 1e3:+.3f} {'um' if e['unit'] == 'mm' else 'mdeg'}"
              for e in rep["evaluations"] if e.get("simulated_bias") is not None]  # mm -> um, deg -> mdeg
    if biased:
        txt += ["", "U: the virtual CMM's spread and its mean error (kept in U as an uncorrected systematic): "
                + ", ".join(biased)]
    txt.append("")
    for d in rep["features"]:
        txt.append(f"feature {d['name']} ({d['kind']}, {d['points']} points)"
                   + (f": radius {d['radius_mm']:.6f} mm" if d.get("radius_mm") is not None else "")
                   + (f", form {d['form_um']:.3f} um" if d.get("form_um") is not None else "")
                   + (f"  [{d['problem']}]" if d["problem"] else ""))
    tm = rep["timing"]
    txt.append(f"time: simulated {tm['sim_time_s']:.1f} s, wall {tm['wall_time_s']:.1f} s")
    RF.write_atomic(out / "report.txt", "\n".join(txt) + "\n")
    try:
        from diagrams.program_html import write_program_html

        write_program_html(res, out / "report.html")
    except Exception as exc:  # a plot must never lose the measurement: the CSVs and reports are written
        RF.write_atomic(out / "report_html_error.txt", f"{type(exc).__name__}: {exc}\n")
