"""The shipped missions validate, and the plan resolves them as the paper describes."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.kinematics import ArmModel
from tiltx_mission.mission.approach import plan_hover, u_to_ned
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.mission.schema import Target
from tiltx_mission.profile import default_profile

# CPU work only: no wall clock, real-time loop or socket (tests/run_suite.sh runs it at idle priority).
pytestmark = pytest.mark.compute

MISSIONS = sorted((Path(__file__).parents[2] / "missions").glob("*.yaml"))


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_shipped_missions_validate(path: Path) -> None:
    plan = load_mission(path)
    assert plan.steps
    assert plan.estimate_s > 0


def test_wall_inspection_sequence() -> None:
    plan = load_mission(Path(__file__).parents[2] / "missions" / "wall_inspection.yaml")
    kinds = [s.kind for s in plan.steps]
    assert kinds[:3] == ["preflight", "arm", "takeoff"]
    assert kinds.index("approach") < kinds.index("tilt") < kinds.index("insert") < kinds.index("retract")
    assert kinds[-1] == "land"
    # every arm move in flight comes after a hold
    last_fly = None
    for s in plan.steps:
        if s.kind in ("takeoff", "goto", "approach"):
            last_fly = s.kind
        if s.kind == "hold":
            last_fly = None
        if s.kind in ("tilt", "extend", "insert"):
            assert last_fly is None, f"{s.kind} without a hold after {last_fly}"
    ins = next(s for s in plan.steps if s.kind == "insert")
    assert ins.goal is not None
    assert ins.goal.extension_m == pytest.approx(0.065)


def test_hover_point_puts_the_straight_tip_at_the_standoff() -> None:
    prof = default_profile()
    model = ArmModel(prof)
    tgt = Target(point_ned_m=(3.0, 2.0, -2.0), direction_ned=(0.0, 1.0, 0.0), standoff_mm=20, depth_mm=40)
    hp = plan_hover(tgt, prof, model)
    assert hp.yaw_rad == pytest.approx(math.pi / 2)  # facing east
    tip_u = np.asarray(model.tip_position_u(hp.tilt_rad, hp.extension_at_hover_m, 0.0, 0.0)).reshape(3)
    tip_ned = u_to_ned(tip_u, np.asarray(hp.position_ned_m), hp.yaw_rad)
    np.testing.assert_allclose(tip_ned, [3.0, 2.0 - 0.020, -2.0], atol=1e-9)
    # extending by standoff + depth puts the tip depth past the target, along the direction
    tip2 = u_to_ned(
        np.asarray(model.tip_position_u(hp.tilt_rad, hp.extension_after_insert_m, 0.0, 0.0)).reshape(3),
        np.asarray(hp.position_ned_m),
        hp.yaw_rad,
    )
    np.testing.assert_allclose(tip2, [3.0, 2.0 + 0.040, -2.0], atol=1e-9)
    assert hp.clearance_m == pytest.approx(
        float(np.dot(np.asarray(tgt.point_ned_m) - np.asarray(hp.position_ned_m), [0, 1, 0]))
        - prof.airframe.propeller_forward_extent_m
    )
    assert hp.clearance_m >= prof.airframe.min_wall_clearance_m
    assert not hp.problems(prof)


def test_validate_cli_summary() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "validate", *map(str, MISSIONS)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert "wall_inspection" in r.stdout and "estimated" in r.stdout
    assert "propeller-to-wall" in r.stdout
