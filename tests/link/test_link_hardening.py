"""Issue 28, link hardening, on a real LinkServer over 127.0.0.1 (a scripted supervisor behind it):

* text a client chose never reaches an event, a log line, a reply or the supervisor unescaped,
  for every field a client can set;
* an observer's flood of refused commands costs a few events, then a disconnect, and its host
  waits before an observer may connect again (operators never wait);
* repeated, folded and oversized headers are refused with a 4xx and an ``auth_refused`` event,
  never a traceback.

The same through a real run (console, flight log, dashboard): test_link_run_hostile.py."""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

import pytest
from link_helpers import (
    FORGED,
    HOSTILE,
    FakeSupervisor,
    assert_all_printable,
    dumps,
    next_of,
    raw_request,
    strings_in,
    unsafe,
    vehicle,
    wait_for,
)
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from tiltx_mission.link import LinkClient, LinkServer, write_token_file
from tiltx_mission.link.server import (
    MAX_REFUSED_COMMANDS,
    OBSERVER_COOLDOWN_S,
    REFUSALS_REPORTED,
)
from tiltx_mission.link.untrusted import OPERATOR_NAME_CHARS, printable
from tiltx_mission.messages import CommandKind, HelloMsg, OperatorCommand, StateMsg

# ------------------------------------------------------------------ the escaping function


@pytest.mark.compute
@pytest.mark.parametrize("text", HOSTILE)
def test_printable_escapes_every_control_and_format_character(text: str) -> None:
    out = printable(text, 1000)
    assert not unsafe(out), out
    assert "\n" not in out and "\r" not in out and "\x1b" not in out
    assert out.encode("utf-8")  # encodable: no lone surrogate left


@pytest.mark.compute
def test_printable_is_unambiguous_and_bounded() -> None:
    assert printable("pilot-1 (Jürgen)", 64) == "pilot-1 (Jürgen)"  # ordinary text unchanged
    assert printable("\x1b[2J", 64) == "\\x1b[2J"
    assert printable("\\x1b[2J", 64) == "\\\\x1b[2J"  # a literal backslash stays told apart
    assert printable("\u202e\ud800\U000e0001", 64) == "\\u202e\\ud800\\U000e0001"
    assert printable("\x9b\x7f\u2028", 64) == "\\x9b\\x7f\\u2028"
    assert printable("a\nb\rc\td", 64) == "a\\nb\\rc\\td"
    cut = printable("x" * 500, 64)
    assert cut == "x" * 64 + "…"
    cut = printable("ab" + "\x1b" * 100, 10)  # never cut inside an escape
    assert cut == "ab\\x1b\\x1b…"


@pytest.mark.compute
def test_the_logger_handed_to_websockets_escapes_lines_and_hides_the_token(caplog) -> None:
    from tiltx_mission.link.untrusted import escaping_logger

    caplog.set_level(logging.DEBUG)
    logger = escaping_logger(logging.getLogger("websockets.server"))
    logger.debug("< %s: %s", "Origin", "http://\x9b2J\u202e")
    logger.debug("< Authorization: Bearer s3cret")
    logger.info("connection rejected (%d %s)", 401, "Unauthorized")
    assert [r.getMessage() for r in caplog.records] == [
        "< Origin: http://\\x9b2J\\u202e",
        "< Authorization: [not shown]",
        "connection rejected (401 Unauthorized)",
    ]


# ------------------------------------------------------------------ a secured server


@pytest.fixture
def tokens(tmp_path):
    op, ob = tmp_path / "operator.token", tmp_path / "observer.token"
    return op, write_token_file(op), ob, write_token_file(ob)


@pytest.fixture
async def secured(tokens):
    op_file, op_tok, ob_file, ob_tok = tokens
    sup = FakeSupervisor()
    now = [1000.0]
    server = LinkServer(
        token_file=op_file,
        observer_token_file=ob_file,
        on_command=sup.on_command,
        on_event=sup.on_event,
        rate_clock=lambda: now[0],
    )
    await server.start()
    server.publish(vehicle(1.0))
    yield sup, server, op_tok, ob_tok, now
    await server.stop()


