"""Wrappers of a dashboard's source (:class:`~tiltx_mission.link.source.DashboardSource`) for
``monitor``: :class:`ReadOnlySource` (``--read-only``, the web dashboard's observer view) and
:class:`TeeSource` (``--foxglove``: every item also to the live Foxglove feed)."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable

from tiltx_mission.link.source import DashboardSource, LinkStatus
from tiltx_mission.messages import CommandReply, HelloMsg, OperatorCommand

log = logging.getLogger(__name__)

READ_ONLY_REASON = "this is a read-only view (commands need the operator's dashboard or token)"


class ReadOnlySource:
    """The items of ``source`` with the role made ``observer`` (so the dashboard shows the command
    keys disabled), and every command refused here, whatever role the link granted: the view
    stays read-only even on a link that has no tokens (loopback) or with the operator's token."""

    def __init__(self, source: DashboardSource) -> None:
        self.source = source

    def __aiter__(self) -> AsyncIterator[object]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[object]:
        async for item in self.source:
            if isinstance(item, HelloMsg) and item.role != "observer":
                item = item.model_copy(update={"role": "observer"})
            elif isinstance(item, LinkStatus) and item.role not in (None, "observer"):
                item = LinkStatus(item.connected, item.reason, "observer", item.attempt, item.ended)
            yield item

    async def send_command(self, command: OperatorCommand) -> CommandReply:
        return CommandReply(command=command.command, accepted=False, reason=READ_ONLY_REASON)

    async def close(self) -> None:
        await self.source.close()


class TeeSource:
    """The items of ``source``, each also handed to ``on_item`` first (a failure there is logged
    once and does not stop the dashboard); commands pass through."""

    def __init__(self, source: DashboardSource, on_item: Callable[[object], None]) -> None:
        self.source = source
        self.on_item = on_item
        self._failed = False

    def __aiter__(self) -> AsyncIterator[object]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[object]:
        async for item in self.source:
            if not self._failed:
                try:
                    self.on_item(item)
                except Exception:
                    self._failed = True
                    log.exception("the live Foxglove feed failed; the dashboard goes on without it")
            yield item

    async def send_command(self, command: OperatorCommand) -> CommandReply:
        return await self.source.send_command(command)

    async def close(self) -> None:
        await self.source.close()
