"""Zaber Binary protocol: commands, statuses, the 6-byte codec, units, the stream framer
and its validators, and the errors the driver raises (`hw_interface.zaber.driver`).

Wire format (DEVICES.md): every message is 6 bytes, device number, command number and
a signed 32-bit little-endian data word. In message-ID mode the last data byte carries an
id (0-255) and the data shrinks to signed 24 bits.

The protocol has no checksum and no sync byte. The framer therefore relies on:
  * validation of each 6-byte window (device in the chain, a known reply command,
    data plausible for that command: positions within travel, status codes known,
    settings within 24 bits, message ids matching an outstanding request), and
  * resynchronisation at line idle: after any invalid window every byte is discarded
    until the line has been silent for `gap_s`; replies to requests come in bursts, so
    the line goes idle between them.
With these rules a single lost byte in a burst of range-checked replies never yields a
wrong value (the window that contains the loss takes its most significant data byte
from the next frame's non-zero device byte, so it fails the range check). A corrupted
low data byte, or a header byte corrupted into another valid header, cannot be detected
by any Binary-protocol reader; message ids narrow the second case.

No I/O here: the driver (`driver.ZaberChain`) and the emulator (`emulator.ZaberEmulator`)
both build on this module. SI units where units apply (m, m/s, m/s^2, s).
"""

from __future__ import annotations

import enum
import math
import struct
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

MESSAGE_LENGTH = 6
_INT32_MIN, _INT32_MAX = -(1 << 31), (1 << 31) - 1
_INT24_MIN, _INT24_MAX = -(1 << 23), (1 << 23) - 1


class ZaberCommand(enum.IntEnum):
    """Binary command numbers listed in DEVICES.md."""

    RESET = 0
    HOME = 1
    RENUMBER = 2
    MOVE_TRACKING = 8  # unsolicited, every 0.25 s during moves (device mode bit)
    LIMIT_ACTIVE = 9  # unsolicited
    MANUAL_MOVE_TRACKING = 10  # unsolicited (knob)
    STORE_CURRENT_POSITION = 16  # data: address 0..15; reply: the address
    RETURN_STORED_POSITION = 17  # data: address; reply: the stored position
    MOVE_TO_STORED_POSITION = 18  # data: address; reply when the motion ends: final position
    MOVE_ABSOLUTE = 20
    MOVE_RELATIVE = 21
    MOVE_AT_CONSTANT_SPEED = 22
    STOP = 23
    RESTORE_SETTINGS = 36
    SET_MICROSTEP_RESOLUTION = 37
    SET_RUNNING_CURRENT = 38
    SET_HOLD_CURRENT = 39
    SET_DEVICE_MODE = 40
    SET_HOME_SPEED = 41
    SET_TARGET_SPEED = 42
    SET_ACCELERATION = 43
    SET_MAXIMUM_POSITION = 44
    SET_CURRENT_POSITION = 45
    SET_MAXIMUM_RELATIVE_MOVE = 46
    SET_HOME_OFFSET = 47
    SET_ALIAS_NUMBER = 48
    SET_LOCK_STATE = 49
    RETURN_DEVICE_ID = 50
    RETURN_FIRMWARE_VERSION = 51  # version x 100
    RETURN_POWER_SUPPLY_VOLTAGE = 52  # volts x 10
    RETURN_SETTING = 53
    RETURN_STATUS = 54
    ECHO_DATA = 55
    RETURN_FIRMWARE_BUILD = 56
    RETURN_CURRENT_POSITION = 60
    RETURN_SERIAL_NUMBER = 63
    ERROR = 255


class ZaberStatus(enum.IntEnum):
    """Return Status (54) codes."""

    IDLE = 0
    HOMING = 1
    MANUAL_MOVE_VELOCITY = 10
    MANUAL_MOVE_DISPLACEMENT = 11
    STALLED = 13
    STORED_POSITION_MOVE = 18
    MOVING_ABSOLUTE = 20
    MOVING_RELATIVE = 21
    MOVING_CONSTANT_SPEED = 22
    STOPPING = 23
    PARKED = 65


