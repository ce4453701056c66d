"""kinematics.insertion: the calibrated model's insertion line (here the shipped profile's own
physical model, ``use_physical=True``: the model is the truth, so what is tested is the planner)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltx_mission.kinematics.insertion import InsertionLine, knot_count, knots_to_configs, plan_insertion
from tiltx_mission.kinematics.tip import TIP_TOLERANCE_M, TipSolver
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

SOLVER = TipSolver(default_profile(), use_physical=True)


def off_line(line: InsertionLine, pts: np.ndarray) -> np.ndarray:
    v = pts - line.start_point_u
    out: np.ndarray = np.linalg.norm(v - np.outer(v @ line.direction_u, line.direction_u), axis=-1)
    return out


@pytest.mark.parametrize(
    "start, dist, direction",
    [
        ((math.radians(90), 0.02, 0.0, 0.0), 0.045, (1.0, 0.0, 0.0)),  # straight, sagging ~150 mm: ahead
        ((0.0, 0.03, 4.0, math.radians(30)), 0.03, None),  # bent: along its own tangent
    ],
)
def test_the_knots_and_the_path_between_them_keep_the_model_tip_on_the_line(
    start: tuple[float, float, float, float], dist: float, direction: tuple[float, float, float] | None
) -> None:
    line = plan_insertion(SOLVER, start, dist, direction)
    assert line.ok, line.reason
    assert len(line.configs) == knot_count(dist) + 1 and knot_count(dist) == round(dist * 1e3)
    # the start: the model's own tip (and its tangent, unless a direction is asked)
    st = SOLVER.physical.solve(SOLVER.model.config_to_motors(*start)[None])  # type: ignore[union-attr]
    np.testing.assert_allclose(line.start_point_u, st.tip_u[0], atol=1e-9)
    if direction is None:
        np.testing.assert_allclose(line.direction_u, st.disc_r_u[0][:, 2], atol=1e-9)
    np.testing.assert_allclose(line.end_point_u, line.start_point_u + dist * line.direction_u, atol=1e-12)
    # every knot on the model within the tolerance, at its own point of the line
    tips = SOLVER.physical_tip(line.configs)
    s = np.linspace(0.0, 1.0, len(line.configs))
    targets = line.start_point_u + np.outer(s * dist, line.direction_u)
    assert np.linalg.norm(tips - targets, axis=-1).max() <= TIP_TOLERANCE_M
    # between the knots (what the controller streams) the tip stays on the line to a few µm
    mid = line.at((np.arange(len(line.configs) - 1) + 0.5) / (len(line.configs) - 1))
    assert off_line(line, SOLVER.physical_tip(mid)).max() < TIP_TOLERANCE_M + 2e-6
    # the knots: tilt fixed, the first moves no motor from the start, within every limit
    assert np.all(line.configs[:, 0] == start[0])
    np.testing.assert_allclose(
        SOLVER.model.config_to_motors(*line.configs[0]), SOLVER.model.config_to_motors(*start), atol=1e-12
    )
    assert not SOLVER.model.limit_violations(*line.configs.T)
    assert np.all(np.abs(np.diff(line.configs[:, 3])) < 0.5)  # φ continuous


def test_progress_of_finds_a_configuration_on_the_line() -> None:
    line = plan_insertion(SOLVER, (math.radians(90), 0.02, 0.0, 0.0), 0.03, (1.0, 0.0, 0.0))
    for s in (0.0, 0.137, 0.5, 0.999, 1.0):
        got, off = line.progress_of(line.at(s))
        assert got == pytest.approx(s, abs=1e-9) and off < 1e-12
    _, off = line.progress_of(line.at(0.5) + np.array([0.001, 0.0, 0.0, 0.0]))
    assert off == pytest.approx(0.001)  # another tilt: off the line (the tilt is constant along it)


def test_knots_to_configs_keeps_phi_continuous_and_straight_knots_move_no_motor() -> None:
    # straight, then bending towards φ = 170°, through φ = 180° to −170° (= 190°), straight again
    phis = np.radians([0, 170, 180, -170, 0])
    kap = np.array([0.0, 1.0, 2.0, 1.0, 0.0])
    xs = np.stack([np.linspace(0, 0.01, 5), kap * np.cos(phis), kap * np.sin(phis)], axis=-1)
    c = knots_to_configs(0.3, xs, phi_ref=0.0)
    np.testing.assert_allclose(c[:, 2], kap, atol=1e-15)
    np.testing.assert_allclose(c[1:4, 3], np.radians([170, 180, 190]), atol=1e-12)
    assert c[0, 3] == pytest.approx(c[1, 3]) and c[4, 3] == pytest.approx(c[3, 3])  # the neighbours' φ
    np.testing.assert_allclose(c[:, 0], 0.3)


def test_a_line_beyond_the_telescope_says_how_far_the_model_follows_it() -> None:
    line = plan_insertion(SOLVER, (math.radians(90), 0.02, 0.0, 0.0), 0.2, (1.0, 0.0, 0.0))
    assert not line.ok
    assert line.reason is not None and "cannot follow the line beyond" in line.reason and "of 200.0 mm" in line.reason
