"""The worker process of the calibrated model's statics (``SolverProcess``) and the controller's
line source on it: started once (early with ``start``, or at the first call), at niceness
``CHILD_NICE``, shared without being closed by a user that does not own it, and gone after
``close``."""

from __future__ import annotations

import math
import multiprocessing
import os
import time

import numpy as np

from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.solver_process import CHILD_NICE, NiceSpawnContext, SolverProcess
from tiltx_mission.manipulator.maps import ArmMaps
from tiltx_mission.manipulator.planning import LineSource, MovePlanner
from tiltx_mission.profile import default_profile

CAL = default_profile().model_copy(update={"name": "shipped-arm-model", "calibrated": True})


def _gone(pid: int, within_s: float = 10.0) -> bool:
    """Whether this process's child ``pid`` ended (and was joined) within ``within_s``."""
    deadline = time.monotonic() + within_s
    while pid in {p.pid for p in multiprocessing.active_children()}:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


async def test_start_makes_the_one_worker_early_at_low_priority_and_close_ends_it() -> None:
    proc = SolverProcess(CAL)
    assert not proc.running and proc.starts == 0  # made: no process yet
    try:
        proc.start()
        proc.start()  # idempotent
        assert proc.running and proc.starts == 1 and proc.calls == 0
        pid = await proc.pid()
        assert pid != os.getpid() and await proc.pid() == pid and proc.starts == 1
        assert os.getpriority(os.PRIO_PROCESS, pid) == CHILD_NICE
    finally:
        proc.close()
    proc.close()  # idempotent
    assert not proc.running
    assert _gone(pid), "the worker process outlived close()"


def test_the_worker_runs_at_low_priority_from_its_start() -> None:
    """Its interpreter start and imports too, not only what follows the pool's initializer: the
    process is at ``CHILD_NICE`` as soon as ``start()`` returns, with no initializer to run."""
    p = NiceSpawnContext().Process(target=time.sleep, args=(0.5,))
    p.start()
    try:
        assert os.getpriority(os.PRIO_PROCESS, p.pid) == CHILD_NICE
    finally:
        p.join(10.0)
    assert p.exitcode == 0


def _planner() -> MovePlanner:
    model = ArmModel(CAL)
    return MovePlanner(
        ArmMaps.from_profile(CAL, model),
        CAL,
        period_s=0.01,
        motor_speed_cap_rad_s=np.full(5, 5.0),
        motor_accel_cap_rad_s2=np.full(5, 50.0),
        ik_tolerance_m=1e-3,
    )


async def test_a_line_source_plans_in_the_shared_worker_and_leaves_it_to_its_owner() -> None:
    planner = _planner()
    proc = SolverProcess(CAL)
    try:
        lines = LineSource(planner, proc)
        assert lines.process is proc
        start = np.array([math.radians(90), 0.02, 0.0, 0.0])
        line = await lines.line(start, 0.02, np.array([1.0, 0.0, 0.0]), None)
        assert lines.source == "process" and lines.planned_at_run_time == 1 and proc.calls == 1
        here = planner.calibrated_line(start, 0.02, np.array([1.0, 0.0, 0.0]))
        assert line.ok == here.ok
        np.testing.assert_allclose(line.goal, here.goal, atol=1e-9)
        pid = await proc.pid()
        lines.close()
        lines.close()
        assert proc.running and await proc.pid() == pid  # not its to close: the owner's worker runs on
    finally:
        proc.close()
    assert _gone(pid)


async def test_a_line_source_without_a_process_owns_its_own() -> None:
    lines = LineSource(_planner())
    assert not lines.process.running  # nothing started until a line the plan has not
    pid = await lines.process.pid()
    lines.close()
    lines.close()  # idempotent
    assert not lines.process.running and _gone(pid)
