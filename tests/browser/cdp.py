"""Headless Chromium driven over the DevTools protocol (CDP, a WebSocket): enough to open a
page, read the terminal of textual-serve's page, type into it and take a screenshot.

The browser is Debian's ``chromium`` (``/usr/bin/chromium``, or ``$TILTX_CHROMIUM``), started
with a new empty profile and no network of its own (no background networking, updates, sync or
QUIC). Reading the screen: the page draws the terminal on canvases (xterm.js), so the text is
not in the DOM; :meth:`Page.hook_terminal` pauses the page once in the terminal socket's message
listener (a breakpoint at the listener's own location, which CDP reports; the dashboard redraws
twice a second, so a message comes) and keeps a reference to
the xterm ``Terminal`` there, whose public buffer API then gives the rows as the user sees them.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from websockets.asyncio.client import ClientConnection, connect

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def chromium_path() -> str | None:
    exe = os.environ.get("TILTX_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    return exe if Path(exe).exists() else None


class Browser:
    """``async with Browser() as b: page = await b.open(url)``."""

    def __init__(self, exe: str, window: tuple[int, int] = (1400, 900)) -> None:
        self.exe = exe
        self.window = window
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._events: dict[str, asyncio.Queue[dict[str, Any]]] = {}
        self._ws: ClientConnection | None = None
        self._reader: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Browser:
        self.profile = tempfile.mkdtemp(prefix="tiltx-chromium-")
        w, h = self.window
        self.proc = subprocess.Popen(
            [
                self.exe,
                *FLAGS,
                f"--user-data-dir={self.profile}",
                "--remote-debugging-port=0",
                f"--window-size={w},{h}",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        port_file = Path(self.profile) / "DevToolsActivePort"
        async with asyncio.timeout(30):
            while not (port_file.exists() and len(port_file.read_text().splitlines()) >= 2):
                if self.proc.poll() is not None:
                    raise RuntimeError(f"chromium exited with {self.proc.returncode} before it listened")
                await asyncio.sleep(0.05)
        port, path = port_file.read_text().splitlines()[:2]
        self._ws = await connect(f"ws://127.0.0.1:{port}{path}", max_size=2**27)
        self._reader = asyncio.create_task(self._read())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._reader is not None:
            self._reader.cancel()
        if self._ws is not None:
            with contextlib.suppress(Exception):
                await self._ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)

    async def _read(self) -> None:
        assert self._ws is not None
        async for raw in self._ws:
            msg = json.loads(raw)
            fut = self._pending.pop(msg["id"], None) if "id" in msg else None
            if fut is not None:
                if not fut.done():
                    fut.set_result(msg)
            elif "method" in msg:
                self._queue(msg.get("sessionId", "")).put_nowait(msg)

    def _queue(self, session: str) -> asyncio.Queue[dict[str, Any]]:
        return self._events.setdefault(session, asyncio.Queue())

    async def send(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        assert self._ws is not None
        i = next(self._ids)
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[i] = fut
        msg: dict[str, Any] = {"id": i, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        await self._ws.send(json.dumps(msg))
        reply = await asyncio.wait_for(fut, 30)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply["result"]

    async def open(self, url: str) -> Page:
        target = await self.send("Target.createTarget", url="about:blank")
        session = (await self.send("Target.attachToTarget", targetId=target["targetId"], flatten=True))["sessionId"]
        page = Page(self, session)
        await page.call("Page.enable")
        await page.call("Runtime.enable")
        await page.call("Page.navigate", url=url)
        await page.wait_event("Page.loadEventFired", timeout_s=30)
        return page


class Page:
    def __init__(self, browser: Browser, session: str) -> None:
        self.browser = browser
        self.session = session

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        return await self.browser.send(method, self.session, **params)

    async def wait_event(self, method: str, timeout_s: float = 30.0) -> dict[str, Any]:
        q = self.browser._queue(self.session)
        async with asyncio.timeout(timeout_s):
            while True:
                ev = await q.get()
                if ev["method"] == method:
                    return ev

    async def evaluate(self, expression: str) -> Any:
        r = await self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression[:60]}: {r['exceptionDetails']}")
        return r["result"].get("value")

    async def hook_terminal(self, timeout_s: float = 30.0) -> None:
        """Keep the page's xterm Terminal as ``window.__tiltxTerminal`` (see the module docstring)."""
        async with asyncio.timeout(timeout_s):
            while not await self.evaluate("document.body.classList.contains('-first-byte')"):
                await asyncio.sleep(0.1)
        proto = (await self.call("Runtime.evaluate", expression="WebSocket.prototype"))["result"]["objectId"]
        found = (await self.call("Runtime.queryObjects", prototypeObjectId=proto))["objects"]["objectId"]
        sock = await self.call(
            "Runtime.callFunctionOn", objectId=found, functionDeclaration="function(){return this[0]}"
        )
        listeners = (await self.call("DOMDebugger.getEventListeners", objectId=sock["result"]["objectId"]))["listeners"]
        where = next(x for x in listeners if x["type"] == "message")
        await self.call("Debugger.enable")
        bp = await self.call(
            "Debugger.setBreakpoint",
            location={
                "scriptId": where["scriptId"],
                "lineNumber": where["lineNumber"],
                "columnNumber": where["columnNumber"],
            },
        )
        paused = await self.wait_event("Debugger.paused", timeout_s)
        frame = paused["params"]["callFrames"][0]["callFrameId"]
        await self.call(
            "Debugger.evaluateOnCallFrame", callFrameId=frame, expression="window.__tiltxTerminal = this.terminal"
        )
        await self.call("Debugger.removeBreakpoint", breakpointId=bp["breakpointId"])
        await self.call("Debugger.resume")
        await self.call("Debugger.disable")

    async def screen(self) -> str:
        """The terminal's rows as shown (xterm's buffer API)."""
        return str(
            await self.evaluate(
                "(() => { const t = window.__tiltxTerminal, b = t.buffer.active, out = [];"
                " for (let i = 0; i < t.rows; i++) { const l = b.getLine(b.viewportY + i);"
                " out.push(l ? l.translateToString(true) : ''); } return out.join('\\n'); })()"
            )
        )

    async def wait_screen(self, *needles: str, timeout_s: float = 30.0) -> str:
        text = ""
        try:
            async with asyncio.timeout(timeout_s):
                while not all(n in text for n in needles):
                    text = await self.screen()
                    await asyncio.sleep(0.2)
        except TimeoutError:
            raise AssertionError(f"the page never showed {needles}; it shows:\n{text}") from None
        return text

    async def press(self, key: str) -> None:
        await self.evaluate("document.querySelector('.xterm-helper-textarea').focus()")
        code = f"Key{key.upper()}" if key.isalpha() else key
        for kind in ("keyDown", "keyUp"):
            params: dict[str, Any] = {"type": kind, "key": key, "code": code, "windowsVirtualKeyCode": ord(key.upper())}
            if kind == "keyDown":
                params["text"] = key
            await self.call("Input.dispatchKeyEvent", **params)

    async def screenshot(self, path: Path) -> bytes:
        data = base64.b64decode((await self.call("Page.captureScreenshot", format="png"))["data"])
        path.write_bytes(data)
        return data
