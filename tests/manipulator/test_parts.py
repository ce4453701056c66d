"""The controller's parts on their own, without servos or a loop (issue #23): the maps, the fault
monitor, the tracking judgement's free functions, the planner and a running move."""

from __future__ import annotations

import asyncio
import collections
import math

import numpy as np
import pytest

from tiltx_mission.errors import LimitError
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.manipulator.faults import FaultMonitor, reading_fault, servo_problem
from tiltx_mission.manipulator.maps import RAD_PER_TICK, ArmMaps, as_config
from tiltx_mission.manipulator.planning import MovePlanner
from tiltx_mission.manipulator.streaming import ActiveMove
from tiltx_mission.manipulator.tracking import stop_check, tracking_reference
from tiltx_mission.profile import SERVO_ROLES, default_profile
from tiltx_mission.servo.bus import BusError, ServoReading

pytestmark = pytest.mark.compute

PROFILE = default_profile()
MODEL = ArmModel(PROFILE)
MAPS = ArmMaps.from_profile(PROFILE, MODEL)


def reading(sid: int, pos: float = 0.0, **kw: object) -> ServoReading:
    fields: dict[str, object] = {
        "id": sid,
        "t_s": 0.0,
        "position_rad": pos,
        "velocity_rad_s": 0.0,
        "current_a": 0.0,
        "temperature_c": 30.0,
        "voltage_v": 5.0,
        "hardware_error": 0,
        "alert": False,
        "moving": False,
        "torque_enabled": True,
    }
    fields.update(kw)
    return ServoReading(**fields)  # type: ignore[arg-type]


def planner() -> MovePlanner:
    return MovePlanner(
        MAPS,
        PROFILE,
        period_s=0.01,
        motor_speed_cap_rad_s=0.9 * np.where(MAPS.motor_vmax_rad_s > 0, MAPS.motor_vmax_rad_s, 10.0),
        motor_accel_cap_rad_s2=0.9 * MAPS.motor_amax_rad_s2,
        ik_tolerance_m=1e-3,
    )


def test_the_maps_apply_each_axis_direction_and_zero_offset_and_invert() -> None:
    servos = PROFILE.servos
    motors = np.array([0.1, -0.2, 0.3, 1.0, -2.0])
    d = np.array([servos.axis(r).direction for r in SERVO_ROLES], dtype=float)
    off = np.array([servos.axis(r).zero_offset_ticks for r in SERVO_ROLES], dtype=float) * RAD_PER_TICK
    np.testing.assert_allclose(MAPS.to_bus(motors), d * motors + off, rtol=0, atol=1e-15)
    np.testing.assert_allclose(MAPS.from_bus(MAPS.to_bus(motors)), motors, rtol=0, atol=1e-12)
    q = np.array([math.radians(30), 0.02, 2.0, math.radians(40)])
    np.testing.assert_allclose(MAPS.motors_to_config(MAPS.config_to_motors(q)), q, atol=1e-9)
    with pytest.raises(ValueError):
        MAPS.direction[0] = 2.0  # a value: nobody changes it
    assert MAPS.names([servos.axis("tilt").id, 99]) == f"tilt (id {servos.axis('tilt').id}), id 99"


def test_a_reading_names_the_first_fault_and_torque_only_when_expected() -> None:
    ids = MAPS.ids
    ok = {i: reading(i) for i in ids}
    assert reading_fault(MAPS, ok, torque_expected=True) is None
    missing = {i: ok[i] for i in ids[1:]}
    assert reading_fault(MAPS, missing, torque_expected=True) == (
        "missing",
        f"servo(s) {MAPS.names([ids[0]])} not answering",
    )
    hw = dict(ok) | {ids[2]: reading(ids[2], hardware_error=0x20)}
    kind, reason = reading_fault(MAPS, hw, torque_expected=True) or ("", "")
    assert kind == "hardware" and "0x20 (overload)" in reason
    off = dict(ok) | {ids[1]: reading(ids[1], torque_enabled=False)}
    assert reading_fault(MAPS, off, torque_expected=False) is None  # at activation torque is still off
    assert (reading_fault(MAPS, off, torque_expected=True) or ("",))[0] == "torque"
    online = dict.fromkeys(ids, True) | {ids[4]: False}
    assert servo_problem(MAPS, ok, online, torque_expected=True) == f"servo {MAPS.names([ids[4]])} not answering"


