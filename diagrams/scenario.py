"""Scenario: everything a simulated (or hardware) run needs, as a YAML dataclass.

Loaded with ``pydrake.common.yaml.yaml_load_typed``; command-line overrides are
layered on top (``load_scenario(path, overrides=["components.ideal=true"])``).
SI units everywhere (m, s, rad, N).

Do not add ``from __future__ import annotations`` here: ``yaml_load_typed``
needs real type objects in the dataclass fields.
"""
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis import kinematics as K
from analysis.as_built import AsBuiltSpec, true_machine
from analysis.machine import load_machine
from systems.job_spec import JobSpec

SCENARIO_DIR = Path(__file__).parent / "scenarios"
DEFAULT_SCENARIO = SCENARIO_DIR / "default.yaml"


@dataclass
class ComponentModels:
    """Which error sources the simulated devices include.

    ``ideal: true`` zeroes every error source (quantisation, noise, backlash,
    linearity, pre-travel, misalignment) — the regression switch. Physical
    limits are not errors and stay active in ideal mode: stage travel limits
    and thrust (stall), laser measuring range (error codes), stylus overtravel,
    and the sampling rates.
    """

    ideal: bool = False
    laser_noise: bool = True  # resolution at 750 Hz as white noise
    laser_linearity: bool = True  # fixed linearity error profile per sensor
    laser_quantisation: bool = True  # 14-bit digital output
    laser_misalignment: bool = True  # Abbe offset and cosine angle (Ch. 6.2.5-6.2.6)
    stage_backlash: bool = True
    stage_positioning_error: bool = True  # travel-dependent error (Ch. 6.2.8, Fig. 50)
    stage_quantisation: bool = True  # microsteps
    probe_pretravel: bool = True  # direction-dependent pre-travel and repeatability

    def on(self, name: str) -> bool:
        """True if error source ``name`` is active (False for all in ideal mode)."""
        return (not self.ideal) and bool(getattr(self, name))


@dataclass
class Workpiece:
    """A workpiece fixed to the table; axis-aligned in the machine frame [m].

    kind ``sphere``: ``position`` = centre, ``radius``.
    kind ``ring``  : ring gauge with its axis along z; ``position`` = centre of
                     the bore at mid-height, ``radius`` = bore radius,
                     ``size`` = [outer diameter, (unused), height].
    kind ``block`` : ``position`` = centre, ``size`` = edge lengths (x, y, z).
    kind ``cylinder``: a pin (solid cylinder, axis along z); ``position`` = centre
                     of the axis at mid-height, ``radius``, ``size`` =
                     [(unused), (unused), height].
    kind ``bore``  : a cylindrical through-hole (axis along z through the centre)
                     in a block; ``position`` = the block's centre, ``size`` =
                     its edge lengths (x, y, z), ``radius`` = the hole's radius
                     (< half the smaller of size[0], size[1]).
    kind ``plane`` : a surface plate: a thin block whose top face is the plane;
                     ``position`` = centre, ``size`` = edge lengths (as ``block``).
    """

    name: str = "reference_sphere"
    kind: str = "sphere"  # sphere | ring | block | cylinder | bore | plane
    position: list[float] = field(default_factory=lambda: [0.0022, 0.0001, -0.3300])
    radius: float = 0.0125  # sphere / pin radius, ring / bore hole radius [m]
    # block / plane / bore edges, ring [OD, -, h], cylinder [-, -, h] [m]
    size: list[float] = field(default_factory=lambda: [0.02, 0.02, 0.01])


