from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from supervisor_helpers import SHORT, RunResult, run_mission


@pytest.fixture
def run(tmp_path: Path) -> Callable[..., RunResult]:
    def _run(mission: Path = SHORT, *extra: str, timeout: float = 240.0) -> RunResult:
        return run_mission(tmp_path, mission, *extra, timeout=timeout)

    return _run
