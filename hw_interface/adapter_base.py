"""What the three adapter LeafSystems share: the fault ports, the lifecycle, the event grid.

The adapters put the pyserial drivers behind the ports of the simulated devices:
``hw_interface.zaber.adapter.ZaberStagesAdapter`` (``systems.motors.ZaberStages``),
``hw_interface.optoncdt.adapter.LaserArrayAdapter`` (``systems.lasers.OptoNcdtLasers``)
and ``hw_interface.probe_line.adapter.ProbeAdapter`` (``systems.probe.TouchTriggerProbe``).
Each has exactly the ports of its simulated counterpart that the station exports
(diagrams/PORTS.md; listed in its module), plus a ``fault`` pair the hardware station
uses internally (not exported, so the two stations' port lists stay equal):

    out  fault (1)                 1 once the adapter has latched a driver fault
    out  fault_detail (abstract)   the ``HardwareFault`` (device, port, what was received) or None

Lifecycle (ros2_control style): the constructor does no I/O (so the ports can be
checked with no device attached). ``open(timeout)`` opens the driver and
handshakes; a Drake initialization event calls it when it has not been called
(``Simulator.Initialize()``) and copies the first samples into the state, so the
outputs hold real values from t = 0. ``close()`` ends the driver.

Events never block: each driver keeps its latest sample in a background
thread; a periodic unrestricted update copies ``latest()`` into state (Drake's
LCM-subscriber pattern) and, for the stages, sends the non-blocking commands.
All adapters tick on the laser rate (750 Hz, ``TICK``; the stages every
``motor_ticks`` ticks) so that their events share the simulator's steps.

Faults are latched until ``reset_faults()``; each names the device, the port and
what was received, from the driver's exception (what counts as a fault for each
device: its adapter's module). Detection of a device that stops answering (bounds
with the defaults): a stage within poll period + reply timeout = 0.1 + 0.2 s, a
laser within ``laser_stale_s`` = 0.3 s, a stalled probe-line driver within
``probe_stale_s`` = 0.3 s, plus one adapter tick.

Timing: ``LaserArrayAdapter.timing`` (an ``EventTiming``) records wall time - sim
time at every 750 Hz event; a real-time simulator is never early, so lateness =
that offset minus its smallest value: how far the simulation lags the wall clock.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

TICK = 1.0 / 750.0  # the laser rate: every adapter event falls on this grid
LEGS = "abc"  # stage / laser names in chain and channel order


@dataclass
class AdapterConfig:
    """Timing and fault thresholds of the adapters (SI)."""

    tick: float = TICK  # adapter period [s] (lasers, probe)
    motor_ticks: int = 4  # stage adapter period = motor_ticks x tick (5.33 ms; the sim's stages: 5 ms)
    open_timeout: float = 5.0  # each driver's open and handshake [s]
    zaber_spacing_s: float = 0.0125  # one Move per 12.5 ms on average (2 x the 6.25 ms wire time)
    zaber_burst: int = 3  # up to one Move per stage back to back
    zaber_reply_timeout_s: float = 0.2  # an unanswered poll is a dead device: <= poll + this
    zaber_retries: int = 2  # resends after corrupt or lost bytes (ZaberChainConfig.retries)
    zaber_poll_period_s: float = 0.1
    settle_s: float = 0.15  # a status poll this long after a Move reflects it
    zaber_message_s: float = 6 * 10 / 9600  # one 6-byte message at 9600 baud 8N1 [s]
    track_tolerance: float = 20e-6  # a polled count this far outside the reckoning re-plans it [m]
    poll_reply_window_s: float = 0.05  # a poll reply may arrive this long after the device read its count
    laser_stale_s: float = 0.3  # no bytes for this long: the sensor is lost (750 Hz: 225 samples missing)
    probe_stale_s: float = 0.3  # the probe line not polled for this long: its driver is lost
    probe_poll_s: float = 0.002  # the relay line's poll period
    probe_debounce_s: float = 0.002


@dataclass
class HardwareFault:
    """A latched driver fault: which device, which port, and the driver's message."""

    device: str  # "motors" | "lasers" | "probe"
    channel: str  # e.g. "stage b (Zaber device 2)", "laser a", "probe line"
    port: str  # pyserial URL
    kind: str  # exception class
    message: str  # the driver's message (names device, port and the bytes received)
    sim_time: float  # simulated time it was detected [s]
    wall_time: float  # time.monotonic() when it was detected [s]

    def __str__(self) -> str:
        return f"{self.device}: {self.channel} on {self.port}: {self.kind}: {self.message}"


