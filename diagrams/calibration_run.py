"""Master-CMM calibration on the twin (thesis Ch. 6): measure poses, identify, write the preset.

The thesis calibrated its prototype by moving the tip to poses in the work
envelope and, at each one at rest, recording the machine's own readings (stage
heights, laser readings) while a master CMM (a Mitutoyo Bright Apex 710)
measured the tip. ``measure_master_cmm`` does the same on the simulated twin:
the executor (``systems/executor.py``) moves to each pose with a ``GoTo`` (the
job diagram of ``diagrams/job.py`` with a command queue, no workpieces: the
table is cleared for the master CMM), the machine rests ``settle`` s, then the
row is taken: the estimator's window (its stage heights, backlash-compensated when
the job compensates, and the mean laser readings)
and the true tip (the station's ``sim.tip_position``) plus the master CMM's
noise N(0, sigma_master) per axis. Each row is appended to ``poses.csv`` and
synced as it is taken (the columns ``microcmm calibrate --data`` reads), so a
stopped run keeps every pose it measured.

``calibrate_and_check`` identifies the parameters from the poses
(``analysis/identification.py``), holding some poses out: the report states the
residual on the held-out poses with the nominal and with the calibrated model
against the random floor (the master CMM's and the lasers' noise propagated to
the tip), and the input checks' verdicts.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from analysis import identification as I
from analysis import kinematics as K
from analysis.machine import Machine, load_machine
from systems import commands as C

COLS = ["za_mm", "zb_mm", "zc_mm", "ra_mm", "rb_mm", "rc_mm", "x_mm", "y_mm", "z_mm"]


def calibration_poses(machine: Machine, n: int, seed: int = 0, margin: float = 0.05) -> np.ndarray:
    """``n`` tip poses spread over the work envelope (a stratified random design), in travel order [m].

    The cube (shrunk by ``margin`` of its edge) is split into the smallest k^3 grid
    with k^3 >= n cells; n cells are chosen at random, one pose uniformly in each;
    the poses are ordered nearest-neighbour from the envelope centre. Every pose is
    reachable on ``machine`` (checked).
    """
    if n < 1:
        raise ValueError(f"calibration poses: n = {n} must be >= 1")
    rng = np.random.default_rng(seed)
    k = int(np.ceil(n ** (1 / 3) - 1e-9))
    cells = rng.choice(k**3, size=n, replace=False)
    ijk = np.column_stack(np.unravel_index(cells, (k, k, k)))
    edge = machine.envelope_size * (1 - 2 * margin)
    lo = np.asarray(machine.envelope_centre) - edge / 2
    tips = lo + (ijk + rng.uniform(0, 1, (n, 3))) * edge / k
    order, left = [], list(range(n))
    here = np.asarray(machine.envelope_centre, float)
    while left:
        j = min(left, key=lambda i: float(np.linalg.norm(tips[i] - here)))
        order.append(j)
        left.remove(j)
        here = tips[j]
    tips = tips[order]
    pose = K.inverse(machine, tips)
    bad = ~K.reachability(machine, pose).reachable
    if bad.any():
        raise ValueError(f"calibration poses: {int(bad.sum())} of {n} poses are not reachable, e.g. "
                         f"{np.round(tips[bad][0] * 1e3, 3).tolist()} mm")
    return tips


def _append_row(path: Path, row) -> None:
    new = not path.exists()
    with open(path, "a", encoding="utf-8") as f:
        if new:
            f.write(",".join(COLS) + "\n")
        f.write(",".join(f"{v:.9f}" for v in row) + "\n")
        f.flush()
        os.fsync(f.fileno())


def measure_master_cmm(scenario, tips, out_dir, sigma_master: float = 2e-6, seed: int = 0, settle: float = 0.3,
                       plant: str | None = None, progress=None) -> I.CalibrationData:
    """Move the twin to each tip (N, 3) [m] and record readings and the master CMM's tip; returns the data.

    Rows go to ``out_dir/poses.csv`` as they are taken (mm). A pose the executor
    refuses or fails ends the run with a ValueError naming it (the rows before it
    are on disk). ``progress(i, n)`` after each pose.
    """
    from diagrams.job import JobRun, build_job_diagram

    tips = np.asarray(tips, float)
    if sigma_master < 0 or not np.isfinite(sigma_master):
        raise ValueError(f"sigma_master = {sigma_master!r} must be a finite standard uncertainty >= 0 m")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "poses.csv"
    if csv.exists():
        raise ValueError(f"{csv} exists: measured poses are never overwritten (choose another --out)")
    sc = dataclasses.replace(scenario, workpieces=[])
    queue = C.CommandQueue()
    parts = build_job_diagram(sc, None, plant=plant, queue=queue, commands=[])
    run = JobRun(parts)
    run.sim.Initialize()
    est_port = parts.estimator.GetOutputPort("estimate")
    ectx = parts.estimator.GetMyContextFromRoot(run.ctx)
    sctx = parts.station.GetMyContextFromRoot(run.ctx)
    true_port = parts.station.GetOutputPort("sim.tip_position")
    rng = np.random.default_rng(seed)
    n_avg = parts.controller.job.n_average if hasattr(parts.controller, "job") else 1
    rows = []
    for i, tip in enumerate(tips):
        cmd = queue.put(C.GoTo(tip=tuple(float(v) for v in tip)))
        t_end = run.ctx.get_time() + 600.0
        event = None
        while run.ctx.get_time() < t_end:
            run.sim.AdvanceTo(run.ctx.get_time() + 0.1)
            for e in reversed(parts.controller.state(run.cctx).events):
                if e.id == cmd.id and e.status in (C.DONE, C.FAILED):
                    event = e
                    break
            if event is not None:
                break
        if event is None or event.status != C.DONE:
            why = event.reason if event is not None else "no answer within 600 s of simulated time"
            raise ValueError(f"calibration pose {i + 1} at {np.round(tip * 1e3, 3).tolist()} mm: {why}")
        run.sim.AdvanceTo(run.ctx.get_time() + settle)
        est = est_port.Eval(ectx)
        if not (est.n >= max(1, n_avg) and np.all(np.isfinite(est.laser))):
            raise ValueError(f"calibration pose {i + 1}: no laser window at rest ({est.n} samples)")
        master = np.asarray(true_port.Eval(sctx), float) + rng.normal(0.0, sigma_master, 3)
        # the pivot heights the estimator uses (backlash-compensated when the job compensates it),
        # so that the calibrated model is the one the estimator then applies to the same heights
        z = np.asarray(est.z_carriage if np.all(np.isfinite(est.z_carriage)) else est.z, float)
        row = np.concatenate([z, est.laser, master]) * 1e3
        _append_row(csv, row)
        rows.append(row)
        if progress is not None:
            progress(i + 1, len(tips))
    a = np.asarray(rows) * 1e-3
    return I.CalibrationData(stage=a[:, 0:3], laser=a[:, 3:6], tip=a[:, 6:9])


def tip_residuals(machine: Machine, data: I.CalibrationData) -> np.ndarray:
    """Master tip minus the tip the model computes from the readings (N, 3) [m]."""
    P = K.pivot_points(machine, data.stage)
    return data.tip - K.trilaterate(P, data.laser + machine.d[None])[0]


def random_floor(machine: Machine, data: I.CalibrationData, sigma_tip: float, sigma_laser: float) -> float:
    """RMS per axis of a held-out residual that noise alone leaves [m] (master CMM + lasers, no model error)."""
    S = K.tip_sensitivity_to_legs(K.inverse(machine, data.tip))
    var = sigma_tip**2 + sigma_laser**2 * np.einsum("nij,nij->n", S, S) / 3
    return float(np.sqrt(np.mean(var)))


def split_holdout(n: int, fraction: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (fit, held out): every k-th pose held out, k = round(1/fraction); none if fraction = 0."""
    if not 0 <= fraction < 0.5:
        raise ValueError(f"held-out fraction {fraction!r} must be in [0, 0.5)")
    idx = np.arange(n)
    if fraction == 0:
        return idx, idx[:0]
    k = max(2, int(round(1 / fraction)))
    held = idx[(idx + seed) % k == 0]
    return np.setdiff1d(idx, held), held


