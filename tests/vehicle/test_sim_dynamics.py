"""The simulated vehicle's point-mass dynamics and position controller (pure, fixed steps)."""

from __future__ import annotations

import math

import pytest

from tiltx_mission.vehicle.sim.dynamics import PointMass, Setpoint, euler_to_quaternion

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

DT = 0.01


def fly(body: PointMass, sp: Setpoint | None, seconds: float) -> list[tuple[float, float, float]]:
    track = []
    for _ in range(round(seconds / DT)):
        body.step(DT, sp)
        track.append(tuple(body.position))
    return track  # type: ignore[return-value]


def test_reaches_and_holds_a_target_within_the_speed_limit() -> None:
    body = PointMass(position=[0.0, 0.0, -3.0])
    sp = Setpoint((20.0, 0.0, -3.0), v_xy_max=4.0)
    speeds = []
    for _ in range(round(15.0 / DT)):
        body.step(DT, sp)
        speeds.append(math.hypot(body.velocity[0], body.velocity[1]))
    assert max(speeds) <= 4.0 * 1.05
    assert math.dist(body.position, (20.0, 0.0, -3.0)) < 0.05
    assert math.hypot(*body.velocity) < 0.05


def test_climb_rate_limited() -> None:
    body = PointMass()
    sp = Setpoint((0.0, 0.0, -10.0), v_up_max=1.5)
    fly(body, sp, 2.0)
    assert -body.velocity[2] <= 1.5 * 1.05
    fly(body, sp, 15.0)
    assert body.position[2] == pytest.approx(-10.0, abs=0.05)


def test_a_push_displaces_then_the_integrator_recovers() -> None:
    body = PointMass(position=[0.0, 0.0, -3.0])
    sp = Setpoint((0.0, 0.0, -3.0))
    body.force_ned_n = (4.0, 0.0, 0.0)  # 2 m/s² on 2 kg
    track = fly(body, sp, 20.0)
    peak = max(p[0] for p in track)
    assert peak > 0.3  # hold accuracy is not perfect under a push
    assert abs(track[-1][0]) < 0.05  # ... but the velocity integrator rejects a steady force


def test_gusts_make_the_hold_imperfect_but_bounded_and_reproducible() -> None:
    def run(seed: int) -> list[tuple[float, float, float]]:
        body = PointMass(position=[0.0, 0.0, -3.0], gust_accel_m_s2=0.3, seed=seed)
        return fly(body, Setpoint((0.0, 0.0, -3.0)), 30.0)

    a = run(1)
    err = [math.dist(p, (0.0, 0.0, -3.0)) for p in a]
    assert 0.005 < max(err) < 0.5
    assert run(1) == a and run(2) != a


def test_disarmed_on_the_ground_stays_put_and_falls_in_the_air() -> None:
    body = PointMass()
    fly(body, None, 1.0)
    assert body.position == [0.0, 0.0, 0.0]
    body = PointMass(position=[0.0, 0.0, -5.0])
    fly(body, None, 2.0)
    assert body.position[2] == 0.0  # fell to the ground


def test_yaw_rate_limited_and_quaternion_convention() -> None:
    body = PointMass(position=[0.0, 0.0, -3.0])
    sp = Setpoint((0.0, 0.0, -3.0), yaw=math.pi / 2)
    fly(body, sp, 0.5)
    assert body.yaw <= math.radians(60.0) * 0.5 + 1e-6
    fly(body, sp, 5.0)
    assert body.yaw == pytest.approx(math.pi / 2, abs=1e-3)
    w, x, y, z = euler_to_quaternion(0.0, 0.0, math.pi / 2)
    assert (w, x, y, z) == pytest.approx((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))
    # Accelerating north pitches the nose down (negative pitch, FRD).
    body = PointMass(position=[0.0, 0.0, -3.0])
    body.step(DT, Setpoint((10.0, 0.0, -3.0)))
    roll, pitch, _ = body.attitude()
    assert pitch < 0 and abs(roll) < 1e-9