@dataclass
class MotorModel:
    """Zaber T-LSR300A model parameters (Appendix D-2; estimates marked)."""

    speed: float = 0.0  # configured target speed [m/s]; 0 = the stage's max_speed (4 mm/s)
    acceleration: float = 0.0  # configured acceleration [m/s^2]; 0 = stage.max_acceleration
    update_period: float = 5e-3  # model update period = command latency [s] (the plant follows the chord between updates at its own step)
    # Travel-dependent error (Ch. 6.2.8, Fig. 50: grows with distance and with
    # the number of moves). Fig. 50's values are not in the text: estimates.
    scale_error: float = 3e-4  # bound of the lead-screw scale error [-] (= 90 um / 300 mm, the datasheet accuracy)
    per_move_sigma: float = 1.25e-6  # random error added per move [m] (half the 2.5 um repeatability; estimate)
    per_move_bias: float = 0.5e-6  # systematic error per move [m] (estimate; sign per stage is random)
    # The per-move error is that of a move of at least this length (Ch. 6.2.8 tested
    # steps of 5-50 mm from rest); a shorter move or a retarget carries it in
    # proportion to its length, so streaming many tiny commands does not drift.
    per_move_reference_length: float = 5e-3  # [m]
    moving_mass: float = 0.35  # carriage + joint holder [kg] (estimate; the stage weighs 1.8 kg)
    static_load: list[float] = field(default_factory=list)  # axial load per stage [N] when no plant reports one; [] = from plant.py mass estimates
    # Thrust available falls from the peak (at rest) to the continuous thrust at
    # max speed (the datasheet's thrust-speed chart is not in the text: linear estimate).
    thrust_limit_enabled: bool = True
    # The Zaber link (hardware only; hw_interface/zaber/driver.py: ZaberChainConfig).
    reply_timeout: float = 0.2  # how long an immediate reply (query, setting) may take per attempt [s]
    retries: int = 2  # resends of a query or idempotent command after corrupt or lost bytes


@dataclass
class LaserModel:
    """optoNCDT 1302 model parameters (Appendix D-3, Ch. 6.2.5-6.2.6)."""

    noise_sigma: float = -1.0  # 1-sigma white noise at 750 Hz [m]; < 0 = laser.resolution_750hz / 2 (estimate: resolution read as +-2 sigma)
    abbe_offset: float = 0.2e-3  # bound of the beam's offset from the leg axis [m] (Ch. 6.2.5)
    abbe_angle: float = math.radians(50.0 / 3600.0)  # bound of the runner's pitch over the range [rad] (Ch. 6.2.5)
    cosine_angle: float = math.radians(85.0 / 3600.0)  # bound of the beam-to-leg angle [rad] (Ch. 6.2.6)
    no_object_beyond: float = 0.100  # beyond end of range + this, the spot is lost: 16370 no object [m] (estimate)


@dataclass
class ProbeModel:
    """Renishaw TP8 model parameters (Appendix D-1; estimates marked)."""

    pretravel_xy: float = 4e-6  # nominal pre-travel in the xy plane [m] (estimate; datasheet gives only the variation)
    pretravel_z: float = 2e-6  # nominal pre-travel along +z [m] (estimate)
    lobing_phase: float = 0.0  # angle of the first of the three kinematic-seat lobes [rad]
    overtravel_down: float = 0.1e-3  # the TP8 cannot sense -Z: a push down beyond this is overtravel [m] (estimate)
    # The trigger and overtravel outputs are evaluated whenever they are read (the reader
    # samples the switch); this period only refreshes the seat's latch, the re-seat
    # draw and the far-away skip bound [s].
    update_period: float = 5e-3
    max_tip_speed: float = 0.0  # bound of the tip speed used to skip far-away distance queries [m/s]; 0 = derived


@dataclass
class DeviceModels:
    motors: MotorModel = field(default_factory=MotorModel)
    lasers: LaserModel = field(default_factory=LaserModel)
    probe: ProbeModel = field(default_factory=ProbeModel)


@dataclass
class Scenario:
    machine: str = "thesis_prototype"  # preset name or YAML file: what the controller believes
    as_built: AsBuiltSpec = field(default_factory=AsBuiltSpec)  # how the simulated machine deviates from it
    components: ComponentModels = field(default_factory=ComponentModels)
    devices: DeviceModels = field(default_factory=DeviceModels)
    workpieces: list[Workpiece] = field(default_factory=lambda: [Workpiece()])
    job: JobSpec = field(default_factory=JobSpec)
    random_seed: int = 1  # seeds every random generator of the devices
    time_step: float = 1e-3  # plant step [s]
    plant: str = "multibody"  # multibody | kinematic (default variant for MakeStation)
    initial_heights: list[float] = field(default_factory=list)  # stage pivot heights at t = 0 [m]; [] = machine.reference_heights
    meshcat: bool = False
    hardware: dict[str, str] = field(default_factory=dict)  # device -> pyserial URL (hardware mode)


