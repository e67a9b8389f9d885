"""``microcmm simulate``: run a measurement job in simulation and write its results.

With no arguments the built-in default scenario (diagrams/scenarios/default.yaml)
measures the 25-point ISO 10360-5 pattern on the reference sphere with the
thesis prototype and writes points.csv (appended as measured),
positioning.csv, report.txt, report.json and sphere.png into --out; with
--meshcat also a self-contained replay.html. Exit code 0 when every point was
measured, 1 when the job ended in its fault state (the reason is printed and
in the report), 2 for invalid input.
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
    print((res.out_dir / "report.txt").read_text(), end="")
    print(f"results in {res.out_dir} (total {time.perf_counter() - t0:.1f} s)")
    return 0 if res.ok else 1
