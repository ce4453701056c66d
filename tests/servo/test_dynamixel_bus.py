"""DynamixelBus (the real backend) against the emulator: configure, sync write/read, signed
values, the alert bit, each injected fault and the driver's answer."""

from __future__ import annotations

import asyncio
import math
import threading

import pytest

from tiltx_mission.profile import HardwareProfile
from tiltx_mission.servo import control_table as ct
from tiltx_mission.servo.bus import BusCorrupt, BusError, ServoHardwareError, ServoMissing
from tiltx_mission.servo.dynamixel import DynamixelBus
from tiltx_mission.servo.emulator import Emulator
from tiltx_mission.servo.sim import EmulatedBus, start_emulated_bus

TURN = 2 * math.pi


async def test_configure_rejects_a_wrong_model(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=False, configure=False)
    async with b:
        b.emulator.servo(4).set("model_number", 1060)
        with pytest.raises(BusError, match=r"servo 4 \(tilt\) is model 1060, the profile expects 1200"):
            await b.configure()


async def test_configure_names_a_missing_servo(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=False, configure=False)
    async with b:
        b.emulator.inject(3, "unplug")
        with pytest.raises(ServoMissing, match=r"servo 3 \(tendon3\) not answering") as info:
            await b.configure()
        assert info.value.ids == (3,)


async def test_configure_pings_a_silent_servo_again_before_calling_it_missing(profile: HardwareProfile) -> None:
    """A ping reply late or lost once (the emulator's thread held up on a loaded machine: a
    campaign run ended in "servo 4 (tilt) not answering" at setup) is not a missing servo: the
    servo is pinged again, and configure goes on."""
    b = start_emulated_bus(profile, wire_model=False, configure=False)
    async with b:
        b.emulator.inject(4, "noreply")
        real = b.transport.ping
        pinged: list[int] = []

        def ping(dxl_id: int, timeout_ms: float | None = None):  # type: ignore[no-untyped-def]
            pinged.append(dxl_id)
            if dxl_id == 4 and pinged.count(4) == 1:
                out = real(dxl_id, timeout_ms)  # silent: its reply is lost
                b.emulator.inject(4, "clear")
                return out
            return real(dxl_id, timeout_ms)

        b.transport.ping = ping  # type: ignore[method-assign]
        await b.configure()
        assert pinged.count(4) == 2 and all(pinged.count(i) == 1 for i in (1, 2, 3, 5))


async def test_configure_spares_eeprom_when_already_set(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=False)
    async with b:
        emu = b.emulator
        before = emu.stats["packets"]
        await b.configure()
        writes = emu.stats["packets"] - before
        # the second run reads EEPROM items and writes only RAM ones
        assert writes < 5 * 16


