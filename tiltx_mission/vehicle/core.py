"""The vehicle link's core: the MAVSDK handles and the parts.

:class:`VehicleCore` holds the MAVSDK handles, the stream tasks and subscriptions, and the
parts: the events (:class:`~tiltx_mission.vehicle.connection.VehicleEvents`), the telemetry
(:class:`~tiltx_mission.vehicle.telemetry.Telemetry`: the state store, the origin, freshness)
and the mode judgement (:class:`~tiltx_mission.vehicle.mode_judge.ModeJudge`).
:class:`~tiltx_mission.vehicle.link.Vehicle` is built from layers over it: ``mode_changes``
under ``commands`` under ``link``; the link's module docstring has the conventions."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from tiltx_mission.clock import Clock
from tiltx_mission.messages import Event, EventLevel
from tiltx_mission.vehicle.connection import Connection, Listener, VehicleEvents, log
from tiltx_mission.vehicle.mode_judge import ModeJudge
from tiltx_mission.vehicle.telemetry import Telemetry

__all__ = ["Listener", "VehicleCore", "log"]


class VehicleCore:
    """The vehicle link's handles and parts (see the module docstring)."""

    def __init__(
        self,
        connection: Connection,
        *,
        clock: Clock,
        mode_window_s: float,
        event_queue_size: int,
        stale_after_s: float = 1.5,
    ) -> None:
        self.connection = connection
        self.clock = clock
        self._judge = ModeJudge(mode_window_s=mode_window_s)
        self._events = VehicleEvents(clock, event_queue_size, connection.loop)
        self.telemetry = Telemetry(clock, self._events, stale_after_s=stale_after_s)
        self._motor_task: asyncio.Task[None] | None = None
        self._takeoff_alt_m: float | None = None

    @property
    def url(self) -> str:
        return self.connection.url

    @property
    def system_id(self) -> int:
        """The vehicle's MAVLink system id."""
        return self.connection.system_id

    @property
    def mode_window_s(self) -> float:
        """Wall seconds after a mode command within which a mode of its chain is ours."""
        return self._judge.mode_window_s

    @property
    def events(self) -> asyncio.Queue[Event]:
        """The link's events (``Event.source == "vehicle"``; the oldest dropped when full)."""
        return self._events.queue

    def add_listener(self, callback: Listener) -> Callable[[], None]:
        """Call ``callback(event)`` for every event (in the loop's thread). Returns a function
        that removes it."""
        return self._events.add_listener(callback)

    def _emit(self, kind: str, message: str, level: EventLevel = EventLevel.info, **data: Any) -> None:
        self._events.emit(kind, message, level, **data)
