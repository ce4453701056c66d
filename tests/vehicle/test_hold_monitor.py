"""HoldMonitor: pure, time injected."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tiltx_mission.clock import FakeClock
from tiltx_mission.vehicle import HoldMonitor

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

T = (1.0, 2.0, -3.0)
STILL = (0.0, 0.0, 0.0)


def test_stable_only_after_the_duration() -> None:
    clock = FakeClock()
    hm = HoldMonitor(tolerance_m=0.2, max_speed_m_s=0.1, duration_s=3.0)
    results = []
    for _ in range(8):  # samples at t = 0, 0.5, ..., 3.5
        results.append(hm.update(clock.now(), (1.1, 2.0, -3.0), STILL, T))
        clock.advance(0.5)
    assert results == [False] * 6 + [True, True]  # 3.0 s after the first good sample
    assert hm.stable_since == 0.0
    assert hm.distance_m == pytest.approx(0.1)
    assert hm.held_for_s(3.5) == pytest.approx(3.5)


def test_leaving_the_tolerance_restarts_the_count() -> None:
    hm = HoldMonitor(0.2, 0.1, 1.0)
    assert not hm.update(0.0, T, STILL, T)
    assert not hm.update(0.9, (1.3, 2.0, -3.0), STILL, T)  # 0.3 m away
    assert hm.stable_since is None and hm.distance_m == pytest.approx(0.3)
    assert not hm.update(1.0, T, STILL, T)
    assert not hm.update(1.9, T, STILL, T)
    assert hm.update(2.0, T, STILL, T)


def test_too_fast_is_not_stable_even_on_target() -> None:
    hm = HoldMonitor(0.5, 0.1, 0.0)
    assert not hm.update(0.0, T, (0.1, 0.1, 0.0), T)  # 0.14 m/s
    assert hm.speed_m_s == pytest.approx(math.sqrt(0.02))
    assert hm.update(0.1, T, (0.05, 0.0, 0.05), T)


def test_new_target_missing_data_and_time_going_back_restart() -> None:
    hm = HoldMonitor(0.2, 0.1, 1.0)
    hm.update(0.0, T, STILL, T)
    assert hm.update(1.0, T, STILL, T)
    assert not hm.update(1.5, T, STILL, (0.0, 0.0, -3.0))  # new target: far away now
    hm.update(2.0, T, STILL, T)
    assert not hm.update(3.5, None, STILL, T)
    assert hm.distance_m is None and hm.stable_since is None
    hm.update(4.0, T, STILL, T)
    assert not hm.update(3.0, T, STILL, T)  # the clock went backwards
    assert hm.stable_since == 3.0


def test_nan_is_never_stable() -> None:
    hm = HoldMonitor(0.2, 0.1, 0.0)
    assert not hm.update(0.0, (math.nan, 2.0, -3.0), STILL, T)
    assert not hm.update(0.1, T, (math.nan, 0.0, 0.0), T)


@pytest.mark.parametrize("args", [(0.0, 0.1, 1.0), (0.2, -1.0, 1.0), (0.2, 0.1, -1.0), (math.nan, 0.1, 1.0)])
def test_rejects_bad_limits(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError):
        HoldMonitor(*args)


@given(
    st.lists(st.tuples(st.floats(0, 1.0), st.floats(0, 0.5)), min_size=1, max_size=40),
    st.floats(0.05, 0.5),
    st.floats(0.0, 2.0),
)
def test_stable_iff_every_sample_of_the_last_duration_was_within_limits(
    samples: list[tuple[float, float]], tol: float, duration: float
) -> None:
    """Reference model: stable at sample k iff samples j..k are all within limits and
    t_k - t_j >= duration for the earliest such j."""
    hm = HoldMonitor(tol, 0.2, duration)
    run_start: float | None = None
    for k, (offset, speed) in enumerate(samples):
        t = 0.25 * k
        pos = (T[0] + offset, T[1], T[2])
        ok = math.dist(pos, T) <= tol and speed <= 0.2
        run_start = (run_start if run_start is not None else t) if ok else None
        expected = run_start is not None and t - run_start >= duration
        assert hm.update(t, pos, (speed, 0.0, 0.0), T) == expected
