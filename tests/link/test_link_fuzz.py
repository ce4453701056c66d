"""Hostile messages from an authenticated client (issue 16, "Bad input"): huge, deeply nested,
wrong types, unknown commands, not commands at all. Each gets a clear rejection (a refusal reply,
or a close with the reason), nothing reaches the supervisor, and the other clients go on."""

from __future__ import annotations

import asyncio
import json
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from link_helpers import FakeSupervisor, next_of, vehicle, wait_for
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from tiltx_mission.link import LinkClient, LinkServer, write_token_file
from tiltx_mission.link.server import (
    MAX_MESSAGE_BYTES,
    MAX_REFUSED_COMMANDS,
    REFUSALS_REPORTED,
    ClientInfo,
    _close_reason,
)
from tiltx_mission.link.source import Outbox
from tiltx_mission.messages import CommandKind, HelloMsg, OperatorCommand, ReplyMsg, StateMsg


@pytest.fixture
async def secured(tmp_path):
    op = tmp_path / "operator.token"
    token = write_token_file(op)
    sup = FakeSupervisor()
    server = LinkServer(token_file=op, on_command=sup.on_command, on_event=sup.on_event)
    await server.start()
    server.publish(vehicle(1.0))
    yield sup, server, token
    await server.stop()


async def raw_operator(server: LinkServer, token: str) -> ClientConnection:
    ws = await connect(server.url, additional_headers={"Authorization": f"Bearer {token}"}, proxy=None, max_size=None)
    hello = json.loads(await asyncio.wait_for(ws.recv(), 10))
    assert hello["type"] == "hello" and hello["role"] == "operator"
    return ws


async def closed_with(ws: ClientConnection) -> tuple[int, str]:
    """Read until the server closes; the close code and reason it gave."""
    with pytest.raises(ConnectionClosed) as ei:
        async with asyncio.timeout(10):
            while True:
                await ws.recv()
    rcvd = ei.value.rcvd
    assert rcvd is not None, "the server must close with a code and a reason"
    return rcvd.code, rcvd.reason


async def next_reply(ws: ClientConnection) -> dict[str, Any]:
    async with asyncio.timeout(10):
        while True:
            msg = json.loads(await ws.recv())
            if msg["type"] == "reply":
                return msg["reply"]


async def others_still_served(sup: FakeSupervisor, server: LinkServer, bystander: LinkClient, it: Any, t: float):
    server.publish(vehicle(t))
    while (await next_of(it, StateMsg)).vehicle.t_s != t:
        pass
    reply = await bystander.send_command(OperatorCommand(command=CommandKind.pause))
    assert reply.accepted
    assert [c.command for c, _ in sup.commands] == [CommandKind.pause]  # only the bystander's


CLOSING = [
    pytest.param(
        "[" * 30_000 + "]" * 30_000, "invalid message: Invalid JSON: recursion limit exceeded", id="deep-json"
    ),
    pytest.param(
        '{"type":"command","command":' * 2000 + "{}" + "}" * 2000, "invalid message: Invalid JSON", id="deep-commands"
    ),
    pytest.param("not json", "invalid message: Invalid JSON", id="not-json"),
    pytest.param(b"\xff\xfe\x00", "invalid message: Invalid JSON", id="binary"),
    pytest.param("[1, 2]", "invalid message: Input should be an object", id="array"),
    pytest.param('{"type": "launch"}', "invalid message: Input tag 'launch' found using 'type'", id="unknown-type"),
    pytest.param(
        '{"type":"command","command":{"command":"takeoff"}}',
        "invalid message: command.command: Input should be 'pause', 'resume', 'abort' or 'confirm'",
        id="unknown-command",
    ),
    pytest.param('{"type":"command","command":"abort"}', "invalid message: command: Input should be", id="wrong-shape"),
    pytest.param('{"type":"state","vehicle":null}', "clients may only send commands, not 'state' messages", id="state"),
    pytest.param(
        '{"type":"reply","reply":{"command":"abort","accepted":true}}',
        "clients may only send commands, not 'reply' messages",
        id="reply",
    ),
]


@pytest.mark.parametrize(("raw", "reason"), CLOSING)
async def test_invalid_message_closes_with_the_reason_and_nothing_else_happens(secured, raw, reason) -> None:
    sup, server, token = secured
    async with LinkClient(server.url, token=token) as bystander:
        it = aiter(bystander)
        await next_of(it, HelloMsg)
        ws = await raw_operator(server, token)
        await ws.send(raw)
        code, text = await closed_with(ws)
        assert code == 1008 and text.startswith(reason), text
        assert len(text.encode()) <= 123
        await wait_for(lambda: "bad_message" in sup.kinds())
        assert sup.kinds().count("bad_message") == 1
        assert sup.commands == []
        await others_still_served(sup, server, bystander, it, 2.0)


