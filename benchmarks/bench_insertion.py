"""Insertions along the calibrated model (#18): how far the *real* tip strays from the straight
insertion line, with the constant-curvature line and with the calibrated model's.

The real arm: a simulated physical arm whose parameters the calibration does not know (as
bench_calibration.py: the shipped sim arm's tolerances, EI 2600 N mm², EA 380 N, μ 0.1, 20
segments where the calibrated model has 10). The calibrated profile: ``fit`` on a one-repeat Exp 1
of that arm (0.2 mm mocap noise). For each case (a start configuration, a distance, a direction:
given, or the tip tangent of the model in use) both controllers' insertion paths are computed as
the controller streams them (constant curvature: the IK of each point of its line; calibrated:
:func:`~tiltx_mission.kinematics.insertion.plan_insertion`, linear between the knots), sampled
finely, and the real arm is solved at every sample. The asked line starts at the real tip and runs
along the asked direction; printed: the real tip's largest distance from that segment and its end
point's distance from the asked end.

Then wall_inspection's conduit (missions/wall_inspection.yaml: standoff 20 mm, depth 45 mm) on
the calibrated profile, approach planned on constant curvature (what the plan did before: the
straight arm at tilt 90, extend 20 mm, insert 45 mm along the tip tangent, which the calibrated
model cannot follow, so the controller falls back to the constant-curvature line) and on the
calibrated model (:func:`~tiltx_mission.mission.approach_calibrated.plan_calibrated_hover`: the
hover pose's bend, then the extend and the insert along the calibrated line into the conduit):
the real tip's distance from the conduit's axis at the end of the insertion and its depth past
the mouth, in the frame of the planned hover point (the vehicle exactly there), on two arms: the
one above (parameters unknown to the calibration) and the shipped sim arm with its own model as
the calibrated profile (what ``run --sim-mocap`` measures against a calibrated profile).

    nice .venv/bin/python benchmarks/bench_insertion.py
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tiltx_mission.analysis.calibration import calibrated_profile, fit, synthesize_exp1
from tiltx_mission.kinematics import ArmModel
from tiltx_mission.kinematics.insertion import InsertionLine, plan_insertion
from tiltx_mission.kinematics.physical import PhysicalArm, mechanics_from_sim, tolerances_from_sim
from tiltx_mission.kinematics.tip import TipSolver
from tiltx_mission.mission.approach import HoverPlan, plan_hover
from tiltx_mission.mission.approach_calibrated import direction_u, plan_calibrated_hover
from tiltx_mission.mission.plan import load_mission
from tiltx_mission.profile import HardwareProfile, default_profile

SAMPLES = 120


@dataclass(frozen=True)
class Case:
    name: str
    start: tuple[float, float, float, float]  # tilt deg, extension mm, kappa 1/m, phi deg
    distance_mm: float
    direction_u: tuple[float, float, float] | None  # None: the tip tangent of the model in use

    @property
    def config(self) -> tuple[float, float, float, float]:
        a, b, k, p = self.start
        return (math.radians(a), b * 1e-3, k, math.radians(p))


CASES = [
    Case("conduit ahead: tilt 90, straight, horizontal", (90, 20, 0.0, 0), 45, (1.0, 0.0, 0.0)),
    Case("tilt 90, bent up, horizontal", (90, 20, 4.0, 0), 40, (1.0, 0.0, 0.0)),
    Case("tilt 60, bent sideways, horizontal", (60, 20, 3.0, 90), 30, (1.0, 0.0, 0.0)),
    Case("tilt 0, bent, along the tip tangent", (0, 30, 4.0, 30), 30, None),
    Case("tilt 0, straight, down", (0, 10, 0.0, 0), 40, (0.0, 0.0, -1.0)),
    Case("tilt 30, bent, along the tip tangent", (30, 20, 5.0, 115), 25, None),
]


def make_truth(profile: HardwareProfile) -> PhysicalArm:
    mech = replace(mechanics_from_sim(profile.sim_arm), links=20, ei=2.6e-3, tendon_ea=380.0, friction=0.1)
    return PhysicalArm(profile, mech, tolerances_from_sim(profile.sim_arm))


def calibrate(truth: PhysicalArm, profile: HardwareProfile) -> HardwareProfile:
    data = synthesize_exp1(truth, ArmModel(profile), repeats=1, noise_m=0.2e-3, seed=5)
    return calibrated_profile(profile, fit(data, profile))


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    out: np.ndarray = np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)
    return out


def cc_line(model: ArmModel, start: tuple[float, ...], distance: float, direction: np.ndarray | None) -> tuple[
    np.ndarray, np.ndarray
]:  # fmt: skip
    """The constant-curvature controller's configurations along its line (IK at fixed tilt) and
    the direction it was asked."""
    t = np.asarray(model.fk(*start), dtype=float)
    p0, tangent = t[:3, 3], t[:3, 2]
    d = tangent if direction is None else direction
    ss = np.linspace(0.0, 1.0, SAMPLES + 1)
    pts = p0[None] + ss[:, None] * distance * d[None]
    sol = model.ik(pts, frame="U", tilt_rad=start[0], raise_unreachable=False)
    if float(np.max(sol.error_m)) > 1e-3:
        raise ValueError(f"constant curvature leaves its workspace ({float(np.max(sol.error_m)) * 1e3:.1f} mm)")
    q = np.stack([np.full(len(ss), start[0]), sol.extension_m, sol.kappa_per_m, sol.phi_rad], axis=-1)
    q[0] = start
    return q, d


def real_deviation(truth: PhysicalArm, model: ArmModel, configs: np.ndarray, d: np.ndarray, distance: float) -> tuple[
    float, float
]:  # fmt: skip
    st = truth.solve(model.config_to_motors(configs[:, 0], configs[:, 1], configs[:, 2], configs[:, 3]))
    real = st.tip_u
    a = real[0]
    b = a + distance * d
    return float(segment_distance(real, a, b).max()), float(np.linalg.norm(real[-1] - b))


def run_case(case: Case, truth: PhysicalArm, shipped: HardwareProfile, cal: HardwareProfile) -> dict[str, object]:
    dist = case.distance_mm * 1e-3
    direction = None if case.direction_u is None else np.asarray(case.direction_u, dtype=float)
    row: dict[str, object] = {"case": case.name}
    m_cc = ArmModel(shipped)
    try:
        q_cc, d_cc = cc_line(m_cc, case.config, dist, direction)
        row["cc"] = real_deviation(truth, m_cc, q_cc, d_cc, dist)
    except ValueError as e:
        row["cc"] = str(e)
    m_cal = ArmModel(cal)  # the identified geometry in the actuator map, the constant-curvature line
    try:
        q_cg, d_cg = cc_line(m_cal, case.config, dist, direction)
        row["cc_cal"] = real_deviation(truth, m_cal, q_cg, d_cg, dist)
    except ValueError as e:
        row["cc_cal"] = str(e)
    solver = TipSolver(cal)
    t = time.perf_counter()
    line: InsertionLine = plan_insertion(solver, case.config, dist, direction)
    row["plan_s"] = time.perf_counter() - t
    if line.ok:
        q = line.at(np.linspace(0.0, 1.0, SAMPLES + 1))
        row["cal"] = real_deviation(truth, solver.model, q, line.direction_u, dist)
        row["knots"] = len(line.configs)
    else:
        row["cal"] = f"fallback to constant curvature: {line.reason}"
    return row


WALL = Path(__file__).resolve().parents[1] / "missions" / "wall_inspection.yaml"


def conduit_insertion(
    truth: PhysicalArm, cal: HardwareProfile, calibrated_approach: bool
) -> tuple[float, float, HoverPlan]:
    """(the real tip's distance from the conduit axis, its depth past the mouth (m), the hover
    plan) at the end of wall_inspection's insertion on the calibrated profile ``cal``."""
    tgt = load_mission(WALL).mission.targets["conduit"]  # (the shipped profile: the file's own check)
    d_u, _ = direction_u(tgt)
    standoff, depth = tgt.standoff_mm * 1e-3, tgt.depth_mm * 1e-3
    solver = TipSolver(cal)
    model = solver.model
    if calibrated_approach:
        hp = plan_calibrated_hover(tgt, cal, solver)
        assert hp.model == "physical", hp.reason
        mouth = np.asarray(hp.tip_at_hover_u_m) + standoff * d_u
        q = np.asarray(hp.arm_config)
        for dist in (standoff, depth):  # the extend, then the insert: the calibrated lines
            line = plan_insertion(solver, q, dist, d_u)
            assert line.ok, line.reason
            q = line.goal
    else:
        hp = plan_hover(tgt, cal, model)
        mouth = np.asarray(model.tip_position_u(hp.tilt_rad, hp.extension_at_hover_m, 0.0, 0.0)) + standoff * d_u
        q = np.array([hp.tilt_rad, hp.extension_at_hover_m + standoff, 0.0, 0.0])  # the extend: straight
        line = plan_insertion(solver, q, depth, None)  # the insert along the calibrated tip tangent
        if line.ok:
            q = line.goal
        else:  # the controller's fallback: the constant-curvature line along its tangent
            q_cc, _ = cc_line(model, tuple(q), depth, None)
            q = q_cc[-1]
    real = truth.solve(model.config_to_motors(*q)[None]).tip_u[0]
    v = real - mouth
    along = float(v @ d_u)
    return float(np.linalg.norm(v - along * d_u)), along, hp


