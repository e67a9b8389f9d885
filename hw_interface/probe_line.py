"""Renishaw TP8 trigger read from a serial port's modem status line.

Wiring (DEVICES.md): the probe interface's voltage-free relay connects a source output
line (RTS or DTR, driven high by this driver) to an input status line (CTS, DSR or CD;
RI also accepted). The driver polls the input line in a background thread, debounces it
and keeps the latest state and the time of the last edge.

Any pyserial URL works: a real port (`/dev/ttyUSB0`) or `rfc2217://host:port`, the
standard Telnet COM-port-control protocol that carries the modem lines over TCP (the
probe-line emulator in `emulators.py` is an RFC 2217 server; Linux pseudo-terminals
have no modem lines).

Debounce: the state changes once the raw line has differed from the stable state and
then held the new value for `debounce_s`; the edge time is the first departure from the
old state (so a bouncing contact is timed at its first touch). Departures shorter than
`debounce_s` are ignored as glitches. Times are time.monotonic() (s).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

_INPUT_LINES = ("cts", "dsr", "cd", "ri")
_SOURCE_LINES = ("rts", "dtr")


class ProbeLineError(Exception):
    def __init__(self, message: str, *, port: str = ""):
        super().__init__(message)
        self.port = port


@dataclass
class ProbeLineConfig:
    input_line: str = "cts"  # cts | dsr | cd | ri
    source_line: str = "rts"  # rts | dtr, driven high while open
    triggered_when_high: bool = True  # False for a normally-closed relay output
    poll_period_s: float = 0.001
    debounce_s: float = 0.002

    def __post_init__(self) -> None:
        if self.input_line not in _INPUT_LINES:
            raise ValueError(f"input_line must be one of {_INPUT_LINES}, got {self.input_line!r}")
        if self.source_line not in _SOURCE_LINES:
            raise ValueError(f"source_line must be one of {_SOURCE_LINES}, got {self.source_line!r}")


@dataclass(frozen=True)
class ProbeSnapshot:
    port: str
    triggered: bool  # debounced state
    raw: bool  # last polled (undebounced) state
    edge_time: float  # last debounced edge (either direction), nan if none
    trigger_time: float  # last edge into the triggered state, nan if none
    trigger_count: int  # edges into the triggered state since open
    time: float  # time of the last poll
    polls: int
    fault: ProbeLineError | None


class Debouncer:
    """Pure debounce logic (see module docstring); `update(t, raw)` returns True on an edge."""

    def __init__(self, debounce_s: float, initial: bool = False):
        self.debounce_s = debounce_s
        self.state = initial
        self.edge_time = math.nan
        self._departed_at: float | None = None  # first sample away from `state`
        self._candidate_since: float | None = None  # raw has held `not state` since
        self._back_since: float | None = None  # raw has held `state` since (during a departure)

    def update(self, t: float, raw: bool) -> bool:
        if raw != self.state:
            if self._departed_at is None:
                self._departed_at = t
            if self._candidate_since is None:
                self._candidate_since = t
            self._back_since = None
            if t - self._candidate_since >= self.debounce_s:
                self.state = raw
                self.edge_time = self._departed_at
                self._departed_at = self._candidate_since = None
                return True
        else:
            self._candidate_since = None
            if self._departed_at is not None:
                if self._back_since is None:
                    self._back_since = t
                if t - self._back_since >= self.debounce_s:
                    self._departed_at = self._back_since = None  # a glitch
        return False


class ProbeLine:
    """Touch-trigger input on a serial modem line (no I/O until open)."""

    def __init__(self, url: str, config: ProbeLineConfig | None = None):
        self.url = url
        self.config = config if config is not None else ProbeLineConfig()
        self._lock = threading.Lock()
        self._serial = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._deb = Debouncer(self.config.debounce_s)
        self._raw = False
        self._trigger_time = math.nan
        self._trigger_count = 0
        self._time = math.nan
        self._polls = 0
        self._fault: ProbeLineError | None = None
        self._edge = threading.Condition(self._lock)

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def _read_raw(self, ser) -> bool:
        level = bool(getattr(ser, self.config.input_line))
        return level if self.config.triggered_when_high else not level

    def open(self, timeout: float = 3.0) -> None:
        """Open the port, drive the source line high and wait for a readable input line."""
        import serial

        if self._serial is not None:
            return
        deadline = time.monotonic() + timeout
        try:
            ser = serial.serial_for_url(self.url, do_not_open=True)
            ser.timeout = 0
            setattr(ser, self.config.source_line, True)
            ser.open()
            setattr(ser, self.config.source_line, True)
        except (serial.SerialException, OSError, ValueError) as e:
            raise ProbeLineError(f"cannot open probe port {self.url}: {e}", port=self.url) from e
        last_err: Exception | None = None
        while True:  # bounded by the deadline
            try:
                raw = self._read_raw(ser)
                break
            except (serial.SerialException, OSError) as e:  # e.g. RFC 2217: no modem state yet
                last_err = e
                if time.monotonic() > deadline:
                    ser.close()
                    raise ProbeLineError(f"probe line {self.config.input_line} on {self.url} unreadable "
                                         f"within {timeout:.3g} s: {last_err}", port=self.url) from e
                time.sleep(0.01)
        self._serial = ser
        now = time.monotonic()
        with self._lock:
            self._deb = Debouncer(self.config.debounce_s, initial=raw)
            self._raw = raw
            self._time = now
            self._trigger_count = 0
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"ProbeLine[{self.url}]", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._thread = None
        ser, self._serial = self._serial, None
        if ser is not None:
            if self._fault is None:
                try:
                    setattr(ser, self.config.source_line, False)
                except Exception:
                    pass
            try:
                ser.close()
            except Exception:
                pass

    def __enter__(self) -> "ProbeLine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def clear_faults(self) -> None:
        with self._lock:
            self._fault = None

    def _run(self) -> None:
        ser = self._serial
        period = self.config.poll_period_s
        next_t = time.monotonic()
        next_drain = next_t
        while not self._stop.is_set():
            try:
                raw = self._read_raw(ser)
                if next_t >= next_drain:  # data on this port is ignored; reading it detects a lost port
                    next_drain = next_t + 0.05
                    n = ser.in_waiting
                    if n:
                        ser.read(n)
            except Exception as e:
                with self._lock:
                    self._fault = ProbeLineError(f"probe line {self.config.input_line} on {self.url} "
                                                 f"failed: {e}", port=self.url)
                break
            now = time.monotonic()
            with self._lock:
                self._raw = raw
                self._time = now
                self._polls += 1
                if self._deb.update(now, raw):
                    if self._deb.state:
                        self._trigger_count += 1
                        self._trigger_time = self._deb.edge_time
                    self._edge.notify_all()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()

    def latest(self) -> ProbeSnapshot:
        with self._lock:
            return ProbeSnapshot(self.url, self._deb.state, self._raw, self._deb.edge_time,
                                 self._trigger_time, self._trigger_count, self._time, self._polls, self._fault)

    def wait_for_trigger(self, timeout: float) -> ProbeSnapshot | None:
        """Block until the next edge into the triggered state (None on timeout)."""
        deadline = time.monotonic() + timeout
        with self._lock:
            start = self._trigger_count
            while self._trigger_count == start:
                left = deadline - time.monotonic()
                if left <= 0 or self._serial is None:
                    return None
                self._edge.wait(left)
        return self.latest()
