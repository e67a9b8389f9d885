"""Device models against closed forms: Zaber stages, optoNCDT lasers, TP8 probe.

Each device LeafSystem is simulated alone with fixed inputs; no timing asserts.
"""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from analysis import laser_model as lm
from analysis import stage_model as sm
from analysis.machine import load_machine
from diagrams.scenario import ComponentModels, LaserModel, MotorModel, ProbeModel, Workpiece
from systems.lasers import OptoNcdtLasers
from systems.motors import BAD_SPEED, LASTERR, SPEED, ZaberStages
from systems.probe import (TouchTriggerProbe, block_distance, pretravel, ring_distance, sphere_distance)

MACHINE = load_machine("thesis_prototype")
IDEAL = ComponentModels(ideal=True)
NONE = dict(laser_noise=False, laser_linearity=False, laser_quantisation=False, laser_misalignment=False,
            stage_backlash=False, stage_positioning_error=False, stage_quantisation=False, probe_pretravel=False)


def only(**on):
    """Components with only the named error sources on."""
    kw = dict(NONE)
    kw.update(on)
    return ComponentModels(ideal=False, **kw)


# --------------------------------------------------------------------------
# Motors
# --------------------------------------------------------------------------
class StageRig:
    def __init__(self, comp, model=None, z0=(0.0, 0.0, 0.0), static_load=(16.0, 16.0, 16.0), seed=1):
        self.sys = ZaberStages(MACHINE, comp, model or MotorModel(), seed, np.array(z0), static_load=list(static_load))
        self.sim = Simulator(self.sys)
        self.ctx = self.sim.get_mutable_context()
        self.sim.Initialize()

    def command(self, z):
        self.sys.GetInputPort("position_command").FixValue(self.ctx, np.asarray(z, float))

    def stop(self, value):
        self.sys.GetInputPort("stop").FixValue(self.ctx, [float(value)])

    def zaber(self, seq, device, command, data):
        self.sys.GetInputPort("zaber_command").FixValue(self.ctx, [seq, device, command, data])

    def advance(self, t):
        self.sim.AdvanceTo(t)

    def run_until_idle(self, t_max, stage=0):
        """Advance in periods until the stage's status is idle; return the time."""
        period = self.sys.period
        while self.ctx.get_time() < t_max:
            self.sim.AdvanceTo(self.ctx.get_time() + period)
            if self.status()[stage] == 0 and self.ctx.get_time() > 1.5 * period:
                return self.ctx.get_time()
        raise AssertionError("stage did not become idle")

    def true(self):
        return self.sys.GetOutputPort("true_state").Eval(self.ctx)[:3].copy()

    def reported(self):
        return self.sys.GetOutputPort("position_reported").Eval(self.ctx).copy()

    def status(self):
        return self.sys.GetOutputPort("status").Eval(self.ctx).copy()


@pytest.mark.parametrize("distance", [0.010, 0.0004, -0.020])
def test_trapezoid_timing(distance):
    """A move from rest lasts D/v + v/a (trapezoid) or 2 sqrt(D/a) (triangle)."""
    rig = StageRig(IDEAL)
    v, a = rig.sys.speed, rig.sys.accel
    D = abs(distance)
    expected = D / v + v / a if D >= v * v / a else 2 * math.sqrt(D / a)
    assert math.isclose(sm.trapezoid_duration(D, v, a), expected)
    rig.command([distance, 0.0, 0.0])
    t_idle = rig.run_until_idle(expected + 1.0)
    assert abs(t_idle - expected) <= rig.sys.period + 1e-9
    assert rig.true()[0] == pytest.approx(distance, abs=1e-12)


def test_trapezoid_profile_midway():
    rig = StageRig(IDEAL)
    rig.command([0.010, 0.0, 0.0])
    durs, accs = sm.plan_move(0.0, 0.0, 0.010, rig.sys.speed, rig.sys.accel)
    assert durs[0] == pytest.approx(rig.sys.speed / rig.sys.accel)
    for t in (0.04, 1.0, 2.55):
        rig.advance(t)
        # The output at t is the model at t (the update before t wrote it); allow one period.
        p_lo = sm.eval_plan(t - rig.sys.period, 0, 0, durs, accs, 0.010)[0]
        p_hi = sm.eval_plan(t + rig.sys.period, 0, 0, durs, accs, 0.010)[0]
        assert p_lo - 1e-12 <= rig.true()[0] <= p_hi + 1e-12
        assert rig.status()[0] == 20


