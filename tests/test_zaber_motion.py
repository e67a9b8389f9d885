"""Zaber's own library, zaber-motion (its Binary API), against the Zaber emulator, offline.

A second, independent client of the emulated T-LSR300A chain (besides zaber-serial in
tests/test_emulators.py): detect the chain without identification (``identify_devices=False``:
identification would look the devices up in Zaber's device database), home, move, read the
position, set the speed, move at constant speed and stop. The device database is pointed at a
local path that does not exist and its store is disabled, so nothing is fetched from the network.
Units are the devices' native ones (microsteps, as without identification).
"""
import time

import pytest

pytest.importorskip("zaber_motion")
from zaber_motion import DeviceDbSourceType, Library  # noqa: E402
from zaber_motion.binary import BinarySettings, Connection  # noqa: E402

from hw_interface.zaber.emulator import ZaberEmulator  # noqa: E402
from hw_interface.zaber.protocol import ZaberUnits  # noqa: E402

U = ZaberUnits()


@pytest.fixture(scope="module", autouse=True)
def offline_library(tmp_path_factory):
    Library.set_device_db_source(DeviceDbSourceType.FILE, str(tmp_path_factory.mktemp("zm") / "no_device_db.sqlite"))
    Library.disable_device_db_store()


def test_zaber_motion_detects_homes_moves_reads_sets_speed_and_stops():
    # time_scale 20: the emulated stages move 20x faster than real ones (the protocol is unchanged)
    with ZaberEmulator(time_scale=20.0, initial_positions_m=(0.004, 0.006, 0.008)) as emu, \
            Connection.open_serial_port(emu.url) as conn:
        devices = conn.detect_devices(identify_devices=False)
        assert [d.device_address for d in devices] == [1, 2, 3]
        d = devices[1]
        # powered up as a real stage: not homed, reporting the maximum range
        assert d.get_position() == pytest.approx(U.position_to_data(0.300), abs=1)
        assert d.home(timeout=30) == 0 and d.get_position() == 0
        assert emu.positions_m()[1] == pytest.approx(0.0, abs=1e-9)
        target = U.position_to_data(0.010)
        assert d.move_absolute(target, timeout=30) == target
        assert d.get_position() == target
        assert emu.positions_m()[1] == pytest.approx(U.data_to_position(target), abs=1e-9)
        speed = U.speed_to_data(0.002)
        d.settings.set(BinarySettings.TARGET_SPEED, speed)
        assert d.settings.get(BinarySettings.TARGET_SPEED) == speed
        d.move_velocity(speed)
        time.sleep(0.2)
        assert d.is_busy()
        final = d.stop(timeout=10)
        assert not d.is_busy()
        assert final == d.get_position() and final > target  # it moved up, then stopped
        assert emu.positions_m()[1] == pytest.approx(U.data_to_position(final), abs=1e-6)
        # the other stages did not move
        assert emu.positions_m()[0] == pytest.approx(0.004, abs=1e-9)
        assert emu.positions_m()[2] == pytest.approx(0.008, abs=1e-9)
