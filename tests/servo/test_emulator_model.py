"""The emulated servo's physics and the wire model, without wall-clock assertions: the model is
stepped by hand, and the wire model's schedule is computed for a packet at a given instant."""

from __future__ import annotations

import itertools
import math

import pytest

from tiltx_mission.errors import UserError
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo import protocol as p
from tiltx_mission.servo import timing
from tiltx_mission.servo.emulator import Emulator, VirtualServo, parse_fault
from tiltx_mission.servo.emulator.model import MAX_SPEED_REV_MIN, OVERLOAD_AFTER_S

DT = 0.002


def _servo(mode: int = ct.MODE_EXTENDED_POSITION, **items: int) -> VirtualServo:
    s = VirtualServo(1)
    s.set("operating_mode", mode)
    for k, v in items.items():
        s.set(k, v)
    s.set("torque_enable", 1)
    return s


def _run(s: VirtualServo, seconds: float) -> list[tuple[float, float]]:
    out = []
    for _ in range(round(seconds / DT)):
        s.step(DT)
        out.append((s.pos, s.vel))
    return out


def test_motion_limited_by_profile_velocity_and_acceleration() -> None:
    pv, pa = 100, 50  # 22.9 rev/min, 10 729 rev/min²
    s = _servo(profile_velocity=pv, profile_acceleration=pa, goal_position=4096 * 3)
    trace = _run(s, 15.0)
    vmax = pv * ct.VELOCITY_UNIT_REV_MIN * 4096 / 60
    amax = pa * ct.ACCEL_UNIT_REV_MIN2 / 3600 * 4096
    vels = [v for _, v in trace]
    assert max(vels) <= vmax + 1e-6
    assert max(vels) > 0.99 * vmax  # it does reach cruise speed
    accels = [abs(b - a) / DT for a, b in itertools.pairwise(vels)]
    arrival = next(k for k, (pos, _) in enumerate(trace) if pos == 4096 * 3)
    assert max(accels[: arrival - 1]) <= amax * 1.0001
    assert accels[arrival - 1] <= 2 * amax  # the last step lands on the goal from a crawl
    assert trace[-1][0] == 4096 * 3  # multi-turn goal reached exactly, no overshoot
    assert max(pos for pos, _ in trace) <= 4096 * 3


def test_no_load_speed_cap() -> None:
    s = _servo(velocity_limit=2047, goal_position=400_000)
    _run(s, 0.2)
    assert s.vel == pytest.approx(MAX_SPEED_REV_MIN * 4096 / 60)


def test_current_rises_with_load_and_acceleration_and_heats() -> None:
    s = _servo(profile_acceleration=100, goal_position=0)
    s.load_a = 0.4
    _run(s, 0.1)
    assert s.current_a == pytest.approx(0.4)
    still = s.current_a
    s.set("goal_position", 20_000)
    s.step(DT)
    assert s.acc > 0 and s.current_a > still  # accelerating costs current
    t0 = s.temp_c
    _run(s, 30.0)
    assert s.temp_c > t0 + 1.0


def test_current_capped_in_current_based_position_mode() -> None:
    s = _servo(ct.MODE_CURRENT_BASED_POSITION, goal_current=200)
    s.load_a = 0.5
    s.step(DT)
    assert s.current_a == pytest.approx(0.2)


def test_stall_climbs_to_overload_and_shuts_down() -> None:
    s = _servo(goal_position=5000, current_limit=500, goal_current=500)
    s.stalled = True
    _run(s, 0.5 / 1.5 + OVERLOAD_AFTER_S + 0.1)
    assert s.pos == 0.0
    assert s.hw_error & ct.HW_OVERLOAD
    assert not s.torque
    assert s.error_byte() & p.ERR_ALERT
    assert s.write(ct.ADDR_TORQUE_ENABLE, b"\x01") == 0 and not s.torque  # ignored until reboot
    s.reboot()
    assert s.hw_error == 0 and s.error_byte() == 0


