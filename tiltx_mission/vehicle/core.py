"""The vehicle link's core: its state and its events.

:class:`VehicleCore` sets everything the link holds in ``__init__``: the MAVSDK handles, the
telemetry values (``_s``, copied by :attr:`~tiltx_mission.vehicle.link.Vehicle.state`), the
origin of our positions (PX4's home latched at arming), what the mode judgement keeps (the
modes seen, CURRENT_MODE, the command's expected chain, late acks), and the event queue and
listeners. ``_emit`` makes an event (``source == "vehicle"``): logged, queued on ``events``
(the oldest dropped when full), given to every listener; ``_emit_threadsafe`` does it from
MAVSDK's callback thread.

:class:`~tiltx_mission.vehicle.link.Vehicle` is built from layers, one concern a module of this
package, each a subclass of :class:`VehicleCore` sharing this one state: ``mode_changes``
(whose mode change) under ``commands`` under ``telemetry``, and ``link`` (connect, close) on
top; the link's module docstring has the conventions."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

from tiltx_mission.clock import Clock, Wakeup
from tiltx_mission.messages import Event, EventLevel
from tiltx_mission.vehicle.mode_judge import ModeJudge

log = logging.getLogger("tiltx_mission.vehicle.link")
"""The link's one logger, for all its modules (named as before the split)."""


Listener = Callable[[Event], Any]


class VehicleCore:
    """The vehicle link's state and events (see the module docstring)."""

    def __init__(self, url: str, *, clock: Clock, mode_window_s: float, event_queue_size: int) -> None:
        self.url = url
        self.clock = clock
        self._judge = ModeJudge(mode_window_s=mode_window_s)
        self.stale_after_s = 1.5
        self.events: asyncio.Queue[Event] = asyncio.Queue(maxsize=event_queue_size)
        self._listeners: list[Listener] = []
        self._mavsdk: Any = None
        self._system: Any = None
        self._telemetry: Any = None
        self._action: Any = None
        self._direct: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self._thread_subscriptions: list[tuple[Callable[[Any], None], Any]] = []  # (unsubscribe, handle)
        self._update = Wakeup()  # see wait_update
        self._closed = False
        self._s: dict[str, Any] = {}
        # The origin of our positions: PX4's home latched at arming (before the first arming,
        # PX4's current home); PX4's later moves of its home are events, not applied.
        self._home: tuple[float, float, float] | None = None  # origin: lat, lon, alt AMSL
        self._home_local = (0.0, 0.0, 0.0)  # origin in PX4's local frame
        self._px4_home: tuple[float, float, float] | None = None
        self._px4_home_local = (0.0, 0.0, 0.0)
        self._home_latched = False
        self._raw_local: tuple[float, float, float] | None = None  # PX4's local position, last
        # PX4's local position, last seen with the vehicle disarmed and standing still: where the
        # next arming latches our origin. (PX4's armed state comes with its heartbeat, up to a
        # second late: by then our takeoff may have lifted the vehicle.)
        self._ground_local: tuple[float, float, float] | None = None
        self._latched_this_arming = False  # by arm()'s ack, before the armed state came
        self._direct_subs: list[Any] = []
        self._motor_task: asyncio.Task[None] | None = None
        self._last_mode_wall: float | None = None
        self._last_status: tuple[float, str] | None = None
        self._position_lost = False
        self._takeoff_alt_m: float | None = None
        self._pos_wall = -math.inf  # when the last local / global position arrived
        self._global_wall = -math.inf
        self.system_id: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def mode_window_s(self) -> float:
        """Wall seconds after a mode command within which a mode of its chain is ours."""
        return self._judge.mode_window_s

    # ------------------------------------------------------------------ events

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(event)`` for every event (in the loop's thread). Returns a function
        that removes it."""
        self._listeners.append(callback)
        return lambda: self._listeners.remove(callback) if callback in self._listeners else None

    def _emit(self, kind: str, message: str, level: EventLevel = EventLevel.info, **data: Any) -> None:
        ev = Event(t_s=self.clock.now(), level=level, source="vehicle", kind=kind, message=message, data=data)
        log.log(
            logging.WARNING if level in (EventLevel.warning, EventLevel.error, EventLevel.critical) else logging.INFO,
            "%s: %s",
            kind,
            message,
        )
        if self.events.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.events.get_nowait()
        self.events.put_nowait(ev)
        for cb in list(self._listeners):
            try:
                cb(ev)
            except Exception:
                log.exception("vehicle event listener failed")

    def _emit_threadsafe(self, kind: str, message: str, **data: Any) -> None:
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(lambda: self._emit(kind, message, EventLevel.info, **data))
