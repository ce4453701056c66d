"""The embedded default: start_emulated_bus gives a configured DynamixelBus on the emulator."""

from __future__ import annotations

import math

from tiltx_mission.profile import SERVO_ROLES, HardwareProfile
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo.bus import ServoBus
from tiltx_mission.servo.sim import EmulatedBus, start_emulated_bus


async def test_emulated_bus_is_configured_from_the_profile(bus: EmulatedBus, profile: HardwareProfile) -> None:
    assert isinstance(bus, ServoBus)
    emu = bus.emulator
    for role in SERVO_ROLES:
        ax = profile.servos.axis(role)
        s = emu.servo(ax.id)
        assert s.get("operating_mode") == ax.mode.register_value
        assert s.get("return_delay_time") == profile.servos.return_delay_us // 2
        assert s.get("current_limit") == round(ax.current_limit_ma)
        assert s.get("profile_velocity") == ct.rev_min_to_velocity_units(ax.profile_velocity_rev_min)
        assert s.get("profile_acceleration") == ct.rev_min2_to_accel_units(ax.profile_acceleration_rev_min2)
        assert s.get("bus_watchdog") == profile.servos.bus_watchdog_ms // 20
        assert s.get("status_return_level") == 2
    states = await bus.read_states()
    assert sorted(states) == sorted(profile.servos.ids)


async def test_goals_move_the_emulated_servos(bus: EmulatedBus, profile: HardwareProfile, poll_states) -> None:
    await bus.set_torque(True)
    goals = {i: 0.5 * k for k, i in enumerate(profile.servos.ids, start=1)}
    await bus.write_goals(goals)
    states = await poll_states(
        bus, lambda st: all(abs(st[i].position_rad - g) < 2 * ct.RAD_PER_TICK for i, g in goals.items())
    )
    for i, g in goals.items():
        assert math.isclose(states[i].position_rad, g, abs_tol=2 * ct.RAD_PER_TICK)
        assert not states[i].alert


async def test_start_stop_without_context_manager(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=True, faults=["load:1:0.3"])
    await b.start()
    try:
        assert b.emulator.servo(1).load_a == 0.3
        assert len(await b.scan(profile.servos.ids)) == 5
    finally:
        await b.stop()
    assert not b.is_open


async def test_the_interface_default_write_and_read() -> None:
    # a backend that only implements the abstract methods gets write_and_read for free
    from tiltx_mission.servo.bus import ServoInfo, ServoReading

    calls: list[str] = []

    class Minimal(ServoBus):
        async def open(self) -> None: ...
        async def close(self) -> None: ...
        async def scan(self, ids=None) -> list[ServoInfo]:  # type: ignore[no-untyped-def]
            return []

        async def configure(self) -> None: ...
        async def set_torque(self, enabled, ids=None) -> None: ...  # type: ignore[no-untyped-def]
        async def write_goals(self, goals_rad) -> None:  # type: ignore[no-untyped-def]
            calls.append("write")

        async def read_states(self) -> dict[int, ServoReading]:
            calls.append("read")
            return {}

        async def reboot(self, id: int, restore_multiturn: bool = True) -> None: ...

    assert await Minimal().write_and_read({1: 0.0}) == {}
    assert calls == ["write", "read"]
    # ... and start_stream: cycles at their times, ended by stop_after or a set stop event
    import threading
    import time

    calls.clear()
    t0 = time.monotonic()
    out = await Minimal().start_stream([{1: 0.0}] * 3, [t0, t0 + 0.02, t0 + 0.04], threading.Event())
    assert len(out) == 3 and calls == ["write", "read"] * 3 and time.monotonic() - t0 >= 0.04
    out = await Minimal().start_stream([{1: 0.0}] * 3, [t0] * 3, threading.Event(), lambda k, r: k == 0)
    assert len(out) == 1
    late = await Minimal().start_stream([{1: 0.0}] * 3, [t0 - 1.0] * 3, threading.Event(), late_s=0.01)
    assert len(late) == 1  # the first runs; the others' time is long gone
    stop = threading.Event()
    stop.set()
    assert await Minimal().start_stream([{1: 0.0}] * 3, [t0] * 3, stop) == []