def test_overheating_when_above_the_temperature_limit() -> None:
    s = _servo(temperature_limit=40)
    s.temp_c = 41.0
    s.step(DT)
    assert s.hw_error & ct.HW_OVERHEATING and not s.torque


def test_reboot_folds_extended_position_and_resets_ram() -> None:
    s = _servo(goal_position=-3 * 4096 - 100, profile_velocity=0)
    _run(s, 3.0)
    assert s.get("present_position") == -3 * 4096 - 100
    s.reboot()
    assert s.get("present_position") == (-3 * 4096 - 100) % 4096
    assert s.get("torque_enable") == 0 and s.get("operating_mode") == ct.MODE_EXTENDED_POSITION


def test_homing_offset_shifts_present_and_goal() -> None:
    s = VirtualServo(1)
    s.set("operating_mode", ct.MODE_EXTENDED_POSITION)
    s.set("homing_offset", 1000)
    s.set("goal_position", 1000)
    s.set("torque_enable", 1)
    s.step(DT)
    assert s.pos == 0.0 and s.get("present_position") == 1000


def test_watchdog_trip_refuses_goals_until_cleared() -> None:
    s = _servo(goal_position=0)
    s.trip_watchdog()
    assert s.get("bus_watchdog") == -1 and s.torque
    goal = (100).to_bytes(4, "little")
    assert s.write(ct.ADDR_GOAL_POSITION, goal) == p.ERR_DATA_RANGE
    assert s.write(ct.ADDR_BUS_WATCHDOG, b"\x00") == 0
    assert s.write(ct.ADDR_GOAL_POSITION, goal) == 0


def test_watchdog_trips_when_the_host_is_silent() -> None:
    emu = Emulator((1,), wire_model=False).start()
    try:
        s = emu.servo(1)
        with emu._lock:
            s.set("bus_watchdog", 2)  # 40 ms
            s.set("torque_enable", 1)
        assert emu.wait_for(lambda: s.watchdog_tripped, 10.0)
        assert emu.watchdog_trips[1] == 1 and s.torque
    finally:
        emu.stop()


def _modelled_delivery(emu: Emulator, raw: bytes, now: float) -> list[float]:
    emu._receive(raw, now)
    return [t for t, _ in emu._outbox]


@pytest.mark.parametrize(("latency_ms", "rdt_us"), [(0.0, 0), (1.0, 0), (1.0, 500), (16.0, 500)])
def test_wire_model_delay_matches_the_formula(latency_ms: float, rdt_us: int) -> None:
    emu = Emulator((1, 2, 3, 4, 5), wire_model=True, latency_ms=latency_ms, strict_baud=False, return_delay_us=rdt_us)
    emu._t_epoch = 0.0
    tb = 10 / 1_000_000
    # a READ of 4 bytes at t = 0 (on a latency tick): 14-byte instruction, 15-byte status
    req = p.build_packet(1, p.INST_READ, b"\x84\x00\x04\x00")
    (t,) = _modelled_delivery(emu, req, 0.0)
    expected = timing.round_up_to_latency(len(req) * tb + rdt_us * 1e-6 + 15 * tb, latency_ms / 1000)
    assert t == pytest.approx(expected)
    assert t == pytest.approx(emu.reply_delay_s(len(req), [15], rdt_us * 1e-6))
    # the notes' cycle: sync write of 5 goals + sync read of 5 positions
    emu._outbox.clear()
    emu._wire_free = 0.0
    start = 1.024  # on a tick of every latency grid used here
    sw = p.build_packet(
        0xFE, p.INST_SYNC_WRITE, b"\x74\x00\x04\x00" + b"".join(bytes([i, 0, 0, 0, 0]) for i in range(1, 6))
    )
    sr = p.build_packet(0xFE, p.INST_SYNC_READ, b"\x84\x00\x04\x00" + bytes(range(1, 6)))
    assert len(sw) + len(sr) == 39 + 19
    emu._receive(sw + sr, start)
    last = max(t for t, _ in emu._outbox)
    cycle = timing.CycleTiming(1_000_000, rdt_us * 1e-6, latency_ms / 1000)
    assert cycle.wire_bytes == 133
    assert last - start == pytest.approx(cycle.period_s)


