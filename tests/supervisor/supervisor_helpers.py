"""Supervisor tests run the real `tiltx-mission run` (subprocess) on the built-in simulators:
the real MAVSDK core over UDP to the simulated vehicle, the real dynamixel-sdk over a pty to the
servo emulator. Assertions read the MCAP flight log, and every log goes through `log audit`
(:func:`audit_log`)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tiltx_mission.flightlog import read_typed
from tiltx_mission.flightlog.audit import audit_file
from tiltx_mission.flightlog.audit_results import AuditReport

HERE = Path(__file__).parent
SHORT = HERE / "missions" / "short_flight.yaml"
ROOT = HERE.parents[1]
WALL = ROOT / "missions" / "wall_inspection.yaml"
# The time scale of the one wall_inspection run the flight-log tests share (the
# ``wall_inspection_run`` fixture of tests/conftest.py). test_run_e2e.py flies its own at 6, where
# the publisher's wall-clock cap sets the state period; at 6 the run is too short in wall time
# for the Foxglove test's 50 scenes.
WALL_RUN_SCALE = 4.0


@dataclass
class RunResult:
    code: int
    stdout: str
    stderr: str
    log: Path

    def records(self, topic: str | None = None) -> list[Any]:
        return [r for r in read_typed(self.log) if topic is None or r.topic == topic]

    def events(self) -> list[Any]:
        return [r.msg for r in self.records("/mission/events")]

    def kinds(self) -> list[str]:
        return [e.kind for e in self.events()]


def run_mission(
    tmp_path: Path, mission: Path, *extra: str, timeout: float = 240.0, auto_confirm: bool = True
) -> RunResult:
    log = tmp_path / "run.mcap"
    cmd = [
        sys.executable,
        "-m",
        "tiltx_mission",
        "run",
        str(mission),
        "--log",
        str(log),
        "--no-link",
        *(["--auto-confirm"] if auto_confirm else []),
        *extra,
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, stdin=subprocess.DEVNULL)
    if log.exists():
        audit_log(log)
    return RunResult(r.returncode, r.stdout, r.stderr, log)


def audit_log(log: Path, allow: frozenset[str] | set[str] = frozenset()) -> AuditReport:
    """`log audit` of a test's flight log: fails the test on any violation (but of the rules in
    ``allow``), printing them."""
    report = audit_file(log)
    bad = [v for v in report.violations if v.rule not in allow]
    if bad:
        text = report.format()
        print(text)
        raise AssertionError(f"log audit found violations:\n{text}")
    return report


# A run a test module's tests read: mission, extra arguments of `run`, auto-confirm.
RunSpec = tuple[Path, tuple[str, ...], bool]


class RunPool:
    """Mission runs of one test module started ahead, ``jobs`` at a time (the fault campaign's
    way, ``benchmarks/fault_campaign.py``, which runs 3): each test then waits for its own run and
    asserts on it. Every run is :func:`run_mission` (its log audited); an error of a run (the
    audit's, a timeout) is raised in the test that asks for that run, and only there.

    Under pytest-xdist (``-n``) nothing is started ahead: a worker does not know which of the
    module's tests it will be given, and its neighbour already runs beside it; a run starts when
    its test asks for it."""

    def __init__(self, tmp_path: Path, specs: Mapping[str, RunSpec], jobs: int = 2) -> None:
        self.tmp_path = tmp_path
        self.specs = specs
        self.ahead = not os.environ.get("PYTEST_XDIST_WORKER")
        self._pool = ThreadPoolExecutor(max_workers=jobs if self.ahead else 1, thread_name_prefix="mission-run")
        self._runs: dict[str, Future[RunResult]] = {}

    def submit(self, name: str, *, timeout: float = 240.0) -> None:
        """Start the run ``name`` of :attr:`specs` (once)."""
        if name in self._runs:
            return
        mission, extra, auto = self.specs[name]
        folder = self.tmp_path / re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        folder.mkdir()
        self._runs[name] = self._pool.submit(run_mission, folder, mission, *extra, timeout=timeout, auto_confirm=auto)

    def result(self, name: str) -> RunResult:
        self.submit(name)
        return self._runs[name].result()

    def close(self) -> None:
        """Runs not started yet are dropped; the ones under way are waited for (each has its
        timeout)."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def module_runs(
    request: pytest.FixtureRequest,
    tmp_path: Path,
    specs: Mapping[str, RunSpec],
    run_of: Callable[[pytest.Item], str | None],
    jobs: int = 2,
) -> Iterator[RunPool]:
    """For a module-scoped fixture: a :class:`RunPool` that starts the runs the module's
    *selected* tests read (``run_of`` names a test's run, or None) ahead, in the order of the
    tests; closed after the module."""
    pool = RunPool(tmp_path, specs, jobs=jobs)
    try:
        if pool.ahead:
            for item in request.session.items:
                name = run_of(item) if item.path == request.path else None
                if name is not None:
                    pool.submit(name)
        yield pool
    finally:
        pool.close()
