"""`monitor` ends when nobody can see it (issue #26): its terminal hangs up (SIGHUP), its terminal
goes (the pty's other end closed: EIO), or the process that started it dies (``run --tui``'s
supervisor killed). Before, such a dashboard went on reconnecting to a link for nobody.

Each case starts a real ``monitor`` in a pseudo-terminal, pointed at a port where nothing
listens (it shows NO LINK and keeps reconnecting, as after a supervisor's crash)."""

from __future__ import annotations

import contextlib
import os
import pty
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

LIMIT_S = 30.0  # a guard against a hang, not a measurement


def _dead_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"ws://127.0.0.1:{s.getsockname()[1]}"


def _start(cmd: list[str]) -> tuple[subprocess.Popen[bytes], int]:
    master, slave = pty.openpty()
    env = dict(os.environ, TERM="xterm-256color", COLUMNS="80", LINES="24")
    proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True)
    os.close(slave)
    return proc, master


def _read_until(master: int, needle: bytes) -> None:
    seen = b""
    end = time.monotonic() + LIMIT_S
    while time.monotonic() < end:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                seen += os.read(master, 65536)
            except OSError:
                break
            if needle in seen:
                return
    raise AssertionError(f"{needle!r} not shown: {seen[-500:]!r}")


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:  # a zombie (not reaped yet: its parent is gone too) has ended
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] == "Z"
    except OSError:
        return True


def _wait_gone(pid: int, drain: int | None = None) -> None:
    end = time.monotonic() + LIMIT_S
    while time.monotonic() < end:
        if _gone(pid):
            return
        if drain is not None:
            with contextlib.suppress(OSError):
                if select.select([drain], [], [], 0.1)[0]:
                    os.read(drain, 65536)
        else:
            time.sleep(0.1)
    raise AssertionError(f"monitor {pid} still running {LIMIT_S:.0f} s later")


MONITOR = [sys.executable, "-m", "tiltx_mission", "monitor"]


def test_monitor_ends_on_sighup() -> None:
    proc, master = _start([*MONITOR, _dead_url()])
    try:
        _read_until(master, b"NO LINK")
        proc.send_signal(signal.SIGHUP)
        _wait_gone(proc.pid, drain=master)
        assert proc.wait(timeout=5) != 0
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        os.close(master)


def test_monitor_ends_when_its_terminal_goes() -> None:
    """The pty's master closed without a hangup signal reaching the dashboard (it is no session
    leader's controlling terminal here): writes and reads of the terminal answer EIO."""
    proc, master = _start([*MONITOR, _dead_url()])
    try:
        _read_until(master, b"NO LINK")
        os.close(master)
        master = -1
        _wait_gone(proc.pid)
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        if master >= 0:
            os.close(master)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the monitor")
def test_monitor_ends_when_its_parent_dies() -> None:
    """As under ``run --tui``: the parent (here a shell standing in for the supervisor) is killed
    with SIGKILL; the dashboard, re-parented, ends."""
    cmd = " ".join(f"'{c}'" for c in [*MONITOR, _dead_url()])
    proc, master = _start(["/bin/sh", "-c", f"{cmd} & echo child=$!; wait"])
    try:
        _read_until(master, b"NO LINK")
        kids = [int(x) for x in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()]
        assert len(kids) == 1, kids
        proc.kill()
        proc.wait(timeout=5)
        _wait_gone(kids[0], drain=master)
    finally:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        os.close(master)
