"""PX4 main behaviours found on PX4 SITL (issue 15) that the simulated vehicle copies, and what
the Vehicle makes of them. Each test fails on the simulator / Vehicle before issue 15."""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from test_sim_vehicle_mavlink import Client, _take_off, set_mode, sim_with_client
from vehicle_rig import Rig, make_sim_rig, next_system_id
from vehicle_testlib import EventLog, land_and_disarm, take_off, wait_held

from tiltx_mission.messages import FlightMode
from tiltx_mission.vehicle import VehicleCommandDenied
from tiltx_mission.vehicle.px4_modes import MODE_TO_PX4, decode_custom_mode
from tiltx_mission.vehicle.sim import SimVehicle
from tiltx_mission.vehicle.sim.vehicle import DEFAULT_HOME_ALT_CORRECTIONS

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "link"))
from link_helpers import wait_for


@pytest.fixture
def pair() -> Iterator[tuple[SimVehicle, Client]]:
    with sim_with_client(params={"COM_DISARM_PRFLT": 60.0}) as p:
        yield p


# ---------------------------------------------------------------------- 1. home moves after takeoff


async def test_px4_home_correction_moves_neither_our_positions_nor_goto_targets(sim_rig: Rig) -> None:
    """PX4 corrects its home altitude after takeoff in steps of a metre or more (HomePosition.cpp):
    HOME_POSITION.z and the relative altitude jump. Our positions (fixed origin: home at arming)
    and our goto targets do not; the correction is logged as a ``home_changed`` event."""
    v, sim = sim_rig.vehicle, sim_rig.sim
    assert sim is not None
    log = EventLog(v)
    await take_off(v, 3.0)
    target = (1.0, 0.5, -3.0)
    await v.goto_ned(*target)
    total = sum(o for _, o in DEFAULT_HOME_ALT_CORRECTIONS)
    # wait until PX4 (the simulator) has made every correction
    await v.wait_for(lambda s: abs(sim.home_ned_m[2] - total) < 0.3, 60.0, "PX4's home altitude corrections")
    await log.wait("home_changed", timeout_s=10.0, applied=False)
    hm = await wait_held(v, target, tolerance_m=0.2, duration_s=1.0)
    assert hm.distance_m is not None and hm.distance_m <= 0.2
    st = v.state
    assert st.position_ned_m is not None
    truth = sim.position_ned_m
    assert math.dist(st.position_ned_m, truth) < 0.2, (st.position_ned_m, truth)  # not shifted by PX4's new home
    assert math.dist(truth, target) < 0.3, truth  # PX4 flew to the target we meant
    # PX4's own relative altitude did move (the simulator corrects its home as PX4 does)
    await v.wait_for(
        lambda s: s.relative_altitude_m is not None and abs(s.relative_altitude_m - (3.0 + total)) < 0.35,
        10.0,
        "PX4's relative altitude above its moved home",
    )
    # a goto after the corrections goes where we mean too
    await v.goto_ned(0.0, 0.0, -2.0)
    await wait_held(v, (0.0, 0.0, -2.0), tolerance_m=0.2, duration_s=1.0)
    assert abs(sim.position_ned_m[2] + 2.0) < 0.25
    assert v.home is not None and sim.home_position[2] < v.home[2] - 1.0  # PX4's home is lower, ours stays


def test_px4_sets_home_at_arming_and_takeoff(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    n = sim.home_updates
    _take_off(sim, c)
    assert sim.home_updates >= n + 2  # arming, takeoff detection (and the corrections later)
    hp = c.wait("HOME_POSITION", 5.0)
    assert hp.z == pytest.approx(sim.home_ned_m[2], abs=1e-3)


# ---------------------------------------------------------------------- 2. DO_REPOSITION frame


def test_command_int_outside_global_int_frame_is_unsupported(pair: tuple[SimVehicle, Client]) -> None:
    """PX4 main (mavlink_receiver.cpp) refuses a COMMAND_INT in any frame but MAV_FRAME_GLOBAL_INT
    with UNSUPPORTED_MAV_FRAME (9), and a reposition without the mode-change flag (Commander)."""
    sim, c = pair
    _take_off(sim, c)
    lat, lon = sim.home[0] + math.degrees(3.0 / 6_371_000.0), sim.home[1]
    args = (-1.0, 1.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), sim.home[2] + 3.0)
    for frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):  # MAVSDK's goto_location: 0
        acks = c.command_acks(mav.MAV_CMD_DO_REPOSITION, *args, n=1, is_int=True, frame=frame)
        assert acks == [9], (frame, acks)
    no_flag = (-1.0, 0.0, *args[2:])
    assert c.command_acks(mav.MAV_CMD_DO_REPOSITION, *no_flag, n=1, is_int=True) == [mav.MAV_RESULT_UNSUPPORTED]
    assert math.dist(sim.position_ned_m[:2], (0.0, 0.0)) < 0.3  # nothing moved
    assert c.command_acks(mav.MAV_CMD_DO_REPOSITION, *args, n=1, is_int=True) == [mav.MAV_RESULT_ACCEPTED]
    c.wait("LOCAL_POSITION_NED", 15.0, lambda m: abs(m.x - 3.0) < 0.2)