def _parse_value(text: str):
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"override value {text!r} is not valid YAML: {_yaml_problem(exc)}") from None


def _set_path(tree, path: str, value):
    keys = path.split(".")
    node = tree
    for i, key in enumerate(keys):
        last = i == len(keys) - 1
        if isinstance(node, list):
            try:
                idx = int(key)
            except ValueError:
                raise ValueError(f"override {path!r}: {key!r} must be a list index") from None
            if not -len(node) <= idx < len(node):
                raise ValueError(f"override {path!r}: index {idx} out of range (list has {len(node)} items)")
            if last:
                node[idx] = value
            else:
                node = node[idx]
        elif isinstance(node, dict):
            if key not in node:
                raise ValueError(f"override {path!r}: unknown key {key!r} (known: {', '.join(map(str, node))})")
            if last:
                node[key] = value
            else:
                node = node[key]
        else:
            raise ValueError(f"override {path!r}: {key!r} is below a scalar")


# --------------------------------------------------------------------------
# Checks: every problem is a one-line ValueError naming the key path and the value.
WORKPIECE_KINDS = ("sphere", "ring", "block", "cylinder", "bore", "plane")
PLANT_KINDS = ("multibody", "kinematic")
HARDWARE_KEYS = ("motors", "laser_a", "laser_b", "laser_c", "probe")  # the device keys of scenario.hardware
MAX_SEED = 2**63  # numpy's SeedSequence takes any non-negative integer; keep it a 64-bit one


def _bad(path: str, value, why: str):
    raise ValueError(f"scenario field '{path}' = {value!r}: {why}")


