"""Zaber Binary codec, framer and the ZaberChain driver (against the emulator, never a device)."""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from zaber.serial import BinaryCommand, BinaryReply

from hw_interface.zaber.driver import ZaberChain, ZaberChainConfig, trapezoid_duration
from hw_interface.zaber.emulator import ZaberEmulator
from hw_interface.zaber.protocol import (
    CorruptReply,
    DeviceTimeout,
    FrameFault,
    MoveInterrupted,
    ReplyValidator,
    StageStalled,
    ZaberCommand,
    ZaberConnectionError,
    ZaberDeviceError,
    ZaberError,
    ZaberFramer,
    ZaberStatus,
    ZaberUnits,
    decode_message,
    encode_message,
    error_name,
)

U = ZaberUnits()
MICROSTEP = 0.09921875e-6
MAX_POS = 3023622  # floor(300 mm / microstep)

int32 = st.integers(-(1 << 31), (1 << 31) - 1)
int24 = st.integers(-(1 << 23), (1 << 23) - 1)
byte = st.integers(0, 255)


# ------------------------------------------------------------------ codec
@settings(max_examples=2000, deadline=None)
@given(byte, byte, int32)
def test_encode_decode_round_trip_against_struct_and_zaber_serial(device, command, data):
    raw = encode_message(device, command, data)
    assert raw == struct.pack("<BBi", device, command, data)
    assert raw == BinaryCommand(device, command, data).encode()  # independent implementation
    msg = decode_message(raw)
    ref = BinaryReply(raw)
    assert (msg.device, msg.command, msg.data, msg.message_id) == (device, command, data, None)
    assert (ref.device_number, ref.command_number, ref.data) == (msg.device, msg.command, msg.data)


@settings(max_examples=2000, deadline=None)
@given(byte, byte, int24, byte)
def test_message_id_mode_round_trip_against_zaber_serial(device, command, data, mid):
    raw = encode_message(device, command, data, mid)
    assert raw[5] == mid  # the last data byte is the id
    assert raw == BinaryCommand(device, command, data, message_id=mid).encode()
    msg = decode_message(raw, message_ids=True)
    ref = BinaryReply(raw, message_id=True)
    assert (msg.device, msg.command, msg.data, msg.message_id) == (device, command, data, mid)
    assert (ref.data, ref.message_id) == (data, mid)


def test_encode_rejects_out_of_range():
    with pytest.raises(ValueError):
        encode_message(1, 20, 1 << 31)
    with pytest.raises(ValueError):
        encode_message(1, 20, 1 << 23, message_id=5)
    with pytest.raises(ValueError):
        encode_message(256, 20, 0)
    with pytest.raises(ValueError):
        decode_message(b"\x01\x02\x03")


def test_commands_and_known_bytes():
    assert {c.value for c in ZaberCommand} == {0, 1, 2, 8, 9, 10, 16, 17, 18, 20, 21, 22, 23, *range(36, 57), 60, 63,
                                               255}
    # Move Absolute of device 1 to 1000 microsteps, least significant byte first.
    assert encode_message(1, ZaberCommand.MOVE_ABSOLUTE, 1000) == bytes([1, 20, 0xE8, 0x03, 0, 0])
    assert decode_message(bytes([2, 60, 0xFF, 0xFF, 0xFF, 0xFF])).data == -1


def test_error_names():
    assert error_name(64) == "invalid command"
    assert error_name(20) == "absolute position out of range"
    assert error_name(255) == "busy"
    assert error_name(42) == "set_target_speed out of range"
    assert error_name(37) == "set_microstep_resolution out of range"
    assert error_name(9999) == "error 9999"


def test_units_defaults_and_landmarks():
    assert U.microstep_m == MICROSTEP
    assert U.position_to_data(0.300) == MAX_POS
    assert U.data_to_position(64) == pytest.approx(6.35e-6)  # 64 microsteps = one step
    # DEVICES.md: speed data x 9.375 microsteps/s = data x 0.9302 um/s; 4 mm/s max.
    assert U.data_to_speed(1) == pytest.approx(0.9302e-6, rel=1e-4)
    assert U.speed_to_data(0.004) == 4300
    assert U.data_to_accel(1) == pytest.approx(11250 * MICROSTEP)
    for v in (1e-6, 1e-3, 4e-3):
        assert abs(U.data_to_speed(U.speed_to_data(v)) - v) <= U.data_to_speed(1) / 2
    custom = ZaberUnits(microstep_m=1e-6)
    assert custom.position_to_data(1e-3) == 1000


