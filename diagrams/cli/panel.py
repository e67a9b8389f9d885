"""``microcmm panel [--scenario FILE] [--hardware (--emulate | --motors URL --lasers URL URL URL --probe URL)] [--port N]``.

Starts the machine (the twin; or the hardware station) with its measurement
executor and serves the operator's panel on loopback: a page with the 3-D view
(Drake Meshcat), the readouts and the controls (Home, jog, GoTo, PtMeas, run a
program, Stop on Escape, clear a fault); every control sends commands to the same
executor the programs and the I++ DME server use (diagrams/panel/README.md).
Prints the URL; Ctrl-C (or SIGTERM) stops the stages, the server and the
simulation. Exit codes: 0 stopped, 2 bad input.
"""
from __future__ import annotations

import sys
import time

from diagrams.cli.common import TermAsInterrupt, UserError, add_device_args, add_scenario_args, int_arg, \
    urls_from_args


def register(sub) -> None:
    p = sub.add_parser("panel", help="operator's panel in the browser: jog, home, probe, run programs, watch points",
                       description="Serves the operator's panel (one page on loopback) for the simulated machine or, "
                       "with --hardware, the hardware station. Controls: Home, jog x/y/z with a step (arrow keys, "
                       "PgUp/PgDn), GoTo, PtMeas along a direction, run a program, Stop (Escape), Clear fault.")
    add_scenario_args(p)
    p.add_argument("--port", type=int_arg(0, 65535), default=8765,
                   help="HTTP port of the page (default 8765; 0 = any free port)")
    p.add_argument("--plant", choices=("multibody", "kinematic"), default=None,
                   help="machine model of the twin (default: the scenario's; the 3-D plant scene needs multibody)")
    p.add_argument("--ideal", action="store_true", help="zero every error source (components.ideal=true)")
    p.add_argument("--part", default=None, metavar="PROGRAM",
                   help="place this program's part on the table (a shipped program name or a YAML file), so that "
                   "the panel can run it; default: the scenario's workpieces")
    p.add_argument("--hardware", action="store_true",
                   help="drive the hardware station (give the devices, or --emulate)")
    add_device_args(p)
    p.add_argument("--emulate", action="store_true",
                   help="with --hardware: start sim-backed emulators in this process and drive them")
    p.add_argument("--home", action="store_true",
                   help="with --hardware: home unhomed stages first, in the order that is safe from the most poses "
                   "the lasers allow, watching the probe (as measure --home); with --emulate the emulators then "
                   "power up unhomed, as real stages do")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    p.add_argument("--no-view", dest="view", action="store_false", help="no 3-D view (readouts and controls only)")
    p.add_argument("--quiet", action="store_true", help="no log lines")
    p.set_defaults(func=run)


def run(args) -> int:
    from diagrams.panel import start_panel
    from diagrams.scenario import load_scenario

    overrides = list(args.overrides) + (["components.ideal=true"] if args.ideal else [])
    scenario = load_scenario(args.scenario, overrides=overrides)
    urls = urls_from_args(args)
    if (urls or args.emulate or args.home) and not args.hardware:
        raise UserError("--motors/--lasers/--probe/--emulate/--home need --hardware")
    if args.hardware and not args.emulate and not (urls or scenario.hardware):
        raise UserError("--hardware needs the devices (--motors, --lasers, --probe or scenario.hardware) or --emulate")
    if args.emulate and urls:
        raise UserError("--emulate starts its own emulators: do not give --motors/--lasers/--probe")
    if not 0 < args.timeout < 600:
        raise UserError(f"--timeout {args.timeout}: must be in (0, 600) s")
    if args.part:
        from diagrams.program import load_program, validate_program
        from diagrams.program_run import scenario_with_part
        from diagrams.panel.controller import PROGRAM_DIR

        path = args.part if ("/" in args.part or args.part.endswith(".yaml")) else PROGRAM_DIR / f"{args.part}.yaml"
        scenario = scenario_with_part(scenario, validate_program(load_program(path)))

    def log(msg):
        if not args.quiet:
            print(f"microcmm panel: {msg}", file=sys.stderr, flush=True)

    try:
        rp = start_panel(scenario, plant=args.plant, port=args.port, hardware=args.hardware, urls=urls,
                         emulate=args.emulate, view=args.view, log=log, open_timeout=args.timeout,
                         home=args.home)
    except OSError as e:
        raise UserError(f"cannot start the panel: {e}") from None
    try:
        what = "hardware station" + (" (sim-backed emulators)" if args.emulate else "") if args.hardware else \
            f"twin ({args.plant or scenario.plant} plant)"
        print(f"operator's panel on {rp.url}  ({scenario.machine}, {what}); Ctrl-C stops", flush=True)
        mc = rp.wait_scene(60.0) if args.view else None
        if mc:
            print(f"3-D view (Drake Meshcat) on {mc}", flush=True)
        try:
            with TermAsInterrupt():
                while rp.machine.alive:
                    time.sleep(0.2)
        except KeyboardInterrupt:
            log("stopping")
    finally:
        rp.close()
    return 0
