"""Mission → plan: the flat list of steps the executor runs, resolved to SI, checked, estimated.

``load_mission(path)`` reads a mission file, validates it against the schema (file:line:col
messages), loads its hardware profile, and compiles it: repeat blocks are expanded, each
manipulator step is resolved to a target configuration (tilt, extension, κ, φ) by following the
arm's state through the plan, approach targets get their hover point, and every problem —
values outside the profile, unreachable targets, step orders that cannot work — is reported with
the place in the file. ``MissionError`` carries all problems at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from tiltx_mission.errors import ConfigError, LimitError
from tiltx_mission.kinematics import FRD_FROM_U, ArmModel, quaternion_from_matrix, sample_grid
from tiltx_mission.messages import ArmConfig
from tiltx_mission.mission import schema as S
from tiltx_mission.mission.approach import HoverPlan, plan_hover, yaw_rotation
from tiltx_mission.mission.ground import lowest, sweep
from tiltx_mission.mission.plan_calibrated import CalibratedPlanning
from tiltx_mission.profile import HardwareProfile, load_profile
from tiltx_mission.yamlio import format_loc, parse_yaml, position_of, read_yaml_text, validate_data


class MissionError(ConfigError):
    """A mission file that cannot be flown; ``problems`` lists every problem, one line each."""


@dataclass(frozen=True)
class ArmGoal:
    tilt_rad: float
    extension_m: float
    kappa_per_m: float
    phi_rad: float

    def msg(self) -> ArmConfig:
        return ArmConfig(
            tilt_rad=self.tilt_rad, extension_m=self.extension_m, kappa_per_m=self.kappa_per_m, phi_rad=self.phi_rad
        )

    def distance_time_s(self, other: ArmGoal, profile: HardwareProfile) -> float:
        lim = profile.limits
        axes = [
            (
                abs(self.tilt_rad - other.tilt_rad),
                math.radians(lim.tilt_speed_deg_s),
                math.radians(lim.tilt_accel_deg_s2),
            ),
            (
                abs(self.extension_m - other.extension_m),
                lim.extension_speed_mm_s / 1e3,
                lim.extension_accel_mm_s2 / 1e3,
            ),
            (abs(self.kappa_per_m - other.kappa_per_m), lim.curvature_rate_per_m_s, lim.curvature_accel_per_m_s2),
            (
                abs(_wrap(self.phi_rad - other.phi_rad)),
                math.radians(lim.phi_rate_deg_s),
                math.radians(lim.phi_accel_deg_s2),
            ),
        ]
        return max(trapezoid_time(d, v, a) for d, v, a in axes)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def trapezoid_time(distance: float, v_max: float, a_max: float) -> float:
    """Duration of a rest-to-rest trapezoidal (or triangular) profile."""
    if distance <= 0:
        return 0.0
    if distance >= v_max * v_max / a_max:
        return distance / v_max + v_max / a_max
    return 2.0 * math.sqrt(distance / a_max)


@dataclass(frozen=True)
class SamplePoint:
    slice: int
    point_id: str
    goal: ArmGoal
    tip_position_u_m: tuple[float, float, float]
    tip_q_u: tuple[float, float, float, float]
    tendon_deltas_m: tuple[float, float, float]


@dataclass(frozen=True)
class PlanStep:
    index: int
    kind: str
    label: str
    step: Any  # the schema model
    loc: tuple[int | str, ...]  # where in the file
    timeout_s: float
    estimate_s: float
    goal: ArmGoal | None = None  # arm configuration at the end of a manipulator step
    hover: HoverPlan | None = None
    target_ned_m: tuple[float, float, float] | None = None  # goto/approach/hold target
    yaw_rad: float | None = None
    insert_distance_m: float | None = None
    insert_direction_u: tuple[float, float, float] | None = None
    insert_line: Any = field(default=None, compare=False, repr=False)
    """on a calibrated profile, the insertion's calibrated line planned with the plan (a
    :class:`~tiltx_mission.manipulator.insertion.PlannedLine`): the controller runs it"""
    samples: tuple[SamplePoint, ...] = ()
    repeat_index: tuple[int, ...] = ()


@dataclass
class Plan:
    mission: S.Mission
    profile: HardwareProfile
    source: str
    steps: list[PlanStep] = field(default_factory=list)
    arm_model: ArmModel | None = field(default=None, compare=False, repr=False)
    """the compiler's arm model of ``profile``, its stowed configuration computed (on a
    calibrated profile that is statics: the run's controller takes this model, not a new one)"""

    @property
    def estimate_s(self) -> float:
        return sum(s.estimate_s for s in self.steps)

    @property
    def manipulates(self) -> bool:
        return any(s.kind in S.MANIPULATOR_STEPS for s in self.steps)


