"""``measure_tip`` (closed-loop tip correction) on the project's FakeClock and a real TipTap fed
MocapPose frames: the mean tip over the window after the settle time, and a window the frames
skipped (a loaded machine: the emulated bench's frames came with a gap) is no empty mean."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tiltx_mission.clock import FakeClock
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.sim_bench import TipTap
from tiltx_mission.mocap.tip_correction import SETTLE_S, WINDOW_S, measure_tip

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


@dataclass
class Executor:  # what measure_tip uses of the mission executor: its clock and its pausable sleep
    clock: FakeClock

    async def pausable_sleep(self, seconds: float) -> None:
        await self.clock.sleep(seconds)


def frames(tap: TipTap, times: np.ndarray, x: np.ndarray) -> None:
    for t, xi in zip(times, x, strict=True):
        tap.add(MocapPose(t_s=float(t), frame="U", position_m=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)))
        tap.add(MocapPose(t_s=float(t), frame="E", position_m=(float(xi), 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)))


async def test_the_window_after_the_settle_time_is_averaged() -> None:
    clock = FakeClock(10.0)
    tap = TipTap()
    t = 10.0 + np.arange(0, 60) / 30.0  # 2 s of frames at 30 Hz; x = time, to see which are used
    frames(tap, t, t)
    got = await measure_tip(Executor(clock), tap)
    assert got is not None
    t0, t1 = 10.0 + SETTLE_S, 10.0 + SETTLE_S + WINDOW_S
    sel = (t >= t0) & (t <= t1)
    assert got[0] == np.mean(t[sel])


async def test_a_window_without_frames_takes_the_first_frame_after_it() -> None:
    clock = FakeClock(10.0)
    tap = TipTap()
    t = np.array([10.0, 10.1, 11.5, 11.6])  # nothing from 10.3 to 10.6, frames again at 11.5
    frames(tap, t, t)
    got = await measure_tip(Executor(clock), tap)
    assert got is not None and np.all(np.isfinite(got))
    assert got[0] == 11.5