def test_trapezoid_duration():
    assert trapezoid_duration(0.0, 1e-3, 1e-2) == 0.0
    assert trapezoid_duration(0.01, 1e-3, 1e-2) == pytest.approx(0.2 + 9.9)  # two 0.1 s ramps cover 0.1 mm
    assert trapezoid_duration(1e-5, 1e-3, 1e-2) == pytest.approx(2 * np.sqrt(1e-5 / 1e-2))


# ------------------------------------------------------------------ framer
def _plausible_frame(rng: np.random.Generator, ids: bool) -> bytes:
    """A valid, range-checked reply (echo excluded: it cannot be range-checked)."""
    device = int(rng.integers(1, 4))
    kind = rng.integers(0, 6)
    if kind <= 2:
        command = int(rng.choice([1, 8, 9, 10, 20, 21, 23, 60]))
        data = int(rng.choice([0, MAX_POS, int(rng.integers(0, MAX_POS + 1))]))
    elif kind == 3:
        command, data = 54, int(rng.choice([0, 1, 13, 20, 21, 22, 23, 65]))
    elif kind == 4:
        command = int(rng.choice([40, 42, 43, 255]))
        data = int(rng.integers(0, 1 << 16))
    else:
        command, data = 50, int(rng.integers(0, 1 << 23))
    mid = int(rng.integers(4, 255)) if ids else None
    return encode_message(device, command, data, mid)


def _id_validator(ids: bool):
    base = ReplyValidator(devices=(1, 2, 3))
    if not ids:
        return base

    def validate(msg):
        reason = base(msg)
        if reason is None and not 4 <= msg.message_id <= 254:
            return f"id {msg.message_id} matches no request"
        return reason

    return validate


def _feed_chunked(framer: ZaberFramer, data: bytes, t: float, rng: np.random.Generator) -> list:
    out = []
    i = 0
    while i < len(data):
        n = int(rng.integers(1, 8))
        out += framer.feed(data[i : i + n], t)
        t += 0.001  # well inside the 30 ms gap
        i += n
    return out


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.tuples(st.integers(1, 3), st.sampled_from([1, 20, 60]), st.integers(0, MAX_POS)),
                          st.tuples(st.integers(1, 3), st.just(54), st.sampled_from([0, 1, 13, 20, 65]))),
                max_size=12),
       st.lists(st.integers(1, 20), max_size=20))
def test_framer_split_across_reads_hypothesis(frames, cuts):
    raws = [encode_message(d, c, v) for d, c, v in frames]
    stream = b"".join(raws)
    framer = ZaberFramer(ReplyValidator(devices=(1, 2, 3)))
    out, pos, t = [], 0, 0.0
    for c in cuts:
        out += framer.feed(stream[pos : pos + c], t)
        pos += c
        t += 0.002
    out += framer.feed(stream[pos:], t)
    out += framer.poll(t + 1.0)
    assert [m.raw for m in out] == raws


def test_framer_split_across_reads_10k_streams():
    rng = np.random.default_rng(1)
    for _ in range(10_000):
        raws = [_plausible_frame(rng, False) for _ in range(int(rng.integers(0, 6)))]
        framer = ZaberFramer(ReplyValidator(devices=(1, 2, 3)))
        out = _feed_chunked(framer, b"".join(raws), 0.0, rng) + framer.poll(10.0)
        assert [m.raw for m in out] == raws


def _check_random_stream(data: bytes, rng_or_cuts) -> None:
    validator = ReplyValidator(devices=(1, 2, 3))
    framer = ZaberFramer(validator)
    if isinstance(rng_or_cuts, np.random.Generator):
        out = _feed_chunked(framer, data, 0.0, rng_or_cuts)
    else:
        out, pos = [], 0
        for c in rng_or_cuts:
            out += framer.feed(data[pos : pos + c], pos * 1e-3)
            pos += c
        out += framer.feed(data[pos:], 0.5)
    out += framer.poll(100.0)
    msgs = [m for m in out if not isinstance(m, FrameFault)]
    faults = [m for m in out if isinstance(m, FrameFault)]
    for m in msgs:  # every emitted reply is plausible and is 6 bytes of the input
        assert validator(m) is None and m.raw in data
    assert 6 * len(msgs) + sum(len(f.raw) for f in faults) == len(data)  # every byte accounted for


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=120), st.lists(st.integers(1, 13), max_size=12))
def test_framer_random_bytes_never_crash_hypothesis(data, cuts):
    _check_random_stream(data, cuts)


