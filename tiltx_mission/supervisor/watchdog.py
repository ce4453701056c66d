"""The loop-stall watchdog: a thread outside the asyncio event loop that notices when the loop
stops running (a blocking call, a busy task, a deadlock).

Why it is needed: MAVSDK's core thread keeps re-sending the last offboard setpoint by itself, so a
stalled supervisor loop is invisible to PX4's offboard-loss failsafe
(``/work/shared/notes/mavsdk.md``). The supervisor must notice on its own.

How it works: a task on the loop calls :meth:`LoopWatchdog.beat` regularly (``await
watchdog.beat_forever(interval_s)`` in the task group). The thread wakes every ``check_period_s``
and asks the pure :class:`StallDetector` whether the last beat is older than ``timeout_s``. On a
stall it calls ``on_stall(stalled_for_s)`` **from the thread**, once per stall; when beats resume
it calls ``on_recover(stall_duration_s)``. The supervisor's ``on_stall`` must not need the loop: it
commands a retract through the servo bus directly (its own lock) and writes the flight log (which
is thread-safe), e.g. via :meth:`~tiltx_mission.supervisor.safety.SafetyMonitor.note_loop_stall`.

Time: wall-clock monotonic seconds (``time.monotonic``) by default — a blocked loop is a real-time
problem, so the timeout is not scaled by ``--time-scale``. Tests inject a clock into
:class:`StallDetector`.

An exception in a callback is caught, counted in :attr:`LoopWatchdog.callback_errors` (with the
last one in :attr:`LoopWatchdog.last_error`) and the thread keeps watching.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


def is_stalled(now_s: float, last_beat_s: float | None, timeout_s: float) -> bool:
    """The pure decision: the last beat is older than the timeout. No beat yet = not stalled
    (the watchdog is armed by the first beat)."""
    return last_beat_s is not None and now_s - last_beat_s > timeout_s


@dataclass(frozen=True)
class StallChange:
    kind: str  # "stalled" or "recovered"
    age_s: float
    """For "stalled": time since the last beat; for "recovered": how long the stall lasted."""


class StallDetector:
    """Pure state machine over beats and checks, time passed in: :meth:`check` returns a
    ``stalled`` change once per stall and a ``recovered`` change at the first check after beats
    resume."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError("stall timeout must be positive")
        self.timeout_s = float(timeout_s)
        self.last_beat_s: float | None = None
        self.stalled = False
        self._stall_from_s: float | None = None

    def beat(self, now_s: float) -> None:
        self.last_beat_s = now_s

    def check(self, now_s: float) -> StallChange | None:
        stalled = is_stalled(now_s, self.last_beat_s, self.timeout_s)
        if stalled and not self.stalled:
            self.stalled = True
            self._stall_from_s = self.last_beat_s
            assert self.last_beat_s is not None
            return StallChange("stalled", now_s - self.last_beat_s)
        if self.stalled and not stalled:
            self.stalled = False
            assert self.last_beat_s is not None and self._stall_from_s is not None
            return StallChange("recovered", self.last_beat_s - self._stall_from_s)
        return None


class LoopWatchdog:
    """``LoopWatchdog(timeout_s, on_stall, on_recover=None)``; :meth:`start` the thread,
    :meth:`beat` from the loop, :meth:`stop` at the end (also a context manager)."""

    def __init__(
        self,
        timeout_s: float,
        on_stall: Callable[[float], None],
        on_recover: Callable[[float], None] | None = None,
        *,
        check_period_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.detector = StallDetector(timeout_s)
        self.on_stall = on_stall
        self.on_recover = on_recover
        self.check_period_s = check_period_s if check_period_s is not None else max(0.005, timeout_s / 10)
        self.clock = clock
        self.stalls = 0
        self.callback_errors = 0
        self.last_error: BaseException | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def stalled(self) -> bool:
        """A stall is in progress (the thread saw it and beats have not resumed)."""
        with self._lock:
            return self.detector.stalled

    def beat(self) -> None:
        """Called from the event loop: 'I am alive'. Cheap; thread-safe."""
        now = self.clock()
        with self._lock:
            self.detector.beat(now)

    async def beat_forever(self, interval_s: float | None = None) -> None:
        """A task for the supervisor's task group: beat every ``interval_s`` (default a quarter of
        the timeout) until cancelled."""
        interval = interval_s if interval_s is not None else self.detector.timeout_s / 4
        while True:
            self.beat()
            await asyncio.sleep(interval)

    def check_once(self) -> StallChange | None:
        """One check, with callbacks (what the thread does each period; usable in tests)."""
        now = self.clock()
        with self._lock:
            change = self.detector.check(now)
        if change is None:
            return None
        callback = self.on_stall if change.kind == "stalled" else self.on_recover
        if change.kind == "stalled":
            self.stalls += 1
        if callback is not None:
            try:
                callback(change.age_s)
            except Exception as exc:  # the watchdog must keep watching
                self.callback_errors += 1
                self.last_error = exc
        return change

    def _run(self) -> None:
        while not self._stop.wait(self.check_period_s):
            self.check_once()

    def start(self) -> LoopWatchdog:
        if self._thread is not None:
            raise RuntimeError("watchdog already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="loop-watchdog", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def __enter__(self) -> LoopWatchdog:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
