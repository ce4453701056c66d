"""The controller streaming to servos: continuous tendon compensation, limits, pause/resume/
cancel, faults, tracking error, emergency retract."""

from __future__ import annotations

import asyncio
import itertools
import math
import time

import numpy as np
import pytest

from tiltx_mission.errors import LimitError
from tiltx_mission.manipulator import ManipulatorFault, MoveCancelled
from tiltx_mission.manipulator.maps import RAD_PER_TICK
from tiltx_mission.messages import MoveStatus
from tiltx_mission.profile import SERVO_ROLES

TIMEOUT = 30.0


async def wait_for(cond, timeout: float = TIMEOUT, what: str = "the condition") -> None:
    async def poll() -> None:
        while not cond():
            await asyncio.sleep(0.005)

    try:
        await asyncio.wait_for(poll(), timeout)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}") from None


def _expected_bus_goals(rig, cfg) -> np.ndarray:
    servos = rig.profile.servos
    m = np.asarray(rig.model.config_to_motors(*cfg), dtype=float)
    d = np.array([servos.axis(r).direction for r in SERVO_ROLES], dtype=float)
    off = np.array([servos.axis(r).zero_offset_ticks for r in SERVO_ROLES], dtype=float) * RAD_PER_TICK
    return d * m + off


async def test_activate_adopts_present_state(rig) -> None:
    st = rig.ctl.state()
    assert st.status == MoveStatus.idle
    assert st.commanded is not None and abs(st.commanded.tilt_rad) < 1e-6
    assert [s.role for s in st.servos] == list(SERVO_ROLES)
    await rig.ctl.wait_ticks(3)
    assert rig.ctl.is_stowed


async def test_tilt_move_compensates_tendons_every_tick(rig) -> None:
    await rig.ctl.extend(0.03)
    start = len(rig.rec.records)
    final = await rig.ctl.tilt(math.radians(40))
    assert math.isclose(final.tilt_rad, math.radians(40))
    recs = rig.rec.records[start:]
    moving = [r for r in recs if r.move == "tilt"]
    assert len(moving) > 20
    tilts = np.array([r.commanded[0] for r in moving])
    # the tilt changes during the move (not one jump), tendon 1 follows the pulley path every tick
    assert np.all(np.diff(tilts) >= -1e-12) and len(np.unique(np.round(tilts, 9))) > 10
    for r in moving:
        assert r.commanded[1] == pytest.approx(0.03)
        np.testing.assert_allclose(r.goals_rad, _expected_bus_goals(rig, r.commanded), rtol=0, atol=1e-9)
    # the compensation is not trivial: tendon 1 moved with the tilt
    g = np.array([r.goals_rad for r in moving])
    assert np.ptp(g[:, 0]) > 0.05
    assert np.ptp(g[:, 3]) > 1.0


async def test_extension_move_pays_out_all_tendons_every_tick(rig) -> None:
    start = len(rig.rec.records)
    await rig.ctl.extend(0.02)
    recs = [r for r in rig.rec.records[start:] if r.move == "extend"]
    assert len(recs) > 10
    for r in recs:
        np.testing.assert_allclose(r.goals_rad, _expected_bus_goals(rig, r.commanded), rtol=0, atol=1e-9)
    g = np.array([r.goals_rad for r in recs])
    # all three spools pay out together with the telescope
    for i in range(3):
        assert np.all(np.diff(g[:, i]) >= -1e-12) and np.ptp(g[:, i]) > 0.5


async def test_move_outside_limits_is_rejected_and_nothing_moves(rig) -> None:
    await rig.ctl.wait_ticks(2)
    before = rig.ctl.commanded
    n = len(rig.rec.records)
    with pytest.raises(LimitError, match="tilt"):
        await rig.ctl.tilt(math.radians(120))
    with pytest.raises(LimitError, match="extension"):
        await rig.ctl.extend(0.2)
    with pytest.raises(LimitError, match="curvature"):
        await rig.ctl.bend(50.0, 0.0)
    await rig.ctl.wait_ticks(3)
    # still holding the same goal, no move started
    assert rig.ctl.commanded == before
    assert rig.ctl.status == MoveStatus.idle
    held = rig.rec.records[n:]
    assert held and all(np.allclose(r.goals_rad, held[0].goals_rad) for r in held)


async def test_pause_resume_cancel(rig) -> None:
    ctl = rig.ctl
    task = asyncio.create_task(ctl.tilt(math.radians(60)))
    await wait_for(lambda: ctl.commanded.tilt_rad > math.radians(10))
    assert ctl.pause()
    await wait_for(lambda: ctl.status == MoveStatus.paused)
    held = ctl.commanded.tilt_rad
    await ctl.wait_ticks(5)
    assert ctl.commanded.tilt_rad == held and not task.done()
    assert ctl.state().move == "tilt"
    assert ctl.resume()
    await wait_for(lambda: ctl.commanded.tilt_rad > held + math.radians(5))
    assert ctl.cancel()
    with pytest.raises(MoveCancelled):
        await asyncio.wait_for(task, TIMEOUT)
    stop = ctl.commanded.tilt_rad
    assert held < stop < math.radians(60)
    await ctl.wait_ticks(3)
    assert ctl.commanded.tilt_rad == stop and ctl.status == MoveStatus.idle
    # a new move starts from where the cancel stopped
    await ctl.tilt(math.radians(20))
    assert ctl.commanded.tilt_rad == pytest.approx(math.radians(20))


