"""A small server of the Foxglove WebSocket protocol on the ``websockets`` package, for the
Foxglove app (desktop or web) to show a run live.

Protocol (foxglove.websocket.v1, https://github.com/foxglove/ws-protocol ``docs/spec.md``; the
subprotocol ``foxglove.sdk.v1`` that current Foxglove apps and foxglove-sdk's own server speak is
the same protocol under a new name, and both are accepted, the newer first): on connecting, the
server sends ``serverInfo`` (no capabilities: clients can only watch) and one ``advertise`` of
every channel; a client sends ``subscribe`` (``{"id": N, "channelId": C}``, one subscription per
channel) and ``unsubscribe``; the server sends each message of a subscribed channel as a binary
*Message Data* frame: opcode ``0x01``, the subscription id (uint32 LE), the log time (uint64 LE,
Unix ns) and the message bytes (protobuf or JSON, as advertised).

Access (the link's rules, :mod:`tiltx_mission.link.auth`): loopback by default; any other address
needs an operator token file (:func:`~tiltx_mission.link.auth.check_bind`), and once a token
file is configured every client must present the operator or the observer token, either as
``Authorization: Bearer TOKEN`` or, since a browser cannot set that header (the Foxglove web
app), as ``?token=TOKEN`` in the URL; anything else gets HTTP 401 before any message. Both roles
may watch and nothing else exists. Browsers are allowed (Foxglove's web app is one): on a
token-less loopback server a web page in a local browser could read the channels too (read-only).

What a slow or hostile client costs (tested in tests/foxglove_live):

* :meth:`FoxgloveLiveServer.publish` is synchronous and never waits; a channel nobody subscribed
  to costs a dictionary lookup (:meth:`wants` lets the feed skip encoding altogether).
* Each client has a bounded outbox (:class:`ClientOutbox`): a state-like channel keeps only its
  newest message; an ordered one (events) keeps up to :data:`MAX_QUEUED_BYTES`, the oldest
  dropped and counted. A client that stops reading has its sends stall: after
  ``send_timeout_s`` it is disconnected (``client_stalled``).
* A client message larger than :data:`MAX_CLIENT_MESSAGE_BYTES` closes the connection (1009); a
  message that is not a JSON object with a known ``op``, a binary frame (clients may not
  publish), a bad subscription, is answered with a ``status`` warning and counted; after
  :data:`MAX_BAD_MESSAGES` the connection is closed (1008). At most one subscription per channel.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import http
import itertools
import json
import logging
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from tiltx_mission.link.auth import AUTH_HEADER, BEARER, Authenticator, check_bind, read_token_file

log = logging.getLogger(__name__)

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
DEFAULT_PORT = 8766
MAX_CLIENT_MESSAGE_BYTES = 2**16
"""Longest message a client may send (a subscription to every channel is < 2 kB)."""
MAX_BAD_MESSAGES = 10
MAX_QUEUED_BYTES = 2**20
"""Bytes of ordered messages (events) a client's outbox holds; the state-like channels keep one."""
REFUSAL_EVENTS = 20
"""Refused connection attempts reported one by one; after those, one report per
:data:`REFUSAL_PERIOD_S` with the count of the others."""
REFUSAL_PERIOD_S = 10.0
_DATA_HEADER = struct.Struct("<BIQ")


