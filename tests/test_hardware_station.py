"""Hardware station: port parity with the simulated station, adapters against emulators, faults.

Every device is an emulator on a pseudo-terminal or a loopback socket (never a real
device). Timing is asserted only for the detection of a device that stops answering
(the 0.5 s bound, with the adapters configured well inside it).
"""
import math
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from analysis import kinematics
from analysis.machine import load_machine
from diagrams.hardware_station import HARDWARE_KEYS, MakeHardwareStation, hardware_urls
from diagrams.scenario import default_scenario
from diagrams.station import MakeStation, port_table
from hw_interface.optoncdt.adapter import LASER_NO_DATA
from hw_interface.sim_backends import SimulatedMachine, start_emulators

MACHINE = load_machine("thesis_prototype")
FAKE_URLS = {"motors": "/dev/nonexistent-zaber", "laser_a": "socket://127.0.0.1:9", "laser_b": "socket://127.0.0.1:9",
             "laser_c": "socket://127.0.0.1:9", "probe": "rfc2217://127.0.0.1:9"}


def control_ports(station):
    return [row for row in port_table(station) if not row[0].startswith("sim.")]


# --------------------------------------------------------------------------
# Contract
# --------------------------------------------------------------------------
def test_port_parity_with_simulated_station():
    """MakeStation(hardware=True) exports exactly the simulated station's non-sim ports (names, sizes, kinds)."""
    sc = default_scenario()
    sc.hardware = dict(FAKE_URLS)
    hw = MakeStation(sc, hardware=True)  # builds with no device attached: no I/O before open()
    assert hw.plant_kind == "hardware" and not hw.hardware.is_open
    for plant in ("kinematic", "multibody"):
        sim = MakeStation(sc, plant=plant)
        assert control_ports(hw) == control_ports(sim), plant
    names = [r[0] for r in port_table(hw)]
    assert set(names) - {r[0] for r in control_ports(hw)} == {"sim.tip_position", "sim.carriage_position"}
    # Evaluating the ports needs no device either (state output ports; truth NaN without emulators).
    ctx = hw.CreateDefaultContext()
    assert hw.GetOutputPort("motors.status").Eval(ctx).shape == (3,)
    assert np.all(np.isnan(hw.GetOutputPort("sim.tip_position").Eval(ctx)))


def test_urls_required_and_named():
    sc = default_scenario()
    with pytest.raises(ValueError, match="no URL for laser_b, laser_c, probe"):
        hardware_urls(sc, {"motors": "x", "laser_a": "y"})
    with pytest.raises(ValueError, match="unknown device key"):
        hardware_urls(sc, {**FAKE_URLS, "lidar": "z"})
    assert set(hardware_urls(sc, FAKE_URLS)) == set(HARDWARE_KEYS)


def test_open_failure_names_the_port():
    sc = default_scenario()
    st = MakeHardwareStation(sc, urls=FAKE_URLS)
    with pytest.raises(Exception, match="nonexistent-zaber"):
        st.hardware.open(1.0)
    assert not st.hardware.is_open


# --------------------------------------------------------------------------
# Simulated machine behind the emulators
# --------------------------------------------------------------------------
def test_simulated_machine_uses_the_simulated_devices_math():
    sc = default_scenario()
    sm = SimulatedMachine(sc)
    truth = sm.truth()
    fk = kinematics.forward(MACHINE, truth["carriage"][None])
    np.testing.assert_allclose(truth["tip"], fk.tip[0], atol=1e-9)
    np.testing.assert_allclose(truth["legs"], fk.legs[0], atol=1e-9)
    # Laser readings are the simulated sensors' model of the true legs (same seed: same errors).
    from systems.lasers import OptoNcdtLasers

    ref = OptoNcdtLasers(MACHINE, sc.components, sc.devices.lasers, sc.random_seed)
    r = [sm.laser_backend.distance(i) for i in range(3)]
    legs = sm.truth()["legs"]
    for i in range(3):
        assert abs(r[i] - (legs[i] - MACHINE.d[i])) < 1e-3  # within the linearity + noise of the -200 model
        assert abs(r[i] - ref.reading(i, float(legs[i]), None)[0]) < 6 * ref.sigma + 1e-5
    # A stage move drives the model: the believed count reaches the target, the carriage follows.
    z0 = sm.believed_heights()
    target = (z0[0] - MACHINE.stage.z_min) + 0.4e-3
    sm.stage_backend.move_to(0, target, 0.004, 0.05)
    assert sm.stage_backend.is_moving(0)
    t_end = time.monotonic() + 3.0
    while sm.stage_backend.is_moving(0) and time.monotonic() < t_end:
        time.sleep(0.01)
    assert not sm.stage_backend.is_moving(0)
    assert abs(sm.stage_backend.position(0) - target) < 0.6 * MACHINE.stage.microstep
    assert abs(sm.truth()["carriage"][0] - (z0[0] + 0.4e-3)) < 150e-6  # stage errors (scale, backlash, per move)


