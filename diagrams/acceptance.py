"""The acceptance test (ISO 10360-style E0 and P_FORM / P_SIZE) on the twin's full diagram.

``run_acceptance(scenario, mpe, out_dir)`` runs the layout of ``analysis/acceptance.py`` through
the command executor: one job diagram (``diagrams/job.py`` ``build_job_diagram(commands=...)``)
per gauge position, whose scenario holds that position's sphere-row gauge as its workpieces
(the scenario's own workpieces are taken away for the E0 runs: the gauge passes through the
envelope's centre), with one PtMeas per touch (nominal ball centre at contact, approach
direction); the executor plans every transit around the gauge's spheres. Each such run first
locates its gauge (5 touches on each end sphere, ``analysis.acceptance.alignment_touches``) and
then, in the same run, measures the lengths on the gauge where it was found (``aligned_touches``). Then one more run
on the scenario's own workpieces: the probing test, the default job's 25-point ISO 10360-5
pattern on ``job.workpiece`` (the reference sphere).

Before anything moves, the whole layout is checked (``analysis.acceptance.layout_problems``:
every contact in the envelope, reachable, the shank clear of the gauge) and each run's
touches are walked as the executor will (``diagrams.program.check_reachable``: a safe transit
to every approach start). Every point is appended to ``<out>/<run>/points.csv`` as it is
measured (``systems/point_logger.py``), and the tables are rewritten (atomically) after each
run, so nothing measured is lost when a later run faults or is interrupted. A folder that
already holds measured points is never written into: the test goes to the first free
``<out>.2``, ``.3``, ...

Outputs in ``out``: ``manifest.json`` (the layout, the scenario's machine and twin), ``e0.csv``
(the 105 lengths: position, length, repetition, calibrated, measured, error, MPE, verdict, and
in simulation the length of the true ball centres), ``probing.csv`` (the 25 points),
``report.json`` / ``report.txt`` (E0 summary and verdict, P_FORM / P_SIZE), ``e0.png`` (error
against length with the MPE lines) and ``probing.png`` (the radial residuals).

Plant: ``kinematic`` by default (the ideal stand-in with the same ports, about 3x faster than
the multibody; the whole test in one sitting needs it to stay within 15 minutes on two
cores); ``plant="multibody"`` runs the closed-chain MultibodyPlant. ``hardware``: each run on the
hardware station (``urls``), or with ``emulate=True`` through sim-backed emulators started for
each run with that run's workpieces (the station takes their truth).
"""
from __future__ import annotations

import copy
import csv
import io
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from functools import partial
from types import SimpleNamespace

import numpy as np

from analysis import acceptance as A
from analysis.machine import load_machine
from diagrams import job as J
from diagrams import run_folder as RF
from diagrams.program import check_reachable
from diagrams.scenario import Scenario, Workpiece, as_built_report, initial_heights
from systems.commands import PtMeas


@dataclass
class RunPoints:
    """What one diagram run measured, touch by touch (NaN where a touch was not measured) [m]."""

    name: str
    contacts: np.ndarray  # (N, 3) nominal ball centres sent
    directions: np.ndarray  # (N, 3)
    measured: np.ndarray  # (N, 3) estimated ball centres
    true: np.ndarray  # (N, 3) true ball centres (simulation; NaN on a machine)
    cov: np.ndarray  # (N, 3, 3)
    ok: bool = False
    fault: str = ""
    sim_time: float = 0.0
    wall_time: float = 0.0
    n_first: int = -1  # touches of the first phase (the alignment); -1: one phase

    def phase(self, k: int):
        """(contacts, directions, measured, true) of phase ``k`` (0 the alignment, 1 the rest)."""
        n = len(self.contacts) if self.n_first < 0 else self.n_first
        sl = slice(0, n) if k == 0 else slice(n, None)
        return self.contacts[sl], self.directions[sl], self.measured[sl], self.true[sl]


