"""Emulators: fault specs, motion profiles, and the Zaber emulator driven by the independent
`zaber-serial` client; raw laser streams; clean start/stop; benchmarks."""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st
from zaber.serial import BinaryCommand, BinaryDevice, BinarySerial
from zaber.serial import TimeoutError as ZaberSerialTimeout

from hw_interface.benchmarks import benchmarks
from hw_interface.emulation import Faults, format_faults, parse_faults
from hw_interface.optoncdt.emulator import IdealLaserBackend, OptoNcdtEmulator
from hw_interface.optoncdt.protocol import LaserConversion
from hw_interface.probe_line.emulator import ProbeLineEmulator
from hw_interface.zaber.driver import trapezoid_duration
from hw_interface.zaber.emulator import IdealStageBackend, TrapezoidalAxis, ZaberEmulator
from hw_interface.zaber.protocol import ZaberUnits

U = ZaberUnits()
MAX_POS = 3023622


# ------------------------------------------------------------------ fault specs
def test_parse_fault_spec_example():
    f = parse_faults("zaber:drop=0.01,delay_ms=30;laser1:no_target;probe:spurious_at=2.0")
    assert f["zaber"] == Faults(drop=0.01, delay_ms=30.0)
    assert f["laser1"] == Faults(no_target_at=0.0)
    assert f["probe"] == Faults(spurious_at=2.0)
    f = parse_faults("zaber2:mute_at=1.5,stall,error=255,seed=3; probe:stuck,bounce_ms=4")
    assert f["zaber2"] == Faults(mute_at=1.5, stall_after_mm=0.5, error=255, seed=3)
    assert f["probe"] == Faults(stuck=True, bounce_ms=4.0)
    assert parse_faults(format_faults(f)) == f
    assert parse_faults({"laser": {"drop": 0.1}}) == {"laser": Faults(drop=0.1)}
    assert parse_faults("") == {} and parse_faults(None) == {}


@pytest.mark.parametrize("bad", ["nothing", "zaber0:drop=0.1", "motor:drop=1", "zaber:no_target",
                                 "probe:drop=0.1", "laser:drop=lots", "zaber:delay_ms"])
def test_parse_fault_spec_rejects(bad):
    with pytest.raises(ValueError):
        parse_faults(bad)


def test_fault_merge_device_overrides_chain():
    merged = Faults(drop=0.1, delay_ms=5).merged(Faults(delay_ms=50))
    assert merged == Faults(drop=0.1, delay_ms=50)


# ------------------------------------------------------------------ motion profiles
def _sample(axis: TrapezoidalAxis, t0: float, t1: float, n: int = 2001):
    ts = np.linspace(t0, t1, n)
    states = np.array([axis.state(float(t)) for t in ts])
    return ts, states[:, 0], states[:, 1]


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 0.3), st.floats(0, 0.3), st.floats(1e-4, 4e-3), st.floats(1e-3, 1.0))
def test_trapezoid_rest_to_rest(p0, target, vmax, amax):
    axis = TrapezoidalAxis(p0)
    axis.move_to(0.0, target, vmax, amax)
    t_end = trapezoid_duration(target - p0, vmax, amax)
    assert axis.state(t_end + 1e-9) == (target, 0.0)
    assert not axis.moving(t_end + 1e-9) and (axis.moving(t_end * 0.99) or t_end < 1e-8)  # < 1 fm: instant
    ts, p, v = _sample(axis, 0.0, t_end)
    assert np.all(np.abs(v) <= vmax * (1 + 1e-9))
    lo, hi = min(p0, target), max(p0, target)
    assert np.all((p >= lo - 1e-12) & (p <= hi + 1e-12))  # no overshoot
    if len(ts) > 2 and t_end > 0:
        acc = np.diff(v) / np.diff(ts)
        assert np.all(np.abs(acc) <= amax * (1 + 1e-6) + 1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 0.3), st.floats(0, 0.3), st.floats(0, 0.3), st.floats(0.05, 0.95))
def test_trapezoid_retarget_mid_move_is_continuous(p0, a, b, frac):
    vmax, amax = 2e-3, 0.05
    axis = TrapezoidalAxis(p0)
    axis.move_to(0.0, a, vmax, amax)
    t_switch = frac * trapezoid_duration(a - p0, vmax, amax)
    before = axis.state(t_switch)
    axis.move_to(t_switch, b, vmax, amax)
    after = axis.state(t_switch)
    assert after[0] == pytest.approx(before[0], abs=1e-12) and after[1] == pytest.approx(before[1], abs=1e-12)
    t_end = t_switch + 2 * trapezoid_duration(0.3, vmax, amax) + 1.0
    assert axis.state(t_end) == (b, 0.0)
    ts, p, v = _sample(axis, t_switch, t_end, 4001)
    assert np.all(np.abs(v) <= vmax * (1 + 1e-9))
    assert np.all(np.abs(np.diff(v) / np.diff(ts)) <= amax * (1 + 1e-6))


