"""The simulated vehicle's POSCTL stick model and the simulated pilot (issue #25): the stick model
alone (pure, time passed in), the pilot closed around it on the point-mass dynamics (pure: a
fake clock, no sockets), and MANUAL_CONTROL over MAVLink setting the simulated vehicle's sticks."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from tiltx_mission.messages import FlightMode, GuidanceCue
from tiltx_mission.mission.guidance import guide
from tiltx_mission.vehicle.sim.dynamics import PointMass
from tiltx_mission.vehicle.sim.pilot import PilotController, PilotSkill
from tiltx_mission.vehicle.sim.pilot_sticks import CENTRED, StickModel, Sticks

DT = 0.01


def test_centred_sticks_lock_the_position_where_the_vehicle_stops() -> None:
    m = StickModel()
    sp = m.setpoint(FlightMode.posctl, CENTRED, (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), 0.0, DT)
    assert sp.position == pytest.approx((1.0 + 0.5 * 0.6, 2.0, -3.0 + 0.0))
    # the lock stays where it was taken
    sp2 = m.setpoint(FlightMode.posctl, CENTRED, (1.4, 2.1, -3.0), (0.0, 0.0, 0.0), 0.0, DT)
    assert sp2.position == sp.position


@pytest.mark.parametrize(("yaw_deg", "north", "east"), [(0, 1, 0), (90, 0, 1), (180, -1, 0), (-90, 0, -1)])
def test_pitch_forward_flies_the_heading(yaw_deg: float, north: float, east: float) -> None:
    sp = StickModel().setpoint(FlightMode.posctl, Sticks(x=0.5), (0, 0, -2), (0, 0, 0), math.radians(yaw_deg), DT)
    assert sp.position[0] is None and sp.position[1] is None  # no lock while deflected
    v = sp.velocity
    speed = math.hypot(v[0], v[1])
    assert speed > 0.5
    assert (v[0] / speed, v[1] / speed) == pytest.approx((north, east), abs=1e-9)


def test_roll_right_is_right_of_the_heading() -> None:
    sp = StickModel().setpoint(FlightMode.posctl, Sticks(y=0.5), (0, 0, -2), (0, 0, 0), math.radians(90), DT)
    assert sp.velocity[0] < -0.5 and abs(sp.velocity[1]) < 1e-9  # facing east, right is south


def test_throttle_climbs_and_descends_and_the_deadzone_holds() -> None:
    m = StickModel()
    up = m.setpoint(FlightMode.posctl, Sticks(z=1.0), (0, 0, -2), (0, 0, 0), 0.0, DT)
    assert up.position[2] is None and up.velocity[2] == pytest.approx(-3.0)  # MPC_Z_VEL_MAX_UP
    down = m.setpoint(FlightMode.posctl, Sticks(z=0.0), (0, 0, -2), (0, 0, 0), 0.0, DT)
    assert down.velocity[2] == pytest.approx(1.5)  # MPC_Z_VEL_MAX_DN
    assert m.descending(Sticks(z=0.3)) and not m.descending(Sticks(z=0.49))
    small = StickModel().setpoint(FlightMode.posctl, Sticks(x=0.05, y=-0.08, z=0.53), (0, 0, -2), (0, 0, 0), 0, DT)
    assert small.position == pytest.approx((0.0, 0.0, -2.0))  # inside MPC_HOLD_DZ: held


def test_yaw_stick_turns_and_centred_holds_the_heading() -> None:
    m = StickModel()
    for _ in range(100):  # 1 s at full right yaw: 150 deg/s
        sp = m.setpoint(FlightMode.posctl, Sticks(r=1.0), (0, 0, -2), (0, 0, 0), 0.0, DT)
    assert sp.yaw == pytest.approx(math.radians(150.0) - math.pi * 2 * (math.radians(150) > math.pi), abs=1e-6)
    held = m.setpoint(FlightMode.posctl, CENTRED, (0, 0, -2), (0, 0, 0), 0.3, DT).yaw
    assert held == pytest.approx(sp.yaw)


def test_altctl_has_no_horizontal_lock() -> None:
    sp = StickModel().setpoint(FlightMode.altctl, CENTRED, (1, 1, -2), (0.3, 0, 0), 0.0, DT)
    assert sp.position[0] is None and sp.position[2] == pytest.approx(-2.0)


def _fly(pilot: PilotController, body: PointMass, hover: tuple[float, float, float], yaw_target: float, t_end: float,
         tol: float = 0.15) -> list[tuple[float, float, bool]]:  # fmt: skip
    """Close the loop on the pure parts: guidance → pilot → sticks → stick model → dynamics.
    Returns (t, distance, within) at 10 Hz."""
    sticks_model = StickModel()
    out = []
    sticks = CENTRED
    t = 0.0
    while t < t_end:
        if round(t / DT) % 10 == 0:  # the guidance at 10 Hz, as the supervisor publishes it
            g = guide(t, body.position, body.yaw, hover, yaw_target, tolerance_m=tol,
                      yaw_tolerance_rad=math.radians(10))  # fmt: skip
            pilot.see(t, g)
            sticks = pilot.update(t, armed=True, in_air=True, mode=FlightMode.posctl).sticks
            out.append((t, g.distance_m or 0.0, g.within_tolerance))
        body.step(DT, sticks_model.setpoint(FlightMode.posctl, sticks, body.position, body.velocity, body.yaw, DT))
        t += DT
    return out


def test_simulated_pilot_flies_to_the_hover_point_and_holds() -> None:
    """The wall mission's numbers: the hover is stable by its hold rule (within 0.15 m, below
    0.15 m/s for 3 s) within half a minute, and from then on the pilot stays inside the drift
    tolerance (0.25 m), inside the hold tolerance nearly all the time."""
    from tiltx_mission.vehicle import HoldMonitor

    hover = (3.6, 1.0, -2.1)
    body = PointMass(position=[0.0, 0.0, -2.0], gust_accel_m_s2=0.05, seed=3)
    pilot = PilotController(seed=1)
    trace = _fly(pilot, body, hover, math.radians(30.0), 30.0)
    mon = HoldMonitor(0.15, 0.15, 3.0)
    # (re-judge the trace: positions are not kept, so fly on and judge live)
    stable_at = None
    t = 30.0
    sticks_model = StickModel()
    dists = []
    while t < 90.0:
        g = guide(t, body.position, body.yaw, hover, math.radians(30.0), tolerance_m=0.15,
                  yaw_tolerance_rad=math.radians(10))  # fmt: skip
        pilot.see(t, g)
        sticks = pilot.update(t, armed=True, in_air=True, mode=FlightMode.posctl).sticks
        for _ in range(10):
            body.step(DT, sticks_model.setpoint(FlightMode.posctl, sticks, body.position, body.velocity, body.yaw, DT))
        t += 0.1
        if stable_at is None:
            if mon.update(t, body.position, body.velocity, hover):
                stable_at = t
        else:
            dists.append(math.dist(body.position, hover))
    assert any(w for _t, _d, w in trace) and stable_at is not None and stable_at < 60.0, stable_at
    assert max(dists) < 0.25, max(dists)
    assert sum(d < 0.15 for d in dists) / len(dists) > 0.95
    assert abs(((body.yaw - math.radians(30.0)) + math.pi) % (2 * math.pi) - math.pi) < math.radians(10)


@pytest.mark.parametrize("seed", range(12))
def test_the_pilots_stable_hover_stays_inside_the_hold_tolerance(seed: int) -> None:
    """Once the hover is stable by the wall mission's hold rule the pilot keeps it inside the hold
    tolerance (0.15 m) for a minute and a half of turbulence, at every seed (the piloted missions
    assert HOLD HERE throughout the arm's moves). The law before — hand noise on let-go sticks,
    corrections in the deadzone, the offset judged where the vehicle is — left it at 0.18-0.24 m
    at some of these seeds."""
    from tiltx_mission.vehicle import HoldMonitor

    hover = (3.6, 1.0, -2.1)
    body = PointMass(position=[0.0, 0.0, -2.0], gust_accel_m_s2=0.05, seed=seed)
    pilot = PilotController(seed=seed + 100)
    sticks_model = StickModel()
    mon = HoldMonitor(0.15, 0.15, 3.0)
    stable_at = None
    dists = []
    t = 0.0
    while t < 120.0:  # the pilot at 20 Hz on a 10 Hz guidance, as `run --sim-pilot` flies it
        if round(t / 0.05) % 2 == 0:
            pilot.see(t, guide(t, body.position, body.yaw, hover, 0.0, tolerance_m=0.15,
                               yaw_tolerance_rad=math.radians(10)))  # fmt: skip
        sticks = pilot.update(t, armed=True, in_air=True, mode=FlightMode.posctl).sticks
        for _ in range(5):
            body.step(DT, sticks_model.setpoint(FlightMode.posctl, sticks, body.position, body.velocity, body.yaw, DT))
        t += 0.05
        if stable_at is None:
            stable_at = t if mon.update(t, body.position, body.velocity, hover) else None
        else:
            dists.append(math.dist(body.position, hover))
    assert stable_at is not None and stable_at < 30.0, stable_at
    assert max(dists) < 0.15, max(dists)


def test_a_let_go_stick_is_centred_and_a_pushed_one_stays_past_the_deadzone() -> None:
    p = PilotController(skill=PilotSkill(noise=0.5, latency_s=0.0), seed=4)  # a very shaky hand
    p.update(0.0, armed=True, in_air=True, mode=FlightMode.posctl)
    for k in range(1, 50):
        p.update(k * 0.05, armed=True, in_air=True, mode=FlightMode.posctl)  # steps the hand's noise
        s = p._noisy(0.0, 0.12, 0.5, -0.15)
        assert s.x == 0.0 and s.z == 0.5  # let go: centred
        assert s.y > p.sp.hold_dz and s.r < -p.sp.hold_dz  # pushed: never back inside MPC_HOLD_DZ


def test_the_pilot_reacts_after_the_latency() -> None:
    body = PointMass(position=[0.0, 0.0, -2.0])
    trace = _fly(PilotController(skill=PilotSkill(latency_s=0.5, noise=0.0)), body, (2.0, 0.0, -2.0), 0.0, 0.45)
    assert body.velocity[0] == pytest.approx(0.0, abs=1e-9)  # nothing yet: the pilot has not seen it
    assert trace
    _fly(PilotController(skill=PilotSkill(latency_s=0.5, noise=0.0)), body, (2.0, 0.0, -2.0), 0.0, 1.5)
    assert body.velocity[0] > 0.1


def test_the_pilot_arms_after_switching_to_the_mode_and_lands_on_the_cue() -> None:
    p = PilotController(skill=PilotSkill(latency_s=0.0, noise=0.0))
    take_off = guide(0.0, (0, 0, 0), 0.0, (0, 0, -2.0), None, tolerance_m=0.2, yaw_tolerance_rad=0.1)
    take_off = take_off.model_copy(update={"cue": GuidanceCue.take_off})
    p.see(0.0, take_off)
    a = p.update(0.0, armed=False, in_air=False, mode=FlightMode.hold)
    assert a.mode == FlightMode.posctl and not a.arm
    a = p.update(0.1, armed=False, in_air=False, mode=FlightMode.posctl)
    assert a.arm and a.mode is None
    land = take_off.model_copy(update={"cue": GuidanceCue.land, "t_s": 1.0})
    p.see(1.0, land)
    a = p.update(1.0, armed=True, in_air=True, mode=FlightMode.posctl)
    assert a.sticks.z < 0.3 and a.sticks.x == 0 and a.sticks.y == 0
    a = p.update(2.0, armed=False, in_air=False, mode=FlightMode.posctl)
    assert p.landed and a.sticks == CENTRED


@pytest.mark.slow
def test_manual_control_over_mavlink_sets_the_sticks() -> None:
    sys.path.insert(0, str(Path(__file__).parents[1] / "sitl"))
    from mavgcs import MavlinkGcs
    from udp_relay import wait_until
    from vehicle_rig import free_port

    from tiltx_mission.vehicle.sim import SimVehicle

    port = free_port()
    sim = SimVehicle([f"udpin://127.0.0.1:{port}"], system_id=7).start()
    gcs = MavlinkGcs(f"udpout:127.0.0.1:{port}", 7).start()
    try:
        gcs.wait_heartbeat(10.0)
        gcs.sticks(x=400, y=-200, z=750, r=100)
        wait_until(lambda: sim.sticks != CENTRED, 10.0, "the sticks to reach the simulator")
        assert sim.sticks == Sticks(0.4, -0.2, 0.75, 0.1)
        gcs.release_sticks()  # no more MANUAL_CONTROL: centred after STICKS_STALE_S
        wait_until(lambda: sim.sticks == CENTRED, 10 * SimVehicle.STICKS_STALE_S, "stale sticks to be centred")
    finally:
        gcs.close()
        sim.stop()
