"""The vehicle interface against real PX4 SITL (SIH quadrotor): the same calls and checks as
``tests/vehicle/test_vehicle_link.py`` runs against the built-in simulator, through the same
:class:`~tiltx_mission.vehicle.Vehicle` API and helpers (``tests/vehicle/vehicle_testlib.py``), with
PX4 behind a UDP relay and :class:`px4faults.Px4Faults` as the fault injector.

(The vehicle tests' own ``rig`` fixture can run them on SITL too through
:func:`px4sitl.px4_rig`; see docs/sitl.md.)
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
from px4sitl import SitlRig

sys.path.insert(0, str(Path(__file__).parents[1] / "vehicle"))
from vehicle_testlib import EventLog, land_and_disarm, take_off, wait_held

from tiltx_mission.messages import EventLevel, FlightMode
from tiltx_mission.vehicle import VehicleCommandDenied, VehicleTimeout

pytestmark = pytest.mark.sitl


async def test_connect_and_ready_state(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    st = await v.wait_ready(min_battery=0.3, timeout_s=30.0)
    assert st.connected and st.home_set and st.health_armable
    assert st.health_global_position_ok and st.health_local_position_ok
    assert st.position_ned_m is not None and math.dist(st.position_ned_m, (0, 0, 0)) < 1.0
    assert st.battery_remaining is not None and 0.3 <= st.battery_remaining <= 1.0
    assert not st.armed and not st.in_air and st.landed_state == "ON_GROUND"
    assert v.system_id == sitl_rig.px4.ports.system_id  # PX4 instance N has system id N+1
    assert v.home is not None


async def test_takeoff_goto_hold_land(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    log = EventLog(v)
    st = await take_off(v, 3.0)
    assert st.armed and st.position_ned_m is not None and abs(st.position_ned_m[2] + 3.0) < 0.5
    with pytest.raises(VehicleCommandDenied):
        await v.disarm()  # PX4 refuses to disarm in the air
    assert v.state.armed
    target = (4.0, -3.0, -4.0)
    await v.goto_ned(*target, yaw_rad=math.pi / 2)
    hm = await wait_held(v, target, tolerance_m=0.3, duration_s=2.0, timeout_s=60.0)
    assert hm.distance_m is not None and hm.distance_m <= 0.3
    st = v.state
    assert st.flight_mode == FlightMode.hold
    assert st.yaw_rad is not None and abs(math.remainder(st.yaw_rad - math.pi / 2, 2 * math.pi)) < 0.15
    st = await land_and_disarm(v)
    assert st.position_ned_m is not None and math.dist(st.position_ned_m[:2], target[:2]) < 1.0
    kinds = log.kinds()
    for k in ("armed", "in_air", "landed", "disarmed"):
        assert k in kinds, kinds
    assert "mode_changed_externally" not in kinds, [e.message for e in log.events]


async def test_return_to_launch_lands_at_home(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    log = EventLog(v)
    await take_off(v, 3.0)
    await v.goto_ned(5.0, 2.0, -3.0)
    await wait_held(v, (5.0, 2.0, -3.0), tolerance_m=0.5, duration_s=0.5, timeout_s=60.0)
    await v.return_to_launch()
    st = await v.wait_for(lambda s: not s.armed and not s.in_air, 120.0, "RTL landed and disarmed")
    assert st.position_ned_m is not None and math.dist(st.position_ned_m[:2], (0.0, 0.0)) < 1.0
    assert any(e.kind == "mode_changed" and e.data["to"] == "RETURN_TO_LAUNCH" for e in log.events), log.kinds()
    assert "mode_changed_externally" not in log.kinds(), [e.message for e in log.events]


async def test_arm_and_disarm_on_the_ground(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    await v.wait_ready(timeout_s=30.0)
    await v.arm()
    await v.wait_for(lambda s: s.armed, 5.0, "armed")
    await v.arm()  # idempotent
    await v.disarm()
    await v.wait_for(lambda s: not s.armed, 5.0, "disarmed")


async def test_pilot_takeover_is_an_external_mode_change(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    log = EventLog(v)
    await take_off(v, 3.0)
    n_before = len(log.events)
    sitl_rig.faults.pilot_mode(FlightMode.posctl)  # second MAVLink client on PX4's GCS port
    ev = await log.wait("mode_changed_externally", after=n_before, to="POSCTL", timeout_s=20.0)
    assert ev.level == EventLevel.warning and ev.data["from"] == "HOLD"
    n_before = len(log.events)
    await v.hold()
    ev = await log.wait("mode_changed", after=n_before, to="HOLD")
    assert ev.data["command"] == "hold"
    await land_and_disarm(v)


async def test_link_drop_is_seen_and_recovered(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    log = EventLog(v)
    await v.wait_ready(timeout_s=30.0)
    sitl_rig.faults.drop_link(4.5)  # the relay between PX4 and MAVSDK drops everything
    ev = await log.wait("link_lost", timeout_s=10.0)
    assert ev.level == EventLevel.critical
    assert not v.state.connected
    await log.wait("link_restored", timeout_s=15.0)
    await v.wait_for(lambda s: s.connected and (s.heartbeat_age_s or 9.0) < 2.0, 10.0, "heartbeats again")


async def test_missing_acks_time_out(sitl_rig: SitlRig) -> None:
    v = sitl_rig.vehicle
    await v.wait_ready(timeout_s=30.0)
    sitl_rig.faults.drop_acks()  # the relay removes PX4's COMMAND_ACKs
    with pytest.raises(VehicleTimeout) as ei:
        await v.hold(timeout_s=10.0)
    assert ei.value.result == "TIMEOUT"
    sitl_rig.faults.restore_acks()
    await v.hold()
