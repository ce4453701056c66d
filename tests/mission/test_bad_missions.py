"""Broken mission files: each gets one clear error naming file, line and column — never a traceback."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tiltx_mission.errors import ConfigError
from tiltx_mission.mission.plan import load_mission

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

BAD = sorted((Path(__file__).parent / "bad").glob("*.yaml"))


def _expectation(path: Path) -> tuple[str, int]:
    lines = path.read_text().splitlines()
    expect = lines[0].removeprefix("# expect:").strip()
    line = next(i + 1 for i, ln in enumerate(lines) if "# <-- error" in ln)
    return expect, line


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_bad_mission_is_reported_at_its_line(path: Path) -> None:
    expect, line = _expectation(path)
    with pytest.raises(ConfigError) as ei:
        load_mission(path)
    problems = ei.value.problems
    hit = [p for p in problems if expect in p]
    assert hit, f"expected {expect!r} in {problems}"
    m = re.match(rf"^{re.escape(str(path))}:(\d+):(\d+): ", hit[0])
    assert m, hit[0]
    assert int(m.group(1)) == line, hit[0]


def test_corpus_is_not_empty() -> None:
    assert len(BAD) >= 20


@pytest.mark.parametrize("path", BAD[:6], ids=[p.stem for p in BAD[:6]])
def test_validate_cli_prints_problems_without_traceback(path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "validate", str(path)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    assert "INVALID" in r.stderr
    expect, _ = _expectation(path)
    assert expect in r.stderr


def test_run_refuses_a_bad_mission_before_anything_starts(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "run", str(BAD[0]), "--logs-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert not list(tmp_path.iterdir()), "a log was written for a mission that never started"