def subset(data: I.CalibrationData, idx):
    """The poses ``idx`` of ``data`` (same fields; not re-validated: a held-out set may be small)."""
    from types import SimpleNamespace

    return SimpleNamespace(stage=data.stage[idx], laser=data.laser[idx], tip=data.tip[idx])


def rms(a) -> float:
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def load_poses(path, machine: Machine | None = None) -> I.CalibrationData:
    """The poses of a CSV in mm (``COLS``); with ``machine``, checked by ``check_poses`` (row numbers of the file)."""
    from diagrams.csv_io import read_columns

    a = read_columns(path, COLS) * 1e-3
    data = I.CalibrationData(stage=a[:, 0:3], laser=a[:, 3:6], tip=a[:, 6:9])
    if machine is not None:
        check_poses(machine, data, where=f"{path}: row", first_row=2)
    return data


def check_poses(machine: Machine, data: I.CalibrationData, where: str = "pose", first_row: int = 1,
                tol: float = 0.010) -> None:
    """ValueError naming the first pose whose master tip is outside the envelope (by more than its edge)
    or more than ``tol`` [m] from the tip the nominal model computes from its readings: wrong units
    (metres in a millimetre column) or swapped columns, not a calibration's few hundred um."""
    c = np.asarray(machine.envelope_centre, float)
    off = np.abs(data.tip - c).max(axis=1)
    bad = np.flatnonzero(off > machine.envelope_size)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{where} {i + first_row}: master tip {np.round(data.tip[i] * 1e3, 4).tolist()} mm is "
                         f"{(off[i] - machine.envelope_size / 2) * 1e3:.1f} mm outside the work envelope "
                         f"(metres given for millimetres?)")
    gap = np.linalg.norm(tip_residuals(machine, data), axis=1)
    bad = np.flatnonzero(~(gap <= tol))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{where} {i + first_row}: the readings (stage {np.round(data.stage[i] * 1e3, 4).tolist()} "
                         f"mm, laser {np.round(data.laser[i] * 1e3, 4).tolist()} mm) put the tip {gap[i] * 1e3:.1f} mm "
                         f"from the master's {np.round(data.tip[i] * 1e3, 4).tolist()} mm (more than "
                         f"{tol * 1e3:g} mm: wrong units or swapped columns?)")