def _yaml_problem(exc) -> str:
    """One line from a PyYAML error: what and where (line, column counted from 1)."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
    if "'\\t'" in problem or "\\t" in problem:
        problem = "a tab character (indent YAML with spaces)"
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return f"{problem}{where}"


def _join(path: str, key) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


def _check_tree(node, schema, path: str = ""):
    """Check parsed YAML against the dataclass schema: unknown keys and wrong types, with their path."""
    import dataclasses
    import typing

    origin = typing.get_origin(schema)
    if dataclasses.is_dataclass(schema):
        if not isinstance(node, dict):
            _bad(path, node, f"must be a mapping of the {schema.__name__} fields")
        fields = {f.name: f.type for f in dataclasses.fields(schema)}
        for key, value in node.items():
            if key not in fields:
                where = f"'{_join(path, key)}'" if path else f"'{key}'"
                raise ValueError(f"scenario field {where}: unknown key (known{' in ' + path if path else ''}: "
                                 f"{', '.join(fields)})")
            _check_tree(value, fields[key], _join(path, key))
    elif origin is list:
        if not isinstance(node, list):
            _bad(path, node, "must be a list")
        (item,) = typing.get_args(schema)
        for i, value in enumerate(node):
            _check_tree(value, item, _join(path, i))
    elif origin is dict:
        if not isinstance(node, dict):
            _bad(path, node, "must be a mapping")
        _, item = typing.get_args(schema)
        for key, value in node.items():
            _check_tree(value, item, _join(path, key))
    elif schema is bool:
        if not isinstance(node, bool) and str(node).lower() not in ("true", "false"):
            _bad(path, node, "must be true or false")
    elif schema is int:
        ok = (isinstance(node, int) and not isinstance(node, bool)) or (isinstance(node, float) and node.is_integer())
        if isinstance(node, str):
            try:
                int(node)
                ok = True
            except ValueError:
                ok = False
        if not ok:
            _bad(path, node, "must be an integer")
    elif schema is float:
        ok = isinstance(node, (int, float)) and not isinstance(node, bool)
        if isinstance(node, str):
            try:
                float(node)
                ok = True
            except ValueError:
                ok = False
        if not ok:
            _bad(path, node, "must be a number")
    elif schema is str:
        if not isinstance(node, str):
            _bad(path, node, "must be a string")


def _finite(path, v, lo=None, hi=None, lo_open=False, hi_open=False, unit="", hint=""):
    """v must be finite and within [lo, hi] (open ends as given)."""
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        rng = ""
        if lo is not None and hi is not None:
            rng = f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        elif lo is not None:
            rng = f" {'>' if lo_open else '>='} {lo:g}"
        elif hi is not None:
            rng = f" {'<' if hi_open else '<='} {hi:g}"
        _bad(path, v, f"must be a finite number{rng}{' ' + unit if unit else ''}{hint}")


def _vector(path, v, n, lo=None, hi=None, unit="m", hint=""):
    if len(v) != n:
        _bad(path, v, f"needs {n} values [{unit}]")
    for x in v:
        if not (math.isfinite(x) and (lo is None or x >= lo) and (hi is None or x <= hi)):
            rng = f" in [{lo:g}, {hi:g}] {unit}" if lo is not None else f" [{unit}]"
            _bad(path, v, f"every value must be finite{rng}{hint}")


MM_HINT = " (millimetres given?)"


def _workpiece_box(w, rb):
    """Axis-aligned box [lo, hi] (3,) of the workpiece, grown by the stylus ball radius [m]."""
    c = np.asarray(w.position, float)
    if w.kind == "sphere":
        half = np.full(3, w.radius)
    elif w.kind == "ring":
        half = np.array([w.size[0] / 2, w.size[0] / 2, w.size[2] / 2])
    elif w.kind == "cylinder":
        half = np.array([w.radius, w.radius, w.size[2] / 2])
    else:
        half = np.asarray(w.size, float) / 2
    return c - half - rb, c + half + rb


def _tip_samples(w, rb, n=12) -> np.ndarray:
    """Probe-tip (ball centre) positions touching the workpiece's outer surface, a coarse net [m]."""
    c = np.asarray(w.position, float)
    if w.kind == "sphere":
        u = np.linspace(-1, 1, n)
        phi = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
        ct, p = np.meshgrid(u, phi)
        st = np.sqrt(1 - ct ** 2)
        dirs = np.stack([st * np.cos(p), st * np.sin(p), ct], axis=-1).reshape(-1, 3)
        return c + (w.radius + rb) * dirs
    lo, hi = _workpiece_box(w, rb)
    g = [np.linspace(lo[k], hi[k], n) for k in range(3)]
    pts = []
    for k in range(3):
        a, b = [j for j in range(3) if j != k]
        A, B = np.meshgrid(g[a], g[b])
        for face in (lo[k], hi[k]):
            p = np.empty((A.size, 3))
            p[:, a], p[:, b], p[:, k] = A.ravel(), B.ravel(), face
            pts.append(p)
    return np.concatenate(pts)


