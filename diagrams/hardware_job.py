"""The measurement job on the machine: the job of ``diagrams.job`` with the hardware station.

``run_hardware_job(scenario, out_dir, resume=...)`` builds the job diagram with
the hardware station (``diagrams/hardware_station.py``), runs it at real-time
rate, names the cause of a fault, and resumes a job from the points already in
``points.csv`` (each point is appended and fsync'ed as it is taken).
"""
from __future__ import annotations

import copy
import csv
import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np

from diagrams import job as J
from diagrams import run_folder as RF
from diagrams.hardware_station import check_distinct_urls, hardware_urls
from diagrams.scenario import ComponentModels
from hw_interface import preflight as PF
from hw_interface.adapter_base import HardwareFault
from hw_interface.optoncdt.driver import LaserError
from hw_interface.probe_line.driver import ProbeLineError
from hw_interface.zaber.protocol import ZaberError
from systems.point_logger import POSITIONING_COLUMNS


def read_points_csv(path) -> list[dict]:
    """Rows of a points.csv (dicts of strings); [] if the file does not exist."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _rewrite_rows(path: Path, rows: list[dict], columns) -> None:
    """Replace ``path`` by its header and ``rows`` (a temporary file renamed over it)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([r.get(c, "") for c in columns])
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _vec(row, keys, scale):
    try:
        return np.array([float(row[k]) * scale if row.get(k, "") != "" else np.nan for k in keys])
    except (KeyError, ValueError):
        return np.full(len(keys), np.nan)


