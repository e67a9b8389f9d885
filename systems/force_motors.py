"""Force-driven stages: the micro-CMM on linear motors (issue 6 Part B).

``ForceDrivenStages`` is the motors system of a machine whose three stages are
linear motors with encoders (the drive the thesis meant; seed 001's Isoglide has
them): it takes force commands instead of position targets and drives the plant's
actuation input, with a force limit. Ports (SI):

in   force_command (3, N)       thrust each motor is asked for (along its line).
in   stop (1)                   > 0.5: ignore the commands, hold the carriages where
                                they were when stop rose (a stiff position servo in
                                the amplifier, on top of the last command). Optional.
in   carriage_state (6)         true pivot heights z (m) and rates (m/s) from the plant.
out  actuation (3, N)           the force applied: the command clipped to +-force_limit
                                (direct feedthrough; to the plant's actuation input).
out  position_reported (3, m)   encoder reading of the pivot heights: true + zero
                                offset + noise, quantised; sampled every ``period``.
out  velocity_reported (3, m/s) encoder velocity (true x (1 + relative error)).
out  status (3)                 0 idle, 20 moving, 13 saturated (the command exceeds
                                the force limit: the force analogue of Zaber's
                                "stalled", the drive cannot do what it is told).

Same port names as ``systems.motors.ZaberStages`` except ``force_command`` for
``position_command`` and the extra ``velocity_reported``.

``AddForceDrivenPlant`` builds the closed-chain MultibodyPlant of
``systems.plant.AddMicroCmmPlant`` (same tree, frames, masses, ball
constraints, SAP) with plain force actuators: AddMicroCmmPlant declares PD gains
on its actuators, and a PD-controlled actuator ignores the actuation input
unless its desired-state port is driven (verified on drake 1.51.1: with the
desired-state port unconnected the machine falls freely whatever the actuation
input says). No geometry is registered (this study has no contact). A test
checks that the two builders give the same mass matrix and gravity forces, so
the copy cannot drift from the original unnoticed.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.plant import MassEstimates, add_machine_tree


# --------------------------------------------------------------------------
# The force-driven plant
# --------------------------------------------------------------------------
def _new_plant(time_step: float):
    from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant

    plant = MultibodyPlant(time_step)
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    return plant


def AddForceDrivenPlant(builder, machine, time_step: float, masses: MassEstimates = None,
                        force_limit: float | None = None):
    """Add the force-driven closed-chain plant to ``builder``; returns (plant, handles). Finalised.

    Discrete (``time_step``), SAP (the ball constraints need it). The actuation
    input is the carriage forces [N] along the stage lines.
    """
    plant = builder.AddNamedSystem("plant", _new_plant(time_step))
    h = add_machine_tree(plant, machine, masses, effort_limit=force_limit, position_controlled=False)
    plant.Finalize()
    return plant, h


def MakeModelPlant(machine, masses: MassEstimates = None):
    """A finalised stand-alone plant (not in a diagram) to evaluate the dynamic model on."""
    plant = _new_plant(1e-3)
    h = add_machine_tree(plant, machine, masses, position_controlled=False)
    plant.Finalize()
    return plant, h


def scaled_masses(masses: MassEstimates, carriage=1.0, runner=1.0, beam=1.0, platform=1.0) -> MassEstimates:
    """MassEstimates with each part's mass (and so its inertia) scaled."""
    from dataclasses import replace

    return replace(masses, carriage=masses.carriage * carriage, runner=masses.runner * runner,
                   beam_per_length=masses.beam_per_length * beam, platform=masses.platform * platform)


# --------------------------------------------------------------------------
# The motors system
# --------------------------------------------------------------------------
@dataclass
class EncoderModel:
    """Linear-motor encoders (SI). Seed 001 takes 1 um joint sensors and 1 % velocity error."""

    noise: float = 1e-6  # uniform +- [m] per sample
    resolution: float = 0.1e-6  # quantisation step [m]
    velocity_relative_error: float = 0.01  # uniform +- fraction of the true rate, per sample
    zero_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # reading - true [m]
    period: float = 1e-3  # sampling period [s]

    def read(self, rng, z, zdot):
        z = np.asarray(z, float)
        zr = z + np.asarray(self.zero_offset, float) + rng.uniform(-1, 1, 3) * self.noise
        if self.resolution > 0:
            zr = np.round(zr / self.resolution) * self.resolution
        vr = np.asarray(zdot, float) * (1.0 + rng.uniform(-1, 1, 3) * self.velocity_relative_error)
        return zr, vr


STATUS_IDLE, STATUS_MOVING, STATUS_SATURATED = 0.0, 20.0, 13.0