async def test_mavsdk_goto_location_is_refused_and_goto_ned_is_not() -> None:
    """MAVSDK 4.1's goto_location (frame 0) is what PX4 main refuses; goto_ned is accepted."""
    from mavsdk.plugins.action import ActionResult

    sim, v = await make_sim_rig()
    try:
        await take_off(v, 2.5)
        lat, lon, alt = v.ned_to_global(2.0, 0.0, -2.5)
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[object] = loop.create_future()

        def done(r: object) -> None:
            if not fut.done():
                fut.set_result(r)

        v.connection.action.goto_location_async(
            lat, lon, alt, 0.0, lambda r, _u=None: loop.call_soon_threadsafe(done, r)
        )
        assert await asyncio.wait_for(fut, 10.0) != ActionResult.SUCCESS
        frames = sim.commands_received(mav.MAV_CMD_DO_REPOSITION)
        assert frames and all(c.result == 9 for c in frames)
        await v.goto_ned(2.0, 0.0, -2.5)
        await wait_held(v, (2.0, 0.0, -2.5), tolerance_m=0.2, duration_s=0.5)
    finally:
        await v.close()
        sim.stop()


# ---------------------------------------------------------------------- 3. PX4's own mode changes


def test_after_disarm_px4_goes_back_to_the_last_user_mode(pair: tuple[SimVehicle, Client]) -> None:
    sim, c = pair
    _take_off(sim, c)
    assert c.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan) == mav.MAV_RESULT_ACCEPTED
    c.wait_mode(FlightMode.land)
    hb = c.wait("HEARTBEAT", 30.0, lambda m: not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert decode_custom_mode(hb.custom_mode) == FlightMode.hold  # LAND → HOLD by itself


async def test_px4_own_mode_changes_are_not_a_takeover(sim_rig: Rig) -> None:
    """TAKEOFF → HOLD, LAND → HOLD after the disarm, RTL → HOLD after the disarm: PX4's, not a
    pilot's (``mode_changed_by_vehicle`` with the reason, never ``mode_changed_externally``)."""
    v = sim_rig.vehicle
    log = EventLog(v)
    await take_off(v, 2.5)
    await v.return_to_launch()
    await v.wait_for(lambda s: not s.armed, 60.0, "RTL landed and disarmed")
    ev = await log.wait("mode_changed_by_vehicle", to="HOLD", timeout_s=10.0)
    assert ev.data["from"] == "RETURN_TO_LAUNCH" and ev.data["reason"] == "after_disarm"
    n = len(log.events)
    await take_off(v, 2.5)
    await land_and_disarm(v)
    await log.wait("mode_changed_by_vehicle", after=n, to="HOLD", timeout_s=10.0)
    by_px4 = [e for e in log.events[n:] if e.kind == "mode_changed_by_vehicle"]
    assert any(e.data["from"] == "LAND" and e.data["to"] == "HOLD" for e in by_px4), [e.message for e in log.events]
    assert "mode_changed_externally" not in log.kinds(), [e.message for e in log.events]


# ---------------------------------------------------------------------- 4. DO_SET_MODE acked twice


def test_do_set_mode_is_acked_twice_and_the_refusal_is_said_to_a_ground_station(
    pair: tuple[SimVehicle, Client],
) -> None:
    sim, c = pair
    _take_off(sim, c)
    main, sub = MODE_TO_PX4[FlightMode.offboard]
    acks = c.command_acks(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, timeout_s=2.0)
    assert acks == [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_TEMPORARILY_REJECTED]
    texts = c.texts + [m.text for m in c.messages(0.5) if m.get_type() == "STATUSTEXT"]
    assert "Switching to Offboard is currently not available" in texts, texts
    assert c.mode() == FlightMode.hold
    # to a component other than MAV_COMP_ID_MISSIONPLANNER (190), PX4 says nothing
    c.mav.srcComponent = 195
    acks = c.command_acks(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, timeout_s=2.0)
    assert acks == [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_TEMPORARILY_REJECTED]
    texts = c.texts + [m.text for m in c.messages(1.0) if m.get_type() == "STATUSTEXT"]
    assert not any("Switching to" in t for t in texts), texts
    assert set_mode(c, FlightMode.posctl) == mav.MAV_RESULT_ACCEPTED


async def test_a_mode_refused_after_the_first_ack_is_an_error(sim_rig: Rig) -> None:
    """PX4's first ack of DO_SET_MODE says ACCEPTED whatever commander decides: hold() without a
    position must still fail, with PX4's answer, and the mode is not ours."""
    v, sim = sim_rig.vehicle, sim_rig.sim
    assert sim is not None
    log = EventLog(v)
    await take_off(v, 3.0)
    sim.set_gps(False)
    await log.wait("position_lost")
    await log.wait("mode_changed_by_vehicle", to="LAND")
    with pytest.raises(VehicleCommandDenied) as ei:
        await v.hold()
    assert ei.value.result == "TEMPORARILY_REJECTED" and ei.value.command == "hold"
    assert v.state.flight_mode == FlightMode.land
    assert not [e for e in log.of("mode_changed") if e.data.get("command") == "hold"]


# ---------------------------------------------------------------------- 5. actuator test


async def test_motor_test_uses_actuator_test_and_outlasts_px4s_3_s_cap(sim_rig: Rig) -> None:
    v, sim = sim_rig.vehicle, sim_rig.sim
    assert sim is not None
    await v.wait_ready(timeout_s=20.0)
    t0 = sim.sim_time_s
    await v.motor_test(0.4, 6.0)
    assert sim.motor_test_throttle == dict.fromkeys((1, 2, 3, 4), pytest.approx(0.4))
    assert sim.commands_received(310) and not sim.commands_received(mav.MAV_CMD_DO_MOTOR_TEST)
    # still spinning after PX4's 3 s cap (the test is renewed), stopped after the 6 s
    await v.wait_for(lambda s: sim.sim_time_s > t0 + 4.5, 30.0, "4.5 s of vehicle time")
    assert set(sim.motor_test_throttle) == {1, 2, 3, 4}
    await v.wait_for(lambda s: not sim.motor_test_throttle, 30.0, "motors stopped")
    assert sim.sim_time_s - t0 >= 5.5
    await v.motor_test(0.3, 10.0)
    await v.motor_test(0.0, 1.0)  # stop at once
    assert sim.motor_test_throttle == {}


# ---------------------------------------------------------------------- STATUSTEXT only to a GCS


def test_px4_sends_statustext_only_to_a_link_with_a_ground_station() -> None:
    """PX4 sends STATUSTEXT on a MAVLink link only while it hears a ground station's heartbeats
    there (streams/STATUSTEXT.hpp: ``is_gcs_connected()``; seen on SITL: our MAVSDK, a companion
    computer, got none of PX4's texts in a whole mission). A companion's link gets none, until
    it heartbeats as a GCS."""
    gcs, companion = Client(), Client(mav_type=mav.MAV_TYPE_ONBOARD_CONTROLLER)
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{gcs.port}", f"udpout://127.0.0.1:{companion.port}"],
        system_id=next_system_id(),
        time_scale=8.0,
        params={"COM_DISARM_PRFLT": 60.0},
    )
    gcs.target = companion.target = sim.system_id
    try:
        with sim:
            gcs.wait("HEARTBEAT")
            companion.wait("HEARTBEAT")
            assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
            assert gcs.wait("STATUSTEXT", where=lambda m: "Armed" in m.text)
            assert not [m.text for m in companion.messages(1.0) if m.get_type() == "STATUSTEXT"]
            assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
            companion.mav_type = mav.MAV_TYPE_GCS
            companion.beat(now=True)
            companion.wait("HEARTBEAT")
            assert companion.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
            assert companion.wait("STATUSTEXT", where=lambda m: "Armed" in m.text)
    finally:
        gcs.close()
        companion.close()


