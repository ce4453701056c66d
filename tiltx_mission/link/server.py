"""The supervisor's side of the link: a WebSocket server that fans the supervisor's state out to
dashboards and hands their commands to the supervisor.

Protocol: one JSON object per WebSocket text frame, each a :data:`tiltx_mission.messages.LinkMessage`
(discriminated by ``type``). Server → client: ``hello`` first (the client's role), then the latest
full ``state`` (if any), the recent ``event``/``safety`` backlog, then everything published, and
a ``reply`` to each command. Client → server: only ``command`` messages. Authentication and roles:
:mod:`tiltx_mission.link.auth`.

The end of a run: :meth:`LinkServer.stop` sends every subscriber a last ``run_ended`` message
(:class:`~tiltx_mission.messages.RunEnded`: outcome, exit code, reason, the flight log's path —
taken from the supervisor's ``mission_ended`` event as it is published, or given to ``stop``)
and then closes each connection with code :data:`RUN_ENDED_CLOSE_CODE` (4000, reason
``mission ended: OUTCOME``), so that a dashboard can tell a deliberate end from a lost link.

Bad input from a client (authenticated or not, it is never trusted): a message longer than
:data:`MAX_MESSAGE_BYTES` closes the connection (1009, message too big); a message that is not
JSON, is nested too deeply (pydantic's JSON parser stops at its recursion limit), is not a link
message or is not a command, or names an unknown command closes it with 1008 (policy violation)
and the reason, reported as a ``bad_message`` event. The link refuses two kinds of commands with
a ``reply``: a ``command`` of a known kind with a wrong field (``bad_message``), and any command of
an observer (``command_refused``). Each client has a budget of :data:`MAX_REFUSED_COMMANDS` such
refusals: the first :data:`REFUSALS_REPORTED` are reported one by one, the rest are counted, and
the one past the budget closes the connection (1008) with one summary event
(``refused_commands``: "observer@HOST:PORT#N: 18 more refused commands"). An observer the link
disconnected for misbehaving (the budget, or a message that closes) makes its host wait
:data:`OBSERVER_COOLDOWN_S` before an observer may connect from there again: meanwhile its
attempts get HTTP 429 and are counted, not reported one by one (one event when the wait is over,
or when the link stops).
Operators are never made to wait (they must be able to abort). None of this reaches
``on_command``, and the other clients are not disturbed.

Text a client chose (field names and type tags quoted in a refusal, the ``operator`` name of a
command, an ``Origin`` header, a malformed request's error) is escaped where it enters
(:func:`tiltx_mission.link.untrusted.printable`): no control character, bidirectional override
or line separator of a client reaches an event, a log line, the supervisor's console or a
dashboard. The opening handshake: a request with two ``Authorization`` or two ``Origin`` headers
gets 400, a browser's (one ``Origin``) 403, a missing or wrong token 401, a malformed request (a
folded header line, a bad header name, ...) 400, a header line over 8 KiB or over 128 headers 431
(websockets' limits); each is an ``auth_refused`` event (rate-limited: :data:`AUTH_EVENT_BURST`,
then one per :data:`AUTH_EVENT_PERIOD_S` with the count of the others) and none a traceback.

Guarantees towards the supervisor: :meth:`LinkServer.publish` is synchronous and never waits (it
must be called from the event loop's thread); a slow client gets coalesced state (see
:class:`~tiltx_mission.link.source.Outbox`); a client whose sends stall longer than
``send_timeout_s`` is disconnected; a client that disconnects, misbehaves or is refused never
stops or delays anything else. Each command runs in its own task, so a slow command handler
cannot hold up an abort from the same or another operator.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import itertools
import json
import logging
import math
import ssl
import time
import weakref
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed, InvalidMessage, RequestLineTooLong, SecurityError
from websockets.http11 import Request, Response

from tiltx_mission import __version__
from tiltx_mission.link.auth import AUTH_HEADER, Authenticator, check_bind, read_token_file
from tiltx_mission.link.source import LinkStatus, LocalSource, Outbox, Role, merge_state
from tiltx_mission.link.untrusted import (
    HEADER_VALUE_CHARS,
    OPERATOR_NAME_CHARS,
    PROBLEM_CHARS,
    escaping_logger,
    printable,
)
from tiltx_mission.messages import (
    CommandKind,
    CommandMsg,
    CommandReply,
    Event,
    EventLevel,
    EventMsg,
    HelloMsg,
    LinkMessage,
    ManipulatorState,
    MissionProgress,
    OperatorCommand,
    ReplyMsg,
    RunEnded,
    SafetyDecision,
    SafetyMsg,
    StateMsg,
    VehicleState,
)

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
"""The port ``tiltx-mission monitor`` connects to when no URL is given."""

CommandHandler = Callable[[OperatorCommand, str], Awaitable[CommandReply]]
"""``on_command(command, client)``: ``client`` names the sender, e.g. ``operator@127.0.0.1:50312``."""

_LINK_ADAPTER: TypeAdapter[Any] = TypeAdapter(LinkMessage)
MAX_COMMANDS_IN_FLIGHT = 8
MAX_MESSAGE_BYTES = 2**16
"""Longest message a client may send (clients only send small commands, < 200 bytes)."""
MAX_REFUSED_COMMANDS = 20
"""Commands the link refuses one client (an observer's, or a known command with a wrong field),
each with a reply, before it closes the connection at the next one."""
REFUSALS_REPORTED = 3
"""Of a client's refused commands, how many are reported one by one (an event and a console
line each); the others are counted in one ``refused_commands`` event when it leaves."""
OBSERVER_COOLDOWN_S = 30.0
"""After the link disconnected an observer for misbehaving, how long observers from its host are
refused (HTTP 429)."""
RUN_ENDED_CLOSE_CODE = 4000
"""WebSocket close code of a link the supervisor closed because the run is over (4000-4999: the
application's own codes); the close reason is ``mission ended: OUTCOME``."""
RUN_ENDED_DRAIN_S = 2.0
"""How long :meth:`LinkServer.stop` waits for each client to get its ``run_ended`` message."""
AUTH_EVENT_BURST = 20
AUTH_EVENT_PERIOD_S = 10.0


def parse_link_message(text: str | bytes) -> Any:
    """One link message from its JSON text (raises pydantic ValidationError)."""
    return _LINK_ADAPTER.validate_json(text)


@dataclass
class ClientInfo:
    """A connected subscriber, as :attr:`LinkServer.clients` reports it."""

    name: str
    role: Role
    peer: str
    connected_at: float
    outbox: Outbox = field(repr=False)
    commands_in_flight: int = 0
    refused: int = 0
    """Commands the link refused this client (see :data:`MAX_REFUSED_COMMANDS`)."""
    host: str = ""

    @property
    def dropped(self) -> int:
        return self.outbox.dropped


class LinkServer:
    """WebSocket link server embedded in the supervisor.

    ``token_file`` holds the operator secret, ``observer_token_file`` the observer secret (see
    :mod:`tiltx_mission.link.auth`). ``on_command`` is awaited for every command of an operator
    and must return the reply (it should decide quickly; long work belongs in the supervisor's
    own tasks). ``ssl_context`` (:func:`tiltx_mission.link.auth.server_tls_context`) makes it
    ``wss://``, so that the token and the traffic cannot be read on the network.

    ``on_event`` receives the link's own events (clients connecting and leaving, refused
    attempts, refused commands, bad messages, slow or stalled clients) as
    :class:`~tiltx_mission.messages.Event` with ``source="link"``, timed by ``clock`` (the
    supervisor's clock; default: seconds since the server was made) — write them to the flight
    log and publish them if wanted; they are also logged with :mod:`logging`. ``rate_clock``
    times the limit on reports of refused attempts (tests inject one).
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = 0,
        token_file: Path | str | None = None,
        observer_token_file: Path | str | None = None,
        on_command: CommandHandler | None = None,
        *,
        on_event: Callable[[Event], None] | None = None,
        clock: Callable[[], float] | None = None,
        mission_name: str | None = None,
        backlog: int = 200,
        max_queue: int = 1000,
        send_timeout_s: float = 10.0,
        ping_interval_s: float | None = 5.0,
        ping_timeout_s: float | None = 10.0,
        ssl_context: ssl.SSLContext | None = None,
        rate_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.host = host
        self._rate_clock = rate_clock
        self.ssl_context = ssl_context
        self.requested_port = port
        tf = Path(token_file) if token_file is not None else None
        check_bind(host, tf)
        operator_token = read_token_file(tf, what="operator token file") if tf is not None else None
        observer_token = (
            read_token_file(observer_token_file, what="observer token file")
            if observer_token_file is not None
            else None
        )
        self._auth = Authenticator(operator_token, observer_token)
        self.on_command = on_command
        self.on_event = on_event
        t0 = time.monotonic()
        self._clock = clock or (lambda: time.monotonic() - t0)
        self.mission_name = mission_name
        self.max_queue = max_queue
        self.send_timeout_s = send_timeout_s
        self.ping_interval_s = ping_interval_s
        self.ping_timeout_s = ping_timeout_s
        self.latest_state: StateMsg | None = None
        self._backlog: deque[EventMsg | SafetyMsg] = deque(maxlen=backlog)
        self._server: Server | None = None
        self._port: int | None = None
        self._roles: weakref.WeakKeyDictionary[ServerConnection, Role] = weakref.WeakKeyDictionary()
        self._subscribers: dict[object, ClientInfo] = {}
        self._tasks: set[asyncio.Task[Any]] = set()
        self._names = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._auth_tokens = float(AUTH_EVENT_BURST)
        self._auth_t = rate_clock()
        self._auth_suppressed = 0
        self.log_path: str | None = None
        """The run's flight log (for the ``run_ended`` message); set by whoever knows it."""
        self.run_ended: RunEnded | None = None
        """How the run ended, from the supervisor's ``mission_ended`` event once published."""
        self._senders: dict[ServerConnection, asyncio.Task[None]] = {}
        self._ending: RunEnded | None = None
        self.first_client_wait_s = 0.0
        """At a run's end, how long :meth:`stop` waits for a first WebSocket client when none has
        connected yet (``run --tui`` sets it: its dashboard process may still be starting)."""
        self._client_seen = asyncio.Event()
        self._cooldowns: dict[str, _Cooldown] = {}
        """Hosts whose observers must wait, after one was disconnected for misbehaving."""

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> int:
        """Start listening; returns the bound port (useful with ``port=0``)."""
        if self._server is not None:
            raise RuntimeError("LinkServer already started")
        self._server = await serve(
            self._handle_connection,
            self.host,
            self.requested_port,
            process_request=self._process_request,
            ping_interval=self.ping_interval_s,
            ping_timeout=self.ping_timeout_s,
            close_timeout=2.0,
            max_size=MAX_MESSAGE_BYTES,  # clients only send small commands
            compression=None,
            ssl=self.ssl_context,
            create_connection=_connection_class(self),
            logger=escaping_logger(logging.getLogger("websockets.server")),
        )
        self._loop = asyncio.get_running_loop()
        self._port = int(self._server.sockets[0].getsockname()[1])
        log.info("link listening on ws://%s:%d", self.host, self._port)
        return self._port

    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("LinkServer not started")
        return self._port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{'wss' if self.ssl_context else 'ws'}://{host}:{self.port}"

    def final_message(self, ended: RunEnded | None = None) -> RunEnded | None:
        """The ``run_ended`` message :meth:`stop` sends: ``ended``, else what the supervisor's
        ``mission_ended`` event said, with :attr:`log_path` filled in; None when neither is known."""
        msg = ended or self.run_ended
        if msg is None:
            return None
        if msg.log_path is None and self.log_path is not None:
            msg = msg.model_copy(update={"log_path": str(self.log_path)})
        if msg.mission is None and self.mission_name is not None:
            msg = msg.model_copy(update={"mission": self.mission_name})
        return msg

    async def stop(self, ended: RunEnded | None = None) -> None:
        """Stop the link. When the run's end is known (``ended``, or the supervisor's
        ``mission_ended`` event was published), every subscriber gets a last ``run_ended`` message
        (:meth:`final_message`) and each connection is closed with :data:`RUN_ENDED_CLOSE_CODE`
        (a client that does not take it within :data:`RUN_ENDED_DRAIN_S` is closed with 1001);
        otherwise connections are closed with 1001 (going away) and clients reconnect. Local
        sources end either way. Then the server stops listening."""
        final = self.final_message(ended)
        if final is not None and self.first_client_wait_s > 0 and self._server is not None:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.first_client_wait_s):
                    await self._client_seen.wait()
        self._ending = final
        senders: list[asyncio.Task[None]] = []
        for sub, info in list(self._subscribers.items()):
            if isinstance(sub, LocalSource):
                if final is not None:
                    sub.deliver(final)
                    sub.deliver(LinkStatus(connected=False, reason=_ended_reason(final), attempt=1, ended=True))
                else:
                    sub.deliver(LinkStatus(connected=False, reason="the supervisor stopped its link", attempt=1))
                await sub.close()
            else:
                if final is not None:
                    info.outbox.put(final)
                info.outbox.close()  # the send loop sends what is queued, then closes (4000 at a run's end)
                task = self._senders.get(sub) if isinstance(sub, ServerConnection) else None
                if task is not None:
                    senders.append(task)
        if senders:
            await asyncio.wait(senders, timeout=RUN_ENDED_DRAIN_S)
        if self._server is not None:
            self._server.close(close_connections=True)
            await self._server.wait_closed()
            self._server = None
        for host in list(self._cooldowns):  # the count of attempts refused during a wait not over yet
            self._end_cooldown(host)
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

    async def __aenter__(self) -> LinkServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def clients(self) -> list[ClientInfo]:
        """Everything subscribed right now (WebSocket clients and local sources)."""
        return list(self._subscribers.values())

    @property
    def operators_connected(self) -> int:
        """How many subscribers may command right now (WebSocket and local)."""
        return sum(1 for c in self._subscribers.values() if c.role == "operator")

    # ------------------------------------------------------------------ publishing
    def publish(
        self,
        msg: StateMsg
        | EventMsg
        | SafetyMsg
        | VehicleState
        | ManipulatorState
        | MissionProgress
        | Event
        | SafetyDecision,
    ) -> None:
        """Send ``msg`` to every subscriber. Never blocks; call it from the event loop's thread.

        Takes the link envelopes (``StateMsg``, ``EventMsg``, ``SafetyMsg``) or the bare models
        (``VehicleState``, ``ManipulatorState``, ``MissionProgress`` → a partial ``StateMsg``;
        ``Event``; ``SafetyDecision``). A partial state updates only the parts it carries; the
        merged latest state is what a newly connected client gets first."""
        env = _envelope(msg)
        if isinstance(env, StateMsg):
            self.latest_state = env if self.latest_state is None else merge_state(self.latest_state, env)
            if env.mission is not None:
                self.mission_name = env.mission.mission
        else:
            self._backlog.append(env)
            if isinstance(env, EventMsg) and env.event.kind == "mission_ended" and env.event.source == "supervisor":
                self.run_ended = _run_ended_from(env.event, self.mission_name)
        for info in list(self._subscribers.values()):
            before = info.outbox.dropped
            info.outbox.put(env)
            if info.outbox.dropped != before and info.outbox.dropped in (1, 10, 100, 1000, 10000):
                self._emit(
                    EventLevel.warning,
                    "client_slow",
                    f"link client {info.name} is too slow: {info.outbox.dropped} events dropped for it",
                    client=info.name,
                    dropped=info.outbox.dropped,
                )

    def publish_threadsafe(self, msg: Any) -> None:
        """:meth:`publish` from another thread (e.g. a driver callback): queued onto the loop."""
        if self._loop is None:
            raise RuntimeError("LinkServer not started")
        self._loop.call_soon_threadsafe(self.publish, msg)

    def publish_state(
        self,
        vehicle: VehicleState | None = None,
        manipulator: ManipulatorState | None = None,
        mission: MissionProgress | None = None,
    ) -> None:
        self.publish(StateMsg(vehicle=vehicle, manipulator=manipulator, mission=mission))

    def publish_event(self, event: Event) -> None:
        self.publish(EventMsg(event=event))

    def publish_safety(self, decision: SafetyDecision) -> None:
        self.publish(SafetyMsg(decision=decision))

    def local_source(self, role: Role = "operator", name: str = "local") -> LocalSource:
        """An in-process subscriber (``run --tui``) that sees exactly what a remote client sees."""
        holder: dict[str, ClientInfo] = {}

        async def handle(cmd: OperatorCommand) -> CommandReply:
            return await self._run_command(holder["info"], cmd)

        src = LocalSource(role, handle, self._remove_local, max_items=self.max_queue)
        info = ClientInfo(name=f"{role}@{name}", role=role, peer=name, connected_at=self._clock(), outbox=src.outbox)
        holder["info"] = info
        self._subscribe(src, info)
        return src

    # ------------------------------------------------------------------ internals
    def _emit(self, level: EventLevel, kind: str, message: str, **data: Any) -> None:
        log.log(_LOG_LEVELS[level], "%s", message)
        if self.on_event is not None:
            try:
                self.on_event(
                    Event(t_s=self._clock(), level=level, source="link", kind=kind, message=message, data=data)
                )
            except Exception:  # the link must not die of its observer
                log.exception("link on_event callback failed")

    def _subscribe(self, key: object, info: ClientInfo) -> None:
        # One synchronous block: nothing published can slip between the greeting and the fan-out.
        info.outbox.put(HelloMsg(version=__version__, role=info.role, mission=self.mission_name))
        if self.latest_state is not None:
            info.outbox.put(self.latest_state)
        for item in self._backlog:
            info.outbox.put(item)
        self._subscribers[key] = info

    def _remove_local(self, src: LocalSource) -> None:
        self._subscribers.pop(src, None)

    def _refused(self, peer: str, reason: str, message: str, status: int) -> None:
        """Report a refused attempt: each one while they are rare; under a flood at most
        ``AUTH_EVENT_BURST`` and then one per ``AUTH_EVENT_PERIOD_S`` with the count suppressed
        meanwhile (so an attacker cannot fill the flight log)."""
        now = self._rate_clock()
        self._auth_tokens = min(AUTH_EVENT_BURST, self._auth_tokens + (now - self._auth_t) / AUTH_EVENT_PERIOD_S)
        self._auth_t = now
        if self._auth_tokens < 1.0:
            self._auth_suppressed += 1
            return
        self._auth_tokens -= 1.0
        extra = {}
        if self._auth_suppressed:
            message += f" (and {self._auth_suppressed} more refused attempts not reported one by one)"
            extra["suppressed"] = self._auth_suppressed
            self._auth_suppressed = 0
        self._emit(EventLevel.warning, "auth_refused", message, peer=peer, reason=reason, status=status, **extra)

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        """Decide a client's role from its handshake, or refuse it (see the module's docstring).
        Reads each header with ``get_all``: a repeated header is a refusal, never an exception."""
        peer = _peer(conn)
        headers: Headers = request.headers
        origins = headers.get_all("Origin")
        authorizations = headers.get_all(AUTH_HEADER)
        for name, values in (("Origin", origins), (AUTH_HEADER, authorizations)):
            if len(values) > 1:
                self._refused(
                    peer,
                    f"more than one {name} header",
                    f"refused a link connection from {peer}: {len(values)} {name} headers (which one counts "
                    "would be a guess)",
                    400,
                )
                return conn.respond(http.HTTPStatus.BAD_REQUEST, f"more than one {name} header\n")
        if origins:
            origin = printable(origins[0], HEADER_VALUE_CHARS)
            self._refused(
                peer,
                "browser origin",
                f"refused a link connection from {peer}: browser request (Origin '{origin}')",
                403,
            )
            return conn.respond(http.HTTPStatus.FORBIDDEN, "browser connections are not allowed\n")
        role, reason = self._auth.role_for(authorizations[0] if authorizations else None)
        if role is None:
            self._refused(peer, reason, f"refused a link connection from {peer}: {reason}", 401)
            return conn.respond(http.HTTPStatus.UNAUTHORIZED, "unauthorized\n")
        if role == "observer":
            wait = self._cooldown_wait(_host(conn))
            if wait is not None:
                seconds = max(1, math.ceil(wait))
                response = conn.respond(
                    http.HTTPStatus.TOO_MANY_REQUESTS,
                    f"an observer from this host was disconnected for misbehaving; try again in {seconds} s\n",
                )
                response.headers["Retry-After"] = str(seconds)
                return response
        self._roles[conn] = role
        return None

    def _handshake_failed(self, conn: ServerConnection, exc: Exception) -> bytes | None:
        """A handshake websockets refused before (or after) :meth:`_process_request` — a request
        it cannot parse, one too large, a broken WebSocket handshake: report it like any refused
        attempt. Returns the bytes to answer a malformed request with (websockets closes such a
        connection without an answer; HTTP wants a 400, RFC 9112 section 5.2), or None."""
        peer = _peer(conn)
        cause = exc.__cause__
        if isinstance(exc, InvalidMessage):
            if cause is None or isinstance(cause, EOFError):
                return None  # the client closed before it sent a request: nothing to refuse
            problem = _what_failed(cause)
            self._refused(
                peer,
                "malformed HTTP request",
                f"refused a link connection from {peer}: malformed HTTP request ({problem})",
                400,
            )
            body = "malformed HTTP request (a header line folded onto the next, a bad header name, ...)\n"
            return conn.protocol.reject(http.HTTPStatus.BAD_REQUEST, body).serialize()
        problem = _what_failed(exc)
        if conn.response is not None:  # refused by websockets after process_request
            status = conn.response.status_code
            self._refused(
                peer,
                "invalid WebSocket handshake",
                f"refused a link connection from {peer}: invalid WebSocket handshake ({problem})",
                status,
            )
        else:  # too long a request line (414), header line or too many headers (431)
            status = 414 if isinstance(exc, RequestLineTooLong) else 431
            what = "request too large" if isinstance(exc, SecurityError) else "malformed HTTP request"
            self._refused(peer, what, f"refused a link connection from {peer}: {what} ({problem})", status)
        return None

    def _cooldown_wait(self, host: str) -> float | None:
        """Seconds observers from ``host`` must still wait (and count this attempt), or None."""
        cooldown = self._cooldowns.get(host)
        if cooldown is None:
            return None
        now = self._rate_clock()
        if now < cooldown.until:
            cooldown.refused += 1
            return cooldown.until - now
        self._end_cooldown(host)
        return None

    def _start_cooldown(self, host: str) -> None:
        self._cooldowns[host] = _Cooldown(until=self._rate_clock() + OBSERVER_COOLDOWN_S)

    def _end_cooldown(self, host: str) -> None:
        """Forget ``host``'s wait; one event for the attempts refused meanwhile, if any."""
        cooldown = self._cooldowns.pop(host, None)
        if cooldown is not None and cooldown.refused:
            self._emit(
                EventLevel.warning,
                "auth_refused",
                f"refused {cooldown.refused} observer connection attempts from {host} (HTTP 429) while it waited "
                f"{OBSERVER_COOLDOWN_S:g} s after an observer from it was disconnected for misbehaving",
                peer=host,
                reason="observer cooldown",
                suppressed=cooldown.refused,
            )

    async def _handle_connection(self, ws: ServerConnection) -> None:
        role = self._roles.pop(ws, None)
        if role is None:  # pragma: no cover - process_request always runs first
            await ws.close(1008, "not authenticated")
            return
        peer = _peer(ws)
        info = ClientInfo(
            name=f"{role}@{peer}#{next(self._names)}",
            role=role,
            peer=peer,
            connected_at=self._clock(),
            outbox=Outbox(self.max_queue),
            host=_host(ws),
        )
        self._subscribe(ws, info)
        self._client_seen.set()
        self._emit(
            EventLevel.info, "client_connected", f"link client {info.name} connected", client=info.name, role=role
        )
        sender = asyncio.create_task(self._send_loop(ws, info), name=f"link-send-{info.name}")
        self._senders[ws] = sender
        reason = "closed"
        misbehaved = False
        try:
            async for raw in ws:
                refusal = self._on_client_message(info, raw)
                if refusal is not None:
                    reason = f"closed by the link: {refusal}"
                    misbehaved = True
                    await ws.close(1008, _close_reason(refusal))
                    break
        except ConnectionClosed as exc:
            if exc.rcvd is None and exc.sent is not None and exc.sent.code == 1009:
                reason = f"closed by the link: message larger than {MAX_MESSAGE_BYTES} bytes"
                misbehaved = True
                self._emit(
                    EventLevel.warning,
                    "bad_message",
                    f"link client {info.name} sent a message larger than {MAX_MESSAGE_BYTES} bytes; disconnected it",
                    client=info.name,
                )
            else:
                reason = f"connection lost ({exc.rcvd.code if exc.rcvd else 'no close frame'})"
        finally:
            self._subscribers.pop(ws, None)
            self._senders.pop(ws, None)
            info.outbox.close()
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sender
            cooldown = misbehaved and info.role == "observer"
            if cooldown:
                self._start_cooldown(info.host)
                reason += f"; observers from {info.host} must wait {OBSERVER_COOLDOWN_S:g} s"
            if info.refused > REFUSALS_REPORTED:
                self._emit(
                    EventLevel.warning,
                    "refused_commands",
                    f"{info.name}: {info.refused - REFUSALS_REPORTED} more refused commands"
                    + ("; disconnected it" if info.refused > MAX_REFUSED_COMMANDS else "")
                    + (f"; observers from {info.host} must wait {OBSERVER_COOLDOWN_S:g} s" if cooldown else ""),
                    client=info.name,
                    refused=info.refused,
                    unreported=info.refused - REFUSALS_REPORTED,
                )
            self._emit(
                EventLevel.info,
                "client_disconnected",
                f"link client {info.name} disconnected ({reason})",
                client=info.name,
                reason=reason,
            )

    async def _send_loop(self, ws: ServerConnection, info: ClientInfo) -> None:
        while True:
            item = await info.outbox.get()
            if item is None:
                if self._ending is not None:  # the run is over: say so in the close frame too
                    with contextlib.suppress(Exception):
                        await ws.close(RUN_ENDED_CLOSE_CODE, _close_reason(_ended_reason(self._ending)))
                return
            assert hasattr(item, "model_dump_json")
            text = item.model_dump_json()
            try:
                async with asyncio.timeout(self.send_timeout_s):
                    await ws.send(text)
            except TimeoutError:
                self._emit(
                    EventLevel.warning,
                    "client_stalled",
                    f"link client {info.name} stalled for {self.send_timeout_s:g} s; disconnecting it",
                    client=info.name,
                )
                ws.transport.abort()
                return
            except ConnectionClosed:
                return

    def _on_client_message(self, info: ClientInfo, raw: str | bytes) -> str | None:
        """Handle one message of a client; returns why to close the connection, or None."""
        try:
            msg = parse_link_message(raw)
        except ValidationError as exc:
            problem = _first_problem(exc)
            kind = _command_kind(raw)
            if kind is not None:
                return self._refuse_command(
                    info,
                    kind,
                    f"invalid command: {problem}",
                    "bad_message",
                    f"link client {info.name} sent an invalid {kind.value} command ({problem}); refused",
                )
            self._emit(
                EventLevel.warning,
                "bad_message",
                f"link client {info.name} sent an invalid message ({problem}); disconnected it",
                client=info.name,
            )
            return f"invalid message: {problem}"
        if not isinstance(msg, CommandMsg):
            self._emit(
                EventLevel.warning,
                "bad_message",
                f"link client {info.name} sent a {msg.type!r} message; clients may only send commands; disconnected it",
                client=info.name,
            )
            return f"clients may only send commands, not {msg.type!r} messages"
        cmd = _from_client(msg.command)
        if info.role != "operator":
            return self._refuse_command(
                info,
                cmd.command,
                OBSERVER_REFUSAL,
                "command_refused",
                f"refused {cmd.command.value} from {info.name}: {OBSERVER_REFUSAL}",
                command=cmd.command.value,
            )
        if info.commands_in_flight >= MAX_COMMANDS_IN_FLIGHT:
            info.outbox.put(
                ReplyMsg(
                    reply=CommandReply(
                        command=cmd.command, accepted=False, reason="too many commands waiting for a reply"
                    )
                )
            )
            return None
        info.commands_in_flight += 1
        task = asyncio.create_task(self._command_task(info, cmd))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return None

    def _refuse_command(
        self, info: ClientInfo, kind: CommandKind, reason: str, event_kind: str, message: str, **data: Any
    ) -> str | None:
        """One command the link refuses ``info`` (see :data:`MAX_REFUSED_COMMANDS`): a reply, and
        an event while few; past the budget, why to close the connection."""
        info.refused += 1
        if info.refused > MAX_REFUSED_COMMANDS:
            return f"more than {MAX_REFUSED_COMMANDS} refused commands"
        if info.refused <= REFUSALS_REPORTED:
            if info.refused == REFUSALS_REPORTED:
                message += " (its further refused commands are counted, not reported one by one)"
            self._emit(EventLevel.warning, event_kind, message, client=info.name, **data)
        info.outbox.put(ReplyMsg(reply=CommandReply(command=kind, accepted=False, reason=reason)))
        return None

    async def _command_task(self, info: ClientInfo, cmd: OperatorCommand) -> None:
        try:
            reply = await self._run_command(info, cmd)
        finally:
            info.commands_in_flight -= 1
        info.outbox.put(ReplyMsg(reply=reply))

    async def _run_command(self, info: ClientInfo, cmd: OperatorCommand) -> CommandReply:
        if info.role != "operator":  # a local observer source (a WebSocket observer's are refused before)
            self._emit(
                EventLevel.warning,
                "command_refused",
                f"refused {cmd.command.value} from {info.name}: {OBSERVER_REFUSAL}",
                client=info.name,
                command=cmd.command.value,
            )
            return CommandReply(command=cmd.command, accepted=False, reason=OBSERVER_REFUSAL)
        if self.on_command is None:
            return CommandReply(command=cmd.command, accepted=False, reason="this link takes no commands")
        try:
            return await self.on_command(cmd, info.name)
        except Exception as exc:
            log.exception("link command handler failed for %s", cmd.command.value)
            return CommandReply(command=cmd.command, accepted=False, reason=f"supervisor error: {exc}")


