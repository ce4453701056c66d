"""The pilot-guidance panel (piloted flight, issue #25): snapshots of the screen a spotter reads
(pytest-textual-snapshot, deterministic: fixed clock, no timer, scripted states), and what the
panel says for each cue, read from the screen as text. Update the SVGs after a deliberate change
with ``pytest tests/dashboard --snapshot-update`` and look at them before committing."""

from __future__ import annotations

import math
from typing import Any

import pytest
from dash_helpers import MutableClock, ScriptedSource, connected_script, full_state, log_items, screen_text
from link_helpers import wait_for

from tiltx_mission.dashboard import DashboardApp
from tiltx_mission.messages import FlightMode, GuidanceCue, StateMsg
from tiltx_mission.mission.guidance import guide

URL = "ws://127.0.0.1:8765"
HOVER = (3.589, 0.0, -2.04)


def guidance_state(position: tuple[float, float, float], yaw_deg: float, **kw: Any) -> StateMsg:
    g = guide(
        20.0, position, math.radians(yaw_deg), HOVER, 0.0, tolerance_m=0.15, yaw_tolerance_rad=math.radians(10),
        target="conduit", held_s=kw.pop("held_s", 0.0), stable_s=3.0, flight_mode=FlightMode.posctl,
    )  # fmt: skip
    if kw:
        g = g.model_copy(update=kw)
    return full_state(20.0).model_copy(update={"guidance": g})


def app_with(*states: StateMsg) -> tuple[DashboardApp, int]:
    items = [*connected_script(), *states, *log_items()]
    return DashboardApp(ScriptedSource(items), clock=MutableClock(), tick_s=0, url=URL), len(items)


def settle(app: DashboardApp, n: int):
    async def run_before(pilot: Any) -> None:
        await wait_for(lambda: app.items_seen >= n, what=f"{n} items")
        app.render_all()
        await pilot.pause()

    return run_before


FLY = guidance_state((1.2, 0.4, -1.8), 20.0)  # behind and to the right of the hover point, turned right
HOLD = guidance_state((3.55, 0.03, -2.02), 2.0, held_s=1.4)


def test_guidance_fly_to_100x32(snap_compare):
    app, n = app_with(FLY)
    assert snap_compare(app, terminal_size=(100, 32), run_before=settle(app, n))


def test_guidance_hold_here_100x32(snap_compare):
    app, n = app_with(HOLD)
    assert snap_compare(app, terminal_size=(100, 32), run_before=settle(app, n))


def test_guidance_failsafe_land_80x24(snap_compare):
    land = guidance_state((3.5, 0.1, -2.0), 0.0, cue=GuidanceCue.land, text="LAND",
                          message="FAILSAFE: the arm is stowed. LAND NOW.")  # fmt: skip
    app, n = app_with(land)
    assert snap_compare(app, terminal_size=(80, 24), run_before=settle(app, n))


@pytest.mark.parametrize(
    ("state", "words"),
    [
        (FLY, ["FORWARD 2.11 m  LEFT 1.19 m  UP 0.24 m  YAW LEFT 20 deg", "YAW deg", "conduit", "POSCTL"]),
        (HOLD, ["H O L D   H E R E", "held 1.4/3 s"]),
    ],
    ids=["fly_to", "hold_here"],
)
async def test_guidance_panel_text(state: StateMsg, words: list[str]) -> None:
    app, n = app_with(state)
    async with app.run_test(size=(100, 32)) as pilot:
        await wait_for(lambda: app.items_seen >= n, what=f"{n} items")
        app.render_all()
        await pilot.pause()
        text = screen_text(app)
    for w in words:
        assert w in text, (w, text)


async def test_no_guidance_panel_in_autonomous_flight() -> None:
    app, n = app_with(full_state(20.0))
    async with app.run_test(size=(100, 32)) as pilot:
        await wait_for(lambda: app.items_seen >= n, what=f"{n} items")
        app.render_all()
        await pilot.pause()
        assert "pilot guidance" not in screen_text(app)
        assert not app.query_one("#guidance").display
