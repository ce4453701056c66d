"""The approach on the calibrated model (#18): on a calibrated profile the arm pose at hover (tilt
and a bend against the sag) and the hover point come from the calibrated model's tip, and the
extend and insert after it follow that model's line into the target; constant curvature is the
fallback, with the reason. The calibrated profile here is the shipped arm's own model (the
shipped profile marked calibrated: its ``sim_arm`` is the model), so the model is the truth.

On that arm the sagging section reaches ~40 mm less far ahead than constant curvature's, so the
vehicle must hover nearer the wall: wall_inspection's propellers come to 68 mm from it, below
the shipped profile's 100 mm minimum (tested: the plan refuses it). The tests that fly it
set ``airframe.min_wall_clearance_mm`` 50 on the calibrated profile."""

from __future__ import annotations

import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import write_profile
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.insertion import plan_insertion
from tiltx_mission.kinematics.physical import PhysicalArm
from tiltx_mission.kinematics.tip import TipSolver
from tiltx_mission.mission.approach import plan_hover, u_to_ned
from tiltx_mission.mission.approach_calibrated import align_tangent, plan_calibrated_hover
from tiltx_mission.mission.plan import MissionError, load_mission
from tiltx_mission.mission.schema import Target
from tiltx_mission.profile import HardwareProfile, default_profile

WALL = Path(__file__).parents[2] / "missions" / "wall_inspection.yaml"
MOUTH = np.array([4.0, 0.0, -2.0])  # the conduit in wall_inspection.yaml, running north
NORTH = np.array([1.0, 0.0, 0.0])


def calibrated(min_wall_clearance_mm: float | None = 50.0, **limits: float) -> HardwareProfile:
    p = default_profile()
    upd: dict[str, object] = {"name": "shipped-arm-model", "calibrated": True}
    if min_wall_clearance_mm is not None:
        upd["airframe"] = p.airframe.model_copy(update={"min_wall_clearance_mm": min_wall_clearance_mm})
    if limits:
        upd["limits"] = p.limits.model_copy(update=limits)
    return p.model_copy(update=upd)


def off_axis(p: np.ndarray) -> tuple[float, float]:
    """(distance from the conduit's axis, depth past its mouth) of a point in NED."""
    v = p - MOUTH
    along = float(v @ NORTH)
    return float(np.linalg.norm(v - along * NORTH)), along


def physical_tip_ned(profile: HardwareProfile, config: tuple[float, ...], hover: object) -> np.ndarray:
    arm = PhysicalArm(profile)
    tip_u = arm.solve(ArmModel(profile).config_to_motors(*config)[None]).tip_u[0]
    return u_to_ned(tip_u, np.asarray(hover.position_ned_m), hover.yaw_rad)  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def cal_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_profile(calibrated(), tmp_path_factory.mktemp("cal") / "cal.yaml")


