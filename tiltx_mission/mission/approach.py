"""Tip-target approach: where to hover so that the arm reaches a target in front of the vehicle.

Given a target point ``p`` and a direction ``d`` (unit, horizontal, in PX4 local NED: the way the
tip travels into the target, e.g. along a conduit into a wall), the vehicle yaws to face ``d``
(yaw = atan2(d_E, d_N)) and hovers so that the straight arm at tilt 90° and the *minimum*
extension has its tip ``standoff`` short of ``p`` along ``d``. The insertion then extends the
telescope by ``standoff + depth``, which must fit in the remaining extension ("extension to
spare", with a margin). The vehicle's attitude is taken as level (the hover assumption of the
paper's decoupled model).

Clearance: the wall is the plane through ``p`` with normal ``-d``. The propeller discs reach
``airframe.propeller_forward_extent_m`` ahead of the hub (X frame: r_wb·cos 45° + r_prop), so
the propeller-tip-to-wall clearance at the hover point is ``(p - hover)·d - forward_extent``; a
mission whose clearance is below ``airframe.min_wall_clearance_mm`` is rejected.

This is the constant-curvature plan (:func:`plan_hover`). On a calibrated profile the plan
compiler uses :func:`tiltx_mission.mission.approach_calibrated.plan_calibrated_hover` instead:
the arm pose at hover (tilt and a bend against the sag) and the hover point come from the
calibrated model's tip, and this plan is its fallback (:attr:`HoverPlan.model`, ``reason``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltx_mission.kinematics import FRD_FROM_U, ArmModel
from tiltx_mission.mission.schema import Target
from tiltx_mission.profile import HardwareProfile

EXTENSION_MARGIN_M = 0.005
"""Extension kept unused at the end of an insertion (so the telescope never hits its end stop)."""


@dataclass(frozen=True)
class HoverPlan:
    position_ned_m: tuple[float, float, float]
    yaw_rad: float
    tilt_rad: float
    extension_at_hover_m: float
    insert_distance_m: float
    extension_after_insert_m: float
    extension_spare_m: float
    clearance_m: float
    tip_at_hover_ned_m: tuple[float, float, float]
    kappa_per_m: float = 0.0
    """the bend of the arm pose at hover (0: the straight arm of the constant-curvature plan)"""
    phi_rad: float = 0.0
    model: str = "constant_curvature"
    """the model that planned the pose and the hover: ``constant_curvature`` or ``physical``
    (the calibrated model)"""
    reason: str | None = None
    """on a calibrated profile, why the calibrated model did not plan it (the fallback)"""
    tip_at_hover_u_m: tuple[float, float, float] | None = None
    """the planning model's tip in {U} at the hover pose (set by the calibrated plan)"""
    tangent_error_rad: float | None = None
    """calibrated plan: the angle between the model's tip tangent at hover and the direction"""
    bend_note: str | None = None
    """calibrated plan: why the bend does not line the tangent up with the direction"""

    @property
    def arm_config(self) -> tuple[float, float, float, float]:
        """(tilt, extension, κ, φ) of the arm at the hover point, before the insertion."""
        return (self.tilt_rad, self.extension_at_hover_m, self.kappa_per_m, self.phi_rad)

    def problems(self, profile: HardwareProfile) -> list[str]:
        out = []
        need = profile.airframe.min_wall_clearance_m
        if self.clearance_m < need:
            how = ""
            if self.model == "physical" and self.tip_at_hover_u_m is not None:
                how = (
                    f" (planned on the calibrated model: its tip at hover is {self.tip_at_hover_u_m[0] * 1000:.0f} mm "
                    "ahead of the hub, the sagging arm reaches less far than constant curvature)"
                )
            out.append(
                f"propeller tips would be {self.clearance_m * 1000:.0f} mm from the wall at the hover point{how}, "
                f"below the minimum clearance of {need * 1000:.0f} mm (increase standoff_mm, which the insertion "
                "then needs in extension, or use a longer arm)"
            )
        if self.extension_spare_m < EXTENSION_MARGIN_M:
            ext_max = profile.geometry.extension_range_m[1]
            need = self.insert_distance_m
            if self.model == "physical":  # the calibrated model's line: extension and bend change together
                need = self.extension_after_insert_m - self.extension_at_hover_m
            out.append(
                f"insertion needs {need * 1000:.0f} mm of extension from "
                f"{self.extension_at_hover_m * 1000:.0f} mm but the telescope stops at {ext_max * 1000:.0f} mm "
                f"(keep {EXTENSION_MARGIN_M * 1000:.0f} mm to spare: reduce standoff_mm + depth_mm)"
            )
        return out


def yaw_rotation(yaw_rad: float) -> np.ndarray:
    """R_NED←FRD for a level vehicle with heading ``yaw_rad`` (0 = north, positive east)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def u_to_ned(point_u_m: np.ndarray, vehicle_ned_m: np.ndarray, yaw_rad: float) -> np.ndarray:
    """A point in the vehicle frame {U} → PX4 local NED (level vehicle at ``vehicle_ned_m``)."""
    return np.asarray(vehicle_ned_m, dtype=float) + yaw_rotation(yaw_rad) @ (FRD_FROM_U @ np.asarray(point_u_m))


def plan_hover(target: Target, profile: HardwareProfile, model: ArmModel | None = None) -> HoverPlan:
    model = model or ArmModel(profile)
    d = np.asarray(target.direction_ned, dtype=float)
    d[2] = 0.0
    d /= np.linalg.norm(d)
    yaw = math.atan2(d[1], d[0])
    tilt = profile.geometry.tilt_range_rad[1]
    ext0, ext_max = profile.geometry.extension_range_m
    tip_u = np.asarray(model.tip_position_u(tilt, ext0, 0.0, 0.0), dtype=float).reshape(3)
    tip_offset_ned = yaw_rotation(yaw) @ (FRD_FROM_U @ tip_u)
    p = np.asarray(target.point_ned_m, dtype=float)
    standoff = target.standoff_mm / 1000.0
    tip_at_hover = p - d * standoff
    hover = tip_at_hover - tip_offset_ned
    insert = standoff + target.depth_mm / 1000.0
    ext_after = ext0 + insert
    clearance = float((p - hover) @ d) - profile.airframe.propeller_forward_extent_m
    return HoverPlan(
        position_ned_m=(float(hover[0]), float(hover[1]), float(hover[2])),
        yaw_rad=yaw,
        tilt_rad=tilt,
        extension_at_hover_m=ext0,
        insert_distance_m=insert,
        extension_after_insert_m=ext_after,
        extension_spare_m=ext_max - ext_after,
        clearance_m=clearance,
        tip_at_hover_ned_m=(float(tip_at_hover[0]), float(tip_at_hover[1]), float(tip_at_hover[2])),
    )
