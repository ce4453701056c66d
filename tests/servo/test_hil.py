"""Bring-up checks that run on real servos when TILTX_SERVO_PORT names a U2D2 with the five
XL330 of the profile, and on the emulator otherwise (marker ``hil``). Read-only apart from
configure(): nothing moves."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from tiltx_mission.cli import main
from tiltx_mission.profile import HardwareProfile
from tiltx_mission.servo.dynamixel import DynamixelBus
from tiltx_mission.servo.emulator import Emulator

pytestmark = pytest.mark.hil


@pytest.fixture
def servo_port(profile: HardwareProfile) -> Iterator[str]:
    port = os.environ.get("TILTX_SERVO_PORT")
    if port:
        yield port
        return
    emu = Emulator(profile.servos.ids, baud=profile.servos.baud, wire_model=True, latency_ms=1.0).start()
    try:
        yield emu.port
    finally:
        emu.stop()


def test_scan_finds_the_profile_servos(servo_port: str, capsys: pytest.CaptureFixture[str]) -> None:
    ids = ",".join(str(i) for i in range(0, 10))
    assert main(["servo", "scan", "--port", servo_port, "--ids", ids]) == 0
    assert "5 servo(s)" in capsys.readouterr().out


async def test_configure_and_read_all_states(servo_port: str, profile: HardwareProfile) -> None:
    async with DynamixelBus(servo_port, profile.servos) as bus:
        await bus.configure()
        states = await bus.read_states()
        assert sorted(states) == sorted(profile.servos.ids)
        for s in states.values():
            assert 3.5 <= s.voltage_v <= 7.0, s
            assert 0 <= s.temperature_c < 70, s
            assert s.hardware_error == 0, s
            assert s.torque_enabled is not None