@dataclass(frozen=True)
class Channel:
    """A channel as advertised: ``schema`` is the schema text (a JSON schema, or the base64 of a
    protobuf ``FileDescriptorSet``). ``latest_only``: a slow client gets only the newest message."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str
    latest_only: bool

    def advert(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "topic": self.topic,
            "encoding": self.encoding,
            "schemaName": self.schema_name,
            "schema": self.schema,
            "schemaEncoding": self.schema_encoding,
        }


class ClientOutbox:
    """A client's pending messages: ``put`` never blocks (the event loop's thread), ``get`` waits.

    Latest-only channels have one slot each, kept at its place in the queue and overwritten by a
    newer message; the other channels' messages queue in order up to ``max_bytes``, beyond which
    the oldest of them is dropped (counted in ``dropped``)."""

    def __init__(self, max_bytes: int = MAX_QUEUED_BYTES) -> None:
        self.max_bytes = max_bytes
        self.dropped = 0
        self.closed = False
        self.queued_bytes = 0
        self._order: deque[Any] = deque()
        self._slots: dict[int, tuple[int, int, bytes]] = {}
        self._wakeup = asyncio.Event()

    def __len__(self) -> int:
        return len(self._order)

    def put(self, sub_id: int, channel: Channel, t_ns: int, data: bytes) -> None:
        if self.closed:
            return
        if channel.latest_only:
            old = self._slots.get(channel.id)
            if old is None:
                self._order.append(channel.id)
            else:
                self.queued_bytes -= len(old[2])
            self._slots[channel.id] = (sub_id, t_ns, data)
        else:
            while self.queued_bytes + len(data) > self.max_bytes and self._drop_oldest_ordered():
                pass
            self._order.append((sub_id, t_ns, data))
        self.queued_bytes += len(data)
        self._wakeup.set()

    def forget(self, channel_id: int) -> None:
        """Drop what waits of a channel (its subscription ended)."""
        slot = self._slots.pop(channel_id, None)
        if slot is not None:
            self.queued_bytes -= len(slot[2])
            self._order.remove(channel_id)

    def _drop_oldest_ordered(self) -> bool:
        for i, item in enumerate(self._order):
            if isinstance(item, tuple):
                del self._order[i]
                self.queued_bytes -= len(item[2])
                self.dropped += 1
                return True
        return False

    def close(self) -> None:
        self.closed = True
        self._wakeup.set()

    async def get(self) -> tuple[int, int, bytes] | None:
        while not self._order:
            if self.closed:
                return None
            self._wakeup.clear()
            await self._wakeup.wait()
        item = self._order.popleft()
        if not isinstance(item, tuple):
            item = self._slots.pop(item)
        self.queued_bytes -= len(item[2])
        return item


@dataclass
class LiveClient:
    """A connected Foxglove client, as :attr:`FoxgloveLiveServer.clients` reports it."""

    name: str
    role: str
    peer: str
    outbox: ClientOutbox = field(repr=False)
    subscriptions: dict[int, int] = field(default_factory=dict)
    """subscription id → channel id"""
    by_channel: dict[int, int] = field(default_factory=dict)
    """channel id → subscription id"""
    bad_messages: int = 0
    sent: int = 0
    sending_since: float | None = None
    """time.monotonic() when the send under way began (None: none); the server's watchdog
    disconnects a client whose send has waited longer than ``send_timeout_s``."""


class FoxgloveLiveServer:
    """The live Foxglove server. ``add_channel`` before or after :meth:`start` (clients get an
    ``advertise``); :meth:`publish` from the event loop's thread; :meth:`stop` at the end.

    ``on_event(level, kind, message, data)`` receives the server's own events (clients that
    connect, leave, are refused, stall or misbehave), for the flight log; ``rate_clock`` times
    the bound on refusal reports (tests inject one)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        token_file: Path | str | None = None,
        observer_token_file: Path | str | None = None,
        name: str = "tiltx-mission",
        on_event: Callable[[str, str, str, dict[str, Any]], None] | None = None,
        send_timeout_s: float = 5.0,
        max_queued_bytes: int = MAX_QUEUED_BYTES,
        ping_interval_s: float | None = 5.0,
        rate_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        tf = Path(token_file) if token_file is not None else None
        check_bind(host, tf)
        op = read_token_file(tf, what="operator token file") if tf is not None else None
        ob = read_token_file(observer_token_file, what="observer token file") if observer_token_file else None
        self._auth = Authenticator(op, ob)
        self.host = host
        self.requested_port = port
        self.name = name
        self.on_event = on_event
        self.send_timeout_s = send_timeout_s
        self.max_queued_bytes = max_queued_bytes
        self.ping_interval_s = ping_interval_s
        self._rate_clock = rate_clock
        self._channels: dict[int, Channel] = {}
        self._ids = itertools.count(1)
        self._names = itertools.count(1)
        self._clients: dict[ServerConnection, LiveClient] = {}
        self._watchers: dict[int, int] = {}
        """channel id → number of subscriptions to it (0 or absent: publish does nothing)"""
        self._roles: dict[ServerConnection, str] = {}
        self._server: Server | None = None
        self._watch_task: asyncio.Task[None] | None = None
        self._port: int | None = None
        self._session = str(time.time_ns())
        self._refusals = 0
        self._refusal_report_t = -float("inf")
        self._refusals_unreported = 0
        self._made: dict[int, int] = {}
        """channel id → subscriptions made to it so far (:meth:`subscriptions_made`)"""
        self._greeting: dict[int, tuple[int, bytes]] = {}
        """channel id → the message a new subscriber gets first (set with ``publish(greet=True)``)"""

    # ------------------------------------------------------------------ channels
    def add_channel(
        self,
        topic: str,
        *,
        encoding: str,
        schema_name: str,
        schema: bytes | str,
        schema_encoding: str,
        latest_only: bool,
    ) -> int:
        """Register a channel; returns its id. A protobuf schema (bytes) is advertised base64."""
        if isinstance(schema, bytes):
            text = base64.b64encode(schema).decode() if schema_encoding == "protobuf" else schema.decode()
        else:
            text = schema
        ch = Channel(next(self._ids), topic, encoding, schema_name, text, schema_encoding, latest_only)
        self._channels[ch.id] = ch
        if self._clients:
            msg = json.dumps({"op": "advertise", "channels": [ch.advert()]})
            for ws in list(self._clients):
                self._send_text_soon(ws, msg)
        return ch.id

    @property
    def channels(self) -> list[Channel]:
        return list(self._channels.values())

    def channel_id(self, topic: str) -> int:
        return next(c.id for c in self._channels.values() if c.topic == topic)

    def wants(self, channel_id: int) -> bool:
        """Someone is subscribed to the channel (the feed encodes only then)."""
        return self._watchers.get(channel_id, 0) > 0

    def subscriptions_made(self, channel_id: int) -> int:
        """How many subscriptions to the channel were ever made (the feed sends a full scene to a
        new subscriber when this changes)."""
        return self._made.get(channel_id, 0)

    @property
    def watched(self) -> bool:
        """Someone is subscribed to any channel."""
        return any(self._watchers.values())

    def publish(self, channel_id: int, t_ns: int, data: bytes, *, greet: bool = False) -> None:
        """Queue a message to every subscriber of the channel; never waits. ``greet``: also keep it
        as what a later subscriber of the channel gets first (e.g. a scene with every entity)."""
        if greet:
            self._greeting[channel_id] = (t_ns, data)
        if not self._watchers.get(channel_id):
            return
        ch = self._channels[channel_id]
        for client in self._clients.values():
            sub = client.by_channel.get(channel_id)
            if sub is not None:
                client.outbox.put(sub, ch, t_ns, data)

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> int:
        if self._server is not None:
            raise RuntimeError("FoxgloveLiveServer already started")
        self._server = await serve(
            self._handle,
            self.host,
            self.requested_port,
            process_request=self._process_request,
            subprotocols=list(SUBPROTOCOLS),  # type: ignore[arg-type]
            max_size=MAX_CLIENT_MESSAGE_BYTES,
            compression=None,
            ping_interval=self.ping_interval_s,
            ping_timeout=self.send_timeout_s if self.ping_interval_s else None,
            close_timeout=1.0,
        )
        self._port = int(self._server.sockets[0].getsockname()[1])
        self._watch_task = asyncio.create_task(self._watchdog(), name="foxglove-live-watchdog")
        log.info("Foxglove live server on ws://%s:%d", self.host, self._port)
        return self._port

    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("FoxgloveLiveServer not started")
        return self._port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def clients(self) -> list[LiveClient]:
        return list(self._clients.values())

    async def stop(self) -> None:
        if self._watch_task is not None:
            self._watch_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch_task
            self._watch_task = None
        for client in self._clients.values():
            client.outbox.close()
        if self._server is not None:
            self._server.close(close_connections=True)
            await self._server.wait_closed()
            self._server = None

    async def __aenter__(self) -> FoxgloveLiveServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ------------------------------------------------------------------ connections
    def _emit(self, level: str, kind: str, message: str, **data: Any) -> None:
        log.log(logging.WARNING if level == "warning" else logging.INFO, "%s", message)
        if self.on_event is not None:
            try:
                self.on_event(level, kind, message, data)
            except Exception:  # the server must not die of its observer
                log.exception("Foxglove live server on_event callback failed")

    def _refused(self, peer: str, reason: str) -> None:
        self._refusals += 1
        now = self._rate_clock()
        if self._refusals > REFUSAL_EVENTS and now - self._refusal_report_t < REFUSAL_PERIOD_S:
            self._refusals_unreported += 1
            return
        self._refusal_report_t = now
        more = self._refusals_unreported
        self._refusals_unreported = 0
        extra = f" (and {more} more refused attempts not reported one by one)" if more else ""
        self._emit(
            "warning",
            "foxglove_auth_refused",
            f"refused a Foxglove connection from {peer}: {reason}{extra}",
            peer=peer,
            reason=reason,
            suppressed=more,
        )

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        peer = _peer(conn)
        authorization = request.headers.get(AUTH_HEADER)
        if authorization is None:
            tokens = parse_qs(urlsplit(request.path).query).get("token")
            if tokens:
                authorization = BEARER + tokens[0]
        role, reason = self._auth.role_for(authorization)
        if role is None:
            self._refused(peer, reason)
            return conn.respond(http.HTTPStatus.UNAUTHORIZED, "unauthorized\n")
        self._roles[conn] = role
        return None

    async def _handle(self, ws: ServerConnection) -> None:
        role = self._roles.pop(ws, "observer")
        peer = _peer(ws)
        client = LiveClient(
            f"foxglove-{role}@{peer}#{next(self._names)}", role, peer, ClientOutbox(self.max_queued_bytes)
        )
        self._clients[ws] = client
        self._emit("info", "foxglove_client_connected", f"Foxglove client {client.name} connected", client=client.name)
        sender = asyncio.create_task(self._send_loop(ws, client), name=f"foxglove-send-{client.name}")
        reason = "closed"
        try:
            await ws.send(
                json.dumps(
                    {
                        "op": "serverInfo",
                        "name": self.name,
                        "capabilities": [],
                        "metadata": {"subprotocol": ws.subprotocol or ""},
                        "sessionId": self._session,
                    }
                )
            )
            await ws.send(json.dumps({"op": "advertise", "channels": [c.advert() for c in self._channels.values()]}))
            async for raw in ws:
                refusal = self._on_message(ws, client, raw)
                if refusal is not None:
                    reason = f"closed by the server: {refusal}"
                    await ws.close(1008, refusal[:120])
                    break
        except ConnectionClosed as exc:
            if exc.rcvd is None and exc.sent is not None and exc.sent.code == 1009:
                reason = f"closed by the server: message larger than {MAX_CLIENT_MESSAGE_BYTES} bytes"
            else:
                reason = f"connection lost ({exc.rcvd.code if exc.rcvd else 'no close frame'})"
        finally:
            self._clients.pop(ws, None)
            for ch in client.subscriptions.values():
                self._watchers[ch] -= 1
            client.subscriptions.clear()
            client.by_channel.clear()
            client.outbox.close()
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
            self._emit(
                "info",
                "foxglove_client_disconnected",
                f"Foxglove client {client.name} disconnected ({reason}; {client.sent} messages sent, "
                f"{client.outbox.dropped} dropped)",
                client=client.name,
                reason=reason,
                sent=client.sent,
                dropped=client.outbox.dropped,
            )

    async def _send_loop(self, ws: ServerConnection, client: LiveClient) -> None:
        while True:
            item = await client.outbox.get()
            if item is None:
                return
            sub, t_ns, data = item
            client.sending_since = time.monotonic()  # (no timeout per send: the watchdog's check is cheaper)
            try:
                await ws.send(_DATA_HEADER.pack(0x01, sub, t_ns) + data)
            except ConnectionClosed:
                return
            client.sending_since = None
            client.sent += 1

    async def _watchdog(self) -> None:
        """Once a second: a client whose send has waited more than ``send_timeout_s`` (it stopped
        reading and the socket's buffers are full) is disconnected."""
        while True:
            await asyncio.sleep(min(1.0, self.send_timeout_s / 2))
            now = time.monotonic()
            for ws, client in list(self._clients.items()):
                since = client.sending_since
                if since is not None and now - since > self.send_timeout_s:
                    client.sending_since = None
                    self._emit(
                        "warning",
                        "foxglove_client_stalled",
                        f"Foxglove client {client.name} took no data for {self.send_timeout_s:g} s; disconnecting it",
                        client=client.name,
                    )
                    ws.transport.abort()

    def _send_text_soon(self, ws: ServerConnection, text: str) -> None:
        async def send() -> None:
            with contextlib.suppress(ConnectionClosed):
                await ws.send(text)

        task = asyncio.ensure_future(send())
        task.add_done_callback(lambda t: t.exception() if not t.cancelled() else None)

    def _status(self, ws: ServerConnection, level: int, message: str) -> None:
        self._send_text_soon(ws, json.dumps({"op": "status", "level": level, "message": message[:500]}))

    def _on_message(self, ws: ServerConnection, client: LiveClient, raw: str | bytes) -> str | None:
        """Handle one client message; returns why to close the connection, or None."""
        problem = self._apply(client, raw)
        if problem is None:
            return None
        client.bad_messages += 1
        if client.bad_messages > MAX_BAD_MESSAGES:
            self._emit(
                "warning",
                "foxglove_bad_message",
                f"Foxglove client {client.name}: more than {MAX_BAD_MESSAGES} bad messages ({problem}); disconnected it",
                client=client.name,
            )
            return f"more than {MAX_BAD_MESSAGES} bad messages"
        if client.bad_messages == 1:
            self._emit(
                "warning", "foxglove_bad_message", f"Foxglove client {client.name}: {problem}", client=client.name
            )
        self._status(ws, 1, problem)
        return None

    def _apply(self, client: LiveClient, raw: str | bytes) -> str | None:
        """Apply a subscribe/unsubscribe; returns the problem with anything else, or None."""
        if isinstance(raw, bytes):
            return "binary messages are not accepted (this server has no clientPublish or services)"
        try:
            msg = json.loads(raw)
        except (ValueError, RecursionError):
            return "not JSON"
        if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
            return "not a JSON object with an 'op'"
        op = msg["op"]
        if op == "subscribe":
            subs = msg.get("subscriptions")
            if not isinstance(subs, list):
                return "subscribe: 'subscriptions' must be a list"
            problems = [p for p in (self._subscribe(client, s) for s in subs[: len(self._channels) + 1]) if p]
            if len(subs) > len(self._channels):
                problems.append(f"subscribe: more subscriptions than the {len(self._channels)} channels")
            return "; ".join(problems[:3]) or None
        if op == "unsubscribe":
            ids = msg.get("subscriptionIds")
            if not isinstance(ids, list):
                return "unsubscribe: 'subscriptionIds' must be a list"
            unknown = 0
            for sid in ids[: len(self._channels) + 1]:
                ch = client.subscriptions.pop(sid, None) if isinstance(sid, int) else None
                if ch is None:
                    unknown += 1
                    continue
                del client.by_channel[ch]
                self._watchers[ch] -= 1
                client.outbox.forget(ch)
            return f"unsubscribe: {unknown} unknown subscription id(s)" if unknown else None
        return f"unsupported op {op[:40]!r} (this server only takes subscribe and unsubscribe)"

    def _subscribe(self, client: LiveClient, sub: Any) -> str | None:
        if not isinstance(sub, dict):
            return "subscribe: a subscription must be an object"
        sid, cid = sub.get("id"), sub.get("channelId")
        if not (isinstance(sid, int) and isinstance(cid, int) and _uint32(sid) and _uint32(cid)):
            return "subscribe: 'id' and 'channelId' must be unsigned 32-bit integers"
        if cid not in self._channels:
            return f"subscribe: no channel {cid}"
        if sid in client.subscriptions:
            return f"subscribe: subscription id {sid} is in use"
        if cid in client.by_channel:
            return f"subscribe: channel {cid} is already subscribed"
        client.subscriptions[sid] = cid
        client.by_channel[cid] = sid
        self._watchers[cid] = self._watchers.get(cid, 0) + 1
        self._made[cid] = self._made.get(cid, 0) + 1
        greeting = self._greeting.get(cid)
        if greeting is not None:
            client.outbox.put(sid, self._channels[cid], *greeting)
        return None


def _uint32(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**32


def _peer(conn: ServerConnection) -> str:
    addr = conn.remote_address
    if isinstance(addr, tuple) and len(addr) >= 2:
        host = str(addr[0])
        return f"[{host}]:{addr[1]}" if ":" in host else f"{host}:{addr[1]}"
    return str(addr)


def parse_address(text: str, *, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``[HOST:]PORT`` (``8766``, ``0.0.0.0:8766``, ``[::1]:8766``) → (host, port); ValueError."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = default_host, text
    host = host.strip("[]") or default_host
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: expected [HOST:]PORT with a port 0-65535")
    return host, int(port)


__all__: Sequence[str] = [
    "DEFAULT_PORT",
    "SUBPROTOCOLS",
    "Channel",
    "ClientOutbox",
    "FoxgloveLiveServer",
    "LiveClient",
    "parse_address",
]
