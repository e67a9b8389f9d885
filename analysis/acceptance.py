"""Acceptance tests in the style of ISO 10360-2 (length error E0) and ISO 10360-5 (probing form and size).

ISO 10360 is written for Cartesian CMMs; this machine is a parallel (tetrahedral) one,
so these are "ISO 10360-style" tests: the standards' layouts, counts and evaluations,
adapted where the machine or its probe cannot do what the standard assumes (said below).
Pure numpy/scipy; the measurement is a callable, so that the same layout runs on the
full diagram (``diagrams/acceptance.py``), on a vectorised point model or on synthetic data.

E0: the layout (``e0_layout``)
------------------------------
* 7 positions/orientations of the material standard: the 4 space diagonals of the work
  envelope (cube ``Machine.envelope_size`` about ``Machine.envelope_centre``), each directed
  upwards, and 3 more: the x axis, the y axis and the xy face diagonal. ISO 10360-2's default
  three "others" are the three axes; the z axis is left out because a bidirectional length
  along z needs a touch from straight below, which the TP8 cannot sense (it has no -Z
  trigger, ``systems/probe.py``) and which its shank cannot reach past the artefact.
* 5 test lengths per position, evenly spread (``fractions``) up to ``longest_fraction`` of the
  line through the envelope along that direction (default 0.75: 130 mm on a space diagonal of
  a 100 mm cube, 75 % of its 173 mm; 75 mm along an axis; 106 mm on the face diagonal), rounded
  to 1 mm; or the same user-given lengths for every position (each must fit, see
  ``check_lengths``). The longest length of the space diagonals is thus above the 66 % of the
  envelope's space diagonal ISO 10360-2 asks for; along an axis the envelope only allows 66 %
  of its own edge (the 100 mm cube's axis lines are 100 mm long).
* 3 repetitions: 7 x 5 x 3 = 105 length measurements; by default a repetition probes sphere 0
  once and spheres 1..5 in one pass along the gauge, as a step gauge is measured from its
  reference face (``e0_layout(shared_start=False)``: two touches of its own for every length).
* Alignment: before a position is measured, 5 touches on each end sphere locate the gauge in the
  machine's own frame (``alignment_touches``, ``aligned_touches``), as a CMM operator aligns an
  artefact; the pole touches are then placed on the located axis.
* Bidirectional point-to-point lengths: the two end points of each length are probed from
  opposite directions along the gauge axis, so that the probe's size error (pre-travel, ball
  radius) does not cancel but enters twice, as in ISO 10360-2.

The material standard: a sphere-row gauge
-----------------------------------------
The scenario's workpieces are axis-aligned, so a gauge block or a step gauge cannot lie along a
space diagonal. A row of small spheres along the gauge axis u can, and it is bidirectional:
sphere 0 at the lower end and spheres 1..5 further along u; length k is measured between the
outer poles of sphere 0 (its -u pole, probed along +u) and of sphere k (its +u pole, probed
along -u), so L_k = |c_k - c_0| + R_0 + R_k, the two touches in opposite directions. Existing
geometry (sphere workpieces: ``diagrams/scenario.py`` ``Workpiece(kind="sphere")``), any
orientation, and the sphere centres and radii are the calibration of the artefact (exact in the
simulation). The supports of the spheres are not modelled.

Sensitivity to where the touch lands: a touch a lateral distance e off the pole (the machine's
positioning error across the axis) meets the sphere where its surface has fallen back along u by
(R + r)(1 - sqrt(1 - e^2/(R + r)^2)) ~ e^2 / (2 (R + r)) (R the sphere's radius, r the stylus
ball's: the ball centre moves on a sphere of radius R + r): second order in e. With the default
R = 1 mm and r = 2 mm, e = 0.1 mm costs 1.7 um per end, e = 0.3 mm 15 um (an uncalibrated
twin; small against its hundreds of um of length error); a lateral offset common to both ends
cancels from the point-to-point distance except for that term.

Why R = 1 mm: the lower end's pole of a space-diagonal gauge faces 35.3 deg below the horizon;
the stylus shank (radius 1 mm, along the probe axis) passes the sphere at a horizontal distance
of about (R + r) cos(35.3 deg) from its centre, which must exceed R + 1 mm: R < 3.4 mm for a vertical
shank, but at the envelope's lower corners the tetrahedron tilts by 10-11 deg and leans the
shank over that sphere, which leaves R <= 1.25 mm (``layout_problems`` checks every contact's
shank against every sphere with the pose's own probe axis: clear on both presets with R = 1 mm).
The TP8 triggers on the lateral component of that touch (cos 35 deg of it); a touch from
further below would overtravel.
Consecutive spheres leave at least ``min_gap`` between them for the ball and its approach.

E0: the evaluation
------------------
Each measured length is the distance between the two surface points, each the measured ball
centre moved back by the (effective) ball radius along its nominal outward normal:
L = |(b_2 - r n_2) - (b_1 - r n_1)|. Its error E = L - L_cal is judged against the MPE
stated as A + L/K (um, L in mm; ``MPE``): pass where |E| <= MPE; with a test uncertainty u
(the artefact's calibration, ...), the ISO 14253-1 decision of ``analysis.evaluations.decide``
(pass / fail / undecided with U = 2u). The test passes when all 105 pass (ISO 10360-2's
re-measurement of up to five outliers is not done).

Probing form and size (ISO 10360-5 style)
-----------------------------------------
On the reference sphere with the default job's 25-point pattern (``analysis.features.
iso10360_5_sphere_pattern``: the upper hemisphere, the TP8 cannot touch from below):
P_FORM.Sph.1x25 = the range of the radial distances of the 25 points from their unconstrained
least-squares sphere; P_SIZE.Sph.1x25 = its diameter (the ball radius compensated) minus the
calibrated diameter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from analysis import features as F
from analysis.evaluations import decide

SQ3 = 1.0 / math.sqrt(3.0)
# The 7 positions: name -> direction of the gauge axis (from sphere 0 to the others).
ORIENTATIONS = {
    "diagonal_ppp": (SQ3, SQ3, SQ3),
    "diagonal_mpp": (-SQ3, SQ3, SQ3),
    "diagonal_mmp": (-SQ3, -SQ3, SQ3),
    "diagonal_pmp": (SQ3, -SQ3, SQ3),
    "axis_x": (1.0, 0.0, 0.0),
    "axis_y": (0.0, 1.0, 0.0),
    "face_diagonal_xy": (math.sqrt(0.5), math.sqrt(0.5), 0.0),
}
SPACE_DIAGONALS = ("diagonal_ppp", "diagonal_mpp", "diagonal_mmp", "diagonal_pmp")
FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)  # of the longest length
N_LENGTHS = 5
ISO_FRACTION = 0.66  # ISO 10360-2: the longest length at least 66 % of the envelope's space diagonal


# ----------------------------------------------------------------------------- MPE
@dataclass(frozen=True)
class MPE:
    """Maximum permissible error A + L/K [um], L in mm (ISO 10360-2's form)."""

    A_um: float
    K: float

    def limit(self, length_m) -> np.ndarray:
        """The MPE [m] at length(s) [m]."""
        L_mm = np.asarray(length_m, float) * 1e3
        return (self.A_um + L_mm / self.K) * 1e-6

    def text(self) -> str:
        return f"E0 MPE = {self.A_um:g} + L/{self.K:g} um (L in mm)"


def parse_mpe(text: str) -> MPE:
    """``"A,K"`` -> MPE; a ValueError naming the value (A >= 0 um, K > 0 finite)."""
    parts = str(text).split(",")
    if len(parts) != 2:
        raise ValueError(f"--mpe {text!r}: give A,K (MPE = A + L/K um, L in mm), e.g. --mpe 5,100")
    try:
        A, K = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"--mpe {text!r}: A and K must be numbers (MPE = A + L/K um, L in mm)") from None
    if not (math.isfinite(A) and A >= 0):
        raise ValueError(f"--mpe {text!r}: A = {parts[0].strip()} must be a finite number >= 0 um")
    if not (math.isfinite(K) and K > 0):
        raise ValueError(f"--mpe {text!r}: K = {parts[1].strip()} must be a finite number > 0 (L/K in um, L in mm)")
    return MPE(A, K)