def test_framer_random_bytes_10k_streams():
    rng = np.random.default_rng(2)
    for _ in range(10_000):
        data = rng.integers(0, 256, int(rng.integers(0, 80)), dtype=np.uint8).tobytes()
        if rng.random() < 0.5:  # random bytes that often look like replies
            data = bytes(b if i % 6 else int(rng.integers(1, 4)) for i, b in enumerate(data))
        _check_random_stream(data, rng)


@pytest.mark.parametrize("ids", [False, True])
def test_framer_lost_byte_never_yields_a_wrong_value_10k_bursts(ids):
    """Bursts of back-to-back replies separated by idle line; one byte lost in some bursts.
    Expected (independent of the framer): frames before the damaged one are delivered,
    nothing from the damaged frame on, and the loss is reported."""
    rng = np.random.default_rng(3 + ids)
    framer = ZaberFramer(_id_validator(ids), message_ids=ids, gap_s=0.03)
    t = 0.0
    for _ in range(10_000):
        raws = [_plausible_frame(rng, ids) for _ in range(int(rng.integers(1, 7)))]
        burst = bytearray(b"".join(raws))
        damaged = None
        if rng.random() < 0.5:
            k = int(rng.integers(0, len(burst)))
            del burst[k]
            damaged = k // 6
        out = _feed_chunked(framer, bytes(burst), t, rng)
        t += 0.001 * len(burst) + 0.05  # the line goes idle between bursts
        out += framer.poll(t)
        msgs = [m.raw for m in out if not isinstance(m, FrameFault)]
        faults = [m for m in out if isinstance(m, FrameFault)]
        if damaged is None:
            assert msgs == raws and not faults
        else:
            assert msgs == raws[:damaged]
            assert faults


def test_framer_incomplete_frame_reported_after_silence():
    framer = ZaberFramer(ReplyValidator(devices=(1, 2, 3)), gap_s=0.03)
    raw = encode_message(2, 60, 12345)
    assert framer.feed(raw[:4], 0.0) == []
    assert framer.poll(0.01) == []
    out = framer.poll(0.05)
    assert len(out) == 1 and isinstance(out[0], FrameFault) and out[0].raw == raw[:4]
    assert "incomplete" in out[0].reason
    # The framer starts afresh after the gap.
    assert [m.raw for m in framer.feed(raw, 0.06)] == [raw]


def test_framer_rejects_implausible_and_resyncs_at_idle():
    framer = ZaberFramer(ReplyValidator(devices=(1, 2, 3)), gap_s=0.03)
    good = encode_message(1, 60, 1000)
    bad = encode_message(7, 60, 1000)  # device 7 is not in the chain
    out = framer.feed(bad + good, 0.0)
    assert len(out) == 1 and isinstance(out[0], FrameFault) and "device number 7" in out[0].reason
    out = framer.poll(0.1)
    assert [f.raw for f in out] == [good]  # discarded until idle, and reported
    assert [m.raw for m in framer.feed(good, 0.2)] == [good]
    assert isinstance(framer.feed(encode_message(1, 60, MAX_POS + 20000), 0.3)[0], FrameFault)


# ------------------------------------------------------------------ driver against the emulator
def _chain(emu: ZaberEmulator, **cfg) -> ZaberChain:
    cfg.setdefault("renumber_min_wait_s", 0.1)  # the emulator renumbers in 0.1 s (a device in ~0.5 s)
    chain = ZaberChain(emu.url, config=ZaberChainConfig(**cfg))
    chain.open(5.0)
    return chain


@pytest.fixture(scope="module")
def rig():
    emu = ZaberEmulator(time_scale=200.0, device_numbers=(5, 7, 9), device_ids=(1111, 2222, 3333),
                        initial_positions_m=(0.10, 0.20, 0.05))
    emu.start()
    chain = _chain(emu)
    yield emu, chain
    chain.close()
    emu.stop()


