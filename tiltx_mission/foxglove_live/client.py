"""A small client of the Foxglove WebSocket protocol: connects, reads the server's channels,
subscribes and yields each message with its channel (for tests, the benchmark and a quick look
at a live server without the Foxglove app: ``python -m tiltx_mission.foxglove_live.client URL``)."""

from __future__ import annotations

import asyncio
import json
import struct
import sys
from collections.abc import AsyncIterator, Iterable
from dataclasses import dataclass
from typing import Any

from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Subprotocol

from tiltx_mission.foxglove_live.server import SUBPROTOCOLS

_HEADER = struct.Struct("<BIQ")


@dataclass(frozen=True)
class LiveMessage:
    topic: str
    channel: dict[str, Any]
    """The channel as advertised (``encoding``, ``schemaName``, ``schema``, ``schemaEncoding``)."""
    t_ns: int
    data: bytes


class FoxgloveClient:
    """``async with FoxgloveClient(url, token=...) as c``: ``c.channels`` (id → advertised channel)
    after the greeting; :meth:`subscribe`; ``async for m in c.messages()``."""

    def __init__(self, url: str, token: str | None = None, subprotocol: str = SUBPROTOCOLS[0]) -> None:
        self.url = url
        self.token = token
        self.subprotocol = subprotocol
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.statuses: list[dict[str, Any]] = []
        self._subs: dict[int, int] = {}
        self._ws: ClientConnection | None = None

    async def __aenter__(self) -> FoxgloveClient:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        self._ws = await connect(
            self.url,
            subprotocols=[Subprotocol(self.subprotocol)],
            additional_headers=headers,
            max_size=2**24,
        )
        while not (self.server_info and self.channels):
            self._text(await self._ws.recv())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._ws is not None:
            await self._ws.close()

    @property
    def ws(self) -> ClientConnection:
        assert self._ws is not None
        return self._ws

    def _text(self, raw: str | bytes) -> None:
        msg = json.loads(raw)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "advertise":
            self.channels.update({c["id"]: c for c in msg["channels"]})
        elif msg["op"] == "status":
            self.statuses.append(msg)

    async def subscribe(self, topics: Iterable[str] | None = None) -> None:
        """Subscribe to ``topics`` (all advertised channels when None)."""
        want = None if topics is None else set(topics)
        subs = []
        for cid, ch in self.channels.items():
            if (want is None or ch["topic"] in want) and cid not in self._subs.values():
                sid = len(self._subs) + 1
                self._subs[sid] = cid
                subs.append({"id": sid, "channelId": cid})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def messages(self) -> AsyncIterator[LiveMessage]:
        async for raw in self.ws:
            if isinstance(raw, str):
                self._text(raw)
                continue
            op, sid, t_ns = _HEADER.unpack_from(raw)
            if op != 0x01 or sid not in self._subs:
                raise ValueError(f"unexpected binary message (opcode {op}, subscription {sid})")
            ch = self.channels[self._subs[sid]]
            yield LiveMessage(ch["topic"], ch, t_ns, bytes(raw[_HEADER.size :]))


async def _main(url: str, seconds: float) -> None:
    counts: dict[str, int] = {}
    async with FoxgloveClient(url) as c:
        await c.subscribe()
        try:
            async with asyncio.timeout(seconds):
                async for m in c.messages():
                    counts[m.topic] = counts.get(m.topic, 0) + 1
        except TimeoutError:
            pass
    for topic, n in sorted(counts.items()):
        print(f"{topic:<22} {n / seconds:6.1f} Hz")


if __name__ == "__main__":  # pragma: no cover - a manual tool
    asyncio.run(_main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 5.0))