# ----------------------------------------------------------------------------- layout
@dataclass
class GaugeSphere:
    """One sphere of a sphere-row gauge (anything with these fields is a sphere workpiece) [m]."""

    name: str
    position: list
    radius: float
    kind: str = "sphere"
    size: list = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class GaugePosition:
    """One position/orientation of the sphere-row gauge [m]."""

    name: str
    direction: np.ndarray  # (3,) unit gauge axis, from sphere 0 to the others
    centre: np.ndarray  # (3,) the midpoint of the longest length
    lengths: np.ndarray  # (5,) calibrated lengths between the outer poles [m]
    sphere_radius: float
    sphere_centres: np.ndarray  # (6, 3): sphere 0, then the far end of each length

    def workpieces(self) -> list[GaugeSphere]:
        return [GaugeSphere(name=f"gauge_{self.name}_s{k}", position=[float(v) for v in c],
                            radius=float(self.sphere_radius)) for k, c in enumerate(self.sphere_centres)]


@dataclass
class E0Layout:
    """The 105 bidirectional length measurements of the E0 test and the touches they are made of.

    Touch t (``touch_*``): nominal ball centre at contact and unit approach direction (into the
    surface) on position ``touch_position[t]``, in probing order. Measurement j (0..104) is
    position ``position[j]``, length ``length_index[j]``, repetition ``repetition[j]``; its ends
    are touches ``ends[j, 0]`` (sphere 0's -u pole, approached along +u) and ``ends[j, 1]``
    (sphere k's +u pole, along -u). ``shared_start``: the 5 lengths of a repetition share one
    touch on sphere 0 (see ``e0_layout``).
    """

    positions: list  # GaugePosition
    repetitions: int
    ball_radius: float
    shared_start: bool
    position: np.ndarray  # (M,) index into positions
    length_index: np.ndarray  # (M,)
    repetition: np.ndarray  # (M,)
    length: np.ndarray  # (M,) calibrated length [m]
    ends: np.ndarray  # (M, 2) touch index of each end
    touch_position: np.ndarray  # (T,)
    touch_contacts: np.ndarray  # (T, 3)
    touch_directions: np.ndarray  # (T, 3)
    touch_sphere: np.ndarray  # (T,) the gauge sphere each touch probes (0: sphere 0, k: the far end of length k)

    def __len__(self) -> int:
        return len(self.length)

    @property
    def contacts(self) -> np.ndarray:
        """(M, 2, 3) nominal ball centres of each measurement's two ends."""
        return self.touch_contacts[self.ends]

    @property
    def directions(self) -> np.ndarray:
        """(M, 2, 3) approach directions of each measurement's two ends."""
        return self.touch_directions[self.ends]

    def for_position(self, p: int) -> np.ndarray:
        """Indices of the measurements of position ``p``."""
        return np.flatnonzero(self.position == p)

    def touches_of(self, p: int) -> np.ndarray:
        """Indices of the touches of position ``p``, in probing order."""
        return np.flatnonzero(self.touch_position == p)

    def centres(self, measured_touches) -> np.ndarray:
        """Each measurement's two ball centres (M, 2, 3) from the measured touches (T, 3)."""
        return np.asarray(measured_touches, float).reshape(-1, 3)[self.ends]