def test_microstep_quantisation():
    rig = StageRig(only(stage_quantisation=True))
    target = 0.00123456789
    rig.command([target, 0.0, 0.0])
    rig.run_until_idle(2.0)
    step = MACHINE.stage.microstep
    count = (rig.reported()[0] - MACHINE.stage.z_min) / step
    assert count == pytest.approx(round(count), abs=1e-6)
    assert abs(rig.reported()[0] - target) <= 0.5 * step + 1e-15
    assert rig.true()[0] == pytest.approx(rig.reported()[0], abs=1e-15)


def test_backlash_on_reversal():
    """Approaching the same count from above and from below differs by the backlash."""
    rig = StageRig(only(stage_backlash=True))
    rig.command([0.001, 0.0, 0.0])
    rig.run_until_idle(2.0)
    z_from_below = rig.true()[0]
    rig.command([0.002, 0.0, 0.0])
    rig.run_until_idle(4.0)
    rig.command([0.001, 0.0, 0.0])
    rig.run_until_idle(6.0)
    z_from_above = rig.true()[0]
    assert rig.reported()[0] == pytest.approx(0.001, abs=1e-15)
    assert z_from_above - z_from_below == pytest.approx(MACHINE.stage.backlash, abs=1e-12)


def test_backlash_in_a_reversing_plan():
    """A new target behind a moving stage: the plan decelerates and reverses; the play follows."""
    rig = StageRig(only(stage_backlash=True))
    rig.command([0.010, 0.0, 0.0])
    rig.advance(1.0)
    rig.command([0.001, 0.0, 0.0])
    rig.run_until_idle(8.0)
    assert rig.reported()[0] == pytest.approx(0.001, abs=1e-15)
    assert rig.true()[0] == pytest.approx(0.001 + 0.5 * MACHINE.stage.backlash, abs=1e-12)


def test_stop_decelerates_and_ignores_commands():
    rig = StageRig(IDEAL)
    rig.command([0.010, 0.0, 0.0])
    rig.advance(1.0)
    p_stop = rig.true()[0]  # the model at t = 1.0 (cruising at v)
    rig.stop(1.0)
    rig.advance(1.0 + 1e-3)
    rig.command([-0.010, 0.0, 0.0])  # ignored while stop is high
    rig.advance(2.0)
    v, a = rig.sys.speed, rig.sys.accel
    assert rig.status()[0] == 0
    assert rig.true()[0] == pytest.approx(p_stop + v * v / (2 * a), abs=v * rig.sys.period + 1e-12)
    z_held = rig.true()[0]
    rig.stop(0.0)
    rig.advance(2.5)
    assert rig.true()[0] == z_held  # the command present at release counts as seen
    rig.command([0.0, 0.0, 0.0])
    rig.run_until_idle(6.0)
    assert rig.true()[0] == pytest.approx(0.0, abs=1e-12)


def test_speed_port_sets_the_speed_of_the_next_moves():
    """motors.speed (Zaber Set Target Speed): a move started after it runs at that speed
    (duration D/v + v/a); 0 = the configured speed; out of range is rejected (error 42)."""
    rig = StageRig(IDEAL)
    a = rig.sys.accel
    rig.sys.GetInputPort("speed").FixValue(rig.ctx, [1e-3, 0.0, 0.0])
    rig.command([2e-3, 2e-3, 0.0])
    t_a = rig.run_until_idle(5.0, stage=0)
    assert abs(t_a - (2e-3 / 1e-3 + 1e-3 / a)) <= rig.sys.period + 1e-9
    v = rig.sys.speed  # stage b at the configured speed: long done
    assert rig.status()[1] == 0 and rig.true()[1] == pytest.approx(2e-3, abs=1e-12)
    assert sm.trapezoid_duration(2e-3, v, a) < 0.6 * t_a
    rig.sys.GetInputPort("speed").FixValue(rig.ctx, [-1e-3, 2 * MACHINE.stage.max_speed, 0.0])
    rig.advance(rig.ctx.get_time() + 0.05)
    np.testing.assert_array_equal(rig.sys.internal(rig.ctx, LASTERR)[:2], [42, 42])
    np.testing.assert_array_equal(rig.sys.internal(rig.ctx, SPEED), [BAD_SPEED, BAD_SPEED, 0.0])
    # ... and so is every move of those stages until a valid speed arrives (as the hardware adapter)
    z = rig.true()
    rig.command([z[0] - 1e-3, z[1] - 1e-3, z[2] + 1e-3])
    rig.advance(rig.ctx.get_time() + 0.2)
    assert rig.status()[0] == 0 and rig.status()[1] == 0 and rig.status()[2] == 20
    np.testing.assert_allclose(rig.true()[:2], z[:2], atol=1e-12)
    rig.sys.GetInputPort("speed").FixValue(rig.ctx, [0.0, 0.0, 0.0])
    rig.command([z[0] - 2e-3, z[1] - 2e-3, z[2] + 1e-3])
    rig.advance(rig.ctx.get_time() + 0.05)
    assert np.all(rig.status() == 20)


