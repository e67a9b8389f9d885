"""The hardware station: the machine's devices (or their emulators) behind the station ports.

``MakeHardwareStation(scenario)`` (what ``MakeStation(scenario, hardware=True)``
returns) builds a Diagram of three adapter LeafSystems (``hw_interface.adapters``)
around the pyserial drivers, and exports exactly the non-``sim.`` ports of the
simulated station (diagrams/PORTS.md: same names, sizes, kinds, SI units):

    motors.position_command, motors.stop, motors.speed  ->  ZaberStagesAdapter (one Zaber chain)
    motors.position_reported, motors.status    <-  ZaberStagesAdapter
    lasers.distance, lasers.status             <-  LaserArrayAdapter (three optoNCDT 1302)
    probe.triggered, probe.overtravel          <-  ProbeAdapter (TP8 interface relay line)

plus ``sim.tip_position`` and ``sim.carriage_position`` (3, m): the true tip and
pivot heights when the emulators run in this process backed by the simulated
machine (``hw_interface.sim_backends``), NaN otherwise (a real machine has no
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

``run_hardware_job(scenario, out_dir, resume=...)`` runs the measurement job of
``diagrams.job`` (its own diagram builder, with this station) at real-time rate,
names the cause of a fault, and resumes a job from the points already in
``points.csv``. ``benchmarks()`` measures the achieved real-time rate and the
worst lateness of the 750 Hz events while emulators backed by the simulated
machine run.
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Adder

from analysis.machine import load_machine
from hw_interface.adapters import (
    AdapterConfig,
    LaserArrayAdapter,
    ProbeAdapter,
    ZaberStagesAdapter,
)
from hw_interface.sim_backends import lookup_truth

HARDWARE_KEYS = ("motors", "laser_a", "laser_b", "laser_c", "probe")
LASER_KEYS = ("laser_a", "laser_b", "laser_c")


def hardware_urls(scenario=None, urls: dict | None = None) -> dict:
    """Device URLs: ``scenario.hardware`` overridden by ``urls``; every key required."""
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


def MakeHardwareStation(scenario=None, urls: dict | None = None, config: AdapterConfig | None = None):
    """Build the hardware station for ``scenario`` (see the module docstring). No I/O."""
    from diagrams.scenario import default_scenario

    scenario = default_scenario() if scenario is None else scenario
    urls = hardware_urls(scenario, urls)
    config = config if config is not None else AdapterConfig()
    machine = load_machine(scenario.machine)
    dev = scenario.devices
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
    sim = lookup_truth(urls["motors"])
    truth = builder.AddNamedSystem("truth", TruthSource(sim))

    from diagrams.station import export_station_ports

    export_station_ports(builder, motors, lasers, probe, truth.GetOutputPort("tip_position"),
                         truth.GetOutputPort("carriage_position"))
    diagram = builder.Build()
    diagram.set_name("station_hardware")
    diagram.machine = machine
    diagram.scenario = scenario
    diagram.plant_kind = "hardware"
    diagram.parts = {"motors": motors, "lasers": lasers, "probe": probe, "truth": truth}
    diagram.hardware = HardwareInterface(diagram, motors, lasers, probe, urls, sim)
    return diagram


# --------------------------------------------------------------------------
# The measurement job on the machine
# --------------------------------------------------------------------------
def read_points_csv(path) -> list[dict]:
    """Rows of a points.csv (dicts of strings); [] if the file does not exist."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _append_rows(path: Path, rows: list[dict], columns) -> None:
    with path.open("a", newline="") as f:
        w = csv.writer(f)
        for r in rows:
            w.writerow([r.get(c, "") for c in columns])
        f.flush()
        os.fsync(f.fileno())


def _vec(row, keys, scale):
    try:
        return np.array([float(row[k]) * scale if row.get(k, "") != "" else np.nan for k in keys])
    except (KeyError, ValueError):
        return np.full(len(keys), np.nan)


