"""``microcmm run PROGRAM [--scenario FILE] [--out DIR]``: run a measurement program.

PROGRAM is a program YAML file or the name of a shipped one (diagrams/programs/:
sphere, ring_gauge, gauge_block, prismatic_part). The program is checked and
planned first; a bad program is refused, naming the field and the value, before
anything moves. The part's workpieces are placed in the simulated machine, every
point is appended to DIR/points.csv as it is measured, and the features and
evaluations are written to DIR (points_<feature>.csv, features.csv, report.txt,
report.json, report.html). A DIR that holds measured points is refused unless
--resume, which continues that run (same program and setup, checked). Exit codes: 0 every point measured, 1 the run faulted,
2 invalid input.
"""
from __future__ import annotations

import sys
import time

from diagrams.cli.common import TermAsInterrupt, UserError, add_device_args, add_scenario_args, urls_from_args


def register(sub) -> None:
    p = sub.add_parser("run", help="run a measurement program (features, evaluations, tolerances)",
                       description="Runs a measurement program on the simulated machine: probes its features, "
                       "fits them, evaluates sizes, distances, form and orientation against their tolerances "
                       "with pass / fail / undecided verdicts.")
    p.add_argument("program", help="program YAML file, or a shipped program: sphere, ring_gauge, gauge_block, "
                   "prismatic_part")
    add_scenario_args(p)
    p.add_argument("--out", default=None, help="output directory (default out/run/<program name>)")
    p.add_argument("--plant", choices=("multibody", "kinematic"), default=None,
                   help="machine model behind the station ports (default: the scenario's)")
    p.add_argument("--ideal", action="store_true", help="zero every error source (components.ideal=true)")
    p.add_argument("--hardware", action="store_true",
                   help="run on the machine, in real time (give the devices, or --emulate)")
    add_device_args(p)
    p.add_argument("--emulate", action="store_true",
                   help="with --hardware: start emulators backed by the simulation (holding the program's part) "
                   "in this process and measure through them")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in OUT: keep its points (checked against OUT/manifest.json and row by "
                   "row) and measure the rest")
    p.add_argument("--seeds", type=int, default=0, metavar="N",
                   help="repeat the program with N consecutive random seeds and report how often each result "
                   "lies within its stated U = 2u of the truth (OUT/seed_<k>/, summary OUT/coverage.json)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args) -> int:
    from diagrams.program import load_program
    from diagrams.program_run import run_program
    from diagrams.scenario import load_scenario

    program = load_program(args.program)
    overrides = list(args.overrides) + (["components.ideal=true"] if args.ideal else [])
    scenario = load_scenario(args.scenario, overrides=overrides)
    out = args.out or f"out/run/{program.name}"
    if args.seeds:
        return _coverage(args, overrides, scenario.random_seed, out)
    last = {"n": -1}

    def progress(t, status):
        if args.quiet or status.n_recorded == last["n"]:
            return
        last["n"] = status.n_recorded
        print(f"  t = {t:7.1f} s  points {status.n_recorded:3d}  mode {status.mode}", file=sys.stderr, flush=True)

    if not args.quiet:
        print(f"running program {program.name} ({len(program.features)} features, {len(program.evaluations)} "
              f"evaluations) on {scenario.machine} -> {out}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    urls = urls_from_args(args)
    if (urls or args.emulate) and not args.hardware:
        raise UserError("--motors/--lasers/--probe/--emulate need --hardware")
    if not args.hardware:
        res = run_program(program, scenario, out, plant=args.plant, progress=progress, resume=args.resume)
    else:
        res = _run_on_hardware(args, program, scenario, out, urls, progress)
    print((res.out_dir / "report.txt").read_text(), end="")
    print(f"results in {res.out_dir} (total {time.perf_counter() - t0:.1f} s)")
    if not res.ok:
        print(f"microcmm run: {res.fault or 'not every point was measured'}", file=sys.stderr)
    return 0 if res.ok else 1


def _run_on_hardware(args, program, scenario, out, urls, progress):
    from diagrams.hardware_station import hardware_urls
    from diagrams.program_run import run_program, scenario_with_part

    if not 0 < args.timeout < 600:
        raise UserError(f"--timeout {args.timeout}: must be in (0, 600) s")
    emu = None
    if args.emulate:
        from hw_interface.sim_backends import start_emulators

        if urls:
            raise UserError("--emulate starts its own emulators: do not give --motors/--lasers/--probe")
        # run has no --home: the emulated machine was homed earlier in this power cycle
        emu = start_emulators(scenario_with_part(scenario, program), backed_by_sim=True, homed=True)
        urls = dict(emu.urls)
    try:
        try:
            hardware_urls(scenario, urls)
        except ValueError as e:
            raise UserError(str(e)) from None
        with TermAsInterrupt():
            return run_program(program, scenario, out, hardware=True, urls=urls, progress=progress,
                               truth=emu.truth if emu is not None else None, open_timeout=args.timeout,
                               resume=args.resume)
    finally:
        if emu is not None:
            emu.stop()


def _coverage(args, overrides, seed0: int, out) -> int:
    from diagrams.studies import program_coverage

    if args.seeds < 1:
        raise UserError(f"--seeds {args.seeds}: give at least 1")
    if args.plant:
        overrides = overrides + [f"plant={args.plant}"]

    def on_seed(seed, res, rows):
        print(f"seed {seed}: " + ", ".join(f"{r['evaluation']} {r['error'] * 1e6:+.3f} um "
                                           f"({'in' if r['inside'] else 'OUT'} U {2 * r['u'] * 1e6:.3f})"
                                           for r in rows) + ("" if res.ok else f"  FAULT: {res.fault}"), flush=True)

    s = program_coverage(args.program, args.scenario, overrides, range(seed0, seed0 + args.seeds), out, on_seed)
    p = s["pooled"]
    print(f"pooled: {p['inside_2u'] * 100:.1f} % of {p['results']} results within U = 2u of the truth "
          f"(Wilson 95 % {p['wilson_95'][0] * 100:.1f}-{p['wilson_95'][1] * 100:.1f} %); {out}/coverage.json")
    q = s["sizes_and_distances"]
    if q["results"]:
        print(f"sizes and distances: {q['inside_2u'] * 100:.1f} % of {q['results']} (Wilson 95 % "
              f"{q['wilson_95'][0] * 100:.1f}-{q['wilson_95'][1] * 100:.1f} %)")
    return 0
