"""Commands to the measurement executor, its events, and the queue clients share (SI units).

One executor, many clients (BUILD.md, Architecture: commands and clients): a
program runner, the I++ DME server or the operator panel put frozen command
dataclasses on a ``CommandQueue`` (thread-safe; the only thing clients share);
``CommandSource`` (a LeafSystem) drains it at the executor's rate into the
append-only ``Records`` on its ``commands`` output, which the executor reads.
The executor reports each command's life as ``CommandEvent`` records with the
command's id: ``queued`` -> ``running`` -> ``done`` | ``failed`` (with the
reason); a PtMeas's ``done`` carries the measured point's index.

Commands
--------
``Home``          move to the park pose (the preset's reference heights: every stage
                  at mid-travel), as a safe transit.
``GoTo(tip)``     safe transit to the tip [m] (ball centre, machine frame), finished by
                  the laser-corrected positioning of ``JobSpec.controller``
                  ("sequential", Ch. 5.3.1, or "coordinated").
``PtMeas(nominal, direction)``  the measurement module (Ch. 5.3.2): transit to the
                  approach start ``nominal - approach_distance * direction``, position,
                  approach along ``direction``, double touch, read the lasers, estimate
                  the ball centre with its covariance, retract. ``nominal`` is the ball
                  centre at the nominal contact [m]; ``direction`` the unit approach
                  direction (into the surface). ``waypoints`` (optional, (K, 3) [m]):
                  a transit planned by the client; else the executor plans it around
                  the workpieces it knows.
``SetProbingParams(**values)``  replace probing parameters of ``JobSpec`` (approach,
                  search, retract distances and speeds) for the commands after it.
``SetMotionParams(**values)``  motion parameters of the commands after it
                  (``MOTION_PARAMS``): ``transit_speed`` [m/s], the tip's speed along each
                  transit and positioning move (every stage at its share of the move, so
                  that they arrive together; no stage above its maximum: where the stages
                  cannot go that fast the move is slower); 0 = every stage at its
                  configured speed (the default).
``Stop``          stop the stages now, fail the running command and cancel the queue;
                  the executor is ready again once the stages are idle.
``Abort``         the same, and the executor stays in its fault state until ``ClearFault``.
``ClearFault``    leave the fault state (after the stages are idle); queued commands
                  before it were cancelled by the fault.

Stop and Abort act at the executor's next tick, ahead of anything queued.
"""
from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from systems.controller_records import Records

# Probing parameters SetProbingParams may change (fields of systems.job_spec.JobSpec).
PROBING_PARAMS = ("approach_distance", "approach_overrun", "retract_distance", "approach_speed",
                  "touch_speed", "retract_speed", "touch_backoff", "touch_overrun", "n_average")

# Motion parameters SetMotionParams may change (the executor's, not JobSpec's).
MOTION_PARAMS = ("transit_speed",)

QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"


@dataclass(frozen=True)
class Command:
    id: int = 0

    @property
    def name(self) -> str:
        return type(self).__name__


@dataclass(frozen=True)
class Home(Command):
    pass


@dataclass(frozen=True)
class GoTo(Command):
    tip: tuple = (0.0, 0.0, 0.0)  # ball centre [m], machine frame


@dataclass(frozen=True)
class PtMeas(Command):
    nominal: tuple = (0.0, 0.0, 0.0)  # ball centre at the nominal contact [m]
    direction: tuple = (0.0, 0.0, -1.0)  # unit approach direction, into the surface
    waypoints: tuple = ()  # optional client-planned transit ((x, y, z), ...) [m]; () = the executor plans


@dataclass(frozen=True)
class SetProbingParams(Command):
    values: tuple = ()  # ((name, value), ...) of PROBING_PARAMS

    def as_dict(self) -> dict:
        return dict(self.values)


@dataclass(frozen=True)
class SetMotionParams(Command):
    values: tuple = ()  # ((name, value), ...) of MOTION_PARAMS

    def as_dict(self) -> dict:
        return dict(self.values)


@dataclass(frozen=True)
class Stop(Command):
    pass


@dataclass(frozen=True)
class Abort(Command):
    pass


@dataclass(frozen=True)
class ClearFault(Command):
    pass


URGENT = (Stop, Abort)


@dataclass(frozen=True)
class CommandEvent:
    id: int
    command: str  # the command's class name
    status: str  # queued | running | done | failed
    t: float  # simulated time of the event [s]
    reason: str = ""  # why it failed (or was cancelled)
    point: int = -1  # PtMeas done: index of the measured point in the executor's points

    def __deepcopy__(self, memo):
        return self


class CommandQueue:
    """Thread-safe queue of commands; ``put`` gives a command without an id the next one."""

    def __init__(self):
        self._lock = threading.Lock()
        self._items: list[Command] = []
        self._ids = itertools.count(1)
        self._used: set[int] = set()

    def put(self, command: Command) -> Command:
        """Queue ``command`` (id 0 = assign one); returns it with its id. Duplicate ids are refused."""
        if not isinstance(command, Command):
            raise TypeError(f"not a command: {command!r}")
        with self._lock:
            if command.id == 0:
                cid = next(self._ids)
                while cid in self._used:
                    cid = next(self._ids)
                command = type(command)(**{**command.__dict__, "id": cid})
            elif command.id in self._used:
                raise ValueError(f"command id {command.id} was used already")
            self._used.add(command.id)
            self._items.append(command)
            return command

    def drain(self) -> list[Command]:
        with self._lock:
            out, self._items = self._items, []
            return out


class CommandSource(LeafSystem):
    """Drains a ``CommandQueue`` every ``period`` [s] into its ``commands`` output (append-only Records).

    ``initial`` commands are on the output from t = 0 (no queue needed: scripted runs).
    """

    def __init__(self, queue: CommandQueue | None, period: float, initial=()):
        super().__init__()
        self.queue = queue
        self._g = self.DeclareAbstractState(Value(Records(tuple(initial))))
        self.DeclareAbstractOutputPort("commands", lambda: Value(Records()), self._calc,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._g)})
        if queue is not None:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._drain)

    def _calc(self, context, out):
        out.set_value(context.get_abstract_state(self._g).get_value())

    def _drain(self, context, state):
        from pydrake.systems.framework import EventStatus

        new = self.queue.drain()
        if not new:
            return EventStatus.DidNothing()
        old = context.get_abstract_state(self._g).get_value()
        state.get_mutable_abstract_state(self._g).set_value(Records(tuple(old) + tuple(new)))
        return EventStatus.Succeeded()


def probe_point_command(nominal, direction, waypoints=None, cid: int = 0) -> PtMeas:
    """A PtMeas from arrays (the transit optional)."""
    wps = () if waypoints is None else tuple(tuple(float(v) for v in w) for w in np.asarray(waypoints, float))
    return PtMeas(id=cid, nominal=tuple(float(v) for v in nominal), direction=tuple(float(v) for v in direction),
                  waypoints=wps)