def replan_transit(scenario, machine, geometry, k: int, z_now) -> object:
    """Target ``k`` of ``geometry`` with its transit re-planned from stage heights ``z_now``.

    The job plans each transit from where the previous point left the probe; a
    resumed (or freshly started) job on a machine starts wherever the stages are.
    The same planning as ``diagrams.job.sphere_targets``: an arc around the
    sphere to just outside the approach start (transit moves), then the last
    leg (the controller's moves), each subdivided until it keeps clear of the
    sphere. A start inside the keep-out zone first retracts radially.
    """
    from analysis import kinematics as K
    from systems.ik_planner import arc_path, safe_waypoints
    from systems.sequential_controller import ProbePoint

    job = scenario.job
    tgt = geometry.targets[k]
    c = np.asarray(geometry.centre, float)
    keep_out = geometry.radius + geometry.ball_radius + 0.5 * min(job.approach_distance, job.retract_distance)
    z = np.asarray(z_now, float)
    here = K.forward(machine, z[None]).tip[0]
    n = tgt.normal if tgt.normal is not None else -np.asarray(tgt.direction, float)
    start = tgt.contact + job.approach_distance * n
    pre = start + job.preposition_distance * n
    lead = []
    d = here - c
    safe_r = keep_out + job.transit_clearance
    if np.linalg.norm(d) < safe_r:
        u = d / np.linalg.norm(d) if np.linalg.norm(d) > 0 else np.array([0.0, 0.0, 1.0])
        lead = [c + safe_r * u]
        here = lead[0]
    path = np.vstack(lead + [arc_path(c, here, pre, job.transit_step, job.transit_clearance)])
    wps, _, why = safe_waypoints(machine, z, path, c, keep_out, job.transit_moves)
    zpre = K.inverse(machine, wps[-1][None]).z[0]
    last, _, why2 = safe_waypoints(machine, zpre, [start], c, keep_out, job.controller)
    if why or why2:
        raise ValueError(f"cannot plan a safe transit from the present stage heights "
                         f"{np.round(z * 1e3, 4).tolist()} mm to point {k + 1}: {why or why2}")
    return ProbePoint(contact=tgt.contact, direction=tgt.direction, waypoints=np.vstack([wps, last]),
                      normal=tgt.normal)


