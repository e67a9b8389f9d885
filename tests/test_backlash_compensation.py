"""Backlash compensation of the tip estimator (play operator on the stage readings).

Unit tests of ``analysis.stage_model.play_operator`` against hand values, the
estimator's compensated carriage heights against the stage model
(``systems.motors.ZaberStages``) through monotonic and reversing moves, and a
short kinematic job with and without compensation.
"""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from analysis import kinematics as K
from analysis import stage_model as sm
from analysis.machine import load_machine
from diagrams.scenario import ComponentModels, MotorModel, load_scenario
from systems.estimator import TipEstimator
from systems.motors import ZaberStages

MACHINE = load_machine("thesis_prototype")
B = MACHINE.stage.backlash  # 45 um
STEP = MACHINE.stage.microstep


# --------------------------------------------------------------------------- play operator
def test_play_operator_hand_example():
    """b = 2 um (h = 1 um): inside the band the follower stays; outside it lags by h."""
    b = 2e-6
    y = sm.play_operator([0.0, 0.0, 0.0], [0.5e-6, 3e-6, -3e-6], b)
    np.testing.assert_allclose(y, [0.0, 2e-6, -2e-6], atol=1e-18)
    assert y.shape == (3,)
    # a sequence: up 5 um, back 1 um (inside the play), back 3 um more (taken up), up 0.5 um
    xs = [5e-6, 4e-6, 1e-6, 1.5e-6]
    expected = [4e-6, 4e-6, 2e-6, 2e-6]
    y = np.zeros(3)
    for x, e in zip(xs, expected):
        y = sm.play_operator(y, np.full(3, x), b)
        np.testing.assert_allclose(y, e, atol=1e-18)
    # per-stage widths, zero width = the driver
    np.testing.assert_allclose(sm.play_operator([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 2.0, 4.0]),
                               [0.0, 1.0, 1.0])


def test_play_operator_matches_the_scalar_law():
    rng = np.random.default_rng(7)
    y = np.zeros(3)
    ys = [0.0, 0.0, 0.0]
    for x in rng.normal(0.0, 40e-6, size=(200, 3)):
        y = sm.play_operator(y, x, B)
        ys = [sm.play(ys[i], x[i], B) for i in range(3)]
        assert y.tolist() == ys


# --------------------------------------------------------------------------- against the stage model
def _rig(comp, z0=(0.0, 0.0, 0.0), backlash=B):
    """ZaberStages -> TipEstimator (lasers fixed valid); position_command fixed by the test."""
    b = DiagramBuilder()
    motors = b.AddNamedSystem("motors", ZaberStages(MACHINE, comp, MotorModel(), 1, np.array(z0),
                                                    static_load=[16.0, 16.0, 16.0]))
    est = b.AddNamedSystem("estimator", TipEstimator(MACHINE, "trilateration", n_average=2, rate=100.0,
                                                     backlash=backlash))
    laser = K.forward(MACHINE, np.asarray(z0, float)[None]).laser[0]
    b.Connect(motors.GetOutputPort("position_reported"), est.GetInputPort("motors.position_reported"))
    b.Connect(b.AddSystem(ConstantVectorSource(laser)).get_output_port(), est.GetInputPort("lasers.distance"))
    b.Connect(b.AddSystem(ConstantVectorSource(np.zeros(3))).get_output_port(), est.GetInputPort("lasers.status"))
    b.ExportInput(motors.GetInputPort("position_command"), "command")
    d = b.Build()
    sim = Simulator(d)
    sim.Initialize()
    return d, sim, motors, est


# Moves (three stages at once, each its own pattern): monotonic steps, reversals larger
# and smaller than the play, a reversal retargeted while moving, microstep-odd targets.
MOVES = [
    [1.0e-3, -0.5e-3, 20e-6],
    [1.2e-3, -0.7e-3, 10e-6],   # same direction again
    [1.19e-3, -0.69e-3, 30e-6],  # reversals of 10 um (inside the play) / onward
    [1.15e-3, -0.66e-3, 5e-6],  # further back: play taken up
    [1.1501234e-3, -0.6612345e-3, 5.0e-6 + 3 * STEP],  # odd targets, small reversals
    [0.2e-3, 0.3e-3, -0.4e-3],
]


@pytest.mark.parametrize("comp", [ComponentModels(ideal=False, stage_positioning_error=False),
                                  ComponentModels(ideal=False, stage_positioning_error=False,
                                                  stage_quantisation=False)],
                         ids=["quantised", "continuous"])