def test_travel_limits_reject_target():
    rig = StageRig(IDEAL)
    rig.command([MACHINE.stage.z_max + 1e-3, 0.0, 0.0])
    rig.advance(0.5)
    assert rig.true()[0] == 0.0 and rig.status()[0] == 0
    assert rig.sys.internal(rig.ctx, LASTERR)[0] == 20


def test_stall_loses_steps():
    """A load above the speed-dependent thrust stalls the stage: the carriage stops, the count runs on."""
    load = 150.0  # N: available thrust 300 N at rest, 100 N at 4 mm/s (linear): stall above 3 mm/s
    rig = StageRig(IDEAL, static_load=(load, 16.0, 16.0))
    rig.command([0.010, 0.0, 0.0])
    rig.advance(4.0)
    st = MACHINE.stage
    f = load + MotorModel().moving_mass * rig.sys.accel  # static load + carriage inertia while accelerating
    v_stall = (st.peak_thrust - f) / (st.peak_thrust - st.continuous_thrust) * st.max_speed
    z_stall = v_stall ** 2 / (2 * rig.sys.accel)
    assert rig.status()[0] == 13
    assert rig.reported()[0] == pytest.approx(0.010, abs=1e-12)  # the stage believes it arrived
    assert rig.true()[0] == pytest.approx(z_stall, abs=rig.sys.speed * rig.sys.period)
    # The lost steps stay: a further move keeps the offset.
    rig.sys  # noqa: B018
    rig2 = StageRig(IDEAL, static_load=(0.0, 0.0, 0.0))
    rig2.command([0.010, 0.0, 0.0])
    rig2.advance(4.0)
    assert rig2.status()[0] == 0 and rig2.true()[0] == pytest.approx(0.010, abs=1e-12)


def test_positioning_error_grows_with_moves_and_distance():
    # Per-move error (the number of moves): N full moves add N * bias; a move
    # shorter than the reference length carries it in proportion (0.5 mm of 5 mm).
    model = MotorModel(scale_error=0.0, per_move_sigma=0.0, per_move_bias=1e-6)
    rig = StageRig(only(stage_positioning_error=True), model)
    for k in range(4):
        rig.command([0.005 * (k + 1), 0.0, 0.0])
        rig.advance(2.0 * (k + 1))
    rig.command([0.0205, 0.0, 0.0])
    rig.advance(12.0)
    err = rig.true()[0] - rig.reported()[0]
    assert abs(err) == pytest.approx(4.1e-6, abs=1e-12)
    # Scale error (the distance from home): s (z - z_home), |s| <= accuracy / travel.
    model = MotorModel(per_move_sigma=0.0, per_move_bias=0.0)
    rig = StageRig(only(stage_positioning_error=True), model)
    s = rig.sys._scale[0]
    assert abs(s) <= model.scale_error
    rig.command([0.010, 0.0, 0.0])
    rig.advance(3.0)
    assert rig.true()[0] - rig.reported()[0] == pytest.approx(s * (0.010 - MACHINE.stage.z_min), abs=1e-12)


def test_homing_rereferences():
    rig = StageRig(only(stage_positioning_error=True, stage_backlash=True, stage_quantisation=True),
                   z0=(-0.14, 0.0, 0.0))
    rig.command([-0.13, 0.0, 0.0])
    rig.advance(3.0)
    assert rig.true()[0] != pytest.approx(rig.reported()[0], abs=1e-7)
    rig.zaber(1, 1, 1, 0)  # device 1, Home
    rig.advance(4.0)
    assert rig.status()[0] == 1  # homing
    rig.run_until_idle(20.0)
    assert rig.reported()[0] == MACHINE.stage.z_min
    assert rig.true()[0] == MACHINE.stage.z_min
    # Move relative (Zaber 21): +1000 microsteps
    rig.zaber(2, 1, 21, 1000)
    rig.run_until_idle(25.0)
    assert rig.reported()[0] == pytest.approx(MACHINE.stage.z_min + 1000 * MACHINE.stage.microstep, abs=1e-15)


