"""``ZaberStagesAdapter``: the Zaber chain driver behind the ports of ``systems.motors.ZaberStages``.

Ports (the station exports all but ``interlock``; the ``fault`` pair and the
lifecycle: ``hw_interface.adapter_base``):

    in   position_command (3, m)   absolute pivot heights; a change starts a Move Absolute
    in   stop (1)                  > 0.5: stop all stages and hold; commands ignored
    in   speed (3, m/s)            per-stage speed of the next Moves (Set Target Speed); 0 = configured
    in   interlock (1)             > 0.5: a fault elsewhere (lasers, probe): stop and hold
                                   until ``reset_faults()``; internal to the station
    out  position_reported (3, m)  z_min + the stage's position from home (its microstep count)
    out  status (3)                0 idle, 20 moving, 13 stalled or lost (see below)

Stages (Zaber Binary, one 9600-baud line for three devices: 6.25 ms per message;
the driver runs in message-ID mode, a device-mode bit it sets at open, so that a
completion reply of a Move that a newer Move superseded on its way can never be
taken for the newer one's):
a changed element of ``position_command`` marks that stage pending; pending
targets are sent (oldest first) through a token bucket of ``zaber_burst``
messages refilled every ``zaber_spacing_s``, which leaves line time for the
driver's keep-alive polls (a faster stream would only queue on the wire). A
target outside the travel is rejected without a move, as in simulation. A changed
``speed`` (motors.speed) goes out as Set Target Speed (command 42, one more
message from the bucket) just before that stage's next Move, so the Move runs at
it; 0 restores the configured speed; a speed outside the stage's range is
rejected with its Move (error 42), as in simulation. Stop
bypasses the bucket (one Stop per device). When ``stop`` returns to 0 the command
then present counts as seen (only a later change moves), as in simulation.
Status is 20 while a target is pending or a motion request is outstanding, else
0. ``position_reported`` is the driver's latest position at rest; during a move
the driver only learns positions from its keep-alive polls (every 0.1 s, plus the
wire delays), so the adapter dead-reckons the stage's count instead, as the
stepper itself moves it: a trapezoid (``analysis.stage_model``, the device's
speed and acceleration settings) from where the count was when the Move reached
the device (its write time plus the wire time of the messages ahead of it), kept
honest by every poll (a polled count further than ``track_tolerance`` from what
the reckoning gives over the window in which the device can have read it re-plans
the reckoning from that count) and replaced by the exact final position from the
completion reply.
A Move whose completion reply was lost is taken as done once a status poll
answered after it says idle at the target.

Faults: any per-device fault of the driver (no answer within the reply timeout:
``DeviceTimeout``/``CorruptReply``; an Error reply; ``StageStalled``: a move
ended away from its target or status 13), a lost connection, or an error reply
to one of our moves. The faulted stage reports status 13 (the station contract
has no "lost" code, and 13 is the code every controller already treats as
"this stage cannot be trusted": it stops and faults), and the adapter sends
Stop to every device. Corrupt bytes the framer recovered from are counted
(``warnings``), not faults.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue

from analysis import stage_model as sm
from hw_interface.adapter_base import LEGS, AdapterConfig, AdapterMemory, DeviceAdapter
from hw_interface.zaber.driver import ZaberChain, ZaberChainConfig
from hw_interface.zaber.protocol import MoveInterrupted, ZaberConnectionError, ZaberError

STATUS_IDLE, STATUS_MOVING, STATUS_STALLED = 0.0, 20.0, 13.0


@dataclass
class _StageMemory(AdapterMemory):
    last_cmd: tuple | None = None  # the command last seen (exact floats)
    latched: bool = False  # stop (or interlock) held
    interlocked: bool = False
    pending: tuple = (None, None, None)  # target [m, machine frame] not yet sent
    pending_since: tuple = (math.inf, math.inf, math.inf)
    requests: tuple = (None, None, None)  # last Move request per stage (ZaberRequest)
    targets: tuple = (math.nan, math.nan, math.nan)  # target of the last Move sent [m, machine frame]
    rejected: tuple = (0, 0, 0)  # Zaber error code of a rejected target (20: out of range)
    tokens: float = 3.0
    t_tokens: float = math.nan  # wall time of the last refill
    line_free: float = -math.inf  # wall time our last message is off the wire (estimate)
    plans: tuple = (None, None, None)  # dead reckoning of each moving stage's count (see _predict)
    pos_times: tuple = (math.nan, math.nan, math.nan)  # driver position_time last used to check a plan
    stops_sent: int = 0
    speed_wanted: tuple = (0.0, 0.0, 0.0)  # motors.speed as last read (0: the configured speed) [m/s]
    speed_sent: tuple = (math.nan, math.nan, math.nan)  # Set Target Speed last sent per stage [m/s]

    def __deepcopy__(self, memo):
        return copy.copy(self)


class ZaberStagesAdapter(DeviceAdapter):
    """Three Zaber stages on one chain behind the ports of ``ZaberStages`` (see the module docstring)."""

    device = "motors"

    def __init__(self, machine, url: str, *, speed: float = 0.0, acceleration: float = 0.0,
                 config: AdapterConfig | None = None, chain_config: ZaberChainConfig | None = None):
        config = config if config is not None else AdapterConfig()
        super().__init__(config.motor_ticks * config.tick, config)
        st = machine.stage
        self.url = url
        self.z_min, self.z_max = float(st.z_min), float(st.z_max)
        self.step = float(st.microstep)
        self.speed = float(speed) if speed > 0 else float(st.max_speed)
        self.max_speed = float(st.max_speed)
        self.accel = float(acceleration) if acceleration > 0 else float(st.max_acceleration)
        if chain_config is None:
            # Message ids pair every reply with its request exactly: a streamed Move supersedes
            # the previous one while that one's completion reply may already be on the wire.
            chain_config = ZaberChainConfig(reply_timeout_s=config.zaber_reply_timeout_s,
                                            retries=config.zaber_retries, poll_period_s=config.zaber_poll_period_s,
                                            travel_m=float(st.z_max - st.z_min), use_message_ids=True)
        self.chain = ZaberChain(url, (1, 2, 3), chain_config)  # no I/O until open()
        self.commands_sent = 0
        self.last_update_wall = math.nan
        self._g_rep = self.DeclareDiscreteState(np.full(3, math.nan))
        self._g_status = self.DeclareDiscreteState(np.zeros(3))
        self._g_mem = self.DeclareAbstractState(AbstractValue.Make(_StageMemory()))
        self._in_cmd = self.DeclareVectorInputPort("position_command", 3)
        self._in_stop = self.DeclareVectorInputPort("stop", 1)
        self._in_speed = self.DeclareVectorInputPort("speed", 3)
        self._in_lock = self.DeclareVectorInputPort("interlock", 1)
        self.DeclareStateOutputPort("position_reported", self._g_rep)
        self.DeclareStateOutputPort("status", self._g_status)

    # lifecycle ------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.chain.is_open

    def open(self, timeout: float | None = None) -> None:
        """Open the chain (renumber, identify), set the scenario's speed and acceleration."""
        if self.chain.is_open:
            return
        self.chain.open(self.config.open_timeout if timeout is None else timeout)
        try:
            self.chain.set_speed(None, self.speed)
            self.chain.set_acceleration(None, self.accel)
            t_end = time.monotonic() + 1.0
            while any(math.isnan(s.position_m) for s in self.chain.latest().stages):  # first poll
                if time.monotonic() > t_end:
                    break
                time.sleep(0.01)
        except BaseException:
            self.chain.close()
            raise

    def close(self) -> None:
        self.chain.close()

    def reset_faults(self, context=None) -> None:
        self.chain.clear_faults()
        super().reset_faults(context)
        if context is not None:
            mem = copy.copy(context.get_abstract_state(self._g_mem).get_value())
            mem.interlocked = False
            mem.requests = (None, None, None)
            context.get_mutable_abstract_state(self._g_mem).set_value(mem)

    def positions(self) -> np.ndarray:
        """Latest stage heights in the machine frame [m] (NaN unknown), straight from the driver."""
        return np.array([self.z_min + s.position_m for s in self.chain.latest().stages])

    def stop_all(self) -> None:
        """Send Stop to every device now (non-blocking; for shutdown paths)."""
        if self.chain.is_open:
            for d in (1, 2, 3):
                try:
                    self.chain.send_stop(d)
                except ZaberError:
                    pass

    # update ---------------------------------------------------------------
    def _stage_fault(self, snap, mem):
        """(stage index or -1 for the chain, fault) of the first fatal fault, else None."""
        for i, s in enumerate(snap.stages):
            if s.fault is not None:
                return i, s.fault
        for i, req in enumerate(mem.requests):
            if req is not None and req.done() and req.error is not None and not isinstance(
                    req.error, MoveInterrupted):
                return i, req.error
        if not snap.is_open:
            return -1, ZaberConnectionError(f"{self.url} is closed", port=self.url)
        if isinstance(snap.fault, ZaberConnectionError):
            return -1, snap.fault
        return None

    def _send_stops(self, mem, rep=None) -> None:
        self.stop_all()
        if rep is not None:
            now = time.monotonic()
            for i in range(3):
                if mem.plans[i] is not None:
                    self._start_plan(mem, i, None, rep, now)
        mem.stops_sent += 1
        mem.pending = (None, None, None)
        mem.pending_since = (math.inf, math.inf, math.inf)

    def _update(self, context, state, initial: bool) -> None:
        t = context.get_time()
        mem = copy.copy(context.get_abstract_state(self._g_mem).get_value())
        snap = self.chain.latest()
        now = time.monotonic()
        self.last_update_wall = now  # diagnostics: when the outputs were last computed
        rep = list(context.get_discrete_state(self._g_rep).value())
        for i, s in enumerate(snap.stages):
            if math.isfinite(s.position_m):
                rep[i] = self.z_min + s.position_m
        if mem.last_cmd is None:  # first event: the present positions count as the command seen
            mem.last_cmd = tuple(rep)
        faulted = self._faulted(context)
        status = [STATUS_IDLE] * 3
        new_fault = None
        if snap.frame_errors:
            self.warnings = snap.frame_errors
        if not faulted:
            found = self._stage_fault(snap, mem)
            if found is not None:
                i, err = found
                dev = f"stage {LEGS[i]} (Zaber device {i + 1})" if i >= 0 else "Zaber chain"
                new_fault = self._fault(dev, self.url, err, t)
                self._latch(state, context, new_fault)
                faulted = True
                self._send_stops(mem, rep)
        stop = self._in_stop.HasValue(context) and self._in_stop.Eval(context)[0] > 0.5
        lock = self._in_lock.HasValue(context) and self._in_lock.Eval(context)[0] > 0.5
        cmd = tuple(float(v) for v in self._in_cmd.Eval(context)) if self._in_cmd.HasValue(context) else None
        if self._in_speed.HasValue(context):
            mem.speed_wanted = tuple(float(v) for v in self._in_speed.Eval(context))
        hold = stop or lock or mem.interlocked or faulted
        if hold:
            if not mem.latched:
                mem.latched = True
                if not faulted or new_fault is None:
                    self._send_stops(mem, rep)
            if lock:
                mem.interlocked = True
            if cmd is not None:
                mem.last_cmd = cmd
        else:
            if mem.latched:
                mem.latched = False
                if cmd is not None:
                    mem.last_cmd = cmd  # the command present when the stop drops counts as seen
            elif cmd is not None and cmd != mem.last_cmd:
                pend, since, rej = list(mem.pending), list(mem.pending_since), list(mem.rejected)
                for i in range(3):
                    if cmd[i] != mem.last_cmd[i]:
                        if self.z_min - 1e-12 <= cmd[i] <= self.z_max + 1e-12:
                            pend[i] = cmd[i]
                            since[i] = min(since[i], t)
                            rej[i] = 0
                        else:
                            rej[i] = 20  # Zaber error 20: absolute position out of range (not sent)
                mem.pending, mem.pending_since, mem.rejected = tuple(pend), tuple(since), tuple(rej)
                mem.last_cmd = cmd
        # status
        if self._send_pending(mem, rep, now):
            snap = self.chain.latest()  # the new requests are outstanding: the stages are busy
        f = (new_fault or self.fault_of(context)) if faulted else None
        plans, pos_times = list(mem.plans), list(mem.pos_times)
        for i, s in enumerate(snap.stages):
            req = mem.requests[i]
            if f is not None and (f.channel.startswith(f"stage {LEGS[i]}") or f.channel == "Zaber chain"):
                status[i] = STATUS_STALLED  # lost or failed: the cause is in fault_detail
                continue
            if mem.pending[i] is not None:
                status[i] = STATUS_MOVING
            elif s.busy:
                done = (req is not None and s.status == 0 and s.status_time > req.sent_time + self.config.settle_s
                        and abs(self.z_min + s.position_m - mem.targets[i]) <= 0.51 * self.step)
                status[i] = STATUS_IDLE if done else STATUS_MOVING
            elif s.status == 13:
                status[i] = STATUS_STALLED
            plan = plans[i]
            if status[i] != STATUS_MOVING or plan is None or not math.isfinite(s.position_m):
                plans[i] = None  # at rest (or unknown): the driver's position is the count
                continue
            if s.position_time > pos_times[i] if math.isfinite(pos_times[i]) else math.isfinite(s.position_time):
                pos_times[i] = s.position_time  # a fresh poll: check the reckoning against it
                meas = self.z_min + s.position_m
                # The device read its count between the reply's arrival minus one message and
                # minus the replies queued ahead of it on the 9600-baud line (a poll round).
                t_hi = s.position_time - self.config.zaber_message_s
                t_lo = s.position_time - self.config.poll_reply_window_s
                p_lo, p_hi = _predict(plan, t_lo)[0], _predict(plan, t_hi)[0]
                tol = self.config.track_tolerance
                if not min(p_lo, p_hi) - tol <= meas <= max(p_lo, p_hi) + tol:  # re-plan from the count
                    v_hi = _predict(plan, t_hi)[1]
                    durs, accs = sm.plan_move(meas, v_hi, plan[5], *self._speed_accel(i, mem))
                    plan = plans[i] = (t_hi, meas, v_hi, tuple(durs), tuple(accs), plan[5])
            p = _predict(plan, now)[0]
            rep[i] = self.z_min + round((p - self.z_min) / self.step) * self.step
        mem.plans, mem.pos_times = tuple(plans), tuple(pos_times)
        state.get_mutable_discrete_state(self._g_rep).set_value(rep)
        state.get_mutable_discrete_state(self._g_status).set_value(status)
        state.get_mutable_abstract_state(self._g_mem).set_value(mem)

    def _start_plan(self, mem, i: int, target: float | None, rep, now: float) -> None:
        """Dead reckoning of stage i from when our message reaches it (target None: Stop)."""
        cfg = self.config
        t_arrive = max(now, mem.line_free) + cfg.zaber_message_s
        mem.line_free = t_arrive
        plans = list(mem.plans)
        if plans[i] is not None:
            p, v = _predict(plans[i], t_arrive)
        else:
            p, v = rep[i], 0.0
        if not math.isfinite(p):
            plans[i] = None
        else:
            speed, accel = self._speed_accel(i, mem)
            if target is None:  # Stop: decelerate to rest
                target = p + v * abs(v) / (2.0 * accel)
            durs, accs = sm.plan_move(p, v, target, speed, accel)
            plans[i] = (t_arrive, p, v, tuple(durs), tuple(accs), target)
        mem.plans = tuple(plans)

    def _speed_accel(self, i: int, mem=None) -> tuple[float, float]:
        """The device's speed and acceleration settings (the last Set Target Speed we sent,
        else as read back at open) [m/s, m/s^2]."""
        speed, accel = self.chain.speed(i + 1), self.chain.acceleration(i + 1)
        if mem is not None and math.isfinite(mem.speed_sent[i]):
            speed = mem.speed_sent[i]
        speed = speed if math.isfinite(speed) and speed > 0 else self.speed
        accel = accel if math.isfinite(accel) and accel > 0 else self.accel
        return speed, accel

    def _wanted_speed(self, mem, i: int) -> float:
        """motors.speed for stage i, or the configured speed for 0 [m/s]; out of range -> ValueError."""
        v = mem.speed_wanted[i]
        if not (0.0 <= v <= self.max_speed * (1 + 1e-12)):
            raise ValueError(f"motors.speed[{i}] = {v!r} m/s outside [0, {self.max_speed}] m/s "
                             f"(stage {LEGS[i]}): not sent")
        v = v if v > 0 else self.speed
        if self.chain.config.units.speed_to_data(v) <= 0:
            raise ValueError(f"motors.speed[{i}] = {v!r} m/s is below the device's speed resolution "
                             f"(stage {LEGS[i]}): not sent")
        return v

    def _send_pending(self, mem, rep, now: float) -> bool:
        """Send pending Moves within the line budget; True if any was sent."""
        if all(p is None for p in mem.pending):
            return False
        cfg = self.config
        if math.isnan(mem.t_tokens):
            mem.tokens, mem.t_tokens = float(cfg.zaber_burst), now
        else:
            mem.tokens = min(float(cfg.zaber_burst), mem.tokens + (now - mem.t_tokens) / cfg.zaber_spacing_s)
            mem.t_tokens = now
        pend, since, reqs, targets = (list(mem.pending), list(mem.pending_since), list(mem.requests),
                                      list(mem.targets))
        order = sorted((i for i in range(3) if pend[i] is not None), key=lambda i: since[i])
        sent = False
        sent_speed = list(mem.speed_sent)
        for i in order:
            if mem.tokens < 1.0:
                break
            try:
                v = self._wanted_speed(mem, i)
            except ValueError:
                pend[i], since[i] = None, math.inf  # rejected like an out-of-range target (Zaber error 42)
                rej = list(mem.rejected)
                rej[i] = 42
                mem.rejected = tuple(rej)
                continue
            if v != sent_speed[i]:  # Set Target Speed first: the Move then runs at it
                if mem.tokens < 2.0:
                    break
                try:
                    self.chain.send_set_speed(i + 1, v)
                except ZaberError:
                    pass  # the port failed: the Move below surfaces it through its request
                sent_speed[i] = v
                mem.speed_sent = tuple(sent_speed)  # the Move's dead reckoning below runs at it
                mem.tokens -= 1.0
                self.commands_sent += 1
            try:
                reqs[i] = self.chain.send_move_absolute(i + 1, pend[i] - self.z_min)
            except ZaberError as e:  # the port failed: surfaces through the request
                reqs[i] = _FailedRequest(e)
            zq = self.z_min + round((pend[i] - self.z_min) / self.step) * self.step
            self._start_plan(mem, i, zq, rep, now)
            targets[i] = pend[i]
            pend[i], since[i] = None, math.inf
            mem.tokens -= 1.0
            self.commands_sent += 1
            sent = True
        mem.pending, mem.pending_since, mem.requests, mem.targets = (tuple(pend), tuple(since), tuple(reqs),
                                                                     tuple(targets))
        mem.speed_sent = tuple(sent_speed)
        return sent


def _predict(plan, t: float):
    """(position, velocity) of a dead-reckoning plan (t0, p0, v0, durs, accs, p_end) at wall time t."""
    t0, p0, v0, durs, accs, pend = plan
    p, v, _, _ = sm.eval_plan(max(0.0, t - t0), p0, v0, durs, accs, pend)
    return p, v


class _FailedRequest:
    """Stands in for a request that could not be written."""

    sent_time = -math.inf

    def __init__(self, error):
        self.error = error

    def done(self) -> bool:
        return True
