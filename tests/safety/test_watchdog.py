"""The loop-stall watchdog: the pure decision with a fake clock, and a really blocked loop."""

from __future__ import annotations

import asyncio
import threading

import pytest

from tiltx_mission.clock import FakeClock
from tiltx_mission.supervisor.watchdog import LoopWatchdog, StallDetector, is_stalled


@pytest.mark.parametrize(
    ("now", "last", "timeout", "expected"),
    [
        (10.0, None, 0.5, False),  # not armed before the first beat
        (10.0, 9.6, 0.5, False),
        (10.0, 9.5, 0.5, False),  # exactly at the limit: not yet
        (10.0, 9.49, 0.5, True),
        (10.0, 0.0, 0.5, True),
    ],
)
def test_is_stalled(now: float, last: float | None, timeout: float, expected: bool) -> None:
    assert is_stalled(now, last, timeout) is expected


def test_detector_reports_each_stall_once_and_the_recovery() -> None:
    d = StallDetector(0.5)
    assert d.check(0.0) is None
    d.beat(1.0)
    assert d.check(1.4) is None
    change = d.check(1.6)
    assert change is not None and change.kind == "stalled" and change.age_s == pytest.approx(0.6)
    assert d.check(2.0) is None and d.check(5.0) is None, "one report per stall"
    d.beat(5.1)
    rec = d.check(5.1)
    assert rec is not None and rec.kind == "recovered" and rec.age_s == pytest.approx(4.1)
    assert d.check(5.2) is None
    d.beat(5.3)
    again = d.check(6.0)
    assert again is not None and again.kind == "stalled", "re-armed after the recovery"
    with pytest.raises(ValueError):
        StallDetector(0)


def test_watchdog_with_injected_clock_calls_back_and_survives_callback_errors() -> None:
    clock = FakeClock(0.0)
    calls: list[tuple[str, float]] = []

    def on_stall(age: float) -> None:
        calls.append(("stall", age))
        raise RuntimeError("callback bug")

    wd = LoopWatchdog(0.5, on_stall, lambda d: calls.append(("recover", d)), clock=clock.now)
    wd.beat()
    clock.advance(0.3)
    assert wd.check_once() is None
    clock.advance(0.3)
    assert wd.check_once() is not None
    assert wd.stalled and wd.stalls == 1
    assert calls == [("stall", pytest.approx(0.6))]
    assert wd.callback_errors == 1 and isinstance(wd.last_error, RuntimeError)
    wd.beat()
    assert wd.check_once() is not None and not wd.stalled
    assert calls[-1] == ("recover", pytest.approx(0.6))


async def test_really_blocked_loop_is_noticed_from_the_thread() -> None:
    loop_thread = threading.get_ident()
    stalled = threading.Event()
    recovered = threading.Event()
    seen: dict[str, object] = {}

    def on_stall(age: float) -> None:
        seen["stall_thread"] = threading.get_ident()
        seen["age"] = age
        stalled.set()

    def on_recover(duration: float) -> None:
        seen["duration"] = duration
        recovered.set()

    async def blocking_task() -> None:
        # The fault under test: a coroutine that blocks the event loop (a synchronous wait). Only
        # the watchdog's thread can end it, by noticing the stall.
        seen["unblocked"] = stalled.wait(timeout=30)

    beats = 0

    async def beater(wd: LoopWatchdog) -> None:
        nonlocal beats
        while True:
            wd.beat()
            beats += 1
            await asyncio.sleep(0.01)

    with LoopWatchdog(0.2, on_stall, on_recover, check_period_s=0.01) as wd:
        task = asyncio.create_task(beater(wd))
        while beats < 3:  # the loop is running and beating
            await asyncio.sleep(0)
        await blocking_task()
        assert seen["unblocked"] is True, "the watchdog did not notice the blocked loop within 30 s"
        assert seen["stall_thread"] != loop_thread, "the callback must run on the watchdog's thread"
        assert isinstance(seen["age"], float) and seen["age"] > 0.2
        # the loop runs again: beats resume and the watchdog reports the recovery
        assert await asyncio.to_thread(recovered.wait, 30)
        assert not wd.stalled and wd.stalls == 1
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task


async def test_beat_forever_keeps_an_idle_loop_alive() -> None:
    clock = FakeClock(0.0)
    wd = LoopWatchdog(0.5, lambda age: None, clock=clock.now)
    task = asyncio.create_task(wd.beat_forever(0.001))
    while wd.detector.last_beat_s is None:
        await asyncio.sleep(0)
    clock.advance(0.4)
    last = wd.detector.last_beat_s
    while wd.detector.last_beat_s == last:
        await asyncio.sleep(0.001)
    assert wd.detector.last_beat_s == pytest.approx(0.4)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