def _check_workpiece(i, w, machine):
    where = f"workpieces[{i}]"
    if not w.name.strip():
        _bad(f"{where}.name", w.name, "must not be empty (the job names its workpiece)")
    if w.kind not in WORKPIECE_KINDS:
        _bad(f"{where}.kind", w.kind, f"must be one of {', '.join(WORKPIECE_KINDS)}")
    env_c = np.asarray(machine.envelope_centre, float)
    reach = 1.0  # no part of a micro-CMM's work is a metre from its envelope
    if len(w.position) == 3 and all(math.isfinite(x) for x in w.position) and \
            np.max(np.abs(np.asarray(w.position) - env_c)) > reach:
        _bad(f"{where}.position", w.position, "is metres away from the work envelope; positions are in "
             f"metres (millimetres given?)")
    _vector(f"{where}.position", w.position, 3, unit="m")
    if len(w.size) != 3:
        _bad(f"{where}.size", w.size, "needs 3 values [m]")
    for x in w.size:
        if not (math.isfinite(x) and 0 <= x < 0.5):
            _bad(f"{where}.size", w.size, "every value must be in [0, 0.5) m" + MM_HINT)
    uses_radius = w.kind in ("sphere", "ring", "cylinder", "bore")
    if uses_radius:
        _finite(f"{where}.radius", w.radius, 0, 0.1, lo_open=True, hi_open=True, unit="m",
                hint=MM_HINT if (math.isfinite(w.radius) and w.radius >= 0.1) else "")
    if w.kind in ("block", "plane", "bore") and min(w.size) <= 0:
        _bad(f"{where}.size", w.size, f"a {w.kind} needs three edge lengths > 0 m")
    if w.kind == "ring":
        if not w.size[0] > 2 * w.radius:
            _bad(f"{where}.size", w.size, f"a ring's size[0] (outer diameter) must exceed 2 x radius "
                 f"= {2 * w.radius:g} m")
        if not w.size[2] > 0:
            _bad(f"{where}.size", w.size, "a ring's size[2] (height) must be > 0 m")
    if w.kind == "cylinder" and not w.size[2] > 0:
        _bad(f"{where}.size", w.size, "a cylinder's size[2] (height) must be > 0 m")
    if w.kind == "bore" and not w.radius < 0.5 * min(w.size[0], w.size[1]):
        _bad(f"{where}.radius", w.radius, f"a bore's radius must be below half the smaller of size[0], size[1] "
             f"(< {0.5 * min(w.size[0], w.size[1]):g} m)")
    # Reach: some probe point on the workpiece must be inside the machine's workspace.
    rb = float(machine.probe.stylus_ball_radius)
    tips = _tip_samples(w, rb)
    pose = K.inverse(machine, tips)
    if not K.reachability(machine, pose).reachable.any():
        c = env_c * 1e3
        _bad(f"{where}.position", w.position, f"no probe point on this {w.kind} is within the machine's reach "
             f"(work envelope: {machine.envelope_size * 1e3:g} mm cube centred at ({c[0]:.1f}, {c[1]:.1f}, "
             f"{c[2]:.1f}) mm)")