OBSERVER_REFUSAL = "observers cannot command (connect with the operator token)"


@dataclass
class _Cooldown:
    until: float
    """:attr:`LinkServer._rate_clock` time when observers from the host may connect again."""
    refused: int = 0
    """Observer connections from the host refused meanwhile."""


def _connection_class(link: LinkServer) -> type[ServerConnection]:
    """websockets' server connection, reporting the handshakes it refuses on its own to ``link``
    (:meth:`LinkServer._handshake_failed`): the connection sets ``handshake_exc`` and queues its
    answer (or only the end of the stream) just before it sends them, in :meth:`send_data`."""

    class LinkConnection(ServerConnection):
        _handshake_reported = False

        def send_data(self) -> None:
            exc = self.protocol.handshake_exc
            if exc is not None and not self._handshake_reported:
                self._handshake_reported = True
                answer = link._handshake_failed(self, exc)
                if answer is not None:
                    self.transport.write(answer)  # before the end of the stream queued after it
            super().send_data()

    return LinkConnection


def _what_failed(exc: BaseException) -> str:
    """What websockets found wrong with a request, without the part of the request it quotes
    (``invalid HTTP header line: <the line>``: the line may hold a token), escaped."""
    return printable(str(exc).split(":", 1)[0], HEADER_VALUE_CHARS)


