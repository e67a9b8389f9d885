"""Seed 001's controllers on the force-driven micro-CMM, as LeafSystems (SI units).

Model
-----
``StageDynamicsModel`` evaluates the inverse dynamic model in the three stage
coordinates (``analysis.parallel_dynamics``: W^T projection of the tree's
dynamics) on a stand-alone MultibodyPlant of the *nominal* machine (the
controller's model: nominal geometry, possibly wrong masses). Stage coordinate
s_i = z_i |H_i| (carriage travel along line i); its force is the motor thrust.

Systems (ports)
---------------
TipTrajectorySource         out reference (9: X_d, Xdot_d, Xddot_d)
StageTrajectorySource       out reference (9: z_d, zdot_d, zddot_d), precomputed IK
LaserTipSensor              in plant_state; out tip_state (6: X, Xdot), sample (2: count, t_s),
                            stage_reading (3), noise (3: the noise part of the tip)
                            the exteroceptive measurement (seed 001's camera), sampled
                            every ``period`` and held (zero-order hold).
EncoderTipFK                in position_reported (3), velocity_reported (3);
                            out tip_state (6) by the nominal forward kinematics.
TipPredictor                in tip_state (6), sample (2), acceleration (3);
                            out tip_state (6): the held sample propagated to each control
                            instant with the commanded acceleration (the observer seed
                            001 leaves to future work; exact when the model is exact).
CartesianComputedTorque     in tip_state (6), reference (9); out force_command (3),
                            acceleration (3: omega). tau = IDM(X, Xdot, omega).
JointComputedTorque         in position_reported (3), velocity_reported (3), reference (9);
                            out force_command (3).
AdaptiveStageController     in position_reported, velocity_reported, reference (9);
                            out force_command (3), estimates (2). Slotine-Li (seed 000 /
                            part A) in stage coordinates, parameters = the inertia scales of
                            the carriages and of the suspended tetrahedron.

Timing: the plant steps (step h, finer than the control period) in an
unrestricted update, which the Simulator applies before the discrete updates at
the same time; sensors and encoders sample in their discrete updates every
control period, so at the event at t_k they read the state at t_k + h. The
references pass through a zero-order hold at the control period (shifted by h);
controllers compute their output from their inputs and state only (cached: not
recomputed as time alone advances), so the force computed from the
measurement of the state at t_k + h is applied from the plant step at t_k + h
for one control period: a sampled-data loop with a zero-order hold on the
force and no computation delay.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable, SpatialInertia
from pydrake.systems.framework import LeafSystem, ValueProducer

from analysis import parallel_dynamics as pd
from systems.force_motors import MakeModelPlant
from systems.plant import MassEstimates

GROUPS = ("carriage", "suspended")  # adaptive parameters: inertia scale of each body group


def _group_of(name: str) -> str:
    return "carriage" if name.startswith("carriage") else "suspended"


class StageDynamicsModel:
    """The inverse dynamic model u = M_a(s) sdd + h_a(s, sd) of a machine, from its MultibodyPlant."""

    def __init__(self, machine, masses: MassEstimates | None = None):
        self.machine = machine
        self.plant, self.h = MakeModelPlant(machine, masses)
        self.kin = pd.WarmKinematics(machine)
        self.Hn = np.asarray(self.h.line_norms, float)
        p = self.plant
        self.ctx = p.CreateDefaultContext()
        self.act = np.array([j.velocity_start() for j in self.h.carriage_joints])
        self._W = p.world_frame()
        self._tet = self.h.bodies["tetrahedron"].body_frame()
        self._pairs = [(self.h.bodies[f"runner_{n}"].body_frame(), self.h.bodies[f"carriage_{n}"].body_frame())
                       for n in "bc"]
        # One context per parameter group (the other group's inertias zeroed) for the regressor.
        self.group_ctx = {}
        for g in GROUPS:
            c = p.CreateDefaultContext()
            for name, body in self.h.bodies.items():
                if _group_of(name) != g:
                    body.SetSpatialInertiaInBodyFrame(c, SpatialInertia.Zero())
            self.group_ctx[g] = c
        self.last = None

    # -- configuration -----------------------------------------------------
    def _positions(self, z, legs, R):
        q = np.zeros(self.plant.num_positions())
        for i, j in enumerate(self.h.carriage_joints):
            q[j.position_start()] = z[i] * self.Hn[i]
        rpy = RollPitchYaw(RotationMatrix(self.h.R_ref.T @ R)).vector()
        b = self.h.ball_joint.position_start()
        q[b:b + 3] = rpy
        for i, j in enumerate(self.h.slide_joints):
            q[j.position_start()] = legs[i]
        return q

    def configure(self, z=None, tip=None):
        """Set the model's configuration from stage heights z or from the tip (IK); returns z."""
        if tip is not None:
            z, legs, R, _ = self.kin.inverse(tip)
        else:
            legs, _, R, _ = self.kin.forward(z)
        z = np.asarray(z, float)
        q = self._positions(z, legs, R)
        for c in (self.ctx, *self.group_ctx.values()):
            self.plant.SetPositions(c, q)
        return z

    def _jc(self, ctx):
        p, kV = self.plant, JacobianWrtVariable.kV
        rows = []
        for fr, fc in self._pairs:
            rows.append(p.CalcJacobianTranslationalVelocity(ctx, kV, fr, np.zeros(3), self._W, self._W)
                        - p.CalcJacobianTranslationalVelocity(ctx, kV, fc, np.zeros(3), self._W, self._W))
        return np.vstack(rows)

    def _jcdot_v(self, ctx):
        p, kV = self.plant, JacobianWrtVariable.kV
        o = np.zeros((3, 1))
        out = []
        for fr, fc in self._pairs:
            out.append(p.CalcBiasTranslationalAcceleration(ctx, kV, fr, o, self._W, self._W)[:, 0]
                       - p.CalcBiasTranslationalAcceleration(ctx, kV, fc, o, self._W, self._W)[:, 0])
        return np.concatenate(out)

    def evaluate(self, z=None, sdot=None, tip=None, tip_velocity=None):
        """Model at a configuration (z or tip) and stage rates sdot [m/s along the lines]
        (or the rates that give the tip velocity ``tip_velocity``).

        Returns dict: z, sd, W, w, Ma, ha, Jx (dT/ds), Jxdot_sd (tip bias acceleration), tip.
        """
        p, ctx = self.plant, self.ctx
        z = self.configure(z=z, tip=tip)
        Jc = self._jc(ctx)
        W = pd.velocity_basis(Jc, self.act)
        Jt = p.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, self._tet, np.zeros(3),
                                                 self._W, self._W)
        Jx = Jt @ W
        if tip_velocity is not None:
            sd = np.linalg.solve(Jx, np.asarray(tip_velocity, float))
        else:
            sd = np.zeros(3) if sdot is None else np.asarray(sdot, float)
        p.SetVelocities(ctx, W @ sd)
        w = pd.bias_acceleration(Jc, self._jcdot_v(ctx), self.act)
        M = p.CalcMassMatrix(ctx)
        Ma, ha = pd.reduced_dynamics(M, W, w, p.CalcBiasTerm(ctx), p.CalcGravityGeneralizedForces(ctx))
        at = p.CalcBiasTranslationalAcceleration(ctx, JacobianWrtVariable.kV, self._tet, np.zeros((3, 1)),
                                                 self._W, self._W)[:, 0]
        tip = self.h.bodies["tetrahedron"].EvalPoseInWorld(ctx).translation()
        out = dict(z=z, sd=sd, W=W, w=w, Ma=Ma, ha=ha, Jx=Jx, Jxdot_sd=at + Jt @ w, tip=tip, Jc=Jc, M=M)
        self.last = out
        return out

    def inverse_dynamics(self, z, sdot, sddot):
        """u = W^T [M (W sdd + w) + C v - tau_g]: the actuator forces [N] (Khalil's projection)."""
        e = self.evaluate(z=z, sdot=sdot)
        return e["Ma"] @ np.asarray(sddot, float) + e["ha"]

    def inverse_dynamics_tree(self, z, sdot, sddot):
        """Second implementation of the same: the projection of plant.CalcInverseDynamics."""
        from pydrake.multibody.tree import MultibodyForces

        e = self.evaluate(z=z, sdot=sdot)
        p, ctx = self.plant, self.ctx
        f = MultibodyForces(p)
        p.CalcForceElementsContribution(ctx, f)  # gravity
        vdot = e["W"] @ np.asarray(sddot, float) + e["w"]
        return pd.project(e["W"], p.CalcInverseDynamics(ctx, vdot, f))

    def regressor(self, z, sdot, sd_r, sdd_r):
        """Y (3, 2) with Y a = M_a sdd_r + C_a(s, sdot) sd_r + g_a for inertia scales a (GROUPS).

        C_a by polarisation of the quadratic Coriolis term (analysis.parallel_dynamics).
        """
        p = self.plant
        z = self.configure(z=z)
        Jc = self._jc(self.ctx)
        W = pd.velocity_basis(Jc, self.act)
        sdot, sd_r, sdd_r = (np.asarray(x, float) for x in (sdot, sd_r, sdd_r))
        Y = np.zeros((3, len(GROUPS)))
        # quadratic terms at the two polarisation velocities
        quad = {}
        for sign in (+1.0, -1.0):
            v = W @ (sdot + sign * sd_r)
            for c in (self.ctx, *self.group_ctx.values()):
                p.SetVelocities(c, v)
            w = pd.bias_acceleration(Jc, self._jcdot_v(self.ctx), self.act)
            for g, c in self.group_ctx.items():
                quad[(g, sign)] = W.T @ (p.CalcMassMatrix(c) @ w + p.CalcBiasTerm(c))
        for k, (g, c) in enumerate(self.group_ctx.items()):
            Mg = W.T @ p.CalcMassMatrix(c) @ W
            gg = -W.T @ p.CalcGravityGeneralizedForces(c)
            Y[:, k] = Mg @ sdd_r + pd.polarised_coriolis(quad[(g, 1.0)], quad[(g, -1.0)]) + gg
        return Y


