"""``microcmm simulate``: run a measurement job in simulation and write its results.

With no arguments the built-in default scenario (diagrams/scenarios/default.yaml)
measures the 25-point ISO 10360-5 pattern on the reference sphere with the
thesis prototype and writes points.csv (appended as measured),
positioning.csv, report.txt, report.json and sphere.png into --out; with
--meshcat also a self-contained replay.html. Exit code 0 when every point was
measured, 1 when the job ended in its fault state (the reason is printed and
in the report), 2 for invalid input.

``--qualify`` is the probe qualification (ISO 10360-5 practice): the job
measures the scenario's sphere as a reference of known (true) radius R and
reports the effective ball radius r_eff = (radius of the fitted ball centres)
- R, the nominal radius less the mean pre-travel; it is written to
--out/qualification.json, and measuring with ``--set
job.effective_ball_radius=<r_eff>`` compensates it.

``--seeds N`` repeats the job with N consecutive random seeds and prints the
pooled check of the error model (``diagrams.studies.seed_coverage``; summary in
--out/seeds.json).
"""
import sys
import time


def register(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a measurement job (default: reference sphere, 25 points)",
                       description="Runs the measurement job of a scenario (station + IK planner + estimator + "
                       "controller + point logger) and writes points.csv, positioning.csv, report.txt, "
                       "report.json, sphere.png (and replay.html with --meshcat) to --out.")
    p.add_argument("--scenario", default=None, help="scenario YAML file (default: the built-in default scenario)")
    p.add_argument("--out", default="out/simulate", help="output directory (default out/simulate)")
    p.add_argument("--meshcat", action="store_true", help="also write a self-contained Meshcat replay (replay.html)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set components.ideal=true --set job.n_points=5 "
                   "(repeatable)")
    p.add_argument("--plant", choices=("multibody", "kinematic"), default=None,
                   help="machine model behind the station ports (default: the scenario's)")
    p.add_argument("--controller", choices=("sequential", "coordinated"), default=None,
                   help="movement algorithm (default: the scenario's job.controller)")
    p.add_argument("--ideal", action="store_true", help="zero every error source (components.ideal=true)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--seeds", type=int, default=0, metavar="N",
                   help="repeat the job with N consecutive random seeds and report the pooled 95 %% coverage "
                   "of the predicted error ellipsoids (into --out/seed_<k>/, summary --out/seeds.json)")
    p.add_argument("--as-built", metavar="BUDGET", default=None,
                   help="with --seeds: each seed a new twin as built from BUDGET (table6, table7_design); "
                   "report its point errors against the error model's prediction (--out/as_built.json)")
    p.add_argument("--qualify", action="store_true",
                   help="probe qualification: measure the scenario's sphere as a reference of known radius and "
                   "report the effective stylus ball radius (--out/qualification.json)")
    p.set_defaults(func=run)


def run(args) -> int:
    from diagrams.job import run_job
    from diagrams.scenario import load_scenario

    overrides = list(args.overrides)
    if args.ideal:
        overrides.append("components.ideal=true")
    if args.plant:
        overrides.append(f"plant={args.plant}")
    if args.controller:
        overrides.append(f"job.controller={args.controller}")
    scenario = load_scenario(args.scenario, overrides=overrides)
    scenario.job.validate()
    if args.seeds and args.qualify:
        raise ValueError("--seeds and --qualify: run one at a time")
    if args.seeds:
        if args.seeds < 1:
            raise ValueError(f"--seeds {args.seeds}: give at least 1")
        if args.as_built:
            return _run_as_built(args, overrides, scenario.random_seed)
        return _run_seeds(args, overrides, scenario.random_seed)
    if args.as_built:
        raise ValueError("--as-built needs --seeds N (one twin per seed); for one run use --set as_built.budget=...")
    t0 = time.perf_counter()
    last = {"n": -1}

    def progress(t, status):
        if args.quiet:
            return
        if status.n_recorded != last["n"] or status.failed:
            last["n"] = status.n_recorded
            print(f"  t = {t:7.1f} s  points {status.n_recorded:2d}/{status.n_targets}  mode {status.mode}",
                  file=sys.stderr, flush=True)

    if not args.quiet:
        print(f"simulating {scenario.job.kind} job on {scenario.machine} (plant {scenario.plant}, controller "
              f"{scenario.job.controller}{', ideal components' if scenario.components.ideal else ''}) -> {args.out}",
              file=sys.stderr)
    res = run_job(scenario, out_dir=args.out, meshcat=args.meshcat or scenario.meshcat, progress=progress)
    if res.report.get("note"):
        print(f"note: {res.report['note']}", file=sys.stderr)
    print((res.out_dir / "report.txt").read_text(), end="")
    if args.qualify and res.ok:
        _write_qualification(res, scenario)
    print(f"results in {res.out_dir} (total {time.perf_counter() - t0:.1f} s)")
    return 0 if res.ok else 1


