"""The Zaber serial link on a real machine: networked ports and timeouts, retries after
corrupt or lost bytes, exclusive ports, device settings restored at close, and the
commands a T-LSR300A answers (against the emulator, never a device)."""

from __future__ import annotations

import time

import pytest
import serial
from zaber.serial import BinaryDevice, BinarySerial

from hw_interface.zaber.driver import ZaberChain, ZaberChainConfig
from hw_interface.zaber.emulator import T_LSR300A_DEVICE_ID, ZaberEmulator
from hw_interface.zaber.protocol import DeviceTimeout, ZaberCommand, ZaberConnectionError, ZaberDeviceError, ZaberError, ZaberUnits

U = ZaberUnits()
MICROSTEP = U.microstep_m


def _chain(url: str, open_timeout: float = 5.0, **cfg) -> ZaberChain:
    cfg.setdefault("renumber_min_wait_s", 0.1)
    chain = ZaberChain(url, config=ZaberChainConfig(**cfg))
    chain.open(open_timeout)
    return chain


# ------------------------------------------------------------------ 1. URLs and timeouts
def test_chain_runs_over_rfc2217():
    with ZaberEmulator(transport="rfc2217", time_scale=200.0) as emu:
        assert emu.url.startswith("rfc2217://127.0.0.1:")
        with _chain(emu.url) as chain:
            assert chain.home() == (0.0, 0.0, 0.0)
            assert chain.move_absolute(2, 0.0123) == pytest.approx(0.0123, abs=MICROSTEP)
            assert chain.position(2) == pytest.approx(0.0123, abs=MICROSTEP)


def test_config_documents_timeouts_with_units():
    doc = ZaberChainConfig.__doc__ or ""
    cfg = ZaberChainConfig()
    for name in ("reply_timeout_s", "read_timeout_s", "write_timeout_s"):
        assert hasattr(cfg, name) and name in doc
    assert cfg.exclusive is True


@pytest.mark.parametrize("transport", ["tcp", "rfc2217"])
def test_reply_timeout_is_configurable_for_a_slow_link(transport):
    """Replies 350 ms late (a slow networked link): the default 0.2 s times out, 1 s works."""
    with ZaberEmulator(homed=True, transport=transport, time_scale=200.0) as emu:
        with _chain(emu.url, poll_period_s=None) as chain:
            emu.inject("zaber:delay_ms=350")
            with pytest.raises(DeviceTimeout):
                chain.position(1)
        emu.clear_faults()
        time.sleep(0.5)
        emu.inject("zaber:delay_ms=350")
        with _chain(emu.url, 30.0, poll_period_s=None, reply_timeout_s=1.0,
                    renumber_wait_s=1.5) as chain:
            assert chain.position(1) >= 0.0
            assert chain.move_absolute(1, 0.001) == pytest.approx(0.001, abs=MICROSTEP)


# ------------------------------------------------------------------ 2. resync and retries
def test_lost_bytes_are_retried_and_counted():
    with ZaberEmulator(homed=True, time_scale=200.0, initial_positions_m=(0.011, 0.022, 0.033)) as emu, \
            _chain(emu.url, poll_period_s=None, retries=3) as chain:
        truth = emu.positions_m()
        emu.inject("zaber:drop=0.03,seed=3")
        for i in range(60):
            dev = 1 + i % 3
            assert abs(chain.position(dev) - truth[dev - 1]) <= MICROSTEP  # never a wrong value, never a fault
        snap = chain.latest()
        assert snap.retries > 0 and sum(s.retries for s in snap.stages) == snap.retries
        assert all(s.fault is None for s in snap.stages)


def test_corrupt_bytes_are_retried():
    """A corrupted byte the framer detects is retried (a corrupted low data byte cannot be
    detected by any Binary reader: see protocol.py), so no call fails."""
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url, poll_period_s=None, retries=3) as chain:
        emu.inject("zaber:corrupt=0.02,seed=5")
        for i in range(60):
            chain.status(1 + i % 3)
        assert chain.latest().retries > 0