def line_length(machine, direction) -> float:
    """Length of the line through the envelope's centre along ``direction``, inside the envelope cube [m]."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    return float(machine.envelope_size) / float(np.max(np.abs(u)))


def max_length(machine, direction, ball_radius: float | None = None) -> float:
    """The longest length whose two contact ball centres fit in the envelope, centred on it [m]."""
    rb = machine.probe.stylus_ball_radius if ball_radius is None else ball_radius
    return line_length(machine, direction) - 2.0 * float(rb)


def default_lengths(machine, direction, longest_fraction: float = 0.75) -> np.ndarray:
    """5 lengths evenly spread up to ``longest_fraction`` of the line through the envelope, to 1 mm [m]."""
    top = longest_fraction * line_length(machine, direction)
    return np.round(np.asarray(FRACTIONS) * top * 1e3) * 1e-3


def check_lengths(machine, name: str, direction, lengths, sphere_radius: float, min_gap: float,
                  ball_radius: float | None = None) -> np.ndarray:
    """The 5 lengths [m], checked: each fits the envelope along ``direction`` and leaves room between spheres.

    A ValueError names the length (mm), the position and the limit.
    """
    L = np.asarray(lengths, float).ravel()
    if L.size != N_LENGTHS:
        raise ValueError(f"E0 lengths: give {N_LENGTHS} lengths, got {L.size} ({np.round(L * 1e3, 3).tolist()} mm)")
    if not np.all(np.isfinite(L)):
        raise ValueError(f"E0 lengths {np.round(L * 1e3, 3).tolist()} mm: every length must be finite")
    top = max_length(machine, direction, ball_radius)
    for x in L:
        if not x > 2 * sphere_radius + min_gap:
            raise ValueError(f"E0 length {x * 1e3:g} mm ({name}): too short for the sphere-row gauge; the shortest "
                             f"is {(2 * sphere_radius + min_gap) * 1e3:g} mm")
        if x > top + 1e-12:
            raise ValueError(f"E0 length {x * 1e3:g} mm does not fit the work envelope along {name}: its two "
                             f"contacts would lie outside the {machine.envelope_size * 1e3:g} mm cube (longest "
                             f"{top * 1e3:.1f} mm there)")
    s = np.sort(L)
    if np.any(np.diff(s) < 2 * sphere_radius + min_gap):
        raise ValueError(f"E0 lengths {np.round(s * 1e3, 3).tolist()} mm ({name}): consecutive lengths must differ "
                         f"by at least {(2 * sphere_radius + min_gap) * 1e3:g} mm (the gauge's spheres and the "
                         f"probe's approach between them)")
    return s


def gauge_position(machine, name: str, direction, lengths, sphere_radius: float = 1e-3, centre=None,
                   min_gap: float = 8e-3, ball_radius: float | None = None) -> GaugePosition:
    """The sphere-row gauge along ``direction`` with the midpoint of its longest length at ``centre``."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    L = check_lengths(machine, name, u, lengths, sphere_radius, min_gap, ball_radius)
    c = np.asarray(machine.envelope_centre if centre is None else centre, float)
    R = float(sphere_radius)
    c0 = c - (0.5 * L[-1] - R) * u  # sphere 0: its -u pole at c - L_max/2 u
    cs = np.vstack([c0[None], c0[None] + (L - 2 * R)[:, None] * u[None]])
    return GaugePosition(name=name, direction=u, centre=c, lengths=L, sphere_radius=R, sphere_centres=cs)