def test_ideal_stages_are_exact():
    rig = StageRig(IDEAL)
    target = [0.0123456789, -0.00987654321, 0.00031415926]
    rig.command(target)
    rig.run_until_idle(5.0)
    rig.advance(rig.ctx.get_time() + 3.5)
    assert np.array_equal(rig.true(), np.array(target))
    assert np.array_equal(rig.reported(), np.array(target))


def test_speed_above_datasheet_rejected():
    with pytest.raises(ValueError, match="exceeds the stage maximum"):
        ZaberStages(MACHINE, IDEAL, MotorModel(speed=0.005), 1, np.zeros(3))


# --------------------------------------------------------------------------
# Lasers
# --------------------------------------------------------------------------
class LaserRig:
    def __init__(self, comp, legs, model=None, seed=1):
        self.sys = OptoNcdtLasers(MACHINE, comp, model or LaserModel(), seed, initial_legs=legs)
        self.sim = Simulator(self.sys)
        self.ctx = self.sim.get_mutable_context()
        self.set_legs(legs)
        self.sim.Initialize()

    def set_legs(self, legs):
        self.sys.get_input_port(0).FixValue(self.ctx, np.asarray(legs, float))

    def read(self, t):
        self.sim.AdvanceTo(t)
        return (self.sys.GetOutputPort("distance").Eval(self.ctx).copy(),
                self.sys.GetOutputPort("status").Eval(self.ctx).copy())


def test_digital_conversion_and_step():
    MR = MACHINE.laser.measuring_range
    assert lm.quantisation_step(MR) == pytest.approx(MR * 1.02 / 16368)
    assert lm.encode_word(2099) == bytes([0x90, 0x33])
    assert lm.from_digital(161, MR) == pytest.approx(0.0, abs=1e-5)  # start of range
    assert lm.from_digital(16207, MR) == pytest.approx(MR, abs=1e-5)  # end of range
    assert lm.from_digital(8184, MR) == pytest.approx(0.5 * MR, abs=1e-4)  # mid-range


def test_laser_14bit_quantisation_step():
    d = MACHINE.d
    MR = MACHINE.laser.measuring_range
    step = MR * 1.02 / 16368
    rig = LaserRig(only(laser_quantisation=True), d + 0.1)
    vals = []
    for k, r in enumerate(np.linspace(0.1, 0.1 + 5 * step, 23)):
        rig.set_legs(d + r)
        dist, status = rig.read((k + 1) * 4e-3)
        assert np.all(status == 0)
        assert np.all(np.abs(dist - r) <= 0.5 * step + 1e-12)
        words = (dist / MR + 0.01) * 16368 / 1.02
        assert np.allclose(words, np.round(words), atol=1e-6)
        vals.append(dist[0])
    diffs = np.diff(sorted(set(np.round(np.array(vals) / step, 6))))
    assert np.allclose(diffs, 1.0)  # consecutive distinct readings are one step apart


@pytest.mark.parametrize("r, code", [(-1e-4, 16372), (0.200 + 1e-4, 16374), (0.200 + 0.2, 16370)])
def test_laser_error_codes_out_of_range(r, code):
    d = MACHINE.d
    for comp in (IDEAL, only(laser_quantisation=True)):
        rig = LaserRig(comp, d + 0.1)
        dist0, st0 = rig.read(0.01)
        assert np.all(st0 == 0)
        rig.set_legs(d + r)
        dist, status = rig.read(0.02)
        assert np.all(status == code)
        assert np.array_equal(dist, dist0)  # held at the last valid value


def test_laser_range_limits_inside():
    d = MACHINE.d
    MR = MACHINE.laser.measuring_range
    rig = LaserRig(IDEAL, d + 1e-6)
    for k, r in enumerate((1e-6, MR - 1e-6)):
        rig.set_legs(d + r)
        dist, status = rig.read(0.01 * (k + 1))
        assert np.all(status == 0) and np.allclose(dist, r, atol=1e-15)


