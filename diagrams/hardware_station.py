"""The hardware station: the machine's devices (or their emulators) behind the station ports.

``MakeHardwareStation(scenario)`` (what ``MakeStation(scenario, hardware=True)``
returns) builds a Diagram of three adapter LeafSystems (``hw_interface.<protocol>.adapter``)
around the pyserial drivers, and exports exactly the non-``sim.`` ports of the
simulated station (diagrams/PORTS.md: same names, sizes, kinds, SI units):

    motors.position_command, motors.stop, motors.speed  ->  ZaberStagesAdapter (one Zaber chain)
    motors.position_reported, motors.status    <-  ZaberStagesAdapter
    lasers.distance, lasers.status             <-  LaserArrayAdapter (three optoNCDT 1302)
    probe.triggered, probe.overtravel          <-  ProbeAdapter (TP8 interface relay line)

plus ``sim.tip_position`` and ``sim.carriage_position`` (3, m): the true tip and
pivot heights when the caller passes the ``truth`` of emulators backed by the
simulated machine (``hw_interface.sim_backends``: ``EmulatorSet.truth``), NaN otherwise (a real machine has no
truth; the ports exist so that the measurement job's point logger connects
unchanged and leaves its true_* columns empty, as documented there).

Device URLs (pyserial: ``/dev/ttyUSB0``, ``/dev/pts/N``, ``socket://host:port``,
``rfc2217://host:port``) come from ``scenario.hardware`` with the keys
``motors``, ``laser_a``, ``laser_b``, ``laser_c``, ``probe`` (or the ``urls``
argument, which overrides them). Missing keys are a ValueError.

Inside the station, the lasers' and the probe's ``fault`` outputs feed the stage
adapter's ``interlock`` input: a lost sensor stops the stages at once,
independently of the controller; a lost stage stops the others. The controller
sees each fault through the ports it already watches (a lost stage reports
status 13, a lost laser status 16383, a failed probe line overtravel), and
``station.hardware.faults(context)`` names the cause (device, port, bytes).

Lifecycle: building does no I/O. ``station.hardware.open(timeout)`` opens and
handshakes every driver (or the adapters' initialization events do, in
``Simulator.Initialize()``); ``station.hardware.close()`` ends them. Run it with
``Simulator.set_target_realtime_rate(1.0)``: the devices live in wall-clock time.

The measurement job on the machine is ``diagrams/hardware_job.py``; the station's
benchmark (achieved real-time rate, event lateness) is in ``diagrams/benchmarks.py``.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder

from analysis.machine import load_machine
from diagrams.scenario import HARDWARE_KEYS, default_scenario
from hw_interface.adapter_base import AdapterConfig
from hw_interface.optoncdt.adapter import LaserArrayAdapter
from hw_interface.probe_line.adapter import ProbeAdapter
from hw_interface.zaber.adapter import ZaberStagesAdapter
from systems.station_ports import StationDiagram, export_station_ports

LASER_KEYS = ("laser_a", "laser_b", "laser_c")


def hardware_urls(scenario=None, urls: dict | None = None) -> dict:
    """Device URLs: ``scenario.hardware`` overridden by ``urls``; every key required
    (``check_distinct_urls``: each once)."""
    merged = dict(getattr(scenario, "hardware", None) or {})
    merged.update({k: v for k, v in (urls or {}).items() if v})
    unknown = sorted(set(merged) - set(HARDWARE_KEYS))
    if unknown:
        raise ValueError(f"hardware: unknown device key(s) {unknown} (use {', '.join(HARDWARE_KEYS)})")
    missing = [k for k in HARDWARE_KEYS if not merged.get(k)]
    if missing:
        raise ValueError(f"hardware: no URL for {', '.join(missing)} (set scenario.hardware.<key> or pass "
                         f"--motors URL --lasers URL URL URL --probe URL)")
    return {k: str(merged[k]) for k in HARDWARE_KEYS}


def check_distinct_urls(urls: dict) -> None:
    """Each device on its own port: one URL given for several devices (one laser URL three times
    reads one sensor as three) is a ValueError naming the URL and the keys. Checked before the
    devices open (``HardwareSession.open``, ``microcmm measure``), not when a station is built."""
    seen: dict = {}
    for k, v in urls.items():
        if v:
            seen.setdefault(str(v), []).append(k)
    dup = {v: ks for v, ks in seen.items() if len(ks) > 1}
    if dup:
        raise ValueError("hardware: one URL given for several devices: " + "; ".join(
            f"{v} for {', '.join(ks)}" for v, ks in dup.items()) + " (each device has its own port)")


class TruthSource(LeafSystem):
    """``sim.tip_position`` / ``sim.carriage_position`` from an in-process SimulatedMachine (NaN without one)."""

    def __init__(self, sim=None):
        super().__init__()
        self.sim = sim
        self.DeclareVectorOutputPort("tip_position", 3, self._calc_tip)
        self.DeclareVectorOutputPort("carriage_position", 3, self._calc_carriage)

    def _calc_tip(self, context, out):
        out.SetFromVector(self.sim.truth()["tip"] if self.sim is not None else np.full(3, np.nan))

    def _calc_carriage(self, context, out):
        out.SetFromVector(self.sim.truth()["carriage"] if self.sim is not None else np.full(3, np.nan))


class HardwareInterface:
    """The station's devices: lifecycle, faults and timing (``station.hardware``)."""

    def __init__(self, station, motors: ZaberStagesAdapter, lasers: LaserArrayAdapter, probe: ProbeAdapter,
                 urls: dict, truth=None):
        self._station = station
        self.motors, self.lasers, self.probe = motors, lasers, probe
        self.adapters = (motors, lasers, probe)
        self.urls = dict(urls)
        self.truth = truth

    @property
    def is_open(self) -> bool:
        return all(a.is_open for a in self.adapters)

    def open(self, timeout: float = 5.0) -> None:
        """Open and handshake every driver (each within ``timeout``); on failure close all and raise."""
        try:
            for a in self.adapters:
                a.open(timeout)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for a in self.adapters:
            try:
                a.close()
            except Exception:
                pass

    def stop_all(self) -> None:
        self.motors.stop_all()

    def _ctx(self, context):
        """The station's context from a root context (or from the station's own)."""
        return self._station.GetMyContextFromRoot(context)

    def faults(self, context) -> list:
        """Latched ``HardwareFault`` of every adapter, in order of detection."""
        sctx = self._ctx(context)
        out = [a.fault_of(self._station.GetSubsystemContext(a, sctx)) for a in self.adapters]
        return sorted((f for f in out if f is not None), key=lambda f: f.wall_time)

    def first_fault(self, context):
        f = self.faults(context)
        return f[0] if f else None

    def reset_faults(self, context) -> None:
        sctx = self._ctx(context)
        for a in self.adapters:
            a.reset_faults(self._station.GetSubsystemContext(a, sctx))

    def warnings(self) -> dict:
        return {a.device: a.warnings for a in self.adapters}


