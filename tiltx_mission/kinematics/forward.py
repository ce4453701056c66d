"""Forward kinematics kernels: T_UE = T_UH · T_HB(α) · T_BT(β) · T_TE(κ, φ, ℓ).

Two implementations that must agree (the tests check them against each other and against the
paper's closed form for T_HE):

- :func:`pose_batch`, the fast one: the closed-form elements of T_UE written straight into a
  preallocated (N, 4, 4) array, in cache-sized chunks, float64. This is what :class:`ArmModel`
  uses.
- :func:`chain_product`, the readable one: the four 4×4 matrices of the paper multiplied.

Straight arm: T_TE has 1/κ terms. With h = κℓ/2 and S = sin(h)/h (S = 1 at h = 0, exact):

    1 − cos κℓ = 2 sin²h,   sin κℓ = 2 sin h cos h,
    (1 − cos κℓ)/κ = ℓ · sin h · S,     sin(κℓ)/κ = ℓ · S · cos h,

which has no division by κ, is exact at κ = 0 (translation (0, 0, −ℓ)) and smooth across it
(sin h / h is accurate for every h ≠ 0 in floating point; only h = 0 is special-cased).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.kinematics.frames import homogeneous, rot_y

_CHUNK = 4096
"""Configurations per block in :func:`pose_batch`: the temporaries stay in cache."""

F64 = NDArray[np.float64]


def bend_terms(kappa: F64, length: float | F64) -> tuple[F64, F64, F64, F64]:
    """(cos κℓ, sin κℓ, (1−cos κℓ)/κ, sin(κℓ)/κ), exact and continuous at κ = 0."""
    h = np.asarray(kappa, dtype=np.float64) * (0.5 * length)
    sh, ch = np.sin(h), np.cos(h)
    sinc = np.ones_like(h)
    np.divide(sh, h, out=sinc, where=h != 0)
    ckl = 1.0 - 2.0 * sh * sh
    skl = 2.0 * sh * ch
    return ckl, skl, length * sh * sinc, length * sinc * ch


def section_transform(kappa: F64, phi: F64, length: float) -> F64:
    """T_TE (eq TelToEE_homogeneous), (..., 4, 4). {E}'s z axis is the backbone tangent, which
    points along −z of {T} when straight; its y axis is normal to the bending plane."""
    k = np.asarray(kappa, dtype=np.float64)
    p = np.asarray(phi, dtype=np.float64)
    k, p = np.broadcast_arrays(k, p)
    ckl, skl, u, w = bend_terms(k, length)
    cp, sp = np.cos(p), np.sin(p)
    out = np.zeros((*k.shape, 4, 4))
    out[..., 0, 0] = ckl * cp
    out[..., 0, 1] = sp
    out[..., 0, 2] = skl * cp
    out[..., 0, 3] = u * cp
    out[..., 1, 0] = ckl * sp
    out[..., 1, 1] = -cp
    out[..., 1, 2] = skl * sp
    out[..., 1, 3] = u * sp
    out[..., 2, 0] = skl
    out[..., 2, 2] = -ckl
    out[..., 2, 3] = -w
    out[..., 3, 3] = 1.0
    return out


def chain_transforms(
    alpha: F64, beta: F64, kappa: F64, phi: F64, *, s: float, length: float, offset: tuple[float, float, float]
) -> dict[str, F64]:
    """The paper's factors T_UH, T_HB, T_BT, T_TE (each (..., 4, 4)).

    T_UH = T_x(H_x) T_y(H_y) T_z(−H_z) (eq UAVtoHinge), T_HB = R_y(−α) (eq HingeToBase, the
    standard active R_y), T_BT = T_z(−(s+β)) (eq BaseToTelescope), T_TE (eq TelToEE_homogeneous)."""
    a, b, k, p = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (alpha, beta, kappa, phi)))
    t_uh = homogeneous(translation=np.broadcast_to(np.array([offset[0], offset[1], -offset[2]]), (*a.shape, 3)))
    t_hb = homogeneous(rotation=rot_y(-a))
    trans = np.zeros((*a.shape, 3))
    trans[..., 2] = -(s + b)
    t_bt = homogeneous(translation=trans)
    t_te = section_transform(k, p, length)
    return {"UH": t_uh, "HB": t_hb, "BT": t_bt, "TE": t_te}


def chain_product(
    alpha: F64, beta: F64, kappa: F64, phi: F64, *, s: float, length: float, offset: tuple[float, float, float]
) -> F64:
    """T_UE as the plain product of the paper's four matrices (the readable reference)."""
    f = chain_transforms(alpha, beta, kappa, phi, s=s, length=length, offset=offset)
    out: F64 = f["UH"] @ f["HB"] @ f["BT"] @ f["TE"]
    return out


