"""Frame helpers: {U} ↔ PX4 body FRD, elementary rotations, quaternions.

{U} is x forward, y left, z up (the paper's {U}: the hinge sits at −H_z below the hub and the arm
hangs along −z). PX4's body frame FRD is x forward, y right, z down, so a vector in {U} maps to
FRD by ``FRD_FROM_U = diag(1, −1, −1)`` (a rotation of 180° about x; it is its own inverse).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FRD_FROM_U: NDArray[np.float64] = np.diag([1.0, -1.0, -1.0])
"""3×3 rotation taking vectors in {U} (x fwd, y left, z up) to PX4 body FRD (x fwd, y right, z down)."""
FRD_FROM_U.setflags(write=False)

U_FROM_FRD: NDArray[np.float64] = FRD_FROM_U
"""The inverse rotation (the same matrix)."""


def u_to_frd(v: ArrayLike) -> NDArray[np.float64]:
    """Vectors (..., 3) in {U} → body FRD."""
    a = np.asarray(v, dtype=np.float64)
    return a * np.array([1.0, -1.0, -1.0])


def frd_to_u(v: ArrayLike) -> NDArray[np.float64]:
    """Vectors (..., 3) in body FRD → {U}."""
    return u_to_frd(v)


def rot_y(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Active rotation about y, ``[[c,0,s],[0,1,0],[−s,0,c]]`` (broadcasts: (..., 3, 3))."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((*a.shape, 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 2] = s
    out[..., 1, 1] = 1.0
    out[..., 2, 0] = -s
    out[..., 2, 2] = c
    return out


def rot_z(angle_rad: ArrayLike) -> NDArray[np.float64]:
    """Active rotation about z (broadcasts: (..., 3, 3))."""
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((*a.shape, 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out


def homogeneous(rotation: ArrayLike | None = None, translation: ArrayLike | None = None) -> NDArray[np.float64]:
    """4×4 transform(s) from a rotation (..., 3, 3) and a translation (..., 3)."""
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    t = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64)
    shape = np.broadcast_shapes(r.shape[:-2], t.shape[:-1])
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def quaternion_from_matrix(rotation: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternions (..., 4) as (w, x, y, z), Hamilton, w ≥ 0, from rotation matrices (..., 3, 3).

    The quaternion rotates the child frame's vectors into the parent (same sense as the matrix)."""
    m = np.asarray(rotation, dtype=np.float64)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Shepperd: magnitudes from the diagonal, signs from the off-diagonal, largest component first.
    w = np.sqrt(np.maximum(0.0, 1.0 + m00 + m11 + m22)) / 2.0
    x = np.sqrt(np.maximum(0.0, 1.0 + m00 - m11 - m22)) / 2.0
    y = np.sqrt(np.maximum(0.0, 1.0 - m00 + m11 - m22)) / 2.0
    z = np.sqrt(np.maximum(0.0, 1.0 - m00 - m11 + m22)) / 2.0
    q = np.stack([w, x, y, z], axis=-1)
    k = np.argmax(q, axis=-1)
    d_zy = m[..., 2, 1] - m[..., 1, 2]
    d_xz = m[..., 0, 2] - m[..., 2, 0]
    d_yx = m[..., 1, 0] - m[..., 0, 1]
    s_xy = m[..., 1, 0] + m[..., 0, 1]
    s_xz = m[..., 0, 2] + m[..., 2, 0]
    s_yz = m[..., 2, 1] + m[..., 1, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cands = [
            np.stack([w, d_zy / (4 * w), d_xz / (4 * w), d_yx / (4 * w)], -1),
            np.stack([d_zy / (4 * x), x, s_xy / (4 * x), s_xz / (4 * x)], -1),
            np.stack([d_xz / (4 * y), s_xy / (4 * y), y, s_yz / (4 * y)], -1),
            np.stack([d_yx / (4 * z), s_xz / (4 * z), s_yz / (4 * z), z], -1),
        ]
    out = np.choose(k[..., None], cands)
    out = np.where(out[..., :1] < 0, -out, out)
    result: NDArray[np.float64] = out / np.linalg.norm(out, axis=-1, keepdims=True)
    return result


def matrix_from_quaternion(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4) (w, x, y, z)."""
    a = np.asarray(q, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    out = np.empty((*a.shape[:-1], 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out