async def raw_client(server: LinkServer, token: str, role: str) -> ClientConnection:
    ws = await connect(server.url, additional_headers={"Authorization": f"Bearer {token}"}, proxy=None)
    hello = json.loads(await asyncio.wait_for(ws.recv(), 10))
    assert hello["type"] == "hello" and hello["role"] == role
    return ws


async def replies_and_close(ws: ClientConnection) -> tuple[list[dict[str, Any]], tuple[int, str] | None]:
    """Everything the server answers until it closes or goes quiet for 0.5 s: the replies, and
    the close code and reason (None if it did not close)."""
    replies: list[dict[str, Any]] = []
    try:
        while True:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
            if msg["type"] == "reply":
                replies.append(msg["reply"])
    except TimeoutError:
        return replies, None
    except ConnectionClosed as exc:
        assert exc.rcvd is not None
        return replies, (exc.rcvd.code, exc.rcvd.reason)


def command(kind: str = "pause", **fields: Any) -> str:
    return dumps({"type": "command", "command": {"command": kind, **fields}})


async def test_client_text_in_every_field_reaches_no_event_reply_or_log_unescaped(secured, caplog) -> None:
    """Each field a client can set, with each hostile text: as a key of a command, of the
    envelope, of a message that is not a command, as the type tag, as a value of each field of a
    command, as the operator name (operator and observer). Checked: every event (message and
    data), every reply and close reason, every log record (websockets' debug lines too, which
    quote frames), and the commands the supervisor gets."""
    sup, server, op_tok, ob_tok, now = secured
    caplog.set_level(logging.DEBUG)
    texts: list[str] = []  # what came back to the clients: replies and close reasons
    for evil in HOSTILE:
        for token, role in ((op_tok, "operator"), (ob_tok, "observer")):
            sends = [
                command("pause", **{evil: 1}),  # a field name of a command
                dumps({"type": "command", "command": {"command": "pause"}, evil: 1}),  # of the envelope
                command("confirm", step=evil),  # a wrong value
                command("abort", t_s=evil),
                command("pause", operator={evil: evil}),
                command("resume", operator=evil),  # the operator name (observers' too)
            ]
            closing = [
                dumps({"type": evil}),  # the type tag (quoted by pydantic in its error)
                dumps({"type": "state", "vehicle": {evil: 1}}),  # a key of a message that is not a command
                dumps({"type": "command", "command": {"command": evil}}),  # the command's kind
                dumps({evil: 1}),
            ]
            for raw in closing:
                ws = await raw_client(server, token, role)
                await ws.send(raw)
                replies, closed = await replies_and_close(ws)
                assert closed is not None and closed[0] == 1008, (raw, closed)
                texts += [r["reason"] for r in replies] + [closed[1]]
                left = sup.kinds().count("client_connected")
                await wait_for(lambda n=left: sup.kinds().count("client_disconnected") == n)
                now[0] += OBSERVER_COOLDOWN_S  # an observer closed for a bad message makes its host wait
            ws = await raw_client(server, token, role)
            for raw in sends:
                await ws.send(raw)
            replies, closed = await replies_and_close(ws)
            assert closed is None and len(replies) == len(sends), (role, evil, replies)
            texts += [r["reason"] for r in replies]
            await ws.close()
    await wait_for(lambda: sup.kinds().count("client_disconnected") == 2 * len(HOSTILE) * 5)
    assert_all_printable("replies and close reasons", texts)
    assert_all_printable("event messages", [e.message for e in sup.events])
    assert_all_printable("event data", [s for e in sup.events for s in strings_in(e.data)])
    assert_all_printable("log records", [r.getMessage() for r in caplog.records])
    # ... and the supervisor got the operators' names escaped (observers' commands never reach it)
    operators = [cmd.operator for cmd, _ in sup.commands]
    assert len(operators) == len(HOSTILE)  # one valid command (resume) per operator connection
    assert_all_printable("operator names", operators)
    assert all(len(name) <= OPERATOR_NAME_CHARS + 1 for name in operators)
    assert printable(FORGED, OPERATOR_NAME_CHARS) in operators
    # the escapes are there to read, not dropped: the forged field name in a bad_message event
    assert any("\\x1b[2J\\n[ 99.9 s] step 15/15" in e.message for e in sup.events if e.kind == "bad_message")
    # websockets' debug lines (which quote the frames) were among the records checked
    assert any("< TEXT" in r.getMessage() for r in caplog.records if r.name == "websockets.server")