@dataclass
class AcceptanceResult:
    e0: A.E0Result | None
    e0_true: np.ndarray | None  # (M,) lengths of the true ball centres [m] (simulation)
    probing: A.ProbingResult | None
    probing_true: A.ProbingResult | None
    runs: list = field(default_factory=list)  # RunPoints
    out_dir: Path | None = None
    wall_time: float = 0.0
    report: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.runs)


def gauge_workpieces(position: A.GaugePosition) -> list[Workpiece]:
    return [Workpiece(name=w.name, kind="sphere", position=list(w.position), radius=w.radius, size=[0.0, 0.0, 0.0])
            for w in position.workpieces()]


def scenario_with(scenario: Scenario, workpieces, urls: dict | None = None) -> Scenario:
    sc = copy.deepcopy(scenario)
    sc.workpieces = list(workpieces)
    if urls:
        sc.hardware = {**(sc.hardware or {}), **{k: v for k, v in urls.items() if v}}
    return sc


def ball_radius_for(scenario: Scenario, machine) -> float:
    """The ball radius the lengths and the sphere are compensated with: the job's qualified one, else the nominal."""
    rq = float(scenario.job.effective_ball_radius)
    return rq if rq > 0 else float(machine.probe.stylus_ball_radius)


def preflight(scenario: Scenario, machine, name: str, contacts, directions, z0=None) -> None:
    """Walk the run's touches as the executor will (ValueError naming the touch and why)."""
    plan = SimpleNamespace(spec=SimpleNamespace(name=name), contacts=np.asarray(contacts, float),
                           directions=np.asarray(directions, float))
    z = initial_heights(scenario, machine) if z0 is None else z0
    check_reachable(machine, scenario.job.validate(), [plan], scenario.workpieces, z)