def run_hardware_job(scenario, out_dir, *, urls: dict | None = None, resume: bool = False,
                     realtime_rate: float = 1.0, progress=None, open_timeout: float = 5.0,
                     chunk: float = 0.1, write_outputs: bool = True, truth=None, home: bool = False,
                     log=None):
    """The measurement job of ``diagrams.job`` with the hardware station, in real time.

    Builds the job with ``diagrams.job.build_job_diagram`` (the hardware station,
    ``MakeStation(scenario, plant="hardware", truth=truth)``), opens the devices, plans the
    first transit from where the stages are, runs the Simulator at
    ``realtime_rate``, and ends on DONE, on the controller's FAULT, on a latched
    hardware fault, on the time limit or on Ctrl-C; in every case with Stop sent
    to the stages, the cause named (``result.fault``: the controller's reason plus
    the driver's message), and every measured point already on disk (points.csv is
    appended and fsync'ed as each point is taken).

    ``resume``: points already in ``out_dir/points.csv`` are kept and skipped; the
    job continues with the next one, and the report fits all points on disk.
    ``truth``: sim-backed emulators' ``SimulatedMachine`` (``EmulatorSet.truth``)
    for the true-tip columns; None on a machine.

    Pre-flight, after the devices open and before anything moves (``HardwareSession.preflight``,
    ``hw_interface/preflight.py``): every stage must report homed, or with ``home`` the
    stages are homed first in the order ``preflight.homing_plan_from_lasers`` chooses
    (watching the probe; the report's ``hardware.homing`` says what was checked); the
    probe must be seated; and the laser readings must fit the stage heights and the
    kinematics (``preflight.check_consistency``: swapped laser cables, one laser URL given
    for several lasers). A failed check ends the run in FAULT with the reason and nothing
    moved. ``log``: a callable for progress lines of the pre-flight (None: silent).
    Returns the job's ``JobResult`` (its report carries a ``hardware`` section).
    """
    jobspec = scenario.job.validate()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenario = _with_urls(scenario, urls)
    hardware_urls(scenario)  # fail early, naming what is missing
    points_path, pos_path = out / "points.csv", out / "positioning.csv"
    if not resume:
        RF.fresh_folder(out, refuse=True)  # measured points are never overwritten
    done_rows = RF.point_rows(points_path) if resume else []
    pos_rows = read_points_csv(pos_path) if resume else []
    k0 = len(done_rows)
    # positioning rows of the point a fault interrupted go: that point is measured again
    pos_rows = [r for r in pos_rows if r.get("point", "").isdigit() and int(r["point"]) <= k0]
    parts = J.build_job_diagram(scenario, out, plant="hardware", truth=truth, resume=bool(done_rows),
                                first_point=k0 + 1)  # (no I/O: the logger opens its files when initialized)
    if parts.logger is not None:  # the write-ahead journal of points.csv (systems/point_logger.py)
        parts.logger.set_journal(out / "points.journal")
    manifest = J.job_manifest(scenario, parts)
    manifest_warnings = []
    if done_rows:  # the same job and setup, or nothing is touched
        manifest_warnings = RF.check_manifest(out, manifest)
        for w in manifest_warnings:
            if log is not None:
                log(f"warning: {w}")
        if k0 > manifest["points_planned"]:
            raise ValueError(f"cannot resume: {points_path} holds {k0} points, the job plans "
                             f"{manifest['points_planned']}")
        # the logger appends to both files: drop the interrupted point's positioning rows first
        _rewrite_rows(pos_path, pos_rows, POSITIONING_COLUMNS)
    RF.write_manifest(out, manifest)
    run = J.JobRun(parts, realtime_rate=realtime_rate)
    session = HardwareSession(parts, run, open_timeout)
    try:
        session.open(preflight=dict(scenario=scenario, home=home, log=log, resume=bool(done_rows)))
        t_limit = (jobspec.max_sim_time if jobspec.max_sim_time > 0 else
                   J.estimate_duration(jobspec, len(parts.geometry.targets) - k0))
        run.run(t_limit, chunk, progress=progress, check=session.check)
    except HardwareNotStarted:
        pass
    except KeyboardInterrupt:
        session.interrupted = True
    finally:
        session.close(ok=bool(run.status is not None and run.status.done))
    status, ctx, wall = run.status, run.ctx, session.wall
    ok, cause, final = session.ok, session.cause, session.final
    pts = _points_on_disk(out, jobspec)
    section = session.section(realtime_rate, resumed_from_point=k0 + 1 if k0 else None,
                              points_on_disk=len(pts.measured), points_before_this_run=k0,
                              points_recorded_this_run=int(status.n_recorded) if status is not None else 0)
    mode = status.mode if status is not None else "FAULT"  # not started (a device, or a pre-flight check)
    fault = session.fault_text(status)
    if not ok and mode != "FAULT":
        # A run ends DONE or FAULT: a hardware fault the controller did not act on (e.g. after its last
        # point), the time limit or Ctrl-C end it in FAULT, with the mode it was in named.
        fault = (fault + "; " if fault else "") + f"the job ended in mode {mode} without finishing"
        mode = "FAULT"
    # stopped only when every stage confirmed it: a stage that does not answer is named, not assumed
    unconfirmed = [k for k in "abc" if not (final.get(k, {}).get("answering") and final.get(k, {}).get("idle"))]
    stopped = not unconfirmed
    section["stages_unconfirmed"] = unconfirmed
    if manifest_warnings:
        section["manifest_warnings"] = manifest_warnings
    return J.finish_job(scenario, parts, ctx, pts, ok=ok, mode=mode, fault=fault,
                        motors_stopped=stopped, wall=wall, out=out, write_outputs=write_outputs,
                        sections={"hardware": section}, text_lines=_hardware_text(section),
                        json_default=_json_default)


class HardwareNotStarted(Exception):
    """The devices did not open: nothing was started (``HardwareSession.cause`` names why)."""