# --------------------------------------------------------------------------
# Adapters against the emulators
# --------------------------------------------------------------------------
@pytest.fixture
def rig():
    """Emulators (ideal backends) + an opened hardware station + a real-time simulator."""
    sc = default_scenario()
    emu = start_emulators(sc, backed_by_sim=False, homed=True)
    station = MakeHardwareStation(sc, urls=emu.urls)
    station.hardware.open(5.0)
    sim = Simulator(station)
    sim.set_target_realtime_rate(1.0)
    ctx = sim.get_mutable_context()
    station.GetInputPort("motors.stop").FixValue(ctx, [0.0])
    try:
        yield sc, emu, station, sim, ctx
    finally:
        station.hardware.close()
        emu.stop()


def _out(station, ctx, name):
    return station.GetOutputPort(name).Eval(ctx).copy()


def _advance_until(sim, ctx, cond, timeout, dt=0.02):
    t_end = ctx.get_time() + timeout
    while ctx.get_time() < t_end:
        sim.AdvanceTo(ctx.get_time() + dt)
        if cond():
            return True
    return False


def test_outputs_hold_device_values_after_initialize(rig):
    sc, emu, station, sim, ctx = rig
    z0 = station.hardware.motors.positions()
    station.GetInputPort("motors.position_command").FixValue(ctx, z0)
    sim.Initialize()  # the initialization events copy the first samples: no advance needed
    assert control_ports(station) == control_ports(MakeStation(sc, plant="kinematic"))  # against emulators too
    zmin = MACHINE.stage.z_min
    np.testing.assert_allclose(_out(station, ctx, "motors.position_reported"),
                               np.array(emu.zaber.positions_m()) + zmin, atol=0.51 * MACHINE.stage.microstep)
    np.testing.assert_array_equal(_out(station, ctx, "motors.status"), [0, 0, 0])
    r = np.array(emu.lasers.backend._d)
    step = MACHINE.laser.measuring_range * 1.02 / 16368
    np.testing.assert_allclose(_out(station, ctx, "lasers.distance"), r, atol=step)
    np.testing.assert_array_equal(_out(station, ctx, "lasers.status"), [0, 0, 0])
    assert _out(station, ctx, "probe.triggered")[0] == 0 and _out(station, ctx, "probe.overtravel")[0] == 0
    emu.probe.backend.set_triggered(True)
    assert _advance_until(sim, ctx, lambda: _out(station, ctx, "probe.triggered")[0] == 1, 1.0)
    emu.lasers.backend.set_distance(1, 16374)  # "too far": held value, status = the code
    assert _advance_until(sim, ctx, lambda: _out(station, ctx, "lasers.status")[1] == 16374, 1.0)
    assert abs(_out(station, ctx, "lasers.distance")[1] - r[1]) < 1e-4