def measure_run(scenario: Scenario, name: str, contacts, directions, out_dir=None, *, plant: str | None = "kinematic",
                hardware: bool = False, truth=None, realtime_rate: float = 1.0, open_timeout: float = 5.0,
                progress=None, chunk: float = 0.5, follow=None) -> RunPoints:
    """One job diagram with a PtMeas per touch on ``scenario`` (its workpieces are the truth).

    ``follow(measured (N, 3)) -> (contacts, directions)``: once the touches are measured, the
    touches of a second phase in the same run (the gauge's touches placed where the alignment
    touches found it). The points go to ``out_dir``/points.csv as they are measured; returns them
    in touch order (both phases).
    """
    from systems.commands import CommandQueue

    from diagrams.hardware_job import HardwareNotStarted, HardwareSession

    job = scenario.job.validate()
    machine = load_machine(scenario.machine)
    C = np.asarray(contacts, float).reshape(-1, 3)
    D = np.asarray(directions, float).reshape(-1, 3)
    if not hardware:
        preflight(scenario, machine, name, C, D)
    cmds = [PtMeas(id=k + 1, nominal=tuple(map(float, C[k])), direction=tuple(map(float, D[k])))
            for k in range(len(C))]
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        RF.write_manifest(out, {"run": name, "machine": scenario.machine, "as_built": as_built_report(scenario),
                                "touches": len(C), "nominal_touches_um": [[round(float(v) * 1e6) for v in c]
                                                                          for c in C]})
    queue = CommandQueue()
    parts = J.build_job_diagram(scenario, out, plant="hardware" if hardware else plant, commands=cmds, truth=truth,
                                queue=queue)
    run = J.JobRun(parts, realtime_rate=realtime_rate if hardware else None)
    session = None
    if hardware:
        session = HardwareSession(parts, run, open_timeout)
        try:
            session.open()
        except HardwareNotStarted:
            session.close(ok=False)
            raise RuntimeError(f"the devices did not open: {session.cause}") from None
        try:
            preflight(scenario, machine, name, C, D, parts.controller.state(run.cctx).z_cmd)
        except ValueError:
            session.close(ok=True)
            raise
    # generous: the job's per-point bound plus the path along the gauge at 1 mm/s
    path = float(np.sum(np.linalg.norm(np.diff(C, axis=0), axis=1))) if len(C) > 1 else 0.0
    n_all = len(C) * (2 if follow is not None else 1)
    t_limit = job.max_sim_time if job.max_sim_time > 0 else J.estimate_duration(job, n_all) + 2 * path / 1e-3
    status_port = parts.controller.GetOutputPort("status")
    ids = {c.id for c in cmds}
    n_first = -1

    def collect(n):
        st = parts.controller.state(run.cctx)
        pts = list(st.points)
        true_tips = parts.logger.true_tips if parts.logger is not None else []
        meas, tru, cov = np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan)
        for e in st.events:
            if e.status == "done" and e.point >= 0 and e.id in ids and e.id - 1 < n:
                k = e.id - 1
                meas[k] = pts[e.point].tip
                cov[k] = pts[e.point].cov
                if e.point < len(true_tips):
                    tru[k] = true_tips[e.point]
        return meas, tru, cov

    def until(t, status):
        nonlocal C, D, ids, n_first
        ended = {e.id for e in parts.controller.state(run.cctx).events if e.status in ("done", "failed")}
        if not (status.done and ids <= ended):
            return False
        if follow is None or n_first >= 0:
            return True
        m1 = collect(len(C))[0]
        if not np.all(np.isfinite(m1)):
            return True
        C2, D2 = follow(m1)
        n_first = len(C)
        more = [PtMeas(id=len(C) + k + 1, nominal=tuple(map(float, C2[k])), direction=tuple(map(float, D2[k])))
                for k in range(len(C2))]
        C, D = np.vstack([C, C2]), np.vstack([D, D2])
        ids |= {c.id for c in more}
        for c in more:
            queue.put(c)
        return False

    def measure():
        run.run(t_limit, chunk, progress=None if progress is None else (lambda t, s: progress(name, t, s)),
                check=session.check if session is not None else None, until=until)
        return status_port.Eval(run.cctx)

    status, wall, fault = J.run_to_end(parts, run, session, measure)
    meas, tru, cov = collect(len(C))
    if follow is not None and n_first < 0:  # the second phase was never sent
        ok_first = False
    else:
        ok_first = True
    fault = fault or ("" if status is not None else "not run")
    ok = bool(status is not None and not status.failed and np.all(np.isfinite(meas)) and ok_first and
              (session is None or session.ok))
    return RunPoints(name=name, contacts=C, directions=D, measured=meas, true=tru, cov=cov, ok=ok,
                     fault="" if ok else (fault or "not every touch was measured"), sim_time=run.ctx.get_time(),
                     wall_time=wall, n_first=n_first)


def _fresh_out(out) -> tuple[Path, str]:
    """``out`` unless a points.csv with rows is anywhere below it; then the first free ``out.k``."""
    out = Path(out)

    def used(p: Path) -> bool:
        return p.exists() and (any(RF.measured_points(q.parent) for q in p.rglob("points.csv"))
                               or (p / "report.json").exists())

    if not used(out):
        return out, ""
    k = 2
    while used(out.with_name(f"{out.name}.{k}")):
        k += 1
    new = out.with_name(f"{out.name}.{k}")
    return new, f"{out} holds measured points (kept): this acceptance test writes to {new}"