def _from_client(cmd: OperatorCommand) -> OperatorCommand:
    """A client's command with its free text (the ``operator`` name) :func:`printable`."""
    name = printable(cmd.operator, OPERATOR_NAME_CHARS)
    return cmd if name == cmd.operator else cmd.model_copy(update={"operator": name})


_LOG_LEVELS = {
    EventLevel.debug: logging.DEBUG,
    EventLevel.info: logging.INFO,
    EventLevel.warning: logging.WARNING,
    EventLevel.error: logging.ERROR,
    EventLevel.critical: logging.CRITICAL,
}


_MESSAGE_TYPES = ("state", "event", "safety", "command", "reply", "hello", "run_ended")


def _ended_reason(msg: RunEnded) -> str:
    """``mission ended: failsafe (exit 4)``: the close reason and the local sources' status."""
    code = "" if msg.exit_code is None else f" (exit {msg.exit_code})"
    return f"mission ended: {msg.outcome}{code}"


def _run_ended_from(event: Event, mission: str | None) -> RunEnded:
    """The ``run_ended`` message from the supervisor's ``mission_ended`` event (its data carries
    ``outcome``, ``exit_code`` and ``reason``)."""
    d = event.data
    code = d.get("exit_code")
    return RunEnded(
        mission=mission,
        outcome=str(d.get("outcome") or "unknown"),
        exit_code=code if isinstance(code, int) and not isinstance(code, bool) else None,
        reason=str(d.get("reason") or ""),
        t_s=event.t_s,
    )


