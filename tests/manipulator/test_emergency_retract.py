"""The failsafe's emergency retract: its first goal is the very next bus batch after the call —
the brake on the path of the move under way, already checked — and the way back is planned and
checked only after that goal is on the bus; a way back that fails its check is never sent (the
arm brakes to rest on the checked path, holds there, and the controller faults).

Counted, not timed: the order of the bus batches and the planner's calls around the retract."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
import pytest

from tiltx_mission.errors import LimitError
from tiltx_mission.manipulator import ManipulatorFault
from tiltx_mission.manipulator.planning import MovePlan, Segment
from tiltx_mission.manipulator.streaming import ActiveMove
from tiltx_mission.manipulator.trajectory import AxisLimits, LinePath
from tiltx_mission.messages import MoveStatus
from tiltx_mission.profile import default_profile

TIMEOUT = 30.0
INSERT_M = 0.03


async def _wait_for(cond: Any, timeout: float = TIMEOUT) -> None:
    async def poll() -> None:
        while not cond():
            await asyncio.sleep(0.002)

    await asyncio.wait_for(poll(), timeout)


def _tip(rig: Any, cfg: Any) -> np.ndarray:
    return np.asarray(rig.model.fk(*cfg), dtype=float)[:3, 3]


def _dist_to_line(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = (b - a) / np.linalg.norm(b - a)
    v = p - a
    return float(np.linalg.norm(v - np.dot(v, d) * d))


class _Order:
    """What happened, in order: the bus batches (their first cycle's goals) and the planner's
    calls, and the retract's call."""

    def __init__(self, rig: Any, monkeypatch: pytest.MonkeyPatch) -> None:
        self.ops: list[tuple[str, Any]] = []
        bus, planner = rig.bus, rig.ctl.planner
        real_stream = bus.start_stream

        def start_stream(cycles: Any, *a: Any) -> Any:
            self.ops.append(("batch", tuple(cycles[0].values()) if cycles else ()))
            return real_stream(cycles, *a)

        monkeypatch.setattr(bus, "start_stream", start_stream)
        for name in ("plan", "back_out", "stow"):
            real = getattr(planner, name)

            def called(*a: Any, _real: Any = real, _name: str = name, **kw: Any) -> Any:
                self.ops.append((_name, a[0] if _name == "plan" else None))
                return _real(*a, **kw)

            monkeypatch.setattr(planner, name, called)

    def mark(self, what: str) -> None:
        self.ops.append((what, None))


async def _insert_under_way(rig: Any) -> tuple[asyncio.Task[Any], np.ndarray, np.ndarray]:
    """An insertion on its way (more than ten of its ticks out): its task and its line."""
    ctl = rig.ctl
    await ctl.move_to((math.radians(90), 0.0, 1.5, 0.0))
    p0, tangent = ctl.tip_frame()
    start = len(rig.rec.records)
    task = asyncio.create_task(ctl.insert(INSERT_M))
    await _wait_for(lambda: sum(r.move == "insert" for r in rig.rec.records[start:]) > 10)
    return task, p0, p0 + INSERT_M * tangent


async def test_the_brake_on_an_insertion_is_solved_a_batch_at_a_time(rig, monkeypatch) -> None:
    # The brake on the insertion's IK line (constant curvature, the shipped profile) is sampled
    # a batch at a time in one vectorised solve, as the insertion itself, and its point of rest
    # once: never point by point (before, every brake tick solved its point alone — ten solves
    # before the first goal of the batch, 8-12 ms of CPU here: the first retract goal came
    # 1.5-2.4 ticks after the call, docs/manipulator.md).
    ctl = rig.ctl
    lines: list[Any] = []  # the IK lines the planner makes (the insertion's first)
    real_line = ctl.planner.cartesian_line

    def cartesian_line(*a: Any, **kw: Any) -> Any:
        lines.append(real_line(*a, **kw))
        return lines[-1]

    monkeypatch.setattr(ctl.planner, "cartesian_line", cartesian_line)
    insert, _, _ = await _insert_under_way(rig)
    assert ctl.streamer.move_name == "insert" and len(lines) == 1, "the insertion is an IK line"
    path = lines[0]
    solve = path.f
    order = _Order(rig, monkeypatch)

    def counted(s: float) -> np.ndarray:
        order.mark("solved")
        return solve(s)

    monkeypatch.setattr(path, "f", counted)
    start = len(rig.rec.records)
    order.mark("call")
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    with pytest.raises(Exception):  # noqa: B017 (the insert was preempted)
        await insert
    braking = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    assert len(braking) > 10 and ctl.is_stowed
    ops = [op[0] for op in order.ops]
    first = ops.index("batch")  # the first retract batch (the one under way was ended)
    assert "solved" not in ops[:first], ops[: first + 1]
    # after it, the way back's start (where the brake comes to rest) at most once, when the
    # brake's batches did not reach it; no brake tick solved alone
    assert ops.count("solved") <= 1, ops


async def test_the_first_retract_goal_is_the_next_batch_and_nothing_is_planned_before_it(rig, monkeypatch) -> None:
    ctl = rig.ctl
    insert, p0, p1 = await _insert_under_way(rig)
    order = _Order(rig, monkeypatch)
    start = len(rig.rec.records)
    order.mark("call")
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    with pytest.raises(Exception):  # noqa: B017 (the insert was preempted)
        await insert
    recs = rig.rec.records[start:]
    retract = [r for r in recs if r.move == "emergency_retract"]
    ops = order.ops
    batches = [k for k, op in enumerate(ops) if op[0] == "batch"]
    # the batch under way at the call was ended; the very next one carries the first retract goal
    assert batches, ops
    assert ops[batches[0]][1] == pytest.approx(retract[0].goals_rad, abs=0.0), ops[: batches[0] + 1]
    # ... and nothing was planned between the call and it: the way back is planned once, after
    plans = [k for k, op in enumerate(ops) if op[0] in ("plan", "back_out", "stow")]
    assert plans and min(plans) > batches[0], ops
    assert [op[1] for op in ops if op[0] == "plan"] == ["emergency_retract"]
    # the brake starts from the last goal that went out, forward along the insertion's line
    last_insert = [r for r in rig.rec.records[:start] if r.move == "insert"][-1]

    def along(r: Any) -> float:  # the tip's progress along the line, 0 at its start, 1 at its end
        return float(np.dot(_tip(rig, r.commanded) - p0, p1 - p0)) / INSERT_M**2

    assert 0.0 <= along(retract[0]) - along(last_insert) < 0.1  # (a tick at the insertion's speed)
    # every retract goal within the limits; back along the line to its start, then the stow
    _, ok = ctl.maps.motors_within_limits(np.array([r.commanded for r in retract]))
    assert bool(np.all(ok))
    on_line = [_dist_to_line(_tip(rig, r.commanded), p0, p1) < 1e-4 for r in retract]
    k_off = on_line.index(False)
    assert k_off > 5 and all(on_line[:k_off])
    assert along(retract[k_off - 1]) == pytest.approx(0.0, abs=1e-3)
    assert ctl.is_stowed


async def test_a_way_back_that_fails_its_check_is_never_sent(rig, monkeypatch) -> None:
    # The brake's goals go out before the way back is checked: when the check fails, the arm
    # brakes to rest on the insertion's (checked) path, holds there, and the controller faults.
    ctl = rig.ctl
    insert, p0, p1 = await _insert_under_way(rig)
    real_plan = ctl.planner.plan

    def plan(name: str, segments: Any) -> MovePlan:
        if name == "emergency_retract":
            raise LimitError(f"move '{name}' rejected: the test's limit")
        return real_plan(name, segments)

    monkeypatch.setattr(ctl.planner, "plan", plan)
    start = len(rig.rec.records)
    with pytest.raises(ManipulatorFault) as exc:
        await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    assert "the test's limit" in exc.value.reason
    assert ctl.status == MoveStatus.fault and ctl.faults.kind == "limit"
    n = len(rig.rec.records)
    await ctl.wait_ticks(5)
    recs = rig.rec.records[start:]
    retract = [r for r in recs if r.move == "emergency_retract"]
    assert len(retract) >= 2
    for r in retract:
        assert _dist_to_line(_tip(rig, r.commanded), p0, p1) < 1e-4  # on the insertion's line
    along = [float(np.dot(_tip(rig, r.commanded) - p0, p1 - p0)) for r in retract]
    assert np.all(np.diff(along) >= -1e-12)  # braking forward, never back
    held = retract[-1].goals_rad
    for r in rig.rec.records[n:]:  # holding where the brake ended
        assert r.move is None and r.goals_rad == held
    with pytest.raises(Exception):  # noqa: B017 (the insert was preempted)
        await insert


def _line(a: list[float], b: list[float]) -> Segment:
    limits = AxisLimits.from_profile(default_profile())
    seg = Segment(LinePath(np.array(a), np.array(b)), limits)
    traj = seg.trajectory(0.0)
    return Segment(seg.path, limits, duration_est=traj.duration)


async def test_a_move_holds_at_its_end_until_its_rest_comes() -> None:
    # The move's rest not yet planned: it holds where its segments end (not done), and runs the
    # rest from there once it comes.
    a, b, c = [0.0, 0.0, 0.0, 0.0], [0.0, 0.01, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]
    seg = _line(a, b)
    fut = asyncio.get_running_loop().create_future()
    move = ActiveMove(MovePlan("m", (seg,)), fut, rest=lambda: ())
    t_end = seg.duration_est
    for t in (0.0, 0.5 * t_end, t_end, t_end + 1.0, t_end + 2.0):  # (its trajectory from t = 0)
        q, done, stopped, paused, _ = move.sample(t)
        assert not done and not stopped and not paused
    np.testing.assert_array_equal(q, b)
    assert move.holding
    tail = _line(b, c)
    move.extend((tail,))
    assert move.rest is None
    q, done, _, _, _ = move.sample(t_end + 2.0)  # the rest starts from where the move held, then
    np.testing.assert_array_equal(q, b)
    assert not done and move.index == 1
    q, done, _, _, progress = move.sample(t_end + 2.0 + tail.duration_est)
    assert done and progress == 1.0
    np.testing.assert_array_equal(q, c)
    # without a rest to come, the same move ends with its segments
    plain = ActiveMove(MovePlan("m", (seg,)), asyncio.get_running_loop().create_future())
    assert not plain.sample(0.0)[1]
    assert plain.sample(t_end + 1.0)[1]


async def _retract_at_rest_after_insert(
    rig: Any, monkeypatch: pytest.MonkeyPatch, *, adopt_measured: bool = False
) -> tuple[list[Any], list[tuple[str, Any]], int, tuple[np.ndarray, np.ndarray]]:
    """Insert, rest three ticks at the end of the insertion (after adopting the measured
    configuration as the commanded one, with ``adopt_measured``), then the emergency retract with
    the bus batches and the planner's calls recorded from the call on: the retract's records, what
    happened in order, the index in it of the retract's first batch, and the commanded
    configuration at rest and at the call."""
    ctl = rig.ctl
    await ctl.insert(INSERT_M)
    await ctl.wait_ticks(3)
    at_rest = ctl.streamer.current()
    if adopt_measured:
        ctl.streamer.adopt_measured()
    at_call = ctl.streamer.current()
    order = _Order(rig, monkeypatch)
    start = len(rig.rec.records)
    order.mark("call")
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    retract = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    ops = order.ops
    first = next(k for k, op in enumerate(ops) if op[0] == "batch" and op[1] == retract[0].goals_rad)
    return retract, ops, first, (at_rest, at_call)


async def test_at_rest_after_an_insertion_the_retract_was_planned_when_the_arm_stopped(rig, monkeypatch) -> None:
    # The arm rests at the end of an insertion (a dwell): nothing to brake, and the retract from
    # there was planned and checked when the insertion ended, so nothing is planned between the
    # call and its first goal; it is the same retract (back along the line, then the stow).
    ctl = rig.ctl
    await ctl.move_to((math.radians(90), 0.0, 1.5, 0.0))
    p0, tangent = ctl.tip_frame()
    p1 = p0 + INSERT_M * tangent
    retract, ops, first, _ = await _retract_at_rest_after_insert(rig, monkeypatch)
    assert not [op for op in ops[:first] if op[0] in ("plan", "back_out", "stow")], ops[: first + 1]
    on_line = [_dist_to_line(_tip(rig, r.commanded), p0, p1) < 1e-4 for r in retract]
    k_off = on_line.index(False)
    assert k_off > 5 and all(on_line[:k_off])
    assert ctl.is_stowed


async def test_a_retract_planned_at_rest_is_not_used_once_the_arm_is_elsewhere(rig, monkeypatch) -> None:
    # The commanded configuration changed without a move (after a tracking fault the arm is
    # where it was read): the retract is planned again from there before its first goal.
    ctl = rig.ctl
    await ctl.move_to((math.radians(90), 0.0, 1.5, 0.0))
    retract, ops, first, (before, now) = await _retract_at_rest_after_insert(rig, monkeypatch, adopt_measured=True)
    assert not np.array_equal(before, now)
    assert [op[0] for op in ops[:first] if op[0] in ("plan", "back_out")] == ["back_out", "plan"], ops[: first + 1]
    # from where the arm is now: the first goal is within a tick's motion of it
    step = np.abs(np.asarray(retract[0].commanded) - now)
    assert float(step.max()) < 1e-3
    assert ctl.is_stowed


async def test_after_an_overload_the_retract_is_planned_while_the_servo_reboots(rig, monkeypatch) -> None:
    # An overload ends the insertion part-way; the failsafe's retract is refused until the servo
    # is rebooted. The retract from where the arm holds is planned during the reboot, so nothing
    # is planned between the retract's call and its first goal, and it backs out of the
    # insertion first.
    ctl = rig.ctl
    insert, p0, p1 = await _insert_under_way(rig)
    rig.emulator.inject(2, "overload")
    with pytest.raises(ManipulatorFault):
        await asyncio.wait_for(insert, TIMEOUT)
    with pytest.raises(ManipulatorFault, match="hardware error"):
        await ctl.emergency_retract()
    order = _Order(rig, monkeypatch)
    assert await ctl.reset_faults() == [2]
    planned = [op for op in order.ops if op[0] in ("plan", "back_out", "stow")]
    assert [op[1] for op in planned if op[0] == "plan"] == ["emergency_retract"], order.ops
    start = len(rig.rec.records)
    order.mark("call")
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    ops = order.ops[order.ops.index(("call", None)) :]
    first = next(k for k, op in enumerate(ops) if op[0] == "batch")
    assert not [op for op in ops[:first] if op[0] in ("plan", "back_out", "stow")], ops[: first + 1]
    retract = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    on_line = [_dist_to_line(_tip(rig, r.commanded), p0, p1) < 1e-4 for r in retract]
    k_off = on_line.index(False)
    assert k_off > 5 and all(on_line[:k_off])
    assert ctl.is_stowed