def pose_batch(
    alpha: F64,
    beta: F64,
    kappa: F64,
    phi: F64,
    *,
    s: float,
    length: float,
    offset: tuple[float, float, float],
    out: F64 | None = None,
) -> F64:
    """T_UE for flat arrays of N configurations → (N, 4, 4), the fast path.

    With ``offset = (0, 0, 0)`` this is T_HE. Element by element (c = cos, s = sin, θ = κℓ):

        R = [[cα cθ cφ − sα sθ,  cα sφ,  cα sθ cφ + sα cθ],
             [cθ sφ,             −cφ,    sθ sφ           ],
             [sα cθ cφ + cα sθ,  sα sφ,  sα sθ cφ − cα cθ]]
        t = (cα u cφ − sα t_z + H_x,  u sφ + H_y,  sα u cφ + cα t_z − H_z),
        u = (1 − cθ)/κ,  t_z = −(sθ/κ + s + β).
    """
    n = alpha.shape[0]
    if out is None:
        out = np.empty((n, 4, 4))
    elif out.shape != (n, 4, 4) or not out.flags.c_contiguous:
        raise ValueError("out must be a C-contiguous (N, 4, 4) array")
    out[:, 3, :3] = 0.0
    out[:, 3, 3] = 1.0
    flat_out = out.reshape(n, 16)
    hx, hy, hz = offset
    m = min(n, _CHUNK)
    # rows of the 3×4 top block in row-major order, computed contiguously, then copied
    # transposed into the (N, 16) output in one pass (cheaper than 12 strided writes)
    block = np.empty((12, m))
    ca, sa, cp, sp, h, sh, ch, sinc, ckl, skl, u, w, ta, tb, tmp = (np.empty(m) for _ in range(15))
    half = 0.5 * length
    for i0 in range(0, n, _CHUNK):
        i1 = min(n, i0 + _CHUNK)
        k = i1 - i0
        if k != m:
            ca, sa, cp, sp, h, sh, ch, sinc, ckl, skl, u, w, ta, tb, tmp = (
                x[:k] for x in (ca, sa, cp, sp, h, sh, ch, sinc, ckl, skl, u, w, ta, tb, tmp)
            )
            block = block[:, :k]
            m = k
        a_, b_, k_, p_ = alpha[i0:i1], beta[i0:i1], kappa[i0:i1], phi[i0:i1]
        r00, r01, r02, tx, r10, r11, r12, ty, r20, r21, r22, tz = block
        np.cos(a_, out=ca)
        np.sin(a_, out=sa)
        np.cos(p_, out=cp)
        np.sin(p_, out=sp)
        np.multiply(k_, half, out=h)
        np.sin(h, out=sh)
        if np.abs(h).max() <= 1.0:
            # cos h ≥ 0.54 here, so √(1 − sin²h) is accurate to a few ulp (one trig call less)
            np.multiply(sh, sh, out=ch)
            np.subtract(1.0, ch, out=ch)
            np.sqrt(ch, out=ch)
        else:
            np.cos(h, out=ch)
        # ℓ·S = ℓ sin(h)/h, exactly ℓ where h = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(sh, h, out=sinc)
        if not h.all():
            sinc[h == 0.0] = 1.0
        np.multiply(sinc, length, out=sinc)
        # cθ = 1 − 2 sh², sθ = 2 sh ch, u = ℓ sh S, w = ℓ S ch
        np.multiply(sh, sh, out=ckl)
        np.multiply(ckl, -2.0, out=ckl)
        np.add(ckl, 1.0, out=ckl)
        np.multiply(sh, ch, out=skl)
        np.add(skl, skl, out=skl)
        np.multiply(sh, sinc, out=u)
        np.multiply(sinc, ch, out=w)
        np.multiply(ckl, cp, out=ta)  # cθ cφ
        np.multiply(skl, cp, out=tb)  # sθ cφ
        # rotation
        np.multiply(ca, ta, out=r00)
        np.multiply(sa, skl, out=tmp)
        np.subtract(r00, tmp, out=r00)
        np.multiply(ca, sp, out=r01)
        np.multiply(ca, tb, out=r02)
        np.multiply(sa, ckl, out=tmp)
        np.add(r02, tmp, out=r02)
        np.multiply(ckl, sp, out=r10)
        np.negative(cp, out=r11)
        np.multiply(skl, sp, out=r12)
        np.multiply(sa, ta, out=r20)
        np.multiply(ca, skl, out=tmp)
        np.add(r20, tmp, out=r20)
        np.multiply(sa, sp, out=r21)
        np.multiply(sa, tb, out=r22)
        np.multiply(ca, ckl, out=tmp)
        np.subtract(r22, tmp, out=r22)
        # translation: u cφ (reuse ta), −(w + s + β) (reuse tb)
        np.multiply(u, cp, out=ta)
        np.add(w, b_, out=tb)
        np.add(tb, s, out=tb)
        np.negative(tb, out=tb)
        np.multiply(ca, ta, out=tx)
        np.multiply(sa, tb, out=tmp)
        np.subtract(tx, tmp, out=tx)
        np.multiply(u, sp, out=ty)
        np.multiply(sa, ta, out=tz)
        np.multiply(ca, tb, out=tmp)
        np.add(tz, tmp, out=tz)
        if hx:
            np.add(tx, hx, out=tx)
        if hy:
            np.add(ty, hy, out=ty)
        if hz:
            np.subtract(tz, hz, out=tz)
        np.copyto(flat_out[i0:i1, :12], block.T)
    return out


def tip_positions(
    alpha: F64,
    beta: F64,
    kappa: F64,
    phi: F64,
    *,
    s: float,
    length: float | F64,
    offset: tuple[float, float, float],
) -> F64:
    """Only the translation of T_UE, (..., 3) (broadcasting, not chunked). ``length`` may be an
    array of arc lengths (points along the section)."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    _, _, u, w = bend_terms(kappa, length)
    tx = u * np.cos(phi)
    tz = -(w + s + beta)
    x = ca * tx - sa * tz + offset[0]
    y = u * np.sin(phi) + offset[1]
    z = sa * tx + ca * tz - offset[2]
    x, y, z = np.broadcast_arrays(x, y, z)
    return np.stack([x, y, z], axis=-1)