def run_hardware_job(scenario, out_dir, *, urls: dict | None = None, resume: bool = False,
                     realtime_rate: float = 1.0, progress=None, open_timeout: float = 5.0,
                     chunk: float = 0.1, write_outputs: bool = True):
    """The measurement job of ``diagrams.job`` with the hardware station, in real time.

    Builds the job with ``diagrams.job.build_job_diagram`` (station: this module's,
    via ``MakeStation(scenario, plant="hardware")``), opens the devices, plans the
    first transit from where the stages are, runs the Simulator at
    ``realtime_rate``, and ends on DONE, on the controller's FAULT, on a latched
    hardware fault, on the time limit or on Ctrl-C; in every case with Stop sent
    to the stages, the cause named (``result.fault``: the controller's reason plus
    the driver's message), and every measured point already on disk (points.csv is
    appended and fsync'ed as each point is taken).

    ``resume``: points already in ``out_dir/points.csv`` are kept and skipped; the
    job continues with the next one, and the report fits all points on disk.
    Returns the job's ``JobResult`` (its report carries a ``hardware`` section).
    """
    from diagrams import job as J

    jobspec = scenario.job.validate()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario = _with_urls(scenario, urls)
    hardware_urls(scenario)  # fail early, naming what is missing
    points_path, pos_path = out / "points.csv", out / "positioning.csv"
    done_rows = read_points_csv(points_path) if resume else []
    pos_rows = read_points_csv(pos_path) if resume else []
    numbers = [int(r["point"]) for r in done_rows]
    if numbers != list(range(1, len(numbers) + 1)):
        raise ValueError(f"{points_path}: point numbers {numbers} are not 1..{len(numbers)}; cannot resume")
    k0 = len(done_rows)
    # positioning rows of the point a fault interrupted go: that point is measured again
    pos_rows = [r for r in pos_rows if r.get("point", "").isdigit() and int(r["point"]) <= k0]
    if done_rows:  # the logger rewrites the files: keep a copy until the old rows are back in
        for p in (points_path, pos_path):
            if p.exists():
                shutil.copy2(p, p.with_suffix(".csv.resume"))
    parts = J.build_job_diagram(scenario, out, plant="hardware")
    station = parts.station
    hw = station.hardware
    if done_rows:
        from systems.point_logger import POINT_COLUMNS, POSITIONING_COLUMNS

        _append_rows(points_path, done_rows, POINT_COLUMNS)
        _append_rows(pos_path, pos_rows, POSITIONING_COLUMNS)
        for p in (points_path, pos_path):
            p.with_suffix(".csv.resume").unlink(missing_ok=True)
    n_targets = len(parts.geometry.targets)
    run = J.JobRun(parts, realtime_rate=realtime_rate)
    ctx, cctx = run.ctx, run.cctx
    cause = None
    t_fault = None
    interrupted = False

    def check(t, status):  # after each chunk: a latched hardware fault names the cause
        nonlocal cause, t_fault
        if cause is None:
            cause = hw.first_fault(ctx)
            if cause is not None:
                t_fault = t
        return t_fault is not None and t - t_fault > 0.5  # a fault the controller did not turn into FAULT: end

    try:
        try:
            hw.open(open_timeout)
        except Exception as e:  # a device that does not open: the job does not start, the cause is named
            cause = _open_fault(e)
            raise _NotStarted from e
        z_now = hw.motors.positions()
        if not np.all(np.isfinite(z_now)):
            raise RuntimeError(f"no stage positions from {hw.urls['motors']} after open")
        if k0 < n_targets:
            parts.controller.targets[k0] = replan_transit(scenario, parts.machine, parts.geometry, k0, z_now)
            s0 = parts.controller.initial_state()
            s0.point = k0
            s0.z_cmd = z_now.copy()
            cctx.get_mutable_abstract_state(0).set_value(s0)
        t_limit = (jobspec.max_sim_time if jobspec.max_sim_time > 0 else
                   J._estimate_duration(jobspec, replace(parts.geometry, targets=parts.geometry.targets[k0:])))
        run.run(t_limit, chunk, progress=progress, check=check)
    except _NotStarted:
        pass
    except KeyboardInterrupt:
        interrupted = True
    finally:
        wall = run.elapsed()
        status = run.status
        ok = bool(status is not None and status.done)
        if not ok:
            hw.stop_all()
        try:
            if parts.logger is not None and hw.is_open:
                parts.diagram.ForcedPublish(ctx)
        except Exception:
            pass
        final = _hardware_state(hw, ctx)
        if not ok:
            time.sleep(0.3)
            final = _hardware_state(hw, ctx)
        if cause is None:
            try:
                cause = hw.first_fault(ctx)
            except Exception:
                cause = None
        hw.close()
    pts = _points_on_disk(out, jobspec)
    section = {
        "urls": hw.urls,
        "emulated_truth": hw.truth is not None,
        "resumed_from_point": k0 + 1 if k0 else None,
        "points_on_disk": len(pts.measured),
        "cause": str(cause) if cause is not None else "",
        "cause_detected_monotonic_s": cause.wall_time if cause is not None else None,
        "all_faults": [str(f) for f in _safe_faults(hw, ctx)],
        "stages_final": final,
        "realtime": {"target_rate": realtime_rate, "sim_time_s": ctx.get_time(), "wall_time_s": wall,
                     "achieved_rate": ctx.get_time() / wall if wall > 0 else math.nan,
                     **hw.lasers.timing.summary()},
        "warnings": hw.warnings(),
    }
    mode = status.mode if status is not None else "INIT"
    fault = status.fault if status is not None else ""
    if interrupted:
        fault = (fault + "; " if fault else "") + "interrupted by the user (Ctrl-C): Stop sent to the stages"
    elif status is None:
        fault = fault or "the job did not start"
    if cause is not None:
        fault = (fault + "; " if fault else "hardware fault; ") + f"cause: {cause}"
    stopped = bool(final) and all(v["idle"] for v in final.values() if v["answering"])
    return J.finish_job(scenario, parts, ctx, pts, ok=bool(ok and cause is None), mode=mode, fault=fault,
                        motors_stopped=stopped, wall=wall, out=out, write_outputs=write_outputs,
                        sections={"hardware": section}, text_lines=_hardware_text(section),
                        json_default=_json_default)


class _NotStarted(Exception):
    pass


