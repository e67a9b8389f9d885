"""The I++ DME server: one executor, one simulator thread, one TCP session at a time.

The machine behind the session is ``diagrams.live_machine.SimMachine`` (the job
diagram on its own simulator thread; clients put commands and wait for events).

``DmeSession`` maps I++ commands onto executor commands (``systems/commands.py``):
Home, GoTo, PtMeas, SetProbingParams (Tool.PtMeasPar), Abort (AbortE), ClearFault
(ClearAllErrors). Commands with command tags run one after the other on the
session's worker thread; event commands (``E`` tags) run at once on the reader
thread. ``DmeServer`` listens on TCP (loopback by default), serves one client
at a time and refuses a second one with an ``E0000`` error line.

Units on the wire: mm, mm/s, mm/s^2, degrees. I++ MachineCsy = our machine frame
(m, BUILD.md "Frames and units") shifted to the work envelope's centre
(``Machine.envelope_centre``), in mm; PartCsy on top (``protocol.Frames``).
"""
from __future__ import annotations

import math
import queue
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from diagrams.ippdme import protocol as P
from diagrams.live_machine import TERMINAL, SimMachine, Snapshot
from systems import commands as C

TOOLS = ("Probe1", "NoTool", "RefTool")  # Probe1: the TP8 with its stylus (ball centre = reference point)
MEASURING_TOOL = "Probe1"
# Normal commands accepted while the server is in its error state.
ALLOWED_IN_ERROR = {"ClearAllErrors", "GetErrorInfo", "GetXtdErrStatus", "EndSession", "StartSession",
                    "StopDaemon", "StopAllDaemons", "GetDMEVersion", "IsHomed", "IsUserEnabled", "Get",
                    "GetCoordSystem", "GetCsyTransformation", "GetMachineClass", "EnumTools", "GetProp",
                    "EnumProp", "EnumAllProp"}
ALLOWED_WITHOUT_SESSION = {"StartSession", "GetDMEVersion", "GetErrorInfo", "GetMachineClass"}
KNOWN_CSY = ("MachineCsy", "MoveableMachineCsy", "MultipleArmCsy", "PartCsy", "JogDisplayCsy", "JogMoveCsy",
             "SensorCsy")


# --------------------------------------------------------------------------
# Mapping executor failures to I++ errors
# --------------------------------------------------------------------------
# Driver exceptions (``HardwareFault.kind``) meaning the device stopped answering or its link broke.
SILENT_DEVICE = ("DeviceTimeout", "StaleStream", "SerialException", "did not answer", "stopped answering",
                 "not streaming", "closed")


def executor_error(reason: str, hardware_fault: str = "") -> P.DmeError:
    """The I++ error (spec 1.4.3 section 8.2) for an executor failure ``reason``; ``hardware_fault``:
    the device's own cause on the machine (``Snapshot.hardware_fault``), appended to the text.

    Device faults (severity 3: the stages are stopped and the user must look; ClearAllErrors recovers):
    a device that stops answering -> 0503 "Controller communications failure" (the spec's default 9,
    "fatal server error", lowered: the server runs on and recovers when the device answers again); a
    stalled stage -> 2502 "Axis position error"; a laser without a valid reading (our scales) -> 2503
    "Scale read head failure" (default 9, lowered likewise); probe overtravel (the stylus pushed past its
    trigger travel: it ran into something; the executor's emergency stop) -> 2504 "Collision"."""
    r = reason.lower()
    hw = hardware_fault
    if "aborted by" in r or "stopped by" in r or "cancelled" in r:
        e = P.DmeError(6, reason)
    elif hw and any(k.lower() in hw.lower() for k in SILENT_DEVICE):
        e = P.DmeError(503, reason, severity=3)
    elif "did not trigger" in r:
        e = P.DmeError(1006, reason)
    elif "unexpected probe trigger" in r:
        e = P.DmeError(1001, reason)
    elif "overtravel" in r:
        e = P.DmeError(2504, reason)
    elif "stalled" in r:
        e = P.DmeError(2502, reason)
    elif "laser" in r:
        e = P.DmeError(2503, reason, severity=3)
    elif "unreachable" in r or "envelope" in r or "travel" in r:
        e = P.DmeError(1008, reason)
    elif "safe path" in r or "keep-out" in r:
        e = P.DmeError(2504, reason)
    elif "fault state" in r:
        e = P.DmeError(1000, reason)
    else:
        e = P.DmeError(511, reason)
    if hw:
        e = P.DmeError(e.code, f"{e.detail}; cause: {hw}", e.severity)
    return e


@dataclass
class Daemon:
    tag: str
    keys: list
    dis: float | None  # [mm]
    period: float | None  # [s] (simulated time)
    last_p: np.ndarray | None = None
    last_t: float = -math.inf


