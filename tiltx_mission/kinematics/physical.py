"""A physical arm: statics of the tendon-driven section beyond constant curvature.

The closed-form constant-curvature model (:mod:`.forward`) assumes inextensible, frictionless
tendons, no loads and the nominal geometry. This module adds what the paper names as the causes
of its model error: backbone bending stiffness and self-weight, tendon stiffness and routing
friction, an optional tip payload, and structural tolerances (section length, cable offset, spool
radii, cable lengths, tilt and telescope offsets, hinge offset). It is the arm the simulators
measure (profile section ``sim_arm``) and the model that ``tiltx-mission calibrate`` identifies.

Reduced model (what is solved)
------------------------------
The section (true length L, N segments of length h = L/N) is a chain of N circular arcs: segment j
has a constant curvature vector u_j = (u_x, u_y, 0) in its body frame (piecewise constant
curvature, inextensible and unshearable backbone). With ``Mechanics.poisson`` set (off by
default, see below) the segments are helices, u_j = (u_x, u_y, u_z): the twist u_z too. Body frames have **z along the
backbone tangent**; the base body frame {S} is {T} turned by D = diag(1, −1, −1) (the paper's {E}
at the straight pose), so a point p_S is D p_S in {T}, and the tip disc frame in {T} is D R_S.
Cable i sits at r_i = d (cos θ_i, −sin θ_i, 0) in every body frame (θ_i its angle about {T}'s +z).

Tendons run parallel to the backbone (the routing of Rucker & Webster 2011): cable i's length in
the section is ℓ_i(u) = Σ_j h (1 + u_jx r_iy − u_jy r_ix) — exact for arcs, linear in u, and for a
single arc ℓ_i = L − L κ d cos(φ − θ_i), the paper's eq continuum_tendon_Del_L. A cut at arc
length σ sees the distal part pulled by each cable's tension T_i(σ) along the tangent at the
eyelet, whose moment about the backbone is −T_i(σ) R (r_i × e_z): the same in every body frame.

Equilibrium (one 2-vector equation per segment, at its midpoint σ_j, body components x, y; the z
row with the twist):

    EI u_j,xy = [R(σ_j)ᵀ Σ_{discs k distal of σ_j} (p_k − p(σ_j)) × m_k g]_xy − Σ_i T_i(σ_j) (r_iy, −r_ix)
    GJ u_j,z  = [R(σ_j)ᵀ Σ_{discs k distal of σ_j} (p_k − p(σ_j)) × m_k g]_z

(GJ = EI/(1 + ν); tendons parallel to the backbone carry no torque, and the twist changes their
length only at second order, u_z² d²/2, left out)
with the self-weight lumped at the N discs (trapezoid: M/N at each inner disc, M/(2N) at the
tip, plus the tip mass and payload there).

* Tendon tension from the cable each spool has paid out (displacement control): the cable
  available to the section is ℓ̄_i = L + r_i q_i − β − ΔC_i(α) + δ_i (spool, telescope, tilt
  pulley of cable 1, length tolerance δ_i); the cable stretches by e_i = ℓ_i(u) − ℓ̄_i and carries
  T_i = softplus(e_i) / c_i (tension only; a softplus 0.05 N wide), c_i its compliance
  (route + section, friction-weighted) / EA.
* Friction (capstan at the eyelets): T_i(σ) = T_i(0) exp(∓μ w(σ)), w(σ) the bend angle from the
  base to σ; − for a cable hauled in (its bending part r_i q_i − β − ΔC_i < 0: friction holds
  back the pull), + for a cable paid out. Stateless (no hysteresis between moves).
* Gravity: g_U from the profile ({U} level on the bench: (0, 0, −9.81)); in the section base
  frame **g_T = R_UTᵀ g_U = R_y(α_true) g_U** (g_S = D g_T), so at tilt 0 gravity
  runs along the backbone (−z_T, the arm hangs), at tilt 90° along −x_T (x_T points up, towards
  cable 1: bending towards φ = 0 lifts the arm against gravity, φ = 180° bends it down).

Limits that follow (tested): no mass, no friction, no tolerances and stiff tendons → every
segment has the same curvature, exactly constant curvature (the closed form); zero stiffness
against weight with slack tendons → the section hangs along gravity.

Solved by damped Newton (finite-difference Jacobian over all 2N unknowns at once, batched over
configurations, backtracking on the residual, a load ramp for any configuration that does not
converge; with the twist, then a torsion homotopy). Where it departs from the Cosserat rod of
Rucker & Webster (``.cosserat``, :func:`.cosserat.departure`, figures in docs/kinematics.md): as
shipped (no twist) up to 20 mm over the workspace where gravity pulls across the bending plane
(tilt 90°), none at tilt 0 or in the vertical bending planes; with the twist under 0.5 mm at N = 10
(lumped weight, piecewise-constant curvature). The twist is not on by default: on, it changed the
emulated bench under tests that were not re-measured (docs/kinematics.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tiltx_mission.kinematics.actuators import ActuatorMap
from tiltx_mission.profile import HardwareProfile, SimArm, default_profile

F64 = NDArray[np.float64]
D_TS = np.diag([1.0, -1.0, -1.0])
"""{S} (body frame at the base, z along the backbone) → {T}."""
SLACK_WIDTH_N = 0.05
"""Smoothing width of the tension-only tendon law (softplus), in tension: a cable exactly taut
carries 0.035 N."""
SLACK_WIDTH_MIN_M = 1e-8
"""... and at least this much stretch (very stiff tendons)."""


@dataclass(frozen=True)
class Mechanics:
    """The arm's mechanical parameters, SI (``SimArm``'s defaults)."""

    links: int = 10
    ei: float = 2.0e-3  # N m²
    section_mass: float = 0.040  # kg
    tip_mass: float = 0.015  # kg
    payload: float = 0.0  # kg
    friction: float = 0.15
    tendon_ea: float = 300.0  # N
    route_length: float = 0.25  # m
    gravity_u: tuple[float, float, float] = (0.0, 0.0, -9.81)
    poisson: float | None = None
    """Poisson's ratio ν of the backbone: with a value the segments twist, GJ = EI/(1 + ν) (3
    unknowns per segment, the rod's torsion; 0.33, an isotropic backbone's, is the Cosserat
    reference's). None (the default, and ``SimArm.poisson_ratio``'s): no torsion, 2 unknowns per
    segment. docs/kinematics.md has the comparison and why it is not on by default."""


@dataclass(frozen=True)
class Tolerances:
    """True minus nominal, SI (default: none, the nominal geometry)."""

    section_length: float = 0.0
    cable_offset: float = 0.0
    spool_radius: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cable_length: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tilt_offset: float = 0.0
    telescope_offset: float = 0.0
    hinge_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


def mechanics_from_sim(sim: SimArm) -> Mechanics:
    return Mechanics(
        links=sim.links,
        ei=sim.backbone_ei_n_mm2 * 1e-6,
        section_mass=sim.section_mass_g * 1e-3,
        tip_mass=sim.tip_mass_g * 1e-3,
        payload=sim.payload_g * 1e-3,
        friction=sim.friction_coefficient,
        tendon_ea=sim.tendon_ea_n,
        route_length=sim.tendon_route_length_mm * 1e-3,
        gravity_u=sim.gravity_u_m_s2,
        poisson=sim.poisson_ratio,
    )


def tolerances_from_sim(sim: SimArm) -> Tolerances:
    def m3(v: tuple[float, float, float]) -> tuple[float, float, float]:
        return (v[0] * 1e-3, v[1] * 1e-3, v[2] * 1e-3)

    return Tolerances(
        section_length=sim.section_length_error_mm * 1e-3,
        cable_offset=sim.cable_offset_error_mm * 1e-3,
        spool_radius=m3(sim.spool_radius_error_mm),
        cable_length=m3(sim.cable_length_error_mm),
        tilt_offset=math.radians(sim.tilt_offset_deg),
        telescope_offset=sim.telescope_offset_mm * 1e-3,
        hinge_offset=m3(sim.hinge_offset_error_mm),
    )


# ---------------------------------------------------------------------------- arc kinematics
def _arc(ux: F64, uy: F64, t: float, uz: F64 | None = None) -> tuple[F64, F64]:
    """Rotation (..., 3, 3) and displacement (..., 3) of an arc of length t with body curvature
    (ux, uy, 0), tangent +z: R = I + A[ω]× + B[ω]×², p = A e_z + B (uy, −ux, 0), with
    A = sin θ/|ω|, B = (1 − cos θ)/|ω|², θ = t|ω| (no division: sinc forms). With a twist uz
    (ω = (ux, uy, uz), a helix): p = t e_z + B [ω]× e_z + C [ω]×² e_z, C = (t − A)/|ω|²."""
    if uz is not None:
        return _helix(ux, uy, uz, t)
    k2 = ux * ux + uy * uy
    theta = t * np.sqrt(k2)
    a = t * np.sinc(theta / math.pi)
    hs = np.sinc(theta / (2.0 * math.pi))
    b = 0.5 * t * t * hs * hs
    r = np.empty((*ux.shape, 3, 3))
    r[..., 0, 0] = 1.0 + b * (ux * ux - k2)
    r[..., 0, 1] = b * ux * uy
    r[..., 0, 2] = a * uy
    r[..., 1, 0] = r[..., 0, 1]
    r[..., 1, 1] = 1.0 + b * (uy * uy - k2)
    r[..., 1, 2] = -a * ux
    r[..., 2, 0] = -a * uy
    r[..., 2, 1] = a * ux
    r[..., 2, 2] = 1.0 - b * k2
    p = np.empty((*ux.shape, 3))
    p[..., 0] = b * uy
    p[..., 1] = -b * ux
    p[..., 2] = a
    return r, p


def _helix(ux: F64, uy: F64, uz: F64, t: float) -> tuple[F64, F64]:
    k2 = ux * ux + uy * uy + uz * uz
    theta = t * np.sqrt(k2)
    a = t * np.sinc(theta / math.pi)
    hs = np.sinc(theta / (2.0 * math.pi))
    b = 0.5 * t * t * hs * hs
    # C = t³ (θ − sin θ)/θ³, its series below θ = 1e-2 (1/6 − θ²/120 + θ⁴/5040)
    small = theta < 1e-2
    th = np.where(small, 1.0, theta)
    th2 = theta * theta
    c = t**3 * np.where(small, 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0, (th - np.sin(th)) / th**3)
    r = np.empty((*ux.shape, 3, 3))
    r[..., 0, 0] = 1.0 + b * (ux * ux - k2)
    r[..., 0, 1] = -a * uz + b * ux * uy
    r[..., 0, 2] = a * uy + b * ux * uz
    r[..., 1, 0] = a * uz + b * ux * uy
    r[..., 1, 1] = 1.0 + b * (uy * uy - k2)
    r[..., 1, 2] = -a * ux + b * uy * uz
    r[..., 2, 0] = -a * uy + b * ux * uz
    r[..., 2, 1] = a * ux + b * uy * uz
    r[..., 2, 2] = 1.0 + b * (uz * uz - k2)
    p = np.empty((*ux.shape, 3))
    p[..., 0] = b * uy + c * uz * ux
    p[..., 1] = -b * ux + c * uz * uy
    p[..., 2] = t + c * (uz * uz - k2)
    return r, p


def chain(u: F64, h: float) -> tuple[F64, F64, F64, F64]:
    """Disc poses and segment-midpoint poses in {S} of a chain of arcs u (..., N, 2), or of
    helices u (..., N, 3) (with the twist).

    Returns p (..., N+1, 3), R (..., N+1, 3, 3) (disc 0 = base), p_mid (..., N, 3), R_mid (..., N, 3, 3)."""
    n = u.shape[-2]
    ux, uy = u[..., 0], u[..., 1]
    uz = u[..., 2] if u.shape[-1] == 3 else None
    r_full, p_full = _arc(ux, uy, h, uz)
    r_half, p_half = _arc(ux, uy, 0.5 * h, uz)
    shape = u.shape[:-2]
    p = np.zeros((*shape, n + 1, 3))
    rr = np.zeros((*shape, n + 1, 3, 3))
    rr[..., 0, :, :] = np.eye(3)
    pm = np.empty((*shape, n, 3))
    rm = np.empty((*shape, n, 3, 3))
    for j in range(n):
        rj = rr[..., j, :, :]
        pm[..., j, :] = p[..., j, :] + np.einsum("...ab,...b->...a", rj, p_half[..., j, :])
        rm[..., j, :, :] = rj @ r_half[..., j, :, :]
        p[..., j + 1, :] = p[..., j, :] + np.einsum("...ab,...b->...a", rj, p_full[..., j, :])
        rr[..., j + 1, :, :] = rj @ r_full[..., j, :, :]
    return p, rr, pm, rm


# ---------------------------------------------------------------------------- the section problem
@dataclass
class SectionProblem:
    """One batch of section statics problems (B configurations), SI, body frame {S}.

    ``avail`` (B, 3): cable available to the section ℓ̄_i (displacement control), or ``tension``
    (B, 3): tendon tension at the section base (force control)."""

    length: float
    links: int
    cables: F64  # (3, 2): r_i (x, y) in body frames
    ei: float
    disc_masses: F64  # (N,): discs 1..N (the tip's includes tip mass and payload)
    gravity_s: F64  # (B, 3)
    friction: float
    friction_sign: F64  # (B, 3): +1 hauled in (tension falls distally), −1 paid out
    tendon_ea: float
    route: F64  # (B,) m, tendon length outside the section
    avail: F64 | None = None
    tension: F64 | None = None
    load_scale: F64 | None = None  # (B,) 0..1, the load ramp
    gj: float | None = None  # torsional stiffness [N m²]: u has 3 components per segment (None: 2)

    @property
    def components(self) -> int:
        return 2 if self.gj is None else 3

    @property
    def h(self) -> float:
        return self.length / self.links

    def take(self, idx: NDArray[np.intp]) -> SectionProblem:
        return replace(
            self,
            gravity_s=self.gravity_s[idx],
            friction_sign=self.friction_sign[idx],
            route=self.route[idx],
            avail=None if self.avail is None else self.avail[idx],
            tension=None if self.tension is None else self.tension[idx],
            load_scale=None if self.load_scale is None else self.load_scale[idx],
        )

    def tendon_lengths(self, u: F64) -> F64:
        """ℓ_i(u) (..., 3) = L + h Σ_j (u_jx r_iy − u_jy r_ix)."""
        su = u.sum(axis=-2)  # (..., 2)
        out: F64 = self.length + self.h * (su[..., None, 0] * self.cables[:, 1] - su[..., None, 1] * self.cables[:, 0])
        return out

    def wrap(self, u: F64) -> F64:
        """Bend angle from the base to each segment midpoint (..., N)."""
        k = np.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2 + 1e-12) * self.h
        out: F64 = np.cumsum(k, axis=-1) - 0.5 * k
        return out

    def base_tensions(self, u: F64, fr: F64) -> F64:
        """T_i at the section base (..., 3); ``fr`` (..., N, 3) the friction factors."""
        if self.tension is not None:
            t = self.tension
            return np.broadcast_to(t.reshape(t.shape[0], *([1] * (u.ndim - 3)), 3), (*u.shape[:-2], 3))
        assert self.avail is not None
        a = self.avail.reshape(self.avail.shape[0], *([1] * (u.ndim - 3)), 3)
        e = self.tendon_lengths(u) - a
        route = self.route.reshape(self.route.shape[0], *([1] * (u.ndim - 3)), 1)
        compliance = (route + self.h * fr.sum(axis=-2)) / self.tendon_ea
        width = np.maximum(SLACK_WIDTH_N * compliance, SLACK_WIDTH_MIN_M)
        out: F64 = width * np.logaddexp(0.0, e / width) / compliance
        return out

    def residual(self, u: F64) -> F64:
        """(..., N, 2) moment balance per segment [N m], leading axis = batch B; (..., N, 3) with
        the twist (GJ u_z = the z moment of the weight: parallel tendons carry no torque)."""
        extra = u.ndim - 3
        bshape = (u.shape[0], *([1] * extra))
        p, _, pm, rm = chain(u, self.h)
        g = self.gravity_s.reshape(*bshape, 3)
        if self.load_scale is not None:
            g = g * self.load_scale.reshape(*bshape, 1)
        f = self.disc_masses[:, None] * g[..., None, :]  # (..., N, 3)
        xf = np.cross(p[..., 1:, :], f)
        s1 = np.cumsum(xf[..., ::-1, :], axis=-2)[..., ::-1, :]
        sf = np.cumsum(f[..., ::-1, :], axis=-2)[..., ::-1, :]
        mg = s1 - np.cross(pm, sf)  # (..., N, 3) in {S}
        mloc = np.einsum("...ba,...b->...a", rm[..., :, : self.components], mg)  # R_midᵀ M (x, y[, z])
        sign = self.friction_sign.reshape(*bshape, 1, 3)
        fr = np.exp(-self.friction * sign * self.wrap(u)[..., None])  # (..., N, 3)
        t0 = self.base_tensions(u, fr)  # (..., 3)
        if self.load_scale is not None and self.tension is not None:
            t0 = t0 * self.load_scale.reshape(*bshape, 1)
        t = t0[..., None, :] * fr  # (..., N, 3)
        arm = np.stack([self.cables[:, 1], -self.cables[:, 0]], axis=-1)  # (3, 2): (r_y, −r_x)
        tendon = np.einsum("...ni,ic->...nc", t, arm)
        if self.gj is None:
            out: F64 = self.ei * u - mloc + tendon
            return out
        out = np.empty_like(u)
        out[..., :2] = self.ei * u[..., :2] - mloc[..., :2] + tendon
        out[..., 2] = self.gj * u[..., 2] - mloc[..., 2]
        return out


@dataclass
class SolveInfo:
    iterations: int = 0
    converged: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))
    ramped: int = 0


def residual_jacobian(prob: SectionProblem, u: F64) -> tuple[F64, F64]:
    """Residual (B, 2N) and its Jacobian d r / d u (B, 2N, 2N) by forward differences (all
    columns in one batched evaluation)."""
    b, n = u.shape[0], u.shape[1]
    m = u.shape[2] * n
    eps = 1e-7 * (1.0 + np.abs(u).max(axis=(1, 2)))
    pert = np.repeat(u[:, None], m + 1, axis=1)
    idx = np.arange(m)
    pert.reshape(b, m + 1, m)[:, idx + 1, idx] += eps[:, None]
    res = prob.residual(pert).reshape(b, m + 1, m)
    r0 = res[:, 0]
    jac = np.swapaxes((res[:, 1:] - r0[:, None]) / eps[:, None, None], 1, 2)
    return r0, jac


def _newton(prob: SectionProblem, u0: F64, *, max_iter: int, tol: float) -> tuple[F64, NDArray[np.bool_], int]:
    u = u0.copy()
    b, n = u.shape[0], u.shape[1]
    m = u.shape[2] * n
    conv = np.zeros(b, dtype=bool)
    active = np.arange(b)
    its = 0
    scale = prob.ei
    tendon_floor = 1e-13 * prob.tendon_ea * float(np.abs(prob.cables).max())
    for its in range(1, max_iter + 1):  # noqa: B007
        sub = prob.take(active)
        ua = u[active]
        r0, jac = residual_jacobian(sub, ua)
        try:
            du = np.linalg.solve(jac, -r0[..., None])[..., 0]
        except np.linalg.LinAlgError:
            du = np.linalg.lstsq(jac[0], -r0[0], rcond=None)[0][None] if len(active) == 1 else -r0 / scale
        n0 = np.linalg.norm(r0, axis=-1)
        step = np.ones(len(active))
        trial = ua + du.reshape(ua.shape)
        for _ in range(40):
            with np.errstate(over="ignore", invalid="ignore"):
                nt = np.linalg.norm(sub.residual(trial).reshape(len(active), m), axis=-1)
            bad = ~(nt <= n0 * (1.0 - 1e-4 * step)) & (n0 > 1e-14 * scale)
            if not bad.any():
                break
            step[bad] *= 0.5
            trial[bad] = ua[bad] + step[bad, None, None] * du.reshape(ua.shape)[bad]
        else:
            trial[bad] = ua[bad]
            step[bad] = 0.0
        u[active] = trial
        dmax = np.abs(step[:, None] * du).max(axis=-1)
        # round-off floor of the residual [N m]: bending moments, and tendon forces of a stiff cable
        floor = 1e-12 + 1e-10 * scale * (1.0 + np.abs(ua).max(axis=(1, 2))) + tendon_floor
        done = ((dmax < tol) & (step > 0)) | (n0 < floor)
        conv[active[done]] = True
        active = active[~done]
        if len(active) == 0:
            break
    return u, conv, its


def solve_section(
    prob: SectionProblem, u0: F64, *, max_iter: int = 40, tol: float = 1e-9, ramp: bool = True
) -> tuple[F64, SolveInfo]:
    """Equilibrium curvatures u (B, N, 2) (or (B, N, 3) with the twist) from the guess ``u0``;
    stragglers: a load ramp, then (with the twist) a torsion homotopy."""
    u, conv, its = _newton(prob, u0, max_iter=max_iter, tol=tol)
    info = SolveInfo(iterations=its, converged=conv)
    if ramp and not conv.all():
        bad = np.flatnonzero(~conv)
        sub = prob.take(bad)
        ub = np.zeros_like(u[bad])
        ok = np.ones(len(bad), dtype=bool)
        for lam in (0.1, 0.25, 0.5, 0.75, 1.0):
            sub.load_scale = np.full(len(bad), lam)
            ub, c, k = _newton(sub, ub, max_iter=max_iter, tol=tol)
            ok &= c
            info.iterations += k
        u[bad] = ub
        conv[bad] = ok
        info.ramped = len(bad)
    if ramp and prob.gj is not None and not conv.all():
        bad = np.flatnonzero(~conv)
        ub, ok, k = _twist_homotopy(prob.take(bad), np.zeros_like(u[bad]), max_iter=max_iter, tol=tol)
        info.iterations += k
        u[bad[ok]] = ub[ok]
        conv[bad] = ok
    return u, info


TWIST_STEPS = (100.0, 30.0, 10.0, 5.0, 3.0, 2.0, 1.5, 1.3, 1.2, 1.15, 1.1, 1.07, 1.05, 1.03, 1.02, 1.01, 1.0)
"""GJ multiples of the torsion homotopy: near a lateral-torsional fold (a large bend held up against
gravity at tilt 90°, the arm rolls over: tens of degrees of twist) the twist grows steeply as GJ
comes down, and Newton from straight misses the equilibrium; from a stiffer one it does not."""


def _twist_homotopy(prob: SectionProblem, u0: F64, *, max_iter: int, tol: float) -> tuple[F64, NDArray[np.bool_], int]:
    """From torsion 100× stiffer (under a load ramp) down to the problem's GJ in steps."""
    assert prob.gj is not None
    gj = prob.gj
    ub = u0
    its = 0
    sub = replace(prob, gj=gj * TWIST_STEPS[0])
    for lam in (0.1, 0.25, 0.5, 0.75, 1.0):
        sub.load_scale = np.full(len(ub), lam)
        ub, c, k = _newton(sub, ub, max_iter=max_iter, tol=tol)
        its += k
    ok = c.copy()
    for f in TWIST_STEPS[1:]:
        step = replace(prob, gj=gj * f)
        un, c, k = _newton(step, ub, max_iter=max_iter, tol=tol)
        its += k
        ub = np.where(c[:, None, None], un, ub)
        ok &= c
    return ub, ok, its