def test_trapezoid_stop_decelerates():
    axis = TrapezoidalAxis(0.0)
    axis.move_to(0.0, 0.1, 2e-3, 0.01)
    p, v = axis.state(1.0)
    axis.stop(1.0, 0.01)
    final = axis.state(100.0)[0]
    assert final == pytest.approx(p + v * v / (2 * 0.01))
    axis.move_to(2.0, 0.1, 2e-3, 0.01)
    p, _ = axis.state(3.0)
    axis.stop(3.0, math.inf)  # stall: stops at once
    assert axis.state(3.5) == (p, 0.0)


def test_ideal_backend_uses_its_clock():
    t = [0.0]
    be = IdealStageBackend(2, clock=lambda: t[0], initial_positions_m=(0.01, 0.02))
    be.move_to(1, 0.03, 1e-3, 1.0)
    assert be.is_moving(1) and not be.is_moving(0)
    t[0] = 100.0
    assert be.position(1) == 0.03 and not be.is_moving(1) and be.velocity(1) == 0.0


# ------------------------------------------------------------------ Zaber emulator, independent client
@pytest.fixture(params=["pty", "tcp"])
def zaber_port(request):
    with ZaberEmulator(transport=request.param, time_scale=200.0, initial_positions_m=(0.1, 0.1, 0.1),
                       device_ids=(4001, 4002, 4003), homed=True) as emu:
        port = BinarySerial(emu.url, timeout=3.0)
        try:
            yield emu, port
        finally:
            port.close()


def test_zaber_serial_client_home_move_and_replies(zaber_port):
    emu, port = zaber_port
    assert emu.url.startswith("/dev/pts/") or emu.url.startswith("socket://127.0.0.1:")
    dev = BinaryDevice(port, 2)
    r = dev.home()
    assert (r.device_number, r.command_number, r.data) == (2, 1, 0)
    r = dev.move_abs(1_000_000)
    assert (r.command_number, r.data) == (20, 1_000_000)
    assert emu.positions_m()[1] == pytest.approx(U.data_to_position(1_000_000), abs=1e-12)
    assert dev.get_position() == 1_000_000
    r = dev.move_rel(-12_345)
    assert (r.command_number, r.data) == (21, 987_655)
    assert dev.get_status() == 0
    assert dev.send(55, -77).data == -77  # echo
    assert dev.send(50).data == 4002  # device id
    assert dev.send(42, 3000).data == 3000  # set target speed echoes
    r = dev.send(53, 42)  # Return Setting 42: reply carries command 42
    assert (r.command_number, r.data) == (42, 3000)
    # errors: invalid command 64, absolute 20 / relative 21 out of range, invalid setting 53
    assert [(r.command_number, r.data) for r in (dev.send(99), dev.move_abs(MAX_POS + 1), dev.move_rel(-2_000_000),
                                                   dev.send(53, 99), dev.send(42, 10_000))] == \
        [(255, 64), (255, 20), (255, 21), (255, 53), (255, 42)]
    assert dev.move_abs(MAX_POS).data == MAX_POS  # travel is 300 mm
    assert emu.positions_m()[1] == pytest.approx(0.3, abs=U.microstep_m)


def test_zaber_serial_broadcast_renumber_and_home(zaber_port):
    emu, port = zaber_port
    port.write(0, 2, 0)  # renumber all
    replies = sorted((r.device_number, r.command_number, r.data) for r in (port.read() for _ in range(3)))
    assert replies == [(1, 2, 1), (2, 2, 2), (3, 2, 3)]
    port.write(0, 1)  # home all: one reply per device when done
    replies = sorted((r.device_number, r.command_number, r.data) for r in (port.read() for _ in range(3)))
    assert replies == [(1, 1, 0), (2, 1, 0), (3, 1, 0)]
    assert all(s.mode & 128 for s in emu.stages)  # home status bit


