"""Emulator backends that run the simulated machine (``SimulatedMachine``).

With these backends the three device emulators (``hw_interface.zaber.emulator``,
``hw_interface.optoncdt.emulator``, ``hw_interface.probe_line.emulator``)
stand in for the whole machine, not just its wire protocols: a stage move
received by the Zaber emulator drives the model, the optoNCDT emulators stream
the model's leg lengths as laser readings, and the probe-line emulator's relay
follows the modelled touch of the stylus ball on the scenario's workpieces.

The model is the kinematic station's, with the simulated devices' own math
(so the errors are the simulation's, seeded from ``scenario.random_seed``):

* stages: a ``systems.motors.ZaberStages`` (microsteps, lead-screw scale error,
  per-move errors, backlash, thrust limit) advanced on its own update grid
  (``devices.motors.update_period``, 5 ms) through its ``zaber_command`` input:
  Move Absolute, Stop and Home arrive from the emulator and take effect at the
  next update instant, as in simulation (one command per instant: on the wire
  Binary commands are 6.25 ms apart anyway). The emulator sees the believed
  position (the microstep count) of the stage's plan at any instant; the true
  carriage heights follow the model's ``true_interp`` line;
* pose: ``systems.kinematic_machine.FastForward`` (the analytical forward
  kinematics of the kinematic station) of the true carriage heights;
* lasers: ``systems.lasers.OptoNcdtLasers.reading`` (linearity, Abbe and
  cosine misalignment, white noise indexed by the 750 Hz sample number,
  14-bit quantisation, range codes) of the true leg lengths. Readings are
  distances from the start of the measuring range (r = l - d), exactly what
  the optoNCDT emulator encodes. The wire is 14-bit, so readings are quantised
  even with ``components.ideal``;
* probe: a ``systems.probe.TouchTriggerProbe`` (analytic signed distances to
  the scenario's workpieces, direction-dependent pre-travel, repeatability,
  re-seating, overtravel) stepped on its own grid (``devices.probe.update_period``)
  with the true tip pose.

Time is this object's clock (``time.monotonic()`` from creation, or the clock
passed in). The model is advanced lazily, under one lock, by whichever thread
asks first (the emulators' threads, or the hardware station's truth port): all
update instants up to "now" run in time order. ``truth()`` gives the true tip
and carriage heights now (the ``sim.`` ports of a hardware station whose
emulators run in the same process: pass it ``EmulatorSet.truth``).

Positions seen through the Zaber protocol are measured from home (the stage's
z_min): position_from_home = z - z_min.

Coupling: besides their ports (``zaber_command``, ``speed`` and ``acceleration``
in, ``true_interp`` out, read with ``motors.carriage_heights_at``), this module uses
two public methods of the simulated devices: ``ZaberStages.believed_position`` /
``is_moving`` (a stage's plan at any instant) and ``TouchTriggerProbe.next_distance_time``
(to skip the instants the probe's update would skip anyway).

``start_emulators(scenario, backed_by_sim=True, faults=...)`` starts the three
emulators (Zaber chain, three optoNCDT sensors, probe line) configured for the
scenario's machine and returns an ``EmulatorSet``: its ``urls`` to pass to the
drivers and its ``truth`` (the ``SimulatedMachine``, or None) to pass to the
hardware station.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hw_interface.emulation import parse_faults
from hw_interface.optoncdt.emulator import IdealLaserBackend, OptoNcdtEmulator
from hw_interface.optoncdt.protocol import LaserConversion
from hw_interface.probe_line.emulator import IdealProbeBackend, ProbeLineEmulator
from hw_interface.zaber.emulator import IdealStageBackend, ZaberEmulator

_HUGE_GAP = 0.5  # s: a catch-up longer than this skips the probe's intermediate instants


class SimulatedMachine:
    """The kinematic model of the machine behind the emulators (see the module docstring)."""

    def __init__(self, scenario, *, clock=None, initial_heights=None, max_tip_speed: float = 0.0):
        from analysis.as_built import true_machine
        from analysis.machine import load_machine
        from systems.kinematic_machine import FastForward
        from systems.lasers import OptoNcdtLasers
        from systems.motors import ZaberStages, carriage_heights_at
        from systems.plant import static_stage_loads
        from systems.probe import TouchTriggerProbe

        self.scenario = sc = scenario
        # the machine as built (scenario.as_built): what the emulated devices physically are
        self.machine = m = true_machine(load_machine(sc.machine), sc.as_built, sc.random_seed)
        self._t0 = time.monotonic()
        self.clock = clock if clock is not None else (lambda: time.monotonic() - self._t0)
        if initial_heights is not None:
            z0 = np.asarray(initial_heights, float)
        elif sc.initial_heights:
            z0 = np.asarray(sc.initial_heights, float)
        else:
            z0 = np.asarray(m.reference_heights, float)
        self.initial_heights = z0.copy()
        self.z_min = float(m.stage.z_min)
        self.travel = float(m.stage.z_max - m.stage.z_min)
        self.step = float(m.stage.microstep)
        dev = sc.devices
        self._lock = threading.RLock()
        self._fk = FastForward(m)

        # Stages: the simulated ZaberStages, driven through its zaber_command input.
        self.stages = ZaberStages(m, sc.components, dev.motors, sc.random_seed, z0,
                                  static_load=static_stage_loads(m))
        self._sctx = self.stages.CreateDefaultContext()
        self._zab = self.stages.GetInputPort("zaber_command")
        self._seq = 0
        self._zab.FixValue(self._sctx, [0.0, 0.0, 0.0, 0.0])
        self._speed_in = self.stages.GetInputPort("speed")  # per-device target speed (0: configured)
        self._speeds = [0.0, 0.0, 0.0]
        self._speed_in.FixValue(self._sctx, self._speeds)
        # Per-device acceleration (0: configured); the emulator's Set Acceleration, applied to
        # all three alike (the adapter sets all alike).
        self._accel_in = self.stages.GetInputPort("acceleration")
        self._accels = [0.0, 0.0, 0.0]
        self._accel_in.FixValue(self._sctx, self._accels)
        self._ts = float(self.stages.period)
        self._ks = 0  # index of the next stage update instant (k * ts)
        self._pending: list[list] = []  # [axis, command, data, speed, accel] in arrival order
        self._interp = self.stages.GetOutputPort("true_interp")
        self._heights_at = carriage_heights_at  # [c, w] -> c + w t
        self._stage_update(0.0)
        self._ks = 1

        # Lasers: the simulated sensors' reading model.
        legs0 = self._fk(self._true_z(0.0))[2]
        self.lasers = OptoNcdtLasers(m, sc.components, dev.lasers, sc.random_seed, initial_legs=legs0,
                                     tick=sc.time_step)
        self.laser_rate = float(m.laser.rate)

        # Probe: the simulated TP8 on its own grid.
        # Bound of the tip speed for the probe's skip-when-far logic (a larger bound only costs time).
        vtip = dev.probe.max_tip_speed or max_tip_speed or 0.05
        self.probe = TouchTriggerProbe(m, sc.components, dev.probe, sc.workpieces, sc.random_seed,
                                       mode="analytic", max_tip_speed=vtip)
        self._pctx = self.probe.CreateDefaultContext()
        self._pose_port = self.probe.get_input_port(0)
        self._tp = float(self.probe.period)
        self._kp = 0
        self._probe_on = False  # stepped only once someone reads it
        self._probe_out = (self.probe.GetOutputPort("triggered"), self.probe.GetOutputPort("overtravel"),
                           self.probe.GetOutputPort("signed_distance"))
        self._cache_t = math.nan
        self._cache = None
        self.stage_backend = SimStageBackend(self)
        self.laser_backend = SimLaserBackend(self)
        self.probe_backend = SimProbeBackend(self)

    # ------------------------------------------------------------------ model stepping
    def now(self) -> float:
        return float(self.clock())

    def _true_z(self, t: float) -> list[float]:
        return self._heights_at(self._interp.Eval(self._sctx), t)

    def _stage_update(self, t: float) -> None:
        ctx = self._sctx
        ctx.SetTime(t)
        if self._pending:
            axis, cmd, data, speed, accel = self._pending.pop(0)
            if speed is not None and speed > 0:
                # The device's Set Target Speed: the stage model's speed input, per device.
                self._speeds[axis] = min(float(speed), float(self.machine.stage.max_speed))
                self._speed_in.FixValue(ctx, self._speeds)
            if accel is not None and accel > 0 and math.isfinite(accel):
                self._accels = [float(accel)] * 3  # one acceleration for all (the adapter sets all alike)
                self._accel_in.FixValue(ctx, self._accels)
            self._seq += 1
            self._zab.FixValue(ctx, [float(self._seq), float(axis + 1), float(cmd), float(data)])
        ctx.SetDiscreteState(self.stages.EvalUniquePeriodicDiscreteUpdate(ctx))

    def _probe_update(self, t: float) -> None:
        tip, R, _, _ = self._fk(self._true_z(t))
        self._pose_port.FixValue(self._pctx, tip + R[0] + R[1] + R[2])
        self._pctx.SetTime(t)
        self._pctx.SetDiscreteState(self.probe.EvalUniquePeriodicDiscreteUpdate(self._pctx))

    def _probe_now(self, t: float) -> tuple[float, float, float]:
        """(triggered, overtravel, signed distance) of the probe at the present pose (lock held,
        model advanced to t): a read samples the switch; the updates only fold it into state."""
        tip, R, _, _ = self._pose(t)
        self._pose_port.FixValue(self._pctx, tip + R[0] + R[1] + R[2])
        self._pctx.SetTime(t)
        return tuple(float(p.Eval(self._pctx)[0]) for p in self._probe_out)

    def _advance(self, t: float) -> None:
        """Run every stage (and probe) update instant up to t, in time order (lock held)."""
        ts, tp = self._ts, self._tp
        if self._probe_on and t - self._kp * tp > _HUGE_GAP:
            self._kp = int(math.floor((t - _HUGE_GAP) / tp))
        while True:
            t_s = self._ks * ts
            t_p = self._kp * tp if self._probe_on else math.inf
            if min(t_s, t_p) > t:
                return
            if t_s <= t_p:
                self._stage_update(t_s)
                self._ks += 1
                continue
            # The probe model does nothing before its own "next time a distance is needed"
            # (far from every workpiece): skip those instants without evaluating the pose.
            t_need = self.probe.next_distance_time(self._pctx)
            if t_p < t_need:
                self._kp = max(self._kp + 1, int(math.ceil(t_need / tp - 1e-9)))
                continue
            self._probe_update(t_p)
            self._kp += 1

    def _pose(self, t: float):
        """(tip, R, legs, z_true) at t, cached per instant (lock held, model advanced)."""
        if t != self._cache_t:
            z = self._true_z(t)
            tip, R, legs, _ = self._fk(z)
            self._cache_t, self._cache = t, (tip, R, legs, z)
        return self._cache

    # ------------------------------------------------------------------ stage access
    def _believed(self, axis: int, t: float) -> float:
        """Believed position of a stage at time t [m, machine frame] (lock held, model advanced)."""
        return self.stages.believed_position(self._sctx, axis, t)

    def _queue(self, axis: int, cmd: int, data: int, speed=None, accel=None) -> None:
        self._pending = [p for p in self._pending if p[0] != axis]  # a new command supersedes
        self._pending.append([axis, cmd, data, speed, accel])

    # ------------------------------------------------------------------ truth
    def truth(self) -> dict:
        """True state now: tip (ball centre), carriage heights, legs (m), probe flags."""
        with self._lock:
            t = self.now()
            self._advance(t)
            tip, R, legs, z = self._pose(t)
            out = {"t": t, "tip": np.array(tip), "carriage": np.array(z), "legs": np.array(legs),
                   "R": np.array(R)}
            if self._probe_on:
                trig, over, sd = self._probe_now(t)
                out.update(triggered=bool(trig > 0.5), overtravel=bool(over > 0.5), signed_distance=float(sd))
            return out

    def believed_heights(self) -> np.ndarray:
        with self._lock:
            t = self.now()
            self._advance(t)
            return np.array([self._believed(i, t) for i in range(3)])


class SimStageBackend:
    """StageBackend of the Zaber emulator: positions from home (m), chain axis 0..2."""

    def __init__(self, sim: SimulatedMachine):
        self.sim = sim

    def move_to(self, axis: int, position_m: float, speed_m_s: float, accel_m_s2: float) -> None:
        from systems.motors import CMD_MOVE_ABS

        sim = self.sim
        with sim._lock:
            sim._advance(sim.now())
            sim._queue(axis, CMD_MOVE_ABS, int(round(position_m / sim.step)), speed_m_s, accel_m_s2)

    def stop(self, axis: int, accel_m_s2: float) -> None:
        from systems.motors import CMD_STOP

        sim = self.sim
        with sim._lock:
            sim._advance(sim.now())
            sim._queue(axis, CMD_STOP, 0, None, accel_m_s2)

    def position(self, axis: int) -> float:
        sim = self.sim
        with sim._lock:
            t = sim.now()
            sim._advance(t)
            return sim._believed(axis, t) - sim.z_min

    def is_moving(self, axis: int) -> bool:
        sim = self.sim
        with sim._lock:
            t = sim.now()
            sim._advance(t)
            if any(p[0] == axis for p in sim._pending):
                return True
            return sim.stages.is_moving(sim._sctx, axis, t)


class SimLaserBackend:
    """LaserBackend of the optoNCDT emulator: the model's reading of the true leg (m from range start)."""

    def __init__(self, sim: SimulatedMachine):
        self.sim = sim

    def distance(self, channel: int) -> float | int:
        sim = self.sim
        with sim._lock:
            t = sim.now()
            sim._advance(t)
            legs = sim._pose(t)[2]
            k = int(math.floor(t * sim.laser_rate + 1e-9))
            r, status = sim.lasers.reading(channel, float(legs[channel]), k)
        return int(status) if status else float(r)