def test_compensated_heights_follow_the_stage_model(comp):
    d, sim, motors, est = _rig(comp)
    ctx = sim.get_mutable_context()
    mctx, ectx = motors.GetMyContextFromRoot(ctx), est.GetMyContextFromRoot(ctx)
    cmd = d.get_input_port(0)
    cmd.FixValue(ctx, np.zeros(3))
    sim.AdvanceTo(0.05)
    np.testing.assert_array_equal(est.carriage_heights(ectx), motors.GetOutputPort("true_state").Eval(mctx)[:3])
    t = 0.05
    worst_raw = 0.0
    for k, target in enumerate(MOVES):
        cmd.FixValue(ctx, np.asarray(target))
        if k == 3:  # retarget while moving: the stage reverses inside one plan
            sim.AdvanceTo(t + 0.03)
            cmd.FixValue(ctx, np.asarray(MOVES[2]) + [60e-6, -60e-6, 60e-6])
            sim.AdvanceTo(t + 0.3)
            cmd.FixValue(ctx, np.asarray(target))
        t = ctx.get_time() + 0.6
        sim.AdvanceTo(t)  # every move here lasts < 0.5 s
        status = motors.GetOutputPort("status").Eval(mctx)
        assert np.all(status == 0), status
        true = motors.GetOutputPort("true_state").Eval(mctx)[:3]
        rep = motors.GetOutputPort("position_reported").Eval(mctx)
        comp_z = est.carriage_heights(ectx)
        assert np.max(np.abs(comp_z - true)) <= STEP, \
            f"move {k}: compensated - true = {(comp_z - true) * 1e6} um (raw - true {(rep - true) * 1e6} um)"
        worst_raw = max(worst_raw, float(np.max(np.abs(rep - true))))
        w = est.GetOutputPort("window").Eval(ectx)
        np.testing.assert_array_equal(w.z, rep)  # the window still reports the raw readings
        np.testing.assert_array_equal(w.z_carriage, comp_z)
    assert worst_raw == pytest.approx(0.5 * B, abs=1e-12)  # the raw readings were off by b/2


def test_no_compensation_uses_the_readings():
    d, sim, motors, est = _rig(ComponentModels(ideal=False, stage_positioning_error=False), backlash=0.0)
    ctx = sim.get_mutable_context()
    d.get_input_port(0).FixValue(ctx, np.array([1e-3, -1e-3, 0.5e-3]))
    sim.AdvanceTo(1.0)
    ectx = est.GetMyContextFromRoot(ctx)
    rep = motors.GetOutputPort("position_reported").Eval(motors.GetMyContextFromRoot(ctx))
    np.testing.assert_array_equal(est.carriage_heights(ectx), rep)
    e = est.GetOutputPort("estimate").Eval(ectx)
    np.testing.assert_array_equal(e.z, rep)
    np.testing.assert_array_equal(e.z_carriage, rep)
    with pytest.raises(ValueError):
        TipEstimator(MACHINE, backlash=45.0)  # micrometres given


# --------------------------------------------------------------------------- short job
def _job(tmp_path, name, *overrides):
    from diagrams.job import run_job

    sc = load_scenario(overrides=["plant=kinematic", "job.n_points=9", *ISOLATE, *overrides])
    res = run_job(sc, out_dir=tmp_path / name, write_outputs=False)
    assert res.ok and res.fit is not None and res.fit_true is not None, res.fault
    return res


# Backlash alone among the stage errors: the scale and per-move errors (tens of um, a
# common offset of the tip) and the probe's pre-travel (4 um, which with 9 points on a
# cap dominates the radius) would hide it in a job this short.
ISOLATE = ["components.stage_positioning_error=false", "components.probe_pretravel=false"]


def test_job_radius_error_with_and_without_compensation(tmp_path):
    """9 points (pole, 22.5 and 45 deg), kinematic plant: the compensation removes the
    backlash from the estimate; the radius error falls to that of a fit of the true centres."""
    on = _job(tmp_path, "on")
    off = _job(tmp_path, "off", "job.backlash_compensation=false")
    rms = [float(np.sqrt(np.mean(np.sum(r.errors ** 2, axis=1)))) for r in (on, off)]
    true_fit = on.fit_true.radius - on.true_radius
    msg = (f"radius error {on.radius_error * 1e6:+.3f} um compensated, {off.radius_error * 1e6:+.3f} um not "
           f"(fit of the true centres {true_fit * 1e6:+.3f} um); rms point error {rms[0] * 1e6:.3f} vs "
           f"{rms[1] * 1e6:.3f} um; coverage {on.coverage95:.2f} vs {off.coverage95:.2f}")
    # measured here: -0.225 vs -1.541 um (true-centre fit -0.225 um); rms 0.00 vs 22.3 um
    assert abs(off.radius_error) > 1.0e-6, msg
    assert abs(on.radius_error) < 0.25 * abs(off.radius_error), msg
    assert abs(on.radius_error - true_fit) < 0.05e-6, msg
    assert rms[1] > 20e-6 and rms[0] < 0.05 * rms[1], msg
    # the compensated estimate stays inside its (smaller) predicted covariance
    assert np.all(np.isfinite(on.mahalanobis2)) and on.coverage95 == 1.0, msg


def test_points_csv_logs_the_compensated_pivot_heights(tmp_path):
    """points.csv: carriage_a..c_mm are the heights the estimate used: the readings za..zc
    moved by at most b/2 with compensation, equal to them without."""
    from diagrams.csv_io import read_columns
    from diagrams.job import run_job

    b = MACHINE.stage.backlash
    cols = ["za_mm", "zb_mm", "zc_mm", "carriage_a_mm", "carriage_b_mm", "carriage_c_mm"]
    for name, extra, lo, hi in (("on", (), 0.4 * b, 0.5 * b + 1e-9), ("off", ("job.backlash_compensation=false",),
                                                                      0.0, 1e-12)):
        sc = load_scenario(overrides=["plant=kinematic", "job.n_points=3", *ISOLATE, *extra])
        assert run_job(sc, out_dir=tmp_path / name).ok
        t = read_columns(tmp_path / name / "points.csv", cols) * 1e-3
        shift = np.abs(t[:, 3:] - t[:, :3])
        assert lo <= shift.max() <= hi, (name, shift * 1e6)