def test_moves_stop_and_range_like_the_simulated_stages(rig):
    _, emu, station, sim, ctx = rig
    zmin = MACHINE.stage.z_min
    z0 = station.hardware.motors.positions()
    cmd = station.GetInputPort("motors.position_command")
    cmd.FixValue(ctx, z0)
    sim.Initialize()
    sim.AdvanceTo(0.05)
    target = z0 + np.array([2e-3, -1e-3, 0.5e-3])
    cmd.FixValue(ctx, target)
    sim.AdvanceTo(ctx.get_time() + 0.1)
    assert np.all(_out(station, ctx, "motors.status") == 20)
    # During the move the reported count is dead-reckoned: close to the emulated stage's count,
    # allowing for the stage's travel (at most 4 mm/s) since the adapter's last update and over
    # the uncertainty of when the device started (a poll round, 50 ms; the polls alone lag 0.1 s+).
    motors = station.hardware.motors
    for _ in range(5):
        sim.AdvanceTo(ctx.get_time() + 0.05)
        rep = _out(station, ctx, "motors.position_reported")
        true = np.array(emu.zaber.positions_m()) + zmin
        since = time.monotonic() - motors.last_update_wall
        err = rep - true
        assert np.max(np.abs(err)) < 20e-6 + 4e-3 * (since + 0.05), (err, since)
    assert _advance_until(sim, ctx, lambda: np.all(_out(station, ctx, "motors.status") == 0), 3.0)
    rep = _out(station, ctx, "motors.position_reported")
    assert np.max(np.abs(rep - target)) <= 0.51 * MACHINE.stage.microstep
    # Stop: decelerate and hold; commands are ignored while it is high.
    far = rep + np.array([20e-3, 0.0, 0.0])
    cmd.FixValue(ctx, far)
    sim.AdvanceTo(ctx.get_time() + 0.5)
    station.GetInputPort("motors.stop").FixValue(ctx, [1.0])
    assert _advance_until(sim, ctx, lambda: np.all(_out(station, ctx, "motors.status") == 0), 1.0)
    stopped = _out(station, ctx, "motors.position_reported")
    assert rep[0] + 1e-3 < stopped[0] < far[0] - 5e-3
    cmd.FixValue(ctx, stopped + 1e-3)
    sim.AdvanceTo(ctx.get_time() + 0.3)
    np.testing.assert_allclose(_out(station, ctx, "motors.position_reported"), stopped, atol=1e-9)
    # When the stop drops, the command present counts as seen: only a later change moves.
    station.GetInputPort("motors.stop").FixValue(ctx, [0.0])
    sim.AdvanceTo(ctx.get_time() + 0.3)
    np.testing.assert_allclose(_out(station, ctx, "motors.position_reported"), stopped, atol=1e-9)
    # A target outside the travel is rejected: no move (as in simulation).
    bad = stopped.copy()
    bad[1] = MACHINE.stage.z_max + 1e-3
    cmd.FixValue(ctx, bad)
    sim.AdvanceTo(ctx.get_time() + 0.3)
    assert np.all(_out(station, ctx, "motors.status") == 0)
    np.testing.assert_allclose(_out(station, ctx, "motors.position_reported"), stopped, atol=1e-9)
    assert station.hardware.faults(ctx) == []


def _detect(sim, ctx, station, inject, timeout=2.0):
    """Inject, then advance in small steps until a fault is latched; (fault, detection time [s])."""
    w0 = time.monotonic()
    inject()
    fault = None
    t_end = ctx.get_time() + timeout
    while fault is None and ctx.get_time() < t_end:
        sim.AdvanceTo(ctx.get_time() + 0.01)
        fault = station.hardware.first_fault(ctx)
    assert fault is not None, "no fault detected"
    return fault, fault.wall_time - w0


def _moving(station, sim, ctx, dz):
    """Start moves of dz [m] from where the stages are and run 0.3 s into them; returns the start."""
    z0 = station.hardware.motors.positions()
    cmd = station.GetInputPort("motors.position_command")
    cmd.FixValue(ctx, z0)
    sim.Initialize()
    sim.AdvanceTo(0.2)
    cmd.FixValue(ctx, z0 + np.asarray(dz, float))
    sim.AdvanceTo(ctx.get_time() + 0.3)
    return z0


def test_dead_stage_detected_within_half_a_second_and_stages_stopped(rig):
    _, emu, station, sim, ctx = rig
    _moving(station, sim, ctx, [20e-3, 20e-3, 20e-3])  # long moves, still running at the fault
    fault, dt = _detect(sim, ctx, station, lambda: emu.zaber.inject("zaber2:mute"))
    assert dt < 0.5, f"dead device detected after {dt:.3f} s"
    assert fault.device == "motors" and "stage b (Zaber device 2)" in fault.channel
    assert emu.urls["motors"] in str(fault) and "did not answer" in fault.message
    assert "last bytes on port" in fault.message
    sim.AdvanceTo(ctx.get_time() + 0.2)
    status = _out(station, ctx, "motors.status")
    assert status[1] == 13  # the lost stage: "cannot be trusted" (cause in the fault)
    # The others were stopped by the adapter on its own.
    assert _advance_until(sim, ctx, lambda: _out(station, ctx, "motors.status")[[0, 2]].tolist() == [0, 0], 1.0)
    pos = np.array(emu.zaber.positions_m())
    time.sleep(0.2)
    np.testing.assert_allclose(np.array(emu.zaber.positions_m())[[0, 2]], pos[[0, 2]], atol=1e-9)


