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
and the reason; a ``command`` of a known kind with a wrong field gets a refusal ``reply`` saying
what is wrong, and after :data:`MAX_BAD_MESSAGES` of those the connection is closed. Each is
reported once as a ``bad_message`` event; none reaches ``on_command``, and the other clients are
not disturbed.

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
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from tiltx_mission import __version__
from tiltx_mission.link.auth import AUTH_HEADER, Authenticator, check_bind, read_token_file
from tiltx_mission.link.source import LinkStatus, LocalSource, Outbox, Role, merge_state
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
MAX_BAD_MESSAGES = 10
"""Invalid commands answered with a refusal before the connection is closed."""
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
    bad_messages: int = 0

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

    def _refused(self, peer: str, reason: str, message: str) -> None:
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
        self._emit(EventLevel.warning, "auth_refused", message, peer=peer, reason=reason, **extra)

    def _process_request(self, conn: ServerConnection, request: Request) -> Response | None:
        peer = _peer(conn)
        headers: Headers = request.headers
        if "Origin" in headers:
            self._refused(
                peer,
                "browser origin",
                f"refused a link connection from {peer}: browser request (Origin {headers['Origin']!r})",
            )
            return conn.respond(http.HTTPStatus.FORBIDDEN, "browser connections are not allowed\n")
        role, reason = self._auth.role_for(headers.get(AUTH_HEADER))
        if role is None:
            self._refused(peer, reason, f"refused a link connection from {peer}: {reason}")
            return conn.respond(http.HTTPStatus.UNAUTHORIZED, "unauthorized\n")
        self._roles[conn] = role
        return None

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
        )
        self._subscribe(ws, info)
        self._client_seen.set()
        self._emit(
            EventLevel.info, "client_connected", f"link client {info.name} connected", client=info.name, role=role
        )
        sender = asyncio.create_task(self._send_loop(ws, info), name=f"link-send-{info.name}")
        self._senders[ws] = sender
        reason = "closed"
        try:
            async for raw in ws:
                refusal = self._on_client_message(info, raw)
                if refusal is not None:
                    reason = f"closed by the link: {refusal}"
                    await ws.close(1008, _close_reason(refusal))
                    break
        except ConnectionClosed as exc:
            if exc.rcvd is None and exc.sent is not None and exc.sent.code == 1009:
                reason = f"closed by the link: message larger than {MAX_MESSAGE_BYTES} bytes"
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
                info.bad_messages += 1
                too_many = info.bad_messages > MAX_BAD_MESSAGES
                self._emit(
                    EventLevel.warning,
                    "bad_message",
                    f"link client {info.name} sent an invalid {kind.value} command ({problem}); "
                    + ("too many invalid messages, disconnected it" if too_many else "refused"),
                    client=info.name,
                )
                if too_many:
                    return f"more than {MAX_BAD_MESSAGES} invalid messages"
                info.outbox.put(
                    ReplyMsg(reply=CommandReply(command=kind, accepted=False, reason=f"invalid command: {problem}"))
                )
                return None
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
        if info.commands_in_flight >= MAX_COMMANDS_IN_FLIGHT:
            info.outbox.put(
                ReplyMsg(
                    reply=CommandReply(
                        command=msg.command.command, accepted=False, reason="too many commands waiting for a reply"
                    )
                )
            )
            return None
        info.commands_in_flight += 1
        task = asyncio.create_task(self._command_task(info, msg.command))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return None

    async def _command_task(self, info: ClientInfo, cmd: OperatorCommand) -> None:
        try:
            reply = await self._run_command(info, cmd)
        finally:
            info.commands_in_flight -= 1
        info.outbox.put(ReplyMsg(reply=reply))

    async def _run_command(self, info: ClientInfo, cmd: OperatorCommand) -> CommandReply:
        if info.role != "operator":
            reason = "observers cannot command (connect with the operator token)"
            self._emit(
                EventLevel.warning,
                "command_refused",
                f"refused {cmd.command.value} from {info.name}: {reason}",
                client=info.name,
                command=cmd.command.value,
            )
            return CommandReply(command=cmd.command, accepted=False, reason=reason)
        if self.on_command is None:
            return CommandReply(command=cmd.command, accepted=False, reason="this link takes no commands")
        try:
            return await self.on_command(cmd, info.name)
        except Exception as exc:
            log.exception("link command handler failed for %s", cmd.command.value)
            return CommandReply(command=cmd.command, accepted=False, reason=f"supervisor error: {exc}")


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
    return (f"{loc}: {msg}" if loc else msg)[:200] + more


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
