"""The paper's closed form T_HE (eq R_HE, eq t_HE), transcribed term by term as a test oracle.

Two changes from the printed text, both found by checking against the matrix product:
- the typo: the two ``c_θ`` entries (R_HE[0, 2] and t_HE[2]) are ``c_{κℓ}``;
- the tilt sign: the printed form is the product with R_y(+α); the package uses R_y(−α)
  (eq HingeToBase as written, tilt 90° = forward), so ``sign=-1`` substitutes s_α → −s_α.
Here κ ≠ 0 (the printed form divides by κ).
"""

from __future__ import annotations

import numpy as np


def paper_t_he(alpha, beta, kappa, phi, s, length, sign=-1.0):
    ca, sa = np.cos(alpha), sign * np.sin(alpha)
    cp, sp = np.cos(phi), np.sin(phi)
    ckl, skl = np.cos(kappa * length), np.sin(kappa * length)
    k = kappa
    r = np.array(
        [
            [ca * ckl * cp + sa * skl, ca * sp, ca * skl * cp - sa * ckl],
            [ckl * sp, -cp, skl * sp],
            [-sa * ckl * cp + ca * skl, -sa * sp, -sa * skl * cp - ca * ckl],
        ]
    )
    t = np.array(
        [
            (1 / k) * ca * (1 - ckl) * cp - (1 / k) * sa * skl - sa * (s + beta),
            (1 / k) * (1 - ckl) * sp,
            -(1 / k) * sa * (1 - ckl) * cp - (1 / k) * ca * skl - ca * (s + beta),
        ]
    )
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out
