"""``microcmm acceptance``: the ISO 10360-style acceptance test (E0 lengths, P_FORM / P_SIZE).

    microcmm acceptance [--scenario FILE] [--preset P] [--mpe A,K] [--out DIR] [--plant kinematic|multibody]
                        [--lengths L1,...,L5] [--repetitions N] [--positions NAME,...] [--only e0|probing]
                        [--independent] [--no-align] [--u-test U] [--workers N] [--hardware [--emulate | --motors URL --lasers ... --probe URL]]

E0 (ISO 10360-2 style): a sphere-row gauge in 7 positions (the 4 space diagonals, the x and y
axes, the xy face diagonal), 5 lengths, 3 repetitions, bidirectional point-to-point lengths,
each error against MPE = A + L/K um (L in mm). Probing (ISO 10360-5 style): P_FORM.Sph.1x25 and
P_SIZE.Sph.1x25 on the scenario's reference sphere. The layout and the evaluation:
``analysis/acceptance.py``; the runs on the twin's diagram: ``diagrams/acceptance.py``.
Everything is checked before anything moves; bad input is one line naming the value (exit 2).
Exit codes: 0 the test passed, 1 it failed, was undecided or a run faulted, 2 invalid input.
"""
from __future__ import annotations

import sys
import time

from diagrams.cli.common import TermAsInterrupt, UserError, add_device_args, add_scenario_args, urls_from_args

DEFAULT_MPE = "5,100"


def register(sub) -> None:
    p = sub.add_parser("acceptance", help="ISO 10360-style acceptance test: E0 length errors, P_FORM / P_SIZE",
                       description="Runs the ISO 10360-2-style length test (E0, a sphere-row gauge in 7 "
                       "positions, 5 lengths, 3 repetitions, bidirectional) and the ISO 10360-5-style probing "
                       "test (P_FORM.Sph.1x25, P_SIZE.Sph.1x25 on the reference sphere) on the twin (or a "
                       "machine) and writes the table, the verdicts and the plots.")
    add_scenario_args(p)
    p.add_argument("--preset", default=None, metavar="P",
                   help="the machine preset the controller uses (a name or a machine YAML, e.g. a calibrated one)")
    p.add_argument("--mpe", default=DEFAULT_MPE, metavar="A,K",
                   help=f"maximum permissible length error A + L/K um, L in mm (default {DEFAULT_MPE})")
    p.add_argument("--out", default="out/acceptance", help="output directory (default out/acceptance)")
    p.add_argument("--plant", choices=("kinematic", "multibody"), default="kinematic",
                   help="machine model behind the station ports (default kinematic: about 3x faster)")
    p.add_argument("--ideal", action="store_true", help="zero every device error source (components.ideal=true)")
    p.add_argument("--lengths", default=None, metavar="L1,...,L5",
                   help="the 5 test lengths [mm] for every position (default: up to 75 %% of each line "
                   "through the envelope)")
    p.add_argument("--repetitions", default="3", metavar="N", help="repetitions of each length (default 3)")
    p.add_argument("--positions", default=None, metavar="NAME,...",
                   help="only these gauge positions (default all 7: diagonal_ppp, diagonal_mpp, diagonal_mmp, "
                   "diagonal_pmp, axis_x, axis_y, face_diagonal_xy)")
    p.add_argument("--only", choices=("e0", "probing"), default=None, help="only the E0 or only the probing test")
    p.add_argument("--independent", action="store_true",
                   help="two touches of its own for every length (default: one sphere-0 touch per repetition)")
    p.add_argument("--no-align", action="store_true",
                   help="touch the gauge where it nominally is (default: locate it first, 5 touches per end sphere)")
    p.add_argument("--u-test", type=float, default=0.0, metavar="U",
                   help="standard uncertainty of each length error [um] for the ISO 14253-1 decision "
                   "(default 0: pass where |E| <= MPE)")
    p.add_argument("--workers", default="2", metavar="N",
                   help="simulated runs (gauge positions, the probing test) in N processes at once (default 2)")
    p.add_argument("--hardware", action="store_true",
                   help="run on the hardware station (give the devices, or --emulate)")
    add_device_args(p)
    p.add_argument("--emulate", action="store_true",
                   help="with --hardware: sim-backed emulators holding each run's workpieces, in this process")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--fast", action="store_true",
                   help="the same tests on the virtual CMM (analysis/virtual_cmm.py: the twin's geometry and "
                        "device draws, the per-move drift along the planned transits, no time stepping): about "
                        "20 s instead of 6-15 minutes; writes --out/report_fast.json")
    p.set_defaults(func=run)