# Error codes (DEVICES.md: *unconfirmed for this firmware*; names are for messages only).
ERROR_NAMES: dict[int, str] = {
    1: "cannot home",
    2: "invalid device number",
    14: "voltage low",
    15: "voltage high",
    20: "absolute position out of range",
    21: "relative position out of range",
    22: "invalid velocity",
    53: "invalid setting",
    64: "invalid command",
    255: "busy",
}

UNSOLICITED_COMMANDS = frozenset(
    {ZaberCommand.MOVE_TRACKING, ZaberCommand.LIMIT_ACTIVE, ZaberCommand.MANUAL_MOVE_TRACKING}
)
POSITION_REPLY_COMMANDS = frozenset(
    {
        ZaberCommand.HOME,
        ZaberCommand.MOVE_ABSOLUTE,
        ZaberCommand.MOVE_RELATIVE,
        ZaberCommand.STOP,
        ZaberCommand.RETURN_CURRENT_POSITION,
        ZaberCommand.RETURN_STORED_POSITION,
        ZaberCommand.MOVE_TO_STORED_POSITION,
        ZaberCommand.SET_CURRENT_POSITION,
        ZaberCommand.MOVE_TRACKING,
        ZaberCommand.LIMIT_ACTIVE,
        ZaberCommand.MANUAL_MOVE_TRACKING,
    }
)
# Commands whose reply comes when motion ends (no reply timeout; liveness by polling).
MOTION_COMMANDS = frozenset(
    {ZaberCommand.HOME, ZaberCommand.MOVE_ABSOLUTE, ZaberCommand.MOVE_RELATIVE, ZaberCommand.STOP,
     ZaberCommand.MOVE_TO_STORED_POSITION}
)
# Reply commands the framer accepts by default (a reply never carries 0 or 53).
REPLY_COMMANDS = frozenset(int(c) for c in ZaberCommand) - {
    int(ZaberCommand.RESET),
    int(ZaberCommand.RETURN_SETTING),
}


def error_name(code: int) -> str:
    """Human-readable name of a Zaber error code."""
    if code in ERROR_NAMES:
        return ERROR_NAMES[code]
    if 36 <= code <= 48:
        try:
            setting = ZaberCommand(code).name.lower()
        except ValueError:
            setting = f"setting {code}"
        return f"{setting} out of range"
    return f"error {code}"


def command_name(command: int) -> str:
    try:
        return ZaberCommand(command).name
    except ValueError:
        return f"command {command}"


def hexbytes(raw: bytes | bytearray | None) -> str:
    """Bytes as space-separated hex, e.g. '01 3c 00 10 00 00'."""
    if raw is None:
        return "nothing"
    return " ".join(f"{b:02x}" for b in raw) if raw else "(empty)"


# --------------------------------------------------------------------------------------
# Codec
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ZaberMessage:
    """One 6-byte Binary message (command or reply). `time` is time.monotonic() of receipt."""

    device: int
    command: int
    data: int
    message_id: int | None = None
    raw: bytes = b""
    time: float = math.nan

    def encode(self) -> bytes:
        return encode_message(self.device, self.command, self.data, self.message_id)

    def describe(self) -> str:
        mid = "" if self.message_id is None else f", id {self.message_id}"
        return (
            f"[device {self.device}, {command_name(self.command)}, data {self.data}{mid}]"
            f" ({hexbytes(self.raw or self.encode())})"
        )


