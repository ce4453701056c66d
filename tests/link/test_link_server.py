"""LinkServer + LinkClient over a real WebSocket on 127.0.0.1: fan-out, first state, commands,
flow control, disconnects and reconnects."""

from __future__ import annotations

import asyncio

import pytest
from link_helpers import FakeSupervisor, manipulator, mission, next_of, vehicle, wait_for

from tiltx_mission.link import LinkClient, LinkServer, LinkStatus, LinkUnavailable
from tiltx_mission.link.source import Outbox
from tiltx_mission.messages import (
    CommandKind,
    Event,
    EventMsg,
    HelloMsg,
    OperatorCommand,
    SafetyAction,
    SafetyDecision,
    SafetyMsg,
    StateMsg,
)


@pytest.fixture
async def sup_server():
    sup = FakeSupervisor()
    server = LinkServer(on_command=sup.on_command, on_event=sup.on_event, backlog=5)
    await server.start()
    yield sup, server
    await server.stop()


def client_for(server: LinkServer, **kw) -> LinkClient:
    kw.setdefault("backoff_initial_s", 0.05)
    kw.setdefault("backoff_max_s", 0.2)
    return LinkClient(server.url, **kw)


async def test_new_client_gets_hello_then_latest_merged_state_at_once(sup_server):
    _sup, server = sup_server
    server.publish(vehicle(1.0))
    server.publish(manipulator(1.1))
    server.publish(mission(1.2))
    server.publish(vehicle(2.0, armed=False))  # newer vehicle replaces the old one
    async with client_for(server) as client:
        it = aiter(client)
        status = await next_of(it, LinkStatus)
        assert status.connected and status.role == "operator"
        hello = await next_of(it, HelloMsg)
        assert hello.role == "operator" and hello.mission == "demo"
        state = await next_of(it, StateMsg)
        assert state.vehicle is not None and state.vehicle.t_s == 2.0 and state.vehicle.armed is False
        assert state.manipulator is not None and state.manipulator.measured is not None
        assert state.mission is not None and state.mission.mission == "demo"


async def test_fan_out_to_two_clients_and_backlog_of_events(sup_server):
    sup, server = sup_server
    for i in range(8):  # backlog keeps the last 5
        server.publish(Event(t_s=float(i), source="mission", kind="k", message=f"e{i}"))
    async with client_for(server) as a, client_for(server) as b:
        ia, ib = aiter(a), aiter(b)
        for it in (ia, ib):
            got = [(await next_of(it, EventMsg)).event.message for _ in range(5)]
            assert got == ["e3", "e4", "e5", "e6", "e7"]
        server.publish(SafetyDecision(t_s=9.0, rule="geofence", reason="out", actions=[SafetyAction.hold]))
        server.publish_state(vehicle=vehicle(9.0))
        for it in (ia, ib):
            d = await next_of(it, SafetyMsg)
            assert d.decision.rule == "geofence"
            s = await next_of(it, StateMsg)
            assert s.vehicle is not None and s.vehicle.t_s == 9.0
    names = [e.data.get("client") for e in sup.events if e.kind == "client_connected"]
    assert len(names) == 2 and names[0] != names[1]


async def test_command_round_trip_names_the_client(sup_server):
    sup, server = sup_server
    async with client_for(server) as client:
        it = aiter(client)
        await next_of(it, HelloMsg)
        reply = await client.send_command(OperatorCommand(command=CommandKind.pause, operator="alice"))
        assert reply.accepted and reply.command == CommandKind.pause
        sup.refuse["confirm"] = "nothing waits for confirmation"
        reply = await client.send_command(OperatorCommand(command=CommandKind.confirm, step=3))
        assert not reply.accepted and reply.reason == "nothing waits for confirmation"
    (c1, who1), (c2, _) = sup.commands
    assert c1.command == CommandKind.pause and c1.operator == "alice" and who1.startswith("operator@127.0.0.1:")
    assert c2.step == 3