def test_lost_move_reply_is_recovered_by_retrying_the_absolute_move():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url, poll_period_s=0.02, retries=3) as chain:
        chain.home()
        emu.inject("zaber1:drop=0.02,seed=11")
        targets = [0.001 * k for k in range(1, 31)]
        for t in targets:
            assert chain.move_absolute(1, t) == pytest.approx(t, abs=MICROSTEP)
        emu.clear_faults()
        assert chain.latest().retries > 0
        assert emu.positions_m()[0] == pytest.approx(targets[-1], abs=MICROSTEP)


def test_faults_when_retries_fail():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url, poll_period_s=None, retries=2) as chain:
        emu.inject("zaber2:corrupt=1.0,seed=4")
        with pytest.raises(ZaberError):
            chain.position(2)
        assert chain.latest().stages[1].retries == 2


# ------------------------------------------------------------------ 3. exclusive ports
def test_second_client_is_refused_on_pty():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url) as chain:
        second = ZaberChain(emu.url, config=ZaberChainConfig(renumber_min_wait_s=0.1))
        with pytest.raises(ZaberConnectionError, match="cannot open Zaber port"):
            second.open(1.0)
        assert emu.device_numbers() == [1, 2, 3] and chain.position(1) >= 0.0
    # pyserial's own exclusive flag is refused too
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url):
        with pytest.raises(serial.SerialException):
            serial.Serial(emu.url, exclusive=True)


@pytest.mark.parametrize("transport", ["tcp", "rfc2217"])
def test_second_client_is_refused_on_a_socket(transport):
    with ZaberEmulator(transport=transport, time_scale=200.0) as emu:
        with _chain(emu.url) as chain:
            second = ZaberChain(emu.url, config=ZaberChainConfig(renumber_min_wait_s=0.1))
            with pytest.raises(ZaberConnectionError, match="cannot open Zaber port"):
                second.open(1.0)
            assert chain.position(1) >= 0.0
        with _chain(emu.url) as chain:  # free again once the first client has closed
            assert chain.position(1) >= 0.0


# ------------------------------------------------------------------ 4. settings restored at close
def test_message_id_mode_and_speed_are_restored_at_close():
    with ZaberEmulator(time_scale=200.0, initial_mode=0) as emu:
        speed0 = [s.speed_data for s in emu.stages]
        with _chain(emu.url, use_message_ids=True) as chain:
            assert all(s.mode & 64 for s in emu.stages)
            chain.home()
            chain.set_speed(None, 0.003)
        assert not any(s.mode & 64 for s in emu.stages)
        assert all(s.mode & 128 for s in emu.stages)  # the home status the device set is kept
        assert [s.speed_data for s in emu.stages] == speed0


# ------------------------------------------------------------------ 5. T-LSR300A commands
def test_emulator_answers_t_lsr300a_commands_through_the_driver():
    with ZaberEmulator(homed=True, time_scale=200.0) as emu, _chain(emu.url, poll_period_s=None) as chain:
        assert [chain.device_id(d) for d in (1, 2, 3)] == [T_LSR300A_DEVICE_ID] * 3
        assert T_LSR300A_DEVICE_ID != 0

        def q(cmd, data=0, dev=1):
            return chain.send_command(dev, cmd, data).wait(1.0).data

        assert q(51) > 0  # firmware version x 100
        assert q(52) > 0  # supply voltage x 10
        assert q(63) > 0  # serial number
        assert q(53, 37) == 64 and q(53, 44) == emu.max_position_data
        for setting in (38, 39, 40, 41, 42, 43, 45, 46, 47, 48):
            q(53, setting)
        assert q(41, 1000) == 1000 and q(53, 41) == 1000  # home speed
        assert q(44, 2_000_000) == 2_000_000 and q(53, 44) == 2_000_000  # max position
        with pytest.raises(ZaberDeviceError) as e:
            chain.send_command(1, 20, 2_100_000).wait(1.0)  # beyond the new maximum position
        assert e.value.code == 20
        q(44, emu.max_position_data)
        assert q(48, 7) == 7  # alias
        chain.move_absolute(1, 0.01)
        assert q(16, 3) == 3  # store current position at address 3
        assert q(17, 3) == U.position_to_data(0.01)
        chain.move_absolute(1, 0.02)
        assert chain.send_command(1, 18, 3).wait(5.0).data == U.position_to_data(0.01)
        assert emu.positions_m()[0] == pytest.approx(0.01, abs=MICROSTEP)
        assert q(45, 1000) == 1000 and chain.position(1) == pytest.approx(U.data_to_position(1000))