class HardwareSession:
    """The hardware station's lifecycle around a run of a job diagram (``J.JobRun``).

    ``open()`` opens and handshakes every device (a failure: ``HardwareNotStarted``,
    with ``cause`` the device and its message) and makes the executor hold the stages
    where they are; ``check(t, status)`` after each chunk latches the first hardware
    fault and ends the run 0.5 s after it when the controller did not; ``close(ok)``
    stops the stages unless the run ended well, writes the last points, reads the
    stages' final state and closes the devices. ``section()`` is the report's
    ``hardware`` section, ``fault_text(status)`` the result's fault line.
    """

    def __init__(self, parts, run, open_timeout: float = 5.0):
        self.parts, self.run, self.open_timeout = parts, run, open_timeout
        self.hw = parts.station.hardware
        self.cause = None
        self.t_fault = None
        self.interrupted = False
        self.final = {}
        self.link = {}  # the Zaber link's counts at the end (report: hardware.zaber_link)
        self.ok = False
        self.wall = 0.0
        self.checks = {}  # the pre-flight's findings (report: hardware.preflight / hardware.homing)

    def open(self, preflight: dict | None = None) -> None:
        hw = self.hw
        try:
            check_distinct_urls(hw.urls)
        except ValueError as e:
            self._refuse(str(e) + " (nothing opened)")
        try:
            hw.open(self.open_timeout)
        except Exception as e:  # a device that does not open: the job does not start, the cause is named
            self.cause = _open_fault(e)
            raise HardwareNotStarted(str(e)) from e
        if preflight is not None:
            try:
                self.preflight(**preflight)
            except HardwareNotStarted:
                raise
            except Exception as e:  # a device failing during the checks (or the homing): named, the job not started
                self.cause = _open_fault(e)
                self.cause.channel = self.cause.channel.replace("(at open)", "(pre-flight)")
                raise HardwareNotStarted(str(e)) from e
        z_now = hw.motors.positions()
        if not np.all(np.isfinite(z_now)):
            raise RuntimeError(f"no stage positions from {hw.urls['motors']} after open")
        # The executor holds the stages where they are and plans the first transit from there.
        s0 = self.parts.controller.initial_state()
        s0.z_cmd = z_now.copy()
        self.run.cctx.get_mutable_abstract_state(0).set_value(s0)

    def _refuse(self, message: str) -> None:
        self.cause = HardwareFault("setup", "pre-flight check (nothing moved by the job)", self.hw.urls.get("motors", ""),
                                   "SetupRefused", message, 0.0, time.monotonic())
        raise HardwareNotStarted(message)

    def preflight(self, scenario, home: bool = False, log=None, resume: bool = False) -> None:
        """The checks before the job moves anything (``run_hardware_job``'s docstring). On a resume, a
        stage still reporting the stall that ended the interrupted run is sent Stop (which
        acknowledges it) and named in the report; on a new run a stalled stage is refused."""
        hw, m = self.hw, self.parts.machine
        chain, line = hw.motors.chain, hw.probe.line
        stalled = [d for d in (1, 2, 3) if _status_now(chain, d) == 13]
        if stalled:
            names = ", ".join(PF.LEGS[d - 1] for d in stalled)
            if not resume:
                self._refuse(f"stage(s) {names} report a stall (status 13): check the machine, then Stop them "
                             f"(microcmm hw ... move) or resume the interrupted run (nothing moved)")
            for d in stalled:
                chain.stop([d])
            chain.clear_faults()
            self.checks["stall_acknowledged"] = [PF.LEGS[d - 1] for d in stalled]
            if log is not None:
                log(f"stage(s) {names} reported the stall of the interrupted run: Stop sent (acknowledged)")
        # the devices' real error sources, whatever the scenario's components say: an "ideal" scenario
        # on the hardware path still reads 14-bit lasers and microstepped stages over the wire
        weights = J.station_weights(dataclasses.replace(scenario, components=ComponentModels()), m, _PREFLIGHT_SAMPLES)
        unhomed = [PF.LEGS[i] for i, st in enumerate(chain.latest().stages) if not st.homed]
        self.checks["homed_at_open"] = not unhomed
        if unhomed and not home:
            self._refuse(f"stage(s) {', '.join(unhomed)} not homed: their positions mean nothing (a stage "
                         f"reports its maximum range at power-up); measure --home homes them first in a "
                         f"checked order, or home with 'microcmm hw home' (nothing moved)")
        if line.latest().triggered:
            if unhomed:
                self._refuse("the probe is triggered and the stages are not homed: free the stylus by hand "
                             "(nothing moved)")
            self._back_off(scenario, log)
        if unhomed:
            r = _laser_means(hw, _PREFLIGHT_SAMPLES)
            if not np.all(np.isfinite(r)):
                self._refuse(f"cannot plan the homing: no valid reading from laser(s) "
                             f"{', '.join(PF.LEGS[i] for i in range(3) if not np.isfinite(r[i]))} (nothing moved)")
            plan = PF.homing_plan_from_lasers(m, r, tuple(scenario.workpieces), u_leg=float(np.max(weights.leg)))
            self.checks["homing"] = {"order": plan.describe(), "groups": [list(g) for g in (plan.order or ())],
                                     "proven_safe": plan.proven, "poses_checked": plan.n_poses,
                                     "checked": plan.checked}
            if log is not None:
                log(f"homing: {plan.describe()}; checked: " + "; ".join(plan.checked))
            if not plan.safe:
                self._refuse("no usable homing order: " + "; ".join(plan.checked) + " (nothing moved)")
            try:
                PF.execute_homing(chain, plan, line, log)
            except PF.TriggeredDuringMove as e:
                self._refuse(str(e))
        # fresh positions (a poll after the homing) and readings at rest
        z = hw.motors.z_min + np.array([_position_now(chain, d) for d in (1, 2, 3)])
        r = _laser_means(hw, _PREFLIGHT_SAMPLES)
        cons = PF.check_consistency(m, z, r, weights)
        self.checks["consistency"] = {"chi2": cons.chi2, "threshold": cons.threshold, "ok": cons.ok,
                                      "z_mm": (z * 1e3).tolist(), "laser_mm": (r * 1e3).tolist()}
        if log is not None:
            log(f"setup check: chi-square {cons.chi2:.2f} (refused above {cons.threshold:.1f})")
        if not cons.ok:
            self._refuse(cons.reason + " (nothing moved by the job)")

    def _back_off(self, scenario, log=None) -> None:
        """The stylus touches a workpiece before the job (a run that faulted mid-touch): move it
        ``job.retract_distance`` off along the surface normal, or refuse (``preflight.backoff_target``)."""
        hw, m = self.hw, self.parts.machine
        chain, line = hw.motors.chain, hw.probe.line
        z = hw.motors.z_min + np.array([_position_now(chain, d) for d in (1, 2, 3)])
        dist = float(scenario.job.retract_distance)
        target, why = PF.backoff_target(m, z, tuple(scenario.workpieces), distance=dist)
        if target is None:
            self._refuse(f"the probe is triggered before the job and {why}: free the stylus (nothing moved)")
        if log is not None:
            log(f"the probe is triggered: backing off {dist * 1e3:.2f} mm along the surface normal")
        reqs = [chain.send_move_absolute(d, float(target[d - 1]) - hw.motors.z_min) for d in (1, 2, 3)]
        t_end = time.monotonic() + max(chain.motion_timeout(d, abs(target[d - 1] - z[d - 1])) for d in (1, 2, 3))
        for r in reqs:
            r.wait(max(0.0, t_end - time.monotonic()))
        t_seat = time.monotonic() + 0.5
        while line.latest().triggered and time.monotonic() < t_seat:
            time.sleep(0.01)
        self.checks["backoff"] = {"from_z_mm": (z * 1e3).tolist(), "to_z_mm": (np.asarray(target) * 1e3).tolist(),
                                  "seated_after": not line.latest().triggered}
        if line.latest().triggered:
            self._refuse(f"the probe stays triggered after backing off {dist * 1e3:.2f} mm from the workpiece: "
                         f"free the stylus")

    def reset_faults(self) -> None:
        """Clear the latched device faults (adapters and drivers) on the operator's Clear fault; a
        device that still fails latches its fault again at its next update."""
        self.hw.reset_faults(self.run.ctx)
        self.cause = None
        self.t_fault = None

    def check(self, t, status) -> bool:
        if self.cause is None:
            self.cause = self.hw.first_fault(self.run.ctx)
            if self.cause is not None:
                self.t_fault = t
        return self.t_fault is not None and t - self.t_fault > 0.5  # a fault the controller did not turn into FAULT

    def close(self, ok: bool) -> None:
        hw, ctx = self.hw, self.run.ctx
        self.wall = self.run.elapsed()
        if not ok:
            hw.stop_all()
        try:
            if self.parts.logger is not None and hw.is_open:
                self.parts.diagram.ForcedPublish(ctx)
        except Exception:
            pass
        self.final = _hardware_state(hw, ctx)
        if not ok:
            time.sleep(0.3)
            self.final = _hardware_state(hw, ctx)
        self.link = _link_counts(hw)
        if self.cause is None:
            try:
                self.cause = hw.first_fault(ctx)
            except Exception:
                self.cause = None
        hw.close()
        self.ok = bool(ok and self.cause is None)

    def fault_text(self, status) -> str:
        fault = status.fault if status is not None else ""
        if self.interrupted:
            fault = (fault + "; " if fault else "") + "interrupted by the user (Ctrl-C): Stop sent to the stages"
        elif status is None:
            fault = fault or "the job did not start"
        if self.cause is not None:  # the device's own failure is the headline; the controller's view follows
            fault = f"hardware fault; cause: {self.cause}" + (f"; the controller: {fault}" if fault else "")
        return fault

    def section(self, realtime_rate: float, **extra) -> dict:
        hw, ctx, cause = self.hw, self.run.ctx, self.cause
        return {
            "urls": hw.urls,
            "emulated_truth": hw.truth is not None,
            **extra,
            "preflight": self.checks,
            "cause": str(cause) if cause is not None else "",
            "cause_detected_monotonic_s": cause.wall_time if cause is not None else None,
            "all_faults": [str(f) for f in _safe_faults(hw, ctx)],
            "stages_final": self.final,
            "zaber_link": self.link,
            "realtime": {"target_rate": realtime_rate, "sim_time_s": ctx.get_time(), "wall_time_s": self.wall,
                         "achieved_rate": ctx.get_time() / self.wall if self.wall > 0 else math.nan,
                         **hw.lasers.timing.summary()},
            "warnings": hw.warnings(),
        }


