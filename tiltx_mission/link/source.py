"""What a dashboard reads from: a *source* of link messages that can also take commands.

Two implementations: :class:`tiltx_mission.link.client.LinkClient` (over the WebSocket link, on
the ground station) and :class:`LocalSource` (in-process, ``tiltx-mission run --tui``), which
:meth:`tiltx_mission.link.server.LinkServer.local_source` hands out. Both yield the same items:
the :data:`tiltx_mission.messages.LinkMessage` models the supervisor publishes (except replies,
which :meth:`send_command` returns), and :class:`LinkStatus` items whenever the connection comes
up or goes down.

Flow control (the :class:`Outbox` of every subscriber): the supervisor's ``publish`` never waits.
State messages coalesce: at most one state message waits per subscriber, and a newer one is
merged into it (:func:`merge_state`), so a slow subscriber gets the newest state and loses
nothing but intermediate samples. Events, safety decisions and replies queue in order up to a
bound; beyond it the oldest is dropped and counted (``Outbox.dropped``).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from tiltx_mission.messages import CommandReply, OperatorCommand, ReplyMsg, StateMsg

Role = Literal["operator", "observer"]


@dataclass(frozen=True)
class LinkStatus:
    """The connection came up (``connected``, with the role the server granted) or went down
    (``reason`` says why: refused, closed, unreachable, the run ended). ``attempt`` counts
    connection attempts."""

    connected: bool
    reason: str = ""
    role: Role | None = None
    attempt: int = 0
    ended: bool = False
    """The supervisor closed the link on purpose because the run is over (``run_ended``, close
    code 4000): not a loss, and nothing to reconnect to."""


class LinkUnavailable(Exception):
    """A command could not be delivered, or its reply did not arrive (the message says which)."""


@runtime_checkable
class DashboardSource(Protocol):
    """The small interface the dashboard needs (LinkClient and LocalSource provide it)."""

    def __aiter__(self) -> AsyncIterator[object]: ...

    async def send_command(self, command: OperatorCommand) -> CommandReply: ...

    async def close(self) -> None: ...


def merge_state(old: StateMsg, new: StateMsg) -> StateMsg:
    """The state after ``new`` arrived on top of ``old``: parts that ``new`` carries replace
    those of ``old``; parts it leaves out (None) keep their last value."""
    return StateMsg(
        vehicle=new.vehicle if new.vehicle is not None else old.vehicle,
        manipulator=new.manipulator if new.manipulator is not None else old.manipulator,
        mission=new.mission if new.mission is not None else old.mission,
        guidance=new.guidance if new.guidance is not None else old.guidance,
    )


_STATE = object()  # marks the place of the (single, coalesced) pending state in the queue


class Outbox:
    """A subscriber's queue: ``put`` is synchronous and never blocks (call it from the event
    loop's thread); ``get`` waits for the next message, or returns None once closed."""

    def __init__(self, max_items: int = 1000) -> None:
        self.max_items = max_items
        self.dropped = 0
        self.closed = False
        self._items: deque[object] = deque()
        self._state: StateMsg | None = None
        self._wakeup = asyncio.Event()

    def __len__(self) -> int:
        return len(self._items)

    def put(self, msg: object) -> None:
        if self.closed:
            return
        if isinstance(msg, StateMsg):
            if self._state is None:
                self._state = msg
                self._items.append(_STATE)
            else:
                self._state = merge_state(self._state, msg)
        else:
            if len(self._items) >= self.max_items:
                self._drop_oldest_other()
            self._items.append(msg)
        self._wakeup.set()

    def _drop_oldest_other(self) -> None:
        for i, item in enumerate(self._items):
            if item is not _STATE:
                del self._items[i]
                self.dropped += 1
                return

    def close(self) -> None:
        self.closed = True
        self._wakeup.set()

    async def get(self) -> object | None:
        while not self._items:
            if self.closed:
                return None
            self._wakeup.clear()
            await self._wakeup.wait()
        item = self._items.popleft()
        if item is _STATE:
            item, self._state = self._state, None
        return item


class LocalSource:
    """An in-process subscriber of a :class:`~tiltx_mission.link.server.LinkServer`.

    It receives what a WebSocket client with the same role receives (hello, the latest full
    state, the recent event backlog, then the fan-out) through an :class:`Outbox`; commands go
    straight to the server's command handler (and are refused for observers the same way)."""

    def __init__(
        self,
        role: Role,
        handle_command: Callable[[OperatorCommand], Awaitable[CommandReply]],
        on_close: Callable[[LocalSource], None],
        max_items: int = 1000,
    ) -> None:
        self.role: Role = role
        self.outbox = Outbox(max_items)
        self._handle_command = handle_command
        self._on_close = on_close
        self.outbox.put(LinkStatus(connected=True, role=role, attempt=1))

    def deliver(self, msg: object) -> None:
        self.outbox.put(msg)

    def __aiter__(self) -> AsyncIterator[object]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[object]:
        while True:
            item = await self.outbox.get()
            if item is None:
                return
            if isinstance(item, ReplyMsg):
                continue  # replies are what send_command returns
            yield item

    async def send_command(self, command: OperatorCommand) -> CommandReply:
        if self.outbox.closed:
            raise LinkUnavailable("the local source is closed")
        return await self._handle_command(command)

    async def close(self) -> None:
        if not self.outbox.closed:
            self.outbox.close()
            self._on_close(self)


__all__ = ["DashboardSource", "LinkStatus", "LinkUnavailable", "LocalSource", "Outbox", "Role", "merge_state"]