def test_emulator_answers_t_lsr300a_commands_through_zaber_serial():
    with ZaberEmulator(time_scale=200.0) as emu:
        port = BinarySerial(emu.url, timeout=3.0)
        try:
            dev = BinaryDevice(port, 1)
            assert dev.send(50).data == T_LSR300A_DEVICE_ID
            for cmd in (51, 52, 63):
                r = dev.send(cmd)
                assert r.command_number == cmd and r.data > 0
            for setting in (37, 40, 41, 42, 43, 44):
                assert dev.send(53, setting).command_number == setting
            assert dev.send(16, 0).data == 0
            assert dev.send(18, 0).command_number == 18
        finally:
            port.close()


def test_emulator_powers_up_not_homed():
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url) as chain:
        assert not any(s.homed for s in chain.latest().stages)
        assert not any(s.mode & 128 for s in emu.stages)


def test_emulator_powers_up_at_the_maximum_range_as_the_manual_states():
    """A T-series stage at power-up reports the maximum range (Set Current Position cmd 45:
    "when the power first comes on the position will default to the maximum range") and is not
    homed (Set Home Status cmd 103: 0 on power-up or reset), wherever its carriage is; Home
    gives the reference, Reset loses it again."""
    with ZaberEmulator(time_scale=200.0, initial_positions_m=(0.011, 0.022, 0.033)) as emu, \
            _chain(emu.url, poll_period_s=None) as chain:
        assert [chain.position(d) for d in (1, 2, 3)] == pytest.approx([0.300] * 3, abs=1e-6)
        assert emu.positions_m() == pytest.approx([0.011, 0.022, 0.033], abs=1e-9)  # the carriages did not move
        chain.home([1])
        assert chain.position(1) == pytest.approx(0.0, abs=1e-9) and chain.latest().stages[0].homed
        assert chain.position(2) == pytest.approx(0.300, abs=1e-6) and not chain.latest().stages[1].homed
    with ZaberEmulator(time_scale=200.0, initial_positions_m=(0.011, 0.022, 0.033), homed=True) as emu, \
            _chain(emu.url, poll_period_s=None) as chain:
        assert [chain.position(d) for d in (1, 2, 3)] == pytest.approx([0.011, 0.022, 0.033], abs=1e-6)
        assert all(s.homed for s in chain.latest().stages)


# ------------------------------------------------------------------ 3. in the job: settings and report
def test_reply_timeout_and_retries_reach_the_chain_from_the_scenario_and_the_cli():
    """``devices.motors.reply_timeout`` / ``retries`` (CLI: ``--reply-timeout`` / ``--retries``) configure
    the hardware station's Zaber chain; bad values are refused naming the key."""
    from diagrams.cli import build_parser
    from diagrams.cli.hw import link_args_into
    from diagrams.scenario import load_scenario
    from diagrams.hardware_station import MakeHardwareStation

    sc = load_scenario(None, ["devices.motors.reply_timeout=0.75", "devices.motors.retries=5"])
    st = MakeHardwareStation(sc, urls={k: "socket://127.0.0.1:9" for k in
                                       ("motors", "laser_a", "laser_b", "laser_c", "probe")})
    cfg = st.hardware.motors.chain.config
    assert (cfg.reply_timeout_s, cfg.retries) == (0.75, 5)
    args = build_parser().parse_args(["hw", "--reply-timeout", "1.5", "--retries", "4", "status"])
    m = link_args_into(load_scenario(), args).devices.motors
    assert (m.reply_timeout, m.retries) == (1.5, 4)
    with pytest.raises(ValueError, match="devices.motors.retries"):
        load_scenario(None, ["devices.motors.retries=-1"])
    with pytest.raises(ValueError, match="devices.motors.reply_timeout"):
        load_scenario(None, ["devices.motors.reply_timeout=0"])