def e0_layout(machine, lengths=None, repetitions: int = 3, sphere_radius: float = 1e-3,
              longest_fraction: float = 0.75, orientations=None, ball_radius: float | None = None,
              min_gap: float = 8e-3, shared_start: bool = True) -> E0Layout:
    """The E0 layout (see the module docstring): positions, lengths, and the touches of each measurement.

    ``lengths`` [m]: the same 5 for every position (None: ``default_lengths`` per position);
    ``orientations``: names of ``ORIENTATIONS`` (default all 7) or a dict name -> direction;
    ``ball_radius``: the stylus ball's (default the machine's) [m].

    ``shared_start`` (default): a repetition probes sphere 0 once and spheres 1..5 in one pass along
    the gauge, the first repetition from sphere 5 back to sphere 0, the next one out again (so that
    after the alignment, which ends on the last sphere, no transit runs the gauge's length to the
    lower pole of sphere 0: on an as-built twin such a transit, planned around the nominal spheres,
    grazed sphere 0), the way a step gauge's faces are measured in one pass
    from its reference face: 6 touches and one traverse of the gauge per repetition; the 5 lengths
    of a repetition share the sphere-0 touch (their errors are correlated through it; every
    repetition touches anew). ``shared_start=False``: every length has two touches of its own
    (10 per repetition, sphere 0 re-probed for each length; the transits are then about three
    times as long).
    """
    rb = float(machine.probe.stylus_ball_radius if ball_radius is None else ball_radius)
    if not (isinstance(repetitions, (int, np.integer)) and repetitions >= 1):
        raise ValueError(f"E0 repetitions {repetitions!r}: must be an integer >= 1")
    if orientations is None:
        orientations = ORIENTATIONS
    elif not isinstance(orientations, dict):
        unknown = [o for o in orientations if o not in ORIENTATIONS]
        if unknown:
            raise ValueError(f"E0 orientation {unknown[0]!r}: unknown (known: {', '.join(ORIENTATIONS)})")
        orientations = {o: ORIENTATIONS[o] for o in orientations}
    positions = []
    for name, u in orientations.items():
        L = default_lengths(machine, u, longest_fraction) if lengths is None else lengths
        positions.append(gauge_position(machine, name, u, L, sphere_radius, min_gap=min_gap, ball_radius=rb))
    pos, li, rep, length, ends = [], [], [], [], []
    tpos, tc, td = [], [], []

    tsph = []

    def touch(p, c, d, sphere):
        tpos.append(p)
        tc.append(c)
        td.append(d)
        tsph.append(sphere)
        return len(tc) - 1

    for p, g in enumerate(positions):
        u, R = g.direction, g.sphere_radius
        start = g.sphere_centres[0] - (R + rb) * u  # ball centre at sphere 0's -u pole
        far = [g.sphere_centres[k + 1] + (R + rb) * u for k in range(N_LENGTHS)]
        last = 0  # where the previous touch was: 0 at sphere 0, 1 at a far sphere
        for r in range(repetitions):
            forward = r % 2 == 1  # the first pass runs from the far end back to sphere 0 (see the docstring)
            ks = range(N_LENGTHS) if forward else range(N_LENGTHS - 1, -1, -1)
            if shared_start:
                t_far = {}
                if forward:
                    t0 = touch(p, start, u, 0)
                    for k in ks:
                        t_far[k] = touch(p, far[k], -u, k + 1)
                else:
                    for k in ks:
                        t_far[k] = touch(p, far[k], -u, k + 1)
                    t0 = touch(p, start, u, 0)
                pairs = [(k, t0, t_far[k]) for k in ks]
            else:
                pairs = []
                for k in ks:
                    if last == 0:
                        a = touch(p, start, u, 0)
                        b = touch(p, far[k], -u, k + 1)
                    else:
                        b = touch(p, far[k], -u, k + 1)
                        a = touch(p, start, u, 0)
                    last = 1 - last
                    pairs.append((k, a, b))
            for k, a, b in pairs:
                pos.append(p)
                li.append(k)
                rep.append(r)
                length.append(g.lengths[k])
                ends.append((a, b))
    return E0Layout(positions=positions, repetitions=int(repetitions), ball_radius=rb, shared_start=bool(shared_start),
                    position=np.array(pos), length_index=np.array(li), repetition=np.array(rep),
                    length=np.array(length), ends=np.array(ends, int), touch_position=np.array(tpos),
                    touch_contacts=np.array(tc), touch_directions=np.array(td), touch_sphere=np.array(tsph))