def test_zaber_serial_message_ids_and_move_tracking(zaber_port):
    emu, port = zaber_port
    dev = BinaryDevice(port, 3)
    assert dev.send(40, 64).data == 64 | 128  # message-ID mode on (the home-status bit stays: homed)
    r = dev.send(BinaryCommand(3, 55, 1234, message_id=9))
    assert (r.data, r.message_id) == (1234, 9)
    r = dev.send(BinaryCommand(3, 20, 500_000, message_id=200))
    assert (r.command_number, r.data, r.message_id) == (20, 500_000, 200)
    assert dev.send(BinaryCommand(3, 40, 16, message_id=1)).data == 16 | 128  # ids off, move tracking on (homed)
    port.write(3, 20, 0)
    seen = []
    while True:  # bounded: the move ends (about 0.5 s real at time_scale 200)
        r = port.read()
        seen.append(r.command_number)
        if r.command_number == 20:
            break
    assert seen.count(8) >= 2 and r.data == 0


def test_zaber_move_at_constant_speed_hits_limit_and_stop(zaber_port):
    emu, port = zaber_port
    dev = BinaryDevice(port, 1)
    r = dev.send(22, -4000)
    assert (r.command_number, r.data) == (22, -4000)  # immediate reply
    r = port.read()
    assert (r.device_number, r.command_number, r.data) == (1, 9, 0)  # Limit Active at home end
    r = dev.send(22, 5000)  # above the 4 mm/s maximum
    assert (r.command_number, r.data) == (255, 22)


def test_zaber_stop_and_faults_via_independent_client(zaber_port):
    emu, port = zaber_port
    dev = BinaryDevice(port, 1)
    port.write(1, 20, MAX_POS)
    time.sleep(0.05)
    r = dev.stop()
    assert r.command_number == 23 and 0 < r.data < MAX_POS
    assert r.data == pytest.approx(U.position_to_data(emu.positions_m()[0]), abs=1)
    emu.inject("zaber1:error=255")
    r = dev.send(60)
    assert (r.command_number, r.data) == (255, 255)
    emu.clear_faults()
    emu.inject("zaber1:mute")
    port.timeout = 0.3
    with pytest.raises(ZaberSerialTimeout):
        dev.get_position()


def test_zaber_partial_message_dropped_after_10_ms():
    with ZaberEmulator(time_scale=200.0) as emu:
        ser = serial.serial_for_url(emu.url, timeout=0.5)
        try:
            ser.write(bytes([1, 60, 0]))
            time.sleep(0.05)  # > 10 ms: the device drops the partial message
            ser.write(bytes([2, 60, 0, 0, 0, 0]))
            reply = ser.read(6)
            assert reply[:2] == bytes([2, 60]) and ser.read(6) == b""
        finally:
            ser.close()


def test_zaber_emulator_descheduled_does_not_drop_a_message_whose_bytes_waited_in_the_port():
    """Under load the emulator's thread can be held between two reads while the rest of a message
    already sits in the port: that is no 10 ms gap on the line, and the message must not be dropped
    (before, the gap was measured between reads and the status query below went unanswered: the
    lost-reply 'stage stalled' faults of the real-time tests on a loaded machine). Here the thread is
    held for 60 ms on the emulator's lock with 1.5 messages read and the last 3 bytes waiting."""
    with ZaberEmulator(time_scale=200.0) as emu:
        ser = serial.serial_for_url(emu.url, timeout=0.5)
        try:
            with emu._lock:  # the loop reads, then waits here to process what it read
                ser.write(bytes([1, 60, 0, 0, 0, 0]) + bytes([2, 54, 0]))
                time.sleep(0.06)
                ser.write(bytes([0, 0, 0]))
            replies = ser.read(12)
            assert replies[:2] == bytes([1, 60]) and replies[6:8] == bytes([2, 54]), replies.hex(" ")
        finally:
            ser.close()


def test_zaber_stall_fault_ends_move_early():
    with ZaberEmulator(time_scale=200.0, faults="zaber2:stall_after_mm=2", homed=True) as emu:
        port = BinarySerial(emu.url, timeout=3.0)
        try:
            dev = BinaryDevice(port, 2)
            r = dev.move_abs(U.position_to_data(0.01))
            assert (r.command_number, r.data) == (20, U.position_to_data(0.002))  # stopped at the stall point
            assert dev.get_status() == 13
            dev.stop()  # Stop acknowledges the stall: idle again
            assert dev.get_status() == 0
        finally:
            port.close()


def test_zaber_corrupt_and_drop_faults_change_bytes():
    with ZaberEmulator(time_scale=200.0, baudrate=None, faults="zaber1:corrupt=1.0,seed=1;zaber2:drop=1.0") as emu:
        ser = serial.serial_for_url(emu.url, timeout=0.3)
        try:
            ser.write(bytes([1, 55, 7, 0, 0, 0]))
            got = ser.read(6)
            assert len(got) == 6 and all(a != b for a, b in zip(got, bytes([1, 55, 7, 0, 0, 0])))
            ser.write(bytes([2, 55, 7, 0, 0, 0]))
            assert ser.read(6) == b""
            ser.write(bytes([3, 55, 7, 0, 0, 0]))
            assert ser.read(6) == bytes([3, 55, 7, 0, 0, 0])
        finally:
            ser.close()