def encode_message(device: int, command: int, data: int = 0, message_id: int | None = None) -> bytes:
    """Encode a message. With `message_id`, data must fit in signed 24 bits."""
    if not 0 <= device <= 255:
        raise ValueError(f"device number {device} not in 0..255")
    if not 0 <= command <= 255:
        raise ValueError(f"command number {command} not in 0..255")
    data = int(data)
    if message_id is None:
        if not _INT32_MIN <= data <= _INT32_MAX:
            raise ValueError(f"data {data} does not fit in signed 32 bits")
        return struct.pack("<BBi", device, command, data)
    if not 0 <= message_id <= 255:
        raise ValueError(f"message id {message_id} not in 0..255")
    if not _INT24_MIN <= data <= _INT24_MAX:
        raise ValueError(f"data {data} does not fit in signed 24 bits (message-ID mode)")
    return struct.pack("<BB", device, command) + (data & 0xFFFFFF).to_bytes(3, "little") + bytes((message_id,))


def decode_message(raw: bytes | bytearray, message_ids: bool = False, t: float = math.nan) -> ZaberMessage:
    """Decode exactly 6 bytes. In message-ID mode byte 5 is the id and data is signed 24-bit."""
    if len(raw) != MESSAGE_LENGTH:
        raise ValueError(f"a Zaber message is 6 bytes, got {len(raw)}: {hexbytes(raw)}")
    raw = bytes(raw)
    if message_ids:
        data = int.from_bytes(raw[2:5], "little", signed=True)
        return ZaberMessage(raw[0], raw[1], data, raw[5], raw, t)
    data = int.from_bytes(raw[2:6], "little", signed=True)
    return ZaberMessage(raw[0], raw[1], data, None, raw, t)


# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------


class ZaberError(Exception):
    """Base class. `device` may be None for port-level problems."""

    def __init__(self, message: str, *, port: str = "", device: int | None = None):
        super().__init__(message)
        self.port = port
        self.device = device


class ZaberConnectionError(ZaberError):
    """The port could not be opened, or it failed while open."""


class ZaberDeviceError(ZaberError):
    """A device replied with Error (255). `code` and `name` give the error."""

    def __init__(self, *, port: str, device: int, code: int, request: str = "", raw: bytes = b""):
        self.code = code
        self.name = error_name(code)
        self.raw = raw
        self.request = request
        what = f" to {request}" if request else ""
        super().__init__(
            f"Zaber device {device} on {port} replied error {code} ({self.name}){what}; "
            f"bytes {hexbytes(raw)}",
            port=port,
            device=device,
        )


class ZaberFrameError(ZaberError):
    """Bytes that do not form a valid reply (corrupt, lost or misaligned bytes)."""

    def __init__(self, *, port: str, raw: bytes, reason: str, device: int | None = None, t: float = math.nan):
        self.raw = raw
        self.reason = reason
        self.time = t
        dev = f" (device byte {raw[0]})" if raw else ""
        super().__init__(
            f"corrupt data on {port}{dev}: {reason}; bytes {hexbytes(raw)}", port=port, device=device
        )


class DeviceTimeout(ZaberError):
    """A device did not answer in time. Names device, port, the request and what was received."""

    def __init__(
        self,
        *,
        port: str,
        device: int,
        waiting_for: str,
        timeout_s: float,
        last_reply: ZaberMessage | None,
        last_bytes: bytes | None,
        frame_errors: Sequence[ZaberFrameError] = (),
        now: float | None = None,
    ):
        now = time.monotonic() if now is None else now
        self.waiting_for = waiting_for
        self.timeout_s = timeout_s
        self.last_reply = last_reply
        self.last_bytes = last_bytes
        self.frame_errors = tuple(frame_errors)
        if last_reply is not None:
            last = f"last reply from device {device}: {last_reply.describe()} {now - last_reply.time:.2f} s ago"
        else:
            last = f"no reply from device {device} yet"
        msg = (
            f"Zaber device {device} on {port} did not answer {waiting_for} within {timeout_s:.3g} s; "
            f"{last}; last bytes on port: {hexbytes(last_bytes)}"
        )
        if self.frame_errors:
            msg += "; corrupt data meanwhile: " + " | ".join(
                f"{e.reason}: {hexbytes(e.raw)}" for e in self.frame_errors[-3:]
            )
        super().__init__(msg, port=port, device=device)


