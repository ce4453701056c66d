"""Insertions along the calibrated model (#18), on the controller with the real dynamixel-sdk and
the servo emulator over a pty: the *real* tip is a simulated physical arm whose parameters the
calibration does not know (the shipped sim arm's tolerances, EI 2600 N mm², EA 380 N, μ 0.1, 20
segments where the calibrated model has 10 — benchmarks/bench_insertion.py's arm), solved at the
motor goals the controller wrote on the bus. The calibrated profile comes from ``fit`` on a
one-repeat Exp 1 of that arm.

The bound, 1 mm off the asked line: the calibrated model's held-out tip error on such an arm is
~0.3 mm (benchmarks/bench_calibration.py, docs/analysis.md) and part of it is common to the start
and the rest of the line; the knots are solved to 0.1 mm on the model, and between knots the
tip leaves the line by under a micrometre (0.04-0.8 µm measured; tests/unit/kinematics/test_insertion.py). Constant curvature
strays 9-31 mm on the same lines (asserted above 5 mm here, so the bound tells the two apart)."""

from __future__ import annotations

import asyncio
import logging
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tiltx_mission.analysis.calibration import calibrated_profile, fit, synthesize_exp1
from tiltx_mission.errors import LimitError
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.physical import PhysicalArm, mechanics_from_sim, tolerances_from_sim
from tiltx_mission.manipulator import MoveCancelled
from tiltx_mission.manipulator.maps import as_config
from tiltx_mission.profile import HardwareProfile, default_profile

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "manipulator"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "link"))
from link_helpers import wait_for
from manip_rig import Rig, make_rig, streaming_profile

SHIPPED = default_profile()
TRUTH = PhysicalArm(
    SHIPPED,
    replace(mechanics_from_sim(SHIPPED.sim_arm), links=20, ei=2.6e-3, tendon_ea=380.0, friction=0.1),
    tolerances_from_sim(SHIPPED.sim_arm),
)
BOUND_M = 1e-3
TIMEOUT = 60.0
CONDUIT = ((math.radians(90), 0.02, 0.0, 0.0), 0.045, (1.0, 0.0, 0.0))  # straight at tilt 90, horizontal


@pytest.fixture(scope="module")
def calibrated() -> HardwareProfile:
    data = synthesize_exp1(TRUTH, ArmModel(SHIPPED), repeats=1, noise_m=0.2e-3, seed=5)
    return calibrated_profile(SHIPPED, fit(data, SHIPPED))


def real_tips(rig: Rig, records: list) -> np.ndarray:  # type: ignore[type-arg]
    """The simulated arm's tip at the motor goals the controller wrote."""
    motors = np.array([rig.ctl.maps.from_bus(np.asarray(r.goals_rad, dtype=float)) for r in records])
    out: np.ndarray = TRUTH.solve(motors).tip_u
    return out


def off_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    out: np.ndarray = np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)
    return out


def assert_backs_out_along_the_line(tips: np.ndarray, a: np.ndarray, b: np.ndarray, min_ticks: int = 20) -> None:
    """The retract's real tip goes back along the asked line to its start (then straightens)."""
    k = int(np.argmin(np.linalg.norm(tips - a, axis=-1)))
    assert np.linalg.norm(tips[k] - a) < 0.2e-3  # back at the real start of the line ...
    assert k >= min_ticks and off_segment(tips[: k + 1], a, b).max() < BOUND_M  # ... along it