# ---------------------------------------------------------------------- arming without GNSS


def test_px4_arms_without_gps_with_a_warning_unless_told_not_to(pair: tuple[SimVehicle, Client]) -> None:
    """COM_ARM_WO_GPS (PX4 default 1): arming without GNSS is allowed with a warning; 0 denies."""
    sim, c = pair
    sim.set_gps(False)
    acks = c.command_acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, n=1)
    assert acks == [mav.MAV_RESULT_ACCEPTED]
    texts = c.texts + [m.text for m in c.messages(0.5) if m.get_type() == "STATUSTEXT"]
    assert any("GPS fix too low" in t for t in texts), texts
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
    sim.set_param("COM_ARM_WO_GPS", 0)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED


# ---------------------------------------------------------------------- 8. whose link PX4 watches


def test_no_arming_with_nav_dll_act_and_no_ground_station(pair: tuple[SimVehicle, Client]) -> None:
    """rcAndDataLinkCheck.cpp: with NAV_DLL_ACT set PX4 needs a GCS heartbeat to arm."""
    sim, c = pair
    sim.set_param("NAV_DLL_ACT", 2)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED
    c.mav.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    for _ in c.messages(0.3):
        pass
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED


async def test_px4_watches_the_ground_stations_link_not_the_companions() -> None:
    """Our Vehicle is a companion computer (system 1, MAV_TYPE_ONBOARD_CONTROLLER): its silence is
    only reported ("Connection to mission computer lost"); a ground station's silence triggers
    NAV_DLL_ACT, which the Vehicle reports as PX4's failsafe, not as a takeover."""
    import socket
    import threading
    import time

    from vehicle_rig import free_port

    from tiltx_mission.clock import ScaledClock
    from tiltx_mission.vehicle import Vehicle

    api, gcs_port = free_port(), free_port()
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{api}", f"udpin://127.0.0.1:{gcs_port}"],
        system_id=1,  # our MAVSDK's system: PX4 counts an onboard controller of its own system only
        time_scale=8.0,
        params={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 2, "COM_OBC_LOSS_T": 2.0, "COM_DISARM_PRFLT": 60.0},
    ).start()
    qgc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    qgc_mav = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    beating = threading.Event()
    beating.set()
    stop = threading.Event()

    def heartbeats() -> None:
        while not stop.is_set():
            if beating.is_set():
                hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
                qgc.sendto(hb.pack(qgc_mav), ("127.0.0.1", gcs_port))
            stop.wait(0.2)

    def qgc_hears(text: str, timeout_s: float) -> bool:
        parser = mav.MAVLink(None)
        parser.robust_parsing = True
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            qgc.settimeout(left)
            try:
                data = qgc.recv(65536)
            except TimeoutError:
                break
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "STATUSTEXT" and text in m.text.lower():
                    return True
        return False

    threading.Thread(target=heartbeats, daemon=True).start()
    v = await Vehicle.connect(f"udpin://127.0.0.1:{api}", timeout_s=15.0, clock=ScaledClock(8.0))
    try:
        log = EventLog(v)
        await take_off(v, 2.5)
        # our link silent (the sim stops hearing us; QGC's heartbeats go on): PX4 keeps holding
        with sim._lock:
            sim._obc_heartbeat_wall = time.monotonic() - 10.0  # as if our heartbeats stopped 10 s ago
        await v.wait_for(lambda s: True, 0.5, "a tick")
        # PX4 tells the ground station (its STATUSTEXT goes to a link with a GCS only), not us
        assert await asyncio.to_thread(qgc_hears, "mission computer lost", 5.0)
        assert "status_text" not in log.kinds(), [e.message for e in log.of("status_text")]
        assert sim.mode == FlightMode.hold
        # QGC silent: PX4's data-link-loss failsafe (after COM_FAIL_ACT_T in Hold: RTL)
        n = len(log.events)
        beating.clear()
        ev = await log.wait("mode_changed_by_vehicle", after=n, to="RETURN_TO_LAUNCH", timeout_s=20.0)
        assert ev.data["reason"] == "failsafe", ev.data
        assert "mode_changed_externally" not in log.kinds(), [e.message for e in log.events]
    finally:
        stop.set()
        await v.close()
        sim.stop()
        qgc.close()


