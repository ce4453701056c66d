"""The live Foxglove server over real sockets (tiltx_mission/foxglove_live/server.py): the
protocol (greeting, subscriptions, message frames), the link's access rules, and what slow or
hostile clients can do: one that never reads, one that subscribes to everything, garbage."""

from __future__ import annotations

import asyncio
import json
import struct
from pathlib import Path
from typing import Any

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from tiltx_mission.errors import UserError
from tiltx_mission.foxglove_live import FoxgloveLiveServer, parse_address
from tiltx_mission.foxglove_live.client import FoxgloveClient
from tiltx_mission.foxglove_live.server import MAX_BAD_MESSAGES, MAX_CLIENT_MESSAGE_BYTES, SUBPROTOCOLS
from tiltx_mission.link import write_token_file

HEADER = struct.Struct("<BIQ")


def make(events: list[tuple[str, str, str]] | None = None, **kw: Any) -> FoxgloveLiveServer:
    def on_event(level: str, kind: str, message: str, data: dict[str, Any]) -> None:
        if events is not None:
            events.append((level, kind, message))

    srv = FoxgloveLiveServer("127.0.0.1", 0, on_event=on_event, **kw)
    srv.add_channel(
        "/state",
        encoding="json",
        schema_name="S",
        schema='{"type":"object"}',
        schema_encoding="jsonschema",
        latest_only=True,
    )
    srv.add_channel(
        "/events",
        encoding="json",
        schema_name="E",
        schema='{"type":"object"}',
        schema_encoding="jsonschema",
        latest_only=False,
    )
    srv.add_channel(
        "/scene",
        encoding="protobuf",
        schema_name="foxglove.SceneUpdate",
        schema=b"\x01\x02",
        schema_encoding="protobuf",
        latest_only=True,
    )
    return srv


async def until(cond: Any, timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not cond():
            await asyncio.sleep(0.01)


async def test_greeting_subscription_and_message_frames() -> None:
    srv = make()
    async with srv:
        for proto in SUBPROTOCOLS:
            async with FoxgloveClient(srv.url, subprotocol=proto) as c:
                assert c.ws.subprotocol == proto
                assert c.server_info["op"] == "serverInfo" and c.server_info["capabilities"] == []
                adv = {ch["topic"]: ch for ch in c.channels.values()}
                assert set(adv) == {"/state", "/events", "/scene"}
                assert adv["/scene"]["schema"] == "AQI=" and adv["/scene"]["schemaEncoding"] == "protobuf"
                assert adv["/state"]["schema"] == '{"type":"object"}' and adv["/state"]["encoding"] == "json"
                assert not srv.watched
                await c.subscribe(["/state", "/events"])
                await until(lambda: srv.watched)
                sid = srv.channel_id("/state")
                assert srv.wants(sid) and not srv.wants(srv.channel_id("/scene"))
                srv.publish(sid, 123456789012345, b'{"a":1}')
                srv.publish(srv.channel_id("/scene"), 1, b"nobody")  # nobody subscribed: not sent
                srv.publish(srv.channel_id("/events"), 7, b'{"e":1}')
                got = []
                async for m in c.messages():
                    got.append((m.topic, m.t_ns, m.data))
                    if len(got) == 2:
                        break
                assert got == [("/state", 123456789012345, b'{"a":1}'), ("/events", 7, b'{"e":1}')]
            await until(lambda: not srv.watched and not srv.clients)  # left: nothing is kept for it


async def test_no_known_subprotocol_is_refused() -> None:
    async with make() as srv:
        with pytest.raises(InvalidStatus) as err:
            async with connect(srv.url, subprotocols=["something.else"]):  # type: ignore[list-item]
                pass
        assert err.value.response.status_code == 400


async def test_loopback_by_default_a_token_elsewhere(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="without a token"):
        FoxgloveLiveServer("0.0.0.0", 0)
    assert parse_address("8766") == ("127.0.0.1", 8766)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    with pytest.raises(ValueError):
        parse_address("host:port")
    op, ob = tmp_path / "op", tmp_path / "ob"
    op_token, ob_token = write_token_file(op), write_token_file(ob)
    events: list[tuple[str, str, str]] = []
    srv = make(events, token_file=op, observer_token_file=ob)
    async with srv:
        for bad in (None, "wrong"):
            with pytest.raises(InvalidStatus) as err:
                async with FoxgloveClient(srv.url, token=bad):
                    pass
            assert err.value.response.status_code == 401
        with pytest.raises(InvalidStatus):  # a wrong token in the URL (the Foxglove app's way)
            async with connect(srv.url + "/?token=nope", subprotocols=[SUBPROTOCOLS[0]]):  # type: ignore[list-item]
                pass
        async with FoxgloveClient(srv.url, token=op_token) as c:
            assert c.channels
        async with FoxgloveClient(srv.url, token=ob_token) as c:
            assert c.channels
        # a browser (Origin header) with the token in the query string, as the Foxglove web app
        async with connect(
            srv.url + f"/?token={ob_token}",
            subprotocols=[SUBPROTOCOLS[1]],  # type: ignore[list-item]
            additional_headers={"Origin": "https://app.foxglove.dev"},
        ) as ws:
            assert json.loads(await ws.recv())["op"] == "serverInfo"
    refused = [e for e in events if e[1] == "foxglove_auth_refused"]
    assert len(refused) == 3 and "missing token" in refused[0][2] and "wrong token" in refused[1][2]


async def test_a_client_that_never_reads_is_bounded_and_then_dropped() -> None:
    events: list[tuple[str, str, str]] = []
    srv = make(events, send_timeout_s=1.0, max_queued_bytes=200_000, ping_interval_s=None)
    async with srv:
        # a raw client that subscribes and then never reads again
        ws = await connect(srv.url, subprotocols=[SUBPROTOCOLS[0]], max_size=None)  # type: ignore[list-item]
        await ws.recv()
        advert = json.loads(await ws.recv())
        ids = {c["topic"]: c["id"] for c in advert["channels"]}
        await ws.send(
            json.dumps(
                {"op": "subscribe", "subscriptions": [{"id": i, "channelId": c} for i, c in enumerate(ids.values())]}
            )
        )
        await until(lambda: srv.wants(ids["/events"]))
        client = srv.clients[0]
        ws.transport.pause_reading()  # the kernel's buffers fill, then the server's sends stall
        big = b"x" * 50_000
        for i in range(2000):  # 100 MB offered in all
            srv.publish(ids["/events"], i, big)
            srv.publish(ids["/state"], i, big)
            assert client.outbox.queued_bytes <= 200_000 + len(big)  # the state slot and the ordered cap
            if i % 50 == 0:
                await asyncio.sleep(0)  # the loop runs: the send task takes what the socket accepts
        assert client.outbox.dropped > 1000
        await until(lambda: not srv.clients, timeout_s=10.0)  # stalled for send_timeout_s: disconnected
        assert any(e[1] == "foxglove_client_stalled" for e in events)
        assert not srv.watched
        ws.transport.abort()


async def test_a_client_that_subscribes_to_everything_gets_each_channel_once() -> None:
    srv = make()
    async with srv, FoxgloveClient(srv.url) as c:
        ids = list(c.channels)
        subs = [{"id": i, "channelId": cid} for i, cid in enumerate(ids)]
        # the same channels again under new ids, a repeated id, more subscriptions than channels
        subs += [{"id": 100 + i, "channelId": cid} for i, cid in enumerate(ids)] + [{"id": 0, "channelId": ids[0]}]
        await c.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        # the server answers the message's problems once it has applied all of it
        async with asyncio.timeout(10):
            while not c.statuses:
                raw = await c.ws.recv()
                assert isinstance(raw, str), "a message frame before the subscribe was answered"
                if (msg := json.loads(raw))["op"] == "status":
                    c.statuses.append(msg)
        assert "already subscribed" in c.statuses[0]["message"], c.statuses  # (this message's answer)
        client = srv.clients[0]
        assert sorted(client.subscriptions.values()) == sorted(ids)
        for cid in ids:
            srv.publish(cid, 1, b"{}")
        frames = []
        while len(frames) < len(ids):
            raw = await asyncio.wait_for(c.ws.recv(), 5)
            if isinstance(raw, bytes):
                frames.append(HEADER.unpack_from(raw)[1])
        assert sorted(frames) == list(range(len(ids)))  # one message per channel, not two
        await c.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(range(len(ids)))}))
        await until(lambda: not srv.watched)