def nominal_of(scenario) -> Machine:
    return load_machine(scenario.machine)


def calibrate_and_check(nominal: Machine, data: I.CalibrationData, *, sigma_tip: float = 2e-6,
                        sigma_laser: float = 20e-6, holdout: float = 0.2, fix=I.DEFAULT_FIX,
                        true: Machine | None = None, budget: str = "table6") -> tuple[I.CalibrationResult, dict]:
    """Identify from the poses not held out; the report of residuals before/after on the held-out ones.

    Refused (ValueError naming the value) before fitting: readings outside the stage travel
    or the laser range (millimetres given for metres), not more tip residuals than free
    parameters. Warned (``report["warnings"]``): a chi-square of the residuals against the
    stated sigmas that does not fit (``analysis/artefact_calibration.py chi2_test_value``),
    parameters that moved by more than ``budget`` allows.

    ``true``: the twin's as-built machine, when known (simulation): the report then also
    states what the geometric model alone leaves (the residual with the true geometry:
    the device errors that no geometric parameter absorbs).
    """
    from analysis import artefact_calibration as AC
    from analysis.as_built import budget_halfwidths
    from analysis.budgets import load_budget

    AC.check_reading_units(data.stage, data.laser, nominal, tip=data.tip)  # metres given as mm, ...
    fit_idx, held = split_holdout(len(data.tip), holdout)
    n_free = len(I.PARAM_NAMES) - len(fix)
    AC.check_enough_observations(3 * len(fit_idx), n_free, f"tip residuals (3 per pose, {len(fit_idx)} poses "
                                 f"fitted of {len(data.tip)})")
    f = subset(data, fit_idx)
    fit = I.CalibrationData(stage=f.stage, laser=f.laser, tip=f.tip)
    res = I.calibrate(nominal, fit, sigma_tip=sigma_tip, sigma_laser=sigma_laser, fix=fix)
    ev = subset(data, held) if len(held) else fit
    chi2 = AC.chi2_test_value(res.chi2, res.dof)
    moves = AC.budget_check(res.params - I.pack(nominal), *budget_halfwidths(load_budget(budget)), sigma=res.sigma)
    rep = {
        "poses": int(len(data.tip)), "poses_fitted": int(len(fit_idx)), "poses_held_out": int(len(held)),
        "evaluated_on": "held-out poses" if len(held) else "the fitted poses (no pose held out)",
        "residual_rms_um": {
            "nominal_model": rms(tip_residuals(nominal, ev)) * 1e6,
            "calibrated_model": rms(tip_residuals(res.machine, ev)) * 1e6,
            "random_floor": random_floor(nominal, ev, sigma_tip, sigma_laser) * 1e6},
        "condition_number": res.condition_number, "fixed": list(res.fixed),
        "chi2": {"value": chi2.chi2, "dof": chi2.dof, "p_value": chi2.p_value, "verdict": chi2.verdict,
                 "message": chi2.message},
        "budget": {"name": budget, "ok": moves.ok, "message": moves.message},
        "warnings": ([] if chi2.fits else [chi2.message]) + ([] if moves.ok else [moves.message]),
    }
    if true is not None:
        rep["residual_rms_um"]["true_geometry"] = rms(tip_residuals(true, ev)) * 1e6
    return res, rep


