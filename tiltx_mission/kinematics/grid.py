"""The paper's sample grid (section "Experiments"): four slices along the section's −z axis,
bend-plane angles every 30°, as data for the bench missions.

Slices. The paper samples "at four offsets (slices) along the continuum section's −Z axis from
its base" and finds the error jumps from the first slice to the second and grows with bending,
so slice 1 is the least bent. We define slice k (k = 1..4) by its bend angle
κ_k ℓ = k/4 · κ_max ℓ (equal steps in curvature up to the profile's ``max_curvature_per_m``);
its tip ring then lies at the offset ℓ sin(κ_k ℓ)/(κ_k ℓ) along −z of {T}, with radius
ℓ (1 − cos κ_k ℓ)/(κ_k ℓ). On the default profile (ℓ = 200 mm, κ_max = 7.5 /m) the offsets are
about 195, 182, 160 and 133 mm. Pass ``bend_angles_rad`` to choose other slices.

Numbering. The paper's downwash figures call the slice-1 points P13–P24, so point j of slice k
(φ = 30°·j, j = 0..11) is **P(12 k + j + 1)**: slice 1 = P13..P24, slice 2 = P25..P36, slice 3 =
P37..P48, slice 4 = P49..P60. The paper does not say what P1–P12 are; we give that number range
to "slice 0", the straight arm (κ = 0) at the same twelve bend-plane angles — the reference pose
the bench starts from — returned only with ``include_straight=True`` (all twelve have the same
tip position; φ only turns the paper's {E} frame about the backbone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from tiltx_mission.kinematics.model import ArmModel

F64 = NDArray[np.float64]

POINTS_PER_SLICE = 12
PHI_STEP_RAD = math.radians(30.0)


@dataclass(frozen=True)
class GridSample:
    """One sample point: configuration (SI), the expected tip pose in {U} and the tendon deltas."""

    point_id: str
    slice: int
    index: int
    tilt_rad: float
    extension_m: float
    kappa_per_m: float
    phi_rad: float
    offset_m: float
    """Tip offset along −z of {T} (the slice's "height")."""
    pose_u: F64
    """T_UE, 4×4."""
    tendon_deltas_m: F64
    """Δl_1..3 (eq Del_L_all), + = paid out."""
    motors_rad: F64
    """q1..q5 in bus order."""

    @property
    def tip_position_u(self) -> F64:
        out: F64 = self.pose_u[:3, 3]
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (SI units)."""
        return {
            "point_id": self.point_id,
            "slice": self.slice,
            "index": self.index,
            "tilt_rad": self.tilt_rad,
            "extension_m": self.extension_m,
            "kappa_per_m": self.kappa_per_m,
            "phi_rad": self.phi_rad,
            "offset_m": self.offset_m,
            "tip_position_u_m": self.tip_position_u.tolist(),
            "pose_u": self.pose_u.tolist(),
            "tendon_deltas_m": self.tendon_deltas_m.tolist(),
            "motors_rad": self.motors_rad.tolist(),
        }


def slice_bend_angles(model: ArmModel) -> F64:
    """Bend angles κ_k ℓ of slices 1..4: k/4 of the profile's maximum."""
    theta_max = model.profile.limits.max_curvature_per_m * model.length
    return np.array([k / 4.0 * theta_max for k in range(1, 5)])


def point_id(slice_: int, index: int) -> str:
    return f"P{POINTS_PER_SLICE * slice_ + index + 1}"


def sample_grid(
    model: ArmModel,
    tilt_rad: float,
    extension_m: float,
    *,
    bend_angles_rad: list[float] | F64 | None = None,
    slices: list[int] | None = None,
    include_straight: bool = False,
) -> list[GridSample]:
    """The sample points at one tilt and extension, slice by slice, φ = 0°, 30°, ..., 330°.

    ``slices`` selects slice numbers (e.g. ``[1]`` for the paper's experiments 2–4); the
    configurations are checked against the profile's limits (:class:`LimitError`)."""
    model.check_limits(tilt_rad, extension_m, 0.0, 0.0)
    angles = slice_bend_angles(model) if bend_angles_rad is None else np.asarray(bend_angles_rad, dtype=float)
    wanted = list(range(1, len(angles) + 1)) if slices is None else list(slices)
    if include_straight and 0 not in wanted:
        wanted = [0, *wanted]
    out: list[GridSample] = []
    phis = np.arange(POINTS_PER_SLICE) * PHI_STEP_RAD
    for k in wanted:
        if not 0 <= k <= len(angles):
            raise ValueError(f"slice {k} does not exist (0..{len(angles)})")
        theta = 0.0 if k == 0 else float(angles[k - 1])
        kappa = theta / model.length
        model.check_limits(tilt_rad, extension_m, kappa, phis)
        poses = model.fk(tilt_rad, extension_m, kappa, phis)
        tendons = model.tendon_deltas(tilt_rad, extension_m, kappa, phis)
        motors = model.config_to_motors(tilt_rad, extension_m, kappa, phis)
        offset = model.length * (math.sin(theta) / theta if theta else 1.0)
        for j in range(POINTS_PER_SLICE):
            out.append(
                GridSample(
                    point_id=point_id(k, j),
                    slice=k,
                    index=j,
                    tilt_rad=float(tilt_rad),
                    extension_m=float(extension_m),
                    kappa_per_m=kappa,
                    phi_rad=float(phis[j]),
                    offset_m=offset,
                    pose_u=poses[j],
                    tendon_deltas_m=tendons[j],
                    motors_rad=motors[j],
                )
            )
    return out
