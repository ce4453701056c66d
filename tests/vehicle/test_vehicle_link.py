"""The Vehicle interface through the real MAVSDK core over UDP.

Written against ``rig`` (see conftest): they must not care which vehicle answers — the built-in
simulator or PX4 SITL — so they only use the Vehicle API and the fault injector.
"""

from __future__ import annotations

import asyncio
import math
import re
import sys
from pathlib import Path

import pytest
from vehicle_rig import Rig, free_port
from vehicle_testlib import EventLog, land_and_disarm, take_off, wait_held

from tiltx_mission.errors import UserError
from tiltx_mission.messages import EventLevel, FlightMode
from tiltx_mission.vehicle import NotReady, Vehicle, VehicleCommandDenied, VehicleTimeout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "link"))
from link_helpers import wait_for


async def test_connect_and_ready_state(rig: Rig) -> None:
    v = rig.vehicle
    st = await v.wait_ready(min_battery=0.3, timeout_s=20.0)
    assert st.connected and st.home_set and st.health_armable
    assert st.health_global_position_ok and st.health_local_position_ok
    assert st.position_ned_m is not None and math.dist(st.position_ned_m, (0, 0, 0)) < 1.0
    assert st.battery_remaining is not None and 0.3 <= st.battery_remaining <= 1.0
    assert st.gps_fix_type is not None and "FIX" in st.gps_fix_type and st.gps_fix_type != "NO_FIX"
    assert not st.armed and not st.in_air and st.landed_state == "ON_GROUND"
    assert st.heartbeat_age_s is not None and st.heartbeat_age_s < 3.0
    assert v.home is not None
    assert v.system_id is not None and v.system_id >= 1
    if rig.sim is not None:
        assert v.system_id == rig.sim.system_id