async def test_oversize_message_closes_1009_and_is_reported(secured) -> None:
    sup, server, token = secured
    async with LinkClient(server.url, token=token) as bystander:
        it = aiter(bystander)
        await next_of(it, HelloMsg)
        ws = await raw_operator(server, token)
        big = json.dumps({"type": "command", "command": {"command": "abort", "operator": "x" * MAX_MESSAGE_BYTES}})
        await ws.send(big)
        code, _ = await closed_with(ws)
        assert code == 1009
        await wait_for(lambda: "bad_message" in sup.kinds())
        event = next(e for e in sup.events if e.kind == "bad_message")
        assert f"larger than {MAX_MESSAGE_BYTES} bytes" in event.message
        assert sup.commands == []
        await others_still_served(sup, server, bystander, it, 3.0)


@pytest.mark.parametrize(
    ("command", "problem"),
    [
        ({"command": "confirm", "step": "three"}, "invalid command: command.step: Input should be a valid integer"),
        ({"command": "abort", "t_s": "soon"}, "invalid command: command.t_s: Input should be a valid number"),
        ({"command": "pause", "operator": ["x"]}, "invalid command: command.operator: Input should be a valid string"),
        ({"command": "resume", "extra": 1}, "invalid command: command.extra: Extra inputs are not permitted"),
    ],
)
async def test_known_command_with_a_wrong_field_gets_a_refusal_reply(secured, command, problem) -> None:
    sup, server, token = secured
    ws = await raw_operator(server, token)
    await ws.send(json.dumps({"type": "command", "command": command}))
    reply = await next_reply(ws)
    assert reply["command"] == command["command"] and reply["accepted"] is False
    assert reply["reason"].startswith(problem), reply["reason"]
    assert sup.commands == []
    # The connection stays up and a valid command still goes through.
    await ws.send(json.dumps({"type": "command", "command": {"command": "pause"}}))
    reply = await next_reply(ws)
    assert reply == {"command": "pause", "accepted": True, "reason": "ok"}
    await ws.close()


async def test_a_stream_of_invalid_commands_is_cut_off(secured) -> None:
    sup, server, token = secured
    ws = await raw_operator(server, token)
    bad = json.dumps({"type": "command", "command": {"command": "confirm", "step": "x"}})
    for _ in range(MAX_REFUSED_COMMANDS):
        await ws.send(bad)
        assert (await next_reply(ws))["accepted"] is False
    await ws.send(bad)
    code, text = await closed_with(ws)
    assert (code, text) == (1008, f"more than {MAX_REFUSED_COMMANDS} refused commands")
    assert sup.commands == []
    # the first few one by one, the rest in one summary as the client leaves
    await wait_for(lambda: "client_disconnected" in sup.kinds())
    assert sup.kinds().count("bad_message") == REFUSALS_REPORTED
    (summary,) = [e for e in sup.events if e.kind == "refused_commands"]
    unreported = MAX_REFUSED_COMMANDS + 1 - REFUSALS_REPORTED
    assert summary.message.endswith(f": {unreported} more refused commands; disconnected it")
    assert summary.data["refused"] == MAX_REFUSED_COMMANDS + 1
    # an operator is never made to wait: it reconnects at once
    ws = await raw_operator(server, token)
    await ws.close()


def test_close_reason_fits_a_close_frame() -> None:
    assert _close_reason("short") == "short"
    long = _close_reason("é" * 200)
    assert len(long.encode()) <= 123 and long.endswith("...")


# ------------------------------------------------------------------ fuzz of the message handler

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=12,
)
command_fields = st.fixed_dictionaries(
    {},
    optional={
        "command": st.sampled_from(["pause", "resume", "abort", "confirm", "takeoff", ""]) | json_values,
        "step": st.integers(-5, 5) | json_values,
        "t_s": st.floats() | json_values,
        "operator": st.text(max_size=10) | json_values,
        "bogus": json_values,
    },
)
messages = st.one_of(
    st.fixed_dictionaries(
        {"type": st.sampled_from(["command", "state", "reply", "hello", "event", "x"]) | json_values},
        optional={"command": command_fields | json_values},
    ).map(json.dumps),
    json_values.map(json.dumps),
    st.text(max_size=60),
    st.binary(max_size=60),
)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages)
def test_fuzz_client_messages_are_run_replied_or_refused(raw: str | bytes) -> None:
    async def check() -> None:
        sup = FakeSupervisor()
        server = LinkServer(on_command=sup.on_command, on_event=sup.on_event)
        info = ClientInfo(name="operator@fuzz", role="operator", peer="fuzz", connected_at=0.0, outbox=Outbox(100))
        close = server._on_client_message(info, raw)
        await asyncio.sleep(0)
        await asyncio.gather(*server._tasks)
        items = [await info.outbox.get() for _ in range(len(info.outbox))]
        replies = [item for item in items if isinstance(item, ReplyMsg)]
        if close is not None:  # refused by closing: said why, nothing ran, nothing replied
            assert isinstance(close, str) and close and not sup.commands and not replies
            assert sup.kinds() == ["bad_message"]
        elif sup.commands:  # a valid command: run once, its reply queued
            assert len(sup.commands) == 1 and [r.reply.accepted for r in replies] == [True]
        else:  # a known command with a wrong field: a refusal says what is wrong
            assert len(replies) == 1 and not replies[0].reply.accepted
            assert replies[0].reply.reason.startswith("invalid command: ")
            assert sup.kinds() == ["bad_message"]

    asyncio.run(check())