DEFAULT_TIMEOUT_S = {
    "preflight": 60.0,
    "arm": 15.0,
    "takeoff": 60.0,
    "hold": 60.0,
    "land": 120.0,
    "return_to_launch": 300.0,
    "confirm": 3600.0,
    "throttle": 30.0,
    "await_pilot": 600.0,
    "pilot_hold": 300.0,
    "await_landing": 600.0,
}

HORIZONTAL_SPEED_M_S = 2.0  # for estimates; the vehicle's own limit applies in flight
VERTICAL_SPEED_M_S = 1.0


class _Compiler:
    def __init__(self, mission: S.Mission, raw: Any, source: str, profile: HardwareProfile) -> None:
        self.m = mission
        self.raw = raw
        self.source = source
        self.profile = profile
        self.model = ArmModel(profile)
        self.problems: list[str] = []
        self.steps: list[PlanStep] = []
        st = self.model.stowed
        self.arm = ArmGoal(float(st.tilt_rad), float(st.extension_m), float(st.kappa_per_m), float(st.phi_rad))
        self.before_insert: list[ArmGoal] = []
        self.in_air = False
        self.armed = False
        self.holding = False  # a hold step since the last position change
        self.position = np.zeros(3)
        self.last_hover: HoverPlan | None = None
        self.piloted = mission.vehicle.control == "pilot"
        self.confirmed = False  # piloted: a confirm since the last pilot_hold
        self.cal = CalibratedPlanning(self)  # hover plans; the calibrated model's side

    # -- reporting
    def where(self, loc: tuple[int | str, ...]) -> str:
        pos = position_of(self.raw, list(loc))
        return f"{self.source}:{pos[0]}:{pos[1]}" if pos else self.source

    def problem(self, loc: tuple[int | str, ...], msg: str) -> None:
        self.problems.append(f"{self.where(loc)}: {format_loc(loc)}: {msg}")

    # -- checks
    def check_goal(self, loc: tuple[int | str, ...], goal: ArmGoal, what: str) -> bool:
        v = self.model.limit_violations(goal.tilt_rad, goal.extension_m, goal.kappa_per_m, goal.phi_rad)
        for text in v:
            self.problem(loc, f"{what}: {text}")
        return not v

    def hub_height_m(self, worst: bool = True) -> float:
        """The hub above the ground now (the planned position; ``worst``: lower by what the
        failsafe lets the vehicle drift while manipulating)."""
        h = self.profile.airframe.gear_height_m - float(self.position[2])
        if worst and self.in_air:  # the drift rule's tolerance (it falls back on the hold tolerance)
            h -= self.m.failsafe.drift_tolerance_m or self.m.vehicle.hold_tolerance_m
        return h

    def check_ground(self, loc: tuple[int | str, ...], configs: np.ndarray, what: str) -> None:
        """The tip clears the ground by ``airframe.min_ground_clearance_mm`` at every configuration
        (N, 4) with the hub where the vehicle is now (a flying mission only: the bench has its rig)."""
        if not self.m.flies:
            return
        af = self.profile.airframe
        hub = self.hub_height_m()
        physical = self.cal.solver.physical_tip if self.cal.on else None
        h, cfg, by = lowest(self.model, configs, hub, physical)
        if h >= af.min_ground_clearance_m:
            return
        where = "on the ground" if not self.in_air else f"at {hub:.2f} m of hub height (drift included)"
        model = " on the calibrated model (the sagging arm)" if by == "physical" else ""
        msg = (
            f"{what}: the arm's tip would come to {h * 1000:.0f} mm above the ground{model} {where} "
            f"(tilt {math.degrees(cfg[0]):.0f} deg, extension {cfg[1] * 1000:.0f} mm; airframe.gear_height_mm "
            f"{af.gear_height_mm:g}, min_ground_clearance_mm {af.min_ground_clearance_mm:g})"
        )
        if not self.in_air:
            t = self.model.clearing_tilt_rad(af.gear_height_m, af.min_ground_clearance_m, physical)
            msg += (
                f"; a stow at tilt {math.degrees(t):.0f} deg or more would clear it (geometry.stow_tilt_deg, "
                "or leave it unset: the stow is then chosen to clear the ground)"
                if t is not None
                else "; no tilt clears it: the landing gear is too short for the arm"
            )
        self.problem(loc, msg)

    def arm_vec(self, g: ArmGoal | None = None) -> list[float]:
        g = g or self.arm
        return [g.tilt_rad, g.extension_m, g.kappa_per_m, g.phi_rad]

    def stow_vec(self) -> list[float]:
        st = self.model.stowed
        return [float(st.tilt_rad), float(st.extension_m), float(st.kappa_per_m), float(st.phi_rad)]

    def check_pose_and_retract(self, loc: tuple[int | str, ...], what: str, path_from: ArmGoal | None = None) -> None:
        """The path to the arm's pose now (from ``path_from``) and the failsafe's retract sweep
        from it to stow clear the ground where the vehicle is."""
        here = self.arm_vec()
        cfgs = [sweep(here, self.stow_vec())]
        if path_from is not None:
            cfgs.append(sweep(self.arm_vec(path_from), here))
        self.check_ground(loc, np.concatenate(cfgs), what)

    def gate_manipulation(self, loc: tuple[int | str, ...], kind: str) -> None:
        if not self.m.flies:
            return
        if self.in_air:
            if self.piloted and not self.confirmed and kind not in ("stow", "retract"):
                self.problem(
                    loc,
                    f"'{kind}' in piloted flight must follow a 'confirm' after the 'pilot_hold' (the arm moves "
                    "only while the pilot's hover is stable and after the operator's confirm)",
                )
            if not self.holding:
                self.problem(
                    loc,
                    f"'{kind}' in flight must follow a 'hold' step after the last goto/approach/takeoff "
                    "(the arm only moves while the vehicle holds stable)",
                )
        elif not self.m.manipulate_on_ground and kind not in ("stow", "retract"):
            self.problem(
                loc,
                f"'{kind}' moves the arm while the vehicle is on the ground, but this mission flies "
                "(move it after takeoff and a hold, or set manipulate_on_ground: true)",
            )

    # -- compile
    def run(self) -> list[PlanStep]:
        if self.m.bench is not None and self.m.flies:
            self.problem(("flies",), "a bench mission must set flies: false (the vehicle is locked on the bench)")
        for name, tgt in self.m.targets.items():
            hp = self.cal.hover(name, tgt)
            for p in hp.problems(self.profile):
                self.problem(("targets", name), f"target '{name}' cannot be reached from a safe distance: {p}")
        self.walk(self.m.steps, ("steps",), ())
        if self.piloted and not self.m.flies:
            self.problem(("vehicle", "control"), "a piloted mission (vehicle.control: pilot) must fly (flies: true)")
        if self.m.flies and (self.in_air or self.armed):
            last = ("steps", len(self.m.steps) - 1)
            end = "'await_landing'" if self.piloted else "'land' or 'return_to_launch'"
            self.problem(last, f"the mission ends with the vehicle in the air: finish with {end}")
        if self.m.flies and not self.arm_is_stowed() and self.steps:
            pass  # landing with the arm out is caught at the land step
        self.check_throttle_confirmations()
        return self.steps

    def hover_point(self, loc: tuple[int | str, ...], name: str) -> HoverPlan | None:
        """The hover point in front of target ``name`` (an ``approach``, a piloted ``pilot_hold``),
        noted as approached and as the last hover; None, and a problem at ``loc``, for an unknown
        target."""
        tgt = self.m.targets.get(name)
        if tgt is None:
            self.problem((*loc, "target"), f"unknown target '{name}' (defined: {sorted(self.m.targets) or 'none'})")
            return None
        hp = self.cal.hover(name, tgt)
        self.cal.approached(name, hp)
        self.last_hover = hp
        return hp

    def arm_is_stowed(self) -> bool:
        st = self.model.stowed
        return (
            abs(self.arm.tilt_rad - float(st.tilt_rad)) < 1e-9
            and abs(self.arm.extension_m - float(st.extension_m)) < 1e-9
            and abs(self.arm.kappa_per_m) < 1e-9
        )

    def walk(self, steps: list[Any], loc: tuple[int | str, ...], rep: tuple[int, ...]) -> None:
        for i, step in enumerate(steps):
            here = (*loc, i)
            if isinstance(step, S.Repeat):
                for k in range(step.times):
                    self.walk(step.steps, (*here, "steps"), (*rep, k + 1))
                continue
            self.add(step, here, rep)

    def add(self, step: Any, loc: tuple[int | str, ...], rep: tuple[int, ...]) -> None:
        kind = step.do
        p = self.profile
        v = self.m.vehicle
        est = 0.0
        extra: dict[str, Any] = {}
        label = step.label or kind.replace("_", " ")
        if rep:
            label += " (" + ", ".join(f"#{r}" for r in rep) + ")"

        if kind in S.VEHICLE_FLIGHT_STEPS and not self.m.flies:
            self.problem(loc, f"'{kind}' needs a flying mission, but this mission has flies: false")
        if self.piloted and kind in S.VEHICLE_COMMAND_STEPS:
            self.problem(
                (*loc, "do"),
                f"'{kind}' commands the vehicle, but this mission is piloted (vehicle.control: pilot): the pilot "
                "flies it and the mission sends no vehicle command (use await_pilot, pilot_hold, await_landing)",
            )
            return
        if not self.piloted and kind in S.PILOT_STEPS:
            self.problem(
                (*loc, "do"), f"'{kind}' is a step of piloted flight: it needs vehicle.control: pilot in the mission"
            )
            return
        if kind == "preflight":
            est = 3.0
        elif kind == "arm":
            if self.in_air:
                self.problem(loc, "'arm' while already in the air")
            self.armed = True
            est = 2.0
        elif kind == "takeoff":
            if self.m.flies and not self.armed:
                self.problem(loc, "'takeoff' before 'arm'")
            if self.m.flies and not self.arm_is_stowed():
                self.problem(loc, "'takeoff' with the arm out: stow it first (the arm hangs below the landing gear)")
            self.check_ground(loc, np.array([self.arm_vec()]), "'takeoff'")
            alt = step.altitude_m or v.takeoff_altitude_m
            self.position = np.array([0.0, 0.0, -alt])
            self.in_air, self.holding = True, False
            est = alt / VERTICAL_SPEED_M_S + 4.0
            extra["target_ned_m"] = (0.0, 0.0, -alt)
        elif kind in ("goto", "approach"):
            if self.m.flies and not self.in_air:
                self.problem(loc, f"'{kind}' before 'takeoff'")
            if kind == "goto":
                target = np.array([step.north_m, step.east_m, step.down_m])
                yaw = math.radians(step.yaw_deg)
                self.cal.left()
                if -step.down_m < v.min_altitude_m:
                    self.problem(
                        (*loc, "down_m"),
                        f"{-step.down_m:.2f} m above home is below vehicle.min_altitude_m ({v.min_altitude_m} m)",
                    )
            else:
                hp = self.hover_point(loc, step.target)
                if hp is None:
                    return
                extra["hover"] = hp
                target = np.array(hp.position_ned_m)
                yaw = hp.yaw_rad
                if -target[2] < v.min_altitude_m:
                    self.problem(
                        (*loc, "target"),
                        f"the hover point is {-target[2]:.2f} m above home, below vehicle.min_altitude_m ({v.min_altitude_m} m)",
                    )
            if self.m.flies and not self.arm_is_stowed() and float(np.linalg.norm(target - self.position)) > 0.5:
                self.problem(
                    loc,
                    f"'{kind}' flies {np.linalg.norm(target - self.position):.1f} m with the arm out: stow or retract it first",
                )
            est = float(np.linalg.norm(target[:2] - self.position[:2])) / HORIZONTAL_SPEED_M_S
            est += abs(target[2] - self.position[2]) / VERTICAL_SPEED_M_S + 3.0
            self.position = target
            if not self.arm_is_stowed():
                self.check_pose_and_retract(loc, f"'{kind}' with the arm out")
            self.holding = False
            extra["target_ned_m"] = tuple(float(x) for x in target)
            extra["yaw_rad"] = yaw
        elif kind == "hold":
            if self.m.flies and not self.in_air:
                self.problem(loc, "'hold' before 'takeoff'")
            self.holding = True
            est = (step.stable_s if step.stable_s is not None else v.hold_stable_s) + 1.0
            extra["target_ned_m"] = tuple(float(x) for x in self.position)
        elif kind in ("tilt", "extend", "bend", "tip_target", "stow", "retract", "insert"):
            self.gate_manipulation(loc, kind)
            new = self.arm
            if kind == "tilt":
                new = replace(self.arm, tilt_rad=math.radians(step.tilt_deg))
                new = self.cal.tilt_goal(self.arm, new.tilt_rad) or new  # the hover pose
                where = (*loc, "tilt_deg")
            elif kind == "extend":
                new = replace(self.arm, extension_m=step.extension_mm / 1000.0)
                where = (*loc, "extension_mm")
                on_line = self.cal.extend_line(where, self.arm, new.extension_m)
                planned_e = self.cal.take_planned()  # (a line that falls back leaves a plain extend)
                if on_line is not None:  # along the calibrated approach line (run as an insertion)
                    dist_e, d_line, line_e = on_line
                    new = self.arm if line_e is None else ArmGoal(*(float(x) for x in line_e.goal))
                    if line_e is not None:
                        self.check_ground(where, line_e.configs, "'extend' (the calibrated model's line)")
                        extra["insert_distance_m"], extra["insert_direction_u"] = dist_e, d_line
                        extra["insert_line"] = planned_e
            elif kind == "bend":
                new = replace(self.arm, kappa_per_m=step.kappa_per_m, phi_rad=math.radians(step.phi_deg))
                where = (*loc, "kappa_per_m")
            elif kind == "tip_target":
                where = (*loc, "point_u_mm" if step.point_u_mm is not None else "target")
                goal = self.resolve_tip_target(step, where)
                if goal is None:
                    return
                new = goal
            elif kind == "stow":
                st = self.model.stowed
                new = ArmGoal(float(st.tilt_rad), float(st.extension_m), float(st.kappa_per_m), float(st.phi_rad))
                self.before_insert.clear()
                where = loc
            elif kind == "retract":
                where = loc
                back = self.cal.retract_goal(self.arm, self.before_insert)
                if back is not None:
                    new = back
                elif self.before_insert:
                    new = self.before_insert.pop()
                else:
                    new = replace(self.arm, kappa_per_m=0.0, extension_m=p.geometry.extension_range_m[0])
            else:  # insert
                where = (*loc, "distance_mm")
                dist = step.distance_mm / 1000.0 if step.distance_mm is not None else None
                direction_u: tuple[float, float, float] | None = None
                if step.target is not None:
                    tgt = self.m.targets.get(step.target)
                    if tgt is None:
                        self.problem((*loc, "target"), f"unknown target '{step.target}'")
                        return
                    if dist is None:
                        dist = (tgt.standoff_mm + tgt.depth_mm) / 1000.0
                    # the target's direction in {U}, the vehicle facing it from the approach's hover point
                    d_ned = np.asarray(tgt.direction_ned, dtype=float)
                    d_u = FRD_FROM_U @ (yaw_rotation(plan_hover(tgt, p, self.model).yaw_rad).T @ d_ned)
                    d_u = d_u / np.linalg.norm(d_u)
                    direction_u = (float(d_u[0]), float(d_u[1]), float(d_u[2]))
                direction_u = self.cal.line_direction(self.arm, step.target) or direction_u
                if direction_u is not None:
                    extra["insert_direction_u"] = direction_u
                if dist is None:
                    if self.last_hover is None:
                        self.problem(loc, "'insert' needs distance_mm (or a target, or an earlier approach)")
                        return
                    dist = self.last_hover.insert_distance_m
                line = self.calibrated_insertion(where, dist, direction_u)
                if line is None and abs(self.arm.kappa_per_m) > 1e-9:
                    self.problem(
                        loc,
                        "'insert' needs a straight arm (kappa 0): the insertion extends the telescope along the tip axis",
                    )
                new = replace(self.arm, extension_m=self.arm.extension_m + dist)
                if line is not None:
                    new = ArmGoal(*(float(x) for x in line.goal))
                    self.check_ground(where, line.configs, "'insert' (the calibrated model's line)")
                self.cal.inserted(dist, line)
                extra["insert_distance_m"] = dist
                extra["insert_line"] = self.cal.take_planned()
                self.before_insert.append(self.arm)
            self.cal.after(new)
            if not self.check_goal(where, new, f"'{kind}'"):
                return
            est = self.arm.distance_time_s(new, p) + 0.5
            old, self.arm = self.arm, new
            # (a stow's or retract's path leads back along what the failsafe retract from the pose
            # before was already judged on)
            self.check_pose_and_retract(
                where,
                f"'{kind}' (its move and the failsafe's retract from it)",
                None if kind in ("stow", "retract") else old,
            )
            extra["goal"] = new
        elif kind == "sample_grid":
            self.gate_manipulation(loc, kind)
            tilt = math.radians(step.tilt_deg)
            ext = step.extension_mm / 1000.0
            base = ArmGoal(tilt, ext, 0.0, 0.0)
            if not self.check_goal(loc, base, "'sample_grid'"):
                return
            grid = sample_grid(self.model, tilt, ext)
            pts: list[SamplePoint] = []
            for s in grid:
                if int(s.slice) not in step.slices:
                    continue
                g = ArmGoal(tilt, ext, float(s.kappa_per_m), float(s.phi_rad))
                if not self.check_goal(loc, g, f"'sample_grid' point {s.point_id}"):
                    return
                tip = np.asarray(s.tip_position_u, dtype=float).reshape(3)
                q = np.asarray(quaternion_from_matrix(s.pose_u[:3, :3]), dtype=float).reshape(4)
                dl = np.asarray(s.tendon_deltas_m, dtype=float).reshape(3)
                pts.append(
                    SamplePoint(
                        slice=int(s.slice),
                        point_id=str(s.point_id),
                        goal=g,
                        tip_position_u_m=(float(tip[0]), float(tip[1]), float(tip[2])),
                        tip_q_u=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                        tendon_deltas_m=(float(dl[0]), float(dl[1]), float(dl[2])),
                    )
                )
            if not pts:
                self.problem((*loc, "slices"), "no sample points selected")
                return
            prev = replace(self.arm, tilt_rad=tilt, extension_m=ext)
            self.cal.after(prev)  # off the approach line
            est = self.arm.distance_time_s(prev, p)
            for pt in pts:
                est += prev.distance_time_s(pt.goal, p) + step.hold_point_s
                prev = pt.goal
            self.arm = ArmGoal(tilt, ext, 0.0, 0.0)
            est += prev.distance_time_s(self.arm, p)
            extra["samples"] = tuple(pts)
            extra["goal"] = self.arm
        elif kind == "await_pilot":
            if self.in_air:
                self.problem(loc, "'await_pilot' while the pilot already flies (one per flight)")
            # the pilot takes off and hovers at about the takeoff altitude: the ground checks use it
            self.position = np.array([0.0, 0.0, -v.takeoff_altitude_m])
            self.in_air = self.armed = True
            self.holding = False
            est = 30.0
        elif kind == "pilot_hold":
            if not self.in_air:
                self.problem(loc, "'pilot_hold' before 'await_pilot'")
            if step.target is not None:
                hp = self.hover_point(loc, step.target)
                if hp is None:
                    return
                target = np.array(hp.position_ned_m)
                if not self.arm_is_stowed() and float(np.linalg.norm(target - self.position)) > 0.5:
                    self.problem(loc, "'pilot_hold' guides the pilot to a new hover point with the arm out: stow first")
                if -target[2] < v.min_altitude_m:
                    self.problem(
                        (*loc, "target"),
                        f"the hover point is {-target[2]:.2f} m above home, below vehicle.min_altitude_m ({v.min_altitude_m} m)",
                    )
                self.position = target
                extra.update(hover=hp, target_ned_m=tuple(float(x) for x in target), yaw_rad=hp.yaw_rad)
                if not self.arm_is_stowed():
                    self.check_pose_and_retract(loc, "'pilot_hold' with the arm out")
            else:
                self.cal.left()
            self.holding, self.confirmed = True, False
            est = (step.stable_s if step.stable_s is not None else v.hold_stable_s) + 10.0
        elif kind == "await_landing":
            if not self.in_air:
                self.problem(loc, "'await_landing' while not in the air")
            if not self.arm_is_stowed():
                self.problem(loc, "'await_landing' with the arm out: stow or retract it first")
            est = -self.position[2] / 0.7 + 10.0
            self.in_air = self.armed = self.holding = False
            self.position = np.array([self.position[0], self.position[1], 0.0])
        elif kind == "dwell":
            est = step.duration_s
        elif kind == "confirm":
            self.confirmed = True
            est = 0.0
        elif kind == "land":
            if self.m.flies and not self.in_air:
                self.problem(loc, "'land' while not in the air")
            if self.m.flies and not self.arm_is_stowed():
                self.problem(loc, "'land' with the arm out: stow or retract it first")
            est = -self.position[2] / 0.7 + 5.0
            self.in_air = self.armed = self.holding = False
            self.position = np.array([self.position[0], self.position[1], 0.0])
            if self.arm_is_stowed():
                self.check_ground(loc, np.array([self.arm_vec()]), "'land'")
        elif kind == "return_to_launch":
            if self.m.flies and not self.in_air:
                self.problem(loc, "'return_to_launch' while not in the air")
            if self.m.flies and not self.arm_is_stowed():
                self.problem(loc, "'return_to_launch' with the arm out: stow or retract it first")
            est = float(np.linalg.norm(self.position[:2])) / HORIZONTAL_SPEED_M_S + 10.0 - self.position[2] / 0.7
            self.in_air = self.armed = self.holding = False
            self.position = np.zeros(3)
            if self.arm_is_stowed():
                self.check_ground(loc, np.array([self.arm_vec()]), "'return_to_launch'")
        elif kind == "throttle":
            if self.m.bench is None:
                self.problem(
                    loc,
                    "'throttle' spins the propellers: it is refused unless the mission has a bench: section (vehicle locked on a bench)",
                )
            est = 2.0
        index = len(self.steps)
        timeout = step.timeout_s or DEFAULT_TIMEOUT_S.get(kind) or max(30.0, 3.0 * est + 10.0)
        self.steps.append(
            PlanStep(index, kind, label, step, loc, float(timeout), float(est), repeat_index=rep, **extra)
        )

    def calibrated_insertion(
        self, where: tuple[int | str, ...], dist: float, direction_u: tuple[float, float, float] | None = None
    ) -> Any:
        """The calibrated model's insertion line from the arm's goal now, or None (see
        :meth:`CalibratedPlanning.insertion`)."""
        return self.cal.insertion(where, dist, direction_u)

    def resolve_tip_target(self, step: S.TipTarget, where: tuple[int | str, ...]) -> ArmGoal | None:
        if step.point_u_mm is not None:
            point_u = np.asarray(step.point_u_mm, dtype=float) / 1000.0
        else:
            tgt = self.m.targets.get(step.target or "")
            if tgt is None:
                self.problem(where, f"unknown target '{step.target}'")
                return None
            if self.last_hover is None:
                self.problem(where, "a tip_target with a named target needs an earlier 'approach' to that target")
                return None
            hp = self.last_hover
            ext = hp.extension_at_hover_m
            point_u = np.asarray(self.model.tip_position_u(hp.tilt_rad, ext, 0.0, 0.0), dtype=float).reshape(3)
            if hp.tip_at_hover_u_m is not None:  # planned on the calibrated model: its tip at hover
                point_u = np.asarray(hp.tip_at_hover_u_m, dtype=float)
        tilt = math.radians(step.tilt_deg) if step.tilt_deg is not None else None
        if self.cal.on:  # the calibrated physical model lands the tip; constant curvature the start and fallback
            return self.cal.tip_target(point_u, tilt, where)
        try:
            sol = self.model.ik(point_u, frame="U", tilt_rad=tilt)
        except LimitError as exc:
            self.problem(where, f"tip target unreachable: {exc}")
            return None
        return ArmGoal(float(sol.tilt_rad), float(sol.extension_m), float(sol.kappa_per_m), float(sol.phi_rad))

    def check_throttle_confirmations(self) -> None:
        kinds = [s.kind for s in self.steps]
        for i, s in enumerate(self.steps):
            if s.kind != "throttle":
                continue
            if s.step.throttle > 0 and (i == 0 or kinds[i - 1] != "confirm"):
                self.problem(
                    s.loc,
                    "a 'throttle' step that spins the propellers must follow a 'confirm' step (operator confirmation before)",
                )
            if s.step.throttle == 0 and (i + 1 >= len(kinds) or kinds[i + 1] != "confirm"):
                self.problem(
                    s.loc,
                    "the 'throttle' step that stops the propellers must be followed by a 'confirm' step (operator confirmation after)",
                )