def run_acceptance(scenario: Scenario, mpe: A.MPE, out_dir=None, *, plant: str | None = "kinematic",
                   lengths=None, repetitions: int = 3, orientations=None, probing: bool = True, e0: bool = True,
                   shared_start: bool = True,
                   u_test: float = 0.0, hardware: bool = False, emulate: bool = False, urls: dict | None = None,
                   realtime_rate: float = 1.0, open_timeout: float = 5.0, progress=None,
                   sphere_radius: float = 1e-3, workers: int = 1, align: bool = True) -> AcceptanceResult:
    """The E0 and probing tests on the scenario's machine (see the module docstring).

    ``lengths`` [m]: 5 lengths for every position (None: the layout's defaults); ``orientations``:
    names of ``analysis.acceptance.ORIENTATIONS`` (None: all 7); ``u_test``: the standard uncertainty
    of each length error for the ISO 14253-1 decision [m] (0: pass where |E| <= MPE); ``workers``:
    simulated runs in that many processes at once (each run is its own diagram and folder; the
    tables are rewritten as each run ends). On hardware the runs are one after the other. ``align``:
    each gauge position's run first locates the gauge (``analysis.acceptance.alignment_touches``,
    5 touches on each end sphere) and then touches it where it was found.
    """
    wall0 = time.perf_counter()
    machine = load_machine(scenario.machine)
    job = scenario.job.validate()
    rb_fit = ball_radius_for(scenario, machine)
    layout = A.e0_layout(machine, lengths=lengths, repetitions=repetitions, orientations=orientations,
                         sphere_radius=sphere_radius, shared_start=shared_start) if e0 else None
    if layout is not None:
        problems = A.layout_problems(machine, layout, job.approach_distance, job.approach_overrun)
        if problems:
            raise ValueError(f"the E0 layout cannot be measured: {problems[0]}"
                             + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
    sphere = None
    if probing:
        sphere = next((w for w in scenario.workpieces if w.name == job.workpiece), None)
        if sphere is None or sphere.kind != "sphere":
            raise ValueError(f"the probing test needs the scenario's reference sphere: job.workpiece "
                             f"{job.workpiece!r} is {'missing' if sphere is None else 'a ' + sphere.kind}")
    # the runs: (name, scenario, contacts, directions, who, follow); checked before anything moves
    runs = []
    nominal = []  # the gauge touches at their nominal place (checked too; the alignment moves them a little)
    if layout is not None:
        for p, g in enumerate(layout.positions):
            who = layout.touches_of(p)
            c, d = layout.touch_contacts[who], layout.touch_directions[who]
            sc = scenario_with(scenario, gauge_workpieces(g), urls)
            if align:
                nominal.append((f"e0_{g.name}", sc, c, d))
                c, d = A.alignment_touches(layout, p)
            runs.append((f"e0_{g.name}", sc, c, d, who, partial(_aligned, layout, p) if align else None))
    if sphere is not None:
        c, d = A.probing_pattern(sphere.position, sphere.radius, machine.probe.stylus_ball_radius)
        c, d = c[:job.n_points], d[:job.n_points]
        runs.append(("probing", scenario_with(scenario, scenario.workpieces, urls), c, d, None, None))
    if not hardware:
        for name, sc, c, d, *_ in runs + nominal:
            preflight(sc, machine, name, c, d)
    out, note = _fresh_out(out_dir) if out_dir is not None else (None, "")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        RF.write_manifest(out, _manifest(scenario, layout, mpe, plant, hardware, rb_fit, note, align))
    res = AcceptanceResult(e0=None, e0_true=None, probing=None, probing_true=None, out_dir=out)
    touched = np.full((len(layout.touch_contacts), 3), np.nan) if layout is not None else None
    touched_true = np.full_like(touched, np.nan) if layout is not None else None
    touched_dirs = layout.touch_directions.copy() if layout is not None else None
    order = {name: k for k, (name, *_rest) in enumerate(runs)}
    whos = {r[0]: r[4] for r in runs}

    def absorb(rp: RunPoints) -> None:
        res.runs.append(rp)
        res.runs.sort(key=lambda r: order[r.name])
        who = whos[rp.name]
        if who is not None:
            _, d2, m2, t2 = rp.phase(1 if align else 0)
            if len(m2) == len(who):
                touched[who] = m2
                touched_true[who] = t2
                touched_dirs[who] = d2
        elif np.all(np.isfinite(rp.measured)):
            D_cal = 2.0 * float(sphere.radius)
            res.probing = A.probing_form_size(rp.measured, D_cal, rb_fit)
            if np.all(np.isfinite(rp.true)):
                res.probing_true = A.probing_form_size(rp.true, D_cal, float(machine.probe.stylus_ball_radius))
        if layout is not None:
            dirs = touched_dirs[layout.ends]
            res.e0 = A.evaluate_e0(layout, layout.centres(touched), mpe, u_test, rb_fit, directions=dirs)
            res.e0_true = A.measured_lengths(layout, layout.centres(touched_true),
                                             float(machine.probe.stylus_ball_radius), directions=dirs)
        res.wall_time = time.perf_counter() - wall0
        res.report = acceptance_report(scenario, res, plant, hardware, rb_fit, note, workers)
        if out is not None:
            write_outputs(res, out, plots=False)

    if workers > 1 and not hardware and len(runs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # the longest runs first (the diagonals, then the probing test's 25 points)
        todo = sorted(runs, key=lambda r: -((len(r[2]) + (len(r[4]) if r[5] is not None else 0))
                                            * (2.0 if r[0].startswith("e0_diagonal") else 1.0)))
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futs = [pool.submit(_worker, sc, name, c, d, str(out / name) if out is not None else None, plant,
                                progress is not None, follow) for name, sc, c, d, _, follow in todo]
            for f in as_completed(futs):
                absorb(f.result())
    else:
        for name, sc, c, d, who, follow in runs:
            emu = None
            truth = None
            if hardware and emulate:
                from hw_interface.sim_backends import start_emulators

                emu = start_emulators(sc, backed_by_sim=True, homed=True)  # homed earlier this power cycle
                sc = scenario_with(sc, sc.workpieces, dict(emu.urls))
                truth = emu.truth
            try:
                rp = measure_run(sc, name, c, d, out / name if out is not None else None, plant=plant,
                                 hardware=hardware, truth=truth, realtime_rate=realtime_rate,
                                 open_timeout=open_timeout, progress=progress, follow=follow)
            finally:
                if emu is not None:
                    emu.stop()
            absorb(rp)
    res.wall_time = time.perf_counter() - wall0
    res.report = acceptance_report(scenario, res, plant, hardware, rb_fit, note, workers)
    if out is not None:
        write_outputs(res, out, plots=True)
    return res


def _manifest(scenario, layout, mpe, plant, hardware, rb, note, align=True) -> dict:
    m = {"test": "ISO 10360-style acceptance (E0: ISO 10360-2 style; P_FORM/P_SIZE: ISO 10360-5 style)",
         "machine": scenario.machine, "as_built": as_built_report(scenario), "plant": "hardware" if hardware else plant,
         "ideal_components": bool(scenario.components.ideal), "random_seed": scenario.random_seed,
         "mpe": mpe.text(), "ball_radius_compensated_mm": rb * 1e3, "aligned": bool(align)}
    if note:
        m["note"] = note
    if layout is not None:
        m["e0_layout"] = {"repetitions": layout.repetitions, "measurements": len(layout),
                          "touches": int(len(layout.touch_contacts)), "shared_start": layout.shared_start,
                          "gauge": "sphere-row gauge (analysis/acceptance.py): lengths between the outer poles of "
                                   "sphere 0 and sphere k, probed from opposite directions along the gauge axis",
                          "positions": [{"name": g.name, "direction": [float(v) for v in g.direction],
                                         "lengths_mm": [float(v * 1e3) for v in g.lengths],
                                         "sphere_radius_mm": g.sphere_radius * 1e3,
                                         "sphere_centres_mm": np.round(g.sphere_centres * 1e3, 6).tolist()}
                                        for g in layout.positions]}
    return m


def _aligned(layout, p, measured):
    """The second phase of a gauge position's run: its touches where the alignment found the gauge."""
    return A.aligned_touches(layout, p, measured)


def _worker(scenario, name, contacts, directions, out, plant, verbose, follow=None) -> RunPoints:
    """One run in a worker process (``run_acceptance(workers > 1)``)."""
    import sys

    last = {}

    def progress(n, t, status):
        if last.get(n) != status.n_recorded:
            last[n] = status.n_recorded
            print(f"  {n}: t = {t:7.1f} s  points {status.n_recorded:3d}  mode {status.mode}", file=sys.stderr,
                  flush=True)

    return measure_run(scenario, name, contacts, directions, out, plant=plant, progress=progress if verbose else None,
                       follow=follow)


def acceptance_report(scenario, res: AcceptanceResult, plant, hardware, rb, note="", workers: int = 1) -> dict:
    rep = {"test": "ISO 10360-style acceptance test (the standards are for Cartesian CMMs)",
           "machine": scenario.machine, "as_built": as_built_report(scenario),
           "plant": "hardware" if hardware else plant, "ideal_components": bool(scenario.components.ideal),
           "ball_radius_compensated_mm": rb * 1e3,
           "runs": [{"name": r.name, "touches": int(len(r.contacts)), "measured": int(np.isfinite(r.measured[:, 0]).sum()),
                     "ok": r.ok, "fault": r.fault, "sim_time_s": r.sim_time, "wall_time_s": r.wall_time}
                    for r in res.runs],
           "wall_time_s": res.wall_time, "workers": int(workers)}
    if note:
        rep["note"] = note
    if res.e0 is not None:
        rep["e0"] = res.e0.summary()
        if res.e0_true is not None and np.any(np.isfinite(res.e0_true)):
            et = res.e0_true - res.e0.layout.length
            rep["e0"]["true_tip_max_abs_error_um"] = float(np.nanmax(np.abs(et)) * 1e6)
    if res.probing is not None:
        rep["probing"] = res.probing.as_dict()
        if res.probing_true is not None:
            rep["probing"]["true_tip"] = res.probing_true.as_dict()
    return rep


def e0_csv(res: AcceptanceResult) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["measurement", "position", "u_x", "u_y", "u_z", "length", "repetition", "calibrated_mm",
                "measured_mm", "error_um", "mpe_um", "u_um", "verdict", "true_tip_length_mm"])
    tl = res.e0_true if res.e0_true is not None else np.full(len(res.e0.layout), np.nan)
    for r, t in zip(res.e0.rows(), tl):
        def f(v, fmt):
            return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)
        w.writerow([r["measurement"], r["position"], *(f"{v:.6f}" for v in r["direction"]), r["length_index"],
                    r["repetition"], f(r["calibrated_mm"], ".6f"), f(r["measured_mm"], ".6f"), f(r["error_um"], ".3f"),
                    f(r["mpe_um"], ".3f"), f(r["u_um"], ".3f"), r["verdict"], f(float(t * 1e3), ".6f")])
    return buf.getvalue()