def _law_cache(system: LeafSystem, calc, description="control law"):
    """The control law's tuple, recomputed only when an input or the state changes (not with
    time alone: with a plant step finer than the control period, the force is held)."""
    model = AbstractValue.Make((None,))
    return system.DeclareCacheEntry(description=description,
                                    value_producer=ValueProducer(allocate=model.Clone, calc=calc),
                                    prerequisites_of_calc={system.all_input_ports_ticket(),
                                                           system.all_state_ticket(),
                                                           system.all_parameters_ticket()})


# --------------------------------------------------------------------------
# References
# --------------------------------------------------------------------------
class TipTrajectorySource(LeafSystem):
    """Cartesian reference of a ``QuinticMove``: X_d, Xdot_d at t + ``time_shift`` and Xddot_d
    at t + time_shift + ``accel_lead``.

    With the force held for a control period T, the acceleration to feed forward is
    the interval's mean, Xddot_d(t + T/2) to second order: ``accel_lead`` = T/2.
    """

    def __init__(self, move: pd.QuinticMove, time_shift: float = 0.0, accel_lead: float = 0.0):
        super().__init__()
        self.move = move
        self.shift, self.lead = float(time_shift), float(accel_lead)
        self.DeclareVectorOutputPort("reference", 9, self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, out):
        t = context.get_time() + self.shift
        x, xd, _ = self.move(t)
        out.SetFromVector(np.concatenate([x, xd, self.move(t + self.lead)[2]]))


