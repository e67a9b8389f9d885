"""`ZaberEmulator`: a chain of emulated Zaber Binary devices on one pyserial port.

A chain of devices (default 3) on one port; trapezoidal motion at the set speed and
acceleration in emulated time (`time_scale` emulated seconds per real second), replies
as the device does (motion replies on completion, Return Status, Return Current
Position, Echo, Return Setting, Renumber, errors 20/21/22/42/43/53/64, optional move
tracking and message-ID mode), travel 300 mm. Both directions of the line are paced at
9600 baud (`baudrate`).

Power-up (``homed=False``, the default) is that of a real T-series stage: the home status
(bit 7 of the device mode, Set Home Status cmd 103) is 0 "on power-up or reset", and "when
the power first comes on the position will default to the maximum range" (Zaber T-Series
command reference, Set Current Position cmd 45, firmware 5.xx): every stage reports
``travel_m`` whatever its carriage's physical position (``initial_positions_m``). Moves are
then refused (error 20) where the physical position would leave the travel, as the
device's own range check does; Home (or Set Current Position) gives the reference and sets
the home status. ``homed=True``: the stages were homed earlier in this power cycle
(reported = physical position, home status 1), e.g. a machine homed before a job.

The mechanics are a pluggable `StageBackend`: `IdealStageBackend` (exact trapezoids,
`TrapezoidalAxis`) by default, or the simulated machine's stages
(`hw_interface.sim_backends`). Transports, fault targets `zaber` / `zaberK` and their
keys: `hw_interface.emulation`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol, Sequence

from hw_interface.emulation import (
    ActiveFaults,
    ChannelFaults,
    EmulatedClock,
    Outbox,
    Worker,
    make_endpoint,
    parse_faults,
)
from hw_interface.zaber.protocol import (
    MESSAGE_LENGTH,
    ZaberCommand,
    ZaberModeBits,
    ZaberStatus,
    ZaberUnits,
    decode_message,
    encode_message,
)


# Identity of an emulated T-LSR300A. UNVERIFIED: the Zaber device database / binary manual
# table of device IDs was not available offline; 4152 is an assumed value in the T-series
# 4xxx range, not a confirmed one. Firmware (x100), supply voltage (x10 V) and the serial
# number base are placeholders too. Override with `device_ids=` when the real value is known.
T_LSR300A_DEVICE_ID = 4152
T_LSR300A_FIRMWARE = 600  # Return Firmware Version: 6.00 (placeholder)
T_LSR300A_SUPPLY_DECIVOLTS = 120  # Return Power Supply Voltage: 12.0 V (placeholder)
SERIAL_NUMBER_BASE = 10001  # Return Serial Number: this + chain position (placeholder)
N_STORED_POSITIONS = 16


class StageBackend(Protocol):
    """Mechanics behind the emulated stages; `axis` is the chain position 0..n-1; SI units."""

    def move_to(self, axis: int, position_m: float, speed_m_s: float, accel_m_s2: float) -> None: ...
    def stop(self, axis: int, accel_m_s2: float) -> None: ...  # math.inf: stop at once (stall)
    def position(self, axis: int) -> float: ...
    def is_moving(self, axis: int) -> bool: ...


class TrapezoidalAxis:
    """Piecewise-constant-acceleration motion: time-optimal moves under speed and acceleration
    limits from any state (p, v) to rest at a target."""

    def __init__(self, position_m: float = 0.0):
        self._t0 = 0.0
        self._p0 = position_m
        self._v0 = 0.0
        self._segments: list[tuple[float, float]] = []  # (duration s, acceleration m/s^2)
        self._final = position_m
        self._t_end = 0.0

    def state(self, t: float) -> tuple[float, float]:
        """(position m, velocity m/s) at time t."""
        if t >= self._t_end:
            return self._final, 0.0
        p, v, tau = self._p0, self._v0, t - self._t0
        for dur, a in self._segments:
            if tau <= dur:
                return p + v * tau + 0.5 * a * tau * tau, v + a * tau
            p += v * dur + 0.5 * a * dur * dur
            v += a * dur
            tau -= dur
        return self._final, 0.0

    def moving(self, t: float) -> bool:
        return t < self._t_end

    def _set(self, t: float, p: float, v: float, segments: list[tuple[float, float]], final: float) -> None:
        self._t0, self._p0, self._v0 = t, p, v
        self._segments = [(d, a) for d, a in segments if d > 0]
        self._final = final
        self._t_end = t + sum(d for d, _ in self._segments)

    def move_to(self, t: float, target: float, vmax: float, amax: float) -> None:
        p, v = self.state(t)
        self._set(t, p, v, _plan(p, v, target, vmax, amax), target)

    def stop(self, t: float, amax: float) -> None:
        p, v = self.state(t)
        if not math.isfinite(amax) or v == 0.0:
            self._set(t, p, 0.0, [], p)
            return
        dur = abs(v) / amax
        a = -math.copysign(amax, v)
        self._set(t, p, v, [(dur, a)], p + v * dur + 0.5 * a * dur * dur)


def _plan(p0: float, v0: float, target: float, vmax: float, amax: float) -> list[tuple[float, float]]:
    if vmax <= 0 or amax <= 0:
        raise ValueError("speed and acceleration must be > 0")
    dist = target - p0
    if dist == 0.0 and v0 == 0.0:
        return []
    s = math.copysign(1.0, dist) if dist != 0.0 else -math.copysign(1.0, v0)
    u, d = v0 * s, abs(dist)
    if u < 0 or u * u / (2 * amax) > d * (1 + 1e-12) + 1e-15:
        t_stop = abs(v0) / amax
        a = -math.copysign(amax, v0)
        p_stop = p0 + v0 * t_stop + 0.5 * a * t_stop * t_stop
        return [(t_stop, a)] + _plan(p_stop, 0.0, target, vmax, amax)
    if u > vmax:
        t1 = (u - vmax) / amax
        d1 = (u * u - vmax * vmax) / (2 * amax)
        d3 = vmax * vmax / (2 * amax)
        return [(t1, -s * amax), (max(0.0, d - d1 - d3) / vmax, 0.0), (vmax / amax, -s * amax)]
    vp = min(vmax, math.sqrt(amax * d + 0.5 * u * u))
    if vp < 1e-12:  # sub-femtometre remainder: done (the final position snaps to the target)
        return []
    d1 = (vp * vp - u * u) / (2 * amax)
    d3 = vp * vp / (2 * amax)
    return [((vp - u) / amax, s * amax), (max(0.0, d - d1 - d3) / vp, 0.0), (vp / amax, -s * amax)]


class IdealStageBackend:
    """Ideal stages: exact trapezoidal motion in `clock` time; positions in m from home."""

    def __init__(self, n_axes: int = 3, clock: Callable[[], float] | None = None,
                 initial_positions_m: Sequence[float] | None = None):
        self.clock = clock if clock is not None else EmulatedClock().now
        init = list(initial_positions_m) if initial_positions_m is not None else [0.0] * n_axes
        self.axes = [TrapezoidalAxis(p) for p in init]

    def move_to(self, axis: int, position_m: float, speed_m_s: float, accel_m_s2: float) -> None:
        self.axes[axis].move_to(self.clock(), position_m, speed_m_s, accel_m_s2)

    def stop(self, axis: int, accel_m_s2: float) -> None:
        self.axes[axis].stop(self.clock(), accel_m_s2)

    def position(self, axis: int) -> float:
        return self.axes[axis].state(self.clock())[0]

    def velocity(self, axis: int) -> float:
        return self.axes[axis].state(self.clock())[1]

    def is_moving(self, axis: int) -> bool:
        return self.axes[axis].moving(self.clock())


@dataclass
class _EmuStage:
    axis: int
    number: int
    device_id: int
    mode: int
    speed_data: int
    accel_data: int
    pending: tuple[int, int | None] | None = None  # (command, message id) awaiting motion end
    move_start_m: float = 0.0
    stalled: bool = False
    stall_armed: bool = False  # the current motion was cut short at the stall point
    last_track: float = -math.inf
    settings: dict = None  # other Return Setting values (command -> data)
    offset_data: int = 0  # reported position = physical position - offset (Set Current Position)
    stored: list = None  # Store Current Position slots (reported microsteps)
    powered: bool = False  # past its power-up (a Reset loses the reference again)


class ZaberEmulator(ChannelFaults, Worker):
    """A chain of emulated Zaber Binary devices on one port (`url`)."""

    name = "ZaberEmulator"
    fault_kind, fault_label = "zaber", "Zaber"

    def __init__(
        self,
        backend: StageBackend | None = None,
        *,
        n_devices: int = 3,
        transport: str = "pty",
        faults: str | Mapping | None = None,
        time_scale: float = 1.0,
        units: ZaberUnits = ZaberUnits(),
        mode_bits: ZaberModeBits = ZaberModeBits(),
        travel_m: float = 0.300,
        max_speed_m_s: float = 0.004,
        device_numbers: Sequence[int] | None = None,
        device_ids: Sequence[int] | None = None,
        initial_positions_m: Sequence[float] | None = None,
        speed_m_s: float = 0.002,  # emulator default target speed (placeholder, not the device's)
        accel_m_s2: float = 0.05,  # emulator default acceleration (placeholder)
        initial_mode: int = 0,
        baudrate: float | None = 9600,  # paces both directions like the real line; None = unpaced
        renumber_delay_s: float = 0.1,  # real time until renumber replies (real device about 0.5 s)
        inter_byte_timeout_s: float = 0.010,  # partial commands older than this are dropped
        exclusive: bool = True,  # refuse a second client on the socket transports
        homed: bool = False,  # False: a real stage's power-up (not homed, reporting the maximum range)
    ):
        super().__init__()
        self.clock = EmulatedClock(time_scale)
        self.units = units
        self.mode_bits = mode_bits
        self.travel_m = travel_m
        self.max_position_data = units.position_to_data(travel_m)
        self.max_speed_data = units.speed_to_data(max_speed_m_s)
        self.max_accel_data = 1 << 15
        self.backend: StageBackend = backend if backend is not None else IdealStageBackend(
            n_devices, self.clock.now, initial_positions_m)
        numbers = list(device_numbers) if device_numbers is not None else list(range(1, n_devices + 1))
        ids = list(device_ids) if device_ids is not None else [T_LSR300A_DEVICE_ID] * n_devices
        self._defaults = (units.speed_to_data(speed_m_s), units.accel_to_data(accel_m_s2), initial_mode)
        self.stages = [_EmuStage(i, numbers[i], ids[i], initial_mode, self._defaults[0], self._defaults[1])
                       for i in range(n_devices)]
        self.homed_at_start = bool(homed)
        for st in self.stages:
            self._reset_settings(st)
            self._power_up(st)
        # One client at a time: a second client on a socket is refused at connect; on a pty the
        # drivers' exclusive open (flock) refuses it (a pty cannot refuse an open itself without
        # breaking the first client's line).
        self.endpoint = make_endpoint(transport, exclusive=exclusive)
        self.url = self.endpoint.url
        self._outbox = Outbox(self.endpoint, baudrate)
        self._spec = parse_faults(faults)
        self._t_applied: dict[str, float] = {}
        self._active: list[ActiveFaults] = []
        self._rx = bytearray()
        self._rx_time = -math.inf
        self._inbox: list[tuple[float, bytes]] = []  # commands in flight on the host-to-device wire
        self._rx_line_free = -math.inf
        self._renumber_until = -math.inf
        self._renumber_replies: list[tuple[float, int, int | None]] = []
        self._inter_byte = inter_byte_timeout_s
        self._renumber_delay = renumber_delay_s
        self.received: list[bytes] = []  # every complete command received (for tests)
        self.replies_sent = 0

    # ------------------------------------------------------------- faults
    def _on_start(self) -> None:
        self._apply(self._spec, time.monotonic(), replace=True)

    def _n_fault_channels(self) -> int:
        return len(self.stages)

    # ------------------------------------------------------------- truth for tests
    def positions_m(self) -> list[float]:
        """True stage positions (m) from the backend."""
        with self._lock:
            return [self.backend.position(s.axis) for s in self.stages]

    def device_numbers(self) -> list[int]:
        with self._lock:
            return [s.number for s in self.stages]

    # ------------------------------------------------------------- loop
    def _close_endpoints(self) -> None:
        self.endpoint.close()

    def _loop(self) -> None:
        while not self._stop_event.is_set():
            with self._lock:
                busy = any(s.pending is not None for s in self.stages) or bool(self._renumber_replies)
                wait = 0.002 if busy else 0.02
                next_due = min(self._outbox.next_due(), self._inbox[0][0] if self._inbox else math.inf)
                wait = min(wait, max(0.0, next_due - time.monotonic()))
            data = self.endpoint.read(wait)
            now = time.monotonic()
            with self._lock:
                if data:
                    self._receive(data, now)
                elif self._rx and now - self._rx_time > self._inter_byte:
                    # The device drops a partial message after ~10 ms of idle line. Judged on a read that
                    # found the line idle: the time between two reads is ours (a loaded machine
                    # deschedules this thread), and bytes that waited in the port were not a gap.
                    self._rx.clear()
                self._step(now)
                self._outbox.flush(time.monotonic())

    def _receive(self, data: bytes, now: float) -> None:
        if now < self._renumber_until:
            return  # renumbering: input is ignored (the manual says send nothing)
        self._rx += data
        self._rx_time = now
        while len(self._rx) >= MESSAGE_LENGTH:
            raw = bytes(self._rx[:MESSAGE_LENGTH])
            del self._rx[:MESSAGE_LENGTH]
            self.received.append(raw)
            # A pty or socket delivers at once; a 9600-baud line takes 6 byte times per message.
            self._rx_line_free = max(now, self._rx_line_free) + MESSAGE_LENGTH * self._outbox.byte_time
            self._inbox.append((self._rx_line_free, raw))

    def _reset_settings(self, st: _EmuStage) -> None:
        """Settings other than mode/speed/acceleration at power-up (Reset, Restore Settings)."""
        st.settings = {37: 64, 38: 10, 39: 20, 41: self._defaults[0], 44: self.max_position_data,
                       46: self.max_position_data, 47: 0, 48: 0, 49: 0}
        st.stored = [0] * N_STORED_POSITIONS

    def _power_up(self, s: _EmuStage) -> None:
        """A stage's position reference at power-up or Reset: reported = the maximum range, not
        homed (module docstring); with ``homed_at_start`` at power-up: reported = physical, homed."""
        if self.homed_at_start and not s.powered:
            s.offset_data = 0
            s.mode |= self.mode_bits.home_status
        else:
            s.offset_data = self.units.position_to_data(self.backend.position(s.axis)) - self.max_position_data
            s.mode &= ~self.mode_bits.home_status
        s.powered = True

    def _ids(self, s: _EmuStage) -> bool:
        return bool(s.mode & self.mode_bits.message_ids)

    def _muted(self, s: _EmuStage, now: float) -> bool:
        af = self._active[s.axis]
        return af.active_at(af.f.mute_at, now)

    def _reply(self, s: _EmuStage, command: int, data: int, mid: int | None, now: float) -> None:
        af = self._active[s.axis]
        if self._muted(s, now):
            return
        if mid is None and self._ids(s):
            mid = 0
        raw = encode_message(s.number, command, data, mid)
        self.replies_sent += 1
        self._outbox.push(af.mangle(raw), now, (af.f.delay_ms or 0.0) / 1e3)

    def _pos_data(self, s: _EmuStage) -> int:
        return self.units.position_to_data(self.backend.position(s.axis)) - s.offset_data

    def _status(self, s: _EmuStage) -> int:
        if s.pending is not None:
            return {ZaberCommand.HOME: ZaberStatus.HOMING, ZaberCommand.MOVE_ABSOLUTE: ZaberStatus.MOVING_ABSOLUTE,
                    ZaberCommand.MOVE_RELATIVE: ZaberStatus.MOVING_RELATIVE,
                    ZaberCommand.MOVE_AT_CONSTANT_SPEED: ZaberStatus.MOVING_CONSTANT_SPEED,
                    ZaberCommand.MOVE_TO_STORED_POSITION: ZaberStatus.STORED_POSITION_MOVE,
                    ZaberCommand.STOP: ZaberStatus.STOPPING}[s.pending[0]]
        if s.stalled:
            return ZaberStatus.STALLED
        return ZaberStatus.IDLE

    def _start_motion(self, s: _EmuStage, command: int, mid: int | None, target_m: float,
                      speed_data: int | None = None) -> None:
        u = self.units
        v = u.data_to_speed(speed_data if speed_data is not None else s.speed_data)
        a = u.data_to_accel(s.accel_data)
        s.pending = (command, mid)  # a motion in progress is superseded without a reply
        s.stalled = False
        s.move_start_m = start = self.backend.position(s.axis)
        s.last_track = self.clock.now()
        stall = self._active[s.axis].f.stall_after_mm
        s.stall_armed = stall is not None and abs(target_m - start) > stall * 1e-3
        if s.stall_armed:  # the stage stops at the stall point instead of the target
            target_m = start + math.copysign(stall * 1e-3, target_m - start)
        self.backend.move_to(s.axis, target_m, v, a)

    def _command(self, raw: bytes, now: float) -> None:
        dev = raw[0]
        targets = [s for s in self.stages if dev == 0 or s.number == dev]
        for s in targets:
            if self._muted(s, now):
                continue
            msg = decode_message(raw, self._ids(s))
            cmd, data, mid = msg.command, msg.data, msg.message_id
            af = self._active[s.axis]
            if af.f.error is not None:
                self._reply(s, ZaberCommand.ERROR, af.f.error, mid, now)
                continue
            self._execute(s, dev, cmd, data, mid, now)

    def _execute(self, s: _EmuStage, dev: int, cmd: int, data: int, mid: int | None, now: float) -> None:
        C = ZaberCommand
        u = self.units
        if cmd == C.RESET:
            self.backend.stop(s.axis, math.inf)
            s.pending, s.stalled, s.stall_armed = None, False, False
            s.speed_data, s.accel_data, s.mode = self._defaults
            self._power_up(s)  # the position is lost: the maximum range, not homed
        elif cmd == C.HOME:
            s.offset_data = 0
            self._start_motion(s, C.HOME, mid, 0.0)
        elif cmd == C.RENUMBER:
            new = s.axis + 1 if (dev == 0 and data == 0) else data
            if not 1 <= new <= 254:
                self._reply(s, C.ERROR, 2, mid, now)
                return
            s.number = new
            self._renumber_until = now + self._renumber_delay
            self._renumber_replies.append((now + self._renumber_delay + 0.002 * s.axis, s.axis, mid))
        elif cmd in (C.MOVE_ABSOLUTE, C.MOVE_RELATIVE, C.MOVE_TO_STORED_POSITION):
            if cmd == C.MOVE_TO_STORED_POSITION:
                if not 0 <= data < N_STORED_POSITIONS:
                    self._reply(s, C.ERROR, 1800, mid, now)  # move position invalid
                    return
                target = s.stored[data]
            else:
                target = data if cmd == C.MOVE_ABSOLUTE else self._pos_data(s) + data
            phys = target + s.offset_data
            if not (0 <= target <= s.settings[44] and 0 <= phys <= self.max_position_data):
                self._reply(s, C.ERROR, 21 if cmd == C.MOVE_RELATIVE else 20, mid, now)
                return
            self._start_motion(s, cmd, mid, u.data_to_position(phys))
        elif cmd == C.MOVE_AT_CONSTANT_SPEED:
            if abs(data) > self.max_speed_data:
                self._reply(s, C.ERROR, 22, mid, now)
                return
            if data == 0:
                self.backend.stop(s.axis, u.data_to_accel(s.accel_data))
                s.pending, s.stall_armed = None, False
            else:
                self._start_motion(s, C.MOVE_AT_CONSTANT_SPEED, mid, self.travel_m if data > 0 else 0.0, abs(data))
            self._reply(s, C.MOVE_AT_CONSTANT_SPEED, data, mid, now)
        elif cmd == C.STOP:
            self.backend.stop(s.axis, u.data_to_accel(s.accel_data))
            s.pending, s.stall_armed = (C.STOP, mid), False
            s.stalled = False  # a Stop acknowledges a stall: the device is idle once it has stopped
        elif cmd == C.SET_DEVICE_MODE:
            if not 0 <= data < (1 << 16):
                self._reply(s, C.ERROR, 40, mid, now)
                return
            s.mode = data | (s.mode & self.mode_bits.home_status)
            self._reply(s, C.SET_DEVICE_MODE, s.mode, mid, now)
        elif cmd == C.SET_TARGET_SPEED:
            if not 1 <= data <= self.max_speed_data:
                self._reply(s, C.ERROR, 42, mid, now)
                return
            s.speed_data = data
            self._reply(s, cmd, data, mid, now)
        elif cmd == C.SET_ACCELERATION:
            if not 1 <= data <= self.max_accel_data:
                self._reply(s, C.ERROR, 43, mid, now)
                return
            s.accel_data = data
            self._reply(s, cmd, data, mid, now)
        elif cmd in _SET_LIMITS:
            lo, hi = _SET_LIMITS[cmd]
            hi = {44: self.max_position_data, 46: self.max_position_data, 41: self.max_speed_data}.get(cmd, hi)
            if not lo <= data <= hi or (cmd == C.SET_MICROSTEP_RESOLUTION and data not in (1, 2, 4, 8, 16, 32, 64, 128)):
                self._reply(s, C.ERROR, cmd, mid, now)  # "setting out of range" errors carry the command
                return
            s.settings[cmd] = data
            self._reply(s, cmd, data, mid, now)
        elif cmd == C.SET_CURRENT_POSITION:
            if not 0 <= data <= s.settings[44]:
                self._reply(s, C.ERROR, 45, mid, now)
                return
            s.offset_data = self.units.position_to_data(self.backend.position(s.axis)) - data
            s.mode |= self.mode_bits.home_status  # "set to 1 ... when the position is set using command #45"
            self._reply(s, cmd, data, mid, now)
        elif cmd == C.STORE_CURRENT_POSITION:
            if not 0 <= data < N_STORED_POSITIONS:
                self._reply(s, C.ERROR, 1600, mid, now)
                return
            s.stored[data] = self._pos_data(s)
            self._reply(s, cmd, data, mid, now)
        elif cmd == C.RETURN_STORED_POSITION:
            if not 0 <= data < N_STORED_POSITIONS:
                self._reply(s, C.ERROR, 1700, mid, now)
                return
            self._reply(s, cmd, s.stored[data], mid, now)
        elif cmd == C.RESTORE_SETTINGS:
            s.speed_data, s.accel_data = self._defaults[0], self._defaults[1]
            s.mode = self._defaults[2] | (s.mode & self.mode_bits.home_status)
            self._reset_settings(s)
            self._reply(s, cmd, s.device_id, mid, now)
        elif cmd == C.RETURN_DEVICE_ID:
            self._reply(s, cmd, s.device_id, mid, now)
        elif cmd == C.RETURN_FIRMWARE_VERSION:
            self._reply(s, cmd, T_LSR300A_FIRMWARE, mid, now)
        elif cmd == C.RETURN_POWER_SUPPLY_VOLTAGE:
            self._reply(s, cmd, T_LSR300A_SUPPLY_DECIVOLTS, mid, now)
        elif cmd == C.RETURN_SERIAL_NUMBER:
            self._reply(s, cmd, SERIAL_NUMBER_BASE + s.axis, mid, now)
        elif cmd == C.RETURN_SETTING:
            settings = dict(s.settings)
            settings.update({40: s.mode, 42: s.speed_data, 43: s.accel_data, 45: self._pos_data(s),
                             50: s.device_id, 51: T_LSR300A_FIRMWARE, 52: T_LSR300A_SUPPLY_DECIVOLTS,
                             63: SERIAL_NUMBER_BASE + s.axis})
            if data not in settings:
                self._reply(s, C.ERROR, 53, mid, now)
                return
            self._reply(s, data, settings[data], mid, now)
        elif cmd == C.RETURN_STATUS:
            self._reply(s, cmd, self._status(s), mid, now)
        elif cmd == C.ECHO_DATA:
            self._reply(s, cmd, data, mid, now)
        elif cmd == C.RETURN_CURRENT_POSITION:
            self._reply(s, cmd, self._pos_data(s), mid, now)
        else:
            self._reply(s, C.ERROR, 64, mid, now)

    def _step(self, now: float) -> None:
        C = ZaberCommand
        while self._inbox and self._inbox[0][0] <= now:
            self._command(self._inbox.pop(0)[1], now)
        keep = []
        for due, axis, mid in self._renumber_replies:
            if now >= due:
                s = self.stages[axis]
                self._reply(s, C.RENUMBER, s.number, mid, now)
            else:
                keep.append((due, axis, mid))
        self._renumber_replies = keep
        t_emu = self.clock.now()
        for s in self.stages:
            if s.pending is None:
                continue
            cmd, mid = s.pending
            pos = self.backend.position(s.axis)
            if not self.backend.is_moving(s.axis):
                s.pending = None
                if s.stall_armed:
                    s.stall_armed, s.stalled = False, True
                    self._reply(s, _early_end_reply(cmd), self._pos_data(s), mid, now)
                    continue
                if cmd == C.HOME:
                    s.mode |= self.mode_bits.home_status
                reply_cmd = C.LIMIT_ACTIVE if cmd == C.MOVE_AT_CONSTANT_SPEED else cmd
                self._reply(s, reply_cmd, self._pos_data(s), mid if reply_cmd != C.LIMIT_ACTIVE else None, now)
            elif (s.mode & self.mode_bits.move_tracking) and t_emu - s.last_track >= 0.25:
                s.last_track = t_emu
                self._reply(s, C.MOVE_TRACKING, self.units.position_to_data(pos), None, now)


# Set commands with a plain range (the emulator stores the value; Return Setting reads it).
_SET_LIMITS = {
    ZaberCommand.SET_MICROSTEP_RESOLUTION: (1, 128),
    ZaberCommand.SET_RUNNING_CURRENT: (0, 127),
    ZaberCommand.SET_HOLD_CURRENT: (0, 127),
    ZaberCommand.SET_HOME_SPEED: (1, 0),  # upper bound: the maximum speed
    ZaberCommand.SET_MAXIMUM_POSITION: (1, 0),  # upper bound: the travel
    ZaberCommand.SET_MAXIMUM_RELATIVE_MOVE: (1, 0),
    ZaberCommand.SET_HOME_OFFSET: (0, 1 << 16),
    ZaberCommand.SET_ALIAS_NUMBER: (0, 254),
    ZaberCommand.SET_LOCK_STATE: (0, 1),
}


def _early_end_reply(cmd: int) -> int:
    """Reply command when a motion ends early: constant-speed moves report Limit Active."""
    return ZaberCommand.LIMIT_ACTIVE if cmd == ZaberCommand.MOVE_AT_CONSTANT_SPEED else cmd
