"""``microcmm serve [--scenario FILE] [--hardware [--emulate | --motors URL --lasers URL URL URL --probe URL]]
[--host 127.0.0.1] [--port 1294] [--realtime | --as-fast-as-possible] [--selftest [DIR]]``.

An I++ DME 1.4 server on TCP: CMM software drives the simulated machine (the
measurement executor of the job diagram) with ``TTTTT Command(args)`` lines.
One session at a time; loopback by default. Units on the wire: mm and degrees;
the I++ machine coordinate system is the machine frame shifted to the work
envelope's centre (``diagrams/ippdme/README.md``). Ctrl-C (or SIGTERM) stops the
server, a motion in progress and the simulation. Exit codes: 0 stopped, 2 bad input.

``--hardware``: the same server on the hardware station (the devices at the URLs, or
``scenario.hardware``), always in real time; with ``--emulate`` it first starts
emulators backed by the simulation in this process (as ``microcmm run --hardware
--emulate``) and measures through them. ``--selftest``: replay the NIST test-suite
sessions (``tests/data/nist_ippdme/``, or DIR) against an in-process server on the twin,
print a table; exit code 0 when every session matches its transcript, 1 otherwise.
"""
from __future__ import annotations

import sys
import time

from diagrams.cli.common import TermAsInterrupt, UserError, add_device_args, add_scenario_args, int_arg, \
    urls_from_args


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
    p.add_argument("--hardware", action="store_true",
                   help="serve the machine (the hardware station, real time): give the devices, or --emulate")
    add_device_args(p)
    p.add_argument("--emulate", action="store_true",
                   help="with --hardware: start emulators backed by the simulation (the scenario's workpieces) in "
                   "this process and serve the hardware station through them")
    p.add_argument("--home", action="store_true",
                   help="with --hardware: home unhomed stages before serving, in the order that is safe from the "
                   "most poses the lasers allow, watching the probe (as measure --home); with --emulate the "
                   "emulators then power up unhomed, as real stages do")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    p.add_argument("--selftest", nargs="?", const="", default=None, metavar="DIR",
                   help="replay the NIST I++ DME test-suite sessions (tests/data/nist_ippdme/, or DIR) against an "
                   "in-process server on the twin, print the table, exit 1 on a difference")
    p.add_argument("--quiet", action="store_true", help="no connection log lines")
    p.set_defaults(func=run)


def _selftest(args) -> int:
    from pathlib import Path

    from diagrams.ippdme.replay import NIST_DIR, selftest

    d = Path(args.selftest) if args.selftest else NIST_DIR
    if not d.is_dir():
        raise UserError(f"--selftest {args.selftest!r}: not a directory (the NIST .prg/.res files)")
    if not list(d.glob("*.res")):
        raise UserError(f"--selftest {str(d)!r}: no .res transcripts there")
    try:
        return selftest(d, out=lambda line: print(line, flush=True))
    except FileNotFoundError as e:
        raise UserError(str(e)) from None


def run(args) -> int:
    from diagrams.live_machine import SimMachine
    from diagrams.scenario import load_scenario

    if args.selftest is not None:
        return _selftest(args)
    urls = urls_from_args(args)
    if (urls or args.emulate or args.home) and not args.hardware:
        raise UserError("--motors/--lasers/--probe/--emulate/--home need --hardware")
    if args.hardware and args.emulate and urls:
        raise UserError("--emulate starts its own emulators: do not give --motors/--lasers/--probe")
    if args.hardware and not args.realtime:
        raise UserError("--as-fast-as-possible: the machine (--hardware) runs in real time only")
    if args.hardware and args.plant:
        raise UserError(f"--plant {args.plant}: with --hardware the machine is the plant")
    if not 0 < args.timeout < 600:
        raise UserError(f"--timeout {args.timeout}: must be in (0, 600) s")
    overrides = list(args.overrides) + (["components.ideal=true"] if args.ideal else [])
    scenario = load_scenario(args.scenario, overrides=overrides)
    if args.hardware and not args.emulate:
        from diagrams.hardware_station import hardware_urls

        try:
            hardware_urls(scenario, urls)
        except ValueError as e:
            raise UserError(str(e)) from None
    out = None
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)

    def log(msg):
        if not args.quiet:
            print(f"microcmm serve: {msg}", file=sys.stderr, flush=True)

    emu = None
    if args.hardware and args.emulate:
        from hw_interface.sim_backends import start_emulators

        # Without --home: stages homed earlier in this power cycle (SimMachine's pre-flight refuses
        # unhomed stages; the I++ Home() is the executor's park move, not the stages' reference homing).
        # With --home: powered up unhomed, as real stages are, and homed by the pre-flight.
        emu = start_emulators(scenario, backed_by_sim=True, homed=not args.home)
        urls = dict(emu.urls)
        log("emulators (backed by the simulation): " + ", ".join(f"{k} {v}" for k, v in urls.items()))
    try:
        if args.hardware:
            machine = SimMachine(scenario, realtime=True, out_dir=out, hardware=True, urls=urls,
                                 truth=emu.truth if emu is not None else None, open_timeout=args.timeout,
                                 home=args.home)
        else:
            machine = SimMachine(scenario, plant=args.plant, realtime=args.realtime, out_dir=out)
        try:
            machine.start()
        except RuntimeError as e:
            machine.stop()
            print(f"microcmm serve: {e}", file=sys.stderr)
            return 1
        try:
            return _serve(args, scenario, machine, log)
        finally:
            machine.stop()
    finally:
        if emu is not None:
            emu.stop()


def _is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or localhost."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _serve(args, scenario, machine, log) -> int:
    from diagrams.ippdme.server import DmeServer

    if not _is_loopback(args.host):
        print(f"microcmm serve: WARNING: listening on {args.host}, not loopback: any host that reaches this port "
              "can move the machine", file=sys.stderr, flush=True)
    try:
        server = DmeServer(machine, host=args.host, port=args.port, log=log)
    except OSError as e:
        raise UserError(f"cannot listen on {args.host}:{args.port}: {e}") from None
    server.start()
    host, port = server.address[:2]
    c = machine.machine.envelope_centre
    where = ("the machine (hardware station" + (", emulated" if args.emulate else "") + ")") if args.hardware \
        else "the simulated machine"
    print(f"I++ DME 1.4 server on {host}:{port} for {where} ({scenario.machine}, "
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
    return 0