class StageTrajectorySource(LeafSystem):
    """Joint-space reference (z_d, zdot_d, zddot_d), linearly interpolated from samples."""

    def __init__(self, t, z, zd, zdd, time_shift: float = 0.0):
        super().__init__()
        self._t = np.asarray(t, float) - float(time_shift)
        self._y = np.hstack([z, zd, zdd])
        self.DeclareVectorOutputPort("reference", 9, self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, out):
        t = context.get_time()
        out.SetFromVector(np.array([np.interp(t, self._t, self._y[:, k]) for k in range(9)]))


# --------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------
class LaserTipSensor(LeafSystem):
    """Exteroceptive tip measurement: laser legs + stage readings, trilaterated (nominal geometry).

    Every ``period`` the sensor samples the plant: laser readings r_i = l_i -
    d_i(true) + noise (uniform +-``laser_noise``), laser rates ldot_i (1 +
    relative error) and the stage readings (``encoder``: the same encoder model
    the motors use, sampled at the same instant), then forms
    l_i = r_i + d_i(nominal) and the tip and its velocity
    (``analysis.parallel_dynamics.laser_tip``). Outputs are held until the next
    sample (zero-order hold); ``sample`` = (count, sample time).
    """

    def __init__(self, plant, handles, machine_nominal, true_dead_distance, encoder, period: float,
                 laser_noise: float = 50e-6, rate_relative_error: float = 0.01, random_seed: int = 0,
                 initial_tip_state=None, stamp_offset: float | None = None):
        super().__init__()
        if not period > 0:
            raise ValueError(f"period must be > 0 s, got {period!r}")
        self.machine = machine_nominal
        self.period = float(period)
        self.stamp_offset = float(plant.time_step() if stamp_offset is None else stamp_offset)
        self.encoder = encoder
        self.laser_noise = float(laser_noise)
        self.rate_error = float(rate_relative_error)
        self._d_true = np.asarray(true_dead_distance, float)
        self._rng = np.random.default_rng([int(random_seed), 0x1A5E])
        nq = plant.num_positions()
        self._iq = np.array([j.position_start() for j in handles.slide_joints])
        self._iv = nq + np.array([j.velocity_start() for j in handles.slide_joints])
        self._icq = np.array([j.position_start() for j in handles.carriage_joints])
        self._icv = nq + np.array([j.velocity_start() for j in handles.carriage_joints])
        self._Hn = np.asarray(handles.line_norms, float)
        self._in = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        x0 = np.zeros(6) if initial_tip_state is None else np.asarray(initial_tip_state, float)
        self._g = self.DeclareDiscreteState(np.concatenate([x0, [0.0, 0.0], np.zeros(6)]))
        self.DeclareVectorOutputPort("tip_state", 6, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._g).get_value()[:6]), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("sample", 2, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._g).get_value()[6:8]), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("stage_reading", 3, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._g).get_value()[8:11]), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("noise", 3, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._g).get_value()[11:14]), prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    def measure(self, x):
        """(tip_state (6), z_read (3), noise (3)) from a plant state vector x (draws the noise).

        noise: the measured tip minus the same estimator on noise-free readings (the
        geometric errors stay in both): the sensor noise as seen at the tip.
        """
        legs, ldot = x[self._iq], x[self._iv]
        z, zd = x[self._icq] / self._Hn, x[self._icv] / self._Hn
        zr, vr = self.encoder.read(self._rng, z, zd)
        r = legs - self._d_true + self._rng.uniform(-1, 1, 3) * self.laser_noise
        rd = ldot * (1.0 + self._rng.uniform(-1, 1, 3) * self.rate_error)
        T, Td, _ = pd.laser_tip(self.machine, zr, r + self.machine.d, vr, rd)
        z0 = z + np.asarray(self.encoder.zero_offset, float)
        T0, _, _ = pd.laser_tip(self.machine, z0, legs - self._d_true + self.machine.d, zd, ldot)
        return np.concatenate([T, Td]), zr, T - T0

    def _update(self, context, discrete_state):
        old = context.get_discrete_state(self._g).get_value()
        tip, zr, noise = self.measure(self._in.Eval(context))
        discrete_state.get_mutable_vector(self._g).SetFromVector(
            np.concatenate([tip, [old[6] + 1.0, context.get_time() + self.stamp_offset], zr, noise]))


