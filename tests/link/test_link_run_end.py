"""The end of a run on the link: the server's last ``run_ended`` message, close code 4000, and a
client that says "mission ended" and stops reconnecting (real server and client over 127.0.0.1)."""

from __future__ import annotations

import asyncio

from link_helpers import FakeSupervisor, next_of, vehicle
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from tiltx_mission.link import LinkClient, LinkServer, LinkStatus
from tiltx_mission.link.server import RUN_ENDED_CLOSE_CODE, parse_link_message
from tiltx_mission.messages import Event, EventLevel, HelloMsg, RunEnded, StateMsg


def mission_ended(outcome: str = "failsafe", code: int = 4, reason: str = "tracking_error: tilt 4.1° behind") -> Event:
    """The event the supervisor publishes as its run ends (Supervisor.run)."""
    return Event(
        t_s=42.5,
        level=EventLevel.warning,
        source="supervisor",
        kind="mission_ended",
        message=f"mission ended: {outcome} ({reason})",
        data={"exit_code": code, "outcome": outcome, "reason": reason},
    )


async def test_stop_after_the_run_sends_run_ended_then_closes_with_4000():
    server = LinkServer(on_command=FakeSupervisor().on_command, mission_name="wall-inspection")
    await server.start()
    server.log_path = "/data/logs/wall-inspection-1.mcap"
    server.publish(vehicle(1.0))
    received: list[object] = []
    async with connect(server.url, proxy=None) as ws:
        received.append(parse_link_message(await ws.recv()))  # hello
        received.append(parse_link_message(await ws.recv()))  # the latest state
        server.publish(mission_ended())
        stopping = asyncio.create_task(server.stop())
        try:
            while True:
                received.append(parse_link_message(await ws.recv()))
        except ConnectionClosed:
            pass
        await stopping
        assert ws.close_code == RUN_ENDED_CLOSE_CODE
        assert ws.close_reason == "mission ended: failsafe (exit 4)"
    assert isinstance(received[0], HelloMsg) and isinstance(received[1], StateMsg)
    last = received[-1]
    assert isinstance(last, RunEnded)
    assert last.outcome == "failsafe" and last.exit_code == 4
    assert last.reason == "tracking_error: tilt 4.1° behind"
    assert last.log_path == "/data/logs/wall-inspection-1.mcap" and last.mission == "wall-inspection"
    assert last.t_s == 42.5


async def test_client_reports_mission_ended_not_link_lost_and_stops_reconnecting():
    server = LinkServer(mission_name="wall-inspection")
    port = await server.start()
    server.publish(vehicle(1.0))
    client = LinkClient(server.url, backoff_initial_s=0.05, backoff_max_s=0.1)
    try:
        it = aiter(client)
        assert (await next_of(it, LinkStatus)).connected
        server.publish(mission_ended("completed", 0, ""))
        await server.stop(RunEnded(outcome="completed", exit_code=0, log_path="run.mcap"))
        ended = await next_of(it, RunEnded)
        assert (ended.outcome, ended.exit_code, ended.log_path) == ("completed", 0, "run.mcap")
        down = await next_of(it, LinkStatus)
        assert not down.connected and down.ended
        assert down.reason == "mission ended: completed (exit 0)"
        # nothing more: the iteration ends because the client's connection loop has returned
        rest = [item async for item in it]
        assert rest == []
        assert client.run_ended == ended
        assert client._task is not None and client._task.done()  # no reconnect is scheduled
        attempts = client.attempts
        again = LinkServer(port=port)
        await again.start()
        try:
            assert client.attempts == attempts and again.clients == []
        finally:
            await again.stop()
    finally:
        await client.close()


async def test_a_stop_with_no_known_end_is_a_loss_and_the_client_reconnects():
    server = LinkServer()
    await server.start()
    client = LinkClient(server.url, backoff_initial_s=0.05, backoff_max_s=0.1)
    try:
        it = aiter(client)
        assert (await next_of(it, LinkStatus)).connected
        await server.stop()
        down = await next_of(it, LinkStatus)
        assert not down.connected and not down.ended and client.run_ended is None
        assert "mission ended" not in down.reason
    finally:
        await client.close()


async def test_local_source_gets_run_ended_then_an_ended_status():
    server = LinkServer(mission_name="wall-inspection")
    server.log_path = "logs/w.mcap"
    src = server.local_source()
    server.publish(mission_ended("aborted", 3, "operator abort by tui"))
    await server.stop()
    items = [item async for item in src]
    ended = [i for i in items if isinstance(i, RunEnded)]
    assert len(ended) == 1 and ended[0].outcome == "aborted" and ended[0].log_path == "logs/w.mcap"
    last = items[-1]
    assert isinstance(last, LinkStatus) and last.ended and last.reason == "mission ended: aborted (exit 3)"


async def test_at_the_end_the_link_waits_for_a_first_client_that_is_still_starting():
    """`run --tui`: its dashboard process may connect only after a short run has ended; with
    ``first_client_wait_s`` the link waits for it, and it still gets the run's end."""
    server = LinkServer(mission_name="wall-inspection")
    server.first_client_wait_s = 30.0
    await server.start()
    server.publish(vehicle(1.0))
    server.publish(mission_ended("completed", 0, ""))
    stopping = asyncio.create_task(server.stop())
    await asyncio.sleep(0)  # stop() is waiting now: nobody has connected
    assert not stopping.done()
    client = LinkClient(server.url, backoff_initial_s=0.05)
    try:
        it = aiter(client)
        ended = await next_of(it, RunEnded)
        assert ended.outcome == "completed" and ended.exit_code == 0
        assert (await next_of(it, LinkStatus)).ended
        await stopping
    finally:
        await client.close()


def test_the_tui_dashboard_process_connects_through_loopback_with_the_runs_token(tmp_path):
    from types import SimpleNamespace

    from tiltx_mission.dashboard.inprocess import monitor_command

    token = tmp_path / "op.token"
    sup = SimpleNamespace(link=SimpleNamespace(host="0.0.0.0", port=8790), opts=SimpleNamespace(token_file=token))
    cmd = monitor_command(sup, tmp_path / "p.json")  # type: ignore[arg-type]
    assert cmd[1:5] == ["-m", "tiltx_mission", "monitor", "ws://127.0.0.1:8790"]
    assert cmd[cmd.index("--token-file") + 1] == str(token)
    assert cmd[cmd.index("--profile") + 1] == str(tmp_path / "p.json")
    sup.link.host, sup.opts.token_file = "::1", None
    cmd = monitor_command(sup, tmp_path / "p.json")  # type: ignore[arg-type]
    assert cmd[4] == "ws://[::1]:8790" and "--token-file" not in cmd
