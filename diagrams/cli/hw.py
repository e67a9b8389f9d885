"""``microcmm hw --motors URL --lasers URL URL URL --probe URL status|home|move|read``.

Jog and inspect a machine (the manual controls of the thesis's UI), in
millimetres. Only the devices an action needs must be given. Pyserial URLs: a
device (``/dev/ttyUSB0``), a pseudo-terminal (``/dev/pts/N``),
``socket://127.0.0.1:PORT`` or ``rfc2217://127.0.0.1:PORT``. Exit codes: 0 ok,
1 a device failed or the probe triggered during a motion (the reason is printed), 2 invalid
input or a refused move.

``move --tip`` and ``move --z`` (and ``--to`` / ``--by`` of all three stages) are a GoTo of the
command executor, ``move --park`` its Home (the park pose) (``systems/executor.py``) on the hardware station (``diagrams.live_machine.SimMachine``,
as ``serve --hardware`` / ``panel --hardware`` run it): the job's pre-flight (homed stages, laser
readings consistent with the stages) and the job's checks (a transit path that keeps the stylus
min(approach, retract)/2 from every workpiece, reachable all along, a trigger stops every stage and
fails the move); it needs ``--motors``, ``--lasers`` and ``--probe``. A move of one stage
(``--stage a|b|c --to/--by``, the jog that has no tip target) goes to that stage directly, after the
same margin and reachability checks along its straight motion, watched by the probe
(``hw_interface.preflight.watched_motion``). Every move refuses to start while the probe is
triggered. ``home`` (to the home sensors, not the executor's park pose) of all three stages with
``--lasers`` homes in the order ``hw_interface.preflight`` finds safest and prints what it checked
(the functions the job's ``measure --home`` uses).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from diagrams.cli.common import (LEGS, UserError, add_device_args, add_link_args, add_scenario_args,
                                  float_arg, int_arg, link_args_into, scenario_from_args, timeout_arg)


def register(sub) -> None:
    p = sub.add_parser("hw", help="jog and inspect a machine (status, home, move, read), in mm",
                       description="Manual controls of the machine. Stage heights z are pivot heights in the "
                       "machine frame [mm] (z = z_min + the stage's position from home). Give the devices before "
                       "the action: microcmm hw --motors URL --lasers URL URL URL --probe URL status")
    add_device_args(p)
    add_scenario_args(p)
    p.add_argument("--timeout", type=timeout_arg(), default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    add_link_args(p)
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    acts.required = True
    a = acts.add_parser("status", help="stage positions and states, laser readings, probe state, tip")
    a.set_defaults(hw_action=_hw_status)
    a = acts.add_parser("home", help="home stages (to z_min)")
    a.add_argument("--stage", choices=("a", "b", "c", "all"), default="all")
    a.set_defaults(hw_action=_hw_home)
    a = acts.add_parser("move", help="move stages: --tip, --z, --park or --to / --by of all stages: a GoTo / Home "
                        "of the command executor (the job's checks; needs --motors, --lasers, --probe); --to / --by "
                        "of one stage: that stage directly, after the same margin and limits along its motion; "
                        "a trigger stops the move, a triggered probe refuses it")
    a.add_argument("--stage", choices=("a", "b", "c", "all"), default="all")
    g = a.add_mutually_exclusive_group(required=True)
    g.add_argument("--to", type=float_arg(), metavar="MM", help="absolute pivot height z [mm]")
    g.add_argument("--by", type=float_arg(), metavar="MM", help="relative move [mm] (jog)")
    g.add_argument("--z", type=float_arg(), nargs=3, metavar=("ZA", "ZB", "ZC"), help="three pivot heights [mm]")
    g.add_argument("--tip", type=float_arg(), nargs=3, metavar=("X", "Y", "Z"), help="probe tip (ball centre) [mm]")
    g.add_argument("--park", action="store_true",
                   help="the executor's Home: the park pose (the machine's reference heights), by a safe transit")
    a.add_argument("--speed", type=float_arg(0.0, lo_open=True, unit="mm/s"), default=None, metavar="MM_S", help="set the stages' speed first [mm/s]")
    a.add_argument("--unwatched", action="store_true",
                   help="move without --probe (no stop on a trigger: only with the stylus removed)")
    a.set_defaults(hw_action=_hw_move)
    a = acts.add_parser("read", help="average laser readings; legs and the tip they give")
    a.add_argument("--samples", type=int_arg(1, 10**6), default=75, help="samples to average at 750 Hz (default 75 = 0.1 s)")
    a.set_defaults(hw_action=_hw_read)
    p.set_defaults(func=run_hw)


class _Devices:
    """The drivers an action needs, opened with a timeout and closed at the end."""

    def __init__(self, args, machine, need=(), motors=None):
        self.args, self.machine = args, machine
        self.motors = motors  # the scenario's devices.motors (Zaber reply timeout, retries)
        for name in need:
            if getattr(args, name) is None:
                raise UserError(f"hw {args.action} needs --{name}")
        self.chain = self.lasers = self.probe = None

    def open(self):
        from hw_interface.optoncdt.driver import LaserArray, LaserConfig
        from hw_interface.optoncdt.protocol import LaserConversion
        from hw_interface.probe_line.driver import ProbeLine
        from hw_interface.zaber.driver import ZaberChain, ZaberChainConfig

        a, m = self.args, self.machine
        if a.motors:
            mm = self.motors
            link = {} if mm is None else dict(reply_timeout_s=float(mm.reply_timeout), retries=int(mm.retries))
            self.chain = ZaberChain(a.motors, (1, 2, 3), ZaberChainConfig(travel_m=m.stage.z_max - m.stage.z_min,
                                                                          **link))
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
    from hw_interface.optoncdt.driver import LaserError
    from hw_interface.probe_line.driver import ProbeLineError
    from hw_interface.zaber.protocol import ZaberError

    scenario = link_args_into(scenario_from_args(args), args)
    machine = load_machine(scenario.machine)
    for k, v in (("motors", "motors"), ("probe", "probe")):
        if getattr(args, k) is None and scenario.hardware.get(v):
            setattr(args, k, scenario.hardware[v])
    if args.lasers is None and all(scenario.hardware.get(k) for k in ("laser_a", "laser_b", "laser_c")):
        args.lasers = [scenario.hardware[k] for k in ("laser_a", "laser_b", "laser_c")]
    try:
        return int(args.hw_action(args, machine, scenario) or 0)
    except (ZaberError, LaserError, ProbeLineError) as e:
        print(f"microcmm hw {args.action}: device error: {e}", file=sys.stderr)
        return 1


def _stages_arg(stage: str):
    return (1, 2, 3) if stage == "all" else ("abc".index(stage) + 1,)


def _print_stages(dev, machine):
    from hw_interface.zaber.protocol import ZaberStatus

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


def _hw_status(args, machine, scenario=None) -> int:
    if not (args.motors or args.lasers or args.probe):
        raise UserError("hw status needs at least one of --motors, --lasers, --probe")
    dev = _Devices(args, machine, motors=scenario.devices.motors).open()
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


def _hw_home(args, machine, scenario=None) -> int:
    """Home stages. All three: in the order ``hw_interface.preflight`` finds safest from the poses
    the lasers allow (given --lasers; it prints what it checked), else a, b, c one at a time;
    with --probe a trigger stops every stage."""
    from hw_interface import preflight as PF

    dev = _Devices(args, machine, need=("motors",), motors=scenario.devices.motors).open()
    try:
        devs = _stages_arg(args.stage)
        if dev.probe is not None and dev.probe.latest().triggered:
            raise UserError("the probe is triggered: free the stylus before homing (nothing moved)")
        if len(devs) == 3 and dev.lasers is not None:
            r, _ = _read_lasers(dev, 75)
            plan = PF.homing_plan_from_lasers(machine, r, tuple(scenario.workpieces) if scenario is not None else ())
            print(f"homing plan: {plan.describe()}; checked:")
            for line in plan.checked:
                print(f"  {line}")
            if not plan.safe:
                raise UserError("no usable homing order (nothing moved)")
        else:
            plan = PF.HomingPlan(tuple((LEGS[d - 1],) for d in devs), False,
                                 ["no check: the pose is unknown without --lasers" if len(devs) == 3 else
                                  "one stage: no order to choose"], 0)
            print(f"homing stage(s) {', '.join(LEGS[d - 1] for d in devs)} one at a time "
                  f"({plan.checked[0]}{'' if dev.probe is not None else '; no --probe: a trigger does not stop it'})")
        try:
            PF.execute_homing(dev.chain, plan, dev.probe, log=lambda line: print(f"  {line}", flush=True))
        except PF.TriggeredDuringMove as e:
            print(f"microcmm hw home: {e}", file=sys.stderr)
            return 1
        for d in devs:
            print(f"  {LEGS[d - 1]}: home, z {1e3 * (machine.stage.z_min + dev.chain.position(d, timeout=1.0)):.4f} mm")
    finally:
        dev.close()
    return 0


def _probe_free(args) -> None:
    """Refuse (UserError) while the probe is triggered: the probe line is opened, read and closed."""
    if args.probe is None:
        return
    from hw_interface.probe_line.driver import ProbeLine

    line = ProbeLine(args.probe)
    line.open(args.timeout)
    try:
        if line.latest().triggered:
            raise UserError("the probe is triggered: free the stylus before moving (nothing moved)")
    finally:
        line.close()


def _hw_move(args, machine, scenario=None) -> int:
    """Move the stages. A target pose (``--tip``, ``--z``, ``--to``/``--by`` of all stages): a GoTo of
    the command executor, with the job's pre-flight and checks. One stage: directly, after the
    executor's margin and reachability along the motion. Nothing moves when a check fails; every
    move refuses to start while the probe is triggered."""
    st = machine.stage
    if args.probe is None and not args.unwatched:
        raise UserError("hw move needs --probe: a trigger during the move stops it (or --unwatched, with the "
                        "stylus removed)")
    if args.speed is not None and not 0 < args.speed * 1e-3 <= st.max_speed:
        raise UserError(f"--speed {args.speed} mm/s must be in (0, {st.max_speed * 1e3:g}] mm/s")
    devs = _stages_arg(args.stage)
    if args.tip is not None or args.z is not None or args.park or len(devs) == 3:
        missing = [n for n in ("motors", "lasers", "probe") if getattr(args, n) is None]
        if missing:
            raise UserError(f"hw move to a tip or to three heights is a GoTo of the command executor (the job's "
                            f"checks): it needs --{', --'.join(missing)}" +
                            (" (--unwatched moves one stage only)" if args.unwatched else ""))
        return _executor_move(args, machine, scenario)
    return _stage_move(args, machine, scenario, devs)


def _executor_move(args, machine, scenario) -> int:
    """``hw move`` as a GoTo of the executor on the hardware station (``SimMachine(hardware=True)``)."""
    from analysis import kinematics as K
    from analysis import workpieces as W
    from diagrams.cli.common import urls_from_args
    from diagrams.live_machine import SimMachine
    from systems import commands as C

    _probe_free(args)
    sm = SimMachine(scenario, hardware=True, urls=urls_from_args(args), open_timeout=args.timeout)
    try:
        try:
            sm.start()
        except RuntimeError as e:
            cause = sm.session.cause if sm.session is not None else None
            if cause is not None and cause.kind == "SetupRefused":
                raise UserError(f"{cause.message}") from None
            print(f"microcmm hw move: device error: {e}", file=sys.stderr)
            return 1
        z_now = np.array(sm.snapshot().z_reported, float)
        if args.park:
            tip = K.forward(machine, np.asarray(machine.reference_heights, float)[None]).tip[0]
        elif args.tip is not None:
            tip = np.asarray(args.tip, float) * 1e-3
        else:
            if args.z is not None:
                target = np.asarray(args.z, float) * 1e-3
            elif args.to is not None:
                target = np.full(3, args.to * 1e-3)
            else:
                target = z_now + args.by * 1e-3
            fk = K.forward(machine, target[None])
            if not fk.converged[0]:
                raise UserError(f"stage heights {np.round(target * 1e3, 4).tolist()} mm: no assembly of the "
                                f"tetrahedron (nothing moved)")
            tip = fk.tip[0]
        here = K.forward(machine, z_now[None]).tip[0]
        if args.speed is not None:
            e = sm.wait(sm.put(C.SetMotionParams(values=(("transit_speed", args.speed * 1e-3),))).id, 10.0)
            if e is None or e.status != C.DONE:
                raise UserError(f"--speed {args.speed} mm/s refused: {e.reason if e else 'no answer'}")
        speed = args.speed * 1e-3 if args.speed is not None else float(scenario.devices.motors.speed or
                                                                        machine.stage.max_speed)
        dist = float(np.linalg.norm(tip - here))
        name = "Home (park pose)" if args.park else "GoTo"
        print(f"{name} ({', '.join(f'{v * 1e3:.4f}' for v in tip)}) mm through the command executor, from "
              f"({', '.join(f'{v * 1e3:.4f}' for v in here)}) mm ...", flush=True)
        cmd = sm.put(C.Home() if args.park else C.GoTo(tip=tuple(float(v) for v in tip)))
        limit = 30.0 + 4.0 * (dist + 0.2) / max(speed, 1e-4)  # a transit round the workpiece is longer
        e = sm.wait(cmd.id, limit)
        if e is None:
            print(f"microcmm hw move: the {name} did not finish within {limit:.0f} s: Stop sent to every stage",
                  file=sys.stderr)
            return 1
        if e.status != C.DONE:
            if "refused before motion" in e.reason:
                wp = W.nearest_workpiece(tuple(scenario.workpieces), tip) if scenario.workpieces else None
                raise UserError(f"{e.reason}" + (f" (nearest workpiece to the target: {wp.name})" if wp else "")
                                + "; nothing moved")
            snap = sm.snapshot()
            print(f"microcmm hw move: {e.reason}" + (f"; {snap.fault}" if snap.fault and snap.fault not in e.reason
                                                     else "") + "; Stop sent to every stage", file=sys.stderr)
            return 1
        z = np.array(sm.snapshot().z_reported, float)
        print("  " + ", ".join(f"{LEGS[i]}: z {z[i] * 1e3:.4f} mm" for i in range(3)))
        _print_tip(machine, z)
    finally:
        sm.stop()
    return 0


def _stage_move(args, machine, scenario, devs) -> int:
    """One stage straight to its target (the jog with no tip meaning): the executor's keep-out margin
    (min(approach, retract)/2) and every limit checked along the motion, the probe watched."""
    from analysis import kinematics as K
    from analysis.transit import move_clearance
    from hw_interface import preflight as PF

    st = machine.stage
    dev = _Devices(args, machine, need=("motors",), motors=scenario.devices.motors).open()
    try:
        unhomed = [LEGS[i] for i, s in enumerate(dev.chain.latest().stages) if not s.homed]
        if unhomed:
            raise UserError(f"stage(s) {', '.join(unhomed)} not homed: their positions mean nothing (a stage reports "
                            f"its maximum range at power-up); home first: microcmm hw ... home (nothing moved)")
        if dev.probe is not None and dev.probe.latest().triggered:
            raise UserError("the probe is triggered: free the stylus before moving (nothing moved)")
        z_now = dev.heights()
        target = z_now.copy()
        for d in devs:
            target[d - 1] = args.to * 1e-3 if args.to is not None else z_now[d - 1] + args.by * 1e-3
        for d in devs:
            if not st.z_min - 1e-12 <= target[d - 1] <= st.z_max + 1e-12:
                raise UserError(f"stage {LEGS[d - 1]}: z {target[d - 1] * 1e3:.4f} mm is outside the travel "
                                f"[{st.z_min * 1e3:.1f}, {st.z_max * 1e3:.1f}] mm")
        # every limit along the straight motion of the stage (the executor checks its transits so)
        path = z_now[None] + np.linspace(0.0, 1.0, 49)[:, None] * (target - z_now)[None]
        pose = K.forward(machine, path)
        reach = K.reachability(machine, pose)
        bad = np.where(~(pose.converged & reach.reachable))[0]
        if len(bad):
            k = int(bad[0])
            raise UserError(f"stage heights {np.round(path[k] * 1e3, 4).tolist()} mm on the way are not a safe "
                            f"pose: {reach.reason[k] if pose.converged[k] else 'no assembly of the tetrahedron'} "
                            f"(nothing moved)")
        workpieces = tuple(scenario.workpieces) if scenario is not None else ()
        job = scenario.job
        margin = 0.5 * min(job.approach_distance, job.retract_distance)  # the executor's keep-out margin
        gap = move_clearance(machine, z_now, target, workpieces, margin=margin)
        if gap < 0.0:
            raise UserError(f"the move would bring the stylus {-gap * 1e3:.3f} mm closer than its keep-out margin "
                            f"({margin * 1e3:.3f} mm) to a workpiece of the scenario "
                            f"({', '.join(w.name for w in workpieces)}): it would drive into a workpiece; nothing "
                            f"moved (approach surfaces with a measurement: microcmm run / measure)")
        if args.speed is not None:
            dev.chain.set_speed(devs, args.speed * 1e-3)
        print("moving " + ", ".join(f"{LEGS[d - 1]} {z_now[d - 1] * 1e3:.4f} -> {target[d - 1] * 1e3:.4f} mm"
                                    for d in devs) + " ...", flush=True)
        reqs = [dev.chain.send_move_absolute(d, target[d - 1] - st.z_min) for d in devs]
        timeout = max(dev.chain.motion_timeout(d, abs(target[d - 1] - z_now[d - 1])) for d in devs)
        try:
            final = PF.watched_motion(dev.chain, reqs, dev.probe, timeout)
        except PF.TriggeredDuringMove as e:
            print(f"microcmm hw move: {e}", file=sys.stderr)
            return 1
        for d, p in zip(devs, final):
            print(f"  {LEGS[d - 1]}: z {1e3 * (st.z_min + p):.4f} mm")
        _print_tip(machine, dev.heights())
    finally:
        dev.close()
    return 0


def _hw_read(args, machine, scenario=None) -> int:
    if not 1 <= args.samples <= 1500:
        raise UserError(f"--samples {args.samples} must be in 1..1500 (2 s at 750 Hz)")
    dev = _Devices(args, machine, need=("lasers",), motors=scenario.devices.motors).open()
    try:
        z = dev.heights() if dev.chain is not None else None
        if z is not None:
            print("stage heights: " + ", ".join(f"{LEGS[i]} {z[i] * 1e3:.4f}" for i in range(3)) + " mm")
        _print_lasers(dev, machine, args.samples, z)
    finally:
        dev.close()
    return 0
