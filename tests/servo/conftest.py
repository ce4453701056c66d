"""Fixtures for the servo layer: the real dynamixel-sdk (and our DynamixelBus) against the
emulator on a pty. The wire model is off unless a test is about it (speed); time scale 10 makes
servo motion fast without sleeping."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator

import dynamixel_sdk as sdk
import pytest

from tiltx_mission.profile import HardwareProfile, default_profile
from tiltx_mission.servo.emulator import Emulator
from tiltx_mission.servo.sim import EmulatedBus, start_emulated_bus


@pytest.fixture
def profile() -> HardwareProfile:
    return default_profile()


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    emu = Emulator((1, 2, 3, 4, 5), baud=1_000_000, wire_model=False, time_scale=10.0)
    emu.start()
    try:
        yield emu
    finally:
        emu.stop()


class Sdk:
    """The stock SDK objects on the emulator's port."""

    def __init__(self, port: str, baud: int = 1_000_000) -> None:
        self.port = sdk.PortHandler(port)
        assert self.port.openPort()
        assert self.port.setBaudRate(baud)
        self.ph = sdk.PacketHandler(2.0)

    def close(self) -> None:
        self.port.closePort()


@pytest.fixture
def dxl(emulator: Emulator) -> Iterator[Sdk]:
    s = Sdk(emulator.port)
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
async def bus(profile: HardwareProfile) -> AsyncIterator[EmulatedBus]:
    b = start_emulated_bus(profile, time_scale=10.0, wire_model=False)
    async with b:
        yield b


async def _poll_states(bus: EmulatedBus, predicate, timeout_s: float = 20.0):  # type: ignore[no-untyped-def]
    """Read states until ``predicate(states)`` holds (keeps the bus watchdog fed); return them."""
    import asyncio
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        states = await bus.read_states()
        if predicate(states):
            return states
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not reached in {timeout_s} s; last states: {states}")
        await asyncio.sleep(0.005)


@pytest.fixture
def poll_states():  # type: ignore[no-untyped-def]
    """``await poll_states(bus, predicate, timeout_s)``: read states until the predicate holds."""
    return _poll_states
