"""Whole missions against real PX4 SITL (SIH quadrotor) with the built-in servo emulator, run as
a user runs them (``tiltx-mission run MISSION --vehicle udpin://127.0.0.1:<14540+N>
--confirm-real-hardware --auto-confirm --log ...``). Assertions read our MCAP log; PX4's own
reactions are read from PX4 (a second MAVLink client on its ground-station port).

* the ``wall_inspection`` mission completes: takeoff, holds, arm moves only in a stable hover,
  retract, return, land;
* link loss: a UDP relay between PX4 and our MAVSDK is cut during the dwell: our log shows the
  ``link_loss`` decision and the retract and no vehicle command; PX4 keeps holding — our MAVSDK is
  a companion computer, not a ground station, so PX4's data-link-loss failsafe (NAV_DLL_ACT = RTL,
  set before the run) does not fire on our link (docs/sitl.md, "Whose link PX4 watches");
* the ``slice_cycle_flight`` mission completes (every sample point held in a stable hover);
* a bench case (propellers spun with PX4's actuator test, ``throttle_method: px4_motor_test``)
  completes, PX4 never armed;
* pilot takeover: a second MAVLink client switches PX4 to POSCTL during the dwell, as QGC or
  the RC would: our log shows ``pilot_takeover``, the retract, and no vehicle command after it;
  PX4 stays in POSCTL until the pilot lands it.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest
from px4faults import allow_mavlink_sticks, pilot_switch
from px4sitl import Px4Sitl
from pymavlink.dialects.v20 import common as mav
from sitl_mission import BENCH, DWELL, SLICE, WALL, check_failsafe, gcs_client, land_with, start_mission
from udp_relay import UdpRelay, free_udp_port

from tiltx_mission.messages import FlightMode

pytestmark = pytest.mark.sitl

EXIT_FAILSAFE = 4
PX4_DLL_REACTIONS = {FlightMode.return_to_launch, FlightMode.land}
DLL_LOSS_T_S = 5.0


def wall_inspection_scenario(px4: Px4Sitl, tmp_path: Path) -> None:
    asyncio.run(px4.wait_ready())
    run = start_mission(WALL, px4, tmp_path)
    code = run.wait_exit(900.0 / px4.speed)
    assert code == 0, run.output()
    events = run.events()
    ended = [e for e in events if e.kind == "mission_ended"]
    assert ended and ended[-1].data["outcome"] == "completed"
    done = [e.data["kind"] for e in events if e.kind == "step_done"]
    assert done == [
        "preflight", "arm", "takeoff", "hold", "approach", "hold", "confirm", "tilt", "extend", "insert",
        "dwell", "retract", "stow", "goto", "land",
    ]  # fmt: skip
    assert not run.decisions(), [(d.rule, d.reason) for d in run.decisions()]
    # every arm move started in the air, in a stable hold within the mission's tolerance
    starts = [e for e in events if e.kind == "manipulator_move_started"]
    assert [e.data["kind"] for e in starts] == ["tilt", "extend", "insert", "retract", "stow"]
    for e in starts:
        assert e.data["in_air"] is True and e.data["stable"] is True, e.data
        assert e.data["hold_distance_m"] is not None and e.data["hold_distance_m"] <= e.data["hold_tolerance_m"], e.data
    # PX4 flew it: up to about the takeoff altitude, held during the dwell, landed and disarmed at home
    states = run.vehicle_states()
    alts = [-s.position_ned_m[2] for s in states if s.position_ned_m is not None]
    # PX4 swings by about +-1 m after TAKEOFF -> HOLD before it settles (shared/notes/mavsdk.md)
    assert max(alts) == pytest.approx(2.0, abs=1.2)
    t0 = next(e.t_s for e in events if e.kind == "step_started" and e.data["kind"] == "dwell")
    t1 = next(e.t_s for e in events if e.kind == "step_done" and e.data["kind"] == "dwell")
    dwell = [s for s in states if t0 <= s.t_s <= t1]
    assert dwell and all(s.in_air and s.flight_mode == FlightMode.hold for s in dwell)
    last = states[-1]
    assert not last.armed and not last.in_air
    assert last.position_ned_m is not None and math.hypot(*last.position_ned_m[:2]) < 1.0
    assert px4.running()  # PX4 itself did not fall over


def link_loss_scenario(px4: Px4Sitl, tmp_path: Path) -> None:
    """See the module docstring. On a stand-in without PX4's parameters (the harness's own test)
    PX4's data-link-loss failsafe is left out."""
    px4_failsafe = px4.has_px4_params
    client_port = free_udp_port()
    relay = UdpRelay(("127.0.0.1", px4.ports.api_remote), ("127.0.0.1", client_port)).start()
    try:
        url = f"udpin://127.0.0.1:{client_port}"
        asyncio.run(px4.wait_ready(url))
        # One client on PX4's ground-station port for the whole test: PX4 answers only the first
        # UDP client it hears there. It is QGC, connected all along (heartbeats): PX4 refuses to
        # arm with NAV_DLL_ACT set and no ground station, and our MAVSDK is none (a companion).
        observer = gcs_client(px4)
        try:
            if px4_failsafe:
                # PX4's data-link-loss failsafe: return to launch after 5 s without a ground station
                # (it must not fire: our link is the companion computer's, not a ground station's)
                assert observer.param_set("NAV_DLL_ACT", 2) == 2
                assert observer.param_set("COM_DL_LOSS_T", DLL_LOSS_T_S) == DLL_LOSS_T_S
            run = start_mission(DWELL, px4, tmp_path, url=url)
            try:
                run.wait_event("step_started", 300.0 / px4.speed, kind="dwell")
                assert observer.mode == FlightMode.hold
                t_cut = time.monotonic()
                relay.cut()
                retracted = run.wait_event("failsafe_retract_done", 60.0)
                # longer than COM_DL_LOSS_T (and COM_OBC_LOSS_T) with our link cut
                time.sleep(max(0.0, t_cut + (DLL_LOSS_T_S + 4.0) / px4.speed - time.monotonic()))
                during_cut = observer.modes_since(t_cut)
                relay.restore()
                code = run.wait_exit(180.0)
            finally:
                run.stop()
            assert code == EXIT_FAILSAFE, run.output()
            first, _events = check_failsafe(run, "link_loss")
            assert retracted.t_s >= first.t_s
            # PX4 kept holding through the cut: no data-link-loss reaction to our (companion) link
            assert not [m for (t, m) in observer.modes if t < t_cut and m in PX4_DLL_REACTIONS]
            assert during_cut in ([], [FlightMode.hold]), during_cut
            if px4_failsafe:
                # what our log heard once the link was back (fresh heartbeats) agrees with PX4
                back = [
                    s
                    for s in run.vehicle_states()
                    if s.t_s > first.t_s and s.armed and s.heartbeat_age_s is not None and s.heartbeat_age_s < 1.0
                ]
                assert back and all(s.flight_mode == FlightMode.hold for s in back), [s.flight_mode for s in back]
            land_with(observer)
        finally:
            observer.close()
    finally:
        relay.stop()