def parse_lengths(text: str | None):
    """``"20,40,60,80,100"`` (mm) -> 5 lengths [m]; a UserError naming the value."""
    import math

    if text is None:
        return None
    parts = [t for t in text.split(",")]
    try:
        vals = [float(t) for t in parts]
    except ValueError:
        raise UserError(f"--lengths {text!r}: give 5 lengths in mm separated by commas, e.g. 20,40,60,80,100") \
            from None
    if len(vals) != 5:
        raise UserError(f"--lengths {text!r}: give 5 lengths in mm, got {len(vals)}")
    for t, v in zip(parts, vals):
        if not (math.isfinite(v) and v > 0):
            raise UserError(f"--lengths: length {t.strip()!r} mm must be a finite number > 0")
    return [v * 1e-3 for v in vals]


def settings(args):
    """(scenario, mpe, lengths, repetitions, positions): everything checked, nothing built or moved."""
    from analysis import acceptance as A
    from analysis.machine import load_machine
    from diagrams.scenario import load_scenario

    try:
        mpe = A.parse_mpe(args.mpe)
    except ValueError as e:
        raise UserError(str(e)) from None
    try:
        reps = int(args.repetitions)
    except ValueError:
        raise UserError(f"--repetitions {args.repetitions!r}: must be an integer >= 1") from None
    if reps < 1:
        raise UserError(f"--repetitions {args.repetitions!r}: must be an integer >= 1")
    try:
        args.workers = int(args.workers)
    except ValueError:
        raise UserError(f"--workers {args.workers!r}: must be an integer in [1, 16]") from None
    if not 1 <= args.workers <= 16:
        raise UserError(f"--workers {args.workers!r}: must be an integer in [1, 16]")
    if not (args.u_test >= 0 and args.u_test < 1e6):
        raise UserError(f"--u-test {args.u_test!r}: must be a finite number >= 0 um")
    if args.preset is not None:
        try:
            load_machine(args.preset)
        except (ValueError, FileNotFoundError) as e:
            raise UserError(f"--preset {args.preset!r}: {' '.join(str(e).split())}") from None
    lengths = parse_lengths(args.lengths)
    positions = None
    if args.positions:
        positions = [s.strip() for s in args.positions.split(",") if s.strip()]
        for s in positions:
            if s not in A.ORIENTATIONS:
                raise UserError(f"--positions: unknown position {s!r} (known: {', '.join(A.ORIENTATIONS)})")
    overrides = list(args.overrides) + (["components.ideal=true"] if args.ideal else []) + \
        ([f"machine={args.preset}"] if args.preset is not None else [])
    scenario = load_scenario(args.scenario, overrides=overrides)
    if args.only != "probing":  # the layout: a length that does not fit is named before anything is built
        machine = load_machine(scenario.machine)
        try:
            lay = A.e0_layout(machine, lengths=lengths, repetitions=reps, orientations=positions,
                              shared_start=not args.independent)
        except ValueError as e:
            raise UserError(str(e).replace("E0 length", "--lengths: length", 1) if lengths else str(e)) from None
        problems = A.layout_problems(machine, lay, scenario.job.approach_distance, scenario.job.approach_overrun)
        if problems:
            raise UserError(f"the E0 layout cannot be measured on {scenario.machine}: {problems[0]}")
    return scenario, mpe, lengths, reps, positions


