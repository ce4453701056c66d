"""The controller under ``--time-scale X`` (issue 16, "Time-scaled runs that stay true").

Under X a tick covers X times more mission time, so a goal written late (a loaded machine holds
the bus thread up) jumps X times farther, and "the previous goal" is X times farther from where
a healthy servo can be. The supervisor judges the reported tracking error against the mission's
limit as written (20°), so the controller must report what a scale-1 run would: a servo that
follows is not in error however late its goals came, and a servo that stalls is, at every scale.
No wall-clock assertions: the delays are injected on the bus thread, and the checks are on what
the controller reported.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import threading
import time
from typing import Any

import pytest
from manip_rig import make_rig

from tiltx_mission.clock import ScaledClock
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.manipulator import ManipulatorController, ManipulatorFault
from tiltx_mission.messages import MoveStatus
from tiltx_mission.profile import default_profile

# serial: controllers at --time-scale 8 and 10, where a wall-clock hiccup of a few ms is a tracking
# error (a loaded machine tripped the 25° limit here): they run alone (tests/run_suite.sh).
pytestmark = pytest.mark.serial

TIMEOUT = 60.0


@pytest.mark.parametrize("scale", [1.0, 8.0, 50.0])
def test_the_tracking_limit_is_the_profiles_at_every_scale(scale: float) -> None:
    profile = default_profile()
    ctl = ManipulatorController(object(), ArmModel(profile), profile, clock=ScaledClock(scale))  # type: ignore[arg-type]
    assert ctl.tracking_limit_rad == pytest.approx(math.radians(profile.limits.tracking_error_deg))


def _late_writes(bus: Any, every: int, hold_s: float) -> list[int]:
    """Hold the bus thread up before every ``every``-th goal write (as a loaded machine does)."""
    orig = bus.goals.write
    held: list[int] = []
    count = [0]

    def write(ticks: dict[int, int]) -> None:
        count[0] += 1
        if count[0] % every == 0 and threading.current_thread() is not threading.main_thread():
            held.append(count[0])
            time.sleep(hold_s)
        orig(ticks)

    bus.goals.write = write
    return held


async def test_late_goals_under_a_time_scale_are_not_tracking_errors() -> None:
    """Scale 8, 100 Hz (80 ms of mission a tick, ~35° of the tilt motor at full speed): every
    7th cycle the bus thread is held up for 0.7 of a tick before it writes. That goal goes out
    late and the next one on time, 0.3 tick later: against "the previous goal" the servo then
    read as up to a tick's travel behind (65° on the code before, over the profile's 25°; the
    controller's own limit had been widened to 100° to let that pass), though it followed at its
    full speed. The move completes, and no error above the profile's limit is reported."""
    rig = await make_rig(time_scale=8.0, rate_hz=100.0)
    ctl = rig.ctl
    try:
        held = _late_writes(rig.bus, every=7, hold_s=0.7 / 100.0)
        start = len(rig.rec.records)
        await asyncio.wait_for(ctl.tilt(math.radians(90)), TIMEOUT)
        await asyncio.wait_for(ctl.stow(), TIMEOUT)
        recs = rig.rec.records[start:]
        moving = [r for r in recs if r.move is not None]
        assert held and len(moving) > 20
        # the injected delays did bunch the writes (a goal, then the next less than half a tick later)
        gaps = [b.t_s - a.t_s for a, b in itertools.pairwise(moving) if a.move == b.move]
        assert min(gaps) < 0.5 * ctl.period_s
        errs = [r.tracking_error_rad for r in moving if r.tracking_error_rad is not None]
        assert max(errs) < math.radians(rig.profile.limits.tracking_error_deg)  # as written, not widened
        assert ctl.status == MoveStatus.idle and ctl.fault is None
    finally:
        await ctl.close()


@pytest.mark.parametrize("scale", [8.0, 50.0])
async def test_a_stall_is_still_a_tracking_error_under_a_time_scale(scale: float) -> None:
    rig = await make_rig(time_scale=scale, rate_hz=100.0)
    ctl = rig.ctl
    try:
        tilt_id = rig.profile.servos.axis("tilt").id
        task = asyncio.create_task(ctl.tilt(math.radians(90)))
        await ctl.wait_ticks(2)
        rig.emulator.inject(tilt_id, "stall")
        with pytest.raises(ManipulatorFault, match=r"tracking error of servo tilt \(id 4\)"):
            await asyncio.wait_for(task, TIMEOUT)
        assert ctl.fault_kind == "tracking"
    finally:
        await ctl.close()