class SimProbeBackend:
    """ProbeBackend of the probe-line emulator: the modelled TP8 trigger."""

    def __init__(self, sim: SimulatedMachine):
        self.sim = sim

    def triggered(self) -> bool:
        sim = self.sim
        with sim._lock:
            t = sim.now()
            if not sim._probe_on:
                sim._probe_on = True
                sim._kp = int(math.floor(t / sim._tp))
            sim._advance(t)
            return sim._probe_now(t)[0] > 0.5


# --------------------------------------------------------------------------------------
# Starting the three emulators for a scenario
# --------------------------------------------------------------------------------------


@dataclass
class EmulatorSet:
    """Running emulators: ``urls`` maps the hardware keys (motors, laser_a.., probe) to URLs;
    ``truth`` is the ``SimulatedMachine`` behind them (None with ideal backends), for the
    ``sim.`` ports of a hardware station built in this process."""

    zaber: ZaberEmulator
    lasers: OptoNcdtEmulator
    probe: ProbeLineEmulator
    truth: SimulatedMachine | None = None
    faults: str = ""
    urls: dict = field(default_factory=dict)
    factories: dict = field(default_factory=dict)  # "zaber" | "lasers" | "probe" -> () -> a started emulator

    def kill(self, which: str) -> None:
        """Stop one emulator now (``"zaber"``, ``"lasers"`` or ``"probe"``): its ports close, as when a
        device or its serial server dies; the simulated machine behind it runs on."""
        getattr(self, which).stop()

    def restart(self, which: str) -> None:
        """Start a killed emulator again on the same simulated machine (new ports: ``urls`` updated).
        The stages keep their reference (a serial link or server restarted, not a power cycle)."""
        getattr(self, which).stop()
        e = self.factories[which]()
        setattr(self, which, e)
        if which == "zaber":
            self.urls["motors"] = e.url
        elif which == "lasers":
            self.urls.update(laser_a=e.urls[0], laser_b=e.urls[1], laser_c=e.urls[2])
        else:
            self.urls["probe"] = e.url

    def inject(self, spec: str) -> None:
        """Inject faults while running (targets zaber*, laser*, probe, as in ``parse_faults``)."""
        parsed = parse_faults(spec)
        for target, f in parsed.items():
            one = {target: f}
            if target.startswith("zaber"):
                self.zaber.inject(one)
            elif target.startswith("laser"):
                self.lasers.inject(one)
            else:
                self.probe.inject(one)

    def clear_faults(self) -> None:
        for e in (self.zaber, self.lasers, self.probe):
            e.clear_faults()

    def stop(self) -> None:
        for e in (self.probe, self.lasers, self.zaber):
            e.stop()

    close = stop

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def split_faults(spec) -> dict[str, dict]:
    """Split a fault spec into the part of each emulator (zaber / laser / probe)."""
    parsed = parse_faults(spec)
    out = {"zaber": {}, "laser": {}, "probe": {}}
    for target, f in parsed.items():
        kind = "zaber" if target.startswith("zaber") else ("laser" if target.startswith("laser") else "probe")
        out[kind][target] = f
    return out