ALIGN_POLAR = math.radians(50.0)  # the 4 side points of an alignment touch set, from the pole


def alignment_touches(layout: E0Layout, p: int):
    """The touches that locate position ``p``'s gauge before it is measured: 5 on each end sphere.

    The pole and 4 points 50 deg from it (every touch from above or the side) on sphere 0 and on
    the last sphere; returns (nominal ball centres (10, 3), approach directions (10, 3)).
    """
    g = layout.positions[p]
    rr = g.sphere_radius + layout.ball_radius
    az = math.radians(45.0) + np.arange(4) * math.pi / 2
    n = np.vstack([[0.0, 0.0, 1.0], np.column_stack([math.sin(ALIGN_POLAR) * np.cos(az),
                                                     math.sin(ALIGN_POLAR) * np.sin(az),
                                                     np.full(4, math.cos(ALIGN_POLAR))])])
    c = np.vstack([g.sphere_centres[0] + rr * n, g.sphere_centres[-1] + rr * n])
    return c, -np.vstack([n, n])


def aligned_touches(layout: E0Layout, p: int, measured_alignment):
    """Position ``p``'s touches placed on the gauge where the machine measured it.

    A sphere fit of each end sphere's 5 alignment points gives its centre in the machine's own
    frame; the gauge axis u' runs between them and sphere k sits at its calibrated distance
    from sphere 0 along u'. Each touch keeps its sphere and side: a pole at (R + r) u' from that
    centre, approached along -+u'. Without this, a machine whose points err by hundreds of um
    (an uncalibrated twin) would touch the small spheres that far off their poles and shorten
    every length by about e^2 / (R + r) (the module docstring); with it, only the error of the
    located axis across the gauge is left, second order again. Returns (contacts, directions)
    of ``layout.touches_of(p)`` in that order.
    """
    g = layout.positions[p]
    m = np.asarray(measured_alignment, float).reshape(10, 3)
    c0 = F.fit_sphere(m[:5]).centre
    c5 = F.fit_sphere(m[5:]).centre
    u = (c5 - c0) / np.linalg.norm(c5 - c0)
    s = (g.sphere_centres - g.sphere_centres[0]) @ g.direction  # calibrated centre distances along the axis
    centres = c0[None] + s[:, None] * u[None]
    rr = g.sphere_radius + layout.ball_radius
    t = layout.touches_of(p)
    k = layout.touch_sphere[t]
    side = np.where(k == 0, -1.0, 1.0)[:, None]  # sphere 0's -u pole, the others' +u pole
    targets = centres[k] + side * rr * u[None]
    # The machine is commanded in one frame (its preset's inverse kinematics on the stage counts)
    # and measures in another (the estimator, which also reads the lasers): on an as-built twin the
    # measured points leave the commanded approach line by up to a few hundred um. That offset,
    # least squares over each end sphere's 5 touches (only its part across each approach is seen),
    # is taken off the targets, interpolated along the gauge.
    ca, da = alignment_touches(layout, p)
    eps = []
    for sl in (slice(0, 5), slice(5, 10)):
        P = np.eye(3)[None] - da[sl, :, None] * da[sl, None, :]
        lat = np.einsum("nij,nj->ni", P, m[sl] - ca[sl])
        eps.append(np.linalg.lstsq(P.reshape(-1, 3), lat.reshape(-1), rcond=None)[0])
    w = (s / s[-1])[k][:, None]
    targets = targets - ((1 - w) * eps[0][None] + w * eps[1][None])
    return targets, -side * u[None]