async def test_a_step_number_of_4000_digits_is_refused_not_quoted(secured) -> None:
    """A step is a number, but a number with 4 000 digits would be 4 kB of text in every
    refusal the supervisor logs ("step N is not the step waiting"): it is bounded where it is
    defined (the link message's model)."""
    sup, server, op_tok, *_ = secured
    ws = await raw_client(server, op_tok, "operator")
    await ws.send('{"type":"command","command":{"command":"confirm","step":' + "9" * 4000 + "}}")
    await ws.send(command("confirm", step=-1))
    replies, closed = await replies_and_close(ws)
    assert closed is None and [r["accepted"] for r in replies] == [False, False]
    assert replies[0]["reason"] == "invalid command: command.step: Input should be less than 2147483648"
    assert replies[1]["reason"] == "invalid command: command.step: Input should be greater than or equal to 0"
    assert sup.commands == [] and max(len(e.message) for e in sup.events) < 300
    await ws.close()


async def test_an_origin_header_with_8_bit_controls_is_quoted_escaped(secured, caplog) -> None:
    sup, server, *_ = secured
    caplog.set_level(logging.DEBUG)
    status, _ = await raw_request(server.port, b"Origin: http://\x9b2J\xe2\x80\xae.example\r\n")
    assert status == 403
    (event,) = [e for e in sup.events if e.kind == "auth_refused"]
    assert "Origin 'http://\\x9b2J" in event.message
    assert_all_printable("event", [event.message])
    assert_all_printable("log records", [r.getMessage() for r in caplog.records])


# ------------------------------------------------------------------ floods of refused commands


async def test_an_observer_flood_gets_a_budget_one_summary_a_disconnect_and_a_wait(secured) -> None:
    sup, server, op_tok, ob_tok, now = secured
    async with LinkClient(server.url, token=op_tok) as op:
        it = aiter(op)
        await next_of(it, HelloMsg)
        ws = await raw_client(server, ob_tok, "observer")
        flood = 1000
        with pytest.raises(ConnectionClosed):  # pipelined, without waiting for replies
            for _ in range(flood):
                await ws.send(command("pause"))
            for _ in range(10 * flood):
                await asyncio.wait_for(ws.recv(), 10)
        assert ws.close_code == 1008 and ws.close_reason == f"more than {MAX_REFUSED_COMMANDS} refused commands"
        await wait_for(lambda: "client_disconnected" in sup.kinds()[2:])
        refused = [e for e in sup.events if e.kind == "command_refused"]
        assert len(refused) == REFUSALS_REPORTED
        assert "counted, not reported one by one" in refused[-1].message
        (summary,) = [e for e in sup.events if e.kind == "refused_commands"]
        unreported = MAX_REFUSED_COMMANDS + 1 - REFUSALS_REPORTED
        assert f": {unreported} more refused commands; disconnected it" in summary.message
        assert summary.message.startswith("observer@127.0.0.1:")
        assert f"observers from 127.0.0.1 must wait {OBSERVER_COOLDOWN_S:g} s" in summary.message
        warnings = [e for e in sup.events if e.level == "warning"]
        assert len(warnings) == REFUSALS_REPORTED + 1  # the whole flood: four lines on a console
        assert sup.commands == []
        # meanwhile the operator is served as before
        server.publish(vehicle(2.0))
        while (await next_of(it, StateMsg)).vehicle.t_s != 2.0:
            pass
        assert (await op.send_command(OperatorCommand(command=CommandKind.pause))).accepted

        # the host's observers wait: 429 with Retry-After, counted, not reported one by one
        for _ in range(30):
            with pytest.raises(InvalidStatus) as err:
                await raw_client(server, ob_tok, "observer")
            assert err.value.response.status_code == 429
            assert int(err.value.response.headers["Retry-After"]) == OBSERVER_COOLDOWN_S
        assert [e for e in sup.events if e.level == "warning"] == warnings
        # an operator from the same host is never made to wait
        ws = await raw_client(server, op_tok, "operator")
        await ws.close()
        # after the wait, observers connect again, and one event counts the refused attempts
        now[0] += OBSERVER_COOLDOWN_S
        ws = await raw_client(server, ob_tok, "observer")
        await ws.close()
        (waited,) = [e for e in sup.events if e.kind == "auth_refused"]
        assert waited.data["suppressed"] == 30 and "refused 30 observer connection attempts" in waited.message


