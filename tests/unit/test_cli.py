from __future__ import annotations

import subprocess
import sys

import pytest

from tiltx_mission.cli import build_parser, main

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def test_help_lists_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ei:
        main(["--help"])
    assert ei.value.code == 0
    out = capsys.readouterr().out
    assert "commands" in out


def test_every_command_has_help() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert sub.choices, "no commands registered"
    for name, p in sub.choices.items():  # type: ignore[union-attr]
        text = p.format_help()
        assert name in text
        assert p.description or p.format_usage(), name


def test_no_command_prints_help_and_fails(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2


def test_module_entry_point_runs() -> None:
    r = subprocess.run([sys.executable, "-m", "tiltx_mission", "--version"], capture_output=True, text=True)
    assert r.returncode == 0
    assert "tiltx-mission" in r.stdout
