"""A per-test timeout for the SITL runs (``-p sitl_timeout --sitl-timeout-s S``), without a
dependency: SIGALRM in the main thread fails the test that runs too long, so its fixtures'
teardown still stops PX4 (process group) and keeps the logs. Used by ``run_sitl_tests.sh``; 0 or
no option = no limit."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from types import FrameType

import pytest


class SitlTestTimeout(Exception):
    pass


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--sitl-timeout-s", type=float, default=0.0, help="fail a test after this many seconds (0: off)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    limit = float(item.config.getoption("--sitl-timeout-s") or 0.0)
    if limit <= 0:
        yield
        return

    def expire(_signum: int, _frame: FrameType | None) -> None:
        raise SitlTestTimeout(f"{item.nodeid}: longer than --sitl-timeout-s {limit:g}")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, limit)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