_PREFLIGHT_SAMPLES = 75  # laser samples averaged for the pre-flight checks (0.1 s at 750 Hz)


def _position_now(chain, device: int, attempts: int = 3) -> float:
    """A fresh position query [m from home] (a query lost on a busy line is asked again)."""
    for k in range(attempts):
        try:
            return chain.position(device, timeout=1.0)
        except (ZaberError, TimeoutError):
            if k == attempts - 1:
                raise
            time.sleep(0.05)
    return math.nan


def _status_now(chain, device: int) -> int | None:
    try:
        return chain.status(device, timeout=1.0)
    except (ZaberError, TimeoutError):
        return None


def _laser_means(hw, n: int, timeout: float = 1.5) -> np.ndarray:
    """Mean of ``n`` fresh samples per laser [m from the start of the range]; NaN where none is valid."""
    sensors = hw.lasers.array.sensors
    c0 = [s.latest().count for s in sensors]
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and min(s.latest().count - c for s, c in zip(sensors, c0)) < n:
        time.sleep(0.005)
    out = []
    for s in sensors:
        _, v = s.recent(n)
        d = s.config.conversion.to_distance_m(v) if len(v) else np.array([np.nan])
        d = np.asarray(d, float)
        out.append(float(np.nanmean(d)) if np.any(np.isfinite(d)) else math.nan)
    return np.array(out)


