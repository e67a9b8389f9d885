"""``microcmm emulate [--backed-by-sim] [--faults SPEC]``: the device emulators.

Starts the three device emulators (Zaber chain, three optoNCDT 1302 sensors, the
TP8 probe line) and prints the URLs to pass to ``hw`` and ``measure``; runs until
interrupted (or ``--duration``). With ``--backed-by-sim`` they share the simulated
machine: stage moves drive the model, the lasers stream its leg lengths, the probe
line follows its touch.
"""
from __future__ import annotations

import json
import math
import sys
import time

from diagrams.cli.common import TermAsInterrupt, add_scenario_args, scenario_from_args


def register(sub) -> None:
    p = sub.add_parser("emulate", help="start the device emulators and print their URLs",
                       description="Starts the Zaber chain, three optoNCDT 1302 and the TP8 probe-line emulators "
                       "(pseudo-terminals, or loopback sockets with --transport tcp; the probe line is an RFC 2217 "
                       "server on 127.0.0.1) and prints the URLs to pass on. Runs until interrupted.")
    p.add_argument("--backed-by-sim", action="store_true",
                   help="run the simulated machine behind the emulators (stage moves drive the model, the lasers "
                   "stream its leg lengths, the probe line follows its touch)")
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="inject faults, e.g. 'zaber:drop=0.01;zaber2:mute_at=30;laser1:no_target;probe:spurious_at=2' "
                   "(see hw_interface/emulation.py)")
    p.add_argument("--transport", choices=("pty", "tcp"), default="pty", help="Zaber and laser transport (default pty)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: run "
                   "until interrupted)")
    p.add_argument("--homed", action="store_true",
                   help="start the stages homed (as after a homing earlier in this power cycle); default: as a "
                   "real T-LSR300A powers up, not homed and reporting the maximum range")
    p.add_argument("--json", action="store_true", help="print the URLs as one JSON line")
    add_scenario_args(p)
    p.set_defaults(func=run_emulate)


def run_emulate(args) -> int:
    from hw_interface.emulation import parse_faults
    from hw_interface.sim_backends import start_emulators

    scenario = scenario_from_args(args)
    parse_faults(args.faults)  # a bad spec is a ValueError (exit 2) before anything starts
    emu = start_emulators(scenario, backed_by_sim=args.backed_by_sim, faults=args.faults,
                          transport=args.transport, homed=args.homed)
    try:
        guard = TermAsInterrupt().__enter__()
        u = emu.urls
        if args.json:
            print(json.dumps({"urls": u, "backed_by_sim": bool(args.backed_by_sim), "faults": args.faults or ""}),
                  flush=True)
        else:
            print(f"emulators running ({'backed by the simulated machine' if args.backed_by_sim else 'ideal backends'}"
                  f"{', faults ' + args.faults if args.faults else ''}; stages "
                  f"{'homed' if args.homed else 'as powered up: not homed'}):")
            print(f"  motors   {u['motors']}   (Zaber Binary, 9600 8N1, devices 1-3 = stages a, b, c)")
            for k in ("laser_a", "laser_b", "laser_c"):
                print(f"  {k}  {u[k]}   (optoNCDT 1302, 750 Hz)")
            print(f"  probe    {u['probe']}   (RFC 2217: RTS -> relay -> CTS)")
            print("pass on:")
            print(f"  --motors {u['motors']} --lasers {u['laser_a']} {u['laser_b']} {u['laser_c']} "
                  f"--probe {u['probe']}", flush=True)
            print("Ctrl-C stops the emulators.", file=sys.stderr, flush=True)
        t_end = time.monotonic() + args.duration if args.duration is not None else math.inf
        while time.monotonic() < t_end:
            time.sleep(min(0.2, max(0.0, t_end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        guard.__exit__()
    if not args.json:
        print("emulators stopped", file=sys.stderr)
    return 0
