"""The measurement executor: a CMM controller that takes commands (Home, GoTo, PtMeas,
Stop, Abort, SetProbingParams, SetMotionParams, ClearFault; ``systems/commands.py``) and carries them
out with the movement algorithm (Ch. 5.3.1) and the measurement module (Ch. 5.3.2)
of the thesis, as one explicit state machine.

One LeafSystem with its memory in abstract state (``ControllerState``: the mode
is an Enum) and one periodic unrestricted update at ``job.control_rate``. It
connects only to station ports (systems/station_ports.py) plus the IK planner,
the tip estimator and its command stream, so the same executor runs in
simulation, against emulators and on the machine, whoever sends the commands
(a program, the I++ DME server, the operator panel).

Commands arrive on the ``commands`` input (append-only ``Records``, from a
``CommandSource``); each gets ``CommandEvent`` records with its id on the
``events`` output: queued, running, done (a PtMeas with its point's index in
``points``) or failed (with the reason). Commands run one after the other;
Stop and Abort act at once, ahead of the queue. A command that cannot be
carried out safely is refused before the first stage moves: an unreachable
target, or a transit whose stylus (ball or shank) would come closer than the
keep-out margin to a workpiece the executor knows (``scene``); the executor
then holds the stages in FAULT with the reason, like every runtime fault,
until ``ClearFault``. A fault fails the running command and cancels the queue.

Modes (``Mode``) and what each waits for
----------------------------------------
INIT      stop held; waits for idle stages and valid readings (startup_timeout),
          then commands "stay" and releases the stop (-> IDLE).
IDLE      stages hold; takes the next command (GoTo, Home, PtMeas: TRANSIT).
TRANSIT   open-loop waypoint moves around the workpieces to the approach start
          (PtMeas) or the goal (GoTo, Home)
          (the planner per waypoint; ``job.transit_moves``: ``coordinated`` all
          stages together (default, for both strategies), ``sequential`` one
          stage at a time). With a ``transit_speed`` (SetMotionParams) every move
          of TRANSIT and POSITION gets per-stage speed limits (motors.speed) that
          move the tip along the move's chord at that speed. Waits: PLAN, MOVE.
POSITION  the laser-corrected move to the approach start:
          ``sequential`` (5.3.1): IK -> move stage a alone -> average the lasers ->
          law of cosines between legs a and b (b stationary, z_b = its reading)
          gives z_a* = z_b + dz_ab (``kinematics.sequential_pivot_heights``,
          prior = the command, which picks the root) -> correct the command by
          (z_a - z_a*) (the total correction clamped to +-max_correction) ->
          repeat to the tolerance or max_iterations; then b (c stationary), then
          c (a stationary); finally the tip by the direct model (trilateration)
          from the chain's pivot heights z_a*, z_b*, z_c* and the lasers (kept
          as the "believed" position and, carried along by the later commands,
          as the ``tip_chain`` column of each point: the thesis's estimate).
          ``coordinated``: all stages to the IK targets, then estimate the tip
          (estimator), re-plan target + error, re-command; to the tolerance,
          the estimate's own noise, or max_iterations.
          Ends a GoTo; a PtMeas goes on to APPROACH. Home does not position.
          Waits: PLAN, MOVE, SAMPLES.
APPROACH  plans the approach line in segments, then streams the setpoint along
          it at approach_speed; a trigger stops the motors at once (the stop
          output is a direct-feedthrough interlock on probe.triggered) and the
          mode goes to STOPPING (so does a stage found halted short of its
          command: a trigger shorter than a tick). Reaching the end of the line
          without a trigger is the fault "probe did not trigger". Waits: PLAN,
          the approach itself (bounded by its length / speed + move_timeout).
STOPPING  stop held, waits for the stages to be idle (stop_timeout).
BACKOFF   (double touch) back along the line until the probe has released and
          at least touch_backoff + the stage backlash before the slow-touch start
          (the reading where the release was first seen is kept: a position the
          probe was untriggered at, whatever the trigger's latency); still
          triggered TRIGGER_LATENCY after coming to rest at retract_distance is a fault.
TOUCH     second touch: back at retract speed to touch_backoff before the last
          untriggered reading of the first approach, then at touch_speed; a
          trigger -> STOPPING. No trigger within touch_overrun past the first
          stop: search again at approach speed and record that touch (a single
          touch, flagged); no trigger by the end of the approach line is a fault.
          Early trigger: seen (or a halt by the interlock) before the slow part
          began, or less than TRIGGER_LATENCY after it began (the trigger of a
          probe already deflected when the slow part started, reaching the
          controller late). A late first
          trigger puts the last untriggered reading, and with it the slow-touch
          start, beyond the surface; the slow touch then starts deflected. Such a
          trigger is never the measured one: the start moves back (EARLY_TIME of
          approach travel, doubled at each restart, never behind the back-off's
          release reading minus touch_backoff, and at the last restart to it) and
          the touch repeats; after MAX_EARLY restarts the PtMeas fails (FAULT),
          no point recorded. See "Trigger latency" below.
READ      stop held, waits for n_average laser samples at rest (SAMPLES), takes
          the estimator's tip and covariance and records the point.
RETRACT   streams back along the line by retract_distance; waits MOVE; the probe
          must have released (by TRIGGER_LATENCY after coming to rest). Ends the
          PtMeas (-> IDLE).
RELEASE   (between the above) commands "stay", drops the stop, then goes on.
HALT      (Stop) stop held until the stages are idle, then RELEASE -> IDLE.
FAULT     stop held; ``fault`` names the problem and the value. Commands are
          failed with it, until ClearFault (stages idle) -> INIT.

Trigger latency
---------------
``probe.triggered`` may reach the executor late: on hardware it goes relay ->
modem line -> driver thread -> adapter tick (and, emulated, the emulator's thread
and an RFC 2217 socket); under CPU load over 0.1 s was seen. The double touch is
built so that a late trigger cannot make a wrong point silently:
* the first touch's latency only moves the slow-touch start (any amount: the
  early-trigger restarts above find a released start, else the PtMeas fails);
* the slow touch counts a trigger only when it arrives more than
  ``TRIGGER_LATENCY`` (0.25 s, the bound this relies on) after the slow part
  began from rest; a probe deflected at that start is detected if its trigger
  arrives within that bound (plus the time the stages took from the contact to
  the start, plus the wait for them to be idle there);
* the slow touch's own latency adds touch_speed x latency to the point
  (1.25 um at the bound with the default 5 um/s), a systematic error the
  predicted covariance does not hold.
(Not covered: ``touch_speed = 0``, and a slow touch that found no surface, record
the single touch at approach speed, whose stop is approach_speed x latency past
the trigger; that point is flagged ``touches = 1``.)

Every wait has a deadline; passing it is a fault naming the mode and the wait.
In every mode the controller faults on: probe overtravel, a stalled stage
(status 13), a laser error code, an unexpected trigger (outside APPROACH /
TOUCH and the modes that start deflected), and a planner "unreachable" verdict.

Ports (SI)
----------
in   motors.position_reported 3 m | motors.status 3 | lasers.distance 3 m |
     lasers.status 3 | probe.triggered 1 | probe.overtravel 1   (station)
in   plan          abstract ``ik_planner.Plan``      (IkPlanner.plan)
in   estimate      abstract ``estimator.TipEstimate`` (TipEstimator.estimate)
in   window        abstract ``estimator.LaserWindow`` (TipEstimator.window: mean readings at rest)
in   commands      abstract ``Records`` of ``commands.Command`` (CommandSource.commands)
out  motors.position_command 3 m     (state)
out  motors.stop   1   (state OR interlock: overtravel, or a trigger while moving toward the work)
out  target_tip    3 m  request to the planner (state)
out  status        abstract ``JobStatus`` (mode, points, fault reason, counts; done = idle with
                   nothing queued)
out  events        abstract ``Records`` of ``commands.CommandEvent`` (append-only)
out  mode          1   Mode value (for logs)
out  points        abstract ``Records`` of ``MeasuredPoint`` (append-only)
out  positionings  abstract ``Records`` of ``PositioningEvent`` (append-only)
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from analysis import kinematics as K
from analysis.machine import Machine
from analysis.transit import plan_transit
from systems import commands as C
from systems.controller_records import JobStatus, MeasuredPoint, PositioningEvent, ProbePoint, Records
from systems.estimator import LaserWindow, TipEstimate
from analysis.transit import Plan
from systems.job_spec import JobSpec
from systems.station_ports import CONTROL_OUTPUTS, LASER_CODES, MOTOR_IDLE, MOTOR_STALLED, PORTS

LEG_NAMES = "abc"
# Sequential order (thesis steps 3-9): stage moved, stage held stationary.
SEQ_ORDER = ((0, 1), (1, 2), (2, 0))


class Mode(enum.IntEnum):
    INIT = 0
    TRANSIT = 1
    POSITION = 2
    APPROACH = 3
    STOPPING = 4
    BACKOFF = 5
    TOUCH = 6
    READ = 7
    RETRACT = 8
    RELEASE = 9
    IDLE = 10
    FAULT = 11
    HALT = 12


class Wait(enum.IntEnum):
    NONE = 0
    PLAN = 1
    MOVE = 2
    SAMPLES = 3
    IDLE = 4
    STREAM = 5


# Modes in which a trigger is expected or the stylus may start deflected.
_TRIGGER_OK = {Mode.APPROACH, Mode.TOUCH, Mode.STOPPING, Mode.READ, Mode.RELEASE, Mode.BACKOFF,
               Mode.RETRACT, Mode.IDLE, Mode.FAULT, Mode.HALT}
# Modes in which a trigger stops the motors at once (interlock on the stop output).
_INTERLOCK = {Mode.INIT, Mode.TRANSIT, Mode.POSITION, Mode.APPROACH, Mode.TOUCH}


_NO_SPEED = np.zeros(3)
_NO_SPEED.flags.writeable = False


@dataclass
class ControllerState:
    mode: Mode = Mode.INIT
    wait: Wait = Wait.IDLE
    deadline: float = math.inf
    t_mode: float = 0.0
    after: Mode = Mode.IDLE  # where RELEASE goes
    rel: int = 0
    point: int = 0
    wp: int = 0
    stage: int = 0  # sequential: index into SEQ_ORDER; transit: stage being moved
    it: int = 0
    it_total: int = 0
    z_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    stop: bool = True
    request: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    move_mask: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    z_plan: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # IK of the current target
    z_target: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # target of the current waypoint
    corr: np.ndarray = field(default_factory=lambda: np.zeros(3))  # correction (stage or tip space)
    z_known: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # chain's pivot heights
    legs_last: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    # approach line: s grid [m] and stage heights at the grid points
    s_grid: np.ndarray = field(default_factory=lambda: np.zeros(0))
    z_grid: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    n_planned: int = 0
    s: float = 0.0
    s_end: float = 0.0
    s_stop: float = 0.0  # arc length where the stages stopped after a touch
    s_slow: float = 0.0  # the slow second touch starts here
    rep_prev: np.ndarray = field(default_factory=lambda: np.zeros(3))  # stage readings one tick earlier
    speed: float = 0.0
    v_stage: np.ndarray = field(default_factory=lambda: _NO_SPEED)  # motors.speed (0: configured) [m/s]
    touch: int = 0
    retries: int = 0  # re-searches after a slow touch found no surface
    early: int = 0  # slow touches that found the probe triggered before they began (their start moved back)
    early_pending: bool = False
    t_slow: float = math.inf  # when the slow part of the touch in progress began (inf: not yet)
    # The back-offs of this point: the furthest-in reading (arc length) at which one first saw the
    # probe released after seeing it triggered (-inf: none yet); rel_armed: this back-off saw it triggered.
    s_rel: float = -math.inf
    rel_armed: bool = False
    t_rest: float = math.inf  # when a back-off / retract came to rest at its end still triggered
    t_point: float = 0.0
    t_position: float = 0.0
    moves_point: int = 0
    n_moves: np.ndarray = field(default_factory=lambda: np.zeros(3, int))
    fault: str = ""
    points: Records = field(default_factory=Records)
    positionings: Records = field(default_factory=Records)
    # commands
    job: JobSpec = None  # the probing and movement parameters in force (SetProbingParams replaces it)
    transit_speed: float = 0.0  # SetMotionParams: tip speed of transit / positioning moves [m/s]; 0 = stages' own
    n_seen: int = 0  # commands taken from the input so far
    pending: tuple = ()  # queued commands, in order
    cmd: C.Command = None  # the command being carried out
    target: ProbePoint = None  # its path (GoTo / Home: the goal is the last waypoint)
    n_ptmeas: int = 0  # PtMeas commands received
    events: Records = field(default_factory=Records)

    def __deepcopy__(self, memo):
        # Immutable once stored in a Context: the update works on a ``clone()`` and
        # stores that, and no field is ever mutated in place (new arrays are
        # assigned), so the framework's copies of the state may share the object.
        return self

    def clone(self) -> "ControllerState":
        """A shallow copy to modify (fields are replaced, never mutated in place)."""
        new = object.__new__(ControllerState)
        new.__dict__.update(self.__dict__)
        return new

    def same_as(self, other: "ControllerState") -> bool:
        """Every field the same object, or an equal number or string (a tick that changed nothing)."""
        b = other.__dict__
        for k, v in self.__dict__.items():
            w = b[k]
            if v is w or (type(v) is type(w) and isinstance(v, (int, float, str)) and v == w):
                continue
            return False
        return True


def _mm(p) -> str:
    return "(" + ", ".join(f"{v * 1e3:.4f}" for v in np.asarray(p, float)) + ") mm"


class MeasurementExecutor(LeafSystem):
    """See the module docstring. ``scene``: the workpieces transits keep clear of
    (objects with kind, position, radius, size; ``analysis.workpieces``)."""

    MAX_RETOUCH = 1
    MAX_EARLY = 4  # slow touches restarted further back after an early trigger (then the PtMeas fails)
    EARLY_TIME = 0.03  # [s] of approach travel the first such restart moves the slow-touch start back
    # Bound of the latency of probe.triggered the double touch relies on [s] (module docstring,
    # "Trigger latency"): a trigger sooner than this after the slow part began is an early one.
    TRIGGER_LATENCY = 0.25

    def __init__(self, machine: Machine, job: JobSpec, scene=(), initial_command=None):
        super().__init__()
        self.machine = machine
        job = job.validate() if hasattr(job, "validate") else job
        self.job = job  # the initial parameters (the state's job is the one in force)
        self.scene = tuple(scene)
        self.period = 1.0 / float(job.control_rate)
        self.strategy = job.controller
        st = machine.stage
        self._zq_tol = 0.51 * st.microstep + 1e-12  # reported vs command after a move
        # Back-off after the first touch: touch_backoff plus the stages' backlash (the
        # preset's value: a reversal loses that much motion before the carriage moves).
        self._backoff = job.touch_backoff + st.backlash
        s0 = ControllerState()
        if initial_command is not None:
            s0.z_cmd = np.asarray(initial_command, float).copy()
        s0.deadline = job.startup_timeout
        s0.job = job
        self._s0 = s0
        self._g = self.DeclareAbstractState(Value(s0))

        self._in = {}
        for name in CONTROL_OUTPUTS:  # the station's device outputs (systems/station_ports.py)
            self._in[name] = self.DeclareVectorInputPort(name, PORTS[name].size)
        self._in_trig, self._in_over = self._in["probe.triggered"], self._in["probe.overtravel"]
        self._in_plan = self.DeclareAbstractInputPort("plan", Value(Plan()))
        self._in_est = self.DeclareAbstractInputPort("estimate", Value(TipEstimate()))
        self._in_win = self.DeclareAbstractInputPort("window", Value(LaserWindow()))
        self._in_cmd = self.DeclareAbstractInputPort("commands", Value(Records()))

        state = {self.abstract_state_ticket(self._g)}
        self.DeclareVectorOutputPort("motors.position_command", 3, self._calc_cmd, prerequisites_of_calc=state)
        self.DeclareVectorOutputPort(
            "motors.stop", 1, self._calc_stop,
            prerequisites_of_calc={self.abstract_state_ticket(self._g),
                                   self._in["probe.triggered"].ticket(), self._in["probe.overtravel"].ticket()})
        self.DeclareVectorOutputPort("motors.speed", 3, self._calc_speed, prerequisites_of_calc=state)
        self.DeclareVectorOutputPort("target_tip", 3, self._calc_request, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort("status", lambda: Value(JobStatus()), self._calc_status,
                                       prerequisites_of_calc=state)
        self.DeclareVectorOutputPort("mode", 1, self._calc_mode, prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort("points", lambda: Value(Records()), self._calc_points,
                                       prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort("events", lambda: Value(Records()), self._calc_events,
                                       prerequisites_of_calc=state)
        self.DeclareAbstractOutputPort("positionings", lambda: Value(Records()), self._calc_positionings,
                                       prerequisites_of_calc=state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)

    # ------------------------------------------------------------------ outputs
    def state(self, context) -> ControllerState:
        """The controller's state in its own ``context`` (read only: never mutate it)."""
        return context.get_abstract_state(self._g).get_value()


    def _calc_cmd(self, context, out: BasicVector):
        out.SetFromVector(context.get_abstract_state(self._g).get_value().z_cmd)

    def _calc_stop(self, context, out: BasicVector):
        s = context.get_abstract_state(self._g).get_value()
        stop = s.stop
        if not stop:
            if self._in_over.Eval(context)[0] > 0.5:
                stop = True
            elif s.mode in _INTERLOCK and self._in_trig.Eval(context)[0] > 0.5:
                stop = True
        out.SetAtIndex(0, 1.0 if stop else 0.0)

    def _calc_speed(self, context, out: BasicVector):
        out.SetFromVector(context.get_abstract_state(self._g).get_value().v_stage)

    def _calc_request(self, context, out: BasicVector):
        out.SetFromVector(self.state(context).request)

    def _calc_status(self, context, out):
        s = self.state(context)
        idle = s.mode == Mode.IDLE and s.cmd is None and not s.pending
        out.set_value(JobStatus(mode=s.mode.name, mode_id=int(s.mode), point=len(s.points), n_targets=s.n_ptmeas,
                                n_recorded=len(s.points), fault=s.fault, done=idle,
                                failed=s.mode == Mode.FAULT, t_mode=s.t_mode))

    def _calc_events(self, context, out):
        out.set_value(self.state(context).events)

    def _calc_mode(self, context, out: BasicVector):
        out.SetFromVector([float(self.state(context).mode)])

    def _calc_points(self, context, out):
        out.set_value(self.state(context).points)

    def _calc_positionings(self, context, out):
        out.set_value(self.state(context).positionings)

    def initial_state(self) -> ControllerState:
        return self._s0.clone()

    # ------------------------------------------------------------------ helpers
    def _enter(self, s: ControllerState, mode: Mode, t: float):
        s.v_stage = _NO_SPEED
        s.mode = mode
        s.t_mode = t
        s.wait = Wait.NONE
        s.deadline = math.inf

    def _fault(self, s: ControllerState, t: float, reason: str):
        cmd = f"{s.cmd.name} {s.cmd.id}, " if s.cmd is not None else ""
        where = f"{cmd}point {len(s.points) + 1}, mode {s.mode.name}"
        s.fault = f"{reason} [{where}, t = {t:.3f} s]"
        self._end_command(s, t, C.FAILED, s.fault)
        self._cancel_pending(s, t, f"cancelled: the machine faulted ({reason})")
        s.mode = Mode.FAULT
        s.t_mode = t
        s.wait = Wait.NONE
        s.deadline = math.inf
        s.stop = True

    def _wait(self, s: ControllerState, wait: Wait, t: float, timeout: float):
        s.wait = wait
        s.deadline = t + timeout

    def _command(self, s: ControllerState, z, mask=None):
        # Plain floats (every tick of a stream): the same operations as the numpy form
        # new = where(mask, z, z_cmd); changed = new != z_cmd; ...
        zl = np.asarray(z, float).tolist()
        zc = s.z_cmd.tolist()
        if mask is None:
            new = zl
        else:
            ml = np.asarray(mask, bool).tolist()
            new = [zl[i] if ml[i] else zc[i] for i in range(3)]
        changed = [new[0] != zc[0], new[1] != zc[1], new[2] != zc[2]]
        if changed[0] or changed[1] or changed[2]:
            s.n_moves = s.n_moves + np.array(changed, dtype=int)
            s.moves_point += int(changed[0]) + int(changed[1]) + int(changed[2])
            # The chain's belief follows the commanded motion (thesis: z_i known from the motors).
            zk = s.z_known.tolist()
            s.z_known = np.array([zk[i] + (new[i] - zc[i]) for i in range(3)])
            s.z_cmd = np.array(new)

    def _request_plan(self, s: ControllerState, tip, t: float):
        s.request = np.asarray(tip, float).copy()
        self._wait(s, Wait.PLAN, t, s.job.plan_timeout)

    def _planned(self, s: ControllerState, t: float, context, what: str = "") -> Plan | None:
        """The planner's answer to the present request, or None: not there yet, or
        unreachable (then the fault "<what><the planner's reason>" is set)."""
        plan: Plan = self._in_plan.Eval(context)
        if not plan.matches(s.request):
            return None
        if not plan.reachable:
            self._fault(s, t, f"{what}{plan.reason}")
            return None
        return plan

    def _sample_when_moved(self, s: ControllerState, t: float, rep, status):
        """MOVE -> SAMPLES once every stage of the move is idle at its command."""
        if self._move_done(s, rep, status):
            self._wait(s, Wait.SAMPLES, t, s.job.sample_timeout)

    def _start_move(self, s: ControllerState, z, mask, t: float):
        z0 = s.z_cmd
        self._command(s, z, mask)
        timeout = s.job.move_timeout
        if s.transit_speed > 0:  # transit and positioning moves (the only users of _start_move)
            s.v_stage = self._stage_speeds(z0, s.z_cmd, s.transit_speed)
            if np.any(s.v_stage > 0):  # a slow move gets its own duration on top of the timeout
                timeout += float(np.max(np.abs(s.z_cmd - z0) / s.v_stage))
        s.move_mask = np.asarray(mask, bool).copy()
        self._wait(s, Wait.MOVE, t, timeout)

    def _stage_speeds(self, z0, z1, tip_speed: float) -> np.ndarray:
        """Per-stage speed limits [m/s] that move the tip from FK(z0) to FK(z1) at ``tip_speed`` along
        the chord: every stage at its share (they arrive together), none above the stage maximum
        (then all scaled down), at least one microstep per second."""
        dz = np.abs(np.asarray(z1, float) - np.asarray(z0, float))
        if not np.any(dz > 0):
            return _NO_SPEED
        tips = K.forward(self.machine, np.array([z0, z1], float)).tip
        chord = float(np.linalg.norm(tips[1] - tips[0]))
        st = self.machine.stage
        if not (chord > 0 and math.isfinite(chord)):
            return _NO_SPEED
        v = dz * (tip_speed / chord)
        vmax = float(np.max(v))
        if vmax > st.max_speed:
            v = v * (st.max_speed / vmax)
        v = np.maximum(v, st.microstep)
        v.flags.writeable = False
        return v

    def _move_done(self, s: ControllerState, rep, status) -> bool:
        """Every stage of the move idle and at its command (within the microstep tolerance)."""
        m, st, r, zc, tol = s.move_mask.tolist(), status.tolist(), rep.tolist(), s.z_cmd.tolist(), self._zq_tol
        for i in range(3):
            if m[i] and not (st[i] == MOTOR_IDLE and abs(r[i] - zc[i]) <= tol):
                return False
        return True

    def _window_ready(self, s, context, rep):
        """The laser window if it holds n_average samples taken at the present stage readings."""
        w: LaserWindow = self._in_win.Eval(context)
        if w.n >= s.job.n_average and np.array_equal(w.z, rep):
            return w
        return None

    def _estimate_ready(self, s, context, rep):
        if self._window_ready(s, context, rep) is None:
            return None
        est: TipEstimate = self._in_est.Eval(context)
        return est if est.ok else None

    def _release(self, s: ControllerState, after: Mode, t: float, rep):
        self._enter(s, Mode.RELEASE, t)
        s.after = after
        s.rel = 0
        s.stop = True
        self._command(s, rep)  # "stay where you are" (taken as seen when the stop drops)

    def _z_at(self, s: ControllerState, sv: float) -> np.ndarray:
        """Stage heights at arc length sv on the approach line (linear beyond its ends)."""
        g, Z = s.s_grid, s.z_grid
        if sv <= g[0]:
            k = 0
        elif sv >= g[-1]:
            k = len(g) - 2
        else:
            k = int(np.searchsorted(g, sv, side="right") - 1)
        f = (sv - g[k]) / (g[k + 1] - g[k])
        return Z[k] + f * (Z[k + 1] - Z[k])

    def _s_of(self, s: ControllerState, z) -> float:
        """Arc length of the line point nearest to stage heights z (local projection)."""
        best, best_d = 0.0, math.inf
        g, Z = s.s_grid, s.z_grid
        for k in range(len(g) - 1):
            dz = Z[k + 1] - Z[k]
            f = float(np.clip((z - Z[k]) @ dz / (dz @ dz), -10.0 if k == 0 else 0.0, 1.0))
            d = float(np.linalg.norm(Z[k] + f * dz - z))
            if d < best_d:
                best, best_d = g[k] + f * (g[k + 1] - g[k]), d
        return best

    def _start_stream(self, s: ControllerState, mode: Mode, s_from: float, s_to: float, speed: float, t: float):
        self._enter(s, mode, t)
        s.s = s_from
        s.s_end = s_to
        s.speed = speed
        s.t_slow = math.inf
        s.t_rest = math.inf
        s.rel_armed = False
        duration = abs(s_to - s_from) / speed
        self._wait(s, Wait.STREAM, t, duration + s.job.move_timeout)

    def _stream_step(self, s: ControllerState) -> bool:
        """Advance the setpoint one tick; True when the end of the line is commanded."""
        step = s.speed * self.period
        if s.mode == Mode.TOUCH:  # fast up to touch_backoff before the first stop, then slow
            thr = s.s_slow
            if s.s < thr:
                s.s = min(s.s + step, thr)
            elif s.s < s.s_end:
                # The slow part is one move per stage (not a stream of tiny ones): each
                # stage's speed limit (motors.speed, Zaber Set Target Speed) is its share
                # of the line's stage travel, so the stages arrive together and the tip
                # runs along the line at touch_speed (over these tens of um the line is
                # straight in stage space). Floor: one microstep per second.
                dz = np.abs(self._z_at(s, s.s_end) - self._z_at(s, s.s))
                v = dz * (s.job.touch_speed / (s.s_end - s.s))
                s.v_stage = np.maximum(v, self.machine.stage.microstep)
                s.s = s.s_end
        elif s.s_end >= s.s:
            s.s = min(s.s + step, s.s_end)
        else:
            s.s = max(s.s - step, s.s_end)
        self._command(s, self._z_at(s, s.s))
        return s.s == s.s_end

    # ------------------------------------------------------------------ update
    def _update(self, context, state):
        t = context.get_time()
        s = self.state(context)
        cmds = self._in_cmd.Eval(context) if self._in_cmd.HasValue(context) else ()
        if s.mode == Mode.FAULT and len(cmds) == s.n_seen and s.cmd is None:
            return EventStatus.DidNothing()  # the state stays as it is
        s0, s = s, s.clone()  # shallow: fields are replaced, never mutated in place
        if len(cmds) > s.n_seen:
            self._take_commands(s, t, cmds)
        rep = self._in["motors.position_reported"].Eval(context)
        status = self._in["motors.status"].Eval(context)
        lstat = self._in["lasers.status"].Eval(context)
        trig = self._in["probe.triggered"].Eval(context)[0] > 0.5
        over = self._in["probe.overtravel"].Eval(context)[0] > 0.5
        self._step(s, t, rep, status, lstat, trig, over, context)
        if s.same_as(s0):
            # A waiting tick: nothing changed. Did nothing: the framework keeps the state,
            # and the outputs computed from it stay valid.
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._g).set_value(s)

    def _checks(self, s, t, rep, status, lstat, trig, over) -> bool:
        if over:
            self._fault(s, t, "probe overtravel: the stylus exceeded its overtravel (emergency stop)")
            return False
        st = status.tolist()
        for k in range(3):
            if st[k] == MOTOR_STALLED:
                self._fault(s, t, f"stage {LEG_NAMES[k]} stalled or stopped answering (status 13) at reported z = "
                                  f"{rep[k] * 1e3:.4f} mm")
                return False
        ls = lstat.tolist()
        for k in range(3):
            if ls[k] != 0:
                code = int(ls[k])
                self._fault(s, t, f"laser {LEG_NAMES[k]} out of range: status {code} "
                                  f"({LASER_CODES.get(code, 'no valid measurement')})")
                return False
        if trig and s.mode not in _TRIGGER_OK:
            self._fault(s, t, "unexpected probe trigger while moving (collision?) at reported z = "
                              f"{_mm(rep)}")
            return False
        if t > s.deadline + 1e-9:
            self._fault(s, t, f"timeout: waited more than {s.deadline - s.t_mode:.3f} s for "
                              f"{s.wait.name.lower()} in mode {s.mode.name}")
            return False
        return True

    def _step(self, s: ControllerState, t, rep, status, lstat, trig, over, context):
        if s.mode == Mode.FAULT:
            if isinstance(s.cmd, C.ClearFault) and np.all(status == MOTOR_IDLE):
                self._end_command(s, t, C.DONE)
                s.fault = ""
                self._enter(s, Mode.INIT, t)
                s.deadline = t + s.job.startup_timeout
            return
        if not self._checks(s, t, rep, status, lstat, trig, over):
            return
        job = s.job
        mode = s.mode
        if mode == Mode.INIT:
            if np.all(status == MOTOR_IDLE):
                s.z_known = rep.copy()
                s.z_cmd = rep.copy()
                self._release(s, Mode.IDLE, t, rep)
            return
        if mode == Mode.HALT:
            if np.all(status == MOTOR_IDLE):
                self._release(s, Mode.IDLE, t, rep)
            return
        if mode == Mode.IDLE:
            if s.pending:
                self._begin_command(s, t, rep)
            return
        if mode == Mode.RELEASE:
            s.rel += 1
            if s.rel == 1:
                s.stop = False
            elif s.rel >= 2:
                after = s.after
                if after == Mode.RETRACT:
                    self._start_stream(s, Mode.RETRACT, s.s_stop, s.s_stop - job.retract_distance,
                                       job.retract_speed, t)
                elif after == Mode.BACKOFF:
                    # Back until the probe has released and at least to s_slow - backoff
                    # (at most retract_distance: then it is a fault).
                    self._start_stream(s, Mode.BACKOFF, s.s_stop, s.s_stop - job.retract_distance,
                                       job.retract_speed, t)
                else:
                    self._enter(s, Mode.IDLE, t)
                    if s.pending:
                        self._begin_command(s, t, rep)
            return
        if mode == Mode.TRANSIT:
            self._do_transit(s, t, rep, status, context)
            return
        if mode == Mode.POSITION:
            if self.strategy == "sequential":
                self._do_position_sequential(s, t, rep, status, context)
            else:
                self._do_position_coordinated(s, t, rep, status, context)
            return
        if mode == Mode.APPROACH:
            self._do_approach(s, t, rep, status, trig, context)
            return
        if mode == Mode.TOUCH:
            if trig or self._halted(s, rep, status):
                if s.s <= s.s_slow + 1e-12 or t - s.t_slow < self.TRIGGER_LATENCY:
                    # Early: triggered (or halted by the interlock) before the slow part began,
                    # or so soon after that the probe may have been deflected at its start (its
                    # trigger reaching the controller late, as through a serial probe line): the
                    # start lies beyond the surface (the first touch's last untriggered reading
                    # came after the contact). Never the measured touch: move the start back and
                    # touch again (see STOPPING), or fail.
                    if s.early >= self.MAX_EARLY:
                        self._fault(s, t, f"probe triggered before the slow touch began (or less than "
                                          f"{self.TRIGGER_LATENCY:.3g} s after it began) {s.early + 1} times, "
                                          f"the last slow-touch start {(s.s_stop - s.s_slow) * 1e6:.1f} um before "
                                          f"the previous stop: the trigger reaches the controller too late (or the "
                                          f"probe chatters); no point recorded (nominal contact "
                                          f"{_mm(s.target.contact)})")
                        return
                    s.early += 1
                    s.early_pending = True
                self._enter(s, Mode.STOPPING, t)
                s.stop = True
                self._wait(s, Wait.IDLE, t, job.stop_timeout)
                return
            if s.s_slow <= s.s < s.s_end:
                if not (np.all(status == MOTOR_IDLE) and np.all(np.abs(rep - s.z_cmd) <= self._zq_tol)):
                    return  # the fast part comes to rest at the slow-touch start before the slow move
                s.t_slow = t  # the slow part begins (this tick's command)
            if self._stream_step(s) and np.all(status == MOTOR_IDLE) and \
                    np.all(np.abs(rep - s.z_cmd) <= self._zq_tol):
                if s.s < s.s_grid[-1]:
                    # The surface was not where the first touch put it (the stages' count
                    # drifted against the carriages, or the part moved): search again at
                    # approach speed; after MAX_RETOUCH failures that touch is recorded
                    # (a single touch, flagged in the point's ``touches``).
                    s.retries += 1
                    s.touch = 0
                    self._start_stream(s, Mode.APPROACH, s.s, s.s_grid[-1], job.approach_speed, t)
                    s.rep_prev = rep
                    return
                self._fault(s, t, f"probe did not trigger on the slow touch within "
                                  f"{(s.s_end - s.s_slow) * 1e6:.1f} um of travel, {s.retries + 1} attempts "
                                  f"(nominal contact {_mm(s.target.contact)})")
            return
        if mode == Mode.STOPPING:
            if np.all(status == MOTOR_IDLE):
                s.s_stop = self._s_of(s, rep)
                if s.early_pending:
                    s.early_pending = False
                    # Back by a step doubled at each restart (the start's error is the unknown
                    # trigger latency x approach speed), but not behind the back-off's release
                    # reading (minus touch_backoff), which the last restart takes: the probe
                    # was seen untriggered there, late as the trigger may be.
                    step = max(self.EARLY_TIME * job.approach_speed, 10.0 * job.touch_backoff,
                               2.0 * self.TRIGGER_LATENCY * job.touch_speed) * 2.0 ** (s.early - 1)
                    new = s.s_slow - step
                    floor = s.s_rel - job.touch_backoff
                    if math.isfinite(floor) and floor < s.s_slow and (new < floor or s.early >= self.MAX_EARLY):
                        new = floor
                    s.s_slow = new
                    self._release(s, Mode.BACKOFF, t, rep)
                    return
                if s.touch == 0:
                    # The first contact lies between the last untriggered tick and the stop:
                    # the slow touch starts touch_backoff before that tick's position.
                    s.s_slow = self._s_of(s, s.rep_prev) - job.touch_backoff
                if s.touch == 0 and job.touch_speed > 0 and s.retries < self.MAX_RETOUCH:
                    s.touch = 1
                    self._release(s, Mode.BACKOFF, t, rep)
                else:
                    self._enter(s, Mode.READ, t)
                    self._wait(s, Wait.SAMPLES, t, job.sample_timeout)
            return
        if mode == Mode.READ:
            est = self._estimate_ready(s, context, rep)
            if est is not None:
                self._record(s, t, est)
                self._release(s, Mode.RETRACT, t, rep)
            return
        if mode in (Mode.BACKOFF, Mode.RETRACT):
            if mode == Mode.BACKOFF:
                if trig:
                    s.rel_armed = True  # the first untriggered reading from now on is a release
                elif s.rel_armed:
                    # Seen released here: however late that news came, the probe released
                    # further in (the stages move out), so it is untriggered at this reading.
                    s.rel_armed = False
                    s.s_rel = max(s.s_rel, self._s_of(s, rep))
            if mode == Mode.BACKOFF and not trig and s.s <= s.s_slow - self._backoff:
                s.s_end = s.s  # released and far enough back: stop here
            end = self._stream_step(s)
            if end and np.all(status == MOTOR_IDLE) and np.all(np.abs(rep - s.z_cmd) <= self._zq_tol):
                if trig:
                    if s.t_rest == math.inf:
                        s.t_rest = t
                    if t - s.t_rest < self.TRIGGER_LATENCY:
                        return  # at rest: the release may reach the controller late
                    self._fault(s, t, f"probe still triggered after moving {abs(s.s_stop - s.s) * 1e6:.1f} um "
                                      f"off the surface ({mode.name.lower()}), {t - s.t_rest:.3f} s at rest")
                    return
                if mode == Mode.BACKOFF:
                    # Back to s_slow at retract speed (this takes up the backlash again),
                    # then on at touch_speed.
                    self._start_stream(s, Mode.TOUCH, s.s, s.s_stop + job.touch_overrun, job.retract_speed, t)
                    s.deadline += (s.s_stop + job.touch_overrun - s.s_slow) / job.touch_speed
                else:
                    self._end_command(s, t, C.DONE, point=len(s.points) - 1)
                    self._enter(s, Mode.IDLE, t)
                    if s.pending:
                        self._begin_command(s, t, rep)
            return

    def _halted(self, s: ControllerState, rep, status) -> bool:
        """Stages idle short of the stream command in effect: the interlock stopped them.

        A trigger shorter than a controller tick (a probe chattering at the
        threshold) stops the stages through the interlock without being seen
        at a tick; this catches it. (Called before the tick's new command: the
        stages had one tick to reach or be moving toward ``z_cmd``.)
        """
        st = status.tolist()
        if not (st[0] == MOTOR_IDLE and st[1] == MOTOR_IDLE and st[2] == MOTOR_IDLE):
            return False
        r, zc, tol = rep.tolist(), s.z_cmd.tolist(), self._zq_tol
        d = [abs(r[0] - zc[0]), abs(r[1] - zc[1]), abs(r[2] - zc[2])]
        if d[0] != d[0] or d[1] != d[1] or d[2] != d[2]:
            return False  # as max() of an array holding NaN (NaN > tol is False)
        return d[0] > tol or d[1] > tol or d[2] > tol

    # ---------------------------------------------------------------- commands
    def _event(self, s: ControllerState, cmd, status: str, t: float, reason: str = "", point: int = -1):
        s.events = s.events.append(C.CommandEvent(id=cmd.id, command=cmd.name, status=status, t=t,
                                                  reason=reason, point=point))

    def _end_command(self, s: ControllerState, t: float, status: str, reason: str = "", point: int = -1):
        if s.cmd is not None:
            self._event(s, s.cmd, status, t, reason, point)
        s.cmd = None
        s.target = None

    def _cancel_pending(self, s: ControllerState, t: float, reason: str):
        for c in s.pending:
            self._event(s, c, C.FAILED, t, reason)
        s.pending = ()

    def _take_commands(self, s: ControllerState, t: float, cmds):
        """New commands from the input: queue them; Stop and Abort act now."""
        new = tuple(cmds[s.n_seen:])
        s.n_seen = len(cmds)
        for c in new:
            self._event(s, c, C.QUEUED, t)
            if isinstance(c, C.PtMeas):
                s.n_ptmeas += 1
            if isinstance(c, C.URGENT):
                self._urgent(s, t, c)
            elif s.mode == Mode.FAULT and not isinstance(c, C.ClearFault):
                self._event(s, c, C.FAILED, t, f"the machine is in its fault state ({s.fault}); send ClearFault")
            elif isinstance(c, C.ClearFault) and s.mode != Mode.FAULT:
                self._event(s, c, C.DONE, t, "no fault to clear")
            elif isinstance(c, C.ClearFault):
                if s.cmd is None:
                    s.cmd = c
                    self._event(s, c, C.RUNNING, t)
                else:
                    self._event(s, c, C.FAILED, t, "a ClearFault is already waiting for the stages to stop")
            else:
                s.pending = s.pending + (c,)

    def _urgent(self, s: ControllerState, t: float, c):
        """Stop / Abort: stages stopped at once, the running command failed, the queue cancelled."""
        why = f"{'stopped' if isinstance(c, C.Stop) else 'aborted'} by {c.name} {c.id}"
        self._event(s, c, C.RUNNING, t)
        if s.mode == Mode.FAULT:
            self._cancel_pending(s, t, why)
            self._event(s, c, C.DONE, t, "the stages were stopped already (fault state)")
            return
        if s.cmd is not None:
            self._event(s, s.cmd, C.FAILED, t, why)
            s.cmd, s.target = None, None
        self._cancel_pending(s, t, f"cancelled: {why}")
        s.stop = True
        s.v_stage = _NO_SPEED
        if isinstance(c, C.Abort):
            s.fault = f"{why} [mode {s.mode.name}, t = {t:.3f} s]"
            s.mode, s.t_mode, s.wait, s.deadline = Mode.FAULT, t, Wait.NONE, math.inf
        else:
            self._enter(s, Mode.HALT, t)
            s.stop = True
            self._wait(s, Wait.IDLE, t, s.job.stop_timeout)
        self._event(s, c, C.DONE, t)

    def _begin_command(self, s: ControllerState, t: float, rep):
        """Start the first queued command (IDLE): plan it, or refuse it (FAULT) before any motion."""
        c = s.pending[0]
        s.pending = s.pending[1:]
        s.cmd = c
        self._event(s, c, C.RUNNING, t)
        if isinstance(c, C.SetProbingParams):
            from dataclasses import replace

            try:
                values = c.as_dict()
                unknown = sorted(set(values) - set(C.PROBING_PARAMS))
                if unknown:
                    raise ValueError(f"unknown probing parameter(s) {unknown} (known: {', '.join(C.PROBING_PARAMS)})")
                s.job = replace(s.job, **values).validate()
            except (ValueError, TypeError) as e:
                self._end_command(s, t, C.FAILED, f"SetProbingParams refused: {e}")
                return
            self._end_command(s, t, C.DONE)
            return
        if isinstance(c, C.SetMotionParams):
            values = c.as_dict()
            unknown = sorted(set(values) - set(C.MOTION_PARAMS))
            v = values.get("transit_speed", s.transit_speed)
            if unknown:
                self._end_command(s, t, C.FAILED, f"SetMotionParams refused: unknown motion parameter(s) {unknown} "
                                                  f"(known: {', '.join(C.MOTION_PARAMS)})")
            elif not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                self._end_command(s, t, C.FAILED, f"SetMotionParams refused: transit_speed = {v!r} must be a finite "
                                                  "speed >= 0 m/s (0: the stages' configured speed)")
            else:
                s.transit_speed = float(v)
                self._end_command(s, t, C.DONE)
            return
        try:
            s.target = self._plan_command(s, c)
        except ValueError as e:
            self._fault(s, t, f"{c.name} refused before motion: {e}")
            return
        self._begin_point(s, t)

    def _plan_command(self, s: ControllerState, c) -> ProbePoint:
        """The path of a motion command from the commanded stage heights (ValueError: refused)."""
        job = s.job
        rb = float(self.machine.probe.stylus_ball_radius)
        here = K.forward(self.machine, s.z_cmd[None]).tip[0]
        if isinstance(c, C.PtMeas):
            nominal = np.asarray(c.nominal, float)
            d = np.asarray(c.direction, float)
            if nominal.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(nominal)) and
                                                                np.all(np.isfinite(d))):
                raise ValueError(f"PtMeas needs a finite nominal point and direction (3 values each), got "
                                 f"{c.nominal!r}, {c.direction!r}")
            nd = float(np.linalg.norm(d))
            if not nd > 0:
                raise ValueError("PtMeas direction is zero")
            d = d / nd
            start = nominal - job.approach_distance * d
            if c.waypoints:
                wps = np.asarray(c.waypoints, float).reshape(-1, 3)
            else:
                wps = self._transit(s, here, start - job.preposition_distance * d, start, nominal)
            return ProbePoint(contact=nominal, direction=d, waypoints=wps, normal=-d)
        if isinstance(c, C.GoTo):
            goal = np.asarray(c.tip, float)
            if goal.shape != (3,) or not np.all(np.isfinite(goal)):
                raise ValueError(f"GoTo needs a finite tip (3 values), got {c.tip!r}")
            wps = self._transit(s, here, goal, None, goal)
            return ProbePoint(contact=goal, direction=np.zeros(3), waypoints=wps)
        if isinstance(c, C.Home):
            goal = K.forward(self.machine, np.asarray(self.machine.reference_heights, float)[None]).tip[0]
            wps = self._transit(s, here, goal, None, goal)
            return ProbePoint(contact=goal, direction=np.zeros(3), waypoints=wps)
        raise ValueError(f"unknown command {c!r}")

    def _transit(self, s: ControllerState, here, pre, start, near):
        """``analysis.transit.plan_transit`` from the commanded stage heights (ValueError: refused)."""
        return plan_transit(self.machine, s.job, self.scene, s.z_cmd, here, pre, start, near)

    # ---------------------------------------------------------------- pieces
    def _begin_point(self, s: ControllerState, t: float):
        s.mode = Mode.TRANSIT
        s.t_mode = t
        s.wait = Wait.NONE
        s.deadline = math.inf
        s.wp = 0
        s.stage = 0
        s.touch = 0
        s.retries = 0
        s.early = 0
        s.early_pending = False
        s.s_rel = -math.inf
        s.t_point = t
        s.moves_point = 0

    def _do_transit(self, s: ControllerState, t, rep, status, context):
        wps = s.target.waypoints
        if isinstance(s.cmd, C.Home) and s.wp >= len(wps):  # Home: open-loop to the park pose
            self._end_command(s, t, C.DONE)
            self._enter(s, Mode.IDLE, t)
            return
        if not isinstance(s.cmd, C.Home) and s.wp >= len(wps) - 1:
            # the last waypoint is the approach start / the goal: laser-corrected move
            self._enter(s, Mode.POSITION, t)
            s.t_position = t
            s.stage = 0
            s.it = 0
            s.it_total = 0
            s.corr = np.zeros(3)
            self._request_plan(s, wps[-1], t)
            return
        if s.wait == Wait.NONE:
            self._request_plan(s, wps[s.wp], t)
            return
        if s.wait == Wait.PLAN:
            plan = self._planned(s, t, context, "unreachable transit waypoint: ")
            if plan is None:
                return
            s.z_target = plan.z.copy()
            s.stage = 0
            self._transit_move(s, t)
            return
        if s.wait == Wait.MOVE and self._move_done(s, rep, status):
            if s.job.transit_moves == "sequential" and s.stage < 2:
                s.stage += 1
                self._transit_move(s, t)
            else:
                s.wp += 1
                s.wait = Wait.NONE
                self._do_transit(s, t, rep, status, context)

    def _transit_move(self, s: ControllerState, t):
        if s.job.transit_moves == "sequential":
            mask = np.zeros(3, bool)
            mask[s.stage] = True
        else:
            mask = np.ones(3, bool)
        self._start_move(s, s.z_target, mask, t)

    def _position_done(self, s: ControllerState, t, believed):
        if isinstance(s.cmd, C.GoTo):  # positioned at the goal: the GoTo is done
            self._end_command(s, t, C.DONE)
            self._enter(s, Mode.IDLE, t)
            return
        target = s.target.waypoints[-1]
        ev = PositioningEvent(index=len(s.points), t=t, target=np.asarray(target, float).copy(),
                              believed=np.asarray(believed, float).copy(), iterations=s.it_total,
                              strategy=self.strategy, duration=t - s.t_position)
        s.positionings = s.positionings.append(ev)
        self._begin_approach(s, t)

    def _do_position_sequential(self, s: ControllerState, t, rep, status, context):
        job = s.job
        if s.wait == Wait.PLAN:
            plan = self._planned(s, t, context)
            if plan is None:
                return
            s.z_plan = plan.z.copy()
            s.stage, s.it, s.corr = 0, 0, np.zeros(3)
            s.z_known = rep.copy()
            k, _ = SEQ_ORDER[0]
            self._seq_move(s, k, t)
            return
        k, held = SEQ_ORDER[s.stage]
        if s.wait == Wait.MOVE:
            self._sample_when_moved(s, t, rep, status)
            return
        if s.wait == Wait.SAMPLES:
            win = self._window_ready(s, context, rep)
            if win is None:
                return
            legs = win.legs
            s.legs_last = legs.copy()
            # Thesis step 5-6: z_k* = z_held + dz from the law of cosines between legs k and
            # held; z_held is the stationary motor's own position: its reading, backlash-
            # compensated by the estimator (z_carriage; the raw reading without compensation).
            z_held = win.z_carriage[held] if np.isfinite(win.z_carriage[held]) else rep[held]
            z_est, ok = K.sequential_pivot_heights(self.machine, held, z_held, legs[None], s.z_cmd[None])
            z_k = float(z_est[0, k])
            err = float(s.z_plan[k] - z_k)
            s.it += 1
            s.it_total += 1
            if abs(err) <= job.position_tolerance or s.it >= job.max_iterations:
                zk = s.z_known.copy()
                zk[k] = z_k
                s.z_known = zk
                if s.stage < 2:
                    s.stage += 1
                    s.it = 0
                    self._seq_move(s, SEQ_ORDER[s.stage][0], t)
                else:
                    # Step 10: the tip by the direct model from the lasers and the chain's pivots.
                    P = K.pivot_points(self.machine, s.z_known[None])
                    tip, _ = K.trilaterate(P, legs[None])
                    self._position_done(s, t, tip[0])
                return
            c = s.corr.copy()
            c[k] = float(np.clip(c[k] + err, -job.max_correction, job.max_correction))
            s.corr = c
            self._seq_move(s, k, t)

    def _seq_move(self, s: ControllerState, k: int, t):
        mask = np.zeros(3, bool)
        mask[k] = True
        z = s.z_cmd.copy()
        z[k] = s.z_plan[k] + s.corr[k]
        if z[k] == s.z_cmd[k]:  # nothing to move: go straight to sampling
            s.move_mask = mask
            self._wait(s, Wait.SAMPLES, t, s.job.sample_timeout)
            return
        self._start_move(s, z, mask, t)

    def _do_position_coordinated(self, s: ControllerState, t, rep, status, context):
        job = s.job
        target = s.target.waypoints[-1]
        if s.wait == Wait.PLAN:
            plan = self._planned(s, t, context)
            if plan is None:
                return
            if s.it == 0:
                s.z_plan = plan.z.copy()
            if np.array_equal(plan.z, s.z_cmd):
                s.move_mask = np.ones(3, bool)
                self._wait(s, Wait.SAMPLES, t, job.sample_timeout)
            else:
                self._start_move(s, plan.z, np.ones(3, bool), t)
            return
        if s.wait == Wait.MOVE:
            self._sample_when_moved(s, t, rep, status)
            return
        if s.wait == Wait.SAMPLES:
            est = self._estimate_ready(s, context, rep)
            if est is None:
                return
            e = np.asarray(target, float) - est.tip
            s.it += 1
            s.it_total += 1
            noise = 2.0 * math.sqrt(max(float(np.trace(est.cov)), 0.0)) if np.all(np.isfinite(est.cov)) else 0.0
            if np.linalg.norm(e) <= max(job.position_tolerance, noise) or s.it >= job.max_iterations:
                self._position_done(s, t, est.tip)
                return
            c = s.corr + e
            n = np.linalg.norm(c)
            if n > job.max_correction > 0:
                c = c * (job.max_correction / n)
            s.corr = c
            self._request_plan(s, np.asarray(target, float) + c, t)

    def _begin_approach(self, s: ControllerState, t):
        job = s.job
        tp = s.target
        self._enter(s, Mode.APPROACH, t)
        total = job.approach_distance + job.approach_overrun
        m = max(1, int(math.ceil(total / job.segment_length - 1e-9)))
        s.s_grid = np.linspace(0.0, total, m + 1)
        z = np.full((m + 1, 3), np.nan)
        z[0] = s.z_cmd
        s.z_grid = z
        s.n_planned = 0
        self._request_plan(s, tp.waypoints[-1] + s.s_grid[1] * tp.direction, t)

    def _do_approach(self, s: ControllerState, t, rep, status, trig, context):
        job = s.job
        tp = s.target
        if s.wait == Wait.PLAN:
            if trig:
                self._fault(s, t, "probe triggered before the approach started")
                return
            plan = self._planned(s, t, context, "approach line: ")
            if plan is None:
                return
            s.n_planned += 1
            Z = s.z_grid.copy()
            # Carry the positioning's correction along the line (stage errors are local).
            offset = s.z_cmd - s.z_plan if np.all(np.isfinite(s.z_plan)) else np.zeros(3)
            Z[s.n_planned] = plan.z + offset
            s.z_grid = Z
            if s.n_planned < len(s.s_grid) - 1:
                self._request_plan(s, tp.waypoints[-1] + s.s_grid[s.n_planned + 1] * tp.direction, t)
            else:
                self._start_stream(s, Mode.APPROACH, 0.0, s.s_grid[-1], job.approach_speed, t)
            return
        if s.wait == Wait.STREAM:
            if trig or self._halted(s, rep, status):
                if s.touch == 0 and s.t_mode == t:  # triggered at once: no earlier reading
                    s.rep_prev = rep
                self._enter(s, Mode.STOPPING, t)
                s.stop = True
                self._wait(s, Wait.IDLE, t, job.stop_timeout)
                return
            s.rep_prev = rep
            if self._stream_step(s) and np.all(status == MOTOR_IDLE) and \
                    np.all(np.abs(rep - s.z_cmd) <= self._zq_tol):
                self._fault(s, t, f"probe did not trigger within {s.s_grid[-1] * 1e3:.3f} mm of travel "
                                  f"(approach_distance {job.approach_distance * 1e3:.3f} mm + overrun "
                                  f"{job.approach_overrun * 1e3:.3f} mm) toward the nominal contact "
                                  f"{_mm(tp.contact)}")

    def _record(self, s: ControllerState, t, est: TipEstimate):
        tp = s.target
        tip_chain = np.full(3, np.nan)
        if np.all(np.isfinite(s.z_known)):
            P = K.pivot_points(self.machine, s.z_known[None])
            tc, ok = K.trilaterate(P, est.legs[None])
            tip_chain = tc[0]
        rec = MeasuredPoint(index=len(s.points), t=t, tip=est.tip.copy(), cov=np.asarray(est.cov).copy(),
                            nominal=np.asarray(tp.contact, float).copy(), direction=np.asarray(tp.direction).copy(),
                            z_reported=est.z.copy(), z_carriage=est.z_carriage.copy(), laser=est.laser.copy(),
                            n_samples=est.n, tip_chain=tip_chain,
                            t_start=s.t_point, touches=2 if s.touch == 1 else 1,
                            moves=s.moves_point, estimator=est.method)
        s.points = s.points.append(rec)
