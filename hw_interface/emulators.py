"""Device emulators speaking the real wire protocols, reachable as pyserial ports.

* `ZaberEmulator`: a chain of Zaber Binary devices (default 3) on one port; trapezoidal
  motion at the set speed/acceleration in emulated time (`time_scale` emulated seconds
  per real second), replies as the device does (motion replies on completion, Return
  Status, Return Current Position, Echo, Return Setting, Renumber, errors 20/21/22/42/43/53/
  64, optional move tracking and message-ID mode), travel 300 mm.
* `OptoNcdtEmulator`: optoNCDT 1302 two-byte values paced at 750 Hz, one port per sensor.
* `ProbeLineEmulator`: the TP8 interface relay between a source line (RTS/DTR) and a
  status line (CTS/DSR/CD/RI). Linux pseudo-terminals have no modem lines, so this
  emulator is an RFC 2217 server on 127.0.0.1 (pyserial's own `serial.rfc2217.PortManager`
  over TCP): the client opens `rfc2217://127.0.0.1:PORT` with unmodified pyserial, sets
  RTS/DTR with the standard SET-CONTROL messages and reads CTS/DSR/CD/RI from the
  server's NOTIFY-MODEMSTATE messages. `probe_line.ProbeLine` needs no emulator-specific
  code; the same URL scheme serves a real networked serial server.

Transports: `"pty"` (a pseudo-terminal; the url is the slave path `/dev/pts/N`) or
`"tcp"` (a server on 127.0.0.1; the url is `socket://127.0.0.1:PORT`; one client at a
time, a new connection replaces the old). Output with no reader, or beyond the kernel
buffer, is dropped as on a serial line.

Each emulator takes a pluggable backend (`StageBackend`, `LaserBackend`, `ProbeBackend`
protocols below) with an ideal default, so a simulated machine can stand behind them.

Fault injection: a spec string or mapping, parsed by `parse_faults`, e.g.
    "zaber:drop=0.01,delay_ms=30;zaber2:mute_at=1.5;laser1:no_target;probe:spurious_at=2.0"
Targets: `zaber` (every device), `zaberK` (K-th device in the chain, 1-based, whatever
its number), `laser` (every sensor), `laserK`, `probe`. Keys (bare key = flag):
  drop=P        each outgoing byte lost with probability P          (zaber, laser)
  corrupt=P     each outgoing byte XOR-ed with a random non-zero mask (zaber, laser)
  delay_ms=D    outgoing data (or the probe line) delayed by D ms    (all)
  mute | mute_at=T          stop answering / streaming (at T s)      (zaber, laser)
  error=CODE    reply Error(CODE) to every command                   (zaber)
  stall | stall_after_mm=X  moves stall (stop, status 13) after X mm (0.5) (zaber)
  no_target | no_target_at=T  report error value `error_code`        (laser)
  error_code=N  code used by no_target (16370 "no object")           (laser)
  spurious_at=T, spurious_ms=D  trigger unexpectedly for D ms (20)   (probe)
  stuck         line stuck triggered                                  (probe)
  disconnected  line never triggers                                   (probe)
  bounce_ms=D   contact bounce for D ms after each change            (probe)
  seed=N        random seed for drop/corrupt/bounce
`_at` times count real seconds from when the spec is applied (`start()` for the
constructor's spec, `inject()` for a live one). Faults apply to device-to-host data.

All loops are bounded (select timeouts, stop events); servers bind 127.0.0.1 only;
`stop()` (or the context manager) ends the threads and closes the ports.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import select
import socket
import statistics
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol, Sequence

import numpy as np

from hw_interface.optoncdt import LaserConversion, OptoNcdtDecoder, encode_values
from hw_interface.zaber_binary import (
    MESSAGE_LENGTH,
    ZaberCommand,
    ZaberModeBits,
    ZaberStatus,
    ZaberUnits,
    decode_message,
    encode_message,
)

# --------------------------------------------------------------------------------------
# Fault specification
# --------------------------------------------------------------------------------------


@dataclass
class Faults:
    """Faults for one target; None = not set (see the module docstring for meanings)."""

    drop: float | None = None
    corrupt: float | None = None
    delay_ms: float | None = None
    mute_at: float | None = None
    error: int | None = None
    stall_after_mm: float | None = None
    no_target_at: float | None = None
    error_code: int | None = None
    spurious_at: float | None = None
    spurious_ms: float | None = None
    stuck: bool | None = None
    disconnected: bool | None = None
    bounce_ms: float | None = None
    seed: int | None = None

    def merged(self, other: "Faults | None") -> "Faults":
        """Fields of `other` that are set override these."""
        if other is None:
            return dataclasses.replace(self)
        kw = {f.name: getattr(other, f.name) if getattr(other, f.name) is not None else getattr(self, f.name)
              for f in dataclasses.fields(self)}
        return Faults(**kw)

    def is_empty(self) -> bool:
        return all(getattr(self, f.name) is None for f in dataclasses.fields(self))


_FLAGS = {"mute": ("mute_at", 0.0), "no_target": ("no_target_at", 0.0), "stall": ("stall_after_mm", 0.5),
          "stuck": ("stuck", True), "disconnected": ("disconnected", True)}
_KEYS = {
    "zaber": {"drop", "corrupt", "delay_ms", "mute", "mute_at", "error", "stall", "stall_after_mm", "seed"},
    "laser": {"drop", "corrupt", "delay_ms", "mute", "mute_at", "no_target", "no_target_at", "error_code", "seed"},
    "probe": {"spurious_at", "spurious_ms", "stuck", "disconnected", "bounce_ms", "delay_ms", "seed"},
}
_INT_KEYS = {"error", "error_code", "seed"}


def _target_kind(target: str) -> str:
    for kind in ("zaber", "laser", "probe"):
        if target == kind or (kind != "probe" and target.startswith(kind) and target[len(kind):].isdigit()
                              and int(target[len(kind):]) >= 1):
            return kind
    raise ValueError(f"unknown fault target {target!r} (use zaber, zaberK, laser, laserK or probe)")


def parse_faults(spec: str | Mapping[str, Faults | Mapping[str, object]] | None) -> dict[str, Faults]:
    """Parse "target:key=value,key;target2:..." (or a mapping) into {target: Faults}."""
    if spec is None:
        return {}
    if isinstance(spec, Mapping):
        out = {}
        for target, f in spec.items():
            _target_kind(target)
            out[target] = f if isinstance(f, Faults) else parse_faults(
                f"{target}:" + ",".join(f"{k}={v}" for k, v in f.items()))[target]
        return out
    out: dict[str, Faults] = {}
    for part in (p.strip() for p in spec.split(";")):
        if not part:
            continue
        if ":" not in part:
            raise ValueError(f"fault spec part {part!r} needs 'target:key=value'")
        target, body = (s.strip() for s in part.split(":", 1))
        kind = _target_kind(target)
        f = out.get(target, Faults())
        for item in (i.strip() for i in body.split(",")):
            if not item:
                continue
            key, _, value = item.partition("=")
            key = key.strip()
            if key not in _KEYS[kind]:
                raise ValueError(f"fault key {key!r} not valid for {target} (valid: {sorted(_KEYS[kind])})")
            if not value:
                if key not in _FLAGS:
                    raise ValueError(f"fault key {key!r} for {target} needs a value")
                name, v = _FLAGS[key]
            elif key in ("stuck", "disconnected"):
                name = key
                if value.strip().lower() not in ("1", "0", "true", "false", "yes", "no"):
                    raise ValueError(f"fault {target}:{key} has a bad value {value!r} (use true/false)")
                v = value.strip().lower() in ("1", "true", "yes")
            else:
                name = _FLAGS[key][0] if key in _FLAGS else key
                try:
                    v = int(value) if name in _INT_KEYS else float(value)
                except ValueError:
                    raise ValueError(f"fault {target}:{key} has a bad value {value!r}") from None
            setattr(f, name, v)
        out[target] = f
    return out


def format_faults(faults: Mapping[str, Faults]) -> str:
    """Inverse of parse_faults (canonical key names)."""
    parts = []
    for target, f in faults.items():
        items = [k if v is True else f"{k}={v}" for k, v in dataclasses.asdict(f).items()
                 if v is not None and v is not False]
        if items:
            parts.append(f"{target}:" + ",".join(items))
    return ";".join(parts)


class _ActiveFaults:
    """Resolved faults for one emitter, with the time they were applied and an RNG."""

    def __init__(self, faults: Faults, t_applied: float):
        self.f = faults
        self.t0 = t_applied
        self.rng = random.Random(faults.seed)
        self.np_rng = np.random.default_rng(faults.seed)

    def since(self, now: float) -> float:
        return now - self.t0

    def active_at(self, at: float | None, now: float) -> bool:
        return at is not None and now - self.t0 >= at

    def mangle(self, data: bytes) -> bytes:
        """Apply drop/corrupt to outgoing bytes (vectorised)."""
        f = self.f
        if not data or (not f.drop and not f.corrupt):
            return data
        a = np.frombuffer(data, dtype=np.uint8).copy()
        if f.corrupt:
            hit = self.np_rng.random(a.size) < f.corrupt
            masks = self.np_rng.integers(1, 256, size=a.size, dtype=np.uint8)
            a = np.where(hit, a ^ masks, a).astype(np.uint8)
        if f.drop:
            a = a[self.np_rng.random(a.size) >= f.drop]
        return a.tobytes()


# --------------------------------------------------------------------------------------
# Transports
# --------------------------------------------------------------------------------------


class _Endpoint:
    url: str

    def read(self, timeout: float) -> bytes: ...
    def write(self, data: bytes) -> None: ...
    def close(self) -> None: ...


class PtyEndpoint(_Endpoint):
    """A pseudo-terminal; clients open `url` (the slave path) with pyserial."""

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.url = os.ttyname(self._slave)
        self.dropped = 0

    def read(self, timeout: float) -> bytes:
        try:
            r, _, _ = select.select([self._master], [], [], max(0.0, timeout))
            if r:
                return os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:  # EIO when no client; keep the loop bounded
            time.sleep(min(timeout, 0.01))
        return b""

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self._master, data)
            self.dropped += len(data) - n
        except (BlockingIOError, OSError):
            self.dropped += len(data)

    def close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpEndpoint(_Endpoint):
    """A loopback TCP server; clients open `socket://127.0.0.1:PORT`."""

    def __init__(self, port: int = 0) -> None:
        self._server = socket.create_server(("127.0.0.1", port))
        self._server.setblocking(False)
        self.port = self._server.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self._client: socket.socket | None = None
        self.dropped = 0

    def _accept(self) -> None:
        try:
            conn, _ = self._server.accept()
        except (BlockingIOError, OSError):
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        if self._client is not None:
            self._client.close()
        self._client = conn

    def read(self, timeout: float) -> bytes:
        socks = [self._server] + ([self._client] if self._client is not None else [])
        try:
            r, _, _ = select.select(socks, [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return b""
        if self._server in r:
            self._accept()
        c = self._client
        if c is not None and c in r:
            try:
                data = c.recv(4096)
            except (BlockingIOError, InterruptedError):
                return b""
            except OSError:
                data = b""
            if not data:
                c.close()
                self._client = None
            return data
        return b""

    def write(self, data: bytes) -> None:
        c = self._client
        if c is None:
            self.dropped += len(data)
            return
        try:
            n = c.send(data)
            self.dropped += len(data) - n
        except BlockingIOError:
            self.dropped += len(data)
        except OSError:
            c.close()
            self._client = None
            self.dropped += len(data)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        self._server.close()


def make_endpoint(transport: str) -> _Endpoint:
    if transport == "pty":
        return PtyEndpoint()
    if transport == "tcp":
        return TcpEndpoint()
    raise ValueError(f"transport must be 'pty' or 'tcp', got {transport!r}")


class _Outbox:
    """Scheduled output: messages leave at max(due, line free), paced at `baud` (None = no pacing)."""

    def __init__(self, endpoint: _Endpoint, baud: float | None):
        self.endpoint = endpoint
        self.byte_time = 10.0 / baud if baud else 0.0  # 8N1: 10 bits per byte
        self._queue: list[tuple[float, int, bytes]] = []
        self._line_free = 0.0
        self._seq = 0

    def push(self, data: bytes, now: float, delay_s: float = 0.0) -> None:
        if not data:
            return
        start = max(now + delay_s, self._line_free if self.byte_time else 0.0)
        self._line_free = start + len(data) * self.byte_time
        self._seq += 1
        self._queue.append((self._line_free, self._seq, data))  # complete when its last byte is out

    def flush(self, now: float) -> None:
        if not self._queue:
            return
        self._queue.sort()
        out = bytearray()
        while self._queue and self._queue[0][0] <= now:
            out += self._queue.pop(0)[2]
        if out:
            self.endpoint.write(bytes(out))

    def next_due(self) -> float:
        return min(q[0] for q in self._queue) if self._queue else math.inf

    def clear(self) -> None:
        self._queue.clear()


class EmulatedClock:
    """Emulated time (s): `time_scale` emulated seconds per real second, from 0 at creation."""

    def __init__(self, time_scale: float = 1.0):
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.time_scale


class _Worker:
    """Background thread helper with bounded start/stop."""

    name = "emulator"

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self._stop_event = threading.Event()
        self._lock = threading.RLock()

    def start(self):
        if self._thread is None:
            self._stop_event.clear()
            self._on_start()
            self._thread = threading.Thread(target=self._loop_guard, name=self.name, daemon=True)
            self._thread.start()
        return self

    def _loop_guard(self) -> None:
        try:
            self._loop()
        finally:
            self._stop_event.set()

    def stop(self) -> None:
        self._stop_event.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._thread = None
        self._close_endpoints()

    close = stop

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _on_start(self) -> None: ...
    def _loop(self) -> None: ...
    def _close_endpoints(self) -> None: ...


class _ChannelFaults:
    """Faults of an emulator with numbered channels: target '<kind>' applies to every
    channel, '<kind>N' to channel N (1-based); merged, '_at' times count from when applied."""

    fault_kind = ""  # "zaber" | "laser"
    fault_label = ""  # for messages

    def _n_fault_channels(self) -> int:
        raise NotImplementedError

    def _apply(self, spec: dict[str, Faults], now: float, replace: bool = False) -> None:
        kind = self.fault_kind
        with self._lock:
            if replace:
                self._spec = dict(spec)
                self._t_applied = {k: now for k in spec}
            else:
                for k, f in spec.items():
                    self._spec[k] = self._spec.get(k, Faults()).merged(f)
                    self._t_applied[k] = now
            active = []
            for ch in range(self._n_fault_channels()):
                k = f"{kind}{ch + 1}"
                f = self._spec.get(kind, Faults()).merged(self._spec.get(k))
                t0 = self._t_applied.get(k, self._t_applied.get(kind, now))
                active.append(_ActiveFaults(f, t0))
            self._active = active

    def inject(self, spec: str | Mapping) -> None:
        """Add faults while running (merged over the current ones; `_at` counts from now)."""
        parsed = parse_faults(spec)
        for k in parsed:
            if _target_kind(k) != self.fault_kind:
                raise ValueError(f"{k} is not a {self.fault_label} fault target")
        self._apply(parsed, time.monotonic())

    def clear_faults(self) -> None:
        self._apply({}, time.monotonic(), replace=True)


# --------------------------------------------------------------------------------------
# Zaber
# --------------------------------------------------------------------------------------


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


class ZaberEmulator(_ChannelFaults, _Worker):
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
        ids = list(device_ids) if device_ids is not None else [0] * n_devices  # placeholder ids
        self._defaults = (units.speed_to_data(speed_m_s), units.accel_to_data(accel_m_s2), initial_mode)
        self.stages = [_EmuStage(i, numbers[i], ids[i], initial_mode, self._defaults[0], self._defaults[1])
                       for i in range(n_devices)]
        self.endpoint = make_endpoint(transport)
        self.url = self.endpoint.url
        self._outbox = _Outbox(self.endpoint, baudrate)
        self._spec = parse_faults(faults)
        self._t_applied: dict[str, float] = {}
        self._active: list[_ActiveFaults] = []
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
                self._step(now)
                self._outbox.flush(time.monotonic())

    def _receive(self, data: bytes, now: float) -> None:
        if now < self._renumber_until:
            return  # renumbering: input is ignored (the manual says send nothing)
        if self._rx and now - self._rx_time > self._inter_byte:
            self._rx.clear()  # the device drops a partial message after ~10 ms
        self._rx += data
        self._rx_time = now
        while len(self._rx) >= MESSAGE_LENGTH:
            raw = bytes(self._rx[:MESSAGE_LENGTH])
            del self._rx[:MESSAGE_LENGTH]
            self.received.append(raw)
            # A pty or socket delivers at once; a 9600-baud line takes 6 byte times per message.
            self._rx_line_free = max(now, self._rx_line_free) + MESSAGE_LENGTH * self._outbox.byte_time
            self._inbox.append((self._rx_line_free, raw))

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
        return self.units.position_to_data(self.backend.position(s.axis))

    def _status(self, s: _EmuStage) -> int:
        if s.pending is not None:
            return {ZaberCommand.HOME: ZaberStatus.HOMING, ZaberCommand.MOVE_ABSOLUTE: ZaberStatus.MOVING_ABSOLUTE,
                    ZaberCommand.MOVE_RELATIVE: ZaberStatus.MOVING_RELATIVE,
                    ZaberCommand.MOVE_AT_CONSTANT_SPEED: ZaberStatus.MOVING_CONSTANT_SPEED,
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
        elif cmd == C.HOME:
            self._start_motion(s, C.HOME, mid, 0.0)
        elif cmd == C.RENUMBER:
            new = s.axis + 1 if (dev == 0 and data == 0) else data
            if not 1 <= new <= 254:
                self._reply(s, C.ERROR, 2, mid, now)
                return
            s.number = new
            self._renumber_until = now + self._renumber_delay
            self._renumber_replies.append((now + self._renumber_delay + 0.002 * s.axis, s.axis, mid))
        elif cmd in (C.MOVE_ABSOLUTE, C.MOVE_RELATIVE):
            target = data if cmd == C.MOVE_ABSOLUTE else self._pos_data(s) + data
            if not 0 <= target <= self.max_position_data:
                self._reply(s, C.ERROR, 20 if cmd == C.MOVE_ABSOLUTE else 21, mid, now)
                return
            self._start_motion(s, cmd, mid, u.data_to_position(target))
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
        elif cmd == C.RETURN_DEVICE_ID:
            self._reply(s, cmd, s.device_id, mid, now)
        elif cmd == C.RETURN_SETTING:
            settings = {40: s.mode, 42: s.speed_data, 43: s.accel_data, 37: 64, 44: self.max_position_data, 48: 0}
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


def _early_end_reply(cmd: int) -> int:
    """Reply command when a motion ends early: constant-speed moves report Limit Active."""
    return ZaberCommand.LIMIT_ACTIVE if cmd == ZaberCommand.MOVE_AT_CONSTANT_SPEED else cmd


# --------------------------------------------------------------------------------------
# optoNCDT 1302
# --------------------------------------------------------------------------------------


class LaserBackend(Protocol):
    def distance(self, channel: int) -> float | int:
        """Distance from the start of the measuring range (m), or an int error code >= 16370."""
        ...


class IdealLaserBackend:
    """Fixed distances per channel (m from the start of range), settable; default mid-range."""

    def __init__(self, distances_m: Sequence[float | int] = (0.05, 0.05, 0.05)):
        self._lock = threading.Lock()
        self._d = list(distances_m)

    def set_distance(self, channel: int, value: float | int) -> None:
        with self._lock:
            self._d[channel] = value

    def distance(self, channel: int) -> float | int:
        with self._lock:
            return self._d[channel]


class OptoNcdtEmulator(_ChannelFaults, _Worker):
    """optoNCDT 1302 sensors streaming paced two-byte values, one port per channel (`urls`)."""

    name = "OptoNcdtEmulator"
    fault_kind, fault_label = "laser", "laser"

    def __init__(self, backend: LaserBackend | None = None, *, channels: int = 3, transport: str = "pty",
                 rate_hz: float = 750.0, conversion: LaserConversion = LaserConversion(),
                 faults: str | Mapping | None = None, chunk_period_s: float = 0.004, max_burst_s: float = 0.1):
        super().__init__()
        self.backend: LaserBackend = backend if backend is not None else IdealLaserBackend(
            [conversion.measuring_range_m / 2] * channels)
        self.channels = channels
        self.rate_hz = rate_hz
        self.conversion = conversion
        self.chunk_period_s = chunk_period_s
        self.max_burst = max(1, int(rate_hz * max_burst_s))
        self.endpoints = [make_endpoint(transport) for _ in range(channels)]
        self.urls = [e.url for e in self.endpoints]
        self._outboxes = [_Outbox(e, None) for e in self.endpoints]
        self._spec = parse_faults(faults)
        self._t_applied: dict[str, float] = {}
        self._active: list[_ActiveFaults] = []
        self.sent = [0] * channels  # samples generated per channel
        self.skipped = [0] * channels  # samples not generated because the thread ran late
        self._t_start = math.nan

    def _on_start(self) -> None:
        self._apply(self._spec, time.monotonic(), replace=True)
        self._t_start = time.monotonic()
        self.sent = [0] * self.channels
        self.skipped = [0] * self.channels

    def _n_fault_channels(self) -> int:
        return self.channels

    def stats(self) -> dict:
        elapsed = time.monotonic() - self._t_start
        return {"elapsed_s": elapsed, "sent": list(self.sent), "skipped": list(self.skipped),
                "rate_hz": [n / elapsed for n in self.sent] if elapsed > 0 else [0.0] * self.channels,
                "dropped_bytes": [getattr(e, "dropped", 0) for e in self.endpoints]}

    def _close_endpoints(self) -> None:
        for e in self.endpoints:
            e.close()

    def _digital(self, ch: int, af: _ActiveFaults, now: float) -> int:
        if af.active_at(af.f.no_target_at, now):
            return int(af.f.error_code if af.f.error_code is not None else 16370)
        v = self.backend.distance(ch)
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            if not 16370 <= int(v) <= 16383:
                raise ValueError(f"laser backend returned int {v}: error codes are 16370..16383, distances are floats")
            return int(v)
        return int(self.conversion.to_digital(float(v)))

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop_event.is_set():
            for e in self.endpoints:
                e.read(0.0)  # accept connections, drain input
            now = time.monotonic()
            with self._lock:
                for ch in range(self.channels):
                    due = int((now - self._t_start) * self.rate_hz) - self.sent[ch] - self.skipped[ch]
                    if due <= 0:
                        continue
                    if due > self.max_burst:
                        self.skipped[ch] += due - self.max_burst
                        due = self.max_burst
                    af = self._active[ch]
                    self.sent[ch] += due
                    if af.active_at(af.f.mute_at, now):
                        continue
                    raw = encode_values(np.full(due, self._digital(ch, af, now)))
                    self._outboxes[ch].push(af.mangle(raw), now, (af.f.delay_ms or 0.0) / 1e3)
                for ob in self._outboxes:
                    ob.flush(now)
            next_t += self.chunk_period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop_event.wait(delay)
            else:
                next_t = time.monotonic()


# --------------------------------------------------------------------------------------
# Probe line (RFC 2217 server)
# --------------------------------------------------------------------------------------


class ProbeBackend(Protocol):
    def triggered(self) -> bool: ...


class IdealProbeBackend:
    """A probe triggered on request; `changed_at` is the time.monotonic() of the last change."""

    def __init__(self, triggered: bool = False):
        self._state = triggered
        self.changed_at = math.nan

    def set_triggered(self, value: bool) -> None:
        if value != self._state:
            self.changed_at = time.monotonic()
        self._state = bool(value)

    def triggered(self) -> bool:
        return self._state


class _ModemLines:
    """The minimum of a pyserial port that `serial.rfc2217.PortManager` drives."""

    def __init__(self) -> None:
        self.baudrate, self.bytesize, self.parity, self.stopbits = 9600, 8, "N", 1
        self.xonxoff = self.rtscts = self.break_condition = False
        self.rts = self.dtr = False
        self.levels = {"cts": False, "dsr": False, "cd": False, "ri": False}

    cts = property(lambda self: self.levels["cts"])
    dsr = property(lambda self: self.levels["dsr"])
    cd = property(lambda self: self.levels["cd"])
    ri = property(lambda self: self.levels["ri"])

    def reset_input_buffer(self) -> None: ...
    def reset_output_buffer(self) -> None: ...


class _LockedConnection:
    def __init__(self, sock: socket.socket):
        self.sock = sock
        self._lock = threading.Lock()

    def write(self, data: bytes) -> None:
        with self._lock:
            try:
                self.sock.sendall(data)
            except OSError:
                pass


class ProbeLineEmulator(_Worker):
    """TP8 interface relay emulated behind an RFC 2217 server; `url` = rfc2217://127.0.0.1:PORT.

    The input line (`input_line`) is high when the source line (`source_line`, set by the
    client) is high and the relay is closed; the relay is closed while triggered
    (`relay_closed_when_triggered=True`, a normally-open output) or while not triggered.
    """

    name = "ProbeLineEmulator"

    def __init__(self, backend: ProbeBackend | None = None, *, input_line: str = "cts", source_line: str = "rts",
                 relay_closed_when_triggered: bool = True, faults: str | Mapping | None = None,
                 poll_period_s: float = 0.0005):
        super().__init__()
        if input_line not in ("cts", "dsr", "cd", "ri") or source_line not in ("rts", "dtr"):
            raise ValueError("input_line in cts/dsr/cd/ri, source_line in rts/dtr")
        self.backend: ProbeBackend = backend if backend is not None else IdealProbeBackend()
        self.input_line, self.source_line = input_line, source_line
        self.relay_closed_when_triggered = relay_closed_when_triggered
        self.poll_period_s = poll_period_s
        self._server = socket.create_server(("127.0.0.1", 0))
        self._server.setblocking(False)
        self.port = self._server.getsockname()[1]
        self.url = f"rfc2217://127.0.0.1:{self.port}"
        self._spec = parse_faults(faults)
        self._active = _ActiveFaults(Faults(), time.monotonic())
        self._history: list[tuple[float, bool]] = []
        self._last_backend = False
        self._last_edge = -math.inf
        self.modem = _ModemLines()
        self.line_changes = 0

    def _on_start(self) -> None:
        self._active = _ActiveFaults(self._spec.get("probe", Faults()), time.monotonic())

    def inject(self, spec: str | Mapping) -> None:
        parsed = parse_faults(spec)
        if set(parsed) - {"probe"}:
            raise ValueError("probe faults use the target 'probe'")
        with self._lock:
            self._spec["probe"] = self._spec.get("probe", Faults()).merged(parsed.get("probe"))
            self._active = _ActiveFaults(self._spec["probe"], time.monotonic())

    def clear_faults(self) -> None:
        with self._lock:
            self._spec = {}
            self._active = _ActiveFaults(Faults(), time.monotonic())

    def _close_endpoints(self) -> None:
        self._server.close()

    def _triggered_now(self, now: float) -> bool:
        f = self._active.f
        trig = bool(self.backend.triggered())
        if trig != self._last_backend:
            self._last_backend = trig
            self._last_edge = now
        if f.stuck:
            trig = True
        if f.spurious_at is not None:
            t = self._active.since(now) - f.spurious_at
            if 0.0 <= t < (f.spurious_ms if f.spurious_ms is not None else 20.0) / 1e3:
                trig = True
        if f.bounce_ms and now - self._last_edge < f.bounce_ms / 1e3:
            trig = self._active.rng.random() < 0.5
        if f.delay_ms:
            self._history.append((now, trig))
            cutoff = now - f.delay_ms / 1e3
            state = self._history[0][1]
            while len(self._history) > 1 and self._history[1][0] <= cutoff:
                self._history.pop(0)
                state = self._history[0][1]
            if self._history[0][0] > cutoff:
                state = False
            trig = state
        return trig

    def _update_lines(self, now: float) -> None:
        trig = self._triggered_now(now)
        closed = trig if self.relay_closed_when_triggered else not trig
        level = bool(getattr(self.modem, self.source_line)) and closed and not self._active.f.disconnected
        if level != self.modem.levels[self.input_line]:
            self.line_changes += 1
        self.modem.levels[self.input_line] = level

    def _loop(self) -> None:
        from serial.rfc2217 import PortManager

        client: socket.socket | None = None
        pm = None
        while not self._stop_event.is_set():
            socks = [self._server] + ([client] if client is not None else [])
            try:
                r, _, _ = select.select(socks, [], [], self.poll_period_s)
            except (OSError, ValueError):
                break
            if self._server in r:
                try:
                    conn, _ = self._server.accept()
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    if client is not None:
                        client.close()
                    client = conn
                    with self._lock:
                        self.modem.rts = self.modem.dtr = False
                        self._update_lines(time.monotonic())
                        pm = PortManager(self.modem, _LockedConnection(client))
                except OSError:
                    pass
            if client is not None and client in r:
                try:
                    data = client.recv(1024)
                except OSError:
                    data = b""
                if not data:
                    client.close()
                    client, pm = None, None
                else:
                    with self._lock:
                        for _ in pm.filter(data):
                            pass  # serial payload is ignored; telnet/RFC 2217 options handled
            with self._lock:
                self._update_lines(time.monotonic())
                if pm is not None:
                    pm.check_modem_lines()
        if client is not None:
            client.close()


# --------------------------------------------------------------------------------------
# Benchmarks
# --------------------------------------------------------------------------------------


def benchmarks(duration_s: float = 1.0) -> dict:
    """Measured figures for `microcmm bench` (takes about 3 x duration_s + 2 s)."""
    from hw_interface.optoncdt import LaserSensor, decode_pairs
    from hw_interface.probe_line import ProbeLine
    from hw_interface.zaber_binary import ZaberChain, ZaberChainConfig, ZaberFramer

    out: dict = {}
    # Decoder throughput (numpy, 1e6 samples in one chunk).
    rng = np.random.default_rng(0)
    vals = rng.integers(0, 16370, 1_000_000)
    stream = np.frombuffer(encode_values(vals), dtype=np.uint8)
    t0 = time.perf_counter()
    decoded, _, _ = decode_pairs(stream)
    dt = time.perf_counter() - t0
    assert np.array_equal(decoded, vals)
    out["optoncdt_decoder_samples_per_s"] = vals.size / dt
    # Chunked decoding as the driver does it (6 bytes = 3 samples per read, worst case).
    dec = OptoNcdtDecoder()
    small = stream[:60000].tobytes()
    t0 = time.perf_counter()
    for i in range(0, len(small), 24):
        dec.feed(small[i:i + 24])
    out["optoncdt_decoder_samples_per_s_12_sample_chunks"] = 30000 / (time.perf_counter() - t0)
    # Zaber framer throughput.
    frames = b"".join(encode_message(1 + i % 3, 60, (i * 7919) % 3_000_000) for i in range(20000))
    fr = ZaberFramer()
    t0 = time.perf_counter()
    for i in range(0, len(frames), 36):
        fr.feed(frames[i:i + 36], 0.0)
    out["zaber_framer_frames_per_s"] = 20000 / (time.perf_counter() - t0)

    # Laser emulator rate, as generated and as received by the driver over a pty.
    with OptoNcdtEmulator(channels=1, transport="pty") as emu:
        with LaserSensor(emu.urls[0]) as sensor:
            sensor.open(2.0)
            c0, t0 = sensor.latest().count, time.monotonic()
            s0 = emu.stats()["sent"][0]
            time.sleep(duration_s)
            c1, t1 = sensor.latest().count, time.monotonic()
            s1 = emu.stats()["sent"][0]
    out["laser_target_rate_hz"] = 750.0
    out["laser_emulator_rate_hz"] = (s1 - s0) / (t1 - t0)
    out["laser_driver_rate_hz"] = (c1 - c0) / (t1 - t0)

    # Zaber round trip over a pty, both directions paced at 9600 baud by the emulator
    # (6 + 6 bytes = 12.5 ms on the wire); the rest is pty, thread and Python overhead.
    with ZaberEmulator(transport="pty") as emu:
        with ZaberChain(emu.url, config=ZaberChainConfig(poll_period_s=None, renumber_min_wait_s=0.1)) as chain:
            chain.open(5.0)
            lat = []
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end and len(lat) < 200:
                t0 = time.perf_counter()
                chain.position(1)
                lat.append(time.perf_counter() - t0)
        out["zaber_round_trip_ms_median"] = 1e3 * statistics.median(lat)
        out["zaber_round_trip_ms_p95"] = 1e3 * sorted(lat)[int(0.95 * (len(lat) - 1))]
        out["zaber_round_trip_wire_ms"] = 1e3 * 12 * 10 / 9600
    with ZaberEmulator(transport="pty", baudrate=None) as emu:
        with ZaberChain(emu.url, config=ZaberChainConfig(renumber_min_wait_s=0.1)) as chain:
            chain.open(5.0)
            time.sleep(0.2)
            emu.inject("zaber2:mute")
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0 and chain.latest().stages[1].fault is None:
                time.sleep(0.002)
            out["zaber_dead_device_detection_s"] = time.monotonic() - t0

    # Probe line: backend change -> debounced edge time in the driver (RFC 2217 over TCP).
    backend = IdealProbeBackend()
    with ProbeLineEmulator(backend) as emu:
        with ProbeLine(emu.url) as probe:
            probe.open(3.0)
            lat = []
            for _ in range(10):
                backend.set_triggered(True)
                snap = probe.wait_for_trigger(1.0)
                if snap is not None:
                    lat.append(snap.trigger_time - backend.changed_at)
                    lat.append(time.monotonic() - backend.changed_at)
                backend.set_triggered(False)
                time.sleep(0.02)
    edge = lat[0::2]
    seen = lat[1::2]
    out["probe_edge_latency_ms_median"] = 1e3 * statistics.median(edge) if edge else math.nan
    out["probe_report_latency_ms_median"] = 1e3 * statistics.median(seen) if seen else math.nan
    return out
