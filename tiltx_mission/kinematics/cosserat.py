"""Reference: the section as a Cosserat rod with tendon routing (Rucker & Webster 2011), solved as
a boundary-value problem by shooting. Used to measure how far the reduced model of
:mod:`.physical` departs from the rod model (:func:`departure`: tests, docs, and
``benchmarks/bench_torsion.py``); not used at run time.

Same conventions as :mod:`.physical` (body frames with z along the tangent, base frame {S}).
The rod is inextensible and unshearable (v = e_z), bends and **twists** (K = diag(EI, EI, GJ),
GJ = EI/(1 + ν)); its weight is distributed (line density ρA); the tendons run parallel to the
backbone at r_i with a given tension T_i at the base and no friction (force control, as in
Rucker & Webster's examples). Cutting the rod and its tendons at σ, the distal part carries its
weight, the tip load F and the tendons' cut forces −T_i R e_z at p + R r_i, so with
N(σ) = F + ρA g (L − σ) (known) and M(σ) the moment of the non-tendon loads about p(σ):

    p' = R e_z,   R' = R [u]×,   M' = −p' × N,
    K u = Rᵀ M − Σ_i T_i (r_i × e_z),

from p(0) = 0, R(0) = I, with the unknown M(0) found by Newton so that M(L) = 0 (classical RK4,
fixed step).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.kinematics.physical import PhysicalArm, chain

F64 = NDArray[np.float64]


def _skew(u: F64) -> F64:
    out = np.zeros((*u.shape[:-1], 3, 3))
    out[..., 0, 1] = -u[..., 2]
    out[..., 0, 2] = u[..., 1]
    out[..., 1, 0] = u[..., 2]
    out[..., 1, 2] = -u[..., 0]
    out[..., 2, 0] = -u[..., 1]
    out[..., 2, 1] = u[..., 0]
    return out


def integrate(
    m0: F64,
    *,
    length: float,
    ei: float,
    gj: float,
    cables: F64,
    tensions: F64,
    gravity_s: F64,
    line_mass: float,
    tip_mass: float,
    steps: int = 200,
) -> tuple[F64, F64, F64, F64]:
    """Integrate from the base with M(0) = m0 (..., 3). Batch axes of m0 broadcast with tensions
    (..., 3) and gravity_s (..., 3). Returns p(L), R(L), M(L) and the tendon lengths (..., 3)."""
    shape = np.broadcast_shapes(m0.shape[:-1], tensions.shape[:-1], gravity_s.shape[:-1])
    m = np.broadcast_to(m0, (*shape, 3)).copy()
    tens = np.broadcast_to(tensions, (*shape, 3))
    g = np.broadcast_to(gravity_s, (*shape, 3))
    r3 = np.zeros((3, 3))
    r3[:, :2] = cables
    rxe = np.cross(r3, np.array([0.0, 0.0, 1.0]))  # (3 cables, 3)
    tendon_m = -np.einsum("...i,ia->...a", tens, rxe)
    kinv = np.array([1.0 / ei, 1.0 / ei, 1.0 / gj])
    p = np.zeros((*shape, 3))
    rr = np.broadcast_to(np.eye(3), (*shape, 3, 3)).copy()
    ell = np.zeros((*shape, 3))
    h = length / steps

    def rhs(sig: float, rr_: F64, m_: F64) -> tuple[F64, F64, F64, F64]:
        u = (np.einsum("...ba,...b->...a", rr_, m_) + tendon_m) * kinv
        dp = rr_[..., :, 2]
        dr = rr_ @ _skew(u)
        n = g * (tip_mass + line_mass * (length - sig))
        dm = -np.cross(dp, n)
        dl = 1.0 + u[..., None, 0] * cables[:, 1] - u[..., None, 1] * cables[:, 0]
        return dp, dr, dm, dl

    for k in range(steps):
        s0 = k * h
        k1 = rhs(s0, rr, m)
        k2 = rhs(s0 + h / 2, rr + h / 2 * k1[1], m + h / 2 * k1[2])
        k3 = rhs(s0 + h / 2, rr + h / 2 * k2[1], m + h / 2 * k2[2])
        k4 = rhs(s0 + h, rr + h * k3[1], m + h * k3[2])
        p = p + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        rr = rr + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        m = m + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        ell = ell + h / 6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
    return p, rr, m, ell


def solve_tensions(
    *,
    length: float,
    ei: float,
    cables: F64,
    tensions: F64,
    gravity_s: F64,
    line_mass: float,
    tip_mass: float,
    poisson: float = 0.33,
    steps: int = 200,
    tol: float = 1e-12,
    max_iter: int = 30,
) -> tuple[F64, F64, F64]:
    """Tip position (C, 3), tip rotation (C, 3, 3) and tendon lengths (C, 3) in {S} for C cases
    (tensions (C, 3) [N], gravity_s (C, 3) [m/s²])."""
    c = tensions.shape[0]
    gj = ei / (1.0 + poisson)
    kw = dict(length=length, ei=ei, gj=gj, cables=cables, line_mass=line_mass, tip_mass=tip_mass, steps=steps)
    # start: the straight rod's moment of its weight and the tip load
    ez = np.array([0.0, 0.0, 1.0])
    m0 = np.cross(ez, gravity_s) * (line_mass * length**2 / 2 + tip_mass * length)
    eps = 1e-7
    for _ in range(max_iter):
        pert = np.repeat(m0[:, None, :], 4, axis=1)
        pert[:, 1:, :] += eps * np.eye(3)
        _, _, ml, _ = integrate(pert, tensions=tensions[:, None, :], gravity_s=gravity_s[:, None, :], **kw)  # type: ignore[arg-type]
        f0 = ml[:, 0]
        n0 = np.linalg.norm(f0, axis=-1)
        if n0.max() < 1e-13:
            break
        jac = np.swapaxes((ml[:, 1:] - f0[:, None]) / eps, 1, 2)
        dm = np.linalg.solve(jac, -f0[..., None])[..., 0]
        # trust region: at most a fifth of the straight rod's weight moment per step
        cap = 0.2 * float(np.linalg.norm(gravity_s, axis=-1).max()) * (line_mass * length**2 / 2 + tip_mass * length)
        big = np.linalg.norm(dm, axis=-1)
        dm = dm * np.minimum(1.0, cap / np.maximum(big, 1e-300))[:, None]
        step = np.ones(c)
        for _ in range(20):  # backtracking on |M(L)|, per case
            with np.errstate(all="ignore"):
                _, _, mt, _ = integrate(m0 + step[:, None] * dm, tensions=tensions, gravity_s=gravity_s, **kw)  # type: ignore[arg-type]
            bad = ~(np.linalg.norm(mt, axis=-1) < n0) & (n0 > 1e-13)
            if not bad.any():
                break
            step[bad] *= 0.5
        m0 = m0 + step[:, None] * dm
        if np.abs(step[:, None] * dm).max() < tol:
            break
    p, rr, ml, ell = integrate(m0, tensions=tensions, gravity_s=gravity_s, **kw)  # type: ignore[arg-type]
    if np.abs(ml).max() > 1e-8:
        raise RuntimeError(f"Cosserat shooting did not converge (|M(L)| = {np.abs(ml).max():.2e} N m)")
    return p, rr, ell


@dataclass
class Departure:
    """How far the reduced model (:mod:`.physical`) is from the rod over a set of configurations:
    tip positions in the section's base frame {S} (C, 3) of the reduced model, of the rod with
    torsion (GJ = EI/(1 + ν)) and of the rod without (GJ → ∞), for the same base tensions and
    gravity (friction off: the rod has none)."""

    reduced_s: F64
    rod_s: F64
    rod_rigid_s: F64
    tension_n: F64

    @property
    def torsion_m(self) -> F64:
        """|rod − reduced|: what leaving the twist out costs (plus the discretisation below)."""
        out: F64 = np.linalg.norm(self.rod_s - self.reduced_s, axis=-1)
        return out

    @property
    def discretisation_m(self) -> F64:
        """|torsion-free rod − reduced|: lumped weight and piecewise-constant curvature."""
        out: F64 = np.linalg.norm(self.rod_rigid_s - self.reduced_s, axis=-1)
        return out


def departure(arm: PhysicalArm, q: F64, *, poisson: float | None = None, steps: int = 200) -> Departure:
    """The reduced model against the rod for motor angles q (C, 5) on ``arm`` (its friction set to
    0): the reduced model's equilibrium gives the base tensions, the rod is solved with them. The
    rod's ν: ``poisson``, else the arm's (0.33 when the arm has no twist)."""
    if poisson is None:
        poisson = arm.mech.poisson if arm.mech.poisson is not None else 0.33
    arm0 = PhysicalArm(arm.profile, replace(arm.mech, friction=0.0), arm.tol)
    qa = np.asarray(q, dtype=float).reshape(-1, 5)
    st = arm0.solve(qa)
    if not st.converged.all():
        raise RuntimeError("the reduced model did not converge")
    prob, _, _, _ = arm0.problem(qa)
    p, _, _, _ = chain(st.curvature, prob.h)
    mech = arm0.mech
    solve = functools.partial(
        solve_tensions,
        length=arm0.length,
        ei=mech.ei,
        cables=arm0.cables,
        tensions=st.tension_n,
        gravity_s=prob.gravity_s,
        line_mass=mech.section_mass / arm0.length,
        tip_mass=mech.tip_mass + mech.payload,
        steps=steps,
    )
    rod, _, _ = solve(poisson=poisson)
    rigid, _, _ = solve(poisson=-1 + 1e-9)
    return Departure(p[:, -1].copy(), rod, rigid, st.tension_n)


__all__ = ["Departure", "departure", "integrate", "solve_tensions"]
