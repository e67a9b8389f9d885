"""The simulated machine live: the job diagram on its own simulator thread, driven by commands.

``SimMachine`` builds the application diagram (``diagrams.job.build_job_diagram``
with an empty executor program and a ``CommandQueue``) inside its own thread,
which owns the Simulator and its context (and a Meshcat instance, if the
scenario asks for one): it advances the simulation in small chunks (``chunk`` s
of simulated time; at real-time rate or as fast as possible, then only while the
executor has something to do) and after each chunk copies what clients may read
into an immutable ``Snapshot`` (executor mode, fault, events, points; the tip:
the estimator's estimate at rest, else the forward kinematics of the reported
stage heights; the true tip). Clients (the I++ DME server, the panel) only
``put`` commands on the queue and wait for their ``CommandEvent`` records by id;
``add_listener(fn)`` calls ``fn(snapshot)`` on the simulator thread after each chunk;
``call_on_sim_thread(fn)`` runs ``fn()`` once on that thread (between chunks, also when
idle) and waits for it; ``wake()`` makes an as-fast-as-possible machine run one chunk.
The Snapshot carries the station's device readouts too (lasers and their status, stage
status, probe state). When the thread ends it drops its diagram (and ``parts``, if the
scenario has a Meshcat: Drake's Meshcat must be destroyed on the thread that made it).

On the machine (``hardware=True``) the same job diagram is built with the hardware
station (``diagrams/hardware_station.py``; device URLs from ``urls`` or
``scenario.hardware``; ``truth``: the ``EmulatorSet.truth`` of sim-backed emulators,
else None) and always runs at real-time rate. The devices are opened on the simulator
thread before the first chunk through ``diagrams.hardware_job.HardwareSession`` (the
executor holds the stages where they are); a hardware fault the controller did not turn
into its FAULT within 0.5 s stops the stages; ``stop()`` sends Stop to every stage and
closes the devices. ``Snapshot.hardware_fault`` names the device's cause.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from systems import commands as C

TERMINAL = (C.DONE, C.FAILED)


# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Snapshot:
    t: float = 0.0  # simulated time [s]
    wall: float = math.nan  # time.monotonic() when taken [s]
    mode: str = "INIT"
    fault: str = ""
    idle: bool = False  # executor IDLE with nothing queued
    tip: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # best known tip (ball centre) [m]
    tip_estimated: bool = False  # tip is the estimator's (at rest), else forward kinematics of the readings
    true_tip: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # simulation truth [m]
    z_reported: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # stage readings [m]
    points: tuple = ()  # the executor's MeasuredPoint records
    n_events: int = 0
    hardware_fault: str = ""  # hardware: the first device fault (device, port, cause), else ""
    # the station's device readouts (NaN / None where the station has no such port)
    lasers: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # lasers.distance [m]
    laser_status: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # 0 ok, else the error code
    stage_status: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # Zaber status (0 idle, 20 moving)
    probe_triggered: bool | None = None
    probe_overtravel: bool | None = None


class SimMachine:
    """The job diagram on its own simulator thread; ``put`` commands, ``wait`` for their events.

    ``plant``: the simulated station's plant (None: the scenario's). ``hardware=True`` (or
    ``plant="hardware"``): the hardware station instead, on the devices at ``urls`` (over
    ``scenario.hardware``; a missing one is a ValueError naming it), ``truth`` the emulators'
    ``EmulatorSet.truth`` or None, devices opened within ``open_timeout`` s; real time only.
    ``events(cid)``: the executor's CommandEvents; ``parts``: the built JobParts.
    """

    def __init__(self, scenario, plant: str | None = None, realtime: bool = True, chunk: float = 0.05,
                 out_dir=None, *, hardware: bool = False, urls: dict | None = None, truth=None,
                 open_timeout: float = 5.0, home: bool = False):
        self.hardware = bool(hardware) or plant == "hardware"
        if self.hardware:
            import copy

            from diagrams.hardware_station import hardware_urls

            if not realtime:
                raise ValueError("realtime=False: the machine (hardware=True) runs in real time only")
            if urls:
                scenario = copy.deepcopy(scenario)
                scenario.hardware = {**(scenario.hardware or {}), **{k: v for k, v in urls.items() if v}}
            hardware_urls(scenario)  # fail here, naming the missing device URL
            plant = "hardware"
        if not chunk > 0 or not math.isfinite(chunk):
            raise ValueError(f"chunk = {chunk!r}: must be a positive number of seconds")
        if not open_timeout > 0 or not math.isfinite(open_timeout):
            raise ValueError(f"open_timeout = {open_timeout!r}: must be a positive number of seconds")
        self.scenario = scenario
        self.plant = plant
        self.realtime = bool(realtime)
        self.chunk = float(chunk)
        self.out_dir = out_dir
        self.truth = truth
        self.open_timeout = float(open_timeout)
        self.home = bool(home)  # hardware: home unhomed stages in the pre-flight (as measure --home)
        self.session = None  # hardware: the HardwareSession (devices), once started
        self.parts = None  # diagrams.job.JobParts, once built (read only: the simulator thread owns it)
        self.queue = C.CommandQueue()
        self.machine = None  # analysis.machine.Machine, set once built
        self.job = scenario.job
        self._snap = Snapshot()
        self._events: dict[int, C.CommandEvent] = {}
        self._log: list[C.CommandEvent] = []  # every CommandEvent, in order
        self._in_flight: set[int] = set()
        self._cond = threading.Condition()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._listeners: list = []
        self._calls: list = []  # (fn, done Event, result holder) to run on the simulator thread
        self._thread: threading.Thread | None = None
        self.wall0 = math.nan  # time.monotonic() just before the Simulator's Initialize [s]: at real-time
        # rate, snapshot.t <= snapshot.wall - wall0 + one step (the Simulator never runs ahead of the wall)

    # ---------------------------------------------------------------- control
    def start(self, timeout: float = 120.0) -> "SimMachine":
        self._thread = threading.Thread(target=self._run, name="microcmm-sim", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the simulation did not start in time")
        if self._error is not None:
            raise RuntimeError(f"the simulation failed to start: {self._error}") from self._error
        return self

    def stop(self, timeout: float = 10.0):
        """End the simulator thread (on the machine: Stop sent to every stage, devices closed)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def put(self, command: C.Command) -> C.Command:
        if isinstance(command, C.ClearFault) and self.session is not None and self.alive:
            # the devices' latched faults first (on the simulator thread), so the executor's ClearFault
            # sees them gone; a device that still fails faults again
            self.call_on_sim_thread(self._reset_device_faults)
        cmd = self.queue.put(command)
        with self._cond:
            self._in_flight.add(cmd.id)
        self._wake.set()
        return cmd

    def wait(self, cid: int, timeout: float | None = None, cancelled=None) -> C.CommandEvent | None:
        """The command's terminal event (done / failed), or None (timeout, ``cancelled()``, sim ended)."""
        end = math.inf if timeout is None else time.monotonic() + timeout
        with self._cond:
            while True:
                e = self._events.get(cid)
                if e is not None and e.status in TERMINAL:
                    return e
                if self._stop.is_set() or self._error is not None or (cancelled is not None and cancelled()):
                    return None
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(min(left, 0.1))

    def events(self, cid: int | None = None) -> list:
        """The executor's CommandEvents seen so far (of command ``cid``, or all), in order."""
        with self._cond:
            return [e for e in self._log if cid is None or e.id == cid]

    def snapshot(self) -> Snapshot:
        return self._snap

    def add_listener(self, fn):
        with self._cond:
            self._listeners.append(fn)

    def remove_listener(self, fn):
        with self._cond:
            if fn in self._listeners:
                self._listeners.remove(fn)

    def wake(self):
        """Run one chunk soon, even on an idle as-fast-as-possible machine (its listeners are called)."""
        self._wake.set()

    def call_on_sim_thread(self, fn, timeout: float = 10.0):
        """Run ``fn()`` on the simulator thread between chunks; its result (None: the thread has ended
        or ``timeout`` s passed). An exception in ``fn`` is raised here."""
        if not self.alive:
            return None
        done, box = threading.Event(), {}
        with self._cond:
            self._calls.append((fn, done, box))
        self._wake.set()
        if not done.wait(timeout):
            return None
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def _reset_device_faults(self):
        self.session.reset_faults()
        self._stopped_for_fault = False

    def _run_calls(self):
        with self._cond:
            calls, self._calls = self._calls, []
        for fn, done, box in calls:
            try:
                box["value"] = fn()
            except Exception as exc:
                box["error"] = exc
            done.set()

    # ---------------------------------------------------------------- the sim thread
    def _run(self):
        try:
            from analysis import kinematics as K
            from diagrams.job import JobRun, build_job_diagram

            parts = build_job_diagram(self.scenario, self.out_dir, plant=self.plant, queue=self.queue, commands=[],
                                      truth=self.truth)
            self.machine = parts.machine
            self.parts = parts
            run = JobRun(parts, realtime_rate=1.0 if self.realtime else None)
            if self.hardware:
                # lazy import: the hardware session lives beside the hardware job (diagrams/hardware_job.py)
                from diagrams.hardware_job import HardwareNotStarted, HardwareSession

                self.session = HardwareSession(parts, run, self.open_timeout)
                try:  # the pre-flight (hw_interface/preflight.py): homed stages, probe, laser consistency
                    self.session.open(preflight=dict(scenario=self.scenario, home=self.home, log=None, resume=False))
                except HardwareNotStarted:
                    self.session.close(ok=False)
                    raise RuntimeError(f"the devices did not open: {self.session.cause}") from None
            self.wall0 = time.monotonic()
            run.sim.Initialize()
            ectx = parts.estimator.GetMyContextFromRoot(run.ctx)
            sctx = parts.station.GetMyContextFromRoot(run.ctx)
            est_port = parts.estimator.GetOutputPort("estimate")
            rep_port = parts.station.GetOutputPort("motors.position_reported")
            true_port = parts.station.GetOutputPort("sim.tip_position") if parts.station.HasOutputPort(
                "sim.tip_position") else None
            self._parts, self._run_obj = parts, run
            n_seen = 0

            def port(name):
                return parts.station.GetOutputPort(name) if parts.station.HasOutputPort(name) else None

            dev_ports = {k: port(n) for k, n in (("lasers", "lasers.distance"), ("laser_status", "lasers.status"),
                                                 ("stage_status", "motors.status"),
                                                 ("probe_triggered", "probe.triggered"),
                                                 ("probe_overtravel", "probe.overtravel"))}

            def devices() -> dict:
                out = {}
                for k, p in dev_ports.items():
                    if p is None:
                        continue
                    try:
                        v = np.array(p.Eval(sctx), float)
                    except Exception:  # the hardware station before its devices answer
                        continue
                    out[k] = bool(v[0] > 0.5) if k.startswith("probe") else v
                return out

            def take_snapshot():
                nonlocal n_seen
                s = parts.controller.state(run.cctx)
                events = s.events
                z = np.array(rep_port.Eval(sctx), float)
                est = est_port.Eval(ectx)
                if est.ok and np.all(np.isfinite(est.tip)) and np.array_equal(np.asarray(est.z), z):
                    tip, estimated = np.array(est.tip, float), True
                else:
                    fk = K.forward(self.machine, z[None])
                    tip, estimated = np.array(fk.tip[0], float), False
                true = np.array(true_port.Eval(sctx), float) if true_port is not None else np.full(3, np.nan)
                hw_fault = ""
                if self.session is not None and self.session.cause is not None:
                    hw_fault = str(self.session.cause)
                snap = Snapshot(t=run.ctx.get_time(), wall=time.monotonic(), mode=s.mode.name, fault=s.fault,
                                idle=s.mode.name == "IDLE" and s.cmd is None and not s.pending, tip=tip,
                                tip_estimated=estimated, true_tip=true, z_reported=z, points=tuple(s.points),
                                n_events=len(events), hardware_fault=hw_fault, **devices())
                with self._cond:
                    for e in events[n_seen:]:
                        self._events[e.id] = e
                        self._log.append(e)
                        if e.status in TERMINAL:
                            self._in_flight.discard(e.id)
                    n_seen = len(events)
                    self._snap = snap
                    listeners = list(self._listeners)
                    self._cond.notify_all()
                for fn in listeners:
                    try:
                        fn(snap)
                    except Exception:  # a client's callback must never stop the machine
                        pass
                return snap

            snap = take_snapshot()
            self._ready.set()
            status_port = parts.controller.GetOutputPort("status")
            self._stopped_for_fault = False
            try:
                while not self._stop.is_set():
                    if self._calls:
                        self._run_calls()
                    busy = bool(self._in_flight) or snap.mode not in ("IDLE", "FAULT") or self._wake.is_set()
                    if not self.realtime and not busy:
                        self._wake.wait(0.02)
                        continue
                    self._wake.clear()
                    run.sim.AdvanceTo(run.ctx.get_time() + self.chunk)
                    if self.session is not None and self.session.check(run.ctx.get_time(),
                                                                       status_port.Eval(run.cctx)) \
                            and not self._stopped_for_fault:
                        # a device fault the controller did not turn into FAULT: stop the stages
                        self.session.hw.stop_all()
                        self._stopped_for_fault = True
                    snap = take_snapshot()
            finally:
                if self.session is not None:  # Stop to every stage (harmless when idle), devices closed
                    self.session.close(ok=False)
                self._run_calls()
                with self._cond:
                    self._listeners = []
                # the diagram is destroyed here, on its thread (a Meshcat aborts if destroyed elsewhere)
                self._parts = self._run_obj = None
                if getattr(self.scenario, "meshcat", False):
                    self.parts = None
        except BaseException as exc:  # report it to start() / the waiting clients
            self._error = exc
            self._ready.set()
            with self._cond:
                self._cond.notify_all()
            if not isinstance(exc, Exception):
                raise