def _write_qualification(res, scenario) -> None:
    import json

    from analysis.machine import load_machine
    from diagrams.job import qualified_ball_radius

    r_eff = qualified_ball_radius(res)
    nominal = load_machine(scenario.machine).probe.stylus_ball_radius
    u = float(res.fit.sigma_radius)  # the fit's radius uncertainty: the qualification's own
    q = dict(effective_ball_radius_m=r_eff, effective_ball_radius_u_m=u, nominal_ball_radius_m=nominal,
             shift_um=(r_eff - nominal) * 1e6, reference_radius_m=res.true_radius, points=res.n_points,
             form_error_um=res.fit.form_error * 1e6, random_seed=scenario.random_seed,
             use=f"--set job.effective_ball_radius={r_eff:.9g} --set job.effective_ball_radius_u={u:.3g}")
    (res.out_dir / "qualification.json").write_text(json.dumps(q, indent=2))
    print(f"probe qualification: effective ball radius {r_eff * 1e3:.6f} mm +- {u * 1e6:.3f} um "
          f"(nominal {nominal * 1e3:.6f} mm, "
          f"{q['shift_um']:+.3f} um: the mean pre-travel along the normals); measure with {q['use']}")


def _run_as_built(args, overrides, seed0: int) -> int:
    from pathlib import Path

    from diagrams.studies import as_built_errors

    print(f"{'seed':>6} {'rms error x, y, z um':>24} {'centre error um':>24} {'radius err um':>14} "
          f"{'same-twin chi2/dof':>19}")

    def on_seed(row, res):
        if not row["ok"]:
            print(f"{row['seed']:6d}  FAULT: {row['fault']}", flush=True)
            return
        e, c = row["rms_error_um"], row["centre_error_um"]
        print(f"{row['seed']:6d} {e[0]:8.1f}{e[1]:8.1f}{e[2]:8.1f} {c[0]:8.1f}{c[1]:8.1f}{c[2]:8.1f} "
              f"{row['radius_error_um']:14.2f} {row['same_twin_chi2_per_dof']:19.2f}", flush=True)

    s = as_built_errors(args.scenario, overrides, range(seed0, seed0 + args.seeds), args.out, budget=args.as_built,
                        on_seed=on_seed)
    p = s.get("pooled")
    if p is None:
        print("no twin finished its job")
        return 1
    f = lambda v: ", ".join(f"{x:.2f}" if abs(x) < 10 else f"{x:.1f}" for x in v)  # noqa: E731
    print(f"pooled over {p['twins']} twins: rms point error ({f(p['rms_error_um'])}) um; the error model for "
          f"{args.as_built} predicts ({f(p['predicted_sigma_um'])}) um, ({f(p['predicted_sigma_with_device_lasers_um'])}) "
          f"um with the twin's laser linearity")
    inside = ", ".join(f"{k} {100 * v:.0f} %" for k, v in p["virtual_cmm_inside_95"].items())
    print(f"virtual CMM ({s['n_virtual']} machines): twins inside its 95 % intervals: {inside}; per-point spread "
          f"diagram / virtual CMM ({f(p['virtual_cmm_spread_ratio_xyz'])}); same twin point by point: chi2/dof "
          f"{p['same_twin_chi2_per_dof_mean']:.2f}; summary in {Path(args.out) / 'as_built.json'}")
    return 0 if all(r["ok"] for r in s["seeds"]) else 1


def _run_seeds(args, overrides, seed0: int) -> int:
    from pathlib import Path

    from diagrams.studies import seed_coverage

    print(f"{'seed':>6} {'points':>6} {'radius err um':>14} {'form um':>8} {'in 95 %':>8} {'mean d2':>8}")

    def on_seed(row, res):
        print(f"{row['seed']:6d} {row['points']:6d} {row['radius_error_um'] or float('nan'):14.3f} "
              f"{row['form_um'] or float('nan'):8.3f} {100 * (row['inside_95'] or float('nan')):7.1f}% "
              f"{row['mean_d2'] or float('nan'):8.2f}" + ("" if res.ok else f"  FAULT: {res.fault}"), flush=True)

    summary = seed_coverage(args.scenario, overrides, range(seed0, seed0 + args.seeds), args.out, on_seed)
    p = summary["pooled"]
    n, lo, hi = p["points"], *p["wilson_95"]
    inside = round((p["inside_95"] or 0.0) * n)
    print(f"pooled: {inside}/{n} = {100 * inside / max(n, 1):.1f} % inside the predicted 95 % ellipsoids "
          f"(Wilson 95 % interval {100 * lo:.1f}-{100 * hi:.1f} %), mean d2 {p['mean_d2'] or float('nan'):.2f} "
          f"(3 if the covariance is right); summary in {Path(args.out) / 'seeds.json'}")
    return 0 if all(r["ok"] for r in summary["seeds"]) else 1