def MakeHardwareStation(scenario=None, urls: dict | None = None, config: AdapterConfig | None = None,
                        truth=None) -> StationDiagram:
    """Build the hardware station for ``scenario`` (see the module docstring). No I/O.

    ``truth``: a ``SimulatedMachine`` whose true tip and carriage heights feed the
    ``sim.`` ports (emulators backed by the simulation); None on a real machine.
    """
    scenario = default_scenario() if scenario is None else scenario
    urls = hardware_urls(scenario, urls)
    dev = scenario.devices
    config = config if config is not None else AdapterConfig(zaber_reply_timeout_s=float(dev.motors.reply_timeout),
                                                             zaber_retries=int(dev.motors.retries))
    machine = load_machine(scenario.machine)
    builder = DiagramBuilder()
    motors = builder.AddNamedSystem("motors", ZaberStagesAdapter(
        machine, urls["motors"], speed=dev.motors.speed, acceleration=dev.motors.acceleration, config=config))
    lasers = builder.AddNamedSystem("lasers", LaserArrayAdapter(machine, [urls[k] for k in LASER_KEYS],
                                                                config=config))
    probe = builder.AddNamedSystem("probe", ProbeAdapter(urls["probe"], config=config))
    interlock = builder.AddNamedSystem("interlock", Adder(2, 1))
    builder.Connect(lasers.GetOutputPort("fault"), interlock.get_input_port(0))
    builder.Connect(probe.GetOutputPort("fault"), interlock.get_input_port(1))
    builder.Connect(interlock.get_output_port(), motors.GetInputPort("interlock"))
    source = builder.AddNamedSystem("truth", TruthSource(truth))
    export_station_ports(builder, motors, lasers, probe, source.GetOutputPort("tip_position"),
                         source.GetOutputPort("carriage_position"))
    parts = {"motors": motors, "lasers": lasers, "probe": probe, "truth": source}
    station = StationDiagram(builder, "station_hardware", machine, scenario, "hardware", parts)
    station.hardware = HardwareInterface(station, motors, lasers, probe, urls, truth)
    return station