def start_emulators(scenario, *, backed_by_sim: bool = True, faults=None, transport: str = "pty",
                    zaber_baudrate: float | None = 9600, max_tip_speed: float = 0.0,
                    homed: bool = False) -> EmulatorSet:
    """Start the Zaber chain, three optoNCDT sensors and the probe line for ``scenario``.

    ``backed_by_sim``: the emulators share one ``SimulatedMachine`` (see the module
    docstring); otherwise ideal backends: stages at the scenario's initial heights,
    lasers at the readings of that pose, probe never triggered. The emulated stages
    are configured with the scenario's speed and acceleration and the lasers with the
    machine's measuring range. The set's ``truth`` is the ``SimulatedMachine`` (None
    with ideal backends): pass it to a hardware station built in this process (its
    ``sim.`` ports). ``homed``: False (default) powers the stages up as real T-LSR300A do (not homed, each
    reporting the maximum range while its carriage is at the scenario's initial height;
    ``hw_interface.zaber.emulator``): a job must home them first (``measure --home``); True
    starts them homed earlier in this power cycle (reported = physical position). Callers
    pass it explicitly.
    """
    from analysis import kinematics
    from analysis.machine import load_machine

    m = load_machine(scenario.machine)
    parts = split_faults(faults)
    sim = SimulatedMachine(scenario, max_tip_speed=max_tip_speed) if backed_by_sim else None
    st = m.stage
    speed = scenario.devices.motors.speed or st.max_speed
    accel = scenario.devices.motors.acceleration or st.max_acceleration
    z0 = (np.asarray(scenario.initial_heights, float) if scenario.initial_heights
          else np.asarray(m.reference_heights, float))
    conv = LaserConversion(measuring_range_m=float(m.laser.measuring_range))
    if sim is not None:
        stage_b, laser_b, probe_b = sim.stage_backend, sim.laser_backend, sim.probe_backend
    else:
        stage_b = IdealStageBackend(3, initial_positions_m=(z0 - st.z_min).tolist())
        r0 = kinematics.forward(m, z0[None]).legs[0] - m.d
        laser_b = IdealLaserBackend([float(v) for v in r0])
        probe_b = IdealProbeBackend()
    started = []

    def make_zaber(homed=homed, faults=parts["zaber"] or None):
        return ZaberEmulator(stage_b, transport=transport, faults=faults,
                             travel_m=float(st.z_max - st.z_min), max_speed_m_s=float(st.max_speed),
                             speed_m_s=float(speed), accel_m_s2=float(accel),
                             initial_positions_m=(z0 - st.z_min).tolist(), baudrate=zaber_baudrate,
                             homed=homed).start()

    def make_lasers(faults=parts["laser"] or None):
        # Values leave in chunks every 8 ms (6 samples at 750 Hz) and the relay is polled every 2 ms:
        # the emulators share the GIL with the station, so fewer wake-ups keep the simulator on time.
        return OptoNcdtEmulator(laser_b, transport=transport, rate_hz=float(m.laser.rate), conversion=conv,
                                faults=faults, chunk_period_s=0.008).start()

    def make_probe(faults=parts["probe"] or None):
        return ProbeLineEmulator(probe_b, faults=faults, poll_period_s=0.002).start()

    try:
        zaber = make_zaber()
        started.append(zaber)
        lasers = make_lasers()
        started.append(lasers)
        probe = make_probe()
        started.append(probe)
    except BaseException:
        for e in started:
            e.stop()
        raise
    urls = {"motors": zaber.url, "laser_a": lasers.urls[0], "laser_b": lasers.urls[1], "laser_c": lasers.urls[2],
            "probe": probe.url}
    factories = {"zaber": lambda: make_zaber(True, None), "lasers": lambda: make_lasers(None),
                 "probe": lambda: make_probe(None)}
    return EmulatorSet(zaber, lasers, probe, sim, faults=str(faults or ""), urls=urls, factories=factories)
