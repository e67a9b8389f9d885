"""``microcmm bench``: the one place for performance figures.

Each provider is a function returning a dict of measured figures; providers
whose module is not present are reported as skipped.
"""
import importlib
import json
import sys
import time

PROVIDERS = [
    # (name, module, function, needs_machine)
    ("kinematics", "analysis.kinematics_bench", "benchmarks", True),
    ("uncertainty", "analysis.uncertainty", "benchmarks", False),
    ("fits", "analysis.fits_batch", "benchmarks", False),
    ("virtual_cmm", "analysis.virtual_cmm", "benchmarks", False),
    ("artefact_calibration", "analysis.artefact_calibration", "benchmarks", False),
    ("station", "diagrams.benchmarks", "station_benchmarks", False),
    ("job", "diagrams.benchmarks", "job_benchmarks", False),
    ("program", "diagrams.benchmarks", "program_benchmarks", False),
    ("emulators", "hw_interface.benchmarks", "benchmarks", False),
    ("hardware_station", "diagrams.benchmarks", "hardware_station_benchmarks", False),
    ("ippdme", "diagrams.ippdme.bench", "benchmarks", False),
    ("panel", "diagrams.panel.bench", "benchmarks", False),
    ("orbak2004", "diagrams.reproduce_orbak2004", "benchmarks", False),
    ("paccot2006", "diagrams.reproduce_paccot2006", "benchmarks", False),
]


def register(sub) -> None:
    p = sub.add_parser("bench", help="measure performance figures (throughput, real-time factors)",
                       description="Runs the benchmarks of every part present and prints measured figures "
                       "and ratios (batched vs per-point reference loops, diagram vs bare plant).")
    p.add_argument("--preset", default="thesis_prototype", help="machine preset or YAML file")
    p.add_argument("--only", nargs="*", default=None, help=f"run only these: {[n for n, *_ in PROVIDERS]}")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from analysis.machine import load_machine

    machine = load_machine(args.preset)
    results = {}
    for name, module, fn, needs_machine in PROVIDERS:
        if args.only is not None and name not in args.only:
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name == module:
                results[name] = {"skipped": "not built yet"}
                continue
            raise
        func = getattr(mod, fn, None)
        if func is None:
            results[name] = {"skipped": f"{module} has no {fn}()"}
            continue
        print(f"bench: {name} ...", file=sys.stderr)
        t0 = time.perf_counter()
        results[name] = func(machine) if needs_machine else func()
        results[name]["bench_wall_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(results, indent=2, default=float))
    else:
        for name, figures in results.items():
            print(f"[{name}]")
            for k, v in figures.items():
                print(f"  {k:40s} {v:.4g}" if isinstance(v, (int, float)) else f"  {k:40s} {v}")
    return 0
