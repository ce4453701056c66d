"""The dashboard at the end of a run: the supervisor's last message (``run_ended``) puts up the
end screen (outcome, reason, flight log, what to press) — over the real link (`monitor`) and on
the in-process source (`run --tui`); a deliberate end is "mission ended", never "link lost"."""

from __future__ import annotations

from dash_helpers import MutableClock, ScriptedSource, connected_script, full_state, log_items, screen_text
from link_helpers import FakeSupervisor, wait_for

from tiltx_mission.dashboard import DashboardApp
from tiltx_mission.dashboard.app import RunEndedScreen
from tiltx_mission.link import LinkClient, LinkServer, LinkStatus
from tiltx_mission.messages import CommandKind, Event, EventLevel, RunEnded, RunState

URL = "ws://127.0.0.1:8765"
LOG = "/home/pi/logs/wall-inspection-20250101-120000.mcap"
REASON = "tracking_error: tilt 4.1° behind its goal for 0.5 s"


def mission_ended_event() -> Event:
    return Event(
        t_s=95.2,
        level=EventLevel.warning,
        source="supervisor",
        kind="mission_ended",
        message=f"mission ended: failsafe ({REASON})",
        data={"exit_code": 4, "outcome": "failsafe", "reason": REASON},
    )


def end_script() -> list[object]:
    return [
        *connected_script(),
        full_state(10.0, state=RunState.failed),
        *log_items(),
        RunEnded(mission="wall-inspection", outcome="failsafe", exit_code=4, reason=REASON, log_path=LOG, t_s=95.2),
        LinkStatus(connected=False, reason="mission ended: failsafe (exit 4)", attempt=1, ended=True),
    ]


def settled(app: DashboardApp, n: int, advance_s: float = 0.0):
    async def run_before(pilot) -> None:
        await wait_for(lambda: app.items_seen >= n and isinstance(app.screen, RunEndedScreen), what="end screen")
        app.model.clock.t += advance_s  # type: ignore[attr-defined]
        app.render_all()
        await pilot.pause()

    return run_before


def test_end_screen_80x24(snap_compare):
    items = end_script()
    app = DashboardApp(ScriptedSource(items), clock=MutableClock(), tick_s=0, url=URL)
    assert snap_compare(app, terminal_size=(80, 24), run_before=settled(app, len(items), advance_s=30.0))


def test_end_banner_after_esc_80x24(snap_compare):
    items = end_script()
    app = DashboardApp(ScriptedSource(items), clock=MutableClock(), tick_s=0, url=URL)
    assert snap_compare(
        app, terminal_size=(80, 24), run_before=settled(app, len(items), advance_s=30.0), press=["escape"]
    )


async def test_end_screen_content_and_keys():
    items = end_script()
    source = ScriptedSource(items)
    clock = MutableClock()
    app = DashboardApp(source, clock=clock, tick_s=0, url=URL)
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(lambda: isinstance(app.screen, RunEndedScreen), what="end screen")
        clock.t += 60.0  # a minute later nothing is "stale" or "lost": it is the final state
        app.render_all()
        await pilot.pause()
        text = screen_text(app)
        for shown in ("MISSION ENDED", "FAILSAFE (exit 4)", REASON[:40], LOG, "q quit", "esc back to the final state"):
            assert shown in text, shown
        assert "LINK LOST" not in text and "stale" not in text
        await pilot.press("escape")
        await pilot.pause()
        assert not isinstance(app.screen, RunEndedScreen)
        text = screen_text(app)
        assert "MISSION ENDED: FAILSAFE (exit 4)" in text and "q quits" in text
        assert "LINK LOST" not in text
        # the run is over: the command keys send nothing
        await pilot.press("p")
        await pilot.press("a")
        await pilot.pause()
        assert source.commands == [] and app.commands_sent == []
        await pilot.press("q")
        await wait_for(lambda: not app.is_running, what="quit")


async def test_remote_monitor_says_mission_ended_when_the_supervisor_closes_the_link():
    sup = FakeSupervisor()
    server = LinkServer(on_command=sup.on_command, mission_name="wall-inspection")
    await server.start()
    server.log_path = LOG
    server.publish(full_state(10.0, state=RunState.running))
    client = LinkClient(server.url, backoff_initial_s=0.05, backoff_max_s=0.1)
    app = DashboardApp(client, clock=MutableClock(), url=server.url, operator="tester", tick_s=0.1)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(lambda: app.model.connected and app.model.mission is not None, what="connected")
        server.publish(full_state(95.0, state=RunState.failed))
        server.publish(mission_ended_event())
        await server.stop()
        await wait_for(lambda: isinstance(app.screen, RunEndedScreen), what="end screen")
        await wait_for(lambda: app.consumer_done.is_set(), what="the client stopped")
        await pilot.pause()
        text = screen_text(app)
        assert "MISSION ENDED" in text and "FAILSAFE (exit 4)" in text and LOG in text
        assert "LINK LOST" not in text and "reconnecting" not in text
        e = app.model.run_ended
        assert e is not None and (e.outcome, e.exit_code, e.reason, e.log_path) == ("failsafe", 4, REASON, LOG)
        assert app.model.mission is not None and app.model.mission.state == RunState.failed
        assert client.attempts == 1
        await pilot.press("q")


async def test_in_process_dashboard_shows_the_end_on_the_local_source():
    """The `run --tui` path: LinkServer.local_source(), the supervisor's link stopping at the end."""
    server = LinkServer(on_command=FakeSupervisor().on_command, mission_name="wall-inspection")
    server.log_path = LOG
    server.publish(full_state(10.0, state=RunState.running))
    app = DashboardApp(server.local_source(), clock=MutableClock(), tick_s=0, operator="tui")
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(lambda: app.model.mission is not None, what="state")
        server.publish(mission_ended_event())
        await server.stop()
        await wait_for(lambda: isinstance(app.screen, RunEndedScreen), what="end screen")
        await pilot.pause()
        text = screen_text(app)
        assert "FAILSAFE (exit 4)" in text and LOG in text and "q quit" in text
        assert "LINK LOST" not in text
        await pilot.press("c")
        assert all(c.command != CommandKind.confirm for c in app.commands_sent)
        await pilot.press("q")
        await wait_for(lambda: not app.is_running, what="quit")


async def test_a_burst_of_states_is_drawn_a_few_times_not_once_each():
    """The operator's dashboards redraw states at most every RENDER_INTERVAL_S (the in-process one
    shares the supervisor's loop): 200 states back to back are a handful of redraws, and the
    last one is on the screen."""
    from tiltx_mission.dashboard.app import RENDER_INTERVAL_S

    states = [full_state(10.0 + 0.1 * i, state=RunState.running, elapsed_s=float(i)) for i in range(200)]
    items = [*connected_script(), *states]
    app = DashboardApp(
        ScriptedSource(items), clock=MutableClock(), tick_s=0, url=URL, render_interval_s=RENDER_INTERVAL_S
    )
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_for(lambda: app.items_seen == len(items), what="all items")
        await wait_for(lambda: app._render_timer is None, what="the trailing redraw")
        await pilot.pause()
        assert app.renders < 20  # 200 without the interval
        assert "step 4/7  03:19" in screen_text(app)  # elapsed 199 s: the last state