def _open_fault(e):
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
    """Per stage, as the driver knows it: answering (its last request was answered in time; a
    device that replied with an error or reports a stall answers), idle (its last status says it is
    not moving: idle, or stalled, which the device stops itself), position [mm], its latched fault."""
    out = {}
    try:
        snap = hw.motors.chain.latest()
    except Exception:
        return out
    now = time.monotonic()
    for i, s in enumerate(snap.stages):
        out["abc"[i]] = {"answering": bool(s.alive),
                         "idle": bool(s.alive and s.status in (0, 13) and (not s.busy or s.status == 13)),
                         "fault": str(s.fault) if s.fault is not None else "",
                         "z_mm": (hw.motors.z_min + s.position_m) * 1e3 if math.isfinite(s.position_m) else None,
                         "last_reply_age_s": now - s.last_reply_time if math.isfinite(s.last_reply_time) else None}
    return out


def _link_counts(hw) -> dict:
    """The Zaber link's error counts: per stage the requests sent again (retries) and the corrupt
    frames whose device byte names it; for the chain every frame error (a frame whose device byte
    is itself corrupt belongs to no stage) and the replies that matched no request."""
    try:
        snap = hw.motors.chain.latest()
    except Exception:
        return {}
    return {"stages": {"abc"[i]: {"retries": int(s.retries), "frame_errors": int(s.frame_errors)}
                       for i, s in enumerate(snap.stages)},
            "retries": int(snap.retries), "frame_errors": int(snap.frame_errors),
            "unmatched_replies": int(snap.unmatched_replies)}


