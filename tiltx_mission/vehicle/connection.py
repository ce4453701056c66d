"""The vehicle link's plumbing: its events.

:class:`VehicleEvents` owns the link's event queue and listeners: :meth:`~VehicleEvents.emit`
makes an :class:`~tiltx_mission.messages.Event` (``source == "vehicle"``), logs it, queues it
(the oldest dropped when the queue is full) and gives it to every listener, in the loop's
thread; :meth:`~VehicleEvents.emit_threadsafe` does it from MAVSDK's callback thread."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from typing import Any

from tiltx_mission.clock import Clock
from tiltx_mission.messages import Event, EventLevel

log = logging.getLogger("tiltx_mission.vehicle.link")
"""The link's one logger, for all its modules (named as before the split)."""

Listener = Callable[[Event], Any]


class VehicleEvents:
    """The link's events (see the module docstring). ``t_s`` of an event is ``clock``'s."""

    def __init__(self, clock: Clock, queue_size: int, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.clock = clock
        self.queue: asyncio.Queue[Event] = asyncio.Queue(maxsize=queue_size)
        self._listeners: list[Listener] = []
        self._loop = loop

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(event)`` for every event (in the loop's thread). Returns a function
        that removes it."""
        self._listeners.append(callback)
        return lambda: self._listeners.remove(callback) if callback in self._listeners else None

    def emit(self, kind: str, message: str, level: EventLevel = EventLevel.info, **data: Any) -> None:
        ev = Event(t_s=self.clock.now(), level=level, source="vehicle", kind=kind, message=message, data=data)
        log.log(
            logging.WARNING if level in (EventLevel.warning, EventLevel.error, EventLevel.critical) else logging.INFO,
            "%s: %s",
            kind,
            message,
        )
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
        self.queue.put_nowait(ev)
        for cb in list(self._listeners):
            try:
                cb(ev)
            except Exception:
                log.exception("vehicle event listener failed")

    def emit_threadsafe(self, kind: str, message: str, **data: Any) -> None:
        """:meth:`emit` (level info) from another thread: in the loop's, soon."""
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(RuntimeError):  # the loop is closing
            loop.call_soon_threadsafe(lambda: self.emit(kind, message, EventLevel.info, **data))