class CorruptReply(DeviceTimeout):
    """No valid reply arrived, but corrupt bytes did (see `frame_errors`)."""


class StageStalled(ZaberError):
    """A move ended away from its target, or the device reported status 13 (stalled)."""


class MoveInterrupted(ZaberError):
    """A move request was superseded by another motion command (no reply will come)."""


class RequestAbandoned(ZaberError):
    """A request to a device that had stopped answering, given up when its faults were cleared."""


# --------------------------------------------------------------------------------------
# Units and device-mode bits
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ZaberUnits:
    """Unit conversions (DEVICES.md); defaults are the T-LSR300A's."""

    microstep_m: float = 0.09921875e-6
    speed_data_microsteps_per_s: float = 9.375  # speed data x this = microsteps/s
    accel_data_microsteps_per_s2: float = 11250.0  # acceleration data x this = microsteps/s^2

    def position_to_data(self, position_m: float) -> int:
        return int(round(position_m / self.microstep_m))

    def data_to_position(self, data: int) -> float:
        return data * self.microstep_m

    def speed_to_data(self, speed_m_s: float) -> int:
        return int(round(speed_m_s / (self.speed_data_microsteps_per_s * self.microstep_m)))

    def data_to_speed(self, data: int) -> float:
        return data * self.speed_data_microsteps_per_s * self.microstep_m

    def accel_to_data(self, accel_m_s2: float) -> int:
        return int(round(accel_m_s2 / (self.accel_data_microsteps_per_s2 * self.microstep_m)))

    def data_to_accel(self, data: int) -> float:
        return data * self.accel_data_microsteps_per_s2 * self.microstep_m


@dataclass(frozen=True)
class ZaberModeBits:
    """Device-mode (40) bits used here. *Unconfirmed* T-series values, configurable."""

    move_tracking: int = 1 << 4
    message_ids: int = 1 << 6
    home_status: int = 1 << 7


# --------------------------------------------------------------------------------------
# Framer
# --------------------------------------------------------------------------------------


class ReplyValidator:
    """Context-free plausibility of a reply; returns None or the reason it is implausible.

    Devices must be in `devices`; commands in REPLY_COMMANDS (plus `extra_commands`);
    positions in [-margin, max_position + margin] microsteps; status codes known; other
    values of known magnitude (settings, ids, error codes) below 2^24 / 2^16. Echo data
    cannot be range-checked: echoes are rejected unless `allow_echo` (the driver accepts
    an echo only when it equals an outstanding Echo's data).
    """

    def __init__(
        self,
        devices: Iterable[int] = range(1, 255),
        max_position_data: int = 3023622,
        margin_data: int = 10079,
        extra_commands: Iterable[int] = (),
        allow_echo: bool = False,
    ):
        self.devices = frozenset(devices)
        self.max_position_data = max_position_data
        self.margin_data = margin_data
        self.commands = REPLY_COMMANDS | frozenset(extra_commands)
        if not allow_echo:
            self.commands = self.commands - {int(ZaberCommand.ECHO_DATA)}

    def __call__(self, msg: ZaberMessage) -> str | None:
        if msg.device not in self.devices:
            return f"device number {msg.device} is not in the chain {sorted(self.devices)}"
        if msg.command not in self.commands:
            return f"command {msg.command} is not an expected reply command"
        return data_problem(msg.command, msg.data, self.max_position_data, self.margin_data)


_STATUS_CODES = frozenset(int(s) for s in ZaberStatus)


