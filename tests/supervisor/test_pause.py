"""Pause during a timed wait and the safety loop's wake-up, in-process with the real Supervisor
and Executor (no hardware: the supervisor is not set up, only its timing machinery is used)."""

from __future__ import annotations

import asyncio
import sys
import threading
from pathlib import Path

from supervisor_helpers import SHORT

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "link"))
from link_helpers import wait_for

from tiltx_mission.messages import CommandKind, OperatorCommand
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.supervisor.executor import Executor
from tiltx_mission.supervisor.supervisor import RunOptions, Supervisor


def _supervisor() -> Supervisor:
    opts = RunOptions(time_scale=1.0, link=False, progress=False, auto_confirm=True)
    return Supervisor(load_mission(SHORT), opts)


async def test_a_dwell_does_not_count_the_time_paused() -> None:
    sup = _supervisor()
    clock = sup.clock
    dwell_s = 1.5
    t0 = clock.now()
    task = asyncio.create_task(Executor(sup).pausable_sleep(dwell_s))
    await asyncio.sleep(0.2)  # wall clock on purpose: a part of the dwell runs before the pause
    assert not task.done(), "the dwell ended before the pause came (the loop was held up 1.3 s)"
    assert (await sup.handle_command(OperatorCommand(command=CommandKind.pause))).accepted
    t_pause = clock.now()
    await asyncio.sleep(1.4)  # wall clock on purpose: longer than what was left of the dwell
    assert not task.done(), "the dwell ran on while paused"
    t_resume = clock.now()
    assert (await sup.handle_command(OperatorCommand(command=CommandKind.resume))).accepted
    await asyncio.wait_for(task, 2.0)
    counted = (clock.now() - t0) - (t_resume - t_pause)
    # the dwell is never shortened; the pause stops the count at once (one timer, not a poll)
    assert dwell_s - 1e-3 <= counted < dwell_s + 0.1


async def test_sleep_unless_paused_returns_at_the_pause() -> None:
    sup = _supervisor()
    task = asyncio.create_task(sup.sleep_unless_paused(30.0))
    await wait_for(lambda: sup._pause_wake.sleepers, what="the 30 s sleep to begin")
    assert not task.done()
    await sup.handle_command(OperatorCommand(command=CommandKind.pause))
    await asyncio.wait_for(task, 1.0)  # cut short, not 30 s
    await sup.sleep_unless_paused(30.0)  # already paused: returns at once
    assert not sup._pause_wake.sleepers


async def test_a_poke_wakes_the_safety_loop_at_once_from_the_loop_or_a_thread() -> None:
    sup = _supervisor()
    sup._loop = asyncio.get_running_loop()
    for poke in (sup.poke_safety, lambda: threading.Thread(target=sup.poke_safety_threadsafe).start()):
        task = asyncio.create_task(sup._safety_wake.sleep(30.0))
        await wait_for(lambda: sup._safety_wake.sleepers, what="the safety loop's 30 s sleep to begin")
        assert not task.done()
        poke()
        assert await asyncio.wait_for(task, 1.0) is True  # woken, not timed out (not 30 s)
    # a poke while the loop is not sleeping (it is evaluating the rules) is not lost: the next
    # sleep returns at once, so the rules run again now rather than at the next period
    sup.poke_safety()
    assert await asyncio.wait_for(sup._safety_wake.sleep(30.0), 1.0) is True
    task = asyncio.create_task(sup._safety_wake.sleep(30.0))  # and it was used up: this one sleeps
    await wait_for(lambda: sup._safety_wake.sleepers, what="a sleep after the used-up poke to begin")
    assert not task.done()
    task.cancel()
