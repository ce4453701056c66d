"""The shipped mocap missions through the vision bridge on the built-in simulated vehicle (issue
#24): the default dry run needs no flag — a mocap stand-in serves the simulated vehicle's ground
truth as NatNet, the vehicle's external-vision part sends it to the simulated PX4 (real MAVSDK over
UDP), which fuses it with GPS off — and preflight refuses what PX4 does not fuse, naming the
parameter. A tracking loss during the insertion is the positioning_lost failsafe."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from supervisor_helpers import run_mission

from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.mocap.hold_figures import hold_figures
from tiltx_mission.vehicle.sim import SimVehicle

ROOT = Path(__file__).resolve().parents[2]
WALL = ROOT / "missions" / "wall_inspection.yaml"
SLICE = ROOT / "missions" / "slice_cycle_flight.yaml"
WALL_GPS = ROOT / "tests" / "sitl" / "missions" / "wall_inspection_gps.yaml"
EXIT_FAILSAFE, EXIT_STEP_FAILED = 4, 5


# serial: whole missions at --time-scale 10 with the stand-in and the bridge in the run's process; a
# loaded machine (load 8, other suites beside it) lost the tilt servo's tracking there, as the other
# scale-10 runs do: it runs alone (tests/run_suite.sh).
@pytest.mark.serial
@pytest.mark.parametrize("mission", [WALL, SLICE], ids=["wall_inspection", "slice_cycle_flight"])
def test_the_shipped_mocap_missions_fly_through_the_bridge(tmp_path: Path, mission: Path) -> None:
    r = run_mission(tmp_path, mission, "--time-scale", "10")
    assert r.code == 0, r.stdout + r.stderr
    assert "external vision: mocap stand-in" in r.stdout
    kinds = r.kinds()
    assert "vision_tracking" in kinds and "positioning_ok" in kinds
    assert "vision_tracking_lost" not in kinds
    # the bridge's figures are in the state records: it sent PX4 the vehicle's pose throughout
    vision = [s.msg.vision for s in r.records("/vehicle/state") if s.msg.vision is not None]
    assert vision and all(v.state == "tracking" for v in vision[len(vision) // 10 :])
    assert min(v.rate_hz for v in vision[len(vision) // 10 :]) > 20
    figures = hold_figures(r.log)
    assert figures is not None and figures.max_m <= 0.15, figures
    report = audit_file(r.log)
    assert not report.violations, report.format()


def test_a_tracking_loss_during_the_insertion_is_positioning_lost(tmp_path: Path) -> None:
    r = run_mission(tmp_path, WALL, "--time-scale", "5", "--fault", "mocap-occlude@step=insert+1")
    assert r.code == EXIT_FAILSAFE, r.stdout + r.stderr
    events = r.events()
    lost = next(e for e in events if e.kind == "vision_tracking_lost")
    decisions = [x.msg for x in r.records("/safety/decisions")]
    assert decisions[0].rule == "positioning_lost", decisions
    assert decisions[0].actions[0].value == "retract_arm" and "motion capture lost the vehicle" in decisions[0].reason
    assert decisions[0].t_s >= lost.t_s
    retracted = next(e for e in events if e.kind == "failsafe_retract_done")
    commands = [e for e in events if e.kind == "vehicle_command" and e.t_s > decisions[0].t_s]
    assert all(e.t_s >= retracted.t_s and e.data["failsafe"] is True for e in commands), commands
    # PX4 (the simulated one) loses its estimate after EKF2_NOAID_TOUT without vision and lands
    # on its own, maybe before our land (then not sent): that is PX4's failsafe, not a pilot's
    px4 = [e for e in events if e.kind == "mode_changed_by_vehicle" and e.data.get("reason") == "failsafe"]
    assert px4 or [e.data["command"] for e in commands] == ["land"], (px4, commands)
    assert not [d for d in decisions if d.rule == "pilot_takeover"], decisions
    report = audit_file(r.log)
    assert not report.violations, report.format()
    assert report.rules["positioning_lost"].status == "pass", report.format()


def _run_on(tmp_path: Path, sim: SimVehicle, port: int, mission: Path) -> tuple[int, str, list]:  # type: ignore[type-arg]
    with sim:
        r = run_mission(
            tmp_path, mission, "--vehicle", f"udpin://127.0.0.1:{port}", "--confirm-real-hardware",
            "--system-id", str(sim.system_id), timeout=120,
        )  # fmt: skip
    return r.code, r.stdout + r.stderr, r.events()


def test_a_mocap_mission_on_a_px4_that_does_not_fuse_vision_is_refused_at_preflight(
    tmp_path: Path, udp_port: int
) -> None:
    """The issue's first try, on a GPS-configured PX4 (the simulated one with PX4's defaults)."""
    sim = SimVehicle([f"udpout://127.0.0.1:{udp_port}"], system_id=31)
    code, out, events = _run_on(tmp_path, sim, udp_port, WALL)
    assert code == EXIT_STEP_FAILED, out
    assert "EKF2_EV_CTRL is 0" in out and "wanted 11" in out, out
    start = next(e for e in events if e.kind == "step_started" and e.data.get("kind") == "preflight")
    failed = next(e for e in events if e.kind == "step_failed")
    assert failed.t_s - start.t_s < 10.0
    assert "vehicle_command" not in [e.kind for e in events]  # nothing armed


def test_a_gps_mission_on_a_vehicle_without_a_fix_is_refused_at_preflight(tmp_path: Path, udp_port: int) -> None:
    sim = SimVehicle([f"udpout://127.0.0.1:{udp_port}"], system_id=32)
    sim.set_gps(False)
    code, out, events = _run_on(tmp_path, sim, udp_port, WALL_GPS)
    assert code == EXIT_STEP_FAILED, out
    assert "GPS fix NO_FIX: a gps mission needs a 3D fix" in out, out
    start = next(e for e in events if e.kind == "step_started" and e.data.get("kind") == "preflight")
    failed = next(e for e in events if e.kind == "step_failed")
    assert failed.t_s - start.t_s < 10.0


async def test_check_positioning_names_each_parameter_its_value_and_the_wanted_one(udp_port: int) -> None:
    """On the Vehicle (real MAVSDK over UDP to the simulated PX4): a mocap check of a GPS PX4, a
    GPS check of an EV PX4, and a mocap check of an EV PX4 that is fed no vision."""
    from tiltx_mission.vehicle import Vehicle
    from tiltx_mission.vehicle.link import PositioningMismatch

    ev = {"EKF2_EV_CTRL": 11, "EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3}
    for params, positioning, wanted in (
        ({}, "mocap-vision", [("EKF2_EV_CTRL", 0.0, "11"), ("EKF2_HGT_REF", 1.0, "3"), ("EKF2_GPS_CTRL", 7.0, "0")]),
        (ev, "gps", [("EKF2_GPS_CTRL", 0.0, "7")]),
    ):
        with SimVehicle([f"udpout://127.0.0.1:{udp_port}"], system_id=33, params=params):
            v = await Vehicle.connect(f"udpin://127.0.0.1:{udp_port}", system_id=33)
            try:
                t0 = time.monotonic()
                with pytest.raises(PositioningMismatch) as exc:
                    await v.check_positioning(positioning)
                assert time.monotonic() - t0 < 10.0
                assert [(f.parameter, f.value, f.wanted) for f in exc.value.findings] == wanted
            finally:
                await v.close()
    with SimVehicle([f"udpout://127.0.0.1:{udp_port}"], system_id=34, params=ev):
        v = await Vehicle.connect(f"udpin://127.0.0.1:{udp_port}", system_id=34)
        try:
            with pytest.raises(PositioningMismatch, match="no horizontal position"):
                await v.check_positioning("mocap-vision", timeout_s=2.0)  # the parameters are right: no EV comes
        finally:
            await v.close()
