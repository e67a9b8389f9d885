"""The panel's operator actions on the one executor, and the state the page reads (SI inside, mm on the page).

``Panel(machine)`` wraps a live machine (``diagrams.live_machine.SimMachine`` or
anything with its interface: ``put``, ``wait``, ``snapshot``, ``add_listener``,
``alive``, ``machine``, ``scenario``). Every action puts executor commands
(``systems/commands.py``) on the machine's queue, so the panel adds no second way
to move the machine; none blocks (waits run on worker threads), so actions may be
called from any thread, the simulator's too (Meshcat buttons). Each action returns
``(ok, message)``; a refused action moves nothing and its message says why
(the value, the limit, or the state: moving, faulted, program running).

Coordinates on the page: the machine frame (BUILD.md "Frames and units") in mm;
the tip is the stylus ball centre. ``Panel.state()`` is the JSON the page polls.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from systems import commands as C

MOVING_MODES = ("TRANSIT", "POSITION", "APPROACH", "STOPPING", "BACKOFF", "TOUCH", "READ", "RETRACT", "RELEASE",
                "HALT", "INIT")
JOG_STEPS_MM = (0.01, 0.1, 1.0, 5.0, 10.0)  # offered step sizes [mm]
AXES = {"x": 0, "y": 1, "z": 2}
PROGRAM_DIR = Path(__file__).resolve().parent.parent / "programs"
MOTION_TIMEOUT = 900.0  # wall seconds one command may take before the panel gives up on it [s]


def example_programs() -> list[str]:
    """Names of the example programs (``diagrams/programs/*.yaml``)."""
    return sorted(p.stem for p in PROGRAM_DIR.glob("*.yaml"))


def parse_number(text, what: str) -> float:
    """``text`` as a finite float; a ValueError names ``what`` and the value."""
    try:
        v = float(str(text).strip())
    except (TypeError, ValueError):
        raise ValueError(f"{what} = {str(text)!r}: not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} = {str(text)!r}: not a finite number")
    return v


@dataclass
class FeatureLive:
    """One feature of a running program: its plan, the points measured so far and the fit once complete."""
    name: str
    kind: str
    inside: bool
    normals: np.ndarray  # (N, 3) outward normals as planned
    contacts: np.ndarray  # (N, 3) nominal ball centres [m]
    measured: dict = field(default_factory=dict)  # point index -> (tip (3,), cov (3, 3)) [m, m^2]
    fit: object = None  # analysis.fits.FeatureFit of the surface (ball radius compensated)
    problem: str = ""


@dataclass
class ProgramLive:
    name: str
    state: str = "running"  # running | done | stopped | failed
    message: str = ""
    features: list = field(default_factory=list)
    n_total: int = 0
    n_done: int = 0
    evaluations: list = field(default_factory=list)  # dicts for the page
    t_start: float = 0.0  # wall [s]


class Panel:
    """Operator actions and readouts over one live machine (see the module docstring).

    A closed browser stops what the panel started; the server stays up. Two signs:
    a page holds the connection ``GET /api/alive`` open while it lives (the
    browser closes it when the page or the browser goes; a hidden tab keeps it,
    however much its timers are throttled): when the last one closes, Stop. With
    no such connection open, no request from any page for ``client_timeout`` s
    (a client without the stream, or a page whose stream could not open) stops too.
    """

    def __init__(self, machine, client_timeout: float = 3.0, log=None):
        self.m = machine
        self.log = log or (lambda msg: None)
        self.client_timeout = float(client_timeout)
        self.mach = machine.machine
        self.job = machine.scenario.job
        self.centre = np.asarray(self.mach.envelope_centre, float)
        self.half = 0.5 * float(self.mach.envelope_size)
        self.ball_radius = float(self.mach.probe.stylus_ball_radius)
        self._lock = threading.RLock()
        self._active: dict[int, str] = {}  # command id -> what the operator asked (in flight)
        self._program: ProgramLive | None = None
        self._program_thread: threading.Thread | None = None
        self._program_cancel = threading.Event()
        self._messages: deque = deque(maxlen=12)
        self._last_client = None  # monotonic time of the last page request
        self._stopped_for_no_client = False
        self._streams = 0  # open GET /api/alive connections (live pages)
        self.last_fault = None  # {"reason", "t"}: the last fault seen, kept after Clear fault
        self.last_stop = None  # {"wall": monotonic [s], "t": simulated time [s]} of the last Stop sent
        self._rate = deque(maxlen=200)  # (wall, sim t) per snapshot, for the achieved real-time factor
        self._n_snap = 0
        self.scene = None  # diagrams.panel.scene.SceneDrawer, if any
        self._watch = threading.Thread(target=self._watchdog, name="panel-watchdog", daemon=True)
        self._closed = threading.Event()
        machine.add_listener(self._on_snapshot)
        self._watch.start()

    # ---------------------------------------------------------------- life
    def close(self):
        self._closed.set()
        self._program_cancel.set()
        self.m.remove_listener(self._on_snapshot)

    def note_client(self):
        """A page asked for something: the browser is there."""
        self._last_client = time.monotonic()
        self._stopped_for_no_client = False

    def stream_opened(self):
        """A page opened its ``/api/alive`` connection."""
        with self._lock:
            self._streams += 1
        self.note_client()

    def stream_closed(self):
        """A page's ``/api/alive`` connection closed: with none left, stop what is moving."""
        with self._lock:
            self._streams -= 1
            left = self._streams
        self.note_client()  # the request-timeout watchdog starts counting from here
        if left == 0 and not self._closed.is_set() and self.busy_reason():
            self.stop(source="the page's connection closed (browser closed)")

    @property
    def pages_connected(self) -> int:
        """Open ``/api/alive`` connections."""
        return self._streams

    def _watchdog(self):
        while not self._closed.wait(0.25):
            last = self._last_client
            if last is None or self._stopped_for_no_client or self._streams > 0:
                continue
            if time.monotonic() - last > self.client_timeout:
                self._stopped_for_no_client = True
                if self.busy_reason():
                    self.stop(source="no page connected for "
                                     f"{self.client_timeout:.0f} s (browser closed)")

    def _say(self, text: str, level: str = "info"):
        self._messages.append({"t": time.time(), "level": level, "text": text})
        self.log(text)

    # ---------------------------------------------------------------- simulator thread
    def _on_snapshot(self, snap):
        """Listener (simulator thread): the rate window and the last fault."""
        self._rate.append((time.monotonic(), float(snap.t)))
        self._n_snap += 1
        lf = self.last_fault
        if snap.fault:
            if lf is None or not lf["active"] or lf["reason"] != snap.fault:
                self.last_fault = {"reason": snap.fault, "t": float(snap.t), "active": True}
        elif lf is not None and lf["active"]:  # cleared (Clear fault): the reason stays, marked cleared
            self.last_fault = {**lf, "active": False}

    # ---------------------------------------------------------------- rates
    def rates(self) -> dict:
        """Achieved real-time factor (sim s per wall s) and snapshot rate [Hz] over the last ~2 s."""
        r = list(self._rate)
        if len(r) < 2:
            return {"rtf": math.nan, "snapshot_hz": math.nan}
        now = r[-1][0]
        w = [x for x in r if now - x[0] <= 2.0] or r[-2:]
        if len(w) < 2:
            w = r[-2:]
        dw = w[-1][0] - w[0][0]
        ds = w[-1][1] - w[0][1]
        return {"rtf": ds / dw if dw > 0 else math.nan, "snapshot_hz": (len(w) - 1) / dw if dw > 0 else math.nan}

    # ---------------------------------------------------------------- state
    def busy_reason(self) -> str:
        """Why a motion cannot start now ('' = it can)."""
        snap = self.m.snapshot()
        if not self.m.alive:
            return "the simulation is not running"
        p = self._program
        if p is not None and p.state == "running":
            return f"program {p.name} is running ({p.n_done}/{p.n_total} points): Stop it first"
        with self._lock:
            active = dict(self._active)
        if active:
            cid, what = next(iter(active.items()))
            return f"moving ({what}, command {cid}): wait for it or Stop"
        if snap.mode == "FAULT":
            return f"faulted ({snap.fault or 'no reason given'}): Clear fault first"
        if snap.mode in MOVING_MODES:
            return f"the executor is busy ({snap.mode}): wait or Stop"
        return ""

    def reasons(self) -> dict:
        """For each control, why it cannot act now ('' = it can)."""
        busy = self.busy_reason()
        snap = self.m.snapshot()
        clear = "" if snap.mode == "FAULT" else "no fault to clear"
        if not self.m.alive:
            clear = "the simulation is not running"
        return {"home": busy, "jog": busy, "goto": busy, "ptmeas": busy, "program": busy, "clear": clear,
                "stop": ""}

    def state(self) -> dict:
        """Everything the page shows, JSON-ready (mm, um, s)."""
        snap = self.m.snapshot()

        def mm(v):
            a = np.asarray(v, float) * 1e3
            return [None if not math.isfinite(x) else float(x) for x in a]

        def codes(v):
            a = np.asarray(v, float)
            return None if not np.any(np.isfinite(a)) else [None if not math.isfinite(x) else float(x) for x in a]

        pts = []
        for p in snap.points:
            cov = np.asarray(p.cov, float)
            sig = np.sqrt(np.clip(np.diag(cov), 0, None)) * 1e6 if cov.shape == (3, 3) else np.full(3, np.nan)
            pts.append({"n": int(p.index) + 1, "tip_mm": mm(p.tip), "sigma_um": [float(s) for s in sig],
                        "direction": [float(v) for v in np.asarray(p.direction, float)], "t": float(p.t)})
        prog = self._program
        rates = self.rates()
        st = {
            "t": float(snap.t), "mode": snap.mode, "fault": snap.fault, "idle": bool(snap.idle),
            "tip_mm": mm(snap.tip), "tip_estimated": bool(snap.tip_estimated), "true_tip_mm": mm(snap.true_tip),
            "stages_mm": mm(snap.z_reported),
            "last_fault": None if self.last_fault is None else dict(self.last_fault),
            "stage_status": codes(snap.stage_status),
            "lasers_mm": None if not np.any(np.isfinite(np.asarray(snap.lasers, float))) else mm(snap.lasers),
            "laser_status": codes(snap.laser_status), "probe_triggered": snap.probe_triggered,
            "probe_overtravel": snap.probe_overtravel, "pages_connected": self._streams,
            "rtf": None if not math.isfinite(rates["rtf"]) else rates["rtf"],
            "snapshot_hz": None if not math.isfinite(rates["snapshot_hz"]) else rates["snapshot_hz"],
            "reasons": self.reasons(), "points": pts,
            "messages": list(self._messages),
            "program": None if prog is None else {
                "name": prog.name, "state": prog.state, "message": prog.message, "n_done": prog.n_done,
                "n_total": prog.n_total, "evaluations": prog.evaluations,
                "features": [feature_summary(f) for f in prog.features]},
            "envelope": {"centre_mm": mm(self.centre), "half_mm": self.half * 1e3},
            "ball_radius_mm": self.ball_radius * 1e3,
            "programs": example_programs(), "jog_steps_mm": list(JOG_STEPS_MM),
            "meshcat_url": self.scene.url if self.scene is not None else None,
            "scene_note": self.scene.note if self.scene is not None else "no 3D view",
            "ellipsoid_scale": self.scene.scale if self.scene is not None else None,
            "hardware": bool(getattr(self.m, "hardware", False)),
        }
        return st

    # ---------------------------------------------------------------- checks
    def _check_envelope(self, p, what: str):
        d = (np.asarray(p, float) - self.centre)
        if np.any(np.abs(d) > self.half + 1e-9):
            lo, hi = (self.centre - self.half) * 1e3, (self.centre + self.half) * 1e3
            bounds = ", ".join(f"{a} in [{lo[i]:.3f}, {hi[i]:.3f}]" for i, a in enumerate("xyz"))
            raise ValueError(f"{what} ({', '.join(f'{v * 1e3:.4f}' for v in p)}) mm is outside the work "
                             f"envelope: {bounds} mm")

    def _can_move(self):
        why = self.busy_reason()
        if why:
            raise RuntimeError(why)

    def _send(self, command, what: str):
        c = self.m.put(command)
        with self._lock:
            self._active[c.id] = what
        threading.Thread(target=self._await, args=(c.id, what), name="panel-wait", daemon=True).start()
        self._say(f"{what}: sent (command {c.id})")
        return c

    def _await(self, cid: int, what: str):
        ev = self.m.wait(cid, MOTION_TIMEOUT)
        with self._lock:
            self._active.pop(cid, None)
        if ev is None:
            self._say(f"{what}: no answer from the executor (command {cid})", "error")
        elif ev.status == C.FAILED:
            self._say(f"{what}: failed: {ev.reason}", "error")
        else:
            extra = ""
            if ev.point >= 0:
                pts = self.m.snapshot().points
                if ev.point < len(pts):
                    extra = " at (" + ", ".join(f"{v * 1e3:.4f}" for v in pts[ev.point].tip) + ") mm"
            self._say(f"{what}: done{extra}")

    def _guard(self, fn, *a):
        """Run an action; (ok, message)."""
        try:
            msg = fn(*a)
            return True, msg
        except (ValueError, RuntimeError, FileNotFoundError) as e:
            self._say(str(e), "error")
            return False, str(e)

    # ---------------------------------------------------------------- actions
    def home(self):
        def go():
            self._can_move()
            self._send(C.Home(), "Home")
            return "Home: moving to the park pose"
        return self._guard(go)

    def jog(self, axis, step_mm):
        def go():
            if str(axis).lower() not in AXES:
                raise ValueError(f"jog axis {axis!r}: use x, y or z")
            s = parse_number(step_mm, "jog step [mm]")
            if not 0 < abs(s) <= 20.0:
                raise ValueError(f"jog step {s!r} mm: must be non-zero and at most 20 mm")
            self._can_move()
            here = np.asarray(self.m.snapshot().tip, float)
            if not np.all(np.isfinite(here)):
                raise RuntimeError("the tip position is unknown: Home first")
            goal = here.copy()
            goal[AXES[str(axis).lower()]] += s * 1e-3
            self._check_envelope(goal, f"jog {axis}{s:+g} mm to")
            self._send(C.GoTo(tip=tuple(map(float, goal))), f"jog {axis}{s:+g} mm")
            return f"jog {axis} {s:+g} mm"
        return self._guard(go)

    def goto(self, x, y, z):
        def go():
            goal = np.array([parse_number(v, f"GoTo {a} [mm]") for v, a in zip((x, y, z), "xyz")]) * 1e-3
            self._check_envelope(goal, "GoTo")
            self._can_move()
            self._send(C.GoTo(tip=tuple(map(float, goal))),
                       "GoTo (" + ", ".join(f"{v * 1e3:.4f}" for v in goal) + ") mm")
            return "GoTo sent"
        return self._guard(go)

    def ptmeas(self, direction, distance_mm=None):
        """Probe from the tip along ``direction`` ('-z', '+x', ... or 'i,j,k'); the surface expected
        ``distance_mm`` ahead (default: the approach distance); the search runs the overrun beyond."""
        def go():
            d = parse_direction(direction)
            dist = self.job.approach_distance if distance_mm in (None, "") else \
                parse_number(distance_mm, "PtMeas distance [mm]") * 1e-3
            if not 0 < dist <= 0.05:
                raise ValueError(f"PtMeas distance {dist * 1e3:g} mm: must be in (0, 50] mm")
            self._can_move()
            here = np.asarray(self.m.snapshot().tip, float)
            if not np.all(np.isfinite(here)):
                raise RuntimeError("the tip position is unknown: Home first")
            nominal = here + dist * d
            self._check_envelope(nominal, "PtMeas nominal contact")
            self._check_envelope(nominal + self.job.approach_overrun * d, "PtMeas search end")
            self._send(C.PtMeas(nominal=tuple(map(float, nominal)), direction=tuple(map(float, d))),
                       f"PtMeas along ({', '.join(f'{v:.3f}' for v in d)})")
            return "PtMeas sent"
        return self._guard(go)

    def stop(self, source: str = "the Stop control"):
        """Stop the stages now (executor Stop, ahead of its queue) and end a running program. Always acts."""
        self._program_cancel.set()
        self.m.put(C.Stop())
        self.last_stop = {"wall": time.monotonic(), "t": float(self.m.snapshot().t)}
        self._say(f"STOP ({source})", "warn")
        return True, "stopped"

    def clear_fault(self):
        def go():
            snap = self.m.snapshot()
            if snap.mode != "FAULT":
                raise RuntimeError("no fault to clear")
            self._send(C.ClearFault(), "Clear fault")
            return "clearing the fault"
        return self._guard(go)

    # ---------------------------------------------------------------- programs
    def run_program(self, name_or_path: str):
        """Run an example program (by name) or a program file on the executor, fitting features as points arrive."""
        def go():
            from diagrams.program import check_reachable, load_program, plan_features, validate_program

            text = str(name_or_path or "").strip()
            if not text:
                raise ValueError("program: give an example name or a file path")
            path = PROGRAM_DIR / f"{text}.yaml" if "/" not in text and not text.endswith(".yaml") else Path(text)
            if not path.is_file():
                raise FileNotFoundError(f"program {text!r}: no such example ({', '.join(example_programs())}) "
                                        f"or file (looked for {path.resolve()} on the panel's computer)")
            program = validate_program(load_program(path))
            self._check_part(program)
            plans = plan_features(program, self.ball_radius)
            self._can_move()
            z0 = np.asarray(self.m.snapshot().z_reported, float)
            check_reachable(self.mach, self.job, plans, self.m.scenario.workpieces, z0)
            prog = ProgramLive(name=program.name, n_total=sum(len(p.contacts) for p in plans),
                               t_start=time.monotonic())
            prog.features = [FeatureLive(name=p.spec.name, kind=p.spec.kind, inside=p.spec.inside,
                                         normals=p.normals, contacts=p.contacts) for p in plans]
            self._program_cancel.clear()
            self._program = prog
            self._program_thread = threading.Thread(target=self._run_program, args=(program, plans, prog),
                                                    name="panel-program", daemon=True)
            self._program_thread.start()
            self._say(f"program {program.name}: {prog.n_total} points")
            return f"program {program.name} started"
        return self._guard(go)

    def _check_part(self, program):
        """The program's workpieces must be the ones on the table (the simulation's truth)."""
        from diagrams.program import placed_workpieces

        table = {w.name: w for w in self.m.scenario.workpieces}
        for w in placed_workpieces(program.part):
            t = table.get(w.name)
            if t is None or t.kind != w.kind or not np.allclose(t.position, w.position, atol=1e-6):
                have = ", ".join(f"{x.name} ({x.kind})" for x in table.values()) or "nothing"
                raise ValueError(f"program {program.name}: its workpiece {w.name!r} ({w.kind} at "
                                 f"{np.round(np.asarray(w.position) * 1e3, 3).tolist()} mm) is not on the table "
                                 f"(the table holds {have}); start the panel with --part {program.name}")

    def _run_program(self, program, plans, prog: ProgramLive):
        from diagrams.program_run import _frame_from, _nominal_frame, _transform, evaluate, fit_feature

        al = program.part.alignment
        datums = [al.primary, al.secondary, al.tertiary] if al.method else []
        order = [i for i, fp in enumerate(plans) if fp.spec.name in datums] + \
                [i for i, fp in enumerate(plans) if fp.spec.name not in datums]
        phase1 = [i for i in order if plans[i].spec.name in datums or not datums]
        rest = [i for i in order if datums and plans[i].spec.name not in datums]
        rb_fit = self.job.effective_ball_radius if self.job.effective_ball_radius > 0 else self.ball_radius

        def send(indices, transform=None):
            sent = []
            for i in indices:
                c, d = plans[i].contacts, plans[i].directions
                if transform is not None:
                    c, d = transform(c, d)
                for k in range(len(c)):
                    cmd = self.m.put(C.PtMeas(nominal=tuple(map(float, c[k])), direction=tuple(map(float, d[k]))))
                    sent.append((cmd.id, i, k))
            return sent

        def collect(sent) -> bool:
            for cid, i, k in sent:
                while True:
                    if self._program_cancel.is_set():
                        return False
                    ev = self.m.wait(cid, 0.2)
                    if ev is not None:
                        break
                    if not self.m.alive:
                        prog.message = "the simulation ended"
                        return False
                if ev.status == C.FAILED:
                    prog.message = f"point {prog.n_done + 1}: {ev.reason}"
                    return False
                pts = self.m.snapshot().points
                p = pts[ev.point]
                f = prog.features[i]
                f.measured[k] = (np.asarray(p.tip, float), np.asarray(p.cov, float))
                prog.n_done += 1
                if len(f.measured) == len(f.contacts):
                    ks = sorted(f.measured)
                    try:
                        f.fit = fit_feature(f.kind, np.array([f.measured[j][0] for j in ks]),
                                            np.array([f.measured[j][1] for j in ks]), f.normals[ks], f.inside,
                                            rb_fit)
                    except (ValueError, np.linalg.LinAlgError) as exc:
                        f.problem = f"fit failed: {exc}"
            return True

        try:
            ok = collect(send(phase1))
            if ok and rest:
                res = {f.name: _as_result(f) for f in prog.features}
                T = _transform(_nominal_frame(program, plans, self.ball_radius), _frame_from(program, res))
                ok = collect(send(rest, T))
            if not ok:
                if self._program_cancel.is_set():
                    prog.state, prog.message = "stopped", prog.message or "stopped by the operator"
                else:
                    prog.state = "failed"
                self._say(f"program {prog.name}: {prog.state}: {prog.message}", "warn")
                return
            res = {f.name: _as_result(f) for f in prog.features}
            frame = _frame_from(program, res) if al.method else _nominal_frame(program)
            for e in evaluate(program, res, frame):
                scale = 1e3 if e.unit == "m" else 180.0 / math.pi
                prog.evaluations.append({
                    "name": e.name, "kind": e.kind, "unit": "mm" if e.unit == "m" else "deg",
                    "value": None if not math.isfinite(e.value) else e.value * scale,
                    "u": None if not math.isfinite(e.u) else e.u * scale, "verdict": e.verdict,
                    "problem": e.problem})
            prog.state = "done"
            prog.message = f"{prog.n_done} points in {time.monotonic() - prog.t_start:.1f} s"
            self._say(f"program {prog.name}: done ({prog.message})")
        except Exception as exc:  # the panel must survive a bug in a program run
            prog.state, prog.message = "failed", f"{type(exc).__name__}: {exc}"
            self._say(f"program {prog.name}: {prog.message}", "error")

    def program(self) -> ProgramLive | None:
        return self._program

    def fitted_features(self) -> list:
        """(name, kind, FeatureFit, inside) of the running or last program's fitted features."""
        p = self._program
        return [] if p is None else [(f.name, f.kind, f.fit, f.inside) for f in p.features if f.fit is not None]


def _as_result(f: FeatureLive):
    """A FeatureLive as program_run's FeatureResult (for its frame and evaluation functions)."""
    from diagrams.program_run import FeatureResult

    ks = sorted(f.measured)
    r = FeatureResult(name=f.name, kind=f.kind, inside=f.inside, surface_nominal=f.contacts, normals=f.normals[ks])
    r.measured = np.array([f.measured[k][0] for k in ks]).reshape(-1, 3)
    r.cov = np.array([f.measured[k][1] for k in ks]).reshape(-1, 3, 3)
    r.fit = f.fit
    return r


def feature_summary(f: FeatureLive) -> dict:
    d = {"name": f.name, "kind": f.kind, "points": len(f.measured), "planned": len(f.contacts),
         "problem": f.problem}
    if f.fit is not None:
        d["position_mm"] = [float(v) * 1e3 for v in f.fit.point]
        d["radius_mm"] = None if not math.isfinite(f.fit.radius) else float(f.fit.radius) * 1e3
        d["form_um"] = float(f.fit.form) * 1e6
    return d


def parse_direction(text) -> np.ndarray:
    """'-z', '+x', 'x' or 'i, j, k' as a unit vector; a ValueError names the value."""
    s = str(text).strip().lower().replace(" ", "")
    if s in ("x", "y", "z", "+x", "+y", "+z", "-x", "-y", "-z"):
        v = np.zeros(3)
        v[AXES[s[-1]]] = -1.0 if s.startswith("-") else 1.0
        return v
    parts = s.split(",")
    if len(parts) != 3:
        raise ValueError(f"PtMeas direction {str(text)!r}: use +x, -x, +y, -y, +z, -z or i, j, k")
    v = np.array([parse_number(p, f"PtMeas direction {'ijk'[n]}") for n, p in enumerate(parts)])
    n = float(np.linalg.norm(v))
    if not n > 1e-9:
        raise ValueError(f"PtMeas direction {str(text)!r}: the vector is zero")
    return v / n