async def test_emergency_retract_preempts_and_reaches_stow(rig) -> None:
    ctl = rig.ctl
    await ctl.extend(0.04)
    await ctl.bend(3.0, math.radians(30))
    task = asyncio.create_task(ctl.tilt(math.radians(70)))
    await wait_for(lambda: ctl.commanded.tilt_rad > math.radians(15))
    start = len(rig.rec.records)
    final = await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    with pytest.raises(MoveCancelled):
        await task
    assert final.tilt_rad == pytest.approx(0.0, abs=1e-12)
    assert final.extension_m == pytest.approx(0.0, abs=1e-12)
    assert final.kappa_per_m == pytest.approx(0.0, abs=1e-12)
    recs = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    for r in recs:
        np.testing.assert_allclose(r.goals_rad, _expected_bus_goals(rig, r.commanded), rtol=0, atol=1e-9)
    await wait_for(lambda: ctl.is_stowed)
    assert ctl.state().stowed


async def test_servo_overload_stops_the_move_and_holds(rig) -> None:
    ctl = rig.ctl
    faults: list[tuple[str, str, MoveStatus]] = []
    ctl.on_fault = lambda kind, reason: faults.append((kind, reason, ctl.status))
    task = asyncio.create_task(ctl.tilt(math.radians(60)))
    await wait_for(lambda: ctl.commanded.tilt_rad > math.radians(10))
    rig.emulator.inject(4, "overload")
    with pytest.raises(ManipulatorFault, match="overload"):
        await asyncio.wait_for(task, TIMEOUT)
    assert ctl.status == MoveStatus.fault
    # told once, already in the fault state (the supervisor runs its rules on it at once)
    assert [(k, st) for k, _, st in faults] == [("hardware", MoveStatus.fault)] and "overload" in faults[0][1]
    assert "tilt (id 4)" in ctl.fault
    n = len(rig.rec.records)
    await ctl.wait_ticks(5)
    held = rig.rec.records[n:]
    assert all(np.array_equal(r.goals_rad, held[0].goals_rad) for r in held)
    with pytest.raises(ManipulatorFault):
        await ctl.tilt(0.1)
    with pytest.raises(ManipulatorFault):
        await ctl.emergency_retract()


async def test_missing_servo_stops_the_move(rig) -> None:
    ctl = rig.ctl
    task = asyncio.create_task(ctl.extend(0.05))
    await wait_for(lambda: ctl.commanded.extension_m > 0.005)
    rig.emulator.inject(2, "unplug")
    with pytest.raises(ManipulatorFault, match="tendon2"):
        await asyncio.wait_for(task, TIMEOUT)
    st = ctl.state()
    assert st.status == MoveStatus.fault and st.fault
    assert not next(s for s in st.servos if s.id == 2).online


# The retract after the fault starts while the released servo still heads for its held goal: how
# far it gets before the retract's first goal is load (the next two tests pin that case down).
async def test_stalled_servo_trips_tracking_error(rig) -> None:
    ctl = rig.ctl
    rig.emulator.inject(5, "stall")
    released = []

    def release(tick) -> None:
        # free the shaft in the tick that faults: a stall held on for ~1 s more would end in an
        # overload (current at the cap), which is a different fault than the one under test
        if tick.fault and not released:
            rig.emulator.inject(5, "clear")
            released.append(tick.fault)

    ctl.add_listener(release)
    with pytest.raises(ManipulatorFault, match="tracking error of servo telescope"):
        await asyncio.wait_for(ctl.extend(0.05), TIMEOUT)
    assert ctl.commanded.extension_m < 0.05
    assert released and "tracking error" in released[0]
    # a tracking fault allows the failsafe once the servo moves again
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    await wait_for(lambda: ctl.is_stowed)


async def test_a_servo_freed_after_a_tracking_fault_is_judged_by_where_it_could_have_run(rig, monkeypatch) -> None:
    # After a tracking fault the servos still have the goals held at the fault: a stalled servo
    # that frees itself heads for them until the retract's first goal comes. The retract starts
    # from where the arm was last read; the time until its first goal is load (here an injected
    # 40 ms of wall time in its planning, 160 ms at this rig's time scale 4: the telescope runs
    # its 30°+ to the held goal). That run is what a healthy servo does: no fault (it was one,
    # "tracking error of servo telescope is 35°", while the judge started afresh from the retract's
    # first reading, and while the batch holding the goals was taken in after the arm was adopted).
    ctl = rig.ctl
    rig.emulator.inject(5, "stall")
    with pytest.raises(ManipulatorFault, match="tracking error of servo telescope"):
        await asyncio.wait_for(ctl.extend(0.05), TIMEOUT)
    held = ctl.state().servos[4].goal_position_rad
    real_back_out = ctl.planner.back_out
    freed = []

    def back_out(*a, **kw):
        rig.emulator.inject(5, "clear")
        freed.append(ctl.streamer.measured_motors)
        time.sleep(0.04)  # the injected delay: the planning held up (a loaded machine)
        return real_back_out(*a, **kw)

    monkeypatch.setattr(ctl.planner, "back_out", back_out)
    start = len(rig.rec.records)
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    assert ctl.is_stowed and ctl.status != MoveStatus.fault
    retract = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    # the case under test happened: the freed telescope was read farther than the limit from the
    # retract's first goal (where the arm was read when the retract was called), on its way to
    # the held goal
    assert freed and retract
    first = retract[0]
    limit = math.radians(rig.profile.limits.tracking_error_deg)
    assert first.motors_measured is not None
    assert abs(first.motors_measured[4] - first.motors_commanded[4]) > limit
    assert abs(first.motors_commanded[4] - freed[0][4]) < 1e-9
    # ... read by the last tick that went out before it (the batch holding the goals at the call
    # was ended first: its ticks are not taken in after the arm was adopted where it was read)
    before = rig.rec.records[: rig.rec.records.index(first)]
    assert before and before[-1].motors_measured == tuple(freed[0].tolist())
    assert held is not None and first.goals_rad[4] != pytest.approx(held)


