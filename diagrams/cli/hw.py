"""``microcmm hw --motors URL --lasers URL URL URL --probe URL status|home|move|read``.

Jog and inspect a machine (the manual controls of the thesis's UI), in
millimetres. Only the devices an action needs must be given. Pyserial URLs: a
device (``/dev/ttyUSB0``), a pseudo-terminal (``/dev/pts/N``),
``socket://127.0.0.1:PORT`` or ``rfc2217://127.0.0.1:PORT``. Exit codes: 0 ok,
1 a device failed or the probe triggered during a motion (the reason is printed), 2 invalid
input or a refused move.

``move`` refuses unhomed stages, checks the target and the way to it as a job does, and
needs ``--probe``: a trigger during the move sends Stop to every stage
(``hw_interface.preflight.watched_motion``). ``home`` of all three stages with ``--lasers``
homes in the order ``hw_interface.preflight`` finds safest and prints what it checked.
Moves go to the stages directly, not through the command executor (systems/executor.py).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from diagrams.cli.common import (LEGS, UserError, add_device_args, add_scenario_args, scenario_from_args,
                                  float_arg, int_arg, timeout_arg)


def register(sub) -> None:
    p = sub.add_parser("hw", help="jog and inspect a machine (status, home, move, read), in mm",
                       description="Manual controls of the machine. Stage heights z are pivot heights in the "
                       "machine frame [mm] (z = z_min + the stage's position from home). Give the devices before "
                       "the action: microcmm hw --motors URL --lasers URL URL URL --probe URL status")
    add_device_args(p)
    add_scenario_args(p)
    p.add_argument("--timeout", type=timeout_arg(), default=5.0, metavar="S", help="open/handshake timeout per device [s]")
    acts = p.add_subparsers(dest="action", metavar="ACTION")
    acts.required = True
    a = acts.add_parser("status", help="stage positions and states, laser readings, probe state, tip")
    a.set_defaults(hw_action=_hw_status)
    a = acts.add_parser("home", help="home stages (to z_min)")
    a.add_argument("--stage", choices=("a", "b", "c", "all"), default="all")
    a.set_defaults(hw_action=_hw_home)
    a = acts.add_parser("move", help="move stages: --to / --by (one stage or all), --z (three heights) "
                        "or --tip (the probe tip, by inverse kinematics); needs --probe (a trigger stops the move)")
    a.add_argument("--stage", choices=("a", "b", "c", "all"), default="all")
    g = a.add_mutually_exclusive_group(required=True)
    g.add_argument("--to", type=float_arg(), metavar="MM", help="absolute pivot height z [mm]")
    g.add_argument("--by", type=float_arg(), metavar="MM", help="relative move [mm] (jog)")
    g.add_argument("--z", type=float_arg(), nargs=3, metavar=("ZA", "ZB", "ZC"), help="three pivot heights [mm]")
    g.add_argument("--tip", type=float_arg(), nargs=3, metavar=("X", "Y", "Z"), help="probe tip (ball centre) [mm]")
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

    def __init__(self, args, machine, need=()):
        self.args, self.machine = args, machine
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
    from hw_interface.optoncdt.driver import LaserError
    from hw_interface.probe_line.driver import ProbeLineError
    from hw_interface.zaber.protocol import ZaberError

    scenario = scenario_from_args(args)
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


def _hw_home(args, machine, scenario=None) -> int:
    """Home stages. All three: in the order ``hw_interface.preflight`` finds safest from the poses
    the lasers allow (given --lasers; it prints what it checked), else a, b, c one at a time;
    with --probe a trigger stops every stage."""
    from hw_interface import preflight as PF

    dev = _Devices(args, machine, need=("motors",)).open()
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


def _hw_move(args, machine, scenario=None) -> int:
    """Move the stages, after the same checks a job makes: the target pose reachable (every
    limit), the stylus clear of the scenario's workpieces along the stages' motion, the probe
    not triggered. Nothing moves when a check fails."""
    from analysis import kinematics as K
    from analysis.transit import move_clearance
    from hw_interface import preflight as PF

    st = machine.stage
    if args.probe is None and not args.unwatched:
        raise UserError("hw move needs --probe: a trigger during the move stops it (or --unwatched, with the "
                        "stylus removed)")
    dev = _Devices(args, machine, need=("motors",)).open()
    try:
        unhomed = [LEGS[i] for i, s in enumerate(dev.chain.latest().stages) if not s.homed]
        if unhomed:
            raise UserError(f"stage(s) {', '.join(unhomed)} not homed: their positions mean nothing (a stage reports "
                            f"its maximum range at power-up); home first: microcmm hw ... home (nothing moved)")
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
        pose = K.forward(machine, target[None])
        reach = K.reachability(machine, pose)
        if not (pose.converged[0] and reach.reachable[0]):
            raise UserError(f"stage heights {np.round(target * 1e3, 4).tolist()} mm are not a safe pose: "
                            f"{reach.reason[0] if pose.converged[0] else 'no assembly of the tetrahedron'}")
        workpieces = tuple(scenario.workpieces) if scenario is not None else ()
        gap = move_clearance(machine, z_now, target, workpieces)
        if gap < 0.0:
            raise UserError(f"the move would drive the stylus {-gap * 1e3:.3f} mm into a workpiece of the scenario "
                            f"({', '.join(w.name for w in workpieces)}); nothing moved (approach surfaces with a "
                            f"measurement: microcmm run / measure)")
        if dev.probe is not None and dev.probe.latest().triggered:
            raise UserError("the probe is triggered: free the stylus before moving (nothing moved)")
        if args.speed is not None:
            if not 0 < args.speed * 1e-3 <= st.max_speed:
                raise UserError(f"--speed {args.speed} mm/s must be in (0, {st.max_speed * 1e3:g}] mm/s")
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
    dev = _Devices(args, machine, need=("lasers",)).open()
    try:
        z = dev.heights() if dev.chain is not None else None
        if z is not None:
            print("stage heights: " + ", ".join(f"{LEGS[i]} {z[i] * 1e3:.4f}" for i in range(3)) + " mm")
        _print_lasers(dev, machine, args.samples, z)
    finally:
        dev.close()
    return 0