async def insert_and_measure(
    rig: Rig, start: tuple[float, float, float, float], dist: float, direction: tuple[float, float, float] | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:  # type: ignore[type-arg]
    """Insert from ``start``: (real tips of the insert's ticks, asked start = the real tip at the
    start, asked end, the insert's records)."""
    ctl = rig.ctl
    await asyncio.wait_for(ctl.move_to(start), TIMEOUT)
    a = real_tips(rig, rig.rec.records[-1:])[0]
    # the asked direction: given, or the tip tangent of the model the controller uses
    d = ctl.tip_frame()[1] if direction is None else np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    n = len(rig.rec.records)
    await asyncio.wait_for(ctl.insert(dist, direction), TIMEOUT)
    recs = [r for r in rig.rec.records[n:] if r.move == "insert"]
    return real_tips(rig, recs), a, a + dist * d, recs


@pytest.mark.parametrize(
    "start, dist, direction",
    [
        CONDUIT,
        ((math.radians(60), 0.02, 3.0, math.radians(90)), 0.03, (1.0, 0.0, 0.0)),  # bent sideways
        ((0.0, 0.03, 4.0, math.radians(30)), 0.03, None),  # along the calibrated model's tip tangent
    ],
)
async def test_the_real_tip_follows_the_asked_line_with_the_calibrated_model(
    calibrated: HardwareProfile,
    start: tuple[float, float, float, float],
    dist: float,
    direction: tuple | None,  # type: ignore[type-arg]
) -> None:
    rig = await make_rig(streaming_profile(calibrated))
    try:
        tips, a, b, recs = await insert_and_measure(rig, start, dist, direction)
        assert rig.ctl.last_insertion_model == ("physical", None)
        assert len(recs) > 20
        off = off_segment(tips, a, b)
        assert off.max() < BOUND_M, off.max()
        assert np.linalg.norm(tips[-1] - b) < BOUND_M
        along = (tips - a) @ ((b - a) / dist)
        # forwards only, but for one step: the simulated capstan friction is stateless, it flips
        # where a cable's payout changes sign and the tip jumps there (0.2-0.3 mm on this arm)
        dd = np.diff(along)
        assert np.all(dd > -0.5e-3) and (dd < -0.05e-3).sum() <= 1, (dd.min(), int(np.argmin(dd)), len(dd))
        # the retract backs out along the same line to the real start
        n = len(rig.rec.records)
        await asyncio.wait_for(rig.ctl.retract(), TIMEOUT)
        back = [r for r in rig.rec.records[n:] if r.move == "retract"]
        assert_backs_out_along_the_line(real_tips(rig, back), a, b)
    finally:
        await rig.ctl.close()


async def test_constant_curvature_strays_from_the_same_line() -> None:
    """The same conduit insertion on the shipped profile (what the controller did before): the
    real tip strays from the asked line by more than the bound, by several millimetres."""
    start, dist, direction = CONDUIT
    rig = await make_rig(streaming_profile(SHIPPED))
    try:
        tips, a, b, _ = await insert_and_measure(rig, start, dist, direction)
        assert rig.ctl.last_insertion_model == (None, None)
        assert off_segment(tips, a, b).max() > 5e-3
    finally:
        await rig.ctl.close()


async def test_the_failsafe_backs_out_of_a_calibrated_insertion_without_solving_statics(
    calibrated: HardwareProfile,
) -> None:
    start, dist, direction = CONDUIT
    rig = await make_rig(streaming_profile(calibrated))
    ctl = rig.ctl
    try:
        await asyncio.wait_for(ctl.move_to(start), TIMEOUT)
        a = real_tips(rig, rig.rec.records[-1:])[0]
        b = a + dist * np.asarray(direction)
        solver = ctl.planner.calibrated_solver
        task = asyncio.create_task(ctl.insert(dist, direction))
        n = len(rig.rec.records)
        await wait_for(
            lambda: any(r.move == "insert" for r in rig.rec.records[n:]) and ctl.commanded.extension_m >= 0.035,
            TIMEOUT,
            "the insertion to pass 35 mm of extension",
        )
        solves = 0
        real_solve = solver.physical.solve

        def counting(*args: object, **kw: object) -> object:
            nonlocal solves
            solves += 1
            return real_solve(*args, **kw)  # type: ignore[arg-type]

        solver.physical.solve = counting
        m = len(rig.rec.records)
        await asyncio.wait_for(ctl.emergency_retract(), TIMEOUT)
        with pytest.raises(MoveCancelled, match="preempted"):
            await task
        assert solves == 0  # the retract runs the knots backwards: no statics on the failsafe's path
        recs = [r for r in rig.rec.records[m:] if r.move == "emergency_retract"]
        assert_backs_out_along_the_line(real_tips(rig, recs), a, b, min_ticks=5)
        assert ctl.is_stowed
    finally:
        await rig.ctl.close()


async def test_a_line_the_calibrated_model_cannot_follow_falls_back_to_constant_curvature(
    calibrated: HardwareProfile, caplog: pytest.LogCaptureFixture
) -> None:
    """Straight down from the straight arm at tilt 0: every cable is slack (the cable-length
    tolerances), so the model can correct nothing across the telescope axis and says so."""
    rig = await make_rig(streaming_profile(calibrated))
    ctl = rig.ctl
    try:
        await asyncio.wait_for(ctl.move_to((0.0, 0.01, 0.0, 0.0)), TIMEOUT)
        p0, _ = ctl.planner.cc_tip_frame(as_config(ctl.commanded))
        with caplog.at_level(logging.WARNING, logger="tiltx_mission.manipulator.controller"):
            final = await asyncio.wait_for(ctl.insert(0.04, (0.0, 0.0, -1.0)), TIMEOUT)
        model, reason = ctl.last_insertion_model
        assert model == "constant_curvature" and reason is not None and "cannot follow the line beyond" in reason
        assert any("constant-curvature line is used" in r.message for r in caplog.records)
        end = np.asarray(rig.model.fk(final.tilt_rad, final.extension_m, final.kappa_per_m, final.phi_rad))[:3, 3]
        np.testing.assert_allclose(end, p0 + 0.04 * np.array([0.0, 0.0, -1.0]), atol=1e-6)  # the CC line
    finally:
        await rig.ctl.close()


async def test_an_insertion_outside_the_limits_moves_nothing(calibrated: HardwareProfile) -> None:
    rig = await make_rig(streaming_profile(calibrated))
    ctl = rig.ctl
    try:
        await asyncio.wait_for(ctl.move_to(CONDUIT[0]), TIMEOUT)
        before = ctl.commanded
        n = len(rig.rec.records)
        with pytest.raises(LimitError):
            await asyncio.wait_for(ctl.insert(0.2, (1.0, 0.0, 0.0)), TIMEOUT)  # beyond the telescope
        await ctl.wait_ticks(2)
        assert ctl.commanded == before
        assert all(np.allclose(r.goals_rad, rig.rec.records[n].goals_rad) for r in rig.rec.records[n:])
        assert ctl.last_insertion_model[0] == "constant_curvature"
    finally:
        await rig.ctl.close()


MISSION = """\
mission: bench_insert
flies: false
manipulate_on_ground: true
bench:
  throttle_method: operator_rc
targets:
  conduit:
    point_ned_m: [1.0, 0.0, -1.0]
    direction_ned: [1, 0, 0]
    standoff_mm: 20
    depth_mm: 25
steps:
  - do: preflight
  - do: tilt
    tilt_deg: 90
  - do: extend
    extension_mm: 20
  - do: insert
    target: conduit
  - do: retract
  - do: insert
    distance_mm: 30
  - do: stow
"""


def test_the_plan_checks_the_insertion_the_controller_will_run(
    calibrated: HardwareProfile, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from tiltx_mission.analysis.calibration import write_profile
    from tiltx_mission.kinematics.insertion import plan_insertion
    from tiltx_mission.kinematics.tip import TipSolver
    from tiltx_mission.mission.plan import load_mission

    mission = tmp_path / "bench_insert.yaml"
    mission.write_text(MISSION)
    cal = write_profile(calibrated, tmp_path / "cal.yaml")
    start = (math.radians(90), 0.02, 0.0, 0.0)
    with caplog.at_level(logging.WARNING, logger="tiltx_mission.mission.plan"):
        plan = load_mission(mission, cal)
    ins = [s for s in plan.steps if s.kind == "insert"]
    # into the conduit: along the target's direction in {U} (ahead), the calibrated model's line
    assert ins[0].insert_direction_u == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    line = plan_insertion(TipSolver(load_profile_(cal)), start, 0.045, (1.0, 0.0, 0.0))
    assert line.ok
    g = ins[0].goal
    np.testing.assert_allclose([g.tilt_rad, g.extension_m, g.kappa_per_m, g.phi_rad], line.goal, atol=1e-12)
    assert abs(g.extension_m - 0.065) > 0.5e-3  # not the constant-curvature extension
    # along the tip tangent of the straight arm (drooping ~58 deg): the slack cables leave the model
    # nothing to correct with, so the plan says the constant-curvature line (an extension) will run
    assert ins[1].goal.extension_m == pytest.approx(0.05) and ins[1].goal.kappa_per_m == 0.0
    warn = [r.message for r in caplog.records if "insert: the constant-curvature line will be used" in r.message]
    assert len(warn) == 1 and "bench_insert.yaml:" in warn[0] and "cannot follow the line" in warn[0]
    # the shipped profile: constant curvature, the straight arm extends
    plain = [s for s in load_mission(mission).steps if s.kind == "insert"]
    assert plain[0].goal.extension_m == pytest.approx(0.065) and plain[0].goal.kappa_per_m == 0.0


def load_profile_(path: Path) -> HardwareProfile:
    from tiltx_mission.profile import load_profile

    return load_profile(path)


def _counting_solves(solver: object) -> list[int]:
    """Count the calibrated model's statics solves in this process from now on."""
    count = [0]
    physical = solver.physical  # type: ignore[attr-defined]
    real = physical.solve

    def counting(*args: object, **kw: object) -> object:
        count[0] += 1
        return real(*args, **kw)

    physical.solve = counting
    return count


async def test_the_plans_line_is_run_as_it_is_no_statics_at_run_time(calibrated: HardwareProfile) -> None:
    """Issue #26: a line planned with the mission plan (a PlannedLine for the start the arm is at)
    is the one the controller runs; the run solves no statics for it (on a Pi that was seconds of
    CPU in a thread, starving the event loop)."""
    from tiltx_mission.kinematics.insertion import plan_insertion
    from tiltx_mission.kinematics.tip import TipSolver
    from tiltx_mission.manipulator.insertion import PlannedLine

    start, dist, direction = CONDUIT
    line = plan_insertion(TipSolver(calibrated), start, dist, direction)
    assert line.ok
    planned = PlannedLine(start, dist, direction, line)
    rig = await make_rig(streaming_profile(calibrated))
    ctl = rig.ctl
    try:
        await asyncio.wait_for(ctl.move_to(start), TIMEOUT)
        solves = _counting_solves(ctl.planner.calibrated_solver)
        final = await asyncio.wait_for(ctl.insert(dist, direction, planned=planned), TIMEOUT)
        assert solves[0] == 0
        assert ctl.lines.source == "plan" and ctl.lines.planned_at_run_time == 0
        assert ctl.last_insertion_model == ("physical", None)
        np.testing.assert_allclose(as_config(final), line.goal, atol=1e-9)
    finally:
        await ctl.close()


async def test_a_line_the_plan_has_not_for_this_start_is_planned_in_a_worker_process(
    calibrated: HardwareProfile,
) -> None:
    """The arm is not where the plan's line starts (and with no planned line at all): the line is
    planned in a worker process (not in a thread of the event loop's process: this process solves
    no statics), the same line as planned here."""
    from tiltx_mission.kinematics.insertion import plan_insertion
    from tiltx_mission.kinematics.tip import TipSolver
    from tiltx_mission.manipulator.insertion import PlannedLine

    start, dist, direction = CONDUIT
    other = (start[0], start[1] + 0.005, start[2], start[3])
    stale = PlannedLine(other, dist, direction, plan_insertion(TipSolver(calibrated), other, dist, direction))
    assert not stale.matches(np.asarray(start), dist, np.asarray(direction))
    rig = await make_rig(streaming_profile(calibrated))
    ctl = rig.ctl
    try:
        await asyncio.wait_for(ctl.move_to(start), TIMEOUT)
        solves = _counting_solves(ctl.planner.calibrated_solver)
        final = await asyncio.wait_for(ctl.insert(dist, direction, planned=stale), 4 * TIMEOUT)
        assert solves[0] == 0  # not in this process
        assert ctl.lines.source == "process" and ctl.lines.planned_at_run_time == 1
        assert ctl.last_insertion_model == ("physical", None)
        here = plan_insertion(TipSolver(calibrated), start, dist, direction)
        np.testing.assert_allclose(as_config(final), here.goal, atol=1e-9)
    finally:
        await ctl.close()
