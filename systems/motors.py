"""The three Zaber T-LSR300A stages as one LeafSystem (``ZaberStages``).

Ports (SI)
----------
in   position_command (3, m)   absolute target pivot heights; a change starts a
                               move (Zaber Move Absolute). Optional: unconnected = hold.
in   stop (1)                  > 0.5: decelerate all stages and hold; commands are
                               ignored while it is high. When it returns to 0 the
                               command then present counts as seen: only a later
                               change starts a move. Optional.
in   speed (3, m/s)            per-stage speed limit for the moves that start after it
                               changes (Zaber Set Target Speed, command 42); 0 = the
                               configured speed. Outside [0, the stage maximum] it is
                               rejected (Zaber error 42, kept in the internal state),
                               and so is every move of that stage until a valid speed
                               arrives: a move never runs at a speed not asked for
                               (the hardware adapter does the same). Optional.
in   load (3, N)               axial thrust each carriage must deliver (the plant's
                               net actuation). Optional: unconnected = the static
                               load estimate (all the weight at rest) plus the carriage's inertia.
in   zaber_command (4)         [sequence, device (0 all, 1..3), command, data]:
                               Zaber Binary 1 home, 20 move absolute, 21 move
                               relative, 23 stop; data in microsteps. Applied when
                               ``sequence`` changes. Optional (not a station port).
out  true_state (6)            true carriage pivot heights z (3, m) and rates (3, m/s)
                               at the end of the current update interval.
out  true_interp (6)           [c (3, m), w (3, m/s)]: the true carriage heights over
                               the current update interval are z(t) = c + w t (the
                               straight line between the model at the interval's ends;
                               ``TimeLinearCarriages`` turns it into (z, w) at any t in
                               C++, so the plant gets a smooth command at its own step).
out  position_reported (3, m)  the height each stage believes: microstep count x
                               microstep, from home (z_min), in the machine frame.
out  status (3)                Zaber status: 0 idle, 1 homing, 20 moving, 13 stalled.

One periodic discrete update (``MotorModel.update_period``, default 5 ms) runs
the model of ``analysis.stage_model``; the update at t_k writes the values for
t_k + period and the straight line from the model at t_k to the model at
t_k + period, which the plant follows at its 1 ms step (the chord of the
trapezoid: at most a h^2 / 8 = 0.16 nm from it at 0.05 m/s^2). The period is
also the command latency: the real stage needs 6.25 ms (six bytes at 9600
baud) to receive one command, so 5 ms is not optimistic. All outputs are state output ports (no Python runs when they
are read). A move is stored as its plan (start time, start state, segment
durations and accelerations, and the error terms fixed at its start); every
output is a closed-form function of the plan and the time, so an update during
a move writes only the outputs, and the internal state changes only at
commands, at the end of a move and at a stall.

Believed vs true position of a stage (all switchable, see ``stage_model``):
the count is quantised to microsteps; the carriage is displaced from the count
by the lead-screw scale error and the accumulated per-move errors, lags by half
the backlash after taking up the play (play operator: y = clamp(y0, x - b/2,
x + b/2) for a monotonic x), and loses the steps counted while stalled.

A target outside the travel [z_min, z_max] is rejected (Zaber error 20/21,
kept in the internal state) and the stage does not move. A stall (thrust above
the available thrust, which falls with speed) freezes the carriage while the
count runs on to the target; status is 13 until the next command. Homing
travels to z_min, where the home sensor re-references the count (the errors
accumulated so far are cleared). Errors are seeded from ``random_seed``.
"""
import numpy as np
from pydrake.systems.framework import EventStatus, LeafSystem

from analysis import stage_model as sm

_DID_NOTHING = EventStatus.DidNothing()

# Internal state fields per stage (stage-major: index = stage * K + field).
(T0,  # plan start time
 P0, V0,  # believed position and velocity at the plan start
 D0, D1, D2, D3, A0, A1, A2, A3,  # segment durations and accelerations
 PEND,  # plan end position (believed)
 MOVING, LASTCMD, STOPLATCH,
 Y,  # carriage (play output, before lost steps) at the plan start
 YTURN, TTURN,  # play output after the plan's reversal point, and its time (inf: none)
 ERRACC,  # accumulated error of the finished moves
 EMOVE,  # error of this move (ramps in with the progress from MSTART to PEND)
 MSTART,
 LOST,  # lost motion (steps counted while stalled)
 STALL, FROZEN,  # stalled flag and the carriage position where it stalled
 MODE,  # 0 normal, 1 homing
 LASTERR,
 SPEED,  # speed limit of new moves (0: the configured speed) [m/s]
 ) = range(27)