def remeasure_sphere(scenario, preset_path, out_dir, plant: str | None = None) -> dict:
    """The sphere job on the same twin with the nominal and with the calibrated preset as the controller's.

    The twin stays the scenario's (``as_built.preset`` pinned to the nominal, same seed);
    only the preset the IK planner, the estimator and the controller use changes.
    Returns per preset: centre and radius errors of the fitted sphere and the RMS
    point error (|measured - true ball centre|) [um].
    """
    from diagrams.job import run_job
    from diagrams.scenario import validate_scenario

    base = scenario.as_built.preset or scenario.machine
    rows = {}
    for label, machine in (("nominal", scenario.machine), ("calibrated", str(preset_path))):
        sc = validate_scenario(dataclasses.replace(
            scenario, machine=machine, as_built=dataclasses.replace(scenario.as_built, preset=base)))
        res = run_job(sc, Path(out_dir) / f"sphere_{label}", plant=plant)
        rows[label] = dict(
            ok=bool(res.ok), fault=res.fault,
            centre_error_um=((res.fit.centre - res.true_centre) * 1e6).tolist() if res.fit else None,
            radius_error_um=res.radius_error * 1e6 if res.fit else None,
            point_rms_um=float(np.sqrt(np.mean(np.sum(res.errors**2, axis=1)))) * 1e6 if res.n_points else None)
    return rows


def reaccept(scenario, preset_path, mpe_a_um: float = 5.0, mpe_k: float = 100.0) -> dict:
    """The ISO 10360-style acceptance test (E0, P_FORM / P_SIZE) on the same twin with the nominal and
    with the calibrated preset, on the virtual CMM (``diagrams/acceptance.py: fast_acceptance``).

    The twin stays the scenario's (``as_built.preset`` pinned to the nominal). Per preset: max |E0|,
    its ratio to the MPE A + L/K, the verdict and the probing errors [um].
    """
    from analysis import acceptance as A
    from diagrams.acceptance import fast_acceptance
    from diagrams.scenario import validate_scenario

    base = scenario.as_built.preset or scenario.machine
    rows = {}
    for label, machine in (("nominal", scenario.machine), ("calibrated", str(preset_path))):
        sc = validate_scenario(dataclasses.replace(
            scenario, machine=machine, as_built=dataclasses.replace(scenario.as_built, preset=base)))
        rep = fast_acceptance(sc, A.MPE(mpe_a_um, mpe_k))
        e = rep["e0"]
        rows[label] = dict(e0_max_abs_um=e["max_abs_error_um"], e0_over_mpe=e["max_error_over_mpe"],
                           e0_verdict=e["verdict"], e0_passed=e["passed"], e0_lengths=e["measured"],
                           p_form_um=rep["probing"]["P_FORM_Sph_1x25_um"], p_size_um=rep["probing"]["P_SIZE_Sph_1x25_um"])
    return rows