# ------------------------------------------------------- the origin when the armed state comes late


async def test_our_origin_is_where_the_vehicle_armed_however_late_its_armed_state_comes() -> None:
    """PX4's armed state comes with its heartbeat (1 Hz on PX4): after our arm's ack the takeoff
    goes out at once and the vehicle is climbing when the armed state arrives. The origin was
    latched there, in the air, so every position was off by the climb (0.25 m seen in a CI run:
    wall_inspection's "settle after takeoff" then never settled). Now it is latched at the arm's
    ack, where the vehicle stood: with a heartbeat slow enough that the armed state surely comes
    during the climb, our altitude is the simulator's true one."""
    from vehicle_rig import free_port

    from tiltx_mission.clock import ScaledClock
    from tiltx_mission.vehicle import Vehicle

    scale = 4.0
    port = free_port()
    sim = SimVehicle(
        [f"udpout://127.0.0.1:{port}"],
        system_id=next_system_id(),
        time_scale=scale,
        params={"COM_DISARM_PRFLT": 30.0},
        heartbeat_hz=0.125,  # the armed state comes with the next heartbeat, up to 2 s (wall) later
        heartbeat_on_change=False,
    )
    sim.start()
    try:
        v = await Vehicle.connect(f"udpin://127.0.0.1:{port}", timeout_s=15.0, clock=ScaledClock(scale))
        try:
            await v.wait_ready(timeout_s=20.0)
            await v.set_takeoff_altitude(2.0)
            await v.arm()
            await v.takeoff()
            st = await v.wait_for(
                lambda s: s.armed and s.in_air and s.position_ned_m is not None and sim.position_ned_m[2] < -1.9,
                30.0,
                "the climb to 2 m",
            )
            assert st.position_ned_m is not None
            truth = sim.position_ned_m
            assert abs(st.position_ned_m[2] - truth[2]) < 0.05, (st.position_ned_m, truth)
        finally:
            await v.close()
    finally:
        sim.stop()


