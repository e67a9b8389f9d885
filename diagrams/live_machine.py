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
``add_listener(fn)`` calls ``fn(snapshot)`` on the simulator thread after each chunk.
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
    mode: str = "INIT"
    fault: str = ""
    idle: bool = False  # executor IDLE with nothing queued
    tip: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # best known tip (ball centre) [m]
    tip_estimated: bool = False  # tip is the estimator's (at rest), else forward kinematics of the readings
    true_tip: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # simulation truth [m]
    z_reported: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # stage readings [m]
    points: tuple = ()  # the executor's MeasuredPoint records
    n_events: int = 0


class SimMachine:
    """The job diagram on its own simulator thread; ``put`` commands, ``wait`` for their events."""

    def __init__(self, scenario, plant: str | None = None, realtime: bool = True, chunk: float = 0.05,
                 out_dir=None):
        self.scenario = scenario
        self.plant = plant
        self.realtime = bool(realtime)
        self.chunk = float(chunk)
        self.out_dir = out_dir
        self.queue = C.CommandQueue()
        self.machine = None  # analysis.machine.Machine, set once built
        self.job = scenario.job
        self._snap = Snapshot()
        self._events: dict[int, C.CommandEvent] = {}
        self._in_flight: set[int] = set()
        self._cond = threading.Condition()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._listeners: list = []
        self._thread: threading.Thread | None = None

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
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def put(self, command: C.Command) -> C.Command:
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

    def snapshot(self) -> Snapshot:
        return self._snap

    def add_listener(self, fn):
        with self._cond:
            self._listeners.append(fn)

    def remove_listener(self, fn):
        with self._cond:
            if fn in self._listeners:
                self._listeners.remove(fn)

    # ---------------------------------------------------------------- the sim thread
    def _run(self):
        try:
            from analysis import kinematics as K
            from diagrams.job import JobRun, build_job_diagram

            parts = build_job_diagram(self.scenario, self.out_dir, plant=self.plant, queue=self.queue, commands=[])
            self.machine = parts.machine
            run = JobRun(parts, realtime_rate=1.0 if self.realtime else None)
            run.sim.Initialize()
            ectx = parts.estimator.GetMyContextFromRoot(run.ctx)
            sctx = parts.station.GetMyContextFromRoot(run.ctx)
            est_port = parts.estimator.GetOutputPort("estimate")
            rep_port = parts.station.GetOutputPort("motors.position_reported")
            true_port = parts.station.GetOutputPort("sim.tip_position") if parts.station.HasOutputPort(
                "sim.tip_position") else None
            self._parts, self._run_obj = parts, run
            n_seen = 0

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
                snap = Snapshot(t=run.ctx.get_time(), mode=s.mode.name, fault=s.fault,
                                idle=s.mode.name == "IDLE" and s.cmd is None and not s.pending, tip=tip,
                                tip_estimated=estimated, true_tip=true, z_reported=z, points=tuple(s.points),
                                n_events=len(events))
                with self._cond:
                    for e in events[n_seen:]:
                        self._events[e.id] = e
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
            while not self._stop.is_set():
                busy = bool(self._in_flight) or snap.mode not in ("IDLE", "FAULT") or self._wake.is_set()
                if not self.realtime and not busy:
                    self._wake.wait(0.02)
                    continue
                self._wake.clear()
                run.sim.AdvanceTo(run.ctx.get_time() + self.chunk)
                snap = take_snapshot()
        except BaseException as exc:  # report it to start() / the waiting clients
            self._error = exc
            self._ready.set()
            with self._cond:
                self._cond.notify_all()
            if not isinstance(exc, Exception):
                raise
