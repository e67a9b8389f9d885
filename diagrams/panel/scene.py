"""The panel's 3-D view: Drake's Meshcat, drawn from the simulator thread (SI units, machine frame).

``SceneDrawer(machine, panel)`` is a live-machine listener: every call runs on the
simulator thread, the thread that owns the Meshcat (Meshcat methods must be
called from it). On the multibody twin (``scenario.meshcat``) it uses the
station's Meshcat, where Drake's MeshcatVisualizer draws the MultibodyPlant with
its workpieces; elsewhere (kinematic plant, hardware station) it creates a
Meshcat itself on that thread and draws the machine as the replay does (tip,
pivots, beams from the reported stage heights) and the scenario's workpieces.
On top: the work envelope's edges, each measured point with its uncertainty
ellipsoid (2 sigma, magnified ``scale`` times: fixed at the first point so that its
largest semi-axis draws about 1.5 mm, rounded to 1, 2 or 5 x 10^n), the fitted features of
the running program, the camera framed on the envelope (target at its centre),
the ground grid off, and Meshcat buttons (Stop on Escape, Home, Clear fault) that
call the same panel actions as the page.
"""
from __future__ import annotations

import math

import numpy as np

from analysis import kinematics as K
from diagrams.job_report import frame_view

MAX_SCALE = 1e4  # at most 1 um -> 10 mm (ideal components have ~zero covariance) [-]
ELLIPSOID_DRAWN = 2.0e-3  # the first point's largest 2-sigma semi-axis is drawn this long [m]
POINT_RADIUS = 1.0e-3  # drawn radius of a measured ball centre: ~6 px across at the panel's camera [m]
CAMERA_OFFSET = (0.7, -1.05, 0.6)  # camera - envelope centre, in envelope edges: the envelope fills the view


def nice_scale(x: float) -> float:
    """``x`` rounded down to 1, 2 or 5 times a power of ten (>= 1)."""
    if not x > 1:
        return 1.0
    e = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10 ** e <= x:
            return m * 10 ** e
    return 10 ** e
BUTTONS = (("Stop (Esc)", "Escape"), ("Home", ""), ("Clear fault", ""))


def envelope_edges(machine):
    """(start (3, 12), end (3, 12)) of the work-envelope cube's edges [m]."""
    c = np.asarray(machine.envelope_centre, float)
    h = 0.5 * float(machine.envelope_size)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * h + c
    a, b = [], []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                a.append(corners[i])
                b.append(corners[j])
    return np.array(a).T, np.array(b).T