class AdapterMemory:
    """Abstract state of an adapter (shallow-copied: fields are replaced, never mutated)."""

    def __deepcopy__(self, memo):
        return copy.copy(self)


class EventTiming:
    """Lateness of the simulator against the wall clock at each event (diagnostics, not state).

    offset_k = wall_k - sim_k at each event. A real-time simulator is never early (it
    sleeps until the wall clock reaches the next event), so the smallest offset is the
    on-time baseline and lateness_k = offset_k - min offset. The first event counts
    from its own offset too (``worst_vs_first_s``).
    """

    def __init__(self, keep: int = 2_000_000) -> None:
        self.keep = keep
        self.reset()

    def reset(self) -> None:
        self.offsets: list[float] = []
        self.times: list[float] = []

    def record(self, t: float) -> None:
        if len(self.offsets) < self.keep:
            self.offsets.append(time.perf_counter() - t)
            self.times.append(t)

    def summary(self) -> dict:
        n = len(self.offsets)
        if n == 0:
            return {"events": 0, "worst_lateness_s": math.nan, "mean_lateness_s": math.nan}
        off = np.asarray(self.offsets)
        late = off - off.min()
        k = int(np.argmax(late))
        edges = np.array([0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3])
        hist = np.bincount(np.searchsorted(edges, late, side="right"), minlength=8)
        return {"events": n, "worst_lateness_s": float(late[k]), "worst_at_sim_s": float(self.times[k]),
                "mean_lateness_s": float(late.mean()), "p99_lateness_s": float(np.quantile(late, 0.99)),
                "worst_vs_first_s": float((off - off[0]).max()),
                "events_late_over_1ms": int(np.count_nonzero(late > 1e-3)),
                "lateness_histogram_ms": dict(zip(["<0.5", "<1", "<2", "<5", "<10", "<20", "<50", ">=50"],
                                                  hist.tolist()))}


class DeviceAdapter(LeafSystem):
    """Base of the adapters: fault ports, initialization event, periodic tick, lifecycle."""

    device = "hardware"

    def __init__(self, period: float, config: AdapterConfig):
        super().__init__()
        self.config = config
        self.period = float(period)
        self.warnings = 0
        self._g_fault = self.DeclareDiscreteState(np.zeros(1))
        self._g_detail = self.DeclareAbstractState(AbstractValue.Make(None))
        self.DeclareStateOutputPort("fault", self._g_fault)
        self.DeclareAbstractOutputPort("fault_detail", lambda: AbstractValue.Make(None), self._calc_detail,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._g_detail)})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._tick)

    # lifecycle ------------------------------------------------------------
    def open(self, timeout: float | None = None) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def is_open(self) -> bool:
        raise NotImplementedError

    def reset_faults(self, context=None) -> None:
        """Clear the driver's sticky faults (and, with a context, the adapter's latched one)."""
        if context is not None:
            context.get_mutable_discrete_state(self._g_fault).set_value([0.0])
            context.get_mutable_abstract_state(self._g_detail).set_value(None)

    # ports -----------------------------------------------------------------
    def _calc_detail(self, context, out) -> None:
        out.set_value(context.get_abstract_state(self._g_detail).get_value())

    def fault_of(self, context) -> HardwareFault | None:
        return context.get_abstract_state(self._g_detail).get_value()

    def _latch(self, state, context, fault: HardwareFault) -> None:
        state.get_mutable_discrete_state(self._g_fault).set_value([1.0])
        state.get_mutable_abstract_state(self._g_detail).set_value(fault)

    def _faulted(self, context) -> bool:
        return context.get_discrete_state(self._g_fault).value()[0] > 0.5

    def _fault(self, channel: str, port: str, err, sim_time: float) -> HardwareFault:
        kind = type(err).__name__ if isinstance(err, BaseException) else "Fault"
        return HardwareFault(self.device, channel, port, kind, str(err), float(sim_time), time.monotonic())

    # events ----------------------------------------------------------------
    def _initialize(self, context, state) -> None:
        if not self.is_open:
            self.open(self.config.open_timeout)
        self._update(context, state, initial=True)

    def _tick(self, context, state) -> None:
        self._update(context, state, initial=False)

    def _update(self, context, state, initial: bool) -> None:
        raise NotImplementedError