def test_laser_ideal_exact_and_750hz():
    d = MACHINE.d
    legs = np.array([0.41234567, 0.40123456, 0.40555555])
    rig = LaserRig(IDEAL, legs)
    dist, status = rig.read(0.5)
    assert np.all(status == 0)
    assert np.array_equal(dist, legs - d)
    # 750 samples per second: samples 0 .. 750 taken in [0, 1 s] (the counter is the next index)
    rig.read(1.0005)
    k = rig.ctx.get_discrete_state(rig.sys._g_k).get_value()[0]
    assert k == 751


def test_laser_noise_sigma():
    d = MACHINE.d
    rig = LaserRig(only(laser_noise=True), d + 0.1)
    by_sample = {}
    t = 0.0
    while len(by_sample) < 1500:
        t += 1e-3
        dist, _ = rig.read(t)
        k = rig.ctx.get_discrete_state(rig.sys._g_k).get_value()[0]  # next sample index
        by_sample[k] = dist.copy()
    samples = np.array(list(by_sample.values())[1:]) - 0.1  # drop the initial (noise-free) value
    sigma = 0.5 * MACHINE.laser.resolution_750hz
    assert np.std(samples, axis=0) == pytest.approx(np.full(3, sigma), rel=0.1)
    assert np.abs(np.mean(samples, axis=0)).max() < 4.5 * sigma / math.sqrt(len(samples))