class ForceDrivenStages(LeafSystem):
    """Three linear-motor stages, force commanded; see the module docstring."""

    STOP_KP = 2.0e5  # hold servo on stop [N/m]
    STOP_KD = 2.0e3  # [N s/m]

    def __init__(self, machine, initial_state, force_limit: float | None = None,
                 encoder: EncoderModel | None = None, random_seed: int = 0, moving_threshold: float = 1e-5):
        super().__init__()
        self.force_limit = float(machine.stage.peak_thrust if force_limit is None else force_limit)
        if not self.force_limit > 0:
            raise ValueError(f"force_limit must be > 0 N, got {force_limit!r}")
        self.encoder = encoder or EncoderModel()
        if not self.encoder.period > 0:
            raise ValueError("encoder.period must be > 0 s")
        self._rng = np.random.default_rng([int(random_seed), 0xF0CE])
        self._thr = float(moving_threshold)
        x0 = np.asarray(initial_state, dtype=float)
        if x0.shape != (6,):
            raise ValueError(f"initial_state needs (z_a, z_b, z_c, zdot_a, zdot_b, zdot_c), got {initial_state!r}")
        zr, vr = self.encoder.read(np.random.default_rng(0), x0[:3], x0[3:])
        self._cmd = self.DeclareVectorInputPort("force_command", 3)
        self._stop = self.DeclareVectorInputPort("stop", 1)
        self._state = self.DeclareVectorInputPort("carriage_state", 6)
        self._g_pos = self.DeclareDiscreteState(zr)
        self._g_vel = self.DeclareDiscreteState(vr)
        self._g_status = self.DeclareDiscreteState(np.zeros(3))
        # [stop latched, z_stop (3), F_stop (3)]
        self._g_hold = self.DeclareDiscreteState(np.zeros(7))
        self.DeclareVectorOutputPort("actuation", 3, self._calc_actuation)
        self.DeclareStateOutputPort("position_reported", self._g_pos)
        self.DeclareStateOutputPort("velocity_reported", self._g_vel)
        self.DeclareStateOutputPort("status", self._g_status)
        self.DeclarePeriodicDiscreteUpdateEvent(self.encoder.period, 0.0, self._update)

    def _stopped(self, context) -> bool:
        return self._stop.HasValue(context) and float(self._stop.Eval(context)[0]) > 0.5

    def _command(self, context):
        return self._cmd.Eval(context) if self._cmd.HasValue(context) else np.zeros(3)

    def _calc_actuation(self, context, output):
        hold = context.get_discrete_state(self._g_hold).get_value()
        if self._stopped(context):
            x = self._state.Eval(context)
            if hold[0] > 0.5:
                f = hold[4:7] - self.STOP_KP * (x[:3] - hold[1:4]) - self.STOP_KD * x[3:]
            else:  # stop just rose: hold here from now on
                f = np.asarray(self._command(context), float) - self.STOP_KD * x[3:]
        else:
            f = self._command(context)
        output.SetFromVector(np.clip(f, -self.force_limit, self.force_limit))

    def _update(self, context, discrete_state):
        x = self._state.Eval(context)
        zr, vr = self.encoder.read(self._rng, x[:3], x[3:])
        discrete_state.get_mutable_vector(self._g_pos).SetFromVector(zr)
        discrete_state.get_mutable_vector(self._g_vel).SetFromVector(vr)
        cmd = np.asarray(self._command(context), float)
        status = np.where(np.abs(x[3:]) > self._thr, STATUS_MOVING, STATUS_IDLE)
        status = np.where(np.abs(cmd) > self.force_limit, STATUS_SATURATED, status)
        discrete_state.get_mutable_vector(self._g_status).SetFromVector(status)
        hold = context.get_discrete_state(self._g_hold).get_value().copy()
        if self._stopped(context):
            if hold[0] < 0.5:
                hold[:] = np.concatenate([[1.0], x[:3], np.clip(cmd, -self.force_limit, self.force_limit)])
        else:
            hold[0] = 0.0
        discrete_state.get_mutable_vector(self._g_hold).SetFromVector(hold)


def carriage_state_selector(plant, handles) -> np.ndarray:
    """Matrix (6, nx): plant state -> (z, zdot) of the three carriages (z = s / |H|)."""
    nq = plant.num_positions()
    S = np.zeros((6, plant.num_multibody_states()))
    for i, j in enumerate(handles.carriage_joints):
        S[i, j.position_start()] = 1.0 / handles.line_norms[i]
        S[3 + i, nq + j.velocity_start()] = 1.0 / handles.line_norms[i]
    return S


def AddForceDrivenMachine(builder, machine, time_step: float, z0, masses: MassEstimates = None,
                          force_limit: float | None = None, encoder: EncoderModel | None = None,
                          random_seed: int = 0) -> dict:
    """Plant + force-driven motors, wired; starts assembled at rest at pivot heights z0.

    Returns dict(plant, handles, motors, carriage_state (the selector system),
    initial_configuration). The caller connects ``motors.force_command``.
    """
    from pydrake.systems.primitives import MatrixGain

    from systems.plant import set_default_configuration

    plant, h = AddForceDrivenPlant(builder, machine, time_step, masses, force_limit)
    cfg = set_default_configuration(plant, machine, h, z0)
    sel = builder.AddNamedSystem("carriage_state", MatrixGain(carriage_state_selector(plant, h)))
    builder.Connect(plant.get_state_output_port(), sel.get_input_port())
    motors = builder.AddNamedSystem("motors", ForceDrivenStages(
        machine, np.concatenate([np.asarray(z0, float), np.zeros(3)]), force_limit, encoder, random_seed))
    builder.Connect(sel.get_output_port(), motors.GetInputPort("carriage_state"))
    builder.Connect(motors.GetOutputPort("actuation"), plant.get_actuation_input_port(h.instance))
    return dict(plant=plant, handles=h, motors=motors, carriage_state=sel, initial_configuration=cfg)