def resolve_profile(
    mission: S.Mission, mission_path: Path, raw: Any, source: str, override: str | Path | None
) -> HardwareProfile:
    if override is not None:
        return load_profile(override)
    if mission.profile in ("default", ""):
        return load_profile(None)
    path = Path(mission.profile)
    if not path.is_absolute():
        path = mission_path.parent / path
    try:
        return load_profile(path)
    except ConfigError as exc:
        pos = position_of(raw, ["profile"])
        where = f"{source}:{pos[0]}:{pos[1]}" if pos else source
        raise MissionError(f"{where}: profile: cannot load hardware profile: {exc}") from None


class MissionSource(NamedTuple):
    """A mission file read and validated, its profile loaded: what :func:`compile_mission` takes
    (the first four) and the file's ``text`` as it was parsed (the plan cache's key)."""

    mission: S.Mission
    raw: Any
    source: str
    profile: HardwareProfile
    text: str = ""


def compile_mission(mission: S.Mission, raw: Any, source: str, profile: HardwareProfile) -> Plan:
    c = _Compiler(mission, raw, source, profile)
    steps = c.run()
    if c.problems:
        raise MissionError(c.problems[0], c.problems)
    return Plan(mission=mission, profile=profile, source=source, steps=steps, arm_model=c.model)