# --------------------------------------------------------------------------
# One client session
# --------------------------------------------------------------------------
class DmeSession:
    """I++ DME 1.4 commands on the executor. ``send(line)`` writes one line (without CR LF)."""

    MOTION_TIMEOUT = 900.0  # wall seconds a single motion command may take
    # [s] a device fault (Snapshot.hardware_fault) the executor has not turned into a failed command
    # within this ends the command with the device's error: SimMachine stops the stages 0.5 s after
    # such a fault; the executor's own FAULT path normally ends the command within one tick.
    DEVICE_FAULT_GRACE = 1.0

    def __init__(self, machine: SimMachine, send):
        self.m = machine
        self._send = send
        mach = machine.machine
        job = machine.scenario.job
        self.frames = P.Frames(centre=np.asarray(mach.envelope_centre, float))
        self.envelope_half = 0.5 * float(mach.envelope_size) * 1e3  # [mm]
        self.ball_radius = float(mach.probe.stylus_ball_radius)  # [m]
        from analysis.kinematics import max_tip_speed

        # GoToPar.Speed: the tip's speed along each transit move (SetMotionParams.transit_speed); its Max
        # (= Def) is the bound of the tip speed with every stage at its maximum: "as fast as the stages go".
        vt = max_tip_speed(mach, mach.stage.max_speed, safety=1.0)
        self.tools = {name: P.ToolParams.for_machine(mach.stage.max_speed, mach.stage.max_acceleration,
                                                     job.approach_speed, job.approach_distance,
                                                     job.approach_overrun, job.retract_distance, tip_max_speed=vt)
                      for name in TOOLS}
        self._speed_sent = 0.0  # the executor's transit_speed [m/s] (0: its default, the stages' own speed)
        for t in ("NoTool", "RefTool"):  # they do not measure
            self.tools[t].values["PtMeasPar.Speed"].act = self.tools[t].values["PtMeasPar.Speed"].default
        self.tools[MEASURING_TOOL].values["PtMeasPar.Speed"].min = 0.01  # >= job.touch_speed (5 um/s)
        self.started = False
        self.error_state = False
        self.last_error: P.DmeError | None = None
        self.last_cause = ""  # the line (or source) of the last error
        self.homed = False
        self.user_enabled = False
        self.tool = MEASURING_TOOL
        self.found_tool: str | None = None
        self.ptmeas_keys = ["X", "Y", "Z"]
        self.daemons: dict[str, Daemon] = {}
        self._lock = threading.RLock()
        self._q: queue.Queue = queue.Queue()
        self._closed = threading.Event()
        self._current: P.Command | None = None
        self._running_cid: int | None = None
        self._fault_seen = machine.snapshot().fault
        # command name -> handler (built once: a getattr of a fresh name string per command would churn
        # the interpreter's attribute cache, which the memory benchmark sees as growth)
        self._handlers = {n[5:]: getattr(self, n) for n in dir(type(self)) if n.startswith("_cmd_")}
        self._worker = threading.Thread(target=self._work, name="ippdme-worker", daemon=True)
        self._worker.start()
        machine.add_listener(self._on_snapshot)

    # ---------------------------------------------------------------- lines in / out
    def send(self, line: str):
        if not self._closed.is_set():
            self._send(line)

    def handle_line(self, line: str):
        try:
            cmd = P.parse_line(line)
        except P.LineError as e:
            if e.tag is None:
                self.send(P.error(P.UNSOLICITED_TAG, e, line[:80]))
            else:
                self.send(P.ack(e.tag))
                self.send(P.error(e.tag, e, line))
                self.send(P.done(e.tag))
            self._note_error(e, line)
            return
        self.send(P.ack(cmd.tag))
        if cmd.event:
            self._execute(cmd)
        else:
            self._q.put(cmd)

    def close(self):
        """The client went away: daemons off, a running motion stopped, the worker ended."""
        if self._closed.is_set():
            return
        self.m.remove_listener(self._on_snapshot)
        self.daemons.clear()
        if self._running_cid is not None:
            self.m.put(C.Stop())
        self._closed.set()
        self._q.put(None)  # wakes the worker at once
        self._worker.join(5.0)

    # ---------------------------------------------------------------- execution
    def _work(self):
        while not self._closed.is_set():
            try:
                cmd = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            if cmd is None:  # close()
                break
            self._current = cmd
            try:
                self._execute(cmd)
            finally:
                self._current = None

    def _note_error(self, e: P.DmeError, cause: str = ""):
        if e.code == 514 and self.error_state:  # keep the error that put the server in its error state
            return
        if e.needs_clear:
            with self._lock:
                self.error_state = True
                self.last_error = e
                self.last_cause = cause

    def _execute(self, cmd: P.Command):
        try:
            if not self.started and cmd.name not in ALLOWED_WITHOUT_SESSION:
                raise P.DmeError(508, "no session: send StartSession()")
            if cmd.name in P.NOT_APPLICABLE:
                raise P.DmeError(501, f"{cmd.name}: {P.NOT_APPLICABLE[cmd.name]}")
            if self.error_state and not cmd.event and cmd.name not in ALLOWED_IN_ERROR:
                why = self.last_error.text if self.last_error is not None else "error state"
                raise P.DmeError(514, f"the server is in its error state ({why})")
            handler = self._handlers.get(cmd.name)
            if handler is None:
                raise P.DmeError(501, cmd.name)
            handler(cmd)
        except P.DmeError as e:
            err = e
            self.send(P.error(cmd.tag, e, cmd.line))
            self._note_error(e, cmd.line)
        except Exception as e:  # a bug must not kill the session
            err = P.DmeError(511, f"{type(e).__name__}: {e}")
            self.send(P.error(cmd.tag, err, cmd.line))
            self._note_error(err, cmd.line)
        else:
            self.send(P.done(cmd.tag))
            return
        self.send(P.done(cmd.tag))
        if err.needs_clear and not cmd.event:
            self._flush_pending(f"pending after error {err.code:04d}")

    # Pending commands a severe error does not abort: those the spec lets the client send next (6.2.5).
    KEEP_AFTER_ERROR = {"ClearAllErrors", "GetXtdErrStatus", "GetErrStatusE"}

    def _flush_pending(self, why: str, keep_names=KEEP_AFTER_ERROR):
        """Abort the queued commands (spec 6.2.5: after an error of severity >= 2, and after AbortE):
        each gets 0006 with ``why`` and its %; those named in ``keep_names`` (and the close marker)
        stay queued in order."""
        keep = []
        while True:
            try:
                q = self._q.get_nowait()
            except queue.Empty:
                break
            if q is None or q.name in keep_names:
                keep.append(q)
            else:
                self.send(P.error(q.tag, P.DmeError(6, why), q.line))
                self.send(P.done(q.tag))
        for q in keep:
            self._q.put(q)

    def _data(self, cmd: P.Command, text: str):
        self.send(P.data(cmd.tag, text))

    def _run_executor(self, command: C.Command, timeout: float | None = None) -> C.CommandEvent:
        """Put ``command`` on the executor's queue and wait for its end; failures raise DmeError."""
        if not self.m.alive:
            raise P.DmeError(503, "the simulation is not running")
        if self._closed.is_set():
            raise P.DmeError(6, "the client disconnected")
        c = self.m.put(command)
        self._running_cid = c.id
        try:
            hw_since = [None]
            hw_before = self.m.snapshot().hardware_fault  # latched before: the executor refuses on its own

            def give_up() -> bool:  # the client went away, or a new device fault the executor does not end
                if self._closed.is_set():
                    return True
                hw = self.m.snapshot().hardware_fault
                if not hw or hw == hw_before:
                    return False
                now = time.monotonic()
                hw_since[0] = hw_since[0] or now
                return now - hw_since[0] > self.DEVICE_FAULT_GRACE

            ev = self.m.wait(c.id, timeout if timeout is not None else self.MOTION_TIMEOUT, cancelled=give_up)
            if ev is None and hw_since[0] is not None and not self._closed.is_set():
                self.m.put(C.Stop())  # (SimMachine has stopped the stages already: 0.5 s after the fault)
                snap = self.m.snapshot()
                self._fault_seen = snap.fault
                raise executor_error(f"{command.name} {c.id} ended by a device fault (the stages stopped)",
                                     snap.hardware_fault or "a device fault")
            if ev is None:
                if self._closed.is_set():
                    self.m.put(C.Stop())  # (close() sent one too, unless this command started after it)
                    raise P.DmeError(6, "the client disconnected")
                self.m.put(C.Stop())
                raise P.DmeError(511, f"{command.name} did not finish in time (stopped)")
            if ev.status == C.FAILED:
                snap = self.m.snapshot()
                self._fault_seen = snap.fault
                raise executor_error(ev.reason, snap.hardware_fault)  # on the machine: the device's own cause
            return ev
        finally:
            self._running_cid = None

    # ---------------------------------------------------------------- positions
    def _here_mm(self) -> np.ndarray:
        return self.frames.from_si(self.m.snapshot().tip)

    def _check_envelope(self, x_si):
        p = (np.asarray(x_si, float) - self.frames.centre) * 1e3
        if np.any(np.abs(p) > self.envelope_half + 1e-9):
            raise P.DmeError(1008, f"({', '.join(P.fmt_num(v, 3) for v in p)}) mm in MachineCsy; the envelope is "
                                   f"+-{P.fmt_num(self.envelope_half, 1)} mm about its centre")

    def _need_homed(self):
        if not self.homed:
            raise P.DmeError(507, "the machine is not homed: send Home()")

    def _target(self, vals: dict) -> np.ndarray:
        p = self._here_mm()
        for k, i in (("X", 0), ("Y", 1), ("Z", 2)):
            if k in vals:
                p[i] = vals[k]
        return p

    # ---------------------------------------------------------------- session commands
    def _cmd_StartSession(self, cmd):
        P.no_args(cmd)
        self.started = True

    def _cmd_EndSession(self, cmd):
        P.no_args(cmd)
        self.daemons.clear()
        self.started = False

    def _cmd_StopDaemon(self, cmd):
        if len(cmd.args) != 1 or cmd.args[0].kind != "call" or cmd.args[0].args is not None or \
                not P._TAG_EVT.match(cmd.args[0].name):
            raise P.DmeError(509, "StopDaemon needs an event tag, e.g. StopDaemon(E0010)")
        if self.daemons.pop(cmd.args[0].name, None) is None:
            raise P.DmeError(513, cmd.args[0].name)

    def _cmd_StopAllDaemons(self, cmd):
        P.no_args(cmd)
        if not self.daemons:
            raise P.DmeError(512)
        self.daemons.clear()

    def _cmd_AbortE(self, cmd):
        P.no_args(cmd)
        ab = self.m.put(C.Abort())  # the executor acts on it ahead of its queue
        # Wait for it to act (its next tick): else a ClearAllErrors right after would find the executor
        # not yet in FAULT, send no ClearFault, and the next motion would fail on the late fault.
        self.m.wait(ab.id, 10.0)
        with self._lock:
            self.error_state = True
            self.last_error = P.DmeError(6, "aborted by AbortE")
            self.last_cause = cmd.line
        self._flush_pending("aborted by AbortE", ALLOWED_IN_ERROR)  # ClearAllErrors and the harmless stay
        end = time.monotonic() + 10.0
        # The running command's error and its % go out before AbortE's % (the NIST order): wait for the
        # worker to finish it, not only for its executor command (that ends before its reply is sent).
        while self._current is not None and time.monotonic() < end:
            time.sleep(0.01)
        self._fault_seen = self.m.snapshot().fault

    def _cmd_ClearAllErrors(self, cmd):
        P.no_args(cmd)
        snap = self.m.snapshot()
        if snap.mode == "FAULT":
            self._run_executor(C.ClearFault(), timeout=60.0)
            end = time.monotonic() + 30.0
            while self.m.snapshot().mode in ("FAULT", "INIT", "RELEASE") and time.monotonic() < end:
                time.sleep(0.01)
        with self._lock:
            self.error_state = False
            self.last_error = None
        self._fault_seen = self.m.snapshot().fault

    def _cmd_GetErrorInfo(self, cmd):
        if len(cmd.args) != 1 or cmd.args[0].kind != "num" or not float(cmd.args[0].value).is_integer():
            raise P.DmeError(509, "GetErrorInfo needs an error number, e.g. GetErrorInfo(0513)")
        n = int(cmd.args[0].value)
        if n not in P.ERRORS:
            raise P.DmeError(504, f"no error {n:04d}")
        self._data(cmd, f'"{P.ERRORS[n][1]}"')

    def _cmd_GetErrStatusE(self, cmd):
        P.no_args(cmd)
        self._data(cmd, f"ErrStatus({1 if self.error_state else 0})")

    def _cmd_GetXtdErrStatus(self, cmd):
        P.no_args(cmd)
        self._data(cmd, f"IsHomed({int(self.homed)})")
        self._data(cmd, f"IsUserEnabled({int(self.user_enabled)})")
        e = self.last_error
        if self.error_state and e is not None:
            self._data(cmd, f'Error({e.severity}, {e.code:04d}, "{P._q(self.last_cause)}", "{P._q(e.text)}")')

    def _cmd_GetDMEVersion(self, cmd):
        P.no_args(cmd)
        self._data(cmd, f'DMEVersion("{P.DME_VERSION}")')

    def _cmd_GetMachineClass(self, cmd):
        P.no_args(cmd)
        self._data(cmd, 'GetMachineClass("CartCMM")')

    def _cmd_EnableUser(self, cmd):
        P.no_args(cmd)
        self.user_enabled = True

    def _cmd_DisableUser(self, cmd):
        P.no_args(cmd)
        self.user_enabled = False

    def _cmd_IsUserEnabled(self, cmd):
        P.no_args(cmd)
        self._data(cmd, f"IsUserEnabled({int(self.user_enabled)})")

    def _cmd_IsHomed(self, cmd):
        P.no_args(cmd)
        self._data(cmd, f"IsHomed({int(self.homed)})")

    # ---------------------------------------------------------------- motion
    def _sync_speed(self):
        """The active tool's GoToPar.Speed to the executor (SetMotionParams), if it changed since last sent."""
        p = self.tools[self.tool].values["GoToPar.Speed"]
        v = 0.0 if p.act >= p.max * (1 - 1e-6) else p.act * 1e-3  # Max (to the wire's 6 decimals): stages' own speed
        if v != self._speed_sent:
            try:
                self._run_executor(C.SetMotionParams(values=(("transit_speed", v),)), timeout=60.0)
            except P.DmeError as e:
                raise P.DmeError(509, f"Tool.GoToPar.Speed: {e.detail}") from None
            self._speed_sent = v

    def _cmd_Home(self, cmd):
        P.no_args(cmd)
        self._sync_speed()
        self._run_executor(C.Home())
        self.homed = True

    def _cmd_Get(self, cmd):
        keys = P.empty_keys(cmd, ("X", "Y", "Z"))
        if not keys:
            raise P.DmeError(502, "Get needs X(), Y() and/or Z()")
        p = self._here_mm()
        self._data(cmd, P.xyz(dict(zip("XYZ", p)), order=keys))

    def _cmd_GoTo(self, cmd):
        vals = P.axis_values(cmd, extra=())
        if not vals:
            raise P.DmeError(502, "GoTo needs X(), Y() and/or Z() with values")
        self._need_homed()
        goal = self.frames.to_si(self._target(vals))
        self._check_envelope(goal)
        self._sync_speed()
        self._run_executor(C.GoTo(tip=tuple(float(v) for v in goal)))

    def _cmd_PtMeas(self, cmd):
        vals = P.axis_values(cmd)
        if not any(k in vals for k in "XYZ"):
            raise P.DmeError(502, "PtMeas needs X(), Y() and/or Z()")
        self._need_homed()
        if self.tool != MEASURING_TOOL:
            raise P.DmeError(2002, f"{self.tool} does not measure: ChangeTool(\"{MEASURING_TOOL}\")")
        surf = self._target(vals)  # nominal surface point, current csy [mm]
        if "IJK" in vals:
            n = np.asarray(vals["IJK"], float)
        else:
            n = self._here_mm() - surf  # approach from where the probe is: the normal points back at it
        norm = float(np.linalg.norm(n))
        if not norm > 1e-12:
            raise P.DmeError(1010, "the surface normal (IJK, or the direction from the probe) is zero")
        n = n / norm
        n_si = self.frames.dir_to_si(n)
        surf_si = self.frames.to_si(surf)
        nominal = surf_si + self.ball_radius * n_si
        self._check_envelope(nominal)
        self._sync_speed()
        try:
            ev = self._run_executor(C.PtMeas(nominal=tuple(float(v) for v in nominal),
                                             direction=tuple(float(v) for v in -n_si)))
        except P.DmeError as e:
            if e.code != 1006:
                raise
            # No surface within Search: the probe goes back to the approach start (the executor holds
            # it at the end of the search line, in FAULT): ClearFault, then a GoTo there.
            approach = self.tools[MEASURING_TOOL].values["PtMeasPar.Approach"].act * 1e-3
            raise P.DmeError(1006, e.detail + self._retract_to(nominal + approach * n_si)) from None
        points = self.m.snapshot().points
        if not 0 <= ev.point < len(points):
            raise P.DmeError(511, f"PtMeas done without its point (index {ev.point})")
        centre = np.asarray(points[ev.point].tip, float)
        p = self.frames.from_si(centre - self.ball_radius * n_si)
        parts = []
        for k in self.ptmeas_keys:
            if k in "XYZ":
                parts.append(f"{k}({P.fmt_num(p['XYZ'.index(k)])})")
            elif k == "IJK":
                parts.append(P.ijk(n))
            elif k == "ER":
                parts.append(f"ER({P.fmt_num(self.ball_radius * 1e3)})")
        self._data(cmd, ", ".join(parts))

    def _retract_to(self, start_si) -> str:
        try:
            self._run_executor(C.ClearFault(), timeout=60.0)
            end = time.monotonic() + 30.0
            while self.m.snapshot().mode in ("FAULT", "INIT", "RELEASE") and time.monotonic() < end:
                time.sleep(0.01)
            self._run_executor(C.GoTo(tip=tuple(float(v) for v in start_si)))
        except P.DmeError as e:
            self._fault_seen = self.m.snapshot().fault
            return f"; the retract to the approach start failed: {e.text}"
        self._fault_seen = self.m.snapshot().fault
        return "; the probe retracted to the approach start"

    def _cmd_OnPtMeasReport(self, cmd):
        keys = P.empty_keys(cmd, ("X", "Y", "Z", "IJK", "ER"))
        if not keys:
            raise P.DmeError(502, "OnPtMeasReport needs at least one of X(), Y(), Z(), IJK(), ER()")
        self.ptmeas_keys = keys

    def _cmd_OnMoveReportE(self, cmd):
        if cmd.tag in self.daemons:
            raise P.DmeError(515, cmd.tag)
        keys, dis, period = [], None, None
        for a in cmd.args:
            if a.is_call("Dis") or a.is_call("Time"):
                if a.args is None or len(a.args) != 1 or a.args[0].kind != "num":
                    raise P.DmeError(509, f"{a.name} must be followed by a number in parentheses")
                v = float(a.args[0].value)
                if a.name == "Dis":
                    if dis is not None:
                        raise P.DmeError(502, "Dis given twice")
                    if not v > 0:
                        raise P.DmeError(510, f"Dis({P.fmt_num(v, 3)}) must be > 0 mm")
                    dis = v
                else:
                    if period is not None:
                        raise P.DmeError(502, "Time given twice")
                    if not v >= 0.05:
                        raise P.DmeError(510, f"Time({P.fmt_num(v, 3)}) must be >= 0.05 s (the report rate)")
                    period = v
                continue
            keys += P.empty_keys(P.Command(cmd.tag, cmd.name, (a,)), ("X", "Y", "Z"))
        if len(set(keys)) != len(keys):
            raise P.DmeError(502, "an axis given twice")
        self.daemons[cmd.tag] = Daemon(cmd.tag, keys, dis, period)

    # ---------------------------------------------------------------- tools and properties
    def _tool_named(self, name: str) -> str:
        if name not in TOOLS:
            raise P.DmeError(1502, f"{name!r} (tools: {', '.join(TOOLS)})")
        return name

    def _cmd_EnumTools(self, cmd):
        P.no_args(cmd)
        for t in TOOLS:
            self._data(cmd, f'"{t}"')

    def _cmd_FindTool(self, cmd):
        self.found_tool = self._tool_named(P.one_string(cmd))

    def _cmd_ChangeTool(self, cmd):
        self.tool = self._tool_named(P.one_string(cmd))  # nothing moves: the probe is fixed

    def _cmd_SetTool(self, cmd):
        self.tool = self._tool_named(P.one_string(cmd))

    def _cmd_GetChangeToolAction(self, cmd):
        self._tool_named(P.one_string(cmd))
        p = self._here_mm()
        self._data(cmd, f"ChangeToolAction(Switch, {P.xyz(dict(zip('XYZ', p)))})")

    def _alignment_mm(self) -> np.ndarray:
        return self.frames.dir_from_si((0.0, 0.0, 1.0))  # the stylus hangs vertically: tip -> head = +z

    def _cmd_AlignTool(self, cmd):
        if len(cmd.args) not in (4, 8) or any(a.kind != "num" for a in cmd.args):
            raise P.DmeError(502, "AlignTool(i, j, k, alpha) or AlignTool(i1, j1, k1, i2, j2, k2, alpha, beta)")
        v = np.array([float(a.value) for a in cmd.args[:3]])
        alpha = float(cmd.args[6 if len(cmd.args) == 8 else 3].value)
        if not np.linalg.norm(v) > 0:
            raise P.DmeError(1010, "the tool vector is zero")
        a = self._alignment_mm()
        ang = math.degrees(math.acos(max(-1.0, min(1.0, float(v @ a) / float(np.linalg.norm(v))))))
        if ang > alpha + 1e-9:
            raise P.DmeError(2002, f"the stylus is fixed along {P.ijk(a)}: {P.fmt_num(ang, 3)} deg from the "
                                   f"requested vector, more than {P.fmt_num(alpha, 3)} deg")
        out = [P.ijk(a)]
        if len(cmd.args) == 8:  # a symmetric stylus: any second vector orthogonal to the axis will do
            w = np.array([float(x.value) for x in cmd.args[3:6]])
            w = w - (w @ a) * a
            if not np.linalg.norm(w) > 1e-12:
                raise P.DmeError(1010, "the second tool vector is zero or along the stylus")
            out.append(P.ijk(w / np.linalg.norm(w)))
        self._data(cmd, ", ".join(out))

    def _prop_tool(self, which: str) -> str:
        if which == "Tool":
            return self.tool
        if self.found_tool is None:
            raise P.DmeError(508, "no FoundTool: send FindTool(\"name\") first")
        return self.found_tool

    def _get_props(self, cmd):
        if not cmd.args:
            raise P.DmeError(502, f"{cmd.name} needs at least one property")
        out = []
        for a in cmd.args:
            which, path = P.prop_query(a)
            if a.args:
                raise P.DmeError(502, f"{a}: a query ends with empty parentheses")
            tool = self._prop_tool(which)
            name = f"{which}.{'.'.join(path)}"
            if path == ["Name"]:
                out.append(f'{name}("{tool}")')
            elif path == ["Id"]:
                out.append(f'{name}("{TOOLS.index(tool) + 1}")')
            elif path == ["AvrRadius"]:
                out.append(f"{name}({P.fmt_num(self.ball_radius * 1e3 if tool == MEASURING_TOOL else 0.0)})")
            elif path == ["Alignment"]:
                out.append(f"{name}({', '.join(P.fmt_num(v) for v in self._alignment_mm())})")
            elif path and path[0] == "CollisionVolume":
                raise P.DmeError(506, "Tool.CollisionVolume (the executor keeps the stylus clear itself)")
            else:
                out.append(f"{name}({P.fmt_num(self.tools[tool].get(path))})")
        self._data(cmd, ", ".join(out))

    _cmd_GetProp = _get_props
    _cmd_GetPropE = _get_props

    # I++ PtMeasPar -> systems.job_spec.JobSpec fields (SI = wire value * 1e-3)
    PROBING = {"PtMeasPar.Speed": "approach_speed", "PtMeasPar.Approach": "approach_distance",
               "PtMeasPar.Search": "approach_overrun", "PtMeasPar.Retract": "retract_distance"}

    def _cmd_SetProp(self, cmd):
        if not cmd.args:
            raise P.DmeError(502, "SetProp needs at least one property with a value")
        changes = []
        for a in cmd.args:
            which, path = P.prop_query(a)
            if a.args is None or len(a.args) != 1 or a.args[0].kind != "num":
                raise P.DmeError(509, f"{a.name}: the value must be a number in parentheses")
            changes.append((self._prop_tool(which), path, float(a.args[0].value)))
        warnings, clamped = [], []
        for tool, path, v in changes:  # check all before changing any
            params = self.tools[tool]
            key, sub = params._split(path)
            if sub != "Act":
                raise P.DmeError(509, f"{'.'.join(path)}: only the actual value (Act) can be set")
            p = params.values[key]
            if not p.min <= v <= p.max:  # clamped to the limit, with the warning 0504
                warnings.append(f"{key} = {P.fmt_num(v, 4)} set to {P.fmt_num(min(max(v, p.min), p.max), 4)} "
                                f"(range [{P.fmt_num(p.min, 4)}, {P.fmt_num(p.max, 4)}])")
                v = min(max(v, p.min), p.max)
            clamped.append((tool, path, v))
        probing = {}
        for tool, path, v in clamped:
            key = self.tools[tool].set(path, v)
            if tool == MEASURING_TOOL and key in self.PROBING:
                probing[self.PROBING[key]] = v * 1e-3
        if probing:
            try:
                self._run_executor(C.SetProbingParams(values=tuple(sorted(probing.items()))), timeout=60.0)
            except P.DmeError as e:
                raise P.DmeError(509, e.detail) from None
        if warnings:
            raise P.DmeError(504, "; ".join(warnings))

    def _enum(self, cmd, all_: bool):
        if len(cmd.args) != 1:
            raise P.DmeError(502, f"{cmd.name} needs one property, e.g. {cmd.name}(Tool.PtMeasPar())")
        a = cmd.args[0]
        which, path = P.prop_query(a)
        if a.args:
            raise P.DmeError(509, f"{a}: must end with empty parentheses")
        tool = self._prop_tool(which)
        params = self.tools[tool]
        rows = params.enum_all(path) if all_ else params.enum(path)
        if not path:
            rows = rows + [("Name", "String"), ("Id", "String"), ("AvrRadius", "Number")]
        for name, kind in rows:
            self._data(cmd, f'"{name}", "{kind}"')

    def _cmd_EnumProp(self, cmd):
        self._enum(cmd, False)

    def _cmd_EnumAllProp(self, cmd):
        self._enum(cmd, True)

    # ---------------------------------------------------------------- coordinate systems
    def _csy_arg(self, a: P.Arg) -> str:
        if a.kind != "call" or a.args is not None or a.name not in KNOWN_CSY:
            raise P.DmeError(509, f"{a}: not a coordinate system ({', '.join(KNOWN_CSY)})")
        return a.name

    def _cmd_SetCoordSystem(self, cmd):
        if len(cmd.args) != 1:
            raise P.DmeError(502, "SetCoordSystem takes one argument")
        csy = self._csy_arg(cmd.args[0])
        if csy not in ("MachineCsy", "PartCsy"):
            raise P.DmeError(506, f"{csy}: only MachineCsy and PartCsy on this machine")
        self.frames.csy = csy

    def _cmd_GetCoordSystem(self, cmd):
        P.no_args(cmd)
        self._data(cmd, f"CoordSystem({self.frames.csy})")

    def _cmd_SetCsyTransformation(self, cmd):
        if len(cmd.args) != 7 or any(a.kind != "num" for a in cmd.args[1:]):
            raise P.DmeError(502, "SetCsyTransformation(PartCsy, X0, Y0, Z0, Theta, Psi, Phi)")
        csy = self._csy_arg(cmd.args[0])
        if csy != "PartCsy":
            raise P.DmeError(506, f"{csy}: only PartCsy has a transformation on this machine")
        self.frames.set_part(*[float(a.value) for a in cmd.args[1:]])

    def _cmd_GetCsyTransformation(self, cmd):
        if len(cmd.args) != 1:
            raise P.DmeError(502, "GetCsyTransformation takes one argument")
        csy = self._csy_arg(cmd.args[0])
        if csy != "PartCsy":
            raise P.DmeError(506, f"{csy}: only PartCsy has a transformation on this machine")
        vals = list(self.frames.part_origin) + list(self.frames.part_angles)
        self._data(cmd, f"GetCsyTransformation({', '.join(P.fmt_num(v) for v in vals)})")

    # ---------------------------------------------------------------- events from the machine
    def _on_snapshot(self, snap: Snapshot):
        if self._closed.is_set():
            return
        if self.daemons:
            p = self.frames.from_si(snap.tip)
            for d in list(self.daemons.values()):
                if not d.keys:
                    continue
                if d.last_p is None:
                    d.last_p, d.last_t = p, snap.t
                    continue
                moved = float(np.linalg.norm(p - d.last_p))
                if moved >= (d.dis if d.dis is not None else 1e-4) and \
                        (d.period is None or snap.t - d.last_t >= d.period - 1e-9):
                    d.last_p, d.last_t = p, snap.t
                    self.send(P.data(d.tag, P.xyz(dict(zip("XYZ", p)), order=d.keys)))
        # A fault while no command of ours runs: an unsolicited error.
        # (Not the fault of the client's own AbortE: that is answered by AbortE's replies.)
        if snap.mode == "FAULT" and snap.fault and snap.fault != self._fault_seen and self._running_cid is None \
                and self._current is None and "aborted by Abort" not in snap.fault:
            self._fault_seen = snap.fault
            e = executor_error(snap.fault, snap.hardware_fault)
            self.send(P.error(P.UNSOLICITED_TAG, e, "executor"))
            self._note_error(e, "executor")


