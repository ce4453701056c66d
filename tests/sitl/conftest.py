"""Fixtures for the PX4 SITL tests (harness: :mod:`px4sitl`; docs/sitl.md).

* ``px4_build`` — the PX4 build from ``PX4_SITL_DIR``; the test is skipped, saying how to enable
  it, when the variable is unset, and fails when it is set to something unusable.
* ``px4`` — a started PX4 SITL (own instance, ports, working folder ``<test tmp>/px4``), always
  stopped afterwards. Not yet waited for: tests wait through the link they use.
* ``sitl_rig`` — PX4 plus a connected :class:`~tiltx_mission.vehicle.Vehicle` through a UDP
  relay and the :class:`px4faults.Px4Faults` injector, for the vehicle-interface tests.

When a SITL test fails, its report gets the working folder and the end of PX4's log.
"""

from __future__ import annotations

import sys
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from px4sitl import Px4Sitl, SitlRig, px4_rig, px4_sitl, require_build, tail

_STASH: dict[str, Px4Sitl] = {}


@pytest.fixture
def px4_build() -> Path:
    return require_build()


@pytest.fixture
def px4(px4_build: Path, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Px4Sitl]:
    with px4_sitl(px4_build, tmp_path / "px4") as sitl:
        _STASH[request.node.nodeid] = sitl
        try:
            yield sitl
        finally:
            _STASH.pop(request.node.nodeid, None)


@pytest.fixture
async def sitl_rig(px4_build: Path, tmp_path: Path, request: pytest.FixtureRequest) -> AsyncIterator[SitlRig]:
    async with px4_rig(px4_build, tmp_path / "px4") as (vehicle, faults, sitl):
        _STASH[request.node.nodeid] = sitl
        try:
            yield SitlRig("sitl", vehicle, faults, sitl.speed, sitl)
        finally:
            _STASH.pop(request.node.nodeid, None)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome: Any = yield
    report = outcome.get_result()
    sitl = _STASH.get(item.nodeid)
    if sitl is not None and report.failed:
        report.sections.append(
            (
                "PX4 SITL",
                f"instance {sitl.ports.instance}, working folder {sitl.workdir} (PX4 log, ULog, our MCAP)\n"
                f"end of {sitl.stdout_path}:\n{tail(sitl.stdout_path, 40)}",
            )
        )