def data_problem(command: int, data: int, max_position_data: int, margin_data: int) -> str | None:
    """Reason why `data` is implausible for a reply with `command`, or None."""
    if command in POSITION_REPLY_COMMANDS:
        if not -margin_data <= data <= max_position_data + margin_data:
            return f"position {data} microsteps is outside travel [0, {max_position_data}]"
    elif command == ZaberCommand.RETURN_STATUS:
        if data not in _STATUS_CODES:
            return f"unknown status code {data}"
    elif command == ZaberCommand.RENUMBER:
        if not 1 <= data <= 254:
            return f"renumber reply {data} not in 1..254"
    elif command == ZaberCommand.ERROR:
        if not 0 <= data < (1 << 16):
            return f"error code {data} out of range"
    elif command in (ZaberCommand.SET_DEVICE_MODE, ZaberCommand.SET_TARGET_SPEED, ZaberCommand.SET_ACCELERATION):
        if not 0 <= data < (1 << 16):
            return f"setting value {data} out of range"
    elif command == ZaberCommand.MOVE_AT_CONSTANT_SPEED:
        if not -(1 << 16) < data < (1 << 16):
            return f"speed {data} out of range"
    elif command == ZaberCommand.ECHO_DATA:
        return None  # any value; the driver checks it against the request
    elif not 0 <= data < (1 << 24):
        return f"value {data} out of range"
    return None


@dataclass(frozen=True)
class FrameFault:
    """Bytes the framer rejected and why."""

    raw: bytes
    reason: str
    time: float


class ZaberFramer:
    """Split a byte stream into 6-byte replies; handles frames split across reads.

    `feed(data, now)` returns decoded `ZaberMessage`s and `FrameFault`s in stream order.
    After an invalid window it discards bytes until the line has been idle for `gap_s`
    (then reports them); an incomplete frame followed by silence is reported too. Call
    `poll(now)` when a read returned nothing so idle gaps are noticed.
    """

    def __init__(
        self,
        validate: Callable[[ZaberMessage], str | None] | None = None,
        message_ids: bool | Callable[[int], bool] = False,
        gap_s: float = 0.03,
    ):
        self.validate = validate if validate is not None else ReplyValidator()
        self.message_ids = message_ids
        self.gap_s = gap_s
        self._buf = bytearray()
        self._discarding = False
        self._last_time = -math.inf
        self.bytes_in = 0
        self.frames_out = 0
        self.bytes_rejected = 0

    @property
    def discarding(self) -> bool:
        """True after an invalid window until the line has been idle for `gap_s` (resync)."""
        return self._discarding

    def _ids(self, device: int) -> bool:
        m = self.message_ids
        return m(device) if callable(m) else bool(m)

    def _flush_idle(self, now: float, out: list) -> None:
        if self._buf and now - self._last_time > self.gap_s:
            if self._discarding:
                reason = "bytes discarded until the line went idle (after a corrupt frame)"
            else:
                reason = f"incomplete frame ({len(self._buf)} of 6 bytes) followed by silence"
            out.append(FrameFault(bytes(self._buf), reason, self._last_time))
            self.bytes_rejected += len(self._buf)
            self._buf.clear()
        if now - self._last_time > self.gap_s:
            self._discarding = False

    def poll(self, now: float) -> list:
        out: list = []
        self._flush_idle(now, out)
        return out

    def feed(self, data: bytes | bytearray, now: float) -> list:
        out: list = []
        self._flush_idle(now, out)
        if not data:
            return out
        self.bytes_in += len(data)
        self._last_time = now
        buf = self._buf
        buf += data
        if self._discarding:
            return out
        pos = 0
        n = len(buf)
        while n - pos >= MESSAGE_LENGTH:
            raw = bytes(buf[pos : pos + MESSAGE_LENGTH])
            msg = decode_message(raw, self._ids(raw[0]), now)
            reason = self.validate(msg)
            if reason is not None:
                out.append(FrameFault(raw, reason, now))
                self.bytes_rejected += MESSAGE_LENGTH
                pos += MESSAGE_LENGTH
                self._discarding = True
                break
            out.append(msg)
            self.frames_out += 1
            pos += MESSAGE_LENGTH
        del buf[:pos]
        return out