def test_bus_limit_formula_reproduces_the_notes_table() -> None:
    assert round(timing.bus_limit_hz(57_600, 500e-6, 0)) == 39
    assert round(timing.bus_limit_hz(57_600, 0, 0)) == 43
    assert round(timing.bus_limit_hz(1_000_000, 500e-6, 0)) == 261
    assert round(timing.bus_limit_hz(1_000_000, 0, 0)) == 752
    assert round(timing.bus_limit_hz(4_000_000, 500e-6, 0)) == 353
    assert round(timing.bus_limit_hz(4_000_000, 0, 0)) == 3008
    assert timing.bus_limit_hz(1_000_000, 0, 0.016) == pytest.approx(62.5)
    assert timing.bus_limit_hz(1_000_000, 500e-6, 0.001) == pytest.approx(250)
    assert timing.bus_limit_hz(1_000_000, 0, 0.001) == pytest.approx(500)
    # reading more per servo adds bytes: the 25-byte state block
    assert timing.CycleTiming(1_000_000, 0, 0, read_bytes_per_servo=25).wire_bytes == 39 + 19 + 5 * 36
    assert math.isclose(timing.CycleTiming(1_000_000, 0, 0.001, read_bytes_per_servo=25).period_s, 0.003)


@pytest.mark.parametrize(
    ("spec", "kind", "id", "value"),
    [
        ("unplug:2", "unplug", 2, None),
        ("corrupt:3:0.2", "corrupt", 3, 0.2),
        ("corrupt:0.5", "corrupt", None, 0.5),
        ("overload:1", "overload", 1, None),
        ("overheat:4", "overheat", 4, None),
        ("low_voltage", "low_voltage", None, None),
        ("low-voltage:2", "low_voltage", 2, None),
        ("stall:5", "stall", 5, None),
        ("load:1:0.4", "load", 1, 0.4),
    ],
)
def test_fault_spec_parser(spec: str, kind: str, id: int | None, value: float | None) -> None:
    f = parse_fault(spec)
    assert (f.kind, f.id, f.value) == (kind, id, value)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("melt:1", "unknown kind"),
        ("unplug", "needs a servo id"),
        ("corrupt", "needs a rate"),
        ("corrupt:3:1.5", "within 0..1"),
        ("stall:x", "expected an integer"),
        ("overload:300", "outside 0..252"),
    ],
)
def test_fault_spec_errors(spec: str, message: str) -> None:
    with pytest.raises(UserError, match=message):
        parse_fault(spec)


def test_motion_follows_the_emulator_clock_not_the_wall_clock() -> None:
    from tiltx_mission.clock import FakeClock

    clock = FakeClock()
    emu = Emulator((1,), wire_model=False, clock=clock).start()
    try:
        s = emu.servo(1)
        ref = VirtualServo(1)
        for servo in (s, ref):
            with emu._lock:
                servo.set("operating_mode", ct.MODE_EXTENDED_POSITION)
                servo.set("profile_velocity", 200)
                servo.set("profile_acceleration", 20)
                servo.set("goal_position", 40_000)
                servo.set("torque_enable", 1)
        assert not emu.wait_for(lambda: s.pos != 0.0, 0.05)  # wall time passes, simulated time does not
        with emu._lock:
            clock.advance(0.5)
        assert emu.wait_for(lambda: s.pos != 0.0, 10.0)
        ref.step(0.5)
        assert s.pos == pytest.approx(ref.pos)
        assert 0 < s.pos < 40_000
    finally:
        emu.stop()
