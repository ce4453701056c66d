"""3x3 rotations and unit quaternions (w, x, y, z) on one pose in scalar Python: the per-frame
math of the vision bridge and the mocap stand-in (a few microseconds, against ~0.5 ms for the
batched numpy helpers of :mod:`tiltx_mission.analysis.quaternion` on a single pose; tested equal
to them)."""

from __future__ import annotations

import math

Matrix3 = list[list[float]]


def matrix_of(q_wxyz: tuple[float, float, float, float]) -> Matrix3:
    """R(q) of a (nearly) unit quaternion, normalised first (scalar math)."""
    w, x, y, z = q_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def mul3(a: Matrix3, b: Matrix3) -> Matrix3:
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]


def quaternion_of(m: Matrix3) -> tuple[float, float, float, float]:
    """The unit quaternion (w >= 0, as :func:`~tiltx_mission.analysis.quaternion.canonical`) of a
    rotation matrix (Shepperd's method, as :func:`~tiltx_mission.analysis.quaternion.from_matrix`)."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        q = ((m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s)
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        q = ((m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        q = ((m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    sign = 1.0
    for c in q:  # canonical: the first non-zero component positive
        if abs(c) > 1e-15:
            sign = 1.0 if c > 0 else -1.0
            break
    return (sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n)


def transpose3(m: Matrix3) -> Matrix3:
    return [[m[j][i] for j in range(3)] for i in range(3)]


def apply3(m: Matrix3, v: tuple[float, float, float] | list[float]) -> list[float]:
    """``m @ v``."""
    return [m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2] for i in range(3)]


__all__ = ["Matrix3", "apply3", "matrix_of", "mul3", "quaternion_of", "transpose3"]