def _with_urls(scenario, urls):
    if not urls:
        return scenario
    sc = copy.deepcopy(scenario)
    sc.hardware = {**(sc.hardware or {}), **{k: v for k, v in urls.items() if v}}
    return sc


def _points_on_disk(out: Path, jobspec):
    """The points in ``out``'s points.csv and positioning.csv (those of earlier runs included)."""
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
    pf = h.get("preflight") or {}
    if pf.get("homing"):
        lines.append(f"homing: {pf['homing']['order']}; checked: " + "; ".join(pf["homing"]["checked"]))
    if pf.get("consistency"):
        c = pf["consistency"]
        lines.append(f"setup check (lasers against stages and kinematics): chi-square {c['chi2']:.2f} "
                     f"({'ok' if c['ok'] else 'REFUSED'}, limit {c['threshold']:.1f})")
    if h.get("stages_final"):
        lines.append("stages at the end: " + "; ".join(
            f"{k}: {'answering' if v['answering'] else 'NOT ANSWERING'}, {'idle' if v['idle'] else 'moving'}, "
            f"z {v['z_mm']:.4f} mm" if v["z_mm"] is not None else f"{k}: no position"
            for k, v in h["stages_final"].items()))
    zl = h.get("zaber_link") or {}
    if zl:
        lines.append(f"Zaber link: {zl['retries']} request(s) sent again, {zl['frame_errors']} corrupt frame(s), "
                     f"{zl['unmatched_replies']} unmatched repl(ies); per stage " + "; ".join(
                         f"{k}: {v['retries']} retries, {v['frame_errors']} frame errors"
                         for k, v in zl["stages"].items()))
    for w in h.get("manifest_warnings", ()):
        lines.append(f"warning: {w}")
    if h.get("stages_unconfirmed"):
        lines.append("motors stopped: NOT confirmed for stage(s) " + ", ".join(h["stages_unconfirmed"])
                     + " (no idle reply from them; check the machine before touching it)")
    if rt:
        lines.append(f"real time: achieved rate {rt.get('achieved_rate', float('nan')):.4f} "
                     f"(target {rt.get('target_rate')}), worst lateness of the 750 Hz events "
                     f"{rt.get('worst_lateness_s', float('nan')) * 1e3:.2f} ms over {rt.get('events')} events")
    return lines
