"""Simulator-only behaviour seen through the Vehicle: disturbances, ground truth, standalone CLI."""

from __future__ import annotations

import asyncio
import math
import subprocess
import sys

import pytest
from vehicle_rig import Rig, free_port, next_system_id
from vehicle_testlib import EventLog, take_off, wait_held

from tiltx_mission.cli import main
from tiltx_mission.vehicle import HoldMonitor, NotReady, Vehicle, VehicleLinkError
from tiltx_mission.vehicle.sim import SimVehicle


async def test_a_push_from_the_arm_breaks_the_hold_then_px4_recovers(sim_rig: Rig) -> None:
    v, sim = sim_rig.vehicle, sim_rig.sim
    assert sim is not None
    await take_off(v, 3.0)
    target = (0.0, 0.0, -3.0)
    await v.goto_ned(*target)
    await wait_held(v, target, tolerance_m=0.15, max_speed_m_s=0.2, duration_s=1.0)
    # The arm pushes the vehicle east with 3 N (1.5 m/s² on the 2 kg point mass).
    sim.set_disturbance(force_ned_n=(0.0, 3.0, 0.0))
    st = await v.wait_for(lambda s: s.position_ned_m is not None and s.position_ned_m[1] > 0.15, 10.0, "pushed east")
    assert st.position_ned_m is not None and st.position_ned_m[1] > 0.15
    hm = HoldMonitor(0.15, 0.2, 1.0)
    assert not hm.update(st.t_s, st.position_ned_m, st.velocity_ned_m_s, target)
    # PX4's (simulated) velocity integrator takes the steady push out again.
    await wait_held(v, target, tolerance_m=0.15, max_speed_m_s=0.2, duration_s=1.0, timeout_s=30.0)
    # Telemetry matches the simulator's ground truth.
    truth = sim.position_ned_m
    assert v.state.position_ned_m is not None and math.dist(v.state.position_ned_m, truth) < 0.3


def test_sim_vehicle_cli_rejects_bad_input_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, text in (
        (["sim-vehicle", "--mavlink", "udp://:14540"], "MAVLink URL"),
        (["sim-vehicle", "--fault", "gps-loss:soon"], "fault spec"),
        (["sim-vehicle", "--system-id", "0"], "--system-id"),
        (["sim-vehicle", "--time-scale", "0"], "--time-scale"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert text in err and "\n" not in err and "Traceback" not in err


async def test_standalone_sim_vehicle_serves_mavsdk() -> None:
    """`tiltx-mission sim-vehicle` in its own process, flown by a Vehicle."""
    port = free_port()
    sysid = next_system_id()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tiltx_mission",
            "sim-vehicle",
            "--mavlink",
            f"udpout://127.0.0.1:{port}",
            "--system-id",
            str(sysid),
            "--time-scale",
            "8",
            "--duration-s",
            "60",
            "--fault",
            "battery:0.5",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        v = await Vehicle.connect(f"udpin://127.0.0.1:{port}", timeout_s=20.0)
        try:
            st = await v.wait_ready(min_battery=0.3, timeout_s=20.0)
            assert v.system_id == sysid
            assert st.battery_remaining == pytest.approx(0.5, abs=0.01)
        finally:
            await v.close()
    finally:
        proc.terminate()
        out, _ = await asyncio.to_thread(proc.communicate, timeout=10)
    assert proc.returncode == 0, out
    assert f"system {sysid}" in out and "battery:0.5" in out


async def test_battery_drain_is_seen_and_px4_warns_the_ground_station_only(sim_rig: Rig) -> None:
    v, sim = sim_rig.vehicle, sim_rig.sim
    assert sim is not None
    log = EventLog(v)
    await v.wait_ready(timeout_s=20.0)
    await v.arm()
    sim.inject("battery-drain:0.1")  # 10 % of a full battery per simulated second while armed
    st = await v.wait_for(
        lambda s: s.battery_remaining is not None and s.battery_remaining < 0.15, 20.0, "battery below 15 %"
    )
    # PX4's "low battery" STATUSTEXT goes to links with a ground station (PX4 main,
    # streams/STATUSTEXT.hpp); our Vehicle is a companion computer: it reads the level, not the text
    await v.wait_for(lambda s: s.battery_remaining is not None and s.battery_remaining < 0.1, 10.0, "below 10 %")
    assert "status_text" not in log.kinds(), [e.message for e in log.of("status_text")]
    assert st.battery_voltage_v is not None and st.battery_voltage_v < 15.0
    await v.disarm()
    with pytest.raises(NotReady):
        await v.wait_ready(min_battery=0.3, timeout_s=5.0)


async def test_vehicle_connects_out_to_a_listening_vehicle() -> None:
    """MAVSDK's udpout:// to a vehicle that listens (as on PX4's 14580 port): the vehicle answers
    the address MAVSDK's heartbeats come from."""
    port = free_port()
    sim = SimVehicle([f"udpin://127.0.0.1:{port}"], system_id=next_system_id(), time_scale=8.0).start()
    try:
        v = await Vehicle.connect(f"udpout://127.0.0.1:{port}", timeout_s=15.0)
        try:
            await v.wait_ready(timeout_s=20.0)
            await v.arm()
            await v.disarm()
        finally:
            await v.close()
        with pytest.raises(VehicleLinkError):
            await v.arm()  # closed
    finally:
        sim.stop()