def layout_problems(machine, layout: E0Layout, approach_distance: float = 2e-3, overrun: float = 1e-3,
                    shank_radius: float = 1e-3) -> list[str]:
    """What keeps the layout from being measured, one line each ([] = none).

    Every contact (the alignment touches' too) inside the envelope cube; the approach start, the contact and the overrun end
    reachable (``analysis.kinematics``: travel, legs, joints, lasers); at each contact the stylus
    shank (radius ``shank_radius``, along the probe axis of that pose) clear of every sphere of
    the gauge and the ball clear of the spheres it is not touching. (The transits are the
    executor's: ``analysis.transit.plan_transit`` checks them before motion.)
    """
    from analysis import kinematics as K
    from analysis import workpieces as W

    out = []
    c0 = np.asarray(machine.envelope_centre, float)
    half = 0.5 * float(machine.envelope_size)
    rb, Ls = layout.ball_radius, float(machine.probe.stylus_length)
    for p, g in enumerate(layout.positions):
        idx = layout.touches_of(p)
        C, uniq = np.unique(np.round(layout.touch_contacts[idx], 12), axis=0, return_index=True)
        D = layout.touch_directions[idx][uniq]
        ca, da = alignment_touches(layout, p)
        C, D = np.vstack([C, ca]), np.vstack([D, da])
        outside = np.any(np.abs(C - c0) > half + 1e-9, axis=1)
        for c in C[outside]:
            out.append(f"{g.name}: contact {np.round(c * 1e3, 3).tolist()} mm is outside the envelope")
        for what, P in (("approach start", C - approach_distance * D), ("contact", C), ("overrun end", C + overrun * D)):
            reach = K.reachability(machine, K.inverse(machine, P))
            for k in np.flatnonzero(~reach.reachable):
                out.append(f"{g.name}: {what} {np.round(P[k] * 1e3, 3).tolist()} mm is not reachable")
        pose = K.inverse(machine, C)
        wps = g.workpieces()
        for k in range(len(C)):
            axis = pose.R[k, :, 2]
            for s in np.linspace(rb, Ls, 24):
                gap = min(float(W.surface_distance(w, C[k] + s * axis)[0]) for w in wps) - shank_radius
                if gap < 0:
                    out.append(f"{g.name}: at contact {np.round(C[k] * 1e3, 3).tolist()} mm the stylus shank "
                               f"would cut a sphere ({gap * 1e3:.3f} mm)")
                    break
            others = [w for w in wps if float(W.surface_distance(w, C[k])[0]) - rb > 1e-6]
            if len(others) != len(wps) - 1:
                out.append(f"{g.name}: the ball at contact {np.round(C[k] * 1e3, 3).tolist()} mm touches more than "
                           f"one sphere")
    return out