def _quiet_after_writes(bus: Any, at: tuple[int, ...], hold_s: float) -> list[int]:
    """Hold the bus thread up right after the ``at``-th goal writes, before their state read: the
    line is quiet for ``hold_s`` (a loaded machine holding the process up)."""
    orig = bus.goals.write
    held: list[int] = []
    count = [0]

    def write(ticks: dict[int, int]) -> None:
        orig(ticks)
        count[0] += 1
        if count[0] in at and threading.current_thread() is not threading.main_thread():
            held.append(count[0])
            time.sleep(hold_s)

    bus.goals.write = write
    return held


def _quiet_before_writes(bus: Any, at: tuple[int, ...], hold_s: float) -> list[int]:
    """Hold the bus thread up right before the ``at``-th goal writes: the write finds the line
    quiet past the watchdog and re-arms the servos first, so no read sees the trip itself."""
    orig = bus.goals.write
    held: list[int] = []
    count = [0]

    def write(ticks: dict[int, int]) -> None:
        count[0] += 1
        if count[0] in at and threading.current_thread() is not threading.main_thread():
            held.append(count[0])
            time.sleep(hold_s)
        orig(ticks)

    bus.goals.write = write
    return held


@pytest.mark.parametrize("where", ["after_write", "before_write"])
@pytest.mark.parametrize("scale", [10.0, 50.0])
async def test_a_bus_watchdog_trip_under_a_time_scale_is_not_a_tracking_error(scale: float, where: str) -> None:
    """The bus thread is held up for longer than the servos' bus watchdog (100 ms) twice during a
    tilt: the servos stop at the trip and refuse goals until the bus re-arms them. Judged against
    "the previous goal" the tilt servo then read a tick of motion off (35° at scale 10, over the
    profile's 25°: the failure of ``run missions/wall_inspection.yaml --time-scale 10`` on a
    loaded machine, 4 runs in 8); at scale 1 the same stall costs a tenth of that. The servos
    did trip, the move completes, and no error above the limit is reported. Held up after a
    goal write, the read shows the trip; held up before one, the write re-arms the servos first
    and the bus reports the trip with the next read."""
    rig = await make_rig(time_scale=scale, rate_hz=100.0)
    ctl = rig.ctl
    wd_s = rig.profile.servos.bus_watchdog_ms / 1000.0
    try:
        quiet = _quiet_after_writes if where == "after_write" else _quiet_before_writes
        held = quiet(rig.bus, at=(8, 20), hold_s=1.6 * wd_s)
        start = len(rig.rec.records)
        await asyncio.wait_for(ctl.tilt(math.radians(90)), TIMEOUT)
        await asyncio.wait_for(ctl.stow(), TIMEOUT)
        assert held == [8, 20]
        assert min(rig.emulator.watchdog_trips.values()) >= 1  # every servo tripped
        moving = [r for r in rig.rec.records[start:] if r.move is not None]
        errs = [r.tracking_error_rad for r in moving if r.tracking_error_rad is not None]
        assert errs and max(errs) < math.radians(rig.profile.limits.tracking_error_deg)
        assert ctl.status == MoveStatus.idle and ctl.fault is None
    finally:
        await ctl.close()


async def test_a_stall_is_a_tracking_error_after_a_watchdog_trip() -> None:
    """The trip does not hide a servo that cannot move: the line quiet past the watchdog, then
    the tilt servo stalled, it is still a tracking error (judged from the angles read at the
    trip)."""
    rig = await make_rig(time_scale=10.0, rate_hz=100.0)
    ctl = rig.ctl
    try:
        tilt_id = rig.profile.servos.axis("tilt").id
        held = _quiet_after_writes(rig.bus, at=(6,), hold_s=1.6 * rig.profile.servos.bus_watchdog_ms / 1000.0)
        task = asyncio.create_task(ctl.tilt(math.radians(90)))
        while not held and not task.done():
            await ctl.wait_ticks(1)
        await ctl.wait_ticks(1)  # the tick that read the trip
        assert held == [6] and rig.emulator.watchdog_trips[tilt_id] >= 1
        rig.emulator.inject(tilt_id, "stall")
        with pytest.raises(ManipulatorFault, match=r"tracking error of servo tilt \(id 4\)"):
            await asyncio.wait_for(task, TIMEOUT)
    finally:
        await ctl.close()