# ------------------------------------------------------- heartbeats at PX4's rate, in PX4's time


@pytest.mark.parametrize("time_scale", [2.0, 8.0])
def test_heartbeats_come_at_1_hz_of_the_vehicles_time_and_not_on_a_change(time_scale: float) -> None:
    """PX4's HEARTBEAT is a 1 Hz stream of its own clock (mavlink_main.cpp, streams in hrt time;
    under PX4_SIM_SPEED_FACTOR k it beats k times a wall second), and it sends none when the mode
    or the arming state changes: an arm shows in the next periodic heartbeat. The simulator sent
    one at once on each change, at 1 Hz of wall time whatever its time scale."""
    client = Client()
    sim = SimVehicle([f"udpout://127.0.0.1:{client.port}"], system_id=next_system_id(), time_scale=time_scale)
    client.target = sim.system_id
    period_s = 1.0 / time_scale
    with sim:
        beats: list[tuple[float, bool]] = []
        client.wait("HEARTBEAT")
        t_prev = time.monotonic()
        assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        for m in client.messages(6 * period_s):
            if m.get_type() == "HEARTBEAT":
                beats.append((time.monotonic(), bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)))
    client.close()
    armed_at = next(t for t, armed in beats if armed)
    # the first armed heartbeat is the next periodic one: a period after the one before the arm
    assert armed_at - t_prev > 0.6 * period_s, (armed_at - t_prev, period_s)
    gaps = np.diff([t_prev] + [t for t, _ in beats])
    assert len(beats) >= 4 and np.median(gaps) == pytest.approx(period_s, rel=0.3), (gaps, period_s)


# ------------------------------------------------------- our system id is the vehicle's


@pytest.mark.parametrize("ours", [3, 1], ids=["matched", "mismatched"])
async def test_px4_counts_our_heartbeats_only_with_its_own_system_id(ours: int) -> None:
    """PX4 (mavlink_receiver.cpp handle_message_heartbeat) takes an onboard controller's
    heartbeats only from its own system (MAV_SYS_ID; SITL instance N is N+1). A vehicle of
    system 3: with ``system_id=3`` our heartbeats count; with MAVSDK's default 1 they do not, and
    the Vehicle says so (``system_id_mismatch``)."""
    from vehicle_rig import free_port

    from tiltx_mission.clock import ScaledClock
    from tiltx_mission.vehicle import Vehicle

    port = free_port()
    sim = SimVehicle([f"udpout://127.0.0.1:{port}"], system_id=3, time_scale=8.0).start()
    try:
        v = await Vehicle.connect(f"udpin://127.0.0.1:{port}", timeout_s=15.0, clock=ScaledClock(8.0), system_id=ours)
        try:
            # MAVSDK heartbeats at 1 Hz (wall)
            if ours == 3:
                await wait_for(lambda: sim._obc_heartbeat_wall is not None, 10.0, "PX4 to count our heartbeat")
            else:
                await asyncio.sleep(1.5)  # wall clock on purpose: a heartbeat comes meanwhile, and must not count
            with sim._lock:
                counted = sim._obc_heartbeat_wall is not None
            assert v.system_id == 3
            events = [v.events.get_nowait() for _ in range(v.events.qsize())]  # those of the connect
            mismatch = [e for e in events if e.kind == "system_id_mismatch"]
            if ours == 3:
                assert counted and not mismatch, [e.message for e in events]
            else:
                assert not counted
                assert [e.data for e in mismatch] == [{"vehicle": 3, "ours": 1}], [e.message for e in events]
                assert "--system-id 3" in mismatch[0].message
        finally:
            await v.close()
    finally:
        sim.stop()
