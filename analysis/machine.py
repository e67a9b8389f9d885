"""Machine description of the tetrahedral micro-CMM (seed 002) and its presets.

Everything is SI (m, rad, s, N). Presets are YAML files in ``analysis/presets``
loaded with Drake's ``yaml_load_typed``; each value carries a comment there
saying where it comes from. ``load_machine(name_or_path)`` accepts a preset name
or a user's YAML file and validates it (a wrong field, an implausible unit or an
impossible geometry is a ``ValueError`` naming the field and the value).

Frames (BUILD.md, Architecture): the machine frame is the frame of the identified pivot
lines (thesis Appendix B-1) translated so that its origin is the centroid of the
three pivot-line points at z = 0; axes parallel to it; z up. Pivot i moves on the
line x_i = g_i + h_i z_i, y_i = m_i + n_i z_i (thesis eqs 10-11), where z_i = s_i + o_i
is its height for the stage reading s_i and the stage's zero offset o_i (0 in the
presets; identified by calibration, drawn for an as-built twin). Everywhere else in
the code "z" (kinematics inputs, reference_heights, stage limits) is the stage reading.
"""


import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PRESET_DIR = Path(__file__).parent / "presets"
LEGS = ("a", "b", "c")


@dataclass
class PivotLine:
    """Line of pivot i in the machine frame: x = g + h z, y = m + n z, z = s + o (s: stage reading)."""

    g: float = 0.0  # x at z = 0 [m]
    h: float = 0.0  # dx/dz [-]
    m: float = 0.0  # y at z = 0 [m]
    n: float = 0.0  # dy/dz [-]
    o: float = 0.0  # stage zero offset: pivot height when the stage reads 0 [m]


@dataclass
class StageSpec:
    """Zaber T-LSR300A linear stage (seed 002 Appendix D-2, DEVICES.md)."""

    z_min: float = -0.150  # lowest pivot height reachable [m]
    z_max: float = 0.150  # highest pivot height reachable [m]
    microstep: float = 0.09921875e-6  # [m]
    max_speed: float = 4e-3  # [m/s]
    max_acceleration: float = 0.05  # [m/s^2] (a setting; not in the datasheet)
    accuracy: float = 90e-6  # unidirectional accuracy [m]
    repeatability: float = 2.5e-6  # [m]
    backlash: float = 5e-6  # datasheet [m]; the thesis measured ~45 um in use
    continuous_thrust: float = 100.0  # [N]
    peak_thrust: float = 300.0  # [N]


@dataclass
class LaserSpec:
    """Distance sensor along each beam (optoNCDT 1302, Appendix D-3)."""

    model: str = "ILD1302-200"
    measuring_range: float = 0.200  # MR [m]; reading r in [0, MR]
    start_of_range: float = 0.060  # SMR, sensor face to r = 0 [m]
    linearity: float = 400e-6  # +- [m]
    resolution_averaged: float = 40e-6  # [m]
    resolution_750hz: float = 100e-6  # [m]
    rate: float = 750.0  # [Hz]
    digital_bits: int = 14


@dataclass
class ProbeSpec:
    """Renishaw TP8 touch-trigger probe (Appendix D-1)."""

    repeatability_2sigma: float = 0.5e-6  # unidirectional, 2 sigma [m]
    pretravel_variation: float = 1e-6  # +- in the xy plane [m]
    stylus_ball_radius: float = 2e-3  # 4 mm ball [m]
    stylus_length: float = 21e-3  # [m]
    overtravel_xy: float = math.radians(22.0)  # [rad]
    overtravel_z: float = 5.5e-3  # at 0.11 N [m]
    trigger_force: float = 0.12  # [N] (0.11-0.13 as set by Renishaw)