# --------------------------------------------------------------------------
# TCP
# --------------------------------------------------------------------------
class _Outbox:
    """Reply lines to one client, in order. ``push`` (any thread: the reader, the worker, the
    simulator's listener) sends at once when nothing is waiting and the socket can take it (a
    non-blocking send: one thread hop less per reply), else queues the rest for the writer thread
    (``run``), which may block up to ``write_timeout``. ``drop(why)`` is called when the client does
    not take its replies (``max_lines`` waiting, or one not taken within ``write_timeout``) or the
    connection fails; nothing is sent after it. ``push`` never blocks."""

    def __init__(self, conn: socket.socket, max_lines: int, write_timeout: float, drop):
        self.conn, self.max_lines, self.write_timeout, self._drop = conn, int(max_lines), float(write_timeout), drop
        self._cond = threading.Condition()
        self._q: deque = deque()
        self._busy = False  # the writer is sending an item
        self._closed = False
        self._dead = False

    def _fail(self, why: str):  # with the lock held
        self._dead = True
        self._q.clear()
        self._cond.notify_all()
        self._drop(why)

    def push(self, line: str):
        data = (line + "\r\n").encode("ascii", "replace")
        with self._cond:
            if self._dead or self._closed:
                return
            if not self._q and not self._busy:
                try:
                    _, w, _ = select.select([], [self.conn], [], 0)
                    n = self.conn.send(data, socket.MSG_DONTWAIT) if w else 0
                except (BlockingIOError, InterruptedError, socket.timeout):
                    n = 0
                except (OSError, ValueError):
                    self._fail("the connection failed")
                    return
                if n == len(data):
                    return
                data = data[n:]
            if len(self._q) >= self.max_lines:
                self._fail(f"does not read its replies ({self.max_lines} lines waiting)")
                return
            self._q.append(data)
            self._cond.notify()

    def close(self):
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def run(self):
        while True:
            with self._cond:
                while not self._q and not self._closed and not self._dead:
                    self._cond.wait()
                if not self._q:
                    return
                data = self._q.popleft()
                self._busy = True
            try:
                self.conn.sendall(data)
                ok = True
            except socket.timeout:
                ok, why = False, f"took no reply for {self.write_timeout:.0f} s"
            except OSError:
                ok, why = False, "the connection failed"
            with self._cond:
                self._busy = False
                if not ok and not self._dead:
                    self._fail(why)


