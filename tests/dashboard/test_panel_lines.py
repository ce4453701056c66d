"""The panels are drawn line by line (``Panel.render_line``) and a redraw repaints only the lines
that changed: each line must be drawn exactly as a ``Static`` draws the whole content, and after
any sequence of redraws the screen must be the one a fresh dashboard draws from the same state."""

from __future__ import annotations

import math
from typing import Any

from dash_helpers import MutableClock, ScriptedSource, arm_state, full_state, mission_state, screen_text, vehicle_state
from rich.text import Text
from textual.strip import Strip
from textual.visual import Visual, visualize

from tiltx_mission.dashboard import DashboardApp
from tiltx_mission.dashboard.widgets import Panel
from tiltx_mission.link.source import LinkStatus
from tiltx_mission.messages import ArmConfig, MoveStatus, RunState, StateMsg

PANELS = ("vehicle", "arm", "mission", "drawing", "servos")


def moving_states(n: int) -> list[StateMsg]:
    """A mission with the arm tilting and extending, the vehicle drifting, the steps advancing."""
    out = []
    for i in range(n):
        t = 10.0 + 0.5 * i
        cfg = ArmConfig(
            tilt_rad=math.radians(10 + 7 * i), extension_m=0.004 * i, kappa_per_m=0.3 * (i % 5), phi_rad=0.4 * i
        )
        cmd = ArmConfig(tilt_rad=cfg.tilt_rad + 0.05, extension_m=cfg.extension_m, kappa_per_m=0.0, phi_rad=0.0)
        arm = arm_state(
            t,
            measured=cfg,
            commanded=cmd if i % 3 else cfg,
            status=MoveStatus.moving if i % 4 else MoveStatus.holding,
            move_progress=(i % 10) / 10,
            tip_position_u_m=None if i % 7 == 0 else (0.3 + 0.01 * i, 0.001 * i, -0.1),
            tracking_error_rad=math.radians(0.1 * i),
        )
        veh = vehicle_state(
            t, position_ned_m=(4.9 + 0.013 * i, 0.02 * math.sin(i), -2.0), heartbeat_age_s=0.1 * (i % 3)
        )
        state = RunState.running if i % 6 else RunState.waiting_confirm
        mis = mission_state(t, state=state, current=min(6, i // 3), elapsed_s=80.0 + 0.5 * i)
        out.append(StateMsg(vehicle=veh, manipulator=arm, mission=mis))
    return out


def static_strips(panel: Panel, content: Any) -> list[Strip]:
    """What a ``Static`` with this content draws in the panel's content area."""
    width, height = panel.size
    style = panel.visual_style
    strips = Visual.to_strips(panel, visualize(panel, content), width, height, style)
    return [strips[y] if y < len(strips) else Strip.blank(width, style.rich_style) for y in range(height)]


def segments(strip: Strip) -> list[tuple[str, object]]:
    """A strip's cells with their styles (segment boundaries aside)."""
    return [(ch, seg.style) for seg in strip for ch in seg.text]


async def test_each_line_is_drawn_as_a_static_draws_it() -> None:
    clock = MutableClock()
    app = DashboardApp(ScriptedSource([]), clock=clock, tick_s=0)
    async with app.run_test(size=(100, 30)) as pilot:
        app.model.apply(LinkStatus(connected=True, reason="", role="operator"))
        compared = 0
        for k, msg in enumerate(moving_states(24)):
            clock.t += 0.5 if k != 12 else 5.0  # one stale spell: greyed panels
            app.model.apply(msg)
            app.render_all()
            await pilot.pause()
            for name in PANELS:
                panel = app.query_one(f"#{name}", Panel)
                want = static_strips(panel, panel.content)
                got = [panel.render_line(y) for y in range(panel.size.height)]
                assert [segments(s) for s in got] == [segments(s) for s in want], (name, k)
                compared += 1
        assert compared == 24 * len(PANELS)
        assert any(app.query_one(f"#{n}", Panel).updates > 12 for n in PANELS)


async def test_after_any_redraws_the_screen_is_a_fresh_dashboards() -> None:
    states = moving_states(30)
    clock = MutableClock()
    app = DashboardApp(ScriptedSource([]), clock=clock, tick_s=0)
    async with app.run_test(size=(100, 30)) as pilot:
        app.model.apply(LinkStatus(connected=True, reason="", role="operator"))
        partial = 0
        for msg in states:
            clock.t += 0.5
            app.model.apply(msg)
            before = {n: app.query_one(f"#{n}", Panel).lines_drawn for n in PANELS}
            app.render_all()
            await pilot.pause()
            partial += sum(
                0 < app.query_one(f"#{n}", Panel).lines_drawn - before[n] < app.query_one(f"#{n}", Panel).size.height
                for n in PANELS
            )
        shown = screen_text(app)
    assert partial > 0  # some redraws repainted part of a panel (what this test is about)

    fresh = DashboardApp(ScriptedSource([]), clock=MutableClock(clock.t), tick_s=0)
    async with fresh.run_test(size=(100, 30)) as pilot:
        fresh.model.apply(LinkStatus(connected=True, reason="", role="operator"))
        fresh.model.apply(states[-1])
        fresh.render_all()
        await pilot.pause()
        want = screen_text(fresh)
    body = slice(1, 17)  # the panels' rows (the log below differs: link lines, no events)
    assert shown.splitlines()[body] == want.splitlines()[body]


async def test_an_unchanged_line_is_not_drawn_again() -> None:
    clock = MutableClock()
    app = DashboardApp(ScriptedSource([]), clock=clock, tick_s=0)
    async with app.run_test(size=(100, 30)) as pilot:
        app.model.apply(LinkStatus(connected=True, reason="", role="operator"))
        app.model.apply(full_state(10.0))
        app.render_all()
        await pilot.pause()
        panel = app.query_one("#vehicle", Panel)
        drawn = panel.lines_drawn
        first = panel.content
        assert isinstance(first, Text)
        # the vehicle moves: only the position line (and the ages) change
        app.model.apply(StateMsg(vehicle=vehicle_state(10.5, position_ned_m=(6.0, 0.0, -2.0))))
        clock.t += 0.01
        app.render_all()
        await pilot.pause()
        changed = [a != b for a, b in zip(first.split("\n"), panel.content.split("\n"), strict=False)]
        assert 0 < sum(changed) < panel.size.height
        assert panel.lines_drawn - drawn == sum(changed[: panel.size.height])
        assert "NED +6.0 +0.0 -2.0 m" in screen_text(app)
