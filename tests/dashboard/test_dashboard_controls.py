"""The dashboard's controls, driven with Textual's Pilot, through the real LinkServer and
LinkClient over a WebSocket on 127.0.0.1 (a scripted fake supervisor on the server side)."""

from __future__ import annotations

import pytest
from dash_helpers import MutableClock, full_state, log_items, screen_text, vehicle_state
from link_helpers import FakeSupervisor, wait_for
from rich.text import Text

from tiltx_mission.dashboard import ConfirmAbort, DashboardApp
from tiltx_mission.dashboard.widgets import Panel
from tiltx_mission.link import LinkClient, LinkServer, write_token_file
from tiltx_mission.messages import CommandKind, RunState


@pytest.fixture
async def link():
    sup = FakeSupervisor()
    server = LinkServer(on_command=sup.on_command, on_event=sup.on_event)
    await server.start()
    server.publish(full_state(10.0))
    for item in log_items():
        server.publish(item)
    yield sup, server
    await server.stop()


def dashboard(server: LinkServer, clock=None, **kw) -> DashboardApp:
    client = LinkClient(server.url, backoff_initial_s=0.05, backoff_max_s=0.2, **kw)
    return DashboardApp(client, clock=clock or MutableClock(), url=server.url, operator="tester", tick_s=0.1)


async def connected(app: DashboardApp) -> None:
    await wait_for(lambda: app.model.connected and app.model.mission is not None, what="dashboard connected")


def log_text(app: DashboardApp) -> str:
    return "\n".join(line.text for line in app.model.log)


async def test_pause_resume_confirm_keys_send_commands_and_show_replies(link):
    sup, server = link
    app = dashboard(server)
    async with app.run_test(size=(80, 24)) as pilot:
        await connected(app)
        await pilot.press("p")
        await wait_for(lambda: len(sup.commands) == 1)
        await pilot.press("r")
        await wait_for(lambda: len(sup.commands) == 2)
        await pilot.press("c")
        await wait_for(lambda: len(sup.commands) == 3)
        kinds = [c.command for c, _ in sup.commands]
        assert kinds == [CommandKind.pause, CommandKind.resume, CommandKind.confirm]
        confirm = sup.commands[2][0]
        assert confirm.step == 3 and confirm.operator == "tester"
        await wait_for(lambda: log_text(app).count("accepted") == 3)
        await pilot.pause()
        assert "confirm accepted" in screen_text(app)


async def test_refused_command_is_shown_as_refused(link):
    sup, server = link
    sup.refuse["resume"] = "not paused"
    app = dashboard(server)
    async with app.run_test() as pilot:
        await connected(app)
        await pilot.press("r")
        await wait_for(lambda: "resume REFUSED: not paused" in log_text(app))
        assert app.model.last_reply is not None and not app.model.last_reply.accepted


async def test_abort_asks_once_more(link):
    sup, server = link
    app = dashboard(server)
    async with app.run_test() as pilot:
        await connected(app)
        await pilot.press("a")
        await wait_for(lambda: isinstance(app.screen, ConfirmAbort))
        assert "ABORT THE MISSION?" in screen_text(app)
        await pilot.press("n")
        await wait_for(lambda: not isinstance(app.screen, ConfirmAbort))
        await pilot.press("a")
        await wait_for(lambda: isinstance(app.screen, ConfirmAbort))
        await pilot.press("escape")
        await wait_for(lambda: not isinstance(app.screen, ConfirmAbort))
        await wait_for(lambda: log_text(app).count("abort cancelled") == 2)
        assert sup.commands == []  # nothing sent after two cancels
        await pilot.press("a")
        await wait_for(lambda: isinstance(app.screen, ConfirmAbort))
        await pilot.press("p")  # other keys do nothing while the question is open
        await pilot.press("y")
        await wait_for(lambda: len(sup.commands) == 1)
        assert sup.commands[0][0].command == CommandKind.abort
        await wait_for(lambda: "abort accepted" in log_text(app))