class DmeServer:
    """TCP listener: one client (session) at a time; a second one gets an E0000 error and is closed."""

    OUT_MAX = 10000  # reply lines waiting for a client before it counts as not reading
    WRITE_TIMEOUT = 10.0  # [s] a client must take a reply line within this
    # [s] a new client waits this long for the previous session's teardown (the reader sees the
    # close at once, the worker wakes at once, the writer flushes; a Stop is put, not awaited)
    # before it is refused: CMM software reconnects right after EndSession or a broken connection.
    HANDOVER_WAIT = 2.0

    def __init__(self, machine: SimMachine, host: str = "127.0.0.1", port: int = 1294, log=None):
        self.m = machine
        self.log = log or (lambda msg: None)
        # IPv4 or IPv6 as the host names it (127.0.0.1, ::1, a name): the first address it resolves to
        try:
            family, _, _, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                           flags=socket.AI_PASSIVE)[0]
        except socket.gaierror as e:
            raise OSError(f"host {host!r}: {e}") from None
        self._sock = socket.socket(family, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(sockaddr)
        self._sock.listen(4)
        self._sock.settimeout(0.2)
        self.address = self._sock.getsockname()
        self._stop = threading.Event()
        self._active: threading.Thread | None = None
        self._conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._accept_loop, name="ippdme-accept", daemon=True)

    def start(self) -> "DmeServer":
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join(5.0)
        for c in list(self._conns):
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._active is not None:
            self._active.join(5.0)
        self._sock.close()

    def _accept_loop(self):
        while not self._stop.is_set():
            try:
                conn, addr = self._sock.accept()
            except socket.timeout:
                continue
            except OSError:
                break
            if self._active is not None and self._active.is_alive():
                self._active.join(self.HANDOVER_WAIT)  # a session that is ending: let it end
            if self._active is not None and self._active.is_alive():
                err = P.DmeError(508, "another client holds the session (one session at a time)")
                try:
                    conn.sendall((P.error(P.UNSOLICITED_TAG, err, "connect") + "\r\n").encode("ascii"))
                finally:
                    conn.close()
                self.log(f"refused {addr[0]}:{addr[1]}: a session is active")
                continue
            self.log(f"client {addr[0]}:{addr[1]} connected")
            self._active = threading.Thread(target=self._serve, args=(conn, addr), name="ippdme-client",
                                            daemon=True)
            self._active.start()

    def _serve(self, conn: socket.socket, addr):
        """One client: a reader loop (here) and a writer thread. A client that does not take its
        replies (``OUT_MAX`` lines waiting, or a line not taken within ``WRITE_TIMEOUT``) is closed,
        which ends the session like a disconnect (a motion stopped)."""
        self._conns.append(conn)
        dropped = threading.Event()

        def drop(why: str):
            if not dropped.is_set():
                dropped.set()
                self.log(f"client {addr[0]}:{addr[1]}: {why}: closing the connection")
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

        try:
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 16)  # lines are short: no deep buffer
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # each reply line at once
        except OSError:
            pass
        conn.settimeout(self.WRITE_TIMEOUT)  # the writer's sendall; the reader waits in select()
        outbox = _Outbox(conn, self.OUT_MAX, self.WRITE_TIMEOUT, drop)
        push = outbox.push
        wt = threading.Thread(target=outbox.run, name="ippdme-writer", daemon=True)
        wt.start()
        session = DmeSession(self.m, push)
        buf = b""
        discarding = False  # inside a line longer than IPP_LINE_MAX: drop it up to its end
        try:
            while not self._stop.is_set() and not dropped.is_set():
                try:
                    ready, _, _ = select.select([conn], [], [], 0.2)
                    if not ready:
                        continue
                    chunk = conn.recv(65536)
                except (OSError, ValueError):
                    break
                if not chunk:
                    break
                buf += chunk
                if b"\n" not in chunk:
                    pieces = []
                else:
                    pieces = buf.split(b"\n")
                    buf = pieces.pop()  # the unfinished rest
                for raw in pieces:
                    if dropped.is_set():
                        break
                    if discarding:  # the end of the over-long line
                        discarding = False
                        continue
                    line = raw.rstrip(b"\r").decode("latin-1")
                    if len(raw) > P.IPP_LINE_MAX:
                        session.send(P.error(P.UNSOLICITED_TAG, P.DmeError(0, "line too long, discarded"),
                                             line[:80]))
                    elif line.strip():
                        session.handle_line(line)
                if len(buf) > P.IPP_LINE_MAX:
                    if not discarding:
                        session.send(P.error(P.UNSOLICITED_TAG, P.DmeError(0, "line too long, discarded"),
                                             buf[:80].decode("latin-1")))
                    discarding = True
                    buf = b""
        finally:
            session.close()
            outbox.close()  # the writer sends what is waiting (a closed connection: nothing) and ends
            wt.join(self.WRITE_TIMEOUT + 2.0)
            try:
                conn.close()
            except OSError:
                pass
            self._conns.remove(conn)
            self.log(f"client {addr[0]}:{addr[1]} disconnected")