async def test_failing_command_handler_gives_a_refusal_not_a_dead_link():
    async def broken(cmd, client):
        raise RuntimeError("boom")

    async with LinkServer(on_command=broken) as server, client_for(server) as client:
        await next_of(aiter(client), HelloMsg)
        reply = await client.send_command(OperatorCommand(command=CommandKind.resume))
        assert not reply.accepted and "boom" in reply.reason
        reply = await client.send_command(OperatorCommand(command=CommandKind.pause))
        assert not reply.accepted  # still answering


async def test_abort_is_not_held_up_by_a_slow_command(sup_server):
    sup, server = sup_server
    sup.gates["confirm"] = asyncio.Event()
    async with client_for(server) as a, client_for(server) as b:
        await next_of(aiter(a), HelloMsg)
        await next_of(aiter(b), HelloMsg)
        slow = asyncio.create_task(a.send_command(OperatorCommand(command=CommandKind.confirm)))
        await wait_for(lambda: len(sup.commands) == 1)
        reply_a = await a.send_command(OperatorCommand(command=CommandKind.abort))
        reply_b = await b.send_command(OperatorCommand(command=CommandKind.abort))
        assert reply_a.accepted and reply_b.accepted
        assert not slow.done()
        sup.gates["confirm"].set()
        assert (await slow).command == CommandKind.confirm


async def test_disconnecting_client_does_not_disturb_the_others(sup_server):
    sup, server = sup_server
    async with client_for(server) as stay:
        it = aiter(stay)
        await next_of(it, HelloMsg)
        leaver = client_for(server)
        await next_of(aiter(leaver), HelloMsg)
        await wait_for(lambda: len(server.clients) == 2)
        await leaver.close()
        await wait_for(lambda: "client_disconnected" in sup.kinds())
        server.publish(vehicle(5.0))
        s = await next_of(it, StateMsg)
        assert s.vehicle is not None and s.vehicle.t_s == 5.0
        assert (await stay.send_command(OperatorCommand(command=CommandKind.abort))).accepted
        assert len(server.clients) == 1


async def test_slow_client_gets_coalesced_state_and_publish_never_waits(sup_server):
    _sup, server = sup_server
    async with client_for(server) as client:
        it = aiter(client)
        await next_of(it, HelloMsg)
        await wait_for(lambda: len(server.clients) == 1)
        # The client reads nothing while 5000 states are published in one go (no await in
        # between, so the server cannot send any): at most one state waits for it.
        for i in range(5000):
            server.publish(vehicle(float(i)))
        info = server.clients[0]
        assert len(info.outbox) <= 2  # the coalesced state (+ at most one item in flight)
        last = None
        while last is None or last.vehicle.t_s != 4999.0:
            last = await next_of(it, StateMsg)
        assert last.vehicle.t_s == 4999.0


def test_outbox_coalesces_state_bounds_the_rest_and_counts_drops():
    box = Outbox(max_items=3)
    box.put(StateMsg(vehicle=vehicle(1.0)))
    box.put(EventMsg(event=Event(t_s=0, source="x", kind="a", message="1")))
    box.put(StateMsg(manipulator=manipulator(2.0)))
    box.put(EventMsg(event=Event(t_s=0, source="x", kind="a", message="2")))
    box.put(EventMsg(event=Event(t_s=0, source="x", kind="a", message="3")))  # drops event "1"
    assert len(box) == 3 and box.dropped == 1

    async def drain():
        out = []
        box.close()
        while (item := await box.get()) is not None:
            out.append(item)
        return out

    items = asyncio.run(drain())
    state = items[0]
    assert isinstance(state, StateMsg) and state.vehicle.t_s == 1.0 and state.manipulator.t_s == 2.0
    assert [i.event.message for i in items[1:]] == ["2", "3"]


async def test_link_loss_is_reported_and_client_reconnects_to_a_restarted_server():
    sup = FakeSupervisor()
    server = LinkServer(on_command=sup.on_command)
    port = await server.start()
    server.publish(vehicle(1.0))
    client = LinkClient(server.url, backoff_initial_s=0.05, backoff_max_s=0.2)
    try:
        it = aiter(client)
        assert (await next_of(it, LinkStatus)).connected
        await server.stop()
        down = await next_of(it, LinkStatus)
        assert not down.connected and down.reason
        with pytest.raises(LinkUnavailable):
            await client.send_command(OperatorCommand(command=CommandKind.pause))
        server2 = LinkServer(port=port, on_command=sup.on_command)
        server2.publish(vehicle(7.0))
        await server2.start()
        try:
            while True:
                st = await next_of(it, LinkStatus)
                if st.connected:
                    break
            s = await next_of(it, StateMsg)
            assert s.vehicle is not None and s.vehicle.t_s == 7.0
            assert (await client.send_command(OperatorCommand(command=CommandKind.resume))).accepted
            assert client.attempts >= 2
        finally:
            await server2.stop()
    finally:
        await client.close()