def pilot_takeover_scenario(px4: Px4Sitl, tmp_path: Path) -> None:
    """See the module docstring."""
    asyncio.run(px4.wait_ready())
    # QGC / the RC pilot on PX4's ground-station port, connected all along as in the field
    with gcs_client(px4) as pilot:
        if px4.has_px4_params:
            allow_mavlink_sticks(pilot)  # a joystick through QGC, for POSCTL without an RC
        run = start_mission(DWELL, px4, tmp_path)
        try:
            run.wait_event("step_started", 300.0 / px4.speed, kind="dwell")
            t_switch = time.monotonic()
            assert pilot_switch(pilot, FlightMode.posctl) == mav.MAV_RESULT_ACCEPTED
            code = run.wait_exit(180.0)
        finally:
            run.stop()
        assert code == EXIT_FAILSAFE, run.output()
        _first, events = check_failsafe(run, "pilot_takeover")
        ext = [e for e in events if e.kind == "mode_changed_externally"]
        assert ext and ext[0].data["to"] == "POSCTL", [e.message for e in ext]
        # nothing of ours reached PX4 either: it stayed in the pilot's mode
        assert pilot.modes_since(t_switch) == [FlightMode.posctl], pilot.modes_since(t_switch)
        land_with(pilot)


def bench_scenario(px4: Px4Sitl, tmp_path: Path) -> None:
    asyncio.run(px4.wait_ready())
    run = start_mission(BENCH, px4, tmp_path)
    code = run.wait_exit(300.0 / px4.speed)
    assert code == 0, run.output()
    events = run.events()
    ended = [e for e in events if e.kind == "mission_ended"]
    assert ended and ended[-1].data["outcome"] == "completed"
    assert not run.decisions(), [(d.rule, d.reason) for d in run.decisions()]
    cmds = [e.data for e in events if e.kind == "vehicle_command"]
    assert [c["command"] for c in cmds] == ["motor_test", "motor_test"], cmds
    # PX4 accepted the actuator test (the renewals past its 3 s cap too): no stop event
    assert not [e for e in events if e.kind == "motor_test_stopped"], [e.message for e in events]
    assert not any(s.armed for s in run.vehicle_states())


def slice_cycle_scenario(px4: Px4Sitl, tmp_path: Path) -> None:
    asyncio.run(px4.wait_ready())
    run = start_mission(SLICE, px4, tmp_path)
    code = run.wait_exit(900.0 / px4.speed)
    assert code == 0, run.output()
    events = run.events()
    ended = [e for e in events if e.kind == "mission_ended"]
    assert ended and ended[-1].data["outcome"] == "completed"
    assert not run.decisions(), [(d.rule, d.reason) for d in run.decisions()]
    done = [e.data["kind"] for e in events if e.kind == "step_done"]
    assert done == ["preflight", "arm", "takeoff", "hold", "confirm", "tilt", "sample_grid", "stow", "land"], done
    for e in (e for e in events if e.kind == "manipulator_move_started"):
        assert e.data["in_air"] is True and e.data["stable"] is True, e.data
        assert e.data["hold_distance_m"] is not None and e.data["hold_distance_m"] <= e.data["hold_tolerance_m"], e.data
    assert run.records("/bench/samples"), "no sample logged"
    last = run.vehicle_states()[-1]
    assert not last.armed and not last.in_air


def test_slice_cycle_flight_mission(px4: Px4Sitl, tmp_path: Path) -> None:
    slice_cycle_scenario(px4, tmp_path)


def test_bench_mission_with_px4_actuator_test(px4: Px4Sitl, tmp_path: Path) -> None:
    bench_scenario(px4, tmp_path)


def test_wall_inspection_mission(px4: Px4Sitl, tmp_path: Path) -> None:
    wall_inspection_scenario(px4, tmp_path)


def test_link_loss_failsafe_and_px4_keeps_holding(px4: Px4Sitl, tmp_path: Path) -> None:
    link_loss_scenario(px4, tmp_path)


def test_pilot_takeover_stops_our_commands(px4: Px4Sitl, tmp_path: Path) -> None:
    pilot_takeover_scenario(px4, tmp_path)