def test_dead_laser_detected_within_half_a_second_and_interlock_stops_stages(rig):
    _, emu, station, sim, ctx = rig
    z0 = _moving(station, sim, ctx, [20e-3, 0.0, 0.0])
    fault, dt = _detect(sim, ctx, station, lambda: emu.lasers.inject("laser2:mute"))
    assert dt < 0.5, f"dead laser detected after {dt:.3f} s"
    assert fault.device == "lasers" and fault.channel == "laser b" and fault.port == emu.urls["laser_b"]
    assert "no bytes" in fault.message
    sim.AdvanceTo(ctx.get_time() + 0.05)
    assert _out(station, ctx, "lasers.status")[1] == LASER_NO_DATA
    assert _advance_until(sim, ctx, lambda: _out(station, ctx, "motors.status")[0] == 0, 1.0)
    assert _out(station, ctx, "motors.position_reported")[0] < z0[0] + 10e-3  # stopped well short of the target


def test_probe_driver_failure_reads_as_overtravel(rig):
    _, emu, station, sim, ctx = rig
    station.GetInputPort("motors.position_command").FixValue(ctx, station.hardware.motors.positions())
    sim.Initialize()
    sim.AdvanceTo(0.1)
    assert _out(station, ctx, "probe.overtravel")[0] == 0
    line = station.hardware.probe.line
    fault, dt = _detect(sim, ctx, station, lambda: line._stop.set())  # the driver's poll thread ends
    assert dt < 0.5
    assert fault.device == "probe" and "not polled" in fault.message and emu.urls["probe"] in str(fault)
    sim.AdvanceTo(ctx.get_time() + 0.01)
    assert _out(station, ctx, "probe.overtravel")[0] == 1  # the TP8 interface senses no overtravel: see adapters.py


def test_benchmarks_report_rate_and_lateness():
    from diagrams.benchmarks import hardware_station_benchmarks as benchmarks

    b = benchmarks(duration=1.0)
    for key in ("achieved_realtime_rate", "worst_lateness_ms", "mean_lateness_ms", "events_750hz"):
        assert math.isfinite(b[key]), key
    assert b["events_750hz"] >= 700 and b["faults"] == []


def test_message_ids_never_pair_a_poll_with_a_long_move():
    """Regression: a Move outstanding while the keep-alive polls wrap the 8-bit id space."""
    from hw_interface.zaber.driver import ZaberChain, ZaberChainConfig
    from hw_interface.zaber.emulator import ZaberEmulator

    # One device: every poll goes to the device whose Move is outstanding, so the ids wrap onto it.
    with ZaberEmulator(homed=True, n_devices=1, transport="pty", baudrate=None, speed_m_s=0.004,
                       initial_positions_m=[0.1]) as emu:
        cfg = ZaberChainConfig(use_message_ids=True, poll_period_s=0.005, renumber_min_wait_s=0.1)
        with ZaberChain(emu.url, device_numbers=(1,), config=cfg) as chain:
            chain.open(5.0)
            n0 = len(emu.received)
            final = chain.move_absolute(1, 0.1 + 6e-3, timeout=5.0)  # 1.5 s: hundreds of polls meanwhile
            assert len(emu.received) - n0 > 260  # more messages than ids (251)
            assert abs(final - 0.106) < 1e-6
            assert all(s.fault is None for s in chain.latest().stages)


