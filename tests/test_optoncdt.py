"""optoNCDT 1302 decoder, conversion and LaserSensor/LaserArray (against the emulator)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_interface.optoncdt.driver import LaserArray, LaserConfig, LaserSensor, LaserStreamError, StaleStream
from hw_interface.optoncdt.emulator import IdealLaserBackend, OptoNcdtEmulator
from hw_interface.optoncdt.protocol import (
    ERROR_NAMES,
    LaserConversion,
    OptoNcdtDecoder,
    decode_pairs,
    encode_values,
    error_name,
    landmarks,
)

CONV = LaserConversion()  # ILD1302-100
LSB = CONV.measuring_range_m * 1.02 / 16368  # one digital step (m)


def reference_decode(data: bytes) -> tuple[list[int], int]:
    """Independent byte-at-a-time state machine: (values, discarded bytes incl. a trailing high byte)."""
    values, discarded, high = [], 0, None
    for b in data:
        if b & 0x80:
            if high is not None:
                discarded += 1  # high byte followed by another high byte
            high = b
        else:
            if high is None:
                discarded += 1  # low byte without its high byte
            else:
                values.append(((high & 0x7F) << 7) | b)
                high = None
    return values, discarded + (high is not None)


# ------------------------------------------------------------------ format and conversion
def test_worked_example_2099():
    assert encode_values([2099]) == bytes([0x90, 0x33])
    values, discarded, carry = decode_pairs(np.frombuffer(b"\x90\x33", dtype=np.uint8))
    assert values.tolist() == [2099] and discarded == 0 and carry == 0


def test_conversion_landmarks():
    mr = CONV.measuring_range_m
    lm = landmarks(CONV)
    assert abs(lm["start"]) < 1e-4 * mr  # 161: start of range
    assert lm["mid"] == pytest.approx(0.5 * mr, abs=1e-9)  # 8184: mid-range
    assert lm["end"] == pytest.approx(mr, abs=1e-4 * mr)  # 16207: end of range
    for model_mr in (0.020, 0.050, 0.200):
        c = LaserConversion(measuring_range_m=model_mr)
        assert float(c.to_distance_m(8184)) == pytest.approx(model_mr / 2)
    # x_mm = (digital * 1.02 / 16368 - 0.01) * MR, written out independently
    assert float(CONV.to_distance_m(2099)) * 1e3 == pytest.approx((2099 * 1.02 / 16368 - 0.01) * 100)


def test_conversion_inverse_and_errors():
    codes = np.arange(0, 16370)
    assert np.array_equal(CONV.to_digital(CONV.to_distance_m(codes)), codes)
    err = np.arange(16370, 16384)
    assert np.isnan(CONV.to_distance_m(err)).all()
    assert CONV.to_digital(-0.01).item() == 16372 and CONV.to_digital(0.2).item() == 16374
    assert CONV.to_digital(math.nan).item() == 16370
    assert error_name(16370) == "no object" and error_name(16380) == "trigger too fast"
    assert set(ERROR_NAMES) == {16370, 16372, 16374, 16376, 16378, 16380}
    assert error_name(16371) == "no valid measurement (code 16371)"


# ------------------------------------------------------------------ decoder properties
def _feed_in_cuts(dec, data, cuts) -> list:
    """Feed data to the decoder in pieces of the given lengths (then the rest); the values out."""
    out, pos = [], 0
    for c in cuts:
        out += dec.feed(data[pos : pos + c]).values.tolist()
        pos += c
    return out + dec.feed(data[pos:]).values.tolist()


@settings(max_examples=500, deadline=None)
@given(st.lists(st.integers(0, 16383), max_size=60), st.lists(st.integers(1, 9), max_size=20))
def test_round_trip_split_across_reads_hypothesis(values, cuts):
    dec = OptoNcdtDecoder()
    out = _feed_in_cuts(dec, encode_values(values), cuts)
    assert out == values and dec.discarded == 0


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=100), st.lists(st.integers(1, 9), max_size=20))
def test_random_bytes_match_reference_hypothesis(data, cuts):
    dec = OptoNcdtDecoder()
    out = _feed_in_cuts(dec, data, cuts)
    ref_values, ref_discarded = reference_decode(data)
    assert out == ref_values
    pending = 1 if data and data[-1] & 0x80 else 0  # a trailing high byte waits for its low byte
    assert dec.discarded + pending == ref_discarded
    assert 2 * len(out) + dec.discarded + pending == len(data)


def test_random_bytes_10k_streams_match_reference():
    rng = np.random.default_rng(11)
    for _ in range(10_000):
        data = rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        dec = OptoNcdtDecoder()
        out, pos = [], 0
        while pos < len(data):
            n = int(rng.integers(1, 12))
            chunk = dec.feed(data[pos : pos + n])
            assert chunk.values.dtype == np.int32 and ((chunk.values >= 0) & (chunk.values <= 16383)).all()
            out += chunk.values.tolist()
            pos += n
        ref_values, ref_discarded = reference_decode(data)
        assert out == ref_values
        assert dec.discarded + (1 if data and data[-1] & 0x80 else 0) == ref_discarded


def test_isolated_lost_bytes_never_give_a_wrong_value_10k_streams():
    """Drop random, non-adjacent bytes from valid streams: the decoder emits exactly the
    values whose two bytes both arrived, in order, and counts one discarded byte per
    half-lost value (so no loss is silent)."""
    rng = np.random.default_rng(12)
    for _ in range(10_000):
        n = int(rng.integers(1, 40))
        values = rng.integers(0, 16384, n)
        data = np.frombuffer(encode_values(values), dtype=np.uint8)
        lost = rng.random(data.size) < rng.choice([0.02, 0.1, 0.3])
        lost[1:] &= ~lost[:-1]  # isolated losses only (see the next test)
        keep = ~lost
        pairs = keep.reshape(-1, 2)
        expected = values[pairs.all(axis=1)].tolist()
        half_lost = int((pairs.sum(axis=1) == 1).sum())
        received = data[keep].tobytes()
        dec = OptoNcdtDecoder()
        out, pos = [], 0
        while pos < len(received):
            k = int(rng.integers(1, 16))
            out += dec.feed(received[pos : pos + k]).values.tolist()
            pos += k
        trailing_high = 1 if received and received[-1] & 0x80 else 0  # waits for its low byte
        assert out == expected
        assert dec.discarded + trailing_high == half_lost


def test_two_adjacent_lost_bytes_are_undetectable_documented_limit():
    """Losing value k's low byte and value k+1's high byte leaves a valid pair mixing the two
    (high bits of k, low bits of k+1): no format-level reader can detect it. For a slowly
    varying distance the mix equals v[k+1] or is off by a multiple of 128 counts."""
    values = [1000, 1300, 1301]
    data = bytearray(encode_values(values))
    del data[1:3]  # low byte of 1000, high byte of 1300
    chunk = OptoNcdtDecoder().feed(bytes(data))
    assert chunk.values.tolist() == [((1000 >> 7) << 7) | (1300 & 0x7F), 1301] and chunk.discarded == 0


def test_decoder_throughput_is_vectorised():
    values = np.random.default_rng(0).integers(0, 16370, 200_000)
    data = encode_values(values)
    t0 = time.perf_counter()
    decoded, discarded, _ = decode_pairs(np.frombuffer(data, dtype=np.uint8))
    assert np.array_equal(decoded, values) and discarded == 0
    assert time.perf_counter() - t0 < 1.0  # generous: vectorised decoding is ~100x faster


# ------------------------------------------------------------------ driver against the emulator
def test_construct_does_no_io_and_bad_port_is_clear():
    s = LaserSensor("/dev/no-such-laser-port")
    assert not s.is_open and s.latest().stale
    with pytest.raises(LaserStreamError, match="no-such-laser-port"):
        s.open(0.2)


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_array_reads_backend_distances(transport):
    backend = IdealLaserBackend([0.0123, 0.05, 0.0877])
    with OptoNcdtEmulator(backend, transport=transport) as emu, LaserArray(emu.urls) as lasers:
        lasers.open(2.0)
        time.sleep(0.1)
        samples = lasers.latest()
        for ch, (sample, d) in enumerate(zip(samples, [0.0123, 0.05, 0.0877])):
            assert sample.channel == ch and sample.port == emu.urls[ch]
            assert sample.valid and abs(sample.distance_m - d) <= LSB / 2 + 1e-12
            assert sample.count > 0 and sample.discarded_bytes == 0 and sample.fault is None
        c0 = samples[0].count
        assert lasers.distances_m() == pytest.approx([0.0123, 0.05, 0.0877], abs=LSB)
        backend.set_distance(1, 0.02)
        time.sleep(0.1)
        assert lasers.latest()[1].distance_m == pytest.approx(0.02, abs=LSB)
        assert lasers.latest()[0].count > c0
        t, v = lasers.sensors[1].recent(5)
        assert v.size == 5 and (np.diff(t) >= 0).all()


def test_no_target_is_reported_as_error_code():
    with OptoNcdtEmulator(faults="laser2:no_target") as emu, LaserArray(emu.urls) as lasers:
        lasers.open(2.0)
        time.sleep(0.05)
        s = lasers.latest()
        assert s[1].error_code == 16370 and s[1].error_name == "no object"
        assert math.isnan(s[1].distance_m) and not s[1].valid and s[1].error_count > 0
        assert s[0].valid and s[2].valid
        assert math.isnan(lasers.distances_m()[1])
        emu.inject("laser3:no_target,error_code=16374")
        time.sleep(0.05)
        assert lasers.latest()[2].error_name == "too far"


def test_stale_stream_flagged_naming_the_port():
    with OptoNcdtEmulator(channels=1) as emu, LaserSensor(emu.urls[0]) as sensor:
        sensor.open(2.0)
        assert not sensor.latest().stale
        emu.inject("laser1:mute")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0 and not sensor.latest().stale:
            time.sleep(0.02)
        s = sensor.latest()
        assert s.stale and isinstance(s.fault, StaleStream) and emu.urls[0] in str(s.fault)
        assert "no bytes for" in str(s.fault) and s.age_s > 0.5 and not s.valid
        assert time.monotonic() - t0 < 1.0  # flagged soon after the 0.5 s bound


def test_open_on_silent_port_raises_stale():
    with OptoNcdtEmulator(channels=1, faults="laser1:mute") as emu:
        with pytest.raises(StaleStream, match="no value within"):
            LaserSensor(emu.urls[0]).open(0.3)


def test_lost_and_corrupt_bytes_are_flagged_and_lost_bytes_never_wrong():
    backend = IdealLaserBackend([0.03, 0.06])
    truth = [int(CONV.to_digital(0.03)), int(CONV.to_digital(0.06))]
    with OptoNcdtEmulator(backend, channels=2, faults="laser1:drop=0.05,seed=1;laser2:corrupt=0.05,seed=2") as emu:
        with LaserArray(emu.urls) as lasers:
            lasers.open(2.0)
            time.sleep(0.3)
            s = lasers.latest()
            t, v = lasers.sensors[0].recent()
            assert set(v.tolist()) == {truth[0]}  # loss costs values, never changes one
            for sample in s:
                assert sample.discarded_bytes > 0
                assert isinstance(sample.fault, LaserStreamError) and sample.port in str(sample.fault)
                assert "discarded" in str(sample.fault)


def test_baud_rate_is_configuration():
    assert LaserConfig().baudrate == 115200
    with OptoNcdtEmulator(channels=1) as emu:
        with LaserSensor(emu.urls[0], LaserConfig(baudrate=38400)) as sensor:
            sensor.open(2.0)
            assert sensor._serial.baudrate == 38400


def test_a_reader_held_by_a_loaded_host_is_not_a_stale_sensor():
    """The reader thread held 1.5 x the stale limit while the sensor keeps streaming into the port: that
    is no silence of the sensor (before: flagged stale, the real-time tests' 'laser a out of range' at
    load); held past twice the limit the data is too old and it is stale again."""
    with OptoNcdtEmulator(channels=1) as emu, LaserSensor(emu.urls[0]) as sensor:
        sensor.open(2.0)
        limit = sensor.config.stale_after_s
        read = sensor._read
        hold = {"s": 0.0}

        def held_read(ser):
            s, hold["s"] = hold["s"], 0.0
            time.sleep(s)
            return read(ser)

        sensor._read = held_read
        time.sleep(0.05)
        hold["s"] = 1.5 * limit
        time.sleep(0.05)  # the reader is now inside its held read
        t_end = time.monotonic() + 1.5 * limit - 0.1
        while time.monotonic() < t_end:
            assert not sensor.latest().stale, sensor.latest().fault
            time.sleep(0.02)
        time.sleep(0.3)
        assert not sensor.latest().stale
        hold["s"] = 2.5 * limit
        time.sleep(2.2 * limit)
        assert sensor.latest().stale
