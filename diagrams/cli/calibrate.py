"""``microcmm calibrate``: identify the machine's parameters from master-CMM poses (Ch. 6).

Three sources of poses: ``--data CSV`` (a real calibration), ``--twin N`` (the
simulated twin, as built, measured at N poses by a simulated master CMM through
the executor: ``diagrams/calibration_run.py``), ``--simulate N`` (synthetic poses,
no diagram: the identification study). Some poses are held out (``--holdout``)
and the report states the residual on them with the nominal and the calibrated
model against the random floor. The identified machine is written as a complete
preset (``calibrated_machine.yaml``: every identified parameter, the stage
offsets included) that runs wherever a preset runs (``--set machine=...``).
"""
import json
from pathlib import Path

import numpy as np

from analysis import identification as I
from analysis.as_built import unit_of
from analysis.machine import dump_machine, load_machine
from diagrams.cli.common import UserError, add_scenario_args, float_arg, int_arg
from diagrams.csv_io import write_table

UNITS = {"m": 1e3, "rad": np.degrees(1), "-": 1.0}


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="identify pivot lines, beam angles, dead distances and stage offsets",
                       description="Least-squares identification from poses at which the stage readings "
                       "(za_mm..), the laser readings (ra_mm..) and the tip measured by a master CMM (x_mm..) "
                       "were recorded. Writes report.json (parameters with standard uncertainties, "
                       "correlations, residuals on held-out poses before and after), parameters.csv and "
                       "calibrated_machine.yaml (a complete preset). --twin N measures N poses on the "
                       "simulated twin as built (--set as_built.budget=..., default table6) with a simulated "
                       "master CMM; --simulate N runs the identification on synthetic poses (no diagram).")
    p.add_argument("--preset", default=None,
                   help="nominal machine (preset or YAML); default: the scenario's machine (thesis_prototype)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="CSV with columns za_mm,zb_mm,zc_mm,ra_mm,rb_mm,rc_mm,x_mm,y_mm,z_mm")
    src.add_argument("--twin", type=int_arg(4, 1000), metavar="N",
                     help="measure N poses on the simulated twin (as built) with a simulated master CMM")
    src.add_argument("--simulate", type=int_arg(4, 100000), metavar="N",
                     help="synthesize N poses of a machine drawn from the budget (no diagram)")
    add_scenario_args(p)
    p.add_argument("--budget", default="table6",
                   help="budget the twin's (or the synthetic machine's) deviations are drawn from when the "
                        "scenario has no as_built section (default table6, the prototype's)")
    p.add_argument("--sigma-tip-um", type=float_arg(0, 1000, lo_open=True), default=2.0,
                   help="master CMM standard uncertainty per axis [um] (default 2)")
    p.add_argument("--sigma-laser-um", type=float_arg(0, 10000, lo_open=True), default=20.0,
                   help="laser reading standard uncertainty [um] (default 20)")
    p.add_argument("--holdout", type=float_arg(0, 0.5, hi_open=True), default=0.2,
                   help="fraction of the poses held out of the fit to check it (default 0.2)")
    p.add_argument("--free-slopes", action="store_true", help="also identify the pivot-line slopes h_i, n_i")
    p.add_argument("--artefact", choices=("ball_plate", "ball_bar"), default=None,
                   help="artefact calibration without a master CMM: with --twin N, probe the artefact at N "
                        "D-optimal placements on the twin; with --simulate N, synthetic readings at N placements")
    p.add_argument("--remeasure", action="store_true",
                   help="with --twin: run the sphere job on the twin with the nominal and the calibrated preset")
    p.add_argument("--acceptance", action="store_true",
                   help="with --twin: the acceptance test (E0, P_FORM / P_SIZE, MPE 5 + L/100 um) on the twin with "
                        "the nominal and the calibrated preset, on the virtual CMM (under a minute)")
    p.add_argument("--plant", choices=("multibody", "kinematic"), default=None,
                   help="machine model of the twin (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the poses and the master CMM's noise")
    p.add_argument("--out", default="out/calibrate", help="output directory")
    p.set_defaults(func=run)


def _twin_scenario(args):
    from diagrams.cli.common import scenario_from_args

    sc = scenario_from_args(args)
    if not sc.as_built.active:
        from diagrams.scenario import load_scenario

        sc = load_scenario(args.scenario, overrides=list(args.overrides) + [f"as_built.budget={args.budget}"])
    return sc


def _run_artefact(args) -> int:
    """--artefact: identify from the artefact's known geometry alone; report identifiability and recovery."""
    from analysis import artefact_calibration as AC
    from diagrams import calibration_run as CR

    if args.data:
        raise UserError("--artefact reads its points from the twin (--twin N) or synthesizes them (--simulate N); "
                        "a CSV of artefact points is not supported yet")
    if args.acceptance and args.twin is None:
        raise UserError("--acceptance needs --twin N (it re-measures the simulated twin)")
    out = Path(args.out)
    sl = args.sigma_laser_um * 1e-6
    art = AC.ball_plate() if args.artefact == "ball_plate" else AC.ball_bar()
    n = args.twin if args.twin is not None else args.simulate
    if args.twin is not None:
        sc = _twin_scenario(args)
        from diagrams.scenario import twin_machine

        nominal, true = load_machine(sc.machine), twin_machine(sc)
    else:
        from analysis.as_built import apply, draw_deviations

        nominal = load_machine(args.preset or "thesis_prototype")
        true = apply(nominal, draw_deviations(args.budget, args.seed))
    placements, design = CR.artefact_design(nominal, art, n, sigma_laser=sl)
    print(f"{art.name}: {n} D-optimal placements (log det {design.log_det:.2f}, condition {design.condition_number:.0f}, "
          f"predicted tip sigma {design.rms_tip_sigma * 1e6:.1f} um)", flush=True)
    if args.twin is not None:
        try:
            data = CR.measure_artefact(sc, art, placements, out, plant=args.plant,
                                       progress=lambda i, k: print(f"  placement {i}/{k}", flush=True))
        except ValueError as exc:
            raise UserError(str(exc)) from None
    else:
        data = AC.synthesize(true, art, placements, seed=args.seed + 1, sigma_laser=sl)
    fix = () if args.free_slopes else AC.SLOPES
    try:
        res = AC.calibrate_artefact(nominal, data, sigma_laser=sl, fix=fix)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    report = AC.report(res, nominal)
    report["recovery"] = AC.evaluate_recovery(nominal, true, res)
    report["design"] = {"log_det": float(design.log_det), "condition_number": float(design.condition_number),
                        "predicted_rms_tip_sigma_um": float(design.rms_tip_sigma * 1e6)}
    res.machine.geometry_covariance = I.covariance(res, birge=True).tolist()  # chi2/dof > 1 widens it
    res.machine.name = f"{nominal.name}_artefact_calibrated"
    res.machine.description = f"{nominal.name} identified from {art.name} at {n} placements (microcmm calibrate)"
    (out / "calibrated_machine.yaml").write_text(dump_machine(res.machine))
    if args.acceptance:
        report["acceptance"] = CR.reaccept(sc, out / "calibrated_machine.yaml")
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    r = report["recovery"]
    idt = report["identifiability"]
    print(f"{res.n_points} points: {report['chi2_message']}")
    print(f"identifiability: {idt['null_directions']} null and {idt['nearly_null_directions']} nearly null "
          f"direction(s) (the frame's motion, held by the gauge {', '.join(report['gauge'])}); condition number "
          f"{report['condition_number']:.0f} with the gauge ({idt['condition_number_identifiable']:.0f} without)")
    print(f"tip error over the envelope (held-out poses, gauge frame): {r['rms_before'] * 1e6:.1f} um rms before, "
          f"{r['rms_after'] * 1e6:.1f} um after; predicted from the covariance {r['predicted_rms_after'] * 1e6:.1f} um; "
          f"after the best rigid motion (what lengths and forms see) {r['rms_before_rigid'] * 1e6:.1f} um before, "
          f"{r['rms_after_rigid'] * 1e6:.1f} um after")
    if "acceptance" in report:
        CR.print_reaccept(report["acceptance"])
    print(f"-> {out}/report.json, calibrated_machine.yaml")
    return 0


def run(args) -> int:
    from diagrams import calibration_run as CR

    if args.artefact:
        return _run_artefact(args)

    out = Path(args.out)
    st, sl = args.sigma_tip_um * 1e-6, args.sigma_laser_um * 1e-6
    truth, true_machine, sc = None, None, None
    if args.twin is not None or args.remeasure or args.acceptance:
        if args.twin is None:
            raise UserError("--remeasure and --acceptance need --twin N (they re-measure the simulated twin)")
        sc = _twin_scenario(args)
        if args.preset:
            raise UserError("--twin: the nominal machine is the scenario's (--set machine=...), not --preset")
    nominal = load_machine(args.preset or (sc.machine if sc is not None else "thesis_prototype"))
    if args.simulate is not None:
        from analysis.as_built import apply, draw_deviations

        true_machine = apply(nominal, draw_deviations(args.budget, args.seed))
        data = I.synthesize(true_machine, args.simulate, seed=args.seed + 1, sigma_tip=st, sigma_laser=sl)
    elif args.twin is not None:
        from diagrams.scenario import twin_machine

        true_machine = twin_machine(sc)
        tips = CR.calibration_poses(nominal, args.twin, seed=args.seed)
        print(f"measuring {args.twin} poses on the twin ({true_machine.name}); master CMM sigma "
              f"{args.sigma_tip_um:g} um -> {out / 'poses.csv'}", flush=True)
        try:
            data = CR.measure_master_cmm(sc, tips, out, sigma_master=st, seed=args.seed, plant=args.plant,
                                         progress=lambda i, n: print(f"  pose {i}/{n}", flush=True))
        except ValueError as exc:
            raise UserError(str(exc)) from None
    else:
        try:
            data = CR.load_poses(args.data, nominal)
        except (ValueError, FileNotFoundError) as exc:
            raise UserError(str(exc)) from None
    if true_machine is not None:
        truth = I.pack(true_machine)
    fix = () if args.free_slopes else I.DEFAULT_FIX
    try:
        res, check = CR.calibrate_and_check(nominal, data, sigma_tip=st, sigma_laser=sl, holdout=args.holdout,
                                            fix=fix, true=true_machine, budget=args.budget)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    out.mkdir(parents=True, exist_ok=True)
    units = [unit_of(n) for n in I.PARAM_NAMES]
    table = {"parameter": list(I.PARAM_NAMES), "unit": units, "nominal": I.pack(nominal).tolist(),
             "identified": res.params.tolist(), "std_uncertainty": res.sigma.tolist()}
    if truth is not None:
        table["truth"] = truth.tolist()
        table["error"] = (res.params - truth).tolist()
    write_table(out / "parameters.csv", table)
    report = {
        "poses": len(data.tip), "fixed": res.fixed, "condition_number": res.condition_number,
        "residual_rms_tip_um": res.residual_rms_tip * 1e6, "residual_rms_rigidity_um": res.residual_rms_angle * 1e6,
        "stage_offsets_mm": (res.params[18:21] * 1e3).tolist(),
        "note": "pivot height = stage reading + stage offset (pivot_lines[i].o in calibrated_machine.yaml)",
        "check": check,
        "parameters": {n: {"identified": float(v), "std_uncertainty": float(s)}
                       for n, v, s in zip(I.PARAM_NAMES, res.params, res.sigma)},
    }
    if truth is not None:
        free = res.sigma > 0
        z = (res.params - truth)[free] / res.sigma[free]
        report["recovery"] = {"max_abs_normalised_error": float(np.abs(z).max()),
                              "rms_normalised_error": float(np.sqrt(np.mean(z**2)))}
    res.machine.geometry_covariance = I.covariance(res, birge=True).tolist()  # chi2/dof > 1 widens it
    res.machine.name = f"{nominal.name}_calibrated"
    res.machine.description = f"{nominal.name} identified from {check['poses_fitted']} poses (microcmm calibrate)"
    preset = out / "calibrated_machine.yaml"
    preset.write_text(dump_machine(res.machine))
    print(f"{len(data.tip)} poses ({check['poses_fitted']} fitted): tip residual "
          f"{report['residual_rms_tip_um']:.2f} um rms, rigidity {report['residual_rms_rigidity_um']:.2f} um rms, "
          f"condition {res.condition_number:.0f}")
    r = check["residual_rms_um"]
    line = (f"{check['evaluated_on']}: rms residual per axis {r['nominal_model']:.1f} um with the nominal model, "
            f"{r['calibrated_model']:.1f} um calibrated; random floor {r['random_floor']:.1f} um")
    if "true_geometry" in r:
        line += f"; the true geometry leaves {r['true_geometry']:.1f} um (noise and the device errors no geometric parameter absorbs)"
    print(line)
    for w in check["warnings"]:
        print(f"warning: {w}")
    for n, v, s in zip(I.PARAM_NAMES, res.params, res.sigma):
        if s > 0:
            scale, unit = (np.degrees(1), "deg") if n.startswith("beta") else (1e3, "mm")
            print(f"  {n:8s} {v * scale:12.5f} {unit} +- {s * scale:.5f}")
    if truth is not None:
        print(f"recovery: worst |error|/sigma = {report['recovery']['max_abs_normalised_error']:.2f}, "
              f"rms {report['recovery']['rms_normalised_error']:.2f}")
    if args.remeasure:
        report["remeasure"] = CR.remeasure_sphere(sc, preset, out, plant=args.plant)
        for k, v in report["remeasure"].items():
            print(f"sphere job, {k} preset: centre error {np.round(v['centre_error_um'], 1).tolist()} um, "
                  f"radius error {v['radius_error_um']:.2f} um, point errors rms {v['point_rms_um']:.1f} um")
    if args.acceptance:
        report["acceptance"] = CR.reaccept(sc, preset)
        CR.print_reaccept(report["acceptance"])
    (out / "report.json").write_text(json.dumps(report, indent=2))
    print(f"-> {out}/report.json, parameters.csv, calibrated_machine.yaml"
          + (", poses.csv" if args.twin is not None else ""))
    return 0