def load_mission(path: str | Path, profile: str | Path | None = None) -> Plan:
    """Read, validate and compile a mission file. Raises :class:`MissionError` (all problems)."""
    src = read_mission(path, profile)
    return compile_mission(src.mission, src.raw, src.source, src.profile)


def read_mission(path: str | Path, profile: str | Path | None = None) -> MissionSource:
    """Read and validate a mission file and load its hardware profile, without compiling it
    (:func:`compile_mission` takes the result as its arguments; the plan cache keys on it).
    Raises :class:`MissionError`."""
    p = Path(path)
    text = read_yaml_text(p)
    raw = parse_yaml(text, str(p))
    if raw is None:
        raise MissionError(f"{p}: the file is empty")
    if not isinstance(raw, dict):
        pos = position_of(raw, [0] if isinstance(raw, list) and raw else []) or (1, 1)
        kind = "a list" if isinstance(raw, list) else f"a {type(raw).__name__}"
        raise MissionError(
            f"{p}:{pos[0]}:{pos[1]}: a mission file is a mapping with keys mission, steps, ... (got {kind})"
        )
    try:
        mission = validate_data(S.Mission, raw, str(p))
    except ConfigError as exc:
        raise MissionError(str(exc), exc.problems) from None
    prof = resolve_profile(mission, p, raw, str(p), profile)
    return MissionSource(mission, raw, str(p), prof, text)