def _open_fault(e):
    from hw_interface.adapters import HardwareFault
    from hw_interface.optoncdt import LaserError
    from hw_interface.probe_line import ProbeLineError
    from hw_interface.zaber_binary import ZaberError

    device = ("motors" if isinstance(e, ZaberError) else "lasers" if isinstance(e, LaserError)
              else "probe" if isinstance(e, ProbeLineError) else "hardware")
    dev = getattr(e, "device", None)
    ch = getattr(e, "channel", None)
    channel = (f"Zaber device {dev}" if dev is not None and device == "motors" else
               f"laser {'abc'[ch]}" if isinstance(ch, int) and 0 <= ch < 3 else "open")
    return HardwareFault(device, f"{channel} (at open)", getattr(e, "port", ""), type(e).__name__, str(e),
                         0.0, time.monotonic())


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def _safe_faults(hw, ctx):
    try:
        return hw.faults(ctx)
    except Exception:
        return []


def _hardware_state(hw, ctx) -> dict:
    """Per stage: answering, idle (no motion outstanding), position [mm], as the driver knows it."""
    out = {}
    try:
        snap = hw.motors.chain.latest()
    except Exception:
        return out
    now = time.monotonic()
    for i, s in enumerate(snap.stages):
        out["abc"[i]] = {"answering": bool(s.alive and s.fault is None),
                         "idle": bool(not s.busy and s.status in (0, -1)),
                         "z_mm": (hw.motors.z_min + s.position_m) * 1e3 if math.isfinite(s.position_m) else None,
                         "last_reply_age_s": now - s.last_reply_time if math.isfinite(s.last_reply_time) else None}
    return out


def _with_urls(scenario, urls):
    if not urls:
        return scenario
    import copy

    sc = copy.deepcopy(scenario)
    sc.hardware = {**(sc.hardware or {}), **{k: v for k, v in urls.items() if v}}
    return sc


def _points_on_disk(out: Path, jobspec):
    """The points in ``out``'s points.csv and positioning.csv (those of earlier runs included)."""
    from diagrams import job as J

    rows = read_points_csv(out / "points.csv")
    measured = np.array([_vec(r, ("x_mm", "y_mm", "z_mm"), 1e-3) for r in rows]).reshape(-1, 3)
    true = np.array([_vec(r, ("true_x_mm", "true_y_mm", "true_z_mm"), 1e-3) for r in rows]).reshape(-1, 3)
    cov = np.zeros((len(rows), 3, 3))
    for n, r in enumerate(rows):
        v = _vec(r, ("cov_xx_um2", "cov_xy_um2", "cov_xz_um2", "cov_yy_um2", "cov_yz_um2", "cov_zz_um2"), 1e-12)
        cov[n] = [[v[0], v[1], v[2]], [v[1], v[3], v[4]], [v[2], v[4], v[5]]]
    # Time per point: transit start to reading plus the retract (runs differ in their time origin).
    t_start = np.array([float(r["t_start_s"] or "nan") for r in rows])
    t_pt = np.array([float(r["t_s"] or "nan") for r in rows])
    point_times = t_pt - t_start + jobspec.retract_distance / jobspec.retract_speed if rows else np.zeros(0)
    pts = J.JobPoints(measured=measured, true=true, cov=cov, point_times=point_times)
    pos_rows = read_points_csv(out / "positioning.csv")
    if pos_rows:
        pts.positioning_error = np.array([float(r["error_um"]) * 1e-6 if r.get("error_um") else np.nan
                                          for r in pos_rows])
    return pts


def _hardware_text(h: dict) -> list[str]:
    """report.txt lines of the report's ``hardware`` section."""
    rt = h.get("realtime", {})
    lines = ["hardware: " + ", ".join(f"{k} {v}" for k, v in h.get("urls", {}).items())]
    if h.get("resumed_from_point"):
        lines.append(f"resumed from point {h['resumed_from_point']}; {h['points_on_disk']} points on disk in total")
    if h.get("cause"):
        lines.append(f"cause: {h['cause']}")
    if h.get("stages_final"):
        lines.append("stages at the end: " + "; ".join(
            f"{k}: {'answering' if v['answering'] else 'NOT ANSWERING'}, {'idle' if v['idle'] else 'moving'}, "
            f"z {v['z_mm']:.4f} mm" if v["z_mm"] is not None else f"{k}: no position"
            for k, v in h["stages_final"].items()))
    if rt:
        lines.append(f"real time: achieved rate {rt.get('achieved_rate', float('nan')):.4f} "
                     f"(target {rt.get('target_rate')}), worst lateness of the 750 Hz events "
                     f"{rt.get('worst_lateness_s', float('nan')) * 1e3:.2f} ms over {rt.get('events')} events")
    return lines