def report_text(rep: dict) -> str:
    lines = [f"ISO 10360-style acceptance test on {rep['machine']} ({rep['plant']} plant"
             + (", ideal components" if rep["ideal_components"] else "") + ")",
             f"twin: {rep['as_built']['twin']}", f"ball radius compensated: {rep['ball_radius_compensated_mm']:.6f} mm"]
    if "e0" in rep:
        e = rep["e0"]
        mx = e["max_abs_error_um"]
        lines += ["", f"E0 (ISO 10360-2 style, sphere-row gauge, bidirectional): {e['mpe']}",
                  f"  {e['measured']} of {e['measurements']} lengths measured; max |E| = "
                  + ("-" if mx is None else f"{mx:.3f} um")
                  + (f" ({e['max_error_over_mpe']:.2f} x MPE)" if e["max_error_over_mpe"] is not None else "")
                  + f"; pass {e['passed']}, fail {e['failed']}, undecided {e['undecided']}: {e['verdict'].upper()}",
                  f"  {'position':18s} {'lengths [mm]':34s} {'max |E| [um]':>12s}"]
        for name, p in e["positions"].items():
            m = p["max_abs_error_um"]
            lines.append(f"  {name:18s} {', '.join(f'{v:g}' for v in p['lengths_mm']):34s} "
                         f"{'-' if m is None else f'{m:12.3f}':>12s}")
        if "true_tip_max_abs_error_um" in e:
            lines.append(f"  (the true ball centres' lengths: max |E| {e['true_tip_max_abs_error_um']:.3f} um)")
    if "probing" in rep:
        p = rep["probing"]
        lines += ["", "Probing (ISO 10360-5 style) on the reference sphere, 25 points:",
                  f"  P_FORM.Sph.1x25 = {p['P_FORM.Sph.1x25_um']:.3f} um, P_SIZE.Sph.1x25 = "
                  f"{p['P_SIZE.Sph.1x25_um']:+.3f} um (LS diameter {p['diameter_mm']:.6f} mm, calibrated "
                  f"{p['calibrated_diameter_mm']:.6f} mm)"]
        if "true_tip" in p:
            t = p["true_tip"]
            lines.append(f"  (true ball centres: P_FORM {t['P_FORM.Sph.1x25_um']:.3f} um, P_SIZE "
                         f"{t['P_SIZE.Sph.1x25_um']:+.3f} um)")
    lines += [""] + [f"run {r['name']}: {r['measured']}/{r['touches']} touches, simulated {r['sim_time_s']:.0f} s, "
                     f"wall {r['wall_time_s']:.0f} s" + ("" if r["ok"] else f"  FAULT: {r['fault']}")
                     for r in rep["runs"]]
    lines.append(f"wall time {rep['wall_time_s']:.0f} s")
    if "note" in rep:
        lines.append(rep["note"])
    return "\n".join(lines) + "\n"


