"""`tiltx-mission validate FILE...`: check mission files without running them."""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tiltx_mission.mission.schema import Mission


def _duration(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m} min {s:02d} s" if m else f"{s} s"


def tolerance_warnings(mission: Mission) -> list[str]:
    """Hold and drift tolerances of ``mission`` tighter than its positioning source holds
    (:data:`tiltx_mission.vehicle.hold.HOLD_ACCURACY_M`): such a hold may never settle, and
    a drift rule may fire on the estimate's own wander. One line each."""
    from tiltx_mission.mission.schema import Hold, Repeat
    from tiltx_mission.vehicle.hold import HOLD_ACCURACY_M

    if not mission.flies:
        return []
    source = mission.vehicle.positioning
    accuracy = HOLD_ACCURACY_M[source]
    found: list[tuple[str, float]] = [("vehicle.hold_tolerance_m", mission.vehicle.hold_tolerance_m)]
    if mission.failsafe.drift_tolerance_m is not None:
        found.append(("failsafe.drift_tolerance_m", mission.failsafe.drift_tolerance_m))

    def walk(steps: list[Any], where: str) -> None:
        for i, step in enumerate(steps):
            if isinstance(step, Hold) and step.tolerance_m is not None:
                found.append((f"{where}[{i}].tolerance_m", step.tolerance_m))
            elif isinstance(step, Repeat):
                walk(step.steps, f"{where}[{i}].steps")

    walk(list(mission.steps), "steps")
    return [
        f"{name} {value:g} m is tighter than a {source} vehicle holds (typically within {accuracy:g} m): "
        f"the hold may never settle; widen it or set vehicle.positioning (gps, rtk, mocap-vision)"
        for name, value in found
        if value < accuracy
    ]


def stow_note(plan: Any) -> str | None:
    """One line when the stow is not the arm straight down at ``tilt_min_deg``: the tilt the
    profile sets, or the one chosen because the tip would not clear the ground on the gear."""
    g, af = plan.profile.geometry, plan.profile.airframe
    from tiltx_mission.kinematics import ArmModel

    model = getattr(plan, "arm_model", None) or ArmModel(plan.profile)  # the plan's: its stow computed
    tilt_deg = math.degrees(model.stowed.tilt_rad)
    if abs(tilt_deg - g.tilt_min_deg) < 1e-6:
        return None
    if g.stow_tilt_deg is not None:
        return f"stow: tilt {tilt_deg:.0f} deg (geometry.stow_tilt_deg)"
    return (
        f"stow: tilt {tilt_deg:.0f} deg, chosen so that the tip clears the ground by "
        f"{af.min_ground_clearance_mm:g} mm on {af.gear_height_mm:g} mm of landing gear "
        f"(straight down at tilt {g.tilt_min_deg:g} deg it would not): the arm starts, lands and "
        "ends every failsafe there"
    )


def run(args: argparse.Namespace) -> int:
    from tiltx_mission.errors import ConfigError
    from tiltx_mission.mission.plan_cache import load_plan, print_warning

    bad = 0
    for path in args.files:
        try:
            loaded = load_plan(path, profile=args.profile, cache=not args.no_plan_cache)
        except ConfigError as exc:
            bad += 1
            problems = exc.problems
            print(f"{path}: INVALID ({len(problems)} problem{'s' if len(problems) != 1 else ''})", file=sys.stderr)
            for line in problems:
                print(f"  {line}", file=sys.stderr)
            continue
        print_warning(loaded, "validate")
        plan = loaded.plan
        m = plan.mission
        for warning in tolerance_warnings(m):
            print(f"{path}: warning: {warning}", file=sys.stderr)
        kinds: dict[str, int] = {}
        for s in plan.steps:
            kinds[s.kind] = kinds.get(s.kind, 0) + 1
        print(
            f"{path}: OK  mission '{m.mission}', profile '{plan.profile.name}', {'flies' if m.flies else 'ground/bench'}"
        )
        print(f"  {len(plan.steps)} steps, estimated {_duration(plan.estimate_s)} (operator confirmations not counted)")
        if not args.quiet and (loaded.from_cache or loaded.path is not None):
            print(f"  {loaded.describe()}")
        stow_line = stow_note(plan)
        if stow_line:
            print(f"  {stow_line}")
        if not args.quiet:
            for s in plan.steps:
                extra = ""
                if s.hover is not None:
                    h = s.hover
                    n, e, d = h.position_ned_m
                    extra = (
                        f"  hover N {n:.2f} E {e:.2f} D {d:.2f} m, yaw {math.degrees(h.yaw_rad):.0f} deg, "
                        f"propeller-to-wall {h.clearance_m * 1000:.0f} mm, extension spare {h.extension_spare_m * 1000:.0f} mm"
                    )
                    if h.model == "physical":
                        extra += (
                            f", planned on the calibrated model (arm at hover: tilt {math.degrees(h.tilt_rad):.0f} deg, "
                            f"kappa {h.kappa_per_m:.2f} 1/m, phi {math.degrees(h.phi_rad):.0f} deg; tip tangent "
                            f"{math.degrees(h.tangent_error_rad or 0.0):.1f} deg off the target's direction)"
                        )
                    elif h.reason is not None:
                        extra += f", planned on constant curvature (the calibrated model's fallback: {h.reason})"
                elif s.goal is not None:
                    g = s.goal
                    extra = (
                        f"  tilt {math.degrees(g.tilt_rad):.1f} deg, extension {g.extension_m * 1000:.1f} mm, "
                        f"kappa {g.kappa_per_m:.2f} 1/m, phi {math.degrees(g.phi_rad):.0f} deg"
                    )
                if s.samples:
                    extra += f", {len(s.samples)} sample points"
                print(f"  {s.index + 1:3d}. {s.label:<40s} ~{_duration(s.estimate_s):>9s}{extra}")
                if s.hover is not None and s.hover.bend_note is not None:
                    print(f"       note: {s.hover.bend_note}")
    return 1 if bad else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate",
        help="check mission files (schema, profile limits, reachability, step order)",
        description="Check mission files without running anything. Every problem is reported with "
        "file:line:column and what was expected; a valid file prints a summary of its steps and an estimated duration.",
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="mission YAML files")
    p.add_argument("--profile", metavar="FILE", help="hardware profile to check against (default: the mission's)")
    p.add_argument("-q", "--quiet", action="store_true", help="only the one-line verdict per file")
    p.add_argument(
        "--no-plan-cache", action="store_true",
        help="compile without the plan cache (by default a plan compiled here is kept for the `run` after it)",
    )  # fmt: skip
    p.set_defaults(func=run)