# --------------------------------------------------------------------------
# Benchmarks
# --------------------------------------------------------------------------
def benchmarks(duration: float = 5.0, scenario=None) -> dict:
    """Achieved real-time rate and worst event lateness of the hardware station at 750 Hz.

    Emulators backed by the simulated machine run in this process (pseudo-terminals,
    the Zaber line paced at 9600 baud, lasers streaming at 750 Hz, the probe line over
    RFC 2217); the station's stages move through a 20 mm triangle move while the
    Simulator runs at real-time rate 1.0 for ``duration`` s. Lateness is wall time
    minus simulated time at each 750 Hz laser event, from its on-time baseline (see
    ``adapters._Timing``). ``baseline_*``: a bare 750 Hz Python event on the same
    machine, for comparison (on a shared machine most of the jitter is the machine's).
    """
    from pydrake.systems.analysis import Simulator

    from diagrams.scenario import default_scenario
    from hw_interface.sim_backends import start_emulators

    scenario = default_scenario() if scenario is None else scenario
    out = {"duration_s": duration, "tick_hz": 750.0}
    t0 = time.perf_counter()
    with start_emulators(scenario, backed_by_sim=True) as emu:
        out["emulators_start_s"] = time.perf_counter() - t0
        station = MakeHardwareStation(scenario, urls=emu.urls)
        hw = station.hardware
        try:
            t0 = time.perf_counter()
            hw.open(5.0)
            out["open_s"] = time.perf_counter() - t0
            sim = Simulator(station)
            sim.set_target_realtime_rate(1.0)
            ctx = sim.get_mutable_context()
            z = hw.motors.positions()
            station.GetInputPort("motors.position_command").FixValue(ctx, z + np.array([0.02, -0.02, 0.01]))
            station.GetInputPort("motors.stop").FixValue(ctx, [0.0])
            sim.Initialize()
            w0, c0 = time.perf_counter(), time.process_time()
            sim.AdvanceTo(duration)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            tim = hw.lasers.timing.summary()
            out.update({
                "achieved_realtime_rate": duration / wall,
                "worst_lateness_ms": tim["worst_lateness_s"] * 1e3,
                "mean_lateness_ms": tim["mean_lateness_s"] * 1e3,
                "p99_lateness_ms": tim["p99_lateness_s"] * 1e3,
                "events_750hz": tim["events"],
                "events_late_over_1ms": tim["events_late_over_1ms"],
                "process_cpu_fraction": cpu / wall,
                "stage_moves_sent": hw.motors.commands_sent,
                "faults": [str(f) for f in hw.faults(ctx)],
                "lateness_histogram_ms": tim["lateness_histogram_ms"],
            })
        finally:
            hw.close()
    out.update(_baseline_lateness(duration))
    return out


class _Tick(LeafSystem):
    """A bare 750 Hz Python event: the machine's own real-time jitter, for comparison."""

    def __init__(self):
        from hw_interface.adapters import TICK, _Timing

        super().__init__()
        self.timing = _Timing()
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(TICK, 0.0, lambda c, s: self.timing.record(c.get_time()))


def _baseline_lateness(duration: float) -> dict:
    from pydrake.systems.analysis import Simulator

    b = DiagramBuilder()
    tick = b.AddSystem(_Tick())
    sim = Simulator(b.Build())
    sim.set_target_realtime_rate(1.0)
    sim.Initialize()
    sim.AdvanceTo(duration)
    tim = tick.timing.summary()
    return {"baseline_worst_lateness_ms": tim["worst_lateness_s"] * 1e3,
            "baseline_p99_lateness_ms": tim["p99_lateness_s"] * 1e3,
            "baseline_note": "the same 750 Hz Python event alone (no devices, no threads): this machine's jitter"}


if __name__ == "__main__":
    print(json.dumps(benchmarks(), indent=2, default=_json_default))
    sys.exit(0)
