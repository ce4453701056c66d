"""Quaternion and rigid-transform helpers (numpy), used by the analysis and the mocap import.

Convention (the same as :data:`tiltx_mission.messages.Quat`): ``q = (w, x, y, z)``, Hamilton
product, unit norm, and ``q`` rotates the child frame into the parent: a vector with child-frame
coordinates ``v_c`` has parent coordinates ``R(q) @ v_c``. ``q`` and ``-q`` are the same rotation;
every function here treats them alike (:func:`markley_mean` and :func:`angle_between_rad` are
sign-blind).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

IDENTITY: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


def normalize(q: ArrayLike) -> F64:
    a = np.asarray(q, dtype=float)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError("quaternion with zero or non-finite norm")
    return a / n


def multiply(a: ArrayLike, b: ArrayLike) -> F64:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``); broadcasts over leading axes."""
    p = np.asarray(a, dtype=float)
    q = np.asarray(b, dtype=float)
    w1, x1, y1, z1 = np.moveaxis(p, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def conjugate(q: ArrayLike) -> F64:
    a = np.array(q, dtype=float)
    a[..., 1:] *= -1.0
    return a


def from_axis_angle(axis: Sequence[float], angle_rad: float) -> F64:
    ax = np.asarray(axis, dtype=float)
    ax = ax / np.linalg.norm(ax)
    h = 0.5 * angle_rad
    return np.concatenate([[np.cos(h)], np.sin(h) * ax])


def to_matrix(q: ArrayLike) -> F64:
    """Rotation matrix ``R(q)`` (3x3, or (..., 3, 3) for an array of quaternions)."""
    w, x, y, z = np.moveaxis(normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def from_matrix(r: ArrayLike) -> F64:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, stable for all angles)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = normalize(q)
    return out if out[0] >= 0 else -out


def rotate(q: ArrayLike, v: ArrayLike) -> F64:
    """``R(q) @ v`` (broadcasting: ``q`` (..., 4), ``v`` (..., 3))."""
    r = to_matrix(q)
    return np.einsum("...ij,...j->...i", r, np.asarray(v, dtype=float))


def angle_between_rad(a: ArrayLike, b: ArrayLike) -> F64:
    """Rotation angle (0..π) of ``a⁻¹ ⊗ b``: the orientation error between ``a`` and ``b``.

    Sign-blind (``b`` and ``-b`` give the same angle); computed as ``2·atan2(|v|, |w|)`` of the
    relative quaternion, which stays accurate for small angles (unlike ``2·acos(|a·b|)``)."""
    rel = multiply(conjugate(normalize(a)), normalize(b))
    vec = np.linalg.norm(rel[..., 1:], axis=-1)
    return np.asarray(2.0 * np.arctan2(vec, np.abs(rel[..., 0])), dtype=float)


def markley_mean(qs: ArrayLike, weights: ArrayLike | None = None) -> F64:
    """Markley et al. (2007) average of unit quaternions.

    The mean is the eigenvector of the largest eigenvalue of ``M = Σ wᵢ qᵢ qᵢᵀ`` (4x4). Because
    ``qᵢ qᵢᵀ = (−qᵢ)(−qᵢ)ᵀ`` the result does not depend on the signs of the inputs (q ≡ −q). The
    returned quaternion is normalised with ``w >= 0`` (for ``w == 0``, the first non-zero component
    positive) so that equal rotations give equal outputs.
    """
    q = normalize(np.atleast_2d(np.asarray(qs, dtype=float)))
    if q.shape[-1] != 4 or q.shape[0] == 0:
        raise ValueError("markley_mean needs a non-empty (N, 4) array of quaternions")
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (q.shape[0],) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError("weights must be N non-negative numbers with a positive sum")
    m = np.einsum("i,ij,ik->jk", w, q, q)
    vals, vecs = np.linalg.eigh(m)
    mean = vecs[:, int(np.argmax(vals))]
    return canonical(mean)


def canonical(q: ArrayLike) -> F64:
    """``q`` or ``-q``, whichever has ``w > 0`` (ties broken by the first non-zero component)."""
    a = normalize(q)
    for c in a:
        if abs(c) > 1e-15:
            return a if c > 0 else -a
    return a


def pose_inverse(p: ArrayLike, q: ArrayLike) -> tuple[F64, F64]:
    """Inverse of the transform (p, q): child→parent becomes parent→child."""
    qc = conjugate(normalize(q))
    return -rotate(qc, p), qc


def relative_pose(p_wa: ArrayLike, q_wa: ArrayLike, p_wb: ArrayLike, q_wb: ArrayLike) -> tuple[F64, F64]:
    """Pose of frame b in frame a, from both poses in a common frame w: ``T_ab = T_wa⁻¹ · T_wb``.
    Broadcasts over leading axes."""
    qa_inv = conjugate(normalize(q_wa))
    p = rotate(qa_inv, np.asarray(p_wb, dtype=float) - np.asarray(p_wa, dtype=float))
    return p, multiply(qa_inv, normalize(q_wb))


def compose(p_ab: ArrayLike, q_ab: ArrayLike, p_bc: ArrayLike, q_bc: ArrayLike) -> tuple[F64, F64]:
    """``T_ac = T_ab · T_bc``."""
    return np.asarray(p_ab, dtype=float) + rotate(q_ab, p_bc), multiply(q_ab, q_bc)