class EncoderTipFK(LeafSystem):
    """Tip state from the stage readings by the nominal forward kinematics: X = FK(z), Xdot = J(z) zdot."""

    def __init__(self, machine_nominal):
        super().__init__()
        self.kin = pd.WarmKinematics(machine_nominal)
        self._z = self.DeclareVectorInputPort("position_reported", 3)
        self._v = self.DeclareVectorInputPort("velocity_reported", 3)
        self.DeclareVectorOutputPort("tip_state", 6, self._calc,
                                     prerequisites_of_calc={self.all_input_ports_ticket()})

    def _calc(self, context, out):
        z = self._z.Eval(context)
        legs, T, R, A = self.kin.forward(z)
        out.SetFromVector(np.concatenate([T, self.kin.tip_jacobian(legs, A) @ self._v.Eval(context)]))


class TipPredictor(LeafSystem):
    """Propagates the held exteroceptive sample to the control instants with the commanded acceleration.

    Runs every ``period`` (the control period). State (x_hat (3), v_hat (3),
    count): the estimate for the start of the coming hold interval, t_k + h
    (h = the plant's step: the force computed now applies from the plant step at
    t_k + h, see the module docstring). Update at t_k: the acceleration omega the
    controller commanded for the interval now ending (its output, read before
    this update) propagates the estimate by one period; a new sample (count
    changed, stamped t_s) is propagated from t_s to t_k + h with the same omega
    and blended in (``gain`` = 1: reset to it). Between samples the estimate is
    the model's (double-integrator) prediction: exact when the model is.
    """

    def __init__(self, period: float, stamp_offset: float, gain: float = 1.0, initial_tip_state=None):
        super().__init__()
        if not 0 < gain <= 1:
            raise ValueError(f"gain must be in (0, 1], got {gain!r}")
        self.period, self.gain, self.offset = float(period), float(gain), float(stamp_offset)
        self._meas = self.DeclareVectorInputPort("tip_state", 6)
        self._sample = self.DeclareVectorInputPort("sample", 2)
        self._acc = self.DeclareVectorInputPort("acceleration", 3)
        x0 = np.zeros(6) if initial_tip_state is None else np.asarray(initial_tip_state, float)
        self._g = self.DeclareDiscreteState(np.concatenate([x0, [0.0]]))
        self.DeclareVectorOutputPort("tip_state", 6, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._g).get_value()[:6]), prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    @staticmethod
    def _propagate(x, v, a, dt):
        return x + v * dt + 0.5 * a * dt * dt, v + a * dt

    def _update(self, context, discrete_state):
        s = context.get_discrete_state(self._g).get_value().copy()
        t = context.get_time()
        omega = self._acc.Eval(context)
        x, v = self._propagate(s[0:3], s[3:6], omega, self.period)
        count, t_s = self._sample.Eval(context)
        if count != s[6]:
            m = self._meas.Eval(context)
            xm, vm = self._propagate(m[0:3], m[3:6], omega, t + self.offset - t_s)
            x, v = x + self.gain * (xm - x), v + self.gain * (vm - v)
            s[6] = count
        s[0:3], s[3:6] = x, v
        discrete_state.get_mutable_vector(self._g).SetFromVector(s)


