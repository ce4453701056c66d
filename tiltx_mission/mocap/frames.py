"""Axes changes between Motive's rigid bodies/world and the paper's frames (see the package doc)."""

from __future__ import annotations

import numpy as np

from tiltx_mission.analysis import quaternion as qt
from tiltx_mission.messages import MocapPose
from tiltx_mission.mocap.config import BodyMap, MocapConfig

_AXES = {"x": 0, "y": 1, "z": 2}


def _unit(axis: str) -> np.ndarray:
    v = np.zeros(3)
    v[_AXES[axis[-1]]] = -1.0 if axis.startswith("-") else 1.0
    return v


def frame_axes_in_mocap(config: MocapConfig) -> np.ndarray:
    """3x3 matrix whose columns are the vehicle frame's x, y, z axes in Motive's coordinates
    (for a rigid body created aligned with the world with the nose along ``forward_axis``)."""
    up = _unit("+" + config.up_axis)
    fwd = _unit(config.forward_axis)
    z = up if config.u_axes == "flu" else -up
    y = np.cross(z, fwd)
    return np.column_stack([fwd, y, z])


def q_body_frame(config: MocapConfig, body: BodyMap) -> np.ndarray:
    """Orientation of the paper frame in the rigid body's axes."""
    if body.q_body_frame is not None:
        return qt.normalize(body.q_body_frame)
    return qt.from_matrix(frame_axes_in_mocap(config))


def body_to_frame(
    config: MocapConfig,
    body: BodyMap,
    t_s: float,
    position_m: tuple[float, float, float] | np.ndarray,
    q_wxyz: tuple[float, float, float, float] | np.ndarray,
    *,
    tracking_valid: bool = True,
    source: str,
) -> MocapPose:
    """A rigid body's pose in {M} → the paper frame's pose in {M}: ``T_Mf = T_Mb · T_bf``."""
    p, q = qt.compose(position_m, qt.normalize(q_wxyz), body.offset_m, q_body_frame(config, body))
    qn = qt.canonical(q)
    return MocapPose(
        t_s=float(t_s),
        frame=body.frame,
        position_m=(float(p[0]), float(p[1]), float(p[2])),
        q=(float(qn[0]), float(qn[1]), float(qn[2]), float(qn[3])),
        tracking_valid=tracking_valid,
        source=source,
    )


def world_to_z_up(config: MocapConfig) -> np.ndarray:
    """Rotation taking Motive world coordinates to a z-up world with x along ``forward_axis``
    (the vehicle frame's axes at creation): ``p_zup = R @ p_M``. Identity for z-up + x forward FLU."""
    return frame_axes_in_mocap(config).T


def frame_to_body(
    config: MocapConfig,
    body: BodyMap,
    position_m: tuple[float, float, float] | np.ndarray,
    q_wxyz: tuple[float, float, float, float] | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`body_to_frame`: the rigid body's pose in {M} from the frame's,
    ``T_Mb = T_Mf · T_bf⁻¹`` (for simulated Motive data)."""
    p_fb, q_fb = qt.pose_inverse(body.offset_m, q_body_frame(config, body))
    return qt.compose(position_m, qt.normalize(q_wxyz), p_fb, q_fb)