# ---------------------------------------------------------------------------- the arm
@dataclass
class ArmState:
    """Result of :meth:`PhysicalArm.solve`, batch shape (...)."""

    tip_u: F64  # (..., 3) tip position in {U}
    disc_r_u: F64  # (..., 3, 3) tip disc orientation in {U} (z = tangent, as ArmModel.disc_pose_u)
    curvature: F64  # (..., N, 2) body curvature per segment [1/m] ((..., N, 3) with the twist)
    tension_n: F64  # (..., 3) tendon tension at the section base
    converged: NDArray[np.bool_]
    iterations: int
    true_tilt_rad: F64
    true_extension_m: F64

    @property
    def pose_u(self) -> F64:
        t = np.zeros((*self.tip_u.shape[:-1], 4, 4))
        t[..., :3, :3] = self.disc_r_u
        t[..., :3, 3] = self.tip_u
        t[..., 3, 3] = 1.0
        return t


class PhysicalArm:
    """The statics model for a profile: nominal geometry from ``geometry``/``drives``, mechanics
    and tolerances from ``sim_arm`` (or given). Inputs are the motor angles q1..q5 the nominal
    profile commands (``ArmModel.config_to_motors``)."""

    def __init__(
        self,
        profile: HardwareProfile | None = None,
        mechanics: Mechanics | None = None,
        tolerances: Tolerances | None = None,
    ) -> None:
        self.profile = profile if profile is not None else default_profile()
        sim = self.profile.sim_arm
        self.mech = mechanics if mechanics is not None else mechanics_from_sim(sim)
        self.tol = tolerances if tolerances is not None else tolerances_from_sim(sim)
        g = self.profile.geometry
        self.nominal = ActuatorMap(self.profile)
        self.length = g.section_length_m + self.tol.section_length
        self.d = g.cable_offset_m + self.tol.cable_offset
        th = np.array(g.cable_angles_rad)
        self.cables = self.d * np.stack([np.cos(th), -np.sin(th)], axis=1)  # r_i in {S}
        self.spool = np.array(self.profile.drives.spool_radius_m) + np.array(self.tol.spool_radius)
        self.s = g.s_m + self.tol.telescope_offset
        self.hinge = np.array(g.hinge_offset.m) + np.array(self.tol.hinge_offset)
        n = self.mech.links
        masses = np.full(n, self.mech.section_mass / n)
        masses[-1] = self.mech.section_mass / (2 * n) + self.mech.tip_mass + self.mech.payload
        self.disc_masses = masses
        self._ls = np.linalg.pinv(-self.length * np.stack([np.cos(th), np.sin(th)], axis=1))  # CC guess

    # -- inputs
    def _true_axes(self, q: F64) -> tuple[F64, F64]:
        alpha = self.nominal.tilt_sign * q[..., 3] / self.nominal.worm + self.tol.tilt_offset
        beta = self.nominal.tele_sign * self.nominal.tele_m_per_rad * q[..., 4]
        return alpha, beta

    def bending_payout(self, q: F64) -> tuple[F64, F64, F64]:
        """(α, β, b) with b (..., 3) the cable each spool makes available to the section beyond
        the straight length: r_i q_i − β − ΔC_i(α) + δ_i."""
        alpha, beta = self._true_axes(q)
        b = q[..., :3] * self.spool - beta[..., None]
        b[..., 0] -= self.nominal.tilt_path_length(alpha) - self.nominal.c_tilt_zero
        b = b + np.array(self.tol.cable_length)
        return alpha, beta, b

    def motors_for(self, alpha: ArrayLike, beta: ArrayLike, lengths: ArrayLike, tensions: ArrayLike) -> F64:
        """Motor angles q (..., 5) for which this arm, **frictionless**, holds its section's cables
        ``lengths`` (..., 3) long [m] at the base tensions ``tensions`` (..., 3) [N], at the true
        tilt ``alpha`` and extension ``beta`` — the inverse of the displacement-control law (the
        cable paid out ℓ̄_i = ℓ_i − e_i(T_i), e_i the stretch of the softplus tendon law, then
        :meth:`bending_payout`): to drive this model with the shape of another rod model (a
        cross-check) or a measured one. A tension ≤ 0 means a slack cable: 1 mm of slack."""
        a = np.asarray(alpha, dtype=np.float64)
        bt = np.asarray(beta, dtype=np.float64)
        ell = np.asarray(lengths, dtype=np.float64)
        t = np.asarray(tensions, dtype=np.float64)
        a, bt = np.broadcast_arrays(a, bt)
        compliance = (self.mech.route_length + self.s + bt[..., None] + self.length) / self.mech.tendon_ea
        width = np.maximum(SLACK_WIDTH_N * compliance, SLACK_WIDTH_MIN_M)
        x = np.maximum(t, 1e-300) * compliance / width
        # e = width · log(expm1(T c / width)), the softplus inverted (its large-x form above 30)
        stretch = np.where(t > 0.0, width * np.where(x > 30.0, x, np.log(np.expm1(np.minimum(x, 30.0)))), -1e-3)
        b = ell - stretch - self.length - np.array(self.tol.cable_length)
        b[..., 0] += self.nominal.tilt_path_length(a) - self.nominal.c_tilt_zero
        b = b + bt[..., None]
        q = np.empty((*b.shape[:-1], 5))
        q[..., :3] = b / self.spool
        q[..., 3] = self.nominal.tilt_sign * self.nominal.worm * (a - self.tol.tilt_offset)
        q[..., 4] = self.nominal.tele_sign * bt / self.nominal.tele_m_per_rad
        return q

    def problem(self, q: F64) -> tuple[SectionProblem, F64, F64, F64]:
        """The section problem for motor angles q (B, 5), with (α, β, b)."""
        alpha, beta, b = self.bending_payout(q)
        g_u = np.array(self.mech.gravity_u)
        ca, sa = np.cos(alpha), np.sin(alpha)
        # g_T = R_y(α) g_U ; g_S = D g_T
        g_t = np.stack([ca * g_u[0] + sa * g_u[2], np.full_like(ca, g_u[1]), -sa * g_u[0] + ca * g_u[2]], axis=-1)
        g_s = g_t @ D_TS
        prob = SectionProblem(
            length=self.length,
            links=self.mech.links,
            cables=self.cables,
            ei=self.mech.ei,
            disc_masses=self.disc_masses,
            gravity_s=g_s,
            friction=self.mech.friction,
            friction_sign=np.where(b < 0.0, 1.0, -1.0),
            tendon_ea=self.mech.tendon_ea,
            route=self.mech.route_length + self.s + beta,
            avail=self.length + b,
            gj=None if self.mech.poisson is None else self.mech.ei / (1.0 + self.mech.poisson),
        )
        return prob, alpha, beta, b

    def guess(self, b: F64) -> F64:
        """Constant-curvature start (B, N, 2) from the bending payouts b (B, 3):
        b_i = −L d (κ cos φ cos θ_i + κ sin φ sin θ_i), body curvature ω = κ (sin φ, cos φ)."""
        v = (b / self.d) @ self._ls.T  # (κ cos φ, κ sin φ)
        u = np.stack([v[..., 1], v[..., 0], *([np.zeros_like(v[..., 0])] if self.components == 3 else [])], axis=-1)
        return np.repeat(u[:, None, :], self.mech.links, axis=1)

    @property
    def components(self) -> int:
        """Unknowns per segment: 2 (bending), 3 with the twist (``Mechanics.poisson``)."""
        return 2 if self.mech.poisson is None else 3

    # -- solve
    def solve(self, q: ArrayLike, *, guess: F64 | None = None, max_iter: int = 40, ramp: bool = True) -> ArmState:
        """Equilibrium of the arm for motor angles q (..., 5) [rad]. ``guess``: curvatures
        (..., N, 2) to start from (a previous solution); without, constant curvature."""
        qa = np.asarray(q, dtype=np.float64)
        shape = qa.shape[:-1]
        flat = qa.reshape(-1, 5)
        prob, alpha, beta, b = self.problem(flat)
        nc = self.components
        u0 = self.guess(b) if guess is None else np.asarray(guess, dtype=np.float64).reshape(-1, self.mech.links, nc)
        u, info = solve_section(prob, u0, max_iter=max_iter, ramp=ramp)
        p, rr, _, _ = chain(u, prob.h)
        fr = np.exp(-prob.friction * prob.friction_sign[:, None, :] * prob.wrap(u)[..., None])
        tension = prob.base_tensions(u, fr)
        tip_u, disc_r = self.to_u(p[:, -1], rr[:, -1], alpha, beta)
        n = self.mech.links
        return ArmState(
            tip_u=tip_u.reshape((*shape, 3)),
            disc_r_u=disc_r.reshape((*shape, 3, 3)),
            curvature=u.reshape((*shape, n, nc)),
            tension_n=tension.reshape((*shape, 3)),
            converged=info.converged.reshape(shape),
            iterations=info.iterations,
            true_tilt_rad=alpha.reshape(shape),
            true_extension_m=beta.reshape(shape),
        )

    def to_u(self, p_s: F64, r_s: F64, alpha: F64, beta: F64) -> tuple[F64, F64]:
        """Points (B, 3) and rotations (B, 3, 3) of {S} → {U} through the true chain."""
        ca, sa = np.cos(alpha), np.sin(alpha)
        rut = np.zeros((*alpha.shape, 3, 3))  # R_y(−α)
        rut[..., 0, 0] = ca
        rut[..., 0, 2] = -sa
        rut[..., 1, 1] = 1.0
        rut[..., 2, 0] = sa
        rut[..., 2, 2] = ca
        p_t = p_s @ D_TS
        p_t[..., 2] -= self.s + beta
        h = np.array([self.hinge[0], self.hinge[1], -self.hinge[2]])
        tip = np.einsum("...ab,...b->...a", rut, p_t) + h
        rot = rut @ D_TS @ r_s
        return tip, rot

    def solve_config(self, tilt: ArrayLike, ext: ArrayLike, kappa: ArrayLike, phi: ArrayLike) -> ArmState:
        """The arm when the nominal profile commands this configuration (tilt, extension, κ, φ)."""
        a, b, k, p = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (tilt, ext, kappa, phi)))
        return self.solve(self.nominal.config_to_motors(a, b, k, p))

    def backbone_points_u(self, state: ArmState) -> F64:
        """Disc centres (..., N+1, 3) in {U} of a solved state (for drawing)."""
        u = state.curvature.reshape(-1, self.mech.links, self.components)
        p, rr, _, _ = chain(u, self.length / self.mech.links)
        a = state.true_tilt_rad.reshape(-1)
        b = state.true_extension_m.reshape(-1)
        n1 = self.mech.links + 1
        pts, _ = self.to_u(p.reshape(-1, 3), rr.reshape(-1, 3, 3), np.repeat(a, n1), np.repeat(b, n1))
        return pts.reshape((*state.tip_u.shape[:-1], n1, 3))


__all__ = [
    "D_TS",
    "ArmState",
    "Mechanics",
    "PhysicalArm",
    "SectionProblem",
    "Tolerances",
    "chain",
    "mechanics_from_sim",
    "residual_jacobian",
    "solve_section",
    "tolerances_from_sim",
]
