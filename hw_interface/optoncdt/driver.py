"""`LaserSensor` / `LaserArray`: the driver of optoNCDT 1302 sensors, one serial port each.

Codec and conversion: `hw_interface.optoncdt.protocol`.

Construct (no I/O), `open(timeout)`, `latest()`, `close()`. A background thread reads
the port and keeps the latest sample, its receipt time (time.monotonic()) and a sample
counter; a stream without bytes for more than `stale_after_s` is flagged stale.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from hw_interface.optoncdt.protocol import ERROR_THRESHOLD, LaserConversion, OptoNcdtDecoder, error_name
from hw_interface.serial_device import SerialDevice


class LaserError(Exception):
    def __init__(self, message: str, *, port: str = "", channel: int | None = None):
        super().__init__(message)
        self.port = port
        self.channel = channel


class StaleStream(LaserError):
    """No bytes from the sensor for longer than `stale_after_s`."""


class LaserStreamError(LaserError):
    """Bytes were discarded while resynchronising (lost or corrupt bytes), or the port failed."""


@dataclass
class LaserConfig:
    conversion: LaserConversion = field(default_factory=LaserConversion)
    baudrate: int = 115200  # *unconfirmed* for the 1302 (1402 protocol default), 8N1
    stale_after_s: float = 0.5
    read_timeout_s: float = 0.02
    history: int = 1500  # samples kept for recent() (2 s at 750 Hz)


@dataclass(frozen=True)
class LaserSample:
    """Latest value of one sensor. `time` is time.monotonic() when it was read (s)."""

    channel: int
    port: str
    distance_m: float  # from the start of the measuring range; nan if no valid value
    digital: int  # raw 14-bit value, -1 before the first sample
    error_code: int | None  # >= 16370 when the sensor reports no valid measurement
    error_name: str | None
    time: float
    count: int  # values decoded since open (errors included)
    error_count: int  # of which error codes
    discarded_bytes: int  # bytes dropped while resynchronising since open
    age_s: float  # seconds since the last byte arrived (since open if none yet)
    stale: bool
    fault: LaserError | None  # StaleStream while stale, else the last stream problem (sticky)

    @property
    def valid(self) -> bool:
        return self.error_code is None and self.digital >= 0 and not self.stale


class LaserSensor(SerialDevice):
    """One optoNCDT 1302 on one serial port (pyserial URL)."""

    kind = "laser"
    read_limit = 8192

    def __init__(self, url: str, config: LaserConfig | None = None, channel: int = 0):
        super().__init__(url)
        self.config = config if config is not None else LaserConfig()
        self.channel = channel
        self._decoder = OptoNcdtDecoder()
        self._digital = -1
        self._time = math.nan
        self._count = 0
        self._errors = 0
        self._last_byte_time = math.nan
        self._open_time = math.nan
        self._last_pass = math.nan  # monotonic time of the reader thread's last read (with or without bytes)
        self._last_bytes = b""
        self._hist_v = collections.deque(maxlen=self.config.history)
        self._hist_t = collections.deque(maxlen=self.config.history)
        self._first = threading.Event()

    def _error(self, message: str) -> LaserStreamError:
        return LaserStreamError(message, port=self.url, channel=self.channel)

    def open(self, timeout: float = 2.0) -> None:
        """Open the port, start the reader and wait for the first value (StaleStream if none)."""
        if self._serial is not None:
            return
        ser = self._open_port(baudrate=self.config.baudrate, bytesize=8, parity="N", stopbits=1,  # 8N1
                              timeout=self.config.read_timeout_s)
        self._decoder.reset()
        self._open_time = time.monotonic()
        self._first.clear()
        self._start_reader(ser)
        if not self._first.wait(timeout):
            last = self._last_bytes
            self.close()
            raise StaleStream(
                f"laser channel {self.channel} on {self.url}: no value within {timeout:.3g} s after open; "
                f"last bytes: {last.hex(' ') if last else 'nothing'}", port=self.url, channel=self.channel)

    def _read_failed(self, exc: Exception) -> None:
        with self._lock:
            self._fault = self._error(f"laser channel {self.channel}: read from {self.url} failed: {exc}")

    def _handle(self, data: bytes, now: float) -> None:
        self._last_pass = now
        if not data:
            return
        chunk = self._decoder.feed(data)
        with self._lock:
            self._last_byte_time = now
            self._last_bytes = bytes(data[-8:])
            if chunk.discarded:
                self._fault = self._error(
                    f"laser channel {self.channel} on {self.url}: discarded {chunk.discarded} byte(s) "
                    f"({chunk.discarded_bytes.hex(' ')}) while resynchronising (lost or corrupt bytes)")
            v = chunk.values
            if v.size:
                self._digital = int(v[-1])
                self._time = now
                self._count += int(v.size)
                self._errors += int(np.count_nonzero(v >= ERROR_THRESHOLD))
                self._hist_v.extend(v.tolist())
                self._hist_t.extend([now] * int(v.size))
        if v.size:
            self._first.set()

    def latest(self) -> LaserSample:
        """Snapshot of the latest value (non-blocking)."""
        now = time.monotonic()
        with self._lock:
            d = self._digital
            ref = self._last_byte_time if not math.isnan(self._last_byte_time) else self._open_time
            age = now - ref if not math.isnan(ref) else math.inf
            # Stale: silence the reader heard while listening; a reader held by a loaded host (its bytes
            # wait in the port) is not the sensor's silence, unless held for twice the limit.
            listened = self._last_pass if not math.isnan(self._last_pass) else now
            heard = max(listened, ref) - ref if not math.isnan(ref) else math.inf
            stale = (not self.is_open or heard > self.config.stale_after_s
                     or now - listened > 2 * self.config.stale_after_s)
            fault = self._fault
            if stale:
                last = self._last_bytes.hex(" ") if self._last_bytes else "nothing"
                fault = StaleStream(
                    f"laser channel {self.channel} on {self.url}: no bytes for {age:.2f} s (stale stream); "
                    f"last bytes: {last}", port=self.url, channel=self.channel)
            err = d if d >= ERROR_THRESHOLD else None
            dist = float(self.config.conversion.to_distance_m(d)) if 0 <= d < ERROR_THRESHOLD else math.nan
            return LaserSample(
                channel=self.channel, port=self.url, distance_m=dist, digital=d, error_code=err,
                error_name=error_name(err) if err is not None else None, time=self._time,
                count=self._count, error_count=self._errors, discarded_bytes=self._decoder.discarded,
                age_s=age, stale=stale, fault=fault)

    def recent(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Last `n` (default all kept) values: (receipt times s, digital values)."""
        with self._lock:
            t = np.fromiter(self._hist_t, dtype=np.float64)
            v = np.fromiter(self._hist_v, dtype=np.int64)
        if n is not None:
            t, v = t[-n:], v[-n:]
        return t, v


class LaserArray:
    """Three (or any number of) sensors, one port each; channel i uses urls[i]."""

    def __init__(self, urls: Sequence[str], config: LaserConfig | Sequence[LaserConfig] | None = None):
        if config is None or isinstance(config, LaserConfig):
            configs = [config] * len(urls)
        else:
            configs = list(config)
            if len(configs) != len(urls):
                raise ValueError("one LaserConfig per url")
        self.sensors = tuple(LaserSensor(u, c, i) for i, (u, c) in enumerate(zip(urls, configs)))

    def open(self, timeout: float = 2.0) -> None:
        """Open every sensor; on failure close those opened and re-raise."""
        deadline = time.monotonic() + timeout
        try:
            for s in self.sensors:
                s.open(max(0.05, deadline - time.monotonic()))
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for s in self.sensors:
            s.close()

    def __enter__(self) -> "LaserArray":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def latest(self) -> tuple[LaserSample, ...]:
        return tuple(s.latest() for s in self.sensors)

    def distances_m(self) -> np.ndarray:
        """Latest distances (m); NaN where a sensor has no valid value or is stale."""
        return np.array([s.distance_m if s.valid else math.nan for s in self.latest()])