def print_reaccept(rows: dict, mpe_a_um: float = 5.0, mpe_k: float = 100.0) -> None:
    for k, v in rows.items():
        print(f"acceptance (virtual CMM of the twin), {k} preset: E0 max |E| {v['e0_max_abs_um']:.1f} um "
              f"({v['e0_over_mpe']:.2f} x MPE {mpe_a_um:g} + L/{mpe_k:g}), {v['e0_passed']}/{v['e0_lengths']} pass: "
              f"{v['e0_verdict'].upper()}; P_FORM {v['p_form_um']:.2f} um, P_SIZE {v['p_size_um']:+.2f} um")


# --------------------------------------------------------------------------
# Artefact calibration on the twin (no master CMM: analysis/artefact_calibration.py)
# --------------------------------------------------------------------------
def artefact_design(nominal: Machine, artefact, n_placements: int, sigma_laser: float = 20e-6):
    """``n_placements`` D-optimal placements (n, 6) of ``artefact`` among the candidates, and the design summary."""
    from analysis import artefact_calibration as AC

    cand = AC.candidate_placements(nominal, artefact)
    info, basis = AC.placement_information(nominal, artefact, cand, sigma_laser=sigma_laser)
    idx, _ = AC.d_optimal_design(info, n_placements)
    return cand[idx], AC.design_summary(nominal, info[idx], basis)


def measure_artefact(scenario, artefact, placements, out_dir, plant: str | None = None, progress=None,
                     directions=None):
    """Probe every ball of ``artefact`` at each placement (rotation vector, translation) on the twin.

    One job diagram per placement: the scenario's workpieces are that placement's balls
    (spheres at their true centres), the executor probes the nominal points
    (``artefact_calibration.nominal_points``) with PtMeas, each point written to
    ``out_dir/placement_<k>/points.csv`` as measured (its raw stage and laser readings
    included); ``directions``: contact directions per ball (``probe_directions``; default the
    pole and rings at 45 and 90 deg, 9 points). Returns the ``ArtefactData`` (raw readings, placement and ball per point);
    a placement that does not finish ends the run with a ValueError naming it.
    """
    from analysis import artefact_calibration as AC
    from diagrams.job import JobRun, build_job_diagram, estimate_duration
    from diagrams.scenario import Workpiece, validate_scenario

    nominal = load_machine(scenario.machine)
    placements = np.atleast_2d(np.asarray(placements, float))
    tips, pl, ball, u = AC.nominal_points(nominal, artefact, placements, directions)
    centres = AC.ball_centres(artefact, placements)
    stage, laser, pls, balls = [], [], [], []
    out = Path(out_dir)
    for k in range(len(placements)):
        wps = [Workpiece(name=f"ball_{b + 1}", kind="sphere", position=[float(v) for v in centres[k, b]],
                         radius=float(artefact.radii[b])) for b in range(len(artefact.radii))]
        sc = validate_scenario(dataclasses.replace(scenario, workpieces=wps))
        sel = np.flatnonzero(pl == k)
        cmds = [C.PtMeas(id=i + 1, nominal=tuple(float(v) for v in tips[j]), direction=tuple(float(-v) for v in u[j]))
                for i, j in enumerate(sel)]
        folder = out / f"placement_{k + 1}"
        folder.mkdir(parents=True, exist_ok=True)
        parts = build_job_diagram(sc, folder, plant=plant, commands=cmds)
        run = JobRun(parts)
        status = run.run(estimate_duration(sc.job, len(cmds)), chunk=0.5)
        points = list(parts.controller.state(run.cctx).points)
        if not status.done:
            raise ValueError(f"artefact placement {k + 1}: {status.fault or status.mode}; {len(points)} of "
                             f"{len(cmds)} points measured, on disk in {folder}")
        for p, j in zip(points, sel):
            stage.append(p.z_reported)
            laser.append(p.laser)
            pls.append(k)
            balls.append(int(ball[j]))
        if progress is not None:
            progress(k + 1, len(placements))
    return AC.ArtefactData(artefact, np.array(stage), np.array(laser), np.array(pls), np.array(balls),
                           placements_guess=placements)