K = 27
# After the three stages: [move counter, last zaber sequence, any stage active]
MOVECOUNT, LASTSEQ, ACTIVE = 3 * K, 3 * K + 1, 3 * K + 2
N_INTERNAL = 3 * K + 3
STATUS_IDLE, STATUS_HOMING, STATUS_MOVING, STATUS_STALLED = 0.0, 1.0, 20.0, 13.0
CMD_HOME, CMD_MOVE_ABS, CMD_MOVE_REL, CMD_STOP = 1, 20, 21, 23
ERR_ABS_RANGE, ERR_REL_RANGE, ERR_SPEED = 20, 21, 42
NEVER = 1e300
BAD_SPEED = -1.0  # SPEED field: the last speed input was out of range


class ZaberStages(LeafSystem):
    """Three T-LSR300A stages; see the module docstring."""

    def __init__(self, machine, components, model, random_seed: int, initial_heights,
                 static_load=None):
        super().__init__()
        st = machine.stage
        self._zmin, self._zmax = float(st.z_min), float(st.z_max)
        self._step = float(st.microstep)
        self._vmax_stage = float(st.max_speed)
        speed = float(model.speed) if model.speed > 0 else float(st.max_speed)
        accel = float(model.acceleration) if model.acceleration > 0 else float(st.max_acceleration)
        if speed > st.max_speed * (1 + 1e-12):
            raise ValueError(f"devices.motors.speed = {speed!r} m/s exceeds the stage maximum "
                             f"{st.max_speed} m/s (Appendix D-2)")
        if accel <= 0:
            raise ValueError(f"devices.motors.acceleration = {accel!r} must be > 0 m/s^2")
        if model.update_period <= 0:
            raise ValueError("devices.motors.update_period must be > 0 s")
        self.speed, self.accel = speed, accel
        self.period = float(model.update_period)
        self._quant = components.on("stage_quantisation")
        self._backlash = float(st.backlash) if components.on("stage_backlash") else 0.0
        rng = np.random.default_rng([int(random_seed), 0x5A8E])
        scale, bias = sm.draw_stage_errors(rng, 3, model.scale_error, model.per_move_bias)
        move_normals = rng.standard_normal((3, 4096))
        if components.on("stage_positioning_error"):
            self._scale = scale.tolist()
            self._bias = bias.tolist()
            self._move_err = (model.per_move_sigma * move_normals).tolist()
        else:
            self._scale = [0.0] * 3
            self._bias = [0.0] * 3
            self._move_err = np.zeros((3, 4096)).tolist()
        self._ref_length = float(model.per_move_reference_length)
        self._mass = float(model.moving_mass)
        self._thrust = bool(model.thrust_limit_enabled)
        self._peak, self._cont = float(st.peak_thrust), float(st.continuous_thrust)
        if model.static_load:
            static_load = list(model.static_load)
        self._static_load = [0.0] * 3 if static_load is None else [float(f) for f in static_load]
        if len(self._static_load) != 3:
            raise ValueError("devices.motors.static_load needs 3 values [N]")

        z0 = np.asarray(initial_heights, dtype=float)
        if z0.shape != (3,):
            raise ValueError(f"initial_heights must have 3 values, got {initial_heights!r}")
        if np.any(z0 < self._zmin) or np.any(z0 > self._zmax):
            raise ValueError(f"initial_heights {z0.tolist()} outside the travel [{self._zmin}, {self._zmax}] m")
        x0 = [0.0] * N_INTERNAL
        x0[LASTSEQ] = -1.0
        true0, reported0 = [], []
        for i in range(3):
            pb = self._q(float(z0[i]))
            o = i * K
            x0[o + P0] = x0[o + PEND] = x0[o + MSTART] = pb
            x0[o + LASTCMD] = float(z0[i])
            x0[o + TTURN] = NEVER
            y = self._nominal(i, pb, 0.0, 0.0)
            x0[o + Y] = x0[o + YTURN] = y
            true0.append(y)
            reported0.append(pb)
        self._true0 = np.array(true0)
        self._g_true = self.DeclareDiscreteState(np.concatenate([true0, [0.0] * 3]))
        self._g_rep = self.DeclareDiscreteState(np.array(reported0))
        self._g_status = self.DeclareDiscreteState(np.zeros(3))
        self._g_int = self.DeclareDiscreteState(np.array(x0))
        self._g_interp = self.DeclareDiscreteState(np.concatenate([true0, [0.0] * 3]))
        self._gi_true, self._gi_rep, self._gi_status, self._gi_int, self._gi_interp = (
            int(g) for g in (self._g_true, self._g_rep, self._g_status, self._g_int, self._g_interp))

        self._in_cmd = self.DeclareVectorInputPort("position_command", 3)
        self._in_stop = self.DeclareVectorInputPort("stop", 1)
        self._in_speed = self.DeclareVectorInputPort("speed", 3)
        self._in_load = self.DeclareVectorInputPort("load", 3)
        self._in_zaber = self.DeclareVectorInputPort("zaber_command", 4)
        self.DeclareStateOutputPort("true_state", self._g_true)
        self.DeclareStateOutputPort("true_interp", self._g_interp)
        self.DeclareStateOutputPort("position_reported", self._g_rep)
        self.DeclareStateOutputPort("status", self._g_status)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    # ------------------------------------------------------------------
    # Model pieces (plain floats)
    # ------------------------------------------------------------------
    def initial_true_heights(self) -> np.ndarray:
        """True carriage heights at t = 0 [m] (the plant starts there)."""
        return self._true0.copy()

    def _q(self, z: float) -> float:
        return self._zmin + round((z - self._zmin) / self._step) * self._step if self._quant else z

    def _nominal(self, i, p, erracc, emove_part):
        """Carriage position before backlash for believed position p."""
        zq = self._q(p)
        return zq + self._scale[i] * (zq - self._zmin) + erracc + emove_part

    @staticmethod
    def _plan(x, o, t):
        """Believed (p, v, a, done) at time t from the stage's plan (inline eval_plan)."""
        tau = t - x[o + T0]
        p, v = x[o + P0], x[o + V0]
        for k in range(4):
            dk = x[o + D0 + k]
            a = x[o + A0 + k]
            if tau < dk:
                return p + v * tau + 0.5 * a * tau * tau, v + a * tau, a, False
            p += v * dk + 0.5 * a * dk * dk
            v += a * dk
            tau -= dk
        return x[o + PEND], 0.0, 0.0, True

    @staticmethod
    def _progress(x, o, p):
        span = x[o + PEND] - x[o + MSTART]
        if span == 0.0:
            return 1.0
        f = (p - x[o + MSTART]) / span
        return 0.0 if f < 0.0 else (1.0 if f > 1.0 else f)

    def _carriage(self, x, i, t, p):
        """Play output y (carriage before lost steps) at time t, believed position p."""
        o = i * K
        em = x[o + EMOVE]
        nominal = self._nominal(i, p, x[o + ERRACC], em * self._progress(x, o, p) if em != 0.0 else 0.0)
        if x[o + MODE] == 1.0 or self._backlash == 0.0:
            return nominal
        h = 0.5 * self._backlash
        y0 = x[o + Y] if t <= x[o + TTURN] else x[o + YTURN]
        return nominal - h if y0 < nominal - h else (nominal + h if y0 > nominal + h else y0)

    def _settle(self, x, i, t):
        """Make stage i's internal state describe time t exactly (before a new plan)."""
        o = i * K
        p, v, _, _ = self._plan(x, o, t)
        y = self._carriage(x, i, t, p)
        if x[o + EMOVE] != 0.0:
            x[o + ERRACC] += x[o + EMOVE] * self._progress(x, o, p)
            x[o + EMOVE] = 0.0
        if x[o + STALL] > 0.0:
            x[o + LOST] = y - x[o + FROZEN]
            x[o + STALL] = 0.0
        x[o + Y] = x[o + YTURN] = y
        x[o + TTURN] = NEVER
        return p, v

    def _set_plan(self, x, i, t, p, v, target, emove):
        o = i * K
        sp = x[o + SPEED]
        durs, accs = sm.plan_move(p, v, target, sp if sp > 0.0 else self.speed, self.accel)
        x[o + T0], x[o + P0], x[o + V0] = t, p, v
        for k in range(4):
            x[o + D0 + k] = durs[k]
            x[o + A0 + k] = accs[k]
        x[o + PEND] = target
        x[o + MSTART] = p
        x[o + EMOVE] = emove
        x[o + MOVING] = 1.0 if sum(durs) > 0.0 else 0.0
        x[ACTIVE] = 1.0
        # A reversal inside the plan (decelerate to rest, then move back): the play turns there.
        x[o + TTURN] = NEVER
        if v != 0.0 and durs[0] > 0.0:
            p1 = p + v * durs[0] + 0.5 * accs[0] * durs[0] ** 2
            v1 = v + accs[0] * durs[0]
            if abs(v1) <= 1e-12 * max(1.0, abs(v)) and (target - p1) * v < 0.0:
                t_turn = t + durs[0]
                x[o + YTURN] = self._carriage(x, i, t_turn, p1)
                x[o + TTURN] = t_turn

    def _start(self, x, i, t, target):
        """New move of stage i to ``target`` (believed, quantised) at time t."""
        p, v = self._settle(x, i, t)
        k = int(x[MOVECOUNT]) % 4096
        x[MOVECOUNT] += 1.0
        # Per-move error, in proportion to the move's length below the reference length.
        frac = min(1.0, abs(target - p) / self._ref_length) if self._ref_length > 0 else 1.0
        emove = (self._bias[i] + self._move_err[i][k]) * frac
        x[i * K + MODE] = 0.0
        self._set_plan(x, i, t, p, v, target, emove)

    def _stop_stage(self, x, i, t):
        o = i * K
        p, v = self._settle(x, i, t)
        x[o + MODE] = 0.0
        target = p + v * abs(v) / (2.0 * self.accel)
        self._set_plan(x, i, t, p, v, target, 0.0)

    def _home(self, x, i, t, true_now):
        """Homing: the carriage travels to the home sensor (z_min) and the count is reset there."""
        o = i * K
        p, v = self._settle(x, i, t)
        # The offset true - nominal fades out over the move (the sensor defines the end).
        off0 = true_now + x[o + LOST] - self._nominal(i, p, 0.0, 0.0)
        x[o + ERRACC], x[o + LOST] = off0, 0.0
        x[o + MODE] = 1.0
        self._set_plan(x, i, t, p, v, self._zmin, -off0)

    def _target_ok(self, x, o, z, code):
        if x[o + SPEED] == BAD_SPEED:
            x[o + LASTERR] = float(ERR_SPEED)
            return False
        if self._zmin - 1e-12 <= z <= self._zmax + 1e-12:
            return True
        x[o + LASTERR] = float(code)
        return False

    def _finish(self, x, i, p, y):
        """Fold a completed move into the internal state."""
        o = i * K
        x[o + MOVING] = 0.0
        x[o + ERRACC] += x[o + EMOVE]
        x[o + EMOVE] = 0.0
        x[o + P0] = x[o + PEND] = x[o + MSTART] = p
        x[o + V0] = 0.0
        for k in range(4):
            x[o + D0 + k] = 0.0
            x[o + A0 + k] = 0.0
        x[o + Y] = x[o + YTURN] = y
        x[o + TTURN] = NEVER
        if x[o + MODE] == 1.0:  # homing complete: the home sensor re-references
            x[o + MODE] = 0.0
            x[o + ERRACC] = 0.0
            x[o + LOST] = 0.0
            x[o + STALL] = 0.0
            x[o + P0] = x[o + PEND] = x[o + MSTART] = self._zmin
            x[o + Y] = x[o + YTURN] = self._zmin

    # ------------------------------------------------------------------
    def _update(self, context, discrete_state):
        cmd = self._in_cmd.Eval(context).tolist() if self._in_cmd.HasValue(context) else None
        stop = self._in_stop.Eval(context)[0] > 0.5 if self._in_stop.HasValue(context) else False
        zab = self._in_zaber.Eval(context).tolist() if self._in_zaber.HasValue(context) else None
        speed = self._in_speed.Eval(context).tolist() if self._in_speed.HasValue(context) else None
        dv = context.get_discrete_state()
        xv = dv.value(self._gi_int)
        latched = xv[STOPLATCH] > 0.0
        new_cmd = (cmd is not None and not (cmd[0] == xv[LASTCMD] and cmd[1] == xv[K + LASTCMD]
                                            and cmd[2] == xv[2 * K + LASTCMD]))
        new_zab = zab is not None and zab[0] != xv[LASTSEQ]
        new_speed = speed is not None and not (speed[0] == xv[SPEED] and speed[1] == xv[K + SPEED]
                                               and speed[2] == xv[2 * K + SPEED])
        if xv[ACTIVE] == 0.0 and stop == latched and not new_cmd and not new_zab and not new_speed:
            return _DID_NOTHING  # fast path: nothing moving and nothing new (no state is written)
        x = xv.tolist()
        t = context.get_time()
        dirty = False
        if new_speed:  # before any command of this update: its moves use the new speed
            dirty = True
            for i in range(3):
                o = i * K
                if speed[i] != x[o + SPEED]:
                    if 0.0 <= speed[i] <= self._vmax_stage * (1 + 1e-12):
                        x[o + SPEED] = speed[i]
                    else:
                        x[o + SPEED] = BAD_SPEED  # moves are refused until a valid speed
                        x[o + LASTERR] = float(ERR_SPEED)
        if stop != latched or new_cmd or new_zab:
            dirty = True
            true_prev = dv.value(self._gi_true).tolist()
            if stop:
                for i in range(3):
                    o = i * K
                    if x[o + STOPLATCH] == 0.0:
                        x[o + STOPLATCH] = 1.0
                        if x[o + MOVING] > 0.0:
                            self._stop_stage(x, i, t)
                    if cmd is not None:
                        x[o + LASTCMD] = cmd[i]
            else:
                for i in range(3):
                    o = i * K
                    if x[o + STOPLATCH] > 0.0:
                        x[o + STOPLATCH] = 0.0
                        if cmd is not None:
                            x[o + LASTCMD] = cmd[i]
                    elif cmd is not None and cmd[i] != x[o + LASTCMD]:
                        x[o + LASTCMD] = cmd[i]
                        if self._target_ok(x, o, cmd[i], ERR_ABS_RANGE):
                            self._start(x, i, t, self._q(cmd[i]))
            if new_zab:
                seq, dev, num, data = zab
                x[LASTSEQ] = seq
                for i in (range(3) if int(dev) == 0 else [int(dev) - 1]):
                    self._zaber(x, i, t, int(num), int(data), true_prev[i])
            if x[ACTIVE] == 0.0:  # latches or last command changed, nothing moves
                discrete_state.get_mutable_value(self._gi_int)[:] = x
                return

        # Outputs at t + period for the active stages (closed form from the plans).
        tn = t + self.period
        true_state = dv.value(self._gi_true).tolist()
        z_start = true_state[:3]
        reported = [0.0, 0.0, 0.0]
        status = [0.0, 0.0, 0.0]
        load = None
        has_load = self._in_load.HasValue(context)
        active = 0.0
        zmin, step, quant, scale = self._zmin, self._step, self._quant, self._scale
        hb = 0.5 * self._backlash
        thrust, vmax, peak, dpeak = self._thrust, self._vmax_stage, self._peak, self._peak - self._cont
        for i in range(3):
            o = i * K
            if x[o + MOVING] == 0.0:  # idle (or stalled and done): its outputs follow from the state
                pe = x[o + PEND]
                reported[i] = zmin + round((pe - zmin) / step) * step if quant else pe
                status[i] = STATUS_STALLED if x[o + STALL] > 0.0 else STATUS_IDLE
                true_state[3 + i] = 0.0
                continue
            # --- inline self._plan(x, o, tn) and self._carriage(x, i, tn, p) (hot path) ---
            tau = tn - x[o + T0]
            p, v, a, done = x[o + P0], x[o + V0], 0.0, True
            for k in range(4):
                dk = x[o + D0 + k]
                a = x[o + A0 + k]
                if tau < dk:
                    p += v * tau + 0.5 * a * tau * tau
                    v += a * tau
                    done = False
                    break
                p += v * dk + 0.5 * a * dk * dk
                v += a * dk
                tau -= dk
            if done:
                p, v, a = x[o + PEND], 0.0, 0.0
            zq = zmin + round((p - zmin) / step) * step if quant else p
            y = zq + scale[i] * (zq - zmin) + x[o + ERRACC]
            em = x[o + EMOVE]
            if em != 0.0:
                span = x[o + PEND] - x[o + MSTART]
                if span == 0.0:
                    y += em
                else:
                    f = (p - x[o + MSTART]) / span
                    y += em * (0.0 if f < 0.0 else (1.0 if f > 1.0 else f))
            if hb > 0.0 and x[o + MODE] != 1.0:
                y0 = x[o + Y] if tn <= x[o + TTURN] else x[o + YTURN]
                if y0 < y - hb:
                    y -= hb
                elif y0 > y + hb:
                    y += hb
                else:
                    y = y0
            # --- thrust limit ---
            if thrust and x[o + STALL] == 0.0:
                if has_load:
                    if load is None:
                        load = self._in_load.Eval(context).tolist()
                    f = load[i]
                else:
                    f = self._static_load[i] + self._mass * a  # the static load includes all weight
                sp = abs(true_state[3 + i]) / vmax
                if abs(f) > peak - dpeak * (sp if sp < 1.0 else 1.0):
                    x[o + STALL] = 1.0
                    x[o + FROZEN] = true_state[i]
                    dirty = True
            if x[o + STALL] > 0.0:
                zt, vt = x[o + FROZEN], 0.0
            else:
                zt, vt = y - x[o + LOST], v
            reported[i] = zq
            if done:
                if x[o + STALL] > 0.0:
                    x[o + LOST] = y - x[o + FROZEN]
                was_homing = x[o + MODE] == 1.0
                self._finish(x, i, x[o + PEND], y)
                if was_homing:
                    zt, reported[i] = self._zmin, self._zmin
                dirty = True
                vt = 0.0
                status[i] = STATUS_STALLED if x[o + STALL] > 0.0 else STATUS_IDLE
            else:
                active = 1.0
                status[i] = (STATUS_STALLED if x[o + STALL] > 0.0 else
                             (STATUS_HOMING if x[o + MODE] == 1.0 else STATUS_MOVING))
            true_state[i] = zt
            true_state[3 + i] = vt
        h = self.period
        w = [(true_state[i] - z_start[i]) / h for i in range(3)]
        if w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0:
            active = 1.0  # one more update after the last motion: the line must turn flat
        if active != x[ACTIVE]:
            x[ACTIVE] = active
            dirty = True
        discrete_state.get_mutable_value(self._gi_true)[:] = true_state
        discrete_state.get_mutable_value(self._gi_interp)[:] = [true_state[0] - w[0] * tn, true_state[1] - w[1] * tn,
                                                                 true_state[2] - w[2] * tn] + w
        discrete_state.get_mutable_value(self._gi_rep)[:] = reported
        discrete_state.get_mutable_value(self._gi_status)[:] = status
        if dirty:
            discrete_state.get_mutable_value(self._gi_int)[:] = x

    def _zaber(self, x, i, t, num, data, true_now):
        o = i * K
        if num == CMD_STOP:
            if x[o + MOVING] > 0.0:
                self._stop_stage(x, i, t)
        elif num == CMD_HOME:
            self._home(x, i, t, true_now)
        elif num in (CMD_MOVE_ABS, CMD_MOVE_REL):
            base = self._zmin if num == CMD_MOVE_ABS else x[o + PEND]
            z = base + data * self._step
            if self._target_ok(x, o, z, ERR_ABS_RANGE if num == CMD_MOVE_ABS else ERR_REL_RANGE):
                self._start(x, i, t, self._q(z))

    # Read-only helpers for tests and diagnostics -------------------------
    def internal(self, context, field: int) -> np.ndarray:
        x = context.get_discrete_state(self._g_int).get_value()
        if field >= 3 * K:
            return np.array([x[field]])
        return np.array([x[i * K + field] for i in range(3)])


def TimeLinearCarriages(scale=(1.0, 1.0, 1.0), horizon: float = 1e7):
    """C++ system turning ``true_interp`` [c, w] into [s (c + w t), s w] at any time t.

    A stateless TrajectoryAffineSystem y = D(t) u with D(t) = [[S, t S], [0, S]],
    S = diag(scale) (the plant uses scale = |H_i| to get joint coordinates). D is
    linear in t, stored exactly as a first-order hold on [0, ``horizon``] s.
    """
    from pydrake.systems.primitives import TrajectoryAffineSystem
    from pydrake.trajectories import PiecewisePolynomial

    S = np.diag(np.asarray(scale, dtype=float))
    Z = np.zeros((3, 3))

    def D(t):
        return np.block([[S, t * S], [Z, S]])

    def zeros(r, c):
        return PiecewisePolynomial(np.zeros((r, c)))

    Dt = PiecewisePolynomial.FirstOrderHold([0.0, horizon], [D(0.0), D(horizon)])
    sys = TrajectoryAffineSystem(zeros(0, 0), zeros(0, 6), zeros(0, 1), zeros(6, 0), Dt, zeros(6, 1), 0.0)
    sys.set_name("carriage_interpolation")
    return sys
