"""The ground station's side of the link: connects to the supervisor's :class:`LinkServer`,
reconnects with exponential backoff, yields what arrives and sends operator commands.

Items yielded by ``async for item in client``: :class:`~tiltx_mission.link.source.LinkStatus`
when the link comes up (after the server's hello, with the granted role) or goes down (with the
reason: refused, unreachable, lost), and the link messages (state, event, safety; hello too).
Replies are not yielded: :meth:`LinkClient.send_command` returns them.

When the supervisor ends its run it sends a last ``run_ended`` message and closes the link with
code 4000 (:data:`~tiltx_mission.link.server.RUN_ENDED_CLOSE_CODE`): the client yields the
:class:`~tiltx_mission.messages.RunEnded`, then ``LinkStatus(connected=False, ended=True,
reason="mission ended: …")``, and stops reconnecting (there is nothing to reconnect to; the
iteration ends). The client keeps what
arrives in an :class:`~tiltx_mission.link.source.Outbox`, so a slow consumer sees coalesced
state rather than a growing backlog.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
from collections import deque
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus, InvalidURI

from tiltx_mission.errors import UserError
from tiltx_mission.link.auth import AUTH_HEADER, BEARER, read_token_file
from tiltx_mission.link.server import DEFAULT_HOST, DEFAULT_PORT, RUN_ENDED_CLOSE_CODE, parse_link_message
from tiltx_mission.link.source import LinkStatus, LinkUnavailable, Outbox, Role
from tiltx_mission.messages import (
    CommandKind,
    CommandMsg,
    CommandReply,
    HelloMsg,
    OperatorCommand,
    ReplyMsg,
    RunEnded,
)

log = logging.getLogger(__name__)

DEFAULT_URL = f"ws://{DEFAULT_HOST}:{DEFAULT_PORT}"


class LinkClient:
    """``LinkClient(url, token=None)``; use ``async with`` or call :meth:`start` / :meth:`close`.

    Iterating starts it too. ``token`` (or ``token_file``) is sent as ``Authorization: Bearer``.
    After a loss the client retries after ``backoff_initial_s``, doubling up to
    ``backoff_max_s``; a successful connection resets the delay."""

    def __init__(
        self,
        url: str = DEFAULT_URL,
        token: str | None = None,
        *,
        token_file: str | Path | None = None,
        reconnect: bool = True,
        backoff_initial_s: float = 0.25,
        backoff_max_s: float = 5.0,
        command_timeout_s: float = 5.0,
        open_timeout_s: float = 5.0,
        ping_interval_s: float | None = 5.0,
        ping_timeout_s: float | None = 10.0,
        max_queue: int = 1000,
        ssl_context: ssl.SSLContext | None = None,
    ) -> None:
        if not url.startswith(("ws://", "wss://")):
            raise UserError(f"link URL {url!r}: must start with ws:// or wss:// (e.g. {DEFAULT_URL})")
        if token is not None and token_file is not None:
            raise UserError("give a token or a token file, not both")
        if token_file is not None:
            token = read_token_file(token_file)
        if ssl_context is not None and not url.startswith("wss://"):
            raise UserError(f"link URL {url!r}: a TLS context needs a wss:// URL")
        self.url = url
        self.ssl_context = ssl_context
        self._token = token
        self.reconnect = reconnect
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.command_timeout_s = command_timeout_s
        self.open_timeout_s = open_timeout_s
        self.ping_interval_s = ping_interval_s
        self.ping_timeout_s = ping_timeout_s
        self.outbox = Outbox(max_queue)
        self.role: Role | None = None
        self.hello: HelloMsg | None = None
        self.attempts = 0
        self.last_status: LinkStatus | None = None
        self.run_ended: RunEnded | None = None
        """The supervisor's last message when it ended the run (then the client stops)."""
        self._ws: ClientConnection | None = None
        self._pending: deque[tuple[CommandKind, asyncio.Future[CommandReply]]] = deque()
        self._task: asyncio.Task[None] | None = None
        self._closed = False
        self._wake = asyncio.Event()

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        if self._task is None and not self._closed:
            self._task = asyncio.create_task(self._run(), name=f"link-client {self.url}")

    async def close(self) -> None:
        """Stop reconnecting and close the connection. Never affects the mission."""
        self._closed = True
        self._wake.set()
        ws = self._ws
        if ws is not None:
            with contextlib.suppress(Exception):
                await ws.close()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        self._fail_pending("the link client was closed")
        self.outbox.close()

    async def __aenter__(self) -> LinkClient:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def connected(self) -> bool:
        return self._ws is not None

    # ------------------------------------------------------------------ DashboardSource
    def __aiter__(self) -> AsyncIterator[object]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[object]:
        await self.start()
        while True:
            item = await self.outbox.get()
            if item is None:
                return
            yield item

    async def send_command(self, command: OperatorCommand) -> CommandReply:
        """Send ``command`` and return the server's reply. :class:`LinkUnavailable` if not
        connected, or if the link is lost or no reply comes within ``command_timeout_s`` (then the
        command may or may not have reached the supervisor)."""
        ws = self._ws
        if ws is None:
            raise LinkUnavailable(f"not connected to {self.url}")
        fut: asyncio.Future[CommandReply] = asyncio.get_running_loop().create_future()
        entry = (command.command, fut)
        self._pending.append(entry)
        try:
            await ws.send(CommandMsg(command=command).model_dump_json())
            async with asyncio.timeout(self.command_timeout_s):
                return await asyncio.shield(fut)
        except ConnectionClosed:
            raise LinkUnavailable(f"link lost while sending {command.command.value}") from None
        except TimeoutError:
            raise LinkUnavailable(
                f"no reply to {command.command.value} within {self.command_timeout_s:g} s "
                "(it may or may not have reached the supervisor)"
            ) from None
        finally:
            with contextlib.suppress(ValueError):
                self._pending.remove(entry)

    # ------------------------------------------------------------------ internals
    def _status(self, status: LinkStatus) -> None:
        self.last_status = status
        self.outbox.put(status)

    def _fail_pending(self, reason: str) -> None:
        while self._pending:
            _, fut = self._pending.popleft()
            if not fut.done():
                fut.set_exception(LinkUnavailable(reason))

    def _tls_kwargs(self) -> dict[str, Any]:
        # websockets passes ``ssl`` to loop.create_connection; a ws:// URL must not get one.
        return {"ssl": self.ssl_context} if self.ssl_context is not None else {}

    def _headers(self) -> dict[str, str]:
        return {AUTH_HEADER: BEARER + self._token} if self._token else {}

    async def _run(self) -> None:
        delay = self.backoff_initial_s
        while not self._closed:
            self.attempts += 1
            reason = await self._connect_once()
            if self._closed:
                break
            if reason is None:  # it was up (its loss is reported): retry soon, from the first delay
                delay = self.backoff_initial_s
            else:
                self._status(LinkStatus(connected=False, reason=reason, attempt=self.attempts))
                if not self.reconnect:
                    break
            if not self.reconnect or self.run_ended is not None:
                break
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay):
                    await self._wake.wait()
            if reason is not None:
                delay = min(delay * 2, self.backoff_max_s)
        self.outbox.close()

    async def _connect_once(self) -> str | None:
        """One connection; returns why it failed, or None after a connection that was up (whose
        loss has been reported already)."""
        try:
            ws = await connect(
                self.url,
                additional_headers=self._headers(),
                open_timeout=self.open_timeout_s,
                ping_interval=self.ping_interval_s,
                ping_timeout=self.ping_timeout_s,
                close_timeout=2.0,
                proxy=None,
                compression=None,
                max_size=2**22,
                **self._tls_kwargs(),
            )
        except InvalidStatus as exc:
            code = exc.response.status_code
            why = {401: "wrong or missing token", 403: "connection not allowed"}.get(code, "refused")
            return f"refused by {self.url} (HTTP {code}: {why})"
        except InvalidURI as exc:
            return f"bad link URL: {exc}"
        except ssl.SSLError as exc:
            return f"TLS with {self.url} failed: {exc.reason or exc}"
        except (OSError, TimeoutError, InvalidHandshake) as exc:
            return f"cannot reach {self.url}: {exc or type(exc).__name__}"
        try:
            try:
                async with asyncio.timeout(self.open_timeout_s):
                    first = parse_link_message(await ws.recv())
            except (TimeoutError, ValidationError) as exc:
                await ws.close()
                return f"{self.url} did not greet as a tiltx-mission link ({type(exc).__name__})"
            if not isinstance(first, HelloMsg):
                await ws.close()
                return f"{self.url} did not greet as a tiltx-mission link (first message {first.type!r})"
            self.hello = first
            self.role = first.role
            self._ws = ws
            self._status(LinkStatus(connected=True, role=first.role, attempt=self.attempts))
            self.outbox.put(first)
            reason = "connection closed by the server"
            try:
                async for raw in ws:
                    self._on_message(raw)
            except ConnectionClosed as exc:
                reason = f"connection lost ({exc.rcvd.reason or exc.rcvd.code if exc.rcvd else 'no close frame'})"
            else:
                rcvd = ws.close_code
                reason = f"connection closed by the server (code {rcvd})" if rcvd is not None else reason
            self._ws = None
            if ws.close_code == RUN_ENDED_CLOSE_CODE and self.run_ended is None:
                # the close frame says the run is over, but its message did not arrive
                self.run_ended = RunEnded(outcome="unknown", reason=ws.close_reason or "")
                self.outbox.put(self.run_ended)
            ended = self.run_ended is not None
            if ended:
                reason = (
                    ws.close_reason if ws.close_code == RUN_ENDED_CLOSE_CODE and ws.close_reason else "mission ended"
                )
            self._fail_pending(
                "the supervisor ended the run before the reply"
                if ended
                else "link lost before the reply (the command may or may not have been executed)"
            )
            if not self._closed:
                self._status(LinkStatus(connected=False, reason=reason, attempt=self.attempts, ended=ended))
            return None
        except ConnectionClosed as exc:
            self._ws = None
            return f"connection lost during the greeting ({exc})"
        finally:
            self._ws = None

    def _on_message(self, raw: str | bytes) -> None:
        try:
            msg: Any = parse_link_message(raw)
        except ValidationError as exc:
            log.warning("ignored an invalid link message (%d errors)", exc.error_count())
            return
        if isinstance(msg, ReplyMsg):
            for i, (kind, fut) in enumerate(self._pending):
                if kind == msg.reply.command and not fut.done():
                    del self._pending[i]
                    fut.set_result(msg.reply)
                    return
            log.info("reply to %s with no command waiting for it", msg.reply.command.value)
            return
        if isinstance(msg, RunEnded):
            self.run_ended = msg
        self.outbox.put(msg)
