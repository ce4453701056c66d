"""The supervisor's shape (issue #16): the executor and the fault injector know the run only
through their Protocols, so nothing imports the supervisor module but the commands that start a
run (no import cycle supervisor ↔ executor ↔ faults)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

PKG = Path(__file__).resolve().parents[2] / "tiltx_mission"


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_executor_faults_and_failsafe_do_not_import_the_supervisor() -> None:
    for name in ("executor", "faults", "failsafe", "safety", "watchdog"):
        mods = _imports(PKG / "supervisor" / f"{name}.py")
        assert "tiltx_mission.supervisor.supervisor" not in mods, name


def test_safety_rules_import_nothing_that_does_io() -> None:
    mods = _imports(PKG / "supervisor" / "safety.py")
    assert {m for m in mods if m.startswith("tiltx_mission")} <= {"tiltx_mission.messages"}
