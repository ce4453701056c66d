"""Trajectory unit and property tests: limits never exceeded, exact arrival, monotone progress,
synchronised axes, pause/resume on the same path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tiltx_mission.manipulator.trajectory import (
    AxisLimits,
    LinePath,
    SampledPath,
    Trajectory,
    brake,
    shortest_phi,
    trapezoid,
)
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

LIMITS = AxisLimits.from_profile(default_profile())

config = st.tuples(
    st.floats(0.0, math.pi / 2),
    st.floats(0.0, 0.075),
    st.floats(-7.5, 7.5),
    st.floats(-math.pi, math.pi),
)


def _derivatives(traj: Trajectory, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    ts = np.arange(traj.t0 - 5 * dt, traj.t_end + 5 * dt, dt)
    qs = np.array([traj.sample(float(t)).q for t in ts])
    ss = np.array([traj.sample(float(t)).s for t in ts])
    v = np.diff(qs, axis=0) / dt
    a = np.diff(qs, 2, axis=0) / (dt * dt)
    return ts, qs, v, a, ss


def test_limits_from_profile_are_si() -> None:
    lim = default_profile().limits
    assert LIMITS.velocity[0] == math.radians(lim.tilt_speed_deg_s)
    assert LIMITS.velocity[1] == lim.extension_speed_mm_s / 1000
    assert LIMITS.acceleration[2] == lim.curvature_accel_per_m_s2
    half = AxisLimits.from_profile(default_profile(), 0.5)
    assert half.velocity[3] == 0.5 * LIMITS.velocity[3]


@settings(max_examples=60, deadline=None)
@given(a=config, b=config, t0=st.floats(0, 100), factor=st.floats(0.1, 1.0))
def test_line_trajectory_respects_limits_and_ends_at_goal(a, b, t0, factor) -> None:
    limits = AxisLimits.from_profile(default_profile(), factor)
    traj = Trajectory(LinePath(a, b), limits, t0)
    # starts at the start, ends exactly at the goal and stays there
    assert np.allclose(traj.sample(t0).q, np.asarray(a), rtol=0, atol=1e-11)
    end = traj.sample(traj.t_end)
    assert end.done and end.s == 1.0
    assert np.array_equal(end.q, np.asarray(b))
    assert np.array_equal(traj.sample(traj.t_end + 10).q, np.asarray(b))
    dt = max(traj.duration / 400, 1e-4)
    _, qs, v, acc, ss = _derivatives(traj, dt)
    # never faster than the limits (finite differences; 1 % for discretisation)
    assert np.all(np.abs(v) <= limits.v * 1.01 + 1e-12)
    # acceleration: second differences straddling a corner of the trapezoid smear the jump over one
    # step; bounded by the limit anyway since a is piecewise constant
    assert np.all(np.abs(acc) <= limits.a * 1.01 + 1e-9)
    # monotone progress
    assert np.all(np.diff(ss) >= -1e-15)
    # synchronised: every sample is on the straight line (same fraction on every axis)
    delta = np.asarray(b) - np.asarray(a)
    expect = np.asarray(a) + ss[:, None] * delta
    assert np.allclose(qs, expect, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(a=config, b=config)
def test_duration_is_bounded_by_the_slowest_axis(a, b) -> None:
    # One straight line in configuration space with one timing law: the move cannot be faster than
    # the slowest axis on its own, and the timing law saturates some axis' acceleration and some
    # axis' speed bound (no slack given away).
    traj = Trajectory(LinePath(a, b), LIMITS, 0.0)
    d = np.abs(np.asarray(b) - np.asarray(a))
    d = np.where(d > 1e-12, d, 0.0)  # the "not moving" threshold of time_limits

    def axis_time(dist: float, v: float, amax: float) -> float:
        if dist == 0:
            return 0.0
        if dist <= v * v / amax:
            return 2 * math.sqrt(dist / amax)
        return dist / v + v / amax

    longest = max(axis_time(d[i], LIMITS.v[i], LIMITS.a[i]) for i in range(4))
    assert traj.duration >= longest * (1 - 1e-9)
    if d.any():
        assert math.isclose(max(d * traj.as_ / LIMITS.a), 1.0, rel_tol=1e-9)
        assert math.isclose(max(d * traj.vs / LIMITS.v), 1.0, rel_tol=1e-9)


def test_zero_length_move_is_done_at_once() -> None:
    q = (0.3, 0.01, 1.0, 0.5)
    traj = Trajectory(LinePath(q, q), LIMITS, 5.0)
    assert traj.duration == 0.0
    assert traj.sample(5.0).done


@settings(max_examples=80, deadline=None)
@given(
    s0=st.floats(0, 0.9),
    vmax=st.floats(0.05, 5),
    amax=st.floats(0.05, 20),
    v0_frac=st.floats(0, 1),
)
def test_trapezoid_from_moving_state(s0, vmax, amax, v0_frac) -> None:
    d = 1.0 - s0
    v0 = min(vmax, math.sqrt(2 * amax * d)) * v0_frac  # a feasible initial speed
    law = trapezoid(0.0, s0, v0, 1.0, vmax, amax)
    assert law.sample(0.0)[0] == s0
    assert law.sample(law.t_end)[0] == 1.0
    ts = np.linspace(0, law.t_end, 500)
    ss = np.array([law.sample(float(t))[0] for t in ts])
    vs = np.array([law.sample(float(t))[1] for t in ts])
    assert np.all(np.diff(ss) >= -1e-12)
    assert np.all(ss <= 1.0 + 1e-12)
    assert np.all(vs <= vmax * (1 + 1e-9))
    assert np.all(vs >= -1e-9)


def test_brake_stops_at_the_stopping_distance() -> None:
    law = brake(1.0, 0.2, 0.5, 2.0)
    assert math.isclose(law.t_end, 1.25)
    assert math.isclose(law.s_end, 0.2 + 0.5**2 / 4)
    assert law.sample(10.0)[1] == 0.0


@settings(max_examples=40, deadline=None)
@given(a=config, b=config, pause_frac=st.floats(0.0, 1.0), hold=st.floats(0.0, 3.0))
def test_pause_stops_on_the_path_and_resume_reaches_the_goal(a, b, pause_frac, hold) -> None:
    traj = Trajectory(LinePath(a, b), LIMITS, 0.0)
    tp = pause_frac * traj.duration
    traj.pause(tp)
    t_stop = traj.t_end
    stopped = traj.sample(t_stop)
    assert stopped.stopped and not stopped.done and stopped.s_dot == 0.0
    # holds while paused
    assert np.array_equal(traj.sample(t_stop + hold).q, stopped.q)
    # the stop is on the line, no further than the goal
    assert 0.0 <= stopped.s <= 1.0
    traj.resume(t_stop + hold)
    dt = max(traj.duration / 400, 1e-4)
    _, _, v, _, ss = _derivatives(traj, dt)
    assert np.all(np.abs(v) <= LIMITS.v * 1.01 + 1e-12)
    assert np.all(np.diff(ss) >= -1e-15)
    end = traj.sample(traj.t_end)
    assert end.done and np.array_equal(end.q, np.asarray(b))


def test_resume_while_still_braking_keeps_speed_continuous() -> None:
    traj = Trajectory(LinePath((0, 0, 0, 0), (math.radians(60), 0, 0, 0)), LIMITS, 0.0)
    traj.pause(2.0)
    before = traj.sample(2.2)
    traj.resume(2.2)
    after = traj.sample(2.2)
    assert math.isclose(before.s, after.s) and math.isclose(before.s_dot, after.s_dot)
    assert traj.sample(traj.t_end).done


def test_sampled_path_curvature_is_accounted_for() -> None:
    # a circular arc in (kappa, phi): q'' is non-zero, so the timing law must use less of the
    # speed than a straight line of the same chord
    def f(s: float) -> np.ndarray:
        return np.array([0.5, 0.02, 3.0 + math.sin(math.pi * s), math.pi * s])

    path = SampledPath(f, n=200)
    assert np.allclose(path.goal, f(1.0))
    traj = Trajectory(path, LIMITS, 0.0)
    dt = traj.duration / 500
    _, _, v, acc, ss = _derivatives(traj, dt)
    assert np.all(np.abs(v) <= LIMITS.v * 1.01)
    assert np.all(np.abs(acc) <= LIMITS.a * 1.05)
    assert np.all(np.diff(ss) >= -1e-15)


def test_shortest_phi() -> None:
    assert math.isclose(shortest_phi(0.1, 2 * math.pi - 0.1), -0.1)
    assert math.isclose(shortest_phi(3.0, -3.0), 2 * math.pi - 3.0)
    assert shortest_phi(1.0, 1.5) == 1.5


def _ik_line() -> SampledPath:
    from tiltx_mission.kinematics.model import ArmModel
    from tiltx_mission.manipulator.insertion import cartesian_line

    model = ArmModel(default_profile())
    start = np.array([math.radians(30), 0.02, 2.0, 0.3])
    tip = np.asarray(model.tip_position_u(*start), dtype=float)
    return cartesian_line(model, 1e-4, start, tip, tip + 0.01 * np.array([0.6, 0.0, -0.8]), float(start[0]))


def test_a_prefetched_ik_line_gives_each_point_its_own_solution() -> None:
    # A batch of ticks on an IK path is solved in one f_batch call (Path.prefetch): each point
    # the ticks then ask for is exactly what the point-by-point solve gives, served once from
    # the batch (the point-by-point solve is not called for it).
    path = _ik_line()
    ss = [0.1, 0.2, 0.3, 0.4, 0.5]
    expected = {s: path.f(s) for s in ss}
    path.prefetch(ss)
    solve = path.f

    def no_solve(s: float) -> np.ndarray:
        raise AssertionError(f"solved {s} point by point")

    path.f = no_solve
    for s in ss:
        assert np.array_equal(path.at(s), expected[s])
    with pytest.raises(AssertionError, match="point by point"):
        path.at(0.1)  # served once
    path.f = solve
    path.prefetch([0.6, 1.0, 0.0])  # the ends are start and goal; one point is no batch
    assert np.array_equal(path.at(0.6), solve(0.6))
    assert np.array_equal(path.at(1.0), path.goal)


def test_a_braking_trajectory_on_an_ik_line_is_served_from_its_batch() -> None:
    # A trajectory braking to rest on an IK path (an operator pause, the emergency retract's
    # brake) prefetches its ticks as a moving one does, its point of rest included; at rest the
    # same point is asked every tick and solved once.
    path = _ik_line()
    traj = Trajectory(path, LIMITS, 0.0)
    t_brake = 0.4 * traj.duration
    traj.pause(t_brake)
    ts = [t_brake + k * 0.02 for k in range(1, 40)]
    assert ts[-1] > traj.t_end, "the batch reaches the brake's end"
    expected = [path.f(min(max(traj.law.sample(min(t, traj.t_end))[0], 0.0), 1.0)) for t in ts]
    traj.prefetch(ts)
    solve = path.f
    solved: list[float] = []

    def counted(s: float) -> np.ndarray:
        solved.append(s)
        return solve(s)

    path.f = counted
    got = [traj.sample(t).q for t in ts]
    assert solved == []
    np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-9)  # (the batch's solve, to its last bits)
    for k in range(5):  # resting: the same point again, not solved again
        assert np.array_equal(traj.sample(traj.t_end + 0.01 * k).q, got[-1])
    assert solved == []


def test_a_prefetch_that_fails_keeps_nothing() -> None:
    # A batch that fails (a point beyond the reach) keeps nothing: the ticks solve point by
    # point, so the failure comes at the tick it belongs to.
    from tiltx_mission.errors import LimitError

    line = _ik_line()
    armed = [False]
    solved: list[float] = []

    def f(s: float) -> np.ndarray:
        solved.append(s)
        return line.f(s)

    def f_batch(ss: np.ndarray) -> np.ndarray:
        if armed[0]:
            raise LimitError("the straight line leaves the reachable workspace")
        return np.array([line.f(float(s)) if s > 0 else line.start for s in ss])

    path = SampledPath(f, n=20, f_batch=f_batch)
    armed[0] = True
    path.prefetch([0.1, 0.2, 0.3])
    assert np.array_equal(path.at(0.2), line.f(0.2))
    assert solved == [0.2]  # solved on the spot: nothing was kept from the failed batch