async def test_garbage_frames_are_answered_counted_and_then_closed() -> None:
    events: list[tuple[str, str, str]] = []
    srv = make(events)
    async with srv, FoxgloveClient(srv.url) as good:
        await good.subscribe(["/state"])
        ws = await connect(srv.url, subprotocols=[SUBPROTOCOLS[0]])  # type: ignore[list-item]
        garbage: list[str | bytes] = [
            b"\x01\x00\x00\x00\x00payload",  # client publish: not a capability here
            "not json",
            "[1, 2]",
            json.dumps({"op": "advertise", "channels": []}),
            json.dumps({"op": "subscribe", "subscriptions": "all"}),
            json.dumps({"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 1}]}),
            json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 999}]}),
            json.dumps({"op": "subscribe", "subscriptions": [{"id": True, "channelId": 1}]}),
            json.dumps({"op": "unsubscribe", "subscriptionIds": [42]}),
            "[" * 5000 + "]" * 5000,  # nesting deeper than the JSON parser's recursion limit
        ]
        for g in garbage:
            await ws.send(g)
        statuses = []
        while len(statuses) < len(garbage):
            m = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if m["op"] == "status":
                statuses.append(m)
        assert all(s["level"] == 1 for s in statuses)
        assert any("binary" in s["message"] for s in statuses) and any("not JSON" in s["message"] for s in statuses)
        await ws.send("still not json")  # the 11th: closed
        with pytest.raises(ConnectionClosed) as err:
            while True:
                await asyncio.wait_for(ws.recv(), 5)
        assert err.value.rcvd is not None and err.value.rcvd.code == 1008
        # a message over the size limit closes at once (1009)
        ws2 = await connect(srv.url, subprotocols=[SUBPROTOCOLS[0]], max_size=None)  # type: ignore[list-item]
        await ws2.send("x" * (MAX_CLIENT_MESSAGE_BYTES + 1))
        with pytest.raises(ConnectionClosed) as err:
            while True:
                await asyncio.wait_for(ws2.recv(), 5)
        assert err.value.rcvd is not None and err.value.rcvd.code == 1009
        # the well-behaved client was not disturbed
        srv.publish(srv.channel_id("/state"), 5, b'{"ok":true}')
        async for m in good.messages():
            assert m.data == b'{"ok":true}'
            break
    assert sum(1 for e in events if e[1] == "foxglove_bad_message") == 2  # the first one and the close
    assert MAX_BAD_MESSAGES == 10


async def test_a_new_subscriber_gets_the_last_full_scene_first() -> None:
    srv = make()
    async with srv, FoxgloveClient(srv.url) as c:
        sid = srv.channel_id("/scene")
        srv.publish(sid, 1, b"full scene", greet=True)  # nobody subscribed yet: kept as the greeting
        srv.publish(sid, 2, b"arm only")
        await c.subscribe(["/scene"])
        async for m in c.messages():
            assert (m.t_ns, m.data) == (1, b"full scene")
            break