def write_outputs(res: AcceptanceResult, out: Path, plots: bool = True) -> None:
    """e0.csv, probing.csv, report.json, report.txt (atomically), and the plots (a plot never loses the data)."""
    out = Path(out)
    if res.e0 is not None:
        RF.write_atomic(out / "e0.csv", e0_csv(res))
    pr = next((r for r in res.runs if r.name == "probing"), None)
    if pr is not None:
        rows = ["point,nominal_x_mm,nominal_y_mm,nominal_z_mm,x_mm,y_mm,z_mm,true_x_mm,true_y_mm,true_z_mm,"
                "radial_residual_um"]
        resid = res.probing.residuals if res.probing is not None else np.full(len(pr.contacts), np.nan)
        for k in range(len(pr.contacts)):
            vals = [*(pr.contacts[k] * 1e3), *(pr.measured[k] * 1e3), *(pr.true[k] * 1e3), resid[k] * 1e6]
            rows.append(",".join([str(k + 1)] + ["" if not math.isfinite(v) else f"{v:.9g}" for v in vals]))
        RF.write_atomic(out / "probing.csv", "\n".join(rows) + "\n")
    RF.write_atomic(out / "report.json", json.dumps(res.report, indent=2))
    RF.write_atomic(out / "report.txt", report_text(res.report))
    if not plots:
        return
    try:
        if res.e0 is not None:
            plot_e0(res.e0, out / "e0.png")
        if res.probing is not None:
            plot_probing(res.probing, out / "probing.png")
    except Exception as exc:  # the CSVs and reports are written
        RF.write_atomic(out / "plot_error.txt", f"{type(exc).__name__}: {exc}\n")


