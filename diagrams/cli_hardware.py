"""``microcmm emulate``, ``microcmm hw`` and ``microcmm measure``: the machine side.

* ``emulate [--backed-by-sim] [--faults SPEC]``: starts the three device emulators
  (Zaber chain, three optoNCDT 1302 sensors, the TP8 probe line) and prints the
  URLs to pass to ``hw`` and ``measure``; runs until interrupted (or ``--duration``).
  With ``--backed-by-sim`` they share the simulated machine: stage moves drive the
  model, the lasers stream its leg lengths, the probe line follows its touch.
* ``hw --motors URL --lasers URL URL URL --probe URL status|home|move|read``:
  jog and inspect a machine (the manual controls of the thesis's UI), in millimetres.
  Only the devices an action needs must be given.
* ``measure --hardware --motors URL --lasers URL URL URL --probe URL --out DIR``:
  the job of ``microcmm simulate`` on the machine, in real time (``--resume``
  continues from the points already in DIR/points.csv; ``--emulate`` runs it
  against in-process emulators backed by the simulation).

Pyserial URLs: a device (``/dev/ttyUSB0``), a pseudo-terminal (``/dev/pts/N``),
``socket://127.0.0.1:PORT`` or ``rfc2217://127.0.0.1:PORT``. Millimetres at
this interface, SI inside. Exit codes: 0 ok, 1 the job faulted or a device
failed (the reason is printed), 2 invalid input.
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

LEGS = "abc"


class _TermAsInterrupt:
    """SIGTERM (and SIGINT, also where a shell started us with it ignored) ends the run like Ctrl-C:
    the job stops the stages and writes its report; the emulators close their ports."""

    def __enter__(self):
        import signal

        self._old = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._raise)
            except (ValueError, OSError):  # not the main thread
                pass
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    def __exit__(self, *exc):
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)


def _add_device_args(p, required: bool = False) -> None:
    p.add_argument("--motors", metavar="URL", default=None, help="Zaber chain (devices 1, 2, 3 = stages a, b, c)")
    p.add_argument("--lasers", metavar="URL", nargs=3, default=None, help="optoNCDT sensors of legs a, b, c")
    p.add_argument("--probe", metavar="URL", default=None, help="TP8 probe-interface relay line (modem lines)")


def _add_scenario_args(p) -> None:
    p.add_argument("--scenario", default=None, help="scenario YAML file (default: the built-in default scenario)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario field, e.g. --set job.n_points=5 (repeatable)")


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
                   "(see hw_interface/emulators.py)")
    p.add_argument("--transport", choices=("pty", "tcp"), default="pty", help="Zaber and laser transport (default pty)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: run "
                   "until interrupted)")
    p.add_argument("--json", action="store_true", help="print the URLs as one JSON line")
    _add_scenario_args(p)
    p.set_defaults(func=run_emulate)

    p = sub.add_parser("hw", help="jog and inspect a machine (status, home, move, read), in mm",
                       description="Manual controls of the machine. Stage heights z are pivot heights in the "
                       "machine frame [mm] (z = z_min + the stage's position from home). Give the devices before "
                       "the action: microcmm hw --motors URL --lasers URL URL URL --probe URL status")
    _add_device_args(p)
    _add_scenario_args(p)
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    acts.required = True
    a = acts.add_parser("status", help="stage positions and states, laser readings, probe state, tip")
    a.set_defaults(hw_action=_hw_status)
    a = acts.add_parser("home", help="home stages (to z_min)")
    a.add_argument("--stage", choices=("a", "b", "c", "all"), default="all")
    a.set_defaults(hw_action=_hw_home)
    a = acts.add_parser("move", help="move stages: --to / --by (one stage or all), --z (three heights) "
                        "or --tip (the probe tip, by inverse kinematics)")
    a.add_argument("--stage", choices=("a", "b", "c", "all"), default="all")
    g = a.add_mutually_exclusive_group(required=True)
    g.add_argument("--to", type=float, metavar="MM", help="absolute pivot height z [mm]")
    g.add_argument("--by", type=float, metavar="MM", help="relative move [mm] (jog)")
    g.add_argument("--z", type=float, nargs=3, metavar=("ZA", "ZB", "ZC"), help="three pivot heights [mm]")
    g.add_argument("--tip", type=float, nargs=3, metavar=("X", "Y", "Z"), help="probe tip (ball centre) [mm]")
    a.add_argument("--speed", type=float, default=None, metavar="MM_S", help="set the stages' speed first [mm/s]")
    a.set_defaults(hw_action=_hw_move)
    a = acts.add_parser("read", help="average laser readings; legs and the tip they give")
    a.add_argument("--samples", type=int, default=75, help="samples to average at 750 Hz (default 75 = 0.1 s)")
    a.set_defaults(hw_action=_hw_read)
    p.set_defaults(func=run_hw)

    p = sub.add_parser("measure", help="run the measurement job on the machine (--hardware), in real time",
                       description="The job of 'microcmm simulate' (IK planner, estimator, controller, point "
                       "logger) with the hardware station, at real-time rate. points.csv is appended as points "
                       "are taken; on a fault the stages are stopped and the cause is named; --resume continues "
                       "from the points already on disk.")
    p.add_argument("--hardware", action="store_true", help="required: run on the machine (or its emulators)")
    _add_device_args(p)
    _add_scenario_args(p)
    p.add_argument("--out", default="out/measure", help="output directory (default out/measure)")
    p.add_argument("--resume", action="store_true", help="keep the points in OUT/points.csv and measure the rest")
    p.add_argument("--emulate", action="store_true",
                   help="start emulators backed by the simulation in this process and measure through them")
    p.add_argument("--faults", default=None, metavar="SPEC", help="with --emulate: faults to inject")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run_measure)


# --------------------------------------------------------------------------
# emulate
# --------------------------------------------------------------------------
def _scenario(args):
    from diagrams.scenario import load_scenario

    return load_scenario(args.scenario, overrides=list(args.overrides))


def run_emulate(args) -> int:
    from hw_interface.emulators import parse_faults
    from hw_interface.sim_backends import start_emulators

    scenario = _scenario(args)
    parse_faults(args.faults)  # a bad spec is a ValueError (exit 2) before anything starts
    emu = start_emulators(scenario, backed_by_sim=args.backed_by_sim, faults=args.faults,
                          transport=args.transport, register=False)
    try:
        guard = _TermAsInterrupt().__enter__()
        u = emu.urls
        if args.json:
            print(json.dumps({"urls": u, "backed_by_sim": bool(args.backed_by_sim), "faults": args.faults or ""}),
                  flush=True)
        else:
            print(f"emulators running ({'backed by the simulated machine' if args.backed_by_sim else 'ideal backends'}"
                  f"{', faults ' + args.faults if args.faults else ''}):")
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


# --------------------------------------------------------------------------
# hw
# --------------------------------------------------------------------------
class _Devices:
    """The drivers an action needs, opened with a timeout and closed at the end."""

    def __init__(self, args, machine, need=()):
        from diagrams.cli import UserError

        self.args, self.machine = args, machine
        for name in need:
            if getattr(args, name) is None:
                raise UserError(f"hw {args.action} needs --{name}")
        self.chain = self.lasers = self.probe = None

    def open(self):
        from hw_interface.optoncdt import LaserArray, LaserConfig, LaserConversion
        from hw_interface.probe_line import ProbeLine
        from hw_interface.zaber_binary import ZaberChain, ZaberChainConfig

        a, m = self.args, self.machine
        if a.motors:
            self.chain = ZaberChain(a.motors, (1, 2, 3), ZaberChainConfig(travel_m=m.stage.z_max - m.stage.z_min))
            self.chain.open(a.timeout)
        if a.lasers:
            conv = LaserConversion(measuring_range_m=float(m.laser.measuring_range))
            self.lasers = LaserArray(a.lasers, LaserConfig(conversion=conv))
            self.lasers.open(a.timeout)
        if a.probe:
            self.probe = ProbeLine(a.probe)
            self.probe.open(a.timeout)
        return self

    def close(self):
        for d in (self.probe, self.lasers, self.chain):
            if d is not None:
                d.close()

    def heights(self) -> np.ndarray:
        """Stage heights z (machine frame) [m], queried now."""
        return np.array([self.machine.stage.z_min + self.chain.position(d, timeout=1.0) for d in (1, 2, 3)])


def run_hw(args) -> int:
    from analysis.machine import load_machine
    from hw_interface.optoncdt import LaserError
    from hw_interface.probe_line import ProbeLineError
    from hw_interface.zaber_binary import ZaberError

    scenario = _scenario(args)
    machine = load_machine(scenario.machine)
    for k, v in (("motors", "motors"), ("probe", "probe")):
        if getattr(args, k) is None and scenario.hardware.get(v):
            setattr(args, k, scenario.hardware[v])
    if args.lasers is None and all(scenario.hardware.get(k) for k in ("laser_a", "laser_b", "laser_c")):
        args.lasers = [scenario.hardware[k] for k in ("laser_a", "laser_b", "laser_c")]
    try:
        return int(args.hw_action(args, machine) or 0)
    except (ZaberError, LaserError, ProbeLineError) as e:
        print(f"microcmm hw {args.action}: device error: {e}", file=sys.stderr)
        return 1


def _stages_arg(stage: str):
    return (1, 2, 3) if stage == "all" else ("abc".index(stage) + 1,)


def _print_stages(dev, machine):
    from hw_interface.zaber_binary import ZaberStatus

    st = machine.stage
    snap = dev.chain.latest()
    print(f"stages ({dev.args.motors}):")
    z = []
    for i, d in enumerate((1, 2, 3)):
        pos = dev.chain.position(d, timeout=1.0)
        code = dev.chain.status(d, timeout=1.0)
        name = ZaberStatus(code).name.lower() if code in ZaberStatus._value2member_map_ else str(code)
        s = snap.stages[i]
        z.append(st.z_min + pos)
        print(f"  {LEGS[i]} (device {d}, id {dev.chain.device_id(d)}): z {1e3 * (st.z_min + pos):9.4f} mm  "
              f"(from home {1e3 * pos:8.4f} mm)  {name}  homed {'yes' if s.homed else 'no'}  "
              f"speed {1e3 * dev.chain.speed(d):.3f} mm/s  accel {1e3 * dev.chain.acceleration(d):.1f} mm/s^2")
    return np.array(z)


def _print_tip(machine, z):
    from analysis import kinematics as K

    fk = K.forward(machine, np.asarray(z)[None])
    if fk.converged[0]:
        t = fk.tip[0] * 1e3
        print(f"tip from the stage heights (forward kinematics): ({t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}) mm; "
              f"legs {np.round(fk.legs[0] * 1e3, 4).tolist()} mm")
    else:
        print("tip: no assembly of the tetrahedron at these stage heights")


def _read_lasers(dev, n: int):
    """Mean of n fresh samples per channel (valid ones) [m], and the latest samples."""
    sensors = dev.lasers.sensors
    t_end = time.monotonic() + n / 750.0 + 1.0
    c0 = [s.latest().count for s in sensors]
    while time.monotonic() < t_end and min(s.latest().count - c for s, c in zip(sensors, c0)) < n:
        time.sleep(0.005)
    means, latest = [], []
    for s in sensors:
        _, v = s.recent(n)
        conv = s.config.conversion
        d = conv.to_distance_m(v)
        means.append(float(np.nanmean(d)) if np.any(np.isfinite(d)) else math.nan)
        latest.append(s.latest())
    return np.array(means), latest


def _print_lasers(dev, machine, n: int, z=None):
    r, latest = _read_lasers(dev, n)
    print(f"lasers (mean of {n} samples; r from the start of the measuring range, leg l = r + d):")
    for i, s in enumerate(latest):
        state = "ok" if s.valid else (f"error {s.error_code} ({s.error_name})" if s.error_code else
                                      ("stale" if s.stale else "no data"))
        print(f"  {LEGS[i]} ({s.port}): r {1e3 * r[i]:9.4f} mm  l {1e3 * (r[i] + machine.d[i]):9.4f} mm  "
              f"{state}  {s.count} samples")
    if z is not None and np.all(np.isfinite(r)):
        from analysis import estimators as E

        est = E.estimate(machine, "trilateration", np.asarray(z)[None], r[None])
        t = est.tip[0] * 1e3
        print(f"tip from the stage heights and the lasers (trilateration): ({t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}) mm")
    return r


def _hw_status(args, machine) -> int:
    from diagrams.cli import UserError

    if not (args.motors or args.lasers or args.probe):
        raise UserError("hw status needs at least one of --motors, --lasers, --probe")
    dev = _Devices(args, machine).open()
    try:
        z = None
        if dev.chain is not None:
            z = _print_stages(dev, machine)
            _print_tip(machine, z)
        if dev.lasers is not None:
            _print_lasers(dev, machine, 75, z)
        if dev.probe is not None:
            s = dev.probe.latest()
            print(f"probe ({args.probe}): {'TRIGGERED' if s.triggered else 'seated'} "
                  f"({s.trigger_count} triggers since open)")
    finally:
        dev.close()
    return 0


def _hw_home(args, machine) -> int:
    dev = _Devices(args, machine, need=("motors",)).open()
    try:
        devs = _stages_arg(args.stage)
        print(f"homing stage(s) {', '.join(LEGS[d - 1] for d in devs)} ...", flush=True)
        pos = dev.chain.home(devs)
        for d, p in zip(devs, pos):
            print(f"  {LEGS[d - 1]}: home, z {1e3 * (machine.stage.z_min + p):.4f} mm")
    finally:
        dev.close()
    return 0


def _hw_move(args, machine) -> int:
    from analysis import kinematics as K
    from diagrams.cli import UserError

    st = machine.stage
    dev = _Devices(args, machine, need=("motors",)).open()
    try:
        z_now = dev.heights()
        devs = _stages_arg(args.stage)
        target = z_now.copy()
        if args.z is not None:
            target = np.asarray(args.z, float) * 1e-3
            devs = (1, 2, 3)
        elif args.tip is not None:
            ik = K.inverse(machine, (np.asarray(args.tip, float) * 1e-3)[None])
            target = ik.z[0]
            if not np.all(np.isfinite(target)):
                raise UserError(f"tip {args.tip} mm is not reachable (inverse kinematics has no solution)")
            devs = (1, 2, 3)
        else:
            for d in devs:
                target[d - 1] = args.to * 1e-3 if args.to is not None else z_now[d - 1] + args.by * 1e-3
        for d in devs:
            if not st.z_min - 1e-12 <= target[d - 1] <= st.z_max + 1e-12:
                raise UserError(f"stage {LEGS[d - 1]}: z {target[d - 1] * 1e3:.4f} mm is outside the travel "
                                f"[{st.z_min * 1e3:.1f}, {st.z_max * 1e3:.1f}] mm")
        if args.speed is not None:
            if not 0 < args.speed * 1e-3 <= st.max_speed:
                raise UserError(f"--speed {args.speed} mm/s must be in (0, {st.max_speed * 1e3:g}] mm/s")
            dev.chain.set_speed(devs, args.speed * 1e-3)
        print("moving " + ", ".join(f"{LEGS[d - 1]} {z_now[d - 1] * 1e3:.4f} -> {target[d - 1] * 1e3:.4f} mm"
                                    for d in devs) + " ...", flush=True)
        final = dev.chain.move_absolute_many({d: target[d - 1] - st.z_min for d in devs})
        for d, p in zip(devs, final):
            print(f"  {LEGS[d - 1]}: z {1e3 * (st.z_min + p):.4f} mm")
        _print_tip(machine, dev.heights())
    finally:
        dev.close()
    return 0


def _hw_read(args, machine) -> int:
    from diagrams.cli import UserError

    if not 1 <= args.samples <= 1500:
        raise UserError(f"--samples {args.samples} must be in 1..1500 (2 s at 750 Hz)")
    dev = _Devices(args, machine, need=("lasers",)).open()
    try:
        z = dev.heights() if dev.chain is not None else None
        if z is not None:
            print("stage heights: " + ", ".join(f"{LEGS[i]} {z[i] * 1e3:.4f}" for i in range(3)) + " mm")
        _print_lasers(dev, machine, args.samples, z)
    finally:
        dev.close()
    return 0


# --------------------------------------------------------------------------
# measure
# --------------------------------------------------------------------------
def _urls_from_args(args) -> dict:
    urls = {}
    if args.motors:
        urls["motors"] = args.motors
    if args.lasers:
        urls.update(zip(("laser_a", "laser_b", "laser_c"), args.lasers))
    if args.probe:
        urls["probe"] = args.probe
    return urls


def run_measure(args) -> int:
    from diagrams.cli import UserError
    from diagrams.hardware_station import hardware_urls, run_hardware_job

    if not args.hardware:
        raise UserError("measure runs the job on the machine: give --hardware (for a simulation use "
                        "'microcmm simulate')")
    scenario = _scenario(args)
    scenario.job.validate()
    urls = _urls_from_args(args)
    emu = None
    if args.emulate:
        from hw_interface.sim_backends import start_emulators

        if urls:
            raise UserError("--emulate starts its own emulators: do not give --motors/--lasers/--probe")
        emu = start_emulators(scenario, backed_by_sim=True, faults=args.faults)
        urls = dict(emu.urls)
    elif args.faults:
        raise UserError("--faults needs --emulate (or pass it to 'microcmm emulate')")
    try:
        hardware_urls(scenario, urls)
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
        with _TermAsInterrupt():
            res = run_hardware_job(scenario, args.out, urls=urls, resume=args.resume, progress=progress,
                                   open_timeout=args.timeout)
    finally:
        if emu is not None:
            emu.stop()
    print((res.out_dir / "report.txt").read_text(), end="")
    print(f"results in {res.out_dir} (total {time.perf_counter() - t0:.1f} s)")
    if not res.ok:
        print(f"microcmm measure: {res.fault}", file=sys.stderr)
    return 0 if res.ok else 1