@dataclass
class Machine:
    """Geometry and components of one micro-CMM."""

    name: str = ""
    description: str = ""
    pivot_lines: list[PivotLine] = field(default_factory=list)  # a, b, c
    # Angles between beams (rad): beta_ab between beams a and b, etc.
    beta_ab: float = math.radians(68.6)
    beta_bc: float = math.radians(68.6)
    beta_ca: float = math.radians(68.6)
    dead_distance: list[float] = field(default_factory=lambda: [0.29] * 3)  # d_i [m]
    leg_min: float = 0.330  # l_min [m] (thesis Ch. 4.2)
    leg_max: float = 0.500  # l_max [m]
    joint_swing_max: float = math.radians(40.0)  # spherical joint (Ch. 3.3.2) [rad]
    # Reference pose: pivot heights at which the spherical joints are at the
    # centre of their swing (beam directions at this pose are the neutral axes).
    reference_heights: list[float] = field(default_factory=lambda: [0.0] * 3)  # [m]
    envelope_centre: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.35])  # [m]
    envelope_size: float = 0.100  # edge of the work-envelope cube [m]
    stage: StageSpec = field(default_factory=StageSpec)
    laser: LaserSpec = field(default_factory=LaserSpec)
    probe: ProbeSpec = field(default_factory=ProbeSpec)
    # The identification's covariance of the 21 geometric parameters (``analysis.identification.
    # PARAM_NAMES`` order, SI), written by ``microcmm calibrate``; [] = a nominal preset. The task
    # uncertainty of a program run on this preset draws its virtual machines from it.
    geometry_covariance: list[list[float]] = field(default_factory=list)

    # Derived, vectorisation-friendly arrays -------------------------------
    @property
    def G(self) -> np.ndarray:
        """Pivot positions at stage reading 0, shape (3, 3), rows a, b, c [m] (P_i = G_i + s_i H_i)."""
        return np.array([[p.g + p.h * p.o, p.m + p.n * p.o, p.o] for p in self.pivot_lines])

    @property
    def H(self) -> np.ndarray:
        """Pivot-line directions per unit z, rows (h, n, 1)."""
        return np.array([[p.h, p.n, 1.0] for p in self.pivot_lines])

    @property
    def cos_beta(self) -> np.ndarray:
        """cos of the beam angles for the pairs (a,b), (b,c), (c,a)."""
        return np.cos([self.beta_ab, self.beta_bc, self.beta_ca])

    @property
    def d(self) -> np.ndarray:
        return np.asarray(self.dead_distance, dtype=float)

    def beam_directions_body(self) -> np.ndarray:
        """Unit beam directions in the tetrahedron frame, rows a, b, c.

        Frame: origin at the probe tip, z along the tetrahedron's axis (the
        normalised sum of the beams, pointing up to the pivots), x towards beam a.
        Built from the Gram matrix of the angles (exact for any admissible set).
        """
        c_ab, c_bc, c_ca = self.cos_beta
        gram = np.array([[1, c_ab, c_ca], [c_ab, 1, c_bc], [c_ca, c_bc, 1]])
        w, v = np.linalg.eigh(gram)
        u = v * np.sqrt(np.clip(w, 0, None))  # rows: vectors with u u^T = gram
        axis = u.sum(axis=0)
        ez = axis / np.linalg.norm(axis)
        ex = u[0] - (u[0] @ ez) * ez
        ex /= np.linalg.norm(ex)
        ey = np.cross(ez, ex)
        return u @ np.column_stack([ex, ey, ez])

    def validate(self):
        """Raise ValueError naming the field and value if the machine is impossible."""
        _check(len(self.pivot_lines) == 3, "pivot_lines", len(self.pivot_lines), "needs exactly 3 lines (a, b, c)")
        for i, p in enumerate(self.pivot_lines):
            for key in ("g", "m"):
                v = getattr(p, key)
                _check(abs(v) < 5.0, f"pivot_lines[{i}].{key}", v, "is not plausible in metres (millimetres given?)")
            for key in ("h", "n"):
                v = getattr(p, key)
                _check(abs(v) < 0.5, f"pivot_lines[{i}].{key}", v, "slope must be small (stage lines are near vertical)")
            _check(math.isfinite(p.o) and abs(p.o) < 0.05, f"pivot_lines[{i}].o", p.o,
                   "stage zero offset must be under 50 mm, in metres (millimetres given?)")
        for key in ("beta_ab", "beta_bc", "beta_ca"):
            v = getattr(self, key)
            _check(0.1 < v < 2.0, key, v, "must be an angle in radians between beams (degrees given?)")
        c = self.cos_beta
        gram = np.array([[1, c[0], c[2]], [c[0], 1, c[1]], [c[2], c[1], 1]])
        _check(np.linalg.eigvalsh(gram).min() > 1e-6, "beta_ab/beta_bc/beta_ca",
               [round(math.degrees(b), 4) for b in (self.beta_ab, self.beta_bc, self.beta_ca)],
               "three beams cannot have these mutual angles (degrees shown)")
        _check(len(self.dead_distance) == 3, "dead_distance", self.dead_distance, "needs 3 values")
        for i, v in enumerate(self.dead_distance):
            _check(0.0 <= v < 2.0, f"dead_distance[{i}]", v, "is not plausible in metres")
        _check(0.01 < self.leg_min < self.leg_max < 3.0, "leg_min/leg_max", (self.leg_min, self.leg_max),
               "need 0.01 m < leg_min < leg_max < 3 m")
        _check(0 < self.joint_swing_max < math.pi / 2, "joint_swing_max", self.joint_swing_max, "must be in (0, pi/2) rad")
        _check(len(self.reference_heights) == 3, "reference_heights", self.reference_heights, "needs 3 values")
        _check(len(self.envelope_centre) == 3, "envelope_centre", self.envelope_centre, "needs 3 values")
        _check(0 < self.envelope_size < 1.0, "envelope_size", self.envelope_size, "must be in metres")
        s = self.stage
        _check(-1.0 < s.z_min < s.z_max < 1.0, "stage.z_min/z_max", (s.z_min, s.z_max), "need z_min < z_max, in metres")
        _check(0 < s.microstep < 1e-5, "stage.microstep", s.microstep, "must be in metres")
        _check(0 < s.max_speed < 1.0, "stage.max_speed", s.max_speed, "must be in m/s")
        _check(0 < s.max_acceleration < 100.0, "stage.max_acceleration", s.max_acceleration, "must be in m/s^2")
        for key in ("accuracy", "repeatability", "backlash"):
            v = getattr(s, key)
            _check(0 <= v < 1e-2, f"stage.{key}", v, "must be in metres")
        _check(0 < s.continuous_thrust <= s.peak_thrust, "stage.continuous_thrust/peak_thrust",
               (s.continuous_thrust, s.peak_thrust), "need 0 < continuous <= peak [N]")
        las = self.laser
        _check(0 < las.measuring_range < 2.0, "laser.measuring_range", las.measuring_range, "must be in metres")
        _check(las.start_of_range >= 0, "laser.start_of_range", las.start_of_range, "must be >= 0 m")
        for key in ("linearity", "resolution_averaged", "resolution_750hz"):
            v = getattr(las, key)
            _check(0 <= v < 0.01, f"laser.{key}", v, "must be in metres")
        _check(las.rate > 0, "laser.rate", las.rate, "must be > 0 Hz")
        pr = self.probe
        for key in ("repeatability_2sigma", "pretravel_variation", "stylus_ball_radius", "stylus_length", "overtravel_z"):
            v = getattr(pr, key)
            _check(0 <= v < 0.1, f"probe.{key}", v, "must be in metres")
        if self.geometry_covariance:
            cov = np.asarray(self.geometry_covariance, float)
            _check(cov.shape == (21, 21), "geometry_covariance", cov.shape, "must be 21 x 21 (PARAM_NAMES)")
            _check(bool(np.all(np.isfinite(cov))) and np.allclose(cov, cov.T, rtol=1e-6, atol=1e-30) and
                   float(np.linalg.eigvalsh(0.5 * (cov + cov.T)).min()) >= -1e-9 * max(float(np.abs(cov).max()), 1e-30),
                   "geometry_covariance", "(21 x 21)", "must be a finite symmetric positive semi-definite matrix")
        # Geometry must admit the reference pose: lasers must read inside their range.
        from analysis import kinematics  # lazy import: kinematics imports machine (Machine, its types)

        fk = kinematics.forward(self, np.asarray(self.reference_heights)[None, :])
        _check(bool(fk.converged[0]), "reference_heights", self.reference_heights,
               "no assembly of the tetrahedron exists at these pivot heights")
        legs = fk.legs[0]
        r = legs - self.d
        _check(bool(np.all((r >= 0) & (r <= las.measuring_range))), "dead_distance/laser.measuring_range",
               {"legs_m": legs.round(4).tolist(), "laser_m": r.round(4).tolist()},
               "laser readings at the reference pose fall outside [0, measuring_range]")
        return self


