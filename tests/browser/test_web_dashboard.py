"""`monitor --web` in a real browser: headless Chromium (Debian's package; the test is skipped,
saying so, where it is missing) opens the web dashboard of a live simulator run that waits at its
confirm step. The observer's view (anyone's, without a token) shows the live mission in its
panels, and its confirm is refused; the operator's view (the link's operator token) confirms,
and both views follow the mission to its end. A screenshot of the observer's view during the arm
moves is kept (tmp, and docs/web_dashboard.png with TILTX_UPDATE_DOCS_SCREENSHOT=1)."""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "supervisor"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "sitl"))

from cdp import Browser, chromium_path
from supervisor_helpers import audit_log
from udp_relay import wait_until

from tiltx_mission.flightlog import read_typed
from tiltx_mission.link import write_token_file

ROOT = Path(__file__).resolve().parents[2]
WALL = ROOT / "missions" / "wall_inspection.yaml"
DOCS_SHOT = ROOT / "docs" / "web_dashboard.png"
CHROMIUM = chromium_path()

pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium: install Debian's package (apt-get install -y chromium; .ci/run does) or set TILTX_CHROMIUM",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start(cmd: list[str], ready: str, timeout_s: float = 60.0) -> tuple[subprocess.Popen[str], str]:
    """Start a command in its own session; return it and its first stdout line matching ``ready``."""
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        start_new_session=True,
    )
    assert proc.stdout is not None
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if re.search(ready, line):
            return proc, line
    raise AssertionError(f"{cmd[3:5]} never printed {ready!r}:\n{''.join(seen)}")


def stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def http_status(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str]]:
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *a: object, **k: object) -> None:
            return None

    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(urllib.request.Request(url, headers=headers or {}), timeout=10) as r:
            return r.status, dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers)


@pytest.mark.slow
@pytest.mark.serial  # a run at --time-scale 4, a browser and two dashboard processes: wall-clock waits of seconds
def test_the_web_dashboard_in_chromium_shows_the_live_mission_and_refuses_the_observers_confirm(tmp_path: Path) -> None:
    op, ob = tmp_path / "operator.token", tmp_path / "observer.token"
    op_token = write_token_file(op)
    write_token_file(ob)
    link_port, web_port = free_port(), free_port()
    log = tmp_path / "run.mcap"
    exe = [sys.executable, "-m", "tiltx_mission"]
    tokens = ["--token-file", str(op), "--observer-token-file", str(ob)]
    run, _ = start(
        [*exe, "run", str(WALL), "--time-scale", "4", "--log", str(log), "--link-port", str(link_port), *tokens],
        r"dashboard link: ws://",
    )
    web = None
    try:
        web, _ = start(
            [*exe, "monitor", f"ws://127.0.0.1:{link_port}", "--web", f"127.0.0.1:{web_port}", *tokens],
            r"web dashboard: http://",
        )
        base = f"http://127.0.0.1:{web_port}"

        def listening() -> bool:
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", web_port)) == 0

        # the line is printed as the server starts, a moment before it listens
        wait_until(listening, 30.0, f"the web dashboard to listen on port {web_port}")
        # the web server's own rules, over plain HTTP
        assert http_status(f"{base}/?token=wrong")[0] == 401
        status, headers = http_status(f"{base}/?token={op_token}")
        assert status == 303 and headers["Location"] == "/" and "HttpOnly" in headers["Set-Cookie"]
        assert op_token not in headers["Set-Cookie"]  # the secret is swapped for a session
        ws_headers = {"Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13"}
        ws_headers["Sec-WebSocket-Key"] = "dGhlIHNhbXBsZSBub25jZQ=="
        assert http_status(f"{base}/ws", {**ws_headers, "Origin": "http://evil.example"})[0] == 403
        shot = asyncio.run(browse(base, op_token, tmp_path))
        assert run.wait(timeout=240) == 0  # completed: the operator's confirm from the browser went through
    finally:
        if web is not None:
            stop(web)
        stop(run)
    assert shot[:8] == b"\x89PNG\r\n\x1a\n" and len(shot) > 20_000
    if os.environ.get("TILTX_UPDATE_DOCS_SCREENSHOT") == "1":
        shutil.copy(tmp_path / "observer.png", DOCS_SHOT)
    # the flight log: one confirm, the operator's from the web; nothing from the observer's view
    commands = [r.msg for r in read_typed(log, ["/operator/commands"])]
    assert [(c.command.value, c.operator.split("@")[0]) for c in commands] == [("confirm", "web-operator")]
    audit_log(log)


async def browse(base: str, op_token: str, tmp_path: Path) -> bytes:
    assert CHROMIUM is not None
    async with Browser(CHROMIUM) as browser:
        observer = await browser.open(f"{base}/")
        await observer.hook_terminal()
        assert "observer view (read-only)" in await observer.evaluate("document.getElementById('banner').innerText")
        text = await observer.wait_screen("WAITING CONFIRM", "Deploy the arm?", timeout_s=60)
        for panel in ("vehicle", "manipulator", "mission", "servos", "events", "arm (side"):
            assert panel in text, text
        assert "ARMED" in text and "in air" in text and "NED" in text, text  # the vehicle panel: the live vehicle
        assert "tendon1" in text and "telescope" in text, text  # the servo panel
        # the observer presses c: refused in the view, the mission still waits
        await observer.press("c")
        text = await observer.wait_screen("confirm refused: this is an observer view", timeout_s=15)
        await asyncio.sleep(1.5)  # wall clock on purpose: nothing confirms the step meanwhile
        assert "WAITING CONFIRM" in await observer.screen()
        # the operator (the link's operator token) confirms from a second tab
        operator = await browser.open(f"{base}/?token={op_token}")
        await operator.hook_terminal()
        assert "OPERATOR" in await operator.evaluate("document.getElementById('banner').innerText")
        await operator.wait_screen("WAITING CONFIRM", timeout_s=60)
        await operator.press("c")
        await operator.wait_screen("✓ 7 confirm", timeout_s=15)  # the step is done: the confirm was taken
        # the observer's view follows the live mission: the arm tilts
        text = await observer.wait_screen("▶", "tilt", timeout_s=30)
        assert "WAITING CONFIRM" not in text.splitlines()[0]
        # the screenshot with the arm out at the conduit (docs/web_dashboard.png)
        await observer.wait_screen("✓ 10 insert the tip", timeout_s=60)
        shot = await observer.screenshot(tmp_path / "observer.png")
        await observer.wait_screen("MISSION ENDED", "COMPLETED", timeout_s=180)
        return shot