async def test_link_loss_raises_banner_greys_data_and_reconnects():
    sup = FakeSupervisor()
    server = LinkServer(on_command=sup.on_command)
    port = await server.start()
    server.publish(full_state(10.0))
    clock = MutableClock()
    app = dashboard(server, clock=clock)
    async with app.run_test(size=(80, 24)) as pilot:
        await connected(app)
        await pilot.pause()
        assert "LINK LOST" not in screen_text(app)
        await server.stop()
        await wait_for(lambda: not app.model.connected, what="link loss noticed")
        clock.t += 5.0
        app.render_all()
        await pilot.pause()
        text = screen_text(app)
        assert "LINK LOST 5.0 s ago — reconnecting" in text
        assert app.query_one("#banner").has_class("-shown")
        assert app.query_one("#vehicle").has_class("-stale")
        assert "vehicle stale 5.0s" in text
        # a command while the link is down is reported, not lost silently
        await pilot.press("p")
        await wait_for(lambda: "pause not delivered" in log_text(app))
        # the supervisor comes back on the same port with newer state
        server2 = LinkServer(port=port, on_command=sup.on_command)
        server2.publish(full_state(20.0, state=RunState.paused))
        await server2.start()
        try:
            await wait_for(lambda: app.model.connected, what="reconnected")
            await wait_for(lambda: app.model.mission is not None and app.model.mission.state == RunState.paused)
            app.render_all()
            await pilot.pause()
            assert not app.query_one("#banner").has_class("-shown")
            assert not app.query_one("#vehicle").has_class("-stale")
            assert "PAUSED" in screen_text(app)
            await pilot.press("r")
            await wait_for(lambda: len(sup.commands) == 1)
            assert sup.commands[0][0].command == CommandKind.resume
        finally:
            await server2.stop()


async def test_stale_parts_are_greyed_with_their_age_and_recover(link):
    _sup, server = link
    clock = MutableClock()
    app = dashboard(server, clock=clock)
    async with app.run_test(size=(80, 24)) as pilot:
        await connected(app)
        clock.t += 3.25
        app.render_all()
        await pilot.pause()
        for pid in ("#vehicle", "#arm", "#mission", "#servos", "#drawing"):
            assert app.query_one(pid).has_class("-stale"), pid
        assert "vehicle stale 3.2s" in screen_text(app)
        content = app.query_one("#vehicle", Panel).content
        # all grey: no colour of its own, the panel's -stale style (dashboard.tcss) greys it
        assert isinstance(content, Text) and content.spans == [] and not content.style
        seen = app.items_seen
        server.publish(vehicle_state(11.0))  # only the vehicle is refreshed
        await wait_for(lambda: app.items_seen > seen)
        await pilot.pause()
        assert not app.query_one("#vehicle").has_class("-stale")
        assert app.query_one("#vehicle", Panel).content.spans  # colours are back
        assert app.query_one("#mission").has_class("-stale")


async def test_quitting_the_dashboard_stops_nothing(link):
    sup, server = link
    app = dashboard(server)
    async with app.run_test() as pilot:
        await connected(app)
        await wait_for(lambda: len(server.clients) == 1)
        await pilot.press("q")
    await wait_for(lambda: server.clients == [])
    assert sup.commands == []
    assert "client_disconnected" in sup.kinds()
    # the server goes on serving others
    async with LinkClient(server.url) as other:
        from link_helpers import next_of

        from tiltx_mission.messages import StateMsg

        assert (await next_of(aiter(other), StateMsg)).mission is not None