def plot_e0(e0: A.E0Result, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lay = e0.layout
    fig, ax = plt.subplots(figsize=(8, 5))
    Lmax = float(np.max(lay.length)) * 1e3
    Ls = np.linspace(0.0, Lmax * 1.05, 50)
    lim = e0.mpe.limit(Ls * 1e-3) * 1e6
    ax.plot(Ls, lim, "k--", lw=1, label=e0.mpe.text())
    ax.plot(Ls, -lim, "k--", lw=1)
    markers = "os^vD<>"
    for p, g in enumerate(lay.positions):
        m = lay.position == p
        ax.plot(lay.length[m] * 1e3, e0.error[m] * 1e6, markers[p % len(markers)], ms=5, mfc="none",
                label=g.name)
    ax.axhline(0.0, color="0.7", lw=0.5)
    ax.set_xlabel("length L [mm]")
    ax.set_ylabel("length error E0 [um]")
    ax.set_title(f"E0 (ISO 10360-2 style): {e0.summary()['verdict'].upper()}, max |E| = "
                 f"{e0.max_abs_error * 1e6:.2f} um")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_probing(pr: A.ProbingResult, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.bar(np.arange(1, pr.n_points + 1), pr.residuals * 1e6, color="tab:blue")
    ax.set_xlabel("point (ISO 10360-5 pattern)")
    ax.set_ylabel("radial residual [um]")
    ax.set_title(f"P_FORM.Sph.1x25 = {pr.p_form * 1e6:.2f} um, P_SIZE.Sph.1x25 = {pr.p_size * 1e6:+.2f} um")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fast_acceptance(scenario: Scenario, mpe: A.MPE, *, lengths=None, repetitions: int = 3, orientations=None,
                    sphere_radius: float = 1e-3, align: bool = True, seed: int = 0, drift: bool = True) -> dict:
    """The same E0 and probing tests on the virtual CMM (``analysis/virtual_cmm.py``), in tens of seconds.

    The scenario's twin (its as-built deviations from the controller's preset and its
    devices' own systematic draws, ``virtual_cmm.twin_devices``) measures the layout's
    touches without time stepping; each touch's random parts are drawn with ``seed``.
    ``drift``: the stages' per-move error accumulated along the transits the executor plans
    (``virtual_cmm.program_motion``; a few seconds of planning), else none. Returns the report
    dict: the E0 summary and table rows, the probing figures, the wall time.
    """
    from analysis import virtual_cmm as V
    from analysis.identification import pack
    from diagrams.job import resolve_estimator, station_weights
    from diagrams.scenario import twin_machine

    t0 = time.perf_counter()
    machine = load_machine(scenario.machine)
    job = scenario.job.validate()
    rb_fit = ball_radius_for(scenario, machine)
    dev = pack(twin_machine(scenario)) - pack(machine)  # the twin, seen from the controller's preset
    model = V.device_model(scenario, machine)
    devices = V.twin_devices(model, scenario.random_seed)
    weights = station_weights(scenario, machine, job.n_average)
    est = resolve_estimator(job)
    rng = np.random.default_rng(seed)

    z0 = initial_heights(scenario, machine)
    drifts = drift and bool(model.per_move_bias or model.per_move_sigma)

    def measure_on(workpieces):
        sdf = V.scene_sdf(workpieces)

        def measure(c, d):
            # the stages' per-move drift along the executor's planned transits (analysis.transit)
            motion = V.program_motion(machine, c, d, job, workpieces, z0, model.move_length) if drifts else None
            m = V.measure(machine, dev[None], c, d, model, rng, devices=devices, surface=sdf, estimator=est,
                          weights=weights, motion=motion)
            return m.measured[0]
        return measure

    layout = A.e0_layout(machine, lengths=lengths, repetitions=repetitions, orientations=orientations,
                         sphere_radius=sphere_radius, shared_start=True)
    e0 = A.run_e0(layout, lambda p: measure_on(gauge_workpieces(layout.positions[p])), mpe, 0.0, rb_fit,
                  align=align, per_position=True)
    sphere = next(w for w in scenario.workpieces if w.name == job.workpiece)
    probing = A.run_probing(np.asarray(sphere.position, float), float(sphere.radius), rb_fit, measure_on([sphere]))
    return {"path": "virtual CMM (analysis/virtual_cmm.py): the twin's geometry and device draws"
                    + (", the per-move drift along the planned transits" if drifts else "") + ", no time stepping",
            "controller_preset": scenario.machine, "as_built": as_built_report(scenario),
            "e0": e0.summary(), "e0_rows": e0.rows(),
            "probing": {"P_FORM_Sph_1x25_um": probing.p_form * 1e6, "P_SIZE_Sph_1x25_um": probing.p_size * 1e6},
            "wall_time_s": time.perf_counter() - t0}
