"""clock.Wakeup: the cut-short sleep the controller, the supervisor and the vehicle link share."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from tiltx_mission.clock import Wakeup

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "link"))
from link_helpers import wait_for


async def test_a_sleep_times_out_or_is_woken() -> None:
    w = Wakeup()
    assert await w.sleep(0.01) is False
    sleepers = [asyncio.create_task(w.sleep(30.0)) for _ in range(2)]
    await wait_for(lambda: len(w.sleepers) == 2, what="both 30 s sleeps to begin")
    w.wake()
    assert await asyncio.wait_for(asyncio.gather(*sleepers), 1.0) == [True, True]
    assert not w.sleepers


async def test_only_a_latching_wakeup_keeps_a_wake_nobody_slept_through() -> None:
    plain, latch = Wakeup(), Wakeup(latch=True)
    plain.wake()
    latch.wake()
    assert await plain.sleep(0.01) is False
    assert await latch.sleep(30.0) is True  # at once
    assert await latch.sleep(0.01) is False  # used up