def test_a_job_with_lost_and_corrupt_bytes_reports_retries_and_frame_errors_per_stage(tmp_path):
    """One point in real time through the sim-backed emulators with lost and corrupted Zaber bytes
    (0.4 % of the bytes each): the report counts the retries and frame errors per stage. The job
    usually ends DONE; a lost reply while the executor waits for the stages to stop can still end it
    in FAULT (seen once in three runs: "waited more than 2.000 s for idle in mode STOPPING"): the
    counts are reported either way."""
    import json

    from probing import FAST_PROBING  # tests/probing.py

    from diagrams.hardware_job import run_hardware_job
    from diagrams.scenario import load_scenario
    from hw_interface.sim_backends import start_emulators

    sc = load_scenario(None, ["plant=kinematic", "job.n_points=1", "devices.motors.retries=6", *FAST_PROBING])
    with start_emulators(sc, backed_by_sim=True, homed=True, faults="zaber:drop=0.004,corrupt=0.004,seed=7") as emu:
        res = run_hardware_job(sc, tmp_path / "job", urls=emu.urls, truth=emu.truth)
    assert res.ok or res.mode == "FAULT", (res.mode, res.fault)
    print(f"\njob: {res.mode} {res.fault}")
    link = json.loads((tmp_path / "job" / "report.json").read_text())["hardware"]["zaber_link"]
    per = link["stages"]
    print(f"\nZaber link in a 1-point job with drop=corrupt=0.004: {link}")
    assert set(per) == {"a", "b", "c"}
    assert link["retries"] > 0 and sum(v["retries"] for v in per.values()) == link["retries"], link
    assert link["frame_errors"] > 0 and 0 < sum(v["frame_errors"] for v in per.values()) <= link["frame_errors"], link
    assert "Zaber link:" in (tmp_path / "job" / "report.txt").read_text()


def test_lost_stop_reply_is_recovered_by_sending_stop_again():
    """A Stop's reply lost on the wire (it comes when the stage has stopped): the status poll then
    answers idle while the Stop is still unanswered, so the reply was lost (the device answers in
    order); Stop is idempotent, so it is sent again and answers with where the stage stopped.
    Before, the Stop waited out its timeout and the run ended with the stage 'unconfirmed'."""
    with ZaberEmulator(time_scale=20.0) as emu, _chain(emu.url, poll_period_s=0.02, retries=3) as chain:
        chain.home()
        emu.inject("zaber1:drop=0.01,seed=5")
        for k in range(20):
            chain.send_move_absolute(1, 0.050 if k % 2 == 0 else 0.0)
            time.sleep(0.05)
            final = chain.stop(1, timeout=3.0)[0]
            assert final == pytest.approx(emu.positions_m()[0], abs=MICROSTEP)
        emu.clear_faults()
        assert chain.latest().stages[0].retries > 0


def test_a_reader_held_by_a_loaded_host_does_not_declare_the_device_dead():
    """The host stalls (a loaded machine; an in-process emulator stalls with it): when the driver's
    reader runs again first, before the device's reply could be written, the time it was held must not
    count against the device. Here the reader and the emulator are both held 0.5 s (2.5 reply timeouts)
    after a status query; before, the query failed with DeviceTimeout (the real-time tests' 'stage
    stalled or stopped answering' at load), now it gets its reply."""
    with ZaberEmulator(time_scale=200.0) as emu, _chain(emu.url, poll_period_s=None) as chain:
        chain.home()
        with emu._lock:  # the emulator reads the query, then waits here to process it
            req = chain._send(1, ZaberCommand.RETURN_STATUS)
            with chain._lock:  # the reader, too, is held
                time.sleep(0.5)
            time.sleep(0.05)  # the reader runs again first, the emulator still held
        assert req.wait(2.0).data == 0
        assert chain.latest().stages[0].fault is None