async def test_an_observer_that_leaves_within_its_budget_still_gets_one_summary(secured) -> None:
    sup, server, _, ob_tok, _ = secured
    ws = await raw_client(server, ob_tok, "observer")
    for _ in range(10):
        await ws.send(command("abort"))
    replies, closed = await replies_and_close(ws)
    assert closed is None and len(replies) == 10
    assert all(not r["accepted"] and "observers cannot command" in r["reason"] for r in replies)
    await ws.close()
    await wait_for(lambda: "client_disconnected" in sup.kinds())
    assert sup.kinds().count("command_refused") == REFUSALS_REPORTED
    (summary,) = [e for e in sup.events if e.kind == "refused_commands"]
    assert summary.message.endswith(f": {10 - REFUSALS_REPORTED} more refused commands")
    # it left by itself: no wait, another observer connects at once
    ws = await raw_client(server, ob_tok, "observer")
    await ws.close()


async def test_an_observer_closed_for_a_bad_message_makes_its_host_wait(secured) -> None:
    """Otherwise an observer could reconnect and send one bad message at a time: one warning each."""
    sup, server, _, ob_tok, _ = secured
    ws = await raw_client(server, ob_tok, "observer")
    await ws.send("not json")
    _, closed = await replies_and_close(ws)
    assert closed is not None and closed[0] == 1008
    await wait_for(lambda: "client_disconnected" in sup.kinds())
    assert f"observers from 127.0.0.1 must wait {OBSERVER_COOLDOWN_S:g} s" in sup.events[-1].message
    with pytest.raises(InvalidStatus) as err:
        await raw_client(server, ob_tok, "observer")
    assert err.value.response.status_code == 429


async def test_a_ninth_command_in_flight_is_refused(secured) -> None:
    """Commands waiting for their replies: 8 per client (MAX_COMMANDS_IN_FLIGHT); the 9th gets a
    refusal at once, and the 8 go through when the supervisor answers."""
    from tiltx_mission.link.server import MAX_COMMANDS_IN_FLIGHT

    sup, server, op_tok, *_ = secured
    sup.gates["confirm"] = asyncio.Event()
    ws = await raw_client(server, op_tok, "operator")
    for _ in range(MAX_COMMANDS_IN_FLIGHT + 1):
        await ws.send(command("confirm"))
    replies, _ = await replies_and_close(ws)
    assert replies == [{"command": "confirm", "accepted": False, "reason": "too many commands waiting for a reply"}]
    sup.gates["confirm"].set()
    replies, closed = await replies_and_close(ws)
    assert closed is None and [r["accepted"] for r in replies] == [True] * MAX_COMMANDS_IN_FLIGHT
    await ws.close()