def _first_problem(exc: ValidationError) -> str:
    """The first problem of a rejected message, short (``command.step: Input should be ...``)."""
    errors = exc.errors(include_url=False, include_input=False)
    if not errors:  # pragma: no cover
        return "invalid"
    err = errors[0]
    parts = list(err.get("loc", ()))
    if len(parts) > 1 and parts[0] in _MESSAGE_TYPES:  # the union's tag, not a key of the message
        parts = parts[1:]
    loc = ".".join(str(p) for p in parts)
    msg = str(err.get("msg", "invalid"))
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    # the location holds the client's own keys, and some messages quote its values (a union's tag)
    return printable(f"{loc}: {msg}" if loc else msg, PROBLEM_CHARS) + more


def _command_kind(raw: str | bytes) -> CommandKind | None:
    """The command kind of a ``command`` message that failed validation, if it names a known one."""
    try:
        data = json.loads(raw)
    except (ValueError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("type") != "command":
        return None
    cmd = data.get("command")
    kind = cmd.get("command") if isinstance(cmd, dict) else None
    try:
        return CommandKind(kind) if isinstance(kind, str) else None
    except ValueError:
        return None


def _close_reason(text: str) -> str:
    """``text`` cut to the 123 bytes a WebSocket close reason may hold."""
    data = text.encode("utf-8")
    if len(data) <= 123:
        return text
    return data[:120].decode("utf-8", "ignore") + "..."


def _host(conn: ServerConnection) -> str:
    """The client's address without its port (the key of an observer's wait)."""
    addr = conn.remote_address
    return str(addr[0]) if isinstance(addr, tuple) and addr else str(addr)


def _peer(conn: ServerConnection) -> str:
    addr = conn.remote_address
    if isinstance(addr, tuple) and len(addr) >= 2:
        host = str(addr[0])
        return f"[{host}]:{addr[1]}" if ":" in host else f"{host}:{addr[1]}"
    return str(addr)


def _envelope(msg: object) -> StateMsg | EventMsg | SafetyMsg:
    if isinstance(msg, StateMsg | EventMsg | SafetyMsg):
        return msg
    if isinstance(msg, VehicleState):
        return StateMsg(vehicle=msg)
    if isinstance(msg, ManipulatorState):
        return StateMsg(manipulator=msg)
    if isinstance(msg, MissionProgress):
        return StateMsg(mission=msg)
    if isinstance(msg, Event):
        return EventMsg(event=msg)
    if isinstance(msg, SafetyDecision):
        return SafetyMsg(decision=msg)
    raise TypeError(f"LinkServer.publish takes state, events and safety decisions, not {type(msg).__name__}")