async def test_a_servo_still_jammed_when_the_retract_comes_is_a_tracking_error_again(rig) -> None:
    # the other side of the test above: where the servos could have run after the fault is no
    # licence for one that does not move — the retract pulls the jammed telescope back, and it
    # does not follow
    ctl = rig.ctl
    await asyncio.wait_for(ctl.extend(0.02), TIMEOUT)
    rig.emulator.inject(5, "stall")
    with pytest.raises(ManipulatorFault, match="tracking error of servo telescope"):
        await asyncio.wait_for(ctl.extend(0.05), TIMEOUT)
    with pytest.raises(ManipulatorFault, match="tracking error of servo telescope"):
        await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    assert not ctl.is_stowed


def _tip(rig, cfg) -> np.ndarray:
    return np.asarray(rig.model.fk(*cfg), dtype=float)[:3, 3]


def _dist_to_line(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = (b - a) / np.linalg.norm(b - a)
    v = p - a
    return float(np.linalg.norm(v - np.dot(v, d) * d))


@pytest.mark.parametrize("kappa", [0.0, 2.5])
async def test_insert_keeps_the_tip_on_the_line_and_retract_undoes_it(rig, kappa) -> None:
    ctl = rig.ctl
    await ctl.move_to((math.radians(90), 0.01, kappa, math.radians(20)))
    p0, tangent = ctl.tip_frame()
    start = len(rig.rec.records)
    final = await ctl.insert(0.03)
    p1 = p0 + 0.03 * tangent
    recs = [r for r in rig.rec.records[start:] if r.move == "insert"]
    assert len(recs) > 10
    for r in recs:
        tip = _tip(rig, r.commanded)
        assert _dist_to_line(tip, p0, p1) < 1e-4  # 0.1 mm off the line at most
        np.testing.assert_allclose(r.goals_rad, _expected_bus_goals(rig, r.commanded), rtol=0, atol=1e-9)
    # progress along the line never goes back
    along = [float(np.dot(_tip(rig, r.commanded) - p0, tangent)) for r in recs]
    assert np.all(np.diff(along) >= -1e-9)
    np.testing.assert_allclose(
        _tip(rig, (final.tilt_rad, final.extension_m, final.kappa_per_m, final.phi_rad)), p1, atol=1e-6
    )
    assert final.tilt_rad == pytest.approx(math.radians(90))
    # retract: back along the same line to p0, then straighten
    start = len(rig.rec.records)
    done = await ctl.retract()
    recs = [r for r in rig.rec.records[start:] if r.move == "retract"]
    back = [r for r in recs if _dist_to_line(_tip(rig, r.commanded), p0, p1) < 1e-4]
    assert len(back) > 10
    assert done.kappa_per_m == pytest.approx(0.0, abs=1e-12)
    assert done.extension_m == pytest.approx(0.01, abs=1e-6)


async def test_tip_target_reaches_the_point(rig) -> None:
    target = _tip(rig, (math.radians(60), 0.03, 2.0, math.radians(-40)))
    final = await rig.ctl.tip_target(target, tilt_rad=math.radians(60))
    got = _tip(rig, (final.tilt_rad, final.extension_m, final.kappa_per_m, final.phi_rad))
    np.testing.assert_allclose(got, target, atol=1e-6)


async def test_unreachable_tip_target_is_rejected(rig) -> None:
    n = len(rig.rec.records)
    with pytest.raises(LimitError, match="unreachable"):
        await rig.ctl.tip_target((2.0, 0.0, 0.0))
    await rig.ctl.wait_ticks(2)
    assert all(np.allclose(r.goals_rad, rig.rec.records[n].goals_rad) for r in rig.rec.records[n:])


async def test_reset_faults_reboots_the_servo_and_moves_again(rig) -> None:
    ctl = rig.ctl
    await ctl.tilt(math.radians(30))
    rig.emulator.inject(4, "overload")
    await wait_for(lambda: ctl.status == MoveStatus.fault)
    assert "overload" in ctl.fault
    held = ctl.commanded
    rebooted = await ctl.reset_faults()
    assert rebooted == [4]
    assert ctl.status == MoveStatus.idle and ctl.fault is None
    assert ctl.commanded == held
    # the multi-turn position survived the reboot: the tilt motor (8.75 turns per 90°) reads back
    # where it was, so the measured tilt still matches
    await ctl.wait_ticks(5)
    assert ctl.measured.tilt_rad == pytest.approx(math.radians(30), abs=math.radians(0.5))
    await ctl.tilt(math.radians(10))
    assert ctl.commanded.tilt_rad == pytest.approx(math.radians(10))


async def test_reset_faults_holds_the_stream_for_the_reboot_and_waits_for_no_tick(rig) -> None:
    """The recovery is the reboot, the torque and one fresh read: the batch under way ends before
    its next cycle, no goals go out while the servo reboots, no tick is waited for after it, and
    the stream goes on at once."""
    ctl = rig.ctl
    rig.emulator.inject(4, "overload")
    await wait_for(lambda: ctl.status == MoveStatus.fault)
    window: list[float] = []
    reboot, read = rig.bus.reboot, rig.bus.read_states

    async def timed_reboot(*a, **kw):
        window.append(ctl.clock.now())
        return await reboot(*a, **kw)

    async def timed_read():
        out = await read()
        window.append(ctl.clock.now())
        return out

    rig.bus.reboot, rig.bus.read_states = timed_reboot, timed_read
    await ctl.wait_ticks(1)  # (from the start of an idle batch: three ticks of 40 ms to run)
    n0, k0 = ctl.tick_count, len(rig.rec.records)
    rebooted = await ctl.reset_faults()
    assert rebooted == [4] and ctl.status == MoveStatus.idle
    assert ctl.tick_count - n0 <= 1  # at most the cycle that was under way when it began
    start, end = window
    assert not [r for r in rig.rec.records[k0:] if start <= r.t_s <= end]  # nothing written meanwhile
    servo = next(s for s in ctl.state().servos if s.id == 4)
    assert servo.online and not servo.hardware_error  # the fresh read, after the reboot
    assert ctl.state().measured_t_s >= start
    await ctl.wait_ticks(3)  # the stream goes on
    assert ctl.status == MoveStatus.idle


async def test_a_held_tick_records_the_goals_its_cycle_wrote(rig) -> None:
    """A listener sees each tick's goals as its cycle wrote them: a holding tick of a batch under
    way when the commanded state is reset (``adopt_measured``) wrote the goals held before."""
    ctl = rig.ctl
    await ctl.tilt(math.radians(20))
    await ctl.wait_ticks(1)
    held = ctl.streamer.goals.copy()
    k0, w0 = len(rig.rec.records), rig.bus.last_goal_write_s
    await wait_for(lambda: rig.bus.last_goal_write_s != w0)  # the next batch's first cycle went out
    ctl.streamer.adopt_measured()  # the goals become the measured angles': not what the batch writes
    assert not np.array_equal(ctl.streamer.goals, held)
    await ctl.streamer.end_batch()
    batch = rig.rec.records[k0:]
    assert batch and all(np.array_equal(r.goals_rad, held) for r in batch)


async def test_corrupt_packets_that_persist_fault_the_move(rig) -> None:
    ctl = rig.ctl
    task = asyncio.create_task(ctl.extend(0.05))
    await wait_for(lambda: ctl.commanded.extension_m > 0.003)
    rig.emulator.inject(3, "corrupt", 1.0)
    with pytest.raises(ManipulatorFault) as exc:
        await asyncio.wait_for(task, TIMEOUT)
    assert "bus error" in exc.value.reason or "tendon3" in exc.value.reason


async def test_emergency_retract_backs_out_of_an_insertion_first(rig) -> None:
    ctl = rig.ctl
    await ctl.move_to((math.radians(90), 0.0, 1.5, 0.0))
    p0, tangent = ctl.tip_frame()
    await ctl.insert(0.03)
    p1 = p0 + 0.03 * tangent
    start = len(rig.rec.records)
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    recs = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    # first it goes back along the insertion line (tilt unchanged) until the tip is at p0
    dists = [_dist_to_line(_tip(rig, r.commanded), p0, p1) for r in recs]
    along = [float(np.dot(_tip(rig, r.commanded) - p0, tangent)) for r in recs]
    k0 = next(i for i, d in enumerate(dists) if d > 1e-4)  # where the tip leaves the line
    assert k0 > 5
    assert along[0] == pytest.approx(0.03, abs=1e-4)
    assert along[k0 - 1] == pytest.approx(0.0, abs=1e-4)  # ... it is back at the entry point
    assert np.all(np.diff(along[:k0]) <= 1e-9)
    assert all(r.commanded[0] == pytest.approx(math.radians(90)) for r in recs[:k0])
    await wait_for(lambda: ctl.is_stowed)


@pytest.mark.parametrize("fault", ["overload", "tracking"])
async def test_a_fault_inside_an_insertion_is_backed_out_of_first(rig, fault) -> None:
    """A fault that ends the insertion part-way (an overloaded servo, a jammed one: the tip is in
    the conduit) leaves it to back out of: the failsafe's retract — after the servo's reboot —
    goes back along the insertion's line to its entry before it stows."""
    ctl = rig.ctl
    await ctl.move_to((math.radians(90), 0.0, 1.5, 0.0))
    p0, tangent = ctl.tip_frame()
    k_ins = len(rig.rec.records)
    task = asyncio.create_task(ctl.insert(0.03))
    await wait_for(lambda: sum(r.move == "insert" for r in rig.rec.records[k_ins:]) > 10)
    if fault == "overload":
        rig.emulator.inject(2, "overload")
    else:
        rig.emulator.inject(2, "stall")  # the servo stops: the tracking error grows past the limit
    with pytest.raises(ManipulatorFault):
        await asyncio.wait_for(task, TIMEOUT)
    if fault == "overload":
        assert await ctl.reset_faults() == [2]
    else:
        rig.emulator.inject(2, "clear")  # freed: the retract starts where the arm was read
    c = ctl.commanded
    p_fault = _tip(rig, (c.tilt_rad, c.extension_m, c.kappa_per_m, c.phi_rad))
    assert float(np.dot(p_fault - p0, tangent)) > 0.001  # part-way in
    start = len(rig.rec.records)
    await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
    recs = [r for r in rig.rec.records[start:] if r.move == "emergency_retract"]
    tips = [_tip(rig, r.commanded) for r in recs]
    k_tilt = next(i for i, r in enumerate(recs) if abs(r.commanded[0] - math.radians(90)) > 1e-9)
    # before the tilt moves (the stow), the tip is brought back to the insertion's entry
    assert k_tilt > 3 and min(float(np.linalg.norm(p - p0)) for p in tips[:k_tilt]) < 1e-3
    if fault == "overload":  # from the goals held on the line: back along it, to the entry
        k_in = next(i for i, p in enumerate(tips) if float(np.linalg.norm(p - p0)) < 1e-3)
        assert all(_dist_to_line(p, p0, p0 + 0.03 * tangent) < 1e-4 for p in tips[: k_in + 1])
    await wait_for(lambda: ctl.is_stowed)


async def test_emergency_retract_is_idempotent(rig) -> None:
    ctl = rig.ctl
    await ctl.extend(0.02)
    a = asyncio.create_task(ctl.emergency_retract())
    await ctl.wait_ticks(3)
    b = asyncio.create_task(ctl.emergency_retract())
    ra, rb = await asyncio.wait_for(asyncio.gather(a, b), TIMEOUT)
    assert ra == rb
    assert ra.extension_m == pytest.approx(0.0, abs=1e-12)


async def test_state_reports_fk_of_the_measured_angles(rig) -> None:
    ctl = rig.ctl
    await ctl.move_to((math.radians(45), 0.02, 2.0, math.radians(60)))
    await wait_for(lambda: ctl.state().tracking_error_rad < math.radians(0.5))
    st = ctl.state()
    assert st.status == MoveStatus.idle and not st.stowed
    m = st.measured
    tip = _tip(rig, (m.tilt_rad, m.extension_m, m.kappa_per_m, m.phi_rad))
    np.testing.assert_allclose(st.tip_position_u_m, tip, atol=1e-12)
    # and the measured configuration is the commanded one, read back through the servos
    assert m.tilt_rad == pytest.approx(math.radians(45), abs=math.radians(0.2))
    assert m.kappa_per_m == pytest.approx(2.0, abs=0.05)
    w, x, y, z = st.tip_q_u
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    assert [s.online for s in st.servos] == [True] * 5
    assert all(s.goal_position_rad is not None for s in st.servos)


async def test_speed_factor_above_one_and_busy_are_refused(rig) -> None:
    from tiltx_mission.errors import UserError
    from tiltx_mission.manipulator import ManipulatorBusy

    with pytest.raises(UserError, match="speed_factor"):
        await rig.ctl.tilt(0.2, speed_factor=1.5)
    task = asyncio.create_task(rig.ctl.tilt(math.radians(30)))
    await rig.ctl.wait_ticks(2)
    with pytest.raises(ManipulatorBusy, match="is running"):
        await rig.ctl.extend(0.01)
    await task


async def test_half_speed_takes_longer(rig) -> None:
    ctl = rig.ctl
    start = len(rig.rec.records)
    await ctl.extend(0.02, speed_factor=0.5)
    slow = [r for r in rig.rec.records[start:] if r.move == "extend"]
    start = len(rig.rec.records)
    await ctl.extend(0.0)
    fast = [r for r in rig.rec.records[start:] if r.move == "extend"]
    dur_slow = slow[-1].move_t_s - slow[0].move_t_s
    dur_fast = fast[-1].move_t_s - fast[0].move_t_s
    assert dur_slow > 1.5 * dur_fast


async def test_every_streamed_goal_is_checked_against_the_limits(rig, monkeypatch) -> None:
    # The plan is checked before the move; this checks the second gate, on every tick: tighten the
    # tilt limit while a move runs and no goal beyond it may reach the bus.
    ctl = rig.ctl
    model = rig.model
    cap = math.radians(20)

    tilt_id = rig.profile.servos.axis("tilt").id
    sent: list[float] = []  # the tilt goal of every cycle handed to the bus
    real_stream = rig.bus.start_stream

    def stream(cycles, *a, **kw):  # type: ignore[no-untyped-def]
        sent.extend(c[tilt_id] for c in cycles)
        return real_stream(cycles, *a, **kw)

    monkeypatch.setattr(rig.bus, "start_stream", stream)
    task = asyncio.create_task(ctl.tilt(math.radians(40)))
    await rig.ctl.wait_ticks(2)
    monkeypatch.setattr(model.limits, "tilt", (model.limits.tilt[0], cap))
    with pytest.raises(ManipulatorFault, match=r"would leave the limits: tilt .* above max 20\.0"):
        await asyncio.wait_for(task, TIMEOUT)
    tilt_goal = np.array([r.goals_rad[3] for r in rig.rec.records])  # the goals that went out
    cap_goal = _expected_bus_goals(rig, (cap, 0, 0, 0))[3]
    assert np.max(tilt_goal) <= cap_goal + 1e-9
    assert max(sent) <= cap_goal + 1e-9  # nor any goal handed to the bus thread
    assert ctl.status == MoveStatus.fault and "would leave the limits" in ctl.fault
    # the last safe goal is held: the tick that would have left the limits sends it again, it does
    # not fall back to an older goal (a tilting-up move's goals never go down on the bus)
    await ctl.wait_ticks(3)
    assert rig.emulator.servo(tilt_id).get("goal_position") == round(tilt_goal[-1] / RAD_PER_TICK)
    # (of the goals that went out: on a loaded machine a batch can end at a late cycle, and the
    # next one is planned again from there, so the goals handed over can step back, unsent)
    assert np.all(np.diff(tilt_goal) >= -1e-12)


async def test_pause_before_the_first_tick_holds(rig) -> None:
    ctl = rig.ctl
    task = asyncio.create_task(ctl.extend(0.02))
    await asyncio.sleep(0)
    assert ctl.pause()
    await ctl.wait_ticks(5)
    assert ctl.commanded.extension_m == 0.0 and ctl.status == MoveStatus.paused
    ctl.resume()
    await asyncio.wait_for(task, TIMEOUT)
    assert ctl.commanded.extension_m == pytest.approx(0.02)


async def test_deactivate_cancels_the_move_and_stops_streaming(rig) -> None:
    ctl = rig.ctl
    task = asyncio.create_task(ctl.tilt(math.radians(40)))
    await ctl.wait_ticks(3)
    await ctl.deactivate()
    with pytest.raises(MoveCancelled):
        await task
    n = len(rig.rec.records)
    assert ctl.status == MoveStatus.disabled
    # no more traffic after deactivation: let ten tick periods of emulator time pass
    packets = rig.emulator.stats["packets"]
    t_end = rig.emulator.clock.now() + 10 * ctl.period_s
    await wait_for(lambda: rig.emulator.clock.now() > t_end)
    assert len(rig.rec.records) == n
    assert rig.emulator.stats["packets"] == packets
    assert not any(rig.emulator.servo(i).torque for i in rig.profile.servos.ids)


async def test_tendon_load_follows_the_bend(rig) -> None:
    from tiltx_mission.manipulator.sim import TendonLoad

    load = TendonLoad(rig.emulator, rig.profile)
    load.attach(rig.ctl)
    await rig.ctl.bend(4.0, 0.0)  # bend towards cable 1: it carries the load
    await rig.ctl.wait_ticks(5)
    st = rig.ctl.state()
    cur = [abs(s.current_a) for s in st.servos[:3]]
    assert rig.emulator.servo(1).load_a > 0.2
    assert rig.emulator.servo(2).load_a == pytest.approx(0.02)
    assert cur[0] > cur[1] + 0.1 and cur[0] > cur[2] + 0.1


async def test_activate_refuses_motor_angles_that_are_not_a_configuration() -> None:
    from manip_rig import streaming_profile

    from tiltx_mission.clock import ScaledClock
    from tiltx_mission.kinematics import ArmModel
    from tiltx_mission.manipulator import ManipulatorController
    from tiltx_mission.servo.sim import start_emulated_bus

    profile = streaming_profile()
    bus = start_emulated_bus(profile, time_scale=4.0, wire_model=False, configure=False)
    ctl = ManipulatorController(bus, ArmModel(profile), profile, clock=ScaledClock(4.0), rate_hz=50.0)
    try:
        await ctl.configure()
        s = bus.emulator.servo(2)
        s.pos += 1000  # tendon 2 a quarter turn off: 9 mm of cable that no configuration explains
        s.sync_output()
        with pytest.raises(ManipulatorFault, match="not a configuration of the arm"):
            await ctl.activate()
        assert not ctl.active
        assert not any(bus.emulator.servo(i).torque for i in profile.servos.ids)
    finally:
        await ctl.close()


async def test_servo_profile_acceleration_slows_moves_to_keep_the_lag_in_bounds() -> None:
    # With a finite Profile Acceleration A (here 1500 rev/min²) a servo lags a moving goal by
    # v²/2A. The controller caps motor speeds at √(A·limit) so the lag stays near half the
    # tracking limit and the move completes.
    from manip_rig import make_rig

    from tiltx_mission.profile import SERVO_ROLES, default_profile

    base = default_profile()
    servos = base.servos.model_copy(
        update={
            r: base.servos.axis(r).model_copy(update={"profile_acceleration_rev_min2": 1500.0}) for r in SERVO_ROLES
        }
    )
    rig = await make_rig(base.model_copy(update={"servos": servos}))
    try:
        ctl = rig.ctl
        amax = 1500.0 / 3600.0 * 2 * math.pi  # rev/min² → rad/s²
        assert ctl.motor_speed_cap_rad_s[4] == pytest.approx(math.sqrt(amax * ctl.tracking_limit_rad))
        assert ctl.motor_speed_cap_rad_s[4] < 0.5 * ctl.maps.motor_vmax_rad_s[4]
        start = len(rig.rec.records)
        await asyncio.wait_for(ctl.extend(0.004), TIMEOUT)
        errs = [r.tracking_error_rad for r in rig.rec.records[start:] if r.tracking_error_rad is not None]
        assert max(errs) < ctl.tracking_limit_rad
        assert max(errs) > 0.2 * ctl.tracking_limit_rad  # the lag is real, not zero
    finally:
        await rig.ctl.close()


async def test_stow_straightens_and_pulls_in_before_tilting(rig) -> None:
    ctl = rig.ctl
    await ctl.move_to((math.radians(50), 0.03, 3.0, math.radians(-90)))
    start = len(rig.rec.records)
    final = await ctl.stow()
    recs = [r for r in rig.rec.records[start:] if r.move == "stow"]
    tilting = [r for r in recs if r.commanded[0] < math.radians(50) - 1e-9]
    assert tilting and len(tilting) < len(recs)
    # once the tilt starts to change, the section is straight and the telescope is in
    assert all(abs(r.commanded[2]) < 1e-12 and abs(r.commanded[1]) < 1e-12 for r in tilting)
    assert (final.tilt_rad, final.extension_m, final.kappa_per_m) == (0.0, 0.0, 0.0)
    await wait_for(lambda: ctl.is_stowed)


async def test_emergency_retract_does_not_pause_but_can_be_cancelled(rig) -> None:
    ctl = rig.ctl
    await ctl.extend(0.03)
    task = asyncio.create_task(ctl.emergency_retract())
    await ctl.wait_ticks(3)
    assert not ctl.pause()
    assert ctl.status == MoveStatus.moving
    assert ctl.cancel("operator stop")
    with pytest.raises(MoveCancelled, match="operator stop"):
        await asyncio.wait_for(task, TIMEOUT)
    assert 0.0 < ctl.commanded.extension_m < 0.03


async def test_a_stalled_bus_thread_does_not_burst_the_late_ticks(rig, monkeypatch) -> None:
    # The bus thread held up for 20 periods in the middle of a move: the ticks of the batch whose
    # time has gone are not sent back to back afterwards (the goals would run ahead of the servos
    # at many times their speed); the next batch is planned from then, and the move time advances
    # by at most max_step_periods, as for a late tick.
    import time

    ctl, bus = rig.ctl, rig.bus
    real = bus.goals.write
    calls = {"n": 0}

    def slow(ticks):  # type: ignore[no-untyped-def]  # the bus thread's goal write of each cycle
        calls["n"] += 1
        if calls["n"] == 15:
            time.sleep(20 * ctl.period_s / ctl.clock.scale)  # wall clock on purpose: the stall under test
        return real(ticks)

    monkeypatch.setattr(bus.goals, "write", slow)
    start = len(rig.rec.records)
    await ctl.tilt(math.radians(30))
    recs = [r for r in rig.rec.records[start:] if r.move == "tilt"]
    t = np.array([r.t_s for r in recs])
    gaps = np.diff(t)
    assert calls["n"] > 15 and np.max(gaps) > 10 * ctl.period_s  # the stall happened
    # No run of back-to-back writes: without the late-cycle rule the stalled batch's goals go
    # out one after the other. A single early tick is not such a run: the first tick of the batch
    # after the stall, a tick back on its schedule after one that a loaded machine made late, or
    # a tick at a segment's end (any part of a period after the tick before) come early.
    p = ctl.period_s
    runs = [i for i in range(len(gaps) - 1) if gaps[i] < 0.5 * p and gaps[i + 1] < 0.5 * p]
    assert not runs, np.round(gaps / p, 2)
    steps = np.diff([r.move_t_s for r in recs])
    assert np.max(steps) <= ctl.max_step_periods * ctl.period_s + 1e-9  # the move time never jumps


async def test_a_tick_that_fails_faults_the_move_and_the_loop_goes_on(rig, monkeypatch) -> None:
    # a bug in planning a batch must not kill the streaming task nor spin the event loop: here the
    # model's actuator map (the batch's one call into it, per batch of a move) raises, once the
    # move has been checked and started
    ctl = rig.ctl
    calls = {"n": 0}

    def broken(*_a, **_kw):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        raise RuntimeError("planning bug")

    task = asyncio.create_task(ctl.tilt(math.radians(20)))
    await wait_for(lambda: ctl.status == MoveStatus.moving)
    monkeypatch.setattr(rig.model, "motors_within_limits", broken)
    with pytest.raises(ManipulatorFault, match="controller tick failed: RuntimeError: planning bug"):
        await asyncio.wait_for(task, TIMEOUT)
    assert ctl.status == MoveStatus.fault and ctl.fault_kind == "internal" and calls["n"] == 1
    n = ctl.tick_count
    # the loop keeps streaming (holding) and the event loop is not starved (the poll runs)
    await wait_for(lambda: ctl.tick_count > n + 5, what="the loop to tick on after the failed tick")


async def test_a_servo_losing_torque_stops_the_move(rig) -> None:
    ctl = rig.ctl
    task = asyncio.create_task(ctl.extend(0.04))
    await wait_for(lambda: ctl.commanded.extension_m > 0.003)
    await rig.bus.set_torque(False, [3])  # behind the controller's back
    with pytest.raises(ManipulatorFault, match=r"tendon3 \(id 3\) has torque off"):
        await asyncio.wait_for(task, TIMEOUT)
    with pytest.raises(ManipulatorFault, match="torque off"):
        ctl.clear_fault()
    await rig.bus.set_torque(True, [3])
    await ctl.wait_ticks(2)
    ctl.clear_fault()
    assert ctl.status == MoveStatus.idle


async def test_ticks_go_to_the_bus_in_batches_stamped_with_their_write_times(rig, monkeypatch) -> None:
    # A batch of ticks is one owner-thread job (per tick: the goals' sync write, then the state
    # read; the bus thread waits for each tick's time): the event loop hops to the bus thread
    # once per batch, and each tick record says when its goals went out — at its tick's time.
    ctl, bus = rig.ctl, rig.bus
    calls: list[str] = []
    for name in ("write_goals", "read_states", "write_and_read", "start_stream"):
        real = getattr(bus, name)

        def counted(*a, _real=real, _name=name):  # type: ignore[no-untyped-def]
            calls.append(_name)
            return _real(*a)

        monkeypatch.setattr(bus, name, counted)
    start, overruns = len(rig.rec.records), ctl.overruns
    await ctl.tilt(math.radians(20))
    recs = rig.rec.records[start:]
    assert len(recs) > 10
    per_batch = round(ctl.batch_wall_s * ctl.rate_hz)
    assert set(calls) == {"start_stream"}
    assert len(recs) / per_batch - 1 <= len(calls) < len(recs) / 2  # batches, not ticks
    for a, b in itertools.pairwise(recs):
        assert a.tick_t_s <= a.t_s <= b.t_s  # written at (not before) its tick's time, in order
    # normally within a period of its tick's time; a move's write later than that (a loaded
    # machine held it up) is an overrun, and the controller counts each (``overruns``): none goes
    # unaccounted, none is counted that did not happen. (Not "after the next tick's time": the
    # tick at a segment's end comes less than a period after the one before, and a tick after
    # the move ends is no overrun; counting those failed a run on a quiet machine: 3 > 2.)
    late = sum(r.move is not None and r.t_s - r.tick_t_s > ctl.period_s for r in recs)
    assert late == ctl.overruns - overruns, (late, ctl.overruns - overruns)
    # the stamp is the bus's own record of the write, on the controller's clock
    assert bus.last_goal_write_s is not None
    assert abs(ctl.clock.at_monotonic(bus.last_goal_write_s) - ctl.last_goal_time) < 1e-9


# serial: the last goal within 5 ms of wall time of its trajectory's end: it runs alone
# (tests/run_suite.sh).
@pytest.mark.serial
async def test_a_move_ends_on_time_not_at_the_next_period() -> None:
    # Coarse ticks (period 0.2 s of the clock): the loop ticks at the end of each segment's
    # trajectory, so the last goal goes out on time and the move ends then, not up to a period
    # late. Three moves: each one ends within a fifth of a period of its trajectory's end.
    from manip_rig import make_rig

    rig = await make_rig(rate_hz=20.0, time_scale=4.0)
    ctl = rig.ctl
    ends: list[float] = []

    def note_end(_r) -> None:  # type: ignore[no-untyped-def]
        t_end = ctl.streamer.segment_end_s
        if t_end is not None and (not ends or ends[-1] != t_end):
            ends.append(t_end)

    ctl.add_listener(note_end)
    try:
        assert ctl.period_s == pytest.approx(0.2)
        for deg in (30, 10, 25):
            start, n_ends = len(rig.rec.records), len(ends)
            await ctl.tilt(math.radians(deg))
            recs = [r for r in rig.rec.records[start:] if r.move == "tilt"]
            assert len(ends) == n_ends + 1
            t_end, last = ends[-1], recs[-1]
            assert last.commanded[0] == pytest.approx(math.radians(deg))
            assert t_end <= last.move_t_s < t_end + 0.02  # a period would be 0.2
            assert recs[-2].move_t_s < t_end  # the tick before was still on the way
    finally:
        await ctl.close()


# serial: the retract's first goal within a fraction of a 25 ms period of wall time: it runs alone
# (tests/run_suite.sh).
@pytest.mark.serial
async def test_an_emergency_retract_goes_out_at_once_not_at_the_next_period() -> None:
    # Called right after a tick (the worst moment for a loop that just sleeps a period): its first
    # goal must still reach the bus within a fraction of a period.
    from manip_rig import make_rig

    rig = await make_rig(rate_hz=40.0, time_scale=4.0)  # a period is 25 ms of wall time
    ctl = rig.ctl
    called: list[float] = []
    retract: list[asyncio.Task[object]] = []

    def after_tick(rec) -> None:  # type: ignore[no-untyped-def]
        if rec.move == "tilt" and rec.commanded[0] > math.radians(5) and not called:
            called.append(ctl.clock.now())
            retract.append(asyncio.get_running_loop().create_task(ctl.emergency_retract()))

    ctl.add_listener(after_tick)
    try:
        with pytest.raises(MoveCancelled):
            await ctl.tilt(math.radians(40))
        await asyncio.wait_for(retract[0], TIMEOUT)
        first = next(r for r in rig.rec.records if r.move == "emergency_retract")
        assert first.t_s - called[0] < 0.25 * ctl.period_s
    finally:
        await ctl.close()


async def test_the_state_round_trips_through_validation(rig) -> None:
    """What ``state()`` builds (for every published state) must be exactly what validation of its
    dump gives, and serialise without a warning — while moving, at rest and with a servo offline."""
    from tiltx_mission.messages import ManipulatorState

    def check() -> None:
        st = rig.ctl.state()
        again = ManipulatorState.model_validate(st.model_dump())
        assert again == st
        assert again.model_dump_json() == st.model_dump_json(warnings="error")

    check()
    task = asyncio.create_task(rig.ctl.tilt(math.radians(30)))
    await wait_for(lambda: rig.ctl.state().move == "tilt" and rig.ctl.state().tracking_error_rad is not None)
    check()
    await task
    check()
    rig.emulator.inject(3, "unplug")
    await wait_for(lambda: not next(s for s in rig.ctl.state().servos if s.id == 3).online)
    check()


async def test_the_servos_are_online_in_the_state_right_after_activation(rig) -> None:
    """activate() has read every servo: its state must not show them offline until the first
    batch of ticks has come back (a safety rule times 'offline' from the first state)."""
    st = rig.ctl.state()
    assert rig.ctl.tick_count == 0  # taken before the first batch came back (it takes 0.12 s)
    assert all(s.online for s in st.servos), [s.role for s in st.servos if not s.online]
    assert all(s.position_rad is not None for s in st.servos)