# ----------------------------------------------------------------------------- E0 evaluation
@dataclass
class E0Result:
    """The 105 length errors and their verdicts (SI; the table in um and mm: ``rows``)."""

    layout: E0Layout
    mpe: MPE
    measured_centres: np.ndarray  # (M, 2, 3) measured ball centres [m]
    measured: np.ndarray  # (M,) measured lengths [m]
    error: np.ndarray  # (M,) E = measured - calibrated [m]
    limit: np.ndarray  # (M,) MPE at each length [m]
    u: np.ndarray  # (M,) test uncertainty [m]
    verdict: list  # pass | fail | undecided | not measured

    @property
    def measured_ok(self) -> np.ndarray:
        return np.isfinite(self.error)

    @property
    def max_abs_error(self) -> float:
        e = self.error[self.measured_ok]
        return float(np.max(np.abs(e))) if e.size else math.nan

    @property
    def passed(self) -> bool:
        return all(v == "pass" for v in self.verdict)

    @property
    def overall(self) -> str:
        if any(v == "not measured" for v in self.verdict):
            return "incomplete"
        if self.passed:
            return "pass"
        return "fail" if any(v == "fail" for v in self.verdict) else "undecided"

    def rows(self) -> list[dict]:
        lay = self.layout
        out = []
        for j in range(len(lay)):
            g = lay.positions[lay.position[j]]
            out.append({"measurement": j + 1, "position": g.name, "direction": [float(v) for v in g.direction],
                        "length_index": int(lay.length_index[j]) + 1, "repetition": int(lay.repetition[j]) + 1,
                        "calibrated_mm": float(lay.length[j] * 1e3),
                        "measured_mm": float(self.measured[j] * 1e3) if np.isfinite(self.measured[j]) else None,
                        "error_um": float(self.error[j] * 1e6) if np.isfinite(self.error[j]) else None,
                        "mpe_um": float(self.limit[j] * 1e6), "u_um": float(self.u[j] * 1e6),
                        "verdict": self.verdict[j]})
        return out

    def summary(self) -> dict:
        ok = self.measured_ok
        per = {}
        for p, g in enumerate(self.layout.positions):
            m = (self.layout.position == p) & ok
            per[g.name] = {"max_abs_error_um": float(np.max(np.abs(self.error[m])) * 1e6) if m.any() else None,
                           "lengths_mm": [float(v * 1e3) for v in g.lengths],
                           "verdicts": {v: int(sum(1 for j in np.flatnonzero(self.layout.position == p)
                                                   if self.verdict[j] == v)) for v in set(self.verdict)}}
        ratio = np.abs(self.error[ok]) / self.limit[ok] if ok.any() else np.zeros(0)
        return {"mpe": self.mpe.text(), "measurements": int(len(self.error)), "measured": int(ok.sum()),
                "max_abs_error_um": self.max_abs_error * 1e6 if np.isfinite(self.max_abs_error) else None,
                "max_error_over_mpe": float(ratio.max()) if ratio.size else None,
                "passed": int(sum(v == "pass" for v in self.verdict)),
                "failed": int(sum(v == "fail" for v in self.verdict)),
                "undecided": int(sum(v == "undecided" for v in self.verdict)),
                "verdict": self.overall, "positions": per}


def measured_lengths(layout: E0Layout, centres, ball_radius: float | None = None, directions=None) -> np.ndarray:
    """Each measurement's length from its two measured ball centres (M, 2, 3) [m] (NaN where missing).

    ``directions`` (M, 2, 3): the approach directions the touches were made along (default the
    layout's nominal ones; the aligned ones after ``aligned_touches``).
    """
    b = np.asarray(centres, float).reshape(len(layout), 2, 3)
    r = layout.ball_radius if ball_radius is None else float(ball_radius)
    n = -(layout.directions if directions is None else np.asarray(directions, float).reshape(len(layout), 2, 3))
    s = b - r * n
    return np.linalg.norm(s[:, 1] - s[:, 0], axis=1)


def evaluate_e0(layout: E0Layout, centres, mpe: MPE, u=0.0, ball_radius: float | None = None,
                directions=None) -> E0Result:
    """Errors and verdicts of the 105 lengths from the measured ball centres (M, 2, 3) [m].

    ``u``: the standard uncertainty of each error [m] (scalar or (M,)); 0: pass where |E| <= MPE.
    ``ball_radius``: the effective ball radius the lengths are compensated with (default the layout's);
    ``directions``: the approach directions used (``measured_lengths``).
    """
    b = np.asarray(centres, float).reshape(len(layout), 2, 3)
    L = measured_lengths(layout, b, ball_radius, directions)
    E = L - layout.length
    lim = mpe.limit(layout.length)
    uu = np.broadcast_to(np.asarray(u, float), E.shape).astype(float)
    verdict = [decide(E[j], uu[j], -lim[j], lim[j]) if np.isfinite(E[j]) else "not measured"
               for j in range(len(E))]
    return E0Result(layout=layout, mpe=mpe, measured_centres=b, measured=L, error=E, limit=lim, u=uu,
                    verdict=verdict)


