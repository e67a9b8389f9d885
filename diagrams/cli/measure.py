"""``microcmm measure --hardware --motors URL --lasers URL URL URL --probe URL --out DIR``.

The job of ``microcmm simulate`` on the machine, in real time (``--resume``
continues from the points already in DIR/points.csv; ``--emulate`` runs it
against in-process emulators backed by the simulation). Before anything moves the
stages must be homed (``--home`` homes them first, in a checked order) and the lasers
must agree with the stages and the kinematics (``hw_interface/preflight.py``). Exit codes: 0 every
point measured, 1 the job faulted or a device failed (the reason is printed),
2 invalid input.
"""
from __future__ import annotations

import sys
import time

from diagrams.cli.common import add_link_args, link_args_into
from diagrams.cli.common import (TermAsInterrupt, UserError, add_device_args, add_scenario_args, timeout_arg,
                                 scenario_from_args, urls_from_args)


def register(sub) -> None:
    p = sub.add_parser("measure", help="run the measurement job on the machine (--hardware), in real time",
                       description="The job of 'microcmm simulate' (IK planner, estimator, controller, point "
                       "logger) with the hardware station, at real-time rate. points.csv is appended as points "
                       "are taken; on a fault the stages are stopped and the cause is named; --resume continues "
                       "from the points already on disk.")
    p.add_argument("--hardware", action="store_true", help="required: run on the machine (or its emulators)")
    add_device_args(p)
    add_scenario_args(p)
    p.add_argument("--out", default="out/measure", help="output directory (default out/measure)")
    p.add_argument("--resume", action="store_true", help="keep the points in OUT/points.csv and measure the rest")
    p.add_argument("--emulate", action="store_true",
                   help="start emulators backed by the simulation in this process and measure through them")
    p.add_argument("--faults", default=None, metavar="SPEC", help="with --emulate: faults to inject")
    p.add_argument("--home", action="store_true",
                   help="home unhomed stages first, in the order the pre-flight check finds safest (it says what it "
                   "checked), watching the probe; without it unhomed stages are refused")
    p.add_argument("--emulate-homed", action="store_true",
                   help="with --emulate: start the emulated stages homed (as after a homing earlier in this power "
                   "cycle); default: as real stages power up, not homed")
    p.add_argument("--timeout", type=timeout_arg(), default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    add_link_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run_measure)



def _log(line: str) -> None:
    print(f"  {line}", file=sys.stderr, flush=True)


def run_measure(args) -> int:
    from diagrams.hardware_job import run_hardware_job
    from diagrams.hardware_station import check_distinct_urls, hardware_urls

    if not args.hardware:
        raise UserError("measure runs the job on the machine: give --hardware (for a simulation use "
                        "'microcmm simulate')")
    scenario = link_args_into(scenario_from_args(args), args)
    scenario.job.validate()
    urls = urls_from_args(args)
    emu = None
    if args.emulate:
        from hw_interface.sim_backends import start_emulators

        if urls:
            raise UserError("--emulate starts its own emulators: do not give --motors/--lasers/--probe")
        emu = start_emulators(scenario, backed_by_sim=True, faults=args.faults, homed=args.emulate_homed)
        urls = dict(emu.urls)
    elif args.faults:
        raise UserError("--faults needs --emulate (or pass it to 'microcmm emulate')")
    elif args.emulate_homed:
        raise UserError("--emulate-homed needs --emulate")
    try:
        check_distinct_urls(hardware_urls(scenario, urls))
    except ValueError as e:
        raise UserError(str(e)) from None
    last = {"n": -1, "mode": ""}

    def progress(t, status):
        if args.quiet:
            return
        if status.n_recorded != last["n"] or status.mode in ("FAULT", "DONE") and status.mode != last["mode"]:
            last["n"], last["mode"] = status.n_recorded, status.mode
            print(f"  t = {t:7.1f} s  points {status.n_recorded:2d}/{status.n_targets}  mode {status.mode}",
                  file=sys.stderr, flush=True)

    if not args.quiet:
        print(f"measuring {scenario.job.kind} job on {scenario.machine} through "
              f"{'in-process emulators backed by the simulation' if emu else 'the hardware'} "
              f"(controller {scenario.job.controller}{', resuming' if args.resume else ''}) -> {args.out}",
              file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        with TermAsInterrupt():
            res = run_hardware_job(scenario, args.out, urls=urls, resume=args.resume, progress=progress,
                                   open_timeout=args.timeout, truth=emu.truth if emu is not None else None,
                                   home=args.home, log=None if args.quiet else _log)
    finally:
        if emu is not None:
            emu.stop()
    print((res.out_dir / "report.txt").read_text(), end="")
    print(f"results in {res.out_dir} (total {time.perf_counter() - t0:.1f} s)")
    if not res.ok:
        print(f"microcmm measure: {res.fault}", file=sys.stderr)
    return 0 if res.ok else 1