# --------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------
class CartesianComputedTorque(LeafSystem):
    """Cartesian computed torque (seed 001 Figs 8, 10): tau = IDM(X, Xdot, omega).

    omega = Xdd_d + Kd (Xd_d - Xd) + Kp (X_d - X) + Ki int(X_d - X) (gains from
    ``pid_gains(pole)``, triple pole); the model is evaluated at the measured pose
    (its stage coordinates by the inverse kinematics, the parallel robot's easy
    direction) and sdd = Jx^-1 (omega - Jxdot sd), u = M_a sdd + h_a. The
    integral is clamped to +-``integral_limit`` [m s].
    """

    def __init__(self, model: StageDynamicsModel, pole: float, period: float,
                 integral_limit: float = 1e-3, use_integral: bool = True):
        super().__init__()
        self.model = model
        self.gains = pd.pid_gains(pole)
        if not use_integral:
            self.gains = (self.gains[0], self.gains[1], 0.0)
        self.period = float(period)
        self.ilim = float(integral_limit)
        self._x = self.DeclareVectorInputPort("tip_state", 6)
        self._ref = self.DeclareVectorInputPort("reference", 9)
        self._gi = self.DeclareDiscreteState(np.zeros(3))
        self._cache = _law_cache(self, self._calc_law)
        self.DeclareVectorOutputPort("force_command", 3, lambda c, o: o.SetFromVector(self._law(c)[0]))
        self.DeclareVectorOutputPort("acceleration", 3, lambda c, o: o.SetFromVector(self._law(c)[1]))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    def _law(self, context):
        return self._cache.Eval(context)

    def _calc_law(self, context, value):
        xs = self._x.Eval(context)
        ref = self._ref.Eval(context)
        X, Xd = xs[:3], xs[3:]
        integral = context.get_discrete_state(self._gi).get_value()
        omega = pd.cartesian_acceleration_command(ref, X, Xd, integral, self.gains)
        m = self.model
        e = m.evaluate(tip=X, tip_velocity=Xd)
        sdd = np.linalg.solve(e["Jx"], omega - e["Jxdot_sd"])
        u = e["Ma"] @ sdd + e["ha"]
        value.set_value((u, omega))

    def _update(self, context, discrete_state):
        xs = self._x.Eval(context)
        ref = self._ref.Eval(context)
        i = context.get_discrete_state(self._gi).get_value() + (ref[:3] - xs[:3]) * self.period
        discrete_state.get_mutable_vector(self._gi).SetFromVector(np.clip(i, -self.ilim, self.ilim))