def test_construct_does_no_io():
    chain = ZaberChain("/dev/this-port-does-not-exist")
    assert not chain.is_open
    with pytest.raises(ZaberConnectionError, match="this-port-does-not-exist"):
        chain.open(0.5)
    with pytest.raises(ZaberConnectionError):
        chain.send_home(1)
    with pytest.raises(ValueError):
        ZaberChain("x", device_numbers=(2, 3, 4))  # renumbering gives 1..n


def test_open_renumbers_and_identifies(rig):
    emu, chain = rig
    assert ZaberChainConfig().renumber_min_wait_s == 0.5  # the real device's renumber time
    assert emu.device_numbers() == [1, 2, 3]
    assert [chain.device_id(d) for d in (1, 2, 3)] == [1111, 2222, 3333]
    assert chain.speed(1) == pytest.approx(0.002, abs=U.data_to_speed(1))


def test_home_move_absolute_relative_within_one_microstep(rig):
    emu, chain = rig
    assert chain.home() == (0.0, 0.0, 0.0)
    assert emu.positions_m() == pytest.approx([0, 0, 0], abs=MICROSTEP)
    assert all(s.homed for s in chain.latest().stages)
    rng = np.random.default_rng(5)
    for target in rng.uniform(0.0, 0.3, 4):
        dev = int(rng.integers(1, 4))
        final = chain.move_absolute(dev, float(target))
        assert abs(final - target) <= MICROSTEP
        assert abs(emu.positions_m()[dev - 1] - target) <= MICROSTEP
        assert abs(chain.position(dev) - target) <= MICROSTEP
    start = chain.position(2)
    final = chain.move_relative(2, -0.0123456)
    assert abs(final - (start - 0.0123456)) <= MICROSTEP
    assert abs(emu.positions_m()[1] - final) <= MICROSTEP
    finals = chain.move_absolute_many([0.01, 0.02, 0.03])
    assert finals == pytest.approx([0.01, 0.02, 0.03], abs=MICROSTEP)
    assert chain.status(1) == ZaberStatus.IDLE


def test_latest_snapshot_tracks_positions_by_polling(rig):
    emu, chain = rig
    chain.move_absolute_many({1: 0.05, 2: 0.06, 3: 0.07})
    t0 = time.monotonic()
    deadline = t0 + 2.0
    while time.monotonic() < deadline:  # wait for a poll newer than t0
        snap = chain.latest()
        if all(s.position_time > t0 and s.status_time > t0 for s in snap.stages):
            break
        time.sleep(0.02)
    snap = chain.latest()
    assert snap.port == emu.url and snap.is_open
    assert snap.positions_m == pytest.approx([0.05, 0.06, 0.07], abs=MICROSTEP)
    assert [s.status for s in snap.stages] == [0, 0, 0]
    assert not snap.faulted and not any(s.busy for s in snap.stages)


def test_non_blocking_moves_and_stop(rig):
    emu, chain = rig
    chain.move_absolute(1, 0.0)
    req = chain.send_move_absolute(1, 0.3)  # 150 s emulated at 2 mm/s: still moving
    time.sleep(0.1)
    assert not req.done() and chain.latest().stages[0].busy
    (final,) = chain.stop(1)
    with pytest.raises(MoveInterrupted):
        req.wait(1.0)
    assert 0.0 < final < 0.3
    assert abs(emu.positions_m()[0] - final) <= MICROSTEP
    assert chain.status(1) == ZaberStatus.IDLE


def test_set_speed_and_acceleration(rig):
    emu, chain = rig
    chain.set_speed(None, 0.003)
    chain.set_acceleration(2, 0.1)
    assert [s.speed_data for s in emu.stages] == [U.speed_to_data(0.003)] * 3
    assert emu.stages[1].accel_data == U.accel_to_data(0.1)
    assert chain.speed(3) == pytest.approx(0.003, abs=U.data_to_speed(1))
    assert chain.acceleration(2) == pytest.approx(0.1, abs=U.data_to_accel(1))
    with pytest.raises(ZaberDeviceError) as e:
        chain.set_speed(1, 0.010)  # above the 4 mm/s maximum
    assert e.value.code == 42 and e.value.device == 1
    chain.set_speed(None, 0.002)
    assert chain.echo(3, -123456) == -123456