def validate_scenario(scenario: Scenario) -> Scenario:
    """Raise a one-line ValueError naming the key path and value of the first impossible field.

    Checks what the YAML types cannot: ranges and units (SI: a radius of 12.5 is
    millimetres), finiteness, list lengths, names, the machine preset, and that every
    workpiece can be reached by the probe. Returns the scenario.
    """
    sc = scenario
    if not isinstance(sc.machine, str) or not sc.machine.strip():
        _bad("machine", sc.machine, "give a machine preset name or a YAML file")
    try:
        machine = load_machine(sc.machine)
    except (ValueError, FileNotFoundError) as exc:
        _bad("machine", sc.machine, " ".join(str(exc).split()))
    if not machine.probe.stylus_ball_radius > 0:
        _bad("machine", sc.machine, f"machine field 'probe.stylus_ball_radius' = "
             f"{machine.probe.stylus_ball_radius!r}: must be > 0 m (the ball the touches are compensated for)")
    ab = sc.as_built
    if ab.budget:
        from analysis.budgets import load_budget

        try:
            load_budget(ab.budget)
        except (ValueError, FileNotFoundError) as exc:
            _bad("as_built.budget", ab.budget, " ".join(str(exc).split()))
    if isinstance(ab.seed, bool) or not -1 <= ab.seed < MAX_SEED:
        _bad("as_built.seed", ab.seed, "must be an integer in [0, 2^63), or -1 for the scenario's random_seed")
    if ab.preset:
        try:
            load_machine(ab.preset)
        except (ValueError, FileNotFoundError) as exc:
            _bad("as_built.preset", ab.preset, " ".join(str(exc).split()))
    if ab.active:
        try:
            twin_machine(sc)
        except ValueError as exc:
            raise ValueError(" ".join(str(exc).split())) from None
    if sc.plant not in PLANT_KINDS:
        _bad("plant", sc.plant, f"must be one of {', '.join(PLANT_KINDS)}")
    if isinstance(sc.random_seed, bool) or not 0 <= sc.random_seed < MAX_SEED:
        _bad("random_seed", sc.random_seed, "must be an integer in [0, 2^63)")
    _finite("time_step", sc.time_step, 0, 0.01, lo_open=True, unit="s")
    st = machine.stage
    if sc.initial_heights:
        if len(sc.initial_heights) != 3:
            _bad("initial_heights", sc.initial_heights, "needs 3 pivot heights [m] (or [] for the preset's)")
        for x in sc.initial_heights:
            if not (math.isfinite(x) and st.z_min <= x <= st.z_max):
                _bad("initial_heights", sc.initial_heights, f"every height must be in the stage travel "
                     f"[{st.z_min:g}, {st.z_max:g}] m" + (MM_HINT if math.isfinite(x) and abs(x) >= 1 else ""))
    for key, url in sc.hardware.items():
        if key not in HARDWARE_KEYS:
            _bad(f"hardware.{key}", url, f"unknown device (use {', '.join(HARDWARE_KEYS)})")
    m = sc.devices.motors
    p = "devices.motors"
    _finite(f"{p}.speed", m.speed, 0, st.max_speed, unit=f"m/s (0 = the stage maximum {st.max_speed:g} m/s)")
    _finite(f"{p}.acceleration", m.acceleration, 0, 100, hi_open=True,
            unit=f"m/s^2 (0 = the stage's {st.max_acceleration:g} m/s^2)")
    _finite(f"{p}.update_period", m.update_period, 0, 1, lo_open=True, unit="s")
    _finite(f"{p}.scale_error", m.scale_error, 0, 0.01, unit="(a fraction of the travel)")
    _finite(f"{p}.per_move_sigma", m.per_move_sigma, 0, 1e-3, unit="m")
    _finite(f"{p}.per_move_bias", m.per_move_bias, 0, 1e-3, unit="m (its sign per stage is random)")
    _finite(f"{p}.per_move_reference_length", m.per_move_reference_length, 0, 0.5, lo_open=True, unit="m")
    _finite(f"{p}.moving_mass", m.moving_mass, 0, 100, lo_open=True, unit="kg")
    _finite(f"{p}.reply_timeout", m.reply_timeout, 0, 60, lo_open=True, unit="s")
    if isinstance(m.retries, bool) or not isinstance(m.retries, int) or not 0 <= m.retries <= 20:
        _bad(f"{p}.retries", m.retries, "must be an integer in [0, 20]")
    if m.static_load:
        _vector(f"{p}.static_load", m.static_load, 3, unit="N")
    las = sc.devices.lasers
    p = "devices.lasers"
    _finite(f"{p}.noise_sigma", las.noise_sigma, hi=0.01, hi_open=True,
            unit="m (< 0 = the preset's resolution / 2)")
    _finite(f"{p}.abbe_offset", las.abbe_offset, 0, 0.01, hi_open=True, unit="m")
    _finite(f"{p}.abbe_angle", las.abbe_angle, 0, 0.1, hi_open=True, unit="rad")
    _finite(f"{p}.cosine_angle", las.cosine_angle, 0, 0.1, hi_open=True, unit="rad")
    _finite(f"{p}.no_object_beyond", las.no_object_beyond, 0, 1, unit="m")
    pr = sc.devices.probe
    p = "devices.probe"
    _finite(f"{p}.pretravel_xy", pr.pretravel_xy, 0, 1e-3, hi_open=True, unit="m")
    _finite(f"{p}.pretravel_z", pr.pretravel_z, 0, 1e-3, hi_open=True, unit="m")
    _finite(f"{p}.lobing_phase", pr.lobing_phase, unit="rad")
    _finite(f"{p}.overtravel_down", pr.overtravel_down, 0, 0.01, hi_open=True, unit="m")
    _finite(f"{p}.update_period", pr.update_period, 0, 1, lo_open=True, unit="s")
    _finite(f"{p}.max_tip_speed", pr.max_tip_speed, 0, 1, unit="m/s (0 = derived)")
    seen = {}
    for i, w in enumerate(sc.workpieces):
        if w.name in seen:
            _bad(f"workpieces[{i}].name", w.name, f"duplicate: workpieces[{seen[w.name]}] has this name")
        seen[w.name] = i
        _check_workpiece(i, w, machine)
    try:
        sc.job.validate()
    except ValueError as exc:
        msg = str(exc)
        if msg.startswith("job field '"):
            msg = "scenario field 'job." + msg[len("job field '"):]
        raise ValueError(msg) from None
    return sc


