"""The executor's waits on the vehicle: a condition of the armed and in-air state alone (a
touchdown, the disarm after it) is checked when that state changes and at its timeout — not at
every position message nor on a 50 ms timer — and a change ends the wait at once."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace
from typing import Any

import pytest

from tiltx_mission.clock import ScaledClock, Wakeup
from tiltx_mission.supervisor.executor import Executor, StepFailed


class Vehicle:
    """The two waits the executor uses, with the wake-ups the link gives them."""

    def __init__(self) -> None:
        self.updates = Wakeup()
        self.flight_updates = Wakeup()
        self.calls: list[tuple[str, float, bool]] = []
        self.in_air = True

    async def wait_update(self, timeout_s: float) -> bool:
        woken = await self.updates.sleep(timeout_s)
        self.calls.append(("update", timeout_s, woken))
        return woken

    async def wait_flight_update(self, timeout_s: float) -> bool:
        woken = await self.flight_updates.sleep(timeout_s)
        self.calls.append(("flight", timeout_s, woken))
        return woken


def executor(v: Vehicle, scale: float = 10.0) -> Executor:
    host: Any = SimpleNamespace(plan=None, clock=ScaledClock(scale), vehicle=v)
    ex = Executor(host)
    ex.current = SimpleNamespace(index=0, label="land")  # type: ignore[assignment]
    return ex


async def test_a_flight_state_wait_ends_at_the_change_and_ignores_positions() -> None:
    v = Vehicle()
    ex = executor(v)

    async def fly() -> None:
        for _ in range(5):  # position messages: they must not wake it
            await asyncio.sleep(0.01)
            v.updates.wake()
        v.in_air = False  # the touchdown: the link stores it, then wakes the flight state's waiters
        v.flight_updates.wake()

    task = asyncio.create_task(fly())
    await ex.wait_until(lambda: not v.in_air, "touchdown", 60.0, flight_state=True)
    await task
    assert [c[0] for c in v.calls] == ["flight"]  # one wait, for the flight state only
    _kind, timeout_s, woken = v.calls[0]
    assert woken and timeout_s == pytest.approx(6.0, abs=0.05)  # its timeout: the deadline (60 s at scale 10)


async def test_a_flight_state_wait_times_out_at_its_deadline_without_a_poll() -> None:
    v = Vehicle()
    ex = executor(v, scale=20.0)
    with pytest.raises(StepFailed, match="timed out after 2 s waiting for touchdown"):
        await ex.wait_until(lambda: not v.in_air, "touchdown", 2.0, flight_state=True)
    # the deadline, 0.1 s of wall time, in one sleep (a 50 ms poll would have woken it twice or more)
    assert [c[0] for c in v.calls] == ["flight"] and not v.calls[0][2]


async def test_other_waits_still_poll_and_wake_on_every_update() -> None:
    v = Vehicle()
    ex = executor(v)
    n = [0]

    def cond() -> bool:
        n[0] += 1
        return n[0] > 3

    await ex.wait_until(cond, "a stable hold", 60.0)
    assert [c[0] for c in v.calls] == ["update"] * 3 and all(c[1] == 0.05 for c in v.calls)
