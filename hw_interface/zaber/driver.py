"""`ZaberChain`: the threaded driver of a daisy chain of Zaber Binary devices on one port.

Codec, framer, units and errors: `hw_interface.zaber.protocol`.

Pairing replies with requests: by message id in message-ID mode (exact); otherwise by
(device, reply command) in order. A motion the driver gives up on without its reply
(stall status, silence, caller timeout) is followed by Stop and an Echo fence to that
device, and motion replies are discarded until the fence returns, so a late reply can
never be taken as the next motion's reply. Move completions are checked against the
target (absolute moves; relative moves from a known position): a mismatch raises
`StageStalled`. Status 13 from a poll also flags a stall.

Driver design (ros2_control style lifecycle): `ZaberChain(url, ...)` does no I/O;
`open(timeout)` opens the port, starts one background thread (reader, request
timeouts and the keep-alive poller) and renumbers/identifies the devices; `close()`.
Non-blocking `send_*` methods return a `ZaberRequest`; blocking methods wait with
timeouts; `latest()` returns a `ChainSnapshot` that a Drake adapter can copy in an
event without blocking. SI units throughout (m, m/s, m/s^2, s).

One module because it is one thing: the `ZaberChain` class (about 640 lines: lifecycle
and handshake, snapshot, sending, blocking helpers, and the reader thread's matching of
replies to requests, which all share the one request list under one lock) and the small
types it hands out (`ZaberRequest`, `StageSnapshot`, `ChainSnapshot`, `ZaberChainConfig`).
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

from hw_interface.serial_device import SerialDevice
from hw_interface.zaber.protocol import (
    MOTION_COMMANDS,
    UNSOLICITED_COMMANDS,
    CorruptReply,
    DeviceTimeout,
    FrameFault,
    MoveInterrupted,
    RequestAbandoned,
    ReplyValidator,
    StageStalled,
    ZaberCommand,
    ZaberConnectionError,
    ZaberDeviceError,
    ZaberError,
    ZaberFrameError,
    ZaberFramer,
    ZaberMessage,
    ZaberModeBits,
    ZaberStatus,
    ZaberUnits,
    command_name,
    data_problem,
    encode_message,
    hexbytes,
)

# Commands after which a motion reply of an earlier command will not come.
_SUPERSEDING = frozenset(MOTION_COMMANDS | {ZaberCommand.MOVE_AT_CONSTANT_SPEED, ZaberCommand.RESET})
# Immediate requests safe to send again (queries, settings written to the same value, echo).
_RETRYABLE_IMMEDIATE = frozenset({
    ZaberCommand.SET_DEVICE_MODE, ZaberCommand.SET_TARGET_SPEED, ZaberCommand.SET_ACCELERATION,
    ZaberCommand.RETURN_DEVICE_ID, ZaberCommand.RETURN_FIRMWARE_VERSION, ZaberCommand.RETURN_POWER_SUPPLY_VOLTAGE,
    ZaberCommand.RETURN_SETTING, ZaberCommand.RETURN_STATUS, ZaberCommand.ECHO_DATA,
    ZaberCommand.RETURN_CURRENT_POSITION, ZaberCommand.RETURN_SERIAL_NUMBER, ZaberCommand.RETURN_STORED_POSITION,
})
# Motions safe to send again once the device is idle without having replied (a Stop to an idle
# device answers at once with its position).
_RETRYABLE_MOTION = frozenset({ZaberCommand.MOVE_ABSOLUTE, ZaberCommand.HOME, ZaberCommand.STOP})


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


@dataclass
class ZaberChainConfig:
    """Driver settings; times in s, lengths in m.

    The link (any pyserial URL: a local port, `socket://`, `rfc2217://`, `loop://`):
      reply_timeout_s  s, how long an immediate reply (query, setting, echo) may take per
                       attempt; the default 0.2 s suits a local 9600-baud line (+ the poll
                       period < 0.5 s detection bound); raise it for a networked serial
                       server or a slow link (a few round trips of the network + 6.25 ms).
      read_timeout_s   s, the reader thread's port read timeout (how often it wakes to check
                       request deadlines and polls when the line is silent).
      write_timeout_s  s or None (block), the port write timeout; applied only where the
                       port supports it (not on `rfc2217://`, where pyserial has none).
      exclusive        open a local port exclusively (pyserial `exclusive=True`), so a second
                       client cannot open it and renumber the chain under a running job.
      retries          how often a query or an idempotent command (status, position and
                       setting reads, settings, echo, absolute moves, home) is sent again
                       after corrupt or lost bytes before it faults; counted in
                       `ChainSnapshot.retries` / `StageSnapshot.retries`.
    """

    baudrate: int = 9600  # T-series are fixed at 9600 8N1
    reply_timeout_s: float = 0.2  # s per attempt; immediate replies (see the docstring)
    read_timeout_s: float = 0.01  # s, port read timeout of the reader thread
    write_timeout_s: float | None = 1.0  # s, port write timeout where supported (not rfc2217)
    exclusive: bool = True  # exclusive open of local ports
    retries: int = 2  # resends of a retryable request after corrupt/lost bytes
    poll_period_s: float | None = 0.1  # keep-alive poll of position (and status); None = off
    poll_status: bool = True
    renumber: bool = True  # renumber the chain 1..n at open
    renumber_wait_s: float = 0.6  # longest wait for the renumber replies
    renumber_min_wait_s: float = 0.5  # DEVICES.md: renumber takes about 0.5 s, send nothing meanwhile
    use_message_ids: bool = False  # sets a persistent device-mode bit on the devices if True
    frame_gap_s: float = 0.03  # line idle that ends a burst (> USB-serial latency timer)
    travel_m: float = 0.300
    position_margin_m: float = 0.001  # plausible positions: [-margin, travel + margin]
    move_timeout_margin_s: float = 2.0  # blocking moves: estimated duration x 1.5 + this
    units: ZaberUnits = field(default_factory=ZaberUnits)
    mode_bits: ZaberModeBits = field(default_factory=ZaberModeBits)


def trapezoid_duration(distance_m: float, speed_m_s: float, accel_m_s2: float) -> float:
    """Time of a rest-to-rest trapezoidal move of `distance_m` (s)."""
    d = abs(distance_m)
    if d == 0.0:
        return 0.0
    if accel_m_s2 <= 0 or not math.isfinite(accel_m_s2):
        return d / speed_m_s
    d_ramp = speed_m_s**2 / accel_m_s2  # accelerate + decelerate
    if d <= d_ramp:
        return 2.0 * math.sqrt(d / accel_m_s2)
    return 2.0 * speed_m_s / accel_m_s2 + (d - d_ramp) / speed_m_s


# --------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------


class ZaberRequest:
    """An outstanding command. `wait(timeout)` returns the reply or raises the error."""

    def __init__(self, device: int, command: int, data: int, message_id: int | None, reply_command: int,
                 deadline_s: float | None, internal: bool = False, expected_data: int | None = None,
                 poll: bool = False):
        self.device = device
        self.command = command
        self.data = data
        self.message_id = message_id
        self.reply_command = reply_command
        self.timeout_s = deadline_s  # relative timeout for an immediate reply, None for motion
        self.internal = internal  # driver-generated: errors are flagged on the device, not raised
        self.poll = poll  # a keep-alive poll (at most one round outstanding per device)
        self.expected_data = expected_data
        self.raw = b""  # the bytes sent (a retry sends them again, with the same message id)
        self.attempts = 0  # retries so far
        self.errors_at_send = 0  # len(frame_errors) when last sent
        self.sent_time = math.nan
        self.deadline = math.inf
        self.frame_errors: list[ZaberFrameError] = []
        self._event = threading.Event()
        self.reply: ZaberMessage | None = None
        self.error: BaseException | None = None

    def describe(self) -> str:
        return f"{command_name(self.command)}({self.data})"

    def done(self) -> bool:
        return self._event.is_set()

    def _finish(self, reply: ZaberMessage | None = None, error: BaseException | None = None) -> None:
        if self._event.is_set():
            return
        self.reply, self.error = reply, error
        self._event.set()

    def wait(self, timeout: float | None = None) -> ZaberMessage:
        """Block until the reply (or an error); raise TimeoutError after `timeout` s."""
        if not self._event.wait(timeout):
            raise TimeoutError(f"{self.describe()} to device {self.device} still outstanding after {timeout} s")
        if self.error is not None:
            raise self.error
        assert self.reply is not None
        return self.reply


@dataclass(frozen=True)
class StageSnapshot:
    """Latest known state of one device. Times are time.monotonic() (s); nan = never."""

    device: int
    position_m: float
    position_time: float
    status: int  # ZaberStatus code, -1 unknown
    status_time: float
    busy: bool  # a motion command (home/move/stop) is outstanding
    target_m: float  # target of the outstanding/last absolute move, nan if unknown
    homed: bool
    alive: bool  # the last request to this device was answered in time
    last_reply_time: float
    fault: ZaberError | None  # sticky until clear_faults()
    retries: int = 0  # requests to this device sent again after corrupt or lost bytes
    frame_errors: int = 0  # corrupt frames whose device byte names this device (the chain counts all)


@dataclass(frozen=True)
class ChainSnapshot:
    port: str
    time: float
    is_open: bool
    stages: tuple[StageSnapshot, ...]
    fault: ZaberError | None  # latest port-level fault (corrupt data, lost connection)
    frame_errors: int
    unmatched_replies: int
    retries: int = 0  # requests sent again after corrupt or lost bytes (all devices)

    @property
    def positions_m(self) -> tuple[float, ...]:
        return tuple(s.position_m for s in self.stages)

    @property
    def faulted(self) -> bool:
        return self.fault is not None or any(s.fault is not None for s in self.stages)

    def first_fault(self) -> ZaberError | None:
        for s in self.stages:
            if s.fault is not None:
                return s.fault
        return self.fault


@dataclass
class _DeviceState:
    device: int
    message_ids: bool = False
    position_data: int | None = None
    position_time: float = math.nan
    status: int = -1
    status_time: float = math.nan
    target_data: int | None = None
    homed: bool = False
    alive: bool = True
    last_reply: ZaberMessage | None = None
    fault: ZaberError | None = None
    mode: int | None = None
    speed_data: int | None = None
    accel_data: int | None = None
    device_id: int | None = None
    last_final_data: int | None = None  # exact position after the last completed motion
    poll_outstanding: int = 0
    fence: "ZaberRequest | None" = None  # Echo after a motion failed without its reply
    retries: int = 0
    frame_errors: int = 0  # corrupt frames whose device byte names this device
    original: dict = field(default_factory=dict)  # setting command -> value read at open


def _reply_command_for(command: int, data: int) -> int:
    if command == ZaberCommand.RETURN_SETTING:
        return int(data)
    return int(command)


class ZaberChain(SerialDevice):
    """Driver for a daisy chain of Zaber Binary devices on one serial port (no I/O until open)."""

    kind = "Zaber"

    def __init__(self, url: str, device_numbers: Sequence[int] = (1, 2, 3),
                 config: ZaberChainConfig | None = None):
        super().__init__(url, threading.RLock())
        self.device_numbers = tuple(int(d) for d in device_numbers)
        self.config = config if config is not None else ZaberChainConfig()
        if len(set(self.device_numbers)) != len(self.device_numbers) or not all(
            1 <= d <= 254 for d in self.device_numbers
        ):
            raise ValueError(f"device numbers must be distinct in 1..254, got {self.device_numbers}")
        if self.config.renumber and self.device_numbers != tuple(range(1, len(self.device_numbers) + 1)):
            raise ValueError("with renumber=True the devices are numbered 1..n in chain order")
        u = self.config.units
        self._max_pos = u.position_to_data(self.config.travel_m)
        self._margin = u.position_to_data(self.config.position_margin_m)
        self._write_lock = threading.Lock()
        self._devices = {d: _DeviceState(d) for d in self.device_numbers}
        self._pending: list[ZaberRequest] = []
        # Requests that timed out or were superseded: their replies may still come.
        self._retired: collections.deque[ZaberRequest] = collections.deque(maxlen=32)
        self._base_validator = ReplyValidator(self.device_numbers, self._max_pos, self._margin, allow_echo=True)
        # Message ids never equal a device number: after a lost byte the id slot holds the
        # next frame's device byte, which then matches no request.
        self._id_first = max(self.device_numbers) + 1
        self._framer = ZaberFramer(self._validate, self._device_uses_ids, self.config.frame_gap_s)
        self._next_id = max(self.device_numbers) + 1
        self._polling = False
        self._next_poll = 0.0
        self._frame_error_count = 0
        self._unmatched = 0
        self._retry_count = 0
        self._retry_wanted: set[ZaberRequest] = set()  # to send again once the framer resyncs
        self._last_handle = math.inf  # monotonic time of the reader thread's last pass [s]
        # Retried requests already answered: the other copy's reply may still come.
        self._duplicates: collections.deque[ZaberRequest] = collections.deque(maxlen=32)
        self._last_bytes: bytes | None = None
        self._recent_frame_errors: collections.deque[ZaberFrameError] = collections.deque(maxlen=8)
        self._renumber_replies: list[ZaberMessage] | None = None
        self._is_open = False

    # ---------------------------------------------------------------- lifecycle
    @property
    def is_open(self) -> bool:
        return self._is_open

    def _error(self, message: str) -> ZaberConnectionError:
        return ZaberConnectionError(message, port=self.url)

    def open(self, timeout: float = 5.0) -> None:
        """Open the port (9600 8N1), start the reader, renumber and identify the devices."""
        if self._is_open:
            return
        deadline = time.monotonic() + timeout
        cfg = self.config
        ser = self._open_port(baudrate=cfg.baudrate, bytesize=8, parity="N", stopbits=1,  # 8N1
                              xonxoff=False, rtscts=False, timeout=cfg.read_timeout_s,
                              write_timeout=cfg.write_timeout_s, exclusive=cfg.exclusive)
        self._is_open = True
        self._start_reader(ser)
        try:
            self._handshake(deadline)
        except BaseException:
            self.close()
            raise
        with self._lock:
            self._polling = self.config.poll_period_s is not None
            self._next_poll = time.monotonic()

    def _remaining(self, deadline: float, device: int | None = None) -> float:
        left = deadline - time.monotonic()
        if left <= 0:
            d = self.device_numbers[0] if device is None else device
            with self._lock:
                last = self._devices[d].last_reply
            raise DeviceTimeout(port=self.url, device=d, waiting_for="the open() handshake (open timeout spent)",
                                timeout_s=0.0, last_reply=last, last_bytes=self._last_bytes)
        return left

    def _handshake(self, deadline: float) -> None:
        cfg = self.config
        if cfg.renumber:
            with self._lock:
                self._renumber_replies = []
            self._write(encode_message(0, ZaberCommand.RENUMBER, 0))
            t_sent = time.monotonic()
            wait = min(max(cfg.renumber_wait_s, cfg.renumber_min_wait_s), self._remaining(deadline))
            t_end = t_sent + wait
            n = len(self.device_numbers)
            while time.monotonic() < t_end:  # bounded: renumber_wait_s
                with self._lock:
                    got = {m.device for m in self._renumber_replies if m.command == ZaberCommand.RENUMBER}
                    failed = any(m.command == ZaberCommand.ERROR for m in self._renumber_replies)
                if failed or (len(got) >= n and time.monotonic() - t_sent >= cfg.renumber_min_wait_s):
                    break
                time.sleep(0.01)
            with self._lock:
                replies, self._renumber_replies = self._renumber_replies, None
            for m in replies:
                if m.command == ZaberCommand.ERROR:
                    raise ZaberDeviceError(port=self.url, device=m.device, code=m.data, request="Renumber", raw=m.raw)
            got = {m.device for m in replies}
            missing = [d for d in self.device_numbers if d not in got]
            if missing:
                with self._lock:
                    last = self._devices[missing[0]].last_reply
                raise DeviceTimeout(port=self.url, device=missing[0], waiting_for="Renumber",
                                    timeout_s=wait, last_reply=last, last_bytes=self._last_bytes,
                                    frame_errors=list(self._recent_frame_errors))
        for d in self.device_numbers:
            mode = self._call(d, ZaberCommand.RETURN_SETTING, ZaberCommand.SET_DEVICE_MODE, deadline).data
            with self._lock:
                self._devices[d].original[int(ZaberCommand.SET_DEVICE_MODE)] = mode
            bits = cfg.mode_bits
            want = (mode | bits.message_ids) if cfg.use_message_ids else (mode & ~bits.message_ids)
            if want != mode:
                self._call(d, ZaberCommand.SET_DEVICE_MODE, want, deadline)
                mode = want
            with self._lock:
                st = self._devices[d]
                st.mode = mode
                st.message_ids = bool(mode & bits.message_ids)
                st.homed = bool(mode & bits.home_status)
            dev_id = self._call(d, ZaberCommand.RETURN_DEVICE_ID, 0, deadline).data
            speed = self._call(d, ZaberCommand.RETURN_SETTING, ZaberCommand.SET_TARGET_SPEED, deadline).data
            accel = self._call(d, ZaberCommand.RETURN_SETTING, ZaberCommand.SET_ACCELERATION, deadline).data
            pos = self._call(d, ZaberCommand.RETURN_CURRENT_POSITION, 0, deadline).data
            with self._lock:
                st = self._devices[d]
                st.device_id, st.speed_data, st.accel_data = dev_id, speed, accel
                st.original[int(ZaberCommand.SET_TARGET_SPEED)] = speed
                st.original[int(ZaberCommand.SET_ACCELERATION)] = accel
                st.last_final_data = pos

    def _call(self, device: int, command: int, data: int, deadline: float) -> ZaberMessage:
        req = self._send(device, command, data,
                         timeout_s=min(self.config.reply_timeout_s, self._remaining(deadline, device)))
        return req.wait()

    def _restore_settings(self) -> None:
        """Write back the device settings this driver changed (read at open): the message-ID
        mode bit (persistent on the devices), target speed and acceleration. Other mode bits
        keep their current value (the home status bit is the device's). Best effort."""
        bits = self.config.mode_bits.message_ids
        with self._lock:
            self._polling = False
            plan = []
            for d in self.device_numbers:
                st = self._devices[d]
                for cmd, orig in st.original.items():
                    now = {int(ZaberCommand.SET_DEVICE_MODE): st.mode, int(ZaberCommand.SET_TARGET_SPEED): st.speed_data,
                           int(ZaberCommand.SET_ACCELERATION): st.accel_data}[cmd]
                    if now is None:
                        continue
                    want = (now & ~bits) | (orig & bits) if cmd == ZaberCommand.SET_DEVICE_MODE else orig
                    if want != now:
                        plan.append((d, cmd, want))
        # The mode goes last: once the message-ID bit is off the device reads 32-bit data.
        mode = int(ZaberCommand.SET_DEVICE_MODE)
        for batch in ([p for p in plan if p[1] != mode], [p for p in plan if p[1] == mode]):
            reqs = []
            for d, cmd, want in batch:
                try:
                    reqs.append(self._send(d, cmd, want, internal=True))
                except ZaberError:
                    pass
            t_end = time.monotonic() + self.config.reply_timeout_s * (self.config.retries + 1) + 0.1
            for r in reqs:
                try:
                    r.wait(max(0.0, t_end - time.monotonic()))
                except (ZaberError, TimeoutError):
                    pass

    def close(self) -> None:
        """Restore the settings changed at open, stop the background thread and close the
        port. Outstanding requests fail."""
        if self._is_open and self._serial is not None and self._thread is not None and self._thread.is_alive():
            self._restore_settings()
        super().close()
        with self._lock:
            pending, self._pending = self._pending, []
            self._polling = False
        for r in pending:
            r._finish(error=ZaberError(f"{self.url} closed while {r.describe()} to device {r.device} was outstanding",
                                       port=self.url, device=r.device))
        self._is_open = False

    # ---------------------------------------------------------------- snapshot
    def latest(self) -> ChainSnapshot:
        """Snapshot of the latest position/status per device (non-blocking)."""
        u = self.config.units
        with self._lock:
            busy = {d: False for d in self.device_numbers}
            for r in self._pending:
                if r.command in MOTION_COMMANDS and r.device in busy:
                    busy[r.device] = True
            stages = tuple(
                StageSnapshot(
                    device=st.device,
                    position_m=u.data_to_position(st.position_data) if st.position_data is not None else math.nan,
                    position_time=st.position_time,
                    status=st.status,
                    status_time=st.status_time,
                    busy=busy[st.device],
                    target_m=u.data_to_position(st.target_data) if st.target_data is not None else math.nan,
                    homed=st.homed,
                    alive=st.alive,
                    last_reply_time=st.last_reply.time if st.last_reply is not None else math.nan,
                    fault=st.fault,
                    retries=st.retries,
                    frame_errors=st.frame_errors,
                )
                for st in (self._devices[d] for d in self.device_numbers)
            )
            return ChainSnapshot(self.url, time.monotonic(), self._is_open, stages, self._fault,
                                 self._frame_error_count, self._unmatched, self._retry_count)

    def clear_faults(self) -> None:
        """Forget the latched faults (the operator's Clear fault). Requests still waiting on a device
        that had stopped answering are given up (``RequestAbandoned``, no new fault): it dropped them,
        and their timeouts would fault the chain again once it answers again."""
        with self._lock:
            self._fault = None
            for st in self._devices.values():
                st.fault = None
            for r in [r for r in self._pending if not self._devices[r.device].alive]:
                self._retired.append(r)
                self._complete(r, error=RequestAbandoned(
                    f"{r.describe()} to device {r.device} on {self.url} given up: the device had stopped "
                    f"answering when its faults were cleared", port=self.url, device=r.device))

    def speed(self, device: int) -> float:
        """Last known target speed setting of `device` (m/s)."""
        with self._lock:
            d = self._devices[device].speed_data
        return self.config.units.data_to_speed(d) if d else math.nan

    def acceleration(self, device: int) -> float:
        with self._lock:
            d = self._devices[device].accel_data
        return self.config.units.data_to_accel(d) if d else math.nan

    def device_id(self, device: int) -> int | None:
        """Device ID read at open (Return Device ID)."""
        with self._lock:
            return self._devices[device].device_id

    # ---------------------------------------------------------------- sending
    def _check_device(self, device: int) -> None:
        if device not in self._devices:
            raise ValueError(f"device {device} is not in the chain {self.device_numbers}")

    def _write(self, raw: bytes) -> None:
        ser = self._serial
        if ser is None:
            raise self._error(f"{self.url} is not open")
        try:
            with self._write_lock:
                ser.write(raw)
        except Exception as e:  # SerialException, OSError, write timeout
            err = self._error(f"write to {self.url} failed: {e}")
            with self._lock:
                self._fault = err
            raise err from e

    def _send(self, device: int, command: int, data: int = 0, *, timeout_s: float | None = None,
              motion: bool | None = None, internal: bool = False, poll: bool = False,
              expected_data: int | None = None) -> ZaberRequest:
        if not self._is_open:
            raise self._error(f"{self.url} is not open (call open(timeout) first)")
        self._check_device(device)
        command = int(command)
        data = int(data)
        motion = command in MOTION_COMMANDS if motion is None else motion
        timeout_s = None if motion else (self.config.reply_timeout_s if timeout_s is None else timeout_s)
        with self._lock:
            st = self._devices[device]
            mid = None
            if st.message_ids:
                # Skip ids still in use by this device's outstanding (or retired) requests: a long
                # Move stays outstanding while the keep-alive polls wrap the id space.
                busy = {r.message_id for r in self._pending if r.device == device}
                busy |= {r.message_id for r in self._retired if r.device == device}
                for _ in range(256):
                    mid = self._next_id
                    self._next_id = self._next_id + 1 if self._next_id < 254 else self._id_first
                    if mid not in busy:
                        break
            raw = encode_message(device, command, data, mid)
            req = ZaberRequest(device, command, data, mid, _reply_command_for(command, data), timeout_s,
                               internal=internal, expected_data=expected_data, poll=poll)
            req.raw = raw
            if command in _SUPERSEDING:
                for old in [r for r in self._pending if r.device == device and r.command in MOTION_COMMANDS]:
                    self._pending.remove(old)
                    self._retired.append(old)
                    old._finish(error=MoveInterrupted(
                        f"{old.describe()} to device {device} on {self.url} was superseded by "
                        f"{command_name(command)}", port=self.url, device=device))
            if command == ZaberCommand.RESET:
                req._finish(reply=ZaberMessage(device, command, data, mid, raw, time.monotonic()))
            else:
                self._pending.append(req)
                if poll:
                    st.poll_outstanding += 1
            req.sent_time = time.monotonic()
            req.deadline = req.sent_time + timeout_s if timeout_s is not None else math.inf
            try:  # written under the lock: the order of sent_time is the order on the wire
                self._write(raw)
            except ZaberError as e:
                self._complete(req, error=e)
        return req

    def send_command(self, device: int, command: int, data: int = 0) -> ZaberRequest:
        """Send any command (raw data units). Motion commands wait for completion."""
        return self._send(device, command, data)

    def send_home(self, device: int) -> ZaberRequest:
        with self._lock:
            self._devices[device].target_data = 0
        return self._send(device, ZaberCommand.HOME, 0, expected_data=0)

    def send_move_absolute(self, device: int, position_m: float) -> ZaberRequest:
        self._check_device(device)
        data = self.config.units.position_to_data(position_m)
        with self._lock:
            self._devices[device].target_data = data
        return self._send(device, ZaberCommand.MOVE_ABSOLUTE, data, expected_data=data)

    def send_move_relative(self, device: int, distance_m: float) -> ZaberRequest:
        self._check_device(device)
        data = self.config.units.position_to_data(distance_m)
        with self._lock:
            st = self._devices[device]
            idle = not any(r.device == device and r.command in MOTION_COMMANDS for r in self._pending)
            expected = st.last_final_data + data if (idle and st.last_final_data is not None) else None
            st.target_data = expected
        return self._send(device, ZaberCommand.MOVE_RELATIVE, data, expected_data=expected)

    def send_move_at_speed(self, device: int, speed_m_s: float) -> ZaberRequest:
        """Move at constant speed (signed, m/s); the reply is immediate."""
        with self._lock:
            st = self._devices[device]
            st.target_data = st.last_final_data = None  # known again at Limit Active / Stop
        return self._send(device, ZaberCommand.MOVE_AT_CONSTANT_SPEED, self.config.units.speed_to_data(speed_m_s))

    def send_stop(self, device: int) -> ZaberRequest:
        return self._send(device, ZaberCommand.STOP, 0)

    def send_set_speed(self, device: int, speed_m_s: float) -> ZaberRequest:
        data = self.config.units.speed_to_data(speed_m_s)
        if data <= 0:
            raise ValueError(f"speed {speed_m_s} m/s rounds to {data} (must be > 0)")
        return self._send(device, ZaberCommand.SET_TARGET_SPEED, data)

    def send_set_acceleration(self, device: int, accel_m_s2: float) -> ZaberRequest:
        data = self.config.units.accel_to_data(accel_m_s2)
        if data <= 0:
            raise ValueError(f"acceleration {accel_m_s2} m/s^2 rounds to {data} (must be > 0)")
        return self._send(device, ZaberCommand.SET_ACCELERATION, data)

    def send_poll(self, device: int) -> tuple[ZaberRequest, ZaberRequest]:
        """Request position and status; the replies update latest()."""
        return (self._send(device, ZaberCommand.RETURN_CURRENT_POSITION),
                self._send(device, ZaberCommand.RETURN_STATUS))

    # ---------------------------------------------------------------- blocking helpers
    def _devices_arg(self, devices: int | Iterable[int] | None) -> tuple[int, ...]:
        if devices is None:
            return self.device_numbers
        if isinstance(devices, int):
            return (devices,)
        return tuple(devices)

    def motion_timeout(self, device: int, distance_m: float | None) -> float:
        """Time allowed for a motion of ``distance_m`` (None: the whole travel) at the device's speed [s]."""
        return self._motion_timeout(device, distance_m)

    def _motion_timeout(self, device: int, distance_m: float | None) -> float:
        with self._lock:
            st = self._devices[device]
            v = self.config.units.data_to_speed(st.speed_data) if st.speed_data else 1e-3
            a = self.config.units.data_to_accel(st.accel_data) if st.accel_data else math.inf
        d = self.config.travel_m if distance_m is None or not math.isfinite(distance_m) else abs(distance_m)
        return 1.5 * trapezoid_duration(d, v, a) + self.config.move_timeout_margin_s

    def _wait(self, req: ZaberRequest, timeout: float) -> ZaberMessage:
        try:
            return req.wait(timeout)
        except TimeoutError:
            with self._lock:
                st = self._devices[req.device]
                err = DeviceTimeout(port=self.url, device=req.device, waiting_for=req.describe(),
                                    timeout_s=timeout, last_reply=st.last_reply, last_bytes=self._last_bytes,
                                    frame_errors=req.frame_errors)
                if req.command in MOTION_COMMANDS:
                    self._fail_motion(req, err)
                else:
                    self._complete(req, error=err)
            raise err from None

    def _distance_to(self, device: int, position_m: float) -> float | None:
        with self._lock:
            p = self._devices[device].position_data
        return None if p is None else position_m - self.config.units.data_to_position(p)

    def home(self, devices: int | Iterable[int] | None = None, timeout: float | None = None) -> tuple[float, ...]:
        """Home the devices (all by default) together; return final positions (m)."""
        devs = self._devices_arg(devices)
        reqs = [self.send_home(d) for d in devs]
        t = timeout if timeout is not None else max(self._motion_timeout(d, None) for d in devs)
        t_end = time.monotonic() + t
        return tuple(self.config.units.data_to_position(self._wait(r, max(0.0, t_end - time.monotonic())).data)
                     for r in reqs)

    def move_absolute(self, device: int, position_m: float, timeout: float | None = None) -> float:
        """Move to `position_m` and wait; return the final position (m)."""
        t = timeout if timeout is not None else self._motion_timeout(device, self._distance_to(device, position_m))
        return self.config.units.data_to_position(self._wait(self.send_move_absolute(device, position_m), t).data)

    def move_absolute_many(self, positions_m: Mapping[int, float] | Sequence[float],
                           timeout: float | None = None) -> tuple[float, ...]:
        """Start absolute moves on several devices, then wait for all; positions by device or in chain order."""
        if isinstance(positions_m, Mapping):
            items = list(positions_m.items())
        else:
            items = list(zip(self.device_numbers, positions_m))
        t = timeout if timeout is not None else max(self._motion_timeout(d, self._distance_to(d, p)) for d, p in items)
        reqs = [self.send_move_absolute(d, p) for d, p in items]
        t_end = time.monotonic() + t
        return tuple(self.config.units.data_to_position(self._wait(r, max(0.0, t_end - time.monotonic())).data)
                     for r in reqs)

    def move_relative(self, device: int, distance_m: float, timeout: float | None = None) -> float:
        """Move by `distance_m` and wait; return the final position (m)."""
        t = timeout if timeout is not None else self._motion_timeout(device, distance_m)
        return self.config.units.data_to_position(self._wait(self.send_move_relative(device, distance_m), t).data)

    def stop(self, devices: int | Iterable[int] | None = None, timeout: float | None = None) -> tuple[float, ...]:
        """Stop (decelerate) and wait; return final positions (m)."""
        devs = self._devices_arg(devices)
        reqs = [self.send_stop(d) for d in devs]
        t = timeout if timeout is not None else 2.0 + self.config.move_timeout_margin_s
        t_end = time.monotonic() + t
        return tuple(self.config.units.data_to_position(self._wait(r, max(0.0, t_end - time.monotonic())).data)
                     for r in reqs)

    def position(self, device: int, timeout: float | None = None) -> float:
        """Query the current position (m)."""
        r = self._send(device, ZaberCommand.RETURN_CURRENT_POSITION, timeout_s=timeout)
        return self.config.units.data_to_position(r.wait().data)

    def status(self, device: int, timeout: float | None = None) -> int:
        """Query Return Status; a ZaberStatus value when known."""
        data = self._send(device, ZaberCommand.RETURN_STATUS, timeout_s=timeout).wait().data
        try:
            return ZaberStatus(data)
        except ValueError:
            return data

    def set_speed(self, devices: int | Iterable[int] | None, speed_m_s: float) -> None:
        """Set the target speed (m/s) of the devices (all if None); waits for the echoes."""
        reqs = [self.send_set_speed(d, speed_m_s) for d in self._devices_arg(devices)]
        for r in reqs:
            r.wait()

    def set_acceleration(self, devices: int | Iterable[int] | None, accel_m_s2: float) -> None:
        reqs = [self.send_set_acceleration(d, accel_m_s2) for d in self._devices_arg(devices)]
        for r in reqs:
            r.wait()

    def echo(self, device: int, value: int, timeout: float | None = None) -> int:
        return self._send(device, ZaberCommand.ECHO_DATA, value, timeout_s=timeout).wait().data

    # ---------------------------------------------------------------- reader thread
    def _device_uses_ids(self, device: int) -> bool:
        st = self._devices.get(device)
        return st.message_ids if st is not None else False

    def _validate(self, msg: ZaberMessage) -> str | None:
        """Framer validation: context-free plausibility plus request matching (under lock)."""
        if self._renumber_replies is not None and msg.command == ZaberCommand.RENUMBER:
            return None if msg.device in self._devices else f"renumbered device {msg.device} not expected"
        extra = {r.reply_command for r in self._pending if r.device == msg.device}
        if msg.command in extra and msg.device in self._devices:
            reason = data_problem(msg.command, msg.data, self._max_pos, self._margin)
        else:
            reason = self._base_validator(msg)
        if reason is not None:
            return reason
        if msg.command == ZaberCommand.ECHO_DATA:
            if not any(r.device == msg.device and r.command == ZaberCommand.ECHO_DATA and r.data == msg.data
                       for r in self._pending):
                return f"echo data {msg.data} matches no outstanding Echo to device {msg.device}"
        if msg.message_id is not None and msg.command not in UNSOLICITED_COMMANDS:
            ids = {r.message_id for r in self._pending if r.device == msg.device}
            ids |= {r.message_id for r in self._retired if r.device == msg.device}
            ids |= {r.message_id for r in self._duplicates if r.device == msg.device}
            if msg.message_id not in ids:
                return f"message id {msg.message_id} matches no request to device {msg.device}"
        return None

    def _handle(self, data: bytes, now: float) -> None:
        with self._lock:
            # Time this reader thread was held (a loaded host; in-process emulators are held with it)
            # does not count against the devices: their deadlines move on by it. A pass normally
            # follows the last within one read timeout.
            held = now - self._last_handle - 2 * self.config.read_timeout_s
            self._last_handle = now
            if held > 0:
                for r in self._pending:
                    r.deadline += held
            if data:
                self._last_bytes = bytes(data[-12:])
                items = self._framer.feed(data, now)
            else:
                items = self._framer.poll(now)
            for item in items:
                if isinstance(item, FrameFault):
                    self._on_frame_fault(item)
                else:
                    self._dispatch(item)
            self._retry_deferred()
            self._check_timeouts(now)
            polls = self._due_polls(now)
        for dev in polls:
            try:
                self._send(dev, ZaberCommand.RETURN_CURRENT_POSITION, internal=True, poll=True)
                if self.config.poll_status:
                    self._send(dev, ZaberCommand.RETURN_STATUS, internal=True, poll=True)
            except ZaberError:
                pass

    def _read_failed(self, e: BaseException) -> None:  # the port vanished
        err = self._error(f"lost connection on {self.url}: {e}")
        with self._lock:
            self._fault = err
            pending, self._pending = self._pending, []
            for st in self._devices.values():
                st.alive = False
        for r in pending:
            r._finish(error=err)

    def _due_polls(self, now: float) -> list[int]:
        if not self._polling or now < self._next_poll:
            return []
        self._next_poll = now + self.config.poll_period_s
        return [d for d, st in self._devices.items() if st.poll_outstanding == 0]

    def _on_frame_fault(self, fault: FrameFault) -> None:
        dev = fault.raw[0] if fault.raw and fault.raw[0] in self._devices else None
        err = ZaberFrameError(port=self.url, raw=fault.raw, reason=fault.reason, device=dev, t=fault.time)
        self._fault = err
        self._frame_error_count += 1
        if dev is not None:
            self._devices[dev].frame_errors += 1
        self._recent_frame_errors.append(err)
        for r in self._pending:
            r.frame_errors.append(err)
        # Replies to requests sent before these bytes may have been among them: send those
        # again once the framer has resynchronised (it discards until the line is idle; a
        # retry sent earlier would have its reply discarded too). See `_retry_deferred`.
        for r in self._pending:
            if r.timeout_s is not None and r.sent_time <= fault.time and self._can_retry(r):
                self._retry_wanted.add(r)

    def _retry_deferred(self) -> None:
        if not self._retry_wanted or self._framer.discarding:
            return
        wanted, self._retry_wanted = self._retry_wanted, set()
        for r in sorted(wanted, key=lambda r: r.sent_time):
            if r in self._pending and self._can_retry(r):
                self._retry(r)

    def _can_retry(self, r: ZaberRequest) -> bool:
        cmds = _RETRYABLE_MOTION if r.command in MOTION_COMMANDS else _RETRYABLE_IMMEDIATE
        return r.command in cmds and r.attempts < self.config.retries and not r.done()

    def _retry(self, r: ZaberRequest) -> None:
        """Send `r` again (same bytes, same message id); called under the lock."""
        r.attempts += 1
        self._retry_count += 1
        self._devices[r.device].retries += 1
        r.errors_at_send = len(r.frame_errors)
        r.sent_time = time.monotonic()
        r.deadline = r.sent_time + r.timeout_s if r.timeout_s is not None else math.inf
        try:
            self._write(r.raw)
        except ZaberError as e:
            self._complete(r, error=e)

    def _match(self, msg: ZaberMessage) -> ZaberRequest | None:
        for r in self._pending:
            if r.device != msg.device:
                continue
            if msg.message_id is not None and r.message_id is not None:
                if r.message_id == msg.message_id and r.reply_command == msg.command:
                    return r
            elif r.reply_command == msg.command:
                return r
        return None

    def _match_error(self, msg: ZaberMessage) -> ZaberRequest | None:
        mine = [r for r in self._pending if r.device == msg.device]
        if not mine:
            return None
        if msg.message_id is not None:
            for r in mine:
                if r.message_id == msg.message_id:
                    return r
            return None
        code = msg.data
        by_code = {1: ZaberCommand.HOME, 2: ZaberCommand.RENUMBER}
        if code in by_code or 20 <= code <= 22 or 36 <= code <= 48:
            cmd = by_code.get(code, code)
            for r in mine:
                if r.command == cmd:
                    return r
        if code == 53:
            for r in mine:
                if r.command == ZaberCommand.RETURN_SETTING:
                    return r
        immediate = [r for r in mine if r.command not in MOTION_COMMANDS]
        return (immediate or mine)[0]

    def _dispatch(self, msg: ZaberMessage) -> None:
        st = self._devices[msg.device]
        st.last_reply = msg
        st.alive = True
        if self._renumber_replies is not None and msg.command in (ZaberCommand.RENUMBER, ZaberCommand.ERROR):
            self._renumber_replies.append(msg)
            return
        if msg.command == ZaberCommand.ERROR:
            req = self._match_error(msg)
            err = ZaberDeviceError(port=self.url, device=msg.device, code=msg.data,
                                   request=req.describe() if req else "", raw=msg.raw)
            if req is None or req.internal:
                st.fault = err
            if req is not None:
                self._complete(req, error=err)
            return
        if msg.command in UNSOLICITED_COMMANDS:
            self._update_position(st, msg)
            if msg.command == ZaberCommand.LIMIT_ACTIVE:
                st.last_final_data = msg.data
            return
        if (msg.command in MOTION_COMMANDS and msg.command != ZaberCommand.STOP and st.fence is not None
                and not st.fence.done()):
            self._unmatched += 1  # a reply to a motion failed earlier (see _fail_motion)
            return
        req = self._match(msg)
        if req is None:
            self._unmatched += 1
            dup = next((r for r in self._duplicates if r.device == msg.device and r.reply_command == msg.command
                        and (msg.message_id is None or r.message_id == msg.message_id)), None)
            if dup is not None:  # the second answer to a request that was sent twice
                self._duplicates.remove(dup)
                return
            late = any(r.device == msg.device and r.reply_command == msg.command for r in self._retired)
            if msg.command not in MOTION_COMMANDS:
                what = "late reply (after its request timed out)" if late else "reply matching no request"
                self._fault = ZaberFrameError(port=self.url, raw=msg.raw, reason=what, device=msg.device, t=msg.time)
            return
        if msg.command == ZaberCommand.RETURN_CURRENT_POSITION or msg.command in MOTION_COMMANDS:
            self._update_position(st, msg)
        if msg.command == ZaberCommand.RETURN_STATUS:
            st.status, st.status_time = msg.data, msg.time
            if msg.data == ZaberStatus.IDLE and (st.fence is None or st.fence.done()):
                # Idle, yet a motion sent before this query has not replied: its reply was lost
                # (the device answers in order). Send an idempotent one again: an absolute move, a
                # Home or the client's Stop (not the fence's own Stop, see _fail_motion).
                for m in [m for m in self._pending if m.device == msg.device and m.command in MOTION_COMMANDS
                          and m.sent_time < req.sent_time
                          and not (m.command == ZaberCommand.STOP and m.internal)]:
                    if self._can_retry(m):
                        self._retry(m)
            if msg.data == ZaberStatus.STALLED:
                err = StageStalled(f"Zaber device {msg.device} on {self.url} reports status 13 (stalled); "
                                   f"bytes {hexbytes(msg.raw)}", port=self.url, device=msg.device)
                st.fault = err
                # The device answers in order: only motions sent before this query are stalled.
                for r in [r for r in self._pending if r.device == msg.device and r.command in MOTION_COMMANDS
                          and r.sent_time < req.sent_time]:
                    self._fail_motion(r, err)
        elif msg.command == ZaberCommand.SET_TARGET_SPEED:
            st.speed_data = msg.data
        elif msg.command == ZaberCommand.SET_ACCELERATION:
            st.accel_data = msg.data
        elif msg.command == ZaberCommand.SET_DEVICE_MODE:
            st.mode = msg.data
        if req.command in MOTION_COMMANDS:
            st.last_final_data = msg.data
            if req.command == ZaberCommand.HOME:
                st.homed = True
            if req.expected_data is not None and abs(msg.data - req.expected_data) > 1:
                u = self.config.units
                err = StageStalled(
                    f"Zaber device {msg.device} on {self.url}: {req.describe()} ended at "
                    f"{u.data_to_position(msg.data) * 1e3:.4f} mm, "
                    f"target {u.data_to_position(req.expected_data) * 1e3:.4f} mm"
                    f" (stalled or blocked); bytes {hexbytes(msg.raw)}", port=self.url, device=msg.device)
                st.fault = err
                self._complete(req, error=err)
                return
        self._complete(req, reply=msg)

    def _update_position(self, st: _DeviceState, msg: ZaberMessage) -> None:
        st.position_data, st.position_time = msg.data, msg.time

    def _complete(self, req: ZaberRequest, reply: ZaberMessage | None = None,
                  error: BaseException | None = None) -> None:
        if req in self._pending:
            self._pending.remove(req)
        if req.attempts and reply is not None:
            self._duplicates.append(req)
        if req.poll and not req.done():
            st = self._devices[req.device]
            st.poll_outstanding = max(0, st.poll_outstanding - 1)
        req._finish(reply=reply, error=error)

    def _fail_motion(self, req: ZaberRequest, err: ZaberError) -> None:
        """Fail a motion without its reply. The device may still send that reply, which
        without message ids could pair with the next motion: send Stop (supersedes the
        motion on the device, so it generates no later reply) then an Echo fence, and
        discard motion replies from this device until the Echo comes back (in order)."""
        if req.done():
            return
        st = self._devices[req.device]
        self._retired.append(req)
        st.last_final_data = None  # where it stopped is unknown until a motion reply
        self._complete(req, error=err)
        if req.internal or st.message_ids or (st.fence is not None and not st.fence.done()):
            return
        self._fence_count = getattr(self, "_fence_count", 0) + 1
        try:
            self._send(req.device, ZaberCommand.STOP, internal=True)
            st.fence = self._send(req.device, ZaberCommand.ECHO_DATA, 0x5A000000 + self._fence_count % 0x1000000,
                                  internal=True)
        except ZaberError:
            st.fence = None

    def _check_timeouts(self, now: float) -> None:
        expired = [r for r in self._pending if r.deadline < now]
        for r in expired:
            if len(r.frame_errors) > r.errors_at_send and self._can_retry(r):
                # Corrupt bytes meanwhile: a lost reply, not a silent device.
                if self._framer.discarding:
                    self._retry_wanted.add(r)
                    r.deadline = now + self.config.frame_gap_s + self.config.read_timeout_s
                else:
                    self._retry(r)
                continue
            st = self._devices[r.device]
            cls = CorruptReply if r.frame_errors else DeviceTimeout
            err = cls(port=self.url, device=r.device, waiting_for=r.describe(), timeout_s=r.timeout_s or 0.0,
                      last_reply=st.last_reply, last_bytes=self._last_bytes, frame_errors=r.frame_errors, now=now)
            st.alive = False
            st.fault = err
            self._retired.append(r)
            self._complete(r, error=err)
            # A silent device will not finish its moves either.
            for m in [m for m in self._pending if m.device == r.device and m.command in MOTION_COMMANDS]:
                self._fail_motion(m, err)