async def test_local_source_sees_what_a_remote_client_sees_and_commands_go_through(sup_server):
    sup, server = sup_server
    server.publish(vehicle(3.0))
    src = server.local_source()
    it = aiter(src)
    assert (await next_of(it, LinkStatus)).connected
    assert (await next_of(it, HelloMsg)).role == "operator"
    assert (await next_of(it, StateMsg)).vehicle.t_s == 3.0
    server.publish(Event(t_s=4.0, source="mission", kind="k", message="hi"))
    assert (await next_of(it, EventMsg)).event.message == "hi"
    assert (await src.send_command(OperatorCommand(command=CommandKind.abort))).accepted
    assert sup.commands[0][1] == "operator@local"
    await src.close()
    assert server.clients == []


async def test_publish_rejects_commands():
    server = LinkServer()
    with pytest.raises(TypeError):
        server.publish(OperatorCommand(command=CommandKind.abort))  # type: ignore[arg-type]


async def test_events_beyond_the_queue_bound_are_dropped_and_reported():
    sup = FakeSupervisor()
    async with LinkServer(on_event=sup.on_event, max_queue=10, backlog=5) as server, client_for(server) as client:
        await next_of(aiter(client), HelloMsg)
        await wait_for(lambda: len(server.clients) == 1)
        for i in range(100):  # no await in between: nothing can be sent meanwhile
            server.publish(Event(t_s=float(i), source="mission", kind="k", message=f"e{i}"))
        info = server.clients[0]
        assert len(info.outbox) == 10 and info.dropped == 90
        slow = [e for e in sup.events if e.kind == "client_slow"]
        assert [e.data["dropped"] for e in slow] == [1, 10]
        # the newest events still arrive, in order
        got = [(await next_of(aiter(client), EventMsg)).event.message for _ in range(10)]
        assert got == [f"e{i}" for i in range(90, 100)]


async def test_a_client_that_stops_reading_is_disconnected_and_the_rest_goes_on():
    from websockets.asyncio.client import connect

    sup = FakeSupervisor()
    server = LinkServer(on_event=sup.on_event, send_timeout_s=0.2, max_queue=100000)
    await server.start()
    try:
        stuck = await connect(server.url, proxy=None, max_queue=1, max_size=None, close_timeout=0.1)  # never reads
        async with client_for(server) as good:
            it = aiter(good)
            await next_of(it, HelloMsg)
            await wait_for(lambda: len(server.clients) == 2)
            big = "x" * 60_000
            i = 0
            async with asyncio.timeout(30):
                while "client_stalled" not in sup.kinds():
                    server.publish(Event(t_s=float(i), source="mission", kind="k", message=big))
                    i += 1
                    ev = await next_of(it, EventMsg)  # the good client keeps up
                    assert ev.event.t_s == float(i - 1)
            await wait_for(lambda: len(server.clients) == 1)
            server.publish(vehicle(3.0))
            assert (await next_of(it, StateMsg)).vehicle.t_s == 3.0
        await stuck.close()
    finally:
        await server.stop()


async def test_publish_from_another_thread_and_operator_count(sup_server):
    import threading

    _sup, server = sup_server
    assert server.operators_connected == 0
    async with client_for(server) as client:
        it = aiter(client)
        await next_of(it, HelloMsg)
        await wait_for(lambda: server.operators_connected == 1)
        t = threading.Thread(target=server.publish_threadsafe, args=(vehicle(42.0),))
        t.start()
        t.join()
        while (await next_of(it, StateMsg)).vehicle.t_s != 42.0:
            pass
    await wait_for(lambda: server.operators_connected == 0)