class JointComputedTorque(LeafSystem):
    """Joint-space computed torque (seed 001 Fig. 5): PID on the stage readings about z_d = IK(X_d)."""

    def __init__(self, model: StageDynamicsModel, pole: float, period: float, integral_limit: float = 1e-3):
        super().__init__()
        self.model = model
        self.gains = pd.pid_gains(pole)
        self.period = float(period)
        self.ilim = float(integral_limit)
        self._z = self.DeclareVectorInputPort("position_reported", 3)
        self._v = self.DeclareVectorInputPort("velocity_reported", 3)
        self._ref = self.DeclareVectorInputPort("reference", 9)
        self._gi = self.DeclareDiscreteState(np.zeros(3))
        self._cache = _law_cache(self, self._calc_law)
        self.DeclareVectorOutputPort("force_command", 3, lambda c, o: o.SetFromVector(self._cache.Eval(c)[0]))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    def _calc_law(self, context, value):
        z, zd, ref = self._z.Eval(context), self._v.Eval(context), self._ref.Eval(context)
        integral = context.get_discrete_state(self._gi).get_value()
        omega_z = pd.cartesian_acceleration_command(ref, z, zd, integral, self.gains)
        Hn = self.model.Hn
        e = self.model.evaluate(z=z, sdot=Hn * zd)
        value.set_value((e["Ma"] @ (Hn * omega_z) + e["ha"],))

    def _update(self, context, discrete_state):
        z, ref = self._z.Eval(context), self._ref.Eval(context)
        i = context.get_discrete_state(self._gi).get_value() + (ref[:3] - z) * self.period
        discrete_state.get_mutable_vector(self._gi).SetFromVector(np.clip(i, -self.ilim, self.ilim))


class AdaptiveStageController(LeafSystem):
    """Slotine-Li adaptive law (part A, seed 000) on the stage coordinates s = z |H|.

    s_r-dot = sd_d - lam e, sigma = sd - s_r-dot, u = Y(s, sd, s_r-dot, s_r-ddot) a_hat - K_D sigma,
    a_hat <- a_hat - Gamma Y^T sigma dt (discrete, every ``period``). a = inertia scales of
    (carriages, suspended tetrahedron with runners) relative to the model's masses.
    """

    def __init__(self, model: StageDynamicsModel, lam: float, KD: float, Gamma, period: float, a_hat0):
        super().__init__()
        self.model = model
        self.lam, self.KD = float(lam), float(KD)
        self.Gamma = np.diag(np.asarray(Gamma, float))
        self.period = float(period)
        self._z = self.DeclareVectorInputPort("position_reported", 3)
        self._v = self.DeclareVectorInputPort("velocity_reported", 3)
        self._ref = self.DeclareVectorInputPort("reference", 9)
        self._ga = self.DeclareDiscreteState(np.asarray(a_hat0, float))
        self._cache = _law_cache(self, self._calc_law)
        self.DeclareVectorOutputPort("force_command", 3, lambda c, o: o.SetFromVector(self._cache.Eval(c)[0]))
        self.DeclareStateOutputPort("estimates", self._ga)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)

    def _calc_law(self, context, value):
        Hn = self.model.Hn
        z, zd, ref = self._z.Eval(context), self._v.Eval(context), self._ref.Eval(context)
        refs = np.concatenate([Hn * ref[0:3], Hn * ref[3:6], Hn * ref[6:9]])
        s, sd = Hn * z, Hn * zd
        sd_r, sdd_r, sigma = pd.slotine_li_reference(refs, s, sd, self.lam)
        Y = self.model.regressor(z, sd, sd_r, sdd_r)
        a = context.get_discrete_state(self._ga).get_value()
        value.set_value((Y @ a - self.KD * sigma, -(self.Gamma @ (Y.T @ sigma))))

    def _update(self, context, discrete_state):
        a = context.get_discrete_state(self._ga).get_value()
        discrete_state.get_mutable_vector(self._ga).SetFromVector(a + self._cache.Eval(context)[1] * self.period)