# ------------------------------------------------------------------ laser emulator, raw stream
@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_laser_stream_is_two_byte_format(transport):
    conv = LaserConversion()
    backend = IdealLaserBackend([0.0337, 0.0])
    with OptoNcdtEmulator(backend, channels=2, transport=transport, conversion=conv) as emu:
        ser = serial.serial_for_url(emu.urls[0], baudrate=115200, timeout=0.2)
        try:
            ser.reset_input_buffer()
            data = b""
            t_end = time.monotonic() + 2.0
            while len(data) < 200 and time.monotonic() < t_end:
                data += ser.read(64)
        finally:
            ser.close()
        b = np.frombuffer(data, dtype=np.uint8)
        start = int(np.argmax(b >= 0x80))  # align on the first high byte
        b = b[start : start + 2 * ((b.size - start) // 2)]
        assert (b[0::2] >= 0x80).all() and (b[1::2] < 0x80).all()
        values = ((b[0::2].astype(int) & 0x7F) << 7) | b[1::2]
        expected = int(round((0.0337 / 0.1 + 0.01) * 16368 / 1.02))
        assert set(values.tolist()) == {expected}


def test_laser_backend_error_codes_and_validation():
    backend = IdealLaserBackend([16376])
    with OptoNcdtEmulator(backend, channels=1) as emu:
        ser = serial.serial_for_url(emu.urls[0], timeout=0.2)
        try:
            ser.reset_input_buffer()
            data = ser.read(20)
        finally:
            ser.close()
    assert bytes([0x80 | (16376 >> 7), 16376 & 0x7F]) in data
    with pytest.raises(ValueError):
        OptoNcdtEmulator(IdealLaserBackend([5]), channels=1)._digital(0, _no_faults(), 0.0)


def _no_faults():
    from hw_interface.emulation import ActiveFaults

    return ActiveFaults(Faults(), 0.0)


# ------------------------------------------------------------------ lifecycle
def test_emulators_start_and_stop_cleanly():
    z = ZaberEmulator(transport="tcp")
    lz = OptoNcdtEmulator(channels=1, transport="pty")
    p = ProbeLineEmulator()
    for emu in (z, lz, p):
        emu.start()
        assert emu.running
    port = z.url.rsplit(":", 1)[1]
    pty_path = lz.urls[0]
    for emu in (z, lz, p):
        emu.stop()
        assert not emu.running
        emu.stop()  # idempotent
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", int(port)), timeout=0.5)
    assert not os.path.exists(pty_path) or _pty_closed(pty_path)
    assert z.url.startswith("socket://127.0.0.1:") and p.url.startswith("rfc2217://127.0.0.1:")


def _pty_closed(path: str) -> bool:
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError:
        return True
    os.close(fd)
    return False


def test_unknown_transport_rejected():
    with pytest.raises(ValueError):
        ZaberEmulator(transport="usb")


def test_benchmarks_report_measured_figures():
    figures = benchmarks(duration_s=0.3)
    for key in ("laser_emulator_rate_hz", "laser_driver_rate_hz", "optoncdt_decoder_samples_per_s",
                "zaber_framer_frames_per_s", "zaber_round_trip_ms_median", "zaber_dead_device_detection_s",
                "probe_edge_latency_ms_median"):
        assert key in figures and math.isfinite(figures[key]) and figures[key] > 0
    assert figures["laser_target_rate_hz"] == 750.0
    assert figures["zaber_dead_device_detection_s"] < 0.5


def test_inject_names_a_target_of_another_device():
    """A fault for another device is refused, naming it; per-channel faults apply to that channel only."""
    with ZaberEmulator(n_devices=2, transport="pty", baudrate=None) as emu:
        with pytest.raises(ValueError, match="laser1 is not a Zaber fault target"):
            emu.inject("laser1:mute")
        emu.inject("zaber2:mute")
        assert [a.f.mute_at for a in emu._active] == [None, 0.0]
        emu.clear_faults()
        assert [a.f.mute_at for a in emu._active] == [None, None]
    with OptoNcdtEmulator(IdealLaserBackend([0.1, 0.1]), channels=2) as emu:
        with pytest.raises(ValueError, match="zaber1 is not a laser fault target"):
            emu.inject("zaber1:mute")