def _read_tree(path: Path):
    """The scenario file as parsed YAML (a mapping); one-line ValueErrors for empty / malformed files."""
    import yaml

    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"scenario file {str(path)!r} is not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"scenario file {str(path)!r}: YAML syntax error: {_yaml_problem(exc)}") from None
    if tree is None:
        raise ValueError(f"scenario file {str(path)!r} is empty (expected a mapping of scenario fields, "
                         f"e.g. 'machine: thesis_prototype')")
    if not isinstance(tree, dict):
        raise ValueError(f"scenario file {str(path)!r}: the top level must be a mapping of scenario fields, "
                         f"not a {type(tree).__name__}")
    return tree


def _load_typed(tree, where: str) -> Scenario:
    """Check ``tree`` against the schema (key paths), then load it with Drake's typed reader."""
    import yaml
    from pydrake.common.yaml import yaml_load_typed

    _check_tree(tree, Scenario)
    try:
        return yaml_load_typed(schema=Scenario, data=yaml.safe_dump(tree))
    except (RuntimeError, ValueError, TypeError) as exc:
        raise ValueError(f"{where}: {' '.join(str(exc).split())}") from None


def load_scenario(path=None, overrides=()) -> Scenario:
    """Scenario from YAML (default: scenarios/default.yaml) plus overrides, validated.

    ``overrides`` are ``"key.sub=value"`` strings; the value is parsed as YAML
    (``true``, ``0.01``, ``[0, 0, -0.3]``); list items are addressed by index
    (``workpieces.0.radius=0.01``). Unknown keys, wrong types and impossible
    values (``validate_scenario``) are one-line ValueErrors naming the key path
    and the value, raised before anything is built.
    """
    import yaml
    from pydrake.common.yaml import yaml_dump_typed

    path = DEFAULT_SCENARIO if path is None else Path(path)
    if not path.exists():
        raise FileNotFoundError(f"scenario file {str(path)!r} does not exist")
    if path.is_dir():
        raise ValueError(f"scenario file {str(path)!r} is a directory")
    scenario = _load_typed(_read_tree(path), f"scenario file {str(path)!r}")
    if overrides:
        tree = yaml.safe_load(yaml_dump_typed(scenario))
        for item in overrides:
            if "=" not in item:
                raise ValueError(f"override {item!r} must look like key.sub=value")
            key, text = item.split("=", 1)
            _set_path(tree, key.strip(), _parse_value(text))
        scenario = _load_typed(tree, "overrides " + " ".join(map(repr, overrides)))
    return validate_scenario(scenario)


def twin_machine(scenario: Scenario):
    """The machine the simulated plant, lasers and probe use: the preset as built (``as_built``)."""
    base = scenario.as_built.preset or scenario.machine
    return true_machine(load_machine(base), scenario.as_built, scenario.random_seed)


def as_built_report(scenario: Scenario) -> dict:
    """The report's statement of the twin's geometry: the preset exactly, or its deviations."""
    if not scenario.as_built.active:
        return {"twin": f"the preset {scenario.machine} exactly (no as-built deviations)"}
    from analysis.as_built import deviation_table

    ab = scenario.as_built
    base = ab.preset or scenario.machine
    return {"twin": f"as built: the plant, lasers and probe use {base} moved by the deviations below; the IK "
                    f"planner, the estimator and the controller use the preset {scenario.machine}",
            "budget": ab.budget or None, "seed": (scenario.random_seed if ab.seed < 0 else ab.seed) if ab.budget
            else None, "deviations_from": base,
            "deviations": deviation_table(load_machine(base), twin_machine(scenario))}


def initial_heights(scenario: Scenario, machine) -> np.ndarray:
    """Stage pivot heights at t = 0 [m]: the scenario's, else the preset's reference heights."""
    z0 = scenario.initial_heights if scenario.initial_heights else machine.reference_heights
    return np.asarray(z0, dtype=float)


def default_scenario() -> Scenario:
    """The default scenario (scenarios/default.yaml)."""
    return load_scenario()


def dump_scenario(scenario: Scenario) -> str:
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)