def run_e0(layout: E0Layout, measure, mpe: MPE, u=0.0, ball_radius: float | None = None,
           align: bool = True, per_position: bool = False) -> E0Result:
    """E0 with ``measure(nominal ball centres (N, 3), approach directions (N, 3)) -> measured centres (N, 3)``.

    ``per_position``: ``measure(p)`` gives position p's measure callable instead (a model that
    needs the gauge where it is, e.g. the virtual CMM's surface).

    ``measure`` is called per position (the gauge is moved between positions): with ``align``
    first with ``alignment_touches``, then with the touches placed by ``aligned_touches``;
    without, once with the layout's nominal touches. It returns NaN rows for touches it could
    not make.
    """
    mt = np.full((len(layout.touch_contacts), 3), np.nan)
    dt = layout.touch_directions.copy()
    for p in range(len(layout.positions)):
        measure_p = measure(p) if per_position else measure
        t = layout.touches_of(p)
        c, d = layout.touch_contacts[t], layout.touch_directions[t]
        if align:
            ca, da = alignment_touches(layout, p)
            ma = np.asarray(measure_p(ca, da), float).reshape(-1, 3)
            if not np.all(np.isfinite(ma)):
                continue
            c, d = aligned_touches(layout, p, ma)
        m = np.asarray(measure_p(c, d), float).reshape(-1, 3)
        if m.shape != c.shape:
            raise ValueError(f"measure returned {m.shape} points for {c.shape[0]} touches")
        mt[t] = m
        dt[t] = d
    return evaluate_e0(layout, layout.centres(mt), mpe, u, ball_radius, directions=dt[layout.ends])


# ----------------------------------------------------------------------------- probing form and size
@dataclass
class ProbingResult:
    """P_FORM.Sph.1x25 and P_SIZE.Sph.1x25 (ISO 10360-5 style) [m]."""

    p_form: float
    p_size: float
    diameter: float  # LS diameter of the surface (ball radius compensated)
    calibrated_diameter: float
    ball_radius: float  # the one compensated
    n_points: int
    residuals: np.ndarray  # (N,) radial residuals of the ball centres from the LS sphere
    centre: np.ndarray

    def as_dict(self) -> dict:
        return {"P_FORM.Sph.1x25_um": self.p_form * 1e6, "P_SIZE.Sph.1x25_um": self.p_size * 1e6,
                "diameter_mm": self.diameter * 1e3, "calibrated_diameter_mm": self.calibrated_diameter * 1e3,
                "ball_radius_mm": self.ball_radius * 1e3, "points": self.n_points,
                "centre_mm": [float(v * 1e3) for v in self.centre]}


def probing_pattern(centre, radius: float, ball_radius: float):
    """The 25 nominal ball centres at contact and approach directions on a sphere (outside touches)."""
    p, n = F.iso10360_5_sphere_pattern(np.asarray(centre, float), float(radius) + float(ball_radius))
    return p, -n


def probing_form_size(points, calibrated_diameter: float, ball_radius: float) -> ProbingResult:
    """P_FORM (range of the radial distances from the LS sphere) and P_SIZE (LS diameter - calibrated) [m].

    ``points``: measured ball centres (N, 3) of outside touches; the LS sphere of the centres has
    radius R + r, so the surface's diameter is 2 (R_fit - ``ball_radius``).
    """
    p = np.asarray(points, float).reshape(-1, 3)
    fit = F.fit_sphere(p)
    d = 2.0 * (float(fit.radius) - float(ball_radius))
    return ProbingResult(p_form=float(fit.form_error), p_size=d - float(calibrated_diameter), diameter=d,
                         calibrated_diameter=float(calibrated_diameter), ball_radius=float(ball_radius),
                         n_points=len(p), residuals=np.asarray(fit.residuals), centre=np.asarray(fit.centre))


def run_probing(centre, radius: float, ball_radius: float, measure, calibrated_diameter: float | None = None,
                n_points: int = 25) -> ProbingResult:
    """The probing test with ``measure`` (as ``run_e0``'s) on a sphere of ``radius`` at ``centre``."""
    c, d = probing_pattern(centre, radius, ball_radius)
    m = np.asarray(measure(c[:n_points], d[:n_points]), float)
    return probing_form_size(m, 2 * radius if calibrated_diameter is None else calibrated_diameter, ball_radius)