def test_error_replies_name_device_port_code_and_bytes(rig):
    emu, chain = rig
    with pytest.raises(ZaberDeviceError) as e:
        chain.move_absolute(2, 0.31)
    err = e.value
    assert (err.device, err.code, err.name) == (2, 20, "absolute position out of range")
    assert emu.url in str(err) and "device 2" in str(err) and "02 ff 14 00 00 00" in str(err)
    chain.move_absolute(3, 0.29)
    with pytest.raises(ZaberDeviceError) as e:
        chain.move_relative(3, 0.02)
    assert e.value.code == 21
    with pytest.raises(ZaberDeviceError) as e:
        chain.send_command(1, 99).wait(1.0)
    assert (e.value.code, e.value.name) == (64, "invalid command")
    assert chain.latest().stages[0].fault is None  # errors of own requests are raised, not flagged


def test_message_id_mode():
    with ZaberEmulator(homed=True, time_scale=200.0) as emu:
        with _chain(emu, use_message_ids=True) as chain:
            assert all(s.mode & 64 for s in emu.stages)
            assert chain.move_absolute(2, 0.123) == pytest.approx(0.123, abs=MICROSTEP)
            assert chain.position(2) == pytest.approx(0.123, abs=MICROSTEP)
            assert chain.echo(1, 4242) == 4242
            ids = [raw[5] for raw in emu.received[-5:]]
            assert all(4 <= i <= 254 for i in ids)  # never a device number
            with pytest.raises(ZaberDeviceError) as e:
                chain.move_absolute(1, -0.001)
            assert e.value.code == 20
        # Opening without ids clears the bit again.
        with _chain(emu) as chain:
            assert not any(s.mode & 64 for s in emu.stages)
            assert chain.position(2) == pytest.approx(0.123, abs=MICROSTEP)


# ------------------------------------------------------------------ faults
def _wait_for(pred, timeout: float = 2.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.005)
    return pred()


def test_silent_device_detected_within_half_a_second():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu) as chain:
        chain.position(2)
        emu.inject("zaber2:mute")
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout) as e:
            chain.position(2)
        assert time.monotonic() - t0 < 0.5
        msg = str(e.value)
        assert e.value.device == 2 and e.value.port == emu.url
        assert "device 2" in msg and emu.url in msg and "last reply from device 2" in msg
        last = e.value.last_reply  # the last thing device 2 did send, quoted byte for byte
        assert last is not None and last.device == 2 and last.raw.hex(" ") in msg
        # Passive detection: the keep-alive poller flags it without any call.
        chain.clear_faults()
        t0 = time.monotonic()
        flagged = _wait_for(lambda: isinstance(chain.latest().stages[1].fault, DeviceTimeout), 1.0)
        assert flagged and time.monotonic() - t0 < 0.5
        snap = chain.latest()
        assert not snap.stages[1].alive and snap.stages[0].fault is None
        assert chain.position(1) >= 0.0  # the others still answer


def test_device_going_silent_during_a_move_fails_the_move_within_half_a_second():
    with ZaberEmulator(homed=True, time_scale=1.0) as emu, _chain(emu) as chain:
        result = {}

        def mover():
            try:
                chain.move_absolute(3, 0.25)
            except ZaberError as e:
                result["error"] = e
                result["t"] = time.monotonic()

        th = threading.Thread(target=mover)
        th.start()
        time.sleep(0.2)
        t0 = time.monotonic()
        emu.inject("zaber3:mute")
        th.join(3.0)
        assert isinstance(result.get("error"), DeviceTimeout) and result["error"].device == 3
        assert result["t"] - t0 < 0.5


def test_error_fault_is_raised_with_device_port_and_code():
    with ZaberEmulator(time_scale=200.0, faults="zaber3:error=255") as emu:
        chain = ZaberChain(emu.url, config=ZaberChainConfig(renumber_min_wait_s=0.1))
        with pytest.raises(ZaberDeviceError) as e:
            chain.open(3.0)  # the handshake's first query to device 3 fails
        assert (e.value.device, e.value.code, e.value.name) == (3, 255, "busy")
        assert emu.url in str(e.value) and not chain.is_open