async def test_observer_dashboard_cannot_command(tmp_path):
    op, ob = tmp_path / "op", tmp_path / "ob"
    write_token_file(op)
    ob_token = write_token_file(ob)
    sup = FakeSupervisor()
    async with LinkServer(token_file=op, observer_token_file=ob, on_command=sup.on_command) as server:
        server.publish(full_state(10.0))
        app = dashboard(server, token=ob_token)
        async with app.run_test() as pilot:
            await connected(app)
            assert app.model.role == "observer"
            for key in ("p", "r", "c", "a"):
                await pilot.press(key)
            await pilot.pause()
            assert not isinstance(app.screen, ConfirmAbort)
            assert app.commands_sent == [] and sup.commands == []
            assert "observer" in screen_text(app)
            # each key said why it did nothing (the log), in the order pressed
            notes = [line.text for line in app.model.log if "refused: this is an observer view" in line.text]
            assert [n.split()[0] for n in notes] == ["pause", "resume", "confirm", "abort"]


async def test_read_only_view_refuses_commands_even_with_the_operators_token(tmp_path):
    """``monitor --read-only`` (the web dashboard's observer view): the link grants an operator,
    the view shows an observer and refuses every command itself; nothing reaches the supervisor."""
    from tiltx_mission.dashboard.sources import READ_ONLY_REASON, ReadOnlySource
    from tiltx_mission.link import LinkClient
    from tiltx_mission.messages import CommandKind, OperatorCommand

    sup = FakeSupervisor()
    async with LinkServer(on_command=sup.on_command) as server:  # loopback, no token: everyone is an operator
        server.publish(full_state(10.0))
        source = ReadOnlySource(LinkClient(server.url))
        app = DashboardApp(source, tick_s=0)
        async with app.run_test() as pilot:
            await connected(app)
            assert app.model.role == "observer"
            await pilot.press("c")
            await pilot.pause()
            reply = await source.send_command(OperatorCommand(command=CommandKind.confirm, operator="x"))
            assert not reply.accepted and reply.reason == READ_ONLY_REASON
            assert sup.commands == []


async def test_wrong_token_shows_refusal_in_banner(tmp_path):
    op = tmp_path / "op"
    write_token_file(op)
    async with LinkServer(token_file=op) as server:
        app = dashboard(server, token="nope")
        async with app.run_test() as pilot:
            await wait_for(lambda: "401" in app.model.link_reason)
            app.render_all()
            await pilot.pause()
            text = screen_text(app)
            assert "NO LINK" in text and "401" in text
            assert app.model.vehicle is None


async def test_resize_uses_the_room(link):
    _sup, server = link
    app = dashboard(server)
    async with app.run_test(size=(80, 24)) as pilot:
        await connected(app)
        assert not app.screen.has_class("-tall") and not app.screen.has_class("-wide")
        small_drawing = app.query_one("#drawing").content_size
        await pilot.resize_terminal(160, 48)
        await wait_for(lambda: app.screen.has_class("-tall") and app.screen.has_class("-wide"))
        await pilot.pause()
        big = app.query_one("#drawing").content_size
        assert big.width > small_drawing.width and big.height > small_drawing.height
        await wait_for(lambda: "goal°" in screen_text(app))  # the wide servo table


async def test_in_process_dashboard_on_a_local_source():
    """The `run --tui` path: the same app on LinkServer.local_source(), no socket involved."""
    sup = FakeSupervisor()
    server = LinkServer(on_command=sup.on_command)  # not even listening
    server.publish(full_state(10.0))
    app = DashboardApp(server.local_source(), clock=MutableClock(), tick_s=0.1, operator="pi")
    async with app.run_test() as pilot:
        await connected(app)
        await pilot.press("p")
        await pilot.press("a")
        await wait_for(lambda: isinstance(app.screen, ConfirmAbort))
        await pilot.press("y")
        await wait_for(lambda: len(sup.commands) == 2)
        assert [c.command for c, _ in sup.commands] == [CommandKind.pause, CommandKind.abort]
        assert all(who == "operator@local" for _, who in sup.commands)
        await server.stop()
        await wait_for(lambda: not app.model.connected)
        assert "the supervisor stopped its link" in app.model.link_reason
        await pilot.pause()
        assert app.query_one("#banner").has_class("-shown")
