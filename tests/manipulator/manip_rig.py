"""Fixtures: a ManipulatorController on the REAL DynamixelBus (dynamixel-sdk) talking to the
Protocol 2.0 emulator over a pty (``start_emulated_bus``), in scaled time.

The wire model is off (replies at once) so the tests stay fast on a shared machine; the
benchmark (benchmarks/bench_controller.py) runs with it on. ``rate_hz`` is wall-clock ticks per
second; each tick covers ``ctl.period_s`` = TIME_SCALE / RATE_HZ = 20 ms of the scaled mission
clock, the same motion per tick as 50 Hz on hardware."""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest

from tiltx_mission.clock import ScaledClock
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.manipulator import GoalRecorder, ManipulatorController
from tiltx_mission.profile import SERVO_ROLES, HardwareProfile, default_profile
from tiltx_mission.servo.emulator.server import Emulator
from tiltx_mission.servo.sim import EmulatedBus, start_emulated_bus

TIME_SCALE = 4.0
RATE_HZ = 200.0


def streaming_profile(base: HardwareProfile | None = None) -> HardwareProfile:
    """The default profile with the servos' Profile Acceleration at 0 ("unlimited"): the host's
    trajectory shapes the motion. With the shipped 1500–2000 rev/min² the servos lag a streamed
    goal by v²/2A and the controller has to slow every move to keep the tracking error in bounds
    (see ManipulatorController.motor_speed_cap_rad_s)."""
    base = base or default_profile()
    servos = base.servos.model_copy(
        update={r: base.servos.axis(r).model_copy(update={"profile_acceleration_rev_min2": 0.0}) for r in SERVO_ROLES}
    )
    return base.model_copy(update={"servos": servos})


@dataclass
class Rig:
    ctl: ManipulatorController
    rec: GoalRecorder
    model: ArmModel
    profile: HardwareProfile
    bus: EmulatedBus
    emulator: Emulator


async def make_rig(
    profile: HardwareProfile | None = None, rate_hz: float = RATE_HZ, time_scale: float = TIME_SCALE
) -> Rig:
    profile = profile or streaming_profile()
    clock = ScaledClock(time_scale)
    model = ArmModel(profile)
    bus = start_emulated_bus(profile, time_scale=time_scale, wire_model=False, configure=False)
    ctl = ManipulatorController(bus, model, profile, clock=clock, rate_hz=rate_hz)
    rec = GoalRecorder()
    ctl.add_listener(rec)
    try:
        await ctl.configure()
        await ctl.activate()
    except BaseException:
        await ctl.close()
        raise
    return Rig(ctl, rec, model, profile, bus, bus.emulator)


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await make_rig()
    try:
        yield r
    finally:
        await r.ctl.close()
