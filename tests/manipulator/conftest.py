"""Fixtures: a ManipulatorController on a servo bus, running in scaled time.

TEMPORARY fallback: until the servo layer (DynamixelBus + emulator) and ArmModel land, the rig
uses an in-memory bus (membus.py) and a model shim (shim_model.py)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tiltx_mission.clock import ScaledClock
from tiltx_mission.manipulator import GoalRecorder, ManipulatorController
from tiltx_mission.profile import HardwareProfile, default_profile

sys.path.insert(0, str(Path(__file__).parent))

TIME_SCALE = 4.0
RATE_HZ = 50.0


@dataclass
class Rig:
    ctl: ManipulatorController
    rec: GoalRecorder
    model: Any
    profile: HardwareProfile
    bus: Any
    emulator: Any


async def make_rig(profile: HardwareProfile | None = None, rate_hz: float = RATE_HZ) -> tuple[Rig, Any]:
    profile = profile or default_profile()
    clock = ScaledClock(TIME_SCALE)
    from membus import MemBus
    from shim_model import ShimModel

    model = ShimModel(profile)
    bus = MemBus(profile.servos.ids, clock)
    ctl = ManipulatorController(bus, model, profile, clock=clock, rate_hz=rate_hz)
    rec = GoalRecorder()
    ctl.add_listener(rec)
    await ctl.configure()
    await ctl.activate()

    async def close() -> None:
        await ctl.close()

    return Rig(ctl, rec, model, profile, bus, bus), close


@pytest.fixture
async def rig():
    r, close = await make_rig()
    try:
        yield r
    finally:
        await close()