class SceneDrawer:
    """Live-machine listener drawing the panel's Meshcat scene (see the module docstring)."""

    def __init__(self, machine, panel, ellipsoid_scale: float | None = None):
        self.m = machine
        self.panel = panel
        self.scale = None if ellipsoid_scale is None else float(ellipsoid_scale)  # None: from the first point
        self.meshcat = None
        self.url = None  # set on the simulator thread once the Meshcat exists
        self.note = "starting"
        self.own = False  # True: this drawer created the Meshcat and draws the machine itself
        self._n_points = 0
        self._z_drawn = None  # (stage readings, tip) the machine was last drawn at [m]
        self._fits_drawn: set = set()
        self._program_drawn = None
        self._clicks = {}
        self.error = ""
        self._closed = False
        panel.scene = self
        machine.add_listener(self)

    def close(self):
        """No more drawing (the Meshcat itself is dropped on the simulator thread, RunningPanel.close)."""
        self._closed = True
        self.m.remove_listener(self)

    # ---------------------------------------------------------------- listener (simulator thread)
    def __call__(self, snap):
        if self._closed:
            return
        try:
            if self.meshcat is None:
                self._setup()
            self._draw(snap)
            self._poll_buttons()
        except Exception as exc:  # drawing must never stop the machine; say what went wrong once
            if not self.error:
                self.error = f"{type(exc).__name__}: {exc}"
                self.note = f"3D view failed: {self.error}"
                self.panel.log(self.note)

    def _setup(self):
        from pydrake.geometry import Meshcat, Rgba

        mach = self.m.machine
        parts = getattr(self.m, "parts", None)
        station = getattr(parts, "station", None)
        mc = None
        if station is not None and hasattr(station, "parts"):
            mc = station.parts.get("meshcat") if isinstance(station.parts, dict) else None
        if mc is None:
            mc = Meshcat()
            self.own = True
            self.note = "machine drawn from the reported stage heights (no MultibodyPlant scene)"
            self._draw_workpieces(mc)
        else:
            self.note = "Drake MeshcatVisualizer: the MultibodyPlant with its workpieces"
        self.meshcat = mc
        frame_view(mc, mach)  # grid and axes off, target on the envelope centre; then closer than the replay
        c = np.asarray(mach.envelope_centre, float)
        mc.SetCameraPose(c + float(mach.envelope_size) * np.asarray(CAMERA_OFFSET), c)
        a, b = envelope_edges(mach)
        mc.SetLineSegments("panel/envelope", a, b, 1.0, Rgba(0.2, 0.4, 0.9, 1.0))
        for name, key in BUTTONS:
            mc.AddButton(name, key)
            self._clicks[name] = 0
        if self.own:
            from pydrake.geometry import Cylinder, Sphere

            mc.SetObject("panel/machine/tip", Sphere(mach.probe.stylus_ball_radius), Rgba(0.9, 0.2, 0.1, 1.0))
            beam = float(mach.leg_max) + 0.02
            for i in range(3):
                mc.SetObject(f"panel/machine/pivot/{i}", Sphere(0.006), Rgba(0.2, 0.2, 0.8, 1.0))
                mc.SetObject(f"panel/machine/beam/{i}", Cylinder(0.003, beam), Rgba(0.6, 0.6, 0.6, 1.0))
        self.url = mc.web_url()

    def _draw_workpieces(self, mc):
        from pydrake.geometry import Box, Cylinder, Rgba, Sphere
        from pydrake.math import RigidTransform

        grey = Rgba(0.7, 0.7, 0.75, 0.8)
        for w in self.m.scenario.workpieces:
            p = np.asarray(w.position, float)
            path = f"panel/workpieces/{w.name}"
            if w.kind == "sphere":
                mc.SetObject(path, Sphere(w.radius), grey)
            elif w.kind in ("block", "plane", "bore"):
                mc.SetObject(path, Box(*w.size), grey)
            elif w.kind == "ring":
                mc.SetObject(path, Cylinder(0.5 * w.size[0], w.size[2]), grey)
            elif w.kind == "cylinder":
                mc.SetObject(path, Cylinder(w.radius, w.size[2]), grey)
            else:
                continue
            mc.SetTransform(path, RigidTransform(p))

    def _draw(self, snap):
        from pydrake.geometry import Ellipsoid, Rgba, Sphere
        from pydrake.math import RigidTransform, RotationMatrix

        mc = self.meshcat
        key = np.concatenate([np.asarray(snap.z_reported, float), np.asarray(snap.tip, float)])
        moved = self._z_drawn is None or not np.array_equal(key, self._z_drawn)
        if self.own and moved and np.all(np.isfinite(key)):  # at rest nothing is sent: the browser need not redraw
            self._z_drawn = key
            mach = self.m.machine
            tip = np.asarray(snap.tip, float)
            P = K.pivot_points(mach, np.asarray(snap.z_reported, float)[None])[0]
            beam = float(mach.leg_max) + 0.02
            mc.SetTransform("panel/machine/tip", RigidTransform(tip))
            for i in range(3):
                mc.SetTransform(f"panel/machine/pivot/{i}", RigidTransform(P[i]))
                u = (P[i] - tip) / np.linalg.norm(P[i] - tip)
                mc.SetTransform(f"panel/machine/beam/{i}",
                                RigidTransform(RotationMatrix.MakeFromOneVector(u, 2), tip + 0.5 * beam * u))
        pts = snap.points
        for p in pts[self._n_points:]:
            i = int(p.index)
            tip = np.asarray(p.tip, float)
            mc.SetObject(f"panel/points/{i}/centre", Sphere(POINT_RADIUS), Rgba(0.0, 0.8, 0.1, 1.0))
            mc.SetTransform(f"panel/points/{i}/centre", RigidTransform(tip))
            cov = np.asarray(p.cov, float)
            if cov.shape == (3, 3) and np.all(np.isfinite(cov)):
                w, V = np.linalg.eigh(0.5 * (cov + cov.T))
                if self.scale is None:
                    big = 2.0 * math.sqrt(max(float(w.max()), 0.0))
                    self.scale = min(nice_scale(ELLIPSOID_DRAWN / big), MAX_SCALE) if big > 0 else MAX_SCALE
                ax = np.maximum(2.0 * np.sqrt(np.clip(w, 0, None)) * self.scale, 5e-5)
                if np.linalg.det(V) < 0:
                    V[:, 0] = -V[:, 0]
                mc.SetObject(f"panel/points/{i}/ellipsoid", Ellipsoid(*ax), Rgba(1.0, 0.6, 0.0, 0.45))
                mc.SetTransform(f"panel/points/{i}/ellipsoid", RigidTransform(RotationMatrix(V), tip))
        self._n_points = len(pts)
        prog = self.panel.program()
        if prog is not self._program_drawn:  # a new program: its old fits go
            mc.Delete("panel/fits")
            self._fits_drawn = set()
            self._program_drawn = prog
        for name, kind, fit, inside in self.panel.fitted_features():
            if name not in self._fits_drawn:
                self._draw_fit(name, kind, fit)
                self._fits_drawn.add(name)

    def _draw_fit(self, name, kind, fit):
        from pydrake.geometry import Box, Cylinder, Rgba, Sphere
        from pydrake.math import RigidTransform, RotationMatrix

        mc = self.meshcat
        col = Rgba(0.2, 0.5, 1.0, 0.35)
        path = f"panel/fits/{name}"
        p = np.asarray(fit.point, float)
        d = None if fit.direction is None else np.asarray(fit.direction, float)
        R = RotationMatrix.MakeFromOneVector(d, 2) if d is not None and np.linalg.norm(d) > 0 else RotationMatrix()
        if kind == "sphere":
            mc.SetObject(path, Sphere(float(fit.radius)), col)
            mc.SetTransform(path, RigidTransform(p))
        elif kind == "circle":
            t = np.linspace(0, 2 * math.pi, 73)
            Rm = R.matrix()
            ring = p[:, None] + float(fit.radius) * (Rm[:, [0]] * np.cos(t) + Rm[:, [1]] * np.sin(t))
            mc.SetLine(path, ring, 3.0, Rgba(0.2, 0.5, 1.0, 1.0))
        elif kind == "cylinder":
            mc.SetObject(path, Cylinder(float(fit.radius), 0.01), col)
            mc.SetTransform(path, RigidTransform(R, p))
        elif kind == "plane":
            mc.SetObject(path, Box(0.02, 0.02, 2e-4), col)
            mc.SetTransform(path, RigidTransform(R, p))
        elif kind == "line":
            seg = np.stack([p - 0.01 * d, p + 0.01 * d], axis=1)
            mc.SetLine(path, seg, 3.0, Rgba(0.2, 0.5, 1.0, 1.0))
        else:
            mc.SetObject(path, Sphere(5e-4), Rgba(0.2, 0.5, 1.0, 1.0))
            mc.SetTransform(path, RigidTransform(p))

    def _poll_buttons(self):
        mc = self.meshcat
        for name, _ in BUTTONS:
            n = mc.GetButtonClicks(name)
            if n > self._clicks.get(name, 0):
                self._clicks[name] = n
                if name.startswith("Stop"):
                    self.panel.stop(source="the Meshcat Stop button")
                elif name == "Home":
                    self.panel.home()
                else:
                    self.panel.clear_fault()