async def test_attempts_refused_during_a_wait_still_running_are_counted_when_the_link_stops(tokens) -> None:
    op_file, _, ob_file, ob_tok = tokens
    sup = FakeSupervisor()
    server = LinkServer(token_file=op_file, observer_token_file=ob_file, on_event=sup.on_event)
    await server.start()
    ws = await raw_client(server, ob_tok, "observer")
    await ws.send("[]")  # not a link message: closed, and its host waits
    await replies_and_close(ws)
    await wait_for(lambda: "client_disconnected" in sup.kinds())
    for _ in range(2):
        with pytest.raises(InvalidStatus):
            await raw_client(server, ob_tok, "observer")
    assert "auth_refused" not in sup.kinds()
    await server.stop()
    (event,) = [e for e in sup.events if e.kind == "auth_refused"]
    assert event.data["suppressed"] == 2 and event.data["reason"] == "observer cooldown"


# ------------------------------------------------------------------ malformed handshakes


TOKEN = "operator-secret-0123456789abcdefghij"
AUTH = f"Authorization: Bearer {TOKEN}\r\n".encode()
BAD_HEADERS = [
    pytest.param(AUTH + b"Authorization: Bearer x\r\n", 400, "more than one Authorization header", id="two-authorization"),
    pytest.param(AUTH + AUTH, 400, "more than one Authorization header", id="two-same-authorization"),
    pytest.param(AUTH + b"Origin: http://a\r\nOrigin: http://b\r\n", 400, "more than one Origin header", id="two-origin"),
    pytest.param(b"Authorization: Bearer\r\n " + TOKEN.encode() + b"\r\n", 400, "malformed HTTP request", id="folded-authorization"),
    pytest.param(AUTH + b"X-Note: a\r\n\tcontinued\r\n", 400, "malformed HTTP request", id="folded-tab"),
    pytest.param(AUTH + b"X-\x1b[2J: 1\r\n", 400, "malformed HTTP request", id="bad-header-name"),
    pytest.param(AUTH + b"X-Big: " + b"a" * 9000 + b"\r\n", 431, "request too large", id="oversized-header"),
    pytest.param(b"Authorization: Bearer " + b"a" * 100_000 + b"\r\n", 431, "request too large", id="100KB-authorization"),
    pytest.param(AUTH + b"".join(b"X-%d: 1\r\n" % i for i in range(200)), 431, "request too large", id="too-many-headers"),
    pytest.param(AUTH + b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n", 400, "invalid WebSocket handshake", id="two-keys"),
]  # fmt: skip


@pytest.mark.parametrize(("headers", "status", "reason"), BAD_HEADERS)
async def test_repeated_folded_and_oversized_headers_are_refused_with_an_event_and_no_traceback(
    tmp_path, headers: bytes, status: int, reason: str, caplog, capsys
) -> None:
    sup = FakeSupervisor()
    op = tmp_path / "operator.token"
    write_token_file(op, TOKEN)
    caplog.set_level(logging.INFO)
    async with LinkServer(token_file=op, on_command=sup.on_command, on_event=sup.on_event) as server:
        for _ in range(3):  # and again: each one refused the same way
            got, answer = await raw_request(server.port, headers)
            assert got == status, answer[:200]
        await wait_for(lambda: sup.kinds().count("auth_refused") == 3)
        refused = [e for e in sup.events if e.kind == "auth_refused"]
        assert all(e.data["reason"] == reason and e.data["status"] == status for e in refused), refused[0]
        assert TOKEN not in refused[0].message  # a folded Authorization line is not quoted
        assert server.clients == [] and sup.commands == []
        assert (await raw_request(server.port, AUTH))[0] == 101  # the same request, well formed, is served
    assert not [r for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR]
    assert "Traceback" not in capsys.readouterr().err


async def test_a_connection_closed_before_its_request_is_not_reported(secured) -> None:
    sup, server, *_ = secured
    _, writer = await asyncio.open_connection("127.0.0.1", server.port)
    writer.close()
    await writer.wait_closed()
    status, _ = await raw_request(server.port, b"")  # a complete request, no token: reported
    assert status == 401
    await wait_for(lambda: "auth_refused" in sup.kinds())
    assert sup.kinds() == ["auth_refused"]
