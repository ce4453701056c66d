"""A real supervisor process on the simulators, driven from the dashboard (Textual Pilot) over
the real WebSocket link: confirm the prompt, pause, resume, abort (asked twice)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from supervisor_helpers import ROOT, audit_log

from tiltx_mission.dashboard import ConfirmAbort, DashboardApp
from tiltx_mission.flightlog import read_typed
from tiltx_mission.link import LinkClient
from tiltx_mission.messages import CommandKind, RunState

WALL = ROOT / "missions" / "wall_inspection.yaml"


async def _until(cond: Callable[[], bool], what: str, timeout: float = 120.0, app: DashboardApp | None = None) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}" + (f": {_seen(app)}" if app is not None else ""))
        await asyncio.sleep(0.05)


def _seen(app: DashboardApp) -> str:
    """What the dashboard had when a wait timed out (for the failure's message)."""
    m = app.model
    mission = m.mission
    return (
        f"items seen {app.items_seen}, connected {m.connected}, last received {m.last_rx_at}, "
        f"state {mission.state if mission else None}, step {_current_kind(m)}, screen {type(app.screen).__name__}, "
        f"consumer done {app.consumer_done.is_set()}, workers {[(w.name, w.state.name) for w in app.workers]}"
    )


async def test_dashboard_drives_a_real_supervisor(tmp_path: Path) -> None:

    port = _free_tcp_port()
    log = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tiltx_mission", "run", str(WALL), "--log", str(log), "--link-port", str(port),
         "--time-scale", "4", "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip
    try:
        client = LinkClient(f"ws://127.0.0.1:{port}", backoff_initial_s=0.1, backoff_max_s=0.5)
        app = DashboardApp(client, url=f"ws://127.0.0.1:{port}", operator="e2e", tick_s=0.2)
        async with app.run_test(size=(100, 30)) as pilot:
            model = app.model

            def state() -> RunState | None:
                return model.mission.state if model.mission is not None else None

            await _until(
                lambda: model.connected and state() == RunState.waiting_confirm, "the confirmation prompt", app=app
            )
            assert model.mission is not None and model.mission.prompt and "conduit" in model.mission.prompt
            await pilot.press("c")
            await _until(
                lambda: state() == RunState.running and _current_kind(model) in ("tilt", "extend"), "the tilt", app=app
            )
            await pilot.press("p")
            await _until(lambda: state() == RunState.paused, "paused", app=app)
            await pilot.press("r")
            await _until(lambda: state() == RunState.running, "resumed", app=app)
            await pilot.press("a")
            await _until(lambda: isinstance(app.screen, ConfirmAbort), "the abort question", app=app)
            await pilot.press("y")
            await _until(lambda: proc.poll() is not None, "the supervisor to end", timeout=180)
        await client.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 3, out + err  # aborted by the operator
    cmds = [r.msg for r in read_typed(log) if r.topic == "/operator/commands"]
    kinds = [c.command for c in cmds]
    assert kinds == [CommandKind.confirm, CommandKind.pause, CommandKind.resume, CommandKind.abort]
    assert all("e2e" in c.operator for c in cmds)
    decisions = [r.msg for r in read_typed(log) if r.topic == "/safety/decisions"]
    assert decisions[0].rule == "operator_abort"
    audit_log(log)


def _current_kind(model) -> str | None:  # type: ignore[no-untyped-def]
    m = model.mission
    if m is None or m.current is None:
        return None
    return str(m.steps[m.current].kind)


def _free_tcp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
