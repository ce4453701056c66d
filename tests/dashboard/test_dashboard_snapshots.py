"""Snapshots of the main screens (pytest-textual-snapshot). Deterministic: a fixed clock, no
timer, scripted data through the in-process LocalSource (or a scripted source for link loss).
Update after a deliberate change with ``pytest tests/dashboard --snapshot-update`` and look at
the SVGs in tests/dashboard/__snapshots__/ before committing them."""

from __future__ import annotations

from typing import Any

from dash_helpers import MutableClock, ScriptedSource, connected_script, full_state, log_items
from link_helpers import wait_for

from tiltx_mission.dashboard import DashboardApp
from tiltx_mission.link import LinkServer, LinkStatus
from tiltx_mission.messages import RunState

URL = "ws://127.0.0.1:8765"


def local_app(**mission_kw: Any) -> tuple[DashboardApp, int]:
    server = LinkServer()
    server.publish(full_state(10.0, **mission_kw))
    items = log_items()
    for item in items:
        server.publish(item)
    app = DashboardApp(server.local_source(), clock=MutableClock(), tick_s=0, url=URL)
    return app, 3 + len(items)  # status, hello, state, backlog


def settle(app: DashboardApp, n: int, advance_s: float = 0.0):
    async def run_before(pilot: Any) -> None:
        await wait_for(lambda: app.items_seen >= n, what=f"{n} items")
        if advance_s:
            app.model.clock.t += advance_s  # type: ignore[attr-defined]
        app.render_all()
        await pilot.pause()

    return run_before


def test_main_screen_80x24(snap_compare):
    app, n = local_app()
    assert snap_compare(app, terminal_size=(80, 24), run_before=settle(app, n))


def test_main_screen_160x48(snap_compare):
    app, n = local_app()
    assert snap_compare(app, terminal_size=(160, 48), run_before=settle(app, n))


def test_running_mission_120x36(snap_compare):
    app, n = local_app(state=RunState.running)
    assert snap_compare(app, terminal_size=(120, 36), run_before=settle(app, n))


def test_abort_confirmation_80x24(snap_compare):
    app, n = local_app()
    assert snap_compare(app, terminal_size=(80, 24), run_before=settle(app, n), press=["a"])


def test_link_lost_stale_80x24(snap_compare):
    items = [
        *connected_script(),
        full_state(10.0),
        *log_items(),
        LinkStatus(connected=False, reason="connection lost (no close frame)", attempt=1),
    ]
    app = DashboardApp(ScriptedSource(items), clock=MutableClock(), tick_s=0, url=URL)
    assert snap_compare(app, terminal_size=(80, 24), run_before=settle(app, len(items), advance_s=7.5))


def test_connecting_no_data_80x24(snap_compare):
    items = [LinkStatus(connected=False, reason=f"cannot reach {URL}: connection refused", attempt=3)]
    app = DashboardApp(ScriptedSource(items), clock=MutableClock(), tick_s=0, url=URL)
    assert snap_compare(app, terminal_size=(80, 24), run_before=settle(app, 1))
