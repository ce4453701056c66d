"""Clocks: the one notion of time that simulators, the supervisor and the safety rules share.

* :class:`ScaledClock` — simulated time running ``scale`` times faster than the wall clock
  (``--time-scale``; 1.0 on real hardware). ``now()`` is seconds since the clock's start.
* :class:`FakeClock` — advanced by hand, for tests of pure logic (safety rules, hold checks).

Safety logic never reads a clock itself: callers pass ``now`` in.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class Clock(Protocol):
    scale: float

    def now(self) -> float:
        """Seconds of (possibly scaled) time since the clock started."""
        ...

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of this clock's time."""
        ...


class ScaledClock:
    def __init__(self, scale: float = 1.0) -> None:
        if not scale > 0:
            raise ValueError("time scale must be positive")
        self.scale = float(scale)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.scale

    def at_monotonic(self, t_monotonic: float) -> float:
        """This clock's time at a ``time.monotonic()`` instant (e.g. when a thread did something)."""
        return (t_monotonic - self._t0) * self.scale

    def to_wall(self, seconds: float) -> float:
        """A duration of this clock in wall-clock seconds."""
        return seconds / self.scale

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.scale)


class FakeClock:
    """A clock that only moves when told to; ``sleep`` advances it at once."""

    def __init__(self, start: float = 0.0) -> None:
        self.scale = 1.0
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += seconds

    async def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)
        await asyncio.sleep(0)
