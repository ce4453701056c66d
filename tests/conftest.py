"""Shared fixtures. Integration tests use real components (MAVSDK core over UDP, dynamixel-sdk
over a pty) against the project's simulators; see tests/integration."""

from __future__ import annotations

import os
import socket
import sys
from pathlib import Path

import pytest
from hypothesis import settings

sys.path.insert(0, str(Path(__file__).resolve().parent / "supervisor"))
from supervisor_helpers import WALL, WALL_RUN_SCALE, RunResult, run_mission

# No plan cache unless a test asks for one (tests/mission/test_plan_cache.py): every run and
# validate of the suite, and of the commands it starts, compiles its plan, and nothing is written
# to the user's ~/.cache.
os.environ["TILTX_PLAN_CACHE"] = "off"

# No wall-clock deadline on hypothesis examples (its default is 200 ms): the unit tests assert no
# wall-clock times, and an example held up by a loaded machine (other work, or the idle-priority
# `compute` pass of tests/run_suite.sh) would fail the test as "flaky" for no fault of the code.
settings.register_profile("tiltx", deadline=None)
settings.load_profile("tiltx")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # A test that reads the session's wall_inspection run is `serial`: the run is flown in the
    # session of the first test that asks for it, and its records' timing is asserted (the
    # publish period, the record-write residual of test_report_with_a_ulog, the audit's
    # wall-clock rules), so it must not share the machine with other timing-sensitive tests.
    for item in items:
        if "wall_inspection_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.serial)
        if item.get_closest_marker("serial") and item.get_closest_marker("compute"):
            raise pytest.UsageError(
                f"{item.nodeid}: marked both serial and compute (tests/run_suite.sh would run it twice)"
            )


def free_udp_port() -> int:
    """A UDP port on loopback that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture(autouse=True)
def _no_real_hardware_env(monkeypatch: pytest.MonkeyPatch) -> None:
    # Tests never pick up a user's hardware settings by accident.
    for var in ("TILTX_VEHICLE_URL", "TILTX_SERVO_PORT_FOR_RUN"):
        monkeypatch.delenv(var, raising=False)


@pytest.fixture(scope="session")
def wall_inspection_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """``missions/wall_inspection.yaml`` flown once for the whole session on the simulators, at
    ``--time-scale`` :data:`WALL_RUN_SCALE` (``run_mission`` audits its log: no violation), for
    the tests that only read its log and its output (the flight review, the Foxglove channels,
    the audit of a clean run). A test that writes must write a copy."""
    return run_mission(tmp_path_factory.mktemp("wall_inspection_run"), WALL, "--time-scale", f"{WALL_RUN_SCALE:g}")


def pytest_report_header(config: pytest.Config) -> str:
    px4 = os.environ.get("PX4_SITL_DIR")
    hil = os.environ.get("TILTX_SERVO_PORT")
    return f"PX4_SITL_DIR={px4 or '(unset: SITL tests skip)'}  TILTX_SERVO_PORT={hil or '(unset: hil on emulator)'}"