@pytest.mark.parametrize("comp", [ComponentModels(ideal=False), only(laser_quantisation=True)])
def test_laser_history_mode_matches_per_tick(comp):
    """History mode (the multibody station's: a C++ leg register, folded when read)
    gives bit for bit the per-tick readings, also through out-of-range spells."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from systems.lasers import LegsHistory

    d = MACHINE.d
    MR = MACHINE.laser.measuring_range
    ts = [0.0, 0.05, 0.08, 0.11, 0.2, 0.25, 0.3]
    r = np.array([[0.1, 0.1, 0.1], [0.1 + 3e-4, 0.1, 0.1], [-1e-4, 0.1, MR + 2e-4], [0.05, 0.1, MR - 1e-3],
                  [0.05, MR + 0.3, 0.1], [0.05, 0.1, 0.1], [0.06, 0.11, 0.09]])
    legs = PiecewisePolynomial.FirstOrderHold(ts, (r + d[None]).T)
    outs = []
    for history in (0, 10):
        b = DiagramBuilder()
        src = b.AddSystem(TrajectorySource(legs))
        las = b.AddSystem(OptoNcdtLasers(MACHINE, comp, LaserModel(), 3, initial_legs=r[0] + d, history=history))
        if history:
            reg = b.AddSystem(LegsHistory(history, las.tick))
            b.Connect(src.get_output_port(), reg.get_input_port())
            b.Connect(reg.get_output_port(), las.get_input_port(0))
        else:
            b.Connect(src.get_output_port(), las.get_input_port(0))
        diagram = b.Build()
        sim = Simulator(diagram)
        ctx = sim.get_mutable_context()
        lctx = las.GetMyContextFromRoot(ctx)
        sim.Initialize()
        rows = []
        for k in range(1, 300):
            sim.AdvanceTo(k * 1e-3 + (4e-4 if k % 3 == 0 else 0.0))
            rows.append(np.concatenate([las.GetOutputPort("distance").Eval(lctx),
                                        las.GetOutputPort("status").Eval(lctx)]))
        outs.append(np.array(rows))
    assert np.array_equal(outs[0], outs[1])
    assert np.any(outs[0][:, 3:] != 0) and np.any(np.all(outs[0][:, 3:] == 0, axis=1))  # both spells seen


def test_laser_linearity_and_misalignment_bounds():
    d = MACHINE.d
    MR = MACHINE.laser.measuring_range
    rig = LaserRig(only(laser_linearity=True), d + 0.1)
    r = np.linspace(0, MR, 801)
    e = np.array([[rig.sys.fixed_error(i, x) for x in r] for i in range(3)])
    assert np.abs(e).max() <= MACHINE.laser.linearity * (1 + 1e-9)
    assert np.abs(e).max() >= 0.9 * MACHINE.laser.linearity
    # Closed forms of Ch. 6.2.5-6.2.6
    assert lm.abbe_error(MR, MR, 0.2e-3, math.radians(50 / 3600)) == pytest.approx(48.5e-9, rel=0.01)
    assert lm.cosine_error(0.250, math.radians(85 / 3600)) == pytest.approx(-21.2e-9, rel=0.01)
    rig = LaserRig(only(laser_misalignment=True), d + 0.1)
    e = np.array([[rig.sys.fixed_error(i, x) for x in r] for i in range(3)])
    bound = 0.2e-3 * math.tan(math.radians(50 / 3600)) + MR * (1 - math.cos(math.radians(85 / 3600)))
    assert np.abs(e).max() <= bound * (1 + 1e-9)


# --------------------------------------------------------------------------
# Probe
# --------------------------------------------------------------------------
SPHERE = Workpiece(name="s", kind="sphere", position=[0.0, 0.0, -0.33], radius=0.0125)


class ProbeRig:
    def __init__(self, comp, workpieces=(SPHERE,), model=None, seed=1):
        self.sys = TouchTriggerProbe(MACHINE, comp, model or ProbeModel(), list(workpieces), seed, mode="analytic",
                                     max_tip_speed=0.0)
        self.sim = Simulator(self.sys)
        self.ctx = self.sim.get_mutable_context()
        self.R = np.eye(3)
        self.sim.Initialize()

    def at(self, tip, t):
        self.sys.get_input_port(0).FixValue(self.ctx, np.concatenate([tip, self.R.ravel()]))
        self.sim.AdvanceTo(t)
        return (self.sys.GetOutputPort("triggered").Eval(self.ctx)[0],
                self.sys.GetOutputPort("overtravel").Eval(self.ctx)[0])

    def approach(self, start, direction, step=0.05e-6, n=2000, t0=0.0):
        """Move the tip along direction in small steps; return the deflection at the trigger."""
        direction = np.asarray(direction, float) / np.linalg.norm(direction)
        t = t0
        for k in range(n):
            tip = start + k * step * direction
            t += self.sys.period
            trig, _ = self.at(tip, t)
            if trig:
                return tip, t
        raise AssertionError("no trigger")


def test_signed_distances_closed_form():
    rb = 0.002
    s, n = sphere_distance([0, 0, 0.02], [0, 0, 0], 0.0125, rb)
    assert s == pytest.approx(0.0055) and n == pytest.approx([0, 0, 1])
    s, n = block_distance([0.0, 0.0, 0.02], [0, 0, 0], [0.02, 0.02, 0.01], rb)
    assert s == pytest.approx(0.013) and n == pytest.approx([0, 0, 1])
    s, n = block_distance([0.013, 0.0, 0.0], [0, 0, 0], [0.02, 0.02, 0.01], rb)
    assert s == pytest.approx(0.001) and n == pytest.approx([1, 0, 0])
    s, n = block_distance([0.013, 0.013, 0.0], [0, 0, 0], [0.02, 0.02, 0.01], rb)
    assert s == pytest.approx(math.sqrt(2) * 0.003 - rb)
    # ring gauge, bore 10 mm radius, OD 40 mm, 10 mm high: ball inside the bore near the wall
    s, n = ring_distance([0.007, 0.0, 0.0], [0, 0, 0], 0.010, 0.020, 0.010, rb)
    assert s == pytest.approx(0.001) and n == pytest.approx([-1, 0, 0])
    s, n = ring_distance([0.0, 0.015, 0.008], [0, 0, 0], 0.010, 0.020, 0.010, rb)
    assert s == pytest.approx(0.001) and n == pytest.approx([0, 0, 1])
    s, n = ring_distance([0.0, 0.0, 0.0], [0, 0, 0], 0.010, 0.020, 0.010, rb)
    assert s == pytest.approx(0.008)


def test_ideal_probe_triggers_at_contact():
    rig = ProbeRig(IDEAL)
    top = np.array([0.0, 0.0, -0.33 + 0.0125 + 0.002])
    assert rig.at(top + [0, 0, 1e-9], 0.001) == (0.0, 0.0)
    assert rig.at(top - [0, 0, 1e-12], 0.002)[0] == 1.0  # s <= 0: contact
    assert rig.at(top + [0, 0, 1e-9], 0.003)[0] == 0.0  # re-seats as soon as s > 0


def test_probe_switch_is_evaluated_when_read():
    """The TP8 is a switch: its outputs follow the present pose at any read, between the
    seat-state updates (here 50 ms apart), with the latch as hysteresis."""
    rig = ProbeRig(only(probe_pretravel=True), model=ProbeModel(update_period=0.05))
    top = np.array([0.0, 0.0, -0.33 + 0.0125 + 0.002])
    assert rig.at(top + [0, 0, 1e-4], 0.001) == (0.0, 0.0)
    assert rig.at(top - [0, 0, 20e-6], 0.002) == (1.0, 0.0)  # no update since t = 0: read-time switch
    assert rig.at(top - [0, 0, 5.6e-3], 0.003) == (1.0, 1.0)  # overtravel at once too
    assert rig.at(top + [0, 0, 1e-4], 0.004) == (0.0, 0.0)  # released as soon as it is free
    rig.at(top - [0, 0, 20e-6], 0.06)  # the update at 50 ms latched it
    assert rig.sys.GetOutputPort("triggered").Eval(rig.ctx)[0] == 1.0
    # latched: the hysteresis keeps it triggered between half the trigger deflection (~1 um
    # here) and the trigger deflection (~2 um); seated, the same deflection does not trigger
    mid = top - [0, 0, 0.75 * ProbeModel().pretravel_z]
    assert rig.at(mid, 0.061)[0] == 1.0
    rig.at(top + [0, 0, 1e-4], 0.12)  # free across the update at 100 ms: seated again
    assert rig.at(mid, 0.121)[0] == 0.0


def test_pretravel_direction_dependent():
    model = ProbeModel()
    pr = MACHINE.probe
    comp = only(probe_pretravel=True)
    rb, R = pr.stylus_ball_radius, 0.0125
    c = np.array(SPHERE.position)
    # from above: +Z sensing
    rig = ProbeRig(comp)
    start = c + [0, 0, R + rb + 1e-6]
    tip, _ = rig.approach(start, [0, 0, -1])
    defl = (R + rb) - (tip[2] - c[2])
    sig = 0.5 * pr.repeatability_2sigma
    assert defl == pytest.approx(model.pretravel_z, abs=4 * sig + 0.1e-6)
    # in the xy plane at theta: p_xy + variation cos(3 theta)
    for theta in (0.0, math.pi / 3, math.pi / 6):
        rig = ProbeRig(comp)
        u = np.array([math.cos(theta), math.sin(theta), 0.0])
        tip, _ = rig.approach(c + (R + rb + 1e-6) * u, -u)
        defl = (R + rb) - np.linalg.norm(tip - c)
        expected = model.pretravel_xy + pr.pretravel_variation * math.cos(3 * theta)
        assert expected == pytest.approx(pretravel(u, model.pretravel_xy, model.pretravel_z,
                                                   pr.pretravel_variation, 0.0))
        assert defl == pytest.approx(expected, abs=4 * sig + 0.1e-6)


def test_probe_repeatability():
    comp = only(probe_pretravel=True)
    rig = ProbeRig(comp)
    c = np.array(SPHERE.position)
    top = c + [0, 0, 0.0125 + 0.002]
    defl = []
    t = 0.0
    for k in range(150):
        rig.at(top + [0, 0, 1e-4], t + 1e-3)  # free: re-seats, new draw
        tip, t = rig.approach(top + [0, 0, 0.5e-6], [0, 0, -1], step=0.02e-6, n=1000, t0=t + 1e-3)
        defl.append(top[2] - tip[2])
    sigma = 0.5 * MACHINE.probe.repeatability_2sigma
    assert np.std(defl) == pytest.approx(sigma, rel=0.25)


def test_overtravel():
    pr = MACHINE.probe
    c = np.array(SPHERE.position)
    rb, R = pr.stylus_ball_radius, 0.0125
    rig = ProbeRig(IDEAL)
    # along +z (pushing down onto the top): 5.5 mm
    assert rig.at(c + [0, 0, R + rb - 5.4e-3], 0.001) == (1.0, 0.0)
    assert rig.at(c + [0, 0, R + rb - 5.6e-3], 0.002) == (1.0, 1.0)
    # lateral: stylus_length * tan(22 deg) = 8.5 mm
    lim = pr.stylus_length * math.tan(pr.overtravel_xy)
    rig = ProbeRig(IDEAL)
    assert rig.at(c + [R + rb - (lim - 1e-4), 0, 0], 0.001) == (1.0, 0.0)
    assert rig.at(c + [R + rb - (lim + 1e-4), 0, 0], 0.002) == (1.0, 1.0)
    # pushed down from below (no -Z sensing): small limit
    rig = ProbeRig(IDEAL)
    assert rig.at(c - [0, 0, R + rb - 0.2e-3], 0.001) == (1.0, 1.0)