def main() -> None:
    shipped = default_profile()
    truth = make_truth(shipped)
    t = time.perf_counter()
    cal = calibrate(truth, shipped)
    print(f"calibration (one-repeat Exp 1 of the simulated arm): {time.perf_counter() - t:.1f} s")
    print()
    print("real tip off the asked line (max distance from the segment / end point from the asked end), mm")
    print(
        "| case | distance | constant curvature (shipped profile) | CC line, calibrated geometry | calibrated model | knots | planning |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    worst_cal = 0.0
    for case in CASES:
        r = run_case(case, truth, shipped, cal)

        def fmt(v: object) -> str:
            if isinstance(v, tuple):
                return f"{v[0] * 1e3:.2f} / {v[1] * 1e3:.2f}"
            m = re.search(r"beyond ([\d.]+ of [\d.]+ mm)", str(v))
            return f"fallback to CC (the model follows the line {m.group(1)})" if m else str(v)

        if isinstance(r["cal"], tuple):
            worst_cal = max(worst_cal, r["cal"][0])
        print(
            f"| {case.name} | {case.distance_mm:g} mm | {fmt(r['cc'])} | {fmt(r['cc_cal'])} | {fmt(r['cal'])} "
            f"| {r.get('knots', '-')} "
            f"| {float(r['plan_s']):.2f} s |"  # type: ignore[arg-type]
        )
    print()
    print(f"worst calibrated deviation {worst_cal * 1e3:.2f} mm")
    print()
    print("wall_inspection's conduit on the calibrated profile: the real tip at the end of the insertion, off the")
    print("conduit's axis / depth past the mouth (45 mm asked), mm, in the planned hover frame")
    print(
        "| arm (calibrated profile) | approach on constant curvature | approach on the calibrated model "
        "| propeller-to-wall CC / calibrated | tip tangent at hover | planning (hover, both lines) |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    own = shipped.model_copy(update={"name": "shipped-arm-model", "calibrated": True})
    for label, arm, prof in (
        ("parameters unknown to the calibration (fit on Exp 1)", truth, cal),
        ("the shipped sim arm (its own model)", PhysicalArm(shipped), own),
    ):
        off_cc, along_cc, hp_cc = conduit_insertion(arm, prof, calibrated_approach=False)
        t = time.perf_counter()
        off_cal, along_cal, hp = conduit_insertion(arm, prof, calibrated_approach=True)
        dt = time.perf_counter() - t
        print(
            f"| {label} | {off_cc * 1e3:.1f} / {along_cc * 1e3:.1f} | {off_cal * 1e3:.2f} / {along_cal * 1e3:.2f} "
            f"| {hp_cc.clearance_m * 1e3:.0f} / {hp.clearance_m * 1e3:.0f} mm "
            f"| {math.degrees(hp.tangent_error_rad or 0.0):.1f} deg off (kappa {hp.kappa_per_m:.2f} 1/m) | {dt:.1f} s |"
        )


if __name__ == "__main__":
    main()
