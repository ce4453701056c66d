"""The hardware-in-the-loop bring-up suite (``-m hil``; hil/README.md).

``servo_port``: the real U2D2 when ``TILTX_SERVO_PORT`` is set (e.g. /dev/ttyUSB0, servos powered,
arm clear: the jog and bench tests move it a little), otherwise an XL330 emulator started for the
module with ``tiltx-mission servo emulate --link PATH`` (a separate process on a pty, as a user
would start it) and stopped afterwards. The same checks run on both.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
HIL = ROOT / "hil"


def tiltx_mission_exe() -> str:
    """The CLI next to this Python (the venv's), else the one on PATH."""
    exe = Path(sys.executable).with_name("tiltx-mission")
    return str(exe) if exe.exists() else (shutil.which("tiltx-mission") or "tiltx-mission")


def cli(*args: str, timeout: float = 120.0, input_text: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tiltx_mission", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        input=input_text,
        stdin=None if input_text is not None else subprocess.DEVNULL,
        cwd=ROOT,
    )


@pytest.fixture(scope="module")
def servo_port(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    real = os.environ.get("TILTX_SERVO_PORT", "").strip()
    if real:
        if not Path(real).exists():
            pytest.fail(f"TILTX_SERVO_PORT={real}: no such port (is the U2D2 plugged in?)", pytrace=False)
        yield real
        return
    link = tmp_path_factory.mktemp("dxl") / "ttyDXL"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tiltx_mission", "servo", "emulate", "--link", str(link)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().strip()  # the emulator prints its port path first
        assert first, f"the emulator did not start: {proc.stderr.read() if proc.stderr else ''}"
        assert link.exists(), f"no {link} after the emulator printed {first!r}"
        yield str(link)
    finally:
        if proc.poll() is None:
            assert proc.stdin is not None
            try:
                proc.stdin.write("quit\n")
                proc.stdin.flush()
                proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait(5)


@pytest.fixture(scope="module")
def on_hardware() -> bool:
    return bool(os.environ.get("TILTX_SERVO_PORT", "").strip())
