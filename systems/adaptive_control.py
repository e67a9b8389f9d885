"""Drake LeafSystems for seed 000 (Orbak, ACC 2004): CMM drive plant, adaptive
controllers whose continuous state is the parameter estimate, disturbance sources.

Thin wrappers: the math lives in ``analysis/cmm_drive.py``. SI units on every port.

Ports
-----
CmmDrivePlant:           in  tau (3: N, N m, N), d (3, same units)
                         out state (6: x m, theta rad, x3 m, and their rates)
XAccelerometer:          in  state (6), d (3)     out x_ddot (1, m/s^2)
SineTrajectorySource:    out reference ((order+1)*n: y, y', y'', ...)
MultiInputAdaptiveController:  in state (6), q_desired (9: q_d, qd_d, qdd_d)
                         out tau (3), s (3, m/s or rad/s), estimates (10)
SingleInputAdaptiveController: in state (6), x_ddot (1), x_desired (4)
                         out tau (3: (0, 0, F)), s (1, m/s^2), estimates (1+n)
DisturbanceSource:       in  state (6) [belt kind], s (3) [adversarial kind]
                         out d (3)
build_multibody_cmm():   the same drive as a MultibodyPlant (second implementation, used
                         by the tests to cross-check H, C, K).

The single-input controller needs x'' (the paper's section IV.C treats x, x', x'' as
the measured states); XAccelerometer provides it from the plant side.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (BasicVector, ContinuousStateIndex, LeafSystem,
                                       ValueProducer)

from analysis import cmm_drive as cd


def _check_gain(name: str, value, allow_zero: bool = False) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    bad = ~np.isfinite(arr) | (arr < 0) | ((arr == 0) & (not allow_zero))
    if bad.any():
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {rel} and finite, got {value!r}")
    return arr


class CmmDrivePlant(LeafSystem):
    """H q'' + C q' + K q = tau + d (eq (6)) with H, C, K of eqs (3)-(5).

    Continuous state z = (x, theta, x3, x', theta', x3'), SI.
    """

    def __init__(self, params: cd.CmmDriveParams | None = None):
        super().__init__()
        self.params = params or cd.CmmDriveParams()
        H, C, K = self.params.matrices()
        self._Hinv = np.linalg.inv(H)
        self._C, self._K = C, K
        self.DeclareContinuousState(3, 3, 0)
        self.tau_port = self.DeclareVectorInputPort("tau", 3)
        self.d_port = self.DeclareVectorInputPort("d", 3)
        self.DeclareStateOutputPort("state", ContinuousStateIndex(0))

    def DoCalcTimeDerivatives(self, context, derivatives):
        z = context.get_continuous_state_vector().CopyToVector()
        q, qd = z[:3], z[3:]
        tau = self.tau_port.Eval(context)
        d = self.d_port.Eval(context)
        qdd = self._Hinv @ (tau + d - self._C @ qd - self._K @ q)
        derivatives.get_mutable_vector().SetFromVector(np.concatenate([qd, qdd]))


class XAccelerometer(LeafSystem):
    """Accelerometer on body M: x'' = (d1 - C[0] q' - K[0] q)/(M + m), m/s^2.

    Section IV.C treats (x, x', x'') as measured. This sensor is valid in the
    single-input configuration (tau1 = 0: nothing but the belts and d act on M), which
    is why it does not read tau (reading it would make a spurious algebraic loop
    F -> tau -> x'' -> F at port granularity, although x'' never depends on tau3).
    """

    def __init__(self, params: cd.CmmDriveParams | None = None):
        super().__init__()
        self.params = params or cd.CmmDriveParams()
        H, C, K = self.params.matrices()
        self._m, self._C0, self._K0 = H[0, 0], C[0], K[0]
        self.state_port = self.DeclareVectorInputPort("state", 6)
        self.d_port = self.DeclareVectorInputPort("d", 3)
        self.DeclareVectorOutputPort("x_ddot", 1, self._calc)

    def _calc(self, context, output):
        z = self.state_port.Eval(context)
        d = self.d_port.Eval(context)
        output.SetAtIndex(0, (d[0] - self._C0 @ z[3:] - self._K0 @ z[:3]) / self._m)


class SineTrajectorySource(LeafSystem):
    """Reference y_d(t) and its derivatives up to ``order``, stacked (SI)."""

    def __init__(self, trajectory: cd.SineTrajectory, order: int = 2):
        super().__init__()
        if order < 0:
            raise ValueError(f"order must be >= 0, got {order!r}")
        self.trajectory, self.order = trajectory, order
        self.DeclareVectorOutputPort("reference", (order + 1) * trajectory.size, self._calc,
                                     prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        output.SetFromVector(self.trajectory.derivatives(context.get_time(), self.order))


def _declare_law_cache(system: LeafSystem, calc):
    """A cache entry holding the control law's tuple, so that the output ports and the
    time derivatives share one evaluation per context."""
    model = AbstractValue.Make((None,))
    return system.DeclareCacheEntry(
        description="control law", value_producer=ValueProducer(allocate=model.Clone,
                                                                calc=calc),
        prerequisites_of_calc={system.all_sources_ticket()})


class MultiInputAdaptiveController(LeafSystem):
    """Slotine-Li adaptive control (sections IV.A and IV.B); state = a_hat (10).

    tau = Y(qdd_r, q', q) a_hat - Kd s,  a_hat' = -Gamma Y^T s_Delta.
    phi = 0: no boundary layer, s_Delta = s (case A). phi > 0: dead zone (case B).
    """

    def __init__(self, lam: float, Kd, Gamma, phi: float = 0.0, a_hat0=None):
        super().__init__()
        self.lam = float(_check_gain("lambda", lam)[0])
        kd = _check_gain("K_d", Kd)
        self.Kd = np.diag(kd) if kd.size == 3 else np.eye(3) * kd[0]
        g = _check_gain("Gamma", Gamma)
        if g.size != 10:
            raise ValueError(f"Gamma must have 10 diagonal entries, got {Gamma!r}")
        self.Gamma = np.diag(g)
        self.phi = float(_check_gain("phi", phi, allow_zero=True)[0])
        a0 = np.zeros(10) if a_hat0 is None else np.asarray(a_hat0, dtype=float)
        if a0.shape != (10,):
            raise ValueError(f"a_hat0 must have 10 entries, got {a_hat0!r}")
        self.DeclareContinuousState(BasicVector(a0))
        self.state_port = self.DeclareVectorInputPort("state", 6)
        self.ref_port = self.DeclareVectorInputPort("q_desired", 9)
        self._law_cache = _declare_law_cache(self, self._calc_law)
        self.DeclareVectorOutputPort("tau", 3, lambda c, o: o.SetFromVector(self._law(c)[0]))
        self.DeclareVectorOutputPort("s", 3, lambda c, o: o.SetFromVector(self._law(c)[2]))
        self.DeclareStateOutputPort("estimates", ContinuousStateIndex(0))

    def _law(self, context):
        """(tau, a_hat_dot, s), computed once per context (cache entry)."""
        return self._law_cache.Eval(context)

    def _calc_law(self, context, value):
        z = self.state_port.Eval(context)
        ref = self.ref_port.Eval(context)
        a_hat = context.get_continuous_state_vector().CopyToVector()
        value.set_value(
            cd.multi_input_law(z, ref, a_hat, self.lam, self.Kd, self.Gamma, self.phi))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetFromVector(self._law(context)[1])


class SingleInputAdaptiveController(LeafSystem):
    """Adaptive sliding control from F alone (section IV.C); state = (h_hat, b_hat).

    Uses the companion form h x''' + sum b_i f_i = F (re-derived, see
    ``analysis.cmm_drive.companion_form``). Outputs tau = (0, 0, F).
    Assumes sgn(h) = +1 is known (h = (M+m) m_a/(c1+c2) > 0 for any physical drive).
    """

    def __init__(self, lam: float, k: float, gamma, regressors: str = "full",
                 est0=None, phi: float = 0.0):
        super().__init__()
        if regressors not in cd.COMPANION_REGRESSORS:
            raise ValueError(f"regressors must be one of {sorted(cd.COMPANION_REGRESSORS)},"
                             f" got {regressors!r}")
        self.names = cd.COMPANION_REGRESSORS[regressors]
        n = 1 + len(self.names)
        self.lam = float(_check_gain("lambda", lam)[0])
        self.k = float(_check_gain("k", k)[0])
        g = _check_gain("gamma", gamma)
        if g.size not in (1, n):
            raise ValueError(f"gamma must be a scalar or have {n} entries, got {gamma!r}")
        self.gamma = np.full(n, g[0]) if g.size == 1 else g
        self.phi = float(_check_gain("phi", phi, allow_zero=True)[0])
        e0 = np.zeros(n) if est0 is None else np.asarray(est0, dtype=float)
        if e0.shape != (n,):
            raise ValueError(f"est0 must have {n} entries, got {est0!r}")
        self.DeclareContinuousState(BasicVector(e0))
        self.state_port = self.DeclareVectorInputPort("state", 6)
        self.acc_port = self.DeclareVectorInputPort("x_ddot", 1)
        self.ref_port = self.DeclareVectorInputPort("x_desired", 4)
        self._law_cache = _declare_law_cache(self, self._calc_law)
        self.DeclareVectorOutputPort(
            "tau", 3, lambda c, o: o.SetFromVector([0.0, 0.0, self._law(c)[0]]))
        self.DeclareVectorOutputPort("s", 1, lambda c, o: o.SetAtIndex(0, self._law(c)[2]))
        self.DeclareStateOutputPort("estimates", ContinuousStateIndex(0))

    def _law(self, context):
        """(F, est_dot, s), computed once per context (cache entry)."""
        return self._law_cache.Eval(context)

    def _calc_law(self, context, value):
        z = self.state_port.Eval(context)
        xdd = self.acc_port.Eval(context)[0]
        ref = self.ref_port.Eval(context)
        est = context.get_continuous_state_vector().CopyToVector()
        value.set_value(cd.single_input_law(z, xdd, ref, est, self.lam, self.k, self.gamma,
                                            self.names, self.phi))

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetFromVector(self._law(context)[1])


# ---------------------------------------------------------------------------------
# Disturbances, all with ||d||_2 <= D
# ---------------------------------------------------------------------------------
DISTURBANCE_KINDS = ("none", "constant", "sinusoid", "multisine", "belt", "adversarial")


@dataclass(frozen=True)
class DisturbanceConfig:
    """A bounded disturbance d(q, q', t) in generalised forces (N, N m, N).

    Kinds: none; constant (D along ``direction``); sinusoid (D/sqrt(3) sin(w_i t + p_i)
    per axis); multisine (band-limited pseudo-random: ``n_tones`` tones up to
    ``f_max_hz``, random phases from ``seed``, amplitudes summing to D/sqrt(3) per axis);
    belt (the paper's unmodelled nonlinear belt stiffness: a saturating force
    D tanh(delta1/delta_0) on belt 1, mapped to q through its stretch Jacobian and scaled
    to norm D); adversarial (d = D w/sqrt(|w|^2 + eps^2), w = s + eps*seed_direction:
    pushes along the sliding variable with nearly full norm, smoothed over eps so the
    integrator does not chatter).
    """

    kind: str = "none"
    D: float = 10.0                            # N, bound on ||d||_2 (paper: D = 10)
    direction: tuple = (1.0, 0.0, 0.0)         # constant kind; normalised
    omega: tuple = (7.0, 11.0, 13.0)           # rad/s, sinusoid kind (inside ~15 Hz band)
    phase: tuple = (0.0, 1.0, 2.0)             # rad, sinusoid kind
    n_tones: int = 8                           # multisine kind
    f_max_hz: float = 15.0                     # Hz, multisine band (paper: ~15 Hz bandwidth)
    seed: int = 0                              # multisine phases
    delta_0: float = 0.01                      # m, belt kind: stretch at which force saturates
    eps: float = 1e-3                          # m/s, adversarial smoothing width
    # Adversarial kind: d = D w/sqrt(|w|^2 + eps^2), w = s + eps*seed_direction. From an
    # on-trajectory start s = 0 exactly and d = D s/|s| alone would sit on an unstable
    # equilibrium whose exit direction is set by round-off (results then vary run to
    # run); the seed fixes it. x3 (lightest mass m_a) by default.
    seed_direction: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if self.kind not in DISTURBANCE_KINDS:
            raise ValueError(f"disturbance kind must be one of {DISTURBANCE_KINDS}, "
                             f"got {self.kind!r}")
        _check_gain("D", self.D, allow_zero=True)
        _check_gain("delta_0", self.delta_0)
        _check_gain("eps", self.eps)
        _check_gain("f_max_hz", self.f_max_hz)
        if self.n_tones < 1:
            raise ValueError(f"n_tones must be >= 1, got {self.n_tones!r}")
        for name in ("direction", "seed_direction"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or np.linalg.norm(v) == 0:
                raise ValueError(f"{name} must be a non-zero 3-vector, got {getattr(self, name)!r}")


class DisturbanceSource(LeafSystem):
    """Outputs d (3) with ||d||_2 <= D; see DisturbanceConfig for the kinds.

    Input ``state`` exists only for kind 'belt', input ``s`` only for 'adversarial'.
    """

    def __init__(self, config: DisturbanceConfig, params: cd.CmmDriveParams | None = None):
        super().__init__()
        self.config = config
        params = params or cd.CmmDriveParams()
        c = config
        if c.kind == "multisine":
            rng = np.random.default_rng(c.seed)
            self._w = 2 * math.pi * c.f_max_hz * rng.uniform(0.05, 1.0, size=(3, c.n_tones))
            self._p = rng.uniform(0, 2 * math.pi, size=(3, c.n_tones))
            amp = rng.uniform(0.5, 1.0, size=(3, c.n_tones))
            self._A = amp / amp.sum(axis=1, keepdims=True) * c.D / math.sqrt(3)
        u = np.asarray(c.seed_direction, dtype=float)
        self._seed = u / max(np.linalg.norm(u), 1e-300)
        j1 = np.array([1.0, params.l1, -1.0])
        self._belt_dir = j1 / np.linalg.norm(j1)
        self.state_port = (self.DeclareVectorInputPort("state", 6)
                           if c.kind == "belt" else None)
        self.s_port = (self.DeclareVectorInputPort("s", 3)
                       if c.kind == "adversarial" else None)
        prereq = {self.time_ticket()} if c.kind not in ("belt", "adversarial") \
            else {self.all_sources_ticket()}
        self.DeclareVectorOutputPort("d", 3, self._calc, prerequisites_of_calc=prereq)

    def value(self, t: float, z=None, s=None) -> np.ndarray:
        """d at time t (state z and sliding variable s where the kind needs them)."""
        c = self.config
        if c.kind == "none":
            return np.zeros(3)
        if c.kind == "constant":
            u = np.asarray(c.direction, dtype=float)
            return c.D * u / np.linalg.norm(u)
        if c.kind == "sinusoid":
            return c.D / math.sqrt(3) * np.sin(np.asarray(c.omega) * t + np.asarray(c.phase))
        if c.kind == "multisine":
            return np.sum(self._A * np.sin(self._w * t + self._p), axis=1)
        if c.kind == "belt":
            l1 = self._belt_dir[1] / self._belt_dir[0]
            delta1 = z[0] + l1 * z[1] - z[2]
            # Force opposing the stretch (a stiffening the linear k1 does not capture).
            return -c.D * math.tanh(delta1 / c.delta_0) * self._belt_dir
        # adversarial
        w = np.asarray(s, dtype=float) + c.eps * self._seed
        return c.D * w / math.sqrt(w @ w + c.eps**2)

    def _calc(self, context, output):
        z = self.state_port.Eval(context) if self.state_port is not None else None
        s = self.s_port.Eval(context) if self.s_port is not None else None
        output.SetFromVector(self.value(context.get_time(), z, s))


# ---------------------------------------------------------------------------------
# Optional second implementation: MultibodyPlant (planar body on two belts)
# ---------------------------------------------------------------------------------
def build_multibody_cmm(params: cd.CmmDriveParams | None = None, belt_length: float = 1.0):
    """A continuous MultibodyPlant of the same drive, for cross-checking (H, C, K).

    Body 'beam' (rod M plus point carriage m, inertia composed by Drake) hangs on
    world -> prismatic x -> revolute theta (axis z through the analytic centre of mass
    G) ; body 'actuator' (m_a) on prismatic x3 with joint damping c. Two
    LinearSpringDamper belts of free length ``belt_length`` (m) run along x from the
    actuator to A and B. Returns (plant, context) with the plant finalised and the
    actuator offset so that q = 0 is the unstretched configuration. Generalised positions
    are (x, theta, x3) in that order.
    """
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import (FixedOffsetFrame, LinearSpringDamper, PrismaticJoint,
                                        RevoluteJoint, RotationalInertia, SpatialInertia,
                                        UnitInertia)

    def point_mass(mass, p_BP):
        return SpatialInertia.MakeFromCentralInertia(mass, p_BP, RotationalInertia(0, 0, 0))

    p = params or cd.CmmDriveParams()
    if p.beam_inertia_factor != 1.0 / 12.0 or p.carriage_own_inertia != 0.0:
        raise ValueError("build_multibody_cmm models a uniform rod and a point carriage; "
                         f"got beam_inertia_factor={p.beam_inertia_factor!r}, "
                         f"carriage_own_inertia={p.carriage_own_inertia!r}")
    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    # Beam body frame: origin at end A, y along the beam. Drake composes the inertia
    # (rod about its end + point carriage) independently of CmmDriveParams.I_CM.
    inertia = SpatialInertia.ThinRodWithMassAboutEnd(p.M, p.L, [0.0, 1.0, 0.0])
    if p.m > 0:
        inertia += point_mass(p.m, [0.0, p.y_carriage, 0.0])
    beam = plant.AddRigidBody("beam", inertia)
    # Massless-ish intermediate body between the x slide and the theta pivot.
    slider = plant.AddRigidBody(
        "slider", SpatialInertia(1e-9, [0, 0, 0], UnitInertia(1e-9, 1e-9, 1e-9)))
    actuator = plant.AddRigidBody("actuator", point_mass(p.m_a, [0.0, 0.0, 0.0]))
    plant.AddJoint(PrismaticJoint("x", plant.world_frame(), slider.body_frame(),
                                  [1.0, 0.0, 0.0]))
    pivot = plant.AddFrame(FixedOffsetFrame("G_on_beam", beam.body_frame(),
                                            RigidTransform([0.0, p.y_G, 0.0])))
    plant.AddJoint(RevoluteJoint("theta", slider.body_frame(), pivot, [0.0, 0.0, 1.0]))
    plant.AddJoint(PrismaticJoint("x3", plant.world_frame(), actuator.body_frame(),
                                  [1.0, 0.0, 0.0], damping=p.c))
    # Belts along x: actuator point (x3 - belt_length, y - y_G) to beam point y.
    y_B = p.L if p.y_B is None else p.y_B
    for k, c, y in ((p.k1, p.c1, p.y_A), (p.k2, p.c2, y_B)):
        plant.AddForceElement(LinearSpringDamper(
            actuator, [-belt_length, y - p.y_G, 0.0], beam, [0.0, y, 0.0],
            belt_length, k, c))
    plant.Finalize()
    return plant, plant.CreateDefaultContext()
