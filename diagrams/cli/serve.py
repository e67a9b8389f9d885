"""``microcmm serve [--scenario FILE] [--host 127.0.0.1] [--port 1294] [--realtime | --as-fast-as-possible]``.

An I++ DME 1.4 server on TCP: CMM software drives the simulated machine (the
measurement executor of the job diagram) with ``TTTTT Command(args)`` lines.
One session at a time; loopback by default. Units on the wire: mm and degrees;
the I++ machine coordinate system is the machine frame shifted to the work
envelope's centre (``diagrams/ippdme/README.md``). Ctrl-C (or SIGTERM) stops the
server, a motion in progress and the simulation. Exit codes: 0 stopped, 2 bad input.
"""
from __future__ import annotations

import sys
import time

from diagrams.cli.common import TermAsInterrupt, UserError, add_scenario_args, int_arg


def register(sub) -> None:
    p = sub.add_parser("serve", help="I++ DME 1.4 server: drive the simulated machine from CMM software over TCP",
                       description="Runs the simulated machine behind an I++ DME 1.4 TCP server (one session at a "
                       "time). Commands: StartSession, Home, GoTo, PtMeas, Get, GetProp/SetProp (Tool.GoToPar, "
                       "Tool.PtMeasPar), OnMoveReportE, AbortE, ClearAllErrors, tools, coordinate systems; scanning, "
                       "rotary tables and articulated heads answer 'Unsupported command'.")
    add_scenario_args(p)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1, loopback only; 0.0.0.0 exposes the machine)")
    p.add_argument("--port", type=int_arg(0, 65535), default=1294, help="TCP port (default 1294; 0 = any free port)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_true", default=True,
                      help="simulate at real-time rate (default)")
    pace.add_argument("--as-fast-as-possible", dest="realtime", action="store_false",
                      help="simulate as fast as possible while the machine has something to do")
    p.add_argument("--plant", choices=("multibody", "kinematic"), default=None,
                   help="machine model behind the station ports (default: the scenario's)")
    p.add_argument("--ideal", action="store_true", help="zero every error source (components.ideal=true)")
    p.add_argument("--out", default=None, help="directory for points.csv / positioning.csv (default: none)")
    p.add_argument("--quiet", action="store_true", help="no connection log lines")
    p.set_defaults(func=run)


def run(args) -> int:
    from diagrams.ippdme.server import DmeServer
    from diagrams.live_machine import SimMachine
    from diagrams.scenario import load_scenario

    overrides = list(args.overrides) + (["components.ideal=true"] if args.ideal else [])
    scenario = load_scenario(args.scenario, overrides=overrides)
    out = None
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)

    def log(msg):
        if not args.quiet:
            print(f"microcmm serve: {msg}", file=sys.stderr, flush=True)

    machine = SimMachine(scenario, plant=args.plant, realtime=args.realtime, out_dir=out)
    machine.start()
    try:
        try:
            server = DmeServer(machine, host=args.host, port=args.port, log=log)
        except OSError as e:
            raise UserError(f"cannot listen on {args.host}:{args.port}: {e}") from None
        server.start()
        host, port = server.address[:2]
        c = machine.machine.envelope_centre
        print(f"I++ DME 1.4 server on {host}:{port} ({scenario.machine}, "
              f"{'real time' if args.realtime else 'as fast as possible'}); MachineCsy origin = envelope centre "
              f"({c[0] * 1e3:.4f}, {c[1] * 1e3:.4f}, {c[2] * 1e3:.4f}) mm of the machine frame; Ctrl-C stops",
              flush=True)
        try:
            with TermAsInterrupt():
                while machine.alive:
                    time.sleep(0.2)
        except KeyboardInterrupt:
            log("stopping")
        finally:
            server.stop()
    finally:
        machine.stop()
    return 0
