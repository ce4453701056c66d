"""`run --tui` end to end in a pseudo-terminal: the real supervisor on the simulators with its
dashboard (a `monitor` child process on the run's link); when the run ends the dashboard shows
the end screen with the outcome and the log, `q` quits it, and the command exits with the
run's code."""

from __future__ import annotations

import contextlib
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tiltx_mission.flightlog.summary import summarize

# serial: a whole run at --time-scale 10 under a terminal: it runs alone (tests/run_suite.sh).
pytestmark = pytest.mark.serial

ROOT = Path(__file__).resolve().parents[2]
SHORT = ROOT / "tests" / "supervisor" / "missions" / "short_flight.yaml"
ANSI = re.compile(rb"\x1b\[[0-9;?]*[ -/]*[@-~]|\x1b[()][A-Z0-9]|\x1b[=>]")


def read_until(fd: int, proc: subprocess.Popen[bytes], needles: tuple[bytes, ...], limit_s: float) -> bytes:
    """The terminal's output (escape sequences removed) until every one of ``needles`` shows (a
    screen is drawn in several writes: one needle may come a chunk before the next); a guard
    against a hang, not a measurement: the limit is generous."""
    seen = b""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                break
            seen += chunk
            text = ANSI.sub(b"", seen).replace(b"\r", b"")
            if all(n in text for n in needles):
                return ANSI.sub(b"", seen)
        elif proc.poll() is not None:
            break
    raise AssertionError(f"{needles!r} not shown; the screen's end: {ANSI.sub(b'', seen)[-2000:]!r}")


def drain_until_exit(fd: int, proc: subprocess.Popen[bytes], limit_s: float) -> int:
    """Keep reading the terminal (a full pty would block the dashboard's writes) until the
    command exits; its exit code."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        code = proc.poll()
        if code is not None:
            return code
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                os.read(fd, 65536)
            except OSError:  # the other end closed
                return proc.wait(timeout=limit_s)
    raise AssertionError("the command did not exit after q")


@pytest.mark.slow
def test_run_tui_shows_the_end_and_q_quits(tmp_path: Path) -> None:
    """At --time-scale 10 (issue #17: a dry run with the dashboard watching completes as it does
    without it: every step done, exit 0)."""
    log = tmp_path / "run.mcap"
    master, slave = pty.openpty()
    os.set_inheritable(slave, True)
    env = dict(os.environ, TERM="xterm-256color", COLUMNS="100", LINES="30")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tiltx_mission", "run", str(SHORT), "--tui", "--auto-confirm", "--time-scale", "10",
         "--log", str(log), "--link-port", "0"],
        stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True, start_new_session=True,
    )  # fmt: skip
    os.close(slave)
    try:
        import fcntl
        import struct
        import termios

        fcntl.ioctl(master, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
        # the end box and its outcome line: read on until the outcome is drawn too (a run read
        # the box's title, then the end of the output was half a redraw without the outcome)
        screen = read_until(master, proc, (b"MISSION ENDED", b"(exit "), 240)
        assert b"COMPLETED (exit 0)" in screen.replace(b"\r", b"")
        assert b"LINK LOST" not in screen
        os.write(master, b"q")
        code = drain_until_exit(master, proc, 60)
    finally:
        # the whole session the run leads: its dashboard child too (a failed run of this test left
        # the dashboard behind, spinning at 84 % of a core on its closed terminal for half an hour)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        os.close(master)
    assert code == 0
    s = summarize(log)
    assert s["complete"] and s["ended"] == "completed" and s["exit_code"] == 0
    assert s["counts"].get("/foxglove/frames", 0) > 0
    from tiltx_mission.flightlog import read_log
    from tiltx_mission.mission.plan import load_mission

    done = [
        r.data["data"]["step"] for r in read_log(log) if r.topic == "/mission/events" and r.data["kind"] == "step_done"
    ]
    assert done == list(range(len(load_mission(SHORT).steps)))  # every step of the plan, in order