def test_the_fault_monitor_enters_once_and_tells_after_its_state_shows_it() -> None:
    told: list[tuple[str, str, str | None]] = []
    fm = FaultMonitor(bus_error_ticks=3, listener=lambda k, r: told.append((k, r, fm.reason)))
    assert fm.enter("limit", "tilt above max")
    assert not fm.enter("tracking", "later")  # the first one counts
    assert (fm.kind, fm.reason, told) == ("limit", "tilt above max", [("limit", "tilt above max", "tilt above max")])
    fm.clear()
    assert not fm.active
    for _ in range(2):
        fm.bus_error(BusError("timeout"))
    assert not fm.active and fm.bus_errors == 2
    fm.bus_ok()
    for _ in range(3):
        fm.bus_error(BusError("timeout"))
    assert fm.kind == "bus" and "3 ticks in a row" in (fm.reason or "")


def test_the_tracking_reference_is_the_newest_goal_a_period_old() -> None:
    period = 0.01
    hist: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=4)
    fallback = np.full(5, 9.0)
    assert tracking_reference(hist, 1.0, period, fallback) is fallback
    for k in range(4):
        hist.append((1.0 + k * period, np.full(5, float(k))))
    # read at the last write's time: the goal before it had a period
    assert tracking_reference(hist, 1.0 + 3 * period, period, fallback)[0] == 2.0
    # a tick that came early (half a period after the one before): the one before that
    hist.append((1.0 + 3.5 * period, np.full(5, 4.0)))
    assert tracking_reference(hist, 1.0 + 3.5 * period, period, fallback)[0] == 2.0
    assert tracking_reference(hist, 1.0, period, fallback)[0] == 1.0  # none old enough: the oldest kept


def test_the_bus_threads_stop_check_stops_for_what_needs_acting_on() -> None:
    ids = MAPS.ids
    limit = math.radians(25)
    ref = [np.zeros(5)]
    replies: list[float] = []
    stop = stop_check(ids, limit, False, ref, ref, replies)
    assert not stop(0, {i: reading(i, 0.1) for i in ids})
    assert stop(0, {i: reading(i, 0.1) for i in ids} | {ids[0]: reading(ids[0], alert=True)})
    assert stop(0, {i: reading(i, 0.1) for i in ids} | {ids[3]: reading(ids[3], limit + 0.01)})
    assert stop(0, {i: reading(i) for i in ids[1:]})  # a servo missing
    assert len(replies) == 4
    # under a time scale a servo between the previous goal and the one before it is on its way
    scaled = stop_check(ids, limit, True, [np.zeros(5)], [np.full(5, 2.0)], replies)
    assert not scaled(0, {i: reading(i, 1.5) for i in ids})


def test_the_planner_checks_and_times_a_move_before_anything_moves() -> None:
    p = planner()
    start = as_config(MODEL.stowed)
    limits = p.limits(1.0)
    line = p.line(start, start + np.array([math.radians(40), 0.0, 0.0, 0.0]), limits)
    plan = p.plan("tilt", [line])
    (seg,) = plan.segments
    assert plan.name == "tilt" and seg.bounds is not None and seg.duration_est > 0
    assert line.bounds is None  # the segment given was not changed: the plan has its own
    too_far = p.line(start, start + np.array([math.radians(120), 0.0, 0.0, 0.0]), limits)
    with pytest.raises(LimitError, match=r"move 'tilt' rejected \(segment 2 of 2\): tilt"):
        p.plan("tilt", [line, too_far])
    with pytest.raises(LimitError, match="unreachable"):
        p.solve_tip((2.0, 0.0, 0.0), None, None)
    segs, q = p.back_out(start, limits, ())
    assert segs == [] and q is start


def test_a_running_move_hands_over_between_segments_and_pauses_on_its_path() -> None:
    p = planner()
    start = as_config(MODEL.stowed)
    limits = p.limits(1.0)
    mid = start + np.array([math.radians(10), 0.0, 0.0, 0.0])
    plan = p.plan("tilt", [p.line(start, mid, limits), p.line(mid, start, limits)])

    async def run() -> None:
        move = ActiveMove(plan, asyncio.get_running_loop().create_future())
        d0 = plan.segments[0].duration_est
        q, done, *_ = move.sample(0.0)
        np.testing.assert_array_equal(q, start)
        q, done, _, _, progress = move.sample(d0)  # the first segment ends: the second starts now
        assert move.index == 1 and not done and progress == pytest.approx(0.5)
        cp = move.checkpoint()
        move.pause(d0 + 0.01)
        q_p, _, _, at_rest, _ = move.sample(d0 + 5.0)
        assert at_rest and not np.array_equal(q_p, start)  # braked to a stop on the path
        move.resume(d0 + 5.0)
        q, done, _, _, progress = move.sample(d0 + 60.0)
        assert done and progress == 1.0
        np.testing.assert_array_equal(q, start)
        move.restore(cp)  # a tick that did not go out is put back
        assert move.index == 1

    asyncio.run(run())