def test_speed_port_sends_set_target_speed_before_the_move(rig):
    """motors.speed goes out as Zaber command 42 just before that stage's Move (cmd 20), and
    0 restores the configured speed; the emulated stage then moves at that speed."""
    from hw_interface.zaber.protocol import decode_message

    _, emu, station, sim, ctx = rig
    motors = station.hardware.motors
    units = motors.chain.config.units
    z0 = station.hardware.motors.positions()
    cmd = station.GetInputPort("motors.position_command")
    speed = station.GetInputPort("motors.speed")
    cmd.FixValue(ctx, z0)
    speed.FixValue(ctx, [1e-3, 0.0, 0.0])
    sim.Initialize()
    sim.AdvanceTo(0.05)
    n0 = len(emu.zaber.received)
    cmd.FixValue(ctx, z0 + np.array([0.3e-3, 0.3e-3, 0.0]))
    assert _advance_until(sim, ctx, lambda: np.all(_out(station, ctx, "motors.status") == 0), 3.0)
    msgs = [decode_message(r, message_ids=True) for r in emu.zaber.received[n0:]]
    sent = [(m.device, m.command, m.data) for m in msgs if m.command in (20, 42)]
    dev1 = [c for c in sent if c[0] == 1]
    dev2 = [c for c in sent if c[0] == 2]
    assert dev1[0] == (1, 42, units.speed_to_data(1e-3)) and dev1[1][1] == 20, sent
    assert dev2[0] == (2, 42, units.speed_to_data(motors.speed)) and dev2[1][1] == 20, sent  # 0: configured
    assert not any(c[0] == 3 for c in sent)  # stage c did not move: nothing sent
    assert motors.chain.speed(1) == pytest.approx(1e-3, rel=1e-3)
    np.testing.assert_allclose(_out(station, ctx, "motors.position_reported")[:2], z0[:2] + 0.3e-3,
                               atol=0.51 * MACHINE.stage.microstep)
    # Back to 0: the configured speed is sent again before stage a's next move.
    speed.FixValue(ctx, [0.0, 0.0, 0.0])
    n1 = len(emu.zaber.received)
    cmd.FixValue(ctx, z0)
    assert _advance_until(sim, ctx, lambda: np.all(_out(station, ctx, "motors.status") == 0), 3.0)
    msgs = [decode_message(r, message_ids=True) for r in emu.zaber.received[n1:]]
    dev1 = [(m.command, m.data) for m in msgs if m.device == 1 and m.command in (20, 42)]
    assert dev1[0] == (42, units.speed_to_data(motors.speed)) and dev1[1][0] == 20
    assert station.hardware.faults(ctx) == []


def test_simulated_machine_moves_each_device_at_its_own_speed():
    """Set Target Speed is per device: behind the emulator, two stages given different speeds
    finish the same move after D/v + v/a each (the stage model's speed input, per device)."""
    sc = default_scenario()
    sc.components.ideal = True
    t = [0.0]
    sim = SimulatedMachine(sc, clock=lambda: t[0])
    be = sim.stage_backend
    p0 = [be.position(i) for i in range(3)]
    accel = MACHINE.stage.max_acceleration
    D = 1e-3
    be.move_to(0, p0[0] + D, 1e-3, accel)
    be.move_to(1, p0[1] + D, 2e-3, accel)
    done = {}
    while len(done) < 2 and t[0] < 3.0:
        t[0] += 1e-3
        for i in (0, 1):
            if i not in done and not be.is_moving(i):
                done[i] = t[0]
    for i, v in ((0, 1e-3), (1, 2e-3)):
        # latency: the command waits for the next stage update, the end shows at an update
        assert abs(done[i] - (D / v + v / accel)) <= 2 * sim.stages.period + 2e-3, (i, done)
        assert be.position(i) == pytest.approx(p0[i] + D, abs=0.51 * MACHINE.stage.microstep)


def test_reported_position_follows_a_slow_move_at_the_speed_sent_with_it():
    """motors.speed goes out as Set Target Speed just before the Move; the adapter's dead reckoning
    of the reported position must run at that speed, not at the one in force before (a 20 um move
    at 5 um/s takes 4 s: at 1 s the stage has done about 5 um, not all of it)."""
    sc = default_scenario()
    with start_emulators(sc, backed_by_sim=True, homed=True) as emu:
        st = MakeHardwareStation(sc, urls=emu.urls, truth=emu.truth)
        hw = st.hardware
        hw.open(5.0)
        try:
            sim = Simulator(st)
            sim.set_target_realtime_rate(1.0)
            ctx = sim.get_mutable_context()
            z = hw.motors.positions()
            st.GetInputPort("motors.stop").FixValue(ctx, [0.0])
            st.GetInputPort("motors.speed").FixValue(ctx, [5e-6, 5e-6, 5e-6])
            st.GetInputPort("motors.position_command").FixValue(ctx, z)
            sim.Initialize()
            sim.AdvanceTo(0.3)
            st.GetInputPort("motors.position_command").FixValue(ctx, z + [20e-6, 0.0, 0.0])
            sim.AdvanceTo(1.3)
            d = (st.GetOutputPort("motors.position_reported").Eval(ctx) - z)[0]
            assert 1e-6 < d < 9e-6, d * 1e6
            assert st.GetOutputPort("motors.status").Eval(ctx)[0] == 20.0  # still moving
        finally:
            hw.close()