def test_stalled_stage_is_reported():
    with ZaberEmulator(homed=True, time_scale=200.0) as emu, _chain(emu) as chain:
        emu.inject("zaber1:stall_after_mm=1")
        with pytest.raises(StageStalled) as e:
            chain.move_absolute(1, 0.005)
        assert e.value.device == 1 and emu.url in str(e.value) and "target 5.0000 mm" in str(e.value)
        assert chain.status(1) == ZaberStatus.STALLED
        with pytest.raises(StageStalled):
            chain.move_relative(1, 0.003)  # expected end known exactly: stalls again after 1 mm
        emu.clear_faults()
        assert chain.move_relative(1, 0.001) == pytest.approx(emu.positions_m()[0], abs=MICROSTEP)


def test_corrupt_replies_name_device_port_and_bytes():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu) as chain:
        emu.inject("zaber2:corrupt=1.0,seed=4")
        with pytest.raises(ZaberError) as e:
            for _ in range(5):
                chain.position(2)
        err = e.value
        assert isinstance(err, CorruptReply), err
        assert err.device == 2 and err.port == emu.url and err.frame_errors
        msg = str(err)
        assert "device 2" in msg and emu.url in msg and "corrupt data meanwhile" in msg
        assert isinstance(chain.latest().fault, ZaberError)


def test_lost_bytes_never_give_a_wrong_position():
    """With random byte loss every answer is either exact or an error naming the port."""
    with ZaberEmulator(homed=True, time_scale=200.0, initial_positions_m=(0.011, 0.022, 0.033)) as emu, \
            _chain(emu, retries=0) as chain:  # the framer alone (retries: tests/test_zaber_link.py)
        emu.inject("zaber:drop=0.03,seed=7")
        truth = emu.positions_m()
        errors, answers = 0, 0
        for i in range(45):
            dev = 1 + i % 3
            try:
                p = chain.position(dev)
                answers += 1
                assert abs(p - truth[dev - 1]) <= MICROSTEP
            except ZaberError as e:
                errors += 1
                assert emu.url in str(e)
        assert errors > 0 and answers > 0


def test_delayed_reply_times_out_then_is_reported_late():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu, poll_period_s=None) as chain:
        emu.inject("zaber1:delay_ms=350")
        with pytest.raises(DeviceTimeout) as e:
            chain.position(1)
        assert e.value.device == 1 and not isinstance(e.value, CorruptReply)
        late = _wait_for(lambda: chain.latest().fault, 1.0)
        assert late is not None and "late reply" in str(late) and emu.url in str(late)
        emu.clear_faults()
        chain.clear_faults()
        assert chain.position(1) >= 0.0


def test_stray_reply_of_an_abandoned_move_never_pairs_with_the_next_move():
    """Replies delayed 150 ms; the caller gives up on a move after 50 ms. Its reply still
    comes, after the next move was sent: it must not be taken as that move's reply."""
    with ZaberEmulator(homed=True, time_scale=200.0) as emu, _chain(emu, poll_period_s=None) as chain:
        chain.move_absolute(1, 0.0)
        emu.inject("zaber1:delay_ms=150")
        with pytest.raises(DeviceTimeout):
            chain.move_absolute(1, 0.001, timeout=0.05)
        final = chain.move_absolute(1, 0.002)
        assert abs(final - 0.002) <= MICROSTEP and abs(emu.positions_m()[0] - 0.002) <= MICROSTEP
        assert chain.latest().unmatched_replies >= 1  # the stray reply, discarded


def test_open_timeout_names_the_silent_device():
    with ZaberEmulator(time_scale=200.0, faults="zaber2:mute") as emu:
        chain = ZaberChain(emu.url, config=ZaberChainConfig(renumber_min_wait_s=0.1))
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout) as e:
            chain.open(2.0)
        assert e.value.device == 2 and "Renumber" in str(e.value) and emu.url in str(e.value)
        assert time.monotonic() - t0 < 2.0 and not chain.is_open


def test_close_fails_outstanding_requests_and_is_idempotent():
    with ZaberEmulator(time_scale=1.0) as emu:
        chain = _chain(emu)
        req = chain.send_move_absolute(1, 0.2)
        chain.close()
        with pytest.raises(ZaberError, match="closed"):
            req.wait(1.0)
        chain.close()
        assert not chain.latest().is_open