def _run_fast(args, scenario, mpe, lengths, reps, positions) -> int:
    import json
    from pathlib import Path

    from diagrams.acceptance import fast_acceptance

    if args.hardware:
        raise UserError("--fast runs on the virtual CMM: it has no --hardware")
    rep = fast_acceptance(scenario, mpe, lengths=lengths, repetitions=reps, orientations=positions,
                          align=not args.no_align)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report_fast.json").write_text(json.dumps(rep, indent=2, default=float))
    e = rep["e0"]
    print(f"virtual CMM, {scenario.machine}: E0 {e['measured']} lengths, max |E| {e['max_abs_error_um']:.3f} um "
          f"({e['max_error_over_mpe']:.2f} x MPE), pass {e['passed']}, fail {e['failed']}: {e['verdict'].upper()}; "
          f"P_FORM.Sph.1x25 {rep['probing']['P_FORM_Sph_1x25_um']:.3f} um, P_SIZE.Sph.1x25 "
          f"{rep['probing']['P_SIZE_Sph_1x25_um']:.3f} um ({rep['wall_time_s']:.2f} s) -> {out / 'report_fast.json'}")
    return 0 if e["verdict"] == "pass" else 1


def run(args) -> int:
    from diagrams.acceptance import run_acceptance

    scenario, mpe, lengths, reps, positions = settings(args)
    if args.fast:
        return _run_fast(args, scenario, mpe, lengths, reps, positions)
    urls = urls_from_args(args)
    if (urls or args.emulate) and not args.hardware:
        raise UserError("--motors/--lasers/--probe/--emulate need --hardware")
    if args.hardware:
        from diagrams.hardware_station import hardware_urls

        if not 0 < args.timeout < 600:
            raise UserError(f"--timeout {args.timeout}: must be in (0, 600) s")
        if args.emulate and urls:
            raise UserError("--emulate starts its own emulators: do not give --motors/--lasers/--probe")
        if not args.emulate:
            try:
                hardware_urls(scenario, urls)
            except ValueError as e:
                raise UserError(str(e)) from None
            n_runs = (0 if args.only == "probing" else len(positions or [0] * 7)) + (args.only != "e0")
            if n_runs != 1:
                raise UserError("on a machine the gauge is placed by hand: run one position at a time "
                                "(--positions NAME --only e0), or --only probing")
    last = {}

    def progress(name, t, status):
        if args.quiet or last.get(name) == status.n_recorded:
            return
        last[name] = status.n_recorded
        print(f"  {name}: t = {t:7.1f} s  points {status.n_recorded:3d}  mode {status.mode}", file=sys.stderr,
              flush=True)

    t0 = time.perf_counter()
    if not args.quiet:
        print(f"acceptance test on {scenario.machine} ({'hardware' if args.hardware else args.plant}), "
              f"{mpe.text()} -> {args.out}", file=sys.stderr, flush=True)
    with TermAsInterrupt():
        res = run_acceptance(scenario, mpe, args.out, plant=args.plant, lengths=lengths, repetitions=reps,
                             orientations=positions, probing=args.only != "e0", e0=args.only != "probing",
                             shared_start=not args.independent, u_test=args.u_test * 1e-6,
                             hardware=args.hardware, emulate=args.emulate, urls=urls or None,
                             open_timeout=args.timeout, progress=progress, workers=args.workers,
                             align=not args.no_align)
    print((res.out_dir / "report.txt").read_text(), end="")
    print(f"results in {res.out_dir} (total {time.perf_counter() - t0:.1f} s)")
    if not res.ok:
        print(f"microcmm acceptance: {next((r.fault for r in res.runs if not r.ok), '')}", file=sys.stderr)
        return 1
    passed = (res.e0 is None or res.e0.passed)
    return 0 if passed else 1