async def test_takeoff_goto_hold_land(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    st = await take_off(v, 3.0)
    assert st.armed and st.position_ned_m is not None and abs(st.position_ned_m[2] + 3.0) < 0.5
    # PX4 refuses to disarm in the air, and says why.
    with pytest.raises(VehicleCommandDenied) as ei:
        await v.disarm()
    assert ei.value.result == "COMMAND_DENIED" and ei.value.command == "disarm"
    assert v.state.armed

    target = (4.0, -3.0, -4.0)
    await v.goto_ned(*target, yaw_rad=math.pi / 2)
    tol = max(0.3, rig.hold_accuracy_m)  # PX4 SITL's SIH is a GPS vehicle (docs/sitl.md)
    hm = await wait_held(v, target, tolerance_m=tol, duration_s=2.0)
    assert hm.distance_m is not None and hm.distance_m <= tol
    st = v.state
    assert st.flight_mode == FlightMode.hold
    assert st.yaw_rad is not None and abs(math.remainder(st.yaw_rad - math.pi / 2, 2 * math.pi)) < 0.1
    # The global position agrees with the local one through home.
    lat, lon, _alt = v.ned_to_global(*st.position_ned_m)  # type: ignore[misc]
    assert st.latitude_deg is not None and abs(st.latitude_deg - lat) < 1e-5 and abs(st.longitude_deg - lon) < 1e-5  # type: ignore[operator]

    await v.hold()
    st = await land_and_disarm(v)
    assert st.landed_state == "ON_GROUND" and st.position_ned_m is not None
    assert math.dist(st.position_ned_m[:2], target[:2]) < 1.0  # landed where it held
    kinds = log.kinds()
    for k in ("armed", "in_air", "landed", "disarmed"):
        assert k in kinds, kinds
    assert "mode_changed_externally" not in kinds, [e.message for e in log.events]
    assert any(e.kind == "mode_changed" and e.data["to"] == "LAND" for e in log.events)


async def test_return_to_launch_lands_at_home(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await take_off(v, 3.0)
    await v.goto_ned(5.0, 2.0, -3.0)
    await wait_held(v, (5.0, 2.0, -3.0), tolerance_m=max(0.5, rig.hold_accuracy_m), duration_s=0.5)
    await v.return_to_launch()
    st = await v.wait_for(lambda s: not s.armed and not s.in_air, 60.0, "RTL landed and disarmed")
    assert st.position_ned_m is not None and math.dist(st.position_ned_m[:2], (0.0, 0.0)) < 1.0
    assert any(e.kind == "mode_changed" and e.data["to"] == "RETURN_TO_LAUNCH" for e in log.events), log.kinds()
    assert "mode_changed_externally" not in log.kinds(), [e.message for e in log.events]


async def test_connect_asks_for_the_telemetry_rates_it_needs(rig: Rig) -> None:
    """Local position and attitude at 10 Hz, the global position at 2 Hz (SET_MESSAGE_INTERVAL
    through MAVSDK): each message is a callback into the event loop."""
    if rig.sim is None:
        pytest.skip("reads the simulated vehicle's stream intervals; PX4 SITL keeps its own")
    from pymavlink.dialects.v20 import common as mav

    await rig.vehicle.wait_ready(min_battery=0.3, timeout_s=20.0)
    scale = rig.sim._stream_rate_scale  # the simulator's streams run faster under a time scale
    asked = {
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 2.0,
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
        mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
        mav.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    }
    for msg_id, hz in asked.items():
        assert rig.sim._intervals[msg_id] == pytest.approx(max(1.0 / hz / scale, 0.005), rel=1e-6), msg_id


async def test_arm_and_disarm_on_the_ground(rig: Rig) -> None:
    v = rig.vehicle
    await v.wait_ready(timeout_s=20.0)
    await v.arm()
    await v.wait_for(lambda s: s.armed, 5.0, "armed")
    await v.arm()  # idempotent: arming an armed vehicle is accepted
    await v.disarm()
    await v.wait_for(lambda s: not s.armed, 5.0, "disarmed")


async def test_arm_denied_carries_px4_answer(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await v.wait_ready(timeout_s=20.0)
    rig.faults.deny_arm()
    with pytest.raises(VehicleCommandDenied) as ei:
        await v.arm()
    assert ei.value.result == "COMMAND_DENIED"
    assert "denied" in str(ei.value).lower()
    # PX4's reason ("Arming denied: ...") is a STATUSTEXT, which PX4 sends to a ground station's
    # link only (streams/STATUSTEXT.hpp): our Vehicle, a companion computer, hears the ack, not it
    await asyncio.sleep(0.5)  # time for a STATUSTEXT to arrive, were one sent to us
    assert "status_text" not in log.kinds(), [e.message for e in log.of("status_text")]
    assert not v.state.armed
    rig.faults.deny_arm(False)
    await v.wait_for(lambda s: s.health_armable, 10.0, "armable again")
    await v.arm()
    await v.disarm()


async def test_gps_loss_on_the_ground_is_not_ready(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await v.wait_ready(timeout_s=20.0)
    rig.faults.gps_loss()
    await log.wait("position_lost")
    if rig.sim is not None:  # the simulator stops sending positions at once (PX4 may dead-reckon a while)
        await v.wait_for(lambda s: s.position_ned_m is None and s.latitude_deg is None, 5.0, "stale position dropped")
    with pytest.raises(NotReady) as ei:
        await v.wait_ready(timeout_s=1.0)
    assert "global position" in ei.value.missing
    # PX4 arms without GNSS by default (COM_ARM_WO_GPS = 1, a warning); with 0 it refuses
    rig.faults.set_param("COM_ARM_WO_GPS", 0)
    with pytest.raises(VehicleCommandDenied):
        await v.arm()
    rig.faults.gps_restore()
    await log.wait("position_restored")
    await v.wait_ready(timeout_s=10.0)


async def test_gps_loss_in_the_air_px4_descends(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await take_off(v, 3.0)
    rig.faults.gps_loss()
    await log.wait("position_lost")
    # PX4's failsafe, not a pilot: reported as PX4's own mode change (CURRENT_MODE keeps the
    # user's intended mode, PX4 says "Failsafe activated")
    ev = await log.wait("mode_changed_by_vehicle", to="LAND")
    assert ev.level in (EventLevel.warning, EventLevel.critical) and ev.data["reason"] == "failsafe"
    await v.wait_for(lambda s: not s.in_air, 40.0, "descended")
    assert "mode_changed_externally" not in log.kinds(), [e.message for e in log.events]


async def test_low_battery_is_not_ready(rig: Rig) -> None:
    v = rig.vehicle
    await v.wait_ready(timeout_s=20.0)
    # PX4's battery simulator is full while disarmed: there the injector can only empty it
    level = rig.faults.set_battery(0.2)
    await v.wait_for(
        lambda s: s.battery_remaining is not None and s.battery_remaining < level + 0.05, 10.0, f"battery {level:.0%}"
    )
    with pytest.raises(NotReady) as ei:
        await v.wait_ready(min_battery=0.3, timeout_s=10.0)
    # the reading PX4 reports for the level (PX4 estimates an empty battery at a few percent)
    readings = [re.fullmatch(r"battery (\d+)% < 30%", m) for m in ei.value.missing]
    assert any(r is not None and int(r.group(1)) / 100 < level + 0.05 for r in readings), ei.value.missing
    assert "battery" in ei.value.reason


async def test_critical_battery_in_the_air_returns_home(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await take_off(v, 3.0)
    rig.faults.set_battery(0.05)
    # PX4 holds COM_FAIL_ACT_T (5 s) before the return: a failsafe, not a pilot's switch
    ev = await log.wait("mode_changed_by_vehicle", to="RETURN_TO_LAUNCH", timeout_s=30.0)
    assert ev.data["in_air"] is True and ev.data["reason"] == "failsafe"
    assert "mode_changed_externally" not in log.kinds(), [e.message for e in log.events]


async def test_pilot_takeover_is_an_external_mode_change(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await take_off(v, 3.0)
    n_before = len(log.events)
    rig.faults.pilot_mode(FlightMode.posctl)
    ev = await log.wait("mode_changed_externally", after=n_before, to="POSCTL")
    assert ev.level == EventLevel.warning and ev.data["from"] == "HOLD"
    # Our own command afterwards is ours again.
    n_before = len(log.events)
    await v.hold()
    ev = await log.wait("mode_changed", after=n_before, to="HOLD")
    assert ev.data["command"] == "hold"
    assert "mode_changed_externally" not in [e.kind for e in log.events[n_before:]]


async def test_link_drop_is_seen_and_recovered(rig: Rig) -> None:
    v = rig.vehicle
    log = EventLog(v)
    await v.wait_ready(timeout_s=20.0)
    rig.faults.drop_link(4.5)
    ev = await log.wait("link_lost", timeout_s=10.0)
    assert ev.level == EventLevel.critical
    st = v.state
    assert not st.connected
    assert st.position_ned_m is None and st.heartbeat_age_s is not None and st.heartbeat_age_s > 2.0  # stale
    await log.wait("link_restored", timeout_s=15.0)
    st = await v.wait_for(
        lambda s: s.connected and s.heartbeat_age_s is not None and s.heartbeat_age_s < 2.0, 10.0, "heartbeats again"
    )
    assert st.connected


async def test_missing_and_slow_acks(rig: Rig) -> None:
    v = rig.vehicle
    await v.wait_ready(timeout_s=20.0)
    rig.faults.drop_acks()
    with pytest.raises(VehicleTimeout) as ei:
        await v.hold(timeout_s=10.0)
    assert ei.value.result == "TIMEOUT" and ei.value.command == "hold"
    rig.faults.restore_acks()
    rig.faults.ack_delay(0.2)  # slow, but within MAVSDK's retry window: succeeds
    await v.hold()
    # PX4 main acks DO_SET_MODE twice (mavlink_receiver, then commander): let the commander's
    # late ack of this call arrive before the next, or MAVSDK takes it for the next call's
    await asyncio.sleep(0.5)
    rig.faults.ack_delay(6.0)  # later than MAVSDK waits: a timeout, however long we would wait
    with pytest.raises(VehicleTimeout):
        await v.hold(timeout_s=10.0)
    rig.faults.restore_acks()


async def test_call_timeout_is_ours_when_shorter() -> None:
    from vehicle_rig import make_sim_rig

    sim, v = await make_sim_rig()
    try:
        await v.wait_ready(timeout_s=20.0)
        sim.set_ack_delay(5.0)
        with pytest.raises(VehicleTimeout) as ei:
            await v.hold(timeout_s=0.3)
        assert "0.3 s" in str(ei.value)
    finally:
        await v.close()
        sim.stop()


async def test_connect_timeout_when_nothing_is_there() -> None:
    port = free_port()
    with pytest.raises(VehicleTimeout) as ei:
        await Vehicle.connect(f"udpin://127.0.0.1:{port}", timeout_s=1.0)
    assert ei.value.command == "connect"
    assert str(port) in str(ei.value)


@pytest.mark.parametrize(
    "url", ["udp://:14540", "127.0.0.1:14540", "udpin://127.0.0.1", "udpin://127.0.0.1:99999", "serial:///dev/ttyAMA0"]
)
async def test_bad_url_is_a_user_error(url: str) -> None:
    with pytest.raises(UserError) as ei:
        await Vehicle.connect(url, timeout_s=1.0)
    assert url in str(ei.value) and "\n" not in str(ei.value)


async def test_motor_test_on_the_bench(rig: Rig) -> None:
    v = rig.vehicle
    await v.wait_ready(timeout_s=20.0)
    await v.motor_test(0.3, 5.0)
    if rig.sim is not None:
        assert rig.sim.motor_test_throttle == dict.fromkeys((1, 2, 3, 4), pytest.approx(0.3))
    await v.motor_test(0.0, 1.0)  # stop
    await v.arm()
    with pytest.raises(VehicleCommandDenied) as ei:
        await v.motor_test(0.3, 5.0)  # PX4 refuses a motor test when armed
    assert ei.value.result == "DENIED" and ei.value.command == "motor_test"
    await v.disarm()


async def test_wait_update_wakes_on_telemetry_and_times_out_without_it(rig: Rig) -> None:
    v = rig.vehicle
    await v.wait_ready(timeout_s=20.0)
    loop = asyncio.get_running_loop()
    t0, woken = loop.time(), 0
    while loop.time() - t0 < 1.0:
        woken += await v.wait_update(1.0)
    # position/velocity is asked for at 10 Hz (and position at 2 Hz): a waiter sees most of them
    assert woken >= 8
    rig.faults.drop_link(6.0)  # link_lost comes after 3 s of silence: 3 s of it are left
    await EventLog(v).wait("link_lost", timeout_s=10.0)
    # no telemetry now (MAVSDK may still hand over what it had): a waiter times out
    for _ in range(5):
        t1 = loop.time()
        if not await v.wait_update(0.3):
            break
    else:
        raise AssertionError("wait_update kept waking with the link down")
    assert 0.25 <= loop.time() - t1 < 1.0
    assert not v.telemetry.updates.sleepers  # a timed-out waiter is gone


async def test_value_streams_are_handled_off_the_loop_and_stop_at_close(rig: Rig) -> None:
    """Every stream but the link state and STATUSTEXT runs in MAVSDK's callback thread (no loop
    wake-up per message); of the flight mode, armed, in-air and health streams the loop hears
    only the changes — none while the vehicle stands still; close() unsubscribes them all."""
    import threading

    v = rig.vehicle
    await v.wait_ready(timeout_s=20.0)
    loop_thread = threading.get_ident()
    before = v.connection.stream_stats
    streams = ("position_velocity_ned", "attitude_quaternion", "flight_mode", "armed", "health")
    # flight mode comes with each heartbeat (1 Hz)
    await wait_for(
        lambda: all(v.connection.stream_stats[n].items > before[n].items for n in streams),
        10.0,
        f"a new item on each of {streams}",
    )
    after = v.connection.stream_stats
    for name in ("position_velocity_ned", "attitude_quaternion", "flight_mode", "armed", "health"):
        assert after[name].items > before[name].items, name
        assert after[name].where == "thread" and loop_thread not in after[name].thread_ids, name
    for name in ("flight_mode", "armed", "in_air", "health", "landed_state"):
        assert after[name].to_loop == before[name].to_loop, name  # nothing changed: nothing for the loop
        assert 1 <= after[name].to_loop <= after[name].items, name  # (the first one did go)
    # every heartbeat still counts for its age (the link-loss rule's input), in the thread: no
    # flight mode went to the loop meanwhile, yet the last heartbeat is less than 1.5 s old
    age = v.state.heartbeat_age_s
    assert age is not None and age < 1.5, age
    assert {n for n, s in after.items() if s.where == "loop"} == {"connection", "status_text"}
    await v.close()
    n = {name: s.items for name, s in v.connection.stream_stats.items()}
    await asyncio.sleep(0.5)  # 5 position messages at 10 Hz, had anything stayed subscribed
    assert {name: s.items for name, s in v.connection.stream_stats.items()} == n