def test_wall_inspection_on_a_calibrated_profile_lands_the_calibrated_tip_in_the_conduit(
    cal_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    prof = calibrated()
    with caplog.at_level(logging.WARNING, logger="tiltx_mission.mission.plan"):
        plan = load_mission(WALL, cal_path)
    warnings = [r.getMessage() for r in caplog.records]
    assert not [w for w in warnings if "constant-curvature" in w], warnings  # no fallback: approach, extend, insert
    steps = {s.kind: s for s in plan.steps}
    hp = steps["approach"].hover
    assert hp is not None and hp.model == "physical" and hp.reason is None
    # the arm pose at hover: the hover tilt with a bend up against the sag
    assert hp.tilt_rad == pytest.approx(math.radians(90)) and hp.extension_at_hover_m == 0.0
    assert hp.kappa_per_m > 1.0 and abs(hp.phi_rad) < 1e-6
    g = steps["tilt"].goal
    assert g is not None and (g.tilt_rad, g.extension_m, g.kappa_per_m, g.phi_rad) == hp.arm_config
    # the calibrated model's tip at hover: on the conduit's axis, standoff short of the mouth
    off, along = off_axis(physical_tip_ned(prof, hp.arm_config, hp))
    assert off < 1e-3 and along == pytest.approx(-0.020, abs=1e-3), (off, along)
    # (constant curvature's tip of that pose is far off: the plan is not constant curvature's)
    cc_tip = u_to_ned(np.asarray(ArmModel(prof).tip_position_u(*hp.arm_config)), np.asarray(hp.position_ned_m), 0.0)
    assert off_axis(cc_tip)[0] > 0.1
    # the extend and the insert: the calibrated lines along the conduit, as the controller plans them
    solver = TipSolver(prof)
    ext, ins = steps["extend"], steps["insert"]
    assert ext.insert_distance_m == pytest.approx(0.020) and ins.insert_distance_m == pytest.approx(0.045)
    assert ext.insert_direction_u == pytest.approx((1.0, 0.0, 0.0)) == ins.insert_direction_u
    line1 = plan_insertion(solver, hp.arm_config, 0.020, (1.0, 0.0, 0.0))
    assert line1.ok
    np.testing.assert_allclose(astuple(ext.goal), line1.goal, atol=1e-12)
    line2 = plan_insertion(solver, line1.goal, 0.045, (1.0, 0.0, 0.0))
    assert line2.ok
    np.testing.assert_allclose(astuple(ins.goal), line2.goal, atol=1e-12)
    # the steps keep their lines, for the start they were planned from: the run solves no statics (#26)
    for step, line, start in ((ext, line1, hp.arm_config), (ins, line2, tuple(line1.goal))):
        kept = step.insert_line
        assert kept is not None and kept.line.ok and kept.distance_m == step.insert_distance_m
        assert kept.direction_u == step.insert_direction_u
        assert kept.matches(np.asarray(start), step.insert_distance_m, np.asarray(step.insert_direction_u))
        np.testing.assert_allclose(kept.line.configs, line.configs, atol=1e-12)
    # and the plan keeps its arm model, the stow computed (statics on a calibrated profile)
    assert plan.arm_model is not None and plan.arm_model.stowed == ArmModel(prof).stowed
    off, along = off_axis(physical_tip_ned(prof, astuple(ins.goal), hp))
    assert off < 1e-3 and along == pytest.approx(0.045, abs=1e-3), (off, along)
    # the checks are the calibrated hover's: clearance from its point, extension from its line
    assert hp.clearance_m == pytest.approx(
        float((MOUTH - np.asarray(hp.position_ned_m)) @ NORTH) - prof.airframe.propeller_forward_extent_m
    )
    # (the hover's check runs the target's whole insertion, standoff + depth, as one line; the
    # mission's extend and insert end on the same point within the knots' 0.1 mm)
    assert hp.extension_after_insert_m == pytest.approx(ins.goal.extension_m, abs=1e-4)  # type: ignore[union-attr]
    assert hp.extension_spare_m == pytest.approx(0.075 - hp.extension_after_insert_m, abs=1e-12)
    assert hp.extension_after_insert_m - hp.extension_at_hover_m != pytest.approx(0.065, abs=5e-4)  # not CC's
    # the retract backs out along the lines and straightens at the hover pose (what the controller does)
    r = steps["retract"].goal
    assert r is not None and (r.tilt_rad, r.extension_m, r.kappa_per_m) == (hp.tilt_rad, 0.0, 0.0)


def astuple(g: object) -> tuple[float, float, float, float]:
    return (g.tilt_rad, g.extension_m, g.kappa_per_m, g.phi_rad)  # type: ignore[attr-defined]


def test_the_bend_at_hover_is_the_most_the_insertion_line_allows() -> None:
    """The sagging arm holds its tip up on the line by bending more as the telescope extends:
    the bend that lines the tangent up (kappa 7.5, the limit, 1.6 deg off) leaves it none, so
    the plan bends as far as the 65 mm line is still followed and says so."""
    prof = calibrated()
    solver = TipSolver(prof)
    tgt = load_mission(WALL).mission.targets["conduit"]
    hp = plan_calibrated_hover(tgt, prof, solver)
    assert hp.model == "physical"
    straight = solver.physical.solve(solver.model.config_to_motors(math.pi / 2, 0.0, 0.0, 0.0)[None])  # type: ignore[union-attr]
    t0 = straight.disc_r_u[0][:, 2]
    assert hp.tangent_error_rad is not None and hp.tangent_error_rad < math.atan2(-t0[2], t0[0]) - math.radians(15)
    assert (
        hp.bend_note is not None and "too little curvature to hold its tip on the 65 mm insertion line" in hp.bend_note
    )
    assert plan_insertion(solver, hp.arm_config, 0.065, (1.0, 0.0, 0.0)).ok
    more = (hp.tilt_rad, 0.0, hp.kappa_per_m + 0.25, hp.phi_rad)
    assert not plan_insertion(solver, more, 0.065, (1.0, 0.0, 0.0)).ok


def test_the_tangent_lines_up_with_the_direction_where_the_limits_allow() -> None:
    prof = calibrated(max_curvature_per_m=12.0)
    solver = TipSolver(prof)
    tgt = Target(point_ned_m=(3.0, 2.0, -2.0), direction_ned=(0.0, 1.0, 0.0), standoff_mm=10, depth_mm=10)
    hp = plan_calibrated_hover(tgt, prof, solver)
    assert hp.model == "physical" and hp.bend_note is None
    assert hp.yaw_rad == pytest.approx(math.pi / 2)
    st = solver.physical.solve(solver.model.config_to_motors(*hp.arm_config)[None])  # type: ignore[union-attr]
    tangent = st.disc_r_u[0][:, 2]
    assert math.acos(min(1.0, float(tangent @ [1.0, 0.0, 0.0]))) < 1e-3  # along the direction, within 0.06 deg
    tip = u_to_ned(st.tip_u[0], np.asarray(hp.position_ned_m), hp.yaw_rad)
    np.testing.assert_allclose(tip, [3.0, 2.0 - 0.010, -2.0], atol=1e-6)
    # the least bend that does it (slack cables leave others, further bent sideways)
    x, err = align_tangent(solver, math.pi / 2, 0.0, np.array([1.0, 0.0, 0.0]))
    assert err < 1e-3 and abs(x[1]) < 1e-6 and x[0] == pytest.approx(hp.kappa_per_m)


def test_the_wall_clearance_is_the_calibrated_hovers(tmp_path: Path) -> None:
    """The sagging arm reaches less far ahead: the vehicle must come nearer the wall than
    constant curvature says, and with the shipped 100 mm minimum wall_inspection is refused."""
    path = write_profile(calibrated(min_wall_clearance_mm=None), tmp_path / "cal100.yaml")
    with pytest.raises(MissionError) as err:
        load_mission(WALL, path)
    msg = str(err.value)
    assert "propeller tips would be 68 mm from the wall" in msg and "planned on the calibrated model" in msg
    assert "below the minimum clearance of 100 mm" in msg
    assert plan_hover(load_mission(WALL).mission.targets["conduit"], default_profile()).clearance_m > 0.1  # CC: 107


def test_a_calibrated_model_that_cannot_plan_the_approach_falls_back_with_the_reason(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """At most 2 1/m of bend the sagging arm cannot hold its tip on the 65 mm line from any
    pose: the approach is constant curvature's, and the log says why."""
    prof = calibrated(max_curvature_per_m=2.0)
    path = write_profile(prof, tmp_path / "cal_k2.yaml")
    with caplog.at_level(logging.WARNING, logger="tiltx_mission.mission.plan"):
        plan = load_mission(WALL, path)
    hp = next(s.hover for s in plan.steps if s.kind == "approach")
    assert hp is not None and hp.model == "constant_curvature"
    assert hp.reason is not None and "not even straight" in hp.reason
    cc = plan_hover(plan.mission.targets["conduit"], prof)
    assert hp.position_ned_m == cc.position_ned_m and hp.arm_config == cc.arm_config
    warn = [
        r.getMessage()
        for r in caplog.records
        if "approach: the constant-curvature hover will be used" in r.getMessage()
    ]
    assert len(warn) == 1 and "wall_inspection.yaml:" in warn[0]
    ext = next(s for s in plan.steps if s.kind == "extend")
    assert ext.insert_distance_m is None and ext.goal is not None and ext.goal.kappa_per_m == 0.0  # a plain extend


def test_the_shipped_profile_plans_on_constant_curvature_as_before() -> None:
    plan = load_mission(WALL)
    hp = next(s.hover for s in plan.steps if s.kind == "approach")
    assert hp == plan_hover(plan.mission.targets["conduit"], default_profile())
    assert hp.model == "constant_curvature" and hp.reason is None and hp.kappa_per_m == 0.0
    assert all(s.insert_distance_m is None for s in plan.steps if s.kind == "extend")


def test_validate_says_which_model_planned_the_approach(cal_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "validate", str(WALL), "--profile", str(cal_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "planned on the calibrated model (arm at hover: tilt 90 deg, kappa 3.52 1/m" in r.stdout
    assert "note: the calibrated model's tip tangent at hover is" in r.stdout
    plain = subprocess.run(
        [sys.executable, "-m", "tiltx_mission", "validate", str(WALL)], capture_output=True, text=True, timeout=60
    )
    assert plain.returncode == 0 and "planned on" not in plain.stdout


def test_ground_checks_judge_the_calibrated_models_tip_too(tmp_path: Path) -> None:
    """On a calibrated profile the plan's ground checks take the lower of the two tips: landing
    gear on which constant curvature's stowed tip clears the ground but the calibrated model's
    (sagging) tip does not is refused when the stow is set straight down, naming the calibrated
    model and a stow tilt that clears on both; the automatic stow is that tilt."""
    prof = calibrated()
    model = ArmModel(prof)
    stow = np.array([[0.0, 0.0, 0.0, 0.0]])
    cc_below = -float(model.tip_position_u(*stow.T)[0, 2])
    phys_below = -float(TipSolver(prof).physical_tip(stow)[0, 2])
    assert phys_below > cc_below + 0.004, (cc_below, phys_below)  # the calibrated tip hangs lower
    need = prof.airframe.min_ground_clearance_m
    gear_mm = round((cc_below + need + (phys_below - cc_below) / 2) * 1000, 1)  # clears on CC only
    af = prof.airframe.model_copy(update={"gear_height_mm": gear_mm})
    cc_profile = prof.model_copy(update={"calibrated": False, "airframe": af})
    load_mission(WALL, write_profile(cc_profile, tmp_path / "cc.yaml"))  # constant curvature: clears
    geo = prof.geometry.model_copy(update={"stow_tilt_deg": 0.0})
    path = write_profile(prof.model_copy(update={"airframe": af, "geometry": geo}), tmp_path / "cal.yaml")
    with pytest.raises(MissionError) as e:
        load_mission(WALL, path)
    text = str(e.value)
    assert "on the calibrated model" in text and "on the ground" in text, text
    t = ArmModel(prof).clearing_tilt_rad(gear_mm / 1000, need, TipSolver(prof).physical_tip)
    assert t is not None and t > 0 and f"a stow at tilt {math.degrees(t):.0f} deg" in text, text
    # unset, the stow is chosen to clear on both models: that tilt, and the plan passes
    auto = prof.model_copy(update={"airframe": af})
    assert ArmModel(auto).stowed.tilt_rad == pytest.approx(t)
    assert ArmModel(cc_profile).stowed.tilt_rad == 0.0  # constant curvature alone: straight down
    load_mission(WALL, write_profile(auto, tmp_path / "auto.yaml"))
