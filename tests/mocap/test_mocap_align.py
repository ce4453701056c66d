"""Time alignment of a mocap take to the log by cross-correlation (known offsets)."""

from __future__ import annotations

import numpy as np
import pytest

from tiltx_mission.errors import UserError
from tiltx_mission.mocap.align import estimate_offset_s

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute


def _track(t: np.ndarray) -> np.ndarray:
    # piecewise-constant holds (10 s) at pseudo-random points with 1 s linear moves between them
    rng = np.random.default_rng(11)
    pts = rng.normal(scale=0.05, size=(40, 3))
    k = np.floor(t / 11.0).astype(int) % len(pts)
    frac = np.clip((t % 11.0) - 10.0, 0.0, 1.0)[:, None]
    return pts[k] * (1 - frac) + pts[(k + 1) % len(pts)] * frac


@pytest.mark.parametrize("offset", [-123.456, 0.0, 0.013, 7.3, 3600.25])
def test_recovers_a_known_offset(offset: float) -> None:
    rng = np.random.default_rng(5)
    t_log = np.arange(0.0, 300.0, 0.05)  # 20 Hz supervisor states
    p_log = _track(t_log)
    t_mocap = np.arange(20.0, 280.0, 1 / 120) - offset  # 120 Hz Motive, shorter take, own clock
    p_mocap = _track(t_mocap + offset) + np.array([0.01, -0.02, 0.005]) + rng.normal(scale=2e-4, size=(len(t_mocap), 3))
    est = estimate_offset_s(t_mocap, p_mocap, t_log, p_log, dt_s=0.02)
    assert est == pytest.approx(offset, abs=0.002)  # a tenth of the 20 ms grid (parabolic refinement)


def test_no_motion_has_no_offset() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    still = np.zeros((len(t), 3))
    with pytest.raises(UserError, match="does not move"):
        estimate_offset_s(t, still, t, _track(t))