def _check(ok: bool, name: str, value, why: str) -> None:
    if not ok:
        raise ValueError(f"machine field '{name}' = {value!r}: {why}")


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def named_yaml(name_or_path: str | os.PathLike, folder: Path, what: str, kind: str) -> Path:
    """A YAML file given by path, or by name in ``folder``; errors name ``what`` (file) / ``kind`` (name)."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.exists():
            raise FileNotFoundError(f"{what} file {str(p)!r} does not exist")
        return p
    candidate = folder / f"{name_or_path}.yaml"
    if not candidate.exists():
        known = ", ".join(sorted(q.stem for q in folder.glob("*.yaml")))
        raise ValueError(f"unknown {kind} {str(name_or_path)!r}; known: {known} (or give a .yaml file)")
    return candidate


def preset_path(name_or_path: str | os.PathLike) -> Path:
    """Resolve a preset name or a YAML file path."""
    return named_yaml(name_or_path, PRESET_DIR, "machine", "machine preset")


def load_machine(name_or_path: str | os.PathLike = "thesis_prototype") -> Machine:
    """Load and validate a machine preset by name or from a YAML file."""
    from pydrake.common.yaml import yaml_load_typed

    path = preset_path(name_or_path)
    try:
        machine = yaml_load_typed(schema=Machine, filename=str(path))
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"machine file {str(path)!r}: {exc}") from None
    return machine.validate()


def dump_machine(machine: Machine) -> str:
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(machine)