async def test_sync_write_read_and_signed_values(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    await bus.set_torque(True)
    bus.emulator.set_load(2, -0.25)
    goals = {1: -2.5 * TURN, 2: 0.75, 3: 3.2 * TURN, 4: -0.3, 5: 1.5 * TURN}
    await bus.write_goals(goals)
    seen_negative_velocity = False
    states = await bus.read_states()

    def arrived(st):  # type: ignore[no-untyped-def]
        nonlocal seen_negative_velocity
        seen_negative_velocity |= st[1].velocity_rad_s < 0
        return all(abs(st[i].position_rad - g) < 2 * ct.RAD_PER_TICK for i, g in goals.items())

    states = await poll_states(bus, arrived)
    assert seen_negative_velocity  # servo 1 ran backwards: signed velocity
    assert states[1].position_rad < -2 * TURN  # signed, multi-turn
    assert states[2].current_a == pytest.approx(-0.25, abs=0.002)  # signed current
    assert states[3].voltage_v == pytest.approx(5.0, abs=0.1)
    assert states[3].temperature_c >= 25.0
    assert all(not s.alert and s.hardware_error == 0 for s in states.values())


async def test_fast_sync_read_gives_the_same_states(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=False, read_mode="fast")
    async with b:
        for i in profile.servos.ids:
            b.emulator.servo(i).pos = -1000.0 * i
            b.emulator.servo(i).sync_output()
        states = await b.read_states()
        assert [round(states[i].position_rad / ct.RAD_PER_TICK) for i in profile.servos.ids] == [
            -1000 * i for i in profile.servos.ids
        ]
        b.emulator.inject(5, "overload")
        states = await b.read_states()
        assert states[5].alert and states[5].hardware_error == ct.HW_OVERLOAD


async def test_goal_outside_the_servo_range_is_refused(bus: EmulatedBus) -> None:
    with pytest.raises(ValueError, match="outside the servo's"):
        await bus.write_goals({1: 300 * TURN})


async def test_overload_is_visible_and_torque_refused_until_reboot(bus: EmulatedBus) -> None:
    await bus.set_torque(True)
    bus.emulator.inject(1, "overload")
    states = await bus.read_states()
    assert states[1].alert and states[1].hardware_error == ct.HW_OVERLOAD
    assert not states[2].alert
    assert not bus.emulator.servo(1).torque
    with pytest.raises(ServoHardwareError, match=r"servo 1 \(tendon1\) refuses torque: hardware error overload") as e:
        await bus.set_torque(True, [1])
    assert e.value.id == 1 and e.value.bits == ct.HW_OVERLOAD
    await bus.reboot(1)
    states = await bus.read_states()
    assert not states[1].alert and states[1].hardware_error == 0
    await bus.set_torque(True, [1])


@pytest.mark.parametrize("turns", [3.7, -5.2, 0.4])
async def test_reboot_restores_the_multiturn_position(bus: EmulatedBus, poll_states, turns: float) -> None:  # type: ignore[no-untyped-def]
    await bus.set_torque(True)
    goal = turns * TURN
    await bus.write_goals({1: goal})
    before = (await poll_states(bus, lambda st: abs(st[1].position_rad - goal) < 0.01))[1].position_rad
    bus.emulator.inject(1, "overload")
    await bus.reboot(1)
    assert bus.emulator.servo(1).get("present_position") == round(before / ct.RAD_PER_TICK) % 4096  # folded
    after = (await bus.read_states())[1].position_rad
    assert after == pytest.approx(before, abs=1e-9)  # continuous for the caller
    # and goals keep their meaning: move on by a quarter turn
    await bus.set_torque(True, [1])
    await bus.write_goals({1: goal + TURN / 4})
    # settled at the new goal (within 0.01 rad it may still be creeping in: a CI run under load
    # read it 6 ticks short)
    st = await poll_states(bus, lambda st: abs(st[1].position_rad - (goal + TURN / 4)) <= ct.RAD_PER_TICK)
    assert st[1].position_rad == pytest.approx(goal + TURN / 4, abs=2 * ct.RAD_PER_TICK)


async def test_reboot_without_restore_reports_the_folded_position(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    await bus.set_torque(True)
    await bus.write_goals({5: 2.25 * TURN})
    # settled at the goal (within 0.01 rad it may still be creeping in when the reboot comes)
    await poll_states(bus, lambda st: abs(st[5].position_rad - 2.25 * TURN) <= ct.RAD_PER_TICK)
    await bus.reboot(5, restore_multiturn=False)
    assert (await bus.read_states())[5].position_rad == pytest.approx(0.25 * TURN, abs=2 * ct.RAD_PER_TICK)


async def test_reboot_reapplies_ram_settings(bus: EmulatedBus, profile: HardwareProfile) -> None:
    bus.emulator.inject(4, "overheat")
    bus.emulator.inject(4, "clear")  # cooled down; register 70 still needs the reboot
    await bus.reboot(4)
    s = bus.emulator.servo(4)
    assert s.hw_error == 0
    assert s.get("profile_velocity") == ct.rev_min_to_velocity_units(profile.servos.tilt.profile_velocity_rev_min)
    assert s.get("bus_watchdog") == profile.servos.bus_watchdog_ms // 20
    assert s.get("goal_current") == round(profile.servos.tilt.current_limit_ma)


async def test_unplugged_servo_is_named_and_comes_back(bus: EmulatedBus) -> None:
    bus.emulator.inject(2, "unplug")
    with pytest.raises(ServoMissing, match=r"servo 2 \(tendon2\) not answering") as info:
        await bus.read_states()
    assert info.value.ids == (2,)
    bus.emulator.inject(2, "replug")
    states = await bus.read_states()
    assert set(states) == {1, 2, 3, 4, 5}


async def test_no_reply_servo_is_missing(bus: EmulatedBus) -> None:
    bus.emulator.inject(4, "noreply")
    with pytest.raises(ServoMissing) as info:
        await bus.read_states()
    assert info.value.ids == (4,)


async def test_corrupt_packets_are_retried(bus: EmulatedBus) -> None:
    bus.emulator.inject(3, "corrupt", 0.2)
    for _ in range(30):
        states = await bus.read_states()
        assert set(states) == {1, 2, 3, 4, 5}
    assert bus.emulator.stats["corrupted"] > 0
    assert bus.stats["retries"] >= 1


async def test_always_corrupt_raises_bus_corrupt(bus: EmulatedBus) -> None:
    bus.emulator.inject(3, "corrupt", 1.0)
    with pytest.raises(BusCorrupt, match="servo 3"):
        await bus.read_states()
    assert bus.stats["retries"] == bus.retries


async def test_low_voltage_sets_bit_0(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    bus.emulator.inject(None, "low_voltage")
    st = await poll_states(bus, lambda st: all(s.alert for s in st.values()))
    assert all(s.hardware_error & ct.HW_INPUT_VOLTAGE and s.voltage_v < 3.5 for s in st.values())


async def test_overheat_sets_bit_2(bus: EmulatedBus) -> None:
    bus.emulator.inject(4, "overheat")
    st = (await bus.read_states())[4]
    assert st.alert and st.hardware_error & ct.HW_OVERHEATING and st.temperature_c > 70


async def test_stall_ends_in_overload(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    await bus.set_torque(True)
    bus.emulator.inject(5, "stall")
    await bus.write_goals({5: 2 * TURN})
    st = await poll_states(bus, lambda st: st[5].alert)
    assert st[5].hardware_error & ct.HW_OVERLOAD
    assert st[5].position_rad == pytest.approx(0.0)


async def test_watchdog_trip_is_cleared_before_the_next_goal(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    await bus.set_torque(True)
    emu = bus.emulator
    assert emu.wait_for(lambda: emu.servo(1).watchdog_tripped, 10.0)  # the host is silent: it trips
    await bus.write_goals({1: 1.0})
    assert bus.stats["watchdog_rearm"] >= 1
    assert emu.servo(1).get("bus_watchdog") == 5
    # the servo moves to the goal and stops there (not merely passes near it)
    st = await poll_states(bus, lambda st: abs(st[1].position_rad - 1.0) < 0.01 and not st[1].moving)
    assert st[1].position_rad == pytest.approx(1.0, abs=2 * ct.RAD_PER_TICK)


async def test_a_trip_rearmed_at_a_write_is_reported_by_the_next_read(bus: EmulatedBus) -> None:
    """The line was quiet past the watchdog; the goal write re-arms the tripped servos before it
    writes (no read saw the trip). The next read still reports them as tripped — they stood still
    meanwhile, and a controller judging their tracking must know it — and the one after does not."""
    await bus.set_torque(True)
    emu = bus.emulator
    assert emu.wait_for(lambda: all(emu.servo(i).watchdog_tripped for i in bus.ids), 10.0)
    await bus.write_goals({i: 0.0 for i in bus.ids})
    assert bus.stats["watchdog_rearm"] == len(bus.ids) and not any(emu.servo(i).watchdog_tripped for i in bus.ids)
    first = await bus.read_states()
    assert all(r.watchdog_tripped for r in first.values())
    second = await bus.read_states()
    assert not any(r.watchdog_tripped for r in second.values())
    assert bus.stats["watchdog_rearm"] == len(bus.ids)  # the report did not re-arm them again


async def test_a_trip_the_host_did_not_time_is_seen_in_the_state_and_rearmed(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    # The host kept talking, but the servo tripped anyway (on hardware: a write held up in the
    # USB adapter). The state read shows it; the next goal write re-arms it first.
    await bus.set_torque(True)
    st = await bus.read_states()
    assert not any(r.watchdog_tripped for r in st.values())
    emu = bus.emulator
    with emu._changed:
        emu.servo(3).trip_watchdog()
    st = await bus.read_states()
    assert st[3].watchdog_tripped and not st[1].watchdog_tripped
    await bus.write_goals({i: (0.5 if i == 3 else 0.0) for i in bus.ids})
    assert bus.stats["watchdog_rearm"] == 1 and not emu.servo(3).watchdog_tripped
    st = await poll_states(bus, lambda st: abs(st[3].position_rad - 0.5) < 0.01)
    assert not st[3].watchdog_tripped


async def test_scan_finds_the_servos_quickly(bus: EmulatedBus) -> None:
    found = await bus.scan(range(0, 12))
    assert [(f.id, f.model_number, f.firmware) for f in found] == [(i, 1200, 46) for i in (1, 2, 3, 4, 5)]


async def test_one_owner_thread_and_the_loop_keeps_running(bus: EmulatedBus) -> None:
    threads: set[str] = set()
    port = bus.port_handler
    original = port.readPort

    def spy(length: int) -> bytes:
        threads.add(threading.current_thread().name)
        return original(length)

    port.readPort = spy  # type: ignore[method-assign]
    bus.emulator.inject(2, "unplug")  # reads now wait for timeouts
    ticks = 0
    stop = asyncio.Event()

    async def ticker() -> None:
        nonlocal ticks
        while not stop.is_set():
            ticks += 1
            await asyncio.sleep(0.001)

    task = asyncio.create_task(ticker())
    with pytest.raises(ServoMissing):
        await bus.read_states()
    stop.set()
    await task
    assert threads == {f"dxl-bus:{bus.port_name}"}
    assert threading.current_thread().name not in threads
    assert ticks >= 5  # the event loop ran while the bus waited


async def test_waits_in_select_not_a_spin(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=True, latency_ms=1.0)
    async with b:
        for _ in range(20):
            await b.read_states()
        assert b.port_handler.waits >= 20  # each reply came while the owner slept in select()
        assert b.port_handler.low_latency is False  # a pty refuses the FTDI low-latency flag


async def test_plain_dynamixel_bus_on_an_emulator_port(profile: HardwareProfile) -> None:
    emu = Emulator(profile.servos.ids, wire_model=False).start()
    try:
        b = DynamixelBus(emu.port, profile.servos, latency_timer_ms=16)
        async with b:
            await b.configure()
            assert len(await b.read_states()) == 5
            assert await b.read_item(1, "operating_mode") == ct.MODE_EXTENDED_POSITION
    finally:
        emu.stop()


async def test_write_and_read_is_one_cycle(bus: EmulatedBus) -> None:
    await bus.set_torque(True)
    before = bus.emulator.stats["packets"]
    states = await bus.write_and_read({i: 0.1 for i in bus.ids})
    assert set(states) == set(bus.ids)
    assert bus.emulator.stats["packets"] - before == 2  # one sync write, one sync read
    assert all(bus.emulator.servo(i).get("goal_position") == round(0.1 / ct.RAD_PER_TICK) for i in bus.ids)


async def _until(cond) -> None:  # type: ignore[no-untyped-def]
    while not cond():
        await asyncio.sleep(0.001)


# serial: a stop within 25 ms of wall time, cycles 20 ms apart: it runs alone (tests/run_suite.sh).
@pytest.mark.serial
async def test_a_stream_paces_its_cycles_and_stops_when_told(bus: EmulatedBus) -> None:
    # start_stream: one owner-thread job; cycle k is written not before its time; a stop.set()
    # from the loop ends it before the next cycle; stop_after ends it after the cycle it names
    import time

    await bus.set_torque(True)
    stats = bus.emulator.stats
    writes, reads = stats["sync_writes"], stats["group_reads"]
    t0 = time.monotonic() + 0.02
    due = [t0 + 0.02 * k for k in range(5)]
    cycles = [{i: 0.01 * k for i in bus.ids} for k in range(5)]
    stop = threading.Event()
    out = await bus.start_stream(cycles, due, stop)
    # a goal write and a state read each (a loaded machine may add a bus-watchdog check of
    # register 98 before the first write, which is neither)
    assert len(out) == 5 and (stats["sync_writes"] - writes, stats["group_reads"] - reads) == (5, 5)
    for (written, readings), t in zip(out, due, strict=True):
        assert written is not None and written >= t and set(readings) == set(bus.ids)
    assert [w for w, _ in out] == sorted(w for w, _ in out)
    assert bus.emulator.servo(1).get("goal_position") == round(0.04 / ct.RAD_PER_TICK)

    t0, reads = time.monotonic(), stats["group_reads"]
    fut = bus.start_stream(cycles, [t0 + 0.05 * k for k in range(5)], stop)
    # after the second cycle (its state read answered), during the wait for the third
    await asyncio.wait_for(_until(lambda: stats["group_reads"] - reads >= 2), 10.0)
    stop.set()
    out = await fut
    assert len(out) == 2 and time.monotonic() - t0 < 0.1  # ended at once, not at the third's time

    stop.clear()
    out = await bus.start_stream(cycles, [0.0] * 5, stop, stop_after=lambda k, readings: k == 1)
    assert len(out) == 2
    # cycles whose time is long gone (the thread was held up) end it: no burst of stale goals
    now = time.monotonic()
    out = await bus.start_stream(cycles, [now - 0.5 + 0.01 * k for k in range(5)], stop, late_s=0.005)
    assert len(out) == 1


async def test_a_reply_that_comes_in_after_the_next_cycles_time_ends_the_stream(bus: EmulatedBus, monkeypatch) -> None:
    # the lateness of a cycle is judged when its goals would go out, after the reply of the cycle
    # before came in: a reply held up past the next cycle's time (a loaded machine, a slow
    # servo) must not be followed by that cycle's stale goals, back to back with the last ones
    import time

    await bus.set_torque(True)
    real = bus.reader.take
    held = {"n": 0}

    def slow_take(fast, t_request):  # type: ignore[no-untyped-def]
        held["n"] += 1
        if held["n"] == 1:
            time.sleep(0.2)  # wall clock on purpose: the held-up reply under test
        return real(fast, t_request)

    monkeypatch.setattr(bus.reader, "take", slow_take)
    sent = bus.emulator.stats["sync_writes"]
    t0 = time.monotonic() + 0.01
    cycles = [{i: 0.01 * k for i in bus.ids} for k in range(4)]
    out = await bus.start_stream(cycles, [t0 + 0.05 * k for k in range(4)], threading.Event(), late_s=0.025)
    assert len(out) == 1 and bus.emulator.stats["sync_writes"] - sent == 1


# serial: the emulator thread's reply must come within a 30 ms cycle of wall time (a busy
# neighbour made the bus wait for it): it runs alone (tests/run_suite.sh).
@pytest.mark.serial
async def test_a_stream_takes_each_reply_at_the_next_cycle_without_waiting(bus: EmulatedBus) -> None:
    # Pipelined: a cycle's state read is requested after its goal write and its reply taken at
    # the start of the next cycle (it came in meanwhile), so the bus thread does not block on
    # replies — only on the last one. Each reading is stamped with its request time.
    import time

    await bus.set_torque(True)
    port = bus.port_handler
    n = 12
    t0 = time.monotonic() + 0.02
    due = [t0 + 0.03 * k for k in range(n)]
    cycles = [{i: 0.01 * k for i in bus.ids} for k in range(n)]
    waits = port.waits
    out = await bus.start_stream(cycles, due, threading.Event())
    assert len(out) == n
    # the old way blocked once (fast read) or twice (sync read) per cycle: 12 or 24 waits; a reply
    # the in-process emulator was slow to give on a loaded machine may add one
    assert port.waits - waits <= 4
    written = [w for w, _ in out]
    for k, (w, readings) in enumerate(out):
        assert isinstance(readings, dict) and set(readings) == set(bus.ids)
        t_s = {r.t_s for r in readings.values()}
        assert len(t_s) == 1  # one request for all five
        assert w is not None and w <= min(t_s)
        if k + 1 < n:
            assert max(t_s) < written[k + 1]  # requested before the next cycle's goals
    # the readings follow the goals: by the last cycles the servos are near their goals
    assert abs(out[-1][1][1].position_rad - 0.01 * (n - 1)) < 0.02


async def test_a_stream_reads_a_bad_pipelined_reply_again(bus: EmulatedBus, monkeypatch: pytest.MonkeyPatch) -> None:
    await bus.set_torque(True)
    real = bus.transport.group_read_reply
    calls = {"n": 0}

    def flaky(*a, **kw):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] == 3:  # the reply of the third cycle, taken at the fourth
            raise BusCorrupt("garbled on the line")
        return real(*a, **kw)

    monkeypatch.setattr(bus.transport, "group_read_reply", flaky)
    reads, retries = bus.emulator.stats["group_reads"], bus.stats["retries"]
    cycles = [{i: 0.01 * k for i in bus.ids} for k in range(6)]
    out = await bus.start_stream(cycles, [0.0] * 6, threading.Event())
    assert len(out) == 6 and all(isinstance(r, dict) and set(r) == set(bus.ids) for _, r in out)
    assert bus.stats["retries"] == retries + 1
    assert bus.emulator.stats["group_reads"] - reads == 7  # six requests and the synchronous retry


async def test_torque_on_holds_where_the_shaft_is(bus: EmulatedBus) -> None:
    s = bus.emulator.servo(3)
    with bus.emulator._lock:
        s.set("goal_position", 9000)  # a stale goal from before
        s.pos = 1234.0
        s.sync_output()
    await bus.set_torque(True, [3])
    assert s.get("goal_position") == 1234 and s.torque


async def test_configure_keeps_torque_when_eeprom_matches(bus: EmulatedBus) -> None:
    await bus.set_torque(True)
    await bus.configure()
    assert all(bus.emulator.servo(i).torque for i in bus.ids)


async def test_clear_watchdog_rearms_only_tripped_servos(bus: EmulatedBus) -> None:
    await bus.set_torque(True, [2])
    assert bus.emulator.wait_for(lambda: bus.emulator.servo(2).watchdog_tripped, 10.0)
    assert await bus.clear_watchdog() == [2]
    assert not bus.emulator.servo(2).watchdog_tripped


async def test_a_cancelled_call_leaves_the_bus_usable(bus: EmulatedBus) -> None:
    bus.emulator.inject(2, "unplug")  # the read will sit in timeouts
    task = asyncio.create_task(bus.read_states())
    await asyncio.sleep(0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    bus.emulator.inject(2, "replug")
    assert set(await bus.read_states()) == set(bus.ids)


async def test_calls_on_a_closed_bus_fail_clearly(profile: HardwareProfile) -> None:
    b = DynamixelBus("/dev/null-not-a-port", profile.servos)
    with pytest.raises(BusError, match="is not open"):
        await b.read_states()
    with pytest.raises(BusError, match="cannot open servo port /dev/null-not-a-port"):
        await b.open()


async def test_hardware_error_comes_in_the_same_transaction(bus: EmulatedBus) -> None:
    await bus.set_torque(True)
    bus.emulator.inject(4, "overload")
    before = bus.emulator.stats["packets"]
    states = await bus.read_states()
    assert bus.emulator.stats["packets"] - before == 1  # one sync read, no extra read of register 70
    assert states[4].hardware_error == ct.HW_OVERLOAD and states[4].alert
    assert states[4].torque_enabled is False and states[3].torque_enabled is True


async def test_a_power_cycle_behind_our_back_is_noticed_and_the_turns_kept(bus: EmulatedBus, poll_states) -> None:  # type: ignore[no-untyped-def]
    await bus.set_torque(True)
    goal = 2.6 * TURN
    await bus.write_goals({1: goal})
    before = (await poll_states(bus, lambda st: abs(st[1].position_rad - goal) < 2 * ct.RAD_PER_TICK))[1]
    bus.emulator.inject(1, "unplug")
    bus.emulator.inject(1, "replug")  # powered again: RAM defaults, folded position, no indirect map
    assert bus.emulator.servo(1).get("indirect_address_1") == 208
    states = await bus.read_states()
    assert bus.stats["ram_lost"] == 1
    assert states[1].position_rad == pytest.approx(before.position_rad, abs=1e-9)
    assert states[1].torque_enabled is False
    assert bus.emulator.servo(1).get("indirect_address_1") == ct.ADDR_HARDWARE_ERROR
    assert bus.emulator.servo(1).get("bus_watchdog") == 5  # RAM settings back
    states = await bus.read_states()
    assert bus.stats["ram_lost"] == 1  # once


async def test_single_servo_calls_name_a_missing_servo(bus: EmulatedBus) -> None:
    bus.emulator.inject(5, "unplug")
    with pytest.raises(ServoMissing, match=r"servo 5 \(telescope\) not answering .* \(writing torque_enable\)") as e:
        await bus.set_torque(False, [5])
    assert e.value.ids == (5,)
    await bus.set_torque(False, [1, 2, 3, 4])  # the others still answer


# ---- read mode: auto picks the fast sync read only where the servos answer it ----------------


async def test_auto_read_mode_uses_the_fast_read_where_the_servos_answer_it(profile: HardwareProfile) -> None:
    assert profile.servos.read_mode == "auto"
    b = start_emulated_bus(profile, wire_model=False)
    async with b:
        assert b.read_mode == "fast"
        before = b.emulator.stats["packets"]
        states = await b.read_states()
        assert set(states) == set(profile.servos.ids)
        assert b.emulator.stats["packets"] - before == 1  # one request, one reply for all five


async def test_auto_read_mode_falls_back_to_sync_on_firmware_without_the_fast_read(
    profile: HardwareProfile, caplog: pytest.LogCaptureFixture
) -> None:
    b = start_emulated_bus(profile, wire_model=False, configure=False)
    b.emulator.fast_read = False
    async with b:
        with caplog.at_level("INFO", logger="tiltx_mission.servo.dynamixel"):
            await b.configure()
        assert b.read_mode == "sync"
        assert "no usable fast sync read" in caplog.text
        retries = b.stats["retries"]
        for i in profile.servos.ids:
            b.emulator.servo(i).pos = 700.0 * i
            b.emulator.servo(i).sync_output()
        states = await b.read_states()
        assert [round(states[i].position_rad / ct.RAD_PER_TICK) for i in profile.servos.ids] == [
            700 * i for i in profile.servos.ids
        ]
        assert b.stats["retries"] == retries  # the sync read went through first time


async def test_an_explicit_fast_read_mode_is_not_probed_away(profile: HardwareProfile) -> None:
    b = start_emulated_bus(profile, wire_model=False, configure=False, read_mode="fast")
    b.emulator.fast_read = False
    async with b:
        await b.configure()
        assert b.read_mode == "fast"  # the user asked for it: a failing read says so instead
        with pytest.raises(BusError):
            await b.read_states()


async def test_auto_mode_goes_to_sync_when_fast_reads_keep_failing_where_sync_works(
    profile: HardwareProfile, caplog: pytest.LogCaptureFixture
) -> None:
    from tiltx_mission.servo.dynamixel_reads import FAST_FALLBACK_LIMIT

    b = start_emulated_bus(profile, wire_model=False)
    async with b:
        assert b.read_mode == "fast"
        b.emulator.fast_read = False  # e.g. a firmware whose fast replies stop coming
        with caplog.at_level("WARNING", logger="tiltx_mission.servo.dynamixel"):
            for k in range(FAST_FALLBACK_LIMIT):
                assert b.read_mode == "fast", k
                states = await b.read_states()  # each one: the fast read times out, a sync retry works
                assert set(states) == set(profile.servos.ids)
        assert b.read_mode == "sync"
        assert "using sync read from now on" in caplog.text
        retries = b.stats["retries"]
        await b.read_states()
        assert b.stats["retries"] == retries


async def test_a_garbled_segment_of_a_fast_reply_is_caught_by_its_own_crc(profile: HardwareProfile) -> None:
    """Servo 3's segment in the middle of the chain is garbled after it computed its CRC; the
    servos after it compute theirs over the garbled bytes, so the packet's last CRC holds."""
    b = EmulatedBus(profile, wire_model=False, read_mode="fast", retries=0)
    async with b:
        b.emulator.inject(3, "corrupt", 1.0)
        corrupted = b.emulator.stats["corrupted"]
        with pytest.raises(BusCorrupt, match=r"segment of servo 3 \(tendon3\) fails its CRC"):
            b.call_sync(b.reader.read_blocks, list(profile.servos.ids))
        assert b.emulator.stats["corrupted"] == corrupted + 1
        assert b.stats.get("ram_lost", 0) == 0  # not taken for a servo that lost its RAM


# ---- goals at rest: the same goals are not re-sent every cycle -------------------------------


async def test_the_same_goals_at_rest_go_out_only_every_resend_period(profile: HardwareProfile) -> None:
    import time

    from tiltx_mission.servo.dynamixel_writes import GOAL_RESEND_S

    b = start_emulated_bus(profile, wire_model=False)
    async with b:
        await b.set_torque(True)
        emu = b.emulator
        goals = {i: 0.01 * i for i in profile.servos.ids}
        await b.write_and_read(goals)
        writes, t_sent = emu.stats["sync_writes"], time.monotonic()
        seen: list[tuple[float, int]] = []  # (when the cycle started after the write, writes since)
        # the arm at rest: the same goals at 25 Hz for longer than the resend period (and than the
        # 100 ms bus watchdog, which the state reads keep fed)
        while time.monotonic() - t_sent < GOAL_RESEND_S + 0.05:
            t = time.monotonic() - t_sent
            await b.write_and_read(goals)
            seen.append((t, emu.stats["sync_writes"] - writes))
            await asyncio.sleep(0.04)
        early = [k for t, k in seen if t < 0.9 * GOAL_RESEND_S]
        assert len(early) >= 3 and set(early) == {0}, seen  # not re-sent
        assert seen[-1][1] == 1, seen  # re-sent once when the period was over
        assert b.last_goal_write_s is not None and b.last_goal_write_s > t_sent  # the cycle's time
        moved = {**goals, 3: 0.2}
        await b.write_and_read(moved)
        assert emu.stats["sync_writes"] == writes + 2  # a new goal goes out at once
        await b.set_torque(True, [3])  # any other write: the next goals go out whatever they are
        await b.write_and_read(moved)
        assert emu.stats["sync_writes"] == writes + 3
        assert not emu.watchdog_trips


async def test_a_servo_whose_watchdog_tripped_gets_the_unchanged_goal_again(
    profile: HardwareProfile, poll_states
) -> None:  # type: ignore[no-untyped-def]
    b = start_emulated_bus(profile, wire_model=False)
    async with b:
        await b.set_torque(True)
        goals = {i: 0.0 for i in profile.servos.ids}
        await b.write_and_read(goals)
        writes = b.emulator.stats["sync_writes"]
        b.emulator.servo(2).trip_watchdog()
        states = await b.read_states()
        assert states[2].watchdog_tripped
        await b.write_and_read(goals)  # re-armed first, then the same goals written again
        assert b.emulator.stats["sync_writes"] == writes + 1
        states = await b.read_states()
        assert not states[2].watchdog_tripped


async def test_a_late_reply_to_the_indirect_address_write_is_retried(bus: EmulatedBus) -> None:
    """Seen in CI on a loaded machine: one reply to the state map's write came after the packet
    timeout and the whole setup failed. The write is idempotent: it is retried like the others."""
    import dynamixel_sdk as sdk

    from tiltx_mission.servo import control_table as ct

    ph = bus.transport.packet_handler
    real = ph.writeTxRx
    calls: list[int] = []

    def late_once(port, dxl_id, address, length, data):  # type: ignore[no-untyped-def]
        if address == ct.ADDR_INDIRECT_ADDRESS:
            calls.append(dxl_id)
            if len(calls) == 1:
                real(port, dxl_id, address, length, data)  # the servo takes it, its reply is lost
                bus.transport.drain()
                return sdk.COMM_RX_TIMEOUT, 0
        return real(port, dxl_id, address, length, data)

    ph.writeTxRx = late_once
    try:
        retries = bus.stats["retries"]
        await bus.transport.call(bus.configurator.map_state, [2])
    finally:
        ph.writeTxRx = real
    assert calls == [2, 2] and bus.stats["retries"] == retries + 1
    states = await bus.read_states()
    assert set(states) == {1, 2, 3, 4, 5}


async def test_a_ping_skips_a_late_status_packet_of_another_instruction(bus: EmulatedBus) -> None:
    """A REBOOT's status packet (no parameters) still on the line when the next ping is read (a
    reboot whose reply came after its timeout, on a loaded machine): the ping skips it and
    answers with the servo's model. Before, it took that packet for the ping's reply and failed
    with IndexError, which the failsafe logged as "servo recovery failed" in a run."""

    from dynamixel_sdk import protocol2_packet_handler as p2

    def late_reboot_then_ping() -> object:
        port = bus.port_handler
        port.is_using = False
        tx = [0] * 10
        tx[p2.PKT_ID] = 1
        tx[5], tx[6], tx[7] = 3, 0, 0x08  # REBOOT
        assert bus.transport.packet_handler.txPacket(port, tx) == 0
        # the pings go out at once, as _reboot's do: the SDK clears the line before it sends, but
        # the REBOOT's status comes after that (the emulator's thread answers a moment later, as
        # a USB adapter would); the servo is off the bus while it boots
        for _ in range(20):
            info = bus.transport.ping(1, bus.scan_timeout_ms())
            if info is not None:
                return info
        return None

    info = await bus.transport.call(late_reboot_then_ping)
    assert info is not None and info.model_number == 1200  # type: ignore[attr-defined]
