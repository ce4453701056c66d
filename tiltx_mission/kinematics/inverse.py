"""Inverse kinematics: a tip position in {H} (or {U}) → configuration (α, β, κ, φ), batched.

The arm has 4 DOF (tilt α, extension β, curvature κ, bend-plane angle φ) for a 3-D tip
position, so with both α and β free there is a one-parameter family of solutions. Policy:

1. ``tilt`` and ``extension`` given: 2 DOF left; the tip must lie on the section's reachable
   surface. Closed form: in {T}, φ = atan2(y, x) and κℓ = 2 atan2(√(x²+y²), −z) (the chord from
   the section base to the tip makes half the bend angle with the base axis).
2. ``tilt`` given, extension free: in {B}, φ = atan2(y, x), κℓ from the radial distance
   r = ℓ(1 − cos κℓ)/(κℓ) (one monotone 1-D solve), then β from the depth.
3. ``extension`` given, tilt free: the tip's distance R from the hinge does not depend on α or φ,
   R² = r(κℓ)² + (s + β + ℓ sin(κℓ)/(κℓ))², which fixes κ (1-D solve); α then follows.
4. both free (the default): **least bending** — the smallest |κ| that reaches the target within
   every limit. The extension follows from R, the tilt points the arm at the target; when the
   target is closer than the straight arm at minimum extension, off the hinge's x–z plane, or
   outside the tilt range, the arm bends just enough. Of the two tilts that reach with that
   bending, the smaller one is taken (the arm hangs lower, nearer the vehicle's centre of gravity).

Every solution is checked by forward kinematics (``error_m``) and against the limits. A target
that cannot be reached raises :class:`Unreachable` with the nearest reachable point (found by a
bounded Levenberg–Marquardt search over the free variables, started from the best few points of a
coarse workspace grid) and its distance. Tendon travel is checked after solving (it cannot bind on
the default profile); the nearest-point search covers only the tilt, extension and curvature bounds.

Curvature is searched in [0, min(κ_max, 2.3/ℓ)]: r(κℓ) rises monotonically only up to κℓ ≈ 2.33 rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tiltx_mission.errors import LimitError

F64 = NDArray[np.float64]

IK_TOLERANCE_M = 1e-6
"""A solution whose forward kinematics misses the target by more than this is unreachable."""

THETA_CAP = 2.3
"""Largest bend angle κℓ the IK searches (r(θ) = (1 − cos θ)/θ peaks at θ ≈ 2.33 rad)."""


class Unreachable(LimitError):
    """The target cannot be reached within the profile's limits.

    ``nearest``: nearest reachable point, in the frame the target was given in ((..., 3), m);
    ``distance_m``: its distance from the target ((...,), 0 where reachable); ``mask``: True for the
    unreachable targets; ``solution``: the :class:`IKSolution` whose tips are the nearest points."""

    def __init__(
        self, message: str, nearest: F64, distance_m: F64, mask: NDArray[np.bool_], solution: IKSolution, frame: str
    ) -> None:
        super().__init__(message)
        self.nearest = nearest
        self.distance_m = distance_m
        self.mask = mask
        self.solution = solution
        self.frame = frame


@dataclass(frozen=True)
class IKSolution:
    """Configurations (arrays of the target's batch shape) and how well they reach.

    ``error_m``: distance between the configuration's tip and the target; ``reachable``: within
    limits and error ≤ IK_TOLERANCE_M; ``tip_u``: the configuration's tip in {U}."""

    tilt_rad: F64
    extension_m: F64
    kappa_per_m: F64
    phi_rad: F64
    error_m: F64
    reachable: NDArray[np.bool_]
    tip_u: F64
    approach_error_rad: F64 | None = None
    """Angle between the tip tangent and the requested approach direction (when one was given)."""

    def config(self) -> tuple[F64, F64, F64, F64]:
        return self.tilt_rad, self.extension_m, self.kappa_per_m, self.phi_rad


# ---------------------------------------------------------------------------- 1-D helpers
def _f_s(theta: F64) -> tuple[F64, F64]:
    """f(θ) = (1 − cos θ)/θ and S(θ) = sin θ/θ, exact at 0."""
    h = 0.5 * theta
    sh, ch = np.sin(h), np.cos(h)
    sinc = np.ones_like(h)
    np.divide(sh, h, out=sinc, where=h != 0)
    return sh * sinc, sinc * ch


def _terms(theta: F64) -> tuple[F64, F64, F64, F64]:
    """f, S and their derivatives f'(θ) = (sin θ − f)/θ, S'(θ) = (cos θ − S)/θ (f' = ½, S' = 0 at 0).

    Values are exact (half-angle forms); the derivatives only steer Newton steps."""
    h = 0.5 * theta
    sh, ch = np.sin(h), np.cos(h)
    zero = h == 0
    hs = np.where(zero, 1.0, h)
    sinc = np.where(zero, 1.0, sh / hs)
    f = sh * sinc
    s = sinc * ch
    ts = 2.0 * hs
    df = np.where(zero, 0.5, (2.0 * sh * ch - f) / ts)
    ds = np.where(zero, 0.0, (1.0 - 2.0 * sh * sh - s) / ts)
    return f, s, df, ds


def _solve_decreasing(g: Callable[[F64], tuple[F64, F64]], lo: F64, hi: F64, x0: F64, iters: int = 60) -> F64:
    """Root of a decreasing g on [lo, hi] (g(lo) ≥ 0 ≥ g(hi)) by Newton safeguarded with bisection."""
    lo, hi = lo.copy(), hi.copy()
    x = np.clip(x0, lo, hi)
    for _ in range(iters):
        val, der = g(x)
        pos = val > 0
        lo = np.where(pos, x, lo)
        hi = np.where(pos, hi, x)
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = x - val / der
        bad = ~((xn > lo) & (xn < hi))
        if np.any(bad):
            xn = np.where(bad, 0.5 * (lo + hi), xn)
        done = not np.any(np.abs(xn - x) > 1e-14)
        x = xn
        if done:
            break
    return x


def _finv(rho: F64, theta_max: float) -> F64:
    """θ in [0, θ_max] with f(θ) = ρ (ρ clipped to [0, f(θ_max)])."""
    fmax = float(_f_s(np.array(theta_max))[0])
    out = np.where(rho >= fmax, theta_max, 0.0)
    sel = np.flatnonzero((rho > 0) & (rho < fmax))
    if sel.size:
        r = rho[sel]

        def g(t: F64) -> tuple[F64, F64]:
            f, _, df, _ = _terms(t)
            return r - f, -df

        zero = np.zeros_like(r)
        out[sel] = _solve_decreasing(g, zero, zero + theta_max, 2.0 * r)
    return out


def _theta_for_distance(dist: F64, c: F64 | float, length: float, theta_max: float, straight_tol_m: float = 0.0) -> F64:
    """θ in [0, θ_max] with ‖tip_B‖ = dist, where ‖tip_B‖² = (ℓ f)² + (c + ℓ S)², c = s + β
    (decreasing in θ). Where dist ≥ c + ℓ − straight_tol_m returns 0; where dist is below the
    θ_max value, θ_max. (Near straight, dist changes only with θ²: a tolerance there is only safe
    where the tilt then aims the arm at the target, as in the both-free policy.)"""
    cc = np.broadcast_to(np.asarray(c, dtype=np.float64), dist.shape)
    g0 = (cc + length) ** 2 - dist * dist
    f_m, s_m = _f_s(np.array(theta_max))
    g_m = (length * f_m) ** 2 + (cc + length * s_m) ** 2 - dist * dist
    out = np.where(g_m >= 0, theta_max, 0.0)
    sel = np.flatnonzero((g0 > 2.0 * straight_tol_m * (cc + length)) & (g_m < 0))
    if sel.size:
        d2 = dist[sel] ** 2
        cs = cc[sel]

        def g(t: F64) -> tuple[F64, F64]:
            f, s, df, ds = _terms(t)
            z = cs + length * s
            return (length * f) ** 2 + z * z - d2, 2 * length * length * f * df + 2 * z * length * ds

        quad = (cs + length) * length / 3.0 - length * length / 4.0
        x0 = np.sqrt(g0[sel] / np.maximum(quad, 1e-12))
        zero = np.zeros_like(d2)
        out[sel] = _solve_decreasing(g, zero, zero + theta_max, x0)
    return out


# ---------------------------------------------------------------------------- the solver
@dataclass(frozen=True)
class Bounds:
    s: float
    length: float
    tilt: tuple[float, float]
    extension: tuple[float, float]
    kappa_max: float


class InverseSolver:
    """Batched IK for targets in {H}. ``tip_h(α, β, κ, φ)`` is the model's FK tip in {H}."""

    def __init__(self, bounds: Bounds, tip_h: Callable[[F64, F64, F64, F64], F64]) -> None:
        self.b = bounds
        self.tip_h = tip_h
        self.theta_max = min(bounds.kappa_max * bounds.length, THETA_CAP)
        self._seeds: dict[tuple[float | None, float | None], tuple[F64, F64]] = {}

    # closed-form / 1-D cases; each returns (α, β, θ, φ) arrays (possibly out of bounds)
    def _rotate_to_b(self, p: F64, alpha: F64) -> F64:
        ca, sa = np.cos(alpha), np.sin(alpha)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        return np.stack([ca * x + sa * z, y, -sa * x + ca * z], axis=-1)

    def _pick_tilt(self, psi: F64, gamma_abs: F64) -> F64:
        lo, hi = self.b.tilt
        tol = 1e-9
        a1 = psi - gamma_abs
        a2 = psi + gamma_abs
        ok1 = (a1 >= lo - tol) & (a1 <= hi + tol)
        alpha = np.where(ok1, a1, a2)
        return np.asarray(alpha)

    def _both_free(self, p: F64) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
        """Least bending θ* = max(θ_y, θ_β, θ_tilt) (see the module docs); also whether the
        lateral offset is the binding bound (then the tilt points straight at the target)."""
        b, L = self.b, self.b.length
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        big_r = np.sqrt(x * x + y * y + z * z)
        psi = np.arctan2(x, -z)
        lo, hi = b.tilt
        th_y = _finv(np.abs(y) / L, self.theta_max)
        # within 1e-10 m of the straight reach counts as straight (no bend from a rounding error)
        th_b = _theta_for_distance(big_r, b.s + b.extension[0], L, self.theta_max, straight_tol_m=1e-10)
        g_low = np.maximum(0.0, np.maximum(lo - psi, psi - hi))
        r_req = np.sqrt((y * np.cos(g_low)) ** 2 + (big_r * np.sin(g_low)) ** 2)
        th_t = _finv(np.where(g_low > 0, r_req / L, 0.0), self.theta_max)
        other = np.maximum(th_b, th_t)
        theta = np.maximum(th_y, other)
        return theta, big_r, psi, th_y > other

    def _tilt_from_theta(self, p: F64, theta: F64, big_r: F64, psi: F64, aim: NDArray[np.bool_] | None = None) -> F64:
        L = self.b.length
        f, _s = _f_s(theta)
        r = L * f
        c = np.sqrt(np.maximum(big_r * big_r - r * r, 0.0))
        gamma = np.arctan2(np.sqrt(np.maximum(r * r - p[:, 1] ** 2, 0.0)), c)
        if aim is not None:
            gamma = np.where(aim, 0.0, gamma)
        return self._pick_tilt(psi, gamma)

    def _family(self, p: F64, theta: F64, sign: float) -> tuple[F64, F64, F64, NDArray[np.bool_]]:
        """Both-free solutions at bend angles θ (N, K) for targets p (N, 3): (α, β, tangent in {H}
        (N, K, 3), valid). ``sign`` +1 takes the tilt ψ − |γ|, −1 the tilt ψ + |γ|."""
        b, L = self.b, self.b.length
        x, y, z = (p[:, i : i + 1] for i in range(3))
        big_r = np.sqrt(x * x + y * y + z * z)
        psi = np.arctan2(x, -z)
        f, sf = _f_s(theta)
        r = L * f
        c = np.sqrt(np.maximum(big_r * big_r - r * r, 0.0))
        beta = c - b.s - L * sf
        gamma = np.arctan2(np.sqrt(np.maximum(r * r - y * y, 0.0)), c)
        alpha = psi - sign * gamma
        tol = 1e-9
        valid = (alpha >= b.tilt[0] - tol) & (alpha <= b.tilt[1] + tol)
        valid &= (beta >= b.extension[0] - tol) & (beta <= b.extension[1] + tol) & (r * r >= y * y - 1e-18)
        ca, sa = np.cos(alpha), np.sin(alpha)
        xb = ca * x + sa * z
        phi = np.arctan2(y, xb)
        st, ct = np.sin(theta), np.cos(theta)
        tb = np.stack([st * np.cos(phi), st * np.sin(phi), -ct], axis=-1)
        tan_h = np.stack([ca * tb[..., 0] - sa * tb[..., 2], tb[..., 1], sa * tb[..., 0] + ca * tb[..., 2]], axis=-1)
        return alpha, beta, tan_h, valid

    def _theta_for_gamma(self, p: F64, g: F64) -> F64:
        """Bend angle at which the tilt offset |γ| of the both-free family reaches g (|γ| grows with θ)."""
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        big_r = np.sqrt(x * x + y * y + z * z)
        gc = np.clip(g, 0.0, 0.5 * math.pi)
        r_req = np.sqrt((y * np.cos(gc)) ** 2 + (big_r * np.sin(gc)) ** 2)
        return _finv(r_req / self.b.length, self.theta_max)

    def _best_approach(self, p: F64, theta_lo: F64, approach: F64, samples: int = 33) -> tuple[F64, F64]:
        """Among the both-free solutions (θ ≥ θ_lo) the one whose tip tangent is nearest the
        approach direction (N, 3, unit): (θ, α). Each tilt branch has a θ interval (extension and
        tilt bounds); grid over it, then golden-section refinement inside it."""
        b, L = self.b, self.b.length
        n = p.shape[0]
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        big_r = np.sqrt(x * x + y * y + z * z)
        psi = np.arctan2(x, -z)
        th_beta = _theta_for_distance(big_r, b.s + b.extension[1], L, self.theta_max)
        lo_t, hi_t = b.tilt
        g = (math.sqrt(5.0) - 1.0) / 2.0
        best_cost = np.full(n, np.inf)
        best_theta, best_alpha = theta_lo.copy(), np.zeros(n)
        frac = np.linspace(0.0, 1.0, samples)
        rows = np.arange(n)
        for sign in (1.0, -1.0):
            # α = ψ − sign·|γ| in [lo_t, hi_t]  ⇔  |γ| in [g_min, g_max]
            g_max = psi - lo_t if sign > 0 else hi_t - psi
            g_min = psi - hi_t if sign > 0 else lo_t - psi
            t_lo = np.maximum(theta_lo, np.where(g_min > 0, self._theta_for_gamma(p, g_min), 0.0))
            t_hi = np.minimum(th_beta, self._theta_for_gamma(p, g_max))
            ok = (g_max >= -1e-12) & (t_hi >= t_lo - 1e-12)
            t_hi = np.maximum(t_hi, t_lo)
            grid = t_lo[:, None] + (t_hi - t_lo)[:, None] * frac[None, :]
            _, _, tan_h, valid = self._family(p, grid, sign)
            cost = np.where(valid, -(tan_h * approach[:, None, :]).sum(-1), np.inf)
            jbest = np.argmin(cost, axis=1)
            step = (t_hi - t_lo) / (samples - 1)
            lo = np.maximum(grid[rows, jbest] - step, t_lo)
            hi = np.minimum(grid[rows, jbest] + step, t_hi)

            def cost_at(t: F64, sign: float = sign) -> F64:
                _, _, th, val = self._family(p, t[:, None], sign)
                c = -(th[:, 0, :] * approach).sum(-1)
                return np.asarray(np.where(val[:, 0], c, np.inf))

            for _ in range(40):
                t1, t2 = hi - g * (hi - lo), lo + g * (hi - lo)
                left = cost_at(t1) <= cost_at(t2)
                hi = np.where(left, t2, hi)
                lo = np.where(left, lo, t1)
            cands = [(grid[rows, jbest], cost[rows, jbest]), (0.5 * (lo + hi), cost_at(0.5 * (lo + hi)))]
            for t_c, c_c in cands:
                better = ok & (c_c < best_cost)
                if np.any(better):
                    a_c = self._family(p, t_c[:, None], sign)[0][:, 0]
                    best_cost = np.where(better, c_c, best_cost)
                    best_theta = np.where(better, t_c, best_theta)
                    best_alpha = np.where(better, a_c, best_alpha)
        none = ~np.isfinite(best_cost)
        if np.any(none):  # no valid branch found: keep the least-bending solution
            psi_n = psi[none]
            best_theta[none] = theta_lo[none]
            best_alpha[none] = self._tilt_from_theta(p[none], theta_lo[none], big_r[none], psi_n)
        return best_theta, best_alpha

    def solve_h(
        self, p: F64, tilt: float | None, extension: float | None, approach: F64 | None = None
    ) -> tuple[F64, F64, F64, F64]:
        """Flat targets (N, 3) in {H} → flat (α, β, κ, φ), not yet checked. ``approach`` (N, 3)
        unit vectors in {H} select, when tilt and extension are both free, the solution whose
        tip tangent is nearest that direction instead of the least-bending one."""
        b, L = self.b, self.b.length
        n = p.shape[0]
        if tilt is not None:
            alpha = np.full(n, float(tilt))
            pb = self._rotate_to_b(p, alpha)
            if extension is not None:
                beta = np.full(n, float(extension))
                xt, yt, zt = pb[:, 0], pb[:, 1], pb[:, 2] + b.s + beta
                theta = 2.0 * np.arctan2(np.hypot(xt, yt), -zt)
            else:
                xt, yt = pb[:, 0], pb[:, 1]
                theta = _finv(np.hypot(xt, yt) / L, self.theta_max)
                _, s = _f_s(theta)
                beta = -pb[:, 2] - b.s - L * s
        else:
            x, y, z = p[:, 0], p[:, 1], p[:, 2]
            big_r = np.sqrt(x * x + y * y + z * z)
            psi = np.arctan2(x, -z)
            if extension is not None:
                beta = np.full(n, float(extension))
                theta = _theta_for_distance(big_r, b.s + beta, L, self.theta_max)
            else:
                theta, big_r, psi, aim = self._both_free(p)
                if approach is not None:
                    theta, alpha_a = self._best_approach(p, theta, approach)
                f, s = _f_s(theta)
                beta = np.sqrt(np.maximum(big_r * big_r - (L * f) ** 2, 0.0)) - b.s - L * s
            if extension is None and approach is not None:
                alpha = alpha_a
            else:
                alpha = self._tilt_from_theta(p, theta, big_r, psi, aim if extension is None else None)
            pb = self._rotate_to_b(p, alpha)
            xt, yt = pb[:, 0], pb[:, 1]
        phi = np.where(theta > 0, np.arctan2(yt, xt), 0.0)
        # values a rounding error outside a bound are put on it
        tol = 1e-9
        for v, (lo, hi) in ((alpha, b.tilt), (beta, b.extension)):
            np.copyto(v, np.clip(v, lo, hi), where=(v > lo - tol) & (v < hi + tol))
        return alpha, beta, theta / L, phi

    # nearest reachable point
    def _seed_grid(self, tilt: float | None, extension: float | None) -> tuple[F64, F64]:
        key = (tilt, extension)
        if key not in self._seeds:
            b = self.b
            al = np.array([tilt]) if tilt is not None else np.linspace(b.tilt[0], b.tilt[1], 10)
            be = np.array([extension]) if extension is not None else np.linspace(b.extension[0], b.extension[1], 4)
            ka = np.linspace(0.0, self.theta_max / b.length, 6)
            ph = np.linspace(-np.pi, np.pi, 12, endpoint=False)
            g = np.stack([v.ravel() for v in np.meshgrid(al, be, ka, ph, indexing="ij")], axis=-1)
            pts = self.tip_h(g[:, 0], g[:, 1], g[:, 2], g[:, 3])
            self._seeds[key] = (g, pts)
        return self._seeds[key]

    def nearest(self, p: F64, tilt: float | None, extension: float | None) -> tuple[F64, F64, F64, F64]:
        """Nearest reachable configuration to each target (N, 3) in {H} (bounded LM, multi-start)."""
        seeds, pts = self._seed_grid(tilt, extension)
        n_start = 4
        best_cfg = np.zeros((p.shape[0], 4))
        best_d = np.full(p.shape[0], np.inf)
        order = np.empty((p.shape[0], n_start), dtype=np.intp)
        for i0 in range(0, p.shape[0], 512):  # bounded memory: 512 × seeds distances at a time
            d2 = ((p[i0 : i0 + 512, None, :] - pts[None, :, :]) ** 2).sum(-1)
            part = np.argpartition(d2, n_start, axis=1)[:, :n_start]
            order[i0 : i0 + 512] = np.take_along_axis(part, np.argsort(np.take_along_axis(d2, part, 1), 1), 1)
        for j in range(order.shape[1]):
            cfg = self._lm(p, seeds[order[:, j]].copy(), tilt is None, extension is None)
            d = np.linalg.norm(self.tip_h(*cfg.T) - p, axis=-1)
            better = d < best_d
            best_d = np.where(better, d, best_d)
            best_cfg[better] = cfg[better]
        return best_cfg[:, 0], best_cfg[:, 1], best_cfg[:, 2], best_cfg[:, 3]

    def _project(self, v: F64, free_tilt: bool, free_ext: bool) -> F64:
        """v = (α, β, κ cos φ, κ sin φ) → inside the bounds."""
        b = self.b
        v[:, 0] = np.clip(v[:, 0], *b.tilt)
        v[:, 1] = np.clip(v[:, 1], *b.extension)
        kmax = self.theta_max / b.length
        k = np.hypot(v[:, 2], v[:, 3])
        scale = np.where(k > kmax, kmax / np.maximum(k, 1e-300), 1.0)
        v[:, 2] *= scale
        v[:, 3] *= scale
        return v

    def _tip_v(self, v: F64) -> F64:
        k = np.hypot(v[:, 2], v[:, 3])
        phi = np.arctan2(v[:, 3], v[:, 2])
        return self.tip_h(v[:, 0], v[:, 1], k, phi)

    def _lm(self, p: F64, cfg: F64, free_tilt: bool, free_ext: bool, iters: int = 60) -> F64:
        v = np.stack([cfg[:, 0], cfg[:, 1], cfg[:, 2] * np.cos(cfg[:, 3]), cfg[:, 2] * np.sin(cfg[:, 3])], -1)
        v = self._project(v, free_tilt, free_ext)
        free = np.array([free_tilt, free_ext, True, True], dtype=float)
        steps = np.array([1e-6, 1e-7, 1e-5, 1e-5])
        lam = np.full(p.shape[0], 1e-3)
        res = self._tip_v(v) - p
        cost = (res * res).sum(-1)
        for _ in range(iters):
            jac = np.zeros((*p.shape, 4))
            for i in range(4):
                if not free[i]:
                    continue
                dv = np.zeros(4)
                dv[i] = steps[i]
                jac[:, :, i] = (self._tip_v(v + dv) - self._tip_v(v - dv)) / (2 * steps[i])
            jtj = np.einsum("nki,nkj->nij", jac, jac)
            jtr = np.einsum("nki,nk->ni", jac, res)
            diag = np.einsum("nii->ni", jtj) + 1e-12
            a = jtj + (lam[:, None] * diag)[:, :, None] * np.eye(4) + np.diag(1.0 - free)[None]
            delta = -np.linalg.solve(a, jtr[..., None])[..., 0]
            vn = self._project(v + delta * free, free_tilt, free_ext)
            rn = self._tip_v(vn) - p
            cn = (rn * rn).sum(-1)
            ok = cn < cost
            if not np.any(ok) and np.all(lam > 1e8):
                break
            v = np.where(ok[:, None], vn, v)
            res = np.where(ok[:, None], rn, res)
            cost = np.where(ok, cn, cost)
            lam = np.where(ok, lam * 0.3, lam * 10.0)
        k = np.hypot(v[:, 2], v[:, 3])
        phi = np.where(k > 0, np.arctan2(v[:, 3], v[:, 2]), 0.0)
        return np.stack([v[:, 0], v[:, 1], k, phi], -1)
