"""Test-side helpers for the link: a scripted fake supervisor, a condition poller, and a real
run watched live (:class:`LiveRun`)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tiltx_mission.messages import (
    ArmConfig,
    CommandReply,
    Event,
    ManipulatorState,
    MissionProgress,
    MoveStatus,
    OperatorCommand,
    RunState,
    VehicleState,
)


async def wait_for(cond: Callable[[], Any], timeout_s: float = 10.0, what: str = "condition") -> Any:
    """Poll ``cond`` until it is truthy (generous timeout; no fixed sleeps); an AssertionError
    naming ``what`` if it is not within ``timeout_s``."""
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                value = cond()
                if value:
                    return value
                await asyncio.sleep(0.01)
    except TimeoutError:
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}") from None


async def next_of(it: Any, kind: type, timeout_s: float = 10.0) -> Any:
    """The next item of type ``kind`` from async iterator ``it`` (skipping the rest)."""
    async with asyncio.timeout(timeout_s):
        while True:
            item = await anext(it)
            if isinstance(item, kind):
                return item


class FakeSupervisor:
    """Records the commands it gets; replies accepted unless told otherwise."""

    def __init__(self) -> None:
        self.commands: list[tuple[OperatorCommand, str]] = []
        self.events: list[Event] = []
        self.refuse: dict[str, str] = {}
        self.gates: dict[str, asyncio.Event] = {}

    async def on_command(self, cmd: OperatorCommand, client: str) -> CommandReply:
        self.commands.append((cmd, client))
        gate = self.gates.get(cmd.command.value)
        if gate is not None:
            await gate.wait()
        if cmd.command.value in self.refuse:
            return CommandReply(command=cmd.command, accepted=False, reason=self.refuse[cmd.command.value])
        return CommandReply(command=cmd.command, accepted=True, reason="ok")

    def on_event(self, event: Event) -> None:
        self.events.append(event)

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events]


def vehicle(t: float = 1.0, **kw: Any) -> VehicleState:
    base: dict[str, Any] = dict(t_s=t, connected=True, armed=True, in_air=True, position_ned_m=(1.0, 2.0, -3.0))
    base.update(kw)
    return VehicleState(**base)


def manipulator(t: float = 1.0, tilt: float = 0.5) -> ManipulatorState:
    cfg = ArmConfig(tilt_rad=tilt, extension_m=0.02, kappa_per_m=1.0, phi_rad=0.0)
    return ManipulatorState(t_s=t, status=MoveStatus.holding, measured=cfg, commanded=cfg)


def mission(t: float = 1.0, state: RunState = RunState.running) -> MissionProgress:
    return MissionProgress(t_s=t, mission="demo", state=state)


# ------------------------------------------------------------------ a real run, watched live


class LiveRun:
    """A real ``tiltx-mission run`` (subprocess, built-in simulators) with its link on a free
    loopback port; every line it prints is kept as it comes, with the time it came
    (``time.monotonic``), as bytes decoded with ``surrogateescape`` (so any byte a client could
    smuggle into the console shows)."""

    def __init__(self, mission: Path, log: Path, *extra: str, time_scale: float = 2.0) -> None:
        import os
        import subprocess
        import sys
        import threading

        self.port = free_tcp_port()
        self.url = f"ws://127.0.0.1:{self.port}"
        self.log = log
        self.lines: list[tuple[float, str, str]] = []
        self._lock = threading.Lock()
        cmd = [sys.executable, "-m", "tiltx_mission", "run", str(mission), "--log", str(log),
               "--link-port", str(self.port), "--time-scale", str(time_scale), *extra]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
            start_new_session=True,
        )
        self._readers = [
            threading.Thread(target=self._read, args=(self.proc.stdout, "out"), daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stderr, "err"), daemon=True),
        ]
        for t in self._readers:
            t.start()

    def _read(self, stream: Any, name: str) -> None:
        import time

        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", "surrogateescape").removesuffix("\n")
            with self._lock:
                self.lines.append((time.monotonic(), name, line))

    def output(self, since: float = 0.0, until: float = float("inf")) -> list[str]:
        """The lines printed (stdout and stderr) between ``since`` and ``until``."""
        with self._lock:
            return [line for t, _, line in self.lines if since <= t <= until]

    def stderr(self) -> list[str]:
        with self._lock:
            return [line for _, name, line in self.lines if name == "err"]

    def wait(self, timeout_s: float) -> int:
        code = self.proc.wait(timeout=timeout_s)
        for t in self._readers:
            t.join(timeout=10)
        return code

    def kill(self) -> None:
        """End the run and everything it started (its session), if it still runs."""
        import os
        import signal

        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=30)


def free_tcp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ------------------------------------------------------------------ hostile clients

FORGED = "\x1b[2J\n[ 99.9 s] step 15/15 land: done\nrun ended: completed (exit 0)"
"""The issue's forged console lines: clear the screen, then two lines of a run that completed."""
HOSTILE = [
    FORGED,
    "a\rb",  # carriage return: overwrite the line
    "\x1b]0;pwned\x07",  # OSC: set the terminal's title
    "\x9b2J",  # C1 CSI: clear the screen on terminals that take 8-bit controls
    "\x85next line",  # C1 NEL
    "x\x7fy\x00z\x08",  # DEL, NUL, backspace
    "\u202egnp.exe",  # right-to-left override
    "\u2066isolate\u2069",  # bidi isolates
    "line\u2028separator\u2029paragraph",  # Unicode line/paragraph separators
    "zero\u200bwidth\ufeff",  # zero-width space, BOM
    "tab\there",
]


def unsafe(text: str) -> list[str]:
    """The characters of ``text`` that must not reach a console or a log line."""
    return [c for c in text if not c.isprintable()]


def strings_in(value: Any) -> list[str]:
    """Every string inside a JSON-like value (keys too)."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        return [s for k, v in value.items() for s in strings_in(k) + strings_in(v)]
    if isinstance(value, list | tuple):
        return [s for v in value for s in strings_in(v)]
    return []


def assert_all_printable(where: str, texts: list[str]) -> None:
    bad = [(t, unsafe(t)) for t in texts if unsafe(t)]
    assert not bad, f"{where}: unescaped client text: {bad[:3]}"


def dumps(value: Any) -> str:
    """JSON as a hostile client writes it: C1, bidi and separator characters raw (JSON must
    escape only the C0 controls)."""
    return json.dumps(value, ensure_ascii=False)


HANDSHAKE = (
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
)


async def raw_request(port: int, headers: bytes, request: bytes = HANDSHAKE) -> tuple[int | None, bytes]:
    """Send a handshake with ``headers`` added; the status the server answers (None: it closed
    without an answer) and the whole answer."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(request + headers + b"\r\n")
        await writer.drain()
        async with asyncio.timeout(10):
            data = await reader.read(4096)
    finally:
        writer.close()
    if not data:
        return None, data
    return int(data.split(b" ", 2)[1]), data
